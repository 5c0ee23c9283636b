// Vertex shader of a full-screen pass: one triangle (3 vertices, no attributes) that
// covers the viewport, so the fragment shader runs once per pixel (gl_FragCoord).

void main() {
    vec2 v = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(v * 2.0 - 1.0, 0.0, 1.0);
}
