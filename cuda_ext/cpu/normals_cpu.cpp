#include "normals_cpu.h"

#include <algorithm>
#include <cmath>
#include <vector>

namespace sdprt {

void area_weighted_normals(const double* v, int64_t nv, const int32_t* faces, int64_t nf, double* out) {
  // the rescale of mesh.py: about the box centre, by 2^-e where m = frexp(max |v - c|)'s e
  double lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
  // compares, not std::fmin and std::fmax: those are library calls here (no fast-math), 18% of
  // the time; a NaN is passed over by both alike
  for (int64_t i = 0; i < nv; ++i)
    for (int a = 0; a < 3; ++a) {
      const double x = v[3 * i + a];
      lo[a] = x < lo[a] ? x : lo[a];
      hi[a] = x > hi[a] ? x : hi[a];
    }
  double c[3] = {0, 0, 0}, m = 0;
  if (nv > 0) {
    for (int a = 0; a < 3; ++a) c[a] = 0.5 * (lo[a] + hi[a]);
    for (int64_t i = 0; i < nv; ++i)
      for (int a = 0; a < 3; ++a) {
        const double d = std::fabs(v[3 * i + a] - c[a]);
        m = d > m ? d : m;
      }
  }
  const bool scaled = m > 0 && std::isfinite(m);
  int e = 0;
  if (scaled) std::frexp(m, &e);
  std::vector<double> p(3 * (size_t)nv);
  if (!scaled) {
    std::copy(v, v + 3 * nv, p.begin());
  } else if (e > -1000 && e < 1000) {
    // the product by 2^-e is exact, as ldexp is (both round a subnormal result the same way),
    // without a library call per coordinate (with the compares above, the bunny 2.9 -> 1.6 ms)
    const double s = std::ldexp(1.0, -e);
    for (int64_t i = 0; i < nv; ++i)
      for (int a = 0; a < 3; ++a) p[3 * i + a] = (v[3 * i + a] - c[a]) * s;
  } else {
    for (int64_t i = 0; i < nv; ++i)
      for (int a = 0; a < 3; ++a) p[3 * i + a] = std::ldexp(v[3 * i + a] - c[a], -e);
  }
  for (int64_t i = 0; i < 3 * nv; ++i) out[i] = 0.0;
  for (int64_t t = 0; t < nf; ++t) {
    const double* A = p.data() + 3 * (size_t)faces[3 * t];
    const double* B = p.data() + 3 * (size_t)faces[3 * t + 1];
    const double* C = p.data() + 3 * (size_t)faces[3 * t + 2];
    const double u0 = B[0] - A[0], u1 = B[1] - A[1], u2 = B[2] - A[2];
    const double w0 = C[0] - A[0], w1 = C[1] - A[1], w2 = C[2] - A[2];
    const double n[3] = {u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0};
    for (int k = 0; k < 3; ++k) {
      double* o = out + 3 * (size_t)faces[3 * t + k];
      o[0] += n[0];
      o[1] += n[1];
      o[2] += n[2];
    }
  }
  for (int64_t i = 0; i < nv; ++i) {
    double* o = out + 3 * i;
    const double len = std::sqrt((o[0] * o[0] + o[1] * o[1]) + o[2] * o[2]);
    if (len > 0) {
      o[0] /= len;
      o[1] /= len;
      o[2] /= len;
    } else {
      o[0] = o[1] = o[2] = 0.0;
    }
  }
}

}  // namespace sdprt
