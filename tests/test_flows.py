"""Tests of flowps_jax.flows: every kind, every check under jax.jit.

References: jax.jacfwd (log-dets), inverse maps (round trips), float64 numpy (the
spline CDFs), trapezoid integration of the spline pdf, the analytic Gaussian tail
mass (density integration), Monte Carlo sample shares, and central finite
differences (reparameterised gradients).

Compiling is what costs time on CPU, so each kind's checks share a few jitted
programs (cached with lru_cache) and the flows are small (2 layers, width 8).
"""

from __future__ import annotations

import functools
import math

import distrax
import hypothesis
import hypothesis.extra.numpy as hnp
import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flowps_jax.flows import (FLOW_KINDS, LinearSpline, QuadraticSpline,
                              check_masks, coupling_masks, make_flow, rq_spline)
from flowps_jax.flows import quadratic_spline as qs
from flowps_jax.flows.rq_spline import legacy_edge_slope_columns
from flowps_jax.flows.linear_spline import MIN_DENSITY as LIN_MIN_DENSITY
from flowps_jax.flows.linear_spline import _bin_masses

SPLINE_KINDS = ("linear_spline", "quadratic_spline", "rq_spline")
SMALL = dict(num_layers=2, hidden=8, depth=1, num_bins=5)
BOUND = 4.0
HYPO = hypothesis.settings(max_examples=10, deadline=None, derandomize=True)


def _perturb(params, seed, scale=0.5, lu_scale=0.2):
  """params + Gaussian noise drawn on the host (numpy: no PRNG to compile); the
  LU layers get less, to keep their float32 condition number moderate."""
  rng = np.random.default_rng(seed)
  def add(path, leaf):
    s = lu_scale if "linear" in jax.tree_util.keystr(path) else scale
    return np.asarray(leaf) + s * rng.normal(size=leaf.shape).astype(np.float32)
  return jax.tree_util.tree_map_with_path(add, params)


def _zeros(flow):
  return jax.tree.map(lambda s: np.zeros(s.shape, s.dtype),
                      jax.eval_shape(flow.init, jax.random.key(0)))


@functools.lru_cache(maxsize=None)
def _flow_and_params(kind, dim, bound=BOUND):
  """A small flow with random, non-identity parameters."""
  flow = make_flow(kind, dim, bound=bound, **SMALL)
  return flow, _perturb(_zeros(flow), seed=dim)


@functools.lru_cache(maxsize=None)
def _point_checks(kind, dim):
  """jit of x (N, D) -> forward, log-det, inverse round trip, and the log-dets of
  the Jacobians (jax.jacfwd) of the forward and the inverse map."""
  flow = _flow_and_params(kind, dim)[0]

  def with_jacobian(fn):
    # One forward-mode pass gives the value, the log-det and the Jacobian.
    def value(x):
      out, ld = fn(x)
      return out, (out, ld)
    return jax.vmap(jax.jacfwd(value, has_aux=True))

  @jax.jit
  def run(params, x):
    bij = flow.bijector(params)
    jac, (y, ld) = with_jacobian(bij.forward_and_log_det)(x)
    ijac, (x_back, ild) = with_jacobian(bij.inverse_and_log_det)(y)
    return dict(y=y, ld=ld, x_back=x_back, ild=ild,
                jac_ld=jnp.linalg.slogdet(jac)[1],
                ijac_ld=jnp.linalg.slogdet(ijac)[1])
  return run


def _assert_points(out, x, tol):
  scale = 1.0 + np.abs(np.asarray(out["y"])).max()  # float32 error grows with |y|
  np.testing.assert_allclose(out["x_back"], x, atol=tol * scale, rtol=tol)
  np.testing.assert_allclose(out["ild"], -out["ld"], atol=tol * scale)
  np.testing.assert_allclose(out["ld"], out["jac_ld"], atol=tol * scale,
                             rtol=tol)
  np.testing.assert_allclose(out["ild"], out["ijac_ld"], atol=tol * scale,
                             rtol=tol)


# --------------------------------------------------------------------------- flow


@pytest.mark.parametrize("kind", FLOW_KINDS)
def test_round_trip_and_log_det_matches_jacobian(kind):
  """D = 7 (odd, alternating masks); D = 3 and 2 are covered below."""
  dim = 7
  flow, params = _flow_and_params(kind, dim)
  # Points well inside, near and beyond the spline bound b = 4.
  x = 3.0 * np.random.default_rng(1).normal(size=(16, dim)).astype(np.float32)
  out = _point_checks(kind, dim)(params, x)
  assert out["y"].shape == (16, dim) and out["ld"].shape == (16,)
  _assert_points(out, x, 1e-4)
  # Every coordinate is transformed (the masks leave no dimension untouched).
  assert np.all(np.max(np.abs(np.asarray(out["y"]) - x), axis=0) > 1e-2)
  assert float(jnp.max(jnp.abs(out["ld"]))) > 1e-2


@pytest.mark.parametrize("kind", FLOW_KINDS)
@HYPO
@hypothesis.given(x=hnp.arrays(np.float32, (16, 7), elements=st.floats(
    -12.0, 12.0, width=32)))
def test_property_round_trip_and_log_det(kind, x):
  if kind == "linear_spline":
    # The piecewise-linear map has a kink at each knot, and its knots sit at fixed
    # positions -b + 2bj/K (equal bin widths, for any parameters). An input on a knot
    # (0.8 here: b = 4, K = 5) has two one-sided slopes, and float rounding decides which
    # one the forward and the inverse pass take, so log-det(inverse) = -log-det(forward)
    # holds only off the knots. (hypothesis found x = 0.8 in every coordinate.)
    knots = -BOUND + 2 * BOUND * np.arange(SMALL["num_bins"] + 1) / SMALL["num_bins"]
    hypothesis.assume(np.min(np.abs(x.astype(np.float64)[..., None] - knots)) > 1e-4)
  params = _flow_and_params(kind, 7)[1]
  _assert_points(_point_checks(kind, 7)(params, x), x, 2e-4)


def _special_points(dim, b, num_bins):
  """Bin edges of the identity initialisation (uniform bins), +-b exactly and
  one float32 ulp either side, far outside; every value in every coordinate."""
  edges = -b + 2 * b * np.arange(num_bins + 1) / num_bins
  bnd = np.float32(b)
  specials = np.array([bnd, np.nextafter(bnd, 0), np.nextafter(bnd, 10),
                       1e4, 1e15], np.float32)
  pts = np.concatenate([edges, specials, -specials]).astype(np.float32)
  return np.stack([np.roll(pts, i) for i in range(dim)], -1)


def _direction(flow):
  return _perturb(_zeros(flow), seed=9, scale=1.0, lu_scale=1.0)


def _loss_of(x, log_p):
  return jnp.mean(log_p, -1) + 0.01 * jnp.mean(jnp.sum(x**2, -1), -1)


@functools.lru_cache(maxsize=None)
def _distribution_checks(kind):
  """One jit per kind: sampling, log-densities, vmap over two parameter sets, the
  reparameterised gradient with a finite-difference reference, gradients at the
  special points, and the init density."""
  dim = 3
  flow, p_a = _flow_and_params(kind, dim)
  special = jnp.asarray(_special_points(dim, BOUND, SMALL["num_bins"]))

  n, key = 256, jax.random.key(8)

  def loss(params):
    return _loss_of(*flow.sample_and_log_prob(params, key, n))

  @jax.jit
  def run(p_a, p_b, direction, x):
    # Four parameter sets: p_a, p_b and p_a +- eps * direction, sampled under
    # vmap and one by one (lax.map).
    eps = 1e-2
    sets = jax.tree.map(
        lambda a, b, d: jnp.stack([a, b, a + eps * d, a - eps * d]),
        p_a, p_b, direction)
    out = {}
    out["vmap_x"], out["vmap_lp"] = jax.vmap(
        flow.sample_and_log_prob, (0, None, None))(sets, key, n)
    out["single_x"], out["single_lp"] = jax.lax.map(
        lambda p: flow.sample_and_log_prob(p, key, n), sets)
    out["x"], out["log_p"] = out["single_x"][0], out["single_lp"][0]
    # log_prob at fixed points x, and at the first parameter set's samples.
    pts = jnp.concatenate([x, out["single_x"][0, :20]])
    two = jax.tree.map(lambda a: a[:2], sets)
    out["vmap_lpx"] = jax.vmap(flow.log_prob, (0, None))(two, pts)
    out["single_lpx"] = jax.lax.map(lambda p: flow.log_prob(p, pts), two)
    out["log_prob"] = out["single_lpx"][0, 20:]
    # Reparameterised gradient along ``direction`` (test_reparameterised_gradient
    # compares it with a float64 central difference).
    grad = jax.grad(loss)(p_a)
    out["ad"] = sum(jnp.vdot(g, d) for g, d in zip(jax.tree.leaves(grad),
                                                   jax.tree.leaves(direction)))
    out["sample_grad"] = grad
    # log p and its gradients wrt params and points at x and the special points
    # for the identity init (log N(x; 0, I) there; the bin edges are known).
    p0 = flow.init(jax.random.key(0))
    pts = jnp.concatenate([x, special])
    out["points_lp"], vjp = jax.vjp(flow.log_prob, p0, pts)
    out["points_grads"] = vjp(jnp.ones_like(out["points_lp"]))
    out["init_lp"] = out["points_lp"][:20]
    out["std_normal_lp"] = (-0.5 * jnp.sum(x**2, -1)
                            - 0.5 * dim * jnp.log(2 * jnp.pi))
    return out

  p_b = _perturb(p_a, seed=11, scale=0.2, lu_scale=0.1)
  direction = _direction(flow)
  x = 2.0 * np.random.default_rng(6).normal(size=(20, dim)).astype(np.float32)
  return run(p_a, p_b, direction, x)


@pytest.mark.parametrize("kind", FLOW_KINDS)
def test_sample_and_log_prob_agree(kind):
  """log_p of sample_and_log_prob (forward pass) equals log_prob (inverse pass)."""
  out = _distribution_checks(kind)
  assert out["x"].shape == (256, 3) and out["log_p"].shape == (256,)
  np.testing.assert_allclose(out["log_prob"], out["log_p"][:20], atol=2e-4)


@pytest.mark.parametrize("kind", FLOW_KINDS)
def test_vmap_over_two_parameter_sets(kind):
  out = _distribution_checks(kind)
  np.testing.assert_allclose(out["vmap_x"], out["single_x"], atol=1e-5,
                             rtol=1e-5)
  np.testing.assert_allclose(out["vmap_lp"], out["single_lp"], atol=1e-4,
                             rtol=1e-5)
  np.testing.assert_allclose(out["vmap_lpx"], out["single_lpx"], atol=1e-4,
                             rtol=1e-5)
  # The parameter sets really differ.
  assert float(jnp.max(jnp.abs(out["vmap_lpx"][0] - out["vmap_lpx"][1]))) > 1e-3


@pytest.mark.parametrize("kind", FLOW_KINDS)
def test_reparameterised_gradient(kind):
  """d/dtheta of mean log p(x(theta)) + 0.01 E|x|^2 through the samples (float32)
  equals a float64 central finite difference along a random direction.

  The loss is only piecewise smooth in theta (its gradient jumps where a sample
  crosses a knot, or the bound), so the difference is taken in float64 with a small
  step: with float32 and eps = 1e-2 the kinks alone move it by up to 10%."""
  out = _distribution_checks(kind)
  ad = float(out["ad"])
  for leaf in jax.tree.leaves(out["sample_grad"]):
    assert bool(jnp.all(jnp.isfinite(leaf)))
  assert abs(ad) > 1e-3
  flow, p_a = _flow_and_params(kind, 3)
  direction, eps = _direction(flow), 1e-4
  with jax.enable_x64(True):
    shift = lambda s: jax.tree.map(
        lambda a, d: np.float64(a) + s * eps * np.float64(d), p_a, direction)
    # sample_and_log_prob's draw, in float64 from the base noise on
    u = np.float64(jax.random.normal(jax.random.key(8), (256, 3), jnp.float32))

    @jax.jit
    def loss(p):
      x, logdet = flow.bijector(p).forward_and_log_det(u)
      log_p = -0.5 * jnp.sum(u**2, -1) - 1.5 * np.log(2 * np.pi) - logdet
      return _loss_of(x, log_p)

    fd = float((loss(shift(1.0)) - loss(shift(-1.0))) / (2 * eps))
  # The linear spline's log-det is piecewise constant in x: the difference moves
  # samples across bin edges, so it is only close.
  tol = 0.2 if kind == "linear_spline" else 1e-3
  assert abs(fd - ad) < tol * abs(ad) + 1e-4


@pytest.mark.parametrize("kind", FLOW_KINDS)
def test_finite_gradients_at_edges_bounds_and_far_outside(kind):
  """Gradients of log p wrt params and x at bin edges (of the identity init), at
  +-b (exactly, one ulp inside and outside) and far outside (1e4, 1e15)."""
  out = _distribution_checks(kind)
  for leaf in jax.tree.leaves(out["points_grads"]):
    assert bool(jnp.all(jnp.isfinite(leaf))), kind
  # log p itself is finite up to |x| = 1e15 (the Gaussian tail, ~ -x^2 / 2).
  lp = np.asarray(out["points_lp"])
  assert np.all(np.isfinite(lp))


@pytest.mark.parametrize("kind", FLOW_KINDS)
def test_init_is_standard_normal(kind):
  out = _distribution_checks(kind)
  np.testing.assert_allclose(out["init_lp"], out["std_normal_lp"], atol=1e-4)


@pytest.mark.parametrize("kind", FLOW_KINDS)
def test_density_integrates_to_one(kind):
  """Midpoint rule on a 500 x 500 grid over [-L, L]^2, L = 6.5, of the density
  of ``flow.distribution(params)`` (distrax Transformed), sampled by the flow.

  Spline flows with bounds b = (3, 5): every layer is the identity on coordinates
  with |x_i| >= b_i and maps [-b_i, b_i] onto itself, so P(|x_i| > L) = P(|u_i| > L)
  for L >= b_i and the exact mass of the square is erf(L / sqrt 2)^2 (1 - 1e-10).
  For all kinds the integral must also match the share of 2^17 flow samples inside
  the square (the affine flow's exact mass is not known in closed form).
  """
  bound = 4.0 if kind == "affine" else (3.0, 5.0)
  flow, params = _flow_and_params(kind, 2, bound)
  half, n = 6.5, 500
  h = 2 * half / n
  c = -half + h * (np.arange(n) + 0.5)
  grid = np.stack(np.meshgrid(c, c, indexing="ij"), -1).reshape(-1, 2)

  @jax.jit
  def integral_and_share(params, key):
    dist = flow.distribution(params)
    log_p = dist.log_prob(jnp.asarray(grid, jnp.float32))
    total = jnp.sum(jnp.exp(log_p)) * h * h
    x, _ = flow.sample_and_log_prob(params, key, 2**17)
    share = jnp.mean(jnp.all(jnp.abs(x) < half, axis=-1))
    return total, share, jnp.std(log_p + 0.5 * jnp.sum(grid**2, -1))

  total, share, non_gaussian = integral_and_share(params, jax.random.key(4))
  assert float(non_gaussian) > 0.1  # the density is far from N(0, I)
  assert abs(float(total) - float(share)) < 0.01
  assert float(share) > 0.99  # the square holds essentially all the mass
  if kind != "affine":
    exact = math.erf(half / math.sqrt(2.0)) ** 2
    assert abs(float(total) - exact) < 0.01 * exact


def test_box_maps_bound_cube_onto_box():
  low, high = np.array([0.5, -0.1, 0.0]), np.array([0.7, 0.1, 0.1])
  plain, params = _flow_and_params("quadratic_spline", 3)
  boxed = make_flow("quadratic_spline", 3, bound=BOUND, box=(low, high), **SMALL)
  identity_box = make_flow("quadratic_spline", 3, bound=BOUND,
                           box=(-BOUND * np.ones(3), BOUND * np.ones(3)),
                           **SMALL)
  scale = (high - low) / (2 * BOUND)

  @jax.jit
  def run(params, z):
    x = jnp.asarray((low + high) / 2, jnp.float32) + jnp.asarray(
        scale, jnp.float32) * z
    samples, _ = boxed.sample_and_log_prob(params, jax.random.key(3), 4096)
    return (boxed.log_prob(params, x), plain.log_prob(params, z),
            identity_box.log_prob(params, z), samples)

  z = 2.0 * np.random.default_rng(2).normal(size=(16, 3)).astype(np.float32)
  lp_box, lp_plain, lp_identity, samples = run(params, z)
  np.testing.assert_allclose(lp_box, lp_plain - np.sum(np.log(scale)),
                             atol=1e-3, rtol=1e-5)
  np.testing.assert_allclose(lp_identity, lp_plain, atol=1e-5)
  inside = np.mean(np.all((samples >= low) & (samples <= high), -1))
  assert inside > 0.99  # base mass within +-4 per dim, mapped into the box


def test_jaxpr_size_flat_in_depth():
  """The layers are scanned: the traced program does not grow with num_layers."""
  def size(kind, num_layers):
    flow = make_flow(kind, 3, num_layers=num_layers, hidden=8, depth=1)
    params = jax.eval_shape(flow.init, jax.random.key(0))
    jaxpr = jax.make_jaxpr(
        lambda p: flow.sample_and_log_prob(p, jax.random.key(0), 4))(params)
    return len(jaxpr.jaxpr.eqns)
  for kind in ("affine", "quadratic_spline"):
    assert size(kind, 2) == size(kind, 12)


# ------------------------------------------------------- scalar spline bijectors

def _spline(kind, params, bound):
  if kind == "linear_spline":
    return LinearSpline(params, bound)
  if kind == "quadratic_spline":
    return QuadraticSpline(params, bound)
  return rq_spline(params, bound)


_SPLINE_PARAMS = {"linear_spline": 6, "quadratic_spline": 13, "rq_spline": 17}


N_SCALAR = 24  # points per scalar-spline call (fixed: one compile per kind)


@functools.lru_cache(maxsize=None)
def _scalar_checks(kind):
  """jit of (params (P,), x (N,), bound) -> forward, inverse, dy/dx by autodiff,
  gradients of y + log-det (forward) and x + log-det (inverse) wrt params and
  the point, the knots in x and y, and which points lie on a knot."""

  def knots(params, bound):
    if kind == "quadratic_spline":
      _, _, kx, ky = qs.spline_knots(params)
    elif kind == "linear_spline":
      kx = jnp.arange(params.shape[-1] + 1) / params.shape[-1]
      ky = jnp.concatenate([jnp.zeros(1), jnp.cumsum(_bin_masses(params))])
    else:
      # the knots depend on the widths and heights only: any two edge slopes do
      spline = distrax.RationalQuadraticSpline(jnp.pad(params, (0, 2)), -1.0, 1.0,
                                               "identity")
      kx, ky = (spline.x_pos + 1) / 2, (spline.y_pos + 1) / 2
    return bound * (2 * kx - 1), bound * (2 * ky - 1)

  def total(p, v, bound, inverse):
    bij = _spline(kind, p, bound)
    out, ld = bij.inverse_and_log_det(v) if inverse else bij.forward_and_log_det(v)
    return out + ld

  @jax.jit
  def run(params, x, bound):
    bij = _spline(kind, jnp.broadcast_to(params, x.shape + params.shape), bound)
    out = {}
    out["y"], out["ld"] = bij.forward_and_log_det(x)
    out["x_back"], out["ild"] = bij.inverse_and_log_det(out["y"])
    out["dydx"] = jax.vmap(jax.grad(
        lambda v: _spline(kind, params, bound).forward(v)))(x)
    for inverse in (False, True):
      out["grads_inv" if inverse else "grads_fwd"] = jax.vmap(
          jax.grad(total, argnums=(0, 1)), (None, 0, None, None))(
              params, x, bound, inverse)
    out["knots_x"], out["knots_y"] = knots(params, bound)
    if kind == "rq_spline":
      # distrax clips the in-bin coordinate with jnp.clip, whose gradient is 1/2
      # exactly on a knot (a measure-zero set); compare off the knots only.
      out["on_knot"] = jnp.any(
          jnp.abs(x[:, None] - out["knots_x"]) < 1e-6 * bound, axis=-1)
    elif kind == "linear_spline":
      # The derivative jumps at the knots: rounding picks either side there.
      out["on_knot"] = jnp.any(
          jnp.abs(x[:, None] - out["knots_x"]) < 1e-5 * bound, axis=-1)
    else:  # continuous pdf, and clamp() keeps the derivative on the knots
      out["on_knot"] = jnp.zeros(x.shape, bool)
    return out

  return run


@pytest.mark.parametrize("kind", SPLINE_KINDS)
@HYPO
@hypothesis.given(
    logits=hnp.arrays(np.float32, (19,), elements=st.floats(
        -3.0, 3.0, width=32)),
    x=hnp.arrays(np.float32, (N_SCALAR,), elements=st.floats(
        -30.0, 30.0, width=32)),
    bound=st.sampled_from([0.5, 3.0, 10.0]))
def test_property_scalar_spline(kind, logits, x, bound):
  """Round trip, log-det = -inverse log-det = log dy/dx (autodiff), identity with
  log-det 0 outside [-b, b], range [-b, b] inside, finite gradients."""
  out = _scalar_checks(kind)(jnp.asarray(logits[:_SPLINE_PARAMS[kind]]),
                             jnp.asarray(x), jnp.float32(bound))
  np.testing.assert_allclose(out["x_back"], x, atol=1e-4 * max(bound, 1),
                             rtol=1e-5)
  off = ~np.asarray(out["on_knot"])
  ld, ild = np.asarray(out["ld"])[off], np.asarray(out["ild"])[off]
  np.testing.assert_allclose(ild, -ld, atol=1e-4)
  np.testing.assert_allclose(ld, np.log(np.asarray(out["dydx"]))[off],
                             atol=2e-4)
  outside = np.abs(x) >= bound
  y = np.asarray(out["y"])
  # Identity outside: exact for ours; the rq wrapper rescales by b and 1/b.
  rtol = 1e-6 if kind == "rq_spline" else 0.0
  np.testing.assert_allclose(y[outside], x[outside], rtol=rtol)
  np.testing.assert_allclose(ld[outside[off]], 0.0, atol=1e-6)
  assert np.all(np.abs(y[~outside]) <= bound)
  for leaf in jax.tree.leaves((out["grads_fwd"], out["grads_inv"])):
    assert np.all(np.isfinite(leaf))


@pytest.mark.parametrize("kind", SPLINE_KINDS)
def test_scalar_spline_gradients_finite_at_knots(kind):
  """Gradients wrt x and params at every knot (x-knots for the forward map,
  y-knots for the inverse), at +-b, 0 and far outside, for random parameters."""
  b = np.float32(2.0)
  params = jnp.asarray(np.random.default_rng(2).normal(
      0, 1, _SPLINE_PARAMS[kind]), jnp.float32)
  run = _scalar_checks(kind)
  first = run(params, jnp.zeros(N_SCALAR), b)
  extra = np.array([b, -b, 50 * b, -50 * b, 1e30, -1e30, 0.0], np.float32)
  pts = np.concatenate([first["knots_x"], first["knots_y"], extra])
  assert pts.size <= N_SCALAR
  pts = np.pad(pts, (0, N_SCALAR - pts.size))
  out = run(params, jnp.asarray(pts), b)
  for leaf in jax.tree.leaves((out["grads_fwd"], out["grads_inv"])):
    assert np.all(np.isfinite(leaf)), kind


def test_rq_spline_equals_distrax_with_any_edge_slopes():
  """rq_spline's 3K - 1 parameters give distrax's spline with 3K + 1 exactly,
  whatever the two edge slopes (offsets 2K and 3K) that boundary_slopes='identity'
  overwrites; and legacy_edge_slope_columns deletes exactly those from a flat
  (D * (3K + 1),) conditioner output."""
  k, dim, b = 6, 3, 2.5
  rng = np.random.default_rng(5)
  # four copies of one parameter set that differ in the edge slopes only
  full = np.repeat(rng.normal(0, 1.5, (1, N_SCALAR, 3 * k + 1)), 4, 0)
  full[1:, :, [2 * k, 3 * k]] = rng.normal(0, 50.0, (3, N_SCALAR, 2))  # anything
  full = full.astype(np.float32)
  x = np.repeat(rng.uniform(-1.5 * b, 1.5 * b, (1, N_SCALAR)), 4, 0).astype(np.float32)

  @jax.jit
  def both(full, x):
    ref = distrax.Chain([distrax.ScalarAffine(0.0, b),
                         distrax.RationalQuadraticSpline(full, -1.0, 1.0, "identity"),
                         distrax.ScalarAffine(0.0, 1.0 / b)])
    ours = rq_spline(jnp.delete(full, np.array([2 * k, 3 * k]), axis=-1), b)
    return (ref.forward_and_log_det(x), ours.forward_and_log_det(x),
            ref.inverse_and_log_det(x), ours.inverse_and_log_det(x))

  ref_f, ours_f, ref_i, ours_i = both(full, x)
  for a, c in zip(ref_f + ref_i, ours_f + ours_i):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
  # distrax itself ignores them: all four copies map alike
  for out in ref_f + ref_i:
    for i in range(1, 4):
      np.testing.assert_array_equal(np.asarray(out[i]), np.asarray(out[0]))
  flat = rng.normal(size=(7, dim * (3 * k + 1))).astype(np.float32)
  per_dim = np.delete(flat.reshape(7, dim, 3 * k + 1), [2 * k, 3 * k], axis=-1)
  cols = legacy_edge_slope_columns(dim, k)
  assert cols.shape == (2 * dim,)
  np.testing.assert_array_equal(np.delete(flat, cols, axis=-1),
                                per_dim.reshape(7, -1))
  with pytest.raises(ValueError, match="3K - 1 parameters per dimension, got 19"):
    rq_spline(jnp.zeros((3 * k + 1,)), b)


def _quadratic_reference(params, t):
  """Float64 numpy CDF and pdf on [0, 1] of the Müller et al. quadratic spline,
  written from the formulas (vertex normalisation, lerp pdf, quadratic CDF)."""
  params = np.asarray(params, np.float64)
  k = (params.size - 1) // 2
  w = np.exp(params[:k] - params[:k].max())
  w = (1 - k * qs.MIN_BIN_WIDTH) * w / w.sum() + qs.MIN_BIN_WIDTH
  ev = np.exp(params[k:])
  v = ev / np.sum((ev[:-1] + ev[1:]) / 2 * w)
  v = (1 - qs.MIN_DENSITY) * v + qs.MIN_DENSITY
  edges = np.concatenate([[0.0], np.cumsum(w)])
  below = np.concatenate([[0.0], np.cumsum((v[:-1] + v[1:]) / 2 * w)])
  b = np.minimum(np.searchsorted(edges, t, side="right") - 1, k - 1)
  alpha = (t - edges[b]) / w[b]
  cdf = alpha**2 / 2 * (v[b + 1] - v[b]) * w[b] + alpha * v[b] * w[b] + below[b]
  pdf = v[b] + alpha * (v[b + 1] - v[b])
  return cdf, pdf


def test_quadratic_spline_cdf_matches_float64_reference():
  rng = np.random.default_rng(0)
  params = rng.normal(0, 1.5, size=17).astype(np.float32)  # K = 8
  b = 10.0
  x = np.linspace(-b, b, 2001)[1:-1].astype(np.float32)
  run = jax.jit(lambda p, x: QuadraticSpline(p, b).forward_and_log_det(x))
  y, ld = run(jnp.broadcast_to(params, (x.size, 17)), x)
  cdf, pdf = _quadratic_reference(params, (x.astype(np.float64) + b) / (2 * b))
  np.testing.assert_allclose(y, 2 * b * cdf - b, atol=2e-5 * b)
  np.testing.assert_allclose(ld, np.log(pdf), atol=1e-4)
  # The pdf integrates to the CDF (trapezoid over a fine grid, float64).
  fine = np.linspace(0.0, 1.0, 200001)
  cdf_f, pdf_f = _quadratic_reference(params, fine)
  trap = np.concatenate([[0.0], np.cumsum((pdf_f[1:] + pdf_f[:-1]) / 2
                                          * np.diff(fine))])
  np.testing.assert_allclose(cdf_f, trap, atol=1e-8)
  assert abs(cdf_f[-1] - 1.0) < 1e-12


def test_linear_spline_matches_float64_reference():
  rng = np.random.default_rng(1)
  logits = rng.normal(0, 1.5, size=8)
  b = 3.0
  x = np.linspace(-b, b, 1001)[1:-1]
  q = np.exp(logits) / np.exp(logits).sum()
  q = (1 - LIN_MIN_DENSITY) * q + LIN_MIN_DENSITY / 8
  t = (x + b) / (2 * b)
  idx = np.minimum((t * 8).astype(int), 7)
  cdf = np.concatenate([[0], np.cumsum(q)])[idx] + (t * 8 - idx) * q[idx]
  run = jax.jit(lambda p, x: LinearSpline(p, b).forward_and_log_det(x))
  y, ld = run(jnp.broadcast_to(jnp.asarray(logits, jnp.float32), (x.size, 8)),
              jnp.asarray(x, jnp.float32))
  np.testing.assert_allclose(y, 2 * b * cdf - b, atol=1e-5 * b)
  np.testing.assert_allclose(ld, np.log(8 * q[idx]), atol=1e-5)


def test_quadratic_inverse_stable_for_flat_bins():
  """a -> 0 (equal vertex heights): the root formula has no 0/0."""
  params = jnp.zeros((4, 17))
  y = jnp.array([-9.999, -3.0, 0.0, 7.5])
  x, ld = jax.jit(lambda p, y: QuadraticSpline(p, 10.0).inverse_and_log_det(y))(
      params, y)
  np.testing.assert_allclose(x, y, atol=1e-5)
  np.testing.assert_allclose(ld, 0.0, atol=1e-5)


# ------------------------------------------------------------------- masks


@pytest.mark.parametrize("dim", [2, 3, 7])
@pytest.mark.parametrize("num_layers", [2, 3, 10])
def test_masks_transform_every_dimension(dim, num_layers):
  masks = coupling_masks(dim, num_layers, seed=3)
  check_masks(masks)
  assert masks.shape == (num_layers, dim)
  for pair in range(num_layers // 2):
    np.testing.assert_array_equal(masks[2 * pair], ~masks[2 * pair + 1])


def test_check_masks_rejects_untouched_dimension():
  masks = np.array([[True, False, True], [True, True, False]])
  with pytest.raises(ValueError, match=r"dimension\(s\) \[0\]"):
    check_masks(masks)


# --------------------------------------------------------------- validation


@pytest.mark.parametrize("kwargs, match", [
    (dict(kind="maf"), "kind='maf'"),
    (dict(dim=1), "dim=1"),
    (dict(num_bins=1), "num_bins=1"),
    (dict(bound=float("inf")), "bound=inf"),
    (dict(bound=float("nan")), "bound=nan"),
    (dict(bound=0.0), "bound=0.0"),
    (dict(bound=-2.0), "bound=-2.0"),
    (dict(bound=[1.0, -1.0]), r"bound=\[1.0, -1.0\]"),
    (dict(bound=[1.0, 2.0, 3.0]), r"shape \(3,\)"),
    (dict(num_layers=0), "num_layers=0"),
    (dict(num_layers=1), "untouched"),
    (dict(hidden=0), "hidden=0"),
    (dict(depth=-1), "depth=-1"),
    (dict(box=([0.0, 0.0], [1.0, -1.0])), "box="),
    (dict(box=([0.0], [1.0])), "box low and high"),
])
def test_make_flow_validates(kwargs, match):
  args = dict(kind="rq_spline", dim=2)
  args.update(kwargs)
  kind, dim = args.pop("kind"), args.pop("dim")
  with pytest.raises(ValueError, match=match):
    make_flow(kind, dim, **args)


def test_flow_is_static_and_hashable():
  flow = make_flow("affine", 2, **SMALL)
  hash(flow)
  assert flow.dim == 2 and flow.kind == "affine" and flow.bound == (10.0, 10.0)
  assert not any(isinstance(v, (jax.Array, np.ndarray))
                 for v in vars(flow).values())
