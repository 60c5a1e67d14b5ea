"""The iLQR planner's initial guesses (baselines.guesses): tracking, warm start, the hover LQR gain, detours."""

import numpy as np
import pytest

from baselines.guesses import detour_guess, detour_waypoints, hover_guess, hover_lqr_gain, replan_guesses, tracking_guess, warm_start
from baselines.ilqr import ILQRSettings
from helpers import GOAL, OBSTACLE, assert_valid_solution, plan


def test_tracking_guess_is_within_limits_and_a_good_cold_start(settings, dynamics, paper_plan):
    guess = tracking_guess(dynamics, settings, np.zeros(6), GOAL)
    assert guess.shape == (settings.horizon, 2)
    assert np.all(guess >= dynamics.control_low) and np.all(guess <= dynamics.control_high)
    cold = plan(settings, np.zeros(6), hover_guess(dynamics, settings))
    assert paper_plan.iterations < cold.iterations


@pytest.mark.parametrize("steps", [1, 5])
def test_warm_start_replans_in_few_iterations(settings, dynamics, paper_plan, steps):
    x1 = paper_plan.states[steps]
    result = plan(settings, x1, warm_start(dynamics, settings, x1, paper_plan, steps))
    assert_valid_solution(result, settings)
    assert result.converged and result.iterations <= 3
    np.testing.assert_allclose(result.states[-1, :2], GOAL[:2], atol=0.05)


def test_warm_start_from_a_perturbed_state(settings, dynamics, paper_plan):
    rng = np.random.default_rng(8)
    x1 = paper_plan.states[1] + 0.2 * rng.normal(size=6)
    guess = warm_start(dynamics, settings, x1, paper_plan, 1)
    assert np.all(guess >= dynamics.control_low) and np.all(guess <= dynamics.control_high)
    result = plan(settings, x1, guess)
    assert_valid_solution(result, settings)
    cold = plan(settings, x1, hover_guess(dynamics, settings))
    assert result.converged and result.iterations <= 4 and result.iterations < cold.iterations / 2
    # past the previous horizon the hover LQR holds the plan's end
    end = paper_plan.states[-1].copy()
    end[2:] = 0.0
    held = warm_start(dynamics, settings, end, paper_plan, settings.horizon)
    np.testing.assert_array_equal(held, hover_guess(dynamics, settings))


def test_hover_lqr_gain_stabilises_hover_anywhere_and_is_cached(settings, dynamics):
    gain = hover_lqr_gain(dynamics, settings)
    assert gain is hover_lqr_gain(dynamics, settings) and not gain.flags.writeable
    assert hover_lqr_gain(settings.make_dynamics(), settings) is gain  # equal dynamics share the entry
    # and equal settings built apart (every expert builds its own) share it too
    assert hover_lqr_gain(settings.make_dynamics(), ILQRSettings.paper_high_cost()) is hover_lqr_gain(dynamics, ILQRSettings.paper_high_cost())
    for position in ([0.0, 0.0], [2.0, 3.0], [-4.0, 9.0]):
        a, b = dynamics.jacobians(np.array([*position, 0, 0, 0, 0]), dynamics.hover_control)
        assert np.abs(np.linalg.eigvals(a + b @ gain)).max() < 1.0  # one gain serves every position
    # it is the optimum: no perturbation of it lowers the infinite-horizon cost of a disturbance
    a, b = dynamics.jacobians(np.zeros(6), dynamics.hover_control)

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
    other = hover_lqr_gain(dynamics, ILQRSettings.paper_low_cost())
    assert not np.allclose(other, gain)


def test_detour_waypoints_beside_the_first_blocking_obstacle():
    margin = 0.6
    position, goal = np.array([0.0, 5.0]), np.array([10.0, 5.0])
    obstacles = np.array([[6.0, 5.2, 0.5], [3.0, 4.7, 0.4], [5.0, 9.0, 0.5], [-2.0, 5.0, 0.5]])
    points = detour_waypoints(position, goal, obstacles, margin)
    # the one at x = 3 blocks first; the one at x = 6 later; y = 9 is off the way; x = -2 behind
    np.testing.assert_allclose(points, [[3.0, 4.7 + 0.4 + margin + 0.5], [3.0, 4.7 - 0.4 - margin - 0.5]])
    assert detour_waypoints(position, goal, obstacles[2:], margin).shape == (0, 2)
    assert detour_waypoints(position, goal, None, margin).shape == (0, 2)
    assert detour_waypoints(position, position, obstacles, margin).shape == (0, 2)
    assert detour_waypoints(np.array([np.nan, 0.0]), goal, obstacles, margin).shape == (0, 2)
    with pytest.raises(ValueError, match="obstacle_margin must be a number"):
        detour_waypoints(position, goal, obstacles, np.array([margin]))


def test_replan_guesses_in_order(settings, dynamics, paper_plan):
    x0 = np.array([0.0, 4.5, 0, 0, 0, 0])
    guesses = replan_guesses(dynamics, settings, x0, GOAL, previous=paper_plan, steps_flown=2, obstacles=OBSTACLE)
    waypoints = detour_waypoints(x0[:2], GOAL[:2], OBSTACLE, settings.obstacle_margin)
    assert guesses.shape == (4, settings.horizon, 2) and len(waypoints) == 2
    np.testing.assert_array_equal(guesses[0], tracking_guess(dynamics, settings, x0, GOAL))
    np.testing.assert_array_equal(guesses[1], warm_start(dynamics, settings, x0, paper_plan, 2))
    for guess, waypoint in zip(guesses[2:], waypoints):
        np.testing.assert_array_equal(guess, detour_guess(dynamics, settings, x0, waypoint, GOAL))
        assert np.all(guess >= dynamics.control_low) and np.all(guess <= dynamics.control_high)
    # a detour flies past its waypoint: halfway through, the drone is nearer to it than at the start
    half = dynamics.rollout(x0, guesses[2])[settings.horizon // 2]
    assert np.linalg.norm(half[:2] - waypoints[0]) < np.linalg.norm(x0[:2] - waypoints[0])
    assert replan_guesses(dynamics, settings, x0, GOAL, obstacles=OBSTACLE, detours=False).shape == (1, settings.horizon, 2)


def test_the_hover_gain_cache_is_shared_by_threads(monkeypatch):
    import sys
    import threading

    from baselines import guesses

    monkeypatch.setattr(guesses, "_HOVER_GAINS", {})
    monkeypatch.setattr(guesses, "_HOVER_GAINS_KEPT", 8)
    errors = []
    dynamics = ILQRSettings.paper_high_cost().make_dynamics()

    def work(offset):
        try:
            for k in range(12):
                settings = ILQRSettings.paper_high_cost(R=0.1 + 0.001 * (k + 12 * offset))
                gain = hover_lqr_gain(dynamics, settings)
                assert gain.shape == (2, 6) and not gain.flags.writeable
        except Exception as e:  # noqa: BLE001 (the test reports whatever a thread hit)
            errors.append(repr(e))

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible, so that a race shows
    try:
        threads = [threading.Thread(target=work, args=(t,)) for t in range(4)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        sys.setswitchinterval(interval)
    assert errors == [] and len(guesses._HOVER_GAINS) <= 8
