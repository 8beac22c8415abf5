// Where a bit of visibility is updated on the device: the incremental rule ray by ray, as one lane
// of retrace_cuda.cu decides its ray. The host runs the same functions ray by ray too
// (cpu/retrace_rule_cpu.cpp), so that the rule is tested on every build, with or without a
// device; the host's own incremental trace (cpu/trace_cpu.cpp, retrace_host) reaches the same bits
// by beams, a different route.
#pragma once
#include "trace.h"

namespace sdprt {

// What became of a ray, one counter each (TraceStats: rays_traced, rays_skipped_hemisphere,
// rays_skipped_mask, rays_skipped_clean, rays_moved_only; a moved-only ray counts as traced too).
enum RetraceKind { kRayPastEnd = -1, kRayTraced, kRayHemisphere, kRayMask, kRayClean, kRayMovedOnly, kRayKinds };

// What a receiver's rays share.
struct RetraceReceiver {
  V3 o;             // the offset origin
  const double* n;  // the normal
  int exclude;      // the object whose triangles do not occlude it, or -1
  bool full;        // it moved: every ray is traced anew
  bool skip;        // it did not, and no dirty cell is within reach: every bit stays
};

SDPRT_HD RetraceReceiver retrace_receiver(const DirtySphere& sphere, const float* pos, const double* n, float scale,
                                          float tmax, int exclude, bool moved) {
  RetraceReceiver rc;
  rc.o = receiver_origin(pos, n, scale);
  rc.n = n;
  rc.exclude = exclude;
  rc.full = moved;
  rc.skip = !moved && (!sphere.any || dirty_out_of_reach(sphere, rc.o, n, tmax));
  return rc;
}

struct RetraceRay {
  bool bit;
  int kind;  // a RetraceKind
};

// The ray toward node x of a receiver whose old bit is `old_bit` and whose mask bit is
// `mask_open`, after an update of g whose dirty view is `dirty`: the moved triangles first, an
// open ray needs nothing else, a blocked one is done if one of them blocks it still; every other
// ray that reaches a dirty cell is traced through the whole grid.
SDPRT_HD RetraceRay retrace_ray(const GridView& g, const GridView& dirty, const DirtySphere& sphere,
                                const RetraceReceiver& rc, const double* x, float tmax, bool mask_open,
                                bool old_bit) {
  RetraceRay out{rc.full ? false : old_bit, kRayTraced};
  if (!in_front(rc.n, x)) {
    out.kind = kRayHemisphere;
    return out;  // behind: its bit stays (0 from any bake), or is 0 for a moved receiver
  }
  if (rc.skip) {
    out.kind = mask_open ? kRayClean : kRayMask;
    return out;
  }
  if (!mask_open) {
    out.kind = kRayMask;
    out.bit = false;
    return out;
  }
  const V3 d{(float)x[0], (float)x[1], (float)x[2]};
  if (!rc.full && !cone_may_reach(make_cone_filter(rc.o, sphere.c, sphere.r), x)) {
    out.kind = kRayClean;
    return out;
  }
  int h = 0;
  if (!rc.full) {
    TraceCounters cnt;
    h = blocked_by_moved(dirty, rc.o, d, tmax, rc.exclude, cnt);
  }
  if (h < 0) {
    out.kind = kRayClean;
  } else if (!rc.full && (h || out.bit)) {
    out.kind = kRayMovedOnly;
    out.bit = out.bit && !h;
  } else {
    TraceCounters cnt;
    out.bit = !occluded_grid(g, rc.o, d, tmax, rc.exclude, cnt);
  }
  return out;
}

}  // namespace sdprt
