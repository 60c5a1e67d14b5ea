"""Algorithm 1 of the paper as a policy: estimate, set the goal, replan, hold the plan.

Every time a reading arrives (the observation's measurement phase is 0), the expert takes the
environment's Levenberg-Marquardt estimate from the observation, sets the goal
``s_g = [x_est, y_est, 0, 0, 0, 0]``, checks the paper's stop criterion and replans; between
readings it follows the plan. The experts see exactly what a learning agent sees: they decode
the observation (:meth:`ObservationLayout.decode`) and read nothing else from the environment,
so they run unchanged on the scalar env, the vector env and SB3's vectorised wrappers.

Exploration. A fit needs three readings and a trustworthy one more, taken at points that are
not on one line (collinear points leave the source's mirror image equally likely). Until the
estimate is flagged reliable the goal is an exploration waypoint: up from the start for the
first interval, then sideways toward the middle of the arena for the second (three readings at
the corners of a triangle), then steps of at most ``exploration_step`` toward the current,
unreliable estimate, 45 degrees off the line of sight and always to the same side: an inward
spiral whose readings see the source from turning bearings, which is what pins its position
down. An estimate that sits on the drone itself while the reading is within noise of the
background (readings that point nowhere), or one inside an attenuating obstacle (a shielded
source mimics a far one), is no lead: then the steps go toward the point of the arena farthest
from every reading taken so far, a coarse sweep until the source's signal shows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drone_rad_env.dynamics import PlanarQuadrotor
from drone_rad_env.observation import ObservationLayout
from drone_rad_env.radiation import inside_attenuating_obstacle
from drone_rad_env.simulation import SimulationConfig, control_to_action

__all__ = ["Frame", "ReplanningExpert", "env_description"]


def env_description(env) -> tuple[SimulationConfig, ObservationLayout]:
    """The simulation config and observation layout of a DroneRad env, vector env or SB3 VecEnv."""
    if hasattr(env, "get_attr") and hasattr(env, "env_method"):  # a stable-baselines3 VecEnv
        return env.get_attr("config", [0])[0], env.get_attr("layout", [0])[0]
    unwrapped = getattr(env, "unwrapped", env)
    try:
        return unwrapped.config, unwrapped.layout
    except AttributeError:
        raise ValueError(f"the experts need a DroneRad environment, got {env!r}") from None


@dataclass
class Frame:
    """One batch of observations in SI units, in the arena frame of the drone's own view.

    The frame's origin is the left wall at ground level: the observation gives the drone's
    distances to the walls, hence its position in this frame, and every other position
    relative to the drone.
    """

    state: np.ndarray  # [n, 6] x from the left wall, altitude, theta, velocities
    bounds: np.ndarray  # [n, 4] (0, width, 0, ceiling)
    estimate: np.ndarray  # [n, 2]
    estimate_reliable: np.ndarray  # [n]
    estimate_std: np.ndarray  # [n]
    reading: np.ndarray  # [n] the latest reading [cps]
    background: np.ndarray  # [n] the known background [cps]
    obstacles: np.ndarray  # [n, K, 4] (x, y, radius, mu), rows of empty slots are zero
    obstacle_present: np.ndarray  # [n, K]
    new_reading: np.ndarray  # [n] a reading arrived with this observation
    episode_start: np.ndarray  # [n] the first observation of an episode

    @classmethod
    def decode(cls, layout: ObservationLayout, observation: np.ndarray) -> Frame:
        d = layout.decode(observation)
        position = np.stack([d.walls[:, 0], d.walls[:, 2]], axis=1)
        state = np.concatenate([position, d.theta[:, None], d.velocity, d.angular_rate[:, None]], axis=1)
        bounds = np.stack([np.zeros(len(state)), d.walls[:, 0] + d.walls[:, 1], np.zeros(len(state)), d.walls[:, 2] + d.walls[:, 3]], axis=1)
        obstacles = d.obstacles.copy()
        obstacles[..., 0:2] += position[:, None, :]
        obstacles *= d.obstacle_present[..., None]
        return cls(
            state=state, bounds=bounds, estimate=position + d.estimate_offset, estimate_reliable=d.estimate_reliable,
            estimate_std=d.estimate_std, reading=d.reading, background=d.background, obstacles=obstacles,
            obstacle_present=d.obstacle_present,
            new_reading=d.measurement_phase <= 1e-6, episode_start=d.time_left >= 1.0 - 1e-6,
        )


class ReplanningExpert:
    """The replanning loop of Algorithm 1, shared by the PD and the iLQR expert.

    A policy in the sense of stable-baselines3: :meth:`predict` takes a batch of observations
    and returns a batch of actions, keeping one memory slot per batch row and clearing the slots
    where ``episode_start`` is true (or where the observation is an episode's first).

    Args:
        env: the DroneRad environment (scalar, vector or SB3 VecEnv) the expert will act in;
            only its configuration and observation layout are read.
        epsilon: the stop criterion's distance [m] from the drone to the goal.
        delta: the stop criterion's distance [m] between successive goals.
        exploration_step: the longest step [m] toward an unreliable estimate.
        climb: height [m] of the first exploration waypoint above the start.
        wall_margin: goals keep this distance [m] from the walls, the ground and the ceiling.
        obstacle_margin: goals keep this distance [m] from every obstacle's surface.

    Attributes:
        goal: the current goal positions ``[n, 2]`` in the arena frame.
        stop_criterion_met: per slot, whether the paper's stop test held at the last reading:
            ``|x_cur - x_g| <= epsilon`` and ``|x_g - x_gp| <= delta`` with a reliable estimate.
            Where the paper's loop ends, the expert goes on: the goal has settled (it moves by
            less than ``delta`` a reading), and the episode ends only when the drone reaches the
            true source, which a slightly wrong estimate would otherwise keep it from.
    """

    def __init__(
        self,
        env,
        *,
        epsilon: float = 0.3,
        delta: float = 0.1,
        exploration_step: float = 2.0,
        climb: float = 1.5,
        wall_margin: float = 0.8,
        obstacle_margin: float = 0.7,
    ):
        self.config, self.layout = env_description(env)
        self.params = self.config.params
        self.model = PlanarQuadrotor(self.params)
        for name, value in (("epsilon", epsilon), ("delta", delta), ("exploration_step", exploration_step), ("climb", climb),
                            ("wall_margin", wall_margin), ("obstacle_margin", obstacle_margin)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite non-negative number, got {value!r}")
        self.epsilon, self.delta = epsilon, delta
        self.exploration_step, self.climb = exploration_step, climb
        self.wall_margin, self.obstacle_margin = wall_margin, obstacle_margin
        self._slots = 0

    # -- the policy interface -------------------------------------------------------------------

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Actions ``[n, 2]`` (or ``[2]`` for one observation) and the unchanged recurrent ``state``.

        A slot's memory is cleared when its observation is an episode's first (its time left is
        the whole limit), which the observation states unambiguously; ``episode_start`` is
        accepted for SB3's interface and not needed (``evaluate_policy`` keeps it set for
        sub-environments that have finished their episodes, which would force a replan every step).
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        obs = obs[None] if single else obs
        if obs.ndim != 2 or obs.shape[1] != self.layout.size:
            raise ValueError(f"observations must have shape [n, {self.layout.size}], got {np.shape(observation)}")
        if not np.all(np.isfinite(obs)):
            raise ValueError("observations must be finite")
        frame = Frame.decode(self.layout, obs)
        n = len(obs)
        restart = frame.episode_start.copy()  # the observation itself tells a new episode (time left 1)
        if n != self._slots:  # a new batch: every slot starts afresh
            self._allocate(n)
            restart[:] = True
        if restart.any():
            self._restart(np.flatnonzero(restart), frame)
        due = np.flatnonzero(frame.new_reading | restart)
        if due.size:
            self._update_goal(due, frame)
            self._replan(due, frame)
        control = self._control(frame)
        self._steps += 1
        action = control_to_action(control, self.params).astype(np.float32)
        return (action[0] if single else action), state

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
        self._start = np.zeros((n, 2))
        self._steps = np.zeros(n, dtype=np.int64)  # control steps since the last replan
        self._spiral_side = np.ones(n)  # +1: the spiral turns counter-clockwise about the estimate

    def _restart(self, slots: np.ndarray, frame: Frame) -> None:
        self.previous_goal[slots] = np.nan
        self.stop_criterion_met[slots] = False
        self._readings[slots] = 0
        self._reading_positions[slots] = np.nan
        self._start[slots] = frame.state[slots, :2]

    def _update_goal(self, slots: np.ndarray, frame: Frame) -> None:
        """Read the new estimate, set the goal (or the exploration waypoint), test the stop criterion."""
        position = frame.state[slots, :2]
        # a ring of the latest readings' positions (the env's own history holds no more)
        self._reading_positions[slots, self._readings[slots] % self._reading_positions.shape[1]] = position
        self._readings[slots] += 1
        reliable = frame.estimate_reliable[slots]
        goal = np.where(reliable[:, None], frame.estimate[slots], self._exploration_goal(slots, frame))
        goal = self._safe_goal(goal, frame.bounds[slots], frame.obstacles[slots])
        self.previous_goal[slots] = np.where(reliable[:, None], self.goal[slots], np.nan)
        self.goal[slots] = goal
        settled = np.linalg.norm(goal - self.previous_goal[slots], axis=1) <= self.delta  # False when NaN
        self.stop_criterion_met[slots] = reliable & settled & (np.linalg.norm(position - goal, axis=1) <= self.epsilon)

    def _exploration_goal(self, slots: np.ndarray, frame: Frame) -> np.ndarray:
        start, position = self._start[slots], frame.state[slots, :2]
        bounds = frame.bounds[slots]
        count = self._readings[slots]
        up = start + [0.0, self.climb]
        toward_middle = np.sign(0.5 * (bounds[:, 0] + bounds[:, 1]) - start[:, 0])
        side = up + np.stack([toward_middle * self.climb, np.zeros(len(slots))], axis=1)
        # Toward the unreliable estimate, 45 degrees off the line of sight, always to the same
        # side: a spiral whose readings see the source from steadily turning bearings. The side
        # is chosen once, toward the middle of the arena; alternating it would cancel the
        # sideways motion and, with an obstacle on the line of sight, leave the drone dithering.
        offset = frame.estimate[slots] - position
        length = np.maximum(np.linalg.norm(offset, axis=1, keepdims=True), 1e-9)
        along = offset / length
        normal = np.stack([-along[:, 1], along[:, 0]], axis=1)
        middle = 0.5 * (bounds[:, 0::2] + bounds[:, 1::2]) - position
        first_spiral = count == 3
        self._spiral_side[slots[first_spiral]] = np.where((normal * middle).sum(axis=1) >= 0.0, 1.0, -1.0)[first_spiral]
        # At least half a step, so that an estimate close by is circled rather than hovered at;
        # and where a wall or an obstacle leaves no room on the spiral's side (the safe waypoint
        # less than a quarter step away), the spiral turns the other way from then on.
        step = np.clip(length, self.exploration_step / 2, self.exploration_step)
        sides = self._spiral_side[slots, None]
        spiral = self._safe_goal(position + step * math.sqrt(0.5) * (along + normal * sides), bounds, frame.obstacles[slots])
        stalled = np.flatnonzero(np.linalg.norm(spiral - position, axis=1) < self.exploration_step / 4)
        if stalled.size:
            other = position[stalled] + step[stalled] * math.sqrt(0.5) * (along[stalled] - normal[stalled] * sides[stalled])
            other = self._safe_goal(other, bounds[stalled], frame.obstacles[slots[stalled]])
            turn = np.linalg.norm(other - position[stalled], axis=1) > np.linalg.norm(spiral[stalled] - position[stalled], axis=1)
            spiral[stalled[turn]] = other[turn]
            self._spiral_side[slots[stalled[turn]]] *= -1.0
        # An estimate on top of the drone while the reading is within noise of the background is
        # no lead (such readings put a faint source wherever the drone is), nor one inside an
        # attenuating obstacle (a strong shielded source mimics a far one): then head for the
        # part of the arena farthest from every reading taken.
        shielded = inside_attenuating_obstacle(frame.estimate[slots], frame.obstacles[slots])
        interval = self.config.measurement_interval
        faint = frame.reading[slots] < frame.background[slots] + 5.0 * np.sqrt(frame.background[slots] / interval)
        lost = (count >= 3) & (((length[:, 0] < self.exploration_step / 2) & faint) | shielded)
        if lost.any():
            target = self._farthest_from_readings(slots[lost], bounds[lost])
            offset = target - position[lost]
            distance = np.maximum(np.linalg.norm(offset, axis=1, keepdims=True), 1e-9)
            spiral[lost] = position[lost] + offset / distance * np.minimum(self.exploration_step, distance)
        # The environment's estimator runs from the third reading on.
        return np.where((count <= 1)[:, None], up, np.where((count == 2)[:, None], side, spiral))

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
        """The goal moved inside the arena's margins and out of every obstacle's safety disc."""
        margin = self.wall_margin
        goal = np.clip(goal, bounds[:, 0::2] + margin, bounds[:, 1::2] - margin)
        for k in range(obstacles.shape[1]):
            center, radius = obstacles[:, k, 0:2], obstacles[:, k, 2]
            offset = goal - center
            distance = np.linalg.norm(offset, axis=1)
            safe = radius + self.obstacle_margin
            inside = (radius > 0) & (distance < safe)
            direction = np.where(distance[:, None] > 1e-9, offset / np.maximum(distance, 1e-9)[:, None], [0.0, 1.0])
            goal = np.where(inside[:, None], center + safe[:, None] * direction, goal)
        return goal

    # -- what a concrete expert provides -------------------------------------------------------

    def _replan(self, slots: np.ndarray, frame: Frame) -> None:
        """Plan toward ``self.goal[slots]`` from the current states; called at every reading."""
        self._steps[slots] = 0

    def _control(self, frame: Frame) -> np.ndarray:
        """Thrust and moment ``[n, 2]`` for the current observations."""
        raise NotImplementedError
