"""Invertible linear layer in LU form (Kingma & Dhariwal 2018; thesis §6.1.1).

    y = L U x + c,
    L = I + strict_lower(lower),  U = strict_upper(upper) + diag(exp(s)),
    s = log(10) * tanh(log_diag)  (diagonal of U in [0.1, 10], like the coupling
                                   scales: invertible by construction),
    log|det dy/dx| = sum(s).

The inverse is x = U^{-1} L^{-1} (y - c); the two D x D triangular inverses are
formed once per call (triangular solves against I) and applied as matrix products,
which is much faster than batched triangular solves over N right-hand sides.
All-zero parameters give the identity.
Parameters: {"lower": (D, D), "upper": (D, D), "log_diag": (D,), "bias": (D,)}.
"""

from __future__ import annotations

import distrax
import jax
import jax.numpy as jnp
from jax.scipy.linalg import solve_triangular

from flowps_jax.flows.affine_coupling import bounded_log_scale


def init_lu_params(dim: int, dtype=jnp.float32) -> dict:
    """Identity LU layer."""
    return {
        "lower": jnp.zeros((dim, dim), dtype),
        "upper": jnp.zeros((dim, dim), dtype),
        "log_diag": jnp.zeros((dim,), dtype),
        "bias": jnp.zeros((dim,), dtype),
    }


class LULinear(distrax.Bijector):
    """event_ndims 1 bijector y = L U x + c on events of shape (D,)."""

    def __init__(self, params: dict):
        super().__init__(event_ndims_in=1, is_constant_jacobian=True)
        dim = params["bias"].shape[-1]
        eye = jnp.eye(dim, dtype=params["bias"].dtype)
        self._log_diag = bounded_log_scale(params["log_diag"])
        self._lower = jnp.tril(params["lower"], -1) + eye
        self._upper = jnp.triu(params["upper"], 1) + jnp.diag(
            jnp.exp(self._log_diag))
        self._bias = params["bias"]

    def forward_and_log_det(self, x: jax.Array):
        y = (x @ self._upper.T) @ self._lower.T + self._bias
        return y, jnp.broadcast_to(jnp.sum(self._log_diag), x.shape[:-1])

    def inverse_and_log_det(self, y: jax.Array):
        eye = jnp.eye(y.shape[-1], dtype=y.dtype)
        lower_inv = solve_triangular(self._lower, eye, lower=True,
                                     unit_diagonal=True)
        upper_inv = solve_triangular(self._upper, eye, lower=False)
        x = ((y - self._bias) @ lower_inv.T) @ upper_inv.T
        return x, jnp.broadcast_to(-jnp.sum(self._log_diag), y.shape[:-1])
