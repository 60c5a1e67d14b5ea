"""Seeded noiseless problems for the belief's tests: readings at spread points (eq. 1, and eq. 10
through attenuating obstacles). The synthetic flights and the flights in the env live in
:mod:`agents.evaluation.calibration`, which ``drone-rad calibration`` runs."""

from __future__ import annotations

import numpy as np

from agents.evaluation.calibration import ARENA, SLOTS, Problems, obstacle_rows
from drone_rad_env.radiation import dose_rate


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
        out.obstacles[b] = obstacle_rows(rng, rng.integers(0, 5), np.vstack([source, points]))
        out.source[b], out.strength[b], out.background[b] = source, np.exp(rng.uniform(np.log(5e3), np.log(5e4))), rng.uniform(20, 80)
        out.positions[b, :n] = points
        out.readings[b, :n] = dose_rate(points, source, out.strength[b], out.obstacles[b], out.background[b])
    return out
