"""Search scenarios: the arena, circular obstacles, the hidden source, and where the drone starts.

A :class:`Scenario` is one fully specified search problem. The paper's two set-ups are presets
(:data:`PRESETS`); :class:`ScenarioGenerator` draws random ones from a seeded generator, always
leaving the start and the source clear of every obstacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numba import njit

from drone_rad_env.validation import dataclass_from, finite_number, number_pair

__all__ = ["Arena", "Obstacle", "Scenario", "ScenarioBatch", "ScenarioGenerator", "PRESETS", "make_preset", "sample_scene",
           "MAX_OBSTACLES", "MAX_UNIFORMS_PER_SCENE"]


MAX_OBSTACLES = 64
"""The most obstacles a scene may hold (and the observation carry slots for): a reading costs
the belief cells x obstacles, and every obstacle's row is held per env (the cluttered tier's
scenes hold 5-8)."""


@dataclass(frozen=True)
class Arena:
    """The flight area: ``x_min <= x <= x_max`` and ``0 <= y <= ceiling``; ``y = 0`` is the ground."""

    x_min: float = -5.0
    x_max: float = 10.0
    ceiling: float = 10.0

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, finite_number(getattr(self, f.name), f"Arena.{f.name}"))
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
        object.__setattr__(self, "center", number_pair(self.center, "Obstacle.center"))
        object.__setattr__(self, "radius", finite_number(self.radius, "Obstacle.radius", low=0.0, strict=True))
        object.__setattr__(self, "mu", finite_number(self.mu, "Obstacle.mu", low=0.0))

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
        obstacles: the obstacles, a sequence of :class:`Obstacle`, ``(x, y, radius[, mu])`` rows or
            dicts of an Obstacle's fields.
        background: background count rate [cps].
        arena: the flight area, an :class:`Arena` (or a dict of its fields).
        name: a label for tables and plots, a string.

    Raises:
        ValueError: a field of the wrong kind (a number that is not one, a start of other than 2
            or 6 numbers, obstacles that are not a sequence of rows, an arena that is not an
            :class:`Arena` or a dict of its fields, a name that is not a string) or a non-finite number, a start or source
            outside the arena, a start or source inside an obstacle, a non-positive strength or a
            negative background; each message names the field (``Scenario.start``, ...).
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
        set_("source", number_pair(self.source, "Scenario.source"))
        set_("strength", finite_number(self.strength, "Scenario.strength", low=0.0, strict=True))
        set_("background", finite_number(self.background, "Scenario.background", low=0.0))
        start = _start(self.start)
        set_("start", start)
        set_("arena", dataclass_from(self.arena, Arena, "Scenario.arena"))
        if not isinstance(self.name, str):
            raise ValueError(f"Scenario.name must be a string, got {self.name!r}")
        set_("obstacles", _obstacles(self.obstacles))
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


def _start(value: Any) -> tuple[float, ...]:
    """``Scenario.start`` as six floats (two, ``(x, y)``, for a drone at rest), or a ``ValueError`` naming it."""
    message = f"Scenario.start must be 2 or 6 finite numbers (x, y[, theta, xdot, ydot, thetadot]), got {value!r}"
    try:
        array = np.asarray(value)
    except ValueError:  # rows of different lengths
        raise ValueError(message) from None
    if isinstance(value, (str, bytes)) or array.dtype.kind not in "iuf":  # (no booleans, strings or objects)
        raise ValueError(message)
    if array.ndim == 1 and any(isinstance(v, (bool, np.bool_)) for v in value):  # (a boolean among floats casts)
        raise ValueError(message)
    start = tuple(float(v) for v in array.astype(np.float64).ravel())
    if len(start) == 2:
        start = start + (0.0,) * 4
    if len(start) != 6 or not all(math.isfinite(v) for v in start):
        raise ValueError(message)
    return start


def _obstacles(value: Any) -> tuple[Obstacle, ...]:
    """``Scenario.obstacles`` as Obstacles, or a ``ValueError`` naming the field (and the row at fault)."""
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__iter__"):
        raise ValueError(f"Scenario.obstacles must be a sequence of Obstacles or (x, y, radius[, mu]) rows, got {value!r}")
    obstacles = []
    for i, ob in enumerate(value):
        if isinstance(ob, dict):  # (a JSON copy of an Obstacle)
            ob = dataclass_from(ob, Obstacle, f"Scenario.obstacles[{i}]")
        if not isinstance(ob, Obstacle):
            if isinstance(ob, (str, bytes)) or not 3 <= (len(ob) if hasattr(ob, "__len__") else 0) <= 4:
                raise ValueError(f"Scenario.obstacles[{i}] must be an Obstacle or (x, y, radius[, mu]), got {ob!r}")
            try:
                ob = Obstacle((ob[0], ob[1]), *ob[2:])
            except (TypeError, IndexError) as e:
                raise ValueError(f"Scenario.obstacles[{i}] must be an Obstacle or (x, y, radius[, mu]), got {ob!r}") from e
            except ValueError as e:  # the Obstacle's own check, named after the scenario's row
                raise ValueError(f"Scenario.obstacles[{i}] {ob!r} is no obstacle: {e}") from None
        obstacles.append(ob)
    return tuple(obstacles)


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


_SOURCE_PROPOSALS = 16
WALL_MARGIN = 1.0
"""A drawn start's and source's least distance [m] from the walls (and the source's from the ground and the ceiling)."""
FALLBACK_CHANCE = 1.0e-6
"""The largest chance that a drawn source falls back inside the start's exclusion disc (every one of
its proposals too close: :func:`sample_scene`) for which the belief's prior still excludes the disc
(:func:`source_support`)."""
_OBSTACLE_PROPOSALS = 240
_SCENE_ATTEMPTS = 4
UNIFORMS_PER_SCENE = 2 + 2 * _SOURCE_PROPOSALS + 1 + 4 * _OBSTACLE_PROPOSALS + 2
"""The most uniforms one scene can consume in one attempt (start, source proposals, obstacle
count, obstacle proposals, strength, background)."""
MAX_UNIFORMS_PER_SCENE = _SCENE_ATTEMPTS * UNIFORMS_PER_SCENE
"""The most uniforms :func:`sample_scene` ever consumes."""
# columns of a generator's parameter row
(_G_X_MIN, _G_X_MAX, _G_CEILING, _G_MIN_OBSTACLES, _G_MAX_OBSTACLES, _G_R_LOW, _G_R_HIGH, _G_MU_LOW, _G_MU_HIGH,
 _G_K_LOW, _G_K_HIGH, _G_B_LOW, _G_B_HIGH, _G_H_LOW, _G_H_HIGH, _G_SOURCE_DISTANCE, _G_CLEARANCE, _G_GAP) = range(18)


@njit(cache=True)
def _next(pool, cursor):
    """The next uniform of a stream (``cursor`` a one-element counter)."""
    u = pool[cursor[0]]
    cursor[0] += 1
    return u


@njit(cache=True)
def source_support(g, start_x, start_y):
    """Where the generator ``g`` (a parameter row) puts the source of a scene that starts at
    ``(start_x, start_y)``, as ``(margin, excluded_radius, clearance)``: at least ``margin`` from
    the walls, the ground and the ceiling, ``excluded_radius`` from the start and ``clearance``
    from every obstacle's surface, uniformly over that region (:func:`sample_scene`).

    The source is the first of its proposals at least ``min_source_distance`` from the start, or
    the farthest when none is, so it lies inside that disc with the chance ``p^16``, ``p`` the
    share of the source's box within the disc. Where that chance exceeds
    :data:`FALLBACK_CHANCE` (a disc that covers much of a small arena) the disc is not excluded:
    ``excluded_radius`` is 0, and the prior is uniform over the margins' box, though the
    fallback's sources crowd the disc's edge. ``p`` is the midpoint rule's over 128 columns of the box (the
    disc's chord length in each), within a few thousandths.
    """
    x_low, x_high = g[_G_X_MIN] + WALL_MARGIN, g[_G_X_MAX] - WALL_MARGIN
    y_low, y_high = WALL_MARGIN, g[_G_CEILING] - WALL_MARGIN
    radius = g[_G_SOURCE_DISTANCE]
    columns = 128
    width = (x_high - x_low) / columns
    inside = 0.0
    for c in range(columns):
        dx = x_low + (c + 0.5) * width - start_x
        if abs(dx) < radius:
            half = math.sqrt(radius * radius - dx * dx)
            inside += max(min(start_y + half, y_high) - max(start_y - half, y_low), 0.0)
    share = inside * width / ((x_high - x_low) * (y_high - y_low))
    excluded = radius if share ** _SOURCE_PROPOSALS <= FALLBACK_CHANCE else 0.0
    return WALL_MARGIN, excluded, g[_G_CLEARANCE]


@njit(cache=True)
def sample_scene(pool, cursor, g, start, source, obstacles):
    """Draw one scene from the uniforms ``pool`` from ``cursor[0]`` on (advanced past those used).

    ``g`` is a generator's parameter row (:meth:`ScenarioGenerator.parameters`); the results go
    into ``start`` ``[6]``, ``source`` ``[4]`` (x, y, strength, background) and ``obstacles``
    ``[K, 4]`` (zero rows past the count). Returns the obstacle count.

    The start is at rest, ``start_height_range`` up, at least 1 m from the walls; the source is
    the first of 16 proposals at least ``min_source_distance`` away (else the farthest); the
    obstacle count is uniform in ``min_obstacles .. max_obstacles``. Obstacle proposals
    alternate between the neighbourhood of the straight line from start to source (where they
    are in the way) and anywhere; a proposal is kept when it keeps ``clearance`` from the start,
    the source, the walls, the ground and the ceiling, and ``min_gap`` from the obstacles kept,
    until the count is reached. A scene that cannot reach its count within its proposals is
    drawn again (a new start, source and count), at most four times in all; the fourth draw
    keeps the obstacles it placed. Where the count is crowded for the gap that stays short now
    and then: with the default 1.5 m gap, 8 obstacles come out in 1653 of 20000 scenes against
    the uniform draw's 2222; the tiers (0-4 at 1.5 m, 5-8 at 1.2 m) reach their counts.
    """
    k_slots = obstacles.shape[0]
    count = 0
    for attempt in range(_SCENE_ATTEMPTS):
        for i in range(6):
            start[i] = 0.0
        start[0] = g[_G_X_MIN] + WALL_MARGIN + (g[_G_X_MAX] - g[_G_X_MIN] - 2.0 * WALL_MARGIN) * _next(pool, cursor)
        start[1] = g[_G_H_LOW] + (g[_G_H_HIGH] - g[_G_H_LOW]) * _next(pool, cursor)
        found, farthest = False, -1.0
        sx = sy = 0.0
        for j in range(_SOURCE_PROPOSALS):  # all drawn, the first far enough kept (else the farthest)
            px = g[_G_X_MIN] + WALL_MARGIN + (g[_G_X_MAX] - g[_G_X_MIN] - 2.0 * WALL_MARGIN) * _next(pool, cursor)
            py = WALL_MARGIN + (g[_G_CEILING] - 2.0 * WALL_MARGIN) * _next(pool, cursor)
            if found:
                continue
            distance = math.hypot(px - start[0], py - start[1])
            if distance >= g[_G_SOURCE_DISTANCE]:
                sx, sy, found = px, py, True
            elif distance > farthest:
                sx, sy, farthest = px, py, distance
        source[0], source[1] = sx, sy
        low, high = int(g[_G_MIN_OBSTACLES]), int(g[_G_MAX_OBSTACLES])
        count = min(low + int((high - low + 1) * _next(pool, cursor)), high)
        for j in range(k_slots):
            obstacles[j, 0] = obstacles[j, 1] = obstacles[j, 2] = obstacles[j, 3] = 0.0
        ax, ay = sx - start[0], sy - start[1]
        length = max(math.hypot(ax, ay), 1e-9)
        nx_, ny_ = -ay / length, ax / length
        kept = 0
        for j in range(_OBSTACLE_PROPOSALS):
            if kept >= count:
                break
            u_t, u_s, u_r, u_mu = _next(pool, cursor), _next(pool, cursor), _next(pool, cursor), _next(pool, cursor)
            r = g[_G_R_LOW] + (g[_G_R_HIGH] - g[_G_R_LOW]) * u_r
            reach = r + g[_G_CLEARANCE]
            if j % 2 == 0:  # near the line of sight from the start to the source
                t = 0.25 + 0.5 * u_t
                offset = -1.0 + 2.0 * u_s
                cx = start[0] + t * ax + offset * nx_
                cy = start[1] + t * ay + offset * ny_
            else:
                cx = g[_G_X_MIN] + reach + (g[_G_X_MAX] - g[_G_X_MIN] - 2.0 * reach) * u_t
                cy = reach + (g[_G_CEILING] - 2.0 * reach) * u_s
            if cx < g[_G_X_MIN] + reach or cx > g[_G_X_MAX] - reach or cy < reach or cy > g[_G_CEILING] - reach:
                continue
            if math.hypot(cx - start[0], cy - start[1]) < reach or math.hypot(cx - sx, cy - sy) < reach:
                continue
            clear = True
            for q in range(kept):
                if math.hypot(cx - obstacles[q, 0], cy - obstacles[q, 1]) - r - obstacles[q, 2] < g[_G_GAP]:
                    clear = False
                    break
            if clear:
                obstacles[kept, 0], obstacles[kept, 1], obstacles[kept, 2] = cx, cy, r
                obstacles[kept, 3] = g[_G_MU_LOW] + (g[_G_MU_HIGH] - g[_G_MU_LOW]) * u_mu
                kept += 1
        source[2] = math.exp(math.log(g[_G_K_LOW]) + (math.log(g[_G_K_HIGH]) - math.log(g[_G_K_LOW])) * _next(pool, cursor))
        source[3] = g[_G_B_LOW] + (g[_G_B_HIGH] - g[_G_B_LOW]) * _next(pool, cursor)
        if kept >= count:
            return kept
        count = kept
    return count


@njit(cache=True)
def _sample_batch(pools, g, starts, sources, obstacles, counts):
    cursor = np.zeros(1, dtype=np.int64)
    for i in range(pools.shape[0]):
        cursor[0] = 0
        counts[i] = sample_scene(pools[i], cursor, g, starts[i], sources[i], obstacles[i])


@dataclass(frozen=True)
class ScenarioGenerator:
    """Seeded random scenarios: the family behind ``DroneRad-v7``'s default resets.

    The drone starts at rest, airborne, low in the arena; the source lies at least
    ``min_source_distance`` away; the obstacle count is drawn uniform in ``min_obstacles ..
    max_obstacles``, and the scenes reach it but where a count is crowded for ``min_gap``
    (see :func:`sample_scene` for the placement and the figures).
    Obstacles keep ``clearance`` from the start, the source, the walls, the ground and the
    ceiling and ``min_gap`` from each other, so that a way around each of them always exists.

    Args:
        arena: the flight area.
        min_obstacles, max_obstacles: the range of the obstacle count.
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
    min_obstacles: int = 0
    max_obstacles: int = 4
    radius_range: tuple[float, float] = (0.4, 1.0)
    mu_range: tuple[float, float] = (0.0, 0.0)
    strength_range: tuple[float, float] = (5.0e3, 5.0e4)
    background_range: tuple[float, float] = (20.0, 80.0)
    start_height_range: tuple[float, float] = (1.0, 3.0)
    min_source_distance: float = 4.0
    clearance: float = 1.0
    min_gap: float = 1.5

    def __post_init__(self) -> None:
        if not isinstance(self.arena, Arena):
            raise ValueError(f"ScenarioGenerator.arena must be an Arena, got {type(self.arena).__name__}")
        for name in ("min_obstacles", "max_obstacles"):
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"ScenarioGenerator.{name} must be a non-negative integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.max_obstacles > MAX_OBSTACLES:
            raise ValueError(f"ScenarioGenerator.max_obstacles must be at most {MAX_OBSTACLES}, got {self.max_obstacles}")
        if self.min_obstacles > self.max_obstacles:
            raise ValueError(f"ScenarioGenerator.min_obstacles ({self.min_obstacles}) must not exceed max_obstacles ({self.max_obstacles})")
        for name in ("radius_range", "mu_range", "strength_range", "background_range", "start_height_range"):
            low, high = number_pair(getattr(self, name), f"ScenarioGenerator.{name}")
            positive = name in ("radius_range", "strength_range")
            if low < 0 or high < low or (positive and low <= 0):
                raise ValueError(
                    f"ScenarioGenerator.{name} must be a pair low <= high of {'positive' if positive else 'non-negative'} numbers, got {(low, high)}"
                )
            object.__setattr__(self, name, (low, high))
        for name in ("min_source_distance", "clearance", "min_gap"):
            object.__setattr__(self, name, finite_number(getattr(self, name), f"ScenarioGenerator.{name}", low=0.0))
        if self.start_height_range[1] >= self.arena.ceiling or self.start_height_range[0] <= 0:
            raise ValueError(
                f"ScenarioGenerator.start_height_range {self.start_height_range} must lie between the ground and the ceiling "
                f"{self.arena.ceiling} (drawn scenes start between those heights: the ceiling must be above "
                f"{self.start_height_range[1]} m)"
            )
        if self.arena.width <= 2.0 or self.arena.ceiling <= 2.0:
            raise ValueError(f"the arena {self.arena} is too small for random scenarios (it must be more than 2 m wide and high)")

    def parameters(self) -> np.ndarray:
        """The generator as the parameter row :func:`sample_scene` reads."""
        a = self.arena
        return np.array([
            a.x_min, a.x_max, a.ceiling, self.min_obstacles, self.max_obstacles, *self.radius_range, *self.mu_range,
            *self.strength_range, *self.background_range, *self.start_height_range, self.min_source_distance,
            self.clearance, self.min_gap,
        ], dtype=np.float64)

    def sample(self, rng: np.random.Generator, name: str = "random") -> Scenario:
        """Draw one scenario; every random number comes from ``rng``."""
        return self.sample_batch(rng.random((1, MAX_UNIFORMS_PER_SCENE)), name=name).scenario(0)

    def sample_batch(self, uniforms: np.ndarray, slots: int | None = None, name: str = "random") -> ScenarioBatch:
        """``M`` scenarios from rows of uniforms ``[M, U]`` (``U >= MAX_UNIFORMS_PER_SCENE``), as arrays with ``slots`` obstacle rows."""
        slots = self.max_obstacles if slots is None else slots
        if slots < self.max_obstacles:
            raise ValueError(f"slots ({slots}) must be at least max_obstacles ({self.max_obstacles})")
        u = np.ascontiguousarray(uniforms, dtype=np.float64)
        if u.ndim != 2 or u.shape[1] < MAX_UNIFORMS_PER_SCENE:
            raise ValueError(f"uniforms must have shape [M, >= {MAX_UNIFORMS_PER_SCENE}], got {u.shape}")
        m = u.shape[0]
        start, source = np.zeros((m, 6)), np.zeros((m, 4))
        obstacles, counts = np.zeros((m, max(slots, 1), 4)), np.zeros(m, dtype=np.int64)
        _sample_batch(u, self.parameters(), start, source, obstacles, counts)
        return ScenarioBatch(
            start=start, source=source[:, :2].copy(), strength=source[:, 2].copy(), background=source[:, 3].copy(),
            obstacles=obstacles[:, :slots].copy(), arena=np.repeat(self.parameters()[None, :3], m, axis=0), names=(name,) * m,
        )
