#!/usr/bin/env bash
# The cpu-mini campaign (see README.md here): pixel SAC and RAD, each with and without ResAct, on cartpole swingup,
# at a reduced protocol that fits 2 CPU cores. Two runs at a time, one torch thread each, niced; rerun the same
# command after an interruption and the sweep skips finished runs and resumes the others from their checkpoints.
#
#   bash leaderboard/results/cpu-mini/run.sh [RUNS_DIR]      (default: $HOME/resact-runs/cpu-mini)
#
# On a new machine (its runs folder empty) the runs already committed here are not run again: their records are
# copied into the runs folder first, where the sweep reads them as finished (summary.json says so).
set -euo pipefail
runs=${1:-$HOME/resact-runs/cpu-mini}
here=$(cd "$(dirname "$0")" && pwd)
bash "$here/../copy_committed_runs.sh" "$here" "$runs"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
common=(--envs dmc/cartpole_swingup --jobs 2 --out-dir "$runs" --
        --total-timesteps 50000 --image-size 64 --batch-size 64 --bf16 off --no-overlap --device cpu
        --eval-every 5000 --eval-episodes 10 --checkpoint-every 5000 --preset cheetah-everywhere)
nice -n 19 resact-bench sweep --agents sac_pixel,sac_pixel_resact --seeds 5 "${common[@]}"
nice -n 19 resact-bench sweep --agents rad,rad_resact --seeds 3 "${common[@]}" --crop-size 59 --translate-size 64
