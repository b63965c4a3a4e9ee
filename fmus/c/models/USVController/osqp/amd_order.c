/* Minimum-degree ordering for OSQP's KKT matrix (see amd.h).
 *
 * Exact minimum degree on the explicit elimination graph held as a dense n x n byte matrix:
 * eliminating a node joins its remaining neighbours into a clique; the next node is the one
 * of least current degree (ties: the lowest index). O(n^2) memory and at worst O(n^3) time,
 * which is nothing at set-up for the controller's KKT systems (a few hundred rows); SuiteSparse's
 * AMD approximates the same ordering in near-linear time for large matrices. */
#include <stdlib.h>

#include "amd.h"

int amd_order(int n, const int Ap[], const int Ai[], int P[], double Control[], double Info[]) {
    (void)Control;
    (void)Info;
    if (n < 0 || !Ap || !Ai || !P) return AMD_INVALID;
    if (n == 0) return AMD_OK;
    unsigned char *adj = calloc((size_t)n * (size_t)n, 1);
    int *degree = malloc((size_t)n * sizeof *degree);
    int *neighbours = malloc((size_t)n * sizeof *neighbours);
    unsigned char *done = calloc((size_t)n, 1);
    if (!adj || !degree || !neighbours || !done) {
        free(adj); free(degree); free(neighbours); free(done);
        return AMD_OUT_OF_MEMORY;
    }
    int status = AMD_OK;
    for (int j = 0; j < n && status == AMD_OK; j++) {
        if (Ap[j + 1] < Ap[j]) status = AMD_INVALID;
        for (int p = Ap[j]; p < Ap[j + 1] && status == AMD_OK; p++) {
            int i = Ai[p];
            if (i < 0 || i >= n) status = AMD_INVALID;
            else if (i != j) adj[(size_t)i * n + j] = adj[(size_t)j * n + i] = 1;
        }
    }
    for (int i = 0; i < n; i++) {
        int d = 0;
        for (int j = 0; j < n; j++) d += adj[(size_t)i * n + j];
        degree[i] = d;
    }
    for (int k = 0; k < n && status == AMD_OK; k++) {
        int v = -1;
        for (int i = 0; i < n; i++)
            if (!done[i] && (v < 0 || degree[i] < degree[v])) v = i;
        P[k] = v;
        done[v] = 1;
        int count = 0;
        for (int w = 0; w < n; w++)
            if (!done[w] && adj[(size_t)v * n + w]) neighbours[count++] = w;
        for (int a = 0; a < count; a++) {
            unsigned char *row = adj + (size_t)neighbours[a] * n;
            row[v] = 0;
            for (int b = 0; b < count; b++)
                if (a != b) row[neighbours[b]] = 1;
        }
        for (int a = 0; a < count; a++) {
            const unsigned char *row = adj + (size_t)neighbours[a] * n;
            int d = 0;
            for (int w = 0; w < n; w++) d += row[w] && !done[w];
            degree[neighbours[a]] = d;
        }
    }
    free(adj); free(degree); free(neighbours); free(done);
    return status;
}
