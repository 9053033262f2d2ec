#!/usr/bin/env bash
# Copy the records of every finished cpu-mini run (config, provenance, evaluations, summary; never checkpoints,
# replay or TensorBoard events) from the runs folder into this folder, at the same relative paths, then rebuild the
# leaderboard and this folder's README Status table (../status.py). Unfinished runs are left where they are.
#
#   bash leaderboard/results/cpu-mini/collect.sh [RUNS_DIR]      (default: $HOME/resact-runs/cpu-mini)
set -euo pipefail
runs=${1:-$HOME/resact-runs/cpu-mini}
here=$(cd "$(dirname "$0")" && pwd)
exec bash "$here/../collect_campaign.sh" "$runs" "$here"
