"""The observation: the layout, the encoder and its decoder, the obstacle slots, refusing foreign observations."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import NormalizeObservation

import drone_rad_env  # noqa: F401 (registers the ids)
from drone_rad_env import ObservationLayout
from drone_rad_env.observation import (BELIEF_FEATURES, DRONE_FEATURES, LENGTH_SCALE, OBSTACLE_FEATURES, OBSTACLES_START,
                                       TIME_FEATURES)


@pytest.mark.parametrize("slots", [0, 1, 4, 6, 8])
def test_the_layout_names_bounds_and_sizes_every_feature(slots):
    layout = ObservationLayout(slots)
    assert layout.size == len(DRONE_FEATURES) + len(BELIEF_FEATURES) + len(OBSTACLE_FEATURES) * slots + len(TIME_FEATURES)
    assert layout.size == 23 + 6 * slots + 2 and OBSTACLES_START == 23
    names = [f[0] for f in layout.features]
    assert len(names) == layout.size == len(set(names))
    assert all(layout.index(name) == i for i, name in enumerate(names))
    assert np.all(layout.low < layout.high) and layout.low.dtype == layout.high.dtype == np.float32
    space = layout.space()
    assert space.shape == (layout.size,) and space.dtype == np.float32
    np.testing.assert_array_equal(space.low, layout.low)
    assert names[layout.time_start] == "time_left" and names[-1] == "measurement_phase"
    if slots:
        assert names[OBSTACLES_START] == "obstacle0_present" and f"obstacle{slots - 1}_mu" in names
    assert all(isinstance(f[3], str) and f[3] for f in layout.features)  # each described
    with pytest.raises(ValueError, match="no observation feature called 'colour'"):
        layout.index("colour")


def flown_env(**keywords):
    """An env flown a few seconds with random actions (a reading and a posterior to decode)."""
    env = gym.make("DroneRad-v7", **keywords)
    obs, info = env.reset(seed=3)
    rng = np.random.default_rng(0)
    frames = [(obs, info, env.unwrapped.state)]
    for _ in range(25):
        obs, _, terminated, truncated, info = env.step(np.array([0.3, 0.0]) + rng.normal(0.0, 0.05, 2))
        frames.append((obs, info, env.unwrapped.state))
        if terminated or truncated:
            break
    return env, frames


def test_decode_gives_back_the_state_the_estimate_and_the_obstacles():
    env, frames = flown_env(max_obstacles=4, min_obstacles=4, attenuation=True)
    layout = env.unwrapped.layout
    scene = env.unwrapped.known_scene()
    arena, obstacles = scene.arena[0], scene.obstacles[0]
    steps = 0
    for obs, info, state in frames:
        d = layout.decode(obs)
        x, y = state[:2]
        np.testing.assert_allclose(d.walls, [x - arena[0], arena[1] - x, y, arena[2] - y], atol=2e-6)
        assert d.theta == pytest.approx(state[2], abs=1e-6)
        np.testing.assert_allclose(d.velocity, state[3:5], atol=1e-6)
        assert d.angular_rate == pytest.approx(state[5], abs=1e-5)
        assert d.reading == pytest.approx(info["reading"], rel=1e-5, abs=1e-5)
        assert d.background == pytest.approx(scene.background[0], rel=1e-5)
        np.testing.assert_allclose(d.estimate_offset, info["estimate"] - state[:2], atol=2e-6)
        assert d.estimate_reliable == info["estimate_reliable"]
        assert d.estimate_std == pytest.approx(min(info["estimate_std"], 2 * LENGTH_SCALE), rel=1e-6)
        assert d.credible_radius == pytest.approx(min(info["estimate_radius"], 2 * LENGTH_SCALE), rel=1e-6)
        assert 0.0 <= d.mode_mass <= 1.0 and 0.0 <= d.second_mode_mass <= 1.0 and np.isfinite(d.entropy)
        # every obstacle, relative to the drone, nearest surface first
        assert d.obstacle_present.all()
        clearance = np.hypot(x - obstacles[:, 0], y - obstacles[:, 1]) - obstacles[:, 2]
        expected = obstacles[np.argsort(clearance)]
        np.testing.assert_allclose(d.obstacles[:, :2], expected[:, :2] - [x, y], atol=2e-6)
        np.testing.assert_allclose(d.obstacles[:, 2:], expected[:, 2:], rtol=1e-6)
        assert d.time_left == pytest.approx(1.0 - steps / 300)
        assert d.measurement_phase == pytest.approx((steps % 10) / 10)
        assert (d.measurement_phase == 0.0) == info["new_reading"]
        steps += 1


def test_the_second_mode_is_decoded_relative_to_the_drone():
    env, frames = flown_env(noise="none")
    layout = env.unwrapped.layout
    posterior = env.unwrapped.posterior()
    obs, info, state = frames[-1]
    d = layout.decode(obs)
    estimate = posterior.estimate
    if estimate.second_mode_mass[0] > 0:
        np.testing.assert_allclose(d.second_mode_offset, estimate.second_mode[0] - state[:2], atol=2e-6)
    else:
        np.testing.assert_array_equal(d.second_mode_offset, [0.0, 0.0])
    assert d.mode_mass == pytest.approx(estimate.mode_mass[0], rel=1e-6)
    assert d.entropy == pytest.approx(np.clip(estimate.entropy[0], -30.0, 10.0), rel=1e-6)


def test_decode_keeps_batch_axes():
    layout = ObservationLayout(3)
    batch = np.tile(layout.low + 0.5 * (layout.high - layout.low), (2, 5, 1))
    d = layout.decode(batch)
    assert d.walls.shape == (2, 5, 4) and d.obstacles.shape == (2, 5, 3, 4) and d.time_left.shape == (2, 5)
    with pytest.raises(ValueError, match="features"):
        layout.decode(batch[..., :-1])
    with pytest.raises(ValueError, match=rf"rows must have shape \[n, {layout.size}\]"):
        layout.decode_packed(batch[0, :, :-1])


def test_slots_hold_the_nearest_obstacles_whatever_max_obstacles():
    # 8 obstacles in the scene, 4 slots: 49 features, holding the 4 nearest
    env = gym.make("DroneRad-v7", tier="cluttered", min_obstacles=8, observed_obstacles=4)
    assert env.observation_space.shape == (49,)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (49,)
    scene = env.unwrapped.known_scene()
    assert np.sum(scene.obstacles[0, :, 2] > 0) == 8  # the scene interface has every obstacle
    d = env.unwrapped.layout.decode(obs)
    state = env.unwrapped.state
    clearance = np.hypot(*(scene.obstacles[0, :, :2] - state[:2]).T) - scene.obstacles[0, :, 2]
    nearest = scene.obstacles[0][np.argsort(clearance)[:4]]
    np.testing.assert_allclose(d.obstacles[:, :2] + state[:2], nearest[:, :2], atol=2e-6)
    slot_clearance = obs[[env.unwrapped.layout.index(f"obstacle{i}_clearance") for i in range(4)]]
    assert np.all(np.diff(slot_clearance) >= 0)


def test_empty_slots_are_zero_and_no_slots_at_all():
    env = gym.make("DroneRad-v7", max_obstacles=0, observed_obstacles=6)
    obs, _ = env.reset(seed=0)
    layout = env.unwrapped.layout
    assert obs.shape == (23 + 36 + 2,)
    np.testing.assert_array_equal(obs[OBSTACLES_START : layout.time_start], 0.0)
    env = gym.make("DroneRad-v7", observed_obstacles=0)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (25,) and env.unwrapped.layout.decode(obs).obstacles.shape == (0, 4)


def test_features_are_clipped_to_their_bounds():
    env = gym.make("DroneRad-v7", scenario="paper_obstacle", noise="none")
    env.reset(seed=0)
    layout = env.unwrapped.layout
    for _ in range(300):  # full thrust sideways: it flies far out, fast
        obs, _, terminated, truncated, _ = env.step(np.array([1.0, 1.0], dtype=np.float32))
        assert np.all(obs >= layout.low) and np.all(obs <= layout.high)
        layout.check(obs)
        if terminated or truncated:
            break


def test_check_passes_the_envs_own_observations_as_a_batch():
    env, frames = flown_env()
    layout = env.unwrapped.layout
    batch = np.stack([f[0] for f in frames])
    checked = layout.check(batch)
    assert checked.dtype == np.float64 and checked.shape == batch.shape
    assert layout.check(frames[0][0]).shape == (1, layout.size)


def test_check_refuses_a_normalized_observation_and_says_why():
    env = NormalizeObservation(gym.make("DroneRad-v7"))
    layout = env.unwrapped.layout
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    with pytest.raises(ValueError, match="NormalizeObservation") as error:
        layout.check(obs)
    assert "sine and cosine" in str(error.value) and "outside their bounds" in str(error.value)


@pytest.mark.parametrize("change, match", [
    (lambda o: o[:-1], r"shape \[n, 49\]"),
    (lambda o: np.concatenate([o, o]), r"shape \[n, 49\]"),
    (lambda o: o[None, None], r"shape \[n, 49\]"),
    (lambda o: np.where(np.arange(49) == 3, np.nan, o), "finite"),
    (lambda o: np.where(np.arange(49) == 0, np.inf, o), "finite"),
    (lambda o: o * 0.5, "sine and cosine"),
    (lambda o: np.where(np.arange(49) == 9, 3.0, o), "outside their bounds"),
])
def test_check_refuses_short_nan_and_foreign_observations(change, match):
    env = gym.make("DroneRad-v7")
    obs, _ = env.reset(seed=0)
    layout = env.unwrapped.layout
    with pytest.raises(ValueError, match=match):
        layout.check(change(obs))
    with pytest.raises(ValueError, match="actions"):
        layout.check(change(obs), what="actions")


@pytest.mark.parametrize("observation", [np.float64(1.0), np.zeros(48), np.zeros((2, 50))], ids=lambda o: str(np.shape(o)))
def test_decode_refuses_a_wrong_shape_by_name(observation):
    layout = gym.make("DroneRad-v7").unwrapped.layout
    with pytest.raises(ValueError, match=r"observations must have 49 features, got shape"):
        layout.decode(observation)


def test_a_dense_shield_and_a_large_obstacle_are_observed_as_they_are():
    # mu was clipped at 10 /m (lead's is some 120 /m at 662 keV) and the radius at 10 m: the experts read
    # the true scene, a policy saw another one
    from drone_rad_env import Arena, Scenario

    arena = Arena(x_min=-15.0, x_max=15.0, ceiling=28.0)
    scenario = Scenario(source=(13.0, 26.0), start=(-13.0, 1.0), arena=arena,
                        obstacles=((0.0, 13.0, 11.0, 0.0), (-13.0, 20.0, 0.5, 120.0), (13.0, 5.0, 0.5, 1.0e5)))
    env = gym.make("DroneRad-v7", scenario=scenario, observed_obstacles=3)
    obs, _ = env.reset(seed=0)
    d = env.unwrapped.layout.decode(obs)
    assert env.observation_space.contains(obs)
    by_radius = d.obstacles[np.argsort(d.obstacles[:, 2])]
    np.testing.assert_allclose(by_radius[:, 2], [0.5, 0.5, 11.0], rtol=1e-6)
    mus = sorted(d.obstacles[:, 3])
    assert mus[0] == 0.0
    assert mus[1] == pytest.approx(120.0, rel=1e-5)
    assert mus[2] == pytest.approx(9999.0, rel=1e-5)  # the encoding's end: e^-10 through a millimetre
