// Phase 1 on the GPU: each VLM face's radiance colors * E / pi, E the mean over the
// face's S samples (vlmfit._visibility.face_samples; S = 1: the centroid) of the real lights'
// irradiance at the sample, shadowed by shadow-map lookups from the real surface point
// in front of it (vlmfit.surface_points). Writes VlmRadiance (binding 1).

#if defined COMPUTE_SHADER

layout(local_size_x = 64) in;

#include "irradiance.glsl"
#include "face_samples.glsl"

void main() {
    int t = int(gl_GlobalInvocationID.x);
    if (t >= num_faces) return;
    Phase1Face f = phase1_faces[t];
    vec3 e = vec3(0.0);
    for (int s = 0; s < num_samples; ++s) {
        int k = 2 * (t * num_samples + s);
        vec3 point = face_samples[k].xyz;
        vec3 origin = face_samples[k + 1].xyz;
        for (int l = 0; l < num_lights; ++l) {
            vec3 el = vlm_light_irradiance(l, point, f.normal.xyz);
            if (any(greaterThan(el, vec3(0.0)))) {
                e += el * vlm_shadow(l, origin, f.normal.xyz);
            }
        }
    }
    e /= float(num_samples);
    vlm_rad[t] = vec4(f.color.rgb * e * 0.3183098861837907, 0.0);
}

#endif
