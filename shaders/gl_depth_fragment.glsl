#version 430
// Writes the distance from the ray origin, over u_far, into an R32F layer combined with MIN
// blending: a depth buffer that holds Euclidean distance, so a texel compares directly with
// max_distance. Cleared texels hold 2.0 (open); anything past u_far is discarded.
in vec3 g_q;
uniform float u_far;
layout(location = 0) out float f_depth;

void main() {
  float d = length(g_q) / u_far;
  if (d > 1.0) discard;
  f_depth = d;
}
