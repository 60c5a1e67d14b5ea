"""The package drone_rad_env: its registered ids, its exports and ``python -m drone_rad_env``."""

import re
from pathlib import Path

import gymnasium as gym

import drone_rad_env
from drone_rad_env import ENV_IDS, TIER_IDS


def test_the_registered_ids():
    assert ENV_IDS == ("DroneRad-v7", "DroneRad-Weak-v7", "DroneRad-Shielded-v7", "DroneRad-Cluttered-v7")
    assert set(TIER_IDS) == {"weak", "shielded", "cluttered"}
    for env_id in ENV_IDS:
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == 300 and spec.vector_entry_point == "drone_rad_env.envs:DroneRadVectorEnv"
    assert gym.make("DroneRad-Weak-v7").unwrapped.config.tier == "weak"


def test_the_package_exports():
    for name in drone_rad_env.__all__:
        assert hasattr(drone_rad_env, name), name


def test_python_m_drone_rad_env_lists_every_id_and_its_tier(capsys):
    from drone_rad_env.__main__ import main

    assert main([]) == 0
    out = capsys.readouterr().out
    for env_id in drone_rad_env.ENV_IDS:
        assert env_id in out
    assert "source_strength=(200.0, 1000.0)" in out and "attenuation=(3.0, 10.0)" in out


def test_the_readmes_quick_start_runs_as_written(capsys):
    """The README's first code block, executed as a user would paste it: the expert captures the
    weak source, and the batched env's posterior answers for every sub-environment."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    code = re.search(r"## Quick start\n\n```python\n(.*?)```", readme, re.S).group(1)
    namespace: dict = {}
    exec(compile(code, "README.md (quick start)", "exec"), namespace)
    assert namespace["info"]["cause"] == "capture"
    assert namespace["posterior"].log_mass.shape[0] == 256
