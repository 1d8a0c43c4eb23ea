/* One SQP-RTI QP per call, solved by swarmd's own fixed-size Riccati interior-point method.
 *
 * Same interface, index maps and QP as flight/hpipm_qp.c (the QP-data function compiled in, the
 * Jacobian's nonzeros scattered into per-stage blocks, the cost halved as CasADi does), but the
 * OCP-QP is solved here instead of by hpipm. Why: the BLASFEO that CasADi's wheel ships is built
 * for its GENERIC target, and at this problem's size hpipm spent 75-100 us per IPM iteration here
 * (docs/flight.md#solver). With the dimensions fixed at compile time (SWARMD_NX, SWARMD_NU,
 * SWARMD_NG_MAX, prepended by flight/hpipm_direct.py), rows padded to whole vectors and the host's
 * vector units (-O3 -march=native), the compiler unrolls and vectorizes the small dense kernels.
 *
 * Method: infeasible-start primal-dual interior point with Mehrotra's predictor-corrector and one
 * step length for primal and dual variables; the Newton system is solved by a Riccati recursion
 * over the stages (one factorization per iteration, two solves). x_0 must be fixed (lbx_0 = ubx_0,
 * as the NMPC's measured state is): it is substituted, not barriered. A bound beyond +-big/2 is
 * absent. Every other bound and general-row bound is a "side": sign * value - bound - t = 0 with
 * its own slack t > 0 and multiplier lam > 0 (lower: sign +1, bound lb; upper: sign -1, bound
 * -ub). An input with lb = ub is held at its value (its row and column of the Newton system become
 * the identity's); a state with lb = ub keeps both sides (their slacks shrink to zero).
 *
 * Exit: mean complementarity <= 1e-8, hpipm's speed_abs test, and also the dynamics and the sides
 * met to 1e-8 (computed from the iterate, not estimated); the stationarity residual is reported, not
 * tested (as hpipm's speed_abs, which does not compute it). Between iterations the residuals are
 * not recomputed: each is linear in the iterate, so a step of length a scales it by (1 - a); the
 * exit test confirms on recomputed ones. Failures: the iteration limit, a step below 1e-12, NaN, or
 * a Riccati block that rounding made indefinite before mu reached 1e-6.
 *
 * Layout: AB[j][r] = d(x_{k+1})_r / d(z_k)_j, exactly the column-major [A B] block the index maps
 * fill, and X = its transpose (row r: x_{k+1,r} over the variables); the general rows CD[i][j].
 * Rows are padded with zeros to NXP / NZP so every inner loop is whole vectors.
 */
#include <math.h>
/* qp_data, copy_int, copy_double: flight/qp_data.c, prepended by flight/hpipm_direct.py */

#define NX SWARMD_NX
#define NU SWARMD_NU
#define NZ (NX + NU)
#define NG SWARMD_NG_MAX
#define NGA (NG > 0 ? NG : 1)
#define NC (NZ + NG)  /* a stage's constrained values: every variable, then the general rows */
#define NS (2 * NC)   /* sides: at most two per value */
#define NXP ((NX + 3) & ~3)
#define NZP ((NZ + 3) & ~3)

#define TOL_EQ 1e-8
#define TOL_INEQ 1e-8
#define TOL_COMP 1e-8      /* hpipm's speed_abs exit (mean complementarity) */
#define TOL_COMP_NEAR 1e-6 /* ... and where a breakdown of the factorization still counts as solved */
#define TAU 0.995 /* fraction of the step to the boundary */
#define THR 1e-1  /* initial slacks at least this (hpipm's cold start does the same) */
#define ALPHA_MIN 1e-12

typedef struct {
    /* data */
    double AB[NZ][NXP], X[NX][NZP], CD[NGA][NZP];
    double b[NXP], h[NZP], g[NZP];
    int nz, ng;
    unsigned char fix[NZ]; /* an input with lb = ub: held at its value, not barriered */
    int ab_n[NZ], ab_r[NZ][NX]; /* structural nonzeros of AB[j] */
    int cd_n[NZ], cd_i[NZ][NGA]; /* structural nonzeros of CD's column j: the rows i */
    /* sides */
    int ns, s_row[NS];
    double s_sign[NS], s_bnd[NS];
    /* iterate */
    double z[NZP], pi[NXP], t[NS], lam[NS];
    /* per iteration: residuals, 1/t, lam/t, the barrier Hessian per value */
    double rs[NZP], rd[NXP], r[NS], it[NS], sg[NS], srow[NC];
    /* Newton direction, the predictor's products dlam*dt */
    double dz[NZP], dpi[NXP], dt[NS], dlam[NS], caff[NS];
    /* Riccati */
    double P[NX][NXP], p[NXP], L[NU][NU], Linv[NU], K[NU][NXP], kf[NU], gh[NZP];
    double G[NU][NXP], gff[NU]; /* the step's feedback du = G dx + gff: G = -L^-T K, gff = -L^-T kf */
} stage_t;

typedef struct {
    qp_data d;
    int N, iter_max;
    double big, mu0;
    stage_t *st;
} swarmd_qp;

void swarmd_qp_free(swarmd_qp *h) {
    if (!h) return;
    qp_data_free(&h->d);
    free(h->st);
    free(h);
}

/* The signature of hpipm_qp.c's (mode is unused: this solver has one set of tolerances). NULL when
   out of memory or when the dimensions are not the ones compiled in. */
swarmd_qp *swarmd_qp_create(int N, int nx, int nu, const int *ng, int stage_w, int n_g, int nnz,
                            const int *jac_dst, const int *g_b, const int *g_gen, const int *blk_off, int blk_size,
                            const double *hdiag, const double *lo_off, const double *hi_off, double big,
                            int mode, int iter_max, double mu0) {
    (void)mode;
    int k, i, j, r, e;
    if (nx != NX || nu != NU || stage_w != NZ || N < 1) return NULL;
    for (k = 0; k <= N; k++)
        if (ng[k] < 0 || ng[k] > NG) return NULL;
    swarmd_qp *h = calloc(1, sizeof(swarmd_qp));
    if (!h) return NULL;
    int bad = qp_data_init(&h->d, N, nx, ng, stage_w, n_g, nnz, jac_dst, g_b, g_gen, blk_off, blk_size, lo_off,
                           hi_off, big);
    h->N = N; h->big = big; h->iter_max = iter_max; h->mu0 = mu0;
    h->st = calloc(N + 1, sizeof(stage_t));
    unsigned char *nzmark = calloc(blk_size > 0 ? blk_size : 1, 1);
    if (bad || !h->st || !nzmark) {
        free(nzmark);
        swarmd_qp_free(h);
        return NULL;
    }
    /* the sparsity of the blocks, once: the kernels skip structural zeros */
    for (e = 0; e < nnz; e++)
        if (jac_dst[e] >= 0 && jac_dst[e] < blk_size) nzmark[jac_dst[e]] = 1;
    for (k = 0; k <= N; k++) {
        stage_t *s = h->st + k;
        const int *off = blk_off + 4 * k;
        s->nz = k < N ? NZ : NX;
        s->ng = ng[k];
        for (j = 0; j < s->nz; j++) s->h[j] = 0.5 * hdiag[k * stage_w + j];
        if (k < N)
            for (j = 0; j < NZ; j++) {
                s->ab_n[j] = 0;
                for (r = 0; r < NX; r++)
                    if (nzmark[j < NX ? off[0] + r + j * NX : off[1] + r + (j - NX) * NX]) s->ab_r[j][s->ab_n[j]++] = r;
            }
        for (j = 0; j < s->nz; j++) {
            s->cd_n[j] = 0;
            for (i = 0; i < s->ng; i++)
                if (nzmark[j < NX ? off[2] + i + j * s->ng : off[3] + i + (j - NX) * s->ng]) s->cd_i[j][s->cd_n[j]++] = i;
        }
    }
    free(nzmark);
    return h;
}

/* ---- kernels ------------------------------------------------------------------------------------ */

/* Whole padded rows with restrict pointers, which the compiler turns into vector code; a sum of rows
   is kept in local rows (registers) and stored once. y += sum_i coef[i] rows[i], in two interleaved
   sums (one chain of dependent FMAs waits on the FMA latency at every row; measured: no slower). */
#define ROW_KERNELS(SUFFIX, W)                                                                                \
    static inline void sum_rows_##SUFFIX(double *restrict y, const double *restrict coef,                     \
                                         const double (*restrict rows)[W], int n) {                            \
        double a0[W], a1[W] = {0.0};                                                                          \
        int i, j;                                                                                             \
        memcpy(a0, y, sizeof(a0));                                                                            \
        for (i = 0; i + 1 < n; i += 2) {                                                                      \
            double c0 = coef[i], c1 = coef[i + 1];                                                            \
            for (j = 0; j < W; j++) { a0[j] += c0 * rows[i][j]; a1[j] += c1 * rows[i + 1][j]; }               \
        }                                                                                                     \
        if (i < n)                                                                                            \
            for (j = 0; j < W; j++) a0[j] += coef[i] * rows[i][j];                                            \
        for (j = 0; j < W; j++) y[j] = a0[j] + a1[j];                                                         \
    }                                                                                                         \
    static inline double dot_##SUFFIX(const double *restrict a, const double *restrict b) {                   \
        double acc = 0.0;                                                                                     \
        for (int i = 0; i < W; i++) acc += a[i] * b[i];                                                       \
        return acc;                                                                                           \
    }
/* sum_rows_z, dot_z over whole NZP-wide rows; sum_rows_x, dot_x over NXP-wide rows */
ROW_KERNELS(z, NZP)
ROW_KERNELS(x, NXP)

/* the stage's constrained values at z: the variables, then the general rows CD z */
static void row_values(const stage_t *s, const double *z, double *v) {
    int i, j;
    for (j = 0; j < NZ; j++) v[j] = z[j];
    for (i = 0; i < s->ng; i++) {
        v[NZ + i] = dot_z(s->CD[i], z);
    }
}

/* out += J' y over the stage's values (y per value) */
static void add_jt(const stage_t *s, const double *y, double *out) {
    int j;
    for (j = 0; j < NZ; j++) out[j] += y[j];
    sum_rows_z(out, y + NZ, s->CD, s->ng);
}

/* Residuals at the iterate into res = [stat, eq, ineq] (max abs); returns the sum of lam*t. Also sets
   1/t, lam/t and the barrier Hessian per value for this iteration. */
static double residuals(swarmd_qp *h, double *res) {
    int N = h->N, k, j, r, q;
    double comp = 0.0, rs_max = 0.0, rd_max = 0.0, ri_max = 0.0;
    double v[NC], y[NC];
    for (k = 0; k <= N; k++) {
        stage_t *s = h->st + k;
        /* stationarity: H z + g + [A B]' pi_k - [pi_{k-1}; 0] - J' (sign lam) */
        for (j = 0; j < NZP; j++) s->rs[j] = s->h[j] * s->z[j] + s->g[j];
        if (k < N)
            sum_rows_z(s->rs, s->pi, s->X, NX);
        if (k > 0)
            for (r = 0; r < NX; r++) s->rs[r] -= h->st[k - 1].pi[r];
        row_values(s, s->z, v);
        for (j = 0; j < NC; j++) { y[j] = 0.0; s->srow[j] = 0.0; }
        for (q = 0; q < s->ns; q++) {
            int row = s->s_row[q];
            double rq = s->s_sign[q] * v[row] - s->s_bnd[q] - s->t[q];
            s->r[q] = rq;
            y[row] -= s->s_sign[q] * s->lam[q];
            comp += s->lam[q] * s->t[q];
            s->it[q] = 1.0 / s->t[q];
            s->sg[q] = s->lam[q] * s->it[q];
            s->srow[row] += s->sg[q];
            if (fabs(rq) > ri_max) ri_max = fabs(rq);
        }
        add_jt(s, y, s->rs);
        for (j = 0; j < s->nz; j++) { /* x_0 and fixed inputs: no stationarity for them */
            if (s->fix[j] || (k == 0 && j < NX)) s->rs[j] = 0.0;
            else if (fabs(s->rs[j]) > rs_max) rs_max = fabs(s->rs[j]);
        }
        if (k < N) {
            /* dynamics: A x + B u + b - x_{k+1} */
            const double *zn = h->st[k + 1].z;
            for (r = 0; r < NXP; r++) s->rd[r] = s->b[r] - zn[r];
            sum_rows_x(s->rd, s->z, s->AB, NZ);
            for (r = NX; r < NXP; r++) s->rd[r] = 0.0; /* the padding read z_{k+1}'s inputs: not a residual */
            for (r = 0; r < NX; r++)
                if (fabs(s->rd[r]) > rd_max) rd_max = fabs(s->rd[r]);
        }
    }
    res[0] = rs_max; res[1] = rd_max; res[2] = ri_max;
    return comp;
}

/* Riccati factorization of the Newton system, from the last stage: P_N, then per stage
   M = H + diag(barrier) + CD' diag(barrier) CD + [A B]' P_{k+1} [A B], L L' = M_uu, K = L^-1 M_ux,
   P_k = M_xx - K' K. Returns -1 if an M_uu is not positive definite. */
static int factorize(swarmd_qp *h) {
    int N = h->N, k, i, j, a, r, c;
    double M[NZ][NZP], T[NX][NZP];
    for (k = N; k >= 0; k--) {
        stage_t *s = h->st + k;
        /* M[j] = (h_j + barrier_j) e_j + sum over the rows i with CD[i][j] != 0 of CD[i][j] barrier_i CD[i] */
        double W[NGA][NZP];
        for (i = 0; i < s->ng; i++) {
            double sgi = s->srow[NZ + i];
            for (c = 0; c < NZP; c++) W[i][c] = sgi * s->CD[i][c];
        }
        int j0 = k == 0 ? NX : 0; /* stage 0 needs M's input rows only */
        for (j = j0; j < NZ; j++) {
            double acc[NZP] = {0.0};
            if (j < s->nz) acc[j] = s->h[j] + s->srow[j];
            for (a = 0; a < s->cd_n[j]; a++) {
                int ii = s->cd_i[j][a];
                double cij = s->CD[ii][j];
#pragma GCC unroll 32
                for (c = 0; c < NZP; c++) acc[c] += cij * W[ii][c];
            }
            memcpy(M[j], acc, sizeof(acc));
        }
        if (k == N) {
            for (r = 0; r < NX; r++)
                for (c = 0; c < NXP; c++) s->P[r][c] = c < NX ? M[r][c] : 0.0;
            continue;
        }
        const stage_t *n1 = h->st + k + 1;
        /* T = P X (row c: sum_r P[c][r] X[r][.]), then M[j] += sum over AB[j]'s nonzeros r of AB[j][r] T[r] */
        for (c = 0; c < NX; c++) {
            memset(T[c], 0, sizeof(T[c]));
            sum_rows_z(T[c], n1->P[c], s->X, NX);
        }
        for (j = j0; j < NZ; j++) {
            double acc[NZP];
            memcpy(acc, M[j], sizeof(acc));
            for (a = 0; a < s->ab_n[j]; a++) {
                int rr = s->ab_r[j][a];
                double ajr = s->AB[j][rr];
#pragma GCC unroll 32
                for (c = 0; c < NZP; c++) acc[c] += ajr * T[rr][c];
            }
            memcpy(M[j], acc, sizeof(acc));
        }
        /* a fixed input: its row and column become the identity's, so its step is 0 */
        for (a = 0; a < NU; a++)
            if (s->fix[NX + a]) {
                for (j = 0; j < NZ; j++) M[NX + a][j] = M[j][NX + a] = 0.0;
                M[NX + a][NX + a] = 1.0;
            }
        /* L L' = M_uu */
        for (a = 0; a < NU; a++) {
            for (j = 0; j <= a; j++) {
                double acc = M[NX + a][NX + j];
                for (c = 0; c < j; c++) acc -= s->L[a][c] * s->L[j][c];
                if (j == a) {
                    if (!(acc > 0.0)) return -1;
                    s->L[a][a] = sqrt(acc);
                    s->Linv[a] = 1.0 / s->L[a][a];
                } else {
                    s->L[a][j] = acc * s->Linv[j];
                }
            }
            for (j = a + 1; j < NU; j++) s->L[a][j] = 0.0;
        }
        if (k == 0) break; /* x_0 fixed: no gain, no P_0 */
        for (a = 0; a < NU; a++)
            for (r = 0; r < NXP; r++) {
                double acc = r < NX ? M[NX + a][r] : 0.0;
                for (c = 0; c < a; c++) acc -= s->L[a][c] * s->K[c][r];
                s->K[a][r] = acc * s->Linv[a];
            }
        /* L' G = -K, from the last row up: the forward pass then needs no triangular solve */
        for (a = NU - 1; a >= 0; a--)
            for (r = 0; r < NXP; r++) {
                double acc = -s->K[a][r];
                for (c = a + 1; c < NU; c++) acc -= s->L[c][a] * s->G[c][r];
                s->G[a][r] = acc * s->Linv[a];
            }
        for (r = 0; r < NX; r++) {
            double acc[NXP];
            for (c = 0; c < NXP; c++) acc[c] = c < NX ? M[r][c] : 0.0;
            for (a = 0; a < NU; a++) {
                double kar = s->K[a][r];
#pragma GCC unroll 16
                for (c = 0; c < NXP; c++) acc[c] -= kar * s->K[a][c];
            }
            memcpy(s->P[r], acc, sizeof(acc));
        }
    }
    return 0;
}

/* What one direction's pass over the sides found: the longest step keeping every slack and multiplier
   nonnegative (capped), and for the predictor sum(lam dt + t dlam) and sum(dlam dt), so that the
   complementarity at any step a is sum(lam t) + a s1 + a^2 s2 without another pass. */
typedef struct {
    double alpha, s1, s2;
} sweep_t;

/* One Newton direction. Predictor (corrector = 0): lam*t driven to 0; corrector: to sigma_mu minus the
   predictor's dlam*dt (Mehrotra). Two sweeps: backward (the modified gradient, then the Riccati
   linear terms), forward (the steps, then each stage's slacks and multipliers as soon as its dz is
   known). */
static sweep_t direction(swarmd_qp *h, int corrector, double sigma_mu, double cap) {
    int N = h->N, k, j, r, a, q;
    double y[NC], v[NC];
    sweep_t out = {cap, 0.0, 0.0};
    /* backward: gh = rs - J' (sign rho), rho = target/t - lam - (lam/t) r; p_N = gh_N;
       m = gh_k + [A B]' (P_{k+1} rd_k + p_{k+1}); kf = L^-1 m_u; gff = -L^-T kf; p_k = m_x - K' kf */
    for (k = N; k >= 0; k--) {
        stage_t *s = h->st + k;
        for (j = 0; j < NC; j++) y[j] = 0.0;
        for (q = 0; q < s->ns; q++) {
            double tgt = corrector ? sigma_mu - s->caff[q] : 0.0;
            double rho = tgt * s->it[q] - s->lam[q] - s->sg[q] * s->r[q];
            y[s->s_row[q]] -= s->s_sign[q] * rho;
        }
        for (j = 0; j < NZP; j++) s->gh[j] = s->rs[j];
        add_jt(s, y, s->gh);
        if (k == N) {
            for (r = 0; r < NXP; r++) s->p[r] = r < NX ? s->gh[r] : 0.0;
            continue;
        }
        const stage_t *n1 = h->st + k + 1;
        double vv[NXP], m[NZP];
        for (r = 0; r < NXP; r++) vv[r] = n1->p[r];
        sum_rows_x(vv, s->rd, n1->P, NX); /* P symmetric */
        for (j = 0; j < NZP; j++) m[j] = s->gh[j];
        sum_rows_z(m, vv, s->X, NX);
        for (a = 0; a < NU; a++) {
            double acc = s->fix[NX + a] ? 0.0 : m[NX + a];
            for (j = 0; j < a; j++) acc -= s->L[a][j] * s->kf[j];
            s->kf[a] = acc * s->Linv[a];
        }
        for (a = NU - 1; a >= 0; a--) {
            double acc = -s->kf[a];
            for (j = a + 1; j < NU; j++) acc -= s->L[j][a] * s->gff[j];
            s->gff[a] = acc * s->Linv[a];
        }
        if (k > 0) {
            double nkf[NU];
            for (r = 0; r < NXP; r++) s->p[r] = r < NX ? m[r] : 0.0;
            for (a = 0; a < NU; a++) nkf[a] = -s->kf[a];
            sum_rows_x(s->p, nkf, s->K, NU);
        }
    }
    /* forward: dx_0 = 0; du = G dx + gff (= -L^-T (K dx + kf)); dx_{k+1} = A dx + B du + rd;
       dpi_k = P dx_{k+1} + p; then stage k's dt = sign J dz + r, dlam = target/t - lam - (lam/t) dt */
    memset(h->st[0].dz, 0, sizeof(h->st[0].dz));
    for (k = 0; k <= N; k++) {
        stage_t *s = h->st + k;
        if (k < N) {
            stage_t *n1 = h->st + k + 1;
            for (a = 0; a < NU; a++) s->dz[NX + a] = s->gff[a] + (k > 0 ? dot_x(s->G[a], s->dz) : 0.0);
            for (r = 0; r < NXP; r++) n1->dz[r] = s->rd[r];
            sum_rows_x(n1->dz, s->dz, s->AB, NZ);
            for (r = NX; r < NZP; r++) n1->dz[r] = 0.0; /* padding, and the terminal stage's absent inputs */
            if (corrector) { /* the predictor's dpi is never used: only its slacks and multipliers are */
                for (r = 0; r < NXP; r++) s->dpi[r] = n1->p[r];
                sum_rows_x(s->dpi, n1->dz, n1->P, NX);
            }
        }
        row_values(s, s->dz, v);
        for (q = 0; q < s->ns; q++) {
            double tgt = corrector ? sigma_mu - s->caff[q] : 0.0;
            double dtq = s->s_sign[q] * v[s->s_row[q]] + s->r[q];
            double dlq = tgt * s->it[q] - s->lam[q] - s->sg[q] * dtq;
            s->dt[q] = dtq;
            s->dlam[q] = dlq;
            if (s->t[q] + out.alpha * dtq < 0.0) out.alpha = -s->t[q] / dtq;
            if (s->lam[q] + out.alpha * dlq < 0.0) out.alpha = -s->lam[q] / dlq;
            if (!corrector) {
                double c = dlq * dtq;
                s->caff[q] = c;
                out.s1 += s->lam[q] * dtq + s->t[q] * dlq;
                out.s2 += c;
            }
        }
    }
    return out;
}

/* The step, and what the next iteration needs of the new iterate: every residual of a QP is linear in
   the iterate and the direction zeroes its linearization, so each shrinks by exactly (1 - alpha)
   (up to rounding; the exit test recomputes them, see swarmd_qp_solve); 1/t, lam/t and the barrier
   per value are recomputed. Returns sum(lam t) and writes the residuals' max abs to res. */
static double take_step(swarmd_qp *h, double alpha, double *res) {
    int k, j, q;
    double keep = 1.0 - alpha, comp = 0.0, rs_max = 0.0, rd_max = 0.0, ri_max = 0.0;
    for (k = 0; k <= h->N; k++) {
        stage_t *s = h->st + k;
        for (j = 0; j < NZP; j++) s->z[j] += alpha * s->dz[j];
        for (j = 0; j < NXP; j++) s->pi[j] += alpha * s->dpi[j];
        for (j = 0; j < NZP; j++) {
            s->rs[j] *= keep;
            if (fabs(s->rs[j]) > rs_max) rs_max = fabs(s->rs[j]);
        }
        for (j = 0; j < NXP; j++) {
            s->rd[j] *= keep;
            if (fabs(s->rd[j]) > rd_max) rd_max = fabs(s->rd[j]);
        }
        for (j = 0; j < NC; j++) s->srow[j] = 0.0;
        for (q = 0; q < s->ns; q++) {
            double tq = s->t[q] + alpha * s->dt[q], lq = s->lam[q] + alpha * s->dlam[q];
            s->t[q] = tq;
            s->lam[q] = lq;
            s->r[q] *= keep;
            if (fabs(s->r[q]) > ri_max) ri_max = fabs(s->r[q]);
            comp += lq * tq;
            s->it[q] = 1.0 / tq;
            s->sg[q] = lq * s->it[q];
            s->srow[s->s_row[q]] += s->sg[q];
        }
    }
    res[0] = rs_max; res[1] = rd_max; res[2] = ri_max;
    return comp;
}

/* the data of one step into the stages, and the sides; -2 if x_0 is not fixed */
static int load(swarmd_qp *h, const double *lbx, const double *ubx, const double *grad) {
    int N = h->N, sw = NZ, k, i, j, r, gen = 0;
    double half_big = 0.5 * h->big;
    for (j = 0; j < NX; j++)
        if (!(lbx[j] == ubx[j])) return -2;
    for (k = 0; k <= N; k++) {
        stage_t *s = h->st + k;
        const int *off = h->d.blk_off + 4 * k;
        int o = k * sw, ng = s->ng, ns = 0;
        if (k < N) {
            for (j = 0; j < NX; j++) memcpy(s->AB[j], h->d.blk + off[0] + j * NX, sizeof(double) * NX);
            for (j = 0; j < NU; j++) memcpy(s->AB[NX + j], h->d.blk + off[1] + j * NX, sizeof(double) * NX);
            for (r = 0; r < NX; r++)
                for (j = 0; j < NZ; j++) s->X[r][j] = s->AB[j][r];
            memcpy(s->b, h->d.b + k * NX, sizeof(double) * NX);
        }
        for (i = 0; i < ng; i++)
            for (j = 0; j < s->nz; j++)
                s->CD[i][j] = j < NX ? h->d.blk[off[2] + i + j * ng] : h->d.blk[off[3] + i + (j - NX) * ng];
        for (j = 0; j < s->nz; j++) s->g[j] = 0.5 * grad[o + j];
        memset(s->fix, 0, sizeof(s->fix));
        for (j = (k == 0 ? NX : 0); j < s->nz + ng; j++) { /* x_0 is substituted: no sides */
            int gen_row = j >= s->nz;
            if (!gen_row && j >= NX && lbx[o + j] == ubx[o + j]) { s->fix[j] = 1; continue; }
            int row = gen_row ? NZ + (j - s->nz) : j;
            double lo = gen_row ? h->d.lg[gen + j - s->nz] : lbx[o + j];
            double hi = gen_row ? h->d.ug[gen + j - s->nz] : ubx[o + j];
            if (lo > -half_big) { s->s_row[ns] = row; s->s_sign[ns] = 1.0; s->s_bnd[ns] = lo; ns++; }
            if (hi < half_big) { s->s_row[ns] = row; s->s_sign[ns] = -1.0; s->s_bnd[ns] = -hi; ns++; }
        }
        s->ns = ns;
        gen += ng;
    }
    return 0;
}

/* hpipm's cold start: z = 0 moved inside its bounds, x_0 at its value, slacks at least THR,
   lam = mu0 / t */
static void initialize(swarmd_qp *h, const double *lbx) {
    int N = h->N, k, j, q;
    double v[NC], lo[NZ], hi[NZ];
    for (k = 0; k <= N; k++) {
        stage_t *s = h->st + k;
        memset(s->z, 0, sizeof(s->z));
        memset(s->pi, 0, sizeof(s->pi));
        if (k == 0) memcpy(s->z, lbx, sizeof(double) * NX);
        for (j = 0; j < NZ; j++) { lo[j] = -INFINITY; hi[j] = INFINITY; }
        for (q = 0; q < s->ns; q++) {
            int row = s->s_row[q];
            if (row >= NZ) continue;
            if (s->s_sign[q] > 0) lo[row] = s->s_bnd[q]; else hi[row] = -s->s_bnd[q];
        }
        for (j = NX; j < s->nz; j++)
            if (s->fix[j]) s->z[j] = lbx[k * NZ + j];
        for (j = (k == 0 ? NX : 0); j < s->nz; j++) {
            if (s->fix[j]) continue;
            if (hi[j] - lo[j] < 2.0 * THR) s->z[j] = 0.5 * (lo[j] + hi[j]);
            else if (s->z[j] < lo[j] + THR) s->z[j] = lo[j] + THR;
            else if (s->z[j] > hi[j] - THR) s->z[j] = hi[j] - THR;
        }
        row_values(s, s->z, v);
        for (q = 0; q < s->ns; q++) {
            double tq = s->s_sign[q] * v[s->s_row[q]] - s->s_bnd[q];
            s->t[q] = tq > THR ? tq : THR;
            s->lam[q] = h->mu0 / s->t[q];
        }
    }
}

/* One step, as hpipm_qp.c's: writes dw (w layout) and info = [iterations, res_stat, res_eq, res_ineq,
   mu]; returns 0 success, 1 max iterations, 2 min step, 3 NaN, -1 QP-data function failed,
   -2 x_0 not fixed, -3 a reduced Hessian not positive definite. */
int swarmd_qp_solve(swarmd_qp *h, const double *w, const double *nb, const double *d, const double *gains,
                    const double *lbx, const double *ubx, const double *grad, double *dw, double *info) {
    int N = h->N, sw = NZ, k, n_sides = 0;
    if (qp_data_eval(&h->d, w, nb, d, gains)) return -1;
    int status = load(h, lbx, ubx, grad);
    if (status) return status;
    for (k = 0; k <= N; k++) n_sides += h->st[k].ns;
    initialize(h, lbx);
    double res[3] = {0.0, 0.0, 0.0}, mu = 0.0;
    double comp = residuals(h, res);
    int it, exact = 1; /* exact: res holds residuals computed from the iterate, not scaled by (1 - alpha) */
    status = 1;
    for (it = 0;; it++) {
        mu = n_sides > 0 ? comp / n_sides : 0.0;
        if (!isfinite(mu) || !isfinite(res[0]) || !isfinite(res[1]) || !isfinite(res[2])) { status = 3; break; }
#ifdef SWARMD_TRACE /* development: iteration log on stderr (add #include <stdio.h>) */
        fprintf(stderr, "it %d mu %.2e stat %.2e eq %.2e ineq %.2e%s\n", it, mu, res[0], res[1], res[2],
                exact ? "" : " (scaled)");
#endif
        int done = mu <= TOL_COMP && res[1] <= TOL_EQ && res[2] <= TOL_INEQ;
        if (done && !exact) { /* confirm on the real residuals; rounding may have left more than the scaling says */
            comp = residuals(h, res);
            exact = 1;
            it--;
            continue;
        }
        if (done) { status = 0; break; }
        if (it >= h->iter_max) {
            if (!exact) comp = residuals(h, res); /* report the real residuals */
            break;
        }
        if (factorize(h)) {
            /* the barrier Hessian is ~lam^2/mu: near the end, rounding can leave a Riccati block
               numerically indefinite. A primal-feasible iterate that close to the end is kept (its mu,
               reported, says how close); anything earlier is a failed solve. */
            if (!exact) comp = residuals(h, res);
            mu = n_sides > 0 ? comp / n_sides : 0.0;
            status = mu <= TOL_COMP_NEAR && res[1] <= TOL_EQ && res[2] <= TOL_INEQ ? 0 : -3;
            break;
        }
        sweep_t pred = direction(h, 0, 0.0, 1.0);
        double a_aff = pred.alpha;
        double mu_aff = n_sides > 0 ? (comp + a_aff * pred.s1 + a_aff * a_aff * pred.s2) / n_sides : 0.0;
        double ratio = mu > 0.0 ? mu_aff / mu : 0.0;
        /* fraction to the boundary, closer to 1 as mu falls (as Ipopt's tau = max(tau_min, 1 - mu)): with a
           fixed 0.995 every residual only shrinks 200-fold per iteration */
        double tau = 1.0 - mu < TAU ? TAU : 1.0 - mu;
        sweep_t corr = direction(h, 1, ratio * ratio * ratio * mu, 1.0 / tau); /* a full step past 1/tau */
        double alpha = tau * corr.alpha;
#ifdef SWARMD_TRACE
        fprintf(stderr, "    a_aff %.3f sigma %.2e alpha %.4f\n", a_aff, ratio * ratio * ratio, alpha);
#endif
        if (alpha < ALPHA_MIN) { status = 2; break; }
        comp = take_step(h, alpha, res);
        exact = 0;
    }
    info[0] = it;
    info[1] = res[0]; info[2] = res[1]; info[3] = res[2]; info[4] = mu;
    for (k = 0; k <= N; k++) memcpy(dw + k * sw, h->st[k].z, sizeof(double) * (k < N ? sw : NX));
    return status;
}
