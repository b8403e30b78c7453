#!/bin/bash
# E15's runs (issue 61): one lane of Pong runs to 250k steps, each argument in turn, then their dead units.
#
#   experiments/seed_deaths_runs.sh <out> ours:<seed>:fp32 ours:<seed>:bf16 ours:<seed>:eps1.5e-4 sb3:<seed> ...
#   (ours:<seed>:bf16-eps1.5e-4 is --bf16 with Dopamine's Adam epsilon)
#   python experiments/seed_deaths.py <out>        # the table, once the runs are in
#
# ours: algos/dqn_atari.py with docs/pong/ours_seed1/config.json's settings (a 10M-step schedule, so epsilon
#   falls over the first 1M steps as there; eps1.5e-4: fp32 with --adam-eps 1.5e-4), checkpoints with the buffer
#   every 50k (100k = learning's start, for experiments/first_layer_offline.py), stopped once its 250k checkpoint
#   and evaluation are written.
# sb3: experiments/sb3_pong.py (the same settings in Stable-Baselines3) in the venv $SB3_VENV, which holds
#   stable-baselines3 and ale-py, never this project's venv (python3 -m venv $SB3_VENV; $SB3_VENV/bin/pip install
#   torch==2.13.0 stable-baselines3 ale-py opencv-python-headless); its networks at 150k and 250k go through
#   experiments/sb3_to_model.py, so that scripts/dead_units.py counts them as ours.
# Each run folder gets dead_units_150000.md and dead_units_250000.md (100 observations of random play).
# Run two lanes side by side on 2 cores, each with OMP_NUM_THREADS=1.
set -u
out=$(realpath -m "$1"); shift
mkdir -p "$out"
cd "$(dirname "$0")/.."
log() { echo "$(date -u +%FT%T) $*" >> "$out/lanes.log"; }

for item in "$@"; do
  IFS=: read -r kind seed prec <<< "$item"
  if [ "$kind" = ours ]; then
    run="ours_${prec}_seed${seed}"
    [ -f "$out/$run/dead_units_250000.md" ] && { log "skip $run (done)"; continue; }
    rm -rf "${out:?}/$run"
    case "$prec" in
      fp32) flag="" ;;
      bf16) flag="--bf16" ;;
      eps1.5e-4) flag="--adam-eps 1.5e-4" ;;  # fp32 with Dopamine's Adam epsilon (E15)
      bf16-eps1.5e-4) flag="--bf16 --adam-eps 1.5e-4" ;;
      *) log "unknown configuration $item (fp32, bf16, eps1.5e-4 or bf16-eps1.5e-4)"; continue ;;
    esac
    log "start $run"
    python algos/dqn_atari.py --env-id PongNoFrameskip-v4 --seed "$seed" $flag --total-timesteps 10000000 \
      --learning-rate 1e-4 --buffer-size 10000 --learning-starts 100000 --target-network-frequency 1000 \
      --batch-size 32 --train-frequency 4 --exploration-fraction 0.1 --exploration-final-eps 0.01 \
      --loss huber --max-grad-norm 10 --eval-freq 250000 --eval-episodes 5 --checkpoint-freq 50000 \
      --save-buffer --output-dir "$out" --run-name "$run" > "$out/$run.out" 2>&1 &
    pid=$!
    until [ -f "$out/$run/checkpoints/dqn_atari_250000_steps.pt" ] && grep -q "^250000," "$out/$run/eval.csv" 2>/dev/null; do
      kill -0 $pid 2>/dev/null || { log "$run ended before 250k (see $run.out)"; break; }
      sleep 20
    done
    kill $pid 2>/dev/null; wait $pid 2>/dev/null
    for step in 150000 250000; do
      python scripts/dead_units.py --model "$out/$run/checkpoints/dqn_atari_${step}_steps.pt" \
        > "$out/$run/dead_units_${step}.md"
    done
  elif [ "$kind" = sb3 ]; then
    run="sb3_seed${seed}"
    [ -f "$out/$run/dead_units_250000.md" ] && { log "skip $run (done)"; continue; }
    rm -rf "${out:?}/$run"
    log "start $run"
    "$SB3_VENV/bin/python" experiments/sb3_pong.py --seed "$seed" --out "$out/$run" > "$out/$run.out" 2>&1
    for step in 150000 250000; do
      python experiments/sb3_to_model.py "$out/$run/sb3_q_net_${step}.pt" --output "$out/$run/model_${step}.pt" \
        && python scripts/dead_units.py --model "$out/$run/model_${step}.pt" > "$out/$run/dead_units_${step}.md"
    done
  else
    log "unknown item $item (ours:<seed>:fp32|bf16|eps1.5e-4|bf16-eps1.5e-4 or sb3:<seed>)"; continue
  fi
  log "end $run"
done
