"""DroneRad performance, as ratios against references measured in the same run.

    python benchmarks/bench.py                 # every section
    python benchmarks/bench.py env estimator   # some of them

Absolute timings on a shared machine drift; a ratio against a reference timed minutes apart in
the same process does not drift as much, so every section prints both. Each measurement is the
median of several repeats.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import drone_rad_env  # noqa: F401  (registers DroneRad-v0)

REPEATS = 5


def median_rate(work: Callable[[], int], seconds: float = 1.0, repeats: int = REPEATS) -> float:
    """Median over ``repeats`` of (units of work done) / (wall time), each repeat ~``seconds`` long."""
    rates = []
    for _ in range(repeats):
        done, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            done += work()
        rates.append(done / (time.perf_counter() - start))
    return statistics.median(rates)


def median_time(work: Callable[[], object], repeats: int = 30) -> float:
    """Median wall time [s] of one call."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def scalar_steps_per_second(env_id: str, **kwargs) -> float:
    """Steps/s with uniformly random actions, resets included (actions drawn ahead of time for both envs)."""
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(1000)]

    def work() -> int:
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return len(actions)

    return median_rate(work)


def vector_steps_per_second(env_id: str, num_envs: int) -> float:
    envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    envs.action_space.seed(0)
    actions = [envs.action_space.sample() for _ in range(20)]

    def work() -> int:
        for action in actions:
            envs.step(action)
        return len(actions) * num_envs

    return median_rate(work)


def section_env() -> None:
    cartpole = scalar_steps_per_second("CartPole-v1")
    drone = scalar_steps_per_second("DroneRad-v0")
    print(f"scalar env   DroneRad-v0 {drone:10.0f} steps/s   CartPole-v1 {cartpole:10.0f} steps/s   ratio {drone / cartpole:.3f}")
    env = gym.make("DroneRad-v0")
    env.reset(seed=0)
    reset = median_time(env.reset, repeats=500)
    cart = gym.make("CartPole-v1")
    cart.reset(seed=0)
    cart_reset = median_time(cart.reset, repeats=500)
    print(f"reset        DroneRad-v0 {reset * 1e6:10.1f} us        CartPole-v1 {cart_reset * 1e6:10.1f} us        ratio {reset / cart_reset:.1f}")
    for n in (1024,):
        cv = vector_steps_per_second("CartPole-v1", n)
        dv = vector_steps_per_second("DroneRad-v0", n)
        print(f"vector env   num_envs={n}: DroneRad {dv:10.0f} steps/s   CartPole {cv:10.0f} steps/s   ratio {dv / cv:.3f}")


def section_estimator() -> None:
    from drone_rad_env.estimation import estimate_sources
    from drone_rad_env.radiation import dose_rate

    rng = np.random.default_rng(0)
    n, m = 1024, 60
    source = rng.uniform([0, 1], [10, 9], (n, 2))
    strength = np.exp(rng.uniform(np.log(5e3), np.log(5e4), n))
    background = rng.uniform(20, 80, n)
    points = rng.uniform([-5, 0], [10, 10], (n, m, 2))
    readings = rng.poisson(dose_rate(points, source[:, None], strength[:, None], None, background[:, None])).astype(float)
    bounds = np.array([-5.0, 10.0, 0.0, 10.0])
    cold = median_time(lambda: estimate_sources(points, readings, background=background, bounds=bounds), repeats=10)
    first = estimate_sources(points, readings, background=background, bounds=bounds)
    warm = median_time(lambda: estimate_sources(points, readings, background=background, bounds=bounds, initial=first.position), repeats=10)
    error = np.linalg.norm(first.position - source, axis=1)
    # reference in the same run: one vectorised pass of the model itself over the same arrays
    model = median_time(lambda: dose_rate(points, source[:, None], strength[:, None], None, background[:, None]), repeats=30)
    print(f"estimator    {n} problems x {m} readings: cold {cold * 1e3:.1f} ms, warm {warm * 1e3:.1f} ms "
          f"(= {cold / model:.0f} and {warm / model:.0f} evaluations of the model); median error {np.median(error):.3f} m")


def section_ilqr() -> None:
    """iLQR solve time on the paper's problem (25 steps, 6 states, 2 inputs), against one compiled Jacobian pass.

    Every timed case builds its guesses and its cost, as a replan does; the first call of each
    case (compilation or loading of the numba cache) is not timed.
    """
    from numba import njit

    from baselines.guesses import hover_lqr_gain, replan_guesses, tracking_guess, warm_start
    from baselines.ilqr import ILQRSettings, PaperCost, ilqr
    from drone_rad_env.dynamics import rk4_step_jacobians

    @njit
    def jacobian_pass(states, controls, dt, substeps, p, out, a, b):
        for k in range(states.shape[0]):
            rk4_step_jacobians(states[k], controls[k, 0], controls[k, 1], dt, substeps, p, out[k], a[k], b[k])

    settings = ILQRSettings.paper_high_cost()
    dynamics = settings.make_dynamics()
    x0, goal = np.zeros(6), np.array([5.0, 5.0, 0.0, 0.0, 0.0, 0.0])
    bounds, shift, solves, horizon = (-5.0, 10.0, 0.0, 10.0), 5, 50, settings.horizon
    hover_lqr_gain(dynamics, settings)  # computed once per settings and cached: not part of a replan

    def plan(state, guesses, obstacles):
        cost = PaperCost(settings.weights, goal, dynamics.hover_control, obstacles, bounds)
        return ilqr(cost, dynamics, state, guesses, settings.options)

    reference = plan(x0, tracking_guess(dynamics, settings, x0, goal), None)
    stages_x, stages_u = reference.states[:-1].copy(), reference.controls.copy()
    out, a, b = np.empty((horizon, 6)), np.empty((horizon, 6, 6)), np.empty((horizon, 6, 2))
    args = (stages_x, stages_u, settings.dt, settings.substeps, dynamics.params.as_array(), out, a, b)
    jacobian_pass(*args)
    jacobians = median_time(lambda: jacobian_pass(*args), repeats=2000)
    print(f"iLQR         horizon {horizon} x {settings.dt} s, (0, 0) -> (5, 5), median of {solves} solves; "
          f"reference: one compiled rk4_step_jacobians pass over the {horizon} stages {jacobians * 1e6:.1f} us")
    for label, obstacles in (("open", None), ("obstacle", np.array([[1.0, 5.0, 0.5]]))):
        first = plan(x0, tracking_guess(dynamics, settings, x0, goal), obstacles)
        x_next = first.states[shift].copy()  # where the previous plan says the drone is after 1 s
        cases = {
            "cold, tracking guess": lambda: plan(x0, tracking_guess(dynamics, settings, x0, goal), obstacles),
            f"warm replan (+{shift} steps)": lambda: plan(x_next, warm_start(dynamics, settings, x_next, first, shift), obstacles),
            f"expert replan (+{shift}), all guesses": lambda: plan(
                x_next, replan_guesses(dynamics, settings, x_next, goal, first, shift, obstacles), obstacles),
        }
        for name, work in cases.items():
            result = work()  # the first call may compile
            seconds = median_time(work, repeats=solves)
            print(f"  {label:8s} {name:32s} {seconds * 1e3:7.3f} ms  {result.iterations:2d} iterations  "
                  f"= {seconds / jacobians:5.1f} Jacobian passes  (cost {result.cost:.2f}, {result.status})")


def _expert_episode(env, expert, seed: int) -> tuple[float, float, str]:
    """(simulated seconds, wall seconds, cause) of one expert episode in a scalar env."""
    start = time.perf_counter()
    obs, _ = env.reset(seed=seed)
    steps = 0
    while True:
        action, _ = expert.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if terminated or truncated:
            break
    return steps * env.unwrapped.config.control_period, time.perf_counter() - start, info["cause"]


def section_experts() -> None:
    """Real-time factor of whole expert episodes (simulated time / wall time), scalar env, against the env alone."""
    from baselines import ILQRExpert, PDExpert

    experts = {"PD": PDExpert, "iLQR": ILQRExpert}
    setups = [("paper_open", {"scenario": "paper_open", "noise": "none"}, [0] * REPEATS),
              ("paper_obstacle", {"scenario": "paper_obstacle", "noise": "none"}, [0] * REPEATS),
              ("random, median of 10", {}, list(range(10)))]
    for label, kwargs, seeds in setups:
        env = gym.make("DroneRad-v0", **kwargs)
        for name, make in experts.items():
            expert = make(env)
            runs = [_expert_episode(env, expert, seed) for seed in seeds]
            simulated = statistics.median(r[0] for r in runs)
            wall = statistics.median(r[1] for r in runs)
            factor = statistics.median(r[0] / r[1] for r in runs)
            # reference in the same run: the env alone, hovering for the same number of steps
            steps = round(simulated / env.unwrapped.config.control_period)
            hover = np.zeros(2, dtype=np.float32)
            env_alone = median_time(lambda: (env.reset(seed=seeds[0]), [env.step(hover) for _ in range(steps)]), repeats=REPEATS)
            captured = sum(r[2] == "capture" for r in runs)
            print(f"experts      {name:4s} {label:20s} {simulated:5.1f} s simulated in {wall:6.3f} s = {factor:4.0f}x real time"
                  f"  (the env alone {env_alone * 1e3:5.1f} ms: expert + env = {wall / env_alone:4.1f}x env; captured {captured}/{len(runs)})")


def _training_rate(make_model: Callable[[], object], timesteps: int) -> float:
    """PPO training steps/s over ``timesteps`` after a short warm-up (imports, first allocations)."""
    model = make_model()
    model.learn(total_timesteps=max(timesteps // 8, 1))
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps, reset_num_timesteps=False)
    return timesteps / (time.perf_counter() - start)


def section_training() -> None:
    """PPO training steps/s with the shipped configuration against SB3's default PPO on CartPole-v1, 4 DummyVecEnv envs."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from agents.train import load_hyperparams, make_model, make_training_env

    config = load_hyperparams()
    torch.set_num_threads(int(config.get("torch_threads", 2)))
    rollout = config["n_envs"] * config["n_steps"]

    def dronerad():
        return make_model(config, make_training_env(config, config["n_envs"], seed=0), seed=0)

    def cartpole():
        return PPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4, seed=0), seed=0, device="cpu")

    for _ in range(2):  # twice, interleaved, so that drift shows
        ours = _training_rate(dronerad, 8 * rollout)
        reference = _training_rate(cartpole, 4 * 2048 * 3)
        print(f"training     PPO DroneRad-v0 ({config['n_envs']} envs, one native vector env) {ours:8.0f} steps/s   "
              f"SB3 default PPO CartPole-v1 (4 DummyVecEnv) {reference:7.0f} steps/s   ratio {ours / reference:5.2f}")


SECTIONS = {"env": section_env, "estimator": section_estimator, "ilqr": section_ilqr, "experts": section_experts,
            "training": section_training}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    # no argparse ``choices`` here: with ``nargs="*"`` they reject an empty list on some Pythons
    parser.add_argument("sections", nargs="*", metavar="section", help=f"sections to run, of {', '.join(SECTIONS)} (default: all)")
    args = parser.parse_args()
    unknown = [name for name in args.sections if name not in SECTIONS]
    if unknown:
        parser.error(f"unknown sections {unknown}; the sections are {list(SECTIONS)}")
    for name in args.sections or SECTIONS:
        SECTIONS[name]()


if __name__ == "__main__":
    main()
