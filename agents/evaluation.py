"""The seeded benchmark suite: PD, iLQR and PPO on the same scenarios, the same sensor, the same estimator.

A condition is a set of ``DroneRad-v0`` keyword arguments; its episodes are the scenarios of
seeds ``seed, seed + 1, ...``, identical for every policy. Episodes run in one vector env per
condition and policy (each policy acts on the whole batch), and every episode's record holds
what the table reports: success, cause, time to capture, path length, control effort, final
estimation error, and wall time.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import drone_rad_env  # noqa: F401  (registers DroneRad-v0)
from drone_rad_env import ScenarioGenerator

__all__ = ["CONDITIONS", "EpisodeRecord", "Summary", "condition_setup", "format_table", "run_episodes",
           "shared_time_ratio", "summarise", "write_results"]

CONDITIONS: dict[str, dict] = {
    "paper": {"scenario": ["paper_open", "paper_obstacle"], "noise": "none"},
    "open_field": {"scenes": ScenarioGenerator(max_obstacles=0), "noise": "none"},
    "obstacles": {"noise": "none"},
    "counting_noise": {},
    "attenuating": {"attenuation": True},
}
"""The suite's conditions. ``paper``: the paper's two set-ups without noise (one episode each).
``open_field``: random sources, no obstacles, no noise (scenes drawn by a generator without
obstacles, flown in the default env so that its observation keeps its obstacle slots).
``obstacles``: 0-4 obstacles, no
noise. ``counting_noise``: the default ``DroneRad-v0`` (0-4 obstacles, Poisson counts).
``attenuating``: the same with obstacles of mu 0.5-2 /m, which the estimator models (eq. 10)."""


@dataclass(frozen=True)
class EpisodeRecord:
    condition: str
    policy: str
    seed: int
    scenario: str
    success: bool
    cause: str
    time_s: float
    path_length_m: float
    control_effort: float  # sum over steps of |action|^2 dt [s], the action normalised to [-1, 1]
    final_error_m: float  # distance from the final estimate to the source
    wall_time_s: float  # the batch's wall time divided by its episodes


@dataclass(frozen=True)
class Summary:
    condition: str
    policy: str
    episodes: int
    success_rate: float
    median_time_s: float  # over successful episodes (NaN without any)
    path_length_m: float  # median over successful episodes
    control_effort: float  # median over successful episodes
    collision_rate: float
    out_of_arena_rate: float
    timeout_rate: float
    final_error_m: float  # median over all episodes
    wall_time_s: float  # mean per episode


def condition_setup(condition: str, episodes: int, seed: int) -> tuple[dict, list | None, int]:
    """A condition's env keywords, its scenes (a list when they are fixed, else None: the env
    draws them from the seeds) and its number of episodes."""
    kwargs = dict(CONDITIONS[condition]) if condition in CONDITIONS else None
    if kwargs is None:
        raise ValueError(f"unknown condition {condition!r}; the conditions are {list(CONDITIONS)}")
    presets = kwargs.pop("scenario", None)
    if isinstance(presets, list):
        return kwargs, presets, len(presets)
    generator = kwargs.pop("scenes", None)
    if generator is not None:  # episode i is the generator's draw from seed + i
        return kwargs, [generator.sample(np.random.default_rng(seed + i)) for i in range(episodes)], episodes
    return kwargs, None, episodes


def run_episodes(
    condition: str,
    policy_name: str,
    make_policy: Callable[[gym.vector.VectorEnv], object],
    episodes: int,
    seed: int,
    *,
    trajectories: bool = False,
    batch_size: int = 64,
) -> tuple[list[EpisodeRecord], list[np.ndarray]]:
    """Run one episode per seed of ``condition`` with the policy ``make_policy(env)``.

    Returns:
        The episode records, and with ``trajectories`` each episode's positions ``[T, 2]``.
    """
    kwargs, presets, count = condition_setup(condition, episodes, seed)
    records, paths = [], []
    for first in range(0, count, batch_size):
        n = min(batch_size, count - first)
        env = gym.make_vec("DroneRad-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
        policy = make_policy(env)
        options = None if presets is None else {"scenario": presets[first : first + n]}
        obs, info = env.reset(seed=seed + first, options=options)
        sim = env.unwrapped
        names = [s.name for s in sim.scenarios]
        sources = np.array([s.source for s in sim.scenarios])
        dt = sim.config.control_period
        active = np.ones(n, dtype=bool)
        steps = np.zeros(n, dtype=np.int64)
        length, effort = np.zeros(n), np.zeros(n)
        final_cause = np.array([""] * n, dtype=object)
        final_estimate = info["estimate"].copy()
        history = [sim.state[:, :2].copy()]
        episode_start = np.ones(n, dtype=bool)
        start = time.perf_counter()
        while active.any():
            action, _ = policy.predict(obs, episode_start=episode_start, deterministic=True)
            previous = sim.state[:, :2].copy()
            obs, _, terminated, truncated, info = env.step(action)
            episode_start = np.zeros(n, dtype=bool)
            position = sim.state[:, :2]
            moving = active.copy()
            steps[moving] += 1
            length[moving] += np.linalg.norm(position[moving] - previous[moving], axis=1)
            effort[moving] += np.sum(np.asarray(action, dtype=np.float64)[moving] ** 2, axis=1) * dt
            done = moving & (terminated | truncated)
            final_cause[done] = info["cause"][done]
            final_estimate[done] = info["estimate"][done]
            if trajectories:
                history.append(np.where(moving[:, None], position, history[-1]))
            active &= ~done
        wall = (time.perf_counter() - start) / n
        env.close()
        error = np.linalg.norm(final_estimate - sources, axis=1)
        for i in range(n):
            records.append(EpisodeRecord(
                condition=condition, policy=policy_name, seed=seed + first + i, scenario=names[i],
                success=final_cause[i] == "capture", cause=final_cause[i], time_s=round(steps[i] * dt, 3),
                path_length_m=float(length[i]), control_effort=float(effort[i]), final_error_m=float(error[i]),
                wall_time_s=wall,
            ))
        if trajectories:
            stacked = np.stack(history, axis=1)
            for i in range(n):
                paths.append(stacked[i, : steps[i] + 1])
    return records, paths


def summarise(records: Sequence[EpisodeRecord]) -> list[Summary]:
    """One :class:`Summary` per (condition, policy), in first-seen order."""
    groups: dict[tuple[str, str], list[EpisodeRecord]] = {}
    for r in records:
        groups.setdefault((r.condition, r.policy), []).append(r)
    out = []
    for (condition, policy), group in groups.items():
        success = [r for r in group if r.success]
        median = lambda values: float(np.median(values)) if len(values) else float("nan")  # noqa: E731
        rate = lambda cause: float(np.mean([r.cause == cause for r in group]))  # noqa: E731
        out.append(Summary(
            condition=condition, policy=policy, episodes=len(group), success_rate=float(np.mean([r.success for r in group])),
            median_time_s=median([r.time_s for r in success]), path_length_m=median([r.path_length_m for r in success]),
            control_effort=median([r.control_effort for r in success]), collision_rate=rate("collision"),
            out_of_arena_rate=rate("out_of_arena"), timeout_rate=rate("time_limit"),
            final_error_m=median([r.final_error_m for r in group]), wall_time_s=float(np.mean([r.wall_time_s for r in group])),
        ))
    return out


_COLUMNS = (
    ("policy", "policy", "{}"), ("success", "success_rate", "{:.1%}"), ("time [s]", "median_time_s", "{:.1f}"),
    ("path [m]", "path_length_m", "{:.1f}"), ("effort [s]", "control_effort", "{:.2f}"),
    ("collisions", "collision_rate", "{:.1%}"), ("out of arena", "out_of_arena_rate", "{:.1%}"),
    ("timeouts", "timeout_rate", "{:.1%}"), ("final error [m]", "final_error_m", "{:.2f}"),
    ("wall [ms/episode]", "wall_time_s", "{:.0f}"),
)


def shared_time_ratio(records: Sequence[EpisodeRecord], condition: str, policy: str, reference: str) -> tuple[int, float]:
    """On the episodes of ``condition`` that both policies solve: how many, and the median time
    to capture of ``policy`` over that of ``reference`` (NaN without any)."""
    solved = {(r.policy, r.seed): r.time_s for r in records if r.condition == condition and r.success}
    shared = [(solved[policy, seed], solved[reference, seed]) for (p, seed) in solved if p == policy and (reference, seed) in solved]
    if not shared:
        return 0, float("nan")
    ours, theirs = np.array(shared).T
    return len(shared), float(np.median(ours) / np.median(theirs))


def format_table(summaries: Sequence[Summary], condition: str) -> str:
    """A Markdown table of one condition's summaries."""
    rows = [s for s in summaries if s.condition == condition]
    header = "| " + " | ".join(name for name, _, _ in _COLUMNS) + " |"
    rule = "|" + "|".join("---" for _ in _COLUMNS) + "|"
    lines = [header, rule]
    for s in rows:
        cells = []
        for _, field, fmt in _COLUMNS:
            value = getattr(s, field)
            if field == "wall_time_s":
                value = value * 1e3
            cells.append("-" if isinstance(value, float) and np.isnan(value) else fmt.format(value))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_results(records: Sequence[EpisodeRecord], summaries: Sequence[Summary], folder: Path) -> None:
    """``episodes.csv``, ``summary.csv`` and ``results.json`` in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, rows in (("episodes.csv", records), ("summary.csv", summaries)):
        with open(folder / name, "w", newline="") as f:
            dicts = [asdict(r) for r in rows]
            writer = csv.DictWriter(f, fieldnames=list(dicts[0]) if dicts else [])
            writer.writeheader()
            writer.writerows(dicts)
    with open(folder / "results.json", "w") as f:
        json.dump({"summary": [asdict(s) for s in summaries], "episodes": [asdict(r) for r in records]}, f, indent=1)


def progress_bar(iterable, total: int, description: str, enabled: bool = True):
    """A progress bar over ``iterable`` (tqdm), or the iterable itself when disabled."""
    return tqdm(iterable, total=total, desc=description, disable=not enabled, leave=False)
