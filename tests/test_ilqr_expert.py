"""baselines.ilqr_expert: the iLQR expert around the paper's obstacle, on random noisy scenes, in hard scenes and
with every obstacle beyond the observation's slots."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from baselines import ILQRExpert, InfoExpert, OracleExpert
from drone_rad_env import Obstacle, QuadrotorParams, Scenario, make_preset
from drone_rad_env.simulation import action_to_control
from helpers import fly, run_batch


def test_ilqr_captures_on_paper_obstacle_without_entering_the_obstacle():
    env = gym.make("DroneRad-v7", scenario="paper_obstacle", noise="none")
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


# -- random scenes with obstacles and counting noise, through stable-baselines3 ------------------------------


@pytest.mark.slow
def test_ilqr_success_rate_on_random_noisy_scenes_through_evaluate_policy():
    """The default DroneRad-v7 (0-4 obstacles, Poisson counts), 80 episodes over 4 envs."""
    n_envs, episodes, seed = 4, 80, 0
    vec_env = DummyVecEnv([lambda: Monitor(gym.make("DroneRad-v7")) for _ in range(n_envs)])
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


# -- the hard scenes of the random distribution --------------------------------------------------------------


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
    env = gym.make("DroneRad-v7", scenario=scenario, noise="none")
    info, steps = fly(env, make(env))
    assert info["cause"] == "capture", (info["cause"], info["estimate"])


@pytest.mark.parametrize("make, seed", [(ILQRExpert, 45000007), (InfoExpert, 46000018)], ids=["iLQR", "Info"])
def test_experts_right_a_tilted_spinning_start_and_capture(make, seed):
    """From 0.8 rad of roll spinning at 2 rad/s, the hover LQR's roll-out toward a goal metres away
    flips the drone, and the first plan, stopped at its iteration cap, flew it out of the arena
    (these seeds did); the replan's second chance from the guess that rights the drone where it
    is captures."""
    env = gym.make("DroneRad-v7", scenario=Scenario(source=(5.0, 5.0), start=(0.0, 3.0, 0.8, 0.0, 0.0, 2.0),
                                                    strength=2e4, background=50.0))
    info, _ = fly(env, make(env), seed=seed)
    assert info["cause"] == "capture", info["cause"]


def test_the_steadying_guess_rights_the_drone_where_it_is():
    from baselines.guesses import steadying_guess, tracking_guess
    from baselines.ilqr import ILQRSettings

    settings = ILQRSettings.paper_high_cost()
    dynamics = settings.make_dynamics()
    x0 = np.array([0.0, 3.0, 0.8, 0.0, 0.0, 2.0])
    guess = steadying_guess(dynamics, settings, x0)
    assert guess.shape == (settings.horizon, 2) and np.isfinite(guess).all()
    states = dynamics.rollout(x0, guess)
    assert abs(states[-1, 2]) < 0.05 and np.abs(states[:, 2]).max() < 1.0  # righted, never flipped
    assert np.linalg.norm(states[-1, :2] - x0[:2]) < 1.5 and np.linalg.norm(states[-1, 3:5]) < 0.2
    toward = dynamics.rollout(x0, tracking_guess(dynamics, settings, x0, np.array([2.73, 5.19, 0.0, 0.0, 0.0, 0.0])))
    assert np.abs(toward[:, 2]).max() > np.pi  # (the tracking guess toward the first goal flips it)


def test_experts_see_every_obstacle_beyond_the_observations_slots():
    """Eight obstacles, one observation slot: the iLQR still plans around all of them."""
    env = gym.make("DroneRad-v7", tier="cluttered", observed_obstacles=1)
    expert = ILQRExpert(env)
    obs, _ = env.reset(seed=3)
    frame = expert.view.frame(obs)
    assert frame.obstacle_present.sum() == len(env.unwrapped.scenario.obstacles) >= 5
    _, causes = run_batch(ILQRExpert, 12, 4_200_000, tier="cluttered", observed_obstacles=1)
    assert "collision" not in causes.tolist()


@pytest.mark.parametrize("params", [QuadrotorParams(mass=0.9), QuadrotorParams(max_thrust=20.0)], ids=["heavy", "strong"])
def test_experts_plan_within_the_thrust_the_action_gives(params):
    """Away from a thrust-to-weight of 2 the action reaches hover +- min(F_max - m g, m g), not
    [0, F_max]: plans made for [0, F_max] asked for thrust the env clipped, and the oracle fell or
    left the arena (in 30 default scenes from seed 1000: the heavy drone in 18, the strong one in 3)."""
    np.testing.assert_array_equal(action_to_control(np.array([[-1.0, -1.0], [1.0, 1.0]]), params),
                                  [params.control_low, params.control_high])
    for make in (OracleExpert, ILQRExpert):
        _, causes = run_batch(make, 12, 1000, params=params)
        assert set(causes) == {"capture"}, (make.__name__, causes)


@pytest.mark.parametrize("make", [ILQRExpert, InfoExpert, OracleExpert], ids=["iLQR", "Info", "Oracle"])
def test_the_default_settings_fit_their_plan_step_to_any_control_period(make):
    """A control period that does not divide the presets' 0.2 s plan step (0.15 s) gets the
    nearest whole number of periods, the plan still 5 s long; one that does keeps the preset as
    it is. Settings given to an expert are flown as given, and refused where they do not fit."""
    from baselines.ilqr import ILQRSettings

    env = gym.make("DroneRad-v7", control_period=0.15, measurement_interval=0.9)
    expert = make(env)
    assert expert.settings.dt == pytest.approx(0.15) and expert.settings.horizon == 33
    info, _ = fly(env, expert, seed=3)
    assert info["cause"] == "capture"
    default = make(gym.make("DroneRad-v7"))
    assert default.settings.dt == 0.2 and default.settings.horizon == 25
    preset = ILQRSettings.paper_high_cost()
    assert preset.for_control_period(0.1) is preset and preset.for_control_period(0.05) is preset
    assert (preset.for_control_period(0.3).dt, preset.for_control_period(0.3).horizon) == (0.3, 17)
    if make is not OracleExpert:  # (the oracle takes no settings)
        with pytest.raises(ValueError, match=r"control_period \(0.15 s\); settings.for_control_period\(0.15\)"):
            make(env, settings=preset)


def test_a_longer_plan_step_keeps_its_substeps_and_its_points_spacing():
    """Fitted to a longer control period, the presets keep their RK4 substep (``dt / substeps``)
    and the spacing of their plan's points at the speed limit (``speed_limit x dt``), on which
    reading the obstacle cost at the points rests; a shorter step keeps both settings."""
    from baselines.ilqr import ILQRSettings

    preset = ILQRSettings.preset("oracle")
    for period, substeps, speed in ((1.0, 5, 1.0), (0.3, 2, 5.0 / 1.5), (0.5, 3, 2.0), (0.15, 1, 5.0)):
        fitted = preset.for_control_period(period)
        assert fitted.substeps == substeps and fitted.speed_limit == pytest.approx(speed), period
        assert fitted.dt / fitted.substeps <= preset.dt / preset.substeps + 1e-12
        assert fitted.speed_limit * fitted.dt <= preset.speed_limit * preset.dt + 1e-12


@pytest.mark.parametrize("make", [ILQRExpert, OracleExpert], ids=["iLQR", "Oracle"])
def test_at_a_long_control_period_the_plans_go_round_the_obstacles(make):
    """At a 1 s control period the plan's points were 5 m apart at the 5 m/s speed limit and the
    plans flew through obstacles between them (13 and 15 of these 30 cluttered scenes collided);
    with the spacing kept every scene is captured and none collides."""
    from agents.evaluation import Chunk, run_chunk

    runs = run_chunk(Chunk("cluttered", {"tier": "cluttered", "control_period": 1.0, "measurement_interval": 1.0},
                           make.__name__, 0, 30), make)
    assert [r.cause for r in runs] == ["capture"] * 30


def test_the_second_chance_is_chosen_as_ilqr_chooses_collision_free_first(monkeypatch):
    """A capped plan's retry from the steadying guess is kept only by ilqr's own rule among guesses:
    a collision-free plan over a cheaper one that collides, else the cheaper."""
    import dataclasses

    from baselines import ilqr_expert

    real = ilqr_expert.ilqr_batch
    env = gym.make("DroneRad-v7")
    for first, retry, kept in (((True, 100.0), (False, 50.0), 0), ((False, 100.0), (True, 500.0), 1),
                               ((True, 100.0), (True, 50.0), 1), ((True, 100.0), (True, 150.0), 0)):
        plans = []

        def fake(costs, dynamics, x0s, guesses, options, plans=plans, spec=(first, retry)):
            (solution,) = real(costs, dynamics, x0s, guesses, options)  # (one env: one problem a call)
            free, value = spec[len(plans) % 2]
            plans.append(dataclasses.replace(solution, status="max_iterations", collision_free=free, cost=value))
            return [plans[-1]]

        monkeypatch.setattr(ilqr_expert, "ilqr_batch", fake)
        expert = ILQRExpert(env)
        obs, _ = env.reset(seed=0)
        expert.predict(obs, deterministic=True)  # the first reading's replan, and its second chance
        assert len(plans) == 2 and expert.last_results[0] is plans[kept], (first, retry)
