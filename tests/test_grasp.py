"""The MJX grasp environment (envs/grasp.py) against plain MuJoCo and closed forms.

MJX compiles slowly on a CPU, so the rollout is compiled once, for a batch of 8, by the
module fixture; every hand-made case sits in that batch and larger samples are chunked
through it.
"""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import grasp
from envs import grasp_geometry as gg
from envs import grasp_model as gm
from envs.grasp_reference import ReferenceRunner
from tests.jaxpr_calls import jit_call_input_shapes

BATCH = 8
PI = math.pi

# (px, py, pz, roll, pitch, yaw, gap); expected success
CASES = np.array([
    [0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005],         # 0 centred, across the short side
    [0.6, 0.0, 0.009, 0.0, 0.0, PI, 0.005],          # 1 the same with yaw + pi
    [0.8, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005],         # 2 20 cm away (clipped to px = 0.7)
    [0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.02],          # 3 gap wider than the brick (15.8 mm)
    [0.6, 0.04, 0.009, 0.0, 0.0, 0.0, 0.005],        # 4 right finger inside the brick
    [0.6, 0.0, 0.009, 0.0, 0.0, PI / 2, 0.02],       # 5 across the long side (31.8 mm)
    [np.nan, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005],      # 6 non-finite action
    [0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.005],           # 7 fingertips 7 mm inside the floor
], np.float32)
EXPECTED_SUCCESS = np.array([1, 1, 0, 0, 0, 1, 0, 0], bool)
EXPECTED_PENETRATION = np.array([0, 0, 0, 0, 1, 0, 0, 1], bool)


@pytest.fixture(scope="module")
def config():
    return grasp.GraspConfig()


@pytest.fixture(scope="module")
def rollout(config):
    return grasp.make_rollout(config)


@pytest.fixture(scope="module")
def hand_cases(rollout):
    reward, success, info = rollout(jnp.asarray(CASES))
    return (np.asarray(reward), np.asarray(success),
            {k: np.asarray(v) for k, v in info.items()})


@pytest.fixture(scope="module")
def reference(config):
    with ReferenceRunner(config) as runner:
        yield runner


def run_chunked(rollout, x):
    """The rollout over a multiple of BATCH actions, BATCH at a time (one compile)."""
    outs = [rollout(jnp.asarray(x[i:i + BATCH])) for i in range(0, len(x), BATCH)]
    reward = np.concatenate([np.asarray(o[0]) for o in outs])
    success = np.concatenate([np.asarray(o[1]) for o in outs])
    info = {k: np.concatenate([np.asarray(o[2][k]) for o in outs]) for k in outs[0][2]}
    return reward, success, info


def test_hand_made_cases(hand_cases):
    reward, success, info = hand_cases
    np.testing.assert_array_equal(success, EXPECTED_SUCCESS)
    np.testing.assert_array_equal(info["start_penetration"], EXPECTED_PENETRATION)
    assert np.all(np.isfinite(reward))
    # the successes lifted the brick with the hand (0.1 m) and hold it with both fingers
    ok = EXPECTED_SUCCESS
    assert np.all(np.abs(info["lift"][ok] - 0.1) < 0.01)
    assert np.all(info["contact_left"][ok] & info["contact_right"][ok])
    # the far, the wide-gap and the penetrating attempts leave the brick where it was
    for i in (2, 3, 4, 7):
        assert abs(info["lift"][i]) < 1e-3
    # the wide gap stops short of the brick: no finger touches it
    assert not info["contact_left"][3] and not info["contact_right"][3]
    # the non-finite action is flagged, fails, and still has a finite reward
    assert info["nonfinite"][6] and not info["nonfinite"][[0, 1, 2, 3, 4, 5, 7]].any()


def test_reward_is_the_closed_form(hand_cases, config):
    """r = log(high or low) + log N(|mu_g - mu_t|; l, v) in float64 from the clipped TCP."""
    reward, success, _ = hand_cases
    x = np.nan_to_num(CASES.astype(np.float64), nan=0.6)  # NaN px -> box centre 0.6
    x = np.clip(x, gm.GRASP7_LOW, gm.GRASP7_HIGH)
    d = np.linalg.norm(x[:, :3] - np.array([0.6, 0.0, 0.0048]), axis=1)
    s = np.where(success, np.log(config.success_high), np.log(config.success_low))
    r_l = -(d - config.reward_l) ** 2 / (2 * config.reward_v) \
        - 0.5 * np.log(2 * np.pi * config.reward_v)
    np.testing.assert_allclose(reward, s + r_l, rtol=1e-5, atol=1e-5)


def test_mjx_agrees_with_plain_mujoco_on_hand_cases(hand_cases, reference):
    reward, success, info = hand_cases
    ref_reward, ref_success, ref_info = reference(CASES)
    np.testing.assert_array_equal(success, ref_success)
    for key in ("start_penetration", "contact_left", "contact_right", "nonfinite"):
        np.testing.assert_array_equal(info[key], ref_info[key], err_msg=key)
    np.testing.assert_allclose(info["lift"], ref_info["lift"], atol=5e-3)
    np.testing.assert_allclose(reward, ref_reward, rtol=1e-5, atol=1e-5)


def test_random_actions_in_the_box_give_finite_rewards(rollout):
    rng = np.random.default_rng(0)
    x = rng.uniform(gm.GRASP7_LOW, gm.GRASP7_HIGH, size=(64, 7)).astype(np.float32)
    reward, success, info = run_chunked(rollout, x)
    assert reward.shape == (64,) and reward.dtype == np.float32
    assert np.all(np.isfinite(reward))
    assert not info["nonfinite"].any()
    for key in ("lift", "brick_pos"):
        assert np.all(np.isfinite(info[key]))


def test_extreme_actions_stay_finite(rollout):
    x = np.array([[np.inf, -np.inf, 1e30, -1e30, np.nan, 1e9, -5.0]] * BATCH, np.float32)
    x[1] = [0.5, -0.1, 0.0, -PI, -PI, -PI, 0.0]  # the box's low corner
    x[2] = [0.7, 0.1, 0.1, PI, PI, PI, 0.08]     # its high corner
    reward, success, info = rollout(jnp.asarray(x))
    assert np.all(np.isfinite(np.asarray(reward)))
    assert not np.asarray(success).any()
    assert np.asarray(info["nonfinite"])[0]


def test_near_brick_agreement_with_plain_mujoco(rollout, reference):
    """64 near-brick actions that start free (the agreement set without the trivial floor hits)."""
    rng = np.random.default_rng(3)
    x = gm.near_brick_actions(rng, 1024)
    free = ~reference.prepare(x)[2]
    x = x[free][:64]
    assert len(x) == 64
    _, success, _ = run_chunked(rollout, x)
    _, ref_success, _ = reference(x)
    assert 0.05 < ref_success.mean() < 0.95  # successes and failures are both common
    assert np.mean(success == ref_success) >= 0.9


def test_same_actions_same_rewards(rollout, hand_cases):
    reward, success, info = rollout(jnp.asarray(CASES))
    np.testing.assert_array_equal(np.asarray(reward), hand_cases[0])
    np.testing.assert_array_equal(np.asarray(info["lift"]), hand_cases[2]["lift"])


def test_compiles_once_per_batch_size(rollout, hand_cases):
    x = np.asarray(CASES).copy()
    x[:, 0] += 0.001
    for _ in range(3):
        jax.block_until_ready(rollout(jnp.asarray(x)))
        x[:, 1] += 0.001
    assert rollout.num_traces == 1
    assert rollout._jit._cache_size() == 1
    assert grasp.make_rollout(grasp.GraspConfig()) is rollout  # shared per config


def test_vmapped_rollout_is_one_flat_batch(rollout):
    """Seeds vmapped over the rollout (a sweep) trace it as one batch of seeds x attempts."""
    x = jnp.asarray(CASES).reshape(2, 4, 7)
    program = jax.make_jaxpr(jax.vmap(rollout))(x)
    assert jit_call_input_shapes(program, "batch") == [((8, 7),)]  # one call, the flat batch
    assert all(len(shape) == 2 for shape in rollout.traced_shapes)  # never batched op by op
    out = jax.eval_shape(jax.vmap(rollout), x)
    assert out[0].shape == (2, 4) and out[2]["brick_pos"].shape == (2, 4, 3)


def test_nested_vmap_rule_batches_the_simulator_and_keeps_the_outcomes(rollout, hand_cases):
    """``vmap="nested"`` leaves the seeds' axis to JAX's batching of every simulator operation
    (one call of the (2, 4, 7) batch, not the flat (8, 7) one) with the merged rule's rewards."""
    x = jnp.asarray(CASES).reshape(2, 4, 7)
    target = grasp.make_grasp_target("grasp7", vmap="nested")
    assert target.info["rollout"] is rollout.nested
    program = jax.make_jaxpr(jax.vmap(target.reward))(x)
    assert jit_call_input_shapes(program, "batch") == [((2, 4, 7),)]
    np.testing.assert_array_equal(np.asarray(jax.jit(jax.vmap(target.reward))(x)).ravel(), hand_cases[0])
    with pytest.raises(ValueError, match="unknown grasp vmap rule 'flat'"):
        grasp.make_grasp_target("grasp7", vmap="flat")
    with pytest.raises(ValueError, match="needs backend='mjx'"):
        grasp.make_grasp_target("grasp3", backend="mujoco", vmap="nested")


def test_bad_shapes_raise(rollout):
    with pytest.raises(ValueError, match="shape"):
        rollout(jnp.zeros((BATCH, 6)))
    with pytest.raises(ValueError, match="shape"):
        grasp.expand_grasp3(jnp.zeros((BATCH, 7)))


@pytest.mark.parametrize("field, value", [
    ("timestep", -0.001), ("integrator", "rk9"), ("cone", "round"), ("solver", "pgs"),
    ("iterations", 0), ("finger_force", 0.0), ("grasp3_gap", 0.2), ("success_lift", 0.5),
    ("mount_bandwidth", 1000.0), ("contact_solimp", (0.9, 1.2, 0.001)), ("impl", "warp"),
])
def test_config_validation(field, value):
    with pytest.raises(ValueError, match=field):
        grasp.GraspConfig(**{field: value})


def test_expand_grasp3_and_boxes(config):
    x3 = jnp.array([[0.6, 0.0, 0.5], [0.55, -0.05, -3.0]], jnp.float32)
    x7 = jax.jit(grasp.expand_grasp3)(x3)
    np.testing.assert_allclose(np.asarray(x7), [
        [0.6, 0.0, config.grasp3_pz, 0.0, 0.0, 0.5, 0.005],
        [0.55, -0.05, config.grasp3_pz, 0.0, 0.0, -3.0, 0.005]], rtol=1e-6)
    np.testing.assert_allclose(grasp.GRASP7_LOW, [0.5, -0.1, 0.0, -PI, -PI, -PI, 0.0], rtol=1e-6)
    np.testing.assert_allclose(grasp.GRASP7_HIGH, [0.7, 0.1, 0.1, PI, PI, PI, 0.08], rtol=1e-6)
    np.testing.assert_array_equal(grasp.GRASP3_LOW, grasp.GRASP7_LOW[[0, 1, 5]])
    np.testing.assert_array_equal(grasp.GRASP3_HIGH, grasp.GRASP7_HIGH[[0, 1, 5]])


def test_grasp3_fixed_pose_straddles_the_brick_without_the_floor(config):
    """At the documented pz the closed pads reach below the brick's top and stay off the floor."""
    models = gm.build_models(config)
    geo = gg.scene_geometry(models.sim)
    x7 = np.asarray(grasp.expand_grasp3(jnp.array([[0.6, 0.0, 0.0]], jnp.float32)), np.float64)
    pose, _ = gm.mount_pose(x7)
    qpos = gm.start_qpos(pose, models.brick_qpos)
    dist = gg.check_distances(qpos, geo)[0]
    assert np.all(dist > 1e-3)            # open: off the brick and 2 mm off the floor
    fingertip = config.grasp3_pz - 0.007
    assert 0.0 < fingertip < 2 * gm.BRICK_HALF_SIZE[2]


def test_geometry_matches_mujoco_collision(config):
    """Closed-form box distances (numpy and jitted jnp) against MuJoCo's mj_geomDistance."""
    models = gm.build_models(config)
    m = models.check
    data = mujoco.MjData(m)
    geo = gg.scene_geometry(m)
    rng = np.random.default_rng(5)
    n = 60
    x = gm.near_brick_actions(rng, n, radius=0.03, tilt=1.0).astype(np.float64)
    qpos = gm.start_qpos(gm.mount_pose(x)[0], models.brick_qpos)
    qpos[:, 6:8] = rng.uniform(0.0, 0.04, (n, 1))
    quat = rng.normal(size=(n, 4))
    qpos[:, 11:15] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    dist_np = gg.check_distances(qpos, geo)
    dist_jnp = np.asarray(jax.jit(lambda q: gg.check_distances(q, geo, xp=jnp))(
        jnp.asarray(qpos, jnp.float32)))
    hands = ("finger_left", "finger_right", "palm")
    obstacles = ("brick_body", "brick_studs", "floor")
    fromto = np.zeros(6)
    checked_pen = 0
    for i in range(n):
        data.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, data)
        for a, hand in enumerate(hands):
            for b, obstacle in enumerate(obstacles):
                ref = mujoco.mj_geomDistance(m, data, m.geom(hand).id, m.geom(obstacle).id,
                                             0.5, fromto)
                if obstacle == "floor" or ref < 0:  # exact: floor, and penetration depth
                    assert abs(dist_np[i, a, b] - ref) < 1e-9
                    checked_pen += ref < 0
                else:  # separated boxes: a lower bound, at least 1/sqrt(3) of the distance
                    assert ref / math.sqrt(3) - 1e-9 <= dist_np[i, a, b] <= ref + 1e-9
    assert checked_pen > 20
    np.testing.assert_allclose(dist_jnp, dist_np, atol=2e-5)


def test_orientation_convention(config):
    """The hand's frame is Rz(yaw) Ry(pitch) Rx(roll) (extrinsic x-y-z) in MuJoCo too."""
    models = gm.build_models(config)
    m = models.sim
    data = mujoco.MjData(m)
    roll, pitch, yaw = 0.3, -0.2, 1.1
    x = np.array([[0.61, 0.02, 0.05, roll, pitch, yaw, 0.01]])
    data.qpos[:] = gm.start_qpos(gm.mount_pose(x)[0], models.brick_qpos)[0]
    mujoco.mj_kinematics(m, data)
    rot = data.xmat[m.body("hand").id].reshape(3, 3)
    c, s = np.cos, np.sin
    rz = np.array([[c(yaw), -s(yaw), 0], [s(yaw), c(yaw), 0], [0, 0, 1]])
    ry = np.array([[c(pitch), 0, s(pitch)], [0, 1, 0], [-s(pitch), 0, c(pitch)]])
    rx = np.array([[1, 0, 0], [0, c(roll), -s(roll)], [0, s(roll), c(roll)]])
    np.testing.assert_allclose(rot, rz @ ry @ rx, atol=1e-12)
    np.testing.assert_allclose(gg.euler_to_matrix(roll, pitch, yaw), rz @ ry @ rx, atol=1e-12)
    np.testing.assert_allclose(data.site("tcp").xpos, x[0, :3], atol=1e-12)
    # at zero orientation the fingers point down and close along world y
    data.qpos[3:6] = 0.0
    mujoco.mj_kinematics(m, data)
    left, right = data.geom("finger_left").xpos, data.geom("finger_right").xpos
    assert left[1] > right[1] and abs(left[0] - right[0]) < 1e-12
    assert left[2] > data.site("tcp").xpos[2]


def test_count_yaw_modes():
    count = jax.jit(grasp.count_yaw_modes)
    yaw = jnp.array([0.01, -0.02, 0.03, PI - 0.01, -PI + 0.02, 1.57, 1.56, 2.5])
    # modes: around 0, around +-pi (one mode across the wrap), around pi/2; 2.5 masked out
    mask = jnp.array([1, 1, 1, 1, 1, 1, 1, 0], bool)
    assert int(count(yaw, mask)) == 3
    assert int(count(yaw, jnp.zeros(8, bool))) == 0
    assert int(count(jnp.linspace(-PI, PI, 360, endpoint=False), jnp.ones(360, bool))) == 1


def test_grasp_targets(rollout, config):
    t7 = grasp.make_grasp_target("grasp7")
    t3 = grasp.make_grasp_target("grasp3")
    assert (t7.dim, t3.dim) == (7, 3)
    assert t7.info["rollout"] is rollout and t3.info["rollout"] is rollout
    np.testing.assert_array_equal(t3.low, grasp.GRASP3_LOW)
    x3 = jnp.asarray(np.stack([np.full(BATCH, 0.6), np.linspace(-0.002, 0.002, BATCH),
                               np.array([0, PI, 0.05, -0.05, PI - 0.05, 2.0, 0.8, 1.6])], 1),
                     jnp.float32)
    r3 = np.asarray(t3.reward(x3))
    r7, s7, _ = rollout(grasp.expand_grasp3(x3, config))
    # The same program on the same actions; on GPU, MJX's scatter-adds are atomics (their
    # order varies), so two runs agree to round-off (reward ~2.07, an ulp 2.4e-7), not bitwise.
    # On CPU a 1e-5 shift of px changes these rewards by one ulp: 1e-5 is ~40 ulps of slack.
    np.testing.assert_allclose(r3, np.asarray(r7), rtol=0, atol=1e-5)
    metrics = t3.evaluate(jax.random.key(0), x3, None, 1.0)
    assert set(metrics) == {"success_rate", "mean_reward", "mean_lift",
                            "start_penetration_rate", "nonfinite_rate", "num_yaw_modes"}
    np.testing.assert_allclose(float(metrics["success_rate"]), np.mean(np.asarray(s7)))
    assert float(metrics["success_rate"]) >= 0.5  # the centred grasp3 poses mostly hold
    assert float(metrics["num_yaw_modes"]) >= 2   # yaw ~ 0 and yaw ~ pi
    with pytest.raises(ValueError, match="grasp9"):
        grasp.make_grasp_target("grasp9")
    with pytest.raises(ValueError, match="bogus"):
        grasp.make_grasp_target("grasp7", bogus=1.0)


def test_damping_is_explicit_by_default():
    """Euler without implicit damping: no second Cholesky per step (docs/grasp.md)."""
    flag = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    assert gm.build_models(grasp.GraspConfig()).sim.opt.disableflags & flag
    implicit = gm.build_models(grasp.GraspConfig(implicit_damping=True)).sim
    assert not implicit.opt.disableflags & flag


def test_start_classes_name_the_start_test_of_the_rollout(hand_cases):
    """start_classes (numpy, no simulation) splits the rollout's start test into floor and brick
    and flags flipped hands: case 4 has a finger in the brick, case 7 the fingertips in the floor."""
    classes = grasp.start_classes(CASES)
    np.testing.assert_array_equal(classes["floor"] | classes["brick"], hand_cases[2]["start_penetration"])
    assert classes["brick"][4] and not classes["floor"][4]
    assert classes["floor"][7] and not classes["brick"][7]
    flipped = CASES.copy()
    flipped[:, 3] = PI  # roll pi: fingers up, the palm above them in the floor
    up = grasp.start_classes(flipped)
    assert up["fingers_up"][[0, 1, 5]].all() and not classes["fingers_up"][~np.isnan(CASES).any(1)].any()
    assert up["floor"][0]
    with pytest.raises(ValueError, match="shape"):
        grasp.start_classes(CASES[:, :6])
