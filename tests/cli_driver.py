"""Several command lines of one absl script in one interpreter (shared by the CLI tests).

A fresh Python process pays for importing JAX (and the script's imports) before the script
looks at its flags; a test of many bad command lines would pay it once per line. ``drive``
starts one interpreter for all of them and runs each exactly as its command line does:
absl's ``app.run`` on freshly parsed flags (``flags.FLAGS.unparse_flags()`` between cases),
with the exit code (None, a plain return of 0, counts as 0), stdout and stderr of each captured
separately.
"""

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_DRIVER = r"""
import contextlib, importlib, io, json, sys
from absl import app, flags
name, cases = sys.argv[1], json.loads(sys.argv[2])
module = importlib.import_module(name)
if hasattr(module, "_define_flags"):  # scripts that define their flags only when run as main
    module._define_flags()
prog = name.rsplit(".", 1)[-1] + ".py"
results = []
for args in cases:
    flags.FLAGS.unparse_flags()
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            app.run(module.main, argv=[prog, *args])
        except SystemExit as exit_:
            code = 0 if exit_.code is None else exit_.code
    results.append([code, out.getvalue(), err.getvalue()])
print(json.dumps(results))
"""


def drive(module: str, cases: list, env: dict, timeout: float = 600) -> list:
    """Runs ``python -m module *args`` for each args in ``cases`` in one process (cwd: the repo).

    Returns one [exit code, stdout, stderr] per case, in order.
    """
    res = subprocess.run([sys.executable, "-c", _DRIVER, module, json.dumps(cases)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])
