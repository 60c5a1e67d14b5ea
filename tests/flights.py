"""Seeded problems for the belief's tests: noiseless readings at spread points, synthetic flights, flights in the env.

A *flight* is a drone path sampled at ten points per one-second interval; each reading is the
Poisson count of the dose averaged along its interval's path, and its path row is built the way
the environment's sensor builds it (:mod:`drone_rad_env.sensor`): each half's weight, mean and
covariance, where the interval began and where it ended. The first reading is taken at rest at
the start, as in the environment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drone_rad_env import belief
from drone_rad_env.belief import estimate_sources
from drone_rad_env.radiation import chord_length, dose_rate
from drone_rad_env.scenarios import Arena

ARENA = Arena()
ARENA_ROW = np.array([ARENA.x_min, ARENA.x_max, ARENA.ceiling])
SLOTS = 4
STEPS = 10  # path points per interval (the env's 0.1 s steps in 1 s)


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


def _obstacle_rows(rng, count, keep_clear, attenuating_share=0.5, mu_range=(0.5, 2.0), clearance=0.3):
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


def noiseless_problems(n_problems: int, seed: int) -> Problems:
    """Noiseless readings (eq. 1, and eq. 10 through attenuating obstacles) at 8-12 points spread over the arena,
    0-4 obstacles of which about half attenuate, strengths 5e3-5e4, backgrounds 20-80."""
    rng = np.random.default_rng(seed)
    out = Problems(np.zeros((n_problems, 2)), np.zeros(n_problems), np.zeros(n_problems), np.zeros((n_problems, SLOTS, 4)),
                   np.zeros((n_problems, 12, 2)), np.full((n_problems, 12), np.nan))
    for b in range(n_problems):
        source = np.array([rng.uniform(ARENA.x_min + 1, ARENA.x_max - 1), rng.uniform(1, ARENA.ceiling - 1)])
        n = rng.integers(8, 13)
        points = np.column_stack([rng.uniform(ARENA.x_min + 0.5, ARENA.x_max - 0.5, n), rng.uniform(0.5, ARENA.ceiling - 0.5, n)])
        out.obstacles[b] = _obstacle_rows(rng, rng.integers(0, 5), np.vstack([source, points]))
        out.source[b], out.strength[b], out.background[b] = source, np.exp(rng.uniform(np.log(5e3), np.log(5e4))), rng.uniform(20, 80)
        out.positions[b, :n] = points
        out.readings[b, :n] = dose_rate(points, source, out.strength[b], out.obstacles[b], out.background[b])
    return out


def _clear_segment(a, b, obstacles, margin=0.3):
    grown = obstacles.copy()
    grown[:, 2] = np.where(grown[:, 2] > 0, grown[:, 2] + margin, 0.0)
    return not np.any(chord_length(a, b, grown) > 0)


def path_row(points, start):
    """The sensor's path row of an interval flown through ``points`` ``[STEPS, 2]`` from ``start``."""
    row = np.zeros(belief.PATH_WIDTH)
    half = len(points) // 2
    for column, part in ((belief.PATH_A, points[:half]), (belief.PATH_B, points[half:])):
        mean = part.mean(axis=0)
        cov = np.cov(part.T, bias=True)
        row[column : column + 6] = [len(part) / len(points), *mean, cov[0, 0], cov[0, 1], cov[1, 1]]
    row[belief.PATH_START_X : belief.PATH_END_Y + 1] = [*start, *points[-1]]
    return row


def flights(n_flights: int, seed: int, n_readings: int = 30, strength=(300.0, 5.0e4), background=(20.0, 80.0),
            mu_range=(0.5, 2.0)) -> Problems:
    """Synthetic flights with Poisson counts.

    Each scene's source lies anywhere in the arena outside its obstacles (the belief's own prior
    over the position), its strength log-uniform in ``strength`` and its background uniform in
    ``background``; 0-4 obstacles, each attenuating with probability 1/2 (``mu_range``). The
    drone starts at rest at a random point, reads there for one interval, then flies straight
    legs at 1-3 m/s to random waypoints that its legs can reach around the obstacles.
    """
    rng = np.random.default_rng(seed)
    n = n_readings
    out = Problems(np.zeros((n_flights, 2)), np.zeros(n_flights), np.zeros(n_flights), np.zeros((n_flights, SLOTS, 4)),
                   np.zeros((n_flights, n, 2)), np.zeros((n_flights, n)), np.zeros((n_flights, n, belief.PATH_WIDTH)))
    low = np.array([ARENA.x_min + 0.5, 0.5])
    high = np.array([ARENA.x_max - 0.5, ARENA.ceiling - 0.5])
    for f in range(n_flights):
        start = rng.uniform(low, high)
        obstacles = _obstacle_rows(rng, rng.integers(0, 5), start[None], mu_range=mu_range, clearance=0.5)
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
    """Each judged estimate's error, credible radius, reliability and the index of its flight."""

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
        offset, flights_ = 0, []
        for p in parts:
            flights_.append(p.flight + offset)
            offset += p.flight.max() + 1 if len(p.flight) else 0
        return cls(*(np.concatenate([getattr(p, name) for p in parts]) for name in ("error", "radius", "reliable")),
                   np.concatenate(flights_))


def judge_flights(problems: Problems, counts, strength=(300.0, 5.0e4)) -> Judged:
    """The belief of every flight after each of ``counts`` readings, judged against the truth."""
    rows = []
    for n in counts:
        est = problems.estimate(n, strength_range=strength)
        error = np.linalg.norm(est.position - problems.source, axis=1)
        rows.append((error, est.credible_radius, est.reliable, np.arange(len(problems))))
    return Judged(*(np.concatenate(column) for column in zip(*rows)))


def judge_in_env(num_envs: int, seed: int, steps: int = 300, **keywords) -> Judged:
    """The iLQR expert flying a ``DroneRadVectorEnv`` of ``num_envs`` for ``steps`` steps, episodes reset
    as they end, its belief judged against the truth at every reading of every episode (but those of
    the steps that end an episode: the drone has arrived, crashed or run out of time)."""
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


def calibration(judged: Judged) -> dict[str, float]:
    """The calibration figures of issue 7: coverage overall, per radius band and among the reliable; the
    share of reliable estimates more than 3 m off; the reliable share; and the sample sizes."""
    inside, rel = judged.inside, judged.reliable
    figures = {"coverage": inside.mean(), "n": len(inside), "flights": len(np.unique(judged.flight))}
    for label, mask in judged.bands():
        figures[f"coverage {label}"] = inside[mask].mean() if mask.any() else np.nan
        figures[f"n {label}"] = int(mask.sum())
    figures["coverage reliable"] = inside[rel].mean() if rel.any() else np.nan
    figures["far reliable"] = (judged.error[rel] > 3.0).mean() if rel.any() else np.nan
    figures["reliable share"] = rel.mean()
    return figures
