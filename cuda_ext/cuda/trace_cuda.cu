// CUDA backend. Calls the same host-device code as the CPU backend (include/sdprt/).
#include <cuda_runtime.h>

#include <stdexcept>
#include <string>

#include <sdprt/trace.h>

#include "cuda_api.h"

namespace sdprt {

namespace {

__global__ void selftest_kernel(int* out) {
  const RayPre r = make_ray(V3{0.2f, 0.2f, -1.f}, V3{0.f, 0.f, 1.f}, INFINITY);
  out[0] = hit_any(r, V3{0, 0, 0}, V3{1, 0, 0}, V3{0, 1, 0}) ? 1 : 0;
}

}  // namespace

CudaInfo cuda_info() {
  CudaInfo i;
  i.compiled = true;
  int n = 0;
  const cudaError_t e = cudaGetDeviceCount(&n);
  if (e != cudaSuccess || n == 0) {
    i.available = false;
    i.reason = e == cudaSuccess ? "no CUDA device" : std::string("no CUDA device (") + cudaGetErrorString(e) + ")";
    cudaGetLastError();
    return i;
  }
  cudaDeviceProp p;
  if (cudaGetDeviceProperties(&p, 0) == cudaSuccess) i.device = p.name;
  i.available = true;
  return i;
}

int cuda_selftest() {
  const CudaInfo info = cuda_info();
  if (!info.available) throw std::runtime_error("CUDA backend cannot run: " + info.reason);
  int* d = nullptr;
  int h = -1;
  if (cudaMalloc(&d, sizeof(int)) != cudaSuccess) throw std::runtime_error("cudaMalloc failed");
  selftest_kernel<<<1, 1>>>(d);
  const cudaError_t e = cudaMemcpy(&h, d, sizeof(int), cudaMemcpyDeviceToHost);
  cudaFree(d);
  if (e != cudaSuccess) throw std::runtime_error(std::string("CUDA selftest failed: ") + cudaGetErrorString(e));
  return h;
}

}  // namespace sdprt
