// Hemicubes for indirect shadows: one distance map per (VLM face, sample) surface point
// covering the face's emitting hemisphere (seen from the real surface point o in front
// of the sample, vlmfit.surface_points).
//
// Local frame of face t: x = tangent, y = bitangent, z = normal. A hemicube has five
// views: 0 looks along +z (a full R x R tile, x/z and y/z in [-1, 1]); 1..4 look along
// +x, -x, +y, -y and keep only z >= 0 (half tiles R x R/2). Point k = t S + s owns a
// 3R x R block of the atlas: column k % hemi_cols, row k / hemi_cols; inside it view 0
// at x 0..R, views 1 / 2 at x R..2R (y 0..R/2 / R/2..R), views 3 / 4 at x 2R..3R. Each
// texel stores the distance from o to the nearest scene surface through its centre
// (rasterised exactly: straight edges stay straight, unlike a paraboloid map).
//
// With VLM_HEMICUBE_LOOKUP defined, vlm_face_visibility(t, p, n) gives V_t(p) of the
// shadowed model (vlmfit.vlm_occlusion): the fraction of face t's S surface points seen
// from receiver p (normal n).

#ifndef VLM_HEMICUBE_GLSL
#define VLM_HEMICUBE_GLSL

#include "face_samples.glsl"

uniform int hemi_size;  // R, even
uniform int hemi_cols;  // points per atlas row

// Local coordinates of d (a vector from o) in face t's frame.
vec3 vlm_hemi_local(Phase1Face F, vec3 d) {
    return vec3(dot(d, F.tangent.xyz), dot(d, F.bitangent.xyz), dot(d, F.normal.xyz));
}

// Clip-like coordinates (a w, b w, w) of local l in hemicube view `view`: (a, b) in
// [-1, 1]^2 inside the view's tile.
vec3 vlm_hemi_project(int view, vec3 l) {
    if (view == 0) return l;
    float f = view == 1 ? l.x : (view == 2 ? -l.x : (view == 3 ? l.y : -l.y));
    float u = view <= 2 ? l.y : l.x;
    return vec3(u, 2.0 * l.z - f, f);
}

// The view that sees local direction l (l.z >= 0): the cube face of its major axis.
int vlm_hemi_view(vec3 l) {
    vec3 a = abs(l);
    if (l.z >= a.x && l.z >= a.y) return 0;
    if (a.x >= a.y) return l.x >= 0.0 ? 1 : 2;
    return l.y >= 0.0 ? 3 : 4;
}

// Texel rectangle (x0, y0, width, height) of view `view` of point k.
ivec4 vlm_hemi_rect(int k, int view) {
    int R = hemi_size;
    int x0 = (k % hemi_cols) * 3 * R;
    int y0 = (k / hemi_cols) * R;
    if (view == 0) return ivec4(x0, y0, R, R);
    return ivec4(x0 + R * ((view + 1) / 2), y0 + ((view % 2) == 0 ? R / 2 : 0), R, R / 2);
}

#if defined VLM_HEMICUBE_LOOKUP

#define VLM_RAY_EPS 1e-4  // metres: vlmfit.vlm_occlusion's lift off the receiver

uniform sampler2D hemi_atlas;
uniform float hemi_texel;   // 2 sqrt(2) / R: a texel's diagonal per metre along the axis
uniform float hemi_offset;  // normal offset, in texels (x (1 + slope))
uniform float hemi_bias;    // constant depth bias, in texels

float vlm_face_visibility(int t, vec3 p, vec3 n) {
    Phase1Face F = phase1_faces[t];
    vec3 x = p + VLM_RAY_EPS * n;
    float vis = 0.0;
    for (int s = 0; s < num_samples; ++s) {
        int k = t * num_samples + s;
        vec3 o = face_samples[2 * k + 1].xyz;
        vec3 l = vlm_hemi_local(F, x - o);
        if (!(l.z > 0.0)) {  // behind the face's plane: no ray (the form factor is 0)
            vis += 1.0;
            continue;
        }
        // below the receiver's own plane: the ray would leave through its surface
        if (dot(n, o - p) <= 0.0) continue;
        vec3 to_o = normalize(o - x);
        float c = clamp(dot(n, to_o), 0.05, 1.0);
        float slope = min(sqrt(1.0 - c * c) / c, 4.0);
        float texel = hemi_texel * max(l.z, max(abs(l.x), abs(l.y)));
        vec3 q = x + n * (hemi_offset * texel * (1.0 + slope));
        l = vlm_hemi_local(F, q - o);
        l.z = max(l.z, 0.0);
        int view = vlm_hemi_view(l);
        vec3 pr = vlm_hemi_project(view, l);
        ivec4 rect = vlm_hemi_rect(k, view);
        vec2 ab = pr.xy / pr.z;
        float dq = length(q - o) - hemi_bias * texel;
#if defined VLM_HEMI_PCF
        vec2 cpos = (ab * 0.5 + 0.5) * vec2(rect.zw) - 0.5;
        vec2 c0 = floor(cpos);
        vec2 w = cpos - c0;
        ivec2 i0 = ivec2(c0);
        float v4[4];
        for (int m = 0; m < 4; ++m) {
            ivec2 ij = clamp(i0 + ivec2(m & 1, m >> 1), ivec2(0), rect.zw - 1);
            v4[m] = dq <= texelFetch(hemi_atlas, rect.xy + ij, 0).r ? 1.0 : 0.0;
        }
        vis += mix(mix(v4[0], v4[1], w.x), mix(v4[2], v4[3], w.x), w.y);
#else
        ivec2 ij = clamp(ivec2(floor((ab * 0.5 + 0.5) * vec2(rect.zw))), ivec2(0),
                         rect.zw - 1);
        float stored = texelFetch(hemi_atlas, rect.xy + ij, 0).r;
        vis += dq <= stored ? 1.0 : 0.0;
#endif
    }
    return vis / float(num_samples);
}

#endif  // VLM_HEMICUBE_LOOKUP

#endif  // VLM_HEMICUBE_GLSL
