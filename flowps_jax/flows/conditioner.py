"""MLP conditioner of a coupling layer (thesis §3.3.1: m(x_{<=d})).

The conditioner maps the masked input x (shape (..., D), transformed entries set
to zero) to the parameters of the element-wise transform, shape (..., D, P). The
input is divided by the spline bound b, so that it is O(1) on [-b, b]^D. The last
layer is initialised to zero, so every coupling layer starts at the identity (zero
parameters give the identity for all transforms of this package).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


class _MLP(nn.Module):
  """depth x Dense(hidden) + SiLU, then a zero-initialised Dense(D * P)."""

  hidden: int
  depth: int
  out_shape: tuple[int, int]

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    h = x
    for _ in range(self.depth):
      h = nn.silu(nn.Dense(self.hidden)(h))
    out = nn.Dense(
        int(np.prod(self.out_shape)),
        kernel_init=nn.initializers.zeros,
        bias_init=nn.initializers.zeros,
    )(h)
    return out.reshape(x.shape[:-1] + self.out_shape)


class Conditioner(NamedTuple):
  """Pure functions of a conditioner network.

  init(key) -> params          plain dict pytree
  apply(params, x) -> (..., D, P) from x of shape (..., D)
  """

  init: Callable[[jax.Array], Any]
  apply: Callable[[Any, jax.Array], jax.Array]


def make_conditioner(dim: int, num_params: int, *, hidden: int, depth: int,
                     input_scale: Sequence[float]) -> Conditioner:
  """An MLP conditioner with ``depth`` hidden layers of width ``hidden``.

  input_scale: (D,) numbers the input is divided by (the spline bounds).
  """
  module = _MLP(hidden=hidden, depth=depth, out_shape=(dim, num_params))
  inv_scale = 1.0 / np.asarray(input_scale, dtype=np.float32)

  def init(key: jax.Array) -> Any:
    return module.init(key, jnp.zeros((1, dim), jnp.float32))["params"]

  def apply(params: Any, x: jax.Array) -> jax.Array:
    return module.apply({"params": params}, x * inv_scale.astype(x.dtype))

  return Conditioner(init=init, apply=apply)
