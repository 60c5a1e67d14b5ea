"""The task: when an episode ends (``outcome``) and what each step earns (``reward_terms``)."""

import gymnasium as gym
import numpy as np
import pytest

import drone_rad_env  # noqa: F401 (registers the ids)
from drone_rad_env import REWARD_TERMS, Obstacle, RewardWeights, Scenario
from drone_rad_env.task import ENTROPY_FLOOR
from drone_rad_env.task import CAPTURE, CAUSES, COLLISION, OUT_OF_ARENA, RUNNING, outcome, reward_terms

ARENA = np.array([-5.0, 10.0, 10.0])
SOURCE = np.array([5.0, 5.0, 1.0e4, 30.0])  # x, y, strength, background
NO_OBSTACLES = np.zeros((1, 4))


def state(x, y, vx=0.0, vy=0.0):
    return np.array([x, y, 0.1, vx, vy, 0.2])


def judge(s, obstacles=NO_OBSTACLES, source=SOURCE, radius=0.5, speed=1.0, start=None):
    """The outcome of a step that ends at ``s``, from ``start`` (default: a step of no length)."""
    x0, y0 = (s[0], s[1]) if start is None else start
    return outcome(x0, y0, s, source, obstacles, ARENA, radius, speed)


def test_causes_are_named():
    assert CAUSES[RUNNING] == "" and CAUSES[CAPTURE] == "capture"
    assert CAUSES[COLLISION] == "collision" and CAUSES[OUT_OF_ARENA] == "out_of_arena"


def test_flying_in_the_open_runs_on_and_reports_the_distance():
    cause, distance = judge(state(2.0, 1.0))
    assert cause == RUNNING and distance == pytest.approx(5.0)


def test_capture_needs_both_the_radius_and_the_speed():
    assert judge(state(5.0, 5.5, 0.0, -1.0))[0] == CAPTURE  # 0.5 m away at 1 m/s: both limits included
    assert judge(state(5.3, 5.3))[0] == CAPTURE
    assert judge(state(5.0, 5.0, 0.7, 0.72))[0] == RUNNING  # on the source, too fast
    assert judge(state(5.31, 5.4, 0.0, 0.0))[0] == RUNNING  # at rest, just outside the radius
    assert judge(state(6.0, 5.0), radius=1.0)[0] == CAPTURE
    assert judge(state(5.0, 5.0, 1.5, 0.0), speed=2.0)[0] == CAPTURE


def test_collision_inside_any_obstacle():
    obstacles = np.array([[1.0, 5.0, 0.5, 0.0], [0.0, 0.0, 0.0, 0.0], [3.0, 3.0, 1.0, 2.0]])
    assert judge(state(1.2, 5.2), obstacles)[0] == COLLISION
    assert judge(state(3.0, 2.1), obstacles)[0] == COLLISION  # the attenuating one too
    assert judge(state(1.0, 5.6), obstacles)[0] == RUNNING  # outside its surface
    assert judge(state(0.0, 0.1), obstacles)[0] == RUNNING  # an empty slot is no obstacle


def test_a_step_that_passes_through_an_obstacle_collides():
    """Both ends outside a small obstacle, the segment between them through it: a collision. A step
    beside it, or ending where it starts, is not one; the segment is tested against every obstacle."""
    obstacles = np.array([[0.0, 0.0, 0.0, 0.0], [2.0, 5.0, 0.2, 0.0]])
    fast = state(2.45, 5.05, 8.0, 0.0)  # 0.8 m a step at 8 m/s: from (1.65, 5.05), across the disc's middle
    assert judge(fast, obstacles)[0] == RUNNING  # (its ends alone would not tell)
    assert judge(fast, obstacles, start=(1.65, 5.05))[0] == COLLISION
    assert judge(state(2.45, 5.25, 8.0, 0.0), obstacles, start=(1.65, 5.25))[0] == RUNNING  # 0.25 m off the centre
    assert judge(state(2.45, 5.05), obstacles, start=(2.45, 5.05))[0] == RUNNING
    assert judge(state(1.0, 5.0), obstacles, start=(3.0, 5.0))[0] == COLLISION  # either direction


def test_the_env_counts_a_collision_between_two_steps():
    """A drone flung across a thin obstacle in one control step collides, in the scalar env and
    the vector env alike; a step ending past it does not carry the drone through."""
    from drone_rad_env import Arena

    scene = Scenario(name="thin", arena=Arena(), source=(8.0, 8.0), strength=1.0e4, background=30.0,
                     obstacles=(Obstacle((2.0, 5.0), 0.2),), start=(0.8, 5.0, 0.0, 9.0, 0.0, 0.0))
    env = gym.make("DroneRad-v7")
    env.reset(seed=0, options={"scenario": scene})
    hover = np.zeros(2, dtype=np.float32)
    _, _, terminated, _, info = env.step(hover)  # 0.9 m in 0.1 s: from x = 0.8 to 1.7, short of the disc (1.8-2.2)
    assert not terminated
    _, _, terminated, _, info = env.step(hover)  # to about 2.6: past it, the step's path through it
    assert terminated and info["cause"] == "collision"
    vector = gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="vector_entry_point")
    vector.reset(seed=0, options={"scenario": scene})
    for _ in range(2):
        _, _, terminated, _, info = vector.step(np.zeros((2, 2), dtype=np.float32))
    assert terminated.all() and list(info["cause"]) == ["collision", "collision"]


@pytest.mark.parametrize("x, y", [(-5.01, 5.0), (10.01, 5.0), (2.0, -0.01), (2.0, 10.01)])
def test_leaving_the_arena(x, y):
    assert judge(state(x, y))[0] == OUT_OF_ARENA


def test_a_nan_position_is_outside_the_arena():
    assert judge(state(np.nan, 5.0))[0] == OUT_OF_ARENA and judge(state(2.0, np.nan))[0] == OUT_OF_ARENA


@pytest.mark.parametrize("make, start, action", [
    (dict(params=drone_rad_env.QuadrotorParams(max_moment=1.7e308)), (0.0, 1.0), (0.0, 1.0)),  # a spin at the largest float
    (dict(params=drone_rad_env.QuadrotorParams(gravity=1.7e308, max_thrust=1.7e308)), (0.0, 1.0), (1.0, 0.0)),  # a fall
    (dict(params=drone_rad_env.QuadrotorParams(inertia=1e-310)), (0.0, 1.0), (0.0, 1.0)),  # a moment on no inertia
])
def test_a_step_that_overflows_the_floats_leaves_the_arena_with_nothing_non_finite(make, start, action):
    """Floats overflowing in a step (extreme parameters; a start of extreme speed is refused when
    the scenario is given) end the episode as leaving the arena, the drone held where the step began: no NaN in the observation, the
    reward or the info."""
    env = gym.make("DroneRad-v7", **make)
    obs, info = env.reset(seed=0, options={"scenario": Scenario(source=(5.0, 5.0), start=start)})
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(np.array(action, dtype=np.float32))
        assert np.isfinite(obs).all() and env.observation_space.contains(obs) and np.isfinite(reward)
        assert np.isfinite(info["reward_terms"]).all() and np.isfinite(info["distance"])
        if terminated:
            break
    assert terminated and info["cause"] == "out_of_arena"


def test_the_arena_includes_its_edges():
    for x, y in ((-5.0, 5.0), (10.0, 5.0), (2.0, 0.0), (2.0, 10.0)):
        assert judge(state(x, y))[0] == RUNNING


def test_collision_counts_before_leaving_the_arena_before_capture():
    at_the_wall = np.array([9.8, 5.0, 1.0e4, 30.0])
    straddling = np.array([[10.0, 5.0, 0.5, 0.0]])  # an obstacle across the right wall
    outside = state(10.1, 5.0)
    assert judge(outside, straddling, at_the_wall)[0] == COLLISION  # inside it, out of the arena, within capture
    assert judge(outside, NO_OBSTACLES, at_the_wall)[0] == OUT_OF_ARENA  # out of the arena, within capture
    assert judge(state(9.9, 5.0), straddling, at_the_wall)[0] == COLLISION  # inside it and within capture
    assert judge(state(9.9, 5.0), NO_OBSTACLES, at_the_wall)[0] == CAPTURE


WEIGHTS = RewardWeights(progress=2.0, time=0.05, control=0.3, capture=7.0, crash=11.0, information=0.4).as_array()


def terms_of(previous, distance, action, cause):
    out = np.full(len(REWARD_TERMS), np.nan)
    total = reward_terms(previous, distance, np.asarray(action, dtype=np.float64), cause, WEIGHTS, out)
    return total, out


def test_reward_weights_are_in_the_terms_order():
    assert REWARD_TERMS == ("progress", "time", "control", "capture", "crash", "information")
    np.testing.assert_array_equal(WEIGHTS, [2.0, 0.05, 0.3, 7.0, 11.0, 0.4])


def test_the_step_reward_terms_and_their_sum():
    total, out = terms_of(4.0, 3.5, [0.6, -0.8], RUNNING)
    np.testing.assert_allclose(out, [2.0 * 0.5, -0.05, -0.3 * 0.5 * 1.0, 0.0, 0.0, 0.0], rtol=1e-15)
    assert total == pytest.approx(out.sum(), abs=1e-15)
    total, out = terms_of(3.0, 3.2, [0.0, 0.0], RUNNING)
    np.testing.assert_allclose(out, [-0.4, -0.05, 0.0, 0.0, 0.0, 0.0])  # moving away costs progress


@pytest.mark.parametrize("cause, capture, crash", [(CAPTURE, 7.0, 0.0), (COLLISION, 0.0, -11.0), (OUT_OF_ARENA, 0.0, -11.0),
                                                   (RUNNING, 0.0, 0.0)])
def test_capture_bonus_and_crash_penalty(cause, capture, crash):
    total, out = terms_of(1.0, 0.4, [0.1, 0.2], cause)
    assert out[3] == capture and out[4] == crash
    assert total == pytest.approx(out.sum(), abs=1e-15)


# -- in the environment ------------------------------------------------------------------------------------


def check_terms(info, reward):
    terms = info["reward_terms"]
    assert terms.shape == (6,) and np.isfinite(terms).all()
    assert float(terms.sum()) == pytest.approx(reward, abs=1e-12)
    return terms


def test_reward_terms_sum_to_the_reward_in_the_env():
    weights = {"progress": 1.5, "time": 0.02, "control": 0.2, "capture": 5.0, "crash": 8.0}
    env = gym.make("DroneRad-v7", reward_weights=weights)
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=1)
    np.testing.assert_array_equal(info["reward_terms"], np.zeros(6))  # nothing earned at reset
    distance, crashes = info["distance"], 0
    for _ in range(400):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        terms = check_terms(info, reward)
        assert terms[0] == pytest.approx(1.5 * (distance - info["distance"]), abs=1e-12)
        assert terms[1] == -0.02
        assert terms[2] == pytest.approx(-0.2 * 0.5 * float(np.sum(np.clip(action.astype(np.float64), -1, 1) ** 2)), rel=1e-12)
        assert terms[3] == (5.0 if info["cause"] == "capture" else 0.0)
        assert terms[4] == (-8.0 if info["cause"] in ("collision", "out_of_arena") else 0.0)
        assert terms[5] == 0.0  # the information term is off by default
        crashes += terms[4] != 0
        distance = info["distance"]
        if terminated or truncated:
            _, info = env.reset()
            distance = info["distance"]
    assert crashes > 0  # random actions crash: the penalty was seen


def test_the_information_term_pays_for_the_entropy_a_reading_removes():
    """Potential-based: the term of each reading step is ``w (H_before - H_after)`` with the
    entropies floored at ENTROPY_FLOOR, 0 on the other steps, so over an episode the terms sum
    to ``w (H_0 - H_end)``."""
    from baselines import ILQRExpert

    env = gym.make("DroneRad-v7", reward_weights={"information": 0.7})
    expert = ILQRExpert(env)
    obs, info = env.reset(seed=3)
    entropy = max(float(env.unwrapped.posterior().estimate.entropy[0]), ENTROPY_FLOOR)
    first, paid = entropy, 0.0
    for _ in range(60):
        obs, reward, terminated, truncated, info = env.step(expert.predict(obs)[0])
        check_terms(info, reward)
        after = max(float(env.unwrapped.posterior().estimate.entropy[0]), ENTROPY_FLOOR)
        if info["new_reading"]:
            assert info["reward_terms"][5] == pytest.approx(0.7 * (entropy - after), abs=1e-12)
        else:
            assert info["reward_terms"][5] == 0.0 and after == entropy
        paid += info["reward_terms"][5]
        entropy = after
        if terminated or truncated:
            break
    assert paid == pytest.approx(0.7 * (first - entropy), abs=1e-9) and paid > 1.0  # the flight narrowed the posterior


def test_capture_earns_the_bonus_in_the_env():
    env = gym.make("DroneRad-v7", scenario=Scenario(source=(5.0, 5.0), start=(5.0, 5.3)), noise="none")
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert terminated and info["cause"] == "capture"
    assert check_terms(info, reward)[3] == RewardWeights().capture


def test_vector_env_rewards_are_the_sums_of_their_terms():
    envs = gym.make_vec("DroneRad-v7", num_envs=4, scenario=Scenario(source=(8.0, 8.0), start=(1.0, 6.2), obstacles=(Obstacle((1.0, 5.0), 0.5),)))
    envs.reset(seed=0)
    for _ in range(30):
        _, reward, terminated, truncated, info = envs.step(np.tile([[-1.0, 0.0]], (4, 1)))
        np.testing.assert_allclose(reward, info["reward_terms"].sum(axis=1).astype(np.float32), rtol=1e-6)
        if terminated.any():
            assert np.all(info["reward_terms"][terminated, 4] == -RewardWeights().crash)
            break
    else:
        raise AssertionError("the drones never fell onto the obstacle")
