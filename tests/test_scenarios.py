import math

import numpy as np
import pytest

from drone_rad_env.radiation import chord_length
from drone_rad_env.scenarios import PRESETS, Arena, Obstacle, Scenario, ScenarioBatch, ScenarioGenerator, make_preset


def test_paper_presets():
    open_field, obstacle = make_preset("paper_open"), make_preset("paper_obstacle")
    assert open_field.start_position == (0.0, 0.0) and open_field.source == (5.0, 5.0) and open_field.obstacles == ()
    assert obstacle.obstacles == (Obstacle((1.0, 5.0), 0.5, 0.0),)
    assert set(PRESETS) == {"paper_open", "paper_obstacle"}
    with pytest.raises(ValueError, match="unknown scenario preset 'paper_closed'"):
        make_preset("paper_closed")


def test_generated_scenarios_respect_their_constraints():
    gen = ScenarioGenerator(mu_range=(0.5, 2.0))
    rng = np.random.default_rng(0)
    batch = gen.sample_batch(rng.random((3000, gen.uniforms_per_scenario)))
    counts = np.sum(batch.obstacles[..., 2] > 0, axis=1)
    assert counts.max() == gen.max_obstacles and counts.min() == 0
    assert np.bincount(counts).min() > 200  # every obstacle count occurs
    start, source = batch.start[:, :2], batch.source
    assert np.all(np.hypot(*(source - start).T) >= gen.min_source_distance)
    arena = gen.arena
    for xy in (start, source):
        assert np.all((xy[:, 0] >= arena.x_min) & (xy[:, 0] <= arena.x_max) & (xy[:, 1] > 0) & (xy[:, 1] < arena.ceiling))
    present = batch.obstacles[..., 2] > 0
    for point in (start, source):
        gap = np.hypot(point[:, None, 0] - batch.obstacles[..., 0], point[:, None, 1] - batch.obstacles[..., 1]) - batch.obstacles[..., 2]
        assert np.all(gap[present] >= gen.clearance - 1e-12)
    ob = batch.obstacles
    for i in range(ob.shape[1]):
        for j in range(i + 1, ob.shape[1]):
            both = present[:, i] & present[:, j]
            gap = np.hypot(ob[:, i, 0] - ob[:, j, 0], ob[:, i, 1] - ob[:, j, 1]) - ob[:, i, 2] - ob[:, j, 2]
            assert np.all(gap[both] >= gen.min_gap - 1e-12)
    reach = ob[..., 2] + gen.clearance
    assert np.all(((ob[..., 0] - reach >= arena.x_min) & (ob[..., 0] + reach <= arena.x_max) & (ob[..., 1] >= reach)
                   & (ob[..., 1] + reach <= arena.ceiling))[present])
    mu = ob[..., 3][present]
    assert mu.min() >= 0.5 and mu.max() <= 2.0
    assert np.all(batch.strength >= 5e3) and np.all(batch.strength <= 5e4)
    # obstacles are often in the way of the straight path
    blocked = np.any(chord_length(start, source, batch.obstacles) > 0, axis=1)
    assert blocked[counts > 0].mean() > 0.4
    # and every scenario validates as a Scenario
    for i in range(0, 3000, 97):
        assert isinstance(batch.scenario(i), Scenario)


def test_generation_is_seeded():
    gen = ScenarioGenerator()
    a = gen.sample(np.random.default_rng(42))
    b = gen.sample(np.random.default_rng(42))
    c = gen.sample(np.random.default_rng(43))
    assert a == b and a != c


def test_batch_round_trip():
    scenarios = [make_preset("paper_obstacle"), ScenarioGenerator().sample(np.random.default_rng(1))]
    batch = ScenarioBatch.from_scenarios(scenarios, slots=4)
    assert batch.obstacles.shape == (2, 4, 4)
    for i, sc in enumerate(scenarios):
        assert batch.scenario(i) == sc


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Obstacle((1.0, 2.0), -0.5), "Obstacle.radius"),
        (lambda: Obstacle((1.0, 2.0), 0.5, mu=-1.0), "Obstacle.mu"),
        (lambda: Obstacle((math.nan, 2.0), 0.5), "Obstacle.center"),
        (lambda: Scenario(source=(1.0, 5.0), obstacles=(Obstacle((1.0, 5.0), 0.5),)), "source .* inside obstacle 0"),
        (lambda: Scenario(source=(5.0, 5.0), start=(1.0, 5.2), obstacles=((1.0, 5.0, 0.5),)), "start .* inside obstacle 0"),
        (lambda: Scenario(source=(50.0, 5.0)), "outside the arena"),
        (lambda: Scenario(source=(5.0, 5.0), strength=0.0), "strength"),
        (lambda: Scenario(source=(5.0, 5.0), background=-1.0), "background"),
        (lambda: Scenario(source=(5.0, 5.0), start=(0.0, 1.0, 2.0)), "start"),
        (lambda: Arena(x_min=3.0, x_max=1.0), "x_max"),
        (lambda: ScenarioGenerator(radius_range=(-1.0, 1.0)), "radius_range"),
        (lambda: ScenarioGenerator(max_obstacles=-1), "max_obstacles"),
    ],
)
def test_bad_scenarios_are_rejected_by_name(make, match):
    with pytest.raises(ValueError, match=match):
        make()
