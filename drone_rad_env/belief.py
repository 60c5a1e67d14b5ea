"""The belief: a Bayesian posterior of the source's position and strength, given every reading.

The model. Reading ``i`` is the count rate of ``n_i`` counts over a dwell ``tau`` taken along a
path whose mean position is ``p_i``; its expectation for a source of strength ``k`` at ``s`` is
``k g_i(s) + b`` with ``g_i(s) = T_i(s) / max(|p_i - s|^2, r_min^2)`` (eq. 1, and eq. 10 with the
transmission ``T_i`` through the known obstacles) and ``b`` the known background. Counting
statistics enter in the Gaussian form of Mighell's chi-square (Mighell 1999, nearly unbiased
down to a few counts): the net rate ``y_i = (n_i + min(n_i, 1)) / tau - b`` with variance
``(n_i + 1) / tau^2``, plus a 1 % calibration error, plus the model error of placing a reading
that averages the dose along its path at the path's mean (``2 Var_i / r^2`` of the signal, from
the path's spread). Noiseless readings (``noise="none"``) keep ``y_i = r_i - b`` and the
Poisson-equivalent variance as weights. Then::

    chi2(s, k) = sum_i w_i(s) (y_i - k g_i(s))^2 = A(s) k^2 - 2 B(s) k + C(s)

is a quadratic in ``k`` whose coefficients are sums over readings: each new reading adds one
term to ``A``, ``B`` and ``C`` of every position.

The prior. Position uniform over the scene's own arena, outside its obstacles (a source is
never inside one); strength log-uniform over ``[k_low, k_high]``, the environment's source
strength range widened by ``strength_margin`` each way.

The posterior is kept on a grid of cells over the arena (30 x 20 cells, 0.5 m in the default
15 m x 10 m arena) holding ``A``, ``B`` and ``C``, updated incrementally (a reading costs
``cells x obstacles``, not ``cells x readings``). The strength is marginalised exactly per
cell: ``int exp(-chi2 / 2) dk / k`` is ``exp(-C / 2) J(beta, t_low, t_high)`` with
``beta = B / sqrt(A)``, ``t = k sqrt(A)`` and ``J`` a one-dimensional integral read from a
table computed once (:func:`log_strength_integral`). The point estimate is the paper's
Levenberg-Marquardt fit of ``(x, y, log k)`` (eq. 1 / eq. 10) started from the posterior's
best regions (and the previous estimate), so Algorithm 1 reads what it always read; where the
posterior is sharper than a cell, the fit's Laplace approximation (its Gauss-Newton covariance
and the integral under it) replaces the cells around it, so that a sharp posterior is neither
lost between cell centres nor blurred to the cell size.

What it reports (:class:`SourceEstimate`): the estimate, the strength, the position covariance
(the posterior's second moments about the estimate), the 90 % credible radius (the smallest
disc about the estimate that holds 90 % of the posterior mass), the position entropy, the mass
of the dominant mode (the posterior within ``mode_separation`` of the estimate), the best
cell of the rest (the second mode) and its mass, and ``reliable``: the credible radius is at
most ``reliable_radius`` (1 m). A mirror ambiguity shows as two modes and a wide radius.

Every problem of a batch is computed independently and identically, which is what lets the
scalar and the vector environment agree bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from drone_rad_env.radiation import MIN_DISTANCE, chord_with_gradient, transmission_at

__all__ = [
    "BeliefSettings",
    "SourceEstimate",
    "estimate_source",
    "estimate_sources",
    "log_strength_integral",
    "strength_tables",
]

MAX_READING = 1.0e15
"""Readings above this [cps] count as this much: far beyond any detector, and it keeps the squares finite."""


@dataclass(frozen=True)
class BeliefSettings:
    """The posterior's grid, prior margin, noise model and report thresholds.

    Args:
        grid: cells ``(across, up)`` spanning each scene's own arena.
        strength_margin: the strength prior is log-uniform over the environment's strength
            range widened by this factor at each end.
        relative_error: fractional calibration uncertainty of a reading, added in quadrature.
        credible_mass: the posterior mass of the credible disc (0.9: the 90 % credible radius).
        reliable_radius: an estimate is reliable when its credible radius is at most this [m].
        mode_separation: posterior mass within this distance [m] of the estimate is its mode's.
        max_iterations: Levenberg-Marquardt iteration limit of the point estimate's refinement.
    """

    grid: tuple[int, int] = (30, 20)
    strength_margin: float = 2.0
    relative_error: float = 0.01
    credible_mass: float = 0.9
    reliable_radius: float = 1.0
    mode_separation: float = 2.0
    max_iterations: int = 30

    def __post_init__(self) -> None:
        try:
            nx, ny = (int(v) for v in self.grid)
        except (TypeError, ValueError):
            raise ValueError(f"BeliefSettings.grid must be two whole numbers (across, up), got {self.grid!r}") from None
        if nx < 4 or ny < 4 or (nx, ny) != tuple(self.grid):
            raise ValueError(f"BeliefSettings.grid must be two whole numbers of at least 4 cells, got {self.grid!r}")
        object.__setattr__(self, "grid", (nx, ny))
        for f in fields(self):
            if f.name == "grid":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(value):
                raise ValueError(f"BeliefSettings.{f.name} must be a finite number, got {value!r}")
        if self.strength_margin < 1.0:
            raise ValueError(f"BeliefSettings.strength_margin must be >= 1, got {self.strength_margin!r}")
        if not 0.0 < self.credible_mass < 1.0:
            raise ValueError(f"BeliefSettings.credible_mass must lie in (0, 1), got {self.credible_mass!r}")
        for name in ("reliable_radius", "mode_separation"):
            if getattr(self, name) <= 0:
                raise ValueError(f"BeliefSettings.{name} must be positive, got {getattr(self, name)!r}")
        if self.relative_error < 0:
            raise ValueError(f"BeliefSettings.relative_error must be non-negative, got {self.relative_error!r}")
        if int(self.max_iterations) != self.max_iterations or self.max_iterations < 1:
            raise ValueError(f"BeliefSettings.max_iterations must be a positive whole number, got {self.max_iterations!r}")

    def prior_strength_range(self, strength_range: tuple[float, float]) -> tuple[float, float]:
        """The strength prior's support for an environment whose sources lie in ``strength_range``."""
        low, high = strength_range
        return low / self.strength_margin, high * self.strength_margin


# The per-problem constants the kernels read, by column of one row per problem.
X_MIN, X_MAX, CEILING, LOG_K_LOW, LOG_K_HIGH, BACKGROUND, DWELL, COUNTING, REL_ERROR, R_MIN = range(10)
N_PARAMS = 10
# The report, by column of one row per problem.
(EST_X, EST_Y, LOG_K, COV_XX, COV_XY, COV_YY, RADIUS, ENTROPY, MODE_MASS, SECOND_X, SECOND_Y, SECOND_MASS,
 RELIABLE, CHI2, ITERATIONS, CONVERGED, N_READINGS) = range(17)
N_REPORT = 17


# -- the strength integral -------------------------------------------------------------------------
# L(beta, t) = int_t^inf exp(-tau^2 / 2 + beta tau) dtau / tau, tabulated on two grids: in
# s = log t below t = e^1.5 (where L grows like -log t) and in t above it (where log L falls
# like -t^2 / 2), so that bilinear interpolation is accurate in both.

_BETA_LOW, _BETA_HIGH, _BETA_STEP = -30.0, 14.0, 0.1
_S_LOW, _S_HIGH, _S_STEP = -12.0, 1.5, 0.025
_T_LOW, _T_HIGH, _T_STEP = math.exp(1.5), 40.0, 0.05
_N_BETA = int(round((_BETA_HIGH - _BETA_LOW) / _BETA_STEP)) + 1
_N_S = int(round((_S_HIGH - _S_LOW) / _S_STEP)) + 1
_N_T = int(math.floor((_T_HIGH - _T_LOW) / _T_STEP)) + 1
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@njit(cache=True)
def _logaddexp(a, b):
    if a == -np.inf:
        return b
    if b == -np.inf:
        return a
    if a > b:
        return a + math.log1p(math.exp(b - a))
    return b + math.log1p(math.exp(a - b))


_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(8)


@njit(cache=True)
def _log_segment(beta, a, b, in_log_t, nodes, weights):
    """``log`` of the integral of ``L``'s integrand over ``[a, b]`` by Gauss-Legendre, in log space.

    In ``t`` the integrand is ``exp(-t^2/2 + beta t) / t``; in ``s = log t`` it is
    ``exp(-e^{2s}/2 + beta e^s)``.
    """
    half, middle = 0.5 * (b - a), 0.5 * (b + a)
    values = np.empty(nodes.shape[0])
    top = -np.inf
    for q in range(nodes.shape[0]):
        x = middle + half * nodes[q]
        if in_log_t:
            t = math.exp(x)
            values[q] = -0.5 * t * t + beta * t
        else:
            values[q] = -0.5 * x * x + beta * x - math.log(x)
        top = max(top, values[q])
    total = 0.0
    for q in range(nodes.shape[0]):
        total += weights[q] * math.exp(values[q] - top)
    return top + math.log(total * half)


@njit(cache=True)
def _build_tables(n_beta, beta_low, beta_step, n_s, s_low, s_step, n_t, t_low, t_step, nodes, weights):
    """``log L`` on the two grids, accumulated downward from ``t = 45`` (where the asymptotic tail
    ``exp(-t^2/2 + beta t) / (t (t - beta))`` starts it) by Gauss-Legendre on every grid interval."""
    lower = np.empty((n_beta, n_s))
    upper = np.empty((n_beta, n_t))
    t_top = 45.0
    for i in range(n_beta):
        beta = beta_low + i * beta_step
        log_l = -0.5 * t_top * t_top + beta * t_top - math.log(t_top * (t_top - beta))
        t_grid_top = t_low + (n_t - 1) * t_step
        pieces = int(math.ceil((t_top - t_grid_top) / t_step))
        for q in range(pieces):  # from t_top down to the grid's top
            b = t_top - q * (t_top - t_grid_top) / pieces
            a = t_top - (q + 1) * (t_top - t_grid_top) / pieces
            log_l = _logaddexp(log_l, _log_segment(beta, a, b, False, nodes, weights))
        upper[i, n_t - 1] = log_l
        for j in range(n_t - 2, -1, -1):
            log_l = _logaddexp(log_l, _log_segment(beta, t_low + j * t_step, t_low + (j + 1) * t_step, False, nodes, weights))
            upper[i, j] = log_l
        # _S_HIGH = log(_T_LOW): the lower grid starts where the upper one ends
        lower[i, n_s - 1] = log_l
        for j in range(n_s - 2, -1, -1):
            log_l = _logaddexp(log_l, _log_segment(beta, s_low + j * s_step, s_low + (j + 1) * s_step, True, nodes, weights))
            lower[i, j] = log_l
    return lower, upper


_TABLES: list[np.ndarray] = []


def strength_tables() -> tuple[np.ndarray, np.ndarray]:
    """The tables of ``log L(beta, t)`` (computed on first use, a few hundredths of a second, then kept)."""
    if not _TABLES:
        # _S_HIGH must be log(_T_LOW) so that the two grids meet
        lower, upper = _build_tables(_N_BETA, _BETA_LOW, _BETA_STEP, _N_S, _S_LOW, _S_STEP, _N_T, _T_LOW, _T_STEP,
                                     _GAUSS_NODES, _GAUSS_WEIGHTS)
        _TABLES.extend([lower, upper])
    return _TABLES[0], _TABLES[1]


@njit(cache=True)
def _bilinear(table, row, col):
    """``table`` at fractional indices (clamped to its extent)."""
    n_row, n_col = table.shape
    row = min(max(row, 0.0), n_row - 1.000001)
    col = min(max(col, 0.0), n_col - 1.000001)
    i, j = int(row), int(col)
    fr, fc = row - i, col - j
    top = table[i, j] + fc * (table[i, j + 1] - table[i, j])
    bottom = table[i + 1, j] + fc * (table[i + 1, j + 1] - table[i + 1, j])
    return top + fr * (bottom - top)


@njit(cache=True)
def _log_normal_tail(z):
    """``log P(Z > z)`` of a standard normal ``Z``, also far in the tail."""
    if z < 5.0:
        return math.log(0.5 * math.erfc(z / math.sqrt(2.0)))
    return -0.5 * z * z - math.log(z) - _LOG_SQRT_2PI + math.log1p(-1.0 / (z * z))


@njit(cache=True)
def _log_tail(beta, t, lower, upper):
    """``log L(beta, t)``, ``L = int_t^inf exp(-tau^2 / 2 + beta tau) dtau / tau``."""
    if beta > _BETA_HIGH:
        # A strong signal: L = exp(beta^2/2) int_{t - beta}^inf phi(z) / (beta + z) dz sqrt(2 pi), the
        # normal mass above t - beta times the mean of 1/tau under it (second order in its spread).
        a = t - beta
        log_mass = _log_normal_tail(a)
        mills = math.exp(-0.5 * a * a - _LOG_SQRT_2PI - log_mass)  # phi(a) / P(Z > a)
        mean = beta + mills
        variance = max(1.0 + a * mills - mills * mills, 0.0)
        return 0.5 * beta * beta + _LOG_SQRT_2PI + log_mass - math.log(mean) + math.log1p(variance / (mean * mean))
    b = max(beta, _BETA_LOW)
    row = (b - _BETA_LOW) / _BETA_STEP
    if t < _T_LOW:
        s = math.log(t)
        if s < _S_LOW:  # the integrand is 1 down there: L grows by the extra span of log t
            return math.log(math.exp(_bilinear(lower, row, 0.0)) + (_S_LOW - s))
        return _bilinear(lower, row, (s - _S_LOW) / _S_STEP)
    if t <= _T_HIGH:
        return _bilinear(upper, row, (t - _T_LOW) / _T_STEP)
    return -0.5 * t * t + b * t - math.log(t * (t - b))


@njit(cache=True)
def log_strength_integral(a, b, log_k_low, log_k_high, lower, upper):
    """``log int_{k_low}^{k_high} exp(-(a k^2 - 2 b k) / 2) dk / k``: the strength marginal of one cell.

    ``a`` and ``b`` are the cell's sums ``A`` and ``B``; ``C`` enters as ``exp(-C / 2)`` outside.
    """
    log_span = log_k_high - log_k_low
    if not a > 1e-300:
        return math.log(log_span)  # nothing learnt about the strength here: the prior's whole mass
    root = math.sqrt(a)
    beta = b / root
    t_low = math.exp(log_k_low) * root
    t_high = math.exp(log_k_high) * root
    first = _log_tail(beta, t_low, lower, upper)
    if t_high > max(beta, 0.0) + 9.0:
        return first  # the integrand beyond k_high is below e^-40 of its peak
    second = _log_tail(beta, t_high, lower, upper)
    if second >= first:
        return math.log(max(log_span, 1e-300)) - 0.5 * (t_low * t_low) + beta * t_low  # the range is a sliver
    return first + math.log1p(-math.exp(second - first))


# -- the noise model ------------------------------------------------------------------------------


@njit(cache=True)
def reading_terms(reading, params):
    """The net rate ``y`` [cps] and counting-plus-calibration variance of one reading (module docstring)."""
    reading = min(reading, MAX_READING)
    dwell = params[DWELL]
    counts = reading * dwell
    if params[COUNTING] > 0.5:
        net = (counts + min(counts, 1.0)) / dwell - params[BACKGROUND]
        variance = (counts + 1.0) / (dwell * dwell)
    else:
        net = reading - params[BACKGROUND]
        variance = max(counts, 1.0) / (dwell * dwell)
    relative = params[REL_ERROR] * reading
    return net, variance + relative * relative


PATH_VARIANCE, PATH_START_X, PATH_START_Y, PATH_END_X, PATH_END_Y = range(5)
"""Columns of a reading's path row: the variance [m^2] of its points about their mean, the
positions where its interval began and ended."""
PATH_WIDTH = 5
_INV_SQRT12 = 1.0 / math.sqrt(12.0)


@njit(cache=True)
def _transmission_along(px, py, cx, cy, obstacles):
    """``exp(-sum_j mu_j d_j)`` of the segment ``p -> c``, the segment's geometry shared by every obstacle."""
    dx, dy = cx - px, cy - py
    length = math.sqrt(dx * dx + dy * dy)
    if length <= 0.0:
        return 1.0
    inv = 1.0 / length
    ux, uy = dx * inv, dy * inv
    optical = 0.0
    for j in range(obstacles.shape[0]):
        mu, r = obstacles[j, 3], obstacles[j, 2]
        if mu <= 0.0 or r <= 0.0:
            continue
        ox, oy = obstacles[j, 0] - px, obstacles[j, 1] - py
        along = ox * ux + oy * uy
        half_sq = r * r - (ox * ox + oy * oy - along * along)
        if half_sq <= 0.0:
            continue
        half = math.sqrt(half_sq)
        d = min(along + half, length) - max(along - half, 0.0)
        if d > 0.0:
            optical += mu * d
    return math.exp(-optical) if optical > 0.0 else 1.0


@njit(cache=True)
def path_transmission(path, px, py, cx, cy, obstacles):
    """The transmission to ``(cx, cy)`` averaged along a reading's path, and its uncertainty.

    The reading integrates the dose along its interval's path, which the model knows by its
    mean ``(px, py)`` and its two ends (``path``): the transmission is averaged over the three
    (weights 1/4, 1/2, 1/4, the ends standing for the halves of the path), and a line of sight
    that crosses a shadow's edge somewhere along the way leaves the true average anywhere
    between the three values: its standard deviation, ``(max - min) / sqrt(12)``, is the
    model's error. Returns ``(mean, error)``.
    """
    t_mid = _transmission_along(px, py, cx, cy, obstacles)
    t_start = _transmission_along(path[PATH_START_X], path[PATH_START_Y], cx, cy, obstacles)
    t_end = _transmission_along(path[PATH_END_X], path[PATH_END_Y], cx, cy, obstacles)
    mean = 0.25 * (t_start + t_end) + 0.5 * t_mid
    spread = max(t_start, t_mid, t_end) - min(t_start, t_mid, t_end)
    return mean, spread * _INV_SQRT12


@njit(cache=True)
def _weight(variance, net, relative_model_error):
    """``1 / sigma^2`` of a reading: its counting-plus-calibration variance and the model's relative error of the signal."""
    model = relative_model_error * max(net, 0.0)
    return 1.0 / (variance + model * model)


@njit(cache=True)
def _path_error_sq(path_variance, distance_sq, transmission, transmission_error):
    """The squared relative model error of a reading placed at its path's mean: ``2 Var / r^2``
    of the inverse-square law (second order in the path's spread) and the transmission's."""
    spread = 2.0 * path_variance / distance_sq
    relative = transmission_error / transmission if transmission > 1e-300 else 0.0
    return spread * spread + relative * relative


# -- the grid ---------------------------------------------------------------------------------------


@njit(cache=True)
def clear_cells(cells, prior, params, obstacles):
    """Empty sums ``cells`` ``[3, NY, NX]`` and the prior mask ``prior`` ``[NY, NX]`` of one problem.

    A cell is allowed when its centre lies outside every obstacle (a source is never inside one).
    """
    ny, nx = prior.shape
    hx = (params[X_MAX] - params[X_MIN]) / nx
    hy = params[CEILING] / ny
    for iy in range(ny):
        cy = (iy + 0.5) * hy
        for ix in range(nx):
            cx = params[X_MIN] + (ix + 0.5) * hx
            allowed = True
            for j in range(obstacles.shape[0]):
                r = obstacles[j, 2]
                if r > 0.0:
                    dx, dy = cx - obstacles[j, 0], cy - obstacles[j, 1]
                    if dx * dx + dy * dy < r * r:
                        allowed = False
            prior[iy, ix] = allowed
            cells[0, iy, ix] = 0.0
            cells[1, iy, ix] = 0.0
            cells[2, iy, ix] = 0.0


@njit(cache=True)
def add_reading(cells, params, obstacles, attenuating, px, py, reading, path):
    """Add one reading at ``(px, py)`` (with its ``path`` row) to every cell's sums ``A``, ``B``, ``C``.

    Cells that the prior excludes are updated too (it costs less than testing them); the
    summary ignores them.
    """
    ny, nx = cells.shape[1], cells.shape[2]
    hx = (params[X_MAX] - params[X_MIN]) / nx
    hy = params[CEILING] / ny
    x0 = params[X_MIN] + 0.5 * hx
    net, variance = reading_terms(reading, params)
    signal_sq = max(net, 0.0) ** 2
    floor = params[R_MIN] * params[R_MIN]
    spread = 2.0 * path[PATH_VARIANCE]
    net_sq = net * net
    a_cells, b_cells, c_cells = cells[0], cells[1], cells[2]
    for iy in range(ny):
        cy = (iy + 0.5) * hy
        dy_sq = (cy - py) * (cy - py)
        if not attenuating:  # branch-free, so that the loop vectorises
            for ix in range(nx):
                dx = x0 + ix * hx - px
                inverse = 1.0 / max(dx * dx + dy_sq, floor)
                relative = spread * inverse
                w = 1.0 / (variance + relative * relative * signal_sq)
                wg = w * inverse
                a_cells[iy, ix] += wg * inverse
                b_cells[iy, ix] += wg * net
                c_cells[iy, ix] += w * net_sq
        else:
            for ix in range(nx):
                cx = x0 + ix * hx
                dx = cx - px
                distance_sq = max(dx * dx + dy_sq, floor)
                transmission, error = path_transmission(path, px, py, cx, cy, obstacles)
                g = transmission / distance_sq
                w = _weight(variance, net, math.sqrt(_path_error_sq(path[PATH_VARIANCE], distance_sq, transmission, error)))
                a_cells[iy, ix] += w * g * g
                b_cells[iy, ix] += w * g * net
                c_cells[iy, ix] += w * net_sq


# -- the point estimate ---------------------------------------------------------------------------


@njit(cache=True)
def _transmission_gradient(px, py, x, y, obstacles):
    """``(T, dT/dx, dT/dy)`` of the segment from a point to the source ``(x, y)``."""
    optical, ox, oy = 0.0, 0.0, 0.0
    for j in range(obstacles.shape[0]):
        mu = obstacles[j, 3]
        if mu > 0.0:
            d, cgx, cgy = chord_with_gradient(px, py, x, y, obstacles[j, 0], obstacles[j, 1], obstacles[j, 2])
            optical += mu * d
            ox += mu * cgx
            oy += mu * cgy
    t = math.exp(-optical)
    return t, -t * ox, -t * oy


@njit(cache=True)
def _fit_terms(x, y, log_k, positions, readings, paths, count, params, obstacles, attenuating, weights,
               want_normal, normal):
    """The weighted sum of squares at ``(x, y, log k)`` and, with ``want_normal``, the normal
    equations ``[J^T W J | J^T W r]`` ``[3, 4]`` of the Gauss-Newton step; ``weights`` fixed."""
    k = math.exp(log_k)
    floor = params[R_MIN] * params[R_MIN]
    chi2 = 0.0
    if want_normal:
        normal[:, :] = 0.0
    for i in range(count):
        px, py = positions[i, 0], positions[i, 1]
        net, _ = reading_terms(readings[i], params)
        dx, dy = x - px, y - py
        distance_sq = dx * dx + dy * dy
        inside = distance_sq < floor
        g = 1.0 / max(distance_sq, floor)
        gx = 0.0 if inside else -2.0 * g * g * dx  # d(1/r^2)/dx
        gy = 0.0 if inside else -2.0 * g * g * dy
        if attenuating:
            path = paths[i]
            t_mid, tx_mid, ty_mid = _transmission_gradient(px, py, x, y, obstacles)
            t_start, tx_start, ty_start = _transmission_gradient(path[PATH_START_X], path[PATH_START_Y], x, y, obstacles)
            t_end, tx_end, ty_end = _transmission_gradient(path[PATH_END_X], path[PATH_END_Y], x, y, obstacles)
            trans = 0.25 * (t_start + t_end) + 0.5 * t_mid
            tx = 0.25 * (tx_start + tx_end) + 0.5 * tx_mid
            ty = 0.25 * (ty_start + ty_end) + 0.5 * ty_mid
            gx = trans * gx + g * tx
            gy = trans * gy + g * ty
            g *= trans
        model = k * g
        residual = net - model
        w = weights[i]
        chi2 += w * residual * residual
        if want_normal:
            jx, jy, jk = k * gx, k * gy, model  # d model / d(x, y, log k)
            normal[0, 0] += w * jx * jx
            normal[0, 1] += w * jx * jy
            normal[0, 2] += w * jx * jk
            normal[1, 1] += w * jy * jy
            normal[1, 2] += w * jy * jk
            normal[2, 2] += w * jk * jk
            normal[0, 3] += w * jx * residual
            normal[1, 3] += w * jy * residual
            normal[2, 3] += w * jk * residual
    if want_normal:
        normal[1, 0] = normal[0, 1]
        normal[2, 0] = normal[0, 2]
        normal[2, 1] = normal[1, 2]
    return chi2


@njit(cache=True)
def _fit_weights(x, y, positions, readings, paths, count, params, obstacles, attenuating, weights):
    """The readings' weights ``1 / sigma^2`` for a source near ``(x, y)`` (the model error's geometry from there)."""
    floor = params[R_MIN] * params[R_MIN]
    for i in range(count):
        net, variance = reading_terms(readings[i], params)
        px, py = positions[i, 0], positions[i, 1]
        distance_sq = max((x - px) ** 2 + (y - py) ** 2, floor)
        transmission, error = 1.0, 0.0
        if attenuating:
            transmission, error = path_transmission(paths[i], px, py, x, y, obstacles)
        weights[i] = _weight(variance, net, math.sqrt(_path_error_sq(paths[i, PATH_VARIANCE], distance_sq, transmission,
                                                                       error)))


@njit(cache=True)
def _solve3(m, out):
    """Solve the 3x3 system ``m[:, :3] x = m[:, 3]`` by the adjugate; False (and zeros) when singular."""
    a, b, c = m[0, 0], m[0, 1], m[0, 2]
    d, e, f = m[1, 0], m[1, 1], m[1, 2]
    g, h, i = m[2, 0], m[2, 1], m[2, 2]
    co0, co1, co2 = e * i - f * h, -(d * i - f * g), d * h - e * g
    det = a * co0 + b * co1 + c * co2
    if not (abs(det) > 1e-300 and math.isfinite(det)):
        out[0] = out[1] = out[2] = 0.0
        return False
    r0, r1, r2 = m[0, 3], m[1, 3], m[2, 3]
    out[0] = (co0 * r0 + (-(b * i - c * h)) * r1 + (b * f - c * e) * r2) / det
    out[1] = (co1 * r0 + (a * i - c * g) * r1 + (-(a * f - c * d)) * r2) / det
    out[2] = (co2 * r0 + (-(a * h - b * g)) * r1 + (a * e - b * d) * r2) / det
    return math.isfinite(out[0]) and math.isfinite(out[1]) and math.isfinite(out[2])


@njit(cache=True)
def _inverse3(m, out):
    """The inverse of the symmetric 3x3 block ``m[:, :3]`` into ``out``; False when singular."""
    a, b, c = m[0, 0], m[0, 1], m[0, 2]
    e, f, i = m[1, 1], m[1, 2], m[2, 2]
    co00, co01, co02 = e * i - f * f, c * f - b * i, b * f - c * e
    det = a * co00 + b * co01 + c * co02
    if not (abs(det) > 1e-300 and math.isfinite(det)):
        return False
    out[0, 0], out[0, 1], out[0, 2] = co00 / det, co01 / det, co02 / det
    out[1, 1], out[1, 2] = (a * i - c * c) / det, (b * c - a * f) / det
    out[2, 2] = (a * e - b * b) / det
    out[1, 0], out[2, 0], out[2, 1] = out[0, 1], out[0, 2], out[1, 2]
    for r in range(3):
        for q in range(3):
            if not math.isfinite(out[r, q]):
                return False
    return True


@njit(cache=True)
def _solve_small(matrix, rhs):
    """Solve a small dense system in place by Gaussian elimination with partial pivoting;
    False when it is singular (then ``rhs`` is meaningless)."""
    n = rhs.shape[0]
    for col in range(n):
        pivot = col
        for row in range(col + 1, n):
            if abs(matrix[row, col]) > abs(matrix[pivot, col]):
                pivot = row
        if not abs(matrix[pivot, col]) > 1e-300:
            return False
        if pivot != col:
            for q in range(n):
                matrix[col, q], matrix[pivot, q] = matrix[pivot, q], matrix[col, q]
            rhs[col], rhs[pivot] = rhs[pivot], rhs[col]
        for row in range(col + 1, n):
            factor = matrix[row, col] / matrix[col, col]
            for q in range(col, n):
                matrix[row, q] -= factor * matrix[col, q]
            rhs[row] -= factor * rhs[col]
    for col in range(n - 1, -1, -1):
        total = rhs[col]
        for q in range(col + 1, n):
            total -= matrix[col, q] * rhs[q]
        rhs[col] = total / matrix[col, col]
    for col in range(n):
        if not math.isfinite(rhs[col]):
            return False
    return True


@njit(cache=True)
def linearised_guess(positions, readings, count, params, out):
    """The closed-form source of the inverse-square law made linear; False when there is none.

    ``|p_i - s|^2 = k / y_i`` is linear in ``(s_x, s_y, |s|^2, k)`` once written as
    ``2 p_i . s - |s|^2 + k / y_i = |p_i|^2``: a weighted linear least-squares problem, exact
    for noiseless readings without attenuation and a start in the right basin otherwise, where
    a grid of cell centres can be too coarse for a sharp posterior. Rows are weighted by
    ``y_i^2 / sigma_i`` (the propagated noise of ``1 / y_i``); readings at or below background
    are left out. ``out`` ``[3]`` receives ``(x, y, log k)``.
    """
    normal = np.zeros((4, 4))
    rhs = np.zeros(4)
    row = np.empty(4)
    top = 0.0
    for i in range(count):
        net, variance = reading_terms(readings[i], params)
        if net > 0.0:
            top = max(top, net * net / math.sqrt(variance))
    if not top > 0.0:
        return False
    used = 0
    for i in range(count):
        net, variance = reading_terms(readings[i], params)
        if net <= 0.0:
            continue
        weight = net * net / math.sqrt(variance) / top
        w = weight * weight
        px, py = positions[i, 0], positions[i, 1]
        row[0], row[1], row[2], row[3] = 2.0 * px, 2.0 * py, -1.0, 1.0 / net
        target = px * px + py * py
        for r in range(4):
            rhs[r] += w * row[r] * target
            for q in range(4):
                normal[r, q] += w * row[r] * row[q]
        used += 1
    if used < 4:
        return False
    scale = normal[0, 0] + normal[1, 1] + normal[2, 2] + normal[3, 3]
    for r in range(4):
        normal[r, r] += 1e-12 * scale
    if not _solve_small(normal, rhs) or not rhs[3] > 0.0:
        return False
    out[0] = min(max(rhs[0], params[X_MIN]), params[X_MAX])
    out[1] = min(max(rhs[1], 0.0), params[CEILING])
    out[2] = min(max(math.log(rhs[3]), params[LOG_K_LOW]), params[LOG_K_HIGH])
    return True


@njit(cache=True)
def _refine(x, y, log_k, positions, readings, paths, count, params, obstacles, attenuating, max_iterations,
            weights, result):
    """Levenberg-Marquardt on ``(x, y, log k)`` from a start, within the arena and the strength prior.

    ``result`` ``[6]`` receives ``(x, y, log k, chi2, iterations, converged)``; returns the
    normal matrix at the result ``[3, 4]`` (its left block ``J^T W J`` gives the covariance).
    Marquardt's diagonal scaling; a parameter on its bound whose step points outward is held
    there and the step is solved for the others (projection alone would crawl along the bound).
    """
    low = np.array([params[X_MIN], 0.0, params[LOG_K_LOW]])
    high = np.array([params[X_MAX], params[CEILING], params[LOG_K_HIGH]])
    p = np.array([min(max(x, low[0]), high[0]), min(max(y, low[1]), high[1]), min(max(log_k, low[2]), high[2])])
    _fit_weights(p[0], p[1], positions, readings, paths, count, params, obstacles, attenuating, weights)
    normal = np.empty((3, 4))
    trial_normal = np.empty((3, 4))
    system = np.empty((3, 4))
    step = np.empty(3)
    trial = np.empty(3)
    chi2 = _fit_terms(p[0], p[1], p[2], positions, readings, paths, count, params, obstacles, attenuating,
                      weights, True, normal)
    lam = 1e-3
    iterations = 0
    converged = False
    for _ in range(max_iterations):
        iterations += 1
        floor = 1e-12 * (1.0 + max(abs(normal[0, 0]), abs(normal[1, 1]), abs(normal[2, 2])))
        for r in range(3):
            for q in range(4):
                system[r, q] = normal[r, q]
            system[r, r] += lam * max(normal[r, r], floor)
        ok = _solve3(system, step)
        for r in range(3):  # hold a parameter at its bound when the step points out of the box
            if (p[r] <= low[r] and step[r] < 0.0) or (p[r] >= high[r] and step[r] > 0.0):
                for q in range(4):
                    system[r, q] = 0.0
                    system[q if q < 3 else r, r] = 0.0
                system[r, r] = 1.0
                ok = _solve3(system, step)
        if not ok:
            lam *= 10.0
            if lam > 1e10:
                break
            continue
        predicted = 0.0
        for r in range(3):
            predicted += step[r] * (2.0 * normal[r, 3] - (normal[r, 0] * step[0] + normal[r, 1] * step[1] + normal[r, 2] * step[2]))
        small = True
        for r in range(3):
            trial[r] = min(max(p[r] + step[r], low[r]), high[r])
            if abs(trial[r] - p[r]) > 1e-7 * (1.0 + abs(p[r])):
                small = False
        trial_chi2 = _fit_terms(trial[0], trial[1], trial[2], positions, readings, paths, count, params,
                                obstacles, attenuating, weights, True, trial_normal)
        # a chi-square change below 1e-3 moves a noisy fit by a thousandth of its uncertainty;
        # noiseless readings are fitted to the last digits
        tolerance = 1e-3 if params[COUNTING] > 0.5 else 1e-12 + 1e-10 * chi2
        if trial_chi2 < chi2:
            gain = chi2 - trial_chi2
            for r in range(3):
                p[r] = trial[r]
                for q in range(4):
                    normal[r, q] = trial_normal[r, q]
            chi2 = trial_chi2
            lam = max(lam / 3.0, 1e-9)
            if gain <= tolerance:
                converged = True
                break
        else:
            lam *= 4.0
        if (small and lam < 1.0) or predicted <= tolerance or chi2 <= 1e-20:
            converged = True
            break
        if lam > 1e10:
            break
    result[0], result[1], result[2], result[3] = p[0], p[1], p[2], chi2
    result[4], result[5] = iterations, 1.0 if converged else 0.0
    return normal


# -- the summary ------------------------------------------------------------------------------------


@njit(cache=True)
def _gaussian_disc_mass(radius, l1, l2):
    """``P(|X| <= radius)`` for a centred 2-D normal with covariance eigenvalues ``l1``, ``l2``.

    In polar coordinates the radial integral is closed: ``P = 1/(2 pi sqrt(l1 l2)) int
    s(phi) (1 - exp(-radius^2 / (2 s(phi)))) dphi`` with ``1 / s = cos^2/l1 + sin^2/l2`` and
    ``int s dphi = 2 pi sqrt(l1 l2)``; the angle is integrated by the midpoint rule over a
    quadrant (the integrand's symmetry).
    """
    if radius <= 0.0:
        return 0.0
    inside = whole = 0.0
    n = 16
    for q in range(n):
        phi = (q + 0.5) * (0.5 * math.pi / n)
        c, s = math.cos(phi), math.sin(phi)
        spread = 1.0 / (c * c / l1 + s * s / l2)
        inside += spread * (1.0 - math.exp(-0.5 * radius * radius / spread))
        whole += spread
    return inside / whole  # the same rule for the whole plane, so that the mass tends to exactly 1


@njit(cache=True, fastmath=True)
def _profile_chi_square(cells, prior, k_low, k_high, q_cells):
    """Each cell's chi-square at its best strength in ``[k_low, k_high]`` into ``q_cells`` (1e300
    outside the prior); returns the smallest. (``fastmath``: this branch-free loop over finite
    sums vectorises.)"""
    ny, nx = prior.shape
    best = 1e300
    for iy in range(ny):
        for ix in range(nx):
            a, b, c = cells[0, iy, ix], cells[1, iy, ix], cells[2, iy, ix]
            k = min(max(b / max(a, 1e-300), k_low), k_high)
            q = a * k * k - 2.0 * b * k + c
            q = q if prior[iy, ix] else 1e300
            q_cells[iy, ix] = q
            best = min(best, q)
    return best


@njit(cache=True)
def _keep_if_local_minimum(q_cells, iy, ix, top, top_cell):
    """Insert cell ``(iy, ix)`` into the sorted list of the lowest local minima of ``q_cells``
    (``top`` values, ``top_cell`` flat indices) when no neighbour is lower and it ranks."""
    q = q_cells[iy, ix]
    n_top = top.shape[0]
    if not q < top[n_top - 1]:
        return
    ny, nx = q_cells.shape
    for oy in range(max(iy - 1, 0), min(iy + 2, ny)):
        for ox in range(max(ix - 1, 0), min(ix + 2, nx)):
            if q_cells[oy, ox] < q:
                return
    slot = n_top - 1
    while slot > 0 and q < top[slot - 1]:
        top[slot], top_cell[slot] = top[slot - 1], top_cell[slot - 1]
        slot -= 1
    top[slot], top_cell[slot] = q, iy * nx + ix


@njit(cache=True)
def _explains(chi2, count, params):
    """Whether a fit's chi-square is what the readings' noise leaves (exactly zero for noiseless readings)."""
    dof = max(count - 3, 1)
    if params[COUNTING] > 0.5:
        return chi2 <= dof + 4.0 * math.sqrt(2.0 * dof) + 10.0
    return chi2 <= 1e-6


@njit(cache=True)
def _fit_from(x, y, log_k, positions, readings, paths, count, params, obstacles, attenuating, max_iterations, weights,
              fit, best_fit, best_normal):
    """Refine from one start into ``fit`` and keep it in ``best_fit`` / ``best_normal`` when it fits
    better (``best_fit[4]`` counts the iterations of every refinement)."""
    normal = _refine(x, y, log_k, positions, readings, paths, count, params, obstacles, attenuating, max_iterations,
                     weights, fit)
    total = best_fit[4] + fit[4]
    if fit[3] < best_fit[3]:
        for r in range(6):
            best_fit[r] = fit[r]
        best_normal[:, :] = normal
    best_fit[4] = total


@njit(cache=True)
def _fit_cell(iy, ix, hx, hy, k_low, k_high, a_cells, b_cells, ends, n_done, positions, readings, paths, count, params,
              obstacles, attenuating, max_iterations, weights, fit, best_fit, best_normal):
    """Refine from a grid cell's centre and its best strength, unless a finished fit ended near it
    (its basin is that fit's); returns the number of finished fits."""
    cx, cy = params[X_MIN] + (ix + 0.5) * hx, (iy + 0.5) * hy
    for d in range(n_done):
        if (ends[d, 0] - cx) ** 2 + (ends[d, 1] - cy) ** 2 < 0.5 * 0.5:
            return n_done
    a, b = a_cells[iy, ix], b_cells[iy, ix]
    k = min(max(b / a, k_low), k_high) if a > 1e-300 and b > 0.0 else math.sqrt(k_low * k_high)
    _fit_from(cx, cy, math.log(k), positions, readings, paths, count, params, obstacles, attenuating, max_iterations,
              weights, fit, best_fit, best_normal)
    if n_done < ends.shape[0]:
        ends[n_done, 0], ends[n_done, 1] = fit[0], fit[1]
        n_done += 1
    return n_done


@njit(cache=True)
def summarize(cells, prior, params, obstacles, attenuating, positions, readings, paths, count, previous,
              settings, lower, upper, log_mass, report):
    """The posterior's report of one problem (the columns of ``report``) from its cells and readings.

    ``previous`` ``[3]`` is the last estimate ``(x, y, log k)`` (NaN for none), a warm start of
    the refinement; ``settings`` is ``[credible_mass, reliable_radius, mode_separation,
    max_iterations]``; ``log_mass`` ``[NY, NX]`` receives the normalised log posterior mass of
    each cell (``-inf`` where there is none), for policies that read the whole posterior.
    """
    ny, nx = prior.shape
    hx = (params[X_MAX] - params[X_MIN]) / nx
    hy = params[CEILING] / ny
    log_area = math.log(hx * hy)
    a_cells, b_cells, c_cells = cells[0], cells[1], cells[2]
    k_low, k_high = math.exp(params[LOG_K_LOW]), math.exp(params[LOG_K_HIGH])
    # 1. each cell's chi-square minimised over the strength (a lower bound of what the cell can
    # explain), to skip the cells out of the running and to find the basins of the fit
    q_cells = np.empty((ny, nx))
    best_q = _profile_chi_square(cells, prior, k_low, k_high, q_cells)
    # 2. the log posterior of the cells in the running, up to a constant, and the lowest local
    # minima of the chi-square among them: the starts of the refinement
    active = np.empty(ny * nx, dtype=np.int64)
    n_active = 0
    n_top = 6
    top = np.full(n_top, np.inf)
    top_cell = np.full(n_top, -1)
    peak = -np.inf
    cut = best_q + 60.0
    for iy in range(ny):
        for ix in range(nx):
            q = q_cells[iy, ix]
            if q > cut:
                log_mass[iy, ix] = -np.inf
                continue
            value = -0.5 * c_cells[iy, ix] + log_strength_integral(a_cells[iy, ix], b_cells[iy, ix], params[LOG_K_LOW],
                                                                   params[LOG_K_HIGH], lower, upper)
            log_mass[iy, ix] = value
            peak = max(peak, value)
            active[n_active] = iy * nx + ix
            n_active += 1
            _keep_if_local_minimum(q_cells, iy, ix, top, top_cell)
    n_readings = count
    report[N_READINGS] = n_readings
    if peak == -np.inf:  # no allowed cell at all (an arena full of obstacles)
        report[EST_X] = 0.5 * (params[X_MIN] + params[X_MAX])
        report[EST_Y] = 0.5 * params[CEILING]
        report[LOG_K] = 0.5 * (params[LOG_K_LOW] + params[LOG_K_HIGH])
        span = max(params[X_MAX] - params[X_MIN], params[CEILING])
        report[COV_XX] = report[COV_YY] = span * span
        report[COV_XY] = 0.0
        report[RADIUS] = span
        report[ENTROPY] = math.log(span * span)
        report[MODE_MASS] = 0.0
        report[SECOND_X] = report[SECOND_Y] = report[SECOND_MASS] = 0.0
        report[RELIABLE] = 0.0
        report[CHI2] = 0.0
        report[ITERATIONS] = 0.0
        report[CONVERGED] = 0.0
        return
    # 3. the point estimate: Levenberg-Marquardt from the previous estimate, the grid's basins
    # that carry posterior weight and the closed-form guess; when the best fit does not explain
    # the readings (a sharp posterior can put a wrong basin's cell centre above every centre of
    # the right one), from the other basins and a ring of starts about the fit too
    weights = np.empty(max(count, 1))
    fit = np.empty(6)
    best_fit = np.empty(6)
    best_fit[3] = np.inf
    best_fit[4] = 0.0
    best_normal = np.zeros((3, 4))
    ends = np.empty((40, 2))
    n_done = 0
    fitted = count >= 3  # three parameters
    if fitted:
        if math.isfinite(previous[0]) and math.isfinite(previous[1]) and math.isfinite(previous[2]):
            _fit_from(previous[0], previous[1], previous[2], positions, readings, paths, count, params,
                                    obstacles, attenuating, settings[3], weights, fit, best_fit, best_normal)
            ends[n_done, 0], ends[n_done, 1] = fit[0], fit[1]
            n_done += 1
        for rank in range(n_top):
            cell = top_cell[rank]
            if cell < 0:
                continue
            iy, ix = cell // nx, cell % nx
            if rank >= 3 or log_mass[iy, ix] < peak - 12.0:
                continue  # the round below, if the fit needs it
            n_done = _fit_cell(iy, ix, hx, hy, k_low, k_high, a_cells, b_cells, ends, n_done, positions, readings, paths,
                               count, params, obstacles, attenuating, settings[3], weights, fit, best_fit, best_normal)
        explained = _explains(best_fit[3], count, params)
        guess = np.empty(3)
        if (n_done == 0 or not explained or not math.isfinite(previous[0])) and count >= 4 \
                and linearised_guess(positions, readings, count, params, guess):
            _fit_from(guess[0], guess[1], guess[2], positions, readings, paths, count, params, obstacles,
                                    attenuating, settings[3], weights, fit, best_fit, best_normal)
            ends[n_done, 0], ends[n_done, 1] = fit[0], fit[1]
            n_done += 1
            explained = _explains(best_fit[3], count, params)
        if not explained:
            # a sharp posterior can rank a cell centre in a wrong basin far above every centre of
            # the right one (out of the running), but the right basin still holds a local minimum
            top[:] = np.inf
            top_cell[:] = -1
            for iy in range(ny):
                for ix in range(nx):
                    _keep_if_local_minimum(q_cells, iy, ix, top, top_cell)
            for rank in range(n_top):
                cell = top_cell[rank]
                if cell >= 0:
                    n_done = _fit_cell(cell // nx, cell % nx, hx, hy, k_low, k_high, a_cells, b_cells, ends, n_done,
                                       positions, readings, paths, count, params, obstacles, attenuating, settings[3],
                                       weights, fit, best_fit, best_normal)
            centre_x, centre_y, centre_k = best_fit[0], best_fit[1], best_fit[2]
            for ring in range(3):
                radius = (0.1, 0.25, 0.5)[ring]
                for direction in range(8):
                    angle = (direction + 0.5 * ring) * (0.25 * math.pi)
                    _fit_from(centre_x + radius * math.cos(angle), centre_y + radius * math.sin(angle),
                                            centre_k, positions, readings, paths, count, params, obstacles, attenuating,
                                            settings[3], weights, fit, best_fit, best_normal)
    if not (fitted and math.isfinite(best_fit[3])):
        # too few readings to fit three parameters: the posterior mean stands for the estimate
        mean_x = mean_y = weight_sum = 0.0
        for c in range(n_active):
            iy, ix = active[c] // nx, active[c] % nx
            m = math.exp(log_mass[iy, ix] - peak)
            mean_x += m * (params[X_MIN] + (ix + 0.5) * hx)
            mean_y += m * (iy + 0.5) * hy
            weight_sum += m
        best_fit[0], best_fit[1] = mean_x / weight_sum, mean_y / weight_sum
        best_fit[2], best_fit[3], best_fit[5] = 0.5 * (params[LOG_K_LOW] + params[LOG_K_HIGH]), 0.0, 0.0
    ex, ey = best_fit[0], best_fit[1]
    # 4. the Laplace approximation about the estimate, where the posterior is sharper than a cell
    covariance3 = np.zeros((3, 3))
    sharp = False
    l1 = l2 = 0.0
    log_laplace = -np.inf
    if fitted and best_fit[5] > 0.5 and count >= 3 and _inverse3(best_normal, covariance3):
        sxx, sxy, syy = covariance3[0, 0], covariance3[0, 1], covariance3[1, 1]
        half_trace, root = 0.5 * (sxx + syy), math.sqrt(max(0.25 * (sxx - syy) ** 2 + sxy * sxy, 0.0))
        l1, l2 = half_trace + root, half_trace - root
        det3 = (covariance3[0, 0] * (covariance3[1, 1] * covariance3[2, 2] - covariance3[1, 2] ** 2)
                - covariance3[0, 1] * (covariance3[0, 1] * covariance3[2, 2] - covariance3[1, 2] * covariance3[0, 2])
                + covariance3[0, 2] * (covariance3[0, 1] * covariance3[1, 2] - covariance3[1, 1] * covariance3[0, 2]))
        if l2 > 0.0 and det3 > 0.0 and math.sqrt(l1) < 0.5 * min(hx, hy):
            sharp = True
            log_laplace = -0.5 * best_fit[3] + 3.0 * _LOG_SQRT_2PI + 0.5 * math.log(det3) - peak
    # 5. normalise: cells near a sharp estimate give their mass to the Laplace approximation
    replace_sq = (1.5 * max(hx, hy)) ** 2
    total = math.exp(log_laplace) if sharp else 0.0
    kept = 0
    for c in range(n_active):
        iy, ix = active[c] // nx, active[c] % nx
        if sharp:
            cx, cy = params[X_MIN] + (ix + 0.5) * hx, (iy + 0.5) * hy
            if (cx - ex) ** 2 + (cy - ey) ** 2 < replace_sq:
                log_mass[iy, ix] = -np.inf
                continue
        log_mass[iy, ix] = log_mass[iy, ix] - peak + log_area
        total += math.exp(log_mass[iy, ix])
        active[kept] = active[c]
        kept += 1
    n_active = kept
    log_total = math.log(total)
    laplace_mass = math.exp(log_laplace - log_total) if sharp else 0.0
    # 6. moments, entropy, the modes and the radial distribution of the mass about the estimate
    separation = settings[2]
    sep_sq = separation * separation
    cxx = cxy = cyy = 0.0
    entropy = 0.0
    mode_mass = laplace_mass
    second_cell = -1
    second_value = -np.inf
    n_bins = 256
    reach = math.sqrt((params[X_MAX] - params[X_MIN]) ** 2 + params[CEILING] ** 2) + max(hx, hy)
    bin_width = reach / n_bins
    density = np.zeros(n_bins + 1)
    for c in range(n_active):
        iy, ix = active[c] // nx, active[c] % nx
        log_mass[iy, ix] -= log_total
        m = math.exp(log_mass[iy, ix])
        dx, dy = params[X_MIN] + (ix + 0.5) * hx - ex, (iy + 0.5) * hy - ey
        cxx += m * (dx * dx + hx * hx / 12.0)
        cxy += m * dx * dy
        cyy += m * (dy * dy + hy * hy / 12.0)
        if m > 0.0:
            entropy -= m * (log_mass[iy, ix] - log_area)
        if dx * dx + dy * dy <= sep_sq:
            mode_mass += m
        elif log_mass[iy, ix] > second_value:
            second_value = log_mass[iy, ix]
            second_cell = iy * nx + ix
        if m > 1e-9:
            # the cell's mass spread evenly over the distances its square spans from the estimate
            near_x, near_y = max(abs(dx) - 0.5 * hx, 0.0), max(abs(dy) - 0.5 * hy, 0.0)
            far_x, far_y = abs(dx) + 0.5 * hx, abs(dy) + 0.5 * hy
            near = math.sqrt(near_x * near_x + near_y * near_y) / bin_width
            far = math.sqrt(far_x * far_x + far_y * far_y) / bin_width
            first, last = int(near), min(int(far), n_bins - 1)
            per = m / max(far - near, 1e-12)
            for q in range(first, last + 1):
                overlap = min(far, q + 1.0) - max(near, float(q))
                if overlap > 0.0:
                    density[q] += per * overlap
    if sharp:
        cxx += laplace_mass * covariance3[0, 0]
        cxy += laplace_mass * covariance3[0, 1]
        cyy += laplace_mass * covariance3[1, 1]
        gaussian_entropy = 1.0 + 2.0 * _LOG_SQRT_2PI + 0.5 * math.log(l1 * l2)
        entropy += laplace_mass * (gaussian_entropy - math.log(max(laplace_mass, 1e-300)))
    # the credible radius: the smallest disc about the estimate holding credible_mass of the posterior
    goal = settings[0]
    cumulative = np.empty(n_bins + 1)
    running = 0.0
    for q in range(n_bins + 1):
        cumulative[q] = running  # the cells' mass within q bin widths
        if q < n_bins:
            running += density[q]
    low_r, high_r = 0.0, reach
    if not sharp:  # the cells alone: read the crossing off the cumulative mass
        q = 0
        while q < n_bins and cumulative[q + 1] < goal:
            q += 1
        if q < n_bins and density[q] > 0.0:
            high_r = (q + (goal - cumulative[q]) / density[q]) * bin_width
        elif q < n_bins:
            high_r = (q + 1) * bin_width
        low_r = high_r
    for _ in range(40 if sharp else 0):
        mid = 0.5 * (low_r + high_r)
        position = mid / bin_width
        q = min(int(position), n_bins - 1)
        mass = cumulative[q] + (position - q) * density[q] if position < n_bins else running
        if sharp:
            mass += laplace_mass * _gaussian_disc_mass(mid, l1, l2)
        if mass >= goal:
            high_r = mid
        else:
            low_r = mid
        if high_r - low_r < 1e-3:  # a millimetre
            break
    radius = high_r
    # the second mode: the rest's best cell, and the mass about it that is not the first mode's
    second_mass = 0.0
    sx = sy = 0.0
    if second_cell >= 0:
        sx = params[X_MIN] + (second_cell % nx + 0.5) * hx
        sy = (second_cell // nx + 0.5) * hy
        for c in range(n_active):
            iy, ix = active[c] // nx, active[c] % nx
            cx, cy = params[X_MIN] + (ix + 0.5) * hx, (iy + 0.5) * hy
            if (cx - ex) ** 2 + (cy - ey) ** 2 > sep_sq and (cx - sx) ** 2 + (cy - sy) ** 2 <= sep_sq:
                second_mass += math.exp(log_mass[iy, ix])
    report[EST_X], report[EST_Y], report[LOG_K] = ex, ey, best_fit[2]
    report[COV_XX], report[COV_XY], report[COV_YY] = cxx, cxy, cyy
    report[RADIUS] = radius
    report[ENTROPY] = entropy
    report[MODE_MASS] = min(mode_mass, 1.0)
    report[SECOND_X], report[SECOND_Y], report[SECOND_MASS] = sx, sy, second_mass
    report[RELIABLE] = 1.0 if radius <= settings[1] else 0.0
    report[CHI2] = best_fit[3]
    report[ITERATIONS] = best_fit[4]
    report[CONVERGED] = best_fit[5]


# -- the batched, from-scratch form ---------------------------------------------------------------------


@njit(cache=True)
def _estimate_batch(positions, readings, paths, counts, params, obstacles, previous, settings, grid_x, grid_y,
                    lower, upper, report, log_mass):
    n = positions.shape[0]
    cells = np.empty((3, grid_y, grid_x))
    prior = np.empty((grid_y, grid_x), dtype=np.bool_)
    for e in range(n):
        attenuating = False
        for j in range(obstacles.shape[1]):
            if obstacles[e, j, 3] > 0.0 and obstacles[e, j, 2] > 0.0:
                attenuating = True
        clear_cells(cells, prior, params[e], obstacles[e])
        for i in range(counts[e]):
            add_reading(cells, params[e], obstacles[e], attenuating, positions[e, i, 0], positions[e, i, 1],
                        readings[e, i], paths[e, i])
        summarize(cells, prior, params[e], obstacles[e], attenuating, positions[e], readings[e], paths[e],
                  counts[e], previous[e], settings, lower, upper, log_mass[e], report[e])


@dataclass(frozen=True)
class SourceEstimate:
    """The belief's report; batched results carry a leading batch axis on every field.

    Attributes:
        position: the estimate ``(x, y)`` [m], the refined maximum a posteriori.
        strength: the estimated strength ``k`` [cps m^2].
        covariance: ``[2, 2]`` second moments [m^2] of the position posterior about the estimate.
        position_std: ``sqrt(trace(covariance))`` [m].
        credible_radius: radius [m] of the smallest disc about the estimate holding 90 % of the
            posterior mass (``BeliefSettings.credible_mass``).
        entropy: differential entropy [nats] of the position posterior (per m^2).
        mode_mass: posterior mass within ``mode_separation`` (2 m) of the estimate.
        second_mode: the best cell outside that mode ``(x, y)`` [m] (the estimate's own position
            repeated when there is no mass elsewhere).
        second_mode_mass: posterior mass within ``mode_separation`` of the second mode, outside
            the first.
        reliable: ``credible_radius <= reliable_radius`` (1 m).
        chi_square: the weighted sum of squared residuals at the estimate.
        converged: the refinement met its tolerance.
        n_readings: readings used.
    """

    position: np.ndarray
    strength: np.ndarray
    covariance: np.ndarray
    position_std: np.ndarray
    credible_radius: np.ndarray
    entropy: np.ndarray
    mode_mass: np.ndarray
    second_mode: np.ndarray
    second_mode_mass: np.ndarray
    reliable: np.ndarray
    chi_square: np.ndarray
    converged: np.ndarray
    n_readings: np.ndarray

    def __getitem__(self, index) -> SourceEstimate:
        """The estimate of one problem (or a sub-batch) of a batched result."""
        return SourceEstimate(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    @classmethod
    def from_report(cls, report: np.ndarray) -> SourceEstimate:
        """The fields of report rows ``[..., N_REPORT]`` (the kernels' output)."""
        covariance = np.stack([np.stack([report[..., COV_XX], report[..., COV_XY]], -1),
                               np.stack([report[..., COV_XY], report[..., COV_YY]], -1)], -2)
        second = np.stack([report[..., SECOND_X], report[..., SECOND_Y]], -1)
        position = np.stack([report[..., EST_X], report[..., EST_Y]], -1)
        has_second = report[..., SECOND_MASS] > 0.0
        return cls(
            position=position, strength=np.exp(report[..., LOG_K]), covariance=covariance,
            position_std=np.sqrt(np.maximum(report[..., COV_XX] + report[..., COV_YY], 0.0)),
            credible_radius=report[..., RADIUS].copy(), entropy=report[..., ENTROPY].copy(),
            mode_mass=report[..., MODE_MASS].copy(),
            second_mode=np.where(has_second[..., None], second, position),
            second_mode_mass=report[..., SECOND_MASS].copy(), reliable=report[..., RELIABLE] > 0.5,
            chi_square=report[..., CHI2].copy(), converged=report[..., CONVERGED] > 0.5,
            n_readings=report[..., N_READINGS].astype(np.int64),
        )


def settings_row(settings: BeliefSettings) -> np.ndarray:
    """``[credible_mass, reliable_radius, mode_separation, max_iterations]``, as the kernels take them."""
    return np.array([settings.credible_mass, settings.reliable_radius, settings.mode_separation, settings.max_iterations],
                    dtype=np.float64)


def params_rows(arena, strength_range, background, dwell, counting, settings: BeliefSettings,
                min_distance: float = MIN_DISTANCE) -> np.ndarray:
    """Per-problem constants ``[B, N_PARAMS]`` from arenas ``[B, 3]`` (x_min, x_max, ceiling) and backgrounds ``[B]``."""
    arena = np.asarray(arena, dtype=np.float64).reshape(-1, 3)
    low, high = settings.prior_strength_range(strength_range)
    rows = np.empty((len(arena), N_PARAMS))
    rows[:, X_MIN], rows[:, X_MAX], rows[:, CEILING] = arena[:, 0], arena[:, 1], arena[:, 2]
    rows[:, LOG_K_LOW], rows[:, LOG_K_HIGH] = math.log(low), math.log(high)
    rows[:, BACKGROUND] = background
    rows[:, DWELL] = dwell
    rows[:, COUNTING] = 1.0 if counting else 0.0
    rows[:, REL_ERROR] = settings.relative_error
    rows[:, R_MIN] = min_distance
    return rows


DEFAULT_STRENGTH_RANGE = (5.0e3, 5.0e4)
"""The default environment's source strengths [cps m^2], the default prior's centre."""


def _finite_array(value, name: str, shape=None) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers, got {value!r}") from None
    if shape is not None:
        try:
            array = np.broadcast_to(array, shape)
        except ValueError:
            raise ValueError(f"{name} must have shape {shape} (or broadcast to it), got {array.shape}") from None
    return array


def estimate_sources(
    positions,
    readings,
    valid=None,
    *,
    background=0.0,
    obstacles=None,
    arena=(-5.0, 10.0, 10.0),
    strength_range: tuple[float, float] = DEFAULT_STRENGTH_RANGE,
    dwell: float = 1.0,
    path_variance=None,
    path_ends=None,
    noise: str = "poisson",
    initial=None,
    settings: BeliefSettings | None = None,
    min_distance: float = MIN_DISTANCE,
) -> SourceEstimate:
    """The posterior of ``B`` sources at once, each from its own readings (see the module docstring).

    Args:
        positions: measurement positions ``[B, n, 2]`` [m] (each reading's mean position).
        readings: readings ``[B, n]`` [cps], count rates over ``dwell``; a NaN reading is a
            missing one and is left out.
        valid: which readings to use ``[B, n]`` (a padded history); all finite ones when None.
        background: known background ``[B]`` or scalar [cps], finite and non-negative.
        obstacles: known obstacles ``[B, K, 4]`` or ``[K, 4]``, rows ``(x, y, radius, mu)``.
        arena: ``(x_min, x_max, ceiling)`` ``[3]`` or ``[B, 3]`` (an :class:`~drone_rad_env.Arena` too).
        strength_range: the sources' strength range [cps m^2]; the prior widens it by
            ``settings.strength_margin``.
        dwell: integration time of one reading [s], positive.
        path_variance: for readings that average the dose along a path, the variance ``[B, n]``
            [m^2] of that path's points about the reading's position.
        path_ends: where each reading's path began and ended ``[B, n, 4]`` ``(x0, y0, x1, y1)``
            [m]; with attenuating obstacles the transmission is averaged along the path (the
            reading's own position twice when None).
        noise: ``"poisson"`` (counting statistics) or ``"none"`` (noiseless readings).
        initial: a warm start ``[B, 2]`` of the refinement (the previous estimate); NaN rows none.
        settings: the grid and thresholds; :class:`BeliefSettings` defaults when None.
        min_distance: the sensor's stand-off ``r_min`` [m].

    Returns:
        A batched :class:`SourceEstimate`.

    Raises:
        ValueError: malformed shapes, a non-finite or negative background, ``dwell <= 0``, a
            non-finite obstacle row or attenuation, a NaN path variance, a negative reading, or a
            bad strength range, each named.
    """
    settings = BeliefSettings() if settings is None else settings
    if not isinstance(settings, BeliefSettings):
        raise ValueError(f"settings must be a BeliefSettings, got {type(settings).__name__}")
    positions = _finite_array(positions, "positions")
    readings = _finite_array(readings, "readings")
    if positions.ndim != 3 or positions.shape[-1] != 2 or readings.shape != positions.shape[:2]:
        raise ValueError(f"positions must have shape [B, n, 2] and readings [B, n], got {positions.shape} and {readings.shape}")
    n_problems, n_points = readings.shape
    if isinstance(dwell, bool) or not (isinstance(dwell, (int, float, np.integer, np.floating)) and math.isfinite(dwell) and dwell > 0):
        raise ValueError(f"dwell must be a finite positive number of seconds, got {dwell!r}")
    if noise not in ("poisson", "none"):
        raise ValueError(f"noise must be 'poisson' or 'none', got {noise!r}")
    background = _finite_array(background, "background", (n_problems,))
    if not (np.isfinite(background).all() and (background >= 0).all()):
        raise ValueError(f"background must be finite and non-negative, got {background}")
    if np.any(readings < 0):
        raise ValueError("readings must be non-negative count rates")
    try:
        low, high = (float(v) for v in strength_range)
    except (TypeError, ValueError):
        raise ValueError(f"strength_range must be a pair (low, high), got {strength_range!r}") from None
    if not (math.isfinite(low) and math.isfinite(high) and 0 < low <= high):
        raise ValueError(f"strength_range must satisfy 0 < low <= high, finite, got {strength_range!r}")
    arena = _arena_rows(arena, n_problems)
    if obstacles is None:
        obstacles = np.zeros((n_problems, 0, 4))
    obstacles = _finite_array(obstacles, "obstacles")
    if obstacles.ndim not in (2, 3) or obstacles.shape[-1] != 4:
        raise ValueError(f"obstacles must have shape [K, 4] or [B, K, 4] as rows (x, y, radius, mu), got {obstacles.shape}")
    obstacles = np.ascontiguousarray(np.broadcast_to(obstacles, (n_problems,) + obstacles.shape[-2:]))
    if not np.isfinite(obstacles).all():
        raise ValueError("obstacles (centres, radii and mu) must be finite")
    if (obstacles[..., 2] < 0).any() or (obstacles[..., 3] < 0).any():
        raise ValueError("obstacles must have non-negative radii and mu")
    if path_variance is None:
        path_variance = np.zeros((n_problems, n_points))
    path_variance = _finite_array(path_variance, "path_variance", (n_problems, n_points))
    if np.isnan(path_variance).any() or (path_variance < 0).any():
        raise ValueError("path_variance must be non-negative numbers (no NaN)")
    paths = np.empty((n_problems, n_points, PATH_WIDTH))
    paths[..., PATH_VARIANCE] = np.minimum(path_variance, 1e12)
    if path_ends is None:
        paths[..., PATH_START_X:PATH_END_Y + 1] = np.concatenate([positions, positions], axis=-1)
    else:
        ends = _finite_array(path_ends, "path_ends", (n_problems, n_points, 4))
        if not np.isfinite(ends).all():
            raise ValueError("path_ends must be finite (start x, start y, end x, end y) per reading")
        paths[..., PATH_START_X:PATH_END_Y + 1] = ends
    use = np.isfinite(readings) & np.isfinite(positions).all(axis=-1)
    if valid is not None:
        use &= np.asarray(valid, dtype=bool)
    # the used readings first, in order (the kernels read the first count of each row)
    order = np.argsort(~use, axis=1, kind="stable")
    rows = np.arange(n_problems)[:, None]
    counts = use.sum(axis=1).astype(np.int64)
    packed_positions = np.ascontiguousarray(np.where(use[..., None], positions, 0.0)[rows, order])
    packed_readings = np.ascontiguousarray(np.where(use, readings, 0.0)[rows, order])
    packed_paths = np.ascontiguousarray(np.where(use[..., None], paths, 0.0)[rows, order])
    previous = np.full((n_problems, 3), np.nan)
    if initial is not None:
        guess = _finite_array(initial, "initial", (n_problems, 2))
        previous[:, :2] = guess
        previous[:, 2] = 0.5 * sum(math.log(v) for v in settings.prior_strength_range((low, high)))
    params = params_rows(arena, (low, high), background, float(dwell), noise == "poisson", settings, min_distance)
    lower, upper = strength_tables()
    grid_x, grid_y = settings.grid
    report = np.empty((n_problems, N_REPORT))
    log_mass = np.empty((n_problems, grid_y, grid_x))
    _estimate_batch(packed_positions, packed_readings, packed_paths, counts, params, obstacles, previous,
                    settings_row(settings), grid_x, grid_y, lower, upper, report, log_mass)
    return SourceEstimate.from_report(report)


def _arena_rows(arena, n_problems: int) -> np.ndarray:
    if hasattr(arena, "x_min"):
        arena = (arena.x_min, arena.x_max, arena.ceiling)
    rows = _finite_array(arena, "arena")
    if rows.shape[-1:] != (3,):
        raise ValueError(f"arena must be (x_min, x_max, ceiling) or [B, 3] of them, got shape {rows.shape}")
    rows = np.broadcast_to(rows, (n_problems, 3))
    if not (np.isfinite(rows).all() and (rows[:, 1] > rows[:, 0]).all() and (rows[:, 2] > 0).all()):
        raise ValueError(f"arena rows must be finite with x_max > x_min and ceiling > 0, got {rows}")
    return np.ascontiguousarray(rows)


def estimate_source(positions, readings, **kwargs) -> SourceEstimate:
    """The posterior of one source from readings ``[n]`` taken at ``positions`` ``[n, 2]``.

    Keyword arguments are those of :func:`estimate_sources`, without the batch axis.

    Example:
        >>> import numpy as np
        >>> from drone_rad_env.belief import estimate_source
        >>> points = np.array([[0.0, 1.0], [1.0, 1.0], [0.0, 2.0], [1.0, 2.5], [2.0, 1.5], [2.5, 3.0]])
        >>> readings = 2.0e4 / np.sum((points - [3.0, 2.0]) ** 2, axis=1)
        >>> est = estimate_source(points, readings, noise="none")
        >>> np.round(est.position, 4), bool(est.reliable)
        (array([3., 2.]), True)
    """
    positions = np.asarray(positions, dtype=np.float64)
    readings = np.asarray(readings, dtype=np.float64)
    batched = {}
    for name, value in kwargs.items():
        if name in ("background", "valid", "path_variance", "path_ends", "initial") and value is not None:
            batched[name] = np.asarray(value)[None]
        elif name == "obstacles" and value is not None:
            batched[name] = np.asarray(value, dtype=np.float64)[None]
        else:
            batched[name] = value
    return estimate_sources(positions[None], readings[None], **batched)[0]
