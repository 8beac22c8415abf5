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
  float f = (p - origin) * inv_cell;
  // saturated at +-2^30 cells, far outside any grid (at most 2^19 cells a side), so that the cast
  // below is defined and a box of cells around the point stays small: a ray origin far from a
  // grid of tiny cells had given a near box of ~2^32 cells, swept cell by cell (a hang). NaN -> 2^30.
  f = f < 1073741824.f ? f : 1073741824.f;
  f = f > -1073741824.f ? f : -1073741824.f;
  // floor without calling into libm
  int i = (int)f;
  if ((float)i > f) --i;
  return i;
}

constexpr int kMaxSkip = 8;  // cap of the distance field

// The field is stored in 4x4x4 bricks of one byte a cell: one cache line holds a brick, so a ray
// finds the next cells it visits, whatever its direction, mostly in the line it already has.
// Field dimensions are multiples of 4.
// The index splits into a row's part and a cell's part along the row, so that a pass along x
// computes the row's once.
SDPRT_HD size_t brick_row(int y, int z, const int* dims) {
  const size_t brick = ((size_t)(z >> 2) * (size_t)(dims[1] >> 2) + (size_t)(y >> 2)) * (size_t)(dims[0] >> 2);
  return brick * 64 + (size_t)(((z & 3) << 4) | ((y & 3) << 2));
}
SDPRT_HD size_t brick_col(int x) { return (size_t)(x >> 2) * 64 + (size_t)(x & 3); }
SDPRT_HD size_t field_index(int x, int y, int z, const int* dims) { return brick_row(y, z, dims) + brick_col(x); }

SDPRT_HD int empty_distance(const GridView& g, int x, int y, int z) {
  if (!g.dist) return 0;
  const int ox = x - g.olo[0], oy = y - g.olo[1], oz = z - g.olo[2];
  if (ox < 0 || oy < 0 || oz < 0 || ox >= g.odims[0] || oy >= g.odims[1] || oz >= g.odims[2])
    return 0;  // outside the field: ask the table
  return g.dist[field_index(ox, oy, oz, g.odims)];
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

// The centre of cell c along axis a, and half the edge of a cell grown by kCellPad: the box a
// triangle's overlap is tested against, by for_each_cell and by the host's four-lane twin
// (cpu/grid_cpu.cpp, BoxCells), which must test the same boxes.
SDPRT_HD float cell_centre(const GridView& g, int c, int a) { return g.origin[a] + ((float)c + 0.5f) * g.cell; }
SDPRT_HD float grown_half_cell(const GridView& g) { return g.cell * (0.5f + kCellPad); }

// Triangle/box overlap by separating axes (T. Akenine-Möller, "Fast 3D Triangle-Box Overlap
// Testing", JGT 6(1), 2001). Used with boxes grown by kCellPad, which dwarfs its rounding.
// The host's build runs it four cells at a time (cpu/grid_cpu.cpp, tri_box_overlap4), with these
// operations in this order on each lane: a change here is a change there
// (test_small_triangles_bin_into_the_cells_their_box_walk_finds compares both with an independent walk).
SDPRT_HD bool tri_box_overlap(V3 c, float h, V3 a, V3 b, V3 cc) {
  const V3 v0 = a - c, v1 = b - c, v2 = cc - c;
  for (int ax = 0; ax < 3; ++ax) {
    const float mn = min_(min_(v0[ax], v1[ax]), v2[ax]);
    const float mx = max_(max_(v0[ax], v1[ax]), v2[ax]);
    if (mn > h || mx < -h) return false;
  }
  const V3 e[3] = {v1 - v0, v2 - v1, v0 - v2};
  const V3 v[3] = {v0, v1, v2};
  for (int i = 0; i < 3; ++i) {
    const V3 E = e[i];
    // axes x × E, y × E, z × E
    float p0, p1, p2, r;
    p0 = E.y * v[0].z - E.z * v[0].y; p1 = E.y * v[1].z - E.z * v[1].y; p2 = E.y * v[2].z - E.z * v[2].y;
    r = h * (absf(E.y) + absf(E.z));
    if (min_(min_(p0, p1), p2) > r || max_(max_(p0, p1), p2) < -r) return false;
    p0 = E.z * v[0].x - E.x * v[0].z; p1 = E.z * v[1].x - E.x * v[1].z; p2 = E.z * v[2].x - E.x * v[2].z;
    r = h * (absf(E.x) + absf(E.z));
    if (min_(min_(p0, p1), p2) > r || max_(max_(p0, p1), p2) < -r) return false;
    p0 = E.x * v[0].y - E.y * v[0].x; p1 = E.x * v[1].y - E.y * v[1].x; p2 = E.x * v[2].y - E.y * v[2].x;
    r = h * (absf(E.x) + absf(E.y));
    if (min_(min_(p0, p1), p2) > r || max_(max_(p0, p1), p2) < -r) return false;
  }
  // plane of the triangle
  const V3 e0 = e[0], e1 = e[1];
  const V3 n{e0.y * e1.z - e0.z * e1.y, e0.z * e1.x - e0.x * e1.z, e0.x * e1.y - e0.y * e1.x};
  const float d = -(n.x * v0.x + n.y * v0.y + n.z * v0.z);
  const float r = h * (absf(n.x) + absf(n.y) + absf(n.z));
  return !(d > r || d < -r);  // d: the plane's value at the box centre
}

// The extent along axis `out` of the triangle (a, b, c) clipped to n half-spaces (Sutherland-
// Hodgman: at most 3 + n corners), the k-th p[axis[k]] >= bound[k] for even k and <= for odd k;
// false when none of it is inside.
SDPRT_HD bool clipped_extent(V3 a, V3 b, V3 c, const int* axis, const float* bound, int n_planes, int out,
                             float& lo, float& hi) {
  float p[8][3] = {{a.x, a.y, a.z}, {b.x, b.y, b.z}, {c.x, c.y, c.z}};
  int n = 3;
  for (int k = 0; k < n_planes; ++k) {
    const int ax = axis[k];
    const float s = (k & 1) ? -1.f : 1.f;
    float q[8][3];
    int m = 0;
    for (int i = 0; i < n; ++i) {
      const int j = i + 1 < n ? i + 1 : 0;
      const float ci = s * (p[i][ax] - bound[k]), cj = s * (p[j][ax] - bound[k]);
      if (ci >= 0.f) {
        for (int d = 0; d < 3; ++d) q[m][d] = p[i][d];
        ++m;
      }
      if ((ci >= 0.f) != (cj >= 0.f)) {
        const float t = ci / (ci - cj);
        for (int d = 0; d < 3; ++d) q[m][d] = p[i][d] + t * (p[j][d] - p[i][d]);
        ++m;
      }
    }
    n = m;
    if (n == 0) return false;
    for (int i = 0; i < n; ++i)
      for (int d = 0; d < 3; ++d) p[i][d] = q[i][d];
  }
  lo = hi = p[0][out];
  for (int i = 1; i < n; ++i) lo = min_(lo, p[i][out]), hi = max_(hi, p[i][out]);
  return true;
}

// The extent along x of the triangle clipped to the slab y in [y0, y1], z in [z0, z1].
SDPRT_HD bool slab_extent_x(V3 a, V3 b, V3 c, float y0, float y1, float z0, float z1, float& xlo, float& xhi) {
  const int axis[4] = {1, 1, 2, 2};
  const float bound[4] = {y0, y1, z0, z1};
  return clipped_extent(a, b, c, axis, bound, 4, 0, xlo, xhi);
}

// The extent along y of the triangle clipped to the slab z in [z0, z1].
SDPRT_HD bool slab_extent_y(V3 a, V3 b, V3 c, float z0, float z1, float& ylo, float& yhi) {
  const int axis[2] = {2, 2};
  const float bound[2] = {z0, z1};
  return clipped_extent(a, b, c, axis, bound, 2, 1, ylo, yhi);
}

// Calls f(x, y, z) for every cell of the range [lo, hi] that the triangle overlaps (grown
// cells), and returns how many. Build, update and the device build all bin with this. A large
// range is walked layer by layer (z) and row by row (y), each layer only over the rows the
// triangle clipped to the layer's slab reaches and each row only where the triangle clipped to the
// row's slab lies, a cell wider on each side: a long slanted triangle costs its area in cells, not
// its box's volume or its box's square of rows. The cells, their order and the test that decides
// each are the same.
template <class F>
SDPRT_HD int64_t for_each_cell(const GridView& g, V3 a, V3 b, V3 c, const int* lo, const int* hi, F&& f) {
  if (lo[0] == hi[0] && lo[1] == hi[1] && lo[2] == hi[2]) {
    f(lo[0], lo[1], lo[2]);
    return 1;
  }
  const float h = grown_half_cell(g);
  const bool by_rows = (int64_t)(hi[0] - lo[0] + 1) * (hi[1] - lo[1] + 1) * (hi[2] - lo[2] + 1) > 64;
  const float slab = h + g.cell * 0.0625f;  // the grown cells and a margin far above rounding
  int64_t n = 0;  // a large triangle at a fine cell covers more than 2^31
  for (int z = lo[2]; z <= hi[2]; ++z) {
    const float cz = cell_centre(g, z, 2);
    int y0 = lo[1], y1 = hi[1];
    if (by_rows) {  // only the rows the triangle's part in this layer can reach: a sliver's box is
                    // a vast square of rows, its layer a few
      float ya, yb;
      if (!slab_extent_y(a, b, c, cz - slab, cz + slab, ya, yb)) continue;
      y0 = max_(lo[1], cell_coord(ya - slab, g.origin.y, g.inv_cell) - 1);
      y1 = min_(hi[1], cell_coord(yb + slab, g.origin.y, g.inv_cell) + 1);
    }
    for (int y = y0; y <= y1; ++y) {
      int x0 = lo[0], x1 = hi[0];
      if (by_rows) {
        const float cy = cell_centre(g, y, 1);
        float xa, xb;
        if (!slab_extent_x(a, b, c, cy - slab, cy + slab, cz - slab, cz + slab, xa, xb)) continue;
        x0 = max_(lo[0], cell_coord(xa - slab, g.origin.x, g.inv_cell) - 1);
        x1 = min_(hi[0], cell_coord(xb + slab, g.origin.x, g.inv_cell) + 1);
      }
      for (int x = x0; x <= x1; ++x) {
        const V3 centre{cell_centre(g, x, 0), cell_centre(g, y, 1), cz};
        if (tri_box_overlap(centre, h, a, b, c)) {
          f(x, y, z);
          ++n;
        }
      }
    }
  }
  return n;
}

}  // namespace sdprt
