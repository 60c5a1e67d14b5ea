"""The detector: a reading every interval, the first at the start, path rows of the flown path, the history."""

import gymnasium as gym
import numpy as np
import pytest

import drone_rad_env  # noqa: F401 (registers the ids)
from drone_rad_env import DroneRadEnv, Scenario
from drone_rad_env import belief as b
from drone_rad_env.radiation import dose_rate, poisson_count
from drone_rad_env.sensor import INTERVAL_WIDTH, accumulate, clear_interval, close_interval

SCENE = Scenario(source=(6.0, 7.0), strength=2.0e4, start=(0.0, 3.0), background=25.0,
                 obstacles=((3.0, 5.5, 0.6, 1.2), (-2.0, 7.0, 0.5, 0.0)), name="sensor")


def half(row, column):
    """A half's (weight, mean [2], covariance xx, xy, yy) of a path row."""
    return row[column + b.PATH_WEIGHT], row[column + b.PATH_X : column + b.PATH_Y + 1], row[column + b.PATH_XX : column + b.PATH_YY + 1]


def moments(points):
    mean = points.mean(axis=0)
    cov = np.cov(points.T, bias=True)
    return mean, np.array([cov[0, 0], cov[0, 1], cov[1, 1]])


# -- the kernels -------------------------------------------------------------------------------------------


def close(points, rates, split, *, poisson=False, uniforms=(0.3, 0.7), dwell=1.0, capacity=5, history=None):
    """An interval accumulated over ``points`` (the first ``split`` in its first half), closed into a history."""
    interval = np.zeros(INTERVAL_WIDTH)
    clear_interval(interval, -1.0, -2.0)
    for k, (point, rate) in enumerate(zip(points, rates)):
        accumulate(interval, point[0], point[1], rate, 1.0, k >= split)
    positions, readings, paths, counts = history or (np.zeros((capacity, 2)), np.zeros(capacity), np.zeros((capacity, b.PATH_WIDTH)),
                                                     np.zeros(1, dtype=np.int64))
    reading = close_interval(interval, points[-1][0], points[-1][1], dwell, poisson, *uniforms, positions, readings, paths, counts, 0)
    return reading, (positions, readings, paths, counts)


def test_closing_an_interval_refuses_what_it_would_write_past():
    """numba checks no bounds: an empty history wrote before its first row (the process aborted
    at exit), an ``i`` past ``counts`` read and wrote out of range, an empty interval divided by 0."""
    points, rates = np.zeros((3, 2)), np.full(3, 10.0)
    with pytest.raises(ValueError, match="at least one"):
        close(points, rates, 1, capacity=0)
    with pytest.raises(ValueError, match="the same number of readings"):
        close(points, rates, 1, history=(np.zeros((2, 2)), np.zeros(3), np.zeros((3, b.PATH_WIDTH)), np.zeros(1, dtype=np.int64)))
    with pytest.raises(ValueError, match="i must index counts"):
        close(points, rates, 1, history=(np.zeros((3, 2)), np.zeros(3), np.zeros((3, b.PATH_WIDTH)), np.zeros(0, dtype=np.int64)))
    with pytest.raises(ValueError, match="holds no step"):
        interval = np.zeros(INTERVAL_WIDTH)
        clear_interval(interval, 0.0, 0.0)
        close_interval(interval, 0.0, 0.0, 1.0, False, 0.5, 0.5, np.zeros((2, 2)), np.zeros(2), np.zeros((2, b.PATH_WIDTH)),
                       np.zeros(1, dtype=np.int64), 0)
    reading, (_, readings, _, counts) = close(points, rates, 1, capacity=1)  # one reading's history holds one
    assert counts[0] == 1 and readings[0] == reading == pytest.approx(10.0)


def test_an_interval_closes_into_the_halves_moments_and_its_ends():
    rng = np.random.default_rng(0)
    points, rates = rng.uniform(0, 5, (10, 2)), rng.uniform(10, 100, 10)
    reading, (positions, readings, paths, counts) = close(points, rates, 4)
    assert counts[0] == 1 and reading == readings[0] == pytest.approx(rates.mean(), rel=1e-14)
    row = paths[0]
    for column, part in ((b.PATH_A, points[:4]), (b.PATH_B, points[4:])):
        weight, mean, cov = half(row, column)
        assert weight == len(part) / 10
        np.testing.assert_allclose(mean, moments(part)[0], rtol=1e-13)
        np.testing.assert_allclose(cov, moments(part)[1], atol=1e-12)
    np.testing.assert_allclose(positions[0], points.mean(axis=0), rtol=1e-13)
    np.testing.assert_array_equal(row[b.PATH_START_X : b.PATH_END_Y + 1], [-1.0, -2.0, *points[-1]])


def test_an_empty_half_stands_at_the_mean():
    points = np.array([[1.0, 1.0], [2.0, 3.0], [3.0, 2.0]])
    _, (positions, _, paths, _) = close(points, np.ones(3), 3)
    weight, mean, cov = half(paths[0], b.PATH_B)
    assert weight == 0.0 and np.all(cov == 0.0)
    np.testing.assert_allclose(mean, points.mean(axis=0))
    np.testing.assert_allclose(positions[0], points.mean(axis=0))


def test_counting_noise_draws_from_the_two_uniforms():
    points, rates = np.ones((4, 2)), np.array([10.0, 20.0, 30.0, 40.0])
    reading, _ = close(points, rates, 2, poisson=True, uniforms=(0.9, 0.1), dwell=2.0)
    assert reading == poisson_count(25.0 * 2.0, 0.9, 0.1) / 2.0
    assert reading != close(points, rates, 2, poisson=True, uniforms=(0.1, 0.1), dwell=2.0)[0]


def test_the_history_keeps_the_most_recent_readings_past_its_capacity():
    history = None
    for k in range(7):
        _, history = close(np.full((2, 2), float(k)), np.full(2, 100.0 + k), 1, capacity=3, history=history)
    positions, readings, paths, counts = history
    assert counts[0] == 3
    np.testing.assert_array_equal(readings, [104.0, 105.0, 106.0])
    np.testing.assert_array_equal(positions[:, 0], [4.0, 5.0, 6.0])
    np.testing.assert_array_equal(paths[:, b.PATH_END_X], [4.0, 5.0, 6.0])


# -- in the environment ----------------------------------------------------------------------------------


def fly(env, steps, seed=0, climb=0.0):
    """Reset, then hold the altitude (plus ``climb`` m/s) while the roll angle wobbles, so that the drone
    sways to and fro; the positions after each step and the infos."""
    obs, info = env.reset(seed=seed)
    positions, infos = [env.unwrapped.state[:2]], [info]
    height = positions[0][1]
    for t in range(steps):
        x, y, theta, _, vy, rate = env.unwrapped.state
        period = env.unwrapped.config.control_period
        target = 0.15 * np.sin(0.7 * t * period / 0.1)
        a = np.array([0.3 * (height + climb * t * period - y) + 0.3 * (climb - vy), 3.2 * (theta - target) + 0.56 * rate], dtype=np.float32)
        obs, _, terminated, truncated, info = env.step(a)
        assert not terminated, info["cause"]
        positions.append(env.unwrapped.state[:2])
        infos.append(info)
    return np.array(positions), infos


@pytest.mark.parametrize("interval, period", [(1.0, 0.1), (0.5, 0.1), (0.6, 0.2)])
def test_a_reading_arrives_every_measurement_interval(interval, period):
    env = gym.make("DroneRad-v7", scenario=SCENE, measurement_interval=interval, control_period=period)
    spm = round(interval / period)
    _, infos = fly(env, 4 * spm + 1)
    arrived = [info["new_reading"] for info in infos]
    assert arrived == [t % spm == 0 for t in range(len(infos))]
    sim = env.unwrapped._sim
    assert sim.counts[0] == 5
    np.testing.assert_array_equal(sim.readings[0, :5], [info["reading"] for info, new in zip(infos, arrived) if new])


def test_the_first_reading_is_taken_at_rest_at_the_start():
    env = gym.make("DroneRad-v7", scenario=SCENE, noise="none")
    _, info = env.reset(seed=0)
    sim = env.unwrapped._sim
    assert sim.counts[0] == 1 and info["new_reading"]
    start = np.array(SCENE.start_position)
    np.testing.assert_array_equal(sim.positions[0, 0], start)
    row = sim.paths[0, 0]
    for column in (b.PATH_A, b.PATH_B):
        weight, mean, cov = half(row, column)
        assert weight == 0.5 and np.all(cov == 0.0)
        np.testing.assert_array_equal(mean, start)
    np.testing.assert_array_equal(row[b.PATH_START_X : b.PATH_END_Y + 1], [*start, *start])
    expected = dose_rate(start, np.array(SCENE.source), SCENE.strength, SCENE.obstacle_array(), SCENE.background)
    assert info["reading"] == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("noise", ["none", "poisson"])
def test_path_rows_are_the_path_the_drone_flew(noise):
    env = gym.make("DroneRad-v7", scenario=SCENE, noise=noise)
    flown, infos = fly(env, 30)
    sim = env.unwrapped._sim
    assert sim.counts[0] == 4
    source, obstacles = np.array(SCENE.source), SCENE.obstacle_array(sim.obstacles.shape[1])
    for n in range(1, 4):
        points = flown[10 * (n - 1) + 1 : 10 * n + 1]  # the positions after each step of the interval
        row = sim.paths[0, n]
        for column, part in ((b.PATH_A, points[:5]), (b.PATH_B, points[5:])):
            weight, mean, cov = half(row, column)
            assert weight == 0.5
            np.testing.assert_allclose(mean, moments(part)[0], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(cov, moments(part)[1], rtol=1e-6, atol=1e-12)
        assert cov[0] + cov[2] > 1e-4  # the drone moved
        np.testing.assert_allclose(row[b.PATH_START_X : b.PATH_START_Y + 1], flown[10 * (n - 1)], rtol=1e-14)
        np.testing.assert_allclose(row[b.PATH_END_X : b.PATH_END_Y + 1], flown[10 * n], rtol=1e-14)
        np.testing.assert_allclose(sim.positions[0, n], points.mean(axis=0), rtol=1e-12)
        expected = dose_rate(points, source, SCENE.strength, obstacles, SCENE.background).mean()
        if noise == "none":
            assert sim.readings[0, n] == pytest.approx(expected, rel=1e-12)
        else:  # whole counts over the 1 s interval, within a few standard deviations
            assert sim.readings[0, n] == np.round(sim.readings[0, n])
            assert abs(sim.readings[0, n] - expected) < 5 * np.sqrt(expected)


def test_the_history_keeps_the_most_recent_readings_without_a_time_limit():
    env = DroneRadEnv(scenario=SCENE, max_episode_steps=20)  # no TimeLimit wrapper: it flies past its 3 readings' room
    capacity = env.config.history_capacity
    assert capacity == 3
    flown, infos = fly(env, 60, climb=0.1)
    assert infos[19]["cause"] == "" and infos[20]["cause"] == "time_limit"
    readings = [info["reading"] for info in infos if info["new_reading"]]
    assert len(readings) == 7
    sim = env._sim
    assert sim.counts[0] == capacity
    np.testing.assert_array_equal(sim.readings[0], readings[-capacity:])
    np.testing.assert_allclose(sim.paths[0, :, b.PATH_END_Y], flown[[40, 50, 60], 1], rtol=1e-14)
    assert np.all(np.diff(sim.positions[0, :, 1]) > 0)  # climbing: the latest are the highest
