"""How far does one float32 rounding step travel in training? (the vmapped-vs-sequential gap)

    python -m benchmarks.sensitivity            # sweep.py's GPU-size configuration, 200 epochs
    python -m benchmarks.sensitivity --quick    # sweep.py's CPU size, 20 epochs

``benchmarks/sweep.py`` trains the same 16 configurations as one vmapped program and one by
one. On the GPU the two end 0.08-0.14 apart in the flow parameters after 200 epochs (H200,
with the default and with the highest matmul precision alike), on the CPU 2.7e-6. This
script asks whether a difference of that size is what float32 round-off grows into under
these training dynamics: it trains one configuration of sweep.py's grid (seed 0, β = 1)
twice from the same key, once from its initial state and once with every flow parameter
moved by one unit in the last place (``np.nextafter``, a relative change of about 6e-8, the
size of one rounding difference between two summation orders), and prints
max |θ − θ'| over all flow parameters after 1, 2, 5, 10, 20, 50, 100 and 200 epochs.

If the gap grows to the same order as sweep.py's vmapped-vs-sequential difference, that
difference is round-off amplified by training (a chaotic map: minibatch noise, the buffer's
discrete duplicate filter and the masked top-M selection all branch on float comparisons),
not a bug of the vmapped program. Results go into BENCHMARKS.md.
"""

from __future__ import annotations

import os
import platform
import time

import jax
import numpy as np
from absl import app

from experiments import configs
from flowps_jax import sweep as sweep_lib

# sweep.py's flags (--quick, --epochs, --batch; its --seeds is not used here) and configuration
from benchmarks.sweep import FLAGS, checked_config

_MARKS = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000)


def _nudged(params):
    """Every float leaf moved by one ulp towards +inf."""
    return jax.tree.map(lambda a: np.nextafter(np.asarray(a), np.float32(np.inf)).astype(a.dtype), params)


def _max_abs_diff(a, b) -> float:
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def main(argv):
    del argv
    cfg = checked_config("sensitivity.py")
    if cfg is None:
        return 2
    epochs, batch = cfg.epochs, cfg.batch
    built = configs.build(cfg)
    grid = sweep_lib.make_grid(built.hyper, [0], {"beta": [1.0]})
    key, hyper = grid.keys()[0], sweep_lib.take(grid.hypers, 0)
    init = jax.jit(built.trainer.init)
    run = jax.jit(built.trainer.run_chunk, static_argnums=1)

    a = init(key, hyper)
    b = a.replace(flow_params=_nudged(a.flow_params))
    rows = [(0, _max_abs_diff(a.flow_params, b.flow_params))]
    t0 = time.perf_counter()
    done = 0
    for mark in [m for m in _MARKS if m < epochs] + [epochs]:
        a, _ = run(a, mark - done)
        b, _ = run(b, mark - done)
        done = mark
        rows.append((mark, _max_abs_diff(a.flow_params, b.flow_params)))
    wall = time.perf_counter() - t0

    dev = jax.devices()[0]
    device = (f"CPU, {os.cpu_count()} cores ({platform.machine()})" if dev.platform == "cpu"
              else f"{jax.device_count()} x {dev.device_kind}")
    scale = max(float(np.max(np.abs(np.asarray(x)))) for x in jax.tree.leaves(a.flow_params))
    print(f"\n{device}, jax {jax.__version__}: gmm, {cfg.flow} {cfg.num_layers} layers width {cfg.hidden}, "
          f"batch {batch}, seed 0, beta 1; flow parameters nudged by one ulp at epoch 0 ({wall:.0f} s; "
          f"largest |theta| at the end {scale:.2f})\n")
    print("| epochs | max abs theta - theta' |")
    print("|---|---|")
    for mark, diff in rows:
        print(f"| {mark} | {diff:.2e} |")


if __name__ == "__main__":
    app.run(main)
