"""Targets with a context: rewards r(x, c) of an action x given a context c (a task parameter).

The conditional method draws contexts c_i from a context distribution and one or more actions
per context from the policy p(x | c_i); the target is seen only through the batched reward
r(x_i, c_i).  A ``ContextTarget`` carries that reward, the action box, the context box and the
context distribution's sampler; ``grasp7_pose`` (envs/grasp.py) is the grasp with the brick's
pose on the tray as the context.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["ContextTarget", "uniform_contexts"]


@dataclasses.dataclass(frozen=True, eq=False)
class ContextTarget:
    """A black-box target with a context (the ``Target`` of envs/targets.py with c added).

    Attributes:
      name: registry name.
      dim: D, the action's dimension.  context_dim: C, the context's.
      low, high: (D,) float32 action box.  context_low, context_high: (C,) float32 box of
        the context distribution.
      reward: (x (N, D), c (N, C)) -> (N,) float32, r(x, c) = log q~(x | c); pure, batched,
        jittable and vmappable (row i of x is evaluated under row i of c).
      rollout: (x, c) -> (reward (N,), success (N,) bool, info dict of (N, ...) arrays):
        ``reward`` with the outcome behind it.
      sample_contexts: (key, n) -> (n, C) float32 draws of the context distribution
        (n static); jittable.
      evaluate: (key, x (S, D), c (S, C), log_prob_fn=None, alpha=1.0) -> dict of float32
        scalars over the given (action, context) pairs; jittable.
      info: extra facts (config, backend, reference, default context, ...).
    """

    name: str
    dim: int
    context_dim: int
    low: np.ndarray
    high: np.ndarray
    context_low: np.ndarray
    context_high: np.ndarray
    reward: Callable
    rollout: Callable
    sample_contexts: Callable
    evaluate: Callable
    info: dict = dataclasses.field(default_factory=dict)


def uniform_contexts(low: np.ndarray, high: np.ndarray) -> Callable:
    """The sampler (key, n) -> (n, C) float32 of the uniform distribution on [low, high)."""
    low = np.asarray(low, np.float32)
    high = np.asarray(high, np.float32)
    if low.shape != high.shape or low.ndim != 1 or not np.all(low < high):
        raise ValueError(f"a context box needs low < high, both (C,), got {low} and {high}")

    def sample(key: jax.Array, n: int) -> jax.Array:
        return jax.random.uniform(key, (n, low.shape[0]), jnp.float32, jnp.asarray(low),
                                  jnp.asarray(high))

    return sample
