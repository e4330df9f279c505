"""Targets of METHOD §4 against float64 numpy references (envs/targets.py, envs/__init__.py)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import targets as T

# ----------------------------------------------------------------- independent references


def _ref_gmm(sparse):
    """The thesis GMM written out from METHOD §4, independently of envs.targets."""
    means, covs = [], []
    for k in range(6):
        means.append([5 * math.cos(math.pi * k / 3), 5 * math.sin(math.pi * k / 3)])
        phi = math.pi * k / 3 + math.pi / 4
        u = np.array([math.cos(phi), math.sin(phi)])  # major axis
        v = np.array([-math.sin(phi), math.cos(phi)])
        cov = 0.5 * np.outer(u, u) + 0.05 * np.outer(v, v)
        covs.append(cov / 25 if sparse else cov)
    return np.array(means), np.array(covs)


def _ref_gmm40():
    return np.random.default_rng(0).uniform(-40, 40, size=(40, 2)), np.tile(np.eye(2), (40, 1, 1))


REFS = {"gmm": lambda: _ref_gmm(False), "sparse_gmm": lambda: _ref_gmm(True),
        "gmm40": _ref_gmm40}


def _np_mix_logpdf(x, means, covs, alpha=1.0):
    x = np.asarray(x, np.float64)
    comps = []
    for m, c in zip(means, covs):
        c = alpha * c
        d = x - m
        d2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(c), d)
        comps.append(-0.5 * d2 - 0.5 * np.log(np.linalg.det(2 * np.pi * c)))
    comps = np.stack(comps, -1)
    mx = comps.max(-1, keepdims=True)
    return (mx + np.log(np.exp(comps - mx).sum(-1, keepdims=True)))[:, 0] - np.log(len(means))


def _np_grid(low, high, h):
    g0 = np.arange(low[0] + h / 2, high[0], h)
    g1 = np.arange(low[1] + h / 2, high[1], h)
    a, b = np.meshgrid(g0, g1, indexing="ij")
    return np.stack([a.ravel(), b.ravel()], -1)


def _np_tip(x):
    x = np.asarray(x, np.float64)
    link = 3.0 / x.shape[1]
    phi = np.cumsum(x, 1)
    return np.stack([link * np.cos(phi).sum(1), link * np.sin(phi).sum(1)], -1)


def _np_planar_reward(x, prior):
    tip = _np_tip(x)
    d2 = ((tip - np.array([2.0, 0.0])) ** 2).sum(1)
    r = -d2 / 0.2 - np.log(2 * np.pi * 0.1)
    if prior:
        var = np.array([1.0] + [0.04] * (x.shape[1] - 1))
        r += -0.5 * (x**2 / var).sum(1) - 0.5 * np.log(2 * np.pi * var).sum()
    return r


def _elbow_solutions():
    """The two exact 2-link solutions of tip = (2, 0), l = 1.5 (law of cosines)."""
    c2 = (4.0 - 2 * 1.5**2) / (2 * 1.5**2)
    sols = []
    for s in (1.0, -1.0):
        x2 = s * math.acos(c2)
        x1 = -math.atan2(1.5 * math.sin(x2), 1.5 + 1.5 * math.cos(x2))
        sols.append([x1, x2])
    return np.array(sols)


# ---------------------------------------------------------------------------- mixtures


@pytest.mark.parametrize("name", ["gmm", "sparse_gmm", "gmm40"])
def test_mixture_definition_and_box(name):
    target = envs.make_target(name)
    means, covs = REFS[name]()
    np.testing.assert_allclose(target.info["means"], means, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(target.info["covs"], covs, rtol=0, atol=1e-7)
    half = 50.0 if name == "gmm40" else 10.0
    assert target.dim == 2 and target.low.dtype == np.float32 and target.high.dtype == np.float32
    np.testing.assert_array_equal(target.low, [-half, -half])
    np.testing.assert_array_equal(target.high, [half, half])
    assert target.info["temperable"] and target.info["num_components"] == len(means)


@pytest.mark.parametrize("name", ["gmm", "sparse_gmm", "gmm40"])
def test_mixture_reward_and_log_prob_match_float64(name):
    target = envs.make_target(name)
    means, covs = REFS[name]()
    rng = np.random.default_rng(1)
    near = means[rng.integers(0, len(means), 300)] + 0.3 * rng.standard_normal((300, 2))
    far = rng.uniform(target.low, target.high, (300, 2))
    x = np.concatenate([near, far]).astype(np.float32)
    ref = _np_mix_logpdf(x, means, covs)
    for fn in (target.reward, target.log_prob):
        got = np.asarray(jax.jit(fn)(x))
        assert got.shape == (600,) and got.dtype == np.float32
        np.testing.assert_allclose(got, ref, rtol=2e-6, atol=2e-3)


@pytest.mark.parametrize("name", ["gmm", "gmm40"])  # sparse_gmm: same code, covs checked above
def test_exact_and_tempered_sampler_moments(name):
    target = envs.make_target(name, tempered_reference="components")
    means, covs = REFS[name]()
    n = 20_000
    for alpha, sampler in ((1.0, lambda k: target.sample(k, n)),
                           (0.5, lambda k: target.info["tempered_sample"](k, n, 0.5))):
        x = np.asarray(jax.jit(sampler)(jax.random.key(3)), np.float64)
        mean = means.mean(0)
        cov = alpha * covs.mean(0) + np.cov(means.T, bias=True)
        se = np.sqrt(np.diag(cov) / n)
        np.testing.assert_array_less(np.abs(x.mean(0) - mean), 5 * se)
        np.testing.assert_allclose(np.cov(x.T), cov, rtol=0.05, atol=0.05 * np.abs(cov).max())
        # every component is hit with its share 1/K
        assign = np.argmin([((x - m) ** 2).sum(1) for m in means], axis=0)
        shares = np.bincount(assign, minlength=len(means)) / n
        k = len(means)
        np.testing.assert_array_less(np.abs(shares - 1 / k), 5 * np.sqrt(1 / k / n) + 0.01)


@pytest.mark.parametrize("name,h", [("gmm", 0.02), ("gmm40", 0.1)])
def test_mixture_integrates_to_one_on_grid(name, h):
    target = envs.make_target(name)
    grid = _np_grid(target.low, target.high, h).astype(np.float32)
    lp = np.asarray(jax.jit(target.log_prob)(grid), np.float64)
    assert abs(np.exp(lp).sum() * h * h - 1.0) < 1e-4


def _mode_windows(means, half, h):
    return np.concatenate([_np_grid(m - half, m + half, h) for m in means])


def test_sparse_gmm_integrates_to_one_on_mode_windows():
    # the density is < 1e-300 outside 0.9 of each mean (minor std 0.045, major 0.14)
    target = envs.make_target("sparse_gmm")
    means, _ = REFS["sparse_gmm"]()
    pts = _mode_windows(means, 0.9, 0.004).astype(np.float32)
    lp = np.asarray(jax.jit(target.log_prob)(pts), np.float64)
    assert abs(np.exp(lp).sum() * 0.004**2 - 1.0) < 1e-4


@pytest.mark.parametrize("name", ["gmm", "sparse_gmm"])
def test_tempered_components_match_grid_normalised_power(name):
    """The separated-modes tempering is within TV 1e-3 of grid-normalised q^(1/alpha)."""
    target = envs.make_target(name)
    means, covs = REFS[name]()
    if name == "gmm":  # smallest tempered std: sqrt(0.05 * 0.3) = 0.12
        h = 0.04
        pts = _np_grid(target.low, target.high, h)
    else:  # smallest tempered std: 0.024
        h = 0.008
        pts = _mode_windows(means, 0.9, h)
    tempered = jax.jit(target.info["tempered_log_prob"])
    for alpha in (0.5, 0.3):
        power = _np_mix_logpdf(pts, means, covs) / alpha
        p = np.exp(power - power.max())
        p /= p.sum()
        q = np.exp(np.asarray(tempered(pts.astype(np.float32), alpha), np.float64)) * h * h
        assert abs(q.sum() - 1.0) < 1e-3
        assert 0.5 * np.abs(p - q).sum() < 1e-3


def test_gmm40_grid_reference_is_the_exact_tempered_target():
    target = envs.make_target("gmm40", reference_grid=256)
    means, covs = REFS["gmm40"]()
    log_prob = jax.jit(target.info["tempered_log_prob"])
    sample = jax.jit(target.info["tempered_sample"], static_argnums=1)
    h = 0.5  # an independent grid, offset from the reference grid (unit covariances)
    pts = _np_grid(target.low, target.high, h)
    for alpha in (1.0, 0.5):
        power = _np_mix_logpdf(pts, means, covs) / alpha
        q = np.exp(np.asarray(log_prob(pts.astype(np.float32), alpha), np.float64))
        # normalised, and proportional to q^(1/alpha)
        assert abs(q.sum() * h * h - 1.0) < 2e-3
        mass = q > 1e-4
        assert np.ptp(np.log(q[mass]) - power[mass]) < 1e-3
        # samples carry the moments of the grid-normalised power
        w = np.exp(power - power.max())
        w /= w.sum()
        mean = w @ pts
        cov = (pts - mean).T @ ((pts - mean) * w[:, None])
        x = np.asarray(sample(jax.random.key(5), 40_000, alpha), np.float64)
        assert np.all(np.abs(x.mean(0) - mean) < 5 * np.sqrt(np.diag(cov) / 40_000))
        np.testing.assert_allclose(np.cov(x.T), cov, rtol=0.03, atol=0.03 * np.abs(cov).max())
        assert np.all((x >= target.low) & (x <= target.high))


@pytest.mark.parametrize("name", ["gmm", "gmm40"])
def test_mixture_evaluate_on_exact_tempered_samples(name):
    target = envs.make_target(name, reference_samples=1000, reference_grid=256)
    alpha = 0.5
    # 50 samples per mode for gmm40 (threshold 25), 167 for gmm
    x = target.info["tempered_sample"](jax.random.key(7), 2000 if name == "gmm40" else 1000,
                                       alpha)
    if name == "gmm":  # the untempered mixture as the "policy": closed-form forward KL
        log_p = target.log_prob
        # KL(N(0, a S) || N(0, S)) per well-separated mode: (a - 1 - log a) * D / 2, D = 2
        kl_ref = alpha - 1 - math.log(alpha)
    else:  # the tempered target itself: forward KL 0
        log_p = lambda y: target.info["tempered_log_prob"](y, alpha)
        kl_ref = 0.0
    evaluate = jax.jit(target.evaluate, static_argnums=2)
    out = evaluate(jax.random.key(8), x, log_p, jnp.float32(alpha))
    assert set(out) == {"coverage", "coverage_of_hits", "precision", "emc", "mmd2", "forward_kl",
                        "assignment_counts"}
    counts = out.pop("assignment_counts")
    num = target.info["num_components"]
    assert counts.shape == (num,) and counts.dtype == jnp.float32
    assert all(v.shape == () and v.dtype == jnp.float32 for v in out.values())
    assert float(out["coverage"]) == 1.0 and float(out["coverage_of_hits"]) == 1.0
    assert float(jnp.sum(counts)) == pytest.approx(x.shape[0] * float(out["precision"]), abs=1e-3)
    assert abs(float(out["precision"]) - 0.99) < 0.02
    assert float(out["emc"]) > 0.97
    assert abs(float(out["mmd2"])) < 5e-3
    assert abs(float(out["forward_kl"]) - kl_ref) < 0.03
    if name == "gmm40":  # a sweep vmaps evaluate over (key, x, alpha): batched == one by one
        keys = jax.random.split(jax.random.key(10), 2)
        xs, alphas = jnp.stack([x, 1.1 * x]), jnp.array([0.5, 1.0], jnp.float32)
        batched = jax.jit(jax.vmap(lambda k, y, a: target.evaluate(k, y, log_p, a)))(
            keys, xs, alphas)
        # On a GPU the batched and the single program are compiled apart and XLA may pick other
        # kernels for them: forward_kl differed by 4.8e-4 (1.8e-3 relative) on an H200, jax 0.11.
        tol = dict(rtol=1e-5, atol=1e-6) if jax.default_backend() == "cpu" else dict(rtol=5e-3, atol=1e-3)
        for i in range(2):
            single = evaluate(keys[i], xs[i], log_p, alphas[i])
            for key, value in single.items():
                np.testing.assert_allclose(batched[key][i], value, **tol)


# ------------------------------------------------------------------------------ planar


def test_planar_tip_by_hand():
    tip = jax.jit(T.planar_tip)
    x2 = np.array([[0, 0], [math.pi / 2, 0], [0, math.pi / 2], [math.pi, math.pi],
                   [math.pi / 2, math.pi / 2]], np.float32)
    np.testing.assert_allclose(tip(x2), [[3, 0], [0, 3], [1.5, 1.5], [0, 0], [-1.5, 1.5]],
                               atol=1e-5)
    x3 = np.array([[0, math.pi / 2, math.pi / 2]], np.float32)  # three links of length 1
    np.testing.assert_allclose(tip(x3), [[0, 1]], atol=1e-5)
    np.testing.assert_allclose(tip(_elbow_solutions().astype(np.float32)), [[2, 0], [2, 0]],
                               atol=1e-5)


@pytest.mark.parametrize("n_links,prior", [(2, False), (2, True), (7, False), (7, True)])
def test_planar_reward_matches_float64(n_links, prior):
    target = envs.make_target("planar", n_links=n_links, prior=prior)
    assert target.dim == n_links and target.log_prob is None and target.sample is None
    np.testing.assert_allclose(target.high, np.full(n_links, np.pi, np.float32))
    np.testing.assert_array_equal(target.low, -target.high)
    x = np.random.default_rng(2).uniform(-np.pi, np.pi, (500, n_links)).astype(np.float32)
    got = np.asarray(jax.jit(target.reward)(x))
    np.testing.assert_allclose(got, _np_planar_reward(x, prior), rtol=1e-5, atol=1e-4)
    # the maximum of the likelihood sits on the two elbow solutions
    if n_links == 2 and not prior:
        np.testing.assert_allclose(target.reward(_elbow_solutions().astype(np.float32)),
                                   [-math.log(2 * math.pi * 0.1)] * 2, atol=1e-5)


def test_planar_exact_success_rate_grid_and_monte_carlo():
    rate = jax.jit(T.planar_exact_success_rate, static_argnums=(1, 2))
    for prior in (False, True):
        refs = T.planar_exact_success_rate_np([0.5, 1.0], n_grid=1536, prior=prior)
        for alpha, ref in zip((0.5, 1.0), refs):
            assert abs(float(rate(alpha, 1024, prior)) - ref) < 1e-3
    # vmapped over alpha equals one by one
    alphas = jnp.array([0.5, 0.7, 1.0])
    batched = jax.jit(jax.vmap(lambda a: T.planar_exact_success_rate(a, 256)))(alphas)
    single = [float(T.planar_exact_success_rate(a, 256)) for a in alphas]
    np.testing.assert_allclose(batched, single, rtol=1e-5)
    # independent check: self-normalised importance sampling from the uniform box, alpha = 1
    rng = np.random.default_rng(4)
    x = rng.uniform(-np.pi, np.pi, (400_000, 2))
    w = np.exp(_np_planar_reward(x, False))
    hit = np.linalg.norm(_np_tip(x) - [2, 0], axis=1) < 0.3
    est = (w * hit).sum() / w.sum()
    se = np.sqrt(np.sum(w**2 * (hit - est) ** 2)) / w.sum()
    assert abs(float(rate(1.0, 1024, False)) - est) < 4 * se


def test_planar_exact_entropy_grid_and_monte_carlo():
    # uniform limit: alpha -> infinity flattens q~^(1/alpha) to the uniform on the box
    assert abs(T.planar_exact_entropy_np(1e6, 256) - math.log(4 * math.pi**2)) < 1e-6
    # grid converged; sharper at alpha = 0.5 than at 1
    coarse, fine = T.planar_exact_entropy_np([0.5, 1.0], 1024), T.planar_exact_entropy_np([0.5, 1.0], 2048)
    np.testing.assert_allclose(coarse, fine, atol=1e-4)
    assert fine[0] < fine[1]
    # independent check: H = -E_p[log p] by self-normalised importance sampling from the
    # uniform box, with log Z from the same samples and this file's own reward
    x = np.random.default_rng(5).uniform(-np.pi, np.pi, (400_000, 2))
    r = _np_planar_reward(x, False)
    for alpha, grid in zip((0.5, 1.0), fine):
        logq = r / alpha
        w = np.exp(logq - logq.max())
        neg_logp = -(logq - (np.log(w.mean()) + logq.max() + math.log(4 * math.pi**2)))
        est = (w * neg_logp).sum() / w.sum()
        se = np.sqrt(np.sum(w**2 * (neg_logp - est) ** 2)) / w.sum()
        assert abs(grid - est) < 4 * se + 0.01


def test_planar_evaluate_on_hand_made_samples():
    target = envs.make_target("planar", reference_grid=256)
    evaluate = jax.jit(target.evaluate, static_argnums=2)
    sols = _elbow_solutions().astype(np.float32)  # [x2 > 0, x2 < 0]
    x = np.concatenate([np.repeat(sols[:1], 30, 0), np.repeat(sols[1:], 10, 0),
                        np.zeros((40, 2), np.float32)])  # tip (3, 0): a miss
    out = evaluate(jax.random.key(0), x, None, jnp.float32(0.5))
    assert set(out) == {"success_rate", "target_success_rate", "branch_share_pos"}
    assert float(out["success_rate"]) == 0.5
    assert float(out["branch_share_pos"]) == 0.75
    assert abs(float(out["target_success_rate"])
               - T.planar_exact_success_rate_np(0.5, 1024)) < 2e-3
    out = evaluate(jax.random.key(0), np.zeros((8, 2), np.float32), None, 0.5)
    assert float(out["success_rate"]) == 0.0 and math.isnan(float(out["branch_share_pos"]))
    # 7 links: the MCMC table, NaN for an alpha it does not hold
    assert {(p, a) for p in (False, True) for a in (0.5, 1.0)} <= set(T.PLANAR7_REFERENCE)
    x7 = np.zeros((4, 7), np.float32)
    for prior in (False, True):
        ev7 = jax.jit(envs.make_target("planar", n_links=7, prior=prior).evaluate,
                      static_argnums=2)
        assert set(ev7(jax.random.key(0), x7, None, 0.5)) == {"success_rate",
                                                              "target_success_rate"}
        for alpha in (0.5, 1.0):
            got = float(ev7(jax.random.key(0), x7, None, alpha)["target_success_rate"])
            np.testing.assert_allclose(got, T.PLANAR7_REFERENCE[(prior, alpha)][0], rtol=1e-6)
        assert math.isnan(float(ev7(jax.random.key(0), x7, None, 0.123)["target_success_rate"]))


# ---------------------------------------------------------------------------- registry


def test_registry_names_and_errors():
    assert envs.TARGET_NAMES == ("gmm", "sparse_gmm", "gmm40", "planar", "planar_vips", "gmm_rot", "grasp3",
                                 "grasp7", "grasp7_pose", "grasp3_pose")
    assert envs.CONTEXTUAL_TARGET_NAMES == ("gmm_rot", "grasp7_pose", "grasp3_pose")
    with pytest.raises(ValueError, match="valid names: gmm, sparse_gmm"):
        envs.make_target("gmm8")
    with pytest.raises(ValueError, match="n_link"):
        envs.make_target("planar", n_link=7)
    with pytest.raises(ValueError, match="n_links"):
        envs.make_target("planar", n_links=0)
    with pytest.raises(ValueError, match="tempered_reference"):
        envs.make_target("gmm", tempered_reference="exact")
    with pytest.raises(ValueError, match="reference_samples"):
        envs.make_target("gmm40", reference_samples=1)
    for name in ("gmm", "sparse_gmm", "gmm40", "planar"):
        target = envs.make_target(name)
        assert isinstance(target, envs.Target) and target.name == name


# ---------------------------------------------------------------------- MCMC reference


def test_mcmc_and_importance_references_match_the_grid_on_two_links():
    from envs import mcmc_reference as M

    exact = T.planar_exact_success_rate_np(0.5, 1024)
    res = M.run_mcmc(jax.random.key(0), alpha=0.5, n_links=2, prior=False, chains=128,
                     warmup=400, steps=1200, init_proposals=1 << 14)
    assert abs(res.rate - exact) < 4 * res.stderr + 2e-3
    assert 0.15 < res.accept < 0.35 and res.rhat["success"] < 1.05
    assert abs(res.branch_share_pos - 0.5) < 0.1
    imp = M.run_importance(jax.random.key(1), alpha=0.5, n_links=2, prior=False,
                           samples=1 << 17, batch=1 << 17)
    assert abs(imp.rate - exact) < 4 * imp.stderr
    with pytest.raises(ValueError, match="alpha"):
        M.run_mcmc(jax.random.key(0), alpha=0.0)

