"""agents.evaluation.protocol: the shipped protocol is the benchmark; errors name the file and the key."""

from pathlib import Path

import numpy as np
import pytest

from agents.evaluation import load_protocol
from helpers import ROOT


def test_the_shipped_protocol_is_the_benchmark():
    protocol = load_protocol()
    assert protocol.env_id == "DroneRad-v7" and protocol.first_seed == 1_000_000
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
    (lambda t: t.replace("env_id: DroneRad-v7", "env_id: DroneRad-v0"), r"env_id.*DroneRad-v0"),
    (lambda t: t.replace("env_id: DroneRad-v7", "env_id: CartPole-v1"), r"env_id: must be one of DroneRad's ids.*CartPole-v1"),
    (lambda t: t.replace("told_the_source: true", "told_the_source: yes please"), r"told_the_source"),
    (lambda t: t.replace("ranking: [default, weak, shielded, cluttered]", "ranking: [default, hard]"), r"ranking"),
    (lambda t: t.replace("  weak:\n", "  we/ak:\n").replace("ranking: [default, weak, shielded, cluttered]", "ranking: [default]"),
     r"conditions\.we/ak: a condition's name must be letters.*'we/ak'"),
    (lambda t: t.replace("ranking: [default, weak, shielded, cluttered]", "ranking: [default, weak, default]"), r"ranking"),
    (lambda t: t.replace("chunk_size: 64", "chunk_size: 64\nfirst_seed: 5"), r"not valid YAML: .*'first_seed' is given twice"),
    (lambda t: t.replace("scenarios: [paper_open, paper_obstacle]", "scenarios: [paper_open, paper_open]"),
     r"conditions\.paper: condition 'paper' lists a preset twice"),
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
    (tmp_path / "binary.yml").write_bytes(b"\xff\xfe\x00model")
    with pytest.raises(ValueError, match=r"binary\.yml is not a text file"):
        load_protocol(tmp_path / "binary.yml")
    with pytest.raises(ValueError, match=r"list\.yml: a protocol is a mapping"):
        load_protocol(_write(tmp_path / "list.yml", "- 1\n- 2\n"))


def test_a_condition_or_protocol_made_in_code_is_checked_as_a_files_is():
    """Made by hand (as ``run_episodes`` makes one), a condition named so that it cannot name a
    run's files, with a preset twice or no episodes, and a protocol of a chunk size below one, are
    refused before anything runs; numpy integers are integers; a string selects one condition."""
    from dataclasses import replace

    from agents.evaluation import Condition, run_episodes

    for name in ("a/b", "../x", "", ".hidden"):
        with pytest.raises(ValueError, match="a condition's name must be"):
            Condition(name, {}, 1)
    with pytest.raises(ValueError, match="lists a preset twice"):
        Condition("c", {}, 1, scenarios=("paper_open", "paper_open"))
    for episodes in (0, "2", 1.5):
        with pytest.raises(ValueError, match="episodes must be an integer >= 1"):
            Condition("c", {}, episodes)
    assert Condition("c", {}, np.int64(3)).episodes == 3
    for size in (0, -1, 1.5):
        with pytest.raises(ValueError, match="chunk_size must be an integer >= 1"):
            run_episodes("default", "PD", episodes=2, chunk_size=size)
    protocol = load_protocol()
    with pytest.raises(ValueError, match="a protocol is read from a file path"):
        load_protocol(protocol.as_dict())
    with pytest.raises(ValueError, match="chunk_size must be an integer >= 1"):
        replace(protocol, chunk_size=0)
    assert list(protocol.select("weak").conditions) == ["weak"]
    assert protocol.select(["weak"], episodes=np.int64(5), first_seed=np.int64(7)).conditions["weak"].episodes == 5
