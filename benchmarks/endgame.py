"""Where a searcher loses its time: the scenes in which it reaches its estimate and is not captured.

    python benchmarks/endgame.py                          # Info on the ranked tiers of the suite
    python benchmarks/endgame.py --policy PPO --conditions default --seed 3000000

A *miss* is the first control step at which the drone is within the capture radius of its own
estimate, slower than the capture speed, and the episode goes on: the estimate is off by more
than the capture radius. Per condition it prints how many scenes had a miss, the estimate's
error and the posterior's 90 % credible radius at the miss (and how often that radius held the
source), the time over the oracle's of the scenes with a miss and without, and the median
overhead that the policy would have if every miss had been a capture (what the end-game, from
the miss on, costs). The scenes are the suite's: the protocol's conditions, seeds from its first.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

from agents.evaluation.episodes import Chunk, run_chunk
from agents.evaluation.policies import build_policy, resolve_policy
from agents.evaluation.protocol import load_protocol


def fly_with_misses(env_id: str, env_kwargs: dict, policy: str, seed: int, episodes: int) -> dict[str, np.ndarray]:
    """One batch of the policy's episodes: per episode its time and whether it captured, and at its
    first miss (NaN without one) the time, the estimate's error and the credible radius."""
    env = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point", **env_kwargs)
    try:
        base = env.unwrapped
        agent = build_policy(resolve_policy(policy), env, policy)
        observation, info = env.reset(seed=seed)
        source = base.true_source().copy()
        radius, speed_limit, dt = base.config.capture_radius, base.config.capture_speed, base.config.control_period
        active = np.ones(episodes, dtype=bool)
        time = np.zeros(episodes)
        captured = np.zeros(episodes, dtype=bool)
        miss, error, credible = (np.full(episodes, np.nan) for _ in range(3))
        state, start, step = None, np.ones(episodes, dtype=bool), 0
        while active.any():
            action, state = agent.predict(observation, state=state, episode_start=start, deterministic=True)
            observation, _, terminated, truncated, info = env.step(action)
            step += 1
            ended = terminated | truncated
            done = active & ended
            time[done] = step * dt
            captured[done] = np.asarray(info["cause"])[done] == "capture"
            estimate = np.asarray(info["estimate"])
            at_estimate = np.linalg.norm(base.state[:, :2] - estimate, axis=1) < radius
            slow = np.linalg.norm(base.state[:, 3:5], axis=1) < speed_limit
            first = active & ~ended & at_estimate & slow & np.isnan(miss)
            miss[first] = step * dt
            error[first] = np.linalg.norm(estimate[first] - source[first], axis=1)
            credible[first] = np.asarray(info["estimate_radius"])[first]
            active &= ~done
            start = ended
    finally:
        env.close()
    return {"time": time, "captured": captured, "miss": miss, "error": error, "radius": credible}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", default="Info", help="a built-in policy or module:factory (default: Info)")
    parser.add_argument("--conditions", nargs="+", default=["default", "weak", "shielded", "cluttered"])
    parser.add_argument("--seed", type=int, default=None, help="the first episode's seed (default: the protocol's)")
    parser.add_argument("--episodes", type=int, default=None, help="episodes per condition (default: the protocol's)")
    args = parser.parse_args()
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
              f"time over the oracle's "
              f"{np.median(over[missed]):.2f} s with a miss, {np.median(over[~missed]):.2f} s without; median overhead "
              f"{np.median(time) / np.median(oracle):.3f}x, {np.median(if_captured) / np.median(oracle):.3f}x had every "
              f"miss been a capture")


if __name__ == "__main__":
    main()
