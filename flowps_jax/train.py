"""Algorithm 1 of the thesis (§4.5) as pure, jittable, vmappable functions.

One epoch (METHOD.md §3), with N = ``TrainConfig.batch_size`` and I inner steps:

1. draw x_1..N ~ p(·; θ) and evaluate r_i = r(x_i) — the only access to the target;
   non-finite rewards are replaced by the batch's lowest finite reward (or
   ``TrainConfig.nonfinite_floor``) before anything else sees them, counted, and
   kept out of the buffer;
2. scale: σ = std(r), r̂ = r / max(σ, 1) (§4.3), the rewards first floored at their
   q-quantile with ``reward_floor_quantile``;
3. fit the surrogate f to (x, r̂) with I Adam steps, warm-started from the last epoch
   (``fresh_inner_samples=True``: the thesis's variant, a fresh batch of N samples —
   and N reward evaluations — for each of the I steps); its inputs normalised by the box,
   or by the batch's own mean and spread with ``surrogate_inputs="batch"``;
4. merge the epoch's evaluated samples into the buffer with the duplicate filter of
   radius ρ(p_c) (§4.4);
5. L(θ) = mean_n[α(t) log p(x_n) − s·f(x_n)] + β(t) Σ_j w_j (−log p(b_j)) on a fresh
   reparameterised batch, s = max(σ, 1) if ``unscale`` else 1 (§6.1), and
   w = softmax(r(b)/τ − log p(b)), τ = 1 (METHOD) or α(t) (``tempered_weights``),
   times s when ``scaled_weights`` (the σ-scaled loss's own temperature), normalised
   within k-means groups of the buffer with ``weight_groups`` (``flowps_jax.clusters``);
6. one Adam step on θ (skipped, and counted, if the gradient is not finite);
   ``TrainConfig.flow_steps`` = K repeats steps 5-6 K times on fresh loss batches with
   the same surrogate and buffer (K = 1 is the thesis's).

Static settings (shapes, step counts, network sizes) live in ``TrainConfig``; the
numeric hyperparameters in ``Hyper`` are traced float32 scalars, so

    states = jax.vmap(trainer.init)(keys, hypers)
    states, metrics = jax.jit(jax.vmap(trainer.run_chunk, (0, None)), static_argnums=1)(states, 100)

trains a whole grid of seeds × hyperparameters as one program. ``Hyper.inner_iters``
makes even the number of surrogate steps a traced value: steps k >= inner_iters of
the static maximum ``TrainConfig.inner_iters`` are no-ops, so I = 3/6/12/24 is one
program too.

Contexts (METHOD.md §9). For a ``ContextualTarget`` (rewards r(x, c), a context
distribution ρ) and a conditional flow p(x | c) (``make_flow(..., context_dim=E)``,
E = ``target.feature_dim``) the same epoch runs over pairs: step 1 draws
N / k contexts c_i ~ ρ, k = ``TrainConfig.actions_per_context`` actions x ~ p(· | c_i)
for each and evaluates r(x, c); the surrogate is f(x, e(c)) (e = ``target.features``),
the buffer holds pairs (x, e(c)) with their rewards, distances measured in the joint
box of x and e, and the loss draws fresh contexts for its batch and weights every
buffer pair with its own context's density p(b_j | c_j). ``evaluate`` averages the
target's yardsticks over its held-out contexts. Nothing changes for a plain target.
With ``TrainConfig.context_curriculum`` = (w0, E) both draws of contexts (step 1 and the
loss batch) become c' − (1 − w(t))(c' − a), c' ~ ρ, around the target's
``context_anchor`` a, w(t) = w0 + (1 − w0)·min(1, t / E) computed from the traced epoch
counter (``schedules.curriculum_schedule``): one program for every epoch.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, NamedTuple, Optional

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.typing import ArrayLike

from flowps_jax.buffer import PC_MAX, BufferState, make_buffer, pc_from_radius, radius_from_pc
from flowps_jax.clusters import kmeans_groups
from flowps_jax.losses import policy_loss
from flowps_jax.pretrain import pretrain_uniform
from flowps_jax.schedules import (alpha_schedule, beta_ramp_factor, beta_schedule, curriculum_schedule,
                                   temperature_schedule)
from flowps_jax.surrogate import ACTIVATIONS, batch_normalizer, floor_rewards, make_surrogate, scale_rewards

__all__ = [
    "Hyper",
    "default_hyper",
    "HYPER_RULES",
    "check_hyper",
    "check_flow_lr_decay",
    "check_anneal_to_posterior",
    "check_beta_ramp",
    "check_reward_temperature",
    "check_context_curriculum",
    "TrainConfig",
    "TrainState",
    "Trainer",
    "make_trainer",
    "sanitize_rewards",
]


class Hyper(NamedTuple):
    """Traced numeric hyperparameters (float32 scalars, or (G,) arrays for a grid).

    alpha_start, alpha_end: entropy-weight ramp α(t) (thesis: 0.9 -> 0.5 or 1.0 -> 0.5).
    decay_epochs: E_dec, length of the ramp; β(t) = 0 before it ends.
    beta: M-projection weight after the ramp (thesis: 1).
    p_c: kernel density level of the duplicate filter, in (0, 1/√(2π)); ρ = φ⁻¹(p_c).
    flow_lr, surrogate_lr: Adam learning rates.
    inner_iters: active surrogate steps per epoch, min(inner_iters, config.inner_iters);
      the default (inf) uses all ``TrainConfig.inner_iters``.
    """

    alpha_start: jnp.ndarray
    alpha_end: jnp.ndarray
    decay_epochs: jnp.ndarray
    beta: jnp.ndarray
    p_c: jnp.ndarray
    flow_lr: jnp.ndarray
    surrogate_lr: jnp.ndarray
    inner_iters: jnp.ndarray


_HYPER_DEFAULTS = dict(
    alpha_start=0.9,
    alpha_end=0.5,
    decay_epochs=4000.0,
    beta=1.0,
    p_c=float(pc_from_radius(0.05)),
    flow_lr=1e-3,
    surrogate_lr=1e-3,
    inner_iters=float("inf"),
)


#: The range of every Hyper field: name -> (the range in words, predicate on a float64 array).
#: Every value must also be finite, except inner_iters, whose +inf means "all of
#: TrainConfig.inner_iters". The one statement of these ranges: ``check_hyper`` applies it to
#: single runs, grids (``flowps_jax.sweep``) and ``experiments.configs.validate``.
HYPER_RULES: dict[str, tuple[str, Callable[[np.ndarray], np.ndarray]]] = {
    "alpha_start": ("> 0", lambda v: v > 0),
    "alpha_end": ("> 0", lambda v: v > 0),
    "decay_epochs": (">= 0", lambda v: v >= 0),
    "beta": (">= 0", lambda v: v >= 0),
    "p_c": (f"in (0, 1/sqrt(2 pi) = {PC_MAX:.5f})", lambda v: (v > 0) & (v < PC_MAX)),
    "flow_lr": ("> 0", lambda v: v > 0),
    "surrogate_lr": ("> 0", lambda v: v > 0),
    "inner_iters": (">= 1 (inf: all TrainConfig.inner_iters)", lambda v: v >= 1),
}


def _concrete(value) -> Optional[np.ndarray]:
    """``value`` as a float64 numpy array, or None when it is traced (jit, grad, eval_shape)."""
    try:
        return np.asarray(value, np.float64)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return None


def check_hyper(hyper: Hyper | Mapping[str, ArrayLike], *, prefix: str = "hyperparameter ") -> None:
    """Raises ValueError for a concrete hyperparameter value outside ``HYPER_RULES``.

    ``hyper`` is a Hyper of scalars or of (G,) arrays (a grid: the message names the
    first bad grid index), or a mapping holding some of its fields. Traced values
    cannot be checked and are skipped (check the concrete grid before tracing it:
    under jit a p_c outside the range is clipped by ``radius_from_pc``).
    The message is one line, ``{prefix}{name}={value} [at grid index g] must be {range}``.
    """
    items = hyper.items() if isinstance(hyper, Mapping) else zip(hyper._fields, hyper)
    for name, raw in items:
        if name not in HYPER_RULES:
            continue
        value = _concrete(raw)
        if value is None:
            continue
        rule, ok = HYPER_RULES[name]
        finite = np.isfinite(value) | (name == "inner_iters")
        with np.errstate(invalid="ignore"):
            good = ok(value) & finite
        if np.all(good):
            continue
        index = tuple(int(i) for i in np.argwhere(~good)[0])
        where = "" if not index else f" at grid index {index[0] if len(index) == 1 else index}"
        must = f"be {rule}" if finite[index] else f"be finite and {rule}"
        raise ValueError(f"{prefix}{name}={value[index]:.6g}{where} must {must}")


@jax.custom_batching.custom_vmap
def _checked(hyper: Hyper) -> Hyper:
    """The identity; under ``jax.vmap`` with concrete inputs it checks the whole grid first.

    Inside a vmapped ``init`` the hyperparameters are batch tracers, which hide the
    values; this rule sees the batched (concrete, unless also jitted) grid instead.
    Nested vmaps check at the outermost level, where the values are concrete.
    """
    return hyper


@_checked.def_vmap
def _checked_vmap(axis_size, in_batched, hyper):
    del axis_size
    check_hyper(hyper)
    return _checked(hyper), in_batched[0]


def default_hyper(**overrides: ArrayLike) -> Hyper:
    """Hyper with the defaults above, fields replaced by ``overrides``.

    Values are broadcast to a common shape, so ``default_hyper(beta=[0.5, 1.0])``
    is a batch of two for ``jax.vmap``. Raises ValueError for an unknown field or an
    out-of-range value.
    """
    unknown = set(overrides) - set(Hyper._fields)
    if unknown:
        raise ValueError(f"unknown hyperparameter(s) {sorted(unknown)}; fields: {Hyper._fields}")
    values = {**_HYPER_DEFAULTS, **overrides}
    arrays = jnp.broadcast_arrays(*[jnp.asarray(values[f], jnp.float32) for f in Hyper._fields])
    hyper = Hyper(*arrays)
    check_hyper(hyper)
    return hyper


def _finite_numbers(value: Any, length: int) -> Optional[tuple]:
    """value as a tuple of ``length`` floats when it is a tuple or list of that many finite
    real numbers (bools excluded), else None."""
    items = tuple(value) if isinstance(value, (tuple, list)) else ()
    ok = len(items) == length and all(isinstance(v, (int, float, np.integer, np.floating))
                                      and not isinstance(v, bool) and np.isfinite(v) for v in items)
    return tuple(float(v) for v in items) if ok else None


def check_flow_lr_decay(value: Any) -> Optional[tuple]:
    """``TrainConfig.flow_lr_decay`` as a tuple of floats (None stays None).

    Raises ValueError unless it is (start >= 0, length > 0, factor in (0, 1]).
    """
    if value is None:
        return None
    decay = _finite_numbers(value, 3)
    if decay is None or not (decay[0] >= 0 and decay[1] > 0 and 0 < decay[2] <= 1):
        raise ValueError("TrainConfig.flow_lr_decay must be (start >= 0, length > 0, factor in (0, 1]) "
                         f"or None, got {value!r}")
    return decay


def check_reward_temperature(value: Any) -> Optional[tuple]:
    """``TrainConfig.reward_temperature`` as a tuple of floats (None stays None).

    Raises ValueError unless it is (T_0 >= 1, start >= 0, length > 0).
    """
    if value is None:
        return None
    temp = _finite_numbers(value, 3)
    if temp is None or not (temp[0] >= 1 and temp[1] >= 0 and temp[2] > 0):
        raise ValueError("TrainConfig.reward_temperature must be (T0 >= 1, start >= 0, length > 0) "
                         f"or None, got {value!r}")
    return temp


def check_anneal_to_posterior(value: Any) -> Optional[tuple]:
    """``TrainConfig.anneal_to_posterior`` as a tuple of floats (None stays None).

    Raises ValueError unless it is (start >= 0, length > 0).
    """
    if value is None:
        return None
    anneal = _finite_numbers(value, 2)
    if anneal is None or not (anneal[0] >= 0 and anneal[1] > 0):
        raise ValueError(f"TrainConfig.anneal_to_posterior must be (start >= 0, length > 0) or None, got {value!r}")
    return anneal


def check_beta_ramp(value: Any) -> Optional[tuple]:
    """``TrainConfig.beta_ramp`` as a tuple of floats (None stays None).

    Raises ValueError unless it is (start_factor in (0, 1], length > 0).
    """
    if value is None:
        return None
    ramp = _finite_numbers(value, 2)
    if ramp is None or not (0 < ramp[0] <= 1 and ramp[1] > 0):
        raise ValueError("TrainConfig.beta_ramp must be (start_factor in (0, 1], length > 0) "
                         f"or None, got {value!r}")
    return ramp


def check_context_curriculum(value: Any) -> Optional[tuple]:
    """``TrainConfig.context_curriculum`` as a tuple of floats (None stays None).

    Raises ValueError unless it is (w0 in [0, 1], epochs > 0).
    """
    if value is None:
        return None
    curr = _finite_numbers(value, 2)
    if curr is None or not (0 <= curr[0] <= 1 and curr[1] > 0):
        raise ValueError("TrainConfig.context_curriculum must be (w0 in [0, 1], epochs > 0) "
                         f"or None, got {value!r}")
    return curr


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Static settings of a run (Python values; changing one recompiles).

    batch_size: N samples (and reward evaluations) per epoch (thesis: 2,000).
    inner_iters: I, the maximum number of surrogate Adam steps per epoch (thesis: 12).
    fresh_inner_samples: thesis variant, a fresh batch per inner step (I·N evaluations).
    loss_batch_size: size of the reparameterised batch of the loss (None: batch_size).
    buffer_size: M; buffer_prefilter: new samples entering the filter (-1: 2M, None: all);
    buffer_method: "fixed_point" or "scan"; buffer_metric: "box" ([-1, 1]^D) or "raw".
    surrogate_hidden, surrogate_activation: the MLP f.
    unscale: use s·f in the loss (non-sparse targets, §6.1).
    pretrain_steps, pretrain_batch_size, pretrain_lr, pretrain_objective: fit of the
      flow to the uniform on the box before training (0 steps: none; objective
      "forward_kl" = maximum likelihood, or "reverse_kl", see flowps_jax.pretrain).
    nonfinite_floor: value for non-finite rewards (None: the batch's lowest finite).
    skip_nonfinite_updates: keep θ when the flow gradient is not finite.
    flow_grad_clip: global-norm clip of the flow gradient (None: none).
    exact_reward_gradient: baseline, not Algorithm 1: the loss uses r itself (which
      must be differentiable) instead of f; the surrogate is not fitted.
    tempered_weights: importance weights w ∝ q̃^(1/α(t)) / p instead of METHOD.md's
      q̃ / p, so that the M-projection aims at the same tempered target as the
      I-projection (off by default: METHOD §3 step 5 is the thesis's choice).
    scaled_weights: with the σ-scaling kept (``unscale`` off) the I-projection aims at
      q̃^(1/(α s)), s = max(σ, 1) of the epoch's batch, not at q̃^(1/α); this multiplies τ by s
      as well, so that with ``tempered_weights`` the M-projection aims at that same target
      (project option, off by default; refused with ``unscale`` or ``exact_reward_gradient``,
      whose losses do not carry s).
    flow_lr_decay: None (constant flow learning rate, the thesis's) or
      (start, length, factor): the flow's learning rate is
      flow_lr · factor^clip((t − start) / length, 0, 1), an exponential decay to
      flow_lr · factor between epochs start and start + length (project option; a
      smaller final step lowers the stochastic spread of θ around the fit).
    actions_per_context: contextual targets only: k actions drawn per context in step 1
      (N / k contexts per epoch; batch_size must be a multiple of k).
    m_projection_from_start: β(t) = β from the first epoch instead of 0 until the α ramp
      ends (project option, METHOD.md §9: meant to let the buffer act before the
      I-projection concentrates the policy; on gmm_rot it does not help while the
      conditional flow stalls, benchmarks/contexts.md).
    flow_steps: K, the flow's Adam steps per epoch on the epoch's loss (thesis: 1). Each
      step draws a fresh reparameterised loss batch (and, for a contextual target, fresh
      loss contexts) and uses the same fitted surrogate and buffer, so K > 1 moves the
      policy further per reward evaluation at K times the flow's cost (project option,
      METHOD.md §7).
    beta_ramp: None (β(t) steps from 0 to β) or (start_factor, length): once the
      M-projection switches on (epoch E_dec, or 0 with ``m_projection_from_start``) its
      weight rises geometrically from start_factor·β to β over ``length`` epochs,
      β(t) = β · start_factor^(1 − clip((t − t_0) / length, 0, 1)) (project option,
      METHOD.md §9: a weak pull while the buffer's importance weights sit on a few
      entries, the full one once they have spread).
    reward_temperature: None (T = 1) or (T0, start, length): the loss uses c·f / T(t)
      and the importance weights r / (T(t)·τ), with T(t) = T0^(1 − clip((t − start) /
      length, 0, 1)) falling geometrically from T0 to 1 (project option).  For fixed α
      the I-projection then aims at q̃^(1/(α T)) (with ``unscale``; without it the
      σ-scaling multiplies T by s).  Unlike a larger α it also heats the M-projection's
      weights, so both terms aim at the same heated target while T > 1.
    anneal_to_posterior: None or (start, length): with the σ-scaling kept, the loss uses
      c(t)·f with c(t) = (α(t) s)^w(t), w(t) = clip((t − start) / length, 0, 1), so that the
      I-projection's target q̃^(1/T), T = (α s)^(1 − w), moves geometrically from the
      σ-scaled q̃^(1/(α s)) to q̃ itself: a small α holds the policy narrow enough for the
      surrogate while it closes in, and from start + length both projections aim at q̃ at
      any α (the yardsticks are then taken at α = 1) (project option, METHOD.md §7;
      refused with ``unscale``, ``exact_reward_gradient``, ``scaled_weights`` and
      ``reward_temperature``).
    context_curriculum: contextual targets only, None (contexts c ~ ρ throughout) or
      (w0, epochs): every context drawn in training (step 1's policy samples and the
      loss batch's fresh contexts) is c = c' − (1 − w(t))(c' − a), c' ~ ρ, with the
      target's ``context_anchor`` a and w(t) = w0 + (1 − w0)·min(1, t / epochs): at
      first contexts near a, the whole of ρ from epoch ``epochs`` on (project option,
      METHOD.md §9: it breaks the rotation symmetry that stalls the conditional flow on
      gmm_rot). For an angle with a = 0 and ρ = U[0, 2π) the draws are U[0, 2πw).
      Pre-training keeps c ~ ρ: its target U(B) is the same at every context, so it has
      no symmetry to break, and it starts the flow near uniform at every context the
      curriculum reaches later. ``evaluate`` keeps the target's held-out contexts.
    weight_groups: K; 0 (default) is METHOD.md's importance weights over the whole buffer.
      K >= 1 partitions the buffer every epoch into K groups by k-means in the buffer's
      metric (``clusters.kmeans_groups``) and normalises the weights within each group, every
      non-empty group carrying 1 / K_nonempty of the M-projection (project option,
      METHOD.md §7: on a sharp reward METHOD's weights are one-hot on the buffer's best entry
      and pull the whole policy onto its mode; per group they pull towards each group's best).
    weight_group_elite: E; 0 (default) groups the whole buffer. E >= 1 (with ``weight_groups``)
      groups only the E valid entries of highest reward and gives the rest weight 0, so that
      every group's best is among the buffer's best (project option: on ``planar_vips`` the
      groups of the whole buffer keep every goal's family but pull mostly towards poor entries).
    surrogate_inputs: "box" (default) normalises the surrogate's inputs by the box, z ∈ [-1, 1]^D;
      "batch" by the epoch's batch itself, z = (x − m) / h with its mean m and h = 2·std per
      dimension (floored at 1e-3 of the box's half-width; ``surrogate.batch_normalizer``), the
      same (m, h) for the fit and the loss of that epoch (with ``fresh_inner_samples``: the first
      inner batch's); ``evaluate`` normalises by its own samples; a contextual target's context
      features keep their box normalisation. A policy that has narrowed to a
      small part of the box is then fitted at the scale it spans (project option, METHOD.md §7;
      refused with ``exact_reward_gradient``, which fits no surrogate).
    surrogate_context_encoding: contextual targets only, K >= 0: the surrogate reads the
      context features (normalised by their box) as their Fourier features [z, sin(πkz),
      cos(πkz)], k = 1..K (``surrogate.make_surrogate(encoded_tail=E, encoding=K)``), as the
      conditional flow's conditioners do with ``make_flow(context_encoding=K)``; 0 (default): z
      itself. The buffer keeps the features as they are (project option, METHOD.md §9).
    reward_floor_quantile: None (default) or q in (0, 1): step 2 floors the batch's rewards at
      their q-quantile before the σ-scaling (``surrogate.floor_rewards``), so σ and the fit of f
      follow the bulk of the batch, not its far tails; the buffer keeps the raw rewards, and the
      ``sigma`` metric is then the floored batch's (project option, METHOD.md §7).
    action_noise: 0 (default) or η > 0: execution noise in training. The reward of a training
      sample x is r(clip(x + ε)), ε ~ N(0, diag((η · (high − low))²)) drawn afresh per sample
      and epoch, while the surrogate, the buffer and the flow keep x, so f fits the expected
      reward under the noise, E_ε r(x + ε), and the policy is pulled to samples that succeed
      when executed with that pose error (project option, METHOD.md §7; ``evaluate`` stays
      noise-free). Off, the random stream is the one without the option.
    """

    batch_size: int = 2000
    inner_iters: int = 12
    fresh_inner_samples: bool = False
    loss_batch_size: Optional[int] = None
    buffer_size: int = 256
    buffer_prefilter: Optional[int] = -1
    buffer_method: str = "fixed_point"
    buffer_metric: str = "box"
    surrogate_hidden: tuple = (64, 64)
    surrogate_activation: str = "silu"
    surrogate_inputs: str = "box"
    unscale: bool = False
    pretrain_steps: int = 0
    pretrain_batch_size: int = 1000
    pretrain_lr: float = 1e-3
    pretrain_objective: str = "forward_kl"
    nonfinite_floor: Optional[float] = None
    skip_nonfinite_updates: bool = True
    flow_grad_clip: Optional[float] = None
    exact_reward_gradient: bool = False
    tempered_weights: bool = False
    scaled_weights: bool = False
    flow_lr_decay: Optional[tuple] = None
    actions_per_context: int = 1
    reward_temperature: Optional[tuple] = None
    m_projection_from_start: bool = False
    context_curriculum: Optional[tuple] = None
    beta_ramp: Optional[tuple] = None
    flow_steps: int = 1
    weight_groups: int = 0
    weight_group_elite: int = 0
    reward_floor_quantile: Optional[float] = None
    anneal_to_posterior: Optional[tuple] = None
    action_noise: float = 0.0
    surrogate_context_encoding: int = 0

    def __post_init__(self):
        def pos_int(name, minimum=1):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum:
                raise ValueError(f"TrainConfig.{name} must be an int >= {minimum}, got {v!r}")

        for name in ("batch_size", "inner_iters", "buffer_size", "pretrain_batch_size", "actions_per_context",
                     "flow_steps"):
            pos_int(name)
        if self.batch_size % self.actions_per_context:
            raise ValueError(f"TrainConfig.batch_size={self.batch_size} must be a multiple of "
                             f"actions_per_context={self.actions_per_context}")
        pos_int("pretrain_steps", 0)
        pos_int("surrogate_context_encoding", 0)
        pos_int("weight_groups", 0)
        pos_int("weight_group_elite", 0)
        q = self.reward_floor_quantile
        if q is not None and (isinstance(q, bool) or not isinstance(q, (int, float, np.floating))
                              or not 0 < q < 1):
            raise ValueError(f"TrainConfig.reward_floor_quantile must be in (0, 1) or None, got {q!r}")
        if self.weight_group_elite and not self.weight_groups:
            raise ValueError("TrainConfig.weight_group_elite needs weight_groups >= 1")
        eta = self.action_noise
        if isinstance(eta, bool) or not isinstance(eta, (int, float, np.floating)) or not (np.isfinite(eta) and eta >= 0):
            raise ValueError(f"TrainConfig.action_noise must be a finite number >= 0, got {eta!r}")
        if self.loss_batch_size is not None:
            pos_int("loss_batch_size")
        if self.buffer_prefilter not in (None, -1):
            pos_int("buffer_prefilter")
        if self.buffer_method not in ("fixed_point", "scan"):
            raise ValueError(f"TrainConfig.buffer_method must be 'fixed_point' or 'scan', got {self.buffer_method!r}")
        if self.buffer_metric not in ("box", "raw"):
            raise ValueError(f"TrainConfig.buffer_metric must be 'box' or 'raw', got {self.buffer_metric!r}")
        hidden = tuple(self.surrogate_hidden)
        if not all(isinstance(h, (int, np.integer)) and not isinstance(h, bool) and h >= 1 for h in hidden):
            raise ValueError(f"TrainConfig.surrogate_hidden must be positive ints, got {self.surrogate_hidden!r}")
        object.__setattr__(self, "surrogate_hidden", tuple(int(h) for h in hidden))
        if self.surrogate_activation not in ACTIVATIONS:
            raise ValueError(f"TrainConfig.surrogate_activation must be one of {sorted(ACTIVATIONS)}, got {self.surrogate_activation!r}")
        if self.surrogate_inputs not in ("box", "batch"):
            raise ValueError(f"TrainConfig.surrogate_inputs must be 'box' or 'batch', got {self.surrogate_inputs!r}")
        if self.surrogate_inputs == "batch" and self.exact_reward_gradient:
            raise ValueError("TrainConfig.surrogate_inputs='batch' needs exact_reward_gradient=False: "
                             "the exact-gradient baseline fits no surrogate")
        if self.pretrain_objective not in ("forward_kl", "reverse_kl"):
            raise ValueError(f"TrainConfig.pretrain_objective must be 'forward_kl' or 'reverse_kl', got {self.pretrain_objective!r}")
        if not (np.isfinite(self.pretrain_lr) and self.pretrain_lr > 0):
            raise ValueError(f"TrainConfig.pretrain_lr must be > 0, got {self.pretrain_lr!r}")
        if self.nonfinite_floor is not None and not np.isfinite(self.nonfinite_floor):
            raise ValueError(f"TrainConfig.nonfinite_floor must be finite or None, got {self.nonfinite_floor!r}")
        if self.scaled_weights and (self.unscale or self.exact_reward_gradient):
            raise ValueError("TrainConfig.scaled_weights needs unscale=False and exact_reward_gradient=False: "
                             "only the σ-scaled surrogate loss has the temperature α(t)·s")
        if self.flow_grad_clip is not None and not self.flow_grad_clip > 0:
            raise ValueError(f"TrainConfig.flow_grad_clip must be > 0 or None, got {self.flow_grad_clip!r}")
        object.__setattr__(self, "flow_lr_decay", check_flow_lr_decay(self.flow_lr_decay))
        object.__setattr__(self, "reward_temperature", check_reward_temperature(self.reward_temperature))
        object.__setattr__(self, "context_curriculum", check_context_curriculum(self.context_curriculum))
        object.__setattr__(self, "beta_ramp", check_beta_ramp(self.beta_ramp))
        object.__setattr__(self, "anneal_to_posterior", check_anneal_to_posterior(self.anneal_to_posterior))
        if self.anneal_to_posterior is not None and (self.unscale or self.exact_reward_gradient or self.scaled_weights
                                                     or self.reward_temperature is not None):
            raise ValueError("TrainConfig.anneal_to_posterior needs unscale=False, exact_reward_gradient=False, "
                             "scaled_weights=False and reward_temperature=None: it sets the σ-scaled loss's "
                             "temperature itself")


@flax.struct.dataclass
class TrainState:
    """Everything a run carries from epoch to epoch (a pytree; checkpointable).

    epoch: int32, epochs done; key: PRNG key that ``run_chunk`` splits per epoch.
    reward_scale: s = max(σ, 1) of the last epoch (undoes the scaling; used by
    ``evaluate``); num_evaluations, nonfinite_total, skipped_updates: running int32
    counters of reward evaluations, non-finite rewards and skipped flow updates.
    """

    epoch: jnp.ndarray
    key: jax.Array
    flow_params: Any
    flow_opt_state: Any
    sur_params: Any
    sur_opt_state: Any
    buffer: BufferState
    hyper: Hyper
    reward_scale: jnp.ndarray
    num_evaluations: jnp.ndarray
    nonfinite_total: jnp.ndarray
    skipped_updates: jnp.ndarray


class Trainer(NamedTuple):
    """Pure functions of one configured run (see module docstring).

    init(key, hyper) -> TrainState
    epoch(state, key) -> (TrainState, metrics dict of scalars)
    run_chunk(state, num_epochs) -> (TrainState, metrics dict of (num_epochs,) arrays)
    evaluate(state, key, num_samples) -> dict of scalars (mixtures: also the (K,) assignment_counts)
    surrogate: the run's ``surrogate.Surrogate`` (its ``apply(state.sur_params, x)`` scores x, or
      (x, features(c)) for a contextual target, on the scale of r / state.reward_scale)
    """

    init: Callable[[jax.Array, Hyper], TrainState]
    epoch: Callable[[TrainState, jax.Array], tuple[TrainState, dict]]
    run_chunk: Callable[[TrainState, int], tuple[TrainState, dict]]
    evaluate: Callable[[TrainState, jax.Array, int], dict]
    config: TrainConfig
    surrogate: Any


def sanitize_rewards(r: ArrayLike, floor: Optional[float] = None):
    """Replaces non-finite rewards by the lowest finite one of the batch (or ``floor``).

    Args:
      r: (N,) raw rewards, possibly NaN/±inf.
      floor: replacement value; None uses min over the finite entries (0 if none).
    Returns:
      (r_clean (N,), finite (N,) bool, count of non-finite entries, int32).
    """
    r = jnp.asarray(r, jnp.float32)
    finite = jnp.isfinite(r)
    if floor is None:
        lowest = jnp.min(jnp.where(finite, r, jnp.inf))
        fill = jnp.where(jnp.isfinite(lowest), lowest, 0.0)
    else:
        fill = jnp.asarray(floor, jnp.float32)
    return jnp.where(finite, r, fill), finite, jnp.sum(~finite).astype(jnp.int32)


def _global_norm(tree) -> jnp.ndarray:
    return jnp.sqrt(sum(jnp.sum(jnp.square(g)) for g in jax.tree.leaves(tree)))


def make_trainer(flow: Any, target: Any, config: TrainConfig = TrainConfig()) -> Trainer:
    """Builds the pure functions of Algorithm 1 for ``flow`` on ``target``.

    Args:
      flow: a Flow (``flowps_jax.flows.make_flow``); its samples live in the target's
        coordinates (give the flow ``box=(target.low, target.high)`` for splines).
      target: an ``envs`` Target; training calls only ``target.reward``
        (``evaluate`` also calls ``target.evaluate``). Or a contextual target (an
        ``envs.ContextualTarget``: ``sample_context``, ``features``, ``reward(x, c)``,
        ``evaluate`` at one context and ``eval_contexts``; module docstring), with a
        conditional flow of context_dim = target.feature_dim.
      config: static settings.

    Raises:
      ValueError: flow and target dimensions differ (or the flow's context_dim and the
        target's features), or config is not a TrainConfig.
    """
    if not isinstance(config, TrainConfig):
        raise ValueError(f"config must be a TrainConfig, got {type(config).__name__}")
    if flow.dim != target.dim:
        raise ValueError(f"flow.dim={flow.dim} differs from target.dim={target.dim}")
    contextual = hasattr(target, "sample_context")
    feature_dim = int(target.feature_dim) if contextual else 0
    if getattr(flow, "context_dim", 0) != feature_dim:
        raise ValueError(f"flow.context_dim={getattr(flow, 'context_dim', 0)} differs from the target's context features "
                         f"({feature_dim}: target {getattr(target, 'name', target)!r} is "
                         f"{'contextual' if contextual else 'not contextual'})")
    if config.actions_per_context != 1 and not contextual:
        raise ValueError(f"TrainConfig.actions_per_context={config.actions_per_context} needs a contextual target")
    anchor = None
    if config.context_curriculum is not None:
        if not contextual:
            raise ValueError(f"TrainConfig.context_curriculum={config.context_curriculum} needs a contextual target, "
                             f"got {getattr(target, 'name', target)!r}")
        if getattr(target, "context_anchor", None) is None:
            raise ValueError(f"TrainConfig.context_curriculum={config.context_curriculum} needs a context_anchor, "
                             f"and target {getattr(target, 'name', target)!r} names none")
        anchor = jnp.asarray(target.context_anchor, jnp.float32)
    dim = target.dim
    low = np.asarray(target.low, np.float32)
    high = np.asarray(target.high, np.float32)
    centre = (low + high) / 2.0
    n = config.batch_size
    n_loss = config.loss_batch_size or n
    num_inner = config.inner_iters

    # Buffer and surrogate live on (x, features(c)) for a contextual target: one joint box.
    joint_dim = dim + feature_dim
    joint_low, joint_high = low, high
    if contextual:
        joint_low = np.concatenate([low, np.asarray(target.feature_low, np.float32)])
        joint_high = np.concatenate([high, np.asarray(target.feature_high, np.float32)])
    box = dict(low=joint_low, high=joint_high) if config.buffer_metric == "box" else {}
    buffer = make_buffer(config.buffer_size, joint_dim, prefilter=config.buffer_prefilter,
                         method=config.buffer_method, **box)
    if config.surrogate_context_encoding and not contextual:
        raise ValueError(f"TrainConfig.surrogate_context_encoding={config.surrogate_context_encoding} needs a "
                         "contextual target")
    surrogate = make_surrogate(joint_dim, hidden=config.surrogate_hidden, activation=config.surrogate_activation,
                               low=joint_low, high=joint_high, encoded_tail=feature_dim if contextual else 0,
                               encoding=config.surrogate_context_encoding)
    min_half = 1e-3 * (high - low) / 2.0
    feature_centre = (joint_low[dim:] + joint_high[dim:]) / 2.0
    feature_half = (joint_high[dim:] - joint_low[dim:]) / 2.0

    def input_norm(x, w):
        """The surrogate's input normalisation for the joint batch x (valid mask w): None is the box's.
        With batch inputs the actions are normalised by the batch, a contextual target's context
        features by their box (they follow ρ, not the policy, and ``evaluate`` sees one context)."""
        if config.surrogate_inputs != "batch":
            return None
        m, h = batch_normalizer(x[:, :dim], w, min_half)
        if contextual:
            m, h = jnp.concatenate([m, feature_centre]), jnp.concatenate([h, feature_half])
        return m, h

    flow_opt = optax.scale_by_adam()
    if config.flow_grad_clip is not None:
        flow_opt = optax.chain(optax.clip_by_global_norm(config.flow_grad_clip), flow_opt)

    def flow_lr_factor(epoch_index):
        """factor^clip((t − start) / length, 0, 1) of ``config.flow_lr_decay`` (1 without it)."""
        if config.flow_lr_decay is None:
            return jnp.float32(1.0)
        start, length, factor = config.flow_lr_decay
        frac = jnp.clip((jnp.asarray(epoch_index, jnp.float32) - start) / length, 0.0, 1.0)
        return jnp.float32(factor) ** frac

    def m_projection_weight(epoch_index, hyper):
        """β(t): ``beta_schedule``, or β throughout with ``config.m_projection_from_start``;
        times ``beta_ramp_factor`` with ``config.beta_ramp``."""
        if config.m_projection_from_start:
            beta, start = jnp.asarray(hyper.beta, jnp.float32), 0.0
        else:
            beta, start = beta_schedule(epoch_index, hyper.beta, hyper.decay_epochs), hyper.decay_epochs
        if config.beta_ramp is None:
            return beta
        start_factor, length = config.beta_ramp
        return beta * beta_ramp_factor(epoch_index, start, start_factor, length)

    def reward_temperature(epoch_index):
        """T(t) of ``config.reward_temperature`` (1 without it)."""
        if config.reward_temperature is None:
            return jnp.float32(1.0)
        return temperature_schedule(epoch_index, *config.reward_temperature)

    def evaluate_batch(x, c=None, noise_key=None):
        """Rewards of a batch of policy samples (at contexts c): (x_safe, r_clean, ok, n_bad);
        with ``noise_key`` the rewards are those of the samples executed with
        ``config.action_noise`` (x_safe stays the sample itself)."""
        x = jax.lax.stop_gradient(x)
        x_ok = jnp.all(jnp.isfinite(x), axis=-1)
        x_safe = jnp.where(x_ok[:, None], x, centre)
        if noise_key is not None:
            eps = jax.random.normal(noise_key, x.shape, x.dtype) * (config.action_noise * (high - low))
            x = jnp.where(x_ok[:, None], jnp.clip(x_safe + eps, low, high), x)
        r_raw = target.reward(x) if c is None else target.reward(x, c)
        r, finite, n_bad = sanitize_rewards(r_raw, config.nonfinite_floor)
        return x_safe, r, finite & x_ok, n_bad

    def training_contexts(key, num, epoch_index):
        """num training contexts (num, C): c ~ ρ, or with ``config.context_curriculum``
        c = c' − (1 − w(t))(c' − a), c' ~ ρ (exactly c' once w(t) = 1)."""
        c = target.sample_context(key, num)
        if anchor is None:
            return c
        shrink = 1.0 - curriculum_schedule(epoch_index, *config.context_curriculum)
        return c - shrink * (c - anchor)

    def draw(params, key, num, epoch_index):
        """num policy samples: (x, c, e) with training contexts c (k actions each) and
        e = features(c); c and e are None for a plain target."""
        if not contextual:
            x, _ = flow.sample_and_log_prob(params, key, num)
            return x, None, None
        k_c, k_x = jax.random.split(key)
        c = jnp.repeat(training_contexts(k_c, num // config.actions_per_context, epoch_index),
                       config.actions_per_context, axis=0)
        e = target.features(c)
        x, _ = flow.sample_and_log_prob(params, k_x, num, context=e)
        return x, c, e

    def joint(x, e):
        """The surrogate's and the buffer's input: x, or (x, features(c))."""
        return x if e is None else jnp.concatenate([x, e], axis=-1)

    def context_features(key, num):
        return target.features(target.sample_context(key, num))

    def init(key: jax.Array, hyper: Hyper) -> TrainState:
        check_hyper(hyper)  # concrete scalars or a concrete grid passed unvmapped
        hyper = _checked(Hyper(*[jnp.asarray(v, jnp.float32) for v in hyper]))  # a vmapped concrete grid
        k_flow, k_pre, k_sur, k_run = jax.random.split(key, 4)
        flow_params = flow.init(k_flow)
        if config.pretrain_steps > 0:
            flow_params, _ = pretrain_uniform(
                flow, flow_params, k_pre, low, high,
                steps=config.pretrain_steps, batch_size=config.pretrain_batch_size,
                learning_rate=config.pretrain_lr, objective=config.pretrain_objective,
                context_sampler=context_features if contextual else None)
        sur_params = surrogate.init(k_sur)
        zero = jnp.array(0, jnp.int32)
        return TrainState(
            epoch=zero, key=k_run,
            flow_params=flow_params, flow_opt_state=flow_opt.init(flow_params),
            sur_params=sur_params, sur_opt_state=surrogate.opt_init(sur_params),
            buffer=buffer.init(), hyper=hyper,
            reward_scale=jnp.array(1.0, jnp.float32),
            num_evaluations=zero, nonfinite_total=zero, skipped_updates=zero)

    def fit_scale(r):
        """Step 2: (r̂, σ, s) of the batch, floored first with ``config.reward_floor_quantile``."""
        if config.reward_floor_quantile is not None:
            r = floor_rewards(r, config.reward_floor_quantile)
        return scale_rewards(r)

    def fit_step_inputs(state: TrainState, key: jax.Array):
        """Steps 1-3: sample, evaluate, scale, fit. Returns the pieces later steps need."""
        hyper = state.hyper
        active = jnp.minimum(hyper.inner_iters, float(num_inner))
        noise_key = None
        if config.action_noise:  # its own key; off, the stream is the one without the option
            key, noise_key = jax.random.split(key)
        if not config.fresh_inner_samples:
            x, c, e = draw(state.flow_params, key, n, state.epoch)
            x, r, ok, n_bad = evaluate_batch(x, c, noise_key)
            x = joint(x, e)
            r_hat, sigma, scale = fit_scale(r)
            w = ok.astype(jnp.float32)
            norm = input_norm(x, w)
            mse_before = surrogate.mse(state.sur_params, x, r_hat, w, norm)
            if config.exact_reward_gradient:
                sur_params, sur_opt = state.sur_params, state.sur_opt_state
            else:
                sur_params, sur_opt, _ = surrogate.fit(
                    state.sur_params, state.sur_opt_state, x, r_hat, num_inner,
                    hyper.surrogate_lr, active_steps=active, weights=w, norm=norm)
            mse_after = surrogate.mse(sur_params, x, r_hat, w, norm)
            return dict(x=x, r=r, ok=ok, n_bad=n_bad, sigma=sigma, scale=scale,
                        mse_before=mse_before, mse_after=mse_after, sur_params=sur_params,
                        sur_opt=sur_opt, evals=jnp.array(n, jnp.int32), norm=norm)

        # Thesis variant: each inner step draws and evaluates a fresh batch.
        def body(carry, inputs):
            sp, so, sigma, scale, mse_b, mse_a, norm = carry
            k, step_key = inputs
            on = k < active
            x, c, e = draw(state.flow_params, step_key, n, state.epoch)
            x, r, ok, n_bad = evaluate_batch(x, c, None if noise_key is None else jax.random.fold_in(noise_key, k))
            x = joint(x, e)
            r_hat, sig, sc = fit_scale(r)
            w = ok.astype(jnp.float32)
            if norm is not None:  # the first inner batch's normalisation, for the whole epoch
                norm = jax.tree.map(lambda new, old: jnp.where(k == 0, new, old), input_norm(x, w), norm)
            if config.exact_reward_gradient:
                sp_new, so_new, loss = sp, so, surrogate.mse(sp, x, r_hat, w, norm)
            else:
                sp_new, so_new, loss = surrogate.step(sp, so, x, r_hat, hyper.surrogate_lr, w, norm)
            sp, so = jax.tree.map(lambda a, b: jnp.where(on, a, b), (sp_new, so_new), (sp, so))
            mse_after = surrogate.mse(sp, x, r_hat, w, norm)
            pick = lambda new, old: jnp.where(on, new, old)
            carry = (sp, so, pick(sig, sigma), pick(sc, scale),
                     jnp.where(k == 0, loss, mse_b), pick(mse_after, mse_a), norm)
            return carry, (x, r, ok & on, jnp.where(on, n_bad, 0))

        keys = jax.random.split(key, num_inner)
        norm0 = None
        if config.surrogate_inputs == "batch":
            norm0 = (jnp.zeros(joint_dim, jnp.float32), jnp.ones(joint_dim, jnp.float32))
        init = (state.sur_params, state.sur_opt_state, jnp.float32(0), jnp.float32(1),
                jnp.float32(0), jnp.float32(0), norm0)
        (sp, so, sigma, scale, mse_b, mse_a, norm), (xs, rs, oks, bads) = jax.lax.scan(
            body, init, (jnp.arange(num_inner), keys))
        n_active = jnp.sum(jnp.arange(num_inner) < active).astype(jnp.int32)
        return dict(x=xs.reshape(-1, joint_dim), r=rs.reshape(-1), ok=oks.reshape(-1),
                    n_bad=jnp.sum(bads), sigma=sigma, scale=scale, mse_before=mse_b,
                    mse_after=mse_a, sur_params=sp, sur_opt=so, evals=n_active * n, norm=norm)

    def epoch(state: TrainState, key: jax.Array):
        hyper = state.hyper
        k_fit, k_loss = jax.random.split(key)
        alpha = alpha_schedule(state.epoch, hyper.alpha_start, hyper.alpha_end, hyper.decay_epochs)
        beta = m_projection_weight(state.epoch, hyper)

        fit = fit_step_inputs(state, k_fit)
        new_buffer = buffer.add(state.buffer, fit["x"], fit["r"], radius_from_pc(hyper.p_c), fit["ok"])

        sur_params = jax.lax.stop_gradient(fit["sur_params"])
        temperature = reward_temperature(state.epoch)
        loss_scale = (fit["scale"] if config.unscale else jnp.float32(1.0)) / temperature
        if config.anneal_to_posterior is not None:  # T = (α s)^(1 − w(t)): σ-scaled -> q̃
            start, length = config.anneal_to_posterior
            w = jnp.clip((jnp.asarray(state.epoch, jnp.float32) - start) / length, 0.0, 1.0)
            loss_scale = (alpha * fit["scale"]) ** w
        lr = hyper.flow_lr * flow_lr_factor(state.epoch)
        # each buffer pair keeps its own context; the loss batch draws fresh ones every step
        buffer_x = new_buffer.x[:, :dim] if contextual else new_buffer.x
        buffer_kw = dict(buffer_context=new_buffer.x[:, dim:]) if contextual else {}
        buffer_valid = new_buffer.valid
        if config.weight_groups:
            if config.weight_group_elite:
                elite = min(config.weight_group_elite, config.buffer_size)
                _, best = jax.lax.top_k(jnp.where(buffer_valid, new_buffer.r, -jnp.inf), elite)
                buffer_valid = buffer_valid & jnp.zeros_like(buffer_valid).at[best].set(True)
            groups = kmeans_groups(buffer.metric(new_buffer.x), buffer_valid,
                                   config.weight_groups)
            buffer_kw = dict(buffer_kw, buffer_groups=groups, num_groups=config.weight_groups)
        weight_temperature = temperature * (alpha if config.tempered_weights else 1.0)
        if config.scaled_weights:  # the σ-scaled loss's own temperature, α T s
            weight_temperature = weight_temperature * fit["scale"]

        def flow_update(carry, step_key):
            """Steps 5-6 once: one Adam step of θ on the loss of a fresh batch."""
            flow_params, flow_opt_state = carry
            context_kw, e_loss = buffer_kw, None
            if contextual:
                k_ctx, step_key = jax.random.split(step_key)
                c_loss = training_contexts(k_ctx, n_loss, state.epoch)
                e_loss = target.features(c_loss)
                context_kw = dict(buffer_kw, context=e_loss)
            if config.exact_reward_gradient:
                exact = target.reward if not contextual else (lambda x: target.reward(x, c_loss))
                reward_fn = lambda x: exact(x) / temperature
            else:
                reward_fn = lambda x: loss_scale * surrogate.apply(sur_params, joint(x, e_loss), fit["norm"])

            def loss_fn(params):
                return policy_loss(
                    params, step_key, flow=flow, reward_fn=reward_fn, num_samples=n_loss,
                    alpha=alpha, beta=beta, buffer_x=buffer_x, buffer_r=new_buffer.r,
                    buffer_valid=buffer_valid,
                    weight_temperature=weight_temperature,
                    **context_kw)

            (_, parts), grads = jax.value_and_grad(loss_fn, has_aux=True)(flow_params)
            grad_norm = _global_norm(grads)
            finite = jnp.isfinite(grad_norm) & jnp.isfinite(parts.loss)
            updates, opt_state = flow_opt.update(grads, flow_opt_state, flow_params)
            params = jax.tree.map(lambda p, u: p - lr * u, flow_params, updates)
            skip = ~finite if config.skip_nonfinite_updates else jnp.array(False)
            params, opt_state = jax.tree.map(
                lambda new, old: jnp.where(skip, old, new),
                (params, opt_state), (flow_params, flow_opt_state))
            return (params, opt_state), (parts, grad_norm, skip.astype(jnp.int32))

        carry = (state.flow_params, state.flow_opt_state)
        if config.flow_steps == 1:  # the thesis's single step, with the epoch's loss key itself
            (params, opt_state), (parts, grad_norm, skipped) = flow_update(carry, k_loss)
        else:
            (params, opt_state), (parts, grad_norm, skipped) = jax.lax.scan(
                flow_update, carry, jax.random.split(k_loss, config.flow_steps))
            parts, grad_norm = jax.tree.map(lambda v: v[-1], (parts, grad_norm))  # the last step's
            skipped = jnp.sum(skipped)

        r_valid = jnp.where(fit["ok"], fit["r"], -jnp.inf)
        n_ok = jnp.maximum(jnp.sum(fit["ok"]), 1)
        metrics = dict(
            epoch=state.epoch,
            alpha=alpha,
            beta=beta,
            reward_mean=jnp.sum(jnp.where(fit["ok"], fit["r"], 0.0)) / n_ok,
            reward_max=jnp.max(r_valid),
            sigma=fit["sigma"],
            surrogate_mse_before=fit["mse_before"],
            surrogate_mse=fit["mse_after"],
            buffer_fill=jnp.sum(new_buffer.valid).astype(jnp.int32),
            buffer_reward_max=jnp.max(jnp.where(new_buffer.valid, new_buffer.r, -jnp.inf)),
            loss=parts.loss,
            i_projection=parts.i_projection,
            m_projection=parts.m_projection,
            entropy=parts.entropy,
            grad_norm=grad_norm,
            flow_lr=lr,
            temperature=temperature,
            nonfinite_count=fit["n_bad"],
            update_skipped=skipped,
        )
        new_state = state.replace(
            epoch=state.epoch + 1,
            flow_params=params, flow_opt_state=opt_state,
            sur_params=fit["sur_params"], sur_opt_state=fit["sur_opt"],
            buffer=new_buffer, reward_scale=fit["scale"],
            num_evaluations=state.num_evaluations + fit["evals"],
            nonfinite_total=state.nonfinite_total + fit["n_bad"],
            skipped_updates=state.skipped_updates + skipped)
        return new_state, metrics

    def run_chunk(state: TrainState, num_epochs: int):
        def body(s, _):
            key, sub = jax.random.split(s.key)
            return epoch(s.replace(key=key), sub)

        return jax.lax.scan(body, state, None, length=num_epochs)

    def eval_alpha(state: TrainState):
        """The α of the target the run ends at: α_end, or 1 with ``config.anneal_to_posterior``."""
        return jnp.float32(1.0) if config.anneal_to_posterior is not None else state.hyper.alpha_end

    def evaluate_at(state: TrainState, key: jax.Array, num_samples: int, c=None) -> dict:
        """The sample-based yardsticks of ``evaluate`` (at one context c (C,) if given)."""
        k_x, k_eval = jax.random.split(key)
        params = state.flow_params
        if c is None:
            x, log_p = flow.sample_and_log_prob(params, k_x, num_samples)
            out = dict(target.evaluate(k_eval, x, lambda y: flow.log_prob(params, y), eval_alpha(state)))
            x_safe, r, ok, n_bad = evaluate_batch(x)
            z = x_safe
        else:
            e = target.features(c[None])[0]
            x, log_p = flow.sample_and_log_prob(params, k_x, num_samples, context=e)
            out = dict(target.evaluate(k_eval, x, c, lambda y: flow.log_prob(params, y, context=e),
                                       eval_alpha(state)))
            x_safe, r, ok, n_bad = evaluate_batch(x, jnp.broadcast_to(c, (num_samples,) + c.shape))
            z = joint(x_safe, jnp.broadcast_to(e, (num_samples,) + e.shape))
        w = ok.astype(jnp.float32)
        out.update(
            entropy=-jnp.mean(log_p),
            reward_mean=jnp.sum(w * r) / jnp.maximum(jnp.sum(w), 1.0),
            nonfinite_count=n_bad,
            surrogate_mse=surrogate.mse(state.sur_params, z, r / state.reward_scale, w, input_norm(z, w)))
        return out

    def evaluate(state: TrainState, key: jax.Array, num_samples: int) -> dict:
        """Yardsticks of the current policy on ``num_samples`` fresh samples (static).

        target.evaluate's dict (against q̃^(1/α_end); for a mixture METHOD's coverage, the
        earlier coverage_of_hits and the (K,) assignment_counts they come from) plus:
        entropy = −mean log p,
        reward_mean (non-finite rewards replaced as in training), surrogate_mse of
        f against r / reward_scale on these samples (with ``surrogate_inputs="batch"``
        normalised by these samples), buffer_fill, alpha, beta, epoch.

        A contextual target: ``num_samples`` samples of p(· | c_j) at each of the J
        held-out ``target.eval_contexts`` (one after another, lax.map); every entry is the
        mean over the contexts, ``<name>_min`` the worst context's and
        ``<name>_per_context`` the (J,) values, for coverage and precision (or the
        target's success_rate); assignment_counts is (J, K).
        """
        if not contextual:
            out = evaluate_at(state, key, num_samples)
        else:
            contexts = jnp.asarray(target.eval_contexts, jnp.float32)
            keys = jax.random.split(key, contexts.shape[0])
            per = jax.lax.map(lambda kc: evaluate_at(state, kc[0], num_samples, kc[1]), (keys, contexts))
            out = {k: (v if v.ndim > 1 else jnp.mean(v)) for k, v in per.items()}
            out["nonfinite_count"] = jnp.sum(per["nonfinite_count"])
            for name in ("coverage", "precision", "success_rate"):
                if name in per:
                    out[f"{name}_min"] = jnp.min(per[name])
                    out[f"{name}_per_context"] = per[name]
        out.update(
            buffer_fill=jnp.sum(state.buffer.valid).astype(jnp.int32),
            alpha=alpha_schedule(state.epoch, state.hyper.alpha_start, state.hyper.alpha_end, state.hyper.decay_epochs),
            beta=m_projection_weight(state.epoch, state.hyper),
            epoch=state.epoch,
        )
        return out

    return Trainer(init=init, epoch=epoch, run_chunk=run_chunk, evaluate=evaluate, config=config,
                   surrogate=surrogate)
