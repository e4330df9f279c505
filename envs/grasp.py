"""MJX grasp task: ``grasp7`` and ``grasp3`` (METHOD.md §5, thesis §5 and §6.4).

A batch of grasp attempts is one pure, jittable function of the actions:

    rollout = make_rollout(GraspConfig())
    reward, success, info = rollout(x)          # x (N, 7) float32

Each attempt (``envs/grasp_model.py`` has the details): the brick rests settled on the tray
floor; the open gripper is placed exactly at the pose x[:6]; the gripper closes towards the
commanded gap x[6] with a constant finger force; the hand lifts 0.1 m and holds.  Success:
the brick rose >= 5 cm and both fingers touch it at the end.  A pose that starts in
penetration with the brick or the floor (closed-form box distances of
``envs/grasp_geometry.py``; the reference uses MuJoCo's collision on a check model) is parked 0.3 m
above the tray instead, simulated harmlessly and counted as a failure; an attempt whose state
turns non-finite fails too; both are flagged.  Reward (thesis §5.3):

    r(x) = log(success_high if success else success_low) + log N(|mu_g - mu_t|; l, v),

mu_g the TCP x[:3], mu_t the brick's rest centre.  ``reference_rollout`` runs the same attempts
in plain MuJoCo (``envs/grasp_reference.py``); ``render_attempt`` draws one
(``envs/grasp_render.py``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs import GRASP_POSE_TARGET_NAMES
from envs import grasp_geometry as gg
from envs import grasp_model as gm
from envs.grasp_model import (GRASP3_HIGH, GRASP3_LOW, GRASP7_HIGH, GRASP7_LOW,
                              GraspConfig, near_brick_actions)
from flowps_jax.batching import merge_vmap_axes

__all__ = [
    "GraspConfig",
    "GraspRollout",
    "GRASP7_LOW",
    "GRASP7_HIGH",
    "GRASP3_LOW",
    "GRASP3_HIGH",
    "make_rollout",
    "reference_rollout",
    "render_attempt",
    "expand_grasp3",
    "count_yaw_modes",
    "yaw_mode_bins",
    "near_brick_actions",
    "make_grasp_target",
    "make_grasp_pose_target",
    "make_pose_rollout",
    "start_classes",
    "GraspPoseRollout",
    "GRASP_BACKENDS",
    "GRASP_VMAP_RULES",
]

#: Simulators of the grasp targets: MJX (one XLA program, the GPU path) or plain MuJoCo on
#: the host threads behind ``jax.pure_callback`` (envs/grasp_host.py, the CPU path).
GRASP_BACKENDS = ("mjx", "mujoco")

#: How a vmapped MJX rollout (seeds or hyperparameters of a sweep) batches its attempts:
#: "merged" into one flat batch of S*N attempts (``merge_vmap_axes``) or "nested" (JAX's
#: batching of every simulator operation, ``GraspRollout.nested``).
GRASP_VMAP_RULES = ("merged", "nested")


def expand_grasp3(x3: jax.Array, config: GraspConfig = GraspConfig()) -> jax.Array:
    """grasp3 -> grasp7 actions: (N, 3) (px, py, yaw) -> (N, 7) with pz = config.grasp3_pz,
    roll = grasp3_roll, pitch = grasp3_pitch, gap = grasp3_gap (METHOD §5)."""
    x3 = jnp.asarray(x3)
    if x3.ndim != 2 or x3.shape[1] != 3:
        raise ValueError(f"grasp3 actions must have shape (N, 3), got {x3.shape}")
    return gm.expand_grasp3_np(x3, config, xp=jnp)


class GraspRollout:
    """The jitted batch of attempts (what ``make_rollout`` returns).

    ``rollout(x)`` with x (N, 7) returns (reward (N,) float32, success (N,) bool, info) where
    info holds (N,) arrays ``lift`` (rise of the brick's centre, m), ``contact_left``,
    ``contact_right``, ``start_penetration``, ``nonfinite`` and (N, 3) ``brick_pos`` (final
    brick centre).  ``num_traces`` counts how often the batch function was traced (once per
    batch size and dtype, for the compile-once test), ``traced_shapes`` records the shapes.
    Under ``jax.vmap`` (seeds or hyperparameters of a sweep) the vmapped axes are merged into
    the attempt axis (``flowps_jax.batching.merge_vmap_axes``): S configurations of N attempts
    run as one rollout of S*N attempts, the same program as a single larger batch.
    ``merge_vmap = False`` (an ablation for benchmarks; set it before the caller's program is
    traced) leaves the vmapped axes to JAX's batching of every simulator operation instead.
    """

    def __init__(self, config: GraspConfig, fn: Callable, models: gm.GraspModels):
        self.config = config
        self.models = models
        self.merge_vmap = True
        self._batch_fn = fn
        self._nested_jit = jax.jit(fn)
        # the merged batch is this jitted call, so a batch size traced before (the plain call,
        # another vmap) is not traced again under a vmap
        self._merged_fn = merge_vmap_axes(self._nested_jit)
        self._merged_jit = jax.jit(self._merged_fn)
        self._traces = 0
        self.traced_shapes: list[tuple[int, ...]] = []

    @property
    def batch_fn(self) -> Callable:
        """The batch function x (N, 7) -> outcomes without jit and without the merged vmap
        rule (what ``merge_vmap = False`` runs)."""
        return self._batch_fn

    @property
    def _fn(self):
        return self._merged_fn if self.merge_vmap else self._batch_fn

    @property
    def _jit(self):
        return self._merged_jit if self.merge_vmap else self._nested_jit

    @property
    def nested(self) -> Callable:
        """The jitted batch without the merged vmap rule: under ``jax.vmap`` JAX batches every
        simulator operation (what ``vmap="nested"`` of the grasp targets calls).  The same
        outcomes as the merged call; the faster of the two on an H200 for 4 seeds x 2,000
        attempts, 0.131 against 0.154 s per training epoch (BENCHMARKS.md, "Physics
        yardsticks and speed of every preset")."""
        return self._nested_jit

    @property
    def num_traces(self) -> int:
        return self._traces

    def unjitted(self, x):
        """The batch function without ``jax.jit`` (for use inside a caller's own jit)."""
        return self._fn(x)

    def __call__(self, x):
        return self._jit(x)


@functools.lru_cache(maxsize=8)
def _simulator(config: GraspConfig):
    """(models, outcomes): ``outcomes(x, c=None)`` is the traced batch of attempts that both
    rollouts of ``config`` wrap (cached per config, so they share the models)."""
    models = gm.build_models(config)
    m = mjx.put_model(models.sim, impl=config.impl)
    d_template = mjx.make_data(m)
    geo = gg.scene_geometry(models.sim)

    f32 = jnp.float32
    low, high = jnp.asarray(GRASP7_LOW), jnp.asarray(GRASP7_HIGH)
    brick_qpos = jnp.asarray(models.brick_qpos, f32)
    parked = jnp.asarray(gm.PARKED_POSE, f32)
    kp, kv, mass = (np.asarray(a, np.float64) for a in (models.kp, models.kv, models.mount_mass))
    brick_z0 = float(models.brick_qpos[2])

    def attempts(pose, gap, qpos0):
        """The batch's physics: (N, 6) mount poses, (N,) gaps, (N, nq) starts -> final qpos,
        qvel.  One ``lax.scan`` over time of the vmapped ``mjx.step``: the vmapped scan of one
        attempt, traced once under vmap instead of traced and then batched (30% less tracing;
        on 16 checked attempts the same rewards, verdicts and lifts bit for bit, the brick
        positions within 1e-10)."""
        ctrl = gm.control_schedule(pose, gap, config, kp, kv, mass, xp=jnp)  # (N, T, nu)
        d0 = jax.vmap(lambda q, u: d_template.replace(qpos=q, ctrl=u))(qpos0, ctrl[:, 0])
        step = jax.vmap(lambda d, u: mjx.step(m, d.replace(ctrl=u)))
        d, _ = jax.lax.scan(lambda d, u: (step(d, u), None), d0, jnp.swapaxes(ctrl, 0, 1))
        return d.qpos, d.qvel

    def outcomes(x, c=None):
        x = jnp.asarray(x, f32)
        if x.ndim != 2 or x.shape[1] != 7:
            raise ValueError(f"actions must have shape (N, 7), got {x.shape}")
        brick0, centre, finite_c = brick_qpos, None, None
        if c is not None:  # per-attempt brick poses; without them the program is unchanged
            gm.check_contexts(c, x.shape[0], values=False)
            c_safe, finite_c = gm.sanitize_contexts(jnp.asarray(c, f32), xp=jnp)
            brick0 = gm.brick_start_qpos(c_safe, models.brick_qpos, xp=jnp)
            centre = gm.brick_rest_centre(c_safe, xp=jnp)
        x_safe, finite_in = gm.sanitize_actions(x, low, high, xp=jnp)
        if finite_c is not None:
            finite_in = finite_in & finite_c
        pose, gap = gm.mount_pose(x_safe, xp=jnp)
        qpos0 = gm.start_qpos(pose, brick0, xp=jnp)
        dist0 = gg.check_distances(qpos0, geo, xp=jnp)  # (N, hand 3, obstacle 3)
        pen = jnp.any(dist0 < -config.penetration_tol, axis=(1, 2))
        depth = gm.penalised_depth(dist0, config.floor_margin, xp=jnp)  # the deepest hand geom at the start
        pose = jnp.where(pen[:, None], parked[None], pose)
        qpos0 = gm.start_qpos(pose, brick0, xp=jnp)
        qpos, qvel = attempts(pose, gap, qpos0)
        finite_state = jnp.all(jnp.isfinite(qpos), axis=-1) & jnp.all(jnp.isfinite(qvel), axis=-1)
        qpos = jnp.where(finite_state[:, None], qpos, qpos0)
        dist1 = gg.check_distances(qpos, geo, xp=jnp)
        left = jnp.min(dist1[:, 0, :2], axis=-1) < config.contact_tol
        right = jnp.min(dist1[:, 1, :2], axis=-1) < config.contact_tol
        left = left & finite_state & ~pen
        right = right & finite_state & ~pen
        lift = jnp.where(finite_state, qpos[:, 10] - brick_z0, 0.0)
        nonfinite = ~(finite_state & finite_in)
        success = (lift >= config.success_lift) & left & right & ~pen & ~nonfinite
        reward = gm.grasp_reward(x_safe, success, config, xp=jnp, centre=centre,
                                 start_penetration=pen, contact_left=left, contact_right=right,
                                 lift=lift, start_depth=depth)
        info = {"lift": lift, "contact_left": left, "contact_right": right,
                "start_penetration": pen, "nonfinite": nonfinite,
                "brick_pos": jnp.where(finite_state[:, None], qpos[:, 8:11], 0.0)}
        return reward, success, info

    return models, outcomes


def _with_precision(config: GraspConfig, fn: Callable, *args):
    if config.matmul_precision == "default":
        return fn(*args)
    with jax.default_matmul_precision(config.matmul_precision):
        return fn(*args)


@functools.lru_cache(maxsize=8)
def make_rollout(config: GraspConfig = GraspConfig()) -> GraspRollout:
    """Build the MJX rollout of a batch of grasp attempts for ``config`` (cached per config,
    so every user of one config shares one compiled function per batch size).

    The returned callable is pure and deterministic: x (N, 7) -> (reward, success, info), vmapped
    over attempts inside a ``lax.scan`` over the ``config.num_steps`` physics steps; it compiles once
    per batch size.  Any input is safe: non-finite entries are replaced by the box centre (and
    the attempt fails, flagged ``nonfinite``), everything is clipped to the grasp7 box.  The
    brick starts at its default pose; ``make_pose_rollout`` takes one pose per attempt.
    """
    models, outcomes = _simulator(config)
    rollout_obj = None

    def batch(x):
        rollout_obj._traces += 1
        rollout_obj.traced_shapes.append(tuple(x.shape))
        return _with_precision(config, outcomes, x)

    rollout_obj = GraspRollout(config, batch, models)
    return rollout_obj


class GraspPoseRollout(GraspRollout):
    """The jitted batch of attempts with one brick pose per attempt (``make_pose_rollout``).

    ``rollout(x, c)`` with x (N, 7) world-frame actions and c (N, 3) brick poses
    (x, y, yaw) returns what ``GraspRollout`` does; the start test, the success test and the
    reward's mu_t use each attempt's own brick.  Concrete contexts are checked eagerly
    (``grasp_model.check_contexts``: shape, range; a one-line ValueError); traced ones only
    for their shape, and a non-finite row fails its attempt, flagged ``nonfinite``.  The
    batch function takes the two as one (N, 10) array [x, c], so that under ``jax.vmap`` the
    vmapped axes merge into the attempt axis as for ``GraspRollout`` (``merge_vmap_axes``).
    """

    def unjitted(self, x, c):
        """The batch function without ``jax.jit`` (for use inside a caller's own jit)."""
        return self._fn(_packed(x, c))

    def __call__(self, x, c):
        return self._jit(_packed(x, c))


def _packed(x, c):
    """[x, c] (N, 10) float32 after ``check_contexts`` (values too when c is concrete)."""
    x = jnp.asarray(x, jnp.float32)
    gm.check_contexts_if_concrete(c, x.shape[0] if x.ndim == 2 else None)
    if x.ndim != 2 or x.shape[1] != 7:
        raise ValueError(f"actions must have shape (N, 7), got {x.shape}")
    return jnp.concatenate([x, jnp.asarray(c, jnp.float32)], axis=1)


@functools.lru_cache(maxsize=8)
def make_pose_rollout(config: GraspConfig = GraspConfig()) -> GraspPoseRollout:
    """The MJX rollout with the brick's pose as an input: ``rollout(x, c)``, x (N, 7) world
    actions, c (N, 3) = (x, y, yaw) of each attempt's brick (``grasp_model.brick_start_qpos``),
    all N in one jitted batch (cached per config; compiles once per batch size).

    A separate program from ``make_rollout(config)`` (which it shares the models with): the
    contextless rollout, its outputs and its compile count are untouched.  At
    c = DEFAULT_CONTEXT the brick starts in the settled pose bit for bit.
    """
    models, outcomes = _simulator(config)
    rollout_obj = None

    def batch(xc):
        rollout_obj._traces += 1
        rollout_obj.traced_shapes.append(tuple(xc.shape))
        return _with_precision(config, outcomes, xc[:, :7], xc[:, 7:])

    rollout_obj = GraspPoseRollout(config, batch, models)
    return rollout_obj


def reference_rollout(x, config: GraspConfig = GraspConfig(), nthread: int | None = None,
                      c=None):
    """Plain-MuJoCo reference of ``make_rollout(config)(x)``, or with brick poses c (N, 3) of
    ``make_pose_rollout(config)(x, c)`` (envs/grasp_reference.py)."""
    from envs.grasp_reference import reference_rollout as _reference

    return _reference(np.asarray(x), config, nthread, None if c is None else np.asarray(c))


def render_attempt(x7, config: GraspConfig = GraspConfig(), path_prefix: str = "grasp",
                   **kwargs) -> list:
    """PNG images (placed, closed, lifted) of one attempt (envs/grasp_render.py)."""
    from envs.grasp_render import render_attempt as _render

    return _render(x7, config, path_prefix, **kwargs)


def _occupied_yaw_bins(yaw, mask, num_bins: int, min_share: float, xp):
    """(counts, occupied) of ``count_yaw_modes``' circular bins, with numpy or jax.numpy: the
    masked yaws (mod 2 pi) per bin, and whether a bin holds at least ``min_share`` of them (and
    at least one)."""
    frac = xp.mod(yaw, 2 * math.pi) / (2 * math.pi)
    idx = xp.clip((frac * num_bins).astype(xp.int32), 0, num_bins - 1)
    one_hot = (idx[:, None] == xp.arange(num_bins)[None, :]) & mask[:, None]
    counts = xp.sum(one_hot.astype(xp.float32), axis=0)
    total = xp.sum(counts)
    occupied = (counts >= xp.maximum(min_share * total, 1.0)) & (counts > 0)
    return counts, occupied


def count_yaw_modes(yaw: jax.Array, mask: jax.Array, num_bins: int = 36,
                    min_share: float = 0.02) -> jax.Array:
    """Number of distinct yaw modes among the masked samples (METHOD §6: cluster on yaw mod 2pi).

    The yaws (mod 2 pi) are histogrammed into ``num_bins`` circular bins; a bin is occupied
    when it holds at least ``min_share`` of the masked samples (and at least one); a mode is a
    maximal circular run of occupied bins.  Returns an int32 scalar (0 when nothing is masked).
    """
    _, occupied = _occupied_yaw_bins(yaw, mask.astype(bool), num_bins, min_share, jnp)
    starts = occupied & ~jnp.roll(occupied, 1)
    runs = jnp.sum(starts.astype(jnp.int32))
    return jnp.where(jnp.all(occupied), 1, runs).astype(jnp.int32)


def yaw_mode_bins(yaw, mask, num_bins: int = 36, min_share: float = 0.02):
    """The bins behind ``count_yaw_modes`` (numpy), for figures: (counts (num_bins,) of the masked
    yaws mod 2 pi, mode (num_bins,) int: the mode index of an occupied bin, numbered from bin 0
    on, or -1).  The number of modes is ``mode.max() + 1``, as ``count_yaw_modes`` counts them."""
    counts, occupied = _occupied_yaw_bins(np.asarray(yaw, np.float32), np.asarray(mask, bool), num_bins,
                                          min_share, np)
    mode = np.full(num_bins, -1, np.int64)
    if occupied.all():
        return counts, np.zeros(num_bins, np.int64)
    if not occupied.any():
        return counts, mode
    first = int(np.argmin(occupied))  # an empty bin: runs start after it, none wraps past it
    k = -1
    for j in range(first, first + num_bins):
        b = j % num_bins
        if occupied[b]:
            if not occupied[(b - 1) % num_bins]:
                k += 1
            mode[b] = k
    return counts, mode


def _target_config(name: str, config: GraspConfig | None, kwargs: dict) -> GraspConfig:
    """The GraspConfig of a grasp target: ``config``, or GraspConfig(**kwargs) (not both)."""
    fields = [f.name for f in dataclasses.fields(GraspConfig)]
    unknown = sorted(set(kwargs) - set(fields))
    if unknown:
        raise ValueError(f"target {name!r} takes no argument(s) {unknown}; accepted: config, backend, "
                         f"{'vmap, ' if name not in GRASP_POSE_TARGET_NAMES else ''}"
                         f"{', '.join(fields)}")
    if config is None:
        return GraspConfig(**kwargs)
    if kwargs:
        raise ValueError(f"pass either config or GraspConfig fields, got both: {sorted(kwargs)}")
    return config


def _backend_rollout(config: GraspConfig, backend: str, pose: bool):
    """The rollout of ``backend``: MJX (``make_rollout`` / ``make_pose_rollout``) or plain
    MuJoCo behind ``jax.pure_callback`` (one object for both, c optional)."""
    if backend == "mjx":
        return make_pose_rollout(config) if pose else make_rollout(config)
    if backend == "mujoco":
        from envs.grasp_host import make_host_rollout

        return make_host_rollout(config)
    raise ValueError(f"unknown grasp backend {backend!r}; valid: {', '.join(GRASP_BACKENDS)}")


def _vmap_rule(rollout, backend: str, vmap: str):
    """The rollout's call for ``vmap`` (GRASP_VMAP_RULES); "nested" needs the MJX backend."""
    if vmap not in GRASP_VMAP_RULES:
        raise ValueError(f"unknown grasp vmap rule {vmap!r}; valid: {', '.join(GRASP_VMAP_RULES)}")
    if vmap == "merged":
        return rollout
    if backend != "mjx":
        raise ValueError(f"vmap='nested' needs backend='mjx' (the plain-MuJoCo backend always merges), "
                         f"got backend={backend!r}")
    return rollout.nested


def start_classes(x, config: GraspConfig = GraspConfig()) -> dict[str, np.ndarray]:
    """Where grasp7 actions x (N, 7) start, without simulating (numpy, float64).

    Returns (N,) bool arrays: ``floor`` / ``brick``: a hand geom deeper than
    ``config.penetration_tol`` in the floor / the brick at the start pose (the rollout's start
    test, on the closed-form box distances of ``grasp_geometry.check_distances``; both together
    are ``info["start_penetration"]``); ``fingers_up``: cos(roll) cos(pitch) < 0, the fingers'
    axis R (0, 0, -1) pointing above the horizon (a hand flipped over, which no grasp of the
    resting brick uses).  Non-finite actions are guarded as in the rollout.
    """
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[1] != 7:
        raise ValueError(f"actions must have shape (N, 7), got {x.shape}")
    models = gm.build_models(config)
    x_safe, _ = gm.sanitize_actions(x, GRASP7_LOW, GRASP7_HIGH, xp=np)
    pose, _ = gm.mount_pose(x_safe, xp=np)
    qpos0 = gm.start_qpos(pose, np.asarray(models.brick_qpos, np.float64), xp=np)
    dist0 = gg.check_distances(qpos0, gg.scene_geometry(models.sim), xp=np)  # (N, hand 3, obstacle 3)
    deep = dist0 < -config.penetration_tol
    return {"floor": np.any(deep[:, :, 2], axis=1), "brick": np.any(deep[:, :, :2], axis=(1, 2)),
            "fingers_up": np.cos(x_safe[:, 3]) * np.cos(x_safe[:, 4]) < 0}


def _outcome_metrics(r, success, info, yaw) -> dict:
    """The grasp targets' evaluate dict; ``yaw`` is the grasp's yaw on the brick."""
    yaw = jnp.clip(jnp.nan_to_num(yaw), -math.pi, math.pi)
    return {
        "success_rate": jnp.mean(success.astype(jnp.float32)),
        "mean_reward": jnp.mean(r),
        "mean_lift": jnp.mean(info["lift"]),
        "start_penetration_rate": jnp.mean(info["start_penetration"].astype(jnp.float32)),
        "nonfinite_rate": jnp.mean(info["nonfinite"].astype(jnp.float32)),
        "num_yaw_modes": count_yaw_modes(yaw, success).astype(jnp.float32),
    }


def make_grasp_target(name: str, config: GraspConfig | None = None, *, backend: str = "mjx",
                      vmap: str = "merged", **kwargs):
    """The ``grasp7`` / ``grasp3`` targets of the registry (envs/__init__.py).

    Args:
      name: "grasp7" (x = (px, py, pz, roll, pitch, yaw, gap)) or "grasp3" (x = (px, py, yaw)).
      config: a GraspConfig; alternatively its fields as keyword arguments.
      backend: "mjx" (default: the MJX rollout, one XLA program, the GPU path) or "mujoco"
        (plain MuJoCo on all host threads through ``jax.pure_callback``,
        ``envs/grasp_host.py``; about 12x faster than MJX on a CPU machine).
      vmap: with MJX, how a vmapped reward batches its attempts: "merged" (default: one flat
        batch) or "nested" (``GraspRollout.nested``); the outcomes are the same.
    Returns:
      envs.targets.Target with reward r(x) (N,) float32 and evaluate(key, x, log_prob_fn,
      alpha) -> success_rate, mean_reward, mean_lift, start_penetration_rate, nonfinite_rate,
      num_yaw_modes (among successes).  info holds the config, the rollout, the reference and
      the box.
    """
    from envs.targets import Target

    if name not in ("grasp7", "grasp3"):
        raise ValueError(f"unknown grasp target {name!r}; valid: grasp7, grasp3")
    config = _target_config(name, config, kwargs)
    rollout = _vmap_rule(_backend_rollout(config, backend, pose=False), backend, vmap)
    if name == "grasp7":
        dim, low, high = 7, GRASP7_LOW, GRASP7_HIGH
        to7 = lambda x: x  # noqa: E731
    else:
        dim, low, high = 3, GRASP3_LOW, GRASP3_HIGH
        to7 = lambda x: expand_grasp3(x, config)  # noqa: E731

    def reward(x):
        return rollout(to7(jnp.asarray(x, jnp.float32)))[0]

    def evaluate(key, x, log_prob_fn=None, alpha=1.0):
        del key, log_prob_fn, alpha  # the simulator is the yardstick; nothing is tempered
        x7 = to7(jnp.asarray(x, jnp.float32))
        r, success, info = rollout(x7)
        return _outcome_metrics(r, success, info, x7[:, 5])

    info = {"config": config, "rollout": rollout, "backend": backend, "to_grasp7": to7,
            "reference": lambda x: reference_rollout(np.asarray(to7(jnp.asarray(x))), config),
            "brick_centre": gm.BRICK_CENTRE.copy()}
    return Target(name=name, dim=dim, low=low.copy(), high=high.copy(), reward=reward,
                  evaluate=evaluate, info=info)


def _info_at_pose(rollout, to7, config: GraspConfig, c) -> dict:
    """The grasp facts of a pose target at one brick pose c (3,) (``ContextualTarget.at``):
    ``rollout`` x7 (N, 7) -> (reward, success, info) with the brick at c, ``to_grasp7``, and
    ``to_default_pose`` x (N, D) -> the same grasps relative to the brick moved to its default
    pose (``grasp_model.actions_at_default``), for what reads a grasp relative to the brick
    (yaw modes, start classes, renderings)."""
    c = jnp.asarray(c, jnp.float32)

    def run(x7):
        x7 = jnp.asarray(x7, jnp.float32)
        return rollout(x7, jnp.broadcast_to(c, x7.shape[:1] + (3,)))

    def to_default_pose(x):
        x7 = to7(x)
        return gm.actions_at_default(x7, jnp.broadcast_to(c, x7.shape[:1] + (3,)), xp=jnp)

    return {"rollout": run, "to_grasp7": to7, "to_default_pose": to_default_pose, "config": config,
            "context": c}


def make_grasp_pose_target(config: GraspConfig | None = None, *, backend: str = "mjx",
                           name: str = "grasp7_pose", **kwargs):
    """``grasp7_pose`` / ``grasp3_pose``: a grasp with the brick's pose on the tray as the context.

    x = (px, py, pz, roll, pitch, yaw, gap) in the world frame, as for grasp7 (the user knows
    the brick's pose, e.g. from a camera, and asks the policy for a world-frame grasp);
    c = (x, y, yaw) of the brick (``grasp_model.brick_start_qpos``), drawn uniformly from
    [CONTEXT_LOW, CONTEXT_HIGH) = x in [0.55, 0.65], y in [-0.05, 0.05], yaw in [-pi, pi).
    The action box is grasp7's: a successful grasp's TCP lies within 41 mm of the brick's
    centre in x-y (the brick must start between the open pads; 32.9 mm the farthest measured,
    docs/grasp.md, "The brick's pose as a context"), so [0.5, 0.7] x [-0.1, 0.1] holds every
    such TCP for every pose in the range.  The reward is grasp7's with mu_t the
    brick's own rest centre.  ``grasp3_pose`` is the same with grasp3's action x = (px, py,
    yaw) in the world frame (``expand_grasp3``: height, roll, pitch and gap fixed) and
    grasp3's box, which holds grasp7's x-y and yaw ranges.

    Args:
      config: a GraspConfig; alternatively its fields as keyword arguments.
      backend: "mjx" (``make_pose_rollout``) or "mujoco" (plain MuJoCo behind
        ``jax.pure_callback``).
      name: "grasp7_pose" (x (N, 7)) or "grasp3_pose" (x (N, 3)).
    Returns:
      envs.contextual.ContextualTarget with reward(x (N, D), c (N, 3)) -> (N,) float32,
      sample_context(key, n) -> (n, 3) (uniform over the range), features(c) -> (N, 4)
      = ((x - 0.6) / 0.05, y / 0.05, cos yaw, sin yaw) in [-1, 1]^4, evaluate(key, x (S, 7),
      c (3,), log_prob_fn=None, alpha=1.0) -> grasp7's evaluate dict at one pose
      (num_yaw_modes of the grasp's yaw on the brick, yaw - c_yaw) and ``eval_contexts``: 100
      fixed poses drawn from the range (numpy seed 20261216), held out from training;
      ``context_anchor`` = DEFAULT_CONTEXT, the tray centre with yaw 0 (a context
      curriculum of width w draws x, y, yaw within w of the range's half-widths around it).
      ``info`` adds rollout(x, c) -> (reward, success, info) of pairs, evaluate_pairs(key, x,
      c (S, 3)), the context box, the plain-MuJoCo reference, the pose helpers (on grasp7
      actions) and ``to_grasp7``.  Concrete contexts are checked (shape, range: a ValueError);
      traced ones for their shape.
    """
    from envs.contextual import ContextualTarget, uniform_contexts

    if name not in GRASP_POSE_TARGET_NAMES:
        raise ValueError(f"unknown grasp pose target {name!r}; valid: {', '.join(GRASP_POSE_TARGET_NAMES)}")
    config = _target_config(name, config, kwargs)
    rollout = _backend_rollout(config, backend, pose=True)
    centre = 0.5 * (gm.CONTEXT_LOW[:2] + gm.CONTEXT_HIGH[:2])
    half = 0.5 * (gm.CONTEXT_HIGH[:2] - gm.CONTEXT_LOW[:2])
    if name == "grasp7_pose":
        dim, low, high = 7, GRASP7_LOW, GRASP7_HIGH
        to7 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    else:
        dim, low, high = 3, GRASP3_LOW, GRASP3_HIGH
        to7 = lambda x: expand_grasp3(jnp.asarray(x, jnp.float32), config)  # noqa: E731

    def run(x, c):
        return rollout(to7(x), c)

    def reward(x, c):
        return run(x, c)[0]

    def features(c):
        c = jnp.asarray(c, jnp.float32)
        xy = (c[..., :2] - jnp.asarray(centre, jnp.float32)) / jnp.asarray(half, jnp.float32)
        return jnp.concatenate([xy, jnp.cos(c[..., 2:]), jnp.sin(c[..., 2:])], axis=-1)

    def evaluate_pairs(key, x, c, log_prob_fn=None, alpha=1.0):
        del key, log_prob_fn, alpha  # the simulator is the yardstick; nothing is tempered
        r, success, info = run(x, c)
        yaw = to7(x)[:, 5] - jnp.asarray(c, jnp.float32)[:, 2]
        return _outcome_metrics(r, success, info, jnp.mod(yaw + math.pi, 2 * math.pi) - math.pi)

    def evaluate(key, x, c, log_prob_fn=None, alpha=1.0):
        x = jnp.asarray(x, jnp.float32)
        pairs = jnp.broadcast_to(jnp.asarray(c, jnp.float32), x.shape[:1] + (3,))
        return evaluate_pairs(key, x, pairs, log_prob_fn, alpha)

    rng = np.random.default_rng(20261216)
    eval_contexts = rng.uniform(gm.CONTEXT_LOW, gm.CONTEXT_HIGH, (100, 3)).astype(np.float32)
    info = {"config": config, "rollout": run, "pose_rollout": rollout, "backend": backend,
            "evaluate_pairs": evaluate_pairs, "to_grasp7": to7,
            "context_low": gm.CONTEXT_LOW.copy(), "context_high": gm.CONTEXT_HIGH.copy(),
            "reference": lambda x, c: reference_rollout(np.asarray(to7(x)), config, c=np.asarray(c)),
            "default_context": gm.DEFAULT_CONTEXT.copy(),
            "actions_at_pose": lambda x, c: gm.actions_at_pose(x, c, xp=jnp),
            "actions_at_default": lambda x, c: gm.actions_at_default(x, c, xp=jnp),
            "context_names": ("brick x (m)", "brick y (m)", "brick yaw (rad)"),
            "info_at": lambda c: _info_at_pose(rollout, to7, config, c)}
    return ContextualTarget(
        name=name, dim=dim, low=low.copy(), high=high.copy(),
        context_dim=3, feature_dim=4, feature_low=-np.ones(4, np.float32),
        feature_high=np.ones(4, np.float32),
        sample_context=uniform_contexts(gm.CONTEXT_LOW, gm.CONTEXT_HIGH), features=features,
        reward=reward, evaluate=evaluate, eval_contexts=eval_contexts, info=info,
        context_anchor=gm.DEFAULT_CONTEXT.copy())
