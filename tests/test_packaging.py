"""`pip install .` (not editable) gives a package that works from any directory.

The wheel is built the way `pip install .` builds it (an isolated build with the backend of
pyproject.toml's [build-system]) from a copy of the source tree, installed without its
dependencies (they are this environment's) into a fresh --target folder and imported from a
working directory that has no models/: the MJCF scene and the shipped policies must come out
of the wheel's package data (envs/models), not out of the source tree.
"""

import os
import shutil
import subprocess
import sys
import tomllib
import zipfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# What a copy of the tree for the build leaves out: VCS data, build outputs, run directories.
_NOT_SOURCE = shutil.ignore_patterns(".git", "build", "*.egg-info", "__pycache__", ".pytest_cache",
                                     ".hypothesis", "runs", "gpu_runs", "gpu_out", ".whl", "*.png")


def _pyproject():
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as fh:
        return tomllib.load(fh)


def test_pyproject_lists_every_package_of_the_tree():
    declared = set(_pyproject()["tool"]["setuptools"]["packages"])
    found = {os.path.relpath(d, ROOT).replace(os.sep, ".")
             for top in ("flowps_jax", "envs", "experiments")
             for d, _, files in os.walk(os.path.join(ROOT, top)) if "__init__.py" in files}
    assert declared - {"envs.models"} == found, f"pyproject.toml's packages {sorted(declared)} vs the tree's {sorted(found)}"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=_NOT_SOURCE)
    run = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp / "dist"), str(src)],
                         capture_output=True, text=True)
    if run.returncode and "satisfies the requirement setuptools" in run.stdout + run.stderr:
        pytest.skip("the build backend (pyproject.toml's [build-system]) cannot be fetched: no package index here")
    assert run.returncode == 0, f"pip wheel failed:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}"
    (path,) = (tmp / "dist").glob("flowps_jax-*.whl")
    return path


def test_wheel_ships_the_scene_and_the_policies(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    models = os.path.join(ROOT, "models")
    expected = {"envs/models/" + os.path.relpath(os.path.join(d, f), models).replace(os.sep, "/")
                for d, _, files in os.walk(models) for f in files if not f.endswith(".png")}
    assert "envs/models/grasp_scene.xml" in expected and any("/checkpoints/" in n for n in expected)
    missing = sorted(expected - names)
    assert not missing, f"the wheel lacks {len(missing)} files of models/, e.g. {missing[:3]}"


def test_installed_wheel_builds_grasp3_and_loads_a_shipped_policy_from_another_directory(wheel, tmp_path):
    site, cwd = tmp_path / "site", tmp_path / "elsewhere"
    cwd.mkdir()
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-compile", "--target", str(site),
                    str(wheel)], check=True, capture_output=True)
    script = """
import os, sys
import numpy as np
import envs
from envs import grasp_model
from experiments.sample import load_run

site = sys.argv[1]
import experiments.sample
assert envs.__file__.startswith(site) and experiments.sample.__file__.startswith(site), envs.__file__
assert grasp_model.SCENE_XML == os.path.join(site, "envs", "models", "grasp_scene.xml"), grasp_model.SCENE_XML
target = envs.make_target("grasp3", backend="mujoco")
reward = np.asarray(target.reward(np.zeros((2, 3), np.float32)))
assert reward.shape == (2,) and np.all(np.isfinite(reward)), reward
cfg, built, state = load_run("models/grasp3", "mujoco")
assert cfg.target == "grasp3"
print("ok")
"""
    # the wheel first; what PYTHONPATH held (e.g. the GPU recipe's carried wheels) after it, less the tree
    kept = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and os.path.abspath(p) != ROOT]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site)] + kept), "JAX_PLATFORMS": "cpu"}
    run = subprocess.run([sys.executable, "-c", script, str(site)], cwd=cwd, env=env, capture_output=True, text=True)
    assert run.returncode == 0 and run.stdout.strip().endswith("ok"), run.stderr[-3000:]


def test_sample_reads_models_name_from_the_package_only_when_the_cwd_has_none(tmp_path, monkeypatch):
    from envs.grasp_model import MODELS_DIR
    from experiments.sample import _shipped

    monkeypatch.chdir(tmp_path)
    assert _shipped("models/grasp3") == os.path.join(MODELS_DIR, "grasp3")
    assert _shipped("models/nope") == "models/nope" and _shipped("runs/grasp3") == "runs/grasp3"
    (tmp_path / "models" / "grasp3").mkdir(parents=True)
    assert _shipped("models/grasp3") == "models/grasp3"
