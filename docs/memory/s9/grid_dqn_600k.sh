#!/usr/bin/env bash
# MiniGrid-MemoryS9-v0 with a 3x3 view: the DQN baselines of grid_2026-12-23_dqn_onehot.sh run for 600k steps instead
# of 300k, as the DRQN runs of grid_drqn_600k.sh: epsilon 1 -> 0.1 over the same first 240k steps
# (--exploration-fraction 0.4 of 600k), so the first 300k steps repeat the 300k runs. One view and a stack of 4 side
# by side on the 2 cores, seeds 1-3; then each final model is evaluated again on 50 episodes (greedy, and with 5 %
# random actions, which breaks a greedy loop) and split by start position (E9).
# Run from the repository root: bash docs/memory/s9/grid_dqn_600k.sh
set -e
export OMP_NUM_THREADS=1
OUT=${OUT:-runs/memory_s9}
mkdir -p "$OUT" docs/memory/s9
C="--env-id MiniGrid-MemoryS9-v0 --view-size 3 --total-timesteps 600000 --output-dir $OUT --one-hot \
  --learning-rate 1e-3 --exploration-fraction 0.4 --exploration-final-eps 0.1"
for s in 1 2 3; do
  for k in 1 4; do
    if [ "$k" = 1 ]; then name=dqn_view1_explore_onehot_lr1e-3_600k_seed$s; else name=dqn_stack4_explore_onehot_lr1e-3_600k_seed$s; fi
    python algos/dqn_minigrid.py $C --seed "$s" --frame-stack "$k" --run-name "$name" > "$OUT/$name.log" 2>&1 &
  done
  wait
done
for s in 1 2 3; do
  for name in dqn_view1_explore_onehot_lr1e-3_600k_seed$s dqn_stack4_explore_onehot_lr1e-3_600k_seed$s; do
    python scripts/evaluate.py --model "$OUT/$name/final_model.pt" --episodes 50 --seed 100 \
      --output "docs/memory/s9/${name}_final.json"
    python scripts/evaluate.py --model "$OUT/$name/final_model.pt" --episodes 50 --seed 100 --epsilon 0.05 \
      --output "docs/memory/s9/${name}_final_eps0.05.json"
    python experiments/memory_starts.py "$OUT/$name/final_model.pt" --episodes 300 --epsilon 0.05 --name "${name}_eps0.05"
  done
done
