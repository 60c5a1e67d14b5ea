"""Where the belief's time goes: the environment's own updates replayed, cut off after each stage in turn.

    python benchmarks/profile_belief.py                       # 1024 envs, both flights, and resets
    python benchmarks/profile_belief.py --envs 256 --output docs/performance

It flies the two loads of ``bench.py belief`` (PD circles about each start, and the iLQR expert
on default scenes; obstacles not attenuating) and resets of the scalar env, records the inputs of
every reading's update (the cells before the reading, the readings and paths so far, the last
summary's fits), and replays them serially on one thread. First it checks that the replay
reproduces the environment's own reports and posteriors bit for bit: the update is a pure
function of what it records, or the profile would time something else. Then it times the update
cut off after each stage of :func:`~drone_rad_env.belief.summarize` (the stages its numbered
comments name), from a copy of the belief module with a return inserted before each: a stage's
cost is the difference of two cut-offs, each the least of several passes taken in turn. It also
counts the Levenberg-Marquardt fits of every summary (from the same copy, counting): the starts,
the iterations of each, and the share stopped at the iteration cap unconverged.

The figures are microseconds per update on one thread; the vector env's update of 1024 envs runs
the same work over numba's threads. Absolute times on a shared machine drift; the shares of the
stages drift less. With ``--output`` it writes ``profile.md`` (the tables) and ``profile.json``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from numba import njit

import drone_rad_env  # noqa: F401  (registers the env ids)
from agents.evaluation.tables import run_metadata
from drone_rad_env import belief
from drone_rad_env.config import DroneRadConfig

_BENCH_PATH = Path(__file__).parent / "bench.py"
bench = sys.modules.get("bench")  # (one module of that name: numba's kernels find their module by name)
if bench is None or Path(getattr(bench, "__file__", "")).resolve() != _BENCH_PATH.resolve():
    _BENCH_SPEC = importlib.util.spec_from_file_location("bench", _BENCH_PATH)
    bench = importlib.util.module_from_spec(_BENCH_SPEC)
    sys.modules["bench"] = bench
    _BENCH_SPEC.loader.exec_module(bench)

STAGES = (
    ("clear", "the cells emptied and the prior's mask (a reset only)"),
    ("add", "the reading's term added to every cell"),
    ("profile", "1. each cell's chi-square at its best strength"),
    ("cells", "2. the cells in the running: their strength integrals, the basins"),
    ("fits", "3. the Levenberg-Marquardt fits"),
    ("sharp", "4. the sharp modes' Laplace approximations"),
    ("normalise", "5. the masses normalised"),
    ("moments", "6. moments, entropy, modes, the radial distribution"),
    ("radius", "the credible radius from the radial distribution"),
    ("rest", "the second mode's mass, the report"),
)
"""The stages, in order: ``clear`` and ``add`` precede the summary; the others are its own."""

_CUTS = (("    # 2. the log posterior", 2), ("    # 3. the fits", 3), ("    # 4. the sharp modes", 4),
         ("    # 5. normalise", 5), ("    # 6. moments", 6), ("    # the credible radius", 7),
         ("    # the second mode's mass", 8))
"""Where the summary is cut off: before the line that starts so (once in the summary), and the stop's number."""

_FULL = 99  # no cut: the whole summary

STARTS = (
    ("warm", "        for m in range(modes.shape[0]):\n", "the last summary's fits (warm starts)"),
    ("basins", "        for rank in range(3):\n", "the grid's three best basins"),
    ("guess", "        explained = tally[0] > 0 and _explains(_best_chi2(fits, tally[0]), count, params)\n        guess",
     "the closed-form guess"),
    ("second", "        sharp = tally[0] > 0 and _is_sharp(", "the second round (every basin's minimum, the ring)"),
    ("search", "        exact = params[COUNTING] < 0.5 and _point_readings(paths, count)\n",
     "the search of noiseless point readings"),
)
"""The summary's kinds of start of a fit, in order, each with the line its block starts at (once in
the summary): a fit's iterations are counted to the kind of its start."""


def stage_source() -> str:
    """The belief module's source with ``summarize`` taking a last argument ``stop`` (it returns
    before the ``stop``-th cut of :data:`_CUTS`) and counting its fits into the report's columns
    past ``N_REPORT``: ``[kept, iterations, starts, then per iteration count 1 .. cap the fits
    that ended after it, then the iterations of each kind of start of :data:`STARTS`]``; its
    kernels uncached. A ``ValueError`` names what of the source it
    no longer finds."""
    source = Path(belief.__file__).read_text()
    head, summary = source.split("def summarize(", 1)
    summary, tail = summary.split("\n@njit", 1)

    def replace(text: str, old: str, new: str, where: str) -> str:
        if text.count(old) != 1:
            raise ValueError(f"benchmarks/profile_belief.py: {where} no longer holds {old.strip()!r} once; "
                             "update the profiler's anchors to the belief's source")
        return text.replace(old, new)

    summary = replace(summary, "log_mass, report):", "log_mass, report, stop):", "summarize's signature")
    for anchor, stop in _CUTS:
        summary = replace(summary, "\n" + anchor, f"\n    if stop == {stop}:\n        return\n" + anchor, "summarize")
    summary = replace(summary, "tally = np.zeros(2, dtype=np.int64)", "tally = report[N_REPORT:].view(np.int64)",
                      "summarize's tally")
    kinds = len(STARTS)
    for k, (_, anchor, _) in enumerate(STARTS):  # each block's iterations to its kind: the count since the last block's start
        close = f"        tally[tally.shape[0] - {kinds} + {k - 1}] += tally[1] - started\n" if k else ""
        summary = replace(summary, "\n" + anchor, "\n" + close + "        started = tally[1]\n" + anchor, "summarize's starts")
    summary = replace(summary, "\n    n_fits = tally[0]\n",
                      f"\n        tally[tally.shape[0] - 1] += tally[1] - started\n    n_fits = tally[0]\n", "summarize's fits")
    head = replace(head, "    tally[1] += int(fit[4])\n",
                   "    tally[1] += int(fit[4])\n    tally[2] += 1\n"
                   f"    tally[2 + min(int(fit[4]), tally.shape[0] - 3 - {kinds})] += 1\n",
                   "_fit_start")
    return (head + "def summarize(" + summary + "\n@njit" + tail).replace("cache=True", "cache=False")


def stage_copy(directory: Path):
    """:func:`stage_source` imported as a module from ``directory``."""
    path = directory / "belief_stages.py"
    path.write_text(stage_source())
    spec = importlib.util.spec_from_file_location("belief_stages", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["belief_stages"] = module
    spec.loader.exec_module(module)
    return module


class Recorder:
    """A flight's ``watch``: the inputs and outputs of every update of a posterior by a reading
    after an episode's first (``bench.fly_circles`` / ``bench.fly_expert``)."""

    FIELDS = ("cells", "prior", "params", "obstacles", "attenuating", "modes", "positions", "readings", "paths",
              "count", "report", "log_mass")

    def __init__(self):
        self.rows = {name: [] for name in self.FIELDS}
        self._before = None

    def __call__(self, sim, after: bool) -> None:
        if not after:
            self._before = (sim.counts.copy(), sim.cells.copy(), sim.modes.copy())
            return
        counts, cells, modes = self._before
        rows = np.flatnonzero((sim.counts == counts + 1) & (counts >= 1))
        if rows.size:
            self.add(sim, rows, cells[rows], modes[rows])

    def add(self, sim, rows, cells, modes) -> None:
        for name, value in (("cells", cells), ("prior", sim.prior), ("params", sim.belief_params),
                            ("obstacles", sim.obstacles), ("attenuating", sim.attenuating), ("modes", modes),
                            ("positions", sim.positions), ("readings", sim.readings), ("paths", sim.paths),
                            ("count", sim.counts), ("report", sim.report), ("log_mass", sim.log_mass)):
            self.rows[name].append(value if value is cells or value is modes else value[rows].copy())

    def arrays(self) -> dict[str, np.ndarray]:
        if not self.rows["count"]:
            raise ValueError("the flight recorded no update of a posterior")
        return {name: np.concatenate(values) for name, values in self.rows.items()}


def record_resets(episodes: int) -> dict[str, np.ndarray]:
    """The first reading of ``episodes`` scalar-env resets (seeds 0 on): cells empty before it."""
    env = gym.make(bench.ENV_ID)
    sim = env.unwrapped._sim
    recorder = Recorder()
    for seed in range(episodes):
        env.reset(seed=seed)
        recorder.add(sim, np.array([0]), np.zeros_like(sim.cells), np.full_like(sim.modes, np.nan))
    env.close()
    return recorder.arrays()


def _replayer(module, resets: bool):
    """A serial kernel that redoes the recorded updates ``lo`` to ``hi`` (their ``cells``, ``modes``
    and, but for resets, ``prior`` and ``log_mass`` from row 0) with ``module``'s belief:
    ``stop`` 0 adds the reading only, -1 (resets) clears the cells only, others cut the summary
    (``module`` the stage copy) or run it whole (:data:`_FULL`)."""
    add_reading, clear_cells, summarize = module.add_reading, module.clear_cells, module.summarize
    staged = module is not belief

    @njit
    def replay(cells, prior, params, obstacles, attenuating, positions, readings, paths, count, modes, settings,
               report, log_mass, lo, hi, stop):
        for e in range(lo, hi):
            row = 0 if resets else e - lo  # (resets reuse one env's arrays, as the scalar env does)
            n = count[e]
            if resets:
                clear_cells(cells[row], prior[row], params[e], obstacles[e])
                if stop == -1:
                    continue
            add_reading(cells[row], params[e], obstacles[e], attenuating[e], readings[e, n - 1], paths[e, n - 1])
            if stop == 0:
                continue
            if n == 1:
                modes[e - lo, :, :] = np.nan
            if staged:
                summarize(cells[row], prior[row], params[e], obstacles[e], attenuating[e], positions[e], readings[e],
                          paths[e], n, modes[e - lo], settings, log_mass[row], report[e], stop)
            else:
                summarize(cells[row], prior[row], params[e], obstacles[e], attenuating[e], positions[e], readings[e],
                          paths[e], n, modes[e - lo], settings, log_mass[row], report[e])

    return replay


def _run(replay, data, resets: bool, settings, report, lo: int, hi: int, stop: int) -> tuple[float, np.ndarray]:
    """Updates ``lo`` to ``hi`` replayed from fresh copies of what they write; the seconds they
    took and the posteriors they left."""
    rows = slice(0, 1) if resets else slice(lo, hi)
    cells = np.zeros_like(data["cells"][rows]) if resets else data["cells"][rows].copy()
    prior = np.zeros_like(data["prior"][rows]) if resets else data["prior"][rows]
    modes, log_mass = data["modes"][lo:hi].copy(), np.zeros_like(data["log_mass"][rows])
    start = time.perf_counter()
    replay(cells, prior, data["params"], data["obstacles"], data["attenuating"], data["positions"], data["readings"],
           data["paths"], data["count"], modes, settings, report, log_mass, lo, hi, stop)
    return time.perf_counter() - start, log_mass


def check_replay(data, resets: bool, settings) -> None:
    """A ``RuntimeError`` unless the belief's own kernels, replaying the record, reproduce the
    environment's reports and posteriors bit for bit."""
    m = len(data["count"])
    report = np.zeros((m, belief.N_REPORT))
    replay = _replayer(belief, resets)
    masses_agree = True
    for lo in range(0, m, 1 if resets else m):  # (a reset's posterior is overwritten by the next)
        hi = lo + 1 if resets else m
        _, log_mass = _run(replay, data, resets, settings, report, lo, hi, _FULL)
        masses_agree &= np.array_equal(log_mass, data["log_mass"][lo:hi])
    reports_agree = np.array_equal(report, data["report"], equal_nan=True)
    if not (reports_agree and masses_agree):
        raise RuntimeError("the replay does not reproduce the environment's belief bit for bit "
                           f"(reports agree: {reports_agree}, posteriors agree: {masses_agree})")


CHUNK = 64
"""Updates timed at once: every cut-off of a chunk is timed in turn, so that the machine's drift
between them is a few milliseconds', and each chunk's least time of the passes counts."""


def profile(data, resets: bool, settings, stages, repeats: int) -> dict:
    """Microseconds per update for each stage, and the fits' counts, of one record."""
    replay = _replayer(stages, resets)
    cap = int(settings[3])
    m = len(data["count"])
    report = np.zeros((m, stages.N_REPORT + 3 + cap + len(STARTS)))  # (the tally's int64 columns, viewed from the float report)
    stops = ([-1] if resets else []) + [0, *(stop for _, stop in _CUTS), _FULL]
    _run(replay, data, resets, settings, report, 0, min(m, 2), _FULL)  # (compiles)
    total = dict.fromkeys(stops, 0.0)
    for lo in range(0, m, CHUNK):
        hi = min(lo + CHUNK, m)
        best = dict.fromkeys(stops, np.inf)
        for _ in range(repeats):
            for stop in stops:
                report[lo:hi] = 0.0
                best[stop] = min(best[stop], _run(replay, data, resets, settings, report, lo, hi, stop)[0])
        for stop in stops:
            total[stop] += best[stop]
    tally = report[:, stages.N_REPORT:].view(np.int64)  # (of the last pass, the whole summary)
    cumulative = [total[stop] / m * 1e6 for stop in stops]
    names = [name for name, _ in STAGES][0 if resets else 1:]
    costs = dict(zip(names, np.diff([0.0, *cumulative])))
    per_iterations = tally[:, 3:3 + cap].sum(axis=0)  # fits that ended after 1 .. cap iterations
    fits = int(tally[:, 2].sum())
    iterations = float((per_iterations * np.arange(1, cap + 1)).sum())
    by_start = tally[:, 3 + cap:].sum(axis=0)
    if int(by_start.sum()) != int(tally[:, 1].sum()):  # (every fit starts in one of the blocks)
        raise RuntimeError(f"the fits' iterations by start ({int(by_start.sum())}) are not all of them "
                           f"({int(tally[:, 1].sum())}): a start outside the blocks of STARTS")
    return {
        "updates": m,
        "readings": float(np.mean(data["count"])),
        "total_us": cumulative[-1],
        "stages_us": {name: float(value) for name, value in costs.items()},
        "fits_per_update": fits / m,
        "iterations_per_update": iterations / m,
        "iterations_per_fit": iterations / max(fits, 1),
        "fits_at_cap": float(per_iterations[-1] / max(fits, 1)),
        "iterations_at_cap": float(per_iterations[-1] * cap / max(iterations, 1.0)),
        "iterations_by_start": {name: float(value) / m for (name, _, _), value in zip(STARTS, by_start)},
    }


def markdown(results: dict, envs: int, cap: int) -> str:
    """The tables of a run: the stages' microseconds per update (and shares), then the fits."""
    loads = list(results)
    lines = [f"Microseconds per update on one thread (each chunk's least of the passes; a stage within the timing's "
             f"noise shows 0); {envs} envs flown, obstacles not attenuating. `python benchmarks/profile_belief.py`.", "",
             "| stage | " + " | ".join(loads) + " |", "|---|" + "---|" * len(loads)]
    for name, label in STAGES:
        cells = []
        for load in loads:
            stage = results[load]["stages_us"].get(name)
            stage = None if stage is None else max(stage, 0.0)  # (a stage within the timing's noise: 0)
            cells.append("—" if stage is None else
                         f"{stage:.1f} ({100 * stage / results[load]['total_us']:.0f} %)")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("| **the update** | " + " | ".join(f"**{results[load]['total_us']:.1f}**" for load in loads) + " |")
    lines += ["", "| fits | " + " | ".join(loads) + " |", "|---|" + "---|" * len(loads)]
    for key, label in (("updates", "updates recorded"), ("readings", "readings held, mean"),
                       ("fits_per_update", "fits (starts) a summary"), ("iterations_per_update", "iterations a summary"),
                       ("iterations_per_fit", "iterations a fit"),
                       ("fits_at_cap", f"share of fits stopped at the cap of {cap}"),
                       ("iterations_at_cap", "share of the iterations in those")):
        values = [results[load][key] for load in loads]
        lines.append(f"| {label} | " + " | ".join(
            f"{value:.0f}" if key == "updates" else f"{100 * value:.1f} %" if "cap" in key else f"{value:.2f}"
            for value in values) + " |")
    for name, _, label in STARTS:
        lines.append(f"| iterations a summary from {label} | " + " | ".join(
            f"{results[load]['iterations_by_start'][name]:.2f}" for load in loads) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, default=1024, help="envs of the two flights (default 1024)")
    parser.add_argument("--resets", type=int, default=2000, help="scalar-env resets recorded (default 2000)")
    parser.add_argument("--repeats", type=int, default=5, help="timed passes of each cut-off (default 5)")
    parser.add_argument("--output", type=Path, metavar="DIR", help="also write profile.md and profile.json into DIR")
    args = parser.parse_args()
    for name in ("envs", "resets", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    if args.output is not None:
        try:
            args.output.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            parser.error(f"--output {args.output}: {error}")
    settings = belief.settings_row(DroneRadConfig().belief)
    records = {}
    for label, fly in (("PD circles", bench.fly_circles), ("iLQR expert", bench.fly_expert)):
        recorder = Recorder()
        fly(args.envs, 0, watch=recorder)
        records[label] = (recorder.arrays(), False)
        print(f"recorded {label}: {len(records[label][0]['count'])} updates")
    records["reset (first reading)"] = (record_resets(args.resets), True)
    results = {}
    with tempfile.TemporaryDirectory() as directory:
        stages = stage_copy(Path(directory))
        for label, (data, resets) in records.items():
            check_replay(data, resets, settings)
            results[label] = profile(data, resets, settings, stages, args.repeats)
            print(f"{label}: {results[label]['total_us']:.1f} us an update, replayed bit for bit")
    table = markdown(results, args.envs, int(settings[3]))
    print(table)
    if args.output is not None:
        (args.output / "profile.md").write_text(table)
        (args.output / "profile.json").write_text(json.dumps(
            {"env_id": bench.ENV_ID, "envs": args.envs, "resets": args.resets, **run_metadata(),
             "loads": results}, indent=2) + "\n")
        print(f"wrote {args.output / 'profile.md'} and {args.output / 'profile.json'}")


if __name__ == "__main__":
    main()
