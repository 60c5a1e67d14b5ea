"""The paper's PD controller (eqs. 11-13), made consistent with the moment sign of eq. 4.

Eq. 13 turns the horizontal position error into a commanded roll angle ``theta_c``, eq. 11
sets the thrust from the vertical error, and eq. 12 drives ``theta`` to ``theta_c``. With the
dynamics of eq. 4, ``J thetadd = -M``, eq. 12 as printed (``M = k (theta_c - theta) + ...``)
pushes ``theta`` *away* from ``theta_c``; the law here is its negative,
``M = -J (k_p,theta (theta_c - theta) + k_v,theta (thetadot_c - thetadot))``, which gives the
closed loop ``thetadd = k_p (theta_c - theta) - k_v thetadot``. The gains are written per unit
inertia, so the attitude loop's natural frequency is ``sqrt(k_p,theta)`` whatever ``J`` is.

Two practical additions, both inactive near the goal: the thrust of eq. 11 is divided by
``cos(theta)`` (tilt compensation, so that a banked drone keeps its height), and the commanded
tilt and vertical acceleration are saturated, so that a far goal gives a bounded, flyable
command instead of a flip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from drone_rad_env.dynamics import GRAVITY, INERTIA, MASS, MAX_MOMENT, QuadrotorParams, action_thrust_span
from drone_rad_env.validation import number_fields

__all__ = ["PDGains", "attitude_control", "attitude_loop", "pd_control", "position_loop"]

_KP_THETA, _KV_THETA, _MAX_TILT, _MAX_CLIMB, _MAX_SINK = range(5)


@dataclass(frozen=True)
class PDGains:
    """Gains of eqs. 11-13 and the saturations that keep far goals flyable.

    The position loops are critically damped at 1.2 rad/s (``k_p = 1.44 /s^2``,
    ``k_v = 2.4 /s``), the attitude loop at 6 rad/s with damping 0.8, five times faster, as a
    cascade needs; the loop is stable under a zero-order hold of up to 0.216 s (:meth:`hold_radius`), the
    environment's 0.1 s among them.

    Args:
        kp_x, kv_x: horizontal position and velocity gains of eq. 13 [1/s^2, 1/s].
        kp_y, kv_y: vertical gains of eq. 11 (``k_p,z``, ``k_v,z`` in the paper).
        kp_theta, kv_theta: attitude gains of eq. 12 per unit inertia [1/s^2, 1/s].
        max_tilt: bound on the commanded roll ``|theta_c|`` [rad].
        max_climb_accel, max_sink_accel: bounds on the commanded vertical acceleration [m/s^2].
        max_speed: the position error is clipped to ``max_speed * kv / kp`` so that the commanded
            approach speed stays near ``max_speed`` [m/s].
    """

    kp_x: float = 1.44
    kv_x: float = 2.4
    kp_y: float = 1.44
    kv_y: float = 2.4
    kp_theta: float = 36.0
    kv_theta: float = 9.6
    max_tilt: float = 0.5
    max_climb_accel: float = 6.0
    max_sink_accel: float = 4.0
    max_speed: float = 3.0

    def __post_init__(self) -> None:
        number_fields(self)
        if self.max_tilt >= 0.5 * math.pi:
            raise ValueError(f"PDGains.max_tilt must be below pi/2 rad (a roll of pi/2 holds no weight up), got {self.max_tilt}")

    def hold_radius(self, period: float) -> float:
        """The spectral radius of the PD law's closed loop about hover under a zero-order hold of
        ``period`` [s]: below 1 the drone settles, from 1 it diverges.

        The loop linearised about hover, in ``(x, xdot, g theta, g thetadot, y, ydot)`` (the
        gravity cancels: the roll command is ``-a_x / g`` and the roll accelerates the drone by
        ``-g theta``), is a chain of integrators driven by the held commands ``g thetadd`` and
        ``ydd``; its exact discretisation over the period is the finite exponential series of
        the nilpotent augmented matrix, closed by the law's gains (saturations aside).
        """
        t = float(period)
        # continuous: z' = A z + B w, z = (x, xdot, phi, phidot, y, ydot), phi = g theta, w = (phidd, ydd)
        augmented = np.zeros((8, 8))
        augmented[0, 1], augmented[1, 2], augmented[2, 3], augmented[4, 5] = 1.0, -1.0, 1.0, 1.0
        augmented[3, 6], augmented[5, 7] = 1.0, 1.0
        step, term = np.eye(8), np.eye(8)
        for k in range(1, 8):  # (the matrix is nilpotent: the series ends)
            term = term @ augmented * (t / k)
            step = step + term
        transition, hold = step[:6, :6], step[:6, 6:]
        # the law: phi_c = -a_x = kp_x x + kv_x xdot (goal at 0), phidd = kp_theta (phi_c - phi) - kv_theta phidot,
        # ydd = -kp_y y - kv_y ydot
        gains = np.array([
            [self.kp_theta * self.kp_x, self.kp_theta * self.kv_x, -self.kp_theta, -self.kv_theta, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, -self.kp_y, -self.kv_y],
        ])
        return float(np.abs(np.linalg.eigvals(transition + hold @ gains)).max())

    def longest_stable_hold(self) -> float:
        """The longest zero-order hold [s] (to a millisecond) under which :meth:`hold_radius` stays
        below 1, found by bisection: it takes the stable holds to be one interval from 0, as they
        are for gains whose attitude loop is the faster (the default's up to 0.216 s)."""
        low, high = 0.0, 1.0
        while self.hold_radius(high) < 1.0 and high < 1e3:
            low, high = high, 2.0 * high
        while high - low > 1e-3:
            middle = 0.5 * (low + high)
            low, high = (middle, high) if self.hold_radius(middle) < 1.0 else (low, middle)
        return low

    def attitude_array(self) -> np.ndarray:
        """``[kp_theta, kv_theta, max_tilt, max_climb_accel, max_sink_accel]``, the form :func:`attitude_control` takes."""
        return np.array([self.kp_theta, self.kv_theta, self.max_tilt, self.max_climb_accel, self.max_sink_accel])


def position_loop(state: np.ndarray, goal: np.ndarray, gains: PDGains = PDGains()) -> np.ndarray:
    """The commanded acceleration ``[..., 2]`` of eqs. 11 and 13 toward a set point ``goal`` ``[..., 2]``.

    The desired trajectory is the set point itself (``xdot_des = xdd_des = 0``), as in
    Algorithm 1 where each new estimate becomes the next set point: ``a = k_p e - k_v v``, with
    the position error ``e`` clipped so that the approach speed stays near ``max_speed``.
    """
    state = np.asarray(state, dtype=np.float64)
    error = np.asarray(goal, dtype=np.float64) - state[..., 0:2]
    limit_x = gains.max_speed * gains.kv_x / gains.kp_x
    limit_y = gains.max_speed * gains.kv_y / gains.kp_y
    accel = np.empty(error.shape)
    accel[..., 0] = gains.kp_x * np.clip(error[..., 0], -limit_x, limit_x) - gains.kv_x * state[..., 3]
    accel[..., 1] = gains.kp_y * np.clip(error[..., 1], -limit_y, limit_y) - gains.kv_y * state[..., 4]
    return accel


@njit(cache=True, inline="always")
def attitude_control(state, accel_x, accel_y, p, gains):
    """Thrust and moment ``(F, M)`` that realise the planar acceleration ``(accel_x, accel_y)`` in ``state`` ``[6]``.

    ``p`` is :meth:`QuadrotorParams.as_array`, ``gains`` :meth:`PDGains.attitude_array`; the
    compiled form of :func:`attitude_loop`, for loops that fly the drone forward in time.
    """
    tilt = gains[_MAX_TILT]
    theta_c = min(max(-accel_x / p[GRAVITY], -tilt), tilt)
    accel_y = min(max(accel_y, -gains[_MAX_SINK]), gains[_MAX_CLIMB])
    cos_theta = max(math.cos(state[2]), 0.5)
    thrust = p[MASS] * (p[GRAVITY] + accel_y) / cos_theta
    moment = -p[INERTIA] * (gains[_KP_THETA] * (theta_c - state[2]) - gains[_KV_THETA] * state[5])
    hover, span = p[MASS] * p[GRAVITY], action_thrust_span(p)  # (the control limits: the action's range)
    thrust = min(max(thrust, hover - span), hover + span)
    moment = min(max(moment, -p[MAX_MOMENT]), p[MAX_MOMENT])
    return thrust, moment


@njit(cache=True)
def _attitude_batch(states, accels, p, gains, out):
    for i in range(states.shape[0]):
        out[i, 0], out[i, 1] = attitude_control(states[i], accels[i, 0], accels[i, 1], p, gains)


def attitude_loop(state: np.ndarray, accel: np.ndarray, params: QuadrotorParams, gains: PDGains = PDGains()) -> np.ndarray:
    """Thrust and moment ``[..., 2]`` that realise a commanded planar acceleration ``[..., 2]``.

    Eq. 13 turns the horizontal acceleration into the roll command ``theta_c = -a_x / g``,
    eq. 11 the vertical one into thrust (divided by ``cos(theta)``), and eq. 12, with the
    sign eq. 4 needs, drives ``theta`` to ``theta_c`` (``thetadot_c = 0``); the result is
    clipped to the control limits.
    """
    state = np.asarray(state, dtype=np.float64)
    accel = np.asarray(accel, dtype=np.float64)
    shape = np.broadcast_shapes(state.shape[:-1], accel.shape[:-1])
    states = np.ascontiguousarray(np.broadcast_to(state, shape + (6,)).reshape(-1, 6))
    accels = np.ascontiguousarray(np.broadcast_to(accel, shape + (2,)).reshape(-1, 2))
    out = np.empty((len(states), 2))
    _attitude_batch(states, accels, params.as_array(), gains.attitude_array(), out)
    return out.reshape(shape + (2,))


def pd_control(state: np.ndarray, goal: np.ndarray, params: QuadrotorParams, gains: PDGains = PDGains()) -> np.ndarray:
    """Thrust and moment ``[..., 2]`` of eqs. 11-13 that drive ``state`` ``[..., 6]`` to rest at ``goal`` ``[..., 2]``."""
    return attitude_loop(state, position_loop(state, goal, gains), params, gains)
