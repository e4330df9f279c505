"""One grasp policy for every brick pose, against a policy trained per pose.

    python -m benchmarks.grasp_pose --out=DIR                                  # CPU, grasp3_pose, plain MuJoCo
    python -m benchmarks.grasp_pose --action=7 --backend=mjx --batch=2000 ...  # grasp7_pose on a GPU
    python -m benchmarks.grasp_pose --policy=models/grasp3_pose --out=DIR      # re-check a saved policy

The brick lies anywhere on the tray: c = (x, y, yaw), x in [0.55, 0.65], y in [-0.05, 0.05],
any yaw (``grasp3_pose`` / ``grasp7_pose``, envs/grasp.py; METHOD.md §9). In one run:

* conditional: the seeds of ``--seeds`` (one vmapped program) train p(x | c) on a fresh brick
  pose per attempt every epoch; every ``--every`` epochs it is evaluated at the target's 100
  held-out poses (``eval_contexts``): the success of ``--eval_samples`` policy samples at each.
  At the end, at each held-out pose, the ``--top_k`` of ``--recheck_samples`` samples by
  surrogate are re-tried ``--retries`` times under pose noise (``experiments.sample``'s
  re-check: Gaussian, ``--retry_noise`` x the box width per dimension); with
  ``--smoothed_ranking`` K also the top-k by the surrogate averaged over K noisy copies of
  each sample (``experiments.sample.smoothed_scores``), re-tried with the same noise seeds, and
  with ``--oracle_poses`` N, at the first N poses, an oracle's top-k (every successful sample
  re-tried first, the k surest re-tried afresh): the most any ranking of those samples gives.
* baseline: the unconditional method with the same settings, trained at each of the first
  ``--baseline_contexts`` held-out poses (``ContextualTarget.at(c)``, one program vmapped
  over the poses), evaluated at its own pose every ``--every`` epochs.

"Attempts to the goal" are simulated attempts up to the first evaluation whose success of
policy samples reaches ``--goal`` (for the conditional run: the mean over the 100 poses; its
total; for the baseline: each pose's own run). The comparison per pose divides the
conditional's total by ``--per_poses`` (20): what the one policy costs per pose when a user
needs that many poses, against what one unconditional run costs for one pose.

Writes ``<out>/grasp_pose.json`` (settings, curves, per-seed rows with the per-pose values,
baseline rows, wall times, device) as it goes, ``poses_seed<S>.png`` (the grasps at the first
six held-out poses seen from above; with ``--render`` also ``poses_rendered_seed<S>.png``, the top
grasp by surrogate at each of them rendered: placed, closed, lifted) and prints a markdown table. ``--policy=DIR`` re-checks a
saved pose policy the same way instead (``<out>/recheck.json``, ``<out>/poses.png``, with
``--render`` ``<out>/poses_rendered.png``).
"""

from __future__ import annotations

import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from absl import app, flags

import envs
from benchmarks.curves import chunks, first_meeting, float_tuple
from experiments import configs
from experiments.records import command_line, write_json
from experiments.sample import oracle_choice, retry_outcomes, smoothed_scores, success_fn, surrogate_scores
from flowps_jax.train import make_trainer

FLAGS = flags.FLAGS
FIGURE_POSES = 6  # held-out poses drawn in poses*.png
ORACLE_SEED = 1000  # the oracle's choosing re-tries at pose j use seed ORACLE_SEED + j
flags.DEFINE_string("out", "/tmp/grasp_pose", "output directory")
flags.DEFINE_enum("action", "3", ["3", "7"], "grasp3_pose (px, py, yaw) or grasp7_pose (the 7-DOF grasp)")
flags.DEFINE_enum("backend", "mujoco", ["mujoco", "mjx"], "simulator: plain MuJoCo on the host threads or MJX")
flags.DEFINE_string("seeds", "0", "seeds of the conditional run (one vmapped program)")
flags.DEFINE_integer("epochs", 600, "conditional: epochs")
flags.DEFINE_integer("batch", 500, "attempts per epoch (both runs)")
flags.DEFINE_float("decay_epochs", 300.0, "epochs of the alpha ramp 1.0 -> 0.5 (both runs)")
flags.DEFINE_integer("hidden", 128, "width of the flow's conditioners (both runs)")
flags.DEFINE_string("surrogate", "128,128", "surrogate hidden widths (both runs)")
flags.DEFINE_integer("buffer", 512, "buffer size (both runs)")
flags.DEFINE_float("beta", 1.0, "M-projection weight (both runs)")
flags.DEFINE_float("flow_lr", 1e-3, "the flow's learning rate (both runs)")
flags.DEFINE_boolean("unscale", False, "the loss on the reward's own scale (both runs; models/grasp7 trains with it)")
flags.DEFINE_string("target_kwargs", "", "GraspConfig fields for the reward, k=v,... (both runs; e.g. models/grasp7's "
                    "success_low=0.0001,reward_l=0.009,reward_v=0.000025)")
flags.DEFINE_integer("context_encoding", 0, "conditional: Fourier frequencies K of the pose features the flow's "
                     "conditioners read (0: the features themselves; RunConfig.context_encoding)")
flags.DEFINE_integer("surrogate_context_encoding", 0, "conditional: the same for the surrogate's context input")
flags.DEFINE_integer("pretrain_steps", 1000, "pre-training steps to the uniform (both runs)")
flags.DEFINE_string("flow_lr_decay", "400,200,0.05", "start,length,factor: the flow's learning rate decay (both runs; "
                    "TrainConfig.flow_lr_decay, in epochs; empty: none)")
flags.DEFINE_integer("every", 100, "epochs between evaluations")
flags.DEFINE_integer("eval_samples", 200, "policy samples per pose and evaluation")
flags.DEFINE_integer("baseline_contexts", 5, "held-out poses with an unconditional run each (0: none)")
flags.DEFINE_integer("baseline_epochs", 400, "baseline: epochs per pose")
flags.DEFINE_float("goal", 0.8, "success of policy samples that counts as reaching the goal")
flags.DEFINE_integer("per_poses", 20, "poses the conditional run's attempts are shared over in the comparison")
flags.DEFINE_integer("recheck_samples", 500, "re-check: policy samples per pose ranked by surrogate")
flags.DEFINE_integer("top_k", 10, "re-check: top samples by surrogate per pose")
flags.DEFINE_integer("retries", 10, "re-check: noisy re-tries of each")
flags.DEFINE_float("retry_noise", 0.01, "re-check: noise, times the box width per dimension")
flags.DEFINE_integer("smoothed_ranking", 0, "re-check: also re-try the top-k by the surrogate averaged over this "
                     "many noisy copies of each sample under the re-try noise (experiments.sample "
                     "--smoothed_ranking; 0: off)")
flags.DEFINE_integer("oracle_poses", 0, "re-check: at the first N held-out poses also an oracle's top-k: the k "
                     "surest by --retries re-tries of every successful sample (own seeds), re-tried afresh; the "
                     "ceiling of any ranking of these samples (benchmarks/grasp_rankings.py's oracle; 0: off)")
flags.DEFINE_boolean("render", False, "also render the top grasp by surrogate at the first held-out poses "
                     "(poses_rendered*.png: placed, closed, lifted, the brick where it lies)")
flags.DEFINE_string("policy", "", "re-check a trained pose policy instead (a run directory or models/NAME): "
                    "its success and top-k re-tries at the 100 held-out poses, and poses.png; no training")


def run_config(contextual: bool, epochs: int) -> configs.RunConfig:
    """The RunConfig of either run (the pose target, or the plain grasp for the baseline's flow)."""
    name = f"grasp{FLAGS.action}" + ("_pose" if contextual else "")
    return configs.validate(configs.RunConfig(
        target=name, target_kwargs={**dict(configs.parse_kwargs(FLAGS.target_kwargs)), "backend": FLAGS.backend},
        epochs=epochs, batch=FLAGS.batch, beta=FLAGS.beta, flow_lr=FLAGS.flow_lr, unscale=FLAGS.unscale,
        decay_epochs=FLAGS.decay_epochs, alpha_start=1.0, alpha_end=0.5, pretrain_steps=FLAGS.pretrain_steps,
        hidden=FLAGS.hidden, surrogate_hidden=tuple(int(v) for v in FLAGS.surrogate.split(",")),
        buffer_size=FLAGS.buffer,
        flow_lr_decay=float_tuple("flow_lr_decay", FLAGS.flow_lr_decay, "start,length,factor"),
        context_encoding=FLAGS.context_encoding if contextual else 0,
        surrogate_context_encoding=FLAGS.surrogate_context_encoding if contextual else 0))


def recheck(built, state, contexts, key) -> tuple[dict, list, list]:
    """(per pose (J,): success of the policy samples and of the top-k by surrogate's noisy re-tries, the
    figure's panels at the first FIGURE_POSES poses, and there (c, the top grasp by surrogate as grasp7
    in the world frame, its success))."""
    target, flow = built.target, built.flow
    sur = built.trainer.surrogate
    n = FLAGS.recheck_samples

    @jax.jit
    def draw(params, sur_params, scale, e, k):
        x, _ = flow.sample_and_log_prob(params, k, n, context=e)
        f = surrogate_scores(sur, sur_params, scale, x, e)
        return x, f

    score = jax.jit(lambda xs, e: surrogate_scores(sur, state.sur_params, state.reward_scale, xs, e))
    top_k, batch = FLAGS.top_k, FLAGS.top_k * FLAGS.retries
    policy, retry, smoothed, oracle, panels, best = [], [], [], [], [], []
    for j, c in enumerate(np.asarray(contexts)):
        e = target.features(jnp.asarray(c)[None])[0]
        x, f = jax.device_get(draw(state.flow_params, state.sur_params, state.reward_scale, e,
                                   jax.random.fold_in(key, j)))
        x = np.asarray(x)
        at = target.at(c)
        succ = success_fn(at)
        ok = np.asarray(succ(x))
        policy.append(float(np.mean(ok)))
        order = np.argsort(-np.asarray(f), kind="stable")
        if j < FIGURE_POSES:  # the top grasp's verdict is its verdict among the samples: no second simulation
            x7 = np.asarray(at.info["to_grasp7"](x))
            panels.append((c, x7, ok, f"c = ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.2f}): {ok.mean():.2f}"))
            best.append((c, x7[order[0]], bool(ok[order[0]])))

        def retried(idx):  # every ranking's k grasps re-tried with the same seed j: only the choice differs
            _, retry_ok = retry_outcomes(succ, x[idx], target.low, target.high, retries=FLAGS.retries,
                                         noise=FLAGS.retry_noise, seed=j, batch=batch)
            return float(retry_ok.mean())

        retry.append(retried(order[:top_k]))
        if FLAGS.smoothed_ranking:
            s_bar = smoothed_scores(lambda xs: score(xs, e), x, target.low, target.high,
                                    noise=FLAGS.retry_noise, copies=FLAGS.smoothed_ranking, seed=j)
            smoothed.append(retried(np.argsort(-s_bar, kind="stable")[:top_k]))
        if j < FLAGS.oracle_poses:  # the oracle chooses by its own re-tries (seed ORACLE_SEED + j), then afresh
            top, _ = oracle_choice(succ, x, ok, target.low, target.high, top_k=top_k, retries=FLAGS.retries,
                                   noise=FLAGS.retry_noise, seed=ORACLE_SEED + j, batch=batch)
            oracle.append(retried(top) if len(top) else float("nan"))
    out = dict(policy_success=policy, top_retry_success=retry)
    if FLAGS.smoothed_ranking:
        out["top_smoothed_retry_success"] = smoothed
    if FLAGS.oracle_poses:
        out["top_oracle_retry_success"] = oracle
    return out, panels, best


def figure(panels, path, title) -> str:
    """``poses.png``: the policy's grasps at the first held-out poses, seen from above."""
    from flowps_jax import plotting
    from envs import grasp_model as gm

    return plotting.plot_pose_grasps(panels, path, half_size=gm.BRICK_HALF_SIZE[:2], suptitle=title)


def rendered_figure(best, config, path, title) -> str:
    """``--render``: the top grasp by surrogate at each of the first held-out poses, rendered
    (placed, closed, lifted; one row per pose, the brick where it lies)."""
    from envs.grasp import render_attempt
    from flowps_jax import plotting

    frames = os.path.join(os.path.dirname(os.path.abspath(path)), "frames")
    rows, titles = [], []
    for j, (c, x7, ok) in enumerate(best):
        rows.append(render_attempt(x7, config, os.path.join(frames, f"pose{j}"), brick_pose=c))
        titles.append(f"c = ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.2f})\n{'lifted' if ok else 'failed'}")
    return plotting.plot_image_grid(rows, path, row_titles=titles, col_titles=["placed", "closed", "lifted"],
                                    suptitle=title)


def run_conditional(seeds, log):
    cfg = run_config(True, FLAGS.epochs)
    built = configs.build(cfg)
    trainer = built.trainer
    keys = jnp.stack([jax.random.key(s) for s in seeds])
    hyper = jax.tree.map(lambda v: jnp.broadcast_to(v, (len(seeds),)), built.hyper)
    t0 = time.time()
    states = jax.jit(jax.vmap(trainer.init))(keys, hyper)
    chunk = jax.jit(jax.vmap(trainer.run_chunk, (0, None)), static_argnums=1)
    evaluate = jax.jit(jax.vmap(trainer.evaluate, (0, 0, None)), static_argnums=2)
    curve = []
    for n, done in chunks(cfg.epochs, FLAGS.every):
        states, _ = chunk(states, n)
        ev = jax.device_get(evaluate(states, jax.vmap(lambda k: jax.random.fold_in(k, 1))(states.key),
                                     FLAGS.eval_samples))
        curve.append(dict(epoch=done, evaluations=np.asarray(states.num_evaluations).tolist(),
                          success=ev["success_rate"].tolist(), success_min=ev["success_rate_min"].tolist(),
                          success_per_context=ev["success_rate_per_context"].tolist(),
                          wall_s=round(time.time() - t0, 1)))
        log(f"conditional epoch {done}: success over the poses {np.round(ev['success_rate'], 3)} "
            f"(worst {np.round(ev['success_rate_min'], 3)}), {curve[-1]['wall_s']} s")
        yield dict(config=cfg.to_dict(), curve=curve, unfinished=True)
    train_s = time.time() - t0
    rows = []
    contexts = built.target.eval_contexts
    for i, seed in enumerate(seeds):
        state = jax.tree.map(lambda v: v[i], states)
        t1 = time.time()
        re, panels, best = recheck(built, state, contexts, jax.random.fold_in(jax.random.key(seed), 99))
        figure(panels, os.path.join(FLAGS.out, f"poses_seed{seed}.png"),
               f"conditional seed {seed}, epoch {cfg.epochs}: {FLAGS.recheck_samples} samples per pose, "
               f"success per pose in the titles")
        if FLAGS.render:
            rendered_figure(best, built.target.info["config"], os.path.join(FLAGS.out, f"poses_rendered_seed{seed}.png"),
                            f"conditional seed {seed}: the top grasp by surrogate at {len(best)} held-out poses")
        evals = np.array([r["evaluations"][i] for r in curve])
        success = np.array([r["success"][i] for r in curve])
        rows.append(dict(seed=seed, success=float(success[-1]), success_min=float(curve[-1]["success_min"][i]),
                         evaluations=int(evals[-1]), evaluations_to_goal=first_meeting(evals, success >= FLAGS.goal),
                         recheck_policy_success_mean=float(np.mean(re["policy_success"])),
                         recheck_top_retry_median=float(np.median(re["top_retry_success"])),
                         recheck_top_retry_min=float(np.min(re["top_retry_success"])),
                         **{f"recheck_{k}": v for k, v in ranking_summary(re).items()},
                         recheck_s=round(time.time() - t1, 1), **re))
        log(f"conditional seed {seed}: re-check at {len(contexts)} poses: policy success "
            f"{rows[-1]['recheck_policy_success_mean']:.3f}, top-{FLAGS.top_k} x {FLAGS.retries} re-tries median "
            f"{rows[-1]['recheck_top_retry_median']:.3f} (worst pose {rows[-1]['recheck_top_retry_min']:.3f})"
            f"{ranking_text(ranking_summary(re))}")
    yield dict(config=cfg.to_dict(), curve=curve, rows=rows, train_s=round(train_s, 1))


def run_baseline(num, log):
    cfg = run_config(False, FLAGS.baseline_epochs)
    built = configs.build(cfg)  # the unconditional flow, its TrainConfig and Hyper
    pose_cfg = run_config(True, FLAGS.baseline_epochs)
    pose_target = envs.make_target(pose_cfg.target, **dict(pose_cfg.target_kwargs))  # with --target_kwargs
    contexts = jnp.asarray(pose_target.eval_contexts[:num])
    tc = built.trainer.config

    def trainer_at(c):
        return make_trainer(built.flow, pose_target.at(c), tc)

    keys = jnp.stack([jax.random.key(1000 + j) for j in range(num)])
    t0 = time.time()
    states = jax.jit(jax.vmap(lambda c, k: trainer_at(c).init(k, built.hyper)))(contexts, keys)
    chunk = jax.jit(jax.vmap(lambda c, s, n: trainer_at(c).run_chunk(s, n)[0], (0, 0, None)), static_argnums=2)
    evaluate = jax.jit(jax.vmap(lambda c, s: trainer_at(c).evaluate(s, jax.random.fold_in(s.key, 1),
                                                                    FLAGS.eval_samples)))
    curve = []
    for n, done in chunks(cfg.epochs, FLAGS.every):
        states = chunk(contexts, states, n)
        ev = jax.device_get(evaluate(contexts, states))
        curve.append(dict(epoch=done, evaluations=np.asarray(states.num_evaluations).tolist(),
                          success=ev["success_rate"].tolist(), wall_s=round(time.time() - t0, 1)))
        log(f"baseline epoch {done}: success at each pose {np.round(ev['success_rate'], 3)}, {curve[-1]['wall_s']} s")
        yield dict(config=cfg.to_dict(), curve=curve, unfinished=True)
    rows = []
    for j in range(num):
        evals = np.array([r["evaluations"][j] for r in curve])
        success = np.array([r["success"][j] for r in curve])
        rows.append(dict(context=np.asarray(contexts[j]).tolist(), success=float(success[-1]),
                         evaluations_to_goal=first_meeting(evals, success >= FLAGS.goal)))
    yield dict(config=cfg.to_dict(), curve=curve, rows=rows, wall_s=round(time.time() - t0, 1))


def main(argv):
    if len(argv) > 1:
        print(f"grasp_pose.py: error: unexpected arguments {argv[1:]}", file=sys.stderr)
        return 2
    try:
        seeds = [int(s) for s in FLAGS.seeds.split(",") if s.strip()]
        [int(v) for v in FLAGS.surrogate.split(",")]
    except ValueError:
        print(f"grasp_pose.py: error: --seeds and --surrogate must be comma-separated integers, got "
              f"{FLAGS.seeds!r} and {FLAGS.surrogate!r}", file=sys.stderr)
        return 2
    errors = [f"--{name} must be >= 1, got {FLAGS[name].value}"
              for name in ("epochs", "batch", "every", "eval_samples", "baseline_epochs", "per_poses",
                           "recheck_samples", "top_k", "retries") if FLAGS[name].value < 1]
    if FLAGS.smoothed_ranking < 0:
        errors.append(f"--smoothed_ranking must be >= 0 (0: off), got {FLAGS.smoothed_ranking}")
    if not 0 <= FLAGS.oracle_poses <= 100:
        errors.append(f"--oracle_poses must be in 0..100 (the held-out poses), got {FLAGS.oracle_poses}")
    if not seeds:
        errors.append("--seeds needs at least one seed")
    if not 0 <= FLAGS.baseline_contexts <= 100:
        errors.append(f"--baseline_contexts must be in 0..100 (the held-out poses), got {FLAGS.baseline_contexts}")
    if FLAGS.top_k > FLAGS.recheck_samples:
        errors.append(f"--top_k must be at most --recheck_samples={FLAGS.recheck_samples}, got {FLAGS.top_k}")
    if errors:
        print(f"grasp_pose.py: error: {errors[0]}", file=sys.stderr)
        return 2
    try:
        run_config(True, FLAGS.epochs)
    except configs.ConfigError as err:
        print(f"grasp_pose.py: error: {err}", file=sys.stderr)
        return 2
    os.makedirs(FLAGS.out, exist_ok=True)
    log = lambda m: print(m, flush=True)  # noqa: E731
    if FLAGS.policy:
        return recheck_policy(FLAGS.policy, log)
    log(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()})")
    result = dict(device=jax.devices()[0].device_kind, backend=jax.default_backend(), host=platform.node(),
                  date=time.strftime("%Y-%m-%d"), command=command_line(), goal=FLAGS.goal,
                  per_poses=FLAGS.per_poses, top_k=FLAGS.top_k, retries=FLAGS.retries, retry_noise=FLAGS.retry_noise)
    for name, run in (("conditional", run_conditional(seeds, log)),
                      ("baseline", run_baseline(FLAGS.baseline_contexts, log) if FLAGS.baseline_contexts else ())):
        for record in run:  # every record is written as it comes: a run cut short keeps its curve so far
            result[name] = record
            _write(result)
    log(table(result))
    return 0


def recheck_policy(workdir: str, log) -> int:
    """--policy: the re-check of a saved pose policy at the 100 held-out poses (``<out>/recheck.json``)."""
    from experiments.sample import load_run
    from flowps_jax import checkpoint as ckpt

    try:
        cfg, built, state = load_run(workdir, FLAGS.backend)
    except (ckpt.CheckpointError, configs.ConfigError) as err:
        print(f"grasp_pose.py: error: {err}", file=sys.stderr)
        return 1
    if cfg.target not in envs.GRASP_POSE_TARGET_NAMES:
        print(f"grasp_pose.py: error: --policy needs a grasp pose policy; {workdir} trained {cfg.target!r}",
              file=sys.stderr)
        return 1
    t0 = time.time()
    re, panels, best = recheck(built, state, built.target.eval_contexts, jax.random.key(99))
    figure(panels, os.path.join(FLAGS.out, "poses.png"),
           f"{workdir} ({cfg.target}): {FLAGS.recheck_samples} samples per pose, success per pose in the titles")
    if FLAGS.render:
        rendered_figure(best, built.target.info["config"], os.path.join(FLAGS.out, "poses_rendered.png"),
                        f"{workdir}: the top grasp by surrogate at {len(best)} held-out poses")
    policy, retry = np.asarray(re["policy_success"]), np.asarray(re["top_retry_success"])
    result = dict(policy=workdir, target=cfg.target, device=jax.devices()[0].device_kind, date=time.strftime("%Y-%m-%d"),
                  command=command_line(), backend=FLAGS.backend, recheck_samples=FLAGS.recheck_samples,
                  top_k=FLAGS.top_k, retries=FLAGS.retries, retry_noise=FLAGS.retry_noise,
                  policy_success_mean=float(policy.mean()), policy_success_min=float(policy.min()),
                  top_retry_median=float(np.median(retry)), top_retry_min=float(retry.min()),
                  smoothed_ranking=FLAGS.smoothed_ranking, oracle_poses=FLAGS.oracle_poses, **ranking_summary(re),
                  wall_s=round(time.time() - t0, 1), **re)
    write_json(os.path.join(FLAGS.out, "recheck.json"), result, indent=1, sort_keys=False, default=float)
    log(f"{workdir} at {len(policy)} held-out poses: success of {FLAGS.recheck_samples} policy samples mean "
        f"{policy.mean():.3f} (worst pose {policy.min():.3f}); top-{FLAGS.top_k} by surrogate x {FLAGS.retries} "
        f"re-tries median {np.median(retry):.3f} (worst pose {retry.min():.3f}){ranking_text(result)}; "
        f"{result['wall_s']} s")
    return 0


EXTRA_RANKINGS = (("smoothed", "by the smoothed surrogate"), ("oracle", "by the oracle"))


def ranking_summary(re) -> dict:
    """Median and worst pose of the re-tries of the smoothed and oracle rankings that ran
    (``top_<name>_retry_median`` / ``_min``; the oracle's over its --oracle_poses poses)."""
    out = {}
    for name, _ in EXTRA_RANKINGS:
        if f"top_{name}_retry_success" in re:
            v = np.asarray(re[f"top_{name}_retry_success"], np.float64)
            out[f"top_{name}_retry_median"] = float(np.nanmedian(v))
            out[f"top_{name}_retry_min"] = float(np.nanmin(v))
    return out


def ranking_text(summary) -> str:
    """The log line's part for the smoothed and oracle rankings ('' without them)."""
    return "".join(f"; {text} median {summary[f'top_{name}_retry_median']:.3f} (worst pose "
                   f"{summary[f'top_{name}_retry_min']:.3f})"
                   for name, text in EXTRA_RANKINGS if f"top_{name}_retry_median" in summary)


def _write(result) -> None:
    write_json(os.path.join(FLAGS.out, "grasp_pose.json"), result, indent=1, sort_keys=False, default=float)


def table(result) -> str:
    """Markdown summary of a grasp_pose.json record."""
    per = result["per_poses"]
    lines = [f"| run | success of policy samples, mean / worst pose | top-{result['top_k']} x {result['retries']} "
             f"re-tries, median / worst pose | attempts | to success >= {result['goal']:g} | per pose at {per} poses |",
             "|---|---|---|---|---|---|"]
    for r in result.get("conditional", {}).get("rows", []):
        to_goal = r["evaluations_to_goal"]
        lines.append(f"| conditional, seed {r['seed']} | {r['success']:.3f} / {r['success_min']:.3f} | "
                     f"{r['recheck_top_retry_median']:.3f} / {r['recheck_top_retry_min']:.3f} | "
                     f"{r['evaluations']:,} | {to_goal or '-'} | {f'{to_goal / per:,.0f}' if to_goal else '-'} |")
    base = result.get("baseline", {})
    if base.get("rows"):
        rows = base["rows"]
        success = np.array([r["success"] for r in rows])
        reached = [r["evaluations_to_goal"] for r in rows if r["evaluations_to_goal"] is not None]
        med = f"{int(np.median(reached)):,} (median of {len(reached)} of {len(rows)})" if reached else "-"
        lines.append(f"| baseline, one run per pose ({len(rows)}) | {success.mean():.3f} / {success.min():.3f} "
                     f"(each at its own pose) | - | {int(base['curve'][-1]['evaluations'][0]):,} per pose | "
                     f"{med} per pose | {med} |")
    return "\n".join(lines)


if __name__ == "__main__":
    app.run(main)
