"""The grasp reward's shaping options (envs/grasp_model.py grasp_reward) against closed forms.

The orientation term is checked against the fingers' axis computed from scipy's rotation of
the extrinsic x-y-z angles (an independent reference for cos(roll) cos(pitch)); the outcome
terms against the plain-MuJoCo rollout's own flags (no MJX compile: the reward code is the
same function in both rollouts, checked here under jax.jit).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from envs import grasp_model as gm
from envs.grasp_reference import ReferenceRunner

SHAPED = dict(success_low=1e-4, reward_l=0.009, reward_v=2.5e-5, reward_tilt=2.0, reward_penetration=3.0,
              reward_contact=1.0, reward_lift=2.0, reward_depth=0.5)


def _random_outcomes(n=64, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(gm.GRASP7_LOW, gm.GRASP7_HIGH, size=(n, 7))
    flags = {k: rng.uniform(size=n) < 0.5 for k in ("success", "start_penetration", "contact_left",
                                                    "contact_right")}
    flags["start_depth"] = np.where(flags["start_penetration"], rng.uniform(1e-4, 0.06, size=n), 0.0)
    return x, flags, rng.uniform(-0.01, 0.12, size=n)


def _closed_form(x, flags, lift, cfg):
    """float64 reference: the fingers' axis from scipy, the terms written out."""
    axis = Rotation.from_euler("xyz", x[:, 3:6]).apply([0.0, 0.0, -1.0])  # extrinsic x-y-z = Rz Ry Rx
    cos_tilt = -axis[:, 2]
    d = np.linalg.norm(x[:, :3] - np.array([0.6, 0.0, 0.0048]), axis=1)
    r = np.where(flags["success"], np.log(cfg.success_high), np.log(cfg.success_low))
    r = r - (d - cfg.reward_l) ** 2 / (2 * cfg.reward_v) - 0.5 * np.log(2 * np.pi * cfg.reward_v)
    r = r + cfg.reward_tilt * (cos_tilt - 1) - cfg.reward_penetration * flags["start_penetration"]
    r = r - cfg.reward_depth * 100.0 * flags["start_depth"]  # per cm of depth
    r = r + cfg.reward_contact * (flags["contact_left"].astype(float) + flags["contact_right"])
    return r + cfg.reward_lift * np.clip(lift / cfg.success_lift, 0, 1)


def test_shaping_terms_are_the_closed_form_numpy_and_jit():
    x, flags, lift = _random_outcomes()
    cfg = gm.GraspConfig(**SHAPED)
    want = _closed_form(x, flags, lift, cfg)
    got = gm.grasp_reward(x, flags["success"], cfg, start_penetration=flags["start_penetration"],
                          contact_left=flags["contact_left"], contact_right=flags["contact_right"], lift=lift,
                          start_depth=flags["start_depth"])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    fn = jax.jit(lambda x, s, p, cl, cr, li, de: gm.grasp_reward(x, s, cfg, xp=jnp, start_penetration=p,
                                                                 contact_left=cl, contact_right=cr, lift=li,
                                                                 start_depth=de))
    got32 = fn(jnp.asarray(x, jnp.float32), *(jnp.asarray(flags[k]) for k in ("success", "start_penetration",
                                                                              "contact_left", "contact_right")),
               jnp.asarray(lift, jnp.float32), jnp.asarray(flags["start_depth"], jnp.float32))
    assert got32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(got32), want, rtol=1e-5, atol=2e-4)
    # each term moves the reward: switching one off changes it by exactly that term
    base = gm.grasp_reward(x, flags["success"], gm.GraspConfig(**{**SHAPED, "reward_tilt": 0.0}),
                           start_penetration=flags["start_penetration"], contact_left=flags["contact_left"],
                           contact_right=flags["contact_right"], lift=lift, start_depth=flags["start_depth"])
    axis = Rotation.from_euler("xyz", x[:, 3:6]).apply([0.0, 0.0, -1.0])
    np.testing.assert_allclose(got - base, 2.0 * (-axis[:, 2] - 1), atol=1e-12)


def test_default_reward_is_unchanged_and_needs_no_outcome():
    x, flags, _ = _random_outcomes()
    cfg = gm.GraspConfig()
    d = np.linalg.norm(x[:, :3] - gm.BRICK_CENTRE, axis=1)
    want = np.where(flags["success"], 0.0, np.log(0.01)) - d ** 2 / (2 * 0.0025) - 0.5 * np.log(2 * np.pi * 0.0025)
    np.testing.assert_allclose(gm.grasp_reward(x[:, :3], flags["success"], cfg), want, rtol=1e-12)


@pytest.mark.parametrize("field", ["reward_tilt", "reward_penetration", "reward_contact", "reward_lift",
                                   "reward_depth", "floor_margin"])
@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf")])
def test_bad_shaping_weights_raise(field, value):
    with pytest.raises(ValueError, match=field):
        gm.GraspConfig(**{field: value})


def test_floor_margin_needs_the_depth_weight_and_metres():
    with pytest.raises(ValueError, match="floor_margin = 0.003 acts only through reward_depth"):
        gm.GraspConfig(floor_margin=0.003)
    with pytest.raises(ValueError, match="floor_margin is in metres and at most 0.05"):
        gm.GraspConfig(reward_depth=1.0, floor_margin=3.0)
    assert gm.GraspConfig(reward_depth=1.0, floor_margin=0.003).floor_margin == 0.003


def test_penalised_depth_is_the_loop_over_hand_geoms():
    """max(0, the deepest hand geom in a brick geom, the deepest below the plane floor_margin above
    the floor), written as loops; with no margin exactly the clipped -min of all distances."""
    rng = np.random.default_rng(5)
    dist0 = rng.uniform(-0.02, 0.02, size=(40, 3, 3))
    dist0[:10] = np.abs(dist0[:10])  # some starts free of everything
    for margin in (0.0, 0.003):
        want = np.array([max(0.0, max(-dist0[i, g, o] for g in range(3) for o in range(2)),
                             max(margin - dist0[i, g, 2] for g in range(3))) for i in range(len(dist0))])
        np.testing.assert_array_equal(gm.penalised_depth(dist0, margin), want)
        got32 = jax.jit(lambda d: gm.penalised_depth(d, margin, xp=jnp))(jnp.asarray(dist0, jnp.float32))
        np.testing.assert_allclose(np.asarray(got32), want, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(gm.penalised_depth(dist0), np.maximum(-dist0.min(axis=(1, 2)), 0.0))
    assert np.all(gm.penalised_depth(dist0[:10]) == 0) and np.all(gm.penalised_depth(dist0[:10], 0.003) >= 0)


@pytest.mark.parametrize("field", ["reward_penetration", "reward_contact", "reward_lift", "reward_depth"])
def test_outcome_terms_need_the_outcome(field):
    x, flags, _ = _random_outcomes(4)
    with pytest.raises(ValueError, match=field):
        gm.grasp_reward(x, flags["success"], gm.GraspConfig(**{field: 1.0}))
    with pytest.raises(ValueError, match="reward_tilt"):
        gm.grasp_reward(x[:, :3], flags["success"], gm.GraspConfig(reward_tilt=1.0))


def test_plain_mujoco_rollout_rewards_its_own_outcomes():
    """Successes, a wide gap (no contact), a penetrating start and a tilted hand, in plain MuJoCo."""
    x = np.array([[0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005],      # success
                  [0.6, 0.0, 0.009, 0.0, 0.0, np.pi / 2, 0.02],  # success across the long side
                  [0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.02],       # gap wider than the brick
                  [0.6, 0.04, 0.009, 0.0, 0.0, 0.0, 0.005],     # right finger inside the brick
                  [0.6, 0.0, 0.03, 0.3, -0.2, 0.4, 0.005]], np.float32)  # tilted, above
    cfg = gm.GraspConfig(**SHAPED)
    with ReferenceRunner(cfg) as runner:
        reward, success, info = runner(x)
        depth = runner.prepare(x, return_depth=True)[-1]
    np.testing.assert_array_equal(success, [True, True, False, False, False])
    assert depth[3] > 1e-3 and np.all(depth[[0, 1, 2, 4]] == 0)  # the right finger ~1 cm into the brick
    np.testing.assert_array_equal(info["start_penetration"], [False, False, False, True, False])
    flags = dict(success=success, start_depth=depth,
                 **{k: info[k] for k in ("start_penetration", "contact_left", "contact_right")})
    np.testing.assert_allclose(reward, _closed_form(x.astype(np.float64), flags, info["lift"], cfg), atol=1e-9)
    # a success earns every term in full: both contacts, the full lift, upright
    plain = gm.GraspConfig(**{k: v for k, v in SHAPED.items() if k in ("success_low", "reward_l", "reward_v")})
    with ReferenceRunner(plain) as runner:
        reward0, _, _ = runner(x)
    np.testing.assert_allclose((reward - reward0)[:2], 2 * 1.0 + 2.0, atol=1e-9)


def test_start_depth_is_the_closed_form_depth_of_the_mjx_start_test():
    """The plain-MuJoCo depth (its collision on the check model) equals the closed-form box depth that
    the MJX rollout computes (``grasp_geometry.check_distances``, here in numpy float64) on random
    near-brick and floor-penetrating starts, and is 0 exactly where the start is free."""
    from envs import grasp_geometry as gg

    rng = np.random.default_rng(3)
    x = gm.near_brick_actions(rng, 64)
    x[:32, 2] += rng.uniform(0.0, 0.04, size=32)  # half of the hands raised, many free
    x[32:, 2] -= rng.uniform(0.0, 0.03, size=32)  # half lowered, many into the floor
    x = np.clip(x, gm.GRASP7_LOW, gm.GRASP7_HIGH).astype(np.float32)
    with ReferenceRunner(gm.GraspConfig()) as runner:
        *_, pen, _, _, depth = runner.prepare(x, return_depth=True)
        models = runner.models
    xs, _ = gm.sanitize_actions(x.astype(np.float64), gm.GRASP7_LOW.astype(np.float64),
                                gm.GRASP7_HIGH.astype(np.float64))
    pose, _ = gm.mount_pose(xs)
    q0 = gm.start_qpos(pose, models.brick_qpos)
    closed = np.maximum(-gg.check_distances(q0, gg.scene_geometry(models.sim), xp=np).min(axis=(1, 2)), 0.0)
    assert 10 < pen.sum() < 60
    np.testing.assert_allclose(depth, closed, atol=1e-9)
    assert np.all((depth > gm.GraspConfig().penetration_tol) == pen)
    # floor_margin: the same start test and parked hands, the depth below the raised plane where deeper.
    # Free starts lowered to 1 mm above the floor join the set: each must pay exactly 2 mm.
    geo = gg.scene_geometry(models.sim)
    dist = gg.check_distances(q0, geo, xp=np)
    free = np.flatnonzero((dist.min(axis=(1, 2)) > 0.002))[:12]
    lowered = x[free].copy()
    lowered[:, 2] -= (dist[free, :, 2].min(axis=1) - 0.001).astype(np.float32)
    x = np.concatenate([x, lowered])
    xs, _ = gm.sanitize_actions(x.astype(np.float64), gm.GRASP7_LOW.astype(np.float64),
                                gm.GRASP7_HIGH.astype(np.float64))
    q0 = gm.start_qpos(gm.mount_pose(xs)[0], models.brick_qpos)
    with ReferenceRunner(gm.GraspConfig()) as runner:
        *_, pen, _, _, depth = runner.prepare(x, return_depth=True)
    cfg = gm.GraspConfig(reward_depth=1.0, floor_margin=0.003)
    with ReferenceRunner(cfg) as runner:
        *_, pen_m, _, _, depth_m = runner.prepare(x, return_depth=True)
        reward_m, _, _ = runner(x)
    with ReferenceRunner(gm.GraspConfig(reward_depth=1.0)) as runner:
        reward_0, _, _ = runner(x)
    np.testing.assert_array_equal(pen_m, pen)
    want = gm.penalised_depth(gg.check_distances(q0, geo, xp=np), 0.003)
    np.testing.assert_allclose(depth_m, want, atol=1e-9)
    assert np.all(depth_m >= depth)
    near = gg.check_distances(q0[64:], geo, xp=np)
    ok = near.min(axis=(1, 2)) > 0  # the lowered hands that stay free of the brick too
    assert ok.sum() >= 6 and not pen[64:][ok].any()
    np.testing.assert_allclose(depth_m[64:][ok], 0.002, atol=2e-6)  # float32 actions
    np.testing.assert_allclose(reward_0 - reward_m, 100.0 * (depth_m - depth), atol=1e-5)
