#!/usr/bin/env bash
# Copy the records of every finished run of a campaign (config, provenance, evaluations, summary; never checkpoints,
# replay or TensorBoard events) from its runs folder into its results folder, at the same relative paths, then rebuild
# the folder's README Status table (status.py), its pair figures where it has a pairs block (pairs.py) and the
# leaderboard. Unfinished runs are left where they are. Each campaign folder's collect.sh calls this with its own
# folders.
#
#   bash leaderboard/results/collect_campaign.sh RUNS_DIR RESULTS_FOLDER
set -euo pipefail
runs=$1
here=$(cd "$2" && pwd)
results=$(cd "$(dirname "$0")" && pwd)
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
python "$results/status.py" "$here"
if grep -q '^<!-- pairs:begin -->$' "$here/README.md"; then python "$results/pairs.py" "$here" --write; fi
cd "$results/../.." && resact-bench leaderboard leaderboard/results --out leaderboard/README.md --full-layout
