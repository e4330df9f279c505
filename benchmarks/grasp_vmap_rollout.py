"""Benchmark: the MJX grasp rollout vmapped over configurations, merged into one batch or nested.

Three programs over the same S x N near-brick attempts: one rollout of S*N attempts, the rollout
vmapped over S with its merged-axes rule (``flowps_jax.batching.merge_vmap_axes``, what a
sweep runs) and vmapped without it (JAX batching every MJX op over (S, N)).  Prints compile
seconds and the best of ``--repeats`` run seconds per program, then whether the verdicts agree.

Usage: python benchmarks/grasp_vmap_rollout.py --configs=4 --attempts=64 [--repeats=3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--configs", type=int, default=4, help="S, the vmapped axis")
    parser.add_argument("--attempts", type=int, default=64, help="N, attempts per configuration")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    if min(args.configs, args.attempts, args.repeats) < 1:
        parser.error("--configs, --attempts and --repeats must be positive")
    import jax
    import jax.numpy as jnp
    import numpy as np

    from envs import grasp
    from envs import grasp_model as gm

    rollout = grasp.make_rollout(grasp.GraspConfig())
    s, n = args.configs, args.attempts
    x = jnp.asarray(gm.near_brick_actions(np.random.default_rng(0), s * n).reshape(s, n, 7))
    programs = {"one batch of S*N": (jax.jit(rollout.batch_fn), x.reshape(s * n, 7)),
                "vmap, merged rule": (jax.jit(jax.vmap(rollout.unjitted)), x),
                "vmap, nested": (jax.jit(jax.vmap(rollout.batch_fn)), x)}
    verdicts = {}
    print(f"# {jax.devices()[0].platform}; S={s}, N={n}", flush=True)
    for name, (fn, arg) in programs.items():
        start = time.perf_counter()
        out = jax.block_until_ready(fn(arg))
        compile_s = time.perf_counter() - start
        runs = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            jax.block_until_ready(fn(arg))
            runs.append(time.perf_counter() - start)
        verdicts[name] = np.asarray(out[1]).reshape(-1)
        print(json.dumps({"program": name, "compile_s": round(compile_s, 1),
                          "run_s": round(min(runs), 4)}), flush=True)
    base = verdicts["one batch of S*N"]
    for name, v in verdicts.items():
        print(f"{name}: verdicts equal to one batch on {np.mean(v == base):.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
