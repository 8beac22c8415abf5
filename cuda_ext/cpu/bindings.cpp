// sdprt._core: the boundary between Python and the C++/CUDA core. Every array that crosses it is
// checked here (shape, finiteness, index range), so bad input raises ValueError, never crashes.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>
#include <nanobind/stl/function.h>

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>

#include <sdprt/bits.h>

#include "../cuda/cuda_api.h"
#if defined(SDPRT_CUDA_EMU)
#include "../emu/emu_checks.h"
#endif
#include "ao_cpu.h"
#include "grid_cpu.h"
#include "hit4_cpu.h"
#include "normals_cpu.h"
#include "order_cpu.h"
#include "sweep_cpu.h"
#include "threads_cpu.h"
#include "retrace_rule_cpu.h"
#include "trace_cpu.h"

namespace nb = nanobind;
using namespace nb::literals;
using namespace sdprt;

template <class T, int C>
using In = nb::ndarray<const T, nb::shape<-1, C>, nb::c_contig, nb::device::cpu>;
template <class T>
using In1 = nb::ndarray<const T, nb::shape<-1>, nb::c_contig, nb::device::cpu>;
using Bits = nb::ndarray<uint32_t, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

namespace {

bool has_hit8() {
#if defined(SDPRT_HIT8)
  return cpu_has_avx2();
#else
  return false;
#endif
}

// A new T[n] (at least one element) and the capsule that frees it: the storage of a numpy array
// handed to Python.
template <class T>
std::pair<T*, nb::capsule> owned_array(size_t n) {
  T* p = new T[std::max<size_t>(n, 1)];
  return {p, nb::capsule(p, [](void* q) noexcept { delete[] (T*)q; })};
}

template <class T>
void require_finite(const T* p, size_t n, const char* what, size_t row = 3) {
  for (size_t i = 0; i < n; ++i)
    if (!std::isfinite((double)p[i]))
      throw std::invalid_argument(std::string(what) + " has a non-finite value (NaN or inf) at row " +
                                  std::to_string(i / row));
}

// 0 (OpenMP's default) or a count of threads (threads_cpu.h says why there is a ceiling).
void require_threads(int threads) {
  if (threads < 0 || threads > kMaxThreads)
    throw std::invalid_argument("threads must be 0 (all cores) or 1.." + std::to_string(kMaxThreads) + ", got " +
                                std::to_string(threads));
}

// The nodes are unit vectors (a ray along a zero direction would never leave its cell).
void require_unit_rows(const double* d, size_t rows, const char* what) {
  for (size_t i = 0; i < rows; ++i) {
    const double n = std::sqrt(d[3 * i] * d[3 * i] + d[3 * i + 1] * d[3 * i + 1] + d[3 * i + 2] * d[3 * i + 2]);
    if (!(std::fabs(n - 1.0) <= 1e-6))
      throw std::invalid_argument(std::string(what) + ": row " + std::to_string(i) + " is not a unit vector (|x| = " +
                                  std::to_string(n) + ")");
  }
}

void require_faces(const In<int32_t, 3>& faces, int64_t nv) {
  const int64_t nf = (int64_t)faces.shape(0);
  const int32_t* f = faces.data();
  for (int64_t i = 0; i < 3 * nf; ++i)
    if (f[i] < 0 || f[i] >= nv)
      throw std::invalid_argument("faces: index " + std::to_string(f[i]) + " at face " + std::to_string(i / 3) +
                                  " is out of range for " + std::to_string(nv) + " vertices");
}

void require_mesh(const In<float, 3>& vertices, const In<int32_t, 3>& faces) {
  require_finite(vertices.data(), vertices.size(), "vertices");
  require_faces(faces, (int64_t)vertices.shape(0));
}

nb::dict stats_dict(const TraceStats& s) {
  nb::dict d;
  d["rays_traced"] = s.rays_traced;
  d["rays_skipped_hemisphere"] = s.rays_skipped_hemisphere;
  d["rays_skipped_mask"] = s.rays_skipped_mask;
  d["rays_skipped_clean"] = s.rays_skipped_clean;
  d["rays_moved_only"] = s.rays_moved_only;
  d["triangle_tests"] = s.tri_tests;
  d["cells_visited"] = s.cells_visited;
  d["words_changed"] = s.words_changed;
  d["triangle_repeats_skipped"] = s.tri_repeats;
  d["beam_nodes_visited"] = s.beam_nodes;
  return d;
}

// The nodes: at least one, at most 2^24, finite unit vectors.
void check_directions(const In<double, 3>& dirs) {
  if (dirs.shape(0) == 0) throw std::invalid_argument("directions: empty point set");
  if (dirs.shape(0) > (1u << 24)) throw std::invalid_argument("directions: too many points");
  require_finite(dirs.data(), dirs.size(), "directions");
  require_unit_rows(dirs.data(), dirs.shape(0), "directions");
}

// The receivers and the nodes, as every backend takes them.
Receivers check_receivers(const In<float, 3>& pos, const In<double, 3>& nrm, const In<double, 3>& dirs, float tmax,
                          float scale, const std::optional<In1<int64_t>>& order) {
  Receivers in;
  in.count = (int64_t)pos.shape(0);
  if ((int64_t)nrm.shape(0) != in.count) throw std::invalid_argument("normals: expected one per receiver");
  check_directions(dirs);
  require_finite(pos.data(), pos.size(), "receiver positions");
  require_finite(nrm.data(), nrm.size(), "receiver normals");
  if (!(tmax > 0)) throw std::invalid_argument("max_distance must be positive");
  if (!(scale > 0) || !std::isfinite(scale)) throw std::invalid_argument("offset scale must be positive and finite");
  in.pos = pos.data();
  in.nrm = nrm.data();
  in.dirs = dirs.data();
  in.n_dirs = (int)dirs.shape(0);
  in.tmax = tmax;
  in.scale = scale;
  if (order) {
    if ((int64_t)order->shape(0) != in.count) throw std::invalid_argument("order: expected one index per receiver");
    std::vector<uint8_t> seen(in.count, 0);
    for (int64_t i = 0; i < in.count; ++i) {
      const int64_t r = order->data()[i];
      if (r < 0 || r >= in.count || seen[r]) throw std::invalid_argument("order: not a permutation of the receivers");
      seen[r] = 1;
    }
    in.order = order->data();
  }
  return in;
}

using Mask = nb::ndarray<const uint32_t, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

// The mask, when given: R x W bits, the shape of the receivers' bits.
void attach_mask(Receivers& in, const std::optional<Mask>& mask) {
  if (!mask) return;
  const int W = words_per_vertex(in.n_dirs);
  if ((int64_t)mask->shape(0) != in.count || (int)mask->shape(1) != W)
    throw std::invalid_argument("mask: expected shape (" + std::to_string(in.count) + ", " + std::to_string(W) + ")");
  in.mask = mask->data();
}

Receivers receivers(const In<float, 3>& pos, const In<double, 3>& nrm, const In<double, 3>& dirs, float tmax,
                    float scale, const std::optional<In1<int32_t>>& exclude,
                    const std::optional<Mask>& mask,
                    const Bits& bits, int64_t r0, int64_t r1, const std::optional<In1<int64_t>>& order) {
  Receivers in = check_receivers(pos, nrm, dirs, tmax, scale, order);
  const int W = words_per_vertex(in.n_dirs);
  if ((int64_t)bits.shape(0) != in.count || (int)bits.shape(1) != W)
    throw std::invalid_argument("bits: expected shape (" + std::to_string(in.count) + ", " + std::to_string(W) + ")");
  if (r0 < 0 || r1 > in.count || r0 > r1) throw std::invalid_argument("receiver range out of bounds");
  if (exclude) {
    if ((int64_t)exclude->shape(0) != in.count) throw std::invalid_argument("exclude: expected one per receiver");
    in.exclude = exclude->data();
  }
  attach_mask(in, mask);
  return in;
}

}  // namespace

NB_MODULE(_core, m) {
  m.doc() = "sdprt core: spatial hash grid and exact visibility tracing (CPU, CUDA)";

  nb::class_<HostGrid>(m, "Grid")
      .def("__init__",
           [](HostGrid* self, In<float, 3> vertices, In<int32_t, 3> faces,
              std::optional<In1<int32_t>> objects, float cell_size, int threads) {
             require_threads(threads);
             const int64_t nv = (int64_t)vertices.shape(0), nf = (int64_t)faces.shape(0);
             require_mesh(vertices, faces);
             const int32_t* f = faces.data();
             if (objects && (int64_t)objects->shape(0) != nf) throw std::invalid_argument("objects: expected one per face");
             if (!std::isfinite(cell_size) || cell_size < 0)
               throw std::invalid_argument("cell_size must be finite and >= 0 (0: chosen from the mesh)");
             new (self) HostGrid();
             nb::gil_scoped_release release;
             self->build(vertices.data(), nv, f, nf, objects ? objects->data() : nullptr, cell_size, threads);
           },
           "vertices"_a, "faces"_a, "objects"_a = nb::none(), "cell_size"_a = 0.f, "threads"_a = 0)
      .def("update",
           [](HostGrid& g, In<float, 3> vertices, int threads) {
             require_threads(threads);
             require_finite(vertices.data(), vertices.size(), "vertices");
             nb::gil_scoped_release release;
             return g.update(vertices.data(), (int64_t)vertices.shape(0), threads);
           },
           "vertices"_a, "threads"_a = 0, "Re-bin the triangles whose vertices moved; returns their number.")
      .def("_fail_next_update", &HostGrid::fail_next_update,
           "tests: the next update fails part way (as an allocation there would); the grid then refuses every use")
      .def_prop_ro("broken", &HostGrid::broken)
      .def("clear_dirty", &HostGrid::clear_dirty)
      .def_prop_ro("cell_size", &HostGrid::cell_size)
      .def_prop_ro("occupied_cells", &HostGrid::occupied_cells)
      .def_prop_ro("entries", &HostGrid::entries)
      .def_prop_ro("n_faces", &HostGrid::n_faces)
      .def_prop_ro("dirty_cells", [](const HostGrid& g) { return g.dirty_keys().size(); })
      .def_prop_ro("dirty_sphere", [](const HostGrid& g) {  // centre and radius; radius < 0: none
        double c[3], r;
        g.dirty_bound(c, r);
        return std::vector<double>{c[0], c[1], c[2], r};
      })
      .def_prop_ro("seconds_build", [](const HostGrid& g) { return g.build_stats().seconds; })
      .def_prop_ro("bvh_builds", [](const HostGrid& g) { return g.bvh_builds(); },
                   "full builds of the triangles' hierarchy so far (a refit after an update is not one)")
      .def_prop_ro("_table_rebuilds", &HostGrid::table_rebuilds,
                   "updates so far that re-laid the cell table (grown past half full, or its pool compacted)")
      .def("_distance_field",
           [](const HostGrid& g, bool dirty) {
             int lo[3], dims[3];
             std::vector<uint8_t> f = g.distance_field(dirty ? 1 : 0, lo, dims);
             auto [out, owner] = owned_array<uint8_t>(f.size());
             std::copy(f.begin(), f.end(), out);
             return nb::make_tuple(std::vector<int>{lo[0], lo[1], lo[2]},
                                   nb::ndarray<nb::numpy, uint8_t, nb::ndim<3>>(
                                       out, {(size_t)dims[2], (size_t)dims[1], (size_t)dims[0]}, owner));
           },
           "dirty"_a = false,
           "tests: (first cell, field[z, y, x]) of the empty-space distances (dirty: of the dirty cells)")
      .def_prop_ro("box", [](const HostGrid& g) {
        int lo[3], hi[3];
        g.box(lo, hi);
        return std::vector<int>{lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]};
      });

  m.def("_sort_cell_pairs",
        [](nb::ndarray<uint64_t, nb::ndim<1>, nb::c_contig, nb::device::cpu> keys,
           nb::ndarray<uint32_t, nb::ndim<1>, nb::c_contig, nb::device::cpu> tris, int threads) {
          if (keys.shape(0) != tris.shape(0)) throw std::invalid_argument("keys and tris differ in length");
          nb::gil_scoped_release release;
          HostGrid::sort_pairs(keys.data(), tris.data(), keys.shape(0), threads);
        },
        "keys"_a, "tris"_a, "threads"_a = 0,
        "tests: the grid's sort of (cell key, triangle) pairs, in place (pairs of one cell in triangle order)");

  m.def("morton_order",
        [](In<double, 3> points, int bits) {
          if (bits < 1 || bits > 21) throw std::invalid_argument("bits must be in 1..21");
          const int64_t n = (int64_t)points.shape(0);
          require_finite(points.data(), points.size(), "points");
          auto [out, owner] = owned_array<int64_t>((size_t)n);
          {
            nb::gil_scoped_release release;
            morton_order(points.data(), n, bits, out);
          }
          return nb::ndarray<nb::numpy, int64_t, nb::shape<-1>>(out, {(size_t)n}, owner);
        },
        "points"_a, "bits"_a = 10,
        "The permutation sorting points along a Z-order curve (stable; visibility.morton_order).");

  m.def("ray_triangle_hits",
        [](In<float, 3> origins, In<float, 3> dirs, In<float, 9> tris, float tmax, int width) {
          if (width != 1 && width != 4 && width != 8) throw std::invalid_argument("width must be 1, 4 or 8");
          if (width == 8 && !has_hit8()) throw std::invalid_argument("width 8 needs AVX2, which this processor lacks");
          const int64_t nr = (int64_t)origins.shape(0), nt = (int64_t)tris.shape(0);
          if ((int64_t)dirs.shape(0) != nr) throw std::invalid_argument("origins and dirs must have as many rows");
          require_finite(origins.data(), origins.size(), "origins");
          require_finite(dirs.data(), dirs.size(), "dirs");
          require_finite(tris.data(), tris.size(), "tris", 9);
          if (!(tmax > 0)) throw std::invalid_argument("tmax must be positive");
          for (int64_t r = 0; r < nr; ++r) {
            const float* d = dirs.data() + 3 * r;
            if (d[0] == 0.f && d[1] == 0.f && d[2] == 0.f) throw std::invalid_argument("a direction is zero");
          }
          auto [out, owner] = owned_array<uint8_t>((size_t)(nr * nt));
          {
            nb::gil_scoped_release release;
            const float* T = tris.data();
            for (int64_t r = 0; r < nr; ++r) {
              const float* o = origins.data() + 3 * r;
              const float* d = dirs.data() + 3 * r;
              const RayPre ray = make_ray(V3{o[0], o[1], o[2]}, V3{d[0], d[1], d[2]}, tmax);
              uint8_t* row = out + (size_t)r * nt;
              if (width == 1) {
                for (int64_t t = 0; t < nt; ++t) row[t] = hit_any(ray, T + 9 * t);
                continue;
              }
              const int axes = axes_code(ray);
              for (int64_t t = 0; t < nt; t += width) {
                const float* p[8];
                for (int l = 0; l < 8; ++l) p[l] = T + 9 * std::min<int64_t>(t + std::min(l, width - 1), nt - 1);
#if defined(SDPRT_HIT8)
                const unsigned h = width == 8 ? hit_any8(ray, axes, p) : hit_any4(ray, axes, p);
#else
                const unsigned h = hit_any4(ray, axes, p);
#endif
                for (int l = 0; l < width && t + l < nt; ++l) row[t + l] = (h >> l) & 1u;
              }
            }
          }
          return nb::ndarray<nb::numpy, uint8_t, nb::shape<-1, -1>>(out, {(size_t)nr, (size_t)nt}, owner);
        },
        "origins"_a, "dirs"_a, "tris"_a, "tmax"_a = INFINITY, "width"_a = 1,
        "Every ray against every triangle (rows of 9 floats) by the watertight test: hit_any one at a "
        "time (width 1), or the sweep's hit_any4 or hit_any8, four or eight triangles at once. For tests.");
  m.def("has_hit8", &has_hit8, "Whether the sweep tests eight triangles at once here (AVX2).");

  m.def("grid_entries_lower_bound",
        [](In<float, 3> vertices, In<int32_t, 3> faces, float cell_size) {
          require_mesh(vertices, faces);
          if (!(cell_size > 0) || !std::isfinite(cell_size))
            throw std::invalid_argument("cell_size must be positive and finite");
          return entries_lower_bound(vertices.data(), faces.data(), (int64_t)faces.shape(0), cell_size);
        },
        "vertices"_a, "faces"_a, "cell_size"_a,
        "At least how many (cell, triangle) entries a grid of the mesh holds at cell_size (what a build "
        "checks before it counts them).");

  m.def("ao_sums",
        [](nb::ndarray<const uint32_t, nb::ndim<2>, nb::c_contig, nb::device::cpu> bits, In<double, 3> nrm,
           In<double, 3> dirs, In1<double> weights, int threads) {
          require_threads(threads);
          check_directions(dirs);
          const int64_t R = (int64_t)nrm.shape(0);
          const int N = (int)dirs.shape(0), W = words_per_vertex(N);
          if ((int64_t)bits.shape(0) != R || (int)bits.shape(1) != W)
            throw std::invalid_argument("bits: expected shape (" + std::to_string(R) + ", " + std::to_string(W) +
                                        "), one row of ceil(N/32) words per normal");
          if ((int)weights.shape(0) != N) throw std::invalid_argument("weights: expected one per direction");
          require_finite(nrm.data(), nrm.size(), "normals");
          require_finite(weights.data(), weights.size(), "weights", 1);
          auto [vis, vis_owner] = owned_array<double>((size_t)R);
          auto [full, full_owner] = owned_array<double>((size_t)R);
          {
            nb::gil_scoped_release release;
            ao_sums_host(bits.data(), nrm.data(), R, dirs.data(), weights.data(), N, vis, full, threads);
          }
          return std::make_pair(nb::ndarray<nb::numpy, double, nb::shape<-1>>(vis, {(size_t)R}, vis_owner),
                                nb::ndarray<nb::numpy, double, nb::shape<-1>>(full, {(size_t)R}, full_owner));
        },
        "bits"_a, "normals"_a, "directions"_a, "weights"_a, "threads"_a = 0,
        "(4 sum_k w_k V (n . x_k)_+, 4 sum_k w_k (n . x_k)_+) per receiver: ao_cpu.h.");

  m.def("area_weighted_normals",
        [](In<double, 3> vertices, In<int32_t, 3> faces) {
          const int64_t nv = (int64_t)vertices.shape(0), nf = (int64_t)faces.shape(0);
          require_faces(faces, nv);
          const int32_t* f = faces.data();
          auto [out, owner] = owned_array<double>(3 * (size_t)nv);
          {
            nb::gil_scoped_release release;
            area_weighted_normals(vertices.data(), nv, f, nf, out);
          }
          return nb::ndarray<nb::numpy, double, nb::shape<-1, 3>>(out, {(size_t)nv, 3}, owner);
        },
        "vertices"_a, "faces"_a);

  m.def("trace",
        [](const HostGrid& g, In<float, 3> pos, In<double, 3> nrm, In<double, 3> dirs, Bits bits,
           int64_t r0, int64_t r1, float tmax, float scale, std::optional<In1<int32_t>> exclude,
           std::optional<Mask> mask,
           std::string method, int threads, std::optional<In1<int64_t>> order) {
          require_threads(threads);
          Receivers in = receivers(pos, nrm, dirs, tmax, scale, exclude, mask, bits, r0, r1, order);
          Method me;
          if (method == "grid") me = Method::Grid;
          else if (method == "brute") me = Method::Brute;
          else if (method == "beam") me = Method::Beam;
          else throw std::invalid_argument("method must be 'grid', 'beam' or 'brute', not '" + method + "'");
          TraceStats s;
          {
            nb::gil_scoped_release release;
            s = trace_host(g, me, in, r0, r1, bits.data(), threads);
          }
          return stats_dict(s);
        },
        "grid"_a, "positions"_a, "normals"_a, "directions"_a, "bits"_a, "r0"_a, "r1"_a, "tmax"_a,
        "scale"_a, "exclude"_a = nb::none(), "mask"_a = nb::none(), "method"_a = "grid", "threads"_a = 0,
        "order"_a = nb::none());

  m.def("front_words",
        [](In<double, 3> nrm, In<double, 3> dirs, int threads) {
          require_threads(threads);
          require_finite(nrm.data(), nrm.size(), "normals");
          check_directions(dirs);
          const int64_t R = (int64_t)nrm.shape(0);
          const int N = (int)dirs.shape(0), W = words_per_vertex(N);
          auto [out, owner] = owned_array<uint32_t>((size_t)(R * W));
          {
            nb::gil_scoped_release release;
            front_words_host(nrm.data(), R, dirs.data(), N, out, threads);
          }
          return nb::ndarray<nb::numpy, uint32_t, nb::ndim<2>>(out, {(size_t)R, (size_t)W}, owner);
        },
        "normals"_a, "directions"_a, "threads"_a = 0);

  m.def("retrace",
        [](const HostGrid& g, In<float, 3> pos, In<double, 3> nrm, In<double, 3> dirs, Bits bits,
           In1<uint8_t> moved, int64_t r0, int64_t r1, float tmax, float scale,
           std::optional<In1<int32_t>> exclude,
           std::optional<Mask> mask, int threads,
           std::optional<In1<int64_t>> order, std::optional<Mask> front) {
          require_threads(threads);
          Receivers in = receivers(pos, nrm, dirs, tmax, scale, exclude, mask, bits, r0, r1, order);
          if ((int64_t)moved.shape(0) != in.count) throw std::invalid_argument("moved: expected one flag per receiver");
          if (front) {
            const int W = words_per_vertex(in.n_dirs);
            if ((int64_t)front->shape(0) != in.count || (int)front->shape(1) != W)
              throw std::invalid_argument("front: expected shape (" + std::to_string(in.count) + ", " + std::to_string(W) + ")");
            in.front = front->data();
          }
          std::vector<uint64_t> changed;
          TraceStats s;
          {
            nb::gil_scoped_release release;
            s = retrace_host(g, in, moved.data(), r0, r1, bits.data(), &changed, threads);
          }
          return nb::make_tuple(stats_dict(s), changed);
        },
        "grid"_a, "positions"_a, "normals"_a, "directions"_a, "bits"_a, "moved"_a, "r0"_a, "r1"_a,
        "tmax"_a, "scale"_a, "exclude"_a = nb::none(), "mask"_a = nb::none(), "threads"_a = 0,
        "order"_a = nb::none(), "front"_a = nb::none());

  nb::class_<HostSweep>(m, "Sweep")
      .def("__init__",
           [](HostSweep* self, In<float, 3> vertices, In<int32_t, 3> faces, In<float, 3> pos, In<double, 3> nrm,
              In<double, 3> dirs, float tmax, float scale, float cell_size, std::optional<In1<int64_t>> order,
              int threads,
              std::optional<Mask> mask) {
             require_threads(threads);
             require_mesh(vertices, faces);
             if (faces.shape(0) >= (1ull << 32)) throw std::invalid_argument("faces: at most 2^32 - 1 triangles");
             if (!std::isfinite(cell_size) || cell_size < 0) throw std::invalid_argument("cell_size must be finite and >= 0");
             Receivers in = check_receivers(pos, nrm, dirs, tmax, scale, order);
             attach_mask(in, mask);
             new (self) HostSweep(vertices.data(), (int64_t)vertices.shape(0), faces.data(), (int64_t)faces.shape(0),
                                  in, cell_size, threads);
           },
           "vertices"_a, "faces"_a, "positions"_a, "normals"_a, "directions"_a, "tmax"_a, "scale"_a,
           "cell_size"_a = 0.f, "order"_a = nb::none(), "threads"_a = 0, "mask"_a = nb::none())
      .def("run",
           [](HostSweep& s, int k0, int k1, int threads) {
             require_threads(threads);
             TraceStats st;
             {
               nb::gil_scoped_release release;
               st = s.run(k0, k1, threads);
             }
             return stats_dict(st);
           },
           "k0"_a, "k1"_a, "threads"_a = 0, "Sweep the nodes [k0, k1).")
      .def("bits",
           [](const HostSweep& s, Bits out, int threads) {
             require_threads(threads);
             if ((int64_t)out.shape(0) != s.n_receivers() || (int)out.shape(1) != words_per_vertex(s.n_dirs()))
               throw std::invalid_argument("bits: expected shape (" + std::to_string(s.n_receivers()) + ", " +
                                           std::to_string(words_per_vertex(s.n_dirs())) + ")");
             nb::gil_scoped_release release;
             s.bits(out.data(), threads);
           },
           "out"_a, "threads"_a = 0)
      .def_prop_ro("nodes_done", &HostSweep::nodes_done,
                   "Nodes run() has finished or skipped so far; readable while it works.")
      .def("cancel", &HostSweep::cancel,
           "Make run() skip the nodes it has not begun and raise, this call and every later one.")
      .def_prop_ro("cell_size", &HostSweep::cell)
      .def_prop_ro("entries", &HostSweep::entries)
      .def_prop_ro("seconds_binning", &HostSweep::seconds_binning);

  // the device's incremental trace, and the same rule on the host (retrace_rule_cpu.h): one
  // signature, so that a test can stand the one in for the other
  auto device_rule = [](auto run) {
    return [run](const HostGrid& g, In<float, 3> pos, In<double, 3> nrm, In<double, 3> dirs, Bits bits,
                 std::optional<In1<uint8_t>> moved, int64_t r0, int64_t r1, float tmax, float scale,
                 std::optional<In1<int32_t>> exclude, std::optional<Mask> mask, std::optional<In1<int64_t>> order,
                 int threads) {
      require_threads(threads);
      Receivers in = receivers(pos, nrm, dirs, tmax, scale, exclude, mask, bits, r0, r1, order);
      if (moved && (int64_t)moved->shape(0) != in.count) throw std::invalid_argument("moved: expected one flag per receiver");
      std::vector<uint64_t> changed;
      TraceStats s;
      {
        nb::gil_scoped_release release;
        s = run(g, in, moved ? moved->data() : nullptr, !moved, r0, r1, bits.data(), &changed, threads);
      }
      return nb::make_tuple(stats_dict(s), changed);
    };
  };
  m.def("cuda_retrace",
        device_rule([](const HostGrid& g, const Receivers& in, const uint8_t* moved, bool all, int64_t r0, int64_t r1,
                       uint32_t* bits, std::vector<uint64_t>* changed, int) {
          return cuda_retrace(g, in, moved, all, r0, r1, bits, changed);
        }),
        "grid"_a, "positions"_a, "normals"_a, "directions"_a, "bits"_a, "moved"_a, "r0"_a, "r1"_a,
        "tmax"_a, "scale"_a, "exclude"_a = nb::none(), "mask"_a = nb::none(), "order"_a = nb::none(),
        "threads"_a = 0,
        "retrace on the CUDA device over a mirror of the host grid; moved=None traces every ray of every "
        "receiver (a full trace). Returns (stats, changed word indices). threads: unused.");
  m.def("cuda_mirror_stats",
        [](const HostGrid& g) {
          const CudaMirrorStats s = cuda_mirror_stats(g);
          nb::dict d;
          d["generation"] = s.generation;
          d["full_copies"] = s.full_copies;
          d["incremental"] = s.incremental;
          d["pool_grown"] = s.pool_grown;
          d["bytes_last"] = s.bytes_last;
          d["bytes_total"] = s.bytes_total;
          d["receiver_sets"] = s.receiver_sets;
          d["inputs_bytes_last"] = s.inputs_bytes_last;
          d["bits_bytes_last"] = s.bits_bytes_last;
          d["inputs_bytes_total"] = s.inputs_bytes_total;
          d["bits_bytes_total"] = s.bits_bytes_total;
          d["allocations_last"] = s.allocations_last;
          d["allocations_total"] = s.allocations_total;
          return d;
        },
        "grid"_a,
        "the device's mirror of this grid (cuda_retrace): the generation it mirrors, how often it was copied "
        "whole or brought up to date from one update, and the grid's bytes copied to the device; of the "
        "receivers' side (kept per call site: its bits array and shape), the sets held and the bytes of "
        "the inputs and of the bits sent (only what differs from what the device holds); the device "
        "allocations the last retrace made, and all of them");
  m.def("retrace_rule", device_rule(retrace_rule_host),
        "grid"_a, "positions"_a, "normals"_a, "directions"_a, "bits"_a, "moved"_a, "r0"_a, "r1"_a,
        "tmax"_a, "scale"_a, "exclude"_a = nb::none(), "mask"_a = nb::none(), "order"_a = nb::none(),
        "threads"_a = 0,
        "cuda_retrace's rule (include/sdprt/retrace.h) run ray by ray on the host, over the host grid: "
        "the same arguments and results, with or without a device.");

  // which form of the host's hand-vectorized loops this build runs (each has a scalar twin)
#if defined(__SSE2__)
  m.attr("simd") = has_hit8() ? "sse2+avx2" : "sse2";  // avx2: the sweep's eight-wide tests
#else
  m.attr("simd") = "none";
#endif
  m.def("cuda_info", []() {
    CudaInfo ci = cuda_info();
    nb::dict d;
    d["compiled"] = ci.compiled;
    d["available"] = ci.available;
    d["emulated"] = ci.emulated;
    d["reason"] = ci.reason;
    d["device"] = ci.device;
    return d;
  });
  m.def("cuda_bake",
        [](In<float, 3> vertices, In<int32_t, 3> faces, In<float, 3> pos, In<double, 3> nrm, In<double, 3> dirs,
           Bits bits, float tmax, float scale, float cell_size, int64_t launch_receivers, nb::object progress,
           bool near_field) {
          CudaBakeInput in;
          const int64_t nv = (int64_t)vertices.shape(0), nf = (int64_t)faces.shape(0);
          require_mesh(vertices, faces);
          const Receivers r = check_receivers(pos, nrm, dirs, tmax, scale, std::nullopt);
          const int W = words_per_vertex(r.n_dirs);
          if (bits.shape(0) != pos.shape(0) || (int)bits.shape(1) != W) throw std::invalid_argument("bits: wrong shape");
          in.vertices = vertices.data();
          in.n_vertices = nv;
          in.faces = faces.data();
          in.n_faces = nf;
          in.pos = r.pos;
          in.nrm = r.nrm;
          in.n_recv = r.count;
          in.dirs = r.dirs;
          in.n_dirs = r.n_dirs;
          in.tmax = r.tmax;
          in.scale = r.scale;
          in.cell_size = cell_size;
          in.launch_receivers = launch_receivers;
          in.near_field = near_field;
          std::function<void(int64_t, int64_t)> cb;
          if (!progress.is_none())
            cb = [&progress](int64_t done, int64_t total) {
              nb::gil_scoped_acquire acq;
              progress(done, total);
            };
          CudaBakeStats s;
          {
            nb::gil_scoped_release release;
            s = cuda_bake(in, bits.data(), cb);
          }
          nb::dict d;
          d["rays_traced"] = s.rays_traced;
          d["rays_skipped_hemisphere"] = s.rays_skipped_hemisphere;
          d["occupied_cells"] = s.occupied_cells;
          d["grid_entries"] = s.grid_entries;
          d["cell_size"] = s.cell_size;
          d["seconds_build"] = s.ms_build / 1e3;
          d["seconds_trace"] = s.ms_trace / 1e3;
          d["launches"] = s.launches;
          d["device"] = s.device;
          d["near_field"] = near_field;
          return d;
        },
        "vertices"_a, "faces"_a, "positions"_a, "normals"_a, "directions"_a, "bits"_a, "tmax"_a, "scale"_a,
        "cell_size"_a = 0.f, "launch_receivers"_a = 0, "progress"_a = nb::none(), "near_field"_a = false);
#if defined(SDPRT_CUDA_EMU)
  m.def("cuda_emu_checks", []() { return cuda_emu_checks(); },
        "The emulated device's own checks: (scenario, what it said) for each misuse it must refuse.");
  m.def("cuda_emu_arrival", [](int blocks, int threads) { return cuda_emu_arrival(blocks, threads); }, "blocks"_a,
        "threads"_a, "The lanes' global indices in the order the emulated device ran them (SDPRT_EMU_SCHEDULE).");
  m.def("cuda_emu_fault", [](int kind) { cuda_emu_fault(kind); }, "kind"_a,
        "Faults on purpose (the process dies): 0 the host reads device memory, 1 a kernel reads past an allocation.");
#endif
  m.def("cuda_selftest", []() { return cuda_selftest(); },
        "Run one tiny kernel that calls the shared ray/triangle test; returns its answer.");
}
