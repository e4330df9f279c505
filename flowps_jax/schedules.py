"""Entropy-weight and M-projection-weight schedules of Algorithm 1 (thesis §4.5, §6).

The entropy weight α(t) falls linearly from ``alpha_start`` to ``alpha_end`` over the
first ``decay_epochs`` epochs and then stays at ``alpha_end``:

    α(t) = α_start + (α_end − α_start) · min(t / E_dec, 1),

and the M-projection weight is switched on once α has stopped falling:

    β(t) = 0  if t < E_dec,   β  otherwise.

With a β ramp (a project option, ``TrainConfig.beta_ramp`` = (f_0, E_β)) the weight
instead rises geometrically from f_0·β to β over the E_β epochs after it switches on at t_0
(t_0 = E_dec, or 0 when the M-projection acts from the first epoch):

    β(t) = β · f_0 ^ (1 − clip((t − t_0) / E_β, 0, 1))   for t ≥ t_0.

The reward temperature (a project option, ``TrainConfig.reward_temperature``) falls
geometrically from T_0 to 1 between epochs E_0 and E_0 + E_T:

    T(t) = T_0 ^ (1 − clip((t − E_0) / E_T, 0, 1)).

The context curriculum's width (a project option for contextual targets,
``TrainConfig.context_curriculum``, METHOD.md §9) rises linearly from w_0 to 1 over the
first E_w epochs:

    w(t) = w_0 + (1 − w_0) · min(t / E_w, 1).

All arguments may be traced (``jax.vmap`` over a grid of schedules works); ``t`` is
the epoch index, counted from 0. ``E_dec = 0`` means no decay: α(t) = α_end and
β(t) = β from the first epoch.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.typing import ArrayLike

__all__ = ["alpha_schedule", "beta_ramp_factor", "beta_schedule", "curriculum_schedule", "temperature_schedule"]


def alpha_schedule(
    epoch: ArrayLike, alpha_start: ArrayLike, alpha_end: ArrayLike, decay_epochs: ArrayLike
) -> jnp.ndarray:
    """Entropy weight α(t): linear from α_start to α_end over E_dec epochs, then constant.

    Args:
      epoch: epoch index t >= 0 (scalar, int or float, may be traced).
      alpha_start, alpha_end: the end points of the ramp.
      decay_epochs: E_dec >= 0; E_dec = 0 gives α_end at once.

    Returns:
      float32 scalar α(t).
    """
    t = jnp.asarray(epoch, jnp.float32)
    e_dec = jnp.asarray(decay_epochs, jnp.float32)
    a0 = jnp.asarray(alpha_start, jnp.float32)
    a1 = jnp.asarray(alpha_end, jnp.float32)
    safe = jnp.where(e_dec > 0, e_dec, 1.0)
    frac = jnp.where(e_dec > 0, jnp.clip(t / safe, 0.0, 1.0), 1.0)
    return a0 + (a1 - a0) * frac


def beta_schedule(epoch: ArrayLike, beta: ArrayLike, decay_epochs: ArrayLike) -> jnp.ndarray:
    """M-projection weight β(t): 0 while α is still falling (t < E_dec), β afterwards.

    Returns:
      float32 scalar β(t).
    """
    t = jnp.asarray(epoch, jnp.float32)
    e_dec = jnp.asarray(decay_epochs, jnp.float32)
    return jnp.where(t < e_dec, 0.0, jnp.asarray(beta, jnp.float32))


def _geometric_to_one(epoch: ArrayLike, first: ArrayLike, start: ArrayLike, length: ArrayLike) -> jnp.ndarray:
    """v(t) = v_0 ^ (1 − clip((t − start) / length, 0, 1)): v_0 = ``first`` until ``start``, 1 from
    ``start + length``, geometric in between (float32 scalar)."""
    t = jnp.asarray(epoch, jnp.float32)
    frac = jnp.clip((t - jnp.asarray(start, jnp.float32)) / jnp.asarray(length, jnp.float32), 0.0, 1.0)
    return jnp.asarray(first, jnp.float32) ** (1.0 - frac)


def beta_ramp_factor(epoch: ArrayLike, start: ArrayLike, start_factor: ArrayLike, length: ArrayLike) -> jnp.ndarray:
    """The β ramp's factor f_0 ^ (1 − clip((t − t_0) / E_β, 0, 1)): f_0 until t_0, 1 from t_0 + E_β.

    A geometric rise spends equal epochs on every factor of β, as the reward temperature
    does on every decade of T. Multiplies ``beta_schedule`` (or the constant β); returns a
    float32 scalar.
    """
    return _geometric_to_one(epoch, start_factor, start, length)


def temperature_schedule(epoch: ArrayLike, start_temperature: ArrayLike, start: ArrayLike,
                         length: ArrayLike) -> jnp.ndarray:
    """Reward temperature T(t) = T_0^(1 − clip((t − E_0) / E_T, 0, 1)): T_0 until E_0, 1 from E_0 + E_T.

    A geometric fall spends equal epochs on every decade of T, where a linear one would
    spend almost all of them near T_0.  Returns a float32 scalar.
    """
    return _geometric_to_one(epoch, start_temperature, start, length)


def curriculum_schedule(epoch: ArrayLike, start_width: ArrayLike, length: ArrayLike) -> jnp.ndarray:
    """Context curriculum width w(t) = w_0 + (1 − w_0) · min(t / E_w, 1): w_0 at t = 0, 1 from E_w on.

    Args:
      epoch: epoch index t >= 0 (may be traced).
      start_width: w_0 in [0, 1].
      length: E_w > 0, the epochs of the rise.
    Returns:
      float32 scalar w(t) in [w_0, 1], computed as 1 − (1 − w_0)(1 − min(t / E_w, 1)) so
      that it is exactly 1 once the rise is over.
    """
    t = jnp.asarray(epoch, jnp.float32)
    w0 = jnp.asarray(start_width, jnp.float32)
    frac = jnp.minimum(t / jnp.asarray(length, jnp.float32), 1.0)
    return 1.0 - (1.0 - w0) * (1.0 - frac)
