// Deferred lighting pass: a full-screen triangle; for each covered G-buffer pixel, direct
// light albedo / pi * E (shadow maps) and indirect light albedo * sum_v L_v F_v.

#if defined VERTEX_SHADER

#include "fullscreen_triangle.glsl"

#elif defined FRAGMENT_SHADER

#include "irradiance.glsl"

uniform sampler2D g_position;
uniform sampler2D g_normal;
uniform sampler2D g_albedo_id;
uniform int want_direct;
uniform int want_indirect;
layout(location = 0) out vec4 out_direct;
layout(location = 1) out vec4 out_indirect;

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 pos = texelFetch(g_position, px, 0);
    out_direct = vec4(0.0);
    out_indirect = vec4(0.0);
    if (pos.w < 0.5) return;
    vec3 p = pos.xyz;
    vec3 n = texelFetch(g_normal, px, 0).xyz;
    vec4 ai = texelFetch(g_albedo_id, px, 0);
    if (want_direct != 0) {
        out_direct = vec4(ai.rgb * vlm_direct_irradiance(p, n) * 0.3183098861837907, 1.0);
    }
    if (want_indirect != 0) {
        out_indirect = vec4(ai.rgb * vlm_indirect_irradiance_over_pi(p, n, int(ai.w)), 1.0);
    }
}

#endif
