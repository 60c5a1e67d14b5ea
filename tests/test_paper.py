"""agents.evaluation.paper: the paper's figures 1-5 from the PD and iLQR experts, and the README's numbers."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from agents.evaluation.paper import FIGURES, RUNS, capture_sentence, reproduce_figures

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    """The figures' folder, the times to capture and what reproduce_figures printed."""
    import contextlib
    import io

    output = tmp_path_factory.mktemp("paper") / "figures"  # created by reproduce_figures
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        times = reproduce_figures(output)
    return output, times, printed.getvalue()


def test_reproduce_figures_writes_the_five_figures(paper):
    output, _, _ = paper
    assert FIGURES == (
        "figure1_pd_trajectory.png", "figure2_ilqr_trajectories.png", "figure3_ilqr_controls.png",
        "figure4_obstacle_trajectories.png", "figure5_obstacle_controls.png",
    )
    for name in FIGURES:
        path = output / name
        assert path.is_file() and path.stat().st_size > 10_000, name
        with Image.open(path) as image:
            assert image.format == "PNG"
            width, height = image.size
            pixels = np.asarray(image.convert("L"))
        assert width > 400 and height > 300
        assert pixels.std() > 5, f"{name} is blank"


def test_every_paper_run_captures_and_is_printed(paper):
    _, times, printed = paper
    assert set(times) == set(RUNS)
    for name in RUNS:
        assert times[name] is not None, f"{name} did not capture the source"
        assert 0.0 < times[name] < 30.0
        assert name in printed and f"captured in {times[name]:.1f} s" in printed
        line = next(line for line in printed.splitlines() if line.strip().startswith(name))
        assert "thrust effort" in line and "moment effort" in line and "at a control limit" in line
    assert f"times to capture: {capture_sentence(times)}" in printed


def test_the_readme_quotes_the_times_the_code_prints(paper):
    """The README's sentence of the paper's times to capture is the one ``drone-rad paper`` prints."""
    _, times, _ = paper
    readme = " ".join(README.read_text().split())  # line breaks in the Markdown do not matter
    sentence = capture_sentence(times)
    if sentence not in readme:
        pytest.fail(f"README.md does not quote what `drone-rad paper` prints now: {sentence!r}; run "
                    "`drone-rad paper --output docs/figures` and update the README's sentence", pytrace=False)


def test_a_flight_s_effort_is_its_inputs_integrated():
    """``int |F - m g| dt``, ``int |M| dt`` and the share of steps at a limit, on four steps of 0.1 s:
    hover, full thrust, a full negative moment, half the moment."""
    from agents.evaluation.paper import Flight, _effort
    from drone_rad_env import QuadrotorParams, Scenario

    params = QuadrotorParams()
    hover, top, moment = params.hover_thrust, params.control_high[0], params.max_moment
    controls = np.array([[hover, 0.0], [top, 0.0], [hover, -moment], [hover, 0.5 * moment]])
    flight = Flight(Scenario(source=(5.0, 5.0)), np.zeros((5, 6)), controls, 0.1, np.zeros((1, 2)), np.zeros((1, 2)),
                    np.zeros(1, dtype=bool))
    assert _effort(flight) == (f"thrust effort {(top - hover) * 0.1:.2f} N s, moment effort {1.5 * moment * 0.1:.4f} N m s, "
                               "at a control limit 50% of steps")


def test_a_folder_reused_says_how_many_figures_it_replaced_and_a_failure_leaves_them(tmp_path, monkeypatch, capsys):
    """paper overwrote an earlier run's figures silently (compare and train say "replaced N
    files"); it says so now, with the same line, and replaces them only once all five are
    written. (The iLQR runs are flown by the PD expert here: the figures' content is not the point.)"""
    from agents.evaluation import paper
    from baselines.pd_expert import PDExpert

    monkeypatch.setattr(paper, "ILQRExpert", lambda env, settings=None: PDExpert(env))
    output = tmp_path / "figures"
    output.mkdir()
    (output / FIGURES[0]).write_text("an earlier run's")
    (output / "notes.txt").write_text("mine")
    real = paper.plot_controls

    def broken(*args, **kwargs):
        raise RuntimeError("a plot error")

    monkeypatch.setattr(paper, "plot_controls", broken)
    with pytest.raises(RuntimeError, match="a plot error"):
        reproduce_figures(output)
    assert sorted(p.name for p in output.iterdir()) == [FIGURES[0], "notes.txt"]
    assert (output / FIGURES[0]).read_text() == "an earlier run's" and sorted(p.name for p in tmp_path.iterdir()) == ["figures"]
    monkeypatch.setattr(paper, "plot_controls", real)
    capsys.readouterr()
    reproduce_figures(output)
    assert f"replaced 1 files of an earlier run in {output}/" in capsys.readouterr().out
    assert sorted(p.name for p in output.iterdir()) == sorted([*FIGURES, "notes.txt"])
    assert (output / FIGURES[0]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
