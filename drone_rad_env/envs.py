"""``DroneRad-v7``: the scalar environment and its natively batched vector environment."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from drone_rad_env.config import DroneRadConfig, check_scenario
from drone_rad_env.interface import KnownScene, Posterior
from drone_rad_env.scenarios import PRESETS, Scenario, make_preset
from drone_rad_env.simulation import BatchSimulation, action_to_control, control_to_action
from drone_rad_env.task import RUNNING

__all__ = ["DroneRadEnv", "DroneRadVectorEnv"]

_RESET_OPTIONS = ("scenario",)
_AUTORESET_NAMES = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP,
                    "disabled": AutoresetMode.DISABLED, **{mode.value: mode for mode in AutoresetMode}}
"""``autoreset_mode`` by name: snake case, or the enum's own values (``"NextStep"`` ...)."""


_ONE = np.ones(1, dtype=np.bool_)
"""The scalar env's reset mask (never written: a read-only array would compile the kernel anew)."""


def _check_actions(action, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """Actions (or ``name``) as float64 of ``shape``, or a ``ValueError`` naming what is wrong with them."""
    array = np.asarray(action) if not isinstance(action, np.ndarray) else action
    if array.dtype.kind not in "fiu":  # booleans, complex numbers, strings and objects are not actions
        raise ValueError(f"{name} must be real numbers with shape {shape}, got {action!r} (dtype {array.dtype})")
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    array = np.ascontiguousarray(array, dtype=np.float64)  # (a strided or read-only array would compile another kernel)
    if not array.flags.writeable:
        array = array.copy()
    # (the scalar env's two numbers checked as floats: the array check costs more than its step's Python)
    if not (math.isfinite(array[0]) and math.isfinite(array[1]) if shape == (2,) else np.isfinite(array).all()):
        raise ValueError(f"{name} must be finite, got {array}")
    return array


def _seed_value(seed, name: str = "seed") -> int | None:
    """``seed`` as a Python int (or None), or a ``ValueError``: a seed is None or a non-negative
    integer (Gymnasium's rule; numpy's integers are taken too)."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name} must be None or a non-negative integer, got {seed!r}")
    return int(seed)


def _pairs_shape(value, name: str) -> tuple[int, ...]:
    """The shape of ``value`` if it holds pairs ``[..., 2]``, or a ``ValueError`` naming ``name``."""
    shape = np.shape(value)
    if not shape or shape[-1] != 2:
        raise ValueError(f"{name} must have shape [..., 2], got {shape}")
    return shape


class _SearchEnv:
    """What the scalar and the vector environment share: the configuration, the simulation,
    the reset options and the documented interface on the scene, the posterior and the truth."""

    def _setup(self, num_envs: int, render_mode: str | None, keywords: dict[str, Any]) -> None:
        self._sim = None  # set last: a constructor that refuses its input leaves nothing half-built to close
        config = DroneRadConfig.from_keywords(**keywords)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self._config = config
        # the posterior's image kept at every reading only for the observation that shows it
        self._sim = BatchSimulation(num_envs, config, images=config.observation == "belief_map")

    @property
    def config(self) -> DroneRadConfig:
        """Every setting of this environment (:class:`~drone_rad_env.DroneRadConfig`)."""
        return self._config

    @property
    def layout(self):
        """The :class:`~drone_rad_env.ObservationLayout` of the observations (their ``"features"``)."""
        return self._sim.layout

    def action_to_control(self, action: np.ndarray) -> np.ndarray:
        """Thrust and moment ``[..., 2]`` for normalised actions (clipped to [-1, 1] as the step clips them)."""
        action = _check_actions(action, _pairs_shape(action, "action"))
        return action_to_control(np.clip(action, -1.0, 1.0), self._config.params)

    def control_to_action(self, control: np.ndarray) -> np.ndarray:
        """The normalised action for ``[F, M]`` ``[..., 2]``, clipped to [-1, 1]."""
        control = _check_actions(control, _pairs_shape(control, "control"), "control")
        return control_to_action(control, self._config.params)

    def known_scene(self) -> KnownScene:
        """What the drone is told before its flight, per sub-environment: the arena, every obstacle
        (also those beyond the observation's slots) and the background. The experts' maps and
        the agent's safety filter read this; it is not a policy's observation."""
        self._require_reset()
        sim = self._sim
        return KnownScene(obstacles=sim.obstacles.copy(), arena=sim.arena.copy(), background=sim.scene[:, 3].copy())

    def posterior(self) -> Posterior:
        """The belief's whole posterior per sub-environment (cells, masses, strengths), for
        policies that plan on it (the information-seeking expert)."""
        self._require_reset()
        sim = self._sim
        return Posterior.from_simulation(sim)

    def true_source(self) -> np.ndarray:
        """The true source positions ``[n, 2]``. Privileged: for references (the oracle) and
        evaluation, never for a policy under test."""
        self._require_reset()
        return self._sim.scene[:, :2].copy()

    def _require_reset(self) -> None:
        if self._sim is None or not self._sim.counts.all():
            raise RuntimeError("call reset() before reading the environment's scene, posterior or truth")

    def _requested(self, options: dict | None, count: int) -> list[Scenario] | None:
        """The scenarios asked for by ``reset(options={"scenario": ...})``, one per sub-environment."""
        if options is None:
            return None
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        unknown = set(options) - set(_RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; the options are {list(_RESET_OPTIONS)}")
        requested = options.get("scenario")
        if requested is None:
            return None
        if isinstance(requested, (list, tuple)):
            if len(requested) != count:
                raise ValueError(f"options['scenario'] lists {len(requested)} scenarios for {count} environments")
            return [self._resolve(s) for s in requested]
        return [self._resolve(requested)] * count

    def _resolve(self, scenario) -> Scenario:
        if isinstance(scenario, str):
            if scenario not in PRESETS:
                raise ValueError(f"options['scenario'] must be a preset of {sorted(PRESETS)} or a Scenario, got {scenario!r}")
            return self._config.replace(scenario=scenario).fixed_scenario() or make_preset(scenario)
        if not isinstance(scenario, Scenario):
            raise ValueError(f"options['scenario'] must be a preset of {sorted(PRESETS)} or a Scenario, got {scenario!r}")
        check_scenario(scenario, self._config)
        return scenario

    def _observe(self, index=slice(None)):
        sim = self._sim
        features = sim.observations[index].copy()
        if self._config.observation == "belief_map":
            image = sim.image[index]
            return {"features": features, "belief": image.reshape(len(image), -1).copy()}  # row by row
        return features

    def _spaces(self):
        features = self._sim.layout.space()
        if self._config.observation == "belief_map":
            # flat, as SB3's MultiInputPolicy would flatten it anyway (and as its checker asks of a
            # vector that is not an image of 36 x 36 pixels or more)
            nx, ny = self._config.belief.grid
            return spaces.Dict({"features": features, "belief": spaces.Box(0.0, 1.0, (ny * nx,), dtype=np.float32)})
        return features


class DroneRadEnv(_SearchEnv, gym.Env):
    """
    ## Description

    A planar quadrotor searches a vertical 2-D field for a hidden radioactive point source,
    reproducing and extending "Optimal Control of a Planar Drone for Location of Radioactive
    Sources". The drone flies the dynamics of the paper's eqs. 2-4 (thrust ``F`` and moment
    ``M``), among circular obstacles. Its detector reads the source's count rate through the
    inverse-square law, attenuated by obstacles with ``mu > 0`` (eqs. 6-10), with Poisson
    counting noise; every ``measurement_interval`` seconds a reading integrated over the
    interval arrives and the environment updates a Bayesian posterior of the source
    (:mod:`drone_rad_env.belief`) whose refined maximum is the paper's Levenberg-Marquardt fit
    (eq. 1 / eq. 10). Its prior on the position is where the scene generator puts sources (1 m
    from the walls, ``min_source_distance`` from the start where the generator's fallback into
    that disc is rarer than 1e-6, ``clearance`` from every obstacle) for a drawn scene, and the
    arena outside the obstacles for a given one; each cell of the posterior's grid carries the
    share of its area the prior holds. The goal is to reach the source: to come within ``capture_radius`` of it,
    slowly.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``, mapped affinely to the controls by
    ``env.unwrapped.action_to_control(action)``; the action 0 is hover:

    | Index | Control             | -1                      | 0          | 1                       |
    |-------|---------------------|-------------------------|------------|-------------------------|
    | 0     | thrust ``F`` [N]    | ``m g - s``             | ``m g``    | ``m g + s``             |
    | 1     | moment ``M`` [N m]  | ``-M_max``              | 0          | ``M_max``               |

    with ``s = min(F_max - m g, m g)`` (the whole range ``[0, 2 m g]`` with the default
    parameters). Actions outside ``[-1, 1]`` are clipped; a non-finite or non-real action is an
    error.

    ## Observation Space

    ``Box(low, high, (49,), float32)`` with the default ``observed_obstacles=4``; distances are
    relative to the drone and scaled by 10 m, speeds by 5 m/s, the roll rate by 10 rad/s:

    | Index   | Observation                                                 | Min | Max |
    |---------|-------------------------------------------------------------|-----|-----|
    | 0-3     | distance to the left wall, right wall, ground, ceiling      | -1  | 5   |
    | 4-5     | sin and cos of the roll angle ``theta``                     | -1  | 1   |
    | 6-7     | velocity ``(xdot, ydot)``                                   | -5  | 5   |
    | 8       | roll rate ``thetadot``                                      | -5  | 5   |
    | 9       | latest reading, ``log10(1 + cps) / 6``                      | 0   | 2   |
    | 10      | known background, ``log10(1 + cps) / 6``                    | 0   | 2   |
    | 11-12   | the estimate (the posterior's refined maximum) minus the drone | -3 | 3  |
    | 13-14   | the same in metres, clipped to +-1 m (fine approach)        | -1  | 1   |
    | 15      | 1 when the estimate is reliable (90 % radius <= 2 m, a fit) | 0   | 1   |
    | 16      | root of the posterior's second moments about the estimate   | 0   | 2   |
    | 17      | 90 % credible radius about the estimate                     | 0   | 2   |
    | 18      | posterior mass within 2 m of the estimate (the mode's)      | 0   | 1   |
    | 19-20   | the second mode minus the drone (zeros without one)         | -3  | 3   |
    | 21      | posterior mass about the second mode                        | 0   | 1   |
    | 22      | entropy of the position posterior, / 10 nats                | -3  | 1   |
    | 23-46   | per obstacle slot, nearest surface first: present (0/1),    |     |     |
    |         | centre dx, dy (+-3), radius (0-3), clearance to the surface |     |     |
    |         | (-1-3), ``log10(1 + mu)`` (0-4); zeros if empty             | -3  | 4   |
    | 47      | fraction of the time limit left                             | 0   | 1   |
    | 48      | phase in the measurement interval (0 right after a reading) | 0   | 1   |

    (With ``K`` obstacle slots the obstacle block spans ``23 .. 23 + 6K - 1`` and the last two
    indices follow it.) :class:`~drone_rad_env.observation.ObservationLayout` lists every
    feature and decodes observations back to SI units. ``observation="belief_map"`` gives a
    ``Dict`` of this vector (``"features"``) and the posterior's cell masses scaled to their peak
    (``"belief"``, flat ``[NY * NX]``, ``600`` on the default grid, row by row: ``reshape(NY, NX)``
    gives the image), for SB3's ``MultiInputPolicy``.

    The observation's slots hold the ``observed_obstacles`` nearest obstacles; the sensor and
    the belief see every obstacle, and so do the experts and the agent's safety filter, through
    ``env.unwrapped.known_scene()``.

    ## Rewards

    Per step: ``progress * (d_prev - d) - time - control * |a|^2 / 2`` where ``d`` is the
    distance to the true source, plus ``capture`` (10) on capture and minus ``crash`` (10) on
    a collision or on leaving the arena; defaults ``progress = 1 /m``, ``time = 0.01``,
    ``control = 0.01``. A sixth term, ``information * (H_prev - H)`` for the position entropy
    ``H`` a reading removes from the posterior, is a potential-based shaping term, off
    (``information = 0``) by default. All are set by ``reward_weights``;
    ``info["reward_terms"]`` holds the six terms of each step in that order
    (``drone_rad_env.task.REWARD_TERMS``).

    ## Starting State

    With ``scenario="random"`` each reset draws a scene from
    :class:`~drone_rad_env.scenarios.ScenarioGenerator` with the env's ``np_random``: the drone
    at rest at 1-3 m altitude, the source at least 4 m away, a number of obstacles uniform in
    ``min_obstacles .. max_obstacles`` (0-4) of radius 0.4-1 m, clear of the start, the source
    and the walls by 1 m and of each other by ``obstacle_gap``; strength log-uniform in
    ``source_strength`` (5e3-5e4 cps m^2), background uniform in ``background`` (20-80 cps).
    ``tier=`` names a set of these values (:data:`~drone_rad_env.TIERS`: ``default``,
    ``weak``, ``shielded``, ``cluttered``). The presets ``"paper_open"`` and
    ``"paper_obstacle"`` are the paper's set-ups (start at rest on the ground at (0, 0), source
    at (5, 5), an obstacle of radius 0.5 at (1, 5)). ``reset(options={"scenario": s})`` runs the
    preset name or :class:`~drone_rad_env.scenarios.Scenario` ``s`` once. The first reading is
    taken at the start, over one measurement interval before take-off.

    ## Episode End

    1. Termination: capture, within ``capture_radius`` (0.5 m) of the source at a speed
       below ``capture_speed`` (1 m/s); ``info["is_success"]`` is True.
    2. Termination: collision, the drone's centre inside an obstacle, or its step's path through one.
    3. Termination: out of arena, beyond a wall, the ceiling, or below the ground (y < 0).
    4. Truncation: the time limit, ``max_episode_steps`` steps (300, i.e. 30 s). The env keeps
       its own clock (the time-left feature, the reading history) and truncates by itself;
       ``gym.make``'s own ``max_episode_steps`` parameter sets only Gymnasium's ``TimeLimit``
       wrapper (registered at the same 300), so for another limit construct
       ``DroneRadEnv(max_episode_steps=N)`` or pass ``max_episode_steps=N`` to ``gym.make_vec``
       with ``vectorization_mode="vector_entry_point"`` (its ``"sync"`` and ``"async"`` modes
       hand it to ``gym.make``, where again it sets only the wrapper).

    ``info`` carries ``is_success``, ``cause`` (``"capture"``, ``"collision"``,
    ``"out_of_arena"``, ``"time_limit"`` or ``""`` while flying), ``distance`` to the source,
    the current ``estimate`` with ``estimate_std``, ``estimate_radius`` (the 90 % credible
    radius) and ``estimate_reliable``, the latest ``reading``, ``new_reading`` (a reading
    arrived this step) and ``reward_terms``.

    ## Arguments

    ```python
    >>> import gymnasium as gym
    >>> import drone_rad_env
    >>> env = gym.make("DroneRad-v7", scenario="paper_obstacle", noise="none")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, info["cause"]
    ((49,), '')

    ```

    Every keyword is a field of :class:`~drone_rad_env.DroneRadConfig`, which documents them
    all and holds their defaults; the main ones:

    | Parameter              | Type                         | Default      | Description                                               |
    |------------------------|------------------------------|--------------|-----------------------------------------------------------|
    | `scenario`             | str or Scenario              | `"random"`   | `"random"`, `"paper_open"`, `"paper_obstacle"` or a Scenario |
    | `tier`                 | str                          | `"default"`  | `"default"`, `"weak"`, `"shielded"` or `"cluttered"`      |
    | `noise`                | str                          | `"poisson"`  | `"poisson"` counting noise or `"none"` (the paper)        |
    | `attenuation`          | bool, float or (low, high)   | `False`      | obstacles' mu: none, `True` for 0.5-2 /m, a value, a range |
    | `source_strength`      | (low, high)                  | (5e3, 5e4)   | source strength range [cps m^2], log-uniform              |
    | `background`           | (low, high)                  | (20, 80)     | background range [cps]                                    |
    | `min_obstacles`, `max_obstacles` | int                | 0, 4         | the obstacle count's range                                |
    | `observed_obstacles`   | int                          | `4`          | obstacle slots of the observation, nearest first          |
    | `observation`          | str                          | `"features"` | `"features"` or `"belief_map"`                            |
    | `measurement_interval` | float                        | `1.0`        | seconds between readings (a multiple of `control_period`) |
    | `control_period`       | float                        | `0.1`        | seconds per step, control held (zero-order hold)          |
    | `render_mode`          | str or None                  | `None`       | `"rgb_array"` or `"human"`                                |
    | `params`, `reward_weights`, `capture_radius`, `capture_speed`, `physics_substeps`, `arena`, `max_episode_steps`, `belief` | | | see DroneRadConfig |

    ## Vectorized environment

    ```python
    >>> envs = gym.make_vec("DroneRad-v7", num_envs=3)
    >>> envs
    DroneRadVectorEnv(DroneRad-v7, num_envs=3)

    ```

    The vector env steps every sub-environment in one compiled call and equals ``num_envs``
    scalar envs reset with seeds ``seed, seed + 1, ...``, step for step, bit for bit.

    ## Version History

    * v7: Each cell of the belief's grid carries the share of its area where the position prior
      puts sources (measured on a lattice of 0.125 m), not all or nothing by its centre: a
      source near an edge of the prior's support (a wall's margin, the start's disc, an
      obstacle's clearance or surface) lay in a cell the prior excluded in 2 % of default scenes,
      6 % of cluttered ones, 15 % on a 10 x 10 grid and 42 % in a 2.5 m x 3.5 m arena, and the
      posterior then held no mass where the source was.
    * v6: The belief's position prior for a scene the environment draws is where its generator
      puts sources (1 m from the walls, the ground and the ceiling, ``min_source_distance`` from
      the start where the generator's fallback into that disc is rarer than 1e-6, ``clearance``
      from every obstacle; the arena where that region holds no cell) instead of the whole
      arena: the arena-wide prior spent the broad posteriors' mass where no source can be, and
      their 90 % credible
      discs held the source in 96 % of in-flight readings, not 90 %. A given scene keeps the
      arena-wide prior. The experts' sweep also starts where the estimate lies where a faint
      reading was taken already (not only under the drone).
    * v5: The observation encodes an obstacle's ``mu`` as ``log10(1 + mu)`` (it was clipped at
      10 /m, below a lead shield's) and its radius up to 30 m (clipped at 10 m). The belief's
      closed-form guess scales its ridge per column (one ridge of the trace swamped the
      strength's column: a reading 0.5-1 m from the source could end a noiseless fit 1-3 m off,
      flagged reliable), and noiseless readings taken at points, which the model holds exact, are
      searched from every allowed cell until a fit explains them, and are not flagged reliable
      where none does. An expert or the agent given one observation twice acts the same and
      advances nothing (its plan advanced twice).
    * v4: A step collides when its path, the segment between the step's ends, passes through an
      obstacle, not only when it ends inside one (at 8 m/s a drone crossed a 0.4 m obstacle
      between two steps unharmed). The belief drops a refined fit that ends inside an obstacle,
      where its prior puts no source (the estimate of a source hidden under an obstacle lay
      inside it, flagged reliable), and an estimate without a fit (the posterior's mean) that
      lies inside one is the most probable allowed cell; a mode sharper than a cell keeps its
      mass in the cell that holds its centre: ``log_mass`` sums to 1 and the ``belief_map``
      image shows the mode (it was all zero once the posterior was sharp).
    * v3: The belief's likelihood keeps its normalisation where a reading's variance depends on
      the source's position (the model error of a path-averaged reading, a shadow's edge
      crossed on the way): ``-(chi2 + D) / 2`` with ``D = sum_i log(sigma_i^2 / v_i)``, so a
      position the model cannot predict no longer explains every reading for free; in flight
      the reliable estimates more than 3 m off fall from 0.53 % / 0.91 % to 0.37 % / 0.53 %
      (default / attenuating), 1.30 % to 0.94 % on the shielded tier.
    * v2: ``estimate_reliable`` (and the observation's reliable feature) means a 90 % credible
      radius within 2 m instead of 1 m: in flight a third of the readings are flagged instead
      of a fifth, at most 1 % of them more than 3 m off the source.
    * v1: The source estimate is a Bayesian posterior (grid over the arena, strength
      marginalised, the Levenberg-Marquardt fit refining its maximum); the observation carries
      its credible radius, mode and entropy (49 features instead of 43) and its obstacle slots
      are ``observed_obstacles``, independent of ``max_obstacles``; the scene generator reaches
      its obstacle counts (uniform in ``min_obstacles .. max_obstacles``), takes the
      ``source_strength``, ``background`` and tier keywords, and draws from a different stream;
      counts are drawn by inverting the Poisson distribution (finite for any source);
      ``info`` gains ``estimate_radius`` and ``reward_terms``, and the reward an optional
      information term (off by default).
    * v0: Initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **keywords):
        self._renderer = None
        self._setup(1, render_mode, keywords)
        self.metadata = {**self.metadata, "render_fps": self._config.render_fps}
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_space = self._spaces()
        self._trajectory: list[np.ndarray] = []
        self._started = False

    @property
    def scenario(self) -> Scenario:
        """The current episode's scenario. Given back at reset (``options={"scenario": ...}``) it
        flies the same scene, but a drawn scene's belief then starts from the arena-wide prior,
        not its generator's (a given scene's prior knows no generator)."""
        self._require_reset()
        return self._sim.scenario(0)

    @property
    def state(self) -> np.ndarray:
        """The drone's state ``[x, y, theta, xdot, ydot, thetadot]`` (a copy)."""
        return self._sim.state[0].copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        requested = self._requested(options, 1)  # before seeding: a refused reset changes nothing
        super().reset(seed=_seed_value(seed))
        sim = self._sim
        if seed is not None or sim.streams.generators[0] is not self.np_random:
            sim.streams.seed(slice(None), [self.np_random])
        sim.reset(_ONE, requested)
        self._started = True
        self._trajectory = [sim.state[0, :2].copy()]
        if self.render_mode == "human":
            self.render()
        return self._first_row(), self._info(False, True)

    def step(self, action):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        sim = self._sim
        sim.step(_check_actions(action, (2,))[None])
        steps = int(sim.steps[0])
        terminated = int(sim.cause[0]) != RUNNING
        truncated = not terminated and steps >= self._config.max_episode_steps
        if self.render_mode is not None:
            self._trajectory.append(sim.state[0, :2].copy())
            if self.render_mode == "human":
                self.render()
        return self._first_row(), float(sim.terms[0].sum()), terminated, truncated, self._info(truncated, sim.reading_after(steps))

    def _first_row(self):
        obs = self._observe(slice(0, 1))
        return _row(obs, 0) if isinstance(obs, dict) else obs[0]

    def _info(self, truncated: bool, measured: bool) -> dict[str, Any]:
        info = self._sim.info_row(0)
        info["cause"] = info["cause"] or ("time_limit" if truncated else "")
        info["new_reading"] = measured
        return info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                'You can specify the render_mode at initialization, e.g. gym.make("DroneRad-v7", render_mode="rgb_array")'
            )
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        from drone_rad_env.rendering import Renderer  # pygame is an optional dependency

        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, fps=self.metadata["render_fps"])
        return self._renderer.draw(self._sim_picture())

    def _sim_picture(self):
        from drone_rad_env.rendering import picture

        return picture(self._sim, 0, np.array(self._trajectory))

    def close(self):
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_renderer": None}  # a window or a pygame surface is not state


def _row(obs: dict, i: int) -> dict:
    return {key: value[i] for key, value in obs.items()}


class DroneRadVectorEnv(_SearchEnv, VectorEnv):
    """``num_envs`` copies of :class:`DroneRadEnv` stepped as one compiled batch.

    Same keyword arguments as :class:`DroneRadEnv`, plus ``num_envs`` and ``autoreset_mode``.
    Sub-environments that end are reset on the next step (``AutoresetMode.NEXT_STEP``, the
    default), at once (``AutoresetMode.SAME_STEP``: the returned observation is the new
    episode's, the last one is in ``info["final_obs"]`` and its info in ``info["final_info"]``),
    or when the caller says (``AutoresetMode.DISABLED``: an ended sub-environment stays as it
    ended, not stepped, with reward 0 (and its ``reward_terms``) and ``terminated`` and
    ``truncated`` false after the step that ended it (its ``cause`` still that of its end, or
    empty after a time limit), until ``reset(options={"reset_mask": mask})`` starts the masked ones anew;
    what a caller does that keeps sub-environments in step, e.g. one decision per reading).
    ``reset(seed=s)`` seeds sub-environment ``i`` with ``s + i``, which makes it equal to a
    scalar env reset with that seed. ``reset(options={"scenario": s})`` takes one scenario for
    all or a list of ``num_envs``. ``info`` holds the scalar env's keys as arrays, each with its
    ``"_key"`` mask.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, *,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP, **keywords):
        self._renderers = None
        self._sim = None
        if isinstance(num_envs, (bool, np.bool_)) or not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        # the names "next_step" and "same_step" too (AutoresetMode's own values are "NextStep" and "SameStep")
        mode = _AUTORESET_NAMES.get(autoreset_mode, autoreset_mode) if isinstance(autoreset_mode, str) else autoreset_mode
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED):
            raise ValueError(f"autoreset_mode must be AutoresetMode.NEXT_STEP, SAME_STEP or DISABLED, got {autoreset_mode!r}")
        self.num_envs = int(num_envs)
        self._setup(self.num_envs, render_mode, keywords)
        self.metadata = {**self.metadata, "autoreset_mode": mode, "render_fps": self._config.render_fps}
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = self._spaces()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._ended = np.zeros(self.num_envs, dtype=np.bool_)  # DISABLED: ended, held until reset
        self._started = False
        # each sub-environment's path since its episode started, drawn as the scalar env draws its
        # own; kept only with a render mode (no cost otherwise)
        self._trajectories: list[list[np.ndarray]] = [[] for _ in range(self.num_envs)]

    @property
    def state(self) -> np.ndarray:
        """States ``[num_envs, 6]`` of all drones (a copy)."""
        return self._sim.state.copy()

    @property
    def scenarios(self) -> list[Scenario]:
        """The current scenario of each sub-environment."""
        self._require_reset()
        return [self._sim.scenario(i) for i in range(self.num_envs)]

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        options = dict(options) if isinstance(options, dict) else options
        mask = self._reset_mask(options.pop("reset_mask") if isinstance(options, dict) and "reset_mask" in options else None)
        requested = self._requested(options, self.num_envs)  # before seeding: a refused reset changes nothing
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise ValueError(f"reset got {len(seed)} seeds for {self.num_envs} environments")
            seeds = [_seed_value(value, f"seed[{i}]") for i, value in enumerate(seed)]  # every one, reset or not
        else:
            seed = _seed_value(seed)
            super().reset(seed=seed)
            seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        sim = self._sim
        if seed is not None or not self._started:
            rows = np.flatnonzero(mask) if self._started else np.arange(self.num_envs)
            if self._started:  # a None in a list of seeds continues that row's stream, as a scalar reset(seed=None) does
                rows = np.array([i for i in rows if seeds[i] is not None], dtype=np.int64)
            if len(rows):
                sim.streams.seed(rows, [seeding.np_random(seeds[i])[0] for i in rows])
        if requested is not None:
            requested = [requested[i] for i in np.flatnonzero(mask)]
        sim.reset(mask, requested)
        self._autoreset[mask] = False
        self._ended[mask] = False
        self._started = True
        if self.render_mode is not None:
            self._track(mask, ~mask)  # (the rows not reset keep their paths as they are)
        return self._observe(), self._info(np.zeros(self.num_envs, dtype=np.bool_), mask.copy(), present=mask)

    def _reset_mask(self, mask) -> np.ndarray:
        """The sub-environments a reset starts anew: all, or ``options["reset_mask"]`` (after the first reset)."""
        if mask is None:
            return np.ones(self.num_envs, dtype=np.bool_)
        if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (self.num_envs,)):
            raise ValueError(f"options['reset_mask'] must be a numpy bool array of shape ({self.num_envs},), got {mask!r}")
        if not mask.any():
            raise ValueError("options['reset_mask'] must select at least one sub-environment")
        if not self._started and not mask.all():
            raise ValueError("the first reset starts every sub-environment: options['reset_mask'] must select them all")
        return mask.copy()

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        actions = _check_actions(actions, (self.num_envs, 2))
        sim = self._sim
        restart = self._autoreset
        restarted = restart.any()
        hold = self._ended if self._ended.any() else None
        sim.step(actions, restart if restarted else None, hold)
        terminated = sim.cause != RUNNING
        truncated = ~terminated & (sim.steps >= self._config.max_episode_steps)
        reward = sim.reward  # float64, as the scalar env's and Gymnasium's own vector envs' (a fresh array)
        if restarted:
            terminated[restart] = False
            truncated[restart] = False
            reward[restart] = 0.0
        measured = sim.measured
        if hold is not None:  # (DISABLED: ended ones were not stepped; their end was reported once)
            terminated[hold] = truncated[hold] = measured[hold] = False
            reward[hold] = 0.0
            sim.terms[hold] = 0.0
        ended = terminated | truncated
        final = None
        if self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP and ended.any():
            final = (self._observe(), self._info(truncated, measured), ended.copy())
            sim.reset(ended)  # the ended ones start anew at once
            measured = measured | ended
            ended = np.zeros(self.num_envs, dtype=np.bool_)
        if self.metadata["autoreset_mode"] == AutoresetMode.DISABLED:
            self._ended |= ended
            ended = np.zeros(self.num_envs, dtype=np.bool_)
        if self.render_mode is not None:  # (restarted rows, and SAME_STEP's ended ones, begin a new path)
            self._track((restart | final[2]) if final is not None else restart, hold)
        self._autoreset = ended
        # (with SAME_STEP the ended ones have started their next episode: their info is its first)
        info = self._info(truncated & ~restart if final is None else truncated & ~final[2], measured)
        if final is not None:
            final_obs, final_info, done = final
            info["final_obs"] = _final_observations(final_obs, done)
            info["_final_obs"] = done
            info["final_info"] = {key: value for key, value in final_info.items() if not key.startswith("_")}
            info["final_info"].update({f"_{key}": done for key in list(info["final_info"])})
            info["_final_info"] = done
        return self._observe(), reward, terminated, truncated, info

    def _info(self, truncated: np.ndarray, measured: np.ndarray, present: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Every row's info, each key with its mask ``_key``: the rows ``present`` (all by default; a
        partial reset's info is the reset rows', as Gymnasium's vector envs give it)."""
        info = self._sim.info()
        if truncated.any():
            cause = info["cause"]  # a fresh object array
            cause[truncated & (cause == "")] = "time_limit"
        info["new_reading"] = measured.copy()
        masks = np.empty((len(info), self.num_envs), dtype=np.bool_)  # each key's mask, a row apiece
        masks[:] = True if present is None else present
        for key, mask in zip(list(info), masks):
            info[f"_{key}"] = mask
        return info

    def _track(self, started: np.ndarray, hold: np.ndarray | None = None) -> None:
        """The paths drawn: the rows that ``started`` an episode begin one at their first position,
        the others (but those held, which did not move) add their new one."""
        positions = self._sim.state[:, :2]
        for i in range(self.num_envs):
            if started[i]:
                self._trajectories[i] = [positions[i].copy()]
            elif hold is None or not hold[i]:
                self._trajectories[i].append(positions[i].copy())

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("You are calling render method without specifying any render mode.")
            return None
        self._require_reset()
        from drone_rad_env.rendering import Renderer, picture  # pygame is an optional dependency

        if self._renderers is None:
            self._renderers = [Renderer("rgb_array", fps=self.metadata["render_fps"]) for _ in range(self.num_envs)]
        return tuple(renderer.draw(picture(self._sim, i, np.array(self._trajectories[i])))
                     for i, renderer in enumerate(self._renderers))

    def close_extras(self, **kwargs):
        if getattr(self, "_renderers", None) is not None:
            for renderer in self._renderers:
                renderer.close()
            self._renderers = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_renderers": None}


def _final_observations(observations, done: np.ndarray) -> np.ndarray:
    """``info["final_obs"]``: an object array with the last observation of each ended sub-environment."""
    out = np.empty(len(done), dtype=object)
    for i in np.flatnonzero(done):
        out[i] = _row(observations, i) if isinstance(observations, dict) else observations[i]
    return out
