// Deferred lighting pass: a full-screen triangle; for each covered G-buffer pixel, direct
// light albedo / pi * E (shadow maps) and indirect light albedo * sum_v L_v F_v. With
// VLM_RANK_PASS or VLM_SLICE_PASS, the large-face model's passes instead: the keep split
// per pixel, and the indirect light of a slice of each pixel's pairs.

#if defined VERTEX_SHADER

#include "fullscreen_triangle.glsl"

#elif defined FRAGMENT_SHADER

#include "irradiance.glsl"

uniform sampler2D g_position;
uniform sampler2D g_normal;
uniform sampler2D g_albedo_id;

#if defined VLM_RANK_PASS
// The large-face model's keep split per pixel (large_occlusion.glsl): x the last full
// pair's weight, y its slot; z the pass's loop count with VLM_COUNT_LOOPS.
layout(location = 0) out vec4 out_rank;

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 pos = texelFetch(g_position, px, 0);
    out_rank = vec4(3e38, -1.0, 0.0, 0.0);
    if (pos.w < 0.5) return;
    out_rank.xy = vlm_keep_rank(pos.xyz, texelFetch(g_normal, px, 0).xyz);
#if defined VLM_COUNT_LOOPS
    out_rank.z = float(vlm_loops);
#endif
}

#elif defined VLM_SLICE_PASS
// The large-face model's indirect light from slots [slot_begin, slot_end) of each
// pixel's pairs, added to the image by blending (rgb: sum; alpha: max, the pass's loop
// count with VLM_COUNT_LOOPS, else 1 on covered pixels).
uniform sampler2D g_rank;
uniform int slot_begin;
uniform int slot_end;
layout(location = 0) out vec4 out_indirect;

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 pos = texelFetch(g_position, px, 0);
    out_indirect = vec4(0.0);
    if (pos.w < 0.5) return;
    vec4 ai = texelFetch(g_albedo_id, px, 0);
    vec2 last = texelFetch(g_rank, px, 0).xy;
    vec3 e = vlm_large_slice(pos.xyz, texelFetch(g_normal, px, 0).xyz, int(ai.w), slot_begin,
                             slot_end, last);
#if defined VLM_COUNT_LOOPS
    out_indirect = vec4(ai.rgb * e, float(vlm_loops));
#else
    out_indirect = vec4(ai.rgb * e, 1.0);
#endif
}

#else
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
#endif  // VLM_RANK_PASS, VLM_SLICE_PASS

#endif
