#include "order_cpu.h"

#include <algorithm>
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

}  // namespace

void morton_order(const double* p, int64_t n, int bits, int64_t* out) {
  if (n <= 0) return;
  double lo[3], hi[3];
  for (int a = 0; a < 3; ++a) lo[a] = hi[a] = p[a];
  for (int64_t i = 1; i < n; ++i)
    for (int a = 0; a < 3; ++a) lo[a] = std::min(lo[a], p[3 * i + a]), hi[a] = std::max(hi[a], p[3 * i + a]);
  const double top = (double)((int64_t(1) << bits) - 1);
  std::vector<uint64_t> key(n);
  std::vector<int64_t> idx(n);
  for (int64_t i = 0; i < n; ++i) {
    uint64_t code = 0;
    for (int a = 0; a < 3; ++a) {
      const uint64_t q = (uint64_t)(int64_t)((p[3 * i + a] - lo[a]) / std::max(hi[a] - lo[a], 1e-300) * top);
      for (int b = 0; b < bits; ++b) code |= ((q >> b) & 1u) << (3 * b + a);
    }
    key[i] = code;
    idx[i] = i;
  }
  const int digit = 11, total = 3 * bits;
  radix_indices(key, idx, digit, (total + digit - 1) / digit);
  std::memcpy(out, idx.data(), sizeof(int64_t) * (size_t)n);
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
