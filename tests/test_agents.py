import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

import drone_rad_env  # noqa: F401
from agents.guidance import GuidanceLayer, GuidanceSettings, GuidanceWrapper, safe_acceleration
from agents.vec_env import make_vec_env
from baselines.replanning import Frame


def test_adapter_agrees_with_dummy_vec_env_over_scalar_envs():
    n, seed = 4, 21
    ours = make_vec_env(n, seed=seed)
    reference = DummyVecEnv([lambda: gym.make("DroneRad-v0") for _ in range(n)])
    reference.seed(seed)
    np.testing.assert_array_equal(ours.reset(), reference.reset())
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(200):
        actions = np.clip(rng.normal(0.0, 0.3, (n, 2)), -1, 1).astype(np.float32)
        ours.step_async(actions)
        reference.step_async(actions)
        obs, reward, done, infos = ours.step_wait()
        ref_obs, ref_reward, ref_done, ref_infos = reference.step_wait()
        np.testing.assert_array_equal(obs, ref_obs)
        np.testing.assert_array_equal(reward, ref_reward)
        np.testing.assert_array_equal(done, ref_done)
        for i in np.flatnonzero(done):
            np.testing.assert_array_equal(infos[i]["terminal_observation"], ref_infos[i]["terminal_observation"])
            assert infos[i]["TimeLimit.truncated"] == ref_infos[i].get("TimeLimit.truncated", False)
            assert infos[i]["is_success"] == ref_infos[i]["is_success"]
            ended += 1
    assert ended >= n


def frame_at(state, obstacles=(), arena=(-5.0, 10.0, 10.0)):
    """A one-row Frame for a drone in the given state (arena frame)."""
    from drone_rad_env import Scenario

    env = gym.make("DroneRad-v0", noise="none").unwrapped
    scenario = Scenario(source=(8.0, 8.0), start=tuple(state), obstacles=tuple(obstacles))
    obs, _ = env.reset(options={"scenario": scenario})
    return Frame.decode(env.layout, obs[None]), env


def test_safety_filter_leaves_a_safe_command_alone_and_corrects_an_unsafe_one():
    frame, _ = frame_at((0.0, 5.0, 0, 0, 0, 0))
    command = np.array([[1.0, 0.5]])
    np.testing.assert_allclose(safe_acceleration(frame, command), command, atol=1e-12)
    # flying at 3 m/s toward an obstacle 1 m ahead: the filter brakes
    frame, _ = frame_at((0.0, 5.0, 0, 3.0, 0, 0), obstacles=[(2.0, 5.0, 0.5)])
    safe = safe_acceleration(frame, np.array([[4.0, 0.0]]))
    assert safe[0, 0] < -1.0
    # near the ground, falling: the filter pushes up
    frame, _ = frame_at((0.0, 0.7, 0, 0, -2.0, 0))
    assert safe_acceleration(frame, np.array([[0.0, -4.0]]))[0, 1] > 0.0


def test_the_action_layer_keeps_a_greedy_pilot_out_of_obstacles():
    """Commands aimed straight at the true source, through whatever is in the way: no collision."""
    causes = []
    for seed in range(25):
        env = GuidanceWrapper(gym.make("DroneRad-v0", noise="none"))
        env.reset(seed=seed)
        source = np.array(env.unwrapped.scenario.source)
        while True:
            state = env.unwrapped.state
            command = np.clip(0.8 * (source - state[:2]) - 1.2 * state[3:5], -1, 1)
            _, _, terminated, truncated, info = env.step(command)
            if terminated or truncated:
                break
        causes.append(info["cause"])
    assert "collision" not in causes and "out_of_arena" not in causes
    assert causes.count("capture") >= 23


def test_guidance_layer_validation():
    with pytest.raises(ValueError, match="max_accel"):
        GuidanceSettings(max_accel=-1.0)
    with pytest.raises(ValueError, match="DroneRad"):
        GuidanceLayer(gym.make("CartPole-v1"))
