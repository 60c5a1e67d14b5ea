"""agents.vec_env: the SB3 adapter of the batched env, against DummyVecEnv and through the environment interface."""

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

from agents.vec_env import make_vec_env
from drone_rad_env import EnvView


def test_adapter_agrees_with_dummy_vec_env_over_scalar_envs():
    """Two groups side by side (a training mixture) equal the scalar envs of each group, seeded in order."""
    groups, seed = [(2, {}), (3, {"tier": "weak"})], 21
    ours = make_vec_env(groups, seed=seed)
    keywords = [{}] * 2 + [{"tier": "weak"}] * 3
    reference = DummyVecEnv([lambda kw=kw: gym.make("DroneRad-v3", **kw) for kw in keywords])
    reference.seed(seed)
    np.testing.assert_array_equal(ours.reset(), reference.reset())
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(150):
        actions = np.clip(rng.normal(0.0, 0.3, (5, 2)), -1, 1).astype(np.float32)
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
    assert ended >= 5


def test_adapter_answers_the_environment_interface_row_by_row():
    venv = make_vec_env([(2, {}), (2, {"tier": "cluttered"})], seed=3)
    venv.reset()
    view = EnvView(venv)
    scene = view.known_scene()
    assert len(scene) == 4 and scene.obstacles.shape[1] == 8  # the groups' obstacle rows (4 and 8) padded to the larger
    true = view.true_source()
    assert true.shape == (4, 2)
    np.testing.assert_array_equal(true[2:], venv.envs[1].unwrapped.true_source())
