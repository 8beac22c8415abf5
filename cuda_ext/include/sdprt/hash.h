// Cells of the uniform grid are named by integer coordinates and stored, when occupied, in an
// open-addressing hash table: memory follows the occupied cells, not the grid's volume.
// Hash of M. Teschner et al., "Optimized Spatial Hashing for Collision Detection of Deformable
// Objects", VMV 2003.
#pragma once
#include "common.h"

namespace sdprt {

constexpr uint64_t kEmptyKey = ~0ull;
constexpr int kCoordBias = 1 << 20;  // cell coordinates in [-2^20, 2^20) pack into 21 bits each

SDPRT_HD uint32_t cell_hash(int x, int y, int z) {
  return ((uint32_t)x * 73856093u) ^ ((uint32_t)y * 19349663u) ^ ((uint32_t)z * 83492791u);
}

SDPRT_HD uint64_t cell_key(int x, int y, int z) {
  return (uint64_t)(uint32_t)(x + kCoordBias) | ((uint64_t)(uint32_t)(y + kCoordBias) << 21) |
         ((uint64_t)(uint32_t)(z + kCoordBias) << 42);
}

SDPRT_HD void key_cell(uint64_t key, int* c) {
  c[0] = (int)(key & 0x1fffffu) - kCoordBias;
  c[1] = (int)((key >> 21) & 0x1fffffu) - kCoordBias;
  c[2] = (int)((key >> 42) & 0x1fffffu) - kCoordBias;
}

// Linear probing; the table is a power of two in size and at most half full.
SDPRT_HD int64_t find_slot(const uint64_t* keys, uint32_t mask, int x, int y, int z) {
  const uint64_t key = cell_key(x, y, z);
  uint32_t h = cell_hash(x, y, z) & mask;
  for (;;) {
    const uint64_t k = keys[h];
    if (k == key) return (int64_t)h;
    if (k == kEmptyKey) return -1;
    h = (h + 1) & mask;
  }
}

}  // namespace sdprt
