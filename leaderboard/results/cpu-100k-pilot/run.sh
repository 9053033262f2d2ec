#!/usr/bin/env bash
# The cpu-100k pilot (README.md here): rad on cartpole swingup to 100K environment steps with the settings RAD and
# CURL published for cartpole (lr 1e-3, feature dim 50, warm-up 1000 agent steps = 8000 environment steps), given as
# flags because it started on cd7f81d, whose defaults were still the cheetah settings; under --preset sources (the
# default since 2026-12-21) they are the defaults. Reductions as cpu-mini: 64 px, batch 64, CPU, fp32, one thread.
# Run it from a clone outside the work tree (so editing the work tree cannot change a run in flight):
#
#   git clone . ~/resact-campaign/code && cd ~/resact-campaign/code && PYTHONPATH=$PWD bash leaderboard/results/cpu-100k-pilot/run.sh [RUNS_DIR]
#
# Rerun the same command after an interruption: the sweep skips finished runs and resumes the others.
set -euo pipefail
runs=${1:-$HOME/resact-runs/cpu-100k-pilot}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
nice -n 19 python -m resact_bench sweep --agents rad --seeds 2 --envs dmc/cartpole_swingup --jobs 2 --out-dir "$runs" -- \
  --total-timesteps 100000 --image-size 64 --crop-size 59 --translate-size 64 --batch-size 64 --bf16 off \
  --no-overlap --device cpu --eval-every 10000 --eval-episodes 10 --checkpoint-every 5000 \
  --actor-lr 1e-3 --critic-lr 1e-3 --feature-dim 50 --learning-starts 8000
