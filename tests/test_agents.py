"""The agent: its action layer, the SB3 adapter, training, checkpoints and the shipped model."""

import shutil
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import yaml
from stable_baselines3.common.vec_env import DummyVecEnv

import drone_rad_env  # noqa: F401
from agents.agent import SHIPPED_CHECKPOINT, Normalizer, PPOAgent, policy_features
from agents.guidance import (GuidanceLayer, GuidanceSettings, GuidanceVectorWrapper, chase_acceleration, escape_deadlock,
                             safe_acceleration)
from agents.vec_env import make_vec_env
from drone_rad_env import EnvView, Scenario


def test_adapter_agrees_with_dummy_vec_env_over_scalar_envs():
    """Two groups side by side (a training mixture) equal the scalar envs of each group, seeded in order."""
    groups, seed = [(2, {}), (3, {"tier": "weak"})], 21
    ours = make_vec_env(groups, seed=seed)
    keywords = [{}] * 2 + [{"tier": "weak"}] * 3
    reference = DummyVecEnv([lambda kw=kw: gym.make("DroneRad-v1", **kw) for kw in keywords])
    reference.seed(seed)
    np.testing.assert_array_equal(ours.reset(), reference.reset())
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(150):
        actions = np.clip(rng.normal(0.0, 0.3, (5, 2)), -1, 1).astype(np.float32)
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
    assert ended >= 5


def test_adapter_answers_the_environment_interface_row_by_row():
    venv = make_vec_env([(2, {}), (2, {"tier": "cluttered"})], seed=3)
    venv.reset()
    view = EnvView(venv)
    scene = view.known_scene()
    assert len(scene) == 4 and scene.obstacles.shape[1] == 8  # the max over... each group keeps its own slots
    true = view.true_source()
    assert true.shape == (4, 2)
    np.testing.assert_array_equal(true[2:], venv.envs[1].unwrapped.true_source())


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


def frame_at(state, obstacles=()):
    """A one-row Frame (world coordinates, every obstacle) for a drone in the given state."""
    env = gym.make("DroneRad-v1", noise="none")
    scenario = Scenario(source=(8.0, 8.0), start=tuple(state), obstacles=tuple(obstacles))
    obs, _ = env.reset(options={"scenario": scenario})
    return EnvView(env).frame(obs[None]), env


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


def test_braking_barrier_lets_the_drone_fly_fast_until_it_must_brake():
    """The barrier ``b = sqrt(2 a_b h) - v_n`` kept by ``b' >= -lam b`` (``a_b = 3``, ``lam = 2``),
    toward the right wall (x = 10, its margin 0.5), worked by hand:

    - 1 m/s with 6 m of room: ``b = 5``, ``b' = -a_b v / sqrt(2 a_b h) - a = -0.5 - a >= -10``: full thrust allowed;
    - 5 m/s with 6 m of room: ``b = 1``, ``-2.5 - a >= -2``: ``a = -0.5``, a gentle deceleration;
    - 5 m/s with 3.5 m of room, past the point of braking (4.17 m): ``b = sqrt(21) - 5``,
      ``a = -15 / sqrt(21) + 2 b``, harder than ``a_b``.
    """
    settings = GuidanceSettings()
    full = np.array([[5.0, 0.0]])
    slow, _ = frame_at((3.5, 5.0, 0, 1.0, 0, 0))
    np.testing.assert_allclose(safe_acceleration(slow, full, settings), full, atol=1e-12)
    fast, _ = frame_at((3.5, 5.0, 0, 5.0, 0, 0))
    np.testing.assert_allclose(safe_acceleration(fast, full, settings), [[-0.5, 0.0]], atol=1e-6)
    late, _ = frame_at((6.0, 5.0, 0, 5.0, 0, 0))
    b = np.sqrt(21.0) - 5.0
    np.testing.assert_allclose(safe_acceleration(late, full, settings), [[-15.0 / np.sqrt(21.0) + 2.0 * b, 0.0]], atol=1e-6)
    assert safe_acceleration(late, full, settings)[0, 0] < -settings.braking


def test_a_drone_at_rest_pushing_at_an_obstacle_is_turned_aside():
    """At the edge of the safety disc (h = 0) a command straight at the obstacle is cancelled by
    the filter; the deadlock escape turns it counter-clockwise, still within the barrier."""
    obstacle = (2.0, 5.0, 0.5)
    frame, _ = frame_at((1.0, 5.0, 0, 0, 0, 0), obstacles=[obstacle])
    command = np.array([[4.0, 0.0]])
    safe = safe_acceleration(frame, command)
    assert np.hypot(*safe[0]) < 0.3  # the deadlock
    escaped = escape_deadlock(frame, command, safe)
    assert escaped[0, 1] > 2.0 and escaped[0, 0] <= 0.3  # sideways (up), not into the obstacle
    np.testing.assert_allclose(safe_acceleration(frame, escaped), escaped, atol=1e-9)  # meets every barrier
    moving, _ = frame_at((1.0, 5.0, 0, 0.0, 1.0, 0), obstacles=[obstacle])
    np.testing.assert_array_equal(escape_deadlock(moving, command, safe), safe)


@pytest.mark.parametrize("tier", ["default", "cluttered"])
def test_the_action_layer_keeps_the_drone_clear_whatever_it_is_commanded(tier):
    """Random full-scale commands, held for a second at a time (the worst a policy can do: late
    reversals at speed): not one collision and not one exit from the arena."""
    n = 128
    env = GuidanceVectorWrapper(gym.make_vec("DroneRad-v1", num_envs=n, tier=tier, vectorization_mode="vector_entry_point"))
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    causes = []
    for step in range(200):
        if step % 10 == 0:
            command = np.where(rng.uniform(size=(n, 1)) < 0.5, np.sign(rng.uniform(-1, 1, (n, 2))), rng.uniform(-1, 1, (n, 2)))
        _, _, terminated, truncated, info = env.step(command)
        causes += info["cause"][terminated | truncated].tolist()
    assert env.layer.shielded > 0  # the shield had work to do
    assert "collision" not in causes and "out_of_arena" not in causes, {c: causes.count(c) for c in set(causes)}


def test_the_shield_leaves_a_safe_command_alone_and_brakes_before_a_wall():
    """Mid-arena at rest a command is flown as the PD law makes it; at 5 m/s toward the right
    wall (x = 10) 2 m away, more push would leave no room to brake: the shield brakes instead.
    (A positive moment tilts the drone to accelerate toward +x.)"""
    _, env = frame_at((2.0, 5.0, 0, 0, 0, 0))
    layer, unfiltered = GuidanceLayer(env), GuidanceLayer(env, GuidanceSettings(safety=False))
    obs, _ = env.reset(options={"scenario": Scenario(source=(8.0, 8.0), start=(2.0, 5.0, 0, 0, 0, 0))})
    command = np.array([[0.4, 0.2]])
    np.testing.assert_array_equal(layer.act(obs[None], command), unfiltered.act(obs[None], command))
    assert layer.shielded == 0
    obs, _ = env.reset(options={"scenario": Scenario(source=(0.0, 8.0), start=(8.0, 5.0, 0, 5.0, 0, 0))})
    push = np.array([[1.0, 0.0]])
    assert unfiltered.act(obs[None], push)[0, 1] > 0.0
    assert layer.act(obs[None], push)[0, 1] < 0.0
    assert layer.shielded == 1


def test_the_action_layer_keeps_a_greedy_pilot_out_of_obstacles_it_does_not_observe():
    """Commands aimed straight at the true source through whatever is in the way, in cluttered
    scenes with a single observation slot: the filter sees every obstacle, no collision."""
    env = GuidanceVectorWrapper(gym.make_vec("DroneRad-v1", num_envs=16, tier="cluttered", observed_obstacles=1,
                                             noise="none", vectorization_mode="vector_entry_point"))
    env.reset(seed=11)
    source = env.unwrapped.true_source()

    def greedy(_):
        state = env.unwrapped.state
        return np.clip(0.6 * (source - state[:, :2]) - 1.0 * state[:, 3:5], -1, 1)

    causes = causes_of_flight(env, greedy, seed=11)
    assert "collision" not in causes.tolist() and "out_of_arena" not in causes.tolist(), causes
    assert (causes == "capture").sum() >= 13, causes


def test_a_residual_layer_with_no_correction_chases_the_belief_to_the_source():
    """The chase alone (a zero command) flies the paper's scenes, noiseless, to a capture; the
    chase accelerates toward the estimate and brakes on it."""
    env = GuidanceVectorWrapper(gym.make_vec("DroneRad-v1", num_envs=2, scenario="paper_obstacle", noise="none",
                                             vectorization_mode="vector_entry_point"), GuidanceSettings(residual=True))
    causes = causes_of_flight(env, lambda obs: np.zeros((2, 2)), seed=0)
    assert causes.tolist() == ["capture", "capture"]
    frame, _ = frame_at((0.0, 5.0, 0, 0, 0, 0))
    frame.estimate[:] = [[4.0, 5.0]]
    ahead = chase_acceleration(frame)
    assert ahead[0, 0] == GuidanceSettings().max_accel and ahead[0, 1] == 0.0  # far, at rest: full push toward it
    frame.state[:, 0], frame.state[:, 3] = 3.9, 3.0
    assert chase_acceleration(frame)[0, 0] < 0.0  # 0.1 m short at 3 m/s: brake


def test_the_chase_heads_for_a_tangent_of_the_first_obstacle_in_its_way():
    from agents.guidance import _detour

    position, goal = np.array([[0.0, 5.0], [0.0, 5.0]]), np.array([[4.0, 5.0], [0.0, 9.0]])
    obstacles = np.zeros((2, 2, 4))
    obstacles[:, 0] = (2.0, 5.2, 0.5, 0.0)  # across the first way, beside the second
    obstacles[:, 1] = (3.0, 9.0, 0.4, 0.0)  # off both ways
    waypoint = _detour(position, goal, obstacles, 0.8)
    centre, radius = np.array([2.0, 5.2]), 1.3
    w = waypoint[0]
    assert abs(np.linalg.norm(w - centre) - radius) < 0.01  # on the grown disc
    assert abs(np.dot(w - position[0], w - centre)) < 0.02  # where the line from the drone touches it
    assert w[1] < 5.0  # on the side the straight way already leans to (below the centre)
    np.testing.assert_array_equal(waypoint[1], goal[1])  # nothing in the second way


def test_guidance_layer_validation():
    with pytest.raises(ValueError, match="max_accel"):
        GuidanceSettings(max_accel=-1.0)
    with pytest.raises(ValueError, match="braking"):
        GuidanceSettings(braking=float("nan"))
    with pytest.raises(ValueError, match="DroneRad"):
        GuidanceLayer(gym.make("CartPole-v1"))


def test_policy_features_without_the_belief():
    layout = gym.make("DroneRad-v1").unwrapped.layout
    names = [layout.features[i][0] for i in policy_features(layout, "belief_free")]
    assert "reading" in names and "obstacle0_dx" in names and "time_left" in names
    assert not any(name.startswith(("estimate", "credible", "mode_mass", "second_mode", "entropy")) for name in names)
    assert len(policy_features(layout)) == layout.size
    with pytest.raises(ValueError, match="belief_free"):
        policy_features(layout, "none")


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A run folder from a few thousand PPO steps on a two-group mixture."""
    from agents.train import load_hyperparams, train

    config = load_hyperparams()
    config.update(n_envs=8, n_steps=64, batch_size=128, n_epochs=1, policy_kwargs={"net_arch": [16, 16]},
                  mixture=[{"share": 1, "keywords": {}}, {"share": 1, "keywords": {"tier": "weak"}}])
    config["eval"] = {"every_timesteps": 100_000, "episodes": 2}
    return train(config, tmp_path_factory.mktemp("run"), seed=3, total_timesteps=1500, progress_bar=False, verbose=0)


def test_short_training_run_records_what_ran_and_reloads(short_run):
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    for name in ("model.zip", "normalizer.npz", "config.yml", "eval/evaluations.npz"):
        assert (short_run / name).exists(), name
    record = yaml.safe_load((short_run / "config.yml").read_text())
    assert record["n_timesteps"] == 1500 and record["trained_timesteps"] == 1536  # three whole rollouts of 8 x 64
    assert record["eval"]["every_timesteps"] <= 512  # scaled to the budget: evaluations happened
    assert len(record["eval_success_rate"]) >= 2
    env = Monitor(gym.make("DroneRad-v1"))
    agent = PPOAgent.load(env, short_run)
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    rewards, lengths = evaluate_policy(agent, env, n_eval_episodes=2, return_episode_rewards=True)
    assert len(rewards) == 2


def test_an_agent_runs_in_every_tier_and_refuses_another_slot_count(short_run):
    for keywords in ({"tier": "cluttered"}, {"max_obstacles": 0}):
        env = gym.make("DroneRad-v1", **keywords)
        obs, _ = env.reset(seed=1)
        assert PPOAgent.load(env, short_run).predict(obs)[0].shape == (2,)
    with pytest.raises(ValueError, match="observed_obstacles"):
        PPOAgent.load(gym.make("DroneRad-v1", observed_obstacles=6), short_run)


def test_the_agent_refuses_observations_that_are_not_the_environments_own(short_run):
    env = gym.make("DroneRad-v1")
    agent = PPOAgent.load(env, short_run)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        agent.predict(np.full_like(obs, np.nan))
    with pytest.raises(ValueError, match="shape"):
        agent.predict(obs[:-1])
    wrapped = gym.wrappers.NormalizeObservation(gym.make("DroneRad-v1"))
    normalized, _ = wrapped.reset(seed=0)
    normalized, *_ = wrapped.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match="NormalizeObservation"):
        PPOAgent.load(wrapped, short_run).predict(normalized)
    with pytest.raises(ValueError, match="real numbers"):
        agent.predict(obs + 0j)
    with pytest.raises(ValueError, match="real numbers"):
        agent.predict(obs.astype(str))
    belief_map = gym.make("DroneRad-v1", observation="belief_map")
    observation, _ = belief_map.reset(seed=0)
    with pytest.raises(ValueError, match="flat observation"):
        PPOAgent.load(belief_map, short_run).predict(observation)


@pytest.mark.parametrize("damage, match", [
    (lambda run: (run / "normalizer.npz").unlink(), "normalizer.npz"),
    (lambda run: (run / "model.zip").write_bytes((run / "model.zip").read_bytes()[:300]), "model.zip"),
    (lambda run: (run / "model.zip").write_bytes(b"not a model at all"), "model.zip"),
    (lambda run: _garble_zip(run / "model.zip"), "model.zip"),
    (lambda run: (run / "normalizer.npz").write_bytes((run / "normalizer.npz").read_bytes()[:100]), "normalizer.npz"),
    (lambda run: np.savez(run / "normalizer.npz", mean=np.zeros(3), var=np.ones(3), clip=10.0, epsilon=1e-8), "normalizer.npz"),
    (lambda run: (run / "normalizer.npz").write_bytes(b"\x80\x04K\x01."), "normalizer.npz"),  # a pickle, not arrays
    (lambda run: (run / "config.yml").write_text("n_envs: [1, 2\n"), "config.yml"),
    (lambda run: (run / "config.yml").write_text("- just\n- a list\n"), "config.yml"),
    (lambda run: _edit_config(run, lambda c: c.update(surprise=1)), "surprise"),
    (lambda run: _edit_config(run, lambda c: c["guidance"].update(max_accel=-2)), "max_accel"),
    (lambda run: _edit_config(run, lambda c: c["guidance"].update(speed=9)), "speed"),
    (lambda run: (run / "config.yml").unlink(), "config.yml"),
    (lambda run: (run / "config.yml").write_bytes(b"\x80\x81\xfe\xff binary"), "config.yml.*not a text file"),
    (lambda run: _edit_config(run, lambda c: c.update(normalize=3)), "config.yml: 'normalize' must be a mapping"),
    (lambda run: _edit_config(run, lambda c: c.update(normalize={"norm_obs": "no"})), "config.yml: normalize.norm_obs"),
    (lambda run: _edit_config(run, lambda c: c.update(observed_obstacles="x")), "config.yml: observed_obstacles"),
    (lambda run: _edit_config(run, lambda c: c.update(observed_obstacles=-1)), "config.yml: observed_obstacles"),
    (lambda run: _edit_normalizer(run, clip=np.array([10.0, 10.0])), "normalizer.npz: clip must be one number"),
    (lambda run: _edit_normalizer(run, clip=0.0), "normalizer.npz: clip must be positive"),
    (lambda run: _edit_normalizer(run, epsilon=-1.0), "normalizer.npz: .*epsilon non-negative"),
    (lambda run: _edit_normalizer(run, clip=np.inf), "normalizer.npz holds non-finite"),
    (lambda run: _edit_normalizer(run, epsilon=0.0, var=lambda var: np.where(np.arange(len(var)) == 2, 0.0, var)),
     "normalizer.npz: var \\+ epsilon"),
    (lambda run: _edit_normalizer(run, var=lambda var: var[:-1]), "normalizer.npz holds statistics of"),
])
def test_a_damaged_checkpoint_is_refused_naming_the_file(short_run, tmp_path, damage, match):
    run = tmp_path / "run"
    shutil.copytree(short_run, run)
    damage(run)
    with pytest.raises(ValueError, match=match):
        PPOAgent.load(gym.make("DroneRad-v1"), run)


def _garble_zip(path):
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        start = archive.infolist()[0].header_offset + 40
    data[start : start + 200] = bytes(200)  # the first member's bytes zeroed: its checksum no longer holds
    path.write_bytes(bytes(data))


def _edit_config(run, edit):
    config = yaml.safe_load((run / "config.yml").read_text())
    edit(config)
    with open(run / "config.yml", "w") as f:
        yaml.safe_dump(config, f)


def _edit_normalizer(run, **changes):
    """Rewrite ``normalizer.npz`` with some arrays replaced (by a value, or a function of the old one)."""
    with np.load(run / "normalizer.npz") as data:
        arrays = {name: data[name] for name in data.files}
    for name, change in changes.items():
        arrays[name] = change(arrays[name]) if callable(change) else change
    np.savez(run / "normalizer.npz", **arrays)


def test_the_normalizer_saves_plain_arrays(tmp_path):
    normalizer = Normalizer(np.arange(3.0), np.ones(3), 5.0, 1e-8)
    normalizer.save(tmp_path / "n.npz")
    loaded = Normalizer.load(tmp_path / "n.npz", 3)
    np.testing.assert_array_equal(loaded(np.array([[10.0, 1.0, 2.0]])), [[5.0, 0.0, 0.0]])
    with np.load(tmp_path / "n.npz", allow_pickle=False) as data:  # readable without unpickling anything
        assert set(data.files) == {"mean", "var", "clip", "epsilon"}


def test_training_with_tensorboard_but_without_it_installed_names_the_extra(monkeypatch, tmp_path):
    import importlib.util

    from agents import train as training

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "tensorboard" else real(name, *a))
    with pytest.raises(ValueError, match=r"drone-rad\[tensorboard\]"):
        training.train(training.load_hyperparams(), tmp_path, total_timesteps=10, tensorboard=True)


@pytest.mark.slow
@pytest.mark.parametrize("tier", ["default", "weak", "shielded", "cluttered"])
def test_shipped_checkpoint_reaches_its_success_rate_in_every_tier(tier):
    """Sixteen fixed held-out scenes per tier: at least 90 % captured, no collision."""
    env = gym.make_vec("DroneRad-v1", num_envs=16, tier=tier, vectorization_mode="vector_entry_point")
    agent = PPOAgent.load(env)
    causes = causes_of_flight(env, lambda obs: agent.predict(obs)[0], seed=4_300_000)
    assert (causes == "capture").mean() >= 0.9, causes
    assert "collision" not in causes.tolist(), causes
