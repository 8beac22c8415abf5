#version 430
// Routes each triangle to the cube faces of its receiver that it can touch (gl_Layer = 6 * receiver
// + face), so one draw call fills the depth cubes of a whole batch. A face f looks along axis
// a = f / 2 with sign s = +1 (even f) or -1 (odd f); its window coordinates are
// (q[(a+1)%3], q[(a+2)%3]) / (s q[a]), the same mapping sdprt.gl_depth uses to pick a node's texel.
layout(triangles) in;
layout(triangle_strip, max_vertices = 18) out;

in vec3 v_q[];
in float v_h[];
flat in int v_instance[];
out vec3 g_q;

uniform float u_near;
uniform float u_far;  // fragments farther than this never occlude (see the fragment shader)

void main() {
  // Rays are looked up only where n.x > 0, and they stay in the open half-space above the tangent
  // plane through the origin: a triangle wholly on or below it can occlude none of them.
  if (v_h[0] <= 0.0 && v_h[1] <= 0.0 && v_h[2] <= 0.0) return;
  for (int f = 0; f < 6; ++f) {
    int a = f / 2;
    float s = (f % 2 == 0) ? 1.0 : -1.0;
    vec3 z, u, v;
    for (int i = 0; i < 3; ++i) {
      z[i] = s * v_q[i][a];
      u[i] = v_q[i][(a + 1) % 3];
      v[i] = v_q[i][(a + 2) % 3];
    }
    // Trivial rejection: all three corners outside one plane of the frustum.
    if (all(lessThan(z, vec3(u_near))) || all(greaterThan(z, vec3(u_far)))) continue;
    if (all(greaterThan(u, z)) || all(lessThan(u, -z))) continue;
    if (all(greaterThan(v, z)) || all(lessThan(v, -z))) continue;
    for (int i = 0; i < 3; ++i) {
      // clip z = z - 2 near: the clipper keeps z >= near and never clips far.
      gl_Position = vec4(u[i], v[i], z[i] - 2.0 * u_near, z[i]);
      gl_Layer = 6 * v_instance[i] + f;
      g_q = v_q[i];
      EmitVertex();
    }
    EndPrimitive();
  }
}
