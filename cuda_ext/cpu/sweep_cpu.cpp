#include "sweep_cpu.h"
#include "threads_cpu.h"

#include "hit4_cpu.h"
#include "memory_cpu.h"
#include "order_cpu.h"

#include <omp.h>

#if defined(__SSE2__)
#include <emmintrin.h>
#include <xmmintrin.h>
#endif

#include <sdprt/bits.h>
#include <sdprt/sweep.h>
#include <sdprt/trace.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <new>
#include <type_traits>
#include <stdexcept>

namespace sdprt {

namespace {

// c ? a : b without a jump (a cmov on x86-64, masks elsewhere): GCC compiles the plain ternaries
// of the 2 x 2 fast path as jumps on whether the triangle spans a second column or row, a coin
// toss the predictor loses (14.5M mispredicted branches in the bunny's binning, by cachegrind's
// model; the run ~10% slower).
inline size_t pick(uint32_t c, size_t a, size_t b) {
#if defined(__x86_64__) && defined(__GNUC__)
  __asm__("test %1, %1\n\tcmovnz %2, %0" : "+r"(b) : "r"(c), "r"(a) : "cc");  // one cmov
  return b;
#else
  const size_t m = (size_t)0 - (size_t)c;
  return (a & m) | (b & ~m);
#endif
}

int depth_class(const SweepFrame& f) { return 2 * f.ray.kz + (f.sign < 0.f ? 1 : 0); }

// 2D cells per node: at most this many (the counts array of one thread), ~16 MB
constexpr int64_t kMaxCells2D = int64_t(1) << 22;
// spare heads past the cells' ends (see the scatter)
constexpr int kSpareHeads = 12;

constexpr float kSub = 16.f;
constexpr int64_t kMaxCellsAxis = 4095;  // kSub * cells fits 16 bits

// A triangle in a cell's list, with what a ray checks before the ray test, in 8 bytes so that a
// cell's list is read in one sweep of memory and the lists of a node take half the lines they did
// in 16 (writing them was the binning's largest part; 16 -> 8 bytes of the same writes cut it by
// a fifth): in w, the depth key quantized (a cell's list is sorted by it, far side first, and a ray
// stops at the first triangle wholly behind it) above the box cut to the cell, 4 bits a side.
// Bunny, t = 21, one thread: the run 981-1075 -> 822-902 ms (4 alternating pairs), although the
// coarser depth key lets ~1.4 more triangles a ray through to the test (21.2M -> 27.2M tests; 16
// bits of depth, with 28 of triangle, let 25.3M through and were no faster).
// An entry is tri | w << 32, w = depth << 20 | the box's lanes, 5 bits each: x0, y0, 15 - x1,
// 15 - y1 (in 1/16 cell, within the cell).
using Entry = uint64_t;

// The depth key in 12 bits, rounded down: monotone (a float difference and product round
// monotonically, as do the clamp and the truncation), so a list sorted by the key is sorted by
// this, and q(hmax) < q(H) implies hmax < H: a ray that stops there stops no earlier than it did
// on the float key (it may test a few triangles of equal q more, which the exact test rejects).
constexpr int kDepthShift = 20;
struct DepthQ {
  float lo = 0.f, scale = 0.f;
  uint32_t operator()(float h) const {
    return (uint32_t)(int32_t)min_(4095.f, max_(0.f, (h - lo) * scale)) << kDepthShift;
  }
};

// The box test of a query against an entry, all four sides in one subtraction: lane j of the
// query (qx, qy, 15 - qx, 15 - qy, each 0..15) with its guard bit 16 set, less lane j of the
// entry (0..15), keeps the guard iff the query's lane is at least the entry's; no lane borrows.
constexpr uint32_t kBoxGuards = 0x84210u, kBoxMask = 0xFFFFFu;
inline uint32_t box_lanes(uint32_t a, uint32_t b, uint32_t c, uint32_t d) { return a | b << 5 | c << 10 | d << 15; }
inline uint32_t box_holds(uint32_t query, uint32_t w) { return ((query - (w & kBoxMask)) & kBoxGuards) == kBoxGuards; }

// A triangle as the first pass of a node leaves it, far side first, with all that the count and
// the scatter need and nothing they must derive again: its cells (the first, c00 = cy0 nx + cx0,
// and how many more across and down) and its entries' upper word where a cell is both its first
// and its last (the depth key above the lanes). The box is the padded 2D box in fixed point, 1/16
// of a cell (kSub), rounded down at both ends; the query rounds its origin the same way, and floor
// is monotone, so the prefilter never drops a triangle whose padded box holds the origin.
struct TriBox {
  uint32_t tri;
  uint32_t w;      // depth_q(hmax) | box_lanes(xl, yl, xh, yh)
  uint32_t c00;    // cy0 * nx + cx0
  int16_t dx, dy;  // cx1 - cx0, cy1 - cy0
};
static_assert(sizeof(TriBox) == 16, "boxes4 writes a TriBox as four 32-bit lanes");

// What the box pass needs of the node's 2D grid to place a box in it.
struct GridPlace {
  int32_t nx, nx1, ny1;  // cells across; the last column and row
  DepthQ depth_q;
};

// The record of a box given in 1/16 cell (x0, x1, y0, y1: floor(kSub u), at most 65535): its cells
// are floor(u) = floor(16 u) / 16 (u < 4096 cells), the last ones clamped to the grid, and its
// lanes the box cut to a cell where it starts and ends there. boxes4 computes the same integers on
// four lanes.
inline TriBox place_box(uint32_t tri, float hmax, uint32_t x0, uint32_t x1, uint32_t y0, uint32_t y1,
                        const GridPlace& g) {
  const int32_t cx0 = (int32_t)(x0 >> 4), cy0 = (int32_t)(y0 >> 4);
  const int32_t cx1 = min_(g.nx1, (int32_t)(x1 >> 4)), cy1 = min_(g.ny1, (int32_t)(y1 >> 4));
  const uint32_t xl = x0 & 15u, yl = y0 & 15u;
  const uint32_t xh = 15u - min_<uint32_t>(15u, x1 - ((uint32_t)cx1 << 4));
  const uint32_t yh = 15u - min_<uint32_t>(15u, y1 - ((uint32_t)cy1 << 4));
  TriBox r;
  r.tri = tri;
  r.w = g.depth_q(hmax) | box_lanes(xl, yl, xh, yh);
  r.c00 = (uint32_t)(cy0 * g.nx + cx0);
  r.dx = (int16_t)(cx1 - cx0);
  r.dy = (int16_t)(cy1 - cy0);
  return r;
}

// The records of the triangles i < n of one class of nodes, far side first, whose corners come in
// that class's permuted coordinates (p[kx], p[ky], p[kz]) as nine arrays (corner-major): read in
// one stream, without a gather per corner. The projection is sweep_project's, the same floats; the
// box is truncated to 1/16 cell (truncating non-negative values is floor, without a libm call) and
// placed by place_box.
struct BoxJob {
  const float* const* C;  // C[3 j + a]: coordinate a (x, y, z permuted) of corner j, per triangle
  const int32_t* id;
  int64_t n;
  float sx, sy, sign, x0, y0, inv;
  float padc;
  GridPlace g;
  TriBox* rec;
  float* hmin;  // per triangle id, or nullptr (only with max_distance)
  float* hmax;  // the same
};

#if defined(__SSE2__)
// The box pass on lanes, once for four (SSE2) and eight (AVX2): F is __m128 or __m256 and I the
// integer vector of its width, whose operators (GCC's vector extensions) are the instructions of
// the loop in boxes(): mulps and subps round as the scalar ops do, a < b ? a : b is minps, that is
// min_, exactly (a > b ? a : b is maxps), and the conversion of these non-negative values is the
// same cvttps truncation; then place_box's integers (c00 = cy0 nx + cx0 with cx0, nx < 4096). In:
// the nine corner coordinates of each lane's triangle; out: each lane's w, c00 and dx | dy << 16.
// Always inlined, so that it is compiled for its caller's instruction set (boxes8's AVX2), as
// hit4_cpu.h's woop_lanes is. (The compiler does not vectorize the plain loop: with trapping math
// it may not turn the selects into minps.)
// v, which the optimizer cannot see through: with a literal bound (0, 65535, 4095) GCC compiles
// the selects on lanes as a compare and a blend, not as minps and maxps (the box pass ~10% slower)
inline float opaque(float v) {
  __asm__("" : "+x"(v));
  return v;
}

template <class F, class I>
__attribute__((always_inline)) inline void box_lanes_of(const F* c, const BoxJob& b, I* w, I* c00, I* dxy) {
  const F zero = F{};
  const I izero = I{};
  const F sx = b.sx - zero, sy = b.sy - zero, sg = b.sign - zero, x0 = b.x0 - zero, y0 = b.y0 - zero;
  const F inv = b.inv - zero, pad = b.padc - zero, sub = kSub - zero;
  const F lo = opaque(0.f) - zero, top = opaque(65535.f) - zero, dtop = opaque(4095.f) - zero;
  const F dlo = b.g.depth_q.lo - zero, dscale = b.g.depth_q.scale - zero;
  const I nx = b.g.nx + izero, nx1 = b.g.nx1 + izero, ny1 = b.g.ny1 + izero, f15 = 15 + izero;
  const F AX = ((c[0] - sx * c[2]) - x0) * inv, AY = ((c[1] - sy * c[2]) - y0) * inv;
  const F BX = ((c[3] - sx * c[5]) - x0) * inv, BY = ((c[4] - sy * c[5]) - y0) * inv;
  const F CX = ((c[6] - sx * c[8]) - x0) * inv, CY = ((c[7] - sy * c[8]) - y0) * inv;
  const F mnx0 = AX < BX ? AX : BX, mnx = mnx0 < CX ? mnx0 : CX, mxx0 = AX > BX ? AX : BX, mxx = mxx0 > CX ? mxx0 : CX;
  const F mny0 = AY < BY ? AY : BY, mny = mny0 < CY ? mny0 : CY, mxy0 = AY > BY ? AY : BY, mxy = mxy0 > CY ? mxy0 : CY;
  const F u0 = mnx - pad, u1 = mxx + pad, v0 = mny - pad, v1 = mxy + pad;
  // max_(0, .), then min_(65535, . * kSub), truncated: q16 of boxes()
  const F qx0 = (lo > u0 ? lo : u0) * sub, qx1 = (lo > u1 ? lo : u1) * sub;
  const F qy0 = (lo > v0 ? lo : v0) * sub, qy1 = (lo > v1 ? lo : v1) * sub;
  const I X0 = __builtin_convertvector(top < qx0 ? top : qx0, I), X1 = __builtin_convertvector(top < qx1 ? top : qx1, I);
  const I Y0 = __builtin_convertvector(top < qy0 ? top : qy0, I), Y1 = __builtin_convertvector(top < qy1 ? top : qy1, I);
  const F ha = sg * c[2], hb = sg * c[5], hc = sg * c[8];
  const F h0 = ha > hb ? ha : hb, h = h0 > hc ? h0 : hc;
  const F dh = (h - dlo) * dscale, dh0 = lo > dh ? lo : dh;
  const I dq = __builtin_convertvector(dtop < dh0 ? dtop : dh0, I) << kDepthShift;
  const I cx0 = X0 >> 4, cy0 = Y0 >> 4, X1c = X1 >> 4, Y1c = Y1 >> 4;
  const I cx1 = nx1 < X1c ? nx1 : X1c, cy1 = ny1 < Y1c ? ny1 : Y1c;
  const I xr = X1 - (cx1 << 4), yr = Y1 - (cy1 << 4);
  const I xh = f15 - (f15 < xr ? f15 : xr), yh = f15 - (f15 < yr ? f15 : yr);
  *w = dq | ((X0 & f15) | ((Y0 & f15) << 5) | (xh << 10) | (yh << 15));
  *c00 = cy0 * nx + cx0;
  *dxy = ((cx1 - cx0) & 0xFFFF) | ((cy1 - cy0) << 16);
}

// Four triangles at a time. Placed here once, not unpacked from 16-bit corners in the count and
// again in the scatter: spot, one thread, 21% fewer instructions in the sweep's own code
// (cachegrind), its binning 25 -> 23-24 ms (most of the scatter's time was a chain through memory:
// see its spare heads). Returns how many triangles it did.
int64_t boxes4(const BoxJob& b) {
  const int64_t n4 = b.n & ~int64_t(3);
  // a copy whose fields the stores to b.rec cannot alias: its constants stay out of the loop
  const BoxJob job = b;
  for (int64_t i = 0; i < n4; i += 4) {
    __m128 col[9];
    for (int j = 0; j < 9; ++j) col[j] = _mm_loadu_ps(b.C[j] + i);
    __v4si w, c00, dxy;
    box_lanes_of<__m128, __v4si>(col, job, &w, &c00, &dxy);
    __m128 e0 = _mm_castsi128_ps(_mm_loadu_si128((const __m128i*)(b.id + i)));
    __m128 e1 = (__m128)w, e2 = (__m128)c00, e3 = (__m128)dxy;
    _MM_TRANSPOSE4_PS(e0, e1, e2, e3);  // four TriBox records: tri, w, c00, dx | dy << 16
    float* rec = (float*)(b.rec + i);
    _mm_storeu_ps(rec, e0);
    _mm_storeu_ps(rec + 4, e1);
    _mm_storeu_ps(rec + 8, e2);
    _mm_storeu_ps(rec + 12, e3);
  }
  return n4;
}
#else
int64_t boxes4(const BoxJob&) { return 0; }
#endif

#if defined(SDPRT_HIT8)
// Eight at a time with AVX2 (where the processor has it, cpu_has_avx2). Spot, one thread: the box
// pass 6.2 -> 3.1 ms a bake (an eight-wide pass that left the cells to the count and scatter had
// gained only a few percent).
__attribute__((target("avx2"))) int64_t boxes8(const BoxJob& b) {
  const int64_t n8 = b.n & ~int64_t(7);
  const BoxJob job = b;  // as in boxes4
  for (int64_t i = 0; i < n8; i += 8) {
    __m256 col[9];
    for (int j = 0; j < 9; ++j) col[j] = _mm256_loadu_ps(b.C[j] + i);
    __v8si w, c00, dxy;
    box_lanes_of<__m256, __v8si>(col, job, &w, &c00, &dxy);
    const __m256 e0 = _mm256_castsi256_ps(_mm256_loadu_si256((const __m256i*)(b.id + i)));
    const __m256 e1 = (__m256)w, e2 = (__m256)c00, e3 = (__m256)dxy;
    // a 4 x 4 transpose in each 128-bit half: record j of the half in r[j]
    const __m256 t0 = _mm256_unpacklo_ps(e0, e1), t1 = _mm256_unpacklo_ps(e2, e3);
    const __m256 t2 = _mm256_unpackhi_ps(e0, e1), t3 = _mm256_unpackhi_ps(e2, e3);
    const __m256 r0 = _mm256_shuffle_ps(t0, t1, 0x44), r1 = _mm256_shuffle_ps(t0, t1, 0xEE);
    const __m256 r2 = _mm256_shuffle_ps(t2, t3, 0x44), r3 = _mm256_shuffle_ps(t2, t3, 0xEE);
    float* rec = (float*)(b.rec + i);
    _mm256_storeu_ps(rec, _mm256_permute2f128_ps(r0, r1, 0x20));       // records i, i + 1
    _mm256_storeu_ps(rec + 8, _mm256_permute2f128_ps(r2, r3, 0x20));   // i + 2, i + 3
    _mm256_storeu_ps(rec + 16, _mm256_permute2f128_ps(r0, r1, 0x31));  // i + 4, i + 5
    _mm256_storeu_ps(rec + 24, _mm256_permute2f128_ps(r2, r3, 0x31));  // i + 6, i + 7
  }
  return n8;
}
#endif

// SDPRT_SCALAR_BOXES set (to anything but 0) places every box by the loop below, place_box, as a
// build without SSE2 does: how the tests check that boxes8 and boxes4 write the same records.
bool scalar_boxes() {
  static const bool yes = [] {
    const char* on = std::getenv("SDPRT_SCALAR_BOXES");
    return on && *on && std::strcmp(on, "0") != 0;
  }();
  return yes;
}

void boxes(const BoxJob& b) {
  const float* ax = b.C[0]; const float* ay = b.C[1]; const float* az = b.C[2];
  const float* bx = b.C[3]; const float* by = b.C[4]; const float* bz = b.C[5];
  const float* cx = b.C[6]; const float* cy = b.C[7]; const float* cz = b.C[8];
  auto q16 = [](float u) { return (uint32_t)(int32_t)min_(65535.f, u * kSub); };
  int64_t i0 = 0;
  if (!scalar_boxes()) {
#if defined(SDPRT_HIT8)
    i0 = cpu_has_avx2() ? boxes8(b) : boxes4(b);
#else
    i0 = boxes4(b);
#endif
  }
  for (int64_t i = i0; i < b.n; ++i) {
    const float AX = ((ax[i] - b.sx * az[i]) - b.x0) * b.inv, AY = ((ay[i] - b.sy * az[i]) - b.y0) * b.inv;
    const float BX = ((bx[i] - b.sx * bz[i]) - b.x0) * b.inv, BY = ((by[i] - b.sy * bz[i]) - b.y0) * b.inv;
    const float CX = ((cx[i] - b.sx * cz[i]) - b.x0) * b.inv, CY = ((cy[i] - b.sy * cz[i]) - b.y0) * b.inv;
    const float u0 = max_(0.f, min_(min_(AX, BX), CX) - b.padc);
    const float u1 = max_(0.f, max_(max_(AX, BX), CX) + b.padc);
    const float v0 = max_(0.f, min_(min_(AY, BY), CY) - b.padc);
    const float v1 = max_(0.f, max_(max_(AY, BY), CY) + b.padc);
    const float h = max_(max_(b.sign * az[i], b.sign * bz[i]), b.sign * cz[i]);
    b.rec[i] = place_box((uint32_t)b.id[i], h, q16(u0), q16(u1), q16(v0), q16(v1), b.g);
  }
  if (b.hmin)
    for (int64_t i = 0; i < b.n; ++i) {
      b.hmin[b.id[i]] = min_(min_(b.sign * az[i], b.sign * bz[i]), b.sign * cz[i]);
      b.hmax[b.id[i]] = max_(max_(b.sign * az[i], b.sign * bz[i]), b.sign * cz[i]);
    }
}

}  // namespace

#if defined(SDPRT_HIT8)
// For compressing L lanes by a mask: the indices of the set bits, lowest first.
template <class T, int L>
struct CompressLut {
  alignas(32) T idx[1 << L][L];
  constexpr CompressLut() : idx() {
    for (int m = 0; m < (1 << L); ++m) {
      int k = 0;
      for (int j = 0; j < L; ++j)
        if ((m >> j) & 1) idx[m][k++] = j;
    }
  }
};
constexpr CompressLut<int32_t, 8> kCompress{};     // eight 32-bit lanes (list entries)
constexpr CompressLut<int64_t, 4> kCompress4_64{};  // four 64-bit lanes (receiver indices)

// The scan of a ray's list (the loop in run()), eight entries at a time with AVX2 and without
// max_distance: the same candidates in the same order, appended to cand from 0; returns how many
// (at most 64, leaving room for a block) and leaves e at the first entry not read: e1 once an
// entry wholly behind the origin is met (the lists are sorted by the depth key, so the rest are
// too) or the list is read, else where cand is full, for run()'s loop to go on from. A ray reads
// 27-49 entries (spot, bunny, buddha-100k). The last 1-7 are a masked block below: taken in
// run()'s loop, a branch each, they had cost buddha's whole bake 3-7%. (One loop for both, the
// mask on every block, was no faster and spot ~1% slower.)
__attribute__((target("avx2,popcnt"))) int scan_list_avx2(const Entry* L, uint32_t& e_io, uint32_t e1, uint32_t qbox,
                                                          uint32_t qdepth, uint32_t* cand) {
  // the position in a local: through the reference, which the stores to cand may alias, each
  // block stored it and loaded it back, a chain through memory from block to block
  uint32_t e = e_io;
  const __m256i flip = _mm256_set1_epi32(INT32_MIN);  // unsigned order by the signed compare
  const __m256i qd = _mm256_set1_epi32((int32_t)(qdepth ^ 0x80000000u));
  const __m256i qb = _mm256_set1_epi32((int32_t)qbox), m20 = _mm256_set1_epi32((int32_t)kBoxMask);
  const __m256i g = _mm256_set1_epi32((int32_t)kBoxGuards);
  const __m256i split = _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7);  // an entry is tri, w
  int nc = 0;
  while (e + 8 <= e1 && nc <= 56) {
    const __m256i a = _mm256_permutevar8x32_epi32(_mm256_loadu_si256((const __m256i*)(L + e)), split);
    const __m256i b = _mm256_permutevar8x32_epi32(_mm256_loadu_si256((const __m256i*)(L + e + 4)), split);
    const __m256i tris = _mm256_permute2x128_si256(a, b, 0x20), w = _mm256_permute2x128_si256(a, b, 0x31);
    const __m256i behind = _mm256_cmpgt_epi32(qd, _mm256_xor_si256(w, flip));  // w < qdepth
    const __m256i in = _mm256_cmpeq_epi32(_mm256_and_si256(_mm256_sub_epi32(qb, _mm256_and_si256(w, m20)), g), g);
    const unsigned keep = (unsigned)_mm256_movemask_ps(_mm256_castsi256_ps(_mm256_andnot_si256(behind, in)));
    const __m256i idx = _mm256_load_si256((const __m256i*)kCompress.idx[keep]);
    _mm256_storeu_si256((__m256i*)(cand + nc), _mm256_permutevar8x32_epi32(tris, idx));
    nc += __builtin_popcount(keep);
    if (_mm256_movemask_ps(_mm256_castsi256_ps(behind))) {
      e_io = e1;
      return nc;
    }
    e += 8;
  }
  if (e < e1 && nc <= 56) {
    // the last 1-7 entries, eight read (the list array has room past its end) and the lanes past
    // e1 masked off: no per-entry branch in run()'s loop
    const __m256i a = _mm256_permutevar8x32_epi32(_mm256_loadu_si256((const __m256i*)(L + e)), split);
    const __m256i b = _mm256_permutevar8x32_epi32(_mm256_loadu_si256((const __m256i*)(L + e + 4)), split);
    const __m256i tris = _mm256_permute2x128_si256(a, b, 0x20), w = _mm256_permute2x128_si256(a, b, 0x31);
    const unsigned valid = (1u << (e1 - e)) - 1u;
    const __m256i behind = _mm256_cmpgt_epi32(qd, _mm256_xor_si256(w, flip));
    const __m256i in = _mm256_cmpeq_epi32(_mm256_and_si256(_mm256_sub_epi32(qb, _mm256_and_si256(w, m20)), g), g);
    const unsigned keep = (unsigned)_mm256_movemask_ps(_mm256_castsi256_ps(_mm256_andnot_si256(behind, in))) & valid;
    const __m256i idx = _mm256_load_si256((const __m256i*)kCompress.idx[keep]);
    _mm256_storeu_si256((__m256i*)(cand + nc), _mm256_permutevar8x32_epi32(tris, idx));
    nc += __builtin_popcount(keep);
    e = e1;
  }
  e_io = e;
  return nc;
}
#endif

namespace {

constexpr size_t kBoxVerts = 32;

// A node's 2D bounds and depth range over every vertex, from the boxes of 32 vertices: the
// projection is linear and its float ops round monotonically, so a box's corner values bound its
// vertices' sweep_project exactly, at a 32nd of the projections.
void box_bounds(const SweepFrame& f, const std::vector<float>& boxes, float& xlo, float& xhi, float& ylo, float& yhi,
                float& hlo, float& hhi) {
  const int kx = f.ray.kx, ky = f.ray.ky, kz = f.ray.kz;
  for (size_t b = 0; b < boxes.size(); b += 6) {
    const float* lo = boxes.data() + b;
    const float* hi = lo + 3;
    const float xa = f.ray.sx * lo[kz], xb = f.ray.sx * hi[kz];
    const float ya = f.ray.sy * lo[kz], yb = f.ray.sy * hi[kz];
    xlo = min_(xlo, lo[kx] - max_(xa, xb));
    xhi = max_(xhi, hi[kx] - min_(xa, xb));
    ylo = min_(ylo, lo[ky] - max_(ya, yb));
    yhi = max_(yhi, hi[ky] - min_(ya, yb));
    const float ha = f.sign * lo[kz], hb = f.sign * hi[kz];
    hlo = min_(hlo, min_(ha, hb));
    hhi = max_(hhi, max_(ha, hb));
  }
}

#if defined(SDPRT_HIT8)
// The receivers i < n in front of node d (in_front's products and sums, four at a time: the same
// doubles), listed in out (room for n + 3); returns how many.
__attribute__((target("avx2,popcnt"))) int64_t front_list_avx2(const double* nrm, int64_t n, const double* d,
                                                               int64_t* out) {
  const double* nx = nrm;
  const double* ny = nrm + n;
  const double* nz = nrm + 2 * n;
  const __m256d d0 = _mm256_set1_pd(d[0]), d1 = _mm256_set1_pd(d[1]), d2 = _mm256_set1_pd(d[2]);
  int64_t c = 0, i = 0;
  for (; i + 4 <= n; i += 4) {
    const __m256d a = _mm256_mul_pd(_mm256_loadu_pd(nx + i), d0);
    const __m256d b = _mm256_mul_pd(_mm256_loadu_pd(ny + i), d1);
    const __m256d e = _mm256_mul_pd(_mm256_loadu_pd(nz + i), d2);
    const __m256d sum = _mm256_add_pd(_mm256_add_pd(a, b), e);
    const unsigned m = (unsigned)_mm256_movemask_pd(_mm256_cmp_pd(sum, _mm256_setzero_pd(), _CMP_GT_OQ));
    const __m256i idx = _mm256_add_epi64(_mm256_set1_epi64x(i), _mm256_load_si256((const __m256i*)kCompress4_64.idx[m]));
    _mm256_storeu_si256((__m256i*)(out + c), idx);
    c += __builtin_popcount(m);
  }
  for (; i < n; ++i) {
    const double ni[3] = {nx[i], ny[i], nz[i]};
    out[c] = i;
    c += in_front(ni, d);
  }
  return c;
}
#endif

int64_t front_list(const double* nrm, int64_t n, const double* d, int64_t* out) {
#if defined(SDPRT_HIT8)
  if (cpu_has_avx2()) return front_list_avx2(nrm, n, d, out);
#endif
  int64_t c = 0;
  for (int64_t i = 0; i < n; ++i) {
    const double ni[3] = {nrm[i], nrm[n + i], nrm[2 * n + i]};
    out[c] = i;  // listed without branching on each
    c += in_front(ni, d);
  }
  return c;
}

}  // namespace

// What one thread reuses from node to node.
struct SweepScratch {
  std::vector<int64_t> front;  // receivers in front of the node
  std::vector<TriBox> rec;     // per triangle, far side first: its depth key and box
  std::vector<float> hmin, hmax;  // per triangle (only with max_distance)
  std::vector<uint32_t> start;
  std::vector<Entry> entries;
};

HostSweep::HostSweep(const float* vertices, int64_t n_vertices, const int32_t* faces, int64_t n_faces,
                     const Receivers& in, float cell, int threads) {
  faces_.assign(faces, faces + 3 * n_faces);
  // only the vertices the faces use: each node projects them, and their box is its 2D grid's (a
  // dynamic scene's rays between objects pass all the vertices and the other objects' faces)
  {
    std::vector<int32_t> remap(n_vertices, -1);
    int32_t used = 0;
    for (int32_t& v : faces_) {
      if (remap[v] < 0) remap[v] = used++;
      v = remap[v];
    }
    verts_.resize(3 * (size_t)used);
    for (int64_t v = 0; v < n_vertices; ++v)
      if (remap[v] >= 0)
        for (int a = 0; a < 3; ++a) verts_[3 * (size_t)remap[v] + a] = vertices[3 * v + a];
  }
  tri_.resize(9 * (size_t)n_faces);
  n_recv_ = in.count;
  n_dirs_ = in.n_dirs;
  tmax_ = in.tmax;
  const int nt = thread_count(threads);
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t t = 0; t < n_faces; ++t)
    for (int c = 0; c < 3; ++c)
      for (int a = 0; a < 3; ++a) tri_[9 * t + 3 * c + a] = verts_[3 * (size_t)faces_[3 * t + c] + a];
  if (in.order) order_.assign(in.order, in.order + n_recv_);
  else {
    order_.resize(n_recv_);
    for (int64_t r = 0; r < n_recv_; ++r) order_[r] = r;
  }
  // origins and normals stored in the order the receivers are processed: the rays read them
  // one after another
  origins_.resize(3 * (size_t)n_recv_);
  nrm_.resize(3 * (size_t)n_recv_);
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t i = 0; i < n_recv_; ++i) {
    const int64_t r = order_[i];
    const V3 o = receiver_origin(in.pos + 3 * r, in.nrm + 3 * r, in.scale);
    origins_[3 * i] = o.x;
    origins_[3 * i + 1] = o.y;
    origins_[3 * i + 2] = o.z;
    for (int a = 0; a < 3; ++a) nrm_[(size_t)a * n_recv_ + i] = in.nrm[3 * r + a];
  }
  dirs_.assign(in.dirs, in.dirs + 3 * n_dirs_);
  row_words_ = (n_recv_ + 31) / 32;
  rows_.assign((size_t)n_dirs_ * row_words_, 0u);
  // the mask, node-major and in processing order like the rows: a node reads one row of it
  if (in.mask) {
    const int W = words_per_vertex(n_dirs_);
    mask_rows_.assign((size_t)n_dirs_ * row_words_, 0u);
#pragma omp parallel for num_threads(nt) schedule(static)
    for (int k = 0; k < n_dirs_; ++k) {  // one writer per row
      uint32_t* row = mask_rows_.data() + (size_t)k * row_words_;
      for (int64_t i = 0; i < n_recv_; ++i)
        row[i >> 5] |= (uint32_t)get_bit(in.mask + (size_t)order_[i] * W, k) << (i & 31);
    }
  }
  vert_boxes_.clear();
  for (size_t v0 = 0; v0 < verts_.size() / 3; v0 += kBoxVerts) {
    float lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
    for (size_t v = v0; v < min_(v0 + kBoxVerts, verts_.size() / 3); ++v)
      for (int a = 0; a < 3; ++a) {
        lo[a] = min_(lo[a], verts_[3 * v + a]);
        hi[a] = max_(hi[a], verts_[3 * v + a]);
      }
    vert_boxes_.insert(vert_boxes_.end(), {lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]});
  }
  // the largest coordinate magnitude, for the part of the padding that follows float precision
  for (float v : verts_) max_coord_ = max_(max_coord_, absf(v));
  for (float v : origins_) max_coord_ = max_(max_coord_, absf(v));
  // The per-node binning grows as the cells shrink (a triangle in ~3.4 cells at one mean edge,
  // ~2.4 at 1.5), a ray's scan as they grow. Where the lists are scanned eight entries at a time
  // (AVX2) the balance sits at 1.5 edges: bunny, one thread, 8 interleaved rounds, best run 951 ms
  // at 1.0, 834 at 1.5, 866 at 2.0; buddha-100k 1578, 1442, 1490. One at a time, at ~1 edge.
#if defined(SDPRT_HIT8)
  const double edges = cpu_has_avx2() ? 1.5 : 1.0;
#else
  const double edges = 1.0;
#endif
  cell_ = cell > 0 ? cell : (float)(edges * mean_edge_length(tri_.data(), n_faces));
  if (!(cell_ > 0) || !std::isfinite(cell_)) cell_ = 1.f;
  // the triangles far side first for each class of nodes (kz, sign of d[kz]): H = sign * p[kz];
  // their corners in the class's permuted coordinates (make_ray's kx, ky, kz), corner-major
  depth_corners_.reset(new float[54 * (size_t)n_faces]);
  depth_ids_.reset(new int32_t[6 * (size_t)n_faces]);
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int c = 0; c < 6; ++c) {
    const int kz = c >> 1;
    const float sign = (c & 1) ? -1.f : 1.f;
    // the class's axes as make_ray picks them, for the direction sign * e_kz (as for all its nodes)
    const SweepFrame fr = make_sweep_frame(V3{kz == 0 ? sign : 0.f, kz == 1 ? sign : 0.f, kz == 2 ? sign : 0.f}, INFINITY);
    const int perm[3] = {fr.ray.kx, fr.ray.ky, fr.ray.kz};
    std::vector<float> key(n_faces);
    for (int64_t t = 0; t < n_faces; ++t) {
      const float* p = tri_.data() + 9 * t;
      key[t] = max_(max_(sign * p[kz], sign * p[3 + kz]), sign * p[6 + kz]);
    }
    std::vector<int32_t> o(n_faces);
    order_descending(key.data(), n_faces, o.data());
    int32_t* ids = depth_ids_.get() + (size_t)c * n_faces;
    float* C = depth_corners_.get() + 9 * (size_t)c * n_faces;
    for (int64_t i = 0; i < n_faces; ++i) {
      const int32_t t = o[i];
      ids[i] = t;
      for (int j = 0; j < 3; ++j)
        for (int a = 0; a < 3; ++a) C[(size_t)(3 * j + a) * n_faces + i] = tri_[9 * (size_t)t + 3 * j + perm[a]];
    }
  }
}

TraceStats HostSweep::run(int k0, int k1, int threads) {
  if (k0 < 0 || k1 > n_dirs_ || k0 > k1) throw std::invalid_argument("node range out of bounds");
  const int64_t nf = (int64_t)faces_.size() / 3;
  const bool bounded = tmax_ < INFINITY;
  const float M = max_coord_;
  TraceStats total;
  int64_t entries_total = 0;
  double bin_total = 0.0;
  const int nt = thread_count(threads);
  while ((int)scratch_.size() < nt) scratch_.push_back(std::make_shared<SweepScratch>());
  // an exception cannot leave the parallel region: what went wrong is noted, and thrown after it
  std::atomic<bool> too_many{false}, out_of_memory{false}, overflow{false};
  std::string memory_why;  // a node's lists refused for want of memory (memory_cpu.h)
  const uint64_t avail = memory_available();  // here: it throws on a bad SDPRT_MEMORY_LIMIT
#pragma omp parallel num_threads(nt)
  {
    // kept from call to call (a bake calls ~8 times, for its progress bar): allocating and
    // touching ~10 MB a thread each time cost more than a tenth of a bunny's bake
    SweepScratch& s = *scratch_[omp_get_thread_num()];
    bool ready = true;
    try {
      if (s.rec.size() != (size_t)nf || s.front.size() != (size_t)n_recv_ + 4) {
        s.rec.resize(nf);
        s.front.resize(n_recv_ + 4);
      }
      if (bounded && s.hmin.size() != (size_t)nf) {
        s.hmin.resize(nf);
        s.hmax.resize(nf);
      }
    } catch (const std::bad_alloc&) {
      out_of_memory = true;
      ready = false;  // this thread sweeps nothing
      s.front.clear();  // and the next call allocates again
    }
    TraceStats st;
    int64_t my_entries = 0;
    double my_bin = 0.0;
#pragma omp for schedule(dynamic, 1) nowait
    for (int k = k0; k < k1; ++k) try {
      // counted when the node is left, whichever way: the progress a caller polls
      struct Done {
        std::atomic<int64_t>& n;
        ~Done() { n.fetch_add(1, std::memory_order_relaxed); }
      } done{nodes_done_};
      if (!ready || cancelled_.load(std::memory_order_relaxed)) continue;
      const double tb = omp_get_wtime();
      const double* dk = dirs_.data() + 3 * k;
      const SweepFrame f = make_sweep_frame(V3{(float)dk[0], (float)dk[1], (float)dk[2]}, tmax_);
      uint32_t* row = rows_.data() + (size_t)k * row_words_;
      std::fill(row, row + row_words_, 0u);
      float xlo = INFINITY, xhi = -INFINITY, ylo = INFINITY, yhi = -INFINITY, hlo = INFINITY, hhi = -INFINITY;
      box_bounds(f, vert_boxes_, xlo, xhi, ylo, yhi, hlo, hhi);
      DepthQ depth_q;
      if (hhi > hlo) {
        depth_q.lo = hlo;
        depth_q.scale = 4095.f / (hhi - hlo);
        if (!std::isfinite(depth_q.scale)) depth_q.scale = 0.f;  // one level: still monotone
      }
      // The padding covers the difference between these projections and the test's own sheared
      // corners (a few ulps of M) by orders of magnitude, as the 3D grid's cell padding does.
      float c = cell_;
      const float pad0 = max_(c * (1.f / 64.f), M * (1.f / 65536.f));
      int64_t nx = 1, ny = 1;
      float x0 = 0.f, y0 = 0.f, inv = 1.f, pad = pad0;
      const bool any = nf > 0 && xlo <= xhi;
      bool overflows = false;
      if (any) {
        for (;;) {
          pad = max_(c * (1.f / 64.f), M * (1.f / 65536.f));
          x0 = xlo - 2 * pad;
          y0 = ylo - 2 * pad;
          inv = 1.f / c;
          // every box and query below is (p - x0) * inv of a p within [x0, xhi + 2 pad]: finite
          // where these are (near FLT_MAX the projection overflows, and NaN boxes would name no
          // cell of the grid)
          overflows = !(std::isfinite(xhi + 2 * pad - x0) && std::isfinite(yhi + 2 * pad - y0) && inv > 0.f);
          if (overflows) break;
          // in double until they are known to fit: a cell far smaller than the extent (a cell_size
          // given, or a mean edge far below the padding of large coordinates) made counts past
          // int64, and their product wrapped into a small grid
          const double fx = std::floor((double)(xhi + 2 * pad - x0) * inv) + 1;
          const double fy = std::floor((double)(yhi + 2 * pad - y0) * inv) + 1;
          if (fx <= kMaxCellsAxis && fy <= kMaxCellsAxis && fx * fy <= (double)kMaxCells2D) {
            nx = (int64_t)fx;
            ny = (int64_t)fy;
            break;
          }
          c *= 1.5f;
        }
        if (overflows) {
          overflow = true;
          continue;
        }
      }
      const int64_t ncell = any ? nx * ny : 0;
      // each cell's count then end, and past them the counters of the cells a triangle of the
      // last row or column adds 0 to (nx + 1), then the spare heads of the scatter
      s.start.assign(ncell + 1 + std::max<int64_t>(kSpareHeads, nx + 1), 0u);
      const size_t spare = (size_t)ncell + 1;
      if (any) {
        // a triangle's box is a min and max of its corners in cell units, less or more the padding
        // (the rounding here is ~2^-11 cell at 4096 cells, the padding 1/64 cell)
        const float padc = pad * inv;
        // The scatter takes the triangles far side first: every node of one (kz, sign) class has
        // the same depth keys, so one order per class, sorted once, leaves each cell's list sorted.
        const int c = depth_class(f);
        const float* C = depth_corners_.get() + 9 * (size_t)c * nf;
        const float* corner[9];
        for (int j = 0; j < 9; ++j) corner[j] = C + (size_t)j * nf;
        // pass 1, far side first: each triangle's record, kept for the scatter, then the counts
        // of its cells
        const int32_t nx1 = (int32_t)nx - 1, ny1 = (int32_t)ny - 1;
        boxes(BoxJob{corner, depth_ids_.get() + (size_t)c * nf, nf, f.ray.sx, f.ray.sy, f.sign, x0, y0, inv, padc,
                     GridPlace{(int32_t)nx, nx1, ny1, depth_q}, s.rec.data(), bounded ? s.hmin.data() : nullptr,
                     bounded ? s.hmax.data() : nullptr});
        uint32_t* cnt = s.start.data() + 1;  // cell c's count in start[c + 1]
        for (int64_t i = 0; i < nf; ++i) {
          const TriBox& r = s.rec[i];
          if (r.dx <= 1 && r.dy <= 1) {
            // most triangles cover at most 2 x 2 cells: counted without branching on how many, 0
            // added to a cell it does not cover. (Three spare counters, one for each cell not
            // covered, made a chain through memory, each load waiting on the store of the triangle
            // just before: spot, one thread, the count 4.3-4.6 -> 3.6-3.7 ms a bake without them.)
            const uint32_t ox = r.dx > 0, oy = r.dy > 0;
            const size_t c00 = r.c00;
            cnt[c00] += 1;
            cnt[c00 + 1] += ox;
            cnt[c00 + nx] += oy;
            cnt[c00 + nx + 1] += ox & oy;
          } else {
            for (int32_t y = 0; y <= r.dy; ++y)
              for (int32_t x = 0; x <= r.dx; ++x) ++cnt[r.c00 + (size_t)y * nx + x];
          }
        }
        uint64_t total_entries = 0;
        for (int64_t i = 0; i < ncell; ++i) total_entries += s.start[i + 1];
        if (total_entries >= UINT32_MAX - 8) {  // the lists are indexed in 32 bits
          too_many = true;
          continue;
        }
        for (int64_t i = 0; i < ncell; ++i) s.start[i + 1] += s.start[i];
        const size_t n_entries = s.start[ncell];
        for (int j = 0; j < kSpareHeads; ++j) s.start[spare + j] = (uint32_t)n_entries;  // now heads at the spare slot
        // + a slot for the writes not kept, and 7 for a scan's last block to read past the end
        if (s.entries.size() < n_entries + 8) {
          // every thread holds a node's lists: each may take its share of what is free
          const std::string why = memory_refusal(
              (uint64_t)(n_entries + 8) * sizeof(Entry) * (uint64_t)nt, avail,
              "the sweep's 2D grids (" + std::to_string(n_entries) + " (cell, triangle) entries a node, " +
                  std::to_string(nt) + " thread(s))",
              "use a larger cell_size or fewer threads");
          if (!why.empty()) {
#pragma omp critical(sdprt_sweep_memory)
            memory_why = why;
            continue;
          }
          s.entries.resize(n_entries + 8);
        }
        my_entries += (int64_t)n_entries;
        // `start` is left holding each cell's end, and the cell before's end is its start
        uint32_t* head = s.start.data();
        Entry* out = s.entries.data();
        // the lanes of an entry (above its triangle): the box's low side where the cell is its
        // first, its high side where the cell is its last
        constexpr uint64_t kLoX = uint64_t(0x1Fu) << 32, kLoY = uint64_t(0x3E0u) << 32;
        constexpr uint64_t kHiX = uint64_t(0x7C00u) << 32, kHiY = uint64_t(0xF8000u) << 32;
        for (int64_t i = 0; i < nf; ++i) {
          const TriBox& r = s.rec[i];
          const uint64_t whole = r.tri | (uint64_t)r.w << 32;  // the entry of a cell both first and last
          if (r.dx <= 1 && r.dy <= 1) {
            // the same 2 x 2 cells; a cell the triangle does not cover gets the write in the
            // spare slot past the end, and its head does not move
            const uint32_t ox = r.dx > 0, oy = r.dy > 0;
            const size_t c00 = r.c00;
            // a cell it does not cover is a spare head that always points at the spare slot (by
            // pick, no branch on a coin toss), from one of four sets of three, in turn: with one
            // set, a spare's load waited on the store of the triangle just before (most triangles
            // skip c11), a chain through memory that took a quarter of the scatter (spot, one
            // thread, 12.7-13.3 -> 9.3-9.6 ms; buddha-100k 264-292 -> 230-269; eight sets were no
            // faster). Writing the cells not covered at their own heads instead (each list with a
            // spare slot after it, as the count adds 0) was slower: 9.3-9.6 -> 10.0-10.1 ms.
            const size_t sp = spare + 3 * (size_t)(i & 3);
            const size_t c10 = pick(ox, c00 + 1, sp), c01 = pick(oy, c00 + nx, sp + 1);
            const size_t c11 = pick(ox & oy, c00 + nx + 1, sp + 2);
            const uint64_t hx = ((uint64_t)0 - ox) & kHiX, hy = ((uint64_t)0 - oy) & kHiY;  // not the last
            out[head[c00]++] = whole & ~(hx | hy);
            out[head[c10]] = whole & ~(kLoX | hy);
            head[c10] += ox;
            out[head[c01]] = whole & ~(kLoY | hx);
            head[c01] += oy;
            out[head[c11]] = whole & ~(kLoX | kLoY);
            head[c11] += ox & oy;
          } else {
            const uint64_t depth = whole & ~((uint64_t)kBoxMask << 32);
            for (int32_t y = 0; y <= r.dy; ++y)
              for (int32_t x = 0; x <= r.dx; ++x) {
                const uint64_t keep = (x == 0 ? kLoX : 0u) | (y == 0 ? kLoY : 0u) | (x == r.dx ? kHiX : 0u) |
                                      (y == r.dy ? kHiY : 0u);
                out[head[r.c00 + (size_t)y * nx + x]++] = depth | (whole & keep);
              }
          }
        }
      }
      my_bin += omp_get_wtime() - tb;

      // the receivers this node is in front of (and the mask lets through), listed without
      // branching on each
      const int64_t n_front_all = front_list(nrm_.data(), n_recv_, dk, s.front.data());
      int64_t n_front = n_front_all;
      st.rays_skipped_hemisphere += (uint64_t)(n_recv_ - n_front_all);
      if (!mask_rows_.empty()) {
        const uint32_t* mrow = mask_rows_.data() + (size_t)k * row_words_;
        int64_t kept = 0;
        for (int64_t q = 0; q < n_front; ++q) {
          const int64_t i = s.front[q];
          s.front[kept] = i;
          kept += (mrow[i >> 5] >> (i & 31)) & 1u;
        }
        st.rays_skipped_mask += (uint64_t)(n_front - kept);
        n_front = kept;
      }
      st.rays_traced += (uint64_t)n_front;
      if (!any) {  // no triangles: every ray in front is open
        for (int64_t q = 0; q < n_front; ++q) {
          const int64_t r = order_[s.front[q]];
          row[r >> 5] |= 1u << (r & 31);
        }
        continue;
      }
      const int axes = axes_code(f.ray);
#if defined(SDPRT_HIT8)
      const int group = cpu_has_avx2() ? 8 : 4;
      const bool scan8 = group == 8 && !bounded;  // scan_list_avx2 has no max_distance test
#endif
      // The candidates cand[0, nc) of a ray, four or eight at a time (hit4_cpu.h; the last one
      // repeated to fill a group): eight with AVX2 took the bunny's ray phase ~8% below four.
      const float* const tri = tri_.data();
      auto test_groups = [&](const RayPre& ray, const uint32_t* cand, int nc, auto width) {
        constexpr int G = decltype(width)::value;
        for (int j = 0; j < nc; j += G) {
          const float* p[G];
          for (int l = 0; l < G; ++l) p[l] = tri + 9 * (size_t)cand[min_(j + l, nc - 1)];
          st.tri_tests += (uint64_t)min_(G, nc - j);
          bool hit;
#if defined(SDPRT_HIT8)
          if constexpr (G == 8) hit = hit_any8(ray, axes, p);
          else
#endif
            hit = hit_any4(ray, axes, p);
          if (hit) return true;
        }
        return false;
      };
      // The rays in the receivers' processing order, a Z-order of their positions: neighbours in
      // space are mostly neighbours in the plane, so consecutive rays read the same or nearby
      // cells' lists and triangles. Sorted by cell (a counting sort, as they were), the rays took
      // longer: bunny one thread 774-873 -> 720-790 ms without it, buddha-100k two threads
      // 678-761 -> 628-679 (4 of 4 rounds each).
      for (int64_t q = 0; q < n_front; ++q) {
        const int64_t i = s.front[q];
        const int64_t r = order_[i];
        const float* op = origins_.data() + 3 * i;
        float X, Y, H;
        sweep_project(f, op, X, Y, H);
        const float fx = (X - x0) * inv, fy = (Y - y0) * inv;
        if (!(fx >= 0.f && fy >= 0.f && fx < (float)nx && fy < (float)ny)) {  // outside: meets nothing
          row[r >> 5] |= 1u << (r & 31);
          continue;
        }
        ++st.cells_visited;
        const size_t cell = (size_t)(int32_t)fy * nx + (size_t)(int32_t)fx;
        const uint32_t qx = (uint32_t)(fx * kSub) & 15u, qy = (uint32_t)(fy * kSub) & 15u;
        const uint32_t qbox = box_lanes(qx, qy, 15u - qx, 15u - qy) | kBoxGuards, qdepth = depth_q(H);
        const uint32_t e0 = cell ? s.start[cell - 1] : 0u, e1 = s.start[cell];
        const RayPre ray = sweep_ray(f, V3{op[0], op[1], op[2]});
        bool occ = false;
        // The triangles that reach in front of the origin (a prefix of the far-side-first list)
        // whose box holds it, gathered without branching on the box, then the ray tests.
        uint32_t cand[64];
        uint32_t e = e0;
        while (!occ && e < e1) {
          int nc = 0;
#if defined(SDPRT_HIT8)
          if (scan8) nc = scan_list_avx2(s.entries.data(), e, e1, qbox, qdepth, cand);  // then the rest here
#endif
          for (; e < e1 && nc < 64; ++e) {
            const Entry en = s.entries[e];
            const uint32_t tri = (uint32_t)en, w = (uint32_t)(en >> 32);
            if (w < qdepth) {  // this and every later one wholly behind the origin
              e = e1;
              break;
            }
            cand[nc] = tri;
            nc += box_holds(qbox, w) & (!bounded || sweep_depth_may_hit(f, s.hmin[tri], s.hmax[tri], H));
          }
#if defined(SDPRT_HIT8)
          occ = group == 8 ? test_groups(ray, cand, nc, std::integral_constant<int, 8>{})
                           : test_groups(ray, cand, nc, std::integral_constant<int, 4>{});
#else
          occ = test_groups(ray, cand, nc, std::integral_constant<int, 4>{});
#endif
        }
        if (!occ) row[r >> 5] |= 1u << (r & 31);
      }
    } catch (const std::bad_alloc&) {
      out_of_memory = true;
    }
#pragma omp critical
    {
      total.add(st);
      entries_total += my_entries;
      bin_total += my_bin;
    }
  }
  // counted whether or not the run is cut short: what a cancelled run binned before it stopped
  entries_ += entries_total;
  seconds_bin_ += bin_total;
  if (cancelled_) throw std::runtime_error("sweep: cancelled");
  if (out_of_memory) throw std::runtime_error("sweep: out of memory for a node's 2D grid");
  if (!memory_why.empty()) throw std::invalid_argument("sweep: " + memory_why);
  if (overflow)
    throw std::invalid_argument("sweep: the coordinates are too large: a node's projection of the vertices overflows "
                                "float (|x| near 3.4e38); scale the mesh down (sdprt.visibility's bakes do)");
  if (too_many)
    throw std::invalid_argument("sweep: a node's 2D grid would hold 2^32 or more (cell, triangle) entries; "
                                "use a larger cell_size, or the cpu backend");
  return total;
}

namespace {

// a[j] bit i <-> a[i] bit j, by swapping ever smaller blocks (Hacker's Delight, 7-3): 80 steps
// where the bit-by-bit loop took 1024 (buddha-100k's bits() 4.5 -> 1.4 ms, two threads)
void transpose32(uint32_t a[32]) {
  static constexpr uint32_t low[5] = {0x0000FFFFu, 0x00FF00FFu, 0x0F0F0F0Fu, 0x33333333u, 0x55555555u};
  for (int level = 0, s = 16; s > 0; ++level, s >>= 1)
    for (int j = 0; j < 32; ++j)
      if (!(j & s)) {  // the pair (j, j + s): j's columns i & s against j + s's columns without s
        const uint32_t t = ((a[j] >> s) ^ a[j + s]) & low[level];
        a[j + s] ^= t;
        a[j] ^= t << s;
      }
}

}  // namespace

void HostSweep::bits(uint32_t* out, int threads) const {
  const int W = words_per_vertex(n_dirs_);
  const int64_t blocks = row_words_;
  // 32 receivers x 32 nodes at a time: a 32x32 bit transpose
#pragma omp parallel for num_threads(thread_count(threads)) schedule(static)
  for (int64_t b = 0; b < blocks; ++b) {
    for (int w = 0; w < W; ++w) {
      uint32_t in[32];
      for (int j = 0; j < 32; ++j) {
        const int k = 32 * w + j;
        in[j] = k < n_dirs_ ? rows_[(size_t)k * row_words_ + b] : 0u;
      }
      transpose32(in);  // in[i] bit j: node 32 w + j of receiver 32 b + i
      const int64_t r_end = min_<int64_t>(32, n_recv_ - 32 * b);
      for (int64_t i = 0; i < r_end; ++i) out[(size_t)(32 * b + i) * W + w] = in[i];
    }
  }
}

}  // namespace sdprt
