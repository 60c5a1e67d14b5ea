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
from drone_rad_env.radiation import MIN_DISTANCE, NOISE_MODELS, dose_rate, sample_readings, unshielded_rate
from drone_rad_env.scenarios import ScenarioBatch

__all__ = ["RewardWeights", "SimulationConfig", "BatchSimulation", "CAUSES", "action_to_control", "control_to_action"]

CAUSES = ("", "capture", "collision", "out_of_arena")
"""Why an episode terminated, by code: 0 still flying, then capture, collision, out of arena."""
RUNNING, CAPTURE, COLLISION, OUT_OF_ARENA = range(4)
_CAUSE_NAMES = np.array(CAUSES, dtype=object)
_ALL = slice(None)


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


def _control_map(params: QuadrotorParams) -> tuple[np.ndarray, np.ndarray]:
    """``(scale, offset)`` of the affine map ``control = scale * action + offset``."""
    return np.array([_thrust_scale(params), params.max_moment]), np.array([params.hover_thrust, 0.0])


def action_to_control(action: np.ndarray, params: QuadrotorParams, control_map=None) -> np.ndarray:
    """Affine map of normalised actions ``[..., 2]`` in [-1, 1] to ``[F, M]``; the action 0 is hover.

    ``F = m g + s a_0`` with ``s = min(F_max - m g, m g)`` and ``M = M_max a_1``. ``control_map``
    is :func:`_control_map` of ``params``, when the caller keeps it.
    """
    scale, offset = _control_map(params) if control_map is None else control_map
    control = np.multiply(np.asarray(action, dtype=np.float64), scale)
    control += offset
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
    episodes from a :class:`~drone_rad_env.scenarios.ScenarioBatch` in the sub-environments
    ``index`` (an integer array, or ``slice(None)`` for all of them), :meth:`step` advances all
    of them, :meth:`observe` and :meth:`info` report them.

    Everything that stays fixed over an episode (the observation's background, obstacle radius
    and mu features, the wall offsets, the search bounds, which obstacle slots are filled) is
    prepared once by :meth:`load`, and the features that change only with a reading by
    :meth:`_record_readings`, so that a step computes only what the step changes: at small batch
    sizes the cost of a step is the number of numpy calls it makes.
    """

    def __init__(self, num_envs: int, config: SimulationConfig):
        self.num_envs, self.config = num_envs, config
        self.quad = PlanarQuadrotor(config.params)
        self.layout = layout = ObservationLayout(config.obstacle_slots)
        self._low, self._high32 = layout.low.astype(np.float64), layout.high  # the clip of observe
        self._control_map = _control_map(config.params)
        n, k, c = num_envs, config.obstacle_slots, config.history_capacity
        self.state = np.zeros((n, 6))
        self.source = np.zeros((n, 2))
        self.strength = np.ones(n)
        self.background = np.zeros(n)
        self.obstacles = np.zeros((n, k, 4))
        self.attenuating = np.zeros(n, dtype=bool)
        self._any_attenuating = False  # self.attenuating.any(), kept by load
        self.arena = np.tile([-5.0, 10.0, 10.0], (n, 1))
        self.steps = np.zeros(n, dtype=np.int64)
        self.distance = np.zeros(n)
        self.clearance = np.full((n, k), np.inf)
        # Sums over the current measurement interval's steps of the expected count rate, of the
        # position and of its square (for the spread of the interval's path): (D, x, y, x^2, y^2).
        self._interval = np.zeros((n, 5))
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
        # Per-episode constants, set by load.
        self._bounds = np.zeros((n, 4))  # the estimator's search bounds (x_min, x_max, 0, ceiling)
        self._wall_offset = np.zeros((n, 4))  # (-x_min, x_max, 0, ceiling), see _geometry
        self._slot_pad = np.full((n, k), np.inf)  # 0 for a filled obstacle slot, inf for an empty one
        self._slot_scale = np.zeros((n, k))  # 1 / LENGTH_SCALE for a filled slot, 0 for an empty one
        self._neg_slot_scale = np.zeros((n, k, 1))
        self._targets = np.zeros((n, 1 + k, 2))  # the source, then the obstacle centres
        self._target_radius = np.zeros((n, 1 + k))  # 0, then the obstacle radii
        # Per-step geometry, set by step and load (see _geometry).
        self._walls = np.zeros((n, 4))  # x - x_min, x_max - x, y, ceiling - y
        self._obstacle_offset = np.zeros((n, k, 2))  # drone minus obstacle centre
        self._gap = np.zeros((n, k))  # distance to each obstacle's surface (finite for empty slots)
        self._source_offset = np.zeros((n, 2))  # drone minus source
        self._phase = np.zeros(n, dtype=np.int64)  # steps % steps_per_measurement
        # The observation as float64 features before clipping. Columns that change only at a
        # reading or a reset are written then; observe() fills in the others.
        self._features = np.zeros((n, layout.size))
        self._block = np.zeros((n, k, layout.obstacle_width))  # obstacle features in slot order
        self._feature_block = self._block_view()
        self._rows = np.arange(n)[:, None]
        self._velocity_scale = np.array([1.0 / SPEED_SCALE, 1.0 / SPEED_SCALE, 1.0 / RATE_SCALE])
        self._wall_index = np.array([0, 0, 1, 1])
        self._wall_sign = np.array([1.0, -1.0, 1.0, -1.0])
        self._samples, self._capacity = config.steps_per_measurement, c  # properties, read once
        self._ids = np.arange(n)
        self._slots = np.arange(c)
        w = config.reward  # the reward's terminal term by cause: running, capture, collision, out of arena
        self._outcome_reward = np.array([0.0, w.capture, -w.crash, -w.crash])

    def _block_view(self) -> np.ndarray:
        """The obstacle block of ``_features`` as a view ``[n, K, width]``, written in place by observe."""
        layout, n, k = self.layout, self.num_envs, self.config.obstacle_slots
        start = layout.obstacle_start
        view = self._features[:, start : start + k * layout.obstacle_width].reshape(n, k, layout.obstacle_width)
        assert k == 0 or np.shares_memory(view, self._features)
        return view

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._feature_block = self._block_view()  # pickling turns the view into a copy

    # -- actions -------------------------------------------------------------------------------

    def action_to_control(self, action: np.ndarray) -> np.ndarray:
        """Thrust and moment ``[..., 2]`` for normalised actions; see :func:`action_to_control`."""
        return action_to_control(action, self.config.params, self._control_map)

    def control_to_action(self, control: np.ndarray) -> np.ndarray:
        """Normalised actions for ``[F, M]``; see :func:`control_to_action`."""
        return control_to_action(control, self.config.params)

    # -- episodes --------------------------------------------------------------------------------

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
        targets = np.concatenate([batch.source[:, None, :], obstacles[..., 0:2]], axis=1)
        self._targets[index] = targets
        self._target_radius[index, 1:] = obstacles[..., 2]
        attenuating = (obstacles[..., 3] > 0.0).any(axis=1)
        self.attenuating[index] = attenuating
        self._any_attenuating = bool(self.attenuating.any())
        arena = batch.arena
        self.arena[index] = arena
        bounds = np.zeros((len(batch), 4))
        bounds[:, 0:2] = arena[:, 0:2]
        bounds[:, 3] = arena[:, 2]
        self._bounds[index] = bounds
        bounds[:, 0] = -arena[:, 0]  # now the wall offsets (-x_min, x_max, 0, ceiling)
        self._wall_offset[index] = bounds
        self.steps[index] = 0
        self._phase[index] = 0
        self.cause[index] = RUNNING
        if isinstance(index, slice) and len(batch) == self.num_envs:
            self.names[:] = batch.names
        else:
            for j, i in enumerate(self._ids[index].tolist()):
                self.names[i] = batch.names[j]

        # the observation's per-episode features
        present = obstacles[..., 2] > 0.0
        self._slot_pad[index] = np.where(present, 0.0, np.inf)
        slot_scale = present * (1.0 / LENGTH_SCALE)
        self._slot_scale[index] = slot_scale
        self._neg_slot_scale[index] = -slot_scale[..., None]
        block = np.zeros(obstacles.shape[:2] + (self.layout.obstacle_width,))
        block[..., 0] = present
        block[..., 3] = obstacles[..., 2] * slot_scale
        block[..., 5] = obstacles[..., 3]
        self._block[index] = block
        self._features[index, 10] = np.log10(1.0 + batch.background) * (1.0 / READING_DECADES)

        position = batch.start[:, :2]
        offset, reach, margins = self._geometry(position, index)
        self._source_offset[index], self._obstacle_offset[index] = offset[:, 0], offset[:, 1:]
        self.distance[index], self._gap[index] = reach[:, 0], reach[:, 1:]
        self._walls[index], self.clearance[index] = margins[:, :4], margins[:, 4:]
        # (The history rows are not cleared: entries past history_count are never read.)
        self.history_count[index] = 0
        self.estimate[index] = position
        self.estimate_strength[index] = 0.0
        self.estimate_std[index] = np.inf
        self.estimate_reliable[index] = False
        self._features[index, 15] = 0.0
        self._features[index, 16] = np.inf
        # The first interval: at rest at the start for steps_per_measurement steps.
        sums = self._interval_terms(index, position, offset[:, 0])
        sums *= self._samples
        self._interval[index] = 0.0
        self._record_readings(index, rngs, sums)

    def step(self, action: np.ndarray, rngs: list[np.random.Generator], hold: np.ndarray | None = None):
        """Advance every sub-environment by one control period under normalised ``action`` ``[n, 2]``.

        ``hold`` marks sub-environments that are about to be reloaded: they are stepped with the
        others (cheaper than cutting them out of every array) but take no reading, so that they
        draw nothing from their generators; whatever else the step leaves in them, :meth:`load`
        overwrites.

        Returns:
            ``(reward, terminated, measured)`` arrays over all sub-environments; ``measured``
            marks the sub-environments that took a reading this step. ``rngs[i]`` is
            sub-environment ``i``'s generator.
        """
        cfg = self.config
        weights = cfg.reward
        action = np.maximum(action, -1.0)  # clip to [-1, 1] (np.clip costs more calls)
        np.minimum(action, 1.0, out=action)
        state = self.quad.step(self.state, self.action_to_control(action), cfg.control_period, cfg.physics_substeps)
        self.state = state
        self.steps += 1
        position = state[:, :2]
        x, y = position[:, 0], position[:, 1]
        previous_distance = self.distance
        offset, reach, margins = self._geometry(position, _ALL)
        self._source_offset, self._obstacle_offset = offset[:, 0], offset[:, 1:]
        distance = self.distance = reach[:, 0]
        self._gap = reach[:, 1:]
        self._walls, self.clearance = margins[:, :4], margins[:, 4:]

        self._interval += self._interval_terms(_ALL, position, self._source_offset)
        phase = self._phase = self.steps % self._samples
        measured = phase == 0
        if hold is not None:
            measured &= ~hold
        count = np.count_nonzero(measured)
        if count == self.num_envs:
            self._record_readings(_ALL, rngs)
        elif count:
            self._record_readings(np.flatnonzero(measured), rngs)

        reward = np.subtract(previous_distance, distance)
        if weights.progress != 1.0:
            reward *= weights.progress
        reward -= weights.time
        effort = action * action
        effort = effort[:, 0] + effort[:, 1]
        effort *= 0.5 * weights.control
        reward -= effort
        negative = margins < 0.0
        near = distance <= cfg.capture_radius
        if not (negative.any() or near.any()):  # the common step: nothing happens anywhere
            cause = self.cause = np.zeros(self.num_envs, dtype=np.int64)
            return reward, cause != RUNNING, measured
        outside = negative[:, :4].any(axis=1)  # x < x_min, x > x_max, y < 0 or y > ceiling
        collided = negative[:, 4:].any(axis=1)
        captured = near & (np.hypot(state[:, 3], state[:, 4]) <= cfg.capture_speed)
        crashed = collided | outside
        cause = self.cause = np.where(crashed, OUT_OF_ARENA - collided, captured)  # collision first, then out of arena, then capture
        reward += self._outcome_reward[cause]  # + capture on a capture, - crash on a crash
        return reward, cause != RUNNING, measured

    def _geometry(self, position: np.ndarray, index):
        """Where drones at ``position`` ``[m, 2]`` are relative to everything of sub-environments ``index``.

        Returns:
            ``offset`` ``[m, 1 + K, 2]``, the drone minus the source and minus each obstacle's
            centre; ``reach`` ``[m, 1 + K]``, the distance to the source, then to each
            obstacle's surface (finite for an empty slot); ``margins`` ``[m, 4 + K]``, the
            distances to the left and right walls, the ground and the ceiling (written
            ``(x, -x, y, -y) + (-x_min, x_max, 0, ceiling)``), then the clearance of each
            obstacle (+inf for an empty slot): the drone is out of the arena or in an obstacle
            where one is negative. One array for each, so that each takes a few calls for all.
        """
        offset = position[:, None, :] - self._targets[index]
        reach = np.hypot(offset[..., 0], offset[..., 1])
        reach -= self._target_radius[index]
        margins = np.empty((position.shape[0], 4 + self.config.obstacle_slots))
        walls = np.multiply(position.take(self._wall_index, axis=1), self._wall_sign, out=margins[:, :4])
        walls += self._wall_offset[index]
        np.add(reach[:, 1:], self._slot_pad[index], out=margins[:, 4:])
        return offset, reach, margins

    def _interval_terms(self, index, position: np.ndarray, source_offset: np.ndarray) -> np.ndarray:
        """This step's terms ``[m, 5]`` of the interval sums: the expected reading at ``position``,
        the position and its square. ``source_offset`` is the drone minus the source."""
        terms = np.empty((position.shape[0], 5))
        if self._any_attenuating and self.attenuating[index].any():
            terms[:, 0] = dose_rate(
                position, self.source[index], self.strength[index], self.obstacles[index],
                self.background[index], min_distance=self.config.min_distance,
            )
        else:
            # No obstacle attenuates: the inverse-square law alone, from the offsets at hand (their
            # sign does not matter to it). Chords through obstacles matter only where one attenuates.
            rate = unshielded_rate(
                source_offset[:, 0], source_offset[:, 1], self.strength[index], self.config.min_distance, out=terms[:, 0]
            )
            rate += self.background[index]
        terms[:, 1:3] = position
        np.multiply(position, position, out=terms[:, 3:5])
        return terms

    def _record_readings(self, index, rngs: list[np.random.Generator], sums=None) -> None:
        """Close the measurement interval of ``index``: draw the readings, refit the estimate.

        ``sums`` ``[m, 5]`` are the interval's sums (see ``_interval``) when they are not the
        accumulators (which are then cleared).
        """
        cfg = self.config
        means = (self._interval[index] if sums is None else sums) / self._samples
        if sums is None:
            self._interval[index] = 0.0
        mean_rate, position = means[:, 0], means[:, 1:3]
        square = position * position
        # the path's variance about its mean position, Var(x) + Var(y)
        means[:, 3:5] -= square
        path_variance = np.maximum(means[:, 3] + means[:, 4], 0.0)
        ids = self._ids[index] if isinstance(index, slice) else index
        if cfg.noise == "none":
            reading = mean_rate
        else:  # one draw from each sub-environment's own generator keeps them independent
            reading = sample_readings(mean_rate, cfg.measurement_interval, cfg.noise, [rngs[i] for i in ids.tolist()])
        self.reading[index] = reading
        self._features[index, 9] = np.log10(1.0 + reading) * (1.0 / READING_DECADES)

        count = self.history_count[index]
        full = count >= self._capacity
        if full.any():  # past the time limit (no TimeLimit): keep the most recent readings
            rows = ids[full]
            self.history_readings[rows] = np.roll(self.history_readings[rows], -1, axis=1)
            self.history_positions[rows] = np.roll(self.history_positions[rows], -1, axis=1)
            self.history_path_variance[rows] = np.roll(self.history_path_variance[rows], -1, axis=1)
            self.history_count[rows] -= 1
            count = self.history_count[index]
        self.history_readings[ids, count] = reading
        self.history_positions[ids, count] = position
        self.history_path_variance[ids, count] = path_variance
        count = count + 1
        self.history_count[index] = count

        # The estimator runs from the third reading on; before that it has nothing to fit.
        fitting = count >= 3
        if not fitting.any():
            return
        fit = ids[fitting]
        count = count[fitting]
        valid = self._slots < count[:, None]
        std = self.estimate_std[fit]
        previous = self.estimate[fit]
        previous[~np.isfinite(std)] = np.nan  # no previous estimate: no warm start
        result = estimate_sources(
            self.history_positions[fit], self.history_readings[fit], valid,
            background=self.background[fit],
            obstacles=self.obstacles[fit] if self._any_attenuating and self.attenuating[fit].any() else None,
            initial=previous,
            bounds=self._bounds[fit],
            dwell=cfg.measurement_interval, path_variance=self.history_path_variance[fit],
            min_distance=cfg.min_distance,
        )
        self.estimate[fit] = result.position
        self.estimate_strength[fit] = result.strength
        self.estimate_std[fit] = result.position_std
        self.estimate_reliable[fit] = result.reliable
        self._features[fit, 15] = result.reliable
        self._features[fit, 16] = result.position_std * (1.0 / LENGTH_SCALE)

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
        """Observations ``[n, D]`` (float32, a fresh array) of :class:`ObservationLayout`.

        The features of every sub-environment are brought up to date (a handful of calls on
        the whole batch), then those of ``index`` are clipped to their bounds into the result.
        """
        cfg, features, state = self.config, self._features, self.state
        np.multiply(self._walls, 1.0 / LENGTH_SCALE, out=features[:, 0:4])
        theta = state[:, 2]
        np.sin(theta, out=features[:, 4])
        np.cos(theta, out=features[:, 5])
        np.multiply(state[:, 3:6], self._velocity_scale, out=features[:, 6:9])
        offset = np.subtract(self.estimate, state[:, :2], out=features[:, 13:15])  # the fine offset, clipped below
        np.multiply(offset, 1.0 / LENGTH_SCALE, out=features[:, 11:13])
        if cfg.obstacle_slots:
            block = self._block
            # (centre - drone) / LENGTH_SCALE and clearance / LENGTH_SCALE; zeros in empty slots
            np.multiply(self._obstacle_offset, self._neg_slot_scale, out=block[..., 1:3])
            np.multiply(self._gap, self._slot_scale, out=block[..., 4])
            order = self.clearance.argsort(axis=1, kind="stable")  # nearest first, empty slots (inf) last
            self._feature_block[...] = block[self._rows, order]
        time_left = np.multiply(self.steps, 1.0 / cfg.max_episode_steps, out=features[:, -2])
        np.subtract(1.0, time_left, out=time_left)
        np.multiply(self._phase, 1.0 / self._samples, out=features[:, -1])
        features = features[index]
        obs = np.empty(features.shape, dtype=np.float32)
        # Clip in float64 and round to float32 in one pass; the bounds are float32 numbers, so
        # rounding after clipping or before it gives the same result.
        np.maximum(features, self._low, out=obs, casting="same_kind")
        np.minimum(obs, self._high32, out=obs)  # also clips the fine offset to +-FINE_RANGE
        return obs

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
