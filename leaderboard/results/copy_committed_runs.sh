#!/usr/bin/env bash
# Copy the records of the runs a campaign has already committed (its results folder) into its runs folder, where the
# sweep reads them as finished (summary.json says so) and does not run them again. A run already in the runs folder
# is left as it is. Each campaign's run.sh calls this first, so a new machine resumes the campaign where it stands.
#
#   bash leaderboard/results/copy_committed_runs.sh RESULTS_FOLDER RUNS_DIR
set -euo pipefail
here=$(cd "$1" && pwd)
runs=$2
mkdir -p "$runs"
while IFS= read -r summary; do
  rel=$(dirname "${summary#"$here"/}")
  if [ ! -e "$runs/$rel" ]; then
    mkdir -p "$runs/$rel" && cp "$here/$rel"/*.json* "$runs/$rel/"
    echo "committed, not run again: $rel"
  fi
done < <(find "$here" -name summary.json | sort)
