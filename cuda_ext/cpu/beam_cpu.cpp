#include "beam_cpu.h"

#include <omp.h>

#if defined(__SSE2__)
#include <xmmintrin.h>
#endif

#include <algorithm>
#include <cmath>

namespace sdprt {

void HostBvh::build(const float* tri, int64_t n_faces, const int32_t* tri_object, int threads) {
  const int64_t nl = (n_faces + kLeaf - 1) / kLeaf;
  leaves_ = 1;
  while (leaves_ < nl) leaves_ <<= 1;
  box_.assign(8 * 2 * (size_t)leaves_, 0.f);
  obj_.assign(2 * (size_t)leaves_, kEmpty);
  float M = 0.f;
  const int nt = threads > 0 ? threads : omp_get_max_threads();
#pragma omp parallel for num_threads(nt) schedule(static) reduction(max : M)
  for (int64_t j = 0; j < nl; ++j) {
    const int64_t t0 = j * kLeaf, t1 = std::min<int64_t>(t0 + kLeaf, n_faces);
    float lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
    int32_t ob = tri_object ? tri_object[t0] : -1;
    for (int64_t t = t0; t < t1; ++t) {
      if (tri_object && tri_object[t] != ob) ob = kMixed;
      for (int c = 0; c < 9; ++c) {
        const float v = tri[9 * t + c];
        lo[c % 3] = min_(lo[c % 3], v);
        hi[c % 3] = max_(hi[c % 3], v);
        M = max_(M, absf(v));
      }
    }
    float* b = box_.data() + 8 * (size_t)(leaves_ + j);
    for (int a = 0; a < 3; ++a) b[a] = lo[a], b[4 + a] = hi[a];
    obj_[leaves_ + j] = ob;
  }
  for (int64_t n = leaves_ - 1; n >= 1; --n) {
    const int64_t a = 2 * n, c = 2 * n + 1;
    float* b = box_.data() + 8 * (size_t)n;
    const float* ba = box_.data() + 8 * (size_t)a;
    const float* bc = box_.data() + 8 * (size_t)c;
    if (obj_[a] == kEmpty && obj_[c] == kEmpty) continue;
    if (obj_[c] == kEmpty || obj_[a] == kEmpty) {
      const int64_t s = obj_[c] == kEmpty ? a : c;
      std::copy(box_.data() + 8 * (size_t)s, box_.data() + 8 * (size_t)s + 8, b);
      obj_[n] = obj_[s];
      continue;
    }
    for (int i = 0; i < 3; ++i) b[i] = min_(ba[i], bc[i]), b[4 + i] = max_(ba[4 + i], bc[4 + i]);
    obj_[n] = obj_[a] == obj_[c] ? obj_[a] : kMixed;
  }
  max_coord_ = M;
}

namespace {

// The rays of `m` that near_range_may_hit lets reach range r, four rays at a time in SSE2 (the
// same comparisons; lanes past the beam's rays hold NaN, which no comparison passes).
uint32_t rays_in_range(const Beam& b, const FrameRange& r, float pad, uint32_t m) {
#if defined(__SSE2__)
  const __m128 x0 = _mm_set1_ps(r.x0 - pad), x1 = _mm_set1_ps(r.x1 + pad);
  const __m128 y0 = _mm_set1_ps(r.y0 - pad), y1 = _mm_set1_ps(r.y1 + pad), h1 = _mm_set1_ps(r.h1);
  uint32_t out = 0;
  for (int i = 0; i < 32; i += 4) {
    if (!((m >> i) & 15u)) continue;
    const __m128 X = _mm_load_ps(b.X + i), Y = _mm_load_ps(b.Y + i), H = _mm_load_ps(b.H + i);
    const __m128 in = _mm_and_ps(_mm_and_ps(_mm_cmpge_ps(X, x0), _mm_cmple_ps(X, x1)),
                                 _mm_and_ps(_mm_and_ps(_mm_cmpge_ps(Y, y0), _mm_cmple_ps(Y, y1)), _mm_cmplt_ps(H, h1)));
    out |= (uint32_t)_mm_movemask_ps(in) << i;
  }
  return out & m;
#else
  uint32_t out = 0;
  for (uint32_t k = m; k; k &= k - 1) {
    const int i = __builtin_ctz(k);
    if (near_range_may_hit(r, pad, b.X[i], b.Y[i], b.H[i])) out |= 1u << i;
  }
  return out;
#endif
}

// The far side for a range and the rays of m (bounded rays only): sweep_depth_may_hit's, for the
// nearest origin of them all.
bool far_side_may_hit(const Beam& b, const FrameRange& r, uint32_t m) {
  if (b.f.ray.tmax == INFINITY) return true;
  float hmax = -INFINITY;
  for (; m; m &= m - 1) hmax = max_(hmax, b.H[__builtin_ctz(m)]);
  const double gap = ((double)r.h0 - (double)hmax) * (double)absf(b.f.ray.sz);
  return !(gap > (double)b.f.ray.tmax * 1.0001 + 1e-30);
}

}  // namespace

uint32_t beam_occluded(const HostBvh& bvh, const float* tri, const int32_t* tri_object, int64_t n_faces,
                       const Beam& beam, int exclude, float pad, BeamCounters& cnt, uint32_t rays,
                       uint32_t* tested) {
  uint32_t met = 0;
  if (tested) *tested = 0;
  if (beam.n <= 0 || bvh.n_leaves() == 0) return 0;
  const SweepFrame& f = beam.f;
  uint32_t active = (beam.n == 32 ? ~0u : (1u << beam.n) - 1u) & rays, occluded = 0;
  if (!active) return 0;
  const int64_t leaves = bvh.n_leaves();
  struct Item {
    int64_t node;
    uint32_t rays;
  } stack[128];
  int sp = 0;
  stack[sp++] = {1, active};
  while (sp > 0) {
    const Item it = stack[--sp];
    const int64_t node = it.node;
    const int32_t ob = bvh.object(node);
    if (ob == HostBvh::kEmpty || (exclude >= 0 && ob == exclude)) continue;
    ++cnt.nodes_visited;
    const float* b = bvh.box(node);
    const FrameRange br = frame_range_of_box(f, b, b + 4);
    const uint32_t m = rays_in_range(beam, br, pad, it.rays & active);
    if (!m || !far_side_may_hit(beam, br, m)) continue;
    if (node < leaves) {
      stack[sp++] = {2 * node + 1, m};
      stack[sp++] = {2 * node, m};
      continue;
    }
    const int64_t t0 = (node - leaves) * HostBvh::kLeaf, t1 = std::min<int64_t>(t0 + HostBvh::kLeaf, n_faces);
    uint32_t hit = 0;
    for (int64_t t = t0; t < t1; ++t) {
      if (!counts_as_occluder(tri_object, (uint32_t)t, exclude)) continue;
      const float* p = tri + 9 * (size_t)t;
      const FrameRange r = frame_range_of_triangle(f, p);
      for (uint32_t k = rays_in_range(beam, r, pad, m & ~hit); k; k &= k - 1) {
        const int i = __builtin_ctz(k);
        ++cnt.tri_tests;
        met |= 1u << i;
        if (hit_any(beam.ray[i], p)) hit |= 1u << i;
      }
    }
    if (hit) {
      occluded |= hit;
      active &= ~hit;
      if (!active) break;
    }
  }
  if (tested) *tested = met;
  return occluded;
}

}  // namespace sdprt
