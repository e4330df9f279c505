"""Piecewise-linear monotone spline on [-b, b], identity outside (thesis §3.3.2).

Müller et al. 2019, "Neural importance sampling", piecewise-linear coupling. In the
unit coordinate t = (x + b) / (2b) in [0, 1] the interval is cut into K bins of equal
width w = 1/K. The K parameters are logits of the bin masses

    Q = (1 - eps) * softmax(logits) + eps / K        (eps = MIN_DENSITY, so pdf >= eps)

The pdf on [0, 1] is q(t) = Q_k / w in bin k = floor(K t), and the map is its CDF

    C(t) = sum_{j<k} Q_j + alpha * Q_k,   alpha = K t - k,
    y = 2b * C(t) - b,     log|dy/dx| = log(K Q_k).

For |x| >= b the map is the identity with log-det 0; C(0) = 0 and C(1) = 1, so the map
is continuous at +-b (its derivative jumps there, the density stays finite). All-zero
logits give the identity. ``bound`` broadcasts against x (per-dimension bounds).
"""

from __future__ import annotations

import distrax
import jax
import jax.numpy as jnp

MIN_DENSITY = 1e-4


def num_params(num_bins: int) -> int:
  return num_bins


def _bin_masses(logits: jax.Array) -> jax.Array:
  k = logits.shape[-1]
  return (1.0 - MIN_DENSITY) * jax.nn.softmax(logits) + MIN_DENSITY / k


def _forward(x, logits, bound):
  """Scalar x, logits (K,), scalar bound -> (y, log|dy/dx|)."""
  k = logits.shape[-1]
  q = _bin_masses(logits)
  cdf = jnp.concatenate([jnp.zeros((1,), q.dtype), jnp.cumsum(q)])
  inside = jnp.abs(x) < bound
  t = jnp.clip((x + bound) / (2.0 * bound), 0.0, 1.0)
  idx = jnp.clip(jnp.floor(t * k).astype(jnp.int32), 0, k - 1)
  alpha = t * k - idx
  y_in = 2.0 * bound * (cdf[idx] + alpha * q[idx]) - bound
  logdet_in = jnp.log(q[idx] * k)
  return jnp.where(inside, y_in, x), jnp.where(inside, logdet_in, 0.0)


def _inverse(y, logits, bound):
  """Scalar y, logits (K,), scalar bound -> (x, log|dx/dy|)."""
  k = logits.shape[-1]
  q = _bin_masses(logits)
  cdf = jnp.concatenate([jnp.zeros((1,), q.dtype), jnp.cumsum(q)])
  inside = jnp.abs(y) < bound
  s = jnp.clip((y + bound) / (2.0 * bound), 0.0, 1.0)
  idx = jnp.clip(jnp.sum(s >= cdf[1:-1]), 0, k - 1)
  alpha = jnp.clip((s - cdf[idx]) / q[idx], 0.0, 1.0)
  x_in = 2.0 * bound * (idx + alpha) / k - bound
  logdet_in = -jnp.log(q[idx] * k)
  return jnp.where(inside, x_in, y), jnp.where(inside, logdet_in, 0.0)


_SIGNATURE = "(),(k),()->(),()"
_forward_v = jnp.vectorize(_forward, signature=_SIGNATURE)
_inverse_v = jnp.vectorize(_inverse, signature=_SIGNATURE)


class LinearSpline(distrax.Bijector):
  """Scalar (event_ndims 0) piecewise-linear spline bijector.

  params: (..., K) bin-mass logits; bound: scalar or array broadcasting with x.
  """

  def __init__(self, params: jax.Array, bound: jax.Array | float):
    if params.shape[-1] < 2:
      raise ValueError(f"need at least 2 bins, got params.shape={params.shape}")
    super().__init__(event_ndims_in=0)
    self._params = params
    self._bound = jnp.asarray(bound, params.dtype)

  def forward_and_log_det(self, x: jax.Array):
    return _forward_v(x, self._params, self._bound)

  def inverse_and_log_det(self, y: jax.Array):
    return _inverse_v(y, self._params, self._bound)
