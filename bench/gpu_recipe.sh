#!/usr/bin/env bash
# The GPU recipe's command (bench/README.md): a fast_dev_run of h_dgsa.yaml, then
# bench/gpu.sh. Run from the repository root with the carried wheels on
# PYTHONPATH. Usage: [PY=python3] bash bench/gpu_recipe.sh [--device cuda|cpu]
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-python3}
DEVICE=cuda
if [ "${1:-}" = "--device" ]; then DEVICE=${2:?--device needs a value}; fi
ACCELERATOR=$([ "$DEVICE" = cuda ] && echo gpu || echo cpu)
export WANDB_MODE=offline HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
"$PY" -m sga.fit fit --config h_dgsa.yaml --config debug/fast_dev_run.yaml \
  --trainer.accelerator="$ACCELERATOR" --trainer.logger=false
PY="$PY" bash bench/gpu.sh --device "$DEVICE"
