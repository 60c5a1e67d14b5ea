"""The observation vector: its features, their scales and bounds, and decoding back to SI units.

One flat ``float32`` vector of normalised features, the same for the scalar and the vector
environment. :data:`LENGTH_SCALE`, :data:`SPEED_SCALE` and :data:`RATE_SCALE` turn metres,
m/s and rad/s into numbers of order one; every feature is clipped to its bounds. The experts
read the same vector through :meth:`ObservationLayout.decode`, so that they see exactly what
a learning agent sees.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
from gymnasium import spaces

__all__ = ["ObservationLayout", "DecodedObservation", "LENGTH_SCALE", "SPEED_SCALE", "RATE_SCALE", "FINE_RANGE"]

LENGTH_SCALE = 10.0
"""Metres per unit of a position feature."""
SPEED_SCALE = 5.0
"""m/s per unit of a velocity feature."""
RATE_SCALE = 10.0
"""rad/s per unit of the angular-rate feature."""
FINE_RANGE = 1.0
"""Metres covered by the fine (clipped, unscaled) offset to the estimate."""
READING_DECADES = 6.0
"""Readings are observed as ``log10(1 + cps) / 6``: 1 is a million counts per second."""

# name, low, high, description (the table in the env's docstring and the README)
_DRONE_FEATURES = (
    ("wall_left", -1.0, 5.0, "distance to the left wall x - x_min, / 10 m"),
    ("wall_right", -1.0, 5.0, "distance to the right wall x_max - x, / 10 m"),
    ("ground", -1.0, 5.0, "altitude y, / 10 m"),
    ("ceiling", -1.0, 5.0, "distance to the ceiling, / 10 m"),
    ("sin_theta", -1.0, 1.0, "sine of the roll angle"),
    ("cos_theta", -1.0, 1.0, "cosine of the roll angle"),
    ("x_velocity", -5.0, 5.0, "horizontal velocity, / 5 m/s"),
    ("y_velocity", -5.0, 5.0, "vertical velocity, / 5 m/s"),
    ("angular_rate", -5.0, 5.0, "roll rate, / 10 rad/s"),
    ("reading", 0.0, 2.0, "latest reading, log10(1 + cps) / 6"),
    ("background", 0.0, 2.0, "known background, log10(1 + cps) / 6"),
    ("estimate_dx", -3.0, 3.0, "estimated source x minus drone x, / 10 m"),
    ("estimate_dy", -3.0, 3.0, "estimated source y minus drone y, / 10 m"),
    ("estimate_fine_dx", -1.0, 1.0, "the same offset in metres, clipped to +-1 m"),
    ("estimate_fine_dy", -1.0, 1.0, "the same offset in metres, clipped to +-1 m"),
    ("estimate_reliable", 0.0, 1.0, "1 when the estimator flags its estimate reliable"),
    ("estimate_std", 0.0, 1.0, "position uncertainty of the estimate, / 10 m, clipped to 1"),
)
_OBSTACLE_FEATURES = (
    ("present", 0.0, 1.0, "1 for an obstacle, 0 for an empty slot"),
    ("dx", -3.0, 3.0, "obstacle center x minus drone x, / 10 m"),
    ("dy", -3.0, 3.0, "obstacle center y minus drone y, / 10 m"),
    ("radius", 0.0, 1.0, "radius, / 10 m"),
    ("clearance", -1.0, 3.0, "distance from the drone to the surface, / 10 m"),
    ("mu", 0.0, 10.0, "attenuation coefficient [1/m]"),
)
_TIME_FEATURES = (
    ("time_left", 0.0, 1.0, "fraction of the episode's time limit left"),
    ("measurement_phase", 0.0, 1.0, "fraction of the measurement interval elapsed; 0 just after a reading"),
)


class DecodedObservation(NamedTuple):
    """An observation batch ``[..., D]`` in SI units, relative to the drone."""

    walls: np.ndarray  # [..., 4] distances to left wall, right wall, ground, ceiling [m]
    theta: np.ndarray  # [...] roll angle [rad]
    velocity: np.ndarray  # [..., 2] [m/s]
    angular_rate: np.ndarray  # [...] [rad/s]
    reading: np.ndarray  # [...] [cps]
    background: np.ndarray  # [...] [cps]
    estimate_offset: np.ndarray  # [..., 2] estimated source minus drone position [m]
    estimate_reliable: np.ndarray  # [...] bool
    estimate_std: np.ndarray  # [...] [m]
    obstacles: np.ndarray  # [..., K, 4] center offset x, y [m], radius [m], mu [1/m]
    obstacle_present: np.ndarray  # [..., K] bool
    time_left: np.ndarray  # [...] fraction
    measurement_phase: np.ndarray  # [...] fraction


@dataclass(frozen=True)
class ObservationLayout:
    """Where each feature sits in the observation vector, for ``obstacle_slots`` nearest obstacles.

    Obstacle slots are sorted by clearance, nearest first; empty slots are zeros.
    """

    obstacle_slots: int = 4

    @cached_property
    def features(self) -> tuple[tuple[str, float, float, str], ...]:
        """``(name, low, high, description)`` of every feature, in order."""
        obstacle = tuple(
            (f"obstacle{i}_{name}", low, high, text)
            for i in range(self.obstacle_slots)
            for name, low, high, text in _OBSTACLE_FEATURES
        )
        return _DRONE_FEATURES + obstacle + _TIME_FEATURES

    @property
    def size(self) -> int:
        return len(_DRONE_FEATURES) + len(_OBSTACLE_FEATURES) * self.obstacle_slots + len(_TIME_FEATURES)

    @property
    def low(self) -> np.ndarray:
        return np.array([f[1] for f in self.features], dtype=np.float32)

    @property
    def high(self) -> np.ndarray:
        return np.array([f[2] for f in self.features], dtype=np.float32)

    @cached_property
    def _index(self) -> dict[str, int]:
        return {f[0]: i for i, f in enumerate(self.features)}

    def index(self, name: str) -> int:
        """Position of the feature called ``name``."""
        try:
            return self._index[name]
        except KeyError:
            raise ValueError(f"no observation feature called {name!r}") from None

    @property
    def obstacle_start(self) -> int:
        return len(_DRONE_FEATURES)

    @property
    def obstacle_width(self) -> int:
        return len(_OBSTACLE_FEATURES)

    def space(self) -> spaces.Box:
        return spaces.Box(self.low, self.high, dtype=np.float32)

    def decode(self, observation: np.ndarray) -> DecodedObservation:
        """Physical quantities from observations ``[..., D]`` (the inverse of the env's encoding)."""
        obs = np.asarray(observation, dtype=np.float64)
        if obs.shape[-1] != self.size:
            raise ValueError(f"observations must have {self.size} features, got shape {obs.shape}")
        n_obstacle = len(_OBSTACLE_FEATURES)
        start = self.obstacle_start
        block = obs[..., start : start + n_obstacle * self.obstacle_slots].reshape(obs.shape[:-1] + (self.obstacle_slots, n_obstacle))
        at = self.index
        return DecodedObservation(
            walls=obs[..., at("wall_left") : at("ceiling") + 1] * LENGTH_SCALE,
            theta=np.arctan2(obs[..., at("sin_theta")], obs[..., at("cos_theta")]),
            velocity=obs[..., at("x_velocity") : at("y_velocity") + 1] * SPEED_SCALE,
            angular_rate=obs[..., at("angular_rate")] * RATE_SCALE,
            reading=10.0 ** (obs[..., at("reading")] * READING_DECADES) - 1.0,
            background=10.0 ** (obs[..., at("background")] * READING_DECADES) - 1.0,
            estimate_offset=obs[..., at("estimate_dx") : at("estimate_dy") + 1] * LENGTH_SCALE,
            estimate_reliable=obs[..., at("estimate_reliable")] > 0.5,
            estimate_std=obs[..., at("estimate_std")] * LENGTH_SCALE,
            obstacles=np.concatenate([block[..., 1:4] * LENGTH_SCALE, block[..., 5:6]], axis=-1),
            obstacle_present=block[..., 0] > 0.5,
            time_left=obs[..., at("time_left")],
            measurement_phase=obs[..., at("measurement_phase")],
        )
