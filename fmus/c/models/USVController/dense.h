/* Small dense linear algebra for the terminal cost (row-major, fixed small sizes). Written out:
 * the native controller links only libc and libm, and these sizes (8 x 8, 64 x 64) need
 * nothing more than textbook algorithms; each is tested against numpy/scipy. */
#ifndef USVC_DENSE_H
#define USVC_DENSE_H

/* C (n x p) = A (n x m) B (m x p); C must not alias A or B. Inline, so that the compiler sees the
 * constant sizes of the call sites; the j loop innermost (each C[i][j] still sums over k in order)
 * runs over contiguous memory and vectorises. */
static inline void usvc_matmul(int n, int m, int p, const double *restrict A, const double *restrict B,
                               double *restrict C) {
    for (int i = 0; i < n; i++) {
        double *restrict c = C + i * p;
        for (int j = 0; j < p; j++) c[j] = 0.0;
        for (int k = 0; k < m; k++) {
            double a = A[i * m + k];
            const double *restrict b = B + k * p;
            for (int j = 0; j < p; j++) c[j] += a * b[j];
        }
    }
}

/* C (n x p) = A^T B with A (m x n), B (m x p). */
static inline void usvc_matmul_tn(int n, int m, int p, const double *restrict A, const double *restrict B,
                                  double *restrict C) {
    for (int i = 0; i < n; i++) {
        double *restrict c = C + i * p;
        for (int j = 0; j < p; j++) c[j] = 0.0;
        for (int k = 0; k < m; k++) {
            double a = A[k * n + i];
            const double *restrict b = B + k * p;
            for (int j = 0; j < p; j++) c[j] += a * b[j];
        }
    }
}

/* LU factorisation with partial pivoting in place (LAPACK getrf's algorithm); piv (n).
 * Returns 0, or -1 if a pivot is exactly zero (singular, as getrf's info > 0). */
int usvc_lu_factor(int n, double *A, int *piv);

/* B (n x nrhs) <- A^-1 B from usvc_lu_factor's output. */
void usvc_lu_solve(int n, const double *LU, const int *piv, double *B, int nrhs);

/* Cholesky factorisation A = L L^T in place (lower triangle); 0 if A is positive definite,
 * else -1 (a pivot <= 0 or NaN: LAPACK potrf's test). Reads the lower triangle only. */
int usvc_cholesky(int n, double *A);

#endif
