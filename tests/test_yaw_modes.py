"""The yaw-mode bins behind count_yaw_modes (envs.grasp.yaw_mode_bins) and their figure."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from envs.grasp import count_yaw_modes, yaw_mode_bins
from flowps_jax import plotting


@pytest.mark.parametrize("seed", range(6))
def test_bins_give_the_modes_count_yaw_modes_counts(seed):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 2 * math.pi, size=rng.integers(1, 5))
    yaw = np.concatenate([c + 0.1 * rng.standard_normal(200) for c in centres]) - 3 * math.pi
    mask = rng.random(yaw.shape) < 0.7
    counts, mode = yaw_mode_bins(yaw, mask)
    assert counts.sum() == mask.sum()
    assert mode.max() + 1 == int(count_yaw_modes(jnp.asarray(yaw), jnp.asarray(mask)))
    assert ((mode >= 0) == (counts >= max(0.02 * mask.sum(), 1))).all()


def test_a_mode_across_zero_is_one_mode_and_the_edge_cases():
    yaw = np.array([0.01, 2 * math.pi - 0.01, math.pi, math.pi + 0.05])
    _, mode = yaw_mode_bins(yaw, np.ones(4, bool))
    assert mode.max() + 1 == 2 and mode[0] == mode[-1]  # the run through 0 wraps into one mode
    _, none = yaw_mode_bins(yaw, np.zeros(4, bool))
    assert (none == -1).all()
    _, every = yaw_mode_bins(np.linspace(0, 2 * math.pi, 360, endpoint=False), np.ones(360, bool))
    assert (every == 0).all()


def test_figure_is_written(tmp_path):
    yaw = np.concatenate([np.full(30, 0.5), np.full(20, 3.5)])
    counts, mode = yaw_mode_bins(yaw, np.ones(50, bool))
    path = plotting.plot_yaw_modes(counts, mode, tmp_path / "yaw.png", all_counts=counts * 2)
    assert path.endswith("yaw.png") and (tmp_path / "yaw.png").stat().st_size > 5000
