"""flowps_jax.batching.merge_vmap_axes: vmapped axes merged into one flat batch."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flowps_jax.batching import merge_vmap_axes


def _simulator(shapes):
    """A row-independent batch function that records the batch shapes it is traced with."""

    def fn(x):
        shapes.append(tuple(x.shape))
        return {"r": jnp.sum(jnp.sin(x) * x, axis=-1), "y": 2.0 * x}, x[:, 0] > 0

    return fn


def test_nested_vmap_is_one_flat_call_with_the_flat_outputs():
    shapes = []
    fn = _simulator(shapes)
    merged = merge_vmap_axes(fn)
    x = jax.random.normal(jax.random.key(0), (3, 2, 5, 4))
    out = jax.jit(jax.vmap(jax.vmap(merged)))(x)
    assert shapes[-1] == (30, 4)  # the (3, 2) vmapped axes became part of the batch
    flat = jax.jit(fn)(x.reshape(30, 4))
    flat = jax.tree.map(lambda a: a.reshape((3, 2, 5) + a.shape[1:]), flat)
    jax.tree.map(np.testing.assert_array_equal, out, flat)  # bitwise: the same program
    nested = jax.vmap(jax.vmap(fn))(x)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6), out, nested)


def test_inside_a_vmapped_scan_and_unbatched_inputs():
    shapes = []
    merged = merge_vmap_axes(_simulator(shapes))

    def chunk(x0):
        def body(x, _):
            return x + 0.1 * merged(x)[0]["y"], None
        return jax.lax.scan(body, x0, None, length=3)[0]

    x = jax.random.normal(jax.random.key(1), (4, 6, 2))
    out = jax.jit(jax.vmap(chunk))(x)
    assert (24, 2) in shapes
    np.testing.assert_allclose(out, x * 1.2 ** 3, rtol=1e-5)
    # the same x for every vmapped member: computed once, returned unbatched (a fresh function:
    # jax >= 0.11 reuses the trace of ``merged`` at (6, 2) from the vmapped scan above)
    shapes.clear()
    merged = merge_vmap_axes(_simulator(shapes))
    r = jax.vmap(lambda s, y: s * merged(y)[0]["r"], in_axes=(0, None))(jnp.arange(3.0), x[0])
    assert shapes == [(6, 2)] and r.shape == (3, 6)


def test_scalar_per_member_is_refused():
    merged = merge_vmap_axes(lambda x: x * 2)
    with pytest.raises(ValueError, match="batch axis"):
        jax.vmap(merged)(jnp.ones(3))
