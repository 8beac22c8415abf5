#include "trace_cpu.h"
#include "threads_cpu.h"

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
  beam_nodes += o.beam_nodes;
}

namespace {

// A thread's traversal counters into its stats.
void add_counters(TraceStats& st, const TraceCounters& cnt) {
  st.tri_tests += cnt.tri_tests;
  st.cells_visited += cnt.cells_visited;
  st.tri_repeats += cnt.tri_repeats;
}

// The nodes as float directions by coordinate, padded to whole words with zero directions (never
// in front, so whatever a cone says of them is masked), and near_may_hit for a word of them.
class NodeFloats {
 public:
  explicit NodeFloats(const std::vector<V3>& d) {
    const size_t m = 32 * (((size_t)d.size() + 31) / 32);
    x_.assign(m, 0.f), y_.assign(m, 0.f), z_.assign(m, 0.f);
    for (size_t k = 0; k < d.size(); ++k) x_[k] = d[k].x, y_[k] = d[k].y, z_[k] = d[k].z;
  }
  // bit j: near_may_hit(a, b, c, t, node 32 w + j)
  uint32_t cone_word(float a, float b, float c, float t, int w) const {
    const size_t k0 = 32 * (size_t)w;
    uint32_t f = 0;
#if defined(__SSE2__)
    // ((a x + b y) + c z) >= t on four nodes a step: mulps, addps and cmpps round and compare as
    // the scalar products, sums and >= do
    const __m128 A = _mm_set1_ps(a), B = _mm_set1_ps(b), C = _mm_set1_ps(c), T = _mm_set1_ps(t);
    for (int j = 0; j < 32; j += 4) {
      const __m128 v = _mm_add_ps(_mm_add_ps(_mm_mul_ps(A, _mm_loadu_ps(&x_[k0 + j])), _mm_mul_ps(B, _mm_loadu_ps(&y_[k0 + j]))),
                                  _mm_mul_ps(C, _mm_loadu_ps(&z_[k0 + j])));
      f |= (uint32_t)_mm_movemask_ps(_mm_cmpge_ps(v, T)) << j;
    }
#else
    for (int j = 0; j < 32; ++j) f |= (uint32_t)near_may_hit(a, b, c, t, V3{x_[k0 + j], y_[k0 + j], z_[k0 + j]}) << j;
#endif
    return f;
  }

 private:
  std::vector<float> x_, y_, z_;
};

// The near field on the host (include/sdprt/trace.h has the concept and the per-triangle code):
// the ids of the triangles around a receiver, each once, with their cones in arrays.
struct NearField {
  int box[6];
  std::vector<uint32_t> ids;
  std::vector<float> ax, ay, az, cmin;  // cone axis and threshold; cmin = -2 means always test
  // seen[t] == epoch: triangle t is in this receiver's field already. A triangle spans several of
  // the 27 cells; marking it replaces sorting the cells' lists and dropping repeats. Bunny, two
  // threads, a build that skips the ray tests (timing only): the near fields 156-159 -> 71-87 ms of
  // a bake, the whole bake 2065-2268 -> 1748-2060 ms (3 alternating rounds).
  // The field's order is then the cells' (z, y, x) and each list's: deterministic, and the bits
  // do not depend on it. One array of F per thread, allocated before the parallel region (where
  // a failed allocation could not be thrown).
  std::vector<uint32_t>& seen;
  uint32_t epoch = 0;

  explicit NearField(std::vector<uint32_t>& s) : seen(s) {}

  void build(const GridView& g, V3 o, const double* n, int exclude) {
    ids.clear(); ax.clear(); ay.clear(); az.clear(); cmin.clear();
    if (++epoch == 0) std::fill(seen.begin(), seen.end(), 0u), epoch = 1;
    near_box(g, o, box);
    for (int z = box[2]; z <= box[5]; ++z)
      for (int y = box[1]; y <= box[4]; ++y)
        for (int x = box[0]; x <= box[3]; ++x) {
          if (empty_distance(g, x, y, z) != 0) continue;
          const int64_t slot = find_slot(g.keys, g.mask, x, y, z);
          if (slot < 0) continue;
          for (uint32_t j = 0; j < g.count[slot]; ++j) {
            const uint32_t t = g.tri_index[g.start[slot] + j];
            if (seen[t] == epoch) continue;
            seen[t] = epoch;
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
  }

  // The rays `rays` (bit j: node 32 w + j, prepared in ray[j]) against the field: the bits of those
  // some triangle blocks. Triangle by triangle, each against the rays its cone admits and no
  // earlier triangle blocked, so that each ray meets the triangles in the field's order and stops
  // at its first hit, as one ray at a time would: the same tests. The cones are decided for the
  // word's 32 nodes at once (NodeFloats), the same float products and sums as near_may_hit's, in
  // its order, so the same admissions; one ray at a time, the cone checks (about 50 a ray, their
  // branches unpredictable) had been most of the near fields' time: bunny, 2 threads, the near
  // pass 476-526 ms, of which 123 building the fields.
  uint32_t blocked(const GridView& g, const NodeFloats& nodes, int w, uint32_t rays, const RayPre* ray,
                   TraceCounters& cnt) const {
    uint32_t hit = 0;
    const size_t m = ids.size();
    for (size_t i = 0; i < m && (rays & ~hit); ++i) {
      for (uint32_t q = nodes.cone_word(ax[i], ay[i], az[i], cmin[i], w) & rays & ~hit; q; q &= q - 1) {
        const int j = __builtin_ctz(q);
        ++cnt.tri_tests;
        if (hit_any(ray[j], g.tri + 9 * (size_t)ids[i])) hit |= 1u << j;
      }
    }
    return hit;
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

// The nodes as the rays take them: float directions.
std::vector<V3> float_directions(const Receivers& in) {
  std::vector<V3> d(in.n_dirs);
  for (int k = 0; k < in.n_dirs; ++k) d[k] = V3{(float)in.dirs[3 * k], (float)in.dirs[3 * k + 1], (float)in.dirs[3 * k + 2]};
  return d;
}

uint64_t popc(uint32_t v) {  // SWAR: the baseline x86-64 target has no popcnt instruction
  v = v - ((v >> 1) & 0x55555555u);
  v = (v & 0x33333333u) + ((v >> 2) & 0x33333333u);
  return (uint64_t)((((v + (v >> 4)) & 0x0F0F0F0Fu) * 0x01010101u) >> 24);
}

// The bits of word w that are nodes.
uint32_t valid_bits(int n_dirs, int w) {
  const int n = min_(n_dirs - 32 * w, 32);
  return n == 32 ? ~0u : (1u << n) - 1u;
}

// A receiver's rules as bit masks of 32 nodes: in_front and cone_may_reach (trace.h) for each node
// of a word, two at a time in SSE2 with their products summed in their order (a product does not
// depend on the order of its factors), so the same bits; without SSE2, the rules themselves.
class NodeWords {
 public:
  NodeWords(const double* dirs, int n_dirs) : dirs_(dirs), n_(n_dirs) {
#if defined(__SSE2__)
    // the nodes by coordinate, padded to whole words with zero directions: in no hemisphere, so
    // whatever the cone says of them is masked by the hemisphere bits
    const size_t m = 32 * (size_t)words_per_vertex(n_dirs);
    dx_.assign(m, 0.0), dy_.assign(m, 0.0), dz_.assign(m, 0.0);
    for (int k = 0; k < n_dirs; ++k) dx_[k] = dirs[3 * k], dy_[k] = dirs[3 * k + 1], dz_[k] = dirs[3 * k + 2];
#endif
  }
  uint32_t front(const double* n, int w) const {
#if defined(__SSE2__)
    return dot_word(n[0], n[1], n[2], 0.0, false, w);
#else
    uint32_t f = 0;
    for (int k = 32 * w; k < min_(n_, 32 * w + 32); ++k) f |= (uint32_t)in_front(n, dirs_ + 3 * k) << (k & 31);
    return f;
#endif
  }
  uint32_t cone(const ConeFilter& c, int w) const {
    if (c.all) return ~0u;
#if defined(__SSE2__)
    return dot_word(c.ax, c.ay, c.az, c.cos_half, true, w);
#else
    uint32_t f = 0;
    for (int k = 32 * w; k < min_(n_, 32 * w + 32); ++k) f |= (uint32_t)cone_may_reach(c, dirs_ + 3 * k) << (k & 31);
    return f;
#endif
  }

 private:
  const double* dirs_;
  int n_;
#if defined(__SSE2__)
  std::vector<double> dx_, dy_, dz_;
  // bit j of ((a x + b y) + c z) > t (or >= t) over the word's nodes
  uint32_t dot_word(double a, double b, double c, double t, bool ge, int w) const {
    const int k0 = 32 * w;
    uint32_t f = 0;
    const __m128d A = _mm_set1_pd(a), B = _mm_set1_pd(b), C = _mm_set1_pd(c), T = _mm_set1_pd(t);
    for (int j = 0; j < 32; j += 2) {
      const __m128d v = _mm_add_pd(_mm_add_pd(_mm_mul_pd(A, _mm_loadu_pd(&dx_[k0 + j])), _mm_mul_pd(B, _mm_loadu_pd(&dy_[k0 + j]))),
                                   _mm_mul_pd(C, _mm_loadu_pd(&dz_[k0 + j])));
      f |= (uint32_t)_mm_movemask_pd(ge ? _mm_cmpge_pd(v, T) : _mm_cmpgt_pd(v, T)) << j;
    }
    return f;
  }
#endif
};

// Receiver r's hemisphere word w: the caller's, when it keeps them (Receivers::front), else computed.
uint32_t front_of(const Receivers& in, const NodeWords& nodes, int64_t r, int w) {
  return in.front ? in.front[(size_t)r * words_per_vertex(in.n_dirs) + w] : nodes.front(in.nrm + 3 * r, w);
}

// Sorts receivers by the object they exclude, then along a Z-order curve over their box (whatever
// order the caller gave), so that runs of them are compact and their beams narrow.
void z_order(std::vector<int64_t>& rs, const float* pos, const int32_t* exclude) {
  if (rs.size() < 2) return;
  float lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
  for (int64_t r : rs)
    for (int a = 0; a < 3; ++a) lo[a] = min_(lo[a], pos[3 * r + a]), hi[a] = max_(hi[a], pos[3 * r + a]);
  auto spread = [](uint64_t v) {  // 10 bits to every third of 30
    v &= 0x3ff;
    v = (v | (v << 16)) & 0x30000ff;
    v = (v | (v << 8)) & 0x300f00f;
    v = (v | (v << 4)) & 0x30c30c3;
    v = (v | (v << 2)) & 0x9249249;
    return v;
  };
  std::vector<std::pair<std::pair<int32_t, uint64_t>, int64_t>> key(rs.size());
  for (size_t j = 0; j < rs.size(); ++j) {
    uint64_t code = 0;
    for (int a = 0; a < 3; ++a) {
      const float ext = hi[a] - lo[a];
      const double u = ext > 0.f ? ((double)pos[3 * rs[j] + a] - lo[a]) / ext : 0.0;
      code |= spread((uint64_t)std::min(1023.0, std::max(0.0, u * 1023.0))) << a;
    }
    key[j] = {{exclude ? exclude[rs[j]] : -1, code}, rs[j]};
  }
  std::sort(key.begin(), key.end());
  for (size_t j = 0; j < rs.size(); ++j) rs[j] = key[j].second;
}

// Receivers in clusters of up to 32 with one exclude, close in space, each cluster's rays node by
// node as beams (beam_cpu.h). With `sort`, rs is first sorted (z_order), else its order (the
// caller's) is kept; returns where clusters start (and the end).
std::vector<int64_t> beam_clusters(std::vector<int64_t>& rs, const Receivers& in, bool sort = true) {
  if (sort) z_order(rs, in.pos, in.exclude);
  std::vector<int64_t> cl;
  for (size_t j = 0; j < rs.size(); ++j) {
    const int ex = in.exclude ? in.exclude[rs[j]] : -1;
    if (cl.empty() || (int64_t)j - cl.back() == 32 || ex != (in.exclude ? in.exclude[rs[cl.back()]] : -1))
      cl.push_back((int64_t)j);
  }
  cl.push_back((int64_t)rs.size());
  return cl;
}

std::vector<SweepFrame> node_frames(const std::vector<V3>& dirf, float tmax) {
  std::vector<SweepFrame> f(dirf.size());
  for (size_t k = 0; k < dirf.size(); ++k) f[k] = make_sweep_frame(dirf[k], tmax);
  return f;
}

// Per node k of a cluster's words (n receivers x W), the receivers with a ray at k: bit j of
// per_node[k] (most nodes have none).
void receivers_by_node(const uint32_t* words, int n, int W, uint32_t* per_node) {
  std::fill(per_node, per_node + 32 * (size_t)W, 0u);
  for (int j = 0; j < n; ++j)
    for (int w = 0; w < W; ++w)
      for (uint32_t q = words[(size_t)j * W + w]; q; q &= q - 1) per_node[32 * w + __builtin_ctz(q)] |= 1u << j;
}

// The rays along frame f of the cluster's receivers in `who` (origins org) as one beam; idx[i] is
// ray i's receiver. Lanes past the rays are NaN (beam_cpu.h).
void fill_beam(Beam& b, const SweepFrame& f, const V3* org, uint32_t who, int* idx) {
  b.begin(f);
  for (uint32_t q = who; q; q &= q - 1) {
    idx[b.n] = __builtin_ctz(q);
    b.add(org[idx[b.n]]);
  }
  b.close();
}

// The rays `todo` (n x W words) of the receivers at origins org[0..n), n <= 32, one exclude:
// `open` (n x W) gets the bits of those no triangle blocks.
void trace_cluster(const HostGrid& grid, const HostBvh& bvh, const std::vector<SweepFrame>& frames, const V3* org,
                   int n, int exclude, const uint32_t* todo, int W, uint32_t* open, TraceCounters& cnt,
                   uint64_t& beam_nodes) {
  float M = bvh.max_coord();
  for (int j = 0; j < n; ++j) M = max_(M, max_(max_(absf(org[j].x), absf(org[j].y)), absf(org[j].z)));
  const float pad = beam_pad(M);
  std::fill(open, open + (size_t)n * W, 0u);
  std::vector<uint32_t> per_node(32 * (size_t)W);
  receivers_by_node(todo, n, W, per_node.data());
  Beam b;
  int idx[32];
  BeamCounters bc;
  for (int k = 0; k < (int)frames.size(); ++k) {
    if (!per_node[k]) continue;
    fill_beam(b, frames[k], org, per_node[k], idx);
    const uint32_t occ = beam_occluded(bvh, grid.triangles(), grid.objects(), b, exclude, pad, bc);
    for (int i = 0; i < b.n; ++i)
      if (!((occ >> i) & 1u)) open[(size_t)idx[i] * W + (k >> 5)] |= bit_mask(k);
  }
  cnt.tri_tests += bc.tri_tests;
  beam_nodes += bc.nodes_visited;
}

// Every ray (in front, and that the mask lets through) of a cluster's n receivers rs[0..n), one
// exclude: `open` (n x W) gets the bits of those no triangle blocks; the rays are counted in st.
void trace_full_cluster(const HostGrid& grid, const HostBvh& bvh, const std::vector<SweepFrame>& frames,
                        const NodeWords& nodes, const Receivers& in, const int64_t* rs, int n, uint32_t* todo,
                        uint32_t* open, TraceCounters& cnt, TraceStats& st) {
  const int W = words_per_vertex(in.n_dirs);
  V3 org[32];
  for (int j = 0; j < n; ++j) {
    const int64_t r = rs[j];
    const uint32_t* m = in.mask ? in.mask + (size_t)r * W : nullptr;
    org[j] = receiver_origin(in.pos + 3 * r, in.nrm + 3 * r, in.scale);
    for (int w = 0; w < W; ++w) {
      const uint32_t F = front_of(in, nodes, r, w), M = m ? m[w] : ~0u;
      st.rays_skipped_hemisphere += popc(valid_bits(in.n_dirs, w) & ~F);
      st.rays_skipped_mask += popc(F & ~M);
      st.rays_traced += popc(F & M);
      todo[(size_t)j * W + w] = F & M;
    }
  }
  const int ex = in.exclude ? in.exclude[rs[0]] : -1;
  trace_cluster(grid, bvh, frames, org, n, ex, todo, W, open, cnt, st.beam_nodes);
}

// Whole trace by beams: the receivers order[r0..r1) in clusters.
TraceStats trace_beams(const HostGrid& grid, const Receivers& in, int64_t r0, int64_t r1, uint32_t* bits,
                       int threads) {
  const int W = words_per_vertex(in.n_dirs);
  const std::vector<SweepFrame> frames = node_frames(float_directions(in), in.tmax);
  const NodeWords nodes(in.dirs, in.n_dirs);
  std::vector<int64_t> rs;
  for (int64_t i = r0; i < r1; ++i) rs.push_back(in.order ? in.order[i] : i);
  const std::vector<int64_t> cl = beam_clusters(rs, in);
  const int64_t n_cl = (int64_t)cl.size() - 1;
  const HostBvh& bvh = grid.bvh(threads);
  TraceStats total;
#pragma omp parallel num_threads(thread_count(threads))
  {
    TraceStats st;
    TraceCounters cnt;
    std::vector<uint32_t> todo(32 * (size_t)W), open(32 * (size_t)W);
#pragma omp for schedule(dynamic, 1) nowait
    for (int64_t c = 0; c < n_cl; ++c) {
      const int n = (int)(cl[c + 1] - cl[c]);
      trace_full_cluster(grid, bvh, frames, nodes, in, rs.data() + cl[c], n, todo.data(), open.data(), cnt, st);
      for (int j = 0; j < n; ++j)
        std::copy(open.data() + (size_t)j * W, open.data() + (size_t)(j + 1) * W, bits + (size_t)rs[cl[c] + j] * W);
    }
    st.tri_tests = cnt.tri_tests;
#pragma omp critical
    total.add(st);
  }
  return total;
}

}  // namespace

void front_words_host(const double* nrm, int64_t R, const double* dirs, int n_dirs, uint32_t* out, int threads) {
  const int W = words_per_vertex(n_dirs);
  const NodeWords nodes(dirs, n_dirs);
#pragma omp parallel for num_threads(thread_count(threads)) schedule(static)
  for (int64_t r = 0; r < R; ++r)
    for (int w = 0; w < W; ++w) out[(size_t)r * W + w] = nodes.front(nrm + 3 * r, w);
}

namespace {

// The grid's rays in two passes over a block of receivers (the processing order's r0..r1). First,
// receiver by receiver, the near field (built once for all of a receiver's rays) settles the rays
// it blocks; the others are left pending with the receiver's near box. Then the pending rays go
// through the grid past that box node by node: a task takes one word of nodes for a run of
// receivers consecutive in the processing order (Z-order from the callers), so consecutive rays
// are parallel and start close together, and read the same cells and triangles. Each ray runs the
// same tests as when it was traced right after its near field, so the bits and counters are the
// same; a task owns its receivers' word, so no two threads write one. Bunny, two threads: 4.05M of
// the 4.23M rays reach the grid past the near box (12% of those are blocked there), and the whole
// bake went 1608-1674 -> 1504-1569 ms against receiver-major order (4 alternating rounds, best of
// 3, runs of 64; runs of 256, kept, measured alike; buddha-100k 4-7% over 6 rounds).
TraceStats trace_grid_block(const RayTracer& tracer, const std::vector<V3>& dirf, const NodeWords& nodes,
                            const NodeFloats& cone_nodes, const Receivers& in, int64_t r0, int64_t r1, uint32_t* bits,
                            std::vector<std::vector<uint32_t>>& seen, int nt) {
  const int W = words_per_vertex(in.n_dirs);
  const GridView& g = tracer.g;
  const int64_t n = r1 - r0;
  std::vector<uint32_t> pending((size_t)n * W);
  std::vector<int> boxes((size_t)n * 6);
  std::vector<V3> origins((size_t)n);
  std::vector<int64_t> recv((size_t)n);  // the block's receivers, in the processing order
  for (int64_t i = 0; i < n; ++i) recv[i] = in.order ? in.order[r0 + i] : r0 + i;
  TraceStats total;
#pragma omp parallel num_threads(nt)
  {
    TraceStats st;
    TraceCounters cnt;
    NearField near(seen[omp_get_thread_num()]);
    RayPre ray[32];
#pragma omp for schedule(dynamic, 16)
    for (int64_t i = 0; i < n; ++i) {
      const int64_t r = recv[i];
      const double* nr = in.nrm + 3 * r;
      const V3 o = receiver_origin(in.pos + 3 * r, nr, in.scale);
      const int ex = in.exclude ? in.exclude[r] : -1;
      const uint32_t* m = in.mask ? in.mask + (size_t)r * W : nullptr;
      near.build(g, o, nr, ex);
      origins[i] = o;
      std::copy(near.box, near.box + 6, boxes.data() + 6 * i);
      for (int w = 0; w < W; ++w) {
        const uint32_t F = front_of(in, nodes, r, w), M = m ? m[w] : ~0u, todo = F & M;
        st.rays_skipped_hemisphere += popc(valid_bits(in.n_dirs, w) & ~F);
        st.rays_skipped_mask += popc(F & ~M);
        st.rays_traced += popc(todo);
        for (uint32_t q = todo; q; q &= q - 1) {
          const int j = __builtin_ctz(q);
          ray[j] = make_ray(o, dirf[32 * w + j], in.tmax);
        }
        pending[(size_t)i * W + w] = todo & ~near.blocked(g, cone_nodes, w, todo, ray, cnt);
      }
    }
    // the far field: tasks of (word, run of receivers)
    constexpr int64_t kRun = 256;
    const int64_t runs = (n + kRun - 1) / kRun;
#pragma omp for schedule(dynamic, 1) nowait
    for (int64_t task = 0; task < runs * W; ++task) {
      const int w = (int)(task % W);
      const int64_t i0 = (task / W) * kRun, i1 = min_(n, i0 + kRun);
      uint32_t open[kRun];
      for (int64_t i = i0; i < i1; ++i) open[i - i0] = 0;
      const int k1 = min_(in.n_dirs, 32 * w + 32);
      for (int k = 32 * w; k < k1; ++k)
        for (int64_t i = i0; i < i1; ++i) {
          if (!(pending[(size_t)i * W + w] & bit_mask(k))) continue;
          const int ex = in.exclude ? in.exclude[recv[i]] : -1;
          const V3 o = origins[i];
          if (!occluded_grid_ray(g, make_ray(o, dirf[k], in.tmax), o, dirf[k], in.tmax, ex, boxes.data() + 6 * i, cnt))
            open[i - i0] |= bit_mask(k);
        }
      for (int64_t i = i0; i < i1; ++i) bits[(size_t)recv[i] * W + w] = open[i - i0];
    }
    add_counters(st, cnt);
#pragma omp critical
    total.add(st);
  }
  return total;
}

}  // namespace

TraceStats trace_host(const HostGrid& grid, Method method, const Receivers& in, int64_t r0,
                      int64_t r1, uint32_t* bits, int threads) {
  if (method == Method::Beam) return trace_beams(grid, in, r0, r1, bits, threads);
  const int W = words_per_vertex(in.n_dirs);
  const RayTracer tracer{grid.view(), method, (uint32_t)grid.n_faces()};
  const bool use_grid = method == Method::Grid && tracer.g.hi[0] >= tracer.g.lo[0];
  const std::vector<V3> dirf = float_directions(in);
  TraceStats total;
  const int nt = thread_count(threads);
  if (use_grid) {
    std::vector<std::vector<uint32_t>> seen(nt, std::vector<uint32_t>(tracer.n_tri, 0u));
    const NodeWords nodes(in.dirs, in.n_dirs);
    const NodeFloats cone_nodes(dirf);
    constexpr int64_t kBlock = 8192;  // receivers whose pending rays are kept at once
    for (int64_t b = r0; b < r1; b += kBlock)
      total.add(trace_grid_block(tracer, dirf, nodes, cone_nodes, in, b, min_(r1, b + kBlock), bits, seen, nt));
    return total;
  }
#pragma omp parallel num_threads(nt)
  {
    TraceStats st;
    TraceCounters cnt;
#pragma omp for schedule(dynamic, 16) nowait
    for (int64_t i = r0; i < r1; ++i) {
      const int64_t r = in.order ? in.order[i] : i;
      const double* n = in.nrm + 3 * r;
      const V3 o = receiver_origin(in.pos + 3 * r, n, in.scale);
      const int ex = in.exclude ? in.exclude[r] : -1;
      const uint32_t* m = in.mask ? in.mask + (size_t)r * W : nullptr;
      for (int w = 0; w < W; ++w) {
        uint32_t word = 0;
        const int k1 = min_(in.n_dirs, 32 * w + 32);
        for (int k = 32 * w; k < k1; ++k) {
          if (!in_front(n, in.dirs + 3 * k)) { ++st.rays_skipped_hemisphere; continue; }
          if (m && !get_bit(m, k)) { ++st.rays_skipped_mask; continue; }
          ++st.rays_traced;
          if (!tracer.occluded(o, dirf[k], in.tmax, ex, cnt)) word |= bit_mask(k);
        }
        bits[(size_t)r * W + w] = word;
      }
    }
    add_counters(st, cnt);
#pragma omp critical
    total.add(st);
  }
  return total;
}

TraceStats retrace_host(const HostGrid& grid, const Receivers& in, const uint8_t* moved, int64_t r0,
                        int64_t r1, uint32_t* bits, std::vector<uint64_t>* changed, int threads) {
  const int W = words_per_vertex(in.n_dirs);
  const DirtySphere sphere = dirty_sphere(grid);
  const bool any_dirty = sphere.any;
  const std::vector<V3> dirf = float_directions(in);
  const std::vector<SweepFrame> frames = node_frames(dirf, in.tmax);
  const NodeWords nodes(in.dirs, in.n_dirs);
  // The receivers that moved trace all their rays (in front, and that the mask lets through): in
  // clusters, by beams. The others only what the moved triangles can have changed, also in
  // clusters (the processing order, Z-order from the callers), by beams against those triangles.
  std::vector<int64_t> full_rs;
  if (moved)
    for (int64_t i = r0; i < r1; ++i) {
      const int64_t r = in.order ? in.order[i] : i;
      if (moved[r]) full_rs.push_back(r);
    }
  const std::vector<int64_t> clusters = beam_clusters(full_rs, in);
  const int64_t n_clusters = (int64_t)clusters.size() - 1;
  const int nt = thread_count(threads);
  std::vector<std::vector<uint64_t>> changed_by_thread(nt);
  std::vector<TraceStats> stats(nt);
  auto record = [&](std::vector<uint64_t>& mine, TraceStats& st, int64_t r, int w, uint32_t word) {
    if (word == bits[(size_t)r * W + w]) return;
    bits[(size_t)r * W + w] = word;
    ++st.words_changed;
    mine.push_back((uint64_t)r * W + w);
  };
  // a still receiver none of whose rays can have changed: its rays counted by rule
  auto skip_receiver = [&](TraceStats& st, int64_t r, const uint32_t* m) {
    uint64_t front = 0, open = 0;
    for (int w = 0; w < W; ++w) {
      const uint32_t F = front_of(in, nodes, r, w);
      front += popc(F);
      open += popc(F & (m ? m[w] : ~0u));
    }
    st.rays_skipped_hemisphere += (uint64_t)in.n_dirs - front;
    st.rays_skipped_mask += front - open;
    st.rays_skipped_clean += open;
  };
  std::vector<uint8_t> reach(r1 > r0 ? r1 - r0 : 0, 0);
  // the hierarchy of all the triangles, built (when an update made it stale) only if some
  // receiver's rays need it; asked outside the parallel regions
  const HostBvh* bvh = nullptr;
  auto tree = [&]() -> const HostBvh& {
    if (!bvh) bvh = &grid.bvh(threads);
    return *bvh;
  };
  if (!full_rs.empty()) tree();
#pragma omp parallel num_threads(nt)
  {
    TraceStats& st = stats[omp_get_thread_num()];
    TraceCounters cnt;
    std::vector<uint64_t>& mine = changed_by_thread[omp_get_thread_num()];
    std::vector<uint32_t> todo(32 * (size_t)W), open(32 * (size_t)W);
#pragma omp for schedule(dynamic, 1) nowait
    for (int64_t c = 0; c < n_clusters; ++c) {
      const int n = (int)(clusters[c + 1] - clusters[c]);
      trace_full_cluster(grid, *bvh, frames, nodes, in, full_rs.data() + clusters[c], n, todo.data(), open.data(),
                         cnt, st);
      for (int j = 0; j < n; ++j)
        for (int w = 0; w < W; ++w) record(mine, st, full_rs[clusters[c] + j], w, open[(size_t)j * W + w]);
    }
    // which still receivers the dirty cells can reach (dynamic: they cluster near the cells)
#pragma omp for schedule(dynamic, 64) nowait
    for (int64_t i = r0; i < r1; ++i) {
      const int64_t r = in.order ? in.order[i] : i;
      if (moved && moved[r]) continue;
      const double* n = in.nrm + 3 * r;
      if (any_dirty && !dirty_out_of_reach(sphere, receiver_origin(in.pos + 3 * r, n, in.scale), n, in.tmax))
        reach[i - r0] = 1;
      else
        skip_receiver(st, r, in.mask ? in.mask + (size_t)r * W : nullptr);
    }
    st.tri_tests += cnt.tri_tests;
    st.cells_visited += cnt.cells_visited;
  }
  // the still receivers in reach, in clusters in the processing order (Z-order from the callers:
  // sorting the many here would cost more than it saves)
  std::vector<int64_t> still;
  for (int64_t i = r0; i < r1; ++i)
    if (reach[i - r0]) still.push_back(in.order ? in.order[i] : i);
  const std::vector<int64_t> sc = beam_clusters(still, in, false);
  const int64_t n_still = (int64_t)sc.size() - 1;
  if (n_still > 0) {
    tree();
    const HostGrid::Moved now = grid.moved_triangles(false, threads);
    const HostGrid::Moved before = grid.moved_triangles(true, threads);
    const float M_tri = max_(bvh->max_coord(), before.bvh->max_coord());
    // the still receivers' new words (by position in `still`), written back once all is known
    std::vector<uint32_t> words(still.size() * (size_t)W);
    // the rays the moved triangles blocked before and not now, traced in full afterwards: per
    // node, from all clusters together, as full beams (a cluster has one or two at a node)
    std::vector<std::vector<std::pair<int32_t, int64_t>>> deferred(nt);  // (node, position in still)
#pragma omp parallel num_threads(nt)
    {
      TraceStats& st = stats[omp_get_thread_num()];
      auto& later = deferred[omp_get_thread_num()];
      std::vector<uint32_t> cand(32 * (size_t)W);
      std::vector<uint32_t> per_node(32 * (size_t)W);
      V3 org[32];
      Beam b;
      int idx[32];
      BeamCounters bc;
#pragma omp for schedule(dynamic, 1) nowait
      for (int64_t c = 0; c < n_still; ++c) {
        const int n = (int)(sc[c + 1] - sc[c]);
        uint32_t* word = words.data() + (size_t)sc[c] * W;
        float M = M_tri;
        for (int j = 0; j < n; ++j) {
          const int64_t r = still[sc[c] + j];
          const double* nr = in.nrm + 3 * r;
          const uint32_t* m = in.mask ? in.mask + (size_t)r * W : nullptr;
          org[j] = receiver_origin(in.pos + 3 * r, nr, in.scale);
          M = max_(M, max_(max_(absf(org[j].x), absf(org[j].y)), absf(org[j].z)));
          const ConeFilter cone = make_cone_filter(org[j], sphere.c, sphere.r);
          for (int w = 0; w < W; ++w) {
            const uint32_t old = bits[(size_t)r * W + w];
            const uint32_t F = front_of(in, nodes, r, w), Mk = m ? m[w] : ~0u, C = nodes.cone(cone, w);
            st.rays_skipped_hemisphere += popc(valid_bits(in.n_dirs, w) & ~F);
            st.rays_skipped_mask += popc(F & ~Mk);
            st.rays_skipped_clean += popc(F & Mk & ~C);
            cand[(size_t)j * W + w] = F & Mk & C;
            // a ray the mask stops is 0; one behind the receiver keeps its bit (0 from any bake)
            word[(size_t)j * W + w] = old & ~(F & ~Mk);
          }
        }
        const float pad = beam_pad(M);
        const int ex = in.exclude ? in.exclude[still[sc[c]]] : -1;
        receivers_by_node(cand.data(), n, W, per_node.data());
        for (int k = 0; k < in.n_dirs; ++k) {
          if (!per_node[k]) continue;
          const int w = k >> 5;
          const uint32_t bit = bit_mask(k);
          fill_beam(b, frames[k], org, per_node[k], idx);
          uint32_t was_open = 0;  // (a receiver's words are written only after its last node)
          for (int i = 0; i < b.n; ++i)
            if (bits[(size_t)still[sc[c] + idx[i]] * W + w] & bit) was_open |= 1u << i;
          const uint32_t all = b.n == 32 ? ~0u : (1u << b.n) - 1u;
          // The moved triangles first: a ray they block now is blocked; an open ray they do not
          // block stays open (nothing else changed); a blocked one stays blocked unless they blocked
          // it before (else a triangle that stayed did, and still does): only then is it traced in
          // full. The same floats under the same test as every trace.
          uint32_t met_now = 0, met_before = 0;
          const uint32_t hit = beam_occluded(*now.bvh, now.tri, now.objects, b, ex, pad, bc, all, &met_now);
          const uint32_t ask = all & ~hit & ~was_open;
          const uint32_t hit_before =
              ask ? beam_occluded(*before.bvh, before.tri, before.objects, b, ex, pad, bc, ask, &met_before)
                  : 0u;
          // those few are traced in full later, open until then
          for (uint32_t q = hit_before; q; q &= q - 1) later.emplace_back(k, sc[c] + idx[__builtin_ctz(q)]);
          const uint32_t met = met_now | met_before;
          st.rays_traced += popc(met);
          st.rays_moved_only += popc(met & ~hit_before);
          st.rays_skipped_clean += popc(all & ~met);
          for (int i = 0; i < b.n; ++i) {
            uint32_t& wd = word[(size_t)idx[i] * W + w];
            if ((hit >> i) & 1u) wd &= ~bit;
            else if ((hit_before >> i) & 1u) wd |= bit;
          }
        }
      }
      st.tri_tests += bc.tri_tests;
      st.beam_nodes += bc.nodes_visited;
    }
    // The deferred rays node by node, in the processing order (the clusters'), 32 of one exclude
    // at a time, as beams through the hierarchy of all the triangles; a blocked one loses its bit.
    // Nodes run in parallel, and nodes of one word share it: its bits are cleared atomically.
    std::vector<int64_t> node_start(in.n_dirs + 1, 0);
    for (const auto& v : deferred)
      for (const auto& d : v) ++node_start[d.first + 1];
    for (int k = 0; k < in.n_dirs; ++k) node_start[k + 1] += node_start[k];
    std::vector<int64_t> by_node(node_start[in.n_dirs]);
    {
      std::vector<int64_t> at(node_start.begin(), node_start.end() - 1);
      for (const auto& v : deferred)  // sorted below, node by node, into the processing order
        for (const auto& d : v) by_node[at[d.first]++] = d.second;
    }
#pragma omp parallel num_threads(nt)
    {
      TraceStats& st = stats[omp_get_thread_num()];
      Beam b;
      BeamCounters bc;
      int64_t who[32];
#pragma omp for schedule(dynamic, 1) nowait
      for (int k = 0; k < in.n_dirs; ++k) {
        std::sort(by_node.begin() + node_start[k], by_node.begin() + node_start[k + 1]);
        const int w = k >> 5;
        const uint32_t bit = bit_mask(k);
        for (int64_t q = node_start[k]; q < node_start[k + 1];) {
          const int ex = in.exclude ? in.exclude[still[by_node[q]]] : -1;
          b.begin(frames[k]);
          float M = bvh->max_coord();
          for (; q < node_start[k + 1] && b.n < 32; ++q) {
            const int64_t p = by_node[q], r = still[p];
            if ((in.exclude ? in.exclude[r] : -1) != ex) break;
            const V3 o = receiver_origin(in.pos + 3 * r, in.nrm + 3 * r, in.scale);
            M = max_(M, max_(max_(absf(o.x), absf(o.y)), absf(o.z)));
            who[b.n] = p;
            b.add(o);
          }
          b.close();
          const uint32_t occ = beam_occluded(*bvh, grid.triangles(), grid.objects(), b, ex, beam_pad(M), bc);
          for (uint32_t m = occ; m; m &= m - 1)
            __atomic_fetch_and(&words[(size_t)who[__builtin_ctz(m)] * W + w], ~bit, __ATOMIC_RELAXED);
        }
      }
      st.tri_tests += bc.tri_tests;
      st.beam_nodes += bc.nodes_visited;
    }
#pragma omp parallel num_threads(nt)
    {
      TraceStats& st = stats[omp_get_thread_num()];
      std::vector<uint64_t>& mine = changed_by_thread[omp_get_thread_num()];
#pragma omp for schedule(static)
      for (int64_t p = 0; p < (int64_t)still.size(); ++p)
        for (int w = 0; w < W; ++w) record(mine, st, still[p], w, words[(size_t)p * W + w]);
    }
  }
  TraceStats total;
  for (const TraceStats& st : stats) total.add(st);
  if (changed) {
    for (auto& v : changed_by_thread) changed->insert(changed->end(), v.begin(), v.end());
    std::sort(changed->begin(), changed->end());
  }
  return total;
}

}  // namespace sdprt
