#!/usr/bin/env bash
# The RepeatFirstEasy grid as it ran on 2026-12-21: DQN with one observation, DQN with a stack of 4, DRQN;
# 100k steps, seeds 1-3, one after another. Run from the repository root: bash docs/memory/repeat_first/grid.sh
set -e
export OMP_NUM_THREADS=1
OUT=${OUT:-runs/popgym}
mkdir -p "$OUT"
COMMON="--env-id popgym-RepeatFirstEasy-v0 --total-timesteps 100000 --eval-freq 10000 --eval-episodes 100 --output-dir $OUT"
for s in 1 2 3; do
  python algos/dqn_cartpole.py $COMMON --seed $s --run-name dqn_view1_seed$s > "$OUT/dqn_view1_seed$s.log" 2>&1
  python algos/dqn_cartpole.py $COMMON --frame-stack 4 --seed $s --run-name dqn_stack4_seed$s > "$OUT/dqn_stack4_seed$s.log" 2>&1
done
for s in 1 2 3; do
  python algos/drqn_cartpole.py $COMMON --seed $s --run-name drqn_seed$s > "$OUT/drqn_seed$s.log" 2>&1
done
python scripts/aggregate.py "$OUT" --output benchmarks/results/popgym_repeat_first
