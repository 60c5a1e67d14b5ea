"""The belief's calibration: does its 90 % credible disc hold the source as often as it claims?

    from agents.evaluation.calibration import calibrate
    calibrate(output="docs/calibration")   # drone-rad calibration --output docs/calibration

Three columns, each a set of beliefs judged against the truth:

- *synthetic*: :func:`synthetic_flights`, straight legs flown at 1-3 m/s through scenes whose
  source follows the belief's own prior, the belief refit after each of 30 Poisson readings;
- *in the env*, *default* and *attenuating*: :func:`judge_in_env`, the iLQR expert flying a
  :class:`~drone_rad_env.DroneRadVectorEnv`, its belief judged at every reading of every episode.

The figures (:func:`calibration_figures`) are the share of estimates whose 90 % credible radius
holds the source, overall, per band of radius (< 1 m, 1-3 m, > 3 m) and among those flagged
reliable; the share of reliable estimates more than 3 m off; and the share of readings flagged
reliable. The estimates of one flight are not independent, so each share's 95 % interval is a
bootstrap over flights (:func:`flight_bootstrap`). ``tests/test_belief.py`` asserts the bounds
of these figures on the same functions.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from agents.evaluation.plots import plot_calibration
from agents.evaluation.tables import output_folder, wilson_interval
from agents.files import staged_output
from drone_rad_env import belief
from drone_rad_env.belief import estimate_sources
from drone_rad_env.radiation import chord_length, dose_rate
from drone_rad_env.scenarios import Arena

__all__ = ["ENV_SEEDS", "Judged", "Problems", "calibrate", "calibration_figures", "flight_bootstrap", "format_calibration",
           "judge_flights", "judge_in_env", "obstacle_rows", "path_row", "synthetic_flights"]

ARENA = Arena()
ARENA_ROW = np.array([ARENA.x_min, ARENA.x_max, ARENA.ceiling])
SLOTS = 4
STEPS = 10  # path points per interval (the env's 0.1 s steps in 1 s)
ENV_SEEDS = (100, 200, 300, *range(1000, 11000, 1000))
"""The in-env columns' seeds: 64 envs x 300 steps each, some 5700 episodes and 27000 readings a
condition, enough reliable estimates to bound a 1 % far-off rate."""


@dataclass
class Problems:
    """``B`` source problems of ``n`` readings each (NaN readings where a problem has fewer)."""

    source: np.ndarray  # [B, 2]
    strength: np.ndarray  # [B]
    background: np.ndarray  # [B]
    obstacles: np.ndarray  # [B, K, 4]
    positions: np.ndarray  # [B, n, 2]
    readings: np.ndarray  # [B, n]
    paths: np.ndarray | None = None  # [B, n, PATH_WIDTH]

    def __len__(self) -> int:
        return len(self.source)

    def estimate(self, count: int | None = None, **kwargs):
        """The belief of every problem from its first ``count`` readings (all when None)."""
        n = self.readings.shape[1] if count is None else count
        if self.paths is not None:
            kwargs.setdefault("path_rows", self.paths[:, :n])
        return estimate_sources(self.positions[:, :n], self.readings[:, :n], background=self.background,
                                obstacles=self.obstacles, arena=ARENA_ROW, **kwargs)


def obstacle_rows(rng, count, keep_clear, attenuating_share=0.5, mu_range=(0.5, 2.0), clearance=0.3):
    """Up to ``count`` non-overlapping obstacles of radius 0.4-1 m, ``clearance`` from the points ``keep_clear``,
    each attenuating (mu in ``mu_range``) with probability ``attenuating_share``."""
    rows = np.zeros((SLOTS, 4))
    kept = 0
    for _ in range(50 * count):
        if kept == count:
            break
        centre = np.array([rng.uniform(ARENA.x_min + 1, ARENA.x_max - 1), rng.uniform(1, ARENA.ceiling - 1)])
        radius = rng.uniform(0.4, 1.0)
        if np.any(np.hypot(*(keep_clear - centre).T) < radius + clearance):
            continue
        if kept and np.any(np.hypot(*(rows[:kept, :2] - centre).T) < rows[:kept, 2] + radius + 0.2):
            continue
        mu = rng.uniform(*mu_range) if rng.random() < attenuating_share else 0.0
        rows[kept] = [*centre, radius, mu]
        kept += 1
    return rows


def _clear_segment(a, b, obstacles, margin=0.3):
    grown = obstacles.copy()
    grown[:, 2] = np.where(grown[:, 2] > 0, grown[:, 2] + margin, 0.0)
    return not np.any(chord_length(a, b, grown) > 0)


def path_row(points, start):
    """The sensor's path row of an interval flown through ``points`` ``[STEPS, 2]`` from ``start``, built
    the way :mod:`drone_rad_env.sensor` builds it: each half's weight, mean and covariance, where the
    interval began and where it ended."""
    row = np.zeros(belief.PATH_WIDTH)
    half = len(points) // 2
    for column, part in ((belief.PATH_A, points[:half]), (belief.PATH_B, points[half:])):
        mean = part.mean(axis=0)
        cov = np.cov(part.T, bias=True)
        row[column : column + 6] = [len(part) / len(points), *mean, cov[0, 0], cov[0, 1], cov[1, 1]]
    row[belief.PATH_START_X : belief.PATH_END_Y + 1] = [*start, *points[-1]]
    return row


def synthetic_flights(n_flights: int, seed: int, n_readings: int = 30, strength=(300.0, 5.0e4),
                      background=(20.0, 80.0), mu_range=(0.5, 2.0)) -> Problems:
    """Synthetic flights with Poisson counts, sampled at ten points per one-second interval.

    Each scene's source lies anywhere in the arena outside its obstacles (the belief's own prior
    over the position), its strength log-uniform in ``strength`` and its background uniform in
    ``background``; 0-4 obstacles, each attenuating with probability 1/2 (``mu_range``). The
    drone starts at rest at a random point, reads there for one interval (as in the env), then
    flies straight legs at 1-3 m/s to random waypoints that its legs can reach around the
    obstacles. Each reading is the Poisson count of the dose averaged along its interval's path.
    """
    rng = np.random.default_rng(seed)
    n = n_readings
    out = Problems(np.zeros((n_flights, 2)), np.zeros(n_flights), np.zeros(n_flights), np.zeros((n_flights, SLOTS, 4)),
                   np.zeros((n_flights, n, 2)), np.zeros((n_flights, n)), np.zeros((n_flights, n, belief.PATH_WIDTH)))
    low = np.array([ARENA.x_min + 0.5, 0.5])
    high = np.array([ARENA.x_max - 0.5, ARENA.ceiling - 0.5])
    for f in range(n_flights):
        start = rng.uniform(low, high)
        obstacles = obstacle_rows(rng, rng.integers(0, 5), start[None], mu_range=mu_range, clearance=0.5)
        present = obstacles[obstacles[:, 2] > 0]
        while True:  # the source uniform over the arena, outside the obstacles
            source = rng.uniform([ARENA.x_min, 0.0], [ARENA.x_max, ARENA.ceiling])
            if not np.any(np.hypot(*(present[:, :2] - source).T) < present[:, 2]):
                break
        k = np.exp(rng.uniform(*np.log(strength)))
        b = rng.uniform(*background)
        out.source[f], out.strength[f], out.background[f], out.obstacles[f] = source, k, b, obstacles
        position, target, speed = start.copy(), start.copy(), 0.0
        interval_start = start.copy()
        for i in range(n):
            points = []
            for _ in range(STEPS):
                if i > 0:
                    if np.linalg.norm(target - position) < 0.05:
                        for _ in range(100):
                            target = rng.uniform(low, high)
                            if _clear_segment(position, target, obstacles):
                                break
                        else:
                            target = position.copy()
                        speed = rng.uniform(1.0, 3.0)
                    leg = target - position
                    distance = np.linalg.norm(leg)
                    if distance > 0:
                        position = position + leg / distance * min(speed * 0.1, distance)
                points.append(position.copy())
            points = np.array(points)
            rate = dose_rate(points, source, k, obstacles, b).mean()
            out.readings[f, i] = rng.poisson(rate)  # counts over 1 s: the reading in cps
            out.positions[f, i] = points.mean(axis=0)
            out.paths[f, i] = path_row(points, interval_start)
            interval_start = points[-1]
    return out


@dataclass
class Judged:
    """Each judged estimate's error [m], credible radius [m], reliability and the index of its flight."""

    error: np.ndarray
    radius: np.ndarray
    reliable: np.ndarray
    flight: np.ndarray

    @property
    def inside(self) -> np.ndarray:
        return self.error <= self.radius

    def bands(self):
        """``(label, mask)`` of the radius bands < 1 m, 1-3 m, > 3 m."""
        return [("< 1 m", self.radius < 1.0), ("1-3 m", (self.radius >= 1.0) & (self.radius <= 3.0)), ("> 3 m", self.radius > 3.0)]

    @classmethod
    def concatenate(cls, parts: list[Judged]) -> Judged:
        """One set of the parts' estimates, their flights numbered apart."""
        offset, flights = 0, []
        for p in parts:
            flights.append(p.flight + offset)
            offset += p.flight.max() + 1 if len(p.flight) else 0
        return cls(*(np.concatenate([getattr(p, name) for p in parts]) for name in ("error", "radius", "reliable")),
                   np.concatenate(flights))


def judge_flights(problems: Problems, counts, strength=(300.0, 5.0e4)) -> Judged:
    """The belief of every flight after each of ``counts`` readings, judged against the truth."""
    rows = []
    for n in counts:
        est = problems.estimate(n, strength_range=strength)
        error = np.linalg.norm(est.position - problems.source, axis=1)
        rows.append((error, est.credible_radius, est.reliable, np.arange(len(problems))))
    return Judged(*(np.concatenate(column) for column in zip(*rows)))


def judge_in_env(num_envs: int, seed: int, steps: int = 300, **keywords) -> Judged:
    """The iLQR expert flying a ``DroneRadVectorEnv`` of ``num_envs`` (made with ``keywords``) for
    ``steps`` steps, episodes reset as they end, its belief judged against the truth at every reading
    of every episode (but those of the steps that end an episode: the drone has arrived, crashed or
    run out of time)."""
    from baselines import ILQRExpert

    from drone_rad_env import DroneRadVectorEnv

    env = DroneRadVectorEnv(num_envs, **keywords)
    expert = ILQRExpert(env)
    obs, info = env.reset(seed=seed)
    episode = np.arange(num_envs)  # the flight index of each sub-environment's current episode
    ended = np.zeros(num_envs, dtype=bool)
    error, radius, reliable, flight = [], [], [], []
    for _ in range(steps):
        if ended.any():  # NEXT_STEP autoreset: the step after an end started the next episode
            episode[ended] = episode.max() + 1 + np.arange(ended.sum())
        judged = info["new_reading"] & ~ended
        source = env.true_source()
        error.append(np.linalg.norm(info["estimate"] - source, axis=1)[judged])
        radius.append(info["estimate_radius"][judged])
        reliable.append(info["estimate_reliable"][judged])
        flight.append(episode[judged])
        actions, _ = expert.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(actions)
        ended = terminated | truncated
    env.close()
    return Judged(np.concatenate(error), np.concatenate(radius), np.concatenate(reliable), np.concatenate(flight))


def _shares(judged: Judged):
    """``(name, hits, of)``: each figure's hits among which estimates (boolean arrays over the estimates)."""
    inside, reliable = judged.inside, judged.reliable
    everything = np.ones_like(inside)
    rows = [("coverage", inside, everything)]
    rows += [(f"coverage {label}", inside, mask) for label, mask in judged.bands()]
    rows += [("coverage reliable", inside, reliable), ("far reliable", judged.error > 3.0, reliable),
             ("reliable share", reliable, everything)]
    return rows


def calibration_figures(judged: Judged) -> dict[str, float]:
    """The figures: coverage overall, per radius band and among the reliable; the share of reliable
    estimates more than 3 m off; the reliable share; and the sample sizes (``n``, ``flights``,
    ``n <band>``, ``n reliable``). A share of no estimates is NaN."""
    figures: dict[str, float] = {"n": len(judged.error), "flights": len(np.unique(judged.flight))}
    for name, hits, of in _shares(judged):
        figures[name] = float(hits[of].mean()) if of.any() else float("nan")
    for label, mask in judged.bands():
        figures[f"n {label}"] = int(mask.sum())
    figures["n reliable"] = int(judged.reliable.sum())
    figures["n far reliable"] = int(np.sum(judged.reliable & (judged.error > 3.0)))
    return figures


def flight_bootstrap(judged: Judged, resamples: int = 1000, confidence: float = 0.95, seed: int = 0) -> dict[str, tuple[float, float]]:
    """Each share's ``confidence`` interval, the flights resampled with replacement (the estimates
    of one flight are correlated: resampling them one by one would narrow the intervals); where
    every resample gives the same share, the Wilson interval of as many trials as flights."""
    if len(judged.error) == 0:
        raise ValueError("no estimates to bootstrap")
    _, flight = np.unique(judged.flight, return_inverse=True)
    n_flights = flight.max() + 1
    picks = np.random.default_rng(seed).integers(n_flights, size=(resamples, n_flights))
    weights = np.stack([np.bincount(row, minlength=n_flights) for row in picks])  # [resamples, flights]
    tail = (1.0 - confidence) / 2.0
    intervals = {}
    for name, hits, of in _shares(judged):
        per_hits = np.bincount(flight, weights=(hits & of).astype(float), minlength=n_flights)
        per_of = np.bincount(flight, weights=of.astype(float), minlength=n_flights)
        with np.errstate(invalid="ignore", divide="ignore"):  # (a resample that holds none of them: NaN, skipped)
            ratios = (weights @ per_hits) / (weights @ per_of)
        ratios = ratios[np.isfinite(ratios)]
        if not len(ratios):
            intervals[name] = (float("nan"), float("nan"))
            continue
        low, high = float(np.quantile(ratios, tail)), float(np.quantile(ratios, 1.0 - tail))
        if low == high:
            # every resample gives the same share (0 or 1, or a single flight): the resampling
            # cannot say how far it may be off, so the Wilson interval of as many trials as
            # flights with an estimate counted, as if each flight were one estimate
            flights = int(np.count_nonzero(per_of))
            low, high = wilson_interval(round(low * flights), flights, confidence)
        intervals[name] = (low, high)
    return intervals


_ROWS = (("overall", "coverage"), ("radius < 1 m", "coverage < 1 m"), ("radius 1-3 m", "coverage 1-3 m"),
         ("radius > 3 m", "coverage > 3 m"), ("among the reliable", "coverage reliable"))


def format_calibration(columns: dict[str, tuple[dict[str, float], dict[str, tuple[float, float]]]]) -> str:
    """The Markdown table: a column per judged set ``{title: (figures, intervals)}``, each share
    with its 95 % interval over flights and each band's number of estimates."""
    titles = list(columns)
    lines = ["| the 90 % credible disc holds the source | " + " | ".join(titles) + " |",
             "|---|" + "---|" * len(titles)]

    def share(name, figures, intervals, percent=False, count=None):
        value, (low, high) = figures[name], intervals[name]
        if not np.isfinite(value):
            return "-"
        text = (f"{value:.2%} [{low:.2%}, {high:.2%}]" if percent else f"{value:.3f} [{low:.3f}, {high:.3f}]")
        return text + (f" (n = {count})" if count is not None else "")

    for label, name in _ROWS:
        counts = {"coverage": "n", "coverage reliable": "n reliable"}.get(name, "n " + name.removeprefix("coverage "))
        lines.append(f"| {label} | " + " | ".join(share(name, f, i, count=f[counts]) for f, i in columns.values()) + " |")
    lines.append("| reliable estimates more than 3 m off | " + " | ".join(
        share("far reliable", f, i, percent=True) + f" ({f['n far reliable']} of {f['n reliable']})" for f, i in columns.values()) + " |")
    lines.append("| readings flagged reliable | " + " | ".join(share("reliable share", f, i) for f, i in columns.values()) + " |")
    lines.append("| flights, estimates | " + " | ".join(f"{f['flights']}, {f['n']}" for f, _ in columns.values()) + " |")
    return "\n".join(lines) + "\n"


def calibrate(output: str | Path | None = None, *, synthetic: int = 400, seeds=ENV_SEEDS, num_envs: int = 64,
              steps: int = 300, synthetic_seed: int = 0, progress: bool = True) -> str:
    """The calibration table (returned; and with ``output``, written there as ``calibration.md`` and
    ``calibration.json``, with the plot ``calibration.png``): ``synthetic`` flights of 30 readings
    drawn from ``synthetic_seed``, and the iLQR expert in the env on ``seeds``, ``num_envs`` envs
    for ``steps`` steps each, without and with attenuation. The files replace an earlier run's in
    ``output`` once all three are written (a line says how many it replaced)."""
    for name, value in (("synthetic", synthetic), ("num_envs", num_envs), ("steps", steps)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a whole number >= 1, got {value!r}")
    if isinstance(synthetic_seed, bool) or not isinstance(synthetic_seed, (int, np.integer)) or synthetic_seed < 0:
        raise ValueError(f"synthetic_seed must be a whole number >= 0, got {synthetic_seed!r}")
    seeds = tuple(seeds)
    if not seeds:
        raise ValueError("seeds must hold at least one seed")
    for seed in seeds:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seeds must be whole numbers >= 0, got {seed!r}")
    ordered = sorted(int(seed) for seed in seeds)  # a batch at seed s flies sub-environments seeded s .. s + num_envs - 1
    close = next(((a, b) for a, b in zip(ordered, ordered[1:]) if b - a < num_envs), None)
    if close is not None:
        raise ValueError(f"seeds {close[0]} and {close[1]} are {close[1] - close[0]} apart, less than num_envs ({num_envs}): a "
                         f"batch at seed s flies sub-environments seeded s to s + {num_envs - 1}, so the two batches would fly "
                         f"the same episodes and count them twice; space the seeds at least {num_envs} apart")
    folder = None if output is None else output_folder(output)  # (before the flights: a folder that cannot be made fails at once)
    jobs = [("synthetic", None)] + [(title, (seed, attenuation)) for title, attenuation in
                                    (("in the env, default", False), ("in the env, attenuating", True)) for seed in seeds]
    judged: dict[str, list[Judged]] = {}
    for title, job in tqdm(jobs, desc="calibration", unit="batch", disable=not progress):
        if job is None:
            part = judge_flights(synthetic_flights(synthetic, seed=int(synthetic_seed)), range(1, 31))
        else:
            seed, attenuation = job
            part = judge_in_env(num_envs, seed, steps, attenuation=attenuation)
        judged.setdefault(title, []).append(part)
    titles = {"synthetic": f"synthetic, {synthetic} flights x 30 readings"}
    columns = {}
    for title, parts in judged.items():
        whole = Judged.concatenate(parts)
        columns[titles.get(title, title)] = (calibration_figures(whole), flight_bootstrap(whole))
    table = format_calibration(columns)
    if folder is not None:  # (written whole: an earlier run's files are replaced once all three are there)
        with staged_output(folder, CALIBRATION_FILES) as staging:
            (staging / "calibration.md").write_text(table)
            data = {title: {"figures": _nan_as_null(figures), "intervals": {k: _nan_as_null(v) for k, v in intervals.items()}}
                    for title, (figures, intervals) in columns.items()}
            (staging / "calibration.json").write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
            plot_calibration(staging / "calibration.png", columns)
    return table


CALIBRATION_FILES = ("calibration.md", "calibration.json", "calibration.png")
"""The files :func:`calibrate` writes into its output folder: an earlier run's are replaced (and
the number replaced said)."""


def _nan_as_null(values):
    """A dict's or a sequence's NaN as None (JSON null), as ``results.json`` writes them."""
    if isinstance(values, dict):
        return {k: None if isinstance(v, float) and np.isnan(v) else v for k, v in values.items()}
    return [None if isinstance(v, float) and np.isnan(v) else v for v in values]
