"""The trained PPO agent as a policy over the environment's own actions.

:class:`PPOAgent` normalises the observation with the saved ``VecNormalize`` statistics, asks
the PPO policy for an acceleration command, and turns the command into thrust and moment with
the action layer (:mod:`agents.guidance`). Its ``predict`` has the experts' signature, so
``evaluate_policy`` and the comparison run all three the same way, in the same environment.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import yaml
from gymnasium import spaces
from stable_baselines3 import PPO

from agents.guidance import GuidanceLayer, GuidanceSettings
from baselines.replanning import env_description

__all__ = ["SHIPPED_CHECKPOINT", "PPOAgent"]

SHIPPED_CHECKPOINT = Path(__file__).with_name("checkpoints") / "ppo_dronerad"
"""The checkpoint that ships with the package: ``model.zip``, ``vecnormalize.pkl``, ``config.yml``."""


class PPOAgent:
    """PPO guidance policy + action layer, acting in a DroneRad environment.

    Args:
        model: the trained PPO model (its actions are the action layer's commands).
        normalizer: the ``VecNormalize`` whose observation statistics the model was trained with,
            or None.
        layer: the action layer.
    """

    def __init__(self, model: PPO, normalizer, layer: GuidanceLayer):
        self.model, self.normalizer, self.layer = model, normalizer, layer

    @classmethod
    def load(cls, env, checkpoint: str | Path = SHIPPED_CHECKPOINT) -> PPOAgent:
        """Load a run folder (or the shipped checkpoint) for ``env``, checking that it fits the env.

        Raises:
            ValueError: the folder lacks a file, or the model's observation or action space does
                not match the environment's.
        """
        folder = Path(checkpoint)
        if folder.suffix == ".zip":
            folder = folder.parent
        model_path = folder / "model.zip"
        if not model_path.exists():
            raise ValueError(f"no model.zip in {folder}; a checkpoint is a run folder of `drone-rad train`")
        config, layout = env_description(env)
        observation_space, action_space = layout.space(), spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        model = PPO.load(model_path, device="cpu")
        if model.observation_space.shape != observation_space.shape or not (
            np.array_equal(model.observation_space.low, observation_space.low)
            and np.array_equal(model.observation_space.high, observation_space.high)
        ):
            raise ValueError(
                f"the checkpoint {folder} was trained on observations of shape {model.observation_space.shape}, "
                f"but the environment gives {observation_space.shape} (is max_obstacles the same?)"
            )
        if model.action_space.shape != action_space.shape:
            raise ValueError(f"the checkpoint {folder} acts in {model.action_space}, the environment needs {action_space}")
        normalizer = None
        if (folder / "vecnormalize.pkl").exists():
            with open(folder / "vecnormalize.pkl", "rb") as f:
                normalizer = pickle.load(f)  # VecNormalize pickles its statistics without its env
        guidance = {}
        if (folder / "config.yml").exists():
            with open(folder / "config.yml") as f:
                guidance = (yaml.safe_load(f) or {}).get("guidance", {})
        return cls(model, normalizer, GuidanceLayer(env, GuidanceSettings(**guidance)))

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Environment actions ``[n, 2]`` (or ``[2]``) for observations ``[n, D]`` (or ``[D]``)."""
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        policy_input = self.normalizer.normalize_obs(batch) if self.normalizer is not None else batch
        command, _ = self.model.predict(policy_input, deterministic=deterministic)
        action = self.layer.act(batch, command)
        return (action[0] if single else action), state
