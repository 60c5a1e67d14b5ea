"""The paper's figures 1-5, flown in ``DroneRad-v7`` by the PD and iLQR experts (``drone-rad paper``).

Every run is one episode of the suite's episode loop (:func:`~agents.evaluation.episodes.run_chunk`)
in ``DroneRad-v7`` with ``scenario=...`` and ``noise="none"`` (the paper's noiseless sensor),
seed 0, flown by an expert until the episode ends. The drone starts at rest at (0, 0), the
source is at (5, 5); ``paper_obstacle`` adds the non-attenuating obstacle of radius 0.5 m at
(1, 5) of section 5.2.2.

The files, in the order of the paper's figures:

- ``figure1_pd_trajectory.png``: Fig. 1, the PD expert's trajectory (eqs. 11-13).
- ``figure2_ilqr_trajectories.png``: Fig. 2, iLQR with the high-cost weights (left,
  Q = diag[10,10,10,2,2,2], Qf = 100 I) and the low-cost ones (right, Q = diag[3,3,3,.6,.6,.6],
  Qf = 30 I); R = 0.1 I, T = 5 s, dt = 0.2 s.
- ``figure3_ilqr_controls.png``: Fig. 3, thrust F and moment M of those two runs.
- ``figure4_obstacle_trajectories.png``: Fig. 4, iLQR (high cost) in open space (left) and with
  the obstacle (right), whose danger region (radius + the iLQR ``obstacle_margin``) is the
  dashed circle.
- ``figure5_obstacle_controls.png``: Fig. 5, thrust F and moment M of those two runs.

On the trajectories, dots mark where the readings were taken (the mean position over each
reading's integration interval) and crosses the belief's estimate of the source after each
reading; filled crosses are estimates flagged reliable. Controls are in physical units
(``env.unwrapped.action_to_control``), held over each 0.1 s control period.

:func:`reproduce_figures` prints the runs' times to capture in one sentence
(:func:`capture_sentence`), the sentence the README quotes; a test holds the README to it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from agents.evaluation.episodes import Chunk, Trace, run_chunk  # noqa: E402
from agents.evaluation.plots import draw_scene, plot_controls  # noqa: E402
from agents.evaluation.tables import output_folder  # noqa: E402
from agents.files import staged_output  # noqa: E402
from baselines.ilqr import ILQRSettings  # noqa: E402
from baselines.ilqr_expert import ILQRExpert  # noqa: E402
from baselines.pd_expert import PDExpert  # noqa: E402
from drone_rad_env.dynamics import QuadrotorParams  # noqa: E402
from drone_rad_env.scenarios import Scenario  # noqa: E402

__all__ = ["FIGURES", "RUNS", "Flight", "capture_sentence", "fly", "reproduce_figures"]

FIGURES = (
    "figure1_pd_trajectory.png",
    "figure2_ilqr_trajectories.png",
    "figure3_ilqr_controls.png",
    "figure4_obstacle_trajectories.png",
    "figure5_obstacle_controls.png",
)
"""The files :func:`reproduce_figures` writes, in the order of the paper's figures."""

RUNS = ("pd_open", "ilqr_high_open", "ilqr_low_open", "ilqr_high_obstacle")
"""The paper's four runs, as :func:`reproduce_figures` names them."""

HIGH_COST = "iLQR, Q = diag[10,10,10,2,2,2], Qf = 100 I"
LOW_COST = "iLQR, Q = diag[3,3,3,0.6,0.6,0.6], Qf = 30 I"
PD_LABEL = "PD (eqs. 11-13)"
COLORS = ("tab:blue", "tab:orange")  # matplotlib's first two cycle colours, as plot_controls uses


@dataclass(frozen=True)
class Flight(Trace):
    """One flown episode (its :class:`~agents.evaluation.episodes.Trace`), with what flew it and how it ended.

    Attributes:
        label: what flew it, for legends.
        cause: why the episode ended ('capture', 'collision', 'out_of_arena', 'time_limit').
    """

    label: str = ""
    cause: str = ""

    @property
    def duration(self) -> float:
        """Simulated time of the episode [s]."""
        return len(self.controls) * self.dt

    @property
    def capture_time(self) -> float | None:
        """Time to capture [s], or None when the source was not captured."""
        return round(self.duration, 6) if self.cause == "capture" else None

    def min_clearance(self, margin: float = 0.0) -> float:
        """Smallest distance [m] from the path to an obstacle's surface grown by ``margin`` (inf without obstacles)."""
        gaps = [np.linalg.norm(self.states[:, :2] - ob.center, axis=1).min() - ob.radius - margin for ob in self.scenario.obstacles]
        return min(gaps, default=float("inf"))


def fly(scenario: str, make_expert: Callable[[object], object], label: str, seed: int = 0) -> Flight:
    """Fly one noiseless episode of the preset ``scenario`` with the expert ``make_expert(env)`` until it ends.

    The episode is a chunk of one in the suite's episode loop (a vector env of one), which
    equals the scalar env reset with the same seed.
    """
    chunk = Chunk(condition="paper", env={"scenario": scenario, "noise": "none"}, policy=label, first_seed=seed, count=1)
    (record,) = run_chunk(chunk, make_expert, trace=True)
    return Flight(**{f.name: getattr(record.trace, f.name) for f in fields(Trace)}, label=label, cause=record.cause)


def _effort(flight: Flight) -> str:
    """The flight's control effort, for the paper's comparisons of the inputs (its sections 5.2.1
    and 5.2.2): ``int |F - m g| dt``, ``int |M| dt`` and the share of steps at a control limit."""
    params = QuadrotorParams()  # (the paper's runs fly the default drone)
    controls = np.asarray(flight.controls, dtype=np.float64).reshape(-1, 2)
    thrust = float(np.abs(controls[:, 0] - params.hover_thrust).sum() * flight.dt)
    moment = float(np.abs(controls[:, 1]).sum() * flight.dt)
    low, high = params.control_low, params.control_high
    at_limit = np.any((controls <= low + 1e-9 * np.abs(low)) | (controls >= high - 1e-9 * np.abs(high)), axis=1)
    share = float(at_limit.mean()) if len(controls) else 0.0
    return f"thrust effort {thrust:.2f} N s, moment effort {moment:.4f} N m s, at a control limit {share:.0%} of steps"


def _outcome(flight: Flight) -> str:
    if flight.capture_time is None:
        return f"not captured ({flight.cause} at {flight.duration:.1f} s)"
    return f"captured in {flight.capture_time:.1f} s"


def _trajectory_figure(
    path: Path,
    panels: Sequence[tuple[Scenario, Sequence[tuple[Flight, str, str, bool]], str]],
    title: str,
    danger_margin: float | None = None,
) -> Path:
    """Side-by-side panels, each a scene with flights ``(flight, colour, legend label, with_markers)`` drawn over it.

    A flight without markers is drawn dotted, as a reference path from another panel. All panels
    share the same view: the paths, starts, sources and obstacles with 0.8 m around them.
    """
    margin = danger_margin or 0.0
    points = []
    for scenario, flights, _ in panels:
        points += [np.array([scenario.start_position, scenario.source])] + [f.states[:, :2] for f, *_ in flights]
        points += [np.array(ob.center) + np.array([[-1.0], [1.0]]) * (ob.radius + margin) for ob in scenario.obstacles]
    low, high = np.concatenate(points).min(axis=0) - 0.8, np.concatenate(points).max(axis=0) + 0.8
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 6.4), squeeze=False, layout="constrained")
    for ax, (scenario, flights, subtitle) in zip(axes.flat, panels):
        draw_scene(ax, scenario, danger_margin)
        for flight, color, label, markers in flights:
            xy = flight.states[:, :2]
            if not markers:
                ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.4, ls=":", label=label)
                continue
            ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.8, label=label)
            ax.plot(*xy[-1], "o", color=color, ms=5)
            ax.plot(flight.readings[:, 0], flight.readings[:, 1], "o", ms=4, mfc="white", mec=color, mew=1.0, ls="none",
                    label=f"where the {len(flight.readings)} readings were taken")
            est, ok = flight.estimates, flight.reliable
            if ok.any():
                ax.plot(est[ok, 0], est[ok, 1], "X", color=color, ms=7, mec="black", mew=0.5, ls="none",
                        label="source estimates, reliable")
            if (~ok).any():
                ax.plot(est[~ok, 0], est[~ok, 1], "X", ms=7, mfc="white", mec=color, mew=1.0, ls="none",
                        label="source estimates, not yet reliable")
        if danger_margin and scenario.obstacles:
            ax.plot([], [], ls="--", lw=0.8, color="tab:red", label=f"danger region (radius + {danger_margin:g} m)")
        ax.plot(*scenario.source, marker="*", color="#d62878", ms=14, ls="none", zorder=5)  # over the estimates
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(max(low[1], -0.3), high[1])
        ax.grid(alpha=0.25)
        ax.set_title(subtitle, fontsize=9.5)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=2, fontsize=7.5, frameon=False)
    fig.suptitle(title, fontsize=11, y=1.04)  # above the panels' titles; the tight bounding box keeps it
    fig.savefig(path, dpi=110, bbox_inches="tight", pad_inches=0.15)
    plt.close(fig)
    return path


def reproduce_figures(output: Path) -> dict[str, float | None]:
    """Fly the paper's runs, write its figures 1-5 as PNG files in ``output`` and print the times to capture.

    The figures are written into a staging folder and replace an earlier run's in ``output`` once
    all five are there (a line says how many it replaced): a failure leaves the earlier ones whole.

    Returns:
        ``{run name: time to capture [s] or None}`` for the runs ``pd_open``, ``ilqr_high_open``,
        ``ilqr_low_open`` and ``ilqr_high_obstacle``.
    """
    output = output_folder(output)
    high, low = ILQRSettings.paper_high_cost(), ILQRSettings.paper_low_cost()
    pd = fly("paper_open", PDExpert, PD_LABEL)
    ilqr_high = fly("paper_open", lambda env: ILQRExpert(env, settings=high), HIGH_COST)
    ilqr_low = fly("paper_open", lambda env: ILQRExpert(env, settings=low), LOW_COST)
    ilqr_obstacle = fly("paper_obstacle", lambda env: ILQRExpert(env, settings=high), HIGH_COST)
    runs = {"pd_open": pd, "ilqr_high_open": ilqr_high, "ilqr_low_open": ilqr_low, "ilqr_high_obstacle": ilqr_obstacle}
    start = "from (0, 0) to the source at (5, 5)"

    with staged_output(output, FIGURES) as staging:  # (an earlier run's figures replaced once all five are written)
        _trajectory_figure(
            staging / FIGURES[0], [(pd.scenario, [(pd, COLORS[0], "PD expert's path", True)], f"PD expert: {_outcome(pd)}")],
            f"Figure 1: PD control {start}",
        )
        _trajectory_figure(
            staging / FIGURES[1],
            [(ilqr_high.scenario, [(ilqr_high, COLORS[0], "iLQR path", True)], f"{HIGH_COST}\n(bigger state cost): {_outcome(ilqr_high)}"),
             (ilqr_low.scenario, [(ilqr_low, COLORS[1], "iLQR path", True)], f"{LOW_COST}\n(smaller state cost): {_outcome(ilqr_low)}")],
            f"Figure 2: iLQR {start}\n(R = 0.1 I, horizon T = 5 s, dt = 0.2 s, replanned at every reading)",
        )
        plot_controls(
            staging / FIGURES[2],
            {f"{f.label}: {_outcome(f)}": (f.times, f.controls) for f in (ilqr_high, ilqr_low)},
            "Figure 3: iLQR controls, bigger vs smaller state cost",
        )
        margin = high.obstacle_margin
        same = ilqr_obstacle.states.shape == ilqr_high.states.shape and np.allclose(ilqr_obstacle.states, ilqr_high.states)
        open_flight = replace(ilqr_high, label=f"{HIGH_COST}, open space")
        obstacle_flight = replace(ilqr_obstacle, label=f"{HIGH_COST}, obstacle")
        _trajectory_figure(
            staging / FIGURES[3],
            [(ilqr_high.scenario, [(open_flight, COLORS[0], "iLQR path, open space", True)], f"open space: {_outcome(ilqr_high)}"),
             (ilqr_obstacle.scenario, [(open_flight, COLORS[0], "open-space path (left)", False), (obstacle_flight, COLORS[1], "iLQR path, obstacle", True)],
              f"obstacle: {_outcome(ilqr_obstacle)}, closest {ilqr_obstacle.min_clearance():.2f} m from its surface")],
            f"Figure 4: {HIGH_COST} (bigger state cost), open space vs obstacle" + ("\n(the paths coincide: the obstacle "
                                                                          "penalty is never active)" if same else ""),
            danger_margin=margin,
        )
        plot_controls(
            staging / FIGURES[4],
            {f"{f.label}: {_outcome(f)}": (f.times, f.controls) for f in (open_flight, obstacle_flight)},
            "Figure 5: iLQR controls, open space vs obstacle" + (" (the curves coincide)" if same else ""),
        )

    times = {name: flight.capture_time for name, flight in runs.items()}
    print(f"figures 1-5 in {output}/")
    for name, flight in runs.items():
        print(f"  {name:20s} {flight.label:45s} {flight.scenario.name:15s} {_outcome(flight)}; {_effort(flight)}")
    print(f"times to capture: {capture_sentence(times)}")
    return times


def capture_sentence(times: dict[str, float | None]) -> str:
    """The runs' times to capture as the README quotes them:
    ``"PD 11.9 s; iLQR high cost 6.5 s, low cost 6.6 s; iLQR with the obstacle 6.5 s"``."""

    def t(name: str) -> str:
        return "not captured" if times[name] is None else f"{times[name]:.1f} s"

    return (f"PD {t('pd_open')}; iLQR high cost {t('ilqr_high_open')}, low cost {t('ilqr_low_open')}; "
            f"iLQR with the obstacle {t('ilqr_high_obstacle')}")
