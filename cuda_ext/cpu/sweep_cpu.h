// The sweep backend on the host (include/sdprt/sweep.h has the idea): design nodes in parallel
// (OpenMP), each node's 2D grid built and queried by one thread, so each node's row of bits has one
// writer. Bits come out node-major (one row of receivers per node) and are transposed at the end.
#pragma once
#include <atomic>
#include <cmath>
#include <cstdint>
#include <memory>
#include <vector>

#include "trace_cpu.h"

namespace sdprt {

struct SweepScratch;  // sweep_cpu.cpp: what one thread reuses from node to node

class HostSweep {
 public:
  // vertices V x 3 and faces F x 3 (checked by the caller), receivers as for trace_host but
  // without exclude (pass only the faces that count as occluders): a ray whose bit in in.mask is 0
  // is not traced (bit 0, counted as skipped by the mask). cell: the 2D cell width, 0 = from the mesh.
  HostSweep(const float* vertices, int64_t n_vertices, const int32_t* faces, int64_t n_faces,
            const Receivers& in, float cell, int threads);

  // Sweep the nodes [k0, k1): fills their rows.
  TraceStats run(int k0, int k1, int threads);
  // The bits, R x W, from the rows of every node.
  void bits(uint32_t* out, int threads) const;

  // Nodes run() has finished or skipped (after cancel), all calls; readable while it works.
  int64_t nodes_done() const { return nodes_done_.load(std::memory_order_relaxed); }
  // Makes run() skip the nodes it has not begun and throw "cancelled", this call and every later
  // one: from another thread, to interrupt a bake (progress.run_polled on Ctrl-C).
  void cancel() { cancelled_.store(true, std::memory_order_relaxed); }

  float cell() const { return cell_; }
  int64_t n_receivers() const { return n_recv_; }
  int n_dirs() const { return n_dirs_; }
  int64_t entries() const { return entries_; }  // (cell, triangle) pairs, summed over swept nodes
  double seconds_binning() const { return seconds_bin_; }  // thread-seconds

 private:
  std::vector<float> verts_;
  std::vector<int32_t> faces_;
  std::vector<float> tri_;      // F x 9: the corners, as every backend stores them
  std::vector<float> origins_;  // R x 3: the offset ray origins, in processing order (order_)
  std::vector<double> nrm_;     // 3 x R (x's, then y's, then z's), in processing order
  // boxes of 32 vertices at a time (lo xyz, hi xyz): a node's 2D bounds come from projecting these
  std::vector<float> vert_boxes_;
  std::vector<double> dirs_;
  std::vector<int64_t> order_;
  // per class of nodes (kz, sign of d[kz]), the triangles far side first: their ids (6 x F) and
  // corners in the class's permuted coordinates, corner-major (6 x 9 x F)
  std::unique_ptr<int32_t[]> depth_ids_;
  std::unique_ptr<float[]> depth_corners_;
  int n_dirs_ = 0;
  int64_t n_recv_ = 0;
  float tmax_ = INFINITY;
  float max_coord_ = 0.f;  // largest |coordinate| of the vertices and the ray origins
  float cell_ = 0.f;
  int64_t row_words_ = 0;
  std::vector<uint32_t> rows_;  // N x ceil(R/32)
  std::vector<uint32_t> mask_rows_;  // N x ceil(R/32), in processing order; empty: no mask
  std::vector<std::shared_ptr<SweepScratch>> scratch_;  // one per thread
  int64_t entries_ = 0;
  double seconds_bin_ = 0.0;
  std::atomic<int64_t> nodes_done_{0};
  std::atomic<bool> cancelled_{false};
};

}  // namespace sdprt
