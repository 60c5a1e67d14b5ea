"""Scenarios: the presets, the generator's constraints and counts, seeding, the batch form, bad input."""

import math

import numpy as np
import pytest
from scipy import stats

from drone_rad_env import belief
from drone_rad_env.radiation import chord_length
from drone_rad_env.scenarios import (
    MAX_UNIFORMS_PER_SCENE,
    PRESETS,
    Arena,
    Obstacle,
    Scenario,
    ScenarioBatch,
    ScenarioGenerator,
    FALLBACK_CHANCE,
    make_preset,
    sample_scene,
    source_support,
)


def draw(generator, n, seed=0):
    return generator.sample_batch(np.random.default_rng(seed).random((n, MAX_UNIFORMS_PER_SCENE)))


def draw_counts(generator, n, seed=0, chunk=1000):
    """The obstacle counts of ``n`` scenes, drawn ``chunk`` at a time (a scene's uniforms are 32 kB)."""
    rng = np.random.default_rng(seed)
    return np.concatenate([obstacle_counts(generator.sample_batch(rng.random((min(chunk, n - i), MAX_UNIFORMS_PER_SCENE))))
                           for i in range(0, n, chunk)])


def obstacle_counts(batch):
    return np.sum(batch.obstacles[..., 2] > 0, axis=1)


# -- presets ------------------------------------------------------------------------------------------


def test_paper_presets():
    open_field, obstacle = make_preset("paper_open"), make_preset("paper_obstacle")
    assert open_field.start == (0.0,) * 6 and open_field.source == (5.0, 5.0) and open_field.obstacles == ()
    assert open_field.strength == 1.0e4 and open_field.background == 0.0 and open_field.arena == Arena()
    assert obstacle.obstacles == (Obstacle((1.0, 5.0), 0.5, 0.0),)
    assert obstacle.source == open_field.source and obstacle.start == open_field.start
    assert set(PRESETS) == {"paper_open", "paper_obstacle"}
    assert open_field.name == "paper_open" and obstacle.name == "paper_obstacle"
    with pytest.raises(ValueError, match="unknown scenario preset 'paper_closed'"):
        make_preset("paper_closed")


def test_scenario_helpers():
    sc = make_preset("paper_obstacle")
    assert sc.start_position == (0.0, 0.0) and not sc.attenuating
    shielded = sc.with_attenuation(1.5)
    assert shielded.attenuating and shielded.obstacles[0].mu == 1.5 and shielded.obstacles[0].center == (1.0, 5.0)
    np.testing.assert_array_equal(sc.obstacle_array(3), [[1.0, 5.0, 0.5, 0.0], [0, 0, 0, 0], [0, 0, 0, 0]])
    with pytest.raises(ValueError, match="slots"):
        sc.obstacle_array(0)
    assert sc.obstacles[0].clearance((1.0, 6.0)) == pytest.approx(0.5)
    assert sc.obstacles[0].clearance((1.0, 5.0)) == pytest.approx(-0.5)
    assert Arena().contains((0.0, 5.0)) and not Arena().contains((0.0, 11.0)) and not Arena().contains((-4.5, 5.0), margin=1.0)
    # a tuple obstacle and a 2-number start become an Obstacle and a state at rest
    sc = Scenario(source=(5.0, 5.0), start=(1.0, 2.0), obstacles=((3.0, 3.0, 0.5),))
    assert sc.obstacles == (Obstacle((3.0, 3.0), 0.5, 0.0),) and sc.start == (1.0, 2.0, 0.0, 0.0, 0.0, 0.0)


# -- the generator -----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def attenuating_batch():
    generator = ScenarioGenerator(mu_range=(0.5, 2.0))
    return generator, draw(generator, 4000)


def test_generated_starts_and_sources_respect_their_constraints(attenuating_batch):
    gen, batch = attenuating_batch
    arena = gen.arena
    start, source = batch.start, batch.source
    # the drone at rest, 1-3 m up, at least 1 m from the walls
    assert np.all(start[:, 2:] == 0.0)
    assert np.all((start[:, 1] >= gen.start_height_range[0]) & (start[:, 1] <= gen.start_height_range[1]))
    assert np.all((start[:, 0] >= arena.x_min + 1.0) & (start[:, 0] <= arena.x_max - 1.0))
    # the source at least min_source_distance away, 1 m inside the arena
    assert np.all(np.hypot(*(source - start[:, :2]).T) >= gen.min_source_distance)
    assert np.all((source[:, 0] >= arena.x_min + 1.0) & (source[:, 0] <= arena.x_max - 1.0))
    assert np.all((source[:, 1] >= 1.0) & (source[:, 1] <= arena.ceiling - 1.0))
    # strength log-uniform and background uniform over their ranges
    low, high = gen.strength_range
    assert np.all((batch.strength >= low) & (batch.strength <= high))
    assert stats.kstest((np.log(batch.strength) - math.log(low)) / math.log(high / low), "uniform").pvalue > 1e-3
    low, high = gen.background_range
    assert stats.kstest((batch.background - low) / (high - low), "uniform").pvalue > 1e-3
    np.testing.assert_array_equal(batch.arena, np.tile([arena.x_min, arena.x_max, arena.ceiling], (len(batch), 1)))


def test_every_drawn_source_lies_where_the_belief_s_prior_puts_sources(attenuating_batch):
    """The belief's prior of a drawn scene (:func:`source_support` into ``belief.outside_prior``)
    allows every source the generator draws, and the sources fill the region it allows: their
    distances from the start are those of points uniform over it."""
    gen, batch = attenuating_batch
    g = gen.parameters()
    params = belief.params_rows(batch.arena[0], gen.strength_range, 30.0, 1.0, True, belief.BeliefSettings())[0]
    rng = np.random.default_rng(1)
    drawn, uniform = [], []
    for i in range(len(batch)):
        margin, radius, clearance = source_support(g, *batch.start[i, :2])
        assert (margin, radius, clearance) == (1.0, gen.min_source_distance, gen.clearance)  # (the default arena: always)
        params[belief.PRIOR_MARGIN:] = [margin, *batch.start[i, :2], radius, clearance]
        assert not belief.outside_prior(*batch.source[i], params, batch.obstacles[i])
        drawn.append(np.hypot(*(batch.source[i] - batch.start[i, :2])))
        while True:  # a point uniform over the region (apart from the obstacles, which depend on the source)
            p = rng.uniform([gen.arena.x_min, 0.0], [gen.arena.x_max, gen.arena.ceiling])
            if not belief.outside_prior(*p, params, np.zeros((0, 4))):
                uniform.append(np.hypot(*(p - batch.start[i, :2])))
                break
    assert stats.ks_2samp(drawn, uniform).pvalue > 1e-3


@pytest.mark.parametrize("distance", [2.0, 4.0, 6.0, 8.0])
def test_the_start_s_disc_is_excluded_only_where_the_fallback_is_rarer_than_its_bound(distance):
    """The source falls back inside the start's disc when all 16 proposals do: ``p^16``, ``p`` the
    share of the source's box the disc covers (here by Monte Carlo). The prior excludes the disc
    when that is below FALLBACK_CHANCE, and not otherwise (a wide disc in a small arena)."""
    gen = ScenarioGenerator(min_source_distance=distance)
    g = gen.parameters()
    rng = np.random.default_rng(2)
    box = rng.uniform([gen.arena.x_min + 1, 1.0], [gen.arena.x_max - 1, gen.arena.ceiling - 1], (200_000, 2))
    decided = 0
    for start in [(-4.0, 1.0), (0.0, 2.0), (2.5, 3.0), (9.0, 3.0), (5.0, 1.5)]:
        share = np.mean(np.hypot(box[:, 0] - start[0], box[:, 1] - start[1]) < distance)
        margin, radius, clearance = source_support(g, *start)
        assert (margin, clearance) == (1.0, gen.clearance)
        if share ** 16 < 0.5 * FALLBACK_CHANCE:
            assert radius == distance, (start, share)
            decided += 1
        elif share ** 16 > 2.0 * FALLBACK_CHANCE:
            assert radius == 0.0, (start, share)
            decided += 1
    assert decided >= 4


def test_generated_obstacles_keep_their_clearances_and_gaps(attenuating_batch):
    gen, batch = attenuating_batch
    arena, ob = gen.arena, batch.obstacles
    present = ob[..., 2] > 0
    assert present.any(axis=1).mean() > 0.7
    for point in (batch.start[:, :2], batch.source):
        gap = np.hypot(point[:, None, 0] - ob[..., 0], point[:, None, 1] - ob[..., 1]) - ob[..., 2]
        assert np.all(gap[present] >= gen.clearance - 1e-12)
    for i in range(ob.shape[1]):
        for j in range(i + 1, ob.shape[1]):
            both = present[:, i] & present[:, j]
            gap = np.hypot(ob[:, i, 0] - ob[:, j, 0], ob[:, i, 1] - ob[:, j, 1]) - ob[:, i, 2] - ob[:, j, 2]
            assert np.all(gap[both] >= gen.min_gap - 1e-12)
    reach = ob[..., 2] + gen.clearance
    inside = (ob[..., 0] - reach >= arena.x_min) & (ob[..., 0] + reach <= arena.x_max) & (ob[..., 1] >= reach) & (ob[..., 1] + reach <= arena.ceiling)
    assert np.all(inside[present])
    radius, mu = ob[..., 2][present], ob[..., 3][present]
    assert radius.min() >= gen.radius_range[0] and radius.max() <= gen.radius_range[1]
    assert mu.min() >= 0.5 and mu.max() <= 2.0
    assert np.all(ob[~present] == 0.0)  # empty slots are zero rows
    # obstacles come first: no empty slot before a full one
    assert np.all(np.diff(present.astype(int), axis=1) <= 0)
    # obstacles are often in the way of the straight path
    blocked = np.any(chord_length(batch.start[:, :2], batch.source, ob) > 0, axis=1)
    assert blocked[present.any(axis=1)].mean() > 0.4


def assert_uniform_counts(counts, low, high):
    """Every count in ``low..high``, and their frequencies a uniform draw (chi-square, p > 1e-3)."""
    assert counts.min() >= low and counts.max() <= high
    frequencies = np.bincount(counts - low, minlength=high - low + 1)
    assert stats.chisquare(frequencies).pvalue > 1e-3, frequencies


def test_the_obstacle_count_is_uniform_and_reached_in_every_scene():
    # 20000 scenes at the default 0-4: about 4000 of each count (not 15 % of fours, as v0 drew)
    assert_uniform_counts(draw_counts(ScenarioGenerator(max_obstacles=4), 20000, seed=1), 0, 4)


def test_the_cluttered_tier_reaches_five_to_eight_obstacles():
    # if a scene could not place its count, it would hold fewer than five
    assert_uniform_counts(draw_counts(ScenarioGenerator(min_obstacles=5, max_obstacles=8, min_gap=1.2), 20000, seed=2), 5, 8)
    assert np.all(draw_counts(ScenarioGenerator(min_obstacles=8, max_obstacles=8, min_gap=1.2), 4000, seed=3) == 8)


def test_a_fixed_count_and_no_obstacles():
    assert np.all(obstacle_counts(draw(ScenarioGenerator(min_obstacles=2, max_obstacles=2), 500)) == 2)
    batch = draw(ScenarioGenerator(max_obstacles=0), 200)
    assert batch.obstacles.shape == (200, 0, 4)


def test_a_scene_never_reads_past_its_uniforms():
    # the hardest placements (8 obstacles, the default gap) redraw scenes the most; the cursor
    # must stay within MAX_UNIFORMS_PER_SCENE, the number the env's streams reserve per scene
    generator = ScenarioGenerator(min_obstacles=8, max_obstacles=8)
    pool = np.random.default_rng(4).random((2000, MAX_UNIFORMS_PER_SCENE))
    used = []
    for row in pool:
        cursor = np.zeros(1, dtype=np.int64)
        sample_scene(row, cursor, generator.parameters(), np.zeros(6), np.zeros(4), np.zeros((8, 4)))
        used.append(cursor[0])
    assert max(used) <= MAX_UNIFORMS_PER_SCENE
    assert max(used) > min(used)  # some scenes were redrawn


def test_generation_is_seeded():
    gen = ScenarioGenerator()
    a = gen.sample(np.random.default_rng(42))
    b = gen.sample(np.random.default_rng(42))
    c = gen.sample(np.random.default_rng(43))
    assert a == b and a != c
    assert a.name == "random" and gen.sample(np.random.default_rng(42), name="mine").name == "mine"


def test_a_batch_equals_its_scenes_drawn_one_by_one():
    gen = ScenarioGenerator(max_obstacles=6, mu_range=(0.0, 3.0))
    uniforms = np.random.default_rng(5).random((50, MAX_UNIFORMS_PER_SCENE))
    batch = gen.sample_batch(uniforms, slots=8)
    assert batch.obstacles.shape == (50, 8, 4)
    for i in range(50):
        single = gen.sample_batch(uniforms[i : i + 1], slots=8)
        for name in ("start", "source", "strength", "background", "obstacles", "arena"):
            np.testing.assert_array_equal(getattr(batch, name)[i], getattr(single, name)[0])
    # sample() is the batch of one of the generator's first uniforms
    rng = np.random.default_rng(6)
    assert gen.sample(np.random.default_rng(6)) == gen.sample_batch(rng.random((1, MAX_UNIFORMS_PER_SCENE))).scenario(0)


def test_a_custom_arena_bounds_every_scene():
    gen = ScenarioGenerator(arena=Arena(0.0, 6.0, 5.0), max_obstacles=2, start_height_range=(1.0, 2.0), min_source_distance=2.0)
    batch = draw(gen, 500)
    assert np.all((batch.source[:, 0] >= 1.0) & (batch.source[:, 0] <= 5.0) & (batch.source[:, 1] <= 4.0))
    for i in range(0, 500, 25):
        assert batch.scenario(i).arena == Arena(0.0, 6.0, 5.0)


# -- the batch form -----------------------------------------------------------------------------------------


def test_scenario_batch_round_trip():
    scenarios = [make_preset("paper_obstacle"), make_preset("paper_open"), ScenarioGenerator(mu_range=(1.0, 2.0)).sample(np.random.default_rng(1)),
                 Scenario(source=(2.0, 3.0), strength=5.0, start=(0.0, 1.0, 0.1, 0.2, -0.3, 0.4), background=7.0,
                          arena=Arena(-1.0, 4.0, 6.0), obstacles=(Obstacle((1.0, 4.0), 0.3, 2.0),), name="mine")]
    batch = ScenarioBatch.from_scenarios(scenarios, slots=4)
    assert len(batch) == 4 and batch.obstacles.shape == (4, 4, 4) and batch.names[3] == "mine"
    for i, sc in enumerate(scenarios):
        assert batch.scenario(i) == sc
    empty = ScenarioBatch.from_scenarios([], slots=3)
    assert len(empty) == 0 and empty.obstacles.shape == (0, 3, 4)


def test_generated_scenes_validate_as_scenarios(attenuating_batch):
    _, batch = attenuating_batch
    for i in range(0, len(batch), 37):
        sc = batch.scenario(i)
        assert isinstance(sc, Scenario)
        again = ScenarioBatch.from_scenarios([sc], slots=batch.obstacles.shape[1])
        np.testing.assert_array_equal(again.obstacles[0], batch.obstacles[i])
        np.testing.assert_array_equal(again.source[0], batch.source[i])


# -- bad input ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Obstacle((1.0, 2.0), -0.5), "Obstacle.radius"),
        (lambda: Obstacle((1.0, 2.0), 0.0), "Obstacle.radius"),
        (lambda: Obstacle((1.0, 2.0), 0.5, mu=-1.0), "Obstacle.mu"),
        (lambda: Obstacle((1.0, 2.0), 0.5, mu=math.inf), "Obstacle.mu"),
        (lambda: Obstacle((math.nan, 2.0), 0.5), "Obstacle.center"),
        (lambda: Obstacle((1.0, 2.0, 3.0), 0.5), "Obstacle.center"),
        (lambda: Obstacle("ab", 0.5), "Obstacle.center"),
        (lambda: Obstacle("12", 0.5), "Obstacle.center"),  # not the characters (1, 2)
        (lambda: Obstacle((1.0, 2.0), "big"), "Obstacle.radius"),
        (lambda: Scenario(source=(1.0, 5.0), obstacles=(Obstacle((1.0, 5.0), 0.5),)), "source .* inside obstacle 0"),
        (lambda: Scenario(source=(5.0, 5.0), start=(1.0, 5.2), obstacles=((1.0, 5.0, 0.5),)), "start .* inside obstacle 0"),
        (lambda: Scenario(source=(5.0, 5.0), obstacles=((1.0, 5.0),)), r"Scenario.obstacles\[0\]"),
        (lambda: Scenario(source=(5.0, 5.0), obstacles=((1.0, 5.0, -0.5),)), "Obstacle.radius"),
        (lambda: Scenario(source=(50.0, 5.0)), "source .* outside the arena"),
        (lambda: Scenario(source=(5.0, 5.0), start=(0.0, -1.0)), "start .* outside the arena"),
        (lambda: Scenario(source=(math.inf, 5.0)), "Scenario.source"),
        (lambda: Scenario(source=(5.0, 5.0), strength=0.0), "Scenario.strength"),
        (lambda: Scenario(source=(5.0, 5.0), strength=math.nan), "Scenario.strength"),
        (lambda: Scenario(source=(5.0, 5.0), background=-1.0), "Scenario.background"),
        (lambda: Scenario(source=(5.0, 5.0), start=(0.0, 1.0, 2.0)), "Scenario.start"),
        (lambda: Scenario(source=(5.0, 5.0), start=(0.0, 1.0, 0.0, math.nan, 0.0, 0.0)), "Scenario.start"),
        (lambda: Scenario(source=(5.0, 5.0), arena=(0.0, 1.0, 1.0)), "Scenario.arena"),
        (lambda: Arena(x_min=3.0, x_max=1.0), "Arena.x_max"),
        (lambda: Arena(ceiling=0.0), "Arena.ceiling"),
        (lambda: Arena(x_min=math.nan), "Arena.x_min"),
        (lambda: ScenarioGenerator(arena=(0, 1, 2)), "ScenarioGenerator.arena"),
        (lambda: ScenarioGenerator(radius_range=(-1.0, 1.0)), "ScenarioGenerator.radius_range"),
        (lambda: ScenarioGenerator(radius_range=(0.0, 1.0)), "ScenarioGenerator.radius_range"),
        (lambda: ScenarioGenerator(mu_range=(2.0, 1.0)), "ScenarioGenerator.mu_range"),
        (lambda: ScenarioGenerator(strength_range=(0.0, 1.0)), "ScenarioGenerator.strength_range"),
        (lambda: ScenarioGenerator(background_range=(math.nan, 1.0)), "ScenarioGenerator.background_range"),
        (lambda: ScenarioGenerator(start_height_range=(1.0, 12.0)), "ScenarioGenerator.start_height_range"),
        (lambda: ScenarioGenerator(start_height_range=(0.0, 2.0)), "ScenarioGenerator.start_height_range"),
        (lambda: ScenarioGenerator(max_obstacles=-1), "ScenarioGenerator.max_obstacles"),
        (lambda: ScenarioGenerator(max_obstacles=2.5), "ScenarioGenerator.max_obstacles"),
        (lambda: ScenarioGenerator(max_obstacles=10**10), "ScenarioGenerator.max_obstacles must be at most 64"),
        (lambda: ScenarioGenerator(min_obstacles=True), "ScenarioGenerator.min_obstacles"),
        (lambda: ScenarioGenerator(min_obstacles=3, max_obstacles=2), "ScenarioGenerator.min_obstacles"),
        (lambda: ScenarioGenerator(min_source_distance=-1.0), "ScenarioGenerator.min_source_distance"),
        (lambda: ScenarioGenerator(clearance=math.inf), "ScenarioGenerator.clearance"),
        (lambda: ScenarioGenerator(min_gap="wide"), "ScenarioGenerator.min_gap"),
        (lambda: ScenarioGenerator(arena=Arena(0.0, 1.5, 10.0)), "too small"),
        (lambda: ScenarioGenerator().sample_batch(np.zeros((2, 10))), "uniforms"),
        (lambda: ScenarioGenerator().sample_batch(np.zeros((2, MAX_UNIFORMS_PER_SCENE)), slots=3), "slots"),
    ],
)
def test_bad_scenarios_and_generators_are_refused_by_name(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize("fields, match", [
    ({"start": "ab"}, "Scenario.start must be 2 or 6 finite numbers"),  # not "could not convert string to float"
    ({"start": None}, "Scenario.start"),
    ({"start": (True, False)}, "Scenario.start"),
    ({"start": (True, 1.0)}, "Scenario.start"),  # a boolean among floats, which numpy would cast
    ({"source": (True, True)}, "Scenario.source"),
    ({"obstacles": [(True, 2.0, 0.5)]}, r"Scenario.obstacles\[0\] .*Obstacle.center"),
    ({"start": [[0.0], [1.0, 2.0]]}, "Scenario.start"),
    ({"obstacles": 5}, "Scenario.obstacles must be a sequence"),  # not "'int' object is not iterable"
    ({"obstacles": "abc"}, "Scenario.obstacles must be a sequence"),
    ({"obstacles": ["abc"]}, r"Scenario.obstacles\[0\] must be an Obstacle"),
    ({"obstacles": [5]}, r"Scenario.obstacles\[0\] must be an Obstacle"),
    ({"obstacles": [(1.0, 2.0, "big")]}, r"Scenario.obstacles\[0\] .*Obstacle.radius"),
    ({"obstacles": [(1.0, 2.0, 0.5), (3.0, math.nan, 0.5)]}, r"Scenario.obstacles\[1\] .*Obstacle.center"),
    ({"source": "ab"}, "Scenario.source"),
    ({"strength": "strong"}, "Scenario.strength"),
    ({"background": [1.0]}, "Scenario.background"),
    ({"name": 3}, "Scenario.name must be a string"),
])
def test_every_bad_scenario_field_is_named(fields, match):
    with pytest.raises(ValueError, match=match):
        Scenario(**{"source": (5.0, 5.0), **fields})


def test_scenario_fields_of_other_valid_kinds_are_accepted():
    sc = Scenario(source=np.array([5.0, 5.0]), start=np.array([0.0, 1.0]), obstacles=np.array([[1.0, 5.0, 0.5, 0.2]]),
                  name=np.str_("arrays"))
    assert sc.start == (0.0, 1.0, 0.0, 0.0, 0.0, 0.0) and sc.obstacles == (Obstacle((1.0, 5.0), 0.5, 0.2),)
    assert Scenario(source=(5.0, 5.0), obstacles=((1.0, 5.0, 0.5) for _ in range(1))).obstacles == (Obstacle((1.0, 5.0), 0.5),)
