#include "beam_cpu.h"
#include "threads_cpu.h"

#include <omp.h>

#if defined(__SSE2__)
#include <xmmintrin.h>
#endif

#include <algorithm>
#include <atomic>
#include <cmath>

namespace sdprt {

namespace {

double half_area(const float* lo, const float* hi) {
  const double x = (double)hi[0] - lo[0], y = (double)hi[1] - lo[1], z = (double)hi[2] - lo[2];
  return (x < 0 || y < 0 || z < 0) ? 0.0 : x * y + y * z + z * x;
}

}  // namespace

namespace {

constexpr int kBins = 16;
constexpr int kMaxDepth = 60;     // the beams' traversal stack holds 128
constexpr int32_t kTaskSize = 4096;  // subtrees at least this large are built as tasks of their own

struct BvhBuild {
  const std::vector<float>& tb;   // per triangle its box, lo xyz hi xyz
  const std::vector<float>& cen;  // and centroid
  uint32_t* prims;
  int32_t* first;
  int32_t* count;
  std::atomic<int32_t>& next;  // the next free node: children are made after their parent

  // Node `node` holds prims[f0, f0 + n): a leaf, or split at the best of kBins - 1 planes across
  // its centroids' largest extent by the surface-area heuristic (halves by position in the list
  // when its centroids coincide or no plane parts them).
  void split(int32_t node, int32_t f0, int32_t n, int depth) {
    first[node] = f0;
    count[node] = n;
    if (n <= HostBvh::kLeaf || depth >= kMaxDepth) return;
    float clo[3] = {INFINITY, INFINITY, INFINITY}, chi[3] = {-INFINITY, -INFINITY, -INFINITY};
    for (int32_t i = f0; i < f0 + n; ++i)
      for (int a = 0; a < 3; ++a) clo[a] = min_(clo[a], cen[3 * prims[i] + a]), chi[a] = max_(chi[a], cen[3 * prims[i] + a]);
    int a = 0;
    for (int c = 1; c < 3; ++c)
      if (chi[c] - clo[c] > chi[a] - clo[a]) a = c;
    int32_t mid = f0 + n / 2;
    if (chi[a] > clo[a]) {
      const float scale = kBins / (chi[a] - clo[a]);
      auto bin = [&](uint32_t t) { return min_(kBins - 1, (int)((cen[3 * t + a] - clo[a]) * scale)); };
      float blo[kBins][3], bhi[kBins][3];
      int bn[kBins] = {0};
      for (int j = 0; j < kBins; ++j)
        for (int c = 0; c < 3; ++c) blo[j][c] = INFINITY, bhi[j][c] = -INFINITY;
      for (int32_t i = f0; i < f0 + n; ++i) {
        const uint32_t t = prims[i];
        const int j = bin(t);
        ++bn[j];
        for (int c = 0; c < 3; ++c) blo[j][c] = min_(blo[j][c], tb[6 * t + c]), bhi[j][c] = max_(bhi[j][c], tb[6 * t + 3 + c]);
      }
      double right_cost[kBins];
      float rlo[3] = {INFINITY, INFINITY, INFINITY}, rhi[3] = {-INFINITY, -INFINITY, -INFINITY};
      int rn = 0;
      for (int j = kBins - 1; j > 0; --j) {
        rn += bn[j];
        for (int c = 0; c < 3; ++c) rlo[c] = min_(rlo[c], blo[j][c]), rhi[c] = max_(rhi[c], bhi[j][c]);
        right_cost[j] = half_area(rlo, rhi) * rn;
      }
      float llo[3] = {INFINITY, INFINITY, INFINITY}, lhi[3] = {-INFINITY, -INFINITY, -INFINITY};
      int ln = 0, plane = -1;
      double best = INFINITY;
      for (int j = 0; j < kBins - 1; ++j) {  // the plane after bin j
        ln += bn[j];
        for (int c = 0; c < 3; ++c) llo[c] = min_(llo[c], blo[j][c]), lhi[c] = max_(lhi[c], bhi[j][c]);
        if (ln == 0 || ln == n) continue;
        const double cst = half_area(llo, lhi) * ln + right_cost[j + 1];
        if (cst < best) best = cst, plane = j;
      }
      if (plane >= 0)
        mid = (int32_t)(std::partition(prims + f0, prims + f0 + n, [&](uint32_t t) { return bin(t) <= plane; }) - prims);
    }
    const int32_t l = next.fetch_add(2);
    first[node] = l;
    count[node] = 0;
    if (n >= kTaskSize) {
#pragma omp task default(shared) firstprivate(l, f0, mid, depth)
      split(l, f0, mid - f0, depth + 1);
    } else {
      split(l, f0, mid - f0, depth + 1);
    }
    split(l + 1, mid, f0 + n - mid, depth + 1);
#pragma omp taskwait
  }
};

}  // namespace

void HostBvh::build(const float* tri, int64_t n_faces, const int32_t* tri_object, int threads) {
  ++builds_;
  prims_.resize(n_faces);
  if (n_faces == 0) {
    box_.clear();
    obj_.clear();
    first_.clear();
    count_.clear();
    max_coord_ = 0.f;
    built_cost_ = 0.0;
    return;
  }
  const int nt = thread_count(threads);
  // per triangle its box and centroid
  std::vector<float> tb(6 * (size_t)n_faces), cen(3 * (size_t)n_faces);
#pragma omp parallel for num_threads(nt) schedule(static)
  for (int64_t t = 0; t < n_faces; ++t) {
    prims_[t] = (uint32_t)t;
    float* b = tb.data() + 6 * t;
    for (int a = 0; a < 3; ++a) {
      const float* p = tri + 9 * t + a;
      b[a] = min_(min_(p[0], p[3]), p[6]);
      b[3 + a] = max_(max_(p[0], p[3]), p[6]);
      cen[3 * t + a] = 0.5f * b[a] + 0.5f * b[3 + a];
    }
  }
  // at most 2 F - 1 nodes (every leaf holds a triangle)
  const size_t cap = 2 * (size_t)n_faces;
  first_.assign(cap, 0);
  count_.assign(cap, 0);
  std::atomic<int32_t> next{1};
  BvhBuild bb{tb, cen, prims_.data(), first_.data(), count_.data(), next};
#pragma omp parallel num_threads(nt)
#pragma omp single
  bb.split(0, 0, (int32_t)n_faces, 0);
  const int32_t nodes = next.load();
  first_.resize(nodes);
  count_.resize(nodes);
  obj_.assign(nodes, 0);
  box_.assign(8 * (size_t)nodes, 0.f);
  boxes_bottom_up(tri, tri_object);
  built_cost_ = cost();
}

void HostBvh::boxes_bottom_up(const float* tri, const int32_t* tri_object) {
  float M = 0.f;
  // children are created after their parent: from the last node back, a node's children are done
  for (int64_t node = n_nodes() - 1; node >= 0; --node) {
    float* b = box_.data() + 8 * (size_t)node;
    if (count_[node] > 0) {
      float lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
      int32_t ob = tri_object ? tri_object[prims_[first_[node]]] : -1;
      for (int32_t i = first_[node]; i < first_[node] + count_[node]; ++i) {
        const uint32_t t = prims_[i];
        if (tri_object && tri_object[t] != ob) ob = kMixed;
        for (int c = 0; c < 9; ++c) {
          const float v = tri[9 * (size_t)t + c];
          lo[c % 3] = min_(lo[c % 3], v);
          hi[c % 3] = max_(hi[c % 3], v);
          M = max_(M, absf(v));
        }
      }
      for (int a = 0; a < 3; ++a) b[a] = lo[a], b[4 + a] = hi[a];
      obj_[node] = ob;
    } else {
      const int64_t l = first_[node], r = l + 1;
      const float* bl = box_.data() + 8 * (size_t)l;
      const float* br = box_.data() + 8 * (size_t)r;
      for (int a = 0; a < 3; ++a) b[a] = min_(bl[a], br[a]), b[4 + a] = max_(bl[4 + a], br[4 + a]);
      obj_[node] = obj_[l] == obj_[r] ? obj_[l] : kMixed;
    }
  }
  max_coord_ = M;
}

double HostBvh::cost() const {
  double c = 0.0;
  for (int64_t node = 0; node < n_nodes(); ++node) {
    const float* b = box(node);
    c += half_area(b, b + 4) * (count_[node] > 0 ? (double)count_[node] : 1.0);
  }
  return c;
}

void HostBvh::refit(const float* tri, int64_t n_faces, const int32_t* tri_object, int threads) {
  if (n_faces != this->n_faces() || n_nodes() == 0) return build(tri, n_faces, tri_object, threads);
  boxes_bottom_up(tri, tri_object);
  if (cost() > 1.5 * built_cost_) build(tri, n_faces, tri_object, threads);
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

uint32_t beam_occluded(const HostBvh& bvh, const float* tri, const int32_t* tri_object, const Beam& beam,
                       int exclude, float pad, BeamCounters& cnt, uint32_t rays, uint32_t* tested) {
  uint32_t met = 0;
  if (tested) *tested = 0;
  if (beam.n <= 0 || bvh.n_nodes() == 0) return 0;
  const SweepFrame& f = beam.f;
  uint32_t active = (beam.n == 32 ? ~0u : (1u << beam.n) - 1u) & rays, occluded = 0;
  if (!active) return 0;
  const uint32_t* prims = bvh.prims();
  struct Item {
    int64_t node;
    uint32_t rays;
  } stack[128];
  int sp = 0;
  stack[sp++] = {0, active};
  while (sp > 0) {
    const Item it = stack[--sp];
    const int64_t node = it.node;
    const int32_t ob = bvh.object(node);
    if (exclude >= 0 && ob == exclude) continue;  // the excluded object's alone
    ++cnt.nodes_visited;
    const float* b = bvh.box(node);
    const FrameRange br = frame_range_of_box(f, b, b + 4);
    const uint32_t m = rays_in_range(beam, br, pad, it.rays & active);
    if (!m || !far_side_may_hit(beam, br, m)) continue;
    if (!bvh.is_leaf(node)) {
      // The child whose box begins farther along the node first (the larger near end of its
      // depth range, frame_range_of_box's h0): the nearer holds more of the receivers' own
      // surface, which rarely blocks their rays, the farther what lies across from them. A
      // blocked ray then leaves the beam sooner (the bunny's bulge: 6% fewer triangle tests);
      // the order cannot change a bit (any hit), nor the leaves an open ray meets.
      const int64_t l = bvh.left(node);
      const float* b0 = bvh.box(l);
      const float* b1 = bvh.box(l + 1);
      const int64_t first = box_near_depth(f, b0, b0 + 4) > box_near_depth(f, b1, b1 + 4) ? l : l + 1;
      stack[sp++] = {2 * l + 1 - first, m};  // the other child, popped second
      stack[sp++] = {first, m};
      continue;
    }
    const int64_t p0 = bvh.first(node), p1 = p0 + bvh.count(node);
    uint32_t hit = 0;
    for (int64_t q = p0; q < p1; ++q) {
      const uint32_t t = prims[q];
      if (!counts_as_occluder(tri_object, t, exclude)) continue;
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
