"""The installed dependency set is the locked one (requirements/, written by tools/lock.py).

CI installs requirements/lock-py3.11.txt (setup.sh) and so must find exactly it; the GPU
machine (Python 3.12) must find the carried wheels of lock-py3.12.txt at their versions, its
image's own packages only within pyproject.toml's ranges. A drift fails with both versions.
"""

import importlib.util
import os

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

# tools/ is not a package: loaded by path, so that no other "tools" on sys.path can stand in.
LOCK_PY = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools", "lock.py")
_spec = importlib.util.spec_from_file_location("flowps_tools_lock", LOCK_PY)
lock = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(lock)


def test_installed_set_matches_the_lock():
    path = lock.lock_path()
    if not os.path.exists(path):
        pytest.skip(f"no lock for Python {lock.python_version()}: the tested sets are "
                    f"{lock.CI_PYTHON} (CI) and {lock.GPU_PYTHON} (GPU machine)")
    problems, report = lock.check(path)
    if problems:
        pytest.fail(f"the installed packages differ from {os.path.basename(path)}:\n{report}", pytrace=False)


def test_check_reports_a_drift_with_both_versions(tmp_path):
    scope, pins = lock.read_lock(lock.lock_path(lock.CI_PYTHON))
    installed = lock.installed_graph()[0][canonicalize_name("numpy")]
    doctored = {**pins, "numpy": "0.0.1", "not-a-package": "1.0"}
    lock.write_lock(str(tmp_path / "lock.txt"), scope, doctored)
    problems, report = lock.check(str(tmp_path / "lock.txt"))
    assert "numpy: differs from the lock" in problems and "not-a-package: not installed" in problems
    line = next(ln for ln in report.splitlines() if ln.split()[:1] == ["numpy"])
    assert installed in line and "0.0.1" in line


def test_locks_agree_with_pyproject():
    scope, pins = lock.read_lock(lock.lock_path(lock.CI_PYTHON))
    assert scope == "full"
    for req in lock.project_requirements():
        version = pins.get(canonicalize_name(req.name))
        assert version is not None, f"{req.name} is in pyproject.toml but not in the lock"
        assert req.specifier.contains(version, prereleases=True), f"locked {req.name}=={version} is outside {req}"
    gpu_scope, carried = lock.read_lock(lock.lock_path(lock.GPU_PYTHON))
    assert gpu_scope == "carried" and carried
    assert {n: pins.get(n) for n in carried} == carried, "lock-py3.12.txt has versions that lock-py3.11.txt has not"
    for pinned in ("mujoco", "mujoco-mjx", "tfp-nightly", "distrax"):
        assert pinned in carried, f"the GPU recipe does not carry {pinned}"
    assert not {canonicalize_name(n) for n in lock.GPU_IMAGE} & set(carried)


def test_closure_follows_markers_and_extras():
    graph = {"a": ["b>=1", 'c; python_version < "3"', 'd; extra == "x"'], "b": [], "c": [], "d": ["e"], "e": []}
    assert lock.closure([Requirement("a")], graph) == {"a", "b"}
    assert lock.closure([Requirement("a[x]")], graph) == {"a", "b", "d", "e"}
    assert lock.closure([Requirement("a[x]")], graph, stop={"d"}) == {"a", "b"}
    # a name met again with an extra is followed again (pop order: "a" first, then "a[x]")
    assert lock.closure([Requirement("a[x]"), Requirement("a")], graph) == {"a", "b", "d", "e"}
