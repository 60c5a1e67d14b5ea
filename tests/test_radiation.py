"""The radiation physics held to closed forms: inverse-square law, chords, attenuation, counting noise."""

import math

import numpy as np
import pytest
from scipy import stats

from drone_rad_env.radiation import (
    EXACT_POISSON_LIMIT,
    MIN_DISTANCE,
    chord,
    chord_length,
    chord_with_gradient,
    dose_rate,
    expected_rate,
    inside_attenuating_obstacle,
    poisson_count,
    sample_reading,
    sample_readings,
    transmission,
)


def circle(x, y, r, mu=0.0):
    return np.array([[x, y, r, mu]])


# -- the inverse-square law -------------------------------------------------------------------------


def test_inverse_square_law():
    source = np.array([0.0, 0.0])
    detectors = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 4.0], [3.0, 4.0], [-0.6, 0.8]])
    np.testing.assert_allclose(dose_rate(detectors, source, 100.0), 100.0 / np.array([1.0, 4.0, 16.0, 25.0, 1.0]), rtol=1e-15)
    # doubling the distance quarters the reading, anywhere
    rng = np.random.default_rng(0)
    p, s = rng.uniform(-5, 5, (50, 2)), rng.uniform(-5, 5, (50, 2))
    np.testing.assert_allclose(dose_rate(s + 2 * (p - s), s, 7.0), dose_rate(p, s, 7.0) / 4, rtol=1e-12)


def test_background_adds_and_the_standoff_clamps():
    assert dose_rate(np.array([0.0, 0.0]), np.array([0.0, 0.0]), 50.0, background=3.0) == pytest.approx(50.0 / MIN_DISTANCE**2 + 3.0)
    assert dose_rate(np.array([0.05, 0.0]), np.array([0.0, 0.0]), 50.0, min_distance=0.5) == pytest.approx(50.0 / 0.25)
    # just outside the stand-off the law holds again
    assert dose_rate(np.array([0.6, 0.0]), np.array([0.0, 0.0]), 50.0, min_distance=0.5) == pytest.approx(50.0 / 0.36)


def test_kernel_and_batched_function_agree():
    rng = np.random.default_rng(1)
    obstacles = np.array([[2.0, 0.3, 1.0, 0.7], [5.0, -0.5, 0.8, 0.0], [3.0, 3.0, 0.5, 2.0]])
    for _ in range(20):
        p, s = rng.uniform(-2, 8, 2), rng.uniform(-2, 8, 2)
        assert expected_rate(p[0], p[1], s[0], s[1], 300.0, obstacles, 4.0, MIN_DISTANCE) == dose_rate(p, s, 300.0, obstacles, 4.0)


# -- chords (eqs. 7-9) ------------------------------------------------------------------------------


def test_chord_through_the_centre_and_off_centre():
    p, s = np.array([0.0, 0.0]), np.array([10.0, 0.0])
    assert chord_length(p, s, circle(5.0, 0.0, 1.0))[0] == pytest.approx(2.0, abs=1e-14)
    for offset in (0.3, 0.6, 0.99):
        assert chord_length(p, s, circle(5.0, offset, 1.0))[0] == pytest.approx(2.0 * math.sqrt(1.0 - offset**2), rel=1e-12)
    # an oblique segment; the chord does not depend on the direction of travel
    q = np.array([3.0, 4.0])
    assert chord_length(np.zeros(2), 2 * q, circle(*q, 1.0))[0] == pytest.approx(2.0)
    assert chord_length(2 * q, np.zeros(2), circle(*q, 1.0))[0] == pytest.approx(2.0)


def test_tangent_miss_and_beyond_the_ends_give_zero():
    p, s = np.array([0.0, 0.0]), np.array([10.0, 0.0])
    assert chord_length(p, s, circle(5.0, 1.0, 1.0))[0] == 0.0  # tangent
    assert chord_length(p, s, circle(5.0, 3.0, 1.0))[0] == 0.0  # miss
    assert chord_length(p, s, circle(-3.0, 0.0, 1.0))[0] == 0.0  # behind the detector, on the line
    assert chord_length(p, s, circle(13.0, 0.0, 1.0))[0] == 0.0  # beyond the source, on the line
    assert chord_length(p, p, circle(0.0, 0.0, 1.0))[0] == 0.0  # the source at the detector
    assert chord_length(p, s, circle(5.0, 0.0, 0.0))[0] == 0.0  # an empty slot


def test_segment_ending_or_starting_inside_a_circle():
    # the source inside the circle (the belief tries such points): only the part up to the source
    assert chord_length(np.zeros(2), np.array([5.0, 0.0]), circle(5.5, 0.0, 1.0))[0] == pytest.approx(0.5)
    # the detector inside: only the part from the detector on
    assert chord_length(np.array([5.0, 0.0]), np.array([10.0, 0.0]), circle(5.5, 0.0, 1.0))[0] == pytest.approx(1.5)
    # both inside: the whole segment
    assert chord_length(np.array([5.2, 0.0]), np.array([5.9, 0.0]), circle(5.5, 0.0, 1.0))[0] == pytest.approx(0.7)


def test_chord_and_its_gradient_kernel_agree():
    rng = np.random.default_rng(2)
    for _ in range(200):
        p, s, c = rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)
        r = rng.uniform(0.1, 2.0)
        assert chord_with_gradient(*p, *s, *c, r)[0] == chord(*p, *s, *c, r)


def test_attenuation_through_one_and_two_obstacles():
    p, s, k = np.array([0.0, 0.0]), np.array([10.0, 0.0]), 1000.0
    one = np.array([[3.0, 0.0, 1.0, 0.5]])
    two = np.array([[3.0, 0.0, 1.0, 0.5], [7.0, 0.4, 0.5, 2.0]])
    chord_b = 2 * math.sqrt(0.25 - 0.16)
    assert dose_rate(p, s, k, one) == pytest.approx(k / 100.0 * math.exp(-0.5 * 2.0), rel=1e-12)
    assert dose_rate(p, s, k, two, 5.0) == pytest.approx(k / 100.0 * math.exp(-0.5 * 2.0 - 2.0 * chord_b) + 5.0, rel=1e-12)
    assert transmission(p, s, two) == pytest.approx(math.exp(-1.0 - 2.0 * chord_b), rel=1e-12)
    # an obstacle with mu = 0 does not attenuate, nor does one off the line of sight
    assert dose_rate(p, s, k, np.array([[3.0, 0.0, 1.0, 0.0]])) == pytest.approx(k / 100.0)
    assert dose_rate(p, s, k, np.array([[3.0, 2.0, 1.0, 5.0]])) == pytest.approx(k / 100.0)
    assert transmission(p, s, None) == 1.0


def test_batched_obstacles_with_empty_slots():
    detectors = np.array([[0.0, 0.0], [0.0, 1.0]])
    obstacles = np.array([[[5.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]], [[5.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]]])
    d = dose_rate(detectors, np.array([[10.0, 0.0], [10.0, 1.0]]), 100.0, obstacles)
    np.testing.assert_allclose(d, [math.exp(-2.0), 1.0])


def test_inside_attenuating_obstacle():
    obstacles = np.array([[0.0, 0.0, 1.0, 0.5], [5.0, 0.0, 1.0, 0.0]])
    points = np.array([[0.5, 0.0], [1.5, 0.0], [5.0, 0.0]])
    np.testing.assert_array_equal(inside_attenuating_obstacle(points, obstacles), [True, False, False])


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="shape"):
        dose_rate(np.zeros(3), np.zeros(2), 1.0)
    with pytest.raises(ValueError, match="obstacles"):
        chord_length(np.zeros(2), np.ones(2), np.zeros(3))


def test_no_stand_off_at_the_source_is_a_named_error_not_a_division_by_zero():
    p = np.array([1.0, 2.0])
    for min_distance in (0.0, 1e-200, math.nan):  # (1e-200 squares to 0; NaN is no stand-off)
        for gradient in (False, True):
            with pytest.raises(ValueError, match="min_distance must be a positive number"):
                dose_rate(p, p, 100.0, None, 0.0, min_distance=min_distance, return_source_gradient=gradient)
    assert dose_rate(p, p + [2.0, 0.0], 100.0, min_distance=0.0) == 25.0  # no stand-off needed away from the source
    with pytest.raises(ValueError, match="min_distance must be a finite positive number"):
        dose_rate(p, p, 100.0, min_distance="far")


@pytest.mark.parametrize("call, match", [
    (lambda: dose_rate("ab", np.zeros(2), 1.0), "detector must be an array of real numbers"),
    (lambda: dose_rate(np.zeros(2), np.zeros(2), "strong"), "strength must be an array of real numbers"),
    (lambda: dose_rate(np.zeros(2), np.ones(2), 1.0, background="none"), "background must be an array of real numbers"),
    (lambda: dose_rate(np.zeros(2), np.zeros(2), None), "strength must be an array of real numbers, got None"),  # (was NaN)
    (lambda: dose_rate(np.zeros(2), np.ones(2), 1.0, background=None), "background must be an array of real numbers"),
    (lambda: dose_rate(np.zeros((3, 2)), np.ones((2, 2)), 1.0), "detector, source, obstacles, strength and background must have batch shapes"),
    (lambda: chord_length(np.array([math.nan, 0.0]), np.ones(2), circle(0.5, 0.5, 0.3)), "detector must be finite"),
    (lambda: chord_length(np.zeros(2), np.array([1.0, math.inf]), circle(0.5, 0.5, 0.3)), "source must be finite"),
    (lambda: chord_length(np.array([True, False]), np.ones(2), circle(0.5, 0.5, 0.3)), "detector must be real numbers, not booleans"),
    (lambda: chord_length(np.zeros(2), np.ones(2), circle(0.5, math.nan, 0.3)), "obstacles must be finite"),
    (lambda: chord_length(np.zeros(2), np.ones(2), circle(0.5, 0.5, -0.3)), "obstacles must have non-negative radii"),
    (lambda: chord_length(np.zeros((3, 2)), np.ones((2, 2)), None), "detector, source and obstacles must have batch shapes"),
    (lambda: transmission(np.zeros(2), np.ones(2), circle(0.5, 0.5, 0.3, -1.0)), "obstacles must have non-negative mu"),
    (lambda: transmission(np.array([0.0, math.nan]), np.ones(2), circle(0.5, 0.5, 0.3, 1.0)), "detector must be finite"),
    (lambda: inside_attenuating_obstacle(np.array([[math.nan, 0.0]]), circle(0.0, 0.0, 1.0, 1.0)), "points must be finite"),
    (lambda: inside_attenuating_obstacle(np.zeros((1, 2)), circle(0.0, 0.0, 1.0, -1.0)), "obstacles must have non-negative mu"),
    (lambda: sample_readings(np.array([-1.0]), 1.0, "poisson", np.full((1, 2), 0.5)), "mean_rates must be non-negative"),
    (lambda: sample_readings(np.array([math.nan]), 1.0, "none", None), "mean_rates must be finite"),
    (lambda: sample_readings(np.ones(2), 0.0, "poisson", np.full((2, 2), 0.5)), "dwell must be a finite positive number"),
    (lambda: sample_readings(np.ones(2), 1.0, "poisson", np.full((1, 2), 0.5)), "uniforms must hold one pair per rate"),
    (lambda: sample_readings(np.ones(1), 1.0, "poisson", np.array([[1.0, 0.5]])), r"uniforms must lie in \[0, 1\)"),
    (lambda: sample_reading(-1.0, 1.0, "poisson", np.random.default_rng(0)), "mean_rate must be"),
    (lambda: sample_reading(1.0, math.inf, "poisson", np.random.default_rng(0)), "dwell"),
    (lambda: sample_reading(1.0, 1.0, "poisson", 0), "rng must be a numpy.random.Generator"),
], ids=lambda v: v if isinstance(v, str) else "")
def test_bad_physics_arguments_are_value_errors_that_name_them(call, match):
    # a NaN position, a negative radius or attenuation (a transmission above 1) or rate no longer passes through
    with pytest.raises(ValueError, match=match):
        call()


def test_the_checked_functions_still_take_valid_input_as_before():
    assert transmission(np.zeros(2), np.array([4.0, 0.0]), circle(2.0, 0.0, 1.0, 0.5)) == pytest.approx(math.exp(-1.0))
    assert transmission(np.zeros(2), np.ones(2), None) == 1.0
    np.testing.assert_array_equal(inside_attenuating_obstacle(np.zeros((2, 2)), None), [False, False])
    np.testing.assert_array_equal(chord_length(np.zeros(2), np.array([4, 0]), np.array([[2, 0, 1, 0]])), [2.0])  # integers


# -- gradients -----------------------------------------------------------------------------------------


def test_gradients_match_finite_differences():
    rng = np.random.default_rng(3)
    obstacles = np.array([[2.0, 0.3, 1.0, 0.7], [5.0, -0.5, 0.8, 1.5], [3.0, 3.0, 0.5, 2.0]])
    for _ in range(40):
        p, s = rng.uniform(-1, 1, 2) + [-1, 0], rng.uniform(-1, 1, 2) + [7, 0]
        chord_, grad = chord_length(p, s, obstacles, return_gradient=True)
        value, dose_grad = dose_rate(p, s, 1000.0, obstacles, 5.0, return_source_gradient=True)
        assert value == dose_rate(p, s, 1000.0, obstacles, 5.0)
        eps = 1e-6
        for i in range(2):
            e = np.eye(2)[i] * eps
            numeric_chord = (chord_length(p, s + e, obstacles) - chord_length(p, s - e, obstacles)) / (2 * eps)
            np.testing.assert_allclose(grad[:, i], numeric_chord, atol=1e-6)
            numeric = (dose_rate(p, s + e, 1000.0, obstacles, 5.0) - dose_rate(p, s - e, 1000.0, obstacles, 5.0)) / (2 * eps)
            assert dose_grad[i] == pytest.approx(numeric, rel=1e-5, abs=1e-8)


def test_chord_gradient_with_the_source_inside_a_circle():
    # the chord ends at the source: it grows by the unit vector as the source moves on
    obstacles = circle(5.5, 0.0, 1.0)
    _, grad = chord_length(np.zeros(2), np.array([5.0, 0.3]), obstacles, return_gradient=True)
    eps = 1e-6
    for i in range(2):
        e = np.eye(2)[i] * eps
        numeric = (chord_length(np.zeros(2), np.array([5.0, 0.3]) + e, obstacles) - chord_length(np.zeros(2), np.array([5.0, 0.3]) - e, obstacles)) / (2 * eps)
        assert grad[0, i] == pytest.approx(numeric[0], abs=1e-6)


# -- counting noise --------------------------------------------------------------------------------------


POISSON_MEANS = [1e-3, 0.3, 1.0, 2.5, 7.0, 30.0, 123.4, 1234.5, 5.0e4, 0.999 * EXACT_POISSON_LIMIT, EXACT_POISSON_LIMIT]


@pytest.mark.parametrize("lam", POISSON_MEANS)
def test_poisson_count_is_the_poisson_quantile_of_its_uniform(lam):
    u = np.random.default_rng(int(lam * 1000) % 2**32).random(500)
    ours = np.array([poisson_count(lam, x, 0.25) for x in u])
    np.testing.assert_array_equal(ours, stats.poisson.ppf(u, lam))


@pytest.mark.parametrize("lam", POISSON_MEANS)
def test_poisson_count_is_exact_far_in_both_tails(lam):
    # the smallest k with F(k) > u, checked on scipy's survival function where F is within rounding of 1
    # (a CDF summed towards 1 once gave 61231 for lam = 5e4 at u = 1 - 1e-11, where the answer is 51507)
    for tail in (2.0**-53, 1e-14, 1e-12, 1e-10, 1e-8, 1e-6):
        k = poisson_count(lam, tail, 0.5)
        assert stats.poisson.cdf(k - 1, lam) <= tail < stats.poisson.cdf(k, lam)
        u = 1.0 - tail
        k = poisson_count(lam, u, 0.5)
        assert stats.poisson.sf(k, lam) < 1.0 - u <= stats.poisson.sf(k - 1, lam)  # 1 - u is exact


def test_poisson_count_has_the_poisson_mean_and_variance_above_the_exact_limit():
    rng = np.random.default_rng(5)
    n = 40000
    for lam in (2.0 * EXACT_POISSON_LIMIT, 1.0e9):
        u = rng.random((n, 2))
        counts = np.array([poisson_count(lam, a, b) for a, b in u])
        assert np.all(counts == np.floor(counts)) and np.all(counts >= 0)
        assert abs(counts.mean() - lam) < 4.0 * math.sqrt(lam / n)
        assert counts.var() == pytest.approx(lam, rel=4.0 * math.sqrt(2.0 / n))


@pytest.mark.parametrize("lam", [1.0e18, 1.0e300, np.finfo(np.float64).max, math.inf])
def test_a_huge_expected_count_gives_a_finite_count_near_it(lam):
    for u1, u2 in ((1e-300, 0.0), (0.5, 0.5), (1 - 1e-16, 0.7), (0.2, 0.9)):
        count = poisson_count(lam, u1, u2)
        assert math.isfinite(count)
        assert count == pytest.approx(min(lam, np.finfo(np.float64).max), rel=1e-6)


def test_no_expected_count_gives_no_count():
    for lam in (0.0, -1.0, math.nan):
        assert poisson_count(lam, 0.999, 0.5) == 0.0


def test_poisson_reading_statistics():
    rng = np.random.default_rng(4)
    readings = np.array([sample_reading(40.0, 0.5, "poisson", rng) for _ in range(20000)])
    assert readings.mean() == pytest.approx(40.0, rel=0.01)
    assert readings.var() == pytest.approx(40.0 / 0.5, rel=0.05)  # counts / dwell: var = rate / dwell
    assert np.all(readings * 0.5 == np.round(readings * 0.5))  # whole counts
    assert sample_reading(40.0, 0.5, "none", rng) == 40.0


def test_sample_readings_draws_from_its_uniforms():
    rates = np.array([3.0, 250.0, 4.0e6])
    uniforms = np.random.default_rng(6).random((3, 2))
    readings = sample_readings(rates, 2.0, "poisson", uniforms)
    expected = [poisson_count(r * 2.0, u[0], u[1]) / 2.0 for r, u in zip(rates, uniforms)]
    np.testing.assert_array_equal(readings, expected)
    np.testing.assert_array_equal(sample_readings(rates, 2.0, "none", uniforms), rates)
    assert sample_readings(rates, 2.0, "none", uniforms) is not rates


def test_bad_noise_model_is_named():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="noise"):
        sample_reading(1.0, 1.0, "gaussian", rng)
    with pytest.raises(ValueError, match="noise"):
        sample_readings(np.ones(2), 1.0, "gaussian", rng.random((2, 2)))
