"""The belief: exact on noiseless readings, calibrated on noisy flights (synthetic and in the env), honest
about mirror images and shields, hardened against degenerate and hostile input (issue 7)."""

import math
from dataclasses import fields

import numpy as np
import pytest
from scipy import integrate

from agents.evaluation.calibration import (ARENA_ROW, ENV_SEEDS, Judged, calibration_figures, judge_flights, judge_in_env,
                                           path_row, synthetic_flights)
from drone_rad_env import belief
from drone_rad_env.belief import BeliefSettings, SourceEstimate, estimate_source, estimate_sources, log_strength_integral
from drone_rad_env.radiation import dose_rate, inside_obstacle, transmission
from flights import noiseless_problems


def assert_finite(est: SourceEstimate):
    for f in fields(est):
        value = np.asarray(getattr(est, f.name), dtype=np.float64)
        assert np.isfinite(value).all(), f.name


def assert_same(a: SourceEstimate, b: SourceEstimate):
    for f in fields(a):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)


def cells_posterior(positions, readings, *, background, obstacles=np.zeros((0, 4)), paths=None, strength_range=(5e3, 5e4),
                    noise="poisson", settings=BeliefSettings(), support=None):
    """The belief of one problem through the kernels the environment runs (the cells updated one reading
    at a time, then summarised): its report and the cells' normalised log masses ``[NY, NX]``. ``support``:
    the prior's columns ``PRIOR_MARGIN .. PRIOR_CLEARANCE`` (margin, excluded x, y, radius, clearance) of a
    drawn scene's prior (default: the arena-wide prior)."""
    n = len(readings)
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    readings = np.ascontiguousarray(readings, dtype=np.float64)
    if paths is None:
        paths = np.array([path_row(np.array([p, p]), p) for p in positions])
    obstacles = np.ascontiguousarray(obstacles, dtype=np.float64).reshape(-1, 4)
    params = belief.params_rows(ARENA_ROW, strength_range, background, 1.0, noise == "poisson", settings)[0]
    if support is not None:
        params[belief.PRIOR_MARGIN:] = support
    nx, ny = settings.grid
    cells, prior = np.zeros((belief.CELL_SUMS, ny, nx)), np.zeros((ny, nx))
    attenuating = bool(np.any((obstacles[:, 2] > 0) & (obstacles[:, 3] > 0)))
    belief.clear_cells(cells, prior, params, obstacles)
    for i in range(n):
        belief.add_reading(cells, params, obstacles, attenuating, readings[i], paths[i])
    log_mass, report = np.empty((ny, nx)), np.empty(belief.N_REPORT)
    belief.summarize(cells, prior, params, obstacles, attenuating, positions, readings, paths, n,
                     np.full((belief.MODES, 3), np.nan), belief.settings_row(settings), log_mass, report)
    return SourceEstimate.from_report(report), log_mass


def cell_centres(settings=BeliefSettings()):
    nx, ny = settings.grid
    x = ARENA_ROW[0] + (np.arange(nx) + 0.5) * (ARENA_ROW[1] - ARENA_ROW[0]) / nx
    y = (np.arange(ny) + 0.5) * ARENA_ROW[2] / ny
    return np.meshgrid(x, y)


# -- noiseless readings ---------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_noiseless_readings_recover_the_source_within_a_millimetre(seed):
    # eq. 1, and eq. 10 through the attenuating obstacles, at 8-12 points spread over the arena
    problems = noiseless_problems(100, seed)
    shadowed = [np.nanmin(transmission(problems.positions[b], problems.source[b], problems.obstacles[b])) < 0.9
                for b in range(len(problems))]
    assert sum(shadowed) >= 10  # a tenth of the problems read through an attenuating obstacle
    est = problems.estimate(noise="none")
    error = np.linalg.norm(est.position - problems.source, axis=1)
    assert error.max() < 1e-3, np.sort(error)[-3:]  # in every one of the 100 (measured: worst 4e-9 m)
    np.testing.assert_allclose(est.strength, problems.strength, rtol=1e-6)
    assert est.converged.all()


def test_noiseless_point_readings_are_explained_or_not_trusted():
    # Noiseless readings at points are modelled exactly, so a fit that does not explain them sits in a
    # wrong basin: the search goes on from every cell the prior allows (finely), and what it cannot
    # explain is not flagged reliable. (Measured on 6000 problems of this generator, seeds 0-5: one miss,
    # by 0.14 m beside an attenuating obstacle's edge, unreliable; 7 before, 4 of them reliable, 3 in these.)
    problems = noiseless_problems(1000, 2)
    est = problems.estimate(noise="none")
    error = np.linalg.norm(est.position - problems.source, axis=1)
    assert not np.any(est.reliable & (error > 1e-3)), np.flatnonzero(est.reliable & (error > 1e-3))
    assert np.sum(error > 1e-3) <= 2, np.sort(error)[-3:]


def test_noiseless_readings_rounded_to_whole_counts_are_still_trusted():
    # no fit explains rounded readings to the last digits, but within a tenth of a standard deviation each
    problems = noiseless_problems(60, 4)
    problems.readings[:] = np.round(problems.readings)
    est = problems.estimate(noise="none")
    error = np.linalg.norm(est.position - problems.source, axis=1)
    assert est.reliable.mean() >= 0.9 and error[est.reliable].max() < 0.1


def test_a_reading_near_the_source_does_not_swamp_the_closed_form_guess():
    # open field, one of 8 points 0.5-1 m from the source: the closed-form guess's normal matrix then
    # holds columns some ten orders of magnitude apart, and a ridge of one scale had taken the
    # strength's column (12 of 2000 such problems ended 1-3 m off, flagged reliable)
    rng = np.random.default_rng(11)
    n_problems, n = 1000, 8
    sources = np.column_stack([rng.uniform(-4, 9, n_problems), rng.uniform(1, 9, n_problems)])
    points = np.stack([rng.uniform([-4.5, 0.5], [9.5, 9.5], (n, 2)) for _ in range(n_problems)])
    angle, distance = rng.uniform(0, 2 * np.pi, n_problems), rng.uniform(0.5, 1.0, n_problems)
    points[:, 0] = sources + distance[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    strength, background = np.exp(rng.uniform(np.log(5e3), np.log(5e4), n_problems)), rng.uniform(20, 80, n_problems)
    readings = dose_rate(points, sources[:, None], strength[:, None], None, background[:, None])
    est = estimate_sources(points, readings, background=background, noise="none")
    assert np.linalg.norm(est.position - sources, axis=1).max() < 1e-3


def test_a_wrong_warm_start_does_not_hide_the_source():
    problems = noiseless_problems(20, 2)
    est = problems.estimate(noise="none", initial=np.tile([9.5, 0.5], (20, 1)))
    assert np.linalg.norm(est.position - problems.source, axis=1).max() < 1e-3


def test_the_docstring_example():
    points = np.array([[0.0, 1.0], [1.0, 1.0], [0.0, 2.0], [1.0, 2.5], [2.0, 1.5], [2.5, 3.0]])
    est = estimate_source(points, 2.0e4 / np.sum((points - [3.0, 2.0]) ** 2, axis=1), noise="none")
    np.testing.assert_allclose(est.position, [3.0, 2.0], atol=1e-6)
    assert est.reliable and est.strength == pytest.approx(2.0e4, rel=1e-6)


# -- calibration on synthetic flights ------------------------------------------------------------------


def assert_calibrated(figures):
    """Issue 7's figures: the truth inside the 90 % credible radius in 85-95 % overall, per radius band and
    among the reliable; at most 1 % of reliable estimates more than 3 m off (the share flagged reliable has its
    own tests)."""
    message = {k: round(float(v), 4) for k, v in figures.items()}
    for key in ("coverage", "coverage < 1 m", "coverage 1-3 m", "coverage > 3 m", "coverage reliable"):
        assert 0.85 <= figures[key] <= 0.95, (key, message)
    assert figures["far reliable"] <= 0.01, message
    for band in ("< 1 m", "1-3 m", "> 3 m"):
        assert figures[f"n {band}"] >= 500, message  # every band is measured


@pytest.fixture(scope="module")
def synthetic_calibration():
    # 400 flights of 30 Poisson readings (strengths 300-50000, backgrounds 20-80, 0-4 obstacles of
    # which half attenuate), the belief judged after every reading: 12000 estimates
    return calibration_figures(judge_flights(synthetic_flights(400, seed=0), range(1, 31)))


def test_calibration_on_synthetic_flights(synthetic_calibration):
    # Measured (seed 0; drone-rad calibration prints these figures): coverage 0.910; per band < 1 m 0.910
    # (n = 7441), 1-3 m 0.920 (1886), > 3 m 0.903 (2673); among the reliable (90 % radius within 2 m) 0.913;
    # far-off reliable 0.15 %; reliable share 0.717.
    # Seeds 0-5 of 200 flights each ranged 0.88-0.94 per band: the bounds lie 2.5 standard errors or
    # more beyond the measured figures.
    assert_calibrated(synthetic_calibration)
    assert synthetic_calibration["reliable share"] >= 0.25


@pytest.fixture(scope="module", params=[False, True], ids=["default", "attenuation"])
def env_calibration(request):
    judged = Judged.concatenate([judge_in_env(64, seed, attenuation=request.param) for seed in ENV_SEEDS])
    return request.param, calibration_figures(judged)


@pytest.mark.slow
def test_calibration_on_flights_in_the_env(env_calibration):
    # The iLQR expert flying 64 envs for 300 steps, 13 seeds (about 5900 episodes, 27000 readings).
    # Measured (DroneRad-v7; drone-rad calibration prints these figures), default / attenuation=True:
    # coverage 0.907 / 0.903; < 1 m 0.911 (n = 7074) / 0.891 (5997); 1-3 m 0.906 (5442) / 0.927 (6886);
    # > 3 m 0.906 (14604) / 0.897 (14297); among the reliable (90 % radius within 2 m) 0.923 / 0.908;
    # far-off reliable 0.51 % (49 of 9545) / 0.56 % (51 of 9139). With the arena-wide prior of
    # DroneRad-v5 the > 3 m band was 0.959 / 0.955: the generator keeps the source 1 m from the walls
    # and 4 m from the start, which that prior did not know. (DroneRad-v2, without the likelihood's
    # normalisation D: far-off reliable 0.53 % / 0.91 %.)
    _, figures = env_calibration
    assert_calibrated(figures)  # far-off reliable <= 1 % among its checks


@pytest.mark.slow
def test_a_quarter_of_the_readings_in_the_env_are_reliable(env_calibration):
    # Measured: 0.352 (default), 0.336 (attenuation). The experts capture about one reading after
    # the belief turns tight, so the flag's 2 m (not 1 m: 0.212 / 0.158 in v2) is what lets a
    # quarter of a flight's readings be flagged.
    _, figures = env_calibration
    assert figures["reliable share"] >= 0.25


# -- ambiguity, shields, the credible radius ---------------------------------------------------------------


# Five readings of the iLQR expert behind three strong shields (DroneRad-v2, tier "shielded", seed
# 7,777,069, step 40): path rows as the sensor recorded them (each half's weight, mean and covariance,
# then the interval's ends), the obstacles (x, y, radius, mu) and the background.
SHADOWED_PATHS = np.array([
    [0.5, 6.172434602, 1.249655757, 0, 1.776356839e-15, 0, 0.5, 6.172434602, 1.249655757, 0, 1.776356839e-15, 0,
     6.172434602, 1.249655757, 6.172434602, 1.249655757],
    [0.5, 5.962985001, 1.735432562, 0.05029186838, -0.078440569, 0.1284060335, 0.5, 4.409992778, 3.161526644,
     0.3306510514, -0.2032169386, 0.1274840869, 6.172434602, 1.249655757, 3.592898675, 3.597944378],
    [0.5, 2.644925734, 4.077312477, 0.131691991, -0.09355461784, 0.06766952571, 0.5, 1.827625693, 4.81364552,
     0.01666105132, -0.01723692272, 0.01783300736, 3.592898675, 3.597944378, 1.667779306, 4.978402079],
    [0.5, 1.514873054, 4.63538968, 0.004977838527, 0.02068049079, 0.08946074391, 0.5, 1.290654316, 3.563347897,
     0.003117384821, 0.01258603539, 0.05117815474, 1.667779306, 4.978402079, 1.214494279, 3.277989619],
    [0.5, 0.9175446358, 3.467129357, 0.07140640949, -0.05799975394, 0.04769740885, 0.5, -0.8853946301, 4.416922465,
     0.4319722084, -0.1628763129, 0.06173814676, 1.214494279, 3.277989619, -1.810422478, 4.747787535],
])
SHADOWED_READINGS = np.array([61.0, 395.0, 1055.0, 1269.0, 3177.0])
SHADOWED_OBSTACLES = np.array([[2.397538462, 2.184061476, 0.8136676108, 9.553272243],
                               [3.459659274, 4.795345755, 0.4861142427, 3.126418777],
                               [6.543412245, 4.070848192, 0.8321415672, 6.667898938]])


def test_a_position_the_model_cannot_predict_does_not_explain_the_readings_for_free():
    # Seen from (7.1, 5.5), behind the shields, the second reading's path crosses a shadow's edge:
    # its model error is 258 times its signal, so its weight is nil there and the chi-square small.
    # Without the likelihood's normalisation (D, module docstring) that position won: estimate
    # (7.09, 5.45), 10.7 m off, flagged reliable with a 1.41 m credible radius. With it the
    # posterior holds the source: 0.48 m off.
    source = np.array([-3.654, 5.313])
    positions = 0.5 * (SHADOWED_PATHS[:, [1, 2]] + SHADOWED_PATHS[:, [7, 8]])  # the halves' mean
    est = estimate_source(positions, SHADOWED_READINGS, path_rows=SHADOWED_PATHS,
                          obstacles=SHADOWED_OBSTACLES, background=65.22, strength_range=(5000.0, 50000.0))
    assert np.linalg.norm(est.position - source) < 1.0
    assert np.linalg.norm(est.position - source) <= est.credible_radius


@pytest.mark.parametrize("noise", ["none", "poisson"])
def test_a_mirror_configuration_gives_two_modes_and_no_reliability(noise):
    source, mirror = np.array([1.0, 7.5]), np.array([1.0, 2.5])  # both images inside the arena
    points = np.column_stack([np.linspace(-4.0, 6.0, 11), np.full(11, 5.0)])  # collinear readings
    readings = dose_rate(points, source, 2.0e4, None, 40.0)
    if noise == "poisson":
        readings = np.random.default_rng(0).poisson(readings).astype(float)
    est = estimate_source(points, readings, background=40.0, noise=noise)
    images = sorted([est.position, est.second_mode], key=lambda p: p[1])
    np.testing.assert_allclose(images[0], mirror, atol=0.1)
    np.testing.assert_allclose(images[1], source, atol=0.1)
    assert est.mode_mass == pytest.approx(0.5, abs=0.05) and est.second_mode_mass == pytest.approx(0.5, abs=0.05)
    assert not est.reliable and est.credible_radius >= 4.5  # the disc about one image must reach the other


def test_a_strongly_shielded_source_is_found_behind_its_shield():
    rng = np.random.default_rng(0)
    source, shield = np.array([6.0, 5.0]), np.array([[4.0, 5.0, 1.0, 5.0]])
    points = np.column_stack([rng.uniform(-4.0, 2.0, 12), rng.uniform(3.5, 6.5, 12)])  # all in its shadow
    assert transmission(points, source, shield).max() < 1e-3
    readings = rng.poisson(dose_rate(points, source, 3.0e4, shield, 30.0)).astype(float)
    est, log_mass = cells_posterior(points, readings, background=30.0, obstacles=shield)
    x, y = cell_centres()
    behind = (x > 5.0) & (np.abs(y - 5.0) < 2.5)
    mass = np.exp(log_mass)
    assert mass[behind].sum() > 0.8 * mass.sum()  # the posterior puts its mass behind the shield
    assert est.position[0] > 5.0 and np.linalg.norm(est.position - source) <= est.credible_radius
    # told the shield does not attenuate, the belief would look elsewhere: the attenuation is what finds it
    blind = estimate_source(points, readings, background=30.0, obstacles=shield * [1, 1, 1, 0])
    assert np.linalg.norm(blind.position - source) > 2.0


@pytest.mark.parametrize("radius, seed", [(1.0, 3), (0.6, 5)])
def test_an_estimate_never_lies_inside_an_obstacle(radius, seed):
    """The prior puts no source inside an obstacle, so neither may the estimate: readings of a
    source under an obstacle (a user's problem; the generator never draws one) peak in their
    likelihood there, and a fit that ends there is dropped. With every fit dropped, the
    posterior's mean stands in, and where that too lies inside (its mass on an arc about a small
    obstacle: the second case) the most probable cell outside. Readings the estimate cannot
    explain are not called reliable."""
    rng = np.random.default_rng(seed)
    points = np.column_stack([rng.uniform(-4.0, 9.0, 12), rng.uniform(0.5, 9.5, 12)])
    cover = np.array([[3.0 + 0.2 * (radius == 1.0), 4.0 + 0.1 * (radius == 1.0), radius, 0.0]])
    readings = dose_rate(points, np.array([3.0, 4.0]), 2.0e4, cover, 30.0)
    est = estimate_source(points, readings, background=30.0, obstacles=cover, noise="none")
    assert_finite(est)
    assert np.hypot(*(est.position - cover[0, :2])) >= radius
    assert not est.reliable


def test_the_prior_s_support_is_the_obstacles_alone_or_a_drawn_scene_s_region():
    """Without a drawn scene's columns the prior excludes the obstacles alone (the arena-wide prior);
    with them, also the wall band, the start's disc and the obstacles' clearance."""
    rng = np.random.default_rng(0)
    obstacles = np.array([[5.0, 5.0, 0.5, 0.0], [-2.0, 7.0, 0.8, 2.0]])
    points = np.column_stack([rng.uniform(ARENA_ROW[0], ARENA_ROW[1], 4000), rng.uniform(0.0, ARENA_ROW[2], 4000)])
    params = belief.params_rows(ARENA_ROW, (5e3, 5e4), 30.0, 1.0, True, BeliefSettings())[0]
    arena_wide = np.array([belief.outside_prior(x, y, params, obstacles) for x, y in points])
    np.testing.assert_array_equal(arena_wide, [inside_obstacle(x, y, obstacles) for x, y in points])
    params[belief.PRIOR_MARGIN:] = [1.0, 0.0, 3.0, 4.0, 1.0]
    drawn = np.array([belief.outside_prior(x, y, params, obstacles) for x, y in points])
    x, y = points.T
    band = (x < ARENA_ROW[0] + 1) | (x > ARENA_ROW[1] - 1) | (y < 1) | (y > ARENA_ROW[2] - 1)
    disc = np.hypot(x, y - 3.0) < 4.0
    clear = np.any(np.hypot(x[:, None] - obstacles[:, 0], y[:, None] - obstacles[:, 1]) < obstacles[:, 2] + 1.0, axis=1)
    np.testing.assert_array_equal(drawn, band | disc | clear)
    assert 0.2 < drawn.mean() < 0.8  # (every region is sampled)


def test_a_drawn_scene_s_prior_holds_no_mass_and_no_estimate_outside_its_region():
    # readings of a source inside the start's disc (which the generator never draws): the likelihood peaks
    # there, the prior does not allow it, and neither the cells nor the fits put the source there
    rng = np.random.default_rng(4)
    source, start = np.array([1.5, 4.0]), np.array([0.0, 3.0])
    points = np.column_stack([rng.uniform(-3.0, 8.0, 10), rng.uniform(1.0, 9.0, 10)])
    readings = rng.poisson(dose_rate(points, source, 2.0e4, np.zeros((0, 4)), 30.0)).astype(float)
    support = [1.0, *start, 4.0, 1.0]
    est, log_mass = cells_posterior(points, readings, background=30.0, support=support)

    def outside(x, y):
        return (np.hypot(x - start[0], y - start[1]) < 4.0) | (x < ARENA_ROW[0] + 1) | (x > ARENA_ROW[1] - 1) \
            | (y < 1) | (y > ARENA_ROW[2] - 1)

    # a cell wholly outside the region (every point of it, on a lattice of 8 x 8) holds no mass; one
    # the region's edge crosses holds some (its share), though its centre be outside
    points_per = (np.arange(8) + 0.5) / 8 - 0.5
    x, y = cell_centres()
    sub_x, sub_y = x[..., None, None] + 0.5 * points_per[:, None], y[..., None, None] + 0.5 * points_per[None, :]
    wholly = outside(sub_x, sub_y).all(axis=(-2, -1))
    assert np.all(log_mass[wholly] == -np.inf)
    assert np.exp(log_mass[~wholly]).sum() == pytest.approx(1.0)
    straddling = ~wholly & outside(x, y)
    assert straddling.any() and np.isfinite(log_mass[straddling]).any()
    assert np.hypot(*(est.position - start)) >= 4.0
    # the arena-wide prior finds it
    wide, _ = cells_posterior(points, readings, background=30.0)
    assert np.hypot(*(wide.position - source)) < 0.5


def test_a_prior_of_no_cell_reports_nothing_and_a_drawn_region_of_no_cell_gives_the_arena_s():
    # an obstacle over the whole arena: no cell the prior allows, so no mass anywhere and nothing reliable
    rng = np.random.default_rng(6)
    points = np.column_stack([rng.uniform(-4.0, 9.0, 8), rng.uniform(1.0, 9.0, 8)])
    readings = rng.poisson(dose_rate(points, np.array([2.0, 5.0]), 2.0e4, np.zeros((0, 4)), 30.0)).astype(float)
    est, log_mass = cells_posterior(points, readings, background=30.0, obstacles=np.array([[2.5, 5.0, 20.0, 0.0]]))
    assert np.all(log_mass == -np.inf)
    assert not est.reliable and est.credible_radius >= 10.0
    np.testing.assert_array_equal(est.position, [2.5, 5.0])  # (the arena's centre)
    # a drawn scene's region that holds no part of a cell (a margin that leaves a 0.1 m strip between the
    # points that measure the cells' shares, at 4.9375 and 5.0625 m): the arena-wide prior stands in
    params = belief.params_rows(ARENA_ROW, (5e3, 5e4), 30.0, 1.0, True, BeliefSettings())[0]
    params[belief.PRIOR_MARGIN:] = [4.95, 0.0, 0.0, 0.0, 0.0]
    prior = np.zeros((20, 30))
    belief.clear_cells(np.zeros((belief.CELL_SUMS, 20, 30)), prior, params, np.zeros((0, 4)))
    assert np.all(prior == 1.0) and np.all(params[belief.PRIOR_MARGIN:] == 0.0)


def subsampled_radius(log_mass, centre, mass=0.9, n=24, settings=BeliefSettings()):
    """The radius about ``centre`` of the disc holding ``mass`` of the cells' masses, each cell's mass spread
    over ``n x n`` points of its square."""
    nx, ny = settings.grid
    hx, hy = (ARENA_ROW[1] - ARENA_ROW[0]) / nx, ARENA_ROW[2] / ny
    x, y = cell_centres(settings)
    offsets = (np.arange(n) + 0.5) / n - 0.5
    ox, oy = np.meshgrid(offsets * hx, offsets * hy)
    px = (x[..., None, None] + ox).ravel()
    py = (y[..., None, None] + oy).ravel()
    weights = np.repeat(np.exp(log_mass).ravel(), n * n) / (n * n)
    distance = np.hypot(px - centre[0], py - centre[1])
    order = np.argsort(distance)
    cumulative = np.cumsum(weights[order])
    return distance[order][np.searchsorted(cumulative, mass * cumulative[-1])]


def test_the_credible_radius_agrees_with_a_dense_subsampling_of_the_cells():
    # one or two readings: too few to fit three parameters, so no sharp mode; the cells carry the posterior
    x, y = cell_centres()
    broad = 0
    for seed in range(10):
        fl = synthetic_flights(1, seed + 10, n_readings=1 + seed % 2)
        est, log_mass = cells_posterior(fl.positions[0], fl.readings[0], background=fl.background[0], obstacles=fl.obstacles[0],
                                        paths=fl.paths[0], strength_range=(300.0, 5.0e4))
        mass = np.exp(log_mass)
        np.testing.assert_allclose(mass.sum(), 1.0, atol=1e-9)
        radius = subsampled_radius(log_mass, est.position)
        broad += radius > 2.0
        assert est.credible_radius == pytest.approx(radius, rel=0.02, abs=0.05), seed  # measured within 0.02 m
        # and the second moments are the cells' (each a uniform square: its variance h^2 / 12 added)
        dx, dy = x - est.position[0], y - est.position[1]
        np.testing.assert_allclose(est.covariance, [[np.sum(mass * dx * dx) + 0.5**2 / 12, np.sum(mass * dx * dy)],
                                                    [np.sum(mass * dx * dy), np.sum(mass * dy * dy) + 0.5**2 / 12]], rtol=1e-9)
    assert broad >= 5


def test_the_kernels_incremental_path_equals_estimate_source():
    fl = synthetic_flights(3, 7, n_readings=12)
    for f in range(3):
        est, _ = cells_posterior(fl.positions[f], fl.readings[f], background=fl.background[f], obstacles=fl.obstacles[f],
                                 paths=fl.paths[f], strength_range=(300.0, 5.0e4))
        assert_same(est, estimate_source(fl.positions[f], fl.readings[f], background=fl.background[f], obstacles=fl.obstacles[f],
                                         path_rows=fl.paths[f], strength_range=(300.0, 5.0e4)))


@pytest.mark.parametrize("strength, spread, n", [(5e4, 2.0, 12), (5e4, 3.0, 60), (5e3, 3.0, 12)])
def test_a_sharp_high_count_posterior_stays_finite_and_tight(strength, spread, n):
    # readings of 1e4-1e6 counts within a few metres: the fit's Laplace mode outweighs every cell centre by
    # far more than e^709 (its mass once overflowed: zero spread, a credible radius as wide as the arena)
    rng = np.random.default_rng(0)
    source = np.array([3.0, 6.0])
    points = source + rng.uniform(-spread, spread, (n, 2))
    readings = rng.poisson(dose_rate(points, source, strength, None, 30.0)).astype(float)
    est = estimate_source(points, readings, background=30.0)
    assert_finite(est)
    assert est.reliable and 0.0 < est.position_std < 0.05 and 0.0 < est.credible_radius < 0.05
    assert est.mode_mass == pytest.approx(1.0) and est.entropy < -5.0
    assert np.linalg.norm(est.position - source) < 0.05


@pytest.mark.parametrize("strength, spread, n", [(5e4, 2.0, 12), (5e3, 3.0, 12), (2e4, 4.0, 8)])
def test_a_sharp_posterior_keeps_its_mass_in_the_cells(strength, spread, n):
    """A mode narrower than a cell replaces the cells about it; its mass is then its centre's
    cell's, so the cells' masses still sum to 1 and their image shows where the source is (an
    all-zero image and a mass summing to nothing, before)."""
    rng = np.random.default_rng(1)
    source = np.array([3.0, 6.0])
    points = source + rng.uniform(-spread, spread, (n, 2))
    readings = rng.poisson(dose_rate(points, source, strength, None, 30.0)).astype(float)
    est, log_mass = cells_posterior(points, readings, background=30.0)
    assert est.credible_radius < 0.25  # sharper than a cell (0.5 m)
    np.testing.assert_allclose(np.exp(log_mass).sum(), 1.0, atol=1e-9)
    x, y = cell_centres()
    peak = np.unravel_index(np.argmax(log_mass), log_mass.shape)
    assert abs(x[peak] - est.position[0]) <= 0.25 and abs(y[peak] - est.position[1]) <= 0.25


def test_a_sharp_posterior_has_a_gaussian_credible_disc():
    def disc_mass(radius, l1, l2):
        spreads = np.empty(belief._DISC_ANGLES)
        return belief._gaussian_disc_mass(radius, spreads, belief._disc_spreads(l1, l2, spreads))

    # the 90 % disc of an isotropic normal: radius sigma sqrt(2 ln 10)
    for sigma in (0.01, 0.3):
        assert disc_mass(sigma * math.sqrt(2 * math.log(10)), sigma**2, sigma**2) == pytest.approx(0.9, abs=1e-12)
    rng = np.random.default_rng(0)  # and an elongated one, by Monte Carlo
    samples = rng.normal(size=(400000, 2)) * [0.2, 0.05]
    radius = np.quantile(np.hypot(*samples.T), 0.9)
    assert disc_mass(radius, 0.04, 0.0025) == pytest.approx(0.9, abs=2e-3)
    assert disc_mass(0.0, 0.04, 0.0025) == 0.0 and disc_mass(50.0, 0.04, 0.0025) == pytest.approx(1.0, abs=1e-12)


# -- degenerate and hostile input ------------------------------------------------------------------------------


RNG = np.random.default_rng(11)
POINTS = np.column_stack([RNG.uniform(-4, 9, 10), RNG.uniform(1, 9, 10)])
SHIELD = np.array([[0.0, 5.0, 0.8, 1.0]])
READINGS = RNG.poisson(dose_rate(POINTS, np.array([3.0, 6.0]), 2.0e4, SHIELD, 30.0)).astype(float)


@pytest.mark.parametrize("keywords, match", [
    ({"background": math.nan}, "background"),
    ({"background": math.inf}, "background"),
    ({"background": -1.0}, "background"),
    ({"background": "thirty"}, "background"),
    ({"dwell": 0.0}, "dwell"),
    ({"dwell": -1.0}, "dwell"),
    ({"dwell": math.nan}, "dwell"),
    ({"dwell": True}, "dwell"),
    ({"obstacles": SHIELD * [1, 1, 1, math.inf]}, "obstacles .*mu"),
    ({"obstacles": SHIELD * [1, 1, 1, math.nan]}, "obstacles .*mu"),
    ({"obstacles": SHIELD * [1, 1, -1, 1]}, "obstacles"),
    ({"obstacles": np.ones(3)}, "obstacles"),
    ({"obstacles": "x"}, "obstacles"),
    ({"path_variance": np.where(np.arange(10) == 2, np.nan, 0.1)}, "path_variance"),
    ({"path_variance": np.full(10, -0.1)}, "path_variance"),
    ({"path_variance": np.ones(4)}, "path_variance"),
    ({"path_rows": np.zeros((10, belief.PATH_WIDTH))}, "path_rows"),
    ({"path_rows": np.full((10, belief.PATH_WIDTH), np.nan)}, "path_rows"),
    ({"path_rows": np.ones((10, 3))}, "path_rows"),
    ({"path_ends": np.full((10, 4), np.inf)}, "path_ends"),
    ({"readings": np.where(np.arange(10) == 3, -1.0, READINGS)}, "readings"),
    ({"readings": READINGS + 1j}, "readings"),
    ({"readings": np.array(["a"] * 10)}, "readings"),
    ({"readings": READINGS[:5]}, "readings"),
    ({"positions": POINTS[:, :1]}, "positions"),
    ({"valid": np.ones(3, dtype=bool)}, "valid"),
    ({"initial": [1.0, 2.0, 3.0]}, "initial"),
    ({"arena": (1.0, 0.0, 1.0)}, "arena"),
    ({"arena": (0.0, 1.0)}, "arena"),
    ({"strength_range": (0.0, 1.0)}, "strength_range"),
    ({"strength_range": (2.0, 1.0)}, "strength_range"),
    ({"strength_range": 5.0}, "strength_range"),
    ({"strength_range": "12"}, "strength_range"),  # not the characters (1, 2)
    ({"positions": [[0.0, 1.0], [2.0, 3.0, 4.0]] * 5}, "positions must be an array of numbers"),  # rows of two lengths
    ({"obstacles": [[1.0, 2.0, 0.5, 0.0], [1.0, 2.0, 0.5]]}, "obstacles must be an array of numbers"),
    ({"noise": "gaussian"}, "noise"),
    ({"settings": {"grid": (10, 10)}}, "settings"),
    ({"min_distance": 0.0}, "min_distance"),
    ({"min_distance": math.nan}, "min_distance"),
    ({"min_distance": 1e300}, "min_distance .* larger than the arena"),
    ({"min_distance": 20.0}, "min_distance .* larger than the arena"),  # the arena's diagonal is 18 m
    ({"arena": (-1e200, 1e200, 1e200)}, "arena .*too large or too small"),
    ({"arena": (-1e154, 1e154, 1e154)}, "arena .*too large or too small"),
    ({"arena": (-1e-200, 1e-200, 1e-200), "min_distance": 1e-210}, "arena .*too large or too small"),
    ({"strength_range": (1e308, 1e308)}, "strength_range .*widened"),
    ({"strength_range": (1e-320, 1.0)}, "strength_range .*widened"),
])
def test_invalid_arguments_are_value_errors_that_name_them(keywords, match):
    arguments = {"positions": POINTS, "readings": READINGS, "background": 30.0, **keywords}
    with pytest.raises(ValueError, match=match):
        estimate_source(arguments.pop("positions"), arguments.pop("readings"), **arguments)


def test_path_rows_covariances_are_checked_as_path_variances_are():
    """A half's covariance of a path row that is not positive semi-definite was taken silently (and
    moved the estimate by metres), while the same as ``path_variance`` was refused."""
    rows = np.zeros((len(POINTS), belief.PATH_WIDTH))
    for column in (belief.PATH_A, belief.PATH_B):
        rows[:, column + belief.PATH_WEIGHT] = 0.5
        rows[:, column + belief.PATH_X : column + belief.PATH_Y + 1] = POINTS
        rows[:, column + belief.PATH_XX], rows[:, column + belief.PATH_YY] = 1e-3, 1e-3
    rows[:, belief.PATH_START_X : belief.PATH_START_Y + 1] = rows[:, belief.PATH_END_X : belief.PATH_END_Y + 1] = POINTS
    sound = estimate_source(POINTS, READINGS, background=30.0, path_rows=rows)
    assert np.isfinite(sound.position).all()
    rows[4, belief.PATH_B + belief.PATH_XY] = 10.0
    with pytest.raises(ValueError, match=r"path_rows must be positive semi-definite .* for reading 4 of problem 0"):
        estimate_source(POINTS, READINGS, background=30.0, path_rows=rows)
    with pytest.raises(ValueError, match=r"path_variance must be positive semi-definite"):
        estimate_source(POINTS, READINGS, background=30.0, path_variance=np.tile([1e-3, 10.0, 1e-3], (len(POINTS), 1)))


def test_shapes_are_named_in_the_callers_own_terms():
    """A batch's arena rows must be one or one per problem, and a single problem's arrays are
    named by its own shapes (no readings at all, ``[]``, are a problem of no readings)."""
    batch_points, batch_readings = np.stack([POINTS] * 3), np.stack([READINGS] * 3)
    with pytest.raises(ValueError, match=r"arena must be .* one row of them per problem, \[3, 3\], got shape \(2, 3\)"):
        estimate_sources(batch_points, batch_readings, background=30.0, arena=np.array([[-5.0, 10.0, 10.0]] * 2))
    assert estimate_sources(batch_points, batch_readings, background=30.0, arena=np.array([[-5.0, 10.0, 10.0]] * 3)).position.shape == (3, 2)
    with pytest.raises(ValueError, match=r"positions must have shape \[n, 2\] and readings \[n\], got \(10, 2\) and \(1, 10\)"):
        estimate_source(POINTS, READINGS[None], background=30.0)
    empty = estimate_source([], [], background=30.0)
    assert not empty.reliable and empty.n_readings == 0 and np.isfinite(empty.position).all()


def test_bad_settings_are_named():
    for keywords, name in (({"grid": (3, 10)}, "grid"), ({"grid": (10.5, 10)}, "grid"), ({"grid": (math.inf, 10)}, "grid"), ({"strength_margin": 0.5}, "strength_margin"),
                           ({"credible_mass": 1.0}, "credible_mass"), ({"reliable_radius": 0.0}, "reliable_radius"),
                           ({"mode_separation": -1.0}, "mode_separation"), ({"relative_error": -0.1}, "relative_error"),
                           ({"max_iterations": 0}, "max_iterations"), ({"relative_error": math.nan}, "relative_error"),
                           ({"max_iterations": 2**63}, "max_iterations"), ({"max_iterations": 1e19}, "max_iterations")):
        with pytest.raises(ValueError, match=f"BeliefSettings.{name}"):
            BeliefSettings(**keywords)
    settings = BeliefSettings(relative_error=0, max_iterations=30.0)  # one type per field, whatever was given
    assert type(settings.relative_error) is float and type(settings.max_iterations) is int


def test_priors_spanning_the_floats_and_readings_on_the_ground_give_finite_reports():
    """Extreme but valid arguments: a strength prior spanning 1e308 (its width's logarithm would
    overflow) with no readings, a reading on the ground's surface under a prior down to 1e-300 and
    a path variance clamped beside a tiny one (under numpy's strictest error state): finite,
    unreliable reports, never NaN or a floating-point error."""
    with np.errstate(all="raise"):
        for estimate in (estimate_source(np.zeros((0, 2)), np.zeros(0), strength_range=(1e-154, 1e154)),
                         estimate_source([[5.85, 1e-300]], [52499.0], strength_range=(1e-300, 1.0), path_variance=[1e12]),
                         estimate_source(POINTS[:2], READINGS[:2], path_variance=[1e-200, 1e13])):
            assert np.isfinite(estimate.position).all() and np.isfinite(estimate.covariance).all()
            assert np.isfinite(estimate.credible_radius) and not estimate.reliable


def one_point(n, point=(2.0, 3.0)):
    return np.tile(point, (n, 1))


DEGENERATE = {
    "no readings": (POINTS[:0], READINGS[:0], {}),
    "one reading": (POINTS[:1], READINGS[:1], {}),
    "two readings": (POINTS[:2], READINGS[:2], {}),
    "no signal": (POINTS, np.full(10, 30.0), {}),
    "all zero": (POINTS, np.zeros(10), {}),
    "below the background": (POINTS, np.full(10, 5.0), {}),
    "all at one point": (one_point(10), np.full(10, 300.0), {}),
    "all at one point, noiseless": (one_point(10), np.full(10, 300.0), {"noise": "none"}),
    "two points, each read five times": (np.repeat(POINTS[1:3], 5, axis=0), np.repeat(READINGS[1:3], 5), {}),
    "collinear and symmetric": (np.column_stack([np.linspace(-4, 9, 8), np.full(8, 5.0)]), np.full(8, 400.0), {}),
    "huge readings": (POINTS, np.full(10, 1e30), {}),
    "one huge reading": (POINTS, np.where(np.arange(10) == 4, 1e30, READINGS), {}),
    "largest float readings": (POINTS, np.full(10, np.finfo(np.float64).max), {}),
    "far outside the arena": (POINTS + 1e6, READINGS, {}),
    "astronomically far": (POINTS * 1e300, READINGS, {}),
    "a huge background": (POINTS, READINGS, {"background": 1e300}),
    "a tiny dwell": (POINTS, READINGS, {"dwell": 1e-300}),
    "readings inside a shield": (one_point(10, (0.0, 5.0)), np.full(10, 80.0), {"obstacles": SHIELD * [1, 1, 1, 1e300]}),
    "a huge path variance": (POINTS, READINGS, {"path_variance": np.full(10, 1e300)}),
}


@pytest.mark.parametrize("case", list(DEGENERATE))
def test_degenerate_input_gives_a_finite_unreliable_estimate(case):
    points, readings, keywords = DEGENERATE[case]
    est = estimate_source(points, readings, **{"background": 30.0, **keywords})
    assert_finite(est)
    assert est.position_std > 0.0 and est.credible_radius > 0.0
    assert not est.reliable  # (a reading far beyond what any source explains is no reliable fit either)
    assert ARENA_ROW[0] <= est.position[0] <= ARENA_ROW[1] and 0.0 <= est.position[1] <= ARENA_ROW[2]


def test_extreme_but_valid_arguments_give_finite_results():
    for keywords in ({"dwell": 1e300}, {"strength_range": (1e-300, 1e300)}, {"initial": [np.inf, 0.0]}, {"initial": [1e6, -1e6]},
                     {"obstacles": np.array([[1.0, 1.0, 0.5, 1e300]])}, {"obstacles": np.array([[-3.0, 9.0, 1e3, 0.0]])},
                     {"path_variance": np.where(np.arange(10) == 2, np.inf, 0.1)}, {"min_distance": 1e-300}):
        assert_finite(estimate_source(POINTS, READINGS, background=30.0, **keywords))


def test_zero_spread_never_reports_zero_uncertainty():
    # every reading at one point, away from the source and at it (where the reading bounds the distance)
    for point, reading in (((2.0, 3.0), 300.0), ((3.0, 6.0), 2.0e6)):
        for noise in ("poisson", "none"):
            est = estimate_source(one_point(10, point), np.full(10, reading), background=30.0, noise=noise)
            assert est.position_std > 0.05 and est.credible_radius > 0.1 and np.linalg.det(est.covariance) > 0.0


@pytest.mark.parametrize("missing", ["nan reading", "nan position", "invalid"])
def test_a_missing_reading_is_dropped_and_the_others_used(missing):
    keep = np.arange(10) != 4
    positions, readings, valid = POINTS.copy(), READINGS.copy(), None
    if missing == "nan reading":
        readings[4] = np.nan
    elif missing == "nan position":
        positions[4] = np.nan
    else:
        valid = keep
    est = estimate_source(positions, readings, valid=valid, background=30.0, obstacles=SHIELD)
    assert est.n_readings == 9 and est.reliable
    assert_same(est, estimate_source(POINTS[keep], READINGS[keep], background=30.0, obstacles=SHIELD))


@pytest.mark.parametrize("where", ["reading", "position"])
def test_an_infinite_reading_or_position_is_refused_not_dropped(where):
    positions, readings = POINTS.copy(), READINGS.copy()
    if where == "reading":
        readings[4] = np.inf
    else:
        positions[4, 0] = -np.inf
    with pytest.raises(ValueError, match="infinity"):
        estimate_source(positions, readings, background=30.0)


@pytest.mark.parametrize("valid", [np.full(10, 0.2), ["no"] * 10, np.ones(10, dtype=int), [[True] * 5, [False] * 4]],
                         ids=["floats", "strings", "integers", "ragged"])
def test_valid_must_be_booleans_not_values_cast_to_them(valid):
    # 0.2 and "no" both cast to True: every reading would be used, whatever was meant
    with pytest.raises(ValueError, match="valid must be booleans"):
        estimate_source(POINTS, READINGS, valid=valid, background=30.0)
    with pytest.raises(ValueError, match="valid must be booleans"):
        estimate_sources(POINTS[None], READINGS[None], valid=np.asarray(valid, dtype=object)[None], background=30.0)


@pytest.mark.parametrize("where", ["positions", "readings"])
def test_boolean_positions_or_readings_are_refused(where):
    positions, readings = (POINTS > 3.0, READINGS) if where == "positions" else (POINTS, READINGS > 100.0)
    with pytest.raises(ValueError, match=f"{where} must be real numbers, not booleans"):
        estimate_source(positions, readings, background=30.0)
    with pytest.raises(ValueError, match=f"{where} must be real numbers, not booleans"):
        estimate_sources(positions[None], readings[None], background=30.0)


@pytest.mark.parametrize("row", [(0.1, 5.0, 0.1), (0.1, -5.0, 0.1), (0.1, 1e300, 0.1), (0.0, 1e-3, 0.0), (1.0, 1.001, 1.0),
                                 (math.inf, 5.0, 0.0), (math.inf, math.inf, math.inf), (1e300, 2e300, 1e300)])
def test_a_path_covariance_that_is_not_positive_semidefinite_is_refused(row):
    # (xx, xy, yy) = (0.1, 5, 0.1) once gave a reliable estimate 1 m off: no spread of points has that covariance
    with pytest.raises(ValueError, match="path_variance must be positive semi-definite"):
        estimate_source(POINTS, READINGS, background=30.0, path_variance=np.tile(row, (10, 1)))


def test_semidefinite_path_covariances_are_accepted_to_rounding_and_stay_so_when_clamped():
    for row in [(0.1, 0.1, 0.1), (0.1, 0.1 * (1 + 1e-12), 0.1), (0.0, 0.0, 0.0), (math.inf, 5.0, 0.1), (1e-300, 1e-300, 1e-300),
                (1e200, -1e200, 1e200)]:
        assert_finite(estimate_source(POINTS, READINGS, background=30.0, path_variance=np.tile(row, (10, 1))))
    # a variance above 1e12 m^2 counts as 1e12, and the covariance is held within sqrt(xx yy) of the clamped ones
    clamped = estimate_source(POINTS, READINGS, background=30.0, path_variance=np.tile((1e13, -5e12, 1e13), (10, 1)))
    assert_same(clamped, estimate_source(POINTS, READINGS, background=30.0, path_variance=np.tile((1e12, -1e12, 1e12), (10, 1))))


@pytest.mark.parametrize("attenuating", [False, True])
def test_the_cells_and_the_fits_weigh_a_reading_by_one_rule(attenuating):
    # the grid's update (written out without obstacles, for speed) and the fits' weights at a cell's
    # centre are reading_model's: the same weight and the same term of D
    params = belief.params_rows(ARENA_ROW, (5e3, 5e4), 30.0, 1.0, True, BeliefSettings())[0]
    obstacles = SHADOWED_OBSTACLES if attenuating else np.zeros((0, 4))
    net, variance = belief.reading_terms(1269.0, 1.0, 30.0, True, params[belief.REL_ERROR])
    floor, k_high = params[belief.R_MIN] ** 2, np.exp(params[belief.LOG_K_HIGH])
    for path in SHADOWED_PATHS[1:]:
        cells, prior = np.zeros((belief.CELL_SUMS, 20, 30)), np.zeros((20, 30))
        belief.clear_cells(cells, prior, params, obstacles)
        belief.add_reading(cells, params, obstacles, attenuating, 1269.0, path)
        for iy, ix in [(0, 0), (6, 9), (10, 3), (13, 22), (19, 29)]:
            cx, cy = -5.0 + (ix + 0.5) * 0.5, (iy + 0.5) * 0.5
            g, model = belief.reading_model(path, cx, cy, obstacles, attenuating, floor, max(net, 0.0), k_high)
            w = 1.0 / (variance + model)
            np.testing.assert_allclose(cells[:, iy, ix], [w * g * g, w * g * net, w * net * net, np.log1p(model / variance)],
                                       rtol=1e-11)
            weights = np.empty(1)
            d = belief._fit_weights(cx, cy, path[None, [1, 2]], np.array([1269.0]), path[None], 1, params, obstacles,
                                    attenuating, weights)
            np.testing.assert_allclose([weights[0], d], [w, cells[3, iy, ix]], rtol=1e-11)


def test_the_kernels_refuse_cells_of_another_shape():
    # (numba does not check bounds: a grid of three sums, as before D, would be written past its end)
    params = belief.params_rows(ARENA_ROW, (5e3, 5e4), 30.0, 1.0, True, BeliefSettings())[0]
    cells, prior = np.zeros((3, 20, 30)), np.zeros((20, 30))
    with pytest.raises(ValueError, match="cells must have shape"):
        belief.clear_cells(cells, prior, params, np.zeros((0, 4)))
    with pytest.raises(ValueError, match="cells must have shape"):
        belief.add_reading(cells, params, np.zeros((0, 4)), False, 100.0, path_row(np.array([[1.0, 1.0]] * 2), np.array([1.0, 1.0])))


def test_huge_readings_give_finite_results():
    readings = READINGS.copy()
    readings[[2, 7]] = 1e30
    for noise in ("poisson", "none"):
        assert_finite(estimate_source(POINTS, readings, background=30.0, noise=noise))
        assert_finite(estimate_source(POINTS, np.full(10, 1e30), background=30.0, noise=noise, obstacles=SHIELD))


# -- the strength integral ---------------------------------------------------------------------------------


def log_tail_reference(beta, t):
    """``log int_t^inf exp(-tau^2 / 2 + beta tau) dtau / tau`` by scipy, scaled by the integrand's largest value."""
    exponent = lambda s: -0.5 * math.exp(2 * s) + beta * math.exp(s)  # noqa: E731 (in s = log tau)
    peak = max(math.log(t), math.log(beta) if beta > 0 else -math.inf)
    top = exponent(peak)
    end = math.log(max(beta, 0.0) + 50.0)
    value = integrate.quad(lambda s: math.exp(exponent(s) - top), math.log(t), end, points=[peak] if peak > math.log(t) else None,
                           limit=500, epsabs=0.0, epsrel=1e-12)[0]
    return top + math.log(value)


def test_the_strength_integral_tables_match_quad():
    lower, upper = belief.strength_tables()
    rng = np.random.default_rng(0)
    for table, first, step, log_axis in ((lower, belief._S_LOW, belief._S_STEP, True), (upper, belief._T_LOW, belief._T_STEP, False)):
        assert table.shape == (belief._N_BETA, belief._N_S if log_axis else belief._N_T)
        for _ in range(150):
            i, j = rng.integers(table.shape[0]), rng.integers(table.shape[1])
            beta = belief._BETA_LOW + i * belief._BETA_STEP
            t = math.exp(first + j * step) if log_axis else first + j * step
            reference = log_tail_reference(beta, t)
            assert table[i, j] == pytest.approx(reference, rel=2e-7, abs=1e-5), (beta, t)  # float32 tables


def log_strength_reference(a, b, k_low, k_high):
    exponent = lambda u: -0.5 * (a * math.exp(2 * u) - 2 * b * math.exp(u))  # noqa: E731 (in u = log k)
    low, high = math.log(k_low), math.log(k_high)
    peak = min(max(math.log(b / a), low), high) if b > 0 else low
    top = exponent(peak)
    value = integrate.quad(lambda u: math.exp(exponent(u) - top), low, high, points=[peak] if low < peak < high else None,
                           limit=500, epsabs=0.0, epsrel=1e-12)[0]
    return top + math.log(value)


def test_the_strength_integral_matches_quad_at_random_points():
    # over signal-to-noise ratios beta = B / sqrt(A) of -30..60 and every position of the prior's range
    # [k_low, k_high] relative to the peak, including ranges wholly below it (a cell whose best strength
    # exceeds the prior's: the difference of two tails there cancelled to nonsense, off by up to e^1500)
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(3000):
        beta, t_low = rng.uniform(-30, 60), math.exp(rng.uniform(math.log(1e-7), math.log(60)))
        k_low = math.exp(rng.uniform(math.log(10), math.log(1e4)))
        k_high = k_low * math.exp(rng.uniform(0.01, math.log(1e4)))
        a = (t_low / k_low) ** 2
        b = beta * math.sqrt(a)
        errors.append((abs(log_strength_integral(a, b, k_low, k_high) - log_strength_reference(a, b, k_low, k_high)), beta))
    errors = np.array(errors)
    # the tables' bilinear interpolation, steepest where beta is most negative (measured max 0.031 of
    # the log, 0.0073 where beta > 0, median 2e-9)
    assert errors[:, 0].max() < 0.05
    assert errors[errors[:, 1] > 0, 0].max() < 0.01
    assert np.median(errors[:, 0]) < 1e-6
    assert log_strength_integral(0.0, 0.0, 2.0, 8.0) == pytest.approx(math.log(math.log(4.0)))  # nothing learnt: the prior


def test_the_strength_integral_holds_below_the_tables():
    """Readings far below the background a source would add to (beta = B / sqrt(A) < -30, a
    background stated too high): the integral falls with beta; it was read at the tables' edge,
    the same for every beta below -30 (off by 10 of the log at -40, 71 at -100)."""
    rng = np.random.default_rng(2)
    for _ in range(300):
        beta, t_low = -math.exp(rng.uniform(math.log(30.0), math.log(3000.0))), math.exp(rng.uniform(math.log(1e-6), math.log(60)))
        k_low = math.exp(rng.uniform(math.log(10), math.log(1e4)))
        k_high = k_low * math.exp(rng.uniform(0.01, math.log(1e4)))
        a = (t_low / k_low) ** 2
        b = beta * math.sqrt(a)
        # the reference: the integrand falls from k_low over a width 1 / (t (t - beta)) in log k, quad told so
        low, width = math.log(k_low), 1.0 / (t_low * (t_low - beta))
        high = min(math.log(k_high), low + 80.0 * width)
        exponent = lambda u: -0.5 * (a * math.exp(2 * u) - 2 * b * math.exp(u))  # noqa: E731 (in u = log k)
        top = exponent(low)
        inner = [low + f * width for f in (0.1, 1.0, 5.0, 20.0) if low + f * width < high]
        reference = top + math.log(integrate.quad(lambda u: math.exp(exponent(u) - top), low, high, points=inner or None,
                                                  limit=500, epsabs=0.0, epsrel=1e-12)[0])
        assert log_strength_integral(a, b, k_low, k_high) == pytest.approx(reference, rel=1e-6, abs=1e-3), \
            (beta, t_low, k_low, k_high)
    values = [log_strength_integral(1.0, beta, 1.0, 10.0) for beta in (-29.0, -31.0, -40.0, -100.0)]
    assert np.all(np.diff(values) < -0.9)  # falling by about |d beta| k_low


# -- batches ------------------------------------------------------------------------------------------------------


def test_a_batch_equals_its_problems_one_by_one():
    fl = synthetic_flights(12, 3, n_readings=10)
    readings = fl.readings.copy()
    for f in range(12):
        readings[f, 10 - f % 5:] = np.nan  # 5 to 10 readings each
    arena = np.tile(ARENA_ROW, (12, 1))
    arena[5] = [-6.0, 12.0, 11.0]
    batch = estimate_sources(fl.positions, readings, background=fl.background, obstacles=fl.obstacles, arena=arena,
                             path_rows=fl.paths, strength_range=(300.0, 5.0e4))
    assert batch.position.shape == (12, 2) and batch.covariance.shape == (12, 2, 2)
    for f in range(12):
        single = estimate_source(fl.positions[f], readings[f], background=fl.background[f], obstacles=fl.obstacles[f],
                                 arena=arena[f], path_rows=fl.paths[f], strength_range=(300.0, 5.0e4))
        assert_same(batch[f], single)
    # shared obstacles [K, 4] broadcast to every problem
    shared = estimate_sources(fl.positions[:3], readings[:3], background=fl.background[:3], obstacles=fl.obstacles[0],
                              path_rows=fl.paths[:3], strength_range=(300.0, 5.0e4))
    assert_same(shared[0], batch[0])


def test_a_large_batch_runs_in_parallel_and_equals_the_serial_run(monkeypatch):
    from drone_rad_env import parallel

    if not parallel.parallel_is_safe():
        pytest.skip("numba's threading layer here cannot run the parallel kernel from several threads")
    n = parallel.PARALLEL_BATCH
    fl = synthetic_flights(n, 4, n_readings=6)
    kwargs = dict(background=fl.background, obstacles=fl.obstacles, path_rows=fl.paths, strength_range=(300.0, 5.0e4))
    calls = []
    for name in ("_estimate_parallel", "_estimate_serial"):
        kernel = getattr(belief, name)
        monkeypatch.setattr(belief, name, lambda *args, kernel=kernel, name=name: (calls.append(name), kernel(*args)))
    batched = estimate_sources(fl.positions, fl.readings, **kwargs)
    monkeypatch.setattr(belief, "PARALLEL_BATCH", n + 1)
    serial = estimate_sources(fl.positions, fl.readings, **kwargs)
    assert calls == ["_estimate_parallel", "_estimate_serial"]
    for f in range(n):
        assert_same(batched[f], serial[f])


def test_a_forked_child_estimates_after_its_parent_ran_the_parallel_build():
    # GNU OpenMP terminates a child forked from a process that used it; the child runs the serial build
    import multiprocessing

    from drone_rad_env import parallel

    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("no fork on this platform")
    n = parallel.PARALLEL_BATCH
    fl = synthetic_flights(n, 5, n_readings=5)
    kwargs = dict(background=fl.background, obstacles=fl.obstacles, path_rows=fl.paths, strength_range=(300.0, 5.0e4))
    expected = estimate_sources(fl.positions, fl.readings, **kwargs).position
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    child = context.Process(target=_estimate_into, args=(queue, fl, kwargs))
    child.start()
    child.join(timeout=120)
    assert child.exitcode == 0
    np.testing.assert_array_equal(queue.get(timeout=5), expected)


def _estimate_into(queue, fl, kwargs):
    queue.put(estimate_sources(fl.positions, fl.readings, **kwargs).position)


def test_an_empty_obstacle_list_means_no_obstacles_and_a_batch_of_tables_must_match_the_problems():
    plain = estimate_source(POINTS, READINGS, background=30.0)
    np.testing.assert_array_equal(estimate_source(POINTS, READINGS, background=30.0, obstacles=[]).position, plain.position)
    with pytest.raises(ValueError, match=r"one \[K, 4\] table per problem \(2\), got 3"):
        estimate_sources(np.stack([POINTS, POINTS]), np.stack([READINGS, READINGS]), background=30.0,
                         obstacles=np.zeros((3, 1, 4)))


@pytest.mark.parametrize("seed", [13, 14, 15])
def test_a_sharp_posterior_is_as_sharp_on_cells_of_unequal_sides(seed):
    """A fit narrower than half a cell's longer side is the Laplace mode, not the cells' blur: on
    cells 1.9 m x 0.08 m (and 0.06 m x 2.5 m) a 0.05 m posterior was judged by the shorter side,
    left to the cells, and reported 11-15 times too wide."""
    rng = np.random.default_rng(seed)
    points = rng.uniform([-5, 0], [10, 10], (10, 2))
    readings = rng.poisson(dose_rate(points, [4.1, 6.3], 2e4)).astype(float)
    square = estimate_source(points, readings, settings=BeliefSettings(grid=(30, 20)))
    assert square.credible_radius < 0.2
    for grid in [(8, 120), (256, 4), (60, 10)]:
        unequal = estimate_source(points, readings, settings=BeliefSettings(grid=grid))
        assert unequal.credible_radius == pytest.approx(square.credible_radius, rel=0.1), grid
        np.testing.assert_allclose(unequal.position, square.position, atol=1e-4)


def test_a_cell_s_share_of_the_prior_is_the_same_alone_and_in_its_grid():
    """``prior_share`` of one cell (every excluded disc tested) equals the grid's share of it (a row
    at a time, only the discs that reach the row), on drawn-scene priors with obstacles; shares lie
    in [0, 1] and are strictly between on cells the support's edge crosses only."""
    rng = np.random.default_rng(11)
    nx, ny = BeliefSettings().grid
    hx, hy = (ARENA_ROW[1] - ARENA_ROW[0]) / nx, ARENA_ROW[2] / ny
    for _ in range(4):
        obstacles = np.column_stack([rng.uniform(-4, 9, 3), rng.uniform(1, 9, 3), rng.uniform(0.3, 1.5, 3), np.zeros(3)])
        params = belief.params_rows(ARENA_ROW, (5e3, 5e4), 30.0, 1.0, True, BeliefSettings())[0]
        params[belief.PRIOR_MARGIN:] = [1.0, rng.uniform(-4, 9), rng.uniform(1, 9), 4.0, 1.0]
        prior = np.zeros((ny, nx))
        belief.clear_cells(np.zeros((belief.CELL_SUMS, ny, nx)), prior, params, obstacles)
        alone = np.array([[belief.prior_share(ARENA_ROW[0] + ix * hx, ARENA_ROW[0] + (ix + 1) * hx, iy * hy, (iy + 1) * hy,
                                              params, obstacles) for ix in range(nx)] for iy in range(ny)])
        np.testing.assert_array_equal(prior, alone)
        assert np.all((prior >= 0) & (prior <= 1)) and np.any((prior > 0) & (prior < 1))
