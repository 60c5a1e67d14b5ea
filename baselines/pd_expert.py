"""The PD expert: the paper's PD law (eqs. 11-13) in the replanning loop of Algorithm 1."""

from __future__ import annotations

import numpy as np

from baselines.pd import PDGains, pd_control
from baselines.replanning import ReplanningExpert
from drone_rad_env.interface import Frame

__all__ = ["PDExpert"]


class PDExpert(ReplanningExpert):
    """Flies to the current goal with the PD law of :mod:`baselines.pd`.

    The "plan" of Algorithm 1 is the set point itself: the goal is held between readings and
    the PD law closes the loop at every control step. Like the paper's PD baseline it knows
    nothing of obstacles.

    Args:
        env: the DroneRad environment it will act in.
        gains: the PD gains.
        **kwargs: the replanning loop's settings (:class:`~baselines.replanning.ReplanningExpert`).

    Example:
        >>> import gymnasium as gym, drone_rad_env
        >>> from baselines import PDExpert
        >>> env = gym.make("DroneRad-v7", scenario="paper_open", noise="none")
        >>> expert = PDExpert(env)
        >>> obs, _ = env.reset(seed=0)
        >>> action, _ = expert.predict(obs)
        >>> action.shape
        (2,)
    """

    def __init__(self, env, gains: PDGains | None = None, **kwargs):
        if gains is not None and not isinstance(gains, PDGains):
            raise ValueError(f"gains must be a PDGains, got {type(gains).__name__}")
        super().__init__(env, **kwargs)
        self.gains = PDGains() if gains is None else gains
        period = self.config.control_period
        if self.gains.hold_radius(period) >= 1.0:  # (a 0.3 s hold flung 19 of 20 drones out of an empty arena)
            raise ValueError(
                f"the PD law is unstable under the env's {period} s hold (control_period): its loops' spectral radius "
                f"is {self.gains.hold_radius(period):.3g} (kp_theta {self.gains.kp_theta}, kv_theta {self.gains.kv_theta}); "
                f"these gains hold at most {self.gains.longest_stable_hold():.3g} s"
            )

    def _control(self, frame: Frame) -> np.ndarray:
        return pd_control(frame.state, self.goal, self.params, self.gains)
