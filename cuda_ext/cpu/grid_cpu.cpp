#include "grid_cpu.h"
#include "threads_cpu.h"

#include "memory_cpu.h"

#include <omp.h>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <stdexcept>

namespace sdprt {

namespace {


double now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

size_t next_pow2(size_t x) {
  size_t p = 16;
  while (p < x) p <<= 1;
  return p;
}

std::string fmt_g(double x) {
  char b[32];
  std::snprintf(b, sizeof b, "%.4g", x);
  return b;
}

constexpr double kMaxCellsPerAxis = 1 << 19;  // keys hold 2^21 per axis; keep room to move

}  // namespace

void check_cell_size(V3 lo, V3 hi, float cell) {
  for (int a = 0; a < 3; ++a) {
    const double cells = (double)(hi[a] - lo[a]) / cell;
    if (!(cells <= kMaxCellsPerAxis))
      // (no value of the cell here: the Python bakes give the core a mesh scaled by a power of two)
      throw std::invalid_argument("the cell size is too small for the extent of the mesh (" + fmt_g(cells) +
                                  " cells along an axis; at most 2^19)");
  }
}

namespace {

// Triangle t's corners as nine floats (the layout of tri_), copied from the vertices.
inline void gather_corners(const float* verts, const int32_t* faces, int64_t t, float* out) {
  for (int c = 0; c < 3; ++c)
    for (int a = 0; a < 3; ++a) out[3 * c + a] = verts[3 * (size_t)faces[3 * t + c] + a];
}

}  // namespace

// A triangle (9 floats) meets at least as many cells as its projection on the plane across its
// normal's largest axis covers cell squares: every point of that projection lies in a column of
// cells that holds a point of the triangle, and the cell holding it overlaps the triangle.
static double cells_lower_bound(const float* p, double inv_area) {
  const double ux = (double)p[3] - p[0], uy = (double)p[4] - p[1], uz = (double)p[5] - p[2];
  const double vx = (double)p[6] - p[0], vy = (double)p[7] - p[1], vz = (double)p[8] - p[2];
  const double nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
  return 0.5 * std::max(std::abs(nx), std::max(std::abs(ny), std::abs(nz))) * inv_area;
}

double entries_lower_bound(const float* tri, int64_t n_faces, float cell) {
  const double inv_area = 1.0 / ((double)cell * (double)cell);
  double lb = 0.0;
  for (int64_t t = 0; t < n_faces; ++t) lb += cells_lower_bound(tri + 9 * t, inv_area);
  return lb;
}

double entries_lower_bound(const float* verts, const int32_t* faces, int64_t n_faces, float cell) {
  const double inv_area = 1.0 / ((double)cell * (double)cell);
  double lb = 0.0;
  for (int64_t t = 0; t < n_faces; ++t) {
    float p[9];
    gather_corners(verts, faces, t, p);
    lb += cells_lower_bound(p, inv_area);
  }
  return lb;
}

void check_entries_lower_bound(const float* tri, int64_t n_faces, float cell, size_t bytes_per_entry, bool moved) {
  const double lb = entries_lower_bound(tri, n_faces, cell);
  const uint64_t at_least = lb >= 1.8e19 ? UINT64_MAX : (uint64_t)lb;
  if (at_least > 0xffffffffull)
    throw std::invalid_argument("grid would hold more than 2^32 entries (at least " + fmt_g((double)at_least) +
                                (moved ? " for the moved triangles" : "") + "); choose a larger cell size");
  const std::string entries = std::to_string(at_least) + " (cell, triangle) entries";
  require_memory(at_least * bytes_per_entry,
                 moved ? "the cells of " + std::to_string(n_faces) + " moved triangles (at least " + entries + ")"
                       : "a grid of at least " + entries,
                 "choose a larger cell size");
}

void check_entry_count(uint64_t n_entries, uint64_t limit) {
  if (n_entries > limit)
    throw std::invalid_argument("grid would hold " + std::to_string(n_entries) + " entries, more than the " +
                                std::to_string(limit) + " it can index; choose a larger cell size");
}

namespace {

#if defined(__SSE2__)
// tri_box_overlap (grid.h) for four cells at once, each lane with the scalar test's operations in
// its order (minps and maxps are its a < b ? a : b and a > b ? a : b; a cleared sign bit differs
// from absf only in the sign of a zero, which no comparison sees), all axes tested where the
// scalar test leaves at the first that separates: the same answers. Bit j: lane j overlaps.
inline int tri_box_overlap4(const float* cxs, const float* cys, const float* czs, float hs, V3 a, V3 b, V3 c) {
  const __m128 h = _mm_set1_ps(hs), nh = _mm_set1_ps(-hs), sign = _mm_set1_ps(-0.f);
  const __m128 cx = _mm_loadu_ps(cxs), cy = _mm_loadu_ps(cys), cz = _mm_loadu_ps(czs);
  const __m128 v[3][3] = {{_mm_sub_ps(_mm_set1_ps(a.x), cx), _mm_sub_ps(_mm_set1_ps(a.y), cy), _mm_sub_ps(_mm_set1_ps(a.z), cz)},
                          {_mm_sub_ps(_mm_set1_ps(b.x), cx), _mm_sub_ps(_mm_set1_ps(b.y), cy), _mm_sub_ps(_mm_set1_ps(b.z), cz)},
                          {_mm_sub_ps(_mm_set1_ps(c.x), cx), _mm_sub_ps(_mm_set1_ps(c.y), cy), _mm_sub_ps(_mm_set1_ps(c.z), cz)}};
  __m128 out = _mm_setzero_ps();  // lanes some axis separates
  auto separates = [&](__m128 p0, __m128 p1, __m128 p2, __m128 r, __m128 nr) {
    const __m128 mn = _mm_min_ps(_mm_min_ps(p0, p1), p2), mx = _mm_max_ps(_mm_max_ps(p0, p1), p2);
    out = _mm_or_ps(out, _mm_or_ps(_mm_cmpgt_ps(mn, r), _mm_cmplt_ps(mx, nr)));
  };
  for (int ax = 0; ax < 3; ++ax) separates(v[0][ax], v[1][ax], v[2][ax], h, nh);
  auto absv = [&](__m128 x) { return _mm_andnot_ps(sign, x); };
  auto neg = [&](__m128 x) { return _mm_xor_ps(sign, x); };
  __m128 e[3][3];
  for (int k = 0; k < 3; ++k) e[0][k] = _mm_sub_ps(v[1][k], v[0][k]), e[1][k] = _mm_sub_ps(v[2][k], v[1][k]),
                              e[2][k] = _mm_sub_ps(v[0][k], v[2][k]);
  for (int i = 0; i < 3; ++i) {
    const __m128 Ex = e[i][0], Ey = e[i][1], Ez = e[i][2];
    __m128 p[3], r;
    // axes x × E, y × E, z × E, as tri_box_overlap
    for (int j = 0; j < 3; ++j) p[j] = _mm_sub_ps(_mm_mul_ps(Ey, v[j][2]), _mm_mul_ps(Ez, v[j][1]));
    r = _mm_mul_ps(h, _mm_add_ps(absv(Ey), absv(Ez)));
    separates(p[0], p[1], p[2], r, neg(r));
    for (int j = 0; j < 3; ++j) p[j] = _mm_sub_ps(_mm_mul_ps(Ez, v[j][0]), _mm_mul_ps(Ex, v[j][2]));
    r = _mm_mul_ps(h, _mm_add_ps(absv(Ex), absv(Ez)));
    separates(p[0], p[1], p[2], r, neg(r));
    for (int j = 0; j < 3; ++j) p[j] = _mm_sub_ps(_mm_mul_ps(Ex, v[j][1]), _mm_mul_ps(Ey, v[j][0]));
    r = _mm_mul_ps(h, _mm_add_ps(absv(Ex), absv(Ey)));
    separates(p[0], p[1], p[2], r, neg(r));
  }
  const __m128 nx = _mm_sub_ps(_mm_mul_ps(e[0][1], e[1][2]), _mm_mul_ps(e[0][2], e[1][1]));
  const __m128 ny = _mm_sub_ps(_mm_mul_ps(e[0][2], e[1][0]), _mm_mul_ps(e[0][0], e[1][2]));
  const __m128 nz = _mm_sub_ps(_mm_mul_ps(e[0][0], e[1][1]), _mm_mul_ps(e[0][1], e[1][0]));
  const __m128 d = neg(_mm_add_ps(_mm_add_ps(_mm_mul_ps(nx, v[0][0]), _mm_mul_ps(ny, v[0][1])), _mm_mul_ps(nz, v[0][2])));
  const __m128 r = _mm_mul_ps(h, _mm_add_ps(_mm_add_ps(absv(nx), absv(ny)), absv(nz)));
  out = _mm_or_ps(out, _mm_or_ps(_mm_cmpgt_ps(d, r), _mm_cmplt_ps(d, neg(r))));
  return ~_mm_movemask_ps(out) & 0xF;
}
#endif

// A build (and an update's binning) walks each triangle's cells twice: to count them, then to write
// them. A triangle whose box holds at most 64 cells, nearly every one at the cell chosen from the
// mesh, leaves them from the first walk as a mask of its box, bit ((z - lo z) ny + y - lo y) nx
// + x - lo x, that the second walk reads instead of testing each cell again: the same cells, in
// for_each_cell's order. The count tests the box's cells four at a time (tri_box_overlap4) where
// there is SSE2. 400k faces (buddha-100k subdivided), phase timers, alternating builds: the write
// pass 108-113 -> 9-16 ms; with the four-lane test the whole build (best of 5, 3 rounds) 280-373
// -> 130-177 ms, the bunny's 55-79 -> 19-32.
struct BoxCells {
  const GridView& g;
  static bool fits(const int* lo, const int* hi) {
    return (int64_t)(hi[0] - lo[0] + 1) * (hi[1] - lo[1] + 1) * (hi[2] - lo[2] + 1) <= 64;
  }
  // the number of cells, and *mask where the box fits in one
  int64_t count(const float* p, const int* lo, const int* hi, uint64_t* mask) const {
    if (!fits(lo, hi))
      return for_each_cell(g, load_v3(p), load_v3(p + 3), load_v3(p + 6), lo, hi, [](int, int, int) {});
    const int nx = hi[0] - lo[0] + 1, ny = hi[1] - lo[1] + 1;
    uint64_t m = 0;
#if defined(__SSE2__)
    const int n = nx * ny * (hi[2] - lo[2] + 1);
    if (n == 1) {  // for_each_cell's single cell, taken without a test
      *mask = 1;
      return 1;
    }
    // the cells' centres as for_each_cell computes them, in its order, four lanes at a time
    float cx[68], cy[68], cz[68];
    for (int i = 0; i < n; ++i) {
      const int row = i / nx;
      cx[i] = cell_centre(g, lo[0] + i - row * nx, 0);
      cy[i] = cell_centre(g, lo[1] + row % ny, 1);
      cz[i] = cell_centre(g, lo[2] + row / ny, 2);
    }
    for (int i = n; i < ((n + 3) & ~3); ++i) cx[i] = cx[0], cy[i] = cy[0], cz[i] = cz[0];
    const float h = grown_half_cell(g);
    const V3 a = load_v3(p), b = load_v3(p + 3), c = load_v3(p + 6);
    for (int i = 0; i < n; i += 4) m |= (uint64_t)tri_box_overlap4(cx + i, cy + i, cz + i, h, a, b, c) << i;
    if (n < 64) m &= (1ull << n) - 1;
#else
    for_each_cell(g, load_v3(p), load_v3(p + 3), load_v3(p + 6), lo, hi, [&](int x, int y, int z) {
      m |= 1ull << (((z - lo[2]) * ny + (y - lo[1])) * nx + (x - lo[0]));
    });
#endif
    *mask = m;
    return __builtin_popcountll(m);
  }
  // f(x, y, z) for each cell that count() found, in its order
  template <class F>
  void each(const float* p, const int* lo, const int* hi, uint64_t mask, F&& f) const {
    if (!fits(lo, hi)) {
      for_each_cell(g, load_v3(p), load_v3(p + 3), load_v3(p + 6), lo, hi, f);
      return;
    }
    const int nx = hi[0] - lo[0] + 1, ny = hi[1] - lo[1] + 1;
    for (uint64_t m = mask; m; m &= m - 1) {
      const int i = __builtin_ctzll(m), row = i / nx;
      f(lo[0] + i - row * nx, lo[1] + row % ny, lo[2] + row / ny);
    }
  }
};

}  // namespace

double mean_edge_length(const float* tri, int64_t n_faces) {
  // a sample of ~20,000 triangles is plenty for a mean
  double edge_sum = 0.0;
  int64_t n_edges = 0;
  const int64_t stride = std::max<int64_t>(1, n_faces / 20000);
  for (int64_t t = 0; t < n_faces; t += stride) {
    const float* p = tri + 9 * t;
    for (int e = 0; e < 3; ++e) {
      const float* a = p + 3 * e;
      const float* b = p + 3 * ((e + 1) % 3);
      const double dx = (double)a[0] - b[0], dy = (double)a[1] - b[1], dz = (double)a[2] - b[2];
      const double l = std::sqrt(dx * dx + dy * dy + dz * dz);
      if (std::isfinite(l)) {
        edge_sum += l;
        ++n_edges;
      }
    }
  }
  return n_edges ? edge_sum / (double)n_edges : 0.0;
}

float auto_cell_size(const float* tri, int64_t n_faces, V3 lo, V3 hi) {
  // Cells about 1.25 mean edge lengths wide hold a handful of triangles each on a surface mesh; in
  // a sweep over 0.6-1.8 edges (spot, stanford-bunny, buddha-100k, with the near field of
  // trace_cpu.cpp) they were about as fast as any, with the cheapest build. Never more than ~256
  // cells across the longest side, so an unbounded ray never wades through thousands of them.
  const double ex = (double)hi.x - lo.x, ey = (double)hi.y - lo.y, ez = (double)hi.z - lo.z;
  const double extent = std::max(ex, std::max(ey, ez));
  double cell = 1.25 * mean_edge_length(tri, n_faces);
  // never more than ~256 cells across the longest side, never fewer than ~4
  if (extent > 0) {
    cell = std::max(cell, extent / 256.0);
    cell = std::min(cell, extent / 4.0);
  }
  if (!(cell > 0) || !std::isfinite(cell)) cell = extent > 0 ? extent / 16.0 : 1.0;
  if (!(cell > 0)) cell = 1.0;
  return (float)cell;
}

// The slot of `key` in an open-addressing table that several threads fill at once: its own when
// it is there already, else the first empty slot along its probe, claimed by compare-and-swap
// (*claimed says which). The layout then depends on the threads; no lookup's answer does.
inline uint32_t claim_slot(std::vector<uint64_t>& table, uint32_t mask, uint64_t key, bool* claimed) {
  int xyz[3];
  key_cell(key, xyz);
  uint32_t h = cell_hash(xyz[0], xyz[1], xyz[2]) & mask;
  for (;;) {
    uint64_t expected = kEmptyKey;
    if (__atomic_compare_exchange_n(&table[h], &expected, key, false, __ATOMIC_RELAXED, __ATOMIC_RELAXED)) {
      *claimed = true;
      return h;
    }
    if (expected == key) {
      *claimed = false;
      return h;
    }
    h = (h + 1) & mask;
  }
}

// The slot where a key's probe starts, asked for ahead of its use: the loops over an update's
// dirty cells look up or claim slots spread over the table by the hash, and wait on memory.
constexpr size_t kProbeLead = 16;
inline void prefetch_home(const std::vector<uint64_t>& table, uint32_t mask, const std::vector<uint64_t>& keys, size_t c) {
  if (c >= keys.size()) return;
  int xyz[3];
  key_cell(keys[c], xyz);
  __builtin_prefetch(&table[cell_hash(xyz[0], xyz[1], xyz[2]) & mask]);
}

// Sorts (cell, triangle) pairs by cell and keeps the order of each cell's pairs: pairs that come in
// triangle order, as a build and an update bin them, leave in KeyTri's order, the array std::sort
// gives. A stable LSD radix sort over the bits that the cells' coordinates span (24 for a grid of
// 256^3 cells) in passes of at most kRadixBits. 400k faces, 1.3M pairs, two threads, alternating
// builds: 92-100 ms for the parallel merge sort (and the write pass before it), 54-58 for this.
constexpr int kRadixBits = 12;
void HostGrid::sort_by_cell(std::vector<KeyTri>& a, int threads) {
  const size_t n = a.size();
  if (n < 2) return;
  const int nt = thread_count(threads);
  // the span of each coordinate's 21-bit field
  uint64_t flo[3] = {~0ull, ~0ull, ~0ull}, fhi[3] = {0, 0, 0};
#pragma omp parallel for num_threads(nt) schedule(static) reduction(min : flo[:3]) reduction(max : fhi[:3])
  for (size_t i = 0; i < n; ++i)
    for (int j = 0; j < 3; ++j) {
      const uint64_t f = (a[i].key >> (21 * j)) & 0x1fffffu;
      flo[j] = std::min(flo[j], f);
      fhi[j] = std::max(fhi[j], f);
    }
  int width[3], bits = 0;
  for (int j = 0; j < 3; ++j) {
    width[j] = fhi[j] > flo[j] ? 64 - __builtin_clzll(fhi[j] - flo[j]) : 0;
    bits += width[j];
  }
  if (bits == 0) return;  // one cell: in triangle order already
  // the coordinates offset and packed, z highest: the same order as the keys
  auto dense = [&](uint64_t key) {
    return (((key & 0x1fffffu) - flo[0]) | ((((key >> 21) & 0x1fffffu) - flo[1]) << width[0]) |
            ((((key >> 42) & 0x1fffffu) - flo[2]) << (width[0] + width[1])));
  };
  const int passes = (bits + kRadixBits - 1) / kRadixBits, digit = (bits + passes - 1) / passes;
  const size_t buckets = size_t(1) << digit;
  std::vector<KeyTri> other(n);
  std::vector<size_t> count((size_t)nt * buckets);
  KeyTri* src = a.data();
  KeyTri* dst = other.data();
  for (int p = 0; p < passes; ++p) {
    const int shift = p * digit;
    const uint64_t dmask = buckets - 1;
#pragma omp parallel num_threads(nt)
    {
      const int me = omp_get_thread_num(), k = omp_get_num_threads();
      const size_t b = n * me / k, e = n * (me + 1) / k;
      size_t* c = count.data() + (size_t)me * buckets;
      std::fill(c, c + buckets, size_t(0));
      for (size_t i = b; i < e; ++i) ++c[(dense(src[i].key) >> shift) & dmask];
#pragma omp barrier
#pragma omp single
      {  // where each thread's pairs of each digit start: digit-major, then thread order (stable)
        size_t s = 0;
        for (size_t d = 0; d < buckets; ++d)
          for (int t = 0; t < k; ++t) {
            const size_t v = count[(size_t)t * buckets + d];
            count[(size_t)t * buckets + d] = s;
            s += v;
          }
      }
      for (size_t i = b; i < e; ++i) dst[c[(dense(src[i].key) >> shift) & dmask]++] = src[i];
    }
    std::swap(src, dst);
  }
  if (src != a.data()) a.swap(other);
}

void HostGrid::sort_pairs(uint64_t* keys, uint32_t* tris, size_t n, int threads) {
  std::vector<KeyTri> a(n);
  for (size_t i = 0; i < n; ++i) a[i] = KeyTri{keys[i], tris[i]};
  sort_by_cell(a, threads);
  for (size_t i = 0; i < n; ++i) keys[i] = a[i].key, tris[i] = a[i].tri;
}

void HostGrid::fill_triangles(int threads) {
#pragma omp parallel for num_threads(thread_count(threads)) schedule(static)
  for (int64_t t = 0; t < n_faces_; ++t) gather_corners(verts_.data(), faces_.data(), t, tri_.data() + 9 * t);
}

void HostGrid::build(const float* vertices, int64_t n_vertices, const int32_t* faces,
                     int64_t n_faces, const int32_t* objects, float cell_size, int threads) {
  const double t_start = now();
  const int nt = thread_count(threads);
  bvh_ready_ = false;
  bins_moved_.clear();
  bins_.clear();
  n_vertices_ = n_vertices;
  n_faces_ = n_faces;
  verts_.assign(vertices, vertices + 3 * n_vertices);
  faces_.assign(faces, faces + 3 * n_faces);
  has_objects_ = objects != nullptr;
  if (objects) tri_object_.assign(objects, objects + n_faces);
  else tri_object_.clear();
  tri_.resize(9 * (size_t)n_faces);
  fill_triangles(threads);

  // bounding box of the triangles
  V3 bl{INFINITY, INFINITY, INFINITY}, bh{-INFINITY, -INFINITY, -INFINITY};
  {
    std::vector<V3> tl(nt, bl), th(nt, bh);
#pragma omp parallel num_threads(nt)
    {
      // in registers, stored once: the threads' slots share a cache line, and storing to them
      // every corner made the loop 25-40 ms for 400k faces (2 ms so)
      V3 lo = bl, hi = bh;
#pragma omp for schedule(static)
      for (int64_t i = 0; i < 3 * n_faces; ++i) {
        const V3 p = load_v3(tri_.data() + 3 * i);
        lo = vmin(lo, p);
        hi = vmax(hi, p);
      }
      tl[omp_get_thread_num()] = lo;
      th[omp_get_thread_num()] = hi;
    }
    for (int i = 0; i < nt; ++i) {
      bl = vmin(bl, tl[i]);
      bh = vmax(bh, th[i]);
    }
  }
  if (n_faces == 0) bl = bh = V3{0, 0, 0};
  cell_ = cell_size > 0 ? cell_size : auto_cell_size(tri_.data(), n_faces, bl, bh);
  origin_ = bl;
  check_cell_size(bl, bh, cell_);
  check_entries_lower_bound(tri_.data(), n_faces, cell_, 2 * sizeof(KeyTri) + sizeof(uint32_t) + 2, false);

  // per-triangle cell ranges and counts
  GridView g = view();
  tri_range_.resize(6 * (size_t)n_faces);
  std::vector<uint64_t> offset(n_faces + 1, 0);
  std::vector<uint64_t> masks(n_faces);
  const BoxCells cells{g};
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t t = 0; t < n_faces; ++t) {
    const float* p = tri_.data() + 9 * t;
    int* r = tri_range_.data() + 6 * t;
    triangle_cells(g, load_v3(p), load_v3(p + 3), load_v3(p + 6), r, r + 3);
    offset[t + 1] = (uint64_t)cells.count(p, r, r + 3, &masks[t]);
  }
  // prefix sums, in parallel over thread blocks
  {
    std::vector<uint64_t> block(nt + 1, 0);
#pragma omp parallel num_threads(nt)
    {
      const int me = omp_get_thread_num(), k = omp_get_num_threads();
      const int64_t b = (n_faces * me) / k + 1, e = (n_faces * (me + 1)) / k + 1;
      uint64_t s = 0;
      for (int64_t i = b; i < e; ++i) s += offset[i], offset[i] = s;
      block[me + 1] = s;
#pragma omp barrier
#pragma omp single
      for (int i = 1; i <= k; ++i) block[i] += block[i - 1];
      const uint64_t add = block[me];
      for (int64_t i = b; i < e; ++i) offset[i] += add;
    }
  }
  const uint64_t n_entries = offset[n_faces];
  check_entry_count(n_entries);
  // the pairs and the sort's second array, the pool and the runs' starts (at most one in four
  // entries begins a cell)
  require_memory(n_entries * (2 * sizeof(KeyTri) + sizeof(uint32_t) + 2), "a grid of " + std::to_string(n_entries) +
                 " (cell, triangle) entries", "choose a larger cell size");
  std::vector<KeyTri> pairs(n_entries);
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t t = 0; t < n_faces; ++t) {
    const int* r = tri_range_.data() + 6 * t;
    const float* p = tri_.data() + 9 * t;
    uint64_t o = offset[t];
    cells.each(p, r, r + 3, masks[t], [&](int x, int y, int z) { pairs[o++] = KeyTri{cell_key(x, y, z), (uint32_t)t}; });
  }
  sort_by_cell(pairs, nt);

  // runs of equal keys are the occupied cells
  std::vector<uint64_t> run_begin;
  run_begin.reserve(n_entries / 4 + 1);
  for (uint64_t i = 0; i < n_entries; ++i)
    if (i == 0 || pairs[i].key != pairs[i - 1].key) run_begin.push_back(i);
  const size_t n_cells = run_begin.size();
  run_begin.push_back(n_entries);
  n_cells_ = n_cells;
  mask_ = (uint32_t)(next_pow2(2 * n_cells + 1) - 1);
  require_memory(((uint64_t)mask_ + 1) * (sizeof(uint64_t) + 3 * sizeof(uint32_t)), "the hash table of " +
                 std::to_string(n_cells) + " occupied cells", "choose a larger cell size");
  keys_.assign((size_t)mask_ + 1, kEmptyKey);
  start_.assign((size_t)mask_ + 1, 0);
  count_.assign((size_t)mask_ + 1, 0);
  cap_.assign((size_t)mask_ + 1, 0);
  pool_.resize(n_entries);
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t i = 0; i < (int64_t)n_entries; ++i) pool_[i] = pairs[i].tri;
  // lock-free insertion: each key is inserted once
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t c = 0; c < (int64_t)n_cells; ++c) {
    bool claimed;
    const uint32_t h = claim_slot(keys_, mask_, pairs[run_begin[c]].key, &claimed);
    start_[h] = (uint32_t)run_begin[c];
    count_[h] = cap_[h] = (uint32_t)(run_begin[c + 1] - run_begin[c]);
  }

  for (int a = 0; a < 3; ++a) lo_[a] = INT32_MAX, hi_[a] = INT32_MIN;
  for (int64_t t = 0; t < n_faces; ++t) {
    const int* r = tri_range_.data() + 6 * t;
    for (int a = 0; a < 3; ++a) lo_[a] = std::min(lo_[a], r[a]), hi_[a] = std::max(hi_[a], r[a + 3]);
  }
  if (n_faces == 0)
    for (int a = 0; a < 3; ++a) lo_[a] = 0, hi_[a] = -1;
  build_distance();
  clear_dirty();
  stats_.seconds = now() - t_start;
  stats_.entries = n_entries;
  ++generation_;
  changed_all_ = changed_dist_ = true;
  changed_slots_.clear();
  changed_tris_.clear();
  stats_.cells = n_cells;
}

void HostGrid::build_distance() {
  dist_.clear();
  for (int a = 0; a < 3; ++a) odims_[a] = 0, olo_[a] = lo_[a];
  if (hi_[0] < lo_[0]) return;
  uint64_t total = 1;
  int dims[3];
  for (int a = 0; a < 3; ++a) {
    // room for objects to move a little beyond the box without leaving the field
    const int margin = kMaxSkip;
    olo_[a] = lo_[a] - margin;
    dims[a] = (hi_[a] - lo_[a] + 1 + 2 * margin + 3) & ~3;  // whole bricks
    total *= (uint64_t)dims[a];
  }
  if (total > (1ull << 27)) return;  // 128 MiB at most; beyond it the table alone answers
  for (int a = 0; a < 3; ++a) odims_[a] = dims[a];
  dist_.assign(total, (uint8_t)kMaxSkip);
  for (size_t s = 0; s < keys_.size(); ++s) {
    if (keys_[s] == kEmptyKey || count_[s] == 0) continue;
    int c[3];
    key_cell(keys_[s], c);
    set_occupied(c[0], c[1], c[2]);
  }
  int flo[3], fhi[3];
  for (int a = 0; a < 3; ++a) flo[a] = olo_[a], fhi[a] = olo_[a] + odims_[a] - 1;
  refresh_distance(flo, fhi, 0);
}

bool HostGrid::set_occupied(int x, int y, int z) {
  if (dist_.empty()) return false;
  const int ox = x - olo_[0], oy = y - olo_[1], oz = z - olo_[2];
  if (ox < 0 || oy < 0 || oz < 0 || ox >= odims_[0] || oy >= odims_[1] || oz >= odims_[2]) return false;
  uint8_t& d = dist_[field_index(ox, oy, oz, odims_)];
  const bool was_empty = d != 0;
  d = 0;
  return was_empty;
}

// Chessboard distance transform, separable: along x the distance to the nearest occupied cell of
// the row, then along y and z the minimum over k of max(|k|, previous). Cells outside the field
// count as occupied, so that the field never claims more empty space than there is.
void HostGrid::refresh_distance(const int* lo, const int* hi, int threads) {
  if (dist_.empty()) return;
  int r0[3], r1[3];
  for (int a = 0; a < 3; ++a) {
    r0[a] = std::max(lo[a] - olo_[a], 0);
    r1[a] = std::min(hi[a] - olo_[a], odims_[a] - 1);
    if (r0[a] > r1[a]) return;
  }
  chessboard_transform(dist_.data(), odims_, r0, r1, threads);
  for (int a = 0; a < 3; ++a) changed_dist_lo_[a] = r0[a], changed_dist_hi_[a] = r1[a];
}

void chessboard_transform(uint8_t* field, const int* dims, const int* r0, const int* r1, int threads) {
  const int K = kMaxSkip;
  int s0[3], s1[3], rd[3], sd[3];
  for (int a = 0; a < 3; ++a) {
    s0[a] = std::max(r0[a] - K, 0);
    s1[a] = std::min(r1[a] + K, dims[a] - 1);
    rd[a] = r1[a] - r0[a] + 1;
    sd[a] = s1[a] - s0[a] + 1;
  }
  const int nx = dims[0], ny = dims[1], nz = dims[2];
  const int nt = thread_count(threads);
  // Each pass along an axis e: d(c) = min over |k| < K of max(|k|, d'(c + k e)), whole rows at a
  // time (every k, not only those below the running best: for k at or past it, max(k, .) leaves it
  // unchanged; the rows' byte loops vectorize where a per-cell early exit did not, and that exit's
  // loops had been 80% of a fine grid's build). A row outside the field counts as occupied (0).
  const std::vector<uint8_t> zeros((size_t)rd[0], 0);
  const int n_row = rd[0];  // a local: bytes stored through out may alias anything captured by reference
  auto min_over_k = [n_row, K](uint8_t* __restrict out, const uint8_t* centre, auto row_at) {
    std::copy(centre, centre + n_row, out);
    for (int k = 1; k < K; ++k) {
      const uint8_t* __restrict lo = row_at(-k);
      const uint8_t* __restrict hi = row_at(k);
      const uint8_t kk = (uint8_t)k;
      for (int x = 0; x < n_row; ++x) out[x] = std::min(out[x], std::max(kk, std::min(lo[x], hi[x])));
    }
  };
  std::vector<uint8_t> d1((size_t)rd[0] * sd[1] * sd[2]);
  // pass x: rows of S (y, z), cells of R along x, from the row's occupancy (0 where occupied or
  // outside the field, K where empty) by the same minimum over |k| < K as the passes after it
#pragma omp parallel num_threads(nt)
  {
    std::vector<uint8_t> occ((size_t)n_row + 2 * (K - 1));
#pragma omp for schedule(static) collapse(2)
    for (int z = 0; z < sd[2]; ++z)
      for (int y = 0; y < sd[1]; ++y) {
        const int Y = s0[1] + y, Z = s0[2] + z;
        const size_t base = brick_row(Y, Z, dims);
        for (int i = 0; i < (int)occ.size(); ++i) {
          const int X = r0[0] - (K - 1) + i;
          occ[i] = (X < 0 || X >= nx || field[base + brick_col(X)] == 0) ? 0 : (uint8_t)K;
        }
        const uint8_t* centre = occ.data() + (K - 1);
        min_over_k(&d1[((size_t)z * sd[1] + y) * rd[0]], centre, [centre](int k) { return centre + k; });
      }
  }
  // pass y
  std::vector<uint8_t> d2((size_t)rd[0] * rd[1] * sd[2]);
#pragma omp parallel for num_threads(nt) schedule(static) collapse(2)
  for (int z = 0; z < sd[2]; ++z)
    for (int y = 0; y < rd[1]; ++y) {
      const int Y = r0[1] + y;
      auto row = [&](int k) -> const uint8_t* {  // row Y + k of d1, in field coordinates
        const int yy = Y + k;
        if (yy < 0 || yy >= ny) return zeros.data();
        return &d1[((size_t)z * sd[1] + (yy - s0[1])) * rd[0]];
      };
      min_over_k(&d2[((size_t)z * rd[1] + y) * rd[0]], row(0), row);
    }
  // pass z, into the field
  std::vector<uint8_t> d3((size_t)rd[0] * rd[1] * rd[2]);
#pragma omp parallel for num_threads(nt) schedule(static) collapse(2)
  for (int z = 0; z < rd[2]; ++z)
    for (int y = 0; y < rd[1]; ++y) {
      const int Z = r0[2] + z;
      auto row = [&](int k) -> const uint8_t* {  // layer Z + k of d2, row y
        const int zz = Z + k;
        if (zz < 0 || zz >= nz) return zeros.data();
        return &d2[((size_t)(zz - s0[2]) * rd[1] + y) * rd[0]];
      };
      min_over_k(&d3[((size_t)z * rd[1] + y) * rd[0]], row(0), row);
    }
#pragma omp parallel for num_threads(nt) schedule(static) collapse(2)
  for (int z = 0; z < rd[2]; ++z)
    for (int y = 0; y < rd[1]; ++y) {
      const size_t base = brick_row(r0[1] + y, r0[2] + z, dims);
      const uint8_t* in = &d3[((size_t)z * rd[1] + y) * rd[0]];
      for (int x = 0, X = r0[0]; x < n_row; ++x, ++X) field[base + brick_col(X)] = in[x];
    }
}

void HostGrid::refuse_if_broken() const {
  if (broken_)
    throw std::runtime_error("grid: an update failed part way (out of memory), so its cell lists no longer match its "
                             "triangles; build a new grid");
}

GridView HostGrid::view() const {
  refuse_if_broken();
  GridView g;
  g.origin = origin_;
  g.cell = cell_;
  g.inv_cell = 1.0f / cell_;
  for (int a = 0; a < 3; ++a) g.lo[a] = lo_[a], g.hi[a] = hi_[a];
  g.keys = keys_.data();
  g.start = start_.data();
  g.count = count_.data();
  g.mask = mask_;
  g.tri_index = pool_.data();
  g.tri = tri_.data();
  g.tri_object = has_objects_ ? tri_object_.data() : nullptr;
  g.dist = dist_.empty() ? nullptr : dist_.data();
  for (int a = 0; a < 3; ++a) g.odims[a] = odims_[a], g.olo[a] = olo_[a];
  return g;
}

GridArrays HostGrid::arrays() const {
  refuse_if_broken();
  GridArrays a;
  a.keys = keys_.data();
  a.n_slots = keys_.size();
  a.start = start_.data();
  a.count = count_.data();
  a.pool = pool_.data();
  a.n_pool = pool_.size();
  a.tri = tri_.data();
  a.n_tri_floats = tri_.size();
  a.tri_object = has_objects_ ? tri_object_.data() : nullptr;
  a.n_objects = has_objects_ ? tri_object_.size() : 0;
  a.dist = dist_.empty() ? nullptr : dist_.data();
  a.n_dist = dist_.size();
  a.dirty_keys = dirty_table_.data();
  a.n_dirty_slots = dirty_table_.size();
  a.dirty_start = dirty_start_.data();
  a.dirty_count = dirty_count_.data();
  a.dirty_pool = dirty_pool_.data();
  a.n_dirty_pool = dirty_pool_.size();
  a.dirty_dist = dirty_dist_.empty() ? nullptr : dirty_dist_.data();
  a.n_dirty_dist = dirty_dist_.size();
  return a;
}

GridView HostGrid::dirty_view() const {
  GridView g = view();
  for (int a = 0; a < 3; ++a) g.lo[a] = dlo_[a], g.hi[a] = dhi_[a];
  g.keys = dirty_table_.data();
  g.mask = dirty_mask_;
  g.start = dirty_start_.data();
  g.count = dirty_count_.data();
  g.tri_index = dirty_pool_.data();
  g.dist = dirty_dist_.empty() ? nullptr : dirty_dist_.data();
  for (int a = 0; a < 3; ++a) g.odims[a] = ddims_[a], g.olo[a] = dolo_[a];
  return g;
}

HostGrid::Moved HostGrid::moved_triangles(bool old, int threads) const {
  const int i = old ? 1 : 0;
  const int32_t* obj = has_objects_ ? moved_obj_.data() : nullptr;
  if (!moved_bvh_ready_[i]) {
    moved_bvh_[i].build(moved_tri_[i].data(), (int64_t)moved_.size(), obj, threads);
    moved_bvh_ready_[i] = true;
  }
  return Moved{moved_tri_[i].data(), obj, (int64_t)moved_.size(), &moved_bvh_[i]};
}

void HostGrid::clear_dirty() {
  dirty_keys_.clear();
  dirty_dist_.clear();
  for (int a = 0; a < 3; ++a) ddims_[a] = 0, dolo_[a] = 0;
  dirty_table_.assign(16, kEmptyKey);
  dirty_start_.assign(16, 0u);
  dirty_count_.assign(16, 0u);
  dirty_pool_.clear();
  moved_.clear();
  moved_tri_[0].clear();
  moved_tri_[1].clear();
  moved_obj_.clear();
  moved_bvh_ready_[0] = moved_bvh_ready_[1] = false;
  dirty_mask_ = 15;
  dsr_ = -1.0;
  for (int a = 0; a < 3; ++a) dlo_[a] = 0, dhi_[a] = -1;
}

HostGrid::LastChange HostGrid::last_change() const {
  LastChange c;
  c.generation = generation_;
  c.all = changed_all_;
  c.dist = changed_dist_;
  for (int a = 0; a < 3; ++a) c.dist_lo[a] = changed_dist_lo_[a], c.dist_hi[a] = changed_dist_hi_[a];
  c.slots = changed_slots_.data();
  c.n_slots = changed_slots_.size();
  c.tris = changed_tris_.data();
  c.n_tris = changed_tris_.size();
  return c;
}

uint64_t HostGrid::entries() const {
  uint64_t s = 0;
  for (size_t i = 0; i < keys_.size(); ++i)
    if (keys_[i] != kEmptyKey) s += count_[i];
  return s;
}

void HostGrid::box(int* lo, int* hi) const {
  for (int a = 0; a < 3; ++a) lo[a] = lo_[a], hi[a] = hi_[a];
}

void HostGrid::rebuild_table(size_t min_cells, int threads) {
  // grow the table and compact the pool; cell contents are unchanged. The lists keep their order
  // of old slots; the keys claim their new slots in parallel, as a build's do.
  const int nt = thread_count(threads);
  ++table_rebuilds_;
  std::vector<uint64_t> ok;
  std::vector<uint32_t> os, oc;
  ok.swap(keys_);
  os.swap(start_);
  oc.swap(count_);
  std::vector<uint32_t> old_pool;
  old_pool.swap(pool_);
  const int64_t n_old = (int64_t)ok.size();
  std::vector<uint64_t> at(n_old + 1, 0);  // where each old slot's list goes
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t s = 0; s < n_old; ++s) at[s + 1] = ok[s] == kEmptyKey ? 0 : oc[s];
  uint64_t cells = 0;
  for (int64_t s = 0; s < n_old; ++s) {
    cells += at[s + 1] > 0;
    at[s + 1] += at[s];
  }
  mask_ = (uint32_t)(next_pow2(2 * min_cells + 1) - 1);
  keys_.assign((size_t)mask_ + 1, kEmptyKey);
  start_.assign((size_t)mask_ + 1, 0);
  count_.assign((size_t)mask_ + 1, 0);
  cap_.assign((size_t)mask_ + 1, 0);
  pool_.resize(at[n_old]);
  n_cells_ = cells;
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t s = 0; s < n_old; ++s) {
    if (ok[s] == kEmptyKey || oc[s] == 0) continue;
    bool claimed;
    const uint32_t h = claim_slot(keys_, mask_, ok[s], &claimed);
    start_[h] = (uint32_t)at[s];
    count_[h] = cap_[h] = oc[s];
    std::copy(old_pool.begin() + os[s], old_pool.begin() + os[s] + oc[s], pool_.begin() + at[s]);
  }
}

const HostBvh& HostGrid::bvh(int threads) const {
  refuse_if_broken();
  if (!bvh_ready_) {  // after an update the same triangles moved: the same tree, new boxes
    bvh_.refit(tri_.data(), n_faces_, objects(), threads);
    bvh_ready_ = true;
  }
  return bvh_;
}

int64_t HostGrid::update(const float* vertices, int64_t n_vertices, int threads) {
  refuse_if_broken();
  if (n_vertices != n_vertices_) throw std::invalid_argument("update: vertex count changed (" + std::to_string(n_vertices) + " != " + std::to_string(n_vertices_) + ")");
  const int nt = thread_count(threads);
  // refuse before changing anything: a failed update leaves the grid as it was (the check, in
  // the same parallel pass as the moved flags, names the first vertex too far)
  std::vector<uint8_t> vmoved(n_vertices, 0);
  int64_t first_far = n_vertices;
#pragma omp parallel for num_threads(nt) schedule(static) reduction(min : first_far)
  for (int64_t v = 0; v < n_vertices; ++v) {
    for (int a = 0; a < 3; ++a) {
      const double c = ((double)vertices[3 * v + a] - (double)origin_[a]) / (double)cell_;
      if (!(std::abs(c) < kMaxCellsPerAxis) && v < first_far) first_far = v;
    }
    vmoved[v] = std::memcmp(vertices + 3 * v, verts_.data() + 3 * v, 3 * sizeof(float)) != 0;
  }
  if (first_far < n_vertices)
    throw std::invalid_argument("update: vertex " + std::to_string(first_far) +
                                " moved more than 2^19 cells away from the grid's origin");
  clear_dirty();
  std::vector<int32_t> moved;
  for (int64_t t = 0; t < n_faces_; ++t) {
    const int32_t* f = faces_.data() + 3 * t;
    if (vmoved[f[0]] || vmoved[f[1]] || vmoved[f[2]]) moved.push_back((int32_t)t);
  }
  if (moved.empty()) return 0;
  bvh_ready_ = false;
  bool relaid = false;  // the table rebuilt below (grown, or compacted)
  const GridView g = view();
  const int64_t m = (int64_t)moved.size();
  // (cell, triangle) pairs of the moved triangles with corners corners_of(i), each binned within
  // the cell range range_of(i): per-triangle counts, prefix sums, then the pairs
  auto bin = [&](auto corners_of, auto range_of) {
    // dynamic: a few large triangles can hold most of the cells (40 triangles over 2.5M cells:
    // 0.74-0.91 s a pass statically scheduled on two threads, 0.55-0.81 s so)
    std::vector<uint64_t> off(m + 1, 0);
    std::vector<uint64_t> masks(m);
    const BoxCells cells{g};
#pragma omp parallel for num_threads(nt) schedule(dynamic, 1)
    for (int64_t i = 0; i < m; ++i) {
      const int* r = range_of(i);
      off[i + 1] = (uint64_t)cells.count(corners_of(i), r, r + 3, &masks[i]);
    }
    for (int64_t i = 0; i < m; ++i) off[i + 1] += off[i];
    check_entry_count(off[m]);
    require_memory(off[m] * 2 * sizeof(KeyTri), "the cells of " + std::to_string(m) + " moved triangles (" +
                   std::to_string(off[m]) + " (cell, triangle) entries)", "choose a larger cell size");
    std::vector<KeyTri> pairs(off[m]);
#pragma omp parallel for num_threads(nt) schedule(dynamic, 1)
    for (int64_t i = 0; i < m; ++i) {
      const uint32_t t = (uint32_t)moved[i];
      const int* r = range_of(i);
      uint64_t k = off[i];
      cells.each(corners_of(i), r, r + 3, masks[i], [&](int x, int y, int z) { pairs[k++] = KeyTri{cell_key(x, y, z), t}; });
    }
    return pairs;
  };
  // the cells each moved triangle leaves: binned as it was (old positions, old ranges), or as the
  // last update binned them when they are the same triangles
  const bool same = moved == bins_moved_;
  std::vector<KeyTri> rem = same ? bins_
                                 : bin([&](int64_t i) { return (const float*)tri_.data() + 9 * (size_t)moved[i]; },
                                       [&](int64_t i) { return (const int*)tri_range_.data() + 6 * (size_t)moved[i]; });
  // the cells they enter, binned from their new corners before anything changes: an update
  // refused here (too many entries, too little memory) leaves the grid as it was
  std::vector<float> new_tri(9 * (size_t)m);
  std::vector<int32_t> new_range(6 * m);
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t i = 0; i < m; ++i) {
    float* p = new_tri.data() + 9 * i;
    gather_corners(vertices, faces_.data(), moved[i], p);
    int* r = new_range.data() + 6 * i;
    triangle_cells(g, load_v3(p), load_v3(p + 3), load_v3(p + 6), r, r + 3);
  }
  // a triangle stretched far past the cell (a vertex flung away) can cover billions of cells,
  // which counting alone would take minutes to find out: refuse from its area first, as a build does
  check_entries_lower_bound(new_tri.data(), m, cell_, 2 * sizeof(KeyTri), true);
  std::vector<KeyTri> ins = bin([&](int64_t i) { return (const float*)new_tri.data() + 9 * i; },
                                [&](int64_t i) { return (const int*)new_range.data() + 6 * i; });
  if (!same) sort_by_cell(rem, nt);  // both binned in triangle order, as sort_by_cell needs
  sort_by_cell(ins, nt);
  // the dirty cells: every cell a moved triangle left or entered
  std::vector<uint64_t> dirty_keys;
  dirty_keys.reserve(rem.size() + ins.size());
  {
    size_t i = 0, j = 0;
    while (i < rem.size() || j < ins.size()) {
      uint64_t k;
      if (j >= ins.size() || (i < rem.size() && rem[i].key <= ins[j].key)) k = rem[i].key;
      else k = ins[j].key;
      if (dirty_keys.empty() || dirty_keys.back() != k) dirty_keys.push_back(k);
      while (i < rem.size() && rem[i].key == k) ++i;
      while (j < ins.size() && ins[j].key == k) ++j;
    }
  }
  // What the pool may grow by, bounded before anything changes (the lists' starts are 32-bit, and
  // the memory must be there): a dirty cell that outgrows its room moves to a new place of twice
  // its new length, which is at most its old length plus what enters it; the table's rebuild only
  // compacts the pool.
  size_t fresh = 0;  // cells that have no slot yet
  // each dirty cell's slot, -1 for a cell without one: kept for the claims below, which then look
  // up only the fresh cells unless the table is re-laid in between
  std::vector<int64_t> slot(dirty_keys.size());
  {
    uint64_t kept = 0;
#pragma omp parallel for num_threads(nt) schedule(static) reduction(+ : kept, fresh)
    for (size_t c = 0; c < dirty_keys.size(); ++c) {
      prefetch_home(keys_, mask_, dirty_keys, c + kProbeLead);
      int xyz[3];
      key_cell(dirty_keys[c], xyz);
      const int64_t sl = find_slot(keys_.data(), mask_, xyz[0], xyz[1], xyz[2]);
      slot[c] = sl;
      if (sl >= 0) kept += count_[sl];
      else ++fresh;
    }
    const uint64_t bound = 2 * (kept + (uint64_t)ins.size());
    check_entry_count((uint64_t)pool_.size() + bound);
    require_memory(bound * sizeof(uint32_t),
                   "the lists of " + std::to_string(dirty_keys.size()) + " dirty cells (up to " + std::to_string(bound) +
                       " entries)",
                   "choose a larger cell size");
  }
  // their corners as they were (moved_tri_[1]) and as they are ([0]), for moved_triangles
  auto keep_corners = [&](std::vector<float>& out) {
    out.resize(9 * (size_t)m);
    for (int64_t i = 0; i < m; ++i)
      std::copy(tri_.data() + 9 * (size_t)moved[i], tri_.data() + 9 * (size_t)moved[i] + 9, out.data() + 9 * i);
  };
  // From here on the grid changes: an exception past this point (an allocation) marks it broken.
  struct Unfinished {
    bool& broken;
    bool done = false;
    ~Unfinished() {
      if (!done) broken = true;
    }
  } unfinished{broken_};
  moved_ = moved;
  keep_corners(moved_tri_[1]);
  moved_obj_.assign(has_objects_ ? m : 0, 0);
  for (int64_t i = 0; has_objects_ && i < m; ++i) moved_obj_[i] = tri_object_[moved[i]];
  // the new positions
  std::memcpy(verts_.data(), vertices, sizeof(float) * 3 * n_vertices);
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t i = 0; i < m; ++i) std::copy(new_tri.data() + 9 * i, new_tri.data() + 9 * i + 9, tri_.data() + 9 * (size_t)moved[i]);
  moved_tri_[0] = std::move(new_tri);
  if (fail_next_update_) {  // the tests' fault: the corners moved, the lists not yet
    fail_next_update_ = false;
    throw std::bad_alloc();
  }
  bins_moved_ = moved;
  bins_ = ins;
  dirty_keys_ = std::move(dirty_keys);
  // cells entered for the first time get a slot (grow the table past half full; the cells that
  // have one already do not count, or most updates of a small grid re-laid its table)
  if (2 * (n_cells_ + fresh) > (uint64_t)mask_ + 1) {
    rebuild_table(n_cells_ + fresh, threads);
    relaid = true;
  }
  // the cells' slots, in parallel: a cell not in the table yet claims one (the dirty keys are
  // distinct, so no two threads claim for the same cell)
  uint64_t added = 0;
  const uint32_t fresh_start = (uint32_t)pool_.size();
#pragma omp parallel for num_threads(nt) schedule(static) reduction(+ : added)
  for (int64_t c = 0; c < (int64_t)dirty_keys_.size(); ++c) {
    if (!relaid && slot[c] >= 0) continue;  // found above, and where it was
    prefetch_home(keys_, mask_, dirty_keys_, c + kProbeLead);
    bool claimed;
    const uint32_t h = claim_slot(keys_, mask_, dirty_keys_[c], &claimed);
    if (claimed) {
      start_[h] = fresh_start;
      count_[h] = cap_[h] = 0;
      ++added;
    }
    slot[c] = h;
  }
  n_cells_ += added;

  // per dirty cell: its new list = old list without the removed triangles, plus the inserted ones
  const size_t nd = dirty_keys_.size();
  std::vector<size_t> rb(nd + 1), ib(nd + 1);
  {
    size_t i = 0, j = 0;
    for (size_t c = 0; c < nd; ++c) {
      rb[c] = i;
      ib[c] = j;
      while (i < rem.size() && rem[i].key == dirty_keys_[c]) ++i;
      while (j < ins.size() && ins[j].key == dirty_keys_[c]) ++j;
    }
    rb[nd] = i;
    ib[nd] = j;
  }
  // The slots are spread over the table by the hash, so these loops wait on memory: ask for the
  // slot kSlotLead cells ahead while this one is worked on.
  constexpr int64_t kSlotLead = 16;
  auto prefetch_slot = [&](const std::vector<int64_t>& sl, int64_t c, size_t n) {
    if (c >= (int64_t)n) return;
    __builtin_prefetch(&count_[sl[c]]);
    __builtin_prefetch(&start_[sl[c]]);
    __builtin_prefetch(&cap_[sl[c]]);
  };
  std::vector<uint32_t> new_count(nd);
  std::vector<uint64_t> grow(nd + 1, 0);
#pragma omp parallel for num_threads(nt) schedule(dynamic, 64)
  for (int64_t c = 0; c < (int64_t)nd; ++c) {
    prefetch_slot(slot, c + kSlotLead, nd);
    const int64_t s = slot[c];
    const uint32_t kept = count_[s] - (uint32_t)(rb[c + 1] - rb[c]);
    new_count[c] = kept + (uint32_t)(ib[c + 1] - ib[c]);
    grow[c + 1] = new_count[c] > cap_[s] ? 2 * (uint64_t)new_count[c] : 0;
  }
  for (size_t c = 0; c < nd; ++c) grow[c + 1] += grow[c];
  const size_t base = pool_.size();
  // within the bound checked before the grid changed (a guard: it cannot fire)
  check_entry_count(base + grow[nd]);
  pool_.resize(base + grow[nd]);
#pragma omp parallel num_threads(nt)
  {
    std::vector<uint32_t> list;  // one per thread, not one per cell
#pragma omp for schedule(dynamic, 64)
    for (int64_t c = 0; c < (int64_t)nd; ++c) {
      prefetch_slot(slot, c + kSlotLead, nd);
      const int64_t s = slot[c];
      list.clear();
      const KeyTri* r0 = rem.data() + rb[c];
      const KeyTri* r1 = rem.data() + rb[c + 1];
      for (uint32_t i = 0; i < count_[s]; ++i) {
        const uint32_t t = pool_[start_[s] + i];
        const bool removed = std::binary_search(r0, r1, KeyTri{dirty_keys_[c], t});
        if (!removed) list.push_back(t);
      }
      for (size_t j = ib[c]; j < ib[c + 1]; ++j) list.push_back(ins[j].tri);
      if (list.size() > cap_[s]) {
        start_[s] = (uint32_t)(base + grow[c]);
        cap_[s] = (uint32_t)(grow[c + 1] - grow[c]);
      }
      std::copy(list.begin(), list.end(), pool_.begin() + start_[s]);
      count_[s] = (uint32_t)list.size();
    }
  }
  for (int64_t i = 0; i < m; ++i) {
    int* o = tri_range_.data() + 6 * (size_t)moved[i];
    const int* r = new_range.data() + 6 * i;
    for (int a = 0; a < 6; ++a) o[a] = r[a];
    for (int a = 0; a < 3; ++a) lo_[a] = std::min(lo_[a], r[a]), hi_[a] = std::max(hi_[a], r[a + 3]);
  }
  // cells that became occupied: zero in the field, and the distances around them shrink
  {
    int nlo[3] = {INT32_MAX, INT32_MAX, INT32_MAX}, nhi[3] = {INT32_MIN, INT32_MIN, INT32_MIN};
    bool any = false;
    for (size_t c = 0; c < nd; ++c) {
      if (count_[slot[c]] == 0) continue;
      int xyz[3];
      key_cell(dirty_keys_[c], xyz);
      if (set_occupied(xyz[0], xyz[1], xyz[2])) {
        any = true;
        for (int a = 0; a < 3; ++a) nlo[a] = std::min(nlo[a], xyz[a]), nhi[a] = std::max(nhi[a], xyz[a]);
      }
    }
    if (any) {
      for (int a = 0; a < 3; ++a) nlo[a] -= kMaxSkip, nhi[a] += kMaxSkip;
      refresh_distance(nlo, nhi, threads);
    }
    changed_dist_ = any;
  }
  if (pool_.size() > 4 * (size_t)stats_.entries + (1u << 16)) {
    rebuild_table(n_cells_, threads);
    stats_.entries = pool_.size();
    relaid = true;
  }
  ++generation_;
  changed_all_ = relaid;
  changed_slots_.assign(slot.begin(), slot.end());
  changed_tris_ = moved;

  // the dirty set as a small hash set with its bounding box
  dirty_mask_ = (uint32_t)(next_pow2(2 * nd + 1) - 1);
  dirty_table_.assign((size_t)dirty_mask_ + 1, kEmptyKey);
  dirty_start_.assign((size_t)dirty_mask_ + 1, 0u);
  dirty_count_.assign((size_t)dirty_mask_ + 1, 0u);
  // with, per cell, the moved triangles that entered it (ins is sorted by cell): an open ray of a
  // receiver that stayed can only be blocked now by one of these (trace.h, blocked_by_moved)
  dirty_pool_.resize(ins.size());
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t j = 0; j < (int64_t)ins.size(); ++j) dirty_pool_[j] = ins[j].tri;
  // each cell inserted once, in parallel (claim_slot)
  int dlo[3] = {INT32_MAX, INT32_MAX, INT32_MAX}, dhi[3] = {INT32_MIN, INT32_MIN, INT32_MIN};
#pragma omp parallel for num_threads(nt) schedule(static) reduction(min : dlo[:3]) reduction(max : dhi[:3])
  for (int64_t c = 0; c < (int64_t)nd; ++c) {
    prefetch_home(dirty_table_, dirty_mask_, dirty_keys_, c + kProbeLead);
    bool claimed;
    const uint32_t h = claim_slot(dirty_table_, dirty_mask_, dirty_keys_[c], &claimed);
    int xyz[3];
    key_cell(dirty_keys_[c], xyz);
    dirty_start_[h] = (uint32_t)ib[c];
    dirty_count_[h] = (uint32_t)(ib[c + 1] - ib[c]);
    for (int a = 0; a < 3; ++a) dlo[a] = std::min(dlo[a], xyz[a]), dhi[a] = std::max(dhi[a], xyz[a]);
  }
  for (int a = 0; a < 3; ++a) dlo_[a] = dlo[a], dhi_[a] = dhi[a];
  build_dirty_distance(threads);
  bound_dirty();
  unfinished.done = true;
  return m;
}

void HostGrid::bound_dirty() {
  dsr_ = -1.0;
  if (dirty_keys_.empty()) return;
  const double cell = (double)cell_;
  auto centre = [&](uint64_t k, double* p) {
    int xyz[3];
    key_cell(k, xyz);
    for (int a = 0; a < 3; ++a) p[a] = (double)origin_[a] + ((double)xyz[a] + 0.5) * cell;
  };
  auto d2 = [](const double* a, const double* b) {
    return (a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1]) + (a[2] - b[2]) * (a[2] - b[2]);
  };
  // Ritter (1990): from the farthest pair of centres, grown over every centre left outside
  double p[3], q[3] = {0, 0, 0}, t[3], best = -1.0;
  centre(dirty_keys_[0], p);
  for (uint64_t k : dirty_keys_) {
    centre(k, t);
    if (d2(t, p) > best) best = d2(t, p), q[0] = t[0], q[1] = t[1], q[2] = t[2];
  }
  best = -1.0;
  for (uint64_t k : dirty_keys_) {
    centre(k, t);
    if (d2(t, q) > best) best = d2(t, q), p[0] = t[0], p[1] = t[1], p[2] = t[2];
  }
  double c[3] = {0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1]), 0.5 * (p[2] + q[2])};
  double r = 0.5 * std::sqrt(d2(p, q));
  for (uint64_t k : dirty_keys_) {
    centre(k, t);
    const double d = std::sqrt(d2(t, c));
    if (d > r) {
      const double nr = 0.5 * (r + d);
      for (int a = 0; a < 3; ++a) c[a] += (t[a] - c[a]) * (nr - r) / d;
      r = nr;
    }
  }
  // the cells whole: half a cell's diagonal more, and a margin far above the rounding of the above
  r = (r + 0.8660254037844387 * cell) * (1.0 + 1e-9) + 1e-6 * cell;
  // the box's sphere, when it is smaller
  double bc[3], half2 = 0.0;
  for (int a = 0; a < 3; ++a) {
    const double lo = (double)origin_[a] + (double)dlo_[a] * cell, hi = (double)origin_[a] + (double)(dhi_[a] + 1) * cell;
    bc[a] = 0.5 * (lo + hi);
    half2 += 0.25 * (hi - lo) * (hi - lo);
  }
  if (std::sqrt(half2) <= r) {
    for (int a = 0; a < 3; ++a) c[a] = bc[a];
    r = std::sqrt(half2);
  }
  for (int a = 0; a < 3; ++a) dsc_[a] = c[a];
  dsr_ = r;
}

std::vector<uint8_t> HostGrid::distance_field(int which, int* lo, int* dims) const {
  const std::vector<uint8_t>& f = which == 0 ? dist_ : dirty_dist_;
  const int* o = which == 0 ? olo_ : dolo_;
  const int* d = which == 0 ? odims_ : ddims_;
  for (int a = 0; a < 3; ++a) lo[a] = o[a], dims[a] = f.empty() ? 0 : d[a];
  std::vector<uint8_t> out(f.empty() ? 0 : (size_t)d[0] * d[1] * d[2]);
  for (int z = 0; z < dims[2]; ++z)
    for (int y = 0; y < dims[1]; ++y)
      for (int x = 0; x < dims[0]; ++x) out[((size_t)z * d[1] + y) * d[0] + x] = f[field_index(x, y, z, d)];
  return out;
}

void HostGrid::build_dirty_distance(int threads) {
  // the distance field of the dirty set over its box (plus a margin): rays that cannot meet a
  // dirty cell are found by skipping through it, as occluded_grid skips empty space
  dirty_dist_.clear();
  for (int a = 0; a < 3; ++a) ddims_[a] = 0, dolo_[a] = dlo_[a];
  if (dirty_keys_.empty()) return;
  uint64_t total = 1;
  for (int a = 0; a < 3; ++a) {
    dolo_[a] = dlo_[a] - 1;
    ddims_[a] = (dhi_[a] - dlo_[a] + 3 + 3) & ~3;
    total *= (uint64_t)ddims_[a];
  }
  if (total > (1ull << 26)) {
    for (int a = 0; a < 3; ++a) ddims_[a] = 0;
    return;
  }
  dirty_dist_.assign(total, (uint8_t)kMaxSkip);
  for (uint64_t k : dirty_keys_) {
    int c[3];
    key_cell(k, c);
    dirty_dist_[field_index(c[0] - dolo_[0], c[1] - dolo_[1], c[2] - dolo_[2], ddims_)] = 0;
  }
  const int r0[3] = {0, 0, 0};
  const int r1[3] = {ddims_[0] - 1, ddims_[1] - 1, ddims_[2] - 1};
  chessboard_transform(dirty_dist_.data(), ddims_, r0, r1, threads);
}

}  // namespace sdprt
