"""agents.evaluation.episodes: the records, the chunks and the one episode loop."""

import math

import numpy as np
import pytest

from agents.evaluation import Chunk, load_protocol, merge_records, plan_chunks, run_chunk
from baselines import ILQRExpert, PDExpert
from helpers import Hover, WrongShape, _record


def test_records_compare_every_field_but_the_wall_time_and_nan_equals_nan():
    assert _record("PD", 0, True, 5.0, wall=1.0) == _record("PD", 0, True, 5.0, wall=2.0)
    assert _record("PD", 0, True, 5.0) != _record("PD", 0, True, 5.1)
    assert _record("PD", 0, False, 30.0, told=float("nan")) == _record("PD", 0, False, 30.0, told=math.nan)
    with pytest.raises(ValueError, match="twice"):
        merge_records([[_record("PD", 0, True, 5.0)], [_record("PD", 0, True, 5.0)]])


def test_chunks_cover_every_seed_once_and_presets_are_their_own_scenes():
    protocol = load_protocol().select(["paper", "weak"], episodes=150)
    chunks = plan_chunks(protocol, ["PD", "Oracle"])
    weak = [c for c in chunks if c.condition == "weak" and c.policy == "PD"]
    assert all(c.count <= protocol.chunk_size for c in weak)
    assert sorted(s for c in weak for s in c.seeds) == list(range(1_000_000, 1_000_150))
    paper = [c for c in chunks if c.condition == "paper" and c.policy == "PD"]
    assert sorted(c.env["scenario"] for c in paper) == ["paper_obstacle", "paper_open"]
    assert all(c.count == 1 and c.told for c in paper)


@pytest.mark.parametrize("policy, factory", [("PD", PDExpert), ("iLQR", ILQRExpert)])
def test_run_chunk_is_reproducible_and_equals_its_halves_merged(policy, factory):
    chunk = Chunk("default", {}, policy, 1_000_000, 5, told=True)
    records = run_chunk(chunk, factory)
    assert [r.seed for r in records] == list(chunk.seeds)
    assert run_chunk(chunk, factory) == records
    first, second = chunk.split(2)
    assert merge_records([run_chunk(second, factory), run_chunk(first, factory)]) == merge_records([records])
    captured = [r for r in records if r.success]
    assert captured and all(0 < r.time_s <= 30 and r.path_length_m > 0 and r.control_effort > 0 for r in captured)
    assert all(r.told_time_s <= r.time_s for r in captured if not math.isnan(r.told_time_s))


def test_every_policy_flies_the_same_scenes():
    pd = run_chunk(Chunk("cluttered", {"tier": "cluttered"}, "PD", 1_000_010, 3), PDExpert, trace=True)
    ilqr = run_chunk(Chunk("cluttered", {"tier": "cluttered"}, "iLQR", 1_000_010, 3), ILQRExpert, trace=[1_000_011])
    assert [r.trace.scenario for r in pd][1] == ilqr[1].trace.scenario
    assert ilqr[0].trace is None and ilqr[1].obstacles >= 5
    trace = pd[0].trace
    assert trace.states.shape == (round(pd[0].time_s / trace.dt) + 1, 6) and trace.controls.shape == (len(trace.states) - 1, 2)
    assert len(trace.readings) == len(trace.estimates) == len(trace.reliable) >= 1


def test_a_policy_returning_actions_of_the_wrong_shape_is_named():
    with pytest.raises(ValueError, match=r"policy 'mine:wrong' returned actions of shape \(2, 3\).*\[n, 2\]"):
        run_chunk(Chunk("default", {}, "mine:wrong", 1_000_000, 2), WrongShape)


class ActionsOnly(Hover):
    """A user's policy whose predict returns the actions alone, not SB3's (actions, state)."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation), 2))


def test_a_chunk_of_no_environment_or_of_another_is_refused_naming_it():
    with pytest.raises(ValueError, match="Chunk.env must be a mapping"):
        Chunk("default", None, "PD", 0, 1)
    with pytest.raises(ValueError, match=r"Chunk.env_id must be one of DroneRad's ids .*'CartPole-v1'"):
        Chunk("default", {}, "PD", 0, 1, env_id="CartPole-v1")


@pytest.mark.parametrize("count", [1, 2, 3])
def test_a_policy_returning_no_state_is_named(count):
    with pytest.raises(ValueError, match=r"policy 'mine:bare'.s predict\(\) returned ndarray \(%d, 2\); it must return "
                                         r"\(actions, state\)" % count):
        run_chunk(Chunk("default", {}, "mine:bare", 1_000_000, count), ActionsOnly)


class NotFinite(Hover):
    """A user's policy whose last row's action is NaN."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        action = np.zeros((len(observation), 2))
        action[-1, 1] = np.nan
        return action, state


def test_a_policy_returning_a_non_finite_action_is_named():
    with pytest.raises(ValueError, match=r"policy 'mine:nan' returned a non-finite action \[0.0, nan\] for observation row 1"):
        run_chunk(Chunk("default", {}, "mine:nan", 1_000_000, 2), NotFinite)


class Refusing(Hover):
    """A user's policy that refuses its observations."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        raise ValueError("flaky policy gave up")


def test_a_policy_s_own_refusal_names_the_policy_and_the_condition():
    with pytest.raises(ValueError, match=r"policy 'mine:refusing' refused to act in condition 'default' \(seeds "
                                         r"1000000-1000001\): flaky policy gave up"):
        run_chunk(Chunk("default", {}, "mine:refusing", 1_000_000, 2), Refusing)
