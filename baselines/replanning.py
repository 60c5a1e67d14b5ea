"""Algorithm 1 of the paper as a policy: read the estimate, set the goal, replan, hold the plan.

Every time a reading arrives (the observation's measurement phase is 0), the expert takes the
environment's estimate from the observation (the belief's refined maximum, the paper's
Levenberg-Marquardt fit), sets the goal ``s_g = [x_est, y_est, 0, 0, 0, 0]``, checks the
paper's stop criterion and replans; between readings it follows the plan. The experts read the
observation as a learning agent does (:meth:`~drone_rad_env.ObservationLayout.decode`) and the
environment's known scene (the arena and every obstacle, :class:`~drone_rad_env.KnownScene`),
which is their map; so they run unchanged on the scalar env, the vector env and SB3's
vectorised wrappers, and refuse observations that are not the environment's own.

The goal. The posterior's maximum is a lead from the first reading on: flying to it, and
re-reading it every second, is the search (a reading near the maximum either confirms it or
moves it). Where it is no lead, the estimate where the drone has already taken a reading within
noise of the background (under it now, or a place it has been: readings that point nowhere, a
reading there again only repeats), or the drone already at a goal that an
obstacle's or a wall's margin holds off a loose estimate (readings there again add nothing), the
goal is the point of the arena farthest from every reading taken so far, a coarse sweep until
the source's signal shows or the posterior tightens.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from drone_rad_env.dynamics import PlanarQuadrotor
from drone_rad_env.interface import EnvView, Frame
from drone_rad_env.simulation import control_to_action
from drone_rad_env.validation import finite_number

__all__ = ["ReplanningExpert"]


class ReplanningExpert:
    """The replanning loop of Algorithm 1, shared by the PD, the iLQR and the information-seeking expert.

    A policy in the sense of stable-baselines3: :meth:`predict` takes a batch of observations
    and returns a batch of actions, keeping one memory slot per batch row and clearing a slot
    where its observation is an episode's first.

    Args:
        env: the DroneRad environment (scalar, vector or SB3 VecEnv) the expert will act in; its
            configuration, observation layout and known scene are read.
        epsilon: the stop criterion's distance [m] from the drone to the goal.
        delta: the stop criterion's distance [m] between successive goals.
        exploration_step: the longest step [m] of the sweep when the estimate is no lead.
        wall_margin: goals keep this distance [m] from the walls, the ground and the ceiling.
        obstacle_margin: goals keep this distance [m] from every obstacle's surface.

    Attributes:
        goal: the current goal positions ``[n, 2]``.
        stop_criterion_met: per slot, whether the paper's stop test held at the last reading:
            ``|x_cur - x_g| <= epsilon`` and ``|x_g - x_gp| <= delta`` with a reliable estimate.
            Where the paper's loop ends, the expert goes on: the goal has settled, and the
            episode ends only when the drone reaches the true source, which a slightly wrong
            estimate would otherwise keep it from.
    """

    def __init__(
        self,
        env,
        *,
        epsilon: float = 0.3,
        delta: float = 0.1,
        exploration_step: float = 2.0,
        wall_margin: float = 0.8,
        obstacle_margin: float = 0.7,
    ):
        epsilon, delta, exploration_step, wall_margin, obstacle_margin = (
            finite_number(value, name, low=0.0) for name, value in (
                ("epsilon", epsilon), ("delta", delta), ("exploration_step", exploration_step),
                ("wall_margin", wall_margin), ("obstacle_margin", obstacle_margin)))
        self.view = EnvView(env)
        self.config, self.layout = self.view.config, self.view.layout
        self.params = self.config.params
        self.model = PlanarQuadrotor(self.params)
        self.epsilon, self.delta = epsilon, delta
        self.exploration_step = exploration_step
        self.wall_margin, self.obstacle_margin = wall_margin, obstacle_margin
        self._slots = 0

    # -- the policy interface -------------------------------------------------------------------

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Actions ``[n, 2]`` (or ``[2]`` for one observation) and the unchanged recurrent ``state``.

        A slot's memory is cleared when its observation is an episode's first (its time left is
        the whole limit), which the observation states unambiguously; ``episode_start`` is
        accepted for SB3's interface and not needed (``evaluate_policy`` keeps it set for
        sub-environments that have finished their episodes, which would force a replan every step).

        Raises:
            ValueError: the observation is not the environment's own (a wrong shape, a non-finite
                value, or an observation wrapper's output).
        """
        single = np.ndim(observation) == 1
        action = self.act(self.view.frame(observation))
        return (action[0] if single else action), state

    def act(self, frame: Frame) -> np.ndarray:
        """Actions ``[n, 2]`` (float32) for a batch's decoded observations: :meth:`predict` after
        the decoding, for a caller that has decoded them already (the agent's goal layer).

        A row whose observation is the one it last acted on (the same step of the same episode:
        its ``time_left`` unchanged) gets the same action again, and its plan does not advance;
        past the time limit (``time_left`` 0, a scalar env stepped on) every step is new.
        """
        restart = self._restarts(frame)
        if len(frame.state) != self._slots:
            self._allocate(len(frame.state))
        fresh = self._fresh(frame) | restart
        if restart.any():
            self._restart(np.flatnonzero(restart), frame)
        self._time_left[fresh] = frame.time_left[fresh]
        self._steps[fresh] += 1
        due = np.flatnonzero(frame.new_reading & fresh | restart)
        if due.size:
            self._update_goal(due, frame)
            self._replan(due, frame)
        return self._action(frame)

    def replans(self, frame: Frame) -> np.ndarray:
        """Which rows ``[n]`` the next :meth:`act` on ``frame`` sets a goal for and replans: a new
        reading (not one acted on already) or a restart."""
        restart = self._restarts(frame)
        if len(frame.state) != self._slots:  # (every row restarts)
            return restart
        return frame.new_reading & self._fresh(frame) | restart

    def _fresh(self, frame: Frame) -> np.ndarray:
        """Which rows ``[n]`` (of a batch the slots fit) show a step not acted on yet."""
        return (frame.time_left != self._time_left) | (frame.time_left <= 0.0)

    def _restarts(self, frame: Frame) -> np.ndarray:
        """Which rows ``[n]`` start afresh: an episode's first observation, or every row of a batch
        of another size than the slots kept."""
        if len(frame.state) != self._slots:
            return np.ones(len(frame.state), dtype=bool)
        return frame.episode_start.copy()

    def reset(self) -> None:
        """Forget every episode in progress."""
        self._slots = 0

    # -- Algorithm 1 ---------------------------------------------------------------------------

    def _allocate(self, n: int) -> None:
        self._slots = n
        self.goal = np.zeros((n, 2))
        self.previous_goal = np.full((n, 2), np.nan)
        self.stop_criterion_met = np.zeros(n, dtype=bool)
        self._readings = np.zeros(n, dtype=np.int64)
        self._reading_positions = np.full((n, self.config.history_capacity, 2), np.nan)  # where readings were taken
        self._reading_faint = np.zeros((n, self.config.history_capacity), dtype=bool)  # and whether each was faint
        self._steps = np.zeros(n, dtype=np.int64)  # the control step of the plan the last observation was at
        self._time_left = np.full(n, np.nan)  # the last observation's time left: a step's stamp

    def _restart(self, slots: np.ndarray, frame: Frame) -> None:
        self.previous_goal[slots] = np.nan
        self.stop_criterion_met[slots] = False
        self._readings[slots] = 0
        self._reading_positions[slots] = np.nan
        self._reading_faint[slots] = False

    def _update_goal(self, slots: np.ndarray, frame: Frame) -> None:
        """Read the new estimate, set the goal, test the stop criterion."""
        position = frame.state[slots, :2]
        # a ring of the latest readings' positions and faintness (the env's own history holds no more)
        ring = self._readings[slots] % self._reading_positions.shape[1]
        self._reading_positions[slots, ring] = position
        self._reading_faint[slots, ring] = self._faint(slots, frame)
        self._readings[slots] += 1
        goal = self._safe_goal(self._target(slots, frame), frame.bounds[slots], frame.obstacles[slots])
        reliable = frame.estimate_reliable[slots]
        self.previous_goal[slots] = np.where(reliable[:, None], self.goal[slots], np.nan)
        self.goal[slots] = goal
        settled = np.linalg.norm(goal - self.previous_goal[slots], axis=1) <= self.delta  # False when NaN
        self.stop_criterion_met[slots] = reliable & settled & (np.linalg.norm(position - goal, axis=1) <= self.epsilon)

    def _target(self, slots: np.ndarray, frame: Frame) -> np.ndarray:
        """Where to fly next ``[m, 2]``: the estimate, or the sweep's waypoint where the estimate is no lead."""
        position = frame.state[slots, :2]
        estimate = frame.estimate[slots]
        # pointing nowhere: the estimate where a reading within noise of the background was taken
        # already (under the drone, or a place it has been), which a reading there again only repeats
        gaps = np.linalg.norm(self._reading_positions[slots] - estimate[:, None, :], axis=2)  # NaN: no reading
        nowhere = np.any(self._reading_faint[slots] & (gaps < self.exploration_step / 2), axis=1)
        # stalled: at the goal it cannot leave (an estimate beside an obstacle or a wall, held
        # outside their margins) with a posterior still loose; readings taken there again add
        # nothing, so it sweeps on as when lost
        goal_here = self._safe_goal(estimate, frame.bounds[slots], frame.obstacles[slots])
        stalled = (np.linalg.norm(goal_here - position, axis=1) <= self.epsilon) \
            & (np.linalg.norm(goal_here - estimate, axis=1) > self.epsilon)
        lost = (nowhere | stalled) & ~frame.estimate_reliable[slots]
        target = estimate.copy()
        if lost.any():
            far = self._farthest_from_readings(slots[lost], frame.bounds[slots[lost]])
            offset = far - position[lost]
            length = np.maximum(np.linalg.norm(offset, axis=1, keepdims=True), 1e-9)
            target[lost] = position[lost] + offset / length * np.minimum(length, self.exploration_step)
        return target

    def _faint(self, slots: np.ndarray, frame: Frame) -> np.ndarray:
        """Whether each slot's new reading is within noise of the background (5 sigma of its counts)."""
        background = frame.background[slots]
        return frame.reading[slots] < background + 5.0 * np.sqrt(background / self.config.measurement_interval)

    def _farthest_from_readings(self, slots: np.ndarray, bounds: np.ndarray) -> np.ndarray:
        """Of a 7 x 7 lattice inside the wall margins, the point farthest from every reading taken."""
        fractions = np.linspace(0.0, 1.0, 7)
        low = bounds[:, 0::2] + self.wall_margin
        span = np.maximum(bounds[:, 1::2] - self.wall_margin - low, 0.0)
        grid = np.stack(np.meshgrid(fractions, fractions, indexing="ij"), axis=-1).reshape(-1, 2)
        points = low[:, None, :] + grid[None] * span[:, None, :]  # [m, 49, 2]
        visited = self._reading_positions[slots]  # [m, R, 2], NaN past each slot's readings
        gaps = np.linalg.norm(points[:, :, None, :] - visited[:, None, :, :], axis=-1)
        nearest = np.min(np.where(np.isnan(gaps), np.inf, gaps), axis=2)
        return points[np.arange(len(slots)), np.argmax(nearest, axis=1)]

    def _safe_goal(self, goal: np.ndarray, bounds: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
        """The goals ``[m, 2]`` moved inside the arena's margins and out of every obstacle's safety
        disc, for bounds ``[m, 4]`` and obstacles ``[m, K, 4]`` (one row of bounds, or one table ``[K, 4]``
        of obstacles, serves every goal)."""
        goal = np.atleast_2d(np.asarray(goal, dtype=np.float64))
        if goal.ndim != 2 or goal.shape[1] != 2:
            raise ValueError(f"goals must have shape [m, 2], got {goal.shape}")
        m = len(goal)
        try:
            bounds = np.broadcast_to(np.asarray(bounds, dtype=np.float64), (m, 4))
            obstacles = np.asarray(obstacles, dtype=np.float64)
            obstacles = np.broadcast_to(obstacles, (m,) + obstacles.shape[-2:]) if obstacles.ndim >= 2 else obstacles
        except ValueError:
            raise ValueError(f"bounds [m, 4] and obstacles [m, K, 4] must match the {m} goals, got "
                             f"{np.shape(bounds)} and {np.shape(obstacles)}") from None
        if obstacles.ndim != 3 or obstacles.shape[2] < 3:
            raise ValueError(f"obstacles must have shape [m, K, 4], got {obstacles.shape}")
        safe = np.empty((m, 2))
        _safe_goals(np.ascontiguousarray(goal), np.ascontiguousarray(bounds), np.ascontiguousarray(obstacles),
                    float(self.wall_margin), float(self.obstacle_margin), safe)
        return safe

    # -- what a concrete expert provides -------------------------------------------------------

    def _replan(self, slots: np.ndarray, frame: Frame) -> None:
        """Plan toward ``self.goal[slots]`` from the current states; called at every reading."""
        self._steps[slots] = 0

    def _control(self, frame: Frame) -> np.ndarray:
        """Thrust and moment ``[n, 2]`` for the current observations."""
        raise NotImplementedError

    def _action(self, frame: Frame) -> np.ndarray:
        """The normalised actions ``[n, 2]`` (float32) of :meth:`_control`'s controls."""
        return control_to_action(self._control(frame), self.params).astype(np.float32)


@njit(cache=True)
def _safe_goals(goal, bounds, obstacles, wall_margin, obstacle_margin, out):
    """:meth:`ReplanningExpert._safe_goal` of goals ``[m, 2]`` with bounds ``[m, 4]`` and obstacles
    ``[m, K, 4]`` into ``out`` (compiled: its array operations per obstacle slot cost a replan as
    much as the iLQR's guesses). Each obstacle in turn pushes the goal radially out of its
    safety disc (straight up from its centre); a NaN goal stays NaN."""
    for i in range(goal.shape[0]):
        for axis in range(2):  # clipped to [low, high], high winning where the margins cross
            value, low, high = goal[i, axis], bounds[i, 2 * axis] + wall_margin, bounds[i, 2 * axis + 1] - wall_margin
            if value < low or low != low:  # (a NaN bound gives NaN, as numpy's clip)
                value = low
            if value > high or high != high:
                value = high
            out[i, axis] = value
        for k in range(obstacles.shape[1]):
            cx, cy, radius = obstacles[i, k, 0], obstacles[i, k, 1], obstacles[i, k, 2]
            dx, dy = out[i, 0] - cx, out[i, 1] - cy
            distance = math.sqrt(dx * dx + dy * dy)
            safe = radius + obstacle_margin
            if radius > 0 and distance < safe:
                if distance > 1e-9:
                    out[i, 0], out[i, 1] = cx + safe * (dx / distance), cy + safe * (dy / distance)
                else:
                    out[i, 0], out[i, 1] = cx + safe * 0.0, cy + safe * 1.0
