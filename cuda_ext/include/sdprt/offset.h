// Ray origins off the surface, after C. Wächter and N. Binder, "A Fast and Robust Method for
// Avoiding Self-Intersection", Ray Tracing Gems, ch. 6 (2019): the offset is a fixed number of
// float ulps, so that it follows the precision of the coordinates and not the scene's units.
// Two changes from the chapter: the offset runs along the normal itself, sized by the ulp of the
// point's largest coordinate (per-axis ulps tilt it away from the normal, up to ~60 degrees,
// and push origins under concave creases); and their fixed absolute fallback near the origin
// (1/32, 2^-16) is replaced by one relative to `scale`, the largest coordinate magnitude of the
// receiver's object. Scaling a scene by 2^k then scales every offset by exactly 2^k.
#pragma once
#include "vec.h"

namespace sdprt {

constexpr float kOffsetUlps = 256.0f;

// The spacing of floats at |x| (x finite, > 0): 2^(exponent - 23).
SDPRT_HD float ulp_of(float x) {
  const uint32_t e = float_bits(absf(x)) & 0x7f800000u;
  if (e <= (23u << 23)) return bits_float(1u);  // tiny: smallest subnormal step
  return bits_float(e - (23u << 23));
}

SDPRT_HD V3 offset_origin(V3 p, V3 n, float scale) {
  const float m = max_(max_(absf(p.x), absf(p.y)), max_(absf(p.z), scale * 0.03125f));
  const float d = kOffsetUlps * ulp_of(m);
  return V3{p.x + n.x * d, p.y + n.y * d, p.z + n.z * d};
}

}  // namespace sdprt
