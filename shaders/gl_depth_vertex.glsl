#version 430
// gl-depth backend (sdprt.gl_depth): the model is drawn once per receiver (one instance each);
// positions become relative to the receiver's offset ray origin here, in float32 on coordinates
// already centred on the model, so the six face projections need no matrices.
in vec3 in_pos;
in vec3 in_origin;  // per instance
in vec3 in_normal;  // per instance
out vec3 v_q;
out float v_h;  // height above the receiver's tangent plane
flat out int v_instance;

void main() {
  v_q = in_pos - in_origin;
  v_h = dot(in_normal, v_q);
  v_instance = gl_InstanceID;
}
