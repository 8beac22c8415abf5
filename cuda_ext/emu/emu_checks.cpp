// The emulated device's own checks (emu_checks.h).
#include "emu_checks.h"

#include <cub/cub.cuh>
#include <cuda_runtime.h>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "../cuda/device.cuh"

namespace sdprt_emu {
void reset_for_checks();
}

namespace sdprt {

namespace {

__global__ void leave_before_ballot(unsigned* out) {
  if (threadIdx.x == 5) return;
  out[threadIdx.x] = __ballot_sync(0xffffffffu, 1);
}

__global__ void votes_and_shared(unsigned* out) {
  __shared__ int s[64];
  const int i = threadIdx.x;
  s[i] = i * i;
  __syncwarp();
  const unsigned b = __ballot_sync(0xffffffffu, i % 32 % 3 == 0);
  __syncthreads();
  // a lane reads what another warp's lane wrote before the block's sync
  out[i] = b ^ (unsigned)s[(i + 32) % 64];
}

// a block that reads its shared memory before writing it: on a GPU, whatever was there
__global__ void read_shared_first(unsigned* out) {
  __shared__ unsigned s[1];
  out[blockIdx.x] = s[0];
  __syncthreads();
  s[0] = blockIdx.x + 1;
}

__global__ void split_syncs(int* out) {
  if (threadIdx.x < 16) __syncthreads();
  else __syncwarp();
  out[threadIdx.x] = 1;
}

__global__ void read_past_end(const float* p, int n, float* out) { out[0] = p[n]; }

__global__ void read_view(GridView g, float* out) { out[0] = g.tri ? g.tri[0] : 0.f; }

// each lane writes its global index where an atomic counter says: the order in which they ran
__global__ void arrival(unsigned* counter, unsigned* out) {
  const unsigned slot = atomicAdd(counter, 1u);
  out[slot] = blockIdx.x * blockDim.x + threadIdx.x;
}

std::string last() {
  const cudaError_t e = cudaGetLastError();
  std::string s = e == cudaSuccess ? "no error" : cudaGetErrorString(e);
  sdprt_emu::reset_for_checks();
  return s;
}

}  // namespace

std::vector<std::pair<std::string, std::string>> cuda_emu_checks() {
  std::vector<std::pair<std::string, std::string>> r;
  DeviceBuffer<unsigned> d(64);
  DeviceBuffer<int> di(64);
  std::vector<unsigned> host(64, 0);

  SDPRT_LAUNCH(leave_before_ballot, 1, 32)(d.p);
  r.emplace_back("lane leaves before a full-mask ballot", last());

  SDPRT_LAUNCH(split_syncs, 1, 32)(di.p);
  r.emplace_back("lanes of a warp at different kinds of sync", last());

  SDPRT_LAUNCH(votes_and_shared, 0, 64)(d.p);
  r.emplace_back("launch of no blocks", last());

  SDPRT_LAUNCH(votes_and_shared, 1, 2048)(d.p);
  r.emplace_back("block of 2048 threads", last());

  SDPRT_LAUNCH(votes_and_shared, 1, 64)(host.data());
  r.emplace_back("kernel given a host pointer", last());
  {
    GridView g{};
    std::vector<float> tri(9, 0.f);
    g.tri = tri.data();
    DeviceBuffer<float> o(1);
    SDPRT_LAUNCH(read_view, 1, 1)(g, o.p);
    r.emplace_back("kernel given a view of host memory", last());
  }

  cudaMemcpy(host.data(), host.data() + 1, 4, cudaMemcpyHostToDevice);
  r.emplace_back("host-to-device copy into host memory", last());

  cudaMemcpy(d.p, host.data(), 65 * sizeof(unsigned), cudaMemcpyHostToDevice);
  r.emplace_back("copy past the end of an allocation", last());

  cudaMemcpy(d.p, d.p + 1, 4, cudaMemcpyHostToDevice);
  r.emplace_back("host-to-device copy from device memory", last());

  {
    size_t bytes = 0;
    cub::DeviceScan::ExclusiveSum(nullptr, bytes, host.data(), d.p, 64);
    DeviceBuffer<unsigned char> tmp(bytes);
    cub::DeviceScan::ExclusiveSum(tmp.p, bytes, host.data(), d.p, 64);
    r.emplace_back("scan of host memory", last());
    cub::DeviceScan::ExclusiveSum(nullptr, bytes, d.p, d.p, 65);
    tmp.alloc(bytes);
    cub::DeviceScan::ExclusiveSum(tmp.p, bytes, d.p, d.p, 65);
    r.emplace_back("scan past the end of an allocation", last());
  }

  {
    SDPRT_LAUNCH(votes_and_shared, 1, 64)(d.p);
    const cudaError_t e = cudaGetLastError();
    std::string ok = e == cudaSuccess ? "ok" : cudaGetErrorString(e);
    if (e == cudaSuccess) {
      cudaMemcpy(host.data(), d.p, 64 * sizeof(unsigned), cudaMemcpyDeviceToHost);
      unsigned b = 0;
      for (int j = 0; j < 32; ++j) b |= (j % 3 == 0 ? 1u : 0u) << j;
      for (int i = 0; i < 64; ++i) {
        const int o = (i + 32) % 64;
        if (host[i] != (b ^ (unsigned)(o * o))) ok = "lane " + std::to_string(i) + " read the wrong ballot or shared value";
      }
    }
    sdprt_emu::reset_for_checks();
    r.emplace_back("well-formed ballot, __syncwarp, __syncthreads and shared memory", ok);
  }
  {
    // no block reads what the block before it left in shared memory: every one reads garbage
    SDPRT_LAUNCH(read_shared_first, 3, 1)(d.p);
    std::string ok = last();
    if (ok == "no error") {
      cudaMemcpy(host.data(), d.p, 3 * sizeof(unsigned), cudaMemcpyDeviceToHost);
      ok = "ok";
      for (int b = 0; b < 3; ++b)
        if (host[b] != 0xA5A5A5A5u) ok = "block " + std::to_string(b) + " read " + std::to_string(host[b]);
    }
    sdprt_emu::reset_for_checks();
    r.emplace_back("a block reads shared memory before writing it", ok);
  }
  {
    // the scan's sums wrap in their type, as the device's do
    std::vector<uint32_t> in{0xffffffffu, 2u, 3u}, out(3, 7);
    DeviceBuffer<uint32_t> a(3), b(3);
    a.upload(in.data(), 3);
    size_t bytes = 0;
    cub::DeviceScan::ExclusiveSum(nullptr, bytes, a.p, b.p, 3);
    DeviceBuffer<unsigned char> tmp(bytes);
    cub::DeviceScan::ExclusiveSum(tmp.p, bytes, a.p, b.p, 3);
    cudaMemcpy(out.data(), b.p, 12, cudaMemcpyDeviceToHost);
    std::string ok = (out[0] == 0 && out[1] == 0xffffffffu && out[2] == 1u) ? "ok" : "wrong sums";
    if (cudaGetLastError() != cudaSuccess) ok = last();
    sdprt_emu::reset_for_checks();
    r.emplace_back("32-bit scan wraps", ok);
  }
  return r;
}

std::vector<uint32_t> cuda_emu_arrival(int blocks, int threads) {
  const size_t n = (size_t)blocks * (size_t)threads;
  DeviceBuffer<unsigned> counter(1), out(n);
  const unsigned zero = 0;
  counter.upload(&zero, 1);
  SDPRT_LAUNCH(arrival, blocks, threads)(counter.p, out.p);
  std::vector<uint32_t> host(n);
  const cudaError_t e = cudaGetLastError();
  if (e != cudaSuccess) {
    const std::string why = cudaGetErrorString(e);
    sdprt_emu::reset_for_checks();
    throw std::runtime_error("emulated device: " + why);
  }
  cudaMemcpy(host.data(), out.p, n * sizeof(unsigned), cudaMemcpyDeviceToHost);
  return host;
}

void cuda_emu_fault(int kind) {
  DeviceBuffer<float> d(100);
  DeviceBuffer<float> out(1);
  if (kind == 0) {
    volatile float x = d.p[3];  // the host reads device memory
    (void)x;
  } else {
    SDPRT_LAUNCH(read_past_end, 1, 1)(d.p, 100, out.p);  // one past the end: the guard page
  }
}

}  // namespace sdprt
