#version 430
// The environment behind the model: world direction d shows L(R^-1 d).
in vec2 uv;
out vec4 color;

uniform mat4 inv_view_projection;
uniform mat3 env_to_world;    // R
uniform sampler2D equirect;   // smooth part of L, u from -Z towards +X, v = 0 at +Y
uniform vec3 sun_dir;         // world space, already rotated
uniform vec3 sun_radiance;
uniform float sun_cos_radius;
uniform int has_sun;
uniform vec3 flat_color;
uniform int use_flat;

const float PI = 3.14159265358979;

void main() {
    vec4 far = inv_view_projection * vec4(2.0 * uv - 1.0, 1.0, 1.0);
    vec4 near = inv_view_projection * vec4(2.0 * uv - 1.0, -1.0, 1.0);
    vec3 d = normalize(far.xyz / far.w - near.xyz / near.w);
    if (use_flat != 0) { color = vec4(flat_color, 1.0); return; }
    vec3 e = transpose(env_to_world) * d;
    vec2 st = vec2(atan(e.x, -e.z) / (2.0 * PI), acos(clamp(e.y, -1.0, 1.0)) / PI);
    vec3 c = texture(equirect, vec2(fract(st.x), st.y)).rgb;
    if (has_sun != 0) {
        // anti-aliased disk edge over about one pixel's worth of angle
        float cs = dot(d, sun_dir);
        float edge = fwidth(cs);
        c += sun_radiance * smoothstep(sun_cos_radius - edge, sun_cos_radius + edge, cs);
    }
    color = vec4(c, 1.0);
}
