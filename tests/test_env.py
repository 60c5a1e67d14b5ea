import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import drone_rad_env
from drone_rad_env import ENV_IDS, DroneRadEnv, Obstacle, Scenario

SETTINGS = [
    {"noise": "none"},
    {"noise": "poisson"},
    {"noise": "poisson", "attenuation": True},
    {"scenario": "paper_obstacle", "noise": "none"},
]


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("kwargs", SETTINGS, ids=lambda k: "-".join(f"{v}" for v in k.values()))
def test_gymnasium_and_sb3_checkers_pass(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    gym_check_env(env.unwrapped)  # warnings are errors in this suite
    sb3_check_env(env.unwrapped)
    env.close()


def rollout(env, seed, steps, action_seed=0):
    rng = np.random.default_rng(action_seed)
    out = [env.reset(seed=seed)]
    for _ in range(steps):
        action = np.clip(rng.normal(0.0, 0.3, 2), -1, 1).astype(np.float32)
        result = env.step(action)
        out.append(result)
        if result[2] or result[3]:
            out.append(env.reset())
    return out


def test_same_seed_same_episode_bit_for_bit():
    a = rollout(gym.make("DroneRad-v0"), seed=3, steps=200)
    b = rollout(gym.make("DroneRad-v0"), seed=3, steps=200)
    c = rollout(gym.make("DroneRad-v0"), seed=4, steps=200)
    assert gym.utils.env_checker.data_equivalence(a, b, exact=True)
    assert not gym.utils.env_checker.data_equivalence(a, c)


@pytest.mark.parametrize("kwargs", [{"noise": "poisson"}, {"noise": "poisson", "attenuation": True}, {"noise": "none"}])
def test_vector_env_equals_scalar_envs_step_for_step(kwargs):
    n, seed = 5, 17
    envs = gym.make_vec("DroneRad-v0", num_envs=n, **kwargs)
    singles = [gym.make("DroneRad-v0", **kwargs) for _ in range(n)]
    obs, info = envs.reset(seed=seed)
    for i, env in enumerate(singles):
        single_obs, single_info = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], single_obs)
        np.testing.assert_array_equal(info["estimate"][i], single_info["estimate"])
    rng = np.random.default_rng(0)
    pending_reset = np.zeros(n, dtype=bool)
    ended = 0
    for _ in range(400):
        actions = np.clip(rng.normal(0.0, 0.25, (n, 2)), -1, 1).astype(np.float32)
        obs, reward, terminated, truncated, info = envs.step(actions)
        for i, env in enumerate(singles):
            if pending_reset[i]:  # next-step autoreset: the vector env resets where the scalar one is reset
                single = (*env.reset(), )
                np.testing.assert_array_equal(obs[i], single[0])
                assert reward[i] == 0 and not terminated[i] and not truncated[i]
                pending_reset[i] = False
                continue
            s_obs, s_reward, s_term, s_trunc, s_info = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], s_obs)
            assert reward[i] == np.float32(s_reward)
            assert (terminated[i], truncated[i]) == (s_term, s_trunc)
            assert info["cause"][i] == s_info["cause"] and info["is_success"][i] == s_info["is_success"]
            np.testing.assert_array_equal(info["estimate"][i], s_info["estimate"])
            if s_term or s_trunc:
                pending_reset[i] = True
                ended += 1
    assert ended >= n  # the comparison crossed episode boundaries


def make(scenario, **kwargs):
    return gym.make("DroneRad-v0", scenario=scenario, noise="none", **kwargs)


def run_until_done(env, action, limit=400):
    for _ in range(limit):
        obs, reward, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        if terminated or truncated:
            return reward, terminated, truncated, info
    raise AssertionError("the episode did not end")


def test_capture_terminates_with_success():
    env = make(Scenario(source=(5.0, 5.0), start=(5.0, 5.3)))
    env.reset(seed=0)
    reward, terminated, truncated, info = run_until_done(env, [0.0, 0.0])
    assert terminated and not truncated and info["is_success"] and info["cause"] == "capture"
    assert reward > 5.0  # the capture bonus


def test_collision_terminates():
    env = make(Scenario(source=(8.0, 8.0), start=(1.0, 6.2), obstacles=(Obstacle((1.0, 5.0), 0.5),)))
    env.reset(seed=0)
    reward, terminated, truncated, info = run_until_done(env, [-1.0, 0.0])  # no thrust: it falls onto the obstacle
    assert terminated and info["cause"] == "collision" and not info["is_success"] and reward < -5


def test_leaving_through_the_ground_terminates():
    env = make(Scenario(source=(8.0, 8.0), start=(1.0, 1.0)))
    env.reset(seed=0)
    _, terminated, _, info = run_until_done(env, [-1.0, 0.0])
    assert terminated and info["cause"] == "out_of_arena"
    assert env.unwrapped.state[1] < 0.0


def test_leaving_through_a_wall_terminates():
    env = make(Scenario(source=(8.0, 8.0), start=(-4.5, 5.0)))
    env.reset(seed=0)
    _, terminated, _, info = run_until_done(env, [0.1, 0.3])  # tilts left and drifts out
    assert terminated and info["cause"] == "out_of_arena"


def count_steps_to_the_end(env):
    env.reset(seed=0)
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        steps += 1
        if terminated or truncated:
            return steps, terminated, truncated, info, obs


@pytest.mark.parametrize("limit", [25, 300])
def test_time_limit_truncates(limit):
    env = DroneRadEnv(scenario="paper_open", noise="none", max_episode_steps=limit)
    steps, terminated, truncated, info, obs = count_steps_to_the_end(env)
    assert truncated and not terminated and steps == limit and info["cause"] == "time_limit"
    assert obs[env.layout.index("time_left")] == 0.0


def test_registered_time_limit_agrees_with_the_env_clock():
    env = make("paper_open")
    assert env.spec.max_episode_steps == env.unwrapped.config.max_episode_steps == 300
    steps, _, truncated, info, _ = count_steps_to_the_end(env)
    assert truncated and steps == 300 and info["cause"] == "time_limit"


def test_info_and_reading_schedule():
    env = make("paper_open")
    obs, info = env.reset(seed=0)
    assert set(info) >= {"is_success", "cause", "distance", "estimate", "estimate_std", "estimate_reliable", "reading", "new_reading"}
    assert info["distance"] == pytest.approx(np.hypot(5, 5))
    new = []
    for _ in range(35):
        _, _, _, _, info = env.step(np.array([0.2, 0.0], dtype=np.float32))
        new.append(info["new_reading"])
    assert np.flatnonzero(new).tolist() == [9, 19, 29]  # every 1 s at 0.1 s per step
    assert info["estimate_std"] < np.inf  # three readings: the estimator has run


def test_action_to_control_is_affine_with_hover_at_zero():
    env = gym.make("DroneRad-v0")
    p = env.unwrapped.config.params
    np.testing.assert_allclose(env.unwrapped.action_to_control(np.zeros(2)), [p.hover_thrust, 0.0])
    np.testing.assert_allclose(env.unwrapped.action_to_control(np.array([[1.0, -1.0], [-1.0, 1.0]])),
                               [[p.max_thrust, -p.max_moment], [0.0, p.max_moment]])
    np.testing.assert_allclose(env.unwrapped.control_to_action(env.unwrapped.action_to_control(np.array([0.3, -0.2]))), [0.3, -0.2])


def test_observation_decodes_back_to_the_state():
    env = gym.make("DroneRad-v0", noise="none")
    obs, _ = env.reset(seed=5)
    for _ in range(23):
        obs, *_ = env.step(np.array([0.1, 0.02], dtype=np.float32))
    sim = env.unwrapped
    decoded = sim.layout.decode(obs)
    state, sc = sim.state, sim.scenario
    np.testing.assert_allclose(decoded.walls, [state[0] - sc.arena.x_min, sc.arena.x_max - state[0], state[1], sc.arena.ceiling - state[1]], atol=1e-5)
    np.testing.assert_allclose(decoded.theta, state[2], atol=1e-6)
    np.testing.assert_allclose(decoded.velocity, state[3:5], atol=1e-5)
    np.testing.assert_allclose(decoded.angular_rate, state[5], atol=1e-5)
    np.testing.assert_allclose(decoded.background, sc.background, rtol=1e-5)
    for slot, present in zip(decoded.obstacles, decoded.obstacle_present):
        if present:
            centers = [np.array(o.center) - state[:2] for o in sc.obstacles]
            assert min(np.abs(c - slot[:2]).max() for c in centers) < 1e-5


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"scenario": "paper_closed"}, "unknown scenario preset"),
        ({"noise": "gaussian"}, "noise"),
        ({"measurement_interval": 0.25}, "whole multiple"),
        ({"control_period": -0.1}, "control_period"),
        ({"attenuation": -1.0}, "attenuation"),
        ({"max_obstacles": -2}, "max_obstacles"),
        ({"wind": 3.0}, r"unknown keyword argument\(s\) \['wind'\]"),
        ({"reward_weights": {"speed": 1.0}}, "reward_weights"),
    ],
)
def test_bad_constructor_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("DroneRad-v0", **kwargs)


def test_bad_render_mode_is_named():
    with pytest.raises(ValueError, match="render_mode"):
        DroneRadEnv(render_mode="ascii")
    with pytest.raises(ValueError, match="render_mode"):
        drone_rad_env.DroneRadVectorEnv(num_envs=2, render_mode="human")


def test_bad_actions_are_rejected_and_the_env_stays_usable():
    env = gym.make("DroneRad-v0")
    env.reset(seed=0)
    before = env.unwrapped.state
    for bad, match in [(np.array([np.nan, 0.0]), "finite"), (np.array([np.inf, 0.0]), "finite"), (np.zeros(3), "shape"), ("up", "action")]:
        with pytest.raises(ValueError, match=match):
            env.unwrapped.step(bad)
        np.testing.assert_array_equal(env.unwrapped.state, before)  # nothing half-changed
    env.step(np.zeros(2, dtype=np.float32))


def test_bad_reset_options_are_rejected_and_the_env_stays_usable():
    env = gym.make("DroneRad-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"start": (0, 0)})
    with pytest.raises(ValueError, match="Obstacle.radius"):
        env.reset(options={"scenario": Scenario(source=(5, 5), obstacles=((1.0, 1.0, -0.5),))})
    with pytest.raises(ValueError, match="source .* inside obstacle"):
        env.reset(options={"scenario": Scenario(source=(1, 5), obstacles=((1.0, 5.0, 0.5),))})
    with pytest.raises(ValueError, match="more than max_obstacles"):
        gym.make("DroneRad-v0", max_obstacles=1).reset(options={"scenario": Scenario(source=(5, 5), obstacles=((1, 1, 0.2), (3, 1, 0.2)))})
    obs, _ = env.reset(options={"scenario": "paper_obstacle"})
    assert env.unwrapped.scenario.name == "paper_obstacle"
    env.step(np.zeros(2, dtype=np.float32))


def test_vector_env_bad_input():
    envs = gym.make_vec("DroneRad-v0", num_envs=3)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.zeros((3, 2)))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        envs.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        envs.step(np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match="num_envs"):
        drone_rad_env.DroneRadVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="3 environments"):
        envs.reset(seed=[1, 2])
    envs.step(np.zeros((3, 2)))


def test_vector_env_reset_with_scenarios():
    envs = gym.make_vec("DroneRad-v0", num_envs=2)
    envs.reset(seed=0, options={"scenario": ["paper_open", "paper_obstacle"]})
    assert [s.name for s in envs.unwrapped.scenarios] == ["paper_open", "paper_obstacle"]


def test_pickle_spec_and_close():
    env = gym.make("DroneRad-v0", noise="none")
    env.reset(seed=1)
    clone = pickle.loads(pickle.dumps(env))
    a = env.step(np.array([0.2, 0.1], dtype=np.float32))
    b = clone.step(np.array([0.2, 0.1], dtype=np.float32))
    assert gym.utils.env_checker.data_equivalence(a, b, exact=True)
    spec = gym.spec("DroneRad-v0")
    assert gym.envs.registration.EnvSpec.from_json(spec.to_json()) == spec
    assert spec.max_episode_steps == 300 and spec.vector_entry_point is not None
    env.close()
    env.close()


def test_rgb_array_rendering_and_record_video(tmp_path):
    env = gym.make("DroneRad-v0", scenario="paper_obstacle", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(12):
        env.step(np.array([0.3, 0.0], dtype=np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (480, 640, 3)
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 8  # something is drawn
    env.close()
    env.close()
    pytest.importorskip("moviepy")
    video = gym.wrappers.RecordVideo(
        gym.make("DroneRad-v0", render_mode="rgb_array"), str(tmp_path / "videos"), episode_trigger=lambda e: True,
        disable_logger=True,
    )
    video.reset(seed=0)
    for _ in range(15):
        _, _, terminated, truncated, _ = video.step(video.action_space.sample() * 0.1)
        if terminated or truncated:
            break
    video.close()
    assert list((tmp_path / "videos").glob("*.mp4"))
