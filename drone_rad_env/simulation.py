"""The search simulation behind both environments: the composed parts, stepped as one batch.

:class:`DroneRadEnv` runs a batch of one, :class:`DroneRadVectorEnv` a batch of ``N``; both
call :class:`BatchSimulation`, so the two cannot drift apart. A step of the batch is one
compiled call that, for every sub-environment, flies the drone (:mod:`~drone_rad_env.dynamics`),
lets the detector integrate the dose and close its interval (:mod:`~drone_rad_env.sensor`,
:mod:`~drone_rad_env.radiation`), updates the posterior (:mod:`~drone_rad_env.belief`), judges
the step (:mod:`~drone_rad_env.task`) and writes the observation
(:mod:`~drone_rad_env.observation`); sub-environments due for a new episode draw their scene
(:mod:`~drone_rad_env.scenarios`) in the same call. Every sub-environment draws its random
numbers from its own stream (:mod:`~drone_rad_env.streams`), and its computation does not
depend on the others in the batch: a vector env of ``N`` equals ``N`` scalar envs.

Large batches run the same kernel compiled with ``parallel=True`` (sub-environments spread
over numba's threads, ``NUMBA_NUM_THREADS`` or ``numba.set_num_threads``); small ones, and any
batch when numba's threading layer cannot be called from several Python threads at once, run
it serially.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit, prange

from drone_rad_env import belief as _belief
from drone_rad_env import sensor as _sensor
from drone_rad_env.config import DroneRadConfig
from drone_rad_env.dynamics import QuadrotorParams, rk4_step
from drone_rad_env.observation import ObservationLayout, encode
from drone_rad_env.parallel import PARALLEL_BATCH, parallel_is_safe, serial_and_parallel
from drone_rad_env.radiation import expected_rate
from drone_rad_env.scenarios import Scenario, ScenarioBatch, sample_scene, source_support
from drone_rad_env.streams import RandomStreams
from drone_rad_env.task import (CAPTURE, CAUSES, OUT_OF_ARENA, REWARD_TERMS, RUNNING, finite_state, information_term,
                                outcome, reward_terms)

__all__ = ["BatchSimulation", "action_to_control", "control_to_action", "PARALLEL_BATCH"]

_INFORMATION = REWARD_TERMS.index("information")
_CAUSE_NAMES = np.array(CAUSES, dtype=object)
_ENTROPY = _belief.ENTROPY
# columns of the per-batch constant row
(_C_DT, _C_SUBSTEPS, _C_SPM, _C_CAPTURE_RADIUS, _C_CAPTURE_SPEED, _C_MAX_STEPS, _C_POISSON, _C_INTERVAL, _C_R_MIN,
 _C_SLOTS, _C_THRUST_SCALE, _C_THRUST_OFFSET, _C_MOMENT_SCALE, _C_IMAGES) = range(14)
_N_CONSTANTS = 14


def action_to_control(action: np.ndarray, params: QuadrotorParams) -> np.ndarray:
    """Affine map of normalised actions ``[..., 2]`` in [-1, 1] to ``[F, M]``; the action 0 is hover.

    ``F = m g + s a_0`` with ``s = min(F_max - m g, m g)`` (:attr:`QuadrotorParams.thrust_span`)
    and ``M = M_max a_1``: the action's range is the quadrotor's control limits.
    """
    action = np.asarray(action, dtype=np.float64)
    control = np.empty(action.shape)
    control[..., 0] = params.hover_thrust + params.thrust_span * action[..., 0]
    control[..., 1] = params.max_moment * action[..., 1]
    return control


def control_to_action(control: np.ndarray, params: QuadrotorParams) -> np.ndarray:
    """The inverse of :func:`action_to_control`, clipped to [-1, 1]."""
    control = np.asarray(control, dtype=np.float64)
    action = np.empty(control.shape)
    action[..., 0] = (control[..., 0] - params.hover_thrust) / params.thrust_span
    action[..., 1] = control[..., 1] / params.max_moment
    return np.clip(action, -1.0, 1.0)


def _batch_kernel(reset, advance, actions, generate, given_start, given_source, given_obstacles, given_arena, generator,
                  constants, params, weights, strength_prior, belief_settings, relative_error,
                  pool, cursor, state, steps, scene, obstacles, arena, attenuating, interval, positions, readings,
                  paths, counts, last_reading, cells, prior, belief_params, log_mass, report, modes, image, cause,
                  distance, terms, order, observations):
    """Start a new episode where ``reset``, and step each other sub-environment where ``advance`` by
    one control period; returns the largest cursor of the random streams.

    A new episode draws its scene from the sub-environment's stream (``generate``) or takes
    the given one (row ``i`` of ``given_*``), then takes its first reading while the drone rests
    at the start for one measurement interval. Arrays hold one row per sub-environment; see
    :class:`BatchSimulation` for each.
    """
    n = state.shape[0]
    dt, substeps, spm = constants[_C_DT], int(constants[_C_SUBSTEPS]), int(constants[_C_SPM])
    dwell, poisson, r_min = constants[_C_INTERVAL], constants[_C_POISSON] > 0.5, constants[_C_R_MIN]
    slots, max_steps = int(constants[_C_SLOTS]), constants[_C_MAX_STEPS]
    images = constants[_C_IMAGES] > 0.5
    for i in prange(n):
        if reset[i]:
            _start_episode(i, generate, given_start, given_source, given_obstacles, given_arena, generator, pool, cursor,
                           state, steps, scene, obstacles, arena, attenuating, interval, positions, readings, paths,
                           counts, last_reading, cells, prior, belief_params, log_mass, report, modes, image, cause, distance,
                           terms, strength_prior, dwell, poisson, r_min, spm, relative_error, belief_settings, images)
        elif advance[i]:
            # fly: the action clipped to [-1, 1], mapped to thrust and moment, held for dt
            a0, a1 = min(max(actions[i, 0], -1.0), 1.0), min(max(actions[i, 1], -1.0), 1.0)
            thrust = constants[_C_THRUST_OFFSET] + constants[_C_THRUST_SCALE] * a0
            moment = constants[_C_MOMENT_SCALE] * a1
            x0, y0 = state[i, 0], state[i, 1]
            before = state[i].copy()
            rk4_step(before, thrust, moment, dt, substeps, params, state[i])
            steps[i] += 1
            previous = distance[i]
            diverged = not finite_state(state[i])
            if diverged:  # (floats overflowed: extreme parameters or a start of extreme speed) lost, where it was
                state[i, :] = before
            code, d = outcome(x0, y0, state[i], scene[i], obstacles[i], arena[i], constants[_C_CAPTURE_RADIUS],
                              constants[_C_CAPTURE_SPEED])
            if diverged:
                code = OUT_OF_ARENA
            cause[i], distance[i] = code, d
            clipped = np.empty(2)
            clipped[0], clipped[1] = a0, a1
            reward_terms(previous, d, clipped, code, weights, terms[i])
            # sense: this step's expected rate, and the reading when the interval closes
            x, y = state[i, 0], state[i, 1]
            rate = expected_rate(x, y, scene[i, 0], scene[i, 1], scene[i, 2], obstacles[i], scene[i, 3], r_min)
            _sensor.accumulate(interval[i], x, y, rate, 1.0, (steps[i] - 1) % spm >= spm // 2)
            if steps[i] % spm == 0:
                entropy_before = report[i, _ENTROPY]
                _measure(i, x, y, pool, cursor, interval, positions, readings, paths, counts, last_reading, cells,
                         prior, belief_params, obstacles, attenuating, log_mass, report, modes, image, dwell, poisson,
                         belief_settings, images)
                terms[i, _INFORMATION] = information_term(entropy_before, report[i, _ENTROPY], weights)
        else:
            continue
        phase = (steps[i] % spm) / spm
        encode(observations[i], state[i], arena[i], last_reading[i], scene[i, 3], report[i], obstacles[i], steps[i],
               max_steps, phase, slots, order[i])
    deepest = 0  # the largest cursor: whether any pool needs refilling before the next call
    for i in range(n):
        deepest = max(deepest, cursor[i])
    return deepest


_batch_serial, _batch_parallel = serial_and_parallel(_batch_kernel)


@njit(cache=True)
def _measure(i, x, y, pool, cursor, interval, positions, readings, paths, counts, last_reading, cells, prior,
             belief_params, obstacles, attenuating, log_mass, report, modes, image, dwell, poisson, belief_settings, images):
    """Close sub-environment ``i``'s interval at ``(x, y)``: the reading, the posterior (and its image
    when ``images``), a new interval."""
    u1, u2 = pool[i, cursor[i]], pool[i, cursor[i] + 1]
    cursor[i] += 2
    reading = _sensor.close_interval(interval[i], x, y, dwell, poisson, u1, u2, positions[i], readings[i], paths[i],
                                     counts, i)
    last_reading[i] = reading
    n = counts[i]
    _belief.add_reading(cells[i], belief_params[i], obstacles[i], attenuating[i], reading, paths[i, n - 1])
    if n == 1:
        modes[i, :, :] = np.nan
    _belief.summarize(cells[i], prior[i], belief_params[i], obstacles[i], attenuating[i], positions[i], readings[i],
                      paths[i], n, modes[i], belief_settings, log_mass[i], report[i])
    if images:
        _belief_image(log_mass[i], image[i])
    _sensor.clear_interval(interval[i], x, y)


@njit(cache=True)
def _belief_image(log_mass, image):
    """The posterior's cell masses scaled to their peak, as float32 (0 where there is no mass)."""
    top = -np.inf
    for iy in range(log_mass.shape[0]):
        for ix in range(log_mass.shape[1]):
            top = max(top, log_mass[iy, ix])
    for iy in range(log_mass.shape[0]):
        for ix in range(log_mass.shape[1]):
            value = log_mass[iy, ix]
            image[iy, ix] = math.exp(value - top) if value > -np.inf else 0.0


@njit(cache=True)
def _start_episode(i, generate, given_start, given_source, given_obstacles, given_arena, generator, pool, cursor, state,
                   steps, scene, obstacles, arena, attenuating, interval, positions, readings, paths, counts,
                   last_reading, cells, prior, belief_params, log_mass, report, modes, image, cause, distance, terms,
                   strength_prior, dwell, poisson, r_min, spm, relative_error, belief_settings, images):
    """A new episode in sub-environment ``i``: its scene, the drone at rest at the start, the first reading."""
    if generate:
        counter = np.empty(1, dtype=np.int64)
        counter[0] = cursor[i]
        sample_scene(pool[i], counter, generator, state[i], scene[i], obstacles[i])
        cursor[i] = counter[0]
        arena[i, 0], arena[i, 1], arena[i, 2] = generator[0], generator[1], generator[2]
    else:
        for c in range(6):
            state[i, c] = given_start[i, c]
        for c in range(4):
            scene[i, c] = given_source[i, c]
        for j in range(obstacles.shape[1]):
            for c in range(4):
                obstacles[i, j, c] = given_obstacles[i, j, c]
        for c in range(3):
            arena[i, c] = given_arena[i, c]
    attenuating[i] = False
    for j in range(obstacles.shape[1]):
        if obstacles[i, j, 2] > 0.0 and obstacles[i, j, 3] > 0.0:
            attenuating[i] = True
    steps[i] = 0
    cause[i] = RUNNING
    for c in range(terms.shape[1]):
        terms[i, c] = 0.0
    x, y = state[i, 0], state[i, 1]
    distance[i] = math.hypot(x - scene[i, 0], y - scene[i, 1])
    bp = belief_params[i]
    bp[_belief.X_MIN], bp[_belief.X_MAX], bp[_belief.CEILING] = arena[i, 0], arena[i, 1], arena[i, 2]
    bp[_belief.LOG_K_LOW], bp[_belief.LOG_K_HIGH] = strength_prior[0], strength_prior[1]
    bp[_belief.BACKGROUND], bp[_belief.DWELL] = scene[i, 3], dwell
    bp[_belief.COUNTING] = 1.0 if poisson else 0.0
    bp[_belief.REL_ERROR], bp[_belief.R_MIN] = relative_error, r_min
    # the position prior: where the generator puts sources for a drawn scene, the arena for a given one
    bp[_belief.PRIOR_MARGIN] = bp[_belief.EXCLUDED_RADIUS] = bp[_belief.PRIOR_CLEARANCE] = 0.0
    bp[_belief.EXCLUDED_X], bp[_belief.EXCLUDED_Y] = x, y
    if generate:
        bp[_belief.PRIOR_MARGIN], bp[_belief.EXCLUDED_RADIUS], bp[_belief.PRIOR_CLEARANCE] = source_support(generator, x, y)
    _belief.clear_cells(cells[i], prior[i], bp, obstacles[i])
    counts[i] = 0
    # the first interval: at rest at the start, before take-off
    _sensor.clear_interval(interval[i], x, y)
    rate = expected_rate(x, y, scene[i, 0], scene[i, 1], scene[i, 2], obstacles[i], scene[i, 3], r_min)
    _sensor.accumulate(interval[i], x, y, rate, float(spm // 2), False)
    _sensor.accumulate(interval[i], x, y, rate, float(spm - spm // 2), True)
    _measure(i, x, y, pool, cursor, interval, positions, readings, paths, counts, last_reading, cells, prior,
             belief_params, obstacles, attenuating, log_mass, report, modes, image, dwell, poisson, belief_settings, images)


class BatchSimulation:
    """``num_envs`` independent searches stepped together, in arrays with a leading sub-environment axis.

    :meth:`reset` starts new episodes, :meth:`step` advances the others; after either, the
    arrays hold the current state: ``state`` ``[n, 6]``, ``steps`` ``[n]``; the scene
    (``scene`` ``[n, 4]``: source x, y, strength, background; ``obstacles`` ``[n, K, 4]``;
    ``arena`` ``[n, 3]``); the detector (``last_reading`` ``[n]`` and the history
    ``positions`` ``[n, C, 2]``, ``readings`` ``[n, C]``, ``paths`` ``[n, C, 5]``, ``counts``
    ``[n]``); the belief (``report`` ``[n, N_REPORT]``, the columns of
    :mod:`drone_rad_env.belief`, and ``log_mass`` ``[n, NY, NX]``, the cells' normalised log
    posterior, and with ``images`` its image ``image`` ``[n, NY, NX]``, the cells' masses over
    the peak's, which the observation ``"belief_map"`` shows, kept at every reading; without,
    it stays zero, a reading costs a tenth less, and :meth:`belief_image` computes one on
    demand); the task (``cause``, ``distance``, ``terms`` ``[n, 6]``); ``observations``
    ``[n, D]``.
    """

    def __init__(self, num_envs: int, config: DroneRadConfig, images: bool = True):
        self.num_envs, self.config = num_envs, config
        n, c = num_envs, config.history_capacity
        k = max(config.max_obstacles, 1)
        nx, ny = config.belief.grid
        self.layout = ObservationLayout(config.observed_obstacles)
        self.streams = RandomStreams(n)
        self.state = np.zeros((n, 6))
        self.steps = np.zeros(n, dtype=np.int64)
        self.scene = np.zeros((n, 4))
        self.obstacles = np.zeros((n, k, 4))
        self.arena = np.tile(np.array([config.arena.x_min, config.arena.x_max, config.arena.ceiling]), (n, 1))
        self.attenuating = np.zeros(n, dtype=np.bool_)
        self.interval = np.zeros((n, _sensor.INTERVAL_WIDTH))
        self.positions = np.zeros((n, c, 2))
        self.readings = np.zeros((n, c))
        self.paths = np.zeros((n, c, _belief.PATH_WIDTH))
        self.counts = np.zeros(n, dtype=np.int64)
        self.last_reading = np.zeros(n)
        self.cells = np.zeros((n, _belief.CELL_SUMS, ny, nx))
        self.prior = np.zeros((n, ny, nx))  # each cell's share of the position prior
        self.belief_params = np.zeros((n, _belief.N_PARAMS))
        self.log_mass = np.full((n, ny, nx), -np.inf)
        self.report = np.zeros((n, _belief.N_REPORT))
        self.modes = np.full((n, _belief.MODES, 3), np.nan)
        self.image = np.zeros((n, ny, nx), dtype=np.float32)
        self.cause = np.zeros(n, dtype=np.int64)
        self.distance = np.zeros(n)
        self.terms = np.zeros((n, len(REWARD_TERMS)))
        self.order = np.zeros((n, k), dtype=np.int64)
        self.observations = np.zeros((n, self.layout.size), dtype=np.float32)
        self.names = [""] * n
        self._starts = np.full((n, 6), np.nan)  # a given scene's start state (NaN: a drawn scene's, at rest)
        self._given_starts = False  # whether any row of _starts has held a given scene's
        # what every step of the batch shares
        params = config.params
        constants = np.zeros(_N_CONSTANTS)
        constants[_C_DT], constants[_C_SUBSTEPS], constants[_C_SPM] = config.control_period, config.physics_substeps, config.steps_per_measurement
        constants[_C_CAPTURE_RADIUS], constants[_C_CAPTURE_SPEED] = config.capture_radius, config.capture_speed
        constants[_C_MAX_STEPS], constants[_C_POISSON] = config.max_episode_steps, config.noise == "poisson"
        constants[_C_INTERVAL], constants[_C_R_MIN], constants[_C_SLOTS] = config.measurement_interval, config.min_distance, config.observed_obstacles
        constants[_C_THRUST_SCALE], constants[_C_THRUST_OFFSET] = params.thrust_span, params.hover_thrust
        constants[_C_MOMENT_SCALE] = params.max_moment
        constants[_C_IMAGES] = images
        self._images = images
        self._constants = constants
        self._params = params.as_array()
        self._weights = config.reward_weights.as_array()
        low, high = config.belief.prior_strength_range(config.source_strength)
        self._strength_prior = np.array([math.log(low), math.log(high)])
        self._belief_settings = _belief.settings_row(config.belief)
        self._generator = config.generator.parameters()
        self._fixed = config.fixed_scenario()
        self._no_actions = np.zeros((n, 2))
        self._no_reset = np.zeros(n, dtype=np.bool_)
        self._every = np.ones(n, dtype=np.bool_)
        self._steps_per_measurement = config.steps_per_measurement
        # the kernel's arguments after the step's own, in its order: built once (every array is
        # allocated here and only written in place), as a step's Python overhead counts in a
        # scalar env
        self._arguments = (
            self._generator, self._constants, self._params, self._weights, self._strength_prior, self._belief_settings,
            config.belief.relative_error, self.streams.pool, self.streams.cursor, self.state, self.steps, self.scene,
            self.obstacles, self.arena, self.attenuating, self.interval, self.positions, self.readings, self.paths,
            self.counts, self.last_reading, self.cells, self.prior, self.belief_params, self.log_mass, self.report,
            self.modes, self.image, self.cause, self.distance, self.terms, self.order, self.observations)
        self._empty = (np.zeros((n, 6)), np.zeros((n, 4)), np.zeros((n, k, 4)), np.zeros((n, 3)))

    # -- running --------------------------------------------------------------------------------------

    def reset(self, index: np.ndarray, scenarios: list[Scenario] | None = None) -> None:
        """Start new episodes in sub-environments ``index`` (a boolean mask ``[n]``), from
        ``scenarios`` (one per selected sub-environment), the config's fixed scenario, or scenes
        drawn from each sub-environment's stream; the others are left as they are."""
        mask = np.asarray(index, dtype=np.bool_)
        if scenarios is None and self._fixed is not None:
            scenarios = [self._fixed] * int(mask.sum())
        given = self._given(mask, scenarios)
        self._run(mask, self._no_reset, self._no_actions, given)
        self._record_starts(mask, scenarios, given)

    def step(self, actions: np.ndarray, reset: np.ndarray | None = None, hold: np.ndarray | None = None) -> None:
        """Advance every sub-environment by one control period under normalised ``actions``
        ``[n, 2]``, except those marked in ``reset``, which start new episodes (drawn scenes), and
        those marked in ``hold``, which stay as they are."""
        advance = self._every if hold is None else ~hold
        if reset is None or not reset.any():
            self._run(self._no_reset, advance, actions, None)
            return
        scenarios = [self._fixed] * int(reset.sum()) if self._fixed is not None else None
        given = self._given(reset, scenarios)
        self._run(reset, advance, actions, given)
        self._record_starts(reset, scenarios, given)

    def _record_starts(self, mask: np.ndarray, scenarios: list[Scenario] | None, given) -> None:
        """The names and start states of the episodes just started in ``mask``."""
        rows = np.flatnonzero(mask).tolist()
        if scenarios is None:
            for i in rows:
                self.names[i] = "random"
            if self._given_starts:  # (drawn scenes start at rest: NaN, which every row holds until a scene is given)
                self._starts[mask] = np.nan
        else:
            for i, scenario in zip(rows, scenarios):
                self.names[i] = scenario.name
            self._starts[mask] = given[0][mask]
            self._given_starts = True

    def _given(self, mask: np.ndarray, scenarios: list[Scenario] | None):
        """The rows of the given scenes for the selected sub-environments (None: drawn ones)."""
        if scenarios is None:
            return None
        batch = ScenarioBatch.from_scenarios(scenarios, self.obstacles.shape[1])
        start, source, obstacles, arena = (a.copy() for a in self._empty)
        rows = np.flatnonzero(mask)
        start[rows], obstacles[rows], arena[rows] = batch.start, batch.obstacles, batch.arena
        source[rows] = np.column_stack([batch.source, batch.strength, batch.background])
        return start, source, obstacles, arena

    def _run(self, reset: np.ndarray, advance: np.ndarray, actions: np.ndarray, given) -> None:
        self.streams.ensure()
        generate = given is None
        start, source, obstacles, arena = self._empty if given is None else given
        kernel = self._kernel(reset, advance)
        self.streams.deepest = kernel(reset, advance, actions, generate, start, source, obstacles, arena, *self._arguments)

    def _kernel(self, reset: np.ndarray, advance: np.ndarray):
        """The parallel kernel when at least ``PARALLEL_BATCH`` sub-environments update their belief
        this step (a reading, or a reset's first one): the belief is nine tenths of the work, and
        on the other steps the threads' start-up would cost more than it saves."""
        if self.num_envs < PARALLEL_BATCH or not parallel_is_safe():
            return _batch_serial
        due = reset | (advance & ((self.steps + 1) % self._steps_per_measurement == 0))
        return _batch_parallel if np.count_nonzero(due) >= PARALLEL_BATCH else _batch_serial

    # -- reports ----------------------------------------------------------------------------------------

    @property
    def reward(self) -> np.ndarray:
        """The last step's rewards ``[n]``, the sums of ``terms``."""
        return self.terms.sum(axis=1)

    @property
    def terminated(self) -> np.ndarray:
        return self.cause != RUNNING

    @property
    def measured(self) -> np.ndarray:
        """Whether a reading arrived with the latest step (or reset) ``[n]``."""
        return self.reading_after(self.steps)

    def reading_after(self, steps):
        """Whether a reading arrives with the step that brings an episode to ``steps`` steps (an
        int, or an array of them): one at the reset, then one every measurement interval."""
        return steps % self._steps_per_measurement == 0

    def scenario(self, i: int) -> Scenario:
        """Sub-environment ``i``'s current scene as a :class:`~drone_rad_env.Scenario`."""
        batch = ScenarioBatch(
            start=self._start_state(i)[None], source=self.scene[i : i + 1, :2].copy(), strength=self.scene[i : i + 1, 2].copy(),
            background=self.scene[i : i + 1, 3].copy(), obstacles=self.obstacles[i : i + 1].copy(),
            arena=self.arena[i : i + 1].copy(), names=(self.names[i] or "random",),
        )
        return batch.scenario(0)

    def _start_state(self, i: int) -> np.ndarray:
        """The state the episode began in: a given scene's own (tilt and velocities too), or a drawn
        one's rest at the first interval's position."""
        if not np.isnan(self._starts[i, 0]):
            return self._starts[i].copy()
        start = np.zeros(6)
        start[:2] = self.paths[i, 0, _belief.PATH_START_X : _belief.PATH_START_Y + 1]
        return start

    def estimate(self, index=slice(None)) -> _belief.SourceEstimate:
        """The belief's report of sub-environments ``index``."""
        return _belief.SourceEstimate.from_report(self.report[index])

    def info(self, index=slice(None)) -> dict[str, np.ndarray]:
        """Per-sub-environment diagnostics as fresh arrays over ``index``."""
        report = self.report[index]
        cause = self.cause[index]
        return {
            "is_success": cause == CAPTURE,
            "cause": _CAUSE_NAMES[cause],  # (fancy indexing: a fresh array)
            "distance": self.distance[index].copy(),
            "estimate": report[:, _belief.EST_X : _belief.EST_Y + 1].copy(),
            "estimate_std": np.sqrt(np.maximum(report[:, _belief.COV_XX] + report[:, _belief.COV_YY], 0.0)),
            "estimate_radius": report[:, _belief.RADIUS].copy(),
            "estimate_reliable": report[:, _belief.RELIABLE] > 0.5,
            "reading": self.last_reading[index].copy(),
            "reward_terms": self.terms[index].copy(),
        }

    def belief_image(self, i: int) -> np.ndarray:
        """Sub-environment ``i``'s posterior image ``[NY, NX]`` (float32, a fresh array): the kept
        one, or the same computed now from ``log_mass`` where images are not kept."""
        if self._images:
            return self.image[i].copy()
        image = np.zeros(self.image.shape[1:], dtype=np.float32)
        _belief_image(self.log_mass[i], image)
        return image

    def info_row(self, i: int) -> dict[str, Any]:
        """Sub-environment ``i``'s row of :meth:`info`, as Python scalars (the two vectors as
        fresh arrays): the scalar env's ``info``, without a batch's array operations per key."""
        row = self.report[i].tolist()
        cause = int(self.cause[i])
        return {
            "is_success": cause == CAPTURE,
            "cause": CAUSES[cause],
            "distance": float(self.distance[i]),
            "estimate": self.report[i, _belief.EST_X : _belief.EST_Y + 1].copy(),
            "estimate_std": math.sqrt(max(row[_belief.COV_XX] + row[_belief.COV_YY], 0.0)),
            "estimate_radius": row[_belief.RADIUS],
            "estimate_reliable": row[_belief.RELIABLE] > 0.5,
            "reading": float(self.last_reading[i]),
            "reward_terms": self.terms[i].copy(),
        }
