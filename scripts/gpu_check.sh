#!/usr/bin/env bash
# The prepared GPU check (#48): on a machine with CUDA, the paper-size SGRv2 training step in fp32 and
# bf16 and a short smoke protocol, each figure beside what `sgr.bench --count --target cuda` counts for
# the same step. On a machine without CUDA it prints the counts, says so in one line and exits 0, so
# that CI keeps the script working (tests/test_gpu_check.py).
#
#   scripts/gpu_check.sh            # writes runs/gpu-check/ (the smoke protocol's run) and prints key=value lines
#   PY=path/to/python OUT=dir scripts/gpu_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-runs/gpu-check}
STEP=(--method sgrv2 --preset paper --batch 8 --points 4096 --language)

echo "== counted (sgr.bench --count --target cuda ${STEP[*]})"
"$PY" -m sgr.bench --count --target cuda "${STEP[@]}" | grep -E '^(gflop_step|total_mb)='

if ! "$PY" -c 'import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)'; then
    echo "gpu_check: no CUDA device here; printed the counts only (run this on a machine with a GPU)"
    exit 0
fi
"$PY" -c 'import torch; print("device=" + torch.cuda.get_device_name(0))'

for prec in fp32 bf16; do
    echo "== measured, $prec (sgr.bench --device cuda --precision $prec ${STEP[*]})"
    "$PY" -m sgr.bench --device cuda --precision "$prec" --iters 10 --warmup 3 "${STEP[@]}" |
        grep -E '^(gflop_step|achieved_gflops|matmul_gflops_[a-z0-9]+|roofline_fraction|step_s|peak_mem_mb)='
done

echo "== smoke protocol on ReachTarget, sgrv2, bf16, cuda ($OUT)"
"$PY" -m eval.protocol --task ReachTarget --preset smoke --methods sgrv2 --device cuda --precision bf16 \
    --no-oracle --out "$OUT" --overwrite | tail -n 12
