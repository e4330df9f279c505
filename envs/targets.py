"""Analytic targets of METHOD.md section 4: ``gmm``, ``sparse_gmm``, ``gmm40``, ``planar``.

Every target is an unnormalised density q~(x) = exp(r(x)) on a box B; training sees it only
through the batched reward ``r`` (thesis §4.1).  The mixtures also carry their exact
normalised log-density and an exact sampler, for evaluation only.

Tempering.  With the entropy weight alpha the I-projection aims at q~^(1/alpha) (METHOD §3
note), so the yardsticks compare against the *tempered* target.  For a mixture
q = sum_k w_k N(mu_k, S_k) whose modes are far apart (in Mahalanobis units),

    q(x)^(1/alpha) ~= sum_k w_k^(1/alpha) N(x; mu_k, S_k)^(1/alpha)
                    = sum_k w_k^(1/alpha) c_k(alpha) N(x; mu_k, alpha S_k),
    c_k(alpha) = (2 pi)^(D (1 - 1/alpha) / 2) |S_k|^((1 - 1/alpha) / 2) alpha^(D/2),

because the cross terms of the power vanish where one component dominates.  With equal
weights and equal determinants (all three mixtures here) the tempered target is the mixture
with the same equal weights and covariances alpha S_k ("components" reference).  It is exact
at alpha = 1; for ``gmm`` and ``sparse_gmm`` its total-variation distance to the
grid-normalised q^(1/alpha) is ~1e-12 at alpha = 0.5 and 0.3 (float64, grid steps 0.02 and
0.005; tests/test_targets.py asserts < 1e-3).  ``gmm40`` has pairs of modes only 1.2 apart
(unit covariances), where the approximation is off by TV 0.022 at alpha = 0.7 and 0.050 at
alpha = 0.5, so its tempered reference is the exact q^(1/alpha) normalised on a
``reference_grid``^2 grid of the box ("grid" reference, default 1024^2: cells of h = 0.098
against a tempered standard deviation s = 0.71 at alpha = 0.5).  Its log-density is exact up
to the midpoint quadrature of log Z (spectrally small for Gaussians at h/s = 0.14); its
samples pick a cell by mass and a uniform point inside it, which flattens the density within
a cell (TV ~ 0.1 h/s per dimension) but moves smooth expectations only at O(h^2): the
forward KL and the MMD (bandwidth ~ 40 >> h) computed from them are accurate.

``planar`` (thesis §6.3): x are the n relative joint angles of a planar arm of total length
3, r(x) = log N(tip(x); (2, 0), 0.1 I) [+ log N(x; 0, diag(1, 0.04, ..., 0.04))].  Its
exact tempered success rate is computed for n = 2 on a grid of the box with traced alpha
(``planar_exact_success_rate``); for n = 7 (with and without the prior) the long-MCMC
reference of ``envs/mcmc_reference.py`` (benchmarks/planar_mcmc.md) is tabulated for
alpha in {0.5, 1}.  With the prior the target's mode is the straight arm (tip (3, 0), a miss):
the tempered target itself succeeds only ~5e-6 (alpha 0.5) / 6e-4 (alpha 1) of the time.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from flowps_jax import metrics

Array = jax.Array

__all__ = [
    "Target",
    "gmm_components",
    "gmm40_means",
    "make_gmm",
    "make_sparse_gmm",
    "make_gmm40",
    "make_planar",
    "mixture_log_prob",
    "mixture_sample",
    "planar_tip",
    "planar_reward",
    "planar_exact_success_rate",
    "planar_exact_success_rate_np",
    "planar_exact_entropy_np",
    "grid_cells",
    "PLANAR_GOAL",
    "PLANAR_GOAL_VAR",
    "PLANAR_SUCCESS_RADIUS",
    "PLANAR_TOTAL_LENGTH",
    "PLANAR7_REFERENCE",
]


@dataclasses.dataclass(frozen=True, eq=False)
class Target:
    """A black-box target (docs/ARCHITECTURE.md, Target section).

    Attributes:
      name: registry name.
      dim: D.
      low, high: (D,) float32 box B.
      reward: x (N, D) -> (N,) float32, r(x) = log q~(x); pure, batched, jittable.
      evaluate: (key, x (S, D), log_prob_fn, alpha) -> dict of float32 scalars, the
        yardsticks of METHOD §6 against the tempered target q~^(1/alpha); jittable with
        alpha traced (mixtures also return the (K,) ``assignment_counts`` that
        ``coverage`` and ``coverage_of_hits`` come from).  ``log_prob_fn`` maps (M, D) ->
        (M,), the policy's log-density.
      log_prob: exact normalised log-density (mixtures only; evaluation only).
      sample: (key, n) -> (n, D) exact sampler (mixtures only; evaluation only).
      info: extra facts (means, covariances, success radius, tempered reference
        functions ``tempered_log_prob(x, alpha)``, ``tempered_sample(key, n, alpha)``,
        "temperable").
    """

    name: str
    dim: int
    low: np.ndarray
    high: np.ndarray
    reward: Callable
    evaluate: Callable
    log_prob: Callable | None = None
    sample: Callable | None = None
    info: dict = dataclasses.field(default_factory=dict)


# --------------------------------------------------------------------------- mixtures


def _rotation(phi: float) -> np.ndarray:
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s], [s, c]])


def gmm_components(sparse: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Means (6, 2) and covariances (6, 2, 2), float64, of the thesis's GMM (§6.1, §6.2).

    mu_k = 5 (cos(pi k/3), sin(pi k/3)),
    S_k = R(pi k/3 + pi/4) diag(0.5, 0.05) R(pi k/3 + pi/4)^T   (/ 25 when ``sparse``).
    """
    k = np.arange(6)
    means = 5.0 * np.stack([np.cos(np.pi * k / 3), np.sin(np.pi * k / 3)], axis=-1)
    covs = []
    for kk in k:
        rot = _rotation(np.pi * kk / 3 + np.pi / 4)
        covs.append(rot @ np.diag([0.5, 0.05]) @ rot.T)
    covs = np.stack(covs)
    if sparse:
        covs = covs / 25.0
    return means, covs


def gmm40_means() -> np.ndarray:
    """The 40 means of ``gmm40``: numpy.random.default_rng(0).uniform(-40, 40, (40, 2))."""
    return np.random.default_rng(0).uniform(-40.0, 40.0, size=(40, 2))


class _Mixture:
    """float32 constants of an equal-weight Gaussian mixture (precomputed in float64)."""

    def __init__(self, means: np.ndarray, covs: np.ndarray):
        means = np.asarray(means, np.float64)
        covs = np.asarray(covs, np.float64)
        if means.ndim != 2 or covs.shape != means.shape + means.shape[-1:]:
            raise ValueError(
                f"means (K, D) and covs (K, D, D) expected, got {means.shape}, {covs.shape}")
        self.num = means.shape[0]
        self.dim = means.shape[1]
        self.means64 = means
        self.covs64 = covs
        self.means = jnp.asarray(means, jnp.float32)
        self.covs = jnp.asarray(covs, jnp.float32)
        self.precisions = jnp.asarray(np.linalg.inv(covs), jnp.float32)
        self.chols = jnp.asarray(np.linalg.cholesky(covs), jnp.float32)
        self.log_dets = jnp.asarray(np.linalg.slogdet(covs)[1], jnp.float32)


def mixture_log_prob(x: Array, means: Array, precisions: Array, log_dets: Array,
                     alpha: Array | float = 1.0) -> Array:
    """log of the equal-weight mixture (1/K) sum_k N(x; mu_k, alpha S_k).

    Args:
      x: (N, D); means (K, D); precisions (K, D, D) = S_k^-1; log_dets (K,) = log|S_k|.
      alpha: covariance scale (the tempering of the module docstring); traced.
    Returns:
      (N,) float32.
    """
    x = jnp.asarray(x, jnp.float32)
    alpha = jnp.asarray(alpha, jnp.float32)
    dim = means.shape[-1]
    d2 = metrics.mahalanobis_sq(x, means, precisions) / alpha  # (N, K)
    log_comp = -0.5 * (d2 + log_dets + dim * jnp.log(2.0 * jnp.pi * alpha))
    return jax.nn.logsumexp(log_comp, axis=-1) - jnp.log(float(means.shape[0]))


def mixture_sample(key: Array, n: int, means: Array, chols: Array,
                   alpha: Array | float = 1.0) -> Array:
    """n exact samples (n, D) of (1/K) sum_k N(mu_k, alpha S_k); chols (K, D, D) with L L^T = S_k.

    One uniform draw u (n, D + 1) feeds both the component, floor(K u_0), and the normals,
    Phi^-1(u_1..D) (what jax.random.normal does internally): one random-bits kernel to
    compile instead of three.  u is kept in [1e-7, 1 - 1e-7], which cuts the normals at
    5.2 standard deviations (mass 2e-7).
    """
    num, dim = means.shape
    u = jax.random.uniform(key, (n, dim + 1), jnp.float32, minval=1e-7, maxval=1.0 - 1e-7)
    comp = jnp.minimum((u[:, 0] * num).astype(jnp.int32), num - 1)
    eps = jax.scipy.special.ndtri(u[:, 1:])
    scale = jnp.sqrt(jnp.asarray(alpha, jnp.float32))
    return means[comp] + scale * jnp.einsum("nij,nj->ni", chols[comp], eps)


def grid_cells(low: np.ndarray, high: np.ndarray, n_grid: int) -> tuple[Array, Array]:
    """Centres (n_grid^2, 2) of a regular n_grid x n_grid grid of a 2-D box, and cell sizes (2,).

    Built from iota inside the graph (not as a numpy constant), so XLA does not spend
    seconds constant-folding a million-point grid.
    """
    low = jnp.asarray(np.asarray(low, np.float32))
    high = jnp.asarray(np.asarray(high, np.float32))
    h = (high - low) / n_grid
    idx = jnp.arange(n_grid, dtype=jnp.float32) + 0.5
    a, b = jnp.meshgrid(low[0] + h[0] * idx, low[1] + h[1] * idx, indexing="ij")
    return jnp.stack([a.ravel(), b.ravel()], axis=-1), h


def _grid_tempered(reward: Callable, low: np.ndarray, high: np.ndarray, n_grid: int):
    """Exact q~^(1/alpha) on a 2-D box, normalised on an n_grid^2 midpoint grid.

    log q_T(x) = r(x)/alpha - log Z(alpha),  Z(alpha) = sum_cells exp(r(c)/alpha) |cell|.
    Samples: a cell drawn with probability prop. exp(r(c)/alpha) (inverse CDF, O(G) memory),
    then a uniform point inside it.  The grid is rebuilt in the graph on every call, so
    nothing large is baked into the program.
    """
    if n_grid < 2:
        raise ValueError(f"reference grid size must be >= 2, got {n_grid}")

    def logits(alpha):
        centres, h = grid_cells(low, high, n_grid)
        return centres, h, reward(centres) / alpha

    def log_norm(alpha):
        _, h, lg = logits(jnp.asarray(alpha, jnp.float32))
        return jax.nn.logsumexp(lg) + jnp.sum(jnp.log(h))

    def log_prob(x, alpha):
        alpha = jnp.asarray(alpha, jnp.float32)
        return reward(x) / alpha - log_norm(alpha)

    def sample(key, n, alpha):
        centres, h, lg = logits(jnp.asarray(alpha, jnp.float32))
        u = jax.random.uniform(key, (n, 3), jnp.float32)
        cdf = jnp.cumsum(jax.nn.softmax(lg))
        idx = jnp.clip(jnp.searchsorted(cdf, u[:, 0] * cdf[-1]), 0, centres.shape[0] - 1)
        return centres[idx] + (u[:, 1:] - 0.5) * h

    return log_prob, sample


_TEMPERED_REFERENCES = ("components", "grid")


def _make_mixture_target(name: str, mix: _Mixture, low: np.ndarray, high: np.ndarray, *,
                         reference_samples: int, tempered_reference: str,
                         reference_grid: int) -> Target:
    if tempered_reference not in _TEMPERED_REFERENCES:
        raise ValueError(f"tempered_reference must be one of {_TEMPERED_REFERENCES}, "
                         f"got {tempered_reference!r}")
    if int(reference_samples) < 2:
        raise ValueError(f"reference_samples must be >= 2, got {reference_samples}")
    reference_samples = int(reference_samples)
    low = np.asarray(low, np.float32)
    high = np.asarray(high, np.float32)

    def log_prob(x):
        return mixture_log_prob(x, mix.means, mix.precisions, mix.log_dets)

    def sample(key, n):
        return mixture_sample(key, n, mix.means, mix.chols)

    if tempered_reference == "components":
        def tempered_log_prob(x, alpha):
            return mixture_log_prob(x, mix.means, mix.precisions, mix.log_dets, alpha)

        def tempered_sample(key, n, alpha):
            return mixture_sample(key, n, mix.means, mix.chols, alpha)
    else:
        tempered_log_prob, tempered_sample = _grid_tempered(log_prob, low, high,
                                                            int(reference_grid))

    def evaluate(key, x, log_prob_fn, alpha):
        """Coverage, precision, EMC, MMD^2 and forward KL against q~^(1/alpha) (METHOD §6).

        Assignment uses the tempered covariances alpha S_k.  MMD^2 (unbiased, RBF, median
        bandwidth) compares min(S, reference_samples) policy samples with as many exact
        tempered samples; forward KL = E_{q_T}[log q_T - log p] over reference_samples
        exact tempered samples.
        """
        alpha = jnp.asarray(alpha, jnp.float32)
        x = jnp.asarray(x, jnp.float32)
        out = metrics.mixture_yardsticks(x, mix.means, mix.precisions / alpha)
        ref = tempered_sample(key, reference_samples, alpha)
        n = min(x.shape[0], reference_samples)
        out["mmd2"] = metrics.mmd2_rbf(x[:n], ref[:n])
        out["forward_kl"] = metrics.forward_kl(tempered_log_prob(ref, alpha), log_prob_fn(ref))
        return {k: jnp.asarray(v, jnp.float32) for k, v in out.items()}

    info = {
        "means": np.asarray(mix.means64, np.float32),
        "covs": np.asarray(mix.covs64, np.float32),
        "num_components": mix.num,
        "radius_sq": metrics.CHI2_2D_99,
        "tempered_reference": tempered_reference,
        "tempered_log_prob": tempered_log_prob,
        "tempered_sample": tempered_sample,
        "temperable": True,
    }
    return Target(name=name, dim=mix.dim, low=low, high=high, reward=log_prob,
                  evaluate=evaluate, log_prob=log_prob, sample=sample, info=info)


def make_gmm(*, reference_samples: int = 2000, tempered_reference: str = "components",
             reference_grid: int = 1024) -> Target:
    """``gmm``: the thesis's six-component GMM (§6.1) on [-10, 10]^2 (METHOD §4)."""
    means, covs = gmm_components(sparse=False)
    box = np.full(2, 10.0)
    return _make_mixture_target("gmm", _Mixture(means, covs), -box, box,
                                reference_samples=reference_samples,
                                tempered_reference=tempered_reference,
                                reference_grid=reference_grid)


def make_sparse_gmm(*, reference_samples: int = 2000, tempered_reference: str = "components",
                    reference_grid: int = 1024) -> Target:
    """``sparse_gmm``: the GMM with covariances / 25 (§6.2) on [-10, 10]^2."""
    means, covs = gmm_components(sparse=True)
    box = np.full(2, 10.0)
    return _make_mixture_target("sparse_gmm", _Mixture(means, covs), -box, box,
                                reference_samples=reference_samples,
                                tempered_reference=tempered_reference,
                                reference_grid=reference_grid)


def make_gmm40(*, reference_samples: int = 2000, tempered_reference: str = "grid",
               reference_grid: int = 1024) -> Target:
    """``gmm40``: 40 unit-covariance modes, means U(-40, 40)^2 (rng 0), box [-50, 50]^2.

    The default tempered reference is the grid one: some modes are 1.2 apart, where the
    separated-modes approximation is off (module docstring).
    """
    means = gmm40_means()
    covs = np.broadcast_to(np.eye(2), (40, 2, 2)).copy()
    box = np.full(2, 50.0)
    return _make_mixture_target("gmm40", _Mixture(means, covs), -box, box,
                                reference_samples=reference_samples,
                                tempered_reference=tempered_reference,
                                reference_grid=reference_grid)


# --------------------------------------------------------------------------- planar arm

PLANAR_TOTAL_LENGTH = 3.0
PLANAR_GOAL = (2.0, 0.0)
PLANAR_GOAL_VAR = 0.1
PLANAR_SUCCESS_RADIUS = 0.3
PLANAR_PRIOR_VAR_FIRST = 1.0
PLANAR_PRIOR_VAR_REST = 0.04

# Success rate of the exact tempered 7-link target, from the long MCMC runs of
# envs/mcmc_reference.py (benchmarks/planar_mcmc.md): {(prior, alpha): (rate, standard error)}.
# Command: python -m envs.mcmc_reference --alpha 0.5 1.0 [--no_prior] (1024 chains x 20,000
# steps after 2 x 4,000 warm-up; split-R-hat of the success indicator <= 1.008).
PLANAR7_REFERENCE: dict[tuple[bool, float], tuple[float, float]] = {
    (True, 0.5): (3.857e-6, 1.0e-6),
    (True, 1.0): (6.537e-4, 1.4e-5),
    (False, 0.5): (0.5407, 0.0018),
    (False, 1.0): (0.2927, 0.0015),
}


def planar_tip(x: Array, total_length: float = PLANAR_TOTAL_LENGTH) -> Array:
    """Tip (N, 2) of the planar arm: sum_i l (cos sum_{j<=i} x_j, sin sum_{j<=i} x_j), l = L/n.

    x: (N, n) relative joint angles.
    """
    x = jnp.asarray(x, jnp.float32)
    link = total_length / x.shape[-1]
    phi = jnp.cumsum(x, axis=-1)
    return link * jnp.stack([jnp.sum(jnp.cos(phi), -1), jnp.sum(jnp.sin(phi), -1)], axis=-1)


def _prior_vars(n: int) -> np.ndarray:
    return np.array([PLANAR_PRIOR_VAR_FIRST] + [PLANAR_PRIOR_VAR_REST] * (n - 1))


def planar_reward(x: Array, prior: bool = False) -> Array:
    """r(x) = log N(tip(x); (2, 0), 0.1 I) [+ log N(x; 0, diag(1, 0.04, ..., 0.04))], (N,)."""
    x = jnp.asarray(x, jnp.float32)
    tip = planar_tip(x)
    d2 = jnp.sum((tip - jnp.asarray(PLANAR_GOAL, jnp.float32)) ** 2, axis=-1)
    r = -0.5 * d2 / PLANAR_GOAL_VAR - jnp.log(2.0 * jnp.pi * PLANAR_GOAL_VAR)
    if prior:
        var = _prior_vars(x.shape[-1])
        r = r - 0.5 * jnp.sum(x**2 / jnp.asarray(var, jnp.float32), -1) \
            - 0.5 * float(np.sum(np.log(2.0 * np.pi * var)))
    return r


def _tip_distance(x: Array) -> Array:
    return jnp.linalg.norm(planar_tip(x) - jnp.asarray(PLANAR_GOAL, jnp.float32), axis=-1)


def planar_exact_success_rate(alpha: Array | float, n_grid: int = 1024,
                              prior: bool = False) -> Array:
    """P(||tip - (2, 0)|| < 0.3) under the exact tempered 2-link target q~^(1/alpha).

    Midpoint rule on an n_grid^2 grid of [-pi, pi]^2, in float32 jnp with alpha traced
    (so it sits inside ``evaluate`` and under vmap over alpha):
        rate = sum_c softmax(r(c)/alpha) 1[||tip(c) - goal|| < 0.3].
    Against the float64 reference ``planar_exact_success_rate_np`` with n_grid = 16384 the
    1024 grid is within 5e-4 (benchmarks/planar_mcmc.md).
    """
    alpha = jnp.asarray(alpha, jnp.float32)
    centres, _ = grid_cells(np.full(2, -np.pi), np.full(2, np.pi), n_grid)
    w = jax.nn.softmax(planar_reward(centres, prior) / alpha)
    return jnp.sum(jnp.where(_tip_distance(centres) < PLANAR_SUCCESS_RADIUS, w, 0.0))


def _per_alpha(alpha, fn):
    """fn(a) for a scalar alpha (a float) or for each of a sequence (an array)."""
    values = np.asarray([fn(a) for a in np.atleast_1d(np.asarray(alpha, np.float64))])
    return float(values[0]) if np.ndim(alpha) == 0 else values


def _planar2_grid_np(n_grid: int, prior: bool, chunk: int):
    """float64 rewards r(c), success flags and cell side h of the 2-link arm's n_grid^2 midpoint grid."""
    h = 2 * np.pi / n_grid
    axis = -np.pi + h * (np.arange(n_grid) + 0.5)
    l = PLANAR_TOTAL_LENGTH / 2
    r_all, hits = [], []
    for start in range(0, n_grid, chunk):
        a, b = np.meshgrid(axis[start:start + chunk], axis, indexing="ij")
        tx = l * (np.cos(a) + np.cos(a + b)) - PLANAR_GOAL[0]
        ty = l * (np.sin(a) + np.sin(a + b)) - PLANAR_GOAL[1]
        d2 = tx**2 + ty**2
        r = -0.5 * d2 / PLANAR_GOAL_VAR
        if prior:
            r = r - 0.5 * a**2 / PLANAR_PRIOR_VAR_FIRST - 0.5 * b**2 / PLANAR_PRIOR_VAR_REST
        r_all.append(r.ravel())
        hits.append((d2 < PLANAR_SUCCESS_RADIUS**2).ravel())
    return np.concatenate(r_all), np.concatenate(hits), h


def planar_exact_success_rate_np(alpha, n_grid: int = 4096, prior: bool = False,
                                 chunk: int = 512):
    """float64 numpy version of ``planar_exact_success_rate`` (row chunks; any n_grid).

    ``alpha`` may be a scalar (returns a float) or a sequence (returns an array), sharing
    one pass over the grid.
    """
    r_all, hits, _ = _planar2_grid_np(n_grid, prior, chunk)

    def rate(a):
        w = np.exp((r_all - r_all.max()) / a)
        return w[hits].sum() / w.sum()

    return _per_alpha(alpha, rate)


def planar_exact_entropy_np(alpha, n_grid: int = 4096, prior: bool = False,
                            chunk: int = 512):
    """Differential entropy (nats) of the exact tempered 2-link target q~^(1/alpha) on its box.

    Midpoint rule in float64: with the cell masses pi_c = softmax(r(c)/alpha) and cells of
    side h, the density is pi_c / h^2 on cell c, so H = -sum_c pi_c log pi_c + 2 log h.
    The yardstick beside the policy's entropy estimate: a policy can hit the target's
    success rate while being far sharper or wider than the target.  ``alpha`` as in
    ``planar_exact_success_rate_np``.
    """
    r_all, _, h = _planar2_grid_np(n_grid, prior, chunk)

    def entropy(a):
        logw = (r_all - r_all.max()) / a
        logpi = logw - np.log(np.exp(logw).sum())
        return -np.sum(np.exp(logpi) * logpi) + 2.0 * np.log(h)

    return _per_alpha(alpha, entropy)


def _planar_reference_rate(alpha: Array, n_links: int, prior: bool, n_grid: int) -> Array:
    if n_links == 2:
        return planar_exact_success_rate(alpha, n_grid, prior)
    rate = jnp.float32(jnp.nan)
    if n_links != 7:
        return rate
    for (with_prior, a), (value, _) in PLANAR7_REFERENCE.items():
        if with_prior == prior:
            rate = jnp.where(jnp.abs(alpha - a) < 1e-6, jnp.float32(value), rate)
    return rate


def make_planar(*, n_links: int = 2, prior: bool = False, reference_grid: int = 1024) -> Target:
    """``planar``: n-link planar arm reaching (2, 0) (thesis §6.3, METHOD §4); box [-pi, pi]^n.

    evaluate returns success_rate (share of samples with ||tip - (2,0)|| < 0.3),
    target_success_rate (the exact tempered target's: grid for n = 2, the MCMC table
    ``PLANAR7_REFERENCE`` for n = 7, NaN where none is known) and, for n = 2,
    branch_share_pos (share of successes with x_2 > 0; NaN without successes).
    With the prior (meant for n = 7) the target's mode is the straight arm, tip (3, 0):
    the prior outweighs the wide goal likelihood and successes are rare (see
    benchmarks/planar_mcmc.md).
    """
    if not isinstance(n_links, (int, np.integer)) or n_links < 1:
        raise ValueError(f"n_links must be a positive int, got {n_links!r}")
    n_links = int(n_links)
    prior = bool(prior)
    box = np.full(n_links, np.pi, np.float32)

    def reward(x):
        return planar_reward(x, prior)

    def evaluate(key, x, log_prob_fn, alpha):
        del key, log_prob_fn
        alpha = jnp.asarray(alpha, jnp.float32)
        success = _tip_distance(x) < PLANAR_SUCCESS_RADIUS
        out = {"success_rate": metrics.success_rate(success),
               "target_success_rate": _planar_reference_rate(alpha, n_links, prior,
                                                             reference_grid)}
        if n_links == 2:
            out["branch_share_pos"] = metrics.branch_share(success, x[:, 1] > 0)
        return {k: jnp.asarray(v, jnp.float32) for k, v in out.items()}

    info = {
        "n_links": n_links,
        "prior": prior,
        "goal": np.asarray(PLANAR_GOAL, np.float32),
        "goal_var": PLANAR_GOAL_VAR,
        "success_radius": PLANAR_SUCCESS_RADIUS,
        "link_length": PLANAR_TOTAL_LENGTH / n_links,
        "tip": planar_tip,
        "temperable": True,
    }
    return Target(name="planar", dim=n_links, low=-box, high=box, reward=reward,
                  evaluate=evaluate, info=info)
