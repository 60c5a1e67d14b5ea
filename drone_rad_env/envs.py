"""``DroneRad-v0``: the scalar environment and its natively batched vector environment."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from drone_rad_env.dynamics import QuadrotorParams
from drone_rad_env.scenarios import PRESETS, Arena, Scenario, ScenarioBatch, ScenarioGenerator, make_preset
from drone_rad_env.simulation import CAUSES, BatchSimulation, RewardWeights, SimulationConfig

__all__ = ["DroneRadEnv", "DroneRadVectorEnv", "DEFAULT_ATTENUATION_RANGE"]

DEFAULT_ATTENUATION_RANGE = (0.5, 2.0)
"""``mu`` range [1/m] of random obstacles with ``attenuation=True``; presets then get its middle."""

_RESET_OPTIONS = ("scenario",)
_ALL = slice(None)


class _SearchSetup:
    """What the constructor keywords select, shared by both environments: the scenario source and the simulation config."""

    def __init__(
        self,
        scenario: str | Scenario,
        noise: str,
        attenuation: bool | float | tuple[float, float],
        max_obstacles: int,
        measurement_interval: float,
        control_period: float,
        params: QuadrotorParams | None,
        reward_weights: RewardWeights | dict | None,
        capture_radius: float,
        capture_speed: float,
        physics_substeps: int,
        arena: Arena | None,
        max_episode_steps: int,
    ):
        if isinstance(reward_weights, dict):
            try:
                reward_weights = RewardWeights(**reward_weights)
            except TypeError as e:
                raise ValueError(f"reward_weights: {e}") from None
        self.mu_range = _attenuation_range(attenuation)
        self.config = SimulationConfig(
            params=QuadrotorParams() if params is None else params,
            noise=noise,
            control_period=_number(control_period, "control_period"),
            physics_substeps=physics_substeps,
            measurement_interval=_number(measurement_interval, "measurement_interval"),
            obstacle_slots=max_obstacles,
            capture_radius=_number(capture_radius, "capture_radius"),
            capture_speed=_number(capture_speed, "capture_speed"),
            max_episode_steps=max_episode_steps,
            reward=RewardWeights() if reward_weights is None else reward_weights,
        )
        arena = Arena() if arena is None else arena
        if not isinstance(arena, Arena):
            raise ValueError(f"arena must be an Arena, got {type(arena).__name__}")
        self.generator = ScenarioGenerator(arena=arena, max_obstacles=max_obstacles, mu_range=self.mu_range)
        self.fixed = None if _is_random(scenario) else self.resolve(scenario)

    def resolve(self, scenario: str | Scenario) -> Scenario:
        """A fixed scenario from a preset name or a :class:`Scenario`, with this set-up's attenuation."""
        if isinstance(scenario, str):
            scenario = make_preset(scenario)
            if self.mu_range[1] > 0:
                scenario = scenario.with_attenuation(0.5 * (self.mu_range[0] + self.mu_range[1]))
        if not isinstance(scenario, Scenario):
            raise ValueError(
                f"scenario must be 'random', one of the presets {sorted(PRESETS)} or a Scenario, got {scenario!r}"
            )
        if len(scenario.obstacles) > self.config.obstacle_slots:
            raise ValueError(
                f"the scenario has {len(scenario.obstacles)} obstacles, more than max_obstacles={self.config.obstacle_slots}"
            )
        return scenario

    def draw(self, rngs: list[np.random.Generator], index: np.ndarray, requested) -> ScenarioBatch:
        """Scenarios for sub-environments ``index``: the requested ones, the fixed one, or random draws."""
        if requested is not None:
            return ScenarioBatch.from_scenarios(requested, self.config.obstacle_slots)
        if self.fixed is not None:
            return ScenarioBatch.from_scenarios([self.fixed] * len(index), self.config.obstacle_slots)
        uniforms = np.empty((len(index), self.generator.uniforms_per_scenario))
        for row, i in zip(uniforms, index):  # each from its own sub-environment's generator
            rngs[i].random(out=row)
        return self.generator.sample_batch(uniforms, self.config.obstacle_slots)

    def parse_options(self, options: dict | None, count: int) -> list[Scenario] | None:
        """The scenarios asked for by ``reset(options={"scenario": ...})``, one per sub-environment."""
        if options is None:
            return None
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        unknown = set(options) - set(_RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; the options are {list(_RESET_OPTIONS)}")
        if "scenario" not in options or options["scenario"] is None:
            return None
        requested = options["scenario"]
        if isinstance(requested, (list, tuple)) and not isinstance(requested, Scenario):
            if len(requested) != count:
                raise ValueError(f"options['scenario'] lists {len(requested)} scenarios for {count} environments")
            return [self.resolve(s) for s in requested]
        return [self.resolve(requested)] * count


def _is_random(scenario) -> bool:
    return isinstance(scenario, str) and scenario == "random"


def _number(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    return float(value)


def _attenuation_range(attenuation) -> tuple[float, float]:
    if attenuation is True:
        return DEFAULT_ATTENUATION_RANGE
    if attenuation is False or attenuation is None:
        return (0.0, 0.0)
    if isinstance(attenuation, (int, float)) and math.isfinite(attenuation) and attenuation >= 0:
        return (float(attenuation), float(attenuation))
    try:
        low, high = (float(v) for v in attenuation)
    except (TypeError, ValueError):
        raise ValueError(f"attenuation must be a bool, a mu >= 0 or a (low, high) mu range, got {attenuation!r}") from None
    if not (math.isfinite(low) and math.isfinite(high) and 0 <= low <= high):
        raise ValueError(f"attenuation range must satisfy 0 <= low <= high, got {attenuation!r}")
    return (low, high)


def _reject_unknown(cls, unknown: dict) -> None:
    if unknown:
        import inspect

        known = [name for name in inspect.signature(cls.__init__).parameters if name not in ("self", "unknown")]
        raise ValueError(f"unknown keyword argument(s) {sorted(unknown)} for {cls.__name__}; the arguments are {known}")


def _check_actions(action, shape: tuple[int, ...]) -> np.ndarray:
    try:
        action = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"action must be an array of numbers with shape {shape}, got {action!r}") from None
    if action.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {action.shape}")
    if not np.isfinite(action).all():
        raise ValueError(f"action must be finite, got {action}")
    return action


class DroneRadEnv(gym.Env[np.ndarray, np.ndarray]):
    """
    ## Description

    A planar quadrotor searches a vertical 2-D field for a hidden radioactive point source,
    reproducing and extending "Optimal Control of a Planar Drone for Location of Radioactive
    Sources". The drone flies the dynamics of the paper's eqs. 2-4 (thrust ``F`` and moment
    ``M``), avoiding circular obstacles. Its detector reads the source's count rate through the
    inverse-square law, attenuated by obstacles with ``mu > 0`` (eqs. 6-10), with Poisson
    counting noise; every ``measurement_interval`` seconds a reading integrated over the
    interval arrives and a Levenberg-Marquardt fit (eq. 1 / eq. 10) re-estimates the source.
    The goal is to reach the source: to come within ``capture_radius`` of it, slowly.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``, mapped affinely to the controls by
    ``env.unwrapped.action_to_control(action)``; the action 0 is hover:

    | Index | Control             | -1                      | 0          | 1                       |
    |-------|---------------------|-------------------------|------------|-------------------------|
    | 0     | thrust ``F`` [N]    | ``m g - s``             | ``m g``    | ``m g + s``             |
    | 1     | moment ``M`` [N m]  | ``-M_max``              | 0          | ``M_max``               |

    with ``s = min(F_max - m g, m g)`` (the whole range ``[0, 2 m g]`` with the default
    parameters). Actions outside ``[-1, 1]`` are clipped; a non-finite action is an error.

    ## Observation Space

    ``Box(low, high, (43,), float32)`` with the default ``max_obstacles=4``; distances are
    relative to the drone and scaled by 10 m, speeds by 5 m/s, the roll rate by 10 rad/s:

    | Index   | Observation                                                 | Min | Max |
    |---------|-------------------------------------------------------------|-----|-----|
    | 0-3     | distance to the left wall, right wall, ground, ceiling      | -1  | 5   |
    | 4-5     | sin and cos of the roll angle ``theta``                     | -1  | 1   |
    | 6-7     | velocity ``(xdot, ydot)``                                   | -5  | 5   |
    | 8       | roll rate ``thetadot``                                      | -5  | 5   |
    | 9       | latest reading, ``log10(1 + cps) / 6``                      | 0   | 2   |
    | 10      | known background, ``log10(1 + cps) / 6``                    | 0   | 2   |
    | 11-12   | estimated source minus drone position                       | -3  | 3   |
    | 13-14   | the same in metres, clipped to +-1 m (fine approach)        | -1  | 1   |
    | 15      | 1 when the estimate is flagged reliable                     | 0   | 1   |
    | 16      | position uncertainty of the estimate (clipped to 1)         | 0   | 1   |
    | 17-40   | per obstacle slot, nearest first: present, center dx, dy,   |     |     |
    |         | radius, clearance to the surface, mu [1/m]; zeros if empty  | -3  | 10  |
    | 41      | fraction of the time limit left                             | 0   | 1   |
    | 42      | phase in the measurement interval (0 right after a reading) | 0   | 1   |

    (With ``K`` obstacle slots the obstacle block spans ``17 .. 17 + 6K - 1`` and the last two
    indices follow it.) :class:`~drone_rad_env.observation.ObservationLayout` lists every
    feature and decodes observations back to SI units.

    ## Rewards

    Per step: ``progress * (d_prev - d) - time - control * |a|^2 / 2`` where ``d`` is the
    distance to the true source, plus ``capture`` (10) on capture and minus ``crash`` (10) on
    a collision or on leaving the arena; defaults ``progress = 1 /m``, ``time = 0.01``,
    ``control = 0.01``. All are set by ``reward_weights``.

    ## Starting State

    With ``scenario="random"`` each reset draws a scenario from
    :class:`~drone_rad_env.scenarios.ScenarioGenerator` with ``self.np_random``: the drone at
    rest at 1-3 m altitude, the source at least 4 m away, 0 to ``max_obstacles`` obstacles of
    radius 0.4-1 m clear of both by 1 m, strength 5e3-5e4 cps m^2 (log-uniform), background
    20-80 cps. The presets ``"paper_open"`` and ``"paper_obstacle"`` are the paper's set-ups
    (start at rest on the ground at (0, 0), source at (5, 5), an obstacle of radius 0.5 at
    (1, 5)). ``reset(options={"scenario": s})`` runs the preset name or
    :class:`~drone_rad_env.scenarios.Scenario` ``s`` once. The first reading is taken at the
    start, over one measurement interval before take-off.

    ## Episode End

    1. Termination: capture, within ``capture_radius`` (0.5 m) of the source at a speed
       below ``capture_speed`` (1 m/s); ``info["is_success"]`` is True.
    2. Termination: collision, the drone's center inside an obstacle.
    3. Termination: out of arena, beyond a wall, the ceiling, or below the ground (y < 0).
    4. Truncation: the time limit, ``max_episode_steps`` steps (300, i.e. 30 s). The env keeps
       its own clock (the time-left feature, the reading history) and truncates by itself;
       ``gym.make``'s ``max_episode_steps`` parameter sets only Gymnasium's ``TimeLimit``
       wrapper (registered at the same 300), so for another limit construct the env with
       ``gym.make("DroneRad-v0", max_episode_steps=-1)`` replaced by
       ``DroneRadEnv(max_episode_steps=N)``, or pass ``max_episode_steps=N`` to ``gym.make_vec``.

    ``info`` carries ``is_success``, ``cause`` (``"capture"``, ``"collision"``,
    ``"out_of_arena"``, ``"time_limit"`` or ``""`` while flying), ``distance`` to the source,
    the current ``estimate`` with ``estimate_std`` and ``estimate_reliable``, the latest
    ``reading``, ``new_reading`` (a reading arrived this step) and the ``reward_terms``.

    ## Arguments

    ```python
    >>> import gymnasium as gym
    >>> import drone_rad_env
    >>> env = gym.make("DroneRad-v0", scenario="paper_obstacle", noise="none")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, info["cause"]
    ((43,), '')

    ```

    | Parameter              | Type                         | Default      | Description                                               |
    |------------------------|------------------------------|--------------|-----------------------------------------------------------|
    | `scenario`             | str or Scenario              | `"random"`   | `"random"`, `"paper_open"`, `"paper_obstacle"` or a Scenario |
    | `noise`                | str                          | `"poisson"`  | `"poisson"` counting noise or `"none"` (the paper)        |
    | `attenuation`          | bool, float or (low, high)   | `False`      | obstacles' mu: none, `True` for 0.5-2 /m, a value, a range |
    | `max_obstacles`        | int                          | `4`          | most obstacles, and the observation's obstacle slots      |
    | `measurement_interval` | float                        | `1.0`        | seconds between readings (a multiple of `control_period`) |
    | `control_period`       | float                        | `0.1`        | seconds per step, control held (zero-order hold)          |
    | `render_mode`          | str or None                  | `None`       | `"rgb_array"` or `"human"`                                |
    | `params`               | QuadrotorParams              | defaults     | mass, inertia, gravity, thrust and moment limits          |
    | `reward_weights`       | RewardWeights or dict        | defaults     | the reward's terms                                        |
    | `capture_radius`       | float                        | `0.5`        | metres from the source that count as reached              |
    | `capture_speed`        | float                        | `1.0`        | m/s below which a drone there is captured                 |
    | `physics_substeps`     | int                          | `2`          | RK4 steps per control period                              |
    | `arena`                | Arena                        | 15 m x 10 m  | flight area of random scenarios                           |
    | `max_episode_steps`    | int                          | `300`        | the env's own time limit, in steps                        |

    ## Vectorized environment

    ```python
    >>> envs = gym.make_vec("DroneRad-v0", num_envs=3)
    >>> envs
    DroneRadVectorEnv(DroneRad-v0, num_envs=3)

    ```

    The vector env steps every sub-environment in one numpy pass and equals ``num_envs``
    scalar envs reset with seeds ``seed, seed + 1, ...``, step for step.

    ## Version History

    * v0: Initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: str | Scenario = "random",
        noise: str = "poisson",
        attenuation: bool | float | tuple[float, float] = False,
        max_obstacles: int = 4,
        measurement_interval: float = 1.0,
        control_period: float = 0.1,
        render_mode: str | None = None,
        *,
        params: QuadrotorParams | None = None,
        reward_weights: RewardWeights | dict | None = None,
        capture_radius: float = 0.5,
        capture_speed: float = 1.0,
        physics_substeps: int = 2,
        arena: Arena | None = None,
        max_episode_steps: int = 300,
        **unknown,
    ):
        _reject_unknown(type(self), unknown)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self._setup = _SearchSetup(
            scenario, noise, attenuation, max_obstacles, measurement_interval, control_period, params,
            reward_weights, capture_radius, capture_speed, physics_substeps, arena, max_episode_steps,
        )
        self._sim = BatchSimulation(1, self._setup.config)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / control_period)}
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_space = self._sim.layout.space()
        self._batch: ScenarioBatch | None = None
        self._trajectory: list[np.ndarray] = []
        self._renderer = None

    # -- the public handles on the simulation ---------------------------------------------------

    @property
    def config(self) -> SimulationConfig:
        """The simulation's settings (physics, sensor, reward, time limit)."""
        return self._sim.config

    @property
    def layout(self):
        """The :class:`~drone_rad_env.observation.ObservationLayout` of the observations."""
        return self._sim.layout

    @property
    def scenario(self) -> Scenario:
        """The current episode's scenario."""
        if self._batch is None:
            raise RuntimeError("call reset() before reading the scenario")
        return self._batch.scenario(0)

    @property
    def state(self) -> np.ndarray:
        """The drone's state ``[x, y, theta, xdot, ydot, thetadot]`` (a copy)."""
        return self._sim.state[0].copy()

    def action_to_control(self, action: np.ndarray) -> np.ndarray:
        """Thrust and moment ``[F, M]`` for a normalised action (batched over leading axes)."""
        return self._sim.action_to_control(_check_actions(action, np.shape(action)))

    def control_to_action(self, control: np.ndarray) -> np.ndarray:
        """The normalised action for ``[F, M]``, clipped to [-1, 1]."""
        return self._sim.control_to_action(control)

    # -- Gymnasium API ---------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        requested = self._setup.parse_options(options, 1)
        self._rngs = [self.np_random]
        self._batch = self._setup.draw(self._rngs, range(1), requested)
        self._sim.load(_ALL, self._batch, self._rngs)
        self._trajectory = [self._sim.state[0, :2].copy()]
        if self.render_mode == "human":
            self.render()
        return self._sim.observe()[0], self._info(False, measured=True)

    def step(self, action):
        if self._batch is None:
            raise RuntimeError("call reset() before step()")
        action = _check_actions(action, (2,))[None]
        reward, terminated, measured = self._sim.step(action, self._rngs)
        terminated = bool(terminated[0])
        truncated = not terminated and bool(self._sim.steps[0] >= self._sim.config.max_episode_steps)
        if self.render_mode is not None:
            self._trajectory.append(self._sim.state[0, :2].copy())
        if self.render_mode == "human":
            self.render()
        return self._sim.observe()[0], float(reward[0]), terminated, truncated, self._info(truncated, bool(measured[0]))

    def _info(self, truncated: bool, measured: bool) -> dict[str, Any]:
        sim = self._sim
        cause = CAUSES[sim.cause[0]] or ("time_limit" if truncated else "")
        return {
            "is_success": bool(sim.cause[0] == 1),
            "cause": cause,
            "distance": float(sim.distance[0]),
            "estimate": sim.estimate[0].copy(),
            "estimate_std": float(sim.estimate_std[0]),
            "estimate_reliable": bool(sim.estimate_reliable[0]),
            "reading": float(sim.reading[0]),
            "new_reading": measured,
        }

    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                f'You can specify the render_mode at initialization, e.g. gym.make("DroneRad-v0", render_mode="rgb_array")'
            )
            return None
        if self._batch is None:
            raise RuntimeError("call reset() before render()")
        from drone_rad_env.rendering import Renderer  # lazy: pygame is an optional dependency

        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, fps=self.metadata["render_fps"])
        return self._renderer.draw(self._scene())

    def _scene(self):
        return self._sim.scene(0, np.array(self._trajectory))

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class DroneRadVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`DroneRadEnv` stepped as one numpy batch.

    Same keyword arguments as :class:`DroneRadEnv`, plus ``num_envs`` and ``autoreset_mode``.
    Sub-environments that end are reset on the next step (``AutoresetMode.NEXT_STEP``, the
    default) or at once (``AutoresetMode.SAME_STEP``: the returned observation is the new
    episode's, the last one is in ``info["final_obs"]`` and its info in ``info["final_info"]``). ``reset(seed=s)`` seeds sub-environment ``i`` with
    ``s + i``, which makes it equal to a scalar env reset with that seed.
    ``reset(options={"scenario": s})`` takes one scenario for all or a list of ``num_envs``.
    ``info`` holds the scalar env's keys as arrays, each with its ``"_key"`` mask.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | Scenario = "random",
        noise: str = "poisson",
        attenuation: bool | float | tuple[float, float] = False,
        max_obstacles: int = 4,
        measurement_interval: float = 1.0,
        control_period: float = 0.1,
        render_mode: str | None = None,
        *,
        params: QuadrotorParams | None = None,
        reward_weights: RewardWeights | dict | None = None,
        capture_radius: float = 0.5,
        capture_speed: float = 1.0,
        physics_substeps: int = 2,
        arena: Arena | None = None,
        max_episode_steps: int = 300,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **unknown,
    ):
        _reject_unknown(type(self), unknown)
        if not (isinstance(num_envs, (int, np.integer)) and not isinstance(num_envs, bool) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if autoreset_mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, "next_step", "same_step"):
            raise ValueError(f"autoreset_mode must be AutoresetMode.NEXT_STEP or SAME_STEP, got {autoreset_mode!r}")
        self.metadata = {**self.metadata, "autoreset_mode": AutoresetMode(autoreset_mode)}
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self._setup = _SearchSetup(
            scenario, noise, attenuation, max_obstacles, measurement_interval, control_period, params,
            reward_weights, capture_radius, capture_speed, physics_substeps, arena, max_episode_steps,
        )
        self._sim = BatchSimulation(self.num_envs, self._setup.config)
        self.metadata["render_fps"] = round(1.0 / control_period)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = self._sim.layout.space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._rngs: list[np.random.Generator] | None = None
        self._scenario_rows: list[tuple[ScenarioBatch, int] | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._renderers = None

    @property
    def config(self) -> SimulationConfig:
        return self._sim.config

    @property
    def layout(self):
        return self._sim.layout

    @property
    def state(self) -> np.ndarray:
        """States ``[num_envs, 6]`` of all drones (a copy)."""
        return self._sim.state.copy()

    @property
    def scenarios(self) -> list[Scenario]:
        """The current scenario of each sub-environment."""
        if self._rngs is None:
            raise RuntimeError("call reset() before reading the scenarios")
        return [batch.scenario(row) for batch, row in self._scenario_rows]

    def action_to_control(self, action: np.ndarray) -> np.ndarray:
        return self._sim.action_to_control(_check_actions(action, np.shape(action)))

    def control_to_action(self, control: np.ndarray) -> np.ndarray:
        return self._sim.control_to_action(control)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise ValueError(f"reset got {len(seed)} seeds for {self.num_envs} environments")
            seeds = list(seed)
        else:
            super().reset(seed=seed)
            seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        requested = self._setup.parse_options(options, self.num_envs)
        self._rngs = [seeding.np_random(s)[0] for s in seeds]
        self._load(_ALL, requested)
        self._autoreset[:] = False
        return self._sim.observe(), self._info(np.zeros(self.num_envs, dtype=bool), np.ones(self.num_envs, dtype=bool))

    def _load(self, index: np.ndarray, requested=None) -> None:
        batch = self._setup.draw(self._rngs, range(self.num_envs)[index] if isinstance(index, slice) else index, requested)
        self._sim.load(index, batch, self._rngs)
        for row, i in enumerate(range(self.num_envs)[index] if isinstance(index, slice) else index):
            self._scenario_rows[i] = (batch, row)

    def step(self, actions):
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        actions = _check_actions(actions, (self.num_envs, 2))
        n = self.num_envs
        restart = self._autoreset
        restarting = bool(restart.any())
        if restarting and restart.all():
            reward, terminated, measured = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
            truncated = np.zeros(n, dtype=bool)
        else:
            # Every sub-environment is stepped, the ones about to restart too (cheaper than cutting
            # them out of every array); they take no reading, and load overwrites them below.
            reward, terminated, measured = self._sim.step(actions, self._rngs, hold=restart if restarting else None)
            truncated = ~terminated & (self._sim.steps >= self._sim.config.max_episode_steps)
            if restarting:
                reward[restart] = 0.0
                terminated[restart] = False
                truncated[restart] = False
        ended = terminated | truncated
        final = None
        if self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP and ended.any():
            final = (self._sim.observe(), self._info(truncated, measured), ended)
            restart = ended
            ended = np.zeros(n, dtype=bool)
        if restart.any():
            index = np.flatnonzero(restart)
            self._load(index)
            measured[index] = True
        self._autoreset = ended
        info = self._info(truncated & ~restart, measured)
        if final is not None:
            final_obs, final_info, done = final
            info["final_obs"] = np.array([final_obs[i] if d else None for i, d in enumerate(done)], dtype=object)
            info["_final_obs"] = done
            info["final_info"] = {key: value for key, value in final_info.items() if not key.startswith("_")}
            info["final_info"].update({f"_{key}": done for key in list(info["final_info"])})
            info["_final_info"] = done
        return self._sim.observe(), reward.astype(np.float32), terminated, truncated, info

    def _info(self, truncated: np.ndarray, measured: np.ndarray) -> dict[str, np.ndarray]:
        info = self._sim.info()
        info["cause"] = np.where(truncated & (info["cause"] == ""), "time_limit", info["cause"]).astype(object)
        info["new_reading"] = measured.copy()
        for key in list(info):
            info[f"_{key}"] = np.ones(self.num_envs, dtype=bool)
        return info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("You are calling render method without specifying any render mode.")
            return None
        from drone_rad_env.rendering import Renderer  # lazy: pygame is an optional dependency

        if self._renderers is None:
            self._renderers = [Renderer("rgb_array", fps=self.metadata["render_fps"]) for _ in range(self.num_envs)]
        frames = [renderer.draw(self._sim.scene(i)) for i, renderer in enumerate(self._renderers)]
        return tuple(frames)

    def close_extras(self, **kwargs):
        if self._renderers is not None:
            for renderer in self._renderers:
                renderer.close()
            self._renderers = None
