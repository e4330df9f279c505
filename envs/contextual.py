"""Contextual targets: a family of rewards r(x, c) indexed by a context c (METHOD.md §9).

A ``ContextualTarget`` is what ``flowps_jax.train.make_trainer`` trains a conditional
policy p(x | c) on. Training calls three of its functions and nothing else:

    sample_context(key, n) -> (n, C)       contexts c ~ rho, the training context distribution
    features(c (N, C)) -> (N, E)           what the flow, the surrogate and the buffer see of c
    reward(x (N, D), c (N, C)) -> (N,)     r(x, c) = log q~(x | c); pure, batched, jittable

``evaluate(key, x (S, D), c (C,), log_prob_fn, alpha)`` gives the yardsticks of METHOD §6
at one context (jittable, with c and alpha traced), and ``eval_contexts`` (J, C) are the
held-out contexts ``Trainer.evaluate`` averages them over. ``at(c)`` is the ordinary
``Target`` of one context (its reward x -> r(x, c)), the unconditional problem a
baseline trains per context; c may be traced, so one program trains a baseline per
context under ``jax.vmap``.

``grasp7_pose`` (envs/grasp.py) is the grasp with the brick's pose on the tray as the context.

``gmm_rot`` (METHOD §9): the thesis's gmm rotated about the origin by the angle
c in [0, 2 pi), q~(x | c) = q_gmm(R(c)^T x), with features (cos c, sin c) and the
curriculum anchor c = 0 (a curriculum of width w draws U[0, 2 pi w)). The box
[-10, 10]^2 holds every rotation's modes (radius 5), so Z(c) is the same for all c.
Because the gmm is invariant under rotations by pi/3, q~(. | c) = q~(. | c + pi/3); the
default held-out contexts c_j = 2 pi (j + 1/2) / 25, j = 0..24, fall at 25 distinct
phases of that period (25 and 6 are coprime), none of them drawn in training with
probability one.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from envs.targets import Target, make_gmm

__all__ = ["ContextualTarget", "is_contextual", "make_gmm_rot", "rotate", "uniform_contexts"]


@dataclasses.dataclass(frozen=True, eq=False)
class ContextualTarget:
    """A black-box reward r(x, c) with a context distribution (docs/ARCHITECTURE.md).

    Attributes:
      name: registry name.
      dim: D, the action's dimension; low, high: (D,) float32 action box.
      context_dim: C, the length of a context c as the user gives it (gmm_rot: 1, the
        angle; a brick pose: 3).
      feature_dim: E, the length of features(c), the conditional flow's context_dim.
      feature_low, feature_high: (E,) float32, the features' range: the surrogate's
        and the buffer's normalisation of the feature part of (x, features(c)).
      sample_context: (key, n) -> (n, C) float32, n draws of rho.
      features: (N, C) -> (N, E) float32, O(1) features of c (jittable).
      reward: (x (N, D), c (N, C)) -> (N,) float32, r(x, c); the only access training
        has to the target besides the two above.
      evaluate: (key, x (S, D), c (C,), log_prob_fn, alpha) -> dict of float32 scalars
        (and arrays such as a mixture's (K,) assignment_counts): the yardsticks of
        METHOD §6 of samples x of p(. | c) against q~(. | c)^(1/alpha); log_prob_fn
        maps (M, D) -> (M,), log p(. | c).
      eval_contexts: (J, C) float32, held-out contexts for ``Trainer.evaluate``.
      info: extra facts; ``info["info_at"]``, if given, maps c to facts of the plain target
        at c that ``at`` adds to its info.
      context_anchor: None, or (C,) float32: the context a that a context curriculum
        (``TrainConfig.context_curriculum``, METHOD.md §9) starts from: training then draws
        c = c' − (1 − w(t))(c' − a), c' ~ rho, which for w near 0 lies near a. Pick a
        context of rho's support whose neighbourhood is a fair first task (gmm_rot:
        the angle 0; grasp7_pose: the tray centre, yaw 0).
    """

    name: str
    dim: int
    low: np.ndarray
    high: np.ndarray
    context_dim: int
    feature_dim: int
    feature_low: np.ndarray
    feature_high: np.ndarray
    sample_context: Callable
    features: Callable
    reward: Callable
    evaluate: Callable
    eval_contexts: np.ndarray
    info: dict = dataclasses.field(default_factory=dict)
    context_anchor: Optional[np.ndarray] = None

    def __post_init__(self):
        if self.context_anchor is None:
            return
        anchor = np.asarray(self.context_anchor, np.float32)
        if anchor.shape != (self.context_dim,) or not np.all(np.isfinite(anchor)):
            raise ValueError(f"context_anchor of {self.name} must be finite of shape ({self.context_dim},), "
                             f"got {self.context_anchor!r}")
        object.__setattr__(self, "context_anchor", anchor)

    def at(self, c) -> Target:
        """The plain ``Target`` of context c (C,): reward x -> r(x, c), evaluate at c.

        c may be a tracer (the target is then built inside a traced function, e.g. one
        vmapped over contexts).
        """
        c = jnp.asarray(c, jnp.float32)
        if c.shape != (self.context_dim,):
            raise ValueError(f"a context of {self.name} has shape ({self.context_dim},), got {c.shape}")

        def reward(x):
            x = jnp.asarray(x, jnp.float32)
            return self.reward(x, jnp.broadcast_to(c, x.shape[:-1] + c.shape))

        def evaluate(key, x, log_prob_fn, alpha):
            return self.evaluate(key, x, c, log_prob_fn, alpha)

        info = {"context": c, "contextual": self}
        if "info_at" in self.info:  # the target's own facts at c (the grasps: their rollout at c)
            info.update(self.info["info_at"](c))
        return Target(name=f"{self.name}@context", dim=self.dim, low=self.low, high=self.high,
                      reward=reward, evaluate=evaluate, info=info)


def is_contextual(target) -> bool:
    """True for a ContextualTarget (a reward r(x, c)), False for a plain Target."""
    return isinstance(target, ContextualTarget)


def uniform_contexts(low: np.ndarray, high: np.ndarray) -> Callable:
    """The sampler (key, n) -> (n, C) float32 of the uniform distribution on [low, high)."""
    low = np.asarray(low, np.float32)
    high = np.asarray(high, np.float32)
    if low.shape != high.shape or low.ndim != 1 or not np.all(low < high):
        raise ValueError(f"a context box needs low < high, both (C,), got {low} and {high}")

    def sample(key: jax.Array, n: int) -> jax.Array:
        return jax.random.uniform(key, (n, low.shape[0]), jnp.float32, jnp.asarray(low),
                                  jnp.asarray(high))

    return sample


def rotate(x: jax.Array, angle: jax.Array) -> jax.Array:
    """R(angle) x for x (..., 2) and angle broadcasting against x[..., 0]."""
    cos, sin = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([cos * x[..., 0] - sin * x[..., 1], sin * x[..., 0] + cos * x[..., 1]], axis=-1)


def make_gmm_rot(*, num_eval_contexts: int = 25, reference_samples: int = 2000) -> ContextualTarget:
    """``gmm_rot``: the gmm of METHOD §4 rotated by c ~ U[0, 2 pi) (module docstring).

    r(x, c) = log q_gmm(R(-c) x) (a rotation keeps volumes, so this is the normalised
    log-density of the rotated mixture); features (cos c, sin c) in [-1, 1]^2. The
    yardsticks at c are the gmm's of the samples rotated back, R(-c) x, against the gmm
    itself (coverage, precision, EMC and MMD with the RBF kernel are invariant under
    rotating both sides; the forward KL is taken with log p(R(c) y | c)).

    Raises:
      ValueError: num_eval_contexts < 1.
    """
    if isinstance(num_eval_contexts, bool) or not isinstance(num_eval_contexts, (int, np.integer)) \
            or num_eval_contexts < 1:
        raise ValueError(f"num_eval_contexts must be a positive int, got {num_eval_contexts!r}")
    base = make_gmm(reference_samples=reference_samples)
    two_pi = 2.0 * np.pi

    def sample_context(key, n):
        return jax.random.uniform(key, (n, 1), jnp.float32, 0.0, two_pi)

    def features(c):
        c = jnp.asarray(c, jnp.float32)[..., 0]
        return jnp.stack([jnp.cos(c), jnp.sin(c)], axis=-1)

    def reward(x, c):
        return base.reward(rotate(jnp.asarray(x, jnp.float32), -jnp.asarray(c, jnp.float32)[..., 0]))

    def evaluate(key, x, c, log_prob_fn, alpha):
        angle = jnp.asarray(c, jnp.float32)[0]
        back = rotate(jnp.asarray(x, jnp.float32), -angle)
        return base.evaluate(key, back, lambda y: log_prob_fn(rotate(y, angle)), alpha)

    j = np.arange(int(num_eval_contexts), dtype=np.float64)
    eval_contexts = (two_pi * (j + 0.5) / num_eval_contexts)[:, None].astype(np.float32)
    info = {"base": base, "num_components": base.info["num_components"], "temperable": True,
            "context_names": ("angle (rad)",)}
    return ContextualTarget(
        name="gmm_rot", dim=2, low=base.low, high=base.high, context_dim=1, feature_dim=2,
        feature_low=-np.ones(2, np.float32), feature_high=np.ones(2, np.float32),
        sample_context=sample_context, features=features, reward=reward, evaluate=evaluate,
        eval_contexts=eval_contexts, info=info, context_anchor=np.zeros(1, np.float32))
