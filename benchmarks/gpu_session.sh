#!/usr/bin/env bash
# One GPU call for the flow, sweep and grasp-training numbers of BENCHMARKS.md.
# Run on the device machine from the repo root, after installing the carried wheels;
# everything goes to $OUT (or ./gpu_out) and a short summary is printed last.
set -u
out=${OUT:-gpu_out}; mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
step() { local name=$1 limit=$2; shift 2; echo "== $name"; timeout "$limit" "$@" > "$out/$name.log" 2>&1; echo "rc=$?" >> "$out/$name.log"; tail -n 25 "$out/$name.log" | grep -v -i warp; }
step grasp3_train 300 python3 -m experiments.train --target=grasp3 --epochs=${G3_EPOCHS:-400} --chunk=50 \
  --checkpoint_every=200 --alpha_start=1.0 --decay_epochs=${G3_DECAY:-200} --pretrain_steps=1000 \
  --workdir="$out/grasp3" --noprogress
step flows 120 python3 benchmarks/flows.py --quick
step sweep 150 python3 benchmarks/sweep.py
