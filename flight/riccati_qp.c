/* One SQP-RTI QP per call, solved by swarmd's own fixed-size Riccati interior-point method.
 *
 * Same interface, index maps and QP as flight/hpipm_qp.c (the QP-data function compiled in, the
 * Jacobian's nonzeros scattered into per-stage blocks, the cost halved as CasADi does), but the
 * OCP-QP is solved here instead of by hpipm. Why: the BLASFEO that CasADi's wheel ships is built
 * for its GENERIC target, and at this problem's size hpipm spent 75-100 us per IPM iteration here
 * (docs/flight.md#solver). With the dimensions fixed at compile time (SWARMD_NX, SWARMD_NU,
 * SWARMD_NG_MAX, prepended by flight/hpipm_direct.py), rows padded to whole vectors and the host's
 * vector units (-O3 -march=native), the small dense kernels are written on vector types of four
 * doubles with compile-time vector ranges, so their sums stay in registers; the symmetric blocks are
 * formed by their upper triangle only, and rows skip the vectors that the model's structure leaves
 * zero (x's leading ones in [A B]', trailing ones in [A B]). Plain scalar loops let gcc spill partial
 * sums through memory in halves (store-forwarding stalls): that form took 1.6x as long.
 *
 * Method: infeasible-start primal-dual interior point with Mehrotra's predictor-corrector and one
 * step length for primal and dual variables; the Newton system is solved by a Riccati recursion
 * over the stages (one factorization per iteration, two solves). x_0 must be fixed (lbx_0 = ubx_0,
 * as the NMPC's measured state is): it is substituted, not barriered. A bound beyond +-big/2 is
 * absent. Every other bound and general-row bound is a "side": sign * value - bound - t = 0 with
 * its own slack t > 0 and multiplier lam > 0 (lower: sign +1, bound lb; upper: sign -1, bound
 * -ub). Sides are stored densely by value, a lower and an upper lane per value: an absent one has
 * presence 0, bound -1, t = 1 and lam = 0, which makes each of its terms exactly 0, so every loop
 * over the sides is whole vectors with no index lists and no branches (an indexed list of the
 * present sides, half as many lanes, was 1.1x slower). An input with lb = ub is held at its value
 * (its row and column of the Newton system become the identity's); a state with lb = ub keeps both
 * sides (their slacks shrink to zero).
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
#define NXP ((NX + 3) & ~3)
#define NZP ((NZ + 3) & ~3)
#define NXV (NXP / 4) /* whole vectors of four doubles per row */
#define NZV (NZP / 4)
#define AL __attribute__((aligned(32)))
#define NGP ((NGA + 3) & ~3)
#define NC (NZP + NGP) /* a stage's constrained values: the variables, then the general rows (each padded) */
#define NCV (NC / 4)

/* GCC/Clang vector extensions: four doubles, lowered to the host's vector unit (AVX2 here, NEON pairs
   on ARM); may_alias because rows are also read and written as doubles */
typedef double v4 __attribute__((vector_size(32), __may_alias__));
typedef long long v4i __attribute__((vector_size(32), __may_alias__));
#define VR(row, v) (((v4 *)(row))[v]) /* vector v of a 32-byte-aligned row */
#define VC(row, v) (((const v4 *)(row))[v])
/* acc[v] += c * row[v] for v in [v0, w); with v0 and w constants the loop unrolls and acc stays in registers */
#define AXPY_V(acc, c, row, v0, w)                                  \
    do {                                                            \
        v4 c4_ = (v4){0.0, 0.0, 0.0, 0.0} + (c);                    \
        for (int v_ = (v0); v_ < (w); v_++) acc[v_] += c4_ * VC(row, v_); \
    } while (0)

#define TOL_EQ 1e-8
#define TOL_INEQ 1e-8
#define TOL_COMP 1e-8      /* hpipm's speed_abs exit (mean complementarity) */
#define TOL_COMP_NEAR 1e-6 /* ... and where a breakdown of the factorization still counts as solved */
#define TAU 0.995 /* fraction of the step to the boundary */
#define THR 1e-1  /* initial slacks at least this (hpipm's cold start does the same) */
#define ALPHA_MIN 1e-12

typedef struct {
    /* data */
    double AB[NZ][NXP] AL, X[NX][NZP] AL, CD[NGA][NZP] AL;
    double b[NXP] AL, h[NZP] AL, g[NZP] AL;
    int nz, ng;
    unsigned char fix[NZ]; /* an input with lb = ub: held at its value, not barriered */
    int ab_n[NZ], ab_r[NZ][NX]; /* structural nonzeros of AB[j] */
    int cd_n[NZ], cd_i[NZ][NGA]; /* structural nonzeros of CD's column j: the rows i */
    int x_ord[NX], x_grp[NZV + 1]; /* X's rows by their first nonzero vector: x_ord[x_grp[v] .. x_grp[v+1]) */
    int ab_grp[NXV + 2]; /* AB's rows j (in order) by the vector after their last nonzero: ab_ord likewise */
    int ab_ord[NZ];
    /* sides by value, lower (suffix L) and upper (U): presence (1 or 0) and bound (lb, or -ub); an
       absent side has bound -1, t = 1 and lam = 0, which makes every term of it exactly 0 */
    int ns;
    double mL[NC] AL, mU[NC] AL, bL[NC] AL, bU[NC] AL;
    /* iterate */
    double z[NZP] AL, pi[NXP] AL, tL[NC] AL, tU[NC] AL, lL[NC] AL, lU[NC] AL;
    /* per iteration: residuals, 1/t, lam/t, the barrier Hessian per value */
    double rs[NZP] AL, rd[NXP] AL, rL[NC] AL, rU[NC] AL, iL[NC] AL, iU[NC] AL, gL[NC] AL, gU[NC] AL, srow[NC] AL;
    /* Newton direction, the predictor's products dlam*dt */
    double dz[NZP] AL, dpi[NXP] AL, dtL[NC] AL, dtU[NC] AL, dlL[NC] AL, dlU[NC] AL, cL[NC] AL, cU[NC] AL;
    /* Riccati */
    double P[NX][NXP] AL, p[NXP] AL, L[NU][NU], Linv[NU], K[NU][NXP] AL, kf[NU], gh[NZP] AL;
    double G[NU][NXP] AL, gff[NU]; /* the step's feedback du = G dx + gff: G = -L^-T K, gff = -L^-T kf */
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
    h->st = aligned_alloc(32, (N + 1) * sizeof(stage_t)); /* sizeof is a multiple of 32 (AL members) */
    if (h->st) memset(h->st, 0, (N + 1) * sizeof(stage_t));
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
        if (k < N) { /* X's row r has nonzeros from column min{j : r in AB[j]}; AB[j]'s last nonzero row */
            int first[NX], n = 0, v;
            for (r = 0; r < NX; r++) first[r] = NZ;
            for (j = 0; j < NZ; j++)
                for (i = 0; i < s->ab_n[j]; i++)
                    if (j < first[s->ab_r[j][i]]) first[s->ab_r[j][i]] = j;
            for (v = 0; v < NZV; v++) {
                s->x_grp[v] = n;
                for (r = 0; r < NX; r++)
                    if (first[r] / 4 == v || (v == NZV - 1 && first[r] >= NZ)) s->x_ord[n++] = r;
            }
            s->x_grp[NZV] = n;
            n = 0;
            for (v = 0; v <= NXV; v++) { /* group v: rows j whose nonzeros end within vector v - 1 */
                s->ab_grp[v] = n;
                for (j = 0; j < NZ; j++) {
                    int end = s->ab_n[j] ? s->ab_r[j][s->ab_n[j] - 1] / 4 + 1 : 0;
                    if (end == v) s->ab_ord[n++] = j;
                }
            }
            s->ab_grp[NXV + 1] = n;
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

/* Unit vectors, for a diagonal entry added in registers; the mask of the x lanes of x's last vector */
static const v4 E4[4] = {{1.0, 0.0, 0.0, 0.0}, {0.0, 1.0, 0.0, 0.0}, {0.0, 0.0, 1.0, 0.0}, {0.0, 0.0, 0.0, 1.0}};
#define XLANE(i) (4 * (NXV - 1) + (i) < NX ? -1LL : 0LL)
static const v4i XMASK = {XLANE(0), XLANE(1), XLANE(2), XLANE(3)};

/* Code per block of four rows, with its first vector a compile-time constant (so AXPY_V unrolls):
   BLOCKS(B, n) runs B(0) .. B(n - 1); up to 8 vectors (rows of 32 doubles) */
#define BLOCKS(B, n) B(0) B(1) B(2) B(3) B(4) B(5) B(6) B(7)
#if NZV > 8
#error "rows wider than 8 vectors: extend BLOCKS"
#endif

static inline double hsum(v4 a) { return (a[0] + a[1]) + (a[2] + a[3]); }
static const v4i ABSMASK = {0x7fffffffffffffffLL, 0x7fffffffffffffffLL, 0x7fffffffffffffffLL, 0x7fffffffffffffffLL};
static inline v4 vabs(v4 a) { return (v4)((v4i)a & ABSMASK); }
static inline v4 vblend(v4i m, v4 a, v4 b) { return (v4)(((v4i)a & m) | ((v4i)b & ~m)); } /* m ? a : b */
static inline v4 vmax(v4 a, v4 b) { return vblend(a > b, a, b); }
static inline v4 vmin(v4 a, v4 b) { return vblend(a < b, a, b); }
static inline double hmax(v4 a) { double x = a[0] > a[1] ? a[0] : a[1], y = a[2] > a[3] ? a[2] : a[3]; return x > y ? x : y; }
static inline double hmin(v4 a) { double x = a[0] < a[1] ? a[0] : a[1], y = a[2] < a[3] ? a[2] : a[3]; return x < y ? x : y; }
static inline int any(v4i m) { return (m[0] | m[1] | m[2] | m[3]) != 0; }
#define VZERO ((v4){0.0, 0.0, 0.0, 0.0})

/* the stage's constrained values at z: the variables, then the general rows CD z */
static void row_values(const stage_t *s, const double *z, double *v) {
    int i, c;
    for (c = 0; c < NZV; c++) VR(v, c) = VC(z, c);
    for (c = NZV; c < NCV; c++) VR(v, c) = VZERO; /* rows past ng: no sides, but their terms need v finite */
    for (i = 0; i < s->ng; i++) {
        v4 acc = VC(s->CD[i], 0) * VC(z, 0);
        for (c = 1; c < NZV; c++) acc += VC(s->CD[i], c) * VC(z, c);
        v[NZP + i] = hsum(acc);
    }
}

/* out += J' y over the stage's values (y per value, its padding 0) */
static void add_jt(const stage_t *s, const double *y, double *out) {
    v4 acc[NZV];
    int i, c;
    for (c = 0; c < NZV; c++) acc[c] = VC(out, c) + VC(y, c);
    for (i = 0; i < s->ng; i++) AXPY_V(acc, y[NZP + i], s->CD[i], 0, NZV);
    for (c = 0; c < NZV; c++) VR(out, c) = acc[c];
}

/* y = x + X' c with X's rows (x_ord, x_grp) from their first nonzero vector: the stage's
   [A B]' c (NZP wide) */
static void add_xt(const stage_t *s, const double *c, const double *x, double *y) {
    v4 acc[NZV];
    int a, v;
    for (v = 0; v < NZV; v++) acc[v] = VC(x, v);
#define XT_BLOCK(V0)                                          \
    if ((V0) < NZV)                                           \
        for (a = s->x_grp[V0]; a < s->x_grp[(V0) + 1]; a++) { \
            int rr = s->x_ord[a];                             \
            AXPY_V(acc, c[rr], s->X[rr], (V0), NZV);          \
        }
    BLOCKS(XT_BLOCK, NZV)
    for (v = 0; v < NZV; v++) VR(y, v) = acc[v];
}

/* y = x + [A B] z over AB's rows, each up to its last nonzero vector (ab_ord, ab_grp): NXP wide */
static void add_ab(const stage_t *s, const double *z, const double *x, double *y) {
    v4 acc[NXV];
    int a, v;
    for (v = 0; v < NXV; v++) acc[v] = VC(x, v);
#define AB_BLOCK(V0)                                                   \
    if ((V0) <= NXV)                                                   \
        for (a = s->ab_grp[V0]; a < s->ab_grp[(V0) + 1]; a++) {        \
            int jj = s->ab_ord[a];                                     \
            AXPY_V(acc, z[jj], s->AB[jj], 0, (V0) <= NXV ? (V0) : 0);  \
        }
    BLOCKS(AB_BLOCK, NXV + 1)
    for (v = 0; v < NXV; v++) VR(y, v) = acc[v];
}

/* y = x + P c (P symmetric, full rows), NXP wide */
static void add_p(const double (*P)[NXP], const double *c, const double *x, double *y) {
    v4 acc[NXV];
    int r, v;
    for (v = 0; v < NXV; v++) acc[v] = VC(x, v);
    for (r = 0; r < NX; r++) AXPY_V(acc, c[r], P[r], 0, NXV);
    for (v = 0; v < NXV; v++) VR(y, v) = acc[v];
}

/* Sums over the sides as vectors: lam t, max |r|, and r itself (NaN-sticky, which vmax is not) */
typedef struct {
    v4 comp, rmax, rsum;
} side_sums;

/* Lane block c of a stage's sides at slacks t, multipliers lam and residuals r: stores them with what
   the next Newton system needs (1/t, lam/t, the barrier per value) and adds to the sums */
static inline void set_sides(stage_t *s, int c, v4 tl, v4 tu, v4 ll, v4 lu, v4 rl, v4 ru, side_sums *sum) {
    v4 il = 1.0 / tl, iu = 1.0 / tu;
    VR(s->tL, c) = tl; VR(s->tU, c) = tu; VR(s->lL, c) = ll; VR(s->lU, c) = lu;
    VR(s->rL, c) = rl; VR(s->rU, c) = ru; VR(s->iL, c) = il; VR(s->iU, c) = iu;
    VR(s->gL, c) = ll * il; VR(s->gU, c) = lu * iu;
    VR(s->srow, c) = ll * il + lu * iu;
    sum->comp += ll * tl + lu * tu;
    sum->rmax = vmax(sum->rmax, vmax(vabs(rl), vabs(ru)));
    sum->rsum += rl + ru;
}

/* sum(lam t); *r_max = max |r|, NaN if any residual summed was NaN */
static double side_totals(side_sums sum, double *r_max) {
    *r_max = isfinite(hsum(sum.rsum)) ? hmax(sum.rmax) : NAN;
    return hsum(sum.comp);
}

/* The targets of lam t in lane block c: sigma mu minus the predictor's dlam dt (corrector), 0 (predictor) */
static inline void targets(const stage_t *s, int c, int corrector, v4 smu, v4 *tl, v4 *tu) {
    *tl = corrector ? (v4)((smu - VC(s->cL, c)) * VC(s->mL, c)) : VZERO;
    *tu = corrector ? (v4)((smu - VC(s->cU, c)) * VC(s->mU, c)) : VZERO;
}

/* Residuals at the iterate into res = [stat, eq, ineq] (max abs); returns the sum of lam*t. Also sets
   1/t, lam/t and the barrier Hessian per value for this iteration. */
static double residuals(swarmd_qp *h, double *res) {
    int N = h->N, k, j, r, c;
    double rs_max = 0.0, rd_max = 0.0, ri_max;
    double v[NC] AL, y[NC] AL;
    side_sums sum = {VZERO, VZERO, VZERO};
    for (k = 0; k <= N; k++) {
        stage_t *s = h->st + k;
        /* stationarity: H z + g + [A B]' pi_k - [pi_{k-1}; 0] - J' (sign lam) */
        for (j = 0; j < NZV; j++) VR(s->rs, j) = VC(s->h, j) * VC(s->z, j) + VC(s->g, j);
        if (k < N) add_xt(s, s->pi, s->rs, s->rs);
        if (k > 0) /* pi's padding is 0 */
            for (j = 0; j < NXV; j++) VR(s->rs, j) -= VC(h->st[k - 1].pi, j);
        row_values(s, s->z, v);
        for (c = 0; c < NCV; c++) { /* r = sign v - bound - t; y = -J' (sign lam) per value */
            v4 vc = VC(v, c), tl = VC(s->tL, c), tu = VC(s->tU, c), ll = VC(s->lL, c), lu = VC(s->lU, c);
            set_sides(s, c, tl, tu, ll, lu, VC(s->mL, c) * vc - VC(s->bL, c) - tl,
                      -VC(s->mU, c) * vc - VC(s->bU, c) - tu, &sum);
            VR(y, c) = lu - ll;
        }
        add_jt(s, y, s->rs);
        for (j = 0; j < s->nz; j++) { /* x_0 and fixed inputs: no stationarity for them */
            if (s->fix[j] || (k == 0 && j < NX)) s->rs[j] = 0.0;
            else if (fabs(s->rs[j]) > rs_max) rs_max = fabs(s->rs[j]);
        }
        if (k < N) {
            /* dynamics: A x + B u + b - x_{k+1} */
            const double *zn = h->st[k + 1].z;
            double bz[NXP] AL;
            for (j = 0; j < NXV; j++) VR(bz, j) = VC(s->b, j) - VC(zn, j);
            VR(bz, NXV - 1) = (v4)((v4i)VC(bz, NXV - 1) & XMASK); /* the padding read z_{k+1}'s inputs */
            add_ab(s, s->z, bz, s->rd);
            for (r = 0; r < NX; r++)
                if (fabs(s->rd[r]) > rd_max) rd_max = fabs(s->rd[r]);
        }
    }
    double comp = side_totals(sum, &ri_max);
    res[0] = rs_max; res[1] = rd_max; res[2] = ri_max;
    return comp;
}

/* Riccati factorization of the Newton system, from the last stage: P_N, then per stage
   M = H + diag(barrier) + CD' diag(barrier) CD + [A B]' P_{k+1} [A B], L L' = M_uu, K = L^-1 M_ux,
   P_k = M_xx - K' K. M is symmetric: only its upper triangle is formed, by whole vectors (row j from
   vector j/4 on). Returns -1 if an M_uu is not positive definite. */
static int factorize(swarmd_qp *h) {
    int N = h->N, k, i, a, r, c;
    double M[NZ][NZP] AL, T[NX][NZP] AL, W[NGA][NZP] AL;
    for (k = N; k >= 0; k--) {
        stage_t *s = h->st + k;
        const stage_t *n1 = h->st + (k < N ? k + 1 : k);
        for (i = 0; i < s->ng; i++) {
            v4 sgi = (v4){0.0, 0.0, 0.0, 0.0} + s->srow[NZP + i];
            for (c = 0; c < NZV; c++) VR(W[i], c) = sgi * VC(s->CD[i], c);
        }
        if (k < N) /* T = P X, row c: sum_r P[c][r] X[r], X's rows from their first nonzero vector */
            for (c = 0; c < NX; c++) {
                v4 acc[NZV];
                for (r = 0; r < NZV; r++) acc[r] = (v4){0.0, 0.0, 0.0, 0.0};
#define T_BLOCK(V0)                                                   \
    if ((V0) < NZV)                                                   \
        for (a = s->x_grp[V0]; a < s->x_grp[(V0) + 1]; a++) {         \
            int rr = s->x_ord[a];                                     \
            AXPY_V(acc, n1->P[c][rr], s->X[rr], (V0), NZV);           \
        }
                BLOCKS(T_BLOCK, NZV)
                for (r = 0; r < NZV; r++) VR(T[c], r) = acc[r];
            }
        /* M's row j from vector j/4: (h_j + barrier_j) e_j + sum over CD's rows i with CD[i][j] != 0 of
           CD[i][j] barrier_i CD[i] + sum over AB[j]'s nonzeros r of AB[j][r] T[r] */
        int j0 = k == 0 ? NX : 0, jn = s->nz; /* stage 0 needs M's input rows only */
#define M_BLOCK(V0)                                                                         \
    if ((V0) < NZV)                                                                         \
        for (int j = 4 * (V0) > j0 ? 4 * (V0) : j0; j < 4 * (V0) + 4 && j < jn; j++) {      \
            v4 acc[NZV];                                                                    \
            for (a = (V0); a < NZV; a++) acc[a] = (v4){0.0, 0.0, 0.0, 0.0};                 \
            acc[V0] = E4[j - 4 * (V0)] * (s->h[j] + s->srow[j]);                             \
            for (a = 0; a < s->cd_n[j]; a++) {                                              \
                int ii = s->cd_i[j][a];                                                     \
                AXPY_V(acc, s->CD[ii][j], W[ii], (V0), NZV);                                \
            }                                                                               \
            if (k < N)                                                                      \
                for (a = 0; a < s->ab_n[j]; a++) {                                          \
                    int rr = s->ab_r[j][a];                                                 \
                    AXPY_V(acc, s->AB[j][rr], T[rr], (V0), NZV);                            \
                }                                                                           \
            for (a = (V0); a < NZV; a++) VR(M[j], a) = acc[a];                              \
        }
        BLOCKS(M_BLOCK, NZV)
        if (k == N) { /* P_N = M_xx: the upper triangle by vectors, then mirrored */
            for (r = 0; r < NX; r++)
                for (c = r / 4; c < NXV; c++) {
                    v4 m = VC(M[r], c);
                    VR(s->P[r], c) = c == NXV - 1 ? (v4)((v4i)m & XMASK) : m;
                }
            goto mirror;
        }
        /* a fixed input: its row and column become the identity's, so its step is 0 */
        for (a = 0; a < NU; a++)
            if (s->fix[NX + a]) {
                for (c = 0; c < NX + a; c++) M[c][NX + a] = 0.0;
                for (c = NX + a + 1; c < NZ; c++) M[NX + a][c] = 0.0;
                M[NX + a][NX + a] = 1.0;
            }
        /* L L' = M_uu (upper triangle: M_uu[a][j] = M[NX + j][NX + a] for j <= a) */
        for (a = 0; a < NU; a++) {
            int jj;
            for (jj = 0; jj <= a; jj++) {
                double acc = M[NX + jj][NX + a];
                for (c = 0; c < jj; c++) acc -= s->L[a][c] * s->L[jj][c];
                if (jj == a) {
                    if (!(acc > 0.0)) return -1;
                    s->L[a][a] = sqrt(acc);
                    s->Linv[a] = 1.0 / s->L[a][a];
                } else {
                    s->L[a][jj] = acc * s->Linv[jj];
                }
            }
            for (jj = a + 1; jj < NU; jj++) s->L[a][jj] = 0.0;
        }
        if (k == 0) break; /* x_0 fixed: no gain, no P_0 */
        /* K = L^-1 M_ux by rows (vectors over x), M_ux[a][r] = M[r][NX + a]; the padding lanes 0 */
        for (a = 0; a < NU; a++)
            for (r = 0; r < NXV; r++) {
                v4 acc;
                for (i = 0; i < 4; i++) acc[i] = 4 * r + i < NX ? M[4 * r + i][NX + a] : 0.0;
                for (c = 0; c < a; c++) acc -= s->L[a][c] * VC(s->K[c], r);
                VR(s->K[a], r) = acc * s->Linv[a];
            }
        /* L' G = -K, from the last row up: the forward pass then needs no triangular solve */
        for (a = NU - 1; a >= 0; a--)
            for (r = 0; r < NXV; r++) {
                v4 acc = -VC(s->K[a], r);
                for (c = a + 1; c < NU; c++) acc -= s->L[c][a] * VC(s->G[c], r);
                VR(s->G[a], r) = acc * s->Linv[a];
            }
        /* P = M_xx - K' K, the upper triangle by vectors, then mirrored */
#define P_BLOCK(V0)                                                                   \
    if ((V0) < NXV)                                                                   \
        for (r = 4 * (V0); r < 4 * (V0) + 4 && r < NX; r++) {                          \
            v4 acc[NXV];                                                              \
            for (a = (V0); a < NXV; a++) acc[a] = VC(M[r], a);                        \
            acc[NXV - 1] = (v4)((v4i)acc[NXV - 1] & XMASK);                           \
            for (a = 0; a < NU; a++) AXPY_V(acc, -s->K[a][r], s->K[a], (V0), NXV);    \
            for (a = (V0); a < NXV; a++) VR(s->P[r], a) = acc[a];                     \
        }
        BLOCKS(P_BLOCK, NXV)
    mirror:
        for (r = 4; r < NX; r++)
            for (c = 0; c < 4 * (r / 4); c++) s->P[r][c] = s->P[c][r];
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
    int N = h->N, k, j, r, a, c;
    double y[NC] AL, v[NC] AL;
    sweep_t out = {cap, 0.0, 0.0};
    v4 smu = VZERO + sigma_mu, vcap = VZERO + cap, amin = vcap, s1 = VZERO, s2 = VZERO;
    /* backward: gh = rs - J' (sign rho), rho = target/t - lam - (lam/t) r; p_N = gh_N;
       m = gh_k + [A B]' (P_{k+1} rd_k + p_{k+1}); kf = L^-1 m_u; gff = -L^-T kf; p_k = m_x - K' kf */
    for (k = N; k >= 0; k--) {
        stage_t *s = h->st + k;
        for (c = 0; c < NCV; c++) {
            v4 tgl, tgu;
            targets(s, c, corrector, smu, &tgl, &tgu);
            v4 rhl = tgl * VC(s->iL, c) - VC(s->lL, c) - VC(s->gL, c) * VC(s->rL, c);
            v4 rhu = tgu * VC(s->iU, c) - VC(s->lU, c) - VC(s->gU, c) * VC(s->rU, c);
            VR(y, c) = rhu - rhl;
        }
        memcpy(s->gh, s->rs, sizeof(s->gh));
        add_jt(s, y, s->gh);
        if (k == N) {
            for (r = 0; r < NXP; r++) s->p[r] = r < NX ? s->gh[r] : 0.0;
            continue;
        }
        const stage_t *n1 = h->st + k + 1;
        double vv[NXP] AL, m[NZP] AL;
        add_p(n1->P, s->rd, n1->p, vv);
        add_xt(s, vv, s->gh, m);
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
            v4 acc[NXV];
            for (r = 0; r < NXV; r++) acc[r] = VC(m, r);
            acc[NXV - 1] = (v4)((v4i)acc[NXV - 1] & XMASK);
            for (a = 0; a < NU; a++) AXPY_V(acc, -s->kf[a], s->K[a], 0, NXV);
            for (r = 0; r < NXV; r++) VR(s->p, r) = acc[r];
        }
    }
    /* forward: dx_0 = 0; du = G dx + gff (= -L^-T (K dx + kf)); dx_{k+1} = A dx + B du + rd;
       dpi_k = P dx_{k+1} + p; then stage k's dt = sign J dz + r, dlam = target/t - lam - (lam/t) dt */
    memset(h->st[0].dz, 0, sizeof(h->st[0].dz));
    for (k = 0; k <= N; k++) {
        stage_t *s = h->st + k;
        if (k < N) {
            stage_t *n1 = h->st + k + 1;
            double du[NU];
            for (a = 0; a < NU; a++) {
                double acc = s->gff[a];
                if (k > 0) {
                    v4 d4 = VC(s->G[a], 0) * VC(s->dz, 0);
                    for (r = 1; r < NXV; r++) d4 += VC(s->G[a], r) * VC(s->dz, r);
                    acc += hsum(d4);
                }
                du[a] = acc;
            }
            /* dz's vectors from x's last on, built in registers (a narrow store followed by a wide load
               of the same bytes stalls) */
            for (r = NX / 4; r < NZV; r++) {
                v4 d4;
                for (a = 0; a < 4; a++) {
                    int idx = 4 * r + a;
                    d4[a] = idx < NX ? s->dz[idx] : idx < NZ ? du[idx - NX] : 0.0;
                }
                VR(s->dz, r) = d4;
            }
            add_ab(s, s->dz, s->rd, n1->dz); /* rd's padding is 0: so is dz_{k+1}'s */
            for (r = NXV; r < NZV; r++) VR(n1->dz, r) = VZERO; /* until its du is known */
            if (corrector) /* the predictor's dpi is never used: only its slacks and multipliers are */
                add_p(n1->P, n1->dz, n1->p, s->dpi);
        }
        row_values(s, s->dz, v);
        for (c = 0; c < NCV; c++) {
            v4 vc = VC(v, c), tl = VC(s->tL, c), tu = VC(s->tU, c), ll = VC(s->lL, c), lu = VC(s->lU, c);
            v4 tgl, tgu;
            targets(s, c, corrector, smu, &tgl, &tgu);
            v4 dtl = VC(s->mL, c) * vc + VC(s->rL, c), dtu = VC(s->rU, c) - VC(s->mU, c) * vc;
            v4 dll = tgl * VC(s->iL, c) - ll - VC(s->gL, c) * dtl;
            v4 dlu = tgu * VC(s->iU, c) - lu - VC(s->gU, c) * dtu;
            VR(s->dtL, c) = dtl; VR(s->dtU, c) = dtu; VR(s->dlL, c) = dll; VR(s->dlU, c) = dlu;
            /* the longest step <= cap keeping t and lam >= 0: ratios only where the cap would cross 0 */
            v4i xl = tl + vcap * dtl < 0.0, xu = tu + vcap * dtu < 0.0, yl = ll + vcap * dll < 0.0,
                yu = lu + vcap * dlu < 0.0;
            if (any(xl | xu | yl | yu)) {
                amin = vmin(amin, vblend(xl, -tl / dtl, vcap));
                amin = vmin(amin, vblend(xu, -tu / dtu, vcap));
                amin = vmin(amin, vblend(yl, -ll / dll, vcap));
                amin = vmin(amin, vblend(yu, -lu / dlu, vcap));
            }
            if (!corrector) {
                v4 cl = dll * dtl, cu = dlu * dtu;
                VR(s->cL, c) = cl; VR(s->cU, c) = cu;
                s1 += ll * dtl + tl * dll + lu * dtu + tu * dlu;
                s2 += cl + cu;
            }
        }
    }
    out.alpha = hmin(amin);
    out.s1 = hsum(s1);
    out.s2 = hsum(s2);
    return out;
}

/* x += a dx and r *= keep over n vectors, adding max |r| and r (NaN-sticky) to rmax and rsum */
static inline void advance(double *x, const double *dx, double *r, int n, v4 va, v4 vk, v4 *rmax, v4 *rsum) {
    for (int j = 0; j < n; j++) {
        VR(x, j) += va * VC(dx, j);
        v4 rj = vk * VC(r, j);
        VR(r, j) = rj;
        *rmax = vmax(*rmax, vabs(rj));
        *rsum += rj;
    }
}

/* The step, and what the next iteration needs of the new iterate: every residual of a QP is linear in
   the iterate and the direction zeroes its linearization, so each shrinks by exactly (1 - alpha)
   (up to rounding; the exit test recomputes them, see swarmd_qp_solve); 1/t, lam/t and the barrier
   per value are recomputed. Returns sum(lam t) and writes the residuals' max abs to res. */
static double take_step(swarmd_qp *h, double alpha, double *res) {
    v4 va = VZERO + alpha, vk = VZERO + (1.0 - alpha), rsm = VZERO, rdm = VZERO;
    side_sums sum = {VZERO, VZERO, VZERO};
    for (int k = 0; k <= h->N; k++) {
        stage_t *s = h->st + k;
        advance(s->z, s->dz, s->rs, NZV, va, vk, &rsm, &sum.rsum);
        advance(s->pi, s->dpi, s->rd, NXV, va, vk, &rdm, &sum.rsum);
        for (int c = 0; c < NCV; c++)
            set_sides(s, c, VC(s->tL, c) + va * VC(s->dtL, c), VC(s->tU, c) + va * VC(s->dtU, c),
                      VC(s->lL, c) + va * VC(s->dlL, c), VC(s->lU, c) + va * VC(s->dlU, c), vk * VC(s->rL, c),
                      vk * VC(s->rU, c), &sum);
    }
    double comp = side_totals(sum, &res[2]); /* NaN there if any residual is NaN: vmax drops it */
    res[0] = hmax(rsm);
    res[1] = hmax(rdm);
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
        for (j = 0; j < NC; j++) { s->mL[j] = s->mU[j] = 0.0; s->bL[j] = s->bU[j] = -1.0; }
        for (j = (k == 0 ? NX : 0); j < s->nz + ng; j++) { /* x_0 is substituted: no sides */
            int gen_row = j >= s->nz;
            if (!gen_row && j >= NX && lbx[o + j] == ubx[o + j]) { s->fix[j] = 1; continue; }
            int row = gen_row ? NZP + (j - s->nz) : j;
            double lo = gen_row ? h->d.lg[gen + j - s->nz] : lbx[o + j];
            double hi = gen_row ? h->d.ug[gen + j - s->nz] : ubx[o + j];
            if (lo > -half_big) { s->mL[row] = 1.0; s->bL[row] = lo; ns++; }
            if (hi < half_big) { s->mU[row] = 1.0; s->bU[row] = -hi; ns++; }
        }
        s->ns = ns;
        gen += ng;
    }
    return 0;
}

/* hpipm's cold start: z = 0 moved inside its bounds, x_0 at its value, slacks at least THR,
   lam = mu0 / t */
static void initialize(swarmd_qp *h, const double *lbx) {
    int N = h->N, k, j;
    double v[NC] AL, lo[NZ], hi[NZ];
    for (k = 0; k <= N; k++) {
        stage_t *s = h->st + k;
        memset(s->z, 0, sizeof(s->z));
        memset(s->pi, 0, sizeof(s->pi));
        if (k == 0) memcpy(s->z, lbx, sizeof(double) * NX);
        for (j = 0; j < NZ; j++) {
            lo[j] = s->mL[j] != 0.0 ? s->bL[j] : -INFINITY;
            hi[j] = s->mU[j] != 0.0 ? -s->bU[j] : INFINITY;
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
        for (j = 0; j < NC; j++) {
            double tl = v[j] - s->bL[j], tu = -v[j] - s->bU[j];
            s->tL[j] = s->mL[j] != 0.0 ? (tl > THR ? tl : THR) : 1.0;
            s->tU[j] = s->mU[j] != 0.0 ? (tu > THR ? tu : THR) : 1.0;
            s->lL[j] = s->mL[j] != 0.0 ? h->mu0 / s->tL[j] : 0.0;
            s->lU[j] = s->mU[j] != 0.0 ? h->mu0 / s->tU[j] : 0.0;
            s->cL[j] = s->cU[j] = 0.0;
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
