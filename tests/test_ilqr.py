import math
import dataclasses

import numpy as np
import pytest

from baselines import ilqr
from baselines.ilqr import (
    ILQRResult,
    ILQRSettings,
    hover_guess,
    plan_cost,
    rollout,
    shift_controls,
    solve,
    tracking_guess,
    trajectory_cost,
    warm_start,
)
from drone_rad_env import PlanarQuadrotor

BOUNDS = (-5.0, 10.0, 0.0, 10.0)
GOAL = np.array([5.0, 5.0, 0.0, 0.0, 0.0, 0.0])
OBSTACLE = np.array([[1.0, 5.0, 0.5]])


@pytest.fixture(scope="module")
def quad():
    return PlanarQuadrotor()


@pytest.fixture(scope="module")
def settings():
    return ILQRSettings.paper_high_cost()


@pytest.fixture(scope="module")
def paper_plan(quad, settings):
    """The paper case: from rest on the ground at (0, 0) to (5, 5), cold (hover guess)."""
    return solve(quad, np.zeros(6), GOAL, hover_guess(quad, settings), settings=settings, bounds=BOUNDS)


def assert_valid_result(result: ILQRResult, quad, settings):
    horizon = settings.horizon
    assert result.states.shape == (horizon + 1, 6)
    assert result.controls.shape == (horizon, 2)
    assert result.gains.shape == (horizon, 2, 6)
    for array in (result.states, result.controls, result.gains):
        assert np.all(np.isfinite(array))
    assert not np.isnan(result.cost)
    assert not np.any(np.isnan(result.cost_history))
    assert np.all(result.controls >= quad.params.control_low)
    assert np.all(result.controls <= quad.params.control_high)
    assert isinstance(result.converged, bool)
    assert np.all(np.diff(result.cost_history) <= 0.0)


# ----------------------------------------------------------------------------------------------
# Settings
# ----------------------------------------------------------------------------------------------


def test_paper_presets():
    high = ILQRSettings.paper_high_cost()
    low = ILQRSettings.paper_low_cost()
    np.testing.assert_array_equal(np.diag(high.Q), [10, 10, 10, 2, 2, 2])
    np.testing.assert_array_equal(high.Qf, 100 * np.eye(6))
    np.testing.assert_array_equal(np.diag(low.Q), [3, 3, 3, 0.6, 0.6, 0.6])
    np.testing.assert_array_equal(low.Qf, 30 * np.eye(6))
    for preset in (high, low):
        np.testing.assert_array_equal(preset.R, 0.1 * np.eye(2))
        assert (preset.horizon, preset.dt, preset.gamma) == (25, 0.2, 1.0e4)
        assert (preset.obstacle_margin, preset.wall_margin) == (0.6, 0.5)
    assert ILQRSettings.paper_low_cost(horizon=10, wall_margin=0.3).horizon == 10
    assert dataclasses.replace(high, dt=0.1).dt == 0.1
    with pytest.raises(dataclasses.FrozenInstanceError):
        high.dt = 0.1
    with pytest.raises(ValueError):
        high.Q[0, 0] = 1.0  # read-only


@pytest.mark.parametrize(
    "overrides, field",
    [
        (dict(Q=np.diag([1.0, 1, 1, 1, 1, -1])), "Q"),
        (dict(Qf=np.ones((6, 6)) - 2 * np.eye(6)), "Qf"),
        (dict(R=np.zeros((2, 2))), "R"),
        (dict(Q=np.triu(np.ones((6, 6)))), "Q"),
        (dict(Q=np.eye(5)), "Q"),
        (dict(dt=-0.2), "dt"),
        (dict(dt=float("nan")), "dt"),
        (dict(horizon=0), "horizon"),
        (dict(horizon=2.5), "horizon"),
        (dict(substeps=0), "substeps"),
        (dict(gamma=-1.0), "gamma"),
        (dict(obstacle_margin=-0.1), "obstacle_margin"),
        (dict(wall_margin=float("inf")), "wall_margin"),
        (dict(max_iterations=0), "max_iterations"),
        (dict(tolerance=0.0), "tolerance"),
        (dict(line_search_steps=()), "line_search_steps"),
        (dict(line_search_steps=(1.0, 2.0)), "line_search_steps"),
        (dict(armijo=1.0), "armijo"),
        (dict(regularization_factor=1.0), "regularization_factor"),
    ],
)
def test_settings_validation_names_the_field(overrides, field):
    with pytest.raises(ValueError, match=rf"ILQRSettings\.{field}\b"):
        ILQRSettings.paper_high_cost(**overrides)


def test_weights_accept_diagonals_and_scalars():
    s = ILQRSettings(Q=[1, 2, 3, 4, 5, 6], Qf=7.0, R=[0.5, 0.25])
    np.testing.assert_array_equal(s.Q, np.diag([1.0, 2, 3, 4, 5, 6]))
    np.testing.assert_array_equal(s.Qf, 7 * np.eye(6))
    np.testing.assert_array_equal(s.R, np.diag([0.5, 0.25]))


# ----------------------------------------------------------------------------------------------
# Cost derivatives
# ----------------------------------------------------------------------------------------------

OBSTACLES = np.array([[2.0, 3.0, 0.5], [6.0, 6.0, 0.8]])


def _positions_away_from_kinks(rng, n, settings):
    """Positions near the obstacles and walls (many inside the safety regions), none within 2 cm
    of a kink of the penalties (a safety circle, a wall margin line) or of an obstacle centre."""
    safe_radii = OBSTACLES[:, 2] + settings.obstacle_margin
    x_min, x_max, y_min, y_max = BOUNDS
    anchors = np.array([[2.0, 3.0], [6.0, 6.0], [x_min, 4.0], [x_max, 2.0], [3.0, y_min], [8.0, y_max]])
    out = []
    while len(out) < n:
        p = anchors[rng.integers(len(anchors))] + rng.uniform(-1.3, 1.3, size=2)
        dist = np.hypot(*(p - OBSTACLES[:, :2]).T)
        walls = np.array([p[0] - x_min, x_max - p[0], p[1] - y_min, y_max - p[1]])
        if np.all(np.abs(dist - safe_radii) > 0.02) and np.all(dist > 0.02) and np.all(np.abs(walls - settings.wall_margin) > 0.02):
            out.append(p)
    return np.array(out)


def _random_trajectory(rng, settings):
    horizon = settings.horizon
    states = rng.normal(size=(horizon + 1, 6))
    states[:, :2] = _positions_away_from_kinks(rng, horizon + 1, settings)
    controls = np.column_stack([rng.uniform(0, 9.81, horizon), rng.uniform(-0.05, 0.05, horizon)])
    return states, controls


def test_cost_gradient_matches_finite_differences(quad, settings):
    rng = np.random.default_rng(0)
    states, controls = _random_trajectory(rng, settings)
    args = (GOAL, settings, quad.hover_control, OBSTACLES, BOUNDS)
    d = trajectory_cost(states, controls, *args, derivatives=True)
    assert np.isclose(d.cost, trajectory_cost(states, controls, *args))
    # the penalties are exercised: some states inside a safety disc, some inside a wall margin
    pos = states[:, :2]
    inside_disc = (np.hypot(*(pos[:, None] - OBSTACLES[:, :2]).transpose(2, 0, 1)) < OBSTACLES[:, 2] + 0.6).any(axis=1)
    near_wall = (pos[:, 0] < BOUNDS[0] + 0.5) | (pos[:, 0] > BOUNDS[1] - 0.5) | (pos[:, 1] < 0.5) | (pos[:, 1] > BOUNDS[3] - 0.5)
    assert inside_disc.sum() >= 3 and near_wall.sum() >= 3
    eps = 1e-6
    grad_x = np.zeros_like(states)
    for k in range(states.shape[0]):
        for i in range(6):
            plus, minus = states.copy(), states.copy()
            plus[k, i] += eps
            minus[k, i] -= eps
            grad_x[k, i] = (trajectory_cost(plus, controls, *args) - trajectory_cost(minus, controls, *args)) / (2 * eps)
    grad_u = np.zeros_like(controls)
    eps_u = 1e-2  # the cost is quadratic in the controls: central differences are exact
    for k in range(controls.shape[0]):
        for i in range(2):
            plus, minus = controls.copy(), controls.copy()
            plus[k, i] += eps_u
            minus[k, i] -= eps_u
            grad_u[k, i] = (trajectory_cost(states, plus, *args) - trajectory_cost(states, minus, *args)) / (2 * eps_u)
    np.testing.assert_allclose(d.lx, grad_x, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(d.lu, grad_u, rtol=1e-7, atol=1e-7)


def test_cost_hessians(quad, settings):
    rng = np.random.default_rng(1)
    states, controls = _random_trajectory(rng, settings)
    args = (GOAL, settings, quad.hover_control, OBSTACLES, BOUNDS)
    d = trajectory_cost(states, controls, *args, derivatives=True)
    np.testing.assert_array_equal(d.luu, settings.R)
    # Finite differences of the exact gradient: the quadratic terms and the wall terms (linear
    # distances) have exact Hessians; for the obstacles lxx holds the Gauss-Newton term.
    eps = 1e-6
    fd = np.zeros(d.lxx.shape)
    for i in range(6):
        plus, minus = states.copy(), states.copy()
        plus[:, i] += eps
        minus[:, i] -= eps
        lx_plus = trajectory_cost(plus, controls, *args, derivatives=True).lx
        lx_minus = trajectory_cost(minus, controls, *args, derivatives=True).lx
        fd[:, :, i] = (lx_plus - lx_minus) / (2 * eps)
    pos = states[:, :2]
    diff = pos[:, None, :] - OBSTACLES[:, :2]
    dist = np.linalg.norm(diff, axis=-1)
    depth = np.maximum(OBSTACLES[:, 2] + settings.obstacle_margin - dist, 0.0)
    in_disc = (depth > 0).any(axis=1)
    weights = np.concatenate([np.broadcast_to(settings.Q, (settings.horizon, 6, 6)), settings.Qf[None]])
    np.testing.assert_allclose(d.lxx[~in_disc], fd[~in_disc], rtol=1e-6, atol=1e-2)
    assert (~in_disc).sum() >= 10
    expected = weights.copy()
    x, y = pos[:, 0], pos[:, 1]
    expected[:, 0, 0] += settings.gamma * ((x < BOUNDS[0] + 0.5) + (x > BOUNDS[1] - 0.5))
    expected[:, 1, 1] += settings.gamma * ((y < BOUNDS[2] + 0.5) + (y > BOUNDS[3] - 0.5))
    unit = diff / dist[..., None]
    expected[:, :2, :2] += settings.gamma * np.einsum("kj,kja,kjb->kab", (depth > 0).astype(float), unit, unit)
    np.testing.assert_allclose(d.lxx, expected, rtol=1e-12, atol=1e-9)
    # Gauss-Newton Hessians are positive semi-definite
    assert np.all(np.linalg.eigvalsh(d.lxx) >= -1e-9)


def test_cost_without_penalties_is_eq14(quad, settings):
    rng = np.random.default_rng(2)
    states, controls = _random_trajectory(rng, settings)
    err = states - GOAL
    du = controls - quad.hover_control
    expected = 0.5 * (
        np.einsum("ki,ij,kj->", err[:-1], settings.Q, err[:-1])
        + err[-1] @ settings.Qf @ err[-1]
        + np.einsum("ki,ij,kj->", du, settings.R, du)
    )
    np.testing.assert_allclose(trajectory_cost(states, controls, GOAL, settings, quad.hover_control), expected, rtol=1e-13)
    # the obstacle factor alpha = max(0, r + margin - |p - c|)^2 adds gamma / 2 * alpha
    s0 = states.copy()
    s0[:, :2] = [50.0, 50.0]  # far from everything
    s0[3, :2] = [2.0, 3.0 + 0.7]  # 0.4 m deep into the safety disc of radius 1.1
    base = trajectory_cost(s0, controls, GOAL, settings, quad.hover_control)
    with_obstacle = trajectory_cost(s0, controls, GOAL, settings, quad.hover_control, OBSTACLES[:1])
    np.testing.assert_allclose(with_obstacle - base, 0.5 * settings.gamma * 0.4**2, rtol=1e-9)


# ----------------------------------------------------------------------------------------------
# Linear-quadratic problem: one iteration reaches the Riccati optimum
# ----------------------------------------------------------------------------------------------


class _LinearParams:
    control_low = np.array([-1.0e6, -1.0e6])
    control_high = np.array([1.0e6, 1.0e6])


class LinearModel:
    """``s' = A s + B u`` with the interface iLQR needs (duck typing)."""

    params = _LinearParams()
    hover_control = np.zeros(2)

    def __init__(self, a, b):
        self.a, self.b = a, b

    def step(self, state, control, dt, substeps=1):
        return state @ self.a.T + control @ self.b.T

    def step_jacobians(self, state, control, dt, substeps=1):
        batch = np.broadcast_shapes(state.shape[:-1], control.shape[:-1])
        return (self.step(state, control, dt, substeps), np.broadcast_to(self.a, batch + (6, 6)),
                np.broadcast_to(self.b, batch + (6, 2)))


def _riccati(a, b, q, qf, r, horizon):
    p = qf
    gains = []
    for _ in range(horizon):
        k = -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a + b @ k)
        p = 0.5 * (p + p.T)
        gains.append(k)
    return gains[::-1], p


def test_linear_quadratic_problem_converges_in_one_step():
    rng = np.random.default_rng(3)
    dt = 0.2
    a = np.eye(6) + dt * np.eye(6, k=3) + 0.02 * rng.normal(size=(6, 6))
    b = rng.normal(size=(6, 2)) * 0.3
    model = LinearModel(a, b)
    settings = ILQRSettings.paper_low_cost(speed_limit=math.inf)  # no penalty term: a pure LQ problem
    x0 = rng.normal(size=6) * 2.0
    goal = np.zeros(6)
    guess = rng.normal(size=(settings.horizon, 2))  # any guess: one Newton step is exact
    result = solve(model, x0, goal, guess, settings=settings)
    gains, p0 = _riccati(a, b, settings.Q, settings.Qf, settings.R, settings.horizon)
    state, controls = x0, []
    for k in range(settings.horizon):
        controls.append(gains[k] @ state)
        state = a @ state + b @ controls[-1]
    optimum = 0.5 * x0 @ p0 @ x0
    assert result.converged and result.status == "converged"
    assert result.iterations <= 2
    assert len(result.cost_history) == 2  # the guess and the one accepted step
    np.testing.assert_allclose(result.cost_history[1], result.cost, rtol=1e-9)
    np.testing.assert_allclose(result.cost, optimum, rtol=1e-9)
    scale = np.abs(controls).max()
    np.testing.assert_allclose(result.controls, np.array(controls), rtol=0, atol=1e-7 * scale)
    np.testing.assert_allclose(result.gains, np.array(gains), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(plan_cost(model, x0, goal, result.controls, settings), result.cost, rtol=1e-12)


# ----------------------------------------------------------------------------------------------
# The paper case, limits, monotonicity
# ----------------------------------------------------------------------------------------------


def test_paper_case_reaches_goal_within_limits(quad, settings, paper_plan):
    result = paper_plan
    assert_valid_result(result, quad, settings)
    assert result.converged and result.status == "converged"
    np.testing.assert_array_equal(result.states[0], np.zeros(6))
    np.testing.assert_allclose(result.states[-1, :2], GOAL[:2], atol=0.05)
    assert np.abs(result.states[-1, 2:]).max() < 0.05
    # the plan is the rollout of its controls, and its cost is the cost of that rollout
    np.testing.assert_allclose(rollout(quad, np.zeros(6), result.controls, settings.dt), result.states, atol=1e-12)
    np.testing.assert_allclose(plan_cost(quad, np.zeros(6), GOAL, result.controls, settings, bounds=BOUNDS), result.cost, rtol=1e-12)
    assert result.cost < result.cost_history[0]
    assert result.collision_free and result.max_penetration == 0.0 and result.min_obstacle_clearance == np.inf
    # the thrust limit is active during take-off: the box constraints matter here
    assert np.any(result.controls[:, 0] == quad.params.max_thrust)


@pytest.mark.parametrize("preset", ["paper_high_cost", "paper_low_cost"])
def test_cost_history_never_increases(quad, preset):
    s = getattr(ILQRSettings, preset)()
    rng = np.random.default_rng(4)
    starts = [np.zeros(6), np.array([7.0, 2.0, 0.0, 0.0, 0.0, 0.0]), np.r_[rng.uniform(-3, 8), rng.uniform(1, 3), 0.1, 0.5, -0.5, 0.3]]
    for x0 in starts:
        result = solve(quad, x0, GOAL, settings=s, obstacles=OBSTACLE, bounds=BOUNDS)
        assert_valid_result(result, quad, s)
        assert len(result.cost_history) >= 2
        assert np.all(np.diff(result.cost_history) <= 0.0)
        assert result.cost == result.cost_history[-1]


def test_gains_track_the_plan(quad, settings, paper_plan):
    """Closed-loop tracking with the returned gains stays nearer to the plan than open loop."""
    offset = np.array([0.15, 0.0, 0.05, 0.0, 0.1, 0.0])
    low, high = quad.params.control_low, quad.params.control_high
    closed, opened = np.zeros(6) + offset, np.zeros(6) + offset
    err_closed, err_open = [], []
    for k in range(settings.horizon):
        u = np.clip(paper_plan.controls[k] + paper_plan.gains[k] @ (closed - paper_plan.states[k]), low, high)
        closed = quad.step(closed, u, settings.dt)
        opened = quad.step(opened, paper_plan.controls[k], settings.dt)
        err_closed.append(np.linalg.norm(closed[:2] - paper_plan.states[k + 1, :2]))
        err_open.append(np.linalg.norm(opened[:2] - paper_plan.states[k + 1, :2]))
    assert max(err_closed) < 0.5
    assert err_closed[-1] < 0.1 * err_open[-1]


# ----------------------------------------------------------------------------------------------
# Obstacles
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("x0", [np.array([0.0, 4.5, 0, 0, 0, 0]), np.array([-1.0, 4.6, 0, 0, 0, 0])])
def test_plan_avoids_obstacle_on_the_straight_path(quad, settings, x0):
    center, radius = OBSTACLE[0, :2], OBSTACLE[0, 2]
    # the straight segment start -> goal crosses the obstacle
    line = x0[:2] + np.linspace(0, 1, 200)[:, None] * (GOAL[:2] - x0[:2])
    assert np.linalg.norm(line - center, axis=1).min() < radius
    result = solve(quad, x0, GOAL, settings=settings, obstacles=OBSTACLE, bounds=BOUNDS)
    assert_valid_result(result, quad, settings)
    assert result.converged
    distance = np.linalg.norm(result.states[:, :2] - center, axis=1)
    assert distance.min() > radius
    assert result.collision_free
    assert result.max_penetration < 0.05  # at most 5 cm into the 0.6 m safety margin
    np.testing.assert_allclose(result.min_obstacle_clearance, distance.min() - radius)
    np.testing.assert_allclose(result.max_penetration, max(0.0, radius + settings.obstacle_margin - distance.min()))
    np.testing.assert_allclose(result.states[-1, :2], GOAL[:2], atol=0.05)


def test_obstacle_changes_the_plan(quad, settings):
    x0 = np.array([0.0, 4.5, 0, 0, 0, 0])
    free = solve(quad, x0, GOAL, settings=settings, bounds=BOUNDS)
    assert np.linalg.norm(free.states[:, :2] - OBSTACLE[0, :2], axis=1).min() < OBSTACLE[0, 2]
    # with extra columns (an attenuation coefficient) ignored
    avoided = solve(quad, x0, GOAL, settings=settings, obstacles=np.array([[1.0, 5.0, 0.5, 1.5]]), bounds=BOUNDS)
    assert avoided.collision_free and avoided.cost > free.cost


# ----------------------------------------------------------------------------------------------
# Robustness
# ----------------------------------------------------------------------------------------------


def test_random_start_states(quad):
    s = ILQRSettings.paper_high_cost(max_iterations=15)
    rng = np.random.default_rng(5)
    for _ in range(4):
        x0 = np.r_[rng.uniform(-4, 9), rng.uniform(0, 9), rng.normal(0, 0.5), rng.normal(0, 1.5, 2), rng.normal(0, 2)]
        goal = np.r_[rng.uniform(-4, 9), rng.uniform(0, 9), 0, 0, 0, 0]
        result = solve(quad, x0, goal, settings=s, obstacles=OBSTACLE, bounds=BOUNDS)
        assert_valid_result(result, quad, s)
        assert result.iterations <= 15
        assert result.status in ("converged", "max_iterations", "regularization_limit")


@pytest.mark.parametrize("goal", [np.array([100.0, 100.0, 0, 0, 0, 0]), np.array([-60.0, -20.0, 1.0, 0, 0, 0])])
def test_unreachable_goal(quad, goal):
    s = ILQRSettings.paper_high_cost(max_iterations=15)
    result = solve(quad, np.array([0.0, 2.0, 0, 0, 0, 0]), goal, settings=s, bounds=BOUNDS)
    assert_valid_result(result, quad, s)
    assert result.cost < result.cost_history[0]


def test_goal_inside_obstacle(quad, settings):
    goal = np.array([1.0, 5.0, 0, 0, 0, 0])  # the obstacle's centre
    result = solve(quad, np.zeros(6), goal, settings=settings, obstacles=OBSTACLE, bounds=BOUNDS)
    assert_valid_result(result, quad, settings)
    assert result.collision_free  # stops at the safety disc instead of entering the obstacle
    assert result.min_obstacle_clearance > 0.0
    assert np.linalg.norm(result.states[-1, :2] - goal[:2]) < 0.5 + 0.6 + 0.1


@pytest.mark.parametrize(
    "x0, goal",
    [
        (np.array([np.nan, 0, 0, 0, 0, 0]), GOAL),
        (np.array([0, 0, 0, np.inf, 0, 0]), GOAL),
        (np.zeros(6), np.array([5.0, np.nan, 0, 0, 0, 0])),
    ],
)
def test_non_finite_problem_gives_flagged_hover_plan(quad, settings, x0, goal):
    result = solve(quad, x0, goal, settings=settings, obstacles=OBSTACLE, bounds=BOUNDS)
    assert_valid_result(result, quad, settings)
    assert not result.converged and result.status == "invalid_input"
    np.testing.assert_array_equal(result.controls, hover_guess(quad, settings))
    np.testing.assert_array_equal(result.gains, 0.0)
    assert np.isfinite(result.cost)


def test_non_finite_guess_is_replaced_and_flagged(quad, settings, paper_plan):
    bad = hover_guess(quad, settings)
    bad[3, 1] = np.nan
    result = solve(quad, np.zeros(6), GOAL, bad, settings=settings, bounds=BOUNDS)
    assert_valid_result(result, quad, settings)
    assert not result.converged and result.status == "invalid_guess"
    np.testing.assert_allclose(result.cost, paper_plan.cost, rtol=1e-12)  # optimised from hover
    # among valid guesses a bad one is just replaced
    both = solve(quad, np.zeros(6), GOAL, np.stack([bad, np.full_like(bad, np.inf)]), settings=settings, bounds=BOUNDS)
    assert_valid_result(both, quad, settings)
    assert not both.converged


def test_absurd_state_does_not_raise(quad, settings):
    result = solve(quad, np.array([1e200, 0, 0, 0, 0, 0]), GOAL, settings=settings, bounds=BOUNDS)
    assert np.all(np.isfinite(result.states)) and np.all(np.isfinite(result.controls))
    assert not result.converged and not np.isnan(result.cost)


def test_bad_arguments_raise(quad, settings):
    with pytest.raises(ValueError, match="initial_controls"):
        solve(quad, np.zeros(6), GOAL, np.zeros((10, 2)), settings=settings)
    with pytest.raises(ValueError, match="x0"):
        solve(quad, np.zeros(5), GOAL, settings=settings)
    with pytest.raises(ValueError, match="obstacles"):
        solve(quad, np.zeros(6), GOAL, settings=settings, obstacles=np.array([[1.0, 2.0]]))
    with pytest.raises(ValueError, match="bounds"):
        solve(quad, np.zeros(6), GOAL, settings=settings, bounds=(1.0, 0.0, 0.0, 1.0))


# ----------------------------------------------------------------------------------------------
# Box-constrained QP of the backward pass
# ----------------------------------------------------------------------------------------------


def test_box_qp_satisfies_kkt():
    rng = np.random.default_rng(6)
    n = 4000
    m = rng.normal(size=(n, 2, 2))
    h = m @ np.swapaxes(m, 1, 2) + 0.05 * np.eye(2)
    g = rng.normal(size=(n, 2)) * 3
    lo = -rng.uniform(0, 1, size=(n, 2))
    hi = rng.uniform(0, 1, size=(n, 2))
    lo[::7, 0] = 0.0  # controls sitting at a bound
    x_free = -np.linalg.solve(h, g[..., None])[..., 0]
    x, free = ilqr._box_qp(h, g, lo, hi, x_free)
    assert np.all((x >= lo) & (x <= hi))
    grad = (h @ x[..., None])[..., 0] + g
    tol = 1e-9 * (1 + np.abs(g).max())
    interior = (x > lo) & (x < hi)
    assert np.all(np.abs(grad[interior]) < tol)
    assert np.all(grad[x == lo] > -tol) and np.all(grad[x == hi] < tol)
    np.testing.assert_array_equal(free, interior | (np.abs(grad) == 0))
    # compare with the edges enumerated exactly
    outside = ~np.all((x_free >= lo) & (x_free <= hi), axis=1)
    np.testing.assert_allclose(x[outside], ilqr._enumerate_box_qp(h[outside], g[outside], lo[outside], hi[outside]), atol=1e-9)


# ----------------------------------------------------------------------------------------------
# Batching and warm starts
# ----------------------------------------------------------------------------------------------


def test_several_guesses_return_the_best_independently(quad, settings):
    x0 = np.array([0.0, 4.5, 0, 0, 0, 0])
    rng = np.random.default_rng(7)
    guesses = np.stack([
        hover_guess(quad, settings),
        tracking_guess(quad, x0, GOAL, settings),
        quad.hover_control + rng.normal(0, [1.0, 0.02], size=(settings.horizon, 2)),
    ])
    exhaustive = dataclasses.replace(settings, prune_guesses=False)
    batched = solve(quad, x0, GOAL, guesses, settings=exhaustive, obstacles=OBSTACLE, bounds=BOUNDS)
    singles = [solve(quad, x0, GOAL, g, settings=settings, obstacles=OBSTACLE, bounds=BOUNDS) for g in guesses]
    assert batched.guess_index == int(np.argmin([r.cost for r in singles]))
    np.testing.assert_allclose(batched.guess_costs, [r.cost for r in singles], rtol=1e-12)
    best = singles[batched.guess_index]

    def assert_same(a, b):
        for name in ("states", "controls", "gains", "cost_history"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12)
        assert (a.cost, a.iterations, a.converged, a.status) == (b.cost, b.iterations, b.converged, b.status)

    assert_same(batched, best)
    assert batched.cost == min(batched.guess_costs)
    # pruning stops the guesses that fell behind a converged one; the returned one is the same
    pruned = solve(quad, x0, GOAL, guesses, settings=settings, obstacles=OBSTACLE, bounds=BOUNDS)
    assert pruned.converged
    assert_same(pruned, singles[pruned.guess_index])
    assert pruned.cost == min(pruned.guess_costs)
    assert pruned.cost >= batched.cost
    np.testing.assert_allclose(pruned.cost, batched.cost, rtol=1e-3)  # same local optimum here
    assert np.all(pruned.guess_costs >= batched.guess_costs - 1e-9 * np.abs(batched.guess_costs))


@pytest.mark.parametrize("steps", [1, 5])
def test_warm_start_from_shifted_plan(quad, settings, paper_plan, steps):
    x1 = paper_plan.states[steps]
    result = solve(quad, x1, GOAL, shift_controls(paper_plan.controls, steps, quad), settings=settings, bounds=BOUNDS)
    assert_valid_result(result, quad, settings)
    assert result.converged and result.iterations <= 3
    np.testing.assert_allclose(result.states[-1, :2], GOAL[:2], atol=0.05)


def test_shift_controls(quad):
    controls = np.arange(10.0).reshape(5, 2)
    shifted = shift_controls(controls, 2, quad)
    np.testing.assert_array_equal(shifted[:3], controls[2:])
    np.testing.assert_array_equal(shifted[3:], [quad.hover_control] * 2)
    np.testing.assert_array_equal(shift_controls(controls, 9, quad), [quad.hover_control] * 5)


def test_closed_loop_warm_start_from_perturbed_state(quad, settings, paper_plan):
    rng = np.random.default_rng(8)
    x1 = paper_plan.states[1] + 0.2 * rng.normal(size=6)
    guess = warm_start(quad, x1, paper_plan, 1, settings)
    assert np.all(guess >= quad.params.control_low) and np.all(guess <= quad.params.control_high)
    result = solve(quad, x1, GOAL, guess, settings=settings, bounds=BOUNDS)
    assert_valid_result(result, quad, settings)
    cold = solve(quad, x1, GOAL, hover_guess(quad, settings), settings=settings, bounds=BOUNDS)
    assert result.converged and result.iterations <= 4 and result.iterations < cold.iterations / 2


def test_speed_limit_keeps_the_flight_between_plan_points_out_of_obstacles(quad):
    """A fast straight flight past an obstacle: the continuous flight, not only the plan points, stays clear."""
    settings = ILQRSettings.paper_high_cost()
    x0, goal = np.array([0.0, 5.0, 0, 0, 0, 0]), np.array([9.5, 5.0, 0, 0, 0, 0])
    obstacles = np.array([[4.5, 5.6, 0.5]])
    result = solve(quad, x0, goal, settings=settings, obstacles=obstacles, bounds=BOUNDS)
    speeds = np.linalg.norm(result.states[:, 3:5], axis=1)
    assert speeds.max() < settings.speed_limit + 0.3
    state, closest = x0.copy(), np.inf
    for control in result.controls:  # fly the plan finely: 20 checks per plan step
        for _ in range(20):
            state = quad.step(state, control, settings.dt / 20)
            closest = min(closest, np.hypot(*(state[:2] - obstacles[0, :2])) - obstacles[0, 2])
    assert closest > 0.3
    fast = solve(quad, x0, goal, settings=ILQRSettings.paper_high_cost(speed_limit=math.inf), obstacles=obstacles, bounds=BOUNDS)
    assert np.linalg.norm(fast.states[:, 3:5], axis=1).max() > speeds.max()  # the limit is what slowed it


def test_tracking_guess_speeds_up_the_cold_start(quad, settings, paper_plan):
    guess = tracking_guess(quad, np.zeros(6), GOAL, settings)
    assert np.all(guess >= quad.params.control_low) and np.all(guess <= quad.params.control_high)
    result = solve(quad, np.zeros(6), GOAL, guess, settings=settings, bounds=BOUNDS)
    assert result.converged and result.iterations < paper_plan.iterations
    np.testing.assert_allclose(result.cost, paper_plan.cost, rtol=1e-3)
    # it is the default guess
    default = solve(quad, np.zeros(6), GOAL, settings=settings, bounds=BOUNDS)
    np.testing.assert_array_equal(default.controls, result.controls)
    np.testing.assert_array_equal(tracking_guess(quad, np.full(6, np.nan), GOAL, settings), hover_guess(quad, settings))


def test_hover_lqr_gain_stabilises_hover_anywhere(quad, settings):
    gain = ilqr.hover_lqr_gain(quad, settings)
    for position in ([0.0, 0.0], [2.0, 3.0], [-4.0, 9.0]):
        state = np.array([*position, 0, 0, 0, 0])
        _, a, b = quad.step_jacobians(state, quad.hover_control, settings.dt)
        assert np.abs(np.linalg.eigvals(a + b @ gain)).max() < 1.0  # one gain serves every position
    # and it is the optimum: no perturbation of it lowers the infinite-horizon cost of a disturbance
    _, a, b = quad.step_jacobians(np.zeros(6), quad.hover_control, settings.dt)

    def closed_loop_cost(k, x0):
        x, total = x0.copy(), 0.0
        for _ in range(400):
            u = k @ x
            total += x @ settings.Q @ x + u @ settings.R @ u
            x = (a + b @ k) @ x
        return total

    x0 = np.array([1.0, -0.5, 0.1, 0.3, 0.0, 0.2])
    best = closed_loop_cost(gain, x0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        assert closed_loop_cost(gain + 1e-3 * rng.normal(size=gain.shape), x0) >= best


def test_substeps_are_used_consistently(quad):
    s = ILQRSettings.paper_low_cost(substeps=2, horizon=15)
    result = solve(quad, np.array([0.0, 1.0, 0, 0, 0, 0]), np.array([2.0, 3.0, 0, 0, 0, 0]), settings=s, bounds=BOUNDS)
    assert_valid_result(result, quad, s)
    assert result.converged
    np.testing.assert_allclose(rollout(quad, result.states[0], result.controls, s.dt, 2), result.states, atol=1e-12)
