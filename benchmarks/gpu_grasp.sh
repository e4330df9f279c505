#!/usr/bin/env bash
# GPU calls of issues 5 and 7 (one 10-minute device command each; see BENCHMARKS.md).
#   bash benchmarks/gpu_grasp.sh train7 SECONDS   # grasp7 training (gpu_runs/grasp7b's settings)
#   bash benchmarks/gpu_grasp.sh train3 SECONDS   # grasp3 training (current physics)
#   bash benchmarks/gpu_grasp.sh sim SECONDS      # grasp_sim benchmark (simulator alone)
#   bash benchmarks/gpu_grasp.sh sample NAME      # top-25 x 10 re-tries + de-biased ranking
# Training resumes from its work directory in gpu_runs/ (git-ignored, carried back and forth
# as needed) when it holds a checkpoint; logs and tarballs go to $OUT.
set -u
out=${OUT:-gpu_out}; mkdir -p "$out" gpu_runs
export PYTHONUNBUFFERED=1
phase=$1; shift

# train NAME SECONDS FLAGS...: experiments.train with the flags shared by both tasks
train() {
  local name=$1 limit=$2; shift 2
  timeout "$limit" python3 -m experiments.train --chunk=50 --checkpoint_every=50 \
    --keep_checkpoints=2 --alpha_start=1.0 --alpha_end=0.5 --pretrain_steps=1000 \
    --workdir="gpu_runs/$name" --noprogress "$@" 2>&1 | grep -v -i warp \
    | tee "$out/train_$name.log" | tail -n 8
}

case $phase in
  train7)
    train grasp7b "$1" --target=grasp7 --target_kwargs=success_low=0.0001,reward_v=0.0001 \
      --epochs=${G7_EPOCHS:-1400} --decay_epochs=${G7_DECAY:-400} --beta=1.0 --flow_lr=0.0003
    ;;
  train3)
    train grasp3 "$1" --target=grasp3 --epochs=${G3_EPOCHS:-300} --decay_epochs=${G3_DECAY:-150} \
      --beta=1.0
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
