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
enumerates those candidates in a compiled loop over the batch (a general QP solver would pay
its set-up for one small problem per drone, a thousand times a step). A drone at rest pushing straight at an
obstacle would be held there forever; :func:`escape_deadlock` turns such a command aside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import gymnasium as gym
import numba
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


def _settings_array(settings: GuidanceSettings) -> np.ndarray:
    return np.array([settings.max_accel, settings.obstacle_margin, settings.wall_margin, settings.rate, settings.braking])


# The filter runs once per sub-environment and control step, in training and in every evaluation:
# as numpy array code its call overhead alone was ~0.6 ms a step for one drone, so it is compiled.
@numba.njit(cache=True, inline="always")
def _barrier(h: float, approach: float, rate: float, braking: float) -> float:
    """The braking barrier's lower bound on ``n . a`` (before the curvature term) for a gap ``h`` and an approach speed."""
    reach = math.sqrt(2.0 * braking * max(h, _MIN_GAP))  # the fastest approach that braking can still stop
    return braking * approach / reach - rate * (reach - approach)


@numba.njit(cache=True)
def _constraints(state, obstacles, bounds, s):
    """Half-planes ``normal . a >= bound`` of one drone: normals ``[M, 2]``, bounds ``[M]``, which are active ``[M]``."""
    max_accel, obstacle_margin, wall_margin, rate, braking = s[0], s[1], s[2], s[3], s[4]
    px, py, vx, vy = state[0], state[1], state[3], state[4]
    k = obstacles.shape[0]
    normals = np.zeros((k + 8, 2))
    limit = np.empty(k + 8)
    active = np.ones(k + 8, dtype=np.bool_)
    for j in range(k):
        if not obstacles[j, 2] > 0.0:  # an empty slot constrains nothing
            active[j] = False
            limit[j] = 0.0
            continue
        ox, oy = px - obstacles[j, 0], py - obstacles[j, 1]
        distance = max(math.hypot(ox, oy), 1e-6)
        nx, ny = ox / distance, oy / distance
        outward = nx * vx + ny * vy
        across_sq = max(vx * vx + vy * vy - outward * outward, 0.0)
        normals[j, 0], normals[j, 1] = nx, ny
        limit[j] = _barrier(distance - obstacles[j, 2] - obstacle_margin, -outward, rate, braking) - across_sq / distance
    walls = ((1.0, 0.0, px - bounds[0], vx), (-1.0, 0.0, bounds[1] - px, -vx),
             (0.0, 1.0, py - bounds[2], vy), (0.0, -1.0, bounds[3] - py, -vy))  # normal, distance, inward speed
    for w in range(4):
        nx, ny, distance, inward = walls[w]
        normals[k + w, 0], normals[k + w, 1] = nx, ny
        limit[k + w] = _barrier(distance - wall_margin, -inward, rate, braking)
    for w in range(4):  # |a_x|, |a_y| <= max_accel
        nx, ny = walls[w][0], walls[w][1]
        normals[k + 4 + w, 0], normals[k + 4 + w, 1] = nx, ny
        limit[k + 4 + w] = -max_accel
    return normals, limit, active


@numba.njit(cache=True)
def _violation(normals, limit, active, ax, ay):
    worst = -np.inf
    for m in range(len(limit)):
        if active[m]:
            worst = max(worst, limit[m] - (normals[m, 0] * ax + normals[m, 1] * ay))
    return worst


@numba.njit(cache=True, inline="always")
def _better(best, x, y, cx, cy, normals, limit, active):
    """``best`` ``(x, y, score, feasible)`` or the candidate ``(x, y)``, whichever is better; on a tie the earlier."""
    violation = _violation(normals, limit, active, x, y)
    feasible = violation <= 1e-9
    score = (x - cx) ** 2 + (y - cy) ** 2 if feasible else violation  # the closest feasible, else the least violating
    if (feasible and not best[3]) or (feasible == best[3] and score < best[2]):
        return x, y, score, feasible
    return best


@numba.njit(cache=True)
def _filter_one(state, obstacles, bounds, cx, cy, s):
    """The closest acceleration to ``(cx, cy)`` meeting every half-plane, or the least violating candidate.

    The candidates, in a fixed order: the command, its projection on each constraint line, the
    crossing of each pair of lines.
    """
    normals, limit, active = _constraints(state, obstacles, bounds, s)
    m = len(limit)
    best = _better((cx, cy, np.inf, False), cx, cy, cx, cy, normals, limit, active)
    for j in range(m):
        if active[j]:
            shortfall = max(limit[j] - (normals[j, 0] * cx + normals[j, 1] * cy), 0.0)
            best = _better(best, cx + shortfall * normals[j, 0], cy + shortfall * normals[j, 1], cx, cy, normals, limit, active)
    for i in range(m):
        for j in range(i + 1, m):
            det = normals[i, 0] * normals[j, 1] - normals[i, 1] * normals[j, 0]
            if active[i] and active[j] and abs(det) > 1e-9:
                x = (limit[i] * normals[j, 1] - limit[j] * normals[i, 1]) / det
                y = (normals[i, 0] * limit[j] - normals[j, 0] * limit[i]) / det
                best = _better(best, x, y, cx, cy, normals, limit, active)
    return best[0], best[1]


@numba.njit(cache=True)
def _filter_batch(states, obstacles, bounds, commands, s):
    safe = np.empty_like(commands)
    for i in range(len(commands)):
        safe[i, 0], safe[i, 1] = _filter_one(states[i], obstacles[i], bounds[i], commands[i, 0], commands[i, 1], s)
    return safe


@numba.njit(cache=True)
def _escape_batch(states, obstacles, bounds, commands, safe, s):
    out = safe.copy()
    cos, sin = math.cos(math.pi / 3), math.sin(math.pi / 3)
    for i in range(len(commands)):
        cx, cy = commands[i, 0], commands[i, 1]
        strength = math.hypot(cx, cy)
        if not (math.hypot(states[i, 3], states[i, 4]) < 0.3 and strength > 0.25 * s[0]
                and math.hypot(safe[i, 0], safe[i, 1]) < 0.3 * strength):
            continue
        tx, ty = _filter_one(states[i], obstacles[i], bounds[i], cx * cos - cy * sin, cx * sin + cy * cos, s)
        if math.hypot(tx, ty) > math.hypot(safe[i, 0], safe[i, 1]):
            out[i, 0], out[i, 1] = tx, ty
    return out


def _frame_arrays(frame: Frame):
    return (np.ascontiguousarray(frame.state, dtype=np.float64), np.ascontiguousarray(frame.obstacles, dtype=np.float64),
            np.ascontiguousarray(frame.bounds, dtype=np.float64))


def safe_acceleration(frame: Frame, command: np.ndarray, settings: GuidanceSettings = GuidanceSettings()) -> np.ndarray:
    """The acceleration ``[n, 2]`` closest to ``command`` ``[n, 2]`` [m/s^2] that meets every barrier condition.

    When the conditions contradict each other (the drone already too deep, too fast), the
    candidate with the smallest worst violation is taken.
    """
    command = np.ascontiguousarray(np.asarray(command, dtype=np.float64).reshape(-1, 2))
    return _filter_batch(*_frame_arrays(frame), command, _settings_array(settings))


def escape_deadlock(frame: Frame, command: np.ndarray, safe: np.ndarray, settings: GuidanceSettings = GuidanceSettings()) -> np.ndarray:
    """``safe`` ``[n, 2]``, the filtered ``command``, except where the drone is deadlocked.

    A drone at rest (below 0.3 m/s) whose firm command (over a quarter of ``max_accel``) the
    filter cancels to less than 30 % is pushing straight at an obstacle: the classic deadlock of
    a barrier filter, in which it would hover forever. There the command turned by 60 degrees
    counter-clockwise is filtered instead, when that keeps more of it: the drone slides around
    the obstacle, always to the same side.
    """
    command = np.ascontiguousarray(np.asarray(command, dtype=np.float64).reshape(-1, 2))
    safe = np.ascontiguousarray(np.asarray(safe, dtype=np.float64).reshape(-1, 2))
    return _escape_batch(*_frame_arrays(frame), command, safe, _settings_array(settings))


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
