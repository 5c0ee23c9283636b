// VLM wireframe overlay for the viewer (drawn with ctx.wireframe on top of the image).

#if defined VERTEX_SHADER

uniform mat4 view_proj;
in vec3 in_position;

void main() {
    gl_Position = view_proj * vec4(in_position, 1.0);
}

#elif defined FRAGMENT_SHADER

uniform vec4 color;
out vec4 out_color;

void main() {
    out_color = color;
}

#endif
