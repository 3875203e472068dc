// Torch face of the rasterizer: op schemas, input checks, output allocation, and the CPU (and, when built
// with PLANA3R_WITH_CUDA, CUDA) implementations registered through the dispatcher.  Autograd is attached
// in Python (plana3r_ext/ops.py) with torch.library.register_autograd.
#include <ATen/Parallel.h>
#include <torch/library.h>
#include <torch/types.h>

#include <cstdlib>
#include <mutex>
#include <tuple>
#include <vector>

#ifdef PLANA3R_WITH_CUDA
#include <c10/cuda/CUDAStream.h>
#include <c10/cuda/CUDAGuard.h>
#include <c10/cuda/CUDACachingAllocator.h>
#endif

#include "rasterize.h"

namespace plana3r {
namespace {

using Tensor = at::Tensor;
using Fwd = std::tuple<Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor>;
using Bwd = std::tuple<Tensor, Tensor, Tensor, Tensor>;

void check_inputs(const Tensor& means, const Tensor& frames, const Tensor& radii, const Tensor& features,
                  int64_t height, int64_t width) {
  TORCH_CHECK(means.dim() == 2 && means.size(1) == 3, "means must have shape [P, 3], got ", means.sizes());
  const int64_t P = means.size(0);
  TORCH_CHECK(frames.dim() == 3 && frames.size(0) == P && frames.size(1) == 3 && frames.size(2) == 3,
              "frames must have shape [P, 3, 3], got ", frames.sizes());
  TORCH_CHECK(radii.dim() == 2 && radii.size(0) == P && radii.size(1) == 2, "radii must have shape [P, 2], got ",
              radii.sizes());
  TORCH_CHECK(features.dim() == 2 && features.size(0) == P, "features must have shape [P, C], got ",
              features.sizes());
  TORCH_CHECK(means.scalar_type() == at::kFloat || means.scalar_type() == at::kDouble,
              "means must be float32 or float64, got ", means.scalar_type());
  for (const Tensor* t : {&frames, &radii, &features}) {
    TORCH_CHECK(t->scalar_type() == means.scalar_type(), "all inputs must share one dtype");
    TORCH_CHECK(t->device() == means.device(), "all inputs must be on one device");
  }
  for (const Tensor* t : {&means, &frames, &radii, &features})
    TORCH_CHECK(t->is_contiguous(), "inputs must be contiguous");
  TORCH_CHECK(height > 0 && width > 0 && height * width < (int64_t(1) << 31), "bad image size ", height, "x",
              width);
  TORCH_CHECK(P < (int64_t(1) << 31), "too many primitives");
}

RasterArgs make_args(const Tensor& means, const Tensor& features, double fx, double fy, double cx, double cy,
                     int64_t height, int64_t width, double lambda_edge, bool hard) {
  TORCH_CHECK(fx > 0 && fy > 0, "fx and fy must be positive");
  TORCH_CHECK(lambda_edge > 0, "lambda_edge must be positive");
  RasterArgs a;
  a.num_prims = int(means.size(0));
  a.num_channels = int(features.size(1));
  a.height = int(height);
  a.width = int(width);
  a.fx = fx;
  a.fy = fy;
  a.cx = cx;
  a.cy = cy;
  a.lambda_edge = lambda_edge;
  a.hard = hard;
  a.num_threads = at::get_num_threads();
  return a;
}

// Host memory for the CPU op's output maps, recycled: a freed output's block goes back to this cache (the
// most recent kMaxCached bytes are kept) and the next call of the same image size reuses it.  With plain at::empty every call
// got fresh pages from the kernel (glibc hands multi-MB blocks back to the OS when they are freed), and
// the page faults and zeroing cost about as much as a fifth of the whole render at 512 x 384.
class OutputBlocks {
 public:
  static OutputBlocks& get() {
    static OutputBlocks* cache = new OutputBlocks();  // never destroyed: outputs may outlive static destructors
    return *cache;
  }
  void* take(size_t bytes) {
    {
      const std::lock_guard<std::mutex> lock(mu_);
      for (size_t i = 0; i < free_.size(); ++i)
        if (free_[i].first == bytes) {
          void* p = free_[i].second;
          free_.erase(free_.begin() + i);
          cached_ -= bytes;
          return p;
        }
    }
    void* p = std::aligned_alloc(64, (bytes + 63) / 64 * 64);
    TORCH_CHECK(p != nullptr, "out of memory allocating ", bytes, " bytes");
    return p;
  }
  void give(void* p, size_t bytes) {
    std::vector<void*> evicted;  // the oldest blocks beyond the cap (freed outside the lock)
    {
      const std::lock_guard<std::mutex> lock(mu_);
      free_.emplace_back(bytes, p);
      cached_ += bytes;
      size_t drop = 0;
      while (cached_ > kMaxCached && drop < free_.size()) {
        cached_ -= free_[drop].first;
        evicted.push_back(free_[drop].second);
        ++drop;
      }
      free_.erase(free_.begin(), free_.begin() + drop);
    }
    for (void* q : evicted) std::free(q);
  }

 private:
  static constexpr size_t kMaxCached = size_t(64) << 20;
  std::mutex mu_;
  std::vector<std::pair<size_t, void*>> free_;
  size_t cached_ = 0;
};

Tensor output_empty(at::IntArrayRef sizes, const at::TensorOptions& opt) {
  if (!opt.device().is_cpu()) return at::empty(sizes, opt);
  int64_t numel = 1;
  for (const int64_t s : sizes) numel *= s;
  const size_t bytes = size_t(numel) * c10::elementSize(c10::typeMetaToScalarType(opt.dtype()));
  if (bytes == 0) return at::empty(sizes, opt);
  void* p = OutputBlocks::get().take(bytes);
  return at::from_blob(p, sizes, [bytes](void* q) { OutputBlocks::get().give(q, bytes); }, opt);
}

Fwd alloc_forward(const Tensor& means, const RasterArgs& a, bool need_backward) {
  auto opt = means.options();
  const int64_t H = a.height, W = a.width;
  return Fwd{output_empty({H, W}, opt),
             output_empty({H, W}, opt),
             output_empty({3, H, W}, opt),
             output_empty({H, W}, opt),
             output_empty({H, W}, opt.dtype(at::kLong)),
             output_empty({a.num_channels, H, W}, opt),
             // contributor counts and ids, for the backward only: empty for inference-only calls
             output_empty({need_backward ? H : 0, need_backward ? W : 0}, opt.dtype(at::kInt)),
             output_empty({need_backward ? kMaxContributors : 0, H, W}, opt.dtype(at::kInt))};
}

template <typename T>
ForwardIO<T> forward_io(const Tensor& means, const Tensor& frames, const Tensor& radii, const Tensor& features,
                        Fwd& out) {
  ForwardIO<T> io;
  io.means = means.data_ptr<T>();
  io.frames = frames.data_ptr<T>();
  io.radii = radii.data_ptr<T>();
  io.features = features.numel() ? features.data_ptr<T>() : nullptr;
  io.depth = std::get<0>(out).data_ptr<T>();
  io.alpha = std::get<1>(out).data_ptr<T>();
  io.normal = std::get<2>(out).data_ptr<T>();
  io.median = std::get<3>(out).data_ptr<T>();
  io.prim_id = std::get<4>(out).data_ptr<int64_t>();
  io.features_out = std::get<5>(out).numel() ? std::get<5>(out).data_ptr<T>() : nullptr;
  io.n_contrib = std::get<6>(out).numel() ? std::get<6>(out).data_ptr<int32_t>() : nullptr;
  io.contrib = std::get<7>(out).numel() ? std::get<7>(out).data_ptr<int32_t>() : nullptr;
  return io;
}

struct BwdInputs {
  Tensor means, frames, radii, features, n_contrib, contrib, prim_id;
  Tensor g_depth, g_alpha, g_normal, g_median, g_features;
};

void check_backward(const BwdInputs& in, int64_t height, int64_t width) {
  const int64_t H = height, W = width;
  auto same = [&](const Tensor& t, std::vector<int64_t> shape, const char* name) {
    TORCH_CHECK(t.sizes() == at::IntArrayRef(shape), name, " has shape ", t.sizes());
    TORCH_CHECK(t.is_contiguous() && t.device() == in.means.device(), name, " must be contiguous, on device");
  };
  same(in.n_contrib, {H, W}, "n_contrib");
  same(in.contrib, {kMaxContributors, H, W}, "contrib");
  same(in.prim_id, {H, W}, "prim_id");
  same(in.g_depth, {H, W}, "grad_depth");
  same(in.g_alpha, {H, W}, "grad_alpha");
  same(in.g_normal, {3, H, W}, "grad_normal");
  same(in.g_median, {H, W}, "grad_median");
  same(in.g_features, {in.features.size(1), H, W}, "grad_features");
  for (const Tensor* t : {&in.g_depth, &in.g_alpha, &in.g_normal, &in.g_median, &in.g_features})
    TORCH_CHECK(t->scalar_type() == in.means.scalar_type(), "gradients must match the input dtype");
}

template <typename T>
BackwardIO<T> backward_io(const BwdInputs& in, Bwd& out) {
  BackwardIO<T> io;
  io.means = in.means.data_ptr<T>();
  io.frames = in.frames.data_ptr<T>();
  io.radii = in.radii.data_ptr<T>();
  io.features = in.features.numel() ? in.features.data_ptr<T>() : nullptr;
  io.n_contrib = in.n_contrib.data_ptr<int32_t>();
  io.contrib = in.contrib.data_ptr<int32_t>();
  io.prim_id = in.prim_id.data_ptr<int64_t>();
  io.grad_depth = in.g_depth.data_ptr<T>();
  io.grad_alpha = in.g_alpha.data_ptr<T>();
  io.grad_normal = in.g_normal.data_ptr<T>();
  io.grad_median = in.g_median.data_ptr<T>();
  io.grad_features = in.g_features.numel() ? in.g_features.data_ptr<T>() : nullptr;
  io.grad_means = std::get<0>(out).data_ptr<T>();
  io.grad_frames = std::get<1>(out).data_ptr<T>();
  io.grad_radii = std::get<2>(out).data_ptr<T>();
  io.grad_features_in = std::get<3>(out).numel() ? std::get<3>(out).data_ptr<T>() : nullptr;
  return io;
}

Bwd alloc_backward(const BwdInputs& in) {
  return Bwd{at::zeros_like(in.means), at::zeros_like(in.frames), at::zeros_like(in.radii),
             at::zeros_like(in.features)};
}

Fwd rasterize_fwd_cpu(const Tensor& means, const Tensor& frames, const Tensor& radii, const Tensor& features,
                      double fx, double fy, double cx, double cy, int64_t height, int64_t width, double lambda_edge,
                      bool hard, bool need_backward) {
  check_inputs(means, frames, radii, features, height, width);
  TORCH_CHECK(means.device().is_cpu(), "rasterize_fwd (CPU) got a tensor on ", means.device());
  const RasterArgs a = make_args(means, features, fx, fy, cx, cy, height, width, lambda_edge, hard);
  Fwd out = alloc_forward(means, a, need_backward);
  if (means.scalar_type() == at::kFloat)
    rasterize_forward_cpu<float>(a, forward_io<float>(means, frames, radii, features, out));
  else
    rasterize_forward_cpu<double>(a, forward_io<double>(means, frames, radii, features, out));
  return out;
}

Bwd rasterize_bwd_cpu(const Tensor& means, const Tensor& frames, const Tensor& radii, const Tensor& features,
                      double fx, double fy, double cx, double cy, int64_t height, int64_t width, double lambda_edge,
                      bool hard, const Tensor& n_contrib, const Tensor& contrib, const Tensor& prim_id,
                      const Tensor& g_depth, const Tensor& g_alpha, const Tensor& g_normal, const Tensor& g_median,
                      const Tensor& g_features) {
  check_inputs(means, frames, radii, features, height, width);
  BwdInputs in{means, frames, radii, features, n_contrib, contrib, prim_id, g_depth, g_alpha, g_normal, g_median,
               g_features};
  check_backward(in, height, width);
  const RasterArgs a = make_args(means, features, fx, fy, cx, cy, height, width, lambda_edge, hard);
  Bwd out = alloc_backward(in);
  if (means.scalar_type() == at::kFloat)
    rasterize_backward_cpu<float>(a, backward_io<float>(in, out));
  else
    rasterize_backward_cpu<double>(a, backward_io<double>(in, out));
  return out;
}

#ifdef PLANA3R_WITH_CUDA
// Scratch blocks from the caching allocator; freed (returned to the cache) when the op returns, which is
// stream-ordered and therefore safe for kernels already queued on the current stream.
struct ScratchPool {
  std::vector<at::DataPtr> blocks;
  static void* alloc(void* ctx, size_t bytes) {
    auto* self = static_cast<ScratchPool*>(ctx);
    self->blocks.push_back(c10::cuda::CUDACachingAllocator::get()->allocate(bytes));
    return self->blocks.back().get();
  }
};

Fwd rasterize_fwd_cuda(const Tensor& means, const Tensor& frames, const Tensor& radii, const Tensor& features,
                       double fx, double fy, double cx, double cy, int64_t height, int64_t width, double lambda_edge,
                       bool hard, bool need_backward) {
  check_inputs(means, frames, radii, features, height, width);
  TORCH_CHECK(means.is_cuda(), "rasterize_fwd (CUDA) got a tensor on ", means.device());
  const c10::cuda::CUDAGuard guard(means.device());
  const RasterArgs a = make_args(means, features, fx, fy, cx, cy, height, width, lambda_edge, hard);
  Fwd out = alloc_forward(means, a, need_backward);
  ScratchPool pool;
  const DeviceAllocator alloc{&ScratchPool::alloc, &pool};
  void* stream = c10::cuda::getCurrentCUDAStream().stream();
  if (means.scalar_type() == at::kFloat)
    rasterize_forward_cuda<float>(a, forward_io<float>(means, frames, radii, features, out), alloc, stream);
  else
    rasterize_forward_cuda<double>(a, forward_io<double>(means, frames, radii, features, out), alloc, stream);
  return out;
}

Bwd rasterize_bwd_cuda(const Tensor& means, const Tensor& frames, const Tensor& radii, const Tensor& features,
                       double fx, double fy, double cx, double cy, int64_t height, int64_t width, double lambda_edge,
                       bool hard, const Tensor& n_contrib, const Tensor& contrib, const Tensor& prim_id,
                       const Tensor& g_depth, const Tensor& g_alpha, const Tensor& g_normal, const Tensor& g_median,
                       const Tensor& g_features) {
  check_inputs(means, frames, radii, features, height, width);
  BwdInputs in{means, frames, radii, features, n_contrib, contrib, prim_id, g_depth, g_alpha, g_normal, g_median,
               g_features};
  check_backward(in, height, width);
  const c10::cuda::CUDAGuard guard(means.device());
  const RasterArgs a = make_args(means, features, fx, fy, cx, cy, height, width, lambda_edge, hard);
  Bwd out = alloc_backward(in);
  ScratchPool pool;
  const DeviceAllocator alloc{&ScratchPool::alloc, &pool};
  void* stream = c10::cuda::getCurrentCUDAStream().stream();
  if (means.scalar_type() == at::kFloat)
    rasterize_backward_cuda<float>(a, backward_io<float>(in, out), alloc, stream);
  else
    rasterize_backward_cuda<double>(a, backward_io<double>(in, out), alloc, stream);
  return out;
}
#endif

bool built_with_cuda() {
#ifdef PLANA3R_WITH_CUDA
  return true;
#else
  return false;
#endif
}

}  // namespace

TORCH_LIBRARY(plana3r, m) {
  m.def(
      "rasterize_fwd(Tensor means, Tensor frames, Tensor radii, Tensor features, float fx, float fy, float cx, "
      "float cy, int height, int width, float lambda_edge, bool hard, bool need_backward) -> "
      "(Tensor depth, Tensor alpha, Tensor normal, Tensor median, Tensor prim_id, Tensor features_out, "
      "Tensor n_contrib, Tensor contrib)");
  m.def(
      "rasterize_bwd(Tensor means, Tensor frames, Tensor radii, Tensor features, float fx, float fy, float cx, "
      "float cy, int height, int width, float lambda_edge, bool hard, Tensor n_contrib, Tensor contrib, "
      "Tensor prim_id, Tensor grad_depth, Tensor grad_alpha, Tensor grad_normal, Tensor grad_median, "
      "Tensor grad_features) -> (Tensor grad_means, Tensor grad_frames, Tensor grad_radii, Tensor grad_features)");
  m.def("has_cuda() -> bool", &built_with_cuda);
}

TORCH_LIBRARY_IMPL(plana3r, CPU, m) {
  m.impl("rasterize_fwd", &rasterize_fwd_cpu);
  m.impl("rasterize_bwd", &rasterize_bwd_cpu);
}

#ifdef PLANA3R_WITH_CUDA
TORCH_LIBRARY_IMPL(plana3r, CUDA, m) {
  m.impl("rasterize_fwd", &rasterize_fwd_cuda);
  m.impl("rasterize_bwd", &rasterize_bwd_cuda);
}
#endif

}  // namespace plana3r
