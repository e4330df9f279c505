"""Train a grid of seeds x numeric hyperparameters as one vmapped (and sharded) program.

    python -m experiments.sweep --preset=entropy_speed --seeds=0,1,2
    python -m experiments.sweep --preset=beta --time_scale=0.2          # 2,000 instead of 10,000 epochs
    python -m experiments.sweep --target=gmm --grid="beta=0.5,1;alpha_end=0.5,1" --seeds=0,1 --epochs=2000
    python -m experiments.sweep --target=grasp7 --seeds=0,1,2,3 --epochs=10000 --alpha_start=1.0 \
        --decay_epochs=2000 --pretrain_steps=1000 --workdir=runs/grasp7 --stop_after_s=510   # rerun to go on
    python -m experiments.sweep --workdir=runs/grasp7 --export=2   # its seed 2 as a work directory for sample.py
    python -m experiments.sweep --target=grasp7 ... --epochs=11000 --grid=alpha_end=0.5,0.2 \
        --init_from=runs/grasp7 --workdir=runs/grasp7_late   # 1,000 more epochs, unchanged and at alpha 0.2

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

Every grid value is range-checked before anything is traced (``train.check_hyper``, the
rules of a single run): a bad one is a one-line error naming the field, the value and the
grid index (exit code 2).

Writes into ``--workdir`` (default ``runs/sweep_<preset or target>``): ``results.csv`` and
``results.md`` (final yardsticks per configuration), ``config_<g>.png`` (one figure per
configuration), ``metrics.jsonl`` (per chunk, one record per configuration, with
``wall_s`` the training wall clock summed over all commands), ``sweep.json`` (the
configuration and grid) and orbax checkpoints of the stacked state (without the padding,
so a run may resume on another number of devices); rerunning resumes, like train.py.

Grasp targets (grasp3, grasp7; MJX or, with ``--target_kwargs=backend='mujoco'``, plain
MuJoCo behind ``jax.pure_callback``, whose batches of all configurations reach MuJoCo as
one flat batch) train like any other: each configuration still simulates ``--batch``
attempts per epoch, so 4 seeds at 2,000 are 8,000 attempts per vmapped step. Their final
yardsticks per configuration are the simulator's success rate of ``--eval_samples`` fresh
policy samples and the number of yaw modes among the successes (``target.evaluate``), and,
for any target with a success criterion (grasps, planar), the top ``--top_k`` of another
``--eval_samples`` samples ranked by the surrogate s·f(x), each re-tried ``--retries``
times under pose noise (``experiments.sample.retry_success``): ``top_k_retry_success``
(the mean re-try success) and ``top_k_all_retries`` (the share of top samples that
succeed in every re-try).

Long runs across commands of limited length: ``--stop_after_s=S`` stops at the first chunk
boundary after which the next chunk (predicted from the chunks so far, compiles and
checkpoint writes included) would end later than S seconds after the script started; it
writes a checkpoint there and exits 0 without the final yardsticks. Rerunning the same
command resumes from that checkpoint; the resumed trajectory is the uninterrupted one
(every epoch's key comes from the state, and the chunk lengths depend only on the epoch).
``--export=G`` writes configuration G of the latest checkpoint as a train.py work
directory (``--export_dir``, default ``<workdir>/config_<G>``), which
``experiments.sample`` re-evaluates, ranks and renders (``--simulator=mujoco``) and
train.py can continue.

``--init_from=DIR`` starts a new work directory from the latest checkpoint of the sweep in
DIR instead of a fresh initialisation (no pre-training): each configuration takes the state
of DIR's configuration with its seed (and its values of any axis both grids sweep), keeps
its own hyperparameters and trains on from DIR's epoch to ``--epochs``. Changes tried late
in a long run are so compared with the unchanged run in one program on the same seeds:
``--grid=alpha_end=0.5,0.2`` with DIR's α 0.5 keeps one configuration per seed on DIR's
exact trajectory beside the changed one (same state, same key). Static settings may
differ from DIR's as long as the state has the same shapes (a reward's shaping, say).
Rerunning the same command resumes the new directory as usual.
"""

from __future__ import annotations

import csv
import functools
import json
import os
import sys
import time
from typing import Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from experiments import configs
from experiments import sample as sample_lib
from experiments.records import read_jsonl, write_json
from experiments.train import _chunk_sizes
from flowps_jax import checkpoint as ckpt
from flowps_jax import plotting
from flowps_jax import sweep as sweep_lib

__all__ = ["sweep", "export_config", "parse_grid", "preset_config", "write_table", "main"]

TABLE_KEYS = ("coverage", "coverage_of_hits", "precision", "emc", "mmd2", "forward_kl", "success_rate",
              "near_goal_share", "goals_covered", "tip_distance_median", "mmd2_ref_ref",
              "branch_share", "num_yaw_modes", "top_k_retry_success", "top_k_all_retries", "mean_lift",
              "reward_mean", "entropy", "surrogate_mse", "buffer_fill")

# the moment the script started: --stop_after_s counts from here
_STARTED = time.monotonic()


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
    """The one grid rule that needs the static configuration, before anything is compiled.

    ``inner_iters`` in a grid is the traced ``Hyper.inner_iters``: an integer in
    1..cfg.inner_iters (the static maximum the program is built for). The ranges of the
    other fields are ``train.check_hyper``'s, applied by ``sweep.make_grid``.
    """
    for g, label in enumerate(labels):
        v = label.get("inner_iters")
        if v is not None and not (np.isfinite(v) and v == int(v) and 1 <= v <= cfg.inner_iters):
            raise configs.ConfigError(f"grid inner_iters={v:g} at grid index {g} must be an integer in "
                                      f"1..--inner_iters={cfg.inner_iters} (the static maximum)")


# keys of a sweep record besides the RunConfig fields: the grid's labels and, for a sweep that
# started from another one's checkpoint (--init_from), its work directory and epoch
_RECORD_EXTRAS = ("grid", "init_from", "init_epoch")


def _saved_record(saved):
    """A stored sweep record with RunConfig fields added since it was written at their defaults."""
    saved = dict(saved)
    extras = {k: saved.pop(k) for k in _RECORD_EXTRAS if k in saved}
    out = configs.saved_identity(saved)
    out.update(extras)
    return out


def _stacked_abstract(trainer, keys, hypers):
    """Shapes and dtypes of the stacked (unpadded) state of the grid (keys, hypers)."""
    return jax.eval_shape(jax.vmap(trainer.init), keys, hypers)


def _states_from(source, epochs, labels, runner, hypers, n):
    """(unpadded states, epoch): every configuration of ``labels`` from the latest checkpoint in ``source``.

    Configuration g takes the whole state (flow, surrogate, buffer, optimiser states, key,
    epoch and counters) of the one configuration of the sweep in ``source`` whose label
    agrees with ``labels[g]`` on every key both have (the seed, and any axis both sweep),
    and this sweep's hyperparameters ``hypers[g]``: a configuration whose hyperparameters
    equal its source's goes on exactly as the source would have. Raises CheckpointError
    for a bad ``source`` or a state of another shape, ConfigError for a configuration with
    no single source or ``epochs`` not beyond the source's epoch.
    """
    path = os.path.join(source, "sweep.json")
    if not os.path.exists(path):
        raise ckpt.CheckpointError(f"--init_from {source}: no sweep there (no sweep.json)")
    with open(path) as fh:
        src_labels = json.load(fh).get("grid") or []
    index = []
    for g, label in enumerate(labels):
        match = [i for i, s in enumerate(src_labels) if all(s[k] == label[k] for k in set(s) & set(label))]
        if len(match) != 1:
            text = ", ".join(f"{k}={v:g}" for k, v in label.items())
            what = "no configuration there matches" if not match else f"configurations {match} there all match"
            hint = "" if not match else "; sweep the axes that tell them apart"
            raise configs.ConfigError(f"--init_from {source}: {what} configuration {g} ({text}){hint}")
        index.append(match[0])
    with ckpt.Checkpointer(source, read_only=True) as reader:
        step = reader.latest_step()
        if step is None:
            raise ckpt.CheckpointError(f"--init_from {source}: no checkpoint there")
        if epochs <= step:
            raise configs.ConfigError(f"--epochs={epochs} must exceed the epoch {step} of --init_from {source}")
        m = len(src_labels)
        keys = jax.vmap(jax.random.key)(jnp.arange(m, dtype=jnp.uint32))
        one = sweep_lib.take(runner.unpad(hypers, 1), 0)
        abstract = _stacked_abstract(runner.trainer, keys, sweep_lib.stack_trees([one] * m))
        states, _ = reader.restore(abstract, step)
    states = sweep_lib.take(states, np.asarray(index))
    return states.replace(hyper=jax.device_get(runner.unpad(hypers, n))), step


def _open_sweep(workdir, record, runner, keys, hypers, n, keep, init_from=None, epochs=None):
    """Returns (checkpointer, padded and placed states, epoch): resumed from the latest checkpoint, or fresh
    (or, with ``init_from``, from the latest checkpoint of that sweep; see ``_states_from``).

    Checkpoints hold the n configurations without the padding; ``keys``, ``hypers`` are padded.
    ``record`` gains the ``init_epoch`` of a fresh ``init_from`` start.
    """
    path = os.path.join(workdir, "sweep.json")
    where = f"work directory {workdir}"
    ignore = (*configs.RUN_CONTROL, "init_epoch")
    if os.path.exists(path):
        with open(path) as fh:
            ckpt.check_config(_saved_record(json.load(fh)), record, ignore=ignore, where=where)
    step = ckpt.latest_step(workdir) if os.path.isdir(workdir) else None
    if step is not None:
        abstract = _stacked_abstract(runner.trainer, *runner.unpad((keys, hypers), n))
        with ckpt.Checkpointer(workdir, read_only=True) as reader:
            ckpt.check_config(_saved_record(reader.restore_config(step)), record, ignore=ignore, where=where)
            states, _ = reader.restore(abstract, step)
        states, _ = sweep_lib.pad_to_multiple(states, runner.num_devices)
        return ckpt.Checkpointer(workdir, max_to_keep=keep), runner.place(states), step
    if init_from is not None:
        states, start = _states_from(init_from, epochs, record["grid"], runner, hypers, n)
        record["init_epoch"] = start
        states, _ = sweep_lib.pad_to_multiple(states, runner.num_devices)
        states = runner.place(states)
    else:
        states, start = runner.init(keys, hypers), 0
    os.makedirs(workdir, exist_ok=True)
    write_json(path, record)
    return ckpt.Checkpointer(workdir, max_to_keep=keep), states, start


class _Budget:
    """Predicts the seconds of the next chunk, to stop before ``deadline`` (a time.monotonic()).

    A chunk length run before costs its last time; a new length also pays a compile,
    estimated as the largest excess of a first run over the warm rate (before any warm
    chunk: the whole first chunk). Checkpoint writes are reserved twice (the next
    chunk's and the one written when stopping).
    """

    def __init__(self, deadline: float | None):
        self.deadline = deadline
        self.first: dict[int, float] = {}
        self.rate: float | None = None
        self.save_s = 0.0

    def chunk(self, size: int, seconds: float) -> None:
        if size in self.first:
            self.rate = seconds / size
        else:
            self.first[size] = seconds

    def saved(self, seconds: float) -> None:
        self.save_s = max(self.save_s, seconds)

    def predict(self, size: int) -> float:
        if self.rate is None:
            (n0, s0), = list(self.first.items())[:1] or [(size, 0.0)]
            return s0 * max(1.0, size / n0)
        compile_s = max([s - self.rate * n for n, s in self.first.items()] + [0.0])
        return self.rate * size + (0.0 if size in self.first else compile_s)

    def should_stop(self, next_size: int, now: float) -> bool:
        return self.deadline is not None and now + self.predict(next_size) + 2 * self.save_s > self.deadline

    def seconds_per_epoch(self) -> float | None:
        return self.rate


def sweep(cfg: configs.RunConfig, workdir: str, *, seeds: Sequence[int] = (0,),
          axes: Mapping[str, Sequence[float]] | None = None, zipped: Sequence[Mapping[str, float]] | None = None,
          devices: Sequence[jax.Device] | None = None, figures: bool = True, progress: bool = True,
          top_k: int = 25, retries: int = 10, retry_noise: float = 0.01, deadline: float | None = None,
          init_from: str | None = None, log: Callable[[str], None] = print, return_states: bool = False):
    """Trains the grid seeds x axes (x zipped) over ``cfg`` and returns one row per configuration.

    Each row holds the configuration's label (seed and swept values) and its final
    yardsticks (with ``top_k`` > 0, on a target with a success criterion, also the
    re-tried top-k by surrogate; see the module docstring). ``deadline`` (a
    ``time.monotonic()`` value) stops the run at a chunk boundary with a checkpoint
    before it; the result is then None (the run is not finished; rerun to resume). With
    ``init_from`` (another sweep's work directory) a fresh ``workdir`` starts from that sweep's
    latest checkpoint instead of a new initialisation (``_states_from``: each configuration
    takes the state of the source configuration with its seed, keeps its own
    hyperparameters, and trains on from the source's epoch to ``cfg.epochs``). With
    ``return_states`` the result is (rows or None, stacked states without the padding).
    Raises ConfigError for a bad grid or configuration and ConfigMismatchError /
    CheckpointError for a bad work directory.
    """
    from tqdm import tqdm

    cfg = configs.validate(cfg)
    for name, v in (("top_k", top_k), ("retries", retries)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (0 if name == "top_k" else 1):
            raise configs.ConfigError(f"--{name} must be an integer >= {0 if name == 'top_k' else 1}, got {v!r}")
    if top_k > cfg.eval_samples:
        raise configs.ConfigError(f"--top_k={top_k} exceeds --eval_samples={cfg.eval_samples}")
    if not (np.isfinite(retry_noise) and retry_noise >= 0):
        raise configs.ConfigError(f"--retry_noise must be >= 0, got {retry_noise!r}")
    program = _program(json.dumps(cfg.identity(), sort_keys=True), None if devices is None else tuple(devices))
    built, runner = program.built, program.runner
    try:
        grid = sweep_lib.make_grid(built.hyper, seeds, axes, zipped=zipped)
    except ValueError as err:
        raise configs.ConfigError(str(err)) from None
    _check_labels(cfg, grid.labels)
    keys, hypers, n = runner.prepare(grid.keys(), grid.hypers)
    record = dict(cfg.to_dict(), grid=[dict(l) for l in grid.labels])
    if init_from is not None:
        record["init_from"] = os.path.normpath(init_from)
        if os.path.normpath(os.path.abspath(init_from)) == os.path.normpath(os.path.abspath(workdir)):
            raise configs.ConfigError(f"--init_from {init_from} is the work directory itself (rerun without "
                                      "--init_from to resume it)")
    manager, states, start = _open_sweep(workdir, record, runner, keys, hypers, n, cfg.keep_checkpoints,
                                         init_from=init_from, epochs=cfg.epochs)
    jsonl = os.path.join(workdir, "metrics.jsonl")
    records = [r for r in read_jsonl(jsonl) if r.get("epoch", 0) <= start]
    wall_before = max([r.get("wall_s", 0.0) for r in records] + [0.0])
    with open(jsonl, "w") as fh:
        fh.writelines(json.dumps(r, sort_keys=True) + "\n" for r in records)
    if "init_epoch" in record:  # set by _open_sweep on a fresh --init_from start only
        log(f"sweep {workdir} starts from {init_from} at epoch {start}")
    elif start:
        log(f"resuming sweep {workdir} from epoch {start}")
    log(f"sweep of {grid.size} configurations ({runner.num_devices} device(s), padded to "
        f"{jax.tree.leaves(hypers)[0].shape[0]})")

    def save(epoch):
        t = time.monotonic()
        manager.save(epoch, runner.unpad(states, n), record)
        budget.saved(time.monotonic() - t)

    budget = _Budget(deadline)
    t0 = time.monotonic()
    epoch = start
    chunks = list(_chunk_sizes(start, cfg.epochs, cfg.chunk, cfg.checkpoint_every))
    stopped = False
    bar = tqdm(total=cfg.epochs, initial=start, disable=not progress, dynamic_ncols=True, file=sys.stderr,
               desc=f"sweep x{grid.size}", unit="ep")
    with manager, open(jsonl, "a") as out:
        for i, (size, at_boundary) in enumerate(chunks):
            t = time.monotonic()
            states, metrics = runner.run_chunk(states, size)
            metrics = jax.device_get(metrics)  # waits for the chunk
            budget.chunk(size, time.monotonic() - t)
            epoch += size
            wall = round(wall_before + time.monotonic() - t0, 2)
            for g in range(n):
                m = {k: float(np.nanmean(np.where(np.isfinite(v[g]), v[g], np.nan))) if np.isfinite(v[g]).any()
                     else float(np.mean(v[g])) for k, v in metrics.items() if k != "epoch"}
                out.write(json.dumps(dict(m, config=g, epoch=epoch, wall_s=wall), sort_keys=True) + "\n")
            out.flush()
            if at_boundary:
                save(epoch)
            bar.update(size)
            bar.set_postfix(reward=f"{float(np.mean(metrics['reward_mean'][:n])):.3g}", refresh=False)
            if i + 1 < len(chunks) and budget.should_stop(chunks[i + 1][0], time.monotonic()):
                if not at_boundary:
                    save(epoch)
                stopped = True
                break
    bar.close()
    train_wall = wall_before + time.monotonic() - t0
    if stopped:
        log(f"{workdir}: stopped at epoch {epoch} of {cfg.epochs} before the deadline (checkpoint written); "
            f"rerun the same command to resume")
        return (None, jax.device_get(runner.unpad(states, n))) if return_states else None

    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(states.key)
    final = jax.device_get(runner.evaluate(states, eval_keys, cfg.eval_samples))
    final = {k: np.asarray(v)[:n] for k, v in final.items()}
    host = jax.device_get(runner.unpad(states, n))
    if top_k:
        final.update(_top_k_retries(cfg, program, host, top_k=top_k, retries=retries, noise=retry_noise))
    rows = []
    for g, label in enumerate(grid.labels):
        row = dict(config=g, **label)
        row.update({k: np.asarray(v[g], np.float64).tolist() for k, v in final.items()})  # counts: lists
        rows.append(row)
    swept = [k for k in grid.labels[0] if k != "seed"]
    columns = ["config", "seed", *swept, *[k for k in TABLE_KEYS if k in final]]
    write_table(rows, columns, os.path.join(workdir, "results.csv"), os.path.join(workdir, "results.md"))
    write_json(os.path.join(workdir, "results.json"), dict(
        rows=rows, epochs=cfg.epochs, wall_s=round(train_wall, 2),
        seconds_per_epoch=budget.seconds_per_epoch(), devices=[str(d) for d in runner.mesh.devices.flat]))
    if figures:
        _figures(workdir, cfg, built, host, grid, n)
    log(f"{workdir}: {grid.size} configurations, {epoch} epochs, {train_wall:.1f} s of training (all commands); "
        "results.md:")
    with open(os.path.join(workdir, "results.md")) as fh:
        log(fh.read().rstrip())
    if return_states:
        return rows, host
    return rows


class _Program(NamedTuple):
    """What one configuration compiles: the built run, its grid runner, other jitted functions."""

    built: configs.Built
    runner: sweep_lib.GridRunner
    jitted: dict


@functools.lru_cache(maxsize=4)
def _program(identity: str, devices: tuple | None) -> _Program:
    """The (cached) program of a configuration's identity (JSON), so that a process that calls
    :func:`sweep` again (a resumed or extended run) reuses the compiled chunks."""
    built = configs.build(configs.from_dict(json.loads(identity)))
    return _Program(built, sweep_lib.make_grid_runner(built.trainer, devices), {})


def _top_k_retries(cfg, program: _Program, host, *, top_k: int, retries: int, noise: float) -> dict:
    """Per configuration: the top_k of cfg.eval_samples fresh samples by surrogate, re-tried.

    Returns {} for a target without a success criterion, else (n,) arrays
    ``top_k_retry_success`` (mean over the top samples of their re-try success rate) and
    ``top_k_all_retries`` (share of the top samples that succeed in every re-try). The
    ranking is the thesis's (§6.4, ``experiments/sample.py``): s·f(x) with s the reward
    scale of the last epoch; all configurations' re-tries are one simulated batch.
    """
    built = program.built
    succ = sample_lib.success_fn(built.target)
    if succ is None:
        return {}
    flow, sur, target = built.flow, built.trainer.surrogate, built.target

    def ranked(state):
        x, _ = flow.sample_and_log_prob(state.flow_params, jax.random.fold_in(state.key, 3), cfg.eval_samples)
        score = state.reward_scale * sur.apply(state.sur_params, x)
        _, idx = jax.lax.top_k(score, top_k)
        return x[idx]

    name = ("top_k", cfg.eval_samples, top_k)
    if name not in program.jitted:
        program.jitted[name] = jax.jit(jax.vmap(ranked))
    x_top = np.asarray(program.jitted[name](host))  # (n, k, D)
    n = x_top.shape[0]
    rate = sample_lib.retry_success(succ, x_top.reshape(n * top_k, -1), target.low, target.high, retries=retries,
                                    noise=noise, seed=cfg.seed + 1, batch=n * top_k * retries).reshape(n, top_k)
    return dict(top_k_retry_success=rate.mean(axis=1), top_k_all_retries=(rate == 1.0).mean(axis=1))


def export_config(workdir: str, index: int, out: str | None = None, *, log: Callable[[str], None] = print) -> str:
    """Writes configuration ``index`` of the sweep in ``workdir`` as a train.py work directory.

    The latest checkpoint's state of that configuration is saved with its own RunConfig
    (the sweep's, with the configuration's seed and swept values) into ``out`` (default
    ``<workdir>/config_<index>``): config.json and checkpoints/<epoch>, as train.py writes
    them. Returns ``out``. Raises ConfigError for a bad index, a grid over inner_iters
    (no RunConfig field holds it) or an existing ``out``; CheckpointError for a bad
    work directory.
    """
    path = os.path.join(workdir, "sweep.json")
    if not os.path.exists(path):
        raise ckpt.CheckpointError(f"no sweep in {workdir} (no sweep.json)")
    with open(path) as fh:
        record = json.load(fh)
    labels = record.pop("grid")
    extras = {k: record.pop(k) for k in _RECORD_EXTRAS[1:] if k in record}
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < len(labels):
        raise configs.ConfigError(f"--export must be a configuration index in 0..{len(labels) - 1}, got {index!r}")
    if "inner_iters" in labels[index]:
        raise configs.ConfigError("a configuration of a grid over inner_iters has no train.py config "
                                  "(the traced inner_iters is no RunConfig field)")
    out = out or os.path.join(workdir, f"config_{index}")
    if os.path.exists(out):
        raise configs.ConfigError(f"--export_dir {out} exists; nothing overwritten")
    cfg = configs.from_dict(record)
    built = configs.build(cfg)
    # the structure of the stacked state (its values, hyperparameters included, come from the checkpoint)
    keys = jax.vmap(jax.random.key)(jnp.arange(len(labels), dtype=jnp.uint32))
    hypers = sweep_lib.stack_trees([built.hyper] * len(labels))
    with ckpt.Checkpointer(workdir, read_only=True) as reader:
        step = reader.latest_step()
        if step is None:
            raise ckpt.CheckpointError(f"no checkpoint in {workdir}")
        ckpt.check_config(_saved_record(reader.restore_config(step)), dict(cfg.to_dict(), grid=labels, **extras),
                          ignore=configs.RUN_CONTROL, where=f"work directory {workdir}")
        states, _ = reader.restore(_stacked_abstract(built.trainer, keys, hypers), step)
    label = labels[index]
    one = configs.validate(cfg.replace(**label))
    state = sweep_lib.take(states, index)
    os.makedirs(out)
    write_json(os.path.join(out, "config.json"), one.identity())
    with ckpt.Checkpointer(out, max_to_keep=one.keep_checkpoints) as writer:
        writer.save(step, state, one.to_dict())
    log(f"wrote configuration {index} ({', '.join(f'{k}={v:g}' for k, v in label.items())}) at epoch {step} to {out}")
    return out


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
        if fv.export is not None:
            export_config(workdir, fv.export, fv.export_dir)
            return 0
        if fv.stop_after_s is not None and not (np.isfinite(fv.stop_after_s) and fv.stop_after_s > 0):
            raise configs.ConfigError(f"--stop_after_s must be a positive number of seconds, got {fv.stop_after_s!r}")
        deadline = None if fv.stop_after_s is None else _STARTED + fv.stop_after_s
        sweep(cfg, workdir, seeds=seeds, axes=axes, zipped=zipped, devices=devices, figures=fv.figures,
              progress=fv.progress, top_k=fv.top_k, retries=fv.retries, retry_noise=fv.retry_noise,
              deadline=deadline, init_from=fv.init_from)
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
    flags.DEFINE_float("stop_after_s", None, "stop at a chunk boundary, with a checkpoint, before this many seconds "
                       "after the script started (rerun the same command to resume)")
    flags.DEFINE_integer("top_k", 25, "targets with a success criterion: re-try the top-k of --eval_samples samples "
                         "by surrogate (0: none)")
    flags.DEFINE_integer("retries", 10, "noisy re-tries of each top sample")
    flags.DEFINE_float("retry_noise", 0.01, "re-try noise: standard deviation as a share of the box width")
    flags.DEFINE_integer("export", None, "write configuration G of the latest checkpoint as a train.py work "
                         "directory (for experiments.sample) and exit")
    flags.DEFINE_string("export_dir", None, "where --export writes (default <workdir>/config_<G>)")
    flags.DEFINE_string("init_from", None, "start a new --workdir from the latest checkpoint of this sweep's work "
                        "directory: each configuration takes the state of the one with its seed there (and its "
                        "values of any axis both grids sweep), keeps its own hyperparameters and trains on "
                        "from that epoch to --epochs")


if __name__ == "__main__":
    from absl import app

    _define_flags()
    app.run(main)
