/* The fill-reducing ordering OSQP's QDLDL interface asks for (osqp's qdldl_interface.c
 * includes "amd.h" and calls amd_order). The osqp Python package ships OSQP's sources but
 * not SuiteSparse's AMD, so this is our own: a plain minimum-degree ordering (amd_order.c).
 * Any ordering gives the same factorisation up to round-off; a good one keeps it sparse. */
#ifndef USVC_AMD_H
#define USVC_AMD_H

#define AMD_INFO 20           /* size of the Info array OSQP allocates */
#define AMD_OK 0
#define AMD_OUT_OF_MEMORY (-1)
#define AMD_INVALID (-2)

/* P (n) <- an elimination order of the symmetric pattern of the n x n CSC matrix (Ap, Ai),
 * of which either triangle or both may be given. Control and Info are accepted and ignored.
 * Returns AMD_OK, AMD_INVALID (bad pattern) or AMD_OUT_OF_MEMORY. Called at set-up only. */
int amd_order(int n, const int Ap[], const int Ai[], int P[], double Control[], double Info[]);

#endif
