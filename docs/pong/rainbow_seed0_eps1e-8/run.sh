#!/usr/bin/env bash
# Third Rainbow Pong run (restarted from scratch 2026-12-15 after the machine was reset at 107k).
# RESUME=<checkpoint> ./run.sh resumes.
cd ~/dqn_wt_ef503d6
. /work/main/.venv/bin/activate
export OMP_NUM_THREADS=1
extra=()
if [ -n "${RESUME:-}" ]; then extra=(--resume "$RESUME"); fi
exec nice -n 10 python algos/rainbow_atari.py --env-id PongNoFrameskip-v4 --total-timesteps 1000000 --seed 0 \
    --adam-eps 1e-8 --noisy-sigma0 0.1 --save-buffer --eval-freq 250000 --eval-episodes 10 \
    --checkpoint-freq 50000 --output-dir /root/dqn_runs --run-name PongNoFrameskip-v4_rainbow_eps1e-8_seed0 \
    --device cpu "${extra[@]}"
