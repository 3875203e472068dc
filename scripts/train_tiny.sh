#!/usr/bin/env bash
# Train the embedded `tiny` model on CPU, resumably (run it again after any interruption: it continues from
# RUN_DIR/checkpoint-last.pt with the same data stream and LR schedule).
#
#   nohup scripts/train_tiny.sh [RUN_DIR] > RUN_DIR.log 2>&1 &      # RUN_DIR default: /work/runs/tiny
#
# Environment (all optional):
#   TRAIN_THREADS        torch threads (default 1)
#   TRAIN_UNTIL          ISO time, e.g. 2026-12-13T04:35:00+00:00: train with TRAIN_THREADS until then, then
#   TRAIN_THREADS_AFTER  continue with this many threads (default: TRAIN_THREADS)
#   TRAIN_STEPS          LR-schedule horizon (default 30000 steps of 4 samples)
#   TRAIN_EXPORT         where the latest weights are exported at each checkpoint
#                        (default: plana3r_core/weights/tiny.safetensors in this checkout)
# Checkpoints (checkpoint-last.pt, checkpoint-best.pt), metrics.jsonl and config.json go to RUN_DIR, which
# should be outside git-tracked paths.  A crashed run is restarted (resuming) up to 5 times.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
RUN="${1:-/work/runs/tiny}"
PY="${PYTHON:-$REPO/.venv/bin/python}"
THREADS="${TRAIN_THREADS:-1}"
AFTER="${TRAIN_THREADS_AFTER:-$THREADS}"
mkdir -p "$RUN"

args=(
  --out "$RUN" --model tiny --steps "${TRAIN_STEPS:-30000}" --batch-size 4
  --lr 3e-4 --min-lr 1e-6 --warmup-steps 300 --weight-decay 0.05 --grad-clip 1.0
  --epoch-steps 500 --no-render-epochs 1 --render-every 1
  --ckpt-every 50 --keep-every 1000 --val-every 250 --val-pairs 8 --log-every 10
  --export-weights "${TRAIN_EXPORT:-$REPO/plana3r_core/weights/tiny.safetensors}"
)

train() {  # train THREADS [extra args...]
  local threads="$1"
  shift
  local tries=0
  until OMP_NUM_THREADS="$threads" "$PY" -m plana3r_core.cli train "${args[@]}" --threads "$threads" "$@"; do
    tries=$((tries + 1))
    if [ "$tries" -ge 5 ]; then
      echo "train_tiny: giving up after $tries failed attempts" >&2
      return 1
    fi
    echo "train_tiny: training exited with an error; resuming in 30 s (attempt $((tries + 1)))" >&2
    sleep 30
  done
}

if [ -n "${TRAIN_UNTIL:-}" ] && [ "$(date -u +%s)" -lt "$(date -u -d "$TRAIN_UNTIL" +%s)" ]; then
  echo "train_tiny: $THREADS thread(s) until $TRAIN_UNTIL, then $AFTER"
  train "$THREADS" --stop-at "$TRAIN_UNTIL"
  THREADS="$AFTER"
fi
echo "train_tiny: $THREADS thread(s)"
train "$THREADS"
