"""Figures: trajectories over the arena, controls over time, the ranking per tier, and GIFs of flights.

Files only (matplotlib's Agg backend): every function writes one file and returns its path.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from drone_rad_env.scenarios import Scenario  # noqa: E402

__all__ = ["POLICY_COLORS", "draw_scene", "plot_controls", "plot_ranking", "plot_trajectories", "policy_color", "save_gif"]

POLICY_COLORS = {"PD": "tab:orange", "iLQR": "tab:blue", "Info": "tab:purple", "PPO": "tab:green", "Oracle": "0.25"}
"""Each built-in policy's colour in every figure; other policies take matplotlib's later cycle colours."""
_OTHER_COLORS = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:red")


def policy_color(policy: str, policies: Sequence[str] = ()) -> str:
    """The colour of ``policy``: its own for the built-in ones, else one by its place in ``policies``."""
    if policy in POLICY_COLORS:
        return POLICY_COLORS[policy]
    others = [p for p in policies if p not in POLICY_COLORS]
    index = others.index(policy) if policy in others else 0
    return _OTHER_COLORS[index % len(_OTHER_COLORS)]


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
    labels = list(dict.fromkeys(label for _, trajectories, _ in panels for label in trajectories))
    for ax, (scenario, trajectories, subtitle) in zip(axes.flat, panels):
        draw_scene(ax, scenario, danger_margin)
        for label, xy in trajectories.items():
            color = policy_color(label, labels)
            ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.8, label=label)
            ax.plot(xy[-1, 0], xy[-1, 1], "o", color=color, ms=4)
        if zoom:
            points = np.concatenate([*trajectories.values(), [scenario.source, scenario.start_position]])
            low, high = points.min(axis=0) - 1.0, points.max(axis=0) + 1.0
            ax.set_xlim(low[0], high[0])
            ax.set_ylim(max(low[1], -0.3), high[1])
        ax.set_title(textwrap.fill(subtitle, 70), fontsize=9)  # two lines rather than into the next panel
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    axes.flat[0].legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(h_pad=2.0)  # room for two-line panel titles under the row above's x label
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


def plot_ranking(path: Path, summaries: Sequence, conditions: Sequence[str], reference: str = "Oracle") -> Path:
    """Per condition (a column each): success with its Wilson interval (top) and the search
    overhead with its paired bootstrap interval (bottom, where the reference ran) of every policy; saved as PNG.

    ``summaries`` are :class:`~agents.evaluation.tables.Summary` rows. The reference's own
    overhead is 1 by definition and is drawn as the dashed line instead of a bar.
    """
    conditions = [c for c in conditions if any(s.condition == c for s in summaries)]
    if not conditions:
        raise ValueError("plot_ranking needs summaries of at least one of the conditions")
    policies = list(dict.fromkeys(s.policy for s in summaries if s.condition in conditions))
    # (without the reference's row no overhead is known: the success row alone)
    overheads = any(np.isfinite(s.overhead) for s in summaries if s.condition in conditions and s.policy != reference)
    fig, axes = plt.subplots(2 if overheads else 1, len(conditions), figsize=(3.3 * len(conditions) + 0.8, 6.4 if overheads else 3.4),
                             squeeze=False, sharey="row", layout="constrained")
    for column, condition in enumerate(conditions):
        rows = {s.policy: s for s in summaries if s.condition == condition}
        top, bottom = axes[0, column], (axes[1, column] if overheads else None)
        for x, policy in enumerate(policies):
            s = rows.get(policy)
            if s is None:
                continue
            color = policy_color(policy, policies)
            top.bar(x, 100 * s.success_rate, color=color, width=0.7)
            top.errorbar(x, 100 * s.success_rate, yerr=[[100 * (s.success_rate - s.success_low)],
                                                         [100 * (s.success_high - s.success_rate)]],
                         color="black", capsize=3, lw=1)
            if bottom is not None and policy != reference and np.isfinite(s.overhead):
                error = [[s.overhead - s.overhead_low], [s.overhead_high - s.overhead]] if np.isfinite(s.overhead_low) else None
                bottom.bar(x, s.overhead, color=color, width=0.7)
                if error is not None:
                    bottom.errorbar(x, s.overhead, yerr=error, color="black", capsize=3, lw=1)
        episodes = max((s.episodes for s in rows.values()), default=0)
        top.set_title(f"{condition} ({episodes} scenes)", fontsize=10)
        if bottom is not None:
            bottom.axhline(1.0, color="0.3", ls="--", lw=1)
        for ax in (top, bottom) if bottom is not None else (top,):
            ax.set_xticks(range(len(policies)), policies, rotation=45, ha="right", fontsize=8)
            ax.grid(axis="y", alpha=0.3)
        top.set_ylim(0, 105)
    axes[0, 0].set_ylabel("success [%] (Wilson 95 %)")
    if overheads:
        axes[1, 0].set_ylabel(f"time over the {reference}'s\n(paired bootstrap 95 %)")
        title = f"Success and search overhead per policy\n(the {reference}: dashed line)"
    elif any(s.policy == reference for s in summaries):
        title = f"Success per policy\n(no overhead: no capture shared with the {reference})"
    else:
        title = f"Success per policy\n(no overhead: the {reference} did not run)"
    fig.suptitle(title if len(conditions) < 3 else title.replace("\n", " "), fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_calibration(path: Path, columns: dict[str, tuple[dict[str, float], dict[str, tuple[float, float]]]]) -> Path:
    """The belief's calibration (:mod:`agents.evaluation.calibration`), one colour per judged set
    ``{title: (figures, intervals)}``: how often the 90 % credible disc holds the source, overall,
    per band of radius and among the reliable, against the 85-95 % the belief must keep (left);
    the share of reliable estimates more than 3 m off, against its 1 % bound (right); each share
    with its 95 % interval over flights. Saved as PNG."""
    if not columns:
        raise ValueError("plot_calibration needs at least one judged set")
    shares = (("overall", "coverage"), ("< 1 m", "coverage < 1 m"), ("1-3 m", "coverage 1-3 m"),
              ("> 3 m", "coverage > 3 m"), ("reliable", "coverage reliable"))
    fig, (left, right) = plt.subplots(1, 2, figsize=(10.5, 4.0), width_ratios=(3, 1), layout="constrained")
    width = 0.8 / len(columns)
    for c, (title, (figures, intervals)) in enumerate(columns.items()):
        color = f"C{c}"
        for axis, names in ((left, [name for _, name in shares]), (right, ["far reliable"])):
            x = np.arange(len(names)) + (c - (len(columns) - 1) / 2) * width
            value = np.array([figures[name] for name in names], dtype=float)
            low = np.array([intervals[name][0] for name in names], dtype=float)
            high = np.array([intervals[name][1] for name in names], dtype=float)
            scale = 100.0 if axis is right else 1.0
            axis.bar(x, scale * value, width=width, color=color, label=title if axis is left else None)
            axis.errorbar(x, scale * value, yerr=scale * np.array([value - low, high - value]), fmt="none", color="black",
                          capsize=2, lw=1)
    left.axhspan(0.85, 0.95, color="0.85", zorder=0, label="85-95 %")
    left.axhline(0.9, color="0.3", ls="--", lw=1)
    left.set_ylim(0.75, 1.0)
    left.set_xticks(range(len(shares)), [label for label, _ in shares])
    left.set_ylabel("the 90 % credible disc holds the source")
    fig.legend(loc="outside lower center", ncol=len(columns) + 1, fontsize=8)
    right.axhline(1.0, color="0.3", ls="--", lw=1)
    right.set_xticks([0], ["reliable, > 3 m off"])
    right.set_ylabel("share of the reliable estimates [%]")
    right.set_ylim(0, 1.2)
    for axis in (left, right):
        axis.grid(axis="y", alpha=0.3)
    fig.suptitle("The belief's calibration (95 % intervals over flights)", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save_gif(path: Path, frames: Sequence[np.ndarray], fps: int = 10) -> Path:
    """Frames ``[H, W, 3]`` uint8 as an animated GIF (Pillow, which matplotlib already needs)."""
    from PIL import Image

    images = [Image.fromarray(frame) for frame in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0, optimize=True)
    return path
