#!/usr/bin/env bash
# GPU benchmark (<= 5 minutes on one CUDA card): training pairs/s + peak memory of
# L and H at batch 64, fp32 and bf16, and the loader throughput feeding it.
# Usage: bash bench/gpu.sh   (needs a CUDA build of torch in .venv)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
"$PY" -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name(0))"
timeout 240 "$PY" bench/bench_training.py --device cuda --steps 20 --threads 4
timeout 120 "$PY" bench/bench_training.py --device cuda --steps 20 --threads 4 --amp
timeout 60 "$PY" bench/bench_loader.py
