"""How well can the surrogate follow a reward? The fit alone, under a fixed Gaussian policy.

Algorithm 1 moves the policy along ∇_x f, the gradient of the surrogate fitted to one batch
of scaled rewards per epoch (METHOD.md §3 steps 2-3). This script isolates that fit: for a
fixed policy g = N(m, diag(s²)) clipped to the target's box it runs E "epochs", each drawing
a fresh batch of N samples, scaling its rewards (r̂ = r / max(std r, 1)) and taking I Adam
steps of the MSE, warm-started, exactly as the trainer does (``flowps_jax.surrogate``). Then,
on a held-out batch of the same policy, it reports

* MSE / var(r̂): 0 is a perfect fit, 1 no better than the batch mean;
* the cosine between ∇_x f and ∇_x r at each held-out sample (the direction the loss follows
  against the one it should), median and the share above 0.5.

``--inputs=batch`` normalises the surrogate's inputs by each batch (its mean ± 2 std onto ±1,
``TrainConfig.surrogate_inputs="batch"``) instead of by the box. ``--mean_from=FILE.npz:I`` centres
the policy on row I of the file's ``x`` (e.g. a reference posterior sample) instead of ``--mean``.
The target's reward must be differentiable (the analytic targets of ``envs``). Every
combination of ``--std``, ``--hidden``, ``--lr`` and ``--inputs`` is one case:

    python -m benchmarks.surrogate_fit --target=planar_vips --target_kwargs=n_links=10,goals=four \\
        --mean=0.1 --std="2.7,0.4;0.3,0.12" --hidden="64,64;256,256" --lr=1e-3,1e-2

``--mean`` and each vector of ``--std`` list per-dimension values, the last one repeated up to
the target's dimension. The table (markdown) goes to stdout and, with ``--out``, a JSON record.
"""

from __future__ import annotations

import itertools
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from absl import app, flags

import envs
from experiments import configs
from experiments.records import command_line, write_json
from flowps_jax.surrogate import batch_normalizer, make_surrogate, scale_rewards

FLAGS = flags.FLAGS


class UsageError(ValueError):
    """A bad flag value (one line, exit 2)."""


def _floats(name: str, text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--{name} must be comma-separated numbers, got {text!r}") from None
    if not values or not all(np.isfinite(values)):
        raise UsageError(f"--{name} must be finite numbers, got {text!r}")
    return values


def _per_dim(name: str, values: list[float], dim: int) -> np.ndarray:
    """values padded with their last entry to ``dim`` (too many: UsageError naming flag ``name``)."""
    if len(values) > dim:
        raise UsageError(f"--{name} has {len(values)} values for a {dim}-dimensional target")
    return np.asarray(values + [values[-1]] * (dim - len(values)), np.float32)


def fit_report(target, mean, std, *, hidden=(64, 64), lr=1e-3, epochs=300, steps=12, batch=500, seed=0,
               inputs="box") -> dict:
    """The surrogate's fit to ``target``'s scaled rewards under N(mean, diag(std²)) clipped to the box.

    ``inputs``: "box" normalises the surrogate's inputs by the box, "batch" by each batch (the
    trainer's ``surrogate_inputs``; the held-out batch by its own).

    Returns held-out ``mse_ratio`` (MSE / var r̂), ``cos_median`` and ``cos_above_half`` (the
    cosine of ∇f with ∇r per held-out sample), and the held-out r̂'s ``r_hat_quantiles`` (0, 10,
    50, 90, 100 %).
    """
    low, high = jnp.asarray(target.low, jnp.float32), jnp.asarray(target.high, jnp.float32)
    mean, std = jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32)
    if inputs not in ("box", "batch"):
        raise ValueError(f"inputs must be 'box' or 'batch', got {inputs!r}")
    surrogate = make_surrogate(target.dim, hidden=tuple(hidden), low=target.low, high=target.high)
    min_half = 1e-3 * (high - low) / 2

    def norm(x):
        return batch_normalizer(x, min_half=min_half) if inputs == "batch" else None

    def draw(key):
        return jnp.clip(mean + std * jax.random.normal(key, (batch, target.dim)), low, high)

    @jax.jit
    def train(key):
        k_init, k_run = jax.random.split(key)
        params = surrogate.init(k_init)

        def epoch(carry, k):
            p, o = carry
            x = draw(k)
            p, o, _ = surrogate.fit(p, o, x, scale_rewards(target.reward(x))[0], steps, lr, norm=norm(x))
            return (p, o), None

        (params, _), _ = jax.lax.scan(epoch, (params, surrogate.opt_init(params)), jax.random.split(k_run, epochs))
        return params

    @jax.jit
    def judge(params, key):
        x = draw(key)
        r_hat = scale_rewards(target.reward(x))[0]
        held_out = norm(x)
        mse = jnp.mean((surrogate.apply(params, x, held_out) - r_hat) ** 2) / jnp.var(r_hat)
        grad_f = jax.vmap(jax.grad(lambda z: surrogate.apply(params, z[None], held_out)[0]))(x)
        grad_r = jax.vmap(jax.grad(lambda z: target.reward(z[None])[0]))(x)
        cos = jnp.sum(grad_f * grad_r, -1) / (jnp.linalg.norm(grad_f, axis=-1) * jnp.linalg.norm(grad_r, axis=-1))
        return mse, cos, jnp.quantile(r_hat, jnp.asarray([0.0, 0.1, 0.5, 0.9, 1.0]))

    k_train, k_judge = jax.random.split(jax.random.key(seed))
    mse, cos, quantiles = jax.device_get(judge(train(k_train), k_judge))
    return dict(mse_ratio=float(mse), cos_median=float(np.median(cos)), cos_above_half=float(np.mean(cos > 0.5)),
                r_hat_quantiles=[float(q) for q in quantiles])


def _cases(dim: int):
    stds = [_per_dim("std", _floats("std", part), dim) for part in FLAGS.std.split(";") if part.strip()]
    hiddens = []
    for part in FLAGS.hidden.split(";"):
        widths = _floats("hidden", part)
        if not all(w >= 1 and w == int(w) for w in widths):
            raise UsageError(f"--hidden must be positive integers, got {part!r}")
        hiddens.append(tuple(int(w) for w in widths))
    lrs = _floats("lr", FLAGS.lr)
    if not stds or not all(np.all(s > 0) for s in stds) or not all(lr > 0 for lr in lrs):
        raise UsageError(f"--std and --lr must be positive, got {FLAGS.std!r} and {FLAGS.lr!r}")
    inputs = [v.strip() for v in FLAGS.inputs.split(",") if v.strip()]
    if not inputs or any(v not in ("box", "batch") for v in inputs):
        raise UsageError(f"--inputs must be box and/or batch, got {FLAGS.inputs!r}")
    return list(itertools.product(stds, hiddens, lrs, inputs))


def _mean_from(text: str, dim: int) -> np.ndarray:
    """Row I of FILE.npz's ``x`` for ``--mean_from=FILE.npz:I``."""
    path, _, index = text.rpartition(":")
    try:
        x = np.load(path)["x"]
        row = np.asarray(x[int(index)], np.float32)
    except (OSError, KeyError, ValueError, IndexError) as err:
        raise UsageError(f"--mean_from must be FILE.npz:INDEX naming a row of the file's x, got {text!r} ({err})") \
            from None
    if row.shape != (dim,):
        raise UsageError(f"--mean_from={text}: a row of {row.size} values for a {dim}-dimensional target")
    return row


def main(argv):
    del argv
    try:
        for name in ("epochs", "steps", "batch"):
            if FLAGS[name].value < 1:
                raise UsageError(f"--{name} must be a positive integer, got {FLAGS[name].value}")
        try:
            target = envs.make_target(FLAGS.target, **dict(configs.parse_kwargs(FLAGS.target_kwargs)))
        except (KeyError, TypeError, ValueError, configs.ConfigError) as err:
            raise UsageError(f"--target={FLAGS.target} with --target_kwargs={FLAGS.target_kwargs!r}: {err}") from None
        if hasattr(target, "sample_context"):
            raise UsageError(f"--target={FLAGS.target} is contextual; give one of its contexts' plain targets")
        mean = (_mean_from(FLAGS.mean_from, target.dim) if FLAGS.mean_from
                else _per_dim("mean", _floats("mean", FLAGS.mean), target.dim))
        cases = _cases(target.dim)
    except UsageError as err:
        print(f"surrogate_fit.py: error: {err}", file=sys.stderr)
        return 2
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}); target {FLAGS.target} "
          f"({FLAGS.target_kwargs}), policy mean {[round(float(v), 4) for v in mean]}, {FLAGS.epochs} epochs x "
          f"{FLAGS.steps} steps, batch {FLAGS.batch}", flush=True)
    rows = []
    for std, hidden, lr, inputs in cases:
        t0 = time.perf_counter()
        report = fit_report(target, mean, std, hidden=hidden, lr=lr, epochs=FLAGS.epochs, steps=FLAGS.steps,
                            batch=FLAGS.batch, seed=FLAGS.seed, inputs=inputs)
        rows.append(dict(std=[round(float(v), 4) for v in std], hidden=list(hidden), lr=lr, inputs=inputs,
                         wall_s=round(time.perf_counter() - t0, 1), **report))
        print(f"  std {[round(float(v), 4) for v in std[:2]]}, … hidden {hidden} lr {lr:g} inputs {inputs}: "
              f"MSE/var {report['mse_ratio']:.3f}, median cos {report['cos_median']:.3f}", flush=True)
    print("| policy std (first dims) | hidden | lr | inputs | MSE / var(r̂) | median cos(∇f, ∇r) | share cos > 0.5 |")
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        print(f"| {', '.join(f'{s:g}' for s in row['std'][:2])}, … | {'×'.join(map(str, row['hidden']))} | {row['lr']:g} | "
              f"{row['inputs']} | {row['mse_ratio']:.3f} | {row['cos_median']:.3f} | {row['cos_above_half']:.2f} |")
    if FLAGS.out:
        os.makedirs(os.path.dirname(os.path.abspath(FLAGS.out)), exist_ok=True)
        write_json(FLAGS.out, dict(device=jax.devices()[0].device_kind, backend=jax.default_backend(),
                                   host=platform.node(), date=time.strftime("%Y-%m-%d"), command=command_line(),
                                   target=FLAGS.target, target_kwargs=FLAGS.target_kwargs, mean=mean.tolist(),
                                   mean_from=FLAGS.mean_from,
                                   epochs=FLAGS.epochs, steps=FLAGS.steps, batch=FLAGS.batch, seed=FLAGS.seed,
                                   rows=rows), indent=1, sort_keys=False)
    return 0


def _define_flags() -> None:
    """The flags, defined only when the script runs (importing fit_report defines none)."""
    flags.DEFINE_string("target", "planar_vips", "target name (envs registry; its reward must be differentiable)")
    flags.DEFINE_string("target_kwargs", "n_links=10,goals=four", "target factory arguments as key=value pairs")
    flags.DEFINE_string("mean", "0", "policy mean per dimension (comma-separated; the last value repeats)")
    flags.DEFINE_string("std", "2.7,0.4;0.3,0.12", "policy standard deviations per dimension, one vector per case "
                        "(vectors separated by ';', values by ','; the last value repeats)")
    flags.DEFINE_string("hidden", "64,64", "surrogate hidden widths, one list per case (lists separated by ';')")
    flags.DEFINE_string("lr", "1e-3", "surrogate Adam learning rates (comma-separated), one per case")
    flags.DEFINE_string("inputs", "box", "the surrogate's input normalisation, one per case: box and/or batch "
                        "(comma-separated)")
    flags.DEFINE_string("mean_from", "", "FILE.npz:INDEX: the policy mean is row INDEX of the file's x "
                        "(instead of --mean)")
    flags.DEFINE_integer("epochs", 300, "epochs of the fit: fresh batches of the fixed policy")
    flags.DEFINE_integer("steps", 12, "Adam steps per epoch, I")
    flags.DEFINE_integer("batch", 500, "samples per epoch (and held-out samples), N")
    flags.DEFINE_integer("seed", 0, "seed of the surrogate's init and the batches")
    flags.DEFINE_string("out", "", "JSON record of the cases (default: none)")


if __name__ == "__main__":
    _define_flags()
    app.run(main)
