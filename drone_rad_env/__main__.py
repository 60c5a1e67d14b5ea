"""python -m drone_rad_env: the registered ids and what each tier means; --check runs
Gymnasium's environment checker on each of them (scalar and vector).

    python -m drone_rad_env            # the ids, the tiers' keywords, the version
    python -m drone_rad_env --check    # and gymnasium.utils.env_checker on every id
"""

from __future__ import annotations

import argparse
import sys

import gymnasium as gym

import drone_rad_env
from drone_rad_env.config import TIERS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m drone_rad_env", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"drone-rad {drone_rad_env.__version__}")
    parser.add_argument("--check", action="store_true", help="run Gymnasium's env checker on every registered id")
    args = parser.parse_args(argv)
    print(f"drone-rad {drone_rad_env.__version__}, gymnasium {gym.__version__}")
    for env_id in drone_rad_env.ENV_IDS:
        tier = gym.spec(env_id).kwargs.get("tier", "default")
        keywords = ", ".join(f"{k}={v}" for k, v in TIERS[tier].items()) or "the defaults"
        print(f"  {env_id:24s} tier {tier:9s} ({keywords})")
    if args.check:
        from gymnasium.utils.env_checker import check_env

        for env_id in drone_rad_env.ENV_IDS:
            check_env(gym.make(env_id).unwrapped, skip_render_check=True)
            envs = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point")
            envs.reset(seed=0)
            envs.step(envs.action_space.sample())
            envs.close()
            print(f"  {env_id}: gymnasium's env checker passed; the vector env steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
