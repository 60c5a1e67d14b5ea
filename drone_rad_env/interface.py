"""The documented interface between the environment and the policies that fly in it.

A policy sees the observation. Beside it, three things may be read from the environment, each
documented as what it is:

- :class:`KnownScene` (``env.unwrapped.known_scene()``): what the drone is told before its
  flight, the arena, every obstacle and the background. The experts plan on it and the
  agent's safety filter keeps the drone out of every obstacle with it; the observation's
  obstacle slots are only the learned policy's input.
- :class:`Posterior` (``env.unwrapped.posterior()``): the belief's whole posterior, for
  policies that choose where to measure from it (the information-seeking expert).
- ``env.unwrapped.true_source()``: the truth, for references (the oracle) and evaluation only.

:class:`EnvView` finds these on any form of a DroneRad environment (the scalar env, the vector
env, their wrappers, a stable-baselines3 ``VecEnv``), one row per batch row of the policy's
observations, and :class:`Frame` puts an observation batch and the known scene together in SI
units and world coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import gymnasium as gym
import numpy as np
from numba import njit

from drone_rad_env import belief as _belief
from drone_rad_env.config import POLICY_FIELDS
from drone_rad_env.observation import (D_ANGULAR_RATE, D_BACKGROUND, D_ESTIMATE, D_MODE_MASS, D_OBSTACLES, D_PHASE,
                                       D_RADIUS, D_READING, D_RELIABLE, D_SECOND, D_SECOND_MASS, D_STD, D_THETA, D_TIME_LEFT,
                                       D_VELOCITY, D_WALLS, EPISODE_START, LENGTH_SCALE)

__all__ = ["KnownScene", "Posterior", "Frame", "EnvView", "check_alike"]


def _rows(obj, index):
    return type(obj)(**{f.name: getattr(obj, f.name)[index] for f in fields(obj)})


def _concatenate(parts):
    first = parts[0]
    return type(first)(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(first)})


def _concatenate_scenes(parts):
    """Rows of several scenes; sub-environments with fewer obstacle slots get empty ones."""
    slots = max(p.obstacles.shape[1] for p in parts)
    padded = [
        KnownScene(np.pad(p.obstacles, ((0, 0), (0, slots - p.obstacles.shape[1]), (0, 0))), p.arena, p.background)
        for p in parts
    ]
    return _concatenate(padded)


@dataclass(frozen=True)
class KnownScene:
    """What the drone knows of its scene, one row per sub-environment.

    Attributes:
        obstacles: ``[n, K, 4]`` rows ``(x, y, radius, mu)``; zero rows are empty slots.
        arena: ``[n, 3]`` ``(x_min, x_max, ceiling)`` [m].
        background: ``[n]`` [cps].
    """

    obstacles: np.ndarray
    arena: np.ndarray
    background: np.ndarray

    def __len__(self) -> int:
        return len(self.arena)

    def row(self, index) -> KnownScene:
        return _rows(self, np.atleast_1d(np.asarray(index)))


@dataclass(frozen=True)
class Posterior:
    """The belief's posterior, one row per sub-environment.

    Attributes:
        log_mass: ``[n, NY, NX]`` normalised log posterior mass of each cell (``-inf`` for none); a
            mode sharper than a cell has its whole mass in the cell that holds its centre.
        cell_x: ``[n, NX]`` the cells' centres across [m].
        cell_y: ``[n, NY]`` the cells' centres up [m].
        strength: ``[n, NY, NX]`` each cell's best strength given the readings [cps m^2], within
            the prior's range.
        strength_sd: ``[n, NY, NX]`` its uncertainty (``1 / sqrt(A)`` of the cell's chi-square) [cps m^2].
        estimate: the belief's report (:class:`~drone_rad_env.belief.SourceEstimate`, batched).
    """

    log_mass: np.ndarray
    cell_x: np.ndarray
    cell_y: np.ndarray
    strength: np.ndarray
    strength_sd: np.ndarray
    estimate: _belief.SourceEstimate

    def __len__(self) -> int:
        return len(self.log_mass)

    def row(self, index) -> Posterior:
        index = np.atleast_1d(np.asarray(index))
        return Posterior(self.log_mass[index], self.cell_x[index], self.cell_y[index], self.strength[index],
                         self.strength_sd[index], self.estimate[index])

    @classmethod
    def from_simulation(cls, sim) -> Posterior:
        """The posterior of every sub-environment of a :class:`~drone_rad_env.simulation.BatchSimulation`."""
        ny, nx = sim.log_mass.shape[1:]
        arena = sim.arena
        cell_x = arena[:, 0:1] + (np.arange(nx) + 0.5) * ((arena[:, 1] - arena[:, 0]) / nx)[:, None]
        cell_y = (np.arange(ny) + 0.5) * (arena[:, 2] / ny)[:, None]
        a, b = sim.cells[:, 0], sim.cells[:, 1]
        low, high = np.exp(sim.belief_params[:, _belief.LOG_K_LOW]), np.exp(sim.belief_params[:, _belief.LOG_K_HIGH])
        safe = np.maximum(a, 1e-300)
        strength = np.clip(b / safe, low[:, None, None], high[:, None, None])
        return cls(log_mass=sim.log_mass.copy(), cell_x=cell_x, cell_y=cell_y, strength=strength,
                   strength_sd=1.0 / np.sqrt(safe), estimate=sim.estimate())

    @staticmethod
    def concatenate(parts: list[Posterior]) -> Posterior:
        if not parts:
            raise ValueError("Posterior.concatenate needs at least one posterior (the grid's shape is theirs)")
        first = parts[0]
        return Posterior(*(np.concatenate([getattr(p, name) for p in parts])
                           for name in ("log_mass", "cell_x", "cell_y", "strength", "strength_sd")),
                         estimate=_belief.SourceEstimate(**{f.name: np.concatenate([getattr(p.estimate, f.name) for p in parts])
                                                            for f in fields(first.estimate)}))


@dataclass
class Frame:
    """One batch of observations in SI units and world coordinates, with the known scene.

    The observation gives the drone's distances to the walls and everything else relative to
    the drone; the known scene's arena places it in the world.
    """

    state: np.ndarray  # [n, 6] x, y, theta, xdot, ydot, thetadot
    bounds: np.ndarray  # [n, 4] (x_min, x_max, 0, ceiling)
    estimate: np.ndarray  # [n, 2]
    estimate_reliable: np.ndarray  # [n]
    estimate_std: np.ndarray  # [n]
    credible_radius: np.ndarray  # [n]
    mode_mass: np.ndarray  # [n]
    second_mode: np.ndarray  # [n, 2] (the estimate when there is none)
    second_mode_mass: np.ndarray  # [n]
    reading: np.ndarray  # [n] the latest reading [cps]
    background: np.ndarray  # [n] the known background [cps]
    obstacles: np.ndarray  # [n, K, 4] every obstacle (x, y, radius, mu); rows of empty slots are zero
    obstacle_present: np.ndarray  # [n, K]
    new_reading: np.ndarray  # [n] a reading arrived with this observation
    episode_start: np.ndarray  # [n] the first observation of an episode
    time_left: np.ndarray  # [n] the fraction of the episode's time limit left (a step's own value)

    @classmethod
    def decode(cls, layout, observation: np.ndarray, scene: KnownScene) -> Frame:
        """``observation`` ``[n, D]`` (checked to be the layout's own) with its rows' ``scene``."""
        obs = layout.check(observation)
        n = len(obs)
        if len(scene) != n:
            raise ValueError(f"{n} observations for an environment of {len(scene)} sub-environments")
        if np.shape(scene.arena) != (n, 3):
            raise ValueError(f"the known scene's arena must be [{n}, 3] (x_min, x_max, ceiling), got {np.shape(scene.arena)}")
        d = layout.decode_packed(obs)
        _check_scene(d, scene, layout.observed_obstacles)
        state, bounds, estimate, second_mode = np.empty((n, 6)), np.empty((n, 4)), np.empty((n, 2)), np.empty((n, 2))
        _place(d, scene.arena, state, bounds, estimate, second_mode)
        return cls(
            state=state, bounds=bounds, estimate=estimate, estimate_reliable=d[:, D_RELIABLE] > 0.5,
            estimate_std=d[:, D_STD], credible_radius=d[:, D_RADIUS], mode_mass=d[:, D_MODE_MASS],
            second_mode=second_mode, second_mode_mass=d[:, D_SECOND_MASS], reading=d[:, D_READING],
            background=scene.background.copy(), obstacles=scene.obstacles.copy(),
            obstacle_present=scene.obstacles[..., 2] > 0, new_reading=d[:, D_PHASE] <= 1e-6,
            episode_start=d[:, D_TIME_LEFT] >= EPISODE_START, time_left=d[:, D_TIME_LEFT].copy(),
        )

    def rows(self, index) -> Frame:
        return Frame(**{f.name: getattr(self, f.name)[index] for f in fields(self)})


def _check_scene(decoded: np.ndarray, scene: KnownScene, slots: int) -> None:
    """A ``ValueError`` where an observation row does not show its row's known scene (its
    background, its wall distances against the arena's width, or its obstacle slots against the
    scene's obstacles): an observation of another environment, which a policy built on this one
    would fly into that one's obstacles."""
    background = np.ascontiguousarray(scene.background, dtype=np.float64)
    i = _first_foreign_row(decoded, background, np.ascontiguousarray(scene.arena, dtype=np.float64),
                           np.ascontiguousarray(scene.obstacles, dtype=np.float64), slots)
    if i >= 0:
        walls, width = decoded[:, D_WALLS : D_WALLS + 2], scene.arena[:, 1] - scene.arena[:, 0]
        present = int(decoded[i, D_OBSTACLES + 4 * slots : D_OBSTACLES + 5 * slots].sum())
        raise ValueError(f"observation row {i} is not of this environment's scene: it shows a background of "
                         f"{decoded[i, D_BACKGROUND]:.6g} cps, walls {walls[i].sum():.6g} m apart and {present} obstacle "
                         f"slot(s) filled, the scene has {background[i]:.6g} cps, {width[i]:.6g} m and "
                         f"{int((scene.obstacles[i, :, 2] > 0).sum())} obstacle(s) (the slots must show the nearest of "
                         "them); a policy flies the environment it was built on")


@njit(cache=True)
def _close(a, b):
    """Whether a decoded value ``a`` is the scene's ``b`` (within float32's rounding, with room)."""
    return abs(a - b) <= 1e-3 * (1.0 + abs(b))


@njit(cache=True)
def _first_foreign_row(decoded, background, arena, obstacles, slots):
    """The first row of decoded observations whose background, walls or obstacle slots (where
    they are not clipped) do not match its known scene, -1 if none (:func:`_check_scene`'s test,
    compiled: as array operations it cost an expert's step a third of its time). Every filled
    slot must show one of the scene's obstacles (its position from the drone's, its radius and
    its ``mu``), and as many slots must be filled as the scene has obstacles, up to ``slots``."""
    clipped = 2.99 * LENGTH_SCALE  # (a slot's offsets and radius are clipped at 3 units)
    for i in range(decoded.shape[0]):
        b, width = background[i], arena[i, 1] - arena[i, 0]
        left, right = decoded[i, D_WALLS], decoded[i, D_WALLS + 1]
        inside = left > -0.99 * LENGTH_SCALE and right > -0.99 * LENGTH_SCALE \
            and left < 4.99 * LENGTH_SCALE and right < 4.99 * LENGTH_SCALE  # (not clipped)
        if (abs(decoded[i, D_BACKGROUND] - b) > 1e-4 * (1.0 + b) and b < 1e11) \
                or (inside and abs(left + right - width) > 1e-3 * (1.0 + width)):
            return i
        known = 0
        for j in range(obstacles.shape[1]):
            if obstacles[i, j, 2] > 0.0:
                known += 1
        filled = 0
        x, y = arena[i, 0] + left, decoded[i, D_WALLS + 2]
        for s in range(slots):
            if decoded[i, D_OBSTACLES + 4 * slots + s] < 0.5:
                continue
            filled += 1
            dx, dy = decoded[i, D_OBSTACLES + 4 * s], decoded[i, D_OBSTACLES + 4 * s + 1]
            radius, mu = decoded[i, D_OBSTACLES + 4 * s + 2], decoded[i, D_OBSTACLES + 4 * s + 3]
            where = inside and abs(dx) < clipped and abs(dy) < clipped
            shown = False
            for j in range(obstacles.shape[1]):
                ob = obstacles[i, j]
                if ob[2] > 0.0 and (not where or (_close(x + dx, ob[0]) and _close(y + dy, ob[1]))) \
                        and (radius >= clipped or _close(radius, ob[2])) and (mu >= 9.7e3 or _close(mu, ob[3])):
                    shown = True
                    break
            if not shown:
                return i
        if filled != min(known, slots):
            return i
    return -1


@njit(cache=True)
def _place(decoded, arena, state, bounds, estimate, second_mode):
    """The frame's world-coordinate arrays from decoded rows (:meth:`ObservationLayout.decode_packed`)
    and each row's arena ``(x_min, x_max, ceiling)``: the drone's state, the arena's bounds, the
    estimate and the second mode (the estimate where there is none). Compiled: a handful of
    array operations on a row or two cost an expert's step more than its own arithmetic."""
    for i in range(decoded.shape[0]):
        x, y = arena[i, 0] + decoded[i, D_WALLS], decoded[i, D_WALLS + 2]
        state[i, 0], state[i, 1] = x, y
        state[i, 2], state[i, 3], state[i, 4] = decoded[i, D_THETA], decoded[i, D_VELOCITY], decoded[i, D_VELOCITY + 1]
        state[i, 5] = decoded[i, D_ANGULAR_RATE]
        bounds[i, 0], bounds[i, 1], bounds[i, 2], bounds[i, 3] = arena[i, 0], arena[i, 1], 0.0, arena[i, 2]
        estimate[i, 0], estimate[i, 1] = x + decoded[i, D_ESTIMATE], y + decoded[i, D_ESTIMATE + 1]
        if decoded[i, D_SECOND_MASS] > 0.0:
            second_mode[i, 0], second_mode[i, 1] = x + decoded[i, D_SECOND], y + decoded[i, D_SECOND + 1]
        else:
            second_mode[i, 0], second_mode[i, 1] = estimate[i, 0], estimate[i, 1]


def check_alike(configs, what: str = "sub-environment") -> None:
    """A ``ValueError`` naming the first of ``configs`` (a batch's sub-environments, or a training
    mixture's groups: ``what``) that differs from the first one in a setting a policy flies by
    (:data:`~drone_rad_env.config.POLICY_FIELDS`): a policy built on the batch reads the first
    one's, and would fly the others by it. They may differ in their scenes (tier, strength,
    background, obstacles, arena)."""
    first = configs[0]
    for i, config in enumerate(configs):
        for name in POLICY_FIELDS:
            if getattr(config, name) != getattr(first, name):
                raise ValueError(f"{what} {i}'s {name} is {getattr(config, name)!r}, {what} 0's "
                                 f"{getattr(first, name)!r}: a policy flies one drone, timing, observation slots and belief; "
                                 f"the {what}s of one batch may differ only in their scenes")


class EnvView:
    """The DroneRad environment behind ``env``: its configuration, layout and documented interface.

    ``env`` is a scalar env, a vector env (either possibly wrapped) or a stable-baselines3
    ``VecEnv`` over either; every batch method returns one row per sub-environment, in the order
    of the observations the environment returns.

    Raises:
        ValueError: ``env`` is not a DroneRad environment.
    """

    def __init__(self, env):
        self.env = env
        self._vec = hasattr(env, "env_method") and hasattr(env, "get_attr")  # a stable-baselines3 VecEnv
        try:
            self.config = env.get_attr("config", [0])[0] if self._vec else getattr(env, "unwrapped", env).config
            self.layout = env.get_attr("layout", [0])[0] if self._vec else getattr(env, "unwrapped", env).layout
        except AttributeError:
            hint = ""
            if isinstance(getattr(env, "unwrapped", env), gym.vector.VectorEnv):  # sync/async: each copy apart, no batch scene
                hint = ('; for a batch, gym.make_vec("DroneRad-v7", n, vectorization_mode="vector_entry_point") (the '
                        "DroneRad vector env) or an SB3 VecEnv of DroneRad envs, not gymnasium's sync or async vector env")
            raise ValueError(f"a DroneRad environment is needed, got {env!r}{hint}") from None
        if self._vec:
            check_alike(env.get_attr("config"))

    def _call(self, method: str, concatenate):
        if self._vec:
            return concatenate(self.env.env_method(method))
        return getattr(self.env.unwrapped, method)()

    def known_scene(self) -> KnownScene:
        return self._call("known_scene", _concatenate_scenes)

    def posterior(self) -> Posterior:
        return self._call("posterior", Posterior.concatenate)

    def true_source(self) -> np.ndarray:
        return self._call("true_source", np.concatenate)

    def frame(self, observation: np.ndarray) -> Frame:
        """The observations ``[n, D]`` (or ``[D]``) with the known scene, as a :class:`Frame`."""
        return Frame.decode(self.layout, observation, self.known_scene())
