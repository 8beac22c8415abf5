// The device's incremental rule (include/sdprt/retrace.h) run on the host, ray by ray: what
// retrace_cuda.cu computes lane by lane, over the host grid itself instead of a mirror of it. The
// tests run dynamic scenes through it against the host's own retrace (by beams, another route), so
// the rule the device runs is checked on every build; on a GPU tests/test_cuda.py checks the device
// against both.
#pragma once
#include <cstdint>
#include <vector>

#include "trace_cpu.h"

namespace sdprt {

// cuda_retrace's promise (cuda/cuda_api.h), on the host: receivers flagged in `moved` (all of them
// when `all_moved`) trace every ray, the others only what the dirty cells can have changed; the
// bits are updated in place and the changed words' flat indices appended to `changed`, in
// increasing order.
TraceStats retrace_rule_host(const HostGrid& grid, const Receivers& in, const uint8_t* moved, bool all_moved,
                             int64_t r0, int64_t r1, uint32_t* bits, std::vector<uint64_t>* changed, int threads);

}  // namespace sdprt
