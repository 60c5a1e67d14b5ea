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

from drone_rad_env.radiation import MIN_DISTANCE, dose_rate

__all__ = ["SourceEstimate", "estimate_source", "estimate_sources"]

_MIN_STRENGTH, _MAX_STRENGTH = 1e-3, 1e12
_GRID = 6  # cold starts: the best of a GRID x GRID lattice of candidate positions seeds the fit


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
            the source equally likely), a chi-square consistent with counting noise (far above
            it means a wrong local minimum), the estimate not pinned to the search bounds, and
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
    across the line of the measurements, and when no ``initial`` is given a coarse lattice over
    ``bounds``. Starting from several guards against the local minima of eq. 1.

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
    finite = np.isfinite(readings) & np.isfinite(positions[..., 0]) & np.isfinite(positions[..., 1])
    valid = finite if valid is None else (np.asarray(valid, dtype=bool) & finite)
    readings = np.where(valid, readings, 0.0)
    positions = positions * valid[..., None]
    background = np.broadcast_to(np.asarray(background, dtype=np.float64), (n_problems,))
    if obstacles is not None:
        obstacles = np.broadcast_to(np.asarray(obstacles, dtype=np.float64), (n_problems,) + np.shape(obstacles)[-2:])
        if not np.any(obstacles[..., 3] > 0):
            obstacles = None  # no attenuation: eq. 1, and no chord to compute
    n_readings = valid.sum(axis=1)
    bounds = _search_bounds(bounds, positions, valid, n_readings)

    variance = np.maximum(readings, 1.0 / dwell) / dwell + (relative_error * readings) ** 2
    weight_sq = np.where(valid, 1.0 / variance, 0.0)
    net = readings - background[:, None]
    net_counts = np.max(np.where(valid, net, -np.inf), axis=1, initial=-np.inf) * dwell
    signal = net_counts >= 5.0 * np.sqrt(background * dwell) + 5.0
    solvable = (n_readings >= 3) & signal

    problem = _Problem(positions, net, weight_sq, obstacles, min_distance)
    line = _principal_line(positions, valid, n_readings)
    guesses = [_linearised_guess(positions, net, weight_sq, bounds)]
    if initial is not None:
        initial = np.asarray(initial, dtype=np.float64).reshape(n_problems, 2)
        initial = np.where(np.all(np.isfinite(initial), axis=1, keepdims=True), initial, guesses[0])
        guesses.append(_clip_to_bounds(initial, bounds))
    candidates = guesses + [_clip_to_bounds(_mirror(g, *line), bounds) for g in guesses]
    params, cost = _best_candidate(problem, candidates)
    if path_variance is not None:
        # A reading averages the dose along the interval's path but the model places it at the
        # path's mean position; to second order the relative error is about 2 Var / r^2. The
        # distances come from the best starting point (one reweighting), then stay fixed.
        offset = positions - params[:, None, :2]
        distance_sq = np.maximum(np.sum(offset * offset, axis=-1), min_distance * min_distance)
        path_error = 2.0 * np.asarray(path_variance, dtype=np.float64) * valid / distance_sq * readings
        variance = variance + path_error * path_error
        problem = _Problem(positions, net, np.where(valid, 1.0 / variance, 0.0), obstacles, min_distance)
        params, cost = _best_candidate(problem, [params[:, :2]])
    poor = np.flatnonzero(solvable & ~_consistent(cost, n_readings))
    if poor.size:  # no candidate fits: try a coarse lattice over the bounds as well
        sub = problem.subset(poor)
        lattice_params, lattice_cost = _best_candidate(sub, [params[poor, :2]] + _lattice(bounds[poor], 4))
        params[poor], cost[poor] = lattice_params, lattice_cost
    params, cost, iterations, converged, covariance = _levenberg_marquardt(
        problem, params, cost, bounds, solvable, max_iterations
    )

    dof = np.maximum(n_readings - 3, 1)
    scale = np.maximum(1.0, cost / dof)
    position_var = (covariance[:, 0, 0] + covariance[:, 1, 1]) * scale
    position_std = np.sqrt(np.clip(position_var, 0.0, 1e12))
    spread, off_line = _collinearity(positions, valid, n_readings, params[:, :2], *line)
    unambiguous = (spread >= min_spread) | (off_line <= np.maximum(position_std, min_spread))
    consistent = _consistent(cost, n_readings)
    pinned = np.any(np.abs(params[:, :2, None] - bounds.reshape(-1, 2, 2)) <= 1e-6, axis=(1, 2))
    if positions.shape[1]:
        last = positions.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)  # index of the latest valid reading
        to_go = np.linalg.norm(params[:, :2] - positions[np.arange(n_problems), last], axis=1)
    else:
        to_go = np.zeros(n_problems)
    precise = position_std <= np.maximum(max_position_std, max_relative_std * to_go)
    reliable = solvable & converged & (n_readings >= 4) & unambiguous & consistent & ~pinned & precise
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


class _Problem:
    """The weighted least-squares model of a batch: residuals, Jacobians, profiled strength."""

    def __init__(self, positions, net, weight_sq, obstacles, min_distance):
        self.positions, self.net, self.weight_sq = positions, net, weight_sq
        self.weight = np.sqrt(weight_sq)
        self.obstacles = obstacles  # [B, K, 4] or None
        self.min_distance = min_distance

    def subset(self, index: np.ndarray) -> _Problem:
        """The problems ``index`` alone; their arithmetic is unchanged, so are their results."""
        sub = object.__new__(_Problem)
        sub.positions, sub.net = self.positions[index], self.net[index]
        sub.weight_sq, sub.weight = self.weight_sq[index], self.weight[index]
        sub.obstacles = None if self.obstacles is None else self.obstacles[index]
        sub.min_distance = self.min_distance
        return sub

    def shape(self, source: np.ndarray, jacobian: bool = False):
        """Unit-strength model ``g_i = T_i / max(r_i^2, r_min^2)`` ``[B, n]`` (and d/dsource)."""
        obstacles = None if self.obstacles is None else self.obstacles[:, None]  # broadcast over readings
        return dose_rate(
            self.positions, source[:, None, :], 1.0, obstacles,
            min_distance=self.min_distance, return_source_gradient=jacobian,
        )

    def profile(self, source: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The best ``log k`` for a position, in closed form, and the cost it leaves."""
        g = self.shape(source)
        wg = self.weight_sq * g
        numerator = np.sum(wg * self.net, axis=1)
        denominator = np.sum(wg * g, axis=1)
        k = np.clip(numerator / np.where(denominator > 0, denominator, 1.0), _MIN_STRENGTH, _MAX_STRENGTH)
        residual = self.net - k[:, None] * g
        return np.log(k), np.sum(self.weight_sq * residual * residual, axis=1)

    def cost(self, params: np.ndarray) -> np.ndarray:
        residual = self.net - np.exp(params[:, 2:3]) * self.shape(params[:, :2])
        return np.sum(self.weight_sq * residual * residual, axis=1)

    def normal_equations(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Newton ``J^T W J`` ``[B, 3, 3]`` and ``J^T W r`` ``[B, 3]`` in ``(x, y, log k)``."""
        g, dg = self.shape(params[:, :2], jacobian=True)
        k = np.exp(params[:, 2:3])
        residual = self.net - k * g
        # Jacobian of the model k g: columns k dg/dx, k dg/dy, k g (d/dlog k).
        columns = (k * dg[..., 0], k * dg[..., 1], k * g)
        weighted = [self.weight_sq * c for c in columns]
        hessian = np.empty((g.shape[0], 3, 3))
        for i in range(3):
            for j in range(i, 3):
                hessian[:, i, j] = hessian[:, j, i] = np.sum(weighted[i] * columns[j], axis=1)
        gradient = np.stack([np.sum(w * residual, axis=1) for w in weighted], axis=1)
        return hessian, gradient


def _consistent(cost: np.ndarray, n_readings: np.ndarray) -> np.ndarray:
    """Whether a chi-square is plausible for its degrees of freedom; far above: a wrong minimum."""
    dof = np.maximum(n_readings - 3, 1)
    return cost <= dof + 5.0 * np.sqrt(2.0 * dof) + 10.0


def _search_bounds(bounds, positions, valid, n_readings) -> np.ndarray:
    if bounds is not None:
        bounds = np.broadcast_to(np.asarray(bounds, dtype=np.float64), (positions.shape[0], 4))
        if not np.all(np.isfinite(bounds)) or np.any(bounds[:, 1] <= bounds[:, 0]) or np.any(bounds[:, 3] <= bounds[:, 2]):
            raise ValueError(f"bounds must be finite (x_min, x_max, y_min, y_max) with min < max, got {bounds}")
        return bounds
    low = np.min(np.where(valid[..., None], positions, np.inf), axis=1, initial=np.inf)
    high = np.max(np.where(valid[..., None], positions, -np.inf), axis=1, initial=-np.inf)
    empty = n_readings == 0
    low = np.where(empty[:, None], 0.0, low) - 20.0
    high = np.where(empty[:, None], 0.0, high) + 20.0
    return np.stack([low[:, 0], high[:, 0], low[:, 1], high[:, 1]], axis=1)


def _clip_to_bounds(xy: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    return np.clip(xy, bounds[:, 0::2], bounds[:, 1::2])


def _lattice(bounds: np.ndarray, size: int) -> list[np.ndarray]:
    """``size x size`` candidate positions spread evenly over each problem's bounds."""
    fractions = (np.arange(size) + 0.5) / size
    low, span = bounds[:, 0::2], bounds[:, 1::2] - bounds[:, 0::2]
    return [low + span * np.array([a, b]) for a in fractions for b in fractions]


def _linearised_guess(positions, net, weight_sq, bounds) -> np.ndarray:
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
    row_weight /= np.maximum(np.max(row_weight, axis=1, keepdims=True, initial=0.0), 1e-300)
    w = row_weight * row_weight
    x, y = positions[..., 0], positions[..., 1]
    columns = (2.0 * x, 2.0 * y, -np.ones_like(x), np.where(use, 1.0 / safe_net, 0.0))
    target = x * x + y * y
    weighted = [w * c for c in columns]
    normal = np.empty(x.shape[:1] + (4, 4))
    for i in range(4):
        for j in range(i, 4):
            normal[:, i, j] = normal[:, j, i] = np.sum(weighted[i] * columns[j], axis=1)
    rhs = np.stack([np.sum(wc * target, axis=1) for wc in weighted], axis=1)
    scale = np.maximum(np.trace(normal, axis1=1, axis2=2), 1e-300)
    solution = _solve(normal + (1e-9 * scale)[:, None, None] * np.eye(4), rhs)
    total = np.maximum(np.sum(row_weight, axis=1), 1e-300)
    fallback = np.stack([np.sum(row_weight * x, axis=1), np.sum(row_weight * y, axis=1)], axis=1) / total[:, None]
    guess = np.where(np.any(solution != 0.0, axis=1, keepdims=True), solution[:, :2], fallback)
    return _clip_to_bounds(guess, bounds)


def _best_candidate(problem: _Problem, candidates: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Parameters ``(x, y, log k)`` of the candidate position with the lowest profiled cost."""
    best = best_cost = None
    for candidate in candidates:
        log_k, cost = problem.profile(candidate)
        params = np.concatenate([candidate, log_k[:, None]], axis=1)
        if best is None:
            best, best_cost = params, cost
        else:
            better = cost < best_cost
            best = np.where(better[:, None], params, best)
            best_cost = np.where(better, cost, best_cost)
    return best, best_cost


def _levenberg_marquardt(problem, params, cost, bounds, active, max_iterations):
    """Damped Gauss-Newton with Marquardt's diagonal scaling, batched, bounded by projection.

    Written by hand rather than with ``scipy.optimize.least_squares``: that solves one problem
    per call, and the vector environment needs a thousand small fits in one numpy pass. Each
    iteration works on the problems still active only; a problem's arithmetic does not depend on
    which others share its pass.
    """
    n = params.shape[0]
    params, cost = params.copy(), cost.copy()
    damping = np.full(n, 1e-3)
    iterations = np.zeros(n, dtype=np.int64)
    converged = np.zeros(n, dtype=bool)
    low = np.concatenate([bounds[:, 0::2], np.full((n, 1), np.log(_MIN_STRENGTH))], axis=1)
    high = np.concatenate([bounds[:, 1::2], np.full((n, 1), np.log(_MAX_STRENGTH))], axis=1)
    index = np.flatnonzero(active)
    for _ in range(max_iterations):
        if index.size == 0:
            break
        sub = problem.subset(index)
        p, c, lam = params[index], cost[index], damping[index]
        hessian, gradient = sub.normal_equations(p)
        diagonal = np.maximum(np.diagonal(hessian, axis1=1, axis2=2), 1e-12 * (1.0 + np.max(np.abs(hessian), axis=(1, 2)))[:, None])
        step = _solve(hessian + (lam[:, None] * diagonal)[:, :, None] * np.eye(3), gradient)
        # Bounds as an active set: a parameter on its bound whose step points outward is held
        # there, and the step is solved again for the others (projection alone would crawl).
        held = ((p <= low[index]) & (step < 0.0)) | ((p >= high[index]) & (step > 0.0))
        if held.any():
            free = ~held
            mask = free[:, :, None] & free[:, None, :]
            reduced = np.where(mask, hessian, 0.0) + np.where(mask, 0.0, 1.0) * np.eye(3)
            step = _solve(reduced + (lam[:, None] * diagonal * free)[:, :, None] * np.eye(3), gradient * free) * free
            hessian = np.where(mask, hessian, 0.0)
            gradient = gradient * free
        # The Gauss-Newton model's predicted decrease of the cost, 2 g.step - step.H.step. A
        # chi-square decrease of 1e-8 is statistically nothing (noiseless fits are then within
        # ~1e-5 m); testing the prediction stops at the minimum without the rejected steps
        # that rounding would otherwise cause there.
        predicted = 2.0 * np.sum(gradient * step, axis=1) - np.einsum("bi,bij,bj->b", step, hessian, step)
        trial = np.clip(p + step, low[index], high[index])
        trial_cost = sub.cost(trial)
        improved = trial_cost < c
        small_step = np.all(np.abs(trial - p) <= 1e-6 * (1.0 + np.abs(p)), axis=1)
        small_gain = (predicted <= 1e-8 * (1.0 + c)) | (improved & (c - trial_cost <= 1e-8 * (1.0 + c)))
        params[index] = np.where(improved[:, None], trial, p)
        cost[index] = np.where(improved, trial_cost, c)
        damping[index] = np.where(improved, np.maximum(lam / 3.0, 1e-9), lam * 4.0)
        iterations[index] += 1
        done = small_step | small_gain | (cost[index] <= 1e-20)
        converged[index] |= done
        index = index[~done & (damping[index] < 1e8)]
    hessian, _ = problem.normal_equations(params)
    covariance = _inverse(hessian)
    return params, cost, iterations, converged, covariance


def _solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve a batch of small systems; a singular or non-finite one gives a zero step, never NaN."""
    ok = np.all(np.isfinite(matrix), axis=(1, 2)) & np.all(np.isfinite(rhs), axis=1)
    ok &= np.abs(np.linalg.det(np.where(ok[:, None, None], matrix, 1.0))) > 1e-300
    safe = np.where(ok[:, None, None], matrix, np.eye(matrix.shape[-1]))
    solution = np.linalg.solve(safe, np.where(ok[:, None], rhs, 0.0)[..., None])[..., 0]
    return np.where(ok[:, None], solution, 0.0)


def _inverse(matrix: np.ndarray) -> np.ndarray:
    """Batched inverse; a singular matrix gives a huge (not infinite) covariance."""
    eye = np.eye(matrix.shape[-1])
    ok = np.all(np.isfinite(matrix), axis=(1, 2))
    ok &= np.abs(np.linalg.det(np.where(ok[:, None, None], matrix, 1.0))) > 1e-300
    inverse = np.linalg.inv(np.where(ok[:, None, None], matrix, eye))
    return np.where(ok[:, None, None] & np.isfinite(inverse), inverse, 1e12 * eye)


def _principal_line(positions, valid, n_readings):
    """Centroid ``[B, 2]`` and unit direction ``[B, 2]`` of each problem's measurement points."""
    count = np.maximum(n_readings, 1)
    x, y = positions[..., 0], positions[..., 1]  # zero where not valid
    mean_x, mean_y = np.sum(x, axis=1) / count, np.sum(y, axis=1) / count
    sxx = np.sum(x * x, axis=1) / count - mean_x * mean_x
    syy = np.sum(y * y, axis=1) / count - mean_y * mean_y
    sxy = np.sum(x * y, axis=1) / count - mean_x * mean_y
    angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    return np.stack([mean_x, mean_y], axis=1), np.stack([np.cos(angle), np.sin(angle)], axis=1)


def _mirror(point, centroid, direction):
    """``point`` reflected across the line through ``centroid`` along ``direction``."""
    relative = point - centroid
    along = np.sum(relative * direction, axis=1, keepdims=True) * direction
    return centroid + 2.0 * along - relative


def _collinearity(positions, valid, n_readings, estimate, centroid, direction):
    """RMS spread of the points across their principal line, and the estimate's distance from it."""
    normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
    across = (positions[..., 0] - centroid[:, 0:1]) * normal[:, 0:1] + (positions[..., 1] - centroid[:, 1:2]) * normal[:, 1:2]
    spread = np.sqrt(np.sum(np.where(valid, across * across, 0.0), axis=1) / np.maximum(n_readings, 1))
    off_line = np.abs(np.sum((estimate - centroid) * normal, axis=1))
    return spread, off_line
