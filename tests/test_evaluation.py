"""agents.evaluation: the protocol, the one episode loop, told the source, the tables, compare and its CLI."""

import ast
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import drone_rad_env
from agents.cli import main
from agents.evaluation import (Chunk, EpisodeRecord, TellTheSource, load_protocol, merge_records, paired_time_ratio,
                               plan_chunks, resolve_policy, run_chunk, summarise, wilson_interval, write_results)
from agents.evaluation import tables
from agents.evaluation.plots import save_gif
from baselines import ILQRExpert, PDExpert
from drone_rad_env.interface import EnvView

ROOT = Path(__file__).resolve().parents[1]


class Hover:
    """A user's policy for the ``--policy module:factory`` test: hover wherever the drone is."""

    def __init__(self, env):
        self.env = env

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation), 2), dtype=np.float32), state


def _record(policy, seed, success, time_s, condition="c", scenario="random", told=math.nan, wall=0.0):
    return EpisodeRecord(condition, policy, seed, scenario, 0, success, "capture" if success else "time_limit", time_s,
                         0.0, 0.0, 0.0, told, wall)


# -- intervals -----------------------------------------------------------------------------------

@pytest.mark.parametrize("successes, trials, low, high", [
    (81, 263, 0.2553, 0.3662), (15, 148, 0.0624, 0.1605), (0, 20, 0.0, 0.1611), (1, 29, 0.0061, 0.1718),
    (29, 29, 0.8830, 1.0),
])
def test_wilson_interval_matches_newcombes_table(successes, trials, low, high):
    """Newcombe (1998), Statistics in Medicine 17:857, Table I, method 3 (score, no continuity correction)."""
    assert wilson_interval(successes, trials) == pytest.approx((low, high), abs=5e-5)


def test_wilson_interval_refuses_impossible_counts():
    for successes, trials in ((1, 0), (-1, 5), (6, 5)):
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
    assert "| PD | 50.0% [15.0, 85.0] |" in table and "2.50x [" in table


def test_records_compare_every_field_but_the_wall_time_and_nan_equals_nan():
    assert _record("PD", 0, True, 5.0, wall=1.0) == _record("PD", 0, True, 5.0, wall=2.0)
    assert _record("PD", 0, True, 5.0) != _record("PD", 0, True, 5.1)
    assert _record("PD", 0, False, 30.0, told=float("nan")) == _record("PD", 0, False, 30.0, told=math.nan)
    with pytest.raises(ValueError, match="twice"):
        merge_records([[_record("PD", 0, True, 5.0)], [_record("PD", 0, True, 5.0)]])


# -- the protocol -------------------------------------------------------------------------------

def test_the_shipped_protocol_is_the_benchmark():
    protocol = load_protocol()
    assert protocol.env_id == "DroneRad-v1" and protocol.first_seed == 1_000_000
    assert protocol.policies == ("PD", "iLQR", "Info", "PPO", "Oracle") and protocol.reference == "Oracle"
    counts = {name: c.episodes for name, c in protocol.conditions.items()}
    assert all(counts[name] >= 200 for name in ("default", "weak", "shielded", "cluttered"))
    assert all(counts[name] >= 100 for name in ("open_field", "obstacles", "attenuating"))
    paper = protocol.conditions["paper"]
    assert paper.scenarios == ("paper_open", "paper_obstacle") and paper.env == {"noise": "none"} and paper.total_episodes == 2
    assert protocol.conditions["weak"].env == {"tier": "weak"}
    assert all("max_episode_steps" not in c.env for c in protocol.conditions.values())
    assert load_protocol(protocol.source) == protocol


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _shipped_text() -> str:
    return (ROOT / "agents" / "evaluation" / "protocol.yml").read_text()


@pytest.mark.parametrize("edit, key", [
    (lambda t: t.replace("env: {tier: weak}", "env: {tier: weak, max_obstacle: 3}"), r"conditions\.weak\.env.*max_obstacle"),
    (lambda t: t.replace("env: {tier: weak}", "env: {tier: hard}"), r"conditions\.weak\.env.*tier"),
    (lambda t: t.replace("env: {tier: weak}", "env: {tier: weak, max_episode_steps: 600}"), r"conditions\.weak\.env\.max_episode_steps"),
    (lambda t: t.replace("    env: {tier: weak}\n    episodes: 200", "    env: {tier: weak}\n    episode: 200"), r"conditions\.weak\.episode\b"),
    (lambda t: t.replace("scenarios: [paper_open, paper_obstacle]", "scenarios: [paper_closed]"), r"conditions\.paper\.scenarios"),
    (lambda t: t.replace("first_seed: 1000000", "first_seed: -1"), r"first_seed"),
    (lambda t: t.replace("policies: [PD, iLQR, Info, PPO, Oracle]", "policies: [PD, LQR]"), r"policies.*'LQR'"),
    (lambda t: t.replace("chunk_size: 64", "chunk_sise: 64"), r"chunk_sise"),
    (lambda t: t.replace("env_id: DroneRad-v1", "env_id: DroneRad-v0"), r"env_id.*DroneRad-v0"),
    (lambda t: t.replace("told_the_source: true", "told_the_source: yes please"), r"told_the_source"),
    (lambda t: t.replace("ranking: [default, weak, shielded, cluttered]", "ranking: [default, hard]"), r"ranking"),
])
def test_protocol_errors_name_the_file_and_the_key(tmp_path, edit, key):
    path = _write(tmp_path / "mine.yml", edit(_shipped_text()))
    with pytest.raises(ValueError, match=key) as error:
        load_protocol(path)
    assert str(path) in str(error.value)


def test_a_protocol_that_cannot_be_read_or_parsed_is_an_error_naming_the_file(tmp_path):
    with pytest.raises(ValueError, match=r"cannot read the protocol .*missing\.yml"):
        load_protocol(tmp_path / "missing.yml")
    with pytest.raises(ValueError, match=r"broken\.yml is not valid YAML"):
        load_protocol(_write(tmp_path / "broken.yml", "conditions: [unclosed\n"))
    with pytest.raises(ValueError, match=r"list\.yml: a protocol is a mapping"):
        load_protocol(_write(tmp_path / "list.yml", "- 1\n- 2\n"))


def test_chunks_cover_every_seed_once_and_presets_are_their_own_scenes():
    protocol = load_protocol().select(["paper", "weak"], episodes=150)
    chunks = plan_chunks(protocol, ["PD", "Oracle"])
    weak = [c for c in chunks if c.condition == "weak" and c.policy == "PD"]
    assert all(c.count <= protocol.chunk_size for c in weak)
    assert sorted(s for c in weak for s in c.seeds) == list(range(1_000_000, 1_000_150))
    paper = [c for c in chunks if c.condition == "paper" and c.policy == "PD"]
    assert sorted(c.env["scenario"] for c in paper) == ["paper_obstacle", "paper_open"]
    assert all(c.count == 1 and c.told for c in paper)


# -- the episode loop ---------------------------------------------------------------------------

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


def test_told_the_source_puts_the_truth_in_the_belief():
    env = TellTheSource(gym.make_vec("DroneRad-v1", num_envs=3, vectorization_mode="vector_entry_point", tier="weak"))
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


def test_told_the_source_is_the_oracles_time_for_the_ilqr_expert():
    """Told the truth, the iLQR expert flies to it: its told time is close to the oracle's own."""
    chunk = Chunk("default", {}, "iLQR", 1_000_000, 4, told=True)
    records = run_chunk(chunk, ILQRExpert)
    oracle = run_chunk(Chunk("default", {}, "Oracle", 1_000_000, 4))
    for told, reference in zip(records, oracle):
        assert told.told_time_s <= reference.time_s + 1.5


def test_frames_of_a_small_chunk_make_a_gif(tmp_path):
    (record,) = run_chunk(Chunk("paper", {"scenario": "paper_open", "noise": "none"}, "PD", 0, 1), PDExpert, frames=True)
    frames = record.trace.frames
    assert len(frames) == len(record.trace.states) and frames[0].shape == (480, 640, 3) and frames[0].dtype == np.uint8
    path = save_gif(tmp_path / "flight.gif", frames[::5], fps=10)
    assert path.stat().st_size > 1000


def test_the_gif_renders_a_captured_scene_with_obstacles(tmp_path):
    from agents.evaluation.compare import _gif

    records = run_chunk(Chunk("default", {}, "PPO", 1_000_000, 4), PDExpert)  # the PD expert flown as the PPO row
    assert any(r.success and r.obstacles for r in records)
    path = _gif(tmp_path / "ppo_flight.gif", load_protocol().select(["default"]), records, PDExpert)
    assert path.stat().st_size > 10_000


# -- results, compare and the command line ------------------------------------------------------

def test_results_json_records_the_versions_the_commit_and_the_protocol(tmp_path):
    records = [_record("PD", 0, True, 4.0, told=3.0), _record("PD", 1, False, 30.0)]
    summaries = summarise(records)
    protocol = load_protocol()
    paths = write_results(tmp_path, records, summaries, protocol=protocol)
    document = json.loads(paths["results"].read_text())
    meta = document["metadata"]
    assert meta["package_version"] == drone_rad_env.__version__
    assert meta["git_commit"] is None or re.fullmatch(r"[0-9a-f]{40}", meta["git_commit"])
    assert set(meta["libraries"]) >= {"numpy", "numba", "gymnasium", "stable-baselines3", "torch"}
    assert all(meta["libraries"][name] for name in ("numpy", "numba", "gymnasium", "stable-baselines3", "torch"))
    assert meta["protocol"] == protocol.as_dict()
    assert document["episodes"][1]["told_time_s"] is None  # NaN is null
    assert paths["episodes"].read_text().splitlines()[0].startswith("condition,policy,seed,scenario")


def test_git_commit_is_none_without_git(monkeypatch):
    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(subprocess, "run", no_git)
    assert tables.git_commit() is None


def test_compare_runs_a_users_policy_given_as_module_factory(tmp_path, capsys):
    output = tmp_path / "out"
    code = main(["compare", "--conditions", "paper", "weak", "--episodes", "2", "--policies", "PD", "Oracle",
                 "--policy", "test_evaluation:Hover", "--output", str(output), "--no-progress", "--no-gif"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "| test_evaluation:Hover | 0.0% [" in printed
    rows = (output / "summary.csv").read_text()
    assert rows.count("test_evaluation:Hover") == 2  # paper and weak
    for name in ("summary.md", "episodes.csv", "results.json", "ranking.png", "trajectories_paper.png", "trajectories_weak.png"):
        assert (output / name).is_file(), name
    document = json.loads((output / "results.json").read_text())
    hover = [e for e in document["episodes"] if e["policy"] == "test_evaluation:Hover"]
    assert len(hover) == 4 and all(e["cause"] == "time_limit" and e["time_s"] == 30.0 for e in hover)
    assert document["metadata"]["protocol"]["policies"] == ["PD", "Oracle", "test_evaluation:Hover"]  # what ran


def test_a_users_policy_module_is_found_in_the_current_directory(tmp_path, monkeypatch):
    """As ``python -m`` would: the console script has no current directory on sys.path."""
    (tmp_path / "policy_in_the_cwd.py").write_text("def make(env):\n    return env\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    before = list(sys.path)
    try:
        factory = resolve_policy("policy_in_the_cwd:make")
    finally:
        sys.modules.pop("policy_in_the_cwd", None)
    assert factory.__module__ == "policy_in_the_cwd" and factory("env") == "env"
    assert sys.path == before  # restored


class WrongShape(Hover):
    """A user's policy that returns three numbers per observation."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation), 3), dtype=np.float32), state


def test_a_policy_returning_actions_of_the_wrong_shape_is_named():
    with pytest.raises(ValueError, match=r"policy 'mine:wrong' returned actions of shape \(2, 3\).*\[n, 2\]"):
        run_chunk(Chunk("default", {}, "mine:wrong", 1_000_000, 2), WrongShape)


@pytest.mark.parametrize("arguments, message", [
    (["--policy", "no_such_module_here:make"], "no_such_module_here"),
    (["--policy", "test_evaluation:Nothing"], "test_evaluation.Nothing"),
    (["--policies", "LQR"], "unknown policy 'LQR'"),
    (["--conditions", "hard"], "unknown condition"),
    (["--episodes", "0"], "episodes"),
])
def test_compare_errors_are_one_line_and_exit_code_2(tmp_path, capsys, arguments, message):
    code = main(["compare", "--policies", "PD", "--conditions", "paper", "--output", str(tmp_path), "--no-progress",
                 *arguments])
    error = capsys.readouterr().err
    assert code == 2 and message in error and error.count("\n") == 1 and error.startswith("drone-rad compare: ")


def test_version_and_help_have_no_restructuredtext(capsys):
    from drone_rad_env.__main__ import main as drone_rad_env_main

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.strip() == f"drone-rad {drone_rad_env.__version__}"
    for run, command in ((main, []), (main, ["compare"]), (main, ["paper"]), (main, ["train"]), (drone_rad_env_main, [])):
        with pytest.raises(SystemExit):
            run([*command, "--help"])
        text = capsys.readouterr().out
        assert "``" not in text and ":func:" not in text and ":class:" not in text


def test_train_reports_its_progress_by_default():
    from agents.cli import build_parser

    assert build_parser().parse_args(["train"]).verbose == 1
    assert build_parser().parse_args(["train", "--verbose", "0"]).verbose == 0


@pytest.mark.parametrize("command", [
    ["paper"],
    ["compare", "--policies", "PD", "--conditions", "paper", "--no-progress", "--no-gif"],
    ["train", "--timesteps", "1", "--no-progress"],
])
def test_an_output_folder_under_a_regular_file_is_a_one_line_error(tmp_path, capsys, command):
    regular = tmp_path / "a_file"
    regular.write_text("")
    code = main([*command, "--output", str(regular / "out")])
    error = capsys.readouterr().err
    assert code == 2 and error.startswith(f"drone-rad {command[0]}: ") and error.count("\n") == 1
    assert str(regular / "out") in error and "Not a directory" in error


def test_nothing_in_the_environment_or_the_experts_imports_agents():
    for package in ("baselines", "drone_rad_env"):
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else []
                assert not any(name == "agents" or name.startswith("agents.") for name in names), path
