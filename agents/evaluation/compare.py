"""``drone-rad compare``: the policies on the protocol's seeded suite, with tables, plots and a GIF.

:func:`compare` plans the protocol's chunks (:func:`~agents.evaluation.episodes.plan_chunks`),
flies them here one after the other (or, with ``ray=True``, as Ray tasks on a local Ray or a
cluster: :mod:`~agents.evaluation.distributed`) with a progress bar over finished episodes,
merges the records, and writes into the output folder (the same files either way):

- ``summary.md``: a Markdown table per condition (:func:`~agents.evaluation.tables.format_table`)
  and the paired time ratios of every two policies;
- ``summary.csv``, ``episodes.csv`` and ``results.json`` (with the package, git and library
  versions and the protocol used);
- ``trajectories_<condition>.png`` (the first scenes of each condition, every policy's path),
  ``ranking.png`` (success and search overhead per policy, a panel per tier) and, when PPO
  runs, ``ppo_flight.gif`` (a PPO flight in a scene with obstacles that it solves).

A folder that holds an earlier run's files gets this run's alone: once the episodes have run,
every file is written into a staging folder beside the output, and only once all are there are
the earlier files of those names (:data:`OUTPUT_PATTERNS`) removed and the new ones moved in
(:func:`~agents.files.staged_output`), so that no plot or GIF of another run is left beside the
tables, and a run that fails or is interrupted at any point leaves the earlier one whole. The
output folder is made only then: a run that fails before it writes leaves none behind.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import gymnasium as gym
from gymnasium.error import DependencyNotInstalled
from tqdm import tqdm

from agents.agent import SHIPPED_CHECKPOINT
from agents.evaluation.distributed import check_chunk, check_ray_policies, check_ray_workers, import_ray, run_chunks_on_ray
from agents.evaluation.episodes import Chunk, EpisodeRecord, merge_records, plan_chunks, run_chunk
from agents.evaluation.plots import plot_ranking, plot_trajectories, save_gif
from agents.evaluation.policies import build_policy, check_policy_spec, resolve_policy
from agents.evaluation.protocol import Protocol, load_protocol
from agents.evaluation.tables import (MIN_BOOTSTRAP_PAIRS, PairedRatio, Summary, format_comparisons, format_table,
                                      pairwise_ratios, summarise, write_results)
from agents.files import check_output_folder, staged_output
from drone_rad_env.rendering import require_pygame

__all__ = ["CompareResult", "compare"]

TRAJECTORY_PANELS = 4
"""Scenes per trajectory figure."""
GIF_CONDITIONS = ("default", "obstacles", "attenuating", "cluttered", "shielded", "weak")
"""Where the GIF's scene is looked for, in this order: the first with a PPO capture among obstacles."""


@dataclass(frozen=True)
class CompareResult:
    """What a :func:`compare` run produced.

    Attributes:
        protocol: the protocol as run (conditions, counts, seeds and policies after the overrides).
        policies: the rows, in order.
        records: every episode, merged (:func:`~agents.evaluation.episodes.merge_records`).
        summaries: a :class:`~agents.evaluation.tables.Summary` per condition and policy.
        ratios: the paired time ratios of every two policies per condition.
        output: the folder written.
        seconds: the wall time of the run.
    """

    protocol: Protocol
    policies: tuple[str, ...]
    records: list[EpisodeRecord]
    summaries: list[Summary]
    ratios: list[PairedRatio]
    output: Path
    seconds: float


def compare(
    conditions: Sequence[str] | None = None,
    policies: Sequence[str] | None = None,
    extra_policies: Sequence[str] = (),
    *,
    episodes: int | None = None,
    seed: int | None = None,
    checkpoint: str | Path | None = None,
    output: str | Path = "results",
    gif: bool = True,
    progress: bool = True,
    protocol: Protocol | str | Path | None = None,
    echo: bool = True,
    ray: bool = False,
    ray_address: str | None = None,
    ray_workers: int | None = None,
) -> CompareResult:
    """Run the suite and write its tables, files and figures into ``output``.

    Args:
        conditions: the protocol's conditions to run (default: all of them, in the file's order).
        policies: the rows (default: the protocol's), built-in names or ``module:factory``.
        extra_policies: more rows after those (``--policy module:factory``).
        episodes: episodes per condition, instead of the protocol's (presets keep theirs).
        seed: the first seed, instead of the protocol's.
        checkpoint: the PPO run folder (default: the shipped checkpoint).
        output: the folder for every file.
        gif: write the GIF of a PPO flight when PPO runs.
        progress: show a progress bar over finished episodes.
        protocol: a :class:`~agents.evaluation.protocol.Protocol` or a protocol file (default:
            the shipped ``protocol.yml``).
        echo: print each condition's table.
        ray: fly the chunks as Ray tasks (:func:`~agents.evaluation.distributed.run_chunks_on_ray`),
            built-in policies only; the records are the local run's. The policies' preflight and
            the GIF stay here.
        ray_address: the Ray cluster to connect to (default: ``RAY_ADDRESS``, else a local Ray).
        ray_workers: the local Ray's CPUs (default: every core); on a cluster, the most tasks in flight.

    Raises:
        ValueError: an unknown condition or policy, a policy that cannot be imported, a bad
            protocol file, or bad counts; with ``ray``, a ``module:factory`` policy, environment
            keywords that are not plain data, or Ray not installed; all before any episode runs.
    """
    start = time.perf_counter()
    if not isinstance(protocol, Protocol):
        protocol = load_protocol(protocol)
    protocol = protocol.select(conditions, episodes=episodes, first_seed=seed)
    rows = list(dict.fromkeys([*(protocol.policies if policies is None else policies), *extra_policies]))
    if not rows:
        raise ValueError("give at least one policy")
    for spec in rows:
        check_policy_spec(spec)
    protocol = replace(protocol, policies=tuple(rows))  # what ran, as results.json records it
    if not ray and (ray_address is not None or ray_workers is not None):
        raise ValueError("a Ray address or worker count needs ray=True (--ray)")
    check_ray_workers(ray_workers)  # (before the policies are built and the output made)
    if ray:
        check_ray_policies(rows)  # a module:factory is refused before anything is imported
        import_ray()
    if checkpoint is not None and "PPO" not in rows:
        raise ValueError(f"a checkpoint ({checkpoint}) is the PPO row's, and PPO is not among the policies {rows}")
    checkpoint = None if checkpoint is None else str(checkpoint)
    if gif and "PPO" in rows:  # (the GIF is drawn last: without pygame every episode would run for nothing)
        try:
            require_pygame()
        except DependencyNotInstalled as e:
            raise ValueError(f"the PPO flight's GIF needs pygame: {e}, or leave the GIF out (--no-gif)") from None
    factories = {spec: resolve_policy(spec, checkpoint) for spec in rows}
    _preflight(protocol, factories)
    output = check_output_folder(output)  # (made once every file is written: a failed run leaves no folder)

    chunks = plan_chunks(protocol, rows, checkpoint)
    if ray:
        for chunk in chunks:
            check_chunk(chunk)
    first_seeds = set(range(protocol.first_seed, protocol.first_seed + TRAJECTORY_PANELS))
    flights = sum(chunk.count * (2 if chunk.told else 1) for chunk in chunks)
    with tqdm(total=flights, unit="episode", desc="episodes (search and told)" if protocol.told_the_source else "episodes",
              disable=not progress, leave=False, dynamic_ncols=True) as bar:
        parts = []
        if ray:
            def finished(chunk: Chunk) -> None:
                bar.set_postfix_str(f"{chunk.condition}: {chunk.policy}", refresh=False)

            parts.append(run_chunks_on_ray(chunks, trace=first_seeds, address=ray_address, workers=ray_workers,
                                           progress=bar.update, on_chunk=finished))
        else:
            for chunk in chunks:
                bar.set_postfix_str(f"{chunk.condition}: {chunk.policy}", refresh=False)
                parts.append(run_chunk(chunk, factories[chunk.policy], trace=first_seeds, progress=bar.update))
    records = merge_records(parts)

    reference = protocol.reference if protocol.reference in rows else None
    summaries = _in_order(summarise(records, reference=reference, resamples=protocol.bootstrap_resamples,
                                    seed=protocol.bootstrap_seed, told=protocol.told_the_source), protocol, rows)
    searchers = [p for p in rows if p != reference]
    ratios = pairwise_ratios(records, list(protocol.conditions), searchers, resamples=protocol.bootstrap_resamples,
                             seed=protocol.bootstrap_seed)
    ppo_checkpoint = None if "PPO" not in rows else (checkpoint or SHIPPED_CHECKPOINT)
    with staged_output(output, OUTPUT_PATTERNS, echo=echo) as staging:
        write_results(staging, records, summaries, ratios, protocol, checkpoint=ppo_checkpoint)
        _write_summary(staging / "summary.md", protocol, rows, reference, summaries, ratios, echo)
        for condition in protocol.conditions:
            _plot_condition(staging, condition, rows, records)
        if protocol.ranking:
            plot_ranking(staging / "ranking.png", summaries, protocol.ranking, reference=reference or protocol.reference)
        elif echo:
            print("\nno ranking.png: none of the conditions that run is one of the ranked tiers")
        if gif and "PPO" in rows:
            if _gif(staging / "ppo_flight.gif", protocol, records, factories["PPO"]) is None and echo:
                print("\nno ppo_flight.gif: the agent captured no scene with obstacles in these conditions")
    seconds = time.perf_counter() - start
    if echo:
        print(f"\n{len(records)} episodes in {seconds:.0f} s; results in {output}/")
    return CompareResult(protocol, tuple(rows), records, summaries, ratios, output, seconds)


OUTPUT_PATTERNS = ("summary.md", "summary.csv", "episodes.csv", "results.json", "ranking.png", "trajectories_*.png",
                   "ppo_flight.gif")
"""The files :func:`compare` writes into its output folder (glob patterns): an earlier run's are
replaced by this run's."""


def _preflight(protocol: Protocol, factories) -> None:
    """Build every policy once in a one-env batch of each distinct environment of the suite (its
    conditions' scene groups), so that a checkpoint that does not load or does not fit a
    condition's environment, or a factory that fails, is an error naming the condition before
    any episode runs."""
    built = set()
    for name, condition in protocol.conditions.items():
        for _, env_keywords in condition.groups():
            key = repr(sorted(env_keywords.items()))
            if key in built:
                continue
            built.add(key)
            env = gym.make_vec(protocol.env_id, num_envs=1, vectorization_mode="vector_entry_point", **env_keywords)
            try:
                for spec, factory in factories.items():
                    try:
                        build_policy(factory, env, spec)
                    except ValueError as e:
                        raise ValueError(f"{spec} in the environment of condition {name!r}: {e}") from None
            finally:
                env.close()


def _in_order(summaries: list[Summary], protocol: Protocol, rows: list[str]) -> list[Summary]:
    conditions = list(protocol.conditions)
    return sorted(summaries, key=lambda s: (conditions.index(s.condition), rows.index(s.policy)))


def _write_summary(path: Path, protocol: Protocol, rows, reference, summaries, ratios, echo: bool) -> None:
    told = " Told: each policy's median time to capture when its observation's belief is the truth." \
        if protocol.told_the_source else ""
    overhead = (f" Overhead: the median time over the {reference}'s on the episodes both capture, with a paired "
                f"bootstrap interval where they share {MIN_BOOTSTRAP_PAIRS} or more." if reference else
                f" (No overhead: the reference {protocol.reference} did not run.)")
    lines = [
        f"# DroneRad benchmark ({protocol.env_id}): seeds from {protocol.first_seed}, the same scenes for every policy",
        "",
        "Success with its Wilson 95 % interval; time, path and effort are medians over captures; final error the "
        f"median distance of the last estimate from the source.{told}{overhead}",
        "",
    ]
    for name, condition in protocol.conditions.items():
        table = format_table(summaries, name)
        pairs = format_comparisons(ratios, name)
        count = f"{condition.total_episodes} episodes per policy"
        described = condition.description[:1].upper() + condition.description[1:]
        lines += [f"## {name}", "", f"{described} ({count}).", "", table, ""]
        if pairs:
            lines += ["Paired time ratios on the episodes both capture:", "", pairs, ""]
        if echo:
            print(f"\n{name}: {condition.description} ({count})\n{table}")
    path.write_text("\n".join(lines))


def _plot_condition(output: Path, condition: str, rows: Sequence[str], records: Sequence[EpisodeRecord]) -> None:
    """The condition's first scenes, each with every policy's path."""
    traced = [r for r in records if r.condition == condition and r.trace is not None]
    scenes = sorted({(r.scenario, r.seed) for r in traced}, key=lambda k: (k[1], k[0]))[:TRAJECTORY_PANELS]
    panels = []
    for scenario, seed in scenes:
        flown = {r.policy: r for r in traced if (r.scenario, r.seed) == (scenario, seed)}
        ordered = [p for p in rows if p in flown]
        if not ordered:
            continue
        outcome = ", ".join(f"{p} {flown[p].cause}" for p in ordered)
        panels.append((flown[ordered[0]].trace.scenario, {p: flown[p].trace.positions for p in ordered},
                       f"seed {seed} ({scenario}): {outcome}"))
    if panels:
        plot_trajectories(output / f"trajectories_{condition}.png", panels, f"{condition}: trajectories")


def _gif(path: Path, protocol: Protocol, records: Sequence[EpisodeRecord], factory) -> Path | None:
    """A PPO flight, rendered, in the scene with the most obstacles among PPO's first captures."""
    for condition in [c for c in GIF_CONDITIONS if c in protocol.conditions] + list(protocol.conditions):
        captured = [r for r in records if r.policy == "PPO" and r.condition == condition and r.success and r.obstacles > 0]
        if captured:
            break
    else:
        return None
    best = max(captured[:20], key=lambda r: r.obstacles)
    env = dict(protocol.conditions[best.condition].env)
    if best.scenario != "random":
        env["scenario"] = best.scenario
    chunk = Chunk(best.condition, env, "PPO", best.seed, 1, env_id=protocol.env_id)
    (record,) = run_chunk(chunk, factory, frames=True)
    frames = list(record.trace.frames)
    frames += [frames[-1]] * 10  # linger on the capture
    return save_gif(path, frames, fps=round(1.0 / record.trace.dt))
