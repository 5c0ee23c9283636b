// Phase 1 on the GPU: each VLM face's radiance colors * E / pi from the real lights at
// its centroid, shadowed by shadow-map lookups from the real surface point in front of
// it (vlmfit._visibility.vlm_surface_points). Writes VlmRadiance (binding 1).

#if defined COMPUTE_SHADER

layout(local_size_x = 64) in;

#include "irradiance.glsl"

struct Phase1Face {
    vec4 center;
    vec4 normal;
    vec4 shadow_origin;
    vec4 color;
};
layout(std430, binding = 6) readonly buffer Phase1Faces { Phase1Face phase1_faces[]; };

void main() {
    int t = int(gl_GlobalInvocationID.x);
    if (t >= num_faces) return;
    Phase1Face f = phase1_faces[t];
    vec3 e = vec3(0.0);
    for (int l = 0; l < num_lights; ++l) {
        vec3 el = vlm_light_irradiance(l, f.center.xyz, f.normal.xyz);
        if (any(greaterThan(el, vec3(0.0)))) {
            e += el * vlm_shadow(l, f.shadow_origin.xyz, f.normal.xyz);
        }
    }
    vlm_rad[t] = vec4(f.color.rgb * e * 0.3183098861837907, 0.0);
}

#endif
