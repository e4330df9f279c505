"""``make_flow``: coupling flows as pure functions over plain parameter pytrees.

Thesis §3.3 and §6.1; METHOD.md §2. A flow maps base noise u ~ N(0, I_D) to x:

    x = B(T_L o ... o T_1(u)),   log p(x) = log N(u; 0, I) - sum_l log|det J_{T_l}| - log|det J_B|

where every T_l is a coupling layer (distrax ``MaskedCoupling``) whose element-wise
transform is one of

* ``affine``: RealNVP y = exp(s) x + t with s in [-log 10, log 10]; for this kind
  T_l = coupling_l o LU_l o P_l, with a fixed random permutation P_l (from ``seed``)
  and an invertible LU linear layer (``lu_linear.py``) before each coupling;
* ``linear_spline`` / ``quadratic_spline`` (Müller et al. 2019) /
  ``rq_spline`` (Durkan et al. 2019, distrax): monotone splines on [-b, b] per
  dimension with ``num_bins`` bins, identity outside;

and B is the optional element-wise affine map of [-b, b]^D onto ``box``. Layer
parameters are stacked (init vmapped over layer keys) and the layers run in a
``jax.lax.scan`` (``scan_chain.py``), so compile time is flat in ``num_layers``.

All-zero conditioner outputs make every coupling the identity: at ``init`` the flow
is N(0, I) pushed through the permutations (affine: still N(0, I)) and B.

Conditional flows (``context_dim`` C > 0): p(x | c) with the same base and layers,
every coupling's conditioner a function of (x_masked, c) (``conditioner.py``), so

    x = B(T_L(. ; c) o ... o T_1(u; c)),   log p(x | c) = log N(u) - sum_l log|det J_{T_l(.; c)}| - log|det J_B|.

For each fixed c this is an ordinary coupling flow on R^D, so p(. | c) is a normalised
density for every c. ``sample_and_log_prob``, ``log_prob``, ``bijector`` and
``distribution`` then take ``context``: one vector (C,) for the whole batch, or one per
sample ((n, C); for log_prob anything broadcasting against x's batch shape). With C = 0
(the default) nothing changes: no context argument, and the parameters, the program
and its results are those of the unconditional flow. ``context_encoding`` K > 0 feeds the
conditioners the context's Fourier features [c, sin(pi k c), cos(pi k c)], k = 1..K
(``conditioner.py``), for contexts whose effect changes faster than an MLP of c follows.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import distrax
import jax
import jax.numpy as jnp
import numpy as np

from flowps_jax.flows import affine_coupling
from flowps_jax.flows import linear_spline
from flowps_jax.flows import quadratic_spline
from flowps_jax.flows import rq_spline
from flowps_jax.flows.conditioner import make_conditioner
from flowps_jax.flows.lu_linear import LULinear, init_lu_params
from flowps_jax.flows.masks import check_masks, coupling_masks
from flowps_jax.flows.permutation import Permute
from flowps_jax.flows.scan_chain import ScanChain

FLOW_KINDS = ("affine", "linear_spline", "quadratic_spline", "rq_spline")

Params = Any


def _transform_factory(kind: str, num_bins: int):
    """(num_params per dimension, params (..., P), bound -> scalar bijector)."""
    if kind == "affine":
        return affine_coupling.NUM_PARAMS, lambda p, b: affine_coupling.bounded_affine(p)
    if kind == "linear_spline":
        return linear_spline.num_params(num_bins), linear_spline.LinearSpline
    if kind == "quadratic_spline":
        return (quadratic_spline.num_params(num_bins),
                quadratic_spline.QuadraticSpline)
    return rq_spline.num_params(num_bins), rq_spline.rq_spline


@dataclasses.dataclass(frozen=True)
class Flow:
    """Static description of a flow plus its pure functions (no arrays inside).

    init(key) -> params
    bijector(params) -> distrax.Bijector            base space -> x space
    distribution(params) -> distrax.Transformed     Transformed(N(0, I_D), bijector)
    sample_and_log_prob(params, key, n) -> (x (n, D), log_p (n,))  reparameterised
    log_prob(params, x (..., D)) -> (...,)

    A conditional flow (context_dim > 0) takes ``context=`` in all four: (C,) or one
    per sample, (n, C) (log_prob: broadcasting against x.shape[:-1] + (C,)).
    """

    kind: str
    dim: int
    num_layers: int
    hidden: int
    num_bins: int
    bound: tuple[float, ...]
    depth: int
    box: tuple[tuple[float, ...], tuple[float, ...]] | None
    seed: int
    context_dim: int
    context_encoding: int
    init: Callable[[jax.Array], Params] = dataclasses.field(repr=False)
    bijector: Callable[[Params], distrax.Bijector] = dataclasses.field(repr=False)
    distribution: Callable[[Params], distrax.Distribution] = dataclasses.field(
        repr=False)
    sample_and_log_prob: Callable[..., tuple[jax.Array, jax.Array]] = (
        dataclasses.field(repr=False))
    log_prob: Callable[[Params, jax.Array], jax.Array] = dataclasses.field(
        repr=False)


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an int, got {name}={value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {name}={value}")
    return int(value)


def _check_bound(bound: Any, dim: int) -> np.ndarray:
    b = np.asarray(bound, dtype=np.float64)
    if b.ndim > 1 or (b.ndim == 1 and b.shape[0] != dim):
        raise ValueError(
            f"bound must be a float or an array of shape ({dim},), got shape "
            f"{b.shape} (bound={bound!r})")
    if not np.all(np.isfinite(b)) or not np.all(b > 0):
        raise ValueError(f"bound must be finite and positive, got bound={bound!r}")
    return np.broadcast_to(b, (dim,)).copy()


def _check_box(box: Any, dim: int):
    try:
        low, high = box
    except (TypeError, ValueError):
        raise ValueError(f"box must be a pair (low, high), got box={box!r}") from None
    low = np.asarray(low, dtype=np.float64)
    high = np.asarray(high, dtype=np.float64)
    if low.shape != (dim,) or high.shape != (dim,):
        raise ValueError(
            f"box low and high must have shape ({dim},), got {low.shape} and "
            f"{high.shape} (box={box!r})")
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))
            and np.all(high > low)):
        raise ValueError(f"box needs finite low < high, got box={box!r}")
    return low, high


def make_flow(kind: str, dim: int, *, num_layers: int = 10, hidden: int = 64,
              num_bins: int = 8, bound: Any = 10.0, depth: int = 2,
              box: Any = None, seed: int = 0,
              scan_unroll: int | bool = 1, context_dim: int = 0,
              context_encoding: int = 0) -> Flow:
    """Builds a coupling flow on R^dim.

    Args:
      kind: one of FLOW_KINDS.
      dim: D >= 2.
      num_layers: coupling layers L >= 2 (complementary mask pairs; L = 1 would leave
        half the dimensions untouched).
      hidden: width of the conditioner MLP's hidden layers.
      num_bins: spline bins K >= 2 (ignored by ``affine``).
      bound: spline half-width b, a float or per-dimension array (D,); also the
        scale the conditioner input is divided by, and the cube mapped onto ``box``.
      depth: number of hidden layers of the conditioner MLP (>= 0).
      box: optional (low, high), arrays (D,): appends x -> (low + high) / 2 +
        (high - low) / (2 b) * x, mapping [-b, b]^D onto the box.
      seed: static seed of the masks' random splits and the affine permutations.
      scan_unroll: ``unroll`` of the layers' ``lax.scan`` (1: one traced layer,
        compile time flat in num_layers; True: fully unrolled, like a Python loop).
      context_dim: C >= 0; C > 0 builds the conditional flow p(x | c) whose
        conditioners take the context vector c (C,) beside the masked input.
      context_encoding: K >= 0, the number of Fourier frequencies of the context the
        conditioners see (0: c itself; needs context_dim > 0 when K > 0).

    Raises:
      ValueError naming the bad argument.
    """
    if kind not in FLOW_KINDS:
        raise ValueError(f"unknown flow kind={kind!r}; expected one of {FLOW_KINDS}")
    dim = _check_int("dim", dim, 2)
    num_layers = _check_int("num_layers", num_layers, 1)
    hidden = _check_int("hidden", hidden, 1)
    num_bins = _check_int("num_bins", num_bins, 2)
    depth = _check_int("depth", depth, 0)
    seed = _check_int("seed", seed, 0)
    context_dim = _check_int("context_dim", context_dim, 0)
    context_encoding = _check_int("context_encoding", context_encoding, 0)
    if context_encoding and not context_dim:
        raise ValueError(f"context_encoding={context_encoding} needs a conditional flow (context_dim > 0: a contextual target)")
    if not isinstance(scan_unroll, bool):
        scan_unroll = _check_int("scan_unroll", scan_unroll, 1)
    bound_np = _check_bound(bound, dim)
    box_np = None if box is None else _check_box(box, dim)

    masks = coupling_masks(dim, num_layers, seed)
    check_masks(masks)
    num_params, transform = _transform_factory(kind, num_bins)
    conditioner = make_conditioner(dim, num_params, hidden=hidden, depth=depth,
                                   input_scale=bound_np, context_dim=context_dim,
                                   context_encoding=context_encoding)
    constants = {"mask": masks}
    if kind == "affine":
        rng = np.random.default_rng((seed, 1))
        perms = np.stack([rng.permutation(dim) for _ in range(num_layers)])
        constants["perm"] = perms.astype(np.int32)
        constants["inv_perm"] = np.argsort(perms, axis=-1).astype(np.int32)
    bound_f32 = bound_np.astype(np.float32)
    if box_np is not None:
        box_shift = ((box_np[0] + box_np[1]) / 2).astype(np.float32)
        box_scale = ((box_np[1] - box_np[0]) / (2 * bound_np)).astype(np.float32)
    log_norm = -0.5 * dim * math.log(2 * math.pi)

    def init(key: jax.Array) -> Params:
        keys = jax.random.split(key, num_layers)
        params = {"coupling": jax.vmap(conditioner.init)(keys)}
        if kind == "affine":
            lu = init_lu_params(dim)
            params["linear"] = jax.tree.map(
                lambda a: jnp.broadcast_to(a, (num_layers,) + a.shape), lu)
        return params

    def make_layer(inputs: dict, context: jax.Array | None = None) -> distrax.Bijector:
        b = jnp.asarray(bound_f32)
        if context is None:
            apply = functools.partial(conditioner.apply, inputs["coupling"])
        else:
            apply = functools.partial(conditioner.apply, inputs["coupling"],
                                      context=context)
        coupling = distrax.MaskedCoupling(
            mask=inputs["mask"], conditioner=apply,
            bijector=lambda p: transform(p, b))
        if kind != "affine":
            return coupling
        return distrax.Chain([
            coupling, LULinear(inputs["linear"]),
            Permute(inputs["perm"], inputs["inv_perm"])])

    def check_context(context, batch_shape=None):
        """The context as a float32 array (None for an unconditional flow); ValueError if
        it is missing, superfluous or of the wrong shape."""
        if context_dim == 0:
            if context is not None:
                raise ValueError("this flow is unconditional (context_dim=0); got a "
                                 f"context of shape {jnp.shape(context)}")
            return None
        if context is None:
            raise ValueError(f"this flow is conditional (context_dim={context_dim}); "
                             "pass context= of shape (C,) or (n, C)")
        context = jnp.asarray(context, jnp.float32)
        ok = context.ndim >= 1 and context.shape[-1] == context_dim
        if ok and batch_shape is not None:
            try:
                ok = np.broadcast_shapes(context.shape[:-1], batch_shape) == tuple(batch_shape)
            except ValueError:
                ok = False
        if not ok:
            want = "(C,)" if batch_shape is None else f"(C,) or {tuple(batch_shape) + (context_dim,)}"
            raise ValueError(f"context must have shape {want} with C={context_dim}, got "
                             f"{context.shape}")
        return context

    def bijector(params: Params, context: jax.Array | None = None) -> distrax.Bijector:
        stacked = dict(params)
        stacked.update({k: jnp.asarray(v) for k, v in constants.items()})
        context = check_context(context, None if context is None or jnp.ndim(context) < 2
                                else jnp.shape(context)[:-1])
        layer = make_layer if context is None else functools.partial(make_layer, context=context)
        chain = ScanChain(layer, stacked, unroll=scan_unroll)
        if box_np is None:
            return chain
        box_map = distrax.Block(
            distrax.ScalarAffine(shift=jnp.asarray(box_shift),
                                 scale=jnp.asarray(box_scale)), 1)
        return distrax.Chain([box_map, chain])

    def base_log_prob(u: jax.Array) -> jax.Array:
        return log_norm - 0.5 * jnp.sum(u**2, axis=-1)

    def distribution(params: Params, context: jax.Array | None = None) -> distrax.Transformed:
        base = distrax.MultivariateNormalDiag(
            jnp.zeros((dim,), jnp.float32), jnp.ones((dim,), jnp.float32))
        return distrax.Transformed(base, bijector(params, context))

    def sample_and_log_prob(params: Params, key: jax.Array, n: int,
                            context: jax.Array | None = None):
        u = jax.random.normal(key, (n, dim), jnp.float32)
        if context is None and context_dim == 0:
            x, logdet = bijector(params).forward_and_log_det(u)
        else:
            check_context(context, (n,))
            x, logdet = bijector(params, context).forward_and_log_det(u)
        return x, base_log_prob(u) - logdet

    def log_prob(params: Params, x: jax.Array,
                 context: jax.Array | None = None) -> jax.Array:
        if context is None and context_dim == 0:
            u, logdet = bijector(params).inverse_and_log_det(x)
        else:
            check_context(context, jnp.shape(x)[:-1])
            u, logdet = bijector(params, context).inverse_and_log_det(x)
        return base_log_prob(u) + logdet

    return Flow(
        kind=kind, dim=dim, num_layers=num_layers, hidden=hidden,
        num_bins=num_bins, bound=tuple(float(v) for v in bound_np), depth=depth,
        box=None if box_np is None else (tuple(map(float, box_np[0])),
                                         tuple(map(float, box_np[1]))),
        seed=seed, context_dim=context_dim, context_encoding=context_encoding, init=init, bijector=bijector, distribution=distribution,
        sample_and_log_prob=sample_and_log_prob, log_prob=log_prob)
