#version 430
// Per-vertex outgoing radiance from visibility bits at the design nodes (DESIGN.md):
//   AO:      A_p * E(n)/pi * albedo,  A_p = (4/N) sum_k lambda_k V_p(x_k) (n.x_k)_+
//   diffuse: (4a/N) sum_k lambda_k L_k V_p(x_k) (n.x_k)_+
//   glossy:  + k_s (4 pi/N) sum_k lambda_k L_k V_p(x_k) ((s+2)/2pi) (r.x_k)_+^s (n.x_k)_+
// nodes[k].w holds lambda_k / N (= the normalized weight w_k), so (4/N) lambda_k = 4 w_k.
// Objects: vertex v belongs to object o = obj[v], whose bit k means the world direction R_o x_k
// (the nodes ride with a moving object); nodes and light hold one block of n_nodes per object:
// nodes[o N + k].xyz = R_o x_k, Lk[o N + k] = L(R_env^-1 R_o x_k).
layout(local_size_x = 64) in;

layout(std430, binding = 0) readonly buffer Positions { vec4 pos[]; };
layout(std430, binding = 1) readonly buffer Normals { vec4 nrm[]; };
layout(std430, binding = 2) readonly buffer Materials { vec4 mat[]; };   // albedo rgb, k_s
layout(std430, binding = 3) readonly buffer Bits { uint bits[]; };      // words per vertex
layout(std430, binding = 4) readonly buffer Nodes { vec4 nodes[]; };    // x_k, w_k
layout(std430, binding = 5) readonly buffer Light { vec4 Lk[]; };       // prefiltered L(R^-1 x_k)
layout(std430, binding = 6) writeonly buffer Radiance { vec4 radiance[]; };
layout(std430, binding = 7) readonly buffer Objects { uint obj[]; };     // object of each vertex

uniform int n_vertices;
uniform int n_nodes;
uniform int words;
uniform int mode;        // 0 ao, 1 diffuse, 2 glossy, 3 visibility, 4 normals, 5 ao-only
uniform int debug_node;
uniform vec3 sh[9];      // SH coefficients of the rotated environment
uniform vec3 eye;
uniform float shininess;

const float PI = 3.14159265358979;

vec3 sh_irradiance(vec3 n) {
    const float c1 = 0.429043, c2 = 0.511664, c3 = 0.743125, c4 = 0.886227, c5 = 0.247708;
    vec3 e = c1 * sh[8] * (n.x * n.x - n.y * n.y) + c3 * sh[6] * n.z * n.z + c4 * sh[0] - c5 * sh[6]
           + 2.0 * c1 * (sh[4] * n.x * n.y + sh[7] * n.x * n.z + sh[5] * n.y * n.z)
           + 2.0 * c2 * (sh[3] * n.x + sh[1] * n.y + sh[2] * n.z);
    return max(e, vec3(0.0));  // a band-2 fit of a sun rings negative on the far side
}

bool visible(uint v, int k) {
    return ((bits[v * uint(words) + uint(k >> 5)] >> uint(k & 31)) & 1u) != 0u;
}

void main() {
    uint v = gl_GlobalInvocationID.x;
    if (v >= uint(n_vertices)) return;
    vec3 n = nrm[v].xyz;
    vec4 m = mat[v];
    if (mode == 4) { radiance[v] = vec4(0.5 * n + 0.5, 1.0); return; }
    if (mode == 3) {
        bool on = debug_node >= 0 && debug_node < n_nodes && visible(v, debug_node);
        radiance[v] = vec4(on ? vec3(1.0, 0.85, 0.3) : vec3(0.08, 0.1, 0.18), 1.0);
        return;
    }
    vec3 view = normalize(eye - pos[v].xyz);
    vec3 r = reflect(-view, n);
    float ao = 0.0;
    vec3 diffuse = vec3(0.0), glossy = vec3(0.0);
    bool want_light = mode == 1 || mode == 2;
    bool want_gloss = mode == 2 && m.w > 0.0;
    uint base = obj[v] * uint(n_nodes);
    for (int k = 0; k < n_nodes; ++k) {
        vec4 node = nodes[base + uint(k)];
        float c = dot(n, node.xyz);
        if (c <= 0.0 || !visible(v, k)) continue;
        float wc = node.w * c;
        ao += wc;
        if (want_light) {
            vec3 L = Lk[base + uint(k)].rgb;
            diffuse += wc * L;
            if (want_gloss) glossy += wc * L * pow(max(dot(r, node.xyz), 0.0), shininess);
        }
    }
    ao *= 4.0;
    vec3 outc;
    if (mode == 0) outc = ao * sh_irradiance(n) / PI * m.rgb;
    else if (mode == 5) outc = vec3(ao);
    else {
        outc = 4.0 * m.rgb * diffuse;
        if (want_gloss) outc += m.w * 4.0 * PI * (shininess + 2.0) / (2.0 * PI) * glossy;
    }
    radiance[v] = vec4(outc, ao);
}
