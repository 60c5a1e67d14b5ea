"""The environments: both checkers, determinism, vector = scalar bit for bit, episode ends, the Gymnasium
plumbing (pickling, spec, rendering, video), bad input and the documented interface."""

import gc
import math
import pickle
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from drone_rad_env import ENV_IDS, Arena, DroneRadEnv, DroneRadVectorEnv, Obstacle, Scenario
from drone_rad_env import belief
from helpers import random_actions


# -- the checkers --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_both_checkers_pass_every_registered_id(env_id):
    env = gym.make(env_id)
    gym_check_env(env.unwrapped)  # warnings are errors in this suite
    sb3_check_env(env.unwrapped)


SETTINGS = [
    {"noise": "none"},
    {"attenuation": True},
    {"tier": "shielded", "noise": "none"},
    {"scenario": "paper_open"},
    {"scenario": "paper_obstacle", "attenuation": True},
    {"observed_obstacles": 0},
    {"observed_obstacles": 6},
    {"max_obstacles": 0},
    {"max_obstacles": 8},
    {"min_obstacles": 8, "max_obstacles": 8, "obstacle_gap": 1.2},
    {"measurement_interval": 0.5, "control_period": 0.25},
]


@pytest.mark.parametrize("keywords", SETTINGS, ids=lambda k: ",".join(f"{n}={v}" for n, v in k.items()))
def test_both_checkers_pass_across_settings(keywords):
    env = gym.make("DroneRad-v7", **keywords)
    gym_check_env(env.unwrapped)
    sb3_check_env(env.unwrapped)


def test_the_belief_map_observation_passes_gymnasiums_checker():
    env = gym.make("DroneRad-v7", observation="belief_map")
    assert isinstance(env.observation_space, gym.spaces.Dict) and env.observation_space["belief"].shape == (600,)
    gym_check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert obs["belief"].max() == 1.0 and obs["belief"].min() >= 0.0  # the cells' masses over their peak
    assert obs["features"].shape == (49,)


def test_the_belief_map_observation_passes_sb3s_checker():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3's checker warns, it does not raise
        sb3_check_env(gym.make("DroneRad-v7", observation="belief_map").unwrapped)


# -- determinism and vector = scalar -------------------------------------------------------------------------


def rollout(env, seed, steps, action_seed=0):
    rng = np.random.default_rng(action_seed)
    out = [env.reset(seed=seed)]
    for _ in range(steps):
        result = env.step(random_actions(rng))
        out.append(result)
        if result[2] or result[3]:
            out.append(env.reset())
    return out


def test_the_same_seed_gives_the_same_episodes_bit_for_bit():
    a = rollout(gym.make("DroneRad-v7", attenuation=True), seed=3, steps=300)
    b = rollout(gym.make("DroneRad-v7", attenuation=True), seed=3, steps=300)
    c = rollout(gym.make("DroneRad-v7", attenuation=True), seed=4, steps=300)
    assert sum(len(step) == 2 for step in a) >= 4  # several episodes
    assert data_equivalence(a, b, exact=True)
    assert not data_equivalence(a, c)


def test_reset_without_a_seed_continues_the_stream():
    env = gym.make("DroneRad-v7")
    first = env.reset(seed=5)
    second = env.reset()
    env2 = gym.make("DroneRad-v7")
    assert data_equivalence(env2.reset(seed=5), first, exact=True)
    assert data_equivalence(env2.reset(), second, exact=True)
    assert not data_equivalence(first, second)


SCALAR_INFO_TYPES = {"is_success": bool, "cause": str, "distance": float, "estimate": np.ndarray, "estimate_std": float,
                     "estimate_radius": float, "estimate_reliable": bool, "reading": float, "reward_terms": np.ndarray,
                     "new_reading": bool}


def assert_info_row(vector_info, i, scalar_info):
    # the scalar env's info holds Python scalars (and two vectors), equal to the vector env's row
    assert {key: type(value) for key, value in scalar_info.items()} == SCALAR_INFO_TYPES
    for key, value in scalar_info.items():
        assert vector_info[f"_{key}"][i], key
        np.testing.assert_array_equal(vector_info[key][i], value, err_msg=key)


def compare_vector_with_scalars(mode, keywords, n=4, seed=17, steps=250, actions_of=random_actions):
    envs = gym.make_vec("DroneRad-v7", num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode=mode, **keywords)
    mode = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP}.get(mode, mode)
    assert envs.metadata["autoreset_mode"] == mode
    # (gym.make's max_episode_steps is its TimeLimit's: another limit is the env's own keyword, as documented)
    singles = [DroneRadEnv(**keywords) if "max_episode_steps" in keywords else gym.make("DroneRad-v7", **keywords) for _ in range(n)]
    obs, info = envs.reset(seed=seed)
    for i, env in enumerate(singles):
        single_obs, single_info = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], single_obs)
        assert_info_row(info, i, single_info)
    rng = np.random.default_rng(0)
    pending = np.zeros(n, dtype=bool)  # NEXT_STEP: the sub-environments that reset on this step
    ended = 0
    for _ in range(steps):
        actions = actions_of(rng, n)
        obs, reward, terminated, truncated, info = envs.step(actions)
        for i, env in enumerate(singles):
            if pending[i]:  # the vector env's reset step: the action is ignored
                single_obs, single_info = env.reset()
                np.testing.assert_array_equal(obs[i], single_obs)
                assert reward[i] == 0.0 and not terminated[i] and not truncated[i]
                assert_info_row(info, i, single_info)
                pending[i] = False
                continue
            s_obs, s_reward, s_term, s_trunc, s_info = env.step(actions[i])
            assert reward.dtype == np.float64 and reward[i] == s_reward  # bit for bit
            assert (terminated[i], truncated[i]) == (s_term, s_trunc)
            if (s_term or s_trunc) and mode == AutoresetMode.SAME_STEP:
                ended += 1
                assert info["_final_obs"][i] and info["_final_info"][i]
                np.testing.assert_array_equal(info["final_obs"][i], s_obs)
                for key, value in s_info.items():
                    np.testing.assert_array_equal(info["final_info"][key][i], value, err_msg=key)
                s_obs, s_info = env.reset()  # the vector env has started the next episode already
            np.testing.assert_array_equal(obs[i], s_obs)
            assert_info_row(info, i, s_info)
            if (s_term or s_trunc) and mode == AutoresetMode.NEXT_STEP:
                ended += 1
                pending[i] = True
    assert ended >= 2 * n  # the comparison crossed several episode ends in every sub-environment (on average)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP], ids=["next_step", "same_step"])
@pytest.mark.parametrize("keywords", [{}, {"tier": "shielded"}, {"noise": "none", "attenuation": True, "max_episode_steps": 40}],
                         ids=["default", "shielded", "noiseless-short"])
def test_the_vector_env_equals_scalar_envs_bit_for_bit(mode, keywords):
    compare_vector_with_scalars(mode, keywords)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, "next_step", "same_step"], ids=str)
def test_the_vector_env_equals_scalar_envs_through_truncations(mode):
    # hovering until the time limit: every episode ends truncated (the SAME_STEP info once called the
    # next episode's first step a "time_limit" too)
    compare_vector_with_scalars(mode, {"scenario": "paper_open", "max_episode_steps": 7}, n=3, steps=40,
                                actions_of=lambda rng, n: np.zeros((n, 2), dtype=np.float32))


# -- episode ends --------------------------------------------------------------------------------------------


def make(scenario, **keywords):
    return gym.make("DroneRad-v7", scenario=scenario, noise="none", **keywords)


def run_until_done(env, action, limit=400):
    for _ in range(limit):
        obs, reward, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        if terminated or truncated:
            return reward, terminated, truncated, info
    raise AssertionError("the episode did not end")


def test_the_time_limit_truncates():
    env = gym.make("DroneRad-v7", scenario=Scenario(source=(8.0, 8.0), start=(0.0, 3.0)))
    env.reset(seed=0)
    for step in range(1, 301):
        obs, _, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))  # hover holds exactly
        assert not terminated and truncated == (step == 300)
    assert info["cause"] == "time_limit" and obs[env.unwrapped.layout.index("time_left")] == 0.0
    short = DroneRadEnv(scenario="paper_open", max_episode_steps=15)  # the env's own clock, without TimeLimit
    short.reset(seed=0)
    assert [short.step(np.zeros(2))[3] for _ in range(15)] == [False] * 14 + [True]
    envs = DroneRadVectorEnv(3, scenario="paper_open", max_episode_steps=15)
    envs.reset(seed=0)
    assert [bool(envs.step(np.zeros((3, 2)))[3].all()) for _ in range(15)] == [False] * 14 + [True]


def test_capture_terminates_with_success():
    env = make(Scenario(source=(5.0, 5.0), start=(5.0, 5.3)))
    env.reset(seed=0)
    reward, terminated, truncated, info = run_until_done(env, [0.0, 0.0])
    assert terminated and not truncated and info["is_success"] and info["cause"] == "capture"
    assert reward > 5.0  # the capture bonus


def test_passing_the_source_fast_is_no_capture():
    env = make(Scenario(source=(5.0, 5.0), start=(5.0, 3.0)))
    env.reset(seed=0)
    for _ in range(12):  # full thrust: it climbs through the source at over 4 m/s
        *_, terminated, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        assert not (terminated and info["cause"] == "capture")


def test_collision_terminates():
    env = make(Scenario(source=(8.0, 8.0), start=(1.0, 6.2), obstacles=(Obstacle((1.0, 5.0), 0.5),)))
    env.reset(seed=0)
    reward, terminated, _, info = run_until_done(env, [-1.0, 0.0])  # no thrust: it falls onto the obstacle
    assert terminated and info["cause"] == "collision" and not info["is_success"] and reward < -5


@pytest.mark.parametrize("start, action, check", [
    ((1.0, 1.0), [-1.0, 0.0], lambda s: s[1] < 0.0),  # the ground
    ((1.0, 9.0), [1.0, 0.0], lambda s: s[1] > 10.0),  # the ceiling
    ((-4.5, 5.0), [0.3, -0.3], lambda s: s[0] < -5.0),  # the left wall (a negative moment tilts it to -x)
])
def test_leaving_the_arena_terminates(start, action, check):
    env = make(Scenario(source=(8.0, 8.0), start=start))
    env.reset(seed=0)
    _, terminated, _, info = run_until_done(env, action)
    assert terminated and info["cause"] == "out_of_arena" and check(env.unwrapped.state)


# -- Gymnasium plumbing --------------------------------------------------------------------------------------


def test_pickling_before_and_after_render():
    env = gym.make("DroneRad-v7", render_mode="rgb_array")
    env.reset(seed=2)
    for _ in range(5):
        env.step(np.array([0.1, 0.0], dtype=np.float32))
    frame = env.render()
    clone = pickle.loads(pickle.dumps(env))
    action = np.array([0.2, 0.1], dtype=np.float32)
    assert data_equivalence(env.step(action), clone.step(action), exact=True)
    np.testing.assert_array_equal(clone.render().shape, frame.shape)  # the clone draws afresh
    envs = gym.make_vec("DroneRad-v7", num_envs=2, render_mode="rgb_array")
    envs.reset(seed=0)
    envs.render()
    clone = pickle.loads(pickle.dumps(envs))
    assert data_equivalence(envs.step(np.zeros((2, 2))), clone.step(np.zeros((2, 2))), exact=True)


def test_spec_to_json_and_back():
    env = gym.make("DroneRad-v7", tier="weak", noise="none", observed_obstacles=2)
    spec = gym.envs.registration.EnvSpec.from_json(env.spec.to_json())
    assert spec == env.spec
    assert gym.make(spec).unwrapped.config == env.unwrapped.config


def test_close_twice():
    env = gym.make("DroneRad-v7", render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    env.close()
    env.close()
    envs = gym.make_vec("DroneRad-v7", num_envs=2, render_mode="rgb_array")
    envs.reset(seed=0)
    envs.render()
    envs.close()
    envs.close()


def test_render_without_a_mode_warns():
    env = gym.make("DroneRad-v7")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render method without specifying any render mode"):
        assert env.unwrapped.render() is None


@pytest.mark.parametrize("period", [0.1, 2.5])
def test_record_video(tmp_path, period):
    pytest.importorskip("moviepy")
    env = gym.make("DroneRad-v7", render_mode="rgb_array", scenario="paper_obstacle", control_period=period,
                   measurement_interval=2 * period, max_episode_steps=12)
    assert env.metadata["render_fps"] == max(1, round(1 / period))
    folder = tmp_path / "videos"
    env = gym.wrappers.RecordVideo(env, str(folder), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    for _ in range(12):
        *_, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
        if terminated or truncated:
            break
    env.close()
    videos = list(folder.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 0


# -- bad input -----------------------------------------------------------------------------------------------


BAD_ACTIONS = [
    np.array([np.nan, 0.0]), np.array([0.0, np.inf]), np.zeros(3), np.zeros((1, 2)), np.zeros(1), 0.5,
    np.array([0.1 + 1j, 0.0]), ["0.1", "0.2"], np.array(["a", "b"]), np.array([True, False]), [True, False], None,
    {"thrust": 0.1},
]


@pytest.mark.parametrize("action", BAD_ACTIONS, ids=lambda a: repr(a)[:30])
def test_bad_actions_raise_and_leave_the_env_usable(action):
    env, reference = gym.make("DroneRad-v7"), gym.make("DroneRad-v7")
    env.reset(seed=0)
    reference.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)
    good = np.array([0.1, -0.05], dtype=np.float32)
    assert data_equivalence(env.step(good), reference.step(good), exact=True)  # as if nothing had happened


@pytest.mark.parametrize("actions", [np.full((3, 2), np.nan), np.zeros((2, 2)), np.zeros(6), np.zeros((3, 2), dtype=complex),
                                     np.zeros((3, 2), dtype=bool), np.full((3, 2), "x")], ids=repr)
def test_bad_vector_actions_raise_and_leave_the_env_usable(actions):
    envs, reference = DroneRadVectorEnv(3), DroneRadVectorEnv(3)
    envs.reset(seed=0)
    reference.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        envs.step(actions)
    good = np.full((3, 2), 0.1)
    assert data_equivalence(envs.step(good), reference.step(good), exact=True)


def test_an_action_s_wrong_shape_is_named_as_given():
    env = gym.make("DroneRad-v7")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(2,\), got \(\)"):
        env.step(0.5)
    envs = DroneRadVectorEnv(3)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 2\), got \(\)"):
        envs.step(0.5)


@pytest.mark.parametrize("seed", [-1, 1.5, True, "3", np.float64(2.0)], ids=repr)
def test_a_bad_seed_is_refused_by_name_and_changes_nothing(seed):
    """A seed is None or a non-negative integer; any other is a ``ValueError`` (not Gymnasium's own
    error type), in a list too, for every row whether the reset starts it or not."""
    env, reference = gym.make("DroneRad-v7"), gym.make("DroneRad-v7")
    env.reset(seed=1)
    reference.reset(seed=1)
    with pytest.raises(ValueError, match="seed must be None or a non-negative integer"):
        env.reset(seed=seed)
    assert data_equivalence(env.reset(), reference.reset(), exact=True)
    envs, reference = DroneRadVectorEnv(3), DroneRadVectorEnv(3)
    envs.reset(seed=1)
    reference.reset(seed=1)
    with pytest.raises(ValueError, match=r"seed\[2\] must be None or a non-negative integer"):
        envs.reset(seed=[1, 2, seed], options={"reset_mask": np.array([True, False, False])})
    with pytest.raises(ValueError, match="seed must be None"):
        envs.reset(seed=seed)
    assert data_equivalence(envs.reset(), reference.reset(), exact=True)


def test_numpy_integer_seeds_are_seeds():
    ours, python = gym.make("DroneRad-v7"), gym.make("DroneRad-v7")
    assert data_equivalence(ours.reset(seed=np.int64(7)), python.reset(seed=7), exact=True)
    envs, reference = DroneRadVectorEnv(2), DroneRadVectorEnv(2)
    assert data_equivalence(envs.reset(seed=np.uint8(7)), reference.reset(seed=7), exact=True)
    assert data_equivalence(envs.reset(seed=[np.int32(3), None]), reference.reset(seed=[3, None]), exact=True)


def test_a_refused_reset_does_not_reseed():
    env, reference = gym.make("DroneRad-v7"), gym.make("DroneRad-v7")
    env.reset(seed=1)
    reference.reset(seed=1)
    with pytest.raises(ValueError, match="bogus"):
        env.reset(seed=2, options={"bogus": 1})
    assert data_equivalence(env.reset(), reference.reset(), exact=True)  # the old stream continues
    envs, reference = DroneRadVectorEnv(2), DroneRadVectorEnv(2)
    envs.reset(seed=1)
    reference.reset(seed=1)
    with pytest.raises(ValueError, match="scenario"):
        envs.reset(seed=2, options={"scenario": "paper_closed"})
    assert data_equivalence(envs.reset(), reference.reset(), exact=True)


@pytest.mark.parametrize("options, match", [
    ("paper_open", "options must be a dict"),
    ({"bogus": 1}, r"unknown reset option\(s\) \['bogus'\]"),
    ({"scenario": "paper_closed"}, r"options\['scenario'\] must be a preset"),
    ({"scenario": 3}, r"options\['scenario'\] must be a preset"),
    ({"scenario": Scenario(source=(5.0, 5.0), obstacles=tuple(Obstacle((x, 8.0), 0.3) for x in range(-4, 6, 2)))}, "max_obstacles"),
    ({"scenario": Scenario(source=(5.0, 5.0), arena=Arena(-50.0, 50.0, 10.0))},
     "the scenario's arena is 100 m wide .* at most 30 m"),
])
def test_bad_reset_options_are_named(options, match):
    env = gym.make("DroneRad-v7")
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)


def test_autoreset_mode_is_taken_by_its_snake_case_name_or_the_enums_own_value():
    for mode in AutoresetMode:
        for name in (mode.value, mode.name.lower()):
            assert DroneRadVectorEnv(2, autoreset_mode=name).metadata["autoreset_mode"] == mode


def test_vector_reset_options():
    envs = DroneRadVectorEnv(2)
    with pytest.raises(ValueError, match="lists 1 scenarios for 2"):
        envs.reset(options={"scenario": ["paper_open"]})
    with pytest.raises(ValueError, match="3 seeds for 2"):
        envs.reset(seed=[1, 2, 3])
    envs.reset(seed=0, options={"scenario": ["paper_open", Scenario(source=(2.0, 3.0), name="mine")]})
    assert [s.name for s in envs.scenarios] == ["paper_open", "mine"]
    np.testing.assert_array_equal(envs.true_source(), [[5.0, 5.0], [2.0, 3.0]])


def test_a_scenario_given_at_reset_runs_once():
    env = gym.make("DroneRad-v7")
    env.reset(seed=0, options={"scenario": "paper_obstacle"})
    assert env.unwrapped.scenario.name == "paper_obstacle"
    env.reset()
    assert env.unwrapped.scenario.name == "random"


def test_a_scenario_read_back_replays_its_episode_from_a_moving_start():
    """``scenario`` keeps a given start's tilt and velocities: flying it again is the same episode."""
    given = Scenario(source=(5.0, 5.0), start=(0.0, 2.0, 0.3, 1.0, 0.5, 0.2), obstacles=(Obstacle((3.0, 4.0), 0.6),))
    env = DroneRadEnv()
    env.reset(seed=0, options={"scenario": given})
    read_back = env.unwrapped.scenario
    assert read_back.start == pytest.approx(given.start)
    flights = []
    for scenario in (given, read_back):
        obs, _ = env.reset(seed=1, options={"scenario": scenario})
        flights.append([obs] + [env.step(np.array([0.1, -0.2]))[0] for _ in range(15)])
    np.testing.assert_array_equal(flights[0], flights[1])
    env.reset(seed=2)
    assert env.unwrapped.scenario.start[2:] == (0.0, 0.0, 0.0, 0.0)  # a drawn scene starts at rest


def _lattice_shares(arena, grid, outside, points):
    """Each cell's share of ``points x points`` midpoint-lattice points where ``outside(x, y)`` is False."""
    nx, ny = grid
    hx, hy = (arena.x_max - arena.x_min) / nx, arena.ceiling / ny
    offsets = (np.arange(points) + 0.5) / points
    x = arena.x_min + (np.arange(nx)[:, None] + offsets).ravel() * hx  # [nx * points]
    y = (np.arange(ny)[:, None] + offsets).ravel() * hy
    inside = ~outside(*np.meshgrid(x, y))  # [ny * points, nx * points]
    return inside.reshape(ny, points, nx, points).mean(axis=(1, 3))


def test_a_drawn_scene_s_belief_has_its_generator_s_prior_and_a_given_one_the_arena_s():
    """The belief's position prior: where the generator puts sources for a drawn scene (1 m from the
    walls, min_source_distance from the start, clearance from the obstacles), the whole arena outside
    the obstacles for a given one, also the same scene read back. Each cell carries the share of its
    area the prior holds, measured on the belief's lattice (4 x 4 points in a 0.5 m cell): the
    geometry's share of those points in every cell."""
    env = gym.make("DroneRad-v7")
    env.reset(seed=5)
    unwrapped = env.unwrapped
    scene, config = unwrapped.scenario, unwrapped.config
    assert scene.obstacles
    arena = config.arena
    centres, radii = np.array([o.center for o in scene.obstacles]), np.array([o.radius for o in scene.obstacles])

    def gaps(x, y):
        return np.hypot(x[..., None] - centres[:, 0], y[..., None] - centres[:, 1]) - radii

    def outside_region(x, y):
        band = (x < arena.x_min + 1) | (x > arena.x_max - 1) | (y < 1) | (y > arena.ceiling - 1)
        near_start = np.hypot(x - scene.start[0], y - scene.start[1]) < config.generator.min_source_distance
        return band | near_start | np.any(gaps(x, y) < config.generator.clearance, axis=-1)

    points = int(np.ceil(0.5 / belief.PRIOR_SPACING))
    assert (arena.x_max - arena.x_min) / config.belief.grid[0] == arena.ceiling / config.belief.grid[1] == 0.5
    drawn = unwrapped._sim.prior[0].copy()
    np.testing.assert_array_equal(drawn, _lattice_shares(arena, config.belief.grid, outside_region, points))
    assert 0.02 < np.mean((drawn > 0) & (drawn < 1)) < 0.3  # the cells an edge crosses
    env.reset(options={"scenario": scene})
    given = unwrapped._sim.prior[0]
    np.testing.assert_array_equal(given, _lattice_shares(arena, config.belief.grid,
                                                         lambda x, y: np.any(gaps(x, y) < 0.0, axis=-1), points))
    assert given.sum() > drawn.sum()


@pytest.mark.parametrize("keywords", [{}, {"tier": "cluttered"}, {"belief": {"grid": (10, 10)}},
                                      {"arena": {"x_min": 0.0, "x_max": 2.5, "ceiling": 3.5}, "max_obstacles": 0}],
                         ids=["default", "cluttered", "coarse grid", "small arena"])
def test_the_true_source_s_cell_holds_prior_mass(keywords):
    """A drawn source lies where the prior puts sources, and so its cell has a share of the prior,
    also where the source is near an edge of the support and the cell's centre beyond it (a
    cell-centre rule left the truth's cell out in 2 % of default scenes, 15 % on a 10 x 10 grid
    and 42 % in a small arena). A sliver of the support thinner than half the share's lattice
    spacing can be missed: 3 of 1000 cluttered scenes."""
    env = gym.make("DroneRad-v7", **keywords)
    sim = env.unwrapped._sim
    nx, ny = env.unwrapped.config.belief.grid
    missed = 0
    for seed in range(150):
        env.reset(seed=seed)
        arena = sim.arena[0]
        ix = min(int((sim.scene[0, 0] - arena[0]) / ((arena[1] - arena[0]) / nx)), nx - 1)
        iy = min(int(sim.scene[0, 1] / (arena[2] / ny)), ny - 1)
        missed += not sim.prior[0, iy, ix] > 0.0
    assert missed <= (2 if keywords.get("tier") == "cluttered" else 0)


def test_a_very_strong_source_runs_and_one_beyond_the_readings_the_belief_counts_is_refused():
    """A source whose readings stay within the belief's MAX_READING (1e15 cps) runs finitely; one
    that could exceed it at the stand-off is refused, by name, before an episode starts (the belief
    would count its readings as 1e15 and its posterior would be confidently wrong)."""
    scene = dict(source=(1.0, 4.0), start=(0.0, 3.0), background=30.0)
    env = gym.make("DroneRad-v7", scenario=Scenario(**scene, strength=1.0e12), source_strength=(1.0e12, 1.0e12))  # (a prior that holds it)
    obs, info = env.reset(seed=0)
    for _ in range(40):
        obs, reward, terminated, _, info = env.step(np.array([0.15, 0.0], dtype=np.float32))
        assert np.isfinite(obs).all() and math.isfinite(reward) and math.isfinite(info["reading"])
        if terminated:
            break
    assert info["reading"] > 1e10
    for strength in (1.0e15, 1.0e300):
        with pytest.raises(ValueError, match=r"the scenario's source .* could give readings up to .* beyond the 1e\+15 cps"):
            gym.make("DroneRad-v7", scenario=Scenario(**scene, strength=strength), source_strength=(strength, strength))


# -- the documented interface --------------------------------------------------------------------------------


@pytest.mark.parametrize("make_env, n", [(lambda: gym.make("DroneRad-v7", max_obstacles=6), 1), (lambda: DroneRadVectorEnv(3, max_obstacles=6), 3)],
                         ids=["scalar", "vector"])
def test_scene_posterior_and_truth_need_a_reset(make_env, n):
    env = make_env().unwrapped
    for method in (env.known_scene, env.posterior, env.true_source):
        with pytest.raises(RuntimeError, match="reset"):
            method()
    env.reset(seed=4)
    scene, posterior, truth = env.known_scene(), env.posterior(), env.true_source()
    assert len(scene) == len(posterior) == len(truth) == n
    assert scene.obstacles.shape == (n, 6, 4) and scene.arena.shape == (n, 3) and scene.background.shape == (n,)
    assert posterior.log_mass.shape == (n, 20, 30) and posterior.estimate.position.shape == (n, 2)
    np.testing.assert_allclose(np.exp(posterior.log_mass).sum(axis=(1, 2)), 1.0, atol=1e-9)
    sim = env._sim
    np.testing.assert_array_equal(truth, sim.scene[:, :2])
    truth[:] = 0.0  # copies: the env's own are untouched
    assert not np.all(env.true_source() == 0.0)


def test_the_reset_info_and_observation_describe_the_start():
    env = gym.make("DroneRad-v7")
    obs, info = env.reset(seed=3)
    assert info["new_reading"] and info["cause"] == "" and not info["is_success"]
    assert info["distance"] == pytest.approx(np.linalg.norm(env.unwrapped.state[:2] - env.unwrapped.true_source()[0]))
    assert set(info) >= {"is_success", "cause", "distance", "estimate", "estimate_std", "estimate_radius", "estimate_reliable",
                         "reading", "new_reading", "reward_terms"}
    assert obs[env.unwrapped.layout.index("time_left")] == 1.0


def test_a_refused_constructor_is_closed_cleanly(monkeypatch):
    unraisable = []
    monkeypatch.setattr(sys, "unraisablehook", unraisable.append)

    def refuse(**keywords):
        with pytest.raises(ValueError):
            DroneRadVectorEnv(**keywords)

    for keywords in ({"num_envs": 0}, {"num_envs": 2, "noise": "bogus"}, {"num_envs": 2, "render_mode": "human"},
                     {"num_envs": 2, "autoreset_mode": "sometimes"}, {"num_envs": 2, "colour": "red"}):
        refuse(**keywords)
    with pytest.raises(ValueError):
        gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="vector_entry_point", noise="bogus")
    gc.collect()
    assert not unraisable, [(u.exc_type, u.exc_value) for u in unraisable]


def test_with_autoreset_disabled_an_ended_env_waits_until_the_mask_resets_it():
    """DISABLED: a sub-environment that ends is not stepped again (its observation stays, reward 0,
    no second end) until ``reset(options={"reset_mask": ...})``, which starts only the masked ones;
    before the end, every sub-environment steps as with NEXT_STEP."""
    n = 6
    ours = gym.make_vec("DroneRad-v7", num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode="disabled")
    theirs = gym.make_vec("DroneRad-v7", num_envs=n, vectorization_mode="vector_entry_point")
    obs, _ = ours.reset(seed=3)
    reference, _ = theirs.reset(seed=3)
    rng = np.random.default_rng(0)
    ended = np.zeros(n, dtype=bool)
    for _ in range(120):
        actions = random_actions(rng, n)
        new, reward, terminated, truncated, info = ours.step(actions)
        reference, ref_reward, ref_terminated, ref_truncated, _ = theirs.step(actions)
        live = ~ended
        np.testing.assert_array_equal(new[live], reference[live])
        np.testing.assert_array_equal(reward[live], ref_reward[live])
        np.testing.assert_array_equal(terminated[live], ref_terminated[live])
        np.testing.assert_array_equal(new[ended], obs[ended])
        assert (reward[ended] == 0).all() and not (terminated | truncated | info["new_reading"])[ended].any()
        assert (info["reward_terms"][ended] == 0).all()
        ended |= terminated | truncated
        obs = new
        if ended.sum() >= 3:
            break
    assert 3 <= ended.sum() < n
    state = ours.unwrapped.state
    fresh, info = ours.reset(options={"reset_mask": ended})
    np.testing.assert_array_equal(fresh[~ended], obs[~ended])
    np.testing.assert_array_equal(ours.unwrapped.state[~ended], state[~ended])
    np.testing.assert_array_equal(info["new_reading"], ended)
    np.testing.assert_array_equal(info["_cause"], ended)  # the info is the reset rows', as Gymnasium's vector envs give it
    assert (ours.unwrapped.state[ended, 3:] == 0).all()  # at rest at a new start
    for mask, match in ((np.zeros(n, dtype=bool), "at least one"), (np.ones(n + 1, dtype=bool), "shape"),
                        (np.ones(n, dtype=int), "bool")):
        with pytest.raises(ValueError, match=match):
            ours.reset(options={"reset_mask": mask})
    first = gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="disabled")
    with pytest.raises(ValueError, match="first reset"):
        first.reset(options={"reset_mask": np.array([True, False])})


def test_a_none_among_the_seeds_continues_that_rows_stream():
    """``reset(seed=[None, s])`` re-seeds only the rows given a seed; a None row draws its next
    scene from its own stream, as a scalar ``reset(seed=None)`` does (never from fresh entropy)."""
    scenes = []
    for _ in range(2):
        envs = gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="vector_entry_point")
        envs.reset(seed=0)
        envs.reset(seed=[None, 5])
        scenes.append(envs.unwrapped.true_source().copy())
    np.testing.assert_array_equal(scenes[0], scenes[1])
    scalar = gym.make("DroneRad-v7")
    scalar.reset(seed=0)
    scalar.reset()
    np.testing.assert_array_equal(scenes[0][0], scalar.unwrapped.true_source()[0])
    scalar.reset(seed=5)
    np.testing.assert_array_equal(scenes[0][1], scalar.unwrapped.true_source()[0])


def test_a_given_scene_outside_the_belief_s_strength_prior_is_refused():
    """A scene the belief's prior gives no mass (its strength outside ``source_strength`` widened by
    the margin) is refused, naming the strength and the prior; the env is left as it was."""
    env = gym.make("DroneRad-v7")
    obs, _ = env.reset(seed=0)
    source = env.unwrapped.true_source().copy()
    for strength in (1.0e6, 1.0e3):
        with pytest.raises(ValueError, match=r"strength .* outside the belief's prior \[2500.0, 100000.0\]"):
            env.reset(options={"scenario": Scenario(source=(5.0, 5.0), strength=strength)})
        np.testing.assert_array_equal(env.unwrapped.true_source(), source)
    env.reset(options={"scenario": Scenario(source=(5.0, 5.0), strength=9.0e4)})  # inside the margin: flown
    with pytest.raises(ValueError, match="source_strength"):
        gym.make("DroneRad-v7", tier="weak", scenario="paper_open")  # the paper's 1e4 among weak sources
    gym.make("DroneRad-v7", tier="weak", scenario="paper_open", source_strength=(200.0, 1.0e4))
