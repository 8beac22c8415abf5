// Ray origins off the surface, after C. Wächter and N. Binder, "A Fast and Robust Method for
// Avoiding Self-Intersection", Ray Tracing Gems, ch. 6 (2019): move the point along the normal by a
// fixed number of float ulps of each coordinate. Their fixed fallback near the origin (1/32 and
// 2^-16 in absolute units) would make the offset depend on the scene's scale; here the ulp is
// taken of max(|p_i|, scale/32), where `scale` is the largest coordinate magnitude of the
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

SDPRT_HD float offset_coord(float p, float n, float scale) {
  const float base = max_(absf(p), scale * 0.03125f);
  return p + n * (kOffsetUlps * ulp_of(base));
}

SDPRT_HD V3 offset_origin(V3 p, V3 n, float scale) {
  return V3{offset_coord(p.x, n.x, scale), offset_coord(p.y, n.y, scale),
            offset_coord(p.z, n.z, scale)};
}

}  // namespace sdprt
