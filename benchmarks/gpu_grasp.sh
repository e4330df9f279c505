#!/usr/bin/env bash
# GPU calls of issues 5 and 7 (one 10-minute device command each; see BENCHMARKS.md).
#   bash benchmarks/gpu_grasp.sh train7 SECONDS   # grasp7 training, resumes from gpu_runs/grasp7
#   bash benchmarks/gpu_grasp.sh train3 SECONDS   # grasp3 training (current physics)
#   bash benchmarks/gpu_grasp.sh sim SECONDS      # grasp_sim benchmark (simulator alone)
#   bash benchmarks/gpu_grasp.sh sample NAME      # top-25 x 10 re-tries + de-biased ranking
# Work directories live in gpu_runs/ (git-ignored, carried back and forth as needed);
# logs and tarballs go to $OUT.
set -u
out=${OUT:-gpu_out}; mkdir -p "$out" gpu_runs
export PYTHONUNBUFFERED=1
phase=$1; shift
case $phase in
  train7)
    timeout "$1" python3 -m experiments.train --target=grasp7 --epochs=${G7_EPOCHS:-3000} --chunk=50 \
      --checkpoint_every=50 --keep_checkpoints=2 --alpha_start=1.0 --alpha_end=0.5 \
      --decay_epochs=${G7_DECAY:-1000} --beta=1.0 --pretrain_steps=1000 --workdir=gpu_runs/grasp7 \
      --noprogress 2>&1 | grep -v -i warp | tee "$out/train7.log" | tail -n 8
    ;;
  train3)
    timeout "$1" python3 -m experiments.train --target=grasp3 --epochs=${G3_EPOCHS:-300} --chunk=50 \
      --checkpoint_every=50 --keep_checkpoints=2 --alpha_start=1.0 --alpha_end=0.5 \
      --decay_epochs=${G3_DECAY:-150} --beta=1.0 --pretrain_steps=1000 --workdir=gpu_runs/grasp3 \
      --noprogress 2>&1 | grep -v -i warp | tee "$out/train3.log" | tail -n 8
    ;;
  sim)
    timeout "$1" python3 benchmarks/grasp_sim.py --presets=${SIM_PRESETS:-default,it4_ls4,lean,tf32} \
      --batches=2000 --first_only_batches=8192 --agreement=2000 --repeats=3 \
      --json="$out/grasp_sim.jsonl" 2>&1 | grep -v -i warp | tee "$out/grasp_sim.log" | tail -n 14
    ;;
  sample)
    name=$1
    python3 -m experiments.sample --workdir=gpu_runs/$name --num_samples=2000 --reevaluate \
      --top_k=25 --retries=10 --out="$out/${name}_samples.npz" 2>&1 | grep -v -i warp \
      | tee "$out/sample_$name.log" | tail -n 20
    ;;
  *) echo "unknown phase $phase" >&2; exit 2;;
esac
