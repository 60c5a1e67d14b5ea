"""Planar quadrotor dynamics (paper eqs. 2-4), RK4 integration and the exact Jacobians of its map.

The state is ``s = [x, y, theta, xdot, ydot, thetadot]`` and the control ``u = [F, M]``::

    m xdd     = -F sin(theta)          (eq. 2)
    m ydd     =  F cos(theta) - m g    (eq. 3)
    J thetadd = -M                     (eq. 4)

``x`` is horizontal, ``y`` is altitude (``y = 0`` is the ground), ``theta`` is the roll angle,
positive counter-clockwise, so a positive angle tilts the thrust towards negative ``x``.

The physics lives in small compiled kernels over one state (:func:`derivative`,
:func:`rk4_step`, :func:`rk4_step_jacobians`), the one implementation that the environment's
step, the iLQR and every batched call of :class:`PlanarQuadrotor` run. The parameters reach the
kernels as the array of :meth:`QuadrotorParams.as_array` (mass, inertia, gravity, thrust and
moment limits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from drone_rad_env.validation import finite_array, number_fields

__all__ = [
    "QuadrotorParams",
    "PlanarQuadrotor",
    "action_thrust_span",
    "STATE_DIM",
    "CONTROL_DIM",
    "derivative",
    "rk4_step",
    "rk4_step_jacobians",
]

STATE_DIM = 6
CONTROL_DIM = 2
MASS, INERTIA, GRAVITY, MAX_THRUST, MAX_MOMENT = range(5)
"""Positions of the parameters in :meth:`QuadrotorParams.as_array`."""


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the planar quadrotor, SI units.

    The defaults describe a small 0.5 kg quadrotor (a 250-size frame) with a thrust-to-weight
    ratio of 2 and a peak roll acceleration of 20 rad/s^2.

    Args:
        mass: total mass ``m`` [kg].
        inertia: moment of inertia ``J`` about the axis normal to the plane [kg m^2].
        gravity: gravitational acceleration ``g`` [m/s^2].
        max_thrust: largest collective thrust ``F`` [N] the rotors give (more than ``m g``); the
            normalised action reaches ``m g`` plus or minus :attr:`thrust_span` of it, and the
            control limits (:attr:`control_low`, :attr:`control_high`) are that range.
        max_moment: largest absolute moment ``|M|`` [N m].
    """

    mass: float = 0.5
    inertia: float = 2.5e-3
    gravity: float = 9.81
    max_thrust: float = 9.81
    max_moment: float = 0.05

    def __post_init__(self) -> None:
        number_fields(self)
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
    def thrust_span(self) -> float:
        """The thrust [N] that a normalised action of +1 or -1 adds to or takes from hover
        (:func:`action_thrust_span` of these parameters)."""
        return float(action_thrust_span(self.as_array()))

    @property
    def control_low(self) -> np.ndarray:
        """Lower control limits ``[F_min, M_min]``: the least thrust the environment's action
        gives, ``m g - thrust_span`` (0 when ``max_thrust >= 2 m g``), and ``-M_max``. A plan
        within these limits is one the environment can fly."""
        return np.array([self.hover_thrust - self.thrust_span, -self.max_moment])

    @property
    def control_high(self) -> np.ndarray:
        """Upper control limits ``[F_max, M_max]``: the most thrust the environment's action
        gives, ``m g + thrust_span`` (``max_thrust`` when ``max_thrust <= 2 m g``), and ``M_max``."""
        return np.array([self.hover_thrust + self.thrust_span, self.max_moment])

    def as_array(self) -> np.ndarray:
        """``[mass, inertia, gravity, max_thrust, max_moment]``, the form the kernels take."""
        return np.array([self.mass, self.inertia, self.gravity, self.max_thrust, self.max_moment])


@njit(cache=True)
def action_thrust_span(p):
    """The thrust [N] that a normalised action of +1 or -1 adds to or takes from hover, for a
    parameter row ``p`` (:meth:`QuadrotorParams.as_array`): the smaller of the headroom above
    hover and the hover thrust itself, so that the action's range is symmetric about hover
    (action 0) and lies within ``[0, max_thrust]``. The one rule of the env's action map, the
    control limits and the PD law's clip."""
    hover = p[MASS] * p[GRAVITY]
    return min(p[MAX_THRUST] - hover, hover)


@njit(cache=True)
def derivative(state, thrust, moment, p, out):
    """``ds/dt = f(s, u)`` of eqs. 2-4 for one state ``[6]``, written into ``out`` ``[6]``."""
    out[0] = state[3]
    out[1] = state[4]
    out[2] = state[5]
    out[3] = -thrust * math.sin(state[2]) / p[MASS]
    # F cos - m g is formed before scaling by 1/m, so that it is exactly zero at hover
    out[4] = (thrust * math.cos(state[2]) - p[MASS] * p[GRAVITY]) / p[MASS]
    out[5] = -moment / p[INERTIA]


@njit(cache=True)
def rk4_step(state, thrust, moment, dt, substeps, p, out):
    """Advance one state ``[6]`` by ``dt`` under a held control, ``substeps`` classical RK4 steps.

    ``out`` ``[6]`` receives the new state (it may be ``state`` itself). The stages are the
    textbook ``s_j = s + c_j h k_{j-1}``, ``s + h/6 (k1 + 2 k2 + 2 k3 + k4)``, written out for
    this system: the angular acceleration ``-M/J`` is constant over the step, so only the
    translational accelerations need the stage angles.
    """
    h = dt / substeps
    inv_m = 1.0 / p[MASS]
    weight = p[MASS] * p[GRAVITY]
    alpha = -moment / p[INERTIA]
    x, y, th, vx, vy, w = state[0], state[1], state[2], state[3], state[4], state[5]
    for _ in range(substeps):
        # stage 1
        a1x = -thrust * math.sin(th) * inv_m
        a1y = (thrust * math.cos(th) - weight) * inv_m
        # stage 2 at s + h/2 k1
        th2 = th + 0.5 * h * w
        w2 = w + 0.5 * h * alpha
        vx2, vy2 = vx + 0.5 * h * a1x, vy + 0.5 * h * a1y
        a2x = -thrust * math.sin(th2) * inv_m
        a2y = (thrust * math.cos(th2) - weight) * inv_m
        # stage 3 at s + h/2 k2
        th3 = th + 0.5 * h * w2
        w3 = w2  # the rate at stage 3 equals stage 2's: alpha is constant
        vx3, vy3 = vx + 0.5 * h * a2x, vy + 0.5 * h * a2y
        a3x = -thrust * math.sin(th3) * inv_m
        a3y = (thrust * math.cos(th3) - weight) * inv_m
        # stage 4 at s + h k3
        th4 = th + h * w3
        w4 = w + h * alpha
        vx4, vy4 = vx + h * a3x, vy + h * a3y
        a4x = -thrust * math.sin(th4) * inv_m
        a4y = (thrust * math.cos(th4) - weight) * inv_m
        s6 = h / 6.0
        x = x + s6 * (vx + 2.0 * (vx2 + vx3) + vx4)
        y = y + s6 * (vy + 2.0 * (vy2 + vy3) + vy4)
        th = th + s6 * (w + 2.0 * (w2 + w3) + w4)
        vx = vx + s6 * (a1x + 2.0 * (a2x + a3x) + a4x)
        vy = vy + s6 * (a1y + 2.0 * (a2y + a3y) + a4y)
        w = w + s6 * (alpha + 2.0 * (alpha + alpha) + alpha)
    out[0], out[1], out[2], out[3], out[4], out[5] = x, y, th, vx, vy, w


@njit(cache=True)
def _apply_a(theta, thrust, inv_m, m_in, out):
    """``out = A m_in`` for the continuous Jacobian ``A = df/ds`` at angle ``theta`` (five nonzeros)."""
    cols = m_in.shape[1]
    c = -thrust * math.cos(theta) * inv_m
    s = -thrust * math.sin(theta) * inv_m
    for j in range(cols):
        out[0, j] = m_in[3, j]
        out[1, j] = m_in[4, j]
        out[2, j] = m_in[5, j]
        out[3, j] = c * m_in[2, j]
        out[4, j] = s * m_in[2, j]
        out[5, j] = 0.0


@njit(cache=True)
def rk4_step_jacobians(state, thrust, moment, dt, substeps, p, out, a_out, b_out):
    """:func:`rk4_step` and the exact Jacobians of its map.

    ``out`` ``[6]`` receives the new state, ``a_out`` ``[6, 6]`` and ``b_out`` ``[6, 2]`` the
    derivatives of the discrete RK4 map with respect to the state and the control (the chain
    rule through every stage, not a first-order approximation), as iLQR needs them.

    Written out in loops over one scratch buffer: the iLQR calls this once per stage of every
    linearisation, and separate small arrays and ``@`` products (a BLAS call each) cost more
    than the arithmetic.
    """
    h = dt / substeps
    inv_m = 1.0 / p[MASS]
    inv_j = 1.0 / p[INERTIA]
    work = np.empty(6 + 24 + 144 + 48 + 6 + 36 + 12 + 36 + 12 + 36 + 12)
    s, rest = work[:6], work[6:]
    k, rest = rest[:24].reshape((4, 6)), rest[24:]
    dk_ds, rest = rest[:144].reshape((4, 6, 6)), rest[144:]
    dk_du, rest = rest[:48].reshape((4, 6, 2)), rest[48:]
    stage, rest = rest[:6], rest[6:]
    ds, rest = rest[:36].reshape((6, 6)), rest[36:]
    du, rest = rest[:12].reshape((6, 2)), rest[12:]
    sub_a, rest = rest[:36].reshape((6, 6)), rest[36:]
    sub_b, rest = rest[:12].reshape((6, 2)), rest[12:]
    chained_a, chained_b = rest[:36].reshape((6, 6)), rest[36:].reshape((6, 2))
    for i in range(6):
        s[i] = state[i]
    coeff = (0.5, 0.5, 1.0)
    for substep in range(substeps):
        for i in range(6):
            stage[i] = s[i]
        ds[:, :] = 0.0
        for i in range(6):
            ds[i, i] = 1.0
        du[:, :] = 0.0
        for j in range(4):
            theta = stage[2]
            derivative(stage, thrust, moment, p, k[j])
            _apply_a(theta, thrust, inv_m, ds, dk_ds[j])
            _apply_a(theta, thrust, inv_m, du, dk_du[j])
            dk_du[j, 3, 0] += -math.sin(theta) * inv_m  # + B = df/du
            dk_du[j, 4, 0] += math.cos(theta) * inv_m
            dk_du[j, 5, 1] += -inv_j
            if j < 3:
                c = coeff[j] * h
                for i in range(6):
                    stage[i] = s[i] + c * k[j, i]
                for i in range(6):
                    for col in range(6):
                        ds[i, col] = c * dk_ds[j, i, col]
                    ds[i, i] += 1.0
                    for col in range(2):
                        du[i, col] = c * dk_du[j, i, col]
        w = h / 6.0
        for i in range(6):
            s[i] = s[i] + w * (k[0, i] + 2.0 * (k[1, i] + k[2, i]) + k[3, i])
            for col in range(6):
                sub_a[i, col] = w * (dk_ds[0, i, col] + 2.0 * (dk_ds[1, i, col] + dk_ds[2, i, col]) + dk_ds[3, i, col])
            sub_a[i, i] += 1.0
            for col in range(2):
                sub_b[i, col] = w * (dk_du[0, i, col] + 2.0 * (dk_du[1, i, col] + dk_du[2, i, col]) + dk_du[3, i, col])
        if substep == 0:  # the first substep's map is the whole so far
            a_out[:, :] = sub_a
            b_out[:, :] = sub_b
            continue
        # chain the substeps: A = A_sub A, B = A_sub B + B_sub
        for i in range(6):
            for col in range(6):
                total = 0.0
                for m in range(6):
                    total += sub_a[i, m] * a_out[m, col]
                chained_a[i, col] = total
            for col in range(2):
                total = 0.0
                for m in range(6):
                    total += sub_a[i, m] * b_out[m, col]
                chained_b[i, col] = total + sub_b[i, col]
        a_out[:, :] = chained_a
        b_out[:, :] = chained_b
    for i in range(6):
        out[i] = s[i]


@njit(cache=True)
def _derivative_batch(states, controls, p, out):
    for i in range(states.shape[0]):
        derivative(states[i], controls[i, 0], controls[i, 1], p, out[i])


@njit(cache=True)
def _step_batch(states, controls, dt, substeps, p, out):
    for i in range(states.shape[0]):
        rk4_step(states[i], controls[i, 0], controls[i, 1], dt, substeps, p, out[i])


@njit(cache=True)
def _step_jacobians_batch(states, controls, dt, substeps, p, out, a_out, b_out):
    for i in range(states.shape[0]):
        rk4_step_jacobians(states[i], controls[i, 0], controls[i, 1], dt, substeps, p, out[i], a_out[i], b_out[i])


class PlanarQuadrotor:
    """The planar quadrotor of eqs. 2-4 for batches of states: derivative, RK4 step, Jacobians.

    Every method is batched over leading axes: a state of shape ``[..., 6]`` with a control of
    shape ``[..., 2]`` (broadcast against each other) gives ``[..., 6]`` (derivatives, next
    states), ``[..., 6, 6]`` and ``[..., 6, 2]`` (Jacobians), by the compiled kernels of this
    module. States and controls must be finite real numbers: NaN, infinities, booleans and
    strings are refused with a ``ValueError`` naming ``state`` or ``control``
    (:meth:`clip_control` excepted: it clips what it is given).

    Args:
        params: physical parameters; the defaults of :class:`QuadrotorParams` when omitted.

    Example:
        >>> import numpy as np
        >>> from drone_rad_env import PlanarQuadrotor
        >>> quad = PlanarQuadrotor()
        >>> quad.step(np.zeros(6), quad.hover_control, dt=0.1)
        array([0., 0., 0., 0., 0., 0.])
    """

    def __init__(self, params: QuadrotorParams | None = None):
        self.params = QuadrotorParams() if params is None else params
        if not isinstance(self.params, QuadrotorParams):
            raise ValueError(f"params must be a QuadrotorParams, got {type(self.params).__name__}")
        self._p = self.params.as_array()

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
        states, controls, batch = _flat_pair(state, control)
        out = np.empty_like(states)
        _derivative_batch(states, controls, self._p, out)
        return out.reshape(batch + (STATE_DIM,))

    def jacobians(self, state: np.ndarray, control: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time Jacobians ``A = df/ds`` ``[..., 6, 6]`` and ``B = df/du`` ``[..., 6, 2]``."""
        states, controls, batch = _flat_pair(state, control)
        p = self.params
        sin, cos, thrust = np.sin(states[:, 2]), np.cos(states[:, 2]), controls[:, 0]
        a = np.zeros((len(states), STATE_DIM, STATE_DIM))
        a[:, 0, 3] = a[:, 1, 4] = a[:, 2, 5] = 1.0
        a[:, 3, 2] = -thrust * cos / p.mass
        a[:, 4, 2] = -thrust * sin / p.mass
        b = np.zeros((len(states), STATE_DIM, CONTROL_DIM))
        b[:, 3, 0] = -sin / p.mass
        b[:, 4, 0] = cos / p.mass
        b[:, 5, 1] = -1.0 / p.inertia
        return a.reshape(batch + (6, 6)), b.reshape(batch + (6, 2))

    def step(self, state: np.ndarray, control: np.ndarray, dt: float, substeps: int = 1) -> np.ndarray:
        """Advance ``dt`` seconds with the control held (zero-order hold), by ``substeps`` RK4 steps."""
        _check_step_args(dt, substeps)
        states, controls, batch = _flat_pair(state, control)
        out = np.empty_like(states)
        _step_batch(states, controls, float(dt), int(substeps), self._p, out)
        return out.reshape(batch + (STATE_DIM,))

    def step_jacobians(
        self, state: np.ndarray, control: np.ndarray, dt: float, substeps: int = 1
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The step of :meth:`step` and the exact Jacobians of the RK4 map.

        Returns:
            ``(next_state [..., 6], A_d [..., 6, 6], B_d [..., 6, 2])``.
        """
        _check_step_args(dt, substeps)
        states, controls, batch = _flat_pair(state, control)
        n = len(states)
        out, a, b = np.empty((n, 6)), np.empty((n, 6, 6)), np.empty((n, 6, 2))
        _step_jacobians_batch(states, controls, float(dt), int(substeps), self._p, out, a, b)
        return out.reshape(batch + (6,)), a.reshape(batch + (6, 6)), b.reshape(batch + (6, 2))


def _flat_pair(state, control) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """States ``[N, 6]`` and controls ``[N, 2]`` (contiguous float64), broadcast, and the batch shape;
    a ``ValueError`` naming ``state`` or ``control`` when either is not finite real numbers (NaN,
    infinity, booleans, strings) or the shapes are wrong."""
    state = finite_array(state, "state")
    control = finite_array(control, "control")
    if state.shape[-1:] != (STATE_DIM,) or control.shape[-1:] != (CONTROL_DIM,):
        raise ValueError(
            f"state must have shape [..., {STATE_DIM}] and control [..., {CONTROL_DIM}], "
            f"got {state.shape} and {control.shape}"
        )
    try:
        batch = np.broadcast_shapes(state.shape[:-1], control.shape[:-1])
    except ValueError:
        raise ValueError(f"state [..., {STATE_DIM}] and control [..., {CONTROL_DIM}] must have batch shapes that "
                         f"broadcast together, got {state.shape} and {control.shape}") from None
    states = np.ascontiguousarray(np.broadcast_to(state, batch + (STATE_DIM,))).reshape(-1, STATE_DIM)
    controls = np.ascontiguousarray(np.broadcast_to(control, batch + (CONTROL_DIM,))).reshape(-1, CONTROL_DIM)
    return states, controls, batch


def _check_step_args(dt: float, substeps: int) -> None:
    if isinstance(dt, (bool, np.bool_)) or not isinstance(dt, (int, float, np.integer, np.floating)) or not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite positive number of seconds, got {dt!r}")
    if isinstance(substeps, (bool, np.bool_)) or not (isinstance(substeps, (int, np.integer)) and substeps >= 1):
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
