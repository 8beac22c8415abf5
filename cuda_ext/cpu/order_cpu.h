// Orders that only place work (the bits never depend on them): Z-order of points, and the
// triangles far side first for a sweep's class of nodes. Stable LSD radix sorts: numpy's and
// std::stable_sort's results, several times sooner on the meshes a bake sees (sweep setup).
#pragma once
#include <cstdint>

namespace sdprt {

// The permutation sorting points (n x 3) along a Z-order curve of `bits` bits an axis (1..21):
// each coordinate quantized as (p - lo) / max(hi - lo, 1e-300) * (2^bits - 1), truncated, in
// double, the codes sorted stably (app/sdprt/visibility.py, morton_order, is the same in numpy).
void morton_order(const double* p, int64_t n, int bits, int64_t* out);

// The permutation listing keys from the largest down, equal keys in index order (as
// std::stable_sort with >): -0 and +0 count as equal. Keys must not be NaN.
void order_descending(const float* key, int64_t n, int32_t* out);

}  // namespace sdprt
