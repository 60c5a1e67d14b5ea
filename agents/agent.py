"""The trained agent as a policy over the environment's own actions, and its checkpoint.

:class:`PPOAgent` normalises the observation with the statistics saved at training, asks the
policy for a command, and turns the command into thrust and moment with the action layer its
run names (:mod:`agents.guidance`: the goal layer, whose command moves an expert's goal
at each reading, or the acceleration layer). Its ``predict`` has the experts' signature, so
``evaluate_policy`` and the benchmark run all of them the same way, in the same environment.

A checkpoint is a run folder of ``drone-rad train``: ``model.zip`` (the stable-baselines3 model),
``normalizer.npz`` (the observation normaliser's statistics as plain arrays) and ``config.yml``
(what ran). Loading checks every file before anything runs and refuses a missing or damaged one
with a ``ValueError`` that names it. ``model.zip`` is stable-baselines3's format, which unpickles
parts of itself: load model files only from sources you trust. A run of
``drone-rad train --engine rllib`` holds ``rllib_module/`` (an RLlib RLModule, also unpickled
when loaded) in place of ``model.zip`` and no normaliser (:mod:`agents.rllib`).
"""

from __future__ import annotations

import os
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.files import mixture_shares, read_yaml
from drone_rad_env import ENV_IDS, DroneRadConfig
from drone_rad_env.config import POLICY_FIELDS
from drone_rad_env.observation import EPISODE_START
from agents.guidance import GoalLayer, GuidanceLayer, GuidanceSettings, make_layer

__all__ = ["SHIPPED_CHECKPOINT", "PPOAgent", "Normalizer", "checkpoint_files", "loaded_files", "read_run_config", "RUN_FILES",
           "policy_features"]

SHIPPED_CHECKPOINT = Path(__file__).with_name("checkpoints") / "ppo_dronerad"
"""The checkpoint that ships with the package: ``model.zip``, ``normalizer.npz``, ``config.yml``."""

RUN_FILES = ("model.zip", "normalizer.npz", "config.yml")
"""The files of a run folder."""

BELIEF_FREE = ("estimate_", "credible_radius", "mode_mass", "second_mode_", "entropy")
"""Prefixes of the features a belief-free policy does not see (the belief's output)."""

_CONFIG_KEYS = {
    "env_id", "algorithm", "observation", "n_timesteps", "n_envs", "torch_threads", "numba_threads", "policy",
    "policy_kwargs", "n_steps", "batch_size", "n_epochs", "learning_rate", "gamma", "gae_lambda", "clip_range",
    "ent_coef", "vf_coef", "max_grad_norm", "normalize", "env_kwargs", "mixture", "guidance", "eval", "seed",
    "observed_obstacles", "trained_timesteps", "wall_time_s", "env_runners", "envs_per_runner", "rollout_fragment_length",
    "minibatch_size", "episode_return_mean", "steps_per_s", "eval_success_rate", "eval_timesteps", "final_success_rate",
    "versions",
}
"""Every key a run's ``config.yml`` may hold."""

_RECORDED_KEYS = ("seed", "observed_obstacles", "trained_timesteps", "versions")
"""The keys every run's ``config.yml`` holds (``drone-rad train`` writes them with either engine): a
file without them is cut short or not a run's, and the defaults it would fall back on (the action
layer among them) need not be the ones the policy was trained with."""


def policy_features(layout, observation: str = "all") -> np.ndarray:
    """The observation columns a policy reads: every one (``"all"``), or all but the belief's output
    (``"belief_free"``: the drone's state, the readings, the obstacles and time)."""
    if observation == "all":
        return np.arange(layout.size)
    if observation == "belief_free":
        return np.array([i for i, f in enumerate(layout.features) if not f[0].startswith(BELIEF_FREE)])
    raise ValueError(f"observation must be 'all' or 'belief_free', got {observation!r}")


def normalize_settings(config: dict[str, Any]) -> dict[str, Any]:
    """The ``normalize`` section of a run's configuration with its defaults (``norm_obs`` and
    ``norm_reward`` true, ``clip_obs`` 10), checked: training and loading read it alike, so a run
    that trains is a run that loads. A string such as ``"no"`` would be true to VecNormalize."""
    normalize = config.get("normalize", {})
    normalize = {} if normalize is None else normalize
    if not isinstance(normalize, dict):
        raise ValueError(f"'normalize' must be a mapping (norm_obs, norm_reward, clip_obs), got {normalize!r}")
    unknown = sorted(map(str, set(normalize) - {"norm_obs", "norm_reward", "clip_obs"}))
    if unknown:
        raise ValueError(f"normalize has unknown keys {unknown}; its keys are norm_obs, norm_reward and clip_obs")
    settings = {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0, **normalize}
    for name in ("norm_obs", "norm_reward"):
        if not isinstance(settings[name], bool):
            raise ValueError(f"normalize.{name} must be true or false, got {settings[name]!r}")
    clip = settings["clip_obs"]
    if isinstance(clip, bool) or not isinstance(clip, (int, float)) or not clip > 0 or not np.isfinite(clip):
        raise ValueError(f"normalize.clip_obs must be a positive number, got {clip!r}")
    return settings


@dataclass(frozen=True)
class Normalizer:
    """The observation normaliser's statistics: ``clip((obs - mean) / sqrt(var + epsilon), -clip, clip)``."""

    mean: np.ndarray
    var: np.ndarray
    clip: float
    epsilon: float

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        scaled = (np.asarray(observation, dtype=np.float64) - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(scaled, -self.clip, self.clip).astype(np.float32)

    def save(self, path: Path) -> None:
        np.savez(path, mean=self.mean, var=self.var, clip=np.float64(self.clip), epsilon=np.float64(self.epsilon))

    @classmethod
    def load(cls, path: Path, size: int) -> Normalizer:
        """The statistics in ``path`` for inputs of ``size`` features (plain arrays only: nothing is unpickled)."""
        try:
            with open(path, "rb") as file, np.load(file, allow_pickle=False) as data:  # our handle: closed on every error
                arrays = {name: np.array(data[name], dtype=np.float64) for name in ("mean", "var", "clip", "epsilon")}
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
            raise ValueError(f"{path} is not a normaliser's statistics (mean, var, clip, epsilon): {e}") from None
        if arrays["mean"].shape != (size,) or arrays["var"].shape != (size,):
            raise ValueError(f"{path} holds statistics of {arrays['mean'].shape} and {arrays['var'].shape} features "
                             f"(mean and var), the policy reads {size}")
        for name in ("clip", "epsilon"):
            if arrays[name].shape != ():
                raise ValueError(f"{path}: {name} must be one number, got an array of shape {arrays[name].shape}")
        if not all(np.isfinite(a).all() for a in arrays.values()) or (arrays["var"] < 0).any():
            raise ValueError(f"{path} holds non-finite or negative statistics")
        clip, epsilon = float(arrays["clip"]), float(arrays["epsilon"])
        if clip <= 0 or epsilon < 0:
            raise ValueError(f"{path}: clip must be positive and epsilon non-negative, got clip={clip!r}, epsilon={epsilon!r}")
        if (arrays["var"] + epsilon <= 0).any():  # the scale sqrt(var + epsilon) divides the observations
            raise ValueError(f"{path}: var + epsilon must be positive for every feature (epsilon={epsilon!r} and a zero "
                             "variance leave a feature without a scale)")
        return cls(arrays["mean"], arrays["var"], clip, epsilon)


def read_run_config(path: Path) -> dict[str, Any]:
    """A run's ``config.yml`` as a dict, or a ``ValueError`` naming the file and what is wrong."""
    config = read_yaml(path)
    if not isinstance(config, dict):
        raise ValueError(f"{path} must hold a mapping of settings, got {type(config).__name__}")
    unknown = sorted(set(config) - _CONFIG_KEYS)
    if unknown:
        raise ValueError(f"{path} has unknown keys {unknown}")
    missing = [key for key in _RECORDED_KEYS if key not in config]
    if missing:
        raise ValueError(f"{path} lacks {missing}, which every run records: the file is cut short or not a run's "
                         "(`drone-rad train` writes it)")
    return config


def checkpoint_files(path: Path) -> tuple[Path, Path, Path]:
    """``(run folder, model, normaliser)`` of a checkpoint given as a run folder, its
    ``model.zip``, or one of its training checkpoints (``RUN/checkpoints/model_<N>_steps.zip``,
    whose statistics ``model_normalizer_<N>_steps.npz`` lie beside it and whose config is the run's)."""
    if path.suffix != ".zip":
        return path, path / "model.zip", path / "normalizer.npz"
    match = re.fullmatch(r"model_(\d+)_steps\.zip", path.name)
    if path.parent.name == "checkpoints" and match:
        return path.parent.parent, path, path.with_name(f"model_normalizer_{match.group(1)}_steps.npz")
    return path.parent, path, path.parent / "normalizer.npz"


def loaded_files(checkpoint: Path) -> dict[str, Path]:
    """Every file of a checkpoint that :meth:`PPOAgent.load` reads, by its path relative to the run
    folder, sorted: ``config.yml``, and the model and normaliser (those present) or, for an RLlib
    run (``algorithm: RLlibPPO``), every file under ``rllib_module/``; what identifies the model."""
    folder, model, normalizer = checkpoint_files(Path(checkpoint))
    config_path = folder / "config.yml"
    config = read_yaml(config_path) if config_path.is_file() else None
    algorithm = config.get("algorithm", "PPO") if isinstance(config, dict) else "PPO"
    files = [config_path]
    if algorithm == "RLlibPPO":
        files += [path for path in (folder / "rllib_module").rglob("*") if path.is_file()]
    else:
        files += [model, normalizer]
    return {path.relative_to(folder).as_posix(): path for path in sorted(files) if path.is_file()}


def _check_trained_environment(config: dict[str, Any], config_path: Path, env_config: DroneRadConfig) -> None:
    """A ``ValueError`` where a run was trained on another environment than ``env_config``'s: an id
    of another version (its observations or dynamics differ: the README's Version History), or
    keywords (``env_kwargs`` and each mixture group's) that differ from it in a setting a policy
    flies by (:data:`~drone_rad_env.config.POLICY_FIELDS`). Scene settings (tier, strength,
    obstacles ...) may differ: a policy is flown on other conditions than it was trained on."""
    env_id = config.get("env_id")
    if env_id is not None and env_id not in ENV_IDS:
        raise ValueError(f"{config_path}: the run was trained on {env_id!r}, not one of this version's environments "
                         f"{list(ENV_IDS)}: its observations or dynamics differ (the README's Version History); "
                         "train it again")
    common = config.get("env_kwargs") or {}
    groups = [m.get("keywords") or {} for m in config.get("mixture") or [] if isinstance(m, dict)] or [{}]
    for keywords in groups:
        if not (isinstance(common, dict) and isinstance(keywords, dict)):
            raise ValueError(f"{config_path}: env_kwargs and each mixture group's keywords must be mappings")
        try:
            trained = DroneRadConfig.from_keywords(**{**common, **keywords})
        except ValueError as e:
            raise ValueError(f"{config_path}: its environment keywords make no environment: {e}") from None
        for name in POLICY_FIELDS:
            if getattr(trained, name) != getattr(env_config, name):
                raise ValueError(f"{config_path}: the policy was trained with {name}={getattr(trained, name)!r}, the "
                                 f"environment has {name}={getattr(env_config, name)!r}: make the environment with the "
                                 "run's settings, or train on this one")


class PPOAgent:
    """A trained policy (PPO, or sb3-contrib's RecurrentPPO) with its normaliser and action layer.

    Args:
        model: the trained model (its actions are the action layer's commands).
        normalizer: the observation normaliser the model was trained with, or None.
        layer: the action layer.
        features: the observation columns the policy reads (:func:`policy_features`).
    """

    def __init__(self, model, normalizer: Normalizer | None, layer: GuidanceLayer | GoalLayer, features: np.ndarray):
        self.model, self.normalizer, self.layer, self.features = model, normalizer, layer, features
        self.recurrent = hasattr(getattr(model, "policy", None), "lstm_actor")
        self._lstm_state = None
        self._batch = 0
        self._last: tuple[np.ndarray, np.ndarray, bool] | None = None  # the last batch acted on, its actions

    @classmethod
    def load(cls, env, checkpoint: str | Path = SHIPPED_CHECKPOINT) -> PPOAgent:
        """Load a run folder (or the shipped checkpoint) for ``env``, checking every file and that it fits the env.

        Raises:
            ValueError: a file of the run is missing, damaged or does not fit the environment
                (the message names it and says what is wrong).
            TypeError: ``checkpoint`` is not a path.
        """
        if not isinstance(checkpoint, (str, os.PathLike)):
            raise TypeError(f"checkpoint must be a path (a str or a Path) to a run folder, got {type(checkpoint).__name__}")
        folder, model_file, normalizer_file = checkpoint_files(Path(checkpoint))
        if not folder.is_dir():
            raise ValueError(f"{folder} is not a run folder of `drone-rad train` (it holds {', '.join(RUN_FILES)})")
        config_path = folder / "config.yml"
        if not config_path.exists():
            raise ValueError(f"{folder} has no config.yml; a checkpoint is a run folder of `drone-rad train`")
        config = read_run_config(config_path)
        try:
            guidance = GuidanceSettings.from_mapping(config.get("guidance"))
        except ValueError as e:
            raise ValueError(f"{config_path}: {e}") from None
        if guidance.layer == "goal" and config.get("algorithm", "PPO") != "PPO":
            raise ValueError(f"{config_path}: the goal layer is trained a decision per reading, which only a PPO run does "
                             f"(algorithm: PPO), got {config.get('algorithm')!r}")
        layer = make_layer(env, guidance)
        slots = config.get("observed_obstacles", layer.layout.observed_obstacles)
        if isinstance(slots, bool) or not isinstance(slots, int) or slots < 0:
            raise ValueError(f"{config_path}: observed_obstacles must be the whole number of obstacle slots the policy "
                             f"was trained with (0 or more), got {slots!r}")
        if slots != layer.layout.observed_obstacles:
            raise ValueError(f"{folder} was trained with observed_obstacles={slots}, the environment observes "
                             f"{layer.layout.observed_obstacles}: make the environment with observed_obstacles={slots}")
        try:
            mixture_shares(config.get("mixture"))  # (as training checked it)
        except ValueError as e:
            raise ValueError(f"{config_path}: {e}") from None
        _check_trained_environment(config, config_path, layer.config)
        try:
            features = policy_features(layer.layout, config.get("observation", "all"))
        except ValueError as e:
            raise ValueError(f"{config_path}: {e}") from None
        try:
            normalize = normalize_settings(config)
        except ValueError as e:
            raise ValueError(f"{config_path}: {e}") from None
        normalizer = None
        if not normalize["norm_obs"] and normalizer_file.exists():
            raise ValueError(f"{normalizer_file} is there, but its run's config.yml says the policy was trained on raw "
                             "observations (normalize.norm_obs: false): one of the two is not this run's")
        if normalize["norm_obs"]:
            if not normalizer_file.exists():
                raise ValueError(f"{normalizer_file} is missing, but its run's config.yml says the policy was trained on "
                                 "normalised observations: without the statistics it would act on the wrong inputs")
            normalizer = Normalizer.load(normalizer_file, len(features))
        algorithm = config.get("algorithm", "PPO")
        model_path = folder / "rllib_module" if algorithm == "RLlibPPO" else model_file
        model = _load_model(model_path, algorithm)
        expected = (len(features),)
        if model.observation_space.shape != expected:
            raise ValueError(
                f"{model_path} was trained on observations of shape {model.observation_space.shape}, but the "
                f"environment gives {expected} (observed_obstacles={layer.layout.observed_obstacles}; train with the same slots)"
            )
        if model.action_space.shape != (2,):
            raise ValueError(f"{model_path} acts in {model.action_space}, the action layer needs commands of shape (2,)")
        return cls(model, normalizer, layer, features)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Environment actions ``[n, 2]`` (or ``[2]``) for observations ``[n, D]`` (or ``[D]``).

        The batch of observations it last acted on, given again whole (a second call on one
        step), gets the same actions again: the recurrent memory, the expert's plan and the
        shield do not advance. (A batch that repeats some rows and not others is a new one.)

        Raises:
            ValueError: the observation is not the environment's own (a wrong shape, a non-finite
                value, or an observation wrapper's output).
        """
        single = np.ndim(observation) == 1
        batch = self.layer.layout.check(observation)
        if self._last is not None and self._last[2] == deterministic and np.array_equal(self._last[0], batch):
            action = self._last[1].copy()
            return (action[0] if single else action), state
        action = self._act(batch, deterministic)
        self._last = (batch.copy(), action.copy(), deterministic)
        return (action[0] if single else action), state

    def _act(self, batch: np.ndarray, deterministic: bool) -> np.ndarray:
        """:meth:`predict` of a checked batch of new observations."""
        inputs = batch[:, self.features]
        if self.normalizer is not None:
            inputs = self.normalizer(inputs)
        inputs = inputs.astype(np.float32)
        if self.recurrent:
            starts = self.layer.layout.decode(batch).time_left >= EPISODE_START
            if len(batch) != self._batch:
                self._lstm_state, self._batch, starts = [None] * len(batch), len(batch), np.ones(len(batch), dtype=bool)
            command = np.empty((len(batch), 2), dtype=np.float32)
            for i in range(len(batch)):  # alone, as _infer says why, each row with its own memory
                row, self._lstm_state[i] = self.model.predict(inputs[i : i + 1], state=self._lstm_state[i],
                                                              episode_start=starts[i : i + 1], deterministic=deterministic)
                command[i] = row[0]
        elif isinstance(self.layer, GoalLayer):
            def command(due):  # the goal layer reads commands only where a row replans: inferred then, there alone
                return self._infer(inputs, due, deterministic)
        else:
            command = self._infer(inputs, np.ones(len(batch), dtype=bool), deterministic)
        return self.layer.act(batch, command)

    def _infer(self, inputs: np.ndarray, rows: np.ndarray, deterministic: bool) -> np.ndarray:
        """The model's commands ``[n, 2]`` for the ``rows`` (a boolean mask) of ``inputs``, zeros
        elsewhere, each row inferred alone.

        torch's batched products round differently with the batch's size (in the seventh digit),
        and a flight amplifies that: inferred together, a scene's flight would depend on how many
        others share its batch (the suite's chunk size, a Ray shard, ``--episodes``). Alone, it
        does not.
        """
        commands = np.zeros((len(inputs), 2), dtype=np.float32)
        for i in np.flatnonzero(rows):
            commands[i] = self.model.predict(inputs[i : i + 1], deterministic=deterministic)[0][0]
        return commands


def sb3_algorithm(name: str):
    """The stable-baselines3 (or sb3-contrib) class of a run's ``algorithm``: ``PPO`` or ``RecurrentPPO``."""
    if name == "PPO":
        from stable_baselines3 import PPO

        return PPO
    if name == "RecurrentPPO":
        try:
            from sb3_contrib import RecurrentPPO
        except ImportError:
            raise ValueError('the RecurrentPPO agent needs sb3-contrib: pip install "drone-rad[contrib]"') from None
        return RecurrentPPO
    raise ValueError(f"algorithm must be 'PPO' or 'RecurrentPPO' (or 'RLlibPPO' for an RLlib run), got {name!r}")


def _load_model(path: Path, algorithm: str):
    """The model in ``path`` (stable-baselines3's, or an RLlib RLModule's folder), or a ``ValueError`` naming it."""
    if algorithm == "RLlibPPO":
        if not path.is_dir():
            raise ValueError(f"{path.parent} has no {path.name}/; an RLlib run folder of `drone-rad train --engine rllib` holds one")
        from agents.rllib import RLlibPolicy

        return RLlibPolicy(path)
    if not path.exists():
        raise ValueError(f"{path.parent} has no model.zip; a checkpoint is a run folder of `drone-rad train`")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path} is not a zip archive (truncated or not a stable-baselines3 model)")
    try:
        algorithm_class = sb3_algorithm(algorithm)
    except ValueError as e:
        raise ValueError(f"{path.parent / 'config.yml'}: {e}") from None
    try:
        return algorithm_class.load(path, device="cpu")
    except Exception as e:  # a damaged archive fails in many ways inside SB3 and torch; each is this file's fault
        raise ValueError(f"{path} cannot be loaded as a {algorithm} model: {type(e).__name__}: {e}") from None

