"""The PPO agent: its action layer, training, the shipped checkpoint and the benchmark suite.

    import gymnasium as gym
    import drone_rad_env
    from agents import PPOAgent
    env = gym.make("DroneRad-v0")
    agent = PPOAgent.load(env)            # the shipped checkpoint
    action, _ = agent.predict(obs)        # stable-baselines3's predict, like the experts
"""

from agents.agent import SHIPPED_CHECKPOINT, PPOAgent
from agents.guidance import GuidanceLayer, GuidanceSettings, GuidanceVectorWrapper, GuidanceWrapper

__all__ = ["SHIPPED_CHECKPOINT", "GuidanceLayer", "GuidanceSettings", "GuidanceVectorWrapper", "GuidanceWrapper", "PPOAgent"]
