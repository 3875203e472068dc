// Standalone driver: forward (inference + training) and backward of the CPU rasterizer on a dumped scene.
#include <omp.h>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>
#include <algorithm>
#include "rasterize.h"
using namespace plana3r;
#include <time.h>
static double now() { timespec ts; clock_gettime(getenv("WALL") ? CLOCK_MONOTONIC : CLOCK_PROCESS_CPUTIME_ID, &ts); return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6; }
int main(int argc, char** argv) {
  const char* path = argv[1];
  int reps = atoi(argv[2]);
  int nt = atoi(argv[3]);
  const char* mode = argc > 4 ? argv[4] : "all";
  const char* outp = argc > 5 ? argv[5] : nullptr;
  FILE* f = fopen(path, "rb");
  int hdr[3]; fread(hdr, 4, 3, f);
  double k[4]; fread(k, 8, 4, f);
  int P = hdr[0], H = hdr[1], W = hdr[2], HW = H * W;
  std::vector<float> c(P * 3), fr(P * 9), r(P * 2), up0(3 * HW), up1(3 * HW);
  fread(c.data(), 4, c.size(), f); fread(fr.data(), 4, fr.size(), f); fread(r.data(), 4, r.size(), f);
  fread(up0.data(), 4, up0.size(), f); fread(up1.data(), 4, up1.size(), f); fclose(f);
  RasterArgs a; a.num_prims = P; a.height = H; a.width = W; a.fx = k[0]; a.fy = k[1]; a.cx = k[2]; a.cy = k[3];
  a.num_threads = nt;
  std::vector<float> depth(HW), alpha(HW), normal(3 * HW), median(HW), gm(P * 3), gf(P * 9), gr(P * 2);
  std::vector<int64_t> pid(HW); std::vector<int32_t> nc(HW), contrib(size_t(kMaxContributors) * HW);
  ForwardIO<float> io{c.data(), fr.data(), r.data(), nullptr, depth.data(), alpha.data(), normal.data(), median.data(), pid.data(), nullptr, nullptr, nullptr};
  ForwardIO<float> iot = io; iot.n_contrib = nc.data(); iot.contrib = contrib.data();
  BackwardIO<float> b{c.data(), fr.data(), r.data(), nullptr, nc.data(), contrib.data(), pid.data(), up0.data(), up0.data() + HW, up1.data(), up0.data() + 2 * HW, nullptr, gm.data(), gf.data(), gr.data(), nullptr};
  double tf = 1e9, tt = 1e9, tb = 1e9;
  for (int i = 0; i < reps + 1; ++i) {
    if (!strcmp(mode, "all") || !strcmp(mode, "fwd")) { double t0 = now(); rasterize_forward_cpu(a, io); double t = now() - t0; if (i) tf = std::min(tf, t); }
    if (!strcmp(mode, "all") || !strcmp(mode, "bwd")) {
      double t0 = now(); rasterize_forward_cpu(a, iot); double t = now() - t0; if (i) tt = std::min(tt, t);
      t0 = now(); rasterize_backward_cpu(a, b); t = now() - t0; if (i) tb = std::min(tb, t);
    }
  }
  printf("P=%d threads=%d fwd %.3f ms  fwd(train) %.3f ms  bwd %.3f ms\n", P, nt, tf, tt, tb);
  if (outp) {
    FILE* o = fopen(outp, "wb");
    for (auto* v : {&depth, &alpha, &normal, &median, &gm, &gf, &gr}) fwrite(v->data(), 4, v->size(), o);
    fwrite(pid.data(), 8, HW, o); fwrite(nc.data(), 4, HW, o);
    fclose(o);
  }
}
