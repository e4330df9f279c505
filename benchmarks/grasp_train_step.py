"""Benchmark: the whole grasp7 training step (Algorithm 1) with MJX against plain MuJoCo.

The same ``grasp7`` run configuration (the shipped policy's reward settings, 2,000 attempts
per epoch) is built twice, with ``backend=mjx`` (the simulator inside the XLA program) and
``backend=mujoco`` (plain MuJoCo on all host threads behind ``jax.pure_callback``), and
optionally as ``--seeds`` seeds vmapped into one program (``flowps_jax.sweep.GridRunner``).
For each: compile time of a chunk of epochs (first call), then the seconds per epoch of the
same chunk again, compiled (``jax.block_until_ready``). The physics preset is one of
``benchmarks/grasp_sim.py``'s ``PRESETS``.

Usage (a GPU machine; on a CPU use --epochs=2 --batch=200):
  python benchmarks/grasp_train_step.py --preset=default --epochs=10 --seeds=4 --nested --json=out.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _config(backend: str, preset: str, batch: int):
    from benchmarks.grasp_sim import PRESETS
    from experiments import configs

    kwargs = dict(backend=backend, reward_l=0.009, reward_v=2.5e-05, success_low=0.0001,
                  **PRESETS[preset])
    return configs.validate(configs.RunConfig(
        target="grasp7", target_kwargs=tuple(kwargs.items()), batch=batch, beta=3.0,
        inner_iters=12, buffer_size=256, decay_epochs=300.0, flow_lr=0.0003, pretrain_steps=0,
        epochs=1000))


def _timed(fn):
    import jax

    start = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - start


def time_backend(backend: str, preset: str, batch: int, epochs: int, seeds: int,
                 nested: bool = False):
    """(compile s, s per epoch) of ``epochs`` epochs, one run (seeds = 1) or vmapped seeds.

    ``nested`` (MJX only): the ablation of the rollout's merged vmap rule — the seeds' vmap is
    left to JAX's batching of every simulator operation over (seeds, attempts).
    """
    import jax

    from experiments import configs
    from flowps_jax import sweep as sweep_lib

    built = configs.build(_config(backend, preset, batch))
    rollout = built.target.info["rollout"]
    if nested:
        rollout.merge_vmap = False
        try:
            return time_backend(backend, preset, batch, epochs, seeds)
        finally:
            rollout.merge_vmap = True
    if seeds == 1:
        run_chunk = jax.jit(built.trainer.run_chunk, static_argnums=1)
        state = jax.jit(built.trainer.init)(jax.random.key(0), built.hyper)
        (state, _), first = _timed(lambda: run_chunk(state, epochs))
        _, again = _timed(lambda: run_chunk(state, epochs))
    else:
        runner = sweep_lib.GridRunner(built.trainer,
                                      sweep_lib.config_mesh(jax.local_devices()[:1]))
        grid = sweep_lib.make_grid(built.hyper, list(range(seeds)))
        keys, hypers, _ = runner.prepare(grid.keys(), grid.hypers)
        states = runner.init(keys, hypers)
        (states, _), first = _timed(lambda: runner.run_chunk(states, epochs))
        _, again = _timed(lambda: runner.run_chunk(states, epochs))
    return first - again, again / epochs


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="default")
    parser.add_argument("--batch", type=int, default=2000)
    parser.add_argument("--epochs", type=int, default=10, help="epochs per timed chunk")
    parser.add_argument("--seeds", type=int, default=1, help="also this many vmapped seeds")
    parser.add_argument("--backends", default="mjx,mujoco")
    parser.add_argument("--nested", action="store_true",
                        help="also time the vmapped MJX program without the merged vmap rule")
    parser.add_argument("--json", default="")
    args = parser.parse_args(argv)
    from benchmarks.grasp_sim import device_name, preset_names

    if len(preset_names(parser, args.preset)) != 1:
        parser.error(f"--preset takes one preset, got {args.preset!r}")
    unknown = sorted(set(args.backends.split(",")) - {"mjx", "mujoco"})
    if unknown:
        parser.error(f"unknown backends {unknown}; valid: mjx, mujoco")
    device = device_name()
    print(f"# {device}; host threads {os.cpu_count()}", flush=True)
    rows = []
    runs = [(seeds, backend, False) for seeds in sorted({1, args.seeds})
            for backend in args.backends.split(",")]
    if args.nested and args.seeds > 1 and "mjx" in args.backends.split(","):
        runs.append((args.seeds, "mjx", True))
    for seeds, backend, nested in runs:
        compile_s, per_epoch = time_backend(backend, args.preset, args.batch, args.epochs,
                                            seeds, nested)
        rec = dict(preset=args.preset, backend=backend + ("-nested" if nested else ""),
                   seeds=seeds, batch=args.batch, epochs=args.epochs, compile_s=compile_s,
                   s_per_epoch=per_epoch, device=device, threads=os.cpu_count())
        rows.append(rec)
        print(json.dumps(rec), flush=True)
        if args.json:
            with open(args.json, "a") as f:
                f.write(json.dumps(rec) + "\n")
    print("\n| preset | seeds x batch | backend | compile s | s / epoch | MuJoCo / MJX |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        base = [q for q in rows if q["seeds"] == r["seeds"] and q["backend"] == "mujoco"]
        ratio = f"{base[0]['s_per_epoch'] / r['s_per_epoch']:.2f}" if base else ""
        print(f"| {r['preset']} | {r['seeds']} x {r['batch']} | {r['backend']} | "
              f"{r['compile_s']:.1f} | {r['s_per_epoch']:.3f} | {ratio} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
