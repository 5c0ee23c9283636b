// Vertex partials dF/da, dF/db, dF/dc of the clipped form factor in one pass per pair (CPU).
//
// The same adjoint sweep as vlmfit/_formfactor/grad.py (vertex_partials), written out
// per pair so that the compiler keeps every intermediate in registers: XLA CPU fuses no
// loops with several outputs, so in JAX each of the nine partials is its own loop that
// recomputes the pair. Float32, branch-free within a SIMD step (selects), guards as in
// the JAX kernel. Only lit pairs (f > 0) are evaluated: the partials vanish elsewhere.
// Three XLA FFI custom calls (built and registered by vlmfit/_formfactor/native.py):
// dense partials (9, N, T), matched-pair partials (9, M), and the dense VJP, which
// contracts the partials with the cotangent in the same pass (receivers' cotangents from
// the invariances of F, triangles' accumulated per thread in float64).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <thread>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

// Eight pairs at a time in GCC/Clang vector extensions (portable SIMD: AVX2 with
// -march=native on x86, NEON pairs on ARM); masks are int vectors of 0 / -1.
typedef float vf __attribute__((vector_size(32)));
typedef int vi __attribute__((vector_size(32)));
constexpr int kLanes = 8;

#define VLMFIT_INLINE static inline __attribute__((always_inline))

VLMFIT_INLINE vf splat(float x) { return vf{} + x; }
VLMFIT_INLINE vf sel(vi m, vf a, vf b) { return m ? a : b; }
VLMFIT_INLINE vf vabs(vf x) { return x < 0.0f ? -x : x; }
VLMFIT_INLINE vf vmax(vf a, vf b) { return a > b ? a : b; }
VLMFIT_INLINE vf vmin(vf a, vf b) { return a < b ? a : b; }

// Newton reciprocal and inverse square root from bit-trick guesses (float32 accuracy),
// as in the JAX kernel; exact division where it is cheap enough.
VLMFIT_INLINE vf vrsqrt(vf x) {
  vi i = (vi)x;
  vf y = (vf)(0x5F375A86 - (i >> 1));
  for (int k = 0; k < 3; ++k) y = y * (1.5f - 0.5f * x * y * y);
  return y;
}
VLMFIT_INLINE vf grecip(vf x, vi ok) { return ok ? 1.0f / (ok ? x : 1.0f) : 0.0f; }

constexpr float kTinyCross = 1e-24f;
constexpr float kTinyHeight = 1e-12f;
constexpr float kHalfPi = 1.57079632679489661923f;
constexpr float kPi = 3.14159265358979323846f;
constexpr float kInv2Pi = 0.15915494309189533577f;

// atan2(y, x) for y >= 0 in [0, pi]: the JAX kernel's minimax polynomial.
VLMFIT_INLINE vf atan2_nonneg(vf y, vf x) {
  vf ax = vabs(x);
  vf hi = vmax(y, ax);
  vf lo = vmin(y, ax);
  vf t = lo / (hi > 1e-30f ? hi : 1.0f);
  vf z = t * t;
  vf p = splat(-0.004054400575642328f);
  p = p * z + 0.021862342748786734f;
  p = p * z - 0.05591142016988283f;
  p = p * z + 0.0964212944376376f;
  p = p * z - 0.13908602414790047f;
  p = p * z + 0.19946560107609826f;
  p = p * z - 0.33329860288074475f;
  p = p * z + 0.9999993354510336f;
  vf r = t * p;
  r = y > ax ? kHalfPi - r : r;
  return x < 0.0f ? kPi - r : r;
}

struct V3 {
  vf x, y, z;
};
VLMFIT_INLINE V3 sub(V3 u, V3 v) { return {u.x - v.x, u.y - v.y, u.z - v.z}; }
VLMFIT_INLINE V3 add(V3 u, V3 v) { return {u.x + v.x, u.y + v.y, u.z + v.z}; }
VLMFIT_INLINE V3 scale(vf s, V3 u) { return {s * u.x, s * u.y, s * u.z}; }
VLMFIT_INLINE V3 axpy(V3 acc, vf s, V3 u) {
  return {acc.x + s * u.x, acc.y + s * u.y, acc.z + s * u.z};
}
VLMFIT_INLINE vf dot(V3 u, V3 v) { return u.x * v.x + u.y * v.y + u.z * v.z; }
VLMFIT_INLINE V3 cross(V3 u, V3 v) {
  return {u.y * v.z - u.z * v.y, u.z * v.x - u.x * v.z, u.x * v.y - u.y * v.x};
}
VLMFIT_INLINE V3 sel(vi c, V3 u, V3 v) { return {sel(c, u.x, v.x), sel(c, u.y, v.y), sel(c, u.z, v.z)}; }
VLMFIT_INLINE V3 zero3() { return V3{splat(0.0f), splat(0.0f), splat(0.0f)}; }

struct Clip {
  vi ok_t, leaves, enters;
  vf inv_den, t;
  V3 dij, x;
};

VLMFIT_INLINE Clip clip_edge(V3 ri, V3 rj, vf hi, vf hj) {
  Clip k;
  const vi ai = hi > 0.0f, aj = hj > 0.0f;
  const vf den = hi - hj;
  k.ok_t = (ai != aj) & (vabs(den) > kTinyHeight);
  k.inv_den = grecip(den, k.ok_t);
  k.t = k.ok_t ? hi * k.inv_den : 0.5f;
  k.leaves = ai & ~aj;
  k.enters = ~ai & aj;
  k.dij = sub(rj, ri);
  k.x = axpy(ri, k.t, k.dij);
  return k;
}

struct Pair3 {
  V3 i, j;
};

struct Grad9 {
  V3 a, b, c;
};

// The partials of edge (i, j) (its term and its clip point) w.r.t. r_i and r_j.
VLMFIT_INLINE Pair3 edge_partials(V3 ri, V3 rj, vf hi, vf hj, vf sqi, vf sqj, V3 n, vf w,
                                  Clip k, V3 g_exit, V3 g_entry) {
  const vi ai = hi > 0.0f, aj = hj > 0.0f;
  const vf te = k.t, s = 1.0f - te;
  const V3 cr = cross(ri, rj);
  const vf q = dot(cr, cr);
  const vf m = dot(n, cr);
  const vf d = dot(ri, rj);
  const vi ok = q > kTinyCross * sqi * sqj + 1e-38f;
  const vf inv = vrsqrt(ok ? q : 1.0f);
  const vi both = ai & aj;
  const vf lam = ai ? (aj ? splat(1.0f) : te) : s;
  const vf se = ai ? (aj ? d : s * sqi + te * d) : s * d + te * sqj;
  const vf y = lam * (q * inv);
  const vf angle = atan2_nonneg(y, se);
  const vf wl = (ok & (ai | aj)) ? w : 0.0f;
  const vf g_m = wl * inv * angle;
  const vf g_ang = wl * m * inv;
  const vf r2 = se * se + y * y;
  const vf ir2 = grecip(r2, r2 > 1e-30f);
  const vf g_y = g_ang * se * ir2;
  const vf g_se = -g_ang * y * ir2;
  const vf g_lam = g_y * q * inv;
  const vf g_inv = wl * m * angle + g_y * lam * q;
  const vf g_q = g_y * lam * inv - 0.5f * g_inv * inv * inv * inv;
  const vf zero = splat(0.0f);
  const vf g_d = both ? g_se : (k.leaves ? g_se * te : (k.enters ? g_se * s : zero));
  const vf g_sqi = k.leaves ? g_se * s : zero;
  const vf g_sqj = k.enters ? g_se * te : zero;
  vf g_t = k.leaves ? g_se * (d - sqi) + g_lam : (k.enters ? g_se * (sqj - d) - g_lam : zero);
  const V3 g_x = sel(k.leaves, g_exit, sel(k.enters, g_entry, zero3()));
  g_t = k.ok_t ? g_t + dot(g_x, k.dij) : zero;
  const vf g_hi = -g_t * hj * k.inv_den * k.inv_den;
  const vf g_hj = g_t * hi * k.inv_den * k.inv_den;
  const V3 g_cr = axpy(scale(g_m, n), 2.0f * g_q, cr);
  const V3 di = axpy(axpy(axpy(cross(rj, g_cr), g_d, rj), 2.0f * g_sqi, ri), g_hi, n);
  const V3 dj = axpy(axpy(axpy(cross(g_cr, ri), g_d, ri), 2.0f * g_sqj, rj), g_hj, n);
  return Pair3{axpy(di, s, g_x), axpy(dj, te, g_x)};
}

// dF/dv (v = a, b, c) of eight pairs with values f (receivers p, normals n, |n| = n_len).
VLMFIT_INLINE Grad9 pair_partials(V3 p, V3 n, vf n_len, V3 a, V3 b, V3 c, vf f) {
  const vf w = f > 0.0f ? splat(-kInv2Pi) : splat(0.0f);
  const V3 ra = sub(a, p), rb = sub(b, p), rc = sub(c, p);
  const vf ha = dot(n, ra), hb = dot(n, rb), hc = dot(n, rc);
  const vf sa = dot(ra, ra), sb = dot(rb, rb), sc = dot(rc, rc);
  const Clip kab = clip_edge(ra, rb, ha, hb);
  const Clip kbc = clip_edge(rb, rc, hb, hc);
  const Clip kca = clip_edge(rc, ra, hc, ha);
  V3 exit_pt = sel(kab.leaves, kab.x, zero3());
  exit_pt = sel(kbc.leaves, kbc.x, exit_pt);
  exit_pt = sel(kca.leaves, kca.x, exit_pt);
  V3 entry_pt = sel(kab.enters, kab.x, zero3());
  entry_pt = sel(kbc.enters, kbc.x, entry_pt);
  entry_pt = sel(kca.enters, kca.x, entry_pt);
  const vi clipped = kab.leaves | kbc.leaves | kca.leaves;
  const vf m_h = dot(n, cross(exit_pt, entry_pt));
  const vf z_h = n_len * dot(exit_pt, entry_pt);
  const vf r2_h = m_h * m_h + z_h * z_h;
  const vi ok_h = clipped & (r2_h > 1e-30f);
  const vf coef = w * n_len * grecip(r2_h, ok_h);
  const vf gm_h = coef * z_h;
  const vf gd_h = -coef * m_h * n_len;
  const V3 g_exit = axpy(scale(gm_h, cross(entry_pt, n)), gd_h, entry_pt);
  const V3 g_entry = axpy(scale(gm_h, cross(n, exit_pt)), gd_h, exit_pt);
  const Pair3 eab = edge_partials(ra, rb, ha, hb, sa, sb, n, w, kab, g_exit, g_entry);
  const Pair3 ebc = edge_partials(rb, rc, hb, hc, sb, sc, n, w, kbc, g_exit, g_entry);
  const Pair3 eca = edge_partials(rc, ra, hc, ha, sc, sa, n, w, kca, g_exit, g_entry);
  return Grad9{add(eab.i, eca.j), add(eab.j, ebc.i), add(ebc.j, eca.i)};
}

VLMFIT_INLINE vf norm(V3 n) {
  const vf nn = dot(n, n);
  const vi ok = nn > 1e-30f;
  const vf safe = ok ? nn : 1.0f;
  return ok ? safe * vrsqrt(safe) : 0.0f;
}

// Lanes l < count take x[idx[l]]; the rest repeat lane 0 (their f is 0: they add nothing).
VLMFIT_INLINE vf gather(const float* x, const int32_t* idx, int count) {
  vf v;
  for (int l = 0; l < kLanes; ++l) v[l] = x[idx[l < count ? l : 0]];
  return v;
}
VLMFIT_INLINE vf gather_f(const float* x, const int32_t* idx, int count) {
  vf v;
  for (int l = 0; l < kLanes; ++l) v[l] = l < count ? x[idx[l]] : 0.0f;
  return v;
}
VLMFIT_INLINE V3 gather3(const float* x, int64_t stride, const int32_t* idx, int count) {
  return V3{gather(x, idx, count), gather(x + stride, idx, count),
            gather(x + 2 * stride, idx, count)};
}
VLMFIT_INLINE float hsum(vf v) {
  float s = 0.0f;
  for (int l = 0; l < kLanes; ++l) s += v[l];
  return s;
}

template <typename F>
void parallel_rows(int64_t rows, F&& body) {
  int64_t threads = std::min<int64_t>(std::max(1u, std::thread::hardware_concurrency()), 16);
  threads = std::max<int64_t>(1, std::min(threads, rows / 16));
  if (threads == 1) {
    body(0, rows, 0);
    return;
  }
  std::vector<std::thread> pool;
  const int64_t chunk = (rows + threads - 1) / threads;
  for (int64_t k = 1; k < threads; ++k) {
    const int64_t lo = k * chunk, hi = std::min(rows, lo + chunk);
    if (lo < hi) pool.emplace_back([&body, lo, hi, k] { body(lo, hi, k); });
  }
  body(0, std::min(rows, chunk), 0);
  for (auto& th : pool) th.join();
}

int64_t thread_slots() {
  return std::min<int64_t>(std::max(1u, std::thread::hardware_concurrency()), 16);
}

// Indices j < n with f[j] > 0 (the lit pairs; all partials vanish elsewhere).
VLMFIT_INLINE int64_t lit_indices(const float* f, int64_t n, int32_t* idx) {
  int64_t count = 0;
  for (int64_t j = 0; j < n; ++j) {
    idx[count] = static_cast<int32_t>(j);
    count += f[j] > 0.0f;
  }
  return count;
}

// Dense partials: points (N, 3), normals (N, 3), tri (9, T) (coordinate-major), f (N, T)
// -> out (9, N, T) = dF/d(tri coordinate) of every pair.
ffi::Error DenseImpl(ffi::Buffer<ffi::F32> points, ffi::Buffer<ffi::F32> normals,
                     ffi::Buffer<ffi::F32> tri, ffi::Buffer<ffi::F32> f,
                     ffi::ResultBuffer<ffi::F32> out) {
  const int64_t n_pts = points.dimensions()[0];
  const int64_t n_tri = tri.dimensions()[1];
  const float* P = points.typed_data();
  const float* N = normals.typed_data();
  const float* T = tri.typed_data();
  const float* F = f.typed_data();
  float* O = out->typed_data();
  const int64_t plane = n_pts * n_tri;
  parallel_rows(n_pts, [=](int64_t lo, int64_t hi, int64_t) {
    std::vector<int32_t> idx(n_tri + kLanes);
    for (int64_t i = lo; i < hi; ++i) {
      const float* fi = F + i * n_tri;
      float* oi = O + i * n_tri;
      for (int v = 0; v < 9; ++v) std::memset(oi + v * plane, 0, n_tri * sizeof(float));
      const int64_t lit = lit_indices(fi, n_tri, idx.data());
      const V3 p = {splat(P[3 * i]), splat(P[3 * i + 1]), splat(P[3 * i + 2])};
      const V3 n = {splat(N[3 * i]), splat(N[3 * i + 1]), splat(N[3 * i + 2])};
      const vf n_len = norm(n);
      for (int64_t k = 0; k < lit; k += kLanes) {
        const int count = static_cast<int>(std::min<int64_t>(kLanes, lit - k));
        const int32_t* jx = idx.data() + k;
        const Grad9 g = pair_partials(p, n, n_len, gather3(T, n_tri, jx, count),
                                      gather3(T + 3 * n_tri, n_tri, jx, count),
                                      gather3(T + 6 * n_tri, n_tri, jx, count),
                                      gather_f(fi, jx, count));
        const vf* parts[9] = {&g.a.x, &g.a.y, &g.a.z, &g.b.x, &g.b.y,
                              &g.b.z, &g.c.x, &g.c.y, &g.c.z};
        for (int v = 0; v < 9; ++v)
          for (int l = 0; l < count; ++l) oi[v * plane + jx[l]] = (*parts[v])[l];
      }
    }
  });
  return ffi::Error::Success();
}

// Dense VJP: points (N, 3), normals (N, 3), tri (9, T), f (N, T) the values, g (N, T)
// their cotangent -> cotangents of the points (N, 3), the normals (N, 3) and the
// triangles (9, T). The receiver's partials follow from the invariances of F (see
// vlmfit/_formfactor/grad.py, receiver_partials).
ffi::Error DenseVjpImpl(ffi::Buffer<ffi::F32> points, ffi::Buffer<ffi::F32> normals,
                        ffi::Buffer<ffi::F32> tri, ffi::Buffer<ffi::F32> f,
                        ffi::Buffer<ffi::F32> ct, ffi::ResultBuffer<ffi::F32> g_points,
                        ffi::ResultBuffer<ffi::F32> g_normals,
                        ffi::ResultBuffer<ffi::F32> g_tri) {
  const int64_t n_pts = points.dimensions()[0];
  const int64_t n_tri = tri.dimensions()[1];
  const float* P = points.typed_data();
  const float* N = normals.typed_data();
  const float* T = tri.typed_data();
  const float* F = f.typed_data();
  const float* G = ct.typed_data();
  float* GP = g_points->typed_data();
  float* GN = g_normals->typed_data();
  float* GT = g_tri->typed_data();
  const int64_t slots = thread_slots();
  std::vector<double> acc(slots * 9 * n_tri, 0.0);  // per-thread triangle cotangents
  parallel_rows(n_pts, [&](int64_t lo, int64_t hi, int64_t slot) {
    std::vector<int32_t> idx(n_tri + kLanes);
    double* at = acc.data() + slot * 9 * n_tri;
    for (int64_t i = lo; i < hi; ++i) {
      const float* fi = F + i * n_tri;
      const float* gi = G + i * n_tri;
      const int64_t lit = lit_indices(fi, n_tri, idx.data());
      const V3 p = {splat(P[3 * i]), splat(P[3 * i + 1]), splat(P[3 * i + 2])};
      const V3 n = {splat(N[3 * i]), splat(N[3 * i + 1]), splat(N[3 * i + 2])};
      const vf n_len = norm(n);
      V3 sum_g = zero3(), sum_rot = zero3();
      vf sum_gf = splat(0.0f);
      for (int64_t k = 0; k < lit; k += kLanes) {
        const int count = static_cast<int>(std::min<int64_t>(kLanes, lit - k));
        const int32_t* jx = idx.data() + k;
        const V3 a = gather3(T, n_tri, jx, count);
        const V3 b = gather3(T + 3 * n_tri, n_tri, jx, count);
        const V3 c = gather3(T + 6 * n_tri, n_tri, jx, count);
        const vf fv = gather_f(fi, jx, count);
        const vf w = gather_f(gi, jx, count);
        const Grad9 g = pair_partials(p, n, n_len, a, b, c, fv);
        const V3 ga = scale(w, g.a), gb = scale(w, g.b), gc = scale(w, g.c);
        sum_g = add(sum_g, add(ga, add(gb, gc)));
        sum_rot = add(sum_rot, add(cross(sub(a, p), ga),
                                   add(cross(sub(b, p), gb), cross(sub(c, p), gc))));
        sum_gf = sum_gf + w * fv;
        const vf* parts[9] = {&ga.x, &ga.y, &ga.z, &gb.x, &gb.y, &gb.z, &gc.x, &gc.y, &gc.z};
        for (int v = 0; v < 9; ++v)
          for (int l = 0; l < count; ++l) at[v * n_tri + jx[l]] += (*parts[v])[l];
      }
      const float nx = N[3 * i], ny = N[3 * i + 1], nz = N[3 * i + 2];
      const float rx = hsum(sum_rot.x), ry = hsum(sum_rot.y), rz = hsum(sum_rot.z);
      const float gf = hsum(sum_gf);
      const float nn = nx * nx + ny * ny + nz * nz;
      const float inv_nn = nn > 1e-30f ? 1.0f / nn : 0.0f;
      GP[3 * i] = -hsum(sum_g.x);
      GP[3 * i + 1] = -hsum(sum_g.y);
      GP[3 * i + 2] = -hsum(sum_g.z);
      GN[3 * i] = (gf * nx + (ny * rz - nz * ry)) * inv_nn;
      GN[3 * i + 1] = (gf * ny + (nz * rx - nx * rz)) * inv_nn;
      GN[3 * i + 2] = (gf * nz + (nx * ry - ny * rx)) * inv_nn;
    }
  });
  for (int64_t k = 0; k < 9 * n_tri; ++k) {
    double s = 0.0;
    for (int64_t t = 0; t < slots; ++t) s += acc[t * 9 * n_tri + k];
    GT[k] = static_cast<float>(s);
  }
  return ffi::Error::Success();
}

// Matched pairs: x (15, M) = p, n, a, b, c coordinates (coordinate-major), f (M,)
// -> out (9, M).
ffi::Error PairsImpl(ffi::Buffer<ffi::F32> x, ffi::Buffer<ffi::F32> f,
                     ffi::ResultBuffer<ffi::F32> out) {
  const int64_t m = f.element_count();
  const float* X = x.typed_data();
  const float* F = f.typed_data();
  float* O = out->typed_data();
  constexpr int64_t kBlock = 1024;
  parallel_rows((m + kBlock - 1) / kBlock, [=](int64_t lo, int64_t hi, int64_t) {
    std::vector<int32_t> idx(kBlock + kLanes);
    for (int64_t blk = lo; blk < hi; ++blk) {
      const int64_t k0 = blk * kBlock, len = std::min(kBlock, m - k0);
      for (int v = 0; v < 9; ++v) std::memset(O + v * m + k0, 0, len * sizeof(float));
      const int64_t lit = lit_indices(F + k0, len, idx.data());
      for (int64_t k = 0; k < lit; ++k) idx[k] += static_cast<int32_t>(k0);
      for (int64_t k = 0; k < lit; k += kLanes) {
        const int count = static_cast<int>(std::min<int64_t>(kLanes, lit - k));
        const int32_t* jx = idx.data() + k;
        V3 v[5];
        for (int c = 0; c < 5; ++c) v[c] = gather3(X + 3 * c * m, m, jx, count);
        const Grad9 g = pair_partials(v[0], v[1], norm(v[1]), v[2], v[3], v[4],
                                      gather_f(F, jx, count));
        const vf* parts[9] = {&g.a.x, &g.a.y, &g.a.z, &g.b.x, &g.b.y,
                              &g.b.z, &g.c.x, &g.c.y, &g.c.z};
        for (int c = 0; c < 9; ++c)
          for (int l = 0; l < count; ++l) O[c * m + jx[l]] = (*parts[c])[l];
      }
    }
  });
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(VlmfitFormFactorPartialsDense, DenseImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(VlmfitFormFactorVjpDense, DenseVjpImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(VlmfitFormFactorPartialsPairs, PairsImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());
