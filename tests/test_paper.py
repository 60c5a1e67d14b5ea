"""``baselines.paper.reproduce_figures``: the paper's figures 1-5 from the PD and iLQR experts."""

import numpy as np
from PIL import Image

from baselines.paper import FIGURES, reproduce_figures

RUNS = ("pd_open", "ilqr_high_open", "ilqr_low_open", "ilqr_high_obstacle")


def test_reproduce_figures_writes_the_five_figures_and_every_run_captures(tmp_path, capsys):
    output = tmp_path / "figures"  # created by reproduce_figures
    times = reproduce_figures(output)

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

    assert set(times) == set(RUNS)
    for name in RUNS:
        assert times[name] is not None, f"{name} did not capture the source"
        assert 0.0 < times[name] < 30.0
    printed = capsys.readouterr().out
    for name in RUNS:
        assert name in printed
        assert f"captured in {times[name]:.1f} s" in printed
