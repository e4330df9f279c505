"""Normalizing flows as distrax bijectors (thesis §3.3; METHOD.md §2).

    flow = make_flow(kind, dim, num_layers=10, hidden=64, num_bins=8, bound=10.0,
                     depth=2, box=None, seed=0)

kinds: "affine" (RealNVP + permutation + LU), "linear_spline",
"quadratic_spline" (Müller et al. 2019), "rq_spline" (distrax).
"""

from flowps_jax.flows.affine_coupling import bounded_affine
from flowps_jax.flows.flow import FLOW_KINDS, Flow, make_flow
from flowps_jax.flows.linear_spline import LinearSpline
from flowps_jax.flows.lu_linear import LULinear
from flowps_jax.flows.masks import check_masks, coupling_masks
from flowps_jax.flows.permutation import Permute
from flowps_jax.flows.quadratic_spline import QuadraticSpline
from flowps_jax.flows.rq_spline import rq_spline
from flowps_jax.flows.scan_chain import ScanChain

__all__ = [
    "FLOW_KINDS", "Flow", "LULinear", "LinearSpline", "Permute",
    "QuadraticSpline", "ScanChain", "bounded_affine", "check_masks",
    "coupling_masks", "make_flow", "rq_spline",
]
