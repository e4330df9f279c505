"""The plain-MuJoCo grasp rollout as a JAX function (``jax.pure_callback``), for CPU machines.

On a CPU, plain MuJoCo (C, all threads, ``envs/grasp_reference.py``) runs the same attempts
about 12x faster than MJX (benchmarks/grasp_sim.md: 832 against 66 attempts/s on 2 cores), so
``make_grasp_target(name, backend="mujoco")`` swaps the MJX rollout for this one: the training
step stays one jitted program, with the simulation leaving it through ``jax.pure_callback``
(float64 MuJoCo on the host, results cast to float32). The outcomes are the reference's, which
agree with MJX on 97.2% of penetration-free near-brick attempts (benchmarks/grasp_sim.md).

What it is not: differentiable (nothing in Algorithm 1 differentiates the reward), or a GPU
program (on a GPU machine use the default MJX backend: the callback would serialise the
device on the host). Under ``jax.vmap`` (hyperparameter sweeps) the batches of all vmapped
configurations go to MuJoCo as one flat batch (``vmap_method="expand_dims"``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs import grasp_model as gm
from envs.grasp_reference import ReferenceRunner

__all__ = ["HostRollout", "make_host_rollout"]

_INFO_BOOL = ("contact_left", "contact_right", "start_penetration", "nonfinite")


class HostRollout:
    """``rollout(x) -> (reward, success, info)`` with the signature of ``GraspRollout``.

    x (..., 7) float32 (any leading batch dimensions); reward float32, success bool, info
    holding ``lift`` float32, the four flags of ``_INFO_BOOL`` and ``brick_pos`` (..., 3).
    Jittable and vmappable; one ``ReferenceRunner`` (a MuJoCo thread pool) is kept open for
    the life of the process.
    """

    def __init__(self, config: gm.GraspConfig, nthread: int | None = None):
        self.config = config
        self._runner = ReferenceRunner(config, nthread)
        self.models = self._runner.models
        self.num_calls = 0

    def _host(self, x, c=None):
        x = np.asarray(x, np.float32)
        self.num_calls += 1
        if c is None:
            lead = x.shape[:-1]
            reward, success, info = self._runner(x.reshape(-1, 7))
        else:  # under vmap either input may arrive with size-1 batch axes: broadcast them
            c = np.asarray(c, np.float32)
            lead = np.broadcast_shapes(x.shape[:-1], c.shape[:-1])
            flat = np.broadcast_to(x, lead + (7,)).reshape(-1, 7)
            flat_c = np.broadcast_to(c, lead + (3,)).reshape(-1, 3)
            reward, success, info = self._runner(flat, flat_c, strict=False)
        out = [np.asarray(reward, np.float32).reshape(lead), np.asarray(success, bool).reshape(lead),
               np.asarray(info["lift"], np.float32).reshape(lead)]
        out += [np.asarray(info[k], bool).reshape(lead) for k in _INFO_BOOL]
        out.append(np.asarray(info["brick_pos"], np.float32).reshape(lead + (3,)))
        return tuple(out)

    def __call__(self, x, c=None):
        """x (..., 7) world actions; c: None (the default brick) or (..., 3) brick poses
        (checked as ``GraspPoseRollout`` does: shape always, range when concrete)."""
        x = jnp.asarray(x, jnp.float32)
        if x.ndim < 2 or x.shape[-1] != 7:
            raise ValueError(f"actions must have shape (N, 7), got {x.shape}")
        lead = x.shape[:-1]
        shapes = [jax.ShapeDtypeStruct(lead, jnp.float32), jax.ShapeDtypeStruct(lead, jnp.bool_),
                  jax.ShapeDtypeStruct(lead, jnp.float32)]
        shapes += [jax.ShapeDtypeStruct(lead, jnp.bool_) for _ in _INFO_BOOL]
        shapes.append(jax.ShapeDtypeStruct(lead + (3,), jnp.float32))
        args = (x,)
        if c is not None:
            if tuple(np.shape(c)) != lead + (3,):
                raise ValueError(f"brick poses c = (x, y, yaw) must have shape {lead + (3,)} "
                                 f"(one per action), got {tuple(np.shape(c))}")
            c = jnp.asarray(c, jnp.float32)
            gm.check_contexts_if_concrete(jnp.reshape(c, (-1, 3)))
            args = (x, c)
        out = jax.pure_callback(self._host, tuple(shapes), *args, vmap_method="expand_dims")
        reward, success, lift = out[:3]
        info = dict(zip(_INFO_BOOL, out[3:7]))
        info["lift"] = lift
        info["brick_pos"] = out[7]
        return reward, success, info

    def unjitted(self, x, c=None):
        return self(x, c)


@functools.lru_cache(maxsize=4)
def make_host_rollout(config: gm.GraspConfig = gm.GraspConfig()) -> HostRollout:
    """The plain-MuJoCo rollout of ``config`` as a JAX function (cached per config)."""
    return HostRollout(config)
