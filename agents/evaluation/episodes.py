"""The one episode loop: a chunk of seeded episodes stepped as one batch, as plain data out.

Every evaluation in the project flies through :func:`run_chunk`: the benchmark suite
(``drone-rad compare``), the paper's figures (:func:`agents.evaluation.paper.fly`) and the
benchmark script's expert section. A :class:`Chunk` names a condition's environment keywords,
a policy, a first seed and a count; its episodes are stepped together in one
``DroneRadVectorEnv`` (``gym.make_vec(..., vectorization_mode="vector_entry_point")``), the
policy acting on the whole batch. Episode ``i`` of the chunk is the scene the environment
draws from seed ``first_seed + i``, the same for every policy, whatever the chunk's size.

So :func:`run_chunk` is a plain function of its inputs and its records are data sorted by
seed: the chunks of :func:`plan_chunks`, run anywhere and in any order and merged with
:func:`merge_records`, give exactly the records of one local run, every field but the wall
time. That is what :mod:`agents.evaluation.distributed` does on Ray (``drone-rad compare
--ray``), one task per chunk.

For the experts, which act on each batch row alone, the records do not even depend on how
the seeds are cut into chunks; a learned policy's batched forward pass may round differently
at another batch size, so keep :func:`plan_chunks`'s cut.

With ``told=True`` a chunk is flown a second time with the observation's belief replaced by
the truth (:class:`~agents.evaluation.told.TellTheSource`); each record's ``told_time_s`` is
that flight's time to capture.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import gymnasium as gym
import numpy as np
from numba import njit

import drone_rad_env  # registers DroneRad-v7 (and its ids, which a chunk is flown in)
from agents.evaluation.policies import PolicyFactory, build_policy, resolve_policy
from agents.evaluation.protocol import Condition, Protocol, load_protocol
from agents.evaluation.told import TellTheSource
from drone_rad_env.scenarios import Scenario

__all__ = ["Chunk", "EpisodeRecord", "Trace", "merge_records", "plan_chunks", "run_chunk", "run_chunks", "run_episodes"]

Progress = Callable[[int], object]
"""``progress(k)``: called with the number of episodes that have just ended (in either pass)."""


@dataclass(frozen=True)
class Chunk:
    """A batch of seeded episodes of one condition and one policy: the unit of work.

    Attributes:
        condition: the condition's name, for the records.
        env: the environment keywords (a preset's condition includes ``scenario``).
        policy: a policy spec (:mod:`agents.evaluation.policies`), also the records' row name.
        first_seed: the first episode's seed; episode ``i`` has seed ``first_seed + i``.
        count: the number of episodes, stepped as one batch.
        env_id: the registered environment.
        told: also fly the chunk told the source (``told_time_s``).
        checkpoint: the PPO run folder (None: the shipped checkpoint).
    """

    condition: str
    env: Mapping[str, Any]
    policy: str
    first_seed: int
    count: int
    env_id: str = "DroneRad-v7"
    told: bool = False
    checkpoint: str | None = None

    def __post_init__(self) -> None:
        for name, minimum in (("first_seed", 0), ("count", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
                raise ValueError(f"Chunk.{name} must be an integer >= {minimum}, got {value!r}")
        if not isinstance(self.env, Mapping):
            raise ValueError(f"Chunk.env must be a mapping of environment keywords, got {self.env!r}")
        if self.env_id not in drone_rad_env.ENV_IDS:
            raise ValueError(f"Chunk.env_id must be one of DroneRad's ids {list(drone_rad_env.ENV_IDS)}, got {self.env_id!r}")
        object.__setattr__(self, "env", dict(self.env))

    @property
    def seeds(self) -> range:
        return range(self.first_seed, self.first_seed + self.count)

    def split(self, at: int) -> tuple[Chunk, Chunk]:
        """The chunk as two: its first ``at`` episodes and the rest."""
        if not 0 < at < self.count:
            raise ValueError(f"split a chunk of {self.count} episodes at 1..{self.count - 1}, got {at}")
        first = _replace(self, count=at)
        return first, _replace(self, first_seed=self.first_seed + at, count=self.count - at)


def _replace(chunk: Chunk, **changes) -> Chunk:
    return Chunk(**{**{f.name: getattr(chunk, f.name) for f in fields(chunk)}, **changes})


@dataclass(frozen=True)
class Trace:
    """What an episode looked like, for plots and the paper's figures.

    Attributes:
        scenario: the episode's scene.
        states: the true states ``[T+1, 6]``, from the reset to the last step.
        controls: thrust and moment ``[T, 2]`` [N, N m] flown at each step (the action, clipped).
        dt: the control period [s].
        readings: where each reading was taken ``[R, 2]`` (the mean position over its interval).
        estimates: the source estimate after each reading ``[R, 2]``.
        reliable: whether each of those estimates was flagged reliable ``[R]``.
        frames: rendered ``rgb_array`` frames, one per step and the reset's (empty unless asked for).
    """

    scenario: Scenario
    states: np.ndarray
    controls: np.ndarray
    dt: float
    readings: np.ndarray
    estimates: np.ndarray
    reliable: np.ndarray
    frames: tuple[np.ndarray, ...] = ()

    @property
    def positions(self) -> np.ndarray:
        """The path ``[T+1, 2]``."""
        return self.states[:, :2]

    @property
    def times(self) -> np.ndarray:
        """The start time of each control period ``[T]`` [s]."""
        return np.arange(len(self.controls)) * self.dt


_COMPARED = ("condition", "policy", "seed", "scenario", "obstacles", "success", "cause", "time_s", "path_length_m",
             "control_effort", "final_error_m", "told_time_s")


@dataclass(frozen=True, eq=False)
class EpisodeRecord:
    """One episode's outcome: what the tables are made of.

    Two records are equal when every field but ``wall_time_s`` and ``trace`` is (NaN equal to
    NaN), which is what a sharded run must reproduce.

    Attributes:
        condition, policy, seed: which episode (the scene is the env's draw from ``seed``).
        scenario: the scene's name (``"random"`` or a preset's).
        obstacles: how many obstacles the scene holds.
        success: captured the source.
        cause: ``"capture"``, ``"collision"``, ``"out_of_arena"`` or ``"time_limit"``.
        time_s: the episode's duration [s], the time to capture when ``success``.
        path_length_m: the length of the flown path [m].
        control_effort: sum over steps of ``|action|^2 dt`` [s], the action normalised to [-1, 1].
        final_error_m: the final estimate's distance from the source [m].
        told_time_s: the time to capture of the same scene told the source [s] (NaN if not
            captured or not flown).
        wall_time_s: the batch's wall time from its reset to its last step, over its episodes [s]
            (the search pass only; the policy's construction is not timed).
        trace: the episode's :class:`Trace` when asked for, else None.
    """

    condition: str
    policy: str
    seed: int
    scenario: str
    obstacles: int
    success: bool
    cause: str
    time_s: float
    path_length_m: float
    control_effort: float
    final_error_m: float
    told_time_s: float
    wall_time_s: float
    trace: Trace | None = field(default=None, repr=False)

    def row(self) -> dict[str, Any]:
        """The record's fields without the trace, as plain Python values (a CSV or JSON row)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "trace"}

    def _key(self) -> tuple:
        return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in (getattr(self, n) for n in _COMPARED))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, EpisodeRecord):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


def plan_chunks(protocol: Protocol, policies: Sequence[str] | None = None, checkpoint: str | None = None) -> list[Chunk]:
    """Every chunk of ``protocol`` for ``policies`` (the protocol's by default; a string is one policy).

    Each condition's seeds are cut into chunks of at most ``protocol.chunk_size`` episodes, of
    near-equal size; each preset of a condition with ``scenarios`` is its own set of chunks.
    """
    policies = list(protocol.policies if policies is None else [policies] if isinstance(policies, str) else policies)
    chunks = []
    for condition in protocol.conditions.values():
        for _, env in condition.groups():
            for policy in policies:
                for first, count in _cut(protocol.first_seed, condition.episodes, protocol.chunk_size):
                    chunks.append(Chunk(condition=condition.name, env=env, policy=policy, first_seed=first, count=count,
                                        env_id=protocol.env_id, told=protocol.told_the_source,
                                        checkpoint=None if checkpoint is None else str(checkpoint)))
    return chunks


def _cut(first: int, episodes: int, size: int) -> list[tuple[int, int]]:
    parts = -(-episodes // size)
    counts = [episodes // parts + (1 if i < episodes % parts else 0) for i in range(parts)]
    starts = np.cumsum([0, *counts[:-1]])
    return [(first + int(s), c) for s, c in zip(starts, counts)]


def run_chunk(
    chunk: Chunk,
    factory: PolicyFactory | None = None,
    *,
    trace: bool | Collection[int] = False,
    frames: bool = False,
    progress: Progress | None = None,
) -> list[EpisodeRecord]:
    """Fly every episode of ``chunk`` (and, with ``chunk.told``, again told the source).

    Args:
        chunk: what to fly.
        factory: builds the policy from the env; None resolves ``chunk.policy``
            (:func:`~agents.evaluation.policies.resolve_policy`).
        trace: keep each episode's :class:`Trace` (True), or only those of these seeds.
        frames: render every step (``rgb_array``) into the traces: for a GIF of a small chunk.
        progress: called with the number of episodes that have just ended.

    Returns:
        One :class:`EpisodeRecord` per seed, in seed order.

    Raises:
        ValueError: an unknown or unimportable policy, or a policy or env that refuses its input.
    """
    factory = resolve_policy(chunk.policy, chunk.checkpoint) if factory is None else factory
    keep = set(chunk.seeds) if trace is True else set(trace or ()) | (set(chunk.seeds) if frames else set())
    flight = _fly(chunk, factory, told=False, keep=keep, frames=frames, progress=progress)
    told = _fly(chunk, factory, told=True, keep=set(), frames=False, progress=progress) if chunk.told else None
    records = []
    for i, seed in enumerate(chunk.seeds):
        told_time = math.nan
        if told is not None and told["cause"][i] == "capture":
            told_time = told["time"][i]
        records.append(EpisodeRecord(
            condition=chunk.condition, policy=chunk.policy, seed=seed, scenario=flight["scenarios"][i].name,
            obstacles=len(flight["scenarios"][i].obstacles), success=flight["cause"][i] == "capture",
            cause=flight["cause"][i], time_s=flight["time"][i], path_length_m=float(flight["length"][i]),
            control_effort=float(flight["effort"][i]), final_error_m=float(flight["error"][i]), told_time_s=told_time,
            wall_time_s=flight["wall"] / chunk.count, trace=flight["traces"].get(i),
        ))
    return records


def run_chunks(
    chunks: Iterable[Chunk],
    factories: Mapping[str, PolicyFactory] | None = None,
    *,
    trace: bool | Collection[int] = False,
    progress: Progress | None = None,
) -> list[EpisodeRecord]:
    """:func:`run_chunk` over ``chunks``, here and one after the other, merged (:func:`merge_records`).

    ``factories`` maps policy specs to factories already resolved (resolving once saves
    re-importing; those missing are resolved from the chunk).
    """
    factories = factories or {}
    return merge_records([run_chunk(chunk, factories.get(chunk.policy), trace=trace, progress=progress) for chunk in chunks])


def merge_records(parts: Iterable[Sequence[EpisodeRecord]]) -> list[EpisodeRecord]:
    """The records of several chunks as one list in a canonical order (condition, policy,
    scenario, seed), whatever the order the chunks ran or finished in.

    Raises:
        ValueError: an episode appears twice (a chunk merged twice, or overlapping chunks).
    """
    records = sorted((r for part in parts for r in part), key=lambda r: (r.condition, r.policy, r.scenario, r.seed))
    for a, b in zip(records, records[1:]):
        if (a.condition, a.policy, a.scenario, a.seed) == (b.condition, b.policy, b.scenario, b.seed):
            raise ValueError(f"episode {a.condition}/{a.policy}/{a.scenario}/seed {a.seed} appears twice")
    return records


def run_episodes(
    condition: Condition | str,
    policy: str,
    *,
    episodes: int | None = None,
    first_seed: int = 1_000_000,
    factory: PolicyFactory | None = None,
    env_id: str = "DroneRad-v7",
    chunk_size: int = 64,
    told: bool = False,
    checkpoint: str | None = None,
    trace: bool | Collection[int] = False,
    progress: Progress | None = None,
) -> list[EpisodeRecord]:
    """Every episode of one condition for one policy, here: the chunks of a one-condition protocol.

    Args:
        condition: a :class:`~agents.evaluation.protocol.Condition` or the name of one of the
            shipped protocol's.
        policy: the policy spec (and the records' row name).
        episodes: the condition's episode count instead of its own (presets keep theirs).
        first_seed, env_id, chunk_size, told: as a protocol's.
        factory: builds the policy (default: resolved from ``policy``).
        checkpoint, trace, progress: as :func:`run_chunk`'s.

    Example:
        >>> from agents.evaluation import run_episodes
        >>> records = run_episodes("paper", "PD")
        >>> [(r.scenario, r.cause) for r in records]
        [('paper_obstacle', 'capture'), ('paper_open', 'capture')]
    """
    if isinstance(condition, str):
        condition = load_protocol().select([condition]).conditions[condition]  # an unknown name is a ValueError
    protocol = Protocol(env_id=env_id, first_seed=first_seed, chunk_size=chunk_size, policies=(policy,),
                        reference=policy, told_the_source=told, bootstrap_resamples=1, bootstrap_seed=0,
                        conditions={condition.name: condition}).select(episodes=episodes)
    chunks = plan_chunks(protocol, checkpoint=checkpoint)
    return run_chunks(chunks, None if factory is None else {policy: factory}, trace=trace, progress=progress)


def _fly(chunk: Chunk, factory: PolicyFactory, *, told: bool, keep: set[int], frames: bool,
         progress: Progress | None) -> dict[str, Any]:
    """One pass over the chunk's episodes: per episode its cause, time, path, effort, final
    error, and the traces of the episodes in ``keep`` (by seed)."""
    n = chunk.count
    env = gym.make_vec(chunk.env_id, num_envs=n, vectorization_mode="vector_entry_point",
                       render_mode="rgb_array" if frames else None, **chunk.env)
    try:
        if told:
            env = TellTheSource(env)
        base = env.unwrapped
        policy = build_policy(factory, env, chunk.policy)
        start = time.perf_counter()
        obs, info = env.reset(seed=chunk.first_seed)
        scenarios, source = base.scenarios, base.true_source()
        dt, per_reading = base.config.control_period, base.config.steps_per_measurement
        kept = [i for i, seed in enumerate(chunk.seeds) if seed in keep]
        recorder = _Recorder(base, kept, info, env.render() if frames else None) if kept else None
        active = np.ones(n, dtype=bool)
        steps = np.zeros(n, dtype=np.int64)
        length, effort = np.zeros(n), np.zeros(n)
        cause = np.full(n, "", dtype=object)
        estimate = np.asarray(info["estimate"], dtype=np.float64).copy()
        episode_start = np.ones(n, dtype=bool)  # the observations are episodes' first
        restarting = np.zeros(n, dtype=bool)  # rows that ended: the next step returns a new episode's first observation
        state = None
        position = base.state[:, :2]
        while active.any():
            try:
                returned = policy.predict(obs, state=state, episode_start=episode_start, deterministic=True)
            except ValueError as e:  # (which policy, where: a suite runs many)
                raise ValueError(f"policy {chunk.policy!r} refused to act in condition {chunk.condition!r} (seeds "
                                 f"{chunk.first_seed}-{chunk.first_seed + chunk.count - 1}): {e}") from e
            if not (isinstance(returned, tuple) and len(returned) == 2):
                raise ValueError(f"policy {chunk.policy!r}'s predict() returned {type(returned).__name__} "
                                 f"{getattr(returned, 'shape', '')}; it must return (actions, state), as SB3's predict does")
            action, state = returned
            action = np.clip(_actions(action, n, chunk.policy), -1.0, 1.0)
            obs, _, terminated, truncated, info = env.step(action)
            previous, position = position, base.state[:, :2]
            ended = terminated | truncated
            _tally(active, position, previous, action, dt, steps, length, effort)
            done = active & ended
            cause[done] = info["cause"][done]
            estimate[done] = info["estimate"][done]
            if recorder is not None:
                recorder.step(active, action, info, per_reading, env.render() if frames else None)
            active &= ~done
            episode_start, restarting = restarting, ended
            if progress is not None and done.any():
                progress(int(done.sum()))
        wall = time.perf_counter() - start
    finally:
        env.close()
    error = np.linalg.norm(estimate - source, axis=1)
    traces = {} if recorder is None else recorder.traces(scenarios, steps, dt)
    return {"scenarios": scenarios, "cause": [str(c) for c in cause], "time": [round(float(s) * dt, 6) for s in steps],
            "length": length, "effort": effort, "error": error, "wall": wall, "traces": traces}


@njit(cache=True)
def _tally(active, position, previous, action, dt, steps, length, effort):
    """Add one step to the episodes still running: its count, its path ``|p - p_prev|`` and its
    effort ``|a|^2 dt`` (compiled: as masked array operations the bookkeeping cost a one-episode
    batch as much as the environment's step)."""
    for i in range(active.shape[0]):
        if active[i]:
            steps[i] += 1
            dx, dy = position[i, 0] - previous[i, 0], position[i, 1] - previous[i, 1]
            length[i] += math.sqrt(dx * dx + dy * dy)
            effort[i] += (action[i, 0] * action[i, 0] + action[i, 1] * action[i, 1]) * dt


def _actions(action, n: int, spec: str) -> np.ndarray:
    """The policy's actions as float64 ``[n, 2]``, or a ``ValueError`` naming the policy and what it returned."""
    array = np.asarray(action)
    if array.dtype.kind not in "fiu":
        raise ValueError(f"policy {spec!r} returned actions of dtype {array.dtype}; they must be real numbers [n, 2]")
    if array.shape != (n, 2):
        raise ValueError(f"policy {spec!r} returned actions of shape {array.shape} for {n} observations; "
                         f"predict() must return one action per observation row, shape [n, 2] = ({n}, 2)")
    array = array.astype(np.float64)
    if not np.isfinite(array).all():
        row = int(np.flatnonzero(~np.isfinite(array).all(axis=1))[0])
        raise ValueError(f"policy {spec!r} returned a non-finite action {array[row].tolist()} for observation row {row}; "
                         "actions must be finite numbers in [-1, 1]")
    return array


class _Recorder:
    """Collects the traces of some rows of a batch while they fly."""

    def __init__(self, base, rows: list[int], info: dict, frames: tuple | None):
        self.base, self.rows = base, rows
        self.states = {i: [base.state[i]] for i in rows}
        self.controls = {i: [] for i in rows}
        self.readings = {i: [base.state[i, :2]] for i in rows}  # the first reading is taken at the start, at rest
        self.estimates = {i: [np.asarray(info["estimate"][i], dtype=np.float64)] for i in rows}
        self.reliable = {i: [bool(info["estimate_reliable"][i])] for i in rows}
        self.frames = {i: [frames[i]] for i in rows} if frames is not None else None

    def step(self, active: np.ndarray, action: np.ndarray, info: dict, per_reading: int, frames: tuple | None) -> None:
        state = self.base.state
        control = self.base.action_to_control(action)
        for i in self.rows:
            if not active[i]:
                continue
            self.states[i].append(state[i])
            self.controls[i].append(control[i])
            if info["new_reading"][i]:
                self.readings[i].append(np.mean([s[:2] for s in self.states[i][-per_reading:]], axis=0))
                self.estimates[i].append(np.asarray(info["estimate"][i], dtype=np.float64))
                self.reliable[i].append(bool(info["estimate_reliable"][i]))
            if self.frames is not None:
                self.frames[i].append(frames[i])

    def traces(self, scenarios: list[Scenario], steps: np.ndarray, dt: float) -> dict[int, Trace]:
        return {i: Trace(
            scenario=scenarios[i], states=np.array(self.states[i]), controls=np.array(self.controls[i]).reshape(-1, 2),
            dt=dt, readings=np.array(self.readings[i]), estimates=np.array(self.estimates[i]).reshape(-1, 2),
            reliable=np.array(self.reliable[i], dtype=bool), frames=tuple(self.frames[i]) if self.frames else (),
        ) for i in self.rows}
