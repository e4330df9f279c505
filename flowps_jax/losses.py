"""The policy objective of Algorithm 1: I-projection plus weighted M-projection.

METHOD.md §3 step 5 (thesis §4.2, §4.3, §4.4, Appendix A):

    L(θ) = mean_n[ α · log p(x_n; θ) − f(x_n) ]                       (I-projection)
           + β · Σ_j w_j · (−log p(b_j; θ))                            (M-projection)

with x_n = T_θ(u_n), u_n ~ N(0, I) (reparameterised, so ∇_θ flows through x_n into
f and log p), f the fitted surrogate of the reward, b_j the valid buffer entries and
the self-normalised importance weights

    w_j = exp(r(b_j) − log p(b_j)) / Σ_{k valid} exp(r(b_k) − log p(b_k)),

held constant (gradient stopped). With α = 1 and f = r the first term is
KL(p ‖ q̃ / Z) − log Z; its minimiser for general α is p ∝ q̃^(1/α).

With a context (a conditional policy p(x | c), METHOD.md §9) the same loss is taken
over pairs: x_n = T_θ(u_n; c_n) for fresh contexts c_n ~ ρ, f(x_n) the surrogate at
(x_n, c_n), and every buffer entry b_j carries its own context c_j, so its weight is
exp(r(b_j, c_j) − log p(b_j | c_j)) normalised over the valid entries: the behaviour
density of b_j given its own context.

Following optax, the ``*_terms`` functions return per-example values and the caller
reduces; ``policy_loss`` composes them for one flow and is what training
differentiates.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

__all__ = [
    "importance_weights",
    "i_projection_terms",
    "m_projection_terms",
    "LossParts",
    "policy_loss",
]


def importance_weights(r: ArrayLike, log_p: ArrayLike, valid: ArrayLike, groups: ArrayLike | None = None,
                       num_groups: int = 0) -> jnp.ndarray:
    """Self-normalised importance weights w = softmax(r − log p) over the valid entries.

    With ``groups`` (a_j in {0..K−1}, e.g. ``clusters.kmeans_groups`` of the buffer; a
    project option, not METHOD.md's) the softmax is taken within each group and every
    non-empty group G_k gets the same total:

        w_j = softmax_{i ∈ G_{a_j}}(r_i − log p_i)_j / K_nonempty,

    so a sharp reward's weights are one-hot on each group's best entry instead of on the
    buffer's best (with K = 1 it is METHOD.md's weight).

    Args:
      r: (M,) rewards r(b_j) = log q̃(b_j) of the buffer entries.
      log_p: (M,) policy log-densities log p(b_j; θ).
      valid: (M,) bool; invalid entries get weight 0.
      groups: optional (M,) int groups; ``num_groups`` K (static) must then be given.

    Returns:
      (M,) weights, summing to 1 over the valid entries (all zeros when none is
      valid), with the gradient stopped.
    """
    r = jnp.asarray(r, jnp.float32)
    log_p = jnp.asarray(log_p, jnp.float32)
    valid = jnp.asarray(valid, bool)
    logits = jnp.where(valid, r - log_p, -jnp.inf)
    if groups is None:
        top = jnp.max(logits)
        top = jnp.where(jnp.isfinite(top), top, 0.0)
        unnorm = jnp.where(valid, jnp.exp(logits - top), 0.0)
        total = jnp.sum(unnorm)
        w = unnorm / jnp.where(total > 0, total, 1.0)
        return jax.lax.stop_gradient(w)
    if isinstance(num_groups, bool) or not isinstance(num_groups, int) or num_groups < 1:
        raise ValueError(f"importance_weights with groups needs num_groups, an int >= 1, got {num_groups!r}")
    member = valid[:, None] & (jnp.asarray(groups)[:, None] == jnp.arange(num_groups))  # (M, K)
    top = jnp.max(jnp.where(member, logits[:, None], -jnp.inf), axis=0)
    top = jnp.where(jnp.isfinite(top), top, 0.0)
    unnorm = jnp.where(member, jnp.exp(jnp.where(member, logits[:, None], 0.0) - top), 0.0)
    total = jnp.sum(unnorm, axis=0)  # (K,)
    filled = total > 0
    w = jnp.sum(unnorm / jnp.where(filled, total, 1.0), axis=1) / jnp.maximum(jnp.sum(filled), 1)
    return jax.lax.stop_gradient(w)


def i_projection_terms(log_p: ArrayLike, f: ArrayLike, alpha: ArrayLike) -> jnp.ndarray:
    """Per-sample I-projection terms α · log p(x_n) − f(x_n); (N,) -> (N,)."""
    return jnp.asarray(alpha, jnp.float32) * log_p - f


def m_projection_terms(log_p: ArrayLike, weights: ArrayLike, valid: ArrayLike) -> jnp.ndarray:
    """Per-entry M-projection terms w_j · (−log p(b_j)); 0 for invalid entries; (M,)."""
    return jnp.where(valid, -weights * log_p, 0.0)


class LossParts(NamedTuple):
    """Scalar parts of the loss (for metrics): loss = i_projection + beta · m_projection.

    entropy is −mean_n log p(x_n), the Monte-Carlo estimate of the policy's entropy;
    surrogate_mean is mean_n f(x_n) over the loss batch.
    """

    loss: jnp.ndarray
    i_projection: jnp.ndarray
    m_projection: jnp.ndarray
    entropy: jnp.ndarray
    surrogate_mean: jnp.ndarray


def policy_loss(
    flow_params: Any,
    key: jax.Array,
    *,
    flow: Any,
    reward_fn: Callable[[jnp.ndarray], jnp.ndarray],
    num_samples: int,
    alpha: ArrayLike,
    beta: ArrayLike,
    buffer_x: ArrayLike,
    buffer_r: ArrayLike,
    buffer_valid: ArrayLike,
    weight_temperature: ArrayLike = 1.0,
    context: ArrayLike | None = None,
    buffer_context: ArrayLike | None = None,
    buffer_groups: ArrayLike | None = None,
    num_groups: int = 0,
) -> tuple[jnp.ndarray, LossParts]:
    """L(θ) of METHOD.md §3 step 5 for one flow; differentiate w.r.t. ``flow_params``.

    Args:
      flow_params: θ.
      key: PRNG key for the reparameterised batch u_n ~ N(0, I).
      flow: object with ``sample_and_log_prob(params, key, n)`` and
        ``log_prob(params, x)`` (the Flow contract of docs/ARCHITECTURE.md).
      reward_fn: x (N, D) -> (N,), the fitted surrogate f (or, for a baseline, an
        exactly differentiable reward); differentiated through x.
      num_samples: N (static).
      alpha, beta: the weights α(t), β(t) of this epoch (may be traced).
      buffer_x (M, D), buffer_r (M,), buffer_valid (M,): the buffer.
      weight_temperature: τ in w = softmax(r(b)/τ − log p(b)); 1 (default) is
        METHOD.md's w ∝ q̃/p; τ = α aims the M-projection at the tempered target
        q̃^(1/α) that the I-projection aims at (an option, not the thesis).
      context (num_samples, C), buffer_context (M, C): a conditional flow's contexts
        (its features) of the loss batch and of the buffer entries; both or neither.
        ``reward_fn`` is then the surrogate at the loss batch's contexts, x -> f(x, c).
      buffer_groups (M,), num_groups: per-group weights (``importance_weights``); None:
        METHOD.md's.

    Returns:
      (loss, LossParts).
    """
    if (context is None) != (buffer_context is None):
        raise ValueError("give both context and buffer_context, or neither")
    kw, buffer_kw = {}, {}
    if context is not None:
        kw, buffer_kw = dict(context=context), dict(context=buffer_context)
    x, log_p = flow.sample_and_log_prob(flow_params, key, num_samples, **kw)
    f = reward_fn(x)
    i_terms = i_projection_terms(log_p, f, alpha)
    log_p_b = flow.log_prob(flow_params, jnp.asarray(buffer_x, jnp.float32), **buffer_kw)
    tau = jnp.asarray(weight_temperature, jnp.float32)
    w = importance_weights(jnp.asarray(buffer_r, jnp.float32) / tau, log_p_b, buffer_valid,
                           buffer_groups, num_groups)
    m_terms = m_projection_terms(log_p_b, w, buffer_valid)
    i_loss = jnp.mean(i_terms)
    m_loss = jnp.sum(m_terms)
    loss = i_loss + jnp.asarray(beta, jnp.float32) * m_loss
    parts = LossParts(
        loss=loss,
        i_projection=i_loss,
        m_projection=m_loss,
        entropy=-jnp.mean(log_p),
        surrogate_mean=jnp.mean(f),
    )
    return loss, parts
