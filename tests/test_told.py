"""agents.evaluation.told: told the source, the belief holds the truth and the iLQR expert flies the oracle's time."""

import gymnasium as gym
import numpy as np
import pytest

from agents.evaluation import Chunk, TellTheSource, run_chunk
from baselines import ILQRExpert
from drone_rad_env.interface import EnvView


def test_told_the_source_puts_the_truth_in_the_belief():
    env = TellTheSource(gym.make_vec("DroneRad-v7", num_envs=3, vectorization_mode="vector_entry_point", tier="weak"))
    layout = env.unwrapped.layout
    obs, _ = env.reset(seed=11)
    for _ in range(7):
        obs, *_ = env.step(np.tile([0.2, 0.0], (3, 1)))
    frame = EnvView(env).frame(obs)  # decoded as the experts decode it, in world coordinates
    np.testing.assert_allclose(frame.estimate, env.unwrapped.true_source(), atol=1e-4)
    assert frame.estimate_reliable.all() and (frame.mode_mass == 1).all() and (frame.second_mode_mass == 0).all()
    assert (frame.estimate_std == 0).all() and (frame.credible_radius == 0).all()
    offset = env.unwrapped.true_source() - env.unwrapped.state[:, :2]
    np.testing.assert_allclose(obs[:, layout.index("estimate_fine_dx")], np.clip(offset[:, 0], -1, 1), atol=1e-6)
    assert env.observation_space.contains(obs)
    env.close()


def test_told_the_source_the_belief_image_is_the_truths_cell_alone():
    env = TellTheSource(gym.make_vec("DroneRad-v7", num_envs=2, observation="belief_map", vectorization_mode="vector_entry_point"))
    obs, _ = env.reset(seed=3)
    nx, ny = env.unwrapped.config.belief.grid
    image = obs["belief"].reshape(2, ny, nx)  # flat, row by row
    source, arena = env.unwrapped.true_source(), env.unwrapped.known_scene().arena
    for i in range(2):
        (iy,), (ix,) = np.nonzero(image[i])
        assert image[i, iy, ix] == 1.0
        assert arena[i, 0] + ix * (arena[i, 1] - arena[i, 0]) / nx <= source[i, 0] <= arena[i, 0] + (ix + 1) * (arena[i, 1] - arena[i, 0]) / nx
        assert iy * arena[i, 2] / ny <= source[i, 1] <= (iy + 1) * arena[i, 2] / ny
    assert env.observation_space.contains(obs)
    env.close()


def test_told_the_source_is_the_oracles_time_for_the_ilqr_expert():
    """Told the truth, the iLQR expert flies to it: its told time is close to the oracle's own."""
    chunk = Chunk("default", {}, "iLQR", 1_000_000, 4, told=True)
    records = run_chunk(chunk, ILQRExpert)
    oracle = run_chunk(Chunk("default", {}, "Oracle", 1_000_000, 4))
    for told, reference in zip(records, oracle):
        assert told.told_time_s <= reference.time_s + 1.5


def test_told_from_a_reading_on_keeps_the_belief_before_it():
    """``from_reading=3``: the first two readings' observations are the env's own, bit for bit; from
    the third reading on the belief features are the truth's."""
    own = gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="vector_entry_point")
    told = TellTheSource(gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="vector_entry_point"), from_reading=3)
    radius = told.unwrapped.layout.index("credible_radius")
    (a, _), (b, _) = own.reset(seed=5), told.reset(seed=5)
    action = np.tile([0.1, 0.0], (2, 1))
    for step in range(1, 26):
        readings = told.unwrapped.posterior().estimate.n_readings
        if (readings < 3).all():
            np.testing.assert_array_equal(a, b)
        if (readings >= 3).all():
            assert (b[:, radius] == 0).all() and (a[:, radius] > 0).all()
        (a, *_), (b, *_) = own.step(action), told.step(action)
    assert (told.unwrapped.posterior().estimate.n_readings >= 3).all()  # the test reached the told part
    # one row started anew, the other told: each row by its own count
    mask = np.array([True, False])
    (a, _), (b, _) = own.reset(options={"reset_mask": mask}), told.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(a[0], b[0])
    assert b[1, radius] == 0 and a[1, radius] > 0
    with pytest.raises(ValueError, match="from_reading must be an integer >= 1"):
        TellTheSource(gym.make_vec("DroneRad-v7", num_envs=1, vectorization_mode="vector_entry_point"), from_reading=0)
