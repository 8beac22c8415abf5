// The sweep: all the rays of one design node are parallel, so in the plane across that direction
// a ray is a point and a triangle a 2D region. A 2D grid in that plane, rebuilt per node, is then
// an exact acceleration structure with no traversal at all: a ray looks in the one cell under its
// origin and tests the triangles there that reach in front of it, with the same watertight test
// (ray_triangle.h) as every other backend, so the bits equal brute force's.
//
// The plane's coordinates are those of the Woop test itself: X = p[kx] - sx p[kz],
// Y = p[ky] - sy p[kz] (the shear of make_ray), so "the origin lies outside a triangle's padded 2D
// box" implies the test's own sheared corners all lie on one side of the origin. The depth key
// H = sign(d[kz]) p[kz] is exact, and the test can only hit a triangle with some corner of
// H > H(origin): with every corner at or behind the origin's key, T has the sign that rejects.
#pragma once
#include "ray_triangle.h"

namespace sdprt {

struct SweepFrame {
  RayPre ray;     // make_ray at the origin: the axis permutation and shear every ray shares
  float sign;     // sign of d[kz]: H = sign * p[kz]
};

SDPRT_HD SweepFrame make_sweep_frame(V3 dir, float tmax) {
  SweepFrame f;
  f.ray = make_ray(V3{0.f, 0.f, 0.f}, dir, tmax);
  f.sign = dir[f.ray.kz] < 0.f ? -1.f : 1.f;
  return f;
}

// The 2D point and depth key of p in the frame of the node.
SDPRT_HD void sweep_project(const SweepFrame& f, const float* p, float& X, float& Y, float& H) {
  const float z = p[f.ray.kz];
  X = p[f.ray.kx] - f.ray.sx * z;
  Y = p[f.ray.ky] - f.ray.sy * z;
  H = f.sign * z;
}

// The ray of the node from origin o: make_ray(o, dir, tmax) without recomputing the frame (the
// same fields, hence the same floats).
SDPRT_HD RayPre sweep_ray(const SweepFrame& f, V3 o) {
  RayPre r = f.ray;
  r.org = o;
  r.ox = o[r.kx];
  r.oy = o[r.ky];
  r.oz = o[r.kz];
  return r;
}

// Can a triangle whose corners' keys span [hmin, hmax] be hit from an origin of key ho? Exact on
// the near side; on the far side (max_distance) with a margin far above the test's rounding.
SDPRT_HD bool sweep_depth_may_hit(const SweepFrame& f, float hmin, float hmax, float ho) {
  if (!(hmax > ho)) return false;
  if (f.ray.tmax < INFINITY) {
    const double gap = ((double)hmin - (double)ho) * (double)absf(f.ray.sz);
    if (gap > (double)f.ray.tmax * 1.0001 + 1e-30) return false;
  }
  return true;
}

}  // namespace sdprt
