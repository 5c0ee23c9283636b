// Irradiance from the real lights (with shadow maps) and from the VLM (phase 2).
//
// The one include shared by every pass that lights anything: the deferred lighting pass
// (lighting.glsl) and the phase-1 compute pass (phase1.glsl). The light model mirrors
// vlmfit/_scene/lights.py (point, spot with smoothstep in cos, directional), the indirect sum
// mirrors vlmfit/_shading/shading.py:shade_indirect (id exclusion, optional candidate grid whose
// query mirrors vlmfit/_grid/grid.py), the form factor is form_factor.glsl.
//
// Storage (std430, see render/_renderer.py):
//   binding 0  VlmTriangles  vec4 vlm_tri[3 T]     (xyz per vertex)
//   binding 1  VlmRadiance   vec4 vlm_rad[T]       (phase-1 radiance rgb, W/m^2/sr)
//   binding 2  VlmIds        int  vlm_ids[T]
//   binding 3  GridCells     int  grid_cand[cells K] (slot value >= T: empty)
//   binding 4  Lights        Light lights[]
//   binding 5  ShadowViews   ShadowView shadow_views[]
//   (6, 7: face_samples.glsl, read with VLM_INDIRECT_SHADOWS; 8, 9: scene_rays.glsl;
//   10, 11: large_occlusion.glsl)
//
// With VLM_INDIRECT_SHADOWS defined (the shadowed model) each form factor is multiplied
// by the face's visibility from the receiver: from exact rays against the scene's
// triangles with VLM_EXACT_SHADOWS also defined (scene_rays.glsl, small scenes), else
// from the hemicubes (hemicube.glsl). With VLM_LARGE_OCCLUSION (exact rays) the
// large-face estimator (large_occlusion.glsl) gives the sum in slices of the pairs
// instead (vlm_large_slice, the lighting pass's VLM_SLICE_PASS).

#ifndef VLM_IRRADIANCE_GLSL
#define VLM_IRRADIANCE_GLSL

#include "form_factor.glsl"
// (the include preprocessor ignores #if: both files are always pasted, the hemicube
// lookup compiled only for VLM_INDIRECT_SHADOWS without VLM_EXACT_SHADOWS)
#if defined VLM_INDIRECT_SHADOWS && !defined VLM_EXACT_SHADOWS
#define VLM_HEMICUBE_LOOKUP 1
#endif
#include "hemicube.glsl"
#include "scene_rays.glsl"

#define VLM_POINT 0
#define VLM_SPOT 1
#define VLM_DIRECTIONAL 2

struct Light {
    vec4 position;   // xyz metres, w = type (VLM_POINT, VLM_SPOT, VLM_DIRECTIONAL)
    vec4 direction;  // xyz unit (spot: where it points; directional: travel), w = cos(outer)
    vec4 intensity;  // rgb W/sr (directional: irradiance W/m^2), w = smoothstep width in cos
    ivec4 shadow;    // x = first shadow view, y = number of views (0 = unshadowed)
};

struct ShadowView {
    mat4 world_to_clip;
    vec4 rect;    // atlas uv of the tile: offset xy, size zw
    vec4 params;  // x = texel size (perspective: per metre of distance), y = 1 if orthographic
};

layout(std430, binding = 0) readonly buffer VlmTriangles { vec4 vlm_tri[]; };
layout(std430, binding = 1) buffer VlmRadiance { vec4 vlm_rad[]; };
layout(std430, binding = 2) readonly buffer VlmIds { int vlm_ids[]; };
layout(std430, binding = 3) readonly buffer GridCells { int grid_cand[]; };
layout(std430, binding = 4) readonly buffer Lights { Light lights[]; };
layout(std430, binding = 5) readonly buffer ShadowViews { ShadowView shadow_views[]; };

uniform int num_lights;
uniform int num_faces;
uniform int use_shadows;      // 0: every light reaches every point
uniform sampler2D shadow_atlas;  // r = distance to the light (or depth along a directional)
uniform int exclude_ids;       // 1: the id test of the model's exclusion "id"
uniform int grid_enabled;
uniform ivec3 grid_resolution;
uniform vec3 grid_lo;
uniform vec3 grid_hi;
uniform vec3 grid_cell_size;
uniform float grid_tol;        // BOUNDS_TOL x the largest extent (vlmfit._grid.grid)
uniform int grid_capacity;

// Unshadowed irradiance from light l at p with unit normal n (rgb W/m^2); mirrors
// vlmfit._scene.lights.light_irradiance.
vec3 vlm_light_irradiance(int l, vec3 p, vec3 n) {
    Light L = lights[l];
    int type = int(L.position.w);
    if (type == VLM_DIRECTIONAL) {
        float c = max(-dot(n, L.direction.xyz), 0.0);
        return c * L.intensity.rgb;
    }
    vec3 d = L.position.xyz - p;
    float d2 = dot(d, d);
    bool ok = d2 > 1e-12;
    float d2s = ok ? d2 : 1.0;
    float inv = ok ? 1.0 / sqrt(d2s) : 0.0;
    float c = max(dot(d, n) * inv, 0.0);
    float e = ok ? c / d2s : 0.0;
    if (type == VLM_SPOT) {
        float cos_spot = -dot(d, L.direction.xyz) * inv;
        float t = clamp((cos_spot - L.direction.w) / L.intensity.w, 0.0, 1.0);
        e = e * (t * t * (3.0 - 2.0 * t));
    }
    return e * L.intensity.rgb;
}

// 1 if light l reaches p (normal n, facing the side being lit), else 0: one shadow-map
// lookup (a cube of 6 tiles for point lights and wide spots, one tile otherwise).
float vlm_shadow(int l, vec3 p, vec3 n) {
    Light L = lights[l];
    if (use_shadows == 0 || L.shadow.y == 0) return 1.0;
    int type = int(L.position.w);
    bool ortho = type == VLM_DIRECTIONAL;
    // texel footprint at p (every tile of a light has the same texel scale)
    ShadowView S = shadow_views[L.shadow.x];
    float texel = ortho ? S.params.x : S.params.x * length(p - L.position.xyz);
    // normal offset (larger at grazing incidence) and a constant bias against acne
    vec3 to_light = ortho ? -L.direction.xyz : normalize(L.position.xyz - p);
    float c = clamp(abs(dot(n, to_light)), 0.05, 1.0);
    float slope = min(sqrt(1.0 - c * c) / c, 4.0);
    vec3 q = p + n * (texel * (1.0 + slope));
    int view = L.shadow.x;
    float dq;
    if (ortho) {
        dq = dot(q, L.direction.xyz);
    } else {
        vec3 v = q - L.position.xyz;
        dq = length(v);
        if (L.shadow.y == 6) {  // cube faces +x -x +y -y +z -z, chosen for q itself
            vec3 a = abs(v);
            if (a.x >= a.y && a.x >= a.z) view += v.x >= 0.0 ? 0 : 1;
            else if (a.y >= a.z) view += v.y >= 0.0 ? 2 : 3;
            else view += v.z >= 0.0 ? 4 : 5;
        }
        S = shadow_views[view];
    }
    vec4 clip = S.world_to_clip * vec4(q, 1.0);
    if (clip.w <= 0.0) return 0.0;
    vec2 ndc = clip.xy / clip.w;
    // outside a spot's tile the falloff is 0 anyway; outside the directional tile: lit
    if (any(greaterThan(abs(ndc), vec2(1.0)))) return ortho ? 1.0 : 0.0;
    vec2 uv = S.rect.xy + (ndc * 0.5 + 0.5) * S.rect.zw;
    ivec2 size = textureSize(shadow_atlas, 0);
    ivec2 texel_idx = clamp(ivec2(uv * vec2(size)), ivec2(0), size - 1);
    float stored = texelFetch(shadow_atlas, texel_idx, 0).r;
    return dq - 1.5 * texel <= stored ? 1.0 : 0.0;
}

// Direct irradiance from all real lights, shadowed (rgb W/m^2).
vec3 vlm_direct_irradiance(vec3 p, vec3 n) {
    vec3 e = vec3(0.0);
    for (int l = 0; l < num_lights; ++l) {
        vec3 el = vlm_light_irradiance(l, p, n);
        if (any(greaterThan(el, vec3(0.0)))) e += el * vlm_shadow(l, p, n);
    }
    return e;
}

// The grid row of p, -1 outside the bounds widened by grid_tol (mirrors
// vlmfit.Grid.cell_index: floor((p - lo) / cell_size) clamped to the resolution, rows
// x-major).
int vlm_grid_cell(vec3 p) {
    if (any(lessThan(p, grid_lo - grid_tol)) || any(greaterThan(p, grid_hi + grid_tol)))
        return -1;
    ivec3 c = ivec3(floor((p - grid_lo) / grid_cell_size));
    c = clamp(c, ivec3(0), grid_resolution - 1);
    return (c.x * grid_resolution.y + c.y) * grid_resolution.z + c.z;
}

#include "large_occlusion.glsl"

vec3 vlm_face_contribution(int t, vec3 p, vec3 n) {
    vec3 a = vlm_tri[3 * t].xyz;
    vec3 b = vlm_tri[3 * t + 1].xyz;
    vec3 c = vlm_tri[3 * t + 2].xyz;
#if defined VLM_INDIRECT_SHADOWS
    float f = vlm_form_factor(p, n, a, b, c);
    if (f > 0.0) f *= vlm_face_visibility(t, p, n);
    return f * vlm_rad[t].rgb;
#else
    return vlm_form_factor(p, n, a, b, c) * vlm_rad[t].rgb;
#endif
}

// Phase 2: sum_v L_v F_v(p) over VLM faces whose id differs from `id` (all faces, or the
// candidates of p's grid cell; exclude_ids == 0: no id test, the model's exclusion by
// visibility). Multiply by the albedo for outgoing radiance.
vec3 vlm_indirect_irradiance_over_pi(vec3 p, vec3 n, int id) {
    vec3 sum = vec3(0.0);
    if (grid_enabled != 0) {
        int cell = vlm_grid_cell(p);
        if (cell < 0) return sum;  // outside the grid: only sentinels
        int base = cell * grid_capacity;
        for (int k = 0; k < grid_capacity; ++k) {
            int t = grid_cand[base + k];
            if (t < 0 || t >= num_faces) continue;  // sentinel slot
            if (exclude_ids != 0 && vlm_ids[t] == id) continue;
            sum += vlm_face_contribution(t, p, n);
        }
    } else {
        for (int t = 0; t < num_faces; ++t) {
            if (exclude_ids != 0 && vlm_ids[t] == id) continue;
            sum += vlm_face_contribution(t, p, n);
        }
    }
    return sum;
}

#endif  // VLM_IRRADIANCE_GLSL
