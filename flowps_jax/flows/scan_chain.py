"""A chain of identically structured layers run with ``jax.lax.scan``.

``ScanChain(make_layer, stacked)`` is the bijector make_layer(stacked[L-1]) o ... o
make_layer(stacked[0]): ``stacked`` is a pytree whose leaves have a leading axis of
length L (layer parameters created with ``jax.vmap`` over init, plus per-layer
constants such as masks and permutations), and ``make_layer`` builds one distrax
bijector from one slice. The forward pass scans over layers 0..L-1, the inverse scans
in reverse, each accumulating log|det J|. The layer is traced once, so compile time
does not grow with L (flowjax does the same with equinox). ``unroll`` is passed to
``lax.scan``; ``unroll=True`` traces every layer, i.e. the program of a Python loop
(benchmarks/flows.py compares the two).
"""

from __future__ import annotations

from typing import Any, Callable

import distrax
import jax
import jax.numpy as jnp


class ScanChain(distrax.Bijector):
    """event_ndims 1 bijector: a scanned stack of layers."""

    def __init__(self, make_layer: Callable[[Any], distrax.Bijector],
                 stacked: Any, unroll: int | bool = 1):
        super().__init__(event_ndims_in=1)
        self._make_layer = make_layer
        self._stacked = stacked
        self._unroll = unroll

    @property
    def num_layers(self) -> int:
        return jax.tree.leaves(self._stacked)[0].shape[0]

    def _run(self, x: jax.Array, inverse: bool):
        def step(carry, layer_inputs):
            z, logdet = carry
            layer = self._make_layer(layer_inputs)
            if inverse:
                z, ld = layer.inverse_and_log_det(z)
            else:
                z, ld = layer.forward_and_log_det(z)
            return (z, logdet + ld), None

        logdet0 = jnp.zeros(x.shape[:-1], x.dtype)
        (z, logdet), _ = jax.lax.scan(step, (x, logdet0), self._stacked,
                                      reverse=inverse, unroll=self._unroll)
        return z, logdet

    def forward_and_log_det(self, x: jax.Array):
        return self._run(x, inverse=False)

    def inverse_and_log_det(self, y: jax.Array):
        return self._run(y, inverse=True)
