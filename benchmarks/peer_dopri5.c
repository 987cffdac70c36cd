/* The C peers of benchmarks/closed_loop.py: a closed loop with the plant's f and g in closed
 * form (the plant body is filled in by sympy's C printer) and Dormand-Prince 5(4) with the same
 * error control and dense output as pyidapbc's kernel.  The target system f_d either
 *  - generic dictionary (the peer): the features and their gradients from the exponent table
 *    at every right-hand side, or
 *  - with TABLE defined (the ceiling): pyidapbc's own algorithm, the monomials by recursion
 *    and (dH_d/dx, J_d/R_d entries) = W' mono with the table W built from the coefficients at
 *    the start of each run, i.e. the FMU path without the FMU. */
#include <math.h>
#include <string.h>
#define N 3
#define MAXT 512
static void plant(const double *x, double *f, double *g) {
%PLANT%
}
typedef struct {
    int T; const int *E; const double *th; int nJ; const int *ij;
    int nX; const int *par, *var, *term, *dmono; /* the monomial recipe (TABLE) */
} D;
/* u = g^+ (f_d - f), x' = f + g u, eta = f_d - f - g u, with the plant in closed form */
static void feedback(const double *x, const double *fd, double *dx, double *u_out,
                     double *eta_out) {
    double f[N], g[N];
    plant(x, f, g);
    double gg = 0, gd = 0;
    for (int i = 0; i < N; i++) { gg += g[i] * g[i]; gd += g[i] * (fd[i] - f[i]); }
    double u = gd / gg;
    for (int i = 0; i < N; i++) dx[i] = f[i] + g[i] * u;
    if (u_out) *u_out = u;
    if (eta_out) for (int i = 0; i < N; i++) eta_out[i] = fd[i] - f[i] - g[i] * u;
}
#ifdef TABLE /* with NX (monomials) and K (N + entries) given as compile-time sizes */
static double W[NX * K]; /* (dH_d/dx, entries) per monomial, for this run's coefficients */
static void build_table(const D *d) {
    const int nE = 1 + d->nJ + N; /* blocks after H_d: nJ + N R_d entries */
    memset(W, 0, sizeof W);
    for (int k = 0; k < d->T; k++) {
        for (int i = 0; i < N; i++) {
            int m = d->dmono[k * N + i];
            if (m >= 0) W[m * K + i] += d->th[k] * d->E[k * N + i];
        }
        for (int b = 1; b < nE; b++) W[d->term[k] * K + N + b - 1] += d->th[b * d->T + k];
    }
}
static void target_fd(const D *d, const double *x, double *dH, double *vals) {
    double mono[NX], acc[K];
    for (int k = 0; k < NX; k++) mono[k] = d->par[k] < 0 ? 1.0 : mono[d->par[k]] * x[d->var[k]];
    for (int c = 0; c < K; c++) acc[c] = 0;
    for (int k = 0; k < NX; k++) {
        const double *w = W + k * K;
        for (int c = 0; c < K; c++) acc[c] += w[c] * mono[k];
    }
    for (int i = 0; i < N; i++) dH[i] = acc[i];
    for (int b = 0; b < d->nJ + N; b++) vals[b] = acc[N + b];
}
/* f_d = (J_d - R_d) grad H_d from the table, then the feedback */
static void rhs(const D *d, const double *x, double *dx, double *u_out, double *eta_out) {
    double dH[N], vals[2 * N * N], M[N][N], fd[N];
    target_fd(d, x, dH, vals);
    memset(M, 0, sizeof M);
    for (int b = 0; b < d->nJ + N; b++) {
        double v = vals[b];
        int i = d->ij[2 * b], j = d->ij[2 * b + 1];
        if (b < d->nJ) { M[i][j] += v; M[j][i] -= v; } else { M[i][j] -= v; if (i != j) M[j][i] -= v; }
    }
    for (int i = 0; i < N; i++) { fd[i] = 0; for (int j = 0; j < N; j++) fd[i] += M[i][j] * dH[j]; }
    feedback(x, fd, dx, u_out, eta_out);
}
#else
/* the peer's right-hand side, as it was measured since issue 14 */
/* generic dictionary: phi and dphi from the exponent table, f_d = (J_d - R_d) grad H_d */
static void rhs(const D *d, const double *x, double *dx, double *u_out, double *eta_out) {
    double pw[N][9], phi[MAXT], dphi[MAXT][N], dH[N] = {0}, M[N][N], fd[N];
    for (int i = 0; i < N; i++) { pw[i][0] = 1; for (int k = 1; k < 9; k++) pw[i][k] = pw[i][k-1] * x[i]; }
    for (int k = 0; k < d->T; k++) {
        const int *e = d->E + k * N;
        phi[k] = pw[0][e[0]] * pw[1][e[1]] * pw[2][e[2]];
        for (int i = 0; i < N; i++) {
            double v = e[i] ? e[i] * pw[i][e[i] - 1] : 0.0;
            for (int j = 0; j < N; j++) if (j != i) v *= pw[j][e[j]];
            dphi[k][i] = v;
        }
    }
    for (int k = 0; k < d->T; k++) for (int i = 0; i < N; i++) dH[i] += d->th[k] * dphi[k][i];
    memset(M, 0, sizeof M);
    for (int b = 1; b < 1 + d->nJ + N; b++) {
        double v = 0; const double *th = d->th + b * d->T;
        for (int k = 0; k < d->T; k++) v += th[k] * phi[k];
        int i = d->ij[2 * (b - 1)], j = d->ij[2 * (b - 1) + 1];
        if (b <= d->nJ) { M[i][j] += v; M[j][i] -= v; } else { M[i][j] -= v; if (i != j) M[j][i] -= v; }
    }
    for (int i = 0; i < N; i++) { fd[i] = 0; for (int j = 0; j < N; j++) fd[i] += M[i][j] * dH[j]; }
    feedback(x, fd, dx, u_out, eta_out);
}
#endif
static const double c2 = 1.0/5, c3 = 3.0/10, c4 = 4.0/5, c5 = 8.0/9;
static const double a21 = 1.0/5, a31 = 3.0/40, a32 = 9.0/40, a41 = 44.0/45, a42 = -56.0/15,
  a43 = 32.0/9, a51 = 19372.0/6561, a52 = -25360.0/2187, a53 = 64448.0/6561, a54 = -212.0/729,
  a61 = 9017.0/3168, a62 = -355.0/33, a63 = 46732.0/5247, a64 = 49.0/176, a65 = -5103.0/18656,
  a71 = 35.0/384, a73 = 500.0/1113, a74 = 125.0/192, a75 = -2187.0/6784, a76 = 11.0/84;
static const double e1 = 71.0/57600, e3 = -71.0/16695, e4 = 71.0/1920, e5 = -17253.0/339200,
  e6 = 22.0/525, e7 = -1.0/40;
static const double d1 = -12715105075.0/11282082432.0, d3 = 87487479700.0/32700410799.0,
  d4 = -10690763975.0/1880347072.0, d5 = 701980252875.0/199316789632.0,
  d6 = -1453857185.0/822651844.0, d7 = 69997945.0/29380423.0;
int peer(int T, const int *E, const double *th, int nJ, const int *ij, const double *x0,
         double t_end, int nt, const double *t_out, double rtol, double atol, double *X,
         double *U, double *ETA, int nX, const int *par, const int *var, const int *term,
         const int *dmono) {
    D d = {T, E, th, nJ, ij, nX, par, var, term, dmono};
#ifdef TABLE
    if (nX != NX || N + nJ + N != K) return -1;
    build_table(&d);
#endif
    double x[N], k1[N], k2[N], k3[N], k4[N], k5[N], k6[N], k7[N], y[N], xn[N], r[5][N], dum[N];
    double t = 0, h = 1e-3 * t_end;
    int io = 0;
    memcpy(x, x0, sizeof x);
    rhs(&d, x, k1, 0, 0);
    while (io < nt && t_out[io] <= 0) { memcpy(X + 3 * io, x, sizeof x); rhs(&d, x, dum, U + io, ETA + 3 * io); io++; }
    while (t < t_end) {
        if (t + h > t_end) h = t_end - t;
#define ST(k, c, ex) for (int i = 0; i < N; i++) y[i] = x[i] + h * (ex); rhs(&d, y, k, 0, 0);
        ST(k2, c2, a21 * k1[i]) ST(k3, c3, a31 * k1[i] + a32 * k2[i])
        ST(k4, c4, a41 * k1[i] + a42 * k2[i] + a43 * k3[i])
        ST(k5, c5, a51 * k1[i] + a52 * k2[i] + a53 * k3[i] + a54 * k4[i])
        ST(k6, 1, a61 * k1[i] + a62 * k2[i] + a63 * k3[i] + a64 * k4[i] + a65 * k5[i])
        for (int i = 0; i < N; i++) xn[i] = x[i] + h * (a71 * k1[i] + a73 * k3[i] + a74 * k4[i] + a75 * k5[i] + a76 * k6[i]);
        rhs(&d, xn, k7, 0, 0);
        double err = 0;
        for (int i = 0; i < N; i++) {
            double e = h * (e1 * k1[i] + e3 * k3[i] + e4 * k4[i] + e5 * k5[i] + e6 * k6[i] + e7 * k7[i]);
            double sc = atol + rtol * fmax(fabs(x[i]), fabs(xn[i]));
            err += (e / sc) * (e / sc);
        }
        err = sqrt(err / N);
        double fac = err > 0 ? 0.9 * pow(err, -0.2) : 5.0;
        fac = fac < 0.2 ? 0.2 : (fac > 5 ? 5 : fac);
        if (err > 1) { h *= fac < 1 ? fac : 0.5; continue; }
        for (int i = 0; i < N; i++) {
            r[0][i] = x[i]; r[1][i] = xn[i] - x[i]; r[2][i] = h * k1[i] - r[1][i];
            r[3][i] = r[1][i] - h * k7[i] - r[2][i];
            r[4][i] = h * (d1 * k1[i] + d3 * k3[i] + d4 * k4[i] + d5 * k5[i] + d6 * k6[i] + d7 * k7[i]);
        }
        double tn = t + h >= t_end ? t_end : t + h;
        while (io < nt && t_out[io] <= tn) {
            double s = (t_out[io] - t) / h, s1 = 1 - s;
            for (int i = 0; i < N; i++) y[i] = r[0][i] + s * (r[1][i] + s1 * (r[2][i] + s * (r[3][i] + s1 * r[4][i])));
            memcpy(X + 3 * io, y, sizeof y); rhs(&d, y, dum, U + io, ETA + 3 * io); io++;
        }
        t = tn; memcpy(x, xn, sizeof x); memcpy(k1, k7, sizeof x); h *= fac;
    }
    return io;
}
