"""The detector: it integrates the dose over each measurement interval and keeps its readings.

Every control step adds the expected count rate at the drone's position to the interval's
sums (with the position and its square, for the path's spread); when the interval closes, the
counts of the interval are drawn (Poisson, from the sub-environment's own stream of uniforms,
or the expectation itself with ``noise="none"``) and the reading, the count rate
``counts / interval``, joins the history with the path's mean position, its variance about that
mean and where the interval began and ended (what the belief's model of a path-averaged
reading needs). The history holds an episode's readings; past it (no time limit) it keeps the
most recent ones.
"""

from __future__ import annotations

from numba import njit

from drone_rad_env.belief import PATH_END_X, PATH_END_Y, PATH_START_X, PATH_START_Y, PATH_VARIANCE
from drone_rad_env.radiation import poisson_count

__all__ = ["INTERVAL_WIDTH", "clear_interval", "accumulate", "close_interval"]

RATE_SUM, X_SUM, Y_SUM, XX_SUM, YY_SUM, STEPS, START_X, START_Y = range(8)
INTERVAL_WIDTH = 8
"""Columns of a sub-environment's interval row: the sums over the interval's steps of the
expected rate, ``x``, ``y``, ``x^2``, ``y^2``, the number of steps, and where it began."""


@njit(cache=True)
def clear_interval(interval, x, y):
    """Start a new interval at ``(x, y)``."""
    for c in range(INTERVAL_WIDTH):
        interval[c] = 0.0
    interval[START_X], interval[START_Y] = x, y


@njit(cache=True)
def accumulate(interval, x, y, rate, weight):
    """Add ``weight`` steps at ``(x, y)`` with expected count rate ``rate`` to the interval."""
    interval[RATE_SUM] += weight * rate
    interval[X_SUM] += weight * x
    interval[Y_SUM] += weight * y
    interval[XX_SUM] += weight * x * x
    interval[YY_SUM] += weight * y * y
    interval[STEPS] += weight


@njit(cache=True)
def close_interval(interval, end_x, end_y, dwell, poisson, u1, u2, positions, readings, paths, counts, i):
    """Draw the interval's reading and append it to sub-environment ``i``'s history; returns the reading [cps].

    ``u1``, ``u2`` are the two uniforms of the draw; ``positions`` ``[C, 2]``, ``readings``
    ``[C]`` and ``paths`` ``[C, 5]`` are the sub-environment's history, ``counts[i]`` its length.
    """
    steps = interval[STEPS]
    mean_rate = interval[RATE_SUM] / steps
    mx, my = interval[X_SUM] / steps, interval[Y_SUM] / steps
    variance = max(interval[XX_SUM] / steps - mx * mx + interval[YY_SUM] / steps - my * my, 0.0)
    reading = poisson_count(mean_rate * dwell, u1, u2) / dwell if poisson else mean_rate
    capacity = readings.shape[0]
    n = counts[i]
    if n >= capacity:  # past the time limit (no TimeLimit): keep the most recent readings
        for j in range(capacity - 1):
            positions[j, 0], positions[j, 1] = positions[j + 1, 0], positions[j + 1, 1]
            readings[j] = readings[j + 1]
            for c in range(paths.shape[1]):
                paths[j, c] = paths[j + 1, c]
        n = capacity - 1
    positions[n, 0], positions[n, 1] = mx, my
    readings[n] = reading
    paths[n, PATH_VARIANCE] = variance
    paths[n, PATH_START_X], paths[n, PATH_START_Y] = interval[START_X], interval[START_Y]
    paths[n, PATH_END_X], paths[n, PATH_END_Y] = end_x, end_y
    counts[i] = n + 1
    return reading
