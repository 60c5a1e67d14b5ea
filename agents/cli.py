"""The drone-rad command line: compare, train, paper and calibration.

    drone-rad compare                  the benchmark suite: PD, iLQR, Info, PPO and the oracle
    drone-rad compare --policies PD iLQR --conditions default weak
    drone-rad compare --ray            the same suite as Ray tasks, on every core or a cluster
    drone-rad train                    reproduce the shipped checkpoint
    drone-rad paper                    the paper's figures 1-5
    drone-rad calibration              the belief's calibration table (synthetic flights and in the env)

Run drone-rad <command> --help for each command's options; python -m agents is the same command.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

__all__ = ["build_parser", "main"]


def _compare(args: argparse.Namespace) -> int:
    from agents.evaluation.compare import compare

    compare(
        conditions=args.conditions, policies=args.policies, extra_policies=args.policy or (), episodes=args.episodes,
        seed=args.seed, checkpoint=args.checkpoint, output=Path(args.output), gif=not args.no_gif,
        progress=not args.no_progress, protocol=args.protocol, ray=args.ray, ray_address=args.ray_address,
        ray_workers=args.ray_workers,
    )
    return 0


def _train(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    if not 0 <= args.seed < 2**32:  # (the libraries' own messages name no option)
        raise ValueError(f"--seed must be from 0 to 2**32 - 1, got {args.seed}")
    if args.engine == "rllib":
        from agents.rllib import load_rllib_hyperparams, train_rllib

        if args.n_envs is not None or args.tensorboard:
            raise ValueError("--n-envs and --tensorboard are options of the sb3 engine; the RLlib engine takes --env-runners")
        config = load_rllib_hyperparams(args.env, args.config) if args.env else load_rllib_hyperparams(path=args.config)
        run = train_rllib(config, args.output, seed=args.seed, total_timesteps=args.timesteps, env_runners=args.env_runners,
                          progress_bar=not args.no_progress, verbose=args.verbose)
        print(f"trained in {time.perf_counter() - start:.0f} s; the RLModule and config in {run}")
        return 0
    from agents.train import load_hyperparams, train

    if args.env_runners is not None:
        raise ValueError("--env-runners is an option of the rllib engine")
    config = load_hyperparams(args.env, args.config) if args.env else load_hyperparams(path=args.config)
    if args.n_envs is not None:
        config["n_envs"] = args.n_envs
    run = train(config, args.output, seed=args.seed, total_timesteps=args.timesteps, tensorboard=args.tensorboard,
                progress_bar=not args.no_progress, verbose=args.verbose)
    print(f"trained in {time.perf_counter() - start:.0f} s; model, statistics and config in {run}")
    return 0


def _paper(args: argparse.Namespace) -> int:
    from agents.evaluation.paper import reproduce_figures

    reproduce_figures(Path(args.output))
    return 0


def _calibration(args: argparse.Namespace) -> int:
    from agents.evaluation.calibration import calibrate

    table = calibrate(Path(args.output), synthetic=args.synthetic, seeds=args.seeds, num_envs=args.num_envs,
                      steps=args.steps, synthetic_seed=args.synthetic_seed, progress=not args.no_progress)
    print(table, end="")
    return 0


def _version() -> str:
    import drone_rad_env

    return f"drone-rad {drone_rad_env.__version__} ({drone_rad_env.ENV_IDS[0]})"  # (the package's version, the env's results)


def _shipped_conditions() -> str:
    """The shipped protocol's conditions, for the help text (empty if it cannot be read)."""
    try:
        from agents.evaluation.protocol import load_protocol

        return ", ".join(load_protocol().conditions)
    except ValueError:
        return ""


def build_parser() -> argparse.ArgumentParser:
    from agents.evaluation.policies import BUILTIN_POLICIES

    parser = argparse.ArgumentParser(prog="drone-rad", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=_version())
    commands = parser.add_subparsers(dest="command", required=True)

    builtin = ", ".join(BUILTIN_POLICIES)
    compare = commands.add_parser(
        "compare", help="the policies on the seeded benchmark suite: tables, CSV/JSON, plots, a GIF",
        description="Fly every policy on the same seeded scenes of every condition of the protocol and write "
                    "summary.md, summary.csv, episodes.csv, results.json, the plots and a GIF of a PPO flight.")
    conditions = _shipped_conditions()
    compare.add_argument("--conditions", nargs="+", metavar="CONDITION", default=None,
                         help="conditions of the protocol to run (default: all"
                              + (f"; the shipped protocol has {conditions})" if conditions else ")"))
    compare.add_argument("--policies", nargs="+", metavar="POLICY", default=None,
                         help=f"the rows: built-in policies ({builtin}) or module:factory (default: the protocol's)")
    compare.add_argument("--policy", action="append", metavar="MODULE:FACTORY",
                         help="one more row: factory(env) imported from module, any object with predict(); the "
                              "row is named by the string (repeatable)")
    compare.add_argument("--episodes", type=int, default=None,
                         help="episodes per condition, instead of the protocol's counts (the paper's presets keep theirs)")
    compare.add_argument("--seed", type=int, default=None,
                         help="seed of the first episode (default: the protocol's, 1000000, far from training's seeds)")
    compare.add_argument("--checkpoint", default=None, help="PPO run folder (default: the shipped checkpoint)")
    compare.add_argument("--output", default="results", help="folder for tables, CSV/JSON, plots and the GIF (default: results)")
    compare.add_argument("--no-gif", action="store_true", help="skip the GIF of a PPO flight")
    compare.add_argument("--no-progress", action="store_true", help="no progress bar")
    compare.add_argument("--protocol", default=None, metavar="FILE",
                         help="a protocol file of the shipped form (default: agents/evaluation/protocol.yml)")
    compare.add_argument("--ray", action="store_true",
                         help="fly the chunks as Ray tasks, on a local Ray or a cluster (built-in policies only; "
                              'needs pip install "drone-rad[ray]"); the same files as without')
    compare.add_argument("--ray-address", default=None, metavar="ADDRESS",
                         help="with --ray: the cluster to connect to, e.g. HOST:6379 or auto (default: the RAY_ADDRESS "
                              "variable, else a local Ray started for the run)")
    compare.add_argument("--ray-workers", type=int, default=None, metavar="N",
                         help="with --ray: the local Ray's CPUs, one task each (default: every core); on a cluster, "
                              "the most tasks at once")
    compare.set_defaults(run=_compare)

    train = commands.add_parser("train", help="train the PPO agent (stable-baselines3, or RLlib with --engine rllib)")
    train.add_argument("--engine", choices=("sb3", "rllib"), default="sb3",
                       help="stable-baselines3 (the shipped checkpoint) or Ray RLlib (pip install \"drone-rad[rllib]\")")
    train.add_argument("--env", default=None, help="environment id, the key into the hyperparameter file (default: DroneRad-v7)")
    train.add_argument("--config", default=None,
                       help="hyperparameter YAML (default: agents/hyperparams/ppo.yml, or rllib_ppo.yml for --engine rllib)")
    train.add_argument("--env-runners", type=int, default=None, help="RLlib env runners, one CPU each (default: the file's)")
    train.add_argument("--timesteps", type=int, default=None, help="override n_timesteps")
    train.add_argument("--n-envs", type=int, default=None, help="override n_envs")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--output", default="runs/ppo", help="run folder (default: runs/ppo)")
    train.add_argument("--tensorboard", action="store_true", help="log to OUTPUT/tb")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--verbose", type=int, default=1, choices=(0, 1),
                       help="1 prints the held-out success rate and mean reward at each evaluation (sb3) or each "
                            "iteration's mean return (rllib), 0 nothing but the final line (default: 1)")
    train.set_defaults(run=_train)

    paper = commands.add_parser("paper", help="reproduce the paper's figures 1-5 as PNG files and print the times to capture")
    paper.add_argument("--output", default="figures", help="folder for the figures (default: figures)")
    paper.set_defaults(run=_paper)

    from agents.evaluation.calibration import ENV_SEEDS

    calibration = commands.add_parser(
        "calibration", help="the belief's calibration: how often its 90 %% credible disc holds the source",
        description="Judge the belief against the truth on synthetic flights and on the iLQR expert's flights in "
                    "the env (without and with attenuation), print the Markdown table and write calibration.md, "
                    "calibration.json and the plot calibration.png.")
    calibration.add_argument("--output", default="calibration", help="folder for the table (default: calibration)")
    calibration.add_argument("--synthetic", type=int, default=400, help="synthetic flights of 30 readings (default: 400)")
    calibration.add_argument("--synthetic-seed", type=int, default=0,
                             help="seed of the synthetic flights (default: 0; --seeds are the in-env batches')")
    calibration.add_argument("--seeds", type=int, nargs="+", default=list(ENV_SEEDS),
                             help="seeds of the in-env batches, at least --num-envs apart (a batch at seed s flies "
                                  "sub-environments seeded s to s + num_envs - 1; default: 13 seeds, some 5700 episodes a condition)")
    calibration.add_argument("--num-envs", type=int, default=64, help="envs of each in-env batch (default: 64)")
    calibration.add_argument("--steps", type=int, default=300, help="steps of each in-env batch (default: 300)")
    calibration.add_argument("--no-progress", action="store_true", help="no progress bar")
    calibration.set_defaults(run=_calibration)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; a ValueError, or an OSError (an output folder that cannot be made,
    a file that cannot be written), ends as a one-line error and exit code 2; an interrupt (Ctrl-C)
    as a line that says so and exit code 130."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except KeyboardInterrupt:
        print(f"\ndrone-rad {args.command}: interrupted; an earlier run's files in the output folder are as they were", file=sys.stderr)
        return 130
    except (ValueError, OSError) as e:
        text = f"{e.filename}: {e.strerror}" if isinstance(e, OSError) and e.strerror and e.filename else str(e)
        message = " ".join(text.split())
        print(f"drone-rad {args.command}: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
