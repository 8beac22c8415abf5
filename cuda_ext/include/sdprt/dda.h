// 3D-DDA through the cells of a grid (J. Amanatides, A. Woo, "A Fast Voxel Traversal Algorithm
// for Ray Tracing", Eurographics 1987), restricted to the box of occupied cells. The crossing
// parameter of the next cell face is computed afresh from the face's position at every step
// (not accumulated), so its error stays a few ulps of the box however long the ray.
#pragma once
#include "grid.h"

namespace sdprt {

struct DdaState {
  int c[3], step[3], stop[3];
  float inv_d[3];
  float next[3];  // crossing parameter of the face that leaves the current cell, per axis
  float t, t_end;
  bool alive;
};

// Crossing parameter of the face that leaves the current cell along axis a.
SDPRT_HD float dda_next_t(const GridView& g, const DdaState& s, V3 org, int a) {
  if (s.step[a] == 0) return 3.402823466e38f;
  const int face = s.c[a] + (s.step[a] > 0 ? 1 : 0);
  return (g.origin[a] + (float)face * g.cell - org[a]) * s.inv_d[a];
}

// Clip the segment org + t dir, t in [0, tmax], to the box of cells [lo, hi] and find the first cell.
SDPRT_HD DdaState dda_begin(const GridView& g, const int* lo, const int* hi, V3 org, V3 dir, float tmax,
                            float tmin = 0.f) {
  DdaState s;
  float t0 = tmin, t1 = tmax;
  for (int a = 0; a < 3; ++a) {
    const float o = org[a], d = dir[a];
    const float bmin = g.origin[a] + (float)lo[a] * g.cell;
    const float bmax = g.origin[a] + (float)(hi[a] + 1) * g.cell;
    s.inv_d[a] = 1.0f / d;  // +-inf for d == 0
    if (d == 0.f) {
      if (o < bmin || o > bmax) { s.alive = false; return s; }
    } else {
      float ta = (bmin - o) * s.inv_d[a], tb = (bmax - o) * s.inv_d[a];
      if (ta > tb) { const float t = ta; ta = tb; tb = t; }
      t0 = max_(t0, ta);
      t1 = min_(t1, tb);
    }
  }
  s.alive = t0 <= t1;
  s.t = t0;
  s.t_end = t1;
  if (!s.alive) return s;
  for (int a = 0; a < 3; ++a) {
    const float p = org[a] + dir[a] * t0;
    int c = cell_coord(p, g.origin[a], g.inv_cell);
    c = max_(lo[a], min_(hi[a], c));
    s.c[a] = c;
    s.step[a] = dir[a] > 0.f ? 1 : (dir[a] < 0.f ? -1 : 0);
    s.stop[a] = dir[a] > 0.f ? hi[a] + 1 : lo[a] - 1;
  }
  for (int a = 0; a < 3; ++a) s.next[a] = dda_next_t(g, s, org, a);
  return s;
}

// Move to the next cell; false once the segment has left the box or ended.
SDPRT_HD bool dda_step(const GridView& g, DdaState& s, V3 org) {
  const float tx = s.next[0], ty = s.next[1], tz = s.next[2];
  const int a = tx < ty ? (tx < tz ? 0 : 2) : (ty < tz ? 1 : 2);
  const float tn = s.next[a];
  if (tn > s.t_end) return false;
  s.c[a] += s.step[a];
  if (s.c[a] == s.stop[a]) return false;
  s.t = tn;
  s.next[a] = dda_next_t(g, s, org, a);
  return true;
}

// Parameter at which the ray leaves the box of cells [lo, hi] (it starts inside it).
SDPRT_HD float box_exit(const GridView& g, const int* lo, const int* hi, V3 org, V3 dir) {
  float t1 = 3.402823466e38f;
  for (int a = 0; a < 3; ++a) {
    if (dir[a] == 0.f) continue;
    const float face = dir[a] > 0.f ? g.origin[a] + (float)(hi[a] + 1) * g.cell : g.origin[a] + (float)lo[a] * g.cell;
    t1 = min_(t1, (face - org[a]) / dir[a]);
  }
  return max_(t1, 0.f);
}

// Move to the cell of the point at parameter t (a jump over empty cells); false past the end.
SDPRT_HD bool dda_jump(const GridView& g, DdaState& s, V3 org, V3 dir, float t) {
  if (!(t <= s.t_end)) return false;
  int c[3];
  for (int a = 0; a < 3; ++a) {
    c[a] = s.c[a];
    if (s.step[a] == 0) continue;
    const int n = cell_coord(org[a] + dir[a] * t, g.origin[a], g.inv_cell);
    // never behind the current cell along the direction of travel; past the box: done
    if (s.step[a] > 0) {
      c[a] = max_(n, s.c[a]);
      if (c[a] >= s.stop[a]) return false;
    } else {
      c[a] = min_(n, s.c[a]);
      if (c[a] <= s.stop[a]) return false;
    }
  }
  for (int a = 0; a < 3; ++a) s.c[a] = c[a];
  s.t = t;
  for (int a = 0; a < 3; ++a) s.next[a] = dda_next_t(g, s, org, a);
  return true;
}

}  // namespace sdprt
