"""The iLQR expert: eq. 14 with the obstacle cost of section 4.3, replanned at every reading (Algorithm 1)."""

from __future__ import annotations

import numpy as np
from numba import njit

from baselines.guesses import replan_guesses, steadying_guess
from baselines.ilqr import ILQRSettings, ILQRSolution, PaperCost, ilqr_batch
from baselines.replanning import ReplanningExpert
from drone_rad_env.interface import Frame

__all__ = ["ILQRExpert"]


class ILQRExpert(ReplanningExpert):
    """Plans a 5 s trajectory to the goal by iLQR at every reading and tracks it until the next.

    Each replan starts from several initial guesses (:func:`~baselines.guesses.replan_guesses`)
    and keeps the cheapest result (the cheapest collision-free one, where the cheapest collides):
    the hover LQR flown toward the goal, the previous plan
    advanced by the time flown (the warm start), and, when an obstacle's safety disc lies across
    the straight way to the goal, the hover LQR flown to a waypoint beside it on either side for
    half the horizon and on to the goal for the rest (detours that keep iLQR out of the local
    minimum of pushing straight into the obstacle's penalty). Between replans the plan is tracked
    with its own feedback gains, ``u = u_k + K_k (s - s_k)``, each correction held for one plan
    step (``settings.dt``), the plan's own zero-order hold. A plan that stops at the iteration
    cap, or leaves the arena or enters an obstacle, is solved again from the steadying guess
    (:func:`~baselines.guesses.steadying_guess`), and the two are chosen between by the same rule.

    Args:
        env: the DroneRad environment it will act in.
        settings: the iLQR settings, flown as given (their ``dt`` a whole multiple of the env's
            control period); by default the paper's high-cost preset, its plan step fitted to
            the control period (:meth:`~baselines.ilqr.ILQRSettings.for_control_period`: 0.2 s
            at the default 0.1 s).
        detours: try the detour guesses.
        **kwargs: the replanning loop's settings (:class:`~baselines.replanning.ReplanningExpert`).

    Attributes:
        dynamics: the discrete model the plans are made for (the env's quadrotor, the plan step).
        last_results: the :class:`~baselines.ilqr.ILQRSolution` of each slot's latest replan.
    """

    def __init__(self, env, settings: ILQRSettings | None = None, detours: bool = True, **kwargs):
        super().__init__(env, **kwargs)
        if settings is None:  # the default preset, its plan step fitted to the env's control period
            settings = self.default_settings().for_control_period(self.config.control_period)
        self.settings = settings
        if not isinstance(self.settings, ILQRSettings):
            raise ValueError(f"settings must be an ILQRSettings, got {type(self.settings).__name__}")
        ratio = self.settings.dt / self.config.control_period
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"the plan step dt ({self.settings.dt} s) must be a whole multiple of the env's "
                f"control_period ({self.config.control_period} s); settings.for_control_period("
                f"{self.config.control_period}) gives the nearest that is"
            )
        self._hold = round(ratio)
        if not isinstance(detours, (bool, np.bool_)):
            raise ValueError(f"detours must be a bool, got {detours!r}")
        self.detours = bool(detours)
        self.dynamics = self.settings.make_dynamics(self.params)
        # the tracking law's constants, once: the control limits and the action's scale
        self._limits = np.array([self.params.control_low, self.params.control_high])
        self._action_scale = np.array([self.params.hover_thrust, self.params.thrust_span, self.params.max_moment])

    @staticmethod
    def default_settings() -> ILQRSettings:
        """The settings flown when none are given: the paper's high-cost preset."""
        return ILQRSettings.paper_high_cost()

    def _allocate(self, n: int) -> None:
        super()._allocate(n)
        self.last_results: list[ILQRSolution | None] = [None] * n
        self._held = np.zeros((n, 2))
        horizon = self.settings.horizon  # each slot's latest plan, stacked for the compiled tracking law
        self._plan_states = np.zeros((n, horizon + 1, 6))
        self._plan_controls = np.zeros((n, horizon, 2))
        self._plan_gains = np.zeros((n, horizon, 2, 6))

    def _restart(self, slots: np.ndarray, frame: Frame) -> None:
        super()._restart(slots, frame)
        for i in slots:
            self.last_results[i] = None

    def _replan(self, slots: np.ndarray, frame: Frame) -> None:
        plan_steps = self._steps // self._hold  # plan steps flown since each slot's last replan
        hover = self.dynamics.hover_control
        costs, guesses = [], []
        for i in slots:
            goal = np.zeros(6)
            goal[:2] = self.goal[i]
            obstacles = frame.obstacles[i, frame.obstacle_present[i], :3]
            guesses.append(replan_guesses(self.dynamics, self.settings, frame.state[i], goal, previous=self.last_results[i],
                                          steps_flown=int(plan_steps[i]), obstacles=obstacles, detours=self.detours))
            costs.append(PaperCost(self.settings.weights, goal, hover, obstacles, frame.bounds[i]))
        results = ilqr_batch(costs, self.dynamics, frame.state[slots], guesses, self.settings.options)
        # a plan that stopped at the iteration cap, or leaves the arena or enters an obstacle: from a
        # state far from hover (tilted, spinning) the guesses' roll-outs flip the drone and the plan
        # tumbles out of the arena. A second chance from the guess that rights the drone where it
        # is, chosen as ilqr chooses among guesses: collision-free first, then the cheaper
        again = [row for row, result in enumerate(results) if result.status == "max_iterations" or not result.collision_free]
        if again:
            retries = ilqr_batch([costs[row] for row in again], self.dynamics, frame.state[slots[again]],
                                 [steadying_guess(self.dynamics, self.settings, frame.state[slots[row]])[None] for row in again],
                                 self.settings.options)
            for row, retry in zip(again, retries):
                results[row] = min((results[row], retry), key=lambda plan: (not plan.collision_free, plan.cost))
        for i, result in zip(slots, results):
            self.last_results[i] = result
            self._plan_states[i], self._plan_controls[i], self._plan_gains[i] = result.states, result.controls, result.gains
        super()._replan(slots, frame)

    def _control(self, frame: Frame) -> np.ndarray:
        control = np.empty((len(frame.state), 2))
        _track_plans(self._steps, self._hold, self._plan_states, self._plan_controls, self._plan_gains,
                     frame.state, self._limits, self._action_scale, self._held, control, False)
        return control

    def _action(self, frame: Frame) -> np.ndarray:
        action = np.empty((len(frame.state), 2), dtype=np.float32)
        _track_plans(self._steps, self._hold, self._plan_states, self._plan_controls, self._plan_gains,
                     frame.state, self._limits, self._action_scale, self._held, action, True)
        return action


@njit(cache=True)
def tracked_control(state, step, plan_states, plan_controls, plan_gains, hold, hover_thrust, held, low, high):
    """The iLQR expert's tracking law at control step ``step`` of a plan (``states [T+1, 6]``,
    ``controls [T, 2]``, ``gains [T, 2, 6]``): at each plan step (every ``hold`` control steps)
    ``held = u_k + K_k (s - s_k)``, past the plan's end its last state and gain about hover, held
    between plan steps; returns ``held`` clipped to ``[low, high]`` as ``(thrust, moment)``.
    ``np.dot`` is numpy's own product (the same BLAS): the controls are bit for bit those of
    ``u_k + K_k @ (s - s_k)`` in numpy. The one home of the law: the expert flies it and the
    agent's safety filter predicts the expert's flight by it."""
    if step % hold == 0:
        k = step // hold
        last = plan_controls.shape[0] - 1
        reference = plan_states[min(k, last + 1)]
        error = np.empty(6)
        for j in range(6):
            error[j] = state[j] - reference[j]
        if k > last:  # past the plan: hold its end
            correction = np.dot(plan_gains[last], error)
            held[0], held[1] = hover_thrust + correction[0], 0.0 + correction[1]
        else:
            correction = np.dot(plan_gains[k], error)
            held[0], held[1] = plan_controls[k, 0] + correction[0], plan_controls[k, 1] + correction[1]
    return min(max(held[0], low[0]), high[0]), min(max(held[1], low[1]), high[1])


@njit(cache=True)
def _track_plans(steps, hold, plan_states, plan_controls, plan_gains, state, limits, scale, held, out, as_action):
    """:func:`tracked_control` for every row ``[n]`` of a batch into ``out``: the control, or with
    ``as_action`` the normalised action (``scale`` = hover thrust, thrust span, largest moment;
    clipped to [-1, 1], :func:`~drone_rad_env.simulation.control_to_action`'s map). Compiled: as
    a loop of small array operations per row it cost a one-drone step as much as the
    environment's own."""
    for i in range(out.shape[0]):
        thrust, moment = tracked_control(state[i], steps[i], plan_states[i], plan_controls[i], plan_gains[i], hold,
                                         scale[0], held[i], limits[0], limits[1])
        if as_action:
            thrust, moment = (thrust - scale[0]) / scale[1], moment / scale[2]
            thrust, moment = min(max(thrust, -1.0), 1.0), min(max(moment, -1.0), 1.0)
        out[i, 0], out[i, 1] = thrust, moment
