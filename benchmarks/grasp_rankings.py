"""Which of a grasp policy's samples to execute: rankings of its samples against an oracle.

    python -m benchmarks.grasp_rankings --policies=models/grasp7,runs/grasp7_sweep/config_2 --out=DIR

For each policy (a run's work directory or ``models/NAME``), ``--num_samples`` samples are drawn
and simulated once (``experiments.sample``, plain MuJoCo by default: ``--simulator``), and the
top ``--top_k`` of three rankings are each re-tried ``--retries`` times under the re-try noise
(Gaussian, ``--retry_noise`` x the box width per dimension, ``experiments.sample.retry_outcomes``),
once per seed of ``--retry_seeds`` (the same noise draws for every ranking at one seed):

* ``surrogate``: the K largest s·f(x), the thesis's ranking (§6.4) and the yardstick of the
  results pages ("top-25 by surrogate x 10 re-tries");
* ``smoothed``: the K largest s̄(x) = mean over ``--copies`` noisy copies of s·f
  (``experiments.sample.smoothed_scores``: the surrogate's expected value under the re-try
  noise), once per seed of ``--smooth_seeds``; no simulation;
* ``oracle``: every sample that succeeded is re-tried ``--oracle_retries`` times first (seed
  ``--oracle_seed``, apart from the re-try seeds), the K with the highest share of successes
  are taken, and re-tried as the others, on fresh noise. It uses the simulator to choose, so it
  is not a ranking the method offers: it says how well the best K grasps among the samples
  survive the noise, i.e. the ceiling of any ranking of these samples.

Writes ``<out>/grasp_rankings.json`` (settings, per policy and ranking the re-try successes per
seed and the chosen indices) and prints a markdown table.
"""

from __future__ import annotations

import functools
import os
import platform
import sys
import time

import jax
import numpy as np
from absl import app, flags, logging

import envs
from experiments import configs
from experiments import sample as sample_mod
from experiments.records import write_json
from flowps_jax import checkpoint as ckpt

FLAGS = flags.FLAGS
flags.DEFINE_string("policies", "models/grasp7", "comma-separated grasp policies (run directories or models/NAME)")
flags.DEFINE_string("out", "/tmp/grasp_rankings", "output directory (one sub-directory of samples per policy)")
flags.DEFINE_integer("num_samples", 2000, "policy samples per policy")
flags.DEFINE_integer("top_k", 25, "samples chosen by each ranking")
flags.DEFINE_integer("retries", 10, "noisy re-tries of each chosen sample, per re-try seed")
flags.DEFINE_float("retry_noise", 0.01, "re-try noise: standard deviation as a share of the box width")
flags.DEFINE_string("retry_seeds", "1,11", "seeds of the re-try noise (comma-separated)")
flags.DEFINE_integer("copies", 512, "smoothed ranking: noisy copies per sample")
flags.DEFINE_string("smooth_seeds", "0,1,2", "smoothed ranking: seeds of its copies (comma-separated)")
flags.DEFINE_integer("oracle_retries", 10, "oracle: re-tries of every successful sample to choose by")
flags.DEFINE_integer("oracle_seed", 101, "oracle: seed of the choosing re-tries")
flags.DEFINE_string("simulator", "mujoco", "mjx or mujoco: the simulator of every attempt")


def _ints(name: str) -> list[int]:
    text = getattr(FLAGS, name)
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise configs.ConfigError(f"--{name} must be comma-separated integers, got {text!r}") from None
    return values


def _check_flags() -> tuple[list[str], list[int], list[int]]:
    policies = [p for p in FLAGS.policies.split(",") if p.strip()]
    if not policies:
        raise configs.ConfigError("--policies must name at least one policy")
    for name in ("num_samples", "top_k", "retries", "copies", "oracle_retries"):
        if getattr(FLAGS, name) < 1:
            raise configs.ConfigError(f"--{name} must be a positive integer, got {getattr(FLAGS, name)}")
    if FLAGS.top_k > FLAGS.num_samples:
        raise configs.ConfigError(f"--top_k must be at most --num_samples={FLAGS.num_samples}, got {FLAGS.top_k}")
    if not (np.isfinite(FLAGS.retry_noise) and FLAGS.retry_noise > 0):
        raise configs.ConfigError(f"--retry_noise must be > 0, got {FLAGS.retry_noise}")
    return policies, _ints("retry_seeds"), _ints("smooth_seeds")


def _retry_rates(succ, x, target, idx, seeds) -> list[float]:
    """Mean success of --retries noisy re-tries of x[idx], once per seed."""
    return [float(sample_mod.retry_outcomes(succ, x[idx], target.low, target.high, retries=FLAGS.retries,
                                            noise=FLAGS.retry_noise, seed=s, batch=FLAGS.top_k)[1].mean())
            for s in seeds]


def load_policy(policy: str):
    """(cfg, Built, TrainState) of a grasp policy (``experiments.sample.load_run``);
    ConfigError / CheckpointError (one line) otherwise."""
    run = sample_mod.load_run(policy, FLAGS.simulator)
    if run[0].target not in envs.GRASP_TARGET_NAMES:
        raise configs.ConfigError(f"--policies takes grasp policies ({', '.join(envs.GRASP_TARGET_NAMES)}); "
                                  f"{policy} trained {run[0].target!r}")
    return run


def compare(policy: str, run, retry_seeds, smooth_seeds, log=print) -> dict:
    """The three rankings of one policy's samples (module docstring), ``run`` its
    ``load_policy``: a JSON-ready dict."""
    name = policy.strip().rstrip("/").replace("/", "_")
    t0 = time.time()
    _, built, state = run
    target = built.target
    arrays = sample_mod.sample(policy, num_samples=FLAGS.num_samples, reevaluate=True,
                               out=os.path.join(FLAGS.out, name, "samples.npz"), simulator=FLAGS.simulator,
                               log=lambda s: None, run=run)
    x, success = arrays["x"], arrays["success"]
    succ = sample_mod.success_fn(target)
    score = jax.jit(functools.partial(sample_mod.surrogate_scores, built.trainer.surrogate,
                                      state.sur_params, state.reward_scale))
    k = FLAGS.top_k
    rows = {"surrogate": [dict(idx=np.argsort(-arrays["surrogate"], kind="stable")[:k])]}
    rows["smoothed"] = [dict(smooth_seed=s, idx=np.argsort(-sample_mod.smoothed_scores(
        score, x, target.low, target.high, noise=FLAGS.retry_noise, copies=FLAGS.copies, seed=s), kind="stable")[:k])
        for s in smooth_seeds]
    oracle_idx, rate = sample_mod.oracle_choice(succ, x, success, target.low, target.high, top_k=k,
                                                retries=FLAGS.oracle_retries, noise=FLAGS.retry_noise,
                                                seed=FLAGS.oracle_seed, batch=FLAGS.num_samples)
    rows["oracle"] = [dict(idx=oracle_idx)]
    for entries in rows.values():
        for row in entries:
            row["retry_success"] = _retry_rates(succ, x, target, row["idx"], retry_seeds)
            row["once"] = float(success[row["idx"]].mean())
            row["idx"] = row["idx"].tolist()
    result = dict(policy=policy, success=float(success.mean()), successes=int(success.sum()),
                  oracle_choice=dict(mean_rate=float(rate.mean()) if len(rate) else float("nan"),
                                     all_retries_ok=int(np.sum(rate == 1.0)),
                                     at_least_0_9=int(np.sum(rate >= 0.9))),
                  rankings=rows, wall_s=round(time.time() - t0, 1))
    log(f"{policy}: success {result['success']:.3f}, " + "; ".join(
        f"{r} " + " ".join(f"{np.mean(e['retry_success']):.3f}" for e in entries) for r, entries in rows.items())
        + f" ({result['wall_s']} s)")
    return result


def _table(results) -> str:
    lines = [f"| policy | success of samples | top-{FLAGS.top_k} x {FLAGS.retries} re-tries: by surrogate | "
             f"by smoothed surrogate (per smoothing seed) | oracle | successes with all {FLAGS.oracle_retries} "
             "oracle re-tries ok |", "|---|---|---|---|---|---|"]
    for r in results:
        cell = lambda e: "/".join(f"{v:.3f}" for v in e["retry_success"])  # noqa: E731
        rk = r["rankings"]
        lines.append(f"| {r['policy']} | {r['success']:.3f} | {cell(rk['surrogate'][0])} | "
                     f"{'; '.join(cell(e) for e in rk['smoothed'])} | {cell(rk['oracle'][0])} | "
                     f"{r['oracle_choice']['all_retries_ok']} of {r['successes']} |")
    return "\n".join(lines) + f"\n\n(each cell: re-try seeds {FLAGS.retry_seeds})"


def main(argv):
    logging.set_verbosity(logging.WARNING)
    if len(argv) > 1:
        print(f"grasp_rankings.py: error: unexpected arguments {argv[1:]}", file=sys.stderr)
        return 2
    try:
        policies, retry_seeds, smooth_seeds = _check_flags()
        loaded = [load_policy(p) for p in policies]  # every policy readable before any work
        os.makedirs(FLAGS.out, exist_ok=True)
        record = dict(settings={k: getattr(FLAGS, k) for k in ("policies", "num_samples", "top_k", "retries",
                                                                "retry_noise", "retry_seeds", "copies", "smooth_seeds",
                                                                "oracle_retries", "oracle_seed", "simulator")},
                      device=f"{platform.processor() or platform.machine()}, jax {jax.__version__} "
                             f"{jax.default_backend()}", results=[])
        for policy, run in zip(policies, loaded):
            record["results"].append(compare(policy, run, retry_seeds, smooth_seeds))
            write_json(os.path.join(FLAGS.out, "grasp_rankings.json"), record)
    except configs.ConfigError as err:
        print(f"grasp_rankings.py: error: {err}", file=sys.stderr)
        return 2
    except ckpt.CheckpointError as err:  # as experiments.sample: an unreadable policy exits 1
        print(f"grasp_rankings.py: error: {err}", file=sys.stderr)
        return 1
    print(_table(record["results"]))
    return 0


if __name__ == "__main__":
    app.run(main)
