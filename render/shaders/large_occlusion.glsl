// Indirect shadows of large faces: the estimator of vlmfit.vlm_occlusion_pairs (with
// ShadingModel.occlusion_kwargs: per-face lattice orders, form-factor weights, slack,
// keep and the coarse pass) on the exact rays of scene_rays.glsl.
//
// Storage (std430, see render/_large_occlusion.py):
//   binding 10 OcclusionFaces    OcclusionFace occlusion_faces[T]: tail.xyz the real
//              surface point in front of the face's centroid (the one ray of a tail
//              pair), range.x the face's first sample in occlusion_samples, range.y its
//              count (orders[t]^2)
//   binding 11 OcclusionSamples  vec4 occlusion_samples[S]: every face's lattice surface
//              points (vlmfit._visibility.face_samples.ragged_surface_points), contiguous per face
// All points relative to scene_origin.
//
// VLM_LARGE_OCCLUSION compiles it (with VLM_SCENE_RAYS and VLM_EXACT_SHADOWS):
// vlm_large_slice is the phase-2 sum over a slice of a receiver's pairs, every pair the
// full estimator. With VLM_OCCLUSION_KEEP too (and VLM_MAX_PAIRS, at least the pairs per
// receiver: the grid's capacity or the VLM's faces), vlm_keep_rank splits each
// receiver's pairs by keep (vlmfit._visibility.occlusion_pairs.split_pairs) in a pass of its own: a
// local array of the pairs' weights F * importance, a binary max-heap of the positive
// ones ordered as numpy's stable argsort of -weight (larger first, ties by slot), popped
// while the sum before the pair is below keep of the total; the slices then give the
// full pairs the estimator, the tail one ray.
//
// Included by irradiance.glsl after vlm_grid_cell (the preprocessor pastes it for every
// pass; the guard below keeps it out of passes without indirect shadows).

#ifndef VLM_LARGE_OCCLUSION_GLSL
#define VLM_LARGE_OCCLUSION_GLSL

#if defined VLM_LARGE_OCCLUSION

struct OcclusionFace {
    vec4 tail;    // xyz: the centroid's surface point
    ivec4 range;  // x: first sample, y: number of samples
};
layout(std430, binding = 10) readonly buffer OcclusionFaces {
    OcclusionFace occlusion_faces[];
};
layout(std430, binding = 11) readonly buffer OcclusionSamples { vec4 occlusion_samples[]; };

uniform int occlusion_weighted;  // 1: weighting "form_factor", 0: "uniform"
uniform float occlusion_stop;    // metres each ray stops short of its sample: eps + slack
uniform int occlusion_coarse;    // c >= 2 for the coarse pass, 0 for none
uniform float occlusion_keep;    // keep in (0, 1] (with VLM_OCCLUSION_KEEP)

// One sample o of a face of normal nf seen from the lifted receiver x (normal rn), as
// vlmfit._visibility.visibility._ragged_rows: weight w = max(0, d.rn) max(0, -d.nf) / r^4 and a ray
// where w > 0 (weighted), else weight 1 and a ray where x is in front of the face; a
// sample without a ray counts as seen. Adds to num (seen weight), den (all weight),
// n_cast and n_occ (rays cast, and of those occluded).
void vlm_occlusion_sample(vec3 x, vec3 rn, vec3 nf, vec3 o, inout float num,
                          inout float den, inout int n_cast, inout int n_occ) {
    vec3 d = o - x;
    float dn = dot(d, nf);
    float dist = sqrt(dot(d, d));
    float w = 1.0;
    bool ray = dn < 0.0;
    if (occlusion_weighted != 0) {
        float r2 = max(dist, 1e-6);
        r2 *= r2;
        w = max(dot(d, rn), 0.0) * max(-dn, 0.0) / (r2 * r2);
        ray = w > 0.0;
    }
    bool seen = true;
    if (ray) {
        seen = !vlm_ray_occluded(x, d / max(dist, 1e-30), max(dist - occlusion_stop, 0.0));
        n_cast += 1;
        n_occ += seen ? 0 : 1;
    }
    num += seen ? w : 0.0;
    den += w;
}

// The full estimator of face t from the lifted receiver x (normal rn): the weighted
// fraction of its samples seen (1 where every weight is 0). With the coarse pass
// (c = occlusion_coarse), a face of at least 2c samples casts every c-th first and
// the others only where those disagree (or none was ray), else takes their verdict.
float vlm_full_occlusion(int t, vec3 x, vec3 rn) {
    vec3 nf = phase1_faces[t].normal.xyz;
    int first = occlusion_faces[t].range.x;
    int count = occlusion_faces[t].range.y;
    int c = occlusion_coarse;
    bool big = c > 0 && count >= 2 * c;
    float num = 0.0;
    float den = 0.0;
    int n_cast = 0;
    int n_occ = 0;
    for (int s = 0; s < count; s += big ? c : 1) {
        VLM_COUNT_LOOP();
        vlm_occlusion_sample(x, rn, nf, occlusion_samples[first + s].xyz, num, den, n_cast,
                             n_occ);
    }
    if (big) {
        if (n_cast > 0 && (n_occ == 0 || n_occ == n_cast)) return n_occ == 0 ? 1.0 : 0.0;
        for (int s = 0; s < count; ++s) {
            VLM_COUNT_LOOP();
            if (s % c == 0) continue;
            vlm_occlusion_sample(x, rn, nf, occlusion_samples[first + s].xyz, num, den,
                                 n_cast, n_occ);
        }
    }
    return den > 0.0 ? num / den : 1.0;
}

// A tail pair's estimate: one uniform ray to the centroid's surface point (1 without a
// ray where x is behind the face's plane).
float vlm_tail_occlusion(int t, vec3 x) {
    vec3 d = occlusion_faces[t].tail.xyz - x;
    if (!(dot(d, phase1_faces[t].normal.xyz) < 0.0)) return 1.0;
    float dist = sqrt(dot(d, d));
    return vlm_ray_occluded(x, d / max(dist, 1e-30), max(dist - occlusion_stop, 0.0)) ? 0.0
                                                                                     : 1.0;
}

// Every pair the full estimator (what the one-pass sum of irradiance.glsl would use;
// the renderer draws the large-face model with vlm_large_slice instead).
float vlm_face_visibility(int t, vec3 p, vec3 n) {
    return vlm_full_occlusion(t, (p - scene_origin) + VLM_RAY_EPS * n, n);
}

// The face in slot k of the receiver's pairs (its grid cell's row `base`, or face k
// without a grid); -1 for a sentinel.
int vlm_pair_face(int base, int k) {
    int t = grid_enabled != 0 ? grid_cand[base + k] : k;
    return t >= 0 && t < num_faces ? t : -1;
}

// A pair's keep weight: F times the face's importance (its phase-1 radiance clipped at
// 0, summed over channels), as vlmfit.render_view ranks pairs.
float vlm_pair_weight(int t, float f) {
    vec3 rad = max(vlm_rad[t].rgb, vec3(0.0));
    return f * (rad.r + rad.g + rad.b);
}

#if defined VLM_OCCLUSION_KEEP

// Is pair a ranked before pair b: larger weight first, ties by slot (numpy's stable
// argsort of -weight)?
#define VLM_RANKS_BEFORE(a, b) \
    (pair_rank[a] > pair_rank[b] || (pair_rank[a] == pair_rank[b] && (a) < (b)))

// Sift heap position `root` down in pair_heap[0, size).
#define VLM_SIFT_DOWN(root, size)                                                    \
    {                                                                               \
        int i_ = (root);                                                            \
        int item_ = pair_heap[i_];                                                  \
        while (true) {                                                              \
            VLM_COUNT_LOOP();                                                       \
            int child_ = 2 * i_ + 1;                                                \
            if (child_ >= (size)) break;                                            \
            int right_ = child_ + 1;                                                \
            if (right_ < (size) && VLM_RANKS_BEFORE(pair_heap[right_], pair_heap[child_])) \
                child_ = right_;                                                    \
            int top_ = pair_heap[child_];                                           \
            if (!VLM_RANKS_BEFORE(top_, item_)) break;                              \
            pair_heap[i_] = top_;                                                   \
            i_ = child_;                                                            \
        }                                                                           \
        pair_heap[i_] = item_;                                                      \
    }

// The keep split of receiver p's pairs (vlmfit._visibility.occlusion_pairs.split_pairs on the
// weights of vlm_pair_weight): the last full pair in rank order, as (its weight, its
// slot), or (3e38, -1) where no pair has weight > 0. A pair is full where it ranks
// before that one or is it. The weights in a local array, the positive ones in a binary
// max-heap, popped while the sum of the weights before is below keep of the total.
vec2 vlm_keep_rank(vec3 p, vec3 n) {
    int base = 0;
    int pairs = num_faces;
    if (grid_enabled != 0) {
        int cell = vlm_grid_cell(p);
        if (cell < 0) return vec2(3e38, -1.0);  // outside the grid: only sentinels
        base = cell * grid_capacity;
        pairs = grid_capacity;
    }
    float pair_rank[VLM_MAX_PAIRS];
    int pair_heap[VLM_MAX_PAIRS];
    float total = 0.0;
    int size = 0;
    for (int k = 0; k < pairs; ++k) {
        VLM_COUNT_LOOP();
        int t = vlm_pair_face(base, k);
        float w = 0.0;
        if (t >= 0) {
            w = vlm_pair_weight(t, vlm_form_factor(p, n, vlm_tri[3 * t].xyz,
                                                   vlm_tri[3 * t + 1].xyz,
                                                   vlm_tri[3 * t + 2].xyz));
        }
        pair_rank[k] = w;
        total += w;
        if (w > 0.0) {
            pair_heap[size] = k;
            size += 1;
        }
    }
    for (int root = size / 2 - 1; root >= 0; --root) {
        VLM_COUNT_LOOP();
        VLM_SIFT_DOWN(root, size)
    }
    float goal = occlusion_keep * total;
    float before = 0.0;
    vec2 last = vec2(3e38, -1.0);
    while (size > 0 && before < goal) {
        VLM_COUNT_LOOP();
        int k = pair_heap[0];
        last = vec2(pair_rank[k], float(k));
        before += pair_rank[k];
        size -= 1;
        pair_heap[0] = pair_heap[size];
        VLM_SIFT_DOWN(0, size)
    }
    return last;
}

#endif  // VLM_OCCLUSION_KEEP

// Phase 2 over slots [begin, end) of receiver p's pairs (all faces or its grid cell's
// candidates) whose id differs from `id` (exclude_ids): sum_v L_v F_v V_v(p), V_v the
// full estimator, or with keep (`last` from vlm_keep_rank) the full estimator for the
// full pairs, one ray for the other pairs of weight > 0 and 1 for the rest. The
// lighting pass sums the slices of a receiver in additive passes, each within
// llvmpipe's loop budget.
vec3 vlm_large_slice(vec3 p, vec3 n, int id, int begin, int end, vec2 last) {
    int base = 0;
    int pairs = num_faces;
    if (grid_enabled != 0) {
        int cell = vlm_grid_cell(p);
        if (cell < 0) return vec3(0.0);
        base = cell * grid_capacity;
        pairs = grid_capacity;
    }
    vec3 x = (p - scene_origin) + VLM_RAY_EPS * n;
    vec3 sum = vec3(0.0);
    int last_slot = int(last.y);
    for (int k = begin; k < min(end, pairs); ++k) {
        VLM_COUNT_LOOP();
        int t = vlm_pair_face(base, k);
        if (t < 0) continue;
        if (exclude_ids != 0 && vlm_ids[t] == id) continue;
        float f = vlm_form_factor(p, n, vlm_tri[3 * t].xyz, vlm_tri[3 * t + 1].xyz,
                                  vlm_tri[3 * t + 2].xyz);
        if (!(f > 0.0)) continue;  // adds nothing, whatever its occlusion
#if defined VLM_OCCLUSION_KEEP
        float w = vlm_pair_weight(t, f);
        bool full = k == last_slot || w > last.x || (w == last.x && k < last_slot);
        float v = full ? vlm_full_occlusion(t, x, n)
                       : (w > 0.0 ? vlm_tail_occlusion(t, x) : 1.0);
#else
        float v = vlm_full_occlusion(t, x, n);
#endif
        sum += f * v * vlm_rad[t].rgb;
    }
    return sum;
}

#endif  // VLM_LARGE_OCCLUSION

#endif  // VLM_LARGE_OCCLUSION_GLSL
