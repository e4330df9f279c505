"""Yardsticks of METHOD.md section 6, as pure jittable functions of samples.

Mixture targets with K equal components (means mu_k, tempered covariances S_k):
  * assignment: sample x goes to the component with the smallest squared Mahalanobis
    distance d_k^2 = (x - mu_k)^T S_k^-1 (x - mu_k), provided d_k^2 < 9.21 (the 99% quantile
    of chi^2 with 2 degrees of freedom, -2 ln 0.01); otherwise it is a miss;
  * precision = share of assigned samples among all s samples;
  * coverage = share of components that receive at least half their fair share of *all*
    s samples, count_k >= s / (2K) (misses count in s: a uniform policy covers nothing);
  * coverage_of_hits, the rule of earlier results: the same share relative to the
    assigned samples, count_k >= n_assigned / (2K) (0 when nothing is assigned).  It
    ignores the misses, so a policy that spreads over the whole box scores 1.0 on it;
    kept to compare with numbers reported under it;
  * EMC = H(count / n_assigned) / log K, the entropy of the assignment histogram (0 when
    nothing is assigned);
  * MMD^2 with the RBF kernel k(x, y) = exp(-||x - y||^2 / (2 h^2)), h the median pairwise
    distance of the pooled samples (median heuristic), unbiased U-statistic estimator
    (can be slightly negative; expectation 0 for equal distributions);
  * forward KL(q_T || p) = E_{q_T}[log q_T - log p], from exact samples of q_T.
Planar: success share and branch shares among successes.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

Array = jax.Array

CHI2_2D_99 = -2.0 * math.log(0.01)  # 9.2103..., 99% quantile of chi^2_2

__all__ = [
    "CHI2_2D_99",
    "mahalanobis_sq",
    "assign_components",
    "assignment_counts",
    "precision",
    "coverage",
    "coverage_of_hits",
    "emc",
    "mixture_yardsticks",
    "median_bandwidth",
    "mmd2_rbf",
    "forward_kl",
    "success_rate",
    "branch_share",
]


def mahalanobis_sq(x: Array, means: Array, precisions: Array) -> Array:
    """Squared Mahalanobis distances (N, K): (x_n - mu_k)^T P_k (x_n - mu_k).

    x: (N, D), means: (K, D), precisions: (K, D, D).  For D <= 8 the quadratic form is
    summed term by term over (N, K) arrays, so no (N, K, D) difference tensor is built
    (a 1024^2 grid against 40 components stays at one (N, K) buffer).
    """
    x = jnp.asarray(x, jnp.float32)
    dim = x.shape[-1]
    if dim > 8:
        diff = x[:, None, :] - means[None, :, :]
        return jnp.einsum("nki,kij,nkj->nk", diff, precisions, diff)
    diffs = [x[:, None, i] - means[None, :, i] for i in range(dim)]
    d2 = 0.0
    for i in range(dim):
        d2 = d2 + precisions[None, :, i, i] * diffs[i] ** 2
        for j in range(i + 1, dim):
            d2 = d2 + (precisions[None, :, i, j] + precisions[None, :, j, i]) * diffs[i] * diffs[j]
    return d2


def assign_components(x: Array, means: Array, precisions: Array,
                      radius_sq: float | Array = CHI2_2D_99) -> Array:
    """Component index (N,) int32 of each sample, -1 for a miss (d^2 >= radius_sq for all k)."""
    d2 = mahalanobis_sq(x, means, precisions)
    best = jnp.argmin(d2, axis=-1).astype(jnp.int32)
    hit = jnp.min(d2, axis=-1) < radius_sq
    return jnp.where(hit, best, -1)


def assignment_counts(assign: Array, num_components: int) -> Array:
    """Histogram (K,) float32 of assigned samples; misses (-1) are not counted."""
    one_hot = assign[:, None] == jnp.arange(num_components)[None, :]
    return jnp.sum(one_hot, axis=0).astype(jnp.float32)


def precision(assign: Array) -> Array:
    """Share of samples assigned to some component."""
    return jnp.mean((assign >= 0).astype(jnp.float32))


def coverage(counts: Array, num_samples: int | Array) -> Array:
    """Share of the K components with count_k >= s / (2K), s = ``num_samples`` (METHOD §6).

    counts: (K,) assignment histogram of s samples (misses not in it, but in s).
    0 when s = 0.
    """
    num = counts.shape[0]
    s = jnp.asarray(num_samples, jnp.float32)
    covered = jnp.mean((counts >= s / (2.0 * num)).astype(jnp.float32))
    return jnp.where(s > 0, covered, 0.0)


def coverage_of_hits(counts: Array) -> Array:
    """Share of the K components with count_k >= sum(counts) / (2K); 0 if no sample is assigned.

    The rule of earlier results (relative to the assigned samples only); ``coverage`` is
    METHOD's.
    """
    return coverage(counts, jnp.sum(counts))


def emc(counts: Array) -> Array:
    """Entropy of the assignment histogram over log K (in [0, 1]); 0 if nothing is assigned."""
    num = counts.shape[0]
    if num < 2:
        raise ValueError(f"EMC needs at least 2 components, got {num}")
    total = jnp.sum(counts)
    p = counts / jnp.maximum(total, 1.0)
    ent = -jnp.sum(jnp.where(p > 0, p * jnp.log(jnp.where(p > 0, p, 1.0)), 0.0))
    return jnp.where(total > 0, ent / math.log(num), 0.0)


def mixture_yardsticks(x: Array, means: Array, precisions: Array,
                       radius_sq: float | Array = CHI2_2D_99) -> dict[str, Array]:
    """precision, coverage, coverage_of_hits and EMC of samples x (N, D) against a K-component mixture.

    ``precisions`` are those of the (tempered) components, (alpha S_k)^-1.  Also returns
    ``assignment_counts`` (K,), the histogram every other entry is a function of (with
    N), so that a yardstick can be recomputed exactly from a stored record.
    """
    assign = assign_components(x, means, precisions, radius_sq)
    counts = assignment_counts(assign, means.shape[0])
    return {"precision": precision(assign), "coverage": coverage(counts, x.shape[0]),
            "coverage_of_hits": coverage_of_hits(counts), "emc": emc(counts),
            "assignment_counts": counts}


def _sq_dists(a: Array, b: Array) -> Array:
    d2 = jnp.sum(a**2, -1)[:, None] + jnp.sum(b**2, -1)[None, :] - 2.0 * a @ b.T
    return jnp.maximum(d2, 0.0)


def median_bandwidth(x: Array, y: Array, max_points: int = 1000) -> Array:
    """Median heuristic: the median distance between pooled samples.

    The pooled set is split into two disjoint halves a = (x[:q], y[:q]) and
    b = (x[q:2q], y[q:2q]), q = max_points // 4 (fewer if a set is smaller), and the median
    is taken over all |a| x |b| cross distances: distinct pairs only (no zero diagonal),
    x-x, y-y and x-y pairs in equal numbers, and an O(max_points^2 / 4) sort.
    """
    q = max(min(max_points // 4, x.shape[0] // 2, y.shape[0] // 2), 1)
    a = jnp.concatenate([x[:q], y[:q]], axis=0)
    b = jnp.concatenate([x[q:2 * q], y[q:2 * q]], axis=0)
    return jnp.sqrt(jnp.median(_sq_dists(a, b)))


def mmd2_rbf(x: Array, y: Array, bandwidth: Array | float | None = None) -> Array:
    """Unbiased MMD^2 between samples x (n, D) and y (m, D), RBF kernel, median bandwidth.

    MMD^2_u = 1/(n(n-1)) sum_{i!=j} k(x_i, x_j) + 1/(m(m-1)) sum_{i!=j} k(y_i, y_j)
              - 2/(nm) sum_{i,j} k(x_i, y_j),   k(a, b) = exp(-||a - b||^2 / (2 h^2)).
    O((n + m)^2) memory: keep n, m <= ~2000.
    """
    x = jnp.asarray(x, jnp.float32)
    y = jnp.asarray(y, jnp.float32)
    n, m = x.shape[0], y.shape[0]
    if n < 2 or m < 2:
        raise ValueError(f"MMD needs >= 2 samples per set, got {n} and {m}")
    h = median_bandwidth(x, y) if bandwidth is None else jnp.asarray(bandwidth, jnp.float32)
    gamma = 1.0 / (2.0 * jnp.maximum(h, 1e-12) ** 2)
    kxx = jnp.exp(-gamma * _sq_dists(x, x))
    kyy = jnp.exp(-gamma * _sq_dists(y, y))
    kxy = jnp.exp(-gamma * _sq_dists(x, y))
    sxx = (jnp.sum(kxx) - jnp.sum(jnp.diagonal(kxx))) / (n * (n - 1))
    syy = (jnp.sum(kyy) - jnp.sum(jnp.diagonal(kyy))) / (m * (m - 1))
    return sxx + syy - 2.0 * jnp.mean(kxy)


def forward_kl(target_log_prob: Array, model_log_prob: Array) -> Array:
    """Monte-Carlo KL(q || p) = mean(log q(y_i) - log p(y_i)) over exact samples y_i ~ q."""
    return jnp.mean(jnp.asarray(target_log_prob, jnp.float32)
                    - jnp.asarray(model_log_prob, jnp.float32))


def success_rate(success: Array) -> Array:
    """Share of True entries of a boolean (N,) array."""
    return jnp.mean(success.astype(jnp.float32))


def branch_share(success: Array, branch: Array) -> Array:
    """Share of the successes that lie on the branch (both boolean (N,)); NaN without successes."""
    n_succ = jnp.sum(success.astype(jnp.float32))
    n_branch = jnp.sum((success & branch).astype(jnp.float32))
    return jnp.where(n_succ > 0, n_branch / jnp.maximum(n_succ, 1.0), jnp.nan)
