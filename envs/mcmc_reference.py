"""Long-MCMC reference for the planar arm's tempered target (METHOD §6, thesis §6.3).

The yardstick for ``planar`` with 7 links and the prior is the success rate
P(||tip - (2, 0)|| < 0.3) under the exact tempered target

    pi_alpha(x) prop. q~(x)^(1/alpha) = exp(r(x) / alpha) on the box [-pi, pi]^n,

which has no closed form in 7-D.  It is estimated here two independent ways:

1. Random-walk Metropolis with many independent chains (vectorised over chains):
   * start: sampling-importance-resampling of 2^20 draws of the tempered prior
     N(0, alpha diag(1, 0.04, ...)) restricted to the box (of the uniform on the box without
     the prior) with weights lik^(1/alpha).  Without the prior the solution set is cut by the
     box walls into regions the chains do not cross; started from raw prior draws they fill
     the regions by basin of attraction, not by mass (measured: 0.523 against 0.542 by IS),
     so the start must already carry the regions' masses;
   * warm-up 1: Gaussian proposals with the tempered prior's standard deviations, one step
     scale per chain adapted towards acceptance 0.234 (log s += g (a - 0.234));
   * chains left > 20 nats below the median log-density (stuck against the box wall in a
     local mode of negligible mass) are restarted on random good chains;
   * warm-up 2: each chain's proposal covariance becomes its own empirical covariance from the
     second half of warm-up 1 (so a chain in one branch of the arm's solution set gets that
     branch's shape), scale again adapted, with gain falling as 1/sqrt(t);
   * sampling: proposals frozen (a valid Metropolis kernel per chain); per-chain sums of the
     success indicator and of a few scalars over the two halves of the run.
   The estimate is the mean over chains; its standard error is std(chain means)/sqrt(C)
   (independent chains, so autocorrelation is accounted for).  Convergence: split-R-hat
   (Gelman et al., BDA3 §11.4) of the success indicator, of |x_1|, of x_1 and of the tip
   coordinates.  The target is symmetric under x -> -x (the tip mirrors in the x-axis, the
   goal lies on it, prior and box are symmetric), so both branches have the same success
   rate: a chain that stays in one branch biases nothing, and the R-hat of the branch
   coordinate x_1 (large when chains do not switch branches) is reported only as a
   diagnostic of branch switching, while |x_1| measures convergence within the branches.
2. Self-normalised importance sampling from the tempered prior restricted to the box with
   weights lik^(1/alpha), lik = N(tip; (2, 0), 0.1 I) (exact when the prior is on; with the
   prior off the proposal is the uniform on the box).  Its standard error uses the delta
   method; its effective sample size is reported.

Usage: ``python -m envs.mcmc_reference --alpha 0.5`` (see benchmarks/planar_mcmc.md).
"""

from __future__ import annotations

import argparse
import functools
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs import targets as T

__all__ = ["MCMCResult", "ISResult", "log_tempered", "split_rhat", "run_mcmc", "run_importance", "main"]

TARGET_ACCEPT = 0.234
STUCK_GAP = 20.0  # nats of log pi_alpha below the median that mark a stuck chain


class MCMCResult(NamedTuple):
    rate: float            # success rate under pi_alpha
    stderr: float          # std(chain means) / sqrt(chains)
    rhat: dict             # split-R-hat of success, |x_1|, x_1, tip_x, tip_y
    accept: float          # mean acceptance rate while sampling
    ess: float             # p (1 - p) / stderr^2
    branch_share_pos: float  # share of chain-steps with x_1 > 0 (symmetry check: ~0.5)
    restarted: int         # chains moved off a stuck local mode after warm-up 1
    chains: int
    steps: int


class ISResult(NamedTuple):
    rate: float
    stderr: float
    ess: float
    samples: int


def _prior_std(n_links: int, alpha: float) -> np.ndarray:
    var = np.array([T.PLANAR_PRIOR_VAR_FIRST] + [T.PLANAR_PRIOR_VAR_REST] * (n_links - 1))
    return np.sqrt(alpha * var)


def log_tempered(x: jax.Array, alpha, prior: bool) -> jax.Array:
    """log pi_alpha(x) up to a constant: r(x) / alpha inside the box, -inf outside; x (C, n)."""
    inside = jnp.all(jnp.abs(x) <= jnp.pi, axis=-1)
    return jnp.where(inside, T.planar_reward(x, prior) / alpha, -jnp.inf)


def _success(x: jax.Array) -> jax.Array:
    tip = T.planar_tip(x)
    return jnp.linalg.norm(tip - jnp.asarray(T.PLANAR_GOAL), axis=-1) < T.PLANAR_SUCCESS_RADIUS


def _initial(key, chains, n_links, alpha, prior):
    """Draws (chains, n) of the tempered prior N(0, alpha Sigma) restricted to the box (prior
    on), or of the uniform on the box (prior off), and per-dimension proposal scales (n,).

    These are exactly the tempered target without its likelihood factor, which makes them
    both the over-dispersed MCMC start and the importance-sampling proposal.
    """
    if prior:
        std = _prior_std(n_links, alpha)
        x = jax.random.truncated_normal(key, -np.pi / std, np.pi / std,
                                        (chains, n_links)) * std
    else:
        std = np.full(n_links, 0.5)  # a starting proposal scale; adapted in warm-up
        x = jax.random.uniform(key, (chains, n_links), minval=-np.pi, maxval=np.pi)
    return x.astype(jnp.float32), jnp.asarray(std, jnp.float32)


def _mh_step(key, x, logp, chol, log_scale, alpha, prior):
    k_eps, k_u = jax.random.split(key)
    eps = jax.random.normal(k_eps, x.shape)
    prop = x + jnp.exp(log_scale)[:, None] * jnp.einsum("cij,cj->ci", chol, eps)
    logp_prop = log_tempered(prop, alpha, prior)
    accept = jnp.log(jax.random.uniform(k_u, logp.shape)) < logp_prop - logp
    x = jnp.where(accept[:, None], prop, x)
    logp = jnp.where(accept, logp_prop, logp)
    return x, logp, accept.astype(jnp.float32)


def _adapt(key, x, logp, chol, log_scale, alpha, prior, steps, gain0, decay):
    """Metropolis with per-chain scale adaptation; returns the state and moments of the 2nd half."""
    half = steps // 2

    def body(carry, inp):
        x, logp, log_scale, s1, s2 = carry
        t, k = inp
        x, logp, acc = _mh_step(k, x, logp, chol, log_scale, alpha, prior)
        gain = gain0 / jnp.power(1.0 + t, decay)
        log_scale = log_scale + gain * (acc - TARGET_ACCEPT)
        keep = (t >= half).astype(jnp.float32)
        s1 = s1 + keep * x
        s2 = s2 + keep * jnp.einsum("ci,cj->cij", x, x)
        return (x, logp, log_scale, s1, s2), acc

    c, d = x.shape
    init = (x, logp, log_scale, jnp.zeros((c, d)), jnp.zeros((c, d, d)))
    ts = jnp.arange(steps, dtype=jnp.float32)
    (x, logp, log_scale, s1, s2), acc = jax.lax.scan(
        body, init, (ts, jax.random.split(key, steps)))
    n = steps - half
    mean = s1 / n
    cov = s2 / n - jnp.einsum("ci,cj->cij", mean, mean)
    return x, logp, log_scale, cov, jnp.mean(acc)


def _restart_stuck(key, x, logp, cov, gap: float = STUCK_GAP):
    """Warm-up only: move chains whose log-density lies > gap below the median onto good ones.

    A few chains started against the box wall (x_1 near +-pi, arm curled back) stay in a
    local mode ~35 nats below the bulk, a region of negligible mass they never leave.  Each
    is restarted at the state (and proposal covariance) of a random chain above the
    threshold; warm-up 2 then decorrelates it.  Returns (x, logp, cov, number moved).
    """
    stuck = logp < jnp.median(logp) - gap
    good = jnp.nonzero(~stuck, size=x.shape[0], fill_value=0)[0]
    n_good = jnp.maximum(jnp.sum(~stuck), 1)
    donor = good[jax.random.randint(key, (x.shape[0],), 0, n_good)]
    pick = lambda a, b: jnp.where(stuck.reshape((-1,) + (1,) * (a.ndim - 1)), b[donor], a)
    return pick(x, x), pick(logp, logp), pick(cov, cov), jnp.sum(stuck)


def split_rhat(s1: np.ndarray, s2: np.ndarray, n: int) -> float:
    """Split-R-hat from per-(chain, half) sums s1 and sums of squares s2 (C, 2), n per half."""
    means = (s1 / n).ravel()
    var = np.maximum((s2 / n).ravel() - means**2, 0.0) * n / (n - 1)
    w = var.mean()
    b_over_n = means.var(ddof=1)
    if w <= 0:
        return float("nan")
    return float(np.sqrt(((n - 1) / n * w + b_over_n) / w))


def _sir_start(key, chains, n_links, alpha, prior, proposals):
    """Sampling-importance-resampling start: ``chains`` draws, with replacement, from
    ``proposals`` draws of ``_initial`` weighted by lik^(1/alpha) (approximately pi_alpha)."""
    k_prop, k_pick = jax.random.split(key)
    x, std = _initial(k_prop, proposals, n_links, alpha, prior)
    d2 = jnp.sum((T.planar_tip(x) - jnp.asarray(T.PLANAR_GOAL)) ** 2, -1)
    cdf = jnp.cumsum(jax.nn.softmax(-0.5 * d2 / T.PLANAR_GOAL_VAR / alpha))
    u = jax.random.uniform(k_pick, (chains,)) * cdf[-1]
    pick = jnp.clip(jnp.searchsorted(cdf, u), 0, proposals - 1)  # inverse CDF, O(proposals)
    return x[pick], std


_NUM_STATS = 7  # success, |x_1|, x_1, tip_x, tip_y, 1[x_1 > 0], accepted


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4, 5, 6, 7))
def _chain_sums(key, alpha, n_links, prior, chains, warmup, steps, init_proposals):
    """The whole run as one program: start, two warm-ups, sampling.

    Returns sums (2, C, 2, 7) of the statistics and of their squares per chain and half
    of the sampling run, and the number of restarted chains.
    """
    k0, k1, k2, k3, k4 = jax.random.split(key, 5)
    if init_proposals > 0:
        x, std = _sir_start(k0, chains, n_links, alpha, prior, init_proposals)
    else:
        x, std = _initial(k0, chains, n_links, alpha, prior)
    logp = log_tempered(x, alpha, prior)
    chol = jnp.broadcast_to(jnp.diag(std), (chains, n_links, n_links))
    scale0 = jnp.full((chains,), math.log(2.38 / math.sqrt(n_links)), jnp.float32)

    x, logp, _, cov, _ = _adapt(k1, x, logp, chol, scale0, alpha, prior, warmup, 0.05, 0.0)
    x, logp, cov, stuck = _restart_stuck(k4, x, logp, cov)
    chol = jnp.linalg.cholesky(cov + 1e-6 * jnp.eye(n_links))
    chol = jnp.where(jnp.all(jnp.isfinite(chol), axis=(1, 2), keepdims=True), chol,
                     jnp.diag(std)[None])
    x, logp, log_scale, _, _ = _adapt(k2, x, logp, chol, scale0, alpha, prior, warmup,
                                      0.5, 0.5)
    half = steps // 2

    def body(carry, inp):
        x, logp, sums = carry
        t, k = inp
        x, logp, acc = _mh_step(k, x, logp, chol, log_scale, alpha, prior)
        tip = T.planar_tip(x)
        vals = jnp.stack([_success(x).astype(jnp.float32), jnp.abs(x[:, 0]), x[:, 0],
                          tip[:, 0], tip[:, 1], (x[:, 0] > 0).astype(jnp.float32), acc],
                         axis=-1)  # (C, 7)
        h = (t >= half).astype(jnp.int32)
        sums = sums.at[:, :, h].add(jnp.stack([vals, vals**2], axis=0))
        return (x, logp, sums), None

    sums = jnp.zeros((2, chains, 2, _NUM_STATS))
    (_, _, sums), _ = jax.lax.scan(body, (x, logp, sums),
                                   (jnp.arange(steps), jax.random.split(k3, steps)))
    return sums, stuck


def run_mcmc(key, *, alpha: float = 0.5, n_links: int = 7, prior: bool = True,
             chains: int = 1024, warmup: int = 4000, steps: int = 20000,
             init_proposals: int = 1 << 20) -> MCMCResult:
    """Success rate of pi_alpha by random-walk Metropolis (module docstring, method 1).

    ``init_proposals`` > 0 starts the chains by sampling-importance-resampling from that
    many proposals (so that the chains occupy the separated regions of the solution set in
    proportion to their mass); 0 starts them at raw draws of the proposal (over-dispersed).
    """
    if alpha <= 0:
        raise ValueError(f"alpha must be > 0, got {alpha}")
    if chains < 4 or warmup < 4 or steps < 4 or steps % 2:
        raise ValueError(f"need chains, warmup >= 4 and an even steps >= 4, got "
                         f"{chains}, {warmup}, {steps}")
    sums, stuck = _chain_sums(key, float(alpha), int(n_links), bool(prior), int(chains),
                              int(warmup), int(steps), int(init_proposals))
    sums = np.asarray(sums, np.float64)  # (moment, chain, half, stat)
    s1, s2 = sums[0], sums[1]
    chain_rate = s1[:, :, 0].sum(1) / steps
    rate = float(chain_rate.mean())
    stderr = float(chain_rate.std(ddof=1) / math.sqrt(chains))
    names = ("success", "abs_x1", "x1", "tip_x", "tip_y")
    rhat = {nm: split_rhat(s1[:, :, i], s2[:, :, i], steps // 2) for i, nm in enumerate(names)}
    ess = rate * (1 - rate) / stderr**2 if stderr > 0 else float("nan")
    return MCMCResult(rate=rate, stderr=stderr, rhat=rhat,
                      accept=float(s1[:, :, 6].sum() / (chains * steps)), ess=float(ess),
                      branch_share_pos=float(s1[:, :, 5].sum() / (chains * steps)),
                      restarted=int(stuck), chains=chains, steps=steps)


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4))
def _is_chunk(key, alpha, n_links, prior, batch):
    """log-weights log lik^(1/alpha) and success flags of ``batch`` proposals."""
    x, _ = _initial(key, batch, n_links, alpha, prior)
    d2 = jnp.sum((T.planar_tip(x) - jnp.asarray(T.PLANAR_GOAL)) ** 2, -1)
    return -0.5 * d2 / T.PLANAR_GOAL_VAR / alpha, _success(x)


def run_importance(key, *, alpha: float = 0.5, n_links: int = 7, prior: bool = True,
                   samples: int = 1 << 22, batch: int = 1 << 18) -> ISResult:
    """Success rate of pi_alpha by self-normalised importance sampling (method 2)."""
    if samples % batch:
        raise ValueError(f"samples ({samples}) must be a multiple of batch ({batch})")

    logw, hit = [], []
    for k in jax.random.split(key, samples // batch):
        lw, h = _is_chunk(k, float(alpha), int(n_links), bool(prior), int(batch))
        logw.append(np.asarray(lw, np.float64))
        hit.append(np.asarray(h))
    logw, hit = np.concatenate(logw), np.concatenate(hit).astype(np.float64)
    w = np.exp(logw - logw.max())
    rate = float((w * hit).sum() / w.sum())
    stderr = float(np.sqrt(np.sum(w**2 * (hit - rate) ** 2)) / w.sum())
    ess = float(w.sum() ** 2 / np.sum(w**2))
    return ISResult(rate=rate, stderr=stderr, ess=ess, samples=samples)


def main(argv=None) -> None:
    """Print the MCMC and importance-sampling success rates of the tempered planar target."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--alpha", type=float, nargs="+", default=[0.5])
    p.add_argument("--n_links", type=int, default=7)
    p.add_argument("--no_prior", action="store_true")
    p.add_argument("--chains", type=int, default=1024)
    p.add_argument("--warmup", type=int, default=4000)
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--init_proposals", type=int, default=1 << 20)
    p.add_argument("--is_samples", type=int, default=1 << 22)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    prior = not args.no_prior
    for alpha in args.alpha:
        t0 = time.time()
        res = run_mcmc(jax.random.key(args.seed), alpha=alpha, n_links=args.n_links,
                       prior=prior, chains=args.chains, warmup=args.warmup, steps=args.steps,
                       init_proposals=args.init_proposals)
        t1 = time.time()
        imp = run_importance(jax.random.key(args.seed + 1), alpha=alpha, n_links=args.n_links,
                             prior=prior, samples=args.is_samples)
        t2 = time.time()
        rhat = ", ".join(f"{k} {v:.4f}" for k, v in res.rhat.items())
        print(f"planar n_links={args.n_links} prior={prior} alpha={alpha}")
        print(f"  MCMC  success rate {res.rate:.4g} +- {res.stderr:.2g} (s.e.)  "
              f"[{res.chains} chains x {res.steps} steps after 2 x {args.warmup} warm-up; "
              f"accept {res.accept:.3f}; ESS {res.ess:.0f}; x1>0 share "
              f"{res.branch_share_pos:.3f}; restarted {res.restarted}; split-R-hat {rhat}; "
              f"{t1 - t0:.1f} s]")
        print(f"  IS    success rate {imp.rate:.4g} +- {imp.stderr:.2g} (s.e.)  "
              f"[{imp.samples} proposals; ESS {imp.ess:.0f}; {t2 - t1:.1f} s]")


if __name__ == "__main__":
    main()
