// Linked when the CUDA toolkit was not found at build time.
#include <stdexcept>

#include "cuda_api.h"

namespace sdprt {

CudaInfo cuda_info() {
  CudaInfo i;
  i.reason = "sdprt was built without the CUDA toolkit (nvcc not found)";
  return i;
}

int cuda_selftest() { throw std::runtime_error(cuda_info().reason); }

CudaBakeStats cuda_bake(const CudaBakeInput&, uint32_t*, const std::function<void(int64_t, int64_t)>&) {
  throw std::runtime_error("CUDA backend cannot run: " + cuda_info().reason);
}

TraceStats cuda_retrace(const HostGrid&, const Receivers&, const uint8_t*, bool, int64_t, int64_t, uint32_t*,
                        std::vector<uint64_t>*) {
  throw std::runtime_error("CUDA backend cannot run: " + cuda_info().reason);
}

CudaMirrorStats cuda_mirror_stats(const HostGrid&) { return CudaMirrorStats{}; }

}  // namespace sdprt
