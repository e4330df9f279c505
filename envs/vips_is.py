"""Importance-sampling reference for ``planar_vips`` over several inverse-kinematics charts.

A chart c = (j, k), 2 <= j < k <= n, solves two joints in closed form from the others: with
all other joints fixed, the arm from joint j to joint k and from joint k to the tip are rigid
polylines a and e of lengths |a|, |e|, so reaching the tip t is a two-link problem,

    cos(gamma + x_k - beta) = (D^2 - |a|^2 - |e|^2) / (2 |a| |e|),   D = |t - P_j|,

with beta the direction of a, gamma that of e at x_k = 0 (relative to link j), two elbow
solutions, and x_j the rotation that points the arm at t.  Draw x_{-c} from the prior,
t ~ (1/K) sum_k N(g_k, 0.01^2 I) and the elbow uniformly; the density of the resulting x is

    q_c(x) = prior_{-c}(x_{-c}) * m(tip(x)) * 1/2 * |det d tip / d(x_j, x_k)|,
    |det| = |cross(tip - P_j, tip - P_k)|   (unit links; P_i the base of link i),

and m is the likelihood's goal mixture itself.  With the proposal an equal mixture over C
charts (multiple importance sampling, the balance heuristic) the weight of the exact
posterior pi(x) = prior(x) m(tip(x)) is

    w(x) = 2 C / sum_c |det J_c(x)| / (N(x_j; 0, s_j^2) N(x_k; 0, s_k^2)),

bounded wherever some chart is regular: a single chart's weight, prior / |det J_c|, has an
integrable but infinite-variance spike where its two joints line up with the tip.  Joint 1
(prior standard deviation 1) is never solved, so no chart loses the representatives of x_1
beyond +-pi; for the others |x_j| > pi has prior mass < e^-100.  Self-normalised estimates,
with delta-method standard errors, their effective sample size and the largest weight's
share are reported; points are drawn from the weighted draws by systematic resampling.  With the
prior as the proposal of the other joints the effective sample size is small (~250 of 2^21 draws
for ten links: the posterior bends every joint by ~1.5 prior standard deviations), so this is the
independent cross-check of the chains' goal shares (envs/vips_mcmc.py), not the reference itself.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from envs import planar_vips as V

__all__ = ["default_charts", "link_bases", "ik_pair", "log_weights", "run_importance", "main"]

_CHART_FRACTIONS = ((0.9, 1.0), (0.5, 1.0), (0.1, 0.5), (0.2, 0.9), (0.5, 0.7), (0.1, 1.0),
                    (0.3, 0.6), (0.7, 1.0))


def default_charts(n_links: int) -> tuple[tuple[int, int], ...]:
    """Joint pairs (J, K), 0-based, 1 <= J < K <= n - 1, spread along the arm (8 for n >= 10)."""
    out = []
    for fj, fk in _CHART_FRACTIONS:
        j = min(max(1, round(fj * (n_links - 1))), n_links - 2)
        k = min(max(j + 1, round(fk * (n_links - 1))), n_links - 1)
        if (j, k) not in out:
            out.append((j, k))
    return tuple(out)


def link_bases(x: jax.Array) -> jax.Array:
    """Positions (N, n + 1, 2) of the base of every link and of the tip, unit links."""
    phi = jnp.cumsum(x, -1)
    steps = jnp.stack([jnp.cos(phi), jnp.sin(phi)], -1)
    return jnp.concatenate([jnp.zeros_like(steps[:, :1]), jnp.cumsum(steps, 1)], 1)


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def _angle(v):
    return jnp.arctan2(v[..., 1], v[..., 0])


def ik_pair(x: jax.Array, tip: jax.Array, elbow: jax.Array, j: int, k: int):
    """Joints j, k (0-based, 1 <= j < k) of x (N, n) set so that the tip is ``tip`` (N, 2).

    The other joints are kept; elbow (N,) in {-1, +1} picks the solution.  Returns
    (x (N, n), reachable (N,) bool).
    """
    x0 = x.at[:, j].set(0.0).at[:, k].set(0.0)
    phi = jnp.cumsum(x0, -1)
    pre = phi[:, j - 1]
    psi = phi - pre[:, None]  # orientations relative to link j at x_j = x_k = 0
    steps = jnp.stack([jnp.cos(psi), jnp.sin(psi)], -1)
    a = jnp.sum(steps[:, j:k], 1)
    c = jnp.sum(steps[:, k:], 1)
    base_j = jnp.sum(jnp.stack([jnp.cos(phi[:, :j]), jnp.sin(phi[:, :j])], -1), 1)
    v = tip - base_j
    la, lc = jnp.linalg.norm(a, axis=-1), jnp.linalg.norm(c, axis=-1)
    kappa = (jnp.sum(v**2, -1) - la**2 - lc**2) / (2.0 * la * lc)
    ok = jnp.abs(kappa) <= 1.0
    xk = _wrap(_angle(a) - _angle(c) + elbow * jnp.arccos(jnp.clip(kappa, -1.0, 1.0)))
    cos_k, sin_k = jnp.cos(xk), jnp.sin(xk)
    e = a + jnp.stack([cos_k * c[:, 0] - sin_k * c[:, 1], sin_k * c[:, 0] + cos_k * c[:, 1]], -1)
    xj = _wrap(_angle(v) - pre - _angle(e))
    return x0.at[:, j].set(xj).at[:, k].set(xk), ok


def log_weights(x: jax.Array, charts) -> jax.Array:
    """log w(x) of the chart mixture (module docstring), (N,)."""
    n = x.shape[-1]
    var = jnp.asarray(V.vips_prior_std(n) ** 2, jnp.float32)
    bases = link_bases(x)
    tip = bases[:, -1]
    terms = []
    for j, k in charts:
        det = jnp.abs((tip - bases[:, j])[:, 0] * (tip - bases[:, k])[:, 1]
                      - (tip - bases[:, j])[:, 1] * (tip - bases[:, k])[:, 0])
        log_prior_jk = -0.5 * (x[:, j] ** 2 / var[j] + x[:, k] ** 2 / var[k]) \
            - 0.5 * jnp.log(4.0 * math.pi**2 * var[j] * var[k])
        terms.append(jnp.log(det) - log_prior_jk)
    return math.log(2.0 * len(charts)) - jax.nn.logsumexp(jnp.stack(terms, -1), -1)


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4))
def _chunk(key, n, goals_name, chart, batch):
    """``batch`` draws of chart ``chart``'s proposal: (x (B, n), log w (B,))."""
    goals = jnp.asarray(V.vips_goals(goals_name), jnp.float32)
    k0, k1, k2, k3 = jax.random.split(key, 4)
    x = jax.random.normal(k0, (batch, n)) * jnp.asarray(V.vips_prior_std(n), jnp.float32)
    g = jax.random.randint(k1, (batch,), 0, goals.shape[0])
    t = goals[g] + V.VIPS_GOAL_STD * jax.random.normal(k2, (batch, 2))
    elbow = jnp.where(jax.random.bernoulli(k3, 0.5, (batch,)), 1.0, -1.0)
    x, ok = ik_pair(x, t, elbow, *chart)
    lw = log_weights(x, default_charts(n))
    return x, jnp.where(ok & jnp.isfinite(lw), lw, -jnp.inf)


def run_importance(key, *, n_links: int = 10, goals: str = "four", samples: int = 1 << 21,
                   batch: int = 1 << 17, keep: int = 5000):
    """Self-normalised importance sampling of the posterior (module docstring).

    Returns (``keep`` resampled points (keep, n) float32, summary dict).
    """
    charts = default_charts(n_links)
    per = batch * len(charts)
    if samples % per:
        raise ValueError(f"samples ({samples}) must be a multiple of batch x charts ({per})")
    xs, lws = [], []
    keys = jax.random.split(key, samples // batch + 1)
    for i, kk in enumerate(keys[:-1]):
        x, lw = _chunk(kk, int(n_links), goals, charts[i % len(charts)], int(batch))
        lw = np.asarray(lw, np.float64)
        good = np.isfinite(lw)
        xs.append(np.asarray(x)[good]), lws.append(lw[good])
    x, lw = np.concatenate(xs), np.concatenate(lws)
    w = np.exp(lw - lw.max())
    w /= w.sum()
    goal_arr = V.vips_goals(goals)
    near, dist = V.vips_nearest_goal(jnp.asarray(x), jnp.asarray(goal_arr, jnp.float32))
    near, dist = np.asarray(near), np.asarray(dist, np.float64)

    def mean_se(f):
        m = float(np.sum(w * f))
        return [m, float(np.sqrt(np.sum(w**2 * (f - m) ** 2)))]

    half = V.VIPS_BOX_SIGMAS * V.vips_prior_std(n_links)
    summary = {
        "goal_share": [mean_se((near == k).astype(np.float64)) for k in range(goal_arr.shape[0])],
        "within_0.05": mean_se((dist < V.VIPS_NEAR_RADIUS).astype(np.float64)),
        "outside_box": mean_se(np.any(np.abs(x) > half, -1).astype(np.float64)),
        "abs_x1": mean_se(np.abs(x[:, 0])),
        "mean_bend": mean_se(np.mean(x[:, 1:], -1)),
        "log_density": mean_se(np.asarray(V.vips_reward(jnp.asarray(x), jnp.asarray(goal_arr, jnp.float32)),
                                          np.float64)),
        "ess": float(1.0 / np.sum(w**2)), "max_weight": float(w.max()),
        "draws": samples, "reachable": int(lw.size), "charts": [list(c) for c in charts],
    }
    u = (np.asarray(jax.random.uniform(keys[-1], ())) + np.arange(keep)) / keep  # systematic resampling
    idx = np.minimum(np.searchsorted(np.cumsum(w), u), w.size - 1)
    summary["distinct_resampled"] = int(np.unique(idx).size)
    pick = np.asarray(jax.random.permutation(keys[-1], keep))
    return x[idx][pick].astype(np.float32), summary


def main(argv=None) -> None:
    """Run the importance sampler, print its summary as JSON and store the resampled points."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n_links", type=int, default=10)
    p.add_argument("--goals", default="four", choices=sorted(V.VIPS_GOALS))
    p.add_argument("--samples", type=int, default=1 << 21)
    p.add_argument("--batch", type=int, default=1 << 17)
    p.add_argument("--keep", type=int, default=5000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="write the resampled points here (.npz, key 'x')")
    args = p.parse_args(argv)
    t0 = time.time()
    x, summary = run_importance(jax.random.key(args.seed), n_links=args.n_links, goals=args.goals,
                                samples=args.samples, batch=args.batch, keep=args.keep)
    summary.update(n_links=args.n_links, goals=args.goals, seed=args.seed,
                   wall_s=round(time.time() - t0, 1), device=str(jax.devices()[0]))
    print(json.dumps(summary))
    if args.out:
        np.savez_compressed(args.out, x=x)


if __name__ == "__main__":
    main()
