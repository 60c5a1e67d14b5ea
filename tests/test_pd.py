"""baselines.pd: the PD law is stable under the env's zero-order hold, eq. 12's printed moment sign is not."""

import gymnasium as gym
import numpy as np
import pytest

from baselines import PDExpert, PDGains, pd_control
from drone_rad_env import PlanarQuadrotor, QuadrotorParams


CONTROL_PERIOD = 0.1  # the env's control period [s], the zero-order hold of every action


PHYSICS_SUBSTEPS = 2  # the env's RK4 substeps per control period


def pd_closed_loop(quad, goal, flip_moment=False, period=CONTROL_PERIOD):
    """One env step of the PD law: ``s -> step(s, pd_control(s, goal), 0.1 s, 2 substeps)``."""

    def step(state):
        control = pd_control(state, goal, quad.params)
        if flip_moment:  # eq. 12 with the sign as printed
            control = control * np.array([1.0, -1.0])
        return quad.step(state, control, period, PHYSICS_SUBSTEPS)

    return step


def jacobian(f, x, h=1e-6):
    """Central finite differences of ``f`` at ``x``."""
    columns = []
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = h
        columns.append((f(x + dx) - f(x - dx)) / (2 * h))
    return np.stack(columns, axis=1)


def test_pd_closed_loop_is_stable_and_the_printed_moment_sign_is_not():
    quad = PlanarQuadrotor(QuadrotorParams())
    goal = np.array([2.0, 3.0])
    hover = np.array([*goal, 0.0, 0.0, 0.0, 0.0])
    step = pd_closed_loop(quad, goal)
    np.testing.assert_allclose(step(hover), hover, atol=1e-12)  # hover at the goal is a fixed point

    moduli = np.abs(np.linalg.eigvals(jacobian(step, hover)))
    assert moduli.max() < 1.0, moduli
    assert moduli.max() < 0.99  # with a margin: not marginally stable

    # A small perturbation from hover decays.
    state = hover + np.array([0.2, -0.15, 0.05, 0.1, -0.1, 0.3])
    initial = np.linalg.norm(state - hover)
    norms = []
    for _ in range(300):  # 30 s
        state = step(state)
        norms.append(np.linalg.norm(state - hover))
    assert max(norms) < 5 * initial
    assert norms[-1] < 1e-4 * initial

    # Eq. 12 as printed (the opposite moment sign) makes the attitude loop, and so the whole loop, unstable.
    flipped = pd_closed_loop(quad, goal, flip_moment=True)
    np.testing.assert_allclose(flipped(hover), hover, atol=1e-12)
    flipped_moduli = np.abs(np.linalg.eigvals(jacobian(flipped, hover)))
    assert flipped_moduli.max() > 1.0, flipped_moduli


def test_the_hold_radius_is_the_closed_loops_own():
    """``PDGains.hold_radius`` (the loop linearised about hover, discretised exactly) against the
    spectral radius of the env's own step under the PD law, linearised by finite differences, on
    either side of the longest stable hold."""
    quad, gains = PlanarQuadrotor(QuadrotorParams()), PDGains()
    goal = np.array([2.0, 3.0])
    hover = np.array([*goal, 0.0, 0.0, 0.0, 0.0])
    longest = gains.longest_stable_hold()
    assert 0.21 < longest < 0.22
    for period in (0.02, 0.1, 0.2, 0.21, 0.23, 0.3):
        whole = np.abs(np.linalg.eigvals(jacobian(pd_closed_loop(quad, goal, period=period), hover))).max()
        assert gains.hold_radius(period) == pytest.approx(whole, abs=1e-4), period
        assert (whole < 1.0) == (period < longest), (period, whole)


def test_the_pd_expert_refuses_a_hold_its_law_cannot_survive():
    """A 0.3 s hold flung 19 of 20 PD drones out of an empty arena; the iLQR experts refuse it too."""
    env = gym.make("DroneRad-v7", control_period=0.3, measurement_interval=1.2)
    with pytest.raises(ValueError, match=r"unstable under the env's 0.3 s hold .* hold at most 0.216 s"):
        PDExpert(env)
    PDExpert(gym.make("DroneRad-v7", control_period=0.2, measurement_interval=1.0))  # within the hold


def test_the_pd_law_clips_its_thrust_to_the_range_the_action_gives():
    """A heavy drone (thrust-to-weight 1.1): the action reaches hover +- 0.98 N, and the law's
    thrust stays within it (it clipped at [0, F_max] before: 5.2 N asked, 7.8 N flown)."""
    params = QuadrotorParams(mass=0.9)
    low, high = params.control_low[0], params.control_high[0]
    assert (low, high) == pytest.approx((0.9 * 9.81 - 0.981, 9.81))
    for goal in ([0.0, 1.0], [0.0, 9.0], [5.0, 5.0]):
        thrust = pd_control(np.array([0.0, 5.0, 0.0, 0.0, 0.0, 0.0]), np.array(goal), params)[0]
        assert low <= thrust <= high
