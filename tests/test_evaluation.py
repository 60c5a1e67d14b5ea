"""agents.evaluation as a whole: a user's policy run end to end by drone-rad compare, and the package's place at the
top of the import graph."""

import ast
import json

import helpers
from agents.cli import main
from helpers import ROOT

# The user's policy ``--policy test_evaluation:Hover`` names, in this module; test_cli's ``test_evaluation:Nothing``
# imports this module too.
Hover = helpers.Hover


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


def test_nothing_in_the_environment_or_the_experts_imports_agents():
    for package in ("baselines", "drone_rad_env"):
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else []
                assert not any(name == "agents" or name.startswith("agents.") for name in names), path


def test_a_policy_that_does_not_fit_a_later_condition_is_refused_before_any_episode_naming_it():
    """The preflight builds every policy in every condition's environment: the shipped agent,
    trained with four obstacle slots, is refused in a condition that observes two, by name."""
    import dataclasses

    import pytest

    from agents.evaluation import load_protocol
    from agents.evaluation.compare import _preflight
    from agents.evaluation.policies import resolve_policy
    from agents.evaluation.protocol import Condition

    protocol = load_protocol().select(["default"])
    slots = Condition(name="slots2", env={"observed_obstacles": 2}, episodes=1)
    protocol = dataclasses.replace(protocol, conditions={**protocol.conditions, "slots2": slots})
    with pytest.raises(ValueError, match="PPO in the environment of condition 'slots2': .*observed_obstacles=4"):
        _preflight(protocol, {"PPO": resolve_policy("PPO")})


def test_compare_replaces_an_earlier_runs_files_and_ranks_rates_of_zero_and_one(tmp_path, capsys):
    """A folder reused: the earlier run's plots and GIF, which this run does not make, are removed
    (files of other names are left); 0 of 7 and 7 of 7 captures (whose Wilson bounds once rounded
    inside 0 and 1, and the ranking plot refused its error bars) are ranked; without the Oracle
    the ranking shows success alone."""
    output = tmp_path / "out"
    output.mkdir()
    for name in ("trajectories_default.png", "ppo_flight.gif", "notes.txt"):
        (output / name).write_text("an earlier run's")
    code = main(["compare", "--conditions", "weak", "--episodes", "7", "--policies", "Oracle",
                 "--policy", "test_evaluation:Hover", "--output", str(output), "--no-progress", "--no-gif"])
    assert code == 0
    assert "replaced 2 files of an earlier run" in capsys.readouterr().out
    assert not (output / "trajectories_default.png").exists() and not (output / "ppo_flight.gif").exists()
    assert (output / "notes.txt").read_text() == "an earlier run's"
    document = json.loads((output / "results.json").read_text())
    rates = {s["policy"]: (s["success_rate"], s["success_low"], s["success_high"]) for s in document["summary"]}
    assert rates["Oracle"][0] == rates["Oracle"][2] == 1.0 and rates["test_evaluation:Hover"][:2] == (0.0, 0.0)
    assert document["metadata"]["checkpoint"] is None  # no PPO row
    assert main(["compare", "--conditions", "weak", "--episodes", "2", "--policies", "PD", "--policy", "test_evaluation:Hover",
                 "--output", str(output), "--no-progress", "--no-gif"]) == 0
    assert (output / "ranking.png").is_file()
