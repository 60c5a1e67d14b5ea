"""The paper's experts, PD and iLQR, driven by the Levenberg-Marquardt estimate in Algorithm 1.

Both are policies with stable-baselines3's ``predict`` interface::

    from stable_baselines3.common.evaluation import evaluate_policy
    from baselines import ILQRExpert
    evaluate_policy(ILQRExpert(env), env, n_eval_episodes=10)
"""

from baselines.pd import PDGains, attitude_loop, pd_control, position_loop
from baselines.ilqr import ILQRResult, ILQRSettings
from baselines.ilqr_expert import ILQRExpert
from baselines.pd_expert import PDExpert
from baselines.replanning import ReplanningExpert

__all__ = ["ILQRExpert", "ILQRResult", "ILQRSettings", "PDExpert", "PDGains", "ReplanningExpert", "attitude_loop", "pd_control", "position_loop"]
