"""Where one batched MJX grasp step spends its time: the phases of ``mjx.step``, timed apart.

``mjx.step`` is ``forward`` (``fwd_position``: kinematics, inertia, collision, constraint rows;
``fwd_velocity``; ``fwd_actuation``; ``fwd_acceleration``; the constraint ``solve``) followed by
the integrator. This script builds the batch's states at one step of the attempt from plain MuJoCo
(``envs/grasp_reference.py``: the same attempts rolled out to step ``--at_step`` in float64, then
put into MJX as float32), and times, for a batch of ``--batch`` attempts, each phase as its own
jitted, vmapped program on the state the phase before it leaves, beside the whole step:

  position = fwd_position; collision = mjx.collision alone; constraint = make_constraint alone;
  velocity+actuation+acceleration; solve = mjx.solve; integrate = euler / implicit; step.

(The phases overlap: collision and constraint are parts of position; the sum of position,
velocity+actuation+acceleration, solve and integrate is the step without XLA's fusion across
them.) The attempts are penetration-free near-brick attempts (``envs/grasp_physics.py``'s
distributions, the contact-heavy case) or, with ``--actions=uniform``, uniform over grasp7's
box, the training step's first epochs. Median of ``--repeats`` timed calls after a warm-up; the
table is printed last, ``--json`` appends one line per phase. ``--trace=DIR`` also records a
``jax.profiler`` trace of ``--trace_steps`` whole steps (open it with TensorBoard or Perfetto).

Usage (a GPU machine; on a CPU use --batch=64):
  python benchmarks/grasp_profile.py --preset=default --batch=2000 --json=profile.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def batch_states(runner, config, x: np.ndarray, at_step: int):
    """(MJX model, batched MJX data before step ``at_step`` of the attempts x with that step's
    ctrl, plain MuJoCo's qpos after it (N, nq), float64); ``runner`` is the plain-MuJoCo
    ``ReferenceRunner`` of ``config``."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    _, _, _, state0, ctrl = runner.prepare(x)
    if not 0 <= at_step < ctrl.shape[1]:
        raise ValueError(f"--at_step must be in [0, {ctrl.shape[1]}), got {at_step}")
    states, _ = runner.pool.rollout(runner.sim, runner.datas, state0, ctrl[:, :at_step + 1])
    state = states[:, at_step - 1] if at_step else state0
    nq, nv = runner.sim.nq, runner.sim.nv
    m = mjx.put_model(runner.sim, impl=config.impl)
    template = mjx.make_data(m)
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    d = jax.vmap(lambda q, v, u: template.replace(qpos=q, qvel=v, ctrl=u))(
        f32(state[:, 1:1 + nq]), f32(state[:, 1 + nq:1 + nq + nv]), f32(ctrl[:, at_step]))
    return m, d, states[:, at_step, 1:1 + nq]


def phases(m):
    """name -> (function of one Data, which phase's output it starts from)."""
    from mujoco import mjx

    integrate = mjx.euler if m.opt.integrator == mjx.IntegratorType.EULER else mjx.implicit

    def vel_act_acc(d):
        return mjx.fwd_acceleration(m, mjx.fwd_actuation(m, mjx.fwd_velocity(m, d)))

    return {
        "position": (lambda d: mjx.fwd_position(m, d), None),
        "collision": (lambda d: mjx.collision(m, mjx.kinematics(m, d)), None),
        "constraint": (lambda d: mjx.make_constraint(m, d), "position"),
        "vel+act+acc": (vel_act_acc, "position"),
        "solve": (lambda d: mjx.solve(m, d), "vel+act+acc"),
        "integrate": (lambda d: integrate(m, d), "solve"),
        "step": (lambda d: mjx.step(m, d), None),
    }


def time_phases(m, d, repeats: int) -> dict:
    """name -> (compile s, median s per call, the jitted vmapped phase, its output on the batch)."""
    import jax

    from benchmarks.grasp_sim import time_mjx

    out = {}
    for name, (fn, start) in phases(m).items():
        batched = jax.jit(jax.vmap(fn))
        compile_s, median_s, result = time_mjx(batched, d if start is None else out[start][3], repeats)
        out[name] = (compile_s, median_s, batched, result)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="default")
    parser.add_argument("--batch", type=int, default=2000)
    parser.add_argument("--actions", default="near", choices=("near", "uniform"))
    parser.add_argument("--at_step", type=int, default=45,
                        help="the attempt's step whose state is timed (45: the pads squeeze the brick)")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--trace", default="", help="also write a jax.profiler trace into this directory")
    parser.add_argument("--trace_steps", type=int, default=5)
    parser.add_argument("--json", default="")
    args = parser.parse_args(argv)
    for name in ("batch", "repeats", "trace_steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.trace and os.path.exists(args.trace) and os.listdir(args.trace):
        parser.error(f"--trace directory {args.trace!r} is not empty; give a new one")

    import jax

    from benchmarks.grasp_sim import PRESETS, device_name, preset_names
    from envs import grasp
    from envs.grasp_model import GRASP7_HIGH, GRASP7_LOW
    from envs.grasp_physics import DISTRIBUTIONS, free_actions
    from envs.grasp_reference import ReferenceRunner

    if len(preset_names(parser, args.preset)) != 1:
        parser.error(f"--preset takes one preset, got {args.preset!r}")
    config = dataclasses.replace(grasp.GraspConfig(), **PRESETS[args.preset])
    rng = np.random.default_rng(args.seed)
    runner = ReferenceRunner(config)
    if args.actions == "uniform":
        x = rng.uniform(GRASP7_LOW, GRASP7_HIGH, (args.batch, 7)).astype(np.float32)
    else:  # penetration-free near-brick attempts, a quarter from each distribution
        want = -(-args.batch // len(DISTRIBUTIONS))
        x = np.concatenate([free_actions(runner, dist, want, args.seed + i)
                            for i, dist in enumerate(DISTRIBUTIONS)])[:args.batch]
    try:
        m, d, qpos_next = batch_states(runner, config, x, args.at_step)
    except ValueError as err:
        parser.error(str(err))
    device = device_name()
    print(f"# {device}; preset {args.preset}; batch {args.batch}; {args.actions} actions; state at step "
          f"{args.at_step}", flush=True)
    timed = time_phases(m, d, args.repeats)
    # the states are put right: one MJX step from them lands where plain MuJoCo's step did
    _, _, step, stepped = timed["step"]
    gap = np.abs(np.asarray(stepped.qpos, np.float64) - qpos_next)
    print(f"# one MJX step against plain MuJoCo's: max |qpos difference| {gap.max():.2e}, "
          f"median {np.median(gap.max(axis=1)):.2e} over the attempts", flush=True)
    if args.trace:
        s = stepped
        with jax.profiler.trace(args.trace):
            for _ in range(args.trace_steps):
                s = step(s)
            jax.block_until_ready(s)
        print(f"# trace of {args.trace_steps} steps in {args.trace}")
    whole = timed["step"][1]
    rows = []
    for name, (compile_s, seconds, _, _) in timed.items():
        rec = dict(preset=args.preset, batch=args.batch, actions=args.actions, at_step=args.at_step,
                   phase=name, compile_s=compile_s, ms=1e3 * seconds, share_of_step=seconds / whole,
                   device=device)
        rows.append(rec)
        print(json.dumps(rec), flush=True)
        if args.json:
            with open(args.json, "a") as f:
                f.write(json.dumps(rec) + "\n")
    print(f"\n| phase | ms per batched call ({args.batch} attempts) | share of the step | compile s |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['phase']} | {r['ms']:.3f} | {r['share_of_step']:.2f} | {r['compile_s']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
