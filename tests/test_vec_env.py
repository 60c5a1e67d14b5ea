"""agents.vec_env: the SB3 adapter of the batched env, against DummyVecEnv and through the environment interface."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from agents.guidance import GuidanceSettings
from agents.vec_env import IntervalVecEnv, make_vec_env
from drone_rad_env import EnvView


def test_adapter_agrees_with_dummy_vec_env_over_scalar_envs():
    """Two groups side by side (a training mixture) equal the scalar envs of each group, seeded in order."""
    groups, seed = [(2, {}), (3, {"tier": "weak"})], 21
    ours = make_vec_env(groups, seed=seed)
    keywords = [{}] * 2 + [{"tier": "weak"}] * 3
    reference = DummyVecEnv([lambda kw=kw: gym.make("DroneRad-v7", **kw) for kw in keywords])
    reference.seed(seed)
    np.testing.assert_array_equal(ours.reset(), reference.reset())
    _assert_infos_equal(ours.reset_infos, reference.reset_infos)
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
        _assert_infos_equal(infos, ref_infos)  # every step's, the ended ones' of their last step
        _assert_infos_equal(ours.reset_infos, reference.reset_infos)
        ended += int(done.sum())
    assert ended >= 5


def _assert_infos_equal(ours, reference):
    assert len(ours) == len(reference)
    for mine, theirs in zip(ours, reference):
        assert mine.keys() == theirs.keys()
        for key in theirs:
            if isinstance(theirs[key], dict):
                _assert_infos_equal([theirs[key]], [mine[key]])
            else:
                np.testing.assert_array_equal(mine[key], theirs[key], err_msg=key)


def test_adapter_stacks_dict_observations_honours_set_options_and_tiles_its_frames():
    """``observation="belief_map"`` (a ``Dict`` for ``MultiInputPolicy``), options for the next
    reset, and ``render()``: as DummyVecEnv over the scalar envs."""
    ours = make_vec_env(2, seed=3, observation="belief_map", render_mode="rgb_array")
    reference = DummyVecEnv([lambda: gym.make("DroneRad-v7", observation="belief_map", render_mode="rgb_array")] * 2)
    for venv in (ours, reference):
        venv.seed(3)
        venv.set_options({"scenario": "paper_obstacle"})
    obs, ref_obs = ours.reset(), reference.reset()
    assert obs.keys() == ref_obs.keys() == {"belief", "features"}
    for key in obs:
        np.testing.assert_array_equal(obs[key], ref_obs[key])
    np.testing.assert_array_equal(np.concatenate(ours.env_method("true_source")), [[5.0, 5.0]] * 2)
    frame, ref_frame = ours.render(), reference.render()
    assert frame.shape == ref_frame.shape and frame.shape[0] > ours.get_images()[0].shape[0]  # tiled, not env 0's alone
    np.testing.assert_array_equal(frame, ref_frame)
    rng, ended = np.random.default_rng(1), 0
    for _ in range(80):
        actions = np.clip(rng.normal(0.0, 0.5, (2, 2)), -1, 1).astype(np.float32)
        (obs, _, done, infos), (ref_obs, _, _, ref_infos) = ours.step(actions), reference.step(actions)
        for key in obs:
            np.testing.assert_array_equal(obs[key], ref_obs[key])
        _assert_infos_equal(infos, ref_infos)
        ended += int(done.sum())
    assert ended >= 1
    ours.reset()  # the options were for one reset: a random scene now
    assert not np.any(np.all(np.concatenate(ours.env_method("true_source")) == [5.0, 5.0], axis=1))
    each = make_vec_env(2)  # a scenario a row: the vector env takes one per row
    each.set_options([{"scenario": "paper_open"}, {"scenario": "paper_obstacle"}])
    each.reset()
    assert [int((scene.obstacles[..., 2] > 0).sum()) for scene in each.env_method("known_scene")] == [0, 1]
    mixed = make_vec_env(2)
    mixed.set_options([{"scenario": "paper_open"}, {}])
    with pytest.raises(ValueError, match="rows of one vector env, reset together: set_options must give them the same"):
        mixed.reset()
    mixed.set_options([{"scenario": "paper_open"}])  # (DummyVecEnv: an IndexError)
    with pytest.raises(ValueError, match="set_options gave 1 option dicts for 2 sub-environments"):
        mixed.reset()


def test_adapter_refuses_misused_calls_by_name_and_clips_huge_actions_as_the_env_does():
    from agents.vec_env import VectorEnvAdapter

    with pytest.raises(ValueError, match="needs at least one vector env"):
        VectorEnvAdapter([])
    venv, twin = make_vec_env([(2, {})], seed=5), make_vec_env([(2, {})], seed=5)
    venv.reset(), twin.reset()
    with pytest.raises(RuntimeError, match="call step_async"):
        venv.step_wait()
    with pytest.raises(ValueError, match=r"one row per sub-environment, \[2, ...\], got shape \(3, 2\)"):
        venv.step_async(np.zeros((3, 2)))
    for narrow in (np.zeros((2, 1)), np.zeros((2, 3))):  # not stretched to the space's width by the clip
        with pytest.raises(ValueError, match=r"actions must have shape \[2, 2\], got \(2, [13]\)"):
            venv.step_async(narrow)
    with pytest.raises(ValueError, match=r"actions must be finite, got \[inf, 0.0\] for sub-environment 0"):
        venv.step_async(np.array([[np.inf, 0.0], [0.0, 0.0]]))  # refused, not clipped
    venv.step_async(np.array([[1e300, -1e300], [0.5, 2.0]]))  # (no overflow in a cast to float32: warnings are errors here)
    huge = venv.step_wait()
    twin.step_async(np.array([[1.0, -1.0], [0.5, 1.0]], dtype=np.float32))
    np.testing.assert_array_equal(huge[0], twin.step_wait()[0])
    with pytest.raises(RuntimeError, match="call step_async"):  # the actions are used once
        venv.step_wait()


def test_a_refused_step_or_reset_leaves_the_adapter_and_every_group_as_they_were():
    """A NaN action in a later group's row was refused by that group after the earlier groups
    had stepped; a refused reset emptied ``reset_infos``, and the next episode end raised an
    IndexError."""
    venv = make_vec_env([(2, {}), (2, {})], seed=0)
    venv.reset()
    before = [env.unwrapped.state.copy() for env in venv.envs]
    actions = np.full((4, 2), 0.5, dtype=np.float32)
    actions[3, 0] = np.nan
    with pytest.raises(ValueError, match="actions must be finite, got \\[nan, 0.5\\] for sub-environment 3"):
        venv.step(actions)
    for env, state in zip(venv.envs, before):
        np.testing.assert_array_equal(env.unwrapped.state, state)
    infos = list(venv.reset_infos)
    venv.set_options({"scenario": "nope"})
    with pytest.raises(ValueError, match="scenario"):
        venv.reset()
    assert venv.reset_infos == infos
    venv.set_options(None)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(120):  # through episode ends, which write their reset's info into reset_infos
        ended += int(venv.step(rng.uniform(-1, 1, (4, 2)).astype(np.float32))[2].sum())
    assert ended > 0 and len(venv.reset_infos) == 4


def test_adapter_answers_the_environment_interface_row_by_row():
    venv = make_vec_env([(2, {}), (2, {"tier": "cluttered"})], seed=3)
    venv.reset()
    view = EnvView(venv)
    scene = view.known_scene()
    assert len(scene) == 4 and scene.obstacles.shape[1] == 8  # the groups' obstacle rows (4 and 8) padded to the larger
    true = view.true_source()
    assert true.shape == (4, 2)
    np.testing.assert_array_equal(true[2:], venv.envs[1].unwrapped.true_source())


def test_the_interval_vec_env_needs_its_commands_first():
    venv = make_vec_env([(2, {})], seed=5, goals=GuidanceSettings())
    venv.reset()
    with pytest.raises(RuntimeError, match="call step_async"):
        venv.step_wait()


def test_an_interval_step_is_a_measurement_interval_flown_by_the_goal_layer():
    """Each step flies the layer's control steps up to the next reading: every returned
    observation is a reading's (also after an episode ended inside the interval and was reset
    at its end), the reward is the interval's sum, and an ended episode reports its last
    observation; a second env stepped by hand with the same layer agrees."""
    from agents.guidance import GoalLayer

    settings = GuidanceSettings(layer="goal")
    venv = make_vec_env([(3, {}), (2, {"tier": "weak"})], seed=8, goals=settings)
    assert isinstance(venv, IntervalVecEnv) and venv.steps_per_interval == 10
    hand = gym.make_vec("DroneRad-v7", num_envs=3, vectorization_mode="vector_entry_point", autoreset_mode="disabled")
    layer = GoalLayer(hand, settings)
    obs = venv.reset()
    hand_obs, _ = hand.reset(seed=8)
    np.testing.assert_array_equal(obs[:3], hand_obs)
    phase = venv.get_attr("layout", [0])[0].index("measurement_phase")
    rng = np.random.default_rng(2)
    ended = 0
    for _ in range(30):
        commands = rng.uniform(-1, 1, (5, 2)).astype(np.float32)
        venv.step_async(commands)
        obs, reward, done, infos = venv.step_wait()
        assert (obs[:, phase] == 0).all()
        total, finished = np.zeros(3, dtype=np.float32), np.zeros(3, dtype=bool)
        for _ in range(10):
            hand_obs, r, terminated, truncated, hand_info = hand.step(layer.act(hand_obs, commands[:3]))
            total += r.astype(np.float32)  # (the adapter sums as SB3 reads: float32)
            for i in np.flatnonzero(terminated | truncated):
                np.testing.assert_array_equal(infos[i]["terminal_observation"], hand_obs[i])
                assert infos[i]["cause"] == hand_info["cause"][i] and infos[i]["distance"] == hand_info["distance"][i]
                assert infos[i]["TimeLimit.truncated"] == bool(truncated[i] and not terminated[i])
            finished |= terminated | truncated
            if finished.all():
                break
        for i in np.flatnonzero(~finished):  # the interval's last step's info
            np.testing.assert_array_equal(infos[i]["estimate"], hand_info["estimate"][i])
            assert infos[i]["TimeLimit.truncated"] is False
        if finished.any():
            hand_obs, hand_reset = hand.reset(options={"reset_mask": finished})
            for i in np.flatnonzero(finished):  # the reset's info, as SB3 keeps it
                assert venv.reset_infos[i]["distance"] == hand_reset["distance"][i]
        np.testing.assert_array_equal(obs[:3], hand_obs)
        np.testing.assert_array_equal(reward[:3], total)
        np.testing.assert_array_equal(done[:3], finished)
        ended += int(done.sum())
    assert ended >= 5


def test_the_interval_vec_env_refuses_the_belief_map_observation_by_name():
    with pytest.raises(ValueError, match="IntervalVecEnv needs the flat observation"):
        make_vec_env(2, goals=GuidanceSettings(layer="goal"), observation="belief_map")


def test_the_interval_vec_env_needs_envs_that_do_not_reset_themselves():
    env = gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="same_step")
    with pytest.raises(ValueError, match="DISABLED"):
        IntervalVecEnv([env], GuidanceSettings(layer="goal"))


def test_the_interval_vec_env_refuses_groups_that_read_at_other_steps_a_limit_between_readings_or_two_layers():
    from agents.guidance import GuidanceVectorWrapper

    goals = GuidanceSettings(layer="goal")
    with pytest.raises(ValueError, match="same control steps"):
        make_vec_env([(2, {}), (2, {"measurement_interval": 2.0})], seed=1, goals=goals)
    with pytest.raises(ValueError, match="max_episode_steps a multiple of the measurement interval's 10 steps.*got 295"):
        make_vec_env([(2, {}), (2, {"max_episode_steps": 295})], seed=1, goals=goals)
    with pytest.raises(ValueError, match="not both"):
        make_vec_env(2, goals=goals, wrap=lambda env: GuidanceVectorWrapper(env, goals))
