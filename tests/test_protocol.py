"""agents.evaluation.protocol: the shipped protocol is the benchmark; errors name the file and the key."""

from pathlib import Path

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
