"""Iterative LQR (iLQR) for the planar quadrotor with box control limits, as one compiled kernel.

The planner minimises the paper's finite-horizon cost (eq. 14) over the controls ``U = u_0 ..
u_{T-1}``::

    J = 1/2 (s_T - s_g)^T Qf (s_T - s_g)
      + 1/2 sum_{k<T} [(s_k - s_g)^T Q (s_k - s_g) + (u_k - u_ref)^T R (u_k - u_ref)]
      + sum_{k<=T} [obstacle, wall and speed penalties of s_k]

with ``u_ref`` the hover control ``[m g, 0]`` and ``s_{k+1} = f(s_k, u_k)`` the RK4 map of
:func:`~drone_rad_env.dynamics.rk4_step`. For a circular obstacle ``j`` of centre ``c_j`` and
radius ``r_j`` state ``k`` pays ``gamma / 2 * alpha_jk`` with the collision factor
``alpha_jk = max(0, r_j + obstacle_margin - |p_k - c_j|)^2``, ``p_k = (x_k, y_k)`` (section 4.3);
each of the four walls adds ``gamma / 2 * max(0, wall_margin - d_k)^2`` with ``d_k`` the signed
distance of ``p_k`` to that wall, and a speed above ``speed_limit`` adds
``gamma / 2 * max(0, |v_k| - speed_limit)^2``. The penalties are checked at the plan's points,
``dt`` apart; the speed limit keeps those points close enough (1 m at 5 m/s and 0.2 s) that the
straight flight between two points outside a safety disc cannot cut deep into it.

The interface has the shape of google/trajax's ``ilqr(cost, dynamics, x0, U)``:
:func:`ilqr` takes a :class:`PaperCost` (the cost above), a :class:`QuadrotorDynamics` (the
discrete model), the initial state and one or several control guesses, and returns an
:class:`ILQRSolution`. Numba cannot call Python callables from a cached kernel, so the kernel is
specialised to these two classes: :func:`ilqr` packs their arrays and runs one compiled kernel,
the one implementation of the solver, which calls the dynamics' own kernels
(:func:`~drone_rad_env.dynamics.rk4_step`, :func:`~drone_rad_env.dynamics.rk4_step_jacobians`).

Algorithm (one iteration of one guess):

1. The exact Jacobians of the RK4 map at every stage; the cost derivatives stage by stage
   (quadratic terms exact, penalties with their exact gradient and the positive semi-definite
   Gauss-Newton Hessian ``gamma n n^T``).
2. A backward pass whose feed-forward step solves the box-constrained 2-D QP
   ``min 1/2 du^T (Q_uu + mu I) du + Q_u^T du`` subject to the control limits exactly (the
   interior solution, or else the best of the four edge minimisers); the feedback rows of clamped
   controls are zeroed (box-DDP).
3. A line search over ``options.line_search_steps`` in order: the first step size whose
   closed-loop rollout (controls clipped to the box) decreases the cost by at least ``armijo``
   times the decrease predicted for it is accepted.
4. Levenberg-Marquardt regularisation ``mu`` on ``Q_uu``: raised when ``Q_uu + mu I`` is not
   positive definite or no step is accepted, lowered after an accepted step.

Several guesses are optimised in one call, in lockstep rounds of one iteration each, every guess
with its own regularisation, step and termination, so that the result for one guess does not
depend on the others (unless ``prune_guesses`` stops one that fell behind a converged guess).
Initial guesses live in :mod:`baselines.guesses`.

Example:
    >>> import numpy as np
    >>> from baselines.guesses import tracking_guess
    >>> from baselines.ilqr import ILQRSettings, PaperCost, ilqr
    >>> settings = ILQRSettings.paper_high_cost()
    >>> dynamics = settings.make_dynamics()
    >>> x0, goal = np.zeros(6), np.array([5.0, 5.0, 0, 0, 0, 0])
    >>> cost = PaperCost(settings.weights, goal, dynamics.hover_control, bounds=(-5.0, 10.0, 0.0, 10.0))
    >>> plan = ilqr(cost, dynamics, x0, tracking_guess(dynamics, settings, x0, goal), settings.options)
    >>> plan.states.shape, plan.controls.shape, plan.gains.shape
    ((26, 6), (25, 2), (25, 2, 6))
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from types import MappingProxyType
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np
from numba import njit, prange

from drone_rad_env.dynamics import QuadrotorParams, rk4_step, rk4_step_jacobians
from drone_rad_env.parallel import parallel_is_safe, serial_and_parallel
from drone_rad_env.validation import finite_number as _number
from drone_rad_env.validation import integer as _integer

__all__ = [
    "PRESETS",
    "CostWeights",
    "SolverOptions",
    "ILQRSettings",
    "PaperCost",
    "CostDerivatives",
    "QuadrotorDynamics",
    "ILQRSolution",
    "ilqr",
    "ilqr_batch",
    "PARALLEL_SOLVES",
]

_NX = 6  # state dimension
_NU = 2  # control dimension
_TINY = 1e-300
_PD_RTOL = 1e-12  # Q_uu + mu I counts as positive definite when det > _PD_RTOL * h00 * h11
_CENTER_EPS = 1e-12  # below this distance to an obstacle centre the push direction is +y

# Status codes of the kernel, and their names in ILQRSolution.status.
_RUNNING, _CONVERGED, _MAX_ITER, _REG_LIMIT, _NONFINITE, _PRUNED = 0, 1, 2, 3, 4, 5
_STATUS_NAMES = {
    _RUNNING: "running",
    _CONVERGED: "converged",
    _MAX_ITER: "max_iterations",
    _REG_LIMIT: "regularization_limit",
    _NONFINITE: "non_finite",
    _PRUNED: "pruned",
}


def _square_matrix(value: Any, n: int, name: str, *, definite: bool) -> np.ndarray:
    """A symmetric ``[n, n]`` weight from a matrix, a diagonal ``[n]`` or a scalar; read-only."""
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric matrix, got {value!r}") from None
    if array.ndim == 0:
        array = np.full(n, float(array))
    if array.ndim == 1:
        if array.shape != (n,):
            raise ValueError(f"{name} as a diagonal must have {n} entries, got shape {array.shape}")
        array = np.diag(array)
    if array.shape != (n, n):
        raise ValueError(f"{name} must have shape ({n}, {n}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    if not np.allclose(array, array.T, rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(array).max()))):
        raise ValueError(f"{name} must be symmetric")
    array = 0.5 * (array + array.T)
    eigenvalues = np.linalg.eigvalsh(array)
    scale = max(1.0, float(np.abs(eigenvalues).max()))
    if definite and not eigenvalues.min() > 1e-12 * scale:
        raise ValueError(f"{name} must be positive definite, eigenvalues {eigenvalues}")
    if not definite and eigenvalues.min() < -1e-12 * scale:
        raise ValueError(f"{name} must be positive semi-definite, eigenvalues {eigenvalues}")
    array.setflags(write=False)
    return array


def _weight_values(owner: str, Q: Any, Qf: Any, R: Any, gamma: Any, obstacle_margin: Any, wall_margin: Any,
                   speed_limit: Any) -> dict[str, Any]:
    """The cost weights validated and normalised; errors name ``owner.field``."""
    if isinstance(speed_limit, (bool, np.bool_)) or not isinstance(speed_limit, (int, float, np.integer, np.floating)) \
            or not speed_limit > 0:
        raise ValueError(f"{owner}.speed_limit must be > 0 (inf for none), got {speed_limit!r}")
    return dict(
        Q=_square_matrix(Q, _NX, f"{owner}.Q", definite=False),
        Qf=_square_matrix(Qf, _NX, f"{owner}.Qf", definite=False),
        R=_square_matrix(R, _NU, f"{owner}.R", definite=True),
        gamma=_number(gamma, f"{owner}.gamma", low=0.0),
        obstacle_margin=_number(obstacle_margin, f"{owner}.obstacle_margin", low=0.0),
        wall_margin=_number(wall_margin, f"{owner}.wall_margin", low=0.0),
        speed_limit=float(speed_limit),
    )


def _option_values(owner: str, max_iterations: Any, tolerance: Any, line_search_steps: Any, armijo: Any,
                   regularization_init: Any, regularization_min: Any, regularization_max: Any,
                   regularization_factor: Any, prune_guesses: Any) -> dict[str, Any]:
    """The solver parameters validated and normalised; errors name ``owner.field``."""
    try:
        if isinstance(line_search_steps, (str, bytes)):  # ("1" would iterate over its characters)
            raise TypeError
        steps = tuple(float(a) for a in line_search_steps)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.line_search_steps must be a sequence of numbers, got {line_search_steps!r}") from None
    if not steps or not all(math.isfinite(a) and 0.0 < a <= 1.0 for a in steps):
        raise ValueError(f"{owner}.line_search_steps must be a non-empty sequence in (0, 1], got {line_search_steps!r}")
    if not isinstance(prune_guesses, (bool, np.bool_)):
        raise ValueError(f"{owner}.prune_guesses must be a bool, got {prune_guesses!r}")
    mu_min = _number(regularization_min, f"{owner}.regularization_min", low=0.0, strict=True)
    return dict(
        max_iterations=_integer(max_iterations, f"{owner}.max_iterations", 1),
        tolerance=_number(tolerance, f"{owner}.tolerance", low=0.0, strict=True),
        line_search_steps=steps,
        armijo=_number(armijo, f"{owner}.armijo", low=0.0, strict=True, high=1.0, high_strict=True),
        regularization_init=_number(regularization_init, f"{owner}.regularization_init", low=0.0),
        regularization_min=mu_min,
        regularization_max=_number(regularization_max, f"{owner}.regularization_max", low=mu_min, strict=True),
        regularization_factor=_number(regularization_factor, f"{owner}.regularization_factor", low=1.0, strict=True),
        prune_guesses=bool(prune_guesses),
    )


def _field_values(instance: Any, cls: type) -> dict[str, Any]:
    return {f.name: getattr(instance, f.name) for f in fields(cls)}


def _assign(instance: Any, values: Mapping[str, Any]) -> None:
    for name, value in values.items():
        object.__setattr__(instance, name, value)


@dataclass(frozen=True, eq=False)
class CostWeights:
    """The weights of the paper's cost (eq. 14 and section 4.3); validated, immutable.

    Weights may be given as matrices, diagonals or scalars; they are stored as read-only
    ``float64`` matrices. The defaults are the paper's high-cost weights.

    Args:
        Q: stage state weight ``[6, 6]``, symmetric positive semi-definite.
        Qf: terminal state weight ``[6, 6]``, symmetric positive semi-definite.
        R: control weight ``[2, 2]`` on ``u - u_ref``, symmetric positive definite.
        gamma: weight of the obstacle, wall and speed penalties (0 switches them off).
        obstacle_margin: safety distance added to every obstacle radius [m].
        wall_margin: safety distance to the walls, the ground and the ceiling [m].
        speed_limit: speed [m/s] above which the speed penalty applies (``inf`` for none).
    """

    Q: np.ndarray = field(default_factory=lambda: np.diag([10.0, 10.0, 10.0, 2.0, 2.0, 2.0]))
    Qf: np.ndarray = field(default_factory=lambda: 100.0 * np.eye(_NX))
    R: np.ndarray = field(default_factory=lambda: 0.1 * np.eye(_NU))
    gamma: float = 1.0e4
    obstacle_margin: float = 0.6
    wall_margin: float = 0.5
    speed_limit: float = 5.0

    def __post_init__(self) -> None:
        _assign(self, _weight_values("CostWeights", **_field_values(self, CostWeights)))


@dataclass(frozen=True, eq=False)
class SolverOptions:
    """Parameters of the iLQR iteration; validated, immutable.

    Args:
        max_iterations: most iterations (backward passes) per initial guess.
        tolerance: convergence threshold on the relative cost decrease of an accepted step and
            on the relative decrease predicted by the backward pass.
        line_search_steps: the step sizes tried in this order in the forward pass, in ``(0, 1]``;
            the first accepted one is taken.
        armijo: an accepted step decreases the cost by at least this fraction of the decrease
            predicted for it, in ``(0, 1)``.
        regularization_init: initial ``mu`` added to the diagonal of ``Q_uu``.
        regularization_min: smallest non-zero ``mu``; a smaller one is set to 0.
        regularization_max: the optimisation of a guess stops when ``mu`` exceeds this.
        regularization_factor: ``mu`` is multiplied by this after a failure and divided by it
            after a success, ``> 1``.
        prune_guesses: with several initial guesses, stop optimising a guess once its cost
            exceeds that of a converged guess (it could still end lower, but rarely does), so a
            call does not wait for its slowest guess. The returned guess is unaffected: it is
            always one that ran to its own end. False optimises every guess to its end.
    """

    max_iterations: int = 50
    tolerance: float = 1.0e-4
    line_search_steps: tuple[float, ...] = (1.0, 0.8, 0.65, 0.5, 0.4, 0.3, 0.2, 0.1, 0.03, 0.01, 0.001)
    armijo: float = 0.1
    regularization_init: float = 0.0
    regularization_min: float = 1.0e-6
    regularization_max: float = 1.0e10
    regularization_factor: float = 10.0
    prune_guesses: bool = True

    def __post_init__(self) -> None:
        _assign(self, _option_values("SolverOptions", **_field_values(self, SolverOptions)))
        object.__setattr__(self, "_steps", np.array(self.line_search_steps))
        object.__setattr__(self, "_reals", np.array([self.tolerance, self.armijo, self.regularization_init,
                                                     self.regularization_min, self.regularization_max,
                                                     self.regularization_factor]))


_DEFAULT_WEIGHTS = CostWeights()
_DEFAULT_OPTIONS = SolverOptions()
_WEIGHT_FIELDS = tuple(f.name for f in fields(CostWeights))
_OPTION_FIELDS = tuple(f.name for f in fields(SolverOptions))

PRESETS: Mapping[str, Mapping[str, Any]] = MappingProxyType({
    # The paper's section 5.2.1, first case; every other field keeps the ILQRSettings default.
    "paper_high_cost": MappingProxyType(dict(
        Q=(10.0, 10.0, 10.0, 2.0, 2.0, 2.0), Qf=100.0, R=0.1, horizon=25, dt=0.2, gamma=1.0e4,
    )),
    # The paper's section 5.2.1, second case.
    "paper_low_cost": MappingProxyType(dict(
        Q=(3.0, 3.0, 3.0, 0.6, 0.6, 0.6), Qf=30.0, R=0.1, horizon=25, dt=0.2, gamma=1.0e4,
    )),
    # A yardstick for other policies: the high-cost weights with a 5 m/s speed limit, every
    # field written out, so that tuning a default does not move it.
    "oracle": MappingProxyType(dict(
        Q=(10.0, 10.0, 10.0, 2.0, 2.0, 2.0), Qf=100.0, R=0.1, horizon=25, dt=0.2, substeps=1,
        gamma=1.0e4, obstacle_margin=0.6, wall_margin=0.5, speed_limit=5.0,
        max_iterations=50, tolerance=1.0e-4,
        line_search_steps=(1.0, 0.8, 0.65, 0.5, 0.4, 0.3, 0.2, 0.1, 0.03, 0.01, 0.001), armijo=0.1,
        regularization_init=0.0, regularization_min=1.0e-6, regularization_max=1.0e10,
        regularization_factor=10.0, prune_guesses=True,
    )),
})
"""Named settings as field values of :class:`ILQRSettings` (read-only), for :meth:`ILQRSettings.preset`."""


@dataclass(frozen=True, eq=False)
class ILQRSettings:
    """Horizon, cost weights and solver parameters in one bundle; validated, immutable.

    The fields are those of :class:`CostWeights` and :class:`SolverOptions` plus the horizon and
    the time step; :attr:`weights` and :attr:`options` hand them to :class:`PaperCost` and
    :func:`ilqr`. The defaults are the paper's high-cost weights with a 5 m/s speed limit. Use
    :meth:`preset` (or :meth:`paper_high_cost`, :meth:`paper_low_cost`) and their keyword
    ``overrides``, or :func:`dataclasses.replace`, for variants. Invalid values raise a
    ValueError naming ``ILQRSettings.<field>``.

    Args:
        Q, Qf, R, gamma, obstacle_margin, wall_margin, speed_limit: see :class:`CostWeights`.
        horizon: number of control steps ``T``.
        dt: duration of one control step [s].
        substeps: RK4 substeps per control step.
        max_iterations, tolerance, line_search_steps, armijo, regularization_init,
            regularization_min, regularization_max, regularization_factor, prune_guesses: see
            :class:`SolverOptions`.
    """

    Q: np.ndarray = field(default_factory=lambda: _DEFAULT_WEIGHTS.Q)
    Qf: np.ndarray = field(default_factory=lambda: _DEFAULT_WEIGHTS.Qf)
    R: np.ndarray = field(default_factory=lambda: _DEFAULT_WEIGHTS.R)
    horizon: int = 25
    dt: float = 0.2
    substeps: int = 1
    gamma: float = _DEFAULT_WEIGHTS.gamma
    obstacle_margin: float = _DEFAULT_WEIGHTS.obstacle_margin
    wall_margin: float = _DEFAULT_WEIGHTS.wall_margin
    speed_limit: float = _DEFAULT_WEIGHTS.speed_limit
    max_iterations: int = _DEFAULT_OPTIONS.max_iterations
    tolerance: float = _DEFAULT_OPTIONS.tolerance
    line_search_steps: tuple[float, ...] = _DEFAULT_OPTIONS.line_search_steps
    armijo: float = _DEFAULT_OPTIONS.armijo
    regularization_init: float = _DEFAULT_OPTIONS.regularization_init
    regularization_min: float = _DEFAULT_OPTIONS.regularization_min
    regularization_max: float = _DEFAULT_OPTIONS.regularization_max
    regularization_factor: float = _DEFAULT_OPTIONS.regularization_factor
    prune_guesses: bool = _DEFAULT_OPTIONS.prune_guesses

    def __post_init__(self) -> None:
        _assign(self, dict(
            horizon=_integer(self.horizon, "ILQRSettings.horizon", 1),
            dt=_number(self.dt, "ILQRSettings.dt", low=0.0, strict=True),
            substeps=_integer(self.substeps, "ILQRSettings.substeps", 1),
        ))
        weights = _weight_values("ILQRSettings", **{name: getattr(self, name) for name in _WEIGHT_FIELDS})
        options = _option_values("ILQRSettings", **{name: getattr(self, name) for name in _OPTION_FIELDS})
        _assign(self, weights)
        _assign(self, options)
        object.__setattr__(self, "_weights", CostWeights(**weights))
        object.__setattr__(self, "_options", SolverOptions(**options))

    @property
    def weights(self) -> CostWeights:
        """The cost weights of these settings, for :class:`PaperCost`."""
        return self._weights

    @property
    def options(self) -> SolverOptions:
        """The solver parameters of these settings, for :func:`ilqr`."""
        return self._options

    def for_control_period(self, period: float) -> "ILQRSettings":
        """These settings with a plan step the env's control ``period`` [s] divides: ``dt`` unchanged
        where the period divides it (the default 0.1 s does 0.2 s), else the nearest whole number
        of periods (at least one), the horizon keeping the plan's duration (``horizon x dt``) as
        near as whole steps allow. A longer step keeps what the plan's soundness rests on: its RK4
        substeps no longer than these settings' (``dt / substeps``), and its points no farther
        apart than these settings' at the speed limit (``speed_limit x dt``, 1 m by default: the
        obstacle cost is read at the points, and a straight flight between two points outside a
        safety disc enters its obstacle only if they lie more than twice the margin apart), so
        the speed limit falls as the step grows. The experts' default and frozen presets fly any
        control period this way; settings given to an expert are flown as given."""
        period = _number(period, "period", low=0.0, strict=True)
        ratio = self.dt / period
        if abs(ratio - round(ratio)) <= 1e-9 and round(ratio) >= 1:
            return self
        dt = max(1, round(ratio)) * period
        longer = dt / self.dt
        return replace(self, dt=dt, horizon=max(1, round(self.horizon * self.dt / dt)),
                       substeps=max(self.substeps, math.ceil(self.substeps * longer - 1e-9)),
                       speed_limit=self.speed_limit / max(longer, 1.0))

    def make_dynamics(self, params: QuadrotorParams | None = None) -> "QuadrotorDynamics":
        """The discrete model of these settings' step: ``QuadrotorDynamics(params, dt, substeps)``."""
        return QuadrotorDynamics(QuadrotorParams() if params is None else params, self.dt, self.substeps)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "ILQRSettings":
        """The settings of ``PRESETS[name]``, with keyword ``overrides`` replacing any field.

        Raises:
            ValueError: for an unknown ``name`` or an override that is not a field.
        """
        if name not in PRESETS:
            raise ValueError(f"name must be one of the presets {sorted(PRESETS)}, got {name!r}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"overrides {unknown} are not fields of ILQRSettings")
        return cls(**{**PRESETS[name], **overrides})

    @classmethod
    def paper_high_cost(cls, **overrides: Any) -> "ILQRSettings":
        """``preset("paper_high_cost")``: ``Q = diag[10, 10, 10, 2, 2, 2]``, ``Qf = 100 I``, ``R = 0.1 I``.

        Horizon 25 steps of 0.2 s, ``gamma = 1e4``; keyword ``overrides`` replace any field.
        """
        return cls.preset("paper_high_cost", **overrides)

    @classmethod
    def paper_low_cost(cls, **overrides: Any) -> "ILQRSettings":
        """``preset("paper_low_cost")``: ``Q = diag[3, 3, 3, .6, .6, .6]``, ``Qf = 30 I``, ``R = 0.1 I``.

        Horizon 25 steps of 0.2 s, ``gamma = 1e4``; keyword ``overrides`` replace any field.
        """
        return cls.preset("paper_low_cost", **overrides)


def _readonly(array: Any) -> np.ndarray:
    array = np.array(array, dtype=np.float64)
    array.setflags(write=False)
    return array


def _as_vector(value: Any, name: str, n: int = _NX) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64)  # a fresh writable copy: the kernels take no read-only arrays
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array of shape ({n},), got {value!r}") from None
    if array.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {array.shape}")
    return array


def _as_obstacles(obstacles: Any) -> np.ndarray:
    """Obstacles ``[K, 3]`` rows ``(cx, cy, r)`` (further columns dropped), ``[0, 3]`` for None."""
    if obstacles is None:
        return np.zeros((0, 3))
    array = np.asarray(obstacles, dtype=np.float64)
    if array.size == 0:
        return np.zeros((0, 3))
    if array.ndim == 1:
        array = array[None]
    if array.ndim != 2 or array.shape[1] < 3:
        raise ValueError(f"obstacles must have shape [K, 3] as rows (cx, cy, r) (extra columns are ignored), got {array.shape}")
    array = np.array(array[:, :3])
    if not np.all(np.isfinite(array)) or np.any(array[:, 2] <= 0.0):
        raise ValueError("obstacles must be finite with positive radii")
    return array


def _as_bounds(bounds: Any) -> np.ndarray | None:
    if bounds is None:
        return None
    array = np.asarray(bounds, dtype=np.float64).reshape(-1)
    if array.shape != (4,) or not np.all(np.isfinite(array)) or array[1] <= array[0] or array[3] <= array[2]:
        raise ValueError(f"bounds must be finite (x_min, x_max, y_min, y_max) with x_min < x_max and y_min < y_max, got {bounds!r}")
    return array


def _as_trajectory(states: Any, controls: Any) -> tuple[np.ndarray, np.ndarray]:
    """Contiguous ``states [T+1, 6]`` and ``controls [T, 2]``, or a ValueError naming the bad one."""
    states = np.array(states, dtype=np.float64, order="C")
    controls = np.array(controls, dtype=np.float64, order="C")
    if controls.ndim != 2 or controls.shape[1] != _NU or controls.shape[0] < 1:
        raise ValueError(f"controls must have shape [T, {_NU}] with T >= 1, got {controls.shape}")
    if states.shape != (controls.shape[0] + 1, _NX):
        raise ValueError(f"states must have shape [T+1, {_NX}] = {(controls.shape[0] + 1, _NX)}, got {states.shape}")
    return states, controls


class CostDerivatives(NamedTuple):
    """Cost of one trajectory and its derivatives, from :meth:`PaperCost.derivatives`.

    Attributes:
        cost: the total cost.
        lx: gradient with respect to the states ``[T+1, 6]``.
        lu: gradient with respect to the controls ``[T, 2]``.
        lxx: state Hessians ``[T+1, 6, 6]``, exact for the quadratic and wall terms, Gauss-Newton
            (``gamma n n^T``) for the obstacle and speed penalties.
        luu: control Hessian ``R`` ``[2, 2]``, the same at every stage (there is no ``lux``).
    """

    cost: float
    lx: np.ndarray
    lu: np.ndarray
    lxx: np.ndarray
    luu: np.ndarray


@dataclass(frozen=True, eq=False)
class PaperCost:
    """The paper's cost of one planning problem: eq. 14 plus the obstacle, wall and speed penalties.

    The cost of a trajectory ``states [T+1, 6]``, ``controls [T, 2]`` is the sum of the stage
    costs ``1/2 e_k^T Q e_k + 1/2 du_k^T R du_k + penalties(s_k)`` for ``k < T``, with
    ``e_k = s_k - goal`` and ``du_k = u_k - u_ref``, and the terminal cost
    ``1/2 e_T^T Qf e_T + penalties(s_T)``. The compiled stage cost and its derivatives are the ones
    :func:`ilqr` minimises; :meth:`total` and :meth:`derivatives` evaluate them from Python.

    Args:
        weights: the weights and margins.
        goal: goal state ``[6]`` (``s_g`` of eq. 14). Non-finite entries do not raise: :func:`ilqr`
            then returns a flagged hover plan, and the cost reads them as 0.
        u_ref: reference control ``[2]``, the hover control ``[m g, 0]``.
        obstacles: circular obstacles ``[K, 3]`` as rows ``(cx, cy, r)`` (further columns, such as
            an attenuation coefficient, are ignored), or None.
        bounds: flight area ``(x_min, x_max, y_min, y_max)`` for the wall penalties, or None for
            no walls.

    Raises:
        ValueError: on a malformed argument, naming it.
    """

    weights: CostWeights
    goal: np.ndarray
    u_ref: np.ndarray
    obstacles: np.ndarray | None = None
    bounds: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.weights, CostWeights):
            raise ValueError(f"weights must be a CostWeights, got {type(self.weights).__name__}")
        u_ref = _as_vector(self.u_ref, "u_ref", _NU)
        if not np.all(np.isfinite(u_ref)):
            raise ValueError(f"u_ref must be finite, got {u_ref}")
        obstacles = _as_obstacles(self.obstacles)
        bounds = _as_bounds(self.bounds)
        _assign(self, dict(goal=_readonly(_as_vector(self.goal, "goal")), u_ref=_readonly(u_ref),
                           obstacles=_readonly(obstacles), bounds=None if bounds is None else _readonly(bounds)))
        object.__setattr__(self, "_arrays", self._pack())

    @property
    def goal_is_finite(self) -> bool:
        """Whether every entry of the goal is finite (else :func:`ilqr` returns a flagged hover plan)."""
        return bool(np.all(np.isfinite(self.goal)))

    def _pack(self) -> tuple:
        """The cost as the kernel reads it: ``(weights [2, 6, 6], R, goal, u_ref, obstacles [K, 4], bounds [4], penalty [3])``.

        The obstacles carry their safety radius ``r + obstacle_margin`` as a fourth column; no
        walls are infinite bounds; ``penalty`` is ``(gamma, wall_margin, speed_limit)``.
        """
        w = self.weights
        obstacles = np.empty((len(self.obstacles), 4))
        obstacles[:, :3] = self.obstacles
        obstacles[:, 3] = self.obstacles[:, 2] + w.obstacle_margin
        bounds = np.array([-np.inf, np.inf, -np.inf, np.inf]) if self.bounds is None else np.array(self.bounds)
        return (np.stack([w.Q, w.Qf]), np.array(w.R),
                np.where(np.isfinite(self.goal), self.goal, 0.0), np.array(self.u_ref), obstacles, bounds,
                np.array([w.gamma, w.wall_margin, w.speed_limit]))

    def total(self, states: np.ndarray, controls: np.ndarray) -> float:
        """The cost of ``states [T+1, 6]`` and ``controls [T, 2]`` (used as given, not clipped)."""
        states, controls = _as_trajectory(states, controls)
        return float(_trajectory_cost(states, controls, self._arrays))

    def derivatives(self, states: np.ndarray, controls: np.ndarray) -> CostDerivatives:
        """The cost of ``states [T+1, 6]``, ``controls [T, 2]`` and its derivatives (:class:`CostDerivatives`)."""
        states, controls = _as_trajectory(states, controls)
        horizon = controls.shape[0]
        lx, lu, lxx = np.empty((horizon + 1, _NX)), np.empty((horizon, _NU)), np.empty((horizon + 1, _NX, _NX))
        _trajectory_derivatives(states, controls, self._arrays, lx, lu, lxx)
        return CostDerivatives(self.total(states, controls), lx, lu, lxx, np.array(self.weights.R))

    def metrics(self, states: np.ndarray) -> tuple[float, float, bool]:
        """``(max_penetration, min_obstacle_clearance, collision_free)`` of planned ``states [T+1, 6]``.

        See :class:`ILQRSolution` for their meaning.
        """
        states = np.array(states, dtype=np.float64, order="C")
        if states.ndim != 2 or states.shape[1] != _NX:
            raise ValueError(f"states must have shape [T+1, {_NX}], got {states.shape}")
        penetration, clearance, free = _plan_metrics(states, self._arrays[4], self._arrays[5])
        return float(penetration), float(clearance), bool(free)


@dataclass(frozen=True)
class QuadrotorDynamics:
    """The discrete model ``s_{k+1} = f(s_k, u_k)``: ``substeps`` RK4 steps over ``dt``, control held.

    A thin layer over the compiled :func:`~drone_rad_env.dynamics.rk4_step` and
    :func:`~drone_rad_env.dynamics.rk4_step_jacobians` of one state; hashable, so it can key caches.

    Args:
        params: physical parameters of the quadrotor.
        dt: duration of one control step [s].
        substeps: RK4 substeps per control step.
    """

    params: QuadrotorParams = field(default_factory=QuadrotorParams)
    dt: float = 0.2
    substeps: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.params, QuadrotorParams):
            raise ValueError(f"QuadrotorDynamics.params must be a QuadrotorParams, got {type(self.params).__name__}")
        _assign(self, dict(dt=_number(self.dt, "QuadrotorDynamics.dt", low=0.0, strict=True),
                           substeps=_integer(self.substeps, "QuadrotorDynamics.substeps", 1)))
        low, high = self.params.control_low, self.params.control_high
        # the kernels' arrays, made once: the properties below hand out copies
        _assign(self, dict(_p=self.params.as_array(), _low=low, _high=high,
                           _hover=np.clip(np.array([self.params.hover_thrust, 0.0]), low, high)))

    @property
    def control_low(self) -> np.ndarray:
        """Lower control limits ``[F_min, M_min]``."""
        return self._low.copy()

    @property
    def control_high(self) -> np.ndarray:
        """Upper control limits ``[F_max, M_max]``."""
        return self._high.copy()

    @property
    def hover_control(self) -> np.ndarray:
        """The control ``[m g, 0]`` that holds a level quadrotor still (within the limits)."""
        return self._hover.copy()

    def __call__(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The next state ``[6]`` from state ``x [6]`` under control ``u [2]`` (not clipped)."""
        x, u = _as_vector(x, "x"), _as_vector(u, "u", _NU)
        out = np.empty(_NX)
        rk4_step(x, u[0], u[1], self.dt, self.substeps, self._p, out)
        return out

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The exact Jacobians ``A = df/dx [6, 6]`` and ``B = df/du [6, 2]`` of the map at ``(x, u)``."""
        x, u = _as_vector(x, "x"), _as_vector(u, "u", _NU)
        out, a, b = np.empty(_NX), np.empty((_NX, _NX)), np.empty((_NX, _NU))
        rk4_step_jacobians(x, u[0], u[1], self.dt, self.substeps, self._p, out, a, b)
        return a, b

    def rollout(self, x0: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Open-loop states ``[T+1, 6]`` from ``x0 [6]`` under ``controls [T, 2]`` (not clipped)."""
        x0 = _as_vector(x0, "x0")
        controls = np.array(controls, dtype=np.float64, order="C")
        if controls.ndim != 2 or controls.shape[1] != _NU:
            raise ValueError(f"controls must have shape [T, {_NU}], got {controls.shape}")
        states = np.empty((controls.shape[0] + 1, _NX))
        _rollout(x0, controls, self.dt, self.substeps, self._p, states)
        return states


@dataclass(frozen=True, eq=False)
class ILQRSolution:
    """The plan of the best initial guess. All arrays are read-only and finite.

    Attributes:
        states: planned states ``[T+1, 6]``, ``states[0] = x0`` (for a valid ``x0``).
        controls: planned controls ``[T, 2]``, within the control limits.
        gains: feedback gains ``[T, 2, 6]``: apply ``clip(controls[k] + gains[k] @ (s - states[k]))``
            to track the plan. They come from the last backward pass (at the final plan when
            convergence was detected by the predicted decrease, else at the plan before the last
            step); rows of controls clamped at a limit are zero.
        cost: total cost of the plan; ``inf`` only when even the fallback plan overflows (an
            absurd finite ``x0``).
        iterations: iterations (backward passes) spent on this guess.
        converged: True when the optimisation met ``options.tolerance`` and every input was valid.
        cost_history: the initial cost and the cost after each accepted step ``[n_accepted + 1]``,
            non-increasing.
        status: ``"converged"``, ``"max_iterations"``, ``"regularization_limit"`` (no step could be
            taken), ``"non_finite"`` (the rollout of every guess overflowed), ``"invalid_input"``
            (non-finite ``x0`` or goal: a hover plan is returned unoptimised, non-finite entries of
            ``x0`` read as 0), or ``"invalid_guess"`` (a non-finite guess was replaced by the hover
            guess before optimising).
        regularization: the final ``mu`` of this guess.
        guess_index: index of the returned guess among the initial guesses.
        guess_costs: final cost of every guess ``[G]`` (``inf`` for guesses that overflowed; for a
            guess stopped by ``options.prune_guesses``, its cost when stopped).
        max_penetration: largest depth [m] of a planned position into a safety disc (obstacle
            radius plus margin), i.e. ``sqrt(max alpha_jk)``; 0 when none is entered.
        min_obstacle_clearance: smallest distance [m] from a planned position to an obstacle's
            surface (negative inside it); ``inf`` without obstacles.
        collision_free: no planned position lies inside an obstacle or outside the bounds.
    """

    states: np.ndarray
    controls: np.ndarray
    gains: np.ndarray
    cost: float
    iterations: int
    converged: bool
    cost_history: np.ndarray
    status: str
    regularization: float
    guess_index: int
    guess_costs: np.ndarray
    max_penetration: float
    min_obstacle_clearance: float
    collision_free: bool


class _KernelRun(NamedTuple):
    """Per-guess outputs of :func:`_ilqr_kernel`."""

    states: np.ndarray  # [G, T+1, 6]
    controls: np.ndarray  # [G, T, 2]
    gains: np.ndarray  # [G, T, 2, 6]
    costs: np.ndarray  # [G]
    status: np.ndarray  # [G]
    iterations: np.ndarray  # [G]
    regularization: np.ndarray  # [G]
    history: np.ndarray  # [G, max_iterations + 1]
    history_len: np.ndarray  # [G]


def _as_guesses(controls: Any) -> np.ndarray:
    """Guesses ``[G, T, 2]`` (a fresh contiguous copy) from ``[T, 2]`` or ``[G, T, 2]``."""
    try:
        guesses = np.array(controls, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"controls must be a numeric array of shape [T, 2] or [G, T, 2], got {controls!r}") from None
    if guesses.ndim == 2:
        guesses = guesses[None]
    if guesses.ndim != 3 or guesses.shape[2] != _NU or guesses.shape[0] == 0 or guesses.shape[1] == 0:
        raise ValueError(f"controls must have shape [T, 2] or [G, T, 2] (G, T >= 1), got {np.shape(controls)}")
    return np.ascontiguousarray(guesses)


def _run_kernel(cost: PaperCost, dynamics: QuadrotorDynamics, x0: np.ndarray, guesses: np.ndarray,
                options: SolverOptions, optimise: bool) -> _KernelRun:
    """Allocate the outputs and run :func:`_ilqr_kernel` on ``guesses [G, T, 2]`` from ``x0 [6]``.

    ``x0`` and ``guesses`` must be writable C-contiguous float64 arrays (numba compiles another
    signature for read-only ones).
    """
    n_guess, horizon = guesses.shape[:2]
    run = _KernelRun(
        states=np.empty((n_guess, horizon + 1, _NX)), controls=np.empty((n_guess, horizon, _NU)),
        gains=np.zeros((n_guess, horizon, _NU, _NX)), costs=np.empty(n_guess), status=np.empty(n_guess, dtype=np.int64),
        iterations=np.zeros(n_guess, dtype=np.int64), regularization=np.empty(n_guess),
        history=np.empty((n_guess, options.max_iterations + 1)), history_len=np.empty(n_guess, dtype=np.int64),
    )
    problem = (dynamics._low, dynamics._high, dynamics._p, dynamics.dt, dynamics.substeps, cost._arrays)
    _ilqr_kernel(x0, guesses, problem, options._steps, options._reals, options.max_iterations,
                 options.prune_guesses, optimise, *run)
    return run


PARALLEL_SOLVES = 4
""":func:`ilqr_batch` spreads its problems over numba's threads from this many on (a solve takes
a few tenths of a millisecond, the threads' start some microseconds)."""


def _run_batch_kernel(costs: Sequence[PaperCost], dynamics: QuadrotorDynamics, x0s: Sequence[np.ndarray],
                      guesses: Sequence[np.ndarray], options: SolverOptions) -> list[_KernelRun]:
    """:func:`_run_kernel` of every problem (one horizon) in one call of :func:`_ilqr_batch_kernel`:
    the problems' inputs stacked, guesses and obstacles padded, and each problem's outputs its own
    slices of the stacked outputs."""
    n = len(costs)
    n_guess = np.array([len(g) for g in guesses], dtype=np.int64)
    n_obstacles = np.array([len(cost._arrays[4]) for cost in costs], dtype=np.int64)
    most, horizon = int(n_guess.max()), guesses[0].shape[1]
    padded = np.zeros((n, most, horizon, _NU))
    obstacles = np.zeros((n, max(int(n_obstacles.max()), 1), 4))
    for i, (cost, g) in enumerate(zip(costs, guesses)):
        padded[i, : len(g)] = g
        obstacles[i, : n_obstacles[i]] = cost._arrays[4]
    weights, r, goal, u_ref, _, bounds, penalty = (np.stack([cost._arrays[k] for cost in costs]) if k != 4 else None
                                                   for k in range(7))
    run = _KernelRun(
        states=np.empty((n, most, horizon + 1, _NX)), controls=np.empty((n, most, horizon, _NU)),
        gains=np.zeros((n, most, horizon, _NU, _NX)), costs=np.empty((n, most)), status=np.empty((n, most), dtype=np.int64),
        iterations=np.zeros((n, most), dtype=np.int64), regularization=np.empty((n, most)),
        history=np.empty((n, most, options.max_iterations + 1)), history_len=np.empty((n, most), dtype=np.int64),
    )
    kernel = _ilqr_batch_parallel if n >= PARALLEL_SOLVES and parallel_is_safe() else _ilqr_batch_serial
    kernel(np.ascontiguousarray(np.stack(x0s)), padded, n_guess, dynamics._low, dynamics._high, dynamics._p, dynamics.dt,
           dynamics.substeps, weights, r, goal, u_ref, obstacles, n_obstacles, bounds, penalty, options._steps,
           options._reals, options.max_iterations, options.prune_guesses, *run)
    return [_KernelRun(*(field[i, : n_guess[i]] for field in run)) for i in range(n)]


def ilqr(cost: PaperCost, dynamics: QuadrotorDynamics, x0: np.ndarray, controls: np.ndarray,
         options: SolverOptions | None = None) -> ILQRSolution:
    """Minimise ``cost`` over the controls of ``dynamics`` from ``x0`` by iLQR; return the best guess's plan.

    Args:
        cost: the cost of the problem (goal, weights, obstacles, walls).
        dynamics: the discrete model; its control limits are the box of the controls.
        x0: initial state ``[6]``.
        controls: initial guess ``[T, 2]`` or guesses ``[G, T, 2]`` (clipped to the limits), e.g.
            from :mod:`baselines.guesses`. Each guess is optimised independently, with its own
            regularisation, step and termination (see ``SolverOptions.prune_guesses``).
        options: solver parameters; :class:`SolverOptions` defaults when None.

    Returns:
        The :class:`ILQRSolution` of the guess with the lowest final cost (the first on ties):
        states ``[T+1, 6]``, controls ``[T, 2]``, gains ``[T, 2, 6]``, cost, iterations and status.
        Non-finite inputs do not raise: a non-finite ``x0`` or goal gives a flagged hover plan, a
        non-finite guess is replaced by the hover guess (``converged`` is then False).

    Raises:
        ValueError: if ``cost`` is not a :class:`PaperCost` or ``dynamics`` not a
            :class:`QuadrotorDynamics` (the compiled kernel is specialised to them), or on a
            malformed ``x0``, ``controls`` or ``options``.
    """
    options = _check_solver(dynamics, options)
    x0, guesses, valid_problem, bad_guess = _problem(cost, dynamics, x0, controls)
    run = _run_kernel(cost, dynamics, x0, guesses, options, optimise=True) if valid_problem else None
    return _best_plan(cost, dynamics, x0, guesses, options, run, valid_problem, bad_guess)


def ilqr_batch(costs: Sequence[PaperCost], dynamics: QuadrotorDynamics, x0s: Sequence[np.ndarray],
               controls: Sequence[np.ndarray], options: SolverOptions | None = None) -> list[ILQRSolution]:
    """:func:`ilqr` of several problems of one ``dynamics`` in one compiled call.

    The plans are ``[ilqr(cost, dynamics, x0, guesses, options) for ...]`` bit for bit (each
    problem is solved by the same kernel, alone); the problems are spread over numba's threads
    when there are at least :data:`PARALLEL_SOLVES` of them and the threading layer can be called
    from several Python threads at once (:func:`~drone_rad_env.parallel.parallel_is_safe`). The
    experts replan every sub-environment that has a new reading with it.

    Args:
        costs: one :class:`PaperCost` per problem.
        dynamics: the discrete model, shared.
        x0s: one initial state ``[6]`` per problem.
        controls: one guess ``[T, 2]`` or guesses ``[G, T, 2]`` per problem (their numbers may
            differ; problems of another horizon than the first are solved one at a time).
        options: solver parameters, shared; :class:`SolverOptions` defaults when None.

    Raises:
        ValueError: as :func:`ilqr`, naming the problem; or the three sequences differ in length.
    """
    options = _check_solver(dynamics, options)
    if not len(costs) == len(x0s) == len(controls):
        raise ValueError(f"costs, x0s and controls must have one entry per problem, got {len(costs)}, {len(x0s)} "
                         f"and {len(controls)}")
    problems = []
    for index, (cost, x0, guesses) in enumerate(zip(costs, x0s, controls)):
        try:
            problems.append(_problem(cost, dynamics, x0, guesses))
        except ValueError as error:
            raise ValueError(f"problem {index}: {error}") from None
    horizon = problems[0][1].shape[1] if problems else 0
    batched = [i for i, (_, guesses, valid, _) in enumerate(problems) if valid and guesses.shape[1] == horizon]
    runs: list[_KernelRun | None] = [None] * len(problems)
    if batched:
        for i, run in zip(batched, _run_batch_kernel([costs[i] for i in batched], dynamics,
                                                     [problems[i][0] for i in batched],
                                                     [problems[i][1] for i in batched], options)):
            runs[i] = run
    plans = []
    for i, (cost, (x0, guesses, valid, bad_guess)) in enumerate(zip(costs, problems)):
        if valid and runs[i] is None:  # (another horizon than the batch's)
            runs[i] = _run_kernel(cost, dynamics, x0, guesses, options, optimise=True)
        plans.append(_best_plan(cost, dynamics, x0, guesses, options, runs[i], valid, bad_guess))
    return plans


def _check_solver(dynamics: QuadrotorDynamics, options: SolverOptions | None) -> SolverOptions:
    """The options (the defaults for None), once the dynamics and the options are the kernel's classes."""
    if not isinstance(dynamics, QuadrotorDynamics):
        raise ValueError(f"dynamics must be a QuadrotorDynamics (the compiled kernel is specialised to it), "
                         f"got {type(dynamics).__name__}")
    options = _DEFAULT_OPTIONS if options is None else options
    if not isinstance(options, SolverOptions):
        raise ValueError(f"options must be a SolverOptions, got {type(options).__name__}")
    return options


def _problem(cost: PaperCost, dynamics: QuadrotorDynamics, x0: Any, controls: Any) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    """``(x0, guesses, valid_problem, bad_guess)`` of one problem, checked: non-finite guesses replaced
    by the hover guess, and whether ``x0`` and the goal are finite (else a flagged hover plan)."""
    if not isinstance(cost, PaperCost):
        raise ValueError(f"cost must be a PaperCost (the compiled kernel is specialised to it), got {type(cost).__name__}")
    x0 = _as_vector(x0, "x0")
    guesses = _as_guesses(controls)
    bad_guess = ~np.isfinite(guesses).all(axis=(1, 2))
    guesses[bad_guess] = dynamics._hover
    valid_problem = bool(np.isfinite(x0).all()) and cost.goal_is_finite
    return x0, guesses, valid_problem, bool(bad_guess.any())


def _best_plan(cost: PaperCost, dynamics: QuadrotorDynamics, x0: np.ndarray, guesses: np.ndarray, options: SolverOptions,
               run: _KernelRun | None, valid_problem: bool, bad_guess: bool) -> ILQRSolution:
    """The :class:`ILQRSolution` of a kernel run (None: an invalid problem): the cheapest guess
    whose plan is collision-free, else the cheapest; hover plans where no guess has a finite cost."""
    if run is None or not np.isfinite(run.costs).any():
        # hover plans from x0 (non-finite entries read as 0), evaluated but not optimised
        hover_guesses = np.array(np.broadcast_to(dynamics._hover, guesses.shape))
        run = _run_kernel(cost, dynamics, np.where(np.isfinite(x0), x0, 0.0), hover_guesses, options, optimise=False)
    finite = np.isfinite(run.costs)  # a finite cost implies finite states (the cost is quadratic in them)
    best = int(np.argmin(np.where(finite, run.costs, np.inf))) if finite.any() else 0
    obstacles, bounds = cost._arrays[4], cost._arrays[5]
    if finite.any() and not _plan_metrics(run.states[best], obstacles, bounds)[2]:
        # the cheapest plan collides (its penalty traded against the goal): the cheapest that does not, if any
        free = np.array([finite[g] and _plan_metrics(run.states[g], obstacles, bounds)[2] for g in range(len(finite))])
        if free.any():
            best = int(np.argmin(np.where(free, run.costs, np.inf)))
    return _solution(cost, run, best, valid_problem, bad_guess)


def _solution(cost: PaperCost, run: _KernelRun, best: int, valid_problem: bool, bad_guess: bool) -> ILQRSolution:
    """The :class:`ILQRSolution` of guess ``best`` of a kernel run."""
    states = run.states[best]
    if not np.isfinite(states).all():  # only for an overflowing fallback plan
        big = np.finfo(np.float64).max
        states = np.nan_to_num(states, nan=0.0, posinf=big, neginf=-big)
    penetration, clearance, free = _plan_metrics(states, cost._arrays[4], cost._arrays[5])
    status_code = int(run.status[best])
    status = _STATUS_NAMES[status_code]
    if not valid_problem:
        status = "invalid_input"
    elif bad_guess and status_code == _CONVERGED:
        status = "invalid_guess"
    value = float(run.costs[best])
    history = run.history[best, : run.history_len[best]]
    return ILQRSolution(
        states=_readonly(states),
        controls=_readonly(run.controls[best]),
        gains=_readonly(run.gains[best]),
        cost=math.inf if math.isnan(value) else value,
        iterations=int(run.iterations[best]),
        converged=status == "converged",
        cost_history=_readonly(np.where(np.isnan(history), np.inf, history)),
        status=status,
        regularization=float(run.regularization[best]),
        guess_index=best,
        guess_costs=_readonly(np.where(np.isnan(run.costs), np.inf, run.costs)),
        max_penetration=float(penetration),
        min_obstacle_clearance=float(clearance),
        collision_free=bool(free),
    )


@njit(cache=True, inline="always")
def _clip(value, low, high):
    """``value`` clipped to ``[low, high]``; NaN stays NaN."""
    if value < low:
        return low
    if value > high:
        return high
    return value


@njit(cache=True, inline="always")
def _all_finite(array):
    """Whether every entry of ``array`` is finite."""
    for value in array.flat:
        if not math.isfinite(value):
            return False
    return True


@njit(cache=True, inline="always")
def _penalty(x, obstacles, bounds, penalty):
    """Obstacle, wall and speed penalties of one state ``[6]`` (see the module docstring)."""
    gamma, margin, speed_limit = penalty[0], penalty[1], penalty[2]
    if not gamma > 0.0:  # gamma = 0: obstacles and walls only enter the plan metrics
        return 0.0
    total = 0.0
    for j in range(obstacles.shape[0]):
        dx, dy = x[0] - obstacles[j, 0], x[1] - obstacles[j, 1]
        depth = obstacles[j, 3] - math.sqrt(dx * dx + dy * dy)
        if depth > 0.0:
            total += depth * depth
    for depth in (margin - (x[0] - bounds[0]), margin - (bounds[1] - x[0]),
                  margin - (x[1] - bounds[2]), margin - (bounds[3] - x[1])):
        if depth > 0.0:
            total += depth * depth
    excess = math.sqrt(x[3] * x[3] + x[4] * x[4]) - speed_limit
    if excess > 0.0:
        total += excess * excess
    return 0.5 * gamma * total


@njit(cache=True, inline="always")
def _penalty_derivatives(x, obstacles, bounds, penalty, lx, lxx):
    """Add the gradient and Gauss-Newton Hessian of :func:`_penalty` at ``x`` to ``lx [6]``, ``lxx [6, 6]``."""
    gamma, margin, speed_limit = penalty[0], penalty[1], penalty[2]
    if not gamma > 0.0:
        return
    for j in range(obstacles.shape[0]):
        dx, dy = x[0] - obstacles[j, 0], x[1] - obstacles[j, 1]
        dist = math.sqrt(dx * dx + dy * dy)
        depth = obstacles[j, 3] - dist
        if depth > 0.0:
            if dist < _CENTER_EPS:  # at a centre the direction is undefined: push upwards
                ux, uy = 0.0, 1.0
            else:
                ux, uy = dx / dist, dy / dist
            lx[0] -= gamma * depth * ux
            lx[1] -= gamma * depth * uy
            lxx[0, 0] += gamma * ux * ux
            lxx[0, 1] += gamma * ux * uy
            lxx[1, 0] += gamma * ux * uy
            lxx[1, 1] += gamma * uy * uy
    left = max(margin - (x[0] - bounds[0]), 0.0)
    right = max(margin - (bounds[1] - x[0]), 0.0)
    ground = max(margin - (x[1] - bounds[2]), 0.0)
    ceiling = max(margin - (bounds[3] - x[1]), 0.0)
    lx[0] += gamma * (right - left)
    lx[1] += gamma * (ceiling - ground)
    lxx[0, 0] += gamma * ((left > 0.0) + (right > 0.0))
    lxx[1, 1] += gamma * ((ground > 0.0) + (ceiling > 0.0))
    speed = math.sqrt(x[3] * x[3] + x[4] * x[4])
    excess = speed - speed_limit
    if excess > 0.0:
        ux, uy = x[3] / max(speed, _TINY), x[4] / max(speed, _TINY)
        lx[3] += gamma * excess * ux
        lx[4] += gamma * excess * uy
        lxx[3, 3] += gamma * ux * ux
        lxx[3, 4] += gamma * ux * uy
        lxx[4, 3] += gamma * ux * uy
        lxx[4, 4] += gamma * uy * uy


@njit(cache=True, inline="always")
def _stage_cost(x, u, terminal, cost):
    """Cost of state ``x [6]`` and control ``u [2]`` at a stage (``u`` unused when ``terminal``)."""
    weights, r, goal, u_ref, obstacles, bounds, penalty = cost
    w = weights[1] if terminal else weights[0]
    total = 0.0
    for i in range(6):
        row = 0.0
        for j in range(6):
            row += w[i, j] * (x[j] - goal[j])
        total += (x[i] - goal[i]) * row
    if not terminal:
        for i in range(2):
            row = 0.0
            for j in range(2):
                row += r[i, j] * (u[j] - u_ref[j])
            total += (u[i] - u_ref[i]) * row
    return 0.5 * total + _penalty(x, obstacles, bounds, penalty)


@njit(cache=True, inline="always")
def _stage_derivatives(x, u, terminal, cost, lx, lu, lxx):
    """Gradients ``lx [6]``, ``lu [2]`` (untouched when ``terminal``) and Hessian ``lxx [6, 6]`` of a stage cost."""
    weights, r, goal, u_ref, obstacles, bounds, penalty = cost
    w = weights[1] if terminal else weights[0]
    for i in range(6):
        row = 0.0
        for j in range(6):
            row += w[i, j] * (x[j] - goal[j])
            lxx[i, j] = w[i, j]
        lx[i] = row
    if not terminal:
        for i in range(2):
            lu[i] = r[i, 0] * (u[0] - u_ref[0]) + r[i, 1] * (u[1] - u_ref[1])
    _penalty_derivatives(x, obstacles, bounds, penalty, lx, lxx)


@njit(cache=True)
def _trajectory_cost(states, controls, cost):
    """Total cost of ``states [T+1, 6]``, ``controls [T, 2]``: the stage costs in order, then the terminal one."""
    horizon = controls.shape[0]
    total = 0.0
    for k in range(horizon):
        total += _stage_cost(states[k], controls[k], False, cost)
    return total + _stage_cost(states[horizon], controls[horizon - 1], True, cost)


@njit(cache=True)
def _trajectory_derivatives(states, controls, cost, lx, lu, lxx):
    """Stage derivatives of a trajectory into ``lx [T+1, 6]``, ``lu [T, 2]``, ``lxx [T+1, 6, 6]``."""
    horizon = controls.shape[0]
    for k in range(horizon):
        _stage_derivatives(states[k], controls[k], False, cost, lx[k], lu[k], lxx[k])
    _stage_derivatives(states[horizon], controls[horizon - 1], True, cost, lx[horizon], lu[horizon - 1], lxx[horizon])


@njit(cache=True)
def _plan_metrics(states, obstacles, bounds):
    """``(max_penetration, min_obstacle_clearance, collision_free)`` of ``states [T+1, 6]``."""
    penetration, clearance, free = 0.0, math.inf, True
    for k in range(states.shape[0]):
        x, y = states[k, 0], states[k, 1]
        for j in range(obstacles.shape[0]):
            dist = math.sqrt((x - obstacles[j, 0]) ** 2 + (y - obstacles[j, 1]) ** 2)
            penetration = max(penetration, obstacles[j, 3] - dist)
            clearance = min(clearance, dist - obstacles[j, 2])
        if not (bounds[0] <= x <= bounds[1] and bounds[2] <= y <= bounds[3]):
            free = False
    return penetration, clearance, free and clearance > 0.0


@njit(cache=True)
def _rollout(x0, controls, dt, substeps, p, states):
    """Open-loop states ``[T+1, 6]`` from ``x0`` under ``controls [T, 2]``, into ``states``."""
    states[0] = x0
    for k in range(controls.shape[0]):
        rk4_step(states[k], controls[k, 0], controls[k, 1], dt, substeps, p, states[k + 1])


@njit(cache=True)
def _linearize(states, controls, dt, substeps, p, jac_a, jac_b):
    """The RK4 Jacobians ``jac_a [T, 6, 6]``, ``jac_b [T, 6, 2]`` at every stage of a trajectory."""
    scratch = np.empty(6)
    for k in range(controls.shape[0]):
        rk4_step_jacobians(states[k], controls[k, 0], controls[k, 1], dt, substeps, p, scratch, jac_a[k], jac_b[k])


@njit(cache=True)
def _box_qp_edges(h, g, lo, hi, x):
    """Exact minimiser of ``1/2 x^T h x + g^T x`` over the box's boundary, into ``x [2]``.

    The minimum over an edge (one coordinate at a bound) is the other coordinate's clipped 1-D
    minimiser; the best of the four edges is taken (the first on ties).
    """
    best = math.inf
    for i in range(2):
        j = 1 - i
        for bound in (lo[i], hi[i]):
            other = _clip(-(g[j] + h[0, 1] * bound) / h[j, j], lo[j], hi[j])
            value = bound * (0.5 * h[i, i] * bound + h[0, 1] * other + g[i]) + other * (0.5 * h[j, j] * other + g[j])
            if value < best:
                best = value
                x[i], x[j] = bound, other


@njit(cache=True)
def _box_qp(h, g, lo, hi, x_free, x):
    """Minimiser of ``1/2 x^T h x + g^T x`` subject to ``lo <= x <= hi`` for a 2-D positive definite ``h``.

    ``x_free [2]`` is the unconstrained minimiser. The first candidate holds the coordinates that
    ``x_free`` violates at their bounds and minimises over the other one (clipped); it is optimal
    when it satisfies the KKT conditions (every coordinate at a bound has a gradient pointing out
    of the box), otherwise the four edges are enumerated (:func:`_box_qp_edges`). Writes the
    minimiser into ``x [2]`` and returns ``(free_0, free_1)``: False for a coordinate held at a
    bound by a gradient pointing out of the box (box-DDP zeroes its feedback).
    """
    c0, c1 = _clip(x_free[0], lo[0], hi[0]), _clip(x_free[1], lo[1], hi[1])
    x[0] = c0 if c0 != x_free[0] else _clip((g[0] + h[0, 1] * c1) / -h[0, 0], lo[0], hi[0])
    x[1] = c1 if c1 != x_free[1] else _clip((g[1] + h[0, 1] * c0) / -h[1, 1], lo[1], hi[1])
    outward = _outward_gradient(h, g, lo, hi, x)
    if outward[0] > 0.0 or outward[1] > 0.0:
        _box_qp_edges(h, g, lo, hi, x)
        outward = _outward_gradient(h, g, lo, hi, x)
    return outward[0] >= 0.0, outward[1] >= 0.0


@njit(cache=True, inline="always")
def _outward_gradient(h, g, lo, hi, x):
    """Per coordinate ``side * gradient`` (``side`` +1 at the upper bound, -1 at the lower, 0 inside).

    Negative where the gradient pushes out of the box (the bound is active), positive where a
    coordinate at a bound should move inwards (the candidate is not optimal).
    """
    side0 = (1.0 if x[0] >= hi[0] else 0.0) - (1.0 if x[0] <= lo[0] else 0.0)
    side1 = (1.0 if x[1] >= hi[1] else 0.0) - (1.0 if x[1] <= lo[1] else 0.0)
    return side0 * (h[0, 0] * x[0] + h[0, 1] * x[1] + g[0]), side1 * (h[1, 0] * x[0] + h[1, 1] * x[1] + g[1])


@njit(cache=True)
def _backward(states, controls, jac_a, jac_b, cost, low, high, mu, gain_fb, gain_ff):
    """One box-DDP backward pass with regularisation ``mu``.

    Writes the feedback gains ``gain_fb [T, 2, 6]`` and the feed-forward steps ``gain_ff [T, 2]``
    (within ``[low - u_k, high - u_k]``). Returns ``(ok, dv1, dv2)``: ``ok`` False when
    ``Q_uu + mu I`` was not positive definite at some stage or the pass overflowed (the gains are
    then meaningless); the predicted cost change of a step ``alpha`` is
    ``alpha dv1 + alpha^2 dv2``.
    """
    horizon = controls.shape[0]
    r = cost[1]
    vx, vxx, lu = np.empty(6), np.empty((6, 6)), np.empty(2)
    _stage_derivatives(states[horizon], controls[horizon - 1], True, cost, vx, lu, vxx)
    lx, lxx = np.empty(6), np.empty((6, 6))
    qx, qu, qxx, qux, quu = np.empty(6), np.empty(2), np.empty((6, 6)), np.empty((2, 6)), np.empty((2, 2))
    va, vb, h = np.empty((6, 6)), np.empty((6, 2)), np.empty((2, 2))
    kff, box, lo, hi = np.empty(2), np.empty(2), np.empty(2), np.empty(2)
    dv1, dv2 = 0.0, 0.0
    for k in range(horizon - 1, -1, -1):
        a, b, big_k = jac_a[k], jac_b[k], gain_fb[k]
        _stage_derivatives(states[k], controls[k], False, cost, lx, lu, lxx)
        _q_terms(a, b, r, vx, vxx, lx, lu, lxx, va, vb, qx, qu, qxx, qux, quu)
        h00, h01, h11 = quu[0, 0] + mu, quu[0, 1], quu[1, 1] + mu
        det = h00 * h11 - h01 * h01
        if not (h00 > 0.0 and det > _PD_RTOL * abs(h00 * h11)):
            return False, 0.0, 0.0
        # -(Q_uu + mu I)^-1 [Q_u | Q_ux] through the adjugate of the 2x2 matrix
        kff[0] = (h11 * qu[0] - h01 * qu[1]) / -det
        kff[1] = (h00 * qu[1] - h01 * qu[0]) / -det
        for j in range(6):
            big_k[0, j] = (h11 * qux[0, j] - h01 * qux[1, j]) / -det
            big_k[1, j] = (h00 * qux[1, j] - h01 * qux[0, j]) / -det
        for i in range(2):
            lo[i] = low[i] - controls[k, i]
            hi[i] = high[i] - controls[k, i]
        if kff[0] < lo[0] or kff[0] > hi[0] or kff[1] < lo[1] or kff[1] > hi[1]:
            h[0, 0], h[0, 1], h[1, 0], h[1, 1] = h00, h01, h01, h11
            free0, free1 = _box_qp(h, qu, lo, hi, kff, box)
            if not (free0 and free1):
                # box-DDP: feedback only through a lone free control, none for a clamped one
                for j in range(6):
                    big_k[0, j] = qux[0, j] / -h00 if free0 else 0.0
                    big_k[1, j] = qux[1, j] / -h11 if free1 else 0.0
            kff[0], kff[1] = box[0], box[1]
        gain_ff[k, 0], gain_ff[k, 1] = kff[0], kff[1]
        if not (math.isfinite(kff[0]) and math.isfinite(kff[1]) and _all_finite(big_k)):
            return False, 0.0, 0.0
        dv1 += kff[0] * qu[0] + kff[1] * qu[1]
        dv2 += 0.5 * (kff[0] * (quu[0, 0] * kff[0] + quu[0, 1] * kff[1]) + kff[1] * (quu[1, 0] * kff[0] + quu[1, 1] * kff[1]))
        _value_update(big_k, kff, qx, qu, qxx, qux, quu, vx, vxx)
    return _all_finite(vx) and _all_finite(vxx), dv1, dv2


@njit(cache=True, inline="always")
def _product(x, y, out):
    """``out = x @ y`` for small dense matrices (written out: numba's ``@`` allocates)."""
    for i in range(x.shape[0]):
        for j in range(y.shape[1]):
            s = 0.0
            for m in range(x.shape[1]):
                s += x[i, m] * y[m, j]
            out[i, j] = s


@njit(cache=True, inline="always")
def _transposed_product(x, y, base, out):
    """``out = base + x^T @ y`` (``base`` None: zero) for small dense matrices."""
    for i in range(x.shape[1]):
        for j in range(y.shape[1]):
            s = 0.0 if base is None else base[i, j]
            for m in range(x.shape[0]):
                s += x[m, i] * y[m, j]
            out[i, j] = s


@njit(cache=True, inline="always")
def _transposed_apply(x, v, base, out):
    """``out = base + x^T @ v`` for a small dense matrix and a vector."""
    for i in range(x.shape[1]):
        s = base[i]
        for m in range(x.shape[0]):
            s += x[m, i] * v[m]
        out[i] = s


@njit(cache=True, inline="always")
def _q_terms(a, b, r, vx, vxx, lx, lu, lxx, va, vb, qx, qu, qxx, qux, quu):
    """The expansion of ``Q = l + V(f)``: ``Q_x, Q_u, Q_xx, Q_ux, Q_uu`` from ``V_x, V_xx`` and ``A, B``.

    ``l_ux = 0`` and ``l_uu = R``; ``Q_uu`` is symmetrised.
    """
    _product(vxx, a, va)  # V_xx A
    _product(vxx, b, vb)  # V_xx B
    _transposed_apply(a, vx, lx, qx)  # l_x + A^T V_x
    _transposed_apply(b, vx, lu, qu)  # l_u + B^T V_x
    _transposed_product(a, va, lxx, qxx)  # l_xx + A^T V_xx A
    _transposed_product(b, va, None, qux)  # B^T V_xx A
    _transposed_product(b, vb, r, quu)  # R + B^T V_xx B
    sym = 0.5 * (quu[0, 1] + quu[1, 0])
    quu[0, 1], quu[1, 0] = sym, sym


@njit(cache=True, inline="always")
def _value_update(big_k, kff, qx, qu, qxx, qux, quu, vx, vxx):
    """The value of the policy ``du = kff + K dx`` into ``vx [6]``, ``vxx [6, 6]``.

    ``V_x = Q_x + K^T Q_uu k + K^T Q_u + Q_ux^T k`` and
    ``V_xx = Q_xx + K^T Q_uu K + K^T Q_ux + Q_ux^T K``, symmetric by construction (the upper
    triangle mirrored, ``Q_xx`` symmetrised).
    """
    quu_k0 = quu[0, 0] * kff[0] + quu[0, 1] * kff[1]
    quu_k1 = quu[1, 0] * kff[0] + quu[1, 1] * kff[1]
    for i in range(6):
        vx[i] = (qx[i] + big_k[0, i] * (quu_k0 + qu[0]) + big_k[1, i] * (quu_k1 + qu[1])
                 + qux[0, i] * kff[0] + qux[1, i] * kff[1])
    for i in range(6):
        kq0 = big_k[0, i] * quu[0, 0] + big_k[1, i] * quu[1, 0]  # (K^T Q_uu)_i
        kq1 = big_k[0, i] * quu[0, 1] + big_k[1, i] * quu[1, 1]
        for j in range(i, 6):
            value = (0.5 * (qxx[i, j] + qxx[j, i]) + kq0 * big_k[0, j] + kq1 * big_k[1, j]
                     + big_k[0, i] * qux[0, j] + big_k[1, i] * qux[1, j]
                     + qux[0, i] * big_k[0, j] + qux[1, i] * big_k[1, j])
            vxx[i, j] = value
            vxx[j, i] = value


@njit(cache=True)
def _forward(states, controls, gain_fb, gain_ff, alpha, problem, ceiling, new_states, new_controls):
    """Closed-loop rollout ``u_k = clip(u_k + alpha k_k + K_k (s - s_k))`` into ``new_states``, ``new_controls``.

    Returns its cost, or ``inf`` as soon as the running cost (a sum of non-negative stage costs)
    reaches ``ceiling`` (the step cannot be accepted) or turns non-finite.
    """
    low, high, p, dt, substeps, cost = problem
    horizon = controls.shape[0]
    new_states[0] = states[0]
    total = 0.0
    for k in range(horizon):
        x = new_states[k]
        for i in range(2):
            u = controls[k, i] + alpha * gain_ff[k, i]
            for j in range(6):
                u += gain_fb[k, i, j] * (x[j] - states[k, j])
            new_controls[k, i] = _clip(u, low[i], high[i])
        total += _stage_cost(x, new_controls[k], False, cost)
        if not total < ceiling:
            return math.inf
        rk4_step(x, new_controls[k, 0], new_controls[k, 1], dt, substeps, p, new_states[k + 1])
    total += _stage_cost(new_states[horizon], new_controls[horizon - 1], True, cost)
    if not (math.isfinite(total) and _all_finite(new_states[horizon])):
        return math.inf
    return total


@njit(cache=True)
def _iterate(states, controls, gains, history, value, mu, n_history, problem, steps, reals, work):
    """One iLQR iteration of one guess: linearise, backward pass (raising ``mu`` until it succeeds),
    convergence test, line search, regularisation update.

    ``states [T+1, 6]``, ``controls [T, 2]`` and ``gains [T, 2, 6]`` are updated in place, the
    accepted cost is appended to ``history``. Returns ``(status, cost, mu, n_history)``.
    """
    low, high, p, dt, substeps, cost = problem
    tol, armijo, _, mu_min, mu_max, factor = reals[0], reals[1], reals[2], reals[3], reals[4], reals[5]
    jac_a, jac_b, gain_fb, gain_ff, new_states, new_controls = work
    _linearize(states, controls, dt, substeps, p, jac_a, jac_b)
    while True:
        ok, dv1, dv2 = _backward(states, controls, jac_a, jac_b, cost, low, high, mu, gain_fb, gain_ff)
        if ok:
            break
        mu = max(mu * factor, mu_min)
        if mu > mu_max:
            return _REG_LIMIT, value, mu, n_history
    gains[:] = gain_fb
    scale = max(abs(value), _TINY)
    if -(dv1 + dv2) <= tol * scale:
        return _CONVERGED, value, mu, n_history
    for alpha in steps:
        new_value = _forward(states, controls, gain_fb, gain_ff, alpha, problem, value, new_states, new_controls)
        actual = value - new_value
        predicted = -(alpha * dv1 + alpha * alpha * dv2)
        if math.isfinite(new_value) and actual > 0.0 and actual >= armijo * predicted:
            states[:] = new_states
            controls[:] = new_controls
            history[n_history] = new_value
            mu = mu / factor
            if mu < mu_min:
                mu = 0.0
            # Converged when an accepted step gains less than ``tol`` of the cost, whatever its
            # size: the tail of partial steps that would follow gains less still.
            status = _CONVERGED if actual <= tol * scale else _RUNNING
            return status, new_value, mu, n_history + 1
    mu = max(mu * factor, mu_min)
    return (_REG_LIMIT if mu > mu_max else _RUNNING), value, mu, n_history


@njit(cache=True)
def _prune(costs, status):
    """Stop the running guesses whose cost exceeds that of a converged guess."""
    best = math.inf
    for g in range(costs.shape[0]):
        if status[g] == _CONVERGED and costs[g] < best:
            best = costs[g]
    for g in range(costs.shape[0]):
        if status[g] == _RUNNING and costs[g] > best:
            status[g] = _PRUNED


@njit(cache=True)
def _ilqr_kernel(x0, guesses, problem, steps, reals, max_iterations, prune, optimise,
                 states, controls, gains, costs, status, iterations, regularization, history, history_len):
    """iLQR of every guess ``[G, T, 2]`` from ``x0 [6]``, in lockstep rounds of one iteration each.

    ``problem`` is ``(low [2], high [2], p, dt, substeps, cost)`` with ``cost`` as
    :meth:`PaperCost._pack`; ``steps`` the line-search step sizes; ``reals`` ``(tolerance,
    armijo, mu_init, mu_min, mu_max, factor)``. With ``optimise`` False the guesses are only
    rolled out and evaluated (status non-finite). The remaining arguments are outputs per guess,
    as :class:`_KernelRun`.
    """
    low, high, p, dt, substeps, cost = problem
    n_guess, horizon = guesses.shape[0], guesses.shape[1]
    for g in range(n_guess):
        for k in range(horizon):
            for i in range(2):
                controls[g, k, i] = _clip(guesses[g, k, i], low[i], high[i])
        _rollout(x0, controls[g], dt, substeps, p, states[g])
        costs[g] = _trajectory_cost(states[g], controls[g], cost)
        history[g, 0] = costs[g]
        history_len[g] = 1
        regularization[g] = reals[2]
        finite = math.isfinite(costs[g]) and _all_finite(states[g])
        status[g] = _RUNNING if optimise and finite else _NONFINITE
    work = (np.empty((horizon, 6, 6)), np.empty((horizon, 6, 2)), np.empty((horizon, 2, 6)), np.empty((horizon, 2)),
            np.empty((horizon + 1, 6)), np.empty((horizon, 2)))
    for _ in range(max_iterations):
        if prune and n_guess > 1:
            _prune(costs, status)
        running = False
        for g in range(n_guess):
            if status[g] != _RUNNING:
                continue
            running = True
            iterations[g] += 1
            status[g], costs[g], regularization[g], history_len[g] = _iterate(
                states[g], controls[g], gains[g], history[g], costs[g], regularization[g], history_len[g],
                problem, steps, reals, work)
        if not running:
            break
    for g in range(n_guess):
        if status[g] == _RUNNING:
            status[g] = _MAX_ITER


def _ilqr_batch_kernel(x0, guesses, n_guess, low, high, p, dt, substeps, weights, r, goal, u_ref, obstacles, n_obstacles,
                       bounds, penalty, steps, reals, max_iterations, prune, states, controls, gains, costs, status,
                       iterations, regularization, history, history_len):
    """:func:`_ilqr_kernel` of problem ``i`` for every ``i`` of the stacked inputs (``x0 [P, 6]``,
    ``guesses [P, G, T, 2]`` of which the first ``n_guess[i]``, the cost's arrays stacked, its
    obstacles ``[P, K, 4]`` of which the first ``n_obstacles[i]``), into the stacked outputs."""
    for i in prange(x0.shape[0]):
        g = n_guess[i]
        cost = (weights[i], r[i], goal[i], u_ref[i], obstacles[i, : n_obstacles[i]], bounds[i], penalty[i])
        _ilqr_kernel(x0[i], guesses[i, :g], (low, high, p, dt, substeps, cost), steps, reals, max_iterations, prune, True,
                     states[i, :g], controls[i, :g], gains[i, :g], costs[i, :g], status[i, :g], iterations[i, :g],
                     regularization[i, :g], history[i, :g], history_len[i, :g])


_ilqr_batch_serial, _ilqr_batch_parallel = serial_and_parallel(_ilqr_batch_kernel)
