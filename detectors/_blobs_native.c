/* Compiled kernel of detectors.blobs: the whole of one frame's blob detection in one call.
 *
 * The method is the one detectors/blobs.py documents (its module docstring, steps 3 to 5) and
 * implements in numpy as the reference (`_detect_reference`); tests/detectors/test_blobs_native.py
 * checks the two against each other on random and rendered images.
 *
 *   quartiles_u8(image, h, w) -> (q25, q50)
 *       The 25th and 50th percentiles of the automatic threshold's sample of a uint8 frame.
 *   detect(image, h, w, depth, level, grow, kernel_g, kernel_g1, min_area, max_area, min_peak,
 *          min_circularity, drop_border, background) -> bytearray
 *       n x 4 float64 rows (u, v, area, peak), sorted by v, then u, area and peak.
 *
 * `image` is a C-contiguous buffer of h x w pixels: depth 0 uint8, 1 uint16, 2 float32. A pixel
 * belongs to a blob when its value is strictly above `level` (for an integer image the floor of
 * the threshold, for a float one the threshold rounded to float32, so that the comparison in
 * double is the image type's own). The kernels are (dy, dx) int32 pairs of the disks of radius
 * grow and grow + 1 (cv2.getStructuringElement's MORPH_ELLIPSE, from Python). The GIL is released
 * while a frame is processed.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define BLOCK_SHIFT 3
#define BLOCK (1 << BLOCK_SHIFT)
#define SAMPLE_STEP 8

typedef struct {
    const void *img;
    int depth;
    int h, w;
    int bw, bh;         /* blocks across, down */
    int32_t *slot;      /* per block: index of its label tile, -1 when no pixel of it is above */
    int32_t *blocks;    /* the blocks with a pixel above, in raster order: block index of each tile */
    int32_t n_on;
    int32_t *tiles;     /* 64 labels per tile, row-major inside the block */
    int32_t *parent;    /* union-find over provisional labels (then the final label of each) */
    int32_t n_labels, cap_labels;
} Frame;

typedef struct {
    int x0, y0, x1, y1;     /* bounding box, inclusive */
    int64_t area;
    double peak;
} Component;

static inline double pixel(const Frame *f, int x, int y)
{
    size_t i = (size_t)y * (size_t)f->w + (size_t)x;
    switch (f->depth) {
    case 0: return ((const uint8_t *)f->img)[i];
    case 1: return ((const uint16_t *)f->img)[i];
    default: return ((const float *)f->img)[i];
    }
}

static inline int32_t *label_ptr(const Frame *f, int x, int y)
{
    int32_t s = f->slot[(size_t)(y >> BLOCK_SHIFT) * (size_t)f->bw + (size_t)(x >> BLOCK_SHIFT)];
    return s < 0 ? NULL : f->tiles + (size_t)s * (BLOCK * BLOCK) + (size_t)(((y & (BLOCK - 1)) << BLOCK_SHIFT) | (x & (BLOCK - 1)));
}

static inline int32_t label_at(const Frame *f, int x, int y)
{
    if (x < 0 || y < 0 || x >= f->w || y >= f->h)
        return 0;
    int32_t *p = label_ptr(f, x, y);
    return p ? *p : 0;
}

static inline int32_t find_root(int32_t *parent, int32_t a)
{
    while (parent[a] != a) {
        parent[a] = parent[parent[a]];
        a = parent[a];
    }
    return a;
}

/* Unites the sets of labels a and b; returns the root of the union, the smaller of the two. */
static inline int32_t unite(int32_t *parent, int32_t a, int32_t b)
{
    int32_t ra = find_root(parent, a), rb = find_root(parent, b);
    if (ra == rb)
        return ra;
    if (ra < rb) {
        parent[rb] = ra;
        return ra;
    }
    parent[ra] = rb;
    return rb;
}

/* The blocks holding a pixel above the level: the maximum of every 8 rows, then whether any of
 * each 8 columns of that is above the level (8 such bytes read as one word). Fills f->slot and
 * f->blocks (the blocks' indices in raster order, f->n_on of them). Returns 0, or -1 when out of
 * memory. */
#define BLOCK_MAP(T, LEVEL_T)                                                                    \
    do {                                                                                         \
        const T *img = (const T *)f->img;                                                        \
        T *acc = (T *)malloc((size_t)f->w * sizeof(T));                                          \
        uint8_t *hit = (uint8_t *)calloc((size_t)f->bw * BLOCK, 1);                              \
        if (!acc || !hit) {                                                                      \
            free(acc);                                                                           \
            free(hit);                                                                           \
            return -1;                                                                           \
        }                                                                                        \
        f->n_on = 0;                                                                             \
        for (int by = 0; by < f->bh; by++) {                                                     \
            int y0 = by * BLOCK, y1 = y0 + BLOCK < f->h ? y0 + BLOCK : f->h;                     \
            memcpy(acc, img + (size_t)y0 * f->w, (size_t)f->w * sizeof(T));                      \
            for (int y = y0 + 1; y < y1; y++) {                                                  \
                const T *row = img + (size_t)y * f->w;                                           \
                for (int x = 0; x < f->w; x++)                                                   \
                    acc[x] = row[x] > acc[x] ? row[x] : acc[x];                                  \
            }                                                                                    \
            for (int x = 0; x < f->w; x++)                                                       \
                hit[x] = (LEVEL_T)acc[x] > level;                                                \
            for (int bx = 0; bx < f->bw; bx++) {                                                 \
                uint64_t word;                                                                   \
                memcpy(&word, hit + (size_t)bx * BLOCK, sizeof word);                            \
                int32_t b = by * f->bw + bx;                                                     \
                if (word) {                                                                      \
                    f->slot[b] = f->n_on;                                                        \
                    f->blocks[f->n_on++] = b;                                                    \
                } else                                                                           \
                    f->slot[b] = -1;                                                             \
            }                                                                                    \
        }                                                                                        \
        free(acc);                                                                               \
        free(hit);                                                                               \
    } while (0)

static int block_map_u8(Frame *f, int level) { BLOCK_MAP(uint8_t, int); return 0; }
static int block_map_u16(Frame *f, int level) { BLOCK_MAP(uint16_t, int); return 0; }
static int block_map_f32(Frame *f, double level) { BLOCK_MAP(float, double); return 0; }

static int new_label(Frame *f)
{
    if (f->n_labels + 1 >= f->cap_labels) {
        if (f->cap_labels > INT32_MAX / 2)
            return -1;
        int32_t cap = f->cap_labels * 2;
        int32_t *p = (int32_t *)realloc(f->parent, (size_t)cap * sizeof(int32_t));
        if (!p)
            return -1;
        f->parent = p;
        f->cap_labels = cap;
    }
    f->n_labels++;
    f->parent[f->n_labels] = f->n_labels;
    return f->n_labels;
}

/* 8-connected components of the pixels above the level, visited in raster order inside the
 * blocks that hold any; labels numbered by their first pixel in raster order. Returns the number
 * of components, or -1 when out of memory. */
static int label_components(Frame *f, double level)
{
    for (int32_t first = 0, end; first < f->n_on; first = end) { /* the on blocks of one block row */
        int by = f->blocks[first] / f->bw;
        for (end = first + 1; end < f->n_on && f->blocks[end] / f->bw == by; end++)
            ;
        int y0 = by * BLOCK, y1 = y0 + BLOCK < f->h ? y0 + BLOCK : f->h;
        for (int y = y0; y < y1; y++) {
            for (int32_t k = first; k < end; k++) {
                int x0 = (f->blocks[k] % f->bw) * BLOCK, x1 = x0 + BLOCK < f->w ? x0 + BLOCK : f->w;
                for (int x = x0; x < x1; x++) {
                    if (!(pixel(f, x, y) > level))
                        continue;
                    /* N joins W, NW and NE already (each was united with it when the later
                     * of the two was visited); without N, only NE and W or NW need uniting */
                    int32_t l = label_at(f, x, y - 1);
                    if (!l) {
                        int32_t ne = label_at(f, x + 1, y - 1), left = label_at(f, x - 1, y);
                        if (!left)
                            left = label_at(f, x - 1, y - 1);
                        l = ne && left ? unite(f->parent, ne, left) : ne ? ne : left;
                    }
                    if (!l && (l = new_label(f)) < 0)
                        return -1;
                    *label_ptr(f, x, y) = l;
                }
            }
        }
    }
    /* final numbers: a root is its set's smallest label, so numbering roots in order numbers the
     * components by their first pixel */
    for (int32_t i = 1; i <= f->n_labels; i++)
        f->parent[i] = find_root(f->parent, i);
    int32_t n = 0; /* -(final number) while numbering, so that a root is told from a number */
    for (int32_t i = 1; i <= f->n_labels; i++)
        f->parent[i] = f->parent[i] == i ? -(++n) : f->parent[f->parent[i]];
    for (int32_t i = 1; i <= f->n_labels; i++)
        f->parent[i] = -f->parent[i];
    return (int)n;
}

/* The tiles' provisional labels replaced by the final ones (f->parent after label_components),
 * and each component's area, bounding box and peak. */
static void finish_labels(Frame *f, Component *comps)
{
    for (int32_t t = 0; t < f->n_on; t++) {
        int bx = f->blocks[t] % f->bw, by = f->blocks[t] / f->bw;
        int32_t *tile = f->tiles + (size_t)t * (BLOCK * BLOCK);
        for (int k = 0; k < BLOCK * BLOCK; k++) {
            if (!tile[k])
                continue;
            int x = bx * BLOCK + (k & (BLOCK - 1)), y = by * BLOCK + (k >> BLOCK_SHIFT);
            int32_t l = f->parent[tile[k]];
            tile[k] = l;
            Component *c = comps + (l - 1);
            double v = pixel(f, x, y);
            if (c->area == 0) {
                c->x0 = c->x1 = x;
                c->y0 = c->y1 = y;
                c->peak = v;
            } else {
                if (x < c->x0) c->x0 = x;
                if (x > c->x1) c->x1 = x;
                if (y < c->y0) c->y0 = y;
                if (y > c->y1) c->y1 = y;
                if (v > c->peak) c->peak = v;
            }
            c->area++;
        }
    }
}

typedef struct {
    const int32_t *k_g, *k_g1;  /* (dy, dx) pairs */
    int n_g, n_g1, grow;
    double min_area, max_area, min_peak, min_circularity, background;
    int drop_border;
} Settings;

/* Step 5: the centre of component `j` (1-based), or 0 when a filter drops it. `flags` holds at
 * least the box's pixels. Bits: 1 within grow of the blob (its region), 2 within grow + 1 of
 * another component, 4 another component's pixel. */
static int measure(const Frame *f, const Component *c, int32_t j, const Settings *s, uint8_t *flags, double *row)
{
    int pad = s->grow + 2, ext = s->grow + 1;
    int bx0 = c->x0 - pad > 0 ? c->x0 - pad : 0, by0 = c->y0 - pad > 0 ? c->y0 - pad : 0;
    int bx1 = c->x1 + pad < f->w - 1 ? c->x1 + pad : f->w - 1, by1 = c->y1 + pad < f->h - 1 ? c->y1 + pad : f->h - 1;
    int bw = bx1 - bx0 + 1, bh = by1 - by0 + 1;
    memset(flags, 0, (size_t)bw * bh);
    for (int y = c->y0; y <= c->y1; y++)
        for (int x = c->x0; x <= c->x1; x++) {
            if (label_at(f, x, y) != j)
                continue;
            for (int k = 0; k < s->n_g; k++) { /* dilation: q is in it when q + offset is the blob's */
                int qy = y - s->k_g[2 * k], qx = x - s->k_g[2 * k + 1];
                if (qx >= bx0 && qx <= bx1 && qy >= by0 && qy <= by1)
                    flags[(size_t)(qy - by0) * bw + (qx - bx0)] |= 1;
            }
        }
    int ex0 = bx0 - ext > 0 ? bx0 - ext : 0, ey0 = by0 - ext > 0 ? by0 - ext : 0;
    int ex1 = bx1 + ext < f->w - 1 ? bx1 + ext : f->w - 1, ey1 = by1 + ext < f->h - 1 ? by1 + ext : f->h - 1;
    for (int y = ey0; y <= ey1; y++)
        for (int x = ex0; x <= ex1; x++) {
            int32_t l = label_at(f, x, y);
            if (!l || l == j)
                continue;
            if (x >= bx0 && x <= bx1 && y >= by0 && y <= by1)
                flags[(size_t)(y - by0) * bw + (x - bx0)] |= 4;
            for (int k = 0; k < s->n_g1; k++) {
                int qy = y - s->k_g1[2 * k], qx = x - s->k_g1[2 * k + 1];
                if (qx >= bx0 && qx <= bx1 && qy >= by0 && qy <= by1)
                    flags[(size_t)(qy - by0) * bw + (qx - bx0)] |= 2;
            }
        }
    /* sums of grey and 1 over the region times 1, x, y, x^2, xy, y^2 (from the box's corner),
     * and of grey and 1 over the background; exact for integer images */
    double g0 = 0, gx = 0, gy = 0, gxx = 0, gxy = 0, gyy = 0;
    double o0 = 0, ox = 0, oy = 0, oxx = 0, oxy = 0, oyy = 0;
    double g_far = 0, n_far = 0;
    for (int y = 0; y < bh; y++) {
        const uint8_t *fl = flags + (size_t)y * bw;
        double yd = y;
        for (int x = 0; x < bw; x++) {
            uint8_t b = fl[x];
            if ((b & 1) && !(b & 4)) {
                double v = pixel(f, bx0 + x, by0 + y), xd = x;
                g0 += v; gx += v * xd; gy += v * yd; gxx += v * xd * xd; gxy += v * xd * yd; gyy += v * yd * yd;
                o0 += 1; ox += xd; oy += yd; oxx += xd * xd; oxy += xd * yd; oyy += yd * yd;
            } else if (!(b & 3)) {
                g_far += pixel(f, bx0 + x, by0 + y);
                n_far += 1;
            }
        }
    }
    double bg = n_far > 0 ? g_far / n_far : s->background;
    double m00 = g0 - bg * o0;
    if (!(m00 > 0))
        return 0;
    double xc = (gx - bg * ox) / m00, yc = (gy - bg * oy) / m00;
    double va = (gxx - bg * oxx) / m00 - xc * xc;
    double vb = (gxy - bg * oxy) / m00 - xc * yc;
    double vc = (gyy - bg * oyy) / m00 - yc * yc;
    double half_diff = sqrt(0.25 * (va - vc) * (va - vc) + vb * vb);
    double mean = 0.5 * (va + vc) + 1.0 / 12.0;
    double major = mean + half_diff;
    double minor = mean - half_diff > 0 ? mean - half_diff : 0.0;
    double circ = major > 0.0 ? sqrt(minor / major) : 0.0;
    if (circ < s->min_circularity)
        return 0;
    row[0] = xc + bx0;
    row[1] = yc + by0;
    row[2] = (double)c->area;
    row[3] = c->peak;
    return 1;
}

/* Rows by v, then u, area and peak (concentric blobs, a ring and its centre, share v and u). */
static int compare_rows(const void *a, const void *b)
{
    const double *p = (const double *)a, *q = (const double *)b;
    static const int order[4] = {1, 0, 2, 3};
    for (int k = 0; k < 4; k++)
        if (p[order[k]] != q[order[k]])
            return p[order[k]] < q[order[k]] ? -1 : 1;
    return 0;
}

/* The whole frame: returns the number of rows written to *out (malloc'ed), or -1 when out of
 * memory. */
static Py_ssize_t detect_frame(Frame *f, double level, const Settings *s, double **out)
{
    Py_ssize_t n_out = -1;
    size_t n_blocks = (size_t)f->bh * f->bw;
    Component *comps = NULL;
    uint8_t *flags = NULL;
    double *rows = NULL;
    *out = NULL;
    f->tiles = NULL;
    f->cap_labels = 256;
    f->n_labels = 0;
    f->parent = (int32_t *)malloc((size_t)f->cap_labels * sizeof(int32_t));
    f->slot = (int32_t *)malloc(n_blocks * sizeof(int32_t));
    f->blocks = (int32_t *)malloc(n_blocks * sizeof(int32_t));
    if (!f->parent || !f->slot || !f->blocks)
        goto done;
    int r;
    if (f->depth == 0)
        r = block_map_u8(f, level < 0 ? -1 : level >= 255 ? 255 : (int)level);
    else if (f->depth == 1)
        r = block_map_u16(f, level < 0 ? -1 : level >= 65535 ? 65535 : (int)level);
    else
        r = block_map_f32(f, level);
    if (r < 0)
        goto done;
    if (f->n_on == 0) {
        n_out = 0;
        goto done;
    }
    f->tiles = (int32_t *)calloc((size_t)f->n_on * (BLOCK * BLOCK), sizeof(int32_t));
    if (!f->tiles)
        goto done;
    int n_comps = label_components(f, level);
    if (n_comps < 0)
        goto done;
    comps = (Component *)calloc((size_t)n_comps + 1, sizeof(Component));
    if (!comps)
        goto done;
    finish_labels(f, comps);
    int pad = s->grow + 2;
    size_t flags_cap = 0, n_rows = 0;
    for (int j = 0; j < n_comps; j++) {
        const Component *c = comps + j;
        double area = (double)c->area;
        if (!(s->min_area <= area && area <= s->max_area) || c->peak < s->min_peak)
            continue;
        if (s->drop_border && (c->x0 == 0 || c->y0 == 0 || c->x1 == f->w - 1 || c->y1 == f->h - 1))
            continue;
        size_t need = (size_t)(c->x1 - c->x0 + 1 + 2 * pad) * (size_t)(c->y1 - c->y0 + 1 + 2 * pad);
        if (need > flags_cap) {
            free(flags);
            flags_cap = need;
            flags = (uint8_t *)malloc(flags_cap);
            if (!flags)
                goto done;
        }
        if (!rows) {
            rows = (double *)malloc((size_t)(n_comps) * 4 * sizeof(double));
            if (!rows)
                goto done;
        }
        n_rows += (size_t)measure(f, c, j + 1, s, flags, rows + 4 * n_rows);
    }
    if (n_rows > 1)
        qsort(rows, n_rows, 4 * sizeof(double), compare_rows);
    *out = rows;
    rows = NULL;
    n_out = (Py_ssize_t)n_rows;
done:
    free(comps);
    free(flags);
    free(rows);
    free(f->slot);
    free(f->blocks);
    free(f->tiles);
    free(f->parent);
    return n_out;
}

static int check_image(Py_buffer *buf, int h, int w, int depth)
{
    static const Py_ssize_t sizes[3] = {1, 2, 4};
    if (h <= 0 || w <= 0 || depth < 0 || depth > 2) {
        PyErr_Format(PyExc_ValueError, "image of %d x %d pixels, depth %d: need h, w > 0 and depth 0, 1 or 2", h, w,
                     depth);
        return -1;
    }
    if (buf->len != (Py_ssize_t)h * w * sizes[depth]) {
        PyErr_Format(PyExc_ValueError, "image buffer holds %zd bytes, %d x %d pixels of depth %d need %zd", buf->len,
                     h, w, depth, (Py_ssize_t)h * w * sizes[depth]);
        return -1;
    }
    return 0;
}

static PyObject *py_quartiles_u8(PyObject *self, PyObject *args)
{
    (void)self;
    Py_buffer buf;
    int h, w;
    if (!PyArg_ParseTuple(args, "y*ii", &buf, &h, &w))
        return NULL;
    if (check_image(&buf, h, w, 0) < 0) {
        PyBuffer_Release(&buf);
        return NULL;
    }
    const uint8_t *img = (const uint8_t *)buf.buf;
    int64_t hist[256] = {0};
    int step = (((h + SAMPLE_STEP - 1) / SAMPLE_STEP) * ((w + SAMPLE_STEP - 1) / SAMPLE_STEP) < 16) ? 1 : SAMPLE_STEP;
    for (int y = 0; y < h; y += step)
        for (int x = 0; x < w; x += step)
            hist[img[(size_t)y * w + x]]++;
    PyBuffer_Release(&buf);
    double cdf[257];
    cdf[0] = 0;
    for (int k = 0; k < 256; k++)
        cdf[k + 1] = cdf[k] + (double)hist[k];
    double q[2], fractions[2] = {0.25, 0.5};
    for (int i = 0; i < 2; i++) {
        double target = fractions[i] * cdf[256];
        int k = 0; /* the last k with cdf[k] <= target */
        while (k < 255 && cdf[k + 1] <= target)
            k++;
        q[i] = k - 0.5 + (target - cdf[k]) / (cdf[k + 1] - cdf[k]);
    }
    return Py_BuildValue("(dd)", q[0], q[1]);
}

static PyObject *py_detect(PyObject *self, PyObject *args)
{
    (void)self;
    Py_buffer buf, kg, kg1;
    int h, w, depth, drop_border;
    double level;
    Settings s;
    if (!PyArg_ParseTuple(args, "y*iiidiy*y*ddddpd", &buf, &h, &w, &depth, &level, &s.grow, &kg, &kg1, &s.min_area,
                          &s.max_area, &s.min_peak, &s.min_circularity, &drop_border, &s.background))
        return NULL;
    PyObject *result = NULL;
    if (check_image(&buf, h, w, depth) < 0)
        goto done;
    if (s.grow < 0 || s.grow > 1000) {
        PyErr_Format(PyExc_ValueError, "grow = %d: must be in [0, 1000]", s.grow);
        goto done;
    }
    if (kg.len % 8 || kg1.len % 8 || kg.len == 0 || kg1.len == 0) {
        PyErr_SetString(PyExc_ValueError, "kernels must be non-empty int32 (dy, dx) pairs");
        goto done;
    }
    s.k_g = (const int32_t *)kg.buf;
    s.k_g1 = (const int32_t *)kg1.buf;
    s.n_g = (int)(kg.len / 8);
    s.n_g1 = (int)(kg1.len / 8);
    for (int k = 0; k < 2 * s.n_g; k++) /* the box (grow + 2 around the blob) must hold the grown region */
        if (abs(s.k_g[k]) > s.grow) {
            PyErr_Format(PyExc_ValueError, "kernel_g reaches %d px, more than grow = %d", abs(s.k_g[k]), s.grow);
            goto done;
        }
    for (int k = 0; k < 2 * s.n_g1; k++)
        if (abs(s.k_g1[k]) > s.grow + 1) {
            PyErr_Format(PyExc_ValueError, "kernel_g1 reaches %d px, more than grow + 1 = %d", abs(s.k_g1[k]), s.grow + 1);
            goto done;
        }
    s.drop_border = drop_border;
    Frame f = {buf.buf, depth, h, w, (w + BLOCK - 1) / BLOCK, (h + BLOCK - 1) / BLOCK, NULL, NULL, 0, NULL, NULL, 0, 0};
    double *rows = NULL;
    Py_ssize_t n;
    Py_BEGIN_ALLOW_THREADS
    n = detect_frame(&f, level, &s, &rows);
    Py_END_ALLOW_THREADS
    if (n < 0) {
        PyErr_NoMemory();
        goto done;
    }
    result = PyByteArray_FromStringAndSize((const char *)rows, (Py_ssize_t)(n * 4 * sizeof(double)));
    free(rows);
done:
    PyBuffer_Release(&buf);
    PyBuffer_Release(&kg);
    PyBuffer_Release(&kg1);
    return result;
}

static PyMethodDef methods[] = {
    {"quartiles_u8", py_quartiles_u8, METH_VARARGS, "25th and 50th percentiles of a uint8 frame's threshold sample."},
    {"detect", py_detect, METH_VARARGS, "Blobs of one frame as n x 4 float64 rows (u, v, area, peak)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_blobs_native", "Compiled kernel of detectors.blobs.", -1,
                                    methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__blobs_native(void) { return PyModule_Create(&module); }
