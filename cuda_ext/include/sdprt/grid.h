// What a tracer sees of a spatial hash grid: plain pointers, so that the same view works on the
// host and on the device. Built by grid_cpu.cpp (host) and trace_cuda.cu (device).
#pragma once
#include "hash.h"
#include "vec.h"

namespace sdprt {

struct GridView {
  V3 origin;          // world position of the corner of cell (0, 0, 0)
  float cell;         // edge length of a cell
  float inv_cell;
  int lo[3], hi[3];   // inclusive range of cell coordinates that hold any triangle
  // hash table of occupied cells: key, and the slice [start, start + count) of tri_index
  const uint64_t* keys;
  const uint32_t* start;
  const uint32_t* count;
  uint32_t mask;
  const uint32_t* tri_index;
  // triangles: 9 floats each (a, b, c), and the object each belongs to (nullptr: one object)
  const float* tri;
  const int32_t* tri_object;
  // dense field over a box of cells (nullptr when the box is too large): 0 for a cell that may
  // hold triangles, else a lower bound on the chessboard distance, in cells, to the nearest such
  // cell. Empty space is skipped without probing the hash table, several cells at a time.
  const uint8_t* dist;
  int odims[3];
  int olo[3];
};

// Cell coordinate along one axis of a world coordinate.
SDPRT_HD int cell_coord(float p, float origin, float inv_cell) {
  const float f = (p - origin) * inv_cell;
  // floor without calling into libm, valid for |f| < 2^31
  int i = (int)f;
  if ((float)i > f) --i;
  return i;
}

constexpr int kMaxSkip = 8;  // cap of the distance field

SDPRT_HD int empty_distance(const GridView& g, int x, int y, int z) {
  if (!g.dist) return 0;
  const int ox = x - g.olo[0], oy = y - g.olo[1], oz = z - g.olo[2];
  if (ox < 0 || oy < 0 || oz < 0 || ox >= g.odims[0] || oy >= g.odims[1] || oz >= g.odims[2])
    return 0;  // outside the field: ask the table
  return g.dist[((size_t)oz * (size_t)g.odims[1] + (size_t)oy) * (size_t)g.odims[0] + (size_t)ox];
}

// Conservative cell range of a triangle: its bounding box grown by a small fraction of a cell,
// so that the rounding of the traversal at cell faces can never lose a triangle.
constexpr float kCellPad = 1.0f / 64.0f;

SDPRT_HD void triangle_cells(const GridView& g, V3 a, V3 b, V3 c, int* lo, int* hi) {
  const V3 mn = vmin(vmin(a, b), c), mx = vmax(vmax(a, b), c);
  const float pad = g.cell * kCellPad;
  lo[0] = cell_coord(mn.x - pad, g.origin.x, g.inv_cell);
  lo[1] = cell_coord(mn.y - pad, g.origin.y, g.inv_cell);
  lo[2] = cell_coord(mn.z - pad, g.origin.z, g.inv_cell);
  hi[0] = cell_coord(mx.x + pad, g.origin.x, g.inv_cell);
  hi[1] = cell_coord(mx.y + pad, g.origin.y, g.inv_cell);
  hi[2] = cell_coord(mx.z + pad, g.origin.z, g.inv_cell);
}

}  // namespace sdprt
