#!/usr/bin/env bash
# The same fit, eval and NPR frame on a GPU (Mitsuba variant cuda_ad_rgb), written as the CPU benchmarks' JSON.
#
#   benchmarks/gpu_check.sh [DATASET] [OUTDIR]
#
# DATASET  a NeRF-layout dataset (default: out/data/spot, else out/demo_base/dataset)
# OUTDIR   results folder (default: benchmarks/results/gpu)
#
# Writes, under OUTDIR:
#   fit_spot_default.npz             the field (npr-mi fit --preset default)
#   fit_spot_default_eval.json       npr-mi eval --json (the format of benchmarks/results/fit_spot_default_eval.json)
#   npr_frame.json                   Gooch + scan silhouettes + Sobel creases, ms per part at 256² and 512²
#   fit_profile.json                 benchmarks/fit_profile.py under cuda_ad_rgb (GPU_CHECK_PROFILE=0 skips it)
#   gpu_check.json                   the summary, beside the CPU reference numbers
#
# Without a usable CUDA device it prints one line "gpu_check: error: ..." and exits 3, writing nothing.
# Environment: PYTHON (default .venv/bin/python), GPU_CHECK_PROFILE (1), GPU_CHECK_PROFILE_STEPS (20),
# GPU_CHECK_SCALING (0; 1 also runs benchmarks/scaling.py).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PY="${PYTHON:-$ROOT/.venv/bin/python}"
NPR=("$PY" -m npr_mi.cli --variant cuda_ad_rgb --quiet)
export NPR_MI_VARIANT=cuda_ad_rgb

die() { echo "gpu_check: error: $1" >&2; exit "${2:-3}"; }

if [ "$#" -gt 2 ]; then
  die "usage: benchmarks/gpu_check.sh [DATASET] [OUTDIR]" 2
fi
DS="${1:-}"
if [ -z "$DS" ]; then
  for c in "$ROOT/out/data/spot" "$ROOT/out/demo_base/dataset"; do
    if [ -f "$c/transforms_train.json" ]; then DS="$c"; break; fi
  done
fi
[ -n "$DS" ] && [ -f "$DS/transforms_train.json" ] || die "dataset: '${DS:-<none>}' has no transforms_train.json" 2
OUT="${2:-$ROOT/benchmarks/results/gpu}"
[ -x "$PY" ] || command -v "$PY" >/dev/null 2>&1 || die "python: $PY not found (set PYTHON)" 2

# 1. a CUDA device, and a variant that starts on it (nothing is written before this passes)
if ! command -v nvidia-smi >/dev/null 2>&1; then
  die "no CUDA device: nvidia-smi not found (this check needs an NVIDIA GPU and driver)"
fi
if ! nvidia-smi -L >/dev/null 2>&1; then
  die "no CUDA device: nvidia-smi lists no GPU"
fi
DEVICE="$(nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null | head -n1 || true)"
"$PY" benchmarks/gpu_check.py device --variant cuda_ad_rgb || exit 3

mkdir -p "$OUT"
FIT="$OUT/fit_spot_default.npz"
echo "== fit (default preset) on $DEVICE"
t0=$("$PY" -c 'import time; print(time.time())')
"${NPR[@]}" fit "$DS" "$FIT" --preset default
t1=$("$PY" -c 'import time; print(time.time())')
FIT_S=$("$PY" -c "print(f'{$t1 - $t0:.3f}')")
echo "fit wall: $FIT_S s (process, imports and kernel compiles included)"

echo "== eval"
"${NPR[@]}" eval "$FIT" "$DS" --json "$OUT/fit_spot_default_eval.json"

echo "== NPR frame (Gooch + scan silhouettes + Sobel creases)"
"$PY" benchmarks/gpu_check.py frame "$FIT" "$DS" --json "$OUT/npr_frame.json" --res 256 512

if [ "${GPU_CHECK_PROFILE:-1}" = "1" ]; then
  echo "== fit profile"
  "$PY" benchmarks/fit_profile.py --dataset "$DS" --steps "${GPU_CHECK_PROFILE_STEPS:-20}" --lanes 32 \
    --out "$OUT/fit_profile.json"
fi
if [ "${GPU_CHECK_SCALING:-0}" = "1" ]; then
  echo "== scaling"
  "$PY" benchmarks/scaling.py --out "$OUT/scaling.json"
fi

"$PY" benchmarks/gpu_check.py summary --out "$OUT/gpu_check.json" --fit-seconds "$FIT_S" \
  --eval "$OUT/fit_spot_default_eval.json" --frame "$OUT/npr_frame.json" --device "$DEVICE"
echo "wrote $OUT/gpu_check.json"
