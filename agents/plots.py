"""Figures: trajectories over the arena, controls over time, and GIFs of flights."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from drone_rad_env.scenarios import Scenario  # noqa: E402

__all__ = ["POLICY_COLORS", "draw_scene", "plot_trajectories", "plot_controls", "save_gif"]

POLICY_COLORS = {"PD": "tab:orange", "iLQR": "tab:blue", "PPO": "tab:green"}


def draw_scene(ax, scenario: Scenario, danger_margin: float | None = None) -> None:
    """The arena, obstacles (and their danger regions), start and source on ``ax``."""
    arena = scenario.arena
    ax.add_patch(plt.Rectangle((arena.x_min, 0.0), arena.width, arena.ceiling, fill=False, lw=0.8, color="0.6"))
    ax.axhline(0.0, color="0.45", lw=1.5)
    for ob in scenario.obstacles:
        ax.add_patch(Circle(ob.center, ob.radius, color="0.35" if ob.mu == 0 else "#46567a", alpha=0.85, lw=0))
        if danger_margin:
            ax.add_patch(Circle(ob.center, ob.radius + danger_margin, fill=False, ls="--", lw=0.8, color="tab:red"))
    ax.plot(*scenario.start_position, "ks", ms=6, label="start")
    ax.plot(*scenario.source, marker="*", color="#d62878", ms=14, ls="none", label="source")
    ax.set_xlim(arena.x_min - 0.3, arena.x_max + 0.3)
    ax.set_ylim(-0.3, arena.ceiling + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def plot_trajectories(
    path: Path,
    panels: Sequence[tuple[Scenario, dict[str, np.ndarray], str]],
    title: str,
    danger_margin: float | None = None,
    zoom: bool = False,
) -> Path:
    """One panel per scenario, each overlaying the trajectories ``{label: [T, 2]}``; saved as PNG."""
    cols = min(len(panels), 2)
    rows = int(np.ceil(len(panels) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(6.2 * cols, 4.6 * rows), squeeze=False)
    for ax, (scenario, trajectories, subtitle) in zip(axes.flat, panels):
        draw_scene(ax, scenario, danger_margin)
        for label, xy in trajectories.items():
            ax.plot(xy[:, 0], xy[:, 1], color=POLICY_COLORS.get(label), lw=1.8, label=label)
            ax.plot(xy[-1, 0], xy[-1, 1], "o", color=POLICY_COLORS.get(label), ms=4)
        if zoom:
            points = np.concatenate([*trajectories.values(), [scenario.source, scenario.start_position]])
            low, high = points.min(axis=0) - 1.0, points.max(axis=0) + 1.0
            ax.set_xlim(low[0], high[0])
            ax.set_ylim(max(low[1], -0.3), high[1])
        ax.set_title(subtitle, fontsize=10)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    axes.flat[0].legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_controls(path: Path, series: dict[str, tuple[np.ndarray, np.ndarray]], title: str) -> Path:
    """Thrust and moment over time for each ``{label: (time [T], controls [T, 2])}``; saved as PNG."""
    fig, (ax_f, ax_m) = plt.subplots(2, 1, figsize=(7.5, 5.2), sharex=True)
    for label, (t, u) in series.items():
        ax_f.step(t, u[:, 0], where="post", lw=1.4, label=label)
        ax_m.step(t, u[:, 1], where="post", lw=1.4, label=label)
    ax_f.set_ylabel("thrust F [N]")
    ax_m.set_ylabel("moment M [N m]")
    ax_m.set_xlabel("time [s]")
    ax_f.legend(fontsize=8)
    ax_f.grid(alpha=0.3)
    ax_m.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save_gif(path: Path, frames: Sequence[np.ndarray], fps: int = 10) -> Path:
    """Frames ``[H, W, 3]`` uint8 as an animated GIF (Pillow, which matplotlib already needs)."""
    from PIL import Image

    images = [Image.fromarray(frame) for frame in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0, optimize=True)
    return path
