// The emulated device: what cuda_runtime.h and cub/cub.cuh of this folder are built on.
//
// Why: no session of this project has had a GPU for long, and the CUDA backend's host code and
// kernels (cuda_ext/cuda) are compiled by nvcc here but never run. A build with SDPRT_CUDA_EMU=ON
// compiles those same files with g++ against this folder's headers, so that the tests of the cuda
// backend (tests/test_cuda.py) run them on the host: every kernel, every launch, copy, scan, sort
// and run-length encoding of cuda_bake and cuda_retrace, with the device's rules checked where a
// slip would be silent on the host. It cannot say what a GPU's floats or timing do; it is a
// test build, never a backend (sdprt reports the device as emulated and never picks it itself).
//
// What it checks:
// - each lane of a block is a fiber of its own (ucontext), run one block at a time; a warp's lanes
//   meet at __syncwarp and __ballot_sync (full masks only, as this project uses), a block's at
//   __syncthreads; a lane that leaves while the rest of its warp waits at a full-mask sync, or a
//   sync no lane can reach, is a launch failure (undefined or a hang on a GPU);
// - device memory lives in mappings of its own, each ending at a guard page (a read or write past
//   the end faults at once), and is inaccessible to the host outside the emulated device's work
//   (launches, copies, memsets, the library calls): a host dereference of a device pointer faults,
//   and the fault handler names the allocation before the process dies;
// - copies check that their pointers lie where their kind says (cudaMemcpyHostToDevice: the
//   destination inside one device allocation, the source outside any), with the byte count inside
//   the allocation; the library calls check their device ranges the same way;
// - the order of blocks and of a block's lanes between syncs, which a GPU does not promise, is set
//   by SDPRT_EMU_SCHEDULE (forward, reverse, shuffle:SEED), so that the tests can check that no
//   result depends on it (a missing sync between warps, a read of shared memory another block left,
//   an atomic counter's order read as if sorted). It cannot show a lost update between a read and
//   a write of one lane: lanes switch only at syncs;
// - shared memory holds garbage (0xA5 bytes) when a block starts, as device memory does when it is
//   allocated: a block that reads what it did not write gets garbage, not the last block's values;
// - a failed launch or call leaves a sticky error that every later call returns, as a device
//   context does after a fault (the host code's check() then throws with its message);
// - launch shapes: no empty grid, at most 1024 threads a block;
// - a kernel's pointer parameters: each null or inside a live device allocation (a host pointer
//   passed to a kernel faults on a GPU, and reads the host's memory here); and so the pointers of
//   a struct parameter whose type lists them, by a function emu_pointers(const T&) found beside it
//   (GridView: cuda/device.cuh; RetraceArgs: cuda/retrace_cuda.cu) returning (name, pointer) pairs.
#pragma once
#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <tuple>
#include <type_traits>
#include <utility>

struct uint3 {
  unsigned x, y, z;
};
struct dim3 {
  unsigned x, y, z;
  dim3(unsigned a = 1, unsigned b = 1, unsigned c = 1) : x(a), y(b), z(c) {}
};

namespace sdprt_emu {

struct LaneIndex {
  uint3 thread, block;
  dim3 block_dim, grid_dim;
};
// the index of the lane that runs now (set by the scheduler before it resumes a lane)
const LaneIndex& current();

// 0 or the sticky error's code (a cudaError_t), and its message
int sticky_error();
const char* error_message();
// records a failure of the emulated device (the first one sticks)
void fail(int code, const std::string& what);

// runs body on every lane of every block of the grid
void run_grid(dim3 grid, dim3 block, const std::function<void()>& body);

unsigned ballot(unsigned mask, bool pred);
void syncwarp(unsigned mask);
void syncthreads();

// device memory
void* device_alloc(size_t bytes);
void device_free(void* p);
// bytes [p, p + n) inside one live device allocation
bool in_device(const void* p, size_t n);
// anywhere inside a live device allocation
bool touches_device(const void* p);
// while alive, device memory is readable and writable (the emulated device at work)
struct DeviceOpen {
  DeviceOpen();
  ~DeviceOpen();
  DeviceOpen(const DeviceOpen&) = delete;
  DeviceOpen& operator=(const DeviceOpen&) = delete;
};
// 0 when [p, p + n) is device memory, else records and returns an illegal-address error
int require_device(const void* p, size_t n, const char* what);
// a launch's parameter `index` (or its field `field`), a pointer: null or device memory, else an
// illegal-address error
void require_kernel_pointer(const void* p, int index, const std::string& field = "");

// does T list its device pointers (emu_pointers, found by argument-dependent lookup)?
template <class T, class = void>
struct has_emu_pointers : std::false_type {};
template <class T>
struct has_emu_pointers<T, std::void_t<decltype(emu_pointers(std::declval<const T&>()))>> : std::true_type {};

// kernel<<<grid, block>>>(args...) as SDPRT_LAUNCH(kernel, grid, block)(args...): the arguments
// converted to the kernel's parameters and copied, as a launch does
template <class... P>
struct Launch {
  void (*kernel)(P...);
  dim3 grid, block;
  template <class... A>
  void operator()(A&&... a) const {
    const std::tuple<P...> args(std::forward<A>(a)...);
    check_pointers(args, std::index_sequence_for<P...>{});
    run_grid(grid, block, [&] { std::apply(kernel, args); });
  }
  template <size_t... I>
  static void check_pointers(const std::tuple<P...>& args, std::index_sequence<I...>) {
    (check_one(std::get<I>(args), (int)I), ...);
  }
  template <class T>
  static void check_one(const T& v, int index) {
    if constexpr (std::is_pointer_v<T>) {
      require_kernel_pointer((const void*)v, index);
    } else if constexpr (has_emu_pointers<T>::value) {
      for (const auto& f : emu_pointers(v)) require_kernel_pointer(f.second, index, f.first);
    }
  }
};
template <class... P>
Launch<P...> launcher(void (*kernel)(P...), dim3 grid, dim3 block) {
  return Launch<P...>{kernel, grid, block};
}

}  // namespace sdprt_emu
