"""One conditional policy for every rotation of the gmm, against a policy trained per context.

    python -m benchmarks.gmm_rot --cond_curriculum=0.02,1500 --cond_without_curriculum \
        --out=benchmarks/results/gmm_rot_gpu                                # the full run (GPU)
    python -m benchmarks.gmm_rot --quick --seeds=0 --baseline_contexts=2 --eval_samples=1000   # CPU check

``gmm_rot`` (envs/contextual.py, METHOD.md §9): q~(x | c) is the thesis's gmm rotated by c in
[0, 2 pi). In one run, as vmapped programs:

* conditional: the seeds of ``--seeds`` (one program) train p(x | c) on fresh contexts every
  epoch (``--cond_*`` settings); every ``--every`` epochs it is evaluated at the target's J
  held-out contexts (``eval_contexts``, J = ``--contexts``), METHOD §6's yardsticks at each.
  With ``--cond_curriculum=W0,E`` the conditional run draws its training angles from
  U[0, 2 pi w(t)), w rising linearly from W0 to 1 over the first E epochs
  (``TrainConfig.context_curriculum``); ``--cond_without_curriculum`` adds the same run
  without it as a same-run baseline (record ``conditional_without_curriculum``), the two
  programs taking turns every ``--every`` epochs; ``--cond_reference`` adds, in the same way,
  the run with the buffer's and the M-projection's flags (``--quick_buffer`` or ``--cond_buffer``,
  ``--cond_radius``, ``--cond_beta``, ``--cond_beta_ramp``, ``--cond_flow_steps``) and the flow's
  schedule flags (``--cond_alpha_end``, ``--cond_flow_lr_decay``) at their defaults
  (record ``conditional_reference``), the same-run baseline of a change to them;
* baseline: the unconditional method (the README main job's settings, ``configs.MAIN_JOB``)
  trained separately at each of the first ``--baseline_contexts`` held-out contexts
  (``ContextualTarget.at(c)``, one program vmapped over the contexts), evaluated at its own
  context every ``--every`` epochs.

The goal (METHOD §9) is coverage 1.0 and precision >= 0.9 at the held-out contexts. "Attempts
to the goal" are reward evaluations up to the first evaluation that meets it: for the
conditional run its total (the goal met by the mean over the J contexts, and by every one of
them), for the baseline each context's own run.

The full run (the flag defaults: 4 seeds x 3,000 epochs x 2,000 pairs for the conditional,
20 contexts x 1,000 epochs x 500 for the baseline, evaluations every 100 epochs) is sized
for one GPU; ``--quick`` is a CPU check of the same programs at a small budget. Writes ``<out>/gmm_rot.json`` (settings,
curves, per-seed and per-context rows, wall times, device) and prints a markdown table.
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
from flowps_jax.flows import make_flow
from flowps_jax.train import default_hyper, make_trainer

FLAGS = flags.FLAGS
flags.DEFINE_string("out", "/tmp/gmm_rot", "output directory")
flags.DEFINE_string("seeds", "0,1,2,3", "seeds of the conditional run (one vmapped program)")
flags.DEFINE_integer("contexts", 25, "held-out contexts J of the conditional's evaluation")
flags.DEFINE_integer("baseline_contexts", 20, "held-out contexts with an unconditional run each (0: none)")
flags.DEFINE_integer("every", 100, "epochs between evaluations")
flags.DEFINE_integer("eval_samples", 2000, "policy samples per context and evaluation")
flags.DEFINE_integer("cond_epochs", 3000, "conditional: epochs")
flags.DEFINE_integer("cond_batch", 2000, "conditional: samples (and contexts) per epoch")
flags.DEFINE_float("cond_decay_epochs", 1000.0, "conditional: epochs of the alpha ramp 0.9 -> 0.5")
flags.DEFINE_integer("cond_hidden", 128, "conditional: width of the flow's conditioners")
flags.DEFINE_integer("cond_layers", 8, "conditional: coupling layers")
flags.DEFINE_string("cond_surrogate", "256,256", "conditional: surrogate hidden widths")
flags.DEFINE_integer("cond_buffer", 1024, "conditional: buffer size (pairs)")
flags.DEFINE_float("cond_alpha_end", 0.5, "conditional: the entropy weight alpha after its ramp from 0.9 (main job: 0.5)")
flags.DEFINE_string("cond_flow_lr_decay", "", "conditional: start,length,factor of the flow's learning-rate decay "
                    "(TrainConfig.flow_lr_decay; empty: constant, the main job's)")
flags.DEFINE_float("cond_beta", 20.0, "conditional: M-projection weight")
flags.DEFINE_float("cond_radius", 0.01, "conditional: duplicate radius of the buffer in the joint box of (x, e(c)) "
                   "(main job: 0.01)")
flags.DEFINE_integer("cond_actions", 1, "conditional: actions per context each epoch")
flags.DEFINE_integer("cond_inner_iters", 12, "conditional: surrogate Adam steps per epoch (main job: 12)")
flags.DEFINE_integer("cond_flow_steps", 1, "conditional: flow Adam steps per epoch on its surrogate and buffer "
                     "(TrainConfig.flow_steps; main job: 1)")
flags.DEFINE_string("cond_beta_ramp", "", "conditional: the M-projection weight's geometric ramp f0,length "
                    "(TrainConfig.beta_ramp: from f0*beta to beta over that many epochs once it switches on; "
                    "default: beta at once)")
flags.DEFINE_boolean("cond_m_from_start", False, "conditional: the M-projection weight beta from the first epoch "
                     "(main job: 0 until alpha's decay ends)")
flags.DEFINE_string("cond_curriculum", "", "conditional: the context curriculum w0,epochs (TrainConfig."
                    "context_curriculum: training angles U[0, 2 pi w), w rising linearly from w0 to 1 over the first "
                    "epochs; default: none)")
flags.DEFINE_boolean("cond_without_curriculum", False, "with --cond_curriculum: also train the conditional run without "
                     "it, in the same invocation (the same-run baseline; its record is 'conditional_without_curriculum')")
flags.DEFINE_integer("cond_context_encoding", 0, "conditional: Fourier frequencies K of the context features the "
                     "flow's conditioners see (RunConfig.context_encoding; 0: (cos c, sin c) as they are)")
flags.DEFINE_integer("cond_surrogate_encoding", 0, "conditional: Fourier frequencies K of the context features "
                     "the surrogate sees (RunConfig.surrogate_context_encoding; 0: as they are)")
flags.DEFINE_boolean("cond_without_encoding", False, "with --cond_context_encoding: also train the conditional run "
                     "with the features as they are (K = 0) in the same invocation, the same-run baseline")
flags.DEFINE_integer("quick_epochs", 500, "epochs of both runs under --quick")
flags.DEFINE_integer("quick_buffer", 512, "conditional: buffer size (pairs) under --quick")
flags.DEFINE_boolean("cond_reference", False, "also train the conditional run with the buffer's and the "
                     "M-projection's flag defaults (--quick_buffer / --cond_buffer, --cond_radius, --cond_beta, "
                     "--cond_beta_ramp and --cond_flow_steps at their defaults), in the same invocation: the same-run baseline of a change to them (its record is 'conditional_reference')")
flags.DEFINE_integer("baseline_epochs", 1000, "baseline: epochs per context (main job: 1,000)")
flags.DEFINE_boolean("conditional", True, "train the conditional run (--noconditional: the baseline alone)")
flags.DEFINE_boolean("quick", False, "CPU check: 500 epochs of 500 for both runs, the conditional's flow of "
                     "width 64 and a 128x128 surrogate (overrides the budget flags)")

GOAL_COVERAGE, GOAL_PRECISION = 1.0, 0.9


def _cond_config(quick: bool) -> configs.RunConfig:
    """The conditional run's RunConfig: the main job's algorithm settings with a wider flow,
    surrogate and buffer (the pairs spread over the context circle)."""
    if quick:
        over = dict(epochs=FLAGS.quick_epochs, batch=500, decay_epochs=200.0, hidden=64, num_layers=8,
                    surrogate_hidden=(128, 128), buffer_size=FLAGS.quick_buffer)
    else:
        over = dict(epochs=FLAGS.cond_epochs, batch=FLAGS.cond_batch, decay_epochs=FLAGS.cond_decay_epochs,
                    hidden=FLAGS.cond_hidden, num_layers=FLAGS.cond_layers,
                    surrogate_hidden=tuple(int(v) for v in FLAGS.cond_surrogate.split(",")),
                    buffer_size=FLAGS.cond_buffer)
    p_c = configs.pc_of_radius(FLAGS.cond_radius)
    curriculum = float_tuple("cond_curriculum", FLAGS.cond_curriculum, "w0,epochs")
    ramp = float_tuple("cond_beta_ramp", FLAGS.cond_beta_ramp, "f0,length")
    lr_decay = float_tuple("cond_flow_lr_decay", FLAGS.cond_flow_lr_decay, "start,length,factor")
    return configs.main_job(target="gmm_rot", target_kwargs=dict(num_eval_contexts=FLAGS.contexts),
                            beta=FLAGS.cond_beta, alpha_end=FLAGS.cond_alpha_end, flow_lr_decay=lr_decay,
                            p_c=p_c, actions_per_context=FLAGS.cond_actions,
                            inner_iters=FLAGS.cond_inner_iters, flow_steps=FLAGS.cond_flow_steps,
                            m_projection_from_start=FLAGS.cond_m_from_start,
                            context_curriculum=curriculum, beta_ramp=ramp,
                            context_encoding=FLAGS.cond_context_encoding,
                            surrogate_context_encoding=FLAGS.cond_surrogate_encoding, **over)


def _meets(cov, prec):
    return (np.asarray(cov) >= GOAL_COVERAGE - 1e-6) & (np.asarray(prec) >= GOAL_PRECISION)


def run_conditional(cfg: configs.RunConfig, seeds, every, eval_samples, log, name="conditional"):
    """Trains and evaluates the seeds as one program, a generator: it yields the curve so far
    after every evaluation (so that several runs can take turns, ``main``) and returns
    (rows, curve, wall seconds). Wall times count this run's own time, not the turns of others."""
    built = configs.build(cfg)
    trainer = built.trainer
    keys = jnp.stack([jax.random.key(s) for s in seeds])
    hyper = jax.tree.map(lambda v: jnp.broadcast_to(v, (len(seeds),)), built.hyper)
    t0 = time.time()  # moved forward by the time spent in other runs' turns
    states = jax.jit(jax.vmap(trainer.init))(keys, hyper)
    chunk = jax.jit(jax.vmap(trainer.run_chunk, (0, None)), static_argnums=1)
    evaluate = jax.jit(jax.vmap(trainer.evaluate, (0, 0, None)), static_argnums=2)
    curve = []
    for n, done in chunks(cfg.epochs, every):
        states, _ = chunk(states, n)
        ev = jax.device_get(evaluate(states, jax.vmap(lambda k: jax.random.fold_in(k, 1))(states.key), eval_samples))
        rec = dict(epoch=done, evaluations=np.asarray(states.num_evaluations).tolist(),
                   coverage=ev["coverage"].tolist(), coverage_min=ev["coverage_min"].tolist(),
                   precision=ev["precision"].tolist(), precision_min=ev["precision_min"].tolist(),
                   coverage_per_context=ev["coverage_per_context"].tolist(),
                   precision_per_context=ev["precision_per_context"].tolist(),
                   wall_s=round(time.time() - t0, 1))
        curve.append(rec)
        log(f"{name} epoch {done}: coverage {np.round(ev['coverage'], 3)} (min {np.round(ev['coverage_min'], 3)}), "
            f"precision {np.round(ev['precision'], 3)} (min {np.round(ev['precision_min'], 3)}), "
            f"{rec['wall_s']} s")
        paused = time.time()
        yield curve
        t0 += time.time() - paused
    rows = []
    for i, seed in enumerate(seeds):
        evals = np.array([r["evaluations"][i] for r in curve])
        cov = np.array([r["coverage"][i] for r in curve])
        prec = np.array([r["precision"][i] for r in curve])
        cov_min = np.array([r["coverage_min"][i] for r in curve])
        prec_min = np.array([r["precision_min"][i] for r in curve])
        rows.append(dict(seed=seed, coverage=cov[-1], precision=prec[-1], coverage_min=cov_min[-1],
                         precision_min=prec_min[-1],
                         contexts_meeting_goal=int(np.sum(_meets(curve[-1]["coverage_per_context"][i],
                                                                 curve[-1]["precision_per_context"][i]))),
                         evaluations=int(evals[-1]),
                         evaluations_to_goal_mean=first_meeting(evals, _meets(cov, prec)),
                         evaluations_to_goal_every_context=first_meeting(evals, _meets(cov_min, prec_min))))
    return rows, curve, time.time() - t0


def run_baseline(cond_cfg: configs.RunConfig, num, epochs, every, eval_samples, log):
    """The main job's unconditional method at each of the first ``num`` held-out contexts."""
    target = envs.make_target("gmm_rot", **dict(cond_cfg.target_kwargs))
    contexts = jnp.asarray(target.eval_contexts[:num])
    cfg = configs.main_job(target="gmm", epochs=epochs)
    tc = configs.train_config(cfg)
    flow = make_flow(cfg.flow, 2, num_layers=cfg.num_layers, hidden=cfg.hidden, num_bins=cfg.num_bins,
                     bound=cfg.bound, depth=cfg.depth, box=(target.low, target.high), seed=cfg.flow_seed)
    hyper = default_hyper(**{k: getattr(cfg, k) for k in configs.HYPER_FIELDS})

    def trainer_at(c):
        return make_trainer(flow, target.at(c), tc)

    keys = jnp.stack([jax.random.key(1000 + j) for j in range(num)])
    t0 = time.time()
    states = jax.jit(jax.vmap(lambda c, k: trainer_at(c).init(k, hyper)))(contexts, keys)
    chunk = jax.jit(jax.vmap(lambda c, s, n: trainer_at(c).run_chunk(s, n)[0], (0, 0, None)), static_argnums=2)
    evaluate = jax.jit(jax.vmap(lambda c, s: trainer_at(c).evaluate(s, jax.random.fold_in(s.key, 1), eval_samples)))
    curve = []
    for n, done in chunks(epochs, every):
        states = chunk(contexts, states, n)
        ev = jax.device_get(evaluate(contexts, states))
        curve.append(dict(epoch=done, evaluations=np.asarray(states.num_evaluations).tolist(),
                          coverage=ev["coverage"].tolist(), precision=ev["precision"].tolist(),
                          wall_s=round(time.time() - t0, 1)))
        log(f"baseline epoch {done}: contexts at the goal {int(np.sum(_meets(ev['coverage'], ev['precision'])))}"
            f"/{num}, precision median {np.median(ev['precision']):.3f}, {curve[-1]['wall_s']} s")
    rows = []
    for j in range(num):
        evals = np.array([r["evaluations"][j] for r in curve])
        cov = np.array([r["coverage"][j] for r in curve])
        prec = np.array([r["precision"][j] for r in curve])
        rows.append(dict(context=float(contexts[j, 0]), coverage=cov[-1], precision=prec[-1],
                         evaluations_to_goal=first_meeting(evals, _meets(cov, prec))))
    return rows, curve, time.time() - t0, cfg


def main(argv):
    del argv
    seeds = [int(s) for s in FLAGS.seeds.split(",") if s.strip()]
    if not seeds:
        print("gmm_rot.py: error: --seeds needs at least one seed", file=sys.stderr)
        return 2
    if FLAGS.contexts < 1 or FLAGS.every < 1 or not 0 <= FLAGS.baseline_contexts <= FLAGS.contexts:
        print(f"gmm_rot.py: error: need --contexts >= 1, --every >= 1 and 0 <= --baseline_contexts <= --contexts, "
              f"got {FLAGS.contexts}, {FLAGS.every}, {FLAGS.baseline_contexts}", file=sys.stderr)
        return 2
    for name in ("quick_epochs", "quick_buffer"):
        if FLAGS[name].value < 1:
            print(f"gmm_rot.py: error: --{name} must be >= 1, got {FLAGS[name].value}", file=sys.stderr)
            return 2
    try:
        cfg = _cond_config(FLAGS.quick)
    except configs.ConfigError as err:
        print(f"gmm_rot.py: error: {err}", file=sys.stderr)
        return 2
    if FLAGS.cond_without_curriculum and cfg.context_curriculum is None:
        print("gmm_rot.py: error: --cond_without_curriculum needs --cond_curriculum", file=sys.stderr)
        return 2
    if FLAGS.cond_without_encoding and not (cfg.context_encoding or cfg.surrogate_context_encoding):
        print("gmm_rot.py: error: --cond_without_encoding needs --cond_context_encoding or "
              "--cond_surrogate_encoding >= 1", file=sys.stderr)
        return 2
    reference_flags = ("quick_buffer" if FLAGS.quick else "cond_buffer", "cond_radius", "cond_beta", "cond_beta_ramp",
                       "cond_flow_steps", "cond_alpha_end", "cond_flow_lr_decay")
    if FLAGS.cond_reference and all(FLAGS[name].using_default_value for name in reference_flags):
        print(f"gmm_rot.py: error: --cond_reference needs one of --{', --'.join(reference_flags)} away from its default",
              file=sys.stderr)
        return 2
    os.makedirs(FLAGS.out, exist_ok=True)
    base_epochs = 500 if FLAGS.quick else FLAGS.baseline_epochs
    log = lambda m: print(m, flush=True)  # noqa: E731
    log(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()})")
    result = dict(device=jax.devices()[0].device_kind, backend=jax.default_backend(), host=platform.node(),
                  date=time.strftime("%Y-%m-%d"), command=command_line(), goal=dict(
                      coverage=GOAL_COVERAGE, precision=GOAL_PRECISION))
    runs = {"conditional": cfg} if FLAGS.conditional else {}
    if FLAGS.conditional and FLAGS.cond_without_curriculum:
        runs["conditional_without_curriculum"] = cfg.replace(context_curriculum=None)
    if FLAGS.conditional and FLAGS.cond_without_encoding:
        runs["conditional_without_encoding"] = cfg.replace(context_encoding=0, surrogate_context_encoding=0)
    if FLAGS.conditional and FLAGS.cond_reference:
        defaults = {name: FLAGS[name].default for name in reference_flags}
        runs["conditional_reference"] = cfg.replace(
            buffer_size=defaults[reference_flags[0]], beta=defaults["cond_beta"],
            p_c=configs.pc_of_radius(defaults["cond_radius"]), beta_ramp=None, flow_steps=defaults["cond_flow_steps"],
            alpha_end=defaults["cond_alpha_end"], flow_lr_decay=None)
    # The conditional runs take turns every --every epochs (the same load on each); every
    # record is written as it comes, so a run cut short keeps its curve so far.
    pending = {name: run_conditional(c, seeds, FLAGS.every, FLAGS.eval_samples, log, name) for name, c in runs.items()}
    while pending:
        for name in list(pending):
            try:
                curve = next(pending[name])
                result[name] = dict(config=runs[name].to_dict(), curve=curve, unfinished=True)
            except StopIteration as done:
                rows, curve, wall = done.value
                result[name] = dict(config=runs[name].to_dict(), rows=rows, curve=curve, wall_s=round(wall, 1))
                del pending[name]
            _write(result)
    base_rows = []
    if FLAGS.baseline_contexts:
        base_rows, base_curve, base_wall, base_cfg = run_baseline(cfg, FLAGS.baseline_contexts, base_epochs,
                                                                  FLAGS.every, FLAGS.eval_samples, log)
        result["baseline"] = dict(config=base_cfg.to_dict(), rows=base_rows, curve=base_curve,
                                  wall_s=round(base_wall, 1))
    _write(result)
    log(table(result))
    return 0


def _write(result) -> None:
    write_json(os.path.join(FLAGS.out, "gmm_rot.json"), result, indent=1, sort_keys=False, default=float)


def table(result) -> str:
    """Markdown summary of a gmm_rot.json record."""
    lines = ["| run | coverage (mean / min over contexts) | precision (mean / min) | contexts at goal | "
             "evaluations | to goal (mean) | to goal (every context) |", "|---|---|---|---|---|---|---|"]
    for name in ("conditional", "conditional_without_curriculum", "conditional_without_encoding",
                 "conditional_reference"):
        for r in result.get(name, {}).get("rows", []):
            j = len(result[name]["curve"][-1]["coverage_per_context"][0])
            label = name.replace("_", " ")
            if name == "conditional" and result[name]["config"].get("context_curriculum"):
                label += f" (curriculum {tuple(result[name]['config']['context_curriculum'])})"
            if name == "conditional" and (result[name]["config"].get("context_encoding")
                                          or result[name]["config"].get("surrogate_context_encoding")):
                label += (f" (context encoding K = {result[name]['config'].get('context_encoding', 0)} flow, "
                          f"{result[name]['config'].get('surrogate_context_encoding', 0)} surrogate)")
            lines.append(f"| {label}, seed {r['seed']} | {r['coverage']:.3f} / {r['coverage_min']:.3f} | "
                         f"{r['precision']:.3f} / {r['precision_min']:.3f} | {r['contexts_meeting_goal']}/{j} | "
                         f"{r['evaluations']:,} | {r['evaluations_to_goal_mean'] or '-'} | "
                         f"{r['evaluations_to_goal_every_context'] or '-'} |")
    base = result.get("baseline")
    if base:
        rows = base["rows"]
        reached = [r["evaluations_to_goal"] for r in rows if r["evaluations_to_goal"] is not None]
        cov = np.array([r["coverage"] for r in rows])
        prec = np.array([r["precision"] for r in rows])
        ok = int(np.sum(_meets(cov, prec)))
        med = f"{int(np.median(reached)):,} (median of {len(reached)})" if reached else "-"
        lines.append(f"| baseline, one run per context ({len(rows)}) | {cov.mean():.3f} / {cov.min():.3f} | "
                     f"{prec.mean():.3f} / {prec.min():.3f} | {ok}/{len(rows)} | "
                     f"{int(base['curve'][-1]['evaluations'][0]):,} per context | {med} per context | - |")
    return "\n".join(lines)


if __name__ == "__main__":
    app.run(main)
