"""agents.evaluation.compare: the GIF of a captured scene."""

from agents.evaluation import Chunk, load_protocol, run_chunk
from baselines import PDExpert


def test_the_gif_renders_a_captured_scene_with_obstacles(tmp_path):
    from agents.evaluation.compare import _gif

    records = run_chunk(Chunk("default", {}, "PPO", 1_000_000, 4), PDExpert)  # the PD expert flown as the PPO row
    assert any(r.success and r.obstacles for r in records)
    path = _gif(tmp_path / "ppo_flight.gif", load_protocol().select(["default"]), records, PDExpert)
    assert path.stat().st_size > 10_000


def test_without_pygame_the_gif_is_refused_before_any_episode_runs_and_the_earlier_results_stay(tmp_path, monkeypatch):
    """The GIF is drawn after every episode and table: without pygame ([render]) it is refused
    first, naming the fix, and an earlier run's files in the output are left as they were."""
    import sys

    import pytest

    from agents.evaluation.compare import compare

    earlier = tmp_path / "summary.md"
    earlier.write_text("an earlier run")
    monkeypatch.setitem(sys.modules, "pygame", None)  # (an import of it raises ImportError)
    with pytest.raises(ValueError, match=r"GIF needs pygame: .*drone-rad\[render\].*--no-gif"):
        compare(["default"], ["PPO"], episodes=1, output=tmp_path, progress=False, echo=False)
    assert earlier.read_text() == "an earlier run" and sorted(p.name for p in tmp_path.iterdir()) == ["summary.md"]
