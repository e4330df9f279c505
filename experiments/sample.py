"""Draw samples from a trained policy; optionally re-evaluate them and rank the best ones.

    python -m experiments.sample --workdir=runs/gmm_default --num_samples=5000
    python -m experiments.sample --workdir=models/grasp3 --reevaluate --top_k=25 --render
    python -m experiments.sample --workdir=runs/gmm_rot_default --context=1.0 --reevaluate

``--workdir`` is a run's work directory or a shipped policy's folder in ``models/`` (the
same layout: ``checkpoints/`` written by train.py; ``models/NAME`` absent from the cwd is
read from the installed package, ``envs.grasp_model.MODELS_DIR``, and the outputs still go to
``models/NAME/`` under the cwd). The configuration comes from the checkpoint itself, so no
other flag is needed to rebuild the policy.

Writes ``--out`` (default ``<workdir>/samples.npz``) with

* ``x`` (N, D) samples of the policy p(x; θ), ``log_prob`` (N,) their log p(x; θ);
* ``surrogate`` (N,) the surrogate's estimate of the reward, s·f(x) (s the reward scale
  of the last epoch, so it is in the units of r);
* with ``--reevaluate``: ``reward`` (N,) the true r(x) and, where the target has one,
  ``success`` (N,) (planar: ‖tip − goal‖ < 0.3; grasps: the simulator's verdict);
* grasps, with ``--reevaluate``: ``num_yaw_modes`` and the start poses' classes
  ``start_floor``, ``start_brick`` (N,) (in penetration with the floor / the brick: such an
  attempt fails the start test) and ``start_fingers_up`` (N,) (the hand flipped over), from
  ``envs.grasp.start_classes``;

and beside it ``samples.png`` (the figure of the target, e.g. grasp3's 20 yaw slices) and, for
grasps with ``--reevaluate``, ``yaw_modes.png`` (the successes' yaw, one colour per mode).

A run on a contextual target (gmm_rot, grasp7_pose, grasp3_pose) samples p(x | c) at
``--context`` (required there: c's C numbers, comma-separated, e.g. the angle of gmm_rot or the
brick's x,y,yaw); everything after the sampling (re-evaluation, rankings, the figure) is that of
the plain target at c (``ContextualTarget.at``: for a grasp pose target the simulation with the
brick at c, the yaw modes and start classes of the grasps relative to the brick, the renderings
with the brick at c), and the npz holds ``context`` (C,) as well.

With ``--top_k`` K (and ``--reevaluate``) two rankings of the N samples are compared:

* by surrogate (the thesis's, §6.4): the K largest s·f(x); biased where f overrates;
* de-biased: the true re-evaluated reward r(x) instead of the surrogate, over the
  samples that survive N importance resamples with self-normalised weights
  w_i ∝ exp(r(x_i)) / p(x_i) (so the candidates follow the target q̃ = exp r rather
  than the policy): the K resampled samples of largest r.

Every top sample is re-tried ``--retries`` (10) times under small pose noise (Gaussian,
standard deviation ``--retry_noise`` x the box width per dimension, clipped to the box);
the success rates go into the npz (``top_surrogate_*``, ``top_debiased_*``) and into
``ranking.md``. ``--render`` draws the attempts of both top-K lists
(``envs.grasp.render_attempt``: placed, closed, lifted) into ``top_surrogate_attempts.png``
and ``top_debiased_attempts.png``, one row per sample (thesis Fig. 6.11, Appendix B).

``--smoothed_ranking`` K adds a third ranking, by the surrogate smoothed over the re-try noise:
s̄(x) = (1/K) Σ_k s·f(clip(x + ε_k)), ε_k ~ N(0, diag((retry_noise · box width)²)), a Monte Carlo
estimate of the surrogate's expected value where the sample is executed with that pose error
(``smoothed_surrogate`` (N,), ``top_smoothed_idx``, ``top_smoothed_retry_success``; its own table in
``ranking.md``). A sample on a narrow ridge of f, whose neighbours the surrogate expects to
fail, falls behind one on a plateau; no simulation is spent on it.

``--retry_by_dim`` says which dimensions the top K by surrogate are fragile in: each is
re-tried ``--retries`` times more per dimension d with the noise in d alone
(``top_surrogate_retry_by_dim`` (D,), the mean success per noisy dimension); for grasps also
how many of the failed re-tries of the all-dimensions noise start in the floor or the brick
(``top_surrogate_failed_retries``, ``top_surrogate_failed_retries_floor``, ``..._brick``).
"""

from __future__ import annotations

import functools
import json
import os
import sys
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import envs
from experiments import configs
from flowps_jax import checkpoint as ckpt

__all__ = ["load_run", "surrogate_scores", "smoothed_scores", "success_fn", "parse_context", "importance_ranking",
           "retry_success", "oracle_choice", "sample", "main"]


def load_run(workdir: str, simulator: str | None = None):
    """(RunConfig, Built, TrainState) of the latest checkpoint in ``workdir``.

    ``simulator`` ("mjx" or "mujoco", grasp targets only) replaces the run's grasp backend
    (``envs.grasp.make_grasp_target``): a policy trained with MJX on a GPU re-evaluates in
    plain MuJoCo on a CPU machine, about 12x faster there. The policy itself is unchanged.
    """
    workdir = _shipped(workdir)
    if not os.path.isdir(workdir):
        raise ckpt.CheckpointError(f"no run directory {workdir}")
    with ckpt.Checkpointer(workdir, read_only=True) as reader:
        saved = reader.restore_config()
        try:
            cfg = configs.from_dict(saved)
        except (configs.ConfigError, TypeError) as err:
            raise ckpt.CheckpointError(f"config of the checkpoint in {workdir} is not a run config ({err})") from None
        if simulator:
            if cfg.target not in envs.GRASP_TARGET_NAMES + envs.GRASP_POSE_TARGET_NAMES:
                raise configs.ConfigError(f"--simulator applies to grasp targets; {workdir} trained {cfg.target!r}")
            from envs.grasp import GRASP_BACKENDS

            if simulator not in GRASP_BACKENDS:
                raise configs.ConfigError(
                    f"--simulator must be {' or '.join(GRASP_BACKENDS)}, got {simulator!r}")
            kwargs = {**dict(cfg.target_kwargs), "backend": simulator}
            if simulator != "mjx":
                kwargs.pop("vmap", None)  # how MJX batches under vmap; plain MuJoCo always merges
            cfg = configs.from_dict({**cfg.to_dict(), "target_kwargs": kwargs})
        built = configs.build(cfg)
        abstract = jax.eval_shape(built.trainer.init, jax.random.key(cfg.seed), built.hyper)
        state, _ = reader.restore(abstract)
    return cfg, built, state


def _shipped(workdir: str) -> str:
    """``workdir``, or for ``models/NAME`` absent from the cwd the shipped policy NAME of the package."""
    head, name = os.path.split(os.path.normpath(workdir))
    if os.path.isdir(workdir) or head != "models":
        return workdir
    from envs.grasp_model import MODELS_DIR

    shipped = os.path.join(MODELS_DIR, name)
    return shipped if os.path.isdir(shipped) else workdir


def surrogate_scores(sur, sur_params, scale, x, features=None):
    """s·f(x) (N,) of samples x (N, D), the surrogate in the units of r; for a contextual run
    s·f(x, e) at one context's features e (E,), the surrogate's input being (x_n, e) per row."""
    if features is not None:
        x = jnp.concatenate([x, jnp.broadcast_to(features, x.shape[:1] + features.shape[-1:])], -1)
    return scale * sur.apply(sur_params, x)


def smoothed_scores(score: Callable, x: np.ndarray, low, high, *, noise: float, copies: int,
                    seed: int) -> np.ndarray:
    """s̄(x_n) = (1/K) Σ_k score(clip(x_n + ε_nk, low, high)) (N,) for x (N, D), K = ``copies``.

    ε_nk ~ N(0, diag((noise · (high − low))²)) is the re-try noise of ``retry_outcomes``, so s̄
    estimates the score's expected value under the pose error the re-tries model. ``score``
    maps (N, D) -> (N,) and is called K times on arrays of the same shape (one compile).
    """
    rng = np.random.default_rng([seed, 5])  # its own stream, apart from the re-tries' seeds
    total = np.zeros(x.shape[0], np.float64)
    for _ in range(copies):
        total += np.asarray(score(jnp.asarray(_pose_error(x, low, high, noise, rng))), np.float64)
    return (total / copies).astype(np.float32)


def _pose_error(x: np.ndarray, low, high, noise: float, rng, mask=None) -> np.ndarray:
    """clip(x + ε, low, high) with ε ~ N(0, diag((noise · (high − low))²)) of x's shape, one draw
    of ``rng`` (float32): the pose error the re-tries model; ``mask`` (D,) keeps ε in some
    dimensions only."""
    low, high = np.asarray(low, np.float32), np.asarray(high, np.float32)
    eps = rng.normal(size=x.shape).astype(np.float32) * noise * (high - low)
    if mask is not None:
        eps = eps * mask
    return np.clip(x + eps, low, high)


def parse_context(text, target) -> np.ndarray | None:
    """The --context flag as a (C,) float32 array for a contextual target (None for a plain one).

    Raises ConfigError when it is missing for a contextual target, given for a plain one, or
    not C finite numbers.
    """
    contextual = envs.is_contextual(target)
    if text is None or (isinstance(text, str) and not text.strip()):
        if contextual:
            raise configs.ConfigError(f"target {target.name!r} is contextual: give --context with its "
                                      f"{target.context_dim} number(s), e.g. --context=" +
                                      ",".join(["1.0"] * target.context_dim))
        return None
    if not contextual:
        raise configs.ConfigError(f"--context applies to contextual targets; target {target.name!r} has none")
    parts = text if isinstance(text, (list, tuple, np.ndarray)) else str(text).split(",")
    try:
        c = np.asarray([float(p) for p in parts], np.float64)
    except ValueError:
        raise configs.ConfigError(f"--context must be comma-separated numbers, got {text!r}") from None
    if c.shape != (target.context_dim,) or not np.all(np.isfinite(c)):
        raise configs.ConfigError(f"--context must be {target.context_dim} finite number(s) for target "
                                  f"{target.name!r}, got {text!r}")
    return c.astype(np.float32)


def _is_grasp(target) -> bool:
    """A grasp target, or a grasp pose target at one pose (its info has the rollout at c)."""
    return target.name in envs.GRASP_TARGET_NAMES or "to_grasp7" in target.info


def _relative_grasp7(target, x) -> np.ndarray:
    """Grasp7 actions x (N, D) relative to the brick at its default pose (numpy): a grasp pose
    target at c moves them with the brick (``to_default_pose``), so that yaw modes and start
    classes read the grasp on the brick."""
    fn = target.info.get("to_default_pose", target.info["to_grasp7"])
    return np.asarray(fn(jnp.asarray(x, jnp.float32)))


def success_fn(target) -> Callable | None:
    """x (N, D) -> success (N,) bool for targets that define one (planar, grasps), else None."""
    info = target.info
    if target.name == "planar":
        goal = jnp.asarray(info["goal"])
        radius = float(info["success_radius"])
        tip = info["tip"]
        return lambda x: jnp.linalg.norm(tip(x) - goal, axis=-1) < radius
    if _is_grasp(target):
        rollout, to7 = info["rollout"], info["to_grasp7"]
        return lambda x: rollout(to7(jnp.asarray(x, jnp.float32)))[1]
    return None


def outcome_fn(target) -> Callable:
    """x (N, D) -> (reward (N,), success (N,) bool or None), one simulation for grasps."""
    if _is_grasp(target):
        rollout, to7 = target.info["rollout"], target.info["to_grasp7"]

        def grasp(x):
            r, ok, _ = rollout(to7(jnp.asarray(x, jnp.float32)))
            return r, ok

        return grasp
    reward = jax.jit(target.reward)
    succ = success_fn(target)
    succ = jax.jit(succ) if succ is not None else None
    return lambda x: (reward(x), succ(x) if succ is not None else None)


def _batched(fn: Callable, x: np.ndarray, batch: int):
    """fn over x in fixed-size batches (the last padded), so fn compiles once.

    fn returns an array or a tuple of arrays (or None entries); so does this.
    """
    n = x.shape[0]
    parts = []
    for i in range(0, n, batch):
        part = x[i:i + batch]
        pad = batch - part.shape[0]
        if pad:
            part = np.concatenate([part, np.repeat(part[-1:], pad, axis=0)])
        out = fn(jnp.asarray(part))
        single = not isinstance(out, tuple)
        out = (out,) if single else out
        parts.append([None if o is None else np.asarray(o)[:batch - pad] for o in out])
    joined = tuple(None if p[0] is None else np.concatenate(p) for p in zip(*parts))
    return joined[0] if single else joined


def importance_ranking(reward: np.ndarray, log_prob: np.ndarray, seed: int = 0):
    """De-biased ranking: (order, counts, ess) from N importance resamples, w ∝ exp(r) / p.

    The samples drawn at least once by sampling-importance-resampling (a set that
    follows the target q̃ = exp r, not the policy p) come first, sorted by their true
    reward r (ties: by count); the samples never drawn follow, sorted by r. ess is the
    effective sample size (Σw)² / Σw² of the weights.
    """
    reward = np.asarray(reward, np.float64)
    logw = reward - np.asarray(log_prob, np.float64)
    logw = np.where(np.isfinite(logw), logw, -np.inf)
    w = np.exp(logw - np.max(logw))
    w /= w.sum()
    rng = np.random.default_rng(seed)
    counts = np.bincount(rng.choice(len(w), size=len(w), p=w), minlength=len(w))
    order = np.lexsort((-counts, -reward, counts == 0))
    return order, counts, float(1.0 / np.sum(w ** 2))


def retry_outcomes(success: Callable, x_top: np.ndarray, low, high, *, retries: int, noise: float,
                   seed: int, batch: int, dim: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(trials (K, retries, D), success (K, retries)) of noisy re-tries of each row of x_top (K, D).

    The noise is Gaussian with standard deviation ``noise`` x the box width per dimension
    (only in dimension ``dim`` when given), the trials clipped to the box.
    """
    k, d = x_top.shape
    mask = None if dim is None else (np.arange(d) == dim).astype(np.float32)
    trials = _pose_error(np.broadcast_to(x_top[:, None, :], (k, retries, d)), low, high, noise,
                         np.random.default_rng(seed), mask)
    ok = _batched(success, trials.reshape(k * retries, d), batch).reshape(k, retries)
    return trials, ok


def retry_success(success: Callable, x_top: np.ndarray, low, high, *, retries: int, noise: float,
                  seed: int, batch: int) -> np.ndarray:
    """Share of ``retries`` noisy re-tries of each row of x_top (K, D) that succeed: (K,)."""
    _, ok = retry_outcomes(success, x_top, low, high, retries=retries, noise=noise, seed=seed, batch=batch)
    return ok.mean(axis=1)


def oracle_choice(success: Callable, x: np.ndarray, ok: np.ndarray, low, high, *, top_k: int, retries: int,
                  noise: float, seed: int, batch: int) -> tuple[np.ndarray, np.ndarray]:
    """An oracle's top-k of samples x (N, D) whose own verdicts are ``ok`` (N,): (indices (≤ k,),
    re-try share of every successful sample (S,)).

    Every successful sample is re-tried ``retries`` times (``retry_outcomes`` with ``seed``), and
    the k with the highest share of successes are chosen (ties by index). Re-tried afresh (other
    seeds), they give the most any ranking of these samples can reach under that noise.
    """
    ok_idx = np.flatnonzero(np.asarray(ok))
    if not len(ok_idx):
        return ok_idx, np.zeros(0)
    _, choose = retry_outcomes(success, x[ok_idx], low, high, retries=retries, noise=noise, seed=seed, batch=batch)
    rate = choose.mean(axis=1)
    return ok_idx[np.argsort(-rate, kind="stable")[:top_k]], rate


def _retry_by_dim(target, succ, x_top, trials, ok, *, retries, noise, seed, batch, log) -> dict:
    """--retry_by_dim's arrays for the top K by surrogate (see the module docstring), and its log lines."""
    d = x_top.shape[1]
    by_dim = np.array([retry_outcomes(succ, x_top, target.low, target.high, retries=retries, noise=noise,
                                      seed=seed + 2 + i, batch=batch, dim=i)[1].mean() for i in range(d)], np.float32)
    names = envs.GRASP7_DIM_NAMES if target.name == "grasp7" else tuple(f"x{i}" for i in range(d))
    log(f"retry success of the top {x_top.shape[0]} by surrogate with the noise in one dimension only: "
        + ", ".join(f"{n} {r:.3f}" for n, r in zip(names, by_dim)) + f" (all at once: {ok.mean():.3f})")
    out = dict(top_surrogate_retry_by_dim=by_dim, top_surrogate_failed_retries=np.int32((~ok).sum()))
    if _is_grasp(target):
        from envs.grasp import start_classes

        failed = trials[~ok]  # (F, D); start_classes takes F = 0 too
        start = start_classes(_relative_grasp7(target, failed), target.info["config"])
        out.update(top_surrogate_failed_retries_floor=np.int32(start["floor"].sum()),
                   top_surrogate_failed_retries_brick=np.int32(start["brick"].sum()))
        log(f"of its {len(failed)} failed re-tries (noise in every dimension) {int(start['floor'].sum())} start in "
            f"the floor, {int(start['brick'].sum())} in the brick")
    return out


def _smoothed_md(rows, copies: int) -> str:
    lines = [f"By the surrogate smoothed over the re-try noise ({copies} noisy copies per sample):", "",
             "| rank | idx | smoothed s·f | s·f(x) | r(x) | success | retry rate |", "|" + "---|" * 7]
    for i, a in enumerate(rows):
        lines.append(f"| {i + 1} | {a['idx']} | {a['smoothed']:.3f} | {a['surrogate']:.3f} | {a['reward']:.3f} | "
                     f"{a['success']} | {a['retry']:.1f} |")
    return "\n".join(lines) + "\n"


def _ranking_md(rows_a, rows_b) -> str:
    head = "| rank | by surrogate: idx | s·f(x) | r(x) | success | retry rate | de-biased: idx | count | r(x) | " \
           "success | retry rate |"
    lines = [head, "|" + "---|" * 11]
    for i, (a, b) in enumerate(zip(rows_a, rows_b)):
        lines.append(f"| {i + 1} | {a['idx']} | {a['surrogate']:.3f} | {a['reward']:.3f} | {a['success']} | "
                     f"{a['retry']:.1f} | {b['idx']} | {b['count']} | {b['reward']:.3f} | {b['success']} | "
                     f"{b['retry']:.1f} |")
    return "\n".join(lines) + "\n"


def sample(workdir: str, *, num_samples: int = 2000, out: str | None = None, reevaluate: bool = False,
           top_k: int = 0, retries: int = 10, retry_noise: float = 0.01, render: bool = False, seed: int = 0,
           eval_batch: int = 500, simulator: str | None = None, context=None, retry_by_dim: bool = False,
           smoothed_ranking: int = 0, log: Callable[[str], None] = print, run: tuple | None = None) -> dict:
    """Samples (and re-evaluates, ranks, renders) the policy of ``workdir``; returns the npz arrays.

    ``run``: the (cfg, built, state) that ``load_run(workdir, simulator)`` returns, for a caller
    that has loaded the policy already (it is not loaded again)."""
    for name, v in (("num_samples", num_samples), ("retries", retries), ("eval_batch", eval_batch)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise configs.ConfigError(f"--{name} must be a positive integer, got {v!r}")
    if isinstance(top_k, bool) or not isinstance(top_k, (int, np.integer)) or not 0 <= top_k <= num_samples:
        raise configs.ConfigError(f"--top_k must be an integer in 0..--num_samples={num_samples}, got {top_k!r}")
    if top_k and not reevaluate:
        raise configs.ConfigError("--top_k needs --reevaluate (the de-biased ranking uses the true reward)")
    if render and not top_k:
        raise configs.ConfigError("--render needs --top_k")
    if retry_by_dim and not top_k:
        raise configs.ConfigError("--retry_by_dim needs --top_k")
    if isinstance(smoothed_ranking, bool) or not isinstance(smoothed_ranking, (int, np.integer)) \
            or smoothed_ranking < 0:
        raise configs.ConfigError(f"--smoothed_ranking must be an integer >= 0, got {smoothed_ranking!r}")
    if smoothed_ranking and not top_k:
        raise configs.ConfigError("--smoothed_ranking needs --top_k")
    if not (np.isfinite(retry_noise) and retry_noise >= 0):
        raise configs.ConfigError(f"--retry_noise must be >= 0, got {retry_noise!r}")
    from flowps_jax import plotting  # matplotlib only once there is something to draw

    cfg, built, state = run if run is not None else load_run(workdir, simulator)
    target, flow = built.target, built.flow
    c = parse_context(context, target)
    flow_kw = {}
    if c is not None:  # sample p(x | c); from here on the plain target at c
        features = jnp.asarray(target.features(jnp.asarray(c)[None]))
        flow_kw = dict(context=features[0])
        target = target.at(c)
    if render and not _is_grasp(target):
        raise configs.ConfigError(f"--render draws grasp attempts; target {target.name!r} has none")
    out = out or os.path.join(workdir, "samples.npz")
    out_dir = os.path.dirname(os.path.abspath(out))
    os.makedirs(out_dir, exist_ok=True)

    key = jax.random.fold_in(jax.random.key(seed), 7)
    params = state.flow_params
    if c is None:
        x, log_p = jax.jit(flow.sample_and_log_prob, static_argnums=2)(params, key, num_samples)
    else:
        x, log_p = jax.jit(lambda p, k: flow.sample_and_log_prob(p, k, num_samples, **flow_kw))(params, key)
    score = jax.jit(functools.partial(surrogate_scores, built.trainer.surrogate, state.sur_params, state.reward_scale,
                                      features=None if c is None else features[0]))
    arrays = dict(x=np.asarray(x), log_prob=np.asarray(log_p), surrogate=np.asarray(score(x)))
    if c is not None:
        arrays["context"] = c
    x_np = arrays["x"]

    succ = success_fn(target) if reevaluate else None
    batch = min(eval_batch, num_samples)  # one batch size for every simulation: one compile
    if reevaluate:
        reward, success = _batched(outcome_fn(target), x_np, batch)
        arrays["reward"] = reward.astype(np.float32)
        if success is not None:
            arrays["success"] = success.astype(bool)
        log(f"re-evaluated {num_samples} samples: mean reward {arrays['reward'].mean():.4g}" + (
            f", success rate {arrays['success'].mean():.3f}" if "success" in arrays else ""))
        if _is_grasp(target):
            from envs.grasp import count_yaw_modes, start_classes, yaw_mode_bins

            x7 = _relative_grasp7(target, x_np)
            yaw = x7[:, 5]
            arrays["num_yaw_modes"] = np.int32(count_yaw_modes(jnp.asarray(yaw), jnp.asarray(arrays["success"])))
            log(f"distinct yaw modes among successes: {int(arrays['num_yaw_modes'])}")
            counts, mode = yaw_mode_bins(yaw, arrays["success"])
            all_counts, _ = yaw_mode_bins(yaw, np.ones_like(arrays["success"]))
            plotting.plot_yaw_modes(counts, mode, os.path.join(out_dir, "yaw_modes.png"), all_counts=all_counts,
                                    title=f"{os.path.basename(os.path.normpath(workdir))}: yaw of the "
                                          f"{int(arrays['success'].sum())} successes of {num_samples} samples, "
                                          f"{int(arrays['num_yaw_modes'])} mode(s)")
            start = start_classes(x7, target.info["config"])
            arrays.update({f"start_{k}": v for k, v in start.items()})
            log(f"start poses: {np.mean(start['floor'] | start['brick']):.3f} in penetration (floor "
                f"{start['floor'].mean():.3f}, brick {start['brick'].mean():.3f}); fingers pointing up "
                f"{start['fingers_up'].mean():.3f}")

    if top_k:
        by_sur = np.argsort(-arrays["surrogate"], kind="stable")[:top_k]
        order, counts, ess = importance_ranking(arrays["reward"], arrays["log_prob"], seed)
        by_deb = order[:top_k]
        arrays.update(top_surrogate_idx=by_sur, top_debiased_idx=by_deb, resample_counts=counts,
                      importance_ess=np.float32(ess))
        rankings = [("surrogate", by_sur), ("debiased", by_deb)]
        if smoothed_ranking:
            arrays["smoothed_surrogate"] = smoothed_scores(score, x_np, target.low, target.high, noise=retry_noise,
                                                           copies=smoothed_ranking, seed=seed)
            arrays["top_smoothed_idx"] = np.argsort(-arrays["smoothed_surrogate"], kind="stable")[:top_k]
            rankings.append(("smoothed", arrays["top_smoothed_idx"]))
        rows = {}
        for name, idx in rankings:
            if succ is not None:
                trials, ok = retry_outcomes(succ, x_np[idx], target.low, target.high, retries=retries,
                                            noise=retry_noise, seed=seed + 1, batch=batch)
                rate = ok.mean(axis=1)
                arrays[f"top_{name}_retry_success"] = rate.astype(np.float32)
                if retry_by_dim and name == "surrogate":
                    arrays.update(_retry_by_dim(target, succ, x_np[idx], trials, ok, retries=retries,
                                                noise=retry_noise, seed=seed, batch=batch, log=log))
            else:
                rate = np.full(top_k, np.nan)
            rows[name] = [dict(idx=int(i), surrogate=float(arrays["surrogate"][i]), reward=float(arrays["reward"][i]),
                               success=bool(arrays["success"][i]) if "success" in arrays else "-",
                               count=int(counts[i]), retry=float(r),
                               smoothed=float(arrays["smoothed_surrogate"][i]) if smoothed_ranking else None)
                          for i, r in zip(idx, rate)]
        table = _ranking_md(rows["surrogate"], rows["debiased"])
        if smoothed_ranking:
            table += "\n" + _smoothed_md(rows["smoothed"], smoothed_ranking)
        with open(os.path.join(out_dir, "ranking.md"), "w") as fh:
            fh.write(f"Top {top_k} of {num_samples} samples of {workdir}; retries {retries}, noise {retry_noise} x box "
                     f"width; importance ESS {ess:.1f}\n\n" + table)
        log(table.rstrip())
        if succ is not None:
            log(f"retry success, top {top_k} by surrogate: {arrays['top_surrogate_retry_success'].mean():.3f}; "
                f"de-biased: {arrays['top_debiased_retry_success'].mean():.3f}" + (
                    f"; by smoothed surrogate: {arrays['top_smoothed_retry_success'].mean():.3f}"
                    if smoothed_ranking else ""))

    tmp = out + ".tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, out)
    log_p_fn = jax.jit(flow.log_prob) if c is None else jax.jit(lambda p, y: flow.log_prob(p, y, **flow_kw))
    plotting.plot_policy(target, lambda y: np.asarray(log_p_fn(params, jnp.asarray(y))), x_np,
                         os.path.join(out_dir, "samples.png"), alpha=float(cfg.alpha_end),
                         policy_reward=arrays.get("reward"), suptitle=f"{workdir}: {num_samples} samples")
    if render:
        for ranking in ("surrogate", "debiased") + (("smoothed",) if smoothed_ranking else ()):
            _render(target, x_np, arrays, out_dir, ranking)
    log(f"wrote {out}")
    return arrays


def _render(target, x: np.ndarray, arrays: dict, out_dir: str, ranking: str) -> str:
    """Renders the top-k of ``ranking`` ("surrogate", "debiased" or "smoothed") into top_<ranking>_attempts.png."""
    from envs.grasp import render_attempt
    from flowps_jax import plotting

    idx = arrays[f"top_{ranking}_idx"]
    rate = arrays.get(f"top_{ranking}_retry_success")
    brick_pose = target.info.get("context")  # a grasp pose target at c: the world-frame grasp, the brick at c
    brick_pose = None if brick_pose is None else np.asarray(brick_pose)
    x7 = np.asarray(target.info["to_grasp7"](jnp.asarray(x[idx], jnp.float32)))
    frames = os.path.join(out_dir, "frames")
    os.makedirs(frames, exist_ok=True)
    rows, titles = [], []
    for rank, (i, pose) in enumerate(zip(idx, x7)):
        rows.append(render_attempt(pose, target.info["config"], os.path.join(frames, f"{ranking}{rank + 1:02d}"),
                                   brick_pose=brick_pose))
        titles.append(f"#{rank + 1} (sample {int(i)})" + (f"\nretry {rate[rank]:.1f}" if rate is not None else ""))
    return plotting.plot_image_grid(rows, os.path.join(out_dir, f"top_{ranking}_attempts.png"), row_titles=titles,
                                    col_titles=["placed", "closed", "lifted"],
                                    suptitle=f"top {len(idx)} by {ranking}")


def main(argv) -> int:
    from absl import flags, logging

    logging.set_verbosity(logging.WARNING)
    if len(argv) > 1:
        print(f"sample.py: error: unexpected arguments {argv[1:]}", file=sys.stderr)
        return 2
    fv = flags.FLAGS
    try:
        if not fv.workdir:
            raise configs.ConfigError("--workdir is required (a run's work directory or a folder in models/)")
        sample(fv.workdir, num_samples=fv.num_samples, out=fv.out, reevaluate=fv.reevaluate, top_k=fv.top_k,
               retries=fv.retries, retry_noise=fv.retry_noise, render=fv.render, seed=fv.seed,
               simulator=fv.simulator or None, context=fv.context, retry_by_dim=fv.retry_by_dim,
               smoothed_ranking=fv.smoothed_ranking)
    except configs.ConfigError as err:
        print(f"sample.py: error: {err}", file=sys.stderr)
        return 2
    except ckpt.CheckpointError as err:
        print(f"sample.py: error: {err}", file=sys.stderr)
        return 1
    return 0


def _define_flags() -> None:
    from absl import flags

    flags.DEFINE_string("workdir", None, "a run's work directory, or a shipped policy's folder in models/")
    flags.DEFINE_integer("num_samples", 2000, "samples to draw")
    flags.DEFINE_string("out", None, "output .npz (default <workdir>/samples.npz)")
    flags.DEFINE_boolean("reevaluate", False, "re-evaluate the samples with the true reward (and success)")
    flags.DEFINE_integer("top_k", 0, "compare the top-k by surrogate with a de-biased top-k (needs --reevaluate)")
    flags.DEFINE_integer("retries", 10, "noisy re-tries of each top sample")
    flags.DEFINE_float("retry_noise", 0.01, "re-try noise: standard deviation as a share of the box width")
    flags.DEFINE_boolean("retry_by_dim", False, "also re-try the top-k by surrogate with the noise in one dimension "
                         "at a time (which dimensions they are fragile in; grasps: where failed re-tries start)")
    flags.DEFINE_integer("smoothed_ranking", 0, "also rank by the surrogate averaged over this many copies of each "
                         "sample under the re-try noise (its expected value under that pose error; needs --top_k; "
                         "0: off)")
    flags.DEFINE_boolean("render", False, "render the top-k attempts by surrogate (grasp targets)")
    flags.DEFINE_integer("seed", 0, "seed of the samples")
    flags.DEFINE_string("context", None, "contextual targets (gmm_rot): the context c to sample p(x | c) at, "
                        "comma-separated (gmm_rot: the angle in radians)")
    flags.DEFINE_string("simulator", None, "grasp targets: re-evaluate with 'mjx' or 'mujoco' (plain MuJoCo, "
                        "fast on a CPU) instead of the run's own backend")


if __name__ == "__main__":
    from absl import app

    _define_flags()
    app.run(main)
