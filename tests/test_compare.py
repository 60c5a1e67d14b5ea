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


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_a_write_that_fails_leaves_the_earlier_run_whole_and_nothing_beside_it(tmp_path, monkeypatch, capsys):
    """compare removed the earlier run's files before it had written the new ones: a later write
    that failed (a full disk, a plot error) left neither run whole. Every file is staged beside
    the output first; the earlier ones are replaced only once all are written."""
    import pytest

    from agents.evaluation import compare as comparing

    output = tmp_path / "out"
    arguments = dict(conditions=["paper"], policies=["PD"], episodes=1, output=output, progress=False, gif=False)
    comparing.compare(**arguments, echo=False)
    (output / "notes.txt").write_text("mine")
    earlier = _files(output)
    assert {"summary.md", "results.json", "trajectories_paper.png"} <= set(earlier)

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(comparing, "plot_trajectories", full_disk)  # (after the tables and results.json are written)
    with pytest.raises(OSError, match="No space left"):
        comparing.compare(**arguments, seed=5, echo=False)
    assert _files(output) == earlier and sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging left
    monkeypatch.undo()
    comparing.compare(**arguments, seed=5)
    assert f"replaced {len(earlier) - 1} files of an earlier run in {output}/" in capsys.readouterr().out
    assert (output / "notes.txt").read_text() == "mine" and _files(output)["results.json"] != earlier["results.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_run_that_fails_in_its_first_episode_leaves_no_output_folder_behind(tmp_path):
    """The output folder was made before any episode ran: a policy that fails in its first predict
    left an empty new folder. It is checked up front and made only when the files are written."""
    import pytest

    from agents.evaluation.compare import compare

    output = tmp_path / "new" / "out"
    with pytest.raises(ValueError, match="shape"):
        compare(["paper"], ["helpers:WrongShape"], episodes=1, output=output, progress=False, gif=False, echo=False)
    assert list(tmp_path.iterdir()) == []


def test_a_write_that_fails_into_a_new_folder_leaves_no_folder_behind(tmp_path, monkeypatch):
    import pytest

    from agents.evaluation import compare as comparing

    def broken(*args, **kwargs):
        raise RuntimeError("a plot error")

    monkeypatch.setattr(comparing, "plot_trajectories", broken)
    with pytest.raises(RuntimeError, match="a plot error"):
        comparing.compare(["paper"], ["PD"], episodes=1, output=tmp_path / "new" / "out", progress=False, gif=False,
                          echo=False)
    assert list(tmp_path.iterdir()) == []
