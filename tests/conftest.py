"""Suite-wide settings.

The tests check maths to float32 round-off (round trips, log-dets against jax.jacfwd,
MJX against MuJoCo). On NVIDIA Ampere and newer, XLA's DEFAULT float32 matmul precision
runs dots in TF32 (10 mantissa bits, relative error ~5e-4 per operand), far above
those tolerances; the tests therefore run every dot at full float32 ("highest"). On
CPU this changes nothing (XLA:CPU computes float32 dots in float32 either way). TF32
speed is a benchmark option (benchmarks/gpu.sh tf32, the grasp_sim tf32 preset).
An explicit JAX_DEFAULT_MATMUL_PRECISION in the environment is kept.

Compiled programs are shared through JAX's persistent compilation cache, in a temporary
directory of the run (removed at its end) and every program, however quick to compile:
a program that two tests (two jit objects, or a test and a command line it runs as a
subprocess, which inherits the directory through the environment) lower to the same HLO
is compiled once. The cached executable is the very program a fresh compile produces, so
no check is weakened by it. An explicit JAX_COMPILATION_CACHE_DIR in the environment is
kept (with its own thresholds).

XLA:CPU compiles the suite's programs with its elemental fusion emitter rather than the
newer MLIR fusion emitters (``--xla_cpu_use_fusion_emitters=false``, appended to XLA_FLAGS
and so passed on to the command lines): the programs are the same fusions, compiled about
40% faster (a trainer's ``run_chunk``: 17 s -> 10 s; tests/test_train.py with
tests/test_grasp.py: 533 s -> 304 s on the 2-core machine). Arithmetic is IEEE float32
under both; the two emitters approximate exp, log and tanh differently within float32
round-off, below every tolerance here. jaxlib 0.11 has no such option (its XLA aborts on the
unknown flag), so the flag is set only under older versions. An XLA_FLAGS from outside that sets the option
keeps it; the flag names an XLA:CPU option and leaves a GPU backend alone.

Shared helpers: tests/cli_driver.py runs many command lines of one script in one
interpreter (``drive``), so a test of many bad flags pays for one JAX import, not one per
line; tests/jaxpr_calls.py lists the jitted calls inside a traced program (what a vmapped
rollout calls, at which shapes). The suite has to stay fast on a 2-core CPU machine (README's
test command): a test shares compiled programs through module-scoped fixtures (one trainer,
one jitted chunk per configuration, reused by every case and test that runs that
configuration).
"""

import atexit
import os
import shutil
import tempfile

import jax

if not os.environ.get("JAX_DEFAULT_MATMUL_PRECISION"):
  jax.config.update("jax_default_matmul_precision", "highest")


def _share_compiled_programs():
  """Points JAX's persistent compilation cache at a fresh temporary directory of this process.

  Each pytest process (every xdist worker) gets its own directory: JAX writes a cache entry
  in place, not atomically, so two workers sharing one could read each other's half-written
  entries. A directory inherited from a parent pytest process (the xdist controller) is
  therefore replaced, one given from outside is kept.
  """
  given = os.environ.get("JAX_COMPILATION_CACHE_DIR")
  if given and given != os.environ.get(_OWN_CACHE):
    return
  path = tempfile.mkdtemp(prefix="flowps_jax_test_cache_")
  atexit.register(shutil.rmtree, path, ignore_errors=True)
  os.environ[_OWN_CACHE] = path
  settings = {"jax_compilation_cache_dir": path, "jax_persistent_cache_min_compile_time_secs": 0,
              "jax_persistent_cache_min_entry_size_bytes": 0}
  for name, value in settings.items():
    os.environ[name.upper()] = str(value)  # for the command lines the tests run as subprocesses
    try:
      jax.config.update(name, value)
    except AttributeError:  # an option this jax does not have: its default stays
      pass


def _compile_with_the_elemental_emitter():
  """Appends --xla_cpu_use_fusion_emitters=false to XLA_FLAGS (module docstring).

  XLA reads XLA_FLAGS when the first backend starts, after this conftest has run. jaxlib
  0.11 no longer has the option, and XLA aborts the process at start on an unknown flag in
  XLA_FLAGS (every test, and every command line the tests run, dies silently), so the flag
  is added only under an older jaxlib.
  """
  if jax.__version_info__ >= (0, 11):
    return
  flags = os.environ.get("XLA_FLAGS", "")
  if "xla_cpu_use_fusion_emitters" not in flags:
    os.environ["XLA_FLAGS"] = f"{flags} --xla_cpu_use_fusion_emitters=false".strip()


_compile_with_the_elemental_emitter()
_OWN_CACHE = "FLOWPS_JAX_TEST_CACHE_DIR"  # the directory this suite made (not one given from outside)
_share_compiled_programs()
