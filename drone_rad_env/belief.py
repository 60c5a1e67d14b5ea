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
Poisson-equivalent variance as weights. The model error depends on where the source is, so
the weights ``w_i(s) = 1 / sigma_i^2(s)`` do, and the Gaussian likelihood keeps its
normalisation, ``prod_i sigma_i(s)^-1``: minus twice its logarithm is, up to a constant::

    chi2(s, k) + D(s),  chi2(s, k) = sum_i w_i(s) (y_i - k g_i(s))^2 = A(s) k^2 - 2 B(s) k + C(s),
                        D(s) = sum_i log(sigma_i^2(s) / v_i)

(``v_i`` the counting and calibration variance, the same for every position; each term at most
``log(1 + MAX_EXCESS)``, past which a reading tells nothing of the position). Without ``D`` a
position whose readings the model cannot predict (a large model error: a shadow's edge crossed
on the way) would explain them all for free, and win with a small chi-square. ``chi2`` is a
quadratic in ``k`` whose coefficients are sums over readings, and ``D`` a sum too: each new
reading adds one term to ``A``, ``B``, ``C`` and ``D`` of every position.

The prior. Position uniform over the scene's own arena, outside its obstacles (a source is
never inside one); for a scene the environment drew, uniform over where its generator puts
sources instead (:func:`~drone_rad_env.scenarios.source_support`: 1 m from the walls, the
ground and the ceiling, ``min_source_distance`` from the start where the generator's fallback
into that disc is rarer than 1e-6, ``clearance`` from every obstacle), as an arena-wide prior
over-covers the source there (its credible discs spend mass where no source can be); where
that region holds no part of any cell, the arena-wide prior. Strength log-uniform over ``[k_low, k_high]``, the environment's
source strength range widened by ``strength_margin`` each way. A cell stands for its centre,
with the prior mass of the share of its area the position prior holds (:func:`prior_share`).

The posterior is kept on a grid of cells over the arena (30 x 20 cells, 0.5 m in the default
15 m x 10 m arena) holding ``A``, ``B``, ``C`` and ``D``, updated incrementally (a reading costs
``cells x obstacles``, not ``cells x readings``). The strength is marginalised exactly per
cell: ``int exp(-(chi2 + D) / 2) dk / k`` is ``exp(-(C + D) / 2) J(beta, t_low, t_high)`` with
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
most ``reliable_radius`` (2 m), the point estimate is a fit (three readings or more, ending
outside every obstacle) and the fit explains the readings (its chi-square within what counting
noise leaves: readings that no source of the prior explains, such as no signal above the
background anywhere, are never reliable). Noiseless readings each taken at one point are
modelled exactly, so there a fit that leaves more than a tenth of a standard deviation a
reading sits in a wrong basin: the refinement then starts from a fine lattice in every cell the
prior allows until a fit explains them, and an estimate none explains is not reliable. A mirror
ambiguity shows as two modes and a wide radius.

Every problem of a batch is computed independently and identically, which is what lets the
scalar and the vector environment agree bit for bit.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, fields

import numpy as np
from numba import njit, prange

from drone_rad_env.parallel import PARALLEL_BATCH, parallel_is_safe, serial_and_parallel
from drone_rad_env.radiation import MIN_DISTANCE, chord_with_gradient, inside_disc
from drone_rad_env.validation import number_array, number_range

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


MAX_GRID = 256
"""The most cells a posterior's grid may have each way (the default 30 x 20 is 0.5 m cells; 256 x 256
would be 6 cm cells in the default arena, and a reading's update costs every cell)."""


MAX_ITERATIONS = 10**6
"""The most Levenberg-Marquardt iterations a refinement may be given (far beyond what any converges in)."""


@dataclass(frozen=True)
class BeliefSettings:
    """The posterior's grid, prior margin, noise model and report thresholds.

    Args:
        grid: cells ``(across, up)`` spanning each scene's own arena, 4 to :data:`MAX_GRID` each way.
        strength_margin: the strength prior is log-uniform over the environment's strength
            range widened by this factor at each end.
        relative_error: fractional calibration uncertainty of a reading, added in quadrature.
        credible_mass: the posterior mass of the credible disc (0.9: the 90 % credible radius).
        reliable_radius: an estimate is reliable when its credible radius is at most this [m]
            (and its fit explains the readings).
        mode_separation: posterior mass within this distance [m] of the estimate is its mode's.
        max_iterations: Levenberg-Marquardt iteration limit of the point estimate's refinement.
    """

    grid: tuple[int, int] = (30, 20)
    strength_margin: float = 2.0
    relative_error: float = 0.01
    credible_mass: float = 0.9
    reliable_radius: float = 2.0
    mode_separation: float = 2.0
    max_iterations: int = 30

    def __post_init__(self) -> None:
        try:
            nx, ny = (int(v) for v in self.grid)
        except (TypeError, ValueError, OverflowError):  # (OverflowError: an infinite size)
            raise ValueError(f"BeliefSettings.grid must be two whole numbers (across, up), got {self.grid!r}") from None
        if nx < 4 or ny < 4 or (nx, ny) != tuple(self.grid):
            raise ValueError(f"BeliefSettings.grid must be two whole numbers of at least 4 cells, got {self.grid!r}")
        if nx > MAX_GRID or ny > MAX_GRID:
            raise ValueError(f"BeliefSettings.grid must be at most {MAX_GRID} cells each way (every reading updates every "
                             f"cell of every env), got {self.grid!r}")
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
        if int(self.max_iterations) != self.max_iterations or not 1 <= self.max_iterations <= MAX_ITERATIONS:
            raise ValueError(f"BeliefSettings.max_iterations must be a whole number from 1 to {MAX_ITERATIONS}, "
                             f"got {self.max_iterations!r}")
        for f in fields(self):  # one type per field, so that the compiled kernels see the same types whatever was given
            if f.name != "grid":
                object.__setattr__(self, f.name, int(getattr(self, f.name)) if f.name == "max_iterations"
                                   else float(getattr(self, f.name)))

    def prior_strength_range(self, strength_range: tuple[float, float], name: str = "strength_range") -> tuple[float, float]:
        """The strength prior's support for an environment whose sources lie in ``strength_range``.

        Raises:
            ValueError: the widened range is not positive normal floats, finite (the kernels take
                their logarithms); the message calls the range ``name``.
        """
        low, high = strength_range
        wide_low, wide_high = low / self.strength_margin, high * self.strength_margin
        if not (wide_low >= sys.float_info.min and math.isfinite(wide_high)):
            raise ValueError(f"{name} {tuple(strength_range)!r} widened by the belief's strength_margin "
                             f"({self.strength_margin!r}) is ({wide_low!r}, {wide_high!r}): it must stay positive normal "
                             "floats, finite")
        return wide_low, wide_high


# The per-problem constants the kernels read, by column of one row per problem. The last four
# narrow the position prior to where a scene generator puts sources (:func:`outside_prior`); zero
# for a given scene's arena-wide prior.
(X_MIN, X_MAX, CEILING, LOG_K_LOW, LOG_K_HIGH, BACKGROUND, DWELL, COUNTING, REL_ERROR, R_MIN, PRIOR_MARGIN, EXCLUDED_X,
 EXCLUDED_Y, EXCLUDED_RADIUS, PRIOR_CLEARANCE) = range(15)
N_PARAMS = 15
# The report, by column of one row per problem.
(EST_X, EST_Y, LOG_K, COV_XX, COV_XY, COV_YY, RADIUS, ENTROPY, MODE_MASS, SECOND_X, SECOND_Y, SECOND_MASS,
 RELIABLE, CHI2, ITERATIONS, CONVERGED, N_READINGS) = range(17)
N_REPORT = 17


# -- the strength integral -------------------------------------------------------------------------
# L(beta, t) = int_t^inf exp(-tau^2 / 2 + beta tau) dtau / tau, tabulated on two grids: in
# s = log t below t = e^1.5 (where L grows like -log t) and in t above it (where log L falls
# like -t^2 / 2), so that bilinear interpolation is accurate in both.

_BETA_LOW, _BETA_HIGH, _BETA_STEP = -30.0, 14.0, 0.2
_S_LOW, _S_HIGH, _S_STEP = -12.0, 1.5, 0.05
_T_LOW, _T_HIGH, _T_STEP = math.exp(1.5), 40.0, 0.1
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


# The tables, built once at import (a few hundredths of a second); the kernels read them as
# compile-time constants (a table passed as an argument to the per-cell function costs that
# function's call three times over).
_LOWER, _UPPER = (table.astype(np.float32) for table in _build_tables(
    _N_BETA, _BETA_LOW, _BETA_STEP, _N_S, _S_LOW, _S_STEP, _N_T, _T_LOW, _T_STEP, _GAUSS_NODES, _GAUSS_WEIGHTS))


def strength_tables() -> tuple[np.ndarray, np.ndarray]:
    """The tables of ``log L(beta, t)``: ``[beta, log t]`` below ``t = e^1.5`` and ``[beta, t]`` above."""
    return _LOWER, _UPPER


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
def _log_tail(beta, t):
    """``log L(beta, t)``, ``L = int_t^inf exp(-tau^2 / 2 + beta tau) dtau / tau``."""
    if beta > _BETA_HIGH:
        # A strong signal: L = exp(beta^2/2) int_{t - beta}^inf phi(z) / (beta + z) dz sqrt(2 pi), the
        # normal mass above t - beta times the mean of 1/tau under it (second order in its spread);
        # with t far below the peak, the whole normal mass and E[1/tau] = (1 + 1/beta^2) / beta.
        if t < beta - 8.0:
            return 0.5 * beta * beta + _LOG_SQRT_2PI - math.log(beta) + 1.0 / (beta * beta)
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
            return math.log(math.exp(_bilinear(_LOWER, row, 0.0)) + (_S_LOW - s))
        return _bilinear(_LOWER, row, (s - _S_LOW) / _S_STEP)
    if t <= _T_HIGH:
        return _bilinear(_UPPER, row, (t - _T_LOW) / _T_STEP)
    return -0.5 * t * t + b * t - math.log(t * (t - b))


@njit(cache=True)
def _log_ratio(high, low):
    """``log(high / low)`` of positive numbers, also where the ratio overflows (a prior spanning
    more than 1e308)."""
    ratio = high / low
    return math.log(ratio) if ratio < math.inf else math.log(high) - math.log(low)


@njit(cache=True)
def log_strength_integral(a, b, k_low, k_high):
    """``log int_{k_low}^{k_high} exp(-(a k^2 - 2 b k) / 2) dk / k``: the strength marginal of one cell.

    ``a`` and ``b`` are the cell's sums ``A`` and ``B``; ``C`` enters as ``exp(-C / 2)`` outside.
    """
    if not a > 1e-300:
        return math.log(_log_ratio(k_high, k_low))  # nothing learnt about the strength here: the prior's whole mass
    root = math.sqrt(a)
    beta = b / root
    t_low, t_high = k_low * root, k_high * root
    if beta < _BETA_LOW:
        # readings far below what the cell's source would add to the background (a background
        # stated too high): below the tables, the integrand is largest at k_low and falls as
        # exp(beta tau); integrated over the range, not read at the tables' edge
        return _log_range(beta, t_low, t_high)
    first = _log_tail(beta, t_low)
    if t_high > max(beta, 0.0) + 9.0:
        return first  # the integrand beyond k_high is below e^-40 of its peak
    second = _log_tail(beta, t_high)
    if first - second < 1.0:
        # the range holds less than two thirds of the tail above t_low (below the integrand's peak, or a
        # sliver): the difference of the two tails would cancel to the tables' rounding; integrate it
        return _log_range(beta, t_low, t_high)
    return first + math.log1p(-math.exp(second - first))


_RANGE_PANELS = 6
"""Panels on each side of the integrand's largest point in :func:`_log_range`, each twice as wide as the last."""
_RANGE_NODES, _RANGE_WEIGHTS = np.polynomial.legendre.leggauss(6)


@njit(cache=True)
def _log_range(beta, t_low, t_high):
    """``log int_{t_low}^{t_high} exp(-tau^2 / 2 + beta tau) dtau / tau`` by Gauss-Legendre in ``log tau``.

    The exponent ``-(tau - beta)^2 / 2 + beta^2 / 2`` is largest at ``tau* = beta`` clamped to the
    range; on either side of it the range is cut where the integrand has fallen by ``e^-40`` and
    covered by panels that widen geometrically away from ``tau*``, so that a sharp peak at either
    end of the range is resolved as finely as a broad one (within 3e-4 of the log, 1e-5 mostly).
    """
    peak = min(max(beta, t_low), t_high)
    s_peak = math.log(peak)
    top = -0.5 * peak * peak + beta * peak  # the exponent's largest value on the range
    reach = math.sqrt((peak - beta) ** 2 + 80.0)  # |tau - beta| where the exponent is 40 below top
    below = beta - reach
    s_from = math.log(below) if below > t_low else math.log(t_low)
    s_to = min(math.log(beta + reach), math.log(t_high))
    total = 0.0
    for side in range(2):
        length = (s_peak - s_from) if side == 0 else (s_to - s_peak)
        if not length > 0.0:
            continue
        unit = length / (2.0 ** _RANGE_PANELS - 1.0)
        for q in range(_RANGE_PANELS):
            near, far = unit * (2.0 ** q - 1.0), unit * (2.0 ** (q + 1) - 1.0)
            half, middle = 0.5 * (far - near), 0.5 * (far + near)
            for k in range(_RANGE_NODES.shape[0]):
                offset = middle + half * _RANGE_NODES[k]
                t = math.exp(s_peak - offset if side == 0 else s_peak + offset)
                total += half * _RANGE_WEIGHTS[k] * math.exp(-0.5 * t * t + beta * t - top)
    if not total > 0.0:  # a range of no width
        return top + math.log(max(_log_ratio(t_high, t_low), 1e-300))
    return top + math.log(total)


# -- the noise model ------------------------------------------------------------------------------


@njit(cache=True)
def reading_terms(reading, dwell, background, counting, relative_error):
    """The net rate ``y`` [cps] and counting-plus-calibration variance of one reading (module docstring)."""
    reading = min(reading, MAX_READING)
    counts = reading * dwell
    if counting:
        net = (counts + min(counts, 1.0)) / dwell - background
        variance = (counts + 1.0) / max(dwell * dwell, 1e-300)  # (dwell^2 underflows below 1e-154 s)
    else:
        net = reading - background
        variance = max(counts, 1.0) / max(dwell * dwell, 1e-300)
    relative = relative_error * reading
    return net, variance + relative * relative


CELL_SUMS = 4
"""The sums a cell keeps, ``A``, ``B``, ``C`` and ``D`` (module docstring): ``cells`` arrays are ``[CELL_SUMS, NY, NX]``."""


@njit(cache=True, inline="always")
def _check_cells(cells, ny, nx):
    """A ``ValueError`` unless ``cells`` is ``[CELL_SUMS, ny, nx]``: numba checks no bounds, and a grid
    of another shape would be written past its end."""
    if cells.shape[0] != CELL_SUMS or cells.shape[1] != ny or cells.shape[2] != nx:
        raise ValueError("cells must have shape [CELL_SUMS, NY, NX], NY x NX the problem's grid")


PATH_WEIGHT, PATH_X, PATH_Y, PATH_XX, PATH_XY, PATH_YY = range(6)
PATH_A, PATH_B = 0, 6
PATH_START_X, PATH_START_Y, PATH_END_X, PATH_END_Y = 12, 13, 14, 15
PATH_WIDTH = 16
"""A reading's path row: for each half of its interval (from ``PATH_A`` and ``PATH_B``) the
fraction of the interval's steps, the mean position and the covariance ``(xx, xy, yy)`` [m^2]
of its points; then where the interval began and ended. A reading taken at one point has both
halves there with zero spread."""
_INV_SQRT12 = 1.0 / math.sqrt(12.0)


@njit(cache=True)
def _chord_along(ox, oy, r, ux, uy, length):
    """The chord [m] through a circle of radius ``r`` centred ``(ox, oy)`` from a segment's start,
    of the segment of unit direction ``(ux, uy)`` and ``length`` (:func:`~drone_rad_env.radiation.chord`
    with the segment's geometry already at hand)."""
    along = ox * ux + oy * uy
    half_sq = r * r - (ox * ox + oy * oy - along * along)
    d = 0.0
    if half_sq > 0.0:
        half = math.sqrt(half_sq)
        d = max(min(along + half, length) - max(along - half, 0.0), 0.0)
    return d


@njit(cache=True)
def path_average(xx, xy, yy, dx, dy, floor):
    """The inverse-square law averaged over a half of a reading's path, relative to its value at the half's mean.

    For path points ``p`` of mean ``p_m`` and covariance ``S`` and a source at offset
    ``d = p_m - s``, second order in the spread: ``E[1 / |p - s|^2] = c / r^2`` with
    ``c = 1 - tr(S) / r^2 + 4 d^T S d / r^4`` (the average exceeds the value at the mean along the
    line of flight and falls short across it). Returns ``(c, error)``: the factor, clamped to
    [1/4, 4] where the expansion no longer holds (a path that passes the source closely), and the
    relative error of what the expansion leaves out, ``9 (tr(S) / r^2)^2``, the fourth-order term
    of a straight path along the line of sight (across it, a fifth of that).
    """
    inverse = 1.0 / max(dx * dx + dy * dy, floor)
    spread = (xx + yy) * inverse
    along = (xx * dx * dx + 2.0 * xy * dx * dy + yy * dy * dy) * inverse * inverse
    factor = min(max(1.0 - spread + 4.0 * along, 0.25), 4.0)
    return factor, 9.0 * spread * spread


# -- the grid ---------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _outside_margins(x, y, params):
    """Whether ``(x, y)`` lies within a drawn scene's ``PRIOR_MARGIN`` of a wall, the ground or the ceiling."""
    margin = params[PRIOR_MARGIN]
    return margin > 0.0 and (x < params[X_MIN] + margin or x > params[X_MAX] - margin or y < margin
                             or y > params[CEILING] - margin)


@njit(cache=True, inline="always")
def _excluded_disc(params, obstacles, d):
    """The prior's ``d``-th excluded disc ``(x, y, radius)``: 0 the start's (radius 0 where none),
    ``j + 1`` obstacle ``j``'s, widened by a drawn scene's ``PRIOR_CLEARANCE`` (radius 0: no obstacle)."""
    if d == 0:
        return params[EXCLUDED_X], params[EXCLUDED_Y], max(params[EXCLUDED_RADIUS], 0.0)
    r = obstacles[d - 1, 2]
    clearance = params[PRIOR_CLEARANCE]
    return obstacles[d - 1, 0], obstacles[d - 1, 1], (r + clearance if clearance > 0.0 else r) if r > 0.0 else 0.0


@njit(cache=True)
def outside_prior(x, y, params, obstacles):
    """Whether the position prior puts no source at ``(x, y)``: inside an obstacle (a source is
    never inside one) and, for a drawn scene (the columns ``PRIOR_MARGIN`` .. ``PRIOR_CLEARANCE``),
    where its generator puts none: within ``PRIOR_MARGIN`` of a wall, the ground or the ceiling,
    within ``EXCLUDED_RADIUS`` of ``(EXCLUDED_X, EXCLUDED_Y)`` (the start), or within
    ``PRIOR_CLEARANCE`` of an obstacle's surface: inside one of its excluded discs."""
    if _outside_margins(x, y, params):
        return True
    for d in range(obstacles.shape[0] + 1):
        cx, cy, radius = _excluded_disc(params, obstacles, d)
        if radius > 0.0 and inside_disc(x, y, cx, cy, radius):
            return True
    return False


PRIOR_SPACING = 0.125
"""The spacing [m] of the midpoint lattice that measures the share of a cell the position prior
holds where its support's edge crosses the cell (at least two points each way: 4 x 4 in the
default 0.5 m cells); a sliver of the support narrower than half of it may be missed."""


@njit(cache=True, inline="always")
def _lattice_size(low, high):
    """Points of :func:`prior_share`'s lattice across ``[low, high]``: spaced ``PRIOR_SPACING`` or finer, two at least."""
    return max(int(math.ceil((high - low) / PRIOR_SPACING - 1e-9)), 2)


@njit(cache=True)
def _excluded_discs(params, obstacles):
    """Every excluded disc of the prior (:func:`_excluded_disc`) as rows ``(x, y, radius)`` ``[K + 1, 3]``."""
    discs = np.empty((obstacles.shape[0] + 1, 3))
    for d in range(discs.shape[0]):
        discs[d, 0], discs[d, 1], discs[d, 2] = _excluded_disc(params, obstacles, d)
    return discs


@njit(cache=True, inline="always")
def _against_disc(x0, x1, y0, y1, cx, cy, radius):
    """Where the rectangle ``[x0, x1] x [y0, y1]`` lies against the disc: 0 apart from it, 1
    held by it, 2 crossed by its edge."""
    near_x, near_y = min(max(cx, x0), x1) - cx, min(max(cy, y0), y1) - cy
    if not near_x * near_x + near_y * near_y < radius * radius:
        return 0
    far_x, far_y = max(cx - x0, x1 - cx), max(cy - y0, y1 - cy)
    return 1 if far_x * far_x + far_y * far_y <= radius * radius else 2


@njit(cache=True, inline="always")
def _margin_share(x0, x1, y0, y1, params, discs, crossing, n_crossing):
    """The share of a cell that no excluded disc holds, given the ``n_crossing`` discs whose
    edges cross it (``crossing``): 0 within a margin, 1 where nothing crosses it, else its
    lattice's share."""
    margins = False
    if params[PRIOR_MARGIN] > 0.0:
        margin = params[PRIOR_MARGIN]
        low_x, high_x, high_y = params[X_MIN] + margin, params[X_MAX] - margin, params[CEILING] - margin
        if x1 <= low_x or x0 >= high_x or y1 <= margin or y0 >= high_y:
            return 0.0  # (the cell's inside lies within a margin)
        margins = x0 < low_x or x1 > high_x or y0 < margin or y1 > high_y
    if not margins and n_crossing == 0:
        return 1.0
    return _lattice_share(x0, x1, y0, y1, params, margins, discs, crossing, n_crossing)


@njit(cache=True)
def _cell_share(x0, x1, y0, y1, params, discs, candidates, n_candidates, crossing):
    """:func:`prior_share` of one cell, testing only the ``n_candidates`` discs (rows of
    ``discs``) listed in ``candidates``; ``crossing`` is scratch space as long."""
    n_crossing = 0
    for k in range(n_candidates):
        d = candidates[k]
        where = _against_disc(x0, x1, y0, y1, discs[d, 0], discs[d, 1], discs[d, 2])
        if where == 1:
            return 0.0  # (the disc holds the cell)
        if where == 2:
            crossing[n_crossing] = d
            n_crossing += 1
    return _margin_share(x0, x1, y0, y1, params, discs, crossing, n_crossing)


@njit(cache=True)
def _lattice_share(x0, x1, y0, y1, params, margins, discs, crossing, n_crossing):
    """The share of the cell's lattice points (:func:`prior_share`) that the margins (where
    ``margins``) and the ``n_crossing`` discs listed in ``crossing`` allow."""
    kx, ky = _lattice_size(x0, x1), _lattice_size(y0, y1)
    step_x, step_y = (x1 - x0) / kx, (y1 - y0) / ky
    allowed = 0
    for sy in range(ky):
        y = y0 + (sy + 0.5) * step_y
        for sx in range(kx):
            x = x0 + (sx + 0.5) * step_x
            inside = not (margins and _outside_margins(x, y, params))
            for c in range(n_crossing):
                d = crossing[c]
                inside = inside and not inside_disc(x, y, discs[d, 0], discs[d, 1], discs[d, 2])
            allowed += inside
    return allowed / (kx * ky)


@njit(cache=True)
def prior_share(x0, x1, y0, y1, params, obstacles):
    """The share of the rectangle ``[x0, x1] x [y0, y1]`` (a cell) where the position prior puts
    sources (:func:`outside_prior`): 0 where a margin or an excluded disc holds all of it, 1 where
    none holds any, else the share of the points of a midpoint lattice of spacing
    ``PRIOR_SPACING`` or finer that the margins and the discs whose edges cross it allow (a
    source may lie in a cell whose centre the prior excludes)."""
    discs = _excluded_discs(params, obstacles)
    candidates = np.empty(discs.shape[0], dtype=np.int64)
    n_candidates = 0
    for d in range(discs.shape[0]):
        if discs[d, 2] > 0.0:
            candidates[n_candidates] = d
            n_candidates += 1
    return _cell_share(x0, x1, y0, y1, params, discs, candidates, n_candidates, np.empty(discs.shape[0], dtype=np.int64))


@njit(cache=True)
def _allowed_point(x0, x1, y0, y1, params, obstacles):
    """A point of the cell ``[x0, x1] x [y0, y1]`` where the prior puts sources: its centre, or
    else the nearest to it of :func:`prior_share`'s lattice; ``(x, y, found)``."""
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    if not outside_prior(cx, cy, params, obstacles):
        return cx, cy, True
    kx, ky = _lattice_size(x0, x1), _lattice_size(y0, y1)
    step_x, step_y = (x1 - x0) / kx, (y1 - y0) / ky
    best, bx, by = np.inf, cx, cy
    for sy in range(ky):
        y = y0 + (sy + 0.5) * step_y
        for sx in range(kx):
            x = x0 + (sx + 0.5) * step_x
            d = (x - cx) ** 2 + (y - cy) ** 2
            if d < best and not outside_prior(x, y, params, obstacles):
                best, bx, by = d, x, y
    return bx, by, best < np.inf


@njit(cache=True)
def _prior_shares(prior, params, obstacles):
    """Each cell's :func:`prior_share` into ``prior`` ``[NY, NX]``; returns their sum. A row at a
    time: of each excluded disc that reaches into the row, the cells it certainly holds (those
    within its chord at the row's far edge, a cell short each end) are held without a test, and
    only the cells about its ends (a cell beyond each, for the rounding) are tested."""
    ny, nx = prior.shape
    hx = (params[X_MAX] - params[X_MIN]) / nx
    hy = params[CEILING] / ny
    x_min = params[X_MIN]
    discs = _excluded_discs(params, obstacles)
    k = discs.shape[0]
    held = np.empty(nx, dtype=np.bool_)
    n_crossing = np.empty(nx, dtype=np.int64)
    crossing = np.empty((nx, k), dtype=np.int64)
    total = 0.0
    for iy in range(ny):
        y0, y1 = iy * hy, (iy + 1) * hy
        held[:] = False
        n_crossing[:] = 0
        for d in range(k):
            cx, cy, radius = discs[d, 0], discs[d, 1], discs[d, 2]
            near_y = min(max(cy, y0), y1) - cy
            if not (radius > 0.0 and near_y * near_y < radius * radius):
                continue
            reach = math.sqrt(radius * radius - near_y * near_y)
            first = max(int(math.floor((cx - reach - x_min) / hx)) - 1, 0)
            last = min(int(math.floor((cx + reach - x_min) / hx)) + 1, nx - 1)
            inner_first, inner_last = last + 1, last  # (none)
            far_y = max(cy - y0, y1 - cy)
            if far_y < radius:
                inner = math.sqrt(radius * radius - far_y * far_y)
                inner_first = int(math.ceil((cx - inner - x_min) / hx)) + 1
                inner_last = int(math.floor((cx + inner - x_min) / hx)) - 2
            for ix in range(first, last + 1):
                if held[ix]:
                    continue
                if inner_first <= ix <= inner_last:
                    held[ix] = True
                    continue
                x0 = x_min + ix * hx
                where = _against_disc(x0, x0 + hx, y0, y1, cx, cy, radius)
                if where == 1:
                    held[ix] = True
                elif where == 2:
                    crossing[ix, n_crossing[ix]] = d
                    n_crossing[ix] += 1
        for ix in range(nx):
            x0 = x_min + ix * hx
            share = 0.0
            if not held[ix]:
                share = _margin_share(x0, x0 + hx, y0, y1, params, discs, crossing[ix], n_crossing[ix])
            prior[iy, ix] = share
            total += share
    return total


@njit(cache=True)
def clear_cells(cells, prior, params, obstacles):
    """Empty sums ``cells`` ``[4, NY, NX]`` and each cell's prior ``prior`` ``[NY, NX]`` of one problem.

    A cell's prior is the share of its area where the position prior puts sources
    (:func:`prior_share`): 1 inside the support, 0 outside, between on its edges, so that a source
    near an edge (a wall's margin, the start's disc, an obstacle's clearance) has the mass of the
    part of its cell the support holds. Where a drawn scene's region holds no part of any cell
    (an arena barely wider than the wall margins, say), its columns in ``params`` are zeroed:
    the arena-wide prior, whose cells the region lies among, stands in for it.
    """
    ny, nx = prior.shape
    _check_cells(cells, ny, nx)
    for iy in range(ny):
        for ix in range(nx):
            cells[0, iy, ix] = 0.0
            cells[1, iy, ix] = 0.0
            cells[2, iy, ix] = 0.0
            cells[3, iy, ix] = 0.0
    if _prior_shares(prior, params, obstacles) == 0.0 and (
            params[PRIOR_MARGIN] > 0.0 or params[EXCLUDED_RADIUS] > 0.0 or params[PRIOR_CLEARANCE] > 0.0):
        for c in range(PRIOR_MARGIN, N_PARAMS):
            params[c] = 0.0
        _prior_shares(prior, params, obstacles)


MAX_EXCESS = 1.0e6
"""The largest ratio of a reading's model variance to its counting variance that ``D`` counts: a
model error a thousand times the counting noise leaves the reading no information about the
position, and a penalty that grew without bound would favour, among positions the model cannot
predict at all (a path's spread of 1e12 m^2, say), those where the expansion errs least."""


@njit(cache=True, inline="always")
def _log_excess(x):
    """A reading's term of ``D``, ``log(1 + min(x, MAX_EXCESS))`` for ``x >= 0`` the ratio of its
    model variance to its counting variance: the series below 1e-4 (within 3e-13 of it,
    relatively), libm's ``log1p`` above. Most cells' model variance is a small fraction of the
    counting variance, and ``log1p`` costs some 30 ns, the rest of a cell's update a few."""
    if x < 1e-4:
        x = max(x, 0.0)  # (never negative: a ratio of a square to a variance)
        return x * (1.0 - x * (0.5 - x * (1.0 / 3.0)))
    return math.log1p(min(x, MAX_EXCESS))


@njit(cache=True, inline="always")
def reading_model(path, cx, cy, obstacles, attenuating, floor, signal, k_high):
    """A reading's expectation per unit strength ``g`` for a source at ``(cx, cy)`` and its model
    variance there ``(error * scale)^2``: the one rule of the grid's cells and of the fits.

    ``g`` is the inverse-square law averaged over each half of the path (:func:`path_average`)
    times the transmission from the half's mean; the relative error is the expansion's left-out
    term and, where a line of sight from the path's ends and halves crosses a shadow's edge, the
    spread of their transmissions (``(max - min) / sqrt(12)``); it is a fraction of the signal the
    reading shows, but never more than the strongest source of the prior could give there, or a
    position could hide a reading far beyond its reach behind a large error.
    """
    wa, ax, ay = path[PATH_A + PATH_WEIGHT], path[PATH_A + PATH_X], path[PATH_A + PATH_Y]
    wb, bx, by = path[PATH_B + PATH_WEIGHT], path[PATH_B + PATH_X], path[PATH_B + PATH_Y]
    a_factor, a_model = path_average(path[PATH_A + PATH_XX], path[PATH_A + PATH_XY], path[PATH_A + PATH_YY],
                                     ax - cx, ay - cy, floor)
    b_factor, b_model = path_average(path[PATH_B + PATH_XX], path[PATH_B + PATH_XY], path[PATH_B + PATH_YY],
                                     bx - cx, by - cy, floor)
    a_law = a_factor / max((ax - cx) ** 2 + (ay - cy) ** 2, floor)
    b_law = b_factor / max((bx - cx) ** 2 + (by - cy) ** 2, floor)
    t_low, t_high = 1.0, 1.0
    t_a = t_b = 1.0
    if attenuating:
        t_low, t_high = 1.0, 0.0
        for point in range(4):
            if point == 0:
                qx, qy = ax, ay
            elif point == 1:
                qx, qy = bx, by
            elif point == 2:
                qx, qy = path[PATH_START_X], path[PATH_START_Y]
            else:
                qx, qy = path[PATH_END_X], path[PATH_END_Y]
            sx, sy = cx - qx, cy - qy
            length = math.sqrt(sx * sx + sy * sy)
            optical = 0.0
            if length > 0.0:
                ux, uy = sx / length, sy / length
                for j in range(obstacles.shape[0]):
                    if obstacles[j, 3] > 0.0 and obstacles[j, 2] > 0.0:
                        optical += obstacles[j, 3] * _chord_along(obstacles[j, 0] - qx, obstacles[j, 1] - qy,
                                                                  obstacles[j, 2], ux, uy, length)
            t = math.exp(-optical) if optical > 0.0 else 1.0  # (most lines of sight cross nothing: exp(-0) = 1)
            if point == 0:
                t_a = t
            elif point == 1:
                t_b = t
            t_low, t_high = min(t_low, t), max(t_high, t)
    g = wa * a_law * t_a + wb * b_law * t_b
    error_sq = 0.0
    if g > 1e-300:
        law_error = (wa * a_model * a_law * t_a + wb * b_model * b_law * t_b) / g
        shadow = (t_high - t_low) * _INV_SQRT12 * (wa * a_law + wb * b_law) / g
        error_sq = law_error * law_error + shadow * shadow
    scale = min(signal, k_high * (wa * a_law + wb * b_law) * t_high)
    return g, error_sq * scale * scale


@njit(cache=True, error_model="numpy")
def add_reading(cells, params, obstacles, attenuating, reading, path):
    """Add one reading (its count rate and its ``path`` row) to every cell's sums ``A``, ``B``, ``C``, ``D``.

    Cells that the prior excludes are updated too (it costs less than testing them); the
    summary ignores them. Compiled with numpy's error model: Python's tests every division for
    zero, which keeps the loop without obstacles from vectorising (3x slower); every divisor
    here is positive (a distance floored at ``R_MIN``, a positive variance), so the results are
    the same to the bit.
    """
    ny, nx = cells.shape[1], cells.shape[2]
    _check_cells(cells, ny, nx)
    hx = (params[X_MAX] - params[X_MIN]) / nx
    hy = params[CEILING] / ny
    x0 = params[X_MIN] + 0.5 * hx
    net, variance = reading_terms(reading, params[DWELL], params[BACKGROUND], params[COUNTING] > 0.5, params[REL_ERROR])
    # The model's error (the path's spread, a shadow's edge crossed on the way) is a fraction of the
    # signal: of the reading's, but never more than the strongest source of the prior could give
    # at the cell, or a cell could hide a reading far beyond its reach behind a large error.
    signal = max(net, 0.0)
    k_high = math.exp(params[LOG_K_HIGH])
    floor = params[R_MIN] * params[R_MIN]
    net_sq = net * net
    wa, ax, ay = path[PATH_A + PATH_WEIGHT], path[PATH_A + PATH_X], path[PATH_A + PATH_Y]
    axx, axy, ayy = path[PATH_A + PATH_XX], path[PATH_A + PATH_XY], path[PATH_A + PATH_YY]
    wb, bx, by = path[PATH_B + PATH_WEIGHT], path[PATH_B + PATH_X], path[PATH_B + PATH_Y]
    bxx, bxy, byy = path[PATH_B + PATH_XX], path[PATH_B + PATH_XY], path[PATH_B + PATH_YY]
    a_cells, b_cells, c_cells, d_cells = cells[0], cells[1], cells[2], cells[3]
    excess = np.empty(nx)  # a row's model variance over the counting variance
    for iy in range(ny):
        cy = (iy + 0.5) * hy
        ady, bdy = ay - cy, by - cy
        if not attenuating:  # reading_model without obstacles written out, branch-free, so that the loop vectorises
            for ix in range(nx):
                cx = x0 + ix * hx
                adx, bdx = ax - cx, bx - cx
                a_inverse = 1.0 / max(adx * adx + ady * ady, floor)
                a_spread = (axx + ayy) * a_inverse
                a_along = (axx * adx * adx + 2.0 * axy * adx * ady + ayy * ady * ady) * a_inverse * a_inverse
                a_law = min(max(1.0 - a_spread + 4.0 * a_along, 0.25), 4.0) * a_inverse
                b_inverse = 1.0 / max(bdx * bdx + bdy * bdy, floor)
                b_spread = (bxx + byy) * b_inverse
                b_along = (bxx * bdx * bdx + 2.0 * bxy * bdx * bdy + byy * bdy * bdy) * b_inverse * b_inverse
                b_law = min(max(1.0 - b_spread + 4.0 * b_along, 0.25), 4.0) * b_inverse
                g = wa * a_law + wb * b_law
                error = (wa * 9.0 * a_spread * a_spread * a_law + wb * 9.0 * b_spread * b_spread * b_law) / g
                scale = min(signal, k_high * g)  # the model's error is of a signal the cell could give
                model = error * error * scale * scale
                w = 1.0 / (variance + model)
                wg = w * g
                a_cells[iy, ix] += wg * g
                b_cells[iy, ix] += wg * net
                c_cells[iy, ix] += w * net_sq
                excess[ix] = model / variance
            for ix in range(nx):  # (apart: the logarithm's call and branch would keep the loop above from vectorising)
                d_cells[iy, ix] += _log_excess(excess[ix])
        else:  # with the transmission along the path
            for ix in range(nx):
                g, model = reading_model(path, x0 + ix * hx, cy, obstacles, True, floor, signal, k_high)
                w = 1.0 / (variance + model)
                a_cells[iy, ix] += w * g * g
                b_cells[iy, ix] += w * g * net
                c_cells[iy, ix] += w * net_sq
                d_cells[iy, ix] += _log_excess(model / variance)


# -- the point estimate ---------------------------------------------------------------------------


@njit(cache=True)
def _path_law(xx, xy, yy, dx, dy, floor):
    """The path-averaged inverse-square law ``c / r^2`` (:func:`path_average`) for a source at offset
    ``(dx, dy)`` from the path's mean, and its gradient with respect to the source position."""
    distance_sq = dx * dx + dy * dy
    if distance_sq < floor:  # within the stand-off the reading is flat
        return 1.0 / floor, 0.0, 0.0
    inverse = 1.0 / distance_sq
    spread = (xx + yy) * inverse
    quadratic = xx * dx * dx + 2.0 * xy * dx * dy + yy * dy * dy
    factor = 1.0 - spread + 4.0 * quadratic * inverse * inverse
    if factor < 0.25 or factor > 4.0:  # clamped: the factor is held, the law alone varies
        factor = min(max(factor, 0.25), 4.0)
        scale = 2.0 * factor * inverse * inverse
        return factor * inverse, scale * dx, scale * dy
    # f = 1/r^2 - tr(S)/r^4 + 4 d^T S d / r^6; d/d(source) = -d/d(d)
    i2, i3, i4 = inverse * inverse, inverse * inverse * inverse, inverse * inverse * inverse * inverse
    trace = xx + yy
    sdx, sdy = xx * dx + xy * dy, xy * dx + yy * dy
    radial = -2.0 * i2 + 4.0 * trace * i3 - 24.0 * quadratic * i4
    fx = radial * dx + 8.0 * sdx * i3
    fy = radial * dy + 8.0 * sdy * i3
    return factor * inverse, -fx, -fy


@njit(cache=True)
def _fit_terms(x, y, log_k, positions, readings, paths, count, params, obstacles, attenuating, weights,
               want_normal, normal):
    """The weighted sum of squares at ``(x, y, log k)`` and, with ``want_normal``, the normal
    equations ``[J^T W J | J^T W r]`` ``[3, 4]`` of the Gauss-Newton step; ``weights`` fixed."""
    k = math.exp(log_k)
    floor = params[R_MIN] * params[R_MIN]
    dwell, background, counting, relative_error = params[DWELL], params[BACKGROUND], params[COUNTING] > 0.5, params[REL_ERROR]
    chi2 = 0.0
    if want_normal:
        normal[:, :] = 0.0
    for i in range(count):
        net, _ = reading_terms(readings[i], dwell, background, counting, relative_error)
        g = gx = gy = 0.0
        for half in (PATH_A, PATH_B):
            weight = paths[i, half + PATH_WEIGHT]
            if weight <= 0.0:
                continue
            qx, qy = paths[i, half + PATH_X], paths[i, half + PATH_Y]
            law, lx, ly = _path_law(paths[i, half + PATH_XX], paths[i, half + PATH_XY], paths[i, half + PATH_YY],
                                    qx - x, qy - y, floor)
            if attenuating:  # the transmission from the half's mean and its gradient (written out: it runs per reading)
                optical, ox, oy = 0.0, 0.0, 0.0
                for j in range(obstacles.shape[0]):
                    mu = obstacles[j, 3]
                    if mu > 0.0:
                        d, cgx, cgy = chord_with_gradient(qx, qy, x, y, obstacles[j, 0], obstacles[j, 1], obstacles[j, 2])
                        optical += mu * d
                        ox += mu * cgx
                        oy += mu * cgy
                t = math.exp(-optical)
                lx, ly = t * lx - law * t * ox, t * ly - law * t * oy
                law *= t
            g += weight * law
            gx += weight * lx
            gy += weight * ly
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
    """The readings' weights ``1 / sigma^2`` for a source near ``(x, y)`` (the model error's geometry
    from there); returns their ``D``, ``sum_i log(sigma_i^2 / v_i)`` (module docstring)."""
    floor = params[R_MIN] * params[R_MIN]
    k_high = math.exp(params[LOG_K_HIGH])
    dwell, background, counting, relative_error = params[DWELL], params[BACKGROUND], params[COUNTING] > 0.5, params[REL_ERROR]
    log_excess = 0.0
    for i in range(count):
        net, variance = reading_terms(readings[i], dwell, background, counting, relative_error)
        _, model = reading_model(paths[i], x, y, obstacles, attenuating, floor, max(net, 0.0), k_high)  # as the cells'
        weights[i] = 1.0 / (variance + model)
        log_excess += _log_excess(model / variance)
    return log_excess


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
    dwell, background, counting, relative_error = params[DWELL], params[BACKGROUND], params[COUNTING] > 0.5, params[REL_ERROR]
    top = 0.0
    for i in range(count):
        net, variance = reading_terms(readings[i], dwell, background, counting, relative_error)
        if net > 0.0:
            top = max(top, net * net / math.sqrt(variance))
    if not top > 0.0:
        return False
    used = 0
    for i in range(count):
        net, variance = reading_terms(readings[i], dwell, background, counting, relative_error)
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
    # a ridge of each column's own scale (the columns lie orders of magnitude apart: 1 / y_i is
    # some 1e-4 of the positions', and one ridge of the trace would swamp the strength's column)
    scale = normal[0, 0] + normal[1, 1] + normal[2, 2] + normal[3, 3]
    for r in range(4):
        normal[r, r] += 1e-12 * (normal[r, r] if normal[r, r] > 0.0 else scale)
    if not _solve_small(normal, rhs) or not rhs[3] > 0.0:
        return False
    out[0] = min(max(rhs[0], params[X_MIN]), params[X_MAX])
    out[1] = min(max(rhs[1], 0.0), params[CEILING])
    out[2] = min(max(math.log(rhs[3]), params[LOG_K_LOW]), params[LOG_K_HIGH])
    return True


@njit(cache=True)
def _refine(x, y, log_k, positions, readings, paths, count, params, obstacles, attenuating, max_iterations,
            weights, result):
    """Levenberg-Marquardt on ``(x, y, log k)`` from a start, within the prior's box (the arena, or
    ``PRIOR_MARGIN`` inside it) and the strength prior.

    ``result`` ``[FIT_WIDTH]`` receives ``(x, y, log k, chi2, iterations, converged, D)``: the
    iterations hold the readings' weights of the start, the chi-square, ``D`` and the normal
    matrix are those of the weights where the fit ended (so that fits ending in one basin score
    alike wherever they started); returns the
    normal matrix at the result ``[3, 4]`` (its left block ``J^T W J`` gives the covariance).
    Marquardt's diagonal scaling; a parameter on its bound whose step points outward is held
    there and the step is solved for the others (projection alone would crawl along the bound).
    """
    margin = params[PRIOR_MARGIN]
    low = np.array([params[X_MIN] + margin, margin, params[LOG_K_LOW]])
    high = np.array([params[X_MAX] - margin, params[CEILING] - margin, params[LOG_K_HIGH]])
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
    for _ in range(int(max_iterations)):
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
    log_excess = _fit_weights(p[0], p[1], positions, readings, paths, count, params, obstacles, attenuating, weights)
    chi2 = _fit_terms(p[0], p[1], p[2], positions, readings, paths, count, params, obstacles, attenuating, weights,
                      True, normal)
    result[0], result[1], result[2], result[3] = p[0], p[1], p[2], chi2
    result[4], result[5], result[6] = iterations, 1.0 if converged else 0.0, log_excess
    return normal


# -- the summary ------------------------------------------------------------------------------------


_DISC_ANGLES = 16
"""Midpoint-rule angles over a quadrant in :func:`_gaussian_disc_mass`."""


@njit(cache=True)
def _disc_spreads(l1, l2, spreads):
    """The directional variances ``s(phi)`` of a centred 2-D normal with covariance eigenvalues
    ``l1``, ``l2`` at the angles of :func:`_gaussian_disc_mass` into ``spreads``; returns their sum."""
    whole = 0.0
    n = spreads.shape[0]
    for q in range(n):
        phi = (q + 0.5) * (0.5 * math.pi / n)
        c, s = math.cos(phi), math.sin(phi)
        spreads[q] = 1.0 / (c * c / l1 + s * s / l2)
        whole += spreads[q]
    return whole


@njit(cache=True)
def _gaussian_disc_mass(radius, spreads, whole):
    """``P(|X| <= radius)`` for a centred 2-D normal of directional variances ``spreads`` (summing
    to ``whole``, from :func:`_disc_spreads`).

    In polar coordinates the radial integral is closed: ``P = 1/(2 pi sqrt(l1 l2)) int
    s(phi) (1 - exp(-radius^2 / (2 s(phi)))) dphi`` with ``1 / s = cos^2/l1 + sin^2/l2`` and
    ``int s dphi = 2 pi sqrt(l1 l2)``; the angle is integrated by the midpoint rule over a
    quadrant (the integrand's symmetry). The spreads depend on the normal alone, so a search over
    the radius computes them once.
    """
    if radius <= 0.0:
        return 0.0
    inside = 0.0
    for q in range(spreads.shape[0]):
        inside += spreads[q] * (1.0 - math.exp(-0.5 * radius * radius / spreads[q]))
    return inside / whole  # the same rule for the whole plane, so that the mass tends to exactly 1


@njit(cache=True, fastmath=True, error_model="numpy")
def _profile_chi_square(cells, prior, k_low, k_high, q_cells):
    """Each cell's ``chi2 + D`` at its best strength in ``[k_low, k_high]`` into ``q_cells`` (1e300
    outside the prior); returns the smallest. (``fastmath`` and numpy's error model, whose
    division does not test for zero, as Python's does: this branch-free loop over finite sums
    vectorises.)"""
    ny, nx = prior.shape
    best = 1e300
    for iy in range(ny):
        for ix in range(nx):
            a, b, c = cells[0, iy, ix], cells[1, iy, ix], cells[2, iy, ix]
            k = min(max(b / max(a, 1e-300), k_low), k_high)
            q = a * k * k - 2.0 * b * k + c + cells[3, iy, ix]
            q = q if prior[iy, ix] > 0.0 else 1e300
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
def _explains_exactly(chi2, count):
    """Whether a fit explains noiseless readings that its model holds exact (:func:`_point_readings`)
    well enough to be trusted: within a tenth of a standard deviation a reading (readings rounded
    to whole counts per second still are; the wrong basins measured leave 0.3 a reading or more)."""
    return chi2 <= 0.01 * count


@njit(cache=True)
def _point_readings(paths, count):
    """Whether every reading was taken at one point (both halves of its path there, without
    spread): then the readings' model is exact, with no path-average error."""
    for i in range(count):
        path = paths[i]
        x, y = path[PATH_A + PATH_X], path[PATH_A + PATH_Y]
        for half in (PATH_A, PATH_B):
            if path[half + PATH_XX] != 0.0 or path[half + PATH_XY] != 0.0 or path[half + PATH_YY] != 0.0:
                return False
            if path[half + PATH_WEIGHT] > 0.0 and (path[half + PATH_X] != x or path[half + PATH_Y] != y):
                return False
        if path[PATH_START_X] != x or path[PATH_START_Y] != y or path[PATH_END_X] != x or path[PATH_END_Y] != y:
            return False
    return True


@njit(cache=True)
def _consistent(chi2, count):
    """Whether a fit's chi-square is within what counting noise could leave (the bound of
    :func:`_explains` with counting statistics, which noiseless readings meet too)."""
    dof = max(count - 3, 1)
    return chi2 <= dof + 4.0 * math.sqrt(2.0 * dof) + 10.0


MODES = 4
"""Distinct fits a summary hands to the next as warm starts (the posterior's basins)."""
_MAX_FITS = 40
"""Distinct fits a summary keeps: the starts of both rounds (up to 11) and the ring (24); past it
(the search of noiseless point readings, from every cell) a new fit takes the least likely one's place."""
FIT_WIDTH = 7
"""A fit's row: ``(x, y, log k, chi2, iterations, converged, D)``."""


@njit(cache=True)
def _fit_score(fit):
    """``chi2 + D`` of a fit's row: minus twice its log likelihood, up to a constant (module docstring)."""
    return fit[3] + fit[6]


@njit(cache=True)
def _best_fit(fits, n_fits):
    """The index of the fit of the smallest ``chi2 + D`` (the most likely)."""
    best = 0
    for f in range(1, n_fits):
        if _fit_score(fits[f]) < _fit_score(fits[best]):
            best = f
    return best


@njit(cache=True)
def _best_chi2(fits, n_fits):
    """The chi-square of the most likely fit (:func:`_best_fit`, by ``chi2 + D``), for the goodness-of-fit tests."""
    return fits[_best_fit(fits, n_fits), 3] if n_fits > 0 else np.inf


@njit(cache=True)
def _is_sharp(normal, width):
    """Whether a fit's position uncertainty (from its normal matrix) is narrower than ``width`` [m] every way."""
    covariance = np.empty((3, 3))
    if not _inverse3(normal, covariance):
        return False
    sxx, sxy, syy = covariance[0, 0], covariance[0, 1], covariance[1, 1]
    half_trace = 0.5 * (sxx + syy)
    root = math.sqrt(max(0.25 * (sxx - syy) ** 2 + sxy * sxy, 0.0))
    return half_trace - root > 0.0 and math.sqrt(half_trace + root) < width


@njit(cache=True)
def _fit_start(x, y, log_k, merge_only, positions, readings, paths, count, params, obstacles, attenuating,
               max_iterations, weights, fits, normals, tally):
    """Refine from one start; keep the fit as a new one, or in place of a kept fit that ended
    within 0.3 m of it (one basin) when it is more likely (a smaller ``chi2 + D``). A fit that
    ends where the prior puts no source (:func:`outside_prior`: inside an obstacle, or outside a
    drawn scene's region) is dropped, though the readings' likelihood may peak there (a source
    hidden by an obstacle). ``tally`` counts ``[fits, iterations]``;
    with ``merge_only`` a fit that would be new is dropped (the ring of starts about the best
    fit only polishes)."""
    fit = np.empty(FIT_WIDTH)
    normal = _refine(x, y, log_k, positions, readings, paths, count, params, obstacles, attenuating, max_iterations,
                     weights, fit)
    tally[1] += int(fit[4])
    if not math.isfinite(fit[3]) or outside_prior(fit[0], fit[1], params, obstacles):
        return
    for f in range(tally[0]):
        if (fits[f, 0] - fit[0]) ** 2 + (fits[f, 1] - fit[1]) ** 2 < 0.3 * 0.3:
            if _fit_score(fit) < _fit_score(fits[f]):
                fits[f, :] = fit
                normals[f] = normal
            return
    best = _best_fit(fits, tally[0]) if tally[0] > 0 else -1
    if merge_only and best >= 0:
        if _fit_score(fit) < _fit_score(fits[best]):
            fits[best, :] = fit
            normals[best] = normal
        return
    if tally[0] < fits.shape[0]:
        fits[tally[0], :] = fit
        normals[tally[0]] = normal
        tally[0] += 1
        return
    worst = 0  # (full: a new fit takes the place of the least likely, when it is more likely)
    for f in range(1, tally[0]):
        if _fit_score(fits[f]) > _fit_score(fits[worst]):
            worst = f
    if _fit_score(fit) < _fit_score(fits[worst]):
        fits[worst, :] = fit
        normals[worst] = normal


@njit(cache=True)
def _fit_cell(cell, nx, hx, hy, k_low, k_high, a_cells, b_cells, positions, readings, paths, count, params, obstacles,
              attenuating, max_iterations, weights, fits, normals, tally):
    """Refine from a grid cell's centre and its best strength, unless a kept fit ended within 0.5 m
    of it (its basin is that fit's)."""
    iy, ix = cell // nx, cell % nx
    cx, cy = params[X_MIN] + (ix + 0.5) * hx, (iy + 0.5) * hy
    for f in range(tally[0]):
        if (fits[f, 0] - cx) ** 2 + (fits[f, 1] - cy) ** 2 < 0.5 * 0.5:
            return
    a, b = a_cells[iy, ix], b_cells[iy, ix]
    k = min(max(b / a, k_low), k_high) if a > 1e-300 and b > 0.0 else math.sqrt(k_low * k_high)
    _fit_start(cx, cy, math.log(k), False, positions, readings, paths, count, params, obstacles, attenuating,
               max_iterations, weights, fits, normals, tally)


@njit(cache=True)
def _fit_cell_finely(cell, nx, hx, hy, k_low, k_high, positions, readings, paths, count, params, obstacles, attenuating,
                     max_iterations, weights, fits, normals, tally):
    """Refine from the best of a ``5 x 5`` lattice of points inside a grid cell, each at its best
    strength: a start a tenth of a cell from the truth where a basin is narrower than a cell."""
    iy, ix = cell // nx, cell % nx
    floor = params[R_MIN] * params[R_MIN]
    dwell, background, counting, relative_error = params[DWELL], params[BACKGROUND], params[COUNTING] > 0.5, params[REL_ERROR]
    best_q, best_x, best_y, best_k = np.inf, 0.0, 0.0, 0.0
    for sy in range(5):
        for sx in range(5):
            x = params[X_MIN] + (ix + (sx + 0.5) / 5.0) * hx
            y = (iy + (sy + 0.5) / 5.0) * hy
            if outside_prior(x, y, params, obstacles):
                continue
            a = b = c = 0.0
            for i in range(count):
                net, variance = reading_terms(readings[i], dwell, background, counting, relative_error)
                g, model = reading_model(paths[i], x, y, obstacles, attenuating, floor, max(net, 0.0), k_high)
                w = 1.0 / (variance + model)
                a += w * g * g
                b += w * g * net
                c += w * net * net
            k = min(max(b / a, k_low), k_high) if a > 1e-300 and b > 0.0 else math.sqrt(k_low * k_high)
            q = a * k * k - 2.0 * b * k + c
            if q < best_q:
                best_q, best_x, best_y, best_k = q, x, y, k
    if best_q < np.inf:
        _fit_start(best_x, best_y, math.log(best_k), False, positions, readings, paths, count, params, obstacles,
                   attenuating, max_iterations, weights, fits, normals, tally)


@njit(cache=True, error_model="numpy")
def summarize(cells, prior, params, obstacles, attenuating, positions, readings, paths, count, modes,
              settings, log_mass, report):
    """The posterior's report of one problem (the columns of ``report``) from its cells and readings.

    ``prior`` ``[NY, NX]`` holds each cell's share of the position prior (:func:`clear_cells`); ``modes`` ``[MODES, 3]`` holds the distinct fits of the last summary ``(x, y, log k)``, best
    first (NaN rows for none): the warm starts of the refinement, and on return this summary's
    fits; ``settings`` is ``[credible_mass, reliable_radius, mode_separation,
    max_iterations]``; ``log_mass`` ``[NY, NX]`` receives the normalised log posterior mass of
    each cell (``-inf`` where there is none), for policies that read the whole posterior: a sharp
    mode's mass in the cell that holds its centre (which may straddle an obstacle's surface, its
    own centre inside), ``-inf`` in the other cells it holds.

    The posterior is the cells' masses, except about every refined fit sharper than a cell,
    where the fit's Laplace approximation (its Gauss-Newton covariance and the integral under
    it) replaces the cells within 1.5 cells of it: cell centres would miss a sharp peak between
    them, and treating every sharp basin alike keeps a wrong one from taking the mass of a right
    one whose peak fell between centres.
    """
    ny, nx = prior.shape
    _check_cells(cells, ny, nx)
    hx = (params[X_MAX] - params[X_MIN]) / nx
    hy = params[CEILING] / ny
    log_area = math.log(hx * hy)
    a_cells, b_cells, c_cells, d_cells = cells[0], cells[1], cells[2], cells[3]
    k_low, k_high = math.exp(params[LOG_K_LOW]), math.exp(params[LOG_K_HIGH])
    report[N_READINGS] = count
    # 1. each cell's chi-square minimised over the strength (a lower bound of what the cell can
    # explain), to skip the cells out of the running and to find the basins of the fit
    q_cells = np.empty((ny, nx))
    best_q = _profile_chi_square(cells, prior, k_low, k_high, q_cells)
    # 2. the log posterior of the cells in the running, up to a constant, and the lowest local
    # minima of the chi-square among them: the starts of the refinement
    active_y = np.empty(ny * nx, dtype=np.int64)  # the cells in the running, by row and column
    active_x = np.empty(ny * nx, dtype=np.int64)
    n_active = 0
    n_top = 6
    top = np.full(n_top, np.inf)
    top_cell = np.full(n_top, -1)
    peak = -np.inf
    cut = best_q + 60.0
    for iy in range(ny):
        for ix in range(nx):
            q = q_cells[iy, ix]
            share = prior[iy, ix]
            if q > cut or not share > 0.0:  # (out of the running, or out of the prior: a prior of no cell leaves none)
                log_mass[iy, ix] = -np.inf
                continue
            value = -0.5 * (c_cells[iy, ix] + d_cells[iy, ix]) + log_strength_integral(a_cells[iy, ix], b_cells[iy, ix],
                                                                                        k_low, k_high)
            if share < 1.0:  # a cell on the support's edge: the prior mass of its part inside
                value += math.log(share)
            log_mass[iy, ix] = value
            peak = max(peak, value)
            active_y[n_active], active_x[n_active] = iy, ix
            n_active += 1
            if q < top[n_top - 1]:  # a local minimum that ranks (written out: a helper call costs more here)
                lowest = True
                oy = max(iy - 1, 0)
                while lowest and oy < min(iy + 2, ny):  # (most cells lie on a slope: stop at the first lower neighbour)
                    for ox in range(max(ix - 1, 0), min(ix + 2, nx)):
                        if q_cells[oy, ox] < q:
                            lowest = False
                            break
                    oy += 1
                if lowest:
                    slot = n_top - 1
                    while slot > 0 and q < top[slot - 1]:
                        top[slot], top_cell[slot] = top[slot - 1], top_cell[slot - 1]
                        slot -= 1
                    top[slot], top_cell[slot] = q, iy * nx + ix
    if peak == -np.inf:  # no allowed cell at all (an arena full of obstacles)
        _report_nothing(params, report)
        modes[:, :] = np.nan
        return
    # 3. the fits: Levenberg-Marquardt from the previous estimate, the grid's basins that carry
    # posterior weight and the closed-form guess; when the best fit does not explain the readings,
    # from the other basins and a ring of starts about it too. Each distinct end is kept.
    fits = np.empty((_MAX_FITS, FIT_WIDTH))
    normals = np.empty((_MAX_FITS, 3, 4))
    tally = np.zeros(2, dtype=np.int64)  # [fits kept, iterations]
    weights = np.empty(max(count, 1))
    fitted = count >= 3  # three parameters
    warm = False
    exact = False
    if fitted:
        for m in range(modes.shape[0]):
            if math.isfinite(modes[m, 0]) and math.isfinite(modes[m, 1]) and math.isfinite(modes[m, 2]):
                _fit_start(modes[m, 0], modes[m, 1], modes[m, 2], False, positions, readings, paths, count, params,
                           obstacles, attenuating, settings[3], weights, fits, normals, tally)
                warm = True
        for rank in range(3):
            cell = top_cell[rank]
            if cell >= 0 and log_mass[cell // nx, cell % nx] >= peak - 12.0:
                _fit_cell(cell, nx, hx, hy, k_low, k_high, a_cells, b_cells, positions, readings, paths, count, params,
                          obstacles, attenuating, settings[3], weights, fits, normals, tally)
        explained = tally[0] > 0 and _explains(_best_chi2(fits, tally[0]), count, params)
        guess = np.empty(3)
        if (tally[0] == 0 or not explained or not warm) and count >= 4 \
                and linearised_guess(positions, readings, count, params, guess):
            _fit_start(guess[0], guess[1], guess[2], False, positions, readings, paths, count, params, obstacles,
                       attenuating, settings[3], weights, fits, normals, tally)
            explained = _explains(_best_chi2(fits, tally[0]), count, params)
        sharp = tally[0] > 0 and _is_sharp(normals[_best_fit(fits, tally[0])], 0.5 * max(hx, hy))
        if (sharp or (not explained and count >= 6)) and tally[0] > 0:
            # A sharp posterior can rank a cell centre in a wrong basin far above every centre of
            # the right one (out of the running: its peak falls between centres), but the right
            # basin still holds a local minimum of the cells' chi-square. So when the best fit is
            # sharper than a cell, or does not explain six readings or more (with fewer the
            # posterior is broad and the cells carry it), the lowest local minima of every cell
            # are refined too.
            top[:] = np.inf
            top_cell[:] = -1
            for iy in range(ny):
                for ix in range(nx):
                    _keep_if_local_minimum(q_cells, iy, ix, top, top_cell)
            for rank in range(n_top):
                if top_cell[rank] >= 0:
                    _fit_cell(top_cell[rank], nx, hx, hy, k_low, k_high, a_cells, b_cells, positions, readings, paths,
                              count, params, obstacles, attenuating, settings[3], weights, fits, normals, tally)
            best = _best_fit(fits, tally[0])
            centre_x, centre_y, centre_k = fits[best, 0], fits[best, 1], fits[best, 2]
            # (noiseless readings are explained exactly by the right basin, which a ring about
            # the best fit finds where a shadow's edge splits it; with counting noise that is
            # the noise's to blur)
            for ring in range(0 if explained or params[COUNTING] > 0.5 else 3):
                radius = (0.1, 0.25, 0.5)[ring]
                for direction in range(8):
                    angle = (direction + 0.5 * ring) * (0.25 * math.pi)
                    _fit_start(centre_x + radius * math.cos(angle), centre_y + radius * math.sin(angle), centre_k, True,
                               positions, readings, paths, count, params, obstacles, attenuating, settings[3], weights,
                               fits, normals, tally)
        exact = params[COUNTING] < 0.5 and _point_readings(paths, count)
        if exact and tally[0] > 0 and not _explains(_best_chi2(fits, tally[0]), count, params):
            # Noiseless readings each taken at one point: the model is exact, so the right basin
            # explains them to the last digits and a fit that does not is a wrong basin. Every cell
            # the prior allows is a start then (a narrow basin's cell may be out of the running),
            # the lowest chi2 + D first, until a fit explains them to the last digits. (Readings
            # rounded, which none does, pay the whole search: some 10 ms a problem on the default grid.)
            flat = q_cells.ravel()
            for c in np.argsort(flat):
                if flat[c] >= 1e300:
                    break
                _fit_cell_finely(c, nx, hx, hy, k_low, k_high, positions, readings, paths, count, params,
                                 obstacles, attenuating, settings[3], weights, fits, normals, tally)
                if _explains(_best_chi2(fits, tally[0]), count, params):
                    break
    n_fits = tally[0]
    fitted = n_fits > 0
    best = _best_fit(fits, n_fits) if fitted else -1
    # (readings the model holds exact, noiseless and at points, that the best fit does not explain
    # hold no reliable estimate: the search missed the basin that does)
    unexplained = fitted and exact and not _explains_exactly(fits[best, 3], count)
    # 4. the sharp modes: Laplace's approximation about every converged fit narrower than a cell
    components = np.zeros((n_fits, 6))  # log mass relative to the peak cell, x, y, cov xx, xy, yy
    n_components = 0
    central = -1  # the component of the best fit, if it is one
    covariance3 = np.empty((3, 3))
    for f in range(n_fits):
        if fits[f, 5] < 0.5 or not _inverse3(normals[f], covariance3):
            continue
        sxx, sxy, syy = covariance3[0, 0], covariance3[0, 1], covariance3[1, 1]
        half_trace = 0.5 * (sxx + syy)
        root = math.sqrt(max(0.25 * (sxx - syy) ** 2 + sxy * sxy, 0.0))
        det3 = (covariance3[0, 0] * (covariance3[1, 1] * covariance3[2, 2] - covariance3[1, 2] ** 2)
                - covariance3[0, 1] * (covariance3[0, 1] * covariance3[2, 2] - covariance3[1, 2] * covariance3[0, 2])
                + covariance3[0, 2] * (covariance3[0, 1] * covariance3[1, 2] - covariance3[1, 1] * covariance3[0, 2]))
        log_laplace = -0.5 * _fit_score(fits[f]) + 3.0 * _LOG_SQRT_2PI + 0.5 * math.log(max(det3, 1e-300)) - peak
        # (a mode of no weight beside the best cell, e^-30 of it, neither counts nor holds cells)
        if half_trace - root > 0.0 and det3 > 0.0 and math.sqrt(half_trace + root) < 0.5 * max(hx, hy) \
                and log_laplace > log_area - 30.0:
            row = components[n_components]
            row[0] = log_laplace
            row[1], row[2], row[3], row[4], row[5] = fits[f, 0], fits[f, 1], sxx, sxy, syy
            if f == best:
                central = n_components
            n_components += 1
    # 5. normalise: the cells (but those a sharp mode holds) and the sharp modes
    replace_sq = (1.5 * max(hx, hy)) ** 2
    # the masses are summed relative to e^shift: 1 (the peak cell's scale), unless a sharp mode
    # outweighs the best cell by so much that its mass would overflow (a fit far better than every
    # cell centre: thousands of counts a reading within a few metres of the source)
    shift = 0.0
    for m in range(n_components):
        shift = max(shift, components[m, 0] - 600.0)
    total = 0.0
    for m in range(n_components):
        total += math.exp(components[m, 0] - shift)
    mass = np.empty(n_active)  # each cell's mass relative to the peak cell's (times e^-shift), then normalised
    mean_x = mean_y = 0.0
    kept = 0
    for c in range(n_active):
        iy, ix = active_y[c], active_x[c]
        cx, cy = params[X_MIN] + (ix + 0.5) * hx, (iy + 0.5) * hy
        held = False
        for m in range(n_components):
            if (cx - components[m, 1]) ** 2 + (cy - components[m, 2]) ** 2 < replace_sq:
                held = True
        if held:
            log_mass[iy, ix] = -np.inf
            continue
        log_mass[iy, ix] = log_mass[iy, ix] - peak + log_area
        m_c = math.exp(log_mass[iy, ix] - shift)
        total += m_c
        mean_x += m_c * cx
        mean_y += m_c * cy
        mass[kept] = m_c
        active_y[kept], active_x[kept] = active_y[c], active_x[c]
        kept += 1
    n_active = kept
    log_total = math.log(total) + shift
    inverse_total = 1.0 / total  # of the shifted masses
    for m in range(n_components):
        components[m, 0] = math.exp(components[m, 0] - log_total)  # now the mode's posterior mass
    if fitted:
        ex, ey, log_k, chi2, converged = fits[best, 0], fits[best, 1], fits[best, 2], fits[best, 3], fits[best, 5]
    else:  # too few readings to fit three parameters, or every fit ended where the prior puts no
        # source: the posterior mean stands for the estimate, or where that lies there too (mass on
        # an arc about an obstacle) the most probable cell's allowed point (its centre, or on a cell
        # straddling the support's edge the point of its share's lattice nearest the centre)
        ex, ey = mean_x * inverse_total, mean_y * inverse_total
        if outside_prior(ex, ey, params, obstacles):
            top_mass = -1.0
            for c in range(n_active):
                if mass[c] > top_mass:
                    x0 = params[X_MIN] + active_x[c] * hx
                    px, py, found = _allowed_point(x0, x0 + hx, active_y[c] * hy, (active_y[c] + 1) * hy, params,
                                                   obstacles)
                    if found:
                        top_mass, ex, ey = mass[c], px, py
        log_k, chi2, converged = 0.5 * (params[LOG_K_LOW] + params[LOG_K_HIGH]), 0.0, 0.0
    if not (math.isfinite(ex) and math.isfinite(ey) and math.isfinite(log_total)):
        # (masses that over- or underflow every float: a prior spanning some 1e300 with readings from
        # the ground's own surface) no estimate to report, and none reliable; the image the prior
        _report_nothing(params, report)
        modes[:, :] = np.nan
        allowed = 0.0
        for iy in range(ny):
            for ix in range(nx):
                allowed += prior[iy, ix]
        for iy in range(ny):
            for ix in range(nx):
                log_mass[iy, ix] = math.log(prior[iy, ix] / allowed) if prior[iy, ix] > 0.0 else -np.inf
        return
    # 6. moments, entropy, the modes and the radial distribution of the mass about the estimate
    separation = settings[2]
    sep_sq = separation * separation
    cxx = cxy = cyy = 0.0
    entropy = 0.0
    mode_mass = 0.0
    second_x = second_y = 0.0
    second_best = -1.0  # the mass of the best cell or sharp mode outside the estimate's mode
    n_bins = 512
    reach = math.sqrt((params[X_MAX] - params[X_MIN]) ** 2 + params[CEILING] ** 2) + max(hx, hy)
    bin_width = reach / n_bins
    density = np.zeros(n_bins + 2)  # changes of the radial density, per bin
    offset = np.zeros(n_bins + 1)  # corrections of a bin's mass where a density starts or stops inside it
    for c in range(n_active):
        iy, ix = active_y[c], active_x[c]
        log_mass[iy, ix] -= log_total
        m_c = mass[c] * inverse_total
        dx, dy = params[X_MIN] + (ix + 0.5) * hx - ex, (iy + 0.5) * hy - ey
        cxx += m_c * (dx * dx + hx * hx / 12.0)
        cxy += m_c * dx * dy
        cyy += m_c * (dy * dy + hy * hy / 12.0)
        if m_c > 0.0:  # (the density over the part of the cell the prior holds)
            entropy -= m_c * (log_mass[iy, ix] - log_area - (math.log(prior[iy, ix]) if prior[iy, ix] < 1.0 else 0.0))
        if dx * dx + dy * dy <= sep_sq:
            mode_mass += m_c
        elif m_c > second_best:
            second_best, second_x, second_y = m_c, ex + dx, ey + dy
        if m_c > 1e-9:
            # the cell's mass spread evenly over the distances its square spans from the estimate
            near_x, near_y = max(abs(dx) - 0.5 * hx, 0.0), max(abs(dy) - 0.5 * hy, 0.0)
            far_x, far_y = abs(dx) + 0.5 * hx, abs(dy) + 0.5 * hy
            _spread_radially(math.sqrt(near_x * near_x + near_y * near_y) / bin_width,
                             math.sqrt(far_x * far_x + far_y * far_y) / bin_width, m_c, density, offset, n_bins)
    l1 = l2 = 0.0
    for m in range(n_components):
        m_k = components[m, 0]
        # the mode's mass goes to the cell that holds its centre, so that log_mass sums to 1 (an
        # image of the posterior shows a sharp mode)
        ix = min(max(int((components[m, 1] - params[X_MIN]) / hx), 0), nx - 1)
        iy = min(max(int(components[m, 2] / hy), 0), ny - 1)
        if m_k > 0.0:
            log_mass[iy, ix] = _logaddexp(log_mass[iy, ix], math.log(m_k))
        dx, dy = components[m, 1] - ex, components[m, 2] - ey
        sxx, sxy, syy = components[m, 3], components[m, 4], components[m, 5]
        cxx += m_k * (sxx + dx * dx)
        cxy += m_k * (sxy + dx * dy)
        cyy += m_k * (syy + dy * dy)
        half_trace = 0.5 * (sxx + syy)
        root = math.sqrt(max(0.25 * (sxx - syy) ** 2 + sxy * sxy, 0.0))
        big, small = half_trace + root, half_trace - root
        entropy += m_k * (1.0 + 2.0 * _LOG_SQRT_2PI + 0.5 * math.log(big * small) - math.log(max(m_k, 1e-300)))
        if dx * dx + dy * dy <= sep_sq:
            mode_mass += m_k
        elif m_k > second_best:
            second_best, second_x, second_y = m_k, components[m, 1], components[m, 2]
        if m == central:
            l1, l2 = big, small  # about the estimate itself: its disc mass exactly, below
        elif m_k > 1e-9:  # elsewhere: its mass spread over its distances from the estimate, +-2 sigma
            distance, sigma = math.sqrt(dx * dx + dy * dy), math.sqrt(big)
            _spread_radially(max(distance - 2.0 * sigma, 0.0) / bin_width, (distance + 2.0 * sigma) / bin_width, m_k,
                             density, offset, n_bins)
    # the credible radius: the smallest disc about the estimate holding credible_mass of the posterior
    goal = settings[0]
    cumulative = np.empty(n_bins + 1)
    rate = 0.0
    running = 0.0
    for q in range(n_bins):
        cumulative[q] = running  # the mass within q bin widths (but the central mode's)
        rate += density[q]
        density[q] = rate + offset[q]  # now the mass in bin q
        running += density[q]
    cumulative[n_bins] = running
    central_mass = components[central, 0] if central >= 0 else 0.0
    low_r, high_r = 0.0, reach
    if central < 0:  # read the crossing off the cumulative mass
        q = 0
        while q < n_bins and cumulative[q + 1] < goal:
            q += 1
        if q < n_bins and density[q] > 0.0:
            high_r = (q + (goal - cumulative[q]) / density[q]) * bin_width
        elif q < n_bins:
            high_r = (q + 1) * bin_width
    else:  # with the central mode's Gaussian: bisection
        spreads = np.empty(_DISC_ANGLES)
        whole = _disc_spreads(l1, l2, spreads)
        for _ in range(40):
            mid = 0.5 * (low_r + high_r)
            position = mid / bin_width
            q = min(int(position), n_bins - 1)
            inside = cumulative[q] + (position - q) * density[q] if position < n_bins else running
            inside += central_mass * _gaussian_disc_mass(mid, spreads, whole)
            if inside >= goal:
                high_r = mid
            else:
                low_r = mid
            if high_r - low_r < 1e-3:  # a millimetre
                break
    radius = high_r
    # the second mode's mass: about it, outside the first mode
    second_mass = 0.0
    if second_best >= 0.0:
        for c in range(n_active):
            iy, ix = active_y[c], active_x[c]
            cx, cy = params[X_MIN] + (ix + 0.5) * hx, (iy + 0.5) * hy
            if (cx - ex) ** 2 + (cy - ey) ** 2 > sep_sq and (cx - second_x) ** 2 + (cy - second_y) ** 2 <= sep_sq:
                second_mass += mass[c] * inverse_total
        for m in range(n_components):
            mx, my = components[m, 1], components[m, 2]
            if (mx - ex) ** 2 + (my - ey) ** 2 > sep_sq and (mx - second_x) ** 2 + (my - second_y) ** 2 <= sep_sq:
                second_mass += components[m, 0]
    _keep_modes(fits, n_fits, modes)
    report[EST_X], report[EST_Y], report[LOG_K] = ex, ey, log_k
    report[COV_XX], report[COV_XY], report[COV_YY] = cxx, cxy, cyy
    report[RADIUS] = radius
    report[ENTROPY] = entropy
    report[MODE_MASS] = min(mode_mass, 1.0)
    report[SECOND_X], report[SECOND_Y], report[SECOND_MASS] = second_x, second_y, min(second_mass, 1.0)
    # reliable: a tight posterior whose fit explains the readings. Without a fit (fewer than three
    # readings) the cells alone can show a ridge thinner than a cell as a few cell centres, and readings
    # that no source of the prior explains (no signal above the background anywhere) are not tight
    # about the truth either.
    report[RELIABLE] = 1.0 if fitted and radius <= settings[1] and _consistent(chi2, count) and not unexplained else 0.0
    report[CHI2] = chi2
    report[ITERATIONS] = tally[1]
    report[CONVERGED] = converged


@njit(cache=True)
def _keep_modes(fits, n_fits, modes):
    """The best ``MODES`` distinct fits ``(x, y, log k)`` into ``modes``, by ``chi2 + D`` (NaN rows for none)."""
    modes[:, :] = np.nan
    taken = np.zeros(max(n_fits, 1), dtype=np.bool_)
    for m in range(min(modes.shape[0], n_fits)):
        best = -1
        for f in range(n_fits):
            if not taken[f] and (best < 0 or _fit_score(fits[f]) < _fit_score(fits[best])):
                best = f
        taken[best] = True
        modes[m, 0], modes[m, 1], modes[m, 2] = fits[best, 0], fits[best, 1], fits[best, 2]


@njit(cache=True)
def _spread_radially(near, far, mass, density, offset, n_bins):
    """Add ``mass`` spread evenly over the distances ``[near, far]`` (in bins) to the radial
    histogram: the constant density between them kept as its change at either end, and the part
    of the end bins outside the span as a correction of those bins' mass."""
    far = min(far, n_bins - 1e-9)
    near = min(near, far)
    per = mass / max(far - near, 1e-12)
    first, last = int(near), int(far)
    density[first] += per
    density[last + 1] -= per
    offset[first] -= per * (near - first)
    offset[last] -= per * (last + 1 - far)


@njit(cache=True)
def _report_nothing(params, report):
    """The report of a problem whose prior allows no cell (an arena full of obstacles): the
    arena's centre, an uncertainty as wide as the arena, nothing reliable."""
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



# -- the batched, from-scratch form ---------------------------------------------------------------------


def _estimate_batch(positions, readings, paths, counts, params, obstacles, previous, settings, grid_x, grid_y,
                    report, log_mass):
    """Every problem's posterior from all its readings, independently (compiled serial and parallel below)."""
    n = positions.shape[0]
    for e in prange(n):
        cells = np.empty((CELL_SUMS, grid_y, grid_x))
        prior = np.empty((grid_y, grid_x))
        attenuating = False
        for j in range(obstacles.shape[1]):
            if obstacles[e, j, 3] > 0.0 and obstacles[e, j, 2] > 0.0:
                attenuating = True
        clear_cells(cells, prior, params[e], obstacles[e])
        for i in range(counts[e]):
            add_reading(cells, params[e], obstacles[e], attenuating, readings[e, i], paths[e, i])
        summarize(cells, prior, params[e], obstacles[e], attenuating, positions[e], readings[e], paths[e],
                  counts[e], previous[e], settings, log_mass[e], report[e])


_estimate_serial, _estimate_parallel = serial_and_parallel(_estimate_batch)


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
        reliable: ``credible_radius <= reliable_radius`` (2 m), from a fit (three readings or more, outside every obstacle)
            that explains the readings.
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
    rows[:, PRIOR_MARGIN:] = 0.0  # the arena-wide prior
    return rows


DEFAULT_STRENGTH_RANGE = (5.0e3, 5.0e4)
"""The default environment's source strengths [cps m^2], the default prior's centre."""


_FAR = 1.0e6
"""Positions farther than this [m] outside the arena count as this far: a reading from there carries no
information either way, and their squares stay finite."""


def _finite_array(value, name: str, shape=None) -> np.ndarray:
    """``value`` as a float64 array of real numbers (:func:`~drone_rad_env.validation.number_array`:
    no booleans, complex numbers, strings or ragged rows; NaN and infinities are left to the
    caller), broadcast to ``shape`` when given, or a ``ValueError`` naming ``name``."""
    array = number_array(value, name)
    if shape is not None:
        try:
            array = np.broadcast_to(array, shape)
        except ValueError:
            raise ValueError(f"{name} must have shape {shape} (or broadcast to it), got {array.shape}") from None
    return array


def _valid_array(value) -> np.ndarray:
    """``valid`` as a bool array, or a ``ValueError``: numbers, strings and objects are not cast to
    booleans (``0.2`` and ``"no"`` would both read as True)."""
    try:
        array = np.asarray(value)
    except ValueError:  # rows of different lengths
        raise ValueError(f"valid must be booleans (a bool array of the readings' shape), got {value!r}") from None
    if array.dtype != np.bool_:
        raise ValueError(f"valid must be booleans (a bool array of the readings' shape), got dtype {array.dtype}: {value!r}")
    return array


_PSD_TOLERANCE = 1.0e-9
"""How far ``xy^2`` may exceed ``xx yy`` in a path covariance, relative to the larger variance squared (rounding)."""


def _held_covariances(spread: np.ndarray, used: np.ndarray, name: str, slack: np.ndarray | float = 0.0) -> np.ndarray:
    """The covariances ``(xx, xy, yy)`` of ``spread`` ``[B, n, 3]``, held within 1e12 m^2 and still
    semi-definite (a clamped ``xy`` within ``sqrt(xx yy)`` of the clamped variances), once those of
    the ``used`` readings are checked positive semi-definite (:func:`_positive_semidefinite`), or
    their ``|xy|`` within ``slack`` [m^2] of ``sqrt(xx yy)``: the rounding of a covariance computed
    as ``E[xy] - E[x] E[y]`` (a hover's is zero up to some ``1e-15 x y``).

    Raises:
        ValueError: a used reading's covariance is not positive semi-definite, naming ``name``,
            the reading and its problem.
    """
    with np.errstate(invalid="ignore", over="ignore", under="ignore"):
        rounded = np.abs(spread[..., 1]) <= np.sqrt(np.maximum(spread[..., 0], 0.0)) * np.sqrt(np.maximum(spread[..., 2], 0.0)) + slack
    rounded &= np.isfinite(spread).all(axis=-1) & (spread[..., 0] >= 0) & (spread[..., 2] >= 0)
    semidefinite = _positive_semidefinite(spread) | rounded | ~used
    if not semidefinite.all():
        b, i = np.argwhere(~semidefinite)[0]
        raise ValueError(f"{name} must be positive semi-definite covariances (xx, xy, yy): xx >= 0, yy >= 0 and "
                         f"xy^2 <= xx * yy (to {_PSD_TOLERANCE:g} of the larger variance squared), got "
                         f"{tuple(float(v) for v in spread[b, i])} for reading {int(i)} of problem {int(b)}")
    held = np.minimum(spread, 1e12)
    clamped = (spread[..., 0] > 1e12) | (spread[..., 2] > 1e12) | (np.abs(spread[..., 1]) > 1e12)
    if clamped.any():
        with np.errstate(under="ignore"):  # (a tiny variance beside a clamped one: the bound is 0, as it should be)
            bound = np.sqrt(np.maximum(held[..., 0], 0.0) * np.maximum(held[..., 2], 0.0))
        held[..., 1] = np.where(clamped, np.clip(spread[..., 1], -bound, bound), held[..., 1])
    return held


def _positive_semidefinite(spread: np.ndarray) -> np.ndarray:
    """Whether each covariance ``(xx, xy, yy)`` of ``spread`` ``[..., 3]`` is positive semi-definite:
    ``xx >= 0``, ``yy >= 0`` and ``xy^2 <= xx yy`` up to :data:`_PSD_TOLERANCE` of ``max(xx, yy)^2``
    (checked scaled by the larger variance, so huge and tiny ones neither overflow nor underflow). An
    infinite variance needs a finite ``xy``, and the other variance positive unless ``xy = 0``."""
    xx, xy, yy = spread[..., 0], spread[..., 1], spread[..., 2]
    big = np.maximum(xx, yy)
    finite = np.isfinite(big)
    with np.errstate(over="ignore", under="ignore", invalid="ignore", divide="ignore"):
        scale = np.where(finite & (big > 0), big, 1.0)
        a, b, c = xx / scale, yy / scale, xy / scale
        bounded = c * c - a * b <= _PSD_TOLERANCE
    unbounded = np.isfinite(xy) & ((xy == 0) | (np.minimum(xx, yy) > 0))
    return (xx >= 0) & (yy >= 0) & np.where(finite, np.where(big > 0, bounded, xy == 0), unbounded)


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
    path_rows=None,
    noise: str = "poisson",
    initial=None,
    settings: BeliefSettings | None = None,
    min_distance: float = MIN_DISTANCE,
) -> SourceEstimate:
    """The posterior of ``B`` sources at once, each from its own readings (see the module docstring).

    Args:
        positions: measurement positions ``[B, n, 2]`` [m] (each reading's mean position); a NaN
            position is a missing reading, one farther than 1e6 m outside the arena counts as that far.
            Every array argument holds real numbers: booleans, complex numbers and strings are refused.
        readings: readings ``[B, n]`` [cps], count rates over ``dwell``; a NaN reading is a
            missing one and is left out, and one above :data:`MAX_READING` (1e15 cps, beyond any
            detector) counts as that much: the posterior of such readings is not to be trusted,
            and the environment refuses a configuration whose readings could reach it.
        valid: which readings to use ``[B, n]`` (a padded history), a bool array: numbers and
            strings are refused, not cast; all finite ones when None.
        background: known background ``[B]`` or scalar [cps], finite and non-negative.
        obstacles: known obstacles ``[B, K, 4]`` or ``[K, 4]``, rows ``(x, y, radius, mu)``.
        arena: ``(x_min, x_max, ceiling)`` ``[3]`` or ``[B, 3]`` (an :class:`~drone_rad_env.Arena` too).
        strength_range: the sources' strength range [cps m^2]; the prior widens it by
            ``settings.strength_margin``.
        dwell: integration time of one reading [s], positive.
        path_variance: for readings that average the dose along a path, the spread of the path's
            points about the reading's position: their covariance ``[B, n, 3]`` ``(xx, xy, yy)``
            [m^2], positive semi-definite (``xx, yy >= 0``, ``xy^2 <= xx yy`` to 1e-9 of the larger
            variance squared), or its trace ``[B, n]`` (spread evenly across the two axes), non-negative.
            Variances above 1e12 m^2 count as 1e12 (``xy`` then held within ``sqrt(xx yy)``).
        path_ends: where each reading's path began and ended ``[B, n, 4]`` ``(x0, y0, x1, y1)``
            [m]; with attenuating obstacles the transmission is averaged along the path (the
            reading's own position twice when None).
        path_rows: the full path rows ``[B, n, PATH_WIDTH]`` (the halves' weights, means and
            covariances and the ends, as the environment's sensor records them); they replace
            ``path_variance`` and ``path_ends``.
        noise: ``"poisson"`` (counting statistics) or ``"none"`` (noiseless readings).
        initial: a warm start ``[B, 2]`` of the refinement (the previous estimate); rows not finite (NaN) none.
        settings: the grid and thresholds; :class:`BeliefSettings` defaults when None.
        min_distance: the sensor's stand-off ``r_min`` [m].

    Returns:
        A batched :class:`SourceEstimate`.

    Raises:
        ValueError: malformed shapes, numbers that are not real (booleans included), a ``valid``
            that is not booleans, a non-finite or negative
            background, ``dwell <= 0``, an infinite reading or position, a non-finite obstacle row or attenuation, a NaN,
            negative or not positive semi-definite path
            variance, path rows whose weights do not sum to 1, a negative reading, a bad strength
            range (also one the prior's margin widens beyond floats), an arena too large or too
            small to grid, or a ``min_distance`` that is not positive or larger than the arena, each named.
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
    if isinstance(min_distance, bool) or not (isinstance(min_distance, (int, float, np.integer, np.floating))
                                              and math.isfinite(min_distance) and min_distance > 0):
        raise ValueError(f"min_distance must be a finite positive number of metres, got {min_distance!r}")
    background = _finite_array(background, "background", (n_problems,))
    if not (np.isfinite(background).all() and (background >= 0).all()):
        raise ValueError(f"background must be finite and non-negative, got {background}")
    if np.any(readings < 0):
        raise ValueError("readings must be non-negative count rates")
    if np.isinf(readings).any() or np.isinf(positions).any():  # NaN marks a missing reading; infinity is no reading
        raise ValueError("readings and positions must be finite (NaN marks a missing reading), got an infinity")
    low, high = number_range(strength_range, "strength_range", positive=True)
    settings.prior_strength_range((low, high))  # validates the widened range
    arena = _arena_rows(arena, n_problems, settings.grid)
    diagonal = np.hypot(arena[:, 1] - arena[:, 0], arena[:, 2])
    if (min_distance > diagonal).any():
        raise ValueError(f"min_distance {min_distance!r} is larger than the arena (its diagonal is "
                         f"{float(diagonal.min())!r} m): every reading would be within the stand-off of every cell")
    obstacles = np.zeros((n_problems, 0, 4)) if obstacles is None else _finite_array(obstacles, "obstacles")
    if obstacles.size == 0:  # (an empty list: none)
        obstacles = np.zeros((n_problems, 0, 4))
    if obstacles.ndim not in (2, 3) or obstacles.shape[-1] != 4:
        raise ValueError(f"obstacles must have shape [K, 4] or [B, K, 4] as rows (x, y, radius, mu), got {obstacles.shape}")
    if obstacles.ndim == 3 and obstacles.shape[0] not in (1, n_problems):
        raise ValueError(f"obstacles must hold one [K, 4] table per problem ({n_problems}), got {obstacles.shape[0]}")
    obstacles = np.ascontiguousarray(np.broadcast_to(obstacles, (n_problems,) + obstacles.shape[-2:]))
    if not np.isfinite(obstacles).all():
        raise ValueError("obstacles (centres, radii and mu) must be finite")
    if (obstacles[..., 2] < 0).any() or (obstacles[..., 3] < 0).any():
        raise ValueError("obstacles must have non-negative radii and mu")
    paths = np.zeros((n_problems, n_points, PATH_WIDTH))
    paths[..., PATH_A + PATH_WEIGHT] = 1.0  # the whole path in one half, at the reading's position
    paths[..., PATH_A + PATH_X : PATH_A + PATH_Y + 1] = positions
    paths[..., PATH_B + PATH_X : PATH_B + PATH_Y + 1] = positions
    if path_variance is not None:
        spread = _finite_array(path_variance, "path_variance")
        if spread.shape == (n_problems, n_points):  # isotropic: half the variance across, half along
            spread = np.stack([0.5 * spread, np.zeros_like(spread), 0.5 * spread], axis=-1)
        if spread.shape != (n_problems, n_points, 3):
            raise ValueError(f"path_variance must have shape [B, n] (the variance) or [B, n, 3] (xx, xy, yy), got {spread.shape}")
        if np.isnan(spread).any() or (spread[..., 0] < 0).any() or (spread[..., 2] < 0).any():
            raise ValueError("path_variance must be non-negative numbers (no NaN)")
        paths[..., PATH_A + PATH_XX : PATH_A + PATH_YY + 1] = _held_covariances(spread, np.ones(spread.shape[:2], dtype=bool),
                                                                                 "path_variance")
    if path_ends is None:
        paths[..., PATH_START_X:PATH_END_Y + 1] = np.concatenate([positions, positions], axis=-1)
    else:
        ends = _finite_array(path_ends, "path_ends", (n_problems, n_points, 4))
        if not np.isfinite(ends).all():
            raise ValueError("path_ends must be finite (start x, start y, end x, end y) per reading")
        paths[..., PATH_START_X:PATH_END_Y + 1] = ends
    use = np.isfinite(readings) & np.isfinite(positions).all(axis=-1)
    if valid is not None:
        valid = _valid_array(valid)
        if valid.shape != use.shape:
            raise ValueError(f"valid must have the shape of readings {use.shape}, got {valid.shape}")
        use &= valid
    if path_rows is not None:
        rows = _finite_array(path_rows, "path_rows", (n_problems, n_points, PATH_WIDTH))
        if not np.isfinite(rows).all():
            raise ValueError("path_rows must be finite")
        used = rows[use]
        weights = used[:, [PATH_A + PATH_WEIGHT, PATH_B + PATH_WEIGHT]]
        variances = used[:, [PATH_A + PATH_XX, PATH_A + PATH_YY, PATH_B + PATH_XX, PATH_B + PATH_YY]]
        if (weights < 0).any() or (np.abs(weights.sum(axis=1) - 1.0) > 1e-9).any() or (variances < 0).any():
            raise ValueError("path_rows must have halves' weights that are non-negative and sum to 1 and non-negative "
                             "variances (xx, yy) in each row of a used reading")
        paths = np.array(rows)
        for half in (PATH_A, PATH_B):  # as path_variance's, with the rounding of the moments the sensor keeps
            slack = 1e-12 * (1.0 + np.abs(rows[..., half + PATH_X]) + np.abs(rows[..., half + PATH_Y])) ** 2
            paths[..., half + PATH_XX : half + PATH_YY + 1] = _held_covariances(rows[..., half + PATH_XX : half + PATH_YY + 1],
                                                                                 use, "path_rows", slack)
    # positions far outside the arena carry no information either way: held at _FAR, the squares stay finite
    far_low = np.stack([arena[:, 0] - _FAR, np.full(n_problems, -_FAR)], axis=-1)[:, None]
    far_high = np.stack([arena[:, 1] + _FAR, arena[:, 2] + _FAR], axis=-1)[:, None]
    positions = np.clip(positions, far_low, far_high)
    for column in (PATH_A + PATH_X, PATH_B + PATH_X, PATH_START_X, PATH_END_X):
        paths[..., column : column + 2] = np.clip(paths[..., column : column + 2], far_low, far_high)
    # the used readings first, in order (the kernels read the first count of each row)
    order = np.argsort(~use, axis=1, kind="stable")
    rows = np.arange(n_problems)[:, None]
    counts = use.sum(axis=1).astype(np.int64)
    packed_positions = np.ascontiguousarray(np.where(use[..., None], positions, 0.0)[rows, order])
    packed_readings = np.ascontiguousarray(np.where(use, readings, 0.0)[rows, order])
    packed_paths = np.ascontiguousarray(np.where(use[..., None], paths, 0.0)[rows, order])
    previous = np.full((n_problems, MODES, 3), np.nan)
    if initial is not None:
        guess = _finite_array(initial, "initial", (n_problems, 2))
        previous[:, 0, :2] = guess
        previous[:, 0, 2] = 0.5 * sum(math.log(v) for v in settings.prior_strength_range((low, high)))
    params = params_rows(arena, (low, high), background, float(dwell), noise == "poisson", settings, min_distance)
    grid_x, grid_y = settings.grid
    report = np.empty((n_problems, N_REPORT))
    log_mass = np.empty((n_problems, grid_y, grid_x))
    kernel = _estimate_parallel if n_problems >= PARALLEL_BATCH and parallel_is_safe() else _estimate_serial
    kernel(packed_positions, packed_readings, packed_paths, counts, params, obstacles, previous, settings_row(settings),
           grid_x, grid_y, report, log_mass)
    return SourceEstimate.from_report(report)


def _arena_rows(arena, n_problems: int, grid: tuple[int, int]) -> np.ndarray:
    """The arena rows ``[B, 3]``, checked to be arenas the kernels can grid into ``grid`` cells:
    a cell's area must be a positive float and the squared distances across the arena (with
    the band of ``_FAR`` about it that positions are held in) finite."""
    if hasattr(arena, "x_min"):
        arena = (arena.x_min, arena.x_max, arena.ceiling)
    rows = _finite_array(arena, "arena")
    if rows.shape[-1:] != (3,):
        raise ValueError(f"arena must be (x_min, x_max, ceiling) or [B, 3] of them, got shape {rows.shape}")
    if rows.ndim > 2 or (rows.ndim == 2 and rows.shape[0] not in (1, n_problems)):
        raise ValueError(f"arena must be (x_min, x_max, ceiling) or one row of them per problem, [{n_problems}, 3], "
                         f"got shape {rows.shape}")
    rows = np.broadcast_to(rows, (n_problems, 3))
    if not (np.isfinite(rows).all() and (rows[:, 1] > rows[:, 0]).all() and (rows[:, 2] > 0).all()):
        raise ValueError(f"arena rows must be finite with x_max > x_min and ceiling > 0, got {rows}")
    with np.errstate(over="ignore", under="ignore"):
        width, ceiling = rows[:, 1] - rows[:, 0], rows[:, 2]
        cell_area = (width / grid[0]) * (ceiling / grid[1])
        span = (width + 2.0 * _FAR) ** 2 + (ceiling + 2.0 * _FAR) ** 2
    if not (np.isfinite(width).all() and (cell_area > 0).all() and np.isfinite(span).all()):
        raise ValueError(f"arena rows {rows} are too large or too small: a cell of the {grid[0]} x {grid[1]} grid must "
                         "have a positive area and the squared distances across the arena must be finite")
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
    batched = {}
    for name, value in kwargs.items():
        if name in ("background", "valid", "path_variance", "path_ends", "path_rows", "initial", "obstacles") and value is not None:
            batched[name] = _finite_array(value, name)[None] if name != "valid" else _valid_array(value)[None]
        else:
            batched[name] = value
    positions, readings = _finite_array(positions, "positions"), _finite_array(readings, "readings")
    if positions.size == 0 and positions.ndim == 1:  # ([] for no readings: no columns to tell its shape)
        positions = positions.reshape(0, 2)
    if positions.ndim != 2 or readings.ndim != 1:
        raise ValueError(f"positions must have shape [n, 2] and readings [n], got {positions.shape} and {readings.shape}")
    return estimate_sources(positions[None], readings[None], **batched)[0]
