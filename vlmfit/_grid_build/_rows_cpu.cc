// The grid builder's host row passes around numpy's row sort (vlmfit/_grid_build/_host_sort.py),
// called through ctypes (_rows_native.py). Plain loops: the compiler vectorises them.
#include <cstdint>

extern "C" {

// Sort words of `rows` rows of `w` columns: words[r * w + j] = hi[r * hs + j] << 32 |
// lid[(r / q) * ls + j] (the row's key word, then its light: rows come in groups of `q`
// cells sharing one row of lights), and counts[r] = the row's words with hi != INVALID.
void vlmfit_grid_fill_words(const uint32_t* hi, int64_t hs, const uint32_t* lid, int64_t ls,
                            int64_t rows, int64_t q, int64_t w, uint64_t* words,
                            int32_t* counts) {
  for (int64_t r = 0; r < rows; ++r) {
    const uint32_t* h = hi + r * hs;
    const uint32_t* l = lid + (r / q) * ls;
    uint64_t* o = words + r * w;
    int32_t c = 0;
    for (int64_t j = 0; j < w; ++j) {
      const uint32_t x = h[j];
      o[j] = (static_cast<uint64_t>(x) << 32) | l[j];
      c += x != 0xFFFFFFFFu;
    }
    counts[r] = c;
  }
}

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

}  // extern "C"
