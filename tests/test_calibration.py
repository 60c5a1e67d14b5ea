"""agents.evaluation.calibration: the figures, their intervals over flights, the table and ``drone-rad calibration``.

The bounds the belief must meet on these figures are asserted in ``tests/test_belief.py``."""

import json

import numpy as np
import pytest

from agents.cli import main
from agents.evaluation.tables import wilson_interval
from agents.evaluation.calibration import (Judged, calibrate, calibration_figures, flight_bootstrap, judge_flights,
                                           judge_in_env, synthetic_flights)


def judged_of(error, radius, reliable, flight):
    return Judged(np.asarray(error, float), np.asarray(radius, float), np.asarray(reliable, bool), np.asarray(flight))


def test_the_figures_count_what_they_say():
    # 6 estimates of 2 flights: radii in each band, two reliable of which one is 4 m off
    judged = judged_of(error=[0.1, 2.0, 0.5, 5.0, 4.0, 0.2], radius=[0.5, 1.5, 2.0, 4.0, 1.9, 0.3],
                       reliable=[True, False, False, False, True, False], flight=[0, 0, 0, 1, 1, 1])
    figures = calibration_figures(judged)
    assert figures["n"] == 6 and figures["flights"] == 2
    assert figures["coverage"] == pytest.approx(3 / 6)  # 0.1 <= 0.5, 0.5 <= 2.0, 0.2 <= 0.3
    assert figures["coverage < 1 m"] == pytest.approx(2 / 2) and figures["n < 1 m"] == 2
    assert figures["coverage 1-3 m"] == pytest.approx(1 / 3) and figures["n 1-3 m"] == 3
    assert figures["coverage > 3 m"] == 0.0 and figures["n > 3 m"] == 1
    assert figures["coverage reliable"] == pytest.approx(1 / 2) and figures["n reliable"] == 2
    assert figures["far reliable"] == pytest.approx(1 / 2) and figures["n far reliable"] == 1
    assert figures["reliable share"] == pytest.approx(2 / 6)


def test_a_band_with_no_estimates_is_nan_not_zero():
    figures = calibration_figures(judged_of([0.1], [0.5], [False], [0]))
    assert np.isnan(figures["coverage > 3 m"]) and np.isnan(figures["coverage reliable"]) and np.isnan(figures["far reliable"])


def test_the_interval_is_over_flights_not_estimates():
    # 100 flights of 50 estimates each, every estimate of a flight inside or every one outside: the
    # share's spread is that of 100 flights (sd 0.05), not of 5000 estimates (sd 0.007)
    rng = np.random.default_rng(1)
    inside = np.repeat(rng.permutation(np.arange(100) < 50), 50)
    judged = judged_of(np.where(inside, 0.5, 2.0), np.ones(5000), np.zeros(5000), np.repeat(np.arange(100), 50))
    low, high = flight_bootstrap(judged, resamples=2000)["coverage"]
    assert low < 0.5 < high
    assert 0.08 < (high - low) / 2 < 0.12  # 1.96 sd
    with pytest.raises(ValueError, match="no estimates"):
        flight_bootstrap(judged_of([], [], [], []))


def test_calibrate_writes_the_table_of_the_functions_it_names(tmp_path):
    table = calibrate(tmp_path, synthetic=4, seeds=(5,), num_envs=3, steps=40, progress=False)
    assert (tmp_path / "calibration.md").read_text() == table
    assert (tmp_path / "calibration.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = table.splitlines()
    assert lines[0].count("|") == 5  # the label and three columns
    data = json.loads((tmp_path / "calibration.json").read_text())
    assert list(data) == ["synthetic, 4 flights x 30 readings", "in the env, default", "in the env, attenuating"]
    # each column is what its function gives on its own
    expected = {"synthetic, 4 flights x 30 readings": judge_flights(synthetic_flights(4, seed=0), range(1, 31)),
                "in the env, default": judge_in_env(3, 5, 40, attenuation=False),
                "in the env, attenuating": judge_in_env(3, 5, 40, attenuation=True)}
    for title, judged in expected.items():
        figures = calibration_figures(judged)
        for name, value in figures.items():
            written = data[title]["figures"][name]
            assert (written is None and np.isnan(value)) or written == pytest.approx(value), (title, name)
        low, high = data[title]["intervals"]["coverage"]
        assert low <= figures["coverage"] <= high


def test_the_command_prints_and_writes_the_table(tmp_path, capsys):
    assert main(["calibration", "--output", str(tmp_path), "--synthetic", "2", "--seeds", "3", "--num-envs", "2",
                 "--steps", "20", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert printed == (tmp_path / "calibration.md").read_text()
    assert "reliable estimates more than 3 m off" in printed
    # the synthetic flights' own seed (they were drawn from seed 0 whatever the command said)
    assert main(["calibration", "--output", str(tmp_path / "other"), "--synthetic", "8", "--synthetic-seed", "11",
                 "--seeds", "3", "--num-envs", "2", "--steps", "20", "--no-progress"]) == 0
    written = json.loads((tmp_path / "other" / "calibration.json").read_text())["synthetic, 8 flights x 30 readings"]
    expected = calibration_figures(judge_flights(synthetic_flights(8, seed=11), range(1, 31)))
    assert written["figures"]["coverage"] == pytest.approx(expected["coverage"])
    seed_zero = calibration_figures(judge_flights(synthetic_flights(8, seed=0), range(1, 31)))
    assert expected["n reliable"] != seed_zero["n reliable"]


@pytest.mark.parametrize("keywords, message", [
    ({"synthetic": 0}, "synthetic must be a whole number >= 1"), ({"num_envs": 0}, "num_envs must be a whole number >= 1"),
    ({"steps": 2.5}, "steps must be a whole number >= 1"), ({"seeds": ()}, "seeds must hold at least one seed"),
    ({"seeds": (1, -1)}, "seeds must be whole numbers >= 0, got -1"), ({"seeds": (3, 3)}, "seeds 3 and 3 are 0 apart"),
    ({"seeds": (1, 2)}, r"seeds 1 and 2 are 1 apart, less than num_envs \(64\).*the same episodes"),
    ({"num_envs": 101}, r"seeds 100 and 200 are 100 apart, less than num_envs \(101\)"),
    ({"synthetic_seed": -2}, "synthetic_seed must be a whole number >= 0, got -2"),
])
def test_a_bad_calibration_argument_is_named(keywords, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        calibrate(tmp_path / "out", progress=False, **keywords)
    assert not (tmp_path / "out").exists()  # refused before anything is made


def test_a_share_every_resample_agrees_on_gets_the_wilson_interval_of_its_flights():
    # 0 of 26 reliable estimates far off, in 13 flights: no resample moves the share from 0
    judged = judged_of(np.full(26, 0.5), np.ones(26), np.ones(26), np.repeat(np.arange(13), 2))
    low, high = flight_bootstrap(judged)["far reliable"]
    assert low == 0.0 and high == pytest.approx(wilson_interval(0, 13)[1])
    assert high > 0.1


def test_the_plot_needs_a_judged_set(tmp_path):
    from agents.evaluation.plots import plot_calibration

    with pytest.raises(ValueError, match="at least one judged set"):
        plot_calibration(tmp_path / "c.png", {})
    assert not (tmp_path / "c.png").exists()


def test_a_folder_reused_says_how_many_files_it_replaced(tmp_path, capsys):
    """calibration overwrote an earlier run's files silently (compare and train say "replaced N files")."""
    arguments = ["calibration", "--output", str(tmp_path), "--synthetic", "1", "--seeds", "1", "--num-envs", "1",
                 "--steps", "1", "--no-progress"]
    (tmp_path / "notes.txt").write_text("mine")
    assert main(arguments) == 0
    assert "replaced" not in capsys.readouterr().out
    assert main(arguments) == 0
    assert capsys.readouterr().out.startswith(f"replaced 3 files of an earlier run in {tmp_path}/\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json", "calibration.md", "calibration.png", "notes.txt"]
