#version 430
// HDR -> display: exposure, ACES filmic curve (Stephen Hill's fit of the RRT+ODT), sRGB encoding.
in vec2 uv;
out vec4 color;

uniform sampler2D hdr;
uniform float exposure;
uniform int raw;   // debug modes: show values as they are

const mat3 ACES_IN = mat3(0.59719, 0.07600, 0.02840, 0.35458, 0.90834, 0.13383, 0.04823, 0.01566, 0.83777);
const mat3 ACES_OUT = mat3(1.60475, -0.10208, -0.00327, -0.53108, 1.10813, -0.07276, -0.07367, -0.00605, 1.07602);

vec3 rrt_odt(vec3 v) {
    vec3 a = v * (v + 0.0245786) - 0.000090537;
    vec3 b = v * (0.983729 * v + 0.4329510) + 0.238081;
    return a / b;
}

vec3 srgb_encode(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    return mix(12.92 * c, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, c));
}

void main() {
    vec3 c = texture(hdr, uv).rgb;
    if (raw == 0) c = ACES_OUT * rrt_odt(ACES_IN * (c * exposure));
    color = vec4(srgb_encode(c), 1.0);
}
