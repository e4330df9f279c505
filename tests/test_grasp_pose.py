"""The grasps with the brick's pose as a context (grasp7_pose, grasp3_pose): MJX and plain MuJoCo.

The MJX pose rollout compiles once, for a batch of 8, in the module fixture; every MJX case
sits in that batch.  The rest runs in plain MuJoCo (seconds).
"""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs import grasp
from envs import grasp_geometry as gg
from envs import grasp_model as gm
from envs.grasp_reference import ReferenceRunner
from tests.jaxpr_calls import jit_call_input_shapes

BATCH = 8
PI = math.pi

# Grasps relative to the brick at its default pose (px, py, pz, roll, pitch, yaw, gap), each
# moved with its row's brick pose; expected success.
RELATIVE = np.array([
    [0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005],         # 0 centred, across the short side
    [0.6, 0.0, 0.009, 0.0, 0.0, PI / 2, 0.02],       # 1 across the long side
    [0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.02],          # 2 gap wider than the brick
    [0.6, 0.04, 0.009, 0.0, 0.0, 0.0, 0.005],        # 3 right finger inside the brick
    [0.605, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005],       # 4 5 mm off along the long side
    [0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.005],           # 5 fingertips 7 mm inside the floor
    [0.6, 0.0, 0.009, 0.0, 0.0, PI, 0.005],          # 6 yaw pi, at the default pose
    [0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005],         # 7 a non-finite brick pose
], np.float32)
POSES = np.array([
    [0.63, 0.03, 0.7],
    [0.56, -0.04, -2.0],
    [0.65, 0.05, PI / 2],
    [0.55, 0.05, 2.9],
    [0.62, -0.05, -PI],
    [0.58, 0.01, 1.2],
    [0.6, 0.0, 0.0],
    [np.nan, 0.0, 0.0],
], np.float32)
EXPECTED_SUCCESS = np.array([1, 1, 0, 0, 1, 0, 1, 0], bool)
EXPECTED_PENETRATION = np.array([0, 0, 0, 1, 0, 1, 0, 0], bool)


@pytest.fixture(scope="module")
def reference():
    with ReferenceRunner(gm.GraspConfig()) as runner:
        yield runner


@pytest.fixture(scope="module")
def pose_rollout():
    return grasp.make_pose_rollout(grasp.GraspConfig())


@pytest.fixture(scope="module")
def mjx_cases(pose_rollout):
    """The MJX outcomes of RELATIVE moved to POSES (a non-finite pose is not refused: its
    attempt fails, flagged, like a non-finite action's)."""
    x = gm.actions_at_pose(RELATIVE, np.nan_to_num(POSES))
    reward, success, info = pose_rollout(jnp.asarray(x), jnp.asarray(POSES))
    return x, (np.asarray(reward), np.asarray(success), {k: np.asarray(v) for k, v in info.items()})


def test_mjx_agrees_with_plain_mujoco_at_other_poses(mjx_cases, reference):
    x, (reward, success, info) = mjx_cases
    ref_reward, ref_success, ref_info = reference(x, POSES)
    np.testing.assert_array_equal(ref_success, EXPECTED_SUCCESS)
    np.testing.assert_array_equal(ref_info["start_penetration"], EXPECTED_PENETRATION)
    np.testing.assert_array_equal(success, ref_success)
    for key in ("start_penetration", "contact_left", "contact_right", "nonfinite"):
        np.testing.assert_array_equal(info[key], ref_info[key], err_msg=key)
    np.testing.assert_array_equal(info["nonfinite"], np.isnan(POSES[:, 0]))
    np.testing.assert_allclose(info["lift"], ref_info["lift"], atol=5e-3)
    np.testing.assert_allclose(reward, ref_reward, rtol=1e-5, atol=1e-5)
    # the lifted bricks end up above their own start, 0.1 m up (not above the default pose)
    ok = EXPECTED_SUCCESS
    np.testing.assert_allclose(info["brick_pos"][ok, :2], POSES[ok, :2], atol=0.01)
    np.testing.assert_allclose(info["brick_pos"][ok, 2], 0.1 + gm.BRICK_CENTRE[2], atol=0.01)


def test_reward_centre_is_the_brick_at_its_pose(mjx_cases):
    """r_l is centred on each brick's rest centre: the moved grasps keep their distance to it."""
    x, (reward, success, _) = mjx_cases
    cfg = gm.GraspConfig()
    x64 = np.clip(x.astype(np.float64), gm.GRASP7_LOW, gm.GRASP7_HIGH)
    centre = np.concatenate([np.nan_to_num(POSES[:, :2], nan=0.6), np.full((BATCH, 1), 0.0048)], 1)
    d = np.linalg.norm(x64[:, :3] - centre, axis=1)
    s = np.where(success, 0.0, np.log(cfg.success_low))
    expected = s - d ** 2 / (2 * cfg.reward_v) - 0.5 * np.log(2 * np.pi * cfg.reward_v)
    np.testing.assert_allclose(reward, expected, rtol=1e-5, atol=1e-5)


def test_mjx_near_brick_agreement_at_random_poses(pose_rollout, reference):
    """32 near-brick attempts that start free, each at its own random brick pose."""
    rng = np.random.default_rng(11)
    rel = gm.near_brick_actions(rng, 1024)  # ~5% of them start free
    c = rng.uniform(gm.CONTEXT_LOW, gm.CONTEXT_HIGH, (1024, 3)).astype(np.float32)
    x = gm.actions_at_pose(rel, c)
    free = ~reference.prepare(x, c)[2]
    x, c = x[free][:32], c[free][:32]
    assert len(x) == 32
    success, traces = [], []
    for i in range(0, 32, BATCH):
        out = pose_rollout(jnp.asarray(x[i:i + BATCH]), jnp.asarray(c[i:i + BATCH]))
        success.append(np.asarray(out[1]))
        traces.append(pose_rollout.num_traces)
    success = np.concatenate(success)
    _, ref_success, _ = reference(x, c)
    assert 0.05 < ref_success.mean() < 0.95  # successes and failures are both common
    assert np.mean(success == ref_success) >= 0.9
    assert len(set(traces)) == 1  # one program for every pose


def test_vmapped_pose_rollout_is_one_flat_batch(pose_rollout):
    """Seeds vmapped over the pose rollout trace it as one batch of seeds x attempts, with the
    poses vmapped too or shared."""
    x = jnp.asarray(RELATIVE).reshape(2, 4, 7)
    c = jnp.asarray(np.nan_to_num(POSES)).reshape(2, 4, 3)
    for in_axes, poses in ((0, c), ((0, None), c[0])):
        vmapped = jax.vmap(pose_rollout, in_axes=in_axes)
        program = jax.make_jaxpr(vmapped)(x, poses)
        assert jit_call_input_shapes(program, "batch") == [((8, 10),)], in_axes  # one flat call
        out = jax.eval_shape(vmapped, x, poses)
        assert out[0].shape == (2, 4) and out[2]["brick_pos"].shape == (2, 4, 3)
    assert all(len(shape) == 2 for shape in pose_rollout.traced_shapes)  # never batched op by op


def test_the_same_relative_grasp_works_at_every_pose(reference):
    """Equivariance (plain MuJoCo): grasps moved with the brick keep their verdicts, lifts and
    the brick's end pose (moved likewise), at poses across the whole context range."""
    rel = RELATIVE[:7]
    base_reward, base_success, base_info = reference(rel)
    poses = np.array([[0.65, 0.05, 0.3], [0.55, -0.05, -1.9], [0.57, 0.04, 2.6],
                      [0.64, -0.03, -PI]], np.float32)
    for c in poses:
        cc = np.tile(c, (len(rel), 1))
        reward, success, info = reference(gm.actions_at_pose(rel, cc), cc)
        np.testing.assert_array_equal(success, base_success, err_msg=str(c))
        np.testing.assert_array_equal(info["start_penetration"], base_info["start_penetration"])
        np.testing.assert_allclose(info["lift"], base_info["lift"], atol=2e-3, err_msg=str(c))
        # the brick's end position is the default's, moved by the same planar motion
        moved = gm.actions_at_pose(np.concatenate([base_info["brick_pos"], np.zeros((7, 4))], 1)
                                   .astype(np.float32), cc)[:, :3]
        np.testing.assert_allclose(info["brick_pos"], moved, atol=2e-3, err_msg=str(c))
        np.testing.assert_allclose(reward, base_reward, atol=1e-3, err_msg=str(c))
    assert base_success.sum() >= 3
    # the brick is symmetric under a half turn: the same world actions at yaw and yaw - pi
    c = np.tile(poses[0], (len(rel), 1))
    turned = c - np.array([0.0, 0.0, PI], np.float32)
    x = gm.actions_at_pose(rel, c)
    np.testing.assert_array_equal(reference(x, turned)[1], reference(x, c)[1])


def test_default_pose_is_the_contextless_attempt_bitwise(reference):
    x = RELATIVE[:7]
    c = np.tile(gm.DEFAULT_CONTEXT, (len(x), 1))
    base = reference(x)
    posed = reference(x, c)
    np.testing.assert_array_equal(posed[0], base[0])
    np.testing.assert_array_equal(posed[1], base[1])
    for key in base[2]:
        np.testing.assert_array_equal(posed[2][key], base[2][key], err_msg=key)
    settled = gm.build_models(gm.GraspConfig()).brick_qpos
    in_f32 = jax.jit(lambda cc: gm.brick_start_qpos(cc, settled, xp=jnp))(jnp.asarray(c))
    np.testing.assert_array_equal(np.asarray(in_f32), np.tile(settled.astype(np.float32), (7, 1)))
    np.testing.assert_array_equal(gm.brick_start_qpos(c, settled, dtype=np.float64),
                                  np.tile(settled, (7, 1)))


def test_brick_and_hand_poses_match_mujoco_kinematics():
    """brick_start_qpos and actions_at_pose against MuJoCo's own frames: the brick body and the
    hand at pose c are the default ones moved by Rz(c_yaw) about (0.6, 0) and shifted to c_xy."""
    models = gm.build_models(gm.GraspConfig())
    m, data = models.sim, mujoco.MjData(models.sim)
    rng = np.random.default_rng(4)
    c = rng.uniform(gm.CONTEXT_LOW, gm.CONTEXT_HIGH, (6, 3)).astype(np.float32)
    rel = gm.near_brick_actions(rng, 6, radius=0.02, tilt=0.8)
    settled = models.brick_qpos.copy()
    settled[3:7] = [np.cos(0.05), np.sin(0.05), 0.0, 0.0]  # a tilted start: a full rotation test
    brick = gm.brick_start_qpos(c, settled, dtype=np.float64)
    world = gm.actions_at_pose(rel, c).astype(np.float64)

    def frames(x7, brick7):
        data.qpos[:] = gm.start_qpos(gm.mount_pose(x7[None])[0], brick7)[0]
        mujoco.mj_kinematics(m, data)
        return [(data.xpos[m.body(b).id].copy(), data.xmat[m.body(b).id].reshape(3, 3).copy())
                for b in ("brick", "hand")]

    for i in range(6):
        rz = gg.euler_to_matrix(0.0, 0.0, float(c[i, 2]))
        shift = np.array([c[i, 0] - 0.6, c[i, 1], 0.0])
        home = np.array([0.6, 0.0, 0.0])
        base = frames(rel[i].astype(np.float64), settled)
        moved = frames(world[i], brick[i])
        for (p0, r0), (p1, r1) in zip(base, moved):
            np.testing.assert_allclose(p1, home + shift + rz @ (p0 - home), atol=1e-6)
            np.testing.assert_allclose(r1, rz @ r0, atol=1e-6)
    np.testing.assert_allclose(gm.actions_at_default(gm.actions_at_pose(rel, c), c), rel,
                               atol=1e-6)


@pytest.mark.parametrize("c, match", [
    (np.zeros((BATCH, 2)), r"shape \(8, 3\)"),
    (np.zeros((BATCH + 1, 3)), r"shape \(8, 3\)"),
    (np.zeros(3), r"shape \(8, 3\)"),
    (np.tile([0.7, 0.0, 0.0], (BATCH, 1)), r"\(0.7, 0, 0\) \(row 0\) is outside the context range"),
    (np.tile([0.6, -0.06, 0.0], (BATCH, 1)), "outside the context range"),
    (np.tile([0.6, 0.0, 3.5], (BATCH, 1)), r"yaw in \[-pi, pi\]"),
])
def test_bad_contexts_are_one_line_errors(c, match, pose_rollout, reference):
    x = np.tile(RELATIVE[:1], (BATCH, 1))
    host = envs.make_target("grasp7_pose", backend="mujoco")
    for call in (lambda: pose_rollout(x, c), lambda: reference(x, c),
                 lambda: host.reward(x, c), lambda: grasp.reference_rollout(x, c=c)):
        with pytest.raises(ValueError, match=match) as err:
            call()
        assert "\n" not in str(err.value)
    if np.shape(c)[-1:] != (3,) or np.shape(c)[0] != BATCH:  # shapes are refused under jit too
        with pytest.raises(ValueError, match="shape"):
            jax.jit(host.reward)(x, jnp.asarray(c, jnp.float32))


def test_grasp7_pose_target_on_the_host_backend_under_jit_and_vmap(reference):
    target = envs.make_target("grasp7_pose", backend="mujoco")
    assert (target.name, target.dim, target.context_dim) == ("grasp7_pose", 7, 3)
    np.testing.assert_array_equal(target.low, gm.GRASP7_LOW)
    np.testing.assert_array_equal(target.info["context_low"], gm.CONTEXT_LOW)
    assert envs.is_contextual(target) and target.eval_contexts.shape == (100, 3)
    ev = target.eval_contexts
    assert np.all((ev >= gm.CONTEXT_LOW) & (ev <= gm.CONTEXT_HIGH))
    c = jax.jit(target.sample_context, static_argnums=1)(jax.random.key(0), 7)
    assert c.shape == (7, 3) and c.dtype == jnp.float32
    c = np.asarray(c)
    assert np.all((c >= gm.CONTEXT_LOW) & (c <= gm.CONTEXT_HIGH))
    wide = np.asarray(target.sample_context(jax.random.key(1), 4000))
    assert np.all(wide.min(0) < gm.CONTEXT_LOW + 0.01 * (gm.CONTEXT_HIGH - gm.CONTEXT_LOW))
    assert np.all(wide.max(0) > gm.CONTEXT_HIGH - 0.01 * (gm.CONTEXT_HIGH - gm.CONTEXT_LOW))
    x = gm.actions_at_pose(RELATIVE[:7], c)
    reward = jax.jit(target.reward)(x, c)
    ref_reward, ref_success, _ = reference(x, c)
    np.testing.assert_allclose(np.asarray(reward), ref_reward, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(ref_success, EXPECTED_SUCCESS[:7])
    # vmap over a leading axis of contexts (the actions shared), and of both
    both = jax.jit(jax.vmap(target.reward))(np.stack([x, x[::-1]]), np.stack([c, c[::-1]]))
    np.testing.assert_allclose(np.asarray(both[1]), np.asarray(reward)[::-1], rtol=1e-6)
    shared = jax.jit(jax.vmap(target.reward, in_axes=(None, 0)))(x, np.stack([c, c]))
    np.testing.assert_allclose(np.asarray(shared), np.stack([reward, reward]), rtol=1e-6)
    # the contextless grasp7 reward at the default pose, bit for bit
    c0 = np.tile(gm.DEFAULT_CONTEXT, (7, 1))
    r7 = envs.make_target("grasp7", backend="mujoco").reward(RELATIVE[:7])
    np.testing.assert_array_equal(np.asarray(target.reward(RELATIVE[:7], c0)), np.asarray(r7))
    feats = np.asarray(target.features(c))
    assert feats.shape == (7, 4) and np.all(np.abs(feats) <= 1.0 + 1e-6)
    np.testing.assert_allclose(feats[:, 2] ** 2 + feats[:, 3] ** 2, 1.0, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(target.features(gm.DEFAULT_CONTEXT[None])),
                               [[0.0, 0.0, 1.0, 0.0]], atol=1e-6)
    np.testing.assert_array_equal(target.context_anchor, gm.DEFAULT_CONTEXT)  # the curriculum's tray centre
    # evaluate at one pose is the pairs' evaluate with that pose broadcast
    one = jax.jit(target.evaluate)(jax.random.key(0), x, c[0])
    pairs = target.info["evaluate_pairs"](jax.random.key(0), x, np.tile(c[0], (7, 1)))
    assert float(one["success_rate"]) == float(pairs["success_rate"])
    metrics = jax.jit(target.info["evaluate_pairs"])(jax.random.key(0), x, c)
    assert set(metrics) == {"success_rate", "mean_reward", "mean_lift",
                            "start_penetration_rate", "nonfinite_rate", "num_yaw_modes"}
    assert float(metrics["success_rate"]) == pytest.approx(4 / 7)
    # the successes' yaws on the brick (yaw - c_yaw, wrapped) are 0, pi/2, 0 and pi: three
    # modes, though their world yaws are spread by the random brick yaws
    assert float(metrics["num_yaw_modes"]) == 3
    with pytest.raises(ValueError, match="grasp9_pose"):
        envs.make_target("grasp9_pose")
    with pytest.raises(ValueError, match="bogus"):
        envs.make_target("grasp7_pose", bogus=1.0)


def test_grasp3_pose_is_grasp7_pose_with_grasp3s_fixed_height_tilt_and_gap():
    target = envs.make_target("grasp3_pose", backend="mujoco")
    seven = envs.make_target("grasp7_pose", backend="mujoco")
    assert (target.name, target.dim, target.context_dim, target.feature_dim) == ("grasp3_pose", 3, 3, 4)
    np.testing.assert_array_equal(target.low, gm.GRASP3_LOW)
    np.testing.assert_array_equal(target.high, gm.GRASP3_HIGH)
    np.testing.assert_array_equal(target.eval_contexts, seven.eval_contexts)
    rows = [0, 4, 6, 3]  # the grasp3 height, tilt and gap: centred, 5 mm off, yaw pi, finger in the brick
    c = POSES[rows]
    x7 = np.asarray(gm.actions_at_pose(RELATIVE[rows], c), np.float32)
    x3 = x7[:, [0, 1, 5]]
    np.testing.assert_array_equal(np.asarray(target.info["to_grasp7"](x3)), x7)
    r3 = jax.jit(target.reward)(x3, c)
    np.testing.assert_array_equal(np.asarray(r3), np.asarray(seven.reward(x7, c)))
    _, success, info = target.info["reference"](x3, c)
    np.testing.assert_array_equal(success, EXPECTED_SUCCESS[rows])
    np.testing.assert_array_equal(info["start_penetration"], EXPECTED_PENETRATION[rows])
    # the plain target at one pose: its rollout is the pose rollout at c, and to_default_pose moves
    # the grasps back with the brick, so start_classes reads them as the rollout's start test does
    for i, row in enumerate(rows):
        at = target.at(c[i])
        _, ok_at, info_at = at.info["rollout"](at.info["to_grasp7"](x3[i:i + 1]))
        assert bool(ok_at[0]) == EXPECTED_SUCCESS[row]
        rel = np.asarray(at.info["to_default_pose"](x3[i:i + 1]))
        d = rel - RELATIVE[row:row + 1]
        d[:, 5] = np.mod(d[:, 5] + PI, 2 * PI) - PI  # yaw up to a whole turn
        np.testing.assert_allclose(d, 0.0, atol=1e-5)
        start = grasp.start_classes(rel)
        assert bool(start["floor"][0] | start["brick"][0]) == bool(info_at["start_penetration"][0]) == \
            EXPECTED_PENETRATION[row]
    at_first = np.asarray(gm.actions_at_pose(RELATIVE[[0, 4, 3]], c[[0, 0, 0]]), np.float32)[:, [0, 1, 5]]
    metrics = target.evaluate(jax.random.key(0), at_first, c[0])  # three grasps at the first row's pose
    assert float(metrics["success_rate"]) == pytest.approx(2 / 3)
    assert float(metrics["start_penetration_rate"]) == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match=r"grasp3 actions must have shape \(N, 3\)"):
        target.reward(x7, c)
    with pytest.raises(ValueError, match=r"takes no argument\(s\) \['vmap'\]; accepted: config, backend, timestep"):
        envs.make_target("grasp3_pose", vmap="nested")
