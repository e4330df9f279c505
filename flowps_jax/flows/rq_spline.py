"""Rational-quadratic spline on [-b, b], identity outside (Durkan et al. 2019).

Wraps ``distrax.RationalQuadraticSpline`` with boundary slopes fixed to 1, so the map
and its derivative are continuous at +-b and the identity outside. Of distrax's 3K + 1
parameters (K widths, K heights, K + 1 knot slopes) the two edge slopes are then
never read, so the conditioner supplies only the 3K - 1 that matter,

    params (..., 3K - 1) = [K widths | K heights | K - 1 interior knot slopes],

and constant zeros stand in for the two edge slopes. distrax wants a scalar range,
so the spline is built on [-1, 1] and conjugated with the per-dimension bound:

    y = b * s(x / b),     log|dy/dx| = log s'(x / b)

(the two scalings cancel in the log-det). All-zero parameters give the identity.

Checkpoints written before the edge slopes were dropped carry 3K + 1 conditioner
outputs per dimension; ``legacy_edge_slope_columns`` names the 2 of them (per
dimension) that distrax ignored, so such a checkpoint converts exactly by deleting
those columns of the conditioner's output layer.
"""

from __future__ import annotations

import distrax
import jax
import jax.numpy as jnp
import numpy as np


def num_params(num_bins: int) -> int:
    return 3 * num_bins - 1


def legacy_edge_slope_columns(dim: int, num_bins: int) -> np.ndarray:
    """Indices (2 D,) of the unused edge slopes in the earlier (D * (3K + 1),) output.

    Each dimension's block of 3K + 1 held [widths | heights | K + 1 slopes]; the first
    and last slopes (offsets 2K and 3K in the block) were overwritten by distrax.
    """
    block = 3 * num_bins + 1
    return np.sort(np.concatenate([np.arange(dim) * block + 2 * num_bins,
                                   np.arange(dim) * block + 3 * num_bins]))


def rq_spline(params: jax.Array, bound: jax.Array | float) -> distrax.Bijector:
    """Scalar bijector: params (..., 3K-1), bound broadcasting with x."""
    size = params.shape[-1]
    if size % 3 != 2:
        raise ValueError(
            f"rq_spline needs 3K - 1 parameters per dimension, got {size}")
    k = (size + 1) // 3
    bound = jnp.asarray(bound, params.dtype)
    edge = jnp.zeros(params.shape[:-1] + (1,), params.dtype)
    full = jnp.concatenate([params[..., :2 * k], edge, params[..., 2 * k:], edge],
                           axis=-1)
    spline = distrax.RationalQuadraticSpline(
        full, range_min=-1.0, range_max=1.0, boundary_slopes="identity")
    return distrax.Chain([
        distrax.ScalarAffine(shift=0.0, scale=bound),
        spline,
        distrax.ScalarAffine(shift=0.0, scale=1.0 / bound),
    ])
