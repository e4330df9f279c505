"""Per-group importance weights: clusters.kmeans_groups and importance_weights(groups=...)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from flowps_jax.clusters import kmeans_groups
from flowps_jax.flows import make_flow
from flowps_jax.losses import importance_weights
from flowps_jax.train import TrainConfig, default_hyper, make_trainer


def _kmeans_reference(z, valid, k, steps):
    """The same algorithm in float64 numpy, written from the module docstring."""
    z = np.asarray(z, np.float64)
    idx = np.flatnonzero(valid)
    centres = [z[idx[0]]]
    nearest = np.where(valid, np.sum((z - centres[0]) ** 2, -1), -1.0)
    for _ in range(1, k):
        j = int(np.argmax(nearest))
        centres.append(z[j])
        nearest = np.where(valid, np.minimum(nearest, np.sum((z - z[j]) ** 2, -1)), -1.0)
    centres = np.array(centres)
    for _ in range(steps):
        groups = np.argmin(((z[:, None] - centres[None]) ** 2).sum(-1), -1)
        for g in range(k):
            members = valid & (groups == g)
            if members.any():
                centres[g] = z[members].mean(0)
    return np.argmin(((z[:, None] - centres[None]) ** 2).sum(-1), -1)


def _same_partition(a, b, mask):
    """True when the groups a and b split the masked entries the same way (labels aside)."""
    a, b = np.asarray(a)[mask], np.asarray(b)[mask]
    return all(len(set(b[a == g])) == 1 for g in set(a)) and len(set(a)) == len(set(b))


def test_kmeans_groups_finds_separated_blobs_and_ignores_invalid_entries():
    rng = np.random.default_rng(0)
    centres = np.array([[-0.8, -0.8], [0.8, -0.6], [0.0, 0.8]])
    truth = rng.integers(0, 3, 90)
    z = centres[truth] + 0.05 * rng.standard_normal((90, 2))
    valid = np.ones(90, bool)
    # invalid entries far away must neither seed nor move a centre
    z_bad = np.concatenate([z, np.full((10, 2), 50.0)])
    valid_bad = np.concatenate([valid, np.zeros(10, bool)])
    groups = np.asarray(jax.jit(kmeans_groups, static_argnums=2)(z_bad, valid_bad, 3))
    assert groups.shape == (100,) and groups.dtype == np.int32
    assert _same_partition(groups[:90], truth, valid)
    assert groups[0] == 0  # the first valid entry (the buffer's best) anchors group 0
    np.testing.assert_array_equal(groups[:90], np.asarray(kmeans_groups(z, valid, 3)))


def test_kmeans_groups_matches_a_float64_reference_on_random_entries():
    rng = np.random.default_rng(1)
    for trial in range(5):
        z = rng.uniform(-1, 1, (64, 4)).astype(np.float32)
        valid = rng.uniform(size=64) < 0.8
        valid[0] = trial % 2 == 0  # the first valid entry need not be entry 0
        got = np.asarray(kmeans_groups(z, valid, 5, steps=6))
        ref = _kmeans_reference(z, valid, 5, 6)
        assert _same_partition(got, ref, valid), trial
        assert got[np.argmax(valid)] == 0


def test_kmeans_groups_edge_cases_and_errors():
    z = np.zeros((6, 2), np.float32)
    # fewer distinct entries than groups, and no valid entry at all: still defined
    np.testing.assert_array_equal(kmeans_groups(z, np.ones(6, bool), 4), 0)
    np.testing.assert_array_equal(kmeans_groups(z, np.zeros(6, bool), 4), 0)
    batched = jax.vmap(kmeans_groups, (0, 0, None))(np.stack([z, z + 1.0]), np.ones((2, 6), bool), 2)
    assert batched.shape == (2, 6)
    for bad in (0, True, 1.5):
        with pytest.raises(ValueError, match="num_groups"):
            kmeans_groups(z, np.ones(6, bool), bad)
    with pytest.raises(ValueError, match="steps"):
        kmeans_groups(z, np.ones(6, bool), 2, steps=-1)
    with pytest.raises(ValueError, match=r"expected z \(M, D\)"):
        kmeans_groups(z[0], np.ones(6, bool), 2)


def test_grouped_importance_weights_against_closed_form():
    rng = np.random.default_rng(2)
    r = rng.normal(0, 3, 12).astype(np.float32)
    log_p = rng.normal(0, 1, 12).astype(np.float32)
    valid = np.array([1, 1, 1, 0, 1, 1, 1, 1, 0, 1, 1, 1], bool)
    groups = np.array([0, 1, 2, 0, 0, 1, 2, 2, 3, 1, 0, 2])  # group 3 holds only an invalid entry
    w = np.asarray(importance_weights(r, log_p, valid, groups, 4))
    logits = np.asarray(r, np.float64) - log_p
    ref = np.zeros(12)
    for g in range(3):
        m = valid & (groups == g)
        ref[m] = np.exp(logits[m] - logits[m].max()) / np.exp(logits[m] - logits[m].max()).sum() / 3
    np.testing.assert_allclose(w, ref, rtol=1e-5, atol=1e-7)
    assert w.sum() == pytest.approx(1.0, abs=1e-6) and np.all(w[~valid] == 0)
    # one group is METHOD's weight; no valid entry gives zeros
    np.testing.assert_allclose(importance_weights(r, log_p, valid, np.zeros(12, int), 1),
                               importance_weights(r, log_p, valid), rtol=1e-6, atol=1e-8)
    np.testing.assert_array_equal(importance_weights(r, log_p, np.zeros(12, bool), groups, 4), 0.0)
    # a sharp reward: METHOD's weights are one-hot on the best entry, the grouped ones on each group's best
    sharp = np.array([0.0, -1e4, -2e4, 0.0, -3e4, -1e3, -5e3, -4e4, 0.0, -2e3, -9e3, -7e3], np.float32)
    assert float(np.max(importance_weights(sharp, 0 * log_p, valid))) == pytest.approx(1.0)
    w_sharp = np.asarray(importance_weights(sharp, 0 * log_p, valid, groups, 4))
    np.testing.assert_allclose(np.sort(w_sharp)[-3:], 1 / 3, rtol=1e-6)
    with pytest.raises(ValueError, match="num_groups"):
        importance_weights(r, log_p, valid, groups)


def test_trainer_weight_groups():
    """K = 1 reproduces METHOD's weights (the same run); K = 4 runs, moves θ and stays finite;
    an elite as large as the buffer is the whole buffer, a smaller one another run."""
    with pytest.raises(ValueError, match="weight_groups"):
        TrainConfig(weight_groups=-1)
    with pytest.raises(ValueError, match="weight_group_elite needs weight_groups"):
        TrainConfig(weight_group_elite=8)
    target = envs.make_target("gmm")
    flow = make_flow("affine", target.dim, num_layers=2, hidden=16, depth=1, box=(target.low, target.high))
    cfg = TrainConfig(batch_size=128, inner_iters=3, buffer_size=32)
    hyper = default_hyper(decay_epochs=0.0, beta=2.0, flow_lr=1e-2)  # the M-projection from epoch 0
    runs = {}
    for k, elite in ((0, 0), (1, 0), (4, 0), (4, 32), (4, 8)):
        trainer = make_trainer(flow, target, dataclasses.replace(cfg, weight_groups=k, weight_group_elite=elite))
        state = jax.jit(trainer.init)(jax.random.key(3), hyper)
        runs[k if not elite else (k, elite)] = jax.jit(trainer.run_chunk, static_argnums=1)(state, 3)
    for a, b, c in zip(*(jax.tree.leaves(runs[k][0].flow_params) for k in (4, (4, 32), (4, 8)))):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, c) for a, c in
               zip(jax.tree.leaves(runs[4][0].flow_params), jax.tree.leaves(runs[(4, 8)][0].flow_params)))
    for a, b in zip(jax.tree.leaves(runs[0][0].flow_params), jax.tree.leaves(runs[1][0].flow_params)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    moved = [float(jnp.max(jnp.abs(a - b))) for a, b in
             zip(jax.tree.leaves(runs[0][0].flow_params), jax.tree.leaves(runs[4][0].flow_params))]
    assert max(moved) > 1e-5  # the grouped pull is another update
    assert all(bool(jnp.all(jnp.isfinite(v))) for v in jax.tree.leaves(runs[4][0].flow_params))
    assert int(jnp.sum(runs[4][1]["update_skipped"])) == 0
