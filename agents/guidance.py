"""The agent's action layer: a commanded planar acceleration, made safe, flown by the PD inner loop.

The PPO policy does not output thrust and moment. It outputs a normalised acceleration command
``c`` in ``[-1, 1]^2`` (``a = max_accel * c``); a safety filter changes it as little as possible
so that the drone keeps out of every obstacle's safety disc and inside the arena, and the
paper's attitude and thrust laws (eqs. 11-13, :func:`baselines.pd.attitude_loop`) turn it into
``[F, M]`` in the environment's own action space. The policy sees the environment's
observation, unchanged; the filter sees every obstacle of the scene (the environment's known
scene, :meth:`~drone_rad_env.DroneRadEnv.known_scene`), also those beyond the observation's
slots: the slots limit the policy's input, never what keeps the drone out of an obstacle.

The filter is a control barrier function on the double integrator ``p'' = a`` with a braking
distance. For an obstacle at distance ``d`` from the drone with safety radius ``R = r + margin``,
``h = d - R``, the speed toward it ``v_n = -h'`` must stay within what braking at ``a_b`` can
still shed before the disc, ``v_n <= sqrt(2 a_b h)``: the barrier ``b = sqrt(2 a_b h) - v_n``
is kept non-negative by ``b' >= -lam b``, which is a half-plane condition on ``a``,
``n . a >= a_b v_n / sqrt(2 a_b h) - |v_t|^2 / d - lam (sqrt(2 a_b h) - v_n)`` (``n`` the unit
vector from the obstacle to the drone, ``v_t`` the velocity across it). Each wall gives the
same with ``n`` its normal. Far from everything the drone may fly as fast as it can; near
something it brakes just in time. The closest acceleration to the command that meets every
condition and the acceleration limits is the solution of a 2-D quadratic program; it lies at the
command, on one constraint line, or at the crossing of two, so :func:`safe_acceleration`
enumerates those candidates for the whole batch at once (a general QP solver would solve one
small problem per call, a thousand times a step). A drone at rest pushing straight at an
obstacle would be held there forever; :func:`escape_deadlock` turns such a command aside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from itertools import combinations

import gymnasium as gym
import numpy as np

from baselines.pd import PDGains, attitude_loop
from drone_rad_env.interface import EnvView, Frame
from drone_rad_env.simulation import control_to_action

__all__ = ["GuidanceSettings", "GuidanceLayer", "GuidanceWrapper", "GuidanceVectorWrapper", "escape_deadlock",
           "safe_acceleration"]

_MIN_GAP = 1e-3  # [m] the barrier's distance is floored here, where its square root would be singular


@dataclass(frozen=True)
class GuidanceSettings:
    """The action layer's settings.

    Args:
        max_accel: acceleration [m/s^2] of a full command on each axis.
        obstacle_margin: safety margin [m] around each obstacle's surface.
        wall_margin: safety margin [m] inside the walls, above the ground, below the ceiling.
        rate: the barrier's rate ``lam`` [1/s].
        braking: the deceleration ``a_b`` [m/s^2] the barrier counts on to stop before a disc or a wall.
        safety: False turns the filter off (the command is flown as is).
    """

    max_accel: float = 5.0
    obstacle_margin: float = 0.5
    wall_margin: float = 0.5
    rate: float = 2.0
    braking: float = 3.0
    safety: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "safety":
                if not isinstance(value, (bool, np.bool_)):
                    raise ValueError(f"GuidanceSettings.safety must be a bool, got {value!r}")
            elif isinstance(value, (bool, np.bool_)) or not (isinstance(value, (int, float, np.integer, np.floating))
                                                             and math.isfinite(value) and value > 0):
                raise ValueError(f"GuidanceSettings.{f.name} must be a finite positive number, got {value!r}")


def _barrier(h: np.ndarray, approach: np.ndarray, settings: GuidanceSettings) -> np.ndarray:
    """The braking barrier's lower bound on ``n . a`` (before the curvature term) for gaps ``h`` and approach speeds."""
    gap = np.maximum(h, _MIN_GAP)
    reach = np.sqrt(2.0 * settings.braking * gap)  # the fastest approach that braking can still stop
    return settings.braking * approach / reach - settings.rate * (reach - approach)


def _constraints(frame: Frame, settings: GuidanceSettings) -> tuple[np.ndarray, np.ndarray]:
    """Half-planes ``normal . a >= bound``: normals ``[n, M, 2]`` and bounds ``[n, M]``."""
    position, velocity = frame.state[:, 0:2], frame.state[:, 3:5]
    normals, bounds = [], []
    for k in range(frame.obstacles.shape[1]):
        offset = position - frame.obstacles[:, k, 0:2]
        distance = np.maximum(np.linalg.norm(offset, axis=1), 1e-6)
        normal = offset / distance[:, None]
        h = distance - frame.obstacles[:, k, 2] - settings.obstacle_margin
        outward = np.sum(normal * velocity, axis=1)
        across_sq = np.maximum(np.sum(velocity * velocity, axis=1) - outward * outward, 0.0)
        bound = _barrier(h, -outward, settings) - across_sq / distance
        present = frame.obstacle_present[:, k]
        normals.append(np.where(present[:, None], normal, 0.0))
        bounds.append(np.where(present, bound, -np.inf))  # an empty slot constrains nothing
    margin = settings.wall_margin
    walls = (  # normal, distance to the wall, velocity toward the inside
        ((1.0, 0.0), position[:, 0] - frame.bounds[:, 0], velocity[:, 0]),
        ((-1.0, 0.0), frame.bounds[:, 1] - position[:, 0], -velocity[:, 0]),
        ((0.0, 1.0), position[:, 1] - frame.bounds[:, 2], velocity[:, 1]),
        ((0.0, -1.0), frame.bounds[:, 3] - position[:, 1], -velocity[:, 1]),
    )
    for normal, distance, inward in walls:
        normals.append(np.broadcast_to(np.array(normal), position.shape))
        bounds.append(_barrier(distance - margin, -inward, settings))
    limit = settings.max_accel
    for normal in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):  # |a_x|, |a_y| <= max_accel
        normals.append(np.broadcast_to(np.array(normal), position.shape))
        bounds.append(np.full(len(position), -limit))
    return np.stack(normals, axis=1), np.stack(bounds, axis=1)


def safe_acceleration(frame: Frame, command: np.ndarray, settings: GuidanceSettings = GuidanceSettings()) -> np.ndarray:
    """The acceleration ``[n, 2]`` closest to ``command`` ``[n, 2]`` [m/s^2] that meets every barrier condition.

    When the conditions contradict each other (the drone already too deep, too fast), the
    candidate with the smallest worst violation is taken.
    """
    normals, bounds = _constraints(frame, settings)
    n, m = bounds.shape
    active = np.isfinite(bounds)
    bounds = np.where(active, bounds, -1e12)  # an empty obstacle slot: a half-plane that holds everywhere
    # the command projected onto each constraint line
    shortfall = np.maximum(bounds - np.einsum("nmd,nd->nm", normals, command), 0.0)
    projected = command[:, None, :] + shortfall[..., None] * normals
    # the crossing of every pair of constraint lines
    first, second = _pairs(m)
    a, b = normals[:, first], normals[:, second]
    ba, bb = bounds[:, first], bounds[:, second]
    det = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    ok = (np.abs(det) > 1e-9) & active[:, first] & active[:, second]
    safe_det = np.where(ok, det, 1.0)
    crossing = np.stack([(ba * b[..., 1] - bb * a[..., 1]) / safe_det, (a[..., 0] * bb - b[..., 0] * ba) / safe_det], axis=-1)
    crossing = np.where(ok[..., None], crossing, command[:, None, :])
    candidates = np.concatenate([command[:, None, :], projected, crossing], axis=1)  # [n, C, 2]
    violation = np.max(bounds[:, None, :] - np.einsum("ncd,nmd->ncm", candidates, normals), axis=2)
    feasible = violation <= 1e-9
    distance = np.sum((candidates - command[:, None, :]) ** 2, axis=2)
    score = np.where(feasible, distance, np.inf)
    fallback = ~feasible.any(axis=1)
    score[fallback] = violation[fallback]
    return candidates[np.arange(n), np.argmin(score, axis=1)]


def escape_deadlock(frame: Frame, command: np.ndarray, safe: np.ndarray, settings: GuidanceSettings = GuidanceSettings()) -> np.ndarray:
    """``safe`` ``[n, 2]``, the filtered ``command``, except where the drone is deadlocked.

    A drone at rest (below 0.3 m/s) whose firm command (over a quarter of ``max_accel``) the
    filter cancels to less than 30 % is pushing straight at an obstacle: the classic deadlock of
    a barrier filter, in which it would hover forever. There the command turned by 60 degrees
    counter-clockwise is filtered instead, when that keeps more of it: the drone slides around
    the obstacle, always to the same side.
    """
    speed = np.hypot(frame.state[:, 3], frame.state[:, 4])
    strength = np.hypot(command[:, 0], command[:, 1])
    stuck = np.flatnonzero((speed < 0.3) & (strength > 0.25 * settings.max_accel)
                           & (np.hypot(safe[:, 0], safe[:, 1]) < 0.3 * strength))
    if stuck.size == 0:
        return safe
    cos, sin = math.cos(math.pi / 3), math.sin(math.pi / 3)
    turned = command[stuck] @ np.array([[cos, sin], [-sin, cos]])
    turned_safe = safe_acceleration(frame.rows(stuck), turned, settings)
    better = np.hypot(turned_safe[:, 0], turned_safe[:, 1]) > np.hypot(safe[stuck, 0], safe[stuck, 1])
    safe = safe.copy()
    safe[stuck[better]] = turned_safe[better]
    return safe


_PAIRS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    if m not in _PAIRS:
        pairs = np.array(list(combinations(range(m), 2)), dtype=np.int64).reshape(-1, 2)
        _PAIRS[m] = (pairs[:, 0], pairs[:, 1])
    return _PAIRS[m]


class GuidanceLayer:
    """Commands in ``[-1, 1]^2`` to environment actions, for a batch of observations.

    Args:
        env: the DroneRad environment (scalar, vector, wrapped, or an SB3 VecEnv over one); its
            configuration, observation layout and known scene are read.
        settings: the layer's settings.
        gains: the PD inner loop's gains.
    """

    def __init__(self, env, settings: GuidanceSettings | None = None, gains: PDGains | None = None):
        self.view = EnvView(env)
        self.config, self.layout = self.view.config, self.view.layout
        self.settings = GuidanceSettings() if settings is None else settings
        if not isinstance(self.settings, GuidanceSettings):
            raise ValueError(f"settings must be a GuidanceSettings, got {type(self.settings).__name__}")
        self.gains = PDGains() if gains is None else gains

    def act(self, observation: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Environment actions ``[n, 2]`` for observations ``[n, D]`` and commands ``[n, 2]``."""
        frame = self.view.frame(observation)
        accel = self.settings.max_accel * np.clip(np.asarray(command, dtype=np.float64).reshape(-1, 2), -1.0, 1.0)
        if self.settings.safety:
            accel = escape_deadlock(frame, accel, safe_acceleration(frame, accel, self.settings), self.settings)
        control = attitude_loop(frame.state, accel, self.config.params, self.gains)
        return control_to_action(control, self.config.params).astype(np.float32)


class _GuidedSteps:
    """What both wrappers share: the layer turns each command into thrust and moment from the
    latest observation, which it needs and the env's ``step`` does not pass."""

    def __init__(self, env, settings: GuidanceSettings | None = None):
        super().__init__(env)
        self.layer = GuidanceLayer(env, settings)
        self._last_obs: np.ndarray | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._last_obs = obs
        return obs, info

    def step(self, action):
        if self._last_obs is None:
            raise RuntimeError("call reset() before step()")
        env_action = self.layer.act(self._last_obs, action)
        obs, reward, terminated, truncated, info = self.env.step(env_action.reshape(np.shape(self._last_obs)[:-1] + (2,)))
        self._last_obs = obs
        return obs, reward, terminated, truncated, info


class GuidanceWrapper(_GuidedSteps, gym.Wrapper):
    """A scalar DroneRad env whose actions are the :class:`GuidanceLayer`'s commands (``settings``)."""


class GuidanceVectorWrapper(_GuidedSteps, gym.vector.VectorWrapper):
    """The vector-env form of :class:`GuidanceWrapper`."""
