/* What both QP drivers share (flight/hpipm_qp.c, flight/riccati_qp.c): the compiled QP-data function
 * and the per-stage data it fills through the index maps of flight/hpipm_direct.py, which prepends
 * this file to either driver. Stage k's dense blocks A, B, C, D (column-major) sit at
 * blk + blk_off[4k .. 4k+3]; b holds the dynamics offsets, lg/ug the general rows' bounds.
 */
#include <stdlib.h>
#include <string.h>

#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)
int SWARMD_QP_FN(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int CAT(SWARMD_QP_FN, _work)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, casadi_int *sz_w);

typedef struct {
    int N, nx, stage_w, n_g, nnz;
    int *ng;             /* N+1 */
    int *jac_dst;        /* nnz: offset into blk, or -1 (the -I of the dynamics rows) */
    int *g_b, *g_gen;    /* n_g: offset into b / into the general rows, or -1 */
    int *blk_off;        /* 4 (N+1): offsets of A, B, C, D of each stage in blk */
    double *blk, *b, *lg, *ug, *lo_off, *hi_off, *g, *jac;
    double big;
    /* the QP-data function's work space */
    const casadi_real **f_arg;
    casadi_real **f_res;
    casadi_int *f_iw;
    casadi_real *f_w;
} qp_data;

static int *copy_int(const int *src, int n) {
    int *dst = malloc(sizeof(int) * (n > 0 ? n : 1));
    if (dst && n > 0) memcpy(dst, src, sizeof(int) * n);
    return dst;
}

static double *copy_double(const double *src, int n) {
    double *dst = calloc(n > 0 ? n : 1, sizeof(double));
    if (dst && src && n > 0) memcpy(dst, src, sizeof(double) * n);
    return dst;
}

static void qp_data_free(qp_data *d) {
    free(d->ng); free(d->jac_dst); free(d->g_b); free(d->g_gen); free(d->blk_off);
    free(d->blk); free(d->b); free(d->lg); free(d->ug); free(d->lo_off); free(d->hi_off);
    free(d->g); free(d->jac);
    free(d->f_arg); free(d->f_res); free(d->f_iw); free(d->f_w);
}

/* lo_off/hi_off: per general row, the row's bounds before the row value is subtracted. 0, or -1 when
   out of memory (what was allocated is freed by qp_data_free). */
static int qp_data_init(qp_data *d, int N, int nx, const int *ng, int stage_w, int n_g, int nnz,
                        const int *jac_dst, const int *g_b, const int *g_gen, const int *blk_off, int blk_size,
                        const double *lo_off, const double *hi_off, double big) {
    int k, n_gen = 0;
    for (k = 0; k <= N; k++) n_gen += ng[k];
    d->N = N; d->nx = nx; d->stage_w = stage_w; d->n_g = n_g; d->nnz = nnz; d->big = big;
    d->ng = copy_int(ng, N + 1);
    d->jac_dst = copy_int(jac_dst, nnz);
    d->g_b = copy_int(g_b, n_g);
    d->g_gen = copy_int(g_gen, n_g);
    d->blk_off = copy_int(blk_off, 4 * (N + 1));
    d->blk = copy_double(NULL, blk_size); /* structural zeros stay zero: only nonzeros are written */
    d->b = copy_double(NULL, N * nx);
    d->lg = copy_double(NULL, n_gen);
    d->ug = copy_double(NULL, n_gen);
    d->lo_off = copy_double(lo_off, n_gen);
    d->hi_off = copy_double(hi_off, n_gen);
    d->g = copy_double(NULL, n_g);
    d->jac = copy_double(NULL, nnz);
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    CAT(SWARMD_QP_FN, _work)(&sz_arg, &sz_res, &sz_iw, &sz_w);
    d->f_arg = calloc(sz_arg > 4 ? sz_arg : 4, sizeof(casadi_real *));
    d->f_res = calloc(sz_res > 2 ? sz_res : 2, sizeof(casadi_real *));
    d->f_iw = calloc(sz_iw > 0 ? sz_iw : 1, sizeof(casadi_int));
    d->f_w = calloc(sz_w > 0 ? sz_w : 1, sizeof(casadi_real));
    if (!d->ng || !d->jac_dst || !d->g_b || !d->g_gen || !d->blk_off || !d->blk || !d->b || !d->lg || !d->ug ||
        !d->lo_off || !d->hi_off || !d->g || !d->jac || !d->f_arg || !d->f_res || !d->f_iw || !d->f_w)
        return -1;
    return 0;
}

/* Evaluates the QP-data function at (w, nb, dd, gains) and fills blk, b, lg, ug; -1 if it failed. */
static int qp_data_eval(qp_data *d, const double *w, const double *nb, const double *dd, const double *gains) {
    int e, i;
    d->f_arg[0] = w; d->f_arg[1] = nb; d->f_arg[2] = dd; d->f_arg[3] = gains;
    d->f_res[0] = d->g; d->f_res[1] = d->jac;
    if (SWARMD_QP_FN(d->f_arg, d->f_res, d->f_iw, d->f_w, 0)) return -1;
    for (e = 0; e < d->nnz; e++) {
        int dst = d->jac_dst[e];
        if (dst >= 0) d->blk[dst] = d->jac[e];
    }
    for (i = 0; i < d->n_g; i++) {
        double gi = d->g[i];
        if (d->g_b[i] >= 0) {
            d->b[d->g_b[i]] = gi; /* x_{k+1} = A x_k + B u_k + b: the row is f(x_k, u_k) - x_{k+1} */
        } else {
            int j = d->g_gen[i];
            /* an offset at +-big means the side is unbounded, as CasADi's +-inf -> +-big */
            double lo = d->lo_off[j] <= -d->big ? -d->big : d->lo_off[j] - gi;
            double hi = d->hi_off[j] >= d->big ? d->big : d->hi_off[j] - gi;
            d->lg[j] = lo < -d->big ? -d->big : (lo > d->big ? d->big : lo);
            d->ug[j] = hi < -d->big ? -d->big : (hi > d->big ? d->big : hi);
        }
    }
    return 0;
}
