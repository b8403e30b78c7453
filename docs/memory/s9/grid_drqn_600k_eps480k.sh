#!/usr/bin/env bash
# MiniGrid-MemoryS9-v0 with a 3x3 view: grid_drqn_600k.sh with epsilon falling 1 -> 0.1 over the first 480k steps
# (--exploration-fraction 0.8) instead of 240k, seeds 1-3, each in its own process group beside one Rainbow run (from
# 2026-12-24 02:50 UTC). Why: in the 240k-decay runs (E9) two of three seeds stopped turning back to look at the cue
# once epsilon was low; the memory of a seen cue worked (right 48/48 from x=1). A longer decay keeps random turn-backs
# frequent while the value of looking is learned.
# (setsid: each run gets its own scheduler autogroup, so the three share the CPU evenly with other sessions.)
# Then each final model is evaluated again on 50 episodes (greedy), and split by start position (E9).
# Run from the repository root: bash docs/memory/s9/grid_drqn_600k_eps480k.sh
set -e
export OMP_NUM_THREADS=1
OUT=${OUT:-runs/memory_s9}
mkdir -p "$OUT" docs/memory/s9
C="--env-id MiniGrid-MemoryS9-v0 --view-size 3 --total-timesteps 600000 --output-dir $OUT --sequence-length 50 \
  --burn-in 0 --exploration-fraction 0.8 --exploration-final-eps 0.1 --n-step 5 --one-hot --forget-bias 1 \
  --learning-rate 1e-3"
for s in 1 2 3; do
  name=drqn_seq50_explore_nstep5_onehot_fb1_lr1e-3_600k_eps480k_seed$s
  setsid -w python algos/drqn_minigrid.py $C --seed $s --run-name "$name" > "$OUT/$name.log" 2>&1 &
done
wait
for s in 1 2 3; do
  run=drqn_seq50_explore_nstep5_onehot_fb1_lr1e-3_600k_eps480k_seed$s
  python scripts/evaluate.py --model "$OUT/$run/final_model.pt" --episodes 50 --seed 100 \
    --output "docs/memory/s9/${run}_final.json"
  python experiments/memory_starts.py "$OUT/$run/final_model.pt" --episodes 300 --name "$run"
done
