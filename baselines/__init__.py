"""The paper's experts, PD and iLQR, driven by the Levenberg-Marquardt estimate in Algorithm 1.

Both are policies with stable-baselines3's ``predict`` interface::

    from stable_baselines3.common.evaluation import evaluate_policy
    from baselines import ILQRExpert
    evaluate_policy(ILQRExpert(env), env, n_eval_episodes=10)
"""

from baselines.pd import PDGains, pd_control
from baselines.pd_expert import PDExpert
from baselines.replanning import ReplanningExpert

__all__ = ["PDExpert", "PDGains", "ReplanningExpert", "pd_control"]
