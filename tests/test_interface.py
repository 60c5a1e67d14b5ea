"""The interface policies use: ``EnvView`` on every form of the env, ``Frame`` in world coordinates with every obstacle."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import NormalizeObservation
from stable_baselines3.common.vec_env import DummyVecEnv

import drone_rad_env  # noqa: F401 (registers the ids)
from drone_rad_env import DroneRadVectorEnv, EnvView, Frame, KnownScene, Posterior

KEYWORDS = {"tier": "cluttered", "min_obstacles": 7, "observed_obstacles": 4}  # more obstacles than slots


def scalar():
    return gym.make("DroneRad-v7", **KEYWORDS)


def vector():
    return DroneRadVectorEnv(3, **KEYWORDS)


def sb3_vec():
    return DummyVecEnv([scalar for _ in range(3)])


def reset(env, seed=5):
    if isinstance(env, DummyVecEnv):
        env.seed(seed)
        return env.reset()
    obs, _ = env.reset(seed=seed)
    return obs


def truth_of(env):
    """The drones' states and the scenes, read from the simulations behind ``env``."""
    if isinstance(env, DummyVecEnv):
        sims = [e.unwrapped._sim for e in env.envs]
        return np.concatenate([s.state for s in sims]), np.concatenate([s.obstacles for s in sims])
    sim = env.unwrapped._sim
    return sim.state, sim.obstacles


@pytest.mark.parametrize("make_env", [scalar, vector, sb3_vec], ids=["gym.make", "vector", "DummyVecEnv"])
def test_env_view_on_every_form_of_the_env(make_env):
    env = make_env()
    view = EnvView(env)
    n = 1 if make_env is scalar else 3
    assert view.config.min_obstacles == 7 and view.layout.observed_obstacles == 4
    obs = reset(env)
    scene, posterior, truth = view.known_scene(), view.posterior(), view.true_source()
    assert isinstance(scene, KnownScene) and isinstance(posterior, Posterior)
    assert len(scene) == len(posterior) == len(truth) == n
    state, obstacles = truth_of(env)
    np.testing.assert_array_equal(scene.obstacles, obstacles)
    assert np.all(np.sum(scene.obstacles[..., 2] > 0, axis=1) >= 7)  # every obstacle, beyond the 4 slots
    frame = view.frame(obs)
    assert isinstance(frame, Frame) and frame.state.shape == (n, 6)
    np.testing.assert_allclose(frame.state, state, atol=1e-5)  # world coordinates, from float32 features
    np.testing.assert_array_equal(frame.obstacles, obstacles)
    np.testing.assert_array_equal(frame.obstacle_present, obstacles[..., 2] > 0)
    assert frame.episode_start.all() and frame.new_reading.all()
    np.testing.assert_allclose(frame.estimate, posterior.estimate.position, atol=1e-5)
    np.testing.assert_array_equal(frame.estimate_reliable, posterior.estimate.reliable)
    np.testing.assert_allclose(frame.bounds, np.column_stack([scene.arena[:, :2], np.zeros(n), scene.arena[:, 2]]))
    # after a step: neither the episode's start nor (mid-interval) a reading
    actions = np.zeros((n, 2), dtype=np.float32)
    step = env.step(actions[0] if make_env is scalar else actions)
    frame = view.frame(step[0])
    assert not frame.episode_start.any() and not frame.new_reading.any()
    np.testing.assert_allclose(frame.state, truth_of(env)[0], atol=1e-5)


def test_frame_decode_of_a_single_observation_and_rows():
    env = scalar()
    obs, _ = env.reset(seed=0)
    view = EnvView(env)
    frame = view.frame(obs)  # [D] as a batch of one
    assert frame.state.shape == (1, 6)
    np.testing.assert_allclose(frame.state[0], env.unwrapped.state, atol=1e-5)
    envs = vector()
    frame = EnvView(envs).frame(envs.reset(seed=0)[0])
    row = frame.rows([2])
    np.testing.assert_array_equal(row.state, frame.state[[2]])
    np.testing.assert_array_equal(row.obstacles, frame.obstacles[[2]])


def test_frame_refuses_observations_that_are_not_the_envs():
    envs = vector()
    obs, _ = envs.reset(seed=0)
    view = EnvView(envs)
    with pytest.raises(ValueError, match="2 observations for an environment of 3"):
        view.frame(obs[:2])
    with pytest.raises(ValueError, match="shape"):
        view.frame(obs[:, :-1])
    scene = view.known_scene()
    with pytest.raises(ValueError, match=r"arena must be \[3, 3\]"):
        Frame.decode(view.layout, obs, KnownScene(obstacles=scene.obstacles, arena=scene.arena[:, :2], background=scene.background))
    wrapped = NormalizeObservation(scalar())
    obs, _ = wrapped.reset(seed=0)
    for _ in range(3):
        obs, *_ = wrapped.step(wrapped.action_space.sample())
    with pytest.raises(ValueError, match="NormalizeObservation"):
        EnvView(wrapped).frame(obs)


def test_rows_and_concatenation_of_scenes_and_posteriors():
    envs = vector()
    envs.reset(seed=1)
    scene, posterior = envs.known_scene(), envs.posterior()
    one = scene.row(1)
    assert len(one) == 1
    np.testing.assert_array_equal(one.obstacles[0], scene.obstacles[1])
    part = posterior.row([0, 2])
    assert len(part) == 2
    np.testing.assert_array_equal(part.log_mass, posterior.log_mass[[0, 2]])
    np.testing.assert_array_equal(part.estimate.position, posterior.estimate.position[[0, 2]])
    joined = Posterior.concatenate([posterior.row(0), posterior.row([1, 2])])
    for name in ("log_mass", "cell_x", "cell_y", "strength", "strength_sd"):
        np.testing.assert_array_equal(getattr(joined, name), getattr(posterior, name))
    np.testing.assert_array_equal(joined.estimate.credible_radius, posterior.estimate.credible_radius)
    with pytest.raises(ValueError, match="at least one posterior"):  # (not an IndexError)
        Posterior.concatenate([])


def test_the_posterior_describes_the_cells():
    env = scalar()
    env.reset(seed=2)
    posterior = env.unwrapped.posterior()
    arena = env.unwrapped.known_scene().arena[0]
    np.testing.assert_allclose(posterior.cell_x[0], arena[0] + (np.arange(30) + 0.5) * (arena[1] - arena[0]) / 30)
    np.testing.assert_allclose(posterior.cell_y[0], (np.arange(20) + 0.5) * arena[2] / 20)
    low, high = env.unwrapped.config.belief.prior_strength_range(env.unwrapped.config.source_strength)
    assert np.all((posterior.strength >= low * (1 - 1e-12)) & (posterior.strength <= high * (1 + 1e-12))) and np.all(posterior.strength_sd > 0)
    np.testing.assert_allclose(np.exp(posterior.log_mass).sum(), 1.0, atol=1e-9)


def test_env_view_refuses_other_envs():
    with pytest.raises(ValueError, match="a DroneRad environment is needed"):
        EnvView(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="a DroneRad environment is needed"):
        EnvView(DummyVecEnv([lambda: gym.make("CartPole-v1")]))
    sync = gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="sync")  # each copy apart: no batch scene
    with pytest.raises(ValueError, match="vector_entry_point"):
        EnvView(sync)
    sync.close()


def test_an_expert_refuses_the_observation_of_another_environment():
    """A policy reads the known scene of the env it was built on: another env's observation (a
    different background, another arena) is refused, not flown into the other scene's obstacles."""
    from baselines import ILQRExpert

    built_on, other = gym.make("DroneRad-v7", tier="cluttered"), gym.make("DroneRad-v7", tier="cluttered")
    own, _ = built_on.reset(seed=100)
    foreign, _ = other.reset(seed=200)
    expert = ILQRExpert(built_on)
    with pytest.raises(ValueError, match="not of this environment's scene"):
        expert.predict(foreign)
    expert.predict(own, episode_start=np.array([True]))
    wide = gym.make("DroneRad-v7", arena=drone_rad_env.Arena(-8.0, 12.0, 10.0))
    foreign, _ = wide.reset(seed=100)
    with pytest.raises(ValueError, match="walls 20 m apart"):
        ILQRExpert(built_on).predict(foreign)


def test_another_environment_s_observation_is_refused_by_its_obstacles_alone():
    """Two envs alike in background and arena, each with four obstacles: the obstacle slots tell
    one's observation from the other's (every slot must show one of the scene's obstacles, and as
    many slots must be filled as it has), and each env's own observations pass, step after step."""
    from baselines import ILQRExpert

    keywords = dict(background=(50.0, 50.0), min_obstacles=4, max_obstacles=4)
    built_on, other = gym.make("DroneRad-v7", **keywords), gym.make("DroneRad-v7", **keywords)
    own, _ = built_on.reset(seed=1)
    foreign, _ = other.reset(seed=2)
    expert = ILQRExpert(built_on)
    with pytest.raises(ValueError, match=r"not of this environment's scene: .*4 obstacle slot\(s\) filled"):
        expert.predict(foreign)
    for _ in range(40):
        action, _ = expert.predict(own)
        own, _, terminated, truncated, _ = built_on.step(action)
        if terminated or truncated:
            break
    fewer = gym.make("DroneRad-v7", background=(50.0, 50.0), min_obstacles=2, max_obstacles=2)
    foreign, _ = fewer.reset(seed=1)
    with pytest.raises(ValueError, match="2 obstacle slot"):
        expert.predict(foreign)


def test_a_batch_whose_sub_environments_fly_differently_is_refused_by_name():
    """A policy built on an SB3 VecEnv reads one configuration: sub-environments that differ in a
    setting it flies by are refused, naming it; sub-environments of other tiers (other scenes) are not."""
    from baselines import ILQRExpert, PDExpert

    mixed = DummyVecEnv([lambda: gym.make("DroneRad-v7"), lambda: gym.make("DroneRad-v7", control_period=0.05)])
    with pytest.raises(ValueError, match=r"sub-environment 1's control_period is 0.05, sub-environment 0's 0.1"):
        PDExpert(mixed)
    tiers = DummyVecEnv([lambda: gym.make("DroneRad-v7"), lambda: gym.make("DroneRad-v7", tier="cluttered"),
                         lambda: gym.make("DroneRad-v7", tier="weak", noise="none")])
    expert = ILQRExpert(tiers)
    action, _ = expert.predict(tiers.reset())
    assert action.shape == (3, 2)
