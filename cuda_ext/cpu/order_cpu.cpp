#include "order_cpu.h"

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <vector>

namespace sdprt {

namespace {

// Stable LSD radix sort of (key, index) pairs by key, `passes` digits of `digit` bits from the
// lowest; returns the indices in key order.
template <class K, class I>
void radix_indices(std::vector<K>& key, std::vector<I>& idx, int digit, int passes) {
  const size_t n = key.size();
  std::vector<K> k2(n);
  std::vector<I> i2(n);
  const size_t nb = size_t(1) << digit;
  std::vector<size_t> count(nb);
  for (int p = 0; p < passes; ++p) {
    const int shift = p * digit;
    std::fill(count.begin(), count.end(), 0);
    for (size_t i = 0; i < n; ++i) ++count[(key[i] >> shift) & (nb - 1)];
    if (count[(key[0] >> shift) & (nb - 1)] == n) continue;  // one digit value: the order stands
    size_t sum = 0;
    for (size_t b = 0; b < nb; ++b) {
      const size_t c = count[b];
      count[b] = sum;
      sum += c;
    }
    for (size_t i = 0; i < n; ++i) {
      const size_t at = count[(key[i] >> shift) & (nb - 1)]++;
      k2[at] = key[i];
      i2[at] = idx[i];
    }
    key.swap(k2);
    idx.swap(i2);
  }
}

// The low 21 bits of x moved to every third bit (bit b to 3 b), by masks.
inline uint64_t spread3(uint64_t x) {
  x &= 0x1fffffu;
  x = (x | x << 32) & 0x1f00000000ffffull;
  x = (x | x << 16) & 0x1f0000ff0000ffull;
  x = (x | x << 8) & 0x100f00f00f00f00full;
  x = (x | x << 4) & 0x10c30c30c30c30c3ull;
  x = (x | x << 2) & 0x1249249249249249ull;
  return x;
}

// The indices of the codes in code order, sorted as K keys and I indices (narrower where they fit).
template <class K, class I>
void morton_sorted(const std::vector<uint64_t>& code, int bits, int64_t* out) {
  const size_t n = code.size();
  std::vector<K> key(n);
  std::vector<I> idx(n);
  for (size_t i = 0; i < n; ++i) {
    key[i] = (K)code[i];
    idx[i] = (I)i;
  }
  const int digit = 11, total = 3 * bits;
  radix_indices(key, idx, digit, (total + digit - 1) / digit);
  for (size_t i = 0; i < n; ++i) out[i] = (int64_t)idx[i];
}

}  // namespace

void morton_order(const double* p, int64_t n, int bits, int64_t* out) {
  if (n <= 0) return;
  double lo[3], hi[3];
  for (int a = 0; a < 3; ++a) lo[a] = hi[a] = p[a];
  for (int64_t i = 1; i < n; ++i)
    for (int a = 0; a < 3; ++a) lo[a] = std::min(lo[a], p[3 * i + a]), hi[a] = std::max(hi[a], p[3 * i + a]);
  const double top = (double)((int64_t(1) << bits) - 1);
  double ext[3];
  for (int a = 0; a < 3; ++a) ext[a] = std::max(hi[a] - lo[a], 1e-300);
  std::vector<uint64_t> code(n);
  for (int64_t i = 0; i < n; ++i) {
    uint64_t c = 0;
    for (int a = 0; a < 3; ++a) c |= spread3((uint64_t)(int64_t)((p[3 * i + a] - lo[a]) / ext[a] * top)) << a;
    code[i] = c;
  }
  // the codes and indices in 32 bits where they fit: half the bytes through each radix pass
  if (3 * bits <= 32 && n <= INT32_MAX) morton_sorted<uint32_t, int32_t>(code, bits, out);
  else morton_sorted<uint64_t, int64_t>(code, bits, out);
}

void order_descending(const float* key, int64_t n, int32_t* out) {
  if (n <= 0) return;
  std::vector<uint32_t> k(n);
  std::vector<int32_t> idx(n);
  for (int64_t i = 0; i < n; ++i) {
    const float f = key[i] + 0.0f;  // -0 -> +0
    uint32_t u;
    std::memcpy(&u, &f, 4);
    u = (u & 0x80000000u) ? ~u : (u | 0x80000000u);  // ascending as unsigned integers
    k[i] = ~u;                                        // descending
    idx[i] = (int32_t)i;
  }
  radix_indices(k, idx, 11, 3);
  std::memcpy(out, idx.data(), sizeof(int32_t) * (size_t)n);
}

}  // namespace sdprt
