#!/usr/bin/env bash
# GPU benchmark (<= 5 minutes on one CUDA card): training pairs/s + peak memory of
# L and H at batch 64, fp32 and bf16, and the loader throughput feeding it.
# Usage: bash bench/gpu.sh [--device cpu]   (PY: the interpreter, default
# .venv/bin/python; STEPS: timed training steps, default 20; TIMEOUT_SCALE:
# multiplies the time limits, default 1). On a device machine
# without this repository's .venv follow bench/README.md ("The GPU recipe").
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
STEPS=${STEPS:-20}
SCALE=${TIMEOUT_SCALE:-1}  # multiplies the time limits (a CPU dry run needs more)
DEVICE=cuda
if [ "${1:-}" = "--device" ]; then DEVICE=${2:?--device needs a value}; fi
if [ "$DEVICE" = cuda ]; then
  "$PY" -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name(0))"
fi
# the default synthetic set, generated and cached once, outside the timed steps
"$PY" -c "from sga.data.datamodule import ScanNetSGDataModule as D; D().prepare_data()"
timeout $((240 * SCALE)) "$PY" bench/bench_training.py --device "$DEVICE" --steps "$STEPS" --threads 4
if [ "$DEVICE" = cuda ]; then  # bf16 autocast: CUDA only (slow on CPUs without AMX)
  timeout $((120 * SCALE)) "$PY" bench/bench_training.py --device cuda --steps "$STEPS" --threads 4 --amp
fi
timeout $((60 * SCALE)) "$PY" bench/bench_loader.py
