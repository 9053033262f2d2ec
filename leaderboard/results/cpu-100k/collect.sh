#!/usr/bin/env bash
# Copy the records of every finished cpu-100k run (config, provenance, evaluations, summary; never checkpoints, replay
# or TensorBoard events) from the runs folder into this folder, then rebuild this README's Status table and the
# leaderboard. Unfinished runs are left where they are.
#
#   bash leaderboard/results/cpu-100k/collect.sh [RUNS_DIR]      (default: $HOME/resact-runs/cpu-100k)
set -euo pipefail
runs=${1:-$HOME/resact-runs/cpu-100k}
here=$(cd "$(dirname "$0")" && pwd)
exec bash "$here/../collect_campaign.sh" "$runs" "$here"
