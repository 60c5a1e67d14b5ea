"""One configuration for DroneRad: every constructor keyword of both environments, with its default.

:class:`DroneRadConfig`'s field names are the keywords of ``gym.make("DroneRad-v7", ...)`` and
``gym.make_vec(...)``; both environments and the registration read their defaults here and
nowhere else. A *tier* is a named set of keyword values (:data:`TIERS`), applied before the
keywords given explicitly, so ``gym.make("DroneRad-v7", tier="weak", background=(50, 50))`` is
the weak tier with a fixed background.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from drone_rad_env.belief import MAX_READING, BeliefSettings
from drone_rad_env.dynamics import QuadrotorParams
from drone_rad_env.observation import check_arena, check_start
from drone_rad_env.radiation import MIN_DISTANCE, NOISE_MODELS
from drone_rad_env.scenarios import MAX_OBSTACLES, PRESETS, Arena, Scenario, ScenarioGenerator
from drone_rad_env.task import RewardWeights
from drone_rad_env.validation import dataclass_from, finite_number, integer, number_range

__all__ = ["DroneRadConfig", "TIERS", "OBSERVATIONS", "DEFAULT_ATTENUATION_RANGE"]

DEFAULT_ATTENUATION_RANGE = (0.5, 2.0)
"""``mu`` range [1/m] of random obstacles with ``attenuation=True``; presets then get its middle."""

OBSERVATIONS = ("features", "belief_map")
"""``"features"``: the flat vector of :class:`~drone_rad_env.observation.ObservationLayout`.
``"belief_map"``: a ``Dict`` of that vector (``"features"``) and the posterior's cell masses
scaled to their peak (``"belief"``), a flat ``[NY * NX]`` vector of the ``[NY, NX]`` image row by
row (``reshape(NY, NX)`` gives the image back), for SB3's ``MultiInputPolicy``."""

TIERS: dict[str, dict[str, Any]] = {
    "default": {},
    "weak": {"source_strength": (200.0, 1000.0)},
    "shielded": {"attenuation": (3.0, 10.0)},
    "cluttered": {"min_obstacles": 5, "max_obstacles": 8, "obstacle_gap": 1.2},
}
"""The benchmark's difficulty tiers as keyword values over the defaults.

``default``: sources of 5e3-5e4 cps m^2 (a few MBq of Cs-137 seen by a small scintillator),
20-80 cps background, 0-4 obstacles that do not attenuate, Poisson counts. ``weak``: sources of
200-1000 cps m^2, as weak as the background a few metres away: the signal shows only close to
the source. ``shielded``: obstacles of mu 3-10 /m, concrete to lead: a source behind one reads
like a much weaker one. ``cluttered``: 5-8 obstacles (1.2 m apart at the least, so that every
gap stays passable)."""


def attenuation_range(attenuation: Any) -> tuple[float, float]:
    """The ``mu`` range [1/m] that an ``attenuation`` keyword means (bool, one value or a pair)."""
    if attenuation is True or isinstance(attenuation, np.bool_) and bool(attenuation):
        return DEFAULT_ATTENUATION_RANGE
    if attenuation is False or attenuation is None or isinstance(attenuation, np.bool_):
        return (0.0, 0.0)
    if isinstance(attenuation, (int, float, np.integer, np.floating)):
        mu = finite_number(attenuation, "attenuation", low=0.0)
        return (mu, mu)
    return number_range(attenuation, "attenuation", positive=False)


MAX_EPISODE_STEPS = 1_000_000
"""The longest time limit in steps (a day at 0.1 s a step): one step of it still changes the
observation's ``time_left`` (float32) by more than :data:`~drone_rad_env.observation.EPISODE_START`
leaves to rounding."""


MAX_PHYSICS_SUBSTEPS = 10_000
"""The most RK4 substeps a control period may take: 10 us steps of the default 0.1 s period,
far finer than the drone's fastest motion needs (the kernels hold the count as a float64
constant, and a count beyond 2^53 would not survive the round trip)."""


POLICY_FIELDS = ("params", "control_period", "physics_substeps", "measurement_interval", "max_episode_steps",
                 "min_distance", "capture_radius", "capture_speed", "observed_obstacles", "belief")
"""The settings a policy built on an environment flies by (its drone, timing, observation slots
and belief); the others draw the scenes (tier, strength, background, obstacles, arena, noise),
score them (reward weights) or package the observation (``observation``: the flat vector alone or
in a dict, from which a policy takes ``obs["features"]``), and the observation and the known scene
carry the scene row by row. The sub-environments of one batch must agree on these."""


def _check_readings_reach(strength: float, background: float, min_distance: float, what: str) -> None:
    """A ``ValueError`` if a source of ``strength`` [cps m^2] over ``background`` [cps] could give
    readings above the belief's :data:`~drone_rad_env.belief.MAX_READING` (at the stand-off
    ``min_distance``): the belief counts a reading above it as that much, and its posterior of
    such readings would be confidently wrong."""
    with np.errstate(over="ignore", divide="ignore"):  # (a stand-off whose square underflows: readings beyond any bound)
        peak = float(np.float64(strength) / np.float64(min_distance) ** 2 + background)
    if not peak <= MAX_READING:
        raise ValueError(f"{what} could give readings up to {peak:.6g} cps (at min_distance {min_distance!r} m), beyond "
                         f"the {MAX_READING:.0e} cps the belief counts: lower the strength or the background, or raise "
                         "min_distance")


def _check_stand_off(min_distance: float, arena: Arena, what: str) -> None:
    """A ``ValueError`` if the stand-off ``min_distance`` exceeds the arena's diagonal (as
    :func:`~drone_rad_env.belief.estimate_sources` refuses it): every reading would be within the
    stand-off of every cell, and the posterior would learn nothing of the source's position."""
    diagonal = float(np.hypot(arena.width, arena.ceiling))
    if min_distance > diagonal:
        raise ValueError(f"min_distance {min_distance!r} is larger than {what} (its diagonal is {diagonal!r} m): every "
                         "reading would be within the stand-off of every point of it")


def check_scenario(scenario: Scenario, config: DroneRadConfig) -> None:
    """A ``ValueError`` if a given scene does not fit the environment of ``config``: more obstacles
    than ``max_obstacles`` (the scene arrays' width), an arena the observation cannot encode, a
    start faster than it encodes, an arena whose diagonal is shorter than ``min_distance``,
    readings that could pass the belief's ``MAX_READING``, or a source stronger or weaker than
    the belief's prior allows
    (``source_strength`` widened by ``belief.strength_margin``): the posterior would have no mass
    at the truth, and converge, confident, somewhere else."""
    if len(scenario.obstacles) > config.max_obstacles:
        raise ValueError(f"the scenario has {len(scenario.obstacles)} obstacles, more than max_obstacles={config.max_obstacles}")
    check_arena(scenario.arena, "the scenario's arena")
    check_start(scenario.start, "the scenario's start")
    _check_stand_off(config.min_distance, scenario.arena, "the scenario's arena")
    _check_readings_reach(scenario.strength, scenario.background, config.min_distance,
                          f"the scenario's source ({scenario.strength!r} cps m^2 over a background of {scenario.background!r} cps)")
    low, high = config.belief.prior_strength_range(config.source_strength)
    if not low <= scenario.strength <= high:
        raise ValueError(f"the scenario's strength {scenario.strength!r} cps m^2 lies outside the belief's prior "
                         f"[{low!r}, {high!r}] (source_strength {config.source_strength!r} widened by the belief's "
                         f"strength_margin {config.belief.strength_margin!r}): make the environment with a "
                         "source_strength range that holds it")


@dataclass(frozen=True)
class DroneRadConfig:
    """Every setting of a DroneRad environment; the field names are the environments' keywords.

    The dataclass fields (``params``, ``reward_weights``, ``arena``, ``belief`` and a ``scenario``)
    also take a dict of their fields, which is what ``EnvSpec.to_json`` writes of them: an env's
    spec round-trips through JSON (``gym.make(EnvSpec.from_json(env.spec.to_json()))``).

    Args:
        scenario: ``"random"`` (scenes from the generator), a preset name (``"paper_open"``,
            ``"paper_obstacle"``) or a :class:`~drone_rad_env.Scenario`.
        tier: the name of the :data:`TIERS` entry whose values were applied, a record:
            :meth:`from_keywords` (which the environments call) applies the tier's values, the
            constructor and :meth:`replace` take the fields as given.
        noise: ``"poisson"`` counting noise or ``"none"`` (the paper's expected readings).
        attenuation: obstacles' ``mu`` [1/m]: ``False`` (0), ``True`` (0.5-2), a value or a
            ``(low, high)`` range.
        source_strength: the generator's source strength range [cps m^2], log-uniform.
        background: the generator's background range [cps].
        min_obstacles, max_obstacles: the range of the obstacle count (uniform); ``max_obstacles``
            is also the most obstacles a scene may hold (at most :data:`MAX_OBSTACLES`, 64).
        obstacle_gap: the generator's smallest gap [m] between two obstacles' surfaces.
        observed_obstacles: obstacle slots of the observation (nearest first, at most 64); the
            sensor, the belief and the scene interface see every obstacle whatever this is.
        observation: one of :data:`OBSERVATIONS`.
        measurement_interval: seconds per reading, a whole multiple of ``control_period``.
        control_period: seconds per step (zero-order hold).
        physics_substeps: RK4 substeps per step (at most :data:`MAX_PHYSICS_SUBSTEPS`, 10,000).
        params: the quadrotor's :class:`~drone_rad_env.QuadrotorParams`.
        reward_weights: the reward's :class:`~drone_rad_env.RewardWeights` (or a dict of them).
        capture_radius: capture within this distance [m] of the source ...
        capture_speed: ... below this speed [m/s].
        arena: the flight area (:class:`~drone_rad_env.Arena`) of the generator's scenes and of a
            preset; a :class:`~drone_rad_env.Scenario` flies in its own (another arena than the
            default, not the scenario's, is refused).
        max_episode_steps: the time limit in steps (300 = 30 s).
        belief: the posterior's :class:`~drone_rad_env.BeliefSettings`.
        min_distance: the sensor's stand-off ``r_min`` [m].
    """

    scenario: str | Scenario = "random"
    tier: str = "default"
    noise: str = "poisson"
    attenuation: bool | float | tuple[float, float] = False
    source_strength: tuple[float, float] = (5.0e3, 5.0e4)
    background: tuple[float, float] = (20.0, 80.0)
    min_obstacles: int = 0
    max_obstacles: int = 4
    obstacle_gap: float = 1.5
    observed_obstacles: int = 4
    observation: str = "features"
    measurement_interval: float = 1.0
    control_period: float = 0.1
    physics_substeps: int = 2
    params: QuadrotorParams = field(default_factory=QuadrotorParams)
    reward_weights: RewardWeights = field(default_factory=RewardWeights)
    capture_radius: float = 0.5
    capture_speed: float = 1.0
    arena: Arena = field(default_factory=Arena)
    max_episode_steps: int = 300
    belief: BeliefSettings = field(default_factory=BeliefSettings)
    min_distance: float = MIN_DISTANCE

    def __post_init__(self) -> None:
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        # the dataclass keywords, also as the dicts of their fields that a spec's JSON holds
        for name, kind in (("params", QuadrotorParams), ("reward_weights", RewardWeights), ("arena", Arena),
                           ("belief", BeliefSettings)):
            put(name, dataclass_from(getattr(self, name), kind, name))
        if isinstance(self.scenario, dict):
            put("scenario", dataclass_from(self.scenario, Scenario, "scenario"))
        if not (isinstance(self.scenario, Scenario) or (isinstance(self.scenario, str) and (self.scenario == "random" or self.scenario in PRESETS))):
            raise ValueError(f"scenario must be 'random', one of the presets {sorted(PRESETS)} or a Scenario, got {self.scenario!r}")
        if not isinstance(self.tier, str) or self.tier not in TIERS:
            raise ValueError(f"tier must be one of {list(TIERS)}, got {self.tier!r}")
        if not isinstance(self.noise, str) or self.noise not in NOISE_MODELS:
            raise ValueError(f"noise must be one of {NOISE_MODELS}, got {self.noise!r}")
        attenuation_range(self.attenuation)  # validates
        if self.attenuation is not None and not isinstance(self.attenuation, (bool, np.bool_, int, float, np.integer, np.floating)):
            put("attenuation", number_range(self.attenuation, "attenuation", positive=False))  # a pair as a tuple (hashable)
        put("source_strength", number_range(self.source_strength, "source_strength", positive=True))
        self.belief.prior_strength_range(self.source_strength, "source_strength")  # validates the belief's prior
        put("background", number_range(self.background, "background", positive=False))
        put("min_obstacles", integer(self.min_obstacles, "min_obstacles", 0))
        put("max_obstacles", integer(self.max_obstacles, "max_obstacles", 0))
        if self.max_obstacles > MAX_OBSTACLES:
            raise ValueError(f"max_obstacles must be at most {MAX_OBSTACLES}, got {self.max_obstacles}")
        if self.min_obstacles > self.max_obstacles:
            raise ValueError(f"min_obstacles ({self.min_obstacles}) must not exceed max_obstacles ({self.max_obstacles})")
        put("obstacle_gap", finite_number(self.obstacle_gap, "obstacle_gap", low=0.0))
        put("observed_obstacles", integer(self.observed_obstacles, "observed_obstacles", 0))
        if self.observed_obstacles > MAX_OBSTACLES:
            raise ValueError(f"observed_obstacles must be at most {MAX_OBSTACLES} (a scene's most obstacles), got "
                             f"{self.observed_obstacles}")
        if not isinstance(self.observation, str) or self.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {self.observation!r}")
        for name in ("measurement_interval", "control_period", "capture_radius", "capture_speed", "min_distance"):
            put(name, finite_number(getattr(self, name), name, low=0.0, strict=True))
        put("physics_substeps", integer(self.physics_substeps, "physics_substeps", 1))
        if self.physics_substeps > MAX_PHYSICS_SUBSTEPS:
            raise ValueError(f"physics_substeps must be at most {MAX_PHYSICS_SUBSTEPS} (RK4 steps of "
                             f"{self.control_period / MAX_PHYSICS_SUBSTEPS:.3g} s), got {self.physics_substeps}")
        put("max_episode_steps", integer(self.max_episode_steps, "max_episode_steps", 1))
        if self.max_episode_steps > MAX_EPISODE_STEPS:
            raise ValueError(f"max_episode_steps must be at most {MAX_EPISODE_STEPS} (the observation's time left "
                             f"tells an episode's first step by it), got {self.max_episode_steps}")
        ratio = self.measurement_interval / self.control_period
        if ratio > MAX_EPISODE_STEPS:
            raise ValueError(f"measurement_interval ({self.measurement_interval} s) must be at most {MAX_EPISODE_STEPS} "
                             f"control periods ({self.control_period} s)")
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"measurement_interval ({self.measurement_interval} s) must be a whole multiple of "
                f"control_period ({self.control_period} s)"
            )
        check_arena(self.arena, "arena")
        fixed = self.fixed_scenario()  # a Scenario, or a preset's, checked alike
        if isinstance(self.scenario, Scenario) and self.arena not in (Arena(), self.scenario.arena):
            raise ValueError(f"arena {self.arena} is not the scenario's own, {self.scenario.arena}: a Scenario flies in "
                             "its arena; give it that arena (dataclasses.replace(scenario, arena=...)) and leave arena out")
        if fixed is not None:
            check_scenario(fixed, self)
        else:  # the generator's scenes (a scene given at reset is checked by check_scenario then)
            _check_stand_off(self.min_distance, self.arena, "the arena")
            _check_readings_reach(self.source_strength[1], self.background[1], self.min_distance,
                                  f"source_strength up to {self.source_strength[1]!r} cps m^2 over a background up to "
                                  f"{self.background[1]!r} cps")
        try:
            self.generator  # validates the generator's own constraints (every env holds one, a preset's too)
        except ValueError as e:  # (the only generator setting not checked above is the arena)
            raise ValueError(f"arena {self.arena} does not fit the scene generator: {e}") from None

    @classmethod
    def from_keywords(cls, **keywords: Any) -> DroneRadConfig:
        """The configuration of the keywords given, over the defaults of their tier.

        Raises:
            ValueError: an unknown keyword (the message lists the known ones) or a bad value.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(keywords) - known)
        if unknown:
            raise ValueError(f"unknown keyword argument(s) {unknown}; the keywords are {sorted(known)}")
        tier = keywords.get("tier", "default")
        if not isinstance(tier, str) or tier not in TIERS:
            raise ValueError(f"tier must be one of {list(TIERS)}, got {tier!r}")
        return cls(**{**TIERS[tier], **keywords})

    def replace(self, **changes: Any) -> DroneRadConfig:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def keywords(self) -> dict[str, Any]:
        """The fields as a dict of keywords (``from_keywords(**config.keywords()) == config``)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    # -- derived quantities, in one place -----------------------------------------------------------

    @property
    def mu_range(self) -> tuple[float, float]:
        """The obstacles' attenuation range [1/m]."""
        return attenuation_range(self.attenuation)

    @property
    def steps_per_measurement(self) -> int:
        return round(self.measurement_interval / self.control_period)

    @property
    def history_capacity(self) -> int:
        """Readings an episode can hold: the one at the start and one per interval after it."""
        return self.max_episode_steps // self.steps_per_measurement + 1

    @property
    def render_fps(self) -> int:
        """Frames per second of rendering: one frame a step, at least 1 (RecordVideo needs a positive rate)."""
        return max(1, round(1.0 / self.control_period))

    @property
    def generator(self) -> ScenarioGenerator:
        """The scene generator of ``scenario="random"``."""
        return ScenarioGenerator(
            arena=self.arena, min_obstacles=self.min_obstacles, max_obstacles=self.max_obstacles, mu_range=self.mu_range,
            strength_range=self.source_strength, background_range=self.background, min_gap=self.obstacle_gap,
        )

    def fixed_scenario(self) -> Scenario | None:
        """The scenario every episode runs, or None for random scenes; presets fly in ``arena`` and
        take the attenuation's middle."""
        if isinstance(self.scenario, Scenario):
            return self.scenario
        if self.scenario == "random":
            return None
        preset = PRESETS[self.scenario]()
        if preset.arena != self.arena:  # a preset flies in the arena asked for
            try:
                preset = replace(preset, arena=self.arena)
            except ValueError as e:
                raise ValueError(f"the preset {self.scenario!r} does not fit arena {self.arena}: {e}") from None
        low, high = self.mu_range
        return preset.with_attenuation(0.5 * low + 0.5 * high) if high > 0 else preset  # (halves: no overflow)

    def as_dict(self) -> dict[str, Any]:
        """A plain-data view (for records and ``spec.to_json``)."""
        return asdict(self)
