"""baselines.replanning, Algorithm 1 as the PD and iLQR experts run it: captures, scalar = vector, the stop
criterion, and the observations and arguments the experts refuse."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from baselines import ILQRExpert, ILQRSettings, InfoExpert, OracleExpert, PDExpert, PDGains
from baselines.ilqr import PARALLEL_SOLVES
from helpers import fly


EXPERTS = {
    "PD": lambda env: PDExpert(env),
    "iLQR high cost": lambda env: ILQRExpert(env, settings=ILQRSettings.paper_high_cost()),
    "iLQR low cost": lambda env: ILQRExpert(env, settings=ILQRSettings.paper_low_cost()),
}


# -- the paper's set-up --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(EXPERTS))
def test_experts_capture_the_source_on_paper_open_without_noise(name):
    env = gym.make("DroneRad-v7", scenario="paper_open", noise="none")
    info, steps = fly(env, EXPERTS[name](env))
    assert info["is_success"], f"{name}: {info['cause']} after {steps} steps"
    assert info["cause"] == "capture"
    assert info["distance"] <= env.unwrapped.config.capture_radius
    assert steps < env.spec.max_episode_steps


def test_an_expert_held_off_a_loose_estimate_by_an_obstacle_sweeps_on():
    # DroneRad-v7, tier weak, seed 1,000,049 (a scene of the benchmark): from 9 s on the estimate,
    # (2.65, 3.61), lies inside an obstacle's safety disc and its 90 % radius stays near 3 m; the
    # iLQR expert hovered at the disc's edge, reading the same point, until the time limit. Held
    # there with a loose posterior, it now sweeps on and captures (in 7.7 s).
    env = gym.make("DroneRad-v7", tier="weak")
    expert = ILQRExpert(env)
    obs, _ = env.reset(seed=1_000_049)
    for step in range(env.spec.max_episode_steps):
        obs, _, terminated, truncated, info = env.step(expert.predict(obs)[0])
        if terminated or truncated:
            break
    assert info["cause"] == "capture", (info["cause"], step)
    assert step < 150


def test_an_estimate_where_a_faint_reading_was_taken_already_is_no_lead():
    # A weak source's broad posterior puts its maximum on the prior's edge and moves it from corner
    # to corner as readings come in (DroneRad-v7, tier weak, seeds 1,000,017 and 1,000,105 of the
    # benchmark: the iLQR expert timed out flying between corners it had read already). An
    # estimate within half a sweep step of a faint reading taken before is no lead: the expert
    # sweeps on toward the point farthest from its readings. Where the reading there was not
    # faint, or the estimate is reliable, the estimate stays the goal.
    env = gym.make("DroneRad-v7", tier="weak")
    expert = ILQRExpert(env)
    obs, _ = env.reset(seed=3)
    frame = expert.view.frame(obs)
    expert.act(frame)
    slots = np.array([0])
    visited = frame.state[0, :2] + np.array([3.0, 0.0])  # a place read before, 3 m from the drone
    expert._reading_positions[0, 1] = visited
    moved = dataclasses.replace(frame, estimate=(visited + 0.4)[None], estimate_reliable=np.array([False]))
    for faint in (True, False):
        expert._reading_faint[0, 1] = faint
        target = expert._target(slots, moved)[0]
        if faint:  # a sweep step: exploration_step toward the point farthest from the readings
            assert np.linalg.norm(target - moved.estimate[0]) > 1.0
            assert np.linalg.norm(target - frame.state[0, :2]) == pytest.approx(expert.exploration_step)
        else:
            np.testing.assert_array_equal(target, moved.estimate[0])
    expert._reading_faint[0, 1] = True
    reliable = dataclasses.replace(moved, estimate_reliable=np.array([True]))
    np.testing.assert_array_equal(expert._target(slots, reliable)[0], moved.estimate[0])


# -- scalar and vector envs ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["PD", "iLQR high cost"])
def test_experts_act_the_same_in_the_scalar_and_the_vector_env(name):
    seed, n, steps = 7, PARALLEL_SOLVES + 1, 40  # (the iLQR's replans of every row at once: ilqr_batch's parallel build)
    make = EXPERTS[name]
    vec_env = gym.make_vec("DroneRad-v7", num_envs=n)
    scalar_envs = [gym.make("DroneRad-v7") for _ in range(n)]
    vec_expert, scalar_experts = make(vec_env), [make(env) for env in scalar_envs]
    vec_obs, _ = vec_env.reset(seed=seed)
    scalar_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(scalar_envs)]
    for _ in range(steps):
        np.testing.assert_allclose(vec_obs, np.stack(scalar_obs), rtol=0, atol=1e-6)
        vec_action, _ = vec_expert.predict(vec_obs)
        scalar_action = [expert.predict(obs)[0] for expert, obs in zip(scalar_experts, scalar_obs)]
        assert vec_action.shape == (n, 2) and scalar_action[0].shape == (2,)
        np.testing.assert_allclose(vec_action, np.stack(scalar_action), rtol=0, atol=1e-6)
        vec_obs, _, terminated, truncated, _ = vec_env.step(vec_action)
        results = [env.step(action) for env, action in zip(scalar_envs, scalar_action)]
        scalar_obs = [r[0] for r in results]
        np.testing.assert_array_equal(terminated, [r[2] for r in results])
        if terminated.any():  # the vector env restarts an ended one at the next step, the scalar env at reset
            break
    assert np.any(vec_action != 0.0)
    vec_env.close()


@pytest.mark.parametrize("make", [PDExpert, ILQRExpert, InfoExpert], ids=["PD", "iLQR", "Info"])
def test_predict_twice_on_one_observation_acts_the_same_and_flies_the_same(make):
    # a second call on one step (to render it, to log it) must not advance the plan or set the goal again
    # (it did: the expert counted calls, not steps, and a second call at a reading replanned as if the
    # readings had come twice)
    env_once, env_twice = gym.make_vec("DroneRad-v7", num_envs=2), gym.make_vec("DroneRad-v7", num_envs=2)
    once, twice = make(env_once), make(env_twice)
    obs_once, _ = env_once.reset(seed=3)
    obs_twice, _ = env_twice.reset(seed=3)
    for _ in range(35):
        action = once.predict(obs_once)[0]
        first, second = twice.predict(obs_twice)[0], twice.predict(obs_twice)[0]
        np.testing.assert_array_equal(first, second)
        np.testing.assert_array_equal(action, first)
        obs_once = env_once.step(action)[0]
        obs_twice = env_twice.step(first)[0]
    np.testing.assert_array_equal(once.goal, twice.goal)
    env_once.close()
    env_twice.close()


def test_an_expert_stepped_past_the_time_limit_flies_on_as_before_it():
    # a scalar env steps on past its limit, where every observation's time left is 0: each is a new step
    # (not a repeat of the last), so the expert flies on as if the limit were farther
    env = gym.make("DroneRad-v7")
    time_left = env.unwrapped.layout.time_start
    past, within = ILQRExpert(env), ILQRExpert(env)
    obs, _ = env.reset(seed=2)
    for step in range(45):
        seen = obs.copy()
        if step >= 15:
            seen[time_left] = 0.0
        action = within.predict(obs)[0]
        np.testing.assert_array_equal(past.predict(seen)[0], action)
        obs = env.step(action)[0]
    np.testing.assert_array_equal(past.goal, within.goal)


# -- the stop criterion of Algorithm 1 -----------------------------------------------------------------------


def test_stop_criterion_is_reported_during_the_approach_on_paper_open():
    """``|x_cur - x_g| <= epsilon`` and ``|x_g - x_gp| <= delta`` with a reliable estimate, at a reading.

    With the default 0.5 m capture radius the episode ends by capture before this stricter test
    holds, so the approach is continued with a 0.1 m capture radius.
    """
    env = gym.make("DroneRad-v7", scenario="paper_open", noise="none", capture_radius=0.1)
    expert = PDExpert(env)
    obs, info = env.reset(seed=0)
    met = []
    while True:
        action, _ = expert.predict(obs)
        if expert.stop_criterion_met[0]:
            goal = expert.goal[0]
            met.append((info["new_reading"], np.linalg.norm(env.unwrapped.state[:2] - goal), info["estimate_reliable"]))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert info["is_success"]
    assert met, "the stop criterion never held"
    first_reading, distance, reliable = met[0]
    assert first_reading and reliable  # it is tested when a reading arrives, with a reliable estimate
    assert distance <= expert.epsilon
    np.testing.assert_allclose(expert.goal[0], env.unwrapped.scenario.source, atol=0.5)


# -- observations and argument checks ------------------------------------------------------------------------


def test_experts_refuse_observations_that_are_not_the_environments_own():
    env = gym.wrappers.NormalizeObservation(gym.make("DroneRad-v7"))
    expert = ILQRExpert(env)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match="NormalizeObservation"):
        expert.predict(obs)


def test_experts_refuse_observations_that_are_not_real_numbers_or_not_flat():
    env = gym.make("DroneRad-v7")
    obs, _ = env.reset(seed=0)
    belief_map = gym.make("DroneRad-v7", observation="belief_map")
    observation, _ = belief_map.reset(seed=0)
    for make in (PDExpert, ILQRExpert, InfoExpert):
        expert = make(env)
        for bad in (obs + 0j, obs.astype(str), obs > 0):
            with pytest.raises(ValueError, match="real numbers"):
                expert.predict(bad)
        with pytest.raises(ValueError, match=r"dict with keys \['belief', 'features'\].*needs the flat observation"):
            make(belief_map).predict(observation)
        assert make(belief_map).predict(observation["features"])[0].shape == (2,)  # the same layout as the flat one


def test_bad_arguments_raise_value_errors_that_name_them():
    env = gym.make("DroneRad-v7")
    for name in ("epsilon", "delta", "exploration_step", "wall_margin", "obstacle_margin"):
        with pytest.raises(ValueError, match=name):
            PDExpert(env, **{name: -1.0})
        with pytest.raises(ValueError, match=name):
            ILQRExpert(env, **{name: float("nan")})
    with pytest.raises(ValueError, match="kp_x"):
        PDExpert(env, gains=PDGains(kp_x=0.0))
    with pytest.raises(ValueError, match="dt"):
        ILQRExpert(env, settings=ILQRSettings.paper_high_cost(dt=0.15))  # not a multiple of the 0.1 s period
    with pytest.raises(ValueError, match="dt"):
        ILQRExpert(env, settings=ILQRSettings.paper_high_cost(dt=0.05))  # shorter than one control period
    with pytest.raises(ValueError, match="DroneRad"):
        PDExpert(gym.make("CartPole-v1"))
    for name in ("reach", "progress_weight", "spread_weight", "estimate_weight", "tight_radius"):
        with pytest.raises(ValueError, match=name):
            InfoExpert(env, **{name: -1.0})
        assert getattr(InfoExpert(env, **{name: np.float32(0.5)}), name) == 0.5  # numpy's numbers are numbers
    assert ILQRExpert(env, epsilon=np.float32(0.25)).epsilon == 0.25
    with pytest.raises(ValueError, match="cells must be an integer >= 2"):
        InfoExpert(env, cells=1.5)
    with pytest.raises(ValueError, match="gains must be a PDGains, got dict"):
        PDExpert(env, gains={"kp_x": 1.0})
    with pytest.raises(ValueError, match="PDGains.max_tilt must be below pi/2"):
        PDGains(max_tilt=2.0)
    with pytest.raises(ValueError, match="detours must be a bool, got 'no'"):
        ILQRExpert(env, detours="no")

    obs, _ = env.reset(seed=0)
    for expert in (PDExpert(env), ILQRExpert(env), InfoExpert(env), OracleExpert(env)):
        size = obs.shape[0]
        for bad in (obs[:-1], np.zeros((2, size + 1)), np.zeros((2, 3, size)), obs[None, :, None]):
            with pytest.raises(ValueError, match=rf"shape \[n, {size}\]"):
                expert.predict(bad)
        with pytest.raises(ValueError, match="finite"):
            expert.predict(np.full(size, np.nan))
        action, _ = expert.predict(obs)  # still usable after the errors
        assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)


def test_safe_goal_keeps_goals_inside_the_margins_and_outside_every_safety_disc():
    """Random goals, many inside an obstacle's safety disc or past the walls (an empty slot
    beside it): a goal clear of the disc is the goal clipped to the wall margins; one inside it
    lands on the disc's edge, on the ray from the centre through the clipped goal."""
    env = gym.make("DroneRad-v7")
    env.reset(seed=0)
    expert = PDExpert(env)
    rng = np.random.default_rng(7)
    m = 400
    bounds = np.tile([-5.0, 10.0, 0.0, 10.0], (m, 1))
    obstacles = np.zeros((m, 2, 4))
    obstacles[:, 0, :3] = np.column_stack([rng.uniform(-3, 8, m), rng.uniform(2, 8, m), rng.uniform(0.3, 1.5, m)])
    goal = obstacles[:, 0, :2] + rng.normal(0.0, 1.2, (m, 2))
    goal[:40] = rng.uniform(-8, 13, (40, 2))  # some past the walls
    safe = expert._safe_goal(goal, bounds, obstacles)
    margin, clear = expert.wall_margin, expert.obstacle_margin
    clipped = np.clip(goal, bounds[:, 0::2] + margin, bounds[:, 1::2] - margin)
    reach = np.linalg.norm(clipped - obstacles[:, 0, :2], axis=1)
    pushed = reach < obstacles[:, 0, 2] + clear
    assert pushed.sum() > 100 and (~pushed).sum() > 100
    np.testing.assert_array_equal(safe[~pushed], clipped[~pushed])
    out = safe[pushed] - obstacles[pushed, 0, :2]
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), obstacles[pushed, 0, 2] + clear, rtol=1e-12)
    ray = clipped[pushed] - obstacles[pushed, 0, :2]
    cross = out[:, 0] * ray[:, 1] - out[:, 1] * ray[:, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-9)
    assert np.all(np.einsum("ij,ij->i", out, ray) >= 0.0)
    # a goal on an obstacle's centre goes straight up; a NaN goal stays NaN
    centre = expert._safe_goal(obstacles[:1, 0, :2], bounds[:1], obstacles[:1])
    np.testing.assert_allclose(centre[0], obstacles[0, 0, :2] + [0.0, obstacles[0, 0, 2] + clear])
    assert np.isnan(expert._safe_goal(np.array([[np.nan, 3.0]]), bounds[:1], obstacles[:1])[0, 0])


def test_safe_goal_refuses_goals_bounds_and_obstacles_that_do_not_match():
    env = gym.make("DroneRad-v7")
    env.reset(seed=0)
    expert = PDExpert(env)
    bounds, none = np.array([[-5.0, 10.0, 0.0, 10.0]]), np.zeros((1, 0, 4))
    # one row of bounds serves every goal, as numpy's broadcasting did
    np.testing.assert_allclose(expert._safe_goal(np.array([[20.0, 20.0], [1.0, 1.0]]), bounds, none), [[9.2, 9.2], [1.0, 1.0]])
    with pytest.raises(ValueError, match="must match the 3 goals"):
        expert._safe_goal(np.zeros((3, 2)), np.zeros((2, 4)), np.zeros((3, 1, 4)))
    with pytest.raises(ValueError, match=r"goals must have shape \[m, 2\]"):
        expert._safe_goal(np.zeros((3, 3)), np.zeros((3, 4)), np.zeros((3, 1, 4)))
