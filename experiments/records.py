"""The JSON files the experiment and benchmark scripts write: whole records, written atomically,
JSON-lines metrics logs, and the command line a record names."""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import sys

__all__ = ["command_line", "read_jsonl", "write_json"]

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_FROM_MAIN = object()


def command_line(argv=None, main_module=_FROM_MAIN) -> str:
    """The command that reproduces this process, as a user types it from the repository root.

    ``python -m NAME ARGS`` for a module run with ``-m`` (``sys.argv[0]`` is then the absolute
    path of the module's file, which names the checkout it ran in, not the command), else
    ``python PATH ARGS`` with the script's path relative to the root when it lies inside it.
    Arguments are shell-quoted. ``argv`` (default ``sys.argv``) and ``main_module`` (default:
    the name ``__main__`` was imported under, None for a script run by its path) are for tests.
    """
    argv = list(sys.argv if argv is None else argv) or [""]
    if main_module is _FROM_MAIN:
        spec = getattr(sys.modules.get("__main__"), "__spec__", None)
        main_module = spec.name if spec is not None else None
    if main_module:
        head = ["python", "-m", main_module.removesuffix(".__main__")]
    else:
        script = os.path.abspath(argv[0])
        head = ["python", os.path.relpath(script, _ROOT) if script.startswith(_ROOT + os.sep) else argv[0]]
    return " ".join(head + [shlex.quote(a) for a in argv[1:]])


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
