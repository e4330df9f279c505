"""Target registry: ``make_target(name, **kwargs) -> Target`` (docs/ARCHITECTURE.md).

Names: gmm, sparse_gmm, gmm40, planar (envs/targets.py) and grasp3, grasp7 (envs/grasp.py,
imported only when asked for, so the analytic targets never load MuJoCo).
"""

from __future__ import annotations

import inspect

from envs.targets import Target, make_gmm, make_gmm40, make_planar, make_sparse_gmm

__all__ = ["Target", "TARGET_NAMES", "GRASP_TARGET_NAMES", "make_target"]

# The simulated grasps (envs/grasp.py): a rollout and a 7-DOF grasp map in Target.info.
GRASP_TARGET_NAMES = ("grasp3", "grasp7")
TARGET_NAMES = ("gmm", "sparse_gmm", "gmm40", "planar") + GRASP_TARGET_NAMES

_ANALYTIC = {
    "gmm": make_gmm,
    "sparse_gmm": make_sparse_gmm,
    "gmm40": make_gmm40,
    "planar": make_planar,
}


def make_target(name: str, **kwargs) -> Target:
    """Build the target ``name`` with factory keyword arguments ``kwargs``.

    Raises:
      ValueError: unknown name (the message lists the valid ones) or a keyword the
        factory does not take (the message lists the ones it does).
    """
    if name not in TARGET_NAMES:
        raise ValueError(f"unknown target {name!r}; valid names: {', '.join(TARGET_NAMES)}")
    if name in GRASP_TARGET_NAMES:
        from envs.grasp import make_grasp_target  # lazy: MuJoCo/MJX only when needed

        return make_grasp_target(name, **kwargs)
    factory = _ANALYTIC[name]
    accepted = tuple(inspect.signature(factory).parameters)
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise ValueError(f"target {name!r} takes no argument(s) {unknown}; "
                         f"accepted: {', '.join(accepted) or 'none'}")
    return factory(**kwargs)
