"""The detector: it integrates the dose over each measurement interval and keeps its readings.

Every control step adds the expected count rate at the drone's position to the interval's
sums (with the position and its square, for the path's spread); when the interval closes, the
counts of the interval are drawn (Poisson, from the sub-environment's own stream of uniforms,
or the expectation itself with ``noise="none"``) and the reading, the count rate
``counts / interval``, joins the history with the path's mean position, the mean and the
covariance of each half of the path and where the interval began and ended (what the belief's
model of a path-averaged reading needs). The history holds an episode's readings; past it (no time limit) it keeps the
most recent ones.
"""

from __future__ import annotations

from numba import njit

from drone_rad_env.belief import (PATH_A, PATH_B, PATH_END_X, PATH_END_Y, PATH_START_X, PATH_START_Y, PATH_WEIGHT,
                                  PATH_X, PATH_XX, PATH_XY, PATH_Y, PATH_YY)
from drone_rad_env.radiation import poisson_count

__all__ = ["INTERVAL_WIDTH", "clear_interval", "accumulate", "close_interval"]

RATE_SUM, START_X, START_Y = range(3)
HALF_STEPS, HALF_X, HALF_Y, HALF_XX, HALF_XY, HALF_YY = range(6)
HALF_A, HALF_B = 3, 9
"""Where each half of the interval keeps its sums (``HALF_A + HALF_X`` ...)."""
INTERVAL_WIDTH = 15
"""Columns of a sub-environment's interval row: the sum over the interval's steps of the
expected rate, where it began, and for each half of it the number of steps and the sums of
``x``, ``y``, ``x^2``, ``x y``, ``y^2`` (the halves' own mean and spread give the belief's
model of a reading averaged along a path)."""


@njit(cache=True)
def clear_interval(interval, x, y):
    """Start a new interval at ``(x, y)``."""
    for c in range(INTERVAL_WIDTH):
        interval[c] = 0.0
    interval[START_X], interval[START_Y] = x, y


@njit(cache=True)
def accumulate(interval, x, y, rate, weight, second_half):
    """Add ``weight`` steps at ``(x, y)`` with expected count rate ``rate`` to the interval (its first or second half)."""
    interval[RATE_SUM] += weight * rate
    h = HALF_B if second_half else HALF_A
    interval[h + HALF_STEPS] += weight
    interval[h + HALF_X] += weight * x
    interval[h + HALF_Y] += weight * y
    interval[h + HALF_XX] += weight * x * x
    interval[h + HALF_XY] += weight * x * y
    interval[h + HALF_YY] += weight * y * y


@njit(cache=True)
def close_interval(interval, end_x, end_y, dwell, poisson, u1, u2, positions, readings, paths, counts, i):
    """Draw the interval's reading and append it to sub-environment ``i``'s history; returns the reading [cps].

    ``u1``, ``u2`` are the two uniforms of the draw; ``positions`` ``[C, 2]`` (the path's mean),
    ``readings`` ``[C]`` and ``paths`` ``[C, PATH_WIDTH]`` (the halves' weights, means and
    covariances, the interval's ends: :mod:`drone_rad_env.belief`) are the sub-environment's
    history, ``counts[i]`` its length.

    Raises:
        ValueError: an interval of no step, a history that holds no reading, or an ``i`` outside
            ``counts`` (numba checks no bounds: they would be written past).
    """
    steps = interval[HALF_A + HALF_STEPS] + interval[HALF_B + HALF_STEPS]
    if not steps > 0.0:
        raise ValueError("close_interval: the interval holds no step (accumulate into it before closing it)")
    capacity = readings.shape[0]
    if capacity < 1 or positions.shape[0] != capacity or paths.shape[0] != capacity:
        raise ValueError("close_interval: positions, readings and paths must hold the same number of readings, at least one")
    if i < 0 or i >= counts.shape[0] or counts[i] < 0:
        raise ValueError("close_interval: i must index counts, and counts[i] be a length")
    mean_rate = interval[RATE_SUM] / steps
    reading = poisson_count(mean_rate * dwell, u1, u2) / dwell if poisson else mean_rate
    n = counts[i]
    if n >= capacity:  # past the time limit (no TimeLimit): keep the most recent readings
        for j in range(capacity - 1):
            positions[j, 0], positions[j, 1] = positions[j + 1, 0], positions[j + 1, 1]
            readings[j] = readings[j + 1]
            for c in range(paths.shape[1]):
                paths[j, c] = paths[j + 1, c]
        n = capacity - 1
    mx = my = 0.0
    for half, column in ((HALF_A, PATH_A), (HALF_B, PATH_B)):
        count = interval[half + HALF_STEPS]
        row = paths[n]
        if count > 0.0:
            hx, hy = interval[half + HALF_X] / count, interval[half + HALF_Y] / count
            row[column + PATH_WEIGHT] = count / steps
            row[column + PATH_X], row[column + PATH_Y] = hx, hy
            row[column + PATH_XX] = max(interval[half + HALF_XX] / count - hx * hx, 0.0)
            row[column + PATH_XY] = interval[half + HALF_XY] / count - hx * hy
            row[column + PATH_YY] = max(interval[half + HALF_YY] / count - hy * hy, 0.0)
            mx += count / steps * hx
            my += count / steps * hy
        else:
            for c in range(6):
                row[column + c] = 0.0
    positions[n, 0], positions[n, 1] = mx, my
    for half, column in ((HALF_A, PATH_A), (HALF_B, PATH_B)):
        if interval[half + HALF_STEPS] <= 0.0:  # an empty half stands at the mean
            paths[n, column + PATH_X], paths[n, column + PATH_Y] = mx, my
    readings[n] = reading
    paths[n, PATH_START_X], paths[n, PATH_START_Y] = interval[START_X], interval[START_Y]
    paths[n, PATH_END_X], paths[n, PATH_END_Y] = end_x, end_y
    counts[i] = n + 1
    return reading
