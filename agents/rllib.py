"""RLlib's PPO on DroneRad: ``drone-rad train --engine rllib``.

The same task as the stable-baselines3 agent's: the environment (registered with RLlib through
``register_env``, its env config being the environment's keywords) is flown through the
agent's action layer (:class:`~agents.guidance.GuidanceVectorWrapper`), so the policy commands
accelerations and the safety filter and shield keep the drone clear. Each env runner steps its
sub-environments as one compiled batch (``gym_env_vectorize_mode="vector_entry_point"``: the
creator returns the natively batched vector env rather than RLlib wrapping scalar envs).

The run folder holds ``rllib_module/`` (the trained RLModule, RLlib's checkpoint of it) and
``config.yml`` with ``algorithm: RLlibPPO``; as with the sb3 engine, the run is written into a
staging folder while it trains and then replaces an earlier run's files in the folder (of
either engine: an sb3 run's ``model.zip`` beside it would make neither load); :meth:`agents.agent.PPOAgent.load` runs such a
folder like any other, so ``drone-rad compare --checkpoint RUN`` ranks it in the same suite.
The observation is not normalised (its features are already of order one), so there are no
statistics to carry. An RLModule checkpoint is unpickled when loaded: load only runs you trust.

Ray and RLlib are an extra: ``pip install "drone-rad[rllib]"`` (RLlib 2.60 pins gymnasium 1.2.2).
The training here is local: a Ray instance with one CPU per env runner, no dashboard, started
and stopped by :func:`train_rllib`; to train on a cluster, connect first (``ray.init(address=...)``).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agents.files import check_output_folder, hyperparameters_of, real_hyperparameter, whole_hyperparameter

__all__ = ["RLLIB_HYPERPARAMS", "RLlibPolicy", "load_rllib_hyperparams", "train_rllib"]

RLLIB_HYPERPARAMS = Path(__file__).with_name("hyperparams") / "rllib_ppo.yml"
"""The shipped hyperparameter file of the RLlib agent."""

MODULE_DIR = "rllib_module"
"""The RLModule checkpoint's folder inside a run folder."""

_ENV_NAME = "drone_rad_guided"
_REQUIRED = ("n_timesteps", "env_runners", "envs_per_runner", "rollout_fragment_length", "minibatch_size", "n_epochs",
             "learning_rate", "gamma", "gae_lambda", "clip_range", "ent_coef", "vf_coef", "max_grad_norm")


def _require_rllib():
    try:
        import ray  # noqa: F401
        from ray.rllib.algorithms.ppo import PPOConfig  # noqa: F401
    except ImportError:
        raise ValueError('the RLlib engine needs Ray RLlib: pip install "drone-rad[rllib]"') from None


def load_rllib_hyperparams(env_id: str = "DroneRad-v7", path: str | Path | None = None) -> dict[str, Any]:
    """The RLlib hyperparameters of ``env_id`` from a YAML file keyed by env id (the shipped one by default)."""
    path = RLLIB_HYPERPARAMS if path is None else Path(path)
    config = hyperparameters_of(path, env_id)
    config.setdefault("algorithm", "RLlibPPO")
    missing = [key for key in _REQUIRED if key not in config]
    if missing:
        raise ValueError(f"RLlib hyperparameters for {env_id!r} in {path} lack {missing}")
    if config["algorithm"] != "RLlibPPO":
        raise ValueError(f"{path}: algorithm must be 'RLlibPPO', got {config['algorithm']!r}")
    if config.get("observation", "all") != "all":
        raise ValueError(f"{path}: the RLlib agent reads every feature (observation: all), got {config['observation']!r}")
    for key in ("n_timesteps", "envs_per_runner", "rollout_fragment_length", "minibatch_size", "n_epochs"):
        config[key] = whole_hyperparameter(config[key], key)
    config["env_runners"] = whole_hyperparameter(config["env_runners"], "env_runners", minimum=0)
    for key in ("learning_rate", "gamma", "gae_lambda", "clip_range", "ent_coef", "vf_coef", "max_grad_norm"):
        config[key] = real_hyperparameter(config[key], key)
    import drone_rad_env
    from agents.guidance import GuidanceSettings

    drone_rad_env.DroneRadConfig.from_keywords(**(config.get("env_kwargs") or {}))  # a bad keyword is named here
    if GuidanceSettings.from_mapping(config.get("guidance")).layer != "acceleration":
        raise ValueError("an RLlib run takes the acceleration layer (guidance.layer: acceleration): its env runners step "
                         "a command every control step, which the goal layer reads only at readings")
    return config


def make_guided_vector_env(env_config: dict) -> Any:
    """RLlib's env creator: the batched DroneRad env of ``env_config`` (its keywords, ``num_envs``,
    ``env_id``, ``guidance``) behind the agent's action layer."""
    import gymnasium as gym

    import drone_rad_env  # noqa: F401  (registers the ids in the env runner's process)
    from agents.guidance import GuidanceSettings, GuidanceVectorWrapper

    keywords = {k: v for k, v in dict(env_config).items() if k not in ("num_envs", "env_id", "guidance")}
    env = gym.make_vec(env_config.get("env_id", "DroneRad-v7"), num_envs=int(env_config.get("num_envs", 1)),
                       vectorization_mode="vector_entry_point", **keywords)
    return GuidanceVectorWrapper(env, GuidanceSettings.from_mapping(env_config.get("guidance")))


def _algorithm_config(config: dict[str, Any], seed: int):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    net = list((config.get("policy_kwargs") or {}).get("net_arch", [128, 128]))
    runners = config["env_runners"]
    batch = max(runners, 1) * config["envs_per_runner"] * config["rollout_fragment_length"]
    env_config = dict(config.get("env_kwargs") or {}, env_id=config["env_id"], guidance=dict(config.get("guidance") or {}))
    return (
        PPOConfig()
        .environment(_ENV_NAME, env_config=env_config)
        .env_runners(num_env_runners=runners, num_envs_per_env_runner=config["envs_per_runner"],
                     rollout_fragment_length=config["rollout_fragment_length"], gym_env_vectorize_mode="vector_entry_point",
                     num_cpus_per_env_runner=1)
        .training(train_batch_size_per_learner=batch, minibatch_size=min(config["minibatch_size"], batch),
                  num_epochs=config["n_epochs"], lr=config["learning_rate"], gamma=config["gamma"],
                  lambda_=config["gae_lambda"], clip_param=config["clip_range"], entropy_coeff=config["ent_coef"],
                  vf_loss_coeff=config["vf_coef"], grad_clip=config["max_grad_norm"], grad_clip_by="global_norm",
                  use_kl_loss=False)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=net, fcnet_activation="tanh", vf_share_layers=False))
        .debugging(seed=seed)
    )


def train_rllib(
    config: dict[str, Any],
    run_dir: str | Path,
    seed: int = 0,
    *,
    total_timesteps: int | None = None,
    env_runners: int | None = None,
    progress_bar: bool = True,
    verbose: int = 1,
) -> Path:
    """Train RLlib's PPO with ``config`` (:func:`load_rllib_hyperparams`) and write the run folder.

    Args:
        config: the hyperparameters.
        run_dir: the run folder (``rllib_module/``, ``config.yml``).
        seed: RLlib's seed.
        total_timesteps: the budget instead of ``n_timesteps`` (whole training iterations are run).
        env_runners: the number of env runners instead of the file's (0: sample in this process).
        progress_bar: a progress bar over the sampled steps.
        verbose: 1 prints a line per training iteration's mean episode return.

    Returns:
        The run folder.
    """
    _require_rllib()
    import ray
    import torch
    from ray.tune.registry import register_env
    from tqdm import tqdm

    config = dict(config)
    if env_runners is not None:
        config["env_runners"] = whole_hyperparameter(env_runners, "env_runners", minimum=0)
    budget = whole_hyperparameter(config["n_timesteps"] if total_timesteps is None else total_timesteps,
                                  "n_timesteps" if total_timesteps is None else "total_timesteps")
    from agents.train import make_staging, move_run_into_place

    run_dir = check_output_folder(run_dir)  # (before Ray starts)
    run_dir.mkdir(parents=True, exist_ok=True)
    # as the sb3 engine's: the run is written into a staging folder and moved into place once it
    # has trained, replacing an earlier run's files (of either engine), which would not load beside it
    staging = make_staging(run_dir, verbose)
    threads = int(config.get("torch_threads", 1))
    torch.set_num_threads(threads)
    started = not ray.is_initialized()
    if started:  # a local instance: one CPU per env runner, no dashboard; token authentication stays on
        ray.init(address="local", num_cpus=max(config["env_runners"], 1), include_dashboard=False, log_to_driver=verbose > 1,
                 runtime_env={"env_vars": {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
                                           "NUMBA_NUM_THREADS": "1"}})
    register_env(_ENV_NAME, make_guided_vector_env)
    algo = _algorithm_config(config, seed).build_algo()
    try:
        start = time.perf_counter()
        sampled, returns = 0, []
        with tqdm(total=budget, unit="step", desc="RLlib PPO", disable=not progress_bar, dynamic_ncols=True) as bar:
            while sampled < budget:
                result = algo.train()
                now = int(result.get("num_env_steps_sampled_lifetime", sampled))
                bar.update(now - sampled)
                sampled = now
                episode_return = result.get("env_runners", {}).get("episode_return_mean", math.nan)
                finished = episode_return is not None and math.isfinite(episode_return)
                if finished:
                    returns.append(round(float(episode_return), 3))
                if verbose:  # (RLlib's mean is NaN, or absent, while no episode has ended)
                    tqdm.write(f"  {sampled:>9d} steps: " + (f"mean episode return {episode_return:.2f}" if finished
                                                              else "no episode has finished yet"))
        wall = time.perf_counter() - start
        algo.get_module().save_to_path(str((staging / MODULE_DIR).resolve()))
    finally:
        algo.stop()
        if started:
            ray.shutdown()
    record = dict(config, seed=seed, n_timesteps=budget, trained_timesteps=sampled, wall_time_s=round(wall, 1),
                  steps_per_s=round(sampled / wall, 1), normalize={"norm_obs": False}, observed_obstacles=_slots(config),
                  episode_return_mean=returns, versions=_versions())
    (staging / "config.yml").write_text(yaml.safe_dump(record, sort_keys=False))
    move_run_into_place(staging, run_dir, verbose)
    return run_dir


def _slots(config: dict[str, Any]) -> int:
    import drone_rad_env

    return drone_rad_env.DroneRadConfig.from_keywords(**(config.get("env_kwargs") or {})).observed_obstacles


def _versions() -> dict[str, str]:
    import gymnasium
    import numba
    import ray
    import torch

    import drone_rad_env

    return {"drone-rad": str(drone_rad_env.__version__), "gymnasium": gymnasium.__version__, "numba": numba.__version__,
            "numpy": np.__version__, "ray": ray.__version__, "torch": str(torch.__version__)}


class RLlibPolicy:
    """A trained RLlib RLModule behind stable-baselines3's ``predict``, over the features it was trained on.

    Args:
        path: the RLModule checkpoint (a run folder's ``rllib_module/``).

    Raises:
        ValueError: RLlib is not installed, or the folder is not a loadable RLModule.
    """

    def __init__(self, path: str | Path):
        _require_rllib()
        import torch
        from ray.rllib.core.rl_module.rl_module import RLModule

        path = Path(path)
        if not (path / "metadata.json").exists():
            raise ValueError(f"{path} is not an RLlib RLModule checkpoint (it has no metadata.json)")
        try:
            self.module = RLModule.from_checkpoint(str(path.resolve()))
        except Exception as e:  # a damaged checkpoint fails in many ways inside RLlib and torch; each is this folder's fault
            raise ValueError(f"{path} cannot be loaded as an RLlib RLModule: {type(e).__name__}: {e}") from None
        self.module.eval()
        self.observation_space, self.action_space = self.module.observation_space, self.module.action_space
        self._torch = torch
        self._rng = np.random.default_rng()

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Commands ``[n, 2]`` in ``[-1, 1]`` for observations ``[n, D]``: the Gaussian's mean, or a draw from it."""
        torch = self._torch
        with torch.no_grad():
            out = self.module.forward_inference({"obs": torch.as_tensor(np.asarray(observation, dtype=np.float32))})
        inputs = out["action_dist_inputs"].numpy().astype(np.float64)
        mean, log_std = np.split(inputs, 2, axis=-1)
        action = mean if deterministic else mean + np.exp(log_std) * self._rng.standard_normal(mean.shape)
        return np.clip(action, self.action_space.low, self.action_space.high).astype(np.float32), state
