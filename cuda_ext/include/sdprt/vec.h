// Small float vector math for geometry (float32 on both processors, see DESIGN.md).
#pragma once
#include "common.h"
#include <cmath>

namespace sdprt {

struct V3 {
  float x, y, z;
  // indexed access without branches (x, y, z are contiguous in a standard-layout struct)
  SDPRT_HD float operator[](int i) const { return (&x)[i]; }
};

SDPRT_HD V3 v3(float x, float y, float z) { return V3{x, y, z}; }
SDPRT_HD V3 operator+(V3 a, V3 b) { return V3{a.x + b.x, a.y + b.y, a.z + b.z}; }
SDPRT_HD V3 operator-(V3 a, V3 b) { return V3{a.x - b.x, a.y - b.y, a.z - b.z}; }
SDPRT_HD V3 operator*(V3 a, float s) { return V3{a.x * s, a.y * s, a.z * s}; }
SDPRT_HD float absf(float a) { return a < 0.f ? -a : a; }
SDPRT_HD V3 absv(V3 a) { return V3{absf(a.x), absf(a.y), absf(a.z)}; }
SDPRT_HD V3 vmin(V3 a, V3 b) { return V3{min_(a.x, b.x), min_(a.y, b.y), min_(a.z, b.z)}; }
SDPRT_HD V3 vmax(V3 a, V3 b) { return V3{max_(a.x, b.x), max_(a.y, b.y), max_(a.z, b.z)}; }
SDPRT_HD int max_dim(V3 a) { return a.x > a.y ? (a.x > a.z ? 0 : 2) : (a.y > a.z ? 1 : 2); }

SDPRT_HD V3 load_v3(const float* p) { return V3{p[0], p[1], p[2]}; }

}  // namespace sdprt
