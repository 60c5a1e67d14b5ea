"""DroneRad: a Gymnasium benchmark for drone-based radioactive source search.

Importing the package registers ``DroneRad-v0``::

    import gymnasium as gym
    import drone_rad_env

    env = gym.make("DroneRad-v0")
    envs = gym.make_vec("DroneRad-v0", num_envs=64)  # natively batched
"""

from gymnasium.envs.registration import register

from drone_rad_env import estimation, radiation
from drone_rad_env.dynamics import PlanarQuadrotor, QuadrotorParams
from drone_rad_env.envs import DroneRadEnv, DroneRadVectorEnv
from drone_rad_env.estimation import SourceEstimate, estimate_source, estimate_sources
from drone_rad_env.observation import ObservationLayout
from drone_rad_env.scenarios import PRESETS, Arena, Obstacle, Scenario, ScenarioGenerator, make_preset
from drone_rad_env.simulation import RewardWeights, SimulationConfig

__all__ = [
    "ENV_IDS",
    "Arena",
    "DroneRadEnv",
    "DroneRadVectorEnv",
    "Obstacle",
    "ObservationLayout",
    "PRESETS",
    "PlanarQuadrotor",
    "QuadrotorParams",
    "RewardWeights",
    "Scenario",
    "ScenarioGenerator",
    "SimulationConfig",
    "SourceEstimate",
    "estimate_source",
    "estimate_sources",
    "estimation",
    "make_preset",
    "radiation",
]

__version__ = "0.1.0"

ENV_IDS = ("DroneRad-v0",)
"""The registered environment ids."""

register(
    id="DroneRad-v0",
    entry_point="drone_rad_env.envs:DroneRadEnv",
    vector_entry_point="drone_rad_env.envs:DroneRadVectorEnv",
    max_episode_steps=300,
)
