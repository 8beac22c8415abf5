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

// The test's arithmetic on lanes, once for both widths: V is __m128 or __m256, whose operators
// (GCC's vector extensions) round and compare as mulps, subps, addps and cmpps do, false on NaN,
// and a < b ? a : b is minps, that is min_, exactly. col: the nine corner floats of each lane's
// triangle (lane j of col[i] is p[j][i]); r: the ray, its floats put on every lane (as x - 0, which
// is x exactly, -0 included). Out: the lanes hit, and those on an edge in float (for hit_any to
// decide). Always inlined, so that it is compiled for its caller's instruction set (hit_any8's AVX2).
template <class V, class M, int KX, int KY, int KZ>
__attribute__((always_inline)) inline void woop_lanes(const V* col, const RayPre& r, M* hit_out, M* edge_out) {
  const V zero = V{};
  const V ox = r.ox - zero, oy = r.oy - zero, oz = r.oz - zero, sx = r.sx - zero, sy = r.sy - zero;
  const V sz = r.sz - zero, tmax = r.tmax - zero;
  const V Akz = col[KZ] - oz, Bkz = col[3 + KZ] - oz, Ckz = col[6 + KZ] - oz;
  const V Ax = (col[KX] - ox) - sx * Akz, Ay = (col[KY] - oy) - sy * Akz;
  const V Bx = (col[3 + KX] - ox) - sx * Bkz, By = (col[3 + KY] - oy) - sy * Bkz;
  const V Cx = (col[6 + KX] - ox) - sx * Ckz, Cy = (col[6 + KY] - oy) - sy * Ckz;
  const V U = Cx * By - Cy * Bx, Vv = Ax * Cy - Ay * Cx, W = Bx * Ay - By * Ax;
  *edge_out = (U == zero) | (Vv == zero) | (W == zero);
  const V mn0 = U < Vv ? U : Vv, mn = mn0 < W ? mn0 : W;  // min_(min_(U, V), W)
  const V mx0 = U > Vv ? U : Vv, mx = mx0 > W ? mx0 : W;  // max_(max_(U, V), W)
  const M mixed = (mn < zero) & (mx > zero);
  const V det = (U + Vv) + W;
  const V T = (U * (sz * Akz) + Vv * (sz * Bkz)) + W * (sz * Ckz);
  const V far = tmax * det;
  // det > 0: T > 0 and not T > tmax det; otherwise (det < 0, or NaN as in hit_any's else): T < 0
  // and not T < tmax det
  const M pos = det > zero;
  const M hit = (pos & (T > zero) & ~(T > far)) | (~pos & (T < zero) & ~(T < far));
  *hit_out = hit & ~(mixed | (det == zero));
}

// The lanes on an edge in float, decided in double by hit_any (rare).
inline unsigned decide_edges(unsigned bits, unsigned edge, const RayPre& r, const float* const* p, int n) {
  if (!edge) return bits;
  bits &= ~edge;
  for (int j = 0; j < n; ++j)
    if ((edge >> j) & 1u) bits |= (unsigned)hit_any(r, p[j]) << j;
  return bits;
}

template <int KX, int KY, int KZ>
inline unsigned hit_any4_axes(const RayPre& r, const float* const p[4]) {
  // the four triangles' nine floats, transposed: lane j of c[i] is p[j][i]
  __m128 c0 = _mm_loadu_ps(p[0]), c1 = _mm_loadu_ps(p[1]), c2 = _mm_loadu_ps(p[2]), c3 = _mm_loadu_ps(p[3]);
  _MM_TRANSPOSE4_PS(c0, c1, c2, c3);  // a.x, a.y, a.z, b.x
  __m128 c4 = _mm_loadu_ps(p[0] + 4), c5 = _mm_loadu_ps(p[1] + 4), c6 = _mm_loadu_ps(p[2] + 4),
         c7 = _mm_loadu_ps(p[3] + 4);
  _MM_TRANSPOSE4_PS(c4, c5, c6, c7);  // b.y, b.z, c.x, c.y
  const __m128 col[9] = {c0, c1, c2, c3, c4, c5, c6, c7, _mm_setr_ps(p[0][8], p[1][8], p[2][8], p[3][8])};
  __v4si hit, edge;
  woop_lanes<__m128, __v4si, KX, KY, KZ>(col, r, &hit, &edge);
  return decide_edges((unsigned)_mm_movemask_ps((__m128)hit), (unsigned)_mm_movemask_ps((__m128)edge), r, p, 4);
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

// Eight at a time with AVX2 (where the processor has it, cpu_has_avx2): hit_any4_axes's
// arithmetic (woop_lanes) on eight lanes.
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
  __v8si hit, edge;
  woop_lanes<__m256, __v8si, KX, KY, KZ>(col, r, &hit, &edge);
  return decide_edges((unsigned)_mm256_movemask_ps((__m256)hit), (unsigned)_mm256_movemask_ps((__m256)edge), r, p, 8);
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
