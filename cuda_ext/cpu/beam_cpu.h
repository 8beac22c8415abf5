// Beams on the host (include/sdprt/beam.h has the idea): a bounding volume hierarchy over a grid's
// triangles (surface-area heuristic), and the rays of up to 32 receivers along one node traced
// through it together: a beam shares one descent of the hierarchy among them where the grid
// walks each ray cell by cell. Used (trace_cpu.cpp) for the receivers that moved in an incremental
// trace, for the still ones against the moved triangles alone, and for the rays between objects.
#pragma once
#include <cstdint>
#include <vector>

#include <sdprt/beam.h>
#include <sdprt/trace.h>

namespace sdprt {

// A bounding volume hierarchy over F triangles: binned surface-area heuristic, node 0 the root,
// the two children of an inner node side by side (left, left + 1) and created after it, a leaf
// holding up to about kLeaf triangles, listed in prims(). After the triangles move, refit() keeps
// the tree and recomputes its boxes (any tree is exact once its boxes hold their triangles; only
// the work depends on it), building anew when the refitted tree's cost has grown by half.
class HostBvh {
 public:
  static constexpr int kLeaf = 8;
  static constexpr int kMixed = -2;  // object code of a node whose triangles belong to several objects

  // tri: F x 9 corners; tri_object: the object of each triangle, or nullptr (one object)
  void build(const float* tri, int64_t n_faces, const int32_t* tri_object, int threads);
  void refit(const float* tri, int64_t n_faces, const int32_t* tri_object, int threads);

  int64_t n_nodes() const { return (int64_t)obj_.size(); }
  const float* box(int64_t node) const { return box_.data() + 8 * (size_t)node; }  // lo xyz, -, hi xyz, -
  int32_t object(int64_t node) const { return obj_[node]; }
  bool is_leaf(int64_t node) const { return count_[node] > 0; }
  int64_t left(int64_t node) const { return first_[node]; }  // of an inner node; the right is left + 1
  int64_t first(int64_t node) const { return first_[node]; }  // of a leaf: its triangles in prims()
  int64_t count(int64_t node) const { return count_[node]; }
  const uint32_t* prims() const { return prims_.data(); }
  float max_coord() const { return max_coord_; }  // largest |coordinate| of any corner
  int64_t n_faces() const { return (int64_t)prims_.size(); }
  int64_t builds() const { return builds_; }  // full builds so far (refits that rebuilt included)

 private:
  void boxes_bottom_up(const float* tri, const int32_t* tri_object);
  double cost() const;  // sum of the inner nodes' surface areas and the leaves' areas times count
  std::vector<float> box_;
  std::vector<int32_t> obj_;
  std::vector<int32_t> first_, count_;
  std::vector<uint32_t> prims_;
  float max_coord_ = 0.f;
  double built_cost_ = 0.0;
  int64_t builds_ = 0;
};

// The rays of one beam: one node, up to 32 origins; ray i is bit i. Lanes past n hold NaN.
struct Beam {
  int n = 0;
  SweepFrame f;
  alignas(16) float X[32];
  alignas(16) float Y[32];
  alignas(16) float H[32];
  RayPre ray[32];

  void begin(const SweepFrame& frame) {
    f = frame;
    n = 0;
  }
  void add(V3 origin) {  // the next ray: from `origin` along the frame's node
    sweep_project(f, &origin.x, X[n], Y[n], H[n]);
    ray[n++] = sweep_ray(f, origin);
  }
  void close() {  // lanes past the rays hold NaN
    for (int i = n; i < 32; ++i) X[i] = Y[i] = H[i] = NAN;
  }
};

struct BeamCounters {
  uint64_t nodes_visited = 0;
  uint64_t tri_tests = 0;
};

// The rays of the beam that some triangle counting as an occluder for `exclude` blocks (a bit
// mask). tri, tri_object: the triangles the hierarchy was built over. pad: beam_pad of the largest
// coordinate magnitude of the triangles and the origins. Only the rays of `rays` are traced;
// tested (when given) gets those that met some triangle's test: the others cannot be hit by any
// of these triangles.
uint32_t beam_occluded(const HostBvh& bvh, const float* tri, const int32_t* tri_object, const Beam& beam,
                       int exclude, float pad, BeamCounters& cnt, uint32_t rays = ~0u, uint32_t* tested = nullptr);

}  // namespace sdprt
