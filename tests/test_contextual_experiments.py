"""experiments/train.py and sample.py on a contextual target (gmm_rot): a tiny run in process.

The run reads the context Fourier-encoded in both networks (``context_encoding``,
``surrogate_context_encoding``), so reloading it checks that sample.py rebuilds both as trained
(the shipped grasp3_pose policy, tests/test_shipped_policies.py, covers the plain features)."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import envs
from experiments import configs, sample as sample_mod
from experiments import train as train_mod


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("gmm_rot") / "run"
    cfg = configs.RunConfig(target="gmm_rot", target_kwargs=dict(num_eval_contexts=3, reference_samples=64),
                            flow="affine", num_layers=2, hidden=8, surrogate_hidden=(8,), batch=32, inner_iters=2,
                            buffer_size=16, decay_epochs=2.0, eval_samples=64, plot_samples=64, pretrain_steps=2,
                            actions_per_context=2, epochs=4, chunk=2, checkpoint_every=2,
                            context_encoding=2, surrogate_context_encoding=2)
    train_mod.train(cfg, str(workdir), progress=False, log=lambda s: None)
    return workdir


def test_train_writes_per_context_yardsticks(run_dir):
    final = json.loads((run_dir / "metrics.json").read_text())
    assert len(final["coverage_per_context"]) == 3 and len(final["precision_per_context"]) == 3
    np.testing.assert_allclose(final["precision"], np.mean(final["precision_per_context"]), rtol=1e-6)
    assert final["num_evaluations"] == 4 * 32
    assert all((run_dir / f"policy_c{j}.png").exists() for j in range(3))


def test_sample_at_a_context(run_dir, tmp_path):
    out = tmp_path / "samples.npz"
    sample_mod.sample(str(run_dir), num_samples=64, out=str(out), reevaluate=True, context="1.25", log=lambda s: None)
    data = dict(np.load(out))
    np.testing.assert_allclose(data["context"], [1.25])
    target = envs.make_target("gmm_rot")
    ref = np.asarray(target.reward(jnp.asarray(data["x"]), jnp.full((64, 1), 1.25)))
    np.testing.assert_allclose(data["reward"], ref, rtol=1e-5, atol=1e-5)
    assert (tmp_path / "samples.png").exists()
    with pytest.raises(configs.ConfigError, match="contextual: give --context with its 1 number"):
        sample_mod.sample(str(run_dir), num_samples=8, out=str(tmp_path / "x.npz"), log=lambda s: None)
    with pytest.raises(configs.ConfigError, match="--context must be 1 finite number"):
        sample_mod.sample(str(run_dir), num_samples=8, out=str(tmp_path / "x.npz"), context="1,2", log=lambda s: None)
    with pytest.raises(configs.ConfigError, match="applies to contextual targets"):
        sample_mod.parse_context("1.0", envs.make_target("gmm"))
