"""The PD and iLQR experts of Algorithm 1 in the DroneRad environments."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import drone_rad_env  # noqa: F401
from baselines import ILQRExpert, ILQRSettings, PDExpert, PDGains, pd_control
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
    env = gym.make("DroneRad-v0", scenario="paper_open", noise="none")
    info, steps = fly(env, EXPERTS[name](env))
    assert info["is_success"], f"{name}: {info['cause']} after {steps} steps"
    assert info["cause"] == "capture"
    assert info["distance"] <= env.unwrapped.config.capture_radius
    assert steps < env.spec.max_episode_steps


def test_ilqr_captures_on_paper_obstacle_without_entering_the_obstacle():
    env = gym.make("DroneRad-v0", scenario="paper_obstacle", noise="none")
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


def test_ilqr_success_rate_on_random_noisy_scenes_through_evaluate_policy():
    """The default DroneRad-v0 (0-4 obstacles, Poisson counts), 80 episodes over 4 envs (about 20 s on 2 cores)."""
    n_envs, episodes, seed = 4, 80, 0
    vec_env = DummyVecEnv([lambda: Monitor(gym.make("DroneRad-v0")) for _ in range(n_envs)])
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
    vec_env = gym.make_vec("DroneRad-v0", num_envs=n)
    scalar_envs = [gym.make("DroneRad-v0") for _ in range(n)]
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
        assert not (terminated.any() or truncated.any()), "pick seeds whose episodes outlast the comparison"
        assert not any(r[2] or r[3] for r in results)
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
    env = gym.make("DroneRad-v0", scenario="paper_open", noise="none", capture_radius=0.1)
    expert = PDExpert(env)
    obs, info = env.reset(seed=0)
    x_min = env.unwrapped.scenario.arena.x_min  # the experts' goals are measured from the left wall
    met = []
    while True:
        action, _ = expert.predict(obs)
        if expert.stop_criterion_met[0]:
            goal = expert.goal[0] + [x_min, 0.0]
            met.append((info["new_reading"], np.linalg.norm(env.unwrapped.state[:2] - goal), info["estimate_reliable"]))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert info["is_success"]
    assert met, "the stop criterion never held"
    first_reading, distance, reliable = met[0]
    assert first_reading and reliable  # it is tested when a reading arrives, with a reliable estimate
    assert distance <= expert.epsilon
    np.testing.assert_allclose(expert.goal[0] + [x_min, 0.0], env.unwrapped.scenario.source, atol=0.5)


# ----------------------------------------------------------------------------------------------
# Exploration: the hard scenes of the random distribution
# ----------------------------------------------------------------------------------------------

# An obstacle right on the line of sight from the start to a faint, distant source: an
# exploration that alternated sides at each reading dithered in front of it until the time limit.
BLOCKED_LINE_OF_SIGHT = Scenario(
    source=(3.17, 8.33), strength=7255.0, start=(-2.57, 1.34, 0.0, 0.0, 0.0, 0.0),
    obstacles=(Obstacle(center=(-0.71, 3.62), radius=0.76),), background=59.5,
)
# A faint source 12 m away behind four attenuating obstacles: the first readings are near
# background and fit a strong source shielded inside the nearest obstacle.
FAINT_BEHIND_SHIELDS = Scenario(
    source=(8.66, 8.81), strength=9013.0, start=(-0.85, 1.56, 0.0, 0.0, 0.0, 0.0),
    obstacles=(Obstacle(center=(5.79, 7.37), radius=0.66, mu=1.73), Obstacle(center=(-1.87, 4.25), radius=0.87, mu=0.55),
               Obstacle(center=(1.38, 3.06), radius=0.86, mu=1.70), Obstacle(center=(1.53, 6.82), radius=0.59, mu=1.67)),
    background=62.9,
)


@pytest.mark.parametrize("scenario", [BLOCKED_LINE_OF_SIGHT, FAINT_BEHIND_SHIELDS], ids=["blocked", "shielded"])
def test_ilqr_finds_the_source_in_hard_scenes(scenario):
    env = gym.make("DroneRad-v0", scenario=scenario, noise="none")
    info, steps = fly(env, ILQRExpert(env))
    assert info["cause"] == "capture", (info["cause"], info["estimate"])


def test_exploration_spirals_to_one_side():
    """Before the estimate is reliable the waypoints turn about the estimate always the same way."""
    env = gym.make("DroneRad-v0", scenario=BLOCKED_LINE_OF_SIGHT, noise="none")
    expert = PDExpert(env)
    obs, info = env.reset(seed=0)
    turns = []
    while True:
        action, _ = expert.predict(obs)
        if info["new_reading"] and expert._readings[0] >= 4 and not info["estimate_reliable"]:
            position = env.unwrapped.state[:2] - [env.unwrapped.scenario.arena.x_min, 0.0]
            to_estimate = info["estimate"] - env.unwrapped.state[:2]
            to_goal = expert.goal[0] - position
            turns.append(np.sign(to_estimate[0] * to_goal[1] - to_estimate[1] * to_goal[0]))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert len(turns) >= 2
    assert len(set(turns)) == 1, turns


# ----------------------------------------------------------------------------------------------
# Argument checks
# ----------------------------------------------------------------------------------------------


def test_bad_arguments_raise_value_errors_that_name_them():
    env = gym.make("DroneRad-v0")
    for name in ("epsilon", "delta", "exploration_step", "climb", "wall_margin", "obstacle_margin"):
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

    obs, _ = env.reset(seed=0)
    for expert in (PDExpert(env), ILQRExpert(env)):
        size = obs.shape[0]
        for bad in (obs[:-1], np.zeros((2, size + 1)), np.zeros((2, 3, size)), obs[None, :, None]):
            with pytest.raises(ValueError, match=rf"shape \[n, {size}\]"):
                expert.predict(bad)
        with pytest.raises(ValueError, match="finite"):
            expert.predict(np.full(size, np.nan))
        action, _ = expert.predict(obs)  # still usable after the errors
        assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
