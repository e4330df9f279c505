"""Benchmark: a grid of 16 configurations as one vmapped program vs 16 sequential runs.

    python -m benchmarks.sweep            # GPU size: gmm, batch 2,000, 200 epochs (about 3 min on one GPU)
    python -m benchmarks.sweep --quick    # CPU size: batch 128, 20 epochs, small networks

Both sides train the same 16 configurations (4 seeds x beta in {0.5, 1, 10, 20}, the
thesis's Fig. 6.8 grid) for the same epochs on ``gmm``:

* vmapped: ``flowps_jax.sweep.GridRunner`` (``vmap`` of init and run_chunk over the
  stacked Hyper and keys, sharded over all local devices);
* sequential: one jitted init and run_chunk (compiled once: the hyperparameters are
  traced), called for each configuration in turn.

Compile time (first call) and run time (the same work again, compiled) are timed
separately, with ``jax.block_until_ready``. Prints one markdown table row per side and
the speed-up of the run times; results go into benchmarks/sweep.md.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from typing import Optional

import jax
import numpy as np
from absl import app, flags

from experiments import configs
from flowps_jax import sweep as sweep_lib

FLAGS = flags.FLAGS
flags.DEFINE_boolean("quick", False, "CPU size: batch 128, 20 epochs, small networks")
flags.DEFINE_integer("epochs", None, "epochs per configuration (default 200, quick 20)")
flags.DEFINE_integer("batch", None, "samples per epoch (default 2000, quick 128)")
flags.DEFINE_integer("seeds", 4, "seeds; the grid is seeds x 4 betas")


def _timed(fn):
    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - t


def benchmark_config() -> configs.RunConfig:
    """The configuration every grid point shares, from --quick / --epochs / --batch."""
    quick = FLAGS.quick
    epochs = FLAGS.epochs if FLAGS.epochs is not None else (20 if quick else 200)
    batch = FLAGS.batch if FLAGS.batch is not None else (128 if quick else 2000)
    sizes = dict(num_layers=2, hidden=32, surrogate_hidden=(32, 32), buffer_size=64) if quick else {}
    return configs.validate(configs.RunConfig(target="gmm", flow="rq_spline", batch=batch, decay_epochs=epochs / 2,
                                              epochs=epochs, pretrain_steps=0, **sizes))


def checked_config(prog: str) -> Optional[configs.RunConfig]:
    """``benchmark_config()``, or None after printing its error as one line ``prog: error: ...``."""
    try:
        return benchmark_config()
    except configs.ConfigError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return None


def main(argv):
    del argv
    if FLAGS.seeds < 1:
        print(f"sweep.py: error: --seeds must be a positive integer, got {FLAGS.seeds}", file=sys.stderr)
        return 2
    cfg = checked_config("sweep.py")
    if cfg is None:
        return 2
    epochs, batch = cfg.epochs, cfg.batch
    built = configs.build(cfg)
    grid = sweep_lib.make_grid(built.hyper, list(range(FLAGS.seeds)), {"beta": [0.5, 1.0, 10.0, 20.0]})
    g = grid.size

    # vmapped (and sharded over the local devices)
    runner = sweep_lib.make_grid_runner(built.trainer)
    keys, hypers, n = runner.prepare(grid.keys(), grid.hypers)

    def vmapped():
        states = runner.init(keys, hypers)
        states, _ = runner.run_chunk(states, epochs)
        return states

    _, v_first = _timed(vmapped)
    v_states, v_run = _timed(vmapped)

    # sequential: the same programs for every configuration
    init = jax.jit(built.trainer.init)
    run = jax.jit(built.trainer.run_chunk, static_argnums=1, donate_argnums=0)
    all_keys = grid.keys()

    def sequential():
        finals = []
        for i in range(g):
            state = init(all_keys[i], sweep_lib.take(grid.hypers, i))
            state, _ = run(state, epochs)
            finals.append(state.flow_params)
        return finals

    _, s_first = _timed(sequential)
    s_params, s_run = _timed(sequential)

    diff = max(float(np.max(np.abs(np.asarray(a)[i] - np.asarray(b))))
               for i in range(g) for a, b in zip(jax.tree.leaves(v_states.flow_params),
                                                jax.tree.leaves(s_params[i])))
    dev = jax.devices()[0]
    device = (f"CPU, {os.cpu_count()} cores ({platform.machine()})" if dev.platform == "cpu"
              else f"{jax.device_count()} x {dev.device_kind}")
    print(f"\n{g} configurations x {epochs} epochs x batch {batch} ({cfg.flow}, {cfg.num_layers} layers, "
          f"width {cfg.hidden}); jax {jax.__version__}; max |params vmapped - sequential| = {diff:.2e}\n")
    print("| device | mode | first call (compile + run) s | run s | epochs/s (all configs) |")
    print("|---|---|---|---|---|")
    print(f"| {device} | vmapped x{g} | {v_first:.1f} | {v_run:.2f} | {g * epochs / v_run:.0f} |")
    print(f"| {device} | sequential x{g} | {s_first:.1f} | {s_run:.2f} | {g * epochs / s_run:.0f} |")
    print(f"\nspeed-up of the run (sequential / vmapped): {s_run / v_run:.2f}x; "
          f"including compilation: {s_first / v_first:.2f}x")


if __name__ == "__main__":
    app.run(main)
