// The three CUB algorithms cuda_ext/cuda calls, as the emulated device runs them (sdprt_emu.h):
// the same signatures and results (the scan's sums in the input's type, wrapping as the device's
// do; the radix sort stable on bits [begin_bit, end_bit); runs of equal consecutive keys), the
// temporary storage asked for and checked, every range checked to be device memory.
#pragma once
#include <algorithm>
#include <cstdint>
#include <iterator>
#include <numeric>
#include <type_traits>
#include <vector>

#include "../cuda_runtime.h"

namespace cub {

namespace emu_detail {

inline size_t temp_bytes(int64_t n) { return 256 + 16 * (size_t)(n > 0 ? n : 0); }

// 0 when the temporary storage and the ranges are device memory; else the sticky error
template <class... R>
int check(void* tmp, size_t bytes, int64_t n, const char* what, R... ranges) {
  if (::sdprt_emu::sticky_error()) return ::sdprt_emu::sticky_error();
  if (n < 0) {
    ::sdprt_emu::fail(cudaErrorInvalidValue, std::string(what) + ": negative item count");
    return cudaErrorInvalidValue;
  }
  if (bytes < temp_bytes(n)) {
    ::sdprt_emu::fail(cudaErrorInvalidValue, std::string(what) + ": temporary storage smaller than asked for");
    return cudaErrorInvalidValue;
  }
  if (int e = ::sdprt_emu::require_device(tmp, bytes, what)) return e;
  for (const auto& r : {ranges...})
    if (int e = ::sdprt_emu::require_device(r.first, r.second, what)) return e;
  return 0;
}

template <class T>
std::pair<const void*, size_t> range(const T* p, int64_t n) {
  return {static_cast<const void*>(p), sizeof(T) * (size_t)(n > 0 ? n : 0)};
}

}  // namespace emu_detail

struct DeviceScan {
  template <class In, class Out, class N>
  static cudaError_t ExclusiveSum(void* tmp, size_t& bytes, In in, Out out, N num_items,
                                  cudaStream_t = nullptr) {
    const int64_t n = (int64_t)num_items;
    if (!tmp) {
      bytes = emu_detail::temp_bytes(n);
      return cudaSuccess;
    }
    if (int e = emu_detail::check(tmp, bytes, n, "cub::DeviceScan::ExclusiveSum", emu_detail::range(in, n),
                                  emu_detail::range(out, n)))
      return (cudaError_t)e;
    ::sdprt_emu::DeviceOpen open;
    using T = typename std::iterator_traits<In>::value_type;
    T acc = T(0);
    for (int64_t i = 0; i < n; ++i) {
      const T v = in[i];
      out[i] = acc;
      acc = (T)(acc + v);
    }
    return cudaSuccess;
  }
};

struct DeviceRadixSort {
  template <class K, class V, class N>
  static cudaError_t SortPairs(void* tmp, size_t& bytes, const K* keys_in, K* keys_out, const V* vals_in, V* vals_out,
                               N num_items, int begin_bit = 0, int end_bit = (int)sizeof(K) * 8,
                               cudaStream_t = nullptr) {
    const int64_t n = (int64_t)num_items;
    if (!tmp) {
      bytes = emu_detail::temp_bytes(n);
      return cudaSuccess;
    }
    if (int e = emu_detail::check(tmp, bytes, n, "cub::DeviceRadixSort::SortPairs", emu_detail::range(keys_in, n),
                                  emu_detail::range(keys_out, n), emu_detail::range(vals_in, n),
                                  emu_detail::range(vals_out, n)))
      return (cudaError_t)e;
    if (begin_bit < 0 || end_bit > (int)sizeof(K) * 8 || begin_bit >= end_bit) {
      ::sdprt_emu::fail(cudaErrorInvalidValue, "cub::DeviceRadixSort::SortPairs: bad bit range");
      return cudaErrorInvalidValue;
    }
    ::sdprt_emu::DeviceOpen open;
    using U = std::make_unsigned_t<K>;
    const int width = end_bit - begin_bit;
    const U m = width >= (int)sizeof(U) * 8 ? (U)~U(0) : (U)((U(1) << width) - 1);
    std::vector<int64_t> idx(n);
    std::iota(idx.begin(), idx.end(), 0);
    std::vector<U> digit(n);
    for (int64_t i = 0; i < n; ++i) digit[i] = (U)(((U)keys_in[i] >> begin_bit) & m);
    std::stable_sort(idx.begin(), idx.end(), [&](int64_t a, int64_t b) { return digit[a] < digit[b]; });
    std::vector<K> k(n);
    std::vector<V> v(n);
    for (int64_t i = 0; i < n; ++i) k[i] = keys_in[idx[i]], v[i] = vals_in[idx[i]];
    std::copy(k.begin(), k.end(), keys_out);
    std::copy(v.begin(), v.end(), vals_out);
    return cudaSuccess;
  }
};

struct DeviceRunLengthEncode {
  template <class In, class Unique, class Counts, class Runs, class N>
  static cudaError_t Encode(void* tmp, size_t& bytes, In in, Unique unique_out, Counts counts_out, Runs num_runs_out,
                            N num_items, cudaStream_t = nullptr) {
    const int64_t n = (int64_t)num_items;
    if (!tmp) {
      bytes = emu_detail::temp_bytes(n);
      return cudaSuccess;
    }
    if (int e = emu_detail::check(tmp, bytes, n, "cub::DeviceRunLengthEncode::Encode", emu_detail::range(in, n),
                                  emu_detail::range(num_runs_out, 1)))
      return (cudaError_t)e;
    ::sdprt_emu::DeviceOpen open;
    int64_t runs = 0;
    for (int64_t i = 0; i < n;) {
      int64_t j = i + 1;
      while (j < n && in[j] == in[i]) ++j;
      // the outputs hold as many runs as the input makes: checked run by run
      if (int e = ::sdprt_emu::require_device(unique_out + runs, sizeof(*unique_out), "RunLengthEncode unique_out"))
        return (cudaError_t)e;
      if (int e = ::sdprt_emu::require_device(counts_out + runs, sizeof(*counts_out), "RunLengthEncode counts_out"))
        return (cudaError_t)e;
      unique_out[runs] = in[i];
      using C = typename std::iterator_traits<Counts>::value_type;
      counts_out[runs] = (C)(j - i);
      ++runs;
      i = j;
    }
    using R = typename std::iterator_traits<Runs>::value_type;
    *num_runs_out = (R)runs;
    return cudaSuccess;
  }
};

}  // namespace cub
