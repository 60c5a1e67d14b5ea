"""DroneRad: a Gymnasium benchmark for drone-based radioactive source search.

Importing the package registers ``DroneRad-v7`` and one id per difficulty tier::

    import gymnasium as gym
    import drone_rad_env

    env = gym.make("DroneRad-v7")                      # or gym.make("DroneRad-v7", tier="weak")
    envs = gym.make_vec("DroneRad-v7", num_envs=64)    # natively batched
"""

from pathlib import Path

from gymnasium.envs.registration import register

from drone_rad_env.caching import refresh_stale_kernels

refresh_stale_kernels(Path(__file__).parent)  # before any kernel runs: numba's cache does not see a changed callee

from drone_rad_env import belief, radiation
from drone_rad_env.belief import BeliefSettings, SourceEstimate, estimate_source, estimate_sources
from drone_rad_env.config import TIERS, DroneRadConfig
from drone_rad_env.dynamics import PlanarQuadrotor, QuadrotorParams
from drone_rad_env.envs import DroneRadEnv, DroneRadVectorEnv
from drone_rad_env.interface import EnvView, Frame, KnownScene, Posterior
from drone_rad_env.observation import ObservationLayout
from drone_rad_env.scenarios import PRESETS, Arena, Obstacle, Scenario, ScenarioGenerator, make_preset
from drone_rad_env.task import REWARD_TERMS, RewardWeights

__all__ = [
    "ENV_IDS",
    "TIER_IDS",
    "TIERS",
    "Arena",
    "BeliefSettings",
    "DroneRadConfig",
    "DroneRadEnv",
    "DroneRadVectorEnv",
    "EnvView",
    "Frame",
    "KnownScene",
    "Obstacle",
    "ObservationLayout",
    "PRESETS",
    "PlanarQuadrotor",
    "Posterior",
    "QuadrotorParams",
    "REWARD_TERMS",
    "RewardWeights",
    "Scenario",
    "ScenarioGenerator",
    "SourceEstimate",
    "belief",
    "estimate_source",
    "estimate_sources",
    "make_preset",
    "radiation",
]

__version__ = "0.3.0.dev0"

TIER_IDS = {tier: f"DroneRad-{tier.capitalize()}-v7" for tier in TIERS if tier != "default"}
"""The registered id of each non-default tier (``DroneRad-Weak-v7`` ...)."""
ENV_IDS = ("DroneRad-v7", *TIER_IDS.values())
"""The registered environment ids."""

_MAX_STEPS = DroneRadConfig().max_episode_steps
register(
    id="DroneRad-v7",
    entry_point="drone_rad_env.envs:DroneRadEnv",
    vector_entry_point="drone_rad_env.envs:DroneRadVectorEnv",
    max_episode_steps=_MAX_STEPS,
)
for _tier, _id in TIER_IDS.items():
    register(
        id=_id,
        entry_point="drone_rad_env.envs:DroneRadEnv",
        vector_entry_point="drone_rad_env.envs:DroneRadVectorEnv",
        max_episode_steps=_MAX_STEPS,
        kwargs={"tier": _tier},
    )
