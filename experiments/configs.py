"""Run configurations of the experiment scripts: validation, flags, building, presets.

A :class:`RunConfig` is the complete, JSON-serialisable description of one training
run: target, flow, the static settings of ``flowps_jax.train.TrainConfig``, the traced
hyperparameters of ``Hyper``, the seed, and the run control (epochs, chunking,
checkpoints). It is stored with every checkpoint, so a run (or a shipped policy) can be
rebuilt from its work directory alone. Two runs are "the same configuration" when they
agree on every field except the run control (:data:`RUN_CONTROL`): rerunning on a work
directory with more ``--epochs`` extends the run, anything else is a different run.

The absl flags of ``experiments/train.py`` and ``experiments/sweep.py`` are generated from
the fields of RunConfig (:func:`define_flags`), so flag names are field names:
``--target --flow --epochs --batch --inner_iters --beta --seed`` and so on.

RunConfig's own defaults are the plain settings (METHOD's importance weights, a 4-layer
flow, β = 1) that the thesis presets and the benchmarks build on. :data:`MAIN_JOB` holds
where the README's main job departs from them; they are the flag defaults of
``experiments/train.py``, so ``python -m experiments.train`` alone is a short CPU run on
``gmm`` (under 5 minutes on 2 cores).
"""

from __future__ import annotations

import ast
import dataclasses
import json
from types import MappingProxyType
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

__all__ = [
    "ConfigError",
    "RunConfig",
    "RUN_CONTROL",
    "HYPER_FIELDS",
    "MAIN_JOB",
    "main_job",
    "validate",
    "from_dict",
    "saved_identity",
    "define_flags",
    "from_flags",
    "parse_kwargs",
    "Built",
    "build",
    "Preset",
    "PRESETS",
]


class ConfigError(ValueError):
    """A configuration error: the message is one line naming the bad value."""


#: The RunConfig fields that are traced hyperparameters (``flowps_jax.train.Hyper``): the
#: fields a grid may vary (besides Hyper.inner_iters, traced up to the static --inner_iters).
HYPER_FIELDS = ("alpha_start", "alpha_end", "decay_epochs", "beta", "p_c", "flow_lr", "surrogate_lr")

RUN_CONTROL = ("epochs", "chunk", "checkpoint_every", "keep_checkpoints", "eval_samples", "plot_samples")


def pc_of_radius(radius: float) -> float:
    """p_c = phi(radius): duplicates closer than ``radius`` in the box normalised to [-1, 1]^D."""
    return float(np.exp(-0.5 * radius**2) / np.sqrt(2.0 * np.pi))


_PC_DEFAULT = pc_of_radius(0.05)


def _f(default, help_text, kind=None):
    return dataclasses.field(default=default, metadata={"help": help_text, "kind": kind})


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """One training run. Field docs are the flag help texts (``metadata['help']``)."""

    # target
    target: str = _f("gmm", "target name: gmm, sparse_gmm, gmm40, planar, planar_vips, gmm_rot (contextual), grasp3, grasp7, grasp7_pose, grasp3_pose (contextual)")
    target_kwargs: Any = _f((), "target factory arguments as key=value pairs, e.g. n_links=7,prior=True",
                            "kwargs")
    box_low: Any = _f(None, "lower corner of the flow's box, one value per dimension (default: the target's)",
                      "floats")
    box_high: Any = _f(None, "upper corner of the flow's box, one value per dimension (default: the target's)",
                       "floats")
    # flow
    flow: str = _f("rq_spline", "flow kind: affine, linear_spline, quadratic_spline, rq_spline")
    num_layers: int = _f(4, "coupling layers of the flow (thesis: 10)")
    hidden: int = _f(64, "hidden width of the coupling conditioners")
    depth: int = _f(2, "hidden layers of the coupling conditioners")
    num_bins: int = _f(8, "spline bins")
    bound: float = _f(10.0, "spline interval [-bound, bound], mapped onto the box")
    flow_seed: int = _f(0, "seed of the flow's fixed permutations (static; not swept)")
    context_encoding: int = _f(0, "contextual targets: Fourier frequencies K of the context features the flow's "
                                  "conditioners see, [e, sin(pi k e), cos(pi k e)], k = 1..K (0: e itself)")
    surrogate_context_encoding: int = _f(0, "contextual targets: Fourier frequencies K of the context features the "
                                            "surrogate sees (0: the features themselves)")
    # static algorithm settings (TrainConfig)
    batch: int = _f(2000, "samples (reward evaluations) per epoch, N")
    inner_iters: int = _f(12, "surrogate steps per epoch, I")
    flow_steps: int = _f(1, "flow Adam steps per epoch on the epoch's surrogate and buffer, K (thesis: 1)")
    weight_groups: int = _f(0, "importance weights normalised within K k-means groups of the buffer, each "
                               "group 1/K of the M-projection (0: METHOD's, over the whole buffer)")
    weight_group_elite: int = _f(0, "with --weight_groups: group only the buffer's E best entries, the "
                                    "rest weight 0 (0: the whole buffer)")
    reward_floor_quantile: float = _f(0.0, "floor the batch's rewards at this quantile before the σ-scaling and "
                                           "the surrogate fit (0: off; the buffer keeps raw rewards)")
    action_noise: float = _f(0.0, "execution noise in training: each sample's reward is that of the sample moved "
                                  "by Gaussian noise of this share of the box width per dimension (0: off)")
    fresh_inner_samples: bool = _f(False, "thesis variant: a fresh batch for every inner step")
    buffer_size: int = _f(256, "replay buffer size M")
    surrogate_hidden: Any = _f((64, 64), "hidden widths of the surrogate MLP", "ints")
    surrogate_inputs: str = _f("box", "the surrogate's input normalisation: box (the box onto [-1, 1]) or batch "
                               "(each epoch's batch, its mean +- 2 std onto +-1)")
    unscale: bool = _f(False, "use sigma * f in the loss (non-sparse targets, thesis 6.1)")
    tempered_weights: bool = _f(False, "importance weights q~^(1/alpha)/p instead of METHOD's q~/p (the "
                                "M-projection then aims at the I-projection's tempered target)")
    scaled_weights: bool = _f(False, "the importance weights' temperature times the batch's sigma-scale s (with "
                              "--tempered_weights and the scaling kept: the sigma-scaled loss's own target)")
    flow_lr_decay: Any = _f(None, "start,length,factor: the flow's learning rate falls exponentially to "
                            "flow_lr*factor between epochs start and start+length (default: constant)", "floats")
    reward_temperature: Any = _f(None, "T0,start,length: the reward temperature of the loss falls geometrically "
                                 "from T0 to 1 between epochs start and start+length (default: 1)", "floats")
    anneal_to_posterior: Any = _f(None, "start,length: with the sigma-scaling kept, the loss's temperature "
                                  "alpha*s falls geometrically to 1 between epochs start and start+length, so that "
                                  "from then on the run aims at q~ itself at any alpha (default: off)", "floats")
    pretrain_steps: int = _f(500, "maximum-likelihood steps fitting the flow to the uniform on the box (0: none)")
    actions_per_context: int = _f(1, "contextual targets: actions drawn per context each epoch (batch/actions contexts)")
    m_projection_from_start: bool = _f(False, "the M-projection weight beta from the first epoch (default: 0 until "
                                       "alpha's decay ends)")
    beta_ramp: Any = _f(None, "f0,length: the M-projection weight rises geometrically from f0*beta to beta over "
                        "that many epochs once it switches on (default: beta at once)", "floats")
    context_curriculum: Any = _f(None, "w0,epochs: contextual targets: training contexts c' - (1-w)(c' - a), c' ~ rho, "
                                 "a the target's context_anchor, w rising linearly from w0 to 1 over that many "
                                 "epochs (default: c ~ rho throughout)", "floats")
    # traced hyperparameters (Hyper)
    alpha_start: float = _f(0.9, "entropy weight at epoch 0")
    alpha_end: float = _f(0.5, "entropy weight after the decay")
    decay_epochs: float = _f(1500.0, "epochs over which alpha falls (beta is 0 until then)")
    beta: float = _f(1.0, "M-projection weight after the decay")
    p_c: float = _f(_PC_DEFAULT, "duplicate-filter kernel level phi(radius), in (0, 1/sqrt(2 pi)): 0.398444 is "
                    "radius 0.05, 0.398922 radius 0.01")
    flow_lr: float = _f(1e-3, "Adam learning rate of the flow")
    surrogate_lr: float = _f(1e-3, "Adam learning rate of the surrogate")
    seed: int = _f(0, "seed of the run")
    # run control (not part of a run's identity)
    epochs: int = _f(2500, "epochs to train (a rerun with more extends the run)")
    chunk: int = _f(50, "epochs per jitted chunk (progress, metrics.jsonl)")
    checkpoint_every: int = _f(500, "epochs between checkpoints")
    keep_checkpoints: int = _f(3, "checkpoints kept")
    eval_samples: int = _f(2000, "policy samples for the final yardsticks")
    plot_samples: int = _f(2000, "policy samples for the figure")

    def identity(self) -> dict:
        """The fields that make two runs the same configuration."""
        return {k: v for k, v in self.to_dict().items() if k not in RUN_CONTROL}

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["target_kwargs"] = dict(self.target_kwargs)
        return json.loads(json.dumps(d))

    def replace(self, **kw) -> "RunConfig":
        return dataclasses.replace(self, **kw)


# The README main job: RunConfig's plain settings changed where the analytic results support it
# (benchmarks/results_analytic.md). Its flow, weights and buffer are the gmm group's `precise`
# variant: an rq-spline of 8 layers / 16 bins (gmm_capacity: precision 0.81-0.83 against
# 0.67-0.70 for 4 layers / 8 bins), tempered importance weights and β = 20 (gmm_buffer, gmm_big),
# duplicate radius 0.01 and a 128x128 surrogate (gmm_surrogate: 0.92-0.93), σ undone in the loss
# as in the thesis's gmm runs (§6.1), the flow's learning rate constant (gmm_precision: at this
# budget the decay costs precision). Its budget is that of the CPU check, where these settings
# reached coverage 1.0 with precision 0.955 and 0.925 (seeds 0, 1): 1,000 epochs of 500 samples,
# α 0.9 -> 0.5 over the first 400. Measured on the 2-core CPU (6 seeds): coverage 1.0 by METHOD §6
# (every mode >= 0.115 of all samples) with precision 0.91-0.96 on five seeds; on the sixth a spike
# of the loss in epochs 900-950 ended it at coverage 0.17, precision 0.39. The decay over epochs 500-1,000
# to 1/20 kept that seed (0.90) but cost precision on two others (0.92 and 0.88 instead of 0.95, 0.91).
MAIN_JOB: Mapping[str, Any] = MappingProxyType(dict(
    num_layers=8, num_bins=16, surrogate_hidden=(128, 128), unscale=True, tempered_weights=True,
    beta=20.0, p_c=pc_of_radius(0.01), batch=500, decay_epochs=400.0, epochs=1000))

_POSITIVE = ("num_layers", "hidden", "depth", "num_bins", "batch", "inner_iters", "flow_steps", "buffer_size",
             "actions_per_context", "epochs",
             "chunk", "checkpoint_every", "keep_checkpoints", "eval_samples", "plot_samples")
_NON_NEGATIVE = ("pretrain_steps", "weight_groups", "weight_group_elite", "context_encoding",
                 "surrogate_context_encoding")


def main_job(**overrides) -> RunConfig:
    """The validated RunConfig of the README main job (:data:`MAIN_JOB`), with ``overrides``."""
    return validate(RunConfig(**{**MAIN_JOB, **overrides}))


def _kwargs(value) -> tuple:
    if isinstance(value, Mapping):
        items = value.items()
    else:
        items = value
    return tuple(sorted((str(k), v) for k, v in items))


def validate(cfg: RunConfig) -> RunConfig:
    """Checks every field that can be checked without building; returns a normalised copy.

    Raises ConfigError (one line, naming the field and value).
    """
    from envs import TARGET_NAMES
    from flowps_jax.flows import FLOW_KINDS
    from flowps_jax.train import (check_anneal_to_posterior, check_beta_ramp, check_context_curriculum,
                                  check_flow_lr_decay, check_hyper, check_reward_temperature)

    if cfg.target not in TARGET_NAMES:
        raise ConfigError(f"unknown target {cfg.target!r}; choose one of {', '.join(TARGET_NAMES)}")
    if cfg.flow not in FLOW_KINDS:
        raise ConfigError(f"unknown flow {cfg.flow!r}; choose one of {', '.join(FLOW_KINDS)}")
    for name in _POSITIVE:
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ConfigError(f"--{name} must be a positive integer, got {v!r}")
    for name in _NON_NEGATIVE:
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ConfigError(f"--{name} must be an integer >= 0, got {v!r}")
    q = cfg.reward_floor_quantile
    if isinstance(q, bool) or not isinstance(q, (int, float, np.floating)) or not 0 <= q < 1:
        raise ConfigError(f"--reward_floor_quantile must be in [0, 1) (0: off), got {q!r}")
    if cfg.weight_group_elite and not cfg.weight_groups:
        raise ConfigError("--weight_group_elite needs --weight_groups >= 1")
    eta = cfg.action_noise
    if isinstance(eta, bool) or not isinstance(eta, (int, float, np.floating)) or not (np.isfinite(eta) and eta >= 0):
        raise ConfigError(f"--action_noise must be a finite number >= 0 (0: off), got {eta!r}")
    if cfg.surrogate_inputs not in ("box", "batch"):
        raise ConfigError(f"--surrogate_inputs must be box or batch, got {cfg.surrogate_inputs!r}")
    hidden = tuple(cfg.surrogate_hidden)
    if not hidden or not all(isinstance(h, (int, np.integer)) and not isinstance(h, bool) and h >= 1
                             for h in hidden):
        raise ConfigError(f"--surrogate_hidden must be positive integers, got {cfg.surrogate_hidden!r}")
    if not (np.isfinite(cfg.bound) and cfg.bound > 0):
        raise ConfigError(f"--bound must be a positive number, got {cfg.bound!r}")
    hyper_fields = {name: getattr(cfg, name) for name in HYPER_FIELDS}
    for name, v in hyper_fields.items():
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ConfigError(f"--{name} must be a number, got {v!r}")
    try:
        check_hyper(hyper_fields, prefix="--")  # the ranges of train.HYPER_RULES, as for every grid
    except ValueError as err:
        raise ConfigError(str(err)) from None
    try:
        decay = check_flow_lr_decay(cfg.flow_lr_decay)
    except ValueError:
        raise ConfigError("--flow_lr_decay must be start,length,factor with start >= 0, length > 0 and "
                          f"factor in (0, 1], got {cfg.flow_lr_decay!r}") from None
    try:
        temperature = check_reward_temperature(cfg.reward_temperature)
    except ValueError:
        raise ConfigError("--reward_temperature must be T0,start,length with T0 >= 1, start >= 0 and "
                          f"length > 0, got {cfg.reward_temperature!r}") from None
    try:
        ramp = check_beta_ramp(cfg.beta_ramp)
    except ValueError:
        raise ConfigError("--beta_ramp must be f0,length with f0 in (0, 1] and length > 0, "
                          f"got {cfg.beta_ramp!r}") from None
    try:
        curriculum = check_context_curriculum(cfg.context_curriculum)
    except ValueError:
        raise ConfigError("--context_curriculum must be w0,epochs with w0 in [0, 1] and epochs > 0, "
                          f"got {cfg.context_curriculum!r}") from None
    try:
        anneal = check_anneal_to_posterior(cfg.anneal_to_posterior)
    except ValueError:
        raise ConfigError("--anneal_to_posterior must be start,length with start >= 0 and length > 0, "
                          f"got {cfg.anneal_to_posterior!r}") from None
    if anneal is not None and (cfg.unscale or cfg.scaled_weights or temperature is not None):
        raise ConfigError("--anneal_to_posterior needs --nounscale, --noscaled_weights and no --reward_temperature "
                          "(it sets the sigma-scaled loss's temperature itself)")
    if cfg.scaled_weights and cfg.unscale:
        raise ConfigError("--scaled_weights needs --nounscale (the sigma-scaled loss; the README main job sets "
                          "--unscale)")
    if (cfg.box_low is None) != (cfg.box_high is None):
        raise ConfigError("--box_low and --box_high must be given together")
    box = {}
    if cfg.box_low is not None:
        low = tuple(float(v) for v in cfg.box_low)
        high = tuple(float(v) for v in cfg.box_high)
        if len(low) != len(high):
            raise ConfigError(f"--box_low has {len(low)} values but --box_high has {len(high)}")
        if not all(np.isfinite(a) and np.isfinite(b) and a < b for a, b in zip(low, high)):
            raise ConfigError(f"the box needs finite box_low < box_high in every dimension, got {low} and {high}")
        box = dict(box_low=low, box_high=high)
    return dataclasses.replace(cfg, target_kwargs=_kwargs(cfg.target_kwargs), surrogate_hidden=tuple(
        int(h) for h in hidden), flow_lr_decay=decay, reward_temperature=temperature,
        context_curriculum=curriculum, beta_ramp=ramp, anneal_to_posterior=anneal, **box)


def saved_identity(saved: Mapping[str, Any]) -> dict:
    """The identity of a stored config, with fields added since it was written at their defaults.

    A stored config that no longer validates is returned as it is (check_config then names
    the first field that differs).
    """
    try:
        return from_dict(saved).identity()
    except ConfigError:
        return dict(saved)


def from_dict(d: Mapping[str, Any]) -> RunConfig:
    """RunConfig from its JSON form (as stored with a checkpoint); unknown keys are an error."""
    names = {f.name for f in dataclasses.fields(RunConfig)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ConfigError(f"stored config has unknown field(s) {unknown}")
    d = dict(d)
    if "surrogate_hidden" in d:
        d["surrogate_hidden"] = tuple(d["surrogate_hidden"])
    for k in ("box_low", "box_high", "flow_lr_decay", "reward_temperature", "context_curriculum", "beta_ramp",
              "anneal_to_posterior"):
        if d.get(k) is not None:
            d[k] = tuple(d[k])
    return validate(RunConfig(**d))


# --------------------------------------------------------------------------- flags


def _parse_list(name: str, text, cast) -> tuple | None:
    if text is None or (isinstance(text, str) and text.strip() == ""):
        return None
    parts = text if isinstance(text, (list, tuple)) else str(text).split(",")
    try:
        return tuple(cast(p) for p in parts if str(p).strip() != "")
    except ValueError:
        raise ConfigError(f"--{name} must be a comma-separated list of numbers, got {text!r}") from None


def parse_kwargs(text) -> tuple:
    """``"k=v,k2=v2"`` as sorted (key, value) pairs, each value a Python literal where it parses as
    one (else the string); ConfigError for an item without ``=``."""
    if text is None or str(text).strip() == "":
        return ()
    out = {}
    for item in str(text).split(","):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--target_kwargs must be key=value pairs, got {item!r}")
        try:
            out[key.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError):
            out[key.strip()] = value.strip()
    return _kwargs(out)


def define_flags(flag_values=None, *, skip: Sequence[str] = (), defaults: Mapping[str, Any] | None = None) -> None:
    """Defines one absl flag per RunConfig field (except ``skip``) in ``flag_values``."""
    from absl import flags

    fv = flag_values if flag_values is not None else flags.FLAGS
    defaults = dict(defaults or {})
    for f in dataclasses.fields(RunConfig):
        if f.name in skip:
            continue
        default = defaults.get(f.name, f.default)
        help_text = f.metadata["help"]
        kind = f.metadata["kind"]
        if kind in ("floats", "ints"):
            text = None if default is None else ",".join(str(v) for v in default)
            flags.DEFINE_string(f.name, text, help_text, flag_values=fv)
        elif kind == "kwargs":
            text = ",".join(f"{k}={v!r}" for k, v in _kwargs(default)) or None
            flags.DEFINE_string(f.name, text, help_text, flag_values=fv)
        elif isinstance(default, bool):
            flags.DEFINE_boolean(f.name, default, help_text, flag_values=fv)
        elif isinstance(default, int):
            flags.DEFINE_integer(f.name, default, help_text, flag_values=fv)
        elif isinstance(default, float):
            flags.DEFINE_float(f.name, default, help_text, flag_values=fv)
        else:
            flags.DEFINE_string(f.name, default, help_text, flag_values=fv)


def from_flags(flag_values=None, **overrides) -> RunConfig:
    """The validated RunConfig of the parsed flags (fields not defined as flags keep defaults)."""
    from absl import flags

    fv = flag_values if flag_values is not None else flags.FLAGS
    kw = {}
    for f in dataclasses.fields(RunConfig):
        if f.name not in fv:
            continue
        value = fv[f.name].value
        kind = f.metadata["kind"]
        if kind == "floats":
            value = _parse_list(f.name, value, float)
        elif kind == "ints":
            value = _parse_list(f.name, value, int)
        elif kind == "kwargs":
            value = parse_kwargs(value)
        kw[f.name] = value
    kw.update(overrides)
    return validate(RunConfig(**kw))


# --------------------------------------------------------------------------- building


class Built(NamedTuple):
    """What a RunConfig builds: the target, the flow, the trainer and the Hyper."""

    target: Any
    flow: Any
    trainer: Any
    hyper: Any


def train_config(cfg: RunConfig, **overrides):
    """The ``TrainConfig`` of a RunConfig."""
    from flowps_jax.train import TrainConfig

    kw = dict(batch_size=cfg.batch, inner_iters=cfg.inner_iters, fresh_inner_samples=cfg.fresh_inner_samples,
              buffer_size=cfg.buffer_size, surrogate_hidden=tuple(cfg.surrogate_hidden), unscale=cfg.unscale,
              pretrain_steps=cfg.pretrain_steps, tempered_weights=cfg.tempered_weights,
              scaled_weights=cfg.scaled_weights,
              flow_lr_decay=cfg.flow_lr_decay, actions_per_context=cfg.actions_per_context,
              reward_temperature=cfg.reward_temperature, m_projection_from_start=cfg.m_projection_from_start,
              context_curriculum=cfg.context_curriculum, beta_ramp=cfg.beta_ramp, flow_steps=cfg.flow_steps,
              weight_groups=cfg.weight_groups, weight_group_elite=cfg.weight_group_elite,
              reward_floor_quantile=float(cfg.reward_floor_quantile) or None, surrogate_inputs=cfg.surrogate_inputs,
              anneal_to_posterior=cfg.anneal_to_posterior, action_noise=float(cfg.action_noise),
              surrogate_context_encoding=cfg.surrogate_context_encoding)
    kw.update(overrides)
    return TrainConfig(**kw)


def hyper_of(cfg: RunConfig):
    """The ``Hyper`` (float32 scalars) of a RunConfig."""
    from flowps_jax.train import default_hyper

    return default_hyper(**{name: getattr(cfg, name) for name in HYPER_FIELDS})


def build(cfg: RunConfig, **train_overrides) -> Built:
    """Builds target, flow, trainer and Hyper; raises ConfigError for what only building can check."""
    import envs
    from flowps_jax.flows import make_flow
    from flowps_jax.train import make_trainer

    cfg = validate(cfg)
    try:
        target = envs.make_target(cfg.target, **dict(cfg.target_kwargs))
    except (ValueError, TypeError) as err:
        raise ConfigError(f"target {cfg.target!r}: {err}") from None
    for name in ("context_encoding", "surrogate_context_encoding"):
        if getattr(cfg, name) and not envs.is_contextual(target):
            raise ConfigError(f"--{name}={getattr(cfg, name)} needs a contextual target (one with a context c, "
                              f"e.g. gmm_rot or grasp3_pose); {cfg.target!r} has none")
    if cfg.box_low is not None:
        if len(cfg.box_low) != target.dim:
            raise ConfigError(f"the box has {len(cfg.box_low)} dimensions but target {cfg.target!r} has "
                              f"{target.dim}")
        box = (np.asarray(cfg.box_low, np.float32), np.asarray(cfg.box_high, np.float32))
    else:
        box = (np.asarray(target.low, np.float32), np.asarray(target.high, np.float32))
    try:
        flow = make_flow(cfg.flow, target.dim, num_layers=cfg.num_layers, hidden=cfg.hidden, num_bins=cfg.num_bins,
                         bound=cfg.bound, depth=cfg.depth, box=box, seed=cfg.flow_seed,
                         context_dim=target.feature_dim if envs.is_contextual(target) else 0,
                         context_encoding=cfg.context_encoding)
        trainer = make_trainer(flow, target, train_config(cfg, **train_overrides))
        hyper = hyper_of(cfg)
    except ValueError as err:
        raise ConfigError(" ".join(str(err).split())) from None
    return Built(target, flow, trainer, hyper)


# --------------------------------------------------------------------------- sweep presets


class Preset(NamedTuple):
    """A thesis comparison: base overrides, then a grid.

    base: RunConfig overrides for every configuration.
    axes: Hyper field -> values (Cartesian product).
    zipped: joint settings swept as one axis (list of dicts of Hyper fields).
    figures: the thesis figures it reproduces.
    """

    description: str
    base: Mapping[str, Any]
    axes: Mapping[str, Sequence[float]]
    zipped: Sequence[Mapping[str, float]]
    figures: str


PRESETS: dict[str, Preset] = {
    "entropy_speed": Preset(
        "gmm, affine coupling (10 layers): alpha 0.9 -> 0.5 over 8,000 (slow) or 4,000 (fast) of 10,000 epochs",
        dict(target="gmm", flow="affine", num_layers=10, epochs=10000, alpha_start=0.9, alpha_end=0.5),
        {"decay_epochs": [8000.0, 4000.0]}, [], "Fig. 6.1"),
    "inner_iters": Preset(
        "gmm, affine coupling: surrogate steps per epoch I = 3, 6, 12, 24 (one program: Hyper.inner_iters "
        "is traced up to the static maximum --inner_iters=24)",
        dict(target="gmm", flow="affine", num_layers=10, epochs=10000, inner_iters=24, decay_epochs=8000.0),
        {"inner_iters": [3.0, 6.0, 12.0, 24.0]}, [], "Fig. 6.2"),
    "spline_entropy_speed": Preset(
        "gmm, quadratic spline flow: alpha 0.9 -> 0.5 over 4,000 (slow) or 2,000 (fast) of 10,000 epochs",
        dict(target="gmm", flow="quadratic_spline", epochs=10000, alpha_start=0.9, alpha_end=0.5),
        {"decay_epochs": [4000.0, 2000.0]}, [], "Fig. 6.3"),
    "spline_inner_iters": Preset(
        "gmm, quadratic spline flow: I = 6, 12, 24",
        dict(target="gmm", flow="quadratic_spline", epochs=10000, inner_iters=24, decay_epochs=4000.0),
        {"inner_iters": [6.0, 12.0, 24.0]}, [], "Fig. 6.4"),
    "sparse_entropy_speed": Preset(
        "sparse_gmm: alpha 1.0 -> 0.5 over 1,000, 4,000 or 8,000 of 10,000 epochs",
        dict(target="sparse_gmm", flow="quadratic_spline", epochs=10000, alpha_start=1.0, alpha_end=0.5),
        {"decay_epochs": [1000.0, 4000.0, 8000.0]}, [], "Fig. 6.5"),
    "sparse_inner_iters": Preset(
        "sparse_gmm: I = 3, 6, 12, 30",
        dict(target="sparse_gmm", flow="quadratic_spline", epochs=10000, alpha_start=1.0, decay_epochs=2000.0,
             inner_iters=30),
        {"inner_iters": [3.0, 6.0, 12.0, 30.0]}, [], "Fig. 6.7"),
    "beta": Preset(
        "sparse_gmm: M-projection weight beta = 0.5, 1, 10, 20",
        dict(target="sparse_gmm", flow="quadratic_spline", epochs=10000, alpha_start=1.0, decay_epochs=2000.0),
        {"beta": [0.5, 1.0, 10.0, 20.0]}, [], "Fig. 6.8"),
}
