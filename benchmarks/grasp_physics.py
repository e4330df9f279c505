"""Grasp physics yardsticks per preset: penetration, step robustness, MJX agreement, speed.

For each physics preset (``benchmarks/grasp_sim.py``'s ``PRESETS``) on near-brick attempts
drawn from several distributions (``DISTRIBUTIONS``; only attempts that start free of
penetration, the others fail trivially in every configuration):

  * penetration (plain MuJoCo, every step of every attempt): the pad-brick depth
    max(0, -distance) of each finger against the brick (body or studs), from the closed-form
    box distances of ``envs/grasp_geometry.py`` (exact for penetration) on the simulated qpos.
    "held" = the steps at which the brick's centre is more than 5 mm above its rest height and
    both pads are within ``contact_tol`` of it; reported: the median over held (attempt, step,
    pad) samples, the median over held attempts of their deepest held step, and the deepest
    pad-brick penetration of any attempt at any step (held or not);
  * step robustness (plain MuJoCo; ``--skip_fine`` leaves it out): the share of success
    verdicts unchanged when the timestep is divided by 4 (same durations, same contact time
    constant in seconds, 4x the steps);
  * cost proxy (plain MuJoCo): process CPU seconds (all threads) per attempt of the base-step
    reference rollout, its start and end tests included (the same Python work for every
    preset, so differences are the stepping's);
  * MJX agreement (``--mjx``): the share of equal success verdicts of MJX (float32) and plain
    MuJoCo (float64), the MJX batch fixed at ``--chunk``;
  * speed (``--mjx`` with ``--time_batch``): MJX attempts/s of the whole reward call at that
    batch against plain MuJoCo's ``mujoco.rollout`` stepping on all host threads, same actions.

Usage:
  python benchmarks/grasp_physics.py --presets=default,stiff --attempts=500          # CPU
  python benchmarks/grasp_physics.py --presets=default --skip_fine \
      --candidate='mu13={"pad_friction": 1.3}'                                          # screen
  python benchmarks/grasp_physics.py --presets=default --attempts=2000 --mjx \
      --time_batch=2000 --json=physics.jsonl                                            # GPU
The markdown table is printed last; ``--json`` appends one JSON line per preset.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from envs.grasp_physics import (DISTRIBUTIONS, fine_config, free_actions,  # noqa: E402
                                pad_penetration, trajectories)

def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def parse_candidates(parser, texts) -> dict:
    """``--candidate NAME=JSON`` flags -> {NAME: GraspConfig overrides}; ``parser.error`` for a
    malformed one or a field that GraspConfig refuses."""
    from envs.grasp_model import GraspConfig

    out = {}
    for text in texts or ():
        name, sep, body = text.partition("=")
        try:
            overrides = json.loads(body) if sep and name else None
        except json.JSONDecodeError:
            overrides = None
        if not isinstance(overrides, dict):
            parser.error(f"--candidate takes NAME={{JSON object of GraspConfig fields}}, got {text!r}")
        overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
        try:
            dataclasses.replace(GraspConfig(), **overrides)
        except (TypeError, ValueError) as err:
            parser.error(f"--candidate {name}: {str(err).splitlines()[0]}")
        out[name] = overrides
    return out


def measure_preset(preset, overrides, args, threads):
    from benchmarks.grasp_sim import mjx_success
    from envs import grasp
    from envs.grasp_reference import ReferenceRunner

    config = dataclasses.replace(grasp.GraspConfig(), **overrides)
    record = {"preset": preset, "steps": config.num_steps, "attempts": args.attempts,
              "seed": args.seed,
              "overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in overrides.items()}}
    rollout = grasp.make_rollout(config) if args.mjx else None
    with ReferenceRunner(config, threads) as runner, \
            ReferenceRunner(fine_config(config), threads) as fine:
        pooled = {"pen": [], "robust": [], "agree": [], "success": []}
        qpos_all = []
        cpu_s = 0.0
        for i, dist in enumerate(args.dists.split(",")):
            x = free_actions(runner, dist, args.attempts, seed=args.seed + i)
            start = _cpu_seconds()
            (_, success, info), qpos = trajectories(runner, x)
            cpu_s += _cpu_seconds() - start
            qpos_all.append(qpos)
            record[f"{dist}_success"] = float(success.mean())
            pooled["success"].append(success)
            if not args.skip_fine:
                _, success_fine, _ = fine(x)
                robust = success == success_fine
                record[f"{dist}_robust"] = float(robust.mean())
                pooled["robust"].append(robust)
            if rollout is not None:
                start = time.perf_counter()
                agree = mjx_success(rollout, x, args.chunk) == success
                record.setdefault("compile_s", time.perf_counter() - start)  # first call
                record[f"{dist}_agree"] = float(agree.mean())
                pooled["agree"].append(agree)
        record.update(pad_penetration(np.concatenate(qpos_all), runner))
        record["mujoco_cpu_ms_per_attempt"] = 1e3 * cpu_s / sum(len(q) for q in qpos_all)
        if pooled["robust"]:
            record["robust"] = float(np.concatenate(pooled["robust"]).mean())
        record["success"] = float(np.concatenate(pooled["success"]).mean())
        if pooled["agree"]:
            record["agree"] = float(np.concatenate(pooled["agree"]).mean())
        if rollout is not None and args.time_batch:
            record.update(_speed(rollout, runner, x, args.time_batch, args.repeats))
    return record


def _speed(rollout, runner, x, batch, repeats):
    import jax

    x = np.resize(x, (batch, 7))
    jax.block_until_ready(rollout(x))  # compiled already when batch == the agreement chunk
    mjx_t, mj_t = [], []
    _, _, _, state0, ctrl = runner.prepare(x)
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(rollout(x))
        mjx_t.append(time.perf_counter() - start)
        runner.simulate(state0, ctrl)
        mj_t.append(runner.last_rollout_seconds)
    mjx_s, mj_s = float(np.median(mjx_t)), float(np.median(mj_t))
    return {"batch": batch, "mjx_attempts_s": batch / mjx_s,
            "mujoco_attempts_s": batch / mj_s, "ratio": mj_s / mjx_s}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--presets", default="default")
    parser.add_argument("--dists", default=",".join(DISTRIBUTIONS))
    parser.add_argument("--attempts", type=int, default=500,
                        help="free-start attempts per distribution")
    parser.add_argument("--candidate", action="append",
                        help='NAME={"field": value, ...}: GraspConfig overrides measured like a '
                             "preset (repeatable), after the presets")
    parser.add_argument("--skip_fine", action="store_true",
                        help="leave out the dt/4 robustness (penetration and success only)")
    parser.add_argument("--seed", type=int, default=100,
                        help="the i-th distribution's attempts are drawn with seed + i (100: the "
                             "benchmark's sets; another value: an independent set)")
    parser.add_argument("--mjx", action="store_true", help="also MJX agreement (and speed)")
    parser.add_argument("--chunk", type=int, default=500, help="MJX batch of the agreement")
    parser.add_argument("--time_batch", type=int, default=0, help="MJX/MuJoCo timing batch")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="plain MuJoCo threads (0: all)")
    parser.add_argument("--json", default="")
    args = parser.parse_args(argv)

    from benchmarks.grasp_sim import PRESETS, device_name, preset_names

    presets = {name: PRESETS[name] for name in preset_names(parser, args.presets)}
    clash = sorted(set(presets) & set(c.partition("=")[0] for c in args.candidate or ()))
    if clash:
        parser.error(f"--candidate names {clash} are presets of --presets")
    presets.update(parse_candidates(parser, args.candidate))
    bad = [d for d in args.dists.split(",") if d not in DISTRIBUTIONS]
    if bad:
        parser.error(f"unknown distributions {bad}; known: {sorted(DISTRIBUTIONS)}")
    threads = args.threads or os.cpu_count() or 1
    device = device_name() if args.mjx else "cpu"
    print(f"# device {device}; plain MuJoCo on {threads} threads", flush=True)
    rows = []
    for preset, overrides in presets.items():
        start = time.perf_counter()
        record = measure_preset(preset, overrides, args, threads)
        record.update(device=device, threads=threads, wall_s=time.perf_counter() - start)
        rows.append(record)
        print(json.dumps(record), flush=True)
        if args.json:
            with open(args.json, "a") as f:
                f.write(json.dumps(record) + "\n")
    print()
    print("| preset | steps | success | pen. held median mm | held peak median mm | "
          "pen. max mm | > 3 mm | verdicts kept at dt/4 | MJX agree | MJX att/s | "
          "MuJoCo att/s | MJX/MuJoCo | MuJoCo CPU ms / attempt |")
    print("|---" * 13 + "|")
    for r in rows:
        agree = f"{r['agree']:.3f}" if "agree" in r else ""
        robust = f"{r['robust']:.3f}" if "robust" in r else ""
        speed = (f"{r['mjx_attempts_s']:,.0f} | {r['mujoco_attempts_s']:,.0f} | {r['ratio']:.2f}"
                 if "mjx_attempts_s" in r else " | | ")
        print(f"| {r['preset']} | {r['steps']} | {r['success']:.3f} | "
              f"{r['pen_held_median_mm']:.2f} | {r['pen_held_peak_median_mm']:.2f} | "
              f"{r['pen_max_mm']:.2f} | {r['pen_over_half_finger']} | {robust} | "
              f"{agree} | {speed} | {r['mujoco_cpu_ms_per_attempt']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
