"""Training the PPO agent on DroneRad-v0.

    from agents.train import train, load_hyperparams
    run = train(load_hyperparams(), "runs/ppo", seed=0)

Each run writes one folder: ``model.zip`` (the SB3 model), ``vecnormalize.pkl`` (the
observation and reward normalisation statistics), ``config.yml`` (the hyperparameters used,
the seed, the wall time, the final evaluation), ``checkpoints/`` and ``eval/`` (the
``EvalCallback`` log, whose success rate comes from ``info["is_success"]``), and with
``tensorboard=True`` a ``tb/`` log.
"""

from __future__ import annotations

import copy
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import yaml
from gymnasium.vector import AutoresetMode
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

import drone_rad_env  # noqa: F401  (registers DroneRad-v0)
from agents.guidance import GuidanceSettings, GuidanceVectorWrapper
from agents.vec_env import VectorEnvAdapter

__all__ = ["HYPERPARAMS", "load_hyperparams", "make_model", "make_training_env", "train"]

HYPERPARAMS = Path(__file__).with_name("hyperparams") / "ppo.yml"
"""The shipped hyperparameter file."""

_PPO_KEYS = ("n_steps", "batch_size", "n_epochs", "learning_rate", "gamma", "gae_lambda", "clip_range",
             "ent_coef", "vf_coef", "max_grad_norm")
_REQUIRED = ("n_timesteps", "n_envs", "policy", *_PPO_KEYS)


def load_hyperparams(env_id: str = "DroneRad-v0", path: str | Path | None = None) -> dict[str, Any]:
    """The hyperparameters of ``env_id`` from a YAML file keyed by env id (the shipped one by default)."""
    path = HYPERPARAMS if path is None else Path(path)
    with open(path) as f:
        table = yaml.safe_load(f)
    if not isinstance(table, dict) or env_id not in table:
        raise ValueError(f"{path} has no hyperparameters for {env_id!r}; it has {sorted(table) if isinstance(table, dict) else table!r}")
    config = copy.deepcopy(table[env_id])
    config["env_id"] = env_id
    missing = [key for key in _REQUIRED if key not in config]
    if missing:
        raise ValueError(f"hyperparameters for {env_id!r} in {path} lack {missing}")
    for key in ("n_timesteps", "n_envs", "n_steps", "batch_size", "n_epochs"):
        config[key] = _count(config[key], key)
    for key in ("learning_rate", "gamma", "gae_lambda", "clip_range", "ent_coef", "vf_coef", "max_grad_norm"):
        try:
            config[key] = float(config[key])
        except (TypeError, ValueError):
            raise ValueError(f"hyperparameter {key} must be a number, got {config[key]!r}") from None
    return config


def _count(value, key: str) -> int:
    try:
        number = float(value)  # YAML 1.1 reads 6e6 as a string
    except (TypeError, ValueError):
        number = float("nan")
    if not (number >= 1 and number == int(number)):
        raise ValueError(f"hyperparameter {key} must be a positive whole number, got {value!r}")
    return int(number)


def make_training_env(config: dict[str, Any], n_envs: int, seed: int | None, *, training: bool = True) -> VecNormalize:
    """The SB3 ``VecEnv`` the agent trains on: the native vector env, the action layer, monitoring, normalisation."""
    env = gym.make_vec(config["env_id"], num_envs=n_envs, vectorization_mode="vector_entry_point",
                       autoreset_mode=AutoresetMode.SAME_STEP, **config.get("env_kwargs", {}) if training else {})
    env = GuidanceVectorWrapper(env, GuidanceSettings(**config.get("guidance", {})))
    venv = VecMonitor(VectorEnvAdapter(env, seed=seed), info_keywords=("is_success",))
    norm = config.get("normalize", {})
    return VecNormalize(venv, training=training, norm_obs=norm.get("norm_obs", True),
                        norm_reward=norm.get("norm_reward", True) and training, clip_obs=norm.get("clip_obs", 10.0),
                        gamma=config["gamma"])


def make_model(config: dict[str, Any], env, seed: int | None, **kwargs) -> PPO:
    """The PPO model of ``config`` on ``env`` (CPU); ``kwargs`` go to ``PPO`` (``verbose``, ``tensorboard_log``)."""
    return PPO(config["policy"], env, seed=seed, device="cpu", policy_kwargs=dict(config.get("policy_kwargs", {})),
               **{key: config[key] for key in _PPO_KEYS}, **kwargs)


def train(
    config: dict[str, Any],
    run_dir: str | Path,
    seed: int = 0,
    *,
    total_timesteps: int | None = None,
    tensorboard: bool = False,
    progress_bar: bool = True,
    verbose: int = 0,
) -> Path:
    """Train PPO with ``config`` (see :func:`load_hyperparams`) and write the run folder ``run_dir``.

    Returns:
        The run folder.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(config.get("torch_threads", 2)))
    set_random_seed(seed)
    timesteps = int(config["n_timesteps"] if total_timesteps is None else total_timesteps)
    n_envs = int(config["n_envs"])
    env = make_training_env(config, n_envs, seed)
    eval_settings = config.get("eval", {})
    eval_envs = min(16, int(eval_settings.get("episodes", 32)))
    eval_env = make_training_env(config, eval_envs, seed + 100_000, training=False)
    model = make_model(config, env, seed, verbose=verbose, tensorboard_log=str(run_dir / "tb") if tensorboard else None)
    every = max(int(eval_settings.get("every_timesteps", 500_000)) // n_envs, 1)
    callbacks = CallbackList([
        CheckpointCallback(save_freq=every, save_path=str(run_dir / "checkpoints"), name_prefix="ppo", save_vecnormalize=True),
        EvalCallback(eval_env, n_eval_episodes=int(eval_settings.get("episodes", 32)), eval_freq=every,
                     log_path=str(run_dir / "eval"), best_model_save_path=None, deterministic=True, verbose=verbose),
    ])
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=callbacks, progress_bar=progress_bar)
    wall = time.perf_counter() - start
    model.save(run_dir / "model.zip")
    env.save(str(run_dir / "vecnormalize.pkl"))
    record = dict(config, seed=seed, trained_timesteps=int(model.num_timesteps), wall_time_s=round(wall, 1),
                  steps_per_s=round(model.num_timesteps / wall, 1))
    evaluations = run_dir / "eval" / "evaluations.npz"
    if evaluations.exists():
        log = np.load(evaluations)
        if "successes" in log and len(log["successes"]):
            record["eval_success_rate"] = [round(float(np.mean(s)), 3) for s in log["successes"]]
    with open(run_dir / "config.yml", "w") as f:
        yaml.safe_dump(record, f, sort_keys=False)
    env.close()
    eval_env.close()
    return run_dir
