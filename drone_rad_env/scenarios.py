"""Search scenarios: the arena, circular obstacles, the hidden source, and where the drone starts.

A :class:`Scenario` is one fully specified search problem. The paper's two set-ups are presets
(:data:`PRESETS`); :class:`ScenarioGenerator` draws random ones from a seeded generator, always
leaving the start and the source clear of every obstacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from functools import cached_property
from typing import Any

import numpy as np

__all__ = ["Arena", "Obstacle", "Scenario", "ScenarioBatch", "ScenarioGenerator", "PRESETS", "make_preset"]


def _finite_pair(value: Any, name: str) -> tuple[float, float]:
    try:
        pair = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair of numbers (x, y), got {value!r}") from None
    if len(pair) != 2 or not all(math.isfinite(v) for v in pair):
        raise ValueError(f"{name} must be a pair of finite numbers (x, y), got {value!r}")
    return pair


def _finite_number(value: Any, name: str, *, minimum: float | None = None, strict: bool = False) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if minimum is not None and (number <= minimum if strict else number < minimum):
        relation = ">" if strict else ">="
        raise ValueError(f"{name} must be {relation} {minimum}, got {value!r}")
    return number


@dataclass(frozen=True)
class Arena:
    """The flight area: ``x_min <= x <= x_max`` and ``0 <= y <= ceiling``; ``y = 0`` is the ground."""

    x_min: float = -5.0
    x_max: float = 10.0
    ceiling: float = 10.0

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _finite_number(getattr(self, f.name), f"Arena.{f.name}"))
        if self.x_max <= self.x_min:
            raise ValueError(f"Arena.x_max ({self.x_max}) must exceed Arena.x_min ({self.x_min})")
        if self.ceiling <= 0:
            raise ValueError(f"Arena.ceiling must be above the ground (> 0), got {self.ceiling}")

    @property
    def width(self) -> float:
        return self.x_max - self.x_min

    @property
    def bounds(self) -> np.ndarray:
        """``[x_min, x_max, y_min, y_max]`` with ``y_min = 0``."""
        return np.array([self.x_min, self.x_max, 0.0, self.ceiling])

    def contains(self, point: tuple[float, float], margin: float = 0.0) -> bool:
        x, y = point
        return (self.x_min + margin <= x <= self.x_max - margin) and (margin <= y <= self.ceiling - margin)


@dataclass(frozen=True)
class Obstacle:
    """A circular obstacle. ``mu`` is its linear attenuation coefficient [1/m]; 0 lets radiation through.

    Args:
        center: ``(x, y)`` [m].
        radius: [m], positive.
        mu: [1/m], non-negative. Attenuation multiplies a reading by ``exp(-mu d)`` for a chord
            ``d`` through the obstacle (paper eq. 6).
    """

    center: tuple[float, float]
    radius: float
    mu: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _finite_pair(self.center, "Obstacle.center"))
        object.__setattr__(self, "radius", _finite_number(self.radius, "Obstacle.radius", minimum=0.0, strict=True))
        object.__setattr__(self, "mu", _finite_number(self.mu, "Obstacle.mu", minimum=0.0))

    def clearance(self, point: tuple[float, float]) -> float:
        """Distance from ``point`` to the obstacle's surface (negative inside)."""
        return math.hypot(point[0] - self.center[0], point[1] - self.center[1]) - self.radius

    def as_row(self) -> tuple[float, float, float, float]:
        return (*self.center, self.radius, self.mu)


@dataclass(frozen=True)
class Scenario:
    """One search problem.

    Args:
        source: true source position ``(x, y)`` [m].
        strength: source strength ``k`` [cps m^2] (the count rate 1 m from the bare source).
        start: the drone's initial state ``(x, y, theta, xdot, ydot, thetadot)``, or just ``(x, y)``
            for a drone at rest.
        obstacles: the obstacles, each an :class:`Obstacle` or a ``(x, y, radius[, mu])`` tuple.
        background: background count rate [cps].
        arena: the flight area.
        name: a label for tables and plots.

    Raises:
        ValueError: a non-finite number, a start or source outside the arena, a start or source
            inside an obstacle, a non-positive strength or a negative background.
    """

    source: tuple[float, float]
    strength: float = 1.0e4
    start: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    obstacles: tuple[Obstacle, ...] = ()
    background: float = 0.0
    arena: Arena = field(default_factory=Arena)
    name: str = "custom"

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        set_("source", _finite_pair(self.source, "Scenario.source"))
        set_("strength", _finite_number(self.strength, "Scenario.strength", minimum=0.0, strict=True))
        set_("background", _finite_number(self.background, "Scenario.background", minimum=0.0))
        start = tuple(float(v) for v in np.asarray(self.start, dtype=np.float64).ravel())
        if len(start) == 2:
            start = start + (0.0,) * 4
        if len(start) != 6 or not all(math.isfinite(v) for v in start):
            raise ValueError(f"Scenario.start must be 2 or 6 finite numbers, got {self.start!r}")
        set_("start", start)
        if not isinstance(self.arena, Arena):
            raise ValueError(f"Scenario.arena must be an Arena, got {type(self.arena).__name__}")
        obstacles = []
        for i, ob in enumerate(self.obstacles):
            if not isinstance(ob, Obstacle):
                try:
                    ob = Obstacle((ob[0], ob[1]), *ob[2:])
                except (TypeError, IndexError) as e:
                    raise ValueError(f"Scenario.obstacles[{i}] must be an Obstacle or (x, y, radius[, mu]), got {ob!r}") from e
            obstacles.append(ob)
        set_("obstacles", tuple(obstacles))
        for label, point in (("source", self.source), ("start", start[:2])):
            if not self.arena.contains(point):
                raise ValueError(f"Scenario.{label} {point} lies outside the arena {self.arena}")
            for i, ob in enumerate(self.obstacles):
                if ob.clearance(point) <= 0.0:
                    raise ValueError(f"Scenario.{label} {point} lies inside obstacle {i} ({ob})")

    @property
    def start_position(self) -> tuple[float, float]:
        return self.start[0], self.start[1]

    @property
    def attenuating(self) -> bool:
        return any(ob.mu > 0 for ob in self.obstacles)

    def obstacle_array(self, slots: int | None = None) -> np.ndarray:
        """The obstacles as rows ``(x, y, radius, mu)``, zero-padded to ``slots`` rows."""
        slots = len(self.obstacles) if slots is None else slots
        if len(self.obstacles) > slots:
            raise ValueError(f"the scenario has {len(self.obstacles)} obstacles, more than the {slots} slots")
        rows = np.zeros((slots, 4))
        for i, ob in enumerate(self.obstacles):
            rows[i] = ob.as_row()
        return rows

    def with_attenuation(self, mu: float) -> Scenario:
        """The same scenario with every obstacle's ``mu`` set to ``mu``."""
        return replace(self, obstacles=tuple(replace(ob, mu=mu) for ob in self.obstacles))


def _paper_open() -> Scenario:
    return Scenario(source=(5.0, 5.0), strength=1.0e4, start=(0.0, 0.0), name="paper_open")


def _paper_obstacle() -> Scenario:
    return Scenario(
        source=(5.0, 5.0), strength=1.0e4, start=(0.0, 0.0),
        obstacles=(Obstacle((1.0, 5.0), 0.5),), name="paper_obstacle",
    )


PRESETS = {"paper_open": _paper_open, "paper_obstacle": _paper_obstacle}
"""The paper's set-ups (section 5): start at rest at (0, 0), source at (5, 5), no background;
``paper_obstacle`` adds a non-attenuating obstacle of radius 0.5 m at (1, 5)."""


def make_preset(name: str) -> Scenario:
    """The preset scenario called ``name`` (one of :data:`PRESETS`)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown scenario preset {name!r}; the presets are {sorted(PRESETS)}") from None


@dataclass(frozen=True)
class ScenarioBatch:
    """Many scenarios as arrays, the form the simulation loads; :meth:`scenario` gives one back."""

    start: np.ndarray  # [M, 6]
    source: np.ndarray  # [M, 2]
    strength: np.ndarray  # [M]
    background: np.ndarray  # [M]
    obstacles: np.ndarray  # [M, K, 4] rows (x, y, radius, mu); zero rows are empty slots
    arena: np.ndarray  # [M, 3] (x_min, x_max, ceiling)
    names: tuple[str, ...]

    def __len__(self) -> int:
        return self.start.shape[0]

    @classmethod
    def from_scenarios(cls, scenarios: list[Scenario], slots: int) -> ScenarioBatch:
        return cls(
            start=np.array([sc.start for sc in scenarios], dtype=np.float64).reshape(-1, 6),
            source=np.array([sc.source for sc in scenarios], dtype=np.float64).reshape(-1, 2),
            strength=np.array([sc.strength for sc in scenarios], dtype=np.float64),
            background=np.array([sc.background for sc in scenarios], dtype=np.float64),
            obstacles=np.stack([sc.obstacle_array(slots) for sc in scenarios]) if scenarios else np.zeros((0, slots, 4)),
            arena=np.array([(sc.arena.x_min, sc.arena.x_max, sc.arena.ceiling) for sc in scenarios]).reshape(-1, 3),
            names=tuple(sc.name for sc in scenarios),
        )

    def scenario(self, i: int) -> Scenario:
        """Scenario ``i`` as a validated :class:`Scenario`."""
        rows = self.obstacles[i]
        return Scenario(
            source=tuple(self.source[i]),
            strength=float(self.strength[i]),
            start=tuple(self.start[i]),
            obstacles=tuple(Obstacle((r[0], r[1]), r[2], r[3]) for r in rows if r[2] > 0),
            background=float(self.background[i]),
            arena=Arena(*self.arena[i]),
            name=self.names[i],
        )


_SOURCE_CANDIDATES = 16
_OBSTACLE_CANDIDATES = 16


@dataclass(frozen=True)
class ScenarioGenerator:
    """Seeded random scenarios: the family behind ``DroneRad-v0``'s default resets.

    The drone starts at rest, airborne, low in the arena; the source lies at least
    ``min_source_distance`` away. Even-numbered obstacle proposals are placed near the straight
    line from start to source, where they are in the way, odd-numbered ones anywhere. An
    obstacle is kept when it keeps ``clearance`` from the start, the source, the walls, the
    ground and the ceiling, and ``min_gap`` from the obstacles already kept, so that a way
    around each of them always exists; proposals stop once the drawn count (uniform in
    ``0 .. max_obstacles``) is reached, and a crowded scenario may end with fewer.

    Each scenario consumes exactly :attr:`uniforms_per_scenario` uniform numbers, which is what
    lets the vector environment draw many scenarios in one numpy pass, from one generator per
    sub-environment, and still match the scalar environment.

    Args:
        arena: the flight area.
        max_obstacles: the most obstacles a scenario holds.
        radius_range: obstacle radius range [m].
        mu_range: attenuation coefficient range [1/m]; ``(0, 0)`` for non-attenuating obstacles.
        strength_range: source strength range [cps m^2], drawn log-uniformly.
        background_range: background count rate range [cps].
        start_height_range: start altitude range [m].
        min_source_distance: smallest start-to-source distance [m].
        clearance: smallest gap [m] between an obstacle's surface and the start, the source,
            the arena's walls, the ground and the ceiling.
        min_gap: smallest gap [m] between two obstacles' surfaces.
    """

    arena: Arena = field(default_factory=Arena)
    max_obstacles: int = 4
    radius_range: tuple[float, float] = (0.4, 1.0)
    mu_range: tuple[float, float] = (0.0, 0.0)
    strength_range: tuple[float, float] = (5.0e3, 5.0e4)
    background_range: tuple[float, float] = (20.0, 80.0)
    start_height_range: tuple[float, float] = (1.0, 3.0)
    min_source_distance: float = 4.0
    clearance: float = 1.0
    min_gap: float = 1.5

    uniforms_per_scenario = 2 + 2 * _SOURCE_CANDIDATES + 1 + 4 * _OBSTACLE_CANDIDATES + 2

    def __post_init__(self) -> None:
        if not isinstance(self.arena, Arena):
            raise ValueError(f"ScenarioGenerator.arena must be an Arena, got {type(self.arena).__name__}")
        if not (isinstance(self.max_obstacles, (int, np.integer)) and not isinstance(self.max_obstacles, bool) and self.max_obstacles >= 0):
            raise ValueError(f"ScenarioGenerator.max_obstacles must be a non-negative integer, got {self.max_obstacles!r}")
        for name in ("radius_range", "mu_range", "strength_range", "background_range", "start_height_range"):
            low, high = _finite_pair(getattr(self, name), f"ScenarioGenerator.{name}")
            positive = name in ("radius_range", "strength_range")
            if low < 0 or high < low or (positive and low <= 0):
                raise ValueError(
                    f"ScenarioGenerator.{name} must be a pair low <= high of {'positive' if positive else 'non-negative'} numbers, got {(low, high)}"
                )
            object.__setattr__(self, name, (low, high))
        for name in ("min_source_distance", "clearance", "min_gap"):
            object.__setattr__(self, name, _finite_number(getattr(self, name), f"ScenarioGenerator.{name}", minimum=0.0))
        if self.start_height_range[1] >= self.arena.ceiling or self.start_height_range[0] <= 0:
            raise ValueError(
                f"ScenarioGenerator.start_height_range {self.start_height_range} must lie between the ground and the ceiling {self.arena.ceiling}"
            )
        if self.arena.width <= 2.0 or self.arena.ceiling <= 2.0:
            raise ValueError(f"the arena {self.arena} is too small for random scenarios (at least 2 m each way)")

    def sample(self, rng: np.random.Generator, name: str = "random") -> Scenario:
        """Draw one scenario; every random number comes from ``rng``."""
        return self.sample_batch(rng.random((1, self.uniforms_per_scenario)), name=name).scenario(0)

    def sample_batch(self, uniforms: np.ndarray, slots: int | None = None, name: str = "random") -> ScenarioBatch:
        """Turn uniforms ``[M, uniforms_per_scenario]`` into ``M`` scenarios, as arrays with ``slots`` obstacle rows.

        The uniforms of one scenario are laid out as: the start (2), the source proposals (x, y)
        (``2 * 16``), the obstacle count (1), per obstacle proposal (t, s, radius, mu) (``4 * 16``),
        the strength (1) and the background (1). Every number that only needs to be rescaled
        to its range is rescaled by one affine map of the whole row.
        """
        slots = self.max_obstacles if slots is None else slots
        if slots < self.max_obstacles:
            raise ValueError(f"slots ({slots}) must be at least max_obstacles ({self.max_obstacles})")
        u = np.asarray(uniforms, dtype=np.float64)
        if u.ndim != 2 or u.shape[1] != self.uniforms_per_scenario:
            raise ValueError(f"uniforms must have shape [M, {self.uniforms_per_scenario}], got {u.shape}")
        m, arena, n_obs = u.shape[0], self.arena, _OBSTACLE_CANDIDATES
        low, span = self._affine
        values = span * u
        values += low  # every _lerp(low, high, u) of the layout at once
        rows = np.arange(m)

        start = np.zeros((m, 6))
        start_xy = start[:, :2]
        start_xy[...] = values[:, 0:2]
        # The source: the first proposal far enough from the start, else the farthest one
        # (argmax finds the first infinity when there is one, the largest distance otherwise).
        proposals = values[:, 2 : 2 + 2 * _SOURCE_CANDIDATES].reshape(m, _SOURCE_CANDIDATES, 2)
        offset = proposals - start_xy[:, None, :]
        distance = np.hypot(offset[..., 0], offset[..., 1])
        source = proposals[rows, np.where(distance >= self.min_source_distance, np.inf, distance).argmax(axis=1)]
        count = np.minimum(values[:, 2 + 2 * _SOURCE_CANDIDATES].astype(np.int64), self.max_obstacles)

        # Obstacle proposals, all at once: even ones near the start-source segment, odd ones
        # anywhere their clearance from the walls allows. ``proposal`` rows become (x, y, r, mu).
        proposal = values[:, 3 + 2 * _SOURCE_CANDIDATES : 3 + 2 * _SOURCE_CANDIDATES + 4 * n_obs].reshape(m, n_obs, 4)
        radius = proposal[..., 2]
        reach = (radius + self.clearance)[..., None]
        box_low = self._box_low + reach  # (x_min + reach, reach)
        box_high = self._box_high - reach  # (x_max - reach, ceiling - reach)
        along = source - start_xy
        normal = along[:, ::-1] * _PERPENDICULAR
        normal /= np.maximum(np.hypot(along[:, 0], along[:, 1]), 1e-9)[:, None]
        even, odd = proposal[:, 0::2], proposal[:, 1::2]
        on_line = start_xy[:, None, :] + even[..., 0:1] * along[:, None, :]
        on_line += even[..., 1:2] * normal[:, None, :]
        anywhere = box_high[:, 1::2] - box_low[:, 1::2]
        anywhere *= odd[..., 0:2]
        anywhere += box_low[:, 1::2]
        even[..., 0:2] = on_line
        odd[..., 0:2] = anywhere
        center = proposal[..., 0:2]
        feasible = ((center >= box_low) & (center <= box_high)).all(axis=2)
        # x and y apart from here on: numpy's inner loops then run along the proposals
        cx, cy = center[..., 0], center[..., 1]
        ends = np.concatenate((start_xy, source), axis=1)  # (start x, start y, source x, source y)
        end_gap = np.hypot(cx[..., None] - ends[:, None, 0::2], cy[..., None] - ends[:, None, 1::2])
        end_gap -= radius[..., None]
        feasible &= (end_gap >= self.clearance).all(axis=2)

        # Greedy acceptance in proposal order, a proposal kept when it keeps min_gap from every
        # one kept before it, until the count is reached. Each round keeps the first proposal
        # still available and drops those too close to it, so the gaps are computed to the kept
        # proposals only (the earlier ones are gone already, the kept one clashes with itself).
        obstacles = np.zeros((m, slots, 4))
        available = feasible
        rounds = int(count.max(initial=0))
        for r in range(rounds):
            first = available.argmax(axis=1)
            keep = available[rows, first]
            keep &= count > r
            kept = proposal[rows, first]
            obstacles[:, r] = kept * keep[:, None]
            if r + 1 < rounds:
                gap = np.hypot(cx - kept[:, 0:1], cy - kept[:, 1:2])
                gap -= radius
                gap -= kept[:, 2:3]
                available = available & (gap >= self.min_gap)
        strength = np.exp(values[:, -2])
        background = values[:, -1]
        return ScenarioBatch(
            start=start, source=source, strength=strength, background=background, obstacles=obstacles,
            arena=self._arena_row.repeat(m, axis=0), names=(name,) * m,
        )

    @cached_property
    def _affine(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high - low)`` per uniform of a scenario: ``low + (high - low) u`` is each one's ``_lerp``.

        Uniforms that are not rescaled on their own (the obstacle proposals placed "anywhere",
        whose range depends on their radius) map to themselves.
        """
        arena, margin = self.arena, 1.0
        ranges = [(arena.x_min + margin, arena.x_max - margin), self.start_height_range]
        ranges += [(arena.x_min + margin, arena.x_max - margin), (margin, arena.ceiling - margin)] * _SOURCE_CANDIDATES
        ranges += [(0.0, float(self.max_obstacles + 1))]  # the count: u (max + 1), rounded down below
        for c in range(_OBSTACLE_CANDIDATES):
            position = [(0.25, 0.75), (-1.0, 1.0)] if c % 2 == 0 else [(0.0, 1.0), (0.0, 1.0)]
            ranges += position + [self.radius_range, self.mu_range]
        log_strength = np.log(self.strength_range)
        ranges += [(log_strength[0], log_strength[1]), self.background_range]
        low = np.array([r[0] for r in ranges], dtype=np.float64)
        span = np.array([r[1] - r[0] for r in ranges], dtype=np.float64)
        assert low.size == self.uniforms_per_scenario
        return low, span

    @cached_property
    def _box_low(self) -> np.ndarray:
        return np.array([self.arena.x_min, 0.0])

    @cached_property
    def _box_high(self) -> np.ndarray:
        return np.array([self.arena.x_max, self.arena.ceiling])

    @cached_property
    def _arena_row(self) -> np.ndarray:
        return np.array([[self.arena.x_min, self.arena.x_max, self.arena.ceiling]])


_PERPENDICULAR = np.array([-1.0, 1.0])  # (-y, x) from (x, y) reversed


def _lerp(low, high, t):
    return low + (high - low) * t
