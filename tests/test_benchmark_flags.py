"""benchmarks/sweep.py and benchmarks/sensitivity.py: bad flags are one-line errors (exit 2), before any work."""

import os
import subprocess
import sys

import pytest


@pytest.mark.parametrize("module, args, message", [
    ("benchmarks.sweep", ["--epochs=-3"], "sweep.py: error: --epochs must be a positive integer, got -3"),
    ("benchmarks.sweep", ["--batch=0"], "sweep.py: error: --batch must be a positive integer, got 0"),
    ("benchmarks.sweep", ["--seeds=0"], "sweep.py: error: --seeds must be a positive integer, got 0"),
    ("benchmarks.sensitivity", ["--epochs=0"], "sensitivity.py: error: --epochs must be a positive integer, got 0"),
])
def test_bad_flags_are_one_line_errors(module, args, message):
    proc = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == message
    assert "Traceback" not in proc.stderr
