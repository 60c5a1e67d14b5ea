"""``drone-rad compare``: PD, iLQR and PPO on the seeded benchmark suite, with tables, plots and a GIF."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np

from agents.agent import SHIPPED_CHECKPOINT, PPOAgent
from agents.evaluation import (CONDITIONS, condition_setup, format_table, progress_bar, run_episodes, shared_time_ratio,
                               summarise, write_results)
from agents.plots import plot_trajectories, save_gif
from baselines import ILQRExpert, PDExpert
from drone_rad_env import ScenarioGenerator

__all__ = ["compare", "POLICIES"]

POLICIES = ("PD", "iLQR", "PPO")


def _makers(checkpoint: Path):
    return {
        "PD": lambda env: PDExpert(env),
        "iLQR": lambda env: ILQRExpert(env),
        "PPO": lambda env: PPOAgent.load(env, checkpoint),
    }


def compare(
    episodes: int = 100,
    seed: int = 1_000_000,
    conditions: Sequence[str] = tuple(CONDITIONS),
    policies: Sequence[str] = POLICIES,
    checkpoint: str | Path | None = None,
    output: Path = Path("results"),
    gif: bool = True,
    progress: bool = True,
) -> list:
    """Run the suite and write ``summary.md``, CSV/JSON, a trajectory plot per condition and a GIF.

    Returns:
        The summaries (one per condition and policy).
    """
    checkpoint = SHIPPED_CHECKPOINT if checkpoint is None else Path(checkpoint)
    unknown = [p for p in policies if p not in POLICIES]
    if unknown:
        raise ValueError(f"unknown policies {unknown}; the policies are {list(POLICIES)}")
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    output.mkdir(parents=True, exist_ok=True)
    makers = _makers(checkpoint)
    records, paths = [], {}
    jobs = [(c, p) for c in conditions for p in policies]
    start = time.perf_counter()
    for condition, policy in _bar(jobs, progress):
        recs, trajs = run_episodes(condition, policy, makers[policy], episodes, seed, trajectories=True)
        records.extend(recs)
        paths[condition, policy] = trajs
    summaries = summarise(records)
    write_results(records, summaries, output)
    lines = [f"# DroneRad benchmark: {episodes} episodes per random condition, seeds from {seed}", ""]
    for condition in conditions:
        table = format_table(summaries, condition)
        if "PPO" in policies and "iLQR" in policies:
            shared, ratio = shared_time_ratio(records, condition, "PPO", "iLQR")
            table += f"\n\nPPO's median time to capture on the {shared} episodes both solve: {ratio:.2f}x the iLQR expert's."
        lines += [f"## {condition}", "", table, ""]
        print(f"\n{condition} ({_describe(condition)})\n{table}")
        _plot_condition(output, condition, policies, paths, records)
    (output / "summary.md").write_text("\n".join(lines))
    if gif and "PPO" in policies:
        _gif(output / "ppo_flight.gif", checkpoint, records, seed)
    print(f"\n{len(records)} episodes in {time.perf_counter() - start:.0f} s; results in {output}/")
    return summaries


def _bar(jobs, show: bool):
    bar = progress_bar(jobs, total=len(jobs), description="condition x policy", enabled=show)
    for job in bar:
        if hasattr(bar, "set_postfix_str"):
            bar.set_postfix_str(f"{job[0]}: {job[1]}")
        yield job


def _describe(condition: str) -> str:
    described = [f"obstacles=0..{v.max_obstacles}" if isinstance(v, ScenarioGenerator) else f"{k}={v}"
                 for k, v in CONDITIONS[condition].items()]
    return ", ".join(described) or "DroneRad-v0 defaults"


def _plot_condition(output: Path, condition: str, policies, paths, records, panels: int = 4) -> None:
    first = [r for r in records if r.condition == condition and r.policy == policies[0]]
    count = min(panels, len(first))
    kwargs, scenes, _ = condition_setup(condition, count, first[0].seed)
    env = gym.make("DroneRad-v0", **kwargs).unwrapped
    items = []
    for i in range(count):
        options = {"scenario": scenes[i]} if scenes is not None else None
        env.reset(seed=first[i].seed, options=options)
        outcome = ", ".join(
            f"{p} {next(r for r in records if r.condition == condition and r.policy == p and r.seed == first[i].seed).cause or 'time'}"
            for p in policies
        )
        items.append((env.scenario, {p: paths[condition, p][i] for p in policies}, f"seed {first[i].seed}: {outcome}"))
    plot_trajectories(output / f"trajectories_{condition}.png", items, f"{condition}: trajectories")


def _gif(path: Path, checkpoint: Path, records, seed: int) -> None:
    """A PPO flight in a scene with obstacles that it solves."""
    candidates = [r for r in records if r.policy == "PPO" and r.condition == "counting_noise" and r.success] or \
                 [r for r in records if r.policy == "PPO" and r.success]
    if not candidates:
        return
    env = gym.make("DroneRad-v0", render_mode="rgb_array")
    agent = PPOAgent.load(env, checkpoint)
    best = None
    for r in candidates[:20]:
        env.reset(seed=r.seed)
        count = len(env.unwrapped.scenario.obstacles)
        if best is None or count > best[1]:
            best = (r, count)
    obs, _ = env.reset(seed=best[0].seed)
    frames = [env.render()]
    while True:
        action, _ = agent.predict(obs)
        obs, _, terminated, truncated, _ = env.step(action)
        frames.append(env.render())
        if terminated or truncated:
            break
    frames += [frames[-1]] * 10  # linger on the capture
    save_gif(path, frames[::1], fps=env.metadata["render_fps"])
    env.close()
