"""Element-wise affine transform of a RealNVP coupling layer (thesis §3.3.1).

The conditioner gives two numbers per dimension, (t, s_raw), and the transform is

    y = exp(s) * x + t,     s = log(10) * tanh(s_raw)   so that exp(s) in [0.1, 10],
    log|dy/dx| = s.

The bounded log-scale (METHOD.md §2) keeps stacked layers from blowing up; zero
parameters give the identity.
"""

from __future__ import annotations

import math

import distrax
import jax
import jax.numpy as jnp

NUM_PARAMS = 2
LOG_SCALE_BOUND = math.log(10.0)


def bounded_log_scale(raw: jax.Array) -> jax.Array:
    """log-scale in [-log 10, log 10]; 0 at raw = 0."""
    return LOG_SCALE_BOUND * jnp.tanh(raw)


def bounded_affine(params: jax.Array) -> distrax.ScalarAffine:
    """Scalar affine bijector from params (..., 2) = (shift, raw log-scale)."""
    return distrax.ScalarAffine(
        shift=params[..., 0], log_scale=bounded_log_scale(params[..., 1]))
