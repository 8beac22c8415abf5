// hit_any (include/sdprt/ray_triangle.h) for one ray against four triangles at once, on the host:
// the same products, sums and comparisons in the same order, lane by lane (SSE's mulps, subps,
// addps and cmpps round and compare as the scalar mulss, subss, addss and comiss do, and minps and
// maxps are min_ and max_ exactly), and a lane on an edge in float (U, V or W zero) is decided by
// hit_any itself. So a lane's answer is hit_any's, bit for bit (tests/test_ray_triangle.py).
// Doubling the sweep's scalar tests made its ray phase ~40% slower (bunny, t = 21, one thread):
// the tests are worth doing four at a time; doing so cut the ray phase by ~10%.
#pragma once
#include <sdprt/ray_triangle.h>

#if defined(__SSE2__)
#include <emmintrin.h>
#include <xmmintrin.h>
#endif

#include <cstdint>

namespace sdprt {

// The axis permutation of a ray (make_ray's kx, ky, kz) as one of six codes: 2 kz + (kx and ky
// swapped, for d[kz] < 0).
inline int axes_code(const RayPre& r) { return 2 * r.kz + (r.kx == (r.kz + 1) % 3 ? 0 : 1); }

#if defined(__SSE2__)
namespace detail {

template <int KX, int KY, int KZ>
inline unsigned hit_any4_axes(const RayPre& r, const float* const p[4]) {
  // the four triangles' nine floats, transposed: lane j of c[i] is p[j][i]
  __m128 c0 = _mm_loadu_ps(p[0]), c1 = _mm_loadu_ps(p[1]), c2 = _mm_loadu_ps(p[2]), c3 = _mm_loadu_ps(p[3]);
  _MM_TRANSPOSE4_PS(c0, c1, c2, c3);  // a.x, a.y, a.z, b.x
  __m128 c4 = _mm_loadu_ps(p[0] + 4), c5 = _mm_loadu_ps(p[1] + 4), c6 = _mm_loadu_ps(p[2] + 4),
         c7 = _mm_loadu_ps(p[3] + 4);
  _MM_TRANSPOSE4_PS(c4, c5, c6, c7);  // b.y, b.z, c.x, c.y
  const __m128 c8 = _mm_setr_ps(p[0][8], p[1][8], p[2][8], p[3][8]);  // c.z
  const __m128 col[9] = {c0, c1, c2, c3, c4, c5, c6, c7, c8};
  const __m128 ox = _mm_set1_ps(r.ox), oy = _mm_set1_ps(r.oy), oz = _mm_set1_ps(r.oz);
  const __m128 sx = _mm_set1_ps(r.sx), sy = _mm_set1_ps(r.sy), sz = _mm_set1_ps(r.sz);
  const __m128 Akz = _mm_sub_ps(col[KZ], oz), Bkz = _mm_sub_ps(col[3 + KZ], oz), Ckz = _mm_sub_ps(col[6 + KZ], oz);
  const __m128 Ax = _mm_sub_ps(_mm_sub_ps(col[KX], ox), _mm_mul_ps(sx, Akz));
  const __m128 Ay = _mm_sub_ps(_mm_sub_ps(col[KY], oy), _mm_mul_ps(sy, Akz));
  const __m128 Bx = _mm_sub_ps(_mm_sub_ps(col[3 + KX], ox), _mm_mul_ps(sx, Bkz));
  const __m128 By = _mm_sub_ps(_mm_sub_ps(col[3 + KY], oy), _mm_mul_ps(sy, Bkz));
  const __m128 Cx = _mm_sub_ps(_mm_sub_ps(col[6 + KX], ox), _mm_mul_ps(sx, Ckz));
  const __m128 Cy = _mm_sub_ps(_mm_sub_ps(col[6 + KY], oy), _mm_mul_ps(sy, Ckz));
  const __m128 U = _mm_sub_ps(_mm_mul_ps(Cx, By), _mm_mul_ps(Cy, Bx));
  const __m128 V = _mm_sub_ps(_mm_mul_ps(Ax, Cy), _mm_mul_ps(Ay, Cx));
  const __m128 W = _mm_sub_ps(_mm_mul_ps(Bx, Ay), _mm_mul_ps(By, Ax));
  const __m128 zero = _mm_setzero_ps();
  const __m128 on_edge = _mm_or_ps(_mm_or_ps(_mm_cmpeq_ps(U, zero), _mm_cmpeq_ps(V, zero)), _mm_cmpeq_ps(W, zero));
  const __m128 mixed = _mm_and_ps(_mm_cmplt_ps(_mm_min_ps(_mm_min_ps(U, V), W), zero),
                                  _mm_cmpgt_ps(_mm_max_ps(_mm_max_ps(U, V), W), zero));
  const __m128 det = _mm_add_ps(_mm_add_ps(U, V), W);
  const __m128 T = _mm_add_ps(_mm_add_ps(_mm_mul_ps(U, _mm_mul_ps(sz, Akz)), _mm_mul_ps(V, _mm_mul_ps(sz, Bkz))),
                              _mm_mul_ps(W, _mm_mul_ps(sz, Ckz)));
  const __m128 far = _mm_mul_ps(_mm_set1_ps(r.tmax), det);
  // det > 0: T > 0 and not T > tmax det; otherwise (det < 0, or NaN as in hit_any's else): T < 0
  // and not T < tmax det
  const __m128 pos = _mm_cmpgt_ps(det, zero);
  const __m128 hit_pos = _mm_andnot_ps(_mm_cmpgt_ps(T, far), _mm_cmpgt_ps(T, zero));
  const __m128 hit_neg = _mm_andnot_ps(_mm_cmplt_ps(T, far), _mm_cmplt_ps(T, zero));
  __m128 hit = _mm_or_ps(_mm_and_ps(pos, hit_pos), _mm_andnot_ps(pos, hit_neg));
  hit = _mm_andnot_ps(_mm_or_ps(mixed, _mm_cmpeq_ps(det, zero)), hit);
  unsigned bits = (unsigned)_mm_movemask_ps(hit);
  unsigned edge = (unsigned)_mm_movemask_ps(on_edge);
  if (edge) {  // rare: decided in double by hit_any
    bits &= ~edge;
    for (int j = 0; j < 4; ++j)
      if ((edge >> j) & 1u) bits |= (unsigned)hit_any(r, p[j]) << j;
  }
  return bits;
}

}  // namespace detail

// Bit j set: hit_any(r, p[j]). axes: axes_code(r), computed once for the rays that share it.
inline unsigned hit_any4(const RayPre& r, int axes, const float* const p[4]) {
  switch (axes) {
    case 0: return detail::hit_any4_axes<1, 2, 0>(r, p);
    case 1: return detail::hit_any4_axes<2, 1, 0>(r, p);
    case 2: return detail::hit_any4_axes<2, 0, 1>(r, p);
    case 3: return detail::hit_any4_axes<0, 2, 1>(r, p);
    case 4: return detail::hit_any4_axes<0, 1, 2>(r, p);
    default: return detail::hit_any4_axes<1, 0, 2>(r, p);
  }
}
#else
inline unsigned hit_any4(const RayPre& r, int, const float* const p[4]) {
  unsigned bits = 0;
  for (int j = 0; j < 4; ++j) bits |= (unsigned)hit_any(r, p[j]) << j;
  return bits;
}
#endif

}  // namespace sdprt
