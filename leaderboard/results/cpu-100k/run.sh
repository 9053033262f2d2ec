#!/usr/bin/env bash
# The cpu-100k campaign (README.md here; its protocol, figures included, in protocol.json): DeepRAD, RAD and pixel
# SAC, each beside its +ResAct twin, on cartpole swingup to 100K environment steps with the per-task source defaults
# (--preset sources, the default: lr 1e-3, feature dim 50, warm-up 8K environment steps on cartpole), 64 px, batch 64,
# CPU, fp32, one thread per run, two runs at a time, niced. Pairs in order; within a pair, seed by seed.
# Run it from a clone outside the work tree (so editing the work tree cannot change a run in flight):
#
#   git clone . ~/resact-campaign/code && cd ~/resact-campaign/code && PYTHONPATH=$PWD bash leaderboard/results/cpu-100k/run.sh [RUNS_DIR]
#
# Rerun the same command after an interruption: the sweep skips finished runs and resumes the others from their
# checkpoints (every 5K environment steps). On a new machine the runs already committed here are not run again:
# their records are copied into the runs folder first, where the sweep reads them as finished.
set -euo pipefail
runs=${1:-$HOME/resact-runs/cpu-100k}
here=$(cd "$(dirname "$0")" && pwd)
bash "$here/../copy_committed_runs.sh" "$here" "$runs"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
common=(--envs dmc/cartpole_swingup --jobs 2 --out-dir "$runs" --
        --total-timesteps 100000 --image-size 64 --batch-size 64 --bf16 off --no-overlap --device cpu
        --eval-every 10000 --eval-episodes 10 --checkpoint-every 5000 --preset sources)
rad_sizes=(--crop-size 59 --translate-size 64)
nice -n 19 resact-bench sweep --agents deeprad,deeprad_resact --seeds 5 "${common[@]}" "${rad_sizes[@]}"
nice -n 19 resact-bench sweep --agents rad,rad_resact --seeds 5 "${common[@]}" "${rad_sizes[@]}"
nice -n 19 resact-bench sweep --agents sac_pixel,sac_pixel_resact --seeds 5 "${common[@]}"
