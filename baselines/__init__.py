"""The experts: the paper's PD and iLQR in its replanning loop (Algorithm 1), the information-seeking expert and the oracle.

Each is a policy with stable-baselines3's ``predict`` interface::

    from stable_baselines3.common.evaluation import evaluate_policy
    from baselines import ILQRExpert
    evaluate_policy(ILQRExpert(env), env, n_eval_episodes=10)

The planner itself is ``baselines.ilqr.ilqr`` (not re-exported here, where the name would hide
the module ``baselines.ilqr``); its initial guesses are in ``baselines.guesses``.
"""

from pathlib import Path

import drone_rad_env
from drone_rad_env.caching import refresh_stale_kernels

refresh_stale_kernels(Path(__file__).parent, below=(Path(drone_rad_env.__file__).parent,))  # numba's cache, kept honest

from baselines.pd import PDGains, attitude_loop, pd_control, position_loop
from baselines.guesses import replan_guesses
from baselines.ilqr import PRESETS, CostWeights, ILQRSettings, ILQRSolution, PaperCost, QuadrotorDynamics, SolverOptions
from baselines.ilqr_expert import ILQRExpert
from baselines.info_expert import InfoExpert, OracleExpert
from baselines.pd_expert import PDExpert
from baselines.replanning import ReplanningExpert

__all__ = [
    "PRESETS",
    "CostWeights",
    "ILQRExpert",
    "ILQRSettings",
    "ILQRSolution",
    "InfoExpert",
    "OracleExpert",
    "PDExpert",
    "PDGains",
    "PaperCost",
    "QuadrotorDynamics",
    "ReplanningExpert",
    "SolverOptions",
    "attitude_loop",
    "pd_control",
    "position_loop",
    "replan_guesses",
]
