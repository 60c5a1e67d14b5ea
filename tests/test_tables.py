"""agents.evaluation.tables: Wilson and paired bootstrap intervals, the summaries, results.json and the commit."""

import json
from pathlib import Path
import math
import re
import subprocess

import numpy as np
import pytest

import drone_rad_env
from agents.evaluation import load_protocol, paired_time_ratio, summarise, wilson_interval, write_results
from agents.evaluation import tables
from helpers import _record


# -- intervals ---------------------------------------------------------------------------------


@pytest.mark.parametrize("successes, trials, low, high", [
    (81, 263, 0.2553, 0.3662), (15, 148, 0.0624, 0.1605), (0, 20, 0.0, 0.1611), (1, 29, 0.0061, 0.1718),
    (29, 29, 0.8830, 1.0),
])
def test_wilson_interval_matches_newcombes_table(successes, trials, low, high):
    """Newcombe (1998), Statistics in Medicine 17:857, Table I, method 3 (score, no continuity correction)."""
    assert wilson_interval(successes, trials) == pytest.approx((low, high), abs=5e-5)


def test_wilson_interval_holds_its_point_and_ends_exactly_at_zero_and_one():
    """At 0 and n successes a bound is 0 or 1 exactly: computed, it rounded to 1e-17 inside (at 0
    of 14, n of 10 and n of 100 among 519 counts up to 1000), the point fell outside its own
    interval, and the ranking plot's error bars were refused as negative."""
    for trials in range(1, 1001):
        assert wilson_interval(0, trials)[0] == 0.0 and wilson_interval(trials, trials)[1] == 1.0
        for successes in {0, 1, trials // 2, trials - 1, trials}:
            low, high = wilson_interval(successes, trials)
            assert 0.0 <= low <= successes / trials <= high <= 1.0


def test_wilson_interval_refuses_impossible_counts():
    for successes, trials in ((1, 0), (-1, 5), (6, 5), (1.5, 3), (1, 3.0), (True, 2)):
        with pytest.raises(ValueError, match="successes"):
            wilson_interval(successes, trials)


def test_paired_bootstrap_covers_a_known_ratio_and_is_reproducible():
    rng = np.random.default_rng(1)
    reference = rng.uniform(2.0, 10.0, 300)
    noise = np.exp(rng.normal(0.0, 0.2, 300))  # log-symmetric: the median ratio stays 1.5
    records = [_record("Oracle", i, True, float(t)) for i, t in enumerate(reference)]
    records += [_record("Info", i, True, float(1.5 * t * e)) for i, (t, e) in enumerate(zip(reference, noise))]
    records += [_record("Info", 1000 + i, True, 1.0) for i in range(20)]  # the oracle flew none of these: not shared
    records += [_record("Oracle", 2000 + i, True, 1.0) for i in range(20)] + [_record("Info", 2000 + i, False, 30.0) for i in range(20)]

    ratio = paired_time_ratio(records, "c", "Info", "Oracle", resamples=2000, seed=3)
    assert ratio.shared == 300
    assert ratio.low < 1.5 < ratio.high and ratio.high - ratio.low < 0.4
    assert ratio.low < ratio.ratio < ratio.high
    assert paired_time_ratio(records, "c", "Info", "Oracle", resamples=2000, seed=3) == ratio
    assert paired_time_ratio(records, "c", "Info", "Oracle", resamples=2000, seed=4) != ratio
    assert paired_time_ratio(records, "other", "Info", "Oracle").shared == 0


def test_a_paired_ratio_of_few_shared_episodes_has_no_interval():
    """The bootstrap of two episodes takes three values: its "95 % interval" would be the range
    of their two ratios. Below ``MIN_BOOTSTRAP_PAIRS`` shared episodes the ratio stands alone."""
    def ratio(n):
        records = [_record("Oracle", i, True, 2.0 + 0.1 * i) for i in range(n)]
        records += [_record("Info", i, True, (2.0 + 0.1 * i) * (1.5 + 0.1 * (i % 3))) for i in range(n)]
        return paired_time_ratio(records, "c", "Info", "Oracle", resamples=500)

    few, enough = ratio(tables.MIN_BOOTSTRAP_PAIRS - 1), ratio(tables.MIN_BOOTSTRAP_PAIRS)
    assert few.shared == tables.MIN_BOOTSTRAP_PAIRS - 1 and math.isfinite(few.ratio)
    assert math.isnan(few.low) and math.isnan(few.high)
    assert enough.low <= enough.ratio <= enough.high and enough.low < enough.high


def test_summaries_count_the_causes_and_measure_the_overhead_against_the_reference():
    records = [_record("Oracle", s, True, 2.0, told=2.0) for s in range(4)]
    records += [_record("PD", 0, True, 6.0, told=3.0), _record("PD", 1, True, 4.0, told=3.0),
                _record("PD", 2, False, 30.0), _record("PD", 3, False, 30.0)]
    by_policy = {s.policy: s for s in summarise(records, resamples=200)}
    pd, oracle = by_policy["PD"], by_policy["Oracle"]
    assert (pd.episodes, pd.success_rate, pd.timeout_rate, pd.median_time_s) == (4, 0.5, 0.5, 5.0)
    assert (pd.success_low, pd.success_high) == pytest.approx(wilson_interval(2, 4))
    assert pd.median_told_time_s == 3.0 and pd.told_success_rate == 0.5
    assert pd.overhead == pytest.approx(2.5) and pd.overhead_shared == 2
    assert oracle.overhead == 1.0 and math.isnan(oracle.overhead_low)
    table = tables.format_table([pd, oracle], "c")
    assert "| PD | 50.0% [15.0, 85.0] |" in table and "| 2.50x |" in table  # two shared episodes: no bootstrap interval
    assert "| 3.0 (50% captured) |" in table and "| 2.0 | 1.00x |" in table  # the told flights that did not capture shown


# -- results -----------------------------------------------------------------------------------


def test_results_json_records_the_versions_the_commit_and_the_protocol(tmp_path):
    records = [_record("PD", 0, True, 4.0, told=3.0), _record("PD", 1, False, 30.0)]
    summaries = summarise(records)
    protocol = load_protocol()
    paths = write_results(tmp_path, records, summaries, protocol=protocol)
    document = json.loads(paths["results"].read_text())
    meta = document["metadata"]
    assert meta["package_version"] == drone_rad_env.__version__
    assert meta["git_commit"] is None or re.fullmatch(r"[0-9a-f]{40}", meta["git_commit"])
    assert (meta["git_modified"] is None) == (meta["git_commit"] is None)
    assert meta["git_modified"] is None or all(isinstance(path, str) for path in meta["git_modified"])
    assert set(meta["libraries"]) >= {"numpy", "numba", "gymnasium", "stable-baselines3", "torch"}
    assert all(meta["libraries"][name] for name in ("numpy", "numba", "gymnasium", "stable-baselines3", "torch"))
    assert meta["protocol"] == protocol.as_dict()
    # the machine: numpy's SIMD kernels decide Info's flights in the last bit
    assert meta["cpu"] is None or isinstance(meta["cpu"], str)
    assert meta["numpy_simd"] is None or all(isinstance(name, str) for name in meta["numpy_simd"])
    assert document["episodes"][1]["told_time_s"] is None  # NaN is null
    assert paths["episodes"].read_text().splitlines()[0].startswith("condition,policy,seed,scenario")
    assert meta["checkpoint"] is None  # no PPO row


def test_results_json_records_the_ppo_rows_checkpoint(tmp_path):
    from agents import SHIPPED_CHECKPOINT

    records = [_record("PPO", 0, True, 4.0)]
    paths = write_results(tmp_path, records, summarise(records), checkpoint=SHIPPED_CHECKPOINT)
    recorded = json.loads(paths["results"].read_text())["metadata"]["checkpoint"]
    import hashlib

    assert recorded == {"path": "agents/checkpoints/ppo_dronerad",
                        "sha256": {name: hashlib.sha256((SHIPPED_CHECKPOINT / name).read_bytes()).hexdigest()
                                   for name in ("model.zip", "normalizer.npz", "config.yml")}}
    elsewhere = write_results(tmp_path / "b", records, summarise(records), checkpoint=tmp_path / "run")["results"]
    assert json.loads(elsewhere.read_text())["metadata"]["checkpoint"] == {"path": str((tmp_path / "run").resolve()), "sha256": {}}


def test_git_commit_is_none_without_git(monkeypatch):
    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(subprocess, "run", no_git)
    assert tables.git_commit() is None and tables.git_modified() is None


def test_git_modified_names_the_tracked_files_that_differ_from_the_commit(tmp_path, monkeypatch):
    """A run on uncommitted code says which files differ (``git status --porcelain``'s paths)."""
    outputs = {"--show-toplevel": str(Path(tables.__file__).resolve().parents[2]) + "\n",
               "status": " M benchmarks/bench.py\nM  README.md\n"}

    def fake_git(command, **kwargs):
        out = next(text for key, text in outputs.items() if key in command)
        return subprocess.CompletedProcess(command, 0, stdout=out, stderr="")

    monkeypatch.setattr(subprocess, "run", fake_git)
    assert tables.git_modified() == ["README.md", "benchmarks/bench.py"]
