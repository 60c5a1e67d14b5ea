"""benchmarks/bench.py: its references do the work they stand for."""

import importlib.util
import json
import symtable
import sys
from pathlib import Path

import numpy as np
import pytest

from drone_rad_env.radiation import dose_rate
from drone_rad_env.scenarios import MAX_UNIFORMS_PER_SCENE, ScenarioGenerator

_SPEC = importlib.util.spec_from_file_location("bench", Path(__file__).parents[1] / "benchmarks" / "bench.py")
bench = importlib.util.module_from_spec(_SPEC)
sys.modules["bench"] = bench  # (numba's parallel kernels find their module by name)
_SPEC.loader.exec_module(bench)


def _scenes(mu, n=8, seed=3):
    rng = np.random.default_rng(seed)
    scenes = ScenarioGenerator(mu_range=mu).sample_batch(rng.random((n, MAX_UNIFORMS_PER_SCENE)))
    points = np.stack([rng.uniform(-4.5, 9.5, (n, 6)), rng.uniform(0.5, 9.5, (n, 6))], axis=-1)
    return scenes, points, rng


def _floor(scenes, points, rates, low=1.0e3, high=1.0e6):
    """The floor's sums and masses after every reading of ``rates`` ``[n, readings]``, one call each."""
    n = len(points)
    nx, ny = bench.GRID
    cells, mass = np.zeros((n, 3, ny, nx)), np.empty((n, ny, nx))
    for j in range(points.shape[1]):
        bench._grid_floor(cells, np.ascontiguousarray(points[:, j]), np.ascontiguousarray(rates[:, j]),
                          scenes.background.astype(float), 1.0, scenes.obstacles, scenes.arena[:, 0].copy(),
                          scenes.arena[:, 1].copy(), scenes.arena[:, 2].copy(), low, high, mass)
    return cells, mass


def _centres(scenes):
    nx, ny = bench.GRID
    hx, hy = (scenes.arena[:, 1] - scenes.arena[:, 0]) / nx, scenes.arena[:, 2] / ny
    x = scenes.arena[:, :1] + (np.arange(nx) + 0.5) * hx[:, None]
    y = (np.arange(ny) + 0.5) * hy[:, None]
    return np.stack(np.broadcast_arrays(x[:, None, :], y[:, :, None]), axis=-1)  # [n, ny, nx, 2]


@pytest.mark.parametrize("mu", [(0.0, 0.0), (0.5, 2.0)], ids=["no attenuation", "attenuating"])
def test_the_belief_floor_is_a_normalised_posterior_that_finds_the_source(mu):
    """The floor the belief's update is timed against: noiseless readings at six spread points,
    added one at a time, of a source at a cell's centre (where the cell's chi-square is zero),
    leave that cell the heaviest."""
    scenes, points, _ = _scenes(mu)
    nx, ny = bench.GRID
    hx, hy = (scenes.arena[:, 1] - scenes.arena[:, 0]) / nx, scenes.arena[:, 2] / ny
    column = np.floor((scenes.source[:, 0] - scenes.arena[:, 0]) / hx)
    row = np.floor(scenes.source[:, 1] / hy)
    source = np.stack([scenes.arena[:, 0] + (column + 0.5) * hx, (row + 0.5) * hy], axis=1)
    rates = dose_rate(points, source[:, None], scenes.strength[:, None], scenes.obstacles[:, None],
                      scenes.background[:, None])
    _, mass = _floor(scenes, points, rates)
    np.testing.assert_allclose(mass.sum(axis=(1, 2)), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(mass.reshape(len(mass), -1).argmax(axis=1), row * nx + column)


@pytest.mark.parametrize("mu", [(0.0, 0.0), (0.5, 2.0)], ids=["no attenuation", "attenuating"])
def test_the_belief_floors_sums_and_masses_are_the_poisson_chi_square_of_eq_10(mu):
    """Poisson readings: each cell's sums are those of the weighted least squares of eq. 10 (the
    transmission through the obstacles' chords, weights ``1 / Var`` of a count rate), and its
    mass ``exp(-chi2 / 2)`` at the profiled strength, normalised."""
    scenes, points, rng = _scenes(mu)
    rates = dose_rate(points, scenes.source[:, None], scenes.strength[:, None], scenes.obstacles[:, None],
                      scenes.background[:, None])
    readings = rng.poisson(rates).astype(float)  # counts over a 1 s dwell
    low, high = 1.0e3, 1.0e6
    cells, mass = _floor(scenes, points, readings, low, high)
    centres = _centres(scenes)
    g = dose_rate(points[:, :, None, None, :], centres[:, None], 1.0, scenes.obstacles[:, None, None, None], 0.0)
    w = 1.0 / (readings + 1.0)
    net = readings - scenes.background[:, None]
    a = np.einsum("nj,njyx->nyx", w, g * g)
    b = np.einsum("nj,njyx->nyx", w * net, g)
    c = np.einsum("nj->n", w * net * net)[:, None, None]
    np.testing.assert_allclose(cells[:, 0], a, rtol=1e-10)
    np.testing.assert_allclose(cells[:, 1], b, rtol=1e-10, atol=1e-12 * np.abs(b).max())
    np.testing.assert_allclose(cells[:, 2], np.broadcast_to(c, a.shape), rtol=1e-10)
    k = np.clip(b / a, low, high)
    chi2 = a * k * k - 2.0 * b * k + c
    expected = np.exp(-0.5 * (chi2 - chi2.min(axis=(1, 2), keepdims=True)))
    np.testing.assert_allclose(mass, expected / expected.sum(axis=(1, 2), keepdims=True), rtol=1e-8, atol=1e-300)


def test_the_belief_floor_is_timed_on_its_problems():
    scenes, points, readings = bench._belief_problems(16, 5, (0.5, 2.0))
    seconds = bench.belief_floor_time(scenes, points, readings)
    assert np.isfinite(seconds) and seconds > 0


def test_the_endgames_misses_are_drones_at_a_wrong_estimate_for_more_than_a_reading():
    """benchmarks/endgame.py: Info on 40 of the suite's `default` scenes reaches a wrong estimate
    in some of them (a fifth of the suite's), and never in a way the env would have captured: at
    every miss the drone is farther than the capture radius from the source, and the capture
    comes more than a measurement interval later."""
    spec = importlib.util.spec_from_file_location("endgame", Path(__file__).parents[1] / "benchmarks" / "endgame.py")
    endgame = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(endgame)
    flights = endgame.fly_with_misses("DroneRad-v7", {}, "Info", 1_000_000, 40)
    missed = ~np.isnan(flights["miss"])
    assert flights["captured"].all() and 0 < missed.sum() < 40
    assert (flights["distance"][missed] > flights["capture_radius"]).all()
    assert (flights["time"][missed] - flights["miss"][missed] > flights["interval"]).all()
    assert np.isnan(flights["error"][~missed]).all() and (flights["error"][missed] >= 0).all()


def test_the_experts_flights_count_each_steps_readings_and_the_fits_iterations():
    """fly_expert's rows: every sub-environment reads at the close of each interval (from a
    common start), and the summaries' fits begin at the third reading (three parameters)."""
    record = bench.fly_expert(3, 0, steps=31)
    assert len(record) == 31
    readers = [row[1] for row in record]
    assert readers == [3 if k in (9, 19, 29) else 0 for k in range(31)]  # the 1 s intervals close at steps 10, 20, 30
    assert record[9][2] == 0.0  # the second reading: no fit yet
    assert record[19][2] >= 3.0  # the third: a fit in each
    assert all(seconds > 0.0 for seconds, _, _ in record)


def test_the_report_holds_each_figure_against_its_target(tmp_path, monkeypatch):
    """``--output``: each recorded figure is a row of ``bench.md`` and ``bench.json``, met or missed
    by its own target's direction; an unknown target or a figure that is not finite is refused."""
    monkeypatch.setattr(bench, "MEASURED", {})
    bench.record_figure("reset", 49.0, "CartPole's 5 us")  # at most 50 us: met
    bench.record_figure("scalar", 0.29, "a slow draw")  # at least 0.3: missed
    with pytest.raises(KeyError, match="no target 'speed'"):
        bench.record_figure("speed", 1.0, "")
    with pytest.raises(ValueError, match="not a finite number"):
        bench.record_figure("vector", float("nan"), "")
    bench.write_report(tmp_path, ["env"])
    report = json.loads((tmp_path / "bench.json").read_text())
    assert report["env_id"] == bench.ENV_ID and report["sections"] == ["env"]
    assert [(row["key"], row["met"]) for row in report["figures"]] == [("scalar", False), ("reset", True)]
    table = (tmp_path / "bench.md").read_text().splitlines()
    assert len(table) == 4 and table[2].endswith("| >= 0.3x | missed |") and table[3].endswith("| <= 50 us | met |")
    assert "0.29x (a slow draw)" in table[2] and "49 us (CartPole's 5 us)" in table[3]


def test_every_section_that_records_a_figure_reaches_the_modules_recorder():
    """A section that binds the recorder's name locally would fail at its first figure, after
    minutes of measuring (``section_belief`` once did: ``record = fly_circles(...)``)."""
    table = symtable.symtable(Path(bench.__file__).read_text(), bench.__file__, "exec")
    callers = [child for child in table.get_children()
               if child.get_type() == "function" and "record_figure" in child.get_identifiers()]
    assert {child.get_name() for child in callers} >= {"section_env", "section_belief", "section_ilqr", "section_experts",
                                                       "section_training"}
    for child in callers:
        assert child.lookup("record_figure").is_global(), child.get_name()
