// Beams on the host (include/sdprt/beam.h has the idea): a bounding volume hierarchy over a grid's
// triangles in their stored order (Z-order), and the rays of up to 32 receivers along one node
// traced through it together: a beam shares one descent of the hierarchy among them where the grid
// walks each ray cell by cell. Used (trace_cpu.cpp) for the receivers that moved in an incremental
// trace, for the still ones against the moved triangles alone, and for the rays between objects.
#pragma once
#include <cstdint>
#include <vector>

#include <sdprt/beam.h>
#include <sdprt/trace.h>

namespace sdprt {

// An implicit tree (heap order, node 1 the root) over leaves of kLeaf consecutive triangles:
// consecutive in Z-order is close in space, so no sorting is needed and a rebuild after triangles
// move is one bottom-up pass.
class HostBvh {
 public:
  static constexpr int kLeaf = 8;
  static constexpr int kEmpty = -3;  // object code of a node with no triangles
  static constexpr int kMixed = -2;  // of a node whose triangles belong to several objects

  // tri: F x 9 corners; tri_object: the object of each triangle, or nullptr (one object)
  void build(const float* tri, int64_t n_faces, const int32_t* tri_object, int threads);

  int64_t n_leaves() const { return leaves_; }  // a power of two; leaf j is node leaves_ + j
  const float* box(int64_t node) const { return box_.data() + 8 * (size_t)node; }  // lo xyz, -, hi xyz, -
  int32_t object(int64_t node) const { return obj_[node]; }
  float max_coord() const { return max_coord_; }  // largest |coordinate| of any corner

 private:
  std::vector<float> box_;
  std::vector<int32_t> obj_;
  int64_t leaves_ = 0;
  float max_coord_ = 0.f;
};

// The rays of one beam: one node, up to 32 origins; ray i is bit i. Lanes past n hold NaN.
struct Beam {
  int n = 0;
  SweepFrame f;
  alignas(16) float X[32];
  alignas(16) float Y[32];
  alignas(16) float H[32];
  RayPre ray[32];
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
uint32_t beam_occluded(const HostBvh& bvh, const float* tri, const int32_t* tri_object, int64_t n_faces,
                       const Beam& beam, int exclude, float pad, BeamCounters& cnt, uint32_t rays = ~0u,
                       uint32_t* tested = nullptr);

}  // namespace sdprt
