// Visibility bits: uint32 words, ceil(N/32) per vertex, bit k of a vertex in word k/32 at k%32.
#pragma once
#include "common.h"

namespace sdprt {

SDPRT_HD int words_per_vertex(int n_dirs) { return (n_dirs + 31) / 32; }
SDPRT_HD uint32_t bit_mask(int k) { return 1u << (k & 31); }
SDPRT_HD bool get_bit(const uint32_t* words, int k) { return (words[k >> 5] >> (k & 31)) & 1u; }

}  // namespace sdprt
