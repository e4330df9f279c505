"""Plain-MuJoCo (C, float64) reference of the grasp attempt (METHOD.md §5).

The same attempt as the MJX rollout of ``envs/grasp.py``, built from the same pieces of
``envs/grasp_model.py`` (models, guards, start test, control schedule, success test, reward):
``mujoco.rollout`` steps all attempts open loop on a thread pool, the start-penetration and
end-contact tests call ``mj_fwdPosition`` on the check model.  This is the yardstick for MJX
(docs/grasp.md, benchmarks/grasp_sim.md) and the "plain MuJoCo on all cores" of the benchmark.
"""

from __future__ import annotations

import copy
import os
import time

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from envs import grasp_geometry as gg
from envs import grasp_model as gm

__all__ = ["reference_rollout", "check_contacts", "ReferenceRunner"]

_STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


def _check_ids(check: mujoco.MjModel):
    return (check.geom("finger_left").id, check.geom("finger_right").id,
            {check.geom("brick_body").id, check.geom("brick_studs").id})


def check_contacts(check: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, ids=None):
    """Distances of the check pairs in configuration ``qpos`` (plain MuJoCo).

    Returns:
      (min_dist_left_brick, min_dist_right_brick, min_dist_any): the smallest signed distance
      of a left- / right-finger contact with the brick (body or studs), and of any check
      contact (hands with brick or floor).  +inf where no contact lies within the margin.
    """
    data.qpos[:] = qpos
    data.qvel[:] = 0.0
    mujoco.mj_fwdPosition(check, data)
    left = right = anything = np.inf
    g_left, g_right, brick = ids or _check_ids(check)
    for i in range(data.ncon):
        con = data.contact[i]
        geoms = {int(con.geom1), int(con.geom2)}
        dist = float(con.dist)
        anything = min(anything, dist)
        if geoms & brick:
            if g_left in geoms:
                left = min(left, dist)
            if g_right in geoms:
                right = min(right, dist)
    return left, right, anything


class ReferenceRunner:
    """Reusable thread pool and per-thread MjData for repeated reference rollouts."""

    def __init__(self, config: gm.GraspConfig = gm.GraspConfig(), nthread: int | None = None):
        self.config = config
        self.models = gm.build_models(config)
        # a private copy whose only change: an unstable state stays non-finite (and is
        # flagged) instead of MuJoCo's automatic reset to qpos0
        self.sim = copy.copy(self.models.sim)
        self.sim.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        self.nthread = nthread or os.cpu_count() or 1
        self.datas = [mujoco.MjData(self.sim) for _ in range(self.nthread)]
        self.check_data = mujoco.MjData(self.models.check)
        self.check_ids = _check_ids(self.models.check)
        self.geometry = gg.scene_geometry(self.models.sim)
        self.pool = mj_rollout.Rollout(nthread=self.nthread)
        self.last_rollout_seconds = 0.0

    def close(self):
        self.pool.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def prepare(self, x: np.ndarray, c: np.ndarray | None = None, strict: bool = True,
                return_depth: bool = False):
        """Guards, start test and the rollout's inputs for actions ``x`` (N, 7): (x_safe,
        finite_in, pen, state0, ctrl), and with ``return_depth`` the start poses' depths for
        ``GraspConfig.reward_depth`` (N,) (m, >= 0) last: the penetration depth of the deepest hand
        geom in the brick or the floor (MuJoCo's collision on the check model), and with
        ``GraspConfig.floor_margin`` the depth below the plane that far above the floor where that is
        deeper (the hand boxes' closed-form floor distances, exact for a box on a plane).

        c: None (the brick at its default pose) or (N, 3) brick poses (x, y, yaw), one per
        attempt (``grasp_model.brick_start_qpos``); ``strict`` refuses poses outside the
        context range (a ValueError), else they are simulated as given.  A non-finite pose
        puts that brick at the default pose and its attempt fails (``finite_in`` false).
        """
        cfg, models = self.config, self.models
        x = np.asarray(x, np.float32).astype(np.float64)
        if x.ndim != 2 or x.shape[1] != 7:
            raise ValueError(f"actions must have shape (N, 7), got {x.shape}")
        brick0 = models.brick_qpos
        if c is not None:
            gm.check_contexts(c, len(x), values=strict)
            c_safe, finite_c = gm.sanitize_contexts(np.asarray(c, np.float32))
            brick0 = gm.brick_start_qpos(c_safe, models.brick_qpos, dtype=np.float64)
        x_safe, finite_in = gm.sanitize_actions(x, gm.GRASP7_LOW.astype(np.float64),
                                                gm.GRASP7_HIGH.astype(np.float64))
        if c is not None:
            finite_in = finite_in & finite_c
        pose, gap = gm.mount_pose(x_safe)
        qpos0 = gm.start_qpos(pose, brick0)
        depth = np.zeros(len(x))  # the deepest hand geom in the brick or the floor (m, >= 0)
        for i in range(len(x)):
            depth[i] = max(-check_contacts(models.check, self.check_data, qpos0[i], self.check_ids)[2], 0.0)
        pen = depth > cfg.penetration_tol
        if cfg.floor_margin:
            floor = gg.check_distances(qpos0, self.geometry, xp=np)[..., -1]  # (N, hand geoms)
            depth = np.maximum(depth, cfg.floor_margin - np.min(floor, axis=-1))
        pose = np.where(pen[:, None], gm.PARKED_POSE[None], pose)
        qpos0 = gm.start_qpos(pose, brick0)
        ctrl = gm.control_schedule(pose, gap, cfg, models.kp, models.kv, models.mount_mass)
        # full physics state = (time, qpos, qvel, act, ...): a reset state with qpos set
        data = self.datas[0]
        mujoco.mj_resetData(self.sim, data)
        template = np.zeros(mujoco.mj_stateSize(self.sim, _STATE_SPEC))
        mujoco.mj_getState(self.sim, data, template, _STATE_SPEC)
        state0 = np.tile(template, (len(x), 1))
        state0[:, 1:1 + self.sim.nq] = qpos0
        out = x_safe, finite_in, pen, state0, np.ascontiguousarray(ctrl)
        return out + (depth,) if return_depth else out

    def simulate(self, state0: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
        """All steps of all attempts through ``mujoco.rollout``; returns the final states."""
        start = time.perf_counter()
        states, _ = self.pool.rollout(self.sim, self.datas, state0, ctrl)
        self.last_rollout_seconds = time.perf_counter() - start
        return states[:, -1]

    def outcomes(self, x_safe, finite_in, pen, final_state, c: np.ndarray | None = None,
                 start_depth: np.ndarray | None = None):
        """Success test and reward from the final states (plain MuJoCo, float64); c: the
        brick poses given to ``prepare`` (the reward's mu_t is each attempt's brick);
        start_depth: ``prepare``'s depths (needed with ``GraspConfig.reward_depth``)."""
        cfg, models = self.config, self.models
        nq = models.sim.nq
        qpos = final_state[:, 1:1 + nq]
        qvel = final_state[:, 1 + nq:1 + nq + models.sim.nv]
        finite_state = np.all(np.isfinite(qpos), axis=1) & np.all(np.isfinite(qvel), axis=1)
        n = len(x_safe)
        left = np.zeros(n, bool)
        right = np.zeros(n, bool)
        for i in range(n):
            if finite_state[i]:
                dl, dr, _ = check_contacts(models.check, self.check_data, qpos[i], self.check_ids)
                left[i] = dl < cfg.contact_tol
                right[i] = dr < cfg.contact_tol
        lift = np.where(finite_state, qpos[:, 10] - models.brick_qpos[2], 0.0)
        nonfinite = ~(finite_state & finite_in)
        success = (lift >= cfg.success_lift) & left & right & ~pen & ~nonfinite
        centre = None
        if c is not None:
            c_safe, _ = gm.sanitize_contexts(np.asarray(c, np.float32))
            centre = gm.brick_rest_centre(c_safe, dtype=np.float64)
        reward = gm.grasp_reward(x_safe, success, cfg, centre=centre, start_penetration=pen,
                                 contact_left=left & ~pen, contact_right=right & ~pen, lift=lift,
                                 start_depth=start_depth)
        info = {"lift": lift, "contact_left": left & ~pen, "contact_right": right & ~pen,
                "start_penetration": pen, "nonfinite": nonfinite,
                "brick_pos": np.where(finite_state[:, None], qpos[:, 8:11], 0.0)}
        return reward, success, info

    def __call__(self, x: np.ndarray, c: np.ndarray | None = None, strict: bool = True):
        x_safe, finite_in, pen, state0, ctrl, depth = self.prepare(x, c, strict, return_depth=True)
        final = self.simulate(state0, ctrl)
        return self.outcomes(x_safe, finite_in, pen, final, c, start_depth=depth)


def reference_rollout(x: np.ndarray, config: gm.GraspConfig = gm.GraspConfig(),
                      nthread: int | None = None, c: np.ndarray | None = None):
    """The grasp attempts of ``x`` (N, 7) in plain MuJoCo on ``nthread`` threads (all cores),
    with the brick at its default pose or, given c (N, 3), at each attempt's pose (x, y, yaw).

    Returns the same outcomes as the MJX rollout, in float64 numpy:
      (reward (N,), success (N,) bool, info dict of (N,) arrays: lift, contact_left,
      contact_right, start_penetration, nonfinite; brick_pos (N, 3)).
    """
    with ReferenceRunner(config, nthread) as runner:
        return runner(x, c)
