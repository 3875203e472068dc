// CUDA backend of the planar splatting renderer.  Torch-free: raw pointers in, scratch memory from the
// caller's allocator (rasterize.h), so this file compiles with plain nvcc (checked for sm_80 and sm_90 in
// tests/render/test_cuda_compile.py).  The per-pixel math is in rasterize_math.h, shared with the CPU loop.
//
// Forward: one thread per primitive computes its footprint and tile count; an inclusive scan gives each
// primitive its slice of (tile << 32 | depth key, primitive) pairs; a radix sort orders them by tile, then
// by the per-tile depth key; one 16x16 block per tile walks its sorted list in shared-memory batches, each
// thread keeping its pixel's sorted contributor list, and composites.  Backward: one thread per pixel over
// its stored contributors, gradients accumulated with atomics.
#include <cuda_runtime.h>

#include <cub/cub.cuh>
#include <stdexcept>
#include <string>

#include "rasterize.h"

namespace plana3r {
namespace {

constexpr int kBlock = kTileSize * kTileSize;

void check(cudaError_t err, const char* what) {
  if (err != cudaSuccess) throw std::runtime_error(std::string("plana3r CUDA ") + what + ": " + cudaGetErrorString(err));
}

template <typename T>
struct PrimArray {
  const Prim<T>* p;
  __device__ const Prim<T>& operator()(int32_t i) const { return p[i]; }
};

template <typename T>
struct CenterArray {
  const T* means;
  __device__ void operator()(int32_t i, T c[3]) const {
    for (int k = 0; k < 3; ++k) c[k] = means[3 * int64_t(i) + k];
  }
};

template <typename T>
struct AtomicAccum {
  T* g_means;
  T* g_frames;
  T* g_radii;
  T* g_feat_in;  // [P, C] or nullptr
  const T* g_feat;  // this pixel's upstream feature gradient (stride HW) or nullptr
  int C;
  int64_t HW;
  bool soft;
  __device__ void operator()(int32_t id, const PrimGrad<T>& g, T w) const {
    for (int k = 0; k < 3; ++k) {
      atomicAdd(g_means + 3 * int64_t(id) + k, g.c[k]);
      atomicAdd(g_frames + 9 * int64_t(id) + k, g.ax[k]);
      atomicAdd(g_frames + 9 * int64_t(id) + 3 + k, g.ay[k]);
      atomicAdd(g_frames + 9 * int64_t(id) + 6 + k, g.n[k]);
    }
    atomicAdd(g_radii + 2 * int64_t(id), g.rx);
    atomicAdd(g_radii + 2 * int64_t(id) + 1, g.ry);
    if (soft && g_feat_in != nullptr)
      for (int ch = 0; ch < C; ++ch) atomicAdd(g_feat_in + int64_t(id) * C + ch, w * g_feat[ch * HW]);
  }
};

template <typename T>
__global__ void preprocess_kernel(RasterArgs a, const T* means, const T* frames, const T* radii, Prim<T>* prims,
                                  int4* rects, double* zmins, uint32_t* counts) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= a.num_prims) return;
  prims[i] = load_prim(means, frames, radii, i);
  Footprint fp;
  double n[3], nc;
  if (!prim_footprint(means, frames, radii, i, a, fp, n, nc)) {
    rects[i] = make_int4(0, -1, 0, -1);
    counts[i] = 0;
    return;
  }
  rects[i] = make_int4(fp.x0, fp.x1, fp.y0, fp.y1);
  zmins[i] = fp.zmin;
  counts[i] = uint32_t((fp.x1 / kTileSize - fp.x0 / kTileSize + 1) * (fp.y1 / kTileSize - fp.y0 / kTileSize + 1));
}

template <typename T>
__global__ void emit_kernel(RasterArgs a, int gx, const T* means, const T* frames, const int4* rects,
                            const double* zmins, const uint32_t* ends, uint64_t* keys, uint32_t* vals) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= a.num_prims) return;
  const int4 r = rects[i];
  if (r.x > r.y) return;
  uint32_t off = i == 0 ? 0 : ends[i - 1];
  double c[3], n[3];
  for (int k = 0; k < 3; ++k) {
    c[k] = double(means[3 * i + k]);
    n[k] = double(frames[9 * i + 6 + k]);
  }
  const double nc = n[0] * c[0] + n[1] * c[1] + n[2] * c[2];
  for (int ty = r.z / kTileSize; ty <= r.w / kTileSize; ++ty)
    for (int tx = r.x / kTileSize; tx <= r.y / kTileSize; ++tx) {
      const int px0 = max(tx * kTileSize, r.x), px1 = min(tx * kTileSize + kTileSize - 1, r.y);
      const int py0 = max(ty * kTileSize, r.z), py1 = min(ty * kTileSize + kTileSize - 1, r.w);
      float key;
      const uint32_t bits = tile_key(n, nc, zmins[i], px0, py0, px1, py1, a, key) ? __float_as_uint(key)
                                                                                     : 0x7f800000u;  // +inf: skip
      keys[off] = (uint64_t(ty * gx + tx) << 32) | bits;
      vals[off] = uint32_t(i);
      ++off;
    }
}

__global__ void ranges_kernel(uint32_t num, const uint64_t* keys, uint2* ranges) {
  const uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= num) return;
  const uint32_t tile = uint32_t(keys[i] >> 32);
  if (i == 0 || uint32_t(keys[i - 1] >> 32) != tile) ranges[tile].x = i;
  if (i == num - 1 || uint32_t(keys[i + 1] >> 32) != tile) ranges[tile].y = i + 1;
}

template <typename T>
__global__ void __launch_bounds__(kBlock)
    render_kernel(RasterArgs a, int gx, const uint2* ranges, const uint64_t* keys, const uint32_t* vals,
                  const Prim<T>* prims, const int4* rects, ForwardIO<T> io) {
  __shared__ Prim<T> s_prim[kBlock];
  __shared__ int4 s_rect[kBlock];
  __shared__ float s_key[kBlock];
  __shared__ int32_t s_id[kBlock];
  const int tile = blockIdx.x;
  const int x = (tile % gx) * kTileSize + int(threadIdx.x) % kTileSize;
  const int y = (tile / gx) * kTileSize + int(threadIdx.x) / kTileSize;
  const bool inside = x < a.width && y < a.height;
  const T dx = (T(x) - T(a.cx)) / T(a.fx), dy = (T(y) - T(a.cy)) / T(a.fy), lam = T(a.lambda_edge);
  PixelList<T> L;
  bool done = !inside;
  const uint2 r = ranges[tile];
  for (uint32_t base = r.x; base < r.y; base += kBlock) {
    if (__syncthreads_count(done) == kBlock) break;
    const uint32_t idx = base + threadIdx.x;
    if (idx < r.y) {
      const int32_t id = int32_t(vals[idx]);
      s_id[threadIdx.x] = id;
      s_key[threadIdx.x] = __uint_as_float(uint32_t(keys[idx] & 0xffffffffu));
      s_prim[threadIdx.x] = prims[id];
      s_rect[threadIdx.x] = rects[id];
    }
    __syncthreads();
    const int count = min(kBlock, int(r.y - base));
    for (int j = 0; j < count && !done; ++j) {
      const float key = s_key[j];
      if (isinf(key) || !L.accepts_from(T(key))) {  // sorted: nothing further can enter this pixel
        done = true;
        break;
      }
      const int4 rc = s_rect[j];
      if (x < rc.x || x > rc.y || y < rc.z || y > rc.w) continue;
      Hit<T> h;
      if (eval_hit(s_prim[j], dx, dy, lam, h)) L.insert(h.z, h.alpha, s_id[j]);
    }
  }
  if (!inside) return;
  composite(L, PrimArray<T>{prims}, a, io, y * a.width + x);
}

template <typename T>
__global__ void backward_kernel(RasterArgs a, const Prim<T>* prims, BackwardIO<T> io) {
  const int64_t HW = int64_t(a.height) * a.width;
  const int64_t pix = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (pix >= HW) return;
  const int n = io.n_contrib[pix];
  if (n == 0) return;
  const int x = int(pix % a.width), y = int(pix / a.width);
  const T dx = (T(x) - T(a.cx)) / T(a.fx), dy = (T(y) - T(a.cy)) / T(a.fy), lam = T(a.lambda_edge);
  const T gN[3] = {io.grad_normal[pix], io.grad_normal[HW + pix], io.grad_normal[2 * HW + pix]};
  const T* gF = io.grad_features ? io.grad_features + pix : nullptr;
  const AtomicAccum<T> acc{io.grad_means, io.grad_frames, io.grad_radii, io.grad_features_in, gF,
                           a.num_channels, HW, !a.hard};
  pixel_backward(int(pix), int(HW), n, io.contrib, dx, dy, lam, PrimArray<T>{prims}, CenterArray<T>{io.means},
                 io.features, a.num_channels, a.hard, io.grad_depth[pix], io.grad_alpha[pix], gN,
                 io.grad_median[pix], gF, acc);
  if (a.hard && gF && io.grad_features_in && io.prim_id[pix] >= 0)
    for (int ch = 0; ch < a.num_channels; ++ch)
      atomicAdd(io.grad_features_in + io.prim_id[pix] * a.num_channels + ch, gF[ch * HW]);
}

template <typename T>
T* scratch(const DeviceAllocator& alloc, size_t count) {
  return static_cast<T*>(alloc.alloc(alloc.ctx, count * sizeof(T) + 16));
}

int blocks_for(int64_t n, int threads) { return int((n + threads - 1) / threads); }

}  // namespace

template <typename T>
void rasterize_forward_cuda(const RasterArgs& a, const ForwardIO<T>& io, const DeviceAllocator& alloc,
                            void* stream_ptr) {
  cudaStream_t stream = static_cast<cudaStream_t>(stream_ptr);
  const int P = a.num_prims;
  const int gx = (a.width + kTileSize - 1) / kTileSize, gy = (a.height + kTileSize - 1) / kTileSize;
  const int tiles = gx * gy;
  Prim<T>* prims = scratch<Prim<T>>(alloc, P);
  int4* rects = scratch<int4>(alloc, P);
  double* zmins = scratch<double>(alloc, P);
  uint32_t* counts = scratch<uint32_t>(alloc, P);
  uint32_t* ends = scratch<uint32_t>(alloc, P);
  uint2* ranges = scratch<uint2>(alloc, tiles);
  check(cudaMemsetAsync(ranges, 0, sizeof(uint2) * tiles, stream), "memset");
  uint32_t total = 0;
  if (P > 0) {
    preprocess_kernel<T><<<blocks_for(P, 256), 256, 0, stream>>>(a, io.means, io.frames, io.radii, prims, rects,
                                                                zmins, counts);
    check(cudaGetLastError(), "preprocess");
    size_t temp_bytes = 0;
    check(cub::DeviceScan::InclusiveSum(nullptr, temp_bytes, counts, ends, P, stream), "scan size");
    void* temp = alloc.alloc(alloc.ctx, temp_bytes + 16);
    check(cub::DeviceScan::InclusiveSum(temp, temp_bytes, counts, ends, P, stream), "scan");
    check(cudaMemcpyAsync(&total, ends + P - 1, sizeof(uint32_t), cudaMemcpyDeviceToHost, stream), "copy");
    check(cudaStreamSynchronize(stream), "sync");
  }
  if (total > 0) {
    uint64_t* keys = scratch<uint64_t>(alloc, total);
    uint64_t* keys_sorted = scratch<uint64_t>(alloc, total);
    uint32_t* vals = scratch<uint32_t>(alloc, total);
    uint32_t* vals_sorted = scratch<uint32_t>(alloc, total);
    emit_kernel<T><<<blocks_for(P, 256), 256, 0, stream>>>(a, gx, io.means, io.frames, rects, zmins, ends, keys,
                                                          vals);
    check(cudaGetLastError(), "emit");
    int bits = 1;
    while ((1 << bits) <= tiles) ++bits;
    size_t temp_bytes = 0;
    check(cub::DeviceRadixSort::SortPairs(nullptr, temp_bytes, keys, keys_sorted, vals, vals_sorted, int(total), 0,
                                          32 + bits, stream),
          "sort size");
    void* temp = alloc.alloc(alloc.ctx, temp_bytes + 16);
    check(cub::DeviceRadixSort::SortPairs(temp, temp_bytes, keys, keys_sorted, vals, vals_sorted, int(total), 0,
                                          32 + bits, stream),
          "sort");
    ranges_kernel<<<blocks_for(total, 256), 256, 0, stream>>>(total, keys_sorted, ranges);
    check(cudaGetLastError(), "ranges");
    render_kernel<T><<<tiles, kBlock, 0, stream>>>(a, gx, ranges, keys_sorted, vals_sorted, prims, rects, io);
  } else {
    render_kernel<T><<<tiles, kBlock, 0, stream>>>(a, gx, ranges, nullptr, nullptr, prims, rects, io);
  }
  check(cudaGetLastError(), "render");
}

template <typename T>
void rasterize_backward_cuda(const RasterArgs& a, const BackwardIO<T>& io, const DeviceAllocator& alloc,
                             void* stream_ptr) {
  cudaStream_t stream = static_cast<cudaStream_t>(stream_ptr);
  const int P = a.num_prims;
  if (P == 0) return;
  Prim<T>* prims = scratch<Prim<T>>(alloc, P);
  int4* rects = scratch<int4>(alloc, P);
  double* zmins = scratch<double>(alloc, P);
  uint32_t* counts = scratch<uint32_t>(alloc, P);
  preprocess_kernel<T><<<blocks_for(P, 256), 256, 0, stream>>>(a, io.means, io.frames, io.radii, prims, rects,
                                                              zmins, counts);
  check(cudaGetLastError(), "preprocess");
  const int64_t HW = int64_t(a.height) * a.width;
  backward_kernel<T><<<blocks_for(HW, 256), 256, 0, stream>>>(a, prims, io);
  check(cudaGetLastError(), "backward");
}

template void rasterize_forward_cuda<float>(const RasterArgs&, const ForwardIO<float>&, const DeviceAllocator&,
                                            void*);
template void rasterize_forward_cuda<double>(const RasterArgs&, const ForwardIO<double>&, const DeviceAllocator&,
                                             void*);
template void rasterize_backward_cuda<float>(const RasterArgs&, const BackwardIO<float>&, const DeviceAllocator&,
                                             void*);
template void rasterize_backward_cuda<double>(const RasterArgs&, const BackwardIO<double>&,
                                              const DeviceAllocator&, void*);

}  // namespace plana3r
