"""Iterative LQR (iLQR) planner for the planar quadrotor, with box control limits.

The planner minimises the paper's finite-horizon cost (eq. 14) over the control sequence
``u_0 .. u_{T-1}``::

    J = 1/2 (s_T - s_g)^T Qf (s_T - s_g)
      + 1/2 sum_{k<T} [(s_k - s_g)^T Q (s_k - s_g) + (u_k - u_ref)^T R (u_k - u_ref)]
      + sum_{k<=T} [obstacle and wall penalties of s_k]

with ``u_ref`` the hover control ``[m g, 0]`` and ``s_{k+1} = step(s_k, u_k)`` the RK4 map of
:class:`~drone_rad_env.dynamics.PlanarQuadrotor`. For a circular obstacle ``j`` of centre
``c_j`` and radius ``r_j`` the penalty of state ``k`` is ``gamma / 2 * alpha_jk`` with the
collision factor ``alpha_jk = max(0, r_j + obstacle_margin - |p_k - c_j|)^2``, ``p_k = (x_k, y_k)``;
each of the four walls of the flight area adds ``gamma / 2 * max(0, wall_margin - d_k)^2``
where ``d_k`` is the signed distance of ``p_k`` to that wall (negative beyond it), and a speed
above ``speed_limit`` adds ``gamma / 2 * max(0, |v_k| - speed_limit)^2``. The penalties are
checked at the plan's points, ``dt`` apart; the speed limit keeps those points close enough
(1 m at 5 m/s and 0.2 s) that the straight flight between two points outside a safety disc
cannot cut deep into it, which at 10 m/s it could.

Algorithm (one iteration):

1. The dynamics Jacobians of all stages in one call of ``model.step_jacobians``, the cost
   derivatives of all stages at once (quadratic terms exact, penalties with their exact
   gradient and the positive semi-definite Gauss-Newton Hessian ``gamma n n^T``).
2. A backward pass on an augmented ``[x; 1]`` value function, so that one pair of matrix
   products per stage propagates both ``V_x`` and ``V_xx``. The feed-forward step solves the
   box-constrained 2-D QP ``min 1/2 du^T (Q_uu + mu I) du + Q_u^T du`` subject to the control
   limits exactly (the interior solution, or else the best of the four edge minimisers), and the
   feedback rows of clamped controls are zeroed (box-DDP).
3. A forward pass that rolls out every step size of ``settings.line_search_steps`` in one
   batched call per stage, clipping the controls to the box; the lowest-cost step whose actual
   decrease is at least ``armijo`` times the predicted one is accepted.
4. Levenberg-Marquardt regularisation ``mu`` on ``Q_uu``: raised when ``Q_uu + mu I`` is not
   positive definite or no step is accepted, lowered after an accepted step.

The core is batched over a leading axis of problems: several initial guesses are optimised in
the same numpy calls, each with its own regularisation, step size and termination, so the
result for one guess does not depend on the others. :func:`solve` returns the best guess.

Initial guesses: :func:`tracking_guess` (the default) flies the hover LQR towards the goal and
is a far better cold start than :func:`hover_guess` (4-5 instead of 16-17 iterations for the
paper's take-off); in receding-horizon use, :func:`warm_start` tracks the previous plan,
advanced by the elapsed steps, with its own gains from the current state (1-2 iterations), which
stays robust when the state has drifted off the plan, unlike the open-loop
:func:`shift_controls`.

The solver uses only ``model.step``, ``model.step_jacobians``, ``model.hover_control`` and
``model.params.control_low`` / ``control_high``, so any object with that interface (a linear
test model, a quadrotor with other parameters) can be planned for.

Example:
    >>> import numpy as np
    >>> from drone_rad_env import PlanarQuadrotor
    >>> from baselines.ilqr import ILQRSettings, solve
    >>> quad = PlanarQuadrotor()
    >>> settings = ILQRSettings.paper_high_cost()
    >>> plan = solve(quad, np.zeros(6), np.array([5.0, 5.0, 0, 0, 0, 0]), settings=settings,
    ...              bounds=(-5.0, 10.0, 0.0, 10.0))
    >>> plan.controls.shape, plan.gains.shape
    ((25, 2), (25, 2, 6))
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg

__all__ = [
    "ILQRSettings",
    "ILQRResult",
    "CostDerivatives",
    "solve",
    "plan_cost",
    "trajectory_cost",
    "rollout",
    "hover_guess",
    "tracking_guess",
    "warm_start",
    "hover_lqr_gain",
    "shift_controls",
]

_NX = 6  # state dimension
_NU = 2  # control dimension
_NA = _NX + 1  # augmented state [x; 1]
_NZ = _NA + _NU  # augmented state and control [x; 1; u]
_U = slice(_NA, _NZ)  # the control block of [x; 1; u]
_TINY = 1e-300
_PD_RTOL = 1e-12  # Q_uu + mu I counts as positive definite when det > _PD_RTOL * h00 * h11
_CENTER_EPS = 1e-12  # below this distance to an obstacle centre the push direction is +y

# Status codes of the batched core, and their names in ILQRResult.status.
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
        raise ValueError(f"ILQRSettings.{name} must be a numeric matrix, got {value!r}") from None
    if array.ndim == 0:
        array = np.full(n, float(array))
    if array.ndim == 1:
        if array.shape != (n,):
            raise ValueError(f"ILQRSettings.{name} as a diagonal must have {n} entries, got shape {array.shape}")
        array = np.diag(array)
    if array.shape != (n, n):
        raise ValueError(f"ILQRSettings.{name} must have shape ({n}, {n}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"ILQRSettings.{name} must be finite")
    if not np.allclose(array, array.T, rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(array).max()))):
        raise ValueError(f"ILQRSettings.{name} must be symmetric")
    array = 0.5 * (array + array.T)
    eigenvalues = np.linalg.eigvalsh(array)
    scale = max(1.0, float(np.abs(eigenvalues).max()))
    if definite and not eigenvalues.min() > 1e-12 * scale:
        raise ValueError(f"ILQRSettings.{name} must be positive definite, eigenvalues {eigenvalues}")
    if not definite and eigenvalues.min() < -1e-12 * scale:
        raise ValueError(f"ILQRSettings.{name} must be positive semi-definite, eigenvalues {eigenvalues}")
    array.setflags(write=False)
    return array


def _number(value: Any, name: str, *, low: float | None = None, strict: bool = False, high: float | None = None) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"ILQRSettings.{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"ILQRSettings.{name} must be finite, got {value!r}")
    if low is not None and (number <= low if strict else number < low):
        raise ValueError(f"ILQRSettings.{name} must be {'>' if strict else '>='} {low}, got {value!r}")
    if high is not None and number > high:
        raise ValueError(f"ILQRSettings.{name} must be <= {high}, got {value!r}")
    return number


def _integer(value: Any, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"ILQRSettings.{name} must be an integer >= {low}, got {value!r}")
    return int(value)


@dataclass(frozen=True, eq=False)
class ILQRSettings:
    """Cost weights, horizon and solver parameters; validated, immutable.

    The defaults are the paper's high-cost preset (:meth:`paper_high_cost`). Weights may be
    given as matrices, diagonals or scalars; they are stored as read-only ``float64`` matrices.
    Use :func:`dataclasses.replace` or the presets' ``**overrides`` for variants.

    Args:
        Q: stage state weight ``[6, 6]``, symmetric positive semi-definite.
        Qf: terminal state weight ``[6, 6]``, symmetric positive semi-definite.
        R: control weight ``[2, 2]`` on ``u - u_hover``, symmetric positive definite.
        horizon: number of control steps ``T``.
        dt: duration of one control step [s].
        substeps: RK4 substeps per control step.
        gamma: weight of the obstacle and wall penalties.
        obstacle_margin: safety distance added to every obstacle radius [m].
        wall_margin: safety distance to the walls, the ground and the ceiling [m].
        speed_limit: speed [m/s] above which the penalty applies (``inf`` for none).
        max_iterations: most iterations (backward passes) per initial guess.
        tolerance: convergence threshold on the relative cost decrease of an accepted
            step and on the relative decrease predicted by the backward pass.
        line_search_steps: the step sizes tried together in the forward pass, in ``(0, 1]``.
        armijo: an accepted step decreases the cost by at least this fraction of the
            decrease predicted for it, in ``(0, 1)``.
        regularization_init: initial ``mu`` added to the diagonal of ``Q_uu``.
        regularization_min: smallest non-zero ``mu``; a smaller one is set to 0.
        regularization_max: the optimisation of a guess stops when ``mu`` exceeds this.
        regularization_factor: ``mu`` is multiplied by this after a failure and divided by it
            after a success, ``> 1``.
        prune_guesses: with several initial guesses, stop optimising a guess once its cost
            exceeds that of a converged guess (it could still end lower, but rarely does), so a
            batch does not wait for its slowest guess. The returned guess is unaffected: it is
            always one that ran to its own end. False optimises every guess to its end.
    """

    Q: np.ndarray = field(default_factory=lambda: np.diag([10.0, 10.0, 10.0, 2.0, 2.0, 2.0]))
    Qf: np.ndarray = field(default_factory=lambda: 100.0 * np.eye(_NX))
    R: np.ndarray = field(default_factory=lambda: 0.1 * np.eye(_NU))
    horizon: int = 25
    dt: float = 0.2
    substeps: int = 1
    gamma: float = 1.0e4
    obstacle_margin: float = 0.6
    wall_margin: float = 0.5
    speed_limit: float = 5.0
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
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        put("Q", _square_matrix(self.Q, _NX, "Q", definite=False))
        put("Qf", _square_matrix(self.Qf, _NX, "Qf", definite=False))
        put("R", _square_matrix(self.R, _NU, "R", definite=True))
        put("horizon", _integer(self.horizon, "horizon", 1))
        put("dt", _number(self.dt, "dt", low=0.0, strict=True))
        put("substeps", _integer(self.substeps, "substeps", 1))
        put("gamma", _number(self.gamma, "gamma", low=0.0))
        put("obstacle_margin", _number(self.obstacle_margin, "obstacle_margin", low=0.0))
        put("wall_margin", _number(self.wall_margin, "wall_margin", low=0.0))
        if not (isinstance(self.speed_limit, (int, float)) and not isinstance(self.speed_limit, bool) and self.speed_limit > 0):
            raise ValueError(f"ILQRSettings.speed_limit must be > 0 (inf for none), got {self.speed_limit!r}")
        put("speed_limit", float(self.speed_limit))
        put("max_iterations", _integer(self.max_iterations, "max_iterations", 1))
        put("tolerance", _number(self.tolerance, "tolerance", low=0.0, strict=True))
        try:
            steps = tuple(float(a) for a in self.line_search_steps)
        except (TypeError, ValueError):
            raise ValueError(f"ILQRSettings.line_search_steps must be a sequence of numbers, got {self.line_search_steps!r}") from None
        if not steps or not all(math.isfinite(a) and 0.0 < a <= 1.0 for a in steps):
            raise ValueError(f"ILQRSettings.line_search_steps must be a non-empty sequence in (0, 1], got {self.line_search_steps!r}")
        put("line_search_steps", steps)
        put("armijo", _number(self.armijo, "armijo", low=0.0, strict=True))
        if self.armijo >= 1.0:
            raise ValueError(f"ILQRSettings.armijo must be < 1, got {self.armijo!r}")
        put("regularization_init", _number(self.regularization_init, "regularization_init", low=0.0))
        put("regularization_min", _number(self.regularization_min, "regularization_min", low=0.0, strict=True))
        put("regularization_max", _number(self.regularization_max, "regularization_max", low=self.regularization_min, strict=True))
        put("regularization_factor", _number(self.regularization_factor, "regularization_factor", low=1.0, strict=True))
        if not isinstance(self.prune_guesses, (bool, np.bool_)):
            raise ValueError(f"ILQRSettings.prune_guesses must be a bool, got {self.prune_guesses!r}")
        put("prune_guesses", bool(self.prune_guesses))

    @classmethod
    def paper_high_cost(cls, **overrides: Any) -> "ILQRSettings":
        """The paper's high-cost weights: ``Q = diag[10, 10, 10, 2, 2, 2]``, ``Qf = 100 I``, ``R = 0.1 I``.

        Horizon 25 steps of 0.2 s, ``gamma = 1e4``; keyword ``overrides`` replace any field.
        """
        values: dict[str, Any] = dict(
            Q=np.diag([10.0, 10.0, 10.0, 2.0, 2.0, 2.0]), Qf=100.0 * np.eye(_NX), R=0.1 * np.eye(_NU),
            horizon=25, dt=0.2, gamma=1.0e4,
        )
        values.update(overrides)
        return cls(**values)

    @classmethod
    def paper_low_cost(cls, **overrides: Any) -> "ILQRSettings":
        """The paper's low-cost weights: ``Q = diag[3, 3, 3, .6, .6, .6]``, ``Qf = 30 I``, ``R = 0.1 I``.

        Horizon 25 steps of 0.2 s, ``gamma = 1e4``; keyword ``overrides`` replace any field.
        """
        values: dict[str, Any] = dict(
            Q=np.diag([3.0, 3.0, 3.0, 0.6, 0.6, 0.6]), Qf=30.0 * np.eye(_NX), R=0.1 * np.eye(_NU),
            horizon=25, dt=0.2, gamma=1.0e4,
        )
        values.update(overrides)
        return cls(**values)


@dataclass(frozen=True, eq=False)
class ILQRResult:
    """The plan of the best initial guess. All arrays are read-only and finite.

    Attributes:
        states: planned states ``[T+1, 6]``, ``states[0] = x0`` (for a valid ``x0``).
        controls: planned controls ``[T, 2]``, within the control limits.
        gains: feedback gains ``[T, 2, 6]``: apply ``clip(controls[k] + gains[k] @ (s - states[k]))``
            to track the plan. They come from the last backward pass (at the final plan when
            convergence was detected by the predicted decrease, else at the plan before the
            last step); rows of controls clamped at a limit are zero.
        cost: total cost of the plan (eq. 14 with the penalties); ``inf`` only when even the
            fallback plan overflows (an absurd finite ``x0``).
        iterations: iterations (backward passes) spent on this guess.
        converged: True when the optimisation met ``settings.tolerance`` and every input was
            valid.
        cost_history: the initial cost and the cost after each accepted step ``[n_accepted + 1]``,
            non-increasing.
        status: ``"converged"``, ``"max_iterations"``, ``"regularization_limit"`` (no step could
            be taken), ``"non_finite"`` (the rollout of every guess overflowed),
            ``"invalid_input"`` (non-finite ``x0`` or goal: a hover plan is returned unoptimised,
            non-finite entries of ``x0`` read as 0), or ``"invalid_guess"`` (a non-finite guess
            was replaced by the hover guess before optimising).
        regularization: the final ``mu`` of this guess.
        guess_index: index of the returned guess among the initial guesses.
        guess_costs: final cost of every guess ``[G]`` (``inf`` for guesses that overflowed; for
            a guess stopped by ``settings.prune_guesses``, its cost when stopped).
        max_penetration: largest depth [m] of a planned position into a safety disc
            (obstacle radius plus margin), i.e. ``sqrt(max alpha_jk)``; 0 when none is entered.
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


class CostDerivatives(NamedTuple):
    """Cost of trajectories and its derivatives; leading axes ``...`` as the inputs.

    Attributes:
        cost: ``[...]``.
        lx: gradient with respect to the states ``[..., T+1, 6]``.
        lu: gradient with respect to the controls ``[..., T, 2]``.
        lxx: state Hessians ``[..., T+1, 6, 6]``, exact for the quadratic terms and Gauss-Newton
            (``gamma n n^T``) for the penalties.
        luu: control Hessian ``R`` ``[2, 2]``, the same for every stage (there is no ``lux``).
    """

    cost: np.ndarray
    lx: np.ndarray
    lu: np.ndarray
    lxx: np.ndarray
    luu: np.ndarray


class _Cost:
    """Precomputed cost data of one planning problem (shared by every guess)."""

    __slots__ = ("goal", "u_ref", "weights", "R", "gamma", "centers", "radii", "safe_radii", "bounds", "wall_margin",
                 "speed_limit", "penalize")

    def __init__(self, settings: ILQRSettings, goal: np.ndarray, u_ref: np.ndarray,
                 obstacles: np.ndarray | None, bounds: np.ndarray | None):
        horizon = settings.horizon
        self.goal = goal
        self.u_ref = u_ref
        weights = np.empty((horizon + 1, _NX, _NX))
        weights[:horizon] = settings.Q
        weights[horizon] = settings.Qf
        self.weights = weights
        self.R = settings.R
        self.gamma = settings.gamma
        if obstacles is None or len(obstacles) == 0:
            self.centers = self.radii = self.safe_radii = None
        else:
            self.centers = obstacles[:, :2].copy()
            self.radii = obstacles[:, 2].copy()
            self.safe_radii = self.radii + settings.obstacle_margin
        self.bounds = bounds
        self.wall_margin = settings.wall_margin
        self.speed_limit = settings.speed_limit
        self.penalize = settings.gamma > 0.0  # with gamma = 0 obstacles and bounds only enter the metrics

    def evaluate(self, states: np.ndarray, controls: np.ndarray, derivatives: bool):
        """Cost ``[...]`` of ``states [..., T+1, 6]``, ``controls [..., T, 2]``, and optionally
        ``(lx, lu, lxx)`` as in :class:`CostDerivatives`."""
        err = states - self.goal
        werr = (self.weights @ err[..., None])[..., 0]  # W_k (s_k - s_g)
        du = controls - self.u_ref
        rdu = du @ self.R
        cost = 0.5 * (np.einsum("...ti,...ti->...", err, werr) + np.einsum("...ti,...ti->...", du, rdu))
        if derivatives:
            lx, lxx = werr, np.broadcast_to(self.weights, err.shape + (_NX,)).copy()
        pos = states[..., :2]
        gamma = self.gamma
        if self.centers is not None and self.penalize:
            diff = pos[..., None, :] - self.centers  # [..., T+1, K, 2]
            dist = np.sqrt(np.einsum("...i,...i->...", diff, diff))
            depth = np.maximum(self.safe_radii - dist, 0.0)
            cost = cost + (0.5 * gamma) * np.einsum("...tk,...tk->...", depth, depth)
            if derivatives and np.any(depth > 0.0):
                near = dist < _CENTER_EPS
                unit = diff / np.where(near, 1.0, dist)[..., None]
                if np.any(near):  # at a centre the direction is undefined: push upwards
                    unit = np.where(near[..., None], np.array([0.0, 1.0]), unit)
                lx[..., :2] -= gamma * np.einsum("...k,...ki->...i", depth, unit)
                lxx[..., :2, :2] += gamma * np.einsum("...k,...ki,...kj->...ij", (depth > 0.0).astype(np.float64), unit, unit)
        if self.bounds is not None and self.penalize:
            x_min, x_max, y_min, y_max = self.bounds
            margin = self.wall_margin
            x, y = pos[..., 0], pos[..., 1]
            left = np.maximum(margin - (x - x_min), 0.0)
            right = np.maximum(margin - (x_max - x), 0.0)
            ground = np.maximum(margin - (y - y_min), 0.0)
            ceiling = np.maximum(margin - (y_max - y), 0.0)
            wall = left * left + right * right + ground * ground + ceiling * ceiling
            cost = cost + (0.5 * gamma) * wall.sum(axis=-1)
            if derivatives:
                lx[..., 0] += gamma * (right - left)
                lx[..., 1] += gamma * (ceiling - ground)
                lxx[..., 0, 0] += gamma * ((left > 0.0).astype(np.float64) + (right > 0.0))
                lxx[..., 1, 1] += gamma * ((ground > 0.0).astype(np.float64) + (ceiling > 0.0))
        if math.isfinite(self.speed_limit) and self.penalize:
            velocity = states[..., 3:5]
            speed = np.sqrt(np.einsum("...i,...i->...", velocity, velocity))
            excess = np.maximum(speed - self.speed_limit, 0.0)
            cost = cost + (0.5 * gamma) * np.einsum("...t,...t->...", excess, excess)
            if derivatives and np.any(excess > 0.0):
                unit = velocity / np.maximum(speed, _TINY)[..., None]
                lx[..., 3:5] += gamma * excess[..., None] * unit
                lxx[..., 3:5, 3:5] += gamma * (excess > 0.0)[..., None, None] * unit[..., :, None] * unit[..., None, :]
        if derivatives:
            return cost, lx, rdu, lxx
        return cost

    def plan_metrics(self, states: np.ndarray) -> tuple[float, float, bool]:
        """``(max_penetration, min_obstacle_clearance, collision_free)`` of one plan ``[T+1, 6]``."""
        pos = states[:, :2]
        penetration, clearance, free = 0.0, math.inf, True
        if self.centers is not None:
            dist = np.sqrt(((pos[:, None, :] - self.centers) ** 2).sum(axis=-1))
            penetration = float(np.maximum(self.safe_radii - dist, 0.0).max())
            clearance = float((dist - self.radii).min())
            free = clearance > 0.0
        if self.bounds is not None:
            x_min, x_max, y_min, y_max = self.bounds
            inside = (pos[:, 0] >= x_min) & (pos[:, 0] <= x_max) & (pos[:, 1] >= y_min) & (pos[:, 1] <= y_max)
            free = free and bool(inside.all())
        return penetration, clearance, free


# ----------------------------------------------------------------------------------------------
# Input handling
# ----------------------------------------------------------------------------------------------


def _control_box(model: Any) -> tuple[np.ndarray, np.ndarray]:
    low = np.asarray(model.params.control_low, dtype=np.float64).reshape(_NU)
    high = np.asarray(model.params.control_high, dtype=np.float64).reshape(_NU)
    return low, high


def _hover(model: Any) -> np.ndarray:
    low, high = _control_box(model)
    return np.clip(np.asarray(model.hover_control, dtype=np.float64).reshape(_NU), low, high)


def _as_obstacles(obstacles: Any) -> np.ndarray | None:
    if obstacles is None:
        return None
    array = np.asarray(obstacles, dtype=np.float64)
    if array.size == 0:
        return None
    if array.ndim == 1:
        array = array[None]
    if array.ndim != 2 or array.shape[1] < 3:
        raise ValueError(f"obstacles must have shape [K, 3] as rows (cx, cy, r) (extra columns are ignored), got {array.shape}")
    array = array[:, :3]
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


def _as_vector(value: Any, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (_NX,):
        raise ValueError(f"{name} must have shape ({_NX},), got {array.shape}")
    return array


def _as_guesses(initial_controls: Any, settings: ILQRSettings) -> np.ndarray:
    horizon = settings.horizon
    guesses = np.array(initial_controls, dtype=np.float64)
    if guesses.ndim == 2:
        guesses = guesses[None]
    if guesses.ndim != 3 or guesses.shape[1:] != (horizon, _NU) or guesses.shape[0] == 0:
        raise ValueError(f"initial_controls must have shape [{horizon}, 2] or [G, {horizon}, 2] (G >= 1), got {np.shape(initial_controls)}")
    return guesses


# ----------------------------------------------------------------------------------------------
# Public helpers
# ----------------------------------------------------------------------------------------------


def hover_guess(model: Any, settings: ILQRSettings) -> np.ndarray:
    """The hover control repeated over the horizon, ``[T, 2]`` (the cold-start guess)."""
    return np.tile(_hover(model), (settings.horizon, 1))


def shift_controls(controls: np.ndarray, steps: int, model: Any) -> np.ndarray:
    """A warm start: ``controls [..., T, 2]`` advanced by ``steps``, padded at the end with hover."""
    controls = np.asarray(controls, dtype=np.float64)
    steps = int(steps)
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    out = np.empty_like(controls)
    horizon = controls.shape[-2]
    keep = max(horizon - steps, 0)
    out[..., :keep, :] = controls[..., horizon - keep:, :]
    out[..., keep:, :] = _hover(model)
    return out


def hover_lqr_gain(model: Any, settings: ILQRSettings) -> np.ndarray:
    """Infinite-horizon discrete LQR gain ``K [2, 6]`` of the hover (weights ``Q``, ``R``).

    ``u = hover + K (s - s_hover)`` stabilises the hover at any position: the dynamics do not
    depend on where the drone is, so neither does the gain, and callers compute it once.
    Zeros when the Riccati equation has no stabilising solution for this model.
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        _, a, b = model.step_jacobians(np.zeros(_NX), _hover(model), settings.dt, settings.substeps)
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        try:
            p = scipy.linalg.solve_discrete_are(a, b, settings.Q, settings.R)
            gain = -np.linalg.solve(settings.R + b.T @ p @ b, b.T @ p @ a)
        except (np.linalg.LinAlgError, ValueError):
            return np.zeros((_NU, _NX))
    return gain if np.all(np.isfinite(gain)) else np.zeros((_NU, _NX))


_HOVER_GAINS: "weakref.WeakKeyDictionary[ILQRSettings, dict]" = weakref.WeakKeyDictionary()


def _cached_hover_gain(model: Any, settings: ILQRSettings) -> np.ndarray:
    """:func:`hover_lqr_gain`, remembered per settings and model parameters (a Riccati solve per call adds up)."""
    try:
        key = model.params
        hash(key)
    except (AttributeError, TypeError):  # a duck-typed model without hashable parameters
        return hover_lqr_gain(model, settings)
    gains = _HOVER_GAINS.setdefault(settings, {})
    if key not in gains:
        gains[key] = hover_lqr_gain(model, settings)
    return gains[key]


def _closed_loop_controls(model: Any, settings: ILQRSettings, x0: np.ndarray, ref_states: np.ndarray,
                          ref_controls: np.ndarray, gains: np.ndarray, max_position_error: float) -> np.ndarray:
    """Controls ``[T, 2]`` of the rollout of ``u_k = clip(ref_u_k + K_k (s_k - ref_s_k))`` from ``x0``.

    The position part of ``s_k - ref_s_k`` is shortened to at most ``max_position_error``.
    Returns the hover guess if the rollout is not finite.
    """
    low, high = _control_box(model)
    controls = np.empty((settings.horizon, _NU))
    state = np.asarray(x0, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(settings.horizon):
            error = state - ref_states[k]
            distance = math.hypot(error[0], error[1])
            if distance > max_position_error:
                error[:2] *= max_position_error / distance
            controls[k] = np.clip(ref_controls[k] + gains[k] @ error, low, high)
            state = model.step(state, controls[k], settings.dt, settings.substeps)
        if not (np.all(np.isfinite(controls)) and np.all(np.isfinite(state))):
            return hover_guess(model, settings)
    return controls


def tracking_guess(model: Any, x0: np.ndarray, goal: np.ndarray, settings: ILQRSettings,
                   max_position_error: float = 3.0, gain: np.ndarray | None = None) -> np.ndarray:
    """A cold-start guess ``[T, 2]``: the controls of the hover LQR about ``goal`` flown from ``x0``.

    The law ``u = clip(hover + K (s - goal))`` with :func:`hover_lqr_gain` at the goal position,
    the position error shortened to ``max_position_error`` [m] so that far goals do not ask for
    a flip. Much closer to the optimum than :func:`hover_guess` when the drone is moving or the
    goal is far, so iLQR needs fewer iterations from it. Non-finite inputs give the hover guess.
    ``gain`` is :func:`hover_lqr_gain`, computed here when not given.
    """
    x0 = _as_vector(x0, "x0")
    goal = _as_vector(goal, "goal")
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(goal))):
        return hover_guess(model, settings)
    horizon = settings.horizon
    gain = hover_lqr_gain(model, settings) if gain is None else gain
    return _closed_loop_controls(model, settings, x0, np.broadcast_to(goal, (horizon, _NX)),
                                 np.broadcast_to(_hover(model), (horizon, _NU)),
                                 np.broadcast_to(gain, (horizon, _NU, _NX)), max_position_error)


def warm_start(model: Any, x0: np.ndarray, previous: "ILQRResult", steps: int, settings: ILQRSettings,
               max_position_error: float = 3.0, gain: np.ndarray | None = None) -> np.ndarray:
    """A warm-start guess ``[T, 2]``: the previous plan, advanced by ``steps``, tracked from ``x0`` by its gains.

    Stage ``k`` applies ``clip(controls[k+steps] + gains[k+steps] (s - states[k+steps]))`` of
    ``previous``; past the previous horizon the hover LQR holds its final planned position.
    Unlike :func:`shift_controls` (open loop), a state that drifted off the plan is steered back
    instead of diverging, which keeps the iteration count low. Non-finite inputs give the hover guess.
    ``gain`` is :func:`hover_lqr_gain`, computed here when not given.
    """
    x0 = _as_vector(x0, "x0")
    steps = int(steps)
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    horizon = settings.horizon
    if previous.controls.shape[0] != horizon:
        raise ValueError(f"previous plan has {previous.controls.shape[0]} steps, settings.horizon is {horizon}")
    if not np.all(np.isfinite(x0)):
        return hover_guess(model, settings)
    keep = max(horizon - steps, 0)
    ref_states = np.empty((horizon, _NX))
    ref_controls = np.empty((horizon, _NU))
    gains = np.empty((horizon, _NU, _NX))
    ref_states[:keep] = previous.states[steps:steps + keep]
    ref_controls[:keep] = previous.controls[steps:steps + keep]
    gains[:keep] = previous.gains[steps:steps + keep]
    final = previous.states[-1].copy()
    final[2:] = 0.0
    ref_states[keep:] = final
    ref_controls[keep:] = _hover(model)
    gains[keep:] = hover_lqr_gain(model, settings) if gain is None else gain
    return _closed_loop_controls(model, settings, x0, ref_states, ref_controls, gains, max_position_error)


def rollout(model: Any, x0: np.ndarray, controls: np.ndarray, dt: float, substeps: int = 1) -> np.ndarray:
    """Open-loop states ``[..., T+1, 6]`` from ``x0 [..., 6]`` under ``controls [..., T, 2]`` (not clipped)."""
    controls = np.asarray(controls, dtype=np.float64)
    x0 = np.asarray(x0, dtype=np.float64)
    batch = np.broadcast_shapes(x0.shape[:-1], controls.shape[:-2])
    states = np.empty(batch + (controls.shape[-2] + 1, _NX))
    state = np.broadcast_to(x0, batch + (_NX,))
    controls = np.broadcast_to(controls, batch + controls.shape[-2:])
    states[..., 0, :] = state
    for k in range(controls.shape[-2]):
        state = model.step(state, controls[..., k, :], dt, substeps)
        states[..., k + 1, :] = state
    return states


def trajectory_cost(
    states: np.ndarray,
    controls: np.ndarray,
    goal: np.ndarray,
    settings: ILQRSettings,
    u_ref: np.ndarray,
    obstacles: np.ndarray | None = None,
    bounds: np.ndarray | None = None,
    derivatives: bool = False,
) -> np.ndarray | CostDerivatives:
    """The cost of given trajectories (no dynamics involved), optionally with its derivatives.

    Args:
        states: ``[..., T+1, 6]``.
        controls: ``[..., T, 2]``.
        goal: goal state ``[6]``.
        settings: the weights (``horizon`` must equal ``T``).
        u_ref: reference control ``[2]`` (the hover control).
        obstacles: ``[K, 3]`` rows ``(cx, cy, r)`` or None.
        bounds: ``(x_min, x_max, y_min, y_max)`` or None for no walls.
        derivatives: also return the derivatives.

    Returns:
        the cost ``[...]``, or a :class:`CostDerivatives` when ``derivatives`` is True.
    """
    states = np.asarray(states, dtype=np.float64)
    controls = np.asarray(controls, dtype=np.float64)
    if states.shape[-2:] != (settings.horizon + 1, _NX) or controls.shape[-2:] != (settings.horizon, _NU):
        raise ValueError(f"states must be [..., {settings.horizon + 1}, 6] and controls [..., {settings.horizon}, 2], "
                         f"got {states.shape} and {controls.shape}")
    cost_model = _Cost(settings, _as_vector(goal, "goal"), np.asarray(u_ref, dtype=np.float64).reshape(_NU),
                       _as_obstacles(obstacles), _as_bounds(bounds))
    if not derivatives:
        return cost_model.evaluate(states, controls, False)
    cost, lx, lu, lxx = cost_model.evaluate(states, controls, True)
    return CostDerivatives(cost, lx, lu, lxx, settings.R.copy())


def plan_cost(
    model: Any,
    x0: np.ndarray,
    goal: np.ndarray,
    controls: np.ndarray,
    settings: ILQRSettings,
    obstacles: np.ndarray | None = None,
    bounds: np.ndarray | None = None,
) -> float | np.ndarray:
    """Total cost of the open-loop rollout of ``controls`` (``[T, 2]`` gives a float, ``[G, T, 2]`` an array ``[G]``).

    The controls are used as given (not clipped), from ``x0 [6]`` towards ``goal [6]``.
    """
    controls = np.asarray(controls, dtype=np.float64)
    states = rollout(model, _as_vector(x0, "x0"), controls, settings.dt, settings.substeps)
    cost = trajectory_cost(states, controls, goal, settings, _hover(model), obstacles, bounds)
    return float(cost) if np.ndim(cost) == 0 else cost


# ----------------------------------------------------------------------------------------------
# Batched core
# ----------------------------------------------------------------------------------------------

_ADJ_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])
_EYE2 = np.eye(_NU)


def _enumerate_box_qp(h: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact minimiser of ``1/2 x^T h x + g^T x`` over the box's boundary, ``[n, 2]``.

    The minimum over an edge (one coordinate at a bound) is the other coordinate's clipped 1-D
    minimiser; the best of the four edges is taken. ``h [n, 2, 2]`` is positive definite.
    """
    diag = np.diagonal(h, axis1=1, axis2=2)
    b = h[:, 0, 1][:, None, None]
    fixed = np.stack((lo, hi), axis=-1)  # [n, coordinate i at a bound, side]
    g_other, diag_other = g[:, ::-1, None], diag[:, ::-1, None]
    other = np.clip(-(g_other + b * fixed) / diag_other, lo[:, ::-1, None], hi[:, ::-1, None])
    value = fixed * (0.5 * diag[:, :, None] * fixed + b * other + g[:, :, None]) + other * (0.5 * diag_other * other + g_other)
    best = np.argmin(value.reshape(-1, 4), axis=1)
    rows = np.arange(best.size)
    at_bound = fixed.reshape(-1, 4)[rows, best]
    free = other.reshape(-1, 4)[rows, best]
    first = best < 2  # coordinate 0 is the one at a bound
    return np.stack((np.where(first, at_bound, free), np.where(first, free, at_bound)), axis=1)


def _box_qp(h: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x_free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimiser of ``1/2 x^T h x + g^T x`` subject to ``lo <= x <= hi`` for ``[n, 2, 2]`` positive definite ``h``.

    ``x_free [n, 2]`` is the unconstrained minimiser. The first candidate holds the coordinates
    that ``x_free`` violates at their bounds and minimises over the other one (clipped). It is
    optimal when it satisfies the KKT conditions (every coordinate at a bound has a gradient
    pointing out of the box); otherwise the four edges are enumerated. Returns
    ``(x [n, 2], free [n, 2])``, ``free`` False for a coordinate held at a bound by a gradient
    pointing out of the box (box-DDP zeroes its feedback).
    """
    diag = h.diagonal(axis1=1, axis2=2)
    clipped_x = np.minimum(np.maximum(x_free, lo), hi)
    other = (g + h[:, 0, 1][:, None] * clipped_x[:, ::-1]) / -diag
    x = np.where(clipped_x != x_free, clipped_x, np.minimum(np.maximum(other, lo), hi))
    # +1 at the upper bound, -1 at the lower one: the gradient is outward where side * grad < 0.
    side = (x >= hi).astype(np.float64) - (x <= lo)
    outward = side * ((h @ x[:, :, None])[:, :, 0] + g)
    wrong = (outward > 0.0).any(axis=1)
    if wrong.any():
        x[wrong] = _enumerate_box_qp(h[wrong], g[wrong], lo[wrong], hi[wrong])
        side = (x >= hi).astype(np.float64) - (x <= lo)
        outward = side * ((h @ x[:, :, None])[:, :, 0] + g)
    return x, outward >= 0.0


def _backward(f_aug: np.ndarray, l_aug: np.ndarray, v_final: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              mu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Backward pass of box-DDP on augmented matrices, for ``P`` problems at once.

    With ``z = [x; 1; u]`` and ``x~ = [x; 1]`` (deviations from the nominal trajectory), the
    bordered matrices carry the gradients with the Hessians, so that one pair of products per
    stage gives ``Q_xx, Q_ux, Q_uu, Q_x, Q_u`` and another ``V_xx, V_x`` of the policy
    ``u = k + K x``.

    Args:
        f_aug: ``[P, T, 7, 9]`` maps ``z -> x~'`` (``[[A, 0, B], [0, 1, 0]]``).
        l_aug: ``[P, T, 9, 9]`` stage cost Hessians bordered by the gradients
            (``[[l_xx, l_x, 0], [l_x^T, 0, l_u^T], [0, l_u, R]]``).
        v_final: ``[P, 7, 7]`` terminal cost Hessian bordered by its gradient.
        lo, hi: ``[P, T, 2]`` bounds on the control step ``du``.
        mu: ``[P]`` regularisation added to the diagonal of ``Q_uu``.

    Returns:
        ``gains [P, T, 2, 7]`` (``[K | k]``), ``q_u [P, T, 2, 3]`` (``[Q_u | Q_uu]``, unregularised)
        and ``ok [P]``: False where ``Q_uu + mu I`` was not positive definite at some stage (or
        the pass overflowed); such a problem's gains are meaningless. Run it under
        ``np.errstate`` (a singular ``Q_uu`` divides by zero before it is detected).
    """
    n_prob, horizon = f_aug.shape[:2]
    f_aug_t = np.ascontiguousarray(np.swapaxes(f_aug, -1, -2))
    gains = np.empty((n_prob, horizon, _NU, _NA))
    q_u = np.empty((n_prob, horizon, _NU, _NU + 1))
    policy = np.zeros((n_prob, _NZ, _NA))  # z = policy @ x~
    policy[:, :_NA, :_NA] = np.eye(_NA)
    policy_t = np.swapaxes(policy, -1, -2)  # a view: follows every update of policy
    policy_u = policy[:, _U, :]  # [K | k]
    step = policy_u[:, :, _NX]
    reg = mu[:, None, None] * _EYE2
    value = v_final
    for k in range(horizon - 1, -1, -1):
        q = l_aug[:, k] + f_aug_t[:, k] @ (value @ f_aug[:, k])
        q_rows = q[:, _U, :]  # [Q_ux | Q_u | Q_uu]
        h = q_rows[:, :, _U] + reg
        neg_det = h[:, 0, 1] * h[:, 0, 1] - h[:, 0, 0] * h[:, 1, 1]
        # -(Q_uu + mu I)^-1 [Q_ux | Q_u] through the adjugate of the 2x2 matrix
        np.divide((h[:, ::-1, ::-1] * _ADJ_SIGN) @ q_rows[:, :, :_NA], neg_det[:, None, None], out=policy_u)
        lo_k, hi_k = lo[:, k], hi[:, k]
        outside = (step < lo_k) | (step > hi_k)
        if outside.any():
            # Box-DDP: the constrained step, and feedback only through the free controls (the
            # full gain when both are free, -Q_ux,j / H_jj for a lone free j, none when clamped).
            rows = outside.any(axis=1)
            x, free = _box_qp(h, q_rows[:, :, _NX], lo_k, hi_k, step)
            lone = q_rows[:, :, :_NX] * (free / -h.diagonal(axis1=1, axis2=2))[:, :, None]
            keep = ~rows | free.all(axis=1)
            policy_u[:, :, :_NX] = np.where(keep[:, None, None], policy_u[:, :, :_NX], lone)
            step[:] = np.where(rows[:, None], x, step)
        gains[:, k] = policy_u
        q_u[:, k] = q_rows[:, :, _NX:]
        value = policy_t @ (q @ policy)
    h00 = q_u[..., 0, 1] + mu[:, None]
    h11 = q_u[..., 1, 2] + mu[:, None]
    det = h00 * h11 - q_u[..., 0, 2] * q_u[..., 1, 1]
    ok = np.all((h00 > 0.0) & (det > _PD_RTOL * np.abs(h00 * h11)), axis=1) & np.all(np.isfinite(gains), axis=(1, 2, 3))
    ok &= np.all(np.isfinite(value), axis=(1, 2))
    return gains, q_u, ok


class _Solver:
    """The batched iLQR loop for one problem (model, goal, obstacles, bounds) and ``P`` guesses."""

    def __init__(self, model: Any, settings: ILQRSettings, cost: _Cost, low: np.ndarray, high: np.ndarray):
        self.model, self.settings, self.cost = model, settings, cost
        self.low, self.high = low, high
        self.alphas = np.asarray(settings.line_search_steps)
        horizon = settings.horizon
        # Constant blocks of the augmented stage matrices.
        self._l_template = np.zeros((horizon, _NZ, _NZ))
        self._l_template[:, _U, _U] = settings.R

    def rollout(self, x0: np.ndarray, controls: np.ndarray) -> np.ndarray:
        return rollout(self.model, x0, controls, self.settings.dt, self.settings.substeps)

    def linearize(self, states: np.ndarray, controls: np.ndarray):
        """Augmented dynamics and cost matrices of ``P`` trajectories."""
        s = self.settings
        n_prob, horizon = controls.shape[:2]
        _, a, b = self.model.step_jacobians(states[:, :-1], controls, s.dt, s.substeps)
        f_aug = np.zeros((n_prob, horizon, _NA, _NZ))
        f_aug[..., :_NX, :_NX] = a
        f_aug[..., :_NX, _U] = b
        f_aug[..., _NX, _NX] = 1.0
        _, lx, lu, lxx = self.cost.evaluate(states, controls, True)
        l_aug = np.broadcast_to(self._l_template, (n_prob,) + self._l_template.shape).copy()
        l_aug[..., :_NX, :_NX] = lxx[:, :-1]
        l_aug[..., :_NX, _NX] = lx[:, :-1]
        l_aug[..., _NX, :_NX] = lx[:, :-1]
        l_aug[..., _U, _NX] = lu
        l_aug[..., _NX, _U] = lu
        v_final = np.zeros((n_prob, _NA, _NA))
        v_final[:, :_NX, :_NX] = lxx[:, -1]
        v_final[:, :_NX, _NX] = lx[:, -1]
        v_final[:, _NX, :_NX] = lx[:, -1]
        return f_aug, l_aug, v_final

    def forward(self, states: np.ndarray, controls: np.ndarray, gains: np.ndarray):
        """Closed-loop rollouts of ``P`` problems for every step size: ``[P, S, ...]`` states, controls, costs."""
        s = self.settings
        n_prob, horizon = controls.shape[:2]
        n_step = len(self.alphas)
        rows = n_prob * n_step
        ref_x = np.repeat(states, n_step, axis=0)
        feedback = np.repeat(gains[..., :_NX], n_step, axis=0)
        base_u = (controls[:, None] + self.alphas[None, :, None, None] * gains[:, None, :, :, _NA - 1]).reshape(rows, horizon, _NU)
        new_x = np.empty((rows, horizon + 1, _NX))
        new_u = np.empty((rows, horizon, _NU))
        x = ref_x[:, 0].copy()
        new_x[:, 0] = x
        low, high = self.low, self.high
        model, dt, substeps = self.model, s.dt, s.substeps
        for k in range(horizon):
            u = base_u[:, k] + (feedback[:, k] @ (x - ref_x[:, k])[:, :, None])[:, :, 0]
            np.maximum(u, low, out=u)
            np.minimum(u, high, out=u)
            new_u[:, k] = u
            x = model.step(x, u, dt, substeps)
            new_x[:, k + 1] = x
        costs = self.cost.evaluate(new_x, new_u, False)
        shape = (n_prob, n_step)
        return new_x.reshape(shape + new_x.shape[1:]), new_u.reshape(shape + new_u.shape[1:]), costs.reshape(shape)

    def run(self, x0: np.ndarray, guesses: np.ndarray) -> dict[str, Any]:
        """Optimise ``P`` guesses ``[P, T, 2]`` from ``x0 [6]`` independently; returns per-guess arrays."""
        s = self.settings
        n_prob, horizon = guesses.shape[:2]
        controls = np.clip(guesses, self.low, self.high)
        states = self.rollout(x0, controls)
        cost = self.cost.evaluate(states, controls, False)
        status = np.where(np.isfinite(cost) & np.all(np.isfinite(states), axis=(1, 2)), _RUNNING, _NONFINITE)
        mu = np.full(n_prob, s.regularization_init)
        iterations = np.zeros(n_prob, dtype=np.int64)
        gains = np.zeros((n_prob, horizon, _NU, _NA))
        history = [[float(c)] for c in cost]
        tol = s.tolerance
        factor, mu_min, mu_max = s.regularization_factor, s.regularization_min, s.regularization_max
        for _ in range(s.max_iterations):
            if s.prune_guesses and n_prob > 1:
                converged = status == _CONVERGED
                if converged.any():
                    status[(status == _RUNNING) & (cost > cost[converged].min())] = _PRUNED
            active = np.flatnonzero(status == _RUNNING)
            if active.size == 0:
                break
            iterations[active] += 1
            f_aug, l_aug, v_final = self.linearize(states[active], controls[active])
            lo = self.low - controls[active]
            hi = self.high - controls[active]
            # Backward pass, raising mu of the problems whose Q_uu + mu I is not positive definite.
            k_act, qu_act, ok = _backward(f_aug, l_aug, v_final, lo, hi, mu[active])
            while not ok.all():
                bad = np.flatnonzero(~ok)
                mu[active[bad]] = np.maximum(mu[active[bad]] * factor, mu_min)
                over = mu[active[bad]] > mu_max
                status[active[bad[over]]] = _REG_LIMIT
                ok[bad[over]] = True  # given up: its gains are unused
                retry = bad[~over]
                if retry.size == 0:
                    break
                k_re, qu_re, ok_re = _backward(f_aug[retry], l_aug[retry], v_final[retry], lo[retry], hi[retry], mu[active[retry]])
                k_act[retry], qu_act[retry], ok[retry] = k_re, qu_re, ok_re
            keep = status[active] == _RUNNING
            active, k_act, qu_act = active[keep], k_act[keep], qu_act[keep]
            if active.size == 0:
                break
            gains[active] = k_act
            # Predicted decrease for a step alpha: -(alpha dv1 + alpha^2 dv2).
            step = k_act[..., _NA - 1]
            dv1 = np.einsum("ptu,ptu->p", step, qu_act[..., 0])
            dv2 = 0.5 * np.einsum("ptu,ptuv,ptv->p", step, qu_act[..., 1:], step)
            j_old = cost[active]
            scale = np.maximum(np.abs(j_old), _TINY)
            predicted_full = -(dv1 + dv2)
            done = predicted_full <= tol * scale
            status[active[done]] = _CONVERGED
            search = ~done
            if not search.any():
                continue
            active, k_act, j_old, dv1, dv2 = active[search], k_act[search], j_old[search], dv1[search], dv2[search]
            new_x, new_u, new_j = self.forward(states[active], controls[active], k_act)
            alphas = self.alphas[None, :]
            predicted = -(alphas * dv1[:, None] + alphas * alphas * dv2[:, None])
            actual = j_old[:, None] - new_j
            accept = np.isfinite(new_j) & (actual > 0.0) & (actual >= s.armijo * predicted)
            candidate = np.where(accept, new_j, np.inf)
            choice = np.argmin(candidate, axis=1)
            success = accept[np.arange(active.size), choice]
            # Failed line search: more regularisation, or give up.
            fail = active[~success]
            if fail.size:
                mu[fail] = np.maximum(mu[fail] * factor, mu_min)
                status[fail[mu[fail] > mu_max]] = _REG_LIMIT
            win = np.flatnonzero(success)
            if win.size:
                idx = active[win]
                pick = choice[win]
                states[idx] = new_x[win, pick]
                controls[idx] = new_u[win, pick]
                cost[idx] = new_j[win, pick]
                for p, c in zip(idx, cost[idx]):
                    history[p].append(float(c))
                reduced = mu[idx] / factor
                mu[idx] = np.where(reduced < mu_min, 0.0, reduced)
                # Converged when an accepted step gains less than ``tol`` of the cost, whatever its
                # size: the tail of partial steps that would follow gains less still.
                small = (j_old[win] - cost[idx]) <= tol * np.maximum(np.abs(j_old[win]), _TINY)
                status[idx[small]] = _CONVERGED
        status[status == _RUNNING] = _MAX_ITER
        return dict(states=states, controls=controls, gains=gains[..., :_NX], cost=cost, status=status,
                    iterations=iterations, history=history, mu=mu)


def _nan_to_inf(array: np.ndarray) -> np.ndarray:
    return np.where(np.isnan(array), np.inf, array)


def _readonly(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=np.float64)
    array.setflags(write=False)
    return array


def solve(
    model: Any,
    x0: np.ndarray,
    goal: np.ndarray,
    initial_controls: np.ndarray | None = None,
    settings: ILQRSettings | None = None,
    obstacles: np.ndarray | None = None,
    bounds: np.ndarray | tuple[float, float, float, float] | None = None,
) -> ILQRResult:
    """Plan from ``x0`` towards ``goal`` by iLQR from one or several initial guesses; return the best.

    Args:
        model: the dynamics, a :class:`~drone_rad_env.dynamics.PlanarQuadrotor` or any object with
            ``step``, ``step_jacobians``, ``hover_control`` and ``params.control_low/high``.
        x0: current state ``[6]``.
        goal: goal state ``[6]`` (``s_g`` of eq. 14).
        initial_controls: guess ``[T, 2]`` or guesses ``[G, T, 2]`` (clipped to the limits),
            e.g. :func:`warm_start` or :func:`shift_controls` of the previous plan, or
            :func:`hover_guess`; :func:`tracking_guess` when None. All guesses are optimised
            together, each independently (the solve lasts as long as the slowest guess).
        settings: weights and solver parameters; :class:`ILQRSettings` defaults when None.
        obstacles: circular obstacles ``[K, 3]`` as rows ``(cx, cy, r)`` (further columns, such as
            an attenuation coefficient, are ignored), or None.
        bounds: flight area ``(x_min, x_max, y_min, y_max)`` for the wall penalties, or None.

    Returns:
        the :class:`ILQRResult` of the guess with the lowest final cost (the first on ties).
        Non-finite inputs do not raise: a non-finite ``x0`` or ``goal`` gives a flagged hover
        plan, a non-finite guess is replaced by the hover guess (``converged`` is then False).

    Raises:
        ValueError: on malformed shapes, obstacles or bounds.
    """
    settings = ILQRSettings() if settings is None else settings
    if not isinstance(settings, ILQRSettings):
        raise ValueError(f"settings must be an ILQRSettings, got {type(settings).__name__}")
    x0 = _as_vector(x0, "x0")
    goal = _as_vector(goal, "goal")
    if initial_controls is None:
        initial_controls = tracking_guess(model, x0, goal, settings, gain=_cached_hover_gain(model, settings))
    guesses = _as_guesses(initial_controls, settings)
    obstacles = _as_obstacles(obstacles)
    bounds = _as_bounds(bounds)
    low, high = _control_box(model)
    hover = _hover(model)
    n_guess = guesses.shape[0]
    valid_problem = bool(np.all(np.isfinite(x0)) and np.all(np.isfinite(goal)))
    bad_guess = ~np.all(np.isfinite(guesses), axis=(1, 2))
    if bad_guess.any():
        guesses[bad_guess] = hover
    cost_model = _Cost(settings, np.where(np.isfinite(goal), goal, 0.0), hover, obstacles, bounds)
    safe_x0 = np.where(np.isfinite(x0), x0, 0.0)
    # Overflow (an absurd state, a diverging trial step) shows up as a non-finite cost or state,
    # which the solver rejects; a singular Q_uu is detected after the backward pass.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if valid_problem:
            out = _Solver(model, settings, cost_model, low, high).run(x0, guesses)
        else:
            out = _fallback(model, settings, cost_model, safe_x0, n_guess, hover)
        finite = np.isfinite(out["cost"]) & np.all(np.isfinite(out["states"]), axis=(1, 2))
        if not finite.any():
            out = _fallback(model, settings, cost_model, safe_x0, n_guess, hover)
        ranked = np.where(finite, out["cost"], np.inf)
        best = int(np.argmin(ranked)) if finite.any() else 0
        states = np.nan_to_num(out["states"][best], nan=0.0, posinf=np.finfo(np.float64).max, neginf=-np.finfo(np.float64).max)
        metrics = cost_model.plan_metrics(states)
    status_code = int(out["status"][best])
    status = _STATUS_NAMES[status_code]
    if not valid_problem:
        status = "invalid_input"
    elif bad_guess.any() and status_code == _CONVERGED:
        status = "invalid_guess"
    cost = float(out["cost"][best])
    return ILQRResult(
        states=_readonly(states),
        controls=_readonly(out["controls"][best]),
        gains=_readonly(out["gains"][best]),
        cost=cost if not math.isnan(cost) else math.inf,
        iterations=int(out["iterations"][best]),
        converged=status == "converged",
        cost_history=_readonly(_nan_to_inf(np.asarray(out["history"][best]))),
        status=status,
        regularization=float(out["mu"][best]),
        guess_index=best,
        guess_costs=_readonly(_nan_to_inf(out["cost"])),
        max_penetration=metrics[0],
        min_obstacle_clearance=metrics[1],
        collision_free=metrics[2],
    )


def _fallback(model: Any, settings: ILQRSettings, cost_model: _Cost, x0: np.ndarray, n_guess: int, hover: np.ndarray) -> dict[str, Any]:
    """Unoptimised hover plans, for inputs that cannot be optimised."""
    controls = np.tile(hover, (n_guess, settings.horizon, 1))
    states = rollout(model, x0, controls, settings.dt, settings.substeps)
    cost = cost_model.evaluate(states, controls, False)
    return dict(states=states, controls=controls, gains=np.zeros((n_guess, settings.horizon, _NU, _NX)), cost=cost,
                status=np.full(n_guess, _NONFINITE), iterations=np.zeros(n_guess, dtype=np.int64),
                history=[[float(c)] for c in cost], mu=np.zeros(n_guess))
