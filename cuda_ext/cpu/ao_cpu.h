// Where bits become AO on the CPU: the paper's cubature (visibility.py, BakeResult.ao) over each
// receiver's nodes. In numpy it built the (V x N) cosines in chunks: on the bunny 120-200 ms for
// each of ao and ao_normalized, beside a sweep bake of 600-900 ms (25-50 ms here), and its matrix
// products left an OpenBLAS thread spinning, 0.15-0.25 s of processor time after each bake's AO.
#pragma once
#include <cstdint>

namespace sdprt {

// Per receiver r: vis[r] = 4 sum_k w_k V_r(x_k) (n_r . x_k)_+ and full[r] = 4 sum_k w_k (n_r . x_k)_+,
// in double, over k in order (the same sums whatever the threads). n . x is front_cosine, in_front's
// product (trace.h), so a node has weight exactly where a bake traces it. bits: R x
// ceil(N/32) words; nrm: R x 3; dirs: N x 3; w: N.
void ao_sums_host(const uint32_t* bits, const double* nrm, int64_t R, const double* dirs, const double* w, int n_dirs,
                  double* vis, double* full, int threads);

}  // namespace sdprt
