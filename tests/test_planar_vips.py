"""``planar_vips`` (envs/planar_vips.py) against float64 numpy and hand-made configurations."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import envs
from envs import planar_vips as V

GOALS4 = np.array([[7.0, 0.0], [-7.0, 0.0], [0.0, 7.0], [0.0, -7.0]])


def _np_reward(x, goals):
    """log N(x; 0, diag(1, 0.04, ...)) + log mean_k N(tip; g_k, 1e-4 I), float64, written out."""
    x = np.asarray(x, np.float64)
    n = x.shape[1]
    var = np.array([1.0] + [0.04] * (n - 1))
    log_prior = stats.multivariate_normal(np.zeros(n), np.diag(var)).logpdf(x)
    phi = np.cumsum(x, 1)
    tip = np.stack([np.cos(phi).sum(1), np.sin(phi).sum(1)], -1)
    comps = np.stack([stats.multivariate_normal(g, 1e-4 * np.eye(2)).logpdf(tip) for g in goals], -1)
    return log_prior + np.logaddexp.reduce(comps, axis=-1) - math.log(len(goals))


def _reaching(n=10):
    """n/2 links at angle a, n/2 at -a: tip (n cos a, 0) = (7, 0) for cos a = 7/n (n even)."""
    a = math.acos(7.0 / n)
    x = np.zeros(n)
    x[0], x[n // 2] = a, -2 * a
    return x


@pytest.mark.parametrize("n_links,goals", [(10, "four"), (10, "one"), (20, "four")])
def test_reward_matches_float64(n_links, goals):
    target = envs.make_target("planar_vips", n_links=n_links, goals=goals)
    g = GOALS4 if goals == "four" else GOALS4[:1]
    assert target.dim == n_links and target.name == "planar_vips"
    np.testing.assert_allclose(target.high, 6 * np.array([1.0] + [0.2] * (n_links - 1)), rtol=1e-6)
    np.testing.assert_array_equal(target.low, -target.high)
    rng = np.random.default_rng(0)
    std = np.array([1.0] + [0.2] * (n_links - 1))
    far = rng.normal(size=(300, n_links)) * std  # tips anywhere: rewards down to ~ -1e6
    base = np.stack([_reaching(n=n_links)] * 200)
    near = base + rng.normal(size=base.shape) * 3e-3  # tips within ~0.05 of (7, 0)
    x = np.concatenate([far, near]).astype(np.float32)
    got = np.asarray(jax.jit(target.reward)(x), np.float64)
    want = _np_reward(x, g)
    np.testing.assert_allclose(got[:300], want[:300], rtol=1e-6)  # float32 round-off at |r| ~ 1e5
    np.testing.assert_allclose(got[300:], want[300:], rtol=2e-5, atol=2e-3)


def test_tip_by_hand():
    tip = jax.jit(V.vips_tip)
    x = np.zeros((5, 10), np.float32)
    x[1, 0] = math.pi / 2  # the whole arm up: (0, 10)
    x[2, 1] = math.pi / 2  # the first link along x, the other nine up: (1, 9)
    x[3, 5] = math.pi  # folded back at joint 6: (0, 0)
    x[4] = _reaching()
    np.testing.assert_allclose(tip(x), [[10, 0], [0, 10], [1, 9], [0, 0], [7, 0]], atol=2e-5)
    # at the reaching configuration the likelihood is at its peak: the reward is the prior plus
    # log N(0; 0, 1e-4 I) - log 4
    x0 = _reaching()
    prior = stats.norm(0, 1).logpdf(x0[0]) + stats.norm(0, 0.2).logpdf(x0[1:]).sum()
    want = prior - math.log(2 * math.pi * 1e-4) - math.log(4)
    got = float(envs.make_target("planar_vips").reward(x0[None].astype(np.float32))[0])
    assert abs(got - want) < 1e-4


def test_prior_mass_outside_the_box():
    assert abs(V.prior_mass_outside(10) - (1 - (1 - 2 * stats.norm.sf(6)) ** 10)) < 1e-12
    assert 1.9e-8 < V.prior_mass_outside(10) < 2.0e-8


def test_evaluate_on_hand_made_samples():
    target = envs.make_target("planar_vips")
    evaluate = jax.jit(target.evaluate, static_argnums=2)
    reach = _reaching().astype(np.float32)
    up = reach.copy()
    up[0] += math.pi / 2  # the same arm rotated: tip (0, 7)
    x = np.concatenate([np.repeat(reach[None], 30, 0), np.repeat(up[None], 10, 0),
                        np.zeros((40, 10), np.float32)])  # tip (10, 0): 3 from (7, 0)
    out = evaluate(jax.random.key(0), x, None, jnp.float32(0.5))
    assert float(out["near_goal_share"]) == 0.5
    np.testing.assert_allclose(out["goal_shares"], [0.375, 0.0, 0.125, 0.0])
    # the straight arms (tip (10, 0), 3 away) head for (7, 0) too
    np.testing.assert_allclose(out["nearest_goal_shares"], [0.875, 0.0, 0.125, 0.0])
    assert float(out["goals_covered"]) == 2.0  # 30 and 10 of 80 reach 80 / 8
    assert abs(float(out["tip_distance_median"]) - 1.5) < 1e-5
    assert math.isnan(float(out["mmd2"]))  # the reference is the posterior itself, alpha = 1
    one = jax.jit(envs.make_target("planar_vips", goals="one").evaluate, static_argnums=2)(
        jax.random.key(0), x, None, 1.0)
    np.testing.assert_allclose(one["goal_shares"], [0.375])
    np.testing.assert_allclose(one["nearest_goal_shares"], [1.0])
    assert float(one["goals_covered"]) == 0.0  # 30 of 80 is below half of all samples


def test_bad_arguments():
    with pytest.raises(ValueError, match="goals must be one of"):
        envs.make_target("planar_vips", goals="two")
    with pytest.raises(ValueError, match="n_links"):
        envs.make_target("planar_vips", n_links=1)
