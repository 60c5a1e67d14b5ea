"""The task: when a search ends and what it earns.

An episode terminates on *capture* (the drone within ``capture_radius`` of the true source,
slower than ``capture_speed``), on *collision* (the drone's centre inside an obstacle at any
moment of the step, its path over the control period taken as the straight segment between the
step's ends: a drone at 8 m/s covers 0.8 m a step, more than a small obstacle's width, and a
step's path strays from that segment by at most ``a dt^2 / 8``: 1.25 cm at 10 m/s^2, 3.7 cm at
the 3 g of full thrust inverted) or on
leaving the arena (past a wall, through the ceiling or below the ground; a step whose state
overflows the floats, under extreme parameters or a start of extreme speed, leaves it too, the
drone held where the step began, so that no NaN reaches the observation or the reward). Each step earns::

    progress * (d_prev - d) - time - control * |a|^2 / 2  (+ capture on a capture, - crash on a crash)
      + information * (H_prev - H)

with ``d`` the distance to the true source, ``a`` the normalised action and ``H`` the entropy
of the belief's position posterior [nats], floored at :data:`ENTROPY_FLOOR` (it changes only
when a reading arrives). The information term is 0 by default: a potential-based shaping term
(its potential ``-information * H``) that a learner may switch on to be paid for readings that
narrow the posterior, without changing which policy captures fastest. The six terms of every
step are reported by name in ``info["reward_terms"]`` (:data:`REWARD_TERMS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from drone_rad_env.radiation import chord, inside_obstacle
from drone_rad_env.validation import number_fields

__all__ = ["RewardWeights", "CAUSES", "ENTROPY_FLOOR", "MAX_REWARD_WEIGHT", "REWARD_TERMS", "information_term", "outcome",
           "reward_terms"]

CAUSES = ("", "capture", "collision", "out_of_arena")
"""Why an episode terminated, by code: 0 still flying, then capture, collision, out of arena."""
RUNNING, CAPTURE, COLLISION, OUT_OF_ARENA = range(4)

REWARD_TERMS = ("progress", "time", "control", "capture", "crash", "information")
"""The reward's terms, signed as they add up: progress [1/m x m], the time and control costs
(negative), the capture bonus, the crash penalty (negative), the information gained [1/nat x nat]."""

ENTROPY_FLOOR = -5.0
"""[nats] Below this position entropy (a posterior about 3 cm across) a narrower one earns no more information."""

MAX_REWARD_WEIGHT = 1.0e9
"""The largest reward weight: a step's reward then stays below some 1e11 (the progress term's
distance is at most the arena's diagonal, the entropy's change at most a few dozen nats), and its
square, which running reward statistics (SB3's ``VecNormalize``) accumulate, far from overflow.
Weights near the float's limit made the sum of the terms overflow to -inf."""


@dataclass(frozen=True)
class RewardWeights:
    """The reward's weights: ``progress * (d_prev - d) - time - control * |a|^2 / 2``, plus
    ``capture`` on success and minus ``crash`` on a collision or on leaving the arena, and
    ``information`` per nat of position entropy a reading removes (0: off)."""

    progress: float = 1.0
    time: float = 0.01
    control: float = 0.01
    capture: float = 10.0
    crash: float = 10.0
    information: float = 0.0

    def __post_init__(self) -> None:
        number_fields(self, strict=False)
        for name in REWARD_TERMS:  # (the fields' names)
            value = getattr(self, name)
            if value > MAX_REWARD_WEIGHT:
                raise ValueError(f"RewardWeights.{name} must be at most {MAX_REWARD_WEIGHT:g}, got {value!r}")

    def as_array(self) -> np.ndarray:
        """The weights in the order of :data:`REWARD_TERMS`."""
        return np.array([self.progress, self.time, self.control, self.capture, self.crash, self.information])


@njit(cache=True)
def finite_state(state):
    """Whether every entry of a drone ``state`` is finite (a step of extreme parameters can overflow)."""
    for value in state:
        if not math.isfinite(value):
            return False
    return True


@njit(cache=True)
def outcome(x0, y0, state, source, obstacles, arena, capture_radius, capture_speed):
    """``(cause, distance)`` of a step from ``(x0, y0)`` to the drone ``state`` ``[6]``: the
    termination code (:data:`CAUSES`) and the distance to the source at the step's end. The step
    collides if its segment passes through an obstacle (:func:`~drone_rad_env.radiation.chord`,
    the sensor's geometry) or ends inside one; a collision counts before leaving the arena (the
    arena is convex: its end decides), both before a capture."""
    x, y = state[0], state[1]
    distance = math.hypot(x - source[0], y - source[1])
    if inside_obstacle(x, y, obstacles):
        return COLLISION, distance
    for j in range(obstacles.shape[0]):
        if chord(x0, y0, x, y, obstacles[j, 0], obstacles[j, 1], obstacles[j, 2]) > 0.0:
            return COLLISION, distance
    if not (arena[0] <= x <= arena[1] and 0.0 <= y <= arena[2]):  # (written so that a NaN position is outside)
        return OUT_OF_ARENA, distance
    if distance <= capture_radius and math.hypot(state[3], state[4]) <= capture_speed:
        return CAPTURE, distance
    return RUNNING, distance


@njit(cache=True)
def reward_terms(previous_distance, distance, action, cause, weights, out):
    """The step's reward terms (:data:`REWARD_TERMS`) into ``out`` ``[6]``, the information term 0
    (:func:`information_term` adds it once the step's reading is in); returns their sum."""
    out[0] = weights[0] * (previous_distance - distance)
    out[1] = -weights[1]
    out[2] = -weights[2] * 0.5 * (action[0] * action[0] + action[1] * action[1])
    out[3] = weights[3] if cause == CAPTURE else 0.0
    out[4] = -weights[4] if cause == COLLISION or cause == OUT_OF_ARENA else 0.0
    out[5] = 0.0
    return out[0] + out[1] + out[2] + out[3] + out[4]


@njit(cache=True)
def information_term(entropy_before, entropy_after, weights):
    """The information term of a step whose reading took the position entropy from ``entropy_before`` to ``entropy_after``."""
    return weights[5] * (max(entropy_before, ENTROPY_FLOOR) - max(entropy_after, ENTROPY_FLOOR))
