"""benchmarks/bench.py: its references do the work they stand for."""

import importlib.util
import sys
from pathlib import Path

import numpy as np

from drone_rad_env.radiation import dose_rate
from drone_rad_env.scenarios import MAX_UNIFORMS_PER_SCENE, ScenarioGenerator

_SPEC = importlib.util.spec_from_file_location("bench", Path(__file__).parents[1] / "benchmarks" / "bench.py")
bench = importlib.util.module_from_spec(_SPEC)
sys.modules["bench"] = bench  # (numba's parallel kernels find their module by name)
_SPEC.loader.exec_module(bench)


def test_the_belief_floor_is_a_normalised_posterior_that_finds_the_source():
    """The floor the belief's update is timed against: noiseless readings at six spread points,
    added one at a time through attenuating obstacles, of a source at a cell's centre (where the
    cell's chi-square is zero), leave that cell the heaviest."""
    rng = np.random.default_rng(3)
    n = 8
    scenes = ScenarioGenerator(mu_range=(0.5, 2.0)).sample_batch(rng.random((n, MAX_UNIFORMS_PER_SCENE)))
    nx, ny = bench.GRID
    hx, hy = (scenes.arena[:, 1] - scenes.arena[:, 0]) / nx, scenes.arena[:, 2] / ny
    column = np.floor((scenes.source[:, 0] - scenes.arena[:, 0]) / hx)
    row = np.floor(scenes.source[:, 1] / hy)
    source = np.stack([scenes.arena[:, 0] + (column + 0.5) * hx, (row + 0.5) * hy], axis=1)
    points = np.stack([rng.uniform(-4.5, 9.5, (n, 6)), rng.uniform(0.5, 9.5, (n, 6))], axis=-1)
    rates = dose_rate(points, source[:, None], scenes.strength[:, None], scenes.obstacles[:, None],
                      scenes.background[:, None])
    cells, mass = np.zeros((n, 3, ny, nx)), np.empty((n, ny, nx))
    low, high = 1.0e3, 1.0e6
    for j in range(points.shape[1]):
        bench._grid_floor(cells, np.ascontiguousarray(points[:, j]), np.ascontiguousarray(rates[:, j]),
                          scenes.background.astype(float), 1.0, scenes.obstacles, scenes.arena[:, 0].copy(),
                          scenes.arena[:, 1].copy(), scenes.arena[:, 2].copy(), low, high, mass)
    np.testing.assert_allclose(mass.sum(axis=(1, 2)), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(mass.reshape(n, -1).argmax(axis=1), row * nx + column)


def test_the_endgame_finds_misses_before_the_episodes_end():
    """benchmarks/endgame.py: Info on 20 of the suite's `default` scenes reaches a wrong estimate
    in some of them (68 of 200 in the suite), always before the episode ends, and not in all."""
    spec = importlib.util.spec_from_file_location("endgame", Path(__file__).parents[1] / "benchmarks" / "endgame.py")
    endgame = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(endgame)
    flights = endgame.fly_with_misses("DroneRad-v4", {}, "Info", 1_000_000, 20)
    missed = ~np.isnan(flights["miss"])
    assert flights["captured"].all() and 0 < missed.sum() < 20
    assert (flights["miss"][missed] < flights["time"][missed]).all()
    assert (flights["error"][missed] > 0).all() and np.isnan(flights["error"][~missed]).all()
