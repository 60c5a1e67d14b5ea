"""Initial control guesses for :func:`baselines.ilqr.ilqr`, all in one place.

iLQR converges to a local optimum near its guess, and how fast depends on the guess:

- :func:`hover_guess`: the hover control repeated, the plainest cold start (15-20 iterations for
  the paper's take-off, and it may stop in a poorer plan, far from the goal).
- :func:`tracking_guess`: the hover LQR (:func:`hover_lqr_gain`) flown towards the goal, a far
  better cold start (5-6 iterations).
- :func:`steadying_guess`: the hover LQR about the drone's own position, which rights a drone
  far from hover (tilted, spinning) where the tracking guess would flip it; the iLQR expert's
  second chance at a replan that did not converge.
- :func:`warm_start`: in receding-horizon use, the previous plan advanced by the steps flown and
  tracked from the current state by its own gains (1-2 iterations); it stays robust when the
  state has drifted off the plan, unlike the open-loop shifted controls.
- :func:`detour_guess` at the :func:`detour_waypoints`: when an obstacle's safety disc lies
  across the straight way to the goal, the hover LQR flown to a point beside it on either side
  for half the horizon and on to the goal for the rest, which keeps iLQR out of the local minimum
  of pushing straight into the obstacle's penalty.

:func:`replan_guesses` assembles the guesses of one replan. Every guess is a ``[T, 2]`` array
within the control limits; the roll-outs run the compiled RK4 step of
:mod:`drone_rad_env.dynamics`. Non-finite inputs give the hover guess rather than raising.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
import scipy.linalg
from numba import njit

from baselines.ilqr import CostWeights, ILQRSettings, ILQRSolution, QuadrotorDynamics
from drone_rad_env.dynamics import rk4_step

__all__ = [
    "hover_guess",
    "hover_lqr_gain",
    "tracking_guess",
    "steadying_guess",
    "warm_start",
    "detour_waypoints",
    "detour_guess",
    "replan_guesses",
]

_NX, _NU = 6, 2
_DETOUR_CLEARANCE = 0.5  # a detour waypoint lies this far [m] outside the obstacle's safety disc
_MAX_POSITION_ERROR = 3.0  # [m] the roll-outs' position error is shortened to this, so that far goals ask for no flip


def _check(dynamics: Any, settings: Any) -> None:
    if not isinstance(dynamics, QuadrotorDynamics):
        raise ValueError(f"dynamics must be a QuadrotorDynamics, got {type(dynamics).__name__}")
    if not isinstance(settings, ILQRSettings):
        raise ValueError(f"settings must be an ILQRSettings, got {type(settings).__name__}")


def _as_vector(value: Any, name: str, n: int = _NX) -> np.ndarray:
    array = np.array(value, dtype=np.float64)
    if array.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {array.shape}")
    return array


def hover_guess(dynamics: QuadrotorDynamics, settings: ILQRSettings) -> np.ndarray:
    """The hover control repeated over the horizon, ``[T, 2]``."""
    _check(dynamics, settings)
    out = np.empty((settings.horizon, _NU))
    _hover_into(dynamics.hover_control, out)
    return out


def _riccati_gain(dynamics: QuadrotorDynamics, weights: CostWeights) -> np.ndarray:
    """Infinite-horizon discrete LQR gain ``[2, 6]`` at hover, zeros if there is no stabilising solution."""
    a, b = dynamics.jacobians(np.zeros(_NX), dynamics.hover_control)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        try:
            p = scipy.linalg.solve_discrete_are(a, b, weights.Q, weights.R)
            gain = -np.linalg.solve(weights.R + b.T @ p @ b, b.T @ p @ a)
        except (np.linalg.LinAlgError, ValueError):
            return np.zeros((_NU, _NX))
    return gain if np.all(np.isfinite(gain)) else np.zeros((_NU, _NX))


_HOVER_GAINS: dict[tuple[bytes, bytes, QuadrotorDynamics], np.ndarray] = {}
"""The hover gains by value of the weights and the dynamics (each expert builds its own settings,
so a cache by identity would solve the Riccati equation again for every expert made)."""
_HOVER_GAINS_KEPT = 64
_HOVER_GAINS_LOCK = threading.Lock()  # experts in several threads share the cache


def hover_lqr_gain(dynamics: QuadrotorDynamics, settings: ILQRSettings) -> np.ndarray:
    """Infinite-horizon discrete LQR gain ``K [2, 6]`` of the hover (weights ``Q``, ``R``); read-only.

    ``u = hover + K (s - s_hover)`` stabilises the hover at any position: the dynamics do not
    depend on where the drone is, so neither does the gain. It comes from scipy's
    ``solve_discrete_are`` on the RK4 Jacobians at hover, once per settings and dynamics (cached:
    a Riccati solve per replan would add up). Zeros when there is no stabilising solution.
    """
    _check(dynamics, settings)
    weights = settings.weights
    key = (np.ascontiguousarray(weights.Q).tobytes(), np.ascontiguousarray(weights.R).tobytes(), dynamics)
    with _HOVER_GAINS_LOCK:
        gain = _HOVER_GAINS.get(key)
    if gain is None:
        gain = _riccati_gain(dynamics, weights)
        gain.setflags(write=False)
        with _HOVER_GAINS_LOCK:
            if len(_HOVER_GAINS) >= _HOVER_GAINS_KEPT:  # the oldest goes (a sweep over many weights stays bounded)
                del _HOVER_GAINS[next(iter(_HOVER_GAINS))]
            gain = _HOVER_GAINS.setdefault(key, gain)
    return gain


@njit(cache=True)
def _track(x0, ref_states, ref_controls, gains, max_position_error, low, high, dt, substeps, p, controls, final):
    """Fly ``u_k = clip(ref_u_k + K_k (s_k - ref_s_k))`` from ``x0`` for ``len(controls)`` steps.

    The position part of ``s_k - ref_s_k`` is shortened to at most ``max_position_error``. A
    reference shorter than the flight holds its last row (one row: a fixed goal). Writes the
    controls ``[n, 2]`` and the state reached ``[6]``; returns whether both are finite.
    """
    state = x0.copy()
    error = np.empty(6)
    last = ref_states.shape[0] - 1
    for k in range(controls.shape[0]):
        r = min(k, last)
        for i in range(6):
            error[i] = state[i] - ref_states[r, i]
        distance = math.hypot(error[0], error[1])
        if distance > max_position_error:
            error[0] *= max_position_error / distance
            error[1] *= max_position_error / distance
        for i in range(2):
            u = ref_controls[r, i]
            for j in range(6):
                u += gains[r, i, j] * error[j]
            controls[k, i] = low[i] if u < low[i] else (high[i] if u > high[i] else u)
        rk4_step(state, controls[k, 0], controls[k, 1], dt, substeps, p, state)
    final[:] = state
    for value in controls.flat:
        if not math.isfinite(value):
            return False
    for value in state:
        if not math.isfinite(value):
            return False
    return True


@njit(cache=True)
def _finite(values):
    """Whether every entry of a vector is finite."""
    for value in values:
        if not math.isfinite(value):
            return False
    return True


@njit(cache=True)
def _hover_into(hover, out):
    """The hover guess into ``out [T, 2]``: what a guess falls back to on non-finite inputs or roll-outs."""
    for k in range(out.shape[0]):
        out[k, 0], out[k, 1] = hover[0], hover[1]


@njit(cache=True)
def _to_goal(x0, goal, steps_from, steps_to, hover, gain, max_position_error, low, high, dt, substeps, p, out, final):
    """:func:`_track` of the hover LQR about ``goal [6]`` from ``x0`` into rows ``steps_from:steps_to`` of ``out``."""
    ref_states, ref_controls, gains = np.empty((1, _NX)), np.empty((1, _NU)), np.empty((1, _NU, _NX))
    ref_states[0] = goal
    ref_controls[0] = hover
    gains[0] = gain
    return _track(x0, ref_states, ref_controls, gains, max_position_error, low, high, dt, substeps, p,
                  out[steps_from:steps_to], final)


@njit(cache=True)
def _tracking_into(x0, goal, hover, gain, max_position_error, low, high, dt, substeps, p, out):
    """:func:`tracking_guess` into ``out [T, 2]``."""
    final = np.empty(_NX)
    if not (_finite(x0) and _finite(goal)) or not _to_goal(x0, goal, 0, out.shape[0], hover, gain, max_position_error,
                                                          low, high, dt, substeps, p, out, final):
        _hover_into(hover, out)


@njit(cache=True)
def _warm_into(x0, states, controls, plan_gains, steps, hover, gain, max_position_error, low, high, dt, substeps, p, out):
    """:func:`warm_start` from the previous plan's ``states [T+1, 6]``, ``controls`` and ``plan_gains`` into ``out [T, 2]``."""
    if not _finite(x0):
        _hover_into(hover, out)
        return
    horizon = out.shape[0]
    keep = max(horizon - steps, 0)
    ref_states, ref_controls, gains = np.empty((horizon, _NX)), np.empty((horizon, _NU)), np.empty((horizon, _NU, _NX))
    for k in range(horizon):
        if k < keep:
            ref_states[k], ref_controls[k], gains[k] = states[steps + k], controls[steps + k], plan_gains[steps + k]
        else:  # past the previous horizon: hold its final position, at rest
            ref_states[k, :2] = states[states.shape[0] - 1, :2]
            ref_states[k, 2:] = 0.0
            ref_controls[k] = hover
            gains[k] = gain
    final = np.empty(_NX)
    if not _track(x0, ref_states, ref_controls, gains, max_position_error, low, high, dt, substeps, p, out, final):
        _hover_into(hover, out)


@njit(cache=True)
def _detour_into(x0, waypoint, goal, hover, gain, max_position_error, low, high, dt, substeps, p, out):
    """:func:`detour_guess` via ``waypoint [2]`` into ``out [T, 2]``."""
    at = np.zeros(_NX)  # at rest there
    at[0], at[1] = waypoint[0], waypoint[1]
    if not (_finite(x0) and _finite(goal) and _finite(at)):
        _hover_into(hover, out)
        return
    half = out.shape[0] // 2
    middle = x0.copy()
    if half and not _to_goal(x0, at, 0, half, hover, gain, max_position_error, low, high, dt, substeps, p, out, middle):
        _hover_into(hover, out)
        return
    final = np.empty(_NX)
    if not _to_goal(middle, goal, half, out.shape[0], hover, gain, max_position_error, low, high, dt, substeps, p, out,
                    final):
        _hover_into(hover, out)


@njit(cache=True)
def _replan_guesses_into(x0, goal, warm, states, controls, plan_gains, steps, obstacles, obstacle_margin, detours,
                         hover, gain, max_position_error, low, high, dt, substeps, p, out):
    """:func:`replan_guesses` into ``out [4, T, 2]``; returns how many guesses it wrote."""
    _tracking_into(x0, goal, hover, gain, max_position_error, low, high, dt, substeps, p, out[0])
    n = 1
    if warm:
        _warm_into(x0, states, controls, plan_gains, steps, hover, gain, max_position_error, low, high, dt, substeps, p,
                   out[1])
        n = 2
    if detours:
        points = np.empty((2, 2))
        if _beside_first_blocking(x0[:2], goal[:2], obstacles, obstacle_margin, _DETOUR_CLEARANCE, points):
            for w in range(2):
                _detour_into(x0, points[w], goal, hover, gain, max_position_error, low, high, dt, substeps, p, out[n])
                n += 1
    return n


def _flight(dynamics: QuadrotorDynamics, settings: ILQRSettings) -> tuple:
    """The hover control and its LQR gain, which every guess's roll-out takes."""
    return (dynamics.hover_control, hover_lqr_gain(dynamics, settings))


def _model(dynamics: QuadrotorDynamics) -> tuple:
    """The dynamics as the roll-outs take them: control limits, step, substeps, parameters."""
    return (dynamics.control_low, dynamics.control_high, dynamics.dt, dynamics.substeps, dynamics._p)


def tracking_guess(dynamics: QuadrotorDynamics, settings: ILQRSettings, x0: np.ndarray, goal: np.ndarray,
                   max_position_error: float = _MAX_POSITION_ERROR) -> np.ndarray:
    """A cold-start guess ``[T, 2]``: the controls of the hover LQR about ``goal [6]`` flown from ``x0 [6]``.

    The law ``u = clip(hover + K (s - goal))`` with :func:`hover_lqr_gain`, the position error
    shortened to ``max_position_error`` [m] so that far goals do not ask for a flip. Much closer to
    the optimum than :func:`hover_guess` when the drone is moving or the goal is far, so iLQR
    needs fewer iterations from it. Non-finite inputs or roll-outs give the hover guess.
    """
    _check(dynamics, settings)
    x0, goal = _as_vector(x0, "x0"), _as_vector(goal, "goal")
    out = np.empty((settings.horizon, _NU))
    _tracking_into(x0, goal, *_flight(dynamics, settings), float(max_position_error), *_model(dynamics), out)
    return out


def steadying_guess(dynamics: QuadrotorDynamics, settings: ILQRSettings, x0: np.ndarray) -> np.ndarray:
    """A cold-start guess ``[T, 2]`` for a drone far from hover: the hover LQR about ``x0``'s own
    position, at rest and level, flown from ``x0 [6]``, so that it rights the drone where it is.

    From a tilted, spinning state the :func:`tracking_guess` toward a goal metres away asks for
    the attitude error and the position error at once; the LQR's roll-out saturates and flips
    the drone, and iLQR stops at its iteration cap in a plan that tumbles out of the arena.
    Righting the drone first is the local optimum's neighbourhood iLQR needs there.
    """
    x0 = _as_vector(x0, "x0")
    here = np.zeros(_NX)
    here[:2] = x0[:2]
    return tracking_guess(dynamics, settings, x0, here)


def warm_start(dynamics: QuadrotorDynamics, settings: ILQRSettings, x0: np.ndarray, previous: ILQRSolution,
               steps_flown: int, max_position_error: float = _MAX_POSITION_ERROR) -> np.ndarray:
    """A warm-start guess ``[T, 2]``: the previous plan, advanced by ``steps_flown``, tracked from ``x0 [6]`` by its gains.

    Stage ``k`` applies ``clip(controls[k+n] + gains[k+n] (s - states[k+n]))`` of ``previous``
    (``n = steps_flown``); past the previous horizon the hover LQR holds the plan's final position.
    Unlike the open-loop shifted controls, a state that drifted off the plan is steered back
    instead of diverging, which keeps the iteration count low. Non-finite inputs give the hover
    guess.

    Raises:
        ValueError: if ``previous`` is not an :class:`~baselines.ilqr.ILQRSolution` over
            ``settings.horizon`` steps, or ``steps_flown`` is negative.
    """
    _check(dynamics, settings)
    x0 = _as_vector(x0, "x0")
    _check_previous(previous, steps_flown, settings.horizon)
    out = np.empty((settings.horizon, _NU))
    _warm_into(x0, *_plan(previous), int(steps_flown), *_flight(dynamics, settings), float(max_position_error),
               *_model(dynamics), out)
    return out


def _check_previous(previous: Any, steps_flown: Any, horizon: int) -> None:
    if not isinstance(previous, ILQRSolution):
        raise ValueError(f"previous must be an ILQRSolution, got {type(previous).__name__}")
    if isinstance(steps_flown, (bool, np.bool_)) or not isinstance(steps_flown, (int, np.integer)) or steps_flown < 0:
        raise ValueError(f"steps_flown must be an integer >= 0, got {steps_flown!r}")
    if previous.controls.shape[0] != horizon:
        raise ValueError(f"previous plan has {previous.controls.shape[0]} steps, settings.horizon is {horizon}")


def _plan(previous: ILQRSolution) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The previous plan's states, controls and gains as writable arrays (the compiled guesses
    take one signature; the solution's own arrays are read-only)."""
    return np.array(previous.states), np.array(previous.controls), np.array(previous.gains)


def detour_waypoints(position: np.ndarray, goal: np.ndarray, obstacles: np.ndarray | None,
                     obstacle_margin: float) -> np.ndarray:
    """Points ``[n, 2]`` beside the first obstacle whose safety disc crosses the segment ``position -> goal``.

    For that obstacle (the nearest along the way), the two points ``centre +- (r + margin + 0.5) n``
    with ``n`` the unit normal of the way, one on either side; ``n = 0`` points when no safety
    disc (radius plus ``obstacle_margin``) crosses the way, the goal is at the position, or an
    input is not finite.

    Args:
        position: current position ``[2]``.
        goal: goal position ``[2]``.
        obstacles: ``[K, 3]`` rows ``(cx, cy, r)`` (further columns ignored), or None.
        obstacle_margin: safety distance added to every radius [m].
    """
    position, goal = _as_vector(position, "position", 2), _as_vector(goal, "goal", 2)
    table = _obstacle_table(obstacles)
    if isinstance(obstacle_margin, (bool, np.bool_)) or not isinstance(obstacle_margin, (int, float, np.integer, np.floating)):
        raise ValueError(f"obstacle_margin must be a number [m], got {obstacle_margin!r}")
    points = np.empty((2, 2))
    found = _beside_first_blocking(position, goal, table, float(obstacle_margin), _DETOUR_CLEARANCE, points)
    return points if found else np.zeros((0, 2))


def _obstacle_table(obstacles: Any) -> np.ndarray:
    """Obstacles ``[K, 3]`` rows ``(cx, cy, r)`` as a contiguous float64 table (``[0, 3]`` for None or empty)."""
    if obstacles is None or np.size(obstacles) == 0:
        return np.zeros((0, 3))
    obstacles = np.asarray(obstacles, dtype=np.float64)
    if obstacles.ndim != 2 or obstacles.shape[1] < 3:
        raise ValueError(f"obstacles must have shape [K, 3] as rows (cx, cy, r), got {obstacles.shape}")
    return np.ascontiguousarray(obstacles[:, :3])


@njit(cache=True)
def _beside_first_blocking(position, goal, obstacles, obstacle_margin, clearance, points):
    """:func:`detour_waypoints`' arithmetic (compiled: as array operations it cost a replan more
    than the roll-outs of its guesses): writes the two points beside the nearest obstacle along
    the way whose safety disc crosses it, and returns whether there is one."""
    wx, wy = goal[0] - position[0], goal[1] - position[1]
    length = math.sqrt(wx * wx + wy * wy)
    if not (math.isfinite(length) and length >= 1e-6):
        return False
    for k in range(obstacles.shape[0]):
        for j in range(3):
            if not math.isfinite(obstacles[k, j]):
                return False
    dx, dy = wx / length, wy / length
    nx, ny = -dy, dx
    first, nearest = -1, math.inf
    for k in range(obstacles.shape[0]):
        ox, oy = obstacles[k, 0] - position[0], obstacles[k, 1] - position[1]
        along = ox * dx + oy * dy
        across = abs(ox * nx + oy * ny)
        if along > 0 and along < length and across < obstacles[k, 2] + obstacle_margin and along < nearest:
            first, nearest = k, along
    if first < 0:
        return False
    reach = obstacles[first, 2] + obstacle_margin + clearance
    for row, side in enumerate((1.0, -1.0)):
        points[row, 0] = obstacles[first, 0] + side * reach * nx
        points[row, 1] = obstacles[first, 1] + side * reach * ny
    return True


def detour_guess(dynamics: QuadrotorDynamics, settings: ILQRSettings, x0: np.ndarray, waypoint: np.ndarray,
                 goal: np.ndarray, max_position_error: float = _MAX_POSITION_ERROR) -> np.ndarray:
    """Controls ``[T, 2]``: the hover LQR flown from ``x0 [6]`` to ``waypoint [2]`` for half the horizon, then to ``goal [6]``.

    Non-finite inputs or roll-outs give the hover guess.
    """
    _check(dynamics, settings)
    x0, goal = _as_vector(x0, "x0"), _as_vector(goal, "goal")
    out = np.empty((settings.horizon, _NU))
    _detour_into(x0, _as_vector(waypoint, "waypoint", 2), goal, *_flight(dynamics, settings), float(max_position_error),
                 *_model(dynamics), out)
    return out


def replan_guesses(dynamics: QuadrotorDynamics, settings: ILQRSettings, x0: np.ndarray, goal: np.ndarray,
                   previous: ILQRSolution | None = None, steps_flown: int = 0, obstacles: np.ndarray | None = None,
                   detours: bool = True) -> np.ndarray:
    """The guesses ``[G, T, 2]`` of one replan from ``x0 [6]`` towards ``goal [6]``, in this order:

    the :func:`tracking_guess`; the :func:`warm_start` from ``previous`` advanced by
    ``steps_flown`` plan steps (when a previous plan is given); and, when ``detours`` is set, the
    :func:`detour_guess` at each of the :func:`detour_waypoints` beside the first obstacle of
    ``obstacles [K, 3]`` across the way to the goal.
    """
    _check(dynamics, settings)
    x0, goal = _as_vector(x0, "x0"), _as_vector(goal, "goal")
    horizon = settings.horizon
    if previous is None:
        plan = (np.zeros((1, _NX)), np.zeros((1, _NU)), np.zeros((1, _NU, _NX)))
        steps = 0
    else:
        _check_previous(previous, steps_flown, horizon)
        plan, steps = _plan(previous), int(steps_flown)
    table = _obstacle_table(obstacles) if detours else np.zeros((0, 3))
    out = np.empty((4, horizon, _NU))
    n = _replan_guesses_into(x0, goal, previous is not None, *plan, steps, table, float(settings.obstacle_margin),
                             bool(detours), *_flight(dynamics, settings), _MAX_POSITION_ERROR, *_model(dynamics), out)
    return out[:n]
