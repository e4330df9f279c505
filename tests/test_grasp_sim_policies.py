"""benchmarks/grasp_sim.py ``--policies``: the agreement counts on a policy's samples, and its flag errors."""

import os
import subprocess
import sys

import numpy as np

from benchmarks import grasp_sim

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_policy_agreement_counts_by_start_class():
    """Hand-made verdicts: 8 samples, 2 starting in penetration; the shares of all and of the 6 free."""
    mjx = np.array([1, 1, 0, 0, 1, 0, 0, 0], bool)
    ref = np.array([1, 0, 1, 0, 1, 0, 0, 0], bool)
    pen = np.array([0, 0, 0, 0, 0, 0, 1, 1], bool)
    x = np.zeros((8, 7), np.float32)

    def rollout(xb):  # MJX's batch: (reward, success, info), the batch fixed at the chunk
        start = int(xb[0, 0])
        return None, mjx[start:start + len(xb)], None

    x[:, 0] = np.arange(8)  # each row knows its index, so the fake rollout returns its flags
    runner = lambda xa: (None, ref, {"start_penetration": pen})  # noqa: E731
    out = grasp_sim.policy_agreement(rollout, runner, x, chunk=4)
    assert out["start_penetration"] == 0.25 and out["free_count"] == 6
    assert out["all_agree"] == 6 / 8 and out["free_agree"] == 4 / 6
    assert out["free_success_mjx"] == 3 / 6 and out["free_success_mujoco"] == 3 / 6
    assert out["free_mjx_only"] == 1 / 6 and out["free_mujoco_only"] == 1 / 6
    assert out["all_mjx_only"] == 1 / 8 and out["all_success_mujoco"] == 3 / 8


def test_policies_flag_errors_are_one_line():
    cases = ((["--policies=/nonexistent/run"], "--policies: no such work directory '/nonexistent/run'", 2),
             (["--policies=models/grasp7", "--policy_samples=0"], "--policy_samples must be >= 1, got 0", 2),
             # a directory that holds no run: the checkpoint reader's message, exit 1 as in experiments.sample
             (["--policies=docs"], f"no checkpoint directory {os.path.join(ROOT, 'docs', 'checkpoints')}", 1))
    for args, message, code in cases:
        res = subprocess.run([sys.executable, "benchmarks/grasp_sim.py", "--skip_timing", "--agreement=0", *args],
                             cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert res.returncode == code
        assert res.stderr.strip().splitlines()[-1] == f"grasp_sim.py: error: {message}"
        assert "Traceback" not in res.stderr
