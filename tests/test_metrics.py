"""Yardsticks of METHOD §6 (flowps_jax/metrics.py) on hand-made samples with known answers."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flowps_jax import metrics

# Four well-separated 2-D components with different, full covariances.
MEANS = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]], np.float32)
COVS = np.array([[[1.0, 0.3], [0.3, 0.5]], [[0.2, 0.0], [0.0, 0.2]],
                 [[2.0, -0.5], [-0.5, 1.0]], [[0.5, 0.0], [0.0, 1.5]]], np.float32)
PRECS = np.linalg.inv(COVS.astype(np.float64)).astype(np.float32)


def _exact_samples(n, seed=0):
    rng = np.random.default_rng(seed)
    comp = rng.integers(0, 4, n)
    chol = np.linalg.cholesky(COVS.astype(np.float64))
    eps = rng.standard_normal((n, 2))
    return (MEANS[comp] + np.einsum("nij,nj->ni", chol[comp], eps)).astype(np.float32), comp


yardsticks = jax.jit(metrics.mixture_yardsticks)


def test_chi2_radius():
    # chi^2_2 CDF is 1 - exp(-r/2): the 99% point is -2 ln 0.01
    assert abs(metrics.CHI2_2D_99 - 9.2103) < 1e-4
    assert abs(1 - math.exp(-metrics.CHI2_2D_99 / 2) - 0.99) < 1e-12


def test_mahalanobis_and_assignment_against_numpy():
    x, _ = _exact_samples(300)
    x = np.concatenate([x, [[5.0, 5.0], [100.0, -3.0]]]).astype(np.float32)
    d2 = np.asarray(jax.jit(metrics.mahalanobis_sq)(x, MEANS, PRECS))
    diff = x[:, None, :].astype(np.float64) - MEANS[None]
    ref = np.einsum("nki,kij,nkj->nk", diff, np.linalg.inv(COVS.astype(np.float64)), diff)
    np.testing.assert_allclose(d2, ref, rtol=1e-5, atol=1e-5)
    assign = np.asarray(jax.jit(metrics.assign_components)(x, MEANS, PRECS))
    expect = np.where(ref.min(1) < 9.2103404, ref.argmin(1), -1)
    np.testing.assert_array_equal(assign, expect)
    assert assign[-1] == -1 and assign[-2] == -1 and assign.dtype == np.int32


def test_all_samples_at_one_mean():
    x = np.repeat(MEANS[2:3], 500, 0)
    out = yardsticks(x, MEANS, PRECS)
    assert float(out["coverage"]) == 0.25
    assert float(out["precision"]) == 1.0
    assert float(out["emc"]) == 0.0


def test_exact_samples():
    x, _ = _exact_samples(8000, seed=1)
    out = yardsticks(x, MEANS, PRECS)
    assert float(out["coverage"]) == 1.0
    # P(d^2 < 9.21) = 0.99 exactly per component: binomial standard error 0.0011
    assert abs(float(out["precision"]) - 0.99) < 0.005
    assert float(out["emc"]) > 0.999


def test_shifted_samples():
    x, _ = _exact_samples(1000, seed=2)
    out = yardsticks(x + np.float32(50.0), MEANS, PRECS)
    assert float(out["precision"]) == 0.0
    assert float(out["coverage"]) == 0.0
    assert float(out["emc"]) == 0.0


def test_coverage_and_emc_on_hand_made_histograms():
    cov, hits, emc = jax.jit(metrics.coverage), jax.jit(metrics.coverage_of_hits), jax.jit(metrics.emc)
    # half the hits in each of two of four components: EMC = log 2 / log 4
    counts = jnp.array([5.0, 5.0, 0.0, 0.0])
    assert float(cov(counts, 10)) == 0.5 and float(hits(counts)) == 0.5
    assert abs(float(emc(counts)) - 0.5) < 1e-6
    # the same hits among 100 samples (90 misses): threshold 100 / 8 = 12.5, nothing covered
    assert float(cov(counts, 100)) == 0.0 and float(hits(counts)) == 0.5
    # threshold total / (2K) = 21 / 8 = 2.625: counts 10, 10 pass, 1 and 0 fail
    counts = jnp.array([10.0, 10.0, 1.0, 0.0])
    assert float(hits(counts)) == 0.5 and float(cov(counts, 21)) == 0.5
    assert float(cov(counts, 80)) == 0.5 and float(cov(counts, 81)) == 0.0  # threshold 10 / 10.125
    p = np.array([10, 10, 1]) / 21
    assert abs(float(emc(counts)) + (p * np.log(p)).sum() / np.log(4)) < 1e-6
    # exactly at the threshold counts as covered: 3 of 12 total, K = 2 -> threshold 3
    assert float(hits(jnp.array([9.0, 3.0]))) == 1.0 and float(cov(jnp.array([9.0, 3.0]), 12)) == 1.0
    assert float(hits(jnp.zeros(3))) == 0.0 and float(cov(jnp.zeros(3), 0)) == 0.0
    assert float(emc(jnp.zeros(3))) == 0.0
    with pytest.raises(ValueError, match="2 components"):
        metrics.emc(jnp.ones(1))


def _gmm():
    import envs

    target = envs.make_target("gmm", reference_samples=500)
    means = np.asarray(target.info["means"], np.float32)
    precs = np.linalg.inv(np.asarray(target.info["covs"], np.float64)).astype(np.float32)
    return target, means, precs


def test_uniform_policy_on_gmm_covers_nothing():
    """METHOD §6: misses count in s, so a policy spread over the box covers 0 of 6.

    The earlier rule, relative to the hits, gives it 1.0 (each mode holds about 1/6 of the
    few hits)."""
    target, _, _ = _gmm()
    x = jax.random.uniform(jax.random.key(0), (6000, 2), minval=target.low, maxval=target.high)
    log_u = -float(np.log(np.prod(target.high - target.low)))
    out = jax.jit(target.evaluate, static_argnums=2)(jax.random.key(1), x, lambda y: jnp.full(y.shape[:1], log_u), 0.5)
    counts = np.asarray(out["assignment_counts"])
    assert counts.shape == (6,) and 0 < counts.sum() < 0.1 * 6000
    assert float(out["coverage"]) == 0.0
    assert float(out["coverage_of_hits"]) == 1.0
    assert abs(float(out["precision"]) - counts.sum() / 6000) < 1e-7


def _at_means(means, per_mode, misses):
    """per_mode[k] samples exactly at mean k, then ``misses`` samples far outside every mode."""
    x = np.concatenate([np.repeat(means[k:k + 1], n, 0) for k, n in enumerate(per_mode)]
                       + [np.full((misses, 2), 50.0, np.float32)])
    return x.astype(np.float32)


def test_coverage_with_every_mode_at_its_fair_share_and_at_the_threshold():
    _, means, precs = _gmm()
    # every mode at exactly 1/K of the samples: 6 of 6, precision 1
    out = yardsticks(_at_means(means, [100] * 6, 0), means, precs / 0.5)
    assert float(out["coverage"]) == 1.0 and float(out["precision"]) == 1.0
    np.testing.assert_array_equal(np.asarray(out["assignment_counts"]), [100.0] * 6)
    # s = 1200, threshold s / (2K) = 100: a mode with 100 is covered, one with 99 is not;
    # 320 misses, which the earlier rule ignores (its threshold is 880 / 12 = 73.3)
    per_mode = [100, 99, 200, 200, 140, 141]
    x = _at_means(means, per_mode, 1200 - sum(per_mode))
    out = yardsticks(x, means, precs / 0.5)
    np.testing.assert_array_equal(np.asarray(out["assignment_counts"]), per_mode)
    assert float(out["coverage"]) == pytest.approx(5 / 6, abs=1e-7)
    assert float(out["coverage_of_hits"]) == 1.0
    # one sample fewer anywhere lowers the threshold below 99.5: every mode covered
    out = yardsticks(x[:-1], means, precs / 0.5)
    assert float(out["coverage"]) == pytest.approx(5 / 6, abs=1e-7)  # 99 < 1199 / 12 = 99.92
    out = yardsticks(x[:-13], means, precs / 0.5)
    assert float(out["coverage"]) == 1.0  # 99 >= 1187 / 12 = 98.92
    # traced s: coverage under vmap and jit agrees with the static one
    counts = jnp.asarray(per_mode, jnp.float32)
    batched = jax.jit(jax.vmap(metrics.coverage, (None, 0)))(counts, jnp.array([1200.0, 1188.0, 1189.0]))
    np.testing.assert_allclose(np.asarray(batched), [5 / 6, 1.0, 5 / 6], atol=1e-7)


def _np_mmd2_unbiased(x, y, h):
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    k = lambda a, b: np.exp(-((a[:, None] - b[None]) ** 2).sum(-1) / (2 * h * h))
    n, m = len(x), len(y)
    kxx, kyy = k(x, x), k(y, y)
    sxx = (kxx.sum() - np.trace(kxx)) / (n * (n - 1))
    syy = (kyy.sum() - np.trace(kyy)) / (m * (m - 1))
    return sxx + syy - 2 * k(x, y).mean()


def test_mmd2_against_numpy_and_known_answers():
    x, _ = _exact_samples(400, seed=3)
    y, _ = _exact_samples(300, seed=4)
    mmd = jax.jit(metrics.mmd2_rbf)
    np.testing.assert_allclose(float(mmd(x, y, 2.0)), _np_mmd2_unbiased(x, y, 2.0), atol=1e-5)
    # median heuristic: cross distances of the disjoint halves (x[:100], y[:100]) and
    # (x[100:200], y[100:200]) with max_points = 400
    h = float(jax.jit(metrics.median_bandwidth, static_argnums=2)(x, y, 400))
    a = np.concatenate([x[:100], y[:100]]).astype(np.float64)
    b = np.concatenate([x[100:200], y[100:200]]).astype(np.float64)
    h_ref = np.median(np.linalg.norm(a[:, None] - b[None], axis=-1))
    assert abs(h - h_ref) < 1e-4 * h_ref
    # same distribution: ~0 (unbiased); a shifted one: clearly positive
    x2, _ = _exact_samples(1000, seed=5)
    y2, _ = _exact_samples(1000, seed=6)
    same = float(mmd(x2, y2))
    moved = float(mmd(x2, y2 + np.float32([3.0, 0.0])))
    assert abs(same) < 2e-3 and moved > 0.02
    # a lost mode: samples of three of the four components only
    x3, comp = _exact_samples(2000, seed=7)
    assert float(mmd(x3[comp != 0][:1000], y2)) > 10 * abs(same)
    with pytest.raises(ValueError, match=">= 2 samples"):
        metrics.mmd2_rbf(x[:1], y)


def test_forward_kl_closed_form():
    # KL(N(0, 1) || N(1, 2^2)) = log 2 + (1 + 1) / (2 * 4) - 1/2
    y = jax.random.normal(jax.random.key(0), (50_000,))
    log_q = -0.5 * y**2 - 0.5 * math.log(2 * math.pi)
    log_p = -0.5 * ((y - 1) / 2) ** 2 - math.log(2) - 0.5 * math.log(2 * math.pi)
    kl = float(jax.jit(metrics.forward_kl)(log_q, log_p))
    assert abs(kl - (math.log(2) + 0.25 - 0.5)) < 0.01


def test_success_and_branch_shares():
    success = jnp.array([True, True, True, False, True, False])
    branch = jnp.array([True, False, True, True, False, False])
    assert abs(float(jax.jit(metrics.success_rate)(success)) - 4 / 6) < 1e-7
    assert float(jax.jit(metrics.branch_share)(success, branch)) == 0.5
    assert math.isnan(float(metrics.branch_share(jnp.zeros(3, bool), jnp.ones(3, bool))))
