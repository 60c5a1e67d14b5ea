"""The iLQR expert: eq. 14 with the obstacle cost of section 4.3, replanned at every reading (Algorithm 1)."""

from __future__ import annotations

import numpy as np

from baselines.ilqr import ILQRResult, ILQRSettings, hover_lqr_gain, rollout, solve, tracking_guess, warm_start
from baselines.replanning import Frame, ReplanningExpert

__all__ = ["ILQRExpert"]


class ILQRExpert(ReplanningExpert):
    """Plans a 5 s trajectory to the goal by iLQR at every reading and tracks it until the next.

    Each replan starts from several initial guesses and keeps the cheapest result: the previous
    plan advanced by the time flown (the warm start), the hover LQR flown toward the goal, and,
    when an obstacle's safety disc lies across the straight way to the goal, the hover LQR flown
    to a waypoint beside it on either side for half the horizon and on to the goal for the rest
    (detours that keep iLQR out of the local minimum of pushing straight into the obstacle's
    penalty). Between replans the plan is tracked with its
    own feedback gains, ``u = u_k + K_k (s - s_k)``, each correction held for one plan step
    (``settings.dt``), the plan's own zero-order hold.

    Args:
        env: the DroneRad environment it will act in.
        settings: the iLQR settings; the paper's high-cost preset by default.
        detours: try the detour guesses.
        **kwargs: the replanning loop's settings (:class:`~baselines.replanning.ReplanningExpert`).

    Attributes:
        last_results: the :class:`~baselines.ilqr.ILQRResult` of each slot's latest replan.
    """

    def __init__(self, env, settings: ILQRSettings | None = None, detours: bool = True, **kwargs):
        super().__init__(env, **kwargs)
        self.settings = ILQRSettings.paper_high_cost() if settings is None else settings
        if not isinstance(self.settings, ILQRSettings):
            raise ValueError(f"settings must be an ILQRSettings, got {type(self.settings).__name__}")
        ratio = self.settings.dt / self.config.control_period
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"the plan step dt ({self.settings.dt} s) must be a whole multiple of the env's "
                f"control_period ({self.config.control_period} s)"
            )
        self._hold = round(ratio)
        self.detours = detours
        self._hover_gain = hover_lqr_gain(self.model, self.settings)  # the same at every position

    def _allocate(self, n: int) -> None:
        super()._allocate(n)
        self.last_results: list[ILQRResult | None] = [None] * n
        self._held = np.zeros((n, 2))

    def _restart(self, slots: np.ndarray, frame: Frame) -> None:
        super()._restart(slots, frame)
        for i in slots:
            self.last_results[i] = None

    def _replan(self, slots: np.ndarray, frame: Frame) -> None:
        plan_steps = self._steps // self._hold  # plan steps flown since each slot's last replan
        for i in slots:
            x0 = frame.state[i]
            goal = np.zeros(6)
            goal[:2] = self.goal[i]
            obstacles = frame.obstacles[i, frame.obstacle_present[i], :3]
            gain = self._hover_gain
            guesses = [tracking_guess(self.model, x0, goal, self.settings, gain=gain)]
            previous = self.last_results[i]
            if previous is not None:
                guesses.append(warm_start(self.model, x0, previous, int(plan_steps[i]), self.settings, gain=gain))
            if self.detours:
                guesses += [self._detour_guess(x0, waypoint, goal)
                            for waypoint in self._detour_waypoints(x0[:2], goal[:2], obstacles)]
            self.last_results[i] = solve(self.model, x0, goal, np.stack(guesses), self.settings, obstacles, frame.bounds[i])
        super()._replan(slots, frame)

    def _detour_guess(self, x0: np.ndarray, waypoint: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Controls ``[T, 2]``: the hover LQR flown to ``waypoint`` for half the horizon, then on to ``goal``."""
        half = self.settings.horizon // 2
        first = tracking_guess(self.model, x0, np.r_[waypoint, 0, 0, 0, 0], self.settings, gain=self._hover_gain)[:half]
        state = rollout(self.model, x0, first, self.settings.dt, self.settings.substeps)[-1]
        second = tracking_guess(self.model, state, goal, self.settings, gain=self._hover_gain)
        return np.concatenate([first, second[: self.settings.horizon - half]])

    def _detour_waypoints(self, position: np.ndarray, goal: np.ndarray, obstacles: np.ndarray) -> list[np.ndarray]:
        """Points beside the first obstacle whose safety disc crosses the segment to the goal."""
        way = goal - position
        length = np.linalg.norm(way)
        if length < 1e-6 or len(obstacles) == 0:
            return []
        direction = way / length
        along = (obstacles[:, :2] - position) @ direction
        across = np.abs((obstacles[:, :2] - position) @ np.array([-direction[1], direction[0]]))
        safe = obstacles[:, 2] + self.settings.obstacle_margin
        blocking = np.flatnonzero((along > 0) & (along < length) & (across < safe))
        if blocking.size == 0:
            return []
        first = blocking[np.argmin(along[blocking])]
        normal = np.array([-direction[1], direction[0]])
        clearance = safe[first] + 0.5
        return [obstacles[first, :2] + side * clearance * normal for side in (1.0, -1.0)]

    def _control(self, frame: Frame) -> np.ndarray:
        n = len(frame.state)
        boundary = self._steps % self._hold == 0
        for i in np.flatnonzero(boundary):
            plan = self.last_results[i]
            k = min(int(self._steps[i] // self._hold), self.settings.horizon - 1)
            if self._steps[i] // self._hold >= self.settings.horizon:  # past the plan: hold its end
                reference, feedforward, gain = plan.states[-1], self.model.hover_control, plan.gains[-1]
            else:
                reference, feedforward, gain = plan.states[k], plan.controls[k], plan.gains[k]
            self._held[i] = feedforward + gain @ (frame.state[i] - reference)
        return self.model.clip_control(self._held[:n])
