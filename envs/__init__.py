"""Target registry: ``make_target(name, **kwargs) -> Target`` (docs/ARCHITECTURE.md).

Names: gmm, sparse_gmm, gmm40, planar (envs/targets.py), planar_vips (envs/planar_vips.py),
the contextual gmm_rot (envs/contextual.py: a ``ContextualTarget``, rewards r(x, c)) and
grasp3, grasp7 and the contextual grasp7_pose and grasp3_pose (the brick's pose on the tray; envs/grasp.py,
imported only when asked for, so the analytic targets never load MuJoCo).  A user's own
reward becomes a target with ``target_from_reward(fn, low, high, host=...)``
(envs/custom.py), or ``make_target(fn, low=..., high=...)``.
"""

from __future__ import annotations

import inspect

from envs.contextual import ContextualTarget, is_contextual, make_gmm_rot
from envs.custom import target_from_reward
from envs.planar_vips import make_planar_vips
from envs.targets import Target, make_gmm, make_gmm40, make_planar, make_sparse_gmm

__all__ = ["Target", "ContextualTarget", "TARGET_NAMES", "GRASP_TARGET_NAMES", "GRASP7_DIM_NAMES", "CONTEXTUAL_TARGET_NAMES",
           "GRASP_POSE_TARGET_NAMES", "is_contextual", "make_target", "target_from_reward"]

# The simulated grasps (envs/grasp.py): a rollout and a 7-DOF grasp map in Target.info.
GRASP_TARGET_NAMES = ("grasp3", "grasp7")
# grasp7's action: the TCP's position (m), its roll, pitch, yaw (rad) and the commanded finger gap (m)
GRASP7_DIM_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "gap")
# Targets with a context: make_target returns a ContextualTarget (rewards r(x, c)).
# The grasps with the brick's pose as the context (envs/grasp.py GRASP_POSE_TARGET_NAMES).
GRASP_POSE_TARGET_NAMES = ("grasp7_pose", "grasp3_pose")
CONTEXTUAL_TARGET_NAMES = ("gmm_rot",) + GRASP_POSE_TARGET_NAMES
TARGET_NAMES = ("gmm", "sparse_gmm", "gmm40", "planar", "planar_vips", "gmm_rot") + GRASP_TARGET_NAMES + GRASP_POSE_TARGET_NAMES

_ANALYTIC = {
    "gmm": make_gmm,
    "sparse_gmm": make_sparse_gmm,
    "gmm40": make_gmm40,
    "planar": make_planar,
    "planar_vips": make_planar_vips,
    "gmm_rot": make_gmm_rot,
}


def make_target(name, **kwargs) -> Target | ContextualTarget:
    """Build the target ``name`` with factory keyword arguments ``kwargs``.

    ``name`` may also be a reward function: ``make_target(fn, low=..., high=..., **kw)`` is
    ``target_from_reward(fn, low, high, **kw)``.

    Raises:
      ValueError: unknown name (the message lists the valid ones) or a keyword the
        factory does not take (the message lists the ones it does).
    """
    if callable(name):
        factory, args = target_from_reward, (name,)
    elif name not in TARGET_NAMES:
        raise ValueError(f"unknown target {name!r}; valid names: {', '.join(TARGET_NAMES)}")
    elif name in GRASP_TARGET_NAMES + GRASP_POSE_TARGET_NAMES:
        from envs.grasp import make_grasp_pose_target, make_grasp_target  # lazy: MuJoCo/MJX

        if name in GRASP_POSE_TARGET_NAMES:
            return make_grasp_pose_target(name=name, **kwargs)
        return make_grasp_target(name, **kwargs)
    else:
        factory, args = _ANALYTIC[name], ()
    accepted = tuple(inspect.signature(factory).parameters)[len(args):]
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        label = "a reward function" if args else f"target {name!r}"
        raise ValueError(f"{label} takes no argument(s) {unknown}; "
                         f"accepted: {', '.join(accepted) or 'none'}")
    missing = [k for k in ("low", "high") if args and k not in kwargs]
    if missing:
        raise ValueError(f"a reward function needs the argument(s) {missing}: its box, e.g. "
                         "make_target(fn, low=[-1, -1], high=[1, 1])")
    return factory(*args, **kwargs)
