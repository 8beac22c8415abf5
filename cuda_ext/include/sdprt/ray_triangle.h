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
  return r;
}

// Any hit with t in (0, tmax].
SDPRT_HD bool hit_any(const RayPre& r, V3 a3, V3 b3, V3 c3) {
  const V3 A = a3 - r.org, B = b3 - r.org, C = c3 - r.org;
  const float Ax = A[r.kx] - r.sx * A[r.kz];
  const float Ay = A[r.ky] - r.sy * A[r.kz];
  const float Bx = B[r.kx] - r.sx * B[r.kz];
  const float By = B[r.ky] - r.sy * B[r.kz];
  const float Cx = C[r.kx] - r.sx * C[r.kz];
  const float Cy = C[r.ky] - r.sy * C[r.kz];
  float U = Cx * By - Cy * Bx;
  float V = Ax * Cy - Ay * Cx;
  float W = Bx * Ay - By * Ax;
  if (U == 0.f || V == 0.f || W == 0.f) {
    // On an edge in float: decide in double, where these products of floats are exact.
    const double u = (double)Cx * (double)By - (double)Cy * (double)Bx;
    const double v = (double)Ax * (double)Cy - (double)Ay * (double)Cx;
    const double w = (double)Bx * (double)Ay - (double)By * (double)Ax;
    U = (float)u;
    V = (float)v;
    W = (float)w;
    if ((u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0)) return false;
  } else if ((U < 0.f || V < 0.f || W < 0.f) && (U > 0.f || V > 0.f || W > 0.f)) {
    return false;
  }
  const float det = U + V + W;
  if (det == 0.f) return false;
  const float Az = r.sz * A[r.kz];
  const float Bz = r.sz * B[r.kz];
  const float Cz = r.sz * C[r.kz];
  const float T = U * Az + V * Bz + W * Cz;
  if (det > 0.f) {
    if (!(T > 0.f) || T > r.tmax * det) return false;
  } else {
    if (!(T < 0.f) || T < r.tmax * det) return false;
  }
  return true;
}

}  // namespace sdprt
