// The spatial hash grid on the host: built in parallel (per-triangle cell counts, prefix sums,
// scatter, parallel sort by cell key, lock-free insertion into the cell table), and updated in
// place when triangles move (their entries are removed from the cells they left and inserted
// into the cells they entered; those cells become the dirty set of the next incremental trace).
#pragma once
#include <sdprt/grid.h>

#include "beam_cpu.h"

#include <memory>
#include <string>
#include <vector>

namespace sdprt {

struct GridBuildStats {
  double seconds = 0.0;
  uint64_t entries = 0;
  uint64_t cells = 0;
};

// Every array behind view() and dirty_view(), with its length: what a device mirror copies.
struct GridArrays {
  const uint64_t* keys; size_t n_slots;  // start and count have n_slots too
  const uint32_t* start;
  const uint32_t* count;
  const uint32_t* pool; size_t n_pool;
  const float* tri; size_t n_tri_floats;
  const int32_t* tri_object; size_t n_objects;
  const uint8_t* dist; size_t n_dist;
  const uint64_t* dirty_keys; size_t n_dirty_slots;  // dirty_start and dirty_count have n_dirty_slots too
  const uint32_t* dirty_start;
  const uint32_t* dirty_count;
  const uint32_t* dirty_pool; size_t n_dirty_pool;
  const uint8_t* dirty_dist; size_t n_dirty_dist;
};

class HostGrid {
 public:
  // vertices: V x 3 float32; faces: F x 3 int32 (validated by the caller); objects: F or nullptr.
  // cell_size <= 0 chooses it from the mesh.
  void build(const float* vertices, int64_t n_vertices, const int32_t* faces, int64_t n_faces,
             const int32_t* objects, float cell_size, int threads);

  // New positions of all vertices; the triangles that touch a vertex whose position changed are
  // re-binned. Returns the number of triangles moved. Fills the dirty-cell set.
  int64_t update(const float* vertices, int64_t n_vertices, int threads);

  GridView view() const;
  GridArrays arrays() const;

  // The cells touched by the last update, sorted, as a view whose table holds only them, each
  // listing the moved triangles now in it (a cell they only left lists none); the box of the view
  // is their bounding box.
  GridView dirty_view() const;
  bool has_dirty() const { return !dirty_keys_.empty(); }
  // A sphere holding every dirty cell whole (world units; r < 0 when there are none): the smaller
  // of the box's and a Ritter sphere of the cells, so that fewer receivers and rays are in reach.
  void dirty_bound(double* c, double& r) const { c[0] = dsc_[0], c[1] = dsc_[1], c[2] = dsc_[2], r = dsr_; }
  const std::vector<uint64_t>& dirty_keys() const { return dirty_keys_; }
  void clear_dirty();

  float cell_size() const { return cell_; }
  int64_t n_faces() const { return n_faces_; }
  int64_t n_vertices() const { return n_vertices_; }
  const float* triangles() const { return tri_.data(); }
  const int32_t* objects() const { return has_objects_ ? tri_object_.data() : nullptr; }
  const GridBuildStats& build_stats() const { return stats_; }
  uint64_t occupied_cells() const { return n_cells_; }
  uint64_t entries() const;
  void box(int* lo, int* hi) const;

  // The bounding volume hierarchy of the triangles as they are now, for beams (beam_cpu.h): built
  // on first use after a build or an update that moved something. Ask outside parallel regions.
  const HostBvh& bvh(int threads) const;
  int64_t bvh_builds() const { return bvh_.builds(); }
  int64_t table_rebuilds() const { return table_rebuilds_; }  // updates that re-laid the table (grown or compacted)

  // The triangles the last update moved, as they are now (old = false) or as they were before it:
  // their corners (9 floats each, in triangle order), objects (nullptr: one object) and hierarchy.
  struct Moved {
    const float* tri;
    const int32_t* objects;
    int64_t count;
    const HostBvh* bvh;
  };
  Moved moved_triangles(bool old, int threads) const;

  // Vertex positions currently binned (float32, V x 3).
  const std::vector<float>& positions() const { return verts_; }

  // What the last build or update changed, for a device mirror of arrays() (retrace_cuda.cu): a
  // mirror of the grid as it was just before (generation - 1) brings itself up to date from this
  // alone, any other copies everything. The dirty set is not in it (it is made anew each update).
  struct LastChange {
    uint64_t generation;  // 1 after the build, + 1 for each update that moved something
    bool all;             // a build, or the table re-laid (grown or compacted): keys, lists, all
    bool dist;            // the distance field changed (cells became occupied), within
    int dist_lo[3], dist_hi[3];  // these field cells (inclusive; field coordinates, as field_index's)
    const int64_t* slots;  // the table slots whose key, start or count changed, and so their lists
    size_t n_slots;
    const int32_t* tris;  // the triangles whose corners changed
    size_t n_tris;
  };
  LastChange last_change() const;
  // The device's mirror of this grid, kept between retraces (type-erased: the host code does not
  // know CUDA; freed with the grid).
  std::shared_ptr<void>& device_mirror() const { return device_mirror_; }

  // For the tests: the next update fails part way, after it has begun to change the grid, as an
  // allocation there would (the memory checks run before that point; a vector's reallocation or
  // the table's rebuild can still fail after it).
  void fail_next_update() { fail_next_update_ = true; }
  // For the tests: a distance field out of its bricks, in (z, y, x) order, its first cell at lo;
  // which 0: the occupied cells' field, 1: the dirty cells'. Empty where the grid keeps none.
  std::vector<uint8_t> distance_field(int which, int* lo, int* dims) const;
  bool broken() const { return broken_; }

  // sort_by_cell on pairs given as arrays, in place: for the tests
  static void sort_pairs(uint64_t* keys, uint32_t* tris, size_t n, int threads);

 private:
  // An update that failed after it had begun to change the grid leaves lists and corners that
  // disagree: every later use refuses (view, arrays, bvh, update), rather than trace such a grid.
  void refuse_if_broken() const;
  bool broken_ = false, fail_next_update_ = false;
  void fill_triangles(int threads);  // tri_ from verts_ and faces_
  void rebuild_table(size_t min_cells, int threads);
  int64_t table_rebuilds_ = 0;
  void build_distance();
  // Recompute the distance field over the cells [lo, hi] (clipped to the field).
  void refresh_distance(const int* lo, const int* hi, int threads);
  bool set_occupied(int x, int y, int z);  // true when the cell was empty in the field

  int64_t n_vertices_ = 0, n_faces_ = 0;
  std::vector<float> verts_;
  std::vector<int32_t> faces_;
  std::vector<float> tri_;
  std::vector<int32_t> tri_object_;
  bool has_objects_ = false;
  std::vector<int32_t> tri_range_;  // 6 per triangle: lo xyz, hi xyz of its cells

  V3 origin_{0, 0, 0};
  float cell_ = 1.f;
  int lo_[3] = {0, 0, 0}, hi_[3] = {-1, -1, -1};

  std::vector<uint64_t> keys_;
  std::vector<uint32_t> start_, count_, cap_;
  uint32_t mask_ = 0;
  uint64_t n_cells_ = 0;
  std::vector<uint32_t> pool_;

  std::vector<uint8_t> dist_;
  int olo_[3] = {0, 0, 0}, odims_[3] = {0, 0, 0};

  void build_dirty_distance(int threads);
  std::vector<uint64_t> dirty_keys_;
  std::vector<uint8_t> dirty_dist_;
  int dolo_[3] = {0, 0, 0}, ddims_[3] = {0, 0, 0};
  std::vector<uint64_t> dirty_table_;
  std::vector<uint32_t> dirty_start_, dirty_count_, dirty_pool_;  // per slot of dirty_table_
  std::vector<int32_t> moved_;                       // the triangles the last update moved
  std::vector<float> moved_tri_[2];                    // their corners now [0] and before [1]
  std::vector<int32_t> moved_obj_;                     // their objects
  struct KeyTri {  // a (cell, triangle) pair, ordered by cell then triangle
    uint64_t key;
    uint32_t tri;
    bool operator<(const KeyTri& o) const { return key < o.key || (key == o.key && tri < o.tri); }
  };
  // sorts pairs by cell, each cell's pairs kept in their order (grid_cpu.cpp)
  static void sort_by_cell(std::vector<KeyTri>& pairs, int threads);
  // the cells of the last update's moved triangles as it binned them, sorted (key, triangle): when
  // the same triangles move again (an animation), the cells they leave, without binning them again
  std::vector<int32_t> bins_moved_;
  std::vector<KeyTri> bins_;
  mutable HostBvh moved_bvh_[2];
  mutable bool moved_bvh_ready_[2] = {false, false};
  uint32_t dirty_mask_ = 0;
  double dsc_[3] = {0, 0, 0}, dsr_ = -1.0;  // dirty_bound()
  void bound_dirty();
  int dlo_[3] = {0, 0, 0}, dhi_[3] = {-1, -1, -1};

  GridBuildStats stats_;
  uint64_t generation_ = 0;
  bool changed_all_ = true, changed_dist_ = true;
  int changed_dist_lo_[3] = {0, 0, 0}, changed_dist_hi_[3] = {-1, -1, -1};  // field cells refresh_distance rewrote
  std::vector<int64_t> changed_slots_;
  std::vector<int32_t> changed_tris_;  // (moved_ is cleared with the dirty set)
  mutable std::shared_ptr<void> device_mirror_;
  mutable HostBvh bvh_;
  mutable bool bvh_ready_ = false;
};

// Chessboard distance (capped at kMaxSkip) to the nearest zero cell, recomputed over the cells
// [r0, r1] of a brick-layout field of dimensions dims; cells outside the field count as zero.
void chessboard_transform(uint8_t* field, const int* dims, const int* r0, const int* r1, int threads);

float auto_cell_size(const float* tri, int64_t n_faces, V3 lo, V3 hi);

// Refusals shared by the host grid and the device's (trace_cuda.cu), with the same messages: a
// cell too small for the extent lo..hi (the cell keys hold 2^21 cells an axis), and a grid of
// 2^32 entries or more (the lists are indexed in 32 bits).
void check_cell_size(V3 lo, V3 hi, float cell);
// limit: the lists' 32-bit indices (the host's), or less where a library counts in int (the device's CUB)
void check_entry_count(uint64_t n_entries, uint64_t limit = 0xffffffffull);
// At least how many (cell, triangle) entries a grid of these triangles (F x 9 floats) holds at
// this cell size.
double entries_lower_bound(const float* tri, int64_t n_faces, float cell);
// The same of an indexed mesh (vertices V x 3, faces F x 3, indices in range).
double entries_lower_bound(const float* verts, const int32_t* faces, int64_t n_faces, float cell);
// Before a grid's count, which takes as long as the entries are many: a lower bound on them, and
// check_entry_count and the memory check on it (the message says "at least"), so that a cell far
// too fine for the triangles is refused at once instead of after minutes of counting. `moved`: the
// triangles are an update's moved ones, in their new places, and the messages say so.
void check_entries_lower_bound(const float* tri, int64_t n_faces, float cell, size_t bytes_per_entry, bool moved);
// Mean edge length of the triangles (F x 9 floats), from a sample.
double mean_edge_length(const float* tri, int64_t n_faces);

}  // namespace sdprt
