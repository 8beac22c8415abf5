// Where a bit of visibility is born: one ray from an offset vertex along a design node, against
// the triangles of a grid cell by cell (any hit ends it), or against every triangle (brute force).
#pragma once
#include "bits.h"
#include "dda.h"
#include "offset.h"
#include "ray_triangle.h"

namespace sdprt {

// Triangles of an object other than `exclude` count as occluders; exclude < 0 keeps them all.
SDPRT_HD bool counts_as_occluder(const int32_t* tri_object, uint32_t t, int exclude) {
  return exclude < 0 || !tri_object || tri_object[t] != exclude;
}

struct TraceCounters {
  uint64_t tri_tests = 0;
  uint64_t cells_visited = 0;
  uint64_t tri_repeats = 0;
};

// The last few triangles a ray tested: a triangle that spans several cells along the ray is
// tested once, not once per cell (triangles near the origin span most of the first cells).
struct Mailbox {
  static constexpr int kSize = 8;
  uint32_t id[kSize];
  int next = 0;
  SDPRT_HD Mailbox() {
    for (int i = 0; i < kSize; ++i) id[i] = 0xffffffffu;
  }
  SDPRT_HD bool seen(uint32_t t) const {
    bool s = false;
    for (int i = 0; i < kSize; ++i) s |= id[i] == t;
    return s;
  }
  SDPRT_HD void put(uint32_t t) {
    id[next] = t;
    next = (next + 1) & (kSize - 1);
  }
};

// The triangles of one slot of the table against the ray (any hit ends it).
SDPRT_HD bool test_slot(const GridView& g, const RayPre& r, int64_t slot, int exclude, Mailbox& mb,
                        TraceCounters& cnt) {
  const uint32_t b = g.start[slot], n = g.count[slot];
  for (uint32_t i = 0; i < n; ++i) {
    const uint32_t t = g.tri_index[b + i];
    if (!counts_as_occluder(g.tri_object, t, exclude)) continue;
    if (mb.seen(t)) { ++cnt.tri_repeats; continue; }
    mb.put(t);
    ++cnt.tri_tests;
    if (hit_any(r, g.tri + 9 * (size_t)t)) return true;
  }
  return false;
}

SDPRT_HD bool test_cell(const GridView& g, const RayPre& r, int x, int y, int z, int exclude,
                        Mailbox& mb, TraceCounters& cnt) {
  const int64_t slot = find_slot(g.keys, g.mask, x, y, z);
  return slot >= 0 && test_slot(g, r, slot, exclude, mb, cnt);
}

// The traversal of one prepared ray. Cells inside the box skip[0..2]..skip[3..5] (when given) are
// not tested: the caller has tested every triangle they hold against this ray already.
SDPRT_HD bool occluded_grid_ray(const GridView& g, const RayPre& r, V3 org, V3 dir, float tmax, int exclude,
                                const int* skip, TraceCounters& cnt) {
  if (g.hi[0] < g.lo[0]) return false;  // no triangles
  // Start where the ray leaves the skipped box, a little before: the cells it crosses until then
  // are all inside the box, and starting early only revisits skipped cells.
  float t_start = 0.f;
  if (skip) t_start = 0.99f * box_exit(g, skip, skip + 3, org, dir);
  if (!(t_start <= tmax)) return false;
  DdaState s = dda_begin(g, g.lo, g.hi, org, dir, tmax, t_start);
  if (!s.alive) return false;
  // a step of the ray that moves it at most one cell along every axis
  const float cell_t = g.cell / max_(max_(absf(dir.x), absf(dir.y)), absf(dir.z));
  Mailbox mb;
  for (;;) {
    ++cnt.cells_visited;
    const int d = empty_distance(g, s.c[0], s.c[1], s.c[2]);
    if (d == 0) {
      const bool skipped = skip && s.c[0] >= skip[0] && s.c[0] <= skip[3] && s.c[1] >= skip[1] &&
                           s.c[1] <= skip[4] && s.c[2] >= skip[2] && s.c[2] <= skip[5];
      if (!skipped && test_cell(g, r, s.c[0], s.c[1], s.c[2], exclude, mb, cnt)) return true;
    } else if (d >= 2) {
      // Every cell within chessboard distance d-1 is empty; from the point where the ray entered
      // this cell it can move d-1 cells along each axis without entering a cell within d.
      if (dda_jump(g, s, org, dir, s.t + (float)(d - 1) * cell_t)) continue;
      return false;
    }
    if (!dda_step(g, s, org)) return false;
  }
}

SDPRT_HD bool occluded_grid(const GridView& g, V3 org, V3 dir, float tmax, int exclude,
                            TraceCounters& cnt) {
  return occluded_grid_ray(g, make_ray(org, dir, tmax), org, dir, tmax, exclude, nullptr, cnt);
}

SDPRT_HD bool occluded_brute(const float* tri, const int32_t* tri_object, uint32_t n_tri, V3 org,
                             V3 dir, float tmax, int exclude, TraceCounters& cnt) {
  const RayPre r = make_ray(org, dir, tmax);
  for (uint32_t t = 0; t < n_tri; ++t) {
    if (!counts_as_occluder(tri_object, t, exclude)) continue;
    ++cnt.tri_tests;
    if (hit_any(r, tri + 9 * (size_t)t)) return true;
  }
  return false;
}

// n·x of a receiver's normal and a node, in double and in this order, so that the host and the
// device agree on the sign of every product, and AO's weights (cpu/ao_cpu) are positive exactly
// where a ray is traced.
SDPRT_HD double front_cosine(const double* n, const double* x) {
  const double a = n[0] * x[0];
  const double b = n[1] * x[1];
  const double c = n[2] * x[2];
  return (a + b) + c;
}

// A ray is traced only toward the front hemisphere of the receiver: n·x > 0.
SDPRT_HD bool in_front(const double* n, const double* x) { return front_cosine(n, x) > 0.0; }

}  // namespace sdprt

namespace sdprt {

// What the moved triangles alone say of a ray of a receiver that did not move, after an update.
// The triangles that stayed are the same floats under the same test, so a ray that was open is
// blocked now exactly when a moved triangle blocks it, and a ray a moved triangle blocks is blocked
// whatever blocked it before. The dirty view lists, per dirty cell, the moved triangles now in it;
// a moved triangle is hit only inside a cell of its own range, which the update made dirty, and a
// ray that crosses no dirty cell has not changed at all. Traverses the dirty cells' box alone,
// skipping through the set's own distance field. Returns -1 when the ray crosses no dirty cell
// (clean), else whether a moved triangle blocks it. (The device's form; the host asks the same of
// the moved triangles through their own hierarchy by beams, and also of their old corners:
// cpu/trace_cpu.h, retrace_host.)
SDPRT_HD int blocked_by_moved(const GridView& d, V3 org, V3 dir, float tmax, int exclude, TraceCounters& cnt) {
  if (d.hi[0] < d.lo[0]) return -1;
  DdaState s = dda_begin(d, d.lo, d.hi, org, dir, tmax);
  if (!s.alive) return -1;
  const float cell_t = d.cell / max_(max_(absf(dir.x), absf(dir.y)), absf(dir.z));
  bool crossed = false, ready = false;
  RayPre r;
  Mailbox mb;
  for (;;) {
    const int e = empty_distance(d, s.c[0], s.c[1], s.c[2]);
    if (e == 0) {
      const int64_t slot = find_slot(d.keys, d.mask, s.c[0], s.c[1], s.c[2]);
      if (slot >= 0) {
        crossed = true;
        if (d.count[slot] > 0) {
          if (!ready) {  // many rays that cross the dirty cells meet only cells the moved triangles left
            r = make_ray(org, dir, tmax);
            ready = true;
          }
          if (test_slot(d, r, slot, exclude, mb, cnt)) return 1;
        }
      }
    } else if (e >= 2) {
      if (dda_jump(d, s, org, dir, s.t + (float)(e - 1) * cell_t)) continue;
      break;
    }
    if (!dda_step(d, s, org)) break;
  }
  return crossed ? 0 : -1;
}

// A sphere around the dirty cells, in world units (HostGrid::dirty_bound computes it, on the host,
// for the host's and the device's incremental trace alike): what a receiver's rays must reach to
// have changed.
struct DirtySphere {
  double c[3];
  double r;
  bool any;
};

// A receiver that did not move keeps all its bits when the dirty sphere lies wholly behind its
// tangent plane, or beyond max_distance (margins far above rounding).
SDPRT_HD bool dirty_out_of_reach(const DirtySphere& s, V3 o, const double* n, float tmax) {
  const double vx = s.c[0] - o.x, vy = s.c[1] - o.y, vz = s.c[2] - o.z;
  const double rr = s.r * 1.001 + 1e-30;
  const double nl = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
  const bool behind = vx * n[0] + vy * n[1] + vz * n[2] < -rr * nl;
  const bool beyond = tmax < INFINITY && sqrt(vx * vx + vy * vy + vz * vz) - rr > 1.001 * (double)tmax;
  return behind || beyond;
}

// A cheap conservative filter before blocked_by_moved: the cone of directions from `org` that can
// reach a sphere (centre c, radius r) holding the dirty cells. Receivers inside it keep every ray.
struct ConeFilter {
  double ax, ay, az;  // unit axis toward the centre
  double cos_half;    // rays with dir . axis below this miss the sphere
  bool all;           // the origin is inside (or near) the sphere: no filtering
};

SDPRT_HD ConeFilter make_cone_filter(V3 org, const double* c, double r) {
  ConeFilter f;
  const double vx = c[0] - (double)org.x, vy = c[1] - (double)org.y, vz = c[2] - (double)org.z;
  const double L = sqrt(vx * vx + vy * vy + vz * vz);
  const double rr = r * 1.001 + 1e-30;  // margin: the test must never drop a ray that meets the box
  f.all = !(L > rr * 1.0001);
  if (f.all) return f;
  f.ax = vx / L;
  f.ay = vy / L;
  f.az = vz / L;
  f.cos_half = sqrt(L * L - rr * rr) / L - 1e-9;
  return f;
}

SDPRT_HD bool cone_may_reach(const ConeFilter& f, const double* d) {
  if (f.all) return true;
  return d[0] * f.ax + d[1] * f.ay + d[2] * f.az >= f.cos_half;
}

// The near field of a receiver (both backends): a vertex's rays share their origin o, so the
// triangles of the (2 kNear + 1)^3 cells around it are gathered once per vertex and tested first;
// the traversal then skips those cells. Per vertex and triangle, two exact prunings:
//  - a triangle with every corner strictly below the tangent plane (n . (v - o) < 0) cannot meet
//    a ray with n . d > 0;
//  - a ray can only meet the triangle inside the cone from o that bounds its corner directions,
//    so the ray/triangle test runs only where d . axis >= cmin, with a margin far above rounding
//    (1e-3 in the cosine); cones wider than ~87 degrees are always tested (cmin = -2).
// A ray is still tested against every triangle of every cell it crosses.
constexpr int kNear = 1;

struct NearCone {
  float ax, ay, az, cmin;
  bool culled;
};

SDPRT_HD void near_box(const GridView& g, V3 o, int* box) {
  for (int a = 0; a < 3; ++a) {
    const int c = cell_coord(o[a], g.origin[a], g.inv_cell);
    box[a] = c - kNear;
    box[a + 3] = c + kNear;
  }
}

SDPRT_HD NearCone near_cone(V3 o, const double* n, const float* p) {
  NearCone k{0.f, 0.f, 0.f, -2.f, false};
  double u[3][3], len[3];
  bool all_below = true;
  for (int c = 0; c < 3; ++c) {
    for (int a = 0; a < 3; ++a) u[c][a] = (double)p[3 * c + a] - (double)o[a];
    const double h = u[c][0] * n[0] + u[c][1] * n[1] + u[c][2] * n[2];
    all_below = all_below && h < 0.0;
    len[c] = sqrt(u[c][0] * u[c][0] + u[c][1] * u[c][1] + u[c][2] * u[c][2]);
  }
  if (all_below) {
    k.culled = true;
    return k;
  }
  if (!(len[0] > 0 && len[1] > 0 && len[2] > 0)) return k;
  double s[3] = {0, 0, 0};
  for (int c = 0; c < 3; ++c)
    for (int a = 0; a < 3; ++a) s[a] += u[c][a] / len[c];
  const double sl = sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2]);
  if (!(sl > 1e-6)) return k;
  double lo = 1.0;
  for (int c = 0; c < 3; ++c) lo = min_(lo, (u[c][0] * s[0] + u[c][1] * s[1] + u[c][2] * s[2]) / (len[c] * sl));
  if (lo > 0.05) {
    k.cmin = (float)(lo - 1e-3);
    k.ax = (float)(s[0] / sl);
    k.ay = (float)(s[1] / sl);
    k.az = (float)(s[2] / sl);
  }
  return k;
}

SDPRT_HD bool near_may_hit(float ax, float ay, float az, float cmin, V3 d) {
  return ax * d.x + ay * d.y + az * d.z >= cmin;
}

// The ray of receiver (p, n) toward node x, as both backends build it.
SDPRT_HD V3 receiver_origin(const float* p, const double* n, float scale) {
  return offset_origin(load_v3(p), V3{(float)n[0], (float)n[1], (float)n[2]}, scale);
}

}  // namespace sdprt
