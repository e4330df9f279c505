"""Yardsticks of the grasp physics (plain MuJoCo): near-brick attempt sets, pad penetration,
the same physics at a finer step (``benchmarks/grasp_physics.py``, tests/test_grasp_physics.py).

* ``DISTRIBUTIONS``: near-brick action distributions (``free_actions`` keeps the attempts that
  start free of penetration: the others fail trivially in every configuration).
* ``trajectories``: the reference rollout's outcomes and the qpos of every step.
* ``pad_penetration``: the pad-brick depth max(0, -distance) of each finger against the brick
  (body or studs) at every step, from the closed-form box distances of
  ``envs/grasp_geometry.py`` (exact for penetration).  "Held" = the steps at which the brick's
  centre is more than ``HELD_RISE`` above its rest height and both pads are within
  ``contact_tol`` of it.
* ``fine_config``: the same physics with the timestep divided (contact time constant kept in
  seconds, durations kept, so the model is the same and only the integration is finer).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from envs import grasp_geometry as gg
from envs import grasp_model as gm

__all__ = ["HELD_RISE", "HALF_FINGER", "DISTRIBUTIONS", "free_actions", "trajectories",
           "pad_penetration", "fine_config"]

#: Rise of the brick's centre (m) above which a step counts as "held" (off the floor).
HELD_RISE = 0.005
#: Half the fingers' thickness (6 mm): the deepest pad-brick penetration allowed anywhere.
HALF_FINGER = 0.003


def _ball(rng, n, radius):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return radius * rng.uniform(size=(n, 1)) ** (1 / 3) * d


def _disc(rng, n, radius):
    angle = rng.uniform(-np.pi, np.pi, n)
    r = radius * np.sqrt(rng.uniform(size=n))
    return np.stack([r * np.cos(angle), r * np.sin(angle)], axis=1)


def _actions(pos, roll, pitch, yaw, gap):
    return np.concatenate([pos, np.stack([roll, pitch, yaw, gap], axis=1)],
                          axis=1).astype(np.float32)


def dist_bench(rng, n):
    """grasp_sim.py's set: TCP in the 1 cm ball, roll and pitch within 0.3 rad, any yaw/gap."""
    return gm.near_brick_actions(rng, n)


def dist_upright(rng, n):
    """Upright hand, TCP within 15 mm of the centre in x-y, height 7..30 mm, gap 0..40 mm."""
    xy = gm.BRICK_CENTRE[:2] + _disc(rng, n, 0.015)
    pos = np.concatenate([xy, rng.uniform(0.007, 0.03, (n, 1))], axis=1)
    zero = np.zeros(n)
    return _actions(pos, zero, zero, rng.uniform(-np.pi, np.pi, n), rng.uniform(0, 0.04, n))


def dist_tilted(rng, n):
    """TCP in the 15 mm ball around (centre + 12 mm up), roll and pitch within 0.6 rad."""
    pos = gm.BRICK_CENTRE + np.array([0, 0, 0.012]) + _ball(rng, n, 0.015)
    return _actions(pos, rng.uniform(-0.6, 0.6, n), rng.uniform(-0.6, 0.6, n),
                    rng.uniform(-np.pi, np.pi, n), rng.uniform(0, 0.08, n))


def dist_grasp3(rng, n):
    """grasp3's fixed pose (pz 9 mm, upright, gap 5 mm), TCP within 15 mm in x-y, any yaw."""
    x3 = np.concatenate([gm.BRICK_CENTRE[:2] + _disc(rng, n, 0.015),
                         rng.uniform(-np.pi, np.pi, (n, 1))], axis=1).astype(np.float32)
    return gm.expand_grasp3_np(x3)


DISTRIBUTIONS = {"bench": dist_bench, "upright": dist_upright, "tilted": dist_tilted,
                 "grasp3": dist_grasp3}


def free_actions(runner, dist, n, seed):
    """n actions of ``dist`` that start free of penetration (rejection sampling)."""
    if dist not in DISTRIBUTIONS:
        raise ValueError(f"unknown distribution {dist!r}; known: {sorted(DISTRIBUTIONS)}")
    rng = np.random.default_rng(seed)
    out, have = [], 0
    while have < n:
        x = DISTRIBUTIONS[dist](rng, 4 * n)
        x = x[~runner.prepare(x)[2]]
        out.append(x)
        have += len(x)
    return np.concatenate(out)[:n]


def trajectories(runner, x):
    """Plain MuJoCo: (outcomes of ``runner(x)``, qpos of every step (N, T, nq))."""
    x_safe, finite_in, pen, state0, ctrl = runner.prepare(x)
    states, _ = runner.pool.rollout(runner.sim, runner.datas, state0, ctrl)
    nq = runner.sim.nq
    outcomes = runner.outcomes(x_safe, finite_in, pen, states[:, -1])
    return outcomes, states[:, :, 1:1 + nq]


def pad_penetration(qpos, runner):
    """Pad-brick penetration statistics of trajectories qpos (N, T, nq) (module doc).

    Returns a dict: pen_held_median_mm (median over held (attempt, step, pad) samples),
    pen_held_peak_median_mm (median over held attempts of their deepest held step),
    pen_held_p99_mm, pen_max_mm (deepest of any attempt at any step, held or not),
    pen_over_half_finger (attempts ever deeper than ``HALF_FINGER``), held_attempts.
    """
    n, t, nq = qpos.shape
    geo = gg.scene_geometry(runner.models.sim)
    flat = qpos.reshape(n * t, nq)
    ok = np.all(np.isfinite(flat), axis=1)
    dist = np.full((n * t, 3, 3), np.inf)
    dist[ok] = gg.check_distances(flat[ok], geo)
    pad = np.min(dist[:, :2, :2], axis=-1).reshape(n, t, 2)  # fingers x (body, studs)
    depth = np.maximum(0.0, -pad)
    rise = qpos[:, :, 10] - runner.models.brick_qpos[2]
    held = (rise > HELD_RISE) & np.all(pad < runner.config.contact_tol, axis=-1)
    held_depth = depth[held]  # (samples, 2)
    per_attempt = np.where(held[..., None], depth, 0.0).max(axis=(1, 2))[held.any(axis=1)]
    return {"pen_held_median_mm": 1e3 * float(np.median(held_depth)) if held_depth.size else 0.0,
            "pen_held_peak_median_mm": 1e3 * float(np.median(per_attempt))
            if per_attempt.size else 0.0,
            "pen_held_p99_mm": 1e3 * float(np.quantile(held_depth, 0.99))
            if held_depth.size else 0.0,
            "pen_max_mm": 1e3 * float(np.max(depth)),
            "pen_over_half_finger": int(np.sum(depth.max(axis=(1, 2)) > HALF_FINGER)),
            "held_attempts": int(held.any(axis=1).sum())}


def fine_config(config, divide: int = 4):
    """The same physics with the timestep divided by ``divide`` (contact time constant kept)."""
    if not (isinstance(divide, int) and divide >= 1):
        raise ValueError(f"divide must be an int >= 1, got {divide!r}")
    timeconst = config.contact_timeconst or 2 * config.timestep
    return dataclasses.replace(config, timestep=config.timestep / divide,
                               contact_timeconst=timeconst)
