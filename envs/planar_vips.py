"""``planar_vips``: the sharp planar-robot benchmark of VIPS / GMMVI (METHOD.md §4).

An arm of n unit links (n = 10; 20 as a stretch) with relative joint angles x in R^n,

    tip(x) = sum_i (cos phi_i, sin phi_i),   phi_i = sum_{j <= i} x_j,

a Gaussian prior on the angles and a sharp Gaussian likelihood of the tip,

    log q~(x) = log N(x; 0, diag(1, 0.2^2, ..., 0.2^2))
                + log (1/K) sum_k N(tip(x); g_k, 0.01^2 I),

with the K = 4 goals g = (7, 0), (-7, 0), (0, 7), (0, -7) as an equal mixture (``goals="four"``)
or the one goal (7, 0) (``goals="one"``).  The reward is this exact unnormalised log posterior
(prior and likelihood with their normalising constants), evaluated in float32 with the mixture
by logsumexp.

Box.  The flow and the buffer need a box; the posterior lives on R^n.  B = prod_i
[-6 s_i, 6 s_i] with the prior's standard deviations s = (1, 0.2, ..., 0.2), i.e.
x_1 in [-6, 6] and the other joints in [-1.2, 1.2].  The prior's mass outside is
1 - (1 - 2 Phi(-6))^n = 2.0e-8 for n = 10 (``prior_mass_outside``); the posterior's, measured on
the reference chains (unconstrained, on R^n), is in benchmarks/planar_vips.md.  The box is
wider than [-pi, pi] in x_1 on purpose: the prior alone puts 1.7e-3 of its mass at |x_1| > pi,
and one solution family of each vertical goal has x_1 near +-2.95.

Yardsticks (``evaluate``; the reference is the exact posterior, alpha = 1):
  * ``near_goal_share``: share of samples with the tip within 0.05 of some goal;
  * ``goal_shares`` (K,): share of all samples within 0.05 of goal k;
  * ``nearest_goal_shares`` (K,): share of all samples whose tip is nearer goal k than any other
    goal, at any distance: the goal each sample heads for, so a policy far from every goal shows
    which goals it still spreads over and when it gives one up;
  * ``goals_covered``: number of goals holding >= 1/(2K) of all samples (1/8 for four goals,
    METHOD §6's coverage rule in counts);
  * ``tip_distance_median``: median over samples of the distance to the nearest goal;
  * ``mmd2``: unbiased MMD^2 (``metrics.mmd2_rbf``: RBF kernel, bandwidth the median distance of
    the pooled samples) between min(S, 2,000) policy samples and as many stored reference
    samples (benchmarks/planar_vips_reference_*.npz), NaN when alpha != 1 or when no
    reference is stored for the variant; ``mmd2_ref_ref``, the same estimator between two
    disjoint halves of the reference of the same sizes, is the yardstick's noise scale.
"""

from __future__ import annotations

import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from envs.targets import Target
from flowps_jax import metrics

Array = jax.Array

__all__ = [
    "VIPS_GOALS",
    "VIPS_GOAL_STD",
    "VIPS_PRIOR_STD_FIRST",
    "VIPS_PRIOR_STD_REST",
    "VIPS_BOX_SIGMAS",
    "VIPS_NEAR_RADIUS",
    "vips_goals",
    "vips_prior_std",
    "vips_tip",
    "vips_reward",
    "vips_nearest_goal",
    "prior_mass_outside",
    "reference_path",
    "load_reference",
    "make_planar_vips",
]

VIPS_GOALS = {"four": ((7.0, 0.0), (-7.0, 0.0), (0.0, 7.0), (0.0, -7.0)), "one": ((7.0, 0.0),)}
VIPS_GOAL_STD = 0.01
VIPS_PRIOR_STD_FIRST = 1.0
VIPS_PRIOR_STD_REST = 0.2
VIPS_BOX_SIGMAS = 6.0
VIPS_NEAR_RADIUS = 0.05
MMD_SAMPLES = 2000

_REFERENCE_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks")


def vips_goals(goals: str) -> np.ndarray:
    """The goals (K, 2) float64 of ``goals`` ("four" or "one")."""
    if goals not in VIPS_GOALS:
        raise ValueError(f"goals must be one of {sorted(VIPS_GOALS)}, got {goals!r}")
    return np.asarray(VIPS_GOALS[goals], np.float64)


def vips_prior_std(n_links: int) -> np.ndarray:
    """Prior standard deviations (n,) float64: (1, 0.2, ..., 0.2)."""
    return np.array([VIPS_PRIOR_STD_FIRST] + [VIPS_PRIOR_STD_REST] * (n_links - 1))


def vips_tip(x: Array) -> Array:
    """Tip (N, 2) of the arm of unit links: sum_i (cos phi_i, sin phi_i), phi = cumsum(x); x (N, n)."""
    phi = jnp.cumsum(jnp.asarray(x, jnp.float32), axis=-1)
    return jnp.stack([jnp.sum(jnp.cos(phi), -1), jnp.sum(jnp.sin(phi), -1)], axis=-1)


def vips_reward(x: Array, goals: Array) -> Array:
    """log N(x; 0, diag(s^2)) + log (1/K) sum_k N(tip(x); g_k, 0.01^2 I), (N,) float32.

    x: (N, n); goals: (K, 2).  Both normalising constants are included.
    """
    x = jnp.asarray(x, jnp.float32)
    goals = jnp.asarray(goals, jnp.float32)
    std = vips_prior_std(x.shape[-1])
    log_prior = -0.5 * jnp.sum((x / jnp.asarray(std, jnp.float32)) ** 2, -1) \
        - float(np.sum(np.log(std)) + 0.5 * x.shape[-1] * math.log(2 * math.pi))
    d2 = jnp.sum((vips_tip(x)[:, None, :] - goals[None]) ** 2, -1)  # (N, K)
    log_lik = jax.nn.logsumexp(-0.5 * d2 / VIPS_GOAL_STD**2, axis=-1) \
        - math.log(2 * math.pi * VIPS_GOAL_STD**2) - math.log(goals.shape[0])
    return log_prior + log_lik


def vips_nearest_goal(x: Array, goals: Array) -> tuple[Array, Array]:
    """(index (N,) int32 of the nearest goal, distance (N,) of the tip to it)."""
    d = jnp.linalg.norm(vips_tip(x)[:, None, :] - jnp.asarray(goals, jnp.float32)[None], axis=-1)
    return jnp.argmin(d, -1).astype(jnp.int32), jnp.min(d, -1)


def prior_mass_outside(n_links: int, sigmas: float = VIPS_BOX_SIGMAS) -> float:
    """Prior mass outside the box of +-``sigmas`` prior standard deviations: 1 - (1 - 2 Phi(-k))^n."""
    tail = math.erfc(sigmas / math.sqrt(2.0))  # 2 Phi(-k)
    return -math.expm1(n_links * math.log1p(-tail))


def reference_path(n_links: int, goals: str) -> str:
    """Where the reference samples of a variant are stored (benchmarks/)."""
    return os.path.join(_REFERENCE_DIR, f"planar_vips_reference_{goals}_{n_links}.npz")


def load_reference(n_links: int, goals: str) -> np.ndarray | None:
    """The stored reference samples (R, n) float32 of the exact posterior, or None if absent."""
    path = reference_path(n_links, goals)
    if not os.path.exists(path):
        return None
    with np.load(path) as data:
        x = np.asarray(data["x"], np.float32)
    if x.ndim != 2 or x.shape[1] != n_links:
        raise ValueError(f"reference {path} holds shape {x.shape}, expected (R, {n_links})")
    return x


def make_planar_vips(*, n_links: int = 10, goals: str = "four") -> Target:
    """``planar_vips``: the VIPS / GMMVI planar robot (module docstring); box +-6 prior std.

    evaluate(key, x (S, n), log_prob_fn, alpha) returns near_goal_share, goal_shares (K,),
    nearest_goal_shares (K,), goals_covered, tip_distance_median, mmd2 and mmd2_ref_ref (module docstring).
    """
    if isinstance(n_links, bool) or not isinstance(n_links, (int, np.integer)) or n_links < 2:
        raise ValueError(f"n_links must be an int >= 2, got {n_links!r}")
    n_links = int(n_links)
    goal_arr = vips_goals(goals)
    num_goals = goal_arr.shape[0]
    goals32 = jnp.asarray(goal_arr, jnp.float32)
    half = (VIPS_BOX_SIGMAS * vips_prior_std(n_links)).astype(np.float32)
    reference = load_reference(n_links, goals)

    def reward(x):
        return vips_reward(x, goals32)

    def evaluate(key, x, log_prob_fn, alpha):
        del log_prob_fn
        x = jnp.asarray(x, jnp.float32)
        s = x.shape[0]
        nearest, dist = vips_nearest_goal(x, goals32)
        near = dist < VIPS_NEAR_RADIUS
        heading = nearest[:, None] == jnp.arange(num_goals)[None]  # (S, K)
        counts = jnp.sum(heading & near[:, None], 0).astype(jnp.float32)
        out = {"near_goal_share": jnp.mean(near.astype(jnp.float32)),
               "goal_shares": counts / s,
               "nearest_goal_shares": jnp.mean(heading.astype(jnp.float32), 0),
               "goals_covered": jnp.sum(counts >= s / (2.0 * num_goals)).astype(jnp.float32),
               "tip_distance_median": jnp.median(dist)}
        if reference is None:
            out["mmd2"] = out["mmd2_ref_ref"] = jnp.float32(jnp.nan)
        else:
            n = min(s, MMD_SAMPLES, reference.shape[0] // 2)
            ref = jnp.asarray(reference)
            pick = jax.random.permutation(key, reference.shape[0])
            a, b = ref[pick[:n]], ref[pick[n:2 * n]]
            at_one = jnp.abs(jnp.asarray(alpha, jnp.float32) - 1.0) < 1e-6
            out["mmd2"] = jnp.where(at_one, metrics.mmd2_rbf(x[:n], a), jnp.nan)
            out["mmd2_ref_ref"] = metrics.mmd2_rbf(b, a)
        return {k: jnp.asarray(v, jnp.float32) for k, v in out.items()}

    info = {
        "n_links": n_links,
        "goals": np.asarray(goal_arr, np.float32),
        "goal": np.asarray(goal_arr[0], np.float32),  # for the posture figures, which mark one goal
        "link_length": 1.0,
        "goal_std": VIPS_GOAL_STD,
        "prior_std": vips_prior_std(n_links).astype(np.float32),
        "near_radius": VIPS_NEAR_RADIUS,
        "prior_mass_outside": prior_mass_outside(n_links),
        "reference_samples": None if reference is None else reference.shape[0],
        "tip": vips_tip,
        "temperable": False,
    }
    return Target(name="planar_vips", dim=n_links, low=-half, high=half, reward=reward,
                  evaluate=evaluate, info=info)
