"""Grids over seeds and numeric hyperparameters as one vmapped, sharded program.

A grid is G configurations (seed_g, hyper_g). Every traced hyperparameter of
``train.Hyper`` (alpha_start, alpha_end, decay_epochs, beta, p_c, flow_lr,
surrogate_lr) can vary along the grid, because the trainer takes them as arrays:

    states  = vmap(trainer.init)(keys (G,), hypers (G,))
    states  = vmap(lambda s: trainer.run_chunk(s, n))(states)       # n static
    yard    = vmap(trainer.evaluate, (0, 0, None))(states, keys, S)

Static settings (batch size, inner iterations, network sizes) change the program,
so a grid over them is one such program per value (the experiment scripts loop).

A grid refuses what a single run refuses: ``make_grid`` and ``GridRunner.init`` check
the concrete values with ``train.check_hyper`` before anything is traced (inside a jit a
p_c outside (0, 1/√(2π)) would only be clipped), naming the field, the value and the
configuration's index.

With several local devices the grid axis is sharded: a 1-D ``jax.sharding.Mesh``
named ``"config"`` over ``jax.devices()``, every array of the stacked state placed
with ``NamedSharding(mesh, PartitionSpec("config"))``. The configurations are
independent, so XLA partitions the vmapped program without communication. The
grid is padded to a multiple of the device count by repeating its last
configuration; the padding is dropped from every result.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from flowps_jax.train import Hyper, check_hyper

__all__ = [
    "Grid",
    "make_grid",
    "stack_trees",
    "take",
    "pad_to_multiple",
    "config_mesh",
    "GridRunner",
    "make_grid_runner",
]

AXIS = "config"


def stack_trees(trees: Sequence[Any]) -> Any:
    """Stacks equally shaped pytrees along a new leading axis."""
    if not trees:
        raise ValueError("cannot stack an empty sequence of pytrees")
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def take(tree: Any, index) -> Any:
    """Entry (or entries) ``index`` along the leading axis of every leaf."""
    return jax.tree.map(lambda x: x[index], tree)


@dataclasses.dataclass(frozen=True)
class Grid:
    """G configurations: seeds (G,) ints, hypers (a Hyper of (G,) arrays), labels.

    ``labels[g]`` maps "seed" and every swept hyperparameter to its value in g.
    """

    seeds: np.ndarray
    hypers: Any
    labels: tuple[dict, ...]

    @property
    def size(self) -> int:
        return len(self.labels)

    def keys(self) -> jax.Array:
        """One PRNG key per configuration, ``jax.random.key(seed_g)``.

        Configurations that share a seed share their random numbers (common random
        numbers: a hyperparameter comparison is then not blurred by seed noise).
        """
        return jax.vmap(jax.random.key)(jnp.asarray(self.seeds, jnp.uint32))


def make_grid(base_hyper: Any, seeds: Sequence[int], axes: Mapping[str, Sequence[float]] | None = None,
              *, zipped: Sequence[Mapping[str, float]] | None = None) -> Grid:
    """The Cartesian product seeds x axes[name_1] x ... (x zipped), over ``base_hyper``.

    Args:
      base_hyper: a ``Hyper`` NamedTuple of scalars; unswept fields keep its values.
      seeds: the seeds (at least one).
      axes: name -> values; each name a field of the Hyper.
      zipped: a list of joint settings swept together as one axis (for example
        ``[{"alpha_start": 0.9, "decay_epochs": 8000}, {...}]``).

    Raises ValueError for an unknown field, an empty axis, no seeds, or a value that a
    single run refuses (``train.check_hyper``: the message names the field, the value and
    the grid index).
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("a grid needs at least one seed")
    fields = tuple(base_hyper._fields)
    axes = dict(axes or {})
    zipped = [dict(z) for z in (zipped or [{}])]
    for name, values in axes.items():
        if name not in fields:
            raise ValueError(f"unknown hyperparameter {name!r} in a grid; fields: {', '.join(fields)}")
        if len(values) == 0:
            raise ValueError(f"grid axis {name!r} has no values")
    for z in zipped:
        for name in z:
            if name not in fields:
                raise ValueError(f"unknown hyperparameter {name!r} in a grid; fields: {', '.join(fields)}")
            if name in axes:
                raise ValueError(f"hyperparameter {name!r} is both a grid axis and a zipped setting")
    names = list(axes)
    labels, hypers, seed_list = [], [], []
    for seed, z, combo in itertools.product(seeds, zipped, itertools.product(*[axes[n] for n in names])):
        setting = dict(z)
        setting.update(zip(names, combo))
        hyper = base_hyper._replace(**{k: jnp.asarray(v, jnp.result_type(getattr(base_hyper, k)))
                                       for k, v in setting.items()})
        hypers.append(hyper)
        seed_list.append(seed)
        labels.append({"seed": seed, **{k: float(v) for k, v in setting.items()}})
    stacked = stack_trees(hypers)
    check_hyper(stacked)  # the grid index of the message is the configuration's index in labels
    return Grid(np.asarray(seed_list, np.int64), stacked, tuple(labels))


def pad_to_multiple(tree: Any, multiple: int) -> tuple[Any, int]:
    """Pads the leading axis to a multiple of ``multiple`` by repeating the last entry.

    Returns (padded tree, original length).
    """
    if multiple < 1:
        raise ValueError(f"multiple must be >= 1, got {multiple}")
    n = jax.tree.leaves(tree)[0].shape[0]
    extra = (-n) % multiple
    if extra == 0:
        return tree, n

    def pad(x):
        return jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)], axis=0)

    return jax.tree.map(pad, tree), n


def config_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh with axis ``"config"`` over ``devices`` (default: all local devices)."""
    devices = list(jax.local_devices() if devices is None else devices)
    if not devices:
        raise ValueError("config_mesh needs at least one device")
    return Mesh(np.asarray(devices), (AXIS,))


class GridRunner:
    """Vmapped (and, over several devices, sharded) init / run_chunk / evaluate of a trainer.

    All three take and return stacked pytrees whose leaves have a leading grid
    axis of length ``padded`` (a multiple of the device count). Use :meth:`prepare`
    to pad and place a grid, :meth:`unpad` to drop the padding.
    """

    def __init__(self, trainer: Any, mesh: Mesh | None = None):
        self.trainer = trainer
        self.mesh = mesh if mesh is not None else config_mesh()
        self.num_devices = self.mesh.devices.size
        self.sharding = NamedSharding(self.mesh, PartitionSpec(AXIS))
        sh = self.sharding
        self._init = jax.jit(jax.vmap(trainer.init), out_shardings=sh)
        self._chunks: dict[int, Callable] = {}
        self._evals: dict[int, Callable] = {}

    def place(self, tree: Any) -> Any:
        """Puts every leaf (leading axis = padded grid) on the mesh, split along the grid."""
        return jax.device_put(tree, self.sharding)

    def prepare(self, keys: jax.Array, hypers: Any) -> tuple[jax.Array, Any, int]:
        """Pads (keys, hypers) to a multiple of the device count and places them."""
        (keys, hypers), n = pad_to_multiple((keys, hypers), self.num_devices)
        return self.place(keys), self.place(hypers), n

    def init(self, keys: jax.Array, hypers: Any) -> Any:
        """The stacked initial states; concrete ``hypers`` are range-checked before tracing."""
        if isinstance(hypers, Hyper):
            check_hyper(hypers)
        return self._init(keys, hypers)

    def run_chunk(self, states: Any, num_epochs: int) -> tuple[Any, Any]:
        """``num_epochs`` epochs of every configuration: (states, metrics (G, num_epochs))."""
        fn = self._chunks.get(num_epochs)
        if fn is None:
            fn = jax.jit(jax.vmap(lambda s: self.trainer.run_chunk(s, num_epochs)),
                         out_shardings=self.sharding, donate_argnums=0)
            self._chunks[num_epochs] = fn
        return fn(states)

    def evaluate(self, states: Any, keys: jax.Array, num_samples: int) -> dict:
        """Yardsticks of every configuration: dict of (G,) arrays."""
        fn = self._evals.get(num_samples)
        if fn is None:
            fn = jax.jit(jax.vmap(lambda s, k: self.trainer.evaluate(s, k, num_samples)),
                         out_shardings=self.sharding)
            self._evals[num_samples] = fn
        return fn(states, keys)

    @staticmethod
    def unpad(tree: Any, n: int) -> Any:
        return jax.tree.map(lambda x: x[:n], tree)


def make_grid_runner(trainer: Any, devices: Sequence[jax.Device] | None = None) -> GridRunner:
    """A :class:`GridRunner` over ``devices`` (default: all local devices)."""
    return GridRunner(trainer, config_mesh(devices))
