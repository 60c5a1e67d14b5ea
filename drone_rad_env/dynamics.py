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
        self._inv_mass, self._hover, self._neg_inv_inertia = 1.0 / p.mass, p.hover_thrust, -1.0 / p.inertia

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
        theta = state[..., 2]
        thrust = control[..., 0]
        out = np.empty(state.shape if state.shape[:-1] == control.shape[:-1] else _batch_shape(state, control) + (STATE_DIM,))
        out[..., 0:3] = state[..., 3:6]
        out[..., 3] = thrust * np.sin(theta) * -self._inv_mass
        # (F cos - m g) / m, written so that it is exactly zero at hover thrust and theta = 0.
        out[..., 4] = (thrust * np.cos(theta) - self._hover) * self._inv_mass
        out[..., 5] = control[..., 1] * self._neg_inv_inertia
        return out

    def jacobians(self, state: np.ndarray, control: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time Jacobians ``A = df/ds`` ``[..., 6, 6]`` and ``B = df/du`` ``[..., 6, 2]``."""
        p = self.params
        state = np.asarray(state, dtype=np.float64)
        control = np.asarray(control, dtype=np.float64)
        batch = _batch_shape(state, control)
        sin, cos = np.sin(state[..., 2]), np.cos(state[..., 2])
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
        _batch_shape(state, control)  # validates the shapes once, not in every stage
        h = dt / substeps
        for _ in range(substeps):
            state = self._rk4(state, control, h)
        return state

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
                a, b = self.jacobians(stage_state, control)
                ks.append(self.derivative(stage_state, control))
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

    def _rk4(self, state: np.ndarray, control: np.ndarray, h: float) -> np.ndarray:
        k1 = self.derivative(state, control)
        k2 = self.derivative(state + (0.5 * h) * k1, control)
        k3 = self.derivative(state + (0.5 * h) * k2, control)
        k4 = self.derivative(state + h * k3, control)
        return _rk4_combine(state, (k1, k2, k3, k4), h)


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
