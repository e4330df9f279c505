"""Contextual targets (envs/contextual.py) and the algorithm with contexts (METHOD.md §9).

References: the rotated mixture written out in float64 numpy (rewards, normalisation by
quadrature), exact samples of the rotated target (yardsticks), and the M-projection term
recomputed by hand from per-pair densities. Tiny flows and batches, everything jitted.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.contextual import rotate
from envs.targets import gmm_components
from flowps_jax.flows import make_flow
from flowps_jax.losses import importance_weights, policy_loss
from flowps_jax.train import TrainConfig, default_hyper, make_trainer


@pytest.fixture(scope="module")
def target():
    return envs.make_target("gmm_rot", num_eval_contexts=3, reference_samples=200)


def _rotated_mixture_np(x, angle):
    """log (1/6) sum_k N(x; R mu_k, R S_k R^T) in float64."""
    means, covs = gmm_components()
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    out = []
    for mu, cov in zip(means @ rot.T, rot @ covs @ rot.T):
        d = x - mu
        prec = np.linalg.inv(cov)
        out.append(-0.5 * np.einsum("ni,ij,nj->n", d, prec, d) - 0.5 * np.log(np.linalg.det(2 * np.pi * cov)))
    return np.logaddexp.reduce(np.stack(out), axis=0) - np.log(6.0)


def test_gmm_rot_reward_is_the_rotated_mixture_and_normalised(target):
    assert envs.is_contextual(target) and not envs.is_contextual(envs.make_target("gmm"))
    rng = np.random.default_rng(0)
    x = rng.uniform(-8, 8, (64, 2)).astype(np.float32)
    c = rng.uniform(0, 2 * np.pi, (64, 1)).astype(np.float32)
    got = jax.jit(target.reward)(x, c)
    ref = np.array([_rotated_mixture_np(x[i:i + 1].astype(np.float64), float(c[i, 0]))[0] for i in range(64)])
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)
    # normalised at every context: midpoint rule on a 400^2 grid of the box
    h = 20.0 / 400
    g = -10 + h * (np.arange(400) + 0.5)
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2).astype(np.float32)
    mass = jax.jit(jax.vmap(lambda a: jnp.sum(jnp.exp(target.reward(grid, jnp.full((grid.shape[0], 1), a)))) * h * h))(
        jnp.array([0.3, 2.0, 5.5]))
    np.testing.assert_allclose(mass, 1.0, atol=2e-3)
    # features, contexts, and the plain target at one context
    cs = jax.jit(target.sample_context, static_argnums=1)(jax.random.key(0), 1000)
    assert cs.shape == (1000, 1) and float(cs.min()) >= 0 and float(cs.max()) < 2 * np.pi
    e = target.features(cs)
    np.testing.assert_allclose(jnp.sum(e**2, -1), 1.0, atol=1e-6)
    at = jax.jit(lambda a, y: target.at(a).reward(y))
    np.testing.assert_allclose(at(c[0], x), jax.jit(target.reward)(x, np.repeat(c[:1], 64, 0)), rtol=1e-6)
    with pytest.raises(ValueError, match=r"has shape \(1,\), got \(2,\)"):
        target.at(np.zeros(2))
    with pytest.raises(ValueError, match="num_eval_contexts must be a positive int, got 0"):
        envs.make_target("gmm_rot", num_eval_contexts=0)


def test_gmm_rot_yardsticks_at_a_context(target):
    """Exact tempered samples rotated by c score coverage 1 and precision ~ 0.99 at c; the
    same samples not rotated (the modes of c = 0) miss at c = pi/6, where the modes lie
    between them."""
    base = target.info["base"]
    alpha = 0.5
    y = base.info["tempered_sample"](jax.random.key(1), 2000, alpha)
    c = jnp.array([np.pi / 6], jnp.float32)
    lp = lambda z: base.info["tempered_log_prob"](rotate(z, -c[0]), alpha)  # noqa: E731
    ev = jax.jit(lambda k, x, cc: target.evaluate(k, x, cc, lp, alpha))
    good = ev(jax.random.key(2), rotate(y, c[0]), c)
    bad = ev(jax.random.key(2), y, c)
    assert float(good["coverage"]) == 1.0 and float(good["precision"]) > 0.97
    assert abs(float(good["forward_kl"])) < 0.05
    assert float(bad["precision"]) < 0.05 and float(bad["coverage"]) == 0.0


def _tiny_trainer(target, **kw):
    flow = make_flow("rq_spline", 2, num_layers=2, hidden=8, depth=1, num_bins=4, box=(target.low, target.high),
                     context_dim=target.feature_dim)
    cfg = dict(batch_size=32, inner_iters=2, buffer_size=16, pretrain_steps=2, pretrain_batch_size=32)
    cfg.update(kw)
    return flow, make_trainer(flow, target, TrainConfig(**cfg))


def _epoch_pairs(target, flow, state, key):
    """The pairs the epoch of ``_tiny_trainer`` (batch 32) draws with ``key``: contexts c, their
    features e, actions x and the surrogate's joint input z = (x, e)."""
    k_fit, _ = jax.random.split(key)
    k_c, k_x = jax.random.split(k_fit)
    c = target.sample_context(k_c, 32)
    e = target.features(c)
    x = flow.sample_and_log_prob(state.flow_params, k_x, 32, context=e)[0]
    return c, e, x, jnp.concatenate([x, e], axis=-1)


def test_trainer_with_contexts_runs_jitted_and_vmapped(target):
    """Two seeds x two betas as one vmapped program: the buffer holds pairs (x, e(c)) whose
    feature part lies on the unit circle, every epoch counts N evaluations, and evaluate
    averages over the held-out contexts."""
    flow, trainer = _tiny_trainer(target, actions_per_context=4)
    hyper = default_hyper(beta=[1.0, 5.0], decay_epochs=1.0)
    states = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.key(0), 2), hyper)
    states, metrics = jax.jit(jax.vmap(trainer.run_chunk, (0, None)), static_argnums=1)(states, 3)
    assert metrics["loss"].shape == (2, 3) and np.all(np.isfinite(np.asarray(metrics["loss"])))
    np.testing.assert_array_equal(states.num_evaluations, [96, 96])
    buf = states.buffer
    assert buf.x.shape == (2, 16, 4)
    feats = np.asarray(buf.x)[..., 2:][np.asarray(buf.valid)]
    assert feats.shape[0] > 0
    np.testing.assert_allclose(np.sum(feats**2, -1), 1.0, atol=1e-5)
    ev = jax.jit(trainer.evaluate, static_argnums=2)(jax.tree.map(lambda a: a[0], states), jax.random.key(1), 50)
    assert ev["coverage_per_context"].shape == (3,) and ev["assignment_counts"].shape == (3, 6)
    np.testing.assert_allclose(ev["precision"], np.mean(ev["precision_per_context"]), rtol=1e-6)
    assert float(ev["precision_min"]) == float(np.min(ev["precision_per_context"]))


def test_m_projection_weights_each_pair_with_its_own_context(target):
    """policy_loss with contexts: the M-projection term equals the hand-computed
    sum_j w_j (-log p(b_j | c_j)), w = softmax(r_j - log p(b_j | c_j)); the same entries
    scored at other contexts give another value."""
    flow, _ = _tiny_trainer(target)
    params = jax.tree.map(lambda a: a + 0.3 * jax.random.normal(jax.random.key(5), a.shape), flow.init(jax.random.key(4)))
    rng = np.random.default_rng(3)
    bx = jnp.asarray(rng.uniform(-6, 6, (8, 2)), jnp.float32)
    be = target.features(jnp.asarray(rng.uniform(0, 2 * np.pi, (8, 1)), jnp.float32))
    br = jnp.asarray(rng.normal(size=8), jnp.float32)
    bv = jnp.array([True] * 6 + [False] * 2)
    loss_e = target.features(jnp.zeros((16, 1)))

    @jax.jit
    def parts(be):
        return policy_loss(params, jax.random.key(0), flow=flow, reward_fn=lambda x: jnp.zeros(x.shape[0]),
                           num_samples=16, alpha=0.5, beta=1.0, buffer_x=bx, buffer_r=br, buffer_valid=bv,
                           context=loss_e, buffer_context=be)[1]

    log_p = jax.jit(lambda e: flow.log_prob(params, bx, context=e))(be)
    w = importance_weights(br, log_p, bv)
    expected = float(jnp.sum(jnp.where(bv, -w * log_p, 0.0)))
    assert abs(float(parts(be).m_projection) - expected) < 1e-5 * max(1.0, abs(expected))
    assert abs(float(parts(be[::-1]).m_projection) - expected) > 1e-3
    with pytest.raises(ValueError, match="both context and buffer_context"):
        policy_loss(params, jax.random.key(0), flow=flow, reward_fn=lambda x: x[:, 0], num_samples=4, alpha=0.5,
                    beta=1.0, buffer_x=bx, buffer_r=br, buffer_valid=bv, context=loss_e[:4])


def test_trainer_errors(target):
    plain = make_flow("rq_spline", 2, num_layers=2, hidden=8, box=(target.low, target.high))
    with pytest.raises(ValueError, match="flow.context_dim=0 differs from the target's context features .2"):
        make_trainer(plain, target, TrainConfig(batch_size=8))
    cond = make_flow("rq_spline", 2, num_layers=2, hidden=8, context_dim=2)
    with pytest.raises(ValueError, match="flow.context_dim=2 differs .* not contextual"):
        make_trainer(cond, envs.make_target("gmm"), TrainConfig(batch_size=8))
    with pytest.raises(ValueError, match="batch_size=10 must be a multiple of actions_per_context=4"):
        TrainConfig(batch_size=10, actions_per_context=4)
    with pytest.raises(ValueError, match="actions_per_context=2 needs a contextual target"):
        make_trainer(plain, envs.make_target("gmm"), TrainConfig(batch_size=8, actions_per_context=2))


def test_context_curriculum_draws_follow_the_width(target):
    """With context_curriculum=(w0, E) the contexts of step 1 and of the loss batch lie in
    [a, a + 2 pi w(t)) = [0, 2 pi w(t)), w(t) = w0 + (1 - w0) min(1, t / E), and span it.
    Observed through a reward that returns the context angle (r(x, c) = c): reward_max and
    reward_mean are step 1's largest and mean context; with the exact reward in the loss,
    -alpha * entropy - i_projection is the loss batch's mean context. The epoch counter is
    traced, so one jitted epoch serves every t."""
    angle = dataclasses.replace(target, reward=lambda x, c: jnp.asarray(c, jnp.float32)[..., 0] + 0.0 * x[..., 0])
    w0, length = 0.05, 40.0
    _, trainer = _tiny_trainer(angle, batch_size=512, exact_reward_gradient=True, pretrain_steps=0,
                               context_curriculum=(w0, length))
    state = jax.jit(trainer.init)(jax.random.key(0), default_hyper())
    epoch = jax.jit(lambda s, t: trainer.epoch(s.replace(epoch=t), jax.random.key(3))[1])
    for t in (0, 20, 40, 90):
        w = w0 + (1 - w0) * min(1.0, t / length)
        m = epoch(state, jnp.int32(t))
        top, mean = float(m["reward_max"]), float(m["reward_mean"])
        loss_mean = -float(m["alpha"]) * float(m["entropy"]) - float(m["i_projection"])
        assert 0.97 * 2 * np.pi * w < top < 2 * np.pi * w, (t, top)
        assert abs(mean - np.pi * w) < 0.1 * np.pi * w, (t, mean)  # U[0, 2 pi w): sd / sqrt(512) = 2.6 %
        assert abs(loss_mean - np.pi * w) < 0.1 * np.pi * w, (t, loss_mean)


def test_context_curriculum_finished_equals_the_default_run_bitwise(target):
    """An epoch at t = 2 with a curriculum that ended at t = 1 (w0 = 0.1 over one epoch:
    w = 1 exactly) gives the state and metrics of the default (no curriculum) bit for bit:
    the draws c' - (1 - w)(c' - a) reduce to c' ~ rho, as in the default's unchanged path.
    (test_context_curriculum_draws_follow_the_width shows that w < 1 moves them.)"""
    hyper = default_hyper(decay_epochs=1.0)  # beta on: the buffer's pairs enter the loss
    leaves = []
    for curriculum in (None, (0.1, 1.0)):
        _, trainer = _tiny_trainer(target, pretrain_steps=0, inner_iters=1, context_curriculum=curriculum)
        state = jax.jit(trainer.init)(jax.random.key(0), hyper).replace(epoch=jnp.int32(2))
        out = jax.jit(trainer.epoch)(state, jax.random.key(1))
        leaves.append([np.asarray(jax.random.key_data(v) if jax.dtypes.issubdtype(v.dtype, jax.dtypes.prng_key) else v)
                       for v in jax.tree.leaves(out)])
    assert len(leaves[0]) == len(leaves[1]) > 20
    for a, b in zip(*leaves):
        np.testing.assert_array_equal(a, b)


def test_context_curriculum_errors(target):
    for bad in ((1.5, 10.0), (-0.1, 10.0), (0.1, 0.0), (0.1,), (0.1, float("nan")), "0.1,10"):
        with pytest.raises(ValueError, match="context_curriculum must be .w0 in .0, 1., epochs > 0. or None, got"):
            TrainConfig(context_curriculum=bad)
    plain = make_flow("rq_spline", 2, num_layers=2, hidden=8, box=(target.low, target.high))
    with pytest.raises(ValueError, match=r"context_curriculum=\(0.1, 10.0\) needs a contextual target, got 'gmm'"):
        make_trainer(plain, envs.make_target("gmm"), TrainConfig(batch_size=8, context_curriculum=(0.1, 10)))
    no_anchor = dataclasses.replace(target, context_anchor=None)
    with pytest.raises(ValueError, match="needs a context_anchor, and target 'gmm_rot' names none"):
        _tiny_trainer(no_anchor, context_curriculum=(0.1, 10))
    with pytest.raises(ValueError, match=r"context_anchor of gmm_rot must be finite of shape \(1,\), got"):
        dataclasses.replace(target, context_anchor=np.zeros(2))
    np.testing.assert_array_equal(target.context_anchor, [0.0])


def test_batch_surrogate_inputs_normalise_the_actions_by_the_batch_and_the_features_by_their_box(target):
    """surrogate_inputs="batch" on a contextual target: the epoch's fit equals one rebuilt with the
    batch's mean ± 2 std for the actions and the box for the context features (which follow ρ, and
    of which ``evaluate`` sees one at a time)."""
    from flowps_jax.surrogate import batch_normalizer, make_surrogate, scale_rewards

    flow, trainer = _tiny_trainer(target, pretrain_steps=0, surrogate_inputs="batch")
    hyper = default_hyper()
    state = jax.jit(trainer.init)(jax.random.key(0), hyper)
    new, _ = jax.jit(trainer.epoch)(state, jax.random.key(1))
    c, e, x, z = _epoch_pairs(target, flow, state, jax.random.key(1))
    ones = jnp.ones(32)
    low, high = np.asarray(target.low, np.float32), np.asarray(target.high, np.float32)
    m, h = batch_normalizer(x, ones, 1e-3 * (high - low) / 2)
    f_low, f_high = np.asarray(target.feature_low, np.float32), np.asarray(target.feature_high, np.float32)
    norm = (jnp.concatenate([m, (f_low + f_high) / 2]), jnp.concatenate([h, (f_high - f_low) / 2]))
    sur = make_surrogate(4, hidden=(64, 64), low=np.concatenate([low, f_low]), high=np.concatenate([high, f_high]))
    r_hat = scale_rewards(target.reward(x, c))[0]
    fit = jax.jit(lambda nm: sur.fit(state.sur_params, state.sur_opt_state, z, r_hat, 2, hyper.surrogate_lr,
                                     weights=ones, norm=nm)[0])
    for a, b in zip(jax.tree.leaves(new.sur_params), jax.tree.leaves(fit(norm))):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    batch_features = batch_normalizer(z, ones, 1e-3 * np.ones(4, np.float32))  # the features by the batch too
    assert not all(np.allclose(a, b, atol=1e-4) for a, b in
                   zip(jax.tree.leaves(new.sur_params), jax.tree.leaves(fit(batch_features))))


def test_surrogate_context_encoding_reads_the_features_fourier_encoded(target):
    """surrogate_context_encoding=K: the surrogate's MLP reads [z_x, phi(z_e)] with z the box-normalised
    (x, e) and phi(z) = [z, sin(pi k z), cos(pi k z)]; the trainer's epoch fit equals one rebuilt with
    make_surrogate(encoded_tail=E, encoding=K); the buffer keeps the plain features."""
    from flowps_jax.flows.conditioner import fourier_features
    from flowps_jax.surrogate import MLP, make_surrogate, scale_rewards

    k = 3
    flow, trainer = _tiny_trainer(target, pretrain_steps=0, surrogate_context_encoding=k)
    hyper = default_hyper()
    state = jax.jit(trainer.init)(jax.random.key(0), hyper)
    assert state.sur_params["params"]["Dense_0"]["kernel"].shape[0] == 2 + 2 * (1 + 2 * k)
    new, _ = jax.jit(trainer.epoch)(state, jax.random.key(1))
    assert new.buffer.x.shape[-1] == 4  # (x, cos c, sin c): the buffer's pairs are not encoded
    c, e, x, z = _epoch_pairs(target, flow, state, jax.random.key(1))
    low = np.concatenate([np.asarray(target.low, np.float32), np.asarray(target.feature_low, np.float32)])
    high = np.concatenate([np.asarray(target.high, np.float32), np.asarray(target.feature_high, np.float32)])
    sur = make_surrogate(4, hidden=(64, 64), low=low, high=high, encoded_tail=2, encoding=k)
    r_hat = scale_rewards(target.reward(x, c))[0]
    fitted = jax.jit(lambda: sur.fit(state.sur_params, state.sur_opt_state, z, r_hat, 2, hyper.surrogate_lr,
                                     weights=jnp.ones(32))[0])()
    for a, b in zip(jax.tree.leaves(new.sur_params), jax.tree.leaves(fitted)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    zn = (np.asarray(z) - (low + high) / 2) / ((high - low) / 2)
    manual = MLP(hidden=(64, 64), activation="silu").apply(
        new.sur_params, jnp.concatenate([zn[:, :2], fourier_features(jnp.asarray(zn[:, 2:]), k)], -1))
    np.testing.assert_allclose(sur.apply(new.sur_params, z), manual, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="surrogate_context_encoding=2 needs a contextual target"):
        make_trainer(make_flow("rq_spline", 2, num_layers=2, hidden=8), envs.make_target("gmm"),
                     TrainConfig(batch_size=8, surrogate_context_encoding=2))
