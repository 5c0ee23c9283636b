// The grid builder's host passes around numpy's row sort (vlmfit/_grid/build/_host_sort.py),
// called through ctypes (_rows_native.py): the selection's sort words, and the sorted rows'
// lists. Plain loops: the compiler vectorises them.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>
#if defined(__x86_64__) || defined(__i386__)
#include <xmmintrin.h>
#endif

extern "C" {

// Lists of sorted rows: for each row r whose cell[r] >= 0, the lights (low halves) of its
// first min(counts[r], kk) words go to cells[cell[r] * capacity ...] (slots past them are
// left as they are: the builder's fresh lists hold its empty value), and counts[r] is
// added to grid_counts[cell[r]].
void vlmfit_grid_write_lists(const uint64_t* words, int64_t w, int64_t rows, int64_t kk,
                             const int64_t* cell, const int32_t* counts, int32_t* cells,
                             int64_t capacity, int32_t* grid_counts) {
  for (int64_t r = 0; r < rows; ++r) {
    const int64_t c = cell[r];
    if (c < 0) continue;
    const int64_t n = counts[r] < kk ? counts[r] : kk;
    const uint64_t* src = words + r * w;
    int32_t* dst = cells + c * capacity;
    for (int64_t j = 0; j < n; ++j) dst[j] = static_cast<int32_t>(src[j] & 0xFFFFFFFFu);
    grid_counts[c] += counts[r];
  }
}


namespace {

constexpr uint32_t kInvalid = 0xFFFFFFFFu;

inline float clipf(float x, float lo, float hi) {
  // jnp.minimum(jnp.maximum(x, lo), hi) on finite values
  const float m = x > lo ? x : lo;
  return m < hi ? m : hi;
}

// _exact.plane_hit of one light and box (case 5 of the exact test), operation for
// operation: the box's closest point on the light's plane lies within R of the centre.
bool plane_hit(const float c[3], const float n[3], float big_r, const float lo[3],
               const float hi[3]) {
  float a[3], b[3], d[3], inv[3];
  for (int i = 0; i < 3; ++i) {
    a[i] = lo[i] - c[i];
    b[i] = hi[i] - c[i];
    d[i] = clipf(0.0f, a[i], b[i]);
    inv[i] = n[i] != 0.0f ? 1.0f / n[i] : 0.0f;
  }
  auto g = [&](float t) {
    float e[3];
    for (int i = 0; i < 3; ++i) e[i] = clipf(t * n[i], a[i], b[i]);
    return n[0] * e[0] + n[1] * e[1] + n[2] * e[2];
  };
  float ta = 0.0f, ga = n[0] * d[0] + n[1] * d[1] + n[2] * d[2];
  float tb = INFINITY, gb = 0.0f;
  for (int i = 0; i < 3; ++i) {
    for (const float bound : {a[i], b[i]}) {
      float t = bound * inv[i];
      t = t > 0.0f ? t : 0.0f;
      const float gt = g(t);
      const bool neg = gt < 0.0f;
      if (neg && t > ta) {
        ta = t;
        ga = gt;
      }
      if (!neg && t < tb) {
        tb = t;
        gb = gt;
      }
    }
  }
  const bool feasible = std::isfinite(tb);
  float den = feasible ? gb - ga : 1.0f;
  den = den > 0.0f ? den : 1.0f;
  const float ts = ta + (-ga) * ((feasible ? tb : ta) - ta) / den;
  float e[3];
  for (int i = 0; i < 3; ++i) e[i] = clipf(ts * n[i], a[i], b[i]);
  const float d2p = e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
  return feasible && d2p <= big_r * big_r;
}

// XLA CPU computes with subnormal floats flushed to zero (inputs and results); the key
// pass does the same while it runs (the control register restored afterwards).
class FlushDenormals {
 public:
#if defined(__x86_64__) || defined(__i386__)
  FlushDenormals() : saved_(_mm_getcsr()) { _mm_setcsr(saved_ | 0x8040u); }  // FTZ | DAZ
  ~FlushDenormals() { _mm_setcsr(saved_); }

 private:
  unsigned saved_;
#elif defined(__aarch64__)
  FlushDenormals() {
    asm volatile("mrs %0, fpcr" : "=r"(saved_));
    asm volatile("msr fpcr, %0" : : "r"(saved_ | (uint64_t{1} << 24)));  // FZ
  }
  ~FlushDenormals() { asm volatile("msr fpcr, %0" : : "r"(saved_)); }

 private:
  uint64_t saved_;
#endif
};

}  // namespace

// The selection's key words of a batch of subtiles, computed as the seed builder's exact
// test and priority compute them (_exact.cell_keys with plane = box_in_ball | plane_hit,
// then _host_sort.sort_hi), bit for bit: every product rounded on its own (no
// contraction: -ffp-contract=off), the same order of additions and comparisons, IEEE
// division and square root. For subtile row s (linear index nodes[s] in the grid of
// subtiles of `sub` cells), its cell q and column j < w (light L = lid[s * ls + j], the
// null light where padded), words[(s * q3 + q) * w + j] = hi << 32 | L with hi the sort
// word of the cell's key, and counts[s * q3 + q] the candidates of the row. `p`: the 10
// light arrays of _lights.device_params (c0 c1 c2 n0 n1 n2 R w A r, each T + 1 floats);
// `lo`, `h`: the grid's corner and cell size; `res`: its cells per axis.
void vlmfit_grid_key_words(const float* const* p, const int32_t* lid, int64_t ls,
                           const int64_t* nodes, int64_t m, int64_t w, const float* lo,
                           const float* h, const int64_t* res, int64_t sub, uint64_t* words,
                           int32_t* counts) {
  const FlushDenormals flush;
  const int64_t q3 = sub * sub * sub;
  const int64_t sy = (res[1] + sub - 1) / sub, sz = (res[2] + sub - 1) / sub;
  const float pi = 3.14159265358979323846f;
  // the gathered parameters of one subtile's lights (10 rows of w floats), and per
  // column of a row whether its test needs plane_hit
  static thread_local std::vector<float> buf;
  static thread_local std::vector<uint16_t> need_buf;  // (not char: it would alias all)
  if (buf.size() < static_cast<size_t>(10 * w)) buf.resize(10 * w);
  if (need_buf.size() < static_cast<size_t>(w + 4)) need_buf.resize(w + 4);
  float* g[10];
  for (int k = 0; k < 10; ++k) g[k] = buf.data() + k * w;
  uint16_t* __restrict need = need_buf.data();
  std::fill(need + w, need + w + 4, uint16_t{0});  // the flag scan reads 4 at a time
  for (int64_t s = 0; s < m; ++s) {
    const int32_t* __restrict lrow = lid + s * ls;
    for (int64_t j = 0; j < w; ++j) {
      const int32_t l = lrow[j];
      for (int k = 0; k < 10; ++k) g[k][j] = p[k][l];
    }
    const float* __restrict gc0 = g[0];
    const float* __restrict gc1 = g[1];
    const float* __restrict gc2 = g[2];
    const float* __restrict gn0 = g[3];
    const float* __restrict gn1 = g[4];
    const float* __restrict gn2 = g[5];
    const float* __restrict gR = g[6];
    const float* __restrict gw = g[7];
    const float* __restrict gA = g[8];
    const float* __restrict gr = g[9];
    const int64_t node = nodes[s];
    const int64_t nx = node / (sy * sz), ny = (node / sz) % sy, nz = node % sz;
    for (int64_t q = 0; q < q3; ++q) {
      const int64_t ix = nx * sub + q / (sub * sub), iy = ny * sub + (q / sub) % sub,
                    iz = nz * sub + q % sub;
      uint64_t* __restrict o = words + (s * q3 + q) * w;
      if (ix >= res[0] || iy >= res[1] || iz >= res[2]) {
        for (int64_t j = 0; j < w; ++j)
          o[j] = (uint64_t{kInvalid} << 32) | static_cast<uint32_t>(lrow[j]);
        counts[s * q3 + q] = 0;
        continue;
      }
      // _exact.cell_boxes
      const float blo[3] = {lo[0] + static_cast<float>(ix) * h[0],
                            lo[1] + static_cast<float>(iy) * h[1],
                            lo[2] + static_cast<float>(iz) * h[2]};
      const float bhi[3] = {lo[0] + static_cast<float>(ix + 1) * h[0],
                            lo[1] + static_cast<float>(iy + 1) * h[1],
                            lo[2] + static_cast<float>(iz + 1) * h[2]};
      const float lo0 = blo[0], lo1 = blo[1], lo2 = blo[2];
      const float hi0 = bhi[0], hi1 = bhi[1], hi2 = bhi[2];
      int32_t cnt = 0;
      uint32_t any_need = 0;
      for (int64_t j = 0; j < w; ++j) {
        // _exact.cell_terms
        const float a0 = lo0 - gc0[j], a1 = lo1 - gc1[j], a2 = lo2 - gc2[j];
        const float b0 = hi0 - gc0[j], b1 = hi1 - gc1[j], b2 = hi2 - gc2[j];
        const float d0 = clipf(0.0f, a0, b0), d1 = clipf(0.0f, a1, b1),
                    d2 = clipf(0.0f, a2, b2);
        const float dd = d0 * d0 + d1 * d1 + d2 * d2;
        const float big_r = gR[j];
        const float rr = big_r * big_r;
        const uint32_t ball = (dd <= rr ? 1u : 0u) & (big_r >= 0.0f ? 1u : 0u);
        const float nn0 = gn0[j], nn1 = gn1[j], nn2 = gn2[j];
        const uint32_t front = (nn0 * d0 + nn1 * d1 + nn2 * d2) >= 0.0f ? 1u : 0u;
        const float u0 = nn0 * a0, v0 = nn0 * b0, u1 = nn1 * a1, v1 = nn1 * b1,
                    u2 = nn2 * a2, v2 = nn2 * b2;
        const float zmin =
            ((0.0f + (u0 < v0 ? u0 : v0)) + (u1 < v1 ? u1 : v1)) + (u2 < v2 ? u2 : v2);
        const float zmax =
            ((0.0f + (u0 > v0 ? u0 : v0)) + (u1 > v1 ? u1 : v1)) + (u2 > v2 ? u2 : v2);
        const uint32_t cross = zmax >= 0.0f ? 1u : 0u;
        // _exact.box_in_ball; where it fails, a crossing box whose closest point lies
        // behind the plane needs plane_hit (counted as a candidate here, decided below)
        const float f0 = (gc0[j] - lo0) > (hi0 - gc0[j]) ? (gc0[j] - lo0) : (hi0 - gc0[j]);
        const float f1 = (gc1[j] - lo1) > (hi1 - gc1[j]) ? (gc1[j] - lo1) : (hi1 - gc1[j]);
        const float f2 = (gc2[j] - lo2) > (hi2 - gc2[j]) ? (gc2[j] - lo2) : (hi2 - gc2[j]);
        const uint32_t in_ball = (f0 * f0 + f1 * f1 + f2 * f2) <= rr ? 1u : 0u;
        const uint32_t hit = ball & (front | cross);
        const uint32_t nd = ball & (front ^ 1u) & cross & (in_ball ^ 1u);
        // _exact.priority
        const float t = std::sqrt(dd) - gr[j];
        float sv = t > zmin ? t : zmin;
        sv = sv > 0.0f ? sv : 0.0f;
        const float ss = sv > 0.0f ? sv : 1.0f;
        float bound = gA[j] / (pi * ss * ss);
        float z = zmax / ss;
        z = z > 0.0f ? z : 0.0f;
        z = z < 1.0f ? z : 1.0f;
        bound = bound * z;
        const float ff = sv > 0.0f ? (bound < 1.0f ? bound : 1.0f) : 1.0f;
        const float key = gw[j] * ff;
        // _host_sort.sort_hi
        const float kp = key > 0.0f ? key : 0.0f;
        uint32_t bits;
        std::memcpy(&bits, &kp, 4);
        const uint32_t word =
            (hit & (key >= 0.0f ? 1u : 0u)) ? 0x7FFFFFFFu - bits : kInvalid;
        o[j] = (static_cast<uint64_t>(word) << 32) | static_cast<uint32_t>(lrow[j]);
        cnt += word != kInvalid;
        need[j] = static_cast<uint16_t>(nd);
        any_need |= nd;
      }
      if (any_need) {
        // the few columns that need plane_hit, 4 flags at a time
        for (int64_t j0 = 0; j0 < w; j0 += 4) {
          uint64_t flags;
          std::memcpy(&flags, need + j0, 8);
          while (flags) {
            const int64_t j = j0 + (__builtin_ctzll(flags) >> 4);
            flags &= flags - 1;
            const float c[3] = {gc0[j], gc1[j], gc2[j]}, nv[3] = {gn0[j], gn1[j], gn2[j]};
            if (!plane_hit(c, nv, gR[j], blo, bhi) && (o[j] >> 32) != kInvalid) {
              o[j] = (uint64_t{kInvalid} << 32) | static_cast<uint32_t>(lrow[j]);
              --cnt;
            }
          }
        }
      }
      counts[s * q3 + q] = cnt;
    }
  }
}

}  // extern "C"
