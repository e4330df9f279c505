"""Replay buffer with the Gaussian-kernel duplicate filter (thesis §4.4)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flowps_jax.buffer import PC_MAX, make_buffer, pc_from_radius, radius_from_pc


def _reference_filter(x, r, valid, rho, capacity, low=None, high=None):
    """Float64 sequential greedy filter: best reward first, skip those within rho."""
    x = np.asarray(x, np.float64)
    r = np.asarray(r, np.float64)
    if low is not None:
        low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
        z = 2.0 * (x - low) / (high - low) - 1.0
    else:
        z = x
    kept = []
    for i in sorted(np.flatnonzero(valid), key=lambda i: -r[i]):
        if len(kept) == capacity:
            break
        if all(np.linalg.norm(z[i] - z[j]) >= rho for j in kept):
            kept.append(i)
    return kept


def _as_set(state):
    valid = np.asarray(state.valid)
    return {(tuple(np.round(x, 5)), round(float(r), 5)) for x, r in zip(np.asarray(state.x)[valid], np.asarray(state.r)[valid])}


@pytest.mark.parametrize("method", ["fixed_point", "scan"])
def test_hand_made_points(method):
    buf = make_buffer(4, 2, method=method)
    add = jax.jit(buf.add)
    x = jnp.array([[0.0, 0.0], [0.05, 0.0], [1.0, 1.0], [1.0, 1.08], [3.0, 0.0]])
    r = jnp.array([1.0, 2.0, 0.5, 0.7, -1.0])
    state = add(buf.init(), x, r, 0.1)
    # (0,0)/(0.05,0) are duplicates: keep r=2; (1,1)/(1,1.08): keep r=0.7; (3,0) alone.
    assert int(state.valid.sum()) == 3
    np.testing.assert_allclose(state.r[:3], [2.0, 0.7, -1.0])
    np.testing.assert_allclose(state.x[:3], [[0.05, 0.0], [1.0, 1.08], [3.0, 0.0]])
    assert not bool(state.valid[3])
    # Just outside rho: both stay.
    state = add(buf.init(), jnp.array([[0.0, 0.0], [0.0, 0.1001]]), jnp.array([1.0, 0.0]), 0.1)
    assert int(state.valid.sum()) == 2


def test_across_epochs_keeps_the_best_of_old_and_new():
    buf = make_buffer(3, 1)
    add = jax.jit(buf.add)
    s = add(buf.init(), jnp.array([[0.0], [5.0]]), jnp.array([1.0, 1.0]), 0.5)
    s = add(s, jnp.array([[0.2], [5.3], [9.0]]), jnp.array([3.0, 0.5, 0.0]), 0.5)
    # 0.2 (r=3) replaces 0.0; 5.0 (r=1) beats 5.3; 9.0 is new.
    assert bool(jnp.all(s.valid))
    np.testing.assert_allclose(s.r, [3.0, 1.0, 0.0])
    np.testing.assert_allclose(s.x[:, 0], [0.2, 5.0, 9.0])


def test_capacity_keeps_largest_rewards():
    buf = make_buffer(3, 1)
    x = jnp.arange(6.0)[:, None]
    r = jnp.array([0.0, 5.0, 1.0, 4.0, 2.0, 3.0])
    s = jax.jit(buf.add)(buf.init(), x, r, 0.5)
    np.testing.assert_allclose(s.r, [5.0, 4.0, 3.0])
    np.testing.assert_allclose(s.x[:, 0], [1.0, 3.0, 5.0])


def test_invalid_and_nonfinite_never_enter():
    buf = make_buffer(5, 1)
    x = jnp.array([[0.0], [1.0], [2.0], [3.0]])
    r = jnp.array([jnp.nan, jnp.inf, 1.0, 9.0])
    mask = jnp.array([True, True, True, False])
    s = jax.jit(buf.add)(buf.init(), x, r, 0.1, mask)
    assert int(s.valid.sum()) == 1
    np.testing.assert_allclose(s.x[0], [2.0])
    assert bool(jnp.all(jnp.isfinite(s.r))) and bool(jnp.all(jnp.isfinite(s.x)))


def test_box_normalisation():
    # Box [0, 10] x [0, 1]: a step of 1.0 along x is 0.2 in [-1, 1] units, a step of
    # 0.05 along y is 0.1.
    buf = make_buffer(4, 2, low=[0.0, 0.0], high=[10.0, 1.0])
    x = jnp.array([[5.0, 0.5], [5.5, 0.5], [5.0, 0.6]])
    r = jnp.array([3.0, 2.0, 1.0])
    s = jax.jit(buf.add)(buf.init(), x, r, 0.15)
    # distances: (0)-(1): 0.1 < 0.15 -> duplicate; (0)-(2): 0.2 -> stays.
    np.testing.assert_allclose(s.r[: int(s.valid.sum())], [3.0, 1.0])


@pytest.mark.parametrize("method", ["fixed_point", "scan"])
@pytest.mark.parametrize("prefilter", [None, -1])
def test_matches_float64_reference_over_epochs(method, prefilter):
    low, high = np.array([-10.0, -10.0]), np.array([10.0, 10.0])
    buf = make_buffer(16, 2, low=low, high=high, prefilter=prefilter, method=method)
    add = jax.jit(buf.add)
    rng = np.random.default_rng(0)
    state = buf.init()
    held_x, held_r = np.zeros((0, 2)), np.zeros((0,))
    rho = 0.2
    for _ in range(4):
        x = rng.normal(size=(64, 2)) * 2.0
        r = -np.sum(x**2, -1) + 0.1 * rng.normal(size=64)
        state = add(state, jnp.asarray(x, jnp.float32), jnp.asarray(r, jnp.float32), rho)
        allx, allr = np.concatenate([held_x, x]), np.concatenate([held_r, r])
        if prefilter is not None:  # the reference sees the same top-2M of the batch
            top = np.argsort(-r)[:32]
            allx, allr = np.concatenate([held_x, x[top]]), np.concatenate([held_r, r[top]])
        kept = _reference_filter(allx, allr, np.ones(len(allr), bool), rho, 16, low, high)
        held_x, held_r = allx[kept], allr[kept]
        np.testing.assert_array_equal(np.asarray(state.valid), np.arange(16) < len(kept))
        np.testing.assert_allclose(state.r[: len(kept)], held_r, rtol=1e-6)
        np.testing.assert_allclose(state.x[: len(kept)], held_x, rtol=1e-6)
        # the kept set is rho-separated in the normalised box
        z = np.asarray(state.x)[: len(kept)] / 10.0
        d = np.linalg.norm(z[:, None] - z[None], axis=-1) + np.eye(len(kept)) * 10
        assert d.min() >= rho * (1 - 1e-6)


def test_fixed_point_handles_long_suppression_chains():
    # Points on a line 0.9 rho apart with decreasing reward: the greedy answer keeps
    # every other one, a chain as long as the batch.
    n = 41
    x = (jnp.arange(n) * 0.09)[:, None]
    r = -jnp.arange(n, dtype=jnp.float32)
    buf = make_buffer(n, 1, prefilter=None)
    s = jax.jit(buf.add)(buf.init(), x, r, 0.1)
    np.testing.assert_allclose(s.x[: int(s.valid.sum()), 0], np.arange(0, n, 2) * 0.09, rtol=1e-6)


def test_vmap_over_rho():
    buf = make_buffer(8, 1)
    x = jnp.linspace(0.0, 1.0, 11)[:, None]
    r = jnp.linspace(1.0, 0.0, 11)
    states = jax.jit(jax.vmap(buf.add, in_axes=(None, None, None, 0)))(buf.init(), x, r, jnp.array([0.05, 0.15, 0.35]))
    np.testing.assert_array_equal(states.valid.sum(-1), [8, 6, 3])


def test_radius_from_pc():
    for rho in [0.01, 0.1, 1.0, 3.0]:
        p_c = math.exp(-0.5 * rho**2) / math.sqrt(2 * math.pi)
        np.testing.assert_allclose(jax.jit(radius_from_pc)(p_c), rho, rtol=2e-3)
        np.testing.assert_allclose(jax.jit(pc_from_radius)(rho), p_c, rtol=1e-6)
    for bad in [0.0, -0.1, PC_MAX, 0.5]:
        with pytest.raises(ValueError, match="p_c"):
            radius_from_pc(bad)
    # traced: clipped, finite
    out = jax.jit(radius_from_pc)(jnp.array([0.5, 0.0]))
    assert bool(jnp.all(jnp.isfinite(out))) and float(out[0]) >= 0.0


def test_constructor_validation():
    with pytest.raises(ValueError, match="capacity"):
        make_buffer(0, 2)
    with pytest.raises(ValueError, match="dim"):
        make_buffer(4, 0)
    with pytest.raises(ValueError, match="method"):
        make_buffer(4, 2, method="bubble")
    with pytest.raises(ValueError, match="high > low"):
        make_buffer(4, 2, low=[0.0, 1.0], high=[1.0, 1.0])
    with pytest.raises(ValueError, match="prefilter"):
        make_buffer(4, 2, prefilter=0)
