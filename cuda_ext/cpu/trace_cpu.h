// Scheduling of the host backends: receivers in parallel (OpenMP), each receiver's rays in turn.
// What a ray computes comes from include/sdprt/trace.h, shared with the CUDA backend.
#pragma once
#include <cmath>
#include <vector>

#include <sdprt/trace.h>

#include "grid_cpu.h"

namespace sdprt {

struct Receivers {
  const float* pos = nullptr;    // R x 3, float32: the vertices
  const double* nrm = nullptr;   // R x 3: their normals
  int64_t count = 0;
  const double* dirs = nullptr;  // N x 3: design nodes (unit vectors)
  int n_dirs = 0;
  float tmax = INFINITY;         // max_distance
  float scale = 1.f;             // largest coordinate magnitude of the receivers' object
  const int32_t* exclude = nullptr;  // per receiver: object whose triangles do not occlude it
  const uint32_t* mask = nullptr;    // R x W: only rays whose bit is set here are traced
  // R x W: the receivers' hemisphere words (bit k: in_front of node k), when the caller keeps them
  // (front_words_host) across incremental traces of receivers whose normals did not change
  const uint32_t* front = nullptr;
  // order in which receivers are processed (a permutation of [0, R), e.g. Z-order): neighbours
  // in space run one after another and share cache lines; results do not depend on it
  const int64_t* order = nullptr;
};

struct TraceStats {
  uint64_t rays_traced = 0;
  uint64_t rays_skipped_hemisphere = 0;
  uint64_t rays_skipped_mask = 0;
  uint64_t rays_skipped_clean = 0;  // incremental: the ray meets nothing that moved (host: no
                                    // moved triangle's range, before or after; device: no dirty cell)
  uint64_t rays_moved_only = 0;     // incremental: settled by the moved triangles alone
  uint64_t tri_tests = 0;
  uint64_t cells_visited = 0;
  uint64_t words_changed = 0;
  uint64_t tri_repeats = 0;  // tests saved by the mailbox
  uint64_t beam_nodes = 0;   // nodes of the hierarchy the beams visited
  void add(const TraceStats& o);
};

// Grid: ray by ray through the hash grid; Beam: receivers in clusters, each node's rays of a
// cluster together through the triangles' hierarchy (beam_cpu.h). The same bits.
enum class Method { Brute, Grid, Beam };

// The sphere of the grid's dirty cells (HostGrid::dirty_bound), as the incremental traces use it.
inline DirtySphere dirty_sphere(const HostGrid& g) {
  DirtySphere s{{0, 0, 0}, 0, false};
  g.dirty_bound(s.c, s.r);
  s.any = g.has_dirty() && s.r >= 0;
  return s;
}

// The hemisphere words of R receivers (R x W): bit k of a receiver's word k/32 is in_front(n, x_k).
void front_words_host(const double* nrm, int64_t R, const double* dirs, int n_dirs, uint32_t* out, int threads);

// Full trace of the receivers order[r0..r1) (or [r0, r1)): writes their words of `bits` (R x W).
TraceStats trace_host(const HostGrid& grid, Method method, const Receivers& in, int64_t r0,
                      int64_t r1, uint32_t* bits, int threads);

// Incremental trace after grid.update(): receivers flagged in `moved` are traced in full, by beams.
// The others only along rays toward the dirty cells, first against what the cells hold, the moved
// triangles alone, by beams through their own hierarchy (grid.moved_triangles): a ray they block
// now is blocked, an open ray they do not block stays open, and a blocked one stays blocked unless
// they blocked it before (their old corners); only those are traced in full, at the end, node by
// node, gathered from all clusters into beams through the hierarchy of all the triangles. (The
// device asks the same of the moved triangles cell by cell through the dirty cells,
// include/sdprt/retrace.h, and traces every blocked ray they do not block in full: the same bits.)
// Bits are updated in place; the flat indices of the words that changed are appended to `changed`
// in increasing order.
TraceStats retrace_host(const HostGrid& grid, const Receivers& in, const uint8_t* moved, int64_t r0,
                        int64_t r1, uint32_t* bits, std::vector<uint64_t>* changed, int threads);

}  // namespace sdprt
