/* FMU-in-the-loop IDA-PBC closed loop, integrated in C, with forward sensitivities.
 *
 * The plant is an FMI 2.0 Model Exchange instance driven through its fmi2 function pointers
 * (continuous feedback: the control law is evaluated at every right-hand-side call).  The
 * controller's model of the plant (f, g) is the same instance, or a second one (robustness:
 * the nominal model controls a plant with other parameters, given as plant_component).  The
 * target system is a dictionary expansion, phi_k(x) from the built-in polynomial table (E) or
 * from a generated feature function (feat, for any library):
 *   H_d = sum_k th_H[k] phi_k(x),  J_d[i][j] = -J_d[j][i] = sum_k th_J[e][k] phi_k(x) (i < j),
 *   R_d from free symmetric entries, or R_d = L L' from lower-triangular factor entries,
 *   f_d = (J_d - R_d) dH_d/dx                                   [pHdes]
 *   f = F(x, 0), g = dF/du (directional derivatives), u = g^+ (f_d - f)   [statefeedback]
 *   eta = (f_d - f) - g u,  x' = F(x, u)
 * Sensitivities (P > 0): S = dx/dp for P parameters p (active dictionary coefficients, or
 * initial-state components), integrated with the state by the same Runge-Kutta stages
 * (internal differentiation: S is the derivative of the discrete solution for the accepted
 * steps):  S' = A S + B,  A = dF/dx + g du/dx,  B = g du/dp, with
 *   du/dx = (g'g)^-1 [g' (df_d/dx - df/dx) + dg' eta - g' dg u]  (dg = 0 for a constant g,
 *           else central differences of g through the FMU),  df/dx = dF/dx(x, u) - dg u,
 *   du/dp = (g'g)^-1 g' df_d/dp,  df_d/dx from the features' gradients and Hessians.
 * Integration: Dormand-Prince 5(4) with step-size control and 4th-order dense output.
 */
#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef int (*SetTimeFn)(void *, double);
typedef int (*SetStatesFn)(void *, const double *, size_t);
typedef int (*GetDerFn)(void *, double *, size_t);
typedef int (*SetRealFn)(void *, const unsigned *, size_t, const double *);
typedef int (*DirDerFn)(void *, const unsigned *, size_t, const unsigned *, size_t,
                        const double *, double *);
/* generated features: phi (T), dphi (T x n), d2phi (T x n x n, may be NULL) */
typedef void (*FeatureFn)(const double *, double *, double *, double *);

/* Shape specialization: compiled with CL_N, CL_M, CL_NJ and CL_NR defined (the state and
 * input counts and the numbers of J_d and R_d entries), these sizes are compile-time
 * constants, so that the compiler unrolls the small loops and keeps the accumulators of the
 * target system in registers; the arithmetic, and so every result, is the same as in the
 * generic kernel.  A specialized kernel refuses a problem of another shape (BAD_PROBLEM). */
#ifdef CL_N
#define PN(P) CL_N
#define PM(P) CL_M
#define PNJ(P) CL_NJ
#define PNR(P) CL_NR
#define SHAPE_OK(P) ((P)->n == CL_N && (P)->m == CL_M && (P)->nJ == CL_NJ && (P)->nR == CL_NR)
#else
#define PN(P) ((P)->n)
#define PM(P) ((P)->m)
#define PNJ(P) ((P)->nJ)
#define PNR(P) ((P)->nR)
#define SHAPE_OK(P) 1
#endif
/* With CL_MONO(X) defined as X(k, parent, var) for every monomial of the polynomial
 * recipe (parent -1: the constant 1) and CL_NX their number, the monomials are straight-line
 * code (the same products); a problem with another recipe is refused (BAD_PROBLEM). */
#ifdef CL_MONO
#define MONO_STEP(k, p, v) mono[k] = (p) < 0 ? 1.0 : mono[(p) < 0 ? 0 : (p)] * xl[v];
#define MONO_CHECK(k, p, v) ok &= P->mono_parent[k] == (p) && P->mono_var[k] == (v);
#endif
/* With CL_J(X) and CL_R(X) defined as X(e, i, j) for every J_d and R_d entry, M = J_d - R_d
 * is assembled by straight-line code (the same operations); a problem with other entries is
 * refused (BAD_PROBLEM). */
#ifdef CL_J
#define ENTRY_CHECK_J(e, i, j) ok &= P->J_ij[2 * (e)] == (i) && P->J_ij[2 * (e) + 1] == (j);
#define ENTRY_CHECK_R(e, i, j) ok &= P->R_ij[2 * (e)] == (i) && P->R_ij[2 * (e) + 1] == (j);
#define ADD_J(e, i, j)                                                                       \
    C->M[i][j] += C->vals[e];                                                                \
    C->M[j][i] -= C->vals[e];
#define SUB_R(e, i, j)                                                                       \
    C->M[i][j] -= C->vals[CL_NJ + (e)];                                                      \
    if ((i) != (j)) C->M[j][i] -= C->vals[CL_NJ + (e)];
#endif

#define MAXN 16
#define MAXM 8
#define MAXDEG 16
#define MAXE 256 /* J_d and R_d entries: at most n (n - 1) / 2 + n (n + 1) / 2 = n^2 */

typedef struct {
    void *component;
    void *set_time, *set_states, *get_der, *set_real, *dir_der;
    int n, m;
    const unsigned *u_vr;
    const unsigned *der_vr;
    int T;              /* number of dictionary terms */
    const int *E;       /* T x n exponents (built-in polynomial features; NULL with feat) */
    const double *th_H; /* T */
    int nJ;
    const int *J_ij;    /* nJ x 2, i < j */
    const double *th_J; /* nJ x T */
    int nR;
    const int *R_ij;    /* nR x 2: symmetric entries (i <= j), or factor entries (i >= j) */
    const double *th_R; /* nR x T */
    int R_factor;       /* 1: R_d = L L' with L[i][j] from R_ij */
    const double *lo, *hi; /* admissible domain per state (+-inf for none) */
    double rtol, atol, h0, max_step, budget;
    int max_steps;
    /* the plant that moves, if not the controller's model (NULL: the same instance) */
    void *plant_component;
    void *p_set_time, *p_set_states, *p_get_der, *p_set_real;
    /* generated features (NULL: the polynomial table E) */
    void *feat;
    /* sensitivities: P parameters; par[p] = b * T + k for coefficient k of block b (0: H_d,
     * 1..nJ: J_d entries, then R_d entries), or -1 - i for the initial state x0[i] */
    int P;
    const int *par;
    const unsigned *x_vr; /* state value references (knowns of dF/dx) */
    int g_const;          /* 1: g does not depend on x (dg/dx = 0) */
    int sens_error;       /* 1: the sensitivities take part in the error norm */
    /* the state-only fast path for polynomial dictionaries: nX monomials (the terms and the
     * monomials of their derivatives), each mono[x] = mono[parent[x]] * x[var[x]] (parent -1:
     * the constant 1), term k = mono[term_mono[k]], d term k / dx_i = e_ki mono[dmono[k n + i]] */
    int nX;
    const int *mono_parent, *mono_var, *term_mono, *dmono;
    /* 1: g is constant (from the symbolic twin) and the plant control-affine (checked when
     * the plant was opened): g is read once per simulation, the inputs stay 0 and
     * x' = f + g u, three fmi2 calls per right-hand side instead of seven */
    int affine_g;
} Problem;

/* 1 when P is the problem this build was specialized to (always, for the generic build) */
static int matches_build(const Problem *P) {
    (void)P; /* unused in the generic build */
    int ok = SHAPE_OK(P);
#ifdef CL_MONO
    ok &= P->nX == CL_NX && P->mono_parent && P->mono_var;
    if (ok) { CL_MONO(MONO_CHECK) }
#endif
#ifdef CL_J
    ok &= (CL_NJ == 0 || P->J_ij) && (CL_NR == 0 || P->R_ij);
    if (ok) { CL_J(ENTRY_CHECK_J) CL_R(ENTRY_CHECK_R) }
#endif
    return ok;
}

enum { OK = 0, FMU_ERROR = 1, NONFINITE = 2, DOMAIN = 3, STEP_COLLAPSE = 4, BUDGET = 5,
       MAX_STEPS = 6, BAD_PROBLEM = 7, NO_MEMORY = 8 };

typedef struct {
    const Problem *P;
    long n_rhs;
    double *phi, *dphi, *d2phi; /* T, T n, T n n */
    double *vals;     /* entry values: nJ + nR */
    double *dvals;    /* entry gradients: (nJ + nR) x n */
    double *dfd_dp;   /* n x P */
    double *du_dp;    /* m x P */
    double *scratch;  /* n (1 + P) */
    int g_ready;      /* affine_g: g read */
    /* per simulation: the nonzero coefficients only, and the dH_d table over monomials */
    double *mono;     /* nX */
    int *h_idx;       /* nonzero H_d terms (without the polynomial table W) */
    double *h_val;
    int n_h;
    int *e_idx;       /* nonzero J_d/R_d coefficients, per entry */
    double *e_val;
    int *e_start;     /* nE + 1 */
    double *W;        /* polynomial table: nX x (n + nE), dH_d/dx and the entries per monomial */
    int *rows, n_rows; /* monomials with a nonzero row of W */
    /* per simulation, for the derivative path: the terms whose features are needed (a
     * nonzero coefficient in some block, or a sensitivity parameter) and the terms with a
     * nonzero H_d coefficient (their Hessians); sel = 0: every term (cl_jacobian) */
    int *need, n_need, *hk, n_hk, sel;
    /* per right-hand side, kept for the sensitivity part and the outputs: every entry used
     * (the n x n, n x m blocks) is written before it is read, so these are not zeroed
     * (CTX_CLEAR: 28 KiB of zeros per run, and the L1 cache they would evict) */
    double f[MAXN], g[MAXN * MAXM], u[MAXM], eta[MAXN], d[MAXN];
    double dH[MAXN], M[MAXN][MAXN], L[MAXN][MAXN];
    double dfd_dx[MAXN][MAXN], dF_dx[MAXN][MAXN], dg[MAXN][MAXN * MAXM];
    double du_dx[MAXM][MAXN], A[MAXN][MAXN];
    double GtG_inv[MAXM][MAXM];
} Ctx;
#define CTX_CLEAR offsetof(Ctx, f) /* the fields before the per-right-hand-side arrays */

/* ---------------------------------------------------------------- features */
static void poly_features(const Problem *P, const double *x, double *phi, double *dphi,
                          double *d2phi, const int *list, int nl, const int *hlist, int nh) {
    double pw[MAXN][MAXDEG + 1];
    const int n = PN(P);
    for (int i = 0; i < n; i++) {
        pw[i][0] = 1.0;
        for (int d = 1; d <= MAXDEG; d++) pw[i][d] = pw[i][d - 1] * x[i];
    }
    for (int q = 0; q < nl; q++) {
        const int k = list ? list[q] : q;
        const int *e = P->E + k * n;
        double v = 1.0;
        for (int i = 0; i < n; i++) v *= pw[i][e[i]];
        phi[k] = v;
        for (int i = 0; i < n; i++) {
            if (e[i] == 0) {
                dphi[k * n + i] = 0.0;
                continue;
            }
            double g = e[i] * pw[i][e[i] - 1];
            for (int j = 0; j < n; j++)
                if (j != i) g *= pw[j][e[j]];
            dphi[k * n + i] = g;
        }
    }
    if (!d2phi) return;
    for (int q = 0; q < nh; q++) {
        const int k = hlist ? hlist[q] : q;
        const int *e = P->E + k * n;
        double *h = d2phi + (size_t)k * n * n;
        for (int i = 0; i < n; i++)
            for (int j = i; j < n; j++) {
                double c;
                if (i == j)
                    c = e[i] >= 2 ? (double)e[i] * (e[i] - 1) : 0.0;
                else
                    c = (double)e[i] * e[j];
                if (c != 0.0) {
                    for (int l = 0; l < n; l++) {
                        int p = e[l] - (l == i) - (l == j);
                        c *= pw[l][p];
                    }
                }
                h[i * n + j] = h[j * n + i] = c;
            }
    }
}

static void features(const Ctx *C, const double *x, int second) {
    const Problem *P = C->P;
    if (P->feat)
        ((FeatureFn)P->feat)(x, C->phi, C->dphi, second ? C->d2phi : NULL);
    else if (C->sel)
        poly_features(P, x, C->phi, C->dphi, second ? C->d2phi : NULL, C->need, C->n_need,
                      C->hk, C->n_hk);
    else
        poly_features(P, x, C->phi, C->dphi, second ? C->d2phi : NULL, NULL, P->T, NULL, P->T);
}

static double dot(const double *a, const double *b, int T) {
    double s = 0.0;
    for (int k = 0; k < T; k++) s += a[k] * b[k];
    return s;
}

/* the n x n block of A to zero (a memset of all MAXN x MAXN would be most of the work) */
static void zero_block(double A[MAXN][MAXN], int n) {
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) A[i][j] = 0.0;
}

/* M = J_d - R_d from the entry values C->vals (and L for the factor form) */
static void assemble_M(Ctx *C) {
    const Problem *P = C->P;
    const int n = PN(P);
    zero_block(C->M, n);
#ifdef CL_J
    CL_J(ADD_J)
#else
    for (int e = 0; e < PNJ(P); e++) {
        int i = P->J_ij[2 * e], j = P->J_ij[2 * e + 1];
        C->M[i][j] += C->vals[e];
        C->M[j][i] -= C->vals[e];
    }
#endif
    if (P->R_factor) {
        zero_block(C->L, n);
        for (int e = 0; e < PNR(P); e++)
            C->L[P->R_ij[2 * e]][P->R_ij[2 * e + 1]] = C->vals[PNJ(P) + e];
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) {
                double s = 0.0;
                for (int k = 0; k < n; k++) s += C->L[i][k] * C->L[j][k];
                C->M[i][j] -= s;
            }
    } else {
#ifdef CL_J
        CL_R(SUB_R)
#else
        for (int e = 0; e < PNR(P); e++) {
            int i = P->R_ij[2 * e], j = P->R_ij[2 * e + 1];
            double v = C->vals[PNJ(P) + e];
            C->M[i][j] -= v;
            if (i != j) C->M[j][i] -= v;
        }
#endif
    }
}

/* The state-only target from the per-simulation tables: the monomials once by recursion (one
 * product each), dH_d/dx_i and the entries as sparse dot products over nonzero coefficients
 * (no gradient table of the features). */
static void target_fast(Ctx *C, const double *x, double *f_d) {
    const Problem *P = C->P;
    const int n = PN(P), nE = PNJ(P) + PNR(P);
    double *mono = C->mono;
    if (P->nX > 0) { /* one pass over the monomials: (dH_d/dx, entries) = W' mono */
        const int K = n + nE, nX = P->nX, n_rows = C->n_rows;
        const int *parent = P->mono_parent, *var = P->mono_var, *rows = C->rows;
        const double *W = C->W;
        double acc[MAXN + 2 * MAXN * MAXN];
#ifdef CL_MONO
        double xl[MAXN]; /* a local copy: the stores into mono cannot change it */
        for (int i = 0; i < n; i++) xl[i] = x[i];
        (void)nX, (void)parent, (void)var;
        CL_MONO(MONO_STEP)
#else
        for (int k = 0; k < nX; k++) /* locals: the stores into mono alias nothing here */
            mono[k] = parent[k] < 0 ? 1.0 : mono[parent[k]] * x[var[k]];
#endif
        for (int c = 0; c < K; c++) acc[c] = 0.0;
        for (int q = 0; q < n_rows; q++) {
            const double mv = mono[rows[q]];
            const double *w = W + (size_t)rows[q] * K;
            for (int c = 0; c < K; c++) acc[c] += w[c] * mv;
        }
        for (int i = 0; i < n; i++) C->dH[i] = acc[i];
        for (int e = 0; e < nE; e++) C->vals[e] = acc[n + e];
        assemble_M(C);
        for (int i = 0; i < n; i++) {
            double s = 0.0;
            for (int j = 0; j < n; j++) s += C->M[i][j] * C->dH[j];
            f_d[i] = s;
        }
        return;
    } else {
        features(C, x, 0);
        for (int i = 0; i < n; i++) {
            double s = 0.0;
            for (int q = 0; q < C->n_h; q++) s += C->h_val[q] * C->dphi[C->h_idx[q] * n + i];
            C->dH[i] = s;
        }
    }
    for (int e = 0; e < nE; e++) {
        double s = 0.0;
        for (int q = C->e_start[e]; q < C->e_start[e + 1]; q++) s += C->e_val[q] * C->phi[C->e_idx[q]];
        C->vals[e] = s;
    }
    assemble_M(C);
    for (int i = 0; i < n; i++) {
        double s = 0.0;
        for (int j = 0; j < n; j++) s += C->M[i][j] * C->dH[j];
        f_d[i] = s;
    }
}

/* the sparse tables of target_fast for the current coefficients (once per simulation) */
static int prepare_tables(Ctx *C) {
    const Problem *P = C->P;
    const int n = PN(P), T = P->T, nE = PNJ(P) + PNR(P);
    /* who reads what: the state path reads W (polynomials) or the H_d list (features); the
     * derivative path (sensitivities) and the feature path read the entry lists */
    const int cap_e = nE * T + 1, lists = P->nX == 0 || P->P > 0;
    C->mono = calloc((size_t)(P->nX > 0 ? P->nX : 1), sizeof(double));
    if (!C->mono) return -1;
    if (P->nX == 0) {
        C->h_idx = malloc(sizeof(int) * (size_t)(T + 1));
        C->h_val = malloc(sizeof(double) * (size_t)(T + 1));
        if (!C->h_idx || !C->h_val) return -1;
    }
    if (lists) {
        C->e_idx = malloc(sizeof(int) * (size_t)cap_e);
        C->e_val = malloc(sizeof(double) * (size_t)cap_e);
        C->e_start = malloc(sizeof(int) * (size_t)(nE + 1));
        if (!C->e_idx || !C->e_val || !C->e_start) return -1;
    }
    int q = 0;
    if (P->nX > 0) {
        const int K = n + nE;
        C->W = calloc((size_t)P->nX * (size_t)K, sizeof(double));
        C->rows = malloc(sizeof(int) * (size_t)P->nX);
        if (!C->W || !C->rows) return -1;
        for (int k = 0; k < T; k++) /* dH_d/dx_i: th_H[k] e_ki on the monomial of d term_k / dx_i */
            for (int i = 0; i < n; i++) {
                const int d = P->dmono[k * n + i];
                if (d >= 0 && P->th_H[k] != 0.0) C->W[(size_t)d * K + i] += P->th_H[k] * P->E[k * n + i];
            }
        for (int e = 0; e < nE; e++) {
            const double *th = e < PNJ(P) ? P->th_J + e * T : P->th_R + (e - PNJ(P)) * T;
            for (int k = 0; k < T; k++) C->W[(size_t)P->term_mono[k] * K + n + e] += th[k];
        }
        C->n_rows = 0;
        for (int x = 0; x < P->nX; x++) {
            int nz = 0;
            for (int c = 0; c < K; c++) nz |= C->W[(size_t)x * K + c] != 0.0;
            if (nz) C->rows[C->n_rows++] = x;
        }
    } else {
        for (int k = 0; k < T; k++)
            if (P->th_H[k] != 0.0) {
                C->h_idx[q] = k;
                C->h_val[q++] = P->th_H[k];
            }
        C->n_h = q;
    }
    if (!lists) return 0;
    q = 0;
    for (int e = 0; e < nE; e++) {
        const double *th = e < PNJ(P) ? P->th_J + e * T : P->th_R + (e - PNJ(P)) * T;
        C->e_start[e] = q;
        for (int k = 0; k < T; k++)
            if (th[k] != 0.0) {
                C->e_idx[q] = k;
                C->e_val[q++] = th[k];
            }
    }
    C->e_start[nE] = q;
    return 0;
}

/* the term lists of the derivative path (once per simulation with sensitivities) */
static int prepare_terms(Ctx *C) {
    const Problem *P = C->P;
    const int T = P->T, nE = PNJ(P) + PNR(P);
    char *mark = calloc((size_t)T, 1);
    C->need = malloc(sizeof(int) * (size_t)T);
    C->hk = malloc(sizeof(int) * (size_t)T);
    if (!mark || !C->need || !C->hk) {
        free(mark);
        return -1;
    }
    C->n_hk = C->n_need = 0;
    for (int k = 0; k < T; k++)
        if (P->th_H[k] != 0.0) {
            mark[k] = 1;
            C->hk[C->n_hk++] = k;
        }
    for (int e = 0; e < nE; e++) {
        const double *th = e < PNJ(P) ? P->th_J + e * T : P->th_R + (e - PNJ(P)) * T;
        for (int k = 0; k < T; k++) mark[k] |= th[k] != 0.0;
    }
    for (int p = 0; p < P->P; p++)
        if (P->par[p] >= 0) mark[P->par[p] % T] = 1;
    for (int k = 0; k < T; k++)
        if (mark[k]) C->need[C->n_need++] = k;
    free(mark);
    C->sel = 1;
    return 0;
}

static void free_tables(Ctx *C) {
    free(C->need);
    free(C->hk);
    free(C->h_idx);
    free(C->h_val);
    free(C->e_idx);
    free(C->e_val);
    free(C->e_start);
    free(C->mono);
    free(C->W);
    free(C->rows);
}

/* f_d = (J_d - R_d) dH_d/dx; with deriv also df_d/dx and the entry gradients */
static void target(Ctx *C, const double *x, double *f_d, int deriv) {
    const Problem *P = C->P;
    const int n = PN(P), T = P->T, nE = PNJ(P) + PNR(P);
    if (!deriv) {
        target_fast(C, x, f_d);
        return;
    }
    features(C, x, deriv);
    const double *phi = C->phi, *dphi = C->dphi;
    const int nh = C->sel ? C->n_hk : T;
    for (int i = 0; i < n; i++) {
        double s = 0.0;
        for (int q = 0; q < nh; q++) {
            const int k = C->sel ? C->hk[q] : q;
            s += P->th_H[k] * dphi[k * n + i];
        }
        C->dH[i] = s;
    }
    for (int e = 0; e < nE; e++) {
        if (C->sel) { /* the nonzero coefficients of the entry (prepare_tables) */
            double v = 0.0;
            for (int q = C->e_start[e]; q < C->e_start[e + 1]; q++)
                v += C->e_val[q] * phi[C->e_idx[q]];
            C->vals[e] = v;
            for (int j = 0; j < n; j++) {
                double s = 0.0;
                for (int q = C->e_start[e]; q < C->e_start[e + 1]; q++)
                    s += C->e_val[q] * dphi[C->e_idx[q] * n + j];
                C->dvals[e * n + j] = s;
            }
            continue;
        }
        const double *th = e < PNJ(P) ? P->th_J + e * T : P->th_R + (e - PNJ(P)) * T;
        C->vals[e] = dot(th, phi, T);
        for (int j = 0; j < n; j++) {
            double s = 0.0;
            for (int k = 0; k < T; k++) s += th[k] * dphi[k * n + j];
            C->dvals[e * n + j] = s;
        }
    }
    assemble_M(C);
    for (int i = 0; i < n; i++) {
        double s = 0.0;
        for (int j = 0; j < n; j++) s += C->M[i][j] * C->dH[j];
        f_d[i] = s;
    }
    /* df_d/dx_j = M Hess[:, j] + (dM/dx_j) dH */
    double Hs[MAXN][MAXN];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double s = 0.0;
            for (int q = 0; q < nh; q++) {
                const int k = C->sel ? C->hk[q] : q;
                s += P->th_H[k] * C->d2phi[((size_t)k * n + i) * n + j];
            }
            Hs[i][j] = s;
        }
    for (int j = 0; j < n; j++) {
        double dM[MAXN][MAXN];
        zero_block(dM, n);
        for (int e = 0; e < PNJ(P); e++) {
            int a = P->J_ij[2 * e], b = P->J_ij[2 * e + 1];
            dM[a][b] += C->dvals[e * n + j];
            dM[b][a] -= C->dvals[e * n + j];
        }
        if (P->R_factor) {
            double dL[MAXN][MAXN];
            zero_block(dL, n);
            for (int e = 0; e < PNR(P); e++)
                dL[P->R_ij[2 * e]][P->R_ij[2 * e + 1]] = C->dvals[(PNJ(P) + e) * n + j];
            for (int a = 0; a < n; a++)
                for (int b = 0; b < n; b++) {
                    double s = 0.0;
                    for (int k = 0; k < n; k++) s += dL[a][k] * C->L[b][k] + C->L[a][k] * dL[b][k];
                    dM[a][b] -= s;
                }
        } else {
            for (int e = 0; e < PNR(P); e++) {
                int a = P->R_ij[2 * e], b = P->R_ij[2 * e + 1];
                double v = C->dvals[(PNJ(P) + e) * n + j];
                dM[a][b] -= v;
                if (a != b) dM[b][a] -= v;
            }
        }
        for (int i = 0; i < n; i++) {
            double s = 0.0;
            for (int l = 0; l < n; l++) s += C->M[i][l] * Hs[l][j] + dM[i][l] * C->dH[l];
            C->dfd_dx[i][j] = s;
        }
    }
}

/* df_d/dp for the sensitivity parameters (n x P, row-major by state) */
static void target_params(Ctx *C) {
    const Problem *P = C->P;
    const int n = PN(P), T = P->T, NP = P->P;
    for (int p = 0; p < NP; p++) {
        double col[MAXN];
        memset(col, 0, sizeof col);
        int q = P->par[p];
        if (q >= 0) {
            int b = q / T, k = q % T;
            double ph = C->phi[k];
            if (b == 0) {
                for (int i = 0; i < n; i++) {
                    double s = 0.0;
                    for (int l = 0; l < n; l++) s += C->M[i][l] * C->dphi[k * n + l];
                    col[i] = s;
                }
            } else if (b <= PNJ(P)) {
                int i = P->J_ij[2 * (b - 1)], j = P->J_ij[2 * (b - 1) + 1];
                col[i] += ph * C->dH[j];
                col[j] -= ph * C->dH[i];
            } else {
                int e = b - 1 - PNJ(P);
                int i = P->R_ij[2 * e], j = P->R_ij[2 * e + 1];
                if (!P->R_factor) {
                    col[i] -= ph * C->dH[j];
                    if (i != j) col[j] -= ph * C->dH[i];
                } else {
                    /* dR = phi_k (E_ij L' + L E_ji): dR dH = phi_k (e_i (L_j . dH) + L_j dH_i) */
                    double s = 0.0;
                    for (int l = 0; l < n; l++) s += C->L[l][j] * C->dH[l];
                    col[i] -= ph * s;
                    for (int l = 0; l < n; l++) col[l] -= ph * C->L[l][j] * C->dH[i];
                }
            }
        }
        for (int i = 0; i < n; i++) C->dfd_dp[i * NP + p] = col[i];
    }
}

/* (g'g)^-1 by Gauss-Jordan (m is small); returns -1 if singular */
static int gram_inverse(int n, int m, const double *g, double out[MAXM][MAXM]) {
    double A[MAXM][2 * MAXM];
    for (int a = 0; a < m; a++)
        for (int b = 0; b < m; b++) {
            double s = 0.0;
            for (int i = 0; i < n; i++) s += g[i * m + a] * g[i * m + b];
            A[a][b] = s;
            A[a][m + b] = a == b ? 1.0 : 0.0;
        }
    for (int c = 0; c < m; c++) {
        int piv = c;
        for (int r = c + 1; r < m; r++)
            if (fabs(A[r][c]) > fabs(A[piv][c])) piv = r;
        if (!(fabs(A[piv][c]) > 1e-300)) return -1;
        if (piv != c)
            for (int k = 0; k < 2 * m; k++) {
                double t = A[c][k];
                A[c][k] = A[piv][k];
                A[piv][k] = t;
            }
        double dinv = 1.0 / A[c][c];
        for (int k = 0; k < 2 * m; k++) A[c][k] *= dinv;
        for (int r = 0; r < m; r++) {
            if (r == c) continue;
            double f = A[r][c];
            for (int k = 0; k < 2 * m; k++) A[r][k] -= f * A[c][k];
        }
    }
    for (int a = 0; a < m; a++)
        for (int b = 0; b < m; b++) out[a][b] = A[a][m + b];
    return 0;
}

/* least squares u = argmin |g u - d| by the normal equations (m is small) */
static int solve_lsq(int n, int m, const double *g, const double *d, double *u) {
    if (m == 1) { /* one input: u = g'd / g'g, the same operations as the elimination below */
        double gg = 0.0, gd = 0.0;
        for (int i = 0; i < n; i++) gg += g[i] * g[i];
        for (int i = 0; i < n; i++) gd += g[i] * d[i];
        if (!(fabs(gg) > 1e-300)) return -1;
        u[0] = gd / gg;
        return 0;
    }
    double A[MAXM][MAXM + 1];
    for (int a = 0; a < m; a++) {
        for (int b = 0; b < m; b++) {
            double s = 0.0;
            for (int i = 0; i < n; i++) s += g[i * m + a] * g[i * m + b];
            A[a][b] = s;
        }
        double s = 0.0;
        for (int i = 0; i < n; i++) s += g[i * m + a] * d[i];
        A[a][m] = s;
    }
    for (int c = 0; c < m; c++) {
        int piv = c;
        for (int r = c + 1; r < m; r++)
            if (fabs(A[r][c]) > fabs(A[piv][c])) piv = r;
        if (!(fabs(A[piv][c]) > 1e-300)) return -1;
        if (piv != c)
            for (int k = 0; k <= m; k++) {
                double t = A[c][k];
                A[c][k] = A[piv][k];
                A[piv][k] = t;
            }
        for (int r = 0; r < m; r++) {
            if (r == c) continue;
            double f = A[r][c] / A[c][c];
            for (int k = c; k <= m; k++) A[r][k] -= f * A[c][k];
        }
    }
    for (int a = 0; a < m; a++) u[a] = A[a][m] / A[a][a];
    return 0;
}

/* f = F(x, 0) and g = dF/du at (t, x) into f, g */
static int plant_f_g(const Problem *P, double t, const double *x, double *f, double *g) {
    const int n = PN(P), m = PM(P);
    double col[MAXN], u[MAXM], one = 1.0;
    int s = 0;
    s |= ((SetTimeFn)P->set_time)(P->component, t);
    s |= ((SetStatesFn)P->set_states)(P->component, x, (size_t)n);
    memset(u, 0, sizeof u);
    s |= ((SetRealFn)P->set_real)(P->component, P->u_vr, (size_t)m, u);
    s |= ((GetDerFn)P->get_der)(P->component, f, (size_t)n);
    for (int a = 0; a < m; a++) {
        s |= ((DirDerFn)P->dir_der)(P->component, P->der_vr, (size_t)n, P->u_vr + a, 1, &one, col);
        for (int i = 0; i < n; i++) g[i * m + a] = col[i];
    }
    return s > 1 ? FMU_ERROR : OK;
}

/* The sensitivity part at the state of the last rhs call (the FMU holds (x, u)):
 * A = dF/dx + g du/dx and du/dp; needs target(.., deriv = 1) done. */
static int sensitivity_part(Ctx *C, double t, const double *x) {
    const Problem *P = C->P;
    const int n = PN(P), m = PM(P), NP = P->P;
    double one = 1.0, col[MAXN];
    int s = 0;
    for (int j = 0; j < n; j++) {
        s |= ((DirDerFn)P->dir_der)(P->component, P->der_vr, (size_t)n, P->x_vr + j, 1, &one, col);
        for (int i = 0; i < n; i++) C->dF_dx[i][j] = col[i];
    }
    if (s > 1) return FMU_ERROR;
    if (gram_inverse(n, m, C->g, C->GtG_inv) != 0) return NONFINITE;
    for (int j = 0; j < n; j++) /* the used block only (all of dg is 16 KiB) */
        for (int k = 0; k < n * m; k++) C->dg[j][k] = 0.0;
    if (!P->g_const) { /* central differences of g only, then back to (x, u) */
        for (int j = 0; j < n; j++) {
            double xp[MAXN], fp[MAXN], gp[MAXN * MAXM], gm[MAXN * MAXM];
            double h = 6.0554544523933395e-06 * fmax(1.0, fabs(x[j])); /* eps^(1/3) */
            memcpy(xp, x, sizeof(double) * (size_t)n);
            xp[j] = x[j] + h;
            double hp = xp[j] - x[j];
            if (plant_f_g(P, t, xp, fp, gp) != OK) return FMU_ERROR;
            xp[j] = x[j] - h;
            double hm = x[j] - xp[j];
            if (plant_f_g(P, t, xp, fp, gm) != OK) return FMU_ERROR;
            for (int k = 0; k < n * m; k++) C->dg[j][k] = (gp[k] - gm[k]) / (hp + hm);
        }
        s |= ((SetTimeFn)P->set_time)(P->component, t);
        s |= ((SetStatesFn)P->set_states)(P->component, x, (size_t)n);
        s |= ((SetRealFn)P->set_real)(P->component, P->u_vr, (size_t)m, C->u);
        if (s > 1) return FMU_ERROR;
    }
    /* du/dx_j = (g'g)^-1 [g' (df_d/dx_j - df/dx_j) + dg_j' eta - g' dg_j u],
     * df/dx_j = dF/dx_j - dg_j u */
    for (int j = 0; j < n; j++) {
        double dgu[MAXN], w[MAXM];
        for (int i = 0; i < n; i++) {
            double v = 0.0;
            for (int a = 0; a < m; a++) v += C->dg[j][i * m + a] * C->u[a];
            dgu[i] = v;
        }
        for (int a = 0; a < m; a++) {
            double v = 0.0;
            for (int i = 0; i < n; i++) {
                double dd = C->dfd_dx[i][j] - (C->dF_dx[i][j] - dgu[i]);
                v += C->g[i * m + a] * (dd - dgu[i]) + C->dg[j][i * m + a] * C->eta[i];
            }
            w[a] = v;
        }
        for (int a = 0; a < m; a++) {
            double v = 0.0;
            for (int b = 0; b < m; b++) v += C->GtG_inv[a][b] * w[b];
            C->du_dx[a][j] = v;
        }
    }
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double v = C->dF_dx[i][j];
            for (int a = 0; a < m; a++) v += C->g[i * m + a] * C->du_dx[a][j];
            C->A[i][j] = v;
        }
    target_params(C);
    for (int p = 0; p < NP; p++) {
        double w[MAXM];
        for (int a = 0; a < m; a++) {
            double v = 0.0;
            for (int i = 0; i < n; i++) v += C->g[i * m + a] * C->dfd_dp[i * NP + p];
            w[a] = v;
        }
        for (int a = 0; a < m; a++) {
            double v = 0.0;
            for (int b = 0; b < m; b++) v += C->GtG_inv[a][b] * w[b];
            C->du_dp[a * NP + p] = v;
        }
    }
    return OK;
}

/* closed-loop right-hand side of the state and, with P > 0, of the sensitivities:
 * y = (x, S) (S n x P row-major), dy = (x', S'). */
static int rhs(Ctx *C, double t, const double *y, double *dy) {
    const Problem *P = C->P;
    const int n = PN(P), m = PM(P), NP = P->P;
    double f_d[MAXN];
    int s = 0;
    C->n_rhs++;
    const int shortcut = P->affine_g && P->g_const == 1 && !P->plant_component;
    if (shortcut && C->g_ready) { /* inputs are 0 and g is known: f only */
        s |= ((SetTimeFn)P->set_time)(P->component, t);
        s |= ((SetStatesFn)P->set_states)(P->component, y, (size_t)n);
        s |= ((GetDerFn)P->get_der)(P->component, C->f, (size_t)n);
        if (s > 1) return FMU_ERROR;
    } else {
        if (plant_f_g(P, t, y, C->f, C->g) != OK) return FMU_ERROR;
        C->g_ready = 1;
    }
    target(C, y, f_d, NP > 0);
    for (int i = 0; i < n; i++) C->d[i] = f_d[i] - C->f[i];
    if (solve_lsq(n, m, C->g, C->d, C->u) != 0) return NONFINITE;
    for (int i = 0; i < n; i++) {
        double gu = 0.0;
        for (int a = 0; a < m; a++) gu += C->g[i * m + a] * C->u[a];
        C->eta[i] = C->d[i] - gu;
    }
    if (shortcut) {
        for (int i = 0; i < n; i++) {
            double v = C->f[i];
            for (int a = 0; a < m; a++) v += C->g[i * m + a] * C->u[a];
            dy[i] = v;
        }
    } else if (P->plant_component) {
        s |= ((SetTimeFn)P->p_set_time)(P->plant_component, t);
        s |= ((SetStatesFn)P->p_set_states)(P->plant_component, y, (size_t)n);
        s |= ((SetRealFn)P->p_set_real)(P->plant_component, P->u_vr, (size_t)m, C->u);
        s |= ((GetDerFn)P->p_get_der)(P->plant_component, dy, (size_t)n);
    } else {
        s |= ((SetRealFn)P->set_real)(P->component, P->u_vr, (size_t)m, C->u);
        s |= ((GetDerFn)P->get_der)(P->component, dy, (size_t)n);
    }
    if (s > 1) return FMU_ERROR;
    for (int i = 0; i < n; i++)
        if (!isfinite(dy[i])) return NONFINITE;
    if (NP == 0) return OK;
    if ((s = sensitivity_part(C, t, y)) != OK) return s;
    const double *S = y + n;
    double *dS = dy + n;
    for (int i = 0; i < n; i++)
        for (int p = 0; p < NP; p++) {
            double v = 0.0;
            for (int a = 0; a < m; a++) v += C->g[i * m + a] * C->du_dp[a * NP + p];
            for (int j = 0; j < n; j++) v += C->A[i][j] * S[j * NP + p];
            dS[i * NP + p] = v;
        }
    for (int k = 0; k < n * NP; k++)
        if (!isfinite(dS[k])) return NONFINITE;
    return OK;
}

/* outputs at one time: u, eta and, with P > 0, du/dp and deta/dp along the trajectory */
static int outputs(Ctx *C, double t, const double *y, double *u, double *eta, double *dU,
                   double *dEta) {
    const Problem *P = C->P;
    const int n = PN(P), m = PM(P), NP = P->P;
    int s = rhs(C, t, y, C->scratch); /* x' (and S') are not needed here */
    if (s != OK) return s;
    memcpy(u, C->u, sizeof(double) * (size_t)m);
    memcpy(eta, C->eta, sizeof(double) * (size_t)n);
    if (NP > 0) {
        const double *S = y + n;
        /* du/dp_total = du/dx S + du/dp */
        for (int a = 0; a < m; a++)
            for (int p = 0; p < NP; p++) {
                double v = C->du_dp[a * NP + p];
                for (int j = 0; j < n; j++) v += C->du_dx[a][j] * S[j * NP + p];
                dU[a * NP + p] = v;
            }
        /* eta = d - g u: deta/dx_j = (df_d/dx_j - df/dx_j) - dg_j u - g du/dx_j,
         * deta/dp = df_d/dp - g du/dp */
        double Ex[MAXN][MAXN];
        for (int j = 0; j < n; j++)
            for (int i = 0; i < n; i++) {
                double dgu = 0.0, gdu = 0.0;
                for (int a = 0; a < m; a++) {
                    dgu += C->dg[j][i * m + a] * C->u[a];
                    gdu += C->g[i * m + a] * C->du_dx[a][j];
                }
                Ex[i][j] = C->dfd_dx[i][j] - (C->dF_dx[i][j] - dgu) - dgu - gdu;
            }
        for (int i = 0; i < n; i++)
            for (int p = 0; p < NP; p++) {
                double v = C->dfd_dp[i * NP + p];
                for (int a = 0; a < m; a++) v -= C->g[i * m + a] * C->du_dp[a * NP + p];
                for (int j = 0; j < n; j++) v += Ex[i][j] * S[j * NP + p];
                dEta[i * NP + p] = v;
            }
    }
    return OK;
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Dormand-Prince 5(4) tableau and Hairer's dense-output coefficients */
static const double C2 = 1.0 / 5, C3 = 3.0 / 10, C4 = 4.0 / 5, C5 = 8.0 / 9;
static const double A21 = 1.0 / 5, A31 = 3.0 / 40, A32 = 9.0 / 40, A41 = 44.0 / 45,
                    A42 = -56.0 / 15, A43 = 32.0 / 9, A51 = 19372.0 / 6561,
                    A52 = -25360.0 / 2187, A53 = 64448.0 / 6561, A54 = -212.0 / 729,
                    A61 = 9017.0 / 3168, A62 = -355.0 / 33, A63 = 46732.0 / 5247,
                    A64 = 49.0 / 176, A65 = -5103.0 / 18656, A71 = 35.0 / 384,
                    A73 = 500.0 / 1113, A74 = 125.0 / 192, A75 = -2187.0 / 6784,
                    A76 = 11.0 / 84;
static const double E1 = 71.0 / 57600, E3 = -71.0 / 16695, E4 = 71.0 / 1920,
                    E5 = -17253.0 / 339200, E6 = 22.0 / 525, E7 = -1.0 / 40;
static const double D1 = -12715105075.0 / 11282082432.0, D3 = 87487479700.0 / 32700410799.0,
                    D4 = -10690763975.0 / 1880347072.0, D5 = 701980252875.0 / 199316789632.0,
                    D6 = -1453857185.0 / 822651844.0, D7 = 69997945.0 / 29380423.0;

typedef struct {
    double *x, *k1, *k2, *k3, *k4, *k5, *k6, *k7, *y, *xn, *r[5];
} Work;

/* the six new stages of one step from (t, x) with k1 = F(t, x); xn is the 5th-order solution */
static int dp_stages(Ctx *C, int N, double t, double h, Work *w) {
    int s;
    const double *x = w->x, *k1 = w->k1;
    double *k2 = w->k2, *k3 = w->k3, *k4 = w->k4, *k5 = w->k5, *k6 = w->k6, *y = w->y;
#define STAGE(dst, cc, expr)                                 \
    for (int i = 0; i < N; i++) y[i] = x[i] + h * (expr);      \
    if ((s = rhs(C, t + (cc) * h, y, dst)) != OK) return s;
    STAGE(k2, C2, A21 * k1[i])
    STAGE(k3, C3, A31 * k1[i] + A32 * k2[i])
    STAGE(k4, C4, A41 * k1[i] + A42 * k2[i] + A43 * k3[i])
    STAGE(k5, C5, A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i])
    STAGE(k6, 1.0, A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i])
#undef STAGE
    for (int i = 0; i < N; i++)
        w->xn[i] = x[i] + h * (A71 * k1[i] + A73 * k3[i] + A74 * k4[i] + A75 * k5[i] + A76 * k6[i]);
    return rhs(C, t + h, w->xn, w->k7);
}

/* One zeroed allocation for the context's per-run arrays (features, entry values and
 * gradients, df_d/dp, du/dp for NP parameters, an n (1 + NP) scratch row) and `extra` more
 * doubles after them; returns it (the caller frees it) or NULL. */
static double *ctx_pool(Ctx *C, int NP, size_t extra) {
    const Problem *P = C->P;
    const int n = PN(P), nE = PNJ(P) + PNR(P);
    const size_t T = (size_t)P->T, N = (size_t)n * (1 + (size_t)NP);
    double *pool = calloc(T * (1 + n + (size_t)n * n) + (size_t)(nE + 1) * (1 + n) +
                          (size_t)(n + PM(P)) * (NP + 1) + N + extra, sizeof(double));
    if (!pool) return NULL;
    double *q = pool;
    C->phi = q; q += T;
    C->dphi = q; q += T * n;
    C->d2phi = q; q += T * n * n;
    C->vals = q; q += nE + 1;
    C->dvals = q; q += (size_t)(nE + 1) * n;
    C->dfd_dp = q; q += (size_t)n * (NP + 1);
    C->du_dp = q; q += (size_t)PM(P) * (NP + 1);
    C->scratch = q;
    return pool;
}

/* what one run reads and writes (see cl_simulate_sens) */
typedef struct {
    const double *x0, *t_out;
    double t0, t_end;
    int nt;
    double *X, *U, *ETA, *Sout, *dU, *dEta;
} Run;

/* The step loop: Dormand-Prince 5(4) over [t0, t_end] with outputs on the grid; N: the
 * length of y = (x, S).  info: [t reached, rhs calls, accepted steps, rejected steps,
 * outputs written]. */
static int integrate(Ctx *C, Work *w, const Run *io, const int N, double *info) {
    const Problem *P = C->P;
    const int n = PN(P), NP = P->P, nt = io->nt;
    const double *x0 = io->x0, *t_out = io->t_out, t0 = io->t0, t_end = io->t_end;
    double *X = io->X, *U = io->U, *ETA = io->ETA, *Sout = io->Sout, *dU = io->dU,
           *dEta = io->dEta;
    const double start = now();
    double t = t0, h = P->h0 > 0 ? P->h0 : 1e-3 * (t_end - t0);
    int steps = 0, rejects = 0, iout = 0, status = OK;
    double *x = w->x;
    memcpy(x, x0, sizeof(double) * (size_t)n);
    for (int p = 0; p < NP; p++) /* S(0) = dx0/dp */
        if (P->par[p] < 0) x[n + (-1 - P->par[p]) * NP + p] = 1.0;
    for (int i = 0; i < n; i++)
        if (x[i] < P->lo[i] || x[i] > P->hi[i]) status = DOMAIN;
#define OUT(tt, yy)                                                                          \
    do {                                                                                     \
        memcpy(X + iout * n, yy, sizeof(double) * (size_t)n);                                \
        if (NP > 0) memcpy(Sout + (size_t)iout * n * NP, (yy) + n, sizeof(double) * (size_t)n * NP); \
        status = outputs(C, tt, yy, U + iout * PM(P), ETA + iout * n,                        \
                         NP > 0 ? dU + (size_t)iout * PM(P) * NP : NULL,                      \
                         NP > 0 ? dEta + (size_t)iout * n * NP : NULL);                      \
        iout++;                                                                              \
    } while (0)
    if (status == OK) status = rhs(C, t, x, w->k1);
    while (status == OK && iout < nt && t_out[iout] <= t0) OUT(t0, x); /* outputs at t0 */
    const int Nerr = P->sens_error ? N : n;
    while (status == OK && t < t_end) {
        if (steps + rejects >= P->max_steps) { status = MAX_STEPS; break; }
        /* the wall-clock budget, read every 16th step attempt (a clock read is not free) */
        if (P->budget > 0 && ((steps + rejects) & 15) == 0 && now() - start > P->budget) {
            status = BUDGET;
            break;
        }
        if (P->max_step > 0 && h > P->max_step) h = P->max_step;
        if (t_end - t <= 1e-13 * fmax(1.0, fabs(t_end))) { t = t_end; break; }
        if (t + h > t_end) h = t_end - t;
        if (h < 1e-14 * fmax(1.0, fabs(t))) { status = STEP_COLLAPSE; break; }
        int fail = dp_stages(C, N, t, h, w);
        if (fail == NONFINITE) { /* retry with a smaller step */
            h *= 0.25;
            rejects++;
            continue;
        }
        if (fail != OK) {
            status = fail;
            break;
        }
        double err = 0.0;
        for (int i = 0; i < Nerr; i++) {
            double e = h * (E1 * w->k1[i] + E3 * w->k3[i] + E4 * w->k4[i] + E5 * w->k5[i] +
                            E6 * w->k6[i] + E7 * w->k7[i]);
            double sc = P->atol + P->rtol * fmax(fabs(x[i]), fabs(w->xn[i]));
            err += (e / sc) * (e / sc);
        }
        err = sqrt(err / Nerr);
        if (!isfinite(err)) {
            h *= 0.25;
            rejects++;
            continue;
        }
        double fac = err > 0 ? 0.9 * pow(err, -0.2) : 5.0;
        fac = fac < 0.2 ? 0.2 : (fac > 5.0 ? 5.0 : fac);
        if (err > 1.0) {
            h *= fac < 1.0 ? fac : 0.5;
            rejects++;
            continue;
        }
        /* accepted: dense output on [t, t + h] */
        for (int i = 0; i < N; i++) {
            w->r[0][i] = x[i];
            w->r[1][i] = w->xn[i] - x[i];
            w->r[2][i] = h * w->k1[i] - w->r[1][i];
            w->r[3][i] = w->r[1][i] - h * w->k7[i] - w->r[2][i];
            w->r[4][i] = h * (D1 * w->k1[i] + D3 * w->k3[i] + D4 * w->k4[i] + D5 * w->k5[i] +
                             D6 * w->k6[i] + D7 * w->k7[i]);
        }
        double t_new = (t + h >= t_end) ? t_end : t + h;
        while (iout < nt && t_out[iout] <= t_new) {
            double th = (t_out[iout] - t) / h, th1 = 1.0 - th;
            double *yo = w->y; /* the stages are done: y is free */
            for (int i = 0; i < N; i++)
                yo[i] = w->r[0][i] + th * (w->r[1][i] + th1 * (w->r[2][i] + th * (w->r[3][i] +
                                                                               th1 * w->r[4][i])));
            OUT(t_out[iout], yo);
            if (status != OK) break;
        }
        if (status != OK) break;
        t = t_new;
        memcpy(x, w->xn, sizeof(double) * (size_t)N);
        memcpy(w->k1, w->k7, sizeof(double) * (size_t)N);
        steps++;
        for (int i = 0; i < n; i++)
            if (x[i] < P->lo[i] || x[i] > P->hi[i]) status = DOMAIN;
        h *= fac;
    }
    while (status == OK && iout < nt && t_out[iout] <= t_end * (1 + 1e-13)) OUT(t, x); /* t_end */
#undef OUT
    info[0] = t;
    info[1] = (double)C->n_rhs;
    info[2] = steps;
    info[3] = rejects;
    info[4] = iout;
    return status;
}

/* Simulate from x0 over [t0, t_end]; write x, u, eta at the nt output times (ascending,
 * within [t0, t_end]) and, with P > 0, S (nt x n x P), dU (nt x m x P), dEta (nt x n x P);
 * what is not written (after a failure) is NaN.
 * info: [t reached, rhs calls, accepted steps, rejected steps, outputs written]. */
int cl_simulate_sens(const Problem *P, const double *x0, double t0, double t_end, int nt,
                     const double *t_out, double *X, double *U, double *ETA, double *Sout,
                     double *dU, double *dEta, double *info) {
    /* first, whatever follows: every output NaN until written (a run that fails or is
     * refused leaves the rest NaN), info zero; the sizes are the caller's (P's fields) */
    for (int k = 0; k < 5; k++) info[k] = 0.0;
    if (nt < 1 || P->n < 1 || P->m < 1 || P->P < 0) return BAD_PROBLEM;
    for (size_t k = 0; k < (size_t)nt * (size_t)P->n; k++) X[k] = ETA[k] = NAN;
    for (size_t k = 0; k < (size_t)nt * (size_t)P->m; k++) U[k] = NAN;
    if (P->P > 0 && Sout && dU && dEta) {
        for (size_t k = 0; k < (size_t)nt * (size_t)P->n * (size_t)P->P; k++) Sout[k] = dEta[k] = NAN;
        for (size_t k = 0; k < (size_t)nt * (size_t)P->m * (size_t)P->P; k++) dU[k] = NAN;
    }
    /* the output grid: finite and non-decreasing from t0 to t_end */
    if (!(isfinite(t0) && isfinite(t_end) && t0 <= t_end && t_out[0] >= t0 && t_out[nt - 1] <= t_end))
        return BAD_PROBLEM;
    for (int k = 1; k < nt; k++)
        if (!(t_out[k] >= t_out[k - 1])) return BAD_PROBLEM;
    const int n = PN(P), NP = P->P, N = n * (1 + (P->P > 0 ? P->P : 0));
    if (!matches_build(P) || n > MAXN || P->m > MAXM || n < 1 || P->m < 1 || P->T < 1 || NP < 0)
        return BAD_PROBLEM;
    if (!P->feat && !P->E) return BAD_PROBLEM;
    if (!P->feat)
        for (int k = 0; k < P->T * n; k++)
            if (P->E[k] < 0 || P->E[k] > MAXDEG) return BAD_PROBLEM;
    if (NP > 0 && (P->plant_component || !P->x_vr || !P->par)) return BAD_PROBLEM;
    for (int p = 0; p < NP; p++) {
        int q = P->par[p];
        if (q >= (1 + P->nJ + P->nR) * P->T || q < -n) return BAD_PROBLEM;
    }
    Ctx C;
    memset(&C, 0, CTX_CLEAR);
    C.P = P;
    double *pool = ctx_pool(&C, NP, (size_t)N * 16), *q = pool ? C.scratch + N : NULL;
    if (!pool) return NO_MEMORY;
    Work w;
    double **slots[] = {&w.x, &w.k1, &w.k2, &w.k3, &w.k4, &w.k5, &w.k6, &w.k7, &w.y, &w.xn,
                        &w.r[0], &w.r[1], &w.r[2], &w.r[3], &w.r[4]};
    for (size_t s = 0; s < sizeof slots / sizeof slots[0]; s++) {
        *slots[s] = q;
        q += N;
    }
    if (P->nX > 0 && (!P->mono_parent || !P->mono_var || !P->term_mono || !P->dmono || !P->E)) {
        free(pool);
        return BAD_PROBLEM;
    }
    if (prepare_tables(&C) != 0 || (NP > 0 && prepare_terms(&C) != 0)) {
        free_tables(&C);
        free(pool);
        return NO_MEMORY;
    }
    const Run io = {x0, t_out, t0, t_end, nt, X, U, ETA, Sout, dU, dEta};
    const int status = integrate(&C, &w, &io, N, info);
    free_tables(&C);
    free(pool);
    return status;
}

/* The state-only run (P is ignored): the search's evaluation. */
int cl_simulate(const Problem *P, const double *x0, double t0, double t_end, int nt,
                const double *t_out, double *X, double *U, double *ETA, double *info) {
    Problem Q = *P;
    Q.P = 0;
    return cl_simulate_sens(&Q, x0, t0, t_end, nt, t_out, X, U, ETA, NULL, NULL, NULL, info);
}

/* The closed-loop Jacobian A = dF/dx + g du/dx at (t, x) [statefeedback], with u and f_d:
 * df_d/dx in closed form from the features, dF/dx from the FMU's directional derivatives,
 * dg/dx = 0 for a constant g, else central differences of g. */
int cl_jacobian(const Problem *P, double t, const double *x, double *A, double *u,
                double *f_d) {
    const int n = PN(P), m = PM(P);
    if (!matches_build(P) || n > MAXN || m > MAXM || n < 1 || m < 1 || P->T < 1 || !P->x_vr)
        return BAD_PROBLEM;
    if (!P->feat && !P->E) return BAD_PROBLEM;
    Problem Q = *P;
    Q.P = 0;
    Ctx C;
    memset(&C, 0, CTX_CLEAR);
    C.P = &Q;
    double *pool = ctx_pool(&C, 0, 0);
    if (!pool) return NO_MEMORY;
    int s = plant_f_g(&Q, t, x, C.f, C.g);
    if (s == OK) {
        target(&C, x, f_d, 1);
        for (int i = 0; i < n; i++) C.d[i] = f_d[i] - C.f[i];
        if (solve_lsq(n, m, C.g, C.d, C.u) != 0) s = NONFINITE;
    }
    if (s == OK) {
        for (int i = 0; i < n; i++) {
            double gu = 0.0;
            for (int a = 0; a < m; a++) gu += C.g[i * m + a] * C.u[a];
            C.eta[i] = C.d[i] - gu;
        }
        if (((SetRealFn)Q.set_real)(Q.component, Q.u_vr, (size_t)m, C.u) > 1) s = FMU_ERROR;
    }
    if (s == OK) s = sensitivity_part(&C, t, x);
    if (s == OK) {
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) A[i * n + j] = C.A[i][j];
        memcpy(u, C.u, sizeof(double) * (size_t)m);
    }
    free(pool);
    return s;
}

/* f(x) and g(x) for N states in one call (the matching sample): F (N x n), G (N x n x m). */
int cl_f_g(const Problem *P, int N, const double *X, double t, double *F, double *G) {
    if (!SHAPE_OK(P)) return BAD_PROBLEM;
    for (int k = 0; k < N; k++)
        if (plant_f_g(P, t, X + (size_t)k * PN(P), F + (size_t)k * PN(P),
                      G + (size_t)k * PN(P) * PM(P)) != OK)
            return FMU_ERROR;
    return OK;
}
