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
