"""Fixed permutation of the event's coordinates: y = x[..., perm], log-det 0."""

from __future__ import annotations

import distrax
import jax
import jax.numpy as jnp


class Permute(distrax.Bijector):
    """event_ndims 1 permutation. perm and its inverse are (D,) int arrays (may be
    traced, e.g. sliced from a stack of permutations inside ``lax.scan``)."""

    def __init__(self, perm: jax.Array, inv_perm: jax.Array):
        super().__init__(event_ndims_in=1, is_constant_jacobian=True)
        self._perm = perm
        self._inv_perm = inv_perm

    def forward_and_log_det(self, x: jax.Array):
        return (jnp.take(x, self._perm, axis=-1),
                jnp.zeros(x.shape[:-1], x.dtype))

    def inverse_and_log_det(self, y: jax.Array):
        return (jnp.take(y, self._inv_perm, axis=-1),
                jnp.zeros(y.shape[:-1], y.dtype))
