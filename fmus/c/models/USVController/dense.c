/* dense.h: plain loops; sizes are at most 36. */
#include <math.h>
#include <string.h>

#include "dense.h"

int usvc_lu_factor(int n, double *A, int *piv) {
    for (int j = 0; j < n; j++) {
        int p = j;
        for (int i = j + 1; i < n; i++)
            if (fabs(A[i * n + j]) > fabs(A[p * n + j])) p = i;
        piv[j] = p;
        if (A[p * n + j] == 0.0) return -1;
        if (p != j)
            for (int c = 0; c < n; c++) {
                double t = A[j * n + c];
                A[j * n + c] = A[p * n + c];
                A[p * n + c] = t;
            }
        double pivot = A[j * n + j];
        for (int i = j + 1; i < n; i++) {
            double f = A[i * n + j] / pivot;
            A[i * n + j] = f;
            if (f != 0.0)
                for (int c = j + 1; c < n; c++) A[i * n + c] -= f * A[j * n + c];
        }
    }
    return 0;
}

void usvc_lu_solve(int n, const double *LU, const int *piv, double *B, int nrhs) {
    for (int j = 0; j < n; j++)
        if (piv[j] != j)
            for (int c = 0; c < nrhs; c++) {
                double t = B[j * nrhs + c];
                B[j * nrhs + c] = B[piv[j] * nrhs + c];
                B[piv[j] * nrhs + c] = t;
            }
    for (int i = 1; i < n; i++)  /* row-wise: each update runs over the right-hand sides */
        for (int k = 0; k < i; k++) {
            double f = LU[i * n + k];
            for (int c = 0; c < nrhs; c++) B[i * nrhs + c] -= f * B[k * nrhs + c];
        }
    for (int i = n - 1; i >= 0; i--) {
        for (int k = i + 1; k < n; k++) {
            double f = LU[i * n + k];
            for (int c = 0; c < nrhs; c++) B[i * nrhs + c] -= f * B[k * nrhs + c];
        }
        double d = LU[i * n + i];
        for (int c = 0; c < nrhs; c++) B[i * nrhs + c] /= d;
    }
}

int usvc_cholesky(int n, double *A) {
    for (int j = 0; j < n; j++) {
        double d = A[j * n + j];
        for (int k = 0; k < j; k++) d -= A[j * n + k] * A[j * n + k];
        if (!(d > 0.0)) return -1;
        d = sqrt(d);
        A[j * n + j] = d;
        for (int i = j + 1; i < n; i++) {
            double s = A[i * n + j];
            for (int k = 0; k < j; k++) s -= A[i * n + k] * A[j * n + k];
            A[i * n + j] = s / d;
        }
    }
    return 0;
}
