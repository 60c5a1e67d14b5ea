"""Levenberg-Marquardt estimate of the source position and strength (paper eqs. 1 and 10).

Given readings ``D_i`` taken at positions ``p_i``, the estimator solves::

    argmin_{k, x, y}  sum_i  w_i^2 (D_i - b - k / max(|p_i - (x, y)|^2, r_min^2) * T_i(x, y))^2

where ``b`` is the known background, ``T_i`` the transmission through obstacles of known ``mu``
(eq. 10; ``T_i = 1`` without attenuation, which is eq. 1) and ``w_i = 1 / sigma_i`` weighs each
reading by its counting uncertainty ``sigma_i = sqrt(D_i / dwell)``, so that a noisy reading far
from the source counts for less than a precise one near it. The strength is fitted as
``log k`` so that it stays positive.

Every problem of a batch is solved independently and identically: the result for one problem
does not depend on the others in its batch, which is what lets the scalar and the vector
environment agree bit for bit. :func:`estimate_source` is the one-problem form.

Degenerate input (fewer than three readings, no reading above background, all readings at
collinear points, a fit that does not settle) never raises, warns or returns NaN: it returns a
finite estimate with ``reliable`` false.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drone_rad_env.radiation import MIN_DISTANCE, dose_rate, inside_attenuating_obstacle, unshielded_rate

__all__ = ["SourceEstimate", "estimate_source", "estimate_sources"]

_MIN_STRENGTH, _MAX_STRENGTH = 1e-3, 1e12
_RIVAL_SEPARATION = 1.0
"""Starting points farther apart than this [m] count as different basins of eq. 1's cost."""
_RIVAL_CHI_SQUARE = 4.0
"""Two minima whose chi-squares differ by less than this are equally plausible."""
_FEW_READINGS = 5
"""With four or five readings (one or two degrees of freedom to spare; three fit exactly and are
never reliable), eq. 1's cost has far-apart minima of nearly equal depth often enough that a
lattice of starts is refined too."""


@dataclass(frozen=True)
class SourceEstimate:
    """The estimator's answer; batched results carry a leading batch axis on every field.

    Attributes:
        position: estimated source position ``(x, y)`` [m].
        strength: estimated strength ``k`` [cps m^2].
        position_std: one-sigma radius of the position uncertainty [m], from the Gauss-Newton
            covariance ``(J^T W J)^-1`` scaled by the reduced chi-square when that exceeds 1.
        converged: the iteration met its tolerance (rather than its iteration limit).
        reliable: converged, at least four readings, a reading clearly above background,
            measurement points that are not collinear (which would leave the mirror image of
            the source equally likely, unless it lies outside the search bounds), a chi-square
            consistent with counting noise (far above it means a wrong local minimum), no
            second minimum elsewhere that fits about as
            well (chi-squares within 4), the estimate not pinned to the search bounds nor inside
            an attenuating obstacle (where a strong shielded source mimics a far one), and
            ``position_std`` small enough (see ``max_position_std`` of :func:`estimate_sources`).
        iterations: Levenberg-Marquardt iterations taken.
        cost: the weighted sum of squared residuals at the estimate (a chi-square).
        n_readings: readings used.
    """

    position: np.ndarray
    strength: np.ndarray
    position_std: np.ndarray
    converged: np.ndarray
    reliable: np.ndarray
    iterations: np.ndarray
    cost: np.ndarray
    n_readings: np.ndarray

    def __getitem__(self, index) -> SourceEstimate:
        """The estimate of one problem (or a sub-batch) of a batched result."""
        return SourceEstimate(**{name: getattr(self, name)[index] for name in self.__dataclass_fields__})


def estimate_source(
    positions: np.ndarray,
    readings: np.ndarray,
    **kwargs,
) -> SourceEstimate:
    """Estimate one source from readings ``[n]`` taken at ``positions`` ``[n, 2]``.

    Keyword arguments are those of :func:`estimate_sources`, without the batch axis.

    Example:
        >>> import numpy as np
        >>> from drone_rad_env.estimation import estimate_source
        >>> points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.5], [2.0, 0.5]])
        >>> readings = 100.0 / np.sum((points - [3.0, 2.0]) ** 2, axis=1)
        >>> est = estimate_source(points, readings)
        >>> np.round(est.position, 6), bool(est.reliable)
        (array([3., 2.]), True)
    """
    positions = np.asarray(positions, dtype=np.float64)
    readings = np.asarray(readings, dtype=np.float64)
    batched = {}
    for name, value in kwargs.items():
        if value is None or name in ("dwell", "relative_error", "min_distance", "max_iterations", "max_position_std",
                                     "max_relative_std", "min_spread"):
            batched[name] = value
        else:
            batched[name] = np.asarray(value, dtype=np.float64)[None]
    return estimate_sources(positions[None], readings[None], **batched)[0]


def estimate_sources(
    positions: np.ndarray,
    readings: np.ndarray,
    valid: np.ndarray | None = None,
    *,
    background: np.ndarray | float = 0.0,
    obstacles: np.ndarray | None = None,
    initial: np.ndarray | None = None,
    bounds: np.ndarray | None = None,
    dwell: float = 1.0,
    path_variance: np.ndarray | None = None,
    relative_error: float = 0.01,
    min_distance: float = MIN_DISTANCE,
    max_iterations: int = 20,
    max_position_std: float = 1.0,
    max_relative_std: float = 0.25,
    min_spread: float = 0.25,
) -> SourceEstimate:
    """Estimate ``B`` sources at once, each from its own readings.

    The fit starts from the best (by cost) of a few candidates: the closed-form solution of the
    linearised inverse-square law, the ``initial`` guess when given, the mirror images of both
    across the line of the measurements, and, when none fits the noise, a coarse lattice over
    ``bounds``. Starting from several guards against the local minima of eq. 1. Challengers are
    refined too: the best start in another basin, and, for a fit still inconsistent with the
    noise or one of only four or five readings, the best points of a finer lattice; the best
    fit wins, and when another minimum fits about as well the estimate is not reliable.

    Args:
        positions: measurement positions ``[B, n, 2]`` [m].
        readings: readings ``[B, n]`` [cps].
        valid: which readings to use ``[B, n]`` (a padded history); all finite ones when None.
        background: known background ``[B]`` or scalar [cps].
        obstacles: obstacles of known attenuation ``[B, K, 4]`` or ``[K, 4]`` as rows
            ``(x, y, radius, mu)`` (eq. 10); None or all ``mu = 0`` fits eq. 1.
        initial: a starting position ``[B, 2]``, usually the previous estimate; a row of NaN
            means no guess for that problem.
        bounds: the search region ``[4]`` or ``[B, 4]`` as ``(x_min, x_max, y_min, y_max)``; by
            default the measurements' bounding box widened by 20 m.
        dwell: integration time of one reading [s], which sets its counting uncertainty
            ``sqrt(D / dwell)``.
        path_variance: for readings that average the dose along a path, the variance
            ``[B, n]`` [m^2] of that path's points about the reading's position (their mean);
            it adds the model error of that placement, ``2 Var / r^2`` of the reading, to its
            uncertainty.
        relative_error: a fractional uncertainty added in quadrature to the counting one
            (the detector's calibration).
        min_distance: the sensor's stand-off ``r_min`` [m].
        max_iterations: Levenberg-Marquardt iteration limit.
        max_position_std, max_relative_std: an estimate is precise enough to count as reliable
            when ``position_std <= max(max_position_std, max_relative_std * distance)``, the
            distance being from the latest reading's position to the estimate: far from the
            source a rough bearing suffices to steer by, near it a metre does.
        min_spread: measurement points whose spread across their best-fit line is below this
            [m] count as collinear.

    Returns:
        A batched :class:`SourceEstimate`.
    """
    positions = np.asarray(positions, dtype=np.float64)
    readings = np.asarray(readings, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[-1] != 2 or readings.shape != positions.shape[:2]:
        raise ValueError(
            f"positions must have shape [B, n, 2] and readings [B, n], got {positions.shape} and {readings.shape}"
        )
    n_problems = positions.shape[0]
    x, y = positions[..., 0], positions[..., 1]
    finite = np.isfinite(readings)
    finite &= np.isfinite(x)
    finite &= np.isfinite(y)
    valid = finite if valid is None else (np.asarray(valid, dtype=bool) & finite)
    readings = np.where(valid, readings, 0.0)
    # The measurement points as one [B, n] array per coordinate (the layout of every inner
    # loop below), zero where not valid.
    x, y = np.where(valid, x, 0.0), np.where(valid, y, 0.0)
    background = np.asarray(background, dtype=np.float64)
    if background.shape != (n_problems,):
        background = np.broadcast_to(background, (n_problems,))
    if obstacles is not None:
        obstacles = np.broadcast_to(np.asarray(obstacles, dtype=np.float64), (n_problems,) + np.shape(obstacles)[-2:])
        if not (obstacles[..., 3] > 0).any():
            obstacles = None  # no attenuation: eq. 1, and no chord to compute
    n_readings = valid.sum(axis=1)
    bounds = _search_bounds(bounds, x, y, valid, n_readings)

    variance = np.maximum(readings, 1.0 / dwell) / dwell + (relative_error * readings) ** 2
    weight_sq = np.where(valid, 1.0 / variance, 0.0)
    net = readings - background[:, None]
    net_counts = np.maximum.reduce(np.where(valid, net, -np.inf), axis=1, initial=-np.inf) * dwell
    signal = net_counts >= 5.0 * np.sqrt(background * dwell) + 5.0
    solvable = (n_readings >= 3) & signal

    problem = _Problem(x, y, net, weight_sq, obstacles, min_distance)
    line = _principal_line(x, y, n_readings)
    guesses = [_linearised_guess(x, y, net, weight_sq, bounds)]
    if initial is not None:
        initial = np.asarray(initial, dtype=np.float64).reshape(n_problems, 2)
        initial = np.where(np.isfinite(initial).all(axis=1, keepdims=True), initial, guesses[0])
        guesses.append(_clip_to_bounds(initial, bounds))
    candidates = np.stack(guesses + [_clip_to_bounds(_mirror(g, *line), bounds) for g in guesses])
    log_k, start_cost = problem.profile(candidates)
    rows = np.arange(n_problems)
    first = start_cost.argmin(axis=0)
    # The rival, refined too when it lies in another basin (farther than _RIVAL_SEPARATION):
    # with a previous estimate, the start of the other kind (the closed-form guess when the
    # previous estimate or its mirror won, and the other way round), so that a previous estimate
    # in the wrong basin cannot hide a better fit; once both agree, as through most of a flight,
    # there is nothing to refine. Without one, the mirror image of the closed-form guess.
    second = 1 - first % 2  # candidates: [guess, initial, mirror of guess, mirror of initial] or [guess, mirror]
    far = np.hypot(*(candidates[second, rows] - candidates[first, rows]).T) > _RIVAL_SEPARATION
    has_rival = far & solvable
    params = np.concatenate([candidates[first, rows], log_k[first, rows, None]], axis=1)
    rival = np.concatenate([candidates[second, rows], log_k[second, rows, None]], axis=1)
    cost, rival_cost = start_cost[first, rows], start_cost[second, rows]
    if path_variance is not None:
        # A reading averages the dose along the interval's path but the model places it at the
        # path's mean position; to second order the relative error is about 2 Var / r^2. The
        # distances come from the best starting point (one reweighting), then stay fixed.
        offset_x, offset_y = x - params[:, 0:1], y - params[:, 1:2]
        distance_sq = np.maximum(offset_x * offset_x + offset_y * offset_y, min_distance * min_distance)
        path_error = 2.0 * np.asarray(path_variance, dtype=np.float64) * valid / distance_sq * readings
        variance = variance + path_error * path_error
        problem = _Problem(x, y, net, np.where(valid, 1.0 / variance, 0.0), obstacles, min_distance)
        (params[:, 2], rival[:, 2]), (cost, rival_cost) = problem.profile(np.stack([params[:, :2], rival[:, :2]]))
    poor = np.flatnonzero(solvable & ~_consistent(cost, n_readings))
    if poor.size:  # no candidate fits: try a coarse lattice over the bounds as well
        sub = problem.subset(poor)
        lattice_params, lattice_cost = sub.best_candidate(np.stack([params[poor, :2]] + _lattice(bounds[poor], 4)))
        params[poor], cost[poor] = lattice_params, lattice_cost
    params, cost, iterations, converged, hessian = _levenberg_marquardt(
        problem, params, cost, bounds, solvable, max_iterations
    )
    few = (n_readings >= 4) & (n_readings <= _FEW_READINGS)
    lattice_rows = np.flatnonzero(solvable & (~_consistent(cost, n_readings) | few))
    challengers = _challengers(problem, params, cost, iterations, converged, hessian, bounds, max_iterations,
                               np.flatnonzero(has_rival), rival, rival_cost, lattice_rows)
    covariance = _inverse(hessian)

    dof = np.maximum(n_readings - 3, 1)
    scale = np.maximum(1.0, cost / dof)
    position_var = (covariance[:, 0, 0] + covariance[:, 1, 1]) * scale
    position_std = np.sqrt(np.minimum(np.maximum(position_var, 0.0), 1e12))
    spread, off_line = _collinearity(x, y, valid, n_readings, params[:, :2], *line)
    # Points along a line cannot tell the source from its mirror image across it, unless the
    # mirror lies outside the search bounds (below the ground, say).
    mirror = _mirror(params[:, :2], *line)
    mirror_possible = (mirror >= bounds[:, 0::2]).all(axis=1) & (mirror <= bounds[:, 1::2]).all(axis=1)
    unambiguous = (spread >= min_spread) | (off_line <= np.maximum(position_std, min_spread)) | ~mirror_possible
    consistent = _consistent(cost, n_readings)
    pinned = _pinned(params[:, :2], bounds)
    if positions.shape[1]:
        last = positions.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)  # index of the latest valid reading
        to_go_x, to_go_y = params[:, 0] - x[rows, last], params[:, 1] - y[rows, last]
        to_go = np.sqrt(to_go_x * to_go_x + to_go_y * to_go_y)
    else:
        to_go = np.zeros(n_problems)
    precise = position_std <= np.maximum(max_position_std, max_relative_std * to_go)
    # Two distinct minima that the readings cannot tell apart (chi-squares within 4, about two
    # sigma) leave the source at either: not reliable until a reading separates them.
    ambiguous = np.zeros(n_problems, dtype=bool)
    owner, position, challenger_cost = challengers  # owner: the problem of each other minimum
    if owner.size:
        distance = np.hypot(*(position - params[owner, :2]).T)
        rival_found = (distance > np.maximum(_RIVAL_SEPARATION, 2.0 * position_std[owner]))
        rival_found &= np.abs(challenger_cost - cost[owner]) < _RIVAL_CHI_SQUARE
        rival_found &= ~_pinned(position, bounds[owner])
        np.logical_or.at(ambiguous, owner, rival_found)
    # A strong source deep in an attenuating obstacle explains nearly flat readings as well as a
    # far one (eq. 10's degeneracy); the scenarios never hide the source in an obstacle, so a fit
    # that does is no answer yet.
    reliable = solvable & converged & (n_readings >= 4) & unambiguous & ~ambiguous & consistent & ~pinned & precise
    if obstacles is not None:
        reliable &= ~inside_attenuating_obstacle(params[:, :2], obstacles)
    return SourceEstimate(
        position=params[:, :2],
        strength=np.exp(params[:, 2]),
        position_std=position_std,
        converged=converged & solvable,
        reliable=reliable,
        iterations=iterations,
        cost=cost,
        n_readings=n_readings,
    )


_CHUNK_ELEMENTS = 1 << 17
"""Numbers in the temporaries of one pass over a slice of problems: beyond that the temporaries
fall out of the cache, and several passes over slices cost less than one over the whole batch."""


class _Problem:
    """The weighted least-squares model of a batch: residuals, Jacobians, profiled strength.

    The readings lie along the last axis of every array (``x``, ``y``, ``net``, ``weight_sq``
    ``[B, n]``), so that each problem's sums are reductions over its own contiguous row: the
    result for one problem does not depend on the rest of its batch.
    """

    def __init__(self, x, y, net, weight_sq, obstacles, min_distance):
        self.x, self.y, self.net, self.weight_sq = x, y, net, weight_sq
        self.obstacles = obstacles  # [B, K, 4] or None
        self.min_distance = min_distance

    def subset(self, index: np.ndarray) -> _Problem:
        """The problems ``index`` alone; their arithmetic is unchanged, so are their results."""
        sub = object.__new__(_Problem)
        sub.x, sub.y, sub.net, sub.weight_sq = self.x[index], self.y[index], self.net[index], self.weight_sq[index]
        sub.obstacles = None if self.obstacles is None else self.obstacles[index]
        sub.min_distance = self.min_distance
        return sub

    def model(self, source: np.ndarray, strength=None, out=None, gradient_out=None):
        """``k T_i / max(r_i^2, r_min^2)`` ``[..., B, n]`` for sources ``[..., B, 2]``.

        ``strength`` ``k`` is ``[..., B, 1]`` (None: 1); ``gradient_out``, two arrays that get
        the derivative with respect to the source's x and y.
        """
        if self.obstacles is None:  # eq. 1: the inverse-square law alone, on the [B, n] rows
            return unshielded_rate(
                source[..., 0, None] - self.x, source[..., 1, None] - self.y, strength, self.min_distance,
                out=out, gradient_out=gradient_out,
            )
        detector = np.stack([self.x, self.y], axis=-1)
        result = dose_rate(
            detector, source[..., None, :], 1.0 if strength is None else strength, self.obstacles[:, None],
            min_distance=self.min_distance, return_source_gradient=gradient_out is not None,
        )
        if gradient_out is None:
            if out is None:
                return result
            out[...] = result
            return out
        rate, gradient = result
        gradient_out[0][...] = gradient[..., 0]
        gradient_out[1][...] = gradient[..., 1]
        if out is None:
            return rate
        out[...] = rate
        return out

    def _rows_per_chunk(self, elements_per_row: int) -> int:
        """Problems per slice for a pass whose temporaries hold ``elements_per_row`` numbers per problem."""
        return max(1, _CHUNK_ELEMENTS // max(elements_per_row, 1))

    def _slice(self, rows: slice) -> _Problem:
        sub = object.__new__(_Problem)  # views, not copies
        sub.x, sub.y, sub.net, sub.weight_sq = self.x[rows], self.y[rows], self.net[rows], self.weight_sq[rows]
        sub.obstacles = None if self.obstacles is None else self.obstacles[rows]
        sub.min_distance = self.min_distance
        return sub

    def profile(self, sources: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The best ``log k`` for each of the positions ``[C, B, 2]``, in closed form, and the cost it leaves."""
        c, (b, n) = sources.shape[0], self.net.shape
        chunk = self._rows_per_chunk(c * n)
        if b <= chunk:
            return self._profile(sources)
        log_k, cost = np.empty((c, b)), np.empty((c, b))
        for i in range(0, b, chunk):  # slices of problems, for temporaries that stay in the cache
            rows = slice(i, i + chunk)
            log_k[:, rows], cost[:, rows] = self._slice(rows)._profile(sources[:, rows])
        return log_k, cost

    def _profile(self, sources: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = self.model(sources)
        wg = self.weight_sq * g
        numerator = (wg * self.net).sum(axis=-1)
        wg *= g
        denominator = wg.sum(axis=-1)
        k = numerator / np.where(denominator > 0, denominator, 1.0)
        np.maximum(k, _MIN_STRENGTH, out=k)
        np.minimum(k, _MAX_STRENGTH, out=k)
        residual = np.multiply(k[..., None], g, out=g)
        np.subtract(self.net, residual, out=residual)
        residual *= residual
        residual *= self.weight_sq
        return np.log(k), residual.sum(axis=-1)

    def best_candidate(self, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Parameters ``(x, y, log k)`` of the candidate position ``[C, B, 2]`` with the lowest profiled cost.

        All candidates are evaluated in one pass; of equal costs the first one wins.
        """
        log_k, cost = self.profile(candidates)
        best = cost.argmin(axis=0)
        rows = np.arange(candidates.shape[1])
        params = np.empty((candidates.shape[1], 3))
        params[:, :2] = candidates[best, rows]
        params[:, 2] = log_k[best, rows]
        return params, cost[best, rows]

    def normal_equations(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Gauss-Newton system and the cost at ``params`` ``(x, y, log k)`` ``[B, 3]``.

        Returns ``M`` ``[B, 3, 4]``, whose first three columns are ``J^T W J`` and whose last is
        ``J^T W r`` (``J`` the Jacobian of the model ``k g``, ``r`` the residual), and the cost
        ``r^T W r`` ``[B]``.
        """
        b, n = self.net.shape
        chunk = self._rows_per_chunk(24 * n)
        if b <= chunk:
            return self._normal_equations(params)
        normal, cost = np.empty((b, 3, 4)), np.empty(b)
        for i in range(0, b, chunk):  # slices of problems, for temporaries that stay in the cache
            rows = slice(i, i + chunk)
            normal[rows], cost[rows] = self._slice(rows)._normal_equations(params[rows])
        return normal, cost

    def _normal_equations(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # The Jacobian's rows and the residual are stacked into one array so that all the
        # products are one multiplication and one sum.
        b, n = self.net.shape
        jac = np.empty((b, 4, n))  # rows: k dg/dx, k dg/dy, k g (the derivative in log k), residual
        strength = np.exp(params[:, 2:3])
        self.model(params[:, :2], strength, out=jac[:, 2], gradient_out=(jac[:, 0], jac[:, 1]))
        residual = np.subtract(self.net, jac[:, 2], out=jac[:, 3])
        weighted = jac[:, :3] * self.weight_sq[:, None, :]
        normal = _row_products(weighted, jac)
        cost = np.multiply(self.weight_sq, residual, out=weighted[:, 0])
        cost *= residual
        return normal, cost.sum(axis=-1)


def _row_products(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``out[p, i, j] = sum_n a[p, i, n] b[p, j, n]`` for ``a`` ``[B, I, n]`` and ``b`` ``[B, J, n]``.

    One broadcast product and one sum over the contiguous last axis (numpy's pairwise sum, the
    same for a problem whatever its batch), in slices of problems that keep the ``[., I, J, n]``
    temporary in the cache. Not ``einsum`` or ``matmul``, whose summation order is not promised.
    """
    rows, i, n = a.shape
    chunk = max(1, _CHUNK_ELEMENTS // max(i * b.shape[1] * n, 1))
    if rows <= chunk:
        return (a[:, :, None, :] * b[:, None, :, :]).sum(axis=-1)
    out = np.empty((rows, i, b.shape[1]))
    for start in range(0, rows, chunk):
        part = slice(start, start + chunk)
        (a[part, :, None, :] * b[part, None, :, :]).sum(axis=-1, out=out[part])
    return out


def _consistent(cost: np.ndarray, n_readings: np.ndarray) -> np.ndarray:
    """Whether a chi-square is plausible for its degrees of freedom; far above: a wrong minimum."""
    dof = np.maximum(n_readings - 3, 1)
    return cost <= dof + 5.0 * np.sqrt(2.0 * dof) + 10.0


def _search_bounds(bounds, x, y, valid, n_readings) -> np.ndarray:
    if bounds is not None:
        bounds = np.asarray(bounds, dtype=np.float64)
        if bounds.shape != (x.shape[0], 4):
            bounds = np.broadcast_to(bounds, (x.shape[0], 4))
        if not np.isfinite(bounds).all() or (bounds[:, 1] <= bounds[:, 0]).any() or (bounds[:, 3] <= bounds[:, 2]).any():
            raise ValueError(f"bounds must be finite (x_min, x_max, y_min, y_max) with min < max, got {bounds}")
        return bounds
    empty = n_readings == 0
    limits = []
    for coordinate in (x, y):
        low = np.minimum.reduce(np.where(valid, coordinate, np.inf), axis=1, initial=np.inf)
        high = np.maximum.reduce(np.where(valid, coordinate, -np.inf), axis=1, initial=-np.inf)
        limits += [np.where(empty, 0.0, low) - 20.0, np.where(empty, 0.0, high) + 20.0]
    return np.stack(limits, axis=1)


def _pinned(xy: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Whether a position ``[B, 2]`` sits on its search bounds: a fit the bounds stopped, not a minimum."""
    return (np.abs(xy[:, :, None] - bounds.reshape(-1, 2, 2)) <= 1e-6).any(axis=(1, 2))


def _clip_to_bounds(xy: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    return np.minimum(np.maximum(xy, bounds[:, 0::2]), bounds[:, 1::2])


def _lattice(bounds: np.ndarray, size: int) -> list[np.ndarray]:
    """``size x size`` candidate positions spread evenly over each problem's bounds."""
    fractions = (np.arange(size) + 0.5) / size
    low, span = bounds[:, 0::2], bounds[:, 1::2] - bounds[:, 0::2]
    return [low + span * np.array([a, b]) for a in fractions for b in fractions]


def _challengers(problem, params, cost, iterations, converged, hessian, bounds, max_iterations,
                 rival_rows, rival, rival_cost, lattice_rows, size: int = 6, starts: int = 2):
    """Refine other starting points than the best one and keep, in place, any better fit.

    The challengers are the best start of another basin (``rival`` for ``rival_rows``) and, for
    ``lattice_rows`` (fits inconsistent with the noise, or with few readings to spare), the
    ``starts`` best points of a ``size x size`` lattice over the bounds. All are refined in one
    batch. Where one ends below the current cost it becomes the estimate.

    Returns:
        ``(rows, positions, costs)`` of every refined challenger and of every estimate it
        replaced: the other minima found, for the ambiguity test.
    """
    rows, initial, start_cost = [rival_rows], [rival[rival_rows]], [rival_cost[rival_rows]]
    if lattice_rows.size:
        lattice = np.stack(_lattice(bounds[lattice_rows], size))  # [size^2, m, 2]
        log_k, lattice_cost = problem.subset(lattice_rows).profile(lattice)
        columns = np.arange(lattice_rows.size)
        for best in np.argsort(lattice_cost, axis=0, kind="stable")[:starts]:
            rows.append(lattice_rows)
            initial.append(np.concatenate([lattice[best, columns], log_k[best, columns, None]], axis=1))
            start_cost.append(lattice_cost[best, columns])
    rows = np.concatenate(rows)
    if rows.size == 0:
        return rows, np.empty((0, 2)), np.empty(0)
    r_params, r_cost, r_iterations, r_converged, r_hessian = _levenberg_marquardt(
        problem.subset(rows), np.concatenate(initial), np.concatenate(start_cost), bounds[rows],
        np.ones(rows.size, dtype=bool), max_iterations,
    )
    np.add.at(iterations, rows, r_iterations)
    order = np.lexsort((r_cost, rows))  # by problem, then by cost: the first of each problem is its best
    first = order[np.r_[True, rows[order][1:] != rows[order][:-1]]]
    wins = first[r_cost[first] < cost[rows[first]]]
    won = rows[wins]
    replaced_position, replaced_cost = params[won, :2].copy(), cost[won].copy()
    params[won], cost[won], converged[won], hessian[won] = r_params[wins], r_cost[wins], r_converged[wins], r_hessian[wins]
    return (np.concatenate([rows, won]), np.concatenate([r_params[:, :2], replaced_position]),
            np.concatenate([r_cost, replaced_cost]))


def _linearised_guess(x, y, net, weight_sq, bounds) -> np.ndarray:
    """Closed-form source position from the inverse-square law made linear.

    ``|p_i - s|^2 = k / D_i`` is linear in ``(s_x, s_y, |s|^2, k)`` once written as
    ``2 p_i . s - |s|^2 + k / D_i = |p_i|^2``: a weighted linear least-squares problem, exact for
    noiseless readings without attenuation, and a good start otherwise. Each row is weighted by
    ``D_i^2 / sigma_i`` (the propagated noise of ``1 / D_i``); readings at or below background
    are left out.
    """
    use = net > 0.0
    safe_net = np.where(use, net, 1.0)
    row_weight = np.where(use, safe_net * safe_net * np.sqrt(weight_sq), 0.0)
    row_weight /= np.maximum(np.maximum.reduce(row_weight, axis=1, keepdims=True, initial=0.0), 1e-300)
    w = row_weight * row_weight
    b, n = x.shape
    # the columns (2 x, 2 y, -1, 1 / D) and the target |p|^2 as rows of one array
    columns = np.empty((b, 5, n))
    np.multiply(x, 2.0, out=columns[:, 0])
    np.multiply(y, 2.0, out=columns[:, 1])
    columns[:, 2] = -1.0
    np.divide(1.0, safe_net, out=columns[:, 3])
    columns[:, 3] *= use
    np.multiply(x, x, out=columns[:, 4])
    columns[:, 4] += y * y
    weighted = columns[:, :4] * w[:, None, :]
    products = _row_products(weighted, columns)  # [B, 4, 5]
    normal, rhs = products[:, :, :4], products[:, :, 4]
    scale = np.maximum(np.trace(normal, axis1=1, axis2=2), 1e-300)
    solution = _solve(normal + (1e-9 * scale)[:, None, None] * np.eye(4), rhs)
    total = np.maximum(row_weight.sum(axis=1), 1e-300)
    fallback = np.stack([(row_weight * x).sum(axis=1), (row_weight * y).sum(axis=1)], axis=1) / total[:, None]
    guess = np.where((solution != 0.0).any(axis=1, keepdims=True), solution[:, :2], fallback)
    return _clip_to_bounds(guess, bounds)


_EYE3 = np.eye(3)


def _levenberg_marquardt(problem, params, cost, bounds, active, max_iterations):
    """Damped Gauss-Newton with Marquardt's diagonal scaling, batched, bounded by projection.

    Written by hand rather than with ``scipy.optimize.least_squares``: that solves one problem
    per call, and the vector environment needs a thousand small fits in one numpy pass. A
    problem's arithmetic does not depend on which others share its pass.

    The iteration runs on a working set of problems. A problem that has finished stays in it
    (its results frozen) until enough have finished for cutting them out to pay, which keeps
    the number of numpy calls per iteration low for small batches. The normal equations are
    formed together with the cost at each trial point and kept when the step is accepted, so
    one model evaluation per iteration serves both, and the final ones give the covariance.

    Returns:
        ``(params, cost, iterations, converged, hessian)``, the last being ``J^T W J`` at the
        final parameters of every problem.
    """
    n = params.shape[0]
    params, cost = params.copy(), cost.copy()
    iterations = np.zeros(n, dtype=np.int64)
    converged = np.zeros(n, dtype=bool)
    normal, _ = problem.normal_equations(params)  # [n, 3, 4] at the current parameters
    index = np.flatnonzero(active)
    if index.size == 0 or max_iterations < 1:
        return params, cost, iterations, converged, normal[:, :, :3]
    low = np.empty((n, 3))
    low[:, :2], low[:, 2] = bounds[:, 0::2], np.log(_MIN_STRENGTH)
    high = np.empty((n, 3))
    high[:, :2], high[:, 2] = bounds[:, 1::2], np.log(_MAX_STRENGTH)
    n_points = problem.net.shape[1]

    def working_set(rows):
        return (problem.subset(rows) if rows.size < n else problem, params[rows], cost[rows], normal[rows],
                low[rows], high[rows], iterations[rows], converged[rows])

    sub, p, c, m, lo, hi, its, conv = working_set(index)
    lam = np.full(index.size, 1e-3)
    live = np.ones(index.size, dtype=bool)
    moved = True
    for _ in range(max_iterations):
        hessian, gradient = m[:, :, :3], m[:, :, 3]
        if moved:  # what depends on the current point alone, recomputed after an accepted step
            diagonal = hessian.diagonal(axis1=1, axis2=2)
            floor = np.abs(hessian).max(axis=(1, 2))
            floor += 1.0
            floor *= 1e-12
            diagonal = np.maximum(diagonal, floor[:, None])
            at_low, at_high = p <= lo, p >= hi
            step_tolerance = np.abs(p)
            step_tolerance += 1.0
            step_tolerance *= 1e-6
            tolerance = 1e-8 * (1.0 + c)
        step = _solve3(hessian + (lam[:, None] * diagonal)[:, :, None] * _EYE3, gradient)
        # Bounds as an active set: a parameter on its bound whose step points outward is held
        # there, and the step is solved again for the others (projection alone would crawl).
        held = np.where(step < 0.0, at_low, at_high & (step > 0.0))
        if held.any():
            free = ~held
            mask = free[:, :, None] & free[:, None, :]
            reduced = np.where(mask, hessian, 0.0) + np.where(mask, 0.0, 1.0) * _EYE3
            step = _solve3(reduced + (lam[:, None] * diagonal * free)[:, :, None] * _EYE3, gradient * free) * free
            hessian = np.where(mask, hessian, 0.0)
            gradient = gradient * free
        # The Gauss-Newton model's predicted decrease of the cost, 2 g.step - step.H.step. A
        # chi-square decrease of 1e-8 is statistically nothing (noiseless fits are then within
        # ~1e-5 m); testing the prediction stops at the minimum without the rejected steps
        # that rounding would otherwise cause there.
        predicted = (step * (2.0 * gradient - (hessian * step[:, None, :]).sum(axis=2))).sum(axis=1)
        trial = np.minimum(np.maximum(p + step, lo), hi)
        trial_normal, trial_cost = sub.normal_equations(trial)
        improved = trial_cost < c
        improved &= live  # finished problems keep their results
        done = (np.abs(trial - p) <= step_tolerance).all(axis=1)  # a small step
        done |= predicted <= tolerance  # or a small gain, predicted or achieved
        done |= improved & (c - trial_cost <= tolerance)
        moved = bool(improved.any())
        if moved:
            p = np.where(improved[:, None], trial, p)
            c = np.where(improved, trial_cost, c)
            m = np.where(improved[:, None, None], trial_normal, m)
            lam = np.where(improved, np.maximum(lam / 3.0, 1e-9), lam * 4.0)
        else:
            lam = lam * 4.0
        done |= c <= 1e-20
        its += live
        done &= live
        conv |= done
        live &= ~done
        live &= lam < 1e8
        alive = np.count_nonzero(live)
        if alive < live.size and (alive == 0 or (live.size - alive) * n_points >= 2048):
            params[index], cost[index], normal[index], iterations[index], converged[index] = p, c, m, its, conv
            if alive == 0:
                break
            keep = np.flatnonzero(live)
            index = index[keep]
            sub, p, c, m, lo, hi, its, conv = working_set(index)
            lam = lam[keep]
            live = np.ones(index.size, dtype=bool)
            moved = True
    else:
        params[index], cost[index], normal[index], iterations[index], converged[index] = p, c, m, its, conv
    return params, cost, iterations, converged, normal[:, :, :3]


# Cofactors of a 3x3 matrix stored row by row, C_ij = a_{i+1,j+1} a_{i+2,j+2} - a_{i+1,j+2} a_{i+2,j+1}
# (indices mod 3): the four factors of all nine, as one gather from the flattened matrix.
_COFACTOR = np.array([
    [3 * ((i + di) % 3) + (j + dj) % 3 for i in range(3) for j in range(3)]
    for di, dj in ((1, 1), (2, 2), (1, 2), (2, 1))
]).ravel()


def _adjugate(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cofactors ``[B, 3, 3]`` and determinants ``[B]`` of a batch of 3x3 matrices (overflow and
    NaN pass through silently; the callers replace such results)."""
    factors = matrix.reshape(-1, 9).take(_COFACTOR, axis=1).reshape(-1, 4, 9)
    with np.errstate(over="ignore", invalid="ignore"):
        cofactor = factors[:, 0] * factors[:, 1]
        cofactor -= factors[:, 2] * factors[:, 3]
        det = (matrix[:, 0] * cofactor[:, 0:3]).sum(axis=1)
    return cofactor.reshape(-1, 3, 3), det


def _solve3(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve a batch of 3x3 systems by the adjugate; a singular or non-finite one gives a zero step, never NaN.

    The closed form costs a dozen numpy calls whatever the batch size, where ``np.linalg.solve``
    with its checks costs several times that at the small batch sizes of the environments. A
    non-finite matrix or right-hand side, a determinant within 1e-300 of zero or a solution that
    overflows all give zeros.
    """
    cofactor, det = _adjugate(matrix)
    with np.errstate(over="ignore", invalid="ignore"):  # such systems are zeroed below, without a warning
        solution = (cofactor * rhs[:, :, None]).sum(axis=1)  # x_i = sum_j C_ji b_j / det
        ok = np.abs(det) > 1e-300  # False for NaN too
        solution /= np.where(ok, det, 1.0)[:, None]
        ok &= np.isfinite(solution).all(axis=1)
    return np.where(ok[:, None], solution, 0.0)


def _solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve a batch of small systems; a singular or non-finite one gives a zero step, never NaN."""
    ok = np.isfinite(matrix).all(axis=(1, 2)) & np.isfinite(rhs).all(axis=1)
    ok &= np.abs(np.linalg.det(np.where(ok[:, None, None], matrix, 1.0))) > 1e-300
    safe = np.where(ok[:, None, None], matrix, np.eye(matrix.shape[-1]))
    solution = np.linalg.solve(safe, np.where(ok[:, None], rhs, 0.0)[..., None])[..., 0]
    return np.where(ok[:, None], solution, 0.0)


def _inverse(matrix: np.ndarray) -> np.ndarray:
    """Batched inverse of 3x3 matrices (the adjugate over the determinant); a singular matrix
    gives a huge (not infinite) covariance."""
    cofactor, det = _adjugate(matrix)
    with np.errstate(over="ignore", invalid="ignore"):  # such matrices are replaced below, without a warning
        ok = np.abs(det) > 1e-300  # False for NaN too
        inverse = cofactor.transpose(0, 2, 1) / np.where(ok, det, 1.0)[:, None, None]
        ok &= np.isfinite(inverse).all(axis=(1, 2))
    return np.where(ok[:, None, None], inverse, 1e12 * _EYE3)


def _principal_line(x, y, n_readings):
    """Centroid ``[B, 2]`` and unit direction ``[B, 2]`` of each problem's measurement points."""
    count = np.maximum(n_readings, 1)
    mean_x, mean_y = x.sum(axis=1) / count, y.sum(axis=1) / count  # zero where not valid
    sxx = (x * x).sum(axis=1) / count - mean_x * mean_x
    syy = (y * y).sum(axis=1) / count - mean_y * mean_y
    sxy = (x * y).sum(axis=1) / count - mean_x * mean_y
    angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    return np.stack([mean_x, mean_y], axis=1), np.stack([np.cos(angle), np.sin(angle)], axis=1)


def _mirror(point, centroid, direction):
    """``point`` reflected across the line through ``centroid`` along ``direction``."""
    relative = point - centroid
    along = (relative * direction).sum(axis=1, keepdims=True) * direction
    return centroid + 2.0 * along - relative


def _collinearity(x, y, valid, n_readings, estimate, centroid, direction):
    """RMS spread of the points across their principal line, and the estimate's distance from it."""
    normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
    across = (x - centroid[:, 0:1]) * normal[:, 0:1] + (y - centroid[:, 1:2]) * normal[:, 1:2]
    spread = np.sqrt(np.where(valid, across * across, 0.0).sum(axis=1) / np.maximum(n_readings, 1))
    off_line = np.abs(((estimate - centroid) * normal).sum(axis=1))
    return spread, off_line
