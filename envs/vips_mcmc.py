"""Reference sampler for ``planar_vips``, the exact posterior of the VIPS planar robot.

The posterior pi(x) ∝ exp(r(x)) on R^n (envs/planar_vips.py) is hard for generic MCMC in two
ways: the tip is pinned to 0.01 while the joints move on the scale 0.2, so a random walk in x
needs steps ~1e-3 to stay on the solution manifold; and the goal families (4 goals x 2 bending
directions) are separated by barriers of ~1e5 nats, which parallel tempering would need a
ladder down to temperature ~1e5 to cross.  Both are removed exactly by moves that use the
arm's geometry (every move is a Metropolis-Hastings step that leaves pi invariant):

1. **Inverse-kinematics chart.**  The last two links (unit length) are solved in closed form
   from the others: with p the position of joint n-1, psi = x_1 + ... + x_{n-2} and v = t - p,
   |v| <= 2,

       x_n = b * acos((|v|^2 - 2) / 2),   x_{n-1} = atan2(v) - x_n / 2 - psi   (wrapped to (-pi, pi]),

   b = +-1 the elbow.  The map (x_{1:n-2}, t, b) -> x is a bijection onto R^n up to the
   representatives |x_{n-1}|, |x_n| > pi (prior mass < e^-100), with |det dx / d(x_{1:n-2}, t)|
   = 1 / |sin x_n|, so the chart density is pi(x) / |sin x_n|.  Random-walk moves in the chart
   (x_{1:n-2} with t fixed: moves along the solution manifold, any step size; t with x_{1:n-2}
   fixed: steps of the goal's 0.01) and the elbow flip (b -> -b, an involution) are
   Metropolis-Hastings steps on the chart density; an unreachable proposal (|v| > 2) is
   rejected.
2. **Symmetries.**  Rotating the base joint, x_1 -> x_1 + k pi/2 (k in {+-1, +-2, +-3},
   uniform, so the proposal is symmetric), rotates the tip by k pi/2 and maps the four goals
   onto each other, so only the prior of x_1 changes; the mirror x -> -x maps the tip to its
   reflection in the x-axis (the goal set is symmetric) and leaves the prior unchanged.
   Together they connect all eight families in one step; both are accepted by the full ratio
   pi(x') / pi(x) (so with one goal the rotations are simply rejected).

Procedure: C independent chains start from prior draws of x_{1:n-2} that can reach a goal (the
goal drawn uniformly among the reachable ones), t at that goal, a random elbow; warm-up 1
adapts one step scale per chain and per move (towards acceptance 0.3) with proposals shaped by
the prior; warm-up 2 takes each chain's own empirical covariance of x_{1:n-2} from the second
half of warm-up 1 (symmetry moves off while adapting, so a chain's covariance is that of one
family; the covariance of x_{2:n-2} is shared by the families and x_1 only shifts); sampling
with every move on and proposals frozen.  Statistics (per chain and half): per-goal
indicators, x_1, |x_1|, the nearest-goal tip distance, the mean bend of joints 2..n, the
log-density and the share of steps outside the target's box; convergence by split-R-hat
(``envs.mcmc_reference.split_rhat``), per-goal shares by halves and by four groups of chains.
The reference samples are chain states recorded every ``record_every`` sweeps of the last
records (spaced so that a chain's successive records are far apart in the slow statistics).
The one-goal posterior is the four-goal posterior's component at (7, 0) (the goals' likelihoods do
not overlap: e^-1e5), so its reference is the four-goal chains' states nearest (7, 0): with one goal
the rotations are always rejected, and the chains would not move between the solution islands of
different |x_1| that the rotations connect (measured: split-R-hat of |x_1| 4.2 with one goal).

Usage: ``python -m envs.vips_mcmc --goals four --n_links 10 --out benchmarks/...npz``
(benchmarks/planar_vips.md).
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
from envs.mcmc_reference import split_rhat

__all__ = ["ik_last_two", "chart_log_density", "run_chains", "summarise", "main"]

TARGET_ACCEPT = 0.3
_MOVES = ("joints", "tip", "elbow", "rotate", "mirror")


def _joint_base(x_head: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Position p (C, 2) of joint n-1 and orientation psi (C,) of link n-2, from x_{1:n-2}."""
    phi = jnp.cumsum(x_head, axis=-1)
    p = jnp.stack([jnp.sum(jnp.cos(phi), -1), jnp.sum(jnp.sin(phi), -1)], -1)
    return p, phi[:, -1]


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def ik_last_two(x_head: jax.Array, tip: jax.Array, elbow: jax.Array):
    """The last two joints that put the tip at ``tip``: (x (C, n), reachable (C,) bool).

    x_head (C, n-2), tip (C, 2), elbow (C,) in {-1, +1} (the sign of x_n).
    """
    p, psi = _joint_base(x_head)
    v = tip - p
    l2 = jnp.sum(v**2, -1)
    ok = l2 <= 4.0
    xn = elbow * jnp.arccos(jnp.clip(0.5 * l2 - 1.0, -1.0, 1.0))
    xm = _wrap(jnp.arctan2(v[:, 1], v[:, 0]) - 0.5 * xn - psi)
    return jnp.concatenate([x_head, xm[:, None], xn[:, None]], -1), ok


def chart_log_density(x: jax.Array, goals: jax.Array) -> jax.Array:
    """log pi(x) - log|sin x_n|, the density of the chart coordinates (module docstring)."""
    return V.vips_reward(x, goals) - jnp.log(jnp.abs(jnp.sin(x[:, -1])))


def _accept(key, logp_new, logp_old, ok):
    u = jax.random.uniform(key, logp_old.shape)
    return ok & jnp.isfinite(logp_new) & (jnp.log(u) < logp_new - logp_old)


def _sweep(key, carry, goals, chol, log_scales, symmetric: jax.Array):
    """One pass of the five moves; returns the new carry and the acceptance (C, 5).

    carry: x (C, n), t (C, 2) the chart's tip, b (C,) the elbow, the chart log-density (C,).
    """
    x, t, b, lq = carry
    c, n = x.shape
    keys = jax.random.split(key, 9)
    acc = []

    # 1. joints 1..n-2, tip fixed (moves along the solution manifold)
    eps = jnp.einsum("cij,cj->ci", chol, jax.random.normal(keys[0], (c, n - 2)))
    xp, ok = ik_last_two(x[:, :-2] + jnp.exp(log_scales[:, 0:1]) * eps, t, b)
    lqp = chart_log_density(xp, goals)
    a = _accept(keys[1], lqp, lq, ok)
    x, lq = jnp.where(a[:, None], xp, x), jnp.where(a, lqp, lq)
    acc.append(a)

    # 2. tip, joints 1..n-2 fixed
    tp = t + V.VIPS_GOAL_STD * jnp.exp(log_scales[:, 1:2]) * jax.random.normal(keys[2], (c, 2))
    xp, ok = ik_last_two(x[:, :-2], tp, b)
    lqp = chart_log_density(xp, goals)
    a = _accept(keys[3], lqp, lq, ok)
    x, t, lq = jnp.where(a[:, None], xp, x), jnp.where(a[:, None], tp, t), jnp.where(a, lqp, lq)
    acc.append(a)

    # 3. elbow flip (an involution of the chart)
    xp, ok = ik_last_two(x[:, :-2], t, -b)
    lqp = chart_log_density(xp, goals)
    a = _accept(keys[4], lqp, lq, ok)
    x, b, lq = jnp.where(a[:, None], xp, x), jnp.where(a, -b, b), jnp.where(a, lqp, lq)
    acc.append(a)

    # 4. rotation of the base joint by k pi / 2, k uniform in {-3, -2, -1, 1, 2, 3}
    k = jax.random.randint(keys[5], (c,), 1, 4) * jnp.where(jax.random.bernoulli(keys[6], 0.5, (c,)), 1, -1)
    xp = x.at[:, 0].add(k * (jnp.pi / 2))
    lqp = chart_log_density(xp, goals)
    a = _accept(keys[7], lqp, lq, symmetric)
    x, lq = jnp.where(a[:, None], xp, x), jnp.where(a, lqp, lq)
    acc.append(a)

    # 5. mirror x -> -x
    xp = -x
    lqp = chart_log_density(xp, goals)
    a = _accept(keys[8], lqp, lq, symmetric)
    x, b, lq = jnp.where(a[:, None], xp, x), jnp.where(a, -b, b), jnp.where(a, lqp, lq)
    acc.append(a)

    t = V.vips_tip(x)  # the chart's t, recomputed (rotation and mirror move it)
    return (x, t, b, lq), jnp.stack(acc, -1).astype(jnp.float32)


def _start(key, chains, n, goals, proposals):
    """Prior draws of x_{1:n-2} that reach a goal; t at a uniformly drawn reachable goal."""
    k0, k1, k2, k3 = jax.random.split(key, 4)
    std = jnp.asarray(V.vips_prior_std(n)[:-2], jnp.float32)
    head = jax.random.normal(k0, (proposals, n - 2)) * std
    p, _ = _joint_base(head)
    reach = jnp.sum((p[:, None] - goals[None]) ** 2, -1) <= 3.9  # (P, K), a margin inside 4
    pick_goal = jnp.argmax(jnp.where(reach, jax.random.uniform(k1, reach.shape), -1.0), -1)
    usable = jnp.any(reach, -1)
    idx = jnp.nonzero(usable, size=chains, fill_value=0)[0]
    t = goals[pick_goal[idx]]
    b = jnp.where(jax.random.bernoulli(k2, 0.5, (chains,)), 1.0, -1.0)
    x, ok = ik_last_two(head[idx], t, b)
    return x, t, b, jnp.sum(usable)


def _adapt_phase(key, carry, goals, chol, steps, gain0, decay, symmetric):
    """``steps`` sweeps with per-chain log-scales adapted towards TARGET_ACCEPT for moves 1, 2.

    Returns the carry, the log-scales and the mean and covariance of x_{1:n-2} over the second half.
    """
    x = carry[0]
    c, n = x.shape
    half = steps // 2
    log_scales = jnp.full((c, 2), math.log(2.38 / math.sqrt(n - 2)), jnp.float32)
    log_scales = log_scales.at[:, 1].set(0.0)

    def body(state, inp):
        carry, ls, s1, s2 = state
        i, k = inp
        carry, acc = _sweep(k, carry, goals, chol, ls, symmetric)
        gain = gain0 / jnp.power(1.0 + i, decay)
        ls = ls + gain * (acc[:, :2] - TARGET_ACCEPT)
        keep = (i >= half).astype(jnp.float32)
        h = carry[0][:, :-2]
        return (carry, ls, s1 + keep * h, s2 + keep * jnp.einsum("ci,cj->cij", h, h)), None

    init = (carry, log_scales, jnp.zeros((c, n - 2)), jnp.zeros((c, n - 2, n - 2)))
    (carry, log_scales, s1, s2), _ = jax.lax.scan(
        body, init, (jnp.arange(steps, dtype=jnp.float32), jax.random.split(key, steps)))
    m = steps - half
    mean = s1 / m
    return carry, log_scales, s2 / m - jnp.einsum("ci,cj->cij", mean, mean)


_STATS = ("x1", "abs_x1", "tip_distance", "mean_bend", "log_density", "outside_box")


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4, 5, 6, 7))
def _run(key, n, goals_name, chains, warmup, steps, proposals, record_every):
    goals = jnp.asarray(V.vips_goals(goals_name), jnp.float32)
    num_goals = goals.shape[0]
    half_box = jnp.asarray(V.VIPS_BOX_SIGMAS * V.vips_prior_std(n), jnp.float32)
    k0, k1, k2, k3 = jax.random.split(key, 4)
    x, t, b, usable = _start(k0, chains, n, goals, proposals)
    carry = (x, t, b, chart_log_density(x, goals))
    prior_chol = jnp.broadcast_to(jnp.diag(jnp.asarray(V.vips_prior_std(n)[:-2], jnp.float32)),
                                  (chains, n - 2, n - 2))
    off, on = jnp.zeros((chains,), bool), jnp.ones((chains,), bool)
    carry, _, cov = _adapt_phase(k1, carry, goals, prior_chol, warmup, 0.05, 0.0, off)
    chol = jnp.linalg.cholesky(cov + 1e-8 * jnp.eye(n - 2))
    chol = jnp.where(jnp.all(jnp.isfinite(chol), axis=(1, 2), keepdims=True), chol, prior_chol)
    carry, log_scales, _ = _adapt_phase(k2, carry, goals, chol, warmup, 0.5, 0.5, on)
    half = steps // 2

    def body(state, inp):
        carry, sums, acc_sum = state
        i, k = inp
        carry, acc = _sweep(k, carry, goals, chol, log_scales, on)
        x = carry[0]
        nearest, dist = V.vips_nearest_goal(x, goals)
        onehot = (nearest[:, None] == jnp.arange(num_goals)[None]).astype(jnp.float32)
        vals = jnp.concatenate([onehot, jnp.stack([
            x[:, 0], jnp.abs(x[:, 0]), dist, jnp.mean(x[:, 1:], -1), carry[3] + jnp.log(jnp.abs(jnp.sin(x[:, -1]))),
            jnp.any(jnp.abs(x) > half_box, -1).astype(jnp.float32)], -1)], -1)
        h = (i >= half).astype(jnp.int32)
        sums = sums.at[:, :, h].add(jnp.stack([vals, vals**2], 0))
        return (carry, sums, acc_sum + acc), dist

    def segment(state, inp):
        state, dist = jax.lax.scan(body, state, inp)
        return state, (state[0][0], dist[-1])

    nstat = num_goals + len(_STATS)
    init = (carry, jnp.zeros((2, chains, 2, nstat)), jnp.zeros((chains, 5)))
    shape = (steps // record_every, record_every)
    (carry, sums, acc_sum), (records, dist) = jax.lax.scan(
        segment, init, (jnp.arange(steps).reshape(shape), jax.random.split(k3, steps).reshape(shape)))
    dist_q = jnp.quantile(dist.ravel(), jnp.array([0.5, 0.9, 0.99, 0.999]))
    return records, sums, acc_sum / steps, usable, dist_q


def run_chains(key, *, n_links: int = 10, goals: str = "four", chains: int = 5000,
               warmup: int = 2000, steps: int = 10000, proposals: int = 1 << 18,
               record_every: int | None = None):
    """Runs the sampler (module docstring); returns (states (R, C, n) float32, summary dict).

    The states are every chain's state after each ``record_every`` sampling sweeps (R = steps /
    record_every; default: the final states only, R = 1).
    """
    record_every = steps if record_every is None else int(record_every)
    V.vips_goals(goals)
    if n_links < 3:
        raise ValueError(f"n_links must be >= 3 for the two-link chart, got {n_links}")
    if chains < 8 or warmup < 4 or steps < 4 or steps % 2:
        raise ValueError(f"need chains >= 8, warmup >= 4 and an even steps >= 4, got "
                         f"{chains}, {warmup}, {steps}")
    if record_every < 1 or steps % record_every:
        raise ValueError(f"record_every ({record_every}) must divide steps ({steps})")
    x, sums, acc, usable, dist_q = _run(key, int(n_links), goals, int(chains), int(warmup),
                                        int(steps), int(proposals), record_every)
    if int(usable) < chains:
        raise ValueError(f"only {int(usable)} of {proposals} start proposals reach a goal; "
                         f"raise proposals above {chains}")
    return np.asarray(x, np.float32), summarise(np.asarray(sums, np.float64), np.asarray(acc),
                                                np.asarray(dist_q), goals, steps)


def summarise(sums: np.ndarray, acc: np.ndarray, dist_q: np.ndarray, goals: str, steps: int) -> dict:
    """Shares, split-R-hats and acceptance from the per-(chain, half) sums (2, C, 2, S)."""
    s1, s2 = sums[0], sums[1]
    num_goals = len(V.VIPS_GOALS[goals])
    names = [f"goal{k}" for k in range(num_goals)] + list(_STATS)
    n = steps // 2
    chains = s1.shape[0]
    rhat = {nm: split_rhat(s1[:, :, i], s2[:, :, i], n) for i, nm in enumerate(names)}
    share = s1[:, :, :num_goals].sum((0, 1)) / (chains * steps)
    chain_share = s1[:, :, :num_goals].sum(1) / steps  # (C, K)
    halves = s1[:, :, :num_goals].sum(0) / (chains * n)  # (2, K)
    groups = np.stack([g[:, :, :num_goals].sum((0, 1)) / (g.shape[0] * steps)
                       for g in np.array_split(s1, 4, axis=0)])
    means = {nm: float(s1[:, :, i].sum() / (chains * steps)) for i, nm in enumerate(names)
             if i >= num_goals}
    return {
        "goal_share": share.tolist(),
        "goal_share_stderr": (chain_share.std(0, ddof=1) / math.sqrt(chains)).tolist(),
        "goal_share_halves": halves.tolist(),
        "goal_share_groups": groups.tolist(),
        "rhat": rhat,
        "means": means,
        "accept": dict(zip(_MOVES, acc.mean(0).tolist())),
        "tip_distance_quantiles": dict(zip(("q50", "q90", "q99", "q999"), dist_q.tolist())),
        "chains": chains,
        "steps": steps,
    }


def main(argv=None) -> None:
    """Run the sampler, print its summary as JSON and store the final states."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n_links", type=int, default=10)
    p.add_argument("--goals", default="four", choices=sorted(V.VIPS_GOALS))
    p.add_argument("--chains", type=int, default=5000)
    p.add_argument("--warmup", type=int, default=2000)
    p.add_argument("--steps", type=int, default=10000)
    p.add_argument("--record_every", type=int, default=None,
                   help="keep every chain's state after each this many sweeps (default: the final ones)")
    p.add_argument("--last", type=int, default=1, help="store the states of the last this many records")
    p.add_argument("--keep", type=int, default=None, help="store this many of them, drawn without replacement")
    p.add_argument("--only_goal", type=int, default=None,
                   help="store only states nearest this goal (the posterior of that goal alone)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="write the stored states here (.npz, key 'x')")
    args = p.parse_args(argv)
    t0 = time.time()
    records, summary = run_chains(jax.random.key(args.seed), n_links=args.n_links, goals=args.goals,
                                  chains=args.chains, warmup=args.warmup, steps=args.steps,
                                  record_every=args.record_every)
    x = records[-args.last:].reshape(-1, args.n_links)
    if args.only_goal is not None:
        goal_arr = jnp.asarray(V.vips_goals(args.goals), jnp.float32)
        x = x[np.asarray(V.vips_nearest_goal(jnp.asarray(x), goal_arr)[0]) == args.only_goal]
    if args.keep is not None and args.keep < len(x):
        x = x[np.random.default_rng(args.seed).permutation(len(x))[:args.keep]]
    summary["stored"] = int(len(x))
    summary.update(n_links=args.n_links, goals=args.goals, seed=args.seed, warmup=args.warmup,
                   wall_s=round(time.time() - t0, 1), device=str(jax.devices()[0]))
    print(json.dumps(summary, indent=1))
    if args.out:
        np.savez_compressed(args.out, x=x)


if __name__ == "__main__":
    main()
