#!/usr/bin/env bash
# MiniGrid-MemoryS9-v0 with a 3x3 view, 300k steps a run, as it ran on 2026-12-23: DRQN seed 1 from the run with
# longer exploration (grid.sh), one change at a time (5-step targets, one-hot views, forget-gate bias 1, Adam lr
# 1e-3, then R2D2-style chunks instead of windows ending at any step); seeds 2 and 3 of the lr 1e-3 setting. Then each
# final model is evaluated again on 50 episodes, and split by start position (experiments/memory_starts.py, E9).
# The one-hot run was stopped after its 175k evaluation (its E9 split is of the 150k checkpoint).
# The chunks run ran at commit fd51fc5, whose sampler drew the same distribution from another random stream (it
# scanned the whole buffer for chunk starts); with later code it does not repeat bit for bit.
# Run from the repository root: bash docs/memory/s9/grid_2026-12-23.sh
set -e
export OMP_NUM_THREADS=1
OUT=${OUT:-runs/memory_s9}
mkdir -p "$OUT" docs/memory/s9
C="--env-id MiniGrid-MemoryS9-v0 --view-size 3 --total-timesteps 300000 --output-dir $OUT --sequence-length 50 \
  --burn-in 0 --exploration-fraction 0.8 --exploration-final-eps 0.1"
run() { name=$1; shift; python algos/drqn_minigrid.py $C "$@" --run-name "$name" > "$OUT/$name.log" 2>&1; }
run drqn_seq50_explore_nstep5_seed1 --seed 1 --n-step 5
run drqn_seq50_explore_nstep5_onehot_seed1 --seed 1 --n-step 5 --one-hot
run drqn_seq50_explore_nstep5_onehot_fb1_seed1 --seed 1 --n-step 5 --one-hot --forget-bias 1
for s in 1 2 3; do
  run drqn_seq50_explore_nstep5_onehot_fb1_lr1e-3_seed$s --seed $s --n-step 5 --one-hot --forget-bias 1 \
    --learning-rate 1e-3
done
run drqn_chunks50_explore_nstep5_onehot_fb1_lr1e-3_seed1 --seed 1 --n-step 5 --one-hot --forget-bias 1 \
  --learning-rate 1e-3 --episode-chunks
for run in drqn_seq50_explore_nstep5_seed1 drqn_seq50_explore_nstep5_onehot_fb1_seed1 \
           drqn_seq50_explore_nstep5_onehot_fb1_lr1e-3_seed{1,2,3} drqn_chunks50_explore_nstep5_onehot_fb1_lr1e-3_seed1; do
  python scripts/evaluate.py --model "$OUT/$run/final_model.pt" --episodes 50 --seed 100 \
    --output "docs/memory/s9/${run}_final.json"
  python experiments/memory_starts.py "$OUT/$run/final_model.pt" --episodes 300 --name "$run"
done
python experiments/memory_starts.py "$OUT/drqn_seq50_explore_nstep5_onehot_seed1/checkpoints/drqn_minigrid_150000_steps.pt" \
  --episodes 300 --name drqn_seq50_explore_nstep5_onehot_seed1_150k
