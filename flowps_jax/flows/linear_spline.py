"""Piecewise-linear monotone spline on [-b, b], identity outside (thesis §3.3.2).

Müller et al. 2019, "Neural importance sampling", piecewise-linear coupling. In the
unit coordinate t = (x + b) / (2b) in [0, 1] the interval is cut into K bins of equal
width w = 1/K. The K parameters are logits of the bin masses

    Q = (1 - eps) * softmax(logits) + eps / K        (eps = MIN_DENSITY, so pdf >= eps)

The pdf on [0, 1] is q(t) = Q_k / w in bin k = floor(K t), and the map is its CDF

    C(t) = sum_{j<k} Q_j + alpha * Q_k,   alpha = K t - k,
    y = 2b * C(t) - b,     log|dy/dx| = log(K Q_k).

At a knot the map has two one-sided slopes; which one a pass returns there is decided by
float rounding, so log|dx/dy| of the inverse equals -log|dy/dx| of the forward only off the
knots (a set of measure zero; the knots sit at fixed x-positions -b + 2bj/K).
For |x| >= b the map is the identity with log-det 0; C(0) = 0 and C(1) = 1, so the map
is continuous at +-b (its derivative jumps there, the density stays finite). All-zero
logits give the identity. ``bound`` broadcasts against x (per-dimension bounds).

Caveat (measured, see flowps_jax/pretrain.py): the density of a flow of these layers
is piecewise constant in x with jumps at knots that move with the parameters, so
log p(x; theta) at a fixed x is discontinuous in theta and pathwise gradients of
maximum-likelihood losses miss the jumps (the fit to a uniform drifts away). In the
sampling direction the bins of the layer next to the base are fixed in base space.
With a N(0, 1) base and b = 10, K = 8 equal bins put the base mass into ~3 bins.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from flowps_jax.flows.spline_utils import ScalarSpline, clamp, select

MIN_DENSITY = 1e-4


def num_params(num_bins: int) -> int:
    return num_bins


def _bin_masses(logits: jax.Array) -> jax.Array:
    k = logits.shape[-1]
    return (1.0 - MIN_DENSITY) * jax.nn.softmax(logits, axis=-1) + MIN_DENSITY / k


def _forward(x, logits, bound):
    """x (...), logits (..., K), bound broadcasting with x -> (y, log|dy/dx|)."""
    k = logits.shape[-1]
    q = _bin_masses(logits)
    cdf_left = jnp.cumsum(q, axis=-1) - q
    inside = jnp.abs(x) < bound
    t = clamp((x + bound) / (2.0 * bound), 0.0, 1.0)
    idx = jnp.clip(jnp.floor(t * k), 0, k - 1)
    onehot = (jnp.arange(k, dtype=x.dtype) == idx[..., None]).astype(q.dtype)
    q_bin = select(onehot, q)
    y_in = 2.0 * bound * (select(onehot, cdf_left) + (t * k - idx) * q_bin) - bound
    return jnp.where(inside, y_in, x), jnp.where(inside, jnp.log(q_bin * k), 0.0)


def _inverse(y, logits, bound):
    """y (...), logits (..., K), bound broadcasting with y -> (x, log|dx/dy|)."""
    k = logits.shape[-1]
    q = _bin_masses(logits)
    cdf_right = jnp.cumsum(q, axis=-1)
    inside = jnp.abs(y) < bound
    s = clamp((y + bound) / (2.0 * bound), 0.0, 1.0)
    idx = jnp.clip(jnp.sum(s[..., None] >= cdf_right[..., :-1], axis=-1), 0, k - 1)
    onehot = (jnp.arange(k) == idx[..., None]).astype(q.dtype)
    q_bin = select(onehot, q)
    alpha = clamp((s - select(onehot, cdf_right - q)) / q_bin, 0.0, 1.0)
    x_in = 2.0 * bound * (idx + alpha) / k - bound
    return jnp.where(inside, x_in, y), jnp.where(inside, -jnp.log(q_bin * k), 0.0)


class LinearSpline(ScalarSpline):
    """Scalar (event_ndims 0) piecewise-linear spline bijector.

    params: (..., K) bin-mass logits; bound: scalar or array broadcasting with x.
    """

    _forward = staticmethod(_forward)
    _inverse = staticmethod(_inverse)

    @staticmethod
    def _check_params(params: jax.Array) -> None:
        if params.shape[-1] < 2:
            raise ValueError(f"need at least 2 bins, got params.shape={params.shape}")
