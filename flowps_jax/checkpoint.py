"""Orbax checkpoints of a whole training state together with its configuration.

A run's work directory holds ``checkpoints/<step>/{state,config}``, written by an
orbax ``CheckpointManager``: ``state`` is the complete pytree (flow and surrogate
parameters, both optimiser states, the replay buffer, the PRNG key, the epoch
counter and the hyperparameters), ``config`` is the JSON description of the run
from which the trainer, and so the state's structure, can be rebuilt. The step is
the number of epochs done.

Saving is synchronous and atomic (orbax writes into a temporary directory and
renames it once complete), so a process killed mid-save leaves the previous
checkpoint as the latest one. Restoring needs an abstract state (for example
``jax.eval_shape(trainer.init, key, hyper)``) that fixes the tree structure,
shapes and dtypes; typed PRNG keys round-trip as typed keys.

Every failure to read a checkpoint is raised as :class:`CheckpointError` with a
one-line message naming the directory, the step and what went wrong;
:func:`check_config` raises :class:`ConfigMismatchError` naming the first setting
that differs.
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any, Iterable, Mapping

import jax
import orbax.checkpoint as ocp
from etils import epath

__all__ = [
    "CheckpointError",
    "ConfigMismatchError",
    "Checkpointer",
    "open_checkpointer",
    "latest_step",
    "restore_config",
    "normalise_config",
    "check_config",
]

STATE = "state"
CONFIG = "config"
SUBDIR = "checkpoints"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or unreadable."""


class ConfigMismatchError(CheckpointError):
    """A work directory holds a run of another configuration."""


def normalise_config(config: Mapping[str, Any]) -> dict:
    """The JSON form of a config (tuples become lists, keys become strings).

    Raises ValueError when the config is not JSON-serialisable.
    """
    try:
        return json.loads(json.dumps(dict(config), sort_keys=True))
    except TypeError as err:
        raise ValueError(f"config is not JSON-serialisable: {err}") from None


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    if len(text) > 300:
        text = text[:297] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _drop_closed_loop_callbacks() -> None:
    """Silences the asyncio noise that a failed orbax restore leaves behind.

    When one array of a restore fails, orbax closes its event loop while the
    tensorstore reads of the other arrays are still in flight; their completion
    callbacks then raise ``RuntimeError('Event loop is closed')`` as unraisable
    exceptions, which Python prints as tracebacks after the real error. This hook
    drops exactly those and hands every other unraisable exception on.
    """
    previous = sys.unraisablehook
    if getattr(previous, "_flowps_filter", False):
        return

    def hook(unraisable):
        exc = unraisable.exc_value
        if isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed":
            return
        previous(unraisable)

    hook._flowps_filter = True
    sys.unraisablehook = hook


def _directory(workdir: str | os.PathLike) -> str:
    return os.path.join(os.path.abspath(os.fspath(workdir)), SUBDIR)


class Checkpointer:
    """Saves and restores (state, config) pairs under ``<workdir>/checkpoints``.

    Args:
      workdir: the run's work directory.
      max_to_keep: number of most recent checkpoints kept (older ones deleted).
      read_only: never create or delete anything (for sampling from a run).
    """

    def __init__(self, workdir: str | os.PathLike, *, max_to_keep: int = 3, read_only: bool = False):
        if max_to_keep < 1:
            raise ValueError(f"max_to_keep must be >= 1, got {max_to_keep}")
        self.directory = _directory(workdir)
        if read_only and not os.path.isdir(self.directory):
            raise CheckpointError(f"no checkpoint directory {self.directory}")
        if read_only:
            options = ocp.CheckpointManagerOptions(
                read_only=True, create=False, max_to_keep=None, save_interval_steps=0,
                enable_async_checkpointing=False,
            )
        else:
            options = ocp.CheckpointManagerOptions(
                max_to_keep=max_to_keep, cleanup_tmp_directories=True, enable_async_checkpointing=False,
            )
        self._manager = ocp.CheckpointManager(self.directory, options=options, item_names=(STATE, CONFIG))

    def steps(self) -> list[int]:
        """Steps of the complete checkpoints, ascending."""
        return sorted(self._manager.all_steps())

    def latest_step(self) -> int | None:
        steps = self.steps()
        return steps[-1] if steps else None

    def save(self, step: int, state: Any, config: Mapping[str, Any]) -> None:
        """Writes ``state`` and ``config`` as checkpoint ``step`` and waits until it is on disk.

        Overwriting an existing step is refused (orbax raises); steps must grow.
        """
        config = normalise_config(config)
        self._manager.save(
            int(step),
            args=ocp.args.Composite(**{STATE: ocp.args.StandardSave(state), CONFIG: ocp.args.JsonSave(config)}),
            force=True,
        )
        self._manager.wait_until_finished()

    def restore_config(self, step: int | None = None) -> dict:
        """The config stored with checkpoint ``step`` (default: the latest)."""
        step = self._resolve(step)
        try:
            restored = self._manager.restore(step, args=ocp.args.Composite(**{CONFIG: ocp.args.JsonRestore()}))
            config = restored[CONFIG]
        except Exception as err:  # orbax raises many kinds; all mean "unreadable"
            raise CheckpointError(
                f"config of checkpoint {self.directory}/{step} is unreadable ({_one_line(err)})") from None
        if not isinstance(config, dict):
            raise CheckpointError(f"config of checkpoint {self.directory}/{step} is not a JSON object")
        return config

    def restore(self, abstract_state: Any, step: int | None = None) -> tuple[Any, dict]:
        """Restores (state, config) of checkpoint ``step`` (default: the latest).

        Args:
          abstract_state: a pytree of ``jax.ShapeDtypeStruct`` (or arrays) with the
            structure, shapes and dtypes of the saved state.
        """
        step = self._resolve(step)
        config = self.restore_config(step)
        abstract_state = jax.tree.map(_abstract, abstract_state)
        self._check_shapes(step, abstract_state)
        _drop_closed_loop_callbacks()
        try:
            restored = self._manager.restore(
                step, args=ocp.args.Composite(**{STATE: ocp.args.StandardRestore(abstract_state)})
            )
            state = restored[STATE]
        except Exception as err:
            raise CheckpointError(
                f"state of checkpoint {self.directory}/{step} is unreadable ({_one_line(err)})") from None
        want = jax.tree.structure(abstract_state)
        got = jax.tree.structure(state)
        if want != got:
            raise CheckpointError(
                f"state of checkpoint {self.directory}/{step} has another structure than the trainer's")
        for a, b in zip(jax.tree.leaves(abstract_state), jax.tree.leaves(state)):
            if a.shape != b.shape or a.dtype != b.dtype:
                raise CheckpointError(
                    f"state of checkpoint {self.directory}/{step} holds {b.dtype}{list(b.shape)} "
                    f"where the trainer expects {a.dtype}{list(a.shape)}"
                )
        return state, config

    def _check_shapes(self, step: int, abstract_state: Any) -> None:
        """Raises CheckpointError naming the first leaf whose stored shape differs.

        Compares the shapes in the checkpoint's metadata with ``abstract_state`` path by
        path (PRNG-key leaves are stored as their raw data and skipped); a metadata read
        that fails is left to the restore itself to report.
        """
        try:
            path = epath.Path(os.path.join(self.directory, str(step), STATE))
            stored = getattr(ocp.StandardCheckpointHandler().metadata(path), "tree", None)
            stored = {_path_names(p): tuple(m.shape) for p, m in jax.tree_util.tree_flatten_with_path(stored)[0]
                      if hasattr(m, "shape")}
        except Exception:  # an unreadable checkpoint: the restore names it
            return
        for path, leaf in jax.tree_util.tree_flatten_with_path(abstract_state)[0]:
            names = _path_names(path)
            if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key) or names not in stored:
                continue
            got, want = stored[names], tuple(leaf.shape)
            if got != want:
                raise CheckpointError(
                    f"state of checkpoint {self.directory}/{step} holds shape {list(got)} at {'/'.join(names)} "
                    f"where the trainer expects {list(want)}{_legacy_hint(names, got, want)}")

    def close(self) -> None:
        self._manager.close()

    def __enter__(self) -> "Checkpointer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _resolve(self, step: int | None) -> int:
        steps = self.steps()
        if step is None:
            if not steps:
                raise CheckpointError(f"no checkpoint in {self.directory}")
            return steps[-1]
        if step not in steps:
            raise CheckpointError(f"no checkpoint of step {step} in {self.directory} (steps: {steps})")
        return step


def _path_names(path) -> tuple[str, ...]:
    """A pytree path as plain names: attribute, dict key or sequence index."""
    return tuple(str(getattr(k, "name", getattr(k, "key", getattr(k, "idx", k)))) for k in path)


def _legacy_hint(names: tuple[str, ...], got: tuple, want: tuple) -> str:
    """The cause of a known layout change, or ''.

    A coupling flow's output layer of D (3K + 1) columns where D (3K - 1) are expected is
    an rq-spline conditioner from before the two edge slopes per dimension, which distrax
    ignores with ``boundary_slopes='identity'``, were dropped (flows/rq_spline.py).
    """
    if len(names) < 3 or names[-3:-1] != ("coupling", "out") or len(got) != len(want) or got[:-1] != want[:-1]:
        return ""
    dim, rest = divmod(got[-1] - want[-1], 2)
    if rest or dim < 1 or want[-1] % dim or (want[-1] // dim + 1) % 3:
        return ""
    bins = (want[-1] // dim + 1) // 3
    return (f": an rq-spline flow saved with the earlier {3 * bins + 1} conditioner outputs per dimension, "
            f"{3 * bins - 1} now (the two unused edge slopes were dropped); delete the columns "
            f"legacy_edge_slope_columns({dim}, {bins}) of flowps_jax/flows/rq_spline.py from that layer "
            f"(and its optimiser moments) or train again")


def _abstract(leaf: Any) -> jax.ShapeDtypeStruct:
    """A restore target on this process's default device.

    The sharding is explicit so that a checkpoint written on another topology (trained on a
    GPU, sampled on a CPU machine) restores onto the devices at hand; without it orbax
    refuses with "Topology mismatch".
    """
    sharding = getattr(leaf, "sharding", None)
    if sharding is None:
        sharding = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.ShapeDtypeStruct(jax.numpy.shape(leaf), leaf.dtype if hasattr(leaf, "dtype") else
                                jax.numpy.result_type(leaf), sharding=sharding)


def open_checkpointer(workdir: str | os.PathLike, **kwargs) -> Checkpointer:
    """``Checkpointer(workdir, **kwargs)``."""
    return Checkpointer(workdir, **kwargs)


def latest_step(workdir: str | os.PathLike) -> int | None:
    """The latest complete checkpoint step in ``workdir``, or None when there is none."""
    if not os.path.isdir(_directory(workdir)):
        return None
    with Checkpointer(workdir, read_only=True) as ckpt:
        return ckpt.latest_step()


def restore_config(workdir: str | os.PathLike, step: int | None = None) -> dict:
    """The config stored with the latest (or the given) checkpoint of ``workdir``."""
    with Checkpointer(workdir, read_only=True) as ckpt:
        return ckpt.restore_config(step)


def check_config(saved: Mapping[str, Any], requested: Mapping[str, Any], *, ignore: Iterable[str] = (),
                 where: str = "work directory") -> None:
    """Raises ConfigMismatchError unless both configs agree on every key not in ``ignore``."""
    saved = normalise_config(saved)
    requested = normalise_config(requested)
    ignore = set(ignore)
    for key in sorted((set(saved) | set(requested)) - ignore):
        a = saved.get(key, "<unset>")
        b = requested.get(key, "<unset>")
        if a != b:
            raise ConfigMismatchError(
                f"{where} holds a run of another configuration: {key}={json.dumps(a)} there, "
                f"{json.dumps(b)} requested (use another --workdir)"
            )
