// What the host code may ask of the CUDA backend. trace_cuda.cu implements it when nvcc is
// found; stubs.cpp answers "not compiled" otherwise, so a CPU-only build links.
#pragma once
#include <string>

namespace sdprt {

struct CudaInfo {
  bool compiled = false;
  bool available = false;
  std::string reason;
  std::string device;
};

CudaInfo cuda_info();
// 1 when a kernel on the device found the hit the host finds; throws when no device can run it.
int cuda_selftest();

}  // namespace sdprt
