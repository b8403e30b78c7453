#!/usr/bin/env bash
# MiniGrid-MemoryS9-v0 with a 3x3 view: the lr 1e-3 DRQN setting of grid_2026-12-23.sh run for 600k steps instead of
# 300k, seeds 1-3, the three side by side on 2 cores (as they ran from 2026-12-23 23:55 UTC, beside one Rainbow run).
# Epsilon falls 1 -> 0.1 over the same first 240k steps (--exploration-fraction 0.4 of 600k), so the first 300k steps
# repeat the 300k runs step for step (CPU runs are deterministic for a seed) and the later 300k add training only.
# Then each final model is evaluated again on 50 episodes (greedy), and split by start position (E9).
# Run from the repository root: bash docs/memory/s9/grid_drqn_600k.sh
set -e
export OMP_NUM_THREADS=1
OUT=${OUT:-runs/memory_s9}
mkdir -p "$OUT" docs/memory/s9
C="--env-id MiniGrid-MemoryS9-v0 --view-size 3 --total-timesteps 600000 --output-dir $OUT --sequence-length 50 \
  --burn-in 0 --exploration-fraction 0.4 --exploration-final-eps 0.1 --n-step 5 --one-hot --forget-bias 1 \
  --learning-rate 1e-3"
for s in 1 2 3; do
  name=drqn_seq50_explore_nstep5_onehot_fb1_lr1e-3_600k_seed$s
  python algos/drqn_minigrid.py $C --seed $s --run-name "$name" > "$OUT/$name.log" 2>&1 &
done
wait
for s in 1 2 3; do
  run=drqn_seq50_explore_nstep5_onehot_fb1_lr1e-3_600k_seed$s
  python scripts/evaluate.py --model "$OUT/$run/final_model.pt" --episodes 50 --seed 100 \
    --output "docs/memory/s9/${run}_final.json"
  python experiments/memory_starts.py "$OUT/$run/final_model.pt" --episodes 300 --name "$run"
done
