"""The benchmark suite on Ray: episodes per second with 1 and 2 workers against the local run.

    python benchmarks/bench_ray.py                     # default+weak x iLQR, Info, PD, 128 episodes each, 3 repeats
    python benchmarks/bench_ray.py --episodes 64 --conditions default weak shielded cluttered \\
        --policies PD iLQR Info PPO Oracle --repeats 1

Needs Ray (``pip install "drone-rad[ray]"``). The same chunks (the protocol's, of ``chunk_size``
episodes, told the source as the protocol says) run four ways, one after the other in every
repeat: here in this process with the libraries' own threads (*unpinned*: numba's parallel
kernel on every core for batches of 64 and more), here with numba and torch on one thread, and
as Ray tasks (:mod:`agents.evaluation.distributed`) on one local Ray of as many CPUs as the most
workers asked for, with at most 1 and at most 2 tasks in flight: one CPU and one thread per
task. Ray is started and warmed up once (its workers spawned, imported, numba's caches loaded:
printed apart), and so is this process. Every run's records must be equal.

The per-episode cost of each policy and condition is the one-worker runs': a single worker runs
the chunks one after the other, so the time between two chunks' ends is the later chunk's own
time, its told flight included (median over the repeats). From those costs, the time of
``--estimate-episodes`` episodes per condition and policy on ``--estimate-cores`` cores at the
measured two-worker efficiency is printed.

The machine is shared: absolute times drift with what else runs, so each time is printed with
the load average before it, and the medians and the best of the repeats are both given.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time
from collections import defaultdict

from agents.evaluation import load_protocol, plan_chunks, run_chunks
from agents.evaluation.distributed import run_chunks_on_ray


def _load() -> str:
    return f"{os.getloadavg()[0]:.2f}"


def warm_up_chunks(chunks, workers: int) -> list:
    """One-episode chunks of every policy, ``workers`` of each: spawn and warm every worker."""
    policies = sorted({c.policy for c in chunks})
    return [dataclasses.replace(chunks[0], policy=p, first_seed=10 * k + w, count=1)
            for k, p in enumerate(policies) for w in range(workers)]


def timed(run) -> dict:
    ends = []
    load = _load()
    start = time.perf_counter()
    records = run(lambda chunk: ends.append((time.perf_counter(), chunk)))
    return {"records": records, "seconds": time.perf_counter() - start, "ends": ends, "t0": start, "load": load}


def local_one_thread(chunks):
    import numba

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    torch_threads = None
    try:
        import torch

        torch_threads = torch.get_num_threads()
        torch.set_num_threads(1)
    except ImportError:
        pass
    try:
        return run_chunks(chunks)
    finally:
        numba.set_num_threads(threads)
        if torch_threads is not None:
            torch.set_num_threads(torch_threads)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--conditions", nargs="+", default=["default", "weak"])
    parser.add_argument("--policies", nargs="+", default=["iLQR", "Info", "PD"])
    parser.add_argument("--episodes", type=int, default=128, help="episodes per condition and policy")
    parser.add_argument("--chunk-size", type=int, default=None, help="episodes per chunk (default: the protocol's)")
    parser.add_argument("--checkpoint", default=None, help="the PPO run folder (default: the shipped checkpoint)")
    parser.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-local", action="store_true", help="skip the two local runs")
    parser.add_argument("--estimate-episodes", type=int, default=10_000)
    parser.add_argument("--estimate-cores", type=int, default=64)
    args = parser.parse_args()

    import ray

    protocol = load_protocol().select(args.conditions, episodes=args.episodes)
    if args.chunk_size:
        protocol = dataclasses.replace(protocol, chunk_size=args.chunk_size)
    chunks = plan_chunks(protocol, args.policies, args.checkpoint)
    episodes = sum(c.count for c in chunks)
    told = " (each also flown told the source)" if protocol.told_the_source else ""
    print(f"suite        {', '.join(args.conditions)} x {', '.join(args.policies)}: {episodes} episodes{told} in "
          f"{len(chunks)} chunks of <= {protocol.chunk_size}; {os.cpu_count()} cores")

    start = time.perf_counter()
    run_chunks(warm_up_chunks(chunks, 1))  # this process: imports, numba's caches
    print(f"warm-up      here {time.perf_counter() - start:.1f} s")
    start = time.perf_counter()
    ray.init(address="local", num_cpus=max(args.workers), include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    started = time.perf_counter() - start
    start = time.perf_counter()
    run_chunks_on_ray(warm_up_chunks(chunks, max(args.workers)), workers=max(args.workers))
    print(f"warm-up      Ray of {max(args.workers)} CPUs: start {started:.1f} s, workers {time.perf_counter() - start:.1f} s")

    runs = defaultdict(list)
    ways = {} if args.no_local else {
        "local, unpinned": lambda end: run_chunks(chunks),
        "local, 1 thread": lambda end: local_one_thread(chunks),
    }
    for workers in args.workers:
        ways[f"ray, {workers} worker" + ("s" if workers > 1 else "")] = \
            lambda end, w=workers: run_chunks_on_ray(chunks, workers=w, on_chunk=end)
    try:
        for repeat in range(args.repeats):
            for name, way in ways.items():
                run = timed(way)
                runs[name].append(run)
                print(f"  repeat {repeat + 1}  {name:16s} {run['seconds']:7.1f} s  {episodes / run['seconds']:6.1f} episodes/s"
                      f"  (load {run['load']})")
    finally:
        ray.shutdown()
    reference = runs[next(iter(ways))][0]["records"]
    assert all(r["records"] == reference for rs in runs.values() for r in rs), "the runs' records differ"
    print("records      equal in every run, episode for episode")
    median = {name: statistics.median(r["seconds"] for r in rs) for name, rs in runs.items()}
    best = {name: min(r["seconds"] for r in rs) for name, rs in runs.items()}
    for name in ways:
        print(f"result       {name:16s} median {median[name]:6.1f} s = {episodes / median[name]:6.1f} episodes/s, "
              f"best {best[name]:6.1f} s = {episodes / best[name]:6.1f} episodes/s")
    one, two = "ray, 1 worker", "ray, 2 workers"
    if one in runs and two in runs:
        print(f"speed-up     2 workers / 1 worker: median {median[one] / median[two]:.2f}x, best {best[one] / best[two]:.2f}x")
    if one in runs and not args.no_local:
        print(f"             1 pinned worker / unpinned local: median {median['local, unpinned'] / median[one]:.2f}x")

    if one in runs:
        cost = defaultdict(list)  # (policy, condition) -> seconds per episode of each chunk, over the repeats
        for run in runs[one]:
            previous = run["t0"]
            for end, chunk in run["ends"]:
                cost[chunk.policy, chunk.condition].append((end - previous) / chunk.count)
                previous = end
        print(f"cost         ms/episode on one pinned worker{told}, chunks of <= {protocol.chunk_size} (median):")
        per_policy = {}
        for policy in args.policies:
            per_policy[policy] = {c: 1e3 * statistics.median(cost[policy, c]) for c in args.conditions}
            cells = "  ".join(f"{c} {v:6.1f}" for c, v in per_policy[policy].items())
            print(f"  {policy:6s} {cells}   mean {statistics.fmean(per_policy[policy].values()):6.1f}")
        if two in runs:
            efficiency = min(1.0, median[one] / median[two] / 2)
            total = sum(args.estimate_episodes * v / 1e3 for row in per_policy.values() for v in row.values())
            cores = args.estimate_cores
            print(f"estimate     {args.estimate_episodes} episodes per condition and policy ({len(args.conditions)} conditions "
                  f"x {len(args.policies)} policies): {total / 3600:.2f} core-hours; on {cores} cores at the measured "
                  f"2-worker efficiency {efficiency:.0%}: {total / cores / efficiency / 60:.1f} min")


if __name__ == "__main__":
    main()
