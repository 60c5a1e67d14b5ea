"""The agent's action layer: a commanded planar acceleration, made safe, flown by the PD inner loop.

The PPO policy does not output thrust and moment. It outputs a normalised acceleration command
``c`` in ``[-1, 1]^2`` (``a = max_accel * c``); a safety filter changes it as little as possible
so that the drone keeps out of every obstacle's safety disc and inside the arena, a shield
checks it on the true dynamics, and the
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
its set-up for one small problem per drone, a thousand times a step). A drone at rest pushing
straight at an obstacle would be held there forever; :func:`escape_deadlock` turns such a
command aside.

The barrier shapes the command, but it reasons on a double integrator, and the drone is not
one: its horizontal acceleration follows the tilt, which the attitude loop takes a few tenths
of a second to turn, so a command that reverses too late still carries the drone into a wall.
The last stage is therefore a *shield* that checks the real thing: from the drone's state it
flies the environment's own dynamics (RK4, the control period, the same attitude law) one step
under the filtered command and then under a backup that brakes to rest (``a = -k v``), and
flies the command only if that backup flight keeps ``shield_margin`` from every obstacle and
wall and comes to rest within ``shield_horizon``; otherwise a blend of the command with the
backup's, or the backup itself. Since the backup was checked safe from the state the previous
step led to, one always exists: the drone is kept clear whatever the policy commands, which
the tests check with random full-scale commands.

Braking straight on fails where a planner's way turns round an obstacle at speed. The goal
layer's shield therefore also flies its expert's control if following the expert's plan for
``shield_follow`` seconds, then braking, stays clear and comes to rest. That flight, once
checked, is the drone's committed backup: when nothing passes at a later step, the drone flies
the committed plan on (the plan the check followed, kept when the expert replans), then
brakes. Both continue a flight checked from the state they start in, so one backup still
always exists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import gymnasium as gym
import numba
import numpy as np

from baselines.ilqr_expert import ILQRExpert, tracked_control
from baselines.info_expert import InfoExpert
from baselines.pd import PDGains, attitude_control, attitude_loop
from drone_rad_env.interface import EnvView, Frame
from drone_rad_env.dynamics import rk4_step
from drone_rad_env.simulation import action_to_control, control_to_action
from drone_rad_env.validation import finite_number, number_fields

__all__ = ["GuidanceSettings", "GuidanceLayer", "GoalLayer", "GuidanceWrapper", "GuidanceVectorWrapper", "GOAL_EXPERTS", "LAYERS",
           "chase_acceleration", "escape_deadlock", "make_layer", "safe_acceleration"]

_MIN_GAP = 1e-3  # [m] the barrier's distance is floored here, where its square root would be singular
_MAX_FOLLOW = 10.0  # [s] the longest plan-following a shield's check flies (twice the paper's 5 s plan)


LAYERS = ("acceleration", "goal")
"""What a policy's command is: an acceleration (:class:`GuidanceLayer`) or a goal's offset (:class:`GoalLayer`)."""

GOAL_EXPERTS = ("ilqr", "info")
"""Whose goal the goal layer's command moves: the iLQR expert's (the paper's loop) or the InfoExpert's."""


@dataclass(frozen=True)
class GuidanceSettings:
    """The action layer's settings.

    Args:
        max_accel: acceleration [m/s^2] of a full command on each axis.
        obstacle_margin: safety margin [m] around each obstacle's surface.
        wall_margin: safety margin [m] inside the walls, above the ground, below the ceiling.
        rate: the barrier's rate ``lam`` [1/s].
        braking: the deceleration ``a_b`` [m/s^2] the barrier counts on to stop before a disc or a wall.
        shield_margin: the shield's clearance [m]: the drone's centre this far outside every
            obstacle and inside the walls, at every step of the backup flight.
        shield_horizon: how long [s] the backup flight is checked; the drone must be at rest by then.
        backup_gain: the backup's braking law ``a = -k v`` [1/s] (saturated at ``max_accel``).
        shield_follow: with the goal layer, how long [s] the shield may follow the expert's plan
            before its backup brakes, where braking at once fails (0: braking alone; at most
            10 s; rounded to whole control periods).
        residual: the command is a correction added to a chase of the belief's estimate
            (:func:`chase_acceleration`) instead of the whole acceleration.
        chase_braking: the deceleration [m/s^2] the chase plans its approach speed with.
        chase_speed: the chase's top speed [m/s].
        chase_gain: how fast [1/s] the chase closes on its desired velocity.
        chase_lag: the chase starts braking this much [s] of its approach speed earlier: the
            drone's acceleration follows the commanded tilt a few tenths of a second late.
        chase_stiffness: near the estimate the chase's speed is at most this times the distance
            [1/s], so that it settles instead of chattering about the square root's steep end
            (None: no such limit).
        max_tilt: the attitude law's bound [rad] on the commanded roll, which bounds the
            horizontal acceleration the drone can fly (``g tan(max_tilt)``).
        attitude_kp, attitude_kv: the attitude law's stiffness [1/s^2] and damping [1/s]
            (:class:`~baselines.pd.PDGains`' ``kp_theta``, ``kv_theta``).
        safety: False turns the filter and the shield off (the command is flown as is).
        layer: ``"acceleration"``: the command is an acceleration (:class:`GuidanceLayer`);
            ``"goal"``: the command moves an expert's goal (:class:`GoalLayer`, ``goal_expert``).
        goal_reach: with the goal layer, how far [m] a full command moves the goal on each axis,
            at most: on each axis never farther than the belief's 90 % credible radius, so that a
            tight belief is flown to as the iLQR expert flies to it.
        goal_expert: with the goal layer, the expert whose goal the command moves and who flies
            it (:data:`GOAL_EXPERTS`): ``"ilqr"`` (its estimate, or the sweep's waypoint) or
            ``"info"`` (the point where a reading tells the most, then the estimate); a zero
            command flies as that expert does.
    """

    max_accel: float = 5.0
    obstacle_margin: float = 0.5
    wall_margin: float = 0.5
    rate: float = 2.0
    braking: float = 3.0
    shield_margin: float = 0.25
    shield_horizon: float = 2.5
    backup_gain: float = 3.0
    shield_follow: float = 2.0
    residual: bool = False
    chase_braking: float = 2.5
    chase_speed: float = 6.0
    chase_gain: float = 5.0
    chase_lag: float = 0.0
    chase_stiffness: float | None = None
    max_tilt: float = PDGains.max_tilt
    attitude_kp: float = PDGains.kp_theta
    attitude_kv: float = PDGains.kv_theta
    safety: bool = True
    layer: str = "acceleration"
    goal_reach: float = 4.0
    goal_expert: str = "ilqr"

    def __post_init__(self) -> None:
        for name in ("residual", "safety"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"GuidanceSettings.{name} must be a bool, got {getattr(self, name)!r}")
        if self.layer not in LAYERS:
            raise ValueError(f"GuidanceSettings.layer must be one of {list(LAYERS)}, got {self.layer!r}")
        if self.goal_expert not in GOAL_EXPERTS:
            raise ValueError(f"GuidanceSettings.goal_expert must be one of {list(GOAL_EXPERTS)}, got {self.goal_expert!r}")
        number_fields(self, skip=("residual", "safety", "chase_stiffness", "layer", "goal_expert"), chase_lag=0.0, shield_follow=0.0)
        if self.max_tilt >= 0.5 * math.pi:
            raise ValueError(f"GuidanceSettings.max_tilt must be below pi/2 rad (a roll of pi/2 holds no weight up), "
                             f"got {self.max_tilt}")
        if self.shield_follow > _MAX_FOLLOW:
            raise ValueError(f"GuidanceSettings.shield_follow must be at most {_MAX_FOLLOW} s (past a plan's end the "
                             f"expert holds it: following longer checks nothing more), got {self.shield_follow}")
        if self.chase_stiffness is not None:
            object.__setattr__(self, "chase_stiffness",
                               finite_number(self.chase_stiffness, "GuidanceSettings.chase_stiffness", low=0.0, strict=True))

    @classmethod
    def from_mapping(cls, values: Any) -> GuidanceSettings:
        """The settings of a configuration's ``guidance`` section (a mapping, or None for the
        defaults): training, loading and RLlib read it alike; unknown keys are named."""
        values = {} if values is None else values
        if not isinstance(values, dict):
            raise ValueError(f"'guidance' must be a mapping of the action layer's settings, got {values!r}")
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(f"unknown guidance settings {unknown}; they are {sorted(known)}")
        return cls(**values)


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
        # turn away from the nearest obstacle: the side where the turned command leans out of it
        # (counter-clockwise on a tie, e.g. a command straight at its centre, or no obstacle)
        nx = ny = 0.0
        nearest = np.inf
        for j in range(obstacles.shape[1]):
            if obstacles[i, j, 2] > 0.0:
                ox, oy = states[i, 0] - obstacles[i, j, 0], states[i, 1] - obstacles[i, j, 1]
                distance = max(math.hypot(ox, oy), 1e-6)
                if distance - obstacles[i, j, 2] < nearest:
                    nearest, nx, ny = distance - obstacles[i, j, 2], ox / distance, oy / distance
        ccw_x, ccw_y = cx * cos - cy * sin, cx * sin + cy * cos
        cw_x, cw_y = cx * cos + cy * sin, -cx * sin + cy * cos
        if nx * cw_x + ny * cw_y > nx * ccw_x + ny * ccw_y + 1e-9:
            ccw_x, ccw_y = cw_x, cw_y
        tx, ty = _filter_one(states[i], obstacles[i], bounds[i], ccw_x, ccw_y, s)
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
    is filtered instead, when that keeps more of it: the drone slides around the nearest
    obstacle on the side the command leans to (counter-clockwise when it points at the centre).
    """
    command = np.ascontiguousarray(np.asarray(command, dtype=np.float64).reshape(-1, 2))
    safe = np.ascontiguousarray(np.asarray(safe, dtype=np.float64).reshape(-1, 2))
    return _escape_batch(*_frame_arrays(frame), command, safe, _settings_array(settings))


_CHASE_SLACK = 0.2  # [m] the chase plans to stop this short of the estimate, inside the capture radius


def chase_acceleration(frame: Frame, settings: GuidanceSettings = GuidanceSettings()) -> np.ndarray:
    """The chase of the belief's estimate ``[n, 2]`` [m/s^2]: the base a residual command corrects.

    The desired velocity points at the estimate, or past the first obstacle in the way along
    its tangent, with the speed from which braking at ``chase_braking`` stops at the estimate
    (at most ``chase_speed``), ``sqrt(2 a (d - slack - lag v))`` with ``v`` the speed toward it
    (and at most ``chase_stiffness * d``); the chase closes on it at
    ``chase_gain``. Where the belief is tight this flies the drone to the
    source about as fast as the drone can stop there; where it is not, the policy's correction
    decides where to measure.
    """
    position = frame.state[:, 0:2]
    waypoint = _detour(position, frame.estimate, frame.obstacles, settings.obstacle_margin, _DETOUR_CLEARANCE)
    offset = waypoint - position
    leg = np.linalg.norm(offset, axis=1, keepdims=True)
    remaining = leg + np.linalg.norm(frame.estimate - waypoint, axis=1, keepdims=True)
    room = remaining - _CHASE_SLACK
    if settings.chase_lag > 0.0:
        toward = np.sum(frame.state[:, 3:5] * offset, axis=1, keepdims=True) / np.maximum(leg, 1e-9)
        room = room - settings.chase_lag * np.maximum(toward, 0.0)
    speed = np.minimum(np.sqrt(2.0 * settings.chase_braking * np.maximum(room, 0.0)), settings.chase_speed)
    if settings.chase_stiffness is not None:
        speed = np.minimum(speed, settings.chase_stiffness * remaining)
    desired = speed * offset / np.maximum(leg, 1e-9)
    return np.clip(settings.chase_gain * (desired - frame.state[:, 3:5]), -settings.max_accel, settings.max_accel)


_DETOUR_CLEARANCE = 0.3  # [m] the detour's tangent passes this far outside an obstacle's safety disc


def _detour(position: np.ndarray, goal: np.ndarray, obstacles: np.ndarray, margin: float, clearance: float) -> np.ndarray:
    """Where to head for ``goal`` ``[n, 2]``: the goal, or, when the straight way crosses an
    obstacle's safety disc (its radius plus ``margin``), the tangent point of the first such disc,
    grown by ``clearance``, on the side nearer the straight way (a one-step visibility graph).

    Both discs shrink to leave the goal outside them: a goal beside an obstacle (an estimate
    often is) is reached, not circled; the barrier filter keeps the drone clear of the rest."""
    n = len(position)
    way = goal - position
    length = np.maximum(np.linalg.norm(way, axis=1), 1e-9)
    along = way / length[:, None]
    centre = obstacles[..., 0:2]  # [n, K, 2]
    present = obstacles[..., 2] > 0
    room = 0.999 * np.linalg.norm(centre - goal[:, None, :], axis=2)  # the goal stays outside every disc
    safety = np.where(present, np.minimum(obstacles[..., 2] + margin, room), 0.0)  # [n, K]
    rel = centre - position[:, None, :]
    t = np.einsum("nkd,nd->nk", rel, along)  # how far along the way each centre lies
    miss = np.abs(rel[..., 0] * along[:, None, 1] - rel[..., 1] * along[:, None, 0])  # its distance from the way
    blocks = present & (miss < safety) & (t > 0) & (t - np.sqrt(np.maximum(safety**2 - miss**2, 0.0)) < length[:, None])
    if not blocks.any():
        return goal
    first = np.argmin(np.where(blocks, t, np.inf), axis=1)
    rows = np.arange(n)
    c = rel[rows, first]  # the first blocking disc's centre, relative to the drone
    r = np.minimum(obstacles[rows, first, 2] + margin + clearance, room[rows, first])
    d = np.maximum(np.linalg.norm(c, axis=1), 1e-9)
    # the tangent from the drone: at angle asin(r / d) off the line to the centre (across it when inside)
    half = np.arcsin(np.clip(r / d, 0.0, 1.0))
    side = np.sign(c[:, 0] * along[:, 1] - c[:, 1] * along[:, 0])  # pass on the side the way already leans to
    side = np.where(side == 0, 1.0, side)
    angle = np.arctan2(c[:, 1], c[:, 0]) + side * half
    reach = np.sqrt(np.maximum(d * d - r * r, 0.0)) + 1e-3
    tangent = position + reach[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return np.where(blocks.any(axis=1)[:, None], tangent, goal)


_STOPPED = 0.3  # [m/s] the speed below which the backup flight counts as at rest
_BLENDS = (1.0, 0.5, 0.25)  # shares of the filtered command tried before the bare backup


@numba.njit(cache=True, inline="always")
def _backup_accel(state, gain, limit):
    """The backup's braking command: ``-k v`` on each axis, saturated."""
    return min(max(-gain * state[3], -limit), limit), min(max(-gain * state[4], -limit), limit)


@numba.njit(cache=True, inline="always")
def _clearance(x0, y0, state, obstacles, bounds):
    """How far [m] a step from ``(x0, y0)`` to ``state`` passes from the nearest obstacle surface
    (the nearest point of its straight segment, as the environment judges a collision) or ends
    from the nearest wall (negative inside)."""
    x, y = state[0], state[1]
    clearance = min(x - bounds[0], bounds[1] - x, y - bounds[2], bounds[3] - y)
    dx, dy = x - x0, y - y0
    length_sq = dx * dx + dy * dy
    for j in range(obstacles.shape[0]):
        if obstacles[j, 2] > 0.0:
            ox, oy = obstacles[j, 0] - x0, obstacles[j, 1] - y0
            t = min(max((ox * dx + oy * dy) / length_sq, 0.0), 1.0) if length_sq > 0.0 else 1.0
            clearance = min(clearance, math.hypot(ox - t * dx, oy - t * dy) - obstacles[j, 2])
    return clearance


@numba.njit(cache=True)
def _away(state, obstacles, bounds):
    """The unit vector from the nearest wall or obstacle surface toward the drone (its outward normal)."""
    x, y = state[0], state[1]
    walls = ((x - bounds[0], 1.0, 0.0), (bounds[1] - x, -1.0, 0.0), (y - bounds[2], 0.0, 1.0), (bounds[3] - y, 0.0, -1.0))
    nearest, nx, ny = walls[0]
    for w in range(1, 4):
        if walls[w][0] < nearest:
            nearest, nx, ny = walls[w]
    for j in range(obstacles.shape[0]):
        if obstacles[j, 2] > 0.0:
            ox, oy = x - obstacles[j, 0], y - obstacles[j, 1]
            distance = max(math.hypot(ox, oy), 1e-9)
            if distance - obstacles[j, 2] < nearest:
                nearest, nx, ny = distance - obstacles[j, 2], ox / distance, oy / distance
    return nx, ny


@numba.njit(cache=True, inline="always")
def _flown_control(state, ax, ay, p, gains, low, high):
    """Thrust and moment of the attitude law for ``(ax, ay)``, clipped to what the env flies."""
    thrust, moment = attitude_control(state, ax, ay, p, gains)
    return min(max(thrust, low[0]), high[0]), min(max(moment, low[1]), high[1])


@numba.njit(cache=True, inline="always")
def _flight_clear(state, thrust, moment, step, follow, plan_states, plan_controls, plan_gains, hold, hover_thrust, held,
                  obstacles, bounds, required, p, gains, low, high, dt, substeps, horizon, backup_gain, max_accel, trial,
                  trial_held):
    """Whether flying ``(thrust, moment)`` for one step from ``state``, then the expert's plan from
    control step ``step`` for ``follow`` steps (its held control ``held`` carried on; none when
    ``follow`` is 0), then the backup (braking to rest) for ``horizon - 1`` steps keeps
    ``required`` from every wall and obstacle surface and ends at rest (the flight is left in
    ``trial``)."""
    trial[:] = state
    trial_held[:] = held
    rk4_step(trial, thrust, moment, dt, substeps, p, trial)
    ok = _clearance(state[0], state[1], trial, obstacles, bounds) >= required
    k = 0
    while ok and k < follow + horizon - 1:
        if k < follow:
            f, m = tracked_control(trial, step + k, plan_states, plan_controls, plan_gains, hold, hover_thrust, trial_held, low, high)
        else:
            cx, cy = _backup_accel(trial, backup_gain, max_accel)
            f, m = _flown_control(trial, cx, cy, p, gains, low, high)
        x0, y0 = trial[0], trial[1]
        rk4_step(trial, f, m, dt, substeps, p, trial)
        ok = _clearance(x0, y0, trial, obstacles, bounds) >= required
        k += 1
    return ok and math.hypot(trial[3], trial[4]) <= _STOPPED


@numba.njit(cache=True, inline="always")
def _braking_clear(state, thrust, moment, obstacles, bounds, required, p, gains, low, high, dt, substeps, horizon,
                   backup_gain, max_accel, trial, no_plan):
    """:func:`_flight_clear` with braking alone after the first step (``no_plan``: the unread
    plan's placeholders ``(states, controls, gains, held)``)."""
    return _flight_clear(state, thrust, moment, 0, 0, no_plan[0], no_plan[1], no_plan[2], 1, 0.0, no_plan[3], obstacles,
                         bounds, required, p, gains, low, high, dt, substeps, horizon, backup_gain, max_accel, trial,
                         no_plan[3])


@numba.njit(cache=True)
def _shield_batch(states, obstacles, bounds, commands, given_controls, p, gains, low, high, dt, substeps, horizon, margin,
                  backup_gain, max_accel, blends, controls, plans, plan_states, plan_controls, plan_gains, plan_steps,
                  plan_held, hold, hover_thrust, follow, committed, commit_states, commit_controls, commit_gains,
                  commit_steps, commit_held):
    """Thrust and moment ``controls`` ``[n, 2]`` for the commands ``commands`` ``[n, 2]`` (accelerations,
    or with ``given_controls`` thrust and moment themselves), each flown only if braking from the
    state it leads to (the backup) stays clear and comes to rest. Clear is ``margin`` from every
    wall and obstacle surface, or, for a drone already closer (a start on the ground), no closer
    than it is.

    The check flies the true dynamics (RK4, the env's control period and substeps) one step
    under the candidate and ``horizon - 1`` steps under the backup. The candidates are the
    command, then blends of it with the backup's (``blends``), then the backup alone,
    which is flown when nothing passes. With ``given_controls``, a drone nearly at rest whose
    command and blends all fail first tries to back away from the nearest surface (at half
    ``max_accel``): a planner whose way round an obstacle grazes it would otherwise be held
    there, braking, for ever (the acceleration layer's barrier turns such a command aside
    before the shield, :func:`escape_deadlock`). Returns how many rows were changed.

    With ``plans`` (the goal layer: the command is the iLQR expert's control), a command whose
    braking fails is also flown if the expert's plan, followed for ``follow`` steps from there
    (``plan_steps`` the plan's next control step, ``plan_held`` the held control), then the
    backup, stays clear and comes to rest: braking straight on fails where a plan turns round
    an obstacle. That flight, once checked, is the row's committed backup (``committed`` its
    steps of plan left, the plan copied into ``commit_*``): when nothing passes at a later step,
    the drone flies the committed plan on, then brakes, which was checked safe from the state it
    is now in. A command passed by braking commits braking (``committed`` 0).
    """
    trial = np.empty(6)
    trial_held = np.empty(2)
    no_plan = (np.zeros((2, 6)), np.zeros((1, 2)), np.zeros((1, 2, 6)), np.zeros(2))  # what braking alone does not read
    changed = 0
    for i in range(states.shape[0]):
        state = states[i]
        # a drone already closer than the margin (a start on the ground) must not get closer still
        required = min(margin, _clearance(state[0], state[1], state, obstacles[i], bounds[i]))
        bx, by = _backup_accel(state, backup_gain, max_accel)
        backup_thrust, backup_moment = _flown_control(state, bx, by, p, gains, low, high)
        thrust, moment = 0.0, 0.0
        passed = False
        for b in range(len(blends)):
            w = blends[b]
            if given_controls:
                thrust = w * commands[i, 0] + (1.0 - w) * backup_thrust
                moment = w * commands[i, 1] + (1.0 - w) * backup_moment
            else:
                ax, ay = w * commands[i, 0] + (1.0 - w) * bx, w * commands[i, 1] + (1.0 - w) * by
                thrust, moment = _flown_control(state, ax, ay, p, gains, low, high)
            if _braking_clear(state, thrust, moment, obstacles[i], bounds[i], required, p, gains, low, high, dt, substeps,
                              horizon, backup_gain, max_accel, trial, no_plan):
                passed = True
                break
        planned = False
        if plans and follow > 0 and not (passed and b == 0):  # the command itself, followed by its plan
            if _flight_clear(state, commands[i, 0], commands[i, 1], plan_steps[i], follow, plan_states[i],
                             plan_controls[i], plan_gains[i], hold, hover_thrust, plan_held[i], obstacles[i], bounds[i],
                             required, p, gains, low, high, dt, substeps, horizon, backup_gain, max_accel, trial,
                             trial_held):
                thrust, moment = commands[i, 0], commands[i, 1]
                passed, planned, b = True, True, 0
                committed[i] = follow
                commit_states[i], commit_controls[i], commit_gains[i] = plan_states[i], plan_controls[i], plan_gains[i]
                commit_steps[i] = plan_steps[i]
                commit_held[i] = plan_held[i]
        if not passed and given_controls and math.hypot(state[3], state[4]) < _STOPPED:
            nx, ny = _away(state, obstacles[i], bounds[i])
            thrust, moment = _flown_control(state, bx + 0.5 * max_accel * nx, by + 0.5 * max_accel * ny, p, gains, low, high)
            passed = _braking_clear(state, thrust, moment, obstacles[i], bounds[i], required, p, gains, low, high, dt,
                                    substeps, horizon, backup_gain, max_accel, trial, no_plan)
            b = 1  # (a change of the command)
        if not passed and plans and committed[i] > 0:  # the committed plan, checked at an earlier step
            thrust, moment = tracked_control(state, commit_steps[i], commit_states[i], commit_controls[i], commit_gains[i], hold,
                                    hover_thrust, commit_held[i], low, high)
            commit_steps[i] += 1
            committed[i] -= 1
        elif not passed:
            thrust, moment = backup_thrust, backup_moment
            if plans:
                committed[i] = 0
        elif plans and not planned:
            committed[i] = 0  # braking from here was checked
        if not (passed and b == 0):
            changed += 1
        controls[i, 0], controls[i, 1] = thrust, moment
    return changed


class _Shielded:
    """What both layers share: the environment's view and the shield on the true dynamics."""

    def __init__(self, env, settings: GuidanceSettings | None, gains: PDGains | None):
        self.view = EnvView(env)
        self.config, self.layout = self.view.config, self.view.layout
        self.settings = GuidanceSettings() if settings is None else settings
        if not isinstance(self.settings, GuidanceSettings):
            raise ValueError(f"settings must be a GuidanceSettings, got {type(self.settings).__name__}")
        s = self.settings
        if gains is not None and not isinstance(gains, PDGains):
            raise ValueError(f"gains must be a PDGains, got {type(gains).__name__}")
        self.gains = PDGains(max_tilt=s.max_tilt, kp_theta=s.attitude_kp, kv_theta=s.attitude_kv) if gains is None else gains
        self._horizon = max(int(math.ceil(self.settings.shield_horizon / self.config.control_period - 1e-9)), 1)
        params = self.config.params
        # what the compiled filter and shield take, fixed for the layer's life
        self._settings_array, self._params_array, self._gains_array = _settings_array(s), params.as_array(), self.gains.attitude_array()
        self._low, self._high = action_to_control(-np.ones(2), params), action_to_control(np.ones(2), params)  # what the env flies
        self._blends = np.array(_BLENDS)
        self.shielded = 0  # how many commands the shield has changed

    def _shield(self, states, obstacles, bounds, commands: np.ndarray, given_controls: bool, plans=None) -> np.ndarray:
        """Environment actions for ``commands`` (accelerations, or thrust and moment), shielded;
        ``plans``: the goal layer's :class:`_Plans`, whose plans a command may follow."""
        control = np.empty_like(commands)
        p = _NO_PLANS if plans is None else plans
        self.shielded += _shield_batch(
            states, obstacles, bounds, np.ascontiguousarray(commands), given_controls, self._params_array, self._gains_array,
            self._low, self._high, self.config.control_period, self.config.physics_substeps, self._horizon,
            self.settings.shield_margin, self.settings.backup_gain, self.settings.max_accel, self._blends, control,
            plans is not None, p.states, p.controls, p.gains, p.steps, p.held, p.hold, p.hover_thrust, p.follow,
            p.committed, p.commit_states, p.commit_controls, p.commit_gains, p.commit_steps, p.commit_held)
        return control_to_action(control, self.config.params).astype(np.float32)


class _Plans:
    """The iLQR expert's plans as the shield reads them, one row per slot, and each row's
    committed backup (:func:`_shield_batch`): the plan a checked flight follows, and its steps left."""

    def __init__(self, n: int, horizon: int, hold: int, hover_thrust: float, follow: int):
        self.hold, self.hover_thrust, self.follow = hold, hover_thrust, follow
        self.states, self.controls, self.gains = np.zeros((n, horizon + 1, 6)), np.zeros((n, horizon, 2)), np.zeros((n, horizon, 2, 6))
        self.steps, self.held = np.zeros(n, dtype=np.int64), np.zeros((n, 2))
        self.committed = np.zeros(n, dtype=np.int64)
        self.commit_states, self.commit_controls, self.commit_gains = np.zeros_like(self.states), np.zeros_like(self.controls), np.zeros_like(self.gains)
        self.commit_steps, self.commit_held = np.zeros(n, dtype=np.int64), np.zeros((n, 2))


_NO_PLANS = _Plans(0, 1, 1, 0.0, 0)


class GuidanceLayer(_Shielded):
    """Commands in ``[-1, 1]^2`` to environment actions, for a batch of observations.

    Args:
        env: the DroneRad environment (scalar, vector, wrapped, or an SB3 VecEnv over one); its
            configuration, observation layout and known scene are read.
        settings: the layer's settings.
        gains: the PD inner loop's gains (default: the PD expert's, with the settings' tilt bound
            and attitude gains).
    """

    def __init__(self, env, settings: GuidanceSettings | None = None, gains: PDGains | None = None):
        super().__init__(env, settings, gains)

    def act(self, observation: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Environment actions ``[n, 2]`` for observations ``[n, D]`` and commands ``[n, 2]``."""
        frame = self.view.frame(observation)
        accel = self.settings.max_accel * _commands(command, len(frame.state))
        if self.settings.residual:
            accel = np.clip(accel + chase_acceleration(frame, self.settings), -self.settings.max_accel, self.settings.max_accel)
        params = self.config.params
        if not self.settings.safety:
            return control_to_action(attitude_loop(frame.state, accel, params, self.gains), params).astype(np.float32)
        states, obstacles, bounds = _frame_arrays(frame)
        accel = np.ascontiguousarray(accel)
        accel = _escape_batch(states, obstacles, bounds, accel, _filter_batch(states, obstacles, bounds, accel, self._settings_array),
                              self._settings_array)
        return self._shield(states, obstacles, bounds, accel, False)


def _commands(command, n: int) -> np.ndarray:
    """A layer's commands ``[n, 2]`` as floats clipped to [-1, 1], or a ``ValueError`` naming what is
    wrong with them (as the env refuses a non-finite action, a layer refuses a non-finite command)."""
    try:
        values = np.asarray(command, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"a layer's command must be numbers [n, 2], got {command!r}") from None
    if values.size != 2 * n or values.shape[-1:] != (2,):
        raise ValueError(f"a layer's command must be [{n}, 2] for {n} observations, got shape {values.shape}")
    if not np.isfinite(values).all():
        raise ValueError(f"a layer's command must be finite, got {command!r}")
    return np.clip(values.reshape(n, 2), -1.0, 1.0)


class _Offset:
    """An expert whose goal, at each reading, is its own moved by ``offset`` ``[n, 2]`` [m]
    (set before each ``act``); mixed into the expert it moves."""

    offset: np.ndarray

    def _target(self, slots: np.ndarray, frame: Frame) -> np.ndarray:
        return super()._target(slots, frame) + self.offset[slots]


class _GoalILQR(_Offset, ILQRExpert):
    """The iLQR expert, its goal (the estimate, or the sweep's waypoint) moved."""


class _GoalInfo(_Offset, InfoExpert):
    """The InfoExpert, its goal (the most informative point, or the estimate) moved."""


_GOAL_EXPERTS = {"ilqr": _GoalILQR, "info": _GoalInfo}


class GoalLayer(_Shielded):
    """Commands in ``[-1, 1]^2`` as goals: an expert flies them, the shield checks every control.

    At each reading the expert of ``settings.goal_expert`` sets its goal where it would (the
    iLQR expert, :class:`~baselines.ILQRExpert`, the paper's loop: the belief's estimate or the
    sweep's waypoint; the InfoExpert, :class:`~baselines.InfoExpert`: the point where a reading
    tells the most, or the estimate once the belief is tight), moved on each axis by the command
    times ``goal_reach`` or the belief's 90 % credible radius, whichever is shorter, and replans;
    between readings it tracks the plan, and the command is not read. So the policy decides where
    to measure while the belief is loose, and the expert flies there as fast as it flies to a
    source it knows; a tight belief is flown to as the expert flies to it, and a zero command is
    the expert itself. Every control is then
    checked on the true dynamics by the shield (as :class:`GuidanceLayer`'s), which keeps the
    drone clear whatever the command.

    Args:
        env: the DroneRad environment (scalar, vector, wrapped, or an SB3 VecEnv over one).
        settings: the layer's settings (``goal_reach``, the shield's).
        gains: the attitude law's gains of the shield's backup (default: as :class:`GuidanceLayer`'s).
    """

    def __init__(self, env, settings: GuidanceSettings | None = None, gains: PDGains | None = None):
        super().__init__(env, settings, gains)
        self.expert = _GOAL_EXPERTS[self.settings.goal_expert](env)
        self._plans: _Plans | None = None

    def act(self, observation: np.ndarray, command) -> np.ndarray:
        """Environment actions ``[n, 2]`` for observations ``[n, D]`` and commands ``[n, 2]`` (read at readings).

        ``command`` may be a function that returns them from the boolean mask ``[n]`` of the rows
        that replan (only those rows' commands are read): it is called only when some row does, so a
        policy infers only then and only there.
        """
        frame = self.view.frame(observation)
        if callable(command):
            due = self.expert.replans(frame)
            command = command(due) if due.any() else np.zeros((len(frame.state), 2))
        command = _commands(command, len(frame.state))
        self.expert.offset = np.minimum(frame.credible_radius, self.settings.goal_reach)[:, None] * command
        restart, replanned = self.expert._restarts(frame), self.expert.replans(frame)
        action = self.expert.act(frame)
        if not self.settings.safety:
            return action
        self._read_plans(frame, restart, replanned)
        states, obstacles, bounds = _frame_arrays(frame)
        return self._shield(states, obstacles, bounds, action_to_control(action, self.config.params), True, self._plans)

    def _read_plans(self, frame: Frame, restart: np.ndarray, replanned: np.ndarray) -> None:
        """The expert's new plans, where it replanned, and where its next control step and held
        control stand; a restarted row's committed backup is braking."""
        n, expert = len(frame.state), self.expert
        if self._plans is None or len(self._plans.steps) != n:
            follow = int(round(self.settings.shield_follow / self.config.control_period))
            self._plans = _Plans(n, expert.settings.horizon, expert._hold, float(expert.model.hover_control[0]), follow)
        plans = self._plans
        plans.committed[restart] = 0
        for i in np.flatnonzero(replanned):
            plan = expert.last_results[i]
            plans.states[i], plans.controls[i], plans.gains[i] = plan.states, plan.controls, plan.gains
        plans.steps[:] = expert._steps + 1  # the next control step of each plan
        plans.held[:] = expert._held[:n]


def make_layer(env, settings: GuidanceSettings | None = None) -> GuidanceLayer | GoalLayer:
    """The action layer of ``settings.layer`` for ``env``."""
    settings = GuidanceSettings() if settings is None else settings
    if not isinstance(settings, GuidanceSettings):
        raise ValueError(f"settings must be a GuidanceSettings, got {type(settings).__name__}")
    return GoalLayer(env, settings) if settings.layer == "goal" else GuidanceLayer(env, settings)


class _GuidedSteps:
    """What both wrappers share: the layer turns each command into thrust and moment from the
    latest observation, which it needs and the env's ``step`` does not pass."""

    def __init__(self, env, settings: GuidanceSettings | None = None):
        super().__init__(env)
        self.layer = make_layer(env, settings)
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
    """A scalar DroneRad env whose actions are the commands of the action layer of ``settings``
    (:func:`make_layer`: a :class:`GuidanceLayer`, or a :class:`GoalLayer`, which reads them at readings only)."""


class GuidanceVectorWrapper(_GuidedSteps, gym.vector.VectorWrapper):
    """The vector-env form of :class:`GuidanceWrapper`."""
