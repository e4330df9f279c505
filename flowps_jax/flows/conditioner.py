"""MLP conditioner of a coupling layer (thesis §3.3.1: m(x_{<=d})).

The conditioner maps the masked input x (shape (..., D), transformed entries set
to zero) to the parameters of the element-wise transform, shape (..., D, P):

    h_0 = x / b,   h_i = silu(h_{i-1} W_i + c_i)  (i = 1..depth, width ``hidden``),
    out = h_depth W_out + c_out,  reshaped to (..., D, P).

A conditional flow p(x | c) (``context_dim`` C > 0) appends the context vector to the
input, h_0 = [x / b, c] (shape (..., D + C)): the context enters every coupling layer
of the flow, so every layer's transform is a function of (x_masked, c). The context
should be O(1) features (a target's embedding, e.g. (cos c, sin c) of an angle).

With ``context_encoding`` K > 0 the context enters through its Fourier features

    phi(c) = [c, sin(pi k c), cos(pi k c)]  (k = 1..K, element-wise; length C (1 + 2K)),

the positional encoding of NeRF (Mildenhall et al. 2020) for c in [-1, 1]^C. An MLP of c
itself is smooth in c at the scale of the features' range, and a family whose modes move
faster than that is hard for it: the gmm rotated by c (``gmm_rot``) repeats every pi/3
of the angle, six periods over the range of (cos c, sin c), and a maximum-likelihood fit of
the conditional flow to its exact samples stalls at the rotation-averaged ring without
the encoding and covers every mode at every held-out angle with K = 4
(benchmarks/contexts.md).

The input is divided by the spline bound b, so that it is O(1) on [-b, b]^D. Hidden
weights are LeCun-normal; the output layer is zero, so every coupling layer starts
at the identity (zero parameters give the identity for all transforms here).
Parameters are a plain dict pytree {"hidden": [{"w", "b"}, ...], "out": {"w", "b"}}.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np


def fourier_features(c: jax.Array, num_frequencies: int) -> jax.Array:
    """[c, sin(pi k c), cos(pi k c)] for k = 1..K over the last axis: (..., C) -> (..., C (1 + 2K)).

    K = 0 returns c unchanged.
    """
    if num_frequencies == 0:
        return c
    angles = (jnp.pi * c[..., None] * jnp.arange(1, num_frequencies + 1, dtype=c.dtype))
    angles = angles.reshape(c.shape[:-1] + (-1,))
    return jnp.concatenate([c, jnp.sin(angles), jnp.cos(angles)], axis=-1)


class Conditioner(NamedTuple):
    """Pure functions of a conditioner network.

    init(key) -> params          plain dict pytree
    apply(params, x, context=None) -> (..., D, P) from x of shape (..., D) and, for a
      conditional conditioner, a context (C,) or (..., C) broadcast against x
    """

    init: Callable[[jax.Array], Any]
    apply: Callable[[Any, jax.Array], jax.Array]


def make_conditioner(dim: int, num_params: int, *, hidden: int, depth: int,
                     input_scale: Sequence[float], context_dim: int = 0,
                     context_encoding: int = 0) -> Conditioner:
    """An MLP conditioner with ``depth`` hidden layers of width ``hidden``.

    input_scale: (D,) numbers the input is divided by (the spline bounds).
    context_dim: C, the context's length (0: unconditional, no context input).
    context_encoding: K >= 0, the Fourier features of the context (module docstring;
      0: the context as it is).
    """
    inv_scale = 1.0 / np.asarray(input_scale, dtype=np.float32)
    widths = [dim + context_dim * (1 + 2 * context_encoding)] + [hidden] * depth

    def init(key: jax.Array) -> Any:
        keys = jax.random.split(key, max(depth, 1))
        layers = []
        for i in range(depth):
            fan_in, fan_out = widths[i], widths[i + 1]
            w = jax.random.normal(keys[i], (fan_in, fan_out), jnp.float32)
            layers.append({"w": w / np.sqrt(fan_in),
                           "b": jnp.zeros((fan_out,), jnp.float32)})
        out = {"w": jnp.zeros((widths[-1], dim * num_params), jnp.float32),
               "b": jnp.zeros((dim * num_params,), jnp.float32)}
        return {"hidden": layers, "out": out}

    def apply(params: Any, x: jax.Array, context: jax.Array | None = None) -> jax.Array:
        h = x * inv_scale.astype(x.dtype)
        if context is not None:
            c = jnp.broadcast_to(jnp.asarray(context, h.dtype), x.shape[:-1] + (context_dim,))
            h = jnp.concatenate([h, fourier_features(c, context_encoding)], axis=-1)
        for layer in params["hidden"]:
            h = jax.nn.silu(h @ layer["w"] + layer["b"])
        out = h @ params["out"]["w"] + params["out"]["b"]
        return out.reshape(x.shape[:-1] + (dim, num_params))

    return Conditioner(init=init, apply=apply)
