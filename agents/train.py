"""Training the agent on DroneRad-v7.

    from agents.train import train, load_hyperparams
    run = train(load_hyperparams(), "runs/ppo", seed=0)

The training scenes are a mixture of conditions (``mixture`` in the hyperparameters: shares of
the sub-environments, each group a ``DroneRadVectorEnv`` of its keywords, e.g. one per tier),
stepped side by side behind one SB3 ``VecEnv`` (:mod:`agents.vec_env`), with the action layer
(:mod:`agents.guidance`), ``VecMonitor`` and ``VecNormalize``. With the goal layer a step of the
``VecEnv`` is a measurement interval (:class:`~agents.vec_env.IntervalVecEnv`): ``n_timesteps``
counts decisions, one per reading. Each run writes one folder:
``model.zip`` (the SB3 model), ``normalizer.npz`` (the observation statistics as plain arrays),
``config.yml`` (the hyperparameters used, the seed, what ran: timesteps, wall time, the
evaluations during training and ``final_success_rate``, the saved model's own), ``checkpoints/`` and ``eval/`` (the ``EvalCallback`` log, whose success rate comes
from ``info["is_success"]``), and with ``tensorboard=True`` a ``tb/`` log.
"""

from __future__ import annotations

import importlib.util
import math
import shutil
import time
from pathlib import Path
from typing import Any

import numba
import numpy as np
import torch
import yaml
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import sync_envs_normalization
from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor, VecNormalize
from gymnasium import spaces

import drone_rad_env
from drone_rad_env.interface import EnvView, check_alike
from agents.agent import Normalizer, normalize_settings, policy_features, sb3_algorithm
from agents.files import (check_output_folder, hyperparameters_of, mixture_shares, move_into_place, output_files,
                          real_hyperparameter, report_replaced, whole_hyperparameter)
from agents.guidance import GuidanceSettings, GuidanceVectorWrapper
from agents.vec_env import make_vec_env

__all__ = ["HYPERPARAMS", "load_hyperparams", "make_model", "make_training_env", "train", "mixture_groups", "make_staging",
           "move_run_into_place"]

HYPERPARAMS = Path(__file__).with_name("hyperparams") / "ppo.yml"
"""The shipped hyperparameter file."""

_PPO_KEYS = ("n_steps", "batch_size", "n_epochs", "learning_rate", "gamma", "gae_lambda", "clip_range",
             "ent_coef", "vf_coef", "max_grad_norm")
_REQUIRED = ("n_timesteps", "n_envs", "policy", *_PPO_KEYS)
_ENV_ID = "DroneRad-v7"


def load_hyperparams(env_id: str = _ENV_ID, path: str | Path | None = None) -> dict[str, Any]:
    """The hyperparameters of ``env_id`` from a YAML file keyed by env id (the shipped one by default)."""
    if env_id not in drone_rad_env.ENV_IDS:
        raise ValueError(f"env_id must be one of the registered DroneRad ids {list(drone_rad_env.ENV_IDS)}, got {env_id!r}")
    path = HYPERPARAMS if path is None else Path(path)
    config = hyperparameters_of(path, env_id)
    missing = [key for key in _REQUIRED if key not in config]
    if missing:
        raise ValueError(f"hyperparameters for {env_id!r} in {path} lack {missing}")
    unknown = sorted(map(str, set(config) - _HYPERPARAMETER_KEYS))
    if unknown:  # (a misspelt key would train on the default it was meant to change)
        raise ValueError(f"hyperparameters for {env_id!r} in {path} have unknown keys {unknown}; the keys are "
                         f"{sorted(_HYPERPARAMETER_KEYS)}")
    for key in ("policy_kwargs", "env_kwargs"):
        if not isinstance(config.get(key) or {}, dict):
            raise ValueError(f"hyperparameter {key} must be a mapping, got {config[key]!r}")
    if config["policy"] not in _POLICIES:
        raise ValueError(f"hyperparameter policy must be one of {list(_POLICIES)} (the flat observation's), got {config['policy']!r}")
    for key in ("n_timesteps", "n_envs", "n_steps", "batch_size", "n_epochs"):
        config[key] = whole_hyperparameter(config[key], key)
    for key in ("learning_rate", "gamma", "gae_lambda", "clip_range", "ent_coef", "vf_coef", "max_grad_norm"):
        config[key] = real_hyperparameter(config[key], key)
    for key, low, high, bounds in _RANGES:
        if not (low < config[key] <= high if bounds == "(]" else low <= config[key] <= high):
            raise ValueError(f"hyperparameter {key} must lie in {bounds[0]}{low}, {high}{bounds[1]}, got {config[key]!r}")
    if "torch_threads" in config:
        config["torch_threads"] = whole_hyperparameter(config["torch_threads"], "torch_threads")
    if "numba_threads" in config:  # (0: numba's own default)
        config["numba_threads"] = whole_hyperparameter(config["numba_threads"], "numba_threads", minimum=0)
    _check_net_arch((config.get("policy_kwargs") or {}).get("net_arch"))
    eval_settings = config.get("eval") or {}
    if not isinstance(eval_settings, dict) or not set(eval_settings) <= {"every_timesteps", "episodes"}:
        raise ValueError(f"eval must be a mapping of every_timesteps and episodes, got {eval_settings!r}")
    for key in ("every_timesteps", "episodes"):
        if key in eval_settings:
            eval_settings[key] = whole_hyperparameter(eval_settings[key], f"eval.{key}")
    mixture_groups(config)  # validates the mixture,
    GuidanceSettings.from_mapping(config.get("guidance"))  # the action layer
    normalize_settings(config)  # and the normaliser, as loading the run will
    return config


_RANGES = (("learning_rate", 0.0, math.inf, "(]"), ("gamma", 0.0, 1.0, "(]"), ("gae_lambda", 0.0, 1.0, "[]"),
           ("clip_range", 0.0, math.inf, "(]"), ("max_grad_norm", 0.0, math.inf, "(]"), ("ent_coef", 0.0, math.inf, "[]"),
           ("vf_coef", 0.0, math.inf, "[]"), ("batch_size", 1, math.inf, "(]"))
"""The hyperparameters whose range PPO needs, as ``(key, low, high, brackets)``: a discount of 7
trained on, and a negative one (or a negative entropy bonus, or minibatches of one sample, which
SB3 asserts against) would not mean anything."""

_HYPERPARAMETER_KEYS = {"env_id", "algorithm", "observation", "policy", "policy_kwargs", "torch_threads", "numba_threads", "normalize",
                        "env_kwargs", "mixture", "guidance", "eval", *_REQUIRED}
"""The keys of a hyperparameter file's section."""

_POLICIES = ("MlpPolicy", "MlpLstmPolicy")
"""SB3's policies for the flat observation (PPO's and RecurrentPPO's)."""


def _check_net_arch(net_arch: Any) -> None:
    """A ``ValueError`` unless ``net_arch`` is absent, a list of layer widths (whole numbers >= 1) or
    SB3's ``{pi: [...], vf: [...]}``: a negative width reached torch as a tensor of negative size."""
    if net_arch is None:
        return
    layers = net_arch if isinstance(net_arch, list) else None
    if isinstance(net_arch, dict) and set(net_arch) <= {"pi", "vf", "qf"}:
        layers = [width for part in net_arch.values() for width in (part if isinstance(part, list) else [None])]
    if layers is None:
        raise ValueError(f"hyperparameter policy_kwargs.net_arch must be a list of layer widths or {{pi: [...], vf: [...]}}, "
                         f"got {net_arch!r}")
    for width in layers:
        whole_hyperparameter(width, "policy_kwargs.net_arch")


def mixture_groups(config: dict[str, Any], n_envs: int | None = None) -> list[tuple[int, dict]]:
    """``(count, keywords)`` per condition of the training mixture, the counts summing to ``n_envs``.

    ``config["mixture"]`` is a list of ``{share, keywords}``, each group's keywords over
    ``config["env_kwargs"]`` (the keywords every group shares); without one, every
    sub-environment runs ``config["env_kwargs"]`` (the defaults when absent).
    """
    n_envs = int(config["n_envs"] if n_envs is None else n_envs)
    mixture = config.get("mixture")
    common = dict(config.get("env_kwargs", {}) or {})
    if not mixture:
        _trainable(common)
        return [(n_envs, common)]
    shares = np.array(mixture_shares(mixture))  # (checked as loading the run checks it)
    exact = shares / shares.sum() * n_envs
    counts = np.floor(exact).astype(int)
    # largest remainders, ties to the group with fewer sub-environments, then to the first
    counts[np.lexsort((counts, -(exact - counts)))[: n_envs - counts.sum()]] += 1
    if (counts == 0).any():  # (a group of no sub-environment would leave its condition out of the training)
        raise ValueError(f"n_envs={n_envs} gives no sub-environment to mixture group(s) "
                         f"{np.flatnonzero(counts == 0).tolist()} of {len(mixture)} (shares {shares.tolist()}): give "
                         "more sub-environments, or fewer groups")
    groups = [(int(count), {**common, **(m.get("keywords", {}) or {})}) for count, m in zip(counts, mixture)]
    check_alike([_trainable(keywords) for _, keywords in groups], "mixture group")
    return groups


def _trainable(keywords: dict[str, Any]) -> drone_rad_env.DroneRadConfig:
    """A ``ValueError`` for environment keywords the training cannot run: a bad keyword (named here,
    not mid-training), or an observation but the flat ``"features"`` (the policy reads its columns)."""
    config = drone_rad_env.DroneRadConfig.from_keywords(**keywords)
    if config.observation != "features":
        raise ValueError(f"drone-rad train trains on the flat observation (observation: features), got "
                         f"observation: {config.observation!r}")
    return config


class _Features(VecEnvWrapper):
    """The observation columns the policy reads (all, or without the belief's output)."""

    def __init__(self, venv, columns: np.ndarray):
        space = venv.observation_space
        super().__init__(venv, observation_space=spaces.Box(space.low[columns], space.high[columns], dtype=space.dtype))
        self.columns = columns

    def reset(self):
        return self.venv.reset()[:, self.columns]

    def step_wait(self):
        obs, reward, done, infos = self.venv.step_wait()
        for info in infos:
            if "terminal_observation" in info:
                info["terminal_observation"] = info["terminal_observation"][self.columns]
        return obs[:, self.columns], reward, done, infos


def make_training_env(config: dict[str, Any], n_envs: int, seed: int | None, *, training: bool = True) -> VecNormalize:
    """The SB3 ``VecEnv`` the agent trains on: the mixture's vector envs with the action layer, the
    policy's observation columns, monitoring, normalisation."""
    guidance = GuidanceSettings.from_mapping(config.get("guidance"))
    if guidance.layer == "goal":  # a decision per reading: one step of the VecEnv is an interval
        venv = make_vec_env(mixture_groups(config, n_envs), seed=seed, env_id=config["env_id"], goals=guidance)
    else:
        venv = make_vec_env(mixture_groups(config, n_envs), seed=seed, env_id=config["env_id"],
                            wrap=lambda env: GuidanceVectorWrapper(env, guidance))
    layout = venv.get_attr("layout", [0])[0]
    columns = policy_features(layout, config.get("observation", "all"))
    if len(columns) < layout.size:
        venv = _Features(venv, columns)
    venv = VecMonitor(venv, info_keywords=("is_success",))
    norm = normalize_settings(config)
    return VecNormalize(venv, training=training, norm_obs=norm["norm_obs"], norm_reward=norm["norm_reward"] and training,
                        clip_obs=float(norm["clip_obs"]), gamma=config["gamma"])


def make_model(config: dict[str, Any], env, seed: int | None, **kwargs):
    """The model of ``config`` (PPO, or sb3-contrib's RecurrentPPO) on ``env`` (CPU); ``kwargs`` go to its constructor."""
    algorithm = config.get("algorithm", "PPO")
    algorithm_class = sb3_algorithm(algorithm)
    try:
        model = algorithm_class(config["policy"], env, seed=seed, device="cpu", policy_kwargs=dict(config.get("policy_kwargs", {})),
                                **{key: config[key] for key in _PPO_KEYS}, **kwargs)
    except (TypeError, AssertionError) as e:  # (SB3 and torch refuse a policy_kwargs entry so, or assert on a setting)
        raise ValueError(f"the hyperparameters make no {algorithm} model: {type(e).__name__}: {e}") from None
    if model.tensorboard_log is None and model.verbose == 0:
        # SB3's own logger has nothing to write then, and would still make an empty folder in the temp dir at every learn()
        model.set_logger(Logger(folder=None, output_formats=[]))
    return model


STAGING = ".training"
"""The folder inside a run folder that a run is written into while it trains."""

RUN_OUTPUTS = ("model.zip", "normalizer.npz", "config.yml", "checkpoints/model_*_steps.zip",
               "checkpoints/model_normalizer_*_steps.npz", "eval/evaluations.npz", "rllib_module/**/*")
"""The files :func:`train` and :func:`~agents.rllib.train_rllib` write into a run folder (glob
patterns; TensorBoard's ``tb/`` adds a folder a run and is left): an earlier run's, of either
engine, are removed once this one has trained and is moved in from :data:`STAGING`, so that no
checkpoint or model of another run is left beside this one's."""


def save_normalizer(env: VecNormalize, path: str | Path) -> None:
    """The observation statistics of a training ``env`` as plain arrays (:class:`~agents.agent.Normalizer`)."""
    stats = env.obs_rms
    Normalizer(stats.mean.astype(np.float64), stats.var.astype(np.float64), float(env.clip_obs), float(env.epsilon)).save(path)


class _RunCheckpoint(CheckpointCallback):
    """SB3's checkpoints, each with its observation statistics beside it
    (``model_normalizer_<N>_steps.npz``, plain arrays as the run's own ``normalizer.npz``), so
    that ``PPOAgent.load(env, "RUN/checkpoints/model_<N>_steps.zip")`` runs a checkpoint as it
    was (SB3's own ``save_vecnormalize`` pickles the whole wrapper, which loading refuses to
    unpickle)."""

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            env = self.model.get_vec_normalize_env()
            if env is not None and env.norm_obs:
                Path(self.save_path).mkdir(parents=True, exist_ok=True)
                save_normalizer(env, self._checkpoint_path("normalizer_", extension="npz"))
        return super()._on_step()


def final_success_rate(model, env: VecNormalize, eval_env: VecNormalize, episodes: int) -> float:
    """The held-out success rate of ``model`` as it is saved, over ``episodes`` episodes of
    ``eval_env`` (its normaliser synchronised with the training ``env``'s). SB3's
    ``EvalCallback`` evaluates during the rollouts, before each rollout's update, so its last
    evaluation is of the model one update before the saved one."""
    sync_envs_normalization(env, eval_env)
    successes = []

    def collect(local, _):
        if local["done"]:
            successes.append(bool(local["info"].get("is_success", False)))

    evaluate_policy(model, eval_env, n_eval_episodes=episodes, deterministic=True, callback=collect)
    return float(np.mean(successes))


class _Report(BaseCallback):
    """One line per evaluation: timesteps, success rate and mean reward of the held-out episodes."""

    def __init__(self, evaluation: EvalCallback):
        super().__init__()
        self.evaluation = evaluation
        self.seen = 0

    def _on_step(self) -> bool:
        results = self.evaluation.evaluations_results
        if len(results) > self.seen:
            self.seen = len(results)
            success = self.evaluation.evaluations_successes[-1] if self.evaluation.evaluations_successes else []
            rate = f"{np.mean(success):.1%}" if len(success) else "-"
            print(f"  {self.num_timesteps:>9d} steps: held-out success {rate}, mean reward {np.mean(results[-1]):.2f}", flush=True)
        return True


def train(
    config: dict[str, Any],
    run_dir: str | Path,
    seed: int = 0,
    *,
    total_timesteps: int | None = None,
    tensorboard: bool = False,
    progress_bar: bool = True,
    verbose: int = 1,
) -> Path:
    """Train with ``config`` (see :func:`load_hyperparams`) and write the run folder ``run_dir``.

    The budget is rounded up to whole rollouts (``n_envs * n_steps`` steps, what SB3 collects);
    the evaluations come every ``eval.every_timesteps`` steps or four times in the budget,
    whichever is more often; ``config.yml`` records what ran.

    Returns:
        The run folder.
    """
    n_envs = whole_hyperparameter(config["n_envs"], "n_envs")
    rollout = n_envs * whole_hyperparameter(config["n_steps"], "n_steps")
    budget = whole_hyperparameter(config["n_timesteps"] if total_timesteps is None else total_timesteps,
                                  "n_timesteps" if total_timesteps is None else "total_timesteps (--timesteps)")
    if tensorboard and importlib.util.find_spec("tensorboard") is None:
        raise ValueError('--tensorboard needs the tensorboard package: pip install "drone-rad[tensorboard]"')
    run_dir = check_output_folder(run_dir)  # (before the envs and the model are built)
    torch.set_num_threads(int(config.get("torch_threads", 1)))
    if config.get("numba_threads"):
        numba.set_num_threads(min(int(config["numba_threads"]), numba.config.NUMBA_NUM_THREADS))
    set_random_seed(seed)
    timesteps = max(math.ceil(budget / rollout), 1) * rollout
    env = make_training_env(config, n_envs, seed)
    eval_settings = dict(config.get("eval", {}) or {})
    episodes = int(eval_settings.get("episodes", 64))
    groups = len(config.get("mixture") or []) or 1  # (every group among the evaluation's sub-environments)
    eval_env = make_training_env(config, max(min(64, episodes), groups), seed + 100_000, training=False)
    model = make_model(config, env, seed, verbose=0, tensorboard_log=str(run_dir / "tb") if tensorboard else None)
    run_dir.mkdir(parents=True, exist_ok=True)  # (after the envs and the model: a refused config writes nothing)
    staging = make_staging(run_dir, verbose)
    every_steps = min(int(eval_settings.get("every_timesteps", 500_000)), max(timesteps // 4, rollout))
    every = max(every_steps // n_envs, 1)
    evaluation = EvalCallback(eval_env, n_eval_episodes=episodes, eval_freq=every, log_path=str(staging / "eval"),
                              best_model_save_path=None, deterministic=True, verbose=0)
    callbacks = [_RunCheckpoint(save_freq=every, save_path=str(staging / "checkpoints"), name_prefix="model",
                                save_vecnormalize=False), evaluation]
    if verbose:
        callbacks.append(_Report(evaluation))
        print(f"training {config.get('algorithm', 'PPO')} for {timesteps} steps ({n_envs} sub-environments), "
              f"an evaluation of {episodes} held-out episodes every {every * n_envs} steps", flush=True)
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=CallbackList(callbacks), progress_bar=progress_bar)
    wall = time.perf_counter() - start
    model.save(staging / "model.zip")
    if env.norm_obs:  # (a run on raw observations has no statistics to load)
        save_normalizer(env, staging / "normalizer.npz")
    record = dict(config, seed=seed, observed_obstacles=EnvView(env).layout.observed_obstacles, n_timesteps=budget, trained_timesteps=int(model.num_timesteps), wall_time_s=round(wall, 1),
                  steps_per_s=round(model.num_timesteps / wall, 1), eval=dict(eval_settings, every_timesteps=every * n_envs,
                                                                               episodes=episodes),
                  versions=_versions())
    record["final_success_rate"] = round(final_success_rate(model, env, eval_env, episodes), 3)
    if verbose:
        print(f"  the saved model: held-out success {record['final_success_rate']:.1%} ({episodes} episodes)", flush=True)
    log = staging / "eval" / "evaluations.npz"
    if log.exists():
        with np.load(log) as data:
            if "successes" in data and len(data["successes"]):
                record["eval_success_rate"] = [round(float(np.mean(s)), 3) for s in data["successes"]]
                record["eval_timesteps"] = [int(t) for t in data["timesteps"]]
    with open(staging / "config.yml", "w") as f:
        yaml.safe_dump(record, f, sort_keys=False)
    env.close()
    eval_env.close()
    move_run_into_place(staging, run_dir, verbose)
    return run_dir


def make_staging(run_dir: Path, verbose: int = 1) -> Path:
    """The empty :data:`STAGING` folder in ``run_dir`` that a run (of either engine) is written into
    while it trains, and moved into place from once it has trained (:func:`move_run_into_place`):
    an interrupted run leaves the earlier one whole, and no checkpoint of one beside the other's.
    An interrupted run's staging folder is removed; one that holds anything else is refused."""
    staging = run_dir / STAGING
    if staging.exists() or staging.is_symlink():  # an interrupted run's, and nothing else
        foreign = staging.is_symlink() or not staging.is_dir() or any(p.is_symlink() for p in staging.rglob("*")) or (
            {p for p in staging.rglob("*") if p.is_file()} != set(output_files(staging, RUN_OUTPUTS)))
        if foreign:
            raise ValueError(f"{staging} is there and holds more than an interrupted run's files; train writes its run "
                             "there while it trains: move it, or train into another folder")
        shutil.rmtree(staging)
        if verbose:
            print(f"removed {staging}/, an interrupted run's", flush=True)
    staging.mkdir()
    return staging


def move_run_into_place(staging: Path, run_dir: Path, verbose: int = 1) -> None:
    """The run trained into ``staging`` moved into ``run_dir``, every earlier run's output there
    (:data:`RUN_OUTPUTS`) removed first, and with ``verbose`` a line saying how many files that replaced."""
    replaced = move_into_place(staging, run_dir, RUN_OUTPUTS)
    if verbose:
        report_replaced(replaced, run_dir)


def _versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3

    return {"drone-rad": str(drone_rad_env.__version__), "gymnasium": str(gymnasium.__version__), "numba": str(numba.__version__),
            "numpy": np.__version__, "stable-baselines3": stable_baselines3.__version__, "torch": str(torch.__version__)}
