// How many OpenMP threads a host call runs on, for every backend of cuda_ext/cpu.
#pragma once
#include <omp.h>

namespace sdprt {

// The most threads a call takes. libgomp aborts the whole process when it cannot make a team (a
// count of a million asks it for hundreds of gigabytes), so the bindings refuse more than this
// with an error, and thread_count never passes more on.
constexpr int kMaxThreads = 4096;

// `threads` when positive, else OpenMP's default (all cores unless OMP_NUM_THREADS says less).
inline int thread_count(int threads) {
  const int n = threads > 0 ? threads : omp_get_max_threads();
  return n < kMaxThreads ? n : kMaxThreads;
}

}  // namespace sdprt
