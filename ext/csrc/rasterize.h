// Launcher interface of the rasterizer backends: raw pointers and PODs only (no Torch, no CUDA headers),
// so rasterize_cpu.cpp and rasterize_cuda.cu compile without Torch and ops.cpp without nvcc.
#pragma once

#include <cstddef>
#include <cstdint>

#include "rasterize_math.h"

namespace plana3r {

// All arrays are contiguous.  P primitives, C feature channels, H x W pixels, HW = H * W.  ForwardIO<T> (the
// forward's inputs and output maps) is in rasterize_math.h, where composite() writes through it.
template <typename T>
struct BackwardIO {
  const T* means;
  const T* frames;
  const T* radii;
  const T* features;
  const int32_t* n_contrib;
  const int32_t* contrib;
  const int64_t* prim_id;
  const T* grad_depth;     // [H, W]
  const T* grad_alpha;     // [H, W]
  const T* grad_normal;    // [3, H, W]
  const T* grad_median;    // [H, W]
  const T* grad_features;  // [C, H, W] or nullptr
  T* grad_means;           // [P, 3]   (written, not accumulated)
  T* grad_frames;          // [P, 3, 3]
  T* grad_radii;           // [P, 2]
  T* grad_features_in;     // [P, C] or nullptr
};

template <typename T>
void rasterize_forward_cpu(const RasterArgs& args, const ForwardIO<T>& io);
template <typename T>
void rasterize_backward_cpu(const RasterArgs& args, const BackwardIO<T>& io);

// Device scratch memory comes from the caller (the Torch caching allocator in ops.cpp); blocks stay valid
// until the launcher returns control to the caller and the caller's stream has consumed them.
struct DeviceAllocator {
  void* (*alloc)(void* ctx, size_t bytes);
  void* ctx;
};

template <typename T>
void rasterize_forward_cuda(const RasterArgs& args, const ForwardIO<T>& io, const DeviceAllocator& alloc,
                            void* stream);
template <typename T>
void rasterize_backward_cuda(const RasterArgs& args, const BackwardIO<T>& io, const DeviceAllocator& alloc,
                             void* stream);

}  // namespace plana3r
