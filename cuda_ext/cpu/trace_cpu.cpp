#include "trace_cpu.h"

#include <omp.h>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include <sdprt/trace.h>

#include <algorithm>
#include <cmath>

namespace sdprt {

void TraceStats::add(const TraceStats& o) {
  rays_traced += o.rays_traced;
  rays_skipped_hemisphere += o.rays_skipped_hemisphere;
  rays_skipped_mask += o.rays_skipped_mask;
  rays_skipped_clean += o.rays_skipped_clean;
  rays_moved_only += o.rays_moved_only;
  tri_tests += o.tri_tests;
  cells_visited += o.cells_visited;
  words_changed += o.words_changed;
  tri_repeats += o.tri_repeats;
}

namespace {

int thread_count(int threads) { return threads > 0 ? threads : omp_get_max_threads(); }

// The near field on the host (include/sdprt/trace.h has the concept and the per-triangle code):
// the ids of the triangles around a receiver, deduplicated, with their cones in arrays.
struct NearField {
  int box[6];
  std::vector<uint32_t> ids;
  std::vector<float> ax, ay, az, cmin;  // cone axis and threshold; cmin = -2 means always test
  std::vector<uint32_t> raw;

  void build(const GridView& g, V3 o, const double* n, int exclude) {
    ids.clear(); ax.clear(); ay.clear(); az.clear(); cmin.clear(); raw.clear();
    near_box(g, o, box);
    for (int z = box[2]; z <= box[5]; ++z)
      for (int y = box[1]; y <= box[4]; ++y)
        for (int x = box[0]; x <= box[3]; ++x) {
          if (empty_distance(g, x, y, z) != 0) continue;
          const int64_t slot = find_slot(g.keys, g.mask, x, y, z);
          if (slot < 0) continue;
          raw.insert(raw.end(), g.tri_index + g.start[slot], g.tri_index + g.start[slot] + g.count[slot]);
        }
    std::sort(raw.begin(), raw.end());
    raw.erase(std::unique(raw.begin(), raw.end()), raw.end());
    for (uint32_t t : raw) {
      if (!counts_as_occluder(g.tri_object, t, exclude)) continue;
      const NearCone k = near_cone(o, n, g.tri + 9 * (size_t)t);
      if (k.culled) continue;
      ids.push_back(t);
      ax.push_back(k.ax);
      ay.push_back(k.ay);
      az.push_back(k.az);
      cmin.push_back(k.cmin);
    }
  }

  bool occludes(const GridView& g, const RayPre& r, V3 d, TraceCounters& cnt) const {
    const size_t m = ids.size();
    for (size_t i = 0; i < m; ++i) {
      if (!near_may_hit(ax[i], ay[i], az[i], cmin[i], d)) continue;
      ++cnt.tri_tests;
      if (hit_any(r, g.tri + 9 * (size_t)ids[i])) return true;
    }
    return false;
  }
};

struct RayTracer {
  const GridView g;
  const Method method;
  const uint32_t n_tri;
  bool occluded(V3 o, V3 d, float tmax, int exclude, TraceCounters& c) const {
    if (method == Method::Grid) return occluded_grid(g, o, d, tmax, exclude, c);
    return occluded_brute(g.tri, g.tri_object, n_tri, o, d, tmax, exclude, c);
  }
};

}  // namespace

TraceStats trace_host(const HostGrid& grid, Method method, const Receivers& in, int64_t r0,
                      int64_t r1, uint32_t* bits, int threads) {
  const int W = words_per_vertex(in.n_dirs);
  const RayTracer tracer{grid.view(), method, (uint32_t)grid.n_faces()};
  const GridView& g = tracer.g;
  const bool use_grid = method == Method::Grid && g.hi[0] >= g.lo[0];
  std::vector<V3> dirf(in.n_dirs);
  for (int k = 0; k < in.n_dirs; ++k)
    dirf[k] = V3{(float)in.dirs[3 * k], (float)in.dirs[3 * k + 1], (float)in.dirs[3 * k + 2]};
  TraceStats total;
#pragma omp parallel num_threads(thread_count(threads))
  {
    TraceStats st;
    TraceCounters cnt;
    NearField near;
#pragma omp for schedule(dynamic, 16) nowait
    for (int64_t i = r0; i < r1; ++i) {
      const int64_t r = in.order ? in.order[i] : i;
      const double* n = in.nrm + 3 * r;
      const V3 o = receiver_origin(in.pos + 3 * r, n, in.scale);
      const int ex = in.exclude ? in.exclude[r] : -1;
      const uint32_t* m = in.mask ? in.mask + (size_t)r * W : nullptr;
      if (use_grid) near.build(g, o, n, ex);
      for (int w = 0; w < W; ++w) {
        uint32_t word = 0;
        const int k1 = min_(in.n_dirs, 32 * w + 32);
        for (int k = 32 * w; k < k1; ++k) {
          if (!in_front(n, in.dirs + 3 * k)) { ++st.rays_skipped_hemisphere; continue; }
          if (m && !get_bit(m, k)) { ++st.rays_skipped_mask; continue; }
          ++st.rays_traced;
          bool occ;
          if (use_grid) {
            const RayPre ray = make_ray(o, dirf[k], in.tmax);
            occ = near.occludes(g, ray, dirf[k], cnt) ||
                  occluded_grid_ray(g, ray, o, dirf[k], in.tmax, ex, near.box, cnt);
          } else {
            occ = tracer.occluded(o, dirf[k], in.tmax, ex, cnt);
          }
          if (!occ) word |= bit_mask(k);
        }
        bits[(size_t)r * W + w] = word;
      }
    }
    st.tri_tests = cnt.tri_tests;
    st.cells_visited = cnt.cells_visited;
    st.tri_repeats = cnt.tri_repeats;
#pragma omp critical
    total.add(st);
  }
  return total;
}

TraceStats retrace_host(const HostGrid& grid, const Receivers& in, const uint8_t* moved, int64_t r0,
                        int64_t r1, uint32_t* bits, std::vector<uint64_t>* changed, int threads) {
  const int W = words_per_vertex(in.n_dirs);
  const RayTracer tracer{grid.view(), Method::Grid, (uint32_t)grid.n_faces()};
  const GridView dirty = grid.dirty_view();
  const DirtySphere sphere = dirty_sphere(grid);
  const bool any_dirty = sphere.any;
  std::vector<V3> dirf(in.n_dirs);
  for (int k = 0; k < in.n_dirs; ++k)
    dirf[k] = V3{(float)in.dirs[3 * k], (float)in.dirs[3 * k + 1], (float)in.dirs[3 * k + 2]};
  auto valid_bits = [&](int w) {  // the word's bits that are nodes
    const int n = min_(in.n_dirs - 32 * w, 32);
    return n == 32 ? ~0u : (1u << n) - 1u;
  };
  // A receiver's rules as bit masks of 32 nodes: in_front and cone_may_reach (trace.h) for each
  // node of the word, two at a time in SSE2 with their products summed in their order (a product
  // does not depend on the order of its factors), so the same bits.
#if defined(__SSE2__)
  // the nodes by coordinate, padded to whole words with zero directions: in no hemisphere, so
  // whatever the cone says of them is masked by the hemisphere bits
  std::vector<double> dx(32 * (size_t)W, 0.0), dy(32 * (size_t)W, 0.0), dz(32 * (size_t)W, 0.0);
  for (int k = 0; k < in.n_dirs; ++k) dx[k] = in.dirs[3 * k], dy[k] = in.dirs[3 * k + 1], dz[k] = in.dirs[3 * k + 2];
  // bit j of ((a x + b y) + c z) > t (or >= t) over the word's nodes
  auto dot_word = [&](double a, double b, double c, double t, bool ge, int w) {
    const int k0 = 32 * w;
    uint32_t f = 0;
    const __m128d A = _mm_set1_pd(a), B = _mm_set1_pd(b), C = _mm_set1_pd(c), T = _mm_set1_pd(t);
    for (int j = 0; j < 32; j += 2) {
      const __m128d v = _mm_add_pd(_mm_add_pd(_mm_mul_pd(A, _mm_loadu_pd(&dx[k0 + j])), _mm_mul_pd(B, _mm_loadu_pd(&dy[k0 + j]))),
                                   _mm_mul_pd(C, _mm_loadu_pd(&dz[k0 + j])));
      f |= (uint32_t)_mm_movemask_pd(ge ? _mm_cmpge_pd(v, T) : _mm_cmpgt_pd(v, T)) << j;
    }
    return f;
  };
  auto front_word = [&](const double* n, int w) { return dot_word(n[0], n[1], n[2], 0.0, false, w); };
  auto cone_word = [&](const ConeFilter& c, int w) {
    return c.all ? ~0u : dot_word(c.ax, c.ay, c.az, c.cos_half, true, w);
  };
#else
  auto front_word = [&](const double* n, int w) {
    uint32_t f = 0;
    for (int k = 32 * w; k < min_(in.n_dirs, 32 * w + 32); ++k) f |= (uint32_t)in_front(n, in.dirs + 3 * k) << (k & 31);
    return f;
  };
  auto cone_word = [&](const ConeFilter& c, int w) {
    if (c.all) return ~0u;
    uint32_t f = 0;
    for (int k = 32 * w; k < min_(in.n_dirs, 32 * w + 32); ++k) f |= (uint32_t)cone_may_reach(c, in.dirs + 3 * k) << (k & 31);
    return f;
  };
#endif
  auto popc = [](uint32_t v) {  // SWAR: the baseline x86-64 target has no popcnt instruction
    v = v - ((v >> 1) & 0x55555555u);
    v = (v & 0x33333333u) + ((v >> 2) & 0x33333333u);
    return (uint64_t)((((v + (v >> 4)) & 0x0F0F0F0Fu) * 0x01010101u) >> 24);
  };
  const int nt = thread_count(threads);
  std::vector<std::vector<uint64_t>> changed_by_thread(nt);
  TraceStats total;
#pragma omp parallel num_threads(nt)
  {
    TraceStats st;
    TraceCounters cnt;
    std::vector<uint64_t>& mine = changed_by_thread[omp_get_thread_num()];
    NearField near;
    // dynamic: the receivers that moved (all their rays) cluster, and would load one thread
#pragma omp for schedule(dynamic, 16)
    for (int64_t i = r0; i < r1; ++i) {
      const int64_t r = in.order ? in.order[i] : i;
      const bool full = moved && moved[r];
      const double* n = in.nrm + 3 * r;
      const uint32_t* m = in.mask ? in.mask + (size_t)r * W : nullptr;
      auto skip_receiver = [&]() {  // none of its rays can have changed: count them by rule
        uint64_t front = 0, open = 0;
        for (int w = 0; w < W; ++w) {
          const uint32_t F = front_word(n, w);
          front += popc(F);
          open += popc(F & (m ? m[w] : ~0u));
        }
        st.rays_skipped_hemisphere += (uint64_t)in.n_dirs - front;
        st.rays_skipped_mask += front - open;
        st.rays_skipped_clean += open;
      };
      if (!full && !any_dirty) {
        skip_receiver();
        continue;
      }
      const V3 o = receiver_origin(in.pos + 3 * r, n, in.scale);
      if (!full && dirty_out_of_reach(sphere, o, n, in.tmax)) {
        skip_receiver();
        continue;
      }
      const int ex = in.exclude ? in.exclude[r] : -1;
      // a receiver that moved traces all its rays: worth gathering its near field; the others trace
      // a few rays each, through the cells that changed
      if (full) near.build(tracer.g, o, n, ex);
      const ConeFilter cone = make_cone_filter(o, sphere.c, sphere.r);
      for (int w = 0; w < W; ++w) {
        const int k0 = 32 * w;
        const uint32_t old = bits[(size_t)r * W + w];
        const uint32_t F = front_word(n, w), M = m ? m[w] : ~0u;
        st.rays_skipped_hemisphere += popc(valid_bits(w) & ~F);
        st.rays_skipped_mask += popc(F & ~M);
        // a ray the mask stops is 0; one behind the receiver keeps its bit (0 from any bake)
        uint32_t word = full ? 0u : old & ~(F & ~M);
        uint32_t todo = F & M;
        if (!full) {
          const uint32_t C = cone_word(cone, w);
          st.rays_skipped_clean += popc(todo & ~C);
          todo &= C;
        }
        for (; todo; todo &= todo - 1) {
          const int k = k0 + __builtin_ctz(todo);
          if (!full) {
            // the moved triangles first: an open ray needs nothing else (only they can block it
            // now), a blocked one is done if one of them blocks it still
            const int h = blocked_by_moved(dirty, o, dirf[k], in.tmax, ex, cnt);
            if (h < 0) {
              ++st.rays_skipped_clean;
              continue;
            }
            if (h || (old & bit_mask(k))) {
              ++st.rays_traced;
              ++st.rays_moved_only;
              if (h) word &= ~bit_mask(k);
              continue;
            }
          }
          ++st.rays_traced;
          const RayPre ray = make_ray(o, dirf[k], in.tmax);
          const bool occ = full ? near.occludes(tracer.g, ray, dirf[k], cnt) ||
                                      occluded_grid_ray(tracer.g, ray, o, dirf[k], in.tmax, ex, near.box, cnt)
                                : occluded_grid_ray(tracer.g, ray, o, dirf[k], in.tmax, ex, nullptr, cnt);
          if (occ) word &= ~bit_mask(k);
          else word |= bit_mask(k);
        }
        if (word != old) {
          bits[(size_t)r * W + w] = word;
          ++st.words_changed;
          mine.push_back((uint64_t)r * W + w);
        }
      }
    }
    st.tri_tests = cnt.tri_tests;
    st.cells_visited = cnt.cells_visited;
    st.tri_repeats = cnt.tri_repeats;
#pragma omp critical
    total.add(st);
  }
  if (changed) {
    for (auto& v : changed_by_thread) changed->insert(changed->end(), v.begin(), v.end());
    std::sort(changed->begin(), changed->end());
  }
  return total;
}

}  // namespace sdprt
