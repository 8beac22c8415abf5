#include "ao_cpu.h"
#include "threads_cpu.h"

#include <sdprt/bits.h>
#include <sdprt/trace.h>

#include <cstddef>

namespace sdprt {

void ao_sums_host(const uint32_t* bits, const double* nrm, int64_t R, const double* dirs, const double* w, int n_dirs,
                  double* vis, double* full, int threads) {
  const int W = words_per_vertex(n_dirs);
#pragma omp parallel for num_threads(thread_count(threads)) schedule(static)
  for (int64_t r = 0; r < R; ++r) {
    const double* n = nrm + 3 * r;
    const uint32_t* b = bits + (std::size_t)r * W;
    double sv = 0.0, sf = 0.0;
    for (int k = 0; k < n_dirs; ++k) {
      const double c = front_cosine(n, dirs + 3 * k);
      if (!(c > 0.0)) continue;
      const double t = w[k] * c;
      sf += t;
      if (get_bit(b, k)) sv += t;
    }
    vis[r] = 4.0 * sv;
    full[r] = 4.0 * sf;
  }
}

}  // namespace sdprt
