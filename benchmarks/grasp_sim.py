"""Grasp-simulation benchmark: MJX vs plain MuJoCo (all host threads) [vs PyBullet, one core].

For each physics preset and batch size it reports, on the machine it runs on:
  * MJX (the JAX backend on the default JAX device): compile time of the batched rollout,
    attempts/s and physics steps/s of the full reward call (guards, start test, all steps,
    success test, reward);
  * plain MuJoCo through ``mujoco.rollout`` on all CPU threads: attempts/s and steps/s of the
    stepping alone and of the whole reference (with its Python-side start and end tests);
  * the ratio MJX / plain MuJoCo (stepping alone: the fairer, harder yardstick);
  * agreement of the success flags of MJX and plain MuJoCo on 2,000 near-brick actions
    (TCP within 1 cm of the brick's centre, roll and pitch within 0.3 rad, any yaw
    and gap) and on 2,000 such actions that start free of penetration; with
    ``--poses=default,random`` also with the brick at a random pose per attempt (grasp7_pose:
    the same near-brick draws moved with poses uniform over the context range, MJX's
    ``make_pose_rollout`` against the reference with the same poses);
  * with ``--policies=DIR,...`` the same agreement on each policy's own samples (the
    distribution a training run feeds the simulator): ``--policy_samples`` draws of the
    policy in DIR (a run or shipped work directory), all of them and those that start free,
    with the successes only one simulator grants;
  * optionally PyBullet on one core, the thesis's engine (``--pybullet``; needs the ``bench``
    extra), the same scene from primitives (benchmarks/grasp_pybullet.py).

Usage:
  python benchmarks/grasp_sim.py --presets=default --batches=2000,8192 --agreement=2000
  python benchmarks/grasp_sim.py --presets=default,it4 --batches=256 --agreement=0   # CPU
  python benchmarks/grasp_sim.py --batches=200 --agreement=200 --skip_timing --poses=default,random
  python benchmarks/grasp_sim.py --batches=500 --agreement=0 --skip_timing --policies=models/grasp7
A markdown table is printed last; ``--json`` appends one JSON line per measurement.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

_T62 = dict(close_time=0.1, lift_time=0.1, hold_time=0.05)
_IT4 = dict(iterations=4, ls_iterations=4)
_LEAN = dict(use_stud_pairs=False, finger_condim_floor=1)
#: The earlier default ("soft40"): 40 steps of 5 ms, pyramidal cones, Newton 8/4, contact
#: time constant 2 dt = 10 ms, impedance 0.9..0.95, fingers closing at 0.4 m/s, studs simulated.
_SOFT40 = dict(timestep=0.005, cone="pyramidal", iterations=8, ls_iterations=4,
               contact_timeconst=0.0, contact_solimp=(0.9, 0.95, 0.001), finger_damping=5.0,
               close_time=0.09, use_stud_pairs=True, contact_stiffness=0.0,
               contact_damping=0.0, pad_friction=1.0, finger_condim_floor=3)
#: Stiff contacts: 4 ms steps, contact time constant 8 ms, impedance 0.95..0.99, fingers
#: closing at 0.2 m/s (damping 10 N s/m) for 0.17 s: 70 steps.
_STIFF = dict(timestep=0.004, contact_timeconst=0.008, contact_solimp=(0.95, 0.99, 0.001),
              finger_damping=10.0, close_time=0.17, contact_stiffness=0.0, contact_damping=0.0,
              pad_friction=1.0)


#: The firm contact spring: MuJoCo's direct solref (-stiffness, -damping), 3/4 of the (8 ms, 1)
#: spring (-15625, -250) with its damping.
_FIRM_SPRING = dict(contact_stiffness=11719.0, contact_damping=250.0)


def _stiff(cone, iterations, ls_iterations, studs, condim_floor=3):
    return dict(_STIFF, cone=cone, iterations=iterations, ls_iterations=ls_iterations,
                use_stud_pairs=studs, finger_condim_floor=condim_floor)


#: The physics configurations compared (GraspConfig overrides); docs/grasp.md and
#: benchmarks/grasp_sim.md record what each one measured.
PRESETS = {
    # GraspConfig() (2026-12-23 on): firm_pyramidal_lean
    "default": {},
    # firm pads (pad-brick friction 1.5, the contact spring at 3/4 of the (8 ms, 1) one's,
    # given directly as MuJoCo's solref (-stiffness, -damping) = (-11719 /s^2, -250 /s); the
    # (8 ms, 1) form is (-15625, -250)) with pyramidal cones, no stud pairs, frictionless
    # finger-floor contacts, Newton 4 / line search 2: GraspConfig()'s fields written out
    "firm_pyramidal_lean": dict(_stiff("pyramidal", 4, 2, False, 1), pad_friction=1.5,
                                **_FIRM_SPRING),
    # the default of 2026-12-16 .. 2026-12-22: stiff contacts (8 ms, 1), elliptic cones,
    # Newton 4 / line search 2, no stud pairs, pad friction 1.0
    "stiff_elliptic_nostuds_ls2": _stiff("elliptic", 4, 2, False),
    "stiff_elliptic_nostuds": _stiff("elliptic", 4, 4, False),
    "stiff_elliptic": _stiff("elliptic", 8, 4, True),
    "stiff_elliptic_it4": _stiff("elliptic", 4, 4, True),
    "stiff_elliptic_it4_ls2": _stiff("elliptic", 4, 2, True),
    "stiff_elliptic_it2": _stiff("elliptic", 2, 4, True),
    "stiff_pyramidal": _stiff("pyramidal", 8, 4, True),
    # pyramidal cones, no stud pairs, frictionless finger-floor contacts (MJX has no condim-1
    # contact with elliptic cones): the default's program, with the (8 ms, 1) pads
    "stiff_pyramidal_lean": _stiff("pyramidal", 4, 4, False, 1),
    "stiff_pyramidal_lean_ls2": _stiff("pyramidal", 4, 2, False, 1),
    # stiff_elliptic_nostuds_ls2 with firmer pads: pad-brick friction 1.3 (a rubber pad on
    # ABS) and the firm spring above: the brick slips less in the pads and is kicked less when
    # both pads meet it. With friction 1.5 (firm_pads_mu15) 2 of 5,400 attempts went deeper
    # than 3 mm (stiff_elliptic_nostuds_ls2: 19), with friction 1.3 as few on the set it was
    # chosen on but not on another (benchmarks/grasp_sim.md, "Impacts without more steps")
    "firm_pads": dict(_stiff("elliptic", 4, 2, False), pad_friction=1.3, **_FIRM_SPRING),
    "firm_pads_mu15": dict(_stiff("elliptic", 4, 2, False), pad_friction=1.5, **_FIRM_SPRING),
    # the earlier default and its variants
    "soft40": _SOFT40,
    # the first three defaults (62 steps of 4 ms; implicit joint damping, finger kp 4000)
    "v1_dt4_it8": dict(_SOFT40, timestep=0.004, iterations=8, ls_iterations=8,
                       implicit_damping=True, finger_kp=4000.0,
                       contact_solimp=(0.95, 0.99, 0.001), **_T62),
    "v2_dt4_it8": dict(_SOFT40, timestep=0.004, iterations=8, ls_iterations=8,
                       implicit_damping=True, finger_kp=4000.0, **_T62),
    "v3_dt4_it8": dict(_SOFT40, timestep=0.004, iterations=8, ls_iterations=8, **_T62),
    "dt4_it4": dict(_SOFT40, timestep=0.004, **_IT4, **_T62),
    "dt4_it6": dict(_SOFT40, timestep=0.004, iterations=6, ls_iterations=6, **_T62),
    "it8_ls8": dict(_SOFT40, iterations=8, ls_iterations=8),
    "it6_ls4": dict(_SOFT40, iterations=6, ls_iterations=4),
    "it4_ls4": dict(_SOFT40, **_IT4),
    "lean": dict(_SOFT40, **_LEAN),
    "fast": dict(_SOFT40, **_IT4, **_LEAN),
    "elliptic": dict(_SOFT40, cone="elliptic"),
    "tf32": dict(_SOFT40, matmul_precision="default"),
    "cg": dict(_SOFT40, solver="cg"),
}


def near_brick_sets(runner, n: int, seed: int = 0):
    """(agreement set (n, 7), free-start set (n, 7)) of near-brick actions."""
    agree, _, free, _ = _near_brick_sets(runner, n, seed, poses=False)
    return agree, free


def near_brick_pose_sets(runner, n: int, seed: int = 0):
    """(agreement set (n, 7), its brick poses (n, 3), free-start set, its poses): the draws of
    ``near_brick_sets`` (the same relative grasps for the same seed) moved with brick poses
    uniform over the context range (``grasp_model.actions_at_pose``); "free" is judged at
    each attempt's own pose."""
    return _near_brick_sets(runner, n, seed, poses=True)


def _near_brick_sets(runner, n: int, seed: int, poses: bool):
    from envs import grasp_model as gm

    rng = np.random.default_rng(seed)
    pose_rng = np.random.default_rng([seed, 1])

    def draw(m):
        x = gm.near_brick_actions(rng, m)
        if not poses:
            return x, None
        c = pose_rng.uniform(gm.CONTEXT_LOW, gm.CONTEXT_HIGH, (m, 3)).astype(np.float32)
        return gm.actions_at_pose(x, c), c

    agree, c_agree = draw(n)
    free, c_free, have = [], [], 0
    while have < n:
        x, c = draw(4 * n)
        keep = ~runner.prepare(x, c)[2]
        free.append(x[keep])
        c_free.append(c[keep] if poses else None)
        have += int(keep.sum())
    free = np.concatenate(free)[:n]
    return agree, c_agree, free, np.concatenate(c_free)[:n] if poses else None


def time_mjx(rollout, x, repeats: int):
    import jax

    start = time.perf_counter()
    out = jax.block_until_ready(rollout(x))
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(rollout(x))
        times.append(time.perf_counter() - start)
    return compile_s, float(np.median(times)), out


def time_reference(runner, x, repeats: int):
    x_safe, finite_in, pen, state0, ctrl = runner.prepare(x)
    step_times, total_times = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        runner(x)
        total_times.append(time.perf_counter() - start)
        runner.simulate(state0, ctrl)
        step_times.append(runner.last_rollout_seconds)
    return float(np.median(step_times)), float(np.median(total_times))


def preset_names(parser, text: str) -> list:
    """The comma-separated preset names of ``text``; ``parser.error`` for an unknown one."""
    presets = [p for p in text.split(",") if p]
    unknown = [p for p in presets if p not in PRESETS]
    if unknown:
        parser.error(f"unknown presets {unknown}; known: {sorted(PRESETS)}")
    return presets


def device_name() -> str:
    """'platform:device kind' of the default JAX device."""
    import jax

    device = jax.devices()[0]
    return f"{device.platform}:{getattr(device, 'device_kind', device.platform)}"


def mjx_success(rollout, x, chunk: int, c=None) -> np.ndarray:
    """MJX success flags of x (N, 7) [at brick poses c (N, 3)], the batch fixed at ``chunk``
    (the last one padded)."""
    import jax

    def padded(a):
        pad = (-len(a)) % chunk
        return np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a

    inputs = [padded(x)] + ([] if c is None else [padded(c)])
    return np.concatenate([np.asarray(jax.block_until_ready(
        rollout(*(a[i:i + chunk] for a in inputs)))[1])
        for i in range(0, len(inputs[0]), chunk)])[:len(x)]


def agreement(rollout, runner, x, chunk: int, c=None):
    """Share of equal success flags, MJX vs plain MuJoCo, with the MJX batch fixed at chunk
    (at brick poses c when given: ``rollout`` is then a pose rollout)."""
    success = mjx_success(rollout, x, chunk, c)
    _, ref_success, ref_info = runner(x, c)
    return {"agree": float(np.mean(success == ref_success)),
            "success_mjx": float(success.mean()), "success_mujoco": float(ref_success.mean()),
            "start_penetration": float(ref_info["start_penetration"].mean())}


def policy_samples(workdir: str, n: int, seed: int = 5) -> np.ndarray:
    """n samples (n, 7) of the grasp7 policy in ``workdir`` (``experiments.sample.load_run``); an
    unreadable run or another target exits 1 with a one-line error, as experiments.sample does."""
    import jax

    from experiments import configs, sample
    from flowps_jax import checkpoint as ckpt

    try:
        cfg, built, state = sample.load_run(workdir, "mujoco")
    except (ckpt.CheckpointError, configs.ConfigError) as err:
        raise SystemExit(f"grasp_sim.py: error: {err}") from None
    if cfg.target != "grasp7":
        raise SystemExit(f"grasp_sim.py: error: --policies takes grasp7 runs; {workdir} trained {cfg.target!r}")
    x, _ = jax.jit(built.flow.sample_and_log_prob, static_argnums=2)(state.flow_params, jax.random.key(seed), n)
    return np.asarray(x, np.float32)


def policy_agreement(rollout, runner, x, chunk: int) -> dict:
    """MJX against plain MuJoCo on a policy's samples x (N, 7): for all of them and for those
    that start free (by the reference's start test), the agreement of the success flags, each simulator's success
    share and the shares of successes only MJX / only MuJoCo grants."""
    success = mjx_success(rollout, x, chunk)
    _, ref_success, ref_info = runner(x)
    pen = ref_info["start_penetration"]
    out = {"start_penetration": float(pen.mean()), "free_count": int((~pen).sum())}
    for name, m in (("all", np.ones(len(x), bool)), ("free", ~pen)):
        a, b = success[m], ref_success[m]
        out.update({f"{name}_agree": float(np.mean(a == b)), f"{name}_success_mjx": float(a.mean()),
                    f"{name}_success_mujoco": float(b.mean()), f"{name}_mjx_only": float(np.mean(a & ~b)),
                    f"{name}_mujoco_only": float(np.mean(b & ~a))})
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--presets", default="default")
    parser.add_argument("--batches", default="2000,8192")
    parser.add_argument("--first_only_batches", default="",
                        help="extra batch sizes timed for the first preset only")
    parser.add_argument("--agreement", type=int, default=2000,
                        help="near-brick actions per agreement set (0: skip)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="plain MuJoCo threads (0: all)")
    parser.add_argument("--pybullet", action="store_true")
    parser.add_argument("--pybullet_attempts", type=int, default=100)
    parser.add_argument("--time_budget", type=float, default=0.0,
                        help="skip remaining presets after this many seconds (0: none)")
    parser.add_argument("--skip_timing", action="store_true",
                        help="agreement only (batch = the MJX chunk size), e.g. on a CPU")
    parser.add_argument("--poses", default="default",
                        help="brick poses of the agreement sets: default, random (one per "
                             "attempt, uniform over grasp7_pose's range) or both")
    parser.add_argument("--policies", default="",
                        help="comma-separated grasp7 work directories: agreement on their own samples")
    parser.add_argument("--policy_samples", type=int, default=2000, help="samples per policy")
    parser.add_argument("--json", default="")
    args = parser.parse_args(argv)
    policies = [p for p in args.policies.split(",") if p]
    missing = [p for p in policies if not os.path.isdir(p)]
    if missing:
        parser.error(f"--policies: no such work directory {missing[0]!r}")
    if args.policy_samples < 1:
        parser.error(f"--policy_samples must be >= 1, got {args.policy_samples}")
    pose_modes = [p for p in args.poses.split(",") if p]
    if not pose_modes or set(pose_modes) - {"default", "random"}:
        parser.error(f"--poses takes default, random or both, got {args.poses!r}")

    import jax

    from envs import grasp
    from envs.grasp_reference import ReferenceRunner

    presets = preset_names(parser, args.presets)
    # each policy sampled once (the samples do not depend on the preset), before any simulator is built
    policy_x = {workdir: policy_samples(workdir, args.policy_samples) for workdir in policies}
    batches = [int(b) for b in args.batches.split(",") if b]
    first_only = [int(b) for b in args.first_only_batches.split(",") if b]
    threads = args.threads or os.cpu_count() or 1
    device = device_name()
    print(f"# JAX {jax.__version__} on {device}; plain MuJoCo on {threads} threads "
          f"(os.cpu_count() = {os.cpu_count()})", flush=True)
    rows = []
    t_begin = time.perf_counter()

    def emit(record):
        record.update(device=device, threads=threads)
        rows.append(record)
        print(json.dumps(record), flush=True)
        if args.json:
            with open(args.json, "a") as f:
                f.write(json.dumps(record) + "\n")

    for preset in presets:
        if args.time_budget and time.perf_counter() - t_begin > args.time_budget:
            print(f"# time budget spent; skipping {preset}", flush=True)
            continue
        config = dataclasses.replace(grasp.GraspConfig(), **PRESETS[preset])
        rollout = grasp.make_rollout(config)
        steps = config.num_steps
        with ReferenceRunner(config, threads) as runner:
            agree_set = free_set = None
            if args.agreement:
                agree_set, free_set = near_brick_sets(runner, args.agreement)
            rng = np.random.default_rng(1)
            for batch in batches + (first_only if preset == presets[0] else []):
                # the timed actions: near-brick ones that start free, as in training late on
                x = free_set if free_set is not None else near_brick_sets(runner, batch)[1]
                x = np.resize(x, (batch, 7)) if len(x) != batch else x
                x = x + rng.normal(scale=1e-4, size=x.shape).astype(np.float32)
                record = dict(preset=preset, batch=batch, steps=steps)
                if not args.skip_timing:
                    compile_s, mjx_s, _ = time_mjx(rollout, x, args.repeats)
                    step_s, total_s = time_reference(runner, x, args.repeats)
                    record.update(compile_s=compile_s, mjx_attempts_s=batch / mjx_s,
                                  mjx_steps_s=batch * steps / mjx_s,
                                  mujoco_attempts_s=batch / step_s,
                                  mujoco_steps_s=batch * steps / step_s,
                                  mujoco_total_attempts_s=batch / total_s,
                                  ratio=step_s / mjx_s)
                if args.agreement and batch == batches[0] and "default" in pose_modes:
                    for name, xs in (("all", agree_set), ("free", free_set)):
                        for key, value in agreement(rollout, runner, xs, batch).items():
                            record[f"{name}_{key}"] = value
                if args.skip_timing and (not args.agreement or "default" not in pose_modes):
                    continue
                emit(record)
            if args.agreement and "random" in pose_modes:
                pose_rollout = grasp.make_pose_rollout(config)
                x_all, c_all, x_free, c_free = near_brick_pose_sets(runner, args.agreement)
                record = dict(preset=preset, batch=batches[0], steps=steps, poses="random")
                for name, xs, cs in (("all", x_all, c_all), ("free", x_free, c_free)):
                    for key, value in agreement(pose_rollout, runner, xs, batches[0], cs).items():
                        record[f"{name}_{key}"] = value
                emit(record)
            for workdir, x in policy_x.items():
                record = dict(preset=preset, batch=batches[0], steps=steps, policy=workdir,
                              samples=len(x), **policy_agreement(rollout, runner, x, batches[0]))
                emit(record)
    if args.pybullet:
        from benchmarks import grasp_pybullet

        config = dataclasses.replace(grasp.GraspConfig(), **PRESETS[presets[0]])
        with ReferenceRunner(config, 1) as runner:
            x = near_brick_sets(runner, args.pybullet_attempts)[1]
            pb = grasp_pybullet.time_attempts(x, config)
            _, ref_success, _ = runner(x)
            start = time.perf_counter()
            runner(x)
            one_core = len(x) / (time.perf_counter() - start)
        emit(dict(preset=presets[0], batch=len(x), steps=config.num_steps,
                  pybullet_attempts_s=pb["attempts_s"], pybullet_success=pb["success_rate"],
                  pybullet_agree_mujoco=float(np.mean(pb["success"] == ref_success)),
                  mujoco_one_core_attempts_s=one_core))

    print()
    print("| preset | batch | steps | compile s | MJX att/s | MJX steps/s | MuJoCo att/s "
          "(step) | MuJoCo att/s (total) | MJX/MuJoCo | agree all | agree free | "
          "success free (MJX/MuJoCo) |")
    print("|---" * 12 + "|")
    for r in rows:
        if "pybullet_attempts_s" in r or "policy" in r:
            continue
        if "mjx_attempts_s" not in r:
            r = dict(r, compile_s=float("nan"), mjx_attempts_s=float("nan"),
                     mjx_steps_s=float("nan"), mujoco_attempts_s=float("nan"),
                     mujoco_total_attempts_s=float("nan"), ratio=float("nan"))
        agree_i = f"{r['all_agree']:.3f}" if "all_agree" in r else ""
        agree_f = f"{r['free_agree']:.3f}" if "free_agree" in r else ""
        succ = (f"{r['free_success_mjx']:.3f}/{r['free_success_mujoco']:.3f}"
                if "free_success_mjx" in r else "")
        label = r["preset"] + (" (random brick poses)" if r.get("poses") == "random" else "")
        print(f"| {label} | {r['batch']} | {r['steps']} | {r['compile_s']:.1f} | "
              f"{r['mjx_attempts_s']:,.0f} | {r['mjx_steps_s']:,.0f} | "
              f"{r['mujoco_attempts_s']:,.0f} | {r['mujoco_total_attempts_s']:,.0f} | "
              f"{r['ratio']:.2f} | {agree_i} | {agree_f} | {succ} |")
    if policies:
        print("\n| preset | policy | samples | start in penetration | agree all | agree free | "
              "success free (MJX / MuJoCo) | only MJX / only MuJoCo (free) |")
        print("|---" * 8 + "|")
        for r in rows:
            if "policy" in r:
                print(f"| {r['preset']} | {r['policy']} | {r['samples']} | {r['start_penetration']:.3f} | "
                      f"{r['all_agree']:.4f} | {r['free_agree']:.4f} | {r['free_success_mjx']:.3f} / "
                      f"{r['free_success_mujoco']:.3f} | {r['free_mjx_only']:.3f} / {r['free_mujoco_only']:.3f} |")
    for r in rows:
        if "pybullet_attempts_s" in r:
            print(f"\nPyBullet, one core: {r['pybullet_attempts_s']:.1f} attempts/s "
                  f"(plain MuJoCo one core {r['mujoco_one_core_attempts_s']:.1f}); success "
                  f"{r['pybullet_success']:.2f}, agreement with MuJoCo "
                  f"{r['pybullet_agree_mujoco']:.2f} on {r['batch']} free near-brick actions")
    print(f"\n# device: {device}; host threads: {threads}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
