"""The PPO agent: its action layer, training, the shipped checkpoint; and the evaluation home.

    import gymnasium as gym
    import drone_rad_env
    from agents import PPOAgent
    env = gym.make("DroneRad-v7")
    agent = PPOAgent.load(env)            # the shipped checkpoint
    action, _ = agent.predict(obs)        # stable-baselines3's predict, like the experts

The names below are imported on first use (PEP 562), so that ``import agents.evaluation`` and
``drone-rad --version`` do not load PyTorch and stable-baselines3.
"""

import importlib
import importlib.util
from pathlib import Path

import drone_rad_env
from drone_rad_env.caching import refresh_stale_kernels

# numba's cache, kept honest: the agent's kernels call the experts' and the environment's
refresh_stale_kernels(Path(__file__).parent, below=(Path(drone_rad_env.__file__).parent,
                                                    Path(importlib.util.find_spec("baselines").origin).parent))

__all__ = ["SHIPPED_CHECKPOINT", "GoalLayer", "GuidanceLayer", "GuidanceSettings", "GuidanceVectorWrapper", "GuidanceWrapper",
           "PPOAgent", "make_layer"]

_HOMES = {
    "SHIPPED_CHECKPOINT": "agents.agent",
    "PPOAgent": "agents.agent",
    "GoalLayer": "agents.guidance",
    "GuidanceLayer": "agents.guidance",
    "make_layer": "agents.guidance",
    "GuidanceSettings": "agents.guidance",
    "GuidanceVectorWrapper": "agents.guidance",
    "GuidanceWrapper": "agents.guidance",
}


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *__all__])
