"""The radiation sensor: inverse-square law, attenuation through circular obstacles, noise.

Units. A reading is the detector's count rate in counts per second (cps), which a calibration
factor turns into a dose rate; the source strength ``k`` is the count rate the detector would
see 1 m from the unshielded source (cps m^2). The expected reading at detector position ``p``
for a source at ``p_s`` (paper eqs. 1, 6-10) is::

    D(p) = k / max(|p - p_s|^2, r_min^2) * prod_j exp(-mu_j d_j(p, p_s)) + background

where ``d_j`` is the length of the segment ``p -> p_s`` inside obstacle ``j`` (eqs. 7-9, in
closed form) and ``r_min`` a stand-off that keeps the reading finite at the source.

Obstacles are passed as an array ``[..., K, 4]`` of rows ``(center_x, center_y, radius, mu)``;
a row of zeros is an absent obstacle (zero radius: no chord, no collision), which is how
scenarios with different obstacle counts share one batch.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "MIN_DISTANCE",
    "NOISE_MODELS",
    "chord_length",
    "transmission",
    "dose_rate",
    "unshielded_rate",
    "sample_reading",
    "sample_readings",
    "inside_attenuating_obstacle",
]

MIN_DISTANCE = 0.1
"""Default stand-off ``r_min`` [m] of the inverse-square law: readings saturate closer than this."""

NOISE_MODELS = ("none", "poisson")
"""``"none"``: the expected count rate, as in the paper. ``"poisson"``: counting statistics."""


def chord_length(
    detector: np.ndarray,
    source: np.ndarray,
    obstacles: np.ndarray,
    *,
    return_gradient: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Length of the segment ``detector -> source`` inside each circle (paper eqs. 7-9).

    The segment ``p + t (p_s - p)``, ``t in [0, 1]``, meets the circle ``|q - c| = r`` where the
    quadratic of eqs. 8-9 has real roots; the chord is the part of ``[t_1, t_2]`` that lies in
    ``[0, 1]``, times the segment length. Imaginary roots (a miss) or a tangent give 0, and so do
    the parts of the line beyond either end of the segment.

    Args:
        detector: detector positions ``[..., 2]``.
        source: source positions ``[..., 2]``.
        obstacles: circles ``[..., K, 4]`` (center x, center y, radius, mu); mu is ignored here.
        return_gradient: also return the derivative of each chord with respect to the source
            position, as the estimator's Jacobian needs it.

    Returns:
        Chord lengths ``[..., K]`` in metres, and with ``return_gradient`` their gradients
        ``[..., K, 2]``.

    Example:
        >>> import numpy as np
        >>> chord_length(np.array([0.0, 0.0]), np.array([4.0, 0.0]), np.array([[2.0, 0.0, 1.0, 0.0]]))
        array([2.])
    """
    detector = np.asarray(detector, dtype=np.float64)[..., None, :]
    source = np.asarray(source, dtype=np.float64)[..., None, :]
    obstacles = np.asarray(obstacles, dtype=np.float64)
    direction = source - detector
    length = np.sqrt(np.sum(direction * direction, axis=-1))
    safe_length = np.where(length > 0.0, length, 1.0)
    unit = direction / safe_length[..., None]
    to_center = obstacles[..., 0:2] - detector
    along = np.sum(to_center * unit, axis=-1)  # distance along the ray to the foot of the perpendicular
    offset_sq = np.sum(to_center * to_center, axis=-1) - along * along
    half_sq = obstacles[..., 2] * obstacles[..., 2] - offset_sq
    hit = (half_sq > 0.0) & (length > 0.0)
    half = np.sqrt(np.where(hit, half_sq, 0.0))
    entry, exit_ = along - half, along + half
    chord = np.minimum(exit_, length) - np.maximum(entry, 0.0)
    inside = hit & (chord > 0.0)
    chord = np.where(inside, chord, 0.0)
    if not return_gradient:
        return chord
    # d(along)/d(source) = perpendicular part of to_center / length; d(half) = (along/half) d(along);
    # d(length)/d(source) = unit. The chord ends at min(exit, length) and starts at max(entry, 0).
    perpendicular = (to_center - along[..., None] * unit) / safe_length[..., None]
    ratio = along / np.where(inside, half, 1.0)
    d_exit = np.where((exit_ < length)[..., None], (1.0 + ratio)[..., None] * perpendicular, unit)
    d_entry = np.where((entry > 0.0)[..., None], (1.0 - ratio)[..., None] * perpendicular, 0.0)
    gradient = np.where(inside[..., None], d_exit - d_entry, 0.0)
    return chord, gradient


def transmission(detector: np.ndarray, source: np.ndarray, obstacles: np.ndarray | None) -> np.ndarray:
    """Fraction ``prod_j exp(-mu_j d_j)`` of the radiation that crosses the obstacles (eqs. 6, 10)."""
    detector = np.asarray(detector, dtype=np.float64)
    if obstacles is None or np.shape(obstacles)[-2] == 0:
        return np.ones(np.broadcast_shapes(detector.shape[:-1], np.shape(source)[:-1]))
    obstacles = np.asarray(obstacles, dtype=np.float64)
    return np.exp(-np.sum(obstacles[..., 3] * chord_length(detector, source, obstacles), axis=-1))


def dose_rate(
    detector: np.ndarray,
    source: np.ndarray,
    strength: np.ndarray | float,
    obstacles: np.ndarray | None = None,
    background: np.ndarray | float = 0.0,
    *,
    min_distance: float = MIN_DISTANCE,
    return_source_gradient: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Expected reading ``D(p)`` [cps] of the module docstring, batched over leading axes.

    Args:
        detector: detector positions ``[..., 2]`` [m].
        source: source positions ``[..., 2]`` [m].
        strength: source strength ``k`` ``[...]`` [cps m^2].
        obstacles: circles ``[..., K, 4]`` (center x, center y, radius, mu [1/m]), or None.
        background: background count rate ``[...]`` [cps], added to the source's contribution.
        min_distance: the stand-off ``r_min`` [m].
        return_source_gradient: also return ``dD/dp_s`` ``[..., 2]``, the derivative with respect
            to the source position (the background and the strength held fixed).

    Returns:
        The expected reading ``[...]``, and with ``return_source_gradient`` its gradient.
    """
    detector = np.asarray(detector, dtype=np.float64)
    source = np.asarray(source, dtype=np.float64)
    dx = source[..., 0] - detector[..., 0]
    dy = source[..., 1] - detector[..., 1]
    attenuating = obstacles is not None and np.shape(obstacles)[-2] > 0
    gradient = components = None
    if return_source_gradient:
        shapes = (dx.shape, np.shape(strength), np.shape(background)) + ((np.shape(obstacles)[:-2],) if attenuating else ())
        gradient = np.empty(np.broadcast_shapes(*shapes) + (2,))
        components = (gradient[..., 0], gradient[..., 1])
    unscattered = unshielded_rate(dx, dy, strength, min_distance, gradient_out=components)
    if attenuating:
        obstacles = np.asarray(obstacles, dtype=np.float64)
        chords = chord_length(detector, source, obstacles, return_gradient=return_source_gradient)
        if return_source_gradient:
            chords, chord_gradient = chords
        transmitted = np.exp(-np.sum(obstacles[..., 3] * chords, axis=-1))
        unscattered = unscattered * transmitted
    reading = unscattered + background
    if not return_source_gradient:
        return reading
    if attenuating:
        # d/dp_s of k g T = T d(k g) + k g T dT / T, with dT / T = -sum_j mu_j dd_j.
        gradient *= transmitted[..., None]
        gradient -= unscattered[..., None] * np.sum(obstacles[..., 3, None] * chord_gradient, axis=-2)
    return reading, gradient


def unshielded_rate(
    dx: np.ndarray,
    dy: np.ndarray,
    strength: np.ndarray | float | None,
    min_distance: float = MIN_DISTANCE,
    *,
    out: np.ndarray | None = None,
    gradient_out: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The inverse-square law ``k / max(r^2, r_min^2)`` without obstacles, for offsets ``(dx, dy)``.

    The building block of :func:`dose_rate`, for callers that hold the source-minus-detector
    offsets as separate arrays already (the estimator's inner loop) and want the results
    written into arrays of their own.

    Args:
        dx, dy: source minus detector position [m], broadcastable arrays.
        strength: ``k`` [cps m^2]; None for a unit strength.
        min_distance: the stand-off ``r_min`` [m].
        out: where to write the rate (optional).
        gradient_out: two arrays to receive the rate's derivative with respect to the source
            position, ``-2 k (dx, dy) / r^4`` outside the stand-off and 0 inside it.

    Returns:
        The rate (``out`` when given).
    """
    floor = min_distance * min_distance
    distance_sq = dx * dx
    if not isinstance(distance_sq, np.ndarray):  # a single point: a 0-d array, for the in-place steps
        distance_sq = np.asarray(distance_sq)
    distance_sq += dy * dy
    inverse_square = np.maximum(distance_sq, floor, out=np.empty(distance_sq.shape))
    np.divide(1.0, inverse_square, out=inverse_square)
    if strength is not None:
        rate = np.multiply(strength, inverse_square, out=out)
    elif out is not None:
        rate = out
        out[...] = inverse_square
    else:
        rate = inverse_square
    if gradient_out is not None:
        # dg/g = -2 (p_s - p) / r^2 outside the stand-off, 0 inside it (the reading is flat there)
        factor = inverse_square * -2.0 if rate is inverse_square else np.multiply(inverse_square, -2.0, out=inverse_square)
        factor *= rate
        factor *= distance_sq >= floor
        np.multiply(factor, dx, out=gradient_out[0])
        np.multiply(factor, dy, out=gradient_out[1])
    return rate


def sample_reading(
    mean_rate: float, dwell: float, noise: str, rng: np.random.Generator
) -> float:
    """One detector reading [cps] over ``dwell`` seconds whose expected count rate is ``mean_rate``.

    ``noise="poisson"`` draws ``counts ~ Poisson(mean_rate * dwell)`` and returns
    ``counts / dwell``; ``noise="none"`` returns ``mean_rate`` itself.
    """
    return float(sample_readings([mean_rate], dwell, noise, [rng])[0])


def sample_readings(
    mean_rates: np.ndarray, dwell: float, noise: str, rngs: list[np.random.Generator]
) -> np.ndarray:
    """Readings [cps] of many detectors (see :func:`sample_reading`), the ``i``-th drawing from ``rngs[i]``.

    One draw from each detector's own generator keeps the sub-environments of a vector env
    independent, and equal to scalar envs.
    """
    if noise == "none":
        return np.array(mean_rates, dtype=np.float64)
    if noise == "poisson":
        counts = [rng.poisson(rate * dwell) for rng, rate in zip(rngs, np.asarray(mean_rates, dtype=np.float64).tolist())]
        return np.array(counts, dtype=np.float64) / dwell
    raise ValueError(f"noise must be one of {NOISE_MODELS}, got {noise!r}")


def inside_attenuating_obstacle(points: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """Whether each point ``[..., 2]`` lies inside one of its obstacles ``[..., K, 4]`` (rows
    ``(x, y, radius, mu)``) whose ``mu > 0``. A source there, behind its shield, reads like a
    weaker one far away: the estimator and the experts treat such an estimate as no answer."""
    gap = points[..., None, :] - obstacles[..., :2]
    inside = (gap * gap).sum(axis=-1) < obstacles[..., 2] ** 2
    return (inside & (obstacles[..., 3] > 0)).any(axis=-1)
