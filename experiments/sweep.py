"""Train a grid of seeds x numeric hyperparameters as one vmapped (and sharded) program.

    python -m experiments.sweep --preset=entropy_speed --seeds=0,1,2
    python -m experiments.sweep --preset=beta --time_scale=0.2          # 2,000 instead of 10,000 epochs
    python -m experiments.sweep --target=gmm --grid="beta=0.5,1;alpha_end=0.5,1" --seeds=0,1 --epochs=2000

Presets (experiments/configs.py, ``PRESETS``) reproduce the thesis comparisons:
``entropy_speed`` (Fig. 6.1), ``inner_iters`` (Fig. 6.2), ``spline_entropy_speed``
(Fig. 6.3), ``spline_inner_iters`` (Fig. 6.4), ``sparse_entropy_speed`` (Fig. 6.5),
``sparse_inner_iters`` (Fig. 6.7), ``beta`` (Fig. 6.8). A preset sets the base configuration and the grid; flags given on
the command line override its base. Every RunConfig flag of train.py is available.

The grid runs as ``vmap(run_chunk)`` over the stacked Hyper and keys; over several local
devices the grid axis is sharded (``flowps_jax.sweep``). Only traced hyperparameters can
vary (alpha_start, alpha_end, decay_epochs, beta, p_c, flow_lr, surrogate_lr,
inner_iters): the inner-iteration count is traced up to the static ``--inner_iters``, so a
sweep over it is one program too. Static settings (batch, network sizes, flow kind) need
one sweep per value.

Writes into ``--workdir`` (default ``runs/sweep_<preset or target>``): ``results.csv`` and
``results.md`` (final yardsticks per configuration), ``config_<g>.png`` (one figure per
configuration), ``metrics.jsonl`` (per chunk, one record per configuration), ``sweep.json``
(the configuration and grid) and orbax checkpoints of the stacked state; rerunning
resumes, like train.py.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from typing import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from experiments import configs
from experiments.train import _chunk_sizes, _write_json, read_jsonl
from flowps_jax import checkpoint as ckpt
from flowps_jax import plotting
from flowps_jax import sweep as sweep_lib

__all__ = ["sweep", "parse_grid", "preset_config", "write_table", "main"]

TABLE_KEYS = ("coverage", "coverage_of_hits", "precision", "emc", "mmd2", "forward_kl", "success_rate", "branch_share",
              "reward_mean", "entropy", "surrogate_mse", "buffer_fill")


def parse_grid(text: str | None) -> dict[str, list[float]]:
    """``"beta=0.5,1;alpha_end=0.5,1"`` -> {"beta": [0.5, 1.0], "alpha_end": [0.5, 1.0]}."""
    axes: dict[str, list[float]] = {}
    if not text:
        return axes
    for part in text.split(";"):
        if not part.strip():
            continue
        name, sep, values = part.partition("=")
        name = name.strip()
        if not sep or not name:
            raise configs.ConfigError(f"--grid entries must look like name=v1,v2; got {part!r}")
        try:
            axes[name] = [float(v) for v in values.split(",") if v.strip()]
        except ValueError:
            raise configs.ConfigError(f"--grid values of {name!r} must be numbers, got {values!r}") from None
        if not axes[name]:
            raise configs.ConfigError(f"--grid axis {name!r} has no values")
    return axes


def preset_config(name: str, cfg: configs.RunConfig, explicit: Sequence[str] = (), time_scale: float = 1.0):
    """(RunConfig, axes, zipped) of a preset: its base over ``cfg`` except the ``explicit`` fields.

    ``time_scale`` multiplies the preset's epochs and every decay_epochs (base, axes, zipped).
    """
    if name not in configs.PRESETS:
        raise configs.ConfigError(f"unknown preset {name!r}; choose one of {', '.join(configs.PRESETS)}")
    if not (np.isfinite(time_scale) and time_scale > 0):
        raise configs.ConfigError(f"--time_scale must be positive, got {time_scale!r}")
    p = configs.PRESETS[name]

    def scale(k, v):
        if k == "epochs":
            return max(1, int(round(v * time_scale)))
        if k == "decay_epochs":
            return float(round(v * time_scale))
        return v

    base = {k: scale(k, v) for k, v in p.base.items() if k not in explicit}
    axes = {k: [scale(k, v) for v in vs] for k, vs in p.axes.items()}
    zipped = [{k: scale(k, v) for k, v in z.items()} for z in p.zipped]
    return configs.validate(cfg.replace(**base)), axes, zipped


def _format(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_table(rows: Sequence[Mapping[str, float]], columns: Sequence[str], csv_path: str, md_path: str) -> None:
    """The rows as CSV and as a Markdown table, columns in the given order."""
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c, "") for c in columns})
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_format(r.get(c, "")) for c in columns) + " |")
    with open(md_path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def _check_labels(cfg: configs.RunConfig, labels) -> None:
    """Range checks of every grid configuration, before anything is compiled.

    ``inner_iters`` in a grid is the traced ``Hyper.inner_iters``: an integer in
    1..cfg.inner_iters (the static maximum the program is built for).
    """
    for label in labels:
        values = {k: v for k, v in label.items() if k not in ("seed", "inner_iters")}
        try:
            configs.validate(cfg.replace(**values))
        except configs.ConfigError as err:
            raise configs.ConfigError(f"grid configuration {label}: {err}") from None
        if "inner_iters" in label:
            v = label["inner_iters"]
            if v != int(v) or not 1 <= v <= cfg.inner_iters:
                raise configs.ConfigError(f"grid inner_iters={v:g} must be an integer in 1..--inner_iters="
                                          f"{cfg.inner_iters} (the static maximum)")


def _saved_record(saved):
    """A stored sweep record with RunConfig fields added since it was written at their defaults."""
    saved = dict(saved)
    grid = saved.pop("grid", None)
    out = configs.saved_identity(saved)
    if grid is not None:
        out["grid"] = grid
    return out


def _open_sweep(workdir, record, runner, keys, hypers, keep):
    """Returns (checkpointer, states, epoch): resumed from the latest checkpoint, or fresh."""
    path = os.path.join(workdir, "sweep.json")
    if os.path.exists(path):
        with open(path) as fh:
            ckpt.check_config(_saved_record(json.load(fh)), record, ignore=configs.RUN_CONTROL,
                              where=f"work directory {workdir}")
    abstract = jax.eval_shape(runner.init, keys, hypers)
    step = ckpt.latest_step(workdir) if os.path.isdir(workdir) else None
    if step is not None:
        with ckpt.Checkpointer(workdir, read_only=True) as reader:
            ckpt.check_config(_saved_record(reader.restore_config(step)), record, ignore=configs.RUN_CONTROL,
                              where=f"work directory {workdir}")
            states, _ = reader.restore(abstract, step)
        return ckpt.Checkpointer(workdir, max_to_keep=keep), runner.place(states), step
    os.makedirs(workdir, exist_ok=True)
    _write_json(path, record)
    return ckpt.Checkpointer(workdir, max_to_keep=keep), runner.init(keys, hypers), 0


def sweep(cfg: configs.RunConfig, workdir: str, *, seeds: Sequence[int] = (0,),
          axes: Mapping[str, Sequence[float]] | None = None, zipped: Sequence[Mapping[str, float]] | None = None,
          devices: Sequence[jax.Device] | None = None, figures: bool = True, progress: bool = True,
          log: Callable[[str], None] = print, return_states: bool = False):
    """Trains the grid seeds x axes (x zipped) over ``cfg`` and returns one row per configuration.

    Each row holds the configuration's label (seed and swept values) and its final
    yardsticks; with ``return_states`` the result is (rows, final stacked states
    without the padding). Raises ConfigError for a bad grid or configuration and
    ConfigMismatchError / CheckpointError for a bad work directory.
    """
    from tqdm import tqdm

    cfg = configs.validate(cfg)
    built = configs.build(cfg)
    try:
        grid = sweep_lib.make_grid(built.hyper, seeds, axes, zipped=zipped)
    except ValueError as err:
        raise configs.ConfigError(str(err)) from None
    _check_labels(cfg, grid.labels)
    runner = sweep_lib.make_grid_runner(built.trainer, devices)
    keys, hypers, n = runner.prepare(grid.keys(), grid.hypers)
    record = dict(cfg.to_dict(), grid=[dict(l) for l in grid.labels])
    manager, states, start = _open_sweep(workdir, record, runner, keys, hypers, cfg.keep_checkpoints)
    jsonl = os.path.join(workdir, "metrics.jsonl")
    records = [r for r in read_jsonl(jsonl) if r.get("epoch", 0) <= start]
    with open(jsonl, "w") as fh:
        fh.writelines(json.dumps(r, sort_keys=True) + "\n" for r in records)
    if start:
        log(f"resuming sweep {workdir} from epoch {start}")
    log(f"sweep of {grid.size} configurations ({runner.num_devices} device(s), padded to "
        f"{jax.tree.leaves(hypers)[0].shape[0]})")

    t0 = time.time()
    epoch = start
    bar = tqdm(total=cfg.epochs, initial=start, disable=not progress, dynamic_ncols=True, file=sys.stderr,
               desc=f"sweep x{grid.size}", unit="ep")
    with manager, open(jsonl, "a") as out:
        for size, at_boundary in _chunk_sizes(start, cfg.epochs, cfg.chunk, cfg.checkpoint_every):
            states, metrics = runner.run_chunk(states, size)
            epoch += size
            metrics = jax.device_get(metrics)
            for g in range(n):
                m = {k: float(np.nanmean(np.where(np.isfinite(v[g]), v[g], np.nan))) if np.isfinite(v[g]).any()
                     else float(np.mean(v[g])) for k, v in metrics.items() if k != "epoch"}
                out.write(json.dumps(dict(m, config=g, epoch=epoch), sort_keys=True) + "\n")
            out.flush()
            if at_boundary:
                manager.save(epoch, states, record)
            bar.update(size)
            bar.set_postfix(reward=f"{float(np.mean(metrics['reward_mean'][:n])):.3g}", refresh=False)
    bar.close()
    wall = time.time() - t0

    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(states.key)
    final = jax.device_get(runner.evaluate(states, eval_keys, cfg.eval_samples))
    rows = []
    for g, label in enumerate(grid.labels):
        row = dict(config=g, **label)
        row.update({k: np.asarray(v[g], np.float64).tolist() for k, v in final.items()})  # counts: lists
        rows.append(row)
    swept = [k for k in grid.labels[0] if k != "seed"]
    columns = ["config", "seed", *swept, *[k for k in TABLE_KEYS if k in final]]
    write_table(rows, columns, os.path.join(workdir, "results.csv"), os.path.join(workdir, "results.md"))
    _write_json(os.path.join(workdir, "results.json"), dict(rows=rows, wall_s=round(wall, 2), epochs=cfg.epochs))
    if figures:
        _figures(workdir, cfg, built, states, grid, n)
    log(f"{workdir}: {grid.size} configurations, {epoch} epochs in {wall:.1f} s; results.md:")
    with open(os.path.join(workdir, "results.md")) as fh:
        log(fh.read().rstrip())
    if return_states:
        return rows, jax.tree.map(lambda x: x[:n], jax.device_get(states))
    return rows


def _figures(workdir, cfg, built, states, grid, n) -> None:
    flow = built.flow
    sample = jax.jit(flow.sample_and_log_prob, static_argnums=2)
    log_prob = jax.jit(flow.log_prob)
    host = jax.device_get(states)  # numpy leaves: per-configuration slices compile nothing
    for g in range(n):
        state = jax.tree.map(lambda x: x[g], host)
        params = state.flow_params
        x, _ = sample(params, jax.random.fold_in(state.key, 2), cfg.plot_samples)
        label = ", ".join(f"{k}={v:g}" for k, v in grid.labels[g].items())
        alpha = float(np.asarray(state.hyper.alpha_end))
        plotting.plot_policy(built.target, lambda y, p=params: np.asarray(log_prob(p, jnp.asarray(y))),
                             np.asarray(x), os.path.join(workdir, f"config_{g}.png"), alpha=alpha,
                             suptitle=f"config {g}: {label}")


def main(argv) -> int:
    from absl import flags, logging

    logging.set_verbosity(logging.WARNING)
    if len(argv) > 1:
        print(f"sweep.py: error: unexpected arguments {argv[1:]}", file=sys.stderr)
        return 2
    fv = flags.FLAGS
    try:
        cfg = configs.from_flags(fv)
        axes, zipped = parse_grid(fv.grid), None
        if fv.preset:
            explicit = [name for name in cfg.to_dict() if name in fv and fv[name].present]
            cfg, p_axes, zipped = preset_config(fv.preset, cfg, explicit, fv.time_scale)
            axes = {**p_axes, **axes}
        try:
            seeds = [int(s) for s in fv.seeds.split(",") if s.strip()]
        except ValueError:
            raise configs.ConfigError(f"--seeds must be comma-separated integers, got {fv.seeds!r}") from None
        devices = None
        if fv.num_devices:
            if fv.num_devices < 1 or fv.num_devices > len(jax.local_devices()):
                raise configs.ConfigError(f"--num_devices must be in 1..{len(jax.local_devices())}, "
                                          f"got {fv.num_devices}")
            devices = jax.local_devices()[:fv.num_devices]
        workdir = fv.workdir or os.path.join("runs", f"sweep_{fv.preset or cfg.target}")
        sweep(cfg, workdir, seeds=seeds, axes=axes, zipped=zipped, devices=devices, figures=fv.figures,
              progress=fv.progress)
    except configs.ConfigError as err:
        print(f"sweep.py: error: {err}", file=sys.stderr)
        return 2
    except ckpt.CheckpointError as err:
        print(f"sweep.py: error: {err}", file=sys.stderr)
        return 1
    return 0


def _define_flags() -> None:
    from absl import flags

    configs.define_flags()
    flags.adopt_module_key_flags(configs)
    flags.DEFINE_string("preset", None, f"thesis comparison: {', '.join(configs.PRESETS)}")
    flags.DEFINE_string("grid", None, "extra grid axes, e.g. 'beta=0.5,1;alpha_end=0.5,1' (Hyper fields)")
    flags.DEFINE_string("seeds", "0", "comma-separated seeds")
    flags.DEFINE_float("time_scale", 1.0, "multiplies a preset's epochs and decay_epochs (quick looks)")
    flags.DEFINE_integer("num_devices", 0, "devices to shard over (0: all local devices)")
    flags.DEFINE_boolean("figures", True, "write one figure per configuration")
    flags.DEFINE_string("workdir", None, "work directory (default runs/sweep_<preset or target>)")
    flags.DEFINE_boolean("progress", True, "show a progress bar")


if __name__ == "__main__":
    from absl import app

    _define_flags()
    app.run(main)
