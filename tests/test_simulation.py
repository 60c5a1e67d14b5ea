"""The batched simulation behind both environments: the parallel kernel, the causes' codes, actions to controls."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

from drone_rad_env import DroneRadVectorEnv
from drone_rad_env import simulation
from helpers import random_actions


def test_the_parallel_kernel_equals_the_serial_one(monkeypatch):
    n = simulation.PARALLEL_BATCH
    parallel = DroneRadVectorEnv(n, tier="cluttered")
    every_row = np.ones(n, dtype=bool)
    if parallel._sim._kernel(every_row, False) is not simulation._batch_parallel:
        pytest.skip("numba's threading layer here cannot run the parallel kernel from several threads")
    serial = DroneRadVectorEnv(n, tier="cluttered")
    monkeypatch.setattr(simulation, "PARALLEL_BATCH", 10**9)
    assert serial._sim._kernel(every_row, False) is simulation._batch_serial
    monkeypatch.undo()
    results = []
    for env, limit in ((parallel, simulation.PARALLEL_BATCH), (serial, 10**9)):
        monkeypatch.setattr(simulation, "PARALLEL_BATCH", limit)
        rng = np.random.default_rng(1)
        out = [env.reset(seed=9)]
        for _ in range(60):
            out.append(env.step(random_actions(rng, n)))
        results.append(out)
        monkeypatch.undo()
    assert data_equivalence(results[0], results[1], exact=True)


def test_is_success_is_the_capture_cause_by_its_named_code():
    from drone_rad_env.task import CAPTURE, CAUSES

    envs = DroneRadVectorEnv(len(CAUSES))
    envs.reset(seed=0)
    envs._sim.cause[:] = np.arange(len(CAUSES))
    info = envs._sim.info()
    assert CAUSES[CAPTURE] == "capture" and info["cause"].tolist() == list(CAUSES)
    assert info["is_success"].tolist() == [cause == "capture" for cause in CAUSES]
    envs.close()


def test_actions_are_clipped_and_zero_is_hover():
    env = gym.make("DroneRad-v7")
    env.reset(seed=0)
    params = env.unwrapped.config.params
    np.testing.assert_allclose(env.unwrapped.action_to_control(np.zeros(2)), [params.hover_thrust, 0.0])
    np.testing.assert_allclose(env.unwrapped.action_to_control(np.array([5.0, -5.0])), env.unwrapped.action_to_control(np.array([1.0, -1.0])))
    control = np.array([7.0, 0.02])
    np.testing.assert_allclose(env.unwrapped.action_to_control(env.unwrapped.control_to_action(control)), control)
    reference = gym.make("DroneRad-v7")
    reference.reset(seed=0)
    assert data_equivalence(env.step(np.array([3.0, -2.0])), reference.step(np.array([1.0, -1.0])), exact=True)


@pytest.mark.parametrize("value, match", [([np.nan, 0.0], "must be finite"), ([1.0], r"must have shape \[\.\.\., 2\]"),
                                          (3.0, r"must have shape \[\.\.\., 2\]"), (["a", "b"], "must be real numbers")])
def test_the_action_maps_refuse_what_is_not_pairs_of_finite_numbers(value, match):
    env = gym.make("DroneRad-v7").unwrapped
    for method, name in ((env.control_to_action, "control"), (env.action_to_control, "action")):
        with pytest.raises(ValueError, match=f"{name} {match}"):
            method(value)


def test_the_posterior_image_is_kept_only_where_something_shows_it():
    from drone_rad_env.config import DroneRadConfig

    config = DroneRadConfig.from_keywords()
    shown, hidden = simulation.BatchSimulation(3, config, images=True), simulation.BatchSimulation(3, config, images=False)
    for sim in (shown, hidden):
        sim.streams.seed(slice(None), [np.random.default_rng(s) for s in range(3)])
        sim.reset(np.ones(3, dtype=bool))
        for _ in range(12):  # a reading in flight too
            sim.step(np.zeros((3, 2)))
    np.testing.assert_array_equal(shown.report, hidden.report)  # the belief itself is the same
    np.testing.assert_array_equal(shown.observations, hidden.observations)
    assert not hidden.image.any()
    peak = np.exp(shown.log_mass - shown.log_mass.max(axis=(1, 2), keepdims=True))
    np.testing.assert_allclose(shown.image, peak.astype(np.float32), rtol=1e-6)
    # without kept images, one is computed on demand (rendering asks so), the same as the kept one
    for i in range(3):
        np.testing.assert_array_equal(hidden.belief_image(i), shown.image[i])
        np.testing.assert_array_equal(shown.belief_image(i), shown.image[i])
    # the envs keep it for the belief-map observation only
    assert not DroneRadVectorEnv(2)._sim._constants[simulation._C_IMAGES]
    assert not DroneRadVectorEnv(2, render_mode="rgb_array")._sim._constants[simulation._C_IMAGES]
    assert DroneRadVectorEnv(2, observation="belief_map")._sim._constants[simulation._C_IMAGES]
