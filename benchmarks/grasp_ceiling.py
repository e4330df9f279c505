"""The success rate of the grasp7 target itself: the ceiling of what Algorithm 1 can reach.

For fixed α the I-projection of Algorithm 1 is minimised by p ∝ exp(f / α) (METHOD.md §3, note),
and the surrogate f fits r / s with s = max(std(r), 1) of the epoch's batch (thesis §4.3) unless
``unscale`` puts s back, so the policy aims at the tempered target

    q_T(x) ∝ exp(r(x) / T),    T = α (unscale) or T = α s (the default).

Its success rate c(T) = E_{q_T}[S] (S the simulator's verdict) bounds what the method's own
samples can reach: a policy that matched q_T exactly would succeed c(T) of the time. This module
estimates c(T) for any grasp reward (``GraspConfig``'s reward fields) by self-normalised
importance sampling (SNIS): attempts x_i ~ g from a proposal g that covers the box are simulated
once in plain MuJoCo, and for every reward and temperature

    c(T) ≈ Σ_i w_i S_i / Σ_i w_i,    w_i = exp(r(x_i) / T) / g(x_i),

with standard error sqrt(Σ w_i² (S_i − ĉ)²) / Σ w_i (the delta method) and effective sample size
(Σ w)² / Σ w². The verdicts do not depend on the reward, so one simulated set serves every reward
option (``reward_of``): only the weights change. The proposal (``Proposal``) is a defensive
mixture: the uniform on the box (so g > 0 everywhere), the TCP Gaussian around the brick with a
wide (5 cm) spread, a component near the success set (TCP ~8 mm above the brick's centre, the
fingers' axis near world ±z, gap below the brick's long side), and optionally a trained policy
(the flow's own density).

Without ``unscale`` the temperature is set by the policy itself: a policy at its target has
std(r) = std_{q_T}(r), so the method's fixed points solve T = α max(std_{q_T}(r), 1)
(``scaled_fixed_points``). Because a success bonus B contributes B² c (1 − c) to the variance,
s grows with the bonus and the scaled bonus B / (α s) stays below 1 / (α sqrt(c (1 − c))):
lowering ``success_low`` does not raise the fixed point's success rate.

Independent check (``exact_shaping_success``): for rewards r = log(success value) + r_l(TCP),
q_T(x) ∝ exp(r_l / T) (S + κ (1 − S)) with κ = (success_low / success_high)^(1 / T), so
c(T) = P / (P + κ (1 − P)) with P the success rate of attempts drawn exactly from the
shaping-only density exp(r_l / T) (TCP by rejection, orientation and gap uniform): plain
Monte Carlo, no weights.

    python benchmarks/grasp_ceiling.py --attempts=40000 --out=/tmp/ceiling     # plain MuJoCo, CPU
    python benchmarks/grasp_ceiling.py --load=/tmp/ceiling/attempts.npz        # tables only

The tables (markdown) go to stdout and ``--out``/ceiling.md; benchmarks/grasp_ceiling.md holds
the measured ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from typing import Callable, NamedTuple, Sequence

import numpy as np
from scipy.special import logsumexp
from scipy.stats import norm

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from envs import grasp_model as gm  # noqa: E402

__all__ = ["Proposal", "simulate", "classify", "reward_of", "tempered_success", "scaled_fixed_points",
           "exact_shaping_success", "REWARDS", "OUTCOMES", "main"]

_LOW = gm.GRASP7_LOW.astype(np.float64)
_HIGH = gm.GRASP7_HIGH.astype(np.float64)
_LOG_U_REST = -float(np.sum(np.log(_HIGH[3:] - _LOW[3:])))  # uniform on (roll, pitch, yaw, gap)
_LOG_U_POS = -float(np.sum(np.log(_HIGH[:3] - _LOW[:3])))

#: Rewards compared (GraspConfig reward fields): the thesis's (METHOD §5), the shipped
#: models/grasp7 run's, and the shaping options of ``grasp_reward`` on top of the shipped one.
_SHIPPED = dict(success_low=1e-4, reward_l=0.009, reward_v=2.5e-5)
REWARDS = {
    "thesis": {},
    "shipped": _SHIPPED,
    "thesis_tilt2": dict(reward_tilt=2.0),
    "thesis_low1e-4": dict(success_low=1e-4),
    "shipped_tilt1": dict(_SHIPPED, reward_tilt=1.0),
    "shipped_tilt2": dict(_SHIPPED, reward_tilt=2.0),
    "shipped_tilt4": dict(_SHIPPED, reward_tilt=4.0),
    "shipped_pen3": dict(_SHIPPED, reward_penetration=3.0),
    "shipped_contact1_lift2": dict(_SHIPPED, reward_contact=1.0, reward_lift=2.0),
    "shipped_tilt2_pen3": dict(_SHIPPED, reward_tilt=2.0, reward_penetration=3.0),
}


def _log_gauss_box(p: np.ndarray, mu: np.ndarray, sd: np.ndarray, low: np.ndarray, high: np.ndarray):
    """log density of the axis-aligned Gaussian N(mu, diag(sd²)) truncated to [low, high]."""
    mass = norm.cdf((high - mu) / sd) - norm.cdf((low - mu) / sd)
    inside = np.all((p >= low) & (p <= high), axis=-1)
    lp = np.sum(norm.logpdf(p, mu, sd), axis=-1) - np.sum(np.log(mass))
    return np.where(inside, lp, -np.inf)


def _sample_gauss_box(rng, n, mu, sd, low, high):
    out = np.empty((0, len(mu)))
    while len(out) < n:
        p = rng.normal(mu, sd, size=(2 * n + 16, len(mu)))
        out = np.concatenate([out, p[np.all((p >= low) & (p <= high), axis=1)]])
    return out[:n]


def _log_wrapped_normal(a: np.ndarray, mu: float, sd: float) -> np.ndarray:
    """log density on [-pi, pi) of N(mu, sd²) wrapped onto the circle (5 wraps suffice for sd <= 1)."""
    k = np.arange(-2, 3)[:, None] * 2 * np.pi
    return logsumexp(norm.logpdf(a[None] + k, mu, sd), axis=0)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


#: The near-success component: TCP offset from the brick's centre (m) and its spread, roll
#: wrapped-normal around 0 and pi (the upright and the flipped hand), pitch and yaw uniform,
#: gap uniform in [0, NEAR_GAP].
NEAR_OFFSET = np.array([0.0, 0.0, 0.008])
NEAR_SD = np.array([0.008, 0.008, 0.003])
NEAR_ROLL_SD = 0.4
NEAR_GAP = 0.04


class Proposal:
    """Defensive mixture proposal g on the grasp7 box; ``sample`` -> (x (n, 7), component (n,)).

    Components (weights ``weights``, in this order): "uniform" (the box), "wide" (TCP
    N(brick centre, 5 cm) in the box, the rest uniform), "near" (see NEAR_*), and "policy"
    (a flow: ``policy_sample(n, seed) -> x``, ``policy_log_prob(x) -> log p``) when given.
    ``log_prob(x)`` is log g(x) of the whole mixture.
    """

    def __init__(self, weights: Sequence[float] = (0.25, 0.25, 0.25, 0.25),
                 policy_sample: Callable | None = None, policy_log_prob: Callable | None = None):
        self.has_policy = policy_sample is not None
        weights = np.asarray(weights, np.float64)[:4 if self.has_policy else 3]
        if np.any(weights < 0) or weights.sum() <= 0 or (self.has_policy and policy_log_prob is None):
            raise ValueError(f"bad proposal weights {weights} or policy")
        self.weights = weights / weights.sum()
        self.policy_sample, self.policy_log_prob = policy_sample, policy_log_prob

    def _component_log_probs(self, x: np.ndarray) -> np.ndarray:
        c = gm.BRICK_CENTRE
        pos, rest = x[:, :3], x[:, 3:]
        out = [np.full(len(x), _LOG_U_POS + _LOG_U_REST),
               _log_gauss_box(pos, c, np.full(3, 0.05), _LOW[:3], _HIGH[:3]) + _LOG_U_REST]
        roll = np.logaddexp(_log_wrapped_normal(rest[:, 0], 0.0, NEAR_ROLL_SD),
                            _log_wrapped_normal(rest[:, 0], np.pi, NEAR_ROLL_SD)) - np.log(2)
        gap = np.where(rest[:, 3] <= NEAR_GAP, -np.log(NEAR_GAP), -np.inf)
        out.append(_log_gauss_box(pos, c + NEAR_OFFSET, NEAR_SD, _LOW[:3], _HIGH[:3]) + roll
                   - 2 * np.log(2 * np.pi) + gap)
        if self.has_policy:
            out.append(np.asarray(self.policy_log_prob(x), np.float64))
        return np.stack(out)

    def log_prob(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, np.float64)
        with np.errstate(divide="ignore"):
            return logsumexp(self._component_log_probs(x) + np.log(self.weights)[:, None], axis=0)

    def sample(self, rng: np.random.Generator, n: int, seed: int = 0):
        counts = rng.multinomial(n, self.weights)
        c = gm.BRICK_CENTRE
        parts = [rng.uniform(_LOW, _HIGH, size=(counts[0], 7)),
                 np.concatenate([_sample_gauss_box(rng, counts[1], c, np.full(3, 0.05), _LOW[:3], _HIGH[:3]),
                                 rng.uniform(_LOW[3:], _HIGH[3:], size=(counts[1], 4))], axis=1)]
        k = counts[2]
        roll = _wrap(np.pi * rng.integers(0, 2, size=k) + rng.normal(0, NEAR_ROLL_SD, size=k))
        parts.append(np.concatenate([_sample_gauss_box(rng, k, c + NEAR_OFFSET, NEAR_SD, _LOW[:3], _HIGH[:3]),
                                     np.stack([roll, rng.uniform(-np.pi, np.pi, size=k),
                                               rng.uniform(-np.pi, np.pi, size=k),
                                               rng.uniform(0, NEAR_GAP, size=k)], axis=1)], axis=1))
        if self.has_policy:
            parts.append(np.clip(np.asarray(self.policy_sample(int(counts[3]), seed), np.float64), _LOW, _HIGH))
        # float32 actions (what the rollouts see), clipped into the float32 box
        x = np.clip(np.concatenate(parts).astype(np.float32), gm.GRASP7_LOW, gm.GRASP7_HIGH)
        return x, np.repeat(np.arange(len(counts)), counts)


def simulate(x: np.ndarray, config: gm.GraspConfig = gm.GraspConfig(), nthread: int | None = None,
             chunk: int = 2000, log: Callable[[str], None] | None = None) -> dict:
    """Plain-MuJoCo outcomes of the attempts x (N, 7): the start test for all, the simulation only
    for those that start free (a penetrating start fails whatever follows).

    Returns (N,) arrays: success, start_penetration, contact_left, contact_right (at the end),
    lift (m), and ``sim_seconds``.
    """
    from envs.grasp_reference import ReferenceRunner

    n = len(x)
    out = dict(success=np.zeros(n, bool), start_penetration=np.zeros(n, bool), contact_left=np.zeros(n, bool),
               contact_right=np.zeros(n, bool), lift=np.zeros(n))
    t0 = time.perf_counter()
    with ReferenceRunner(config, nthread) as runner:
        x_safe, finite_in, pen, state0, ctrl = runner.prepare(x)
        out["start_penetration"] = pen
        free = np.nonzero(~pen)[0]
        for j in range(0, len(free), chunk):
            idx = free[j:j + chunk]
            final = runner.simulate(state0[idx], ctrl[idx])
            _, success, info = runner.outcomes(x_safe[idx], finite_in[idx], pen[idx], final)
            out["success"][idx] = success
            for k in ("contact_left", "contact_right", "lift"):
                out[k][idx] = info[k]
            if log:
                log(f"simulated {j + len(idx)} of {len(free)} free attempts ({n} in all), "
                    f"{time.perf_counter() - t0:.0f} s")
    out["sim_seconds"] = time.perf_counter() - t0
    return out


#: Outcome classes of ``classify``, in the order of the test that decides them.
OUTCOMES = ("start_penetration", "no_contact_at_close", "one_pad_at_close", "both_pads_not_lifted",
            "lifted_end_test_failed", "success")


def classify(x: np.ndarray, config: gm.GraspConfig = gm.GraspConfig(), nthread: int | None = None):
    """Why attempts fail: one class of ``OUTCOMES`` per attempt (plain MuJoCo, every step kept).

    start_penetration: the start test; no_contact_at_close / one_pad_at_close: fingers within
    ``contact_tol`` of the brick at the end of the closing phase (t = close_time);
    both_pads_not_lifted: both touched it there but the brick did not rise 5 cm (it slipped out
    or was dropped); lifted_end_test_failed: it rose but a finger had left it at the end.
    Returns (class index (N,) into OUTCOMES, the rollout's (reward, success, info)).
    """
    from envs.grasp_reference import ReferenceRunner, check_contacts

    with ReferenceRunner(config, nthread) as runner:
        x_safe, finite_in, pen, state0, ctrl = runner.prepare(x)
        states, _ = runner.pool.rollout(runner.sim, runner.datas, state0, ctrl)
        nq = runner.sim.nq
        k_close = int(round(config.close_time / config.timestep)) - 1
        touch = np.zeros((len(x), 2), bool)
        for i in np.nonzero(~pen)[0]:
            left, right, _ = check_contacts(runner.models.check, runner.check_data, states[i, k_close, 1:1 + nq],
                                            runner.check_ids)
            touch[i] = left < config.contact_tol, right < config.contact_tol
        reward, success, info = runner.outcomes(x_safe, finite_in, pen, states[:, -1])
    cls = np.where(touch.all(1), 3, np.where(touch.any(1), 2, 1))
    cls = np.where((cls == 3) & (info["lift"] >= config.success_lift), 4, cls)
    cls = np.where(success, 5, np.where(pen, 0, cls))
    return cls, (reward, success, info)


def tilt_degrees(x: np.ndarray) -> np.ndarray:
    """Angle (degrees) between the fingers' axis R (0, 0, -1) and world -z: arccos(cos roll cos pitch)."""
    return np.degrees(np.arccos(np.clip(np.cos(x[:, 3]) * np.cos(x[:, 4]), -1.0, 1.0)))


def _diagnosis(workdir: str, n: int, seed: int) -> str:
    """Markdown: the outcome classes of n policy samples, and where they lie in tilt."""
    from experiments.sample import load_run

    cfg, _, _ = load_run(workdir, simulator="mujoco")
    config = gm.GraspConfig(**{k: v for k, v in dict(cfg.target_kwargs).items() if k != "backend"})
    draw, _ = _policy(workdir)
    x = np.clip(draw(n, seed), gm.GRASP7_LOW, gm.GRASP7_HIGH).astype(np.float32)
    cls, (_, success, _) = classify(x, config)
    lines = [f"{n} samples of {workdir} (key {seed}), plain MuJoCo: success {success.mean():.3f}", "",
             "| outcome | share |", "|---|---|"]
    lines += [f"| {name} | {np.mean(cls == k):.4f} |" for k, name in enumerate(OUTCOMES)]
    tilt = tilt_degrees(x)
    lines += ["", "| tilt of the fingers' axis from world −z | share of samples | start penetration | success |",
              "|---|---|---|---|"]
    edges = [0, 10, 20, 45, 90, 180.01]
    for a, b in zip(edges[:-1], edges[1:]):
        m = (tilt >= a) & (tilt < b)
        lines.append(f"| {a:g}–{min(b, 180):g}° | {m.mean():.3f} | {np.mean(cls[m] == 0) if m.any() else 0:.2f} | "
                     f"{np.mean(success[m]) if m.any() else 0:.2f} |")
    d = np.linalg.norm(x[:, :3] - gm.BRICK_CENTRE, axis=1) * 1000
    q = lambda v: ", ".join(f"{t:.1f}" for t in np.quantile(v, [0.05, 0.5, 0.95]))  # noqa: E731
    lines += ["", f"TCP distance to the brick's centre (mm, 5/50/95%): {q(d)}; TCP height (mm): {q(x[:, 2] * 1000)}; "
              f"gap (mm): {q(x[:, 6] * 1000)}; successes' tilt (deg): {q(tilt[success])}"]
    return "\n".join(lines) + "\n"


def reward_of(x: np.ndarray, outcome: dict, **reward_fields) -> np.ndarray:
    """r(x) (float64) of the grasp reward with ``reward_fields`` (GraspConfig fields) on simulated outcomes."""
    config = gm.GraspConfig(**reward_fields)
    x_safe, _ = gm.sanitize_actions(np.asarray(x, np.float64), _LOW, _HIGH)
    return gm.grasp_reward(x_safe, outcome["success"], config, start_penetration=outcome["start_penetration"],
                           contact_left=outcome["contact_left"], contact_right=outcome["contact_right"],
                           lift=outcome["lift"])


class Estimate(NamedTuple):
    """SNIS estimate under q_T: success rate, its standard error, ESS, and r's mean and std."""

    success: float
    se: float
    ess: float
    reward_mean: float
    reward_std: float


def tempered_success(r: np.ndarray, log_g: np.ndarray, success: np.ndarray, temperature: float) -> Estimate:
    """Self-normalised importance estimate of E_{q_T}[S], q_T ∝ exp(r / T), from x_i ~ g."""
    if not (np.isfinite(temperature) and temperature > 0):
        raise ValueError(f"temperature must be positive, got {temperature!r}")
    lw = np.asarray(r, np.float64) / temperature - np.asarray(log_g, np.float64)
    w = np.exp(lw - np.max(lw))
    total = w.sum()
    s = np.asarray(success, np.float64)
    est = float(np.sum(w * s) / total)
    se = float(np.sqrt(np.sum(w ** 2 * (s - est) ** 2)) / total)
    mean = float(np.sum(w * r) / total)
    std = float(np.sqrt(max(np.sum(w * (r - mean) ** 2) / total, 0.0)))
    return Estimate(est, se, float(total ** 2 / np.sum(w ** 2)), mean, std)


def scaled_fixed_points(r, log_g, success, alpha: float, temperatures: np.ndarray | None = None):
    """Fixed points of the σ-scaled method: T = α max(std_{q_T}(r), 1) (policy = its target).

    Scans ``temperatures`` (default 400 log-spaced in [0.05, 50]) for sign changes of
    α max(std_T, 1) − T and refines each by bisection. Returns a list of (T, Estimate) at the
    fixed points that are stable (h decreasing through 0: a policy slightly off moves back).
    """
    def h(t):
        return alpha * max(tempered_success(r, log_g, success, t).reward_std, 1.0) - t

    grid = np.geomspace(0.05, 50.0, 400) if temperatures is None else np.asarray(temperatures)
    vals = np.array([h(t) for t in grid])
    out = []
    for i in np.nonzero((vals[:-1] > 0) & (vals[1:] <= 0))[0]:
        a, b = grid[i], grid[i + 1]
        for _ in range(40):
            m = np.sqrt(a * b)
            a, b = (m, b) if h(m) > 0 else (a, m)
        t = float(np.sqrt(a * b))
        out.append((t, tempered_success(r, log_g, success, t)))
    return out


def _sample_shaping_tcp(rng, n: int, l: float, var: float) -> np.ndarray:
    """Exact TCP samples of the density ∝ exp(−(|p − c| − l)² / (2 var)) on the position box.

    Rejection from the envelope N(c, σ_e²), σ_e² = var + l² (σ_e > σ: the ratio is bounded,
    its maximum over the distance found on a fine grid), then rejection to the box.
    """
    c = gm.BRICK_CENTRE
    sd_e = np.sqrt(var + l * l)
    d = np.linspace(0.0, l + 20 * np.sqrt(var) + 10 * sd_e, 200001)
    log_ratio = -(d - l) ** 2 / (2 * var) + d ** 2 / (2 * sd_e ** 2)
    log_m = float(np.max(log_ratio))
    out = np.empty((0, 3))
    while len(out) < n:
        p = rng.normal(c, sd_e, size=(4 * n, 3))
        dist = np.linalg.norm(p - c, axis=1)
        keep = np.log(rng.uniform(size=len(p))) < -(dist - l) ** 2 / (2 * var) + dist ** 2 / (2 * sd_e ** 2) - log_m
        keep &= np.all((p >= _LOW[:3]) & (p <= _HIGH[:3]), axis=1)
        out = np.concatenate([out, p[keep]])
    return out[:n]


def exact_shaping_success(rng, n: int, temperature: float, reward_l: float, reward_v: float,
                          config: gm.GraspConfig = gm.GraspConfig(), log=None):
    """P = success rate of n attempts drawn exactly from exp(r_l / T) (orientation and gap uniform).

    Returns (P, its binomial standard error, the attempts, their outcomes).
    """
    tcp = _sample_shaping_tcp(rng, n, reward_l, reward_v * temperature)
    x = np.concatenate([tcp, rng.uniform(_LOW[3:], _HIGH[3:], size=(n, 4))], axis=1).astype(np.float32)
    x = np.clip(x, gm.GRASP7_LOW, gm.GRASP7_HIGH)
    out = simulate(x, config, log=log)
    p = float(np.mean(out["success"]))
    return p, float(np.sqrt(max(p * (1 - p), 1.0 / n) / n)), x, out


def _policy(workdir: str):
    """(sample(n, seed) -> x, log_prob(x) -> log p) of a trained policy (experiments.sample.load_run)."""
    import jax

    from experiments.sample import _batched, load_run

    _, built, state = load_run(workdir, simulator="mujoco")
    sample = jax.jit(built.flow.sample_and_log_prob, static_argnums=2)
    log_p = jax.jit(built.flow.log_prob)

    def draw(n, seed):
        return np.asarray(sample(state.flow_params, jax.random.key(seed), n)[0])

    def log_prob(x):  # fixed batches (the last padded): one compile
        return _batched(lambda y: log_p(state.flow_params, y), np.asarray(x, np.float32), 4096)

    return draw, log_prob


def _table(x, outcome, log_g, comp, temperatures, alphas) -> str:
    lines = ["| reward | T | success of q_T ± se | ESS | std of r under q_T | uniform part only: success ± se, ESS |",
             "|---|---|---|---|---|---|"]
    uni = comp == 0
    for name, fields in REWARDS.items():
        r = reward_of(x, outcome, **fields)
        for t in temperatures:
            e = tempered_success(r, log_g, outcome["success"], t)
            u = tempered_success(r[uni], np.full(int(uni.sum()), _LOG_U_POS + _LOG_U_REST), outcome["success"][uni], t)
            lines.append(f"| {name} | {t:g} | {e.success:.4f} ± {e.se:.4f} | {e.ess:.0f} | "
                         f"{e.reward_std:.2f} | {u.success:.4f} ± {u.se:.4f}, {u.ess:.0f} |")
    lines += ["", "σ-scaled method (unscale off): stable fixed points T = α max(std_{q_T}(r), 1)", "",
              "| reward | α | T* | success of q_T* ± se | ESS |", "|---|---|---|---|---|"]
    for name, fields in REWARDS.items():
        r = reward_of(x, outcome, **fields)
        for a in alphas:
            for t, e in scaled_fixed_points(r, log_g, outcome["success"], a):
                lines.append(f"| {name} | {a:g} | {t:.3g} | {e.success:.4f} ± {e.se:.4f} | {e.ess:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--attempts", type=int, default=40000, help="attempts drawn from the proposal")
    parser.add_argument("--policy", default="models/grasp7", help="policy in the mixture ('' for none)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--load", default=None, help="attempts.npz of an earlier run (no simulation)")
    parser.add_argument("--out", default=None, help="folder for attempts.npz and ceiling.md")
    parser.add_argument("--temperatures", default="0.25,0.5,0.75,1,1.5,2,3")
    parser.add_argument("--alphas", default="0.5,1")
    parser.add_argument("--diagnose", type=int, default=0, help="classify this many samples of --policy first")
    parser.add_argument("--exact", type=int, default=0, help="attempts of the exact shaping-only check "
                        "(shipped shaping, T = 1 and 0.5; 0: none)")
    args = parser.parse_args(argv)
    try:
        temperatures = [float(t) for t in args.temperatures.split(",")]
        alphas = [float(a) for a in args.alphas.split(",")]
    except ValueError:
        print(f"grasp_ceiling.py: error: --temperatures and --alphas must be numbers, got {args.temperatures!r}, "
              f"{args.alphas!r}", file=sys.stderr)
        return 2
    if args.attempts < 1 or any(not (np.isfinite(t) and t > 0) for t in temperatures + alphas):
        print(f"grasp_ceiling.py: error: --attempts must be >= 1 and temperatures, alphas positive", file=sys.stderr)
        return 2
    keys = ("success", "start_penetration", "contact_left", "contact_right", "lift")
    text = _diagnosis(args.policy, args.diagnose, args.seed) + "\n" if args.diagnose and args.policy else ""
    if args.load:
        d = np.load(args.load)
        x, log_g, comp = d["x"], d["log_g"], d["component"]
        outcome = {k: d[k] for k in keys}
        meta = json.loads(str(d["meta"]))
    else:
        draw, log_p = _policy(args.policy) if args.policy else (None, None)
        proposal = Proposal(policy_sample=draw, policy_log_prob=log_p)
        rng = np.random.default_rng(args.seed)
        x, comp = proposal.sample(rng, args.attempts, seed=args.seed)
        log_g = proposal.log_prob(x)
        outcome = simulate(x, log=print)
        meta = dict(attempts=args.attempts, policy=args.policy, seed=args.seed, weights=proposal.weights.tolist(),
                    sim_seconds=round(outcome["sim_seconds"], 1), physics=dataclasses.asdict(gm.GraspConfig()))
        if args.out:
            os.makedirs(args.out, exist_ok=True)
            np.savez(os.path.join(args.out, "attempts.npz"), x=x, log_g=log_g, component=comp, meta=json.dumps(meta),
                     **{k: outcome[k] for k in keys})
    head = (f"{len(x)} attempts from the mixture {meta['weights']} (uniform, wide, near"
            f"{', policy ' + meta['policy'] if meta['policy'] else ''}), seed {meta['seed']}; "
            f"start penetration {np.mean(outcome['start_penetration']):.3f}, successes {int(np.sum(outcome['success']))}"
            f" (per component {np.bincount(comp[outcome['success']], minlength=comp.max() + 1).tolist()})\n\n")
    text += head + _table(x, outcome, log_g, comp, temperatures, alphas)
    if args.exact:
        rng = np.random.default_rng(args.seed + 1)
        text += "\nExact check (shipped shaping, TCP drawn exactly from exp(r_l / T), the rest uniform):\n\n"
        text += "| T | attempts | P (shaping-only success) ± se | c(T) = P / (P + κ(1 − P)) | SNIS c(T) ± se |\n"
        text += "|---|---|---|---|---|\n"
        r = reward_of(x, outcome, **_SHIPPED)
        for t in (1.0, 0.5):
            p, se, _, _ = exact_shaping_success(rng, args.exact, t, _SHIPPED["reward_l"], _SHIPPED["reward_v"])
            kappa = _SHIPPED["success_low"] ** (1 / t)
            e = tempered_success(r, log_g, outcome["success"], t)
            text += (f"| {t:g} | {args.exact} | {p:.2e} ± {se:.1e} | {p / (p + kappa * (1 - p)):.4f} | "
                     f"{e.success:.4f} ± {e.se:.4f} |\n")
    print(text)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "ceiling.md"), "w") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
