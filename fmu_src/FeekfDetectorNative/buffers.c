/* The native detector's arrays for the plumbing's reset (fmu.h, FMU_HAS_BUFFERS): a closing's
 * buffers, the signature statistics and the threshold curves fill FEEKF_MAX_SAMPLES indices of
 * which a closing uses its first few thousand, each below its counter (buf_len, sig_len,
 * thr_len). Every writer keeps the entries at or past the counter zero: buffer_sample zeroes an
 * index before it raises buf_len past it, merge_closing and the signature loader write below
 * the sig_len they set (a refused file's arrays are cleared, signature_file.c), and
 * compute_thresholds writes below the thr_len it sets. */
#include <stddef.h>

#include "fmu.h"

/* `count` entries of `size` bytes, the count clamped to the array's `capacity`. */
static size_t used(int64_t count, size_t size, size_t capacity) {
    const size_t n = count < 0 ? 0 : (size_t)count;
    return (n < capacity ? n : capacity) * size;
}

#define ROWS(field, count)                                                                    \
    (FmuBuffer){offsetof(ModelData, field), sizeof m->field[0],                               \
                sizeof m->field / sizeof m->field[0],                                         \
                used(count, sizeof m->field[0][0], sizeof m->field[0] / sizeof m->field[0][0])}
#define ROW(field, count)                                                                     \
    (FmuBuffer){offsetof(ModelData, field), sizeof m->field, 1,                               \
                used(count, sizeof m->field[0], sizeof m->field / sizeof m->field[0])}

/* The rows of the arrays `first` to `last` (contiguous in ModelData, of one row type). */
#define SPAN(first, last, count)                                                              \
    (FmuBuffer){offsetof(ModelData, first), sizeof m->first[0],                               \
                (offsetof(ModelData, last) + sizeof m->last - offsetof(ModelData, first)) /   \
                    sizeof m->first[0],                                                       \
                used(count, sizeof m->first[0][0], sizeof m->first[0] / sizeof m->first[0][0])}

size_t model_buffers(const ModelData *m, FmuBuffer *out) {
    size_t n = 0;
    out[n++] = SPAN(sig_W, mean_use, m->sig_len); /* learned, commissioned, mean in use */
    out[n++] = SPAN(thr, band_com, m->thr_len);
    out[n++] = ROWS(pinned, m->thr_len);
    out[n++] = ROW(buf_n, m->buf_len);
    out[n++] = ROWS(buf, m->buf_len);
    out[n++] = ROWS(buf_M2, m->buf_len);
    out[n++] = ROWS(buf_watched, m->buf_len);
    return n;
}
