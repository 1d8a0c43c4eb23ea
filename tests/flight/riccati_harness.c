/* Test harness for flight/riccati_qp.c on another architecture (tests/flight/test_riccati_arm.py):
 * reads a problem variant's create arguments and recorded QPs with this host's results from the file
 * argv[1], solves each QP and prints one line: the largest |dw - host's dw|, how many statuses and
 * iteration counts differ, how many solves failed. Record: int32 count, int32 kind (0 int32, 1 double),
 * then the values; the order is the one test_riccati_arm.py writes.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

typedef struct swarmd_qp swarmd_qp;
swarmd_qp *swarmd_qp_create(int N, int nx, int nu, const int *ng, int stage_w, int n_g, int nnz, const int *jac_dst,
                            const int *g_b, const int *g_gen, const int *blk_off, int blk_size, const double *hdiag,
                            const double *lo_off, const double *hi_off, double big, int mode, int iter_max, double mu0);
int swarmd_qp_solve(swarmd_qp *h, const double *w, const double *nb, const double *d, const double *gains,
                    const double *lbx, const double *ubx, const double *grad, double *dw, double *info);

static FILE *in;

static void *record(int kind, int *n) {
    int head[2];
    if (fread(head, sizeof(int), 2, in) != 2 || head[1] != kind || head[0] < 0) {
        fprintf(stderr, "harness: bad record\n");
        exit(2);
    }
    size_t size = kind ? sizeof(double) : sizeof(int);
    void *p = malloc(size * (head[0] ? head[0] : 1));
    if (!p || fread(p, size, head[0], in) != (size_t)head[0]) {
        fprintf(stderr, "harness: short record\n");
        exit(2);
    }
    if (n) *n = head[0];
    return p;
}

int main(int argc, char **argv) {
    if (argc != 2 || !(in = fopen(argv[1], "rb"))) return 2;
    int *dims = record(0, NULL), *ng = record(0, NULL), *misc = record(0, NULL);
    int *jac_dst = record(0, NULL), *g_b = record(0, NULL), *g_gen = record(0, NULL), *blk_off = record(0, NULL);
    double *hdiag = record(1, NULL), *lo = record(1, NULL), *hi = record(1, NULL), *big_mu0 = record(1, NULL);
    swarmd_qp *h = swarmd_qp_create(dims[0], dims[1], dims[2], ng, misc[0], misc[1], misc[2], jac_dst, g_b, g_gen,
                                    blk_off, misc[3], hdiag, lo, hi, big_mu0[0], misc[4], misc[5], big_mu0[1]);
    if (!h) {
        fprintf(stderr, "harness: create failed\n");
        return 2;
    }
    int *count = record(0, NULL), status_differs = 0, iterations_differ = 0, failed = 0;
    double worst = 0.0, info[5];
    for (int q = 0; q < count[0]; q++) {
        int n_w;
        double *a[7];
        for (int i = 0; i < 7; i++) a[i] = record(1, i == 0 ? &n_w : NULL);
        double *host_dw = record(1, NULL);
        int *host = record(0, NULL); /* status, iterations */
        double *dw = malloc(sizeof(double) * n_w);
        int status = swarmd_qp_solve(h, a[0], a[1], a[2], a[3], a[4], a[5], a[6], dw, info);
        status_differs += status != host[0];
        iterations_differ += (int)info[0] != host[1];
        failed += status != 0;
        for (int i = 0; i < n_w; i++)
            if (!(fabs(dw[i] - host_dw[i]) <= worst)) worst = fabs(dw[i] - host_dw[i]); /* NaN sticks */
        for (int i = 0; i < 7; i++) free(a[i]);
        free(host_dw);
        free(host);
        free(dw);
    }
    printf("qps %d worst %.3e status_differs %d iterations_differ %d failed %d\n", count[0], worst, status_differs,
           iterations_differ, failed);
    return 0;
}
