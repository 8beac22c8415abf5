// One function, both processors: SDPRT_HD marks code that g++ and nvcc both compile.
// Everything under include/sdprt/ is shared by the CPU and the CUDA backend, so a backend
// differs in how it schedules work, never in what it computes.
#pragma once
#include <cstdint>

#if defined(__CUDACC__)
#define SDPRT_HD __host__ __device__ __forceinline__
#define SDPRT_DEVICE __device__
#else
#define SDPRT_HD inline
#define SDPRT_DEVICE
#endif

namespace sdprt {

SDPRT_HD uint32_t float_bits(float f) {
#if defined(__CUDA_ARCH__)
  return __float_as_uint(f);
#else
  union { float f; uint32_t u; } c;
  c.f = f;
  return c.u;
#endif
}

SDPRT_HD float bits_float(uint32_t u) {
#if defined(__CUDA_ARCH__)
  return __uint_as_float(u);
#else
  union { float f; uint32_t u; } c;
  c.u = u;
  return c.f;
#endif
}

template <class T> SDPRT_HD T min_(T a, T b) { return a < b ? a : b; }
template <class T> SDPRT_HD T max_(T a, T b) { return a > b ? a : b; }

}  // namespace sdprt
