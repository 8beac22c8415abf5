// The emulated device's own checks (tests/test_cuda_emu.py): that it catches what it promises to.
#pragma once
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace sdprt {

// (scenario, what the emulated device said) for each misuse it must refuse, and the ballot and
// shared-memory results of a well-formed kernel, "ok" or what was wrong; clears the sticky error
// after each.
std::vector<std::pair<std::string, std::string>> cuda_emu_checks();
// The global index of each lane of a launch of blocks x threads, in the order the lanes ran (an
// atomic counter's): what SDPRT_EMU_SCHEDULE changes. Throws with the device's error.
std::vector<uint32_t> cuda_emu_arrival(int blocks, int threads);
// Faults on purpose (the process dies): 0 the host reads device memory, 1 a kernel reads one
// element past the end of an allocation.
void cuda_emu_fault(int kind);

}  // namespace sdprt
