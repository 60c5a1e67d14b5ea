"""Drawing the search: rgb_array frames of the scalar and the vector env."""

import gymnasium as gym
import numpy as np
import pytest

from drone_rad_env import DroneRadEnv, DroneRadVectorEnv


def test_rgb_array_frames():
    env = gym.make("DroneRad-v7", render_mode="rgb_array", attenuation=True)
    env.reset(seed=1)
    first = env.render()
    assert first.dtype == np.uint8 and first.shape == (480, 640, 3)
    for _ in range(10):
        env.step(np.array([0.2, 0.05], dtype=np.float32))
    assert not np.array_equal(env.render(), first)  # the drone moved, a reading arrived
    envs = gym.make_vec("DroneRad-v7", num_envs=2, render_mode="rgb_array")
    envs.reset(seed=0)
    frames = envs.render()
    assert len(frames) == 2 and all(f.shape == (480, 640, 3) for f in frames)
    with pytest.raises(ValueError, match="render_mode"):
        DroneRadEnv(render_mode="ascii")
    with pytest.raises(ValueError, match="render_mode"):
        DroneRadVectorEnv(2, render_mode="human")  # the vector env draws headless only
