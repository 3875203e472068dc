// CPU backend of the planar splatting renderer: tile binning, per-tile depth sort, per-pixel
// compositing (forward) and the reverse pass over the stored contributor lists (backward), with OpenMP.
// The per-pixel math is in rasterize_math.h, shared with the CUDA kernels.  No Torch headers here.
#include <omp.h>

#include <algorithm>
#include <vector>

#include "rasterize.h"

namespace plana3r {
namespace {

struct TileEntry {
  float key;  // lower bound of the primitive's hit depth in the tile
  int32_t id;
  int32_t x0, x1, y0, y1;  // the primitive's footprint box clipped to the tile (inclusive pixels)
};

template <typename T>
struct Bins {
  int gx = 0, gy = 0;
  std::vector<Prim<T>> prims;     // [P]
  std::vector<Footprint> fps;      // [P] screen footprints (polygon + box)
  std::vector<int64_t> offsets;   // [gx * gy + 1] CSR offsets into entries
  std::vector<TileEntry> entries;  // per tile, unsorted until the tile is rendered
};

template <typename T>
void load_prims(const RasterArgs& a, const T* means, const T* frames, const T* radii, std::vector<Prim<T>>& prims) {
  prims.resize(a.num_prims);
#pragma omp parallel for num_threads(a.num_threads) schedule(static)
  for (int i = 0; i < a.num_prims; ++i) prims[i] = load_prim(means, frames, radii, i);
}

template <typename T>
void bin_prims(const RasterArgs& a, const T* means, const T* frames, const T* radii, Bins<T>& b) {
  const int P = a.num_prims;
  b.gx = (a.width + kTileSize - 1) / kTileSize;
  b.gy = (a.height + kTileSize - 1) / kTileSize;
  load_prims(a, means, frames, radii, b.prims);

  // Footprints in parallel; each primitive's (tile, key) pairs into a per-primitive slice.
  std::vector<std::vector<TileEntry>> pairs(P);
  b.fps.resize(P);
#pragma omp parallel for num_threads(a.num_threads) schedule(dynamic, 16)
  for (int i = 0; i < P; ++i) {
    Footprint& fp = b.fps[i];
    double n[3], nc;
    if (!prim_footprint(means, frames, radii, i, a, fp, n, nc)) continue;
    for (int ty = fp.y0 / kTileSize; ty <= fp.y1 / kTileSize; ++ty)
      for (int tx = fp.x0 / kTileSize; tx <= fp.x1 / kTileSize; ++tx) {
        // The part of the tile inside the footprint box: the only pixels this primitive can touch.
        const int px0 = std::max(tx * kTileSize, fp.x0), px1 = std::min(tx * kTileSize + kTileSize - 1, fp.x1);
        const int py0 = std::max(ty * kTileSize, fp.y0), py1 = std::min(ty * kTileSize + kTileSize - 1, fp.y1);
        float key;
        if (tile_key(n, nc, fp.zmin, px0, py0, px1, py1, a, key))
          pairs[i].push_back(TileEntry{key, ty * b.gx + tx, px0, px1, py0, py1});  // id field: tile for now
      }
  }
  // Counting sort by tile (primitive order is kept inside a tile).
  const int tiles = b.gx * b.gy;
  b.offsets.assign(tiles + 1, 0);
  for (int i = 0; i < P; ++i)
    for (const auto& e : pairs[i]) ++b.offsets[e.id + 1];
  for (int t = 0; t < tiles; ++t) b.offsets[t + 1] += b.offsets[t];
  b.entries.resize(b.offsets[tiles]);
  std::vector<int64_t> fill(b.offsets.begin(), b.offsets.end() - 1);
  for (int i = 0; i < P; ++i)
    for (TileEntry e : pairs[i]) {
      const int t = e.id;
      e.id = i;
      b.entries[fill[t]++] = e;
    }
}

}  // namespace

template <typename T>
void rasterize_forward_cpu(const RasterArgs& a, const ForwardIO<T>& io) {
  Bins<T> b;
  bin_prims(a, io.means, io.frames, io.radii, b);
  const int HW = a.height * a.width, C = a.num_channels;
  const T lam = T(a.lambda_edge), fx = T(a.fx), fy = T(a.fy), cx = T(a.cx), cy = T(a.cy);
  // A hit with w = lambda (r - |offset|) below this has alpha < kAlphaMin: reject it before any exp().
  const T w_reject = T(-kEdgeSupport) - T(1e-3);
  const Prim<T>* prims = b.prims.data();
  auto prim_at = [prims](int32_t id) -> const Prim<T>& { return prims[id]; };
#pragma omp parallel num_threads(a.num_threads)
  {
    // Primitive-major inside a tile: each (depth-sorted) primitive visits only the pixels of its
    // footprint box; every pixel keeps its own sorted contributor list.
    std::vector<PixelList<T>> lists(kTileSize * kTileSize);
    T z_row[kTileSize], wx_row[kTileSize], wy_row[kTileSize], nd_row[kTileSize];
#pragma omp for schedule(dynamic, 1)
    for (int t = 0; t < b.gx * b.gy; ++t) {
      TileEntry* first = b.entries.data() + b.offsets[t];
      TileEntry* last = b.entries.data() + b.offsets[t + 1];
      std::sort(first, last, [](const TileEntry& l, const TileEntry& r) {
        return l.key < r.key || (l.key == r.key && l.id < r.id);
      });
      const int tx = t % b.gx, ty = t / b.gx;
      const int bx = tx * kTileSize, by = ty * kTileSize;
      const int x1 = std::min(a.width, bx + kTileSize), y1 = std::min(a.height, by + kTileSize);
      for (int k = 0; k < kTileSize * kTileSize; ++k) {
        lists[k].n = 0;
        lists[k].closed = false;
      }
      int open = (x1 - bx) * (y1 - by);  // pixels whose list is not closed yet
      T zc_max = T(0);                    // an upper bound of the closing depths of closed pixels
      for (TileEntry* e = first; e != last; ++e) {
        if (open == 0 && T(e->key) > zc_max) break;  // sorted keys: nothing further can enter any pixel
        const Prim<T> p = prims[e->id];
        const Footprint& fp = b.fps[e->id];
        for (int y = e->y0; y <= e->y1; ++y) {
          int xa, xb;  // the row's span of the support polygon, inside this tile
          if (!row_span(fp, y, xa, xb)) continue;
          xa = std::max(xa, e->x0);
          xb = std::min(xb, e->x1);
          if (xa > xb) continue;
          const T dy = (T(y) - cy) / fy;
          const int nx = xb - xa + 1;
          // Branch-free pass over the row (vectorisable); the same operations as eval_hit.
#pragma omp simd
          for (int i = 0; i < nx; ++i) {
            const T dx = (T(xa + i) - cx) / fx;
            const T nd = p.n[0] * dx + p.n[1] * dy + p.n[2];
            const T z = p.nc / (nd < T(0) ? nd : T(-1));
            const T u = z * (p.ax[0] * dx + p.ax[1] * dy + p.ax[2]) - p.cax;
            const T v = z * (p.ay[0] * dx + p.ay[1] * dy + p.ay[2]) - p.cay;
            nd_row[i] = nd;
            z_row[i] = z;
            wx_row[i] = lam * (p.rx - std::fabs(u));
            wy_row[i] = lam * (p.ry - std::fabs(v));
          }
          for (int i = 0; i < nx; ++i) {
            if (!(nd_row[i] < T(0)) || !(z_row[i] >= T(kNearZ)) || wx_row[i] < w_reject || wy_row[i] < w_reject)
              continue;
            const T phx = phi(wx_row[i]), phy = phi(wy_row[i]);
            const T alpha = phx < phy ? phx : phy;
            if (!(alpha >= T(kAlphaMin))) continue;
            PixelList<T>& L = lists[(y - by) * kTileSize + (xa + i - bx)];
            const bool was_closed = L.closed;
            if (!L.accepts_from(z_row[i])) continue;
            L.insert(z_row[i], alpha, e->id);
            if (L.closed) {
              if (!was_closed) --open;
              zc_max = std::max(zc_max, L.z[L.n - 1]);
            }
          }
        }
      }
      for (int y = by; y < y1; ++y)
        for (int x = bx; x < x1; ++x)
          composite(lists[(y - by) * kTileSize + (x - bx)], prim_at, io.features, C, a.hard, y * a.width + x, HW,
                    io.depth, io.alpha, io.normal, io.median, io.prim_id, io.features_out, io.n_contrib, io.contrib);
    }
  }
}

template <typename T>
void rasterize_backward_cpu(const RasterArgs& a, const BackwardIO<T>& io) {
  const int P = a.num_prims, C = a.num_channels, HW = a.height * a.width;
  constexpr int kGeo = 14;  // c 3, a_x 3, a_y 3, n 3, rx, ry
  const int S = kGeo + C;
  std::vector<Prim<T>> prims;
  load_prims(a, io.means, io.frames, io.radii, prims);
  const Prim<T>* pp = prims.data();
  const T* means = io.means;
  auto prim_at = [pp](int32_t id) -> const Prim<T>& { return pp[id]; };
  auto center_at = [means](int32_t id, T c[3]) {
    for (int k = 0; k < 3; ++k) c[k] = means[3 * int64_t(id) + k];
  };
  const int nt = std::max(1, a.num_threads);
  std::vector<double> acc(size_t(nt) * P * S, 0.0);  // per-thread accumulators (no atomics)
  const T lam = T(a.lambda_edge), fx = T(a.fx), fy = T(a.fy), cx = T(a.cx), cy = T(a.cy);
#pragma omp parallel num_threads(nt)
  {
    double* mine = acc.data() + size_t(omp_get_thread_num()) * P * S;
    auto accum = [&](int32_t id, const PrimGrad<T>& g, T w) {
      double* r = mine + size_t(id) * S;
      for (int k = 0; k < 3; ++k) {
        r[k] += g.c[k];
        r[3 + k] += g.ax[k];
        r[6 + k] += g.ay[k];
        r[9 + k] += g.n[k];
      }
      r[12] += g.rx;
      r[13] += g.ry;
      (void)w;
    };
#pragma omp for schedule(static, 4)  // fixed row -> thread map: deterministic sums
    for (int y = 0; y < a.height; ++y) {
      const T dy = (T(y) - cy) / fy;
      for (int x = 0; x < a.width; ++x) {
        const int pix = y * a.width + x;
        const int n = io.n_contrib[pix];
        if (n == 0) continue;
        const T dx = (T(x) - cx) / fx;
        const T gN[3] = {io.grad_normal[pix], io.grad_normal[HW + pix], io.grad_normal[2 * HW + pix]};
        const T* gF = io.grad_features ? io.grad_features + pix : nullptr;
        auto accum_all = [&](int32_t id, const PrimGrad<T>& g, T w) {
          accum(id, g, w);
          if (!a.hard && gF) {
            double* r = mine + size_t(id) * S + kGeo;
            for (int ch = 0; ch < C; ++ch) r[ch] += double(w) * double(gF[int64_t(ch) * HW]);
          }
        };
        pixel_backward(pix, HW, n, io.contrib, dx, dy, lam, prim_at, center_at, io.features, C, a.hard,
                       io.grad_depth[pix], io.grad_alpha[pix], gN, io.grad_median[pix], gF, accum_all);
        if (a.hard && gF && io.prim_id[pix] >= 0) {
          double* r = mine + size_t(io.prim_id[pix]) * S + kGeo;
          for (int ch = 0; ch < C; ++ch) r[ch] += double(gF[int64_t(ch) * HW]);
        }
      }
    }
  }
  // Reduce the per-thread accumulators into the outputs.
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int i = 0; i < P; ++i) {
    double r[kGeo + 64];
    for (int base = 0; base < S; base += kGeo + 64) {
      const int len = std::min(S - base, kGeo + 64);
      for (int k = 0; k < len; ++k) r[k] = 0.0;
      for (int t = 0; t < nt; ++t) {
        const double* src = acc.data() + (size_t(t) * P + i) * S + base;
        for (int k = 0; k < len; ++k) r[k] += src[k];
      }
      for (int k = 0; k < len; ++k) {
        const int q = base + k;
        if (q < 3) io.grad_means[3 * i + q] = T(r[k]);
        else if (q < 12) io.grad_frames[9 * i + (q - 3)] = T(r[k]);  // rows a_x, a_y, n
        else if (q < kGeo) io.grad_radii[2 * i + (q - 12)] = T(r[k]);
        else if (io.grad_features_in) io.grad_features_in[int64_t(i) * C + (q - kGeo)] = T(r[k]);
      }
    }
  }
}

template void rasterize_forward_cpu<float>(const RasterArgs&, const ForwardIO<float>&);
template void rasterize_forward_cpu<double>(const RasterArgs&, const ForwardIO<double>&);
template void rasterize_backward_cpu<float>(const RasterArgs&, const BackwardIO<float>&);
template void rasterize_backward_cpu<double>(const RasterArgs&, const BackwardIO<double>&);

}  // namespace plana3r
