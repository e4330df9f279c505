"""The analytic results to reach and the thesis's sweeps, on the analytic targets.

    python -m benchmarks.results_analytic --experiments=gmm,sparse_gmm    # thesis budget (GPU)
    python -m benchmarks.results_analytic --experiments=all --quick       # CPU check: 1/10 budget
    python -m benchmarks.results_analytic --experiments=beta --time_scale=0.3 --batch=1000
    python -m benchmarks.results_analytic --experiments=gmm,sparse_gmm --variants=tuned   # -> gmm-tuned.json, ...

Every experiment group is ONE vmapped program over its grid (seeds × swept traced
hyperparameters, ``flowps_jax.sweep``); where a group compares statically different
programs (variants) they run one after the other in the same invocation: ``method``
(METHOD.md's importance weights) vs ``tempered_weights`` (``TrainConfig.tempered_weights``)
in the result groups (plus ``tuned`` in gmm, sparse_gmm and planar2: tempered weights, an
rq-spline of 8 layers and 16 bins, duplicate radius 0.02, and for gmm β = 20, settings found
by the tuning groups), Algorithm 1 vs a plain reverse-KL flow trained with the exact
gradient of the target in ``gmm40``, reused vs fresh inner samples in ``fresh_inner``.
Groups (``EXPERIMENTS``):

  gmm           α 0.9 -> 0.5 over 4,000 epochs, I = 12, σ-scaling undone (§6.1), β = 5
  sparse_gmm    α 1.0 -> 0.5 over 1,000 epochs, then β = 1 (§6.2)
  planar2       2 links; success rate vs the exact tempered target's; branch shares
  planar7       7 links with the prior; success rate vs the MCMC reference
  planar7_noprior  the same without the prior (where the target's successes carry mass)
  gmm40         40 modes on [-50, 50]²: Algorithm 1 vs exact-gradient reverse KL
  entropy_speed gmm, I-projection only, slow vs fast α decrease (Figs 6.1, 6.3)
  inner_iters   gmm, I-projection only, I = 3 / 6 / 12 / 24 (Figs 6.2, 6.4; traced I)
  beta          sparse_gmm, β = 0.5 / 1 / 10 / 20 (Fig. 6.8)
  fresh_inner   gmm, a fresh batch per inner step (thesis) vs one batch reused

Tuning groups (``--experiments=tuning``; ``TUNING``): ``collapse`` and ``collapse_lr`` (the
I-projection alone with the exact reward gradient), ``gmm_buffer``, ``gmm_capacity``,
``gmm_big``, ``gmm_surrogate``, ``gmm_precision``, ``sparse_scaling``, ``sparse_big``; ``--variants`` picks programs by name.

Budget: the thesis's 10,000 epochs × 2,000 samples unless ``--time_scale`` (scales
every epoch count: epochs and decay lengths) or ``--batch`` say otherwise; ``--quick``
is time_scale 0.1, batch 500, seeds 0,1, small evaluation. The yardsticks
(``trainer.evaluate``: METHOD.md §6, against q̃^(1/α_end)) are taken every
``--eval_every`` epochs and at the end; for the mixtures each record also holds the
earlier ``coverage_of_hits`` and the per-component ``assignment_counts`` of its
``eval_samples`` samples, from which both coverages recompute exactly. Writes
``<out_dir>/<group>.json`` (with ``--variants``: ``<group>-<variant>[-<variant>...].json``; rows per
configuration, curves, wall times, device, budget) and prints a markdown table per
group; the numbers go into benchmarks/results_analytic.md.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import sys
import time
from typing import Any, Mapping, Optional, Sequence

import jax
import numpy as np
from absl import app, flags

import envs
from benchmarks.curves import chunks
from experiments.records import write_json
from flowps_jax import sweep as sweep_lib
from flowps_jax.buffer import pc_from_radius, radius_from_pc
from flowps_jax.flows import make_flow
from flowps_jax.train import TrainConfig, default_hyper, make_trainer

FLAGS = flags.FLAGS

_SPLINE = dict(kind="rq_spline", num_layers=4, hidden=64, depth=2, num_bins=8)


@dataclasses.dataclass(frozen=True)
class Variant:
    """One statically distinct program of a group: overrides of flow, config and hyper."""

    name: str
    flow: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    config: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    hyper: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    # fresh inner samples at the reward-evaluation budget of one batch per epoch:
    # N / I samples per inner step, the loss batch kept at N
    split_batch: bool = False


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A group: target, flow, static config, base Hyper, grid, and what it should reach."""

    description: str
    target: str
    goal: str
    target_kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    flow: Mapping[str, Any] = dataclasses.field(default_factory=lambda: dict(_SPLINE))
    config: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    hyper: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    axes: Mapping[str, Sequence[float]] = dataclasses.field(default_factory=dict)
    zipped: Optional[Sequence[Mapping[str, float]]] = None
    variants: Sequence[Variant] = (Variant("method"),)
    epochs: int = 10000
    seeds: Sequence[int] = (0, 1, 2, 3)
    columns: Sequence[str] = ("coverage", "coverage_of_hits", "precision", "emc", "mmd2", "forward_kl")


_COMMON = dict(pretrain_steps=2000, buffer_size=256, inner_iters=12)
_GMM = dict(_COMMON, unscale=True)
_SPARSE = dict(_COMMON, unscale=False)
_PLANAR_COLUMNS = ("success_rate", "target_success_rate")
# Two programs per result group: METHOD.md's importance weights w ∝ q̃/p, and the
# option that tempers them, w ∝ q̃^(1/α)/p, so that the M-projection aims at the same
# q̃^(1/α_end) as the I-projection and as the yardsticks (measured: higher precision).
_WEIGHTS = (Variant("method"), Variant("tempered_weights", config=dict(tempered_weights=True)))
# Tempered weights with a larger flow (8 layers, 16 bins) and a smaller duplicate radius
# (0.02 in the normalised box: more buffer entries per mode); from the tuning groups below.
_BIG = dict(num_layers=8, num_bins=16)
_R02 = float(pc_from_radius(0.02))
_R05 = float(pc_from_radius(0.05))
_TUNED = Variant("tuned", flow=_BIG, config=dict(tempered_weights=True), hyper=dict(p_c=_R02))
# The flow's learning rate decayed exponentially to 1/20 over the last half of the run
# (TrainConfig.flow_lr_decay; epoch counts scale with --time_scale): the tuned runs'
# precision plateaued from epoch 7,000 on with the entropy 0.3-0.7 nats above the target's.
_LR_DECAY = dict(flow_lr_decay=(5000.0, 5000.0, 0.05))
_XL = dict(num_layers=12, num_bins=16, hidden=128)
_R01 = float(pc_from_radius(0.01))
# From the gmm_surrogate / gmm_precision tuning groups (CPU check): duplicate radius 0.01 and a
# 128x128 surrogate each raised gmm's precision.
_PRECISE = dict(surrogate_hidden=(128, 128))


def _with(variant: Variant, name: str, *, flow=None, config=None, hyper=None) -> Variant:
    """``variant`` under a new name with its flow / config / hyper overrides extended."""
    return Variant(name, flow=dict(variant.flow, **(flow or {})), config=dict(variant.config, **(config or {})),
                   hyper=dict(variant.hyper, **(hyper or {})), split_batch=variant.split_batch)

# planar2: tempered weights with the larger flow at the default radius (the small radius of
# _TUNED made the policy too sharp), with and without the decay; and the I-projection alone.
_TEMPERED_BIG = Variant("tempered_big", flow=_BIG, config=dict(tempered_weights=True))
_TEMPERED_BIG_LRDECAY = _with(_TEMPERED_BIG, "tempered_big_lrdecay", config=_LR_DECAY)
_PLANAR_BETA0 = Variant("beta0", flow=_BIG, hyper=dict(beta=0.0))

# The gmm sweeps as the thesis ran them (σ-scaling undone in the loss, §6.1) and with
# the scaling kept (the smoothing of §4.3 acting as an annealing while σ > 1).
_SCALING = (Variant("sigma_undone"), Variant("sigma_kept", config=dict(unscale=False)))

_PLANAR7 = Experiment(
    "planar, 7 links with the prior, α 1.0 -> 0.5 over 2,000 epochs, I = 12, β = 1, "
    "smaller duplicate radius (0.02 in the normalised box)",
    "planar", "success rate beside the MCMC reference's",
    target_kwargs=dict(n_links=7, prior=True), config=_SPARSE,
    hyper=dict(alpha_start=1.0, alpha_end=0.5, decay_epochs=2000.0, beta=1.0,
               p_c=float(pc_from_radius(0.02))),
    # beta0: the I-projection alone, which matched planar2's exact rate on 16 of 16 runs (H100)
    # where β >= 1 over-sharpened the policy
    variants=_WEIGHTS + (Variant("beta0", hyper=dict(beta=0.0)),), columns=_PLANAR_COLUMNS)

# The VIPS / GMMVI planar robot (envs/planar_vips.py): 10 unit links, tip likelihood of standard
# deviation 0.01, against its exact posterior (α = 1; stored reference samples). `method` is the
# plain method with the settings of the analytic results: σ-scaling kept, under which the I-projection
# aims at q̃^(1/(α s)), s = std(r) of the batch, so that with α = 1 a policy of any tip spread is a
# fixed point (the reward's standard deviation scales with it). `unscale` uses the reward's own scale
# (s·f ≈ r) from the start; `anneal` adds the reward temperature T falling geometrically from T0 to 1
# over the first 60 % of the run (TrainConfig.reward_temperature), so the policy follows
# q̃^(1/T) down from a target that is wide at the box's scale. `alpha05` keeps the σ-scaling
# with α = 0.5 throughout: the target a policy of tip spread δ sees then has spread √α·δ, so each
# fit sharpens the policy by √2 until std(r) falls to the scale of the posterior's own (about 2;
# there α·s ≈ 1 aims at q̃ itself) — a temperature that falls as fast as the flow can follow.
_VIPS_COLUMNS = ("near_goal_share", "goals_covered", "tip_distance_median", "mmd2", "mmd2_ref_ref")
_VIPS_CONFIG = dict(_COMMON, pretrain_steps=500)
_VIPS_ANNEAL = Variant("anneal", config=dict(unscale=True, reward_temperature=(1e5, 0.0, 3000.0)))
_VIPS = Experiment(
    "planar_vips, 10 unit links, four goals: rq-spline 8 layers / 16 bins, α = 1, I = 12, β = 1 after "
    "500 epochs, 5,000 epochs (10 M evaluations at batch 2,000)",
    "planar_vips", ">= 90 % of samples within 0.05 of a goal, every goal >= 1/8, MMD² within 2x ref-vs-ref",
    target_kwargs=dict(n_links=10, goals="four"), flow=dict(_SPLINE, **_BIG), config=_VIPS_CONFIG,
    hyper=dict(alpha_start=1.0, alpha_end=1.0, decay_epochs=500.0, beta=1.0),
    variants=(Variant("method"), Variant("unscale", config=dict(unscale=True)), _VIPS_ANNEAL,
              _with(_VIPS_ANNEAL, "anneal_beta0", hyper=dict(beta=0.0)),
              Variant("alpha05", hyper=dict(alpha_start=0.5, alpha_end=0.5)),
              Variant("alpha05_lr3", hyper=dict(alpha_start=0.5, alpha_end=0.5, flow_lr=3e-3)),
              Variant("alpha05_k4", config=dict(flow_steps=4), hyper=dict(alpha_start=0.5, alpha_end=0.5)),
              Variant("alpha05_i48", config=dict(inner_iters=48),
                      hyper=dict(alpha_start=0.5, alpha_end=0.5, inner_iters=48.0)),
              # a narrower policy is one the surrogate can fit (planar_vips.md, surrogate_fit.py)
              Variant("alpha02", hyper=dict(alpha_start=0.2, alpha_end=0.2)),
              # the I-projection alone at α = 0.2: what moves the tips, the surrogate or the buffer?
              Variant("alpha02_beta0", hyper=dict(alpha_start=0.2, alpha_end=0.2, beta=0.0)),
              # ... and a five times stronger pull towards the buffer
              Variant("alpha02_beta5", hyper=dict(alpha_start=0.2, alpha_end=0.2, beta=5.0)),
              # METHOD's weights normalised within 8 k-means groups of the buffer, 1/8 each: a pull
              # towards each group's best entry instead of the buffer's best alone
              Variant("alpha02_g8", config=dict(weight_groups=8), hyper=dict(alpha_start=0.2, alpha_end=0.2)),
              # ... with β = K, so that every group pulls as hard as alpha02's one entry
              Variant("alpha02_g8_b8", config=dict(weight_groups=8),
                      hyper=dict(alpha_start=0.2, alpha_end=0.2, beta=8.0)),
              Variant("alpha02_g4_b4", config=dict(weight_groups=4),
                      hyper=dict(alpha_start=0.2, alpha_end=0.2, beta=4.0)),
              # ... groups of the buffer's 32 best entries only
              Variant("alpha02_g4_e32", config=dict(weight_groups=4, weight_group_elite=32),
                      hyper=dict(alpha_start=0.2, alpha_end=0.2)),
              Variant("alpha02_g4_e32_b4", config=dict(weight_groups=4, weight_group_elite=32),
                      hyper=dict(alpha_start=0.2, alpha_end=0.2, beta=4.0)),
              # the batch's worst 10 % floored at its 10 % quantile before the σ-scaling and the fit,
              # so that σ and f follow the bulk late in the run, not the flow's far tails
              Variant("alpha02_floor10", config=dict(reward_floor_quantile=0.1),
                      hyper=dict(alpha_start=0.2, alpha_end=0.2)),
              # a sharper target late in the run: with the σ-scaling a policy of tip spread δ aims at
              # spread √(α s)·0.01 with s the batch's σ, which stays at 20-100 late (planar_vips.md),
              # so at α = 0.2 the target itself holds only ~40-75 % of its tips within 0.05
              Variant("alpha01", hyper=dict(alpha_start=0.1, alpha_end=0.1)),
              Variant("alpha005", hyper=dict(alpha_start=0.05, alpha_end=0.05)),
              # α = 0.1 to close in, then the σ-scaled temperature α·s annealed to 1 over epochs
              # 2,500-3,750 (TrainConfig.anneal_to_posterior): from then on the run aims at the
              # posterior itself, so its MMD² to the reference is measured
              Variant("alpha01_post", config=dict(anneal_to_posterior=(2500.0, 1250.0)),
                      hyper=dict(alpha_start=0.1, alpha_end=0.1)),
              # α = 0.1 with the flow's rate decayed to 1/10 over the last 40 % of the run: late in
              # the alpha01 runs the share within 0.05 swings by up to 30 points between
              # evaluations (planar_vips.md); the decay settled the same swings on gmm_rot
              Variant("alpha01_lrd", config=dict(flow_lr_decay=(3000.0, 2000.0, 0.1)),
                      hyper=dict(alpha_start=0.1, alpha_end=0.1)),
              # the surrogate's inputs normalised by the epoch's batch (mean ± 2 std onto ±1) instead
              # of the box: late in a run the policy spans ~1 % of the box, where a box-normalised
              # MLP fits none of the reward (planar_vips.md)
              Variant("alpha01_bn", config=dict(surrogate_inputs="batch"), hyper=dict(alpha_start=0.1, alpha_end=0.1)),
              Variant("alpha01_post_bn", config=dict(anneal_to_posterior=(2500.0, 1250.0), surrogate_inputs="batch"),
                      hyper=dict(alpha_start=0.1, alpha_end=0.1)),
              # the M-projection aimed at the σ-scaled I-projection's own target q̃^(1/(α s))
              Variant("alpha02_sw", config=dict(tempered_weights=True, scaled_weights=True),
                      hyper=dict(alpha_start=0.2, alpha_end=0.2))),
    epochs=5000, columns=_VIPS_COLUMNS)

EXPERIMENTS: dict[str, Experiment] = {
    "gmm": Experiment(
        "gmm, rq-spline flow, α 0.9 -> 0.5 over 4,000 epochs, I = 12, σ-scaling undone, then β = 5",
        "gmm", "coverage 1.0, precision >= 0.95 (tempered target)",
        config=_GMM, hyper=dict(alpha_start=0.9, alpha_end=0.5, decay_epochs=4000.0, beta=5.0),
        variants=_WEIGHTS + (_with(_TUNED, "tuned", hyper=dict(beta=20.0)),
                             _with(_TUNED, "tuned_lrdecay", config=_LR_DECAY, hyper=dict(beta=20.0)),
                             _with(_TUNED, "xl_lrdecay", flow=_XL, config=_LR_DECAY, hyper=dict(beta=20.0)),
                             # not yet run: which of the two changes of xl_lrdecay does the work,
                             # and a deeper decay (1e-3 -> 1e-5)
                             _with(_TUNED, "xl", flow=_XL, hyper=dict(beta=20.0)),
                             _with(_TUNED, "xl_lrdecay01", flow=_XL, config=dict(flow_lr_decay=(5000.0, 5000.0, 0.01)),
                                   hyper=dict(beta=20.0)),
                             # the gmm_surrogate / gmm_precision findings (CPU check): radius 0.01, surrogate 128x128
                             _with(_TUNED, "precise", config=_PRECISE, hyper=dict(beta=20.0, p_c=_R01)),
                             _with(_TUNED, "precise_lrdecay", config=dict(_PRECISE, **_LR_DECAY), hyper=dict(beta=20.0, p_c=_R01)),
                             _with(_TUNED, "xl_precise_lrdecay", flow=_XL, config=dict(_PRECISE, **_LR_DECAY),
                                   hyper=dict(beta=20.0, p_c=_R01)))),
    "sparse_gmm": Experiment(
        "sparse_gmm, rq-spline flow, α 1.0 -> 0.5 over 1,000 epochs, then β = 1",
        "sparse_gmm", "coverage 1.0, precision >= 0.5",
        config=_SPARSE, hyper=dict(alpha_start=1.0, alpha_end=0.5, decay_epochs=1000.0, beta=1.0),
        variants=_WEIGHTS + (_TUNED, _with(_TUNED, "tuned_lrdecay", config=_LR_DECAY),
                             _with(_TUNED, "xl_lrdecay", flow=_XL, config=_LR_DECAY),
                             _with(_TUNED, "precise", config=_PRECISE, hyper=dict(p_c=_R01)),
                             _with(_TUNED, "precise_lrdecay", config=dict(_PRECISE, **_LR_DECAY), hyper=dict(p_c=_R01)),
                             # sparse_big's β = 5 (higher precision on 3 of 4 CPU-check runs, one drop)
                             # with the decay that holds what the run has reached
                             _with(_TUNED, "beta5_lrdecay", config=_LR_DECAY, hyper=dict(beta=5.0)),
                             # beta5_lrdecay lost one mode's share on 1 of 4 seeds (H100): a larger β
                             # weighs the M-projection, whose weights pull a starved mode back, more
                             _with(_TUNED, "beta20_lrdecay", config=_LR_DECAY, hyper=dict(beta=20.0)))),
    "planar2": Experiment(
        "planar, 2 links, α 1.0 -> 0.5 over 2,000 epochs, I = 12, β = 1",
        "planar", "success within 0.05 of the exact tempered target's; each branch 40-60 %",
        target_kwargs=dict(n_links=2), config=_SPARSE,
        hyper=dict(alpha_start=1.0, alpha_end=0.5, decay_epochs=2000.0, beta=1.0),
        variants=_WEIGHTS + (_TUNED, _TEMPERED_BIG, _TEMPERED_BIG_LRDECAY,
                             # the branch shares drift seed by seed (0.35-0.55) under β = 1; a larger β
                             # weighs the M-projection's restoring pull on an under-weighted branch more
                             _with(_TEMPERED_BIG_LRDECAY, "beta5_lrdecay", hyper=dict(beta=5.0)),
                             _with(_TEMPERED_BIG_LRDECAY, "beta20_lrdecay", hyper=dict(beta=20.0)),
                             # measured (H100): β = 5 / 20 lower the success rate; under β = 1 the entropy
                             # falls from the target's -0.23 nats at epoch 2,000 (β switching on) to -2..-3
                             # by 10,000, the M-projection fitting the buffer's few points; so the
                             # I-projection alone, with and without the decay
                             _PLANAR_BETA0, _with(_PLANAR_BETA0, "beta0_lrdecay", config=_LR_DECAY)),
        columns=_PLANAR_COLUMNS + ("branch_share_pos",)),
    "planar7": _PLANAR7,
    "planar_vips": _VIPS,
    "planar_vips_one": dataclasses.replace(
        _VIPS, description=_VIPS.description.replace("four goals", "one goal (7, 0)"),
        target_kwargs=dict(n_links=10, goals="one")),
    # the stretch: 20 unit links, the same goals and settings (no stored reference: MMD² is NaN)
    "planar_vips20": dataclasses.replace(
        _VIPS, description=_VIPS.description.replace("10 unit links", "20 unit links"),
        target_kwargs=dict(n_links=20, goals="four")),
    "planar_vips20_one": dataclasses.replace(
        _VIPS, description=_VIPS.description.replace("10 unit links, four goals", "20 unit links, one goal (7, 0)"),
        target_kwargs=dict(n_links=20, goals="one")),
    "planar7_noprior": dataclasses.replace(
        _PLANAR7,
        description="planar, 7 links without the prior (the informative 7-D case: the exact target's rate "
        "is 0.54 at α = 0.5; with the prior it is 4e-6, benchmarks/planar_mcmc.md), settings of planar7",
        target_kwargs=dict(n_links=7, prior=False)),
    "gmm40": Experiment(
        "gmm40 on [-50, 50]², rq-spline flow (6 layers, 16 bins): Algorithm 1 (α 2.0 -> 1.0 over "
        "2,000 epochs, β = 1) vs plain reverse KL (α = 1, exact target gradient, same pre-training)",
        "gmm40", "coverage and EMC above the exact-gradient reverse-KL baseline",
        flow=dict(_SPLINE, num_layers=6, num_bins=16), config=_SPARSE,
        hyper=dict(alpha_start=2.0, alpha_end=1.0, decay_epochs=2000.0, beta=1.0),
        variants=(Variant("method"),
                  Variant("reverse_kl_exact_grad", config=dict(exact_reward_gradient=True),
                          hyper=dict(alpha_start=1.0, alpha_end=1.0, decay_epochs=0.0, beta=0.0)))),
    # The thesis's sweeps, with its settings: gmm with the I-projection only (β = 0) and
    # the scaling undone (§6.1); sparse_gmm with the M-projection (§6.2).
    "entropy_speed": Experiment(
        "gmm, I-projection only: α 0.9 -> 0.5 over 8,000 / 4,000 / 2,000 of 10,000 epochs, I = 12",
        "gmm", "thesis: slow keeps all modes, fast collapses onto some (Figs 6.1, 6.3)",
        config=_GMM, hyper=dict(alpha_start=0.9, alpha_end=0.5, beta=0.0),
        axes=dict(decay_epochs=[8000.0, 4000.0, 2000.0]), seeds=(0, 1), variants=_SCALING),
    "inner_iters": Experiment(
        "gmm, I-projection only: surrogate steps per epoch I = 3 / 6 / 12 / 24 (one program, traced I), "
        "α 0.9 -> 0.5 over 8,000 epochs",
        "gmm", "thesis: too few or too many inner steps lose modes (Figs 6.2, 6.4)",
        config=dict(_GMM, inner_iters=24), hyper=dict(alpha_start=0.9, alpha_end=0.5, decay_epochs=8000.0, beta=0.0),
        axes=dict(inner_iters=[3.0, 6.0, 12.0, 24.0]), seeds=(0, 1), variants=_SCALING),
    "beta": Experiment(
        "sparse_gmm: M-projection weight β = 0.5 / 1 / 10 / 20 after α 1.0 -> 0.5 over 1,000 epochs",
        "sparse_gmm", "thesis: small β spreads, large β cannot sharpen; β = 1 best (Fig. 6.8)",
        config=_SPARSE, hyper=dict(alpha_start=1.0, alpha_end=0.5, decay_epochs=1000.0),
        axes=dict(beta=[0.5, 1.0, 10.0, 20.0]), seeds=(0, 1)),
    "fresh_inner": Experiment(
        "gmm (settings of the gmm group): one batch per epoch reused for the I steps (METHOD §3 "
        "step 3) vs a fresh batch of N per inner step, as the thesis (I x N evaluations), vs fresh "
        "batches of N / I (the same N evaluations per epoch)",
        "gmm", "reuse no worse than fresh (METHOD allows reuse only then)",
        config=_GMM, hyper=dict(alpha_start=0.9, alpha_end=0.5, decay_epochs=4000.0, beta=5.0),
        variants=(Variant("reuse"), Variant("fresh", config=dict(fresh_inner_samples=True)),
                  Variant("fresh_equal_evaluations", config=dict(fresh_inner_samples=True), split_batch=True)),
        seeds=(0, 1), columns=("coverage", "coverage_of_hits", "precision", "emc", "mmd2", "surrogate_mse")),
}

# The result groups; ``--experiments=all`` runs these.
RESULT_GROUPS = tuple(EXPERIMENTS)

# Tuning runs (``--experiments=tuning``): what stands between the gmm / sparse_gmm groups
# and their goals, each one program per variant at the same settings otherwise.
TUNING: dict[str, Experiment] = {
    "collapse": Experiment(
        "gmm, I-projection only (β = 0), α 0.9 -> 0.5 over 4,000 epochs: the exact reward gradient "
        "(no surrogate) vs the surrogate with σ undone",
        "gmm", "does the I-projection alone keep the six modes (thesis Figs 6.1, 6.3)?",
        config=_GMM, hyper=dict(alpha_start=0.9, alpha_end=0.5, decay_epochs=4000.0, beta=0.0),
        variants=(Variant("exact_gradient", config=dict(exact_reward_gradient=True)), Variant("surrogate")),
        seeds=(0, 1)),
    "collapse_lr": Experiment(
        "the exact-gradient run of `collapse` at flow lr 1e-4 / 3e-4, with and without clipping the "
        "flow gradient to global norm 1",
        "gmm", "is the collapse an optimiser artefact?",
        config=dict(_GMM, exact_reward_gradient=True),
        hyper=dict(alpha_start=0.9, alpha_end=0.5, decay_epochs=4000.0, beta=0.0),
        axes=dict(flow_lr=[1e-4, 3e-4]),
        variants=(Variant("noclip"), Variant("clip1", config=dict(flow_grad_clip=1.0))), seeds=(0, 1)),
    "gmm_buffer": Experiment(
        "the gmm group with tempered weights: β 5 / 20 x duplicate radius 0.05 / 0.02, σ undone / kept",
        "gmm", "precision", config=dict(_GMM, tempered_weights=True),
        hyper=dict(alpha_start=0.9, alpha_end=0.5, decay_epochs=4000.0, beta=5.0),
        axes=dict(beta=[5.0, 20.0], p_c=[_R05, _R02]),
        variants=(Variant("sigma_undone"), Variant("sigma_kept", config=dict(unscale=False))), seeds=(0, 1)),
    "gmm_capacity": Experiment(
        "the gmm group with tempered weights: rq-spline 8 layers / 16 bins and 4 layers / 32 bins "
        "(the group's flow: 4 layers / 8 bins)",
        "gmm", "precision", config=dict(_GMM, tempered_weights=True),
        hyper=dict(alpha_start=0.9, alpha_end=0.5, decay_epochs=4000.0, beta=5.0),
        variants=(Variant("L8_K16", flow=dict(num_layers=8, num_bins=16)), Variant("L4_K32", flow=dict(num_bins=32))),
        seeds=(0, 1)),
    "gmm_big": Experiment(
        "the gmm group with tempered weights, rq-spline 8 layers / 16 bins, duplicate radius 0.02: β 5 / 20",
        "gmm", "precision", flow=dict(_SPLINE, **_BIG), config=dict(_GMM, tempered_weights=True),
        hyper=dict(alpha_start=0.9, alpha_end=0.5, decay_epochs=4000.0, beta=5.0),
        zipped=[dict(beta=5.0, p_c=_R02), dict(beta=20.0, p_c=_R02)], seeds=(0, 1)),
    "sparse_scaling": Experiment(
        "the sparse_gmm group with tempered weights: σ undone vs kept, β 1 / 5",
        "sparse_gmm", "precision", config=dict(_SPARSE, tempered_weights=True),
        hyper=dict(alpha_start=1.0, alpha_end=0.5, decay_epochs=1000.0, beta=1.0),
        axes=dict(beta=[1.0, 5.0]),
        variants=(Variant("sigma_undone", config=dict(unscale=True)), Variant("sigma_kept")), seeds=(0, 1)),
    "sparse_big": Experiment(
        "the sparse_gmm group with tempered weights, rq-spline 8 layers / 16 bins, duplicate radius 0.02: "
        "β 1 / 5, buffer 256 / 1,024",
        "sparse_gmm", "precision", flow=dict(_SPLINE, **_BIG), config=dict(_SPARSE, tempered_weights=True),
        hyper=dict(alpha_start=1.0, alpha_end=0.5, decay_epochs=1000.0, beta=1.0, p_c=_R02),
        axes=dict(beta=[1.0, 5.0]),
        variants=(Variant("buffer256"), Variant("buffer1024", config=dict(buffer_size=1024))), seeds=(0, 1)),
    "gmm_surrogate": Experiment(
        "the gmm group's tuned_lrdecay (tempered weights, rq-spline 8 layers / 16 bins, β = 20, flow lr "
        "decay): surrogate MLP 64x64 / 128x128 x duplicate radius 0.02 / 0.01",
        "gmm", "precision", flow=dict(_SPLINE, **_BIG), config=dict(_GMM, tempered_weights=True, **_LR_DECAY),
        hyper=dict(alpha_start=0.9, alpha_end=0.5, decay_epochs=4000.0, beta=20.0),
        zipped=[dict(p_c=_R02), dict(p_c=_R01)],
        variants=(Variant("mlp64"), Variant("mlp128", config=dict(surrogate_hidden=(128, 128)))), seeds=(0, 1)),
    "gmm_precision": Experiment(
        "gmm with tempered weights, β = 20, surrogate 128x128, duplicate radius 0.01: rq-spline 8 layers / "
        "16 bins with and without the flow lr decay, and the xl flow (12 layers, width 128) with it",
        "gmm", "precision", flow=dict(_SPLINE, **_BIG), config=dict(_GMM, tempered_weights=True, **_PRECISE),
        hyper=dict(alpha_start=0.9, alpha_end=0.5, decay_epochs=4000.0, beta=20.0, p_c=_R01),
        variants=(Variant("L8_decay", config=_LR_DECAY), Variant("L8_nodecay"),
                  Variant("xl_decay", flow=_XL, config=_LR_DECAY)), seeds=(0, 1)),
}
EXPERIMENTS.update(TUNING)

_EPOCH_FIELDS = ("decay_epochs",)


def _scaled(values: Mapping[str, Any], scale: float) -> dict:
    return {k: (float(round(v * scale)) if k in _EPOCH_FIELDS else v) for k, v in values.items()}


def _finite_mean(values: np.ndarray) -> float:
    """The mean of the finite values (NaN, without numpy's empty-slice warning, when there are none)."""
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


# TrainConfig's schedule options: the positions of their (start, length) epoch counts, which scale
# with --time_scale as the run's epochs do (the other entries, a factor or T0, do not)
_SCHEDULE_EPOCHS = {"flow_lr_decay": (0, 1), "reward_temperature": (1, 2), "anneal_to_posterior": (0, 1)}


def build_program(exp: Experiment, variant: Variant, *, batch: int, seeds: Sequence[int], time_scale: float,
                  pretrain_steps: Optional[int] = None):
    """The pieces of one program: target, flow, TrainConfig, base Hyper and the grid (seeds x swept)."""
    target = envs.make_target(exp.target, **exp.target_kwargs)
    flow_kw = dict(exp.flow, **variant.flow)
    kind = flow_kw.pop("kind")
    flow = make_flow(kind, target.dim, box=(target.low, target.high), **flow_kw)
    overrides = dict(batch_size=batch)
    if pretrain_steps is not None:
        overrides["pretrain_steps"] = pretrain_steps
    settings = {**exp.config, **overrides, **variant.config}
    for name, (i_start, i_length) in _SCHEDULE_EPOCHS.items():
        if settings.get(name) is not None:
            v = list(settings[name])
            v[i_start] = float(round(v[i_start] * time_scale))
            v[i_length] = max(1.0, float(round(v[i_length] * time_scale)))
            settings[name] = tuple(v)
    if variant.split_batch:
        settings.update(batch_size=max(1, batch // settings["inner_iters"]), loss_batch_size=batch)
    config = TrainConfig(**settings)
    base = default_hyper(**_scaled(dict(exp.hyper, **variant.hyper), time_scale))
    axes = {k: [(_scaled({k: v}, time_scale)[k]) for v in vs] for k, vs in exp.axes.items()}
    zipped = [_scaled(z, time_scale) for z in exp.zipped] if exp.zipped else None
    grid = sweep_lib.make_grid(base, seeds, axes, zipped=zipped)
    return target, flow, config, base, grid


def run_program(exp: Experiment, variant: Variant, *, epochs: int, batch: int, seeds: Sequence[int],
                time_scale: float, eval_every: int, eval_samples: int, pretrain_steps: Optional[int] = None,
                log=print) -> dict:
    """Trains one vmapped grid and returns its rows, curves and timings."""
    target, flow, config, base, grid = build_program(exp, variant, batch=batch, seeds=seeds, time_scale=time_scale,
                                                     pretrain_steps=pretrain_steps)
    trainer = make_trainer(flow, target, config)
    runner = sweep_lib.make_grid_runner(trainer)
    keys, hypers, n = runner.prepare(grid.keys(), grid.hypers)
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 12345))(keys)

    t0 = time.perf_counter()
    states = jax.block_until_ready(runner.init(keys, hypers))
    t_init = time.perf_counter() - t0
    curves, t_train, t_first = [], 0.0, None
    for size, done in chunks(epochs, eval_every):
        t1 = time.perf_counter()
        states, metrics = runner.run_chunk(states, size)
        states = jax.block_until_ready(states)
        dt = time.perf_counter() - t1
        t_first = dt if t_first is None else t_first
        t_train += dt
        ev = jax.device_get(runner.evaluate(states, eval_keys, eval_samples))
        means = {k: np.asarray(v)[:n].mean(axis=1) for k, v in jax.device_get(metrics).items()}
        point = {k: np.asarray(v, np.float64)[:n].tolist() for k, v in ev.items()}  # assignment_counts: (n, K)
        point.update({f"train_{k}": [float(x) for x in v] for k, v in means.items()
                      if k in ("reward_mean", "sigma", "surrogate_mse", "entropy", "loss")})
        point["epoch"] = done
        curves.append(point)
        log(f"  [{variant.name}] epoch {done}/{epochs} ({t_train:.0f} s): " + " ".join(
            f"{c}={_finite_mean(np.asarray(ev[c])[:n]):.3g}" for c in exp.columns if c in ev))
    final = curves[-1]
    evaluations = np.asarray(jax.device_get(states.num_evaluations))[:n]
    rows = []
    for g, label in enumerate(grid.labels):
        row = dict(variant=variant.name, **label, reward_evaluations=int(evaluations[g]))
        row.update({k: final[k][g] for k in final if k != "epoch" and not k.startswith("train_")})
        row["epoch"] = final["epoch"]
        rows.append(row)
    return dict(variant=variant.name, rows=rows, curves=curves, init_s=round(t_init, 2),
                train_s=round(t_train, 2), first_chunk_s=round(t_first or 0.0, 2),
                num_configs=grid.size, flow=dict(exp.flow, **variant.flow),
                config=dataclasses.asdict(config), hyper_base={k: float(v) for k, v in base._asdict().items()})


def _table(exp: Experiment, rows: Sequence[dict]) -> str:
    swept = [k for k in rows[0] if k in exp.axes or (exp.zipped and any(k in z for z in exp.zipped))]
    cols = ["variant", "seed", *swept, *[c for c in exp.columns if c in rows[0]], "reward_mean", "entropy"]
    # p_c values of different radii agree in their first digits (0.3989 vs 0.3988): show ρ
    names = ["radius" if c == "p_c" else c for c in cols]
    lines = ["| " + " | ".join(names) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        r = dict(r, p_c=float(radius_from_pc(r["p_c"]))) if "p_c" in swept else r
        cells = [f"{r[c]:.3g}" if isinstance(r.get(c), float) else str(r.get(c, "")) for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_group(name: str, *, time_scale: float, batch: int, seeds: Optional[Sequence[int]], eval_every: int,
              eval_samples: int, out_dir: str, pretrain_steps: Optional[int] = None,
              variants: Optional[Sequence[str]] = None, log=print) -> dict:
    exp = EXPERIMENTS[name]
    chosen = [v for v in exp.variants if variants is None or v.name in variants]
    epochs = max(1, int(round(exp.epochs * time_scale)))
    seeds = tuple(seeds) if seeds else tuple(exp.seeds)
    eval_every = max(1, min(eval_every, epochs))
    log(f"## {name}: {exp.description}\n   goal: {exp.goal}\n   budget: {epochs} epochs x {batch} samples, "
        f"seeds {list(seeds)}, time_scale {time_scale:g}")
    t0 = time.perf_counter()
    programs = [run_program(exp, v, epochs=epochs, batch=batch, seeds=seeds, time_scale=time_scale,
                            eval_every=eval_every, eval_samples=eval_samples, pretrain_steps=pretrain_steps,
                            log=log) for v in chosen]
    rows = [r for p in programs for r in p["rows"]]
    result = dict(group=name, description=exp.description, goal=exp.goal, epochs=epochs, batch=batch,
                  time_scale=time_scale, seeds=list(seeds), eval_samples=eval_samples,
                  wall_s=round(time.perf_counter() - t0, 1), device=str(jax.devices()[0].device_kind),
                  num_devices=jax.device_count(), backend=jax.default_backend(), host=platform.node(),
                  jax=jax.__version__, programs=programs, rows=rows)
    os.makedirs(out_dir, exist_ok=True)
    # a run of chosen variants gets its own file, so it never replaces the whole group's
    stem = name if variants is None else f"{name}-{'-'.join(v.name for v in chosen)}"
    result["file"] = f"{stem}.json"
    write_json(os.path.join(out_dir, result["file"]), result, indent=1)
    log(_table(exp, rows))
    log(f"   wall {result['wall_s']} s on {result['num_devices']} x {result['device']} "
        + ", ".join(f"{p['variant']}: init {p['init_s']} s, train {p['train_s']} s" for p in programs) + "\n")
    return result


flags.DEFINE_string("experiments", "gmm", f"comma-separated groups, 'all' (the result groups: {', '.join(RESULT_GROUPS)}) "
                    f"or 'tuning' ({', '.join(TUNING)})")
flags.DEFINE_float("time_scale", None, "multiplies every epoch count (epochs, decay lengths); default 1 (quick 0.1)")
flags.DEFINE_integer("batch", None, "samples per epoch N (default 2000, quick 500)")
flags.DEFINE_string("seeds", None, "comma-separated seeds (default: the group's; quick 0,1)")
flags.DEFINE_integer("eval_every", None, "epochs between yardstick evaluations (default 1000, quick 250)")
flags.DEFINE_integer("eval_samples", None, "policy samples per evaluation (default 10000, quick 2000)")
flags.DEFINE_integer("pretrain_steps", None, "steps of pre-training to the uniform (default 2000, quick 500)")
flags.DEFINE_boolean("quick", False, "CPU check: time_scale 0.1, batch 500, seeds 0,1, eval 2000 samples, "
                     "500 pre-training steps")
flags.DEFINE_string("variants", None, "comma-separated variants to run (default: each group's all); a group "
                    "with none of them is skipped")
flags.DEFINE_string("out_dir", "benchmarks/results", "where <group>.json go")


def main(argv) -> int:
    if len(argv) > 1:
        print(f"results_analytic.py: error: unexpected arguments {argv[1:]}", file=sys.stderr)
        return 2
    named = {"all": RESULT_GROUPS, "tuning": tuple(TUNING)}
    names = [n for s in FLAGS.experiments.split(",") if s.strip() for n in named.get(s.strip(), (s.strip(),))]
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown or not names:
        print(f"results_analytic.py: error: unknown group(s) {unknown}; choose from {', '.join(EXPERIMENTS)}, all or tuning",
              file=sys.stderr)
        return 2
    quick = FLAGS.quick
    time_scale = FLAGS.time_scale if FLAGS.time_scale is not None else (0.1 if quick else 1.0)
    batch = FLAGS.batch if FLAGS.batch is not None else (500 if quick else 2000)
    if not time_scale > 0 or batch < 1:
        print(f"results_analytic.py: error: need time_scale > 0 and batch >= 1, got {time_scale}, {batch}",
              file=sys.stderr)
        return 2
    try:
        seeds = [int(s) for s in FLAGS.seeds.split(",")] if FLAGS.seeds else ([0, 1] if quick else None)
    except ValueError:
        print(f"results_analytic.py: error: --seeds must be integers, got {FLAGS.seeds!r}", file=sys.stderr)
        return 2
    eval_every = FLAGS.eval_every if FLAGS.eval_every is not None else (250 if quick else 1000)
    eval_samples = FLAGS.eval_samples if FLAGS.eval_samples is not None else (2000 if quick else 10000)
    if eval_every < 1 or eval_samples < 1 or (FLAGS.pretrain_steps is not None and FLAGS.pretrain_steps < 0):
        print(f"results_analytic.py: error: need eval_every >= 1, eval_samples >= 1 and pretrain_steps >= 0, got "
              f"{eval_every}, {eval_samples}, {FLAGS.pretrain_steps}", file=sys.stderr)
        return 2
    pretrain_steps = FLAGS.pretrain_steps if FLAGS.pretrain_steps is not None else (500 if quick else None)
    variants = [v.strip() for v in FLAGS.variants.split(",") if v.strip()] if FLAGS.variants else None
    if variants is not None:
        known = {v.name for n in names for v in EXPERIMENTS[n].variants}
        if not variants or set(variants) - known:
            print(f"results_analytic.py: error: unknown variant(s) {sorted(set(variants) - known)}; the chosen "
                  f"groups have {', '.join(sorted(known))}", file=sys.stderr)
            return 2
        names = [n for n in names if any(v.name in variants for v in EXPERIMENTS[n].variants)]
    for name in names:
        run_group(name, time_scale=time_scale, batch=batch, seeds=seeds, eval_every=eval_every,
                  eval_samples=eval_samples, out_dir=FLAGS.out_dir, pretrain_steps=pretrain_steps,
                  variants=variants)
    return 0


if __name__ == "__main__":
    app.run(main)
