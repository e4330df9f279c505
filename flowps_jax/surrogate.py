"""The surrogate f(x) ≈ r̂(x): an MLP fitted to (sample, scaled reward) pairs (thesis §4.3).

The policy's loss needs ∇_x of the reward, which a black box does not give, so each
epoch an MLP f is fitted by a few Adam steps on the mean squared error

    MSE(φ) = mean_i (f_φ(x_i) − r̂_i)²

to the epoch's samples and their scaled rewards, warm-started from the previous
epoch's fit. Scaling (§4.3): with σ = std(r_1..N),

    r̂_i = r_i / σ  if σ > 1,   r̂_i = r_i  otherwise,

which smooths steep rewards; the factor s = max(σ, 1) is kept so that, for targets
that are not sparse, the loss can use s · f(x) ≈ r(x) instead ("denormalize the
approximated value", §6.1; ``TrainConfig.unscale``).

Inputs are normalised by the box: z = 2 (x − low) / (high − low) − 1 ∈ [-1, 1]^D, or
(a project option, ``TrainConfig.surrogate_inputs="batch"``) by the batch itself,
z = (x − m) / h with m the batch's mean and h = max(2·std, 1e-3·(high − low)/2) per
dimension (``batch_normalizer``): the batch's ±2 standard deviations onto ±1. A box
normalisation sees a policy that has narrowed to 1 % of the box as inputs that vary by
~0.01, and an MLP at its initial scale is nearly linear there: on ``planar_vips`` with the
policy's spread 0.03 rad per joint the box-normalised fit explains none of the reward
(MSE / var r̂ ≈ 1.0, ∇f uncorrelated with ∇r) where the batch-normalised one fits it
(MSE / var r̂ 0.01-0.04, cos(∇f, ∇r) ≈ 1; ``benchmarks/planar_vips.md``).
The Adam learning rate is an argument (traced), so grids can sweep it.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.typing import ArrayLike

from flowps_jax.flows.conditioner import fourier_features

__all__ = ["MLP", "Surrogate", "make_surrogate", "scale_rewards", "floor_rewards", "batch_normalizer", "ACTIVATIONS"]

ACTIVATIONS: dict[str, Callable[[jnp.ndarray], jnp.ndarray]] = {
    "silu": nn.silu,
    "tanh": jnp.tanh,
    "relu": nn.relu,
    "softplus": nn.softplus,
    "gelu": nn.gelu,
}


class MLP(nn.Module):
    """Scalar-output MLP: (N, D) -> (N,), hidden sizes ``hidden``."""

    hidden: Sequence[int]
    activation: str = "silu"

    @nn.compact
    def __call__(self, z: jnp.ndarray) -> jnp.ndarray:
        act = ACTIVATIONS[self.activation]
        for width in self.hidden:
            z = act(nn.Dense(width)(z))
        return nn.Dense(1)(z)[..., 0]


def scale_rewards(r: ArrayLike) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """The σ-scaling rule of §4.3.

    Args:
      r: (N,) finite rewards.
    Returns:
      (r̂ (N,), σ = std(r), s = max(σ, 1)) with r̂ = r / s.
    """
    r = jnp.asarray(r, jnp.float32)
    sigma = jnp.std(r)
    scale = jnp.where(sigma > 1.0, sigma, 1.0)
    return r / scale, sigma, scale


def floor_rewards(r: ArrayLike, quantile: float) -> jnp.ndarray:
    """Rewards floored at their own q-quantile, r_c = max(r, Q_q(r)) (project option).

    For the fit only (``TrainConfig.reward_floor_quantile``): the batch's worst fraction q all
    get the value of its q-quantile, so a few samples far out in the policy's tails (rewards
    10^3-10^5 below the bulk on a sharp target) no longer set σ = std(r) of the σ-scaling, nor
    take the squared-error fit of f away from the bulk where the policy is. The order of the
    rewards above the quantile is kept.
    """
    r = jnp.asarray(r, jnp.float32)
    return jnp.maximum(r, jnp.quantile(r, quantile))


def batch_normalizer(x: ArrayLike, weights: Optional[ArrayLike] = None, min_half: Optional[ArrayLike] = None
                     ) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The input normalisation of a batch, (m, h): z = (x − m) / h maps its ±2 std onto ±1.

    Args:
      x: (N, D) samples.
      weights: optional (N,) >= 0 (e.g. a 0/1 mask of the valid samples); their weighted
        mean and standard deviation.
      min_half: optional (D,) floor of h (a dimension the batch does not vary in would
        otherwise divide by 0); the trainer passes 1e-3 of the box's half-widths.
    Returns:
      (m (D,), h (D,)), float32, outside the gradient (``stop_gradient``).
    """
    x = jax.lax.stop_gradient(jnp.asarray(x, jnp.float32))
    w = jnp.ones(x.shape[:1], jnp.float32) if weights is None else jnp.asarray(weights, jnp.float32)
    w = w / jnp.maximum(jnp.sum(w), 1e-12)
    mean = jnp.sum(w[:, None] * x, axis=0)
    std = jnp.sqrt(jnp.sum(w[:, None] * (x - mean) ** 2, axis=0))
    half = 2.0 * std
    if min_half is not None:
        half = jnp.maximum(half, jnp.asarray(min_half, jnp.float32))
    return mean, jax.lax.stop_gradient(half)


class Surrogate(NamedTuple):
    """Pure functions of the surrogate.

    init(key) -> params
    apply(params, x (N, D), norm=None) -> (N,)          f(x), box-normalised inputs
    opt_init(params) -> opt_state                       Adam moments
    step(params, opt_state, x, r_hat, lr, weights=None, norm=None)
        -> (params, opt_state, mse_before_step)         one Adam step
    fit(params, opt_state, x, r_hat, num_steps, lr, active_steps=None, weights=None, norm=None)
        -> (params, opt_state, mse (num_steps,))        lax.scan of ``step``
    mse(params, x, r_hat, weights=None, norm=None) -> scalar

    ``norm`` = (m, h), both (D,): inputs normalised as z = (x − m) / h instead of by the box
    (``batch_normalizer``).
    """

    init: Callable[[jax.Array], Any]
    apply: Callable[[Any, jnp.ndarray], jnp.ndarray]
    opt_init: Callable[[Any], Any]
    step: Callable[..., tuple[Any, Any, jnp.ndarray]]
    fit: Callable[..., tuple[Any, Any, jnp.ndarray]]
    mse: Callable[[Any, jnp.ndarray, jnp.ndarray], jnp.ndarray]


def make_surrogate(
    dim: int,
    *,
    hidden: Sequence[int] = (64, 64),
    activation: str = "silu",
    low: Optional[ArrayLike] = None,
    high: Optional[ArrayLike] = None,
    b1: float = 0.9,
    b2: float = 0.999,
    encoded_tail: int = 0,
    encoding: int = 0,
) -> Surrogate:
    """Builds the surrogate MLP f and its Adam fit.

    Args:
      dim: D.
      hidden: hidden layer widths (each >= 1; may be empty: a linear f).
      activation: one of ACTIVATIONS.
      low, high: (D,) box for the input normalisation (both None: no normalisation).
      b1, b2: Adam moment decay rates.
      encoded_tail, encoding: with encoding K >= 1, the last ``encoded_tail`` normalised
        inputs z (a contextual target's context features) enter the MLP as their Fourier
        features [z, sin(pi k z), cos(pi k z)], k = 1..K (``flows.conditioner.fourier_features``,
        as the conditional flow's conditioners with ``context_encoding``).

    Raises:
      ValueError: naming a bad dim, width, activation or box.
    """
    if not isinstance(dim, int) or dim < 1:
        raise ValueError(f"dim must be a positive int, got {dim!r}")
    hidden = tuple(hidden)
    if not all(isinstance(h, int) and h >= 1 for h in hidden):
        raise ValueError(f"hidden sizes must be positive ints, got {hidden!r}")
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    if (low is None) != (high is None):
        raise ValueError("give both low and high, or neither")
    if low is not None:
        low_np = np.asarray(low, np.float32).reshape(-1)
        high_np = np.asarray(high, np.float32).reshape(-1)
        if low_np.shape != (dim,) or high_np.shape != (dim,) or not np.all(high_np > low_np):
            raise ValueError(f"need low < high of shape ({dim},), got low={low_np}, high={high_np}")
        centre, half = (high_np + low_np) / 2.0, (high_np - low_np) / 2.0
    else:
        centre, half = np.zeros(dim, np.float32), np.ones(dim, np.float32)

    if not (isinstance(encoded_tail, int) and isinstance(encoding, int) and 0 <= encoded_tail <= dim
            and encoding >= 0):
        raise ValueError(f"need 0 <= encoded_tail <= dim and encoding >= 0, got {encoded_tail!r}, {encoding!r}")
    net = MLP(hidden=hidden, activation=activation)
    adam = optax.scale_by_adam(b1=b1, b2=b2)
    head = dim - encoded_tail

    def features(z):
        if not (encoding and encoded_tail):
            return z
        return jnp.concatenate([z[..., :head], fourier_features(z[..., head:], encoding)], axis=-1)

    def init(key: jax.Array):
        return net.init(key, features(jnp.zeros((1, dim), jnp.float32)))

    def apply(params, x: jnp.ndarray, norm=None) -> jnp.ndarray:
        m, h = (centre, half) if norm is None else norm
        return net.apply(params, features((jnp.asarray(x, jnp.float32) - m) / h))

    def mse(params, x, r_hat, weights=None, norm=None) -> jnp.ndarray:
        """(Weighted) mean squared error; ``weights`` (N,) >= 0, e.g. a 0/1 mask."""
        err = (apply(params, x, norm) - r_hat) ** 2
        if weights is None:
            return jnp.mean(err)
        w = jnp.asarray(weights, jnp.float32)
        return jnp.sum(jnp.where(w > 0, w * err, 0.0)) / jnp.maximum(jnp.sum(w), 1e-12)

    def step(params, opt_state, x, r_hat, lr, weights=None, norm=None):
        loss, grads = jax.value_and_grad(mse)(params, x, r_hat, weights, norm)
        updates, opt_state = adam.update(grads, opt_state, params)
        lr = jnp.asarray(lr, jnp.float32)
        params = jax.tree.map(lambda p, u: p - lr * u, params, updates)
        return params, opt_state, loss

    def fit(params, opt_state, x, r_hat, num_steps: int, lr, active_steps=None, weights=None, norm=None):
        """``num_steps`` (static) Adam steps on the MSE over the fixed batch (x, r̂).

        ``active_steps`` (optional, traced): steps k >= active_steps leave
        (params, opt_state) unchanged, so a grid can vary the number of steps.
        ``weights`` (optional, (N,)): per-sample MSE weights (0 drops a sample).
        ``norm`` (optional): the input normalisation (m, h) instead of the box's.
        Returns the MSE before each step, (num_steps,).
        """
        x = jax.lax.stop_gradient(jnp.asarray(x, jnp.float32))
        r_hat = jax.lax.stop_gradient(jnp.asarray(r_hat, jnp.float32))

        def body(carry, k):
            p, s = carry
            p_new, s_new, loss = step(p, s, x, r_hat, lr, weights, norm)
            if active_steps is not None:
                on = k < active_steps
                p_new, s_new = jax.tree.map(lambda a, b: jnp.where(on, a, b), (p_new, s_new), (p, s))
            return (p_new, s_new), loss

        (params, opt_state), losses = jax.lax.scan(body, (params, opt_state), jnp.arange(num_steps))
        return params, opt_state, losses

    return Surrogate(init=init, apply=apply, opt_init=adam.init, step=step, fit=fit, mse=mse)
