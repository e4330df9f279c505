"""The dependency set the project is tested with: write it, and compare an installed set with it.

    python3 tools/lock.py refresh              # re-resolve pyproject.toml afresh, rewrite the locks
    python3 tools/lock.py refresh --installed  # lock the set installed now instead (after testing it)
    python3 tools/lock.py check [-v]           # the installed set against this Python's lock

Two lock files in ``requirements/``, both written by ``refresh`` on the CI's Python (3.11):

* ``lock-py3.11.txt`` (scope ``full``): every package that pyproject.toml's dependencies and
  ``test`` extra pull in on the CI machine (Linux x86_64, CPU), at one version each. setup.sh
  installs with it as pip constraints, so CI tests exactly this set.
* ``lock-py3.12.txt`` (scope ``carried``): the GPU machine (Python 3.12) comes with jax 0.11
  (CUDA), flax, optax, orbax-checkpoint, chex, absl-py, tqdm, rich, matplotlib and pytest
  installed (``GPU_IMAGE``); the GPU recipe (``benchmarks/gpu.sh wheels``) carries the rest as
  wheels, at the versions of the 3.11 lock: the dependency closure of the project less the
  closure of ``GPU_IMAGE``.

``check`` (and tests/test_lock.py) finds the lock of the running Python and fails, printing
installed and locked versions, when

* a requirement of pyproject.toml does not hold (a pin such as mujoco==4.0.1, or a range such
  as jax<0.12): on every Python;
* a locked package is missing or at another version;
* and for a ``full`` lock also when a package of the installed closure is not in the lock.

A ``carried`` lock is checked only on what the project installs there, because the image's own
packages (jax 0.11.2 CUDA and its kin) are not the project's to pin; ``check -v`` prints them
all, so a GPU run's log records the whole set it tested.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata as md
import json
import os
import subprocess
import sys
import tempfile
import tomllib

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOCK_DIR = os.path.join(ROOT, "requirements")
CI_PYTHON = "3.11"
GPU_PYTHON = "3.12"
#: What the GPU machine's image provides (with its own dependencies): not carried, not pinned.
GPU_IMAGE = ("jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "chex", "absl-py", "tqdm", "rich",
             "matplotlib", "pytest")

_HEADERS = {
    "full": f"""\
# The dependency set known to pass on Python {CI_PYTHON} (Linux x86_64, CPU; what CI runs): every
# package that pyproject.toml's dependencies and test extra pull in, at one version each.
# setup.sh installs with this file as pip constraints; tests/test_lock.py fails when the
# installed set differs. Refresh: python3 tools/lock.py refresh, then bash .ci/run.
""",
    "carried": f"""\
# The packages the GPU recipe carries as wheels to the GPU machine (Python {GPU_PYTHON}), at the
# versions of lock-py{CI_PYTHON}.txt: the project's dependency closure less what the machine's
# image provides ({', '.join(GPU_IMAGE)}
# and their direct dependencies).
# benchmarks/gpu.sh wheels downloads them; tests/test_lock.py checks them there.
# Written by python3 tools/lock.py refresh (from lock-py{CI_PYTHON}.txt).
""",
}


def python_version() -> str:
    return "%d.%d" % sys.version_info[:2]


def lock_path(python: str | None = None) -> str:
    return os.path.join(LOCK_DIR, f"lock-py{python or python_version()}.txt")


def project_requirements() -> list[Requirement]:
    """pyproject.toml's dependencies and its test extra (what setup.sh installs)."""
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as fh:
        project = tomllib.load(fh)["project"]
    return [Requirement(r) for r in project["dependencies"] + project["optional-dependencies"]["test"]]


def read_lock(path: str) -> tuple[str, dict[str, str]]:
    """(scope, {canonical name: version}) of a lock file."""
    scope, pins = None, {}
    with open(path) as fh:
        for line in fh:
            line = line.strip()
            if line.startswith("# scope:"):
                scope = line.split(":", 1)[1].strip()
            elif line and not line.startswith("#"):
                name, version = line.split("==")
                pins[canonicalize_name(name)] = version
    if scope not in _HEADERS:
        raise ValueError(f"{path}: no '# scope: full' or '# scope: carried' line (got {scope!r})")
    return scope, pins


def write_lock(path: str, scope: str, pins: dict[str, str]) -> None:
    lines = [_HEADERS[scope], f"# written {datetime.date.today().isoformat()}\n", f"# scope: {scope}\n"]
    lines += [f"{name}=={pins[name]}\n" for name in sorted(pins)]
    with open(path, "w") as fh:
        fh.writelines(lines)


def closure(roots, graph, environment=None, stop=frozenset()) -> set[str]:
    """Canonical names of roots and of all they require, directly or not, short of ``stop``.

    ``graph`` maps a canonical name to its requirement strings (absent: not installed);
    markers are evaluated in ``environment`` (default: this interpreter's) with the extras
    asked for.
    """
    env = {**default_environment(), **(environment or {})}
    seen: dict[str, set[str]] = {}  # name -> the extras followed so far
    todo = list(roots)
    while todo:
        req = todo.pop()
        name = canonicalize_name(req.name)
        if name in stop or (name in seen and req.extras <= seen[name]):
            continue
        extras = seen.setdefault(name, set())
        new = ({""} | req.extras) - extras
        extras |= new
        for child in map(Requirement, graph.get(name) or ()):
            if _wanted(child, env, new):
                todo.append(child)
    return set(seen)


def _wanted(req: Requirement, env: dict, extras) -> bool:
    """Whether ``req`` applies in ``env`` for one of ``extras`` ("" for none)."""
    return req.marker is None or any(req.marker.evaluate({**env, "extra": e}) for e in extras)


def installed_graph():
    """({canonical name: version}, {canonical name: requirement strings}) of what is importable."""
    versions, graph = {}, {}
    for dist in md.distributions():
        name = canonicalize_name(dist.metadata["Name"] or "")
        if name and name not in versions:  # the first on sys.path wins, as for imports
            versions[name], graph[name] = dist.version, dist.requires or []
    return versions, graph


def carried(pins: dict[str, str], graph) -> dict[str, str]:
    """The GPU recipe's share of a full lock, on Python 3.12.

    What the project's closure needs beyond ``GPU_IMAGE`` and the image packages' direct
    requirements (numpy, scipy, ml_dtypes, ...: the image has them, and a carried copy would
    shadow the one its jaxlib was built with), not looking inside the image's packages.
    """
    env = {"python_version": GPU_PYTHON, "python_full_version": GPU_PYTHON + ".0"}
    image = {canonicalize_name(n) for n in GPU_IMAGE}
    full_env = {**default_environment(), **env}
    provided = {canonicalize_name(r.name) for n in image for r in map(Requirement, graph.get(n) or ())
                if _wanted(r, full_env, {""})}
    return {n: pins[n] for n in closure(project_requirements(), graph, env, stop=image | provided)}


def check(path: str | None = None, verbose: bool = False) -> tuple[list[str], str]:
    """(problems, report) of the installed set against the lock at ``path`` (this Python's)."""
    path = path or lock_path()
    scope, pins = read_lock(path)
    versions, graph = installed_graph()
    roots = {canonicalize_name(r.name): r for r in project_requirements()}
    needed = closure(roots.values(), graph)
    checked = needed | set(pins) if scope == "full" else set(roots) | set(pins)
    rows, problems = [], []
    for name in sorted(needed | set(pins)):
        have, want, req = versions.get(name), pins.get(name), roots.get(name)
        note = ""
        if name not in checked:
            pass
        elif have is None:
            note = "not installed"
        elif req is not None and req.specifier and not req.specifier.contains(have, prereleases=True):
            note = f"outside {req}"
        elif want is not None and Version(have) != Version(want):
            note = "differs from the lock"
        elif want is None and scope == "full":
            note = "not in the lock"
        if note:
            problems.append(f"{name}: {note}")
        if note or verbose:
            rows.append((name, have or "-", want or ("(image)" if scope == "carried" else "-"), note))
    width = max([len(r[0]) for r in rows] + [7])
    report = [f"Python {python_version()}, lock {os.path.relpath(path, ROOT)} (scope {scope}):"]
    if rows:
        report.append(f"  {'package':<{width}}  {'installed':<22} {'locked':<22} problem")
        report += [f"  {n:<{width}}  {h:<22} {w:<22} {p}" for n, h, w, p in rows]
    report.append(f"{len(checked)} packages checked, {len(problems)} differ" + ("" if verbose or problems else
                                                                             " (-v lists them all)"))
    if problems:
        report.append("Bring the set back with `bash setup.sh`; if the new set is the one to keep, test it and "
                      "refresh the lock (`python3 tools/lock.py refresh --installed`).")
    return problems, "\n".join(report)


def resolved_graph():
    """({canonical name: version}, graph) of a fresh resolution of pyproject.toml (pip, dry run)."""
    with tempfile.TemporaryDirectory() as tmp:
        report = os.path.join(tmp, "report.json")
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--dry-run", "--ignore-installed",
                        "--report", report] + [str(r) for r in project_requirements()], check=True)
        with open(report) as fh:
            items = json.load(fh)["install"]
    versions = {canonicalize_name(i["metadata"]["name"]): i["metadata"]["version"] for i in items}
    graph = {canonicalize_name(i["metadata"]["name"]): i["metadata"].get("requires_dist", []) for i in items}
    return versions, graph


def refresh(installed: bool) -> None:
    if python_version() != CI_PYTHON:
        raise SystemExit(f"lock.py: error: refresh runs on the CI's Python {CI_PYTHON}, not {python_version()}")
    versions, graph = installed_graph() if installed else resolved_graph()
    needed = closure(project_requirements(), graph)
    missing = sorted(n for n in needed if n not in versions)
    if missing:
        raise SystemExit(f"lock.py: error: not installed: {', '.join(missing)} (run bash setup.sh first)")
    os.makedirs(LOCK_DIR, exist_ok=True)
    old = read_lock(lock_path(CI_PYTHON))[1] if os.path.exists(lock_path(CI_PYTHON)) else {}
    pins = {n: versions[n] for n in needed}
    write_lock(lock_path(CI_PYTHON), "full", pins)
    write_lock(lock_path(GPU_PYTHON), "carried", carried(pins, graph))
    for name in sorted(set(old) | set(pins)):
        if old.get(name) != pins.get(name):
            print(f"{name}: {old.get(name, '-')} -> {pins.get(name, '-')}")
    print(f"wrote {lock_path(CI_PYTHON)} ({len(pins)} packages) and {lock_path(GPU_PYTHON)}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="lock.py", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ref = sub.add_parser("refresh", help="rewrite the locks from a fresh resolution of pyproject.toml")
    ref.add_argument("--installed", action="store_true", help="lock the set installed now instead")
    chk = sub.add_parser("check", help="compare the installed set with this Python's lock")
    chk.add_argument("-v", "--verbose", action="store_true", help="print every package, not only the differences")
    args = parser.parse_args(argv)
    if args.command == "refresh":
        refresh(args.installed)
        return 0
    if not os.path.exists(lock_path()):
        print(f"lock.py: error: no lock for Python {python_version()} ({lock_path()})", file=sys.stderr)
        return 1
    problems, report = check(verbose=args.verbose)
    print(report)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
