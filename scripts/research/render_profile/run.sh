#!/bin/bash
# Instruction counts (callgrind) and single-thread CPU time of the CPU rasterizer, outside torch
# (docs/renderer.md, "CPU speed on AVX2-only machines").  Usage, from the repository root:
#   scripts/research/render_profile/run.sh [CSRC_DIR] [extra g++ flags...]     e.g. ext/csrc -mavx2 -mfma -mprefer-vector-width=128
# The driver runs the P = 1417, 512x384 room scene: inference forward, training forward, backward;
# `driver SCENE REPS THREADS [all|fwd|bwd] [OUT]` writes the outputs to OUT for byte comparison (cmp).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
src=${1:-ext/csrc}; shift || true
work=${WORK:-/tmp/plana3r_render_profile}; mkdir -p "$work"
[ -f "$work/scene1417.bin" ] || .venv/bin/python "$here/dump_scene.py" "$work/scene1417.bin" 1417
g++ -O3 -DNDEBUG -fopenmp -ffp-contract=off "$@" -I"$src" "$here/driver.cpp" "$src/rasterize_cpu.cpp" -o "$work/driver"
F="void plana3r::rasterize_forward_cpu<float>(plana3r::RasterArgs const&, plana3r::ForwardIO<float> const&)"
B="void plana3r::rasterize_backward_cpu<float>(plana3r::RasterArgs const&, plana3r::BackwardIO<float> const&)"
ir() {  # mode, function -> thousands of instructions per call (4 calls: 1 warm-up + 3)
  valgrind --tool=callgrind --callgrind-out-file="$work/cg.out" --collect-atstart=no "--toggle-collect=$2" \
    "$work/driver" "$work/scene1417.bin" 3 1 "$1" >/dev/null 2>&1
  grep -E "^summary|^totals" "$work/cg.out" | head -1 | awk '{print int($2 / 4 / 1000)}'
}
echo "forward $(ir fwd "$F") kIr, training forward $(ir bwd "$F") kIr, backward $(ir bwd "$B") kIr per call"
OMP_WAIT_POLICY=PASSIVE "$work/driver" "$work/scene1417.bin" 20 1 all "$work/out.bin"
