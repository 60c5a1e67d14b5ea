import numpy as np
import pytest

from drone_rad_env.radiation import MIN_DISTANCE, chord_length, dose_rate, sample_reading, transmission


def circle(x, y, r, mu=0.0):
    return np.array([[x, y, r, mu]])


def test_inverse_square_scaling():
    source = np.array([0.0, 0.0])
    detectors = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 4.0], [3.0, 4.0]])
    np.testing.assert_allclose(dose_rate(detectors, source, 100.0), 100.0 / np.array([1.0, 4.0, 16.0, 25.0]))


def test_background_adds_and_standoff_clamps():
    assert dose_rate(np.array([0.0, 0.0]), np.array([0.0, 0.0]), 50.0, background=3.0) == pytest.approx(50.0 / MIN_DISTANCE**2 + 3.0)
    assert dose_rate(np.array([0.05, 0.0]), np.array([0.0, 0.0]), 50.0, min_distance=0.5) == pytest.approx(50.0 / 0.25)


def test_chord_through_center_and_off_center():
    p, s = np.array([0.0, 0.0]), np.array([10.0, 0.0])
    assert chord_length(p, s, circle(5.0, 0.0, 1.0))[0] == pytest.approx(2.0)
    assert chord_length(p, s, circle(5.0, 0.6, 1.0))[0] == pytest.approx(2.0 * np.sqrt(1.0 - 0.36))
    # oblique segment: chord length does not depend on the direction of travel
    q = np.array([3.0, 4.0])
    assert chord_length(np.zeros(2), 2 * q, circle(*q, 1.0))[0] == pytest.approx(2.0)
    assert chord_length(2 * q, np.zeros(2), circle(*q, 1.0))[0] == pytest.approx(2.0)


def test_tangent_miss_and_beyond_the_segment_give_zero():
    p, s = np.array([0.0, 0.0]), np.array([10.0, 0.0])
    assert chord_length(p, s, circle(5.0, 1.0, 1.0))[0] == 0.0  # tangent
    assert chord_length(p, s, circle(5.0, 3.0, 1.0))[0] == 0.0  # miss
    assert chord_length(p, s, circle(-3.0, 0.0, 1.0))[0] == 0.0  # behind the detector, on the line
    assert chord_length(p, s, circle(13.0, 0.0, 1.0))[0] == 0.0  # beyond the source, on the line
    assert chord_length(p, p, circle(0.0, 0.0, 1.0))[0] == 0.0  # source at the detector


def test_segment_ending_inside_a_circle():
    # source inside the circle (the estimator may try such points): only the part up to the source
    assert chord_length(np.zeros(2), np.array([5.0, 0.0]), circle(5.5, 0.0, 1.0))[0] == pytest.approx(0.5)


def test_attenuation_through_one_and_two_obstacles():
    p, s, k = np.array([0.0, 0.0]), np.array([10.0, 0.0]), 1000.0
    one = np.array([[3.0, 0.0, 1.0, 0.5]])
    two = np.array([[3.0, 0.0, 1.0, 0.5], [7.0, 0.4, 0.5, 2.0]])
    chord_b = 2 * np.sqrt(0.25 - 0.16)
    assert dose_rate(p, s, k, one) == pytest.approx(k / 100.0 * np.exp(-0.5 * 2.0))
    assert dose_rate(p, s, k, two) == pytest.approx(k / 100.0 * np.exp(-0.5 * 2.0 - 2.0 * chord_b))
    assert transmission(p, s, two) == pytest.approx(np.exp(-1.0 - 2.0 * chord_b))
    # an obstacle with mu = 0 does not attenuate
    assert dose_rate(p, s, k, np.array([[3.0, 0.0, 1.0, 0.0]])) == pytest.approx(k / 100.0)


def test_batched_obstacles_with_empty_slots():
    detectors = np.array([[0.0, 0.0], [0.0, 1.0]])
    obstacles = np.array([[[5.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]], [[5.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]]])
    d = dose_rate(detectors, np.array([[10.0, 0.0], [10.0, 1.0]]), 100.0, obstacles)
    np.testing.assert_allclose(d, [np.exp(-2.0), 1.0])


def test_gradients_match_finite_differences():
    rng = np.random.default_rng(3)
    obstacles = np.array([[2.0, 0.3, 1.0, 0.7], [5.0, -0.5, 0.8, 1.5], [3.0, 3.0, 0.5, 2.0]])
    for _ in range(20):
        p, s = rng.uniform(-1, 1, 2) + [-1, 0], rng.uniform(-1, 1, 2) + [7, 0]
        chord, grad = chord_length(p, s, obstacles, return_gradient=True)
        value, dose_grad = dose_rate(p, s, 1000.0, obstacles, 5.0, return_source_gradient=True)
        eps = 1e-6
        for i in range(2):
            e = np.eye(2)[i] * eps
            np.testing.assert_allclose(grad[:, i], (chord_length(p, s + e, obstacles) - chord_length(p, s - e, obstacles)) / (2 * eps), atol=1e-6)
            numeric = (dose_rate(p, s + e, 1000.0, obstacles, 5.0) - dose_rate(p, s - e, 1000.0, obstacles, 5.0)) / (2 * eps)
            assert dose_grad[i] == pytest.approx(numeric, rel=1e-5, abs=1e-8)


def test_poisson_reading_statistics():
    rng = np.random.default_rng(4)
    readings = np.array([sample_reading(40.0, 0.5, "poisson", rng) for _ in range(20000)])
    assert readings.mean() == pytest.approx(40.0, rel=0.01)
    assert readings.var() == pytest.approx(40.0 / 0.5, rel=0.05)  # counts / dwell: var = rate / dwell
    assert np.all(readings * 0.5 == np.round(readings * 0.5))  # whole counts
    assert sample_reading(40.0, 0.5, "none", rng) == 40.0
    with pytest.raises(ValueError, match="noise"):
        sample_reading(1.0, 1.0, "gaussian", rng)
