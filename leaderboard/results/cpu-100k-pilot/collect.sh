#!/usr/bin/env bash
# Copy the records of every finished pilot run (config, provenance, evaluations, summary; never checkpoints, replay or
# TensorBoard events) from the runs folder into this folder, then rebuild this README's Status table and the
# leaderboard. Unfinished runs are left where they are.
#
#   bash leaderboard/results/cpu-100k-pilot/collect.sh [RUNS_DIR]      (default: $HOME/resact-runs/cpu-100k-pilot)
set -euo pipefail
runs=${1:-$HOME/resact-runs/cpu-100k-pilot}
here=$(cd "$(dirname "$0")" && pwd)
exec bash "$here/../collect_campaign.sh" "$runs" "$here"
