#!/usr/bin/env bash
# The prepared GPU check (benchmarks/gpu_check.py), from a clone after the README's install with a CUDA build of torch:
# at most 8 minutes on one H100 (a hard limit here; the JSON is written after each part, so a stopped run keeps what it
# had). Writes gpu_check.json and gpu_check.md into the directory given (default benchmarks/results/gpu-check-<host>/);
# further arguments go to gpu_check.py (--quick: a CPU smoke run).
#
#     bash benchmarks/gpu_check.sh                       # -> benchmarks/results/gpu-check-<host>/
#     bash benchmarks/gpu_check.sh /tmp/check --parts numerics,updates
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${VIRTUAL_ENV:-}" ] && [ -f .venv/bin/activate ]; then
    . .venv/bin/activate  # the README's install
fi
out="${1:-benchmarks/results/gpu-check-$(hostname)}"
shift || true
export MUJOCO_GL="${MUJOCO_GL:-egl}"  # the GPU renders the frames
python -c 'import torch; print(f"torch {torch.__version__}, CUDA {torch.version.cuda}, GPU available: {torch.cuda.is_available()}")'
exec timeout 480 python benchmarks/gpu_check.py --out "$out" "$@"
