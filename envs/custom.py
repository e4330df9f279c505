"""A user's own reward as a ``Target``: ``target_from_reward(fn, low, high, ...)``.

The method needs nothing of a target but a batched reward r(x) on a box B (thesis §4.1:
q~(x) = exp(r(x)) is only ever evaluated, never differentiated or normalised).  This module
turns a user's function into the ``Target`` that ``flowps_jax.train.make_trainer`` takes:

    target = envs.target_from_reward(fn, low, high)              # fn in jax.numpy
    target = envs.target_from_reward(rig, low, high, host=True)  # fn in numpy, on the host

``fn`` maps a batch x (N, D) float32 to N real rewards.  A JAX function is traced into the
jitted training step like the analytic targets.  A host function (numpy, a simulator, a
test rig) leaves the compiled program through ``jax.pure_callback``: it receives a numpy
float32 array (M, D) and returns (M,); under ``jax.vmap`` (a grid of runs,
``flowps_jax.sweep``) the batches of all G vmapped runs reach it as one flat batch of
M = G * N rows (``vmap_method="expand_dims"``), so a grid costs one host call per epoch;
a grid sharded over several devices is gathered onto one device for that call.
JAX treats the callback as pure: it may call it again or skip a call whose result is unused
(Algorithm 1 uses every result, once).  A host reward is not differentiable, so
``TrainConfig(exact_reward_gradient=True)`` (a baseline that differentiates r) needs a JAX
reward.

What ``fn`` sees: points of the box only.  Every batch is clipped to [low, high] and a
row with a non-finite coordinate is replaced by the box centre before ``fn`` is called
(the trainer already ignores such rows), so a rig is never commanded outside the box a
user gave.  The flows used with a box put (almost) all their mass inside it; a sample
outside gets the reward of its nearest point of the box.

Non-finite rewards.  NaN, +inf and -inf are what the trainer treats as failed evaluations
(``flowps_jax.train``, step 1): it replaces them by the batch's lowest finite reward (or
``TrainConfig.nonfinite_floor``), counts them (``metrics["nonfinite_count"]``,
``TrainState.nonfinite_total``) and keeps them out of the replay buffer; the flow update is
skipped if the gradient is still not finite (``skip_nonfinite_updates``).  So a reward may
return -inf (log 0) or NaN where an attempt fails, but +inf is never a best reward: it
counts as a failure too.  At construction ``fn`` is evaluated once on ``probe`` points of
the box (its centre and uniform draws of ``numpy.random.default_rng(0)``) and a
ValueError names the point where it returned +inf, or says so when it returned no finite
value at all (a reward the method cannot learn from); ``probe=0`` skips those calls.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from envs.targets import Target

__all__ = ["target_from_reward"]


def _check_box(low, high) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) as (D,) float32 arrays; ValueError for anything but finite low < high."""
    arrays = []
    for label, value in (("low", low), ("high", high)):
        try:
            arr = np.asarray(value, np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{label} must be a sequence of numbers, got {value!r}") from None
        if arr.ndim != 1 or arr.size == 0:
            raise ValueError(f"{label} must be a 1-D sequence of D >= 1 numbers, got shape {arr.shape}")
        arrays.append(arr)
    low64, high64 = arrays
    if low64.size != high64.size:
        raise ValueError(f"low has {low64.size} values but high has {high64.size}")
    if not (np.all(np.isfinite(low64)) and np.all(np.isfinite(high64))):
        raise ValueError(f"the box must be finite, got low={low64.tolist()} and high={high64.tolist()}")
    low32, high32 = low64.astype(np.float32), high64.astype(np.float32)
    bad = np.flatnonzero(~(low32 < high32))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"the box needs low < high in every dimension (in float32), got "
                         f"low[{i}]={float(low64[i])} >= high[{i}]={float(high64[i])}")
    return low32, high32


def _check_output(r_shape, r_dtype, n: int, dim: int) -> None:
    """ValueError unless fn's output on an (n, dim) batch is (n,) real numbers."""
    if tuple(r_shape) != (n,):
        raise ValueError(f"the reward must return shape ({n},) for a batch x of shape ({n}, {dim}), "
                         f"got {tuple(r_shape)}")
    dtype = np.dtype(r_dtype)
    if dtype == np.bool_ or not (np.issubdtype(dtype, np.floating) or np.issubdtype(dtype, np.integer)):
        raise ValueError(f"the reward must return real numbers (r = log q~, float or int), got dtype {dtype}")


def _check_probe(x: np.ndarray, r: np.ndarray) -> None:
    """ValueError for a +inf reward or for no finite reward at the probe points."""
    pos_inf = np.flatnonzero(np.isposinf(r))
    if pos_inf.size:
        point = np.round(x[pos_inf[0]].astype(np.float64), 6).tolist()
        raise ValueError(f"the reward is +inf at x={point}: r = log q~ must be finite (NaN or -inf for a "
                         "failed attempt), and the trainer would count +inf as a failure")
    if not np.any(np.isfinite(r)):
        raise ValueError(f"the reward is non-finite at all {r.size} probe points of the box (first value "
                         f"{float(r[0])}): the trainer would see a constant reward; pass probe=0 to skip this check")


def _default_evaluate(reward: Callable) -> Callable:
    def evaluate(key, x, log_prob_fn=None, alpha=1.0):
        """mean_reward and max_reward over the finite rewards of x, nonfinite_rate (jittable)."""
        del key, log_prob_fn, alpha  # no reference to compare with: the reward is the yardstick
        r = reward(x)
        finite = jnp.isfinite(r)
        num = jnp.maximum(jnp.sum(finite), 1)
        return {
            "mean_reward": jnp.sum(jnp.where(finite, r, 0.0)) / num,
            "max_reward": jnp.max(jnp.where(finite, r, -jnp.inf)),
            "nonfinite_rate": jnp.mean((~finite).astype(jnp.float32)),
        }

    return evaluate


def target_from_reward(fn: Callable, low, high, *, host: bool = False, name: str | None = None,
                       evaluate: Callable | None = None, probe: int = 8) -> Target:
    """The ``Target`` of a user's batched reward ``fn`` on the box [low, high] (module docstring).

    Args:
      fn: x (N, D) float32 -> (N,) rewards r(x) = log q~(x) (float or int; cast to float32).
        With ``host=False`` a jax.numpy function (traced, jittable, vmappable); with
        ``host=True`` any Python function of a numpy array, called through
        ``jax.pure_callback`` once per batch (under vmap once per flat batch of all runs).
      low, high: sequences of D finite numbers with low < high: the box B.
      host: call ``fn`` on the host (numpy) instead of tracing it.
      name: the target's name (default ``fn.__name__``).
      evaluate: yardsticks (key, x (S, D), log_prob_fn, alpha) -> dict of scalars, jittable;
        default: mean_reward and max_reward (over finite rewards) and nonfinite_rate of x.
      probe: number of box points (centre + uniform draws) at which ``fn`` is called once
        here to check its output; 0 skips the calls (a JAX ``fn``'s output shape is still
        checked, by tracing it).
    Returns:
      Target with ``reward`` (N, D) -> (N,) float32 that clips x to the box (module
      docstring), ``evaluate``, no exact ``log_prob``/``sample``, and info holding ``fn``,
      ``host`` and ``temperable`` = False (there is no tempered reference).
    Raises:
      ValueError (one line, naming the value): fn not callable; a box that is not
      finite, of unequal lengths or with low >= high somewhere; fn's output of the wrong
      shape or dtype, +inf, or non-finite at every probe point; a JAX ``fn`` that cannot be
      traced (the message suggests ``host=True``).
    """
    if not callable(fn):
        raise ValueError(f"the reward must be callable, got {fn!r}")
    if not isinstance(host, (bool, np.bool_)):
        raise ValueError(f"host must be True or False, got {host!r}")
    if evaluate is not None and not callable(evaluate):
        raise ValueError(f"evaluate must be callable or None, got {evaluate!r}")
    if isinstance(probe, bool) or not isinstance(probe, (int, np.integer)) or probe < 0:
        raise ValueError(f"probe must be an int >= 0, got {probe!r}")
    low, high = _check_box(low, high)
    dim = low.size
    centre = (low + high) / 2.0
    name = str(name) if name is not None else getattr(fn, "__name__", "custom")

    def host_reward(x):
        x = np.asarray(x, np.float32)
        flat = x.reshape(-1, dim)
        r = np.asarray(fn(flat))
        _check_output(r.shape, r.dtype, flat.shape[0], dim)
        return r.astype(np.float32).reshape(x.shape[:-1])

    def inside(x):
        """x clipped to the box; rows with a non-finite entry at the centre."""
        finite = jnp.all(jnp.isfinite(x), axis=-1, keepdims=True)
        return jnp.where(finite, jnp.clip(x, low, high), centre)

    def reward(x):
        x = jnp.asarray(x, jnp.float32)
        if x.ndim != 2 or x.shape[1] != dim:
            raise ValueError(f"target {name!r} takes x of shape (N, {dim}), got {x.shape}")
        x = inside(x)
        if host:
            shape = jax.ShapeDtypeStruct(x.shape[:1], jnp.float32)
            return jax.pure_callback(host_reward, shape, x, vmap_method="expand_dims")
        r = fn(x)
        _check_output(jnp.shape(r), jnp.result_type(r), x.shape[0], dim)
        return jnp.asarray(r, jnp.float32)

    u = np.random.default_rng(0).uniform(size=(max(int(probe), 1) - 1, dim))
    probe_x = np.concatenate([centre[None], low + (high - low) * u]).astype(np.float32)
    if host:
        if probe:
            _check_probe(probe_x, host_reward(probe_x))
    else:
        try:
            jax.eval_shape(reward, jax.ShapeDtypeStruct(probe_x.shape, jnp.float32))
        except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError,
                jax.errors.TracerBoolConversionError) as err:
            raise ValueError(f"the reward {name!r} cannot be traced by JAX ({type(err).__name__}); "
                             "pass host=True to call it on the host through jax.pure_callback") from None
        if probe:
            _check_probe(probe_x, np.asarray(jax.jit(reward)(probe_x)))
    info = {"fn": fn, "host": bool(host), "temperable": False}
    return Target(name=name, dim=dim, low=low, high=high, reward=reward,
                  evaluate=evaluate if evaluate is not None else _default_evaluate(reward), info=info)
