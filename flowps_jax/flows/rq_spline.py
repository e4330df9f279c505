"""Rational-quadratic spline on [-b, b], identity outside (Durkan et al. 2019).

Wraps ``distrax.RationalQuadraticSpline`` (3K + 1 parameters: K widths, K heights,
K + 1 knot slopes) with boundary slopes fixed to 1, so the map and its derivative
are continuous at +-b and the identity outside. distrax wants a scalar range, so
the spline is built on [-1, 1] and conjugated with the per-dimension bound:

    y = b * s(x / b),     log|dy/dx| = log s'(x / b)

(the two scalings cancel in the log-det). All-zero parameters give the identity.
"""

from __future__ import annotations

import distrax
import jax
import jax.numpy as jnp


def num_params(num_bins: int) -> int:
  return 3 * num_bins + 1


def rq_spline(params: jax.Array, bound: jax.Array | float) -> distrax.Bijector:
  """Scalar bijector: params (..., 3K+1), bound broadcasting with x."""
  bound = jnp.asarray(bound, params.dtype)
  spline = distrax.RationalQuadraticSpline(
      params, range_min=-1.0, range_max=1.0, boundary_slopes="identity")
  return distrax.Chain([
      distrax.ScalarAffine(shift=0.0, scale=bound),
      spline,
      distrax.ScalarAffine(shift=0.0, scale=1.0 / bound),
  ])
