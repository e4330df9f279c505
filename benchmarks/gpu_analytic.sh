#!/usr/bin/env bash
# GPU calls of issue 3 (one 10-minute device command each; results in benchmarks/results_analytic.md).
#   bash benchmarks/gpu_analytic.sh results SECONDS [GROUPS]  # the "results to reach" at the thesis budget
#   bash benchmarks/gpu_analytic.sh sweeps SECONDS [GROUPS]   # the thesis's sweeps and gmm40
#   bash benchmarks/gpu_analytic.sh tf32 SECONDS              # sweep.py, default vs highest matmul precision
# RA_FLAGS adds flags to results_analytic (e.g. RA_FLAGS=--variants=tuned, RA_FLAGS=--time_scale=0.5).
# Each group writes $OUT/ra/<group>.json (with --variants: <group>-<variants>.json) as soon as it
# ends, so a run cut by the time limit keeps the finished groups.
set -u
out=${OUT:-gpu_out}; mkdir -p "$out/ra"
export PYTHONUNBUFFERED=1
phase=$1; limit=$2; shift 2

results_analytic() {
  timeout "$limit" python3 -m benchmarks.results_analytic --experiments="$1" --out_dir="$out/ra" \
    ${RA_FLAGS:-} > "$out/ra/log_$phase.txt" 2>&1
  echo "rc=$?"
  grep -v '^[IWE][0-9]' "$out/ra/log_$phase.txt" | tail -n 150
}

case $phase in
  results) results_analytic "${1:-gmm,sparse_gmm,planar2,planar7_noprior,planar7}" ;;
  sweeps) results_analytic "${1:-gmm40,entropy_speed,inner_iters,beta,fresh_inner}" ;;
  tf32)
    for p in default highest; do
      echo "== jax_default_matmul_precision=$p"
      JAX_DEFAULT_MATMUL_PRECISION=$p timeout $((limit / 2)) python3 -m benchmarks.sweep 2>&1 \
        | grep -v '^[IWE][0-9]' | tee "$out/sweep_$p.log" | tail -n 12
    done ;;
  *) echo "gpu_analytic.sh: error: unknown phase $phase (results, sweeps, tf32)" >&2; exit 2 ;;
esac
