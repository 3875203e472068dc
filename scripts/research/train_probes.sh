#!/usr/bin/env bash
# One-at-a-time training probes (issue 17, docs/model_tiny.md "Run 6"): each probe trains `tiny` for 250 steps
# from the shipped weights with the same seeds and schedule, then is evaluated network-only on the real
# evaluation split and 100 held-out synthetic pairs.  Probes run one after another (one core each).
#
#   scripts/research/train_probes.sh RUNS_DIR PACK [NAME=VARS ...]
#   e.g. scripts/research/train_probes.sh /work/runs /work/runs/real-train.npz \
#          "6d=TRAIN_SYNTHETIC=default" "6f=TRAIN_SYNTHETIC=real-stats TRAIN_PHOTOS=PACK"
#
# VARS are train_tiny.sh variables separated by spaces; the word PACK is replaced by the pack path.
# Results: RUNS_DIR/tiny<NAME>/checkpoint-250.pt, RUNS_DIR/eval-<NAME>-{split,syn}.{json,txt}.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
RUNS="$1"
PACK="$2"
shift 2
ROOT="${REAL_ROOT:-$REPO/../shared/data/real}"
cd "$REPO"
for probe in "$@"; do
  name="${probe%%=*}"
  vars="${probe#*=}"
  run="$RUNS/tiny$name"
  mkdir -p "$run"
  # shellcheck disable=SC2086
  env ${vars//PACK/$PACK} TRAIN_SEED_OFFSET=6100000 TRAIN_STEPS=1200 TRAIN_WARMUP=100 TRAIN_RENDER_EVERY=2 \
    TRAIN_WORKERS=1 TRAIN_LR=5e-5 TRAIN_KEEP_EVERY=250 TRAIN_EXPORT="$run/latest.safetensors" \
    scripts/train_tiny.sh "$run" > "$run.log" 2>&1 &
  pid=$!
  until [ -f "$run/checkpoint-250.pt" ]; do
    sleep 10
    kill -0 "$pid" 2>/dev/null || { echo "probe $name: training ended before step 250 (see $run.log)" >&2; exit 1; }
  done
  pkill -TERM -f "cli train --out $run " || true  # the trainer checkpoints and stops; its data workers ignore TERM
  wait "$pid" || true
  for data in "split:$ROOT" synthetic:100; do
    kind=$([ "$data" = synthetic:100 ] && echo syn || echo split)
    .venv/bin/plana3r eval --data "$data" --checkpoint "$run/checkpoint-250.pt" --threads 1 --pose network \
      --no-refine --no-baselines --json "$RUNS/eval-$name-$kind.json" > "$RUNS/eval-$name-$kind.txt" 2>&1
  done
  echo "probe $name: done"
done
