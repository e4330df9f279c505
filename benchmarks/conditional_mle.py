"""Can the conditional flow represent gmm_rot? A maximum-likelihood fit of the flow alone.

    python -m benchmarks.conditional_mle --encodings=0,4 --steps=2000 --out=DIR

Before a training run asks the flow to follow a context family, this checks that the flow can
hold it at all: p(x | c) is fitted by maximum likelihood (Adam, ``--lr``) on fresh exact
samples of the target family, ``--batch`` pairs (x, c) per step with c ~ U[0, 2 pi) and x
drawn from the gmm (METHOD §4) rotated by c, no surrogate, no buffer, no rewards. Every
``--every`` steps the flow is scored at ``--contexts`` of gmm_rot's held-out angles
(``--eval_samples`` samples each; METHOD §6's coverage and precision against the gmm at
alpha = 1, the samples rotated back) and the mean negative log-likelihood of the last
steps is printed; the exact gmm's entropy (the best NLL a fit can reach) is printed first.

One fit per value of ``--encodings`` (``make_flow(..., context_encoding=K)``: the
conditioners read [e, sin(pi k e), cos(pi k e)], k = 1..K, of the features e = (cos c, sin c);
K = 0 reads e itself), from the same initial key and the same sample stream, so the fits
differ only in the encoding. The flow: rq-spline, ``--layers`` coupling layers, ``--bins``
bins, conditioner width ``--hidden`` (the quick check's conditional flow of benchmarks/gmm_rot.py).
Writes ``<out>/conditional_mle.json`` (settings, curves, device) and prints a markdown table.
"""

from __future__ import annotations

import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from absl import app, flags

import envs
from envs.contextual import rotate
from experiments.records import command_line, write_json
from flowps_jax.flows import make_flow

FLAGS = flags.FLAGS
flags.DEFINE_string("out", "/tmp/conditional_mle", "output directory")
flags.DEFINE_string("encodings", "0,4", "context encodings K to fit, one fit each")
flags.DEFINE_integer("steps", 2000, "Adam steps per fit")
flags.DEFINE_integer("batch", 500, "exact pairs (x, c) per step")
flags.DEFINE_float("lr", 1e-3, "Adam learning rate")
flags.DEFINE_integer("layers", 8, "coupling layers")
flags.DEFINE_integer("bins", 16, "spline bins")
flags.DEFINE_integer("hidden", 64, "conditioner width")
flags.DEFINE_integer("every", 500, "steps between evaluations")
flags.DEFINE_integer("contexts", 9, "held-out angles scored (every third of gmm_rot's 25 by default)")
flags.DEFINE_integer("eval_samples", 1000, "samples per held-out angle")
flags.DEFINE_integer("seed", 0, "seed of the initial parameters and the sample stream")


def gmm_entropy(n: int = 200_000, seed: int = 0) -> float:
    """Monte-Carlo entropy of the gmm (nats): -E log q(x), the NLL of a perfect fit."""
    gmm = envs.make_target("gmm")
    return float(-jnp.mean(gmm.reward(gmm.sample(jax.random.key(seed), n))))


def fit(encoding: int, log) -> dict:
    """One maximum-likelihood fit; returns its curve."""
    target = envs.make_target("gmm_rot")
    flow = make_flow("rq_spline", 2, num_layers=FLAGS.layers, hidden=FLAGS.hidden, num_bins=FLAGS.bins,
                     bound=10.0, box=(target.low, target.high), context_dim=target.feature_dim,
                     context_encoding=encoding)
    gmm = target.info["base"]  # the unrotated gmm: its exact sampler (envs.targets.mixture_sample)
    opt = optax.adam(FLAGS.lr)
    params = flow.init(jax.random.key(FLAGS.seed))
    state = opt.init(params)

    @jax.jit
    def step(params, state, key):
        k_x, k_c = jax.random.split(key)
        c = target.sample_context(k_c, FLAGS.batch)
        x = rotate(gmm.sample(k_x, FLAGS.batch), c[:, 0])
        loss, grad = jax.value_and_grad(
            lambda p: -jnp.mean(flow.log_prob(p, x, context=target.features(c))))(params)
        updates, state = opt.update(grad, state, params)
        return optax.apply_updates(params, updates), state, loss

    angles = np.asarray(target.eval_contexts)
    angles = angles[np.linspace(0, len(angles) - 1, min(FLAGS.contexts, len(angles))).round().astype(int)]

    @jax.jit
    def score(params, key):
        def at(c):
            e = target.features(c[None])[0]
            x, _ = flow.sample_and_log_prob(params, key, FLAGS.eval_samples, context=e)
            m = target.evaluate(jax.random.key(0), x, c, lambda v: flow.log_prob(params, v, context=e), 1.0)
            return m["coverage"], m["precision"]
        return jax.lax.map(at, jnp.asarray(angles))

    key = jax.random.key(FLAGS.seed + 100)
    losses, curve, t0 = [], [], time.time()
    for i in range(1, FLAGS.steps + 1):
        key, sub = jax.random.split(key)
        params, state, loss = step(params, state, sub)
        losses.append(float(loss))
        if i % FLAGS.every == 0 or i == FLAGS.steps:
            cov, prec = (np.asarray(v) for v in score(params, jax.random.fold_in(key, 1)))
            rec = dict(step=i, nll=float(np.mean(losses[-100:])), coverage=float(cov.mean()),
                       coverage_min=float(cov.min()), precision=float(prec.mean()),
                       precision_min=float(prec.min()), wall_s=round(time.time() - t0, 1))
            curve.append(rec)
            log(f"K={encoding} step {i}: NLL {rec['nll']:.3f}, coverage {rec['coverage']:.3f} (min "
                f"{rec['coverage_min']:.3f}), precision {rec['precision']:.3f} (min {rec['precision_min']:.3f}), "
                f"{rec['wall_s']} s")
    return dict(encoding=encoding, curve=curve, angles=angles[:, 0].tolist())


def main(argv):
    del argv
    try:
        encodings = [int(v) for v in FLAGS.encodings.split(",") if v.strip()]
    except ValueError:
        encodings = []
    if not encodings or min(encodings) < 0:
        print(f"conditional_mle.py: error: --encodings must be integers >= 0, got {FLAGS.encodings!r}",
              file=sys.stderr)
        return 2
    for name in ("steps", "batch", "layers", "bins", "hidden", "every", "contexts", "eval_samples"):
        if FLAGS[name].value < 1:
            print(f"conditional_mle.py: error: --{name} must be >= 1, got {FLAGS[name].value}", file=sys.stderr)
            return 2
    if not FLAGS.lr > 0:
        print(f"conditional_mle.py: error: --lr must be > 0, got {FLAGS.lr}", file=sys.stderr)
        return 2
    os.makedirs(FLAGS.out, exist_ok=True)
    log = lambda m: print(m, flush=True)  # noqa: E731
    entropy = gmm_entropy()
    log(f"device: {jax.devices()[0].device_kind}; the gmm's entropy (the best NLL): {entropy:.3f}")
    result = dict(device=jax.devices()[0].device_kind, host=platform.node(), date=time.strftime("%Y-%m-%d"),
                  command=command_line(), gmm_entropy=entropy, fits=[])
    for k in encodings:
        result["fits"].append(fit(k, log))
        write_json(os.path.join(FLAGS.out, "conditional_mle.json"), result, indent=1, sort_keys=False)
    lines = ["| context encoding K | NLL (best: %.2f) | coverage, mean / worst | precision, mean / worst |" % entropy,
             "|---|---|---|---|"]
    for f in result["fits"]:
        r = f["curve"][-1]
        lines.append(f"| {f['encoding']} | {r['nll']:.3f} | {r['coverage']:.3f} / {r['coverage_min']:.3f} | "
                     f"{r['precision']:.3f} / {r['precision_min']:.3f} |")
    log("\n".join(lines))
    return 0


if __name__ == "__main__":
    app.run(main)
