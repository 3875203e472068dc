// Per-primitive and per-pixel math of the planar splatting renderer, shared by the CPU loop
// (rasterize_cpu.cpp) and the CUDA kernels (rasterize_cuda.cu).  No Torch, no CUDA runtime: plain
// inline functions over POD structs, compiled as __host__ __device__ under nvcc.
//
// Conventions (docs/renderer.md): OpenCV camera frame; pixel (x, y) is evaluated at integer (x, y) with
// ray d = ((x - cx)/fx, (y - cy)/fy, 1); a primitive is given in the camera frame by its centre c and the
// rows a_x, a_y, n of its frame; it is hit where n.d < 0 at depth z = (n.c)/(n.d) >= kNearZ, at metric
// offsets u = z (a_x.d) - a_x.c, v = z (a_y.d) - a_y.c; alpha = phi(lambda (r - |offset|)) of the active
// axis.  The same operations in the same order are written in plana3r_ext/reference.py.
#pragma once

#include <cmath>
#include <cstdint>

#if defined(__CUDACC__)
#define PLANA3R_HD __host__ __device__ __forceinline__
#define PLANA3R_HD_FLAT PLANA3R_HD
#else
#define PLANA3R_HD inline
// Inlined into its caller even when large: the CPU loop specialises it (constant C = 0 without features).
#define PLANA3R_HD_FLAT inline __attribute__((always_inline))
#endif

namespace plana3r {

using std::ceil;
using std::exp;
using std::fabs;
using std::floor;
using std::fmax;
using std::fmin;

// Keep in sync with plana3r_ext/common.py (checked by tests/render/test_render_hygiene.py).
constexpr double kNearZ = 0.1;
constexpr double kAlphaMin = 1e-4;
constexpr double kTransmittanceMin = 1e-4;
constexpr int kMaxContributors = 30;
constexpr int kTileSize = 16;
// alpha >= kAlphaMin  <=>  Chebyshev distance outside the rectangle <= kEdgeSupport / lambda.
constexpr double kEdgeSupport = 9.903437551286085;  // log(2 / kAlphaMin - 1)

// Camera and image (host copies; passed by value to kernels).
struct RasterArgs {
  int num_prims = 0;     // P
  int num_channels = 0;  // C (features), 0 = none
  int height = 0, width = 0;
  double fx = 1, fy = 1, cx = 0, cy = 0;
  double lambda_edge = 1500.0;
  bool hard = false;  // features: max-weight pick instead of blend
  int num_threads = 1;  // CPU only
};

// The forward's arrays (all contiguous; P primitives, C feature channels, H x W pixels).
template <typename T>
struct ForwardIO {
  const T* means;     // [P, 3] camera-frame centres
  const T* frames;    // [P, 3, 3] rows a_x, a_y, n (camera frame)
  const T* radii;     // [P, 2]
  const T* features;  // [P, C] or nullptr when C == 0
  T* depth;           // [H, W]
  T* alpha;           // [H, W]
  T* normal;          // [3, H, W]
  T* median;          // [H, W]
  int64_t* prim_id;   // [H, W]
  T* features_out;    // [C, H, W]
  int32_t* n_contrib; // [H, W] number of contributors, or null (inference only: no backward)
  int32_t* contrib;   // [kMaxContributors, H, W] contributor ids, plane-major (first n_contrib used), or null
};

// One primitive in the camera frame, with the dot products the per-pixel math needs.
template <typename T>
struct Prim {
  T n[3], nc;    // normal, n.c
  T ax[3], cax;  // local x axis, a_x.c
  T ay[3], cay;  // local y axis, a_y.c
  T rx, ry;      // half-extents
};

template <typename T>
PLANA3R_HD Prim<T> load_prim(const T* means, const T* frames, const T* radii, int i) {
  // means [P, 3]; frames [P, 3, 3] with rows a_x, a_y, n; radii [P, 2].
  const T* c = means + 3 * i;
  const T* f = frames + 9 * i;
  Prim<T> p;
  for (int k = 0; k < 3; ++k) {
    p.ax[k] = f[k];
    p.ay[k] = f[3 + k];
    p.n[k] = f[6 + k];
  }
  p.nc = p.n[0] * c[0] + p.n[1] * c[1] + p.n[2] * c[2];
  p.cax = p.ax[0] * c[0] + p.ax[1] * c[1] + p.ax[2] * c[2];
  p.cay = p.ay[0] * c[0] + p.ay[1] * c[1] + p.ay[2] * c[2];
  p.rx = radii[2 * i];
  p.ry = radii[2 * i + 1];
  return p;
}

template <typename T>
PLANA3R_HD T phi(T w) {  // 1 inside, 2 sigmoid(w) outside
  return w >= T(0) ? T(1) : T(2) / (T(1) + exp(-w));
}

// The evaluation of one primitive at one pixel ray (dx, dy, 1).
template <typename T>
struct Hit {
  T z, alpha;
  T u, v;      // metric local offsets
  T dax, day;  // a_x.d, a_y.d
  T nd;        // n.d (< 0)
  bool active_x;  // alpha comes from the x edge (phi_x < phi_y strictly), else from y
};

// The branch-free part of a hit (vectorisable over a row of pixels): n.d, the depth of a facing hit (the
// value for a non-facing one is a placeholder), a_x.d, a_y.d, the offsets u, v and w = lambda (r - |offset|).
template <typename T>
PLANA3R_HD void hit_core(const Prim<T>& p, T dx, T dy, T lam, T& nd, T& z, T& dax, T& day, T& u, T& v, T& wx,
                         T& wy) {
  nd = p.n[0] * dx + p.n[1] * dy + p.n[2];
  z = p.nc / (nd < T(0) ? nd : T(-1));
  dax = p.ax[0] * dx + p.ax[1] * dy + p.ax[2];
  day = p.ay[0] * dx + p.ay[1] * dy + p.ay[2];
  u = z * dax - p.cax;
  v = z * day - p.cay;
  wx = lam * (p.rx - fabs(u));
  wy = lam * (p.ry - fabs(v));
}

// Is the hit drawn at all (facing, not nearer than kNearZ)?  alpha_of() then gives its opacity.
template <typename T>
PLANA3R_HD bool hit_facing(T nd, T z) {
  return (nd < T(0)) & (z >= T(kNearZ));  // no short-circuit: keeps vectorised row loops branch-free
}

// alpha of a hit from its two edge terms; active_x: alpha comes from the x edge (phi_x < phi_y strictly).
template <typename T>
PLANA3R_HD T alpha_of(T wx, T wy, bool& active_x) {
  if (wx >= T(0) && wy >= T(0)) {  // inside on both axes (most hits): phi_x = phi_y = 1, no exp()
    active_x = false;
    return T(1);
  }
  const T phx = phi(wx), phy = phi(wy);
  active_x = phx < phy;
  return active_x ? phx : phy;
}

template <typename T>
PLANA3R_HD bool eval_hit(const Prim<T>& p, T dx, T dy, T lam, Hit<T>& h) {
  T wx, wy;
  hit_core(p, dx, dy, lam, h.nd, h.z, h.dax, h.day, h.u, h.v, wx, wy);
  if (!hit_facing(h.nd, h.z)) return false;  // back-facing or edge-on (one-sided primitives), or too near
  h.alpha = alpha_of(wx, wy, h.active_x);
  return h.alpha >= T(kAlphaMin);
}

// Gradients of one primitive, accumulated over its pixels.
template <typename T>
struct PrimGrad {
  T c[3], ax[3], ay[3], n[3], rx, ry;
};

template <typename T>
PLANA3R_HD void zero_grad(PrimGrad<T>& g) {
  for (int k = 0; k < 3; ++k) g.c[k] = g.ax[k] = g.ay[k] = g.n[k] = T(0);
  g.rx = g.ry = T(0);
}

// Chain rule of one hit: upstream d alpha, d z (depth + median) and d n (normal output, direct).
// c is the primitive's camera-frame centre.
template <typename T>
PLANA3R_HD void hit_backward(const Prim<T>& p, const T c[3], const Hit<T>& h, T dx, T dy, T lam, T g_alpha,
                             T g_z, const T g_n[3], PrimGrad<T>& g) {
  T du = T(0), dv = T(0);
  // d alpha / d w = phi (1 - phi / 2) outside the edge (w < 0); zero inside (phi == 1 exactly).
  if (h.alpha < T(1)) {
    const T gw = g_alpha * h.alpha * (T(1) - T(0.5) * h.alpha) * lam;
    if (h.active_x) {
      du = h.u > T(0) ? -gw : (h.u < T(0) ? gw : T(0));
      g.rx += gw;
    } else {
      dv = h.v > T(0) ? -gw : (h.v < T(0) ? gw : T(0));
      g.ry += gw;
    }
  }
  const T d[3] = {dx, dy, T(1)};
  // u = z (a_x.d) - a_x.c,  v = z (a_y.d) - a_y.c
  const T gz = g_z + du * h.dax + dv * h.day;
  for (int k = 0; k < 3; ++k) {
    const T xk = h.z * d[k] - c[k];  // X - c
    g.ax[k] += du * xk;
    g.ay[k] += dv * xk;
    g.c[k] -= du * p.ax[k] + dv * p.ay[k];
  }
  // z = (n.c) / (n.d)
  const T gnc = gz / h.nd;
  const T gnd = -gz * h.z / h.nd;
  for (int k = 0; k < 3; ++k) {
    g.c[k] += gnc * p.n[k];
    g.n[k] += gnc * c[k] + gnd * d[k] + g_n[k];
  }
}

// A pixel's contributors, kept sorted by (z, primitive index), truncated where compositing would stop:
// after the entry that takes the transmittance below kTransmittanceMin, or after kMaxContributors.
// Entry k of a list lives at z[k * s], a[k * s], id[k * s] (s = 1 for one pixel's own arrays; the CPU keeps
// a tile's lists interleaved, s = pixels per tile).  closed: the last entry is where compositing stops, so
// later (deeper) hits cannot enter.
template <typename T>
PLANA3R_HD bool list_before(T z0, int32_t i0, T z1, int32_t i1) {
  return z0 < z1 || (z0 == z1 && i0 < i1);
}

// Does the first entry of a list, of opacity aa, close it?  (tr = 1 * (1 - aa) in list_insert.)
template <typename T>
PLANA3R_HD bool first_closes(T aa) {
  return (T(1) - aa < T(kTransmittanceMin)) | (kMaxContributors == 1);
}

template <typename T>
PLANA3R_HD void list_insert(T* z, T* a, int32_t* id, int s, int& n, bool& closed, T zz, T aa, int32_t ii) {
  if (n == 0) {  // the common case, the same arithmetic as below
    z[0] = zz;
    a[0] = aa;
    id[0] = ii;
    n = 1;
    closed = first_closes(aa);
    return;
  }
  if (closed && !list_before(zz, ii, z[(n - 1) * s], id[(n - 1) * s])) return;
  int j = n;
  while (j > 0 && list_before(zz, ii, z[(j - 1) * s], id[(j - 1) * s])) {
    z[j * s] = z[(j - 1) * s];
    a[j * s] = a[(j - 1) * s];
    id[j * s] = id[(j - 1) * s];
    --j;
  }
  z[j * s] = zz;
  a[j * s] = aa;
  id[j * s] = ii;
  ++n;
  T tr = T(1);
  closed = false;
  for (int k = 0; k < n; ++k) {
    tr = tr * (T(1) - a[k * s]);
    if (tr < T(kTransmittanceMin) || k + 1 == kMaxContributors) {  // compositing stops after entry k
      n = k + 1;
      closed = true;
      return;
    }
  }
}

template <typename T>
struct PixelList {
  int n = 0;
  bool closed = false;
  T z[kMaxContributors + 1];
  T a[kMaxContributors + 1];
  int32_t id[kMaxContributors + 1];

  PLANA3R_HD void insert(T zz, T aa, int32_t ii) { list_insert(z, a, id, 1, n, closed, zz, aa, ii); }
  // Can a hit whose depth is at least `zmin` still enter the list?
  PLANA3R_HD bool accepts_from(T zmin) const { return !closed || !(zmin > z[n - 1]); }
};

// ---------------------------------------------------------------------------------------------- binning
// Screen footprint of a primitive's support (the rectangle grown by kEdgeSupport / lambda), clipped to
// z >= kNearZ: an inclusive pixel box and the least camera depth of the support.  Computed in double.
struct Footprint {
  int x0, x1, y0, y1;  // inclusive pixel range (empty if x0 > x1 or y0 > y1)
  double zmin;
};

PLANA3R_HD bool footprint(const double c[3], const double ax[3], const double ay[3], const double n[3], double rx,
                          double ry, const RasterArgs& a, Footprint& fp) {
  const double nc = n[0] * c[0] + n[1] * c[1] + n[2] * c[2];
  if (!(nc < 0.0)) return false;  // z = nc / nd with nd < 0 is never positive: never drawn
  const double grow = kEdgeSupport / a.lambda_edge * 1.001 + 1e-6;
  const double ex = rx + grow, ey = ry + grow;
  const double sx[4] = {1, 1, -1, -1}, sy[4] = {1, -1, -1, 1};  // corners in polygon order
  double P[4][3];
  for (int i = 0; i < 4; ++i)
    for (int k = 0; k < 3; ++k) P[i][k] = c[k] + sx[i] * ex * ax[k] + sy[i] * ey * ay[k];
  // Clip the quad against z >= kNearZ (Sutherland-Hodgman, one plane): at most 5 vertices.
  double Q[5][3];
  int m = 0;
  for (int i = 0; i < 4; ++i) {
    const double* A = P[i];
    const double* B = P[(i + 1) % 4];
    const bool ina = A[2] >= kNearZ, inb = B[2] >= kNearZ;
    if (ina) {
      for (int k = 0; k < 3; ++k) Q[m][k] = A[k];
      ++m;
    }
    if (ina != inb) {
      const double t = (kNearZ - A[2]) / (B[2] - A[2]);
      for (int k = 0; k < 3; ++k) Q[m][k] = A[k] + t * (B[k] - A[k]);
      Q[m][2] = kNearZ;
      ++m;
    }
  }
  if (m == 0) return false;
  double xmin = 1e300, xmax = -1e300, ymin = 1e300, ymax = -1e300, zmin = 1e300;
  for (int i = 0; i < m; ++i) {
    const double X = a.fx * Q[i][0] / Q[i][2] + a.cx;
    const double Y = a.fy * Q[i][1] / Q[i][2] + a.cy;
    xmin = fmin(xmin, X);
    xmax = fmax(xmax, X);
    ymin = fmin(ymin, Y);
    ymax = fmax(ymax, Y);
    zmin = fmin(zmin, Q[i][2]);
  }
  // Clamp in floating point before converting (huge boxes near the camera plane).
  xmin = fmax(xmin, -1.0);
  ymin = fmax(ymin, -1.0);
  xmax = fmin(xmax, double(a.width));
  ymax = fmin(ymax, double(a.height));
  fp.x0 = int(fmax(0.0, floor(xmin)));
  fp.y0 = int(fmax(0.0, floor(ymin)));
  fp.x1 = int(fmin(double(a.width - 1), ceil(xmax)));
  fp.y1 = int(fmin(double(a.height - 1), ceil(ymax)));
  fp.zmin = fmax(zmin, kNearZ);
  return fp.x0 <= fp.x1 && fp.y0 <= fp.y1;
}

// footprint() of primitive i, read from the op's buffers (means [P,3], frames [P,3,3] rows a_x, a_y, n,
// radii [P,2]); the geometry is evaluated in double whatever T is.  Also gives the caller n and nc = n.c.
template <typename T>
PLANA3R_HD bool prim_footprint(const T* means, const T* frames, const T* radii, int i, const RasterArgs& a,
                               Footprint& fp, double n[3], double& nc) {
  double c[3], ax[3], ay[3];
  for (int k = 0; k < 3; ++k) {
    c[k] = double(means[3 * i + k]);
    ax[k] = double(frames[9 * i + k]);
    ay[k] = double(frames[9 * i + 3 + k]);
    n[k] = double(frames[9 * i + 6 + k]);
  }
  nc = n[0] * c[0] + n[1] * c[1] + n[2] * c[2];
  return footprint(c, ax, ay, n, double(radii[2 * i]), double(radii[2 * i + 1]), a, fp);
}

// Sort key of a primitive in one tile: a lower bound of its hit depth over the tile's pixels (1/z is
// linear in the pixel coordinates on a plane, so its maximum is at a corner).  Returns false when the
// primitive faces away from the whole tile or is nearer than kNearZ over all of it.
PLANA3R_HD bool tile_key(const double n[3], double nc, double zmin, int px0, int py0, int px1, int py1,
                         const RasterArgs& a, float& key) {
  double inv_max = -1e300, inv_min = 1e300;
  const int xs[2] = {px0, px1}, ys[2] = {py0, py1};
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 2; ++j) {
      const double dx = (xs[i] - a.cx) / a.fx, dy = (ys[j] - a.cy) / a.fy;
      const double inv = (n[0] * dx + n[1] * dy + n[2]) / nc;  // 1/z where facing (> 0)
      inv_max = fmax(inv_max, inv);
      inv_min = fmin(inv_min, inv);
    }
  if (!(inv_max > 0.0)) return false;
  if (inv_min > 1.0 / kNearZ) return false;
  const double zt = fmax(zmin, 1.0 / inv_max);
  key = float(zt * (1.0 - 1e-6));  // round down: a key never exceeds a true hit depth
  return true;
}

// ------------------------------------------------------------------------------------ pixel compositing
// Composite a pixel's list; writes the per-pixel outputs.  normals: the prims' n (via load_prim).
// composite() of a list of at most two entries (entry k: alpha a_k, depth z_k, normal (nx_k, ny_k, nz_k),
// id_k): the loop's arithmetic, written without branches so that the CPU can run it over a row of pixels.
// A missing entry is given as a = z = 0, normal 0, id -1 (entry 0 of an empty list, entry 1 of a one-entry
// list): it then adds exactly nothing (w = 0; the sums are never -0, so + 0 is exact; tr * (1 - 0) = tr).
template <typename T>
PLANA3R_HD void composite_upto2(T a0, T z0, int32_t id0, T nx0, T ny0, T nz0, T a1, T z1, int32_t id1, T nx1,
                                T ny1, T nz1, T& depth, T& alpha, T& N0, T& N1, T& N2, T& median,
                                int32_t& prim_id) {
  // k = 0: tr = 1, w = a0 * 1; the median takes z0 (tr > 0.5); w > best_w = -1 always.
  const T w0 = a0;
  const T tr1 = T(1) - a0;  // 1 * (1 - a0)
  // k = 1
  const T w1 = a1 * tr1;
  depth = (T(0) + w0 * z0) + w1 * z1;
  N0 = (T(0) + w0 * nx0) + w1 * nx1;
  N1 = (T(0) + w0 * ny0) + w1 * ny1;
  N2 = (T(0) + w0 * nz0) + w1 * nz1;
  median = (a1 > T(0)) & (tr1 > T(0.5)) ? z1 : z0;  // a real entry has a >= kAlphaMin > 0
  prim_id = w1 > w0 ? id1 : id0;
  alpha = T(1) - tr1 * (T(1) - a1);
}

// A pixel's contributor list as list_insert keeps it: n entries, entry k at z[k * s], a[k * s], id[k * s].
template <typename T>
struct ListView {
  int n;
  const T* z;
  const T* a;
  const int32_t* id;
  int s;
};

// The per-pixel outputs of composite(): the maps of pixel `pix` (of HW), and the contributor ids and count
// when io.n_contrib / io.contrib are given (training calls).
template <typename T>
PLANA3R_HD void store_contributors(const ListView<T>& L, const ForwardIO<T>& io, int pix, int HW) {
  if (io.n_contrib != nullptr) io.n_contrib[pix] = L.n;
  if (io.contrib != nullptr)
    for (int k = 0; k < L.n; ++k) io.contrib[int64_t(k) * HW + pix] = L.id[k * L.s];
}

// composite() without features for a list of at most two entries: composite_upto2 on the list's entries.
template <typename T, typename PrimAt>
PLANA3R_HD void composite_short(const ListView<T>& L, PrimAt prim_at, const ForwardIO<T>& io, int pix, int HW) {
  const int n = L.n, s = L.s;
  const Prim<T>* p0 = n >= 1 ? &prim_at(L.id[0]) : nullptr;
  const Prim<T>* p1 = n >= 2 ? &prim_at(L.id[s]) : nullptr;
  int32_t best;
  composite_upto2(n >= 1 ? L.a[0] : T(0), n >= 1 ? L.z[0] : T(0), n >= 1 ? L.id[0] : -1, p0 ? p0->n[0] : T(0),
                  p0 ? p0->n[1] : T(0), p0 ? p0->n[2] : T(0), n >= 2 ? L.a[s] : T(0), n >= 2 ? L.z[s] : T(0),
                  n >= 2 ? L.id[s] : -1, p1 ? p1->n[0] : T(0), p1 ? p1->n[1] : T(0), p1 ? p1->n[2] : T(0),
                  io.depth[pix], io.alpha[pix], io.normal[pix], io.normal[HW + pix], io.normal[2 * HW + pix],
                  io.median[pix], best);
  io.prim_id[pix] = best;
}

// The compositing loop: front to back, w_k = a_k T_k; the median takes z_k while T_k > 0.5; prim_id is the
// first entry of the largest w; features blended (soft) or picked from prim_id (hard).
template <typename T, typename PrimAt>
PLANA3R_HD void composite_loop(const ListView<T>& L, PrimAt prim_at, const RasterArgs& a, const ForwardIO<T>& io,
                               int pix, int HW) {
  const int C = a.num_channels, s = L.s;
  T tr = T(1), D = T(0), N0 = T(0), N1 = T(0), N2 = T(0), med = T(0), best_w = T(-1);
  int32_t best = -1;
  for (int ch = 0; ch < C; ++ch) io.features_out[ch * HW + pix] = T(0);
  for (int k = 0; k < L.n; ++k) {
    const int32_t id = L.id[k * s];
    const Prim<T>& p = prim_at(id);
    const T ak = L.a[k * s], zk = L.z[k * s];
    const T w = ak * tr;
    D += w * zk;
    N0 += w * p.n[0];
    N1 += w * p.n[1];
    N2 += w * p.n[2];
    if (tr > T(0.5)) med = zk;
    if (w > best_w) {
      best_w = w;
      best = id;
    }
    if (!a.hard)
      for (int ch = 0; ch < C; ++ch) io.features_out[ch * HW + pix] += w * io.features[int64_t(id) * C + ch];
    tr = tr * (T(1) - ak);
  }
  if (a.hard && best >= 0)
    for (int ch = 0; ch < C; ++ch) io.features_out[ch * HW + pix] = io.features[int64_t(best) * C + ch];
  io.depth[pix] = D;
  io.alpha[pix] = T(1) - tr;
  io.normal[pix] = N0;
  io.normal[HW + pix] = N1;
  io.normal[2 * HW + pix] = N2;
  io.median[pix] = med;
  io.prim_id[pix] = best;
}

// Composite pixel `pix`'s list into the output maps (and record its contributors for the backward).
template <typename T, typename PrimAt>
PLANA3R_HD void composite(const ListView<T>& L, PrimAt prim_at, const RasterArgs& a, const ForwardIO<T>& io,
                          int pix) {
  const int HW = a.height * a.width;
  store_contributors(L, io, pix, HW);
  if (L.n <= 2 && a.num_channels == 0)  // the common cases without features: the loop, unrolled
    composite_short(L, prim_at, io, pix, HW);
  else
    composite_loop(L, prim_at, a, io, pix, HW);
}

template <typename T, typename PrimAt>
PLANA3R_HD void composite(const PixelList<T>& L, PrimAt prim_at, const RasterArgs& a, const ForwardIO<T>& io,
                          int pix) {
  composite(ListView<T>{L.n, L.z, L.a, L.id, 1}, prim_at, a, io, pix);
}

// Reverse pass of one pixel over its stored contributors (ids in `contrib`, plane-major).  Calls
// accum(id, PrimGrad, w) once per contributor; w is its compositing weight (for soft feature gradients).
// g_feat: the upstream feature gradient at this pixel (C values, stride HW), used when soft.
template <typename T, typename PrimAt, typename CenterAt, typename Accum>
PLANA3R_HD_FLAT void pixel_backward(int pix, int HW, int n, const int32_t* contrib, T dx, T dy, T lam, PrimAt prim_at,
                               CenterAt center_at, const T* features, int C, bool hard, T g_depth, T g_alpha,
                               const T g_normal[3], T g_median, const T* g_feat, Accum accum) {
  Hit<T> hits[kMaxContributors];
  T tr[kMaxContributors];
  T t = T(1);
  int med = -1;
  for (int k = 0; k < n; ++k) {
    eval_hit(prim_at(contrib[int64_t(k) * HW + pix]), dx, dy, lam, hits[k]);
    tr[k] = t;
    if (t > T(0.5)) med = k;
    t = t * (T(1) - hits[k].alpha);
  }
  T S = T(0);  // what the contributors behind k composite to, in the scalar "upstream . value" space
  for (int k = n - 1; k >= 0; --k) {
    const int32_t id = contrib[int64_t(k) * HW + pix];
    const Prim<T>& p = prim_at(id);
    const Hit<T>& h = hits[k];
    T ck = g_depth * h.z + g_alpha + g_normal[0] * p.n[0] + g_normal[1] * p.n[1] + g_normal[2] * p.n[2];
    if (!hard)
      for (int ch = 0; ch < C; ++ch) ck += g_feat[int64_t(ch) * HW] * features[int64_t(id) * C + ch];
    const T w = h.alpha * tr[k];
    const T ga = tr[k] * (ck - S);
    S = h.alpha * ck + (T(1) - h.alpha) * S;
    const T gz = w * g_depth + (k == med ? g_median : T(0));
    const T gn[3] = {w * g_normal[0], w * g_normal[1], w * g_normal[2]};
    PrimGrad<T> g;
    zero_grad(g);
    T c[3];
    center_at(id, c);
    hit_backward(p, c, h, dx, dy, lam, ga, gz, gn, g);
    accum(id, g, w);
  }
}

}  // namespace plana3r
