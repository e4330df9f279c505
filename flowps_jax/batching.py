"""Batched simulators under ``jax.vmap``: one flat batch instead of nested batch axes.

A simulator written for a batch, ``fn(x)`` with x (N, d) -> outputs with leading axis N (the
MJX grasp rollout: ``jax.vmap`` over N attempts of a ``lax.scan`` of physics steps), is
vmapped again when a sweep runs several seeds or hyperparameters as one program
(``flowps_jax.sweep.GridRunner``).  JAX then batches every operation of the simulator over
two axes (S, N).  That is correct but not what the hardware wants: the simulator's own
``while_loop``\\s (MJX's Newton solver), gathers and scatters get a second batch dimension, and
on the GPU the vmapped grasp7 step of 4 seeds x 2,000 attempts ran 8.1x as long as one seed's
(benchmarks/grasp_sim.md).  ``merge_vmap_axes(fn)`` gives ``fn`` a batching rule
(``jax.custom_batching.custom_vmap``) that reshapes the vmapped (S, N, d) input to one batch of
S*N, calls ``fn`` once and splits the outputs back to (S, N, ...): under vmap the simulator sees
exactly the program of a single larger batch.  Nested vmaps merge level by level, so a
(H, S, N, d) grid becomes one batch of H*S*N.

Valid for any ``fn`` that treats the rows of its batch independently (each output row depends
on its input row only), which is what a batched simulator of independent attempts is; the
outputs are then identical to the nested vmap's.  Not differentiable (a simulator's reward is
a black box to the method; nothing differentiates it).
"""

from __future__ import annotations

from typing import Any, Callable

import jax

__all__ = ["merge_vmap_axes"]


def merge_vmap_axes(fn: Callable[[jax.Array], Any]) -> Callable[[jax.Array], Any]:
    """``fn`` (x (N, ...) -> pytree of (N, ...) arrays), with vmapped axes merged into N.

    Under ``jax.vmap`` over an axis of size S, the result computes ``fn`` on x reshaped
    (S, N, ...) -> (S*N, ...) and reshapes every output leaf (S*N, ...) -> (S, N, ...).  An
    input that is not batched (the same x for every vmapped member) is computed once and
    returned unbatched.
    """

    @jax.custom_batching.custom_vmap
    def merged(x):
        return fn(x)

    @merged.def_vmap
    def _rule(axis_size, in_batched, x):
        (x_batched,) = in_batched
        if not x_batched:
            out = merged(x)
            return out, jax.tree.map(lambda _: False, out)
        if x.ndim < 2:
            raise ValueError(f"merge_vmap_axes needs a batch axis under vmap, got x of shape "
                             f"{x.shape[1:]} per vmapped member")
        n = x.shape[1]
        out = merged(x.reshape((axis_size * n,) + x.shape[2:]))
        out = jax.tree.map(lambda a: a.reshape((axis_size, n) + a.shape[1:]), out)
        return out, jax.tree.map(lambda _: True, out)

    merged.__doc__ = fn.__doc__
    return merged
