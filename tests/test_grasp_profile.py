"""benchmarks/grasp_profile.py: bad flags are one-line errors (exit 2) before any simulation.

(The profile itself is a benchmark: it runs on the GPU machine and checks its own states against
plain MuJoCo, printing the one-step difference.)"""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize("args, message", [
    (["--batch=0"], "grasp_profile.py: error: --batch must be >= 1, got 0"),
    (["--batch=4", "--at_step=999"], "grasp_profile.py: error: --at_step must be in [0, 70), got 999"),
])
def test_bad_flags_are_one_line_errors(args, message):
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "grasp_profile.py"), *args],
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == message
    assert "Traceback" not in proc.stderr
