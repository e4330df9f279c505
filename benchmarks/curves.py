"""Small helpers the benchmarks that train in evaluated chunks share (gmm_rot.py, grasp_pose.py,
results_analytic.py): the chunks of a run, the first evaluation that meets a goal, and a flag of
comma-separated numbers."""

from __future__ import annotations

from typing import Iterator, Optional

import numpy as np

from experiments import configs

__all__ = ["chunks", "first_meeting", "float_tuple"]


def chunks(total: int, every: int) -> Iterator[tuple[int, int]]:
    """(size, epochs done after it) of consecutive chunks of at most ``every`` epochs up to ``total``."""
    done = 0
    while done < total:
        size = min(every, total - done)
        done += size
        yield size, done


def first_meeting(evaluations, ok) -> Optional[int]:
    """Reward evaluations at the first record whose ``ok`` is true (None if none is)."""
    idx = np.flatnonzero(ok)
    return int(evaluations[idx[0]]) if idx.size else None


def float_tuple(name: str, text: str, form: str) -> Optional[tuple[float, ...]]:
    """The comma-separated numbers ``text`` of flag ``name`` as a tuple of floats (None when it is
    empty); ConfigError naming ``form`` (e.g. "w0,epochs") when one is not a number. The ranges
    are checked where the tuple lands, in ``configs.validate``."""
    if not text.strip():
        return None
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise configs.ConfigError(f"--{name} must be {form}, got {text!r}") from None
