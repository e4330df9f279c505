"""Small helpers shared by the piecewise-linear and piecewise-quadratic splines: the
one-hot select, a clamp with full gradient, and their common bijector class."""

from __future__ import annotations

from typing import Callable

import distrax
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


class ScalarSpline(distrax.Bijector):
    """Scalar (event_ndims 0) spline bijector on [-bound, bound], identity outside.

    A subclass names its maps as static methods ``_forward(x, params, bound)`` and
    ``_inverse(y, params, bound)``, each returning (value, log|derivative|), and its
    parameter rule ``_check_params(params)`` (raises ValueError on a bad last axis).
    params: (..., P) per-dimension spline parameters; bound: scalar or array broadcasting
    with x.
    """

    _forward: Callable
    _inverse: Callable

    @staticmethod
    def _check_params(params: jax.Array) -> None:
        raise NotImplementedError

    def __init__(self, params: jax.Array, bound: jax.Array | float):
        self._check_params(params)
        super().__init__(event_ndims_in=0)
        self._params = params
        self._bound = jnp.asarray(bound, params.dtype)

    def forward_and_log_det(self, x: jax.Array):
        return type(self)._forward(x, self._params, self._bound)

    def inverse_and_log_det(self, y: jax.Array):
        return type(self)._inverse(y, self._params, self._bound)
