"""The search simulation behind both environments, batched over sub-environments.

:class:`DroneRadEnv` runs a batch of one, :class:`DroneRadVectorEnv` a batch of ``N``; the
physics, the sensor, the estimator calls, the reward and the observation exist only here, so
the two environments cannot drift apart. Every per-sub-environment random number comes from
that sub-environment's own generator, and every computation of one sub-environment is
independent of the others in the batch: a vector env of ``N`` equals ``N`` scalar envs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from drone_rad_env.dynamics import PlanarQuadrotor, QuadrotorParams
from drone_rad_env.estimation import estimate_sources
from drone_rad_env.observation import LENGTH_SCALE, RATE_SCALE, READING_DECADES, SPEED_SCALE, ObservationLayout
from drone_rad_env.radiation import MIN_DISTANCE, NOISE_MODELS, dose_rate, sample_reading
from drone_rad_env.scenarios import ScenarioBatch

__all__ = ["RewardWeights", "SimulationConfig", "BatchSimulation", "CAUSES", "action_to_control", "control_to_action"]

CAUSES = ("", "capture", "collision", "out_of_arena")
"""Why an episode terminated, by code: 0 still flying, then capture, collision, out of arena."""
RUNNING, CAPTURE, COLLISION, OUT_OF_ARENA = range(4)
_CAUSE_NAMES = np.array(CAUSES, dtype=object)


@dataclass(frozen=True)
class RewardWeights:
    """The reward's terms: ``progress * (d_prev - d) - time - control * |a|^2 / 2``, plus
    ``capture`` on success and minus ``crash`` on a collision or on leaving the arena."""

    progress: float = 1.0
    time: float = 0.01
    control: float = 0.01
    capture: float = 10.0
    crash: float = 10.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"RewardWeights.{f.name} must be a finite non-negative number, got {value!r}")


@dataclass(frozen=True)
class SimulationConfig:
    """Everything that defines the simulated search, apart from the scenario."""

    params: QuadrotorParams = field(default_factory=QuadrotorParams)
    noise: str = "poisson"
    control_period: float = 0.1
    physics_substeps: int = 2
    measurement_interval: float = 1.0
    obstacle_slots: int = 4
    capture_radius: float = 0.5
    capture_speed: float = 1.0
    max_episode_steps: int = 300
    min_distance: float = MIN_DISTANCE
    reward: RewardWeights = field(default_factory=RewardWeights)

    def __post_init__(self) -> None:
        if self.noise not in NOISE_MODELS:
            raise ValueError(f"noise must be one of {NOISE_MODELS}, got {self.noise!r}")
        for name in ("control_period", "measurement_interval", "capture_radius", "capture_speed", "min_distance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite positive number, got {value!r}")
        for name in ("physics_substeps", "max_episode_steps"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not (isinstance(self.obstacle_slots, (int, np.integer)) and not isinstance(self.obstacle_slots, bool) and self.obstacle_slots >= 0):
            raise ValueError(f"max_obstacles must be a non-negative integer, got {self.obstacle_slots!r}")
        ratio = self.measurement_interval / self.control_period
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"measurement_interval ({self.measurement_interval} s) must be a whole multiple of "
                f"control_period ({self.control_period} s)"
            )
        if not isinstance(self.params, QuadrotorParams):
            raise ValueError(f"params must be a QuadrotorParams, got {type(self.params).__name__}")
        if not isinstance(self.reward, RewardWeights):
            raise ValueError(f"reward_weights must be a RewardWeights, got {type(self.reward).__name__}")

    @property
    def steps_per_measurement(self) -> int:
        return round(self.measurement_interval / self.control_period)

    @property
    def history_capacity(self) -> int:
        """Readings an episode can hold: the one at the start and one per interval after it."""
        return self.max_episode_steps // self.steps_per_measurement + 1


def _thrust_scale(params: QuadrotorParams) -> float:
    return min(params.max_thrust - params.hover_thrust, params.hover_thrust)


def action_to_control(action: np.ndarray, params: QuadrotorParams) -> np.ndarray:
    """Affine map of normalised actions ``[..., 2]`` in [-1, 1] to ``[F, M]``; the action 0 is hover.

    ``F = m g + s a_0`` with ``s = min(F_max - m g, m g)`` and ``M = M_max a_1``.
    """
    action = np.asarray(action, dtype=np.float64)
    control = np.empty(action.shape)
    control[..., 0] = params.hover_thrust + _thrust_scale(params) * action[..., 0]
    control[..., 1] = params.max_moment * action[..., 1]
    return control


def control_to_action(control: np.ndarray, params: QuadrotorParams) -> np.ndarray:
    """The inverse of :func:`action_to_control`, clipped to [-1, 1]."""
    control = np.asarray(control, dtype=np.float64)
    action = np.empty(control.shape)
    action[..., 0] = (control[..., 0] - params.hover_thrust) / _thrust_scale(params)
    action[..., 1] = control[..., 1] / params.max_moment
    return np.clip(action, -1.0, 1.0)


class BatchSimulation:
    """``num_envs`` independent searches stepped together.

    State is held in arrays with a leading sub-environment axis. :meth:`load` starts new
    episodes from a :class:`~drone_rad_env.scenarios.ScenarioBatch`, :meth:`step` advances
    them, :meth:`observe` and :meth:`info` report them. Methods take the sub-environments
    to act on as ``index``: an integer array, or ``slice(None)`` for all of them (views rather
    than copies, the fast path of the scalar env and of a vector env without resets).
    """

    def __init__(self, num_envs: int, config: SimulationConfig):
        self.num_envs, self.config = num_envs, config
        self.quad = PlanarQuadrotor(config.params)
        self.layout = ObservationLayout(config.obstacle_slots)
        self._low, self._high = self.layout.low.astype(np.float64), self.layout.high.astype(np.float64)
        n, k, c = num_envs, config.obstacle_slots, config.history_capacity
        self.state = np.zeros((n, 6))
        self.source = np.zeros((n, 2))
        self.strength = np.ones(n)
        self.background = np.zeros(n)
        self.obstacles = np.zeros((n, k, 4))
        self.attenuating = np.zeros(n, dtype=bool)
        self.arena = np.tile([-5.0, 10.0, 10.0], (n, 1))
        self.steps = np.zeros(n, dtype=np.int64)
        self.distance = np.zeros(n)
        self.clearance = np.full((n, k), np.inf)
        self.dose_sum = np.zeros(n)  # expected count rate summed over the current interval's steps
        self.position_sum = np.zeros((n, 2))
        self.square_sum = np.zeros(n)  # of |position|^2, for the spread of the interval's path
        self.history_positions = np.zeros((n, c, 2))
        self.history_readings = np.zeros((n, c))
        self.history_path_variance = np.zeros((n, c))
        self.history_count = np.zeros(n, dtype=np.int64)
        self.reading = np.zeros(n)
        self.estimate = np.zeros((n, 2))
        self.estimate_strength = np.zeros(n)
        self.estimate_std = np.full(n, np.inf)
        self.estimate_reliable = np.zeros(n, dtype=bool)
        self.cause = np.zeros(n, dtype=np.int64)
        self.names: list[str] = [""] * n

    # -- actions -------------------------------------------------------------------------------

    def action_to_control(self, action: np.ndarray) -> np.ndarray:
        """Thrust and moment ``[..., 2]`` for normalised actions; see :func:`action_to_control`."""
        return action_to_control(action, self.config.params)

    def control_to_action(self, control: np.ndarray) -> np.ndarray:
        """Normalised actions for ``[F, M]``; see :func:`control_to_action`."""
        return control_to_action(control, self.config.params)

    # -- episodes --------------------------------------------------------------------------------

    def _ids(self, index) -> np.ndarray | range:
        return range(self.num_envs)[index] if isinstance(index, slice) else index

    def load(self, index, batch: ScenarioBatch, rngs: list[np.random.Generator]) -> None:
        """Start new episodes in sub-environments ``index`` from ``batch`` (row ``j`` into the ``j``-th of ``index``).

        The drone takes its first reading while it rests at the start for one measurement
        interval; ``rngs[i]`` (sub-environment ``i``'s generator) draws its noise.
        """
        slots = self.config.obstacle_slots
        if batch.obstacles.shape[1] > slots:
            raise ValueError(
                f"the scenario has {batch.obstacles.shape[1]} obstacle rows but the environment has "
                f"{slots} obstacle slots (max_obstacles)"
            )
        self.state[index] = batch.start
        self.source[index] = batch.source
        self.strength[index] = batch.strength
        self.background[index] = batch.background
        obstacles = batch.obstacles
        if obstacles.shape[1] < slots:
            obstacles = np.concatenate([obstacles, np.zeros((len(batch), slots - obstacles.shape[1], 4))], axis=1)
        self.obstacles[index] = obstacles
        self.attenuating[index] = np.any(obstacles[..., 3] > 0.0, axis=1)
        self.arena[index] = batch.arena
        self.steps[index] = 0
        self.cause[index] = RUNNING
        for j, i in enumerate(self._ids(index)):
            self.names[i] = batch.names[j]
        position = batch.start[:, :2]
        self.distance[index] = np.hypot(position[:, 0] - batch.source[:, 0], position[:, 1] - batch.source[:, 1])
        self.clearance[index] = self._clearance(position, obstacles)
        self.history_count[index] = 0
        self.history_readings[index] = 0.0
        self.history_positions[index] = 0.0
        self.history_path_variance[index] = 0.0
        self.estimate[index] = position
        self.estimate_strength[index] = 0.0
        self.estimate_std[index] = np.inf
        self.estimate_reliable[index] = False
        samples = self.config.steps_per_measurement
        self.dose_sum[index] = self._expected_reading(index, position) * samples
        self.position_sum[index] = position * samples
        self.square_sum[index] = np.sum(position * position, axis=1) * samples
        self._record_readings(index, rngs)

    def step(self, action: np.ndarray, index, rngs: list[np.random.Generator]):
        """Advance sub-environments ``index`` by one control period under normalised ``action``.

        Returns:
            ``(reward, terminated, measured)`` arrays over ``index``; ``measured`` marks the
            sub-environments that took a reading this step. ``rngs[i]`` is sub-environment
            ``i``'s generator.
        """
        cfg = self.config
        weights = cfg.reward
        action = np.clip(action, -1.0, 1.0)
        state = self.quad.step(self.state[index], self.action_to_control(action), cfg.control_period, cfg.physics_substeps)
        self.state[index] = state
        self.steps[index] += 1
        x, y = state[:, 0], state[:, 1]
        source = self.source[index]
        previous_distance = self.distance[index].copy()  # a view when index is a slice
        distance = np.hypot(x - source[:, 0], y - source[:, 1])
        self.distance[index] = distance
        clearance = self._clearance(state[:, :2], self.obstacles[index])
        self.clearance[index] = clearance

        self.dose_sum[index] += self._expected_reading(index, state[:, :2])
        self.position_sum[index] += state[:, :2]
        self.square_sum[index] += x * x + y * y
        measured = self.steps[index] % cfg.steps_per_measurement == 0
        if measured.all():
            self._record_readings(index, rngs)
        elif measured.any():
            self._record_readings(np.asarray(self._ids(index))[measured], rngs)

        arena = self.arena[index]
        collided = np.any(clearance < 0.0, axis=1)
        outside = (x < arena[:, 0]) | (x > arena[:, 1]) | (y < 0.0) | (y > arena[:, 2])
        captured = (distance <= cfg.capture_radius) & (np.hypot(state[:, 3], state[:, 4]) <= cfg.capture_speed)
        cause = np.where(collided, COLLISION, np.where(outside, OUT_OF_ARENA, np.where(captured, CAPTURE, RUNNING)))
        self.cause[index] = cause
        crashed = collided | outside
        reward = (
            weights.progress * (previous_distance - distance)
            - weights.time
            - (0.5 * weights.control) * (action[:, 0] * action[:, 0] + action[:, 1] * action[:, 1])
            + weights.capture * (captured & ~crashed)
            - weights.crash * crashed
        )
        return reward, cause != RUNNING, measured

    def _expected_reading(self, index, position: np.ndarray) -> np.ndarray:
        # Chords through obstacles matter only where one attenuates: skip them otherwise.
        obstacles = self.obstacles[index] if self.attenuating[index].any() else None
        return dose_rate(
            position, self.source[index], self.strength[index], obstacles,
            self.background[index], min_distance=self.config.min_distance,
        )

    @staticmethod
    def _clearance(position: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
        """Distance ``[n, K]`` from each drone to each obstacle's surface; empty slots are +inf."""
        gap = np.hypot(position[:, 0:1] - obstacles[..., 0], position[:, 1:2] - obstacles[..., 1]) - obstacles[..., 2]
        return np.where(obstacles[..., 2] > 0.0, gap, np.inf)

    def _record_readings(self, index, rngs: list[np.random.Generator]) -> None:
        """Close the measurement interval of ``index``: draw the readings, refit the estimate."""
        cfg = self.config
        samples = cfg.steps_per_measurement
        mean_rate = self.dose_sum[index] / samples
        if cfg.noise == "none":
            reading = mean_rate
        else:  # one draw from each sub-environment's own generator keeps them independent
            dwell = cfg.measurement_interval
            reading = np.array([sample_reading(r, dwell, cfg.noise, rngs[i]) for i, r in zip(self._ids(index), mean_rate)])
        position = self.position_sum[index] / samples
        path_variance = np.maximum(self.square_sum[index] / samples - np.sum(position * position, axis=1), 0.0)
        self.dose_sum[index] = 0.0
        self.position_sum[index] = 0.0
        self.square_sum[index] = 0.0
        self.reading[index] = reading

        ids = np.asarray(self._ids(index))
        full = self.history_count[ids] >= cfg.history_capacity
        if full.any():  # past the time limit (no TimeLimit): keep the most recent readings
            rows = ids[full]
            self.history_readings[rows] = np.roll(self.history_readings[rows], -1, axis=1)
            self.history_positions[rows] = np.roll(self.history_positions[rows], -1, axis=1)
            self.history_path_variance[rows] = np.roll(self.history_path_variance[rows], -1, axis=1)
            self.history_count[rows] -= 1
        slot = self.history_count[ids]
        self.history_readings[ids, slot] = reading
        self.history_positions[ids, slot] = position
        self.history_path_variance[ids, slot] = path_variance
        self.history_count[ids] += 1

        # The estimator runs from the third reading on; before that it has nothing to fit.
        fit = ids[self.history_count[ids] >= 3]
        if fit.size:
            valid = np.arange(cfg.history_capacity) < self.history_count[fit, None]
            previous = np.where(np.isfinite(self.estimate_std[fit])[:, None], self.estimate[fit], np.nan)
            arena = self.arena[fit]
            result = estimate_sources(
                self.history_positions[fit], self.history_readings[fit], valid,
                background=self.background[fit],
                obstacles=self.obstacles[fit] if self.attenuating[fit].any() else None,
                initial=previous,
                bounds=np.stack([arena[:, 0], arena[:, 1], np.zeros(fit.size), arena[:, 2]], axis=1),
                dwell=cfg.measurement_interval, path_variance=self.history_path_variance[fit],
                min_distance=cfg.min_distance,
            )
            self.estimate[fit] = result.position
            self.estimate_strength[fit] = result.strength
            self.estimate_std[fit] = result.position_std
            self.estimate_reliable[fit] = result.reliable

    # -- reports ---------------------------------------------------------------------------------

    def scene(self, i: int, trajectory: np.ndarray | None = None):
        """What the renderer draws of sub-environment ``i``; ``trajectory`` ``[T, 2]`` is its path so far."""
        from drone_rad_env.rendering import Scene

        return Scene(
            arena=self.arena[i].copy(), obstacles=self.obstacles[i].copy(), source=self.source[i].copy(),
            state=self.state[i].copy(), trajectory=self.state[i : i + 1, :2].copy() if trajectory is None else trajectory,
            readings=self.history_positions[i, : self.history_count[i]].copy(),
            estimate=self.estimate[i].copy(), estimate_std=float(self.estimate_std[i]),
            estimate_reliable=bool(self.estimate_reliable[i]), time=float(self.steps[i] * self.config.control_period),
            reading=float(self.reading[i]),
        )

    def observe(self, index=slice(None)) -> np.ndarray:
        """Observations ``[n, D]`` (float32, a fresh array) of :class:`ObservationLayout`."""
        layout, cfg = self.layout, self.config
        state, arena = self.state[index], self.arena[index]
        n = state.shape[0]
        obs = np.empty((n, layout.size))
        x, y = state[:, 0], state[:, 1]
        obs[:, 0] = x - arena[:, 0]
        obs[:, 1] = arena[:, 1] - x
        obs[:, 2] = y
        obs[:, 3] = arena[:, 2] - y
        obs[:, 4] = np.sin(state[:, 2])
        obs[:, 5] = np.cos(state[:, 2])
        obs[:, 6:8] = state[:, 3:5] * (1.0 / SPEED_SCALE)
        obs[:, 8] = state[:, 5] * (1.0 / RATE_SCALE)
        obs[:, 9] = self.reading[index]
        obs[:, 10] = self.background[index]
        offset = self.estimate[index] - state[:, :2]
        obs[:, 11:13] = offset
        obs[:, 13:15] = offset
        obs[:, 15] = self.estimate_reliable[index]
        obs[:, 16] = self.estimate_std[index]
        obs[:, (0, 1, 2, 3, 11, 12, 16)] *= 1.0 / LENGTH_SCALE
        obs[:, 9:11] = np.log10(1.0 + obs[:, 9:11]) * (1.0 / READING_DECADES)
        k = cfg.obstacle_slots
        if k:
            clearance = self.clearance[index]
            obstacles = self.obstacles[index]
            present = obstacles[..., 2] > 0.0
            block = np.empty((n, k, layout.obstacle_width))
            block[..., 0] = present
            block[..., 1] = obstacles[..., 0] - x[:, None]
            block[..., 2] = obstacles[..., 1] - y[:, None]
            block[..., 3] = obstacles[..., 2]
            block[..., 4] = np.where(present, clearance, 0.0)
            block[..., 1:5] *= (1.0 / LENGTH_SCALE) * present[..., None]
            block[..., 5] = obstacles[..., 3]
            order = np.argsort(clearance, axis=1, kind="stable")  # nearest first, empty slots (inf) last
            start = layout.obstacle_start
            obs[:, start : start + k * layout.obstacle_width] = block[np.arange(n)[:, None], order].reshape(n, -1)
        steps = self.steps[index]
        obs[:, -2] = 1.0 - steps * (1.0 / cfg.max_episode_steps)
        obs[:, -1] = (steps % cfg.steps_per_measurement) * (1.0 / cfg.steps_per_measurement)
        np.maximum(obs, self._low, out=obs)
        np.minimum(obs, self._high, out=obs)  # also clips the fine offset to +-FINE_RANGE
        return obs.astype(np.float32)

    def info(self, index=slice(None)) -> dict[str, np.ndarray]:
        """Per-sub-environment diagnostics as fresh arrays over ``index``."""
        idx = index
        cause = self.cause[idx]
        return {
            "is_success": cause == CAPTURE,
            "cause": _CAUSE_NAMES[cause],
            "distance": self.distance[idx].copy(),
            "estimate": self.estimate[idx].copy(),
            "estimate_std": self.estimate_std[idx].copy(),
            "estimate_reliable": self.estimate_reliable[idx].copy(),
            "reading": self.reading[idx].copy(),
        }
