"""The JSON files the experiment and benchmark scripts write: whole records, written atomically,
and JSON-lines metrics logs."""

from __future__ import annotations

import contextlib
import json
import os

__all__ = ["read_jsonl", "write_json"]


def read_jsonl(path: str) -> list[dict]:
    """The records of a JSON-lines file (a missing file has none)."""
    if not os.path.exists(path):
        return []
    with open(path) as fh:
        return [json.loads(line) for line in fh if line.strip()]


def write_json(path: str, obj, **dump_kw) -> None:
    """Writes ``obj`` as JSON to ``path`` atomically (a temporary file beside it, then a rename),
    so that an interrupted write leaves the old file, never a truncated one. ``dump_kw`` go to
    json.dump (default: indent 2, sorted keys)."""
    tmp = path + ".tmp"
    try:
        with open(tmp, "w") as fh:
            json.dump(obj, fh, **({"indent": 2, "sort_keys": True} | dump_kw))
            fh.write("\n")
    except BaseException:
        with contextlib.suppress(FileNotFoundError):  # open() itself may have failed
            os.remove(tmp)
        raise
    os.replace(tmp, path)
