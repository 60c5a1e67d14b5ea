import warnings

import numpy as np
import pytest

from drone_rad_env.estimation import estimate_source, estimate_sources
from drone_rad_env.radiation import dose_rate

BOUNDS = [-5.0, 10.0, 0.0, 10.0]


def spread_points(rng, n):
    return rng.uniform([-4.0, 0.5], [9.0, 9.5], size=(n, 2))


@pytest.mark.parametrize("seed", range(5))
def test_recovers_a_known_source_from_noiseless_readings(seed):
    rng = np.random.default_rng(seed)
    source, strength = rng.uniform([0, 1], [8, 9]), rng.uniform(1e3, 1e5)
    points = spread_points(rng, 8)
    est = estimate_source(points, dose_rate(points, source, strength), bounds=BOUNDS)
    np.testing.assert_allclose(est.position, source, atol=1e-4)
    assert est.strength == pytest.approx(strength, rel=1e-4)
    assert est.converged and est.reliable


def test_recovers_the_source_through_attenuating_obstacles_eq10():
    rng = np.random.default_rng(7)
    source, strength = np.array([6.0, 5.0]), 2e4
    obstacles = np.array([[3.0, 4.0, 1.0, 1.5], [5.0, 7.5, 0.8, 2.0]])
    points = spread_points(rng, 12)
    readings = dose_rate(points, source, strength, obstacles, 30.0)
    est = estimate_source(points, readings, background=30.0, obstacles=obstacles, bounds=BOUNDS)
    np.testing.assert_allclose(est.position, source, atol=1e-3)
    assert est.strength == pytest.approx(strength, rel=1e-3)
    # ignoring the attenuation (eq. 1) is measurably worse on the same readings
    naive = estimate_source(points, readings, background=30.0, bounds=BOUNDS)
    assert np.linalg.norm(naive.position - source) > 10 * np.linalg.norm(est.position - source)


def test_poisson_readings_give_a_stated_accuracy():
    """30 Poisson readings over the arena: median error under 0.1 m, 90% within 0.5 m."""
    rng = np.random.default_rng(11)
    n_problems, n_readings = 400, 30
    sources = rng.uniform([0, 1], [9, 9], size=(n_problems, 2))
    strength = np.exp(rng.uniform(np.log(5e3), np.log(5e4), n_problems))
    background = rng.uniform(20, 80, n_problems)
    points = rng.uniform([-5, 0], [10, 10], size=(n_problems, n_readings, 2))
    readings = rng.poisson(dose_rate(points, sources[:, None], strength[:, None], None, background[:, None])).astype(float)
    est = estimate_sources(points, readings, background=background, bounds=BOUNDS)
    error = np.linalg.norm(est.position - sources, axis=1)
    assert np.median(error) < 0.1
    assert np.mean(error < 0.5) > 0.9
    # the reliable flag means something: reliable estimates are rarely far off
    assert np.mean(error[est.reliable] > 1.0) < 0.01
    # and the uncertainty is calibrated to a factor of two
    assert 0.5 < np.mean(error < est.position_std) / 0.63 < 1.6


def test_batched_results_do_not_depend_on_the_batch():
    rng = np.random.default_rng(5)
    points = rng.uniform(0, 8, size=(6, 10, 2))
    readings = rng.poisson(dose_rate(points, np.array([4.0, 5.0]), 1e4, None, 50.0)).astype(float)
    batch = estimate_sources(points, readings, background=50.0, bounds=BOUNDS)
    for i in range(6):
        single = estimate_source(points[i], readings[i], background=50.0, bounds=BOUNDS)
        np.testing.assert_array_equal(single.position, batch.position[i])
        assert single.position_std == batch.position_std[i]
    sub = estimate_sources(points[[4, 1]], readings[[4, 1]], background=50.0, bounds=BOUNDS)
    np.testing.assert_array_equal(sub.position, batch.position[[4, 1]])


def test_padding_with_invalid_readings_changes_nothing():
    rng = np.random.default_rng(6)
    points = spread_points(rng, 7)
    readings = dose_rate(points, np.array([2.0, 3.0]), 5e3, None, 10.0)
    padded_points = np.concatenate([points, np.full((5, 2), 99.0)])
    padded = np.concatenate([readings, np.full(5, 1e9)])
    valid = np.arange(12) < 7
    a = estimate_sources(points[None], readings[None], background=10.0, bounds=BOUNDS)
    b = estimate_sources(padded_points[None], padded[None], valid[None], background=10.0, bounds=BOUNDS)
    np.testing.assert_allclose(a.position, b.position, atol=1e-9)


def assert_finite_unreliable(est):
    assert np.all(np.isfinite(est.position)) and np.isfinite(est.strength) and np.isfinite(est.position_std)
    assert not est.reliable


@pytest.mark.parametrize(
    "case",
    ["no readings", "one reading", "two readings", "all zero", "background only", "collinear", "nan reading", "identical points"],
)
def test_degenerate_input_gives_a_finite_unreliable_estimate(case):
    rng = np.random.default_rng(8)
    source = np.array([3.0, 2.0])
    points = spread_points(rng, 6)
    readings = dose_rate(points, source, 1e4, None, 50.0)
    background = 50.0
    if case == "no readings":
        points, readings = np.zeros((0, 2)), np.zeros(0)
    elif case in ("one reading", "two readings"):
        n = 1 if case == "one reading" else 2
        points, readings = points[:n], readings[:n]
    elif case == "all zero":
        readings, background = np.zeros(6), 0.0
    elif case == "background only":
        readings = rng.poisson(50.0, size=6).astype(float)
    elif case == "collinear":
        points = np.stack([np.zeros(6), np.linspace(0.5, 3.0, 6)], axis=1)
        readings = dose_rate(points, source, 1e4, None, 50.0)
    elif case == "nan reading":
        readings[2] = np.nan
        readings[:] = np.nan
    elif case == "identical points":
        points = np.tile([[1.0, 1.0]], (6, 1))
        readings = dose_rate(points, source, 1e4, None, 50.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        est = estimate_source(points, readings, background=background, bounds=BOUNDS)
    assert_finite_unreliable(est)


def test_collinear_points_find_one_of_the_mirror_images():
    points = np.stack([np.zeros(6), np.linspace(0.5, 3.0, 6)], axis=1)
    source = np.array([3.0, 2.0])
    est = estimate_source(points, dose_rate(points, source, 1e4), bounds=BOUNDS)
    assert min(np.linalg.norm(est.position - source), np.linalg.norm(est.position - [-3.0, 2.0])) < 1e-3
    assert not est.reliable


def test_warm_start_from_the_wrong_mirror_image_recovers():
    rng = np.random.default_rng(9)
    points = np.concatenate([np.stack([np.zeros(5), np.linspace(0.5, 3.0, 5)], axis=1), rng.uniform(0, 2, size=(3, 2))])
    source = np.array([3.0, 2.0])
    est = estimate_source(points, dose_rate(points, source, 1e4), initial=[-3.0, 2.0], bounds=BOUNDS)
    np.testing.assert_allclose(est.position, source, atol=1e-4)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="shape"):
        estimate_sources(np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="bounds"):
        estimate_source(np.zeros((3, 2)), np.zeros(3), bounds=[1, 0, 0, 1])


def test_collinear_points_are_unambiguous_when_the_mirror_lies_below_the_ground():
    """Readings along a horizontal flight at 2 m: the mirror of a source at 6 m is at -2 m, outside the bounds."""
    points = np.stack([np.linspace(-3.0, 3.0, 8), np.full(8, 2.0)], axis=1)
    source = np.array([1.0, 6.0])
    est = estimate_source(points, dose_rate(points, source, 2e4), bounds=BOUNDS)
    np.testing.assert_allclose(est.position, source, atol=1e-3)
    assert est.reliable
    # the same flight at 5 m leaves the mirror (1, 4) inside the arena: ambiguous
    high = points + [0.0, 3.0]
    mirror_est = estimate_source(high, dose_rate(high, [1.0, 8.0], 2e4), bounds=BOUNDS)
    assert not mirror_est.reliable


def test_two_minima_that_fit_equally_well_are_not_reliable():
    """Points on the line y = 5 see a source at (2, 7) and its mirror (2, 3) identically. With
    the collinearity rule switched off (min_spread=0), the refined rival minimum alone must flag it."""
    points = np.stack([np.linspace(-2.0, 6.0, 6), np.full(6, 5.0)], axis=1)
    readings = dose_rate(points, [2.0, 7.0], 1e4)
    est = estimate_source(points, readings, bounds=BOUNDS, min_spread=0.0)
    assert min(np.hypot(*(est.position - [2.0, 7.0])), np.hypot(*(est.position - [2.0, 3.0]))) < 1e-3
    assert not est.reliable
    # one reading off the line tells the two apart: reliable, and the right one
    points = np.concatenate([points, [[2.0, 6.0]]])
    est = estimate_source(points, dose_rate(points, [2.0, 7.0], 1e4), bounds=BOUNDS, min_spread=0.0)
    np.testing.assert_allclose(est.position, [2.0, 7.0], atol=1e-3)
    assert est.reliable


def test_a_warm_start_in_the_wrong_basin_does_not_hide_the_better_fit():
    """Started from a previous estimate far off, a fit from that start alone ends 6 m from the
    source in a minimum that looks reliable; the closed-form start, refined too, wins."""
    points = np.array([[-0.87, 2.12], [-0.62, 1.6], [-0.78, 0.81], [0.05, 0.2], [0.37, 0.2], [0.67, 0.2],
                       [1.4, 0.2], [1.51, 0.2]])
    source = np.array([7.653, 1.387])
    readings = dose_rate(points, source, 9819.4, None, 50.0)
    est = estimate_source(points, readings, background=50.0, initial=[-0.833, 8.269], bounds=BOUNDS)
    np.testing.assert_allclose(est.position, source, atol=1e-4)


def test_an_estimate_inside_an_attenuating_obstacle_is_not_reliable():
    """Readings well spread beside a shield that a strong source inside it explains exactly: the
    fit finds that source, precise and unambiguous, and still does not call it reliable."""
    obstacles = np.array([[2.0, 3.0, 0.9, 1.7]])
    points = np.array([[x, y] for x in (3.5, 4.2, 5.0) for y in (2.2, 3.0, 3.8)])
    readings = dose_rate(points, [2.0, 3.0], 3e3, obstacles, 40.0)
    est = estimate_source(points, readings, background=40.0, obstacles=obstacles, bounds=BOUNDS)
    np.testing.assert_allclose(est.position, [2.0, 3.0], atol=1e-3)
    assert est.converged and est.position_std < 0.5
    assert not est.reliable
