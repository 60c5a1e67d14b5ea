"""Planar quadrotor dynamics (paper eqs. 2-4), RK4 integration and analytic Jacobians.

The state is ``s = [x, y, theta, xdot, ydot, thetadot]`` and the control ``u = [F, M]``::

    m xdd     = -F sin(theta)          (eq. 2)
    m ydd     =  F cos(theta) - m g    (eq. 3)
    J thetadd = -M                     (eq. 4)

``x`` is horizontal, ``y`` is altitude (``y = 0`` is the ground), ``theta`` is the roll angle,
positive counter-clockwise, so a positive angle tilts the thrust towards negative ``x``.

Every function is batched over leading axes: a state of shape ``[..., 6]`` with a control of
shape ``[..., 2]`` gives results of shape ``[..., 6]`` (derivatives, next states),
``[..., 6, 6]`` and ``[..., 6, 2]`` (Jacobians). This is the only implementation of the
dynamics in the project: the environments, the experts and the agent all use it.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

__all__ = ["QuadrotorParams", "PlanarQuadrotor", "STATE_DIM", "CONTROL_DIM"]

STATE_DIM = 6
CONTROL_DIM = 2


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the planar quadrotor, SI units.

    The defaults describe a small 0.5 kg quadrotor (a 250-size frame) with a thrust-to-weight
    ratio of 2 and a peak roll acceleration of 20 rad/s^2.

    Args:
        mass: total mass ``m`` [kg].
        inertia: moment of inertia ``J`` about the axis normal to the plane [kg m^2].
        gravity: gravitational acceleration ``g`` [m/s^2].
        max_thrust: largest collective thrust ``F`` [N]; the smallest is 0.
        max_moment: largest absolute moment ``|M|`` [N m].
    """

    mass: float = 0.5
    inertia: float = 2.5e-3
    gravity: float = 9.81
    max_thrust: float = 9.81
    max_moment: float = 0.05

    def __post_init__(self) -> None:
        for name in ("mass", "inertia", "gravity", "max_thrust", "max_moment"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"QuadrotorParams.{name} must be a finite positive number, got {value!r}")
        if self.max_thrust <= self.hover_thrust:
            raise ValueError(
                f"QuadrotorParams.max_thrust ({self.max_thrust} N) must exceed the hover thrust "
                f"m g = {self.hover_thrust:.4g} N, or the quadrotor cannot climb"
            )

    @property
    def hover_thrust(self) -> float:
        """Thrust that balances gravity, ``m g`` [N]."""
        return self.mass * self.gravity

    @property
    def control_low(self) -> np.ndarray:
        """Lower control limits ``[F_min, M_min]``."""
        return np.array([0.0, -self.max_moment])

    @property
    def control_high(self) -> np.ndarray:
        """Upper control limits ``[F_max, M_max]``."""
        return np.array([self.max_thrust, self.max_moment])


class PlanarQuadrotor:
    """The planar quadrotor of eqs. 2-4: derivative, RK4 step and their Jacobians.

    Args:
        params: physical parameters; the defaults of :class:`QuadrotorParams` when omitted.

    Example:
        >>> import numpy as np
        >>> from drone_rad_env import PlanarQuadrotor
        >>> quad = PlanarQuadrotor()
        >>> hover = quad.hover_control
        >>> quad.step(np.zeros(6), hover, dt=0.1)
        array([0., 0., 0., 0., 0., 0.])
    """

    def __init__(self, params: QuadrotorParams | None = None):
        self.params = QuadrotorParams() if params is None else params
        if not isinstance(self.params, QuadrotorParams):
            raise ValueError(f"params must be a QuadrotorParams, got {type(self.params).__name__}")
        p = self.params
        self._inv_mass, self._neg_inv_inertia = 1.0 / p.mass, -1.0 / p.inertia
        # eqs. 2-3 as (F (sin, cos) - (0, m g)) * (-1/m, 1/m), on rows (sin theta, cos theta)
        self._weight_column = np.array([0.0, p.hover_thrust])
        self._accel_scale = np.array([-self._inv_mass, self._inv_mass])
        self._workspaces: dict[tuple, _RK4Workspace] = {}
        self._columns: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_workspaces": {}}  # scratch buffers are not state

    def __repr__(self) -> str:
        return f"PlanarQuadrotor({self.params!r})"

    @property
    def hover_control(self) -> np.ndarray:
        """The control ``[m g, 0]`` that holds a level quadrotor still."""
        return np.array([self.params.hover_thrust, 0.0])

    def clip_control(self, control: np.ndarray) -> np.ndarray:
        """Clip a control ``[..., 2]`` to the thrust and moment limits."""
        return np.clip(control, self.params.control_low, self.params.control_high)

    def derivative(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        """Time derivative ``ds/dt = f(s, u)`` of eqs. 2-4, shape ``[..., 6]``."""
        state = np.asarray(state, dtype=np.float64)
        control = np.asarray(control, dtype=np.float64)
        batch = state.shape[:-1] if state.shape[:-1] == control.shape[:-1] else _batch_shape(state, control)
        return self._derivative(state, control, self._trig(state, batch), batch)

    @staticmethod
    def _trig(state: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
        """``[sin theta, cos theta]`` ``[2, *batch]`` of states ``[..., 6]``."""
        trig = np.empty((2,) + batch)
        np.sin(state[..., 2], out=trig[0, ...])
        np.cos(state[..., 2], out=trig[1, ...])
        return trig

    def _derivative(self, state: np.ndarray, control: np.ndarray, trig: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
        out = np.empty(batch + (STATE_DIM,))
        out[..., 0:3] = state[..., 3:6]
        acceleration = self._translational_acceleration(trig, control[..., 0], out=np.empty((2,) + batch))
        out[..., 3] = acceleration[0]
        out[..., 4] = acceleration[1]
        self._angular_acceleration(control[..., 1], out=out[..., 5])
        return out

    def _translational_acceleration(self, trig: np.ndarray, thrust: np.ndarray, out: np.ndarray, constants=None) -> np.ndarray:
        """Eqs. 2-3, ``(xdd, ydd) = (-F sin theta, F cos theta - m g) / m``, written into ``out``.

        ``trig`` ``[2, ...]`` holds the rows ``sin theta`` and ``cos theta`` (of any number of
        angles, e.g. the RK4 stages), ``thrust`` is ``F`` broadcastable to one row; ``out``
        ``[2, ...]`` gets the rows ``xdd`` and ``ydd``. ``F cos - m g`` is formed before scaling
        by ``1/m`` so that it is exactly zero at hover thrust and ``theta = 0``. ``constants``
        are ``(0, m g)`` and ``(-1/m, 1/m)`` already shaped as columns of ``out``.
        """
        if constants is None:
            constants = self._accel_columns(out.ndim)
        np.multiply(trig, thrust, out=out)
        out -= constants[0]
        out *= constants[1]
        return out

    def _accel_columns(self, ndim: int) -> tuple[np.ndarray, np.ndarray]:
        """``(0, m g)`` and ``(-1/m, 1/m)`` shaped ``[2, 1, ...]`` for ``ndim``-dimensional results."""
        constants = self._columns.get(ndim)
        if constants is None:
            column = (2,) + (1,) * (ndim - 1)
            constants = self._columns[ndim] = (self._weight_column.reshape(column), self._accel_scale.reshape(column))
        return constants

    def _angular_acceleration(self, moment: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Eq. 4, ``thetadd = -M / J``, written into ``out`` (broadcast to its shape)."""
        return np.multiply(moment, self._neg_inv_inertia, out=out)

    def jacobians(self, state: np.ndarray, control: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time Jacobians ``A = df/ds`` ``[..., 6, 6]`` and ``B = df/du`` ``[..., 6, 2]``."""
        state = np.asarray(state, dtype=np.float64)
        control = np.asarray(control, dtype=np.float64)
        batch = _batch_shape(state, control)
        return self._jacobians(control, self._trig(state, batch), batch)

    def _jacobians(self, control: np.ndarray, trig: np.ndarray, batch: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        sin, cos = trig[0, ...], trig[1, ...]
        thrust = control[..., 0]
        a = np.zeros(batch + (STATE_DIM, STATE_DIM))
        a[..., 0, 3] = a[..., 1, 4] = a[..., 2, 5] = 1.0
        a[..., 3, 2] = -thrust * cos / p.mass
        a[..., 4, 2] = -thrust * sin / p.mass
        b = np.zeros(batch + (STATE_DIM, CONTROL_DIM))
        b[..., 3, 0] = -sin / p.mass
        b[..., 4, 0] = cos / p.mass
        b[..., 5, 1] = -1.0 / p.inertia
        return a, b

    def step(self, state: np.ndarray, control: np.ndarray, dt: float, substeps: int = 1) -> np.ndarray:
        """Advance ``dt`` seconds with the control held (zero-order hold), by ``substeps`` RK4 steps."""
        _check_step_args(dt, substeps)
        state = np.asarray(state, dtype=np.float64)
        control = np.asarray(control, dtype=np.float64)
        batch = _batch_shape(state, control)  # validates the shapes once, not in every stage
        if state.shape[:-1] != batch:
            state = np.broadcast_to(state, batch + (STATE_DIM,))
        if control.shape[:-1] != batch:
            control = np.broadcast_to(control, batch + (CONTROL_DIM,))
        h = dt / substeps
        key = (threading.get_ident(), batch, h)  # per thread: the buffers are scratch space
        work = self._workspaces.get(key)
        if work is None:
            if len(self._workspaces) >= 16:
                self._workspaces.clear()
            work = self._workspaces[key] = _RK4Workspace(batch, h, self._accel_columns(len(batch) + 2))
        return self._rk4(state, control, work, substeps)

    def step_jacobians(
        self, state: np.ndarray, control: np.ndarray, dt: float, substeps: int = 1
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The step of :meth:`step` and its exact Jacobians.

        Returns:
            ``(next_state [..., 6], A_d [..., 6, 6], B_d [..., 6, 2])`` where ``A_d`` and ``B_d``
            are the derivatives of the discrete RK4 map (not a first-order approximation), as
            iLQR needs them.
        """
        _check_step_args(dt, substeps)
        state = np.asarray(state, dtype=np.float64)
        control = np.asarray(control, dtype=np.float64)
        h = dt / substeps
        batch = _batch_shape(state, control)
        eye = np.eye(STATE_DIM)
        a_total = np.broadcast_to(eye, batch + (STATE_DIM, STATE_DIM))
        b_total = np.zeros(batch + (STATE_DIM, CONTROL_DIM))
        for _ in range(substeps):
            # Chain rule through the four RK4 stages: stage i evaluates f at s + c_i h k_{i-1}.
            ks, dks_ds, dks_du = [], [], []
            stage_state, ds_ds, ds_du = state, eye, np.zeros(batch + (STATE_DIM, CONTROL_DIM))
            for c in (0.5, 0.5, 1.0, None):
                trig = self._trig(stage_state, batch)  # shared by the derivative and its Jacobians
                a, b = self._jacobians(control, trig, batch)
                ks.append(self._derivative(stage_state, control, trig, batch))
                dks_ds.append(a @ ds_ds)
                dks_du.append(a @ ds_du + b)
                if c is not None:
                    stage_state = state + (c * h) * ks[-1]
                    ds_ds = eye + (c * h) * dks_ds[-1]
                    ds_du = (c * h) * dks_du[-1]
            state = _rk4_combine(state, ks, h)
            a_sub = _rk4_combine(eye, dks_ds, h)
            b_sub = _rk4_combine(0.0, dks_du, h)
            a_total = a_sub @ a_total
            b_total = a_sub @ b_total + b_sub
        return state, a_total, b_total

    def _rk4(self, state: np.ndarray, control: np.ndarray, work: _RK4Workspace, substeps: int) -> np.ndarray:
        """``substeps`` classical RK4 steps of length ``h`` under a held control.

        The four stages are evaluated together rather than by four calls of :meth:`derivative`,
        which at small batch sizes is what an RK4 step costs (numpy's per-call overhead). That
        is possible because the held control makes the stages' angles known in advance: the
        angular acceleration ``-M/J`` does not depend on the state, so the rate at each stage,
        ``omega + c_j h (-M/J)``, and with it the angle ``theta + c_j h omega_{j-1}`` are known
        before any translational acceleration, and the translational accelerations depend on the
        angle alone. The arithmetic is exactly that of the textbook form
        ``s_j = s + c_j h k_{j-1}``, ``k_j = f(s_j)``, ``s + h/6 (k1 + 2 (k2 + k3) + k4)``.

        ``work.k[i, j]`` is component ``i`` of ``k_j`` for the stages ``j = 1..4``; column 0 is a
        zero ``k_0``, so that ``c_j h k_{j-1}`` is one product for all stages
        (``c = 0, 1/2, 1/2, 1``). The batch axes come last, so that every operation runs along
        contiguous batch rows.
        """
        w = work
        c_h = w.c_h
        alpha = self._angular_acceleration(control[..., 1], out=w.alpha)  # all stages: constant over the step
        np.multiply(alpha, c_h, out=w.rate_increment)  # c_j h thetadd, the rate's change at stage j
        thrust = control[..., 0]
        components = state.transpose(w.to_components)  # [6, *batch] view
        for _ in range(substeps):
            np.add(components[5], w.rate_increment, out=w.rate)  # omega_j
            np.multiply(w.rate_prev, c_h, out=w.theta)
            w.theta += components[2]  # theta_j = theta + c_j h omega_{j-1}
            np.sin(w.theta, out=w.trig[0])
            np.cos(w.theta, out=w.trig[1])
            self._translational_acceleration(w.trig, thrust, out=w.accel, constants=w.accel_constants)
            np.multiply(w.accel_prev, c_h, out=w.velocity)
            w.velocity += components[3:5, None]  # v_j = v + c_j h a_{j-1}
            increment = np.add(w.k2, w.k3, out=w.increment)
            increment *= 2.0
            increment += w.k1
            increment += w.k4
            increment *= w.h_sixth
            components = components + increment
        # [..., 6] for the caller, as a transposed view: a copy back would cost more than it saves
        return components.transpose(w.from_components)


class _RK4Workspace:
    """Scratch buffers of :meth:`PlanarQuadrotor._rk4` for one batch shape and step length.

    Allocating them and cutting their views costs more than the arithmetic at small batch
    sizes, so they are made once and reused; nothing returned to a caller aliases them.
    """

    def __init__(self, batch: tuple[int, ...], h: float, accel_constants: tuple[np.ndarray, np.ndarray]):
        nd = len(batch)
        self.c_h = np.array([0.0, 0.5 * h, 0.5 * h, h]).reshape((4,) + (1,) * nd)
        self.h_sixth = h / 6.0
        self.k = k = np.zeros((STATE_DIM, 5) + batch)
        self.theta = np.empty((4,) + batch)
        self.trig = np.empty((2, 4) + batch)
        self.increment = np.empty((STATE_DIM,) + batch)
        self.rate_increment = np.empty((4,) + batch)
        self.rate, self.rate_prev = k[2, 1:], k[2, :4]
        self.accel, self.accel_prev, self.velocity = k[3:5, 1:], k[3:5, :4], k[0:2, 1:]
        self.alpha = k[5, 1:]
        self.k1, self.k2, self.k3, self.k4 = k[:, 1], k[:, 2], k[:, 3], k[:, 4]
        self.accel_constants = accel_constants  # for the [2, 4, *batch] accelerations
        self.to_components = (nd,) + tuple(range(nd))
        self.from_components = tuple(range(1, nd + 1)) + (0,)


def _rk4_combine(start, stages, h: float):
    """``start + h/6 (k1 + 2 k2 + 2 k3 + k4)``: the one RK4 update, for states and Jacobians."""
    k1, k2, k3, k4 = stages
    return start + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def _batch_shape(state: np.ndarray, control: np.ndarray) -> tuple[int, ...]:
    """Broadcast leading shape of a state ``[..., 6]`` and a control ``[..., 2]``."""
    if state.shape[-1:] != (STATE_DIM,) or control.shape[-1:] != (CONTROL_DIM,):
        raise ValueError(
            f"state must have shape [..., {STATE_DIM}] and control [..., {CONTROL_DIM}], "
            f"got {state.shape} and {control.shape}"
        )
    if state.shape[:-1] == control.shape[:-1]:  # the common case, without the cost of broadcasting
        return state.shape[:-1]
    return np.broadcast_shapes(state.shape[:-1], control.shape[:-1])


def _check_step_args(dt: float, substeps: int) -> None:
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite positive number of seconds, got {dt!r}")
    if not (isinstance(substeps, (int, np.integer)) and substeps >= 1):
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
