"""Tests of the conditional flows p(x | c) (make_flow(..., context_dim=C)), every kind.

As tests/test_flows.py does for the unconditional flows: round trips and log-dets
against jax.jacfwd, per-sample contexts, the density integrated on a 2-D grid at
several contexts (midpoint rule; exact Gaussian tail mass for the splines), vmap over
contexts, pre-training to the uniform per context; everything under jax.jit, with
tiny flows (2 layers, width 8) so each test compiles in seconds.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flowps_jax.flows import FLOW_KINDS, make_flow
from flowps_jax.flows.conditioner import fourier_features
from flowps_jax.pretrain import kl_from_uniform, pretrain_uniform
from tests.test_flows import _perturb, _zeros  # the unconditional tests' parameter helpers

SMALL = dict(num_layers=2, hidden=8, depth=1, num_bins=5)
BOUND = 4.0
C = 2


@functools.lru_cache(maxsize=None)
def _flow_and_params(kind, dim, bound=BOUND):
    flow = make_flow(kind, dim, bound=bound, context_dim=C, **SMALL)
    return flow, _perturb(_zeros(flow), seed=dim + 100)


def _angles(n, seed):
    a = np.random.default_rng(seed).uniform(0, 2 * np.pi, n)
    return np.stack([np.cos(a), np.sin(a)], -1).astype(np.float32)


@pytest.mark.parametrize("kind", FLOW_KINDS)
def test_round_trip_and_log_det_per_context(kind):
    """D = 3, one context per point: inverse(forward(u; c_i); c_i) = u, log-det equals
    log|det| of the autodiff Jacobian at fixed c, and the map depends on c."""
    dim = 3
    flow, params = _flow_and_params(kind, dim)
    u = 2.5 * np.random.default_rng(1).normal(size=(12, dim)).astype(np.float32)
    ctx = _angles(12, 2)

    @jax.jit
    def run(params, u, ctx):
        def one(ui, ci):
            bij = flow.bijector(params, ci)
            fwd = lambda v: bij.forward_and_log_det(v)[0]
            y, ld = bij.forward_and_log_det(ui)
            x_back, ild = bij.inverse_and_log_det(y)
            inv = lambda v: bij.inverse(v)
            return (y, ld, x_back, ild, jnp.linalg.slogdet(jax.jacfwd(fwd)(ui))[1],
                    jnp.linalg.slogdet(jax.jacfwd(inv)(y))[1])
        per = jax.vmap(one)(u, ctx)
        batched = flow.bijector(params, ctx).forward_and_log_det(u)   # (n, C) contexts at once
        other = flow.bijector(params, ctx[::-1]).forward(u)
        return per, batched, other

    (y, ld, x_back, ild, jac_ld, ijac_ld), (y_b, ld_b), y_other = run(params, u, ctx)
    scale = 1.0 + float(np.abs(np.asarray(y)).max())
    np.testing.assert_allclose(x_back, u, atol=1e-4 * scale, rtol=1e-4)
    np.testing.assert_allclose(ild, -ld, atol=1e-4 * scale)
    np.testing.assert_allclose(ld, jac_ld, atol=1e-4 * scale, rtol=1e-4)
    np.testing.assert_allclose(ild, ijac_ld, atol=1e-4 * scale, rtol=1e-4)
    np.testing.assert_allclose(y_b, y, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(ld_b, ld, atol=1e-5, rtol=1e-5)
    assert float(np.max(np.abs(np.asarray(ld)))) > 1e-2
    assert float(np.max(np.abs(np.asarray(y_other) - np.asarray(y)))) > 1e-2  # c matters


@pytest.mark.parametrize("kind", FLOW_KINDS)
def test_density_integrates_to_one_per_context(kind):
    """Midpoint rule on a 400^2 grid over [-6.5, 6.5]^2 at three contexts (vmapped).

    Spline flows (bounds (3, 5)) are the identity where |x_i| >= b_i for every context,
    so the exact mass of the square is erf(6.5 / sqrt 2)^2; for every kind the integral
    matches the share of 2^16 samples in the square, and the three densities differ.
    """
    bound = 4.0 if kind == "affine" else (3.0, 5.0)
    flow, params = _flow_and_params(kind, 2, bound)
    # smaller parameters than elsewhere: the square must hold the affine flow's mass, and
    # the grid must resolve the splines' densities
    params = _perturb(_zeros(flow), seed=102, scale=0.15 if kind == "affine" else 0.3, lu_scale=0.1)
    half, n = 6.5, 400
    h = 2 * half / n
    cgrid = -half + h * (np.arange(n) + 0.5)
    grid = jnp.asarray(np.stack(np.meshgrid(cgrid, cgrid, indexing="ij"), -1).reshape(-1, 2),
                       jnp.float32)
    contexts = jnp.asarray(_angles(3, 5))

    @jax.jit
    def per_context(params, contexts, key):
        def one(c):
            log_p = flow.distribution(params, c).log_prob(grid)
            x, _ = flow.sample_and_log_prob(params, key, 2**16, context=c)
            share = jnp.mean(jnp.all(jnp.abs(x) < half, axis=-1))
            return jnp.sum(jnp.exp(log_p)) * h * h, share, log_p
        return jax.vmap(one)(contexts)

    total, share, log_p = per_context(params, contexts, jax.random.key(4))
    total, share = np.asarray(total), np.asarray(share)
    np.testing.assert_allclose(total, share, atol=0.01)
    assert np.all(share > 0.99)
    if kind != "affine":
        exact = math.erf(half / math.sqrt(2.0)) ** 2
        np.testing.assert_allclose(total, exact, rtol=0.01)
    # the densities at the three contexts are not the same function
    assert float(jnp.max(jnp.abs(log_p[0] - log_p[1]))) > 0.01
    assert float(jnp.max(jnp.abs(log_p[1] - log_p[2]))) > 0.01


@pytest.mark.parametrize("kind", FLOW_KINDS)
def test_vmap_over_contexts_equals_per_sample_contexts(kind):
    """sample_and_log_prob and log_prob vmapped over K contexts equal a loop over the
    contexts, and equal one call with the per-sample contexts (n, C); the forward
    log-density equals the inverse one."""
    flow, params = _flow_and_params(kind, 3)
    contexts = jnp.asarray(_angles(4, 7))
    key, n = jax.random.key(3), 32

    @jax.jit
    def run(params, contexts):
        vx, vlp = jax.vmap(lambda c: flow.sample_and_log_prob(params, key, n, context=c))(contexts)
        lx, llp = jax.lax.map(lambda c: flow.sample_and_log_prob(params, key, n, context=c), contexts)
        rep = jnp.repeat(contexts, n, axis=0)  # (K n, C), each context n times
        flat_lp = flow.log_prob(params, vx.reshape(-1, 3), context=rep)
        vlp_x = jax.vmap(lambda x, c: flow.log_prob(params, x, context=c))(vx, contexts)
        return vx, vlp, lx, llp, flat_lp, vlp_x

    vx, vlp, lx, llp, flat_lp, vlp_x = run(params, contexts)
    np.testing.assert_allclose(vx, lx, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(vlp, llp, atol=1e-4, rtol=1e-5)
    np.testing.assert_allclose(flat_lp.reshape(4, -1), vlp, atol=2e-4)
    np.testing.assert_allclose(vlp_x, vlp, atol=2e-4)
    assert float(jnp.max(jnp.abs(vx[0] - vx[1]))) > 1e-2


@pytest.mark.parametrize("kind", ("affine", "rq_spline"))
def test_zero_context_weights_give_the_unconditional_flow(kind):
    """A conditional flow whose conditioners ignore c (the context rows of the first
    weight matrix zero) is the unconditional flow with the remaining parameters."""
    plain = make_flow(kind, 3, bound=BOUND, **SMALL)
    cond, _ = _flow_and_params(kind, 3)
    p_plain = _perturb(_zeros(plain), seed=3)
    p_cond = jax.tree.map(np.asarray, p_plain)
    w = p_cond["coupling"]["hidden"][0]["w"]  # (L, D, H)
    p_cond["coupling"]["hidden"][0]["w"] = np.concatenate([w, np.zeros((w.shape[0], C, w.shape[2]), w.dtype)], 1)
    assert jax.tree.structure(p_cond) == jax.tree.structure(_zeros(cond))
    x = 2.0 * np.random.default_rng(4).normal(size=(16, 3)).astype(np.float32)
    lp_plain = jax.jit(plain.log_prob)(p_plain, x)
    lp_cond = jax.jit(cond.log_prob)(p_cond, x, jnp.asarray(_angles(16, 1)))
    np.testing.assert_allclose(lp_cond, lp_plain, atol=1e-5, rtol=1e-6)


def test_context_errors():
    flow, params = _flow_and_params("rq_spline", 3)
    plain = make_flow("rq_spline", 3, bound=BOUND, **SMALL)
    x = jnp.zeros((5, 3))
    with pytest.raises(ValueError, match="conditional .context_dim=2.; pass context="):
        flow.log_prob(params, x)
    with pytest.raises(ValueError, match=r"context must have shape .* got \(5, 3\)"):
        flow.log_prob(params, x, context=jnp.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"got \(4, 2\)"):
        flow.sample_and_log_prob(params, jax.random.key(0), 5, context=jnp.zeros((4, 2)))
    with pytest.raises(ValueError, match="unconditional"):
        plain.log_prob(plain.init(jax.random.key(0)), x, context=jnp.zeros((2,)))
    with pytest.raises(ValueError, match="context_dim must be >= 0, got context_dim=-1"):
        make_flow("rq_spline", 3, context_dim=-1)
    with pytest.raises(ValueError, match="context_sampler is needed"):
        pretrain_uniform(flow, params, jax.random.key(0), -np.ones(3), np.ones(3), steps=1)


def test_pretrain_to_uniform_per_context():
    """Maximum likelihood on (c, U(B)) pairs fits p(. | c) to U(B) at contexts it never
    saw: KL(U || p(. | c)) at three fresh angles drops from > 20 nats (a perturbed
    N(0, I) against U([-10, 10]^2)) to < 0.15 (the unconditional fit of
    tests/test_pretrain.py reaches < 0.1 with the same flow in 300 steps)."""
    low, high = -10.0 * np.ones(2), 10.0 * np.ones(2)
    flow = make_flow("rq_spline", 2, num_layers=2, hidden=16, depth=1, num_bins=8, context_dim=C)

    def sampler(key, n):
        a = jax.random.uniform(key, (n,), jnp.float32, 0.0, 2 * jnp.pi)
        return jnp.stack([jnp.cos(a), jnp.sin(a)], -1)

    p0 = _perturb(_zeros(flow), seed=8, scale=0.3)
    fitted, losses = pretrain_uniform(flow, p0, jax.random.key(1), low, high, steps=600,
                                      batch_size=512, learning_rate=1e-2, context_sampler=sampler)
    kl = jax.jit(jax.vmap(lambda p, c: kl_from_uniform(flow, p, jax.random.key(2), low, high, 20_000, c),
                          (None, 0)))
    contexts = jnp.asarray(_angles(3, 9))
    before, after = np.asarray(kl(p0, contexts)), np.asarray(kl(fitted, contexts))
    assert np.all(before > 20.0), before
    assert np.all((after > -0.02) & (after < 0.15)), after
    assert np.all(np.isfinite(np.asarray(losses)))


def test_fourier_features_closed_form():
    """[c, sin(pi k c), cos(pi k c)], k = 1..K, over the last axis; K = 0 is c itself."""
    c = jnp.asarray([[0.5, -0.25], [1.0, 0.0]], jnp.float32)
    out = np.asarray(fourier_features(c, 2))
    assert out.shape == (2, 2 * 5)
    a = np.pi * np.asarray(c)[..., None] * np.arange(1, 3)  # (2, C, K)
    want = np.concatenate([np.asarray(c), np.sin(a).reshape(2, -1), np.cos(a).reshape(2, -1)], -1)
    np.testing.assert_allclose(out, want, atol=1e-6)
    np.testing.assert_allclose(out[0, 2:4], [1.0, 0.0], atol=1e-6)  # sin(pi/2), sin(pi) for c = 0.5
    assert fourier_features(c, 0) is c


@pytest.mark.parametrize("kind", ("affine", "rq_spline"))
def test_context_encoding_flow(kind):
    """context_encoding K = 2: the first layer reads C (1 + 2K) context features; the flow
    round-trips, its log-det equals the autodiff Jacobian's at fixed c, p(. | c) depends on
    c, and with the weights of the encoded features zero it is the K = 0 flow."""
    k, dim = 2, 3
    enc = make_flow(kind, dim, bound=BOUND, context_dim=C, context_encoding=k, **SMALL)
    plain, _ = _flow_and_params(kind, dim)
    assert enc.context_encoding == k and plain.context_encoding == 0
    p_enc = _perturb(_zeros(enc), seed=11)
    w = np.asarray(p_enc["coupling"]["hidden"][0]["w"])  # (L, D + C (1 + 2K), H)
    assert w.shape[1] == dim + C * (1 + 2 * k)
    u = 2.0 * np.random.default_rng(5).normal(size=(8, dim)).astype(np.float32)
    ctx = jnp.asarray(_angles(8, 6))

    @jax.jit
    def run(params, u, ctx):
        def one(ui, ci):
            bij = enc.bijector(params, ci)
            y, ld = bij.forward_and_log_det(ui)
            jac = jnp.linalg.slogdet(jax.jacfwd(lambda v: bij.forward(v))(ui))[1]
            return y, ld, bij.inverse(y), jac
        return jax.vmap(one)(u, ctx), enc.bijector(params, ctx[::-1]).forward(u)

    (y, ld, back, jac), other = run(p_enc, u, ctx)
    scale = 1.0 + float(np.abs(np.asarray(y)).max())
    np.testing.assert_allclose(back, u, atol=1e-4 * scale, rtol=1e-4)
    np.testing.assert_allclose(ld, jac, atol=1e-4 * scale, rtol=1e-4)
    assert float(np.max(np.abs(np.asarray(other) - np.asarray(y)))) > 1e-2

    p_zero = jax.tree.map(np.asarray, p_enc)
    p_zero["coupling"]["hidden"][0]["w"] = w.copy()
    p_zero["coupling"]["hidden"][0]["w"][:, dim + C:] = 0.0  # the sin / cos rows
    p_plain = jax.tree.map(np.asarray, p_zero)
    p_plain["coupling"]["hidden"][0]["w"] = w[:, :dim + C]
    x = 1.5 * np.random.default_rng(7).normal(size=(8, dim)).astype(np.float32)
    np.testing.assert_allclose(jax.jit(enc.log_prob)(p_zero, x, ctx), jax.jit(plain.log_prob)(p_plain, x, ctx),
                               atol=1e-5, rtol=1e-6)


def test_context_encoding_errors():
    with pytest.raises(ValueError, match="context_encoding=2 needs a conditional flow"):
        make_flow("rq_spline", 3, context_encoding=2)
    with pytest.raises(ValueError, match="context_encoding must be >= 0"):
        make_flow("rq_spline", 3, context_dim=2, context_encoding=-1)
