"""Tests of flowps_jax.pretrain: the fit to U([-10, 10]^2) and the KL estimate.

The flows here are smaller than the defaults to fit the CPU budget: 2 coupling
layers (one per dimension), width 16, 300 Adam steps of 512 samples. After 300 steps at
learning rate 1e-2 the KL of one run still depends on its random stream (rq_spline, six
pre-training keys: 0.05-0.26 nats), so the bound is asserted on the median of three runs
(one vmapped program), and every run must beat N(0, I) by far. The linear
spline uses 32 bins and the "reverse_kl" objective (see flowps_jax/pretrain.py: its
maximum-likelihood gradients are biased, and with 8 equal bins on [-10, 10] the
N(0, 1) base falls into ~3 bins).
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from flowps_jax.flows import make_flow
from flowps_jax.pretrain import kl_from_uniform, pretrain_uniform

LOW, HIGH = -10.0 * np.ones(2), 10.0 * np.ones(2)

CASES = {
    # kind: (num_bins, objective, KL bound asserted)
    "quadratic_spline": (8, "forward_kl", 0.1),
    "rq_spline": (8, "forward_kl", 0.1),
    "linear_spline": (32, "reverse_kl", 0.1),
    # The affine flow cannot be uniform (a smooth map of a Gaussian with bounded
    # scales); it must still improve on N(0, I), KL ~ 29.6 nats, by far.
    "affine": (8, "forward_kl", 1.0),
}


@pytest.mark.parametrize("kind", list(CASES))
def test_pretraining_reaches_uniform(kind):
  num_bins, objective, bound = CASES[kind]
  flow = make_flow(kind, 2, num_layers=2, hidden=16, num_bins=num_bins)
  params0 = flow.init(jax.random.key(0))

  def fit_and_score(key):
    params, losses = pretrain_uniform(flow, params0, key, LOW, HIGH, steps=300, batch_size=512,
                                      learning_rate=1e-2, objective=objective)
    return losses, kl_from_uniform(flow, params, jax.random.key(2), LOW, HIGH, 65536)

  losses, kls = jax.jit(jax.vmap(fit_and_score))(jax.random.split(jax.random.key(1), 3))
  assert losses.shape == (3, 300)
  assert np.all(np.isfinite(np.asarray(losses)))
  kl0 = float(kl_from_uniform(flow, params0, jax.random.key(2), LOW, HIGH, 65536))
  kls = np.asarray(kls)
  print(f"{kind}: KL(U || p) {kl0:.3f} -> {np.round(kls, 4)} nats")
  assert kl0 > 20.0  # N(0, I) against U([-10, 10]^2)
  assert -0.01 < np.median(kls) < bound, f"{kind}: KL(U || p) = {kls} nats, median above {bound}"
  assert np.all(kls < 0.1 * kl0), f"{kind}: KL(U || p) = {kls} nats"


def test_kl_from_uniform_matches_closed_form():
  """At init the flow is N(0, I):  KL(U([-2, 3] x [-1, 1]) || N(0, I)) =
  -log vol + D/2 log(2 pi) + 1/2 sum_i E_U[x_i^2], E_U[x^2] = (h^3 - l^3) / 3(h - l)."""
  low, high = np.array([-2.0, -1.0]), np.array([3.0, 1.0])
  flow = make_flow("quadratic_spline", 2, num_layers=2, hidden=8, depth=1)
  params = flow.init(jax.random.key(0))
  second = (high**3 - low**3) / (3 * (high - low))
  exact = (-np.sum(np.log(high - low)) + math.log(2 * math.pi)
           + 0.5 * np.sum(second))
  est = float(kl_from_uniform(flow, params, jax.random.key(3), low, high,
                              100_000))
  assert abs(est - exact) < 0.02  # Monte Carlo standard error ~ 0.004


@pytest.mark.parametrize("kwargs, match", [
    (dict(objective="elbo"), "objective='elbo'"),
    (dict(steps=0), "steps=0"),
    (dict(batch_size=0), "batch_size=0"),
])
def test_pretrain_validates(kwargs, match):
  flow = make_flow("rq_spline", 2, num_layers=2, hidden=8, depth=1)
  with pytest.raises(ValueError, match=match):
    pretrain_uniform(flow, None, jax.random.key(0), LOW, HIGH, **kwargs)


def test_reverse_kl_rejects_affine():
  flow = make_flow("affine", 2, num_layers=2, hidden=8, depth=1)
  with pytest.raises(ValueError, match="kind='affine'"):
    pretrain_uniform(flow, None, jax.random.key(0), LOW, HIGH,
                     objective="reverse_kl")


def test_reverse_kl_needs_the_flow_cube_to_be_the_box():
  flow = make_flow("rq_spline", 2, num_layers=2, hidden=8, depth=1, bound=5.0)
  with pytest.raises(ValueError, match="reverse_kl"):
    pretrain_uniform(flow, None, jax.random.key(0), LOW, HIGH,
                     objective="reverse_kl")
