#!/usr/bin/env bash
# The one entry point for GPU work (BENCHMARKS.md, benchmarks/results_analytic.md). The GPU
# machine runs Python 3.12 with jax 0.11 (CUDA), flax, optax, orbax-checkpoint, chex, absl-py,
# tqdm, rich, matplotlib and pytest installed, and reaches no package index; the rest travels
# as wheels in .whl/, built here from requirements/lock-py3.12.txt:
#   bash benchmarks/gpu.sh wheels                    # here (needs the index): .whl/ for cp312 manylinux x86_64
# On the device machine, from the repo root with .whl/ beside it: every job below first installs
# .whl/ into $FLOWPS_SITE (default /tmp/site; once per set of wheels) and puts it and the repo on
# PYTHONPATH; without .whl/ the environment is taken as it is. Logs go to $OUT (or ./gpu_out).
#   bash benchmarks/gpu.sh tests [PYTEST ARGS]       # the lock check, then pytest (default: the tests that
#                                                    #   need no display: tests -k "not render and not wheel")
#   bash benchmarks/gpu.sh quick                     # grasp3 training, flows.py --quick, sweep.py
#   bash benchmarks/gpu.sh train7 SECONDS            # grasp7 training (gpu_runs/grasp7b's settings)
#   bash benchmarks/gpu.sh train3 SECONDS            # grasp3 training (current physics)
#   bash benchmarks/gpu.sh screen7 SECONDS [VARIANT] # grasp7, 4 seeds, one program: alpha (default) | shaped |
#                                                    #   unscale (benchmarks/grasp_ceiling.md)
#   bash benchmarks/gpu.sh long7 SECONDS             # grasp7 at the thesis budget, 4 seeds in one program, models/grasp7's
#                                                    #   loss; resumes from gpu_runs/long7, returned as $OUT/long7.tar
#   bash benchmarks/gpu.sh late7 SECONDS             # long7 from its latest checkpoint on to 11,000 epochs, unchanged
#                                                    #   and at alpha 0.2 (LATE7_GRID) in one program; gpu_runs/late7
#   bash benchmarks/gpu.sh noise7 SECONDS            # grasp7 as models/grasp7 trains it (1,000 epochs, N7_SEEDS 0,1,2,3 in one
#                                                    #   program), once per --action_noise of N7_NOISE (0,0.01); stops SECONDS/2 - 15
#                                                    #   s into each; $OUT/noise7_<eta>_results.json (the sweep's final yardsticks)
#   bash benchmarks/gpu.sh pose7 SECONDS             # grasp7_pose trained on MJX (resumable, gpu_runs/P7_NAME), then re-checked
#   bash benchmarks/gpu.sh gmmrot SECONDS            # gmm_rot's full run, context encoding GR_K (4) against none, and the baseline
#   bash benchmarks/gpu.sh gmmrotv SECONDS           # gmm_rot's conditional run once per flag set of GR_VARIANTS
#                                                    #   (';'-separated, the first the baseline), GR_FLAGS added to each
#   bash benchmarks/gpu.sh pose SECONDS              # grasp_pose: one grasp3_pose policy for every brick pose (MJX,
#                                                    #   POSE_FLAGS added) against a run per pose; $OUT/grasp_pose.json
#   bash benchmarks/gpu.sh sim SECONDS               # grasp_sim benchmark (simulator alone)
#   bash benchmarks/gpu.sh physics SECONDS           # grasp_physics yardsticks with MJX agreement and speed
#                                                    #   (PHYS_PRESETS, default: default,stiff_elliptic_nostuds_ls2,firm_pads_mu15)
#   bash benchmarks/gpu.sh step7 SECONDS             # grasp_train_step: the grasp7 training step, MJX vs plain
#                                                    #   MuJoCo, 1 and STEP_SEEDS (4) seeds, merged and nested
#   bash benchmarks/gpu.sh profile SECONDS           # grasp_profile: mjx.step's phases at 2,000 attempts
#                                                    #   (PROFILE_TRACE=1: also a jax.profiler trace in $OUT/trace)
#   bash benchmarks/gpu.sh sample NAME               # gpu_runs/NAME: top-25 x 10 re-tries + de-biased ranking
#   bash benchmarks/gpu.sh results SECONDS [GROUPS]  # results_analytic: the "results to reach", thesis budget
#   bash benchmarks/gpu.sh sweeps SECONDS [GROUPS]   # results_analytic: the thesis's sweeps and gmm40
#   bash benchmarks/gpu.sh tf32 SECONDS              # sweep.py, default vs highest matmul precision
# Training (train7, train3) resumes from its work directory in gpu_runs/ (git-ignored, carried
# back and forth as needed) when it holds a checkpoint. Environment: G3_EPOCHS, G3_DECAY
# (quick: 400, 200; train3: 300, 150), G7_EPOCHS, G7_DECAY (1400, 400), S7_EPOCHS, S7_DECAY
# (screen7: 100, 40; S7_SEEDS 0,1,2,3; S7_FLAGS added to the sweep's; its training stops 100 s before SECONDS
# to leave the final yardsticks time), SIM_PRESETS
# (default,it4_ls4,lean,tf32), RA_FLAGS (flags added to results_analytic, e.g. --variants=tuned;
# each group writes $OUT/ra/<group>.json as soon as it ends, so a run cut short keeps those).
set -u
cd "$(dirname "$0")/.."
out=${OUT:-gpu_out}
export PYTHONUNBUFFERED=1
usage="usage: bash benchmarks/gpu.sh wheels|tests|quick|train7|train3|screen7|long7|late7|noise7|pose7|gmmrot|gmmrotv|pose|sim|physics|step7|profile|sample|results|sweeps|tf32 [ARGS]"
[ $# -ge 1 ] || { echo "gpu.sh: error: no job; $usage" >&2; exit 2; }
phase=$1; shift

if [ "$phase" = wheels ]; then
  rm -rf .whl && mkdir .whl
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 -d .whl -r requirements/lock-py3.12.txt || exit 1
  ls .whl && du -sh .whl
  exit 0
fi

# needs NAME N ARGS...: exit 2 with a one-line message unless ARGS holds at least N arguments
needs() { local name=$1 n=$2; shift 2; [ $# -ge "$n" ] || { echo "gpu.sh: error: $name needs $n argument(s); $usage" >&2; exit 2; }; }
case $phase in
  tests|quick) ;;
  train7|train3|screen7|long7|late7|noise7|pose7|gmmrot|gmmrotv|pose|sim|physics|step7|profile|sample|results|sweeps|tf32) needs "$phase" 1 "$@" ;;
  *) echo "gpu.sh: error: unknown job $phase; $usage" >&2; exit 2 ;;
esac

site=${FLOWPS_SITE:-/tmp/site}
if compgen -G ".whl/*.whl" > /dev/null; then
  if [ "$(ls .whl)" != "$(cat "$site/.flowps-wheels" 2>/dev/null)" ]; then
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$site" .whl/*.whl \
      || exit 1
    ls .whl > "$site/.flowps-wheels"
  fi
  export PYTHONPATH="$site:$PWD${PYTHONPATH:+:$PYTHONPATH}"
else
  export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
fi
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null
python3 -c "import sys, jax; print('python', sys.version.split()[0], 'jax', jax.__version__, jax.devices())"

# step NAME SECONDS CMD...: CMD under a time limit into $out/NAME.log, then its tail
step() { local name=$1 limit=$2; shift 2; echo "== $name"; timeout "$limit" "$@" > "$out/$name.log" 2>&1; echo "rc=$?" >> "$out/$name.log"; tail -n 25 "$out/$name.log" | grep -v -i warp; }

# train NAME SECONDS FLAGS...: experiments.train with the flags shared by both grasp tasks
train() {
  local name=$1 limit=$2; shift 2
  mkdir -p gpu_runs
  timeout "$limit" python3 -m experiments.train --chunk=50 --checkpoint_every=50 \
    --keep_checkpoints=2 --alpha_start=1.0 --alpha_end=0.5 --pretrain_steps=1000 \
    --workdir="gpu_runs/$name" --noprogress "$@" 2>&1 | grep -v -i warp \
    | tee "$out/train_$name.log" | tail -n 8
}

# results_analytic SECONDS GROUPS: benchmarks.results_analytic into $out/ra
results_analytic() {
  mkdir -p "$out/ra"
  timeout "$1" python3 -m benchmarks.results_analytic --experiments="$2" --out_dir="$out/ra" \
    ${RA_FLAGS:-} > "$out/ra/log_$phase.txt" 2>&1
  echo "rc=$?"
  grep -v '^[IWE][0-9]' "$out/ra/log_$phase.txt" | tail -n 150
}

case $phase in
  tests)
    [ $# -gt 0 ] || set -- tests -k "not render and not wheel"
    python3 tools/lock.py check -v | tee "$out/lock_check.txt"
    python3 -m pytest -q "$@" 2>&1 | tee "$out/tests.log" | grep -v -i warp | tail -n 40
    exit "${PIPESTATUS[0]}"
    ;;
  quick)
    step grasp3_train 300 python3 -m experiments.train --target=grasp3 --epochs=${G3_EPOCHS:-400} --chunk=50 \
      --checkpoint_every=200 --alpha_start=1.0 --decay_epochs=${G3_DECAY:-200} --pretrain_steps=1000 \
      --workdir="$out/grasp3" --noprogress
    step flows 120 python3 benchmarks/flows.py --quick
    step sweep 150 python3 benchmarks/sweep.py
    ;;
  train7)
    train grasp7b "$1" --target=grasp7 --target_kwargs=success_low=0.0001,reward_v=0.0001 \
      --epochs=${G7_EPOCHS:-1400} --decay_epochs=${G7_DECAY:-400} --beta=1.0 --flow_lr=0.0003
    ;;
  train3)
    train grasp3 "$1" --target=grasp3 --epochs=${G3_EPOCHS:-300} --decay_epochs=${G3_DECAY:-150} \
      --beta=1.0
    ;;
  screen7)
    # grasp7, 4 seeds x 2,000 attempts (MJX), the thesis's schedule (alpha 1.0 -> alpha_end, beta 1, I 12), one
    # program per variant (benchmarks/grasp_ceiling.md): alpha = the thesis's reward, alpha_end 0.5 (the thesis)
    # against 0.125 (no sigma-scaled trap) in the same program; shaped = the shaped reward, alpha_end 0.5 vs 0.25;
    # unscale = the shaped reward with the loss's s f (T = alpha)
    variant=${2:-alpha}
    shaped="--target_kwargs=success_low=0.0001,reward_l=0.009,reward_v=2.5e-05,reward_tilt=2.0,reward_penetration=3.0"
    case $variant in
      alpha) extra=(--grid=alpha_end=0.5,0.125) ;;
      shaped) extra=(--grid=alpha_end=0.5,0.25 "$shaped") ;;
      unscale) extra=(--unscale "$shaped") ;;
      *) echo "gpu.sh: error: screen7 variant must be alpha, shaped or unscale, got $variant" >&2; exit 2 ;;
    esac
    mkdir -p gpu_runs
    timeout "$1" python3 -m experiments.sweep --target=grasp7 --seeds=${S7_SEEDS:-0,1,2,3} \
      --epochs=${S7_EPOCHS:-100} --decay_epochs=${S7_DECAY:-40} --alpha_start=1.0 --beta=1.0 \
      --pretrain_steps=1000 --chunk=10 --checkpoint_every=50 --workdir="gpu_runs/screen7_$variant" \
      --stop_after_s=$(($1 - 100)) --noprogress --nofigures "${extra[@]}" ${S7_FLAGS:-} 2>&1 | grep --line-buffered -v -i warp \
      | tee "$out/screen7_$variant.log" | tail -n 16
    echo "rc=${PIPESTATUS[0]} (124: timed out; 0 after a stop: rerun the same command to resume)"
    cp "gpu_runs/screen7_$variant/metrics.jsonl" "$out/screen7_${variant}_metrics.jsonl" 2>/dev/null
    cp "gpu_runs/screen7_$variant/results.json" "$out/screen7_${variant}_results.json" 2>/dev/null
    ;;
  long7|late7)
    # long7: grasp7, the thesis budget (10,000 epochs x 2,000 attempts per seed, alpha 1.0 -> 0.5 over the first 2,000),
    # seeds L7_SEEDS (0,1,2,3) vmapped in one MJX program (nested vmap rule), with models/grasp7's loss and steps
    # (--unscale, beta 3, flow_lr 3e-4, its reward). late7: that program from long7's latest checkpoint (gpu_runs/long7,
    # carried) to LATE7_EPOCHS (11,000) with the grid LATE7_GRID (alpha_end=0.5,0.2): per seed the unchanged run and the
    # changed ones in one program, same state and keys (sweep.py --init_from). Both stop L7_MARGIN (20) s before SECONDS
    # with a checkpoint (rerun with gpu_runs/<name> carried to go on); the work directory comes back as $OUT/<name>.tar.
    # L7_KWARGS is appended to the target's kwargs (e.g. ",reward_depth=1.0"), L7_NAME (default: the job) names the work
    # directory
    mkdir -p gpu_runs
    name=${L7_NAME:-$phase}
    if [ "$phase" = long7 ]; then
      job=(--epochs=${L7_EPOCHS:-10000})
    else
      job=(--epochs=${LATE7_EPOCHS:-11000} --grid="${LATE7_GRID:-alpha_end=0.5,0.2}" --init_from=gpu_runs/long7)
    fi
    timeout "$1" python3 -m experiments.sweep --target=grasp7 --target_kwargs=vmap=nested,success_low=0.0001,reward_l=0.009,reward_v=0.000025${L7_KWARGS:-} \
      --seeds=${L7_SEEDS:-0,1,2,3} --decay_epochs=2000 --alpha_start=1.0 \
      --alpha_end=0.5 --beta=3 --flow_lr=0.0003 --unscale --pretrain_steps=1000 --chunk=50 \
      --checkpoint_every=500 "${job[@]}" --workdir="gpu_runs/$name" --stop_after_s=$(($1 - ${L7_MARGIN:-20})) --noprogress \
      --nofigures 2>&1 | grep --line-buffered -v -i warp | tee "$out/$name.log" | tail -n 16
    echo "rc=${PIPESTATUS[0]} (124: timed out; 0 after a stop: rerun the same command to resume)"
    tar -cf "$out/$name.tar" -C gpu_runs "$name"
    ;;
  noise7)
    # models/grasp7's run (its loss, reward, schedule and 1,000 epochs) for 4 seeds in one MJX program, without and
    # with execution noise in training (TrainConfig.action_noise), one program per noise level
    # N7_KWARGS is appended to the target's kwargs (e.g. ",reward_depth=1.0"); N7_NAME (noise7) prefixes the work
    # directories, gpu_runs/<N7_NAME>_<eta>
    mkdir -p gpu_runs
    n7=${N7_NAME:-noise7}
    IFS=, read -r -a etas <<< "${N7_NOISE:-0,0.01}"
    for eta in "${etas[@]}"; do
      echo "== action_noise=$eta"
      timeout $(($1 / ${#etas[@]})) python3 -m experiments.sweep --target=grasp7 \
        --target_kwargs=vmap=nested,success_low=0.0001,reward_l=0.009,reward_v=0.000025${N7_KWARGS:-} --seeds=${N7_SEEDS:-0,1,2,3} \
        --epochs=${N7_EPOCHS:-1000} --decay_epochs=300 --alpha_start=1.0 --alpha_end=0.5 --beta=3 --flow_lr=0.0003 \
        --unscale --pretrain_steps=1000 --chunk=50 --checkpoint_every=500 --action_noise="$eta" \
        --workdir="gpu_runs/${n7}_$eta" --stop_after_s=$(($1 / ${#etas[@]} - 15)) --noprogress --nofigures 2>&1 \
        | grep --line-buffered -v -i warp | tee "$out/${n7}_$eta.log" | tail -n 8
      cp "gpu_runs/${n7}_$eta/results.json" "$out/${n7}_${eta}_results.json" 2>/dev/null
      cp "gpu_runs/${n7}_$eta/metrics.jsonl" "$out/${n7}_${eta}_metrics.jsonl" 2>/dev/null
    done
    tar -cf "$out/$n7.tar" -C gpu_runs $(cd gpu_runs && ls -d "$n7"_*)
    ;;
  pose7)
    # grasp7_pose (the 7-DOF grasp, the brick's pose as a context) on MJX: experiments.train, seed P7_SEED (1),
    # models/grasp7's loss and reward, P7_EPOCHS (3,000) x 2,000 attempts, alpha 1.0 -> 0.5 over P7_DECAY (300), the
    # flow rate decayed by P7_LR_DECAY (2000,1000,0.05), P7_FLAGS added (e.g. --context_encoding=4); resumes from
    # gpu_runs/P7_NAME (pose7; carried; checkpoints every 50 epochs), training stops P7_RECHECK_S (150) s before
    # SECONDS; once it has finished, the re-check at the 100 held-out poses (benchmarks.grasp_pose --policy, MJX)
    # into $OUT/P7_NAME_recheck; the work directory comes back as $OUT/P7_NAME.tar
    p7=${P7_NAME:-pose7}
    # shellcheck disable=SC2086
    train "$p7" $(($1 - ${P7_RECHECK_S:-150})) --target=grasp7_pose \
      --target_kwargs=success_low=0.0001,reward_l=0.009,reward_v=0.000025 --seed=${P7_SEED:-1} \
      --epochs=${P7_EPOCHS:-3000} --decay_epochs=${P7_DECAY:-300} --beta=3 --flow_lr=0.0003 --unscale --batch=2000 \
      --hidden=128 --surrogate_hidden=128,128 --buffer_size=512 --flow_lr_decay=${P7_LR_DECAY:-2000,1000,0.05} \
      ${P7_FLAGS:-}
    echo "rc=${PIPESTATUS[0]} (124: timed out; rerun with gpu_runs/$p7 carried to go on)"
    cp "gpu_runs/$p7/metrics.jsonl" "$out/${p7}_metrics.jsonl" 2>/dev/null
    if [ -f "gpu_runs/$p7/metrics.json" ]; then
      timeout "${P7_RECHECK_S:-150}" python3 -m benchmarks.grasp_pose --policy="gpu_runs/$p7" --backend=mjx \
        --out="$out/${p7}_recheck" 2>&1 | grep -v -i warp | tee "$out/${p7}_recheck.log" | tail -n 12
    fi
    tar -cf "$out/$p7.tar" -C gpu_runs "$p7"
    ;;
  gmmrot)
    # benchmarks/contexts.md's full run: gmm_rot, 4 seeds x 3,000 epochs x 2,000 pairs, the conditioners reading
    # GR_K (4) Fourier frequencies of the context against the same run without them (same invocation), and the
    # unconditional method at 20 held-out contexts; GR_FLAGS added; $OUT/gmm_rot/gmm_rot.json as it goes
    timeout "$1" python3 -m benchmarks.gmm_rot --cond_context_encoding=${GR_K:-4} --cond_without_encoding \
      ${GR_FLAGS:-} --out="$out/gmm_rot" 2>&1 | grep -v -i warp | tee "$out/gmm_rot.log" | tail -n 16
    ;;
  gmmrotv)
    # gmm_rot's conditional run (no twin, no baseline) once per ';'-separated flag set of GR_VARIANTS, one after
    # the other, GR_FLAGS added to each (the first set is the same-run baseline of the others; an empty set, or no
    # GR_VARIANTS, is GR_FLAGS alone); $OUT/gmm_rot_<i>/gmm_rot.json, a summary line per variant; stops at SECONDS in all
    end=$((SECONDS + $1)); i=0
    IFS=';' read -r -a variants <<< "${GR_VARIANTS:-}"
    [ "${#variants[@]}" -gt 0 ] || variants=("")  # no GR_VARIANTS: the one run of GR_FLAGS
    for v in "${variants[@]}"; do
      left=$((end - SECONDS)); [ "$left" -gt 30 ] || { echo "gmmrotv: no time left for variant $i ($v)"; break; }
      echo "== variant $i: ${GR_FLAGS:-} $v"
      # shellcheck disable=SC2086
      timeout "$left" python3 -m benchmarks.gmm_rot --baseline_contexts=0 --cond_context_encoding=${GR_K:-4} \
        ${GR_FLAGS:-} $v --out="$out/gmm_rot_$i" 2>&1 | grep -v -i warp > "$out/gmm_rot_$i.log"
      grep -E "^\| conditional" "$out/gmm_rot_$i.log" | tail -n 4
      i=$((i + 1))
    done
    ;;
  pose)
    timeout "$1" python3 -m benchmarks.grasp_pose --backend=mjx --out="$out" ${POSE_FLAGS:-} 2>&1 | grep -v -i warp \
      | tee "$out/grasp_pose.log" | tail -n 12
    ;;
  sim)
    timeout "$1" python3 benchmarks/grasp_sim.py --presets=${SIM_PRESETS:-default,it4_ls4,lean,tf32} \
      --batches=2000 --first_only_batches=8192 --agreement=2000 --repeats=3 \
      --json="$out/grasp_sim.jsonl" 2>&1 | grep -v -i warp | tee "$out/grasp_sim.log" | tail -n 14
    ;;
  physics)
    timeout "$1" python3 benchmarks/grasp_physics.py --presets=${PHYS_PRESETS:-default,stiff_elliptic_nostuds_ls2,firm_pads_mu15} \
      --attempts=500 --mjx --chunk=2000 --time_batch=2000 --repeats=3 --json="$out/physics.jsonl" 2>&1 \
      | grep -v -i warp | tee "$out/physics.log" | tail -n 14
    ;;
  step7)
    timeout "$1" python3 benchmarks/grasp_train_step.py --preset=${STEP_PRESET:-default} --epochs=5 \
      --seeds=${STEP_SEEDS:-4} --nested --json="$out/train_step.jsonl" 2>&1 | grep -v -i warp \
      | tee "$out/train_step.log" | tail -n 10
    ;;
  profile)
    trace=(); [ "${PROFILE_TRACE:-0}" = 1 ] && trace=(--trace="$out/trace")
    for actions in near uniform; do
      timeout $(($1 / 2)) python3 benchmarks/grasp_profile.py --preset=${STEP_PRESET:-default} --batch=2000 \
        --actions=$actions --json="$out/profile.jsonl" "${trace[@]}" 2>&1 | grep -v -i warp \
        | tee "$out/profile_$actions.log" | tail -n 11
      trace=()
    done
    ;;
  sample)
    python3 -m experiments.sample --workdir="gpu_runs/$1" --num_samples=2000 --reevaluate \
      --top_k=25 --retries=10 --out="$out/${1}_samples.npz" 2>&1 | grep -v -i warp \
      | tee "$out/sample_$1.log" | tail -n 20
    ;;
  results) results_analytic "$1" "${2:-gmm,sparse_gmm,planar2,planar7_noprior,planar7}" ;;
  sweeps) results_analytic "$1" "${2:-gmm40,entropy_speed,inner_iters,beta,fresh_inner}" ;;
  tf32)
    for p in default highest; do
      echo "== jax_default_matmul_precision=$p"
      JAX_DEFAULT_MATMUL_PRECISION=$p timeout $(($1 / 2)) python3 -m benchmarks.sweep 2>&1 \
        | grep -v '^[IWE][0-9]' | tee "$out/sweep_$p.log" | tail -n 12
    done ;;
esac
