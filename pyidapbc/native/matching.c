/* The matching rows g_perp (f_d - f) on the region sample and their Jacobians, assembled in C
 * for the inner problem's Levenberg-Marquardt loop (pyidapbc.matching._Assembly)
 * [matchingconditions, pHdes].
 *
 * Per sample s (features precomputed once per study):
 *   v_e = sum_{c: entry[c] = e} phi_{term[c]}(x_s) x_jr[c]     entry values of J_d and R_d
 *   M = J_d - R_d from v (kind 0: J_d entry (i, j), i < j; 1: symmetric R_d entry;
 *       2: diagonal factor, R_d[i][i] = v^2),  dH = dPhi_h a_h,
 *   res = g_perp M dH - b,
 *   JH = g_perp M dPhi_h  (d res / d a_h),
 *   JJ[:, c] = phi_{term[c]} g_perp (dM/dv_e) dH  with e = entry[c]   (d res / d x_jr).
 * Rows are sample-major: row s r + rho; JH and JJ rows have the stride ld (JH and JJ may be
 * two column blocks of one matrix).
 */
#include <stddef.h>
#include <string.h>

#define MAXN 16
#define MAXE 256

int mt_assemble(int N, int r, int n, const double *gp, const double *b, int nh,
                const double *dPhi_h, const double *a_h, int djr, const double *Phi_jr,
                const int *entry, const double *x_jr, int nE, const int *E_ij,
                const int *kind, double *res, double *JH, double *JJ, int ld) {
    if (n > MAXN || nE > MAXE || r > MAXN) return 1;
    double vals[MAXE], C[MAXN][MAXE];
    for (int s = 0; s < N; s++) {
        const double *g = gp + (size_t)s * r * n;
        const double *ph = Phi_jr + (size_t)s * djr;
        const double *dP = dPhi_h + (size_t)s * n * nh;
        double M[MAXN][MAXN], dH[MAXN], v[MAXN];
        memset(vals, 0, sizeof(double) * (size_t)nE);
        for (int c = 0; c < djr; c++) vals[entry[c]] += ph[c] * x_jr[c];
        memset(M, 0, sizeof M);
        for (int e = 0; e < nE; e++) {
            int i = E_ij[2 * e], j = E_ij[2 * e + 1];
            if (kind[e] == 0) {
                M[i][j] += vals[e];
                M[j][i] -= vals[e];
            } else if (kind[e] == 1) {
                M[i][j] -= vals[e];
                if (i != j) M[j][i] -= vals[e];
            } else {
                M[i][i] -= vals[e] * vals[e];
            }
        }
        for (int i = 0; i < n; i++) {
            double t = 0.0;
            for (int z = 0; z < nh; z++) t += dP[i * nh + z] * a_h[z];
            dH[i] = t;
        }
        for (int i = 0; i < n; i++) {
            double t = 0.0;
            for (int j = 0; j < n; j++) t += M[i][j] * dH[j];
            v[i] = t;
        }
        for (int q = 0; q < r; q++) {
            double t = 0.0;
            for (int i = 0; i < n; i++) t += g[q * n + i] * v[i];
            res[s * r + q] = t - b[s * r + q];
        }
        if (JH) {
            for (int q = 0; q < r; q++) {
                double W[MAXN];
                for (int k = 0; k < n; k++) {
                    double t = 0.0;
                    for (int i = 0; i < n; i++) t += g[q * n + i] * M[i][k];
                    W[k] = t;
                }
                double *row = JH + ((size_t)s * r + q) * ld;
                for (int z = 0; z < nh; z++) {
                    double t = 0.0;
                    for (int k = 0; k < n; k++) t += W[k] * dP[k * nh + z];
                    row[z] = t;
                }
            }
        }
        if (JJ) {
            for (int q = 0; q < r; q++) {
                const double *gq = g + q * n;
                for (int e = 0; e < nE; e++) {
                    int i = E_ij[2 * e], j = E_ij[2 * e + 1];
                    if (kind[e] == 0)
                        C[q][e] = gq[i] * dH[j] - gq[j] * dH[i];
                    else if (kind[e] == 1)
                        C[q][e] = i != j ? -(gq[i] * dH[j] + gq[j] * dH[i]) : -gq[i] * dH[i];
                    else
                        C[q][e] = -gq[i] * 2.0 * vals[e] * dH[i];
                }
                double *row = JJ + ((size_t)s * r + q) * ld;
                for (int c = 0; c < djr; c++) row[c] = C[q][entry[c]] * ph[c];
            }
        }
    }
    return 0;
}
