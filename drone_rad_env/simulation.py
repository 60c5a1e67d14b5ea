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
from drone_rad_env.observation import FINE_RANGE, LENGTH_SCALE, RATE_SCALE, READING_DECADES, SPEED_SCALE, ObservationLayout
from drone_rad_env.radiation import MIN_DISTANCE, NOISE_MODELS, dose_rate
from drone_rad_env.scenarios import ScenarioBatch

__all__ = ["RewardWeights", "SimulationConfig", "BatchSimulation", "CAUSES"]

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


class BatchSimulation:
    """``num_envs`` independent searches stepped together.

    State is held in arrays with a leading sub-environment axis. :meth:`load` starts new
    episodes from a :class:`~drone_rad_env.scenarios.ScenarioBatch`, :meth:`step` advances
    them, :meth:`observe` and :meth:`info` report them.
    """

    def __init__(self, num_envs: int, config: SimulationConfig):
        self.num_envs, self.config = num_envs, config
        self.quad = PlanarQuadrotor(config.params)
        self.layout = ObservationLayout(config.obstacle_slots)
        p = config.params
        self._thrust_scale = min(p.max_thrust - p.hover_thrust, p.hover_thrust)
        n, k, c = num_envs, config.obstacle_slots, config.history_capacity
        self.state = np.zeros((n, 6))
        self.source = np.zeros((n, 2))
        self.strength = np.ones(n)
        self.background = np.zeros(n)
        self.obstacles = np.zeros((n, k, 4))
        self.arena = np.tile([-5.0, 10.0, 10.0], (n, 1))
        self.steps = np.zeros(n, dtype=np.int64)
        self.distance = np.zeros(n)
        self.clearance = np.full((n, k), np.inf)
        self.dose_sum = np.zeros(n)  # expected dose integrated over the current interval
        self.position_sum = np.zeros((n, 2))
        self.history_positions = np.zeros((n, c, 2))
        self.history_readings = np.zeros((n, c))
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
        """Affine map of a normalised action ``[..., 2]`` in [-1, 1] to ``[F, M]``; 0 is hover."""
        action = np.asarray(action, dtype=np.float64)
        p = self.config.params
        control = np.empty(action.shape)
        control[..., 0] = p.hover_thrust + self._thrust_scale * action[..., 0]
        control[..., 1] = p.max_moment * action[..., 1]
        return control

    def control_to_action(self, control: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`action_to_control`, clipped to [-1, 1]."""
        control = np.asarray(control, dtype=np.float64)
        p = self.config.params
        action = np.empty(control.shape)
        action[..., 0] = (control[..., 0] - p.hover_thrust) / self._thrust_scale
        action[..., 1] = control[..., 1] / p.max_moment
        return np.clip(action, -1.0, 1.0)

    # -- episodes --------------------------------------------------------------------------------

    def load(self, index: np.ndarray, batch: ScenarioBatch, rngs: list[np.random.Generator]) -> None:
        """Start new episodes in sub-environments ``index`` from ``batch`` (row ``j`` into ``index[j]``).

        The drone takes its first reading while it rests at the start for one measurement
        interval; ``rngs[i]`` (sub-environment ``i``'s generator) draws its noise.
        """
        index = np.asarray(index, dtype=np.int64)
        if batch.obstacles.shape[1] > self.config.obstacle_slots:
            raise ValueError(
                f"the scenario has {batch.obstacles.shape[1]} obstacle rows but the environment has "
                f"{self.config.obstacle_slots} obstacle slots (max_obstacles)"
            )
        self.state[index] = batch.start
        self.source[index] = batch.source
        self.strength[index] = batch.strength
        self.background[index] = batch.background
        self.obstacles[index] = 0.0
        self.obstacles[index, : batch.obstacles.shape[1]] = batch.obstacles
        self.arena[index] = batch.arena
        self.steps[index] = 0
        self.cause[index] = RUNNING
        for j, i in enumerate(index):
            self.names[i] = batch.names[j]
        position = self.state[index, :2]
        self.distance[index] = np.hypot(*(position - self.source[index]).T)
        self.clearance[index] = self._clearance(position, self.obstacles[index])
        self.history_count[index] = 0
        self.history_readings[index] = 0.0
        self.history_positions[index] = 0.0
        self.estimate[index] = position
        self.estimate_strength[index] = 0.0
        self.estimate_std[index] = np.inf
        self.estimate_reliable[index] = False
        self.dose_sum[index] = self._expected_reading(index, position) * self.config.steps_per_measurement
        self.position_sum[index] = position * self.config.steps_per_measurement
        self._record_readings(index, rngs)

    def step(self, action: np.ndarray, index: np.ndarray, rngs: list[np.random.Generator]):
        """Advance sub-environments ``index`` by one control period under normalised ``action`` ``[len(index), 2]``.

        Returns:
            ``(reward, terminated, measured)`` arrays over ``index``; ``measured`` marks the
            sub-environments that took a reading this step. ``rngs[i]`` is sub-environment
            ``i``'s generator.
        """
        cfg = self.config
        weights = cfg.reward
        action = np.clip(action, -1.0, 1.0)
        control = self.action_to_control(action)
        state = self.quad.step(self.state[index], control, cfg.control_period, cfg.physics_substeps)
        self.state[index] = state
        self.steps[index] += 1
        position = state[:, :2]
        previous_distance = self.distance[index]
        distance = np.hypot(position[:, 0] - self.source[index, 0], position[:, 1] - self.source[index, 1])
        self.distance[index] = distance
        clearance = self._clearance(position, self.obstacles[index])
        self.clearance[index] = clearance

        self.dose_sum[index] += self._expected_reading(index, position)
        self.position_sum[index] += position
        measured = self.steps[index] % cfg.steps_per_measurement == 0
        if measured.any():
            which = np.flatnonzero(measured)
            self._record_readings(index[which], rngs)

        arena = self.arena[index]
        collided = np.any(clearance < 0.0, axis=1)
        outside = (position[:, 0] < arena[:, 0]) | (position[:, 0] > arena[:, 1]) | (position[:, 1] < 0.0) | (position[:, 1] > arena[:, 2])
        speed = np.hypot(state[:, 3], state[:, 4])
        captured = (distance <= cfg.capture_radius) & (speed <= cfg.capture_speed)
        cause = np.where(collided, COLLISION, np.where(outside, OUT_OF_ARENA, np.where(captured, CAPTURE, RUNNING)))
        self.cause[index] = cause
        reward = (
            weights.progress * (previous_distance - distance)
            - weights.time
            - weights.control * 0.5 * np.sum(action * action, axis=1)
            + weights.capture * (cause == CAPTURE)
            - weights.crash * ((cause == COLLISION) | (cause == OUT_OF_ARENA))
        )
        return reward, cause != RUNNING, measured

    def _expected_reading(self, index: np.ndarray, position: np.ndarray) -> np.ndarray:
        return dose_rate(
            position, self.source[index], self.strength[index], self.obstacles[index],
            self.background[index], min_distance=self.config.min_distance,
        )

    @staticmethod
    def _clearance(position: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
        """Distance ``[n, K]`` from each drone to each obstacle's surface; empty slots are +inf."""
        gap = np.hypot(position[:, None, 0] - obstacles[..., 0], position[:, None, 1] - obstacles[..., 1]) - obstacles[..., 2]
        return np.where(obstacles[..., 2] > 0.0, gap, np.inf)

    def _record_readings(self, index: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """Close the measurement interval of ``index``: draw the readings, refit the estimate."""
        cfg = self.config
        samples = cfg.steps_per_measurement
        mean_rate = self.dose_sum[index] / samples
        if cfg.noise == "poisson":
            # One draw from each sub-environment's own generator keeps them independent.
            counts = [rngs[i].poisson(rate * cfg.measurement_interval) for i, rate in zip(index, mean_rate)]
            reading = np.asarray(counts, dtype=np.float64) / cfg.measurement_interval
        else:
            reading = mean_rate
        position = self.position_sum[index] / samples
        self.dose_sum[index] = 0.0
        self.position_sum[index] = 0.0
        self.reading[index] = reading

        full = self.history_count[index] >= cfg.history_capacity
        if full.any():  # past the time limit (no TimeLimit): keep the most recent readings
            rows = index[full]
            self.history_readings[rows] = np.roll(self.history_readings[rows], -1, axis=1)
            self.history_positions[rows] = np.roll(self.history_positions[rows], -1, axis=1)
            self.history_count[rows] -= 1
        slot = self.history_count[index]
        self.history_readings[index, slot] = reading
        self.history_positions[index, slot] = position
        self.history_count[index] += 1

        fit = index[self.history_count[index] >= 3]
        if fit.size:
            valid = np.arange(cfg.history_capacity) < self.history_count[fit, None]
            previous = np.where(np.isfinite(self.estimate_std[fit])[:, None], self.estimate[fit], np.nan)
            arena = self.arena[fit]
            result = estimate_sources(
                self.history_positions[fit], self.history_readings[fit], valid,
                background=self.background[fit], obstacles=self.obstacles[fit], initial=previous,
                bounds=np.stack([arena[:, 0], arena[:, 1], np.zeros(fit.size), arena[:, 2]], axis=1),
                dwell=cfg.measurement_interval, min_distance=cfg.min_distance,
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

    def observe(self, index: np.ndarray | None = None) -> np.ndarray:
        """Observations ``[len(index), D]`` (float32, a fresh array) of :class:`ObservationLayout`."""
        idx = slice(None) if index is None else index
        layout, cfg = self.layout, self.config
        state, arena = self.state[idx], self.arena[idx]
        n = state.shape[0]
        obs = np.empty((n, layout.size))
        x, y = state[:, 0], state[:, 1]
        obs[:, 0] = (x - arena[:, 0]) / LENGTH_SCALE
        obs[:, 1] = (arena[:, 1] - x) / LENGTH_SCALE
        obs[:, 2] = y / LENGTH_SCALE
        obs[:, 3] = (arena[:, 2] - y) / LENGTH_SCALE
        obs[:, 4] = np.sin(state[:, 2])
        obs[:, 5] = np.cos(state[:, 2])
        obs[:, 6:8] = state[:, 3:5] / SPEED_SCALE
        obs[:, 8] = state[:, 5] / RATE_SCALE
        obs[:, 9] = np.log10(1.0 + self.reading[idx]) / READING_DECADES
        obs[:, 10] = np.log10(1.0 + self.background[idx]) / READING_DECADES
        offset = self.estimate[idx] - state[:, :2]
        obs[:, 11:13] = offset / LENGTH_SCALE
        obs[:, 13:15] = np.clip(offset, -FINE_RANGE, FINE_RANGE)
        obs[:, 15] = self.estimate_reliable[idx]
        obs[:, 16] = np.minimum(self.estimate_std[idx] / LENGTH_SCALE, 1.0)
        k = cfg.obstacle_slots
        if k:
            clearance = self.clearance[idx]
            order = np.argsort(clearance, axis=1, kind="stable")
            obstacles = np.take_along_axis(self.obstacles[idx], order[..., None], axis=1)
            present = obstacles[..., 2] > 0.0
            block = np.empty((n, k, layout.obstacle_width))
            block[..., 0] = present
            block[..., 1] = (obstacles[..., 0] - x[:, None]) / LENGTH_SCALE
            block[..., 2] = (obstacles[..., 1] - y[:, None]) / LENGTH_SCALE
            block[..., 3] = obstacles[..., 2] / LENGTH_SCALE
            block[..., 4] = np.take_along_axis(clearance, order, axis=1) / LENGTH_SCALE
            block[..., 5] = obstacles[..., 3]
            start = layout.obstacle_start
            obs[:, start : start + k * layout.obstacle_width] = np.where(present[..., None], block, 0.0).reshape(n, -1)
        obs[:, -2] = 1.0 - self.steps[idx] / cfg.max_episode_steps
        obs[:, -1] = (self.steps[idx] % cfg.steps_per_measurement) / cfg.steps_per_measurement
        return np.clip(obs, layout.low, layout.high).astype(np.float32)

    def info(self, index: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Per-sub-environment diagnostics as fresh arrays over ``index``."""
        idx = slice(None) if index is None else index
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
