"""Headless rendering of a grasp attempt (envs/grasp_render.py)."""

import numpy as np
from matplotlib import image as mpl_image

from envs import grasp
from envs import grasp_model as gm
from envs.grasp_render import attempt_frames


def test_render_attempt_writes_three_distinct_images(tmp_path):
    x7 = np.array([0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005], np.float32)
    paths = grasp.render_attempt(x7, path_prefix=str(tmp_path / "centred"), width=160, height=120)
    assert [p.rsplit("_", 1)[1] for p in paths] == ["placed.png", "closed.png", "lifted.png"]
    images = [mpl_image.imread(p)[..., :3] for p in paths]
    for img in images:
        assert img.shape == (120, 160, 3)
        assert img.std() > 0.02  # not a single colour
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20
    # the hand moved up between the closed and the lifted frame
    assert np.abs(images[2] - images[1]).mean() > 0.01


def test_attempt_frames_follow_the_attempt():
    config = gm.GraspConfig()
    qpos, pen = attempt_frames(np.array([0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005]), config)
    assert not pen
    brick_z = qpos[:, 10]
    assert abs(brick_z[0] - brick_z[1]) < 2e-3        # closed: the brick is still down
    assert brick_z[2] - brick_z[0] > config.success_lift  # lifted with the hand
    assert qpos[2, 2] - qpos[0, 2] > 0.09              # the hand rose ~0.1 m
    qpos, pen = attempt_frames(np.array([0.6, 0.04, 0.009, 0.0, 0.0, 0.0, 0.005]), config)
    assert pen and np.all(qpos == qpos[0])             # penetrating: not simulated


def test_attempt_frames_and_render_with_the_brick_elsewhere(tmp_path):
    config = gm.GraspConfig()
    models = gm.build_models(config)
    c = np.array([[0.58, 0.03, 1.0]])
    home = np.array([[0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005]])
    x7 = gm.actions_at_pose(home, c)[0]  # the centred grasp moved with the brick to c
    qpos, pen = attempt_frames(x7, config, brick_pose=c[0])
    assert not pen
    np.testing.assert_allclose(qpos[0, 8:15], gm.brick_start_qpos(c, models.brick_qpos, dtype=np.float64)[0],
                               atol=1e-9)
    assert qpos[2, 10] - qpos[0, 10] > config.success_lift  # lifted where it lies
    qpos_home, _ = attempt_frames(x7, config)  # the same hand with the brick left at its default pose
    assert qpos_home[2, 10] - qpos_home[0, 10] < config.success_lift
    at_c = grasp.render_attempt(x7, path_prefix=str(tmp_path / "c"), width=160, height=120, brick_pose=c[0])
    at_home = grasp.render_attempt(x7, path_prefix=str(tmp_path / "home"), width=160, height=120)
    placed_c, placed_home = (mpl_image.imread(p[0])[..., :3] for p in (at_c, at_home))
    assert np.abs(placed_c - placed_home).mean() > 0.002  # the brick is drawn where it lies
