"""The experts: PD and iLQR in Algorithm 1, the information-seeking expert and the oracle, in the DroneRad environments."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import drone_rad_env  # noqa: F401
from baselines import ILQRExpert, ILQRSettings, InfoExpert, OracleExpert, PDExpert, PDGains, pd_control
from baselines.info_expert import information_gain
from drone_rad_env import Obstacle, PlanarQuadrotor, QuadrotorParams, Scenario, make_preset

CONTROL_PERIOD = 0.1  # the env's control period [s], the zero-order hold of every action
PHYSICS_SUBSTEPS = 2  # the env's RK4 substeps per control period

EXPERTS = {
    "PD": lambda env: PDExpert(env),
    "iLQR high cost": lambda env: ILQRExpert(env, settings=ILQRSettings.paper_high_cost()),
    "iLQR low cost": lambda env: ILQRExpert(env, settings=ILQRSettings.paper_low_cost()),
}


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


# ----------------------------------------------------------------------------------------------
# The paper's set-ups
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(EXPERTS))
def test_experts_capture_the_source_on_paper_open_without_noise(name):
    env = gym.make("DroneRad-v1", scenario="paper_open", noise="none")
    info, steps = fly(env, EXPERTS[name](env))
    assert info["is_success"], f"{name}: {info['cause']} after {steps} steps"
    assert info["cause"] == "capture"
    assert info["distance"] <= env.unwrapped.config.capture_radius
    assert steps < env.spec.max_episode_steps


def test_ilqr_captures_on_paper_obstacle_without_entering_the_obstacle():
    env = gym.make("DroneRad-v1", scenario="paper_obstacle", noise="none")
    (obstacle,) = make_preset("paper_obstacle").obstacles
    clearances = []

    def check(env, expert, info):
        distance = np.hypot(*(env.unwrapped.state[:2] - np.array(obstacle.center)))
        clearances.append(distance - obstacle.radius)
        assert info["cause"] != "collision"

    info, steps = fly(env, ILQRExpert(env), on_step=check)
    assert info["is_success"] and info["cause"] == "capture"
    assert len(clearances) == steps
    assert min(clearances) > 0.0, f"entered the obstacle's disc: clearance {min(clearances):.3f} m"


# ----------------------------------------------------------------------------------------------
# Random scenes with obstacles and counting noise, through stable-baselines3
# ----------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_ilqr_success_rate_on_random_noisy_scenes_through_evaluate_policy():
    """The default DroneRad-v1 (0-4 obstacles, Poisson counts), 80 episodes over 4 envs."""
    n_envs, episodes, seed = 4, 80, 0
    vec_env = DummyVecEnv([lambda: Monitor(gym.make("DroneRad-v1")) for _ in range(n_envs)])
    vec_env.seed(seed)
    causes = []

    def count(locals_, globals_):
        if locals_["done"]:
            info = locals_["info"]
            assert "episode" in info  # the Monitor's record of a real episode end
            causes.append((info["cause"], bool(info["is_success"])))

    rewards, lengths = evaluate_policy(
        ILQRExpert(vec_env), vec_env, n_eval_episodes=episodes, deterministic=True,
        return_episode_rewards=True, callback=count,
    )
    vec_env.close()
    assert len(rewards) == len(lengths) == len(causes) == episodes
    successes = sum(success for _, success in causes)
    assert all(success == (cause == "capture") for cause, success in causes)
    assert {cause for cause, _ in causes} <= {"capture", "collision", "out_of_arena", "time_limit"}
    summary = {cause: [c for c, _ in causes].count(cause) for cause, _ in causes}
    assert successes / episodes >= 0.95, summary
    assert summary.get("collision", 0) == 0, summary


# ----------------------------------------------------------------------------------------------
# Stability of the PD loop under the env's zero-order hold
# ----------------------------------------------------------------------------------------------


def pd_closed_loop(quad, goal, flip_moment=False):
    """One env step of the PD law: ``s -> step(s, pd_control(s, goal), 0.1 s, 2 substeps)``."""

    def step(state):
        control = pd_control(state, goal, quad.params)
        if flip_moment:  # eq. 12 with the sign as printed
            control = control * np.array([1.0, -1.0])
        return quad.step(state, control, CONTROL_PERIOD, PHYSICS_SUBSTEPS)

    return step


def jacobian(f, x, h=1e-6):
    """Central finite differences of ``f`` at ``x``."""
    columns = []
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = h
        columns.append((f(x + dx) - f(x - dx)) / (2 * h))
    return np.stack(columns, axis=1)


def test_pd_closed_loop_is_stable_and_the_printed_moment_sign_is_not():
    quad = PlanarQuadrotor(QuadrotorParams())
    goal = np.array([2.0, 3.0])
    hover = np.array([*goal, 0.0, 0.0, 0.0, 0.0])
    step = pd_closed_loop(quad, goal)
    np.testing.assert_allclose(step(hover), hover, atol=1e-12)  # hover at the goal is a fixed point

    moduli = np.abs(np.linalg.eigvals(jacobian(step, hover)))
    assert moduli.max() < 1.0, moduli
    assert moduli.max() < 0.99  # with a margin: not marginally stable

    # A small perturbation from hover decays.
    state = hover + np.array([0.2, -0.15, 0.05, 0.1, -0.1, 0.3])
    initial = np.linalg.norm(state - hover)
    norms = []
    for _ in range(300):  # 30 s
        state = step(state)
        norms.append(np.linalg.norm(state - hover))
    assert max(norms) < 5 * initial
    assert norms[-1] < 1e-4 * initial

    # Eq. 12 as printed (the opposite moment sign) makes the attitude loop, and so the whole loop, unstable.
    flipped = pd_closed_loop(quad, goal, flip_moment=True)
    np.testing.assert_allclose(flipped(hover), hover, atol=1e-12)
    flipped_moduli = np.abs(np.linalg.eigvals(jacobian(flipped, hover)))
    assert flipped_moduli.max() > 1.0, flipped_moduli


# ----------------------------------------------------------------------------------------------
# Scalar and vector envs
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["PD", "iLQR high cost"])
def test_experts_act_the_same_in_the_scalar_and_the_vector_env(name):
    seed, n, steps = 7, 3, 40
    make = EXPERTS[name]
    vec_env = gym.make_vec("DroneRad-v1", num_envs=n)
    scalar_envs = [gym.make("DroneRad-v1") for _ in range(n)]
    vec_expert, scalar_experts = make(vec_env), [make(env) for env in scalar_envs]
    vec_obs, _ = vec_env.reset(seed=seed)
    scalar_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(scalar_envs)]
    for _ in range(steps):
        np.testing.assert_allclose(vec_obs, np.stack(scalar_obs), rtol=0, atol=1e-6)
        vec_action, _ = vec_expert.predict(vec_obs)
        scalar_action = [expert.predict(obs)[0] for expert, obs in zip(scalar_experts, scalar_obs)]
        assert vec_action.shape == (n, 2) and scalar_action[0].shape == (2,)
        np.testing.assert_allclose(vec_action, np.stack(scalar_action), rtol=0, atol=1e-6)
        vec_obs, _, terminated, truncated, _ = vec_env.step(vec_action)
        results = [env.step(action) for env, action in zip(scalar_envs, scalar_action)]
        scalar_obs = [r[0] for r in results]
        np.testing.assert_array_equal(terminated, [r[2] for r in results])
        if terminated.any():  # the vector env restarts an ended one at the next step, the scalar env at reset
            break
    assert np.any(vec_action != 0.0)
    vec_env.close()


# ----------------------------------------------------------------------------------------------
# The stop criterion of Algorithm 1
# ----------------------------------------------------------------------------------------------


def test_stop_criterion_is_reported_during_the_approach_on_paper_open():
    """``|x_cur - x_g| <= epsilon`` and ``|x_g - x_gp| <= delta`` with a reliable estimate, at a reading.

    With the default 0.5 m capture radius the episode ends by capture before this stricter test
    holds, so the approach is continued with a 0.1 m capture radius.
    """
    env = gym.make("DroneRad-v1", scenario="paper_open", noise="none", capture_radius=0.1)
    expert = PDExpert(env)
    obs, info = env.reset(seed=0)
    met = []
    while True:
        action, _ = expert.predict(obs)
        if expert.stop_criterion_met[0]:
            goal = expert.goal[0]
            met.append((info["new_reading"], np.linalg.norm(env.unwrapped.state[:2] - goal), info["estimate_reliable"]))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert info["is_success"]
    assert met, "the stop criterion never held"
    first_reading, distance, reliable = met[0]
    assert first_reading and reliable  # it is tested when a reading arrives, with a reliable estimate
    assert distance <= expert.epsilon
    np.testing.assert_allclose(expert.goal[0], env.unwrapped.scenario.source, atol=0.5)


# ----------------------------------------------------------------------------------------------
# The hard scenes of the random distribution
# ----------------------------------------------------------------------------------------------

# An obstacle right on the line of sight from the start to a faint, distant source.
BLOCKED_LINE_OF_SIGHT = Scenario(
    source=(3.17, 8.33), strength=7255.0, start=(-2.57, 1.34, 0.0, 0.0, 0.0, 0.0),
    obstacles=(Obstacle(center=(-0.71, 3.62), radius=0.76),), background=59.5,
)
# A faint source 12 m away behind four attenuating obstacles: the first readings are near
# background and fit a strong source shielded behind the nearest obstacle.
FAINT_BEHIND_SHIELDS = Scenario(
    source=(8.66, 8.81), strength=9013.0, start=(-0.85, 1.56, 0.0, 0.0, 0.0, 0.0),
    obstacles=(Obstacle(center=(5.79, 7.37), radius=0.66, mu=1.73), Obstacle(center=(-1.87, 4.25), radius=0.87, mu=0.55),
               Obstacle(center=(1.38, 3.06), radius=0.86, mu=1.70), Obstacle(center=(1.53, 6.82), radius=0.59, mu=1.67)),
    background=62.9,
)


@pytest.mark.parametrize("make", [ILQRExpert, InfoExpert], ids=["iLQR", "Info"])
@pytest.mark.parametrize("scenario", [BLOCKED_LINE_OF_SIGHT, FAINT_BEHIND_SHIELDS], ids=["blocked", "shielded"])
def test_experts_find_the_source_in_hard_scenes(scenario, make):
    env = gym.make("DroneRad-v1", scenario=scenario, noise="none")
    info, steps = fly(env, make(env))
    assert info["cause"] == "capture", (info["cause"], info["estimate"])


def run_batch(make, n, seed, **keywords):
    """Episodes of the policy ``make(env)`` in one vector env: the time to capture per episode (NaN if not) and the causes."""
    env = gym.make_vec("DroneRad-v1", num_envs=n, vectorization_mode="vector_entry_point", **keywords)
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


# ----------------------------------------------------------------------------------------------
# The information-seeking expert and the oracle
# ----------------------------------------------------------------------------------------------


def test_information_gain_is_zero_when_every_cell_predicts_alike_and_the_entropy_when_all_differ():
    log_mass = np.log(np.array([0.5, 0.25, 0.25]))
    same = information_gain(log_mass, np.full((1, 3), 100.0))
    np.testing.assert_allclose(same, 0.0, atol=1e-12)
    apart = information_gain(log_mass, np.array([[10.0, 1000.0, 100000.0]]))  # far apart in every reading's noise
    entropy = -(np.exp(log_mass) * log_mass).sum()
    np.testing.assert_allclose(apart, entropy, rtol=1e-6)
    between = information_gain(log_mass, np.array([[100.0, 110.0, 121.0]]))  # within a few sigma: partial
    assert 0.0 < between[0] < entropy


def test_information_seeking_expert_measures_where_the_posterior_is_uncertain_then_chases():
    env = gym.make("DroneRad-v1")
    expert = InfoExpert(env)
    obs, info = env.reset(seed=5)
    gains, chased = [], []
    while True:
        action, _ = expert.predict(obs)
        if info["new_reading"]:
            (gains if info["estimate_radius"] > expert.tight_radius else chased).append(expert.last_gains[0])
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert info["is_success"]
    assert gains and np.isfinite(gains).all() and max(gains) > 0.05  # it chose points for what they tell
    assert all(np.isnan(g) for g in chased)  # and chased a tight posterior without weighing information


@pytest.mark.parametrize("tier", ["default", "weak", "shielded", "cluttered"])
def test_information_seeking_expert_and_oracle_capture_in_every_tier(tier):
    oracle, _ = run_batch(OracleExpert, 16, 4_000_000, tier=tier)
    info, causes = run_batch(InfoExpert, 16, 4_000_000, tier=tier)
    assert np.isfinite(oracle).all()
    assert np.isfinite(info).sum() >= 15, list(causes)
    assert "collision" not in causes.tolist() and "out_of_arena" not in causes.tolist()
    shared = np.isfinite(info)
    assert np.median(info[shared]) > np.median(oracle[shared])  # nobody beats the source's position handed over


def test_oracle_reads_the_truth_with_frozen_settings_and_is_the_fastest():
    env = gym.make_vec("DroneRad-v1", num_envs=2)
    oracle = OracleExpert(env)
    frozen = ILQRSettings.preset("oracle")
    for f in dataclasses.fields(frozen):
        assert np.array_equal(getattr(oracle.settings, f.name), getattr(frozen, f.name)), f.name
    obs, _ = env.reset(seed=9)
    oracle.predict(obs)
    np.testing.assert_allclose(oracle.goal, env.unwrapped.true_source(), atol=1e-9)  # the truth, before any estimate
    oracle_times, _ = run_batch(OracleExpert, 24, 4_100_000)
    ilqr_times, _ = run_batch(ILQRExpert, 24, 4_100_000)
    shared = np.isfinite(oracle_times) & np.isfinite(ilqr_times)
    assert shared.sum() >= 22
    assert np.median(oracle_times[shared]) < np.median(ilqr_times[shared])


def test_experts_refuse_observations_that_are_not_the_environments_own():
    env = gym.wrappers.NormalizeObservation(gym.make("DroneRad-v1"))
    expert = ILQRExpert(env)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match="NormalizeObservation"):
        expert.predict(obs)


def test_experts_refuse_observations_that_are_not_real_numbers_or_not_flat():
    env = gym.make("DroneRad-v1")
    obs, _ = env.reset(seed=0)
    belief_map = gym.make("DroneRad-v1", observation="belief_map")
    observation, _ = belief_map.reset(seed=0)
    for make in (PDExpert, ILQRExpert, InfoExpert):
        expert = make(env)
        for bad in (obs + 0j, obs.astype(str), obs > 0):
            with pytest.raises(ValueError, match="real numbers"):
                expert.predict(bad)
        with pytest.raises(ValueError, match=r"dict with keys \['belief', 'features'\].*needs the flat observation"):
            make(belief_map).predict(observation)
        assert make(belief_map).predict(observation["features"])[0].shape == (2,)  # the same layout as the flat one


def test_the_oracles_loop_settings_do_not_follow_the_loops_defaults(monkeypatch):
    from baselines.ilqr_expert import ILQRExpert as ILQR
    from baselines.info_expert import ORACLE_LOOP
    from baselines.replanning import ReplanningExpert

    env = gym.make("DroneRad-v1")
    before = OracleExpert(env)
    assert {name: getattr(before, name) for name in ORACLE_LOOP} == dict(ORACLE_LOOP)
    changed = {name: value * 2 for name, value in ReplanningExpert.__init__.__kwdefaults__.items()}
    monkeypatch.setattr(ReplanningExpert.__init__, "__kwdefaults__", changed)
    monkeypatch.setattr(ILQR.__init__, "__defaults__", (None, False))
    assert ILQRExpert(env).epsilon == 2 * ORACLE_LOOP["epsilon"] and not ILQRExpert(env).detours  # the defaults moved
    oracle = OracleExpert(env)
    assert {name: getattr(oracle, name) for name in ORACLE_LOOP} == dict(ORACLE_LOOP)


def test_experts_see_every_obstacle_beyond_the_observations_slots():
    """Eight obstacles, one observation slot: the iLQR still plans around all of them."""
    env = gym.make("DroneRad-v1", tier="cluttered", observed_obstacles=1)
    expert = ILQRExpert(env)
    obs, _ = env.reset(seed=3)
    frame = expert.view.frame(obs)
    assert frame.obstacle_present.sum() == len(env.unwrapped.scenario.obstacles) >= 5
    times, causes = run_batch(ILQRExpert, 12, 4_200_000, tier="cluttered", observed_obstacles=1)
    assert "collision" not in causes.tolist()


# ----------------------------------------------------------------------------------------------
# Argument checks
# ----------------------------------------------------------------------------------------------


def test_bad_arguments_raise_value_errors_that_name_them():
    env = gym.make("DroneRad-v1")
    for name in ("epsilon", "delta", "exploration_step", "wall_margin", "obstacle_margin"):
        with pytest.raises(ValueError, match=name):
            PDExpert(env, **{name: -1.0})
        with pytest.raises(ValueError, match=name):
            ILQRExpert(env, **{name: float("nan")})
    with pytest.raises(ValueError, match="kp_x"):
        PDExpert(env, gains=PDGains(kp_x=0.0))
    with pytest.raises(ValueError, match="dt"):
        ILQRExpert(env, settings=ILQRSettings.paper_high_cost(dt=0.15))  # not a multiple of the 0.1 s period
    with pytest.raises(ValueError, match="dt"):
        ILQRExpert(env, settings=ILQRSettings.paper_high_cost(dt=0.05))  # shorter than one control period
    with pytest.raises(ValueError, match="DroneRad"):
        PDExpert(gym.make("CartPole-v1"))
    for name in ("reach", "progress_weight", "tight_radius"):
        with pytest.raises(ValueError, match=name):
            InfoExpert(env, **{name: -1.0})

    obs, _ = env.reset(seed=0)
    for expert in (PDExpert(env), ILQRExpert(env), InfoExpert(env), OracleExpert(env)):
        size = obs.shape[0]
        for bad in (obs[:-1], np.zeros((2, size + 1)), np.zeros((2, 3, size)), obs[None, :, None]):
            with pytest.raises(ValueError, match=rf"shape \[n, {size}\]"):
                expert.predict(bad)
        with pytest.raises(ValueError, match="finite"):
            expert.predict(np.full(size, np.nan))
        action, _ = expert.predict(obs)  # still usable after the errors
        assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
