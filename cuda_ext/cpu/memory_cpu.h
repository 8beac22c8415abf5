// How much memory a large allocation of the core may take. Linux grants an allocation far past the
// memory there is (overcommit) and kills the process when the pages are touched, so a grid asked
// for with a tiny cell would end the user's session instead of raising: the few allocations that
// grow with the cell count are checked against this first, and refused with an error that names
// the grid, what it would need and what is available, and says to choose a larger cell.
#pragma once
#include <cstdint>
#include <string>

namespace sdprt {

// Bytes the process may still allocate: SDPRT_MEMORY_LIMIT if set (bytes, or with a suffix K, M,
// G: powers of 1024), else the kernel's MemAvailable, else unbounded.
uint64_t memory_available();

// Why bytes cannot be had ("" when they can) when avail (memory_available()) is free: `what`
// would need bytes, more than is available; then `remedy`. Never throws but for bad_alloc, so
// that a parallel region may call it (memory_available throws on a bad SDPRT_MEMORY_LIMIT:
// read it before the region).
std::string memory_refusal(uint64_t bytes, uint64_t avail, const std::string& what, const std::string& remedy);

// Throws std::invalid_argument naming `what`, the bytes it needs and what is available, and
// `remedy`, when bytes exceeds memory_available().
void require_memory(uint64_t bytes, const std::string& what, const std::string& remedy);

}  // namespace sdprt
