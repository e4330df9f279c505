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
