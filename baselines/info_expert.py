"""The information-seeking expert and the oracle: two iLQR experts that choose their goals differently.

:class:`InfoExpert` chooses where to measure next, as infotaxis does: at every reading it scores
candidate points that the drone can reach within one measurement interval by the expected
information gain of a reading there (the mutual information between the reading and the
source's position under the posterior) plus the progress it makes toward the posterior's mass
(the expected distance to the source shortened, with the spread a reading there would leave
counted as distance still to go) and toward the point estimate (as far as the estimate's mode
holds the posterior's mass), and flies to the best with the iLQR and its obstacle cost; once the posterior is tight (its 90 %
credible radius within ``tight_radius``) it goes for the estimate like the iLQR expert. It reads
the whole posterior through the environment's documented interface
(``env.unwrapped.posterior()``, :class:`~drone_rad_env.Posterior`), as the experts read their
map through ``known_scene()``.

:class:`OracleExpert` is the iLQR expert handed the true source from the first step
(``env.unwrapped.true_source()``), with the frozen ``"oracle"`` settings: a reference for the
time to capture, not a policy (it reads the truth); every table reports the other policies'
time over its own.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from baselines.ilqr import ILQRSettings
from baselines.ilqr_expert import ILQRExpert
from drone_rad_env.interface import Frame, Posterior
from drone_rad_env.radiation import dose_rate
from drone_rad_env.validation import finite_number, integer

__all__ = ["ORACLE_LOOP", "CandidateScores", "InfoExpert", "OracleExpert", "expected_spread", "information_gain"]


def information_gain(log_mass: np.ndarray, expected_counts: np.ndarray) -> np.ndarray:
    """The mutual information [nats] between a Poisson reading and the source's cell, per candidate point.

    ``log_mass`` ``[M]`` are the (normalised) log masses of the posterior's cells, and
    ``expected_counts`` ``[C, M]`` the counts a reading at candidate point ``c`` would expect if the
    source were in cell ``m``. In the variance-stabilised variable ``u = 2 sqrt(n + 3/8)`` a
    Poisson count is about normal with unit variance, so the reading is a mixture of unit normals
    centred at ``u_m``, and its mutual information with the cell is bounded below by the pairwise
    Bhattacharyya form ``-sum_m p_m log sum_l p_l exp(-(u_m - u_l)^2 / 8)`` (Kolchinsky and
    Tracey 2017): zero when every cell predicts the same reading, ``H(p)`` when all differ.
    """
    p, u = _masses_and_readings(log_mass, expected_counts)
    return _gain_and_spread(p, u, np.zeros((len(p), 2)), False)[0]


def expected_spread(log_mass: np.ndarray, expected_counts: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The posterior's spread [m] after a Poisson reading, per candidate point: how far from the
    source the drone still is in position uncertainty once it has measured there.

    ``log_mass`` ``[M]`` and ``expected_counts`` ``[C, M]`` are as :func:`information_gain`'s, and
    ``points`` ``[M, 2]`` the cells' centres. The spread is the root of the posterior's expected
    squared distance from its own mean (the root of the covariance's trace), expected over the
    readings. In the variance-stabilised counts ``u`` (unit normal noise) the readings that cell
    ``m`` predicts weigh cell ``l`` by its likelihood averaged over them, ``p_l exp(-(u_m - u_l)^2
    / 4)`` (the overlap of two unit normals), and the result is the mean squared spread under
    those weights, averaged over ``m`` by ``p_m``: one pass over the pairs of cells, the
    information gain's, instead of an integral over the readings. It equals the prior's spread
    when every cell predicts the same reading and is zero when every reading tells the cells
    apart; in between, against the root mean square spread of exact Poisson posteriors of
    sampled readings, it is within a quarter and 0.1 m (a reading's tails, which blur cells a few
    sigma apart, it counts only on average: where the cells lie a few sigma apart it reads low,
    a few centimetres against a decimetre).
    """
    p, u = _masses_and_readings(log_mass, expected_counts)
    points = np.asarray(points, dtype=np.float64)
    if points.shape != (len(p), 2):
        raise ValueError(f"points must be [{len(p)}, 2] (one centre per cell), got shape {points.shape}")
    if not np.isfinite(points).all():
        raise ValueError("points must be finite")
    return _gain_and_spread(p, u, points, True)[1]


def _masses_and_readings(log_mass, expected_counts) -> tuple[np.ndarray, np.ndarray]:
    """The cells' normalised masses and the readings' variance-stabilised expectations, checked."""
    log_mass = np.asarray(log_mass, dtype=np.float64)
    expected_counts = np.asarray(expected_counts, dtype=np.float64)
    if log_mass.ndim != 1 or not len(log_mass):
        raise ValueError(f"log_mass must be [cells] with at least one cell, got shape {log_mass.shape}")
    if np.isnan(log_mass).any() or np.isposinf(log_mass).any() or not np.isfinite(log_mass).any():
        raise ValueError("log_mass must be finite or -inf (a cell without mass), with at least one finite cell")
    if expected_counts.ndim != 2 or expected_counts.shape[1] != log_mass.shape[0]:
        raise ValueError(f"expected_counts must be [candidates, {log_mass.shape[0]}] (one column per cell), "
                         f"got shape {expected_counts.shape}")
    if not (np.isfinite(expected_counts).all() and (expected_counts >= 0).all()):
        raise ValueError("expected_counts must be finite and non-negative")
    p = np.exp(log_mass - log_mass.max())
    return p / p.sum(), _stabilised(expected_counts)


def _stabilised(expected_counts: np.ndarray) -> np.ndarray:
    """Anscombe's variance-stabilising transform of expected Poisson counts: ``2 sqrt(n + 3/8)``
    is about normal with unit variance."""
    return 2.0 * np.sqrt(expected_counts + 0.375)


@njit(cache=True)
def _gain_and_spread(p, u, points, with_spread):
    """:func:`information_gain` and :func:`expected_spread` ``[C]`` each (the spread only
    ``with_spread``, else zeros), from the cells' masses ``p`` ``[M]``, stabilised readings ``u``
    ``[C, M]`` and centres ``[M, 2]``, in one pass over the pairs of cells. Compiled, since numpy's
    ``[C, M, M]`` temporaries cost twice the arithmetic at the sizes the expert asks for (34
    candidates, 48 cells); each pair's weights, being symmetric, are computed once, and the
    spread's ``exp(-d^2 / 4)`` is the square of the gain's ``exp(-d^2 / 8)``. A cell without mass
    adds nothing to either sum, so it is skipped where its own weights, which may underflow to
    zero, would divide. The centres are taken about the prior's mean, so that the difference of
    moments loses no precision wherever the arena lies."""
    candidates, cells = u.shape
    mean_x, mean_y = 0.0, 0.0
    for m in range(cells):
        mean_x += p[m] * points[m, 0]
        mean_y += p[m] * points[m, 1]
    x = points[:, 0] - mean_x
    y = points[:, 1] - mean_y
    r2 = x * x + y * y
    gain = np.empty(candidates)
    spread = np.zeros(candidates)
    # per cell m: the Bhattacharyya overlap, and the spread's weights' sum and moments
    overlap, weight = np.empty(cells), np.empty(cells)
    first_x, first_y, second = np.empty(cells), np.empty(cells), np.empty(cells)
    for c in range(candidates):
        for m in range(cells):  # the pair (m, m): exp(0)
            overlap[m] = p[m]
            weight[m] = p[m]
            first_x[m] = p[m] * x[m]
            first_y[m] = p[m] * y[m]
            second[m] = p[m] * r2[m]
        for m in range(cells):
            for k in range(m + 1, cells):
                d = u[c, m] - u[c, k]
                w = math.exp(-0.125 * d * d)
                overlap[m] += p[k] * w
                overlap[k] += p[m] * w
                if not with_spread:
                    continue
                w *= w
                wk, wm = p[k] * w, p[m] * w
                weight[m] += wk
                first_x[m] += wk * x[k]
                first_y[m] += wk * y[k]
                second[m] += wk * r2[k]
                weight[k] += wm
                first_x[k] += wm * x[m]
                first_y[k] += wm * y[m]
                second[k] += wm * r2[m]
        information, squared = 0.0, 0.0
        for m in range(cells):
            if p[m] == 0.0:
                continue
            information -= p[m] * math.log(overlap[m])
            if with_spread:
                mx, my = first_x[m] / weight[m], first_y[m] / weight[m]
                squared += p[m] * max(second[m] / weight[m] - mx * mx - my * my, 0.0)
        gain[c] = information
        spread[c] = math.sqrt(squared)
    return gain, spread


class CandidateScores(NamedTuple):
    """What :meth:`InfoExpert.candidate_scores` weighs, per candidate point ``[C]`` (``here`` a number)."""

    candidates: np.ndarray
    """``[C, 2]`` the points [m] where the next reading can be taken (inside the arena's margins,
    outside every obstacle's safety disc)."""
    gain: np.ndarray
    """the information gain [nats] of a reading there (:func:`information_gain`)."""
    spread: np.ndarray
    """the posterior's spread [m] a reading there would leave (:func:`expected_spread`)."""
    here: float
    """the posterior's expected distance [m] from the drone."""
    there: np.ndarray
    """the posterior's expected distance [m] from each point."""
    toward_estimate: np.ndarray
    """how much nearer [m] to the point estimate each point is than the drone (negative: farther)."""
    mode_mass: float
    """the posterior's mass in the estimate's mode."""
    score: np.ndarray
    """``gain + progress_weight * (here - there - spread_weight * spread) + estimate_weight *
    mode_mass * toward_estimate``: the best is flown to."""


class InfoExpert(ILQRExpert):
    """Measures where a reading tells the most, then goes for the source once the posterior is tight.

    Args:
        env: the DroneRad environment it will act in (its posterior is read every reading).
        settings: the iLQR settings; the paper's high-cost preset by default (as the iLQR expert's).
        reach: the candidate points lie ``reach * (1/2, 1)`` [m] in 16 directions from where the
            drone's momentum carries it in one interval: where the next reading can be taken.
        progress_weight: nats of information a metre of progress toward the posterior's mass is
            worth (the expected distance to the source, shortened).
        spread_weight: metres of distance still to go that a metre of the posterior's spread
            after the reading (:func:`expected_spread`) counts as: where the source is still
            uncertain, the drone is farther from capture than the distance to the mass says.
        estimate_weight: nats a metre of progress toward the point estimate is worth, times the
            posterior's mass in the estimate's mode: where one mode holds most of the mass, the
            way to the source is the way to the estimate, though the credible radius is still too
            wide to chase it outright. It pays where the estimate is right early (noiseless
            readings); on noisy scenes its gain is within their chance (README, "What the tiers show").
        tight_radius: a posterior whose 90 % credible radius is within this [m] is chased directly.
        cells: the most probable cells that represent the posterior in the gain's computation.
        **kwargs: the iLQR expert's and the replanning loop's settings.

    Attributes:
        last_gains: per slot, the information gain of the chosen point at the last reading (NaN
            where the posterior was chased directly).
    """

    def __init__(self, env, settings: ILQRSettings | None = None, *, reach: float = 3.0, progress_weight: float = 0.5,
                 spread_weight: float = 3.0, estimate_weight: float = 1.0, tight_radius: float = 2.0, cells: int = 48,
                 **kwargs):
        super().__init__(env, settings, **kwargs)
        self.reach, self.progress_weight, self.spread_weight, self.estimate_weight, self.tight_radius = (
            finite_number(value, name, low=0.0) for name, value in (
                ("reach", reach), ("progress_weight", progress_weight), ("spread_weight", spread_weight),
                ("estimate_weight", estimate_weight), ("tight_radius", tight_radius)))
        self.cells = integer(cells, "cells", 2)
        angles = np.arange(16) * (2.0 * np.pi / 16)
        ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        self._offsets = np.concatenate([0.5 * self.reach * ring, self.reach * ring])  # [32, 2]

    def _allocate(self, n: int) -> None:
        super()._allocate(n)
        self.last_gains = np.full(n, np.nan)

    def _target(self, slots: np.ndarray, frame: Frame) -> np.ndarray:
        target = super()._target(slots, frame)
        loose = np.flatnonzero(frame.credible_radius[slots] > self.tight_radius)
        self.last_gains[slots] = np.nan
        if loose.size:
            posterior = self.view.posterior().row(slots[loose])
            for row, slot in enumerate(slots[loose]):
                target[loose[row]] = self._most_informative(slot, frame, posterior.row(row))
        return target

    def candidate_scores(self, slot: int, frame: Frame, posterior: Posterior) -> CandidateScores | None:
        """Where the next reading of one slot can be taken, and what each point is worth (None
        when the posterior has no cell with mass to weigh)."""
        position = frame.state[slot, :2]
        # where the next reading can be taken: about where the drone's momentum carries it in
        # one interval, give or take what its acceleration adds
        ahead = position + frame.state[slot, 3:5] * self.config.measurement_interval
        options = np.concatenate([ahead + self._offsets, ahead[None], frame.estimate[slot : slot + 1]])
        candidates = self._safe_goal(options, frame.bounds[slot : slot + 1], frame.obstacles[slot : slot + 1])
        log_mass = posterior.log_mass[0].ravel()
        # the heaviest cells, ties in cell order: a stable sort, as numpy's default one orders
        # equal masses (common: cells as far from every reading) by the CPU's SIMD kernels
        top = np.argsort(-log_mass, kind="stable")[: self.cells]
        top = top[np.isfinite(log_mass[top])]
        if not len(top):  # no cell the prior allows (an arena full of obstacles): nothing to weigh
            return None
        nx = posterior.cell_x.shape[1]
        points = np.stack([posterior.cell_x[0, top % nx], posterior.cell_y[0, top // nx]], axis=1)
        strengths = posterior.strength[0].ravel()[top]
        masses = log_mass[top]  # (a sharp mode's mass is its cell's)
        dwell = self.config.measurement_interval
        rates = dose_rate(candidates[:, None, :], points[None, :, :], strengths[None, :], frame.obstacles[slot][None, None],
                          frame.background[slot], min_distance=self.config.min_distance)
        p = np.exp(masses - masses.max())
        p /= p.sum()
        gain, spread = _gain_and_spread(p, _stabilised(rates * dwell), points, True)
        here = (np.linalg.norm(points - position, axis=1) * p).sum()
        there = (np.linalg.norm(points[None] - candidates[:, None], axis=2) * p).sum(axis=1)
        estimate = frame.estimate[slot]
        toward = np.linalg.norm(estimate - position) - np.linalg.norm(candidates - estimate, axis=1)
        mode_mass = float(frame.mode_mass[slot])
        score = (gain + self.progress_weight * (here - there - self.spread_weight * spread)
                 + self.estimate_weight * mode_mass * toward)
        return CandidateScores(candidates, gain, spread, float(here), there, toward, mode_mass, score)

    def _most_informative(self, slot: int, frame: Frame, posterior: Posterior) -> np.ndarray:
        """The goal toward the candidate point of the best score, for one slot."""
        scores = self.candidate_scores(slot, frame, posterior)
        if scores is None:
            return frame.estimate[slot]
        best = int(np.argmax(scores.score))
        self.last_gains[slot] = scores.gain[best]
        position, here = frame.state[slot, :2], scores.here
        # The chosen point sets the direction; the goal lies as far along it as the posterior's
        # mass (its expected distance), so that the drone flies as fast toward it as it would to
        # the source itself, and the next reading (a second on) lands on the way.
        offset = scores.candidates[best] - position
        length = max(float(np.hypot(*offset)), 1e-9)
        goal = position + offset / length * max(length, here)
        return self._safe_goal(goal[None], frame.bounds[slot : slot + 1], frame.obstacles[slot : slot + 1])[0]


ORACLE_LOOP: Mapping[str, Any] = MappingProxyType(dict(
    epsilon=0.3, delta=0.1, exploration_step=2.0, wall_margin=0.8, obstacle_margin=0.7, detours=True,
))
"""The oracle's replanning loop (:class:`~baselines.replanning.ReplanningExpert`) and detours
(:class:`~baselines.ilqr_expert.ILQRExpert`), frozen at the values its reference times were
measured with: a change of the loop's defaults for the other experts does not move the yardstick."""


class OracleExpert(ILQRExpert):
    """The iLQR expert told the true source from the first step: the lower bound on the time to capture.

    A reference, not a policy: it reads ``env.unwrapped.true_source()``. Its settings are frozen,
    so that a faster or slower iLQR elsewhere does not move the yardstick: the ``"oracle"`` preset
    of :data:`baselines.ilqr.PRESETS` (the paper's high-cost weights with the speed limit; its plan
    step fitted to a control period that does not divide it) and the loop's settings of
    :data:`ORACLE_LOOP`.

    Args:
        env: the DroneRad environment it will act in.
        **kwargs: replanning loop settings that replace those of :data:`ORACLE_LOOP` (the
            benchmark's oracle takes none).
    """

    def __init__(self, env, **kwargs):
        super().__init__(env, None, **{**ORACLE_LOOP, **kwargs})

    @staticmethod
    def default_settings() -> ILQRSettings:
        """The frozen ``"oracle"`` preset (its plan step fitted to the env's control period)."""
        return ILQRSettings.preset("oracle")

    def _target(self, slots: np.ndarray, frame: Frame) -> np.ndarray:
        return self.view.true_source()[slots]
