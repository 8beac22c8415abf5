// Watertight ray/triangle test: S. Woop, C. Benthin, I. Wald, "Watertight Ray/Triangle
// Intersection", JCGT 2(1), 2013. Rays through a shared edge or vertex hit exactly one of the
// triangles that share it (or both), never neither; zero-area triangles are never hit.
// This file is compiled with contraction off (-ffp-contract=off, nvcc -fmad=false) so that the
// CPU and the GPU round every product and sum the same way and return the same bits.
#pragma once
#include "vec.h"

namespace sdprt {

// Per-ray data of the test, computed once per ray and shared by all its triangles.
struct RayPre {
  V3 org;
  float ox, oy, oz;  // org permuted: org[kx], org[ky], org[kz]
  int kx, ky, kz;
  float sx, sy, sz;
  float tmax;  // +inf for unbounded rays
};

SDPRT_HD RayPre make_ray(V3 org, V3 dir, float tmax) {
  RayPre r;
  r.org = org;
  r.kz = max_dim(absv(dir));
  r.kx = r.kz + 1 == 3 ? 0 : r.kz + 1;
  r.ky = r.kx + 1 == 3 ? 0 : r.kx + 1;
  if (dir[r.kz] < 0.f) {  // keep the winding, so that the sign test below stays consistent
    int t = r.kx;
    r.kx = r.ky;
    r.ky = t;
  }
  r.sx = dir[r.kx] / dir[r.kz];
  r.sy = dir[r.ky] / dir[r.kz];
  r.sz = 1.0f / dir[r.kz];
  r.tmax = tmax;
  r.ox = org[r.kx];
  r.oy = org[r.ky];
  r.oz = org[r.kz];
  return r;
}

// Any hit with t in (0, tmax], of the triangle whose corners are the 9 floats at p (a, b, c).
// Only the permuted coordinates the test uses are read: A[kx] = p[kx] - org[kx], and so on.
SDPRT_HD bool hit_any(const RayPre& r, const float* p) {
  const float ox = r.ox, oy = r.oy, oz = r.oz;
  const float Akz = p[r.kz] - oz, Bkz = p[3 + r.kz] - oz, Ckz = p[6 + r.kz] - oz;
  const float Ax = (p[r.kx] - ox) - r.sx * Akz;
  const float Ay = (p[r.ky] - oy) - r.sy * Akz;
  const float Bx = (p[3 + r.kx] - ox) - r.sx * Bkz;
  const float By = (p[3 + r.ky] - oy) - r.sy * Bkz;
  const float Cx = (p[6 + r.kx] - ox) - r.sx * Ckz;
  const float Cy = (p[6 + r.ky] - oy) - r.sy * Ckz;
  float U = Cx * By - Cy * Bx;
  float V = Ax * Cy - Ay * Cx;
  float W = Bx * Ay - By * Ax;
  const bool zero = U == 0.f || V == 0.f || W == 0.f;
  // the common miss first: mixed signs and none zero (else the paper's order of tests below)
  if (!zero && min_(min_(U, V), W) < 0.f && max_(max_(U, V), W) > 0.f) return false;
  if (zero) {
    // On an edge in float: decide in double, where these products of floats are exact.
    const double u = (double)Cx * (double)By - (double)Cy * (double)Bx;
    const double v = (double)Ax * (double)Cy - (double)Ay * (double)Cx;
    const double w = (double)Bx * (double)Ay - (double)By * (double)Ax;
    U = (float)u;
    V = (float)v;
    W = (float)w;
    if ((u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0)) return false;
  }
  const float det = U + V + W;
  if (det == 0.f) return false;
  const float Az = r.sz * Akz;
  const float Bz = r.sz * Bkz;
  const float Cz = r.sz * Ckz;
  const float T = U * Az + V * Bz + W * Cz;
  if (det > 0.f) {
    if (!(T > 0.f) || T > r.tmax * det) return false;
  } else {
    if (!(T < 0.f) || T < r.tmax * det) return false;
  }
  return true;
}

SDPRT_HD bool hit_any(const RayPre& r, V3 a, V3 b, V3 c) {
  const float p[9] = {a.x, a.y, a.z, b.x, b.y, b.z, c.x, c.y, c.z};
  return hit_any(r, p);
}

}  // namespace sdprt
