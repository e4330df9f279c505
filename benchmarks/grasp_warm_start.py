"""Continue a trained grasp policy under another static loss setting, and track its success.

The test of benchmarks/grasp_ceiling.md's diagnosis: the σ-scaled method (``unscale`` off) has a
stable fixed point at T = α s ≈ 2 for the shipped grasp7 reward, whose target succeeds ~15% of
the time, and the shipped policy sits there. Continued from the same state (the shipped policy,
its surrogate and buffer, α = α_end and β already on) with ``unscale`` off it should stay near
its success rate; with ``unscale`` on (T = α = 0.5, target success ~1.0) it should climb.

    python benchmarks/grasp_warm_start.py --workdir=models/grasp7 --epochs=40 --every=10 --unscale

Plain MuJoCo backend (a CPU machine); prints one line per ``--every`` epochs: the success rate
of ``--eval`` fresh policy samples, the epoch's σ and the mean reward.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workdir", default="models/grasp7")
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--every", type=int, default=10)
    parser.add_argument("--eval", type=int, default=1000)
    parser.add_argument("--unscale", action=argparse.BooleanOptionalAction, default=False)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if min(args.epochs, args.every, args.eval) < 1:
        print("grasp_warm_start.py: error: --epochs, --every and --eval must be >= 1", file=sys.stderr)
        return 2
    import jax

    from experiments import configs
    from experiments.sample import load_run

    cfg, built, state = load_run(args.workdir, simulator="mujoco")
    trainer = configs.build(cfg.replace(unscale=args.unscale)).trainer  # same state structure
    state = state.replace(key=jax.random.key(args.seed))
    chunk = jax.jit(trainer.run_chunk, static_argnums=1)
    sample = jax.jit(built.flow.sample_and_log_prob, static_argnums=2)
    rollout = built.target.info["rollout"]
    print(f"{args.workdir} at epoch {int(state.epoch)}, unscale={args.unscale}")
    done = 0
    while True:
        x, _ = sample(state.flow_params, jax.random.fold_in(jax.random.key(args.seed), done), args.eval)
        success = float(np.mean(np.asarray(rollout(x)[1])))
        print(f"epoch +{done}: success of {args.eval} samples {success:.3f}", flush=True)
        if done >= args.epochs:
            return 0
        t = time.perf_counter()
        state, m = chunk(state, args.every)
        done += args.every
        print(f"  epochs +{done - args.every}..+{done}: sigma {np.asarray(m['sigma']).mean():.2f}, "
              f"reward mean {np.asarray(m['reward_mean']).mean():.2f}, {time.perf_counter() - t:.0f} s", flush=True)


if __name__ == "__main__":
    sys.exit(main())
