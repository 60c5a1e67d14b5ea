"""The observation: its features, their scales and bounds, the encoder and the decoder.

One flat ``float32`` vector of normalised features, the same for the scalar and the vector
environment. :data:`LENGTH_SCALE`, :data:`SPEED_SCALE` and :data:`RATE_SCALE` turn metres,
m/s and rad/s into numbers of order one; every feature is clipped to its bounds.
:class:`ObservationLayout` names every feature; the compiled encoder (:func:`encode`) writes
them by name (the column constants below come from the layout's own feature list), and
:meth:`ObservationLayout.decode` turns a batch back into SI units, so that the experts see
exactly what a learning agent sees.

The drone's own features come first, then the belief's (the estimate relative to the drone,
its 90 % credible radius, the mass of its mode, the second mode and the entropy), then
``observed_obstacles`` obstacle slots (nearest surface first, empty slots zero), then time.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
from gymnasium import spaces
from numba import njit

from drone_rad_env import belief as _b

__all__ = ["ObservationLayout", "DecodedObservation", "LENGTH_SCALE", "SPEED_SCALE", "RATE_SCALE", "FINE_RANGE",
           "READING_DECADES", "ENTROPY_SCALE", "EPISODE_START", "MAX_ARENA_EXTENT", "MAX_SPEED", "MAX_RATE", "check_arena",
           "check_start", "encode"]

LENGTH_SCALE = 10.0
"""Metres per unit of a position feature."""
SPEED_SCALE = 5.0
"""m/s per unit of a velocity feature."""
RATE_SCALE = 10.0
"""rad/s per unit of the angular-rate feature."""
FINE_RANGE = 1.0
"""Metres covered by the fine (clipped, unscaled) offset to the estimate."""
READING_DECADES = 6.0
"""Readings are observed as ``log10(1 + cps) / 6``: 1 is a million counts per second."""
ENTROPY_SCALE = 10.0
"""Nats per unit of the entropy feature."""
MAX_ARENA_EXTENT = 3.0 * LENGTH_SCALE
"""[m] The widest and highest arena the observation encodes: offsets within the arena (to the
estimate, to an obstacle) are clipped at 3 units, so past 30 m a policy would read a wrong place."""
MAX_SPEED = 5.0 * SPEED_SCALE
"""[m/s] The fastest velocity component the observation encodes (its features clip at 5 units)."""
MAX_RATE = 5.0 * RATE_SCALE
"""[rad/s] The fastest roll rate the observation encodes."""
EPISODE_START = 1.0 - 5.0e-7
"""An observation whose ``time_left`` is at least this is an episode's first (one step of the
longest time limit, :data:`~drone_rad_env.config.MAX_EPISODE_STEPS`, takes it below)."""

# name, low, high, description (the table in the env's docstring and the README)
DRONE_FEATURES = (
    ("wall_left", -1.0, 5.0, "distance to the left wall x - x_min, / 10 m"),
    ("wall_right", -1.0, 5.0, "distance to the right wall x_max - x, / 10 m"),
    ("ground", -1.0, 5.0, "altitude y, / 10 m"),
    ("ceiling", -1.0, 5.0, "distance to the ceiling, / 10 m"),
    ("sin_theta", -1.0, 1.0, "sine of the roll angle"),
    ("cos_theta", -1.0, 1.0, "cosine of the roll angle"),
    ("x_velocity", -5.0, 5.0, "horizontal velocity, / 5 m/s"),
    ("y_velocity", -5.0, 5.0, "vertical velocity, / 5 m/s"),
    ("angular_rate", -5.0, 5.0, "roll rate, / 10 rad/s"),
    ("reading", 0.0, 2.0, "latest reading, log10(1 + cps) / 6"),
    ("background", 0.0, 2.0, "known background, log10(1 + cps) / 6"),
)
BELIEF_FEATURES = (
    ("estimate_dx", -3.0, 3.0, "estimated source x minus drone x, / 10 m"),
    ("estimate_dy", -3.0, 3.0, "estimated source y minus drone y, / 10 m"),
    ("estimate_fine_dx", -1.0, 1.0, "the same offset in metres, clipped to +-1 m"),
    ("estimate_fine_dy", -1.0, 1.0, "the same offset in metres, clipped to +-1 m"),
    ("estimate_reliable", 0.0, 1.0, "1 when the 90 % credible radius is at most 2 m and the fit explains the readings"),
    ("estimate_std", 0.0, 2.0, "root of the posterior's second moments about the estimate, / 10 m"),
    ("credible_radius", 0.0, 2.0, "radius of the disc about the estimate holding 90 % of the posterior, / 10 m"),
    ("mode_mass", 0.0, 1.0, "posterior mass within 2 m of the estimate"),
    ("second_mode_dx", -3.0, 3.0, "best cell outside that mode minus drone x, / 10 m (0 without one)"),
    ("second_mode_dy", -3.0, 3.0, "the same, y"),
    ("second_mode_mass", 0.0, 1.0, "posterior mass about the second mode"),
    ("entropy", -3.0, 1.0, "entropy of the position posterior, / 10 nats"),
)
OBSTACLE_FEATURES = (
    ("present", 0.0, 1.0, "1 for an obstacle, 0 for an empty slot"),
    ("dx", -3.0, 3.0, "obstacle center x minus drone x, / 10 m"),
    ("dy", -3.0, 3.0, "obstacle center y minus drone y, / 10 m"),
    ("radius", 0.0, 3.0, "radius, / 10 m"),
    ("clearance", -1.0, 3.0, "distance from the drone to the surface, / 10 m"),
    ("mu", 0.0, 4.0, "attenuation coefficient, log10(1 + mu [1/m]) (lead's some 120 /m at 662 keV reads 2.1)"),
)
TIME_FEATURES = (
    ("time_left", 0.0, 1.0, "fraction of the episode's time limit left"),
    ("measurement_phase", 0.0, 1.0, "fraction of the measurement interval elapsed; 0 just after a reading"),
)

_FIXED = {name: i for i, (name, *_) in enumerate(DRONE_FEATURES + BELIEF_FEATURES)}
(WALL_LEFT, WALL_RIGHT, GROUND, CEILING, SIN_THETA, COS_THETA, X_VELOCITY, Y_VELOCITY, ANGULAR_RATE, READING,
 BACKGROUND, ESTIMATE_DX, ESTIMATE_DY, ESTIMATE_FINE_DX, ESTIMATE_FINE_DY, ESTIMATE_RELIABLE, ESTIMATE_STD,
 CREDIBLE_RADIUS, MODE_MASS, SECOND_MODE_DX, SECOND_MODE_DY, SECOND_MODE_MASS, ENTROPY) = (
    _FIXED[name] for name, *_ in DRONE_FEATURES + BELIEF_FEATURES)
OBSTACLES_START = len(_FIXED)
"""Where the obstacle slots begin; each slot holds the :data:`OBSTACLE_FEATURES` in order."""
(SLOT_PRESENT, SLOT_DX, SLOT_DY, SLOT_RADIUS, SLOT_CLEARANCE, SLOT_MU) = range(len(OBSTACLE_FEATURES))
SLOT_WIDTH = len(OBSTACLE_FEATURES)


class DecodedObservation(NamedTuple):
    """An observation batch ``[..., D]`` in SI units, relative to the drone."""

    walls: np.ndarray  # [..., 4] distances to left wall, right wall, ground, ceiling [m]
    theta: np.ndarray  # [...] roll angle [rad]
    velocity: np.ndarray  # [..., 2] [m/s]
    angular_rate: np.ndarray  # [...] [rad/s]
    reading: np.ndarray  # [...] [cps]
    background: np.ndarray  # [...] [cps]
    estimate_offset: np.ndarray  # [..., 2] estimated source minus drone position [m]
    estimate_reliable: np.ndarray  # [...] bool
    estimate_std: np.ndarray  # [...] [m]
    credible_radius: np.ndarray  # [...] [m]
    mode_mass: np.ndarray  # [...]
    second_mode_offset: np.ndarray  # [..., 2] [m]
    second_mode_mass: np.ndarray  # [...]
    entropy: np.ndarray  # [...] [nats]
    obstacles: np.ndarray  # [..., K, 4] center offset x, y [m], radius [m], mu [1/m]
    obstacle_present: np.ndarray  # [..., K] bool
    time_left: np.ndarray  # [...] fraction
    measurement_phase: np.ndarray  # [...] fraction


@dataclass(frozen=True)
class ObservationLayout:
    """Where each feature sits in the observation vector, for ``observed_obstacles`` nearest obstacles.

    Obstacle slots are sorted by clearance, nearest first; empty slots are zeros.
    """

    observed_obstacles: int = 4

    @cached_property
    def features(self) -> tuple[tuple[str, float, float, str], ...]:
        """``(name, low, high, description)`` of every feature, in order."""
        obstacle = tuple(
            (f"obstacle{i}_{name}", low, high, text)
            for i in range(self.observed_obstacles)
            for name, low, high, text in OBSTACLE_FEATURES
        )
        return DRONE_FEATURES + BELIEF_FEATURES + obstacle + TIME_FEATURES

    @property
    def size(self) -> int:
        return OBSTACLES_START + SLOT_WIDTH * self.observed_obstacles + len(TIME_FEATURES)

    @cached_property
    def low(self) -> np.ndarray:
        return np.array([f[1] for f in self.features], dtype=np.float32)

    @cached_property
    def high(self) -> np.ndarray:
        return np.array([f[2] for f in self.features], dtype=np.float32)

    @cached_property
    def _index(self) -> dict[str, int]:
        return {f[0]: i for i, f in enumerate(self.features)}

    def index(self, name: str) -> int:
        """Position of the feature called ``name``."""
        try:
            return self._index[name]
        except KeyError:
            raise ValueError(f"no observation feature called {name!r}") from None

    @property
    def time_start(self) -> int:
        return OBSTACLES_START + SLOT_WIDTH * self.observed_obstacles

    def space(self) -> spaces.Box:
        return spaces.Box(self.low, self.high, dtype=np.float32)

    def check(self, observation: np.ndarray, what: str = "observations") -> np.ndarray:
        """``observation`` as a float64 batch ``[n, D]``, or a ``ValueError`` that says why it is not
        this layout's: a wrong shape, a non-finite value, or features off their invariants (the
        roll angle's sine and cosine off the unit circle, values outside their bounds), which is
        what an observation wrapper such as ``NormalizeObservation`` leaves; a dict (the env's
        ``observation="belief_map"``) and anything but real numbers are refused too."""
        if isinstance(observation, Mapping):
            raise ValueError(
                f"{what} must be DroneRad's flat observation vector [n, {self.size}], got a dict with keys "
                f"{sorted(map(str, observation))} (the env's observation=\"belief_map\"): this policy needs the flat "
                "observation; make the env with observation=\"features\" (the default) or give the policy obs[\"features\"]"
            )
        try:
            array = observation if isinstance(observation, np.ndarray) else np.asarray(observation)
        except ValueError:  # ragged rows
            raise ValueError(f"{what} must be an array [n, {self.size}] of real numbers, got ragged rows") from None
        if array.dtype.kind not in "fiu":  # booleans, complex numbers, strings and objects are not observations
            raise ValueError(f"{what} must be real numbers, got dtype {array.dtype}")
        obs = np.asarray(array, dtype=np.float64)
        obs = obs[None] if obs.ndim == 1 else obs
        if obs.ndim != 2 or obs.shape[1] != self.size:
            raise ValueError(f"{what} must have shape [n, {self.size}] (DroneRad's layout with {self.observed_obstacles} "
                             f"obstacle slots), got {np.shape(observation)}")
        problem = _check_rows(obs, self._check_low, self._check_high)
        if problem == _NOT_FINITE:
            raise ValueError(f"{what} must be finite")
        if problem == _NOT_OURS:
            raise ValueError(
                f"{what} are not DroneRad's own: the roll angle's sine and cosine are off the unit circle or features lie "
                "outside their bounds. Observation wrappers (NormalizeObservation, VecNormalize) change them; give the "
                "experts the environment's observations, unwrapped"
            )
        return obs

    @cached_property
    def _check_low(self) -> np.ndarray:
        return (self.low - _CHECK_TOLERANCE).astype(np.float64)

    @cached_property
    def _check_high(self) -> np.ndarray:
        return (self.high + _CHECK_TOLERANCE).astype(np.float64)

    def decode(self, observation: np.ndarray) -> DecodedObservation:
        """Physical quantities from observations ``[..., D]`` (the inverse of :func:`encode`)."""
        obs = np.asarray(observation, dtype=np.float64)
        if obs.ndim == 0 or obs.shape[-1] != self.size:
            raise ValueError(f"observations must have {self.size} features, got shape {obs.shape}")
        k = self.observed_obstacles
        lead = obs.shape[:-1]
        packed = self.decode_packed(obs.reshape(-1, self.size))
        packed = packed.reshape(lead + packed.shape[1:])
        return DecodedObservation(
            walls=packed[..., D_WALLS : D_WALLS + 4],
            theta=packed[..., D_THETA],
            velocity=packed[..., D_VELOCITY : D_VELOCITY + 2],
            angular_rate=packed[..., D_ANGULAR_RATE],
            reading=packed[..., D_READING],
            background=packed[..., D_BACKGROUND],
            estimate_offset=packed[..., D_ESTIMATE : D_ESTIMATE + 2],
            estimate_reliable=packed[..., D_RELIABLE] > 0.5,
            estimate_std=packed[..., D_STD],
            credible_radius=packed[..., D_RADIUS],
            mode_mass=packed[..., D_MODE_MASS],
            second_mode_offset=packed[..., D_SECOND : D_SECOND + 2],
            second_mode_mass=packed[..., D_SECOND_MASS],
            entropy=packed[..., D_ENTROPY],
            obstacles=packed[..., D_OBSTACLES : D_OBSTACLES + 4 * k].reshape(lead + (k, 4)),
            obstacle_present=packed[..., D_OBSTACLES + 4 * k :] > 0.5,
            time_left=packed[..., D_TIME_LEFT],
            measurement_phase=packed[..., D_PHASE],
        )

    def decode_packed(self, rows: np.ndarray) -> np.ndarray:
        """The decoded quantities of rows ``[n, D]`` (float64) as one array ``[n, 22 + 5 K]``, by
        the columns ``D_*`` below: what :meth:`decode` and the experts' frame are read from."""
        rows = np.ascontiguousarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != self.size:
            raise ValueError(f"observation rows must have shape [n, {self.size}], got {rows.shape}")
        packed = np.empty((rows.shape[0], D_OBSTACLES + 5 * self.observed_obstacles))
        _decode_rows(rows, self.observed_obstacles, self.time_start, packed)
        # (numpy's own arctan2 and power: numba's libm calls differ from them in the last bit)
        packed[:, D_THETA] = np.arctan2(rows[:, SIN_THETA], rows[:, COS_THETA])
        packed[:, D_READING : D_BACKGROUND + 1] = 10.0 ** (rows[:, READING : BACKGROUND + 1] * READING_DECADES) - 1.0
        k = self.observed_obstacles
        packed[:, D_OBSTACLES + 3 : D_OBSTACLES + 4 * k : 4] = 10.0 ** rows[:, OBSTACLES_START + SLOT_MU : self.time_start : SLOT_WIDTH] - 1.0
        return packed


# The decoder's packed row: the columns of each decoded quantity, then every slot's (dx, dy,
# radius, mu), then every slot's presence.
(D_WALLS, D_THETA, D_VELOCITY, D_ANGULAR_RATE, D_READING, D_BACKGROUND, D_ESTIMATE, D_RELIABLE, D_STD,
 D_RADIUS, D_MODE_MASS, D_SECOND, D_SECOND_MASS, D_ENTROPY, D_TIME_LEFT, D_PHASE, D_OBSTACLES) = (
    0, 4, 5, 7, 8, 9, 10, 12, 13, 14, 15, 16, 18, 19, 20, 21, 22)


@njit(cache=True)
def _decode_rows(obs, slots, time_start, out):
    """The decoder's scalings for rows ``obs`` ``[n, D]`` into ``out`` ``[n, 22 + 5 slots]``, but
    the roll angle, the readings and the obstacles' ``mu`` (compiled: the experts decode every
    step's observation, and as some forty array operations on a row or two the decoding cost more
    than an expert's own step)."""
    for i in range(obs.shape[0]):
        row, o = obs[i], out[i]
        for j in range(4):
            o[D_WALLS + j] = row[WALL_LEFT + j] * LENGTH_SCALE
        o[D_VELOCITY] = row[X_VELOCITY] * SPEED_SCALE
        o[D_VELOCITY + 1] = row[Y_VELOCITY] * SPEED_SCALE
        o[D_ANGULAR_RATE] = row[ANGULAR_RATE] * RATE_SCALE
        o[D_ESTIMATE] = row[ESTIMATE_DX] * LENGTH_SCALE
        o[D_ESTIMATE + 1] = row[ESTIMATE_DY] * LENGTH_SCALE
        o[D_RELIABLE] = row[ESTIMATE_RELIABLE]
        o[D_STD] = row[ESTIMATE_STD] * LENGTH_SCALE
        o[D_RADIUS] = row[CREDIBLE_RADIUS] * LENGTH_SCALE
        o[D_MODE_MASS] = row[MODE_MASS]
        o[D_SECOND] = row[SECOND_MODE_DX] * LENGTH_SCALE
        o[D_SECOND + 1] = row[SECOND_MODE_DY] * LENGTH_SCALE
        o[D_SECOND_MASS] = row[SECOND_MODE_MASS]
        o[D_ENTROPY] = row[ENTROPY] * ENTROPY_SCALE
        o[D_TIME_LEFT] = row[time_start]
        o[D_PHASE] = row[time_start + 1]
        for s in range(slots):
            first = OBSTACLES_START + SLOT_WIDTH * s
            o[D_OBSTACLES + 4 * s] = row[first + SLOT_DX] * LENGTH_SCALE
            o[D_OBSTACLES + 4 * s + 1] = row[first + SLOT_DY] * LENGTH_SCALE
            o[D_OBSTACLES + 4 * s + 2] = row[first + SLOT_RADIUS] * LENGTH_SCALE
            o[D_OBSTACLES + 4 * slots + s] = row[first + SLOT_PRESENT]


_CHECK_TOLERANCE = 1e-3
"""How far off its invariants a feature may be and still be the environment's own (float32 rounding)."""
_NOT_FINITE, _NOT_OURS = 1, 2


@njit(cache=True)
def _check_rows(obs, low, high):
    """0 when every row of ``obs`` is finite and on the layout's invariants; ``_NOT_FINITE`` or ``_NOT_OURS``.
    (Compiled: the experts check every step's observation, and as array operations the check
    cost an expert's step more than tracking its plan.)"""
    for i in range(obs.shape[0]):
        for j in range(obs.shape[1]):
            if not math.isfinite(obs[i, j]):
                return _NOT_FINITE
    for i in range(obs.shape[0]):
        if abs(math.hypot(obs[i, SIN_THETA], obs[i, COS_THETA]) - 1.0) > _CHECK_TOLERANCE:
            return _NOT_OURS
        for j in range(obs.shape[1]):
            if obs[i, j] < low[j] or obs[i, j] > high[j]:
                return _NOT_OURS
    return 0


def check_arena(arena, name: str) -> None:
    """A ``ValueError`` naming ``name`` if ``arena`` (an :class:`~drone_rad_env.Arena`) is wider or
    higher than :data:`MAX_ARENA_EXTENT`: its offsets would be clipped, and the experts, which
    decode the observation, would fly to the wrong place."""
    width, height = arena.x_max - arena.x_min, arena.ceiling
    if width > MAX_ARENA_EXTENT or height > MAX_ARENA_EXTENT:
        raise ValueError(f"{name} is {width:g} m wide and {height:g} m high; the observation encodes arenas of at most "
                         f"{MAX_ARENA_EXTENT:g} m each way (its offsets are scaled by {LENGTH_SCALE:g} m and clipped at 3)")


def check_start(start, name: str) -> None:
    """A ``ValueError`` naming ``name`` if a start state ``(x, y, theta, xdot, ydot, thetadot)``
    moves faster than the observation encodes (:data:`MAX_SPEED` a component, :data:`MAX_RATE`):
    a policy would read a wrong speed from the first step, and the reward's progress term, which
    grows with the speed, would dwarf every other."""
    speed, rate = max(abs(start[3]), abs(start[4])), abs(start[5])
    if speed > MAX_SPEED or rate > MAX_RATE:
        raise ValueError(f"{name} {tuple(start)} moves at {speed:g} m/s and {rate:g} rad/s; the observation encodes "
                         f"velocities of at most {MAX_SPEED:g} m/s a component and roll rates of {MAX_RATE:g} rad/s")


@njit(cache=True)
def _clip(value, low, high):
    return min(max(value, low), high)


@njit(cache=True)
def encode(out, state, arena, reading, background, report, obstacles, steps, max_steps, phase, slots, order):
    """One observation row ``out`` ``[D]`` (float32) of the features above, clipped to their bounds.

    ``report`` is the belief's report row; ``obstacles`` ``[K, 4]`` every obstacle of the scene,
    of which the ``slots`` with the nearest surfaces fill the obstacle slots; ``order`` ``[K]`` is
    scratch space for that sort; ``phase`` the fraction of the measurement interval elapsed.
    """
    x, y, theta = state[0], state[1], state[2]
    out[WALL_LEFT] = _clip((x - arena[0]) / LENGTH_SCALE, -1.0, 5.0)
    out[WALL_RIGHT] = _clip((arena[1] - x) / LENGTH_SCALE, -1.0, 5.0)
    out[GROUND] = _clip(y / LENGTH_SCALE, -1.0, 5.0)
    out[CEILING] = _clip((arena[2] - y) / LENGTH_SCALE, -1.0, 5.0)
    out[SIN_THETA] = math.sin(theta)
    out[COS_THETA] = math.cos(theta)
    out[X_VELOCITY] = _clip(state[3] / SPEED_SCALE, -5.0, 5.0)
    out[Y_VELOCITY] = _clip(state[4] / SPEED_SCALE, -5.0, 5.0)
    out[ANGULAR_RATE] = _clip(state[5] / RATE_SCALE, -5.0, 5.0)
    out[READING] = _clip(math.log10(1.0 + reading) / READING_DECADES, 0.0, 2.0)
    out[BACKGROUND] = _clip(math.log10(1.0 + background) / READING_DECADES, 0.0, 2.0)
    dx, dy = report[_b.EST_X] - x, report[_b.EST_Y] - y
    out[ESTIMATE_DX] = _clip(dx / LENGTH_SCALE, -3.0, 3.0)
    out[ESTIMATE_DY] = _clip(dy / LENGTH_SCALE, -3.0, 3.0)
    out[ESTIMATE_FINE_DX] = _clip(dx, -FINE_RANGE, FINE_RANGE)
    out[ESTIMATE_FINE_DY] = _clip(dy, -FINE_RANGE, FINE_RANGE)
    out[ESTIMATE_RELIABLE] = report[_b.RELIABLE]
    out[ESTIMATE_STD] = _clip(math.sqrt(max(report[_b.COV_XX] + report[_b.COV_YY], 0.0)) / LENGTH_SCALE, 0.0, 2.0)
    out[CREDIBLE_RADIUS] = _clip(report[_b.RADIUS] / LENGTH_SCALE, 0.0, 2.0)
    out[MODE_MASS] = _clip(report[_b.MODE_MASS], 0.0, 1.0)
    has_second = report[_b.SECOND_MASS] > 0.0
    out[SECOND_MODE_DX] = _clip((report[_b.SECOND_X] - x) / LENGTH_SCALE, -3.0, 3.0) if has_second else 0.0
    out[SECOND_MODE_DY] = _clip((report[_b.SECOND_Y] - y) / LENGTH_SCALE, -3.0, 3.0) if has_second else 0.0
    out[SECOND_MODE_MASS] = _clip(report[_b.SECOND_MASS], 0.0, 1.0)
    out[ENTROPY] = _clip(report[_b.ENTROPY] / ENTROPY_SCALE, -3.0, 1.0)
    # the obstacle slots: the nearest surfaces first (insertion sort of the few obstacles)
    k = obstacles.shape[0]
    n = 0
    for j in range(k):
        if obstacles[j, 2] > 0.0:
            gap = math.hypot(x - obstacles[j, 0], y - obstacles[j, 1]) - obstacles[j, 2]
            slot = n
            while slot > 0:
                prev = order[slot - 1]
                if math.hypot(x - obstacles[prev, 0], y - obstacles[prev, 1]) - obstacles[prev, 2] > gap:
                    order[slot] = prev
                    slot -= 1
                else:
                    break
            order[slot] = j
            n += 1
    for s in range(slots):
        base = OBSTACLES_START + s * SLOT_WIDTH
        if s < n:
            ob = obstacles[order[s]]
            out[base + SLOT_PRESENT] = 1.0
            out[base + SLOT_DX] = _clip((ob[0] - x) / LENGTH_SCALE, -3.0, 3.0)
            out[base + SLOT_DY] = _clip((ob[1] - y) / LENGTH_SCALE, -3.0, 3.0)
            out[base + SLOT_RADIUS] = _clip(ob[2] / LENGTH_SCALE, 0.0, 3.0)
            out[base + SLOT_CLEARANCE] = _clip((math.hypot(x - ob[0], y - ob[1]) - ob[2]) / LENGTH_SCALE, -1.0, 3.0)
            out[base + SLOT_MU] = _clip(math.log10(1.0 + ob[3]), 0.0, 4.0)
        else:
            for c in range(SLOT_WIDTH):
                out[base + c] = 0.0
    t = OBSTACLES_START + slots * SLOT_WIDTH
    out[t] = _clip(1.0 - steps / max_steps, 0.0, 1.0)
    out[t + 1] = phase
