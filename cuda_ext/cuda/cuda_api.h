// What the host code may ask of the CUDA backend. trace_cuda.cu implements it when nvcc is
// found; stubs.cpp answers "not compiled" otherwise, so a CPU-only build links.
#pragma once
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "../cpu/trace_cpu.h"  // Receivers, TraceStats, HostGrid

namespace sdprt {

struct CudaInfo {
  bool compiled = false;
  bool available = false;
  bool emulated = false;  // the kernels run on the host (an SDPRT_CUDA_EMU build, for the tests)
  std::string reason;
  std::string device;
};

CudaInfo cuda_info();
// 1 when a kernel on the device found the hit the host finds; throws when no device can run it.
int cuda_selftest();

struct CudaBakeInput {
  const float* vertices = nullptr;  // V x 3 float32 (recentred), the occluders
  int64_t n_vertices = 0;
  const int32_t* faces = nullptr;   // F x 3, validated
  int64_t n_faces = 0;
  const float* pos = nullptr;       // R x 3 receivers
  const double* nrm = nullptr;      // R x 3
  int64_t n_recv = 0;
  const double* dirs = nullptr;     // N x 3
  int n_dirs = 0;
  float tmax = 0;
  float scale = 1;
  float cell_size = 0;              // <= 0: chosen as on the CPU
  int64_t launch_receivers = 0;     // receivers per launch (<= 0: chosen)
  bool near_field = false;          // stage each vertex's near triangles in shared memory
};

struct CudaBakeStats {
  uint64_t rays_traced = 0;
  uint64_t rays_skipped_hemisphere = 0;
  uint64_t occupied_cells = 0;
  uint64_t grid_entries = 0;
  float cell_size = 0;
  double ms_build = 0;   // device time of the grid build (events)
  double ms_trace = 0;   // device time of the trace kernels
  int launches = 0;
  std::string device;
};

// Builds the hash grid on the device and traces every receiver's hemisphere rays; bits R x W.
// progress(done, total) is called between launches.
CudaBakeStats cuda_bake(const CudaBakeInput& in, uint32_t* bits,
                        const std::function<void(int64_t, int64_t)>& progress);

// The incremental trace of a dynamic scene on the device. The hash grid is the host's (built and
// updated in place by HostGrid, the one home of the grid's update); its arrays, the dirty set with
// its distance field included, are mirrored on the device and kept there between calls, and so
// are the receivers' inputs and bits: a call sends only what changed since the one before.
// Receivers flagged in `moved` (all of them when `all_moved`) trace every ray; the others only the
// rays that reach a dirty cell, by the rule of include/sdprt/retrace.h (which retrace_rule_host
// runs on the host, for the tests). The bits are updated in place: only the words that changed come back from the
// device, and their flat indices are appended to `changed` in increasing order. Bits equal
// retrace_host's.
TraceStats cuda_retrace(const HostGrid& grid, const Receivers& in, const uint8_t* moved, bool all_moved,
                        int64_t r0, int64_t r1, uint32_t* bits, std::vector<uint64_t>* changed);

// The device's mirror of a host grid, kept between cuda_retrace calls (HostGrid::device_mirror):
// after an update it copies only what the update changed (HostGrid::last_change), everything
// only after a build, a re-laid table or a missed update.
struct CudaMirrorStats {
  uint64_t generation = 0;     // the host grid's generation it mirrors (0: none yet)
  uint64_t full_copies = 0;    // times the grid's arrays were copied whole
  uint64_t incremental = 0;    // times it was brought up to date from one update's changes
  uint64_t pool_grown = 0;     // times its pool's buffer grew (the old entries moved on the device)
  uint64_t bytes_last = 0;     // bytes of the grid copied to the device by the last retrace
  uint64_t bytes_total = 0;    // (the receivers' inputs and the bits are counted below)
  // The receivers' side, kept between calls per call site (its bits array and shape, the
  // kReceiverSets most recent): what the device holds of each input and of the bits, so that a
  // call sends only the rows and words that differ from it (never the words a retrace wrote).
  uint64_t receiver_sets = 0;       // call sites held now
  uint64_t inputs_bytes_last = 0;   // positions, normals, directions, exclude, mask, order, moved
  uint64_t bits_bytes_last = 0;     // the bits (the words that differ, with their indices)
  uint64_t inputs_bytes_total = 0;
  uint64_t bits_bytes_total = 0;
  // device allocations (cudaMalloc) the last retrace made, and all of them: none, once the
  // buffers a step needs have been made (they are kept and reused, DeviceBuffer::upload)
  uint64_t allocations_last = 0;
  uint64_t allocations_total = 0;
};
constexpr int kReceiverSets = 8;
CudaMirrorStats cuda_mirror_stats(const HostGrid& grid);

}  // namespace sdprt
