"""benchmarks/profile_belief.py: it replays what the environment did, and cuts where it says."""

import ast
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from drone_rad_env import belief
from drone_rad_env.config import DroneRadConfig

_SPEC = importlib.util.spec_from_file_location("profile_belief", Path(__file__).parents[1] / "benchmarks" / "profile_belief.py")
profile_belief = importlib.util.module_from_spec(_SPEC)
sys.modules["profile_belief"] = profile_belief  # (numba's kernels find their module by name)
_SPEC.loader.exec_module(profile_belief)


def test_the_stage_copy_cuts_the_summary_once_at_each_anchor_and_counts_its_fits():
    """The copy is valid Python whose summary returns at each cut, in the order of the stages, and
    whose fits count themselves; the belief's own source is untouched."""
    text = profile_belief.stage_source()
    tree = ast.parse(text)
    summarize = next(node for node in tree.body if isinstance(node, ast.FunctionDef) and node.name == "summarize")
    assert [arg.arg for arg in summarize.args.args][-1] == "stop"
    body = ast.get_source_segment(text, summarize)
    positions = [body.index(f"if stop == {stop}:\n        return\n" + anchor) for anchor, stop in profile_belief._CUTS]
    assert positions == sorted(positions) and len(set(positions)) == len(profile_belief._CUTS)
    assert "tally[2] += 1" in text and "cache=True" not in text
    assert "stop" not in Path(belief.__file__).read_text().split("def summarize(", 1)[1].split(":", 1)[0]
    assert len(profile_belief.STAGES) == 2 + len(profile_belief._CUTS) + 1  # clear, add, one per cut, the rest
    kinds = len(profile_belief.STARTS)  # each kind of start's block opens its count once, in order, and the last is closed
    opened = [body.index("started = tally[1]\n" + anchor) for _, anchor, _ in profile_belief.STARTS]
    closed = [body.index(f"tally[tally.shape[0] - {kinds} + {k}] += tally[1] - started") for k in range(kinds - 1)]
    closed.append(body.index("tally[tally.shape[0] - 1] += tally[1] - started\n    n_fits = tally[0]"))
    assert opened == sorted(opened) and all(o < c for o, c in zip(opened, closed))
    assert all(c < o for c, o in zip(closed[:-1], opened[1:]))  # (a block is closed where the next one opens)


def test_an_anchor_the_source_no_longer_holds_is_named():
    anchors = profile_belief._CUTS
    try:
        profile_belief._CUTS = (("    # 9. a stage that is not there", 9),)
        with pytest.raises(ValueError, match="a stage that is not there"):
            profile_belief.stage_source()
    finally:
        profile_belief._CUTS = anchors


def test_a_recorded_flight_replays_bit_for_bit_and_a_changed_record_does_not():
    """The replay of the env's own updates reproduces its reports and posteriors exactly (the
    profile times what the env does); a record changed in one reading is caught."""
    recorder = profile_belief.Recorder()
    profile_belief.bench.fly_circles(3, 0, steps=45, watch=recorder)
    data = recorder.arrays()
    assert len(data["count"]) == 3 * 4 and set(data["count"]) == {2, 3, 4, 5}  # readings 2-5 of each env
    settings = belief.settings_row(DroneRadConfig().belief)
    profile_belief.check_replay(data, False, settings)
    resets = profile_belief.record_resets(3)
    profile_belief.check_replay(resets, True, settings)
    data["readings"][5, data["count"][5] - 1] *= 1.5
    with pytest.raises(RuntimeError, match="bit for bit"):
        profile_belief.check_replay(data, False, settings)


def test_a_flight_with_no_update_is_refused():
    with pytest.raises(ValueError, match="no update"):
        profile_belief.Recorder().arrays()
