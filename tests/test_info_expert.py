"""baselines.info_expert: the information gain, the information-seeking expert and the oracle."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from baselines import ILQRExpert, ILQRSettings, InfoExpert, OracleExpert
from baselines.info_expert import expected_spread, information_gain
from helpers import run_batch


def test_information_gain_is_zero_when_every_cell_predicts_alike_and_the_entropy_when_all_differ():
    log_mass = np.log(np.array([0.5, 0.25, 0.25]))
    same = information_gain(log_mass, np.full((1, 3), 100.0))
    np.testing.assert_allclose(same, 0.0, atol=1e-12)
    apart = information_gain(log_mass, np.array([[10.0, 1000.0, 100000.0]]))  # far apart in every reading's noise
    entropy = -(np.exp(log_mass) * log_mass).sum()
    np.testing.assert_allclose(apart, entropy, rtol=1e-6)
    between = information_gain(log_mass, np.array([[100.0, 110.0, 121.0]]))  # within a few sigma: partial
    assert 0.0 < between[0] < entropy


def test_expected_spread_is_the_priors_when_every_cell_predicts_alike_and_zero_when_all_differ():
    log_mass = np.log(np.array([0.5, 0.25, 0.25]))
    points = np.array([[10.0, 4.0], [12.0, 4.0], [10.0, 7.0]])  # far from the origin: no cancellation
    p = np.exp(log_mass)
    prior = np.sqrt((p * ((points - p @ points) ** 2).sum(axis=1)).sum())
    np.testing.assert_allclose(expected_spread(log_mass, np.full((1, 3), 100.0), points), prior, rtol=1e-12)
    np.testing.assert_allclose(expected_spread(log_mass, np.array([[10.0, 1000.0, 100000.0]]), points), 0.0, atol=1e-9)
    # cells 1 and 2 alike, cell 0 apart: what is left is the spread between 1 and 2, weighed by their mass
    split = expected_spread(log_mass, np.array([[10.0, 100000.0, 100000.0]]), points)
    pair = np.hypot(*(points[1] - points[2])) / 2  # two equal masses: each at half their distance from the mean
    np.testing.assert_allclose(split, np.sqrt(0.5 * pair**2), rtol=1e-9)
    between = expected_spread(log_mass, np.array([[100.0, 110.0, 121.0]]), points)
    assert 0.0 < between[0] < prior


def test_expected_spread_matches_the_spread_of_exact_posteriors_of_sampled_readings():
    """From readings that leave the cells all blurred, partly told apart, or told apart, the
    estimate is within a quarter (and 0.1 m) of the mean spread of the exact Poisson posteriors."""
    for seed in range(3):
        rng = np.random.default_rng(seed)
        points = rng.uniform(0, 10, size=(12, 2))
        p = rng.dirichlet(np.ones(12))
        for ratio in (1.1, 1.3, 1.6, 2.0):  # the counts' growth from one cell to the next
            counts = 50.0 * ratio ** np.arange(12.0)
            readings = rng.poisson(counts[rng.choice(12, size=20_000, p=p)])
            loglik = readings[:, None] * np.log(counts)[None] - counts[None]
            post = np.exp(loglik - loglik.max(axis=1, keepdims=True)) * p
            post /= post.sum(axis=1, keepdims=True)
            squared = ((points[None] - (post @ points)[:, None]) ** 2).sum(axis=2)
            sampled = np.sqrt((post * squared).sum(axis=1).mean())
            estimate = expected_spread(np.log(p), counts[None], points)[0]
            assert abs(estimate - sampled) <= 0.25 * sampled + 0.1, (seed, ratio, estimate, sampled)


def test_the_compiled_pass_over_pairs_equals_the_formulas_evaluated_directly():
    rng = np.random.default_rng(0)
    for _ in range(20):
        cells, candidates = rng.integers(2, 50), rng.integers(1, 35)
        log_mass = np.log(rng.dirichlet(np.ones(cells)))
        counts = rng.uniform(1, 500, size=(candidates, cells))
        points = rng.uniform(0, 20, size=(cells, 2))
        p = np.exp(log_mass)
        u = 2 * np.sqrt(counts + 0.375)
        gap = u[:, :, None] - u[:, None, :]  # [C, M, M]
        gain = -(p * np.log((p * np.exp(-gap**2 / 8)).sum(axis=2))).sum(axis=1)
        weights = p * np.exp(-gap**2 / 4)
        weights /= weights.sum(axis=2, keepdims=True)
        squared = ((points[None, None] - (weights @ points)[:, :, None]) ** 2).sum(axis=3)
        spread = np.sqrt(((weights * squared).sum(axis=2) * p).sum(axis=1))
        np.testing.assert_allclose(information_gain(log_mass, counts), gain, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(expected_spread(log_mass, counts, points), spread, rtol=1e-8, atol=1e-7)


def test_expected_spread_and_gain_refuse_what_they_cannot_weigh():
    with pytest.raises(ValueError, match="expected_counts"):
        expected_spread(np.zeros(3), np.ones((2, 4)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="points"):
        expected_spread(np.zeros(3), np.ones((2, 3)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="points"):
        expected_spread(np.zeros(2), np.ones((1, 2)), np.array([[0.0, 1.0], [np.nan, 2.0]]))
    for log_mass in (np.zeros(0), np.zeros((2, 2)), np.array([0.0, np.nan]), np.array([np.inf, 0.0]), np.full(2, -np.inf)):
        with pytest.raises(ValueError, match="log_mass"):
            information_gain(log_mass, np.ones((1, log_mass.shape[-1] if log_mass.ndim else 1)))
    for counts in (np.array([[1.0, -1.0]]), np.array([[1.0, np.nan]]), np.array([[np.inf, 1.0]])):
        with pytest.raises(ValueError, match="expected_counts"):
            information_gain(np.zeros(2), counts)


def test_cells_without_mass_change_nothing_even_where_their_weights_underflow():
    counts = np.array([[10.0, 1000.0, 5000.0]])  # readings hundreds of sigma apart: every weight underflows
    points = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
    for log_mass in (np.array([0.0, -np.inf, -np.inf]), np.array([0.0, -800.0, -900.0])):
        assert information_gain(log_mass, counts)[0] == 0.0  # one cell holds it all: nothing to learn
        assert expected_spread(log_mass, counts, points)[0] == 0.0
    two = np.array([np.log(0.5), np.log(0.5), -np.inf])
    np.testing.assert_allclose(information_gain(two, counts), np.log(2.0), rtol=1e-12)
    np.testing.assert_allclose(expected_spread(two, counts, points), 0.0, atol=1e-12)


def test_the_expert_scores_each_candidate_by_gain_progress_and_the_spread_left():
    env = gym.make("DroneRad-v7")
    shipped = InfoExpert(env)
    spread_only = InfoExpert(env, spread_weight=1e6, estimate_weight=0.0)
    gain_only = InfoExpert(env, progress_weight=0.0, estimate_weight=0.0)
    estimate_only = InfoExpert(env, progress_weight=0.0, estimate_weight=1e6)
    obs, info = env.reset(seed=3)
    torn = 0  # readings where the most informative point is not the one that leaves the least spread
    while True:
        action, _ = shipped.predict(obs)
        if info["new_reading"] and info["estimate_radius"] > shipped.tight_radius:
            frame = shipped.view.frame(obs)
            posterior = shipped.view.posterior().row(np.array([0])).row(0)
            ref = shipped.candidate_scores(0, frame, posterior)
            assert np.isfinite(ref.score).all() and len(ref.candidates) == 34
            position, estimate = frame.state[0, :2], frame.estimate[0]
            np.testing.assert_allclose(ref.toward_estimate, np.linalg.norm(estimate - position)
                                       - np.linalg.norm(ref.candidates - estimate, axis=1), rtol=1e-12, atol=1e-12)
            assert ref.mode_mass == frame.mode_mass[0] and 0.0 <= ref.mode_mass <= 1.0
            np.testing.assert_allclose(ref.score, ref.gain + 0.5 * (ref.here - ref.there - 3.0 * ref.spread)
                                       + 1.0 * ref.mode_mass * ref.toward_estimate, rtol=1e-12)
            if ref.mode_mass > 1e-3:  # the estimate's own point is among the candidates (moved clear if needed)
                best = estimate_only.candidate_scores(0, frame, posterior)
                assert np.argmax(best.score) == np.argmax(ref.toward_estimate)
            assert np.argmax(spread_only.candidate_scores(0, frame, posterior).score) == np.argmin(ref.spread)
            assert np.argmax(gain_only.candidate_scores(0, frame, posterior).score) == np.argmax(ref.gain)
            torn += np.argmax(ref.gain) != np.argmin(ref.spread)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert torn >= 1  # so the weights decide something


def test_information_seeking_expert_measures_where_the_posterior_is_uncertain_then_chases():
    env = gym.make("DroneRad-v7")
    expert = InfoExpert(env)
    obs, info = env.reset(seed=5)
    gains, chased = [], []
    while True:
        action, _ = expert.predict(obs)
        if info["new_reading"]:
            (gains if info["estimate_radius"] > expert.tight_radius else chased).append(expert.last_gains[0])
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert info["is_success"]
    assert gains and np.isfinite(gains).all() and max(gains) > 0.05  # it chose points for what they tell
    assert all(np.isnan(g) for g in chased)  # and chased a tight posterior without weighing information


def test_leaning_toward_the_estimate_is_faster_where_the_estimate_is_right_early():
    """With noiseless readings the estimate is the source within a few readings: weighing the
    progress toward it (``estimate_weight``) reaches the source sooner than Info without it (on
    500 such scenes, 0.21 s sooner on average; here 48)."""
    leaning, causes = run_batch(InfoExpert, 48, 4_200_000, noise="none")
    without, _ = run_batch(lambda env: InfoExpert(env, estimate_weight=0.0), 48, 4_200_000, noise="none")
    assert np.isfinite(leaning).all() and np.isfinite(without).all(), list(causes)
    assert np.mean(leaning) < np.mean(without) - 0.1


@pytest.mark.parametrize("tier", ["default", "weak", "shielded", "cluttered"])
def test_information_seeking_expert_and_oracle_capture_in_every_tier(tier):
    oracle, _ = run_batch(OracleExpert, 16, 4_000_000, tier=tier)
    info, causes = run_batch(InfoExpert, 16, 4_000_000, tier=tier)
    assert np.isfinite(oracle).all()
    assert np.isfinite(info).sum() >= 15, list(causes)
    assert "collision" not in causes.tolist() and "out_of_arena" not in causes.tolist()
    shared = np.isfinite(info)
    assert np.median(info[shared]) > np.median(oracle[shared])  # nobody beats the source's position handed over


def test_oracle_reads_the_truth_with_frozen_settings_and_is_the_fastest():
    env = gym.make_vec("DroneRad-v7", num_envs=2)
    oracle = OracleExpert(env)
    frozen = ILQRSettings.preset("oracle")
    for f in dataclasses.fields(frozen):
        assert np.array_equal(getattr(oracle.settings, f.name), getattr(frozen, f.name)), f.name
    obs, _ = env.reset(seed=9)
    oracle.predict(obs)
    np.testing.assert_allclose(oracle.goal, env.unwrapped.true_source(), atol=1e-9)  # the truth, before any estimate
    oracle_times, _ = run_batch(OracleExpert, 24, 4_100_000)
    ilqr_times, _ = run_batch(ILQRExpert, 24, 4_100_000)
    shared = np.isfinite(oracle_times) & np.isfinite(ilqr_times)
    assert shared.sum() >= 22
    assert np.median(oracle_times[shared]) < np.median(ilqr_times[shared])


def test_the_oracles_loop_settings_do_not_follow_the_loops_defaults(monkeypatch):
    from baselines.ilqr_expert import ILQRExpert as ILQR
    from baselines.info_expert import ORACLE_LOOP
    from baselines.replanning import ReplanningExpert

    env = gym.make("DroneRad-v7")
    before = OracleExpert(env)
    assert {name: getattr(before, name) for name in ORACLE_LOOP} == dict(ORACLE_LOOP)
    changed = {name: value * 2 for name, value in ReplanningExpert.__init__.__kwdefaults__.items()}
    monkeypatch.setattr(ReplanningExpert.__init__, "__kwdefaults__", changed)
    monkeypatch.setattr(ILQR.__init__, "__defaults__", (None, False))
    assert ILQRExpert(env).epsilon == 2 * ORACLE_LOOP["epsilon"] and not ILQRExpert(env).detours  # the defaults moved
    oracle = OracleExpert(env)
    assert {name: getattr(oracle, name) for name in ORACLE_LOOP} == dict(ORACLE_LOOP)


_SIMD_PROBE = """
import json
from agents.evaluation import Chunk, run_chunk
from baselines import InfoExpert
runs = run_chunk(Chunk("default", {}, "Info", 1000000, 4), InfoExpert)
print(json.dumps([[r.time_s, r.path_length_m, r.final_error_m] for r in runs]))
"""


def test_infos_flights_do_not_depend_on_numpys_simd_kernels():
    """Info ranks the posterior's cells; numpy's default sort orders equal masses (common: cells
    as far from every reading) by the CPU's SIMD kernels, which made its flights differ from
    machine to machine. The same four episodes with numpy's dispatched kernels switched off
    (as on a CPU without them) fly bit for bit the same."""
    import json
    import os
    import subprocess
    import sys

    from agents.evaluation.tables import numpy_simd

    found = numpy_simd()
    if not found:
        pytest.skip("numpy dispatches to no SIMD kernels here: nothing to switch off")
    flights = []
    for disabled in (None, " ".join(found)):
        env = {**os.environ, **({"NPY_DISABLE_CPU_FEATURES": disabled} if disabled else {})}
        out = subprocess.run([sys.executable, "-c", _SIMD_PROBE], env=env, capture_output=True, text=True, check=True)
        flights.append(json.loads(out.stdout.strip().splitlines()[-1]))
    assert flights[0] == flights[1]


def test_the_expert_flies_a_collision_free_plan_where_a_guess_has_one():
    """Where the cheapest plan of the guesses collides (its obstacle penalty traded against the
    goal), the cheapest collision-free one is flown: weak seed 9,100,095 collided with the
    cheapest plan, and is captured with every flown plan free."""
    env = gym.make("DroneRad-v7", tier="weak")
    expert = InfoExpert(env)
    obs, _ = env.reset(seed=9_100_095)
    start = True
    while True:
        obs, _, terminated, truncated, info = env.step(expert.predict(obs, episode_start=np.array([start]))[0])
        start = False
        assert expert.last_results[0].collision_free
        if terminated or truncated:
            break
    assert info["cause"] == "capture"
