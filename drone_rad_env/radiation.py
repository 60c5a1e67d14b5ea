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

from drone_rad_env.validation import finite_array, finite_number

__all__ = [
    "MIN_DISTANCE",
    "NOISE_MODELS",
    "chord",
    "inside_disc",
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


@njit(cache=True, inline="always")
def inside_disc(x, y, cx, cy, radius):
    """Whether ``(x, y)`` lies strictly within ``radius`` of ``(cx, cy)``: the test of
    :func:`inside_obstacle`, and of the belief's prior, which widens an obstacle's disc by a drawn
    scene's clearance (:func:`~drone_rad_env.belief.outside_prior`)."""
    dx, dy = x - cx, y - cy
    return dx * dx + dy * dy < radius * radius


@njit(cache=True)
def inside_obstacle(x, y, obstacles):
    """Whether the point ``(x, y)`` lies inside one of ``obstacles`` ``[K, 4]`` (strictly: a surface
    point is outside; a zero-radius row is no obstacle). The one test of collision; the belief's
    prior, which puts no source inside an obstacle, tests the same discs (:func:`inside_disc`)."""
    for j in range(obstacles.shape[0]):
        r = obstacles[j, 2]
        if r > 0.0 and inside_disc(x, y, obstacles[j, 0], obstacles[j, 1], r):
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


def _batch_shape(names: str, *shapes) -> tuple[int, ...]:
    """The broadcast batch shape of ``shapes``, or a ``ValueError`` naming the arguments."""
    try:
        return np.broadcast_shapes(*shapes)
    except ValueError:
        raise ValueError(f"{names} must have batch shapes that broadcast together, got {' and '.join(map(str, shapes))}") from None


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


def _checked_points(value, name: str) -> np.ndarray:
    """Positions ``[..., 2]``: finite real numbers (no NaN, infinity or booleans), or a ``ValueError`` naming ``name``."""
    points = finite_array(value, name)
    if points.shape[-1:] != (2,):
        raise ValueError(f"{name} positions must have shape [..., 2], got {points.shape}")
    return points


def _checked_obstacles(obstacles) -> np.ndarray | None:
    """Obstacle rows ``[..., K, 4]`` (x, y, radius, mu) with finite entries, ``radius >= 0`` and
    ``mu >= 0`` (a negative one would transmit more than all the radiation), or a ``ValueError``;
    None stays None."""
    if obstacles is None:
        return None
    rows = _flat_obstacles(finite_array(obstacles, "obstacles"), ())
    if (rows[..., 2] < 0).any():
        raise ValueError("obstacles must have non-negative radii (column 2 of the rows (x, y, radius, mu))")
    if (rows[..., 3] < 0).any():
        raise ValueError("obstacles must have non-negative mu (column 3 of the rows (x, y, radius, mu)): "
                         "a negative attenuation would transmit more than all the radiation")
    return rows


def chord_length(detector, source, obstacles, *, return_gradient: bool = False):
    """Length of the segment ``detector -> source`` inside each circle (paper eqs. 7-9), batched.

    Args:
        detector: detector positions ``[..., 2]``, finite.
        source: source positions ``[..., 2]``, finite.
        obstacles: circles ``[..., K, 4]`` (center x, center y, radius, mu), finite, radius and mu
            non-negative; mu is not used here.
        return_gradient: also return the derivative of each chord with respect to the source
            position.

    Returns:
        Chord lengths ``[..., K]`` in metres, and with ``return_gradient`` their gradients
        ``[..., K, 2]``.

    Raises:
        ValueError: a position or obstacle entry that is not a finite real number (NaN, infinity,
            a boolean, a string), a negative radius or mu, or a malformed shape, each named.

    Example:
        >>> import numpy as np
        >>> chord_length(np.array([0.0, 0.0]), np.array([4.0, 0.0]), np.array([[2.0, 0.0, 1.0, 0.0]]))
        array([2.])
    """
    detector, source = _checked_points(detector, "detector"), _checked_points(source, "source")
    obstacles = _flat_obstacles(_checked_obstacles(obstacles), ())
    batch = _batch_shape("detector, source and obstacles", detector.shape[:-1], source.shape[:-1], obstacles.shape[:-2])
    k = obstacles.shape[-2]
    det, src, obs = _flat(detector, batch, (2,)), _flat(source, batch, (2,)), _flat(obstacles, batch, (k, 4))
    out = np.empty((len(det), k))
    grad = np.empty((len(det), k, 2))
    _chords_batch(det, src, obs, return_gradient, out, grad)
    if return_gradient:
        return out.reshape(batch + (k,)), grad.reshape(batch + (k, 2))
    return out.reshape(batch + (k,))


def transmission(detector, source, obstacles) -> np.ndarray:
    """Fraction ``prod_j exp(-mu_j d_j)`` of the radiation that crosses the obstacles (eqs. 6, 10), batched.

    The arguments are those of :func:`chord_length`, checked alike: finite positions and obstacle
    rows, radius and mu non-negative (so the fraction is at most 1), or a ``ValueError`` naming them.
    """
    obstacles = _checked_obstacles(obstacles)
    chords = chord_length(detector, source, _flat_obstacles(obstacles, ()))
    if obstacles is None:
        return np.ones(chords.shape[:-1])
    return np.exp(-np.sum(obstacles[..., 3] * chords, axis=-1))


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
        min_distance: the stand-off ``r_min`` [m], positive: a detector on its source reads
            ``k / r_min^2``; with ``r_min = 0`` (or one whose square underflows) that is refused.
        return_source_gradient: also return ``dD/dp_s`` ``[..., 2]``, the derivative with respect
            to the source position (the background and the strength held fixed).

    Returns:
        The expected reading ``[...]``, and with ``return_source_gradient`` its gradient.

    Raises:
        ValueError: an argument that is not an array of numbers, shapes that do not broadcast, or
            a detector on its source with no stand-off (``min_distance`` 0), each named.

    Unlike :func:`chord_length` and :func:`transmission`, the numbers themselves are not checked
    (this is the information expert's call at every reading): a NaN position gives a NaN reading,
    a negative strength or mu a reading to match, a NaN ``min_distance`` no stand-off.
    """
    try:  # (the errors are named on the way out: a valid call pays nothing for the names)
        points, sources = _flat_points(detector, source)
        rows = _flat_obstacles(obstacles, ())
        strengths, backgrounds = _numbers(strength), _numbers(background)
        batch = np.broadcast_shapes(points.shape[:-1], sources.shape[:-1], rows.shape[:-2], strengths.shape, backgrounds.shape)
        r_min = float(min_distance)
    except (TypeError, ValueError) as error:
        raise _named_dose_rate_error(error, dict(detector=detector, source=source, obstacles=obstacles, strength=strength,
                                                 background=background, min_distance=min_distance)) from None
    k = rows.shape[-2]
    det, src, obs = _flat(points, batch, (2,)), _flat(sources, batch, (2,)), _flat(rows, batch, (k, 4))
    out = np.empty(len(det))
    grad = np.empty((len(det), 2))
    try:
        _rates_batch(det, src, _flat(strengths, batch, ()), obs, _flat(backgrounds, batch, ()), r_min, out,
                     return_source_gradient, grad)
    except ZeroDivisionError:  # (only where a detector sits on its source with r_min^2 = 0)
        raise ValueError(f"min_distance must be a positive number of metres (whose square is a positive float), got "
                         f"{min_distance!r}: a detector on its source reads strength / min_distance^2") from None
    if return_source_gradient:
        return out.reshape(batch), grad.reshape(batch + (2,))
    return out.reshape(batch)


def _numbers(value) -> np.ndarray:
    """``value`` as a float64 array; ``None`` is no number (numpy would read it as NaN)."""
    if value is None:
        raise TypeError("None is not a number")
    return np.asarray(value, dtype=np.float64)


def _named_dose_rate_error(error: Exception, arguments: dict) -> ValueError:
    """The ``ValueError`` that names the argument of :func:`dose_rate` behind ``error``: one that is
    no array of numbers, else the shapes (which :func:`_flat_points` and :func:`_flat_obstacles`
    name themselves, or which do not broadcast)."""
    for name, value in arguments.items():
        try:
            if name == "min_distance":
                float(value)
            elif name != "obstacles" or value is not None:  # (no obstacles: None)
                _numbers(value)
        except (TypeError, ValueError):
            if name == "min_distance":
                return ValueError(f"min_distance must be a finite positive number of metres, got {value!r}")
            return ValueError(f"{name} must be an array of real numbers, got {value!r}")
    if "must have shape" in str(error):
        return ValueError(str(error))
    shapes = [np.shape(arguments["detector"])[:-1], np.shape(arguments["source"])[:-1],
              np.shape(arguments["obstacles"])[:-2] if arguments["obstacles"] is not None else (),
              np.shape(arguments["strength"]), np.shape(arguments["background"])]
    return ValueError("detector, source, obstacles, strength and background must have batch shapes that broadcast "
                      f"together, got {' and '.join(map(str, shapes))}")


def sample_readings(mean_rates, dwell: float, noise: str, uniforms) -> np.ndarray:
    """Readings [cps] over ``dwell`` seconds whose expected count rates are ``mean_rates`` ``[n]``.

    ``noise="poisson"`` turns each expected count ``mean_rate * dwell`` into a Poisson count by
    :func:`poisson_count` of the two uniforms ``uniforms[i]`` (``[n, 2]``, in ``[0, 1)``) and returns
    ``count / dwell``; ``noise="none"`` returns the expected rates themselves (``uniforms`` unused).

    Raises:
        ValueError: ``mean_rates`` that are not finite non-negative numbers, a ``dwell`` that is
            not a finite positive number, an unknown ``noise``, or (with ``"poisson"``) uniforms
            that are not one pair in ``[0, 1)`` per rate, each named.
    """
    rates, dwell = _reading_arguments(mean_rates, "mean_rates", dwell, noise)
    if noise == "none":
        return rates.copy()
    uniforms = finite_array(uniforms, "uniforms")
    if uniforms.size != 2 * rates.size:
        raise ValueError(f"uniforms must hold one pair per rate, shape [n, 2] for {rates.size} rates, got {uniforms.shape}")
    if ((uniforms < 0) | (uniforms >= 1)).any():
        raise ValueError("uniforms must lie in [0, 1)")
    uniforms = uniforms.reshape(-1, 2)
    return np.array([poisson_count(r * dwell, u[0], u[1]) for r, u in zip(rates.ravel(), uniforms)]).reshape(rates.shape) / dwell


def sample_reading(mean_rate: float, dwell: float, noise: str, rng: np.random.Generator) -> float:
    """One reading [cps] over ``dwell`` seconds whose expected count rate is ``mean_rate``, drawn from ``rng``.

    ``noise="poisson"``: ``counts ~ Poisson(mean_rate * dwell)`` (two uniforms from ``rng``), and
    the reading is ``counts / dwell``; ``noise="none"``: ``mean_rate`` itself. ``mean_rate`` must
    be a finite non-negative number, ``dwell`` a finite positive one and ``rng`` a
    ``numpy.random.Generator`` (a ``ValueError`` naming them otherwise).
    """
    rate, dwell = _reading_arguments(mean_rate, "mean_rate", dwell, noise)  # (all checked before rng is drawn from)
    if rate.ndim:
        raise ValueError(f"mean_rate must be one number, got {mean_rate!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return float(sample_readings(rate[None], dwell, noise, rng.random((1, 2)))[0])


def _reading_arguments(rates, name: str, dwell, noise: str) -> tuple[np.ndarray, float]:
    """The expected rates (finite, non-negative) and the dwell (finite, positive) of a reading, the
    noise model known, or a ``ValueError`` naming the argument at fault."""
    if noise not in NOISE_MODELS:
        raise ValueError(f"noise must be one of {NOISE_MODELS}, got {noise!r}")
    array = finite_array(rates, name)
    if (array < 0).any():
        raise ValueError(f"{name} must be non-negative count rates, got {rates!r}")
    return array, finite_number(dwell, "dwell", low=0.0, strict=True)


def inside_attenuating_obstacle(points, obstacles) -> np.ndarray:
    """Whether each point ``[..., 2]`` lies inside one of its obstacles ``[..., K, 4]`` whose ``mu > 0``.

    The points and the obstacle rows must be finite, radius and mu non-negative, as for
    :func:`chord_length` (a ``ValueError`` naming them otherwise).
    """
    points = _checked_points(points, "points")
    obstacles = _flat_obstacles(_checked_obstacles(obstacles), ())
    _batch_shape("points and obstacles", points.shape[:-1], obstacles.shape[:-2])
    gap = points[..., None, :] - obstacles[..., :2]
    inside = (gap * gap).sum(axis=-1) < obstacles[..., 2] ** 2
    return (inside & (obstacles[..., 3] > 0)).any(axis=-1)
