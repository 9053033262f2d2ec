#!/usr/bin/env bash
# Copy the records of every finished cpu-mini run (config, provenance, evaluations, summary; never checkpoints,
# replay or TensorBoard events) from the runs folder into this folder, at the same relative paths, then rebuild the
# leaderboard and this folder's README Status table (status.py). Unfinished runs are left where they are.
#
#   bash leaderboard/results/cpu-mini/collect.sh [RUNS_DIR]      (default: $HOME/resact-runs/cpu-mini)
set -euo pipefail
runs=${1:-$HOME/resact-runs/cpu-mini}
here=$(cd "$(dirname "$0")" && pwd)
copied=0
while IFS= read -r summary; do
  grep -q '"finished": *true' "$summary" || continue
  run_dir=$(dirname "$summary")
  dest="$here/${run_dir#"$runs"/}"
  mkdir -p "$dest"
  cp "$run_dir"/{config.json,provenance.json,evals.jsonl,summary.json} "$dest/"
  copied=$((copied + 1))
done < <(find "$runs" -name summary.json | sort)
echo "copied the records of $copied finished runs from $runs into $here"
python "$here/status.py"
cd "$here/../../.." && resact-bench leaderboard leaderboard/results --out leaderboard/README.md --full-layout
