"""The one configuration: every keyword validated by name, tiers, the round trip, derived quantities."""

import math
from dataclasses import fields

import numpy as np
import pytest

from drone_rad_env import TIERS, Arena, BeliefSettings, DroneRadConfig, Obstacle, QuadrotorParams, RewardWeights, Scenario
from drone_rad_env.config import DEFAULT_ATTENUATION_RANGE, OBSERVATIONS

# (keyword, a bad value, the message's words): one or more per keyword of DroneRadConfig
BAD_VALUES = [
    ("scenario", "paper_closed", "scenario must be 'random', one of the presets"),
    ("scenario", 3, "scenario must be"),
    ("scenario", Scenario(source=(5.0, 5.0), obstacles=tuple(Obstacle((x, 8.0), 0.3) for x in range(-4, 6, 2))), "max_obstacles"),
    ("tier", "hard", "tier must be one of"),
    ("tier", ["weak"], "tier must be one of"),
    ("noise", "gaussian", "noise must be one of"),
    ("attenuation", "yes", "attenuation must be a pair"),
    ("attenuation", -1.0, "attenuation must be a finite non-negative"),
    ("attenuation", (3.0, 1.0), "attenuation must be a pair low <= high"),
    ("attenuation", (0.0, math.inf), "attenuation"),
    ("source_strength", (0.0, 1.0), "source_strength must be a pair low <= high of finite positive"),
    ("source_strength", 5.0, "source_strength must be a pair"),
    ("source_strength", "12", "source_strength must be a pair"),  # not the characters (1, 2)
    ("background", "05", "background must be a pair"),
    ("source_strength", (1.0, 2.0, 3.0), "source_strength must be a pair"),
    ("source_strength", (True, 5.0), "source_strength must be a pair"),  # booleans are not numbers
    ("background", (False, True), "background must be a pair"),
    ("background", (-1.0, 1.0), "background must be a pair low <= high of finite non-negative"),
    ("background", (math.nan, 1.0), "background"),
    ("min_obstacles", -1, "min_obstacles must be an integer >= 0"),
    ("min_obstacles", 5, r"min_obstacles \(5\) must not exceed max_obstacles \(4\)"),
    ("max_obstacles", 2.0, "max_obstacles must be an integer"),
    ("max_obstacles", True, "max_obstacles must be an integer"),
    ("obstacle_gap", -0.1, "obstacle_gap must be a finite non-negative"),
    ("obstacle_gap", "wide", "obstacle_gap must be a number"),
    ("observed_obstacles", -1, "observed_obstacles must be an integer >= 0"),
    ("observed_obstacles", 4.0, "observed_obstacles must be an integer"),
    ("observation", "pixels", "observation must be one of"),
    ("observation", np.array(["features"]), "observation must be one of"),  # a string, not an array of one
    ("noise", np.array(["poisson"]), "noise must be one of"),
    ("measurement_interval", 0.0, "measurement_interval must be a finite positive"),
    ("measurement_interval", 0.25, r"measurement_interval \(0.25 s\) must be a whole multiple of control_period"),
    ("measurement_interval", 0.05, "measurement_interval .* whole multiple"),
    ("control_period", math.nan, "control_period must be a finite positive"),
    ("control_period", -0.1, "control_period"),
    ("control_period", 1e-300, r"measurement_interval \(1.0 s\) must be at most 1000000 control periods"),
    ("max_episode_steps", 10**7, "max_episode_steps must be at most 1000000"),
    ("physics_substeps", 0, "physics_substeps must be an integer >= 1"),
    ("physics_substeps", 1.5, "physics_substeps"),
    ("physics_substeps", 2**63, "physics_substeps must be at most 10000"),  # (a float64 constant in the kernels)
    ("physics_substeps", 10**12, "physics_substeps must be at most 10000"),
    ("source_strength", (1e30, 1e30), r"source_strength up to 1e\+30 .* readings up to 1e\+32 cps .* beyond"),
    ("background", (20.0, 1e300), r"background up to 1e\+300 cps could give readings up to 1e\+300 cps"),
    ("params", None, "params must be a QuadrotorParams"),
    ("params", {"mas": 1.0}, "params: QuadrotorParams has no field 'mas'"),
    ("reward_weights", 3, "reward_weights must be a RewardWeights"),
    ("reward_weights", {"bogus": 1.0}, "reward_weights: RewardWeights has no field 'bogus'"),
    ("reward_weights", {"progress": -1.0}, "RewardWeights.progress"),
    ("reward_weights", {"crash": 1e308}, r"RewardWeights.crash must be at most 1e\+09"),  # (the reward overflowed)
    ("capture_radius", 0.0, "capture_radius must be a finite positive"),
    ("capture_radius", np.bool_(True), "capture_radius must be a number"),
    ("capture_speed", math.inf, "capture_speed"),
    ("arena", (0.0, 1.0, 2.0), "arena must be an Arena"),
    ("arena", Arena(0.0, 1.5, 10.0), "arena .* too small"),
    ("arena", Arena(0.0, 30.0, 3.0), r"arena .* does not fit the scene generator: .*start_height_range \(1.0, 3.0\).*ceiling must be above 3.0 m"),
    ("arena", Arena(0.0, 2.0, 10.0), r"arena .* too small for random scenarios \(it must be more than 2 m wide and high\)"),
    ("arena", Arena(-100.0, 100.0, 10.0), "arena is 200 m wide and 10 m high; the observation encodes arenas of at most 30 m"),
    ("arena", Arena(0.0, 10.0, 31.0), "arena is 10 m wide and 31 m high"),
    ("max_episode_steps", 0, "max_episode_steps must be an integer >= 1"),
    ("max_episode_steps", 10.0, "max_episode_steps"),
    ("belief", [], "belief must be a BeliefSettings"),
    ("belief", {"grid": (10**5, 10**5)}, "BeliefSettings.grid must be at most 256 cells each way"),
    ("max_obstacles", 65, "max_obstacles must be at most 64"),
    ("observed_obstacles", 10**9, "observed_obstacles must be at most 64"),
    ("scenario", Scenario(source=(5.0, 5.0), start=(0.0, 1.0, 0.0, 1e300, 0.0, 0.0)),
     r"the scenario's start .* moves at 1e\+300 m/s .* at most 25 m/s"),
    ("scenario", Scenario(source=(5.0, 5.0), start=(0.0, 1.0, 0.0, 0.0, 0.0, -60.0)), r"60 rad/s.*roll rates of 50 rad/s"),
    ("belief", {"grid": (3, 2)}, "BeliefSettings.grid"),
    ("scenario", {"strength": 1e4}, "scenario: .*missing 1 required positional argument: 'source'"),
    ("belief", BeliefSettings(strength_margin=1e306), r"source_strength \(5000.0, 50000.0\) widened by the belief's strength_margin .* inf"),
    ("source_strength", (3e-308, 1e-300), r"source_strength .* widened by the belief's strength_margin \(2.0\) .* positive normal"),
    ("min_distance", 0.0, "min_distance must be a finite positive"),
    ("min_distance", 20.0, r"min_distance 20.0 is larger than the arena \(its diagonal is 18.0"),  # as estimate_sources says
    ("min_distance", 1e300, "min_distance 1e\\+300 is larger than the arena"),
]


def test_every_keyword_has_a_bad_value_here():
    assert {name for name, *_ in BAD_VALUES} == {f.name for f in fields(DroneRadConfig)}


@pytest.mark.parametrize("name, value, match", BAD_VALUES, ids=[f"{n}={v!r}"[:40] for n, v, _ in BAD_VALUES])
def test_every_keyword_is_validated_by_name(name, value, match):
    with pytest.raises(ValueError, match=match):
        DroneRadConfig.from_keywords(**{name: value})


def test_unknown_keywords_are_listed_with_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown keyword argument\(s\) \['colour', 'speed'\]") as error:
        DroneRadConfig.from_keywords(speed=1.0, colour="red")
    for field in fields(DroneRadConfig):
        assert field.name in str(error.value)


def test_defaults():
    config = DroneRadConfig()
    assert DroneRadConfig.from_keywords() == config
    assert config.tier == "default" and config.noise == "poisson" and config.scenario == "random"
    assert config.mu_range == (0.0, 0.0) and config.observation in OBSERVATIONS
    assert config.steps_per_measurement == 10 and config.history_capacity == 31  # a reading at the start and one a second
    assert config.render_fps == 10
    generator = config.generator
    assert (generator.min_obstacles, generator.max_obstacles, generator.min_gap) == (0, 4, 1.5)
    assert generator.strength_range == (5.0e3, 5.0e4) and generator.background_range == (20.0, 80.0)
    assert config.fixed_scenario() is None


@pytest.mark.parametrize("tier", list(TIERS))
def test_tiers_are_applied(tier):
    config = DroneRadConfig.from_keywords(tier=tier)
    assert config.tier == tier
    default, tiered = DroneRadConfig(), DroneRadConfig(**TIERS[tier])
    for name in TIERS[tier]:
        assert getattr(config, name) == getattr(tiered, name) != getattr(default, name)
    for field in fields(DroneRadConfig):
        if field.name not in TIERS[tier] and field.name != "tier":
            assert getattr(config, field.name) == getattr(default, field.name)


def test_tier_values():
    assert DroneRadConfig.from_keywords(tier="weak").generator.strength_range == (200.0, 1000.0)
    assert DroneRadConfig.from_keywords(tier="shielded").mu_range == (3.0, 10.0)
    cluttered = DroneRadConfig.from_keywords(tier="cluttered").generator
    assert (cluttered.min_obstacles, cluttered.max_obstacles, cluttered.min_gap) == (5, 8, 1.2)


def test_explicit_keywords_win_over_the_tier():
    config = DroneRadConfig.from_keywords(tier="weak", source_strength=(300.0, 400.0), background=(50, 50))
    assert config.source_strength == (300.0, 400.0) and config.background == (50.0, 50.0)
    config = DroneRadConfig.from_keywords(tier="cluttered", max_obstacles=6, obstacle_gap=2.0)
    assert (config.min_obstacles, config.max_obstacles, config.obstacle_gap) == (5, 6, 2.0)
    with pytest.raises(ValueError, match="min_obstacles"):
        DroneRadConfig.from_keywords(tier="cluttered", max_obstacles=4)  # the tier's 5 exceeds it


@pytest.mark.parametrize("keywords", [
    {},
    {"tier": "weak"},
    {"tier": "cluttered", "observed_obstacles": 6},
    {"scenario": "paper_obstacle", "attenuation": True, "noise": "none"},
    {"scenario": Scenario(source=(3.0, 4.0), obstacles=((1.0, 1.0, 0.5, 2.0),)), "reward_weights": {"progress": 2.0}},
    {"attenuation": (1.0, 2.0), "measurement_interval": 0.5, "control_period": 0.05, "params": QuadrotorParams(mass=0.6),
     "arena": Arena(0.0, 12.0, 8.0), "belief": BeliefSettings(grid=(24, 16)), "max_episode_steps": 50, "min_distance": 0.2},
])
def test_keywords_round_trip(keywords):
    config = DroneRadConfig.from_keywords(**keywords)
    assert DroneRadConfig.from_keywords(**config.keywords()) == config
    assert set(config.keywords()) == {f.name for f in fields(DroneRadConfig)}
    assert config.replace() == config
    assert config.as_dict()["max_episode_steps"] == config.max_episode_steps


def test_numbers_are_normalised_and_numpy_scalars_accepted():
    config = DroneRadConfig.from_keywords(
        max_obstacles=np.int64(3), capture_radius=np.float32(0.25), source_strength=[np.float64(10), 20],
        reward_weights={"progress": np.float32(2.0), "crash": np.int64(3)}, obstacle_gap=1,
    )
    assert config.max_obstacles == 3 and type(config.max_obstacles) is int
    assert config.capture_radius == 0.25 and type(config.capture_radius) is float
    assert config.source_strength == (10.0, 20.0) and config.obstacle_gap == 1.0
    assert config.reward_weights == RewardWeights(progress=2.0, crash=3.0)
    assert type(config.reward_weights.progress) is float
    assert RewardWeights(time=np.float64(0.5)).time == 0.5


@pytest.mark.parametrize("value, expected", [(False, (0.0, 0.0)), (None, (0.0, 0.0)), (True, DEFAULT_ATTENUATION_RANGE),
                                             (np.bool_(True), DEFAULT_ATTENUATION_RANGE), (1.5, (1.5, 1.5)), ((1, 3), (1.0, 3.0))])
def test_attenuation_forms(value, expected):
    assert DroneRadConfig.from_keywords(attenuation=value).mu_range == expected


def test_presets_take_the_attenuations_middle():
    config = DroneRadConfig.from_keywords(scenario="paper_obstacle", attenuation=(1.0, 3.0))
    assert config.fixed_scenario().obstacles[0].mu == 2.0
    assert DroneRadConfig.from_keywords(scenario="paper_obstacle").fixed_scenario().obstacles[0].mu == 0.0
    huge = DroneRadConfig.from_keywords(scenario="paper_obstacle", attenuation=(1e308, 1.7e308))  # (their sum overflows)
    assert huge.fixed_scenario().obstacles[0].mu == 1.35e308
    given = Scenario(source=(3.0, 4.0), obstacles=((1.0, 1.0, 0.5, 2.0),))
    assert DroneRadConfig.from_keywords(scenario=given, attenuation=False).fixed_scenario() is given


def test_a_preset_flies_in_the_arena_asked_for_and_a_scenario_in_its_own():
    """``arena`` with a preset used to be ignored (the preset kept its own arena, the config
    reported the other): a preset now flies in it, or is refused where it does not fit; a
    Scenario keeps its own arena, and another one asked for beside it is refused."""
    import gymnasium as gym

    wide = Arena(-10.0, 20.0, 15.0)
    env = gym.make("DroneRad-v7", scenario="paper_open", arena=wide)
    env.reset(seed=0)
    assert env.unwrapped.scenario.arena == wide
    np.testing.assert_array_equal(env.unwrapped.known_scene().arena, [[-10.0, 20.0, 15.0]])
    with pytest.raises(ValueError, match=r"the preset 'paper_open' does not fit arena .* Scenario.source \(5.0, 5.0\) lies outside"):
        DroneRadConfig.from_keywords(scenario="paper_open", arena=Arena(-3.0, 3.0, 6.0))
    with pytest.raises(ValueError, match="the preset 'paper_obstacle' does not fit"):  # a preset given at reset too
        gym.make("DroneRad-v7", arena=Arena(-3.0, 3.0, 6.0)).reset(seed=0, options={"scenario": "paper_obstacle"})
    own = Scenario(source=(5.0, 5.0), arena=Arena(0.0, 20.0, 10.0))
    for arena in (Arena(), own.arena):
        assert DroneRadConfig.from_keywords(scenario=own, arena=arena).fixed_scenario().arena == own.arena
    with pytest.raises(ValueError, match=r"arena .* is not the scenario's own"):
        DroneRadConfig.from_keywords(scenario=own, arena=wide)


def test_the_interval_and_the_history():
    config = DroneRadConfig.from_keywords(measurement_interval=0.3, control_period=0.1, max_episode_steps=100)
    assert config.steps_per_measurement == 3 and config.history_capacity == 100 // 3 + 1


@pytest.mark.parametrize("period, fps", [(0.1, 10), (0.05, 20), (0.5, 2), (1.0, 1), (2.5, 1), (10.0, 1)])
def test_render_fps_is_at_least_one(period, fps):
    config = DroneRadConfig.from_keywords(control_period=period, measurement_interval=period * 2)
    assert config.render_fps == fps


def test_a_preset_is_checked_against_max_obstacles_as_a_given_scenario_is():
    """``scenario="paper_obstacle"`` holds one obstacle: with no obstacle slots in the scene
    arrays it is refused, by name or as the Scenario object alike."""
    from drone_rad_env import make_preset

    for scenario in ("paper_obstacle", make_preset("paper_obstacle")):
        with pytest.raises(ValueError, match="the scenario has 1 obstacles, more than max_obstacles=0"):
            DroneRadConfig.from_keywords(scenario=scenario, max_obstacles=0)
    assert DroneRadConfig.from_keywords(scenario="paper_open", max_obstacles=0).max_obstacles == 0


def test_a_given_scene_is_held_to_the_readings_the_belief_counts_and_the_stand_off():
    """A scene's own source and background, and its own arena, are checked as the generator's ranges are."""
    scene = dict(source=(5.0, 3.0), start=(0.0, 2.0), strength=1.0e4)
    with pytest.raises(ValueError, match=r"the scenario's source .* background of 1e\+300 cps\) could give readings"):
        DroneRadConfig.from_keywords(scenario=Scenario(**scene, background=1e300))
    small = Arena(0.0, 3.0, 3.0)
    with pytest.raises(ValueError, match="min_distance 5.0 is larger than the scenario's arena"):
        DroneRadConfig.from_keywords(scenario=Scenario(source=(1.0, 1.0), start=(2.0, 2.0), strength=1.0e4, background=30.0,
                                                       arena=small), min_distance=5.0)
    assert DroneRadConfig.from_keywords(scenario=Scenario(**scene, background=30.0)).fixed_scenario().background == 30.0
    # a fixed scene is held to its own source, not to the prior's range (which no reading comes from)
    DroneRadConfig.from_keywords(scenario=Scenario(**scene, background=30.0), source_strength=(1e3, 1e14))
    with pytest.raises(ValueError, match=r"source_strength up to 100000000000000.0 cps m\^2 .* readings up to 1e\+16"):
        DroneRadConfig.from_keywords(source_strength=(1e3, 1e14))
    with pytest.raises(ValueError, match="readings up to inf cps"):  # a stand-off whose square underflows: no ZeroDivisionError
        DroneRadConfig.from_keywords(min_distance=1e-170)


def test_a_scene_given_at_reset_is_held_to_the_same_limits():
    import gymnasium as gym

    env = gym.make("DroneRad-v7")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="the scenario's source .* could give readings"):
        env.reset(options={"scenario": Scenario(source=(5.0, 3.0), start=(0.0, 2.0), strength=1.0e4, background=1e300)})


def test_a_spec_with_dataclass_keywords_round_trips_through_json():
    """``EnvSpec.to_json`` writes a dataclass keyword as a dict of its fields (and a pair as a
    list): the env made from the JSON is the same env, step for step."""
    import gymnasium as gym
    from gymnasium.envs.registration import EnvSpec

    scene = Scenario(source=(6.0, 4.0), strength=2e4, start=(0.0, 2.0), background=30.0, arena=Arena(-4.0, 12.0, 9.0),
                     obstacles=(Obstacle((3.0, 3.0), 0.6, mu=1.5),), name="json")
    keywords = [dict(scenario=scene, params=QuadrotorParams(mass=0.6), reward_weights=RewardWeights(progress=2.0),
                     belief=BeliefSettings(strength_margin=3.0)),
                dict(arena=Arena(-6.0, 9.0, 10.0), attenuation=[3.0, 10.0])]
    for kw in keywords:
        env = gym.make("DroneRad-v7", **kw)
        twin = gym.make(EnvSpec.from_json(env.spec.to_json()))
        assert twin.unwrapped.config == env.unwrapped.config and hash(twin.unwrapped.config) == hash(env.unwrapped.config)
        obs, _ = env.reset(seed=4)
        twin_obs, _ = twin.reset(seed=4)
        np.testing.assert_array_equal(obs, twin_obs)
        for _ in range(25):
            np.testing.assert_array_equal(env.step(np.array([0.2, -0.1], np.float32))[0],
                                          twin.step(np.array([0.2, -0.1], np.float32))[0])
    assert DroneRadConfig(attenuation=[3, 10]).attenuation == (3.0, 10.0)  # a pair held as a tuple: hashable, equal
    assert DroneRadConfig(attenuation=[3, 10]) == DroneRadConfig(attenuation=(3.0, 10.0))
    with pytest.raises(ValueError, match=r"Scenario.obstacles\[0\]: Obstacle has no field 'centre'"):
        Scenario(source=(5.0, 5.0), obstacles=[{"centre": (1.0, 1.0), "radius": 0.5}])
