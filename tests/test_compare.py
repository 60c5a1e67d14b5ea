"""agents.evaluation.compare: the GIF of a captured scene."""

from agents.evaluation import Chunk, load_protocol, run_chunk
from baselines import PDExpert


def test_the_gif_renders_a_captured_scene_with_obstacles(tmp_path):
    from agents.evaluation.compare import _gif

    records = run_chunk(Chunk("default", {}, "PPO", 1_000_000, 4), PDExpert)  # the PD expert flown as the PPO row
    assert any(r.success and r.obstacles for r in records)
    path = _gif(tmp_path / "ppo_flight.gif", load_protocol().select(["default"]), records, PDExpert)
    assert path.stat().st_size > 10_000
