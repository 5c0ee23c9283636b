// Exact indirect shadows: occlusion rays against the scene's triangles through a BVH
// (stackless traversal: skip links), the same rays as vlmfit.vlm_occlusion casts with embree.
//
// Storage (std430, see render/_scene_rays.py and render/_bvh.py):
//   binding 8  SceneTriangles  vec4 scene_tri[3 N]: per triangle v0, e1 = v1 - v0 and
//              e2 = v2 - v0, positions relative to scene_origin (the scene's minimum
//              corner, as vlmfit.RayCaster shifts them before going to float32), in the
//              BVH's leaf order.
//   binding 9  SceneNodes      BvhNode scene_node[M]: the BVH in depth-first order (a
//              node's left child is the next node): lo, hi its box; skip, the node
//              after its subtree (M: the end); code -1 for an inner node, for a leaf
//              (first triangle << 3) | count.
//
// VLM_SCENE_RAYS compiles the rays. With VLM_EXACT_SHADOWS also defined,
// vlm_face_visibility(t, p, n) gives V_t(p) of the shadowed model from them: the
// fraction of face t's S surface points (face_samples.glsl) seen from receiver p (normal
// n). Otherwise hemicube.glsl provides it, from distance maps; with VLM_LARGE_OCCLUSION,
// large_occlusion.glsl (the large-face estimator on these rays).

#ifndef VLM_SCENE_RAYS_GLSL
#define VLM_SCENE_RAYS_GLSL

#include "face_samples.glsl"

#if defined VLM_SCENE_RAYS

#define VLM_RAY_EPS 1e-4  // metres: vlmfit.vlm_occlusion's lift off the receiver (SHADOW_EPS)

layout(std430, binding = 8) readonly buffer SceneTriangles { vec4 scene_tri[]; };
struct BvhNode {
    vec3 lo;
    int skip;
    vec3 hi;
    int code;
};

layout(std430, binding = 9) readonly buffer SceneNodes { BvhNode scene_node[]; };
uniform int num_scene_nodes;
uniform vec3 scene_origin;

// llvmpipe (Mesa's CPU driver) ends the loops of a shader invocation after 65,535
// iterations in all (LP_MAX_TGSI_LOOP_ITERATIONS, one count shared by every loop), and
// a frame's rays would silently stop there: the walk below takes up to 8 nodes per
// loop iteration and a leaf's triangles without a loop. VLM_COUNT_LOOPS
// counts the loop iterations of the large-face passes in vlm_loops (tests).
#if defined VLM_COUNT_LOOPS
int vlm_loops = 0;
#define VLM_COUNT_LOOP() (vlm_loops += 1)
#else
#define VLM_COUNT_LOOP()
#endif

// Does triangle i cross the ray o + t d, 0 < t < tmax? Moller-Trumbore (both sides),
// like embree's occlusion query.
bool vlm_ray_hits_triangle(vec3 o, vec3 d, float tmax, int i) {
    vec3 v0 = scene_tri[3 * i].xyz;
    vec3 e1 = scene_tri[3 * i + 1].xyz;
    vec3 e2 = scene_tri[3 * i + 2].xyz;
    vec3 pv = cross(d, e2);
    float det = dot(e1, pv);
    if (abs(det) < 1e-20) return false;
    float inv = 1.0 / det;
    vec3 tv = o - v0;
    float u = dot(tv, pv) * inv;
    if (u < 0.0 || u > 1.0) return false;
    vec3 qv = cross(tv, e1);
    float v = dot(d, qv) * inv;
    if (v < 0.0 || u + v > 1.0) return false;
    float t = dot(e2, qv) * inv;
    return t > 0.0 && t < tmax;
}

// Does the ray o + t d, 0 <= t <= tmax, enter node's box (slab test)?
bool vlm_ray_enters(int node, vec3 o, vec3 inv_d, float tmax) {
    vec3 t0 = (scene_node[node].lo - o) * inv_d;
    vec3 t1 = (scene_node[node].hi - o) * inv_d;
    vec3 tn = min(t0, t1);
    vec3 tf = max(t0, t1);
    float t_in = max(max(tn.x, tn.y), max(tn.z, 0.0));
    float t_out = min(min(tf.x, tf.y), min(tf.z, tmax));
    return t_in <= t_out;
}

// One node of the walk, until a leaf that the ray enters is found (`leaf` its code).
#define VLM_BVH_STEP                                                                   \
    if (leaf < 0 && node < num_scene_nodes) {                                        \
        if (!vlm_ray_enters(node, o, inv_d, tmax)) {                                 \
            node = scene_node[node].skip;                                            \
        } else {                                                                     \
            int code = scene_node[node].code;                                        \
            if (code < 0) ++node; else leaf = code;                                  \
        }                                                                            \
    }
// Triangle j of the leaf (its first `first`, `count` of them; the BVH's leaves hold
// at most 7).
#define VLM_LEAF_TRIANGLE(j) \
    if ((j) < count && vlm_ray_hits_triangle(o, d, tmax, first + (j))) return true;

// Does any scene triangle cross the ray o + t d, 0 < t < tmax (o relative to
// scene_origin, d unit)? Stackless depth-first walk of the BVH: into a node's subtree
// (the next node) where the ray enters its box, else on to its skip node; any hit ends
// the search.
bool vlm_ray_occluded(vec3 o, vec3 d, float tmax) {
    // finite reciprocals (an axis-parallel ray would give 0 * inf = NaN in the slabs)
    vec3 inv_d = (2.0 * vec3(greaterThanEqual(d, vec3(0.0))) - 1.0) / max(abs(d), vec3(1e-20));
    int node = 0;
    while (node < num_scene_nodes) {
        VLM_COUNT_LOOP();
        int leaf = -1;
        VLM_BVH_STEP VLM_BVH_STEP VLM_BVH_STEP VLM_BVH_STEP
        VLM_BVH_STEP VLM_BVH_STEP VLM_BVH_STEP VLM_BVH_STEP
        if (leaf >= 0) {
            int first = leaf >> 3;
            int count = leaf & 7;
            VLM_LEAF_TRIANGLE(0) VLM_LEAF_TRIANGLE(1) VLM_LEAF_TRIANGLE(2)
            VLM_LEAF_TRIANGLE(3) VLM_LEAF_TRIANGLE(4) VLM_LEAF_TRIANGLE(5)
            VLM_LEAF_TRIANGLE(6)
            node = scene_node[node].skip;
        }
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

#if defined VLM_EXACT_SHADOWS && !defined VLM_LARGE_OCCLUSION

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
