// CPU backend of the planar splatting renderer: tile binning, per-tile depth sort, per-pixel
// compositing (forward) and the reverse pass over the stored contributor lists (backward), with OpenMP.
// The per-pixel math is in rasterize_math.h, shared with the CUDA kernels.  No Torch headers here.
#include <omp.h>

#include <algorithm>
#include <vector>

#include "rasterize.h"

namespace plana3r {
namespace {

constexpr int kTilePixels = kTileSize * kTileSize;
constexpr int kLanes = 4;  // columns per vectorised group in the row pass (one SSE register of floats)

struct TileEntry {
  float key;  // lower bound of the primitive's hit depth in the tile
  int32_t id;
  int32_t x0, x1, y0, y1;  // the primitive's footprint box clipped to the tile (inclusive pixels)
};

struct BinnedEntry {  // a TileEntry before the counting sort by tile
  TileEntry e;
  int32_t tile;
};

// Scratch of one forward call, kept per calling thread and reused by its next call: no per-call allocation
// or zero fill once the buffers have grown to the scene size.
template <typename T>
struct ForwardScratch {
  std::vector<Prim<T>> prims;                   // [P]
  std::vector<std::vector<BinnedEntry>> pairs;  // per OpenMP thread: its primitives' (tile, key) entries
  std::vector<int64_t> counts;                  // [threads, tiles] entries per tile, then scatter positions
  std::vector<int64_t> offsets;                 // [tiles + 1] CSR offsets into entries
  std::vector<TileEntry> entries;               // per tile, unsorted until the tile is rendered
};

// The contributor lists of one tile's pixels, interleaved (entry k of pixel q at [k][q]): the first entries
// of all pixels, which most pixels never go beyond, share a few cache lines.
template <typename T>
struct TileLists {
  int32_t n[kTilePixels];
  bool closed[kTilePixels];
  T zclose[kTilePixels];  // depth of the last entry of a closed list, +inf while open (see accepts_from)
  T z[kMaxContributors + 1][kTilePixels];
  T a[kMaxContributors + 1][kTilePixels];
  int32_t id[kMaxContributors + 1][kTilePixels];
};

// This thread's tile lists (looked up once per parallel region: every access to a thread_local in a shared
// library is a __tls_get_addr call).
template <typename T>
__attribute__((noinline)) TileLists<T>& thread_tile_lists() {
  static thread_local TileLists<T> lists;
  return lists;
}

template <typename T>
void load_prims(const RasterArgs& a, const T* means, const T* frames, const T* radii, std::vector<Prim<T>>& prims) {
  prims.resize(a.num_prims);
#pragma omp parallel for num_threads(a.num_threads) schedule(static)
  for (int i = 0; i < a.num_prims; ++i) prims[i] = load_prim(means, frames, radii, i);
}

// Primitives [lo, hi): their Prim and footprint; their (tile, key) entries are appended to `out`.
template <typename T>
void bin_range(const RasterArgs& a, const ForwardIO<T>& io, int gx, int lo, int hi, ForwardScratch<T>& s,
               std::vector<BinnedEntry>& out) {
  for (int i = lo; i < hi; ++i) {
    s.prims[i] = load_prim(io.means, io.frames, io.radii, i);
    Footprint fp;
    double n[3], nc;
    if (!prim_footprint(io.means, io.frames, io.radii, i, a, fp, n, nc)) continue;
    for (int ty = fp.y0 / kTileSize; ty <= fp.y1 / kTileSize; ++ty)
      for (int tx = fp.x0 / kTileSize; tx <= fp.x1 / kTileSize; ++tx) {
        // The part of the tile inside the footprint box: the only pixels this primitive can touch.
        const int px0 = std::max(tx * kTileSize, fp.x0), px1 = std::min(tx * kTileSize + kTileSize - 1, fp.x1);
        const int py0 = std::max(ty * kTileSize, fp.y0), py1 = std::min(ty * kTileSize + kTileSize - 1, fp.y1);
        float key;
        if (tile_key(n, nc, fp.zmin, px0, py0, px1, py1, a, key))
          out.push_back(BinnedEntry{TileEntry{key, i, px0, px1, py0, py1}, ty * gx + tx});
      }
  }
}

// A tile's place in the image and the ray directions of its columns and rows.
template <typename T>
struct TileFrame {
  int bx, by;  // first pixel
  int x1, y1;  // one past the last pixel (clipped to the image)
  T dxs[kTileSize], dys[kTileSize];
};

template <typename T>
TileFrame<T> tile_frame(const RasterArgs& a, int gx, int t) {
  TileFrame<T> f;
  f.bx = t % gx * kTileSize;
  f.by = t / gx * kTileSize;
  f.x1 = std::min(a.width, f.bx + kTileSize);
  f.y1 = std::min(a.height, f.by + kTileSize);
  const T fx = T(a.fx), fy = T(a.fy), cx = T(a.cx), cy = T(a.cy);
  for (int i = 0; i < kTileSize; ++i) {
    f.dxs[i] = (T(f.bx + i) - cx) / fx;
    f.dys[i] = (T(f.by + i) - cy) / fy;
  }
  return f;
}

// Which of the tile's pixels are still open (their list can take more hits), per row and in all, and upper
// bounds of the closing depths of the closed ones: the walk's early exits.
template <typename T>
struct TileOpen {
  int row_open[kTileSize];  // per tile row: pixels whose list is not closed yet
  T row_zc[kTileSize];      // per tile row: an upper bound of its closed pixels' closing depths
  int open;                 // pixels whose list is not closed yet
  T zc_max;                 // an upper bound of the closing depths of closed pixels
};

// Empty lists for the tile's pixels; every pixel open.
template <typename T>
void reset_tile(const TileFrame<T>& f, TileLists<T>& L, TileOpen<T>& o) {
  for (int q = 0; q < kTilePixels; ++q) {
    L.n[q] = 0;
    L.closed[q] = false;
    L.zclose[q] = T(INFINITY);
  }
  for (int r = 0; r < kTileSize; ++r) {
    o.row_open[r] = f.by + r < f.y1 ? f.x1 - f.bx : 0;
    o.row_zc[r] = T(0);
  }
  o.open = (f.x1 - f.bx) * (f.y1 - f.by);
  o.zc_max = T(0);
}

// Can an entry (depth key `key`) be skipped on tile row r, columns [c0, c1], because every pixel of the row
// is closed and the primitive's least depth on that segment is behind all of them?
template <typename T>
bool row_hidden(const Prim<T>& p, T key, const TileFrame<T>& f, const TileOpen<T>& o, int r, int c0, int c1) {
  if (o.row_open[r] != 0) return false;
  if (key > o.row_zc[r]) return true;
  // The least hit depth on this row's segment (1/z = n.d / n.c is linear in x: its maximum is at an end),
  // rounded down well beyond the float rounding of the depths computed in the row pass.
  const T inv0 = (p.n[0] * f.dxs[c0] + p.n[1] * f.dys[r] + p.n[2]) / p.nc;
  const T inv1 = (p.n[0] * f.dxs[c1] + p.n[1] * f.dys[r] + p.n[2]) / p.nc;
  const T inv = inv0 > inv1 ? inv0 : inv1;
  return inv > T(0) && T(1) / inv * T(1 - 1e-5) > o.row_zc[r];
}

// Insert hit (z, alpha) of primitive `id` into the list of pixel q (tile row r) and update the open counts.
template <typename T>
void insert_hit(TileLists<T>& L, TileOpen<T>& o, int q, int r, T z, T alpha, int32_t id) {
  const bool was_closed = L.closed[q];
  int n = L.n[q];
  bool closed = was_closed;
  list_insert(&L.z[0][q], &L.a[0][q], &L.id[0][q], kTilePixels, n, closed, z, alpha, id);
  L.n[q] = n;
  if (!closed) return;
  const T zc_q = L.z[n - 1][q];
  L.closed[q] = true;
  L.zclose[q] = zc_q;
  if (!was_closed) {
    --o.open;
    --o.row_open[r];
  }
  o.zc_max = std::max(o.zc_max, zc_q);
  o.row_zc[r] = std::max(o.row_zc[r], zc_q);
}

// One entry on tile row r, columns [c0, c1]: a branch-free pass over the groups of kLanes columns that hold
// them (fixed length, vectorised) gives the hits and which of them can enter their pixel's list; then the
// sorted insert for those (exp() only in the soft band).
template <typename T>
void entry_row(const Prim<T>& p, int32_t id, const TileFrame<T>& f, int r, int c0, int c1, T lam,
               TileLists<T>& L, TileOpen<T>& o) {
  // A hit with w = lambda (r - |offset|) below this has alpha < kAlphaMin: reject it before any exp().
  const T w_reject = T(-kEdgeSupport) - T(1e-3);
  const T dy = f.dys[r];
  const T* zc = L.zclose + r * kTileSize;
  T z_row[kTileSize], wx_row[kTileSize], wy_row[kTileSize];
  int ok_row[kTileSize];
  for (int g = c0 / kLanes * kLanes; g <= c1; g += kLanes) {
#pragma omp simd
    for (int i = g; i < g + kLanes; ++i) {
      T nd, z, dax, day, u, v, wx, wy;
      hit_core(p, f.dxs[i], dy, lam, nd, z, dax, day, u, v, wx, wy);
      z_row[i] = z;
      wx_row[i] = wx;
      wy_row[i] = wy;
      ok_row[i] = hit_facing(nd, z) & (wx >= w_reject) & (wy >= w_reject) & !(z > zc[i]);
    }
  }
  for (int i = c0; i <= c1; ++i) {
    if (!ok_row[i]) continue;
    bool active_x;
    const T alpha = alpha_of(wx_row[i], wy_row[i], active_x);
    if (!(alpha >= T(kAlphaMin))) continue;
    insert_hit(L, o, r * kTileSize + i, r, z_row[i], alpha, id);
  }
}

// Walk the tile's entries (sorted by depth key) primitive-major into the pixels' sorted lists.
template <typename T>
void walk_entries(const RasterArgs& a, const Prim<T>* prims, const TileFrame<T>& f, const TileEntry* first,
                  const TileEntry* last, TileLists<T>& L, TileOpen<T>& o) {
  const T lam = T(a.lambda_edge);
  for (const TileEntry* e = first; e != last; ++e) {
    // Keys are lower bounds of the hit depths and sorted: past every closing depth, nothing can enter.
    const T key = T(e->key);
    if (o.open == 0 && key > o.zc_max) break;
    const Prim<T> p = prims[e->id];
    const int c0 = e->x0 - f.bx, c1 = e->x1 - f.bx;  // the entry's columns in the tile
    for (int y = e->y0; y <= e->y1; ++y) {
      const int r = y - f.by;
      if (!row_hidden(p, key, f, o, r, c0, c1)) entry_row(p, e->id, f, r, c0, c1, lam, L, o);
    }
  }
}

// A tile row whose lists all hold at most two entries (most rows), without features: composite_upto2() over
// the row, vectorised.  Its inputs are gathered first into local arrays, missing entries as zeros (id -1).
template <typename T>
void composite_row_upto2(const RasterArgs& a, const ForwardIO<T>& io, const Prim<T>* prims, const TileLists<T>& L,
                         int q0, int pix0, int w) {
  const int HW = a.height * a.width;
  T ea[2][kTileSize], ez[2][kTileSize], en[2][3][kTileSize];
  int32_t eid[2][kTileSize], best[kTileSize];
  for (int k = 0; k < 2; ++k)
    for (int i = 0; i < kTileSize; ++i) {
      ea[k][i] = ez[k][i] = en[k][0][i] = en[k][1][i] = en[k][2][i] = T(0);
      eid[k][i] = -1;
    }
  for (int i = 0; i < w; ++i) {  // the entries and their normals (and the ids for the backward)
    const int q = q0 + i, n = L.n[q];
    for (int k = 0; k < n; ++k) {
      const int32_t id = L.id[k][q];
      const Prim<T>& p = prims[id];
      ea[k][i] = L.a[k][q];
      ez[k][i] = L.z[k][q];
      eid[k][i] = id;
      for (int j = 0; j < 3; ++j) en[k][j][i] = p.n[j];
      if (io.contrib != nullptr) io.contrib[int64_t(k) * HW + pix0 + i] = id;
    }
  }
  T* depth = io.depth + pix0;
  T* alpha = io.alpha + pix0;
  T* nx = io.normal + pix0;
  T* median = io.median + pix0;
#pragma omp simd
  for (int i = 0; i < w; ++i)
    composite_upto2(ea[0][i], ez[0][i], eid[0][i], en[0][0][i], en[0][1][i], en[0][2][i], ea[1][i], ez[1][i],
                    eid[1][i], en[1][0][i], en[1][1][i], en[1][2][i], depth[i], alpha[i], nx[i], nx[HW + i],
                    nx[2 * HW + i], median[i], best[i]);
  for (int i = 0; i < w; ++i) io.prim_id[pix0 + i] = best[i];
  if (io.n_contrib != nullptr)
    for (int i = 0; i < w; ++i) io.n_contrib[pix0 + i] = L.n[q0 + i];
}

// Composite the tile's pixels, row by row: the vectorised short-list path where it applies, else per pixel.
template <typename T>
void composite_tile(const RasterArgs& a, const ForwardIO<T>& io, const Prim<T>* prims, const TileFrame<T>& f,
                    const TileLists<T>& L) {
  auto prim_at = [prims](int32_t id) -> const Prim<T>& { return prims[id]; };
  const int w = f.x1 - f.bx;
  for (int y = f.by; y < f.y1; ++y) {
    const int q0 = (y - f.by) * kTileSize, pix0 = y * a.width + f.bx;
    int most = 0;  // the longest list of the row
    for (int i = 0; i < w; ++i) most = std::max(most, L.n[q0 + i]);
    if (most <= 2 && a.num_channels == 0) {
      composite_row_upto2(a, io, prims, L, q0, pix0, w);
      continue;
    }
    for (int i = 0; i < w; ++i)
      composite(ListView<T>{L.n[q0 + i], &L.z[0][q0 + i], &L.a[0][q0 + i], &L.id[0][q0 + i], kTilePixels},
                prim_at, a, io, pix0 + i);
  }
}

// One tile: sort its entries by depth key (ties by primitive index), walk them into the pixels' sorted
// lists, then composite the tile's pixels.
template <typename T>
void render_tile(const RasterArgs& a, const ForwardIO<T>& io, const ForwardScratch<T>& s, int gx, int t,
                 TileEntry* first, TileEntry* last, TileLists<T>& L) {
  std::sort(first, last, [](const TileEntry& l, const TileEntry& r) {
    return l.key < r.key || (l.key == r.key && l.id < r.id);
  });
  const TileFrame<T> f = tile_frame<T>(a, gx, t);
  TileOpen<T> o;
  reset_tile(f, L, o);
  walk_entries(a, s.prims.data(), f, first, last, L, o);
  composite_tile(a, io, s.prims.data(), f, L);
}

}  // namespace

template <typename T>
void rasterize_forward_cpu(const RasterArgs& a, const ForwardIO<T>& io) {
  // The calling thread's scratch (a reference: inside the parallel region the name of a thread_local
  // would resolve to each worker's own copy).
  static thread_local ForwardScratch<T> scratch;
  ForwardScratch<T>& s = scratch;
  const int P = a.num_prims;
  const int gx = (a.width + kTileSize - 1) / kTileSize, gy = (a.height + kTileSize - 1) / kTileSize;
  const int tiles = gx * gy;
  const int nt = std::max(1, a.num_threads);
  s.prims.resize(P);
  if (int(s.pairs.size()) < nt) s.pairs.resize(nt);
  s.counts.resize(size_t(nt) * tiles);
  s.offsets.resize(tiles + 1);
  // One parallel region (each fork/join wakes the sleeping workers under OMP_WAIT_POLICY=PASSIVE).
#pragma omp parallel num_threads(nt)
  {
    const int tid = omp_get_thread_num(), nth = omp_get_num_threads();
    // 1. Footprints and (tile, key) entries, a contiguous block of primitives per thread.
    std::vector<BinnedEntry>& mine = s.pairs[tid];
    mine.clear();
    bin_range(a, io, gx, int(int64_t(P) * tid / nth), int(int64_t(P) * (tid + 1) / nth), s, mine);
    int64_t* cnt = s.counts.data() + size_t(tid) * tiles;
    std::fill(cnt, cnt + tiles, 0);
    for (const BinnedEntry& b : mine) ++cnt[b.tile];
#pragma omp barrier
    // 2. Counting sort by tile: CSR offsets, then each thread scatters its entries.
#pragma omp single
    {
      int64_t total = 0;
      for (int t = 0; t < tiles; ++t) {
        s.offsets[t] = total;
        for (int k = 0; k < nth; ++k) {
          int64_t& c = s.counts[size_t(k) * tiles + t];
          const int64_t here = c;
          c = total;  // thread k's first slot in tile t
          total += here;
        }
      }
      s.offsets[tiles] = total;
      s.entries.resize(total);
    }  // implicit barrier
    for (const BinnedEntry& b : mine) s.entries[cnt[b.tile]++] = b.e;
#pragma omp barrier
    // 3. Tiles, dynamically scheduled in runs of half a row of tiles: with single tiles, two threads work on
    // neighbouring tiles at the same time, which contend for cache lines (5.5 instead of 4.2 ms on 2 cores
    // at 512 x 384); half rows balance the end better than whole rows.
    TileLists<T>& lists = thread_tile_lists<T>();
    const int run = std::max(1, gx / 2);
#pragma omp for schedule(dynamic, run)
    for (int t = 0; t < tiles; ++t)
      render_tile(a, io, s, gx, t, s.entries.data() + s.offsets[t], s.entries.data() + s.offsets[t + 1], lists);
  }
}

namespace {

// The reverse pass over the rows of the image into this thread's accumulators `mine` ([P, S] doubles:
// c 3, a_x 3, a_y 3, n 3, rx, ry, then the C feature gradients).  kFeatures = false is the common training
// call without features: pixel_backward() is then inlined with C = 0 and its feature terms vanish.
constexpr int kGeo = 14;  // c 3, a_x 3, a_y 3, n 3, rx, ry

template <typename T, bool kFeatures>
void backward_rows(const RasterArgs& a, const BackwardIO<T>& io, const Prim<T>* pp, int S, double* mine) {
  const int C = kFeatures ? a.num_channels : 0, HW = a.height * a.width;
  const bool hard = kFeatures && a.hard;
  const T lam = T(a.lambda_edge), fx = T(a.fx), fy = T(a.fy), cx = T(a.cx), cy = T(a.cy);
  const T* means = io.means;
  auto prim_at = [pp](int32_t id) -> const Prim<T>& { return pp[id]; };
  auto center_at = [means](int32_t id, T c[3]) {
    for (int k = 0; k < 3; ++k) c[k] = means[3 * int64_t(id) + k];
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
      const T* gF = kFeatures && io.grad_features ? io.grad_features + pix : nullptr;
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
        if (kFeatures && !hard && gF)
          for (int ch = 0; ch < C; ++ch) r[kGeo + ch] += double(w) * double(gF[int64_t(ch) * HW]);
      };
      pixel_backward(pix, HW, n, io.contrib, dx, dy, lam, prim_at, center_at, kFeatures ? io.features : nullptr,
                     C, hard, io.grad_depth[pix], io.grad_alpha[pix], gN, io.grad_median[pix], gF, accum);
      if (hard && gF && io.prim_id[pix] >= 0) {
        double* r = mine + size_t(io.prim_id[pix]) * S + kGeo;
        for (int ch = 0; ch < C; ++ch) r[ch] += double(gF[int64_t(ch) * HW]);
      }
    }
  }
}

// Sum the per-thread accumulators ([nt, P, S] doubles) into the output gradients.
template <typename T>
void reduce_accumulators(const RasterArgs& a, const BackwardIO<T>& io, const std::vector<double>& acc, int S,
                         int nt) {
  const int P = a.num_prims, C = a.num_channels;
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

}  // namespace

template <typename T>
void rasterize_backward_cpu(const RasterArgs& a, const BackwardIO<T>& io) {
  const int P = a.num_prims, C = a.num_channels;
  const int S = kGeo + C;
  std::vector<Prim<T>> prims;
  load_prims(a, io.means, io.frames, io.radii, prims);
  const int nt = std::max(1, a.num_threads);
  // Per-thread accumulators (no atomics), in a buffer kept by the calling thread: a fresh one would be
  // new pages from the kernel on every call.
  static thread_local std::vector<double> acc_buffer;
  std::vector<double>& acc = acc_buffer;
  acc.assign(size_t(nt) * P * S, 0.0);
#pragma omp parallel num_threads(nt)
  {
    double* mine = acc.data() + size_t(omp_get_thread_num()) * P * S;
    if (C > 0)
      backward_rows<T, true>(a, io, prims.data(), S, mine);
    else
      backward_rows<T, false>(a, io, prims.data(), S, mine);
  }
  reduce_accumulators(a, io, acc, S, nt);
}

template void rasterize_forward_cpu<float>(const RasterArgs&, const ForwardIO<float>&);
template void rasterize_forward_cpu<double>(const RasterArgs&, const ForwardIO<double>&);
template void rasterize_backward_cpu<float>(const RasterArgs&, const BackwardIO<float>&);
template void rasterize_backward_cpu<double>(const RasterArgs&, const BackwardIO<double>&);

}  // namespace plana3r
