// Exact indirect shadows: occlusion rays against the scene's triangles through a BVH
// (stack traversal), the same rays as vlmfit.vlm_occlusion casts with embree.
//
// Storage (std430, see render/_scene_rays.py and render/_bvh.py):
//   binding 8  SceneTriangles  vec4 scene_tri[3 N]: per triangle v0, e1 = v1 - v0 and
//              e2 = v2 - v0, positions relative to scene_origin (the scene's minimum
//              corner, as vlmfit.RayCaster shifts them before going to float32), in the
//              BVH's leaf order.
//   binding 9  SceneNodes      vec4 scene_node[2 M]: the BVH in depth-first order (a
//              node's left child is the next node): lo.xyz, hi.xyz its box; inner node:
//              lo.w = right child, hi.w = -(split axis + 1); leaf: lo.w = first
//              triangle, hi.w = count (exact floats).
//
// VLM_SCENE_RAYS compiles the rays. With VLM_EXACT_SHADOWS also defined,
// vlm_face_visibility(t, p, n) gives V_t(p) of the shadowed model from them: the
// fraction of face t's S surface points (face_samples.glsl) seen from receiver p (normal
// n). Otherwise hemicube.glsl provides it, from distance maps.

#ifndef VLM_SCENE_RAYS_GLSL
#define VLM_SCENE_RAYS_GLSL

#include "face_samples.glsl"

#if defined VLM_SCENE_RAYS

#define VLM_RAY_EPS 1e-4  // metres: vlmfit.vlm_occlusion's lift off the receiver (SHADOW_EPS)

layout(std430, binding = 8) readonly buffer SceneTriangles { vec4 scene_tri[]; };
layout(std430, binding = 9) readonly buffer SceneNodes { vec4 scene_node[]; };
uniform int num_scene_nodes;
uniform vec3 scene_origin;

#define VLM_BVH_STACK 64  // render._bvh.STACK_SIZE: the tree's depth is at most this

// Does any triangle of [first, first + count) cross the ray o + t d, 0 < t < tmax?
// Moller-Trumbore (both sides), like embree's occlusion query.
bool vlm_ray_hits_triangles(vec3 o, vec3 d, float tmax, int first, int count) {
    for (int i = first; i < first + count; ++i) {
        vec3 v0 = scene_tri[3 * i].xyz;
        vec3 e1 = scene_tri[3 * i + 1].xyz;
        vec3 e2 = scene_tri[3 * i + 2].xyz;
        vec3 pv = cross(d, e2);
        float det = dot(e1, pv);
        if (abs(det) < 1e-20) continue;
        float inv = 1.0 / det;
        vec3 tv = o - v0;
        float u = dot(tv, pv) * inv;
        if (u < 0.0 || u > 1.0) continue;
        vec3 qv = cross(tv, e1);
        float v = dot(d, qv) * inv;
        if (v < 0.0 || u + v > 1.0) continue;
        float t = dot(e2, qv) * inv;
        if (t > 0.0 && t < tmax) return true;
    }
    return false;
}

// Does the ray o + t d, 0 <= t <= tmax, enter node's box (slab test)?
bool vlm_ray_enters(int node, vec3 o, vec3 inv_d, float tmax) {
    vec3 t0 = (scene_node[2 * node].xyz - o) * inv_d;
    vec3 t1 = (scene_node[2 * node + 1].xyz - o) * inv_d;
    vec3 tn = min(t0, t1);
    vec3 tf = max(t0, t1);
    float t_in = max(max(tn.x, tn.y), max(tn.z, 0.0));
    float t_out = min(min(tf.x, tf.y), min(tf.z, tmax));
    return t_in <= t_out;
}

// Does any scene triangle cross the ray o + t d, 0 < t < tmax (o relative to
// scene_origin, d unit)? Depth-first through the BVH, the child on the ray's side of
// the split first; any hit ends the search.
bool vlm_ray_occluded(vec3 o, vec3 d, float tmax) {
    // finite reciprocals (an axis-parallel ray would give 0 * inf = NaN in the slabs)
    vec3 inv_d = (2.0 * vec3(greaterThanEqual(d, vec3(0.0))) - 1.0) / max(abs(d), vec3(1e-20));
    if (num_scene_nodes == 0 || !vlm_ray_enters(0, o, inv_d, tmax)) return false;
    int stack[VLM_BVH_STACK];
    int sp = 0;
    int node = 0;  // entered: its box is crossed
    while (true) {
        vec4 lo = scene_node[2 * node];
        float w = scene_node[2 * node + 1].w;
        if (w > 0.0) {  // leaf
            if (vlm_ray_hits_triangles(o, d, tmax, int(lo.w), int(w))) return true;
        } else {
            int axis = int(-w) - 1;
            int left = node + 1;
            int right = int(lo.w);
            bool left_first = d[axis] >= 0.0;
            int near = left_first ? left : right;
            int far = left_first ? right : left;
            bool in_near = vlm_ray_enters(near, o, inv_d, tmax);
            bool in_far = vlm_ray_enters(far, o, inv_d, tmax);
            if (in_near) {
                if (in_far) stack[sp++] = far;
                node = near;
                continue;
            }
            if (in_far) {
                node = far;
                continue;
            }
        }
        if (sp == 0) return false;
        node = stack[--sp];
    }
    return false;
}

// 1 if the segment from x (relative to scene_origin: the receiver lifted by
// VLM_RAY_EPS) to o (world: a face's surface point) is free, stopped VLM_RAY_EPS short
// of o, else 0: one ray of vlmfit.vlm_occlusion.
float vlm_ray_visible(vec3 x, vec3 o) {
    vec3 d = (o - scene_origin) - x;
    float dist = length(d);
    return vlm_ray_occluded(x, d / max(dist, 1e-30), max(dist - VLM_RAY_EPS, 0.0)) ? 0.0
                                                                                   : 1.0;
}

#endif  // VLM_SCENE_RAYS

#if defined VLM_EXACT_SHADOWS

float vlm_face_visibility(int t, vec3 p, vec3 n) {
    vec3 nf = phase1_faces[t].normal.xyz;
    vec3 x = (p - scene_origin) + VLM_RAY_EPS * n;
    float vis = 0.0;
    for (int s = 0; s < num_samples; ++s) {
        vec3 o = face_samples[2 * (t * num_samples + s) + 1].xyz;
        // behind the face's plane: no ray (the form factor is 0), as vlm_occlusion
        vis += dot((o - scene_origin) - x, nf) < 0.0 ? vlm_ray_visible(x, o) : 1.0;
    }
    return vis / float(num_samples);
}

#endif  // VLM_EXACT_SHADOWS

#endif  // VLM_SCENE_RAYS_GLSL
