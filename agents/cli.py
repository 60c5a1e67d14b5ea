"""The ``drone-rad`` command line: ``compare``, ``train`` and ``paper``.

    drone-rad compare                  # PD, iLQR and PPO (shipped checkpoint) on the benchmark suite
    drone-rad train                    # reproduce the shipped checkpoint
    drone-rad paper                    # the paper's figures 1-5

``drone-rad <command> --help`` lists each command's options.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

__all__ = ["main"]


def _compare(args: argparse.Namespace) -> int:
    from agents.compare import compare

    compare(
        episodes=args.episodes, seed=args.seed, conditions=args.conditions, policies=args.policies,
        checkpoint=args.checkpoint, output=Path(args.output), gif=not args.no_gif, progress=not args.no_progress,
    )
    return 0


def _train(args: argparse.Namespace) -> int:
    from agents.train import load_hyperparams, train

    config = load_hyperparams(args.env, args.config)
    if args.n_envs:
        config["n_envs"] = args.n_envs
    start = time.perf_counter()
    run = train(config, args.output, seed=args.seed, total_timesteps=args.timesteps, tensorboard=args.tensorboard,
                progress_bar=not args.no_progress, verbose=args.verbose)
    print(f"trained in {time.perf_counter() - start:.0f} s; model, statistics and config in {run}")
    return 0


def _paper(args: argparse.Namespace) -> int:
    from baselines.paper import reproduce_figures

    reproduce_figures(Path(args.output))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from agents.evaluation import CONDITIONS

    parser = argparse.ArgumentParser(prog="drone-rad", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)

    compare = commands.add_parser("compare", help="PD, iLQR and PPO on the seeded benchmark suite")
    compare.add_argument("--episodes", type=int, default=100, help="episodes per random condition (default 100)")
    compare.add_argument("--seed", type=int, default=1_000_000, help="seed of the first episode (default 1000000, "
                         "far from the seeds training uses)")
    compare.add_argument("--conditions", nargs="+", choices=list(CONDITIONS), default=list(CONDITIONS),
                         help="conditions to run (default: all)")
    compare.add_argument("--policies", nargs="+", choices=["PD", "iLQR", "PPO"], default=["PD", "iLQR", "PPO"])
    compare.add_argument("--checkpoint", default=None, help="PPO run folder (default: the shipped checkpoint)")
    compare.add_argument("--output", default="results", help="folder for tables, CSV/JSON, plots and the GIF (default results/)")
    compare.add_argument("--no-gif", action="store_true", help="skip the GIF of a PPO flight")
    compare.add_argument("--no-progress", action="store_true", help="no progress bar")
    compare.set_defaults(run=_compare)

    train = commands.add_parser("train", help="train the PPO agent")
    train.add_argument("--env", default="DroneRad-v0", help="environment id, the key into the hyperparameter file")
    train.add_argument("--config", default=None, help="hyperparameter YAML (default: agents/hyperparams/ppo.yml)")
    train.add_argument("--timesteps", type=int, default=None, help="override n_timesteps")
    train.add_argument("--n-envs", type=int, default=None, help="override n_envs")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--output", default="runs/ppo", help="run folder (default runs/ppo)")
    train.add_argument("--tensorboard", action="store_true", help="log to <output>/tb")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--verbose", type=int, default=0)
    train.set_defaults(run=_train)

    paper = commands.add_parser("paper", help="reproduce the paper's figures 1-5 as PNG files")
    paper.add_argument("--output", default="figures", help="folder for the figures (default figures/)")
    paper.set_defaults(run=_paper)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ValueError as e:
        print(f"drone-rad {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
