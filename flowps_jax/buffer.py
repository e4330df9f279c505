"""Fixed-size replay buffer with the Gaussian-kernel duplicate filter (thesis §4.4).

The buffer keeps the best samples seen so far, spread over the search space, as a
stand-in for samples of the target in the M-projection term of the loss.

Duplicates (METHOD.md §3, step 4). Let φ be the standard normal density. The radius
ρ solves φ(ρ) = p_c, i.e.

    ρ = sqrt(−2 ln(p_c √(2π))),      0 < p_c < 1/√(2π) ≈ 0.3989.

Two samples are duplicates when their Euclidean distance is below ρ, measured in the
box normalised to [-1, 1]^D (z = 2 (x − low) / (high − low) − 1) when the buffer is
built with a box, in raw coordinates otherwise. Among duplicates the one with the
larger reward is kept, and at most M samples are kept, largest rewards first.

Algorithm (greedy non-maximum suppression in reward order). The candidates (the
buffer's valid entries plus the new batch) are sorted by reward, descending; a
candidate is kept iff it is valid and no kept candidate ranked before it lies within
ρ; the first M kept ones form the new buffer. Two jittable, fixed-shape
implementations give the same result:

* ``"fixed_point"`` (default): with A_ij = [j ranked before i and ‖z_i − z_j‖ < ρ],
  iterate keep ← valid ∧ ¬(A · keep) from keep = valid until nothing changes. The
  greedy recursion keep_i = valid_i ∧ ¬∃j<i: A_ij ∧ keep_j has exactly one solution,
  so the fixed point is the greedy answer; after k sweeps the first k ranks are
  final, so it stops after at most C + 1 sweeps and in practice after a few (the
  depth of the longest suppression chain). Each sweep is one C × C boolean
  mat-vec: few sequential steps, good on accelerators; memory O(C²).
* ``"scan"``: a ``lax.scan`` over the C ranks, each step testing one candidate
  against all others: C sequential steps, memory O(C·D).

Cost control (pre-filter). Of the new batch only the ``prefilter`` samples with the
largest rewards become candidates (default 2M; ``None`` keeps all). The result equals
the unfiltered one whenever the filter fills all M slots with rewards at least the
prefilter-th best new reward, i.e. once the buffer is full of good samples (the
steady state); before that, a low-reward new sample far from everything kept may
be left out where the unfiltered filter would have taken it into a free slot.

p_c. ``radius_from_pc`` raises ``ValueError`` for a concrete p_c outside
(0, 1/√(2π)); a traced p_c (inside ``jit``/``vmap``) cannot be checked and is clipped
into [1e-30, (1 − 1e-7)/√(2π)], so ρ stays finite and positive.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

__all__ = [
    "BufferState",
    "Buffer",
    "make_buffer",
    "radius_from_pc",
    "pc_from_radius",
    "greedy_suppression",
    "PC_MAX",
]

PC_MAX = 1.0 / math.sqrt(2.0 * math.pi)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_PC_CLIP = (1e-30, PC_MAX * (1.0 - 1e-7))


def _concrete(x) -> Optional[np.ndarray]:
    """The value of ``x`` as a numpy array, or None when ``x`` is traced."""
    try:
        return np.asarray(x)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return None


def radius_from_pc(p_c: ArrayLike) -> jnp.ndarray:
    """Duplicate radius ρ = sqrt(−2 ln(p_c √(2π))), the solution of φ(ρ) = p_c (§4.4).

    Raises:
      ValueError: if p_c is concrete and not inside (0, 1/√(2π)).
    A traced p_c is clipped into the valid interval instead (see module docstring).
    """
    value = _concrete(p_c)
    if value is not None and not (np.all(value > 0.0) and np.all(value < PC_MAX)):
        raise ValueError(f"p_c must lie in (0, 1/sqrt(2*pi) = {PC_MAX:.6f}), got {value}")
    p = jnp.clip(jnp.asarray(p_c, jnp.float32), *_PC_CLIP)
    rho_sq = -2.0 * (jnp.log(p) + _HALF_LOG_2PI)
    return jnp.sqrt(jnp.maximum(rho_sq, 0.0))


def pc_from_radius(rho: ArrayLike) -> jnp.ndarray:
    """Inverse of ``radius_from_pc``: p_c = φ(ρ) = exp(−ρ²/2) / √(2π), ρ > 0."""
    rho = jnp.asarray(rho, jnp.float32)
    return jnp.exp(-0.5 * rho**2 - _HALF_LOG_2PI)


class BufferState(NamedTuple):
    """Fixed-size buffer contents; slots with ``valid == False`` are empty.

    x: (M, D) float32 samples, in the target's coordinates; r: (M,) float32 rewards;
    valid: (M,) bool. Valid entries come first, sorted by reward (descending).
    """

    x: jnp.ndarray
    r: jnp.ndarray
    valid: jnp.ndarray


class Buffer(NamedTuple):
    """Pure functions of a buffer of ``capacity`` samples in ``dim`` dimensions.

    init() -> BufferState                       (all slots empty)
    add(state, x (N, D), r (N,), rho, valid=None (N,) bool) -> BufferState
    metric(x (..., D)) -> z                     the coordinates distances are measured in
    """

    init: Callable[[], BufferState]
    add: Callable[..., BufferState]
    capacity: int
    dim: int
    metric: Callable[[ArrayLike], jnp.ndarray]


def _pairwise_sq_dist(z: jnp.ndarray) -> jnp.ndarray:
    """(C, C) squared Euclidean distances, full float32 precision on every backend."""
    sq = jnp.sum(z * z, axis=-1)
    gram = jnp.matmul(z, z.T, precision=jax.lax.Precision.HIGHEST)
    return jnp.maximum(sq[:, None] + sq[None, :] - 2.0 * gram, 0.0)


def greedy_suppression(
    z: jnp.ndarray,
    valid: jnp.ndarray,
    rho: ArrayLike,
    max_keep: int,
    method: str = "fixed_point",
) -> jnp.ndarray:
    """Greedy non-maximum suppression over candidates already sorted by rank.

    Args:
      z: (C, D) candidate positions (in the metric space of the filter), best first.
      valid: (C,) bool, candidates that may be kept.
      rho: duplicate radius; i and j are duplicates when ‖z_i − z_j‖ < ρ.
      max_keep: static cap M on the number kept.
      method: "fixed_point" or "scan" (see module docstring); same result.

    Returns:
      (C,) bool, keep_i = valid_i ∧ ¬∃ j < i: keep_j ∧ ‖z_i − z_j‖ < ρ, and only the
      first ``max_keep`` such i.
    """
    num = z.shape[0]
    rho_sq = jnp.asarray(rho, jnp.float32) ** 2
    if method == "fixed_point":
        earlier = jnp.tril(jnp.ones((num, num), bool), k=-1)
        adj = (_pairwise_sq_dist(z) < rho_sq) & earlier

        def sweep(keep):
            return valid & ~jnp.any(adj & keep[None, :], axis=1)

        def cond(carry):
            _, changed, it = carry
            return changed & (it <= num)

        def body(carry):
            keep, _, it = carry
            new = sweep(keep)
            return new, jnp.any(new != keep), it + 1

        keep, _, _ = jax.lax.while_loop(cond, body, (valid, jnp.array(True), jnp.array(0)))
        rank = jnp.cumsum(keep)
        return keep & (rank <= max_keep)
    if method == "scan":

        def step(carry, i):
            suppressed, count = carry
            keep_i = valid[i] & ~suppressed[i] & (count < max_keep)
            near = jnp.sum((z - z[i]) ** 2, axis=-1) < rho_sq
            suppressed = suppressed | (keep_i & near)
            return (suppressed, count + keep_i.astype(jnp.int32)), keep_i

        init = (jnp.zeros((num,), bool), jnp.array(0, jnp.int32))
        _, keep = jax.lax.scan(step, init, jnp.arange(num))
        return keep
    raise ValueError(f"method must be 'fixed_point' or 'scan', got {method!r}")


def make_buffer(
    capacity: int,
    dim: int,
    *,
    low: Optional[ArrayLike] = None,
    high: Optional[ArrayLike] = None,
    prefilter: Optional[int] = -1,
    method: str = "fixed_point",
) -> Buffer:
    """Builds the buffer's pure ``init``/``add`` functions (flashbax style).

    Args:
      capacity: M, the number of slots (static).
      dim: D, the sample dimension (static).
      low, high: (D,) box; distances are measured in the box mapped onto [-1, 1]^D.
        Both None: raw coordinates.
      prefilter: how many of the new batch (best rewards first) become candidates;
        -1 (default) means 2M, None means all (exact but O((N + M)²) memory).
      method: "fixed_point" or "scan" (see ``greedy_suppression``).

    Raises:
      ValueError: on a non-positive capacity/dim/prefilter, a bad method, or a box
        with the wrong shape or high <= low.
    """
    if not isinstance(capacity, int) or capacity < 1:
        raise ValueError(f"capacity must be a positive int, got {capacity!r}")
    if not isinstance(dim, int) or dim < 1:
        raise ValueError(f"dim must be a positive int, got {dim!r}")
    if method not in ("fixed_point", "scan"):
        raise ValueError(f"method must be 'fixed_point' or 'scan', got {method!r}")
    if prefilter == -1:
        prefilter = 2 * capacity
    if prefilter is not None and (not isinstance(prefilter, int) or prefilter < 1):
        raise ValueError(f"prefilter must be a positive int, -1 or None, got {prefilter!r}")
    if (low is None) != (high is None):
        raise ValueError("give both low and high, or neither")
    if low is not None:
        low_np = np.asarray(low, np.float32).reshape(-1)
        high_np = np.asarray(high, np.float32).reshape(-1)
        if low_np.shape != (dim,) or high_np.shape != (dim,):
            raise ValueError(f"low/high must have shape ({dim},), got {low_np.shape}, {high_np.shape}")
        if not np.all(high_np > low_np):
            raise ValueError(f"need high > low, got low={low_np}, high={high_np}")
        centre = (high_np + low_np) / 2.0
        half = (high_np - low_np) / 2.0
    else:
        centre = np.zeros((dim,), np.float32)
        half = np.ones((dim,), np.float32)

    def metric(x: ArrayLike) -> jnp.ndarray:
        """x in the buffer's metric: the box mapped onto [-1, 1]^D, or raw coordinates."""
        return (jnp.asarray(x, jnp.float32) - centre) / half

    def init() -> BufferState:
        return BufferState(
            x=jnp.zeros((capacity, dim), jnp.float32),
            r=jnp.zeros((capacity,), jnp.float32),
            valid=jnp.zeros((capacity,), bool),
        )

    def add(state: BufferState, x: ArrayLike, r: ArrayLike, rho: ArrayLike, valid=None) -> BufferState:
        """Merges a batch into the buffer with the duplicate filter.

        Args:
          state: current BufferState.
          x: (N, D) new samples; r: (N,) their rewards.
          rho: duplicate radius (e.g. ``radius_from_pc(p_c)``), may be traced.
          valid: optional (N,) bool; False excludes a sample. Non-finite rewards are
            always excluded.
        Returns:
          the new BufferState.
        """
        x = jnp.asarray(x, jnp.float32)
        r = jnp.asarray(r, jnp.float32)
        if x.ndim != 2 or x.shape[1] != dim or r.shape != x.shape[:1]:
            raise ValueError(f"expected x (N, {dim}) and r (N,), got {x.shape} and {r.shape}")
        ok = jnp.isfinite(r) & jnp.all(jnp.isfinite(x), axis=-1)
        if valid is not None:
            ok = ok & jnp.asarray(valid, bool)
        if prefilter is not None and prefilter < x.shape[0]:
            _, idx = jax.lax.top_k(jnp.where(ok, r, -jnp.inf), prefilter)
            x, r, ok = x[idx], r[idx], ok[idx]
        cx = jnp.concatenate([state.x, x], axis=0)
        cr = jnp.concatenate([state.r, r], axis=0)
        cv = jnp.concatenate([state.valid, ok], axis=0)
        cx = jnp.where(cv[:, None], cx, 0.0)
        cr = jnp.where(cv, cr, 0.0)
        # Sort: valid first, then by reward descending (stable, so ties keep the
        # buffer's older entry first).
        order = jnp.lexsort((-cr, ~cv))
        cx, cr, cv = cx[order], cr[order], cv[order]
        z = metric(cx)
        keep = greedy_suppression(z, cv, rho, capacity, method)
        take = jnp.argsort(~keep, stable=True)[:capacity]
        kv = keep[take]
        return BufferState(
            x=jnp.where(kv[:, None], cx[take], 0.0),
            r=jnp.where(kv, cr[take], 0.0),
            valid=kv,
        )

    return Buffer(init=init, add=add, capacity=capacity, dim=dim, metric=metric)
