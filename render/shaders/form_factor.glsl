// The exact point-to-triangle form factor, clipped at the receiver's horizon.
//
// GLSL mirror of vlmfit/_formfactor/form_factor.py (_kernel / form_factor_components): Lambert's
// formula
//     F = -1/(2 pi) * sum_edges  n . (theta_ij * (r_i x r_j) / |r_i x r_j|)
// over the triangle's edges clipped to the half space n . (v - p) >= 0, with
// r_i = v_i - p and theta_ij = atan(|r_i x r_j|, r_i . r_j). Three clipped edge terms plus
// one horizon closing term (from where the boundary leaves the hemisphere to where it
// re-enters). One-sided: a receiver behind the plane of (b - a) x (c - a) gets 0.
//
// Same evaluation as the JAX kernel: a clipped edge s = r_i + sigma (r_j - r_i),
// e = r_i + tau (r_j - r_i) has s x e = (tau - sigma) (r_i x r_j), so each edge needs one
// cross product, one inversesqrt and one angle (its sine lam |r_i x r_j|, its cosine a
// blend of r_i.r_i, r_i.r_j, r_j.r_j); the closing segment lies in the horizon plane, so
// its term is |n| atan(n . (X x Y), |n| X . Y). Same guards (_TINY_CROSS, _TINY_HEIGHT),
// so degenerate configurations give 0, never NaN. The JAX kernel's atan2 is a float32
// polynomial (|error| < 2e-7 rad); here it is GLSL's atan.
//
// Pulled in by the render/ include preprocessor (guarded, so including twice is safe).

#ifndef VLM_FORM_FACTOR_GLSL
#define VLM_FORM_FACTOR_GLSL

#define VLM_INV_2PI 0.15915494309189535
// Below these (metres^2 x metres^2 and metres) an edge's sine / the horizon crossing is
// degenerate and the term it guards vanishes (_TINY_CROSS, _TINY_HEIGHT in Python).
#define VLM_TINY_CROSS 1e-24
#define VLM_TINY_HEIGHT 1e-12

// Form factor from receiver p (unit normal n) to triangle (a, b, c), >= 0.
// pi * L * F is the irradiance from the triangle at uniform radiance L.
float vlm_form_factor(vec3 p, vec3 n, vec3 a, vec3 b, vec3 c) {
    vec3 r[3];
    r[0] = a - p;
    r[1] = b - p;
    r[2] = c - p;
    vec3 tri_n = cross(b - a, c - a);
    // one-sided: p must lie on the emitting side of the plane (JAX: where(front, ..., 0))
    if (!(dot(r[0], tri_n) < 0.0)) return 0.0;
    float h[3];
    bool above[3];
    float sq[3];
    for (int k = 0; k < 3; ++k) {
        h[k] = dot(n, r[k]);
        above[k] = h[k] > 0.0;
        sq[k] = dot(r[k], r[k]);
    }
    // wholly below the horizon: every term is 0 (early out, same value)
    if (!(above[0] || above[1] || above[2])) return 0.0;
    float n_len = length(n);
    float total = 0.0;
    vec3 exit_pt = vec3(0.0);
    vec3 entry_pt = vec3(0.0);
    bool clipped = false;
    for (int i = 0; i < 3; ++i) {
        int j = (i == 2) ? 0 : i + 1;
        vec3 cr = cross(r[i], r[j]);
        float q = dot(cr, cr);
        float m = dot(n, cr);
        float dij = dot(r[i], r[j]);
        bool ok = q > VLM_TINY_CROSS * sq[i] * sq[j] + 1e-38;
        float inv = inversesqrt(ok ? q : 1.0);
        bool crosses = above[i] != above[j];
        float den = h[i] - h[j];
        bool ok_t = crosses && (abs(den) > VLM_TINY_HEIGHT);
        float t = ok_t ? h[i] / den : 0.5;
        float s = 1.0 - t;
        float lam = above[i] ? (above[j] ? 1.0 : t) : s;
        float se = above[i] ? (above[j] ? dij : s * sq[i] + t * dij) : s * dij + t * sq[j];
        if (ok && (above[i] || above[j])) {
            total += m * inv * atan(lam * (q * inv), se);
        }
        bool leaves = above[i] && !above[j];
        bool enters = !above[i] && above[j];
        vec3 x_ij = r[i] + t * (r[j] - r[i]);
        if (leaves) exit_pt = x_ij;
        if (enters) entry_pt = x_ij;
        clipped = clipped || leaves;
    }
    if (clipped) {
        float m_h = dot(n, cross(exit_pt, entry_pt));
        float d_h = n_len * dot(exit_pt, entry_pt);
        // atan(0, 0) is undefined in GLSL; the JAX polynomial gives 0 there
        total += (m_h == 0.0 && d_h == 0.0) ? 0.0 : n_len * atan(m_h, d_h);
    }
    return max(-total, 0.0) * VLM_INV_2PI;
}

#endif  // VLM_FORM_FACTOR_GLSL
