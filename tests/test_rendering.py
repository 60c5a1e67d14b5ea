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


def test_closing_one_human_window_leaves_the_others_drawing():
    """pygame has one display per process: closing env a quit it under env b's window (``pygame.error:
    display Surface quit``); only the last human renderer to close quits it now."""
    import pygame

    a = gym.make("DroneRad-v7", render_mode="human")
    b = gym.make("DroneRad-v7", render_mode="human")
    a.reset(seed=0)
    b.reset(seed=1)
    a.close()
    assert pygame.display.get_init()
    b.step(np.zeros(2, dtype=np.float32))  # drawn in b's window
    b.render()
    b.close()
    assert not pygame.display.get_init()  # the last one closed: the display quit
    b.close()  # (twice: counted once)
    c = gym.make("DroneRad-v7", render_mode="human")
    c.reset(seed=2)
    assert pygame.display.get_init()
    c.close()
    assert not pygame.display.get_init()


@pytest.mark.parametrize("autoreset_mode", ["next_step", "same_step"])
def test_a_one_env_vector_env_draws_the_scalar_envs_frames_with_the_flight_path(autoreset_mode):
    """The vector env drew each frame without the path flown (so compare's GIF had none): each
    sub-environment's path since its episode started is drawn now, pixel for pixel the scalar
    env's, also across an autoreset."""
    keywords = {"max_episode_steps": 12}
    scalar = gym.make("DroneRad-v7", render_mode="rgb_array", **keywords)
    vector = gym.make_vec("DroneRad-v7", num_envs=1, vectorization_mode="vector_entry_point", render_mode="rgb_array",
                          autoreset_mode=autoreset_mode, **keywords)
    scalar.reset(seed=4)
    vector.reset(seed=4)
    np.testing.assert_array_equal(vector.render()[0], scalar.render())
    rng = np.random.default_rng(0)
    for _ in range(30):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        _, _, terminated, truncated, _ = scalar.step(action)
        vector.step(action[None])
        if autoreset_mode == "same_step" and (terminated or truncated):
            scalar.reset()  # (the vector env reset it at once; the scalar env's stream continues alike)
        np.testing.assert_array_equal(vector.render()[0], scalar.render())
        if autoreset_mode == "next_step" and (terminated or truncated):
            scalar.reset()
            vector.step(np.zeros((1, 2), dtype=np.float32))  # the autoreset step
            np.testing.assert_array_equal(vector.render()[0], scalar.render())
    scalar.close()
    vector.close()
