"""Helpers that several test files share: flights of a policy, the iLQR tests' problem, the evaluation's records
and the users' policies the evaluation's tests run."""

import math
from pathlib import Path

import gymnasium as gym
import numpy as np

from agents.evaluation import EpisodeRecord
from baselines.guesses import tracking_guess
from baselines.ilqr import ILQRSolution, PaperCost, ilqr
from drone_rad_env import QuadrotorParams

ROOT = Path(__file__).resolve().parents[1]


# -- flights (test_envs, test_simulation; test_guidance, test_agent; the experts' tests) ---------------------


def random_actions(rng, n=None):
    """Wild actions: the drones crash within seconds, so that episodes end often."""
    shape = (2,) if n is None else (n, 2)
    return np.clip(rng.normal(0.1, 0.6, shape), -1, 1).astype(np.float32)


def causes_of_flight(env, act, seed, steps=300):
    """Each sub-environment's first episode's end (its ``info["cause"]``), ``act(obs)`` giving the actions."""
    obs, _ = env.reset(seed=seed)
    done = np.zeros(env.num_envs, dtype=bool)
    causes = np.empty(env.num_envs, dtype=object)
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(act(obs))
        ended = (terminated | truncated) & ~done
        causes[ended] = info["cause"][ended]
        done |= ended
        if done.all():
            break
    return causes


def fly(env, expert, seed=0, on_step=None):
    """One episode of ``expert`` in the scalar ``env``; returns the last info and the step count."""
    obs, info = env.reset(seed=seed)
    steps = 0
    while True:
        action, _ = expert.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if on_step is not None:
            on_step(env, expert, info)
        if terminated or truncated:
            return info, steps


def run_batch(make, n, seed, **keywords):
    """Episodes of the policy ``make(env)`` in one vector env: the time to capture per episode (NaN if not) and the causes."""
    env = gym.make_vec("DroneRad-v7", num_envs=n, vectorization_mode="vector_entry_point", **keywords)
    policy = make(env)
    obs, info = env.reset(seed=seed)
    done = np.zeros(n, dtype=bool)
    times, causes = np.full(n, np.nan), np.empty(n, dtype=object)
    for step in range(1, 301):
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        ended = (terminated | truncated) & ~done
        causes[ended] = info["cause"][ended]
        times[ended & info["is_success"]] = 0.1 * step
        done |= ended
        if done.all():
            break
    env.close()
    return times, causes


# -- the iLQR tests' problem (test_ilqr, test_guesses) -------------------------------------------------------


BOUNDS = (-5.0, 10.0, 0.0, 10.0)


GOAL = np.array([5.0, 5.0, 0.0, 0.0, 0.0, 0.0])


OBSTACLE = np.array([[1.0, 5.0, 0.5]])


def plan(settings, x0, guess=None, obstacles=None, bounds=BOUNDS, goal=GOAL, dynamics=None):
    """iLQR from ``x0`` towards ``goal``, from the tracking guess unless one is given."""
    dynamics = settings.make_dynamics() if dynamics is None else dynamics
    if guess is None:
        guess = tracking_guess(dynamics, settings, x0, goal)
    cost = PaperCost(settings.weights, goal, dynamics.hover_control, obstacles, bounds)
    return ilqr(cost, dynamics, x0, guess, settings.options)


def assert_valid_solution(result: ILQRSolution, settings):
    horizon = settings.horizon
    params = QuadrotorParams()
    assert result.states.shape == (horizon + 1, 6)
    assert result.controls.shape == (horizon, 2)
    assert result.gains.shape == (horizon, 2, 6)
    for array in (result.states, result.controls, result.gains, result.cost_history, result.guess_costs):
        assert not array.flags.writeable
    for array in (result.states, result.controls, result.gains):
        assert np.all(np.isfinite(array))
    assert not np.isnan(result.cost) and not np.any(np.isnan(result.cost_history))
    assert np.all(result.controls >= params.control_low) and np.all(result.controls <= params.control_high)
    assert isinstance(result.converged, bool) and isinstance(result.collision_free, bool)
    assert np.all(np.diff(result.cost_history) <= 0.0)


# -- the evaluation's records and users' policies (test_tables, test_episodes, test_evaluation) --------------


def _record(policy, seed, success, time_s, condition="c", scenario="random", told=math.nan, wall=0.0):
    return EpisodeRecord(condition, policy, seed, scenario, 0, success, "capture" if success else "time_limit", time_s,
                         0.0, 0.0, 0.0, told, wall)


class Hover:
    """A user's policy for the ``--policy module:factory`` test: hover wherever the drone is."""

    def __init__(self, env):
        self.env = env

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation), 2), dtype=np.float32), state


class WrongShape(Hover):
    """A user's policy that returns three numbers per observation."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation), 3), dtype=np.float32), state
