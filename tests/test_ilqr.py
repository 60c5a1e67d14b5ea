"""The iLQR planner (baselines.ilqr): settings, the cost, the box QP, the LQ limit, the paper problem, obstacles,
robustness and several guesses. Its initial guesses (baselines.guesses) are tested in test_guesses.py."""

import dataclasses
import math

import numpy as np
import pytest

from baselines.guesses import hover_guess, replan_guesses, tracking_guess, warm_start
from baselines.ilqr import (
    PRESETS,
    CostWeights,
    ILQRSettings,
    ILQRSolution,
    PaperCost,
    QuadrotorDynamics,
    SolverOptions,
    PARALLEL_SOLVES,
    _box_qp,
    ilqr,
    ilqr_batch,
)
from drone_rad_env import PlanarQuadrotor, QuadrotorParams
from helpers import BOUNDS, GOAL, OBSTACLE, assert_valid_solution, plan


OBSTACLES = np.array([[2.0, 3.0, 0.5], [6.0, 6.0, 0.8]])


# Settings and presets


def test_paper_presets():
    high, low = ILQRSettings.paper_high_cost(), ILQRSettings.paper_low_cost()
    np.testing.assert_array_equal(np.diag(high.Q), [10, 10, 10, 2, 2, 2])
    np.testing.assert_array_equal(high.Qf, 100 * np.eye(6))
    np.testing.assert_array_equal(np.diag(low.Q), [3, 3, 3, 0.6, 0.6, 0.6])
    np.testing.assert_array_equal(low.Qf, 30 * np.eye(6))
    for preset in (high, low):
        np.testing.assert_array_equal(preset.R, 0.1 * np.eye(2))
        assert (preset.horizon, preset.dt, preset.gamma) == (25, 0.2, 1.0e4)
        assert (preset.obstacle_margin, preset.wall_margin) == (0.6, 0.5)
    for name in ("paper_high_cost", "paper_low_cost"):
        wrapper, direct = getattr(ILQRSettings, name)(horizon=10), ILQRSettings.preset(name, horizon=10)
        for f in dataclasses.fields(ILQRSettings):
            np.testing.assert_array_equal(getattr(wrapper, f.name), getattr(direct, f.name))
    assert ILQRSettings.paper_low_cost(horizon=10, wall_margin=0.3).wall_margin == 0.3
    assert dataclasses.replace(high, dt=0.1).dt == 0.1
    with pytest.raises(dataclasses.FrozenInstanceError):
        high.dt = 0.1
    with pytest.raises(ValueError):
        high.Q[0, 0] = 1.0  # read-only
    with pytest.raises(TypeError):
        PRESETS["paper_high_cost"]["gamma"] = 1.0  # presets are read-only data


def test_oracle_preset_is_frozen():
    """Every field is written out in the oracle preset, so changing a default cannot move it."""
    assert set(PRESETS) == {"paper_high_cost", "paper_low_cost", "oracle"}
    assert set(PRESETS["oracle"]) == {f.name for f in dataclasses.fields(ILQRSettings)}
    oracle = ILQRSettings.preset("oracle")
    np.testing.assert_array_equal(oracle.Q, np.diag([10.0, 10, 10, 2, 2, 2]))
    np.testing.assert_array_equal(oracle.Qf, 100 * np.eye(6))
    np.testing.assert_array_equal(oracle.R, 0.1 * np.eye(2))
    expected = dict(horizon=25, dt=0.2, substeps=1, gamma=1.0e4, obstacle_margin=0.6, wall_margin=0.5, speed_limit=5.0,
                    max_iterations=50, tolerance=1.0e-4, armijo=0.1, regularization_init=0.0, regularization_min=1.0e-6,
                    regularization_max=1.0e10, regularization_factor=10.0, prune_guesses=True,
                    line_search_steps=(1.0, 0.8, 0.65, 0.5, 0.4, 0.3, 0.2, 0.1, 0.03, 0.01, 0.001))
    assert {name: getattr(oracle, name) for name in expected} == expected


def test_preset_rejects_unknown_names_and_fields():
    with pytest.raises(ValueError, match="name"):
        ILQRSettings.preset("paper_medium_cost")
    with pytest.raises(ValueError, match="overrides.*gamm"):
        ILQRSettings.preset("oracle", gamm=1.0)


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
        (dict(speed_limit=0.0), "speed_limit"),
        (dict(max_iterations=0), "max_iterations"),
        (dict(tolerance=0.0), "tolerance"),
        (dict(line_search_steps=()), "line_search_steps"),
        (dict(line_search_steps=(1.0, 2.0)), "line_search_steps"),
        (dict(line_search_steps="1"), "line_search_steps must be a sequence of numbers"),
        (dict(armijo=1.0), "armijo"),
        (dict(regularization_factor=1.0), "regularization_factor"),
        (dict(prune_guesses=1), "prune_guesses"),
    ],
)
def test_settings_validation_names_the_field(overrides, field):
    with pytest.raises(ValueError, match=rf"ILQRSettings\.{field}\b"):
        ILQRSettings.paper_high_cost(**overrides)


def test_weights_and_options_validate_on_their_own():
    with pytest.raises(ValueError, match=r"CostWeights\.R\b"):
        CostWeights(R=0.0)
    with pytest.raises(ValueError, match=r"SolverOptions\.armijo\b"):
        SolverOptions(armijo=0.0)
    with pytest.raises(ValueError, match=r"QuadrotorDynamics\.dt\b"):
        QuadrotorDynamics(dt=0.0)


def test_settings_bundle_weights_and_options():
    s = ILQRSettings(Q=[1, 2, 3, 4, 5, 6], Qf=7.0, R=[0.5, 0.25], max_iterations=7, speed_limit=math.inf)
    np.testing.assert_array_equal(s.Q, np.diag([1.0, 2, 3, 4, 5, 6]))
    np.testing.assert_array_equal(s.Qf, 7 * np.eye(6))
    np.testing.assert_array_equal(s.R, np.diag([0.5, 0.25]))
    for f in dataclasses.fields(CostWeights):
        np.testing.assert_array_equal(getattr(s.weights, f.name), getattr(s, f.name))
    for f in dataclasses.fields(SolverOptions):
        assert getattr(s.options, f.name) == getattr(s, f.name)
    assert s.options.max_iterations == 7 and s.weights.speed_limit == math.inf
    dynamics = s.make_dynamics()
    assert (dynamics.dt, dynamics.substeps, dynamics.params) == (s.dt, s.substeps, QuadrotorParams())


def test_dynamics_wraps_the_rk4_kernels():
    quad = PlanarQuadrotor()
    dynamics = QuadrotorDynamics(quad.params, dt=0.2, substeps=2)
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=6), np.array([6.0, 0.01])
    np.testing.assert_array_equal(dynamics(x, u), quad.step(x, u, 0.2, 2))
    _, a, b = quad.step_jacobians(x, u, 0.2, 2)
    np.testing.assert_array_equal(dynamics.jacobians(x, u)[0], a)
    np.testing.assert_array_equal(dynamics.jacobians(x, u)[1], b)
    controls = np.tile(u, (4, 1))
    states = dynamics.rollout(x, controls)
    np.testing.assert_array_equal(states[2], dynamics(dynamics(x, u), u))
    same = QuadrotorDynamics(dt=0.2, substeps=2)
    assert dynamics == same and hash(dynamics) == hash(same)  # usable as a cache key
    np.testing.assert_array_equal(dynamics.hover_control, [quad.params.hover_thrust, 0.0])
    with pytest.raises(ValueError, match="u"):
        dynamics(x, np.zeros(3))


# The cost


def _positions_away_from_kinks(rng, n, margin, wall_margin):
    """Positions near the obstacles and walls (many inside the safety regions), none within 2 cm
    of a kink of the penalties (a safety circle, a wall margin line) or of an obstacle centre."""
    safe_radii = OBSTACLES[:, 2] + margin
    x_min, x_max, y_min, y_max = BOUNDS
    anchors = np.array([[2.0, 3.0], [6.0, 6.0], [x_min, 4.0], [x_max, 2.0], [3.0, y_min], [8.0, y_max]])
    out = []
    while len(out) < n:
        p = anchors[rng.integers(len(anchors))] + rng.uniform(-1.3, 1.3, size=2)
        dist = np.hypot(*(p - OBSTACLES[:, :2]).T)
        walls = np.array([p[0] - x_min, x_max - p[0], p[1] - y_min, y_max - p[1]])
        if np.all(np.abs(dist - safe_radii) > 0.02) and np.all(dist > 0.02) and np.all(np.abs(walls - wall_margin) > 0.02):
            out.append(p)
    return np.array(out)


def _random_trajectory(rng, settings):
    """States near obstacles and walls, some faster than the speed limit (none within 2 cm/s of it)."""
    horizon = settings.horizon
    states = rng.normal(size=(horizon + 1, 6))
    states[:, :2] = _positions_away_from_kinks(rng, horizon + 1, settings.obstacle_margin, settings.wall_margin)
    speeds = np.where(rng.random(horizon + 1) < 0.3, rng.uniform(5.5, 8.0, horizon + 1), rng.uniform(0.0, 4.5, horizon + 1))
    angles = rng.uniform(0, 2 * np.pi, horizon + 1)
    states[:, 3:5] = speeds[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
    controls = np.column_stack([rng.uniform(0, 9.81, horizon), rng.uniform(-0.05, 0.05, horizon)])
    return states, controls


def _cost(settings, obstacles=OBSTACLES, bounds=BOUNDS, goal=GOAL):
    return PaperCost(settings.weights, goal, QuadrotorParams().hover_thrust * np.array([1.0, 0.0]), obstacles, bounds)


def test_cost_without_penalties_is_eq14():
    settings = ILQRSettings.paper_high_cost(speed_limit=math.inf)
    rng = np.random.default_rng(2)
    states, controls = _random_trajectory(rng, settings)
    cost = _cost(settings, obstacles=None, bounds=None)
    err, du = states - GOAL, controls - cost.u_ref
    expected = 0.5 * (np.einsum("ki,ij,kj->", err[:-1], settings.Q, err[:-1]) + err[-1] @ settings.Qf @ err[-1]
                      + np.einsum("ki,ij,kj->", du, settings.R, du))
    np.testing.assert_allclose(cost.total(states, controls), expected, rtol=1e-13)
    # the obstacle factor alpha = max(0, r + margin - |p - c|)^2 adds gamma / 2 * alpha
    s0 = states.copy()
    s0[:, :2] = [50.0, 50.0]  # far from everything
    s0[3, :2] = [2.0, 3.0 + 0.7]  # 0.4 m deep into the safety disc of radius 1.1
    with_obstacle = _cost(settings, obstacles=OBSTACLES[:1], bounds=None).total(s0, controls)
    np.testing.assert_allclose(with_obstacle - cost.total(s0, controls), 0.5 * settings.gamma * 0.4**2, rtol=1e-9)
    # and a speed 1 m/s above the limit adds gamma / 2
    limited = _cost(ILQRSettings.paper_high_cost(speed_limit=5.0), obstacles=None, bounds=None)
    s1 = s0.copy()
    s1[:, 3:5] = 0.0
    s1[7, 3:5] = [3.6, 4.8]  # 6 m/s
    np.testing.assert_allclose(limited.total(s1, controls) - cost.total(s1, controls), 0.5 * settings.gamma, rtol=1e-9)


def test_cost_gradient_matches_finite_differences(settings):
    rng = np.random.default_rng(0)
    states, controls = _random_trajectory(rng, settings)
    cost = _cost(settings)
    d = cost.derivatives(states, controls)
    assert d.cost == cost.total(states, controls)
    # the penalties are exercised: states inside a safety disc, inside a wall margin, too fast
    pos = states[:, :2]
    inside_disc = (np.hypot(*(pos[:, None] - OBSTACLES[:, :2]).transpose(2, 0, 1)) < OBSTACLES[:, 2] + 0.6).any(axis=1)
    near_wall = (pos[:, 0] < BOUNDS[0] + 0.5) | (pos[:, 0] > BOUNDS[1] - 0.5) | (pos[:, 1] < 0.5) | (pos[:, 1] > BOUNDS[3] - 0.5)
    too_fast = np.linalg.norm(states[:, 3:5], axis=1) > settings.speed_limit
    assert inside_disc.sum() >= 3 and near_wall.sum() >= 3 and too_fast.sum() >= 3
    eps = 1e-6
    grad_x = np.zeros_like(states)
    for k in range(states.shape[0]):
        for i in range(6):
            plus, minus = states.copy(), states.copy()
            plus[k, i] += eps
            minus[k, i] -= eps
            grad_x[k, i] = (cost.total(plus, controls) - cost.total(minus, controls)) / (2 * eps)
    grad_u = np.zeros_like(controls)
    eps_u = 1e-2  # the cost is quadratic in the controls: central differences are exact
    for k in range(controls.shape[0]):
        for i in range(2):
            plus, minus = controls.copy(), controls.copy()
            plus[k, i] += eps_u
            minus[k, i] -= eps_u
            grad_u[k, i] = (cost.total(states, plus) - cost.total(states, minus)) / (2 * eps_u)
    np.testing.assert_allclose(d.lx, grad_x, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(d.lu, grad_u, rtol=1e-7, atol=1e-7)


def test_cost_hessian_is_exact_or_gauss_newton(settings):
    rng = np.random.default_rng(1)
    states, controls = _random_trajectory(rng, settings)
    cost = _cost(settings)
    d = cost.derivatives(states, controls)
    np.testing.assert_array_equal(d.luu, settings.R)
    # Finite differences of the exact gradient: the quadratic terms and the wall terms (linear
    # distances) have exact Hessians; for the obstacles and the speed lxx holds the Gauss-Newton term.
    eps = 1e-6
    fd = np.zeros(d.lxx.shape)
    for i in range(6):
        plus, minus = states.copy(), states.copy()
        plus[:, i] += eps
        minus[:, i] -= eps
        fd[:, :, i] = (cost.derivatives(plus, controls).lx - cost.derivatives(minus, controls).lx) / (2 * eps)
    pos = states[:, :2]
    diff = pos[:, None, :] - OBSTACLES[:, :2]
    dist = np.linalg.norm(diff, axis=-1)
    depth = np.maximum(OBSTACLES[:, 2] + settings.obstacle_margin - dist, 0.0)
    velocity = states[:, 3:5]
    speed = np.linalg.norm(velocity, axis=1)
    gauss_newton = (depth > 0).any(axis=1) | (speed > settings.speed_limit)
    np.testing.assert_allclose(d.lxx[~gauss_newton], fd[~gauss_newton], rtol=1e-6, atol=1e-2)
    assert (~gauss_newton).sum() >= 5
    expected = np.concatenate([np.broadcast_to(settings.Q, (settings.horizon, 6, 6)), settings.Qf[None]])
    x, y = pos[:, 0], pos[:, 1]
    expected[:, 0, 0] += settings.gamma * ((x < BOUNDS[0] + 0.5) + (x > BOUNDS[1] - 0.5))
    expected[:, 1, 1] += settings.gamma * ((y < BOUNDS[2] + 0.5) + (y > BOUNDS[3] - 0.5))
    unit = diff / dist[..., None]
    expected[:, :2, :2] += settings.gamma * np.einsum("kj,kja,kjb->kab", (depth > 0).astype(float), unit, unit)
    v_unit = velocity / speed[:, None]
    too_fast = (speed > settings.speed_limit)[:, None, None]
    expected[:, 3:5, 3:5] += settings.gamma * too_fast * np.einsum("ka,kb->kab", v_unit, v_unit)
    np.testing.assert_allclose(d.lxx, expected, rtol=1e-12, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(d.lxx) >= -1e-9)  # Gauss-Newton Hessians are positive semi-definite


def test_cost_validation_names_the_argument(settings):
    hover = np.array([4.905, 0.0])
    with pytest.raises(ValueError, match="goal"):
        PaperCost(settings.weights, np.zeros(5), hover)
    with pytest.raises(ValueError, match="u_ref"):
        PaperCost(settings.weights, GOAL, np.zeros(3))
    with pytest.raises(ValueError, match="u_ref"):
        PaperCost(settings.weights, GOAL, np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="weights"):
        PaperCost(settings, GOAL, hover)
    with pytest.raises(ValueError, match="obstacles"):
        PaperCost(settings.weights, GOAL, hover, obstacles=np.array([[1.0, 2.0]]))
    with pytest.raises(ValueError, match="obstacles"):
        PaperCost(settings.weights, GOAL, hover, obstacles=np.array([[1.0, 2.0, -0.5]]))
    with pytest.raises(ValueError, match="bounds"):
        PaperCost(settings.weights, GOAL, hover, bounds=(1.0, 0.0, 0.0, 1.0))
    cost = PaperCost(settings.weights, GOAL, hover)
    with pytest.raises(ValueError, match="states"):
        cost.total(np.zeros((25, 6)), np.zeros((25, 2)))
    with pytest.raises(ValueError, match="controls"):
        cost.total(np.zeros((26, 6)), np.zeros((25, 3)))


# The box-constrained QP of the backward pass


def test_box_qp_matches_brute_force_over_a_grid():
    rng = np.random.default_rng(6)
    grid = np.linspace(0.0, 1.0, 301)
    for trial in range(150):
        m = rng.normal(size=(2, 2))
        h = m @ m.T + 0.05 * np.eye(2)
        g = rng.normal(size=2) * 3
        lo, hi = -rng.uniform(0, 1, size=2), rng.uniform(0, 1, size=2)
        if trial % 5 == 0:
            lo[0] = 0.0  # a control sitting at its bound
        x_free = -np.linalg.solve(h, g)
        x = np.empty(2)
        free = _box_qp(h, g, lo, hi, x_free, x)
        assert np.all((x >= lo) & (x <= hi))
        gx, gy = np.meshgrid(lo[0] + grid * (hi[0] - lo[0]), lo[1] + grid * (hi[1] - lo[1]), indexing="ij")
        values = 0.5 * (h[0, 0] * gx**2 + 2 * h[0, 1] * gx * gy + h[1, 1] * gy**2) + g[0] * gx + g[1] * gy
        value = 0.5 * x @ h @ x + g @ x
        scale = 1.0 + np.abs(values).max()
        assert value <= values.min() + 1e-12 * scale  # no point of the box is better
        assert values.min() - value < 1e-3 * scale  # and the grid comes as close as its spacing allows
        if np.all((x_free >= lo) & (x_free <= hi)):
            np.testing.assert_allclose(x, x_free, rtol=1e-12, atol=1e-14)
        # free: inside the box, or at a bound with no gradient pushing out (box-DDP keeps its feedback)
        grad = h @ x + g
        tol = 1e-9 * (1 + np.abs(g).max())
        for i in range(2):
            if lo[i] < x[i] < hi[i]:
                assert free[i] and abs(grad[i]) < tol
            elif abs(grad[i]) > tol:
                assert not free[i]
                assert grad[i] > 0 if x[i] == lo[i] else grad[i] < 0  # KKT: the gradient pushes out


# The LQ limit: the first backward pass is the discrete Riccati recursion


def _riccati_gains(a, b, q, qf, r, horizon):
    """Finite-horizon discrete LQR gains ``K_k [2, 6]`` for ``k = 0 .. T-1``, plain numpy."""
    p, gains = qf, []
    for _ in range(horizon):
        k = -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a + b @ k)
        p = 0.5 * (p + p.T)
        gains.append(k)
    return np.array(gains[::-1])


@pytest.mark.parametrize("preset", ["paper_high_cost", "paper_low_cost"])
def test_first_backward_pass_gives_the_lqr_gains_at_hover(preset):
    """Without obstacles, walls and speed penalty, linearised at hover, the gains are LQR's."""
    settings = ILQRSettings.preset(preset, speed_limit=math.inf, max_iterations=1)
    dynamics = settings.make_dynamics()
    goal = np.array([0.02, 0.03, 0.0, 0.0, 0.0, 0.0])  # near hover: no control reaches a limit
    cost = PaperCost(settings.weights, goal, dynamics.hover_control)
    result = ilqr(cost, dynamics, np.zeros(6), hover_guess(dynamics, settings), settings.options)
    assert result.iterations == 1
    assert np.all(result.controls > dynamics.control_low) and np.all(result.controls < dynamics.control_high)
    a, b = dynamics.jacobians(np.zeros(6), dynamics.hover_control)
    expected = _riccati_gains(a, b, settings.Q, settings.Qf, settings.R, settings.horizon)
    np.testing.assert_allclose(result.gains, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


# The paper problem


@pytest.mark.parametrize("preset", ["paper_high_cost", "paper_low_cost"])
def test_paper_problem_converges_to_the_goal(preset):
    settings = ILQRSettings.preset(preset)
    dynamics = settings.make_dynamics()
    result = plan(settings, np.zeros(6), dynamics=dynamics)
    assert_valid_solution(result, settings)
    assert result.converged and result.status == "converged" and result.iterations <= 10
    assert result.cost < result.cost_history[0] and result.cost == result.cost_history[-1]
    np.testing.assert_array_equal(result.states[0], np.zeros(6))
    np.testing.assert_allclose(result.states[-1, :2], GOAL[:2], atol=0.05)
    assert np.abs(result.states[-1, 2:]).max() < 0.05
    # the plan is the rollout of its controls, and its cost is the cost of that rollout
    np.testing.assert_allclose(dynamics.rollout(np.zeros(6), result.controls), result.states, rtol=0, atol=1e-12)
    cost = PaperCost(settings.weights, GOAL, dynamics.hover_control, None, BOUNDS)
    np.testing.assert_allclose(cost.total(result.states, result.controls), result.cost, rtol=1e-12)
    assert result.collision_free and result.max_penetration == 0.0 and result.min_obstacle_clearance == math.inf
    # the thrust limit is active during take-off: the box constraints matter here
    assert np.any(result.controls[:, 0] == dynamics.params.max_thrust)


@pytest.mark.parametrize("preset", ["paper_high_cost", "paper_low_cost"])
def test_cold_start_from_hover(preset):
    """From hover the cost falls a lot but slowly, and may stop in a poorer plan: hence the tracking guess."""
    settings = ILQRSettings.preset(preset)
    dynamics = settings.make_dynamics()
    cold = plan(settings, np.zeros(6), hover_guess(dynamics, settings))
    assert_valid_solution(cold, settings)
    assert cold.converged and cold.cost < 0.2 * cold.cost_history[0]
    tracked = plan(settings, np.zeros(6))
    assert tracked.iterations < cold.iterations / 2
    assert tracked.cost <= cold.cost


def test_gains_track_the_plan(settings, dynamics, paper_plan):
    """Closed-loop tracking with the returned gains stays nearer to the plan than open loop."""
    offset = np.array([0.15, 0.0, 0.05, 0.0, 0.1, 0.0])
    low, high = dynamics.control_low, dynamics.control_high
    closed, opened = offset.copy(), offset.copy()
    err_closed, err_open = [], []
    for k in range(settings.horizon):
        u = np.clip(paper_plan.controls[k] + paper_plan.gains[k] @ (closed - paper_plan.states[k]), low, high)
        closed = dynamics(closed, u)
        opened = dynamics(opened, paper_plan.controls[k])
        err_closed.append(np.linalg.norm(closed[:2] - paper_plan.states[k + 1, :2]))
        err_open.append(np.linalg.norm(opened[:2] - paper_plan.states[k + 1, :2]))
    assert max(err_closed) < 0.5
    assert err_closed[-1] < 0.1 * err_open[-1]


def test_substeps_are_used_consistently():
    settings = ILQRSettings.paper_low_cost(substeps=2, horizon=15)
    dynamics = settings.make_dynamics()
    result = plan(settings, np.array([0.0, 1.0, 0, 0, 0, 0]), goal=np.array([2.0, 3.0, 0, 0, 0, 0]))
    assert_valid_solution(result, settings)
    assert result.converged
    np.testing.assert_allclose(dynamics.rollout(result.states[0], result.controls), result.states, rtol=0, atol=1e-12)


# Obstacles


@pytest.mark.parametrize("x0", [np.array([0.0, 4.5, 0, 0, 0, 0]), np.array([-1.0, 4.6, 0, 0, 0, 0])])
def test_plan_avoids_an_obstacle_across_the_way(settings, x0):
    center, radius = OBSTACLE[0, :2], OBSTACLE[0, 2]
    line = x0[:2] + np.linspace(0, 1, 200)[:, None] * (GOAL[:2] - x0[:2])
    assert np.linalg.norm(line - center, axis=1).min() < radius  # the straight way crosses the obstacle
    result = plan(settings, x0, obstacles=OBSTACLE)
    assert_valid_solution(result, settings)
    assert result.converged
    distance = np.linalg.norm(result.states[:, :2] - center, axis=1)
    assert result.min_obstacle_clearance >= settings.obstacle_margin - 0.05  # at most 5 cm into the margin
    assert result.collision_free
    np.testing.assert_allclose(result.min_obstacle_clearance, distance.min() - radius)
    np.testing.assert_allclose(result.max_penetration, max(0.0, radius + settings.obstacle_margin - distance.min()))
    np.testing.assert_allclose(result.states[-1, :2], GOAL[:2], atol=0.05)


def test_obstacle_changes_the_plan(settings):
    x0 = np.array([0.0, 4.5, 0, 0, 0, 0])
    free = plan(settings, x0)
    assert np.linalg.norm(free.states[:, :2] - OBSTACLE[0, :2], axis=1).min() < OBSTACLE[0, 2]
    # with extra columns (an attenuation coefficient) ignored
    avoided = plan(settings, x0, obstacles=np.array([[1.0, 5.0, 0.5, 1.5]]))
    assert avoided.collision_free and avoided.cost > free.cost


def test_speed_limit_keeps_the_flight_between_plan_points_out_of_obstacles(settings, dynamics):
    """A fast straight flight past an obstacle: the continuous flight, not only the plan points, stays clear."""
    x0, goal = np.array([0.0, 5.0, 0, 0, 0, 0]), np.array([9.5, 5.0, 0, 0, 0, 0])
    obstacles = np.array([[4.5, 5.6, 0.5]])
    result = plan(settings, x0, obstacles=obstacles, goal=goal)
    speeds = np.linalg.norm(result.states[:, 3:5], axis=1)
    assert speeds.max() < settings.speed_limit + 0.3
    fine = QuadrotorDynamics(dynamics.params, dt=settings.dt / 20)  # 20 checks per plan step
    state, closest = x0.copy(), np.inf
    for control in result.controls:
        for _ in range(20):
            state = fine(state, control)
            closest = min(closest, np.hypot(*(state[:2] - obstacles[0, :2])) - obstacles[0, 2])
    assert closest > 0.3
    fast = plan(ILQRSettings.paper_high_cost(speed_limit=math.inf), x0, obstacles=obstacles, goal=goal)
    assert np.linalg.norm(fast.states[:, 3:5], axis=1).max() > speeds.max()  # the limit is what slowed it


def test_goal_inside_obstacle(settings):
    goal = np.array([1.0, 5.0, 0, 0, 0, 0])  # the obstacle's centre
    result = plan(settings, np.zeros(6), obstacles=OBSTACLE, goal=goal)
    assert_valid_solution(result, settings)
    assert result.collision_free and result.min_obstacle_clearance > 0.0  # stops at the safety disc
    assert np.linalg.norm(result.states[-1, :2] - goal[:2]) < 0.5 + 0.6 + 0.1


# Robustness and input handling


def test_random_start_states_stay_within_limits():
    settings = ILQRSettings.paper_high_cost(max_iterations=15)
    rng = np.random.default_rng(5)
    for _ in range(6):
        x0 = np.r_[rng.uniform(-4, 9), rng.uniform(0, 9), rng.normal(0, 0.5), rng.normal(0, 1.5, 2), rng.normal(0, 2)]
        goal = np.r_[rng.uniform(-4, 9), rng.uniform(0, 9), 0, 0, 0, 0]
        result = plan(settings, x0, obstacles=OBSTACLE, goal=goal)
        assert_valid_solution(result, settings)
        assert len(result.cost_history) >= 2 and result.iterations <= 15
        assert result.status in ("converged", "max_iterations", "regularization_limit")


@pytest.mark.parametrize("goal", [np.array([100.0, 100.0, 0, 0, 0, 0]), np.array([-60.0, -20.0, 1.0, 0, 0, 0])])
def test_unreachable_goal(goal):
    settings = ILQRSettings.paper_high_cost(max_iterations=15)
    result = plan(settings, np.array([0.0, 2.0, 0, 0, 0, 0]), goal=goal)
    assert_valid_solution(result, settings)
    assert result.cost < result.cost_history[0]


@pytest.mark.parametrize(
    "x0, goal",
    [
        (np.array([np.nan, 0, 0, 0, 0, 0]), GOAL),
        (np.array([0, 0, 0, np.inf, 0, 0]), GOAL),
        (np.zeros(6), np.array([5.0, np.nan, 0, 0, 0, 0])),
    ],
)
def test_non_finite_problem_gives_flagged_hover_plan(settings, dynamics, x0, goal):
    result = plan(settings, x0, hover_guess(dynamics, settings), obstacles=OBSTACLE, goal=goal)
    assert_valid_solution(result, settings)
    assert not result.converged and result.status == "invalid_input"
    np.testing.assert_array_equal(result.controls, hover_guess(dynamics, settings))
    np.testing.assert_array_equal(result.gains, 0.0)
    assert np.isfinite(result.cost)
    # the tracking guess of such a problem is the hover guess too
    np.testing.assert_array_equal(tracking_guess(dynamics, settings, x0, goal), hover_guess(dynamics, settings))


def test_non_finite_guess_is_replaced_and_flagged(settings, dynamics):
    hover = hover_guess(dynamics, settings)
    from_hover = plan(settings, np.zeros(6), hover)
    bad = hover.copy()
    bad[3, 1] = np.nan
    result = plan(settings, np.zeros(6), bad)
    assert_valid_solution(result, settings)
    assert not result.converged and result.status == "invalid_guess"
    np.testing.assert_array_equal(result.controls, from_hover.controls)  # optimised from hover
    both = plan(settings, np.zeros(6), np.stack([bad, np.full_like(bad, np.inf)]))
    assert_valid_solution(both, settings)
    assert not both.converged


def test_absurd_state_does_not_raise(settings, dynamics):
    result = plan(settings, np.array([1e200, 0, 0, 0, 0, 0]), hover_guess(dynamics, settings))
    assert np.all(np.isfinite(result.states)) and np.all(np.isfinite(result.controls))
    assert not result.converged and not np.isnan(result.cost)


def test_bad_arguments_raise_naming_the_argument(settings, dynamics):
    cost = PaperCost(settings.weights, GOAL, dynamics.hover_control)
    guess = hover_guess(dynamics, settings)
    with pytest.raises(ValueError, match="controls"):
        ilqr(cost, dynamics, np.zeros(6), np.zeros((10, 3)))
    with pytest.raises(ValueError, match="controls"):
        ilqr(cost, dynamics, np.zeros(6), np.zeros((1, 2, 10, 2)))
    with pytest.raises(ValueError, match="controls"):
        ilqr(cost, dynamics, np.zeros(6), np.zeros((0, 10, 2)))
    with pytest.raises(ValueError, match="x0"):
        ilqr(cost, dynamics, np.zeros(5), guess)
    with pytest.raises(ValueError, match="cost"):
        ilqr(lambda x, u, t: 0.0, dynamics, np.zeros(6), guess)
    with pytest.raises(ValueError, match="dynamics"):
        ilqr(cost, PlanarQuadrotor(), np.zeros(6), guess)
    with pytest.raises(ValueError, match="options"):
        ilqr(cost, dynamics, np.zeros(6), guess, settings)
    with pytest.raises(ValueError, match="goal"):
        tracking_guess(dynamics, settings, np.zeros(6), np.zeros(2))
    with pytest.raises(ValueError, match="steps_flown"):
        warm_start(dynamics, settings, np.zeros(6), ilqr(cost, dynamics, np.zeros(6), guess), -1)


def test_same_inputs_give_identical_outputs(settings, dynamics):
    x0 = np.array([0.0, 4.5, 0, 0, 0, 0])
    guesses = replan_guesses(dynamics, settings, x0, GOAL, obstacles=OBSTACLE)
    first, second = (plan(settings, x0, guesses, obstacles=OBSTACLE) for _ in range(2))
    for f in dataclasses.fields(ILQRSolution):
        np.testing.assert_array_equal(getattr(first, f.name), getattr(second, f.name))


# Several problems at once


def _batch_problems(settings, dynamics, n, seed=3):
    """``n`` varied problems: random starts and goals, 0-2 obstacles, 1-4 guesses, one with a NaN
    start (a flagged hover plan) and one of another horizon (solved alone)."""
    rng = np.random.default_rng(seed)
    costs, x0s, guesses = [], [], []
    for i in range(n):
        x0 = np.concatenate([rng.uniform([-2, 1], [2, 6]), rng.normal(0, [0.2, 1.0, 1.0, 0.5])])
        goal = np.concatenate([rng.uniform([3, 2], [8, 8]), np.zeros(4)])
        obstacles = OBSTACLES[: i % 3]
        g = replan_guesses(dynamics, settings, x0, goal, obstacles=obstacles)
        g = g[: 1 + i % len(g)]
        if i == 1:
            x0[0] = np.nan
        if i == 2:
            g = g[:, :10]
        costs.append(PaperCost(settings.weights, goal, dynamics.hover_control, obstacles, BOUNDS))
        x0s.append(x0)
        guesses.append(g)
    return costs, x0s, guesses


@pytest.mark.parametrize("n", [1, 3, PARALLEL_SOLVES + 5])
def test_batch_equals_one_problem_at_a_time(settings, dynamics, n):
    """ilqr_batch is ilqr of each problem, bit for bit, in the serial and the parallel build."""
    costs, x0s, guesses = _batch_problems(settings, dynamics, n)
    batch = ilqr_batch(costs, dynamics, x0s, guesses, settings.options)
    assert len(batch) == n
    for cost, x0, g, result in zip(costs, x0s, guesses, batch):
        alone = ilqr(cost, dynamics, x0, g, settings.options)
        for f in dataclasses.fields(ILQRSolution):
            np.testing.assert_array_equal(getattr(result, f.name), getattr(alone, f.name), err_msg=f.name)
    if n > 1:
        assert batch[1].status == "invalid_input" and batch[2].controls.shape == (10, 2)


def test_batch_refuses_bad_problems_naming_them(settings, dynamics):
    costs, x0s, guesses = _batch_problems(settings, dynamics, 3)
    assert ilqr_batch([], dynamics, [], []) == []
    with pytest.raises(ValueError, match="one entry per problem, got 3, 2 and 3"):
        ilqr_batch(costs, dynamics, x0s[:2], guesses)
    with pytest.raises(ValueError, match="problem 2: x0"):
        ilqr_batch(costs, dynamics, x0s[:2] + [np.zeros(5)], guesses)
    with pytest.raises(ValueError, match="problem 0: cost must be a PaperCost"):
        ilqr_batch([None] + costs[1:], dynamics, x0s, guesses)
    with pytest.raises(ValueError, match="dynamics"):
        ilqr_batch(costs, PlanarQuadrotor(), x0s, guesses)


# Several guesses


def test_several_guesses_return_the_best_independently(settings, dynamics):
    x0 = np.array([0.0, 4.5, 0, 0, 0, 0])
    rng = np.random.default_rng(7)
    guesses = np.stack([
        hover_guess(dynamics, settings),
        tracking_guess(dynamics, settings, x0, GOAL),
        dynamics.hover_control + rng.normal(0, [1.0, 0.02], size=(settings.horizon, 2)),
    ])
    exhaustive = dataclasses.replace(settings, prune_guesses=False)
    batched = plan(exhaustive, x0, guesses, obstacles=OBSTACLE)
    singles = [plan(settings, x0, g, obstacles=OBSTACLE) for g in guesses]
    assert batched.guess_index == int(np.argmin([r.cost for r in singles]))
    np.testing.assert_array_equal(batched.guess_costs, [r.cost for r in singles])

    def assert_same(a, b):
        for name in ("states", "controls", "gains", "cost_history"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.cost, a.iterations, a.converged, a.status) == (b.cost, b.iterations, b.converged, b.status)

    assert_same(batched, singles[batched.guess_index])
    assert batched.cost == min(batched.guess_costs)
    # pruning stops the guesses that fell behind a converged one; the returned one is the same
    pruned = plan(settings, x0, guesses, obstacles=OBSTACLE)
    assert pruned.converged
    assert_same(pruned, singles[pruned.guess_index])
    assert pruned.cost == min(pruned.guess_costs) and pruned.cost >= batched.cost
    np.testing.assert_allclose(pruned.cost, batched.cost, rtol=1e-3)
