"""Train a flow policy on a black-box target (thesis Algorithm 1, §4.5).

    python -m experiments.train                      # the README main job (gmm, < 5 min on 2 cores)
    python -m experiments.train --target=planar --target_kwargs=n_links=7,prior=True \\
        --epochs=10000 --decay_epochs=2000 --alpha_start=1.0 --workdir=runs/planar7

The flag defaults are the main job (``configs.MAIN_JOB`` over RunConfig's plain
settings): gmm, an rq_spline flow (8 coupling layers, 16 bins, width 64) pre-trained for
500 steps on the uniform over the box, batch 500, 12 inner iterations on a 128x128
surrogate, α 0.9 -> 0.5 over 400 epochs, then β = 20 with tempered importance weights
and duplicate radius 0.01, σ undone in the loss, 1,000 epochs. Another ``--target`` (or
``--nomain_job``) starts from RunConfig's plain defaults instead (METHOD's importance
weights, a 4-layer flow, β = 1, batch 2,000, 2,500 epochs); ``--main_job`` puts the main
job's values under any target.

Writes into ``--workdir`` (default ``runs/<target>_default``):

* ``config.json``   the run's configuration (also stored with every checkpoint);
* ``checkpoints/``  orbax checkpoints of the whole training state, every
  ``--checkpoint_every`` epochs and at the end;
* ``metrics.jsonl`` one line per chunk of ``--chunk`` epochs: the chunk's mean of every
  per-epoch metric of the trainer, with ``epoch`` = epochs done;
* ``metrics.json``  the final yardsticks (``Trainer.evaluate``) and run totals;
* ``policy.png``    target and policy side by side (a contextual target such as gmm_rot:
  ``policy_c0.png`` ... at three of its held-out contexts); ``curves.png`` training curves.

A contextual target (``--target=gmm_rot``) trains the conditional flow p(x | c); its
``metrics.json`` holds the yardsticks averaged over the target's held-out contexts, the
worst context's (``coverage_min``, ``precision_min``) and the per-context values.

Rerunning on the same work directory resumes from the latest checkpoint (a run killed
and resumed ends bitwise equal to an uninterrupted one: every epoch's key comes from
the state). A work directory holding a run of another configuration, a corrupted
checkpoint or bad flags stop the script with a one-line error (exit code 2 for bad
flags, 1 for a bad work directory) before anything is written.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import envs
from experiments import configs
from experiments.records import read_jsonl, write_json
from flowps_jax import checkpoint as ckpt

__all__ = ["train", "default_workdir", "flags_config", "plot_context", "main"]


def default_workdir(cfg: configs.RunConfig) -> str:
    return os.path.join("runs", f"{cfg.target}_default")


def _keep_records_upto(path: str, epoch: int) -> None:
    """Drops the metrics.jsonl records past ``epoch`` (those of chunks after the last checkpoint)."""
    records = [r for r in read_jsonl(path) if r.get("epoch", 0) <= epoch]
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        for r in records:
            fh.write(json.dumps(r, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _scalars(tree) -> dict:
    """Floats, and lists for the array entries (a mixture's assignment_counts)."""
    return {k: np.asarray(v, np.float64).tolist() for k, v in tree.items()}


def _chunk_record(metrics: dict, epoch: int) -> dict:
    """Mean over the chunk's epochs of every per-epoch metric (non-finite maxima ignored)."""
    out = {}
    for k, v in metrics.items():
        if k == "epoch":
            continue
        v = np.asarray(v, np.float64)
        finite = v[np.isfinite(v)]
        out[k] = float(finite.mean()) if finite.size else float(v.mean())
    out["epoch"] = int(epoch)
    return out


def _open_run(workdir: str, cfg: configs.RunConfig, built: configs.Built):
    """Checks the work directory and returns (checkpointer, state, epoch, resumed).

    Raises ConfigMismatchError / CheckpointError before writing anything.
    """
    identity = cfg.identity()
    config_path = os.path.join(workdir, "config.json")
    if os.path.exists(config_path):
        try:
            with open(config_path) as fh:
                saved = json.load(fh)
        except (OSError, json.JSONDecodeError) as err:
            raise ckpt.CheckpointError(f"{config_path} is unreadable ({type(err).__name__})") from None
        ckpt.check_config(configs.saved_identity(saved), identity, ignore=configs.RUN_CONTROL,
                          where=f"work directory {workdir}")
    key = jax.random.key(cfg.seed)
    abstract = jax.eval_shape(built.trainer.init, key, built.hyper)
    step = ckpt.latest_step(workdir) if os.path.isdir(workdir) else None
    if step is not None:
        with ckpt.Checkpointer(workdir, read_only=True) as reader:
            saved = reader.restore_config(step)
            ckpt.check_config(configs.saved_identity(saved), identity, ignore=configs.RUN_CONTROL,
                              where=f"work directory {workdir}")
            state, _ = reader.restore(abstract, step)
        if int(state.epoch) != step:
            raise ckpt.CheckpointError(f"checkpoint {step} in {workdir} holds epoch {int(state.epoch)}")
        os.makedirs(workdir, exist_ok=True)
        manager = ckpt.Checkpointer(workdir, max_to_keep=cfg.keep_checkpoints)
        return manager, state, step, True
    os.makedirs(workdir, exist_ok=True)
    write_json(config_path, identity)
    manager = ckpt.Checkpointer(workdir, max_to_keep=cfg.keep_checkpoints)
    state = jax.jit(built.trainer.init)(key, built.hyper)
    return manager, state, 0, False


def _chunk_sizes(start: int, total: int, chunk: int, every: int):
    """Chunk lengths from ``start`` to ``total``: at most ``chunk``, never across a checkpoint."""
    epoch = start
    while epoch < total:
        boundary = min(total, (epoch // every + 1) * every)
        n = min(chunk, boundary - epoch)
        yield n, epoch + n in (boundary, total)
        epoch += n


def finish(workdir: str, cfg: configs.RunConfig, built: configs.Built, state, *, wall_s: float | None = None) -> dict:
    """Final yardsticks (metrics.json) and figures (policy.png, curves.png) of a state."""
    from flowps_jax import plotting  # matplotlib only when a figure is drawn
    trainer, flow, target = built.trainer, built.flow, built.target
    eval_key = jax.random.fold_in(state.key, 1)
    plot_key = jax.random.fold_in(state.key, 2)
    final = _scalars(jax.jit(trainer.evaluate, static_argnums=2)(state, eval_key, cfg.eval_samples))
    final.update(epoch=int(state.epoch), num_evaluations=int(state.num_evaluations),
                 nonfinite_total=int(state.nonfinite_total), skipped_updates=int(state.skipped_updates))
    if wall_s is not None:
        final["wall_s"] = round(float(wall_s), 2)
    write_json(os.path.join(workdir, "metrics.json"), final)

    params = state.flow_params
    alpha = float(cfg.alpha_end)
    if envs.is_contextual(target):
        contexts = np.asarray(target.eval_contexts)
        for j, i in enumerate(np.linspace(0, len(contexts) - 1, min(3, len(contexts))).astype(int)):
            plot_context(built, params, contexts[i], plot_key, cfg.plot_samples, os.path.join(workdir, f"policy_c{j}.png"),
                         alpha=alpha, suptitle=f"{cfg.target}, {cfg.flow}, epoch {int(state.epoch)}")
    else:
        x, _ = jax.jit(flow.sample_and_log_prob, static_argnums=2)(params, plot_key, cfg.plot_samples)
        log_p = jax.jit(flow.log_prob)
        plotting.plot_policy(target, lambda y: np.asarray(log_p(params, jnp.asarray(y))), np.asarray(x),
                             os.path.join(workdir, "policy.png"), alpha=alpha,
                             suptitle=f"{cfg.target}, {cfg.flow}, epoch {int(state.epoch)}")
    records = read_jsonl(os.path.join(workdir, "metrics.jsonl"))
    if records:
        keys = [k for k in ("reward_mean", "loss", "entropy", "alpha", "surrogate_mse", "buffer_fill")
                if k in records[-1]]
        plotting.plot_training_curves(records, os.path.join(workdir, "curves.png"), keys=keys,
                                      suptitle=f"{cfg.target}, {cfg.flow}")
    return final


def plot_context(built: configs.Built, params, context, key, num: int, path: str, *, alpha: float,
                 suptitle: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Samples (num, D) of p(. | c) at one context c (C,) of a contextual target, their log p,
    and the figure of the target's tempered density at c beside the policy's (``path``)."""
    from flowps_jax import plotting

    target, flow = built.target, built.flow
    c = np.asarray(context, np.float32).reshape(target.context_dim)
    e = jnp.asarray(target.features(jnp.asarray(c)[None])[0])
    x, log_p = jax.jit(flow.sample_and_log_prob, static_argnums=2)(params, key, num, context=e)
    lp = jax.jit(lambda y: flow.log_prob(params, y, context=e))
    shown = ", ".join(f"{v:.3f}" for v in c)
    plotting.plot_policy(target.at(c), lambda y: np.asarray(lp(jnp.asarray(y))), np.asarray(x), path,
                         alpha=alpha, suptitle=f"{suptitle}; context c = ({shown})")
    return np.asarray(x), np.asarray(log_p)


def train(cfg: configs.RunConfig, workdir: str | None = None, *, progress: bool = True,
          log: Callable[[str], None] = print) -> dict:
    """Trains (or resumes) the run ``cfg`` in ``workdir`` and returns the final metrics.

    Raises ConfigError for an invalid configuration, ConfigMismatchError when the work
    directory holds another run, CheckpointError for a missing or corrupted checkpoint.
    """
    from tqdm import tqdm

    cfg = configs.validate(cfg)
    workdir = workdir or default_workdir(cfg)
    built = configs.build(cfg)
    manager, state, start, resumed = _open_run(workdir, cfg, built)
    jsonl = os.path.join(workdir, "metrics.jsonl")
    if start >= cfg.epochs:
        manager.close()
        done = os.path.join(workdir, "metrics.json")
        if os.path.exists(done):
            log(f"{workdir} is complete at epoch {start}")
            with open(done) as fh:
                return json.load(fh)
        return finish(workdir, cfg, built, state)
    _keep_records_upto(jsonl, start)
    if resumed:
        log(f"resuming {workdir} from epoch {start}")

    run_chunk = jax.jit(built.trainer.run_chunk, static_argnums=1, donate_argnums=0)
    t0 = time.time()
    bar = tqdm(total=cfg.epochs, initial=start, disable=not progress, dynamic_ncols=True, file=sys.stderr,
               desc=cfg.target, unit="ep")
    epoch = start
    with manager, open(jsonl, "a") as out:
        for n, at_boundary in _chunk_sizes(start, cfg.epochs, cfg.chunk, cfg.checkpoint_every):
            state, metrics = run_chunk(state, n)
            epoch += n
            record = _chunk_record(jax.device_get(metrics), epoch)
            record["wall_s"] = round(time.time() - t0, 2)
            out.write(json.dumps(record, sort_keys=True) + "\n")
            out.flush()
            if at_boundary:
                manager.save(epoch, state, cfg.to_dict())
            bar.update(n)
            bar.set_postfix(reward=f"{record['reward_mean']:.3g}", loss=f"{record['loss']:.3g}",
                            alpha=f"{record['alpha']:.3f}", buffer=int(record["buffer_fill"]), refresh=False)
    bar.close()
    final = finish(workdir, cfg, built, state, wall_s=time.time() - t0)
    log(f"{workdir}: epoch {final['epoch']}: " + ", ".join(
        f"{k}={final[k]:.4g}" for k in ("coverage", "coverage_min", "coverage_of_hits", "precision", "precision_min",
                                         "emc", "mmd2", "forward_kl",
                                         "success_rate", "reward_mean", "entropy") if k in final))
    return final


def flags_config(fv) -> configs.RunConfig:
    """The RunConfig of the parsed flags: over the main job's values, or over RunConfig's plain
    defaults (a flag given on the command line wins either way).

    The main job's values apply when ``--main_job`` is given, or when it is not given and the
    target is the main job's (gmm); any other target starts from the plain defaults, so a
    command such as ``--target=planar ...`` means what it meant before the main job was tuned.
    """
    use_main = fv.main_job if fv["main_job"].present else fv.target == configs.main_job().target
    plain = {} if use_main else {
        f.name: f.default for f in dataclasses.fields(configs.RunConfig)
        if f.name in configs.MAIN_JOB and not fv[f.name].present}
    return configs.from_flags(fv, **plain)


def main(argv) -> int:
    from absl import flags, logging

    logging.set_verbosity(logging.WARNING)  # orbax logs every save at INFO

    if len(argv) > 1:
        print(f"train.py: error: unexpected arguments {argv[1:]}", file=sys.stderr)
        return 2
    fv = flags.FLAGS
    try:
        cfg = flags_config(fv)
        train(cfg, fv.workdir or default_workdir(cfg), progress=fv.progress)
    except configs.ConfigError as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 2
    except ckpt.CheckpointError as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 1
    return 0


def _define_flags(flag_values=None) -> None:
    """The script's flags in ``flag_values`` (default absl's global FLAGS): RunConfig's, at the main job."""
    from absl import flags

    fv = flag_values if flag_values is not None else flags.FLAGS
    configs.define_flags(fv, defaults=configs.MAIN_JOB)
    flags.adopt_module_key_flags(configs, flag_values=fv)  # --helpshort lists the RunConfig flags too
    flags.DEFINE_string("workdir", None, "work directory (default runs/<target>_default)", flag_values=fv)
    flags.DEFINE_boolean("progress", True, "show a progress bar", flag_values=fv)
    flags.DEFINE_boolean("main_job", True, "flags not given take the README main job's values (configs.MAIN_JOB); "
                         "default: on for the main job's target (gmm), off for any other; "
                         "--nomain_job: RunConfig's plain defaults", flag_values=fv)


if __name__ == "__main__":
    from absl import app

    _define_flags()
    app.run(main)
