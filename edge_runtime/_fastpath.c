/* edge_runtime._fastpath: the loop's per-frame work around inference, compiled.
 *
 * Five kernels (the coarse search also in batches, and a frame's whole coarse pass), each the compiled twin
 * of a numpy/OpenCV reference that stays in the Python modules (and is what the tests compare against,
 * tests/edge_runtime/test_fastpath.py):
 *
 *   planes(src, blob, top, left)
 *       an (h, w, 3) uint8 BGR image (the letterbox's resized frame) into the image part of a (1, 3, H, W)
 *       float32 RGB blob, scaled to 0..1: one pass. Reference: letterbox.BlobWriter's cv2.split +
 *       np.multiply per plane (the resize stays cv2.resize's in both).
 *   nms(raw, conf_thres, iou_thres, max_nms, max_det, agnostic, out) -> (kept, candidates, cut_nms, cut_det)
 *       yolov5 decode (obj > conf, score = obj * best class, xywh -> xyxy) and greedy NMS (torchvision's rule)
 *       of one image's (N, 5+nc) predictions into out (max_det, 6). Reference: nms._one_image.
 *   coarse(left, right, x0, y0, x1, y1, s, dmin, dmax) -> (d_px, ncc, runner_up)
 *       the coarse stereo search of one box (level px, scale s): both eyes made grey and box-averaged by s,
 *       then the normalized cross-correlation (cv2.TM_CCOEFF_NORMED) of the template along the right eye's
 *       rows over the disparities dmax .. dmin, its best peak (parabolic sub-sample, returned in full-res
 *       px) and the best other local peak. Reference: locate._coarse_scores. coarse_many(searches) runs a
 *       frame's searches in one call; coarse_plan(boxes, ...) makes their arguments (which boxes are
 *       searched, at which level, over which disparities: Locator._coarse_region and _coarse_call).
 *       coarse_frame(boxes, left, right, ...) is a frame's whole coarse pass on full-resolution eyes: plan,
 *       searches, scores and flat face centres in camera and world metres (Locator._coarse_boxes, then
 *       _located_flat), to the bit.
 *   to_source(boxes, pad_x, pad_y, gain_x, gain_y, w, h, clip)
 *       boxes from model-input px back to the source image's, in place, in float32 as numpy does it.
 *       Reference: letterbox.Letterbox.boxes_to_source.
 *   relations(dets, max_covered, min_overlap, covered, blocked)
 *       how a frame's boxes lie to each other: the share of each inside more confident ones, and whether
 *       another (not mostly covered) box lies above it in its column. Reference: plan.covered_by_better and
 *       plan.column_blocked (plan.box_relations calls one or the other).
 *
 * Arguments are anything with the buffer protocol (numpy arrays); images may have any row stride (a view of
 * one half of a side-by-side frame) but their pixels must be packed (pixel stride 3, channel stride 1).
 * Every bad argument raises ValueError/TypeError naming it (an int beyond Py_ssize_t: OverflowError, from the
 * argument parser); range checks compare, never add or multiply, so no argument can overflow past them.
 * No numpy C API: only Python.h is needed to build.
 * The hot loops are compiled twice (AVX2 and the x86-64 baseline) and picked at load time where GCC's
 * target_clones is available: on the EPYC box the AVX2 clone runs the coarse search in a sixth of the
 * baseline's time. (A clone for "arch=haswell" is never picked on that AMD part: its resolver asks for the
 * CPU model, not the feature.)
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#if defined(__GNUC__) && !defined(__clang__) && (defined(__x86_64__) || defined(__i386__)) && defined(__linux__)
#define HOT __attribute__((target_clones("avx2", "default")))
#else
#define HOT
#endif

#define MAX_WH 7680.0f /* nms.MAX_WH: class offset in px */

typedef float v8 __attribute__((vector_size(32))); /* GCC/clang vectors: one AVX register, or two SSE ones */
#define CHUNK 40                                  /* offsets per register block of the NCC search */
#define PADDED(n) (((n) + CHUNK - 1) / CHUNK * CHUNK)

/* ---- arguments --------------------------------------------------------------------------------------- */

typedef struct {
    const unsigned char *data;
    Py_ssize_t h, w, row; /* row stride in bytes */
} Image;

static int get_image(PyObject *obj, Py_buffer *view, Image *img, const char *name)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_RECORDS_RO) < 0) {
        PyErr_Format(PyExc_TypeError, "%s must be an (H, W, 3) uint8 array", name);
        return -1;
    }
    if (view->ndim != 3 || view->shape[2] != 3 || view->itemsize != 1 ||
        (view->format && strcmp(view->format, "B") != 0)) {
        PyErr_Format(PyExc_ValueError, "%s must be an (H, W, 3) uint8 array", name);
        PyBuffer_Release(view);
        return -1;
    }
    if (view->strides[2] != 1 || view->strides[1] != 3 || view->strides[0] < 3 * view->shape[1]) {
        PyErr_Format(PyExc_ValueError, "%s must have packed BGR pixels (strides (row, 3, 1))", name);
        PyBuffer_Release(view);
        return -1;
    }
    img->data = (const unsigned char *)view->buf;
    img->h = view->shape[0];
    img->w = view->shape[1];
    img->row = view->strides[0];
    return 0;
}

static int get_floats(PyObject *obj, Py_buffer *view, int writable, int ndim, const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous%s float32 array", name, writable ? " writable" : "");
        return -1;
    }
    if (view->ndim != ndim || view->itemsize != 4 || (view->format && strcmp(view->format, "f") != 0)) {
        PyErr_Format(PyExc_ValueError, "%s must be a %d-d float32 array", name, ndim);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static int get_floats_d(PyObject *obj, Py_buffer *view, int writable, const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous%s float64 array", name, writable ? " writable" : "");
        return -1;
    }
    if (view->itemsize != 8 || (view->format && strcmp(view->format, "d") != 0)) {
        PyErr_Format(PyExc_ValueError, "%s must be a float64 array", name);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* ---- letterbox ----------------------------------------------------------------------------------------- */

HOT static void planes_rows(const Image *src, float *restrict blob, Py_ssize_t bh, Py_ssize_t bw, Py_ssize_t top,
                            Py_ssize_t left)
{
    const float inv = (float)(1.0 / 255.0); /* np.float32(1 / 255), so the product is the reference's, bit for bit */
    Py_ssize_t plane = bh * bw;
    for (Py_ssize_t y = 0; y < src->h; y++) {
        const unsigned char *restrict p = src->data + y * src->row;
        float *restrict R = blob + (top + y) * bw + left, *restrict G = R + plane, *restrict B = G + plane;
        for (Py_ssize_t x = 0; x < src->w; x++) { /* stride-3 loads: the compiler deinterleaves them */
            B[x] = (float)p[3 * x] * inv;
            G[x] = (float)p[3 * x + 1] * inv;
            R[x] = (float)p[3 * x + 2] * inv;
        }
    }
}

static PyObject *fp_planes(PyObject *self, PyObject *args)
{
    PyObject *src_obj, *blob_obj;
    Py_ssize_t top, left;
    if (!PyArg_ParseTuple(args, "OOnn:planes", &src_obj, &blob_obj, &top, &left))
        return NULL;
    Py_buffer sv, bv;
    Image src;
    if (get_image(src_obj, &sv, &src, "src") < 0)
        return NULL;
    if (get_floats(blob_obj, &bv, 1, 4, "blob") < 0) {
        PyBuffer_Release(&sv);
        return NULL;
    }
    PyObject *result = NULL;
    Py_ssize_t bh = bv.shape[2], bw = bv.shape[3];
    if (bv.shape[0] != 1 || bv.shape[1] != 3)
        PyErr_SetString(PyExc_ValueError, "blob must be (1, 3, H, W)");
    else if (top < 0 || left < 0 || top > bh - src.h || left > bw - src.w) /* no sum that could overflow */
        PyErr_Format(PyExc_ValueError, "a %zdx%zd image at (top %zd, left %zd) does not fit the %zdx%zd blob",
                     src.h, src.w, top, left, bh, bw);
    else {
        Py_BEGIN_ALLOW_THREADS
        planes_rows(&src, (float *)bv.buf, bh, bw, top, left);
        Py_END_ALLOW_THREADS
        result = Py_NewRef(Py_None);
    }
    PyBuffer_Release(&sv);
    PyBuffer_Release(&bv);
    return result;
}

/* ---- nms ----------------------------------------------------------------------------------------------- */

typedef struct {
    float x1, y1, x2, y2, conf, cls;
    Py_ssize_t index; /* row in raw: the tie-break that makes the sort stable */
    /* The corners with the class offset, in double from float32, as nms_boxes hands them to
     * cv2.dnn.NMSBoxes; the area, and whether the box is solid (an empty or NaN box has an undefined IoU:
     * it suppresses nothing and nothing suppresses it). Set once per candidate, read by every pair. */
    double ox1, oy1, ox2, oy2, area;
    int solid;
} Cand;

static int by_score(const void *pa, const void *pb)
{
    const Cand *a = pa, *b = pb;
    if (a->conf > b->conf)
        return -1;
    if (a->conf < b->conf)
        return 1;
    return (a->index > b->index) - (a->index < b->index);
}

static PyObject *fp_nms(PyObject *self, PyObject *args)
{
    PyObject *raw_obj, *out_obj;
    double conf_d, iou_d;
    Py_ssize_t max_nms, max_det;
    int agnostic;
    if (!PyArg_ParseTuple(args, "OddnnpO:nms", &raw_obj, &conf_d, &iou_d, &max_nms, &max_det, &agnostic, &out_obj))
        return NULL;
    Py_buffer rv, ov;
    if (get_floats(raw_obj, &rv, 0, 2, "raw") < 0)
        return NULL;
    if (get_floats(out_obj, &ov, 1, 2, "out") < 0) {
        PyBuffer_Release(&rv);
        return NULL;
    }
    PyObject *result = NULL;
    Cand *cand = NULL;
    char *gone = NULL;
    Py_ssize_t n = rv.shape[0], k = rv.shape[1], nc = k - 5;
    if (nc < 1) {
        PyErr_Format(PyExc_ValueError, "raw must be (N, 5+nc) with nc >= 1, got %zd columns", k);
        goto done;
    }
    if (ov.shape[1] != 6 || ov.shape[0] < max_det || max_det < 0 || max_nms < 0) {
        PyErr_Format(PyExc_ValueError, "out must be (>= max_det, 6) with max_det, max_nms >= 0 (out %zdx%zd, "
                     "max_det %zd)", ov.shape[0], ov.shape[1], max_det);
        goto done;
    }
    /* numpy compares float32 predictions with a Python float in float32 (NEP 50), so does this. */
    const float conf_thres = (float)conf_d;
    const float *raw = (const float *)rv.buf;
    float *out = (float *)ov.buf;
    Py_ssize_t m = 0, kept = 0;
    int cut_nms = 0, cut_det = 0;
    for (Py_ssize_t i = 0; i < n; i++)
        m += raw[i * k + 4] > conf_thres;
    cand = PyMem_Malloc((m ? m : 1) * sizeof(Cand));
    gone = PyMem_Calloc(m ? m : 1, 1);
    if (!cand || !gone) {
        PyErr_NoMemory();
        goto done;
    }
    m = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        const float *p = raw + i * k;
        float obj = p[4];
        if (!(obj > conf_thres))
            continue;
        Py_ssize_t j = 0;
        float best = p[5] * obj;
        for (Py_ssize_t c = 1; c < nc; c++) {
            float s = p[5 + c] * obj;
            if (s > best || (isnan(s) && !isnan(best))) { /* np.argmax: the first maximum, NaN wins */
                best = s;
                j = c;
            }
        }
        if (!(best > conf_thres))
            continue;
        float hw = p[2] / 2, hh = p[3] / 2;
        Cand *c = cand + m++;
        *c = (Cand){p[0] - hw, p[1] - hh, p[0] + hw, p[1] + hh, best, (float)j, i, 0, 0, 0, 0, 0, 0};
        float off = agnostic ? 0.0f : c->cls * MAX_WH;
        c->ox1 = (float)(c->x1 + off);
        c->oy1 = (float)(c->y1 + off);
        c->ox2 = (float)(c->x2 + off);
        c->oy2 = (float)(c->y2 + off);
        c->solid = c->ox2 - c->ox1 > 0 && c->oy2 - c->oy1 > 0;
        c->area = (c->ox2 - c->ox1) * (c->oy2 - c->oy1);
    }
    Py_ssize_t candidates = m;
    qsort(cand, m, sizeof(Cand), by_score);
    if (m > max_nms) {
        cut_nms = 1;
        m = max_nms;
    }
    for (Py_ssize_t i = 0; i < m; i++) {
        if (gone[i])
            continue;
        const Cand *a = cand + i;
        if (kept == max_det) {
            cut_det = 1;
            break;
        }
        float *o = out + kept * 6;
        o[0] = a->x1; o[1] = a->y1; o[2] = a->x2; o[3] = a->y2; o[4] = a->conf; o[5] = a->cls;
        kept++;
        if (!a->solid)
            continue;
        for (Py_ssize_t t = i + 1; t < m; t++) {
            const Cand *b = cand + t;
            if (gone[t] || !b->solid)
                continue;
            double iw = fmin(a->ox2, b->ox2) - fmax(a->ox1, b->ox1), ih = fmin(a->oy2, b->oy2) - fmax(a->oy1, b->oy1);
            if (iw <= 0 || ih <= 0)
                continue;
            double inter = iw * ih;
            if (inter / (a->area + b->area - inter) > iou_d)
                gone[t] = 1;
        }
    }
    result = Py_BuildValue("nnii", kept, candidates, cut_nms, cut_det);
done:
    PyMem_Free(cand);
    PyMem_Free(gone);
    PyBuffer_Release(&rv);
    PyBuffer_Release(&ov);
    return result;
}

/* ---- coarse stereo search ------------------------------------------------------------------------------ */

/* The grey (OpenCV's BGR2GRAY weights, times wscale) of n BGR pixels p, each channel the sum of s rows. */
HOT static void grey_row(const unsigned short *restrict p, Py_ssize_t n, float wscale, float *restrict g)
{
    const float wb = 0.114f * wscale, wg = 0.587f * wscale, wr = 0.299f * wscale;
    for (Py_ssize_t x = 0; x < n; x++) /* stride-3 loads: the compiler deinterleaves them */
        g[x] = wb * (float)p[3 * x] + wg * (float)p[3 * x + 1] + wr * (float)p[3 * x + 2];
}

/* out (h, w) with rows `pitch` floats apart: the grey of each s x s block of im from (r0, c0), averaged.
 * The block's s rows are summed first, channel by channel (exact in 16 bits: coarse() takes s <= 64), so
 * the grey is computed once per block row rather than once per source row. g (w * s floats) and v
 * (3 * w * s) are scratch. */
#define PREFETCH_ROWS 2
HOT static void block_grey(const Image *im, Py_ssize_t r0, Py_ssize_t c0, Py_ssize_t h, Py_ssize_t w,
                           Py_ssize_t pitch, int s, float *restrict g, unsigned short *restrict v,
                           float *restrict out)
{
    const float norm = 1.0f / (float)(s * s);
    const Py_ssize_t n = 3 * w * s;
    for (Py_ssize_t y = 0; y < h; y++) {
        float *restrict o = out + y * pitch;
        const unsigned char *restrict row = im->data + (r0 + y * s) * im->row + 3 * c0;
        /* The source rows of the block row PREFETCH_ROWS on, asked for now (the first ones at the start):
         * each row is a short run that the hardware prefetcher would catch up with only half way, and after
         * an inference they are out of the core's caches. */
        for (Py_ssize_t ahead = y ? PREFETCH_ROWS : 1; ahead <= PREFETCH_ROWS && y + ahead < h; ahead++)
            for (int dy = 0; dy < s; dy++)
                for (Py_ssize_t i = 0; i < n; i += 64)
                    __builtin_prefetch(row + (ahead * s + dy) * im->row + i);
        for (Py_ssize_t i = 0; i < n; i++)
            v[i] = row[i];
        for (int dy = 1; dy < s; dy++) {
            const unsigned char *restrict next = row + dy * im->row;
            for (Py_ssize_t i = 0; i < n; i++)
                v[i] += next[i];
        }
        grey_row(v, w * s, norm, g);
        if (s == 2) {
            for (Py_ssize_t x = 0; x < w; x++)
                o[x] = g[2 * x] + g[2 * x + 1];
        } else {
            for (Py_ssize_t x = 0; x < w; x++) {
                float acc = 0.0f;
                for (int dx = 0; dx < s; dx++)
                    acc += g[x * s + dx];
                o[x] = acc;
            }
        }
    }
}

/* cv2.TM_CCOEFF_NORMED of template T (th, tw) at each of the n offsets along strip S (th, sw), sw >= tw + np - 1
 * where np = PADDED(n), n rounded up to a whole CHUNK (the columns past tw + n - 1 are zero: the offsets they
 * serve are computed and dropped, so the inner loop has no remainder). T is centred in place. row (np floats)
 * and cross, cs, cq (n, sw, sw doubles) are scratch. */
HOT static void ncc_scores(float *restrict T, Py_ssize_t th, Py_ssize_t tw, const float *restrict S, Py_ssize_t sw,
                           Py_ssize_t n, float *restrict scores, float *restrict row, double *restrict cross,
                           double *restrict cs, double *restrict cq)
{
    Py_ssize_t N = th * tw, np8 = PADDED(n);
    double tsum = 0.0, tv = 0.0;
    for (Py_ssize_t i = 0; i < N; i++)
        tsum += T[i];
    float tmean = (float)(tsum / (double)N);
    for (Py_ssize_t i = 0; i < N; i++) {
        T[i] -= tmean;
        tv += (double)T[i] * T[i];
    }
    if (sqrt(tv) < DBL_EPSILON) { /* a flat template: cv2 (5.x) scores every offset 0 */
        for (Py_ssize_t k = 0; k < n; k++)
            scores[k] = 0.0f;
        return;
    }
    memset(cross, 0, n * sizeof(double));
    memset(cs, 0, sw * sizeof(double));
    memset(cq, 0, sw * sizeof(double));
    for (Py_ssize_t y = 0; y < th; y++) {
        const float *t = T + y * tw, *srow = S + y * sw;
        /* Blocks of CHUNK offsets held in registers across the template row: per template pixel one broadcast
         * and CHUNK / 8 loads and multiply-adds. */
        for (Py_ssize_t k0 = 0; k0 < np8; k0 += CHUNK) {
            v8 acc[CHUNK / 8] = {{0}};
            for (Py_ssize_t x = 0; x < tw; x++) {
                const float tx = t[x];
                const v8 tb = {tx, tx, tx, tx, tx, tx, tx, tx};
                const float *sx = srow + x + k0;
                for (int j = 0; j < CHUNK / 8; j++) {
                    v8 sv;
                    memcpy(&sv, sx + 8 * j, sizeof sv);
                    acc[j] += tb * sv;
                }
            }
            memcpy(row + k0, acc, sizeof acc);
        }
        for (Py_ssize_t k = 0; k < n; k++)
            cross[k] += row[k];
        for (Py_ssize_t x = 0; x < tw + n - 1; x++) {
            cs[x] += srow[x];
            cq[x] += (double)srow[x] * srow[x];
        }
    }
    double s1 = 0.0, s2 = 0.0;
    for (Py_ssize_t x = 0; x < tw; x++) {
        s1 += cs[x];
        s2 += cq[x];
    }
    double tnorm = sqrt(tv);
    for (Py_ssize_t k = 0; k < n; k++) {
        if (k) {
            s1 += cs[k + tw - 1] - cs[k - 1];
            s2 += cq[k + tw - 1] - cq[k - 1];
        }
        double wv = s2 - s1 * s1 / (double)N;
        double t = sqrt(wv > 0 ? wv : 0) * tnorm, num = cross[k];
        /* cv2's rule for the ratio (templmatch.cpp): rounding can push |num| a little past t */
        if (fabs(num) < t)
            scores[k] = (float)(num / t);
        else if (fabs(num) < t * 1.125)
            scores[k] = num > 0 ? 1.0f : -1.0f;
        else
            scores[k] = 0.0f;
    }
}

/* locate._parabola: the sub-sample offset of the peak at k from a parabola through it and its neighbours. */
static float parabola(const float *sc, Py_ssize_t n, Py_ssize_t k)
{
    if (k > 0 && k < n - 1) {
        float a = sc[k - 1], b = sc[k], c = sc[k + 1];
        float denom = a - 2 * b + c;
        if (denom < 0) {
            float o = 0.5f * (a - c) / denom;
            return o < -0.5f ? -0.5f : (o > 0.5f ? 0.5f : o);
        }
    }
    return 0.0f;
}

/* One coarse search: its arguments (checked by search_fits), then its result. */
typedef struct {
    Image L, R;
    Py_ssize_t x0, y0, x1, y1, dmin, dmax;
    int s;
    double d, c1, c2;
    int no_memory;
} Search;

/* Checked with comparisons only (no product or difference that a huge argument could overflow); after them
 * every size run_search computes is bounded by the image's. */
static int search_fits(const Search *q)
{
    const Image *L = &q->L, *R = &q->R;
    return !(q->s < 1 || q->s > 64 || q->dmin < 0 || q->dmax < q->dmin || q->x0 < q->dmax || q->x1 <= q->x0 ||
             q->x1 > L->w / q->s || q->y0 < 0 || q->y1 <= q->y0 || q->y1 > L->h / q->s || L->h != R->h ||
             L->w != R->w);
}

static void search_misfit(const Search *q, const char *what)
{
    PyErr_Format(PyExc_ValueError, "%scoarse search box (%zd, %zd, %zd, %zd) at scale %d over disparities "
                 "%zd..%zd does not fit the %zdx%zd pair", what, q->x0, q->y0, q->x1, q->y1, q->s, q->dmin,
                 q->dmax, q->L.h, q->L.w);
}

/* The search itself. No Python API (it runs without the GIL). */
static void run_search(Search *q)
{
    const int s = q->s;
    Py_ssize_t th = q->y1 - q->y0, tw = q->x1 - q->x0, n = q->dmax - q->dmin + 1, sw = tw + PADDED(n) - 1;
    /* floats: T, S, scores and row (sw each at most), the grey scratch (sw * s); then 3 * sw * s u16 */
    float *buf = PyMem_RawMalloc((th * tw + th * sw + 2 * sw + sw * s) * sizeof(float) +
                                 3 * sw * s * sizeof(unsigned short));
    double *dbuf = PyMem_RawMalloc((n + 2 * sw) * sizeof(double));
    if (!buf || !dbuf) {
        q->no_memory = 1;
        goto done;
    }
    float *T = buf, *S = T + th * tw, *scores = S + th * sw, *row = scores + sw, *grey = row + sw;
    unsigned short *sums = (unsigned short *)(grey + sw * s);
    block_grey(&q->L, q->y0 * s, q->x0 * s, th, tw, tw, s, grey, sums, T);
    block_grey(&q->R, q->y0 * s, (q->x0 - q->dmax) * s, th, tw + n - 1, sw, s, grey, sums, S);
    for (Py_ssize_t y = 0; y < th; y++) /* the padding columns: offsets computed and dropped, over zeros */
        memset(S + y * sw + tw + n - 1, 0, (sw - (tw + n - 1)) * sizeof(float));
    ncc_scores(T, th, tw, S, sw, n, scores, row, dbuf, dbuf + n, dbuf + n + sw);
    /* As locate._coarse_scores: the best peak, and the best other local maximum (not within 2 of it). */
    Py_ssize_t k = 0;
    for (Py_ssize_t i = 1; i < n; i++)
        if (scores[i] > scores[k])
            k = i;
    float c1 = scores[k], c2 = -INFINITY, lo = scores[0];
    int any = 0;
    for (Py_ssize_t i = 1; i < n - 1; i++) {
        if (i >= k - 2 && i <= k + 2)
            continue;
        if (scores[i] >= scores[i - 1] && scores[i] >= scores[i + 1] && (!any || scores[i] > c2)) {
            c2 = scores[i];
            any = 1;
        }
    }
    if (!any) {
        for (Py_ssize_t i = 1; i < n; i++)
            lo = scores[i] < lo ? scores[i] : lo;
        c2 = lo;
    }
    q->d = ((double)q->dmax - ((double)k + parabola(scores, n, k))) * s;
    q->c1 = c1;
    q->c2 = c2;
done:
    PyMem_RawFree(buf);
    PyMem_RawFree(dbuf);
}

static PyObject *fp_coarse(PyObject *self, PyObject *args)
{
    PyObject *l_obj, *r_obj;
    Search q = {0};
    if (!PyArg_ParseTuple(args, "OOnnnninn:coarse", &l_obj, &r_obj, &q.x0, &q.y0, &q.x1, &q.y1, &q.s, &q.dmin,
                          &q.dmax))
        return NULL;
    Py_buffer lv, rv;
    if (get_image(l_obj, &lv, &q.L, "left") < 0)
        return NULL;
    if (get_image(r_obj, &rv, &q.R, "right") < 0) {
        PyBuffer_Release(&lv);
        return NULL;
    }
    PyObject *result = NULL;
    if (!search_fits(&q))
        search_misfit(&q, "");
    else {
        Py_BEGIN_ALLOW_THREADS
        run_search(&q);
        Py_END_ALLOW_THREADS
        result = q.no_memory ? PyErr_NoMemory() : Py_BuildValue("ddd", q.d, q.c1, q.c2);
    }
    PyBuffer_Release(&lv);
    PyBuffer_Release(&rv);
    return result;
}

static PyObject *fp_coarse_many(PyObject *self, PyObject *args)
{
    PyObject *list;
    if (!PyArg_ParseTuple(args, "O:coarse_many", &list))
        return NULL;
    PyObject *seq = PySequence_Fast(list, "searches must be a list of (left, right, x0, y0, x1, y1, s, dmin, dmax)");
    if (!seq)
        return NULL;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq), held = 0;
    PyObject *result = NULL;
    Search *q = PyMem_Calloc(n ? n : 1, sizeof(Search));
    Py_buffer *views = PyMem_Calloc(n ? 2 * n : 1, sizeof(Py_buffer));
    if (!q || !views) {
        PyErr_NoMemory();
        goto done;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *l_obj, *r_obj, *item = PySequence_Fast_GET_ITEM(seq, i);
        Search *qi = q + i;
        if (!PyTuple_Check(item)) {
            PyErr_Format(PyExc_TypeError, "search %zd must be a (left, right, x0, y0, x1, y1, s, dmin, dmax) tuple", i);
            goto done;
        }
        if (!PyArg_ParseTuple(item, "OOnnnninn:coarse_many", &l_obj, &r_obj, &qi->x0, &qi->y0, &qi->x1, &qi->y1,
                              &qi->s, &qi->dmin, &qi->dmax))
            goto done;
        if (get_image(l_obj, views + 2 * held, &qi->L, "left") < 0)
            goto done;
        if (get_image(r_obj, views + 2 * held + 1, &qi->R, "right") < 0) {
            PyBuffer_Release(views + 2 * held);
            goto done;
        }
        held++;
        if (!search_fits(qi)) {
            char what[40];
            snprintf(what, sizeof what, "search %zd: ", i);
            search_misfit(qi, what);
            goto done;
        }
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++)
        run_search(q + i);
    Py_END_ALLOW_THREADS
    result = PyList_New(n);
    for (Py_ssize_t i = 0; result && i < n; i++) {
        PyObject *t = q[i].no_memory ? PyErr_NoMemory() : Py_BuildValue("ddd", q[i].d, q[i].c1, q[i].c2);
        if (!t)
            Py_CLEAR(result);
        else
            PyList_SET_ITEM(result, i, t);
    }
done:
    for (Py_ssize_t i = 0; i < 2 * held; i++)
        PyBuffer_Release(views + i);
    PyMem_Free(q);
    PyMem_Free(views);
    Py_DECREF(seq);
    return result;
}

/* ---- the coarse pass's plan of each box ------------------------------------------------------------------ */

/* The codes of coarse_plan's first column: the box is searched (0), or why it is not. Python's
 * locate.PLAN_REASONS lists them in this order. */
enum { PLAN_OK, PLAN_TOO_SMALL, PLAN_OUTSIDE, PLAN_CUT_OFF, PLAN_OUT_OF_RANGE };

static inline double clamp(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* Locator._coarse_region and _coarse_call's arithmetic for one box (x0, y0, x1, y1) of a w x h eye: out[8] =
 * code, then the search's tx0, ty0, tx1, ty1 (level px), s, dmin, dmax. In double, as Python's floats; rint
 * rounds half to even, as Python's round(). */
static void plan_box(const double *b, Py_ssize_t w, Py_ssize_t h, double border, double frac, double area_px,
                     double d_min, double d_max, long long *out)
{
    double x0 = b[0], y0 = b[1], x1 = b[2], y1 = b[3];
    memset(out, 0, 8 * sizeof *out);
    if (!(isfinite(x0 + y0 + x1 + y1) && x1 > x0 && y1 > y0)) { /* _check_box */
        out[0] = PLAN_TOO_SMALL;
        return;
    }
    double cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
    if (cx < 0 || cx >= (double)w || cy < 0 || cy >= (double)h) {
        out[0] = PLAN_OUTSIDE;
        return;
    }
    if (x0 <= border - 0.5 || y0 <= border - 0.5 || x1 >= (double)w - 0.5 - border ||
        y1 >= (double)h - 0.5 - border) { /* _cut_off */
        out[0] = PLAN_CUT_OFF;
        return;
    }
    double bw = x1 - x0, bh = y1 - y0; /* _inner, then _clip_box */
    double ix0 = clamp(floor(cx - frac * bw / 2), 0, (double)w), iy0 = clamp(floor(cy - frac * bh / 2), 0, (double)h);
    double ix1 = clamp(ceil(cx + frac * bw / 2), 0, (double)w), iy1 = clamp(ceil(cy + frac * bh / 2), 0, (double)h);
    if (ix1 - ix0 < 6 || iy1 - iy0 < 6) {
        out[0] = PLAN_TOO_SMALL;
        return;
    }
    /* _level: the downscale at which the template has about area_px pixels */
    double area = (ix1 - ix0) * (iy1 - iy0), ratio = area / area_px;
    int level = (int)clamp(floor(0.5 * log2(ratio > 1.0 ? ratio : 1.0) + 0.5), 0, 3);
    long long s = 1LL << level;
    double tx0 = rint(ix0 / (double)s), ty0 = rint(iy0 / (double)s), tx1 = rint(ix1 / (double)s),
           ty1 = rint(iy1 / (double)s);
    tx1 = tx1 < (double)(w / s) ? tx1 : (double)(w / s);
    ty1 = ty1 < (double)(h / s) ? ty1 : (double)(h / s);
    if (tx1 - tx0 < 4 || ty1 - ty0 < 4) {
        s = 1;
        tx0 = ix0, ty0 = iy0, tx1 = ix1, ty1 = iy1;
    }
    double dmin = floor(d_min / (double)s), dmax = ceil(d_max / (double)s);
    dmax = dmax < tx0 ? dmax : tx0; /* the right image has no pixels further left */
    if (dmax - dmin < 2) {
        out[0] = PLAN_OUT_OF_RANGE;
        return;
    }
    out[1] = (long long)tx0, out[2] = (long long)ty0, out[3] = (long long)tx1, out[4] = (long long)ty1;
    out[5] = s, out[6] = (long long)dmin, out[7] = (long long)dmax;
}

static PyObject *fp_coarse_plan(PyObject *self, PyObject *args)
{
    PyObject *b_obj, *o_obj;
    Py_ssize_t w, h;
    double border, frac, area_px, d_min, d_max;
    if (!PyArg_ParseTuple(args, "OnndddddO:coarse_plan", &b_obj, &w, &h, &border, &frac, &area_px, &d_min, &d_max,
                          &o_obj))
        return NULL;
    Py_buffer bv, ov;
    if (PyObject_GetBuffer(b_obj, &bv, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyErr_SetString(PyExc_TypeError, "boxes must be a C-contiguous float64 array");
        return NULL;
    }
    if (PyObject_GetBuffer(o_obj, &ov, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyBuffer_Release(&bv);
        PyErr_SetString(PyExc_TypeError, "out must be a writable C-contiguous int64 array");
        return NULL;
    }
    PyObject *result = NULL;
    if (bv.ndim != 2 || bv.shape[1] != 4 || bv.itemsize != 8 || (bv.format && strcmp(bv.format, "d")))
        PyErr_SetString(PyExc_ValueError, "boxes must be an (M, 4) float64 array");
    else if (ov.ndim != 2 || ov.shape[0] != bv.shape[0] || ov.shape[1] != 8 || ov.itemsize != 8 ||
             (ov.format && strcmp(ov.format, "q") && strcmp(ov.format, "l")))
        PyErr_Format(PyExc_ValueError, "out must be an (%zd, 8) int64 array", bv.shape[0]);
    else if (w < 1 || h < 1 || !(area_px > 0) || !(frac > 0) || !isfinite(d_min) || !isfinite(d_max))
        PyErr_Format(PyExc_ValueError, "coarse_plan: bad image size %zdx%zd or settings (coarse_area_px %g, "
                     "inner_frac %g, d %g..%g)", w, h, area_px, frac, d_min, d_max);
    else {
        for (Py_ssize_t i = 0; i < bv.shape[0]; i++)
            plan_box((const double *)bv.buf + 4 * i, w, h, border, frac, area_px, d_min, d_max,
                     (long long *)ov.buf + 8 * i);
        result = Py_NewRef(Py_None);
    }
    PyBuffer_Release(&bv);
    PyBuffer_Release(&ov);
    return result;
}

/* ---- a frame's whole coarse pass ------------------------------------------------------------------------- */

/* coarse_frame's reason codes: PLAN_* (the box not searched), then why a search's match is not located.
 * Python's locate.FRAME_REASONS lists them in this order. */
enum { MATCH_LOW_TEXTURE = PLAN_OUT_OF_RANGE + 1, MATCH_AMBIGUOUS, MATCH_LOW_CONFIDENCE };
#define FRAME_COLS 13 /* cam x y z, world x y z, confidence, disparity, face x0 y0 x1 y1, reason code */

/* Python's max(a, b) and min(a, b): the first unless the second is strictly greater (smaller). */
static inline double py_max(double a, double b) { return b > a ? b : a; }
static inline double py_min(double a, double b) { return b < a ? b : a; }

/* One box's row from its search (Locator._scored, _match_from, then _located_flat's row), in Python's order
 * of double operations. geom: Q (4x4), R_cam_rect (3x3), R_world_cam (3x3), t_world_cam (3), row-major. */
static void frame_row(const double *box, long long code, const Search *q, const double *geom, double min_conf,
                      double *out)
{
    double conf = 0.0, d = NAN;
    if (code == PLAN_OK) {
        double c1 = q->c1, c2 = q->c2;
        double distinct = c1 > 0 ? py_min(py_max((c1 - py_max(c2, 0.0)) / 0.15, 0.0), 1.0) : 0.0;
        if (c1 < 0.3)
            code = MATCH_LOW_TEXTURE;
        else if (distinct <= 0.0)
            code = MATCH_AMBIGUOUS;
        else {
            conf = py_min(py_max(c1, 0.0), 1.0) * distinct;
            code = distinct >= 0.5 ? PLAN_OK : MATCH_AMBIGUOUS;
            d = q->d * 1.0;
        }
    }
    if (code == PLAN_OK && conf < min_conf)
        code = MATCH_LOW_CONFIDENCE;
    for (int k = 0; k < FRAME_COLS - 1; k++)
        out[k] = NAN;
    out[6] = conf;
    out[12] = (double)code;
    if (code != PLAN_OK)
        return;
    double x0 = box[0], y0 = box[1], x1 = box[2], y1 = box[3];
    double u = (x0 + x1) / 2, v = (y0 + y1) / 2;
    const double *Q = geom, *R = geom + 16, *W = geom + 25, *t = geom + 34;
    double w = Q[12] * u + Q[13] * v + Q[14] * d + Q[15], pt[3], cam[3];
    for (int i = 0; i < 3; i++)
        pt[i] = (Q[4 * i] * u + Q[4 * i + 1] * v + Q[4 * i + 2] * d + Q[4 * i + 3]) / w;
    for (int i = 0; i < 3; i++)
        cam[i] = R[3 * i] * pt[0] + R[3 * i + 1] * pt[1] + R[3 * i + 2] * pt[2];
    for (int i = 0; i < 3; i++) {
        out[i] = cam[i];
        out[3 + i] = W[3 * i] * cam[0] + W[3 * i + 1] * cam[1] + W[3 * i + 2] * cam[2] + t[i];
    }
    out[7] = d;
    out[8] = x0, out[9] = y0, out[10] = x1, out[11] = y1;
}

static PyObject *fp_coarse_frame(PyObject *self, PyObject *args)
{
    PyObject *b_obj, *l_obj, *r_obj, *g_obj, *o_obj;
    double border, frac, area_px, d_min, d_max, min_conf;
    if (!PyArg_ParseTuple(args, "OOOddddddOO:coarse_frame", &b_obj, &l_obj, &r_obj, &border, &frac, &area_px, &d_min,
                          &d_max, &min_conf, &g_obj, &o_obj))
        return NULL;
    Py_buffer bv, gv, ov, lv, rv;
    Image L, R;
    int held = 0; /* how many of the buffers above are held, in that order */
    PyObject *result = NULL;
    Search *q = NULL;
    long long *plan = NULL;
    if (PyObject_GetBuffer(b_obj, &bv, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyErr_SetString(PyExc_TypeError, "boxes must be a C-contiguous float64 array");
        goto done;
    }
    held++;
    if (get_floats_d(g_obj, &gv, 0, "geometry") < 0)
        goto done;
    held++;
    if (get_floats_d(o_obj, &ov, 1, "out") < 0)
        goto done;
    held++;
    if (get_image(l_obj, &lv, &L, "left") < 0)
        goto done;
    held++;
    if (get_image(r_obj, &rv, &R, "right") < 0)
        goto done;
    held++;
    Py_ssize_t m = bv.ndim == 2 ? bv.shape[0] : -1;
    if (bv.ndim != 2 || bv.shape[1] != 4 || bv.itemsize != 8 || (bv.format && strcmp(bv.format, "d"))) {
        PyErr_SetString(PyExc_ValueError, "boxes must be an (M, 4) float64 array");
        goto done;
    }
    if (gv.ndim != 1 || gv.shape[0] != 37) {
        PyErr_SetString(PyExc_ValueError,
                        "geometry must be 37 float64 values (Q, R_cam_rect, R_world_cam, t_world_cam)");
        goto done;
    }
    if (ov.ndim != 2 || ov.shape[0] != m || ov.shape[1] != FRAME_COLS) {
        PyErr_Format(PyExc_ValueError, "out must be an (%zd, %d) float64 array", m, FRAME_COLS);
        goto done;
    }
    if (L.h != R.h || L.w != R.w || !(area_px > 0) || !(frac > 0) || !isfinite(d_min) || !isfinite(d_max)) {
        PyErr_Format(PyExc_ValueError, "coarse_frame: eyes %zdx%zd and %zdx%zd, or bad settings (coarse_area_px %g, "
                     "inner_frac %g, d %g..%g)", L.w, L.h, R.w, R.h, area_px, frac, d_min, d_max);
        goto done;
    }
    q = PyMem_Calloc(m ? m : 1, sizeof(Search));
    plan = PyMem_Calloc(m ? 8 * m : 1, sizeof(long long));
    if (!q || !plan) {
        PyErr_NoMemory();
        goto done;
    }
    const double *boxes = (const double *)bv.buf;
    for (Py_ssize_t i = 0; i < m; i++) {
        long long *pl = plan + 8 * i;
        plan_box(boxes + 4 * i, L.w, L.h, border, frac, area_px, d_min, d_max, pl);
        q[i].L = L, q[i].R = R;
        q[i].x0 = pl[1], q[i].y0 = pl[2], q[i].x1 = pl[3], q[i].y1 = pl[4], q[i].s = (int)pl[5];
        q[i].dmin = pl[6], q[i].dmax = pl[7];
        if (pl[0] == PLAN_OK && !search_fits(q + i)) {
            char what[40];
            snprintf(what, sizeof what, "box %zd: ", i);
            search_misfit(q + i, what);
            goto done;
        }
    }
    int no_memory = 0;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < m; i++) {
        if (plan[8 * i] == PLAN_OK) {
            run_search(q + i);
            no_memory |= q[i].no_memory;
        }
        frame_row(boxes + 4 * i, plan[8 * i], q + i, (const double *)gv.buf, min_conf,
                  (double *)ov.buf + FRAME_COLS * i);
    }
    Py_END_ALLOW_THREADS
    result = no_memory ? PyErr_NoMemory() : Py_NewRef(Py_None);
done:
    PyMem_Free(q);
    PyMem_Free(plan);
    Py_buffer *views[] = {&bv, &gv, &ov, &lv, &rv};
    for (int i = 0; i < held; i++)
        PyBuffer_Release(views[i]);
    return result;
}

/* ---- boxes back to source pixels, and how boxes lie to each other ---------------------------------------- */

static PyObject *fp_to_source(PyObject *self, PyObject *args)
{
    PyObject *obj;
    Py_ssize_t padx, pady, w, h;
    double gx_d, gy_d;
    int clip;
    if (!PyArg_ParseTuple(args, "Onnddnnp:to_source", &obj, &padx, &pady, &gx_d, &gy_d, &w, &h, &clip))
        return NULL;
    Py_buffer v;
    if (get_floats(obj, &v, 1, 2, "boxes") < 0)
        return NULL;
    PyObject *result = NULL;
    if (v.shape[1] < 4)
        PyErr_Format(PyExc_ValueError, "boxes must be (M, >= 4), got %zd columns", v.shape[1]);
    else {
        /* float32 throughout, as numpy runs the reference (Letterbox.boxes_to_source): x - pad, / gain, clip */
        const float px = (float)padx, py = (float)pady, gx = (float)gx_d, gy = (float)gy_d, fw = (float)w,
                    fh = (float)h;
        float *b = (float *)v.buf;
        for (Py_ssize_t i = 0; i < v.shape[0]; i++, b += v.shape[1])
            for (int c = 0; c < 4; c++) {
                float x = (b[c] - (c % 2 ? py : px)) / (c % 2 ? gy : gx), hi = c % 2 ? fh : fw;
                b[c] = !clip || isnan(x) ? x : (x < 0.0f ? 0.0f : (x > hi ? hi : x));
            }
        result = Py_NewRef(Py_None);
    }
    PyBuffer_Release(&v);
    return result;
}

/* numpy's minimum and maximum: a NaN on either side is the result (C's fmin/fmax would drop it). */
static inline double np_min(double a, double b) { return isnan(a) ? a : (isnan(b) ? b : (a < b ? a : b)); }
static inline double np_max(double a, double b) { return isnan(a) ? a : (isnan(b) ? b : (a > b ? a : b)); }

static PyObject *fp_relations(PyObject *self, PyObject *args)
{
    PyObject *d_obj, *c_obj, *b_obj;
    double max_covered, min_overlap;
    if (!PyArg_ParseTuple(args, "OddOO:relations", &d_obj, &max_covered, &min_overlap, &c_obj, &b_obj))
        return NULL;
    Py_buffer dv, cv, bv;
    if (get_floats(d_obj, &dv, 0, 2, "dets") < 0)
        return NULL;
    if (PyObject_GetBuffer(c_obj, &cv, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyBuffer_Release(&dv);
        PyErr_SetString(PyExc_TypeError, "covered must be a writable float64 array");
        return NULL;
    }
    if (PyObject_GetBuffer(b_obj, &bv, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyBuffer_Release(&dv);
        PyBuffer_Release(&cv);
        PyErr_SetString(PyExc_TypeError, "blocked must be a writable bool array");
        return NULL;
    }
    PyObject *result = NULL;
    Py_ssize_t m = dv.shape[0], k = dv.shape[1];
    if (k < 5)
        PyErr_Format(PyExc_ValueError, "dets must be (M, >= 5), got %zd columns", k);
    else if (cv.ndim != 1 || cv.shape[0] != m || cv.itemsize != 8 || (cv.format && strcmp(cv.format, "d")))
        PyErr_Format(PyExc_ValueError, "covered must be a (%zd,) float64 array", m);
    else if (bv.ndim != 1 || bv.shape[0] != m || bv.itemsize != 1 || (bv.format && strcmp(bv.format, "?")))
        PyErr_Format(PyExc_ValueError, "blocked must be a (%zd,) bool array", m);
    else {
        /* plan.covered_by_better, then plan.column_blocked over the boxes with covered <= max_covered, in
         * double from float32 as the references convert them. */
        const float *d = (const float *)dv.buf;
        double *covered = (double *)cv.buf;
        unsigned char *blocked = (unsigned char *)bv.buf;
#define D(i, c) ((double)d[(i) * k + (c)])
        for (Py_ssize_t i = 0; i < m; i++) {
            double area = np_max(D(i, 2) - D(i, 0), 0.0) * np_max(D(i, 3) - D(i, 1), 0.0), inside = 0.0;
            for (Py_ssize_t j = 0; j < m; j++) {
                double iw = np_min(D(i, 2), D(j, 2)) - np_max(D(i, 0), D(j, 0));
                double ih = np_min(D(i, 3), D(j, 3)) - np_max(D(i, 1), D(j, 1));
                iw = isnan(iw) ? iw : (iw < 0 ? 0.0 : iw);
                ih = isnan(ih) ? ih : (ih < 0 ? 0.0 : ih);
                inside += iw * ih * (double)(D(j, 4) > D(i, 4));
            }
            covered[i] = np_min(inside / np_max(area, 1e-9), 1.0);
        }
        for (Py_ssize_t i = 0; i < m; i++) {
            unsigned char any = 0;
            for (Py_ssize_t j = 0; j < m && !any; j++) {
                if (j == i || !(covered[j] <= max_covered))
                    continue;
                double overlap = np_min(D(i, 2), D(j, 2)) - np_max(D(i, 0), D(j, 0));
                double narrower = np_min(D(i, 2) - D(i, 0), D(j, 2) - D(j, 0));
                double cy = (D(j, 1) + D(j, 3)) / 2;
                any = cy < D(i, 1) && overlap >= min_overlap * np_max(narrower, 1e-9);
            }
            blocked[i] = any;
        }
#undef D
        result = Py_NewRef(Py_None);
    }
    PyBuffer_Release(&dv);
    PyBuffer_Release(&cv);
    PyBuffer_Release(&bv);
    return result;
}

/* ---- module -------------------------------------------------------------------------------------------- */

static PyMethodDef methods[] = {
    {"coarse_frame", fp_coarse_frame, METH_VARARGS,
     "coarse_frame(boxes, left, right, border_px, inner_frac, coarse_area_px, d_min_px, d_max_px, coarse_min_conf, "
     "geometry, out): a frame's coarse pass on full-resolution BGR eyes: each box planned (coarse_plan), searched "
     "(coarse), scored and located flat, into out (M, 13): cam xyz, world xyz, confidence, disparity, face, reason "
     "code (locate.FRAME_REASONS). Reference: Locator.locate(refine=False)."},
    {"planes", fp_planes, METH_VARARGS,
     "planes(src, blob, top, left): src (h, w, 3) uint8 BGR into blob[0, :, top:top+h, left:left+w] as float32 "
     "RGB / 255."},
    {"nms", fp_nms, METH_VARARGS,
     "nms(raw, conf_thres, iou_thres, max_nms, max_det, agnostic, out) -> (kept, candidates, cut_nms, cut_det): "
     "yolov5 decode + greedy NMS of raw (N, 5+nc) float32 into out (>= max_det, 6) float32."},
    {"coarse", fp_coarse, METH_VARARGS,
     "coarse(left, right, x0, y0, x1, y1, s, dmin, dmax) -> (d_px, ncc, runner_up): the NCC disparity search of "
     "the box (level px) over dmax..dmin; d_px at full resolution."},
    {"coarse_many", fp_coarse_many, METH_VARARGS,
     "coarse_many(searches) -> [(d_px, ncc, runner_up), ...]: coarse() of each (left, right, x0, y0, x1, y1, s, "
     "dmin, dmax) tuple, in one call."},
    {"coarse_plan", fp_coarse_plan, METH_VARARGS,
     "coarse_plan(boxes, w, h, border_px, inner_frac, coarse_area_px, d_min_px, d_max_px, out): for each box "
     "(M, 4) float64 xyxy of a w x h eye, out (M, 8) int64 = code (0 searched, 1 too-small, 2 outside-image, "
     "3 cut-off, 4 out-of-range), then its search's x0, y0, x1, y1, s, dmin, dmax (Locator._coarse_call)."},
    {"to_source", fp_to_source, METH_VARARGS,
     "to_source(boxes, pad_x, pad_y, gain_x, gain_y, w, h, clip): boxes (M, >= 4) float32 xyxy in place, from "
     "model-input px to source px ((v - pad) / gain, clipped to [0, w] x [0, h])."},
    {"relations", fp_relations, METH_VARARGS,
     "relations(dets, max_covered, min_overlap, covered, blocked): dets (M, >= 5) float32 xyxy, conf; writes "
     "covered (M,) float64 (plan.covered_by_better) and blocked (M,) bool (plan.column_blocked over the boxes "
     "with covered <= max_covered)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fastpath",
                                    "The loop's per-frame kernels around inference, compiled (see _fastpath.c).", -1,
                                    methods};

PyMODINIT_FUNC PyInit__fastpath(void) { return PyModule_Create(&module); }
