// Small pieces of the CUDA host code: error checks and an owning device buffer.
#pragma once
#include <cuda_runtime.h>

#include <stdexcept>
#include <string>
#include <utility>

// kernel<<<grid, block>>>(args) written so that the emulated device (cuda_ext/emu, a g++ build of
// these same files for the tests) can launch it too: SDPRT_LAUNCH(kernel, grid, block)(args)
#if defined(SDPRT_CUDA_EMU)
#define SDPRT_LAUNCH(kernel, grid, block) ::sdprt_emu::launcher(kernel, grid, block)
#else
#define SDPRT_LAUNCH(kernel, grid, block) kernel<<<grid, block>>>
#endif

#if defined(SDPRT_CUDA_EMU)
#include <sdprt/grid.h>

#include <array>

namespace sdprt {
// the device pointers of a GridView, which the emulated device checks at every launch given one
inline std::array<std::pair<std::string, const void*>, 7> emu_pointers(const GridView& g) {
  return {{{"keys", g.keys}, {"start", g.start}, {"count", g.count}, {"tri_index", g.tri_index}, {"tri", g.tri},
           {"tri_object", g.tri_object}, {"dist", g.dist}}};
}
}  // namespace sdprt
#endif

namespace sdprt {

inline void check(cudaError_t e, const char* what) {
  if (e != cudaSuccess) {
    cudaGetLastError();
    throw std::runtime_error(std::string("CUDA error in ") + what + ": " + cudaGetErrorString(e));
  }
}

// cudaMalloc calls made by this thread's DeviceBuffers: what cuda_retrace counts of its own
// (CudaMirrorStats), so that a test can say a step allocates nothing once its buffers are warm.
inline thread_local uint64_t t_device_allocations = 0;

template <class T>
struct DeviceBuffer {
  T* p = nullptr;
  size_t n = 0;    // the elements in use
  size_t cap = 0;  // the elements allocated
  DeviceBuffer() = default;
  explicit DeviceBuffer(size_t count) { alloc(count); }
  void alloc(size_t count) {
    release();
    if (count) {
      check(cudaMalloc(&p, count * sizeof(T)), "cudaMalloc");
      ++t_device_allocations;
    }
    n = cap = count;
  }
  void release() {
    if (p) cudaFree(p);
    p = nullptr;
    n = cap = 0;
  }
  // nothing in use, the allocation kept
  void clear() { n = 0; }
  ~DeviceBuffer() { release(); }
  DeviceBuffer(const DeviceBuffer&) = delete;
  DeviceBuffer& operator=(const DeviceBuffer&) = delete;
  // Into the allocation it has when it fits: a retrace uploads the same small arrays step after
  // step, and a cudaFree waits for the whole device.
  void upload(const T* h, size_t count) {
    if (!p || count > cap) alloc(count);
    else n = count;
    if (count) check(cudaMemcpy(p, h, count * sizeof(T), cudaMemcpyHostToDevice), "upload");
  }
  void swap(DeviceBuffer& o) {
    std::swap(p, o.p);
    std::swap(n, o.n);
    std::swap(cap, o.cap);
  }
};

}  // namespace sdprt
