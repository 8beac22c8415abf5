#version 430
// One invocation per (receiver, 32-bit word): bit j of word w is node k = 32 w + j, set iff the
// node is in the receiver's front hemisphere (the host's exact float64 mask) and its texel in the
// receiver's depth cube is still clear (> 1.0: nothing within the far distance).
layout(local_size_x = 64) in;

layout(std430, binding = 0) readonly buffer Texel { ivec4 texel[]; };  // per node: x, y, face, 0
layout(std430, binding = 1) readonly buffer Mask { uint mask[]; };     // (batch, words)
layout(std430, binding = 2) writeonly buffer Bits { uint bits[]; };    // (batch, words)

uniform sampler2DArray u_depth;
uniform int u_receivers;
uniform int u_words;

void main() {
  int id = int(gl_GlobalInvocationID.x);
  if (id >= u_receivers * u_words) return;
  int r = id / u_words;
  int w = id % u_words;
  uint m = mask[id];
  uint out_word = 0u;
  for (int j = 0; j < 32; ++j) {
    if ((m & (1u << j)) == 0u) continue;
    ivec4 t = texel[32 * w + j];
    float d = texelFetch(u_depth, ivec3(t.x, t.y, 6 * r + t.z), 0).r;
    if (d > 1.0) out_word |= (1u << j);
  }
  bits[id] = out_word;
}
