"""Groups of buffer entries for the per-group importance weights (project option).

METHOD.md §3's weights w_j ∝ q̃(b_j) / p(b_j) are, on a sharp reward, one-hot on the buffer's
best entry: rewards 10^3-10^4 nats apart leave every other entry a weight of e^-1000. The
M-projection then pulls the whole policy onto that entry's mode, and the other high-reward
regions the buffer holds are dropped (docs/METHOD.md, "Per-group weights";
benchmarks/planar_vips.md). ``kmeans_groups`` partitions the buffer into K groups in the
buffer's own metric (the box mapped onto [-1, 1]^D), and ``losses.importance_weights`` with
``groups`` normalises the weights within each group and gives every non-empty group the same
total, 1 / K_nonempty: the pull goes to the best entry of each group.

The partition is Lloyd's k-means from a farthest-point start (Gonzalez's k-centre traversal):

    c_1 = z_{j*}, j* the first valid entry (the buffer keeps its best first);
    c_k = argmax_{valid j} min_{l < k} ‖z_j − c_l‖,               k = 2..K;
    then ``steps`` times: a_j = argmin_k ‖z_j − c_k‖,  c_k = mean{z_j : a_j = k}
    (a group left empty keeps its centre).

Deterministic (no key), O(steps · M · K · D), jittable and vmappable; K and the number of
steps are static.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

__all__ = ["kmeans_groups"]


def _sq_dist(z: jnp.ndarray, centres: jnp.ndarray) -> jnp.ndarray:
    """(M, D), (K, D) -> (M, K) squared Euclidean distances."""
    return jnp.sum((z[:, None, :] - centres[None, :, :]) ** 2, axis=-1)


def kmeans_groups(z: ArrayLike, valid: ArrayLike, num_groups: int, steps: int = 10) -> jnp.ndarray:
    """The group a_j in {0..K−1} of each entry: k-means from a farthest-point start.

    Args:
      z: (M, D) entries in the metric's coordinates (the buffer's normalised box).
      valid: (M,) bool; invalid entries neither seed nor move a centre (they get the
        group of their nearest centre, which callers mask out).
      num_groups: K >= 1 (static).
      steps: Lloyd iterations after the farthest-point start (static, >= 0).

    Returns:
      (M,) int32 groups; with fewer distinct valid entries than K some groups are empty.
      The first valid entry is always in group 0 (all zeros when none is valid).
    """
    if isinstance(num_groups, bool) or not isinstance(num_groups, int) or num_groups < 1:
        raise ValueError(f"num_groups must be an int >= 1, got {num_groups!r}")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"steps must be an int >= 0, got {steps!r}")
    z = jnp.asarray(z, jnp.float32)
    valid = jnp.asarray(valid, bool)
    if z.ndim != 2 or valid.shape != z.shape[:1]:
        raise ValueError(f"expected z (M, D) and valid (M,), got {z.shape} and {valid.shape}")
    first = jnp.argmax(valid)
    centres = jnp.zeros((num_groups, z.shape[1]), jnp.float32).at[0].set(z[first])
    nearest = jnp.where(valid, jnp.sum((z - z[first]) ** 2, axis=-1), -1.0)

    def seed(k, carry):
        centres, nearest = carry
        j = jnp.argmax(nearest)  # the valid entry farthest from every centre so far
        centres = centres.at[k].set(z[j])
        nearest = jnp.where(valid, jnp.minimum(nearest, jnp.sum((z - z[j]) ** 2, axis=-1)), -1.0)
        return centres, nearest

    centres, _ = jax.lax.fori_loop(1, num_groups, seed, (centres, nearest))
    weights = valid.astype(jnp.float32)

    def lloyd(_, centres):
        groups = jnp.argmin(_sq_dist(z, centres), axis=-1)
        member = (groups[:, None] == jnp.arange(num_groups)) * weights[:, None]  # (M, K)
        count = jnp.sum(member, axis=0)
        mean = (member.T @ z) / jnp.maximum(count, 1.0)[:, None]
        return jnp.where((count > 0)[:, None], mean, centres)

    centres = jax.lax.fori_loop(0, steps, lloyd, centres)
    groups = jnp.argmin(_sq_dist(z, centres), axis=-1).astype(jnp.int32)
    # the best entry anchors group 0 (for the reader of the groups; the weights do not care)
    return jnp.where(groups == groups[first], 0, jnp.where(groups == 0, groups[first], groups))
