"""The reference samplers of ``planar_vips``: inverse kinematics, chart Jacobians, short chains."""

import jax
import jax.numpy as jnp
import numpy as np

from envs import planar_vips as V
from envs import vips_is as I
from envs import vips_mcmc as M


def _arms(n=10, count=64, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.normal(size=(count, n)) * V.vips_prior_std(n), jnp.float32)


def test_inverse_kinematics_reaches_the_tip():
    x = _arms()
    t = jnp.broadcast_to(jnp.asarray([6.5, 1.0], jnp.float32), (64, 2))
    elbow = jnp.where(jnp.arange(64) % 2 == 0, 1.0, -1.0)
    xs, ok = jax.jit(M.ik_last_two)(x[:, :-2], t, elbow)
    assert 0 < int(ok.sum()) < 64  # some arms cannot reach (6.5, 1) with their last two links
    np.testing.assert_allclose(V.vips_tip(xs)[ok], t[ok], atol=1e-5)
    np.testing.assert_array_equal(np.sign(xs[:, -1])[ok], elbow[ok])
    for j, k in I.default_charts(10):
        xs, ok = jax.jit(I.ik_pair, static_argnums=(3, 4))(x, t, elbow, j, k)
        assert int(ok.sum()) > 0
        np.testing.assert_allclose(V.vips_tip(xs)[ok], t[ok], atol=1e-5)
        keep = [i for i in range(10) if i not in (j, k)]
        np.testing.assert_array_equal(xs[:, keep], x[:, keep])


def test_chart_jacobians_match_autodiff():
    """|det d tip / d(x_j, x_k)| = |cross(tip - P_j, tip - P_k)|; for the last two joints |sin x_n|."""
    x = _arms(count=8, seed=1)
    jac = jax.vmap(jax.jacfwd(lambda v: V.vips_tip(v[None])[0]))(x)  # (8, 2, n)
    bases = I.link_bases(x)
    tip = bases[:, -1]
    for j, k in I.default_charts(10):
        want = jnp.abs(jnp.linalg.det(jac[:, :, [j, k]]))
        u, v = tip - bases[:, j], tip - bases[:, k]
        np.testing.assert_allclose(jnp.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]), want, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(jnp.abs(jnp.linalg.det(jac[:, :, -2:])), jnp.abs(jnp.sin(x[:, -1])), rtol=1e-4,
                               atol=1e-6)


def test_short_chains_hold_the_tip_on_the_goals():
    """A short run: every move accepts sometimes, the mirror always, the tip ~ Rayleigh(0.01)."""
    records, summary = M.run_chains(jax.random.key(0), n_links=10, goals="four", chains=32, warmup=20,
                                    steps=40, proposals=1 << 12, record_every=20)
    assert records.shape == (2, 32, 10) and np.all(np.isfinite(records))
    x = records[-1]
    acc = summary["accept"]
    assert acc["mirror"] == 1.0 and all(0.0 < acc[m] < 1.0 for m in ("joints", "tip", "elbow", "rotate")), acc
    # the tip distance of the exact posterior is Rayleigh(0.01): median 0.0118
    assert 0.008 < summary["tip_distance_quantiles"]["q50"] < 0.016
    assert abs(sum(summary["goal_share"]) - 1.0) < 1e-6
    _, dist = V.vips_nearest_goal(jnp.asarray(x), jnp.asarray(V.vips_goals("four"), jnp.float32))
    assert float(jnp.max(dist)) < 0.06
