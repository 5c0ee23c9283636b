// G-buffer pass: rasterise the scene; each covered pixel stores the exact surface point
// hit by the ray through the pixel centre (ray-plane intersection with the face, as the
// ray-cast G-buffer of vlmfit/_visibility/gbuffer.py does), the face normal turned towards the
// camera, the albedo and the object id.

#if defined VERTEX_SHADER

uniform mat4 view_proj;
in vec3 in_position;
in vec3 in_normal;
in vec4 in_albedo_id;
flat out vec3 v_point;
flat out vec3 v_normal;
flat out vec4 v_albedo_id;

void main() {
    v_point = in_position;
    v_normal = in_normal;
    v_albedo_id = in_albedo_id;
    gl_Position = view_proj * vec4(in_position, 1.0);
}

#elif defined FRAGMENT_SHADER

uniform vec3 eye;
uniform vec3 forward;
uniform vec3 right;
uniform vec3 up;
uniform vec2 tan_half;   // tan(fov_x / 2), tan(fov_y / 2)
uniform vec2 image_size; // width, height in pixels
flat in vec3 v_point;
flat in vec3 v_normal;
flat in vec4 v_albedo_id;
layout(location = 0) out vec4 out_position;  // xyz, w = 1 where covered
layout(location = 1) out vec4 out_normal;
layout(location = 2) out vec4 out_albedo_id;  // rgb, w = object id

void main() {
    // Camera.rays: sx = (2 (j + 0.5) / w - 1) tan_x, sy = (1 - 2 (i + 0.5) / h) tan_y with
    // row i from the top; gl_FragCoord.y counts from the bottom (h - i - 0.5).
    vec2 s = (2.0 * gl_FragCoord.xy / image_size - 1.0) * tan_half;
    vec3 d = normalize(forward + s.x * right + s.y * up);
    vec3 n = v_normal;
    float dn = dot(d, n);
    float t = abs(dn) > 1e-12 ? dot(v_point - eye, n) / dn : 0.0;
    vec3 p = eye + t * d;
    if (dn > 0.0) n = -n;
    out_position = vec4(p, 1.0);
    out_normal = vec4(n, 0.0);
    out_albedo_id = v_albedo_id;
}

#endif
