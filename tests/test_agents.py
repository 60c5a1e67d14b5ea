import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

import drone_rad_env  # noqa: F401
from agents.guidance import GuidanceLayer, GuidanceSettings, GuidanceWrapper, escape_deadlock, safe_acceleration
from agents.vec_env import make_vec_env
from baselines.replanning import Frame


def test_adapter_agrees_with_dummy_vec_env_over_scalar_envs():
    n, seed = 4, 21
    ours = make_vec_env(n, seed=seed)
    reference = DummyVecEnv([lambda: gym.make("DroneRad-v0") for _ in range(n)])
    reference.seed(seed)
    np.testing.assert_array_equal(ours.reset(), reference.reset())
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(200):
        actions = np.clip(rng.normal(0.0, 0.3, (n, 2)), -1, 1).astype(np.float32)
        ours.step_async(actions)
        reference.step_async(actions)
        obs, reward, done, infos = ours.step_wait()
        ref_obs, ref_reward, ref_done, ref_infos = reference.step_wait()
        np.testing.assert_array_equal(obs, ref_obs)
        np.testing.assert_array_equal(reward, ref_reward)
        np.testing.assert_array_equal(done, ref_done)
        for i in np.flatnonzero(done):
            np.testing.assert_array_equal(infos[i]["terminal_observation"], ref_infos[i]["terminal_observation"])
            assert infos[i]["TimeLimit.truncated"] == ref_infos[i].get("TimeLimit.truncated", False)
            assert infos[i]["is_success"] == ref_infos[i]["is_success"]
            ended += 1
    assert ended >= n


def frame_at(state, obstacles=(), arena=(-5.0, 10.0, 10.0)):
    """A one-row Frame for a drone in the given state (arena frame)."""
    from drone_rad_env import Scenario

    env = gym.make("DroneRad-v0", noise="none").unwrapped
    scenario = Scenario(source=(8.0, 8.0), start=tuple(state), obstacles=tuple(obstacles))
    obs, _ = env.reset(options={"scenario": scenario})
    return Frame.decode(env.layout, obs[None]), env


def test_safety_filter_leaves_a_safe_command_alone_and_corrects_an_unsafe_one():
    frame, _ = frame_at((0.0, 5.0, 0, 0, 0, 0))
    command = np.array([[1.0, 0.5]])
    np.testing.assert_allclose(safe_acceleration(frame, command), command, atol=1e-12)
    # flying at 3 m/s toward an obstacle 1 m ahead: the filter brakes
    frame, _ = frame_at((0.0, 5.0, 0, 3.0, 0, 0), obstacles=[(2.0, 5.0, 0.5)])
    safe = safe_acceleration(frame, np.array([[4.0, 0.0]]))
    assert safe[0, 0] < -1.0
    # near the ground, falling: the filter pushes up
    frame, _ = frame_at((0.0, 0.7, 0, 0, -2.0, 0))
    assert safe_acceleration(frame, np.array([[0.0, -4.0]]))[0, 1] > 0.0


def test_a_drone_at_rest_pushing_at_an_obstacle_is_turned_aside():
    """At the edge of the safety disc (h = 0) a command straight at the obstacle is cancelled by
    the filter; the deadlock escape turns it counter-clockwise, still within the barrier."""
    obstacle = (2.0, 5.0, 0.5)
    frame, _ = frame_at((1.0, 5.0, 0, 0, 0, 0), obstacles=[obstacle])
    command = np.array([[4.0, 0.0]])
    safe = safe_acceleration(frame, command)
    assert np.hypot(*safe[0]) < 0.1  # the deadlock
    escaped = escape_deadlock(frame, command, safe)
    assert escaped[0, 1] > 2.0 and escaped[0, 0] <= 0.05  # sideways (up), not into the obstacle
    np.testing.assert_allclose(safe_acceleration(frame, escaped), escaped, atol=1e-9)  # meets every barrier
    # a moving drone, or a command the filter leaves alone, is not touched
    moving, _ = frame_at((1.0, 5.0, 0, 0.0, 1.0, 0), obstacles=[obstacle])
    np.testing.assert_array_equal(escape_deadlock(moving, command, safe), safe)
    free = np.array([[0.0, 3.0]])
    np.testing.assert_array_equal(escape_deadlock(frame, free, safe_acceleration(frame, free)), safe_acceleration(frame, free))


def test_the_action_layer_keeps_a_greedy_pilot_out_of_obstacles():
    """Commands aimed straight at the true source, through whatever is in the way: no collision."""
    causes = []
    for seed in range(25):
        env = GuidanceWrapper(gym.make("DroneRad-v0", noise="none"))
        env.reset(seed=seed)
        source = np.array(env.unwrapped.scenario.source)
        while True:
            state = env.unwrapped.state
            command = np.clip(0.8 * (source - state[:2]) - 1.2 * state[3:5], -1, 1)
            _, _, terminated, truncated, info = env.step(command)
            if terminated or truncated:
                break
        causes.append(info["cause"])
    assert "collision" not in causes and "out_of_arena" not in causes
    assert causes.count("capture") >= 23


def test_guidance_layer_validation():
    with pytest.raises(ValueError, match="max_accel"):
        GuidanceSettings(max_accel=-1.0)
    with pytest.raises(ValueError, match="DroneRad"):
        GuidanceLayer(gym.make("CartPole-v1"))


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A run folder from a few thousand PPO steps on the adapter."""
    from agents.train import load_hyperparams, train

    config = load_hyperparams()
    config.update(n_envs=8, n_steps=64, batch_size=128, n_epochs=1, policy_kwargs={"net_arch": [16, 16]})
    config["eval"] = {"every_timesteps": 1024, "episodes": 2}
    return train(config, tmp_path_factory.mktemp("run"), seed=3, total_timesteps=2048, progress_bar=False)


def test_short_training_run_saves_reloads_and_predicts(short_run):
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from agents.agent import PPOAgent

    for name in ("model.zip", "vecnormalize.pkl", "config.yml", "eval/evaluations.npz"):
        assert (short_run / name).exists(), name
    env = gym.make("DroneRad-v0")
    agent = PPOAgent.load(env, short_run)
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs)
    assert action.shape == (2,) and env.action_space.contains(action)
    batch, _ = agent.predict(np.stack([obs, obs]))
    assert batch.shape == (2, 2)
    rewards, lengths = evaluate_policy(agent, Monitor(env), n_eval_episodes=1, return_episode_rewards=True)
    assert len(rewards) == 1 and lengths[0] >= 1


def test_loading_a_checkpoint_that_does_not_fit_the_env_is_an_error(short_run, tmp_path):
    from agents.agent import PPOAgent

    with pytest.raises(ValueError, match="shape"):
        PPOAgent.load(gym.make("DroneRad-v0", max_obstacles=2), short_run)
    with pytest.raises(ValueError, match="no model.zip"):
        PPOAgent.load(gym.make("DroneRad-v0"), tmp_path)


def test_shipped_checkpoint_fits_and_reaches_its_success_rate():
    """40 held-out scenes of the default DroneRad-v0 (seeds far from training's)."""
    from agents.agent import SHIPPED_CHECKPOINT, PPOAgent
    from agents.evaluation import run_episodes, summarise

    assert (SHIPPED_CHECKPOINT / "model.zip").exists(), "the trained checkpoint ships with the package"
    records, _ = run_episodes("counting_noise", "PPO", lambda env: PPOAgent.load(env), 40, 7_000_000)
    summary = summarise(records)[0]
    assert summary.success_rate >= 0.9
    assert summary.collision_rate == 0.0


def test_compare_on_a_tiny_suite_is_reproducible(tmp_path):
    from agents.compare import compare

    def run(folder):
        summaries = compare(episodes=2, seed=123, conditions=["paper", "open_field", "counting_noise"], output=folder, gif=False, progress=False)
        return [{k: v for k, v in vars(s).items() if k != "wall_time_s"} for s in summaries]

    first, second = run(tmp_path / "a"), run(tmp_path / "b")
    assert first == second
    assert {s["policy"] for s in first} == {"PD", "iLQR", "PPO"}
    for name in ("summary.md", "summary.csv", "episodes.csv", "results.json", "trajectories_paper.png",
                 "trajectories_open_field.png", "trajectories_counting_noise.png"):
        assert (tmp_path / "a" / name).exists(), name


def test_open_field_scenes_have_no_obstacles_but_the_default_observation():
    """The open field is flown in the default env (four obstacle slots, as the agent was trained),
    with scenes drawn without obstacles; the same seed gives the same scenes."""
    from agents.evaluation import condition_setup

    kwargs, scenes, count = condition_setup("open_field", 5, 42)
    assert count == 5 and len(scenes) == 5 and all(scene.obstacles == () for scene in scenes)
    assert condition_setup("open_field", 5, 42)[1] == scenes and condition_setup("open_field", 5, 43)[1] != scenes
    env = gym.make("DroneRad-v0", **kwargs)
    assert env.observation_space.shape == gym.make("DroneRad-v0").observation_space.shape
    env.reset(seed=0, options={"scenario": scenes[0]})
    assert env.unwrapped.scenario == scenes[0]


def test_shared_time_ratio_uses_only_episodes_both_policies_solve():
    from agents.evaluation import EpisodeRecord, shared_time_ratio

    def record(policy, seed, success, time_s):
        return EpisodeRecord("c", policy, seed, "random", success, "capture" if success else "time_limit", time_s,
                             0.0, 0.0, 0.0, 0.0)

    records = [record("PPO", 0, True, 4.0), record("iLQR", 0, True, 8.0),
               record("PPO", 1, True, 6.0), record("iLQR", 1, True, 6.0),
               record("PPO", 2, True, 1.0), record("iLQR", 2, False, 30.0),  # only PPO solves: left out
               record("PPO", 3, False, 30.0), record("iLQR", 3, True, 2.0)]  # only iLQR solves: left out
    shared, ratio = shared_time_ratio(records, "c", "PPO", "iLQR")
    assert shared == 2 and ratio == pytest.approx(5.0 / 7.0)
    assert shared_time_ratio(records, "other", "PPO", "iLQR")[0] == 0
