"""Suite-wide settings.

The tests check maths to float32 round-off (round trips, log-dets against jax.jacfwd,
MJX against MuJoCo). On NVIDIA Ampere and newer, XLA's DEFAULT float32 matmul precision
runs dots in TF32 (10 mantissa bits, relative error ~5e-4 per operand), far above
those tolerances; the tests therefore run every dot at full float32 ("highest"). On
CPU this changes nothing (XLA:CPU computes float32 dots in float32 either way). TF32
speed is a benchmark option (benchmarks/gpu.sh tf32, the grasp_sim tf32 preset).
An explicit JAX_DEFAULT_MATMUL_PRECISION in the environment is kept.

Shared helpers: tests/cli_driver.py runs many command lines of one script in one
interpreter (``drive``), so a test of many bad flags pays for one JAX import, not one per
line. The suite has to stay fast on a 2-core CPU machine (README's test command): a test
shares compiled programs through module-scoped fixtures (one trainer, one jitted chunk per
configuration, reused by every case and test that runs that configuration).
"""

import os

import jax

if not os.environ.get("JAX_DEFAULT_MATMUL_PRECISION"):
  jax.config.update("jax_default_matmul_precision", "highest")
