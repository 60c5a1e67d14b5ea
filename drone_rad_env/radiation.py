"""The radiation physics: inverse-square law, attenuation through circular obstacles, counting noise.

Units. A reading is the detector's count rate in counts per second (cps), which a calibration
factor turns into a dose rate; the source strength ``k`` is the count rate the detector would
see 1 m from the unshielded source (cps m^2). The expected reading at detector position ``p``
for a source at ``p_s`` (paper eqs. 1, 6-10) is::

    D(p) = k / max(|p - p_s|^2, r_min^2) * prod_j exp(-mu_j d_j(p, p_s)) + background

where ``d_j`` is the length of the segment ``p -> p_s`` inside obstacle ``j`` (eqs. 7-9, in
closed form) and ``r_min`` a stand-off that keeps the reading finite at the source.

Obstacles are rows ``(center_x, center_y, radius, mu)`` of an array ``[..., K, 4]``; a row with
zero radius is an absent obstacle (no chord, no collision), which is how scenes with different
obstacle counts share one batch.

The physics is written once, as compiled kernels over one detector and one source
(:func:`chord`, :func:`chord_with_gradient`, :func:`transmission_at`, :func:`expected_rate`);
the environment's sensor, the belief and the batched functions of this module all call them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "MIN_DISTANCE",
    "NOISE_MODELS",
    "chord",
    "inside_obstacle",
    "chord_with_gradient",
    "transmission_at",
    "expected_rate",
    "poisson_count",
    "chord_length",
    "transmission",
    "dose_rate",
    "sample_reading",
    "sample_readings",
    "inside_attenuating_obstacle",
]

MIN_DISTANCE = 0.1
"""Default stand-off ``r_min`` [m] of the inverse-square law: readings saturate closer than this."""

NOISE_MODELS = ("none", "poisson")
"""``"none"``: the expected count rate, as in the paper. ``"poisson"``: counting statistics."""

EXACT_POISSON_LIMIT = 1.0e5
"""Expected counts up to which :func:`poisson_count` inverts the Poisson distribution exactly."""
_LARGEST = np.finfo(np.float64).max


@njit(cache=True)
def chord(px, py, sx, sy, cx, cy, r):
    """Length [m] of the segment ``(px, py) -> (sx, sy)`` inside the circle of centre ``(cx, cy)``, radius ``r``.

    The segment ``p + t (s - p)``, ``t in [0, 1]``, meets the circle where the quadratic of
    eqs. 8-9 has real roots ``t_1 < t_2``; the chord is the part of ``[t_1, t_2]`` inside
    ``[0, 1]`` times the segment's length. Imaginary roots (a miss), a tangent, a zero radius
    and the parts of the line beyond either end give 0.
    """
    dx, dy = sx - px, sy - py
    length = math.sqrt(dx * dx + dy * dy)
    if length <= 0.0 or r <= 0.0:
        return 0.0
    ux, uy = dx / length, dy / length
    ox, oy = cx - px, cy - py
    along = ox * ux + oy * uy  # distance along the ray to the foot of the perpendicular
    half_sq = r * r - (ox * ox + oy * oy - along * along)
    if half_sq <= 0.0:
        return 0.0
    half = math.sqrt(half_sq)
    d = min(along + half, length) - max(along - half, 0.0)
    return d if d > 0.0 else 0.0


@njit(cache=True)
def inside_obstacle(x, y, obstacles):
    """Whether the point ``(x, y)`` lies inside one of ``obstacles`` ``[K, 4]`` (strictly: a surface
    point is outside; a zero-radius row is no obstacle). The one test of collision and of the
    belief's prior, which puts no source inside an obstacle."""
    for j in range(obstacles.shape[0]):
        r = obstacles[j, 2]
        if r > 0.0:
            dx, dy = x - obstacles[j, 0], y - obstacles[j, 1]
            if dx * dx + dy * dy < r * r:
                return True
    return False


@njit(cache=True)
def chord_with_gradient(px, py, sx, sy, cx, cy, r):
    """:func:`chord` and its derivative with respect to the source position: ``(d, dd/dsx, dd/dsy)``."""
    dx, dy = sx - px, sy - py
    length = math.sqrt(dx * dx + dy * dy)
    if length <= 0.0 or r <= 0.0:
        return 0.0, 0.0, 0.0
    ux, uy = dx / length, dy / length
    ox, oy = cx - px, cy - py
    along = ox * ux + oy * uy
    half_sq = r * r - (ox * ox + oy * oy - along * along)
    if half_sq <= 0.0:
        return 0.0, 0.0, 0.0
    half = math.sqrt(half_sq)
    entry, exit_ = along - half, along + half
    d = min(exit_, length) - max(entry, 0.0)
    if d <= 0.0:
        return 0.0, 0.0, 0.0
    # d(along)/d(s) is the part of (c - p) across the ray over the length, d(half) = -(along/half) d(along)
    # up to sign conventions below; d(length)/d(s) is the unit vector. The chord ends at
    # min(exit, length) and starts at max(entry, 0).
    perp_x = (ox - along * ux) / length
    perp_y = (oy - along * uy) / length
    ratio = along / half
    if exit_ < length:
        gx, gy = (1.0 + ratio) * perp_x, (1.0 + ratio) * perp_y
    else:
        gx, gy = ux, uy
    if entry > 0.0:
        gx -= (1.0 - ratio) * perp_x
        gy -= (1.0 - ratio) * perp_y
    return d, gx, gy


@njit(cache=True)
def transmission_at(px, py, sx, sy, obstacles):
    """``prod_j exp(-mu_j d_j)`` (eqs. 6, 10) of the segment ``p -> s`` through obstacle rows ``[K, 4]``."""
    optical = 0.0
    for j in range(obstacles.shape[0]):
        mu = obstacles[j, 3]
        if mu > 0.0:
            optical += mu * chord(px, py, sx, sy, obstacles[j, 0], obstacles[j, 1], obstacles[j, 2])
    return math.exp(-optical) if optical > 0.0 else 1.0


@njit(cache=True)
def expected_rate(px, py, sx, sy, strength, obstacles, background, min_distance):
    """The expected reading ``D(p)`` [cps] of the module docstring for one detector and one source."""
    dx, dy = sx - px, sy - py
    distance_sq = max(dx * dx + dy * dy, min_distance * min_distance)
    return strength / distance_sq * transmission_at(px, py, sx, sy, obstacles) + background


@njit(cache=True)
def _standard_normal(u1, u2):
    """A standard normal number from two uniforms (Box-Muller)."""
    return math.sqrt(-2.0 * math.log(max(u1, 1e-300))) * math.cos(2.0 * math.pi * u2)


@njit(cache=True)
def poisson_count(lam, u1, u2):
    """A Poisson(``lam``) count from two uniforms in ``[0, 1)``.

    Up to :data:`EXACT_POISSON_LIMIT` expected counts, the exact inversion of the Poisson
    distribution at ``u1`` (``u2`` unused): the smallest ``k`` with ``F(k) > u1``, in
    ``O(sqrt(lam))`` terms, exact in both tails. Above it, the normal quantile of ``(u1, u2)`` with the
    Cornish-Fisher correction for the Poisson skew, ``lam + sqrt(lam) z + (z^2 - 1) / 6``
    (within a count of exact where the spread is hundreds of counts), so that a very strong
    source still gives a finite reading.

    Written by hand because the environment draws every sub-environment's counts from that
    sub-environment's own stream of uniforms inside the compiled step; numpy's samplers can
    only be called per generator, from Python, one reading at a time.
    """
    if not lam > 0.0:
        return 0.0
    if lam > EXACT_POISSON_LIMIT:
        lam = min(lam, _LARGEST)  # an infinite expectation counts as the largest finite one
        z = _standard_normal(u1, u2)
        # np.floor, not math.floor: numba's math.floor returns an int64, which overflows above 9.2e18
        return max(np.floor(lam + math.sqrt(lam) * z + (z * z - 1.0) / 6.0 + 0.5), 0.0)
    mode = float(math.floor(lam))
    p_mode = math.exp(mode * math.log(lam) - lam - math.lgamma(mode + 1.0))
    # The pmf summed from the mode down and up until its terms no longer count (1e-25 of the
    # whole, far below the smallest uniform, 2^-53, that the generators give): F(mode) and
    # 1 - F(mode), both off by p_mode's rounding (relative 1e-10 at large lam), which their total
    # takes out. Each tail is then searched from its far end, where its sum is exact: a CDF
    # accumulated towards 1 cannot resolve the upper tail (1 - u1 of 1e-8 or less).
    below, p, low = p_mode, p_mode, mode
    while low > 0.0 and p > 1e-25 * below:
        p *= low / lam
        low -= 1.0
        below += p
    p_low = p
    above, p, high = 0.0, p_mode, mode
    while True:
        high += 1.0
        p *= lam / high
        above += p
        if p <= 1e-25 * (below + above):
            break
    total = below + above
    if u1 * total < below:  # at or below the mode: F(k) summed up from the bottom, the first k with F(k) > u1
        target = u1 * total
        k, p, cdf = low, p_low, p_low
        while cdf <= target and k < mode:
            k += 1.0
            p *= lam / k
            cdf += p
        return k
    # above the mode: the survival S(k) = 1 - F(k) summed down from the top, the first k with S(k) < 1 - u1
    target = (1.0 - u1) * total
    k, survival = high, 0.0
    while k > mode + 1.0 and survival + p < target:  # S(k - 1) = S(k) + p_k is below it too: step down
        survival += p
        p *= k / lam
        k -= 1.0
    return k


@njit(cache=True)
def _chords_batch(detector, source, obstacles, gradient, out, out_gradient):
    for i in range(detector.shape[0]):
        for j in range(obstacles.shape[1]):
            ob = obstacles[i, j]
            if gradient:
                d, gx, gy = chord_with_gradient(detector[i, 0], detector[i, 1], source[i, 0], source[i, 1], ob[0], ob[1], ob[2])
                out[i, j] = d
                out_gradient[i, j, 0] = gx
                out_gradient[i, j, 1] = gy
            else:
                out[i, j] = chord(detector[i, 0], detector[i, 1], source[i, 0], source[i, 1], ob[0], ob[1], ob[2])


@njit(cache=True)
def _rates_batch(detector, source, strength, obstacles, background, min_distance, out, gradient, out_gradient):
    for i in range(detector.shape[0]):
        px, py, sx, sy = detector[i, 0], detector[i, 1], source[i, 0], source[i, 1]
        out[i] = expected_rate(px, py, sx, sy, strength[i], obstacles[i], background[i], min_distance)
        if gradient:
            dx, dy = sx - px, sy - py
            distance_sq = dx * dx + dy * dy
            floor = min_distance * min_distance
            transmitted = transmission_at(px, py, sx, sy, obstacles[i])
            unshielded = strength[i] / max(distance_sq, floor)
            # d/ds of k g T = T dg k + k g dT, with dT = -T sum_j mu_j dd_j; dg/g = -2 (s - p) / r^2 outside r_min
            scale = -2.0 * unshielded / distance_sq if distance_sq >= floor else 0.0
            gx, gy = scale * dx, scale * dy
            ox, oy = 0.0, 0.0
            for j in range(obstacles.shape[1]):
                ob = obstacles[i, j]
                if ob[3] > 0.0:
                    _, cgx, cgy = chord_with_gradient(px, py, sx, sy, ob[0], ob[1], ob[2])
                    ox += ob[3] * cgx
                    oy += ob[3] * cgy
            out_gradient[i, 0] = transmitted * (gx - unshielded * ox)
            out_gradient[i, 1] = transmitted * (gy - unshielded * oy)


def _flat_points(detector, source):
    detector = np.asarray(detector, dtype=np.float64)
    source = np.asarray(source, dtype=np.float64)
    if detector.shape[-1:] != (2,) or source.shape[-1:] != (2,):
        raise ValueError(f"detector and source positions must have shape [..., 2], got {detector.shape} and {source.shape}")
    return detector, source


def _flat(array, batch, tail):
    """``array`` broadcast to ``batch + tail`` as a contiguous ``[prod(batch), *tail]`` array."""
    return np.ascontiguousarray(np.broadcast_to(array, batch + tail)).reshape((math.prod(batch),) + tail)


def _flat_obstacles(obstacles, batch):
    if obstacles is None:
        return np.zeros(batch + (0, 4))
    obstacles = np.asarray(obstacles, dtype=np.float64)
    if obstacles.ndim < 2 or obstacles.shape[-1] != 4:
        raise ValueError(f"obstacles must have shape [..., K, 4] as rows (x, y, radius, mu), got {obstacles.shape}")
    return obstacles


def chord_length(detector, source, obstacles, *, return_gradient: bool = False):
    """Length of the segment ``detector -> source`` inside each circle (paper eqs. 7-9), batched.

    Args:
        detector: detector positions ``[..., 2]``.
        source: source positions ``[..., 2]``.
        obstacles: circles ``[..., K, 4]`` (center x, center y, radius, mu); mu is ignored here.
        return_gradient: also return the derivative of each chord with respect to the source
            position.

    Returns:
        Chord lengths ``[..., K]`` in metres, and with ``return_gradient`` their gradients
        ``[..., K, 2]``.

    Example:
        >>> import numpy as np
        >>> chord_length(np.array([0.0, 0.0]), np.array([4.0, 0.0]), np.array([[2.0, 0.0, 1.0, 0.0]]))
        array([2.])
    """
    detector, source = _flat_points(detector, source)
    obstacles = _flat_obstacles(obstacles, ())
    batch = np.broadcast_shapes(detector.shape[:-1], source.shape[:-1], obstacles.shape[:-2])
    k = obstacles.shape[-2]
    det, src, obs = _flat(detector, batch, (2,)), _flat(source, batch, (2,)), _flat(obstacles, batch, (k, 4))
    out = np.empty((len(det), k))
    grad = np.empty((len(det), k, 2))
    _chords_batch(det, src, obs, return_gradient, out, grad)
    if return_gradient:
        return out.reshape(batch + (k,)), grad.reshape(batch + (k, 2))
    return out.reshape(batch + (k,))


def transmission(detector, source, obstacles) -> np.ndarray:
    """Fraction ``prod_j exp(-mu_j d_j)`` of the radiation that crosses the obstacles (eqs. 6, 10), batched."""
    chords = chord_length(detector, source, _flat_obstacles(obstacles, ()))
    if obstacles is None:
        return np.ones(chords.shape[:-1])
    mu = np.asarray(obstacles, dtype=np.float64)[..., 3]
    return np.exp(-np.sum(mu * chords, axis=-1))


def dose_rate(
    detector,
    source,
    strength,
    obstacles=None,
    background=0.0,
    *,
    min_distance: float = MIN_DISTANCE,
    return_source_gradient: bool = False,
):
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
    detector, source = _flat_points(detector, source)
    obstacles = _flat_obstacles(obstacles, ())
    strength = np.asarray(strength, dtype=np.float64)
    background = np.asarray(background, dtype=np.float64)
    batch = np.broadcast_shapes(detector.shape[:-1], source.shape[:-1], obstacles.shape[:-2], strength.shape, background.shape)
    k = obstacles.shape[-2]
    det, src, obs = _flat(detector, batch, (2,)), _flat(source, batch, (2,)), _flat(obstacles, batch, (k, 4))
    out = np.empty(len(det))
    grad = np.empty((len(det), 2))
    _rates_batch(det, src, _flat(strength, batch, ()), obs, _flat(background, batch, ()), float(min_distance), out,
                 return_source_gradient, grad)
    if return_source_gradient:
        return out.reshape(batch), grad.reshape(batch + (2,))
    return out.reshape(batch)


def sample_readings(mean_rates, dwell: float, noise: str, uniforms) -> np.ndarray:
    """Readings [cps] over ``dwell`` seconds whose expected count rates are ``mean_rates`` ``[n]``.

    ``noise="poisson"`` turns each expected count ``mean_rate * dwell`` into a Poisson count by
    :func:`poisson_count` of the two uniforms ``uniforms[i]`` (``[n, 2]``) and returns
    ``count / dwell``; ``noise="none"`` returns the expected rates themselves.
    """
    if noise not in NOISE_MODELS:
        raise ValueError(f"noise must be one of {NOISE_MODELS}, got {noise!r}")
    rates = np.asarray(mean_rates, dtype=np.float64)
    if noise == "none":
        return rates.copy()
    uniforms = np.asarray(uniforms, dtype=np.float64).reshape(-1, 2)
    return np.array([poisson_count(r * dwell, u[0], u[1]) for r, u in zip(rates.ravel(), uniforms)]).reshape(rates.shape) / dwell


def sample_reading(mean_rate: float, dwell: float, noise: str, rng: np.random.Generator) -> float:
    """One reading [cps] over ``dwell`` seconds whose expected count rate is ``mean_rate``, drawn from ``rng``.

    ``noise="poisson"``: ``counts ~ Poisson(mean_rate * dwell)`` (two uniforms from ``rng``), and
    the reading is ``counts / dwell``; ``noise="none"``: ``mean_rate`` itself.
    """
    return float(sample_readings(np.array([mean_rate]), dwell, noise, rng.random((1, 2)))[0])


def inside_attenuating_obstacle(points, obstacles) -> np.ndarray:
    """Whether each point ``[..., 2]`` lies inside one of its obstacles ``[..., K, 4]`` whose ``mu > 0``."""
    points = np.asarray(points, dtype=np.float64)
    obstacles = np.asarray(obstacles, dtype=np.float64)
    gap = points[..., None, :] - obstacles[..., :2]
    inside = (gap * gap).sum(axis=-1) < obstacles[..., 2] ** 2
    return (inside & (obstacles[..., 3] > 0)).any(axis=-1)
