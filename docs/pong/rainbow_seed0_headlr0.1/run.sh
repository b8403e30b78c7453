#!/usr/bin/env bash
# Fourth Rainbow Pong run: the third run's settings plus a tenth of the learning rate for the head.
# RESUME=<checkpoint> ./run.sh resumes.
cd ~/dqn_wt_headlr
. /work/main/.venv/bin/activate
export OMP_NUM_THREADS=2 PYTHONPATH=$HOME/dqn_wt_headlr
extra=()
if [ -n "${RESUME:-}" ]; then extra=(--resume "$RESUME"); fi
exec nice -n 10 python algos/rainbow_atari.py --env-id PongNoFrameskip-v4 --total-timesteps 1000000 --seed 0 \
    --adam-eps 1e-8 --noisy-sigma0 0.1 --head-lr-scale 0.1 --save-buffer --eval-freq 250000 --eval-episodes 10 \
    --checkpoint-freq 50000 --output-dir /root/dqn_runs --run-name PongNoFrameskip-v4_rainbow_headlr0.1_seed0 \
    --device cpu "${extra[@]}"
