"""Pre-training a flow to the uniform distribution on a box (thesis §6.1.1, §4.5).

Before policy search the flow is fitted to U(B), B = [low, high] (METHOD.md §2), so
that exploration starts wide. The default objective is maximum likelihood:

    "forward_kl":  L(theta) = -E_{x ~ U(B)} [ log p(x; theta) ]
                            = KL(U || p_theta) + log vol(B),   vol(B) = prod (high - low),

with fresh uniform samples every step. The alternative

    "reverse_kl":  L(theta) = E_{u ~ N(0, I)} [ log p(T_theta(u); theta) ]
                            = KL(p_theta || U) - log vol(B)   (if p_theta lives in B),

maximises the flow's entropy with reparameterised samples. It is meant for spline
flows whose [-b, b]^D is mapped onto B (``box=(low, high)``, or B = [-b, b]^D), which
put all their mass in B except the base's tails beyond b (~1e-23 for b = 10). It
exists because the piecewise-linear spline's log-det is piecewise constant with knots
that move with the parameters: log p(x; theta) at a fixed x jumps when a knot crosses
x, so pathwise maximum-likelihood gradients miss those jumps and drift (measured: the
ML fit of ``linear_spline`` diverges after ~100 steps); in the sampling direction the
first layer's bins are fixed in base space and the fit converges.

Conditional flows p(x | c) are fitted to the uniform for every context at once: each
step draws contexts c_i from ``context_sampler`` (the training context distribution)
beside the uniform x_i, and the objective is the same expectation taken over (c, x),

    "forward_kl":  L(theta) = -E_{c ~ rho} E_{x ~ U(B)} [ log p(x | c; theta) ],

minimised by p(. | c) = U(B) for every c in rho's support ("reverse_kl" likewise samples
x ~ p(. | c)).

Adam (optax); the whole fit is one jitted ``lax.scan`` over steps.
``kl_from_uniform`` estimates the remaining KL(U || p) in nats by Monte Carlo,
KL = -log vol(B) - E_U[log p]; it is >= 0 up to sampling error, and 0 only for
p = U(B) (for a conditional flow: at the one context it is given).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from flowps_jax.flows import Flow

Params = Any


def _box(low, high):
  low = jnp.asarray(low, jnp.float32)
  high = jnp.asarray(high, jnp.float32)
  return low, high, jnp.sum(jnp.log(high - low))


def _uniform(key, low, high, n):
  return low + (high - low) * jax.random.uniform(key, (n,) + low.shape,
                                                 jnp.float32)


OBJECTIVES = ("forward_kl", "reverse_kl")


def _check_support(flow: Flow, low, high) -> None:
  """reverse_kl maximises entropy on the flow's own cube: it must be the box."""
  try:
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
  except jax.errors.TracerArrayConversionError:
    return  # traced box corners: cannot check here
  if flow.box is not None:
    cube_low, cube_high = map(np.asarray, flow.box)
  else:
    cube_high = np.asarray(flow.bound)
    cube_low = -cube_high
  if not (np.allclose(cube_low, low, rtol=1e-5, atol=1e-6)
          and np.allclose(cube_high, high, rtol=1e-5, atol=1e-6)):
    raise ValueError(
        "objective='reverse_kl' needs the flow's [-bound, bound]^D (or its box) "
        f"to be the box: flow maps onto [{cube_low.tolist()}, "
        f"{cube_high.tolist()}], got low={low.tolist()}, high={high.tolist()}")


def pretrain_uniform(flow: Flow, params: Params, key: jax.Array, low: jax.Array,
                     high: jax.Array, *, steps: int = 2000,
                     batch_size: int = 1024,
                     learning_rate: float | jax.Array = 1e-3,
                     objective: str = "forward_kl", context_sampler=None):
  """Fits ``flow`` to U([low, high]) (maximum likelihood by default).

  Args:
    flow: a ``Flow`` (static).
    params: its initial parameters (e.g. ``flow.init(key)``).
    key: PRNG key for the uniform samples.
    low, high: (D,) box corners.
    steps: Adam steps (static).
    batch_size: uniform samples per step (static).
    learning_rate: Adam step size; may be traced (vmap over learning rates).
    objective: "forward_kl" (maximum likelihood) or "reverse_kl" (entropy; spline
      flows only, see the module docstring).
    context_sampler: conditional flows only (and required there): (key, n) -> (n, C)
      contexts, the distribution the fit is taken over (static: a function).

  Returns:
    (params, losses): fitted parameters and the per-step loss (steps,), for
    "forward_kl" the negative log-likelihood (minus log vol(B): KL(U || p)), for
    "reverse_kl" E_p[log p] (plus log vol(B): KL(p || U)).

  Raises:
    ValueError for an unknown objective, "reverse_kl" with the affine flow (its
    support is all of R^D) or with a flow whose cube is not the box, or steps /
    batch_size < 1, or a context_sampler missing for a conditional flow or given
    for an unconditional one.
  """
  if objective not in OBJECTIVES:
    raise ValueError(
        f"unknown objective={objective!r}; expected one of {OBJECTIVES}")
  if objective == "reverse_kl" and flow.kind == "affine":
    raise ValueError(
        "objective='reverse_kl' needs a flow supported in the box (a spline "
        f"flow); got flow.kind={flow.kind!r}")
  if objective == "reverse_kl":
    _check_support(flow, low, high)
  if steps < 1 or batch_size < 1:
    raise ValueError(
        f"steps and batch_size must be >= 1, got steps={steps}, "
        f"batch_size={batch_size}")
  if (context_sampler is None) != (getattr(flow, "context_dim", 0) == 0):
    raise ValueError(
        "context_sampler is needed for a conditional flow and only there; got "
        f"flow.context_dim={getattr(flow, 'context_dim', 0)}, context_sampler={context_sampler!r}")
  return _pretrain(flow, params, key, low, high, learning_rate,
                   steps=steps, batch_size=batch_size, objective=objective,
                   context_sampler=context_sampler)


@functools.partial(jax.jit,
                   static_argnames=("flow", "steps", "batch_size", "objective",
                                    "context_sampler"))
def _pretrain(flow, params, key, low, high, learning_rate, *, steps, batch_size,
              objective, context_sampler=None):
  low, high, _ = _box(low, high)
  optimizer = optax.adam(learning_rate)

  def loss_fn(p, step_key):
    if context_sampler is not None:
      k_c, k_x = jax.random.split(step_key)
      c = context_sampler(k_c, batch_size)
      if objective == "reverse_kl":
        _, log_p = flow.sample_and_log_prob(p, k_x, batch_size, context=c)
        return jnp.mean(log_p)
      x = _uniform(k_x, low, high, batch_size)
      return -jnp.mean(flow.log_prob(p, x, context=c))
    if objective == "reverse_kl":
      _, log_p = flow.sample_and_log_prob(p, step_key, batch_size)
      return jnp.mean(log_p)
    x = _uniform(step_key, low, high, batch_size)
    return -jnp.mean(flow.log_prob(p, x))

  def step(carry, step_key):
    p, opt_state = carry
    loss, grads = jax.value_and_grad(loss_fn)(p, step_key)
    updates, opt_state = optimizer.update(grads, opt_state, p)
    return (optax.apply_updates(p, updates), opt_state), loss

  keys = jax.random.split(key, steps)
  (params, _), losses = jax.lax.scan(step, (params, optimizer.init(params)),
                                     keys)
  return params, losses


@functools.partial(jax.jit, static_argnames=("flow", "num_samples"))
def kl_from_uniform(flow: Flow, params: Params, key: jax.Array, low: jax.Array,
                    high: jax.Array, num_samples: int = 100_000,
                    context: jax.Array | None = None) -> jax.Array:
  """Monte Carlo KL(U(B) || p) = -log vol(B) - E_U[log p(x)], in nats (scalar).

  context: (C,), the one context of a conditional flow at which p(. | c) is compared.
  """
  low, high, log_vol = _box(low, high)
  x = _uniform(key, low, high, num_samples)
  kw = {} if context is None else {"context": context}
  return -log_vol - jnp.mean(flow.log_prob(params, x, **kw))
