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

SDPRT_HD FrameRange frame_range_of_box(const SweepFrame& f, const float* lo, const float* hi) {
  const int kx = f.ray.kx, ky = f.ray.ky, kz = f.ray.kz;
  const float ax0 = f.ray.sx * lo[kz], ax1 = f.ray.sx * hi[kz];
  const float ay0 = f.ray.sy * lo[kz], ay1 = f.ray.sy * hi[kz];
  FrameRange r;
  r.x0 = lo[kx] - max_(ax0, ax1);
  r.x1 = hi[kx] - min_(ax0, ax1);
  r.y0 = lo[ky] - max_(ay0, ay1);
  r.y1 = hi[ky] - min_(ay0, ay1);
  r.h0 = f.sign > 0.f ? lo[kz] : -hi[kz];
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

// May a ray of 2D point (X, Y) and depth key H hit something within range r? Exact on the near
// side, as sweep_depth_may_hit.
SDPRT_HD bool range_may_hit(const SweepFrame& f, const FrameRange& r, float pad, float X, float Y, float H) {
  return X >= r.x0 - pad && X <= r.x1 + pad && Y >= r.y0 - pad && Y <= r.y1 + pad &&
         sweep_depth_may_hit(f, r.h0, r.h1, H);
}

// The same for any ray of a beam whose points lie in [bx0, bx1] x [by0, by1] with depth keys in
// [bh0, bh1].
SDPRT_HD bool range_may_hit_beam(const SweepFrame& f, const FrameRange& r, float pad, float bx0, float bx1,
                                 float by0, float by1, float bh0, float bh1) {
  if (bx1 < r.x0 - pad || bx0 > r.x1 + pad || by1 < r.y0 - pad || by0 > r.y1 + pad) return false;
  if (!(r.h1 > bh0)) return false;  // every corner at or behind every origin
  if (f.ray.tmax < INFINITY) {  // sweep_depth_may_hit's far side, for the origin nearest the range
    const double gap = ((double)r.h0 - (double)bh1) * (double)absf(f.ray.sz);
    if (gap > (double)f.ray.tmax * 1.0001 + 1e-30) return false;
  }
  return true;
}

}  // namespace sdprt
