"""The policy objective: I-projection + β · self-normalised IS M-projection."""

import jax
import jax.numpy as jnp
import numpy as np

from flowps_jax.losses import (
    i_projection_terms,
    importance_weights,
    m_projection_terms,
    policy_loss,
)


class _DiagGaussianFlow:
    """Stand-in with the Flow contract: x = mu + exp(log_s) * u, u ~ N(0, I)."""

    dim = 2

    @staticmethod
    def noise(key, n):
        return jax.random.normal(key, (n, 2))

    def sample_and_log_prob(self, params, key, n):
        u = self.noise(key, n)
        x = params["mu"] + jnp.exp(params["log_s"]) * u
        return x, self.log_prob(params, x)

    def log_prob(self, params, x):
        z = (x - params["mu"]) * jnp.exp(-params["log_s"])
        return jnp.sum(-0.5 * z**2 - params["log_s"] - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


def test_importance_weights_against_direct_computation():
    rng = np.random.default_rng(1)
    r = rng.normal(size=7) * 30.0
    log_p = rng.normal(size=7) * 5.0
    valid = np.array([1, 1, 0, 1, 0, 1, 1], bool)
    w = jax.jit(importance_weights)(r, log_p, valid)
    logits = np.float64(r) - np.float64(log_p)
    ref = np.zeros(7)
    ref[valid] = np.exp(logits[valid] - logits[valid].max())
    ref /= ref.sum()
    np.testing.assert_allclose(w, ref, rtol=2e-5, atol=1e-30)
    assert float(w[~valid].sum()) == 0.0
    # none valid: all zeros, finite
    w0 = jax.jit(importance_weights)(r, log_p, np.zeros(7, bool))
    np.testing.assert_array_equal(w0, np.zeros(7))


def test_importance_weights_stop_gradient():
    r = jnp.array([1.0, 2.0, 3.0])
    valid = jnp.array([True, True, True])
    g = jax.jit(jax.grad(lambda lp: jnp.sum(importance_weights(r, lp, valid) * lp)))(jnp.zeros(3))
    # with w held constant, d/dlp sum(w * lp) = w
    np.testing.assert_allclose(g, importance_weights(r, jnp.zeros(3), valid), rtol=1e-6)


def test_term_functions():
    log_p = jnp.array([-1.0, -2.0])
    f = jnp.array([0.5, 3.0])
    np.testing.assert_allclose(jax.jit(i_projection_terms)(log_p, f, 0.5), [-1.0, -4.0])
    out = jax.jit(m_projection_terms)(jnp.array([-1.0, -2.0, -3.0]), jnp.array([0.25, 0.75, 0.0]), jnp.array([True, True, False]))
    np.testing.assert_allclose(out, [0.25, 1.5, 0.0])


def _loss_setup():
    flow = _DiagGaussianFlow()
    params = {"mu": jnp.array([0.3, -0.2]), "log_s": jnp.array([0.1, -0.4])}
    centre = jnp.array([1.0, 2.0])
    reward_fn = lambda x: -0.5 * jnp.sum((x - centre) ** 2, -1)
    bx = jnp.array([[0.0, 0.0], [1.0, 1.0], [2.0, -1.0], [9.0, 9.0]])
    br = jnp.array([-1.0, 0.5, -2.0, 100.0])
    bv = jnp.array([True, True, True, False])
    return flow, params, centre, reward_fn, bx, br, bv


def test_policy_loss_value_and_gradient_against_float64_closed_form():
    flow, params, centre, reward_fn, bx, br, bv = _loss_setup()
    key = jax.random.key(3)
    n, alpha, beta = 32, 0.7, 1.5

    def loss(p):
        return policy_loss(p, key, flow=flow, reward_fn=reward_fn, num_samples=n, alpha=alpha, beta=beta, buffer_x=bx, buffer_r=br, buffer_valid=bv)

    (value, parts), grads = jax.jit(jax.value_and_grad(loss, has_aux=True))(params)

    u = np.asarray(flow.noise(key, n), np.float64)
    mu, log_s = np.asarray(params["mu"], np.float64), np.asarray(params["log_s"], np.float64)
    s = np.exp(log_s)
    x = mu + s * u
    c = np.asarray(centre, np.float64)
    log_px = np.sum(-0.5 * u**2 - log_s - 0.5 * np.log(2 * np.pi), -1)
    f = -0.5 * np.sum((x - c) ** 2, -1)
    b = np.asarray(bx, np.float64)[:3]
    zb = (b - mu) / s
    log_pb = np.sum(-0.5 * zb**2 - log_s - 0.5 * np.log(2 * np.pi), -1)
    lw = np.asarray(br, np.float64)[:3] - log_pb
    w = np.exp(lw - lw.max())
    w /= w.sum()
    i_ref = np.mean(alpha * log_px - f)
    m_ref = np.sum(-w * log_pb)
    np.testing.assert_allclose(parts.i_projection, i_ref, rtol=1e-5)
    np.testing.assert_allclose(parts.m_projection, m_ref, rtol=1e-5)
    np.testing.assert_allclose(value, i_ref + beta * m_ref, rtol=1e-5)
    np.testing.assert_allclose(parts.entropy, -np.mean(log_px), rtol=1e-5)

    # Closed-form gradient (w held fixed):
    # I-term: alpha*log p(x(u)) = alpha*sum(-u^2/2 - log_s) -> d/dmu = 0, d/dlog_s = -alpha;
    #         -f(x) = 0.5|x - c|^2  -> d/dmu = (x - c), d/dlog_s = (x - c) * s * u.
    # M-term: -log p(b) -> d/dmu = -(b - mu)/s^2, d/dlog_s = 1 - zb^2.
    g_mu = np.mean(x - c, 0) + beta * np.sum(w[:, None] * (-(b - mu) / s**2), 0)
    g_ls = -alpha + np.mean((x - c) * s * u, 0) + beta * np.sum(w[:, None] * (1 - zb**2), 0)
    np.testing.assert_allclose(grads["mu"], g_mu, rtol=1e-4)
    np.testing.assert_allclose(grads["log_s"], g_ls, rtol=1e-4)


def test_policy_loss_beta_zero_ignores_buffer_and_invalid_entries_do_nothing():
    flow, params, _, reward_fn, bx, br, bv = _loss_setup()
    key = jax.random.key(0)

    @jax.jit
    def run(beta, bx, br):
        return policy_loss(params, key, flow=flow, reward_fn=reward_fn, num_samples=16, alpha=1.0, beta=beta, buffer_x=bx, buffer_r=br, buffer_valid=bv)[0]

    base = run(0.0, bx, br)
    np.testing.assert_allclose(run(0.0, bx * 3.0, br * 2.0), base, rtol=1e-6)
    moved = bx.at[3].set(jnp.array([-50.0, 50.0]))  # the invalid slot
    np.testing.assert_allclose(run(1.0, moved, br.at[3].set(-7.0)), run(1.0, bx, br), rtol=1e-6)


def test_policy_loss_weight_temperature():
    # tau rescales the rewards inside the weights only: w = softmax(r / tau - log p).
    flow, params, _, reward_fn, bx, br, bv = _loss_setup()
    key = jax.random.key(5)

    @jax.jit
    def m_part(tau):
        return policy_loss(params, key, flow=flow, reward_fn=reward_fn, num_samples=8, alpha=1.0, beta=1.0, buffer_x=bx, buffer_r=br, buffer_valid=bv, weight_temperature=tau)[1].m_projection

    b = np.asarray(bx, np.float64)[:3]
    mu, log_s = np.asarray(params["mu"], np.float64), np.asarray(params["log_s"], np.float64)
    log_pb = np.sum(-0.5 * ((b - mu) / np.exp(log_s)) ** 2 - log_s - 0.5 * np.log(2 * np.pi), -1)
    for tau in (1.0, 0.5):
        lw = np.asarray(br, np.float64)[:3] / tau - log_pb
        w = np.exp(lw - lw.max())
        w /= w.sum()
        np.testing.assert_allclose(m_part(tau), np.sum(-w * log_pb), rtol=1e-5)
