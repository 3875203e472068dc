#!/usr/bin/env bash
# The whole GPU work of a lent device machine in one call (the `device` tool's `run`):
#   1. scripts/gpu_check.sh: build the extension with CUDA, the CUDA tests, `bench render --device cuda`;
#   2. scripts/train_tiny_gpu.sh MINUTES: train `tiny` from the shipped weights with the real split mixed in.
# Both share one extension build (one cache here; one TORCH_CUDA_ARCH_LIST from scripts/device_env.sh), so the
# second compiles nothing.
# $OUT gets at most 5 files, inside the tool's limit of 8 that come back:
#   tiny.safetensors.part-aa, -ab, sha256.txt   the trained weights (cat the parts; check the sha256)
#   logs.tar.gz                                 every log, the bench JSON, metrics.jsonl, config.json
#   status.txt                                  the exit status of each part
#
#   here:   scripts/pack_real_split.sh ../shared/data/real runs/real-train.npz   (a file, not a link)
#   device: command "scripts/gpu_session.sh 4", timeout_s 600, carry ["runs/real-train.npz"]
#           (about 4 min for part 1 on an H100, then MINUTES of training and the weights' export)
# Environment: as for the two scripts (PYTHON, EXTRA, REAL_PAIRS, ...), passed through.
set -uo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
MINUTES="${1:-4}"
FINAL="${OUT:-$REPO/gpu_session_out}"
WORK="$(mktemp -d)"
mkdir -p "$FINAL"
export PLANA3R_EXT_CACHE="${PLANA3R_EXT_CACHE:-$WORK/ext_cache}"

OUT="$WORK/check" bash "$REPO/scripts/gpu_check.sh"
check=$?
OUT="$WORK/train" bash "$REPO/scripts/train_tiny_gpu.sh" "$MINUTES"
train=$?

mv "$WORK"/train/tiny.safetensors.part-* "$WORK/train/sha256.txt" "$FINAL/" 2>/dev/null
tar -czf "$FINAL/logs.tar.gz" -C "$WORK" --exclude ext_cache check train
printf 'gpu_check %s\ntrain_tiny_gpu %s\n' "$check" "$train" | tee "$FINAL/status.txt"
rm -rf "$WORK"
[ "$check" -eq 0 ] && [ "$train" -eq 0 ]
