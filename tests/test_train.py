"""Algorithm 1 as pure functions: schedules, surrogate fit, one epoch, runs, grids."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from flowps_jax.buffer import pc_from_radius
from flowps_jax.flows import make_flow
from flowps_jax.schedules import alpha_schedule, beta_ramp_factor, beta_schedule, temperature_schedule
from flowps_jax.losses import policy_loss
from flowps_jax.surrogate import batch_normalizer, make_surrogate, scale_rewards
from flowps_jax.train import (
    Hyper,
    TrainConfig,
    default_hyper,
    make_trainer,
    sanitize_rewards,
)

# ----------------------------------------------------------------------------- pieces


def test_schedules_against_closed_form():
    epochs = jnp.arange(0, 12)
    a = jax.jit(jax.vmap(alpha_schedule, (0, None, None, None)))(epochs, 0.9, 0.5, 8.0)
    ref = 0.9 + (0.5 - 0.9) * np.minimum(np.arange(12) / 8.0, 1.0)
    np.testing.assert_allclose(a, ref, rtol=1e-6)
    b = jax.jit(jax.vmap(beta_schedule, (0, None, None)))(epochs, 2.0, 8.0)
    np.testing.assert_array_equal(b, np.where(np.arange(12) < 8, 0.0, 2.0))
    # no decay: alpha_end and beta at once; traced decay lengths vmap
    np.testing.assert_allclose(jax.jit(alpha_schedule)(0, 1.0, 0.5, 0.0), 0.5)
    np.testing.assert_allclose(jax.jit(beta_schedule)(0, 1.0, 0.0), 1.0)
    grid = jax.jit(jax.vmap(alpha_schedule, (None, None, None, 0)))(4, 1.0, 0.5, jnp.array([4.0, 8.0, 16.0]))
    np.testing.assert_allclose(grid, [0.5, 0.75, 0.875], rtol=1e-6)
    # the beta ramp: f0 until its start, f0^(1 - (t - t0)/E) during it, 1 after it
    f = jax.jit(jax.vmap(beta_ramp_factor, (0, None, None, None)))(epochs, 3.0, 0.1, 4.0)
    frac = np.clip((np.arange(12) - 3.0) / 4.0, 0.0, 1.0)
    np.testing.assert_allclose(f, 0.1 ** (1.0 - frac), rtol=1e-6)
    assert float(f[0]) == pytest.approx(0.1) and float(f[7]) == 1.0


def test_scale_rewards_rule():
    r = jnp.array([0.0, 10.0, -10.0, 4.0])
    r_hat, sigma, scale = jax.jit(scale_rewards)(r)
    sd = np.std(np.asarray(r, np.float64))
    np.testing.assert_allclose(sigma, sd, rtol=1e-6)
    np.testing.assert_allclose(r_hat, np.asarray(r) / sd, rtol=1e-6)
    small = jnp.array([0.1, -0.2, 0.3])
    r_hat, sigma, scale = jax.jit(scale_rewards)(small)
    np.testing.assert_allclose(r_hat, small)  # sigma <= 1: unchanged
    assert float(scale) == 1.0


def test_floor_rewards_and_the_floored_sigma(gmm_run):
    """floor_rewards = max(r, Q_q(r)) (numpy's quantile); in a run, the floored batch's σ is at most
    the raw batch's (a 1-Lipschitz map never widens a sample) and the buffer keeps raw rewards."""
    from flowps_jax.surrogate import floor_rewards

    r = np.random.default_rng(0).standard_normal(257).astype(np.float32) ** 3 * 100
    np.testing.assert_allclose(floor_rewards(r, 0.1), np.maximum(r, np.quantile(r.astype(np.float64), 0.1)),
                               rtol=1e-5)
    for bad in (0.0, 1.0, -0.5, True, "0.1"):
        with pytest.raises(ValueError, match="reward_floor_quantile"):
            TrainConfig(reward_floor_quantile=bad)
    target, _, _, init = gmm_run
    state = init(jax.random.key(4), default_hyper(**_HYPER))
    flow = _small_flow(target)
    raw = jax.jit(make_trainer(flow, target, _CFG).epoch)(state, jax.random.key(5))
    floored = jax.jit(make_trainer(flow, target, dataclasses.replace(_CFG, reward_floor_quantile=0.25)).epoch)(
        state, jax.random.key(5))
    assert 0 < float(floored[1]["sigma"]) < float(raw[1]["sigma"])
    np.testing.assert_array_equal(floored[0].buffer.r, raw[0].buffer.r)  # same samples, raw rewards


def test_surrogate_inputs_batch_fits_and_steers_with_the_batch_normalisation(gmm_run):
    """surrogate_inputs="batch": the epoch's fit and its loss use the normalisation of the epoch's own
    batch, rebuilt here from the same keys (not the box's, which gives other parameters); with
    fresh_inner_samples every inner step uses the first inner batch's."""
    for bad in dict(surrogate_inputs="whiten"), dict(surrogate_inputs="batch", exact_reward_gradient=True):
        with pytest.raises(ValueError, match="surrogate_inputs"):
            TrainConfig(**bad)
    target, _, _, init = gmm_run
    hyper = default_hyper(**_HYPER)
    state = init(jax.random.key(4), hyper)
    flow = _small_flow(target)
    cfg = dataclasses.replace(_CFG, surrogate_inputs="batch")
    new, m = jax.jit(make_trainer(flow, target, cfg).epoch)(state, jax.random.key(5))
    k_fit, k_loss = jax.random.split(jax.random.key(5))
    x = flow.sample_and_log_prob(state.flow_params, k_fit, cfg.batch_size)[0]
    r_hat = scale_rewards(target.reward(x))[0]
    ones = jnp.ones(cfg.batch_size)
    low, high = np.asarray(target.low, np.float32), np.asarray(target.high, np.float32)
    norm = batch_normalizer(x, ones, 1e-3 * (high - low) / 2)
    sur = make_surrogate(target.dim, hidden=cfg.surrogate_hidden, low=low, high=high)
    fit = jax.jit(lambda p, o, nm: sur.fit(p, o, x, r_hat, cfg.inner_iters, hyper.surrogate_lr, weights=ones, norm=nm))
    sp, _, _ = fit(state.sur_params, state.sur_opt_state, norm)
    for a, b in zip(jax.tree.leaves(new.sur_params), jax.tree.leaves(sp)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    boxed = fit(state.sur_params, state.sur_opt_state, (jnp.asarray((low + high) / 2), jnp.asarray((high - low) / 2)))[0]
    assert not all(np.allclose(a, b, atol=1e-4) for a, b in zip(jax.tree.leaves(boxed), jax.tree.leaves(sp)))
    np.testing.assert_allclose(m["surrogate_mse"], sur.mse(sp, x, r_hat, ones, norm), rtol=1e-4)
    _, parts = policy_loss(state.flow_params, k_loss, flow=flow, reward_fn=lambda z: sur.apply(sp, z, norm),
                           num_samples=cfg.loss_batch_size, alpha=float(m["alpha"]), beta=0.0,
                           buffer_x=new.buffer.x, buffer_r=new.buffer.r, buffer_valid=new.buffer.valid)
    np.testing.assert_allclose(m["i_projection"], parts.i_projection, rtol=1e-4)
    _, parts_box = policy_loss(state.flow_params, k_loss, flow=flow, reward_fn=lambda z: sur.apply(sp, z),
                               num_samples=cfg.loss_batch_size, alpha=float(m["alpha"]), beta=0.0,
                               buffer_x=new.buffer.x, buffer_r=new.buffer.r, buffer_valid=new.buffer.valid)
    assert abs(float(parts_box.i_projection) - float(parts.i_projection)) > 1e-2 * abs(float(parts.i_projection))
    # the thesis's loop (a fresh batch per inner step): the first inner batch's normalisation for every step
    fresh_cfg = dataclasses.replace(cfg, fresh_inner_samples=True)
    fresh, _ = jax.jit(make_trainer(flow, target, fresh_cfg).epoch)(state, jax.random.key(5))
    batches = [flow.sample_and_log_prob(state.flow_params, k, cfg.batch_size)[0]
               for k in jax.random.split(k_fit, cfg.inner_iters)]
    norm0 = batch_normalizer(batches[0], ones, 1e-3 * (high - low) / 2)
    step = jax.jit(sur.step)
    sp, so = state.sur_params, state.sur_opt_state
    for xb in batches:
        sp, so, _ = step(sp, so, xb, scale_rewards(target.reward(xb))[0], hyper.surrogate_lr, ones, norm0)
    for a, b in zip(jax.tree.leaves(fresh.sur_params), jax.tree.leaves(sp)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


def test_surrogate_fit_matches_manual_adam_and_reduces_error():
    sur = make_surrogate(2, hidden=(16,), low=[-2.0, -2.0], high=[2.0, 2.0])
    params = sur.init(jax.random.key(0))
    opt = sur.opt_init(params)
    x = jax.random.uniform(jax.random.key(1), (128, 2), minval=-2.0, maxval=2.0)
    y = jnp.sin(x[:, 0]) + x[:, 1] ** 2
    fit = jax.jit(lambda p, o, lr, active: sur.fit(p, o, x, y, 40, lr, active_steps=active))
    p1, o1, losses = fit(params, opt, 3e-2, 40.0)
    assert float(sur.mse(p1, x, y)) < 0.5 * float(losses[0])
    # masked steps: active_steps = 3 equals 3 plain steps
    p3, _, _ = fit(params, opt, 3e-2, 3.0)
    step = jax.jit(sur.step)
    q, s = params, opt
    for _ in range(3):
        q, s, _ = step(q, s, x, y, 3e-2)
    for a, b in zip(jax.tree.leaves(p3), jax.tree.leaves(q)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    # inputs are box-normalised: f(x) depends on x only through 2(x-low)/(high-low)-1
    z = sur.apply(params, jnp.array([[2.0, -2.0]]))
    net = make_surrogate(2, hidden=(16,))
    np.testing.assert_allclose(net.apply(params, jnp.array([[1.0, -1.0]])), z, rtol=1e-6)


def test_sanitize_rewards():
    r = jnp.array([1.0, jnp.nan, -3.0, jnp.inf, -jnp.inf, 2.0])
    clean, finite, count = jax.jit(sanitize_rewards)(r)
    np.testing.assert_array_equal(clean, [1.0, -3.0, -3.0, -3.0, -3.0, 2.0])
    np.testing.assert_array_equal(finite, [True, False, True, False, False, True])
    assert int(count) == 3
    clean, _, _ = jax.jit(lambda r: sanitize_rewards(r, -100.0))(r)
    np.testing.assert_array_equal(clean, [1.0, -100.0, -3.0, -100.0, -100.0, 2.0])
    clean, _, count = jax.jit(sanitize_rewards)(jnp.full(3, jnp.nan))
    np.testing.assert_array_equal(clean, np.zeros(3))
    assert int(count) == 3


def test_config_and_hyper_validation():
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(batch_size=0)
    with pytest.raises(ValueError, match="inner_iters"):
        TrainConfig(inner_iters=1.5)
    with pytest.raises(ValueError, match="buffer_method"):
        TrainConfig(buffer_method="heap")
    with pytest.raises(ValueError, match="surrogate_hidden"):
        TrainConfig(surrogate_hidden=(64, 0))
    with pytest.raises(ValueError, match="nonfinite_floor"):
        TrainConfig(nonfinite_floor=float("nan"))
    with pytest.raises(ValueError, match="p_c"):
        default_hyper(p_c=0.45)
    with pytest.raises(ValueError, match="flow_lr"):
        default_hyper(flow_lr=[1e-3, -1.0])
    with pytest.raises(ValueError, match="unknown"):
        default_hyper(gamma=1.0)
    for bad in ((10.0, 0.0, 0.1), (10.0, 5.0, 0.0), (10.0, 5.0, 1.5), (-1.0, 5.0, 0.1), (10.0, 5.0), (1, 2, float("nan")), 5.0):
        with pytest.raises(ValueError, match="flow_lr_decay"):
            TrainConfig(flow_lr_decay=bad)
    assert TrainConfig(flow_lr_decay=[10, 5, 0.5]).flow_lr_decay == (10.0, 5.0, 0.5)
    h = default_hyper(beta=[0.5, 1.0, 10.0])
    assert all(np.shape(v) == (3,) for v in h)
    target = envs.make_target("gmm")
    with pytest.raises(ValueError, match="dim"):
        make_trainer(make_flow("affine", 3, num_layers=2), target, TrainConfig())


def test_batch_normalizer_against_float64_and_the_box_it_stands_for():
    """(m, h) = the weighted mean and 2·std (float64 reference), floored; apply(x, (m, h)) is the
    box-normalised surrogate of the box [m − h, m + h]."""
    rng = np.random.default_rng(3)
    x = (rng.standard_normal((300, 3)) * [0.01, 2.0, 0.0] + [0.5, -1.0, 3.0]).astype(np.float32)
    w = (rng.uniform(size=300) > 0.3).astype(np.float32)
    m, h = batch_normalizer(x, w, min_half=[1e-3, 1e-3, 1e-3])
    x64, w64 = x.astype(np.float64), w / w.sum()
    mean = (w64[:, None] * x64).sum(0)
    std = np.sqrt((w64[:, None] * (x64 - mean) ** 2).sum(0))
    np.testing.assert_allclose(m, mean, rtol=1e-5)
    np.testing.assert_allclose(h, [2 * std[0], 2 * std[1], 1e-3], rtol=1e-4)  # the constant column is floored
    m_all, _ = batch_normalizer(x)
    np.testing.assert_allclose(m_all, x64.mean(0), rtol=1e-5)
    sur = make_surrogate(3, hidden=(8,), low=[-9.0] * 3, high=[9.0] * 3)
    params = sur.init(jax.random.key(0))
    boxed = make_surrogate(3, hidden=(8,), low=np.asarray(m - h), high=np.asarray(m + h))
    np.testing.assert_allclose(sur.apply(params, x, (m, h)), boxed.apply(params, x), rtol=2e-5, atol=1e-6)
    assert not np.allclose(sur.apply(params, x, (m, h)), sur.apply(params, x), atol=1e-3)


# ------------------------------------------------------------------- whole epochs/runs

_CFG = TrainConfig(batch_size=256, inner_iters=6, buffer_size=64, loss_batch_size=256)
_HYPER = dict(alpha_start=1.0, alpha_end=0.5, decay_epochs=100.0, flow_lr=1e-2, surrogate_lr=1e-2)
_CHUNK = 4


def _small_flow(target, kind="affine", hidden=16):
    return make_flow(kind, target.dim, num_layers=2, hidden=hidden, depth=1, box=(target.low, target.high))


@pytest.fixture(scope="module")
def gmm_run():
    target = envs.make_target("gmm")
    trainer = make_trainer(_small_flow(target), target, _CFG)
    run = jax.jit(trainer.run_chunk, static_argnums=1)
    init = jax.jit(trainer.init)  # one compile instead of many eager kernels
    return target, trainer, run, init


def _finite_tree(tree):
    return all(bool(jnp.all(jnp.isfinite(a))) for a in jax.tree.leaves(tree) if jnp.issubdtype(a.dtype, jnp.floating))


def test_one_epoch_under_jit_with_nonfinite_rewards():
    """Pre-trained init; shapes, finiteness; NaN/-inf rewards on part of the box never reach a gradient."""
    gmm = envs.make_target("gmm")

    def broken_reward(x):
        r = gmm.reward(x)
        r = jnp.where(x[:, 0] > 1.0, jnp.nan, r)
        return jnp.where(x[:, 1] < -1.5, -jnp.inf, r)

    target = dataclasses.replace(gmm, reward=broken_reward)
    config = dataclasses.replace(_CFG, pretrain_steps=100, pretrain_batch_size=256, pretrain_lr=1e-2,
                                 tempered_weights=True)
    trainer = make_trainer(_small_flow(target, "quadratic_spline", 8), target, config)
    state = jax.jit(trainer.init)(jax.random.key(0), default_hyper(**{**_HYPER, "decay_epochs": 0.0}))
    epoch = jax.jit(trainer.epoch)
    state1, metrics = epoch(state, jax.random.key(1))
    state2, metrics2 = epoch(state1, jax.random.key(2))
    # pre-training to the uniform on the box: entropy near log(400) = 5.99 instead of
    # the untrained flow's N(0, I) entropy log(2 pi e) = 2.84
    assert float(metrics["entropy"]) > 5.0
    for m in (metrics, metrics2):
        assert all(np.shape(v) == () for v in m.values())
        assert all(bool(jnp.isfinite(v)) for v in m.values()), m
        assert int(m["nonfinite_count"]) > 0
        assert int(m["update_skipped"]) == 0
        assert float(m["beta"]) == 1.0 and float(m["m_projection"]) != 0.0
    assert int(state2.epoch) == 2
    assert int(state2.nonfinite_total) == int(metrics["nonfinite_count"]) + int(metrics2["nonfinite_count"])
    assert int(state2.num_evaluations) == 2 * _CFG.batch_size
    assert _finite_tree(state2.flow_params) and _finite_tree(state2.sur_params)
    assert jax.tree.structure(state2) == jax.tree.structure(state)
    for a, b in zip(jax.tree.leaves(state2), jax.tree.leaves(state)):
        assert a.shape == b.shape and a.dtype == b.dtype
    # samples with non-finite rewards never enter the buffer
    bx = np.asarray(state2.buffer.x)[np.asarray(state2.buffer.valid)]
    assert len(bx) > 0 and np.all(bx[:, 0] <= 1.0) and np.all(bx[:, 1] >= -1.5)
    # the parameters moved
    moved = [float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree.leaves(state2.flow_params), jax.tree.leaves(state.flow_params))]
    assert max(moved) > 0


def test_flow_lr_decay_follows_its_closed_form(gmm_run):
    """lr(t) = flow_lr · factor^clip((t − start)/length, 0, 1); factor 1 is the constant-rate run."""
    target, _, run, init = gmm_run
    hyper = default_hyper(**_HYPER)
    key = jax.random.key(3)
    state = init(key, hyper)
    start, length, factor = 2.0, 4.0, 0.1
    decayed = make_trainer(_small_flow(target), target, dataclasses.replace(_CFG, flow_lr_decay=(start, length, factor)))
    _, m = jax.jit(decayed.run_chunk, static_argnums=1)(state, 8)
    t = np.arange(8.0)
    expected = 1e-2 * factor ** np.clip((t - start) / length, 0.0, 1.0)
    np.testing.assert_allclose(np.asarray(m["flow_lr"]), expected, rtol=1e-6)
    flat = make_trainer(_small_flow(target), target, dataclasses.replace(_CFG, flow_lr_decay=(start, length, 1.0)))
    s_flat, _ = jax.jit(flat.run_chunk, static_argnums=1)(state, _CHUNK)
    s_ref, m_ref = run(state, _CHUNK)  # the shared compiled chunk
    np.testing.assert_allclose(np.asarray(m_ref["flow_lr"]), 1e-2, rtol=1e-7)
    for a, b in zip(jax.tree.leaves(s_flat.flow_params), jax.tree.leaves(s_ref.flow_params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_reward_temperature_schedule_and_equivalence_with_alpha(gmm_run):
    """T(t) = T0^(1 − clip((t − start)/length, 0, 1)); in the I-projection r / T is α·T up to scale.

    With the exact reward gradient and β = 0 the loss α log p − r / T is (α T log p − r) / T,
    and Adam does not see the factor 1 / T, so the run with T = 4 follows the run with α
    four times larger (to Adam's ε); with T falling the runs part.
    """
    t = jnp.arange(0.0, 12.0)
    got = jax.jit(jax.vmap(temperature_schedule, (0, None, None, None)))(t, 100.0, 2.0, 8.0)
    np.testing.assert_allclose(got, 100.0 ** (1.0 - np.clip((np.arange(12) - 2.0) / 8.0, 0.0, 1.0)), rtol=1e-5)
    for bad in ((0.5, 0.0, 10.0), (10.0, -1.0, 10.0), (10.0, 0.0, 0.0), (10.0, 0.0), 3.0, (1, 2, float("inf"))):
        with pytest.raises(ValueError, match="reward_temperature"):
            TrainConfig(reward_temperature=bad)
    target = gmm_run[0]
    exact = dataclasses.replace(_CFG, exact_reward_gradient=True)
    hot = make_trainer(_small_flow(target), target, dataclasses.replace(exact, reward_temperature=(4.0, 100.0, 10.0)))
    plain = make_trainer(_small_flow(target), target, exact)
    base = dict(_HYPER, beta=0.0, decay_epochs=0.0, alpha_start=0.5, alpha_end=0.5)
    state = gmm_run[3](jax.random.key(5), default_hyper(**base))
    s_hot, m_hot = jax.jit(hot.run_chunk, static_argnums=1)(state, 3)
    s_ref, _ = jax.jit(plain.run_chunk, static_argnums=1)(state.replace(hyper=default_hyper(**dict(
        base, alpha_start=2.0, alpha_end=2.0))), 3)
    np.testing.assert_allclose(np.asarray(m_hot["temperature"]), 4.0, rtol=1e-6)
    for a, b in zip(jax.tree.leaves(s_hot.flow_params), jax.tree.leaves(s_ref.flow_params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=5e-5)  # Adam eps, round-off
    s_plain, m_plain = jax.jit(plain.run_chunk, static_argnums=1)(state, 3)  # the same program as s_ref
    np.testing.assert_allclose(np.asarray(m_plain["temperature"]), 1.0)
    assert max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(
        jax.tree.leaves(s_hot.flow_params), jax.tree.leaves(s_plain.flow_params))) > 1e-3


def test_anneal_to_posterior_ends_at_the_unscaled_loss_of_alpha_one(gmm_run):
    """anneal_to_posterior = (start, length): the loss uses (α s)^w f, w = clip((t − start)/length, 0, 1).

    Before start (w = 0) the run is the σ-scaled run, bit for bit. From start + length on (w = 1)
    the loss with β = 0 is α (log p − s f), Adam does not see the factor α, so the run at α = 0.5
    follows the ``unscale`` run at α = 1 (to Adam's ε): both aim at q̃ itself. The yardsticks are
    then taken at α = 1, whatever α_end is.
    """
    for bad in ((-1.0, 10.0), (0.0, 0.0), (5.0,), 3.0, (0.0, float("nan"))):
        with pytest.raises(ValueError, match="anneal_to_posterior"):
            TrainConfig(anneal_to_posterior=bad)
    for clash in (dict(unscale=True), dict(exact_reward_gradient=True), dict(reward_temperature=(4.0, 0.0, 1.0)),
                  dict(tempered_weights=True, scaled_weights=True)):
        with pytest.raises(ValueError, match="anneal_to_posterior needs"):
            TrainConfig(anneal_to_posterior=(0.0, 1.0), **clash)
    target, _, run, init = gmm_run
    base = dict(_HYPER, beta=0.0, decay_epochs=0.0, alpha_start=0.5, alpha_end=0.5)
    state = init(jax.random.key(11), default_hyper(**base))
    # w = 0 at epochs 0-2 and 1 from epoch 3 on
    done = make_trainer(_small_flow(target), target, dataclasses.replace(_CFG, anneal_to_posterior=(2.0, 1.0)))
    run_done = jax.jit(done.run_chunk, static_argnums=1)
    s_before, _ = run_done(state, 3)
    s_ref, _ = run(state, 3)
    for a, b in zip(jax.tree.leaves(s_before.flow_params), jax.tree.leaves(s_ref.flow_params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    unscaled = make_trainer(_small_flow(target), target, dataclasses.replace(_CFG, unscale=True))
    at = state.replace(epoch=jnp.asarray(3, state.epoch.dtype))  # w = 1 from here on, Adam's state fresh
    s_done, m_done = run_done(at, 3)
    s_unscaled, _ = jax.jit(unscaled.run_chunk, static_argnums=1)(
        at.replace(hyper=default_hyper(**dict(base, alpha_start=1.0, alpha_end=1.0))), 3)
    s_scaled, _ = run(at, 3)
    assert float(jnp.min(m_done["sigma"])) > 10.0  # the σ-scaling is active: the factor matters
    gap = lambda x, y: max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(
        jax.tree.leaves(x.flow_params), jax.tree.leaves(y.flow_params)))
    # measured: 2.4e-4 against 3.1e-2 (Adam's ε and round-off, carried through three fits)
    assert gap(s_done, s_unscaled) < 2e-3 and gap(s_done, s_scaled) > 1e-2
    got = jax.jit(done.evaluate, static_argnums=2)(s_done, jax.random.key(3), 256)
    assert float(got["alpha"]) == pytest.approx(0.5)  # α(t) is reported as it is ...
    plain_eval = jax.jit(gmm_run[1].evaluate, static_argnums=2)
    ref = plain_eval(s_done.replace(hyper=default_hyper(**dict(base, alpha_end=1.0))), jax.random.key(3), 256)
    at_half = plain_eval(s_done, jax.random.key(3), 256)
    for name in ("forward_kl", "mmd2"):  # ... and the target's yardsticks are those at α = 1
        np.testing.assert_allclose(float(got[name]), float(ref[name]))
        assert abs(float(got[name]) - float(at_half[name])) > 1e-3


def test_m_projection_from_start_sets_beta_during_the_alpha_ramp(gmm_run):
    """With m_projection_from_start, β(t) = β from epoch 0 (the default is 0 until the α ramp
    ends): the M-projection moves the run during the ramp, and with no ramp (E_dec = 0) both
    schedules are the same program result, bit for bit."""
    target, _, run, init = gmm_run
    early = make_trainer(_small_flow(target), target, dataclasses.replace(_CFG, m_projection_from_start=True))
    run_early = jax.jit(early.run_chunk, static_argnums=1)
    state = init(jax.random.key(7), default_hyper(**dict(_HYPER, beta=2.0)))  # ramp of 100 epochs
    s_early, m_early = run_early(state, _CHUNK)
    s_ref, m_ref = run(state, _CHUNK)
    np.testing.assert_array_equal(np.asarray(m_early["beta"]), 2.0)
    np.testing.assert_array_equal(np.asarray(m_ref["beta"]), 0.0)
    assert max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(
        jax.tree.leaves(s_early.flow_params), jax.tree.leaves(s_ref.flow_params))) > 1e-4
    assert float(jax.jit(early.evaluate, static_argnums=2)(s_early, jax.random.key(1), 64)["beta"]) == 2.0
    no_ramp = state.replace(hyper=default_hyper(**dict(_HYPER, beta=2.0, decay_epochs=0.0)))
    for a, b in zip(jax.tree.leaves(run_early(no_ramp, _CHUNK)[0].flow_params),
                    jax.tree.leaves(run(no_ramp, _CHUNK)[0].flow_params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_beta_ramp_rises_geometrically_from_where_the_m_projection_starts(gmm_run):
    """beta_ramp = (f0, E): β(t) = β·f0^(1 − clip((t − t0)/E, 0, 1)) from t0 = 0 (with
    m_projection_from_start) in the epoch metrics and in ``evaluate``; bad values are refused."""
    target, _, _, init = gmm_run
    for bad in ((0.0, 5.0), (1.5, 5.0), (0.5, 0.0), (0.5,), (0.5, float("inf")), "0.5,5"):
        with pytest.raises(ValueError, match="beta_ramp"):
            TrainConfig(beta_ramp=bad)
    assert TrainConfig(beta_ramp=[0.5, 5]).beta_ramp == (0.5, 5.0)
    ramped = make_trainer(_small_flow(target), target,
                          dataclasses.replace(_CFG, m_projection_from_start=True, beta_ramp=(0.25, 2.0)))
    state = init(jax.random.key(7), default_hyper(**dict(_HYPER, beta=2.0)))
    s_ramp, m_ramp = jax.jit(ramped.run_chunk, static_argnums=1)(state, _CHUNK)
    np.testing.assert_allclose(np.asarray(m_ramp["beta"]), [0.5, 1.0, 2.0, 2.0], rtol=1e-6)
    assert _finite_tree(s_ramp.flow_params)
    assert float(jax.jit(ramped.evaluate, static_argnums=2)(s_ramp, jax.random.key(1), 64)["beta"]) == 2.0


def test_flow_steps_repeats_steps_5_and_6_on_fresh_loss_batches(gmm_run):
    """flow_steps = K: K Adam steps of θ per epoch, each on the loss of a fresh batch (the
    epoch's loss key split K ways) with the epoch's one surrogate fit and buffer; the reward
    evaluations stay N per epoch. Re-derived here from policy_loss and optax's Adam."""
    import optax

    from flowps_jax.losses import policy_loss

    with pytest.raises(ValueError, match="flow_steps"):
        TrainConfig(flow_steps=0)
    target, _, _, init = gmm_run
    hyper = default_hyper(**dict(_HYPER, decay_epochs=0.0, beta=2.0))  # β acts from epoch 0
    state = init(jax.random.key(8), hyper)
    flow = _small_flow(target)
    trainer = make_trainer(flow, target, dataclasses.replace(_CFG, flow_steps=3))
    key = jax.random.key(9)
    s3, m3 = jax.jit(trainer.epoch)(state, key)
    assert int(s3.num_evaluations) == _CFG.batch_size and int(m3["update_skipped"]) == 0
    assert [int(c) for c in jax.tree.leaves(s3.flow_opt_state) if np.ndim(c) == 0] == [3]  # Adam's count

    surrogate = make_surrogate(target.dim, hidden=_CFG.surrogate_hidden, activation=_CFG.surrogate_activation,
                               low=target.low, high=target.high)
    alpha = alpha_schedule(0, hyper.alpha_start, hyper.alpha_end, hyper.decay_epochs)
    beta = beta_schedule(0, hyper.beta, hyper.decay_epochs)
    adam = optax.scale_by_adam()
    params, opt_state = state.flow_params, state.flow_opt_state
    losses = []
    for k in jax.random.split(jax.random.split(key)[1], 3):
        (loss, _), grads = jax.value_and_grad(policy_loss, has_aux=True)(
            params, k, flow=flow, reward_fn=lambda x: surrogate.apply(s3.sur_params, x),
            num_samples=_CFG.loss_batch_size, alpha=alpha, beta=beta, buffer_x=s3.buffer.x,
            buffer_r=s3.buffer.r, buffer_valid=s3.buffer.valid)
        updates, opt_state = adam.update(grads, opt_state, params)
        params = jax.tree.map(lambda p, u: p - hyper.flow_lr * u, params, updates)
        losses.append(float(loss))
    assert len(set(losses)) == 3  # three different loss batches
    np.testing.assert_allclose(float(m3["loss"]), losses[-1], rtol=1e-5)
    for a, b in zip(jax.tree.leaves(s3.flow_params), jax.tree.leaves(params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-5)


def test_scaled_weights_temper_the_m_projection_by_alpha_times_s(gmm_run):
    """tempered_weights + scaled_weights: w = softmax(r(b) / (α s) − log p(b)), s = max(σ, 1) of the
    epoch's batch, the temperature the σ-scaled I-projection aims at. Re-derived here from
    policy_loss and optax's Adam; the weights at τ = α alone give another step."""
    import optax

    from flowps_jax.losses import policy_loss

    for bad in (dict(unscale=True), dict(exact_reward_gradient=True)):
        with pytest.raises(ValueError, match="scaled_weights"):
            TrainConfig(scaled_weights=True, **bad)
    target, _, _, init = gmm_run
    hyper = default_hyper(**dict(_HYPER, decay_epochs=0.0, alpha_start=0.5, alpha_end=0.5, beta=2.0))
    state = init(jax.random.key(8), hyper)
    flow = _small_flow(target)
    trainer = make_trainer(flow, target, dataclasses.replace(_CFG, tempered_weights=True, scaled_weights=True))
    key = jax.random.key(9)
    s1, m1 = jax.jit(trainer.epoch)(state, key)
    s = float(s1.reward_scale)
    assert s > 2.0  # gmm's rewards spread: the scaling acts

    surrogate = make_surrogate(target.dim, hidden=_CFG.surrogate_hidden, activation=_CFG.surrogate_activation,
                               low=target.low, high=target.high)

    def step(tau):
        (_, parts), grads = jax.value_and_grad(policy_loss, has_aux=True)(
            state.flow_params, jax.random.split(key)[1], flow=flow,
            reward_fn=lambda x: surrogate.apply(s1.sur_params, x), num_samples=_CFG.loss_batch_size,
            alpha=0.5, beta=2.0, buffer_x=s1.buffer.x, buffer_r=s1.buffer.r, buffer_valid=s1.buffer.valid,
            weight_temperature=tau)
        updates, _ = optax.scale_by_adam().update(grads, state.flow_opt_state, state.flow_params)
        params = jax.tree.map(lambda p, u: p - hyper.flow_lr * u, state.flow_params, updates)
        norm = float(jnp.sqrt(sum(jnp.sum(g ** 2) for g in jax.tree.leaves(grads))))
        return params, float(parts.m_projection), norm

    params, m_proj, norm = step(0.5 * s)
    np.testing.assert_allclose(float(m1["m_projection"]), m_proj, rtol=1e-5)
    np.testing.assert_allclose(float(m1["grad_norm"]), norm, rtol=1e-4)
    for a, b in zip(jax.tree.leaves(s1.flow_params), jax.tree.leaves(params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-5)
    # τ = α alone is another loss (Adam's first step, ≈ lr · sign(g), hides it in θ)
    _, m_alone, norm_alone = step(0.5)
    assert abs(m_alone - m_proj) > 1e-3 * abs(m_proj) and abs(norm_alone - norm) > 1e-3 * norm


def test_short_gmm_run_beats_the_uniform_policy(gmm_run):
    """152 epochs from N(0, I) at the origin, against a uniform policy on the box measured here.

    The run is far too short for METHOD's coverage (a mode needs 1/12 of all samples, so
    precision >= 0.5; this run reaches about 0.07, coverage 0), so the test asks what a short
    run does reach and what a broken trainer would not: twice the uniform policy's
    precision against q~^2, every mode hit in proportion (a collapsed policy fails this),
    and a mean reward well above the uniform policy's and the start's.
    """
    target, trainer, run, init = gmm_run
    evaluate = jax.jit(trainer.evaluate, static_argnums=2)
    state = init(jax.random.key(0), default_hyper(**_HYPER))
    before = evaluate(state, jax.random.key(7), 2000)
    # 152 epochs in chunks (the same compiled chunk serves the grid test)
    for _ in range(38):
        state, metrics = run(state, _CHUNK)
    after = evaluate(state, jax.random.key(7), 2000)
    x_u = jax.random.uniform(jax.random.key(7), (2000, 2), minval=target.low, maxval=target.high)
    log_u = -float(np.log(np.prod(target.high - target.low)))
    uniform = jax.jit(target.evaluate, static_argnums=2)(
        jax.random.key(8), x_u, lambda y: jnp.full(y.shape[:1], log_u), 0.5)
    uniform_reward = float(jnp.mean(target.reward(x_u)))
    assert int(state.epoch) == 38 * _CHUNK
    assert metrics["reward_mean"].shape == (_CHUNK,)
    assert float(before["coverage"]) == 0.0 and float(before["precision"]) < 0.02
    assert float(uniform["coverage"]) == 0.0 and 0.02 < float(uniform["precision"]) < 0.05
    assert float(after["precision"]) > 1.5 * float(uniform["precision"])
    assert float(after["coverage_of_hits"]) == 1.0 and float(after["emc"]) > 0.9
    # METHOD's coverage from the recorded histogram of the 2000 samples
    counts = np.asarray(after["assignment_counts"])
    assert float(after["coverage"]) == pytest.approx(np.mean(counts >= 2000 / 12), abs=1e-7)
    assert float(after["reward_mean"]) > uniform_reward + 15.0
    assert float(after["reward_mean"]) > float(before["reward_mean"]) + 10.0
    assert int(after["buffer_fill"]) == _CFG.buffer_size
    assert float(after["surrogate_mse"]) < 1.0
    for key in ("entropy", "reward_mean", "mmd2", "forward_kl", "emc", "alpha", "beta"):
        assert bool(jnp.isfinite(after[key])), key


def test_unscale_weighs_the_surrogate_by_the_reward_scale(gmm_run):
    """unscale: the I-projection uses s·f with s = max(σ, 1) instead of f (§6.1).

    From one state (and so one key) both settings' first epochs see the same batch, fit,
    buffer and loss samples, so i_projection = −α·entropy − s·mean f differs exactly by the
    factor s. unscale=False is _CFG's own setting: its run is the shared compiled chunk."""
    target, _, run, init = gmm_run
    assert not _CFG.unscale
    state = init(jax.random.key(5), default_hyper(**_HYPER))
    trainer = make_trainer(_small_flow(target), target, dataclasses.replace(_CFG, unscale=True))
    first = lambda out: (out[0], jax.tree.map(lambda v: v[0], out[1]))  # noqa: E731  the chunk's epoch 0
    (kept, m_kept) = first(run(state, _CHUNK))
    (undone, m_undone) = first(jax.jit(trainer.run_chunk, static_argnums=1)(state, _CHUNK))
    for k in ("sigma", "entropy", "surrogate_mse", "m_projection", "alpha"):
        assert float(m_kept[k]) == float(m_undone[k]), k
    sigma, alpha = float(m_kept["sigma"]), float(m_kept["alpha"])
    assert sigma > 2.0  # gmm's log-density spreads far more than 1 around the origin
    f_kept = -float(m_kept["i_projection"]) - alpha * float(m_kept["entropy"])
    f_undone = -float(m_undone["i_projection"]) - alpha * float(m_undone["entropy"])
    assert abs(f_kept) > 1e-3
    assert f_undone == pytest.approx(sigma * f_kept, rel=1e-4)
    moved = [float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree.leaves(kept.flow_params),
                                                            jax.tree.leaves(undone.flow_params))]
    assert max(moved) > 0


def test_fresh_inner_samples_draws_and_evaluates_a_batch_per_inner_step(gmm_run):
    """fresh_inner_samples: each of the I active inner steps evaluates a fresh batch of N.

    With a buffer larger than I·N and a duplicate radius of 1e-3 (raw coordinates; the
    samples spread about 1 around the origin), every evaluated sample
    enters the buffer, so its fill counts the distinct samples an epoch saw: N reused
    (default), I·N fresh, and 2N with Hyper.inner_iters = 2 (the same program)."""
    target = gmm_run[0]
    n, inner = 32, 4
    config = dataclasses.replace(_CFG, batch_size=n, loss_batch_size=n, inner_iters=inner, buffer_size=256,
                                 buffer_metric="raw")
    hyper = default_hyper(**_HYPER, p_c=float(pc_from_radius(1e-3)))
    programs = {}  # one trainer and one compiled init and epoch per setting, not per case
    for fresh, active, expected in ((False, np.inf, n), (True, np.inf, inner * n), (True, 2.0, 2 * n)):
        if fresh not in programs:
            trainer = make_trainer(_small_flow(target), target, dataclasses.replace(config, fresh_inner_samples=fresh))
            programs[fresh] = jax.jit(trainer.init), jax.jit(trainer.epoch)
        init, epoch = programs[fresh]
        state = init(jax.random.key(2), hyper._replace(inner_iters=active))
        state, metrics = epoch(state, jax.random.key(3))
        assert int(state.num_evaluations) == expected, (fresh, active)
        assert int(metrics["buffer_fill"]) == expected, (fresh, active)
        assert len(np.unique(np.asarray(state.buffer.x)[np.asarray(state.buffer.valid)], axis=0)) == expected


def test_exact_reward_gradient_uses_r_and_never_fits_the_surrogate(gmm_run):
    """exact_reward_gradient: the I-projection differentiates r itself; the surrogate stays.

    mean f of the loss batch (−i_projection − α·entropy) is then mean r of a batch of the
    same policy, close to the epoch's reward_mean; the default's fitted f (on r / σ, from an
    untrained start) is far from it."""
    target, _, run, init = gmm_run
    state = init(jax.random.key(4), default_hyper(**_HYPER))
    exact = make_trainer(_small_flow(target), target, dataclasses.replace(_CFG, exact_reward_gradient=True))
    s_exact, m_exact = jax.jit(exact.run_chunk, static_argnums=1)(state, _CHUNK)
    s_fit, m_fit = run(state, _CHUNK)
    for a, b in zip(jax.tree.leaves((s_exact.sur_params, s_exact.sur_opt_state)),
                    jax.tree.leaves((state.sur_params, state.sur_opt_state))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert any(float(jnp.max(jnp.abs(a - b))) > 0 for a, b in zip(jax.tree.leaves(s_fit.sur_params),
                                                                 jax.tree.leaves(state.sur_params)))
    np.testing.assert_array_equal(np.asarray(m_exact["surrogate_mse"]), np.asarray(m_exact["surrogate_mse_before"]))

    def mean_f(m):
        return -np.asarray(m["i_projection"]) - np.asarray(m["alpha"]) * np.asarray(m["entropy"])

    reward = np.asarray(m_exact["reward_mean"])
    assert np.all(np.abs(mean_f(m_exact) - reward) < 0.1 * np.abs(reward))
    fit_reward = np.asarray(m_fit["reward_mean"])
    assert np.all(np.abs(mean_f(m_fit) - fit_reward) > 0.5 * np.abs(fit_reward))


def _with_raw_key(state):
    return state.replace(key=jax.random.key_data(state.key))


def test_vmapped_grid_equals_one_by_one(gmm_run):
    _, trainer, run, init = gmm_run
    seeds = jnp.array([3, 4])
    betas = jnp.array([0.5, 5.0])
    keys = jnp.repeat(jax.vmap(jax.random.key)(seeds), 2)  # seed-major grid
    hypers = default_hyper(**{**_HYPER, "decay_epochs": 2.0, "beta": jnp.tile(betas, 2), "p_c": jnp.array([0.39, 0.3, 0.39, 0.3])})
    states = jax.jit(jax.vmap(trainer.init))(keys, hypers)
    grid_run = jax.jit(jax.vmap(trainer.run_chunk, in_axes=(0, None)), static_argnums=1)
    states, metrics = grid_run(states, _CHUNK)
    for g in range(4):
        hyper = Hyper(*[v[g] for v in hypers])
        single, single_metrics = run(init(keys[g], hyper), _CHUNK)
        grid_leaves = [a[g] for a in jax.tree.leaves(_with_raw_key(states))]
        one_leaves = jax.tree.leaves(_with_raw_key(single))
        for a, b in zip(grid_leaves, one_leaves):
            np.testing.assert_allclose(a, b, rtol=2e-5, atol=2e-6)
        for k in single_metrics:
            np.testing.assert_allclose(metrics[k][g], single_metrics[k], rtol=2e-5, atol=2e-6, err_msg=k)
    # the grid really differs along both axes (affine flows: no spline-bin lookups, whose
    # round-off can flip a sample into the next bin and change a gradient by a whole term)
    assert float(jnp.abs(metrics["m_projection"][0] - metrics["m_projection"][2]).max()) > 0
    assert float(jnp.abs(metrics["loss"][0, -1] - metrics["loss"][1, -1])) > 0


def test_action_noise_rewards_the_sample_as_executed():
    """TrainConfig.action_noise = η: a training sample x is rewarded at clip(x + ε), ε ~ N(0, (η w)²) per
    dimension, while the buffer keeps x. With r(x) = x₀ on [-1, 1]², the buffer's r − x₀ is exactly 0
    without the noise and has standard deviation η · 2 away from the box's edges with it."""
    target = envs.make_target(lambda x: x[..., 0], low=[-1.0, -1.0], high=[1.0, 1.0])
    flow = _small_flow(target)
    resid = {}
    for eta in (0.0, 0.05):
        trainer = make_trainer(flow, target, dataclasses.replace(_CFG, batch_size=1024, buffer_size=1024,
                                                                 action_noise=eta))
        hyper = default_hyper(**_HYPER, p_c=float(pc_from_radius(0.001)))  # a duplicate radius that keeps most
        state = jax.jit(trainer.init)(jax.random.key(0), hyper)
        state, metrics = jax.jit(trainer.epoch)(state, jax.random.key(1))
        valid = np.asarray(state.buffer.valid)
        x, r = np.asarray(state.buffer.x)[valid], np.asarray(state.buffer.r)[valid]
        inner = np.abs(x[:, 0]) < 0.6  # 4 sd from the edges: no clipping
        assert inner.sum() > 200, (valid.sum(), inner.sum())
        resid[eta] = (r - x[:, 0])[inner]
        assert np.isfinite(float(metrics["loss"]))
    assert np.max(np.abs(resid[0.0])) < 1e-6
    assert 0.08 < resid[0.05].std() < 0.12, resid[0.05].std()
    for bad in (-0.01, float("nan"), True, "0.1"):
        with pytest.raises(ValueError, match="action_noise"):
            TrainConfig(action_noise=bad)
