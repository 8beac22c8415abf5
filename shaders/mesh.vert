#version 430
// Vertices come from the same buffers the compute pass reads, indexed by gl_VertexID.
layout(std430, binding = 0) readonly buffer Positions { vec4 pos[]; };
layout(std430, binding = 6) readonly buffer Radiance { vec4 radiance[]; };

uniform mat4 view_projection;
uniform int first_plane_vertex;
uniform vec3 plane_center;
uniform float plane_half_size;

out vec3 v_radiance;
out float v_fade;

void main() {
    vec3 p = pos[gl_VertexID].xyz;
    v_radiance = radiance[gl_VertexID].rgb;
    v_fade = 1.0;
    if (gl_VertexID >= first_plane_vertex) {
        // the ground fades into the sky instead of ending at a visible edge
        float r = length(p.xz - plane_center.xz) / plane_half_size;
        v_fade = 1.0 - smoothstep(0.45, 0.95, r);
    }
    gl_Position = view_projection * vec4(p, 1.0);
}
