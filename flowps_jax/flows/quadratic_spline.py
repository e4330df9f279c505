"""Piecewise-quadratic monotone spline on [-b, b], identity outside (thesis §3.3.2).

Müller et al. 2019, "Neural importance sampling", piecewise-quadratic coupling. In the
unit coordinate t = (x + b) / (2b) in [0, 1], the 2K + 1 parameters are K bin-width
logits W^ and K + 1 vertex-height logits V^:

    W = (1 - K w_min) softmax(W^) + w_min                       (bin widths, sum 1)
    V_j = exp(V^_j) / sum_k (exp(V^_k) + exp(V^_{k+1})) / 2 * W_k   (pdf at the knots)
    V <- (1 - eps) V + eps                                      (pdf >= eps, still
                                                                 integrating to 1)

The pdf is linear within a bin: q(t) = lerp(V_k, V_{k+1}, alpha), with
alpha = (t - X_k) / W_k and X_k = sum_{j<k} W_j, and the map is its CDF

    C(t) = A_k + alpha V_k W_k + alpha^2 / 2 (V_{k+1} - V_k) W_k,
    A_k  = sum_{j<k} (V_j + V_{j+1}) / 2 * W_j,
    y = 2b C(t) - b,   log|dy/dx| = log q(t).

Inverse: for s = (y + b) / (2b) in bin k (A_k <= s < A_{k+1}) solve
a alpha^2 + beta alpha + c = 0 with a = (V_{k+1} - V_k) W_k / 2, beta = V_k W_k,
c = A_k - s <= 0, through the cancellation-free root

    alpha = 2 (-c) / (beta + sqrt(beta^2 - 4 a c)),

which stays exact as a -> 0 (linear pdf of zero slope) and never divides by a. The
discriminant equals (W_k q(t))^2 > 0.

For |x| >= b the map is the identity with log-det 0. All-zero parameters give the
identity. ``bound`` broadcasts against x (per-dimension bounds).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from flowps_jax.flows.spline_utils import ScalarSpline, clamp, select

MIN_BIN_WIDTH = 1e-4
MIN_DENSITY = 1e-4


def num_params(num_bins: int) -> int:
    return 2 * num_bins + 1


def spline_knots(params: jax.Array):
    """params (..., 2K+1) -> widths W (..., K), knot pdf V (..., K+1), knot x X and
    knot CDF A (..., K+1), all in unit coordinates on [0, 1]."""
    k = (params.shape[-1] - 1) // 2
    w_logits, v_logits = params[..., :k], params[..., k:]
    widths = (1.0 - k * MIN_BIN_WIDTH) * jax.nn.softmax(w_logits, axis=-1)
    widths = widths + MIN_BIN_WIDTH
    ev = jnp.exp(v_logits - jnp.max(v_logits, axis=-1, keepdims=True))
    area = jnp.sum(0.5 * (ev[..., :-1] + ev[..., 1:]) * widths, axis=-1,
                   keepdims=True)
    heights = (1.0 - MIN_DENSITY) * ev / area + MIN_DENSITY
    zero = jnp.zeros(params.shape[:-1] + (1,), params.dtype)
    knots_x = jnp.concatenate([zero, jnp.cumsum(widths, axis=-1)], axis=-1)
    bin_mass = 0.5 * (heights[..., :-1] + heights[..., 1:]) * widths
    knots_cdf = jnp.concatenate([zero, jnp.cumsum(bin_mass, axis=-1)], axis=-1)
    return widths, heights, knots_x, knots_cdf


def _forward(x, params, bound):
    """x (...), params (..., 2K+1), bound broadcasting with x -> (y, log|dy/dx|)."""
    widths, v, knots_x, knots_cdf = spline_knots(params)
    k = widths.shape[-1]
    inside = jnp.abs(x) < bound
    t = clamp((x + bound) / (2.0 * bound), 0.0, 1.0)
    idx = jnp.clip(jnp.sum(t[..., None] >= knots_x[..., 1:-1], axis=-1), 0, k - 1)
    onehot = (jnp.arange(k) == idx[..., None]).astype(widths.dtype)
    w = select(onehot, widths)
    v0, v1 = select(onehot, v[..., :-1]), select(onehot, v[..., 1:])
    alpha = clamp((t - select(onehot, knots_x[..., :-1])) / w, 0.0, 1.0)
    cdf = (select(onehot, knots_cdf[..., :-1]) + alpha * v0 * w
           + 0.5 * alpha**2 * (v1 - v0) * w)
    pdf = v0 + alpha * (v1 - v0)
    y_in = 2.0 * bound * cdf - bound
    return jnp.where(inside, y_in, x), jnp.where(inside, jnp.log(pdf), 0.0)


def _inverse(y, params, bound):
    """y (...), params (..., 2K+1), bound broadcasting with y -> (x, log|dx/dy|)."""
    widths, v, knots_x, knots_cdf = spline_knots(params)
    k = widths.shape[-1]
    inside = jnp.abs(y) < bound
    s = clamp((y + bound) / (2.0 * bound), 0.0, 1.0)
    idx = jnp.clip(jnp.sum(s[..., None] >= knots_cdf[..., 1:-1], axis=-1), 0,
                   k - 1)
    onehot = (jnp.arange(k) == idx[..., None]).astype(widths.dtype)
    w = select(onehot, widths)
    v0, v1 = select(onehot, v[..., :-1]), select(onehot, v[..., 1:])
    a = 0.5 * (v1 - v0) * w
    beta = v0 * w
    minus_c = clamp(s - select(onehot, knots_cdf[..., :-1]), 0.0, 1.0)
    # The exact discriminant is (w q(t))^2 >= (w min(v0, v1))^2 > 0; the floor only
    # removes rounding below that bound.
    disc = beta**2 + 4.0 * a * minus_c
    floor = (w * jnp.minimum(v0, v1))**2
    disc = jnp.where(disc < floor, floor, disc)
    alpha = clamp(2.0 * minus_c / (beta + jnp.sqrt(disc)), 0.0, 1.0)
    pdf = v0 + alpha * (v1 - v0)
    x_in = 2.0 * bound * (select(onehot, knots_x[..., :-1]) + alpha * w) - bound
    return jnp.where(inside, x_in, y), jnp.where(inside, -jnp.log(pdf), 0.0)


class QuadraticSpline(ScalarSpline):
    """Scalar (event_ndims 0) piecewise-quadratic spline bijector.

    params: (..., 2K+1) = (K width logits, K+1 vertex logits); bound: scalar or array
    broadcasting with x.
    """

    _forward = staticmethod(_forward)
    _inverse = staticmethod(_inverse)

    @staticmethod
    def _check_params(params: jax.Array) -> None:
        if params.shape[-1] < 5 or params.shape[-1] % 2 != 1:
            raise ValueError(
                f"params must have 2K+1 entries with K >= 2, got shape {params.shape}")
