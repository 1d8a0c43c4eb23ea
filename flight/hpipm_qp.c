/* One SQP-RTI QP per call: the QP-data function and hpipm's OCP-QP IPM, with no Python in between.
 *
 * Compiled at start-up (flight/hpipm_direct.py) into one shared library together with the
 * CasADi-generated QP-data function named by SWARMD_QP_FN, and linked against the hpipm and
 * BLASFEO libraries CasADi ships. The layout knowledge (which Jacobian nonzero lands in which
 * dense A/B/C/D block, which constraint row is a dynamics row) is computed once in Python and
 * passed in as index maps, so this file knows nothing about the quadrotor.
 *
 * Why it exists: CasADi's conic('hpipm') allocates and builds hpipm's dimension, QP, argument,
 * solution and workspace structures on every call and copies every block out of the sparse
 * matrices, which cost about as much as acados' whole step (docs/flight.md#numbers). Here they are
 * built once; a call fills the per-step data and solves.
 *
 * The QP is the one CasADi's interface would hand hpipm for the same (H, g, A, lba, uba, lbx, ubx):
 * the cost is scaled by 1/2 as CasADi does, every variable is boxed, so iterates and exit
 * decisions are the same as the conic path's (tests/flight/test_hpipm_direct.py compares them).
 */
#include "hpipm_d_ocp_qp.h"
#include "hpipm_d_ocp_qp_dim.h"
#include "hpipm_d_ocp_qp_ipm.h"
#include "hpipm_d_ocp_qp_sol.h"

/* qp_data, copy_int, copy_double: flight/qp_data.c, prepended by flight/hpipm_direct.py */
typedef struct {
    qp_data d;
    int nu;
    double *half_grad;
    int *idxbx, *idxbu;
    /* hpipm */
    void *mem_dim, *mem_qp, *mem_sol, *mem_arg, *mem_ws;
    struct d_ocp_qp_dim dim;
    struct d_ocp_qp qp;
    struct d_ocp_qp_sol sol;
    struct d_ocp_qp_ipm_arg arg;
    struct d_ocp_qp_ipm_ws ws;
} swarmd_qp;

void swarmd_qp_free(swarmd_qp *h) {
    if (!h) return;
    qp_data_free(&h->d);
    free(h->half_grad); free(h->idxbx); free(h->idxbu);
    free(h->mem_dim); free(h->mem_qp); free(h->mem_sol); free(h->mem_arg); free(h->mem_ws);
    free(h);
}

/* hdiag: the Hessian's diagonal in the w layout (stage k at k*stage_w: x then u), n_w long;
   lo_off/hi_off: per general row, the row's bounds before the row value is subtracted. */
swarmd_qp *swarmd_qp_create(int N, int nx, int nu, const int *ng, int stage_w, int n_g, int nnz,
                            const int *jac_dst, const int *g_b, const int *g_gen, const int *blk_off, int blk_size,
                            const double *hdiag, const double *lo_off, const double *hi_off, double big,
                            int mode, int iter_max, double mu0) {
    swarmd_qp *h = calloc(1, sizeof(swarmd_qp));
    if (!h) return NULL;
    int k, i;
    int bad = qp_data_init(&h->d, N, nx, ng, stage_w, n_g, nnz, jac_dst, g_b, g_gen, blk_off, blk_size, lo_off,
                           hi_off, big);
    h->nu = nu;
    h->half_grad = copy_double(NULL, N * stage_w + nx);
    h->idxbx = malloc(sizeof(int) * nx);
    h->idxbu = malloc(sizeof(int) * nu);
    if (bad || !h->half_grad || !h->idxbx || !h->idxbu) {
        swarmd_qp_free(h);
        return NULL;
    }
    for (i = 0; i < nx; i++) h->idxbx[i] = i;
    for (i = 0; i < nu; i++) h->idxbu[i] = i;

    /* hpipm's structures, built once (CasADi's conic builds them on every call) */
    int *nxs = malloc(sizeof(int) * (N + 1)), *nus = malloc(sizeof(int) * (N + 1)), *zero = calloc(N + 1, sizeof(int));
    h->mem_dim = malloc(d_ocp_qp_dim_memsize(N));
    if (!nxs || !nus || !zero || !h->mem_dim) { free(nxs); free(nus); free(zero); swarmd_qp_free(h); return NULL; }
    for (k = 0; k <= N; k++) { nxs[k] = nx; nus[k] = k < N ? nu : 0; }
    d_ocp_qp_dim_create(N, &h->dim, h->mem_dim);
    d_ocp_qp_dim_set_all(nxs, nus, nxs, nus, (int *)h->d.ng, zero, &h->dim);
    free(nxs); free(nus); free(zero);
    h->mem_qp = malloc(d_ocp_qp_memsize(&h->dim));
    h->mem_sol = malloc(d_ocp_qp_sol_memsize(&h->dim));
    h->mem_arg = malloc(d_ocp_qp_ipm_arg_memsize(&h->dim));
    if (!h->mem_qp || !h->mem_sol || !h->mem_arg) { swarmd_qp_free(h); return NULL; }
    d_ocp_qp_create(&h->dim, &h->qp, h->mem_qp);
    d_ocp_qp_sol_create(&h->dim, &h->sol, h->mem_sol);
    d_ocp_qp_ipm_arg_create(&h->dim, &h->arg, h->mem_arg);
    d_ocp_qp_ipm_arg_set_default((enum hpipm_mode)mode, &h->arg);
    d_ocp_qp_ipm_arg_set_mu0(&mu0, &h->arg);
    d_ocp_qp_ipm_arg_set_iter_max(&iter_max, &h->arg);
    /* residuals at exit (speed_abs skips them): the caller refuses a plan whose rows are not met; the
       primal iterates and the exit test do not change (tests compare against the conic path) */
    int one = 1;
    d_ocp_qp_ipm_arg_set_comp_dual_sol_eq(&one, &h->arg);
    d_ocp_qp_ipm_arg_set_comp_res_exit(&one, &h->arg);
    h->mem_ws = malloc(d_ocp_qp_ipm_ws_memsize(&h->dim, &h->arg));
    if (!h->mem_ws) { swarmd_qp_free(h); return NULL; }
    d_ocp_qp_ipm_ws_create(&h->dim, &h->arg, &h->ws, h->mem_ws);

    /* what does not change between steps: the Hessian (diagonal, halved as CasADi does), box indices */
    double *diag = calloc(nx * (nx > nu ? nx : nu), sizeof(double));
    if (!diag) { swarmd_qp_free(h); return NULL; }
    for (k = 0; k <= N; k++) {
        const double *hk = hdiag + k * stage_w;
        memset(diag, 0, sizeof(double) * nx * nx);
        for (i = 0; i < nx; i++) diag[i * nx + i] = 0.5 * hk[i];
        d_ocp_qp_set_Q(k, diag, &h->qp);
        d_ocp_qp_set_idxbx(k, h->idxbx, &h->qp);
        if (k < N) {
            memset(diag, 0, sizeof(double) * nu * nu);
            for (i = 0; i < nu; i++) diag[i * nu + i] = 0.5 * hk[nx + i];
            d_ocp_qp_set_R(k, diag, &h->qp);
            memset(diag, 0, sizeof(double) * nu * nx);
            d_ocp_qp_set_S(k, diag, &h->qp);
            d_ocp_qp_set_idxbu(k, h->idxbu, &h->qp);
        }
    }
    free(diag);
    return h;
}

/* One step. w, nb, d, gains: the QP-data function's inputs; lbx, ubx, grad: in the w layout (deltas,
   not yet halved). Writes the step dw (w layout) and info = [iterations, res_stat, res_eq, res_ineq,
   res_comp]; returns hpipm's status (0 success, 1 max iterations, 2 min step, 3 NaN, 4 inconsistent
   equalities) or -1 if the QP-data function failed. */
int swarmd_qp_solve(swarmd_qp *h, const double *w, const double *nb, const double *d, const double *gains,
                    const double *lbx, const double *ubx, const double *grad, double *dw, double *info) {
    int N = h->d.N, nx = h->d.nx, sw = h->d.stage_w, k, i;
    if (qp_data_eval(&h->d, w, nb, d, gains)) return -1;
    int n_w = N * sw + nx;
    for (i = 0; i < n_w; i++) h->half_grad[i] = 0.5 * grad[i];
    int gen = 0;
    for (k = 0; k <= N; k++) {
        const int *off = h->d.blk_off + 4 * k;
        int o = k * sw;
        d_ocp_qp_set_q(k, h->half_grad + o, &h->qp);
        d_ocp_qp_set_lbx(k, (double *)lbx + o, &h->qp);
        d_ocp_qp_set_ubx(k, (double *)ubx + o, &h->qp);
        if (k < N) {
            d_ocp_qp_set_A(k, h->d.blk + off[0], &h->qp);
            d_ocp_qp_set_B(k, h->d.blk + off[1], &h->qp);
            d_ocp_qp_set_b(k, h->d.b + k * nx, &h->qp);
            d_ocp_qp_set_r(k, h->half_grad + o + nx, &h->qp);
            d_ocp_qp_set_lbu(k, (double *)lbx + o + nx, &h->qp);
            d_ocp_qp_set_ubu(k, (double *)ubx + o + nx, &h->qp);
        }
        if (h->d.ng[k] > 0) {
            d_ocp_qp_set_C(k, h->d.blk + off[2], &h->qp);
            if (k < N) d_ocp_qp_set_D(k, h->d.blk + off[3], &h->qp);
            d_ocp_qp_set_lg(k, h->d.lg + gen, &h->qp);
            d_ocp_qp_set_ug(k, h->d.ug + gen, &h->qp);
            gen += h->d.ng[k];
        }
    }
    d_ocp_qp_ipm_solve(&h->qp, &h->sol, &h->arg, &h->ws);
    int status, iters;
    d_ocp_qp_ipm_get_status(&h->ws, &status);
    d_ocp_qp_ipm_get_iter(&h->ws, &iters);
    info[0] = iters;
    d_ocp_qp_ipm_get_max_res_stat(&h->ws, info + 1);
    d_ocp_qp_ipm_get_max_res_eq(&h->ws, info + 2);
    d_ocp_qp_ipm_get_max_res_ineq(&h->ws, info + 3);
    d_ocp_qp_ipm_get_max_res_comp(&h->ws, info + 4);
    for (k = 0; k <= N; k++) {
        d_ocp_qp_sol_get_x(k, &h->sol, dw + k * sw);
        if (k < N) d_ocp_qp_sol_get_u(k, &h->sol, dw + k * sw + nx);
    }
    return status;
}
