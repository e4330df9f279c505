"""Closed-form geometry of the grasp scene: hand and brick boxes from qpos, box distances.

The MJX rollout uses these for its two tests outside the dynamics (a pose that starts in
penetration; a finger that touches the brick at the end), because they compile in a second
where an MJX collision pass over the check pairs takes tens of seconds on a CPU; the
plain-MuJoCo reference runs MuJoCo's own collision on the check model instead, so the two
implementations cross-check each other (tests/test_grasp.py).

Boxes are (centre (..., 3), rotation (..., 3, 3) with the box axes as columns, half sizes (3,)).
Signed distance of two boxes by the separating-axis theorem over the 15 candidate axes
(3 + 3 face normals, 9 edge-edge cross products):

    overlap(n) = r_A(n) + r_B(n) - |n . (c_B - c_A)|,   r(n) = sum_i h_i |n . a_i|,
    sd = -min_n overlap(n).

For overlapping boxes -sd is the exact penetration depth; for separated boxes sd is the
largest separation along a candidate axis, exact when the closest features are a face and a
vertex or two edges, a lower bound (at most sqrt(3) times smaller) otherwise.  The floor is
the half space z <= 0: sd = c_z - sum_i h_i |R_2i|.  All functions take an array module
``xp`` (numpy or jax.numpy).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["SceneGeometry", "scene_geometry", "euler_to_matrix", "quat_to_matrix",
           "box_box_distance", "box_floor_distance", "hand_and_brick_boxes", "check_distances"]


class SceneGeometry(NamedTuple):
    """Local placements of the check geoms, read from the compiled model (numpy float64).

    hand_geoms: (3, 3) centres of finger_left, finger_right, palm in their bodies' frames;
    finger_axes: (2, 3) slide axes of the two finger joints (hand frame);
    hand_sizes: (3, 3) half sizes; brick_geoms: (2, 3) centres of brick_body, brick_studs in
    the brick frame; brick_sizes: (2, 3).
    """

    hand_geoms: np.ndarray
    finger_axes: np.ndarray
    hand_sizes: np.ndarray
    brick_geoms: np.ndarray
    brick_sizes: np.ndarray


def scene_geometry(model) -> SceneGeometry:
    """Read the check geoms' placements from an MjModel of models/grasp_scene.xml."""
    hand = ("finger_left", "finger_right", "palm")
    brick = ("brick_body", "brick_studs")
    for name in ("finger_left", "finger_right"):
        if np.any(model.body_pos[model.body(name).id] != 0) or \
                np.any(model.body_quat[model.body(name).id] != [1, 0, 0, 0]):
            raise ValueError(f"finger body {name} must sit at the hand's origin")
    for name in hand + brick:
        if np.any(model.geom_quat[model.geom(name).id] != [1, 0, 0, 0]):
            raise ValueError(f"check geom {name} must be axis-aligned in its body")
    return SceneGeometry(
        hand_geoms=np.stack([model.geom_pos[model.geom(n).id] for n in hand]),
        finger_axes=np.stack([model.jnt_axis[model.joint(n).id]
                              for n in ("finger_left", "finger_right")]),
        hand_sizes=np.stack([model.geom_size[model.geom(n).id] for n in hand]),
        brick_geoms=np.stack([model.geom_pos[model.geom(n).id] for n in brick]),
        brick_sizes=np.stack([model.geom_size[model.geom(n).id] for n in brick]),
    )


def euler_to_matrix(roll, pitch, yaw, xp=np):
    """R = Rz(yaw) Ry(pitch) Rx(roll) (extrinsic x-y-z), (..., 3, 3)."""
    cr, sr = xp.cos(roll), xp.sin(roll)
    cp, sp = xp.cos(pitch), xp.sin(pitch)
    cy, sy = xp.cos(yaw), xp.sin(yaw)
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return xp.stack([xp.stack(r, axis=-1) for r in rows], axis=-2)


def quat_to_matrix(q, xp=np):
    """Unit quaternion (w, x, y, z) (..., 4) -> rotation (..., 3, 3); normalises first."""
    q = q / xp.sqrt(xp.sum(q * q, axis=-1, keepdims=True))
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return xp.stack([xp.stack(r, axis=-1) for r in rows], axis=-2)


def box_box_distance(ca, ra, ha, cb, rb, hb, xp=np):
    """Separating-axis signed distance of two boxes (see module doc), shape (...)."""
    batch = np.broadcast_shapes(ca.shape[:-1], cb.shape[:-1], ra.shape[:-2], rb.shape[:-2],
                                ha.shape[:-1], hb.shape[:-1])
    ca, cb, ha, hb = (xp.broadcast_to(a, batch + (3,)) for a in (ca, cb, ha, hb))
    ra, rb = (xp.broadcast_to(a, batch + (3, 3)) for a in (ra, rb))
    ax_a = xp.swapaxes(ra, -1, -2)  # (..., 3, 3) rows = axes of A
    ax_b = xp.swapaxes(rb, -1, -2)
    cross = xp.cross(ax_a[..., :, None, :], ax_b[..., None, :, :])  # (..., 3, 3, 3)
    cross = xp.reshape(cross, cross.shape[:-3] + (9, 3))
    norm = xp.sqrt(xp.sum(cross * cross, axis=-1, keepdims=True))
    degenerate = norm[..., 0] < 1e-6
    cross = cross / xp.maximum(norm, 1e-6)
    axes = xp.concatenate([ax_a, ax_b, cross], axis=-2)  # (..., 15, 3)
    r_a = xp.sum(xp.abs(xp.einsum("...kj,...ij->...ki", axes, ax_a)) * ha[..., None, :], axis=-1)
    r_b = xp.sum(xp.abs(xp.einsum("...kj,...ij->...ki", axes, ax_b)) * hb[..., None, :], axis=-1)
    centre = xp.abs(xp.einsum("...kj,...j->...k", axes, cb - ca))
    overlap = r_a + r_b - centre
    no_face = xp.zeros(degenerate.shape[:-1] + (6,), bool)
    overlap = xp.where(xp.concatenate([no_face, degenerate], axis=-1), xp.inf, overlap)
    return -xp.min(overlap, axis=-1)


def box_floor_distance(c, r, h, xp=np):
    """Signed distance of a box to the half space z <= 0: c_z - sum_i h_i |R_2i|."""
    return c[..., 2] - xp.sum(h * xp.abs(r[..., 2, :]), axis=-1)


def hand_and_brick_boxes(qpos, geo: SceneGeometry, xp=np):
    """World boxes of the check geoms in configuration qpos (N, 15).

    Returns ((N, 3, 3) hand centres, (N, 3, 3, 3) hand rotations), ((N, 2, 3) brick centres,
    (N, 2, 3, 3) brick rotations) for finger_left, finger_right, palm and brick_body,
    brick_studs.  qpos = (x, y, z, yaw, pitch, roll, q_left, q_right, brick pos, brick quat).
    """
    dtype = qpos.dtype
    p = qpos[:, 0:3]
    rot = euler_to_matrix(qpos[:, 5], qpos[:, 4], qpos[:, 3], xp)  # (N, 3, 3)
    local = xp.asarray(geo.hand_geoms, dtype)[None]  # (1, 3, 3)
    slide = xp.concatenate([qpos[:, 6:8, None] * xp.asarray(geo.finger_axes, dtype)[None],
                            xp.zeros((qpos.shape[0], 1, 3), dtype)], axis=1)  # (N, 3, 3)
    hand_c = p[:, None, :] + xp.einsum("nij,nkj->nki", rot, local + slide)
    hand_r = xp.broadcast_to(rot[:, None], (qpos.shape[0], 3, 3, 3))
    b_rot = quat_to_matrix(qpos[:, 11:15], xp)
    b_local = xp.asarray(geo.brick_geoms, dtype)[None]
    brick_c = qpos[:, None, 8:11] + xp.einsum("nij,nkj->nki", b_rot, b_local)
    brick_r = xp.broadcast_to(b_rot[:, None], (qpos.shape[0], 2, 3, 3))
    return (hand_c, hand_r), (brick_c, brick_r)


def check_distances(qpos, geo: SceneGeometry, xp=np):
    """Signed distances (N, 3, 3) of [finger_left, finger_right, palm] x [brick_body,
    brick_studs, floor] in configuration qpos (N, 15)."""
    (hc, hr), (bc, br) = hand_and_brick_boxes(qpos, geo, xp)
    hs = xp.asarray(geo.hand_sizes, qpos.dtype)
    bs = xp.asarray(geo.brick_sizes, qpos.dtype)
    to_brick = box_box_distance(hc[:, :, None], hr[:, :, None], hs[None, :, None],
                                bc[:, None, :], br[:, None, :], bs[None, None, :], xp)
    to_floor = box_floor_distance(hc, hr, hs[None], xp)
    return xp.concatenate([to_brick, to_floor[..., None]], axis=-1)
