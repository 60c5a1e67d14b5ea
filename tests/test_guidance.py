"""agents.guidance: the action layer, its safety filter, deadlock escape, shield and residual chase."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from agents.guidance import (GoalLayer, GuidanceLayer, GuidanceSettings, GuidanceVectorWrapper, chase_acceleration,
                             escape_deadlock, make_layer, safe_acceleration)
from baselines.pd import PDGains
from drone_rad_env import EnvView, Scenario
from helpers import causes_of_flight


def frame_at(state, obstacles=()):
    """A one-row Frame (world coordinates, every obstacle) for a drone in the given state."""
    env = gym.make("DroneRad-v7", noise="none")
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


def _shipped_settings() -> GuidanceSettings:
    from agents.train import load_hyperparams

    return GuidanceSettings(**load_hyperparams()["guidance"])


@pytest.mark.parametrize("settings", ["defaults", "shipped"])
@pytest.mark.parametrize("tier", ["default", "cluttered"])
def test_the_action_layer_keeps_the_drone_clear_whatever_it_is_commanded(tier, settings):
    """Random full-scale commands, held for a second at a time (the worst a policy can do: late
    reversals at speed): not one collision and not one exit from the arena, with the layer's
    defaults and with the shipped agent's settings (the command a correction of the chase)."""
    n = 128
    layer_settings = GuidanceSettings() if settings == "defaults" else _shipped_settings()
    env = GuidanceVectorWrapper(gym.make_vec("DroneRad-v7", num_envs=n, tier=tier, vectorization_mode="vector_entry_point"),
                                layer_settings)
    env.reset(seed=5)
    rng = np.random.default_rng(5)
    causes = []
    for step in range(200):
        if step % 10 == 0:
            command = np.where(rng.uniform(size=(n, 1)) < 0.5, np.sign(rng.uniform(-1, 1, (n, 2))), rng.uniform(-1, 1, (n, 2)))
        _, _, terminated, truncated, info = env.step(command)
        causes += info["cause"][terminated | truncated].tolist()
    if settings == "defaults" or tier == "cluttered":
        # the shield had work to do. (The shipped goal layer's commands only move the expert's
        # goal, within the belief's width; on the default tier's sparse obstacles the iLQR's own
        # 0.7 m margin keeps every drone of this run 0.3 m or more off a surface, and the shield,
        # following its plan, has nothing to change: there the test shows no collision alone.)
        assert env.layer.shielded > 0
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
    env = GuidanceVectorWrapper(gym.make_vec("DroneRad-v7", num_envs=16, tier="cluttered", observed_obstacles=1,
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
    env = GuidanceVectorWrapper(gym.make_vec("DroneRad-v7", num_envs=2, scenario="paper_obstacle", noise="none",
                                             vectorization_mode="vector_entry_point"), GuidanceSettings(residual=True))
    causes = causes_of_flight(env, lambda obs: np.zeros((2, 2)), seed=0)
    assert causes.tolist() == ["capture", "capture"]
    frame, _ = frame_at((0.0, 5.0, 0, 0, 0, 0))
    frame.estimate[:] = [[4.0, 5.0]]
    ahead = chase_acceleration(frame)
    assert ahead[0, 0] == GuidanceSettings().max_accel and ahead[0, 1] == 0.0  # far, at rest: full push toward it
    frame.state[:, 0], frame.state[:, 3] = 3.9, 3.0
    assert chase_acceleration(frame)[0, 0] < 0.0  # 0.1 m short at 3 m/s: brake


def test_the_chase_brakes_earlier_by_its_lag_and_settles_by_its_stiffness():
    frame, _ = frame_at((0.0, 5.0, 0, 3.0, 0, 0))  # 3 m/s toward an estimate 2 m ahead
    frame.estimate[:] = [[2.0, 5.0]]
    plain = GuidanceSettings(chase_gain=1.0, max_accel=100.0)  # the command is then the desired velocity's change
    lagged = GuidanceSettings(chase_gain=1.0, max_accel=100.0, chase_lag=0.2)
    desired = lambda settings: chase_acceleration(frame, settings)[0, 0] + 3.0
    assert desired(plain) == pytest.approx(np.sqrt(2.0 * 2.5 * (2.0 - 0.2)))
    assert desired(lagged) == pytest.approx(np.sqrt(2.0 * 2.5 * (2.0 - 0.2 - 0.2 * 3.0)))  # 0.6 m sooner
    frame.state[:, 3] = -3.0  # flying away: no earlier braking
    assert chase_acceleration(frame, lagged)[0, 0] == chase_acceleration(frame, plain)[0, 0]
    frame.state[:, 3], frame.estimate[:] = 0.0, [[0.25, 5.0]]  # 0.25 m away, at rest
    stiff = GuidanceSettings(chase_gain=1.0, max_accel=100.0, chase_stiffness=2.0)
    assert chase_acceleration(frame, stiff)[0, 0] == pytest.approx(2.0 * 0.25)
    assert chase_acceleration(frame, plain)[0, 0] == pytest.approx(np.sqrt(2.0 * 2.5 * 0.05))  # the steep end


def test_the_shipped_layer_told_the_source_captures_every_tier_without_a_collision():
    from agents.evaluation.told import TellTheSource
    from agents.train import load_hyperparams

    settings = GuidanceSettings.from_mapping(load_hyperparams()["guidance"])
    for tier in ("default", "cluttered"):
        base = gym.make_vec("DroneRad-v7", num_envs=32, tier=tier, vectorization_mode="vector_entry_point")
        causes = causes_of_flight(GuidanceVectorWrapper(TellTheSource(base), settings), lambda obs: np.zeros((32, 2)), seed=123)
        assert (causes == "capture").all(), (tier, causes)


def test_the_chase_heads_for_a_tangent_of_the_first_obstacle_in_its_way():
    from agents.guidance import _detour

    position, goal = np.array([[0.0, 5.0], [0.0, 5.0]]), np.array([[4.0, 5.0], [0.0, 9.0]])
    obstacles = np.zeros((2, 2, 4))
    obstacles[:, 0] = (2.0, 5.2, 0.5, 0.0)  # across the first way, beside the second
    obstacles[:, 1] = (3.0, 9.0, 0.4, 0.0)  # off both ways
    waypoint = _detour(position, goal, obstacles, 0.5, 0.3)
    centre, radius = np.array([2.0, 5.2]), 1.3
    w = waypoint[0]
    assert abs(np.linalg.norm(w - centre) - radius) < 0.01  # on the grown disc
    assert abs(np.dot(w - position[0], w - centre)) < 0.02  # where the line from the drone touches it
    assert w[1] < 5.0  # on the side the straight way already leans to (below the centre)
    np.testing.assert_array_equal(waypoint[1], goal[1])  # nothing in the second way


def test_the_detour_leaves_a_goal_beside_an_obstacle_outside_its_discs():
    from agents.guidance import _detour

    position, goal = np.array([[5.0, 1.0]]), np.array([[5.0, 5.75]])  # 0.25 m above the obstacle's surface
    obstacles = np.array([[[5.0, 5.0, 0.5, 0.0]]])
    waypoint = _detour(position, goal, obstacles, 0.5, 0.3)
    assert np.linalg.norm(waypoint[0] - (5.0, 5.0)) < 0.75  # a tangent of a disc shrunk to leave the goal out
    np.testing.assert_array_equal(_detour(np.array([[5.0, 5.8]]), goal, obstacles, 0.5, 0.3), goal)  # goal in plain view


@pytest.mark.parametrize("source", [(5.0, 5.75), (5.0, 6.1)])
def test_the_chase_told_the_source_captures_it_beside_an_obstacle(source):
    """A source 0.25-0.6 m from an obstacle's surface, inside the detour's grown disc: reached, not circled."""
    from agents.evaluation.told import TellTheSource

    scene = Scenario(source=source, start=(5.0, 1.0, 0.0, 0.0, 0.0, 0.0), obstacles=((5.0, 5.0, 0.5),))
    base = gym.make_vec("DroneRad-v7", num_envs=1, scenario=scene, noise="none", vectorization_mode="vector_entry_point")
    envs = GuidanceVectorWrapper(TellTheSource(base), GuidanceSettings(residual=True))
    envs.reset(seed=0)
    for _ in range(300):
        _, _, terminated, truncated, info = envs.step(np.zeros((1, 2)))
        if terminated[0] or truncated[0]:
            break
    assert info["cause"][0] == "capture", info["cause"][0]
    envs.close()


def test_the_layers_attitude_law_takes_the_settings_tilt_bound_and_gains():
    env = gym.make("DroneRad-v7")
    layer = GuidanceLayer(env, GuidanceSettings(max_tilt=0.9, attitude_kp=100.0, attitude_kv=20.0))
    assert (layer.gains.max_tilt, layer.gains.kp_theta, layer.gains.kv_theta) == (0.9, 100.0, 20.0)
    assert GuidanceLayer(env).gains == PDGains()  # by default the PD expert's own


@pytest.mark.parametrize("goal_expert", ["ilqr", "info"])
def test_the_goal_layer_with_no_command_is_its_expert(goal_expert):
    """A zero command leaves the expert's goal where the expert puts it: without the shield
    the layer's actions are the expert's (the iLQR expert's or the InfoExpert's), step for step
    through whole episodes."""
    from baselines import ILQRExpert, InfoExpert

    n = 16
    ours = gym.make_vec("DroneRad-v7", num_envs=n, tier="cluttered", vectorization_mode="vector_entry_point")
    theirs = gym.make_vec("DroneRad-v7", num_envs=n, tier="cluttered", vectorization_mode="vector_entry_point")
    layer = GoalLayer(ours, GuidanceSettings(layer="goal", goal_expert=goal_expert, safety=False))
    expert = {"ilqr": ILQRExpert, "info": InfoExpert}[goal_expert](theirs)
    obs, _ = ours.reset(seed=31)
    reference, _ = theirs.reset(seed=31)
    ended = 0
    for _ in range(120):
        action = layer.act(obs, np.zeros((n, 2)))
        np.testing.assert_array_equal(action, expert.predict(reference)[0])
        obs, _, terminated, truncated, _ = ours.step(action)
        reference, *_ = theirs.step(action)
        ended += int((terminated | truncated).sum())
    assert ended >= n


@pytest.mark.parametrize("goal_expert", ["ilqr", "info"])
def test_the_goal_layer_moves_the_goal_by_its_reach_at_readings_only(goal_expert):
    from baselines import ILQRExpert, InfoExpert

    env = gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="vector_entry_point")
    layer = GoalLayer(env, GuidanceSettings(layer="goal", goal_reach=2.0, goal_expert=goal_expert))
    obs, _ = env.reset(seed=4)
    action = layer.act(obs, np.array([[0.0, 0.0], [0.5, -0.25]]))
    own = layer.expert.goal[0].copy()
    frame = EnvView(env).frame(obs)
    expert = {"ilqr": ILQRExpert, "info": InfoExpert}[goal_expert]
    expert_target = expert._target(layer.expert, np.arange(2), frame)  # where the expert itself would go
    np.testing.assert_allclose(own, layer.expert._safe_goal(expert_target[:1], frame.bounds[:1], frame.obstacles[:1])[0])
    reach = min(frame.credible_radius[1], 2.0)  # the reach, or the credible radius if it is shorter
    wanted = layer.expert._safe_goal(expert_target[1:] + reach * np.array([0.5, -0.25]), frame.bounds[1:], frame.obstacles[1:])
    np.testing.assert_allclose(layer.expert.goal[1], wanted[0])
    obs, *_ = env.step(action)
    layer.act(obs, np.ones((2, 2)))  # between readings the command is not read
    assert layer.expert.goal[0] == pytest.approx(own) and layer.expert.goal[1] == pytest.approx(wanted[0])


def test_a_lazy_command_is_asked_for_only_when_a_row_replans_and_flies_the_same():
    """A command given as a function is called only at the steps where some row replans (a
    reading, an episode's start), and the flight is the same as with the commands given every step."""
    n = 6
    envs = [gym.make_vec("DroneRad-v7", num_envs=n, vectorization_mode="vector_entry_point") for _ in range(2)]
    eager, lazy = (GoalLayer(env, GuidanceSettings(layer="goal", goal_expert="ilqr")) for env in envs)
    rng = np.random.default_rng(3)
    obs_eager, _ = envs[0].reset(seed=8)
    obs_lazy, _ = envs[1].reset(seed=8)
    asked, replanning = [], []
    for _ in range(60):
        command = rng.uniform(-1.0, 1.0, (n, 2))
        due = lazy.expert.replans(EnvView(envs[1]).frame(obs_lazy))
        replanning.append(bool(due.any()))

        def lazy_command(rows, due=due, command=command):
            np.testing.assert_array_equal(rows, due)  # the mask of the rows that replan
            asked.append(True)
            return np.where(rows[:, None], command, -command)  # the other rows' commands are not read

        action = lazy.act(obs_lazy, lazy_command)
        np.testing.assert_array_equal(action, eager.act(obs_eager, command))
        if len(asked) < sum(replanning):
            raise AssertionError("a replanning step did not ask for the command")
        obs_eager, *_ = envs[0].step(action)
        obs_lazy, *_ = envs[1].step(action)
    assert len(asked) == sum(replanning) and 4 <= len(asked) <= 30  # one step in ten per row, rows out of step after their ends


@pytest.mark.parametrize("scene", [
    Scenario(source=(-2.5, 3.6), start=(1.01, 6.16), obstacles=((-0.05, 6.15, 0.8, 9.0),), strength=2.0e4),
    Scenario(source=(0.28, 1.95), start=(-0.3, 6.02), obstacles=((0.65, 5.93, 0.86),), strength=2.0e4),
], ids=["shielded-1000016", "cluttered-1000199"])
def test_the_goal_layer_leaves_an_obstacle_it_starts_beside(scene):
    """A drone at rest a few centimetres outside the shield's clearance of an obstacle, the source
    behind it (where two trained agents stopped, replayed). With the shield braking alone, the
    iLQR's way round grazes the obstacle, the shield refuses it, and the drone first backs away;
    without that, in both scenes, it braked there at every step until the time limit. With the
    shipped shield, which follows the plan, the way round is checked clear and flown."""
    from agents.evaluation.told import TellTheSource

    for follow in (0.0, None):
        env = TellTheSource(gym.make_vec("DroneRad-v7", num_envs=1, scenario=scene, vectorization_mode="vector_entry_point"))
        settings = _shipped_settings()
        settings = settings if follow is None else dataclasses.replace(settings, shield_follow=follow)
        wrapped = GuidanceVectorWrapper(env, settings)
        assert causes_of_flight(wrapped, lambda obs: np.zeros((1, 2)), seed=0)[0] == "capture"
        if follow == 0.0:
            assert wrapped.layer.shielded >= 1


def test_the_goal_layers_shield_follows_the_plan_where_braking_straight_on_would_refuse_it():
    """In cluttered scenes the shield braking alone changes the InfoExpert's controls hundreds of
    times (its way round an obstacle, braked straight on, would hit it); following the plan
    before braking it changes next to none, and no drone collides either way."""
    changed = {}
    for follow in (0.0, 2.0):
        settings = dataclasses.replace(_shipped_settings(), shield_follow=follow)
        env = GuidanceVectorWrapper(gym.make_vec("DroneRad-v7", num_envs=32, tier="cluttered",
                                                 vectorization_mode="vector_entry_point"), settings)
        causes = causes_of_flight(env, lambda obs: np.zeros((32, 2)), seed=9_000_000)
        assert "collision" not in causes.tolist() and "out_of_arena" not in causes.tolist()
        changed[follow] = env.layer.shielded
    assert changed[0.0] >= 50 and changed[2.0] <= changed[0.0] / 10, changed


def test_the_tracking_law_is_numpys_and_the_shield_follows_the_experts_plan():
    """The one tracking law (``tracked_control``, which the expert flies and the shield predicts
    the expert's flight by) is numpy's ``clip(u_k + K_k @ (s - s_k))`` bit for bit at every control
    step of a flight and past the plan's end, the expert's actions are those controls' actions
    bit for bit, and a plan copied at a replan gives the expert's next controls while the
    expert keeps it."""
    from baselines import ILQRExpert
    from baselines.ilqr_expert import tracked_control
    from drone_rad_env.simulation import action_to_control, control_to_action

    env = gym.make_vec("DroneRad-v7", num_envs=1, tier="cluttered", vectorization_mode="vector_entry_point")
    expert = ILQRExpert(env)
    view = EnvView(env)
    params = expert.params
    low, high = action_to_control(-np.ones(2), params), action_to_control(np.ones(2), params)
    hover = float(expert.model.hover_control[0])
    obs, _ = env.reset(seed=3)
    copy, compared = None, 0
    for _ in range(300):
        frame = view.frame(obs)
        replanned = expert.replans(frame)[0]
        action = expert.act(frame)
        step, plan = int(expert._steps[0]), expert.last_results[0]  # the step this control is at
        k = step // expert._hold
        if step % expert._hold == 0:
            expected = plan.controls[k] + plan.gains[k] @ (frame.state[0] - plan.states[k])
            np.testing.assert_array_equal(expert._held[0], expected)
        np.testing.assert_array_equal(action[0], control_to_action(np.clip(expert._held[0], low, high), params).astype(np.float32))
        held = np.zeros(2)
        flown = tracked_control(frame.state[0], k * expert._hold, plan.states, plan.controls, plan.gains, expert._hold,
                                hover, held, low, high)
        np.testing.assert_array_equal(flown, np.clip(plan.controls[k] + plan.gains[k] @ (frame.state[0] - plan.states[k]), low, high))
        late = np.zeros(2)  # past the plan's end: its end held at hover, as the expert holds it
        tracked_control(frame.state[0], expert._hold * (len(plan.controls) + 3), plan.states, plan.controls, plan.gains,
                        expert._hold, hover, late, low, high)
        np.testing.assert_array_equal(late, expert.model.hover_control + plan.gains[-1] @ (frame.state[0] - plan.states[-1]))
        control = action_to_control(action[0], params)  # what the env flies (float32 actions)
        if copy is not None and not replanned:
            flown = tracked_control(frame.state[0], copy[3], *copy[:3], expert._hold, hover, copy[4], low, high)
            np.testing.assert_allclose(flown, control, rtol=1e-5, atol=1e-5)
            copy[3] += 1
            compared += 1
        else:
            copy = [plan.states.copy(), plan.controls.copy(), plan.gains.copy(), int(expert._steps[0]) + 1, expert._held[0].copy()]
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated[0] or truncated[0]:
            break
    assert compared >= 20


def test_layers_are_made_by_the_settings():
    env = gym.make("DroneRad-v7")
    assert type(make_layer(env, GuidanceSettings())) is GuidanceLayer
    assert type(make_layer(env, GuidanceSettings(layer="goal"))) is GoalLayer
    with pytest.raises(ValueError, match="layer"):
        GuidanceSettings(layer="waypoint")
    with pytest.raises(ValueError, match="goal_reach"):
        GuidanceSettings(layer="goal", goal_reach=-1.0)
    with pytest.raises(ValueError, match="goal_expert must be one of"):
        GuidanceSettings(layer="goal", goal_expert="pd")


def test_guidance_layer_validation():
    with pytest.raises(ValueError, match="max_accel"):
        GuidanceSettings(max_accel=-1.0)
    with pytest.raises(ValueError, match="braking"):
        GuidanceSettings(braking=float("nan"))
    for follow in (-0.5, 10.5, float("inf")):
        with pytest.raises(ValueError, match="shield_follow"):
            GuidanceSettings(shield_follow=follow)
    with pytest.raises(ValueError, match="max_tilt must be below pi/2"):
        GuidanceSettings(max_tilt=1.6)
    with pytest.raises(ValueError, match="DroneRad"):
        GuidanceLayer(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="gains must be a PDGains, got dict"):
        GuidanceLayer(gym.make("DroneRad-v7"), gains={"max_tilt": 0.3})


@pytest.mark.parametrize("layer", ["acceleration", "goal"])
def test_a_layer_refuses_a_command_that_is_not_finite_or_not_one_per_observation(layer):
    """As the env refuses a non-finite action, a layer refuses a non-finite command: a NaN would
    otherwise become the expert's goal, or a hover, silently. Its state is left as it was."""
    env = gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="vector_entry_point")
    obs, _ = env.reset(seed=4)
    bad, good = make_layer(env, GuidanceSettings(layer=layer)), make_layer(env, GuidanceSettings(layer=layer))
    for command, match in (([[np.nan, 0.0], [0.0, 0.0]], "must be finite"), ([[np.inf, 0.0], [0.0, 0.0]], "must be finite"),
                           ([0.1, 0.2, 0.3], r"must be \[2, 2\] for 2 observations"), ([[0.1, 0.2]], r"\[2, 2\]"),
                           ("ab", "must be numbers")):
        with pytest.raises(ValueError, match=match):
            bad.act(obs, command)
    command = np.array([[0.3, -0.2], [2.0, 0.5]])  # (clipped to [-1, 1])
    np.testing.assert_array_equal(bad.act(obs, command), good.act(obs, np.clip(command, -1, 1)))


def test_the_shield_judges_a_step_by_its_segment_as_the_env_does():
    """A step whose ends are clear of a small obstacle but whose path crosses it is no clearance
    at all (the env counts it a collision); beside it, the segment's nearest point counts."""
    from agents.guidance import _clearance

    obstacles = np.array([[1.4, 5.0, 0.05, 0.0], [0.0, 0.0, 0.0, 0.0]])
    bounds = np.array([-5.0, 10.0, 0.0, 10.0])
    end = np.array([1.8, 5.0, 0.0, 8.0, 0.0, 0.0])
    assert _clearance(1.8, 5.0, end, obstacles, bounds) == pytest.approx(0.35)  # the end alone: clear
    assert _clearance(1.0, 5.0, end, obstacles, bounds) == pytest.approx(-0.05)  # through its centre
    beside = np.array([1.8, 5.3, 0.0, 8.0, 0.0, 0.0])
    assert _clearance(1.0, 5.3, beside, obstacles, bounds) == pytest.approx(0.25)  # 0.3 m off its centre
