/* Compiled kernels of the bundle adjustment: the observation factors' residuals and Jacobians
 * (omnisfm.bundle.factor, `project_observations`) and the reduced camera system in bordered band
 * storage (omnisfm.bundle.banded).
 *
 * The reduced system S (D x D) of the bundle adjustment is held as
 *   ab (bw + 1, n_pose): the pose block in LAPACK's upper band storage, ab[bw + r - c][c] = S[r][c]
 *                        for r <= c <= r + bw (pose columns in band order), column-major as
 *                        LAPACK holds it: element (k, c) at c (bw + 1) + k,
 *   B  (n_pose, nb):     the pose-border block S[r][n_pose + j],
 *   C  (nb, nb):         the border block (both triangles),
 *   g  (n_pose + nb):    the right-hand side.
 * Observation row m has the whitened camera-side Jacobian A[m] (2 x wc): columns 0..5 the pose,
 * at positions pos[m] .. pos[m] + 5 (pos[m] < 0: the pose is held), columns 6 .. 6 + nq[m] - 1
 * the intrinsics at positions q[m] .. (q[m] >= n_pose: border positions, q[m] < 0: none).
 * Eliminated point p owns the rows rows[seg[p] .. seg[p + 1] - 1], whose whitened point
 * Jacobians are Jx[seg[p] ..] (2 x 3 each, in the order of rows).
 *
 * The equations are those of omnisfm/bundle/schur.py (Triggs et al. 2000, Sect. 6.1):
 *   G_a = Jx_a^T A_a (3 x wc),  Hinv_p = (Hxx_p + lam diag_x_p)^-1,  u_p = Hinv_p gx_p,
 *   S  -= sum_p sum_{a, b in p} G_a^T Hinv_p G_b,   g -= sum_p sum_{a in p} G_a^T u_p,
 *   dx_p = -(u_p + Hinv_p sum_{a in p} G_a d_a).
 * Only plain C; the arrays come through the buffer protocol (C-contiguous, float64 / int64) and
 * their sizes are checked here against the dimensions passed.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define MAX_BORDER_BLOCKS 32
#define MAX_POSE_BLOCKS 20000 /* pose_pairs' bitmap has n^2 bits */

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
/* AVX2 / FMA where the CPU has them (GCC's function multi-versioning, chosen at load time) */
#define MULTIVERSION __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define MULTIVERSION
#endif


typedef struct {
    Py_buffer v[24];
    int n;
} Bufs;

static void release(Bufs *b)
{
    for (int i = 0; i < b->n; i++)
        PyBuffer_Release(&b->v[i]);
    b->n = 0;
}

/* A C-contiguous buffer of exactly n items of `itemsize` bytes. */
static void *buf(Bufs *b, PyObject *obj, Py_ssize_t n, Py_ssize_t itemsize, int writable, const char *name)
{
    Py_buffer *view = &b->v[b->n];
    int flags = PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0)
        return NULL;
    b->n++;
    if (view->itemsize != itemsize || view->len != n * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd items of %zd bytes, got %zd bytes", name, n, itemsize,
                     view->len);
        return NULL;
    }
    return view->buf;
}

/* The number of items of `per` bytes in a C-contiguous buffer, or -1 (an exception set). */
static Py_ssize_t n_items(PyObject *obj, Py_ssize_t per)
{
    Py_buffer v;
    if (PyObject_GetBuffer(obj, &v, PyBUF_C_CONTIGUOUS) < 0)
        return -1;
    Py_ssize_t n = v.len / per;
    PyBuffer_Release(&v);
    return n;
}

/* seg (Pe + 1) cuts Me rows into increasing segments from 0 to Me; 0, or -1 with an exception */
static int check_segments(const int64_t *seg, Py_ssize_t Pe, Py_ssize_t Me, const char *name)
{
    if (Pe < 0 || seg[0] != 0 || seg[Pe] != Me) {
        PyErr_Format(PyExc_ValueError, "%s: segments do not cover the rows", name);
        return -1;
    }
    for (Py_ssize_t p = 0; p < Pe; p++)
        if (seg[p + 1] < seg[p]) {
            PyErr_Format(PyExc_ValueError, "%s: segments not increasing", name);
            return -1;
        }
    return 0;
}

/* The segments seg (Pe + 1,) of Me rows (check_segments), or NULL with an exception. */
static const int64_t *get_segments(Bufs *b, PyObject *oseg, Py_ssize_t Pe, Py_ssize_t Me, const char *name)
{
    const int64_t *seg = buf(b, oseg, Pe + 1, 8, 0, "seg");
    return seg && !check_segments(seg, Pe, Me, name) ? seg : NULL;
}

/* The observation rows' camera side: A (M, 2, wc) and the positions pos, q, nq (M,) each. */
typedef struct {
    const double *A;
    const int64_t *pos, *q, *nq;
    Py_ssize_t M;
} Rows;

static int get_rows(Bufs *b, PyObject *oA, PyObject *opos, PyObject *oq, PyObject *onq, Py_ssize_t wc, Rows *r)
{
    if ((r->M = n_items(opos, 8)) < 0)
        return -1;
    r->A = buf(b, oA, r->M * 2 * wc, 8, 0, "A");
    r->pos = r->A ? buf(b, opos, r->M, 8, 0, "pos") : NULL;
    r->q = r->pos ? buf(b, oq, r->M, 8, 0, "q") : NULL;
    r->nq = r->q ? buf(b, onq, r->M, 8, 0, "nq") : NULL;
    return r->nq ? 0 : -1;
}

/* The eliminated points: their rows (Me,) into the observation rows, in point order, the whitened
 * point Jacobians Jx (Me, 2, 3) in that order and the segments seg (Pe + 1,). */
typedef struct {
    const double *Jx;
    const int64_t *rows, *seg;
    Py_ssize_t Me, Pe;
} Points;

static int get_points(Bufs *b, PyObject *oJ, PyObject *orows, PyObject *oseg, const char *name, Points *pt)
{
    if ((pt->Me = n_items(orows, 8)) < 0 || (pt->Pe = n_items(oseg, 8) - 1) < -1)
        return -1;
    pt->Jx = buf(b, oJ, pt->Me * 6, 8, 0, "Jx");
    pt->rows = pt->Jx ? buf(b, orows, pt->Me, 8, 0, "rows") : NULL;
    pt->seg = pt->rows && pt->Pe >= 0 ? get_segments(b, oseg, pt->Pe, pt->Me, name) : NULL;
    if (pt->rows && pt->Pe < 0)
        PyErr_Format(PyExc_ValueError, "%s: no segments", name);
    return pt->seg ? 0 : -1;
}

/* The reduced system's storage (module comment): ab ((bw + 1) n_pose), B (n_pose nb), C (nb nb),
 * g (n_pose + nb), all writable. */
typedef struct {
    double *ab, *B, *C, *g;
} System;

static int get_system(Bufs *b, PyObject *oab, PyObject *oB, PyObject *oC, PyObject *og, Py_ssize_t n_pose,
                      Py_ssize_t nb, Py_ssize_t bw, System *sy)
{
    sy->ab = buf(b, oab, (bw + 1) * n_pose, 8, 1, "ab");
    sy->B = sy->ab ? buf(b, oB, n_pose * nb, 8, 1, "B") : NULL;
    sy->C = sy->B ? buf(b, oC, nb * nb, 8, 1, "C") : NULL;
    sy->g = sy->C ? buf(b, og, n_pose + nb, 8, 1, "g") : NULL;
    return sy->g ? 0 : -1;
}

/* every row's positions inside the system (pose block within the band's columns, intrinsics
 * within the border); 0 when valid */
static int check_rows(const int64_t *rows, Py_ssize_t R, Py_ssize_t M, const int64_t *pos, const int64_t *q,
                      const int64_t *nq, int64_t n_pose, int64_t nb, const char *name)
{
    for (Py_ssize_t t = 0; t < R; t++) {
        int64_t m = rows[t];
        if (m < 0 || m >= M || pos[m] < -1 || pos[m] + 6 > n_pose ||
            (q[m] >= 0 && (q[m] < n_pose || nq[m] < 0 || q[m] + nq[m] > n_pose + nb))) {
            PyErr_Format(PyExc_ValueError, "%s: row %zd has positions outside the system", name, t);
            return -1;
        }
    }
    return 0;
}

static inline __attribute__((always_inline)) void camera_rows_w(const double *A, const double *rw, const int64_t *rows,
                                                                 Py_ssize_t R, const int64_t *pos, const int64_t *q,
                                                                 const int64_t *nq, const int64_t wc, int64_t n_pose,
                                                                 int64_t nb, int64_t bw, double *ab, double *Bm, double *Cm,
                                                                 double *g)
{
    for (Py_ssize_t t = 0; t < R; t++) {
        int64_t m = rows[t], p = pos[m], qq = q[m], n = nq[m] < wc - 6 ? nq[m] : wc - 6;
        const double *a0 = A + m * 2 * wc, *a1 = a0 + wc;
        double r0 = rw[2 * m], r1 = rw[2 * m + 1];
        if (qq < 0)
            n = 0;
        if (p >= 0) {
            for (int k = 0; k < 6; k++)
                g[p + k] += a0[k] * r0 + a1[k] * r1;
            for (int j = 0; j < 6; j++) {
                double *col = ab + (p + j) * (bw + 1) + bw - (p + j); /* entry (r, p + j) at col[r] */
                for (int i = 0; i <= j; i++)
                    col[p + i] += a0[i] * a0[j] + a1[i] * a1[j];
            }
            for (int i = 0; i < 6; i++) {
                double *row = Bm + (p + i) * nb + (qq - n_pose);
                for (int k = 0; k < n; k++)
                    row[k] += a0[i] * a0[6 + k] + a1[i] * a1[6 + k];
            }
        }
        for (int i = 0; i < n; i++) {
            g[qq + i] += a0[6 + i] * r0 + a1[6 + i] * r1;
            double *row = Cm + (qq - n_pose + i) * nb + (qq - n_pose);
            for (int k = 0; k < n; k++)
                row[k] += a0[6 + i] * a0[6 + k] + a1[6 + i] * a1[6 + k];
        }
    }
}

/* S += A_m^T A_m, g += A_m^T rw_m over the rows (camera_hessian), wc specialised as in schur_work. */
MULTIVERSION static void camera_rows(const double *A, const double *rw, const int64_t *rows, Py_ssize_t R,
                                     const int64_t *pos, const int64_t *q, const int64_t *nq, int64_t wc, int64_t n_pose,
                                     int64_t nb, int64_t bw, double *ab, double *Bm, double *Cm, double *g)
{
#define CAMERA_ROWS(W) camera_rows_w(A, rw, rows, R, pos, q, nq, W, n_pose, nb, bw, ab, Bm, Cm, g)
    switch (wc) {
    case 6: CAMERA_ROWS(6); break;
    case 9: CAMERA_ROWS(9); break;
    case 10: CAMERA_ROWS(10); break;
    case 11: CAMERA_ROWS(11); break;
    case 12: CAMERA_ROWS(12); break;
    default: CAMERA_ROWS(wc);
    }
#undef CAMERA_ROWS
}

/* camera_hessian(A, rw, rows, pos, q, nq, wc, n_pose, nb, bw, ab, B, C, g):
 * S += sum_m A_m^T A_m, g += sum_m A_m^T rw_m over rows m (bw + 1 a multiple of 6). */
static PyObject *camera_hessian(PyObject *self, PyObject *args)
{
    PyObject *oA, *orw, *orows, *opos, *oq, *onq, *oab, *oB, *oC, *og;
    Py_ssize_t wc, n_pose, nb, bw;
    Bufs b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOOOnnnnOOOO", &oA, &orw, &orows, &opos, &oq, &onq, &wc, &n_pose, &nb, &bw, &oab,
                          &oB, &oC, &og))
        return NULL;
    if (wc < 6 || wc > 64 || n_pose < 0 || nb < 0 || bw < 5 || (bw + 1) % 6 || n_pose % 6) {
        PyErr_SetString(PyExc_ValueError, "camera_hessian: bad dimensions");
        return NULL;
    }
    Rows rs;
    System sy;
    Py_ssize_t R = n_items(orows, 8);
    if (R < 0 || get_rows(&b, oA, opos, oq, onq, wc, &rs) || get_system(&b, oab, oB, oC, og, n_pose, nb, bw, &sy)) {
        release(&b);
        return NULL;
    }
    const double *rw = buf(&b, orw, rs.M * 2, 8, 0, "rw");
    const int64_t *rows = rw ? buf(&b, orows, R, 8, 0, "rows") : NULL;
    if (!rows || check_rows(rows, R, rs.M, rs.pos, rs.q, rs.nq, n_pose, nb, "camera_hessian")) {
        release(&b);
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    camera_rows(rs.A, rw, rows, R, rs.pos, rs.q, rs.nq, wc, n_pose, nb, bw, sy.ab, sy.B, sy.C, sy.g);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

/* The inverse of the damped 3x3 point block (row-major); 0 on success, 1 when it is not
 * positive definite (a leading minor <= 0) or not finite. */
static inline int inverse3(const double *H, const double *d, double lam, double *Hi)
{
    double a = H[0] + lam * d[0], b = H[1], c = H[2];
    double e = H[4] + lam * d[1], f = H[5];
    double i = H[8] + lam * d[2];
    double b2 = 0.5 * (b + H[3]), c2 = 0.5 * (c + H[6]), f2 = 0.5 * (f + H[7]);
    b = b2, c = c2, f = f2;
    double m1 = a, m2 = a * e - b * b;
    double A00 = e * i - f * f, A01 = c * f - b * i, A02 = b * f - c * e;
    double det = a * A00 + b * A01 + c * A02;
    if (!(m1 > 0.0) || !(m2 > 0.0) || !(det > 0.0) || !isfinite(det))
        return 1;
    double A11 = a * i - c * c, A12 = b * c - a * f, A22 = a * e - b * b;
    double s = 1.0 / det;
    Hi[0] = A00 * s, Hi[1] = A01 * s, Hi[2] = A02 * s;
    Hi[3] = A01 * s, Hi[4] = A11 * s, Hi[5] = A12 * s;
    Hi[6] = A02 * s, Hi[7] = A12 * s, Hi[8] = A22 * s;
    return 0;
}

typedef struct {
    int64_t q, n;
    double T[3 * 64]; /* sum of Y_b's border columns (3 x n) */
    double U[3 * 64]; /* sum of G_a's border columns (3 x n) */
} BorderBlock;

/* One thread's share of `schur`: every point, but only the entries of the pose block rows
 * [r0, r1) (band positions; the threads' row ranges are disjoint, so are the entries they
 * write): S -= G^T Hinv G and g -= G^T u straight into the band (column-major: the six entries of
 * a block column are contiguous), B's rows; the border block C, the border of g and the points'
 * Hinv, u are written by the thread with `border` set. */
typedef struct {
    const double *A, *Jx, *Hxx, *dx, *gx;
    const int64_t *rows, *seg, *pos, *q, *nq, *order;
    double lam;
    int64_t wc, n_pose, nb, bw, Lmax, Pe, r0, r1;
    int border;
    double *ab, *B, *C, *g, *Hinv, *u;
    int status;
} SchurWork;

/* The body of schur_work for row width wc; inlined with wc a constant for the common widths (the
 * loops over a row's columns then compile to fixed-length vector code). */
static inline __attribute__((always_inline)) void schur_rows(SchurWork *w, const int64_t wc)
{
    const int64_t n_pose = w->n_pose, nb = w->nb, bw = w->bw, r0 = w->r0, r1 = w->r1;
    const int64_t *rows = w->rows, *seg = w->seg, *pos = w->pos, *q = w->q, *nq = w->nq;
    double *ab = w->ab, *g = w->g;
    size_t Lm = (size_t)(w->Lmax > 0 ? w->Lmax : 1);
    double *G = malloc(sizeof(double) * Lm * 3 * wc * 2);
    BorderBlock *bb = malloc(sizeof(BorderBlock) * MAX_BORDER_BLOCKS);
    if (!G || !bb) {
        free(G), free(bb);
        w->status = 4;
        return;
    }
    double *Y = G + Lm * 3 * wc;
    for (int64_t pi = 0; pi < w->Pe; pi++) {
        int64_t p = w->order[pi];
        int64_t L = seg[p + 1] - seg[p];
        int mine = w->border;
        for (int64_t a = 0; a < L && !mine; a++) {
            int64_t pa = pos[rows[seg[p] + a]];
            mine = pa >= r0 && pa < r1;
        }
        if (!mine)
            continue;
        double Hi[9], up[3];
        if (inverse3(w->Hxx + 9 * p, w->dx + 3 * p, w->lam, Hi)) {
            w->status = 1;
            break;
        }
        const double *gp = w->gx + 3 * p;
        for (int i = 0; i < 3; i++)
            up[i] = Hi[3 * i] * gp[0] + Hi[3 * i + 1] * gp[1] + Hi[3 * i + 2] * gp[2];
        if (w->border) {
            memcpy(w->Hinv + 9 * p, Hi, sizeof Hi);
            memcpy(w->u + 3 * p, up, sizeof up);
        }
        int nbb = 0;
        /* G_a, Y_a = Hinv G_a, the right-hand side, the border sums */
        for (int64_t a = 0; a < L; a++) {
            int64_t t = seg[p] + a, m = rows[t];
            const double *J = w->Jx + 6 * t, *a0 = w->A + m * 2 * wc, *a1 = a0 + wc;
            double *Ga = G + a * 3 * wc, *Ya = Y + a * 3 * wc;
            for (int i = 0; i < 3; i++)
                for (int k = 0; k < wc; k++)
                    Ga[i * wc + k] = J[i] * a0[k] + J[3 + i] * a1[k];
            for (int i = 0; i < 3; i++)
                for (int k = 0; k < wc; k++)
                    Ya[i * wc + k] = Hi[3 * i] * Ga[k] + Hi[3 * i + 1] * Ga[wc + k] + Hi[3 * i + 2] * Ga[2 * wc + k];
            if (pos[m] >= r0 && pos[m] < r1)
                for (int k = 0; k < 6; k++)
                    g[pos[m] + k] -= Ga[k] * up[0] + Ga[wc + k] * up[1] + Ga[2 * wc + k] * up[2];
            if (q[m] >= 0 && nq[m] > 0) {
                int64_t n = nq[m] < wc - 6 ? nq[m] : wc - 6;
                if (w->border)
                    for (int k = 0; k < n; k++)
                        g[q[m] + k] -= Ga[6 + k] * up[0] + Ga[wc + 6 + k] * up[1] + Ga[2 * wc + 6 + k] * up[2];
                int j;
                for (j = 0; j < nbb; j++)
                    if (bb[j].q == q[m])
                        break;
                if (j == nbb) {
                    if (nbb == MAX_BORDER_BLOCKS) {
                        w->status = 3;
                        break;
                    }
                    bb[j].q = q[m], bb[j].n = n;
                    memset(bb[j].T, 0, sizeof(double) * 3 * n);
                    memset(bb[j].U, 0, sizeof(double) * 3 * n);
                    nbb++;
                }
                for (int i = 0; i < 3; i++)
                    for (int k = 0; k < n; k++) {
                        bb[j].T[i * n + k] += Ya[i * wc + 6 + k];
                        bb[j].U[i * n + k] += Ga[i * wc + 6 + k];
                    }
            }
        }
        if (w->status)
            break;
        /* pose-pose blocks (pa, pb), pa <= pb, pa in this thread's rows: column pb + j of the band
         * holds the rows pa .. pa + 5 contiguously; on a diagonal block (the pairs (a, b) and
         * (b, a) both count) its upper triangle only */
        for (int64_t a = 0; a < L; a++) {
            int64_t ma = rows[seg[p] + a], pa = pos[ma];
            if (pa < r0 || pa >= r1)
                continue;
            const double *restrict Ga = G + a * 3 * wc;
            for (int64_t c = 0; c < L; c++) {
                int64_t pb = pos[rows[seg[p] + c]];
                if (pb < pa)
                    continue;
                if (pb - pa + 5 > bw && pb != pa) {
                    w->status = 2;
                    continue;
                }
                const double *restrict Yb = Y + c * 3 * wc;
                if (pb != pa) {
                    for (int j = 0; j < 6; j++) {
                        const double y0 = Yb[j], y1 = Yb[wc + j], y2 = Yb[2 * wc + j];
                        double *restrict col = ab + (pb + j) * (bw + 1) + bw - (pb + j) + pa; /* rows pa .. */
                        for (int i = 0; i < 6; i++)
                            col[i] -= Ga[i] * y0 + Ga[wc + i] * y1 + Ga[2 * wc + i] * y2;
                    }
                } else {
                    for (int j = 0; j < 6; j++) {
                        const double y0 = Yb[j], y1 = Yb[wc + j], y2 = Yb[2 * wc + j];
                        double *restrict col = ab + (pb + j) * (bw + 1) + bw - j; /* rows pa .. pa + j */
                        for (int i = 0; i <= j; i++)
                            col[i] -= Ga[i] * y0 + Ga[wc + i] * y1 + Ga[2 * wc + i] * y2;
                    }
                }
            }
            /* pose-border: G_a(pose)^T T_q */
            for (int j = 0; j < nbb; j++) {
                int64_t n = bb[j].n, cq = bb[j].q - n_pose;
                for (int i = 0; i < 6; i++) {
                    double g0 = Ga[i], g1 = Ga[wc + i], g2 = Ga[2 * wc + i];
                    double *row = w->B + (pa + i) * nb + cq;
                    for (int k = 0; k < n; k++)
                        row[k] -= g0 * bb[j].T[k] + g1 * bb[j].T[n + k] + g2 * bb[j].T[2 * n + k];
                }
            }
        }
        /* border-border: U_q1^T T_q2 */
        if (w->border)
            for (int j1 = 0; j1 < nbb; j1++)
                for (int j2 = 0; j2 < nbb; j2++) {
                    int64_t n1 = bb[j1].n, n2 = bb[j2].n;
                    for (int i = 0; i < n1; i++) {
                        double *row = w->C + (bb[j1].q - n_pose + i) * nb + (bb[j2].q - n_pose);
                        for (int k = 0; k < n2; k++)
                            row[k] -= bb[j1].U[i] * bb[j2].T[k] + bb[j1].U[n1 + i] * bb[j2].T[n2 + k] +
                                      bb[j1].U[2 * n1 + i] * bb[j2].T[2 * n2 + k];
                    }
                }
    }
    free(G), free(bb);
}

/* One thread's share (SchurWork); wc specialised for the poses alone and with up to 6 intrinsics. */
MULTIVERSION static void *schur_work(void *arg)
{
    SchurWork *w = arg;
    switch (w->wc) {
    case 6: schur_rows(w, 6); break;
    case 9: schur_rows(w, 9); break;
    case 10: schur_rows(w, 10); break;
    case 11: schur_rows(w, 11); break;
    case 12: schur_rows(w, 12); break;
    default: schur_rows(w, w->wc);
    }
    return NULL;
}

#define MAX_THREADS 16

/* schur(A, Jx, rows, seg, order, Hxx, diag_x, lam, gx, pos, q, nq, wc, n_pose, nb, bw, n_threads, ab,
 *       B, C, g, Hinv, u):
 * for every eliminated point: Hinv_p, u_p, and S -= G^T Hinv G, g -= G^T u (module comment), the
 * points taken in `order` (a permutation: points seeing nearby poses one after the other keep the
 * band columns they write in cache); with n_threads > 1 (pthreads, the GIL released) each thread
 * writes the entries of its own range of pose rows, the ranges cut where the observations'
 * positions are split evenly. bw + 1 must be a multiple of 6. Returns 0; 1 when a damped point
 * block is not positive definite; 2 when an entry falls outside the band; 3 when a point is seen
 * through more than MAX_BORDER_BLOCKS cameras; 4 when memory ran out. */
static PyObject *schur(PyObject *self, PyObject *args)
{
    PyObject *oA, *oJ, *orows, *oseg, *oord, *oH, *od, *ogx, *opos, *oq, *onq, *oab, *oB, *oC, *og, *oHi, *ou;
    double lam;
    Py_ssize_t wc, n_pose, nb, bw, n_threads;
    Bufs b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOOOOdOOOOnnnnnOOOOOO", &oA, &oJ, &orows, &oseg, &oord, &oH, &od, &lam, &ogx, &opos,
                          &oq, &onq, &wc, &n_pose, &nb, &bw, &n_threads, &oab, &oB, &oC, &og, &oHi, &ou))
        return NULL;
    if (wc < 6 || wc > 64 || n_pose < 0 || nb < 0 || bw < 0 || (bw + 1) % 6 || n_pose % 6) {
        PyErr_SetString(PyExc_ValueError, "schur: bad dimensions");
        return NULL;
    }
    if (n_threads < 1)
        n_threads = 1;
    if (n_threads > MAX_THREADS)
        n_threads = MAX_THREADS;
    Rows rw;
    Points pt;
    if (get_rows(&b, oA, opos, oq, onq, wc, &rw) || get_points(&b, oJ, orows, oseg, "schur", &pt)) {
        release(&b);
        return NULL;
    }
    const double *A = rw.A, *Jx = pt.Jx;
    const int64_t *pos = rw.pos, *q = rw.q, *nq = rw.nq, *rows = pt.rows, *seg = pt.seg;
    Py_ssize_t M = rw.M, Me = pt.Me, Pe = pt.Pe;
    const int64_t *order = buf(&b, oord, Pe, 8, 0, "order");
    const double *Hxx = order ? buf(&b, oH, Pe * 9, 8, 0, "Hxx") : NULL;
    const double *dx = Hxx ? buf(&b, od, Pe * 3, 8, 0, "diag_x") : NULL;
    const double *gx = dx ? buf(&b, ogx, Pe * 3, 8, 0, "gx") : NULL;
    System sy;
    double *Hinv = gx && !get_system(&b, oab, oB, oC, og, n_pose, nb, bw, &sy) ? buf(&b, oHi, Pe * 9, 8, 1, "Hinv") : NULL;
    double *ab = Hinv ? sy.ab : NULL, *Bm = Hinv ? sy.B : NULL, *Cm = Hinv ? sy.C : NULL, *g = Hinv ? sy.g : NULL;
    double *u = Hinv ? buf(&b, ou, Pe * 3, 8, 1, "u") : NULL;
    if (!u) {
        release(&b);
        return NULL;
    }
    int64_t Lmax = 0;
    for (Py_ssize_t p = 0; p < Pe; p++)
        if (seg[p + 1] - seg[p] > Lmax)
            Lmax = seg[p + 1] - seg[p];
    if (check_rows(rows, Me, M, pos, q, nq, n_pose, nb, "schur")) {
        release(&b);
        return NULL;
    }
    {
        char *seen = calloc((size_t)Pe + 1, 1);
        int bad = seen == NULL;
        for (Py_ssize_t i = 0; i < Pe && !bad; i++) {
            bad = order[i] < 0 || order[i] >= Pe || seen[order[i]];
            if (!bad)
                seen[order[i]] = 1;
        }
        free(seen);
        if (bad) {
            release(&b);
            PyErr_SetString(PyExc_ValueError, "schur: order is not a permutation of the points");
            return NULL;
        }
    }
    SchurWork work[MAX_THREADS];
    int status = 0;
    Py_BEGIN_ALLOW_THREADS
    /* the row ranges: cuts at block boundaries where the observations' pose positions split evenly */
    int64_t *cnt = calloc((size_t)(n_pose / 6) + 1, sizeof(int64_t));
    int64_t cuts[MAX_THREADS + 1];
    cuts[0] = 0;
    for (int k = 1; k <= n_threads; k++)
        cuts[k] = n_pose;
    if (cnt && n_threads > 1) {
        int64_t total = 0;
        for (Py_ssize_t t = 0; t < Me; t++)
            if (pos[rows[t]] >= 0)
                cnt[pos[rows[t]] / 6]++, total++;
        int64_t acc = 0;
        int k = 1;
        for (int64_t I = 0; I < n_pose / 6 && k < n_threads; I++) {
            acc += cnt[I];
            while (k < n_threads && acc >= total * k / n_threads)
                cuts[k++] = 6 * (I + 1);
        }
    } else {
        n_threads = 1;
    }
    free(cnt);
    for (int k = 0; k < n_threads; k++) {
        SchurWork wk = {A, Jx, Hxx, dx, gx, rows, seg, pos, q, nq, order, lam, wc, n_pose, nb, bw, Lmax, Pe,
                        cuts[k], cuts[k + 1], k == 0, ab, Bm, Cm, g, Hinv, u, 0};
        work[k] = wk;
    }
    pthread_t tid[MAX_THREADS];
    int started[MAX_THREADS] = {0};
    for (int k = 1; k < n_threads; k++)
        started[k] = pthread_create(&tid[k], NULL, schur_work, &work[k]) == 0;
    schur_work(&work[0]);
    for (int k = 1; k < n_threads; k++) {
        if (started[k])
            pthread_join(tid[k], NULL);
        else
            schur_work(&work[k]);
    }
    for (int k = 0; k < n_threads; k++)
        if (work[k].status && (!status || work[k].status < status))
            status = work[k].status;
    Py_END_ALLOW_THREADS
    release(&b);
    return PyLong_FromLong(status);
}

/* back_substitute(A, Jx, rows, seg, Hinv, u, pos, q, nq, wc, z, dx):
 * dx_p = -(u_p + Hinv_p sum_{a in p} G_a z_a) for every eliminated point (z: the camera-side
 * step in band order, n_pose + nb). */
static PyObject *back_substitute(PyObject *self, PyObject *args)
{
    PyObject *oA, *oJ, *orows, *oseg, *oHi, *ou, *opos, *oq, *onq, *oz, *odx;
    Py_ssize_t wc;
    Bufs b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOOOOOOnOO", &oA, &oJ, &orows, &oseg, &oHi, &ou, &opos, &oq, &onq, &wc, &oz, &odx))
        return NULL;
    if (wc < 6 || wc > 64) {
        PyErr_SetString(PyExc_ValueError, "back_substitute: bad dimensions");
        return NULL;
    }
    Rows rw;
    Points pt;
    Py_ssize_t Dz = n_items(oz, 8);
    if (Dz < 0 || get_rows(&b, oA, opos, oq, onq, wc, &rw) || get_points(&b, oJ, orows, oseg, "back_substitute", &pt)) {
        release(&b);
        return NULL;
    }
    const double *A = rw.A, *Jx = pt.Jx;
    const int64_t *pos = rw.pos, *q = rw.q, *nq = rw.nq, *rows = pt.rows, *seg = pt.seg;
    Py_ssize_t M = rw.M, Me = pt.Me, Pe = pt.Pe;
    const double *Hinv = buf(&b, oHi, Pe * 9, 8, 0, "Hinv");
    const double *u = Hinv ? buf(&b, ou, Pe * 3, 8, 0, "u") : NULL;
    const double *z = u ? buf(&b, oz, Dz, 8, 0, "z") : NULL;
    double *dx = z ? buf(&b, odx, Pe * 3, 8, 1, "dx") : NULL;
    if (!dx) {
        release(&b);
        return NULL;
    }
    for (Py_ssize_t t = 0; t < Me; t++) {
        int64_t m = rows[t];
        if (m < 0 || m >= M || pos[m] + 6 > Dz || (q[m] >= 0 && q[m] + nq[m] > Dz)) {
            release(&b);
            PyErr_SetString(PyExc_ValueError, "back_substitute: index out of range");
            return NULL;
        }
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t p = 0; p < Pe; p++) {
        double w[3] = {0.0, 0.0, 0.0};
        for (int64_t t = seg[p]; t < seg[p + 1]; t++) {
            int64_t m = rows[t];
            const double *a0 = A + m * 2 * wc, *a1 = a0 + wc, *J = Jx + 6 * t;
            double t0 = 0.0, t1 = 0.0;
            if (pos[m] >= 0)
                for (int k = 0; k < 6; k++)
                    t0 += a0[k] * z[pos[m] + k], t1 += a1[k] * z[pos[m] + k];
            if (q[m] >= 0) {
                int64_t n = nq[m] < wc - 6 ? nq[m] : wc - 6;
                for (int k = 0; k < n; k++)
                    t0 += a0[6 + k] * z[q[m] + k], t1 += a1[6 + k] * z[q[m] + k];
            }
            for (int i = 0; i < 3; i++)
                w[i] += J[i] * t0 + J[3 + i] * t1;
        }
        const double *Hi = Hinv + 9 * p;
        for (int i = 0; i < 3; i++)
            dx[3 * p + i] = -(u[3 * p + i] + Hi[3 * i] * w[0] + Hi[3 * i + 1] * w[1] + Hi[3 * i + 2] * w[2]);
    }
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

/* pose_pairs(blk, seg, n_blk): the distinct pairs (i < j) of pose blocks that observe a common
 * eliminated point (blk: the pose block of each eliminated row in point order, -1 for a held
 * pose; seg: the points' row segments), as bytes of int64 pairs. */
static PyObject *pose_pairs(PyObject *self, PyObject *args)
{
    PyObject *oblk, *oseg;
    Py_ssize_t n_blk;
    Bufs b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOn", &oblk, &oseg, &n_blk))
        return NULL;
    Py_ssize_t Me = n_items(oblk, 8);
    if (Me < 0)
        return NULL;
    Py_ssize_t Pe = n_items(oseg, 8) - 1;
    if (Pe < -1)
        return NULL;
    if (n_blk < 0 || n_blk > MAX_POSE_BLOCKS || Pe < 0) {
        PyErr_SetString(PyExc_ValueError, "pose_pairs: bad dimensions");
        return NULL;
    }
    const int64_t *blk = buf(&b, oblk, Me, 8, 0, "blk");
    const int64_t *seg = blk ? get_segments(&b, oseg, Pe, Me, "pose_pairs") : NULL;
    if (!seg) {
        release(&b);
        return NULL;
    }
    for (Py_ssize_t t = 0; t < Me; t++)
        if (blk[t] >= n_blk) {
            release(&b);
            PyErr_SetString(PyExc_ValueError, "pose_pairs: block index out of range");
            return NULL;
        }
    size_t nbits = (size_t)n_blk * (size_t)n_blk;
    uint8_t *bits = calloc(nbits / 8 + 1, 1);
    if (!bits) {
        release(&b);
        return PyErr_NoMemory();
    }
    size_t count = 0;
    for (Py_ssize_t p = 0; p < Pe; p++)
        for (int64_t s1 = seg[p]; s1 < seg[p + 1]; s1++)
            for (int64_t s2 = s1 + 1; s2 < seg[p + 1]; s2++) {
                int64_t i = blk[s1], j = blk[s2];
                if (i < 0 || j < 0 || i == j)
                    continue;
                if (i > j) {
                    int64_t tmp = i;
                    i = j, j = tmp;
                }
                size_t k = (size_t)i * n_blk + j;
                if (!(bits[k >> 3] & (1u << (k & 7)))) {
                    bits[k >> 3] |= (uint8_t)(1u << (k & 7));
                    count++;
                }
            }
    PyObject *out = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)(count * 2 * sizeof(int64_t)));
    if (out) {
        int64_t *o = (int64_t *)PyBytes_AS_STRING(out);
        size_t w = 0;
        for (int64_t i = 0; i < n_blk; i++)
            for (int64_t j = i + 1; j < n_blk; j++) {
                size_t k = (size_t)i * n_blk + j;
                if (bits[k >> 3] & (1u << (k & 7)))
                    o[w++] = i, o[w++] = j;
            }
    }
    free(bits);
    release(&b);
    return out;
}

/* project_observations(params, row_cam, R, t, X, obs_image, obs_point, obs_pixels, Rp, dRp_dx,
 *                      dRp_dy, with_jac, res, valid, x_cam, J_pose, J_point, J_intr):
 * the sphere model of calib.camera.sphere.project_in_cam for every observation row m (camera
 * row_cam[m], image obs_image[m], point obs_point[m]): x_cam = R_i X_j + t_i (cam_from_world), s =
 * x_cam / |x_cam|, p = R_p (s + xi e_z) (Puig et al. 2011, eq. 5 with the tilt of Sect. 3.3), m =
 * p_xy / p_z, m' = distort(m) (eqs. 20-21), pixel = (fx m'_x + skew m'_y + cx, fy m'_y + cy);
 * res = pixel - obs_pixels, valid where p_z > 1e-9, 0 < |x_cam| < inf and res is finite. with_jac: J_point
 * (2 x 3) = d pixel / d X (world), J_pose (2 x 6) = d pixel / d (rotation, translation) of the
 * right perturbation of world_from_cam (rows (d x x_cam, -d) for d = d pixel / d x_cam), J_intr
 * (2 x 12) = d pixel / d params. Rp, dRp_dx, dRp_dy (n_cam, 3, 3): each camera's tilt matrix and
 * its derivatives (calib.camera.sphere.tilt_matrix). Rows that are not valid may hold non-finite
 * values. */
MULTIVERSION static void project_rows(Py_ssize_t M, const double *params, const int64_t *row_cam, const double *R, const double *t,
                         const double *X, const int64_t *oi, const int64_t *op, const double *uv, const double *Rp_all,
                         const double *dX_all, const double *dY_all, int with_jac, double *res, uint8_t *valid,
                         double *x_cam, double *J_pose, double *J_point, double *J_intr)
{
    for (Py_ssize_t m = 0; m < M; m++) {
        const int64_t c = row_cam[m], i = oi[m], j = op[m];
        const double *P = params + 12 * c, *Ri = R + 9 * i, *ti = t + 3 * i, *Xj = X + 3 * j;
        const double *Rp = Rp_all + 9 * c;
        const double xi = P[0], fx = P[1], fy = P[2], cx = P[3], cy = P[4], sk = P[5];
        const double k1 = P[6], k2 = P[7], p1 = P[8], p2 = P[9];
        double xc[3];
        for (int r = 0; r < 3; r++)
            xc[r] = Ri[3 * r] * Xj[0] + Ri[3 * r + 1] * Xj[1] + Ri[3 * r + 2] * Xj[2] + ti[r];
        double norm = sqrt(xc[0] * xc[0] + xc[1] * xc[1] + xc[2] * xc[2]), inv_norm = 1.0 / norm;
        double s[3] = {xc[0] * inv_norm, xc[1] * inv_norm, xc[2] * inv_norm};
        double a[3] = {s[0], s[1], s[2] + xi};
        double p[3];
        for (int r = 0; r < 3; r++)
            p[r] = Rp[3 * r] * a[0] + Rp[3 * r + 1] * a[1] + Rp[3 * r + 2] * a[2];
        valid[m] = p[2] > 1e-9 && norm > 0 && isfinite(norm);
        double inv_z = 1.0 / p[2];
        double mx = p[0] * inv_z, my = p[1] * inv_z;
        double r2 = mx * mx + my * my, radial = 1 + k1 * r2 + k2 * r2 * r2;
        double xd = mx * radial + 2 * p1 * mx * my + p2 * (r2 + 2 * mx * mx);
        double yd = my * radial + p1 * (r2 + 2 * my * my) + 2 * p2 * mx * my;
        res[2 * m] = fx * xd + sk * yd + cx - uv[2 * m];
        res[2 * m + 1] = fy * yd + cy - uv[2 * m + 1];
        valid[m] = valid[m] && isfinite(res[2 * m]) && isfinite(res[2 * m + 1]);
        x_cam[3 * m] = xc[0], x_cam[3 * m + 1] = xc[1], x_cam[3 * m + 2] = xc[2];
        if (!with_jac)
            continue;
        double drad = 2 * k1 + 4 * k2 * r2;
        double J00 = radial + mx * drad * mx + 2 * p1 * my + 6 * p2 * mx;
        double J01 = mx * drad * my + 2 * p1 * mx + 2 * p2 * my;
        double J10 = my * drad * mx + 2 * p1 * mx + 2 * p2 * my;
        double J11 = radial + my * drad * my + 6 * p1 * my + 2 * p2 * mx;
        double Jm[2][2] = {{fx * J00 + sk * J10, fx * J01 + sk * J11}, {fy * J10, fy * J11}};
        double Jp[2][3], Ja[2][3], Jx[2][3];
        for (int r = 0; r < 2; r++) {
            Jp[r][0] = Jm[r][0] * inv_z;
            Jp[r][1] = Jm[r][1] * inv_z;
            Jp[r][2] = -(Jm[r][0] * mx + Jm[r][1] * my) * inv_z;
            for (int k = 0; k < 3; k++)
                Ja[r][k] = Jp[r][0] * Rp[k] + Jp[r][1] * Rp[3 + k] + Jp[r][2] * Rp[6 + k];
            double js = Ja[r][0] * s[0] + Ja[r][1] * s[1] + Ja[r][2] * s[2];
            for (int k = 0; k < 3; k++)
                Jx[r][k] = (Ja[r][k] - js * s[k]) * inv_norm;
        }
        double *jp = J_pose + 12 * m, *jx = J_point + 6 * m, *ji = J_intr + 24 * m;
        for (int r = 0; r < 2; r++) {
            const double *d = Jx[r];
            jp[6 * r + 0] = d[1] * xc[2] - d[2] * xc[1];
            jp[6 * r + 1] = d[2] * xc[0] - d[0] * xc[2];
            jp[6 * r + 2] = d[0] * xc[1] - d[1] * xc[0];
            jp[6 * r + 3] = -d[0], jp[6 * r + 4] = -d[1], jp[6 * r + 5] = -d[2];
            for (int k = 0; k < 3; k++)
                jx[3 * r + k] = d[0] * Ri[k] + d[1] * Ri[3 + k] + d[2] * Ri[6 + k];
        }
        double x2y = 2 * mx * my;
        double Jd[2][4] = {{mx * r2, mx * r2 * r2, x2y, r2 + 2 * mx * mx}, {my * r2, my * r2 * r2, r2 + 2 * my * my, x2y}};
        const double *dX = dX_all + 9 * c, *dY = dY_all + 9 * c;
        double ax[3], ay[3];
        for (int r = 0; r < 3; r++) {
            ax[r] = dX[3 * r] * a[0] + dX[3 * r + 1] * a[1] + dX[3 * r + 2] * a[2];
            ay[r] = dY[3 * r] * a[0] + dY[3 * r + 1] * a[1] + dY[3 * r + 2] * a[2];
        }
        for (int r = 0; r < 2; r++) {
            double *row = ji + 12 * r;
            row[0] = Ja[r][2];
            row[1] = r == 0 ? xd : 0.0;
            row[2] = r == 1 ? yd : 0.0;
            row[3] = r == 0 ? 1.0 : 0.0;
            row[4] = r == 1 ? 1.0 : 0.0;
            row[5] = r == 0 ? yd : 0.0;
            for (int k = 0; k < 4; k++)
                row[6 + k] = r == 0 ? fx * Jd[0][k] + sk * Jd[1][k] : fy * Jd[1][k];
            row[10] = Jp[r][0] * ax[0] + Jp[r][1] * ax[1] + Jp[r][2] * ax[2];
            row[11] = Jp[r][0] * ay[0] + Jp[r][1] * ay[1] + Jp[r][2] * ay[2];
        }
    }
}

static PyObject *project_observations(PyObject *self, PyObject *args)
{
    PyObject *oP, *oc, *oR, *ot, *oX, *oi, *op, *ouv, *oRp, *odx, *ody, *ores, *ov, *oxc, *oJp, *oJx, *oJi;
    int with_jac;
    Bufs b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOOpOOOOOO", &oP, &oc, &oR, &ot, &oX, &oi, &op, &ouv, &oRp, &odx, &ody,
                          &with_jac, &ores, &ov, &oxc, &oJp, &oJx, &oJi))
        return NULL;
    Py_ssize_t n[4]; /* cameras, images, points, rows */
    PyObject *sized[4] = {oP, oR, oX, oc};
    Py_ssize_t per[4] = {12 * 8, 9 * 8, 3 * 8, 8};
    for (int k = 0; k < 4; k++) {
        if ((n[k] = n_items(sized[k], per[k])) < 0)
            return NULL;
    }
    Py_ssize_t nc = n[0], ni = n[1], np_ = n[2], M = n[3];
    const double *P = buf(&b, oP, nc * 12, 8, 0, "params");
    const int64_t *cam = P ? buf(&b, oc, M, 8, 0, "row_cam") : NULL;
    const double *R = cam ? buf(&b, oR, ni * 9, 8, 0, "R") : NULL;
    const double *t = R ? buf(&b, ot, ni * 3, 8, 0, "t") : NULL;
    const double *X = t ? buf(&b, oX, np_ * 3, 8, 0, "X") : NULL;
    const int64_t *oim = X ? buf(&b, oi, M, 8, 0, "obs_image") : NULL;
    const int64_t *opt = oim ? buf(&b, op, M, 8, 0, "obs_point") : NULL;
    const double *uv = opt ? buf(&b, ouv, M * 2, 8, 0, "obs_pixels") : NULL;
    const double *Rp = uv ? buf(&b, oRp, nc * 9, 8, 0, "Rp") : NULL;
    const double *dX = Rp ? buf(&b, odx, nc * 9, 8, 0, "dRp_dx") : NULL;
    const double *dY = dX ? buf(&b, ody, nc * 9, 8, 0, "dRp_dy") : NULL;
    double *res = dY ? buf(&b, ores, M * 2, 8, 1, "res") : NULL;
    uint8_t *valid = res ? buf(&b, ov, M, 1, 1, "valid") : NULL;
    double *xc = valid ? buf(&b, oxc, M * 3, 8, 1, "x_cam") : NULL;
    double *Jp = xc ? buf(&b, oJp, with_jac ? M * 12 : 0, 8, 1, "J_pose") : NULL;
    double *Jx = (xc && (Jp || !with_jac)) ? buf(&b, oJx, with_jac ? M * 6 : 0, 8, 1, "J_point") : NULL;
    double *Ji = (xc && (Jx || !with_jac)) ? buf(&b, oJi, with_jac ? M * 24 : 0, 8, 1, "J_intr") : NULL;
    if (!xc || PyErr_Occurred()) {
        release(&b);
        return NULL;
    }
    for (Py_ssize_t m = 0; m < M; m++)
        if (cam[m] < 0 || cam[m] >= nc || oim[m] < 0 || oim[m] >= ni || opt[m] < 0 || opt[m] >= np_) {
            release(&b);
            PyErr_Format(PyExc_ValueError, "project_observations: row %zd refers to a missing camera, image or point", m);
            return NULL;
        }
    Py_BEGIN_ALLOW_THREADS
    project_rows(M, P, cam, R, t, X, oim, opt, uv, Rp, dX, dY, with_jac, res, valid, xc, Jp, Jx, Ji);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

/* point_blocks(Jx, rw, seg, Hxx, gx): per eliminated point p the 3x3 information and gradient of
 * its rows seg[p] .. seg[p + 1] - 1: Hxx_p = sum_a Jx_a^T Jx_a, gx_p = sum_a Jx_a^T rw_a (Jx (Me, 2,
 * 3) and rw (Me, 2) in the segments' row order). */
static PyObject *point_blocks(PyObject *self, PyObject *args)
{
    PyObject *oJ, *orw, *oseg, *oH, *og;
    Bufs b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOO", &oJ, &orw, &oseg, &oH, &og))
        return NULL;
    Py_ssize_t Pe = n_items(oseg, 8) - 1;
    if (Pe < -1)
        return NULL;
    Py_ssize_t Me = n_items(orw, 16);
    if (Me < 0)
        return NULL;
    if (Pe < 0) {
        PyErr_SetString(PyExc_ValueError, "point_blocks: no segments");
        return NULL;
    }
    const double *J = buf(&b, oJ, Me * 6, 8, 0, "Jx");
    const double *rw = J ? buf(&b, orw, Me * 2, 8, 0, "rw") : NULL;
    const int64_t *seg = rw ? get_segments(&b, oseg, Pe, Me, "point_blocks") : NULL;
    double *H = seg ? buf(&b, oH, Pe * 9, 8, 1, "Hxx") : NULL;
    double *g = H ? buf(&b, og, Pe * 3, 8, 1, "gx") : NULL;
    if (!g) {
        release(&b);
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t p = 0; p < Pe; p++) {
        double h[9] = {0}, gg[3] = {0};
        for (int64_t t = seg[p]; t < seg[p + 1]; t++) {
            const double *j0 = J + 6 * t, *j1 = j0 + 3, r0 = rw[2 * t], r1 = rw[2 * t + 1];
            for (int i = 0; i < 3; i++) {
                for (int k = 0; k < 3; k++)
                    h[3 * i + k] += j0[i] * j0[k] + j1[i] * j1[k];
                gg[i] += j0[i] * r0 + j1[i] * r1;
            }
        }
        memcpy(H + 9 * p, h, sizeof h);
        memcpy(g + 3 * p, gg, sizeof gg);
    }
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

/* retract_poses(R, t, xi, images): cam_from_world (R (n, 3, 3), t (n, 3), updated in place) of the
 * images moved by the right perturbation of world_from_cam T_wc' = T_wc Exp(xi_k), xi (K, 6) =
 * (omega, v) per image images[k] (GTSAM's Pose3 retract, the SE(3) exponential R_e = exp(omega),
 * t_e = J_l(omega) v, with the series of its coefficients to theta^2 below theta = 1e-4):
 * R' = R_e^T R, t' = R_e^T (t - t_e). */
static PyObject *retract_poses(PyObject *self, PyObject *args)
{
    PyObject *oR, *ot, *oxi, *oim;
    Bufs b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOO", &oR, &ot, &oxi, &oim))
        return NULL;
    Py_ssize_t n = n_items(oR, 9 * 8), K = n_items(oim, 8);
    if (n < 0 || K < 0)
        return NULL;
    double *R = buf(&b, oR, n * 9, 8, 1, "R");
    double *t = R ? buf(&b, ot, n * 3, 8, 1, "t") : NULL;
    const double *xi = t ? buf(&b, oxi, K * 6, 8, 0, "xi") : NULL;
    const int64_t *im = xi ? buf(&b, oim, K, 8, 0, "images") : NULL;
    if (!im) {
        release(&b);
        return NULL;
    }
    for (Py_ssize_t k = 0; k < K; k++)
        if (im[k] < 0 || im[k] >= n) {
            release(&b);
            PyErr_Format(PyExc_ValueError, "retract_poses: image %lld outside the %zd poses", (long long)im[k], n);
            return NULL;
        }
    for (Py_ssize_t k = 0; k < K; k++) {
        const double *w = xi + 6 * k, *v = w + 3;
        double th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], th = sqrt(th2), a, bb, c;
        if (th < 1e-4) {
            a = 1.0 - th2 / 6.0, bb = 0.5 - th2 / 24.0, c = 1.0 / 6.0 - th2 / 120.0;
        } else {
            double sn = sin(th), cs = cos(th);
            a = sn / th, bb = (1.0 - cs) / th2, c = (th - sn) / (th2 * th);
        }
        /* K = [w]_x, K^2 = w w^T - th^2 I */
        double Km[9] = {0, -w[2], w[1], w[2], 0, -w[0], -w[1], w[0], 0}, K2[9], Re[9], V[9];
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                K2[3 * i + j] = w[i] * w[j] - (i == j ? th2 : 0.0);
        for (int e = 0; e < 9; e++) {
            double I = (e % 4 == 0) ? 1.0 : 0.0;
            Re[e] = I + a * Km[e] + bb * K2[e];
            V[e] = I + bb * Km[e] + c * K2[e];
        }
        double *Ri = R + 9 * im[k], *ti = t + 3 * im[k], Rn[9], d[3];
        for (int i = 0; i < 3; i++)
            d[i] = ti[i] - (V[3 * i] * v[0] + V[3 * i + 1] * v[1] + V[3 * i + 2] * v[2]);
        for (int i = 0; i < 3; i++) { /* R_e^T: row i of it is column i of R_e */
            for (int j = 0; j < 3; j++)
                Rn[3 * i + j] = Re[i] * Ri[j] + Re[3 + i] * Ri[3 + j] + Re[6 + i] * Ri[6 + j];
            ti[i] = Re[i] * d[0] + Re[3 + i] * d[1] + Re[6 + i] * d[2];
        }
        memcpy(Ri, Rn, sizeof Rn);
    }
    release(&b);
    Py_RETURN_NONE;
}

/* whiten_rows(J_pose, J_point, J_intr, s, pose_free, cam, index, wc, A, Jx): the whitened rows of
 * the normal equations (omnisfm.bundle.schur.NormalEquations), per observation row m
 *   A[m]  = s_m [pose_free_m J_pose[m] | J_intr[m][:, index[cam[m]]]]  (2 x wc; -1 in index and
 *           the columns beyond it: 0),
 *   Jx[m] = s_m J_point[m]                                               (2 x 3)
 * with J_pose (M, 2, 6), J_point (M, 2, 3), J_intr (M, 2, 12), s and pose_free (M,), cam (M,)
 * int64 and index (n_cam, wc - 6) int64 (camera c's free intrinsics, indices into the 12). */
static PyObject *whiten_rows(PyObject *self, PyObject *args)
{
    PyObject *oJp, *oJx, *oJi, *os, *of, *oc, *oidx, *oA, *oX;
    Py_ssize_t wc;
    Bufs b = {.n = 0};
    if (!PyArg_ParseTuple(args, "OOOOOOOnOO", &oJp, &oJx, &oJi, &os, &of, &oc, &oidx, &wc, &oA, &oX))
        return NULL;
    if (wc < 6 || wc > 64) {
        PyErr_SetString(PyExc_ValueError, "whiten_rows: bad dimensions");
        return NULL;
    }
    Py_ssize_t M = n_items(os, 8), ni = wc - 6;
    Py_ssize_t nc = ni ? n_items(oidx, 8 * ni) : 0;
    if (M < 0 || nc < 0)
        return NULL;
    const double *Jp = buf(&b, oJp, M * 12, 8, 0, "J_pose");
    const double *Jx = Jp ? buf(&b, oJx, M * 6, 8, 0, "J_point") : NULL;
    const double *Ji = Jx ? buf(&b, oJi, M * 24, 8, 0, "J_intr") : NULL;
    const double *sw = Ji ? buf(&b, os, M, 8, 0, "s") : NULL;
    const double *pf = sw ? buf(&b, of, M, 8, 0, "pose_free") : NULL;
    const int64_t *cam = pf ? buf(&b, oc, M, 8, 0, "cam") : NULL;
    const int64_t *idx = cam ? buf(&b, oidx, nc * ni, 8, 0, "index") : NULL;
    double *A = idx ? buf(&b, oA, M * 2 * wc, 8, 1, "A") : NULL;
    double *X = A ? buf(&b, oX, M * 6, 8, 1, "Jx") : NULL;
    if (!X) {
        release(&b);
        return NULL;
    }
    for (Py_ssize_t k = 0; k < nc * ni; k++)
        if (idx[k] < -1 || idx[k] >= 12) {
            release(&b);
            PyErr_SetString(PyExc_ValueError, "whiten_rows: index outside the 12 intrinsics");
            return NULL;
        }
    for (Py_ssize_t m = 0; m < M && ni; m++)
        if (cam[m] < 0 || cam[m] >= nc) {
            release(&b);
            PyErr_Format(PyExc_ValueError, "whiten_rows: row %zd refers to a missing camera", m);
            return NULL;
        }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t m = 0; m < M; m++) {
        double sm = sw[m], sp = sw[m] * pf[m];
        const int64_t *ix = ni ? idx + cam[m] * ni : NULL;
        for (int r = 0; r < 2; r++) {
            double *a = A + (m * 2 + r) * wc;
            const double *jp = Jp + (m * 2 + r) * 6, *ji = Ji + (m * 2 + r) * 12, *jx = Jx + (m * 2 + r) * 3;
            for (int k = 0; k < 6; k++)
                a[k] = sp * jp[k];
            for (Py_ssize_t k = 0; k < ni; k++)
                a[6 + k] = ix[k] >= 0 ? sm * ji[ix[k]] : 0.0;
            for (int k = 0; k < 3; k++)
                X[(m * 2 + r) * 3 + k] = sm * jx[k];
        }
    }
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"retract_poses", retract_poses, METH_VARARGS, "cam_from_world moved by GTSAM's Pose3 retract of world_from_cam."},
    {"whiten_rows", whiten_rows, METH_VARARGS, "The whitened camera-side and point Jacobian rows."},
    {"point_blocks", point_blocks, METH_VARARGS, "Per point the 3x3 information and gradient of its rows."},
    {"project_observations", project_observations, METH_VARARGS, "Residuals and Jacobians of the observation rows."},
    {"camera_hessian", camera_hessian, METH_VARARGS, "S += A^T A, g += A^T r over observation rows (band storage)."},
    {"schur", schur, METH_VARARGS, "S -= W^T Hxx^-1 W, g -= W^T Hxx^-1 gx for a range of points (band storage)."},
    {"back_substitute", back_substitute, METH_VARARGS, "dx = -(u + Hxx^-1 W d) for every eliminated point."},
    {"pose_pairs", pose_pairs, METH_VARARGS, "Distinct pose-block pairs that share an eliminated point."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels",
                                    "Compiled kernels of the bundle adjustment (omnisfm.bundle.factor, omnisfm.bundle.banded).", -1,
                                    methods};

PyMODINIT_FUNC PyInit__kernels(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m && (PyModule_AddIntConstant(m, "MAX_BORDER_BLOCKS", MAX_BORDER_BLOCKS) < 0 ||
              PyModule_AddIntConstant(m, "MAX_POSE_BLOCKS", MAX_POSE_BLOCKS) < 0)) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
