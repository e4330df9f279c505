"""Small helpers shared by the piecewise-linear and piecewise-quadratic splines."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def clamp(a: jax.Array, low, high) -> jax.Array:
    """clip(a, low, high) whose gradient is 1 (not jnp.clip's 1/2) at a = low or
    a = high, so points exactly on a knot keep their full derivative."""
    return jnp.where(a < low, low, jnp.where(a > high, high, a))


def select(onehot: jax.Array, values: jax.Array) -> jax.Array:
    """values[..., idx] written as a one-hot contraction over the last axis; it is
    cheap to differentiate (no gather/scatter), which keeps compile times low."""
    return jnp.sum(onehot * values, axis=-1)
