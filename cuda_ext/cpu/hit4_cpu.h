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
#include <immintrin.h>
#include <xmmintrin.h>
#endif

#include <cstdint>
#include <cstdlib>
#include <cstring>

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

#if defined(__x86_64__) && defined(__GNUC__)
#define SDPRT_HIT8 1
namespace detail {

// Eight at a time with AVX2 (where the processor has it, cpu_has_avx2): the same operations as
// hit_any4_axes, eight lanes wide (_CMP_*_OQ compare as cmpps does, false on NaN).
template <int KX, int KY, int KZ>
__attribute__((target("avx2"))) inline unsigned hit_any8_axes(const RayPre& r, const float* const p[8]) {
  __m256 t0 = _mm256_loadu_ps(p[0]), t1 = _mm256_loadu_ps(p[1]), t2 = _mm256_loadu_ps(p[2]), t3 = _mm256_loadu_ps(p[3]);
  __m256 t4 = _mm256_loadu_ps(p[4]), t5 = _mm256_loadu_ps(p[5]), t6 = _mm256_loadu_ps(p[6]), t7 = _mm256_loadu_ps(p[7]);
  // 8 x 8 transpose: lane j of col[i] is p[j][i], i < 8
  const __m256 u0 = _mm256_unpacklo_ps(t0, t1), u1 = _mm256_unpackhi_ps(t0, t1);
  const __m256 u2 = _mm256_unpacklo_ps(t2, t3), u3 = _mm256_unpackhi_ps(t2, t3);
  const __m256 u4 = _mm256_unpacklo_ps(t4, t5), u5 = _mm256_unpackhi_ps(t4, t5);
  const __m256 u6 = _mm256_unpacklo_ps(t6, t7), u7 = _mm256_unpackhi_ps(t6, t7);
  const __m256 v0 = _mm256_shuffle_ps(u0, u2, 0x44), v1 = _mm256_shuffle_ps(u0, u2, 0xEE);
  const __m256 v2 = _mm256_shuffle_ps(u1, u3, 0x44), v3 = _mm256_shuffle_ps(u1, u3, 0xEE);
  const __m256 v4 = _mm256_shuffle_ps(u4, u6, 0x44), v5 = _mm256_shuffle_ps(u4, u6, 0xEE);
  const __m256 v6 = _mm256_shuffle_ps(u5, u7, 0x44), v7 = _mm256_shuffle_ps(u5, u7, 0xEE);
  const __m256 col[9] = {
      _mm256_permute2f128_ps(v0, v4, 0x20), _mm256_permute2f128_ps(v1, v5, 0x20),
      _mm256_permute2f128_ps(v2, v6, 0x20), _mm256_permute2f128_ps(v3, v7, 0x20),
      _mm256_permute2f128_ps(v0, v4, 0x31), _mm256_permute2f128_ps(v1, v5, 0x31),
      _mm256_permute2f128_ps(v2, v6, 0x31), _mm256_permute2f128_ps(v3, v7, 0x31),
      _mm256_setr_ps(p[0][8], p[1][8], p[2][8], p[3][8], p[4][8], p[5][8], p[6][8], p[7][8])};
  const __m256 ox = _mm256_set1_ps(r.ox), oy = _mm256_set1_ps(r.oy), oz = _mm256_set1_ps(r.oz);
  const __m256 sx = _mm256_set1_ps(r.sx), sy = _mm256_set1_ps(r.sy), sz = _mm256_set1_ps(r.sz);
  const __m256 Akz = _mm256_sub_ps(col[KZ], oz), Bkz = _mm256_sub_ps(col[3 + KZ], oz), Ckz = _mm256_sub_ps(col[6 + KZ], oz);
  const __m256 Ax = _mm256_sub_ps(_mm256_sub_ps(col[KX], ox), _mm256_mul_ps(sx, Akz));
  const __m256 Ay = _mm256_sub_ps(_mm256_sub_ps(col[KY], oy), _mm256_mul_ps(sy, Akz));
  const __m256 Bx = _mm256_sub_ps(_mm256_sub_ps(col[3 + KX], ox), _mm256_mul_ps(sx, Bkz));
  const __m256 By = _mm256_sub_ps(_mm256_sub_ps(col[3 + KY], oy), _mm256_mul_ps(sy, Bkz));
  const __m256 Cx = _mm256_sub_ps(_mm256_sub_ps(col[6 + KX], ox), _mm256_mul_ps(sx, Ckz));
  const __m256 Cy = _mm256_sub_ps(_mm256_sub_ps(col[6 + KY], oy), _mm256_mul_ps(sy, Ckz));
  const __m256 U = _mm256_sub_ps(_mm256_mul_ps(Cx, By), _mm256_mul_ps(Cy, Bx));
  const __m256 V = _mm256_sub_ps(_mm256_mul_ps(Ax, Cy), _mm256_mul_ps(Ay, Cx));
  const __m256 W = _mm256_sub_ps(_mm256_mul_ps(Bx, Ay), _mm256_mul_ps(By, Ax));
  const __m256 zero = _mm256_setzero_ps();
  const __m256 on_edge = _mm256_or_ps(_mm256_or_ps(_mm256_cmp_ps(U, zero, _CMP_EQ_OQ), _mm256_cmp_ps(V, zero, _CMP_EQ_OQ)),
                                      _mm256_cmp_ps(W, zero, _CMP_EQ_OQ));
  const __m256 mixed = _mm256_and_ps(_mm256_cmp_ps(_mm256_min_ps(_mm256_min_ps(U, V), W), zero, _CMP_LT_OQ),
                                     _mm256_cmp_ps(_mm256_max_ps(_mm256_max_ps(U, V), W), zero, _CMP_GT_OQ));
  const __m256 det = _mm256_add_ps(_mm256_add_ps(U, V), W);
  const __m256 T = _mm256_add_ps(
      _mm256_add_ps(_mm256_mul_ps(U, _mm256_mul_ps(sz, Akz)), _mm256_mul_ps(V, _mm256_mul_ps(sz, Bkz))),
      _mm256_mul_ps(W, _mm256_mul_ps(sz, Ckz)));
  const __m256 far = _mm256_mul_ps(_mm256_set1_ps(r.tmax), det);
  const __m256 pos = _mm256_cmp_ps(det, zero, _CMP_GT_OQ);
  const __m256 hit_pos = _mm256_andnot_ps(_mm256_cmp_ps(T, far, _CMP_GT_OQ), _mm256_cmp_ps(T, zero, _CMP_GT_OQ));
  const __m256 hit_neg = _mm256_andnot_ps(_mm256_cmp_ps(T, far, _CMP_LT_OQ), _mm256_cmp_ps(T, zero, _CMP_LT_OQ));
  __m256 hit = _mm256_or_ps(_mm256_and_ps(pos, hit_pos), _mm256_andnot_ps(pos, hit_neg));
  hit = _mm256_andnot_ps(_mm256_or_ps(mixed, _mm256_cmp_ps(det, zero, _CMP_EQ_OQ)), hit);
  unsigned bits = (unsigned)_mm256_movemask_ps(hit);
  const unsigned edge = (unsigned)_mm256_movemask_ps(on_edge);
  if (edge) {
    bits &= ~edge;
    for (int j = 0; j < 8; ++j)
      if ((edge >> j) & 1u) bits |= (unsigned)hit_any(r, p[j]) << j;
  }
  return bits;
}

}  // namespace detail

// Bit j set: hit_any(r, p[j]), eight triangles; only where cpu_has_avx2().
__attribute__((target("avx2"))) inline unsigned hit_any8(const RayPre& r, int axes, const float* const p[8]) {
  switch (axes) {
    case 0: return detail::hit_any8_axes<1, 2, 0>(r, p);
    case 1: return detail::hit_any8_axes<2, 1, 0>(r, p);
    case 2: return detail::hit_any8_axes<2, 0, 1>(r, p);
    case 3: return detail::hit_any8_axes<0, 2, 1>(r, p);
    case 4: return detail::hit_any8_axes<0, 1, 2>(r, p);
    default: return detail::hit_any8_axes<1, 0, 2>(r, p);
  }
}

// SDPRT_NO_AVX2 set (to anything but 0) takes the four-wide path on a processor with AVX2 too:
// how the tests check that path here.
inline bool cpu_has_avx2() {
  static const bool yes = [] {
    const char* off = std::getenv("SDPRT_NO_AVX2");
    return __builtin_cpu_supports("avx2") && !(off && *off && std::strcmp(off, "0") != 0);
  }();
  return yes;
}
#endif
#else
inline unsigned hit_any4(const RayPre& r, int, const float* const p[4]) {
  unsigned bits = 0;
  for (int j = 0; j < 4; ++j) bits |= (unsigned)hit_any(r, p[j]) << j;
  return bits;
}
#endif

}  // namespace sdprt
