// The exact point-to-triangle form factor, clipped at the receiver's horizon.
//
// GLSL mirror of vlmfit/_form_factor.py (form_factor_components): Lambert's formula
//     F = -1/(2 pi) * sum_edges  n . (theta_ij * (r_i x r_j) / |r_i x r_j|)
// over the triangle's edges clipped to the half space n . (v - p) >= 0, with
// r_i = v_i - p and theta_ij = atan(|r_i x r_j|, r_i . r_j). Three clipped edge terms plus
// one horizon closing term (from where the boundary leaves the hemisphere to where it
// re-enters). One-sided: a receiver behind the plane of (b - a) x (c - a) gets 0.
// Same guards as the JAX kernel, so degenerate configurations give 0, never NaN.
//
// Pulled in by the render/ include preprocessor (guarded, so including twice is safe).

#ifndef VLM_FORM_FACTOR_GLSL
#define VLM_FORM_FACTOR_GLSL

#define VLM_INV_2PI 0.15915494309189535
// Below these (metres^2 x metres^2 and metres) an edge's sine / the horizon crossing is
// degenerate and the term it guards vanishes (_TINY_CROSS, _TINY_HEIGHT in Python).
#define VLM_TINY_CROSS 1e-24
#define VLM_TINY_HEIGHT 1e-12

// n . (s x e) * angle(s, e) / |s x e|; 0 when s x e vanishes.
float vlm_edge_term(vec3 s, vec3 e, vec3 n) {
    vec3 c = cross(s, e);
    float q = dot(c, c);
    bool ok = q > VLM_TINY_CROSS * dot(s, s) * dot(e, e) + 1e-38;
    float len = sqrt(ok ? q : 1.0);
    float angle = atan(len, dot(s, e));
    return ok ? dot(n, c) * angle / len : 0.0;
}

// Form factor from receiver p (unit normal n) to triangle (a, b, c), >= 0.
// pi * L * F is the irradiance from the triangle at uniform radiance L.
float vlm_form_factor(vec3 p, vec3 n, vec3 a, vec3 b, vec3 c) {
    vec3 r[3];
    r[0] = a - p;
    r[1] = b - p;
    r[2] = c - p;
    vec3 tri_n = cross(b - a, c - a);
    bool front = dot(r[0], tri_n) < 0.0;  // p on the emitting side of the plane
    float h[3];
    bool above[3];
    for (int k = 0; k < 3; ++k) {
        h[k] = dot(n, r[k]);
        above[k] = h[k] > 0.0;
    }
    float total = 0.0;
    vec3 exit_pt = vec3(0.0);
    vec3 entry_pt = vec3(0.0);
    bool clipped = false;
    for (int i = 0; i < 3; ++i) {
        int j = (i == 2) ? 0 : i + 1;
        bool crosses = above[i] != above[j];
        float den = h[i] - h[j];
        bool ok = crosses && (abs(den) > VLM_TINY_HEIGHT);
        float t = ok ? h[i] / den : 0.5;
        vec3 x_ij = r[i] + t * (r[j] - r[i]);
        vec3 s = above[i] ? r[i] : x_ij;
        vec3 e = above[j] ? r[j] : x_ij;
        if (above[i] || above[j]) {
            total += vlm_edge_term(s, e, n);
        }
        bool leaves = above[i] && !above[j];
        bool enters = !above[i] && above[j];
        if (leaves) exit_pt = x_ij;
        if (enters) entry_pt = x_ij;
        clipped = clipped || leaves;
    }
    if (clipped) {
        total += vlm_edge_term(exit_pt, entry_pt, n);
    }
    return front ? max(-total, 0.0) * VLM_INV_2PI : 0.0;
}

#endif  // VLM_FORM_FACTOR_GLSL
