"""Where a searcher loses its time: the scenes in which it reaches its estimate and is not captured.

    python benchmarks/endgame.py                          # Info on the ranked tiers of the suite
    python benchmarks/endgame.py --policy PPO --conditions default --seed 3000000
    python benchmarks/endgame.py --conditions default --told-from 2 3 4   # told the source from a reading on

A *miss* is the first control step at which the drone is within the capture radius of its own
estimate and slower than the capture speed, and is not captured, nor within the measurement
interval that follows: the drone is then farther than the capture radius from the source (the
env would have captured it), so its estimate is off, and the episode goes on for more than a
reading. (A drone entering the disc about a slightly wrong estimate on its way to the source,
captured a step later, is not a miss.) Per condition it prints how many scenes had a miss, the
estimate's error and the posterior's 90 % credible radius at the miss (and how often that
radius held the source), the time from the miss to the capture, the time over the oracle's of
the scenes with a miss and without, and the median overhead that the policy would have if
every miss had been a capture (what the end-game, from the miss on, costs). The scenes are the
suite's: the protocol's conditions, seeds from its first, flown as the suite flies them.

With ``--told-from K``, it also flies the policy told the true source from its ``K``-th reading
on (:class:`~agents.evaluation.told.TellTheSource` with ``from_reading=K``), and prints its
median overhead: what knowing the source that early would win, the bound on what a better
choice of where to measure can win.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

from agents.evaluation.episodes import Chunk, run_chunk
from agents.evaluation.policies import build_policy, resolve_policy
from agents.evaluation.protocol import load_protocol
from agents.evaluation.told import TellTheSource


def fly_with_misses(env_id: str, env_kwargs: dict, policy: str, seed: int, episodes: int,
                    told_from: int | None = None) -> dict[str, np.ndarray]:
    """One batch of the policy's episodes: per episode its time and whether it captured, and at its
    miss (NaN without one) the time, the estimate's error, the credible radius and the drone's
    distance from the source; with ``told_from``, the policy told the source from that reading on."""
    env = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point", **env_kwargs)
    if told_from is not None:
        env = TellTheSource(env, from_reading=told_from)
    try:
        base = env.unwrapped
        agent = build_policy(resolve_policy(policy), env, policy)
        observation, info = env.reset(seed=seed)
        source = base.true_source().copy()
        config = base.config
        active = np.ones(episodes, dtype=bool)
        time = np.zeros(episodes)
        captured = np.zeros(episodes, dtype=bool)
        miss, error, credible, distance = (np.full(episodes, np.nan) for _ in range(4))
        state, episode_start, restarting, step = None, np.ones(episodes, dtype=bool), np.zeros(episodes, dtype=bool), 0
        while active.any():
            # (as the suite flies: actions clipped to the action space, ``episode_start`` on a new episode's first observation)
            action, state = agent.predict(observation, state=state, episode_start=episode_start, deterministic=True)
            observation, _, terminated, truncated, info = env.step(np.clip(np.asarray(action, dtype=np.float64), -1, 1))
            step += 1
            ended = terminated | truncated
            done = active & ended
            time[done] = step * config.control_period
            captured[done] = np.asarray(info["cause"])[done] == "capture"
            estimate = np.asarray(info["estimate"])
            position = base.state[:, :2]
            at_estimate = np.linalg.norm(position - estimate, axis=1) < config.capture_radius
            slow = np.linalg.norm(base.state[:, 3:5], axis=1) < config.capture_speed
            first = active & ~ended & at_estimate & slow & np.isnan(miss)
            miss[first] = step * config.control_period
            error[first] = np.linalg.norm(estimate[first] - source[first], axis=1)
            credible[first] = np.asarray(info["estimate_radius"])[first]
            distance[first] = np.linalg.norm(position[first] - source[first], axis=1)
            active &= ~done
            episode_start, restarting = restarting, ended
    finally:
        env.close()
    # a capture within the interval after it makes it an arrival, not a miss
    arrival = captured & (time - miss <= config.measurement_interval + 1e-9)
    for values in (miss, error, credible, distance):
        values[arrival] = np.nan
    return {"time": time, "captured": captured, "miss": miss, "error": error, "radius": credible,
            "distance": distance, "interval": config.measurement_interval, "capture_radius": config.capture_radius}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", default="Info", help="a built-in policy or module:factory (default: Info)")
    parser.add_argument("--conditions", nargs="+", default=["default", "weak", "shielded", "cluttered"])
    parser.add_argument("--seed", type=int, default=None, help="the first episode's seed (default: the protocol's)")
    parser.add_argument("--episodes", type=int, default=None, help="episodes per condition (default: the protocol's)")
    parser.add_argument("--told-from", type=int, nargs="*", default=[], metavar="K",
                        help="also fly the policy told the source from its K-th reading on (K >= 1), and print its overhead")
    args = parser.parse_args()
    if any(k < 1 for k in args.told_from):
        parser.error(f"--told-from takes readings counted from 1 (the reset's), got {args.told_from}")
    protocol = load_protocol()
    unknown = [name for name in args.conditions if name not in protocol.conditions]
    if unknown:
        parser.error(f"unknown conditions {unknown}; the protocol has {list(protocol.conditions)}")
    seed = protocol.first_seed if args.seed is None else args.seed
    for name in args.conditions:
        condition = protocol.conditions[name]
        episodes = condition.episodes if args.episodes is None else args.episodes
        flights = fly_with_misses(protocol.env_id, dict(condition.env), args.policy, seed, episodes)
        oracle_runs = run_chunk(Chunk(name, condition.env, "Oracle", seed, episodes, env_id=protocol.env_id))
        both = flights["captured"] & np.array([r.success for r in oracle_runs])  # as the tables' overhead
        oracle = np.array([r.time_s for r in oracle_runs])[both]
        missed = ~np.isnan(flights["miss"][both])
        time, miss = flights["time"][both], flights["miss"][both]
        error, radius = flights["error"][both], flights["radius"][both]
        over = time - oracle
        if_captured = np.where(missed, miss, time)
        print(f"{name:10s} {args.policy}: a miss in {missed.sum()} of the {both.sum()} scenes both capture; at it the "
              f"estimate is off by {np.median(error[missed]):.2f} m (10th-90th percentile "
              f"{np.percentile(error[missed], 10):.2f}-{np.percentile(error[missed], 90):.2f}), the credible radius "
              f"{np.median(radius[missed]):.2f} m, holding the source in {np.mean(error[missed] <= radius[missed]):.0%}; "
              f"from the miss to the capture {np.median(time[missed] - miss[missed]):.2f} s; time over the oracle's "
              f"{np.median(over[missed]):.2f} s with a miss, {np.median(over[~missed]):.2f} s without; median overhead "
              f"{np.median(time) / np.median(oracle):.3f}x, {np.median(if_captured) / np.median(oracle):.3f}x had every "
              f"miss been a capture")
        for k in args.told_from:
            told = fly_with_misses(protocol.env_id, dict(condition.env), args.policy, seed, episodes, told_from=k)
            shared = told["captured"] & np.array([r.success for r in oracle_runs])
            oracle_time = np.array([r.time_s for r in oracle_runs])[shared]
            print(f"{name:10s} {args.policy} told the source from its reading {k} on: median overhead "
                  f"{np.median(told['time'][shared]) / np.median(oracle_time):.3f}x ({shared.sum()} scenes both capture)")


if __name__ == "__main__":
    main()
