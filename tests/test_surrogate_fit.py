"""benchmarks/surrogate_fit.py: its yardsticks tell a fitted surrogate from an unfitted one."""

from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np

from benchmarks.surrogate_fit import fit_report

# A steep quadratic (σ-scaling active), its peak inside the policy's spread.
_TARGET = SimpleNamespace(dim=3, low=-np.ones(3), high=np.ones(3),
                          reward=lambda x: -50.0 * jnp.sum((x - 0.2) ** 2, axis=-1))


def test_fit_report_tells_a_fitted_surrogate_from_an_unfitted_one():
    fitted = fit_report(_TARGET, 0.0, [0.3, 0.3, 0.3], hidden=(32, 32), lr=1e-2, epochs=40, steps=12, batch=256)
    assert fitted["mse_ratio"] < 0.05 and fitted["cos_median"] > 0.95 and fitted["cos_above_half"] > 0.9
    unfitted = fit_report(_TARGET, 0.0, [0.3, 0.3, 0.3], hidden=(32, 32), lr=1e-7, epochs=1, steps=1, batch=256)
    assert unfitted["mse_ratio"] > 0.5
    q = fitted["r_hat_quantiles"]
    assert len(q) == 5 and q == sorted(q) and q[-1] <= 0.0


def test_batch_inputs_fit_a_policy_too_narrow_for_the_box():
    """A policy spanning 1/100 of the box: the box-normalised MLP explains little of the reward,
    the batch-normalised one most of it (TrainConfig.surrogate_inputs="batch")."""
    kw = dict(hidden=(32, 32), lr=1e-2, epochs=40, steps=12, batch=256)
    narrow = [0.01, 0.01, 0.01]
    target = SimpleNamespace(dim=3, low=-np.ones(3), high=np.ones(3),
                             reward=lambda x: -5e4 * jnp.sum((x - 0.205) ** 2, axis=-1))
    boxed = fit_report(target, 0.2, narrow, inputs="box", **kw)
    batched = fit_report(target, 0.2, narrow, inputs="batch", **kw)
    assert batched["mse_ratio"] < 0.1 and batched["cos_median"] > 0.95
    assert boxed["mse_ratio"] > 0.5
