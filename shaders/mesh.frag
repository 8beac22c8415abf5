#version 430
in vec3 v_radiance;
in float v_fade;
out vec4 color;

void main() {
    color = vec4(v_radiance, v_fade);
}
