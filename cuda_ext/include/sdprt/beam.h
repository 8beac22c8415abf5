// Beams: the rays of one design node from a cluster of nearby receivers are parallel, so they are
// traced together, as one beam, through a bounding volume hierarchy of the triangles. A box of
// the hierarchy, or a triangle, is passed by the beam only where the sweep's argument (sweep.h)
// lets a ray hit it: its 2D point in the node's sheared plane lies in the padded 2D range of the
// triangle's corners, and some corner's depth key is beyond the ray's. What decides a hit is the
// same watertight test on the same floats (sweep_ray is make_ray), so the bits equal every other
// backend's; the hierarchy only chooses which tests run.
#pragma once
#include "sweep.h"

namespace sdprt {

// The 2D range and depth range, in the node's frame, of an axis-aligned box (lo, hi): a box that
// holds a triangle's corners holds their projections, up to a few ulps that the padding covers.
struct FrameRange {
  float x0, x1, y0, y1, h0, h1;
};

// The near end of a box's depth range in the node's frame (the rays run towards greater keys).
SDPRT_HD float box_near_depth(const SweepFrame& f, const float* lo, const float* hi) {
  return f.sign > 0.f ? lo[f.ray.kz] : -hi[f.ray.kz];
}

SDPRT_HD FrameRange frame_range_of_box(const SweepFrame& f, const float* lo, const float* hi) {
  const int kx = f.ray.kx, ky = f.ray.ky, kz = f.ray.kz;
  const float ax0 = f.ray.sx * lo[kz], ax1 = f.ray.sx * hi[kz];
  const float ay0 = f.ray.sy * lo[kz], ay1 = f.ray.sy * hi[kz];
  FrameRange r;
  r.x0 = lo[kx] - max_(ax0, ax1);
  r.x1 = hi[kx] - min_(ax0, ax1);
  r.y0 = lo[ky] - max_(ay0, ay1);
  r.y1 = hi[ky] - min_(ay0, ay1);
  r.h0 = box_near_depth(f, lo, hi);
  r.h1 = f.sign > 0.f ? hi[kz] : -lo[kz];
  return r;
}

// The same range of a triangle (9 floats), from its corners' projections.
SDPRT_HD FrameRange frame_range_of_triangle(const SweepFrame& f, const float* p) {
  float X[3], Y[3], H[3];
  for (int j = 0; j < 3; ++j) sweep_project(f, p + 3 * j, X[j], Y[j], H[j]);
  FrameRange r;
  r.x0 = min_(min_(X[0], X[1]), X[2]);
  r.x1 = max_(max_(X[0], X[1]), X[2]);
  r.y0 = min_(min_(Y[0], Y[1]), Y[2]);
  r.y1 = max_(max_(Y[0], Y[1]), Y[2]);
  r.h0 = min_(min_(H[0], H[1]), H[2]);
  r.h1 = max_(max_(H[0], H[1]), H[2]);
  return r;
}

// The padding of the 2D ranges: sweep.h's (a few ulps of the largest coordinate magnitude M of
// the triangles and the origins, by orders of magnitude), twice over, since a box's range is
// itself within a few ulps of its triangles'.
// (With a floor, so that coordinates near underflow keep a margin too.)
SDPRT_HD float beam_pad(float M) { return max_(2.f * (M * (1.f / 65536.f)), 1e-30f); }

// May a ray of 2D point (X, Y) and depth key H hit something within range r, on the near side?
// Its point inside the padded 2D range, and some corner beyond it in depth (exact, as in
// sweep_depth_may_hit). The far side (max_distance) is asked of whole boxes (beam_cpu.cpp).
SDPRT_HD bool near_range_may_hit(const FrameRange& r, float pad, float X, float Y, float H) {
  return X >= r.x0 - pad && X <= r.x1 + pad && Y >= r.y0 - pad && Y <= r.y1 + pad && H < r.h1;
}

}  // namespace sdprt
