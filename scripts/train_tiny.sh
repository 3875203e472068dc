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
#   TRAIN_INIT           weights to start a NEW run folder from (default: the committed
#                        plana3r_core/weights/tiny.safetensors when it exists; "none" = from scratch).
#                        Run folders outside the repository do not survive a machine change, so a new
#                        session continues from the shipped weights with a fresh optimizer and schedule.
#   TRAIN_SEED_OFFSET    first synthetic training seed (default 0; give each continued run new seeds,
#                        e.g. 1000000 × the number of earlier runs)
#   TRAIN_NO_RENDER_EPOCHS  warm-up epochs without rendering (default 1 from scratch, 0 when continuing)
#   TRAIN_RENDER_EVERY   render losses every n steps (default 1)
#   TRAIN_WORKERS        data-generating worker processes (default 0)
#   TRAIN_REAL           packed real training split (.npz: python -m plana3r_core.data.realpack
#                        ../shared/data/real RUN_DIR/real-train.npz); default: none (synthetic only)
#   TRAIN_REAL_PAIRS     of the 2 pairs per step, this many are real (default 1)
#   TRAIN_REAL_SCALE_FREE=1  supervise the real pairs up to scale only (--real-scale-free)
#   TRAIN_STOP_AT        ISO time: checkpoint and stop there (and end the script); SIGTERM to the python
#                        process does the same at any time
#   TRAIN_SYNTHETIC      synthetic training rooms: default | real-stats (synthetic.real_statistics_config)
#   TRAIN_PHOTOS         packed real training split whose photos texture the synthetic rooms (phototex.py)
#   TRAIN_PHOTO_FRACTION fraction of a room's materials given a photo (default 0.5)
#   TRAIN_PHOTO_METRIC=1 print the photo textures at their real width (--photo-metric)
#   TRAIN_CLUTTER        "MIN MAX" or MIN,MAX: non-planar clutter objects per synthetic room (clutter.py), e.g. 2,8
#   TRAIN_TABLETOP       "MIN MAX" or MIN,MAX: small objects on the furniture tops (clutter.add_tabletop), e.g. 2,6
#   TRAIN_CLOSE_UPS      fraction of synthetic pairs that are close-ups of desks and furniture (cameras.sample_close)
#   TRAIN_ROOM_SIZE      "MIN MAX" or MIN,MAX: side lengths of the synthetic rooms in metres (default 3,7), e.g. 3,12
#   TRAIN_WARMUP         LR warm-up steps (default 300)
#   TRAIN_LR             peak learning rate (default 3e-4)
#   TRAIN_KEEP_EVERY     keep checkpoint-{step}.pt every n steps (default 1000)
#   TRAIN_AMP            autocast: auto (default: off on CPU) | off | bf16 | fp16; bf16 trains 1.27x faster on
#                        an AMX CPU (docs/training.md, "Sixth session")
# Checkpoints (checkpoint-last.pt, checkpoint-best.pt), metrics.jsonl and config.json go to RUN_DIR, which
# should be outside git-tracked paths.  A crashed run is restarted (resuming) up to 5 times.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
RUN="${1:-/work/runs/tiny}"
PY="${PYTHON:-$REPO/.venv/bin/python}"
THREADS="${TRAIN_THREADS:-1}"
AFTER="${TRAIN_THREADS_AFTER:-$THREADS}"
mkdir -p "$RUN"

SHIPPED="$REPO/plana3r_core/weights/tiny.safetensors"
INIT="${TRAIN_INIT:-}"
if [ -z "$INIT" ] && [ -f "$SHIPPED" ]; then INIT="$SHIPPED"; fi
if [ "$INIT" = "none" ]; then INIT=""; fi
if [ -n "$INIT" ] && [ ! -f "$RUN/checkpoint-last.pt" ] && [ ! -f "$RUN/init.safetensors" ]; then
  cp "$INIT" "$RUN/init.safetensors"  # a copy: the export below may overwrite the shipped file
fi
NO_RENDER="${TRAIN_NO_RENDER_EPOCHS:-1}"
init_args=()
if [ -f "$RUN/init.safetensors" ]; then
  init_args=(--init-weights "$RUN/init.safetensors")  # ignored by the trainer when it resumes
  NO_RENDER="${TRAIN_NO_RENDER_EPOCHS:-0}"
fi

args=(
  --out "$RUN" --model tiny --steps "${TRAIN_STEPS:-30000}" --batch-size 4
  --lr "${TRAIN_LR:-3e-4}" --min-lr 1e-6 --warmup-steps "${TRAIN_WARMUP:-300}" --weight-decay 0.05 --grad-clip 1.0
  --epoch-steps 500 --no-render-epochs "$NO_RENDER" --render-every "${TRAIN_RENDER_EVERY:-1}"
  --ckpt-every 50 --keep-every "${TRAIN_KEEP_EVERY:-1000}" --val-every 250 --val-pairs 8 --log-every 10
  --seed-offset "${TRAIN_SEED_OFFSET:-0}" --workers "${TRAIN_WORKERS:-0}"
  --export-weights "${TRAIN_EXPORT:-$SHIPPED}"
  "${init_args[@]}"
)
if [ -n "${TRAIN_SYNTHETIC:-}" ]; then
  args+=(--synthetic "$TRAIN_SYNTHETIC")
fi
if [ -n "${TRAIN_STOP_AT:-}" ]; then
  args+=(--stop-at "$TRAIN_STOP_AT")
fi
if [ -n "${TRAIN_AMP:-}" ]; then
  args+=(--amp "$TRAIN_AMP")
fi
if [ -n "${TRAIN_REAL:-}" ]; then
  args+=(--real-data "$TRAIN_REAL" --real-pairs "${TRAIN_REAL_PAIRS:-1}")
  if [ -n "${TRAIN_REAL_SCALE_FREE:-}" ]; then args+=(--real-scale-free); fi
fi
if [ -n "${TRAIN_CLUTTER:-}" ]; then
  read -r clutter_min clutter_max <<< "${TRAIN_CLUTTER//,/ }"  # "2 8" or "2,8"
  args+=(--clutter "$clutter_min" "$clutter_max")
fi
if [ -n "${TRAIN_TABLETOP:-}" ]; then
  read -r top_min top_max <<< "${TRAIN_TABLETOP//,/ }"
  args+=(--tabletop "$top_min" "$top_max")
fi
if [ -n "${TRAIN_ROOM_SIZE:-}" ]; then
  read -r room_min room_max <<< "${TRAIN_ROOM_SIZE//,/ }"
  args+=(--room-size "$room_min" "$room_max")
fi
if [ -n "${TRAIN_CLOSE_UPS:-}" ]; then
  args+=(--close-ups "$TRAIN_CLOSE_UPS")
fi
if [ -n "${TRAIN_PHOTOS:-}" ]; then
  args+=(--photo-textures "$TRAIN_PHOTOS" --photo-fraction "${TRAIN_PHOTO_FRACTION:-0.5}")
  if [ -n "${TRAIN_PHOTO_METRIC:-}" ]; then args+=(--photo-metric); fi
fi

train() {  # train THREADS [extra args...]
  local threads="$1"
  shift
  local tries=0
  until OMP_NUM_THREADS="$threads" "$PY" -m plana3r_cli train "${args[@]}" --threads "$threads" "$@"; do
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
