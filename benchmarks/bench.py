"""DroneRad performance, as ratios against references measured in the same run.

    python benchmarks/bench.py                                   # every section
    python benchmarks/bench.py env belief                        # some of them
    python benchmarks/bench.py --output docs/performance         # and write the targets' table

Absolute timings on a shared machine drift; a ratio against a reference timed minutes apart in
the same process does not drift as much, so every section prints both. Each measurement is the
median of several repeats. With ``--output`` the run also writes ``bench.json`` (every figure
measured against a target, with the machine and the versions) and ``bench.md`` (the targets'
table, each row met or missed by the figure of this run), which the README quotes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym

import numpy as np
from numba import njit, prange

import drone_rad_env  # (registers DroneRad-v7)
from drone_rad_env.belief import BeliefSettings
from drone_rad_env.caching import refresh_stale_kernels
from drone_rad_env.radiation import MIN_DISTANCE, transmission_at

# this script's own kernel (the belief's floor) calls the radiation model's
refresh_stale_kernels(Path(__file__).parent, below=(Path(drone_rad_env.__file__).parent,))

ENV_ID = "DroneRad-v7"
GRID = BeliefSettings().grid
REPEATS = 5


@dataclass(frozen=True)
class Target:
    """A figure of the compiled core's targets: what it is, ``DroneRad-v0``'s figure, the goal."""

    figure: str
    unit: str
    before: str
    goal: float
    at_least: bool  # the figure must reach ``goal`` (else stay within it)

    def met(self, value: float) -> bool:
        return value >= self.goal if self.at_least else value <= self.goal


TARGETS = {
    "scalar": Target("`gym.make`, random actions, resets included, ÷ `CartPole-v1`", "x", "0.05-0.08x", 0.3, True),
    "vector": Target("vector env at 1024 ÷ CartPole's vector env at 1024, random actions", "x", "0.01-0.03x", 0.3, True),
    "flown": Target("the same, flown (PD circles: every reading and belief update), ÷ `DroneRad-v0`'s 0.0127", "x", "1x", 5.0, True),
    "reset": Target("reset", "us", "159 us", 50.0, False),
    "ilqr_warm": Target("iLQR replan, 25 steps, warm: 1 s on, from the plan shifted (open)", "ms", "3.3 ms", 0.5, False),
    "ilqr_cold": Target("iLQR plan, 25 steps, cold: the first, from rest, tracking guess (open)", "ms", "15.9 ms", 2.0, False),
    "expert_one": Target("iLQR expert, simulated ÷ wall time, one episode a batch (random scenes, median of 10)", "x", "62-106x", 600.0, True),
    "expert_batch": Target("iLQR expert, simulated ÷ wall time, 64 episodes a batch (as the suite flies them)", "x", "—", 600.0, True),
    "training": Target("PPO training, shipped config ÷ CartPole-v1 at the same updates per sample and network (4 envs)", "x", "3.4x (per sample, against SB3's default PPO)", 5.0, True),
    "belief_flight": Target("belief in flight, 1024 envs: one reading's update of every env's posterior (PD circles, readings 25-30, obstacles not attenuating)", "ms", "—", 10.0, False),
    "belief_scratch": Target("belief refit from scratch, 1024 envs x 60 readings, obstacles, cold", "ms", "109 ms (a point fit)", 10.0, False),
}
"""The targets of the compiled core, in the order of its table; the sections record their figures against them."""

MEASURED: dict[str, tuple[float, str]] = {}
"""What this run measured against :data:`TARGETS`: key -> (the figure, how it was measured)."""


def record_figure(key: str, value: float, detail: str) -> None:
    """Hold ``value`` as this run's figure for target ``key`` (``detail``: the figures behind it)."""
    if key not in TARGETS:
        raise KeyError(f"no target {key!r}; the targets are {list(TARGETS)}")
    if not math.isfinite(value):
        raise ValueError(f"the figure for {key!r} is {value}, not a finite number")
    MEASURED[key] = (float(value), detail)


def _format(value: float, unit: str) -> str:
    number = f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"
    return f"{number}x" if unit == "x" else f"{number} {unit}"


def write_report(directory: Path, sections: list[str]) -> None:
    """``bench.json`` and ``bench.md`` in ``directory``: this run's figures against their targets,
    with what ran them (the machine, the versions, the commit: ``results.json``'s record)."""
    from agents.evaluation.tables import run_metadata

    directory.mkdir(parents=True, exist_ok=True)
    rows = []
    for key, target in TARGETS.items():
        if key in MEASURED:
            value, detail = MEASURED[key]
            rows.append({"key": key, "figure": target.figure, "unit": target.unit, "value": value, "detail": detail,
                         "goal": target.goal, "at_least": target.at_least, "met": target.met(value)})
    report = {"env_id": ENV_ID, "sections": sections, "cores": os.cpu_count(), **run_metadata(), "figures": rows}
    (directory / "bench.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = ["| figure | `DroneRad-v0` | this run | target | |", "|---|---|---|---|---|"]
    for row in rows:
        target = TARGETS[row["key"]]
        sign = ">=" if target.at_least else "<="
        lines.append(f"| {target.figure} | {target.before} | {_format(row['value'], target.unit)} ({row['detail']}) "
                     f"| {sign} {_format(target.goal, target.unit)} | {'met' if row['met'] else 'missed'} |")
    (directory / "bench.md").write_text("\n".join(lines) + "\n")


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


def fly_circles(num_envs: int, seed: int, steps: int = 300, watch: Callable[[object, bool], None] | None = None,
                **keywords) -> list[tuple[float, bool, int, float]]:
    """A vector env flown by a scripted PD pilot that circles each drone's start (0.5 m, 6 s a
    turn) for whole episodes, so that every reading and every refit happens: per step, its wall
    time, whether every sub-environment took a reading in it, the median readings held after it,
    and the mean Levenberg-Marquardt iterations of the summaries in it. ``watch(sim, after)``, if
    given, is called with the env's simulation before (``after`` False) and after each step,
    outside the timing (``benchmarks/profile_belief.py`` records the belief's updates so)."""
    from baselines.pd import pd_control
    from drone_rad_env.belief import ITERATIONS
    from drone_rad_env.simulation import control_to_action

    env = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **keywords)
    params, sim = env.unwrapped.config.params, env.unwrapped._sim
    env.reset(seed=seed)
    hold = env.unwrapped.state[:, :2].copy()
    record = []
    for k in range(steps):
        t = k * env.unwrapped.config.control_period
        goal = hold + 0.5 * np.array([np.cos(2 * np.pi * t / 6) - 1.0, np.sin(2 * np.pi * t / 6)])
        action = control_to_action(pd_control(env.unwrapped.state, goal, params), params).astype(np.float32)
        if watch is not None:
            watch(sim, False)
        start = time.perf_counter()
        _, _, _, _, info = env.step(action)
        seconds = time.perf_counter() - start
        if watch is not None:
            watch(sim, True)
        new = info["new_reading"]
        record.append((seconds, bool(new.all()), int(np.median(sim.counts)),
                       float(np.mean(sim.report[new, ITERATIONS])) if new.any() else 0.0))
    return record


def fly_expert(num_envs: int, seed: int, steps: int = 150, watch: Callable[[object, bool], None] | None = None,
               **keywords) -> list[tuple[float, int, float]]:
    """A vector env of the default scenes flown by the iLQR expert (its own time not counted): per
    step, the env's wall time, how many sub-environments took a reading in it (an episode's first,
    at its reset, not counted), and the sum of their belief summaries' Levenberg-Marquardt
    iterations. The PD circles of :func:`fly_circles` keep each drone near its start, where few
    fits are needed; an expert searching the arena, episodes ending and starting apart, is the
    belief's usual load. ``watch`` as :func:`fly_circles`'s."""
    from baselines import ILQRExpert
    from drone_rad_env.belief import ITERATIONS

    env = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **keywords)
    sim = env.unwrapped._sim
    policy = ILQRExpert(env)
    obs, _ = env.reset(seed=seed)
    record = []
    ended = np.zeros(num_envs, dtype=bool)  # rows the next step resets (next-step autoreset), whose first reading is no update
    for _ in range(steps):
        action, _ = policy.predict(obs, deterministic=True)
        if watch is not None:
            watch(sim, False)
        start = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        seconds = time.perf_counter() - start
        if watch is not None:
            watch(sim, True)
        new = info["new_reading"] & ~ended
        ended = terminated | truncated
        record.append((seconds, int(new.sum()), float(sim.report[new, ITERATIONS].sum())))
    return record


def flown_steps_per_second(num_envs: int, steps: int = 300) -> float:
    """Steps/s of the vector env flown by :func:`fly_circles` (the median of the repeats)."""
    rates = []
    for repeat in range(REPEATS):
        record = fly_circles(num_envs, repeat, steps)
        rates.append(steps * num_envs / sum(seconds for seconds, *_ in record))
    return statistics.median(rates)


def section_env() -> None:
    """The scalar and vector env against CartPole-v1's, random actions (resets included), and flown."""
    cartpole = scalar_steps_per_second("CartPole-v1")
    drone = scalar_steps_per_second(ENV_ID)
    print(f"scalar env   {ENV_ID} {drone:10.0f} steps/s   CartPole-v1 {cartpole:10.0f} steps/s   ratio {drone / cartpole:.3f}")
    record_figure("scalar", drone / cartpole, f"{drone / 1e3:.1f}k steps/s, CartPole {cartpole / 1e3:.1f}k")
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    reset = median_time(env.reset, repeats=500)
    cart = gym.make("CartPole-v1")
    cart.reset(seed=0)
    cart_reset = median_time(cart.reset, repeats=500)
    print(f"reset        {ENV_ID} {reset * 1e6:10.1f} us        CartPole-v1 {cart_reset * 1e6:10.1f} us        ratio {reset / cart_reset:.1f}")
    record_figure("reset", reset * 1e6, f"CartPole's {cart_reset * 1e6:.1f} us")
    n = 1024
    cv = vector_steps_per_second("CartPole-v1", n)
    dv = vector_steps_per_second(ENV_ID, n)
    print(f"vector env   num_envs={n}, random actions: DroneRad {dv:10.0f} steps/s   CartPole {cv:10.0f} steps/s   ratio {dv / cv:.3f}")
    record_figure("vector", dv / cv, f"{dv / 1e3:.0f}k steps/s, CartPole's {cv / 1e6:.2f}M")
    flown = flown_steps_per_second(n)
    print(f"vector env   num_envs={n}, flown (PD circles, every reading and refit): DroneRad {flown:10.0f} steps/s   "
          f"ratio to CartPole's vector env {flown / cv:.4f} (DroneRad-v0: 0.0127)")
    record_figure("flown", flown / cv / 0.0127, f"{flown / cv:.4f}x CartPole's vector env, {flown / 1e3:.0f}k steps/s")


def _belief_problems(n: int, m: int, mu: tuple[float, float], seed: int = 0):
    """``n`` scenes of the default generator (obstacles of attenuation ``mu``), each with ``m``
    noisy readings taken at rest along a random walk through its arena."""
    from drone_rad_env.radiation import dose_rate, sample_readings
    from drone_rad_env.scenarios import MAX_UNIFORMS_PER_SCENE, ScenarioGenerator

    rng = np.random.default_rng(seed)
    scenes = ScenarioGenerator(mu_range=mu).sample_batch(rng.random((n, MAX_UNIFORMS_PER_SCENE)))
    steps = rng.normal(0.0, 0.8, (n, m, 2))
    steps[:, 0] = 0.0
    points = scenes.start[:, None, :2] + np.cumsum(steps, axis=1)
    points[..., 0] = np.clip(points[..., 0], -4.5, 9.5)
    points[..., 1] = np.clip(points[..., 1], 0.5, 9.5)
    rates = dose_rate(points, scenes.source[:, None], scenes.strength[:, None], scenes.obstacles[:, None], scenes.background[:, None])
    readings = sample_readings(rates, 1.0, "poisson", rng.uniform(size=rates.shape + (2,)))
    return scenes, points, readings


@njit(cache=True, parallel=True)
def _grid_floor(cells, points, readings, background, dwell, obstacles, x_min, x_max, ceiling, k_low, k_high, mass):
    """The least a grid posterior does for one reading in every env: the reading's term added to
    each cell's sums ``A, B, C`` of the belief's grid (eq. 10 at the reading's point, Poisson
    variance), the strength profiled to the cell's best value in the prior's range, and the
    cells' masses ``exp(-chi2 / 2)`` normalised. The transmission, through every obstacle's exact
    chords, is computed only in the envs where an obstacle attenuates; elsewhere the loop is the
    inverse-square law alone, branch-free so that it vectorises, as the belief's own update is.
    No path average, no strength integral, no fit, no summary: a reference for the belief's
    in-flight update, timed in the same run on the same threads."""
    n, _, ny, nx = cells.shape
    floor = MIN_DISTANCE * MIN_DISTANCE
    for e in prange(n):
        hx, hy = (x_max[e] - x_min[e]) / nx, ceiling[e] / ny
        px, py, y = points[e, 0], points[e, 1], readings[e] - background[e]
        w = dwell * dwell / (readings[e] * dwell + 1.0)  # 1 / the rate's Poisson variance, (counts + 1) / dwell^2
        attenuating = False
        for j in range(obstacles.shape[1]):
            attenuating = attenuating or (obstacles[e, j, 2] > 0.0 and obstacles[e, j, 3] > 0.0)
        a_cells, b_cells, c_cells, chi2 = cells[e, 0], cells[e, 1], cells[e, 2], mass[e]
        for iy in range(ny):
            cy = (iy + 0.5) * hy
            for ix in range(nx):
                cx = x_min[e] + (ix + 0.5) * hx
                g = 1.0 / max((cx - px) ** 2 + (cy - py) ** 2, floor)
                if attenuating:
                    g *= transmission_at(px, py, cx, cy, obstacles[e])
                a_cells[iy, ix] += w * g * g
                b_cells[iy, ix] += w * g * y
                c_cells[iy, ix] += w * y * y
        best = np.inf
        for iy in range(ny):
            for ix in range(nx):
                a, b = a_cells[iy, ix], b_cells[iy, ix]
                k = min(max(b / max(a, 1e-300), k_low), k_high)
                chi2[iy, ix] = a * k * k - 2.0 * b * k + c_cells[iy, ix]
                best = min(best, chi2[iy, ix])
        total = 0.0
        for iy in range(ny):
            for ix in range(nx):
                chi2[iy, ix] = math.exp(-0.5 * (chi2[iy, ix] - best))
                total += chi2[iy, ix]
        for iy in range(ny):
            for ix in range(nx):
                chi2[iy, ix] /= total


def belief_floor_time(scenes, points, readings, dwell: float = 1.0) -> float:
    """Median wall time [s] of :func:`_grid_floor` adding the last of each problem's readings to
    sums that hold the others' (each timed call adds it once more: the cost does not depend on
    the sums)."""
    n = len(readings)
    cells = np.zeros((n, 3, GRID[1], GRID[0]))
    mass = np.empty((n, GRID[1], GRID[0]))
    x_min, x_max, ceiling = (np.ascontiguousarray(scenes.arena[:, column], dtype=np.float64) for column in range(3))
    k_low, k_high = BeliefSettings().prior_strength_range(drone_rad_env.DroneRadConfig().source_strength)
    rest = (np.ascontiguousarray(scenes.background, dtype=np.float64), float(dwell),
            np.ascontiguousarray(scenes.obstacles, dtype=np.float64), x_min, x_max, ceiling, k_low, k_high, mass)
    for j in range(readings.shape[1]):  # compiles or loads the cache, and fills the sums
        _grid_floor(cells, np.ascontiguousarray(points[:, j]), np.ascontiguousarray(readings[:, j]), *rest)
    last = (np.ascontiguousarray(points[:, -1]), np.ascontiguousarray(readings[:, -1]))
    return median_time(lambda: _grid_floor(cells, *last, *rest), repeats=REPEATS)


def section_belief() -> None:
    """The belief's refit of 1024 problems x 60 readings with obstacles, cold and warm, against one
    vectorised evaluation of the measurement model over the same arrays."""
    from drone_rad_env.belief import estimate_sources
    from drone_rad_env.radiation import dose_rate

    n, m = 1024, 60
    scratch: dict[str, tuple[float, float]] = {}  # label -> (cold, warm) [s]
    for label, mu in (("obstacles, no attenuation", (0.0, 0.0)), ("attenuating obstacles", (0.5, 2.0))):
        scenes, points, readings = _belief_problems(n, m, mu)
        kwargs = dict(background=scenes.background, obstacles=scenes.obstacles)
        first = estimate_sources(points, readings, **kwargs)  # compiles or loads the cache
        cold = median_time(lambda: estimate_sources(points, readings, **kwargs), repeats=REPEATS)
        warm = median_time(lambda: estimate_sources(points, readings, initial=first.position, **kwargs), repeats=REPEATS)
        model = median_time(lambda: dose_rate(points, scenes.source[:, None], scenes.strength[:, None], scenes.obstacles[:, None],
                                              scenes.background[:, None]), repeats=30)
        error = np.linalg.norm(first.position - scenes.source, axis=1)
        scratch[label] = cold, warm
        print(f"belief       {n} problems x {m} readings, {label}: cold {cold * 1e3:.1f} ms, warm {warm * 1e3:.1f} ms "
              f"(= {cold / model:.0f} and {warm / model:.0f} evaluations of the model); median error {np.median(error):.3f} m, "
              f"reliable {np.mean(first.reliable):.0%}")
    (cold, warm), (attenuating, _) = scratch.values()
    record_figure("belief_scratch", cold * 1e3, f"warm {warm * 1e3:.0f} ms; attenuating obstacles {attenuating * 1e3:.0f} ms cold")
    # in flight the env refits incrementally: a reading adds its term to every cell and the
    # posterior is summarised again (warm: the refinement starts from the last summary's modes)
    flight: dict[str, tuple[dict[str, float], float, float]] = {}  # label -> (band -> [s], floor [s], expert [s])
    for label, keywords, mu in (("obstacles, no attenuation", {}, (0.0, 0.0)),
                                ("attenuating obstacles", {"attenuation": (0.5, 2.0)}, (0.5, 2.0))):
        floor = belief_floor_time(*_belief_problems(n, 30, mu))
        extra: dict[str, list[float]] = {"readings 5-10": [], "readings 25-30": []}
        circle_iterations: list[float] = []
        for repeat in range(REPEATS):
            record = fly_circles(n, repeat, **keywords)
            quiet = statistics.median(seconds for seconds, reading, _, _ in record if not reading)
            for seconds, reading, count, mean_iterations in record:
                band = "readings 5-10" if 5 <= count <= 10 else "readings 25-30" if 25 <= count <= 30 else None
                if reading and band:
                    extra[band].append(seconds - quiet)
                    circle_iterations.append(mean_iterations)
        figures = ", ".join(f"{band} {statistics.median(times) * 1e3:.1f} ms = {statistics.median(times) / floor:.1f}x the floor"
                            for band, times in extra.items())
        print(f"belief       in flight, {n} envs, {label}: one reading's update of every env's belief (a reading step "
              f"less a step without one) {figures}; the floor (one reading added to a {GRID[0]} x {GRID[1]} grid, "
              f"strength profiled, normalised; no summary) {floor * 1e3:.1f} ms; Levenberg-Marquardt iterations a summary "
              f"{statistics.mean(circle_iterations):.1f}")
        # the same update in the iLQR expert's searches of the default scenes: a step's time is
        # fitted as a constant plus a cost per sub-environment that takes a reading in it (episodes
        # end and start apart, so the readings of a step soon spread over the interval)
        per_reading, iterations = [], []
        for repeat in range(3):  # (each flight replans 1024 iLQRs at every reading: some 20 s)
            record = fly_expert(n, repeat, **keywords)
            seconds, readers = np.array([r[0] for r in record]), np.array([r[1] for r in record], dtype=float)
            if np.ptp(readers) == 0:
                raise RuntimeError("every step of the expert's flight had as many readings: no cost per reading to fit")
            per_reading.append(np.polyfit(readers, seconds, 1)[0] * n)
            iterations.append(sum(r[2] for r in record) / max(readers.sum(), 1.0))
        print(f"belief       in the iLQR expert's flights, {n} envs, {label}: one reading's update of every env's belief "
              f"{statistics.median(per_reading) * 1e3:.1f} ms = {statistics.median(per_reading) / floor:.1f}x the floor "
              f"(a step's time fitted as a constant plus a cost per env reading); "
              f"Levenberg-Marquardt iterations a summary {statistics.median(iterations):.1f} (the median of the flights' means)")
        flight[label] = {band: statistics.median(times) for band, times in extra.items()}, floor, statistics.median(per_reading)
    (bands, floor, expert), (bands_attenuating, floor_attenuating, expert_attenuating) = flight.values()
    record_figure("belief_flight", bands["readings 25-30"] * 1e3,
           f"{bands['readings 25-30'] / floor:.1f}x the floor of {floor * 1e3:.1f} ms; readings 5-10 "
           f"{bands['readings 5-10'] * 1e3:.1f} ms; in the iLQR expert's flights {expert * 1e3:.1f} ms; attenuating "
           f"{bands_attenuating['readings 25-30'] * 1e3:.0f} ms, {bands_attenuating['readings 25-30'] / floor_attenuating:.1f}x "
           f"its floor of {floor_attenuating * 1e3:.1f} ms, {expert_attenuating * 1e3:.0f} ms in the expert's flights")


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
    timed: dict[tuple[str, str], float] = {}
    titles = {"cold": "first plan, from rest, tracking guess", "replan cold": f"replan (+{shift}), tracking guess",
              "warm": f"replan (+{shift}), the plan shifted", "every guess": f"replan (+{shift}), every guess"}
    for label, obstacles in (("open", None), ("obstacle", np.array([[1.0, 5.0, 0.5]]))):
        first = plan(x0, tracking_guess(dynamics, settings, x0, goal), obstacles)
        x_next = first.states[shift].copy()  # where the previous plan says the drone is after 1 s
        # the first plan (from rest, 5 m from the goal) is a harder problem than a replan 1 s on:
        # the replan's cold and warm cases share the problem, so they show what the warm start buys
        cases = {
            "cold": lambda: plan(x0, tracking_guess(dynamics, settings, x0, goal), obstacles),
            "replan cold": lambda: plan(x_next, tracking_guess(dynamics, settings, x_next, goal), obstacles),
            "warm": lambda: plan(x_next, warm_start(dynamics, settings, x_next, first, shift), obstacles),
            "every guess": lambda: plan(
                x_next, replan_guesses(dynamics, settings, x_next, goal, first, shift, obstacles), obstacles),
        }
        for name, work in cases.items():
            result = work()  # the first call may compile
            seconds = timed[label, name] = median_time(work, repeats=solves)
            print(f"  {label:8s} {titles[name]:38s} {seconds * 1e3:7.3f} ms  {result.iterations:2d} iterations  "
                  f"= {seconds / jacobians:5.1f} Jacobian passes  (cost {result.cost:.2f}, {result.status})")
    record_figure("ilqr_warm", timed["open", "warm"] * 1e3,
                  f"{timed['open', 'warm'] / jacobians:.1f} Jacobian passes of {jacobians * 1e6:.0f} us; the same replan "
                  f"from the tracking guess {timed['open', 'replan cold'] * 1e3:.2f} ms, with every guess "
                  f"{timed['open', 'every guess'] * 1e3:.2f} ms; beside an obstacle {timed['obstacle', 'warm'] * 1e3:.2f} ms")
    record_figure("ilqr_cold", timed["open", "cold"] * 1e3,
                  f"{timed['open', 'cold'] / jacobians:.1f} Jacobian passes; beside an obstacle "
                  f"{timed['obstacle', 'cold'] * 1e3:.2f} ms")


def section_experts() -> None:
    """Real-time factor of whole expert episodes (simulated time / wall time), one episode per
    batch, against the env alone, and 64 episodes a batch as the suite flies them. The episodes
    are the suite's: chunks of :func:`agents.evaluation.run_chunk`."""
    from agents.evaluation import Chunk, run_chunk
    from baselines import ILQRExpert, InfoExpert, PDExpert

    experts = {"PD": PDExpert, "iLQR": ILQRExpert}
    setups = [("paper_open", {"scenario": "paper_open", "noise": "none"}, [0] * REPEATS),
              ("paper_obstacle", {"scenario": "paper_obstacle", "noise": "none"}, [0] * REPEATS),
              ("random, median of 10", {}, list(range(10)))]
    one_a_batch: dict[tuple[str, str], float] = {}
    for label, kwargs, seeds in setups:
        env = gym.make("DroneRad-v7", **kwargs)
        for name, make in experts.items():
            runs = [run_chunk(Chunk(label, kwargs, name, seed, 1), make)[0] for seed in seeds]
            simulated = statistics.median(r.time_s for r in runs)
            wall = statistics.median(r.wall_time_s for r in runs)
            factor = statistics.median(r.time_s / r.wall_time_s for r in runs)
            # reference in the same run: the env alone, hovering for the same number of steps
            steps = round(simulated / env.unwrapped.config.control_period)
            hover = np.zeros(2, dtype=np.float32)
            env_alone = median_time(lambda: (env.reset(seed=seeds[0]), [env.step(hover) for _ in range(steps)]), repeats=REPEATS)
            captured = sum(r.success for r in runs)
            one_a_batch[label, name] = factor
            print(f"experts      {name:4s} {label:20s} {simulated:5.1f} s simulated in {wall:6.3f} s = {factor:4.0f}x real time"
                  f"  (the env alone {env_alone * 1e3:5.1f} ms: expert + env = {wall / env_alone:4.1f}x env; captured {captured}/{len(runs)})")
    # as the suite flies them: the random scenes 64 to a batch (one vector env, the expert
    # acting on every row at once), the batch's simulated time over its wall time
    record_figure("expert_one", one_a_batch["random, median of 10", "iLQR"],
           f"PD {one_a_batch['random, median of 10', 'PD']:.0f}x; the paper's open run {one_a_batch['paper_open', 'iLQR']:.0f}x")
    batches: dict[str, list[float]] = {}
    for name, make in {**experts, "Info": InfoExpert}.items():
        run_chunk(Chunk("random", {}, name, 0, 64), make)  # (the first batch of 64 may compile the parallel step)
        factors = []
        for repeat in range(3):
            runs = run_chunk(Chunk("random", {}, name, 100 + 64 * repeat, 64), make)
            factors.append(sum(r.time_s for r in runs) / sum(r.wall_time_s for r in runs))
        print(f"experts      {name:4s} {'random, 64 a batch':20s} {statistics.median(factors):5.0f}x real time, the median of 3 "
              f"batches ({min(factors):.0f}-{max(factors):.0f}x): the episodes' simulated time over the batch's wall time")
        batches[name] = factors
    record_figure("expert_batch", statistics.median(batches["iLQR"]),
           f"{min(batches['iLQR']):.0f}-{max(batches['iLQR']):.0f}x over 3 batches; Info {statistics.median(batches['Info']):.0f}x, "
           f"PD {statistics.median(batches['PD']):.0f}x")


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
    from stable_baselines3.common.logger import Logger

    from agents.train import load_hyperparams, make_model, make_training_env

    config = load_hyperparams()
    torch.set_num_threads(int(config.get("torch_threads", 1)))
    rollout = config["n_envs"] * config["n_steps"]

    def dronerad():
        return make_model(config, make_training_env(config, config["n_envs"], seed=0), seed=0)

    def quiet(model):
        # a logger that writes nothing: SB3's default makes an empty SB3-<date> folder in the temp dir at every learn()
        model.set_logger(Logger(folder=None, output_formats=[]))
        return model

    def cartpole():
        return quiet(PPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4, seed=0), seed=0, device="cpu"))

    def cartpole_same_updates():
        # the shipped config's update schedule and network on CartPole: the same rollout size,
        # epochs, minibatch and net, so the ratio is the environment's, not fewer gradient steps
        return quiet(PPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4, seed=0), n_steps=rollout // 4,
                         batch_size=config["batch_size"], n_epochs=config["n_epochs"],
                         policy_kwargs=dict(net_arch=list(config["policy_kwargs"]["net_arch"])), seed=0, device="cpu"))

    updates = config["n_epochs"] * rollout // config["batch_size"] / rollout
    default_updates = 10 * 8192 // 64 / 8192
    passes = []
    for _ in range(2):  # twice, interleaved, so that drift shows
        ours = _training_rate(dronerad, 8 * rollout)
        reference = _training_rate(cartpole, 4 * 2048 * 3)
        same = _training_rate(cartpole_same_updates, 3 * rollout)
        print(f"training     PPO {ENV_ID} ({config['n_envs']} envs, one native vector env) {ours:8.0f} steps/s   "
              f"SB3 default PPO CartPole-v1 (4 DummyVecEnv) {reference:7.0f} steps/s   ratio {ours / reference:5.2f} "
              f"(minibatch updates per sample {updates:.4f} against {default_updates:.4f})")
        print(f"training     the same against CartPole-v1 at the shipped config's updates per sample and network "
              f"{same:7.0f} steps/s   ratio {ours / same:5.2f}")
        passes.append((ours, reference, same))
    record_figure("training", statistics.median(ours / same for ours, _, same in passes),
                  "two passes: " + " and ".join(f"{ours:.0f}" for ours, _, _ in passes) + " samples/s, "
                  + " and ".join(f"{ours / reference:.2f}x" for ours, reference, _ in passes)
                  + " SB3's default PPO on CartPole per sample")


SECTIONS = {"env": section_env, "belief": section_belief, "ilqr": section_ilqr, "experts": section_experts,
            "training": section_training}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    # no argparse ``choices`` here: with ``nargs="*"`` they reject an empty list on some Pythons
    parser.add_argument("sections", nargs="*", metavar="section", help=f"sections to run, of {', '.join(SECTIONS)} (default: all)")
    parser.add_argument("--output", type=Path, metavar="DIR",
                        help="also write bench.json and bench.md (this run's figures against the targets) into DIR")
    args = parser.parse_args()
    unknown = [name for name in args.sections if name not in SECTIONS]
    if unknown:
        parser.error(f"unknown sections {unknown}; the sections are {list(SECTIONS)}")
    sections = list(args.sections or SECTIONS)
    if args.output is not None:  # before the run, not after minutes of it
        try:
            args.output.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            parser.error(f"--output {args.output}: {error}")
    for name in sections:
        SECTIONS[name]()
    if args.output is not None:
        write_report(args.output, sections)
        print(f"wrote {args.output / 'bench.json'} and {args.output / 'bench.md'}")


if __name__ == "__main__":
    main()
