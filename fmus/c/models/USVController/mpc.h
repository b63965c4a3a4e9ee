/* Quasi-infinite-horizon MPC of eq. 15-28: the condensed QP and its two OSQP problems
 * (controller/mpc.py; its module docstring states the formulation). Each OSQP problem is set
 * up once, at initialisation, with its fixed sparsity pattern (osqp_setup allocates), and is
 * afterwards only updated in place (values, warm start, rho): no allocation while stepping,
 * and every controller instance owns its solvers. */
#ifndef USVC_MPC_H
#define USVC_MPC_H

#include <stddef.h>

#include "osqp.h"
#include "state_table.h"
#include "usvc_settings.h"  /* usvc_mpc_settings: MPCSettings of controller/mpc.py */

/* One OSQP problem min 1/2 x^T P x + q^T x, l <= A x <= u with a fixed pattern. */
typedef struct {
    OSQPSolver *solver;
    OSQPInt n, m;
    int scaling;               /* Ruiz iterations; 0: cost scaling only, and A stays constant */
    OSQPCscMatrix P, A;        /* the patterns (upper triangle of P) */
    int *P_dense, *A_dense;    /* dense index row * n + col of each pattern entry */
    double *x, *y;             /* last solution, unscaled: the next warm start */
    double rho;                /* rho to restore before the next solve (rho_pending) */
    double rho_default;        /* OSQP's default rho, the one set up with */
    int rho_pending;
    double *D, *E;             /* equilibration */
    double *Ps, *Ax, *Px, *qs, *ls, *us, *xw, *yw, *colmax;  /* work */
    OSQPInt status;            /* OSQP status of the last solve */
    char status_text[32];
} usvc_qp;

typedef struct {
    usvc_mpc_settings s;
    int nu, nb, n_full, m_full;
    double q_diag[8];
    double At[64];
    double *seq;      /* (Np, 8, 3): A~^n [A~ xi, B~] */
    double *GammaT;   /* Gamma^T (2 Nc, 8 Np): a row per increment, contiguous over the predictions */
    double *X0;       /* Omega xi (8 Np) */
    double *QGT;      /* (Qbar Gamma)^T, the terminal weight in its last 8 columns */
    double *H, *q;    /* input-only QP: P, q */
    double *A_in, *l_in, *u_in;
    double *P_full, *q_full, *A_full, *l_full, *u_full;
    usvc_qp qp_in, qp_full;
    double *plan;     /* last solved dU sequence (2 Nc) */
    int failures;     /* consecutive failed solves */
} usvc_mpc;

typedef struct {
    double du0[2];
    int status;              /* 0 solved, else OSQP's status value */
    const char *status_text;
    double slack[6];
    int state_bounds_active;
} usvc_qp_result;

/* Allocate and set up both OSQP problems. 0, or -1 with a message. */
int usvc_mpc_init(usvc_mpc *mpc, const usvc_mpc_settings *settings, char *message, size_t size);

/* Build and solve for xi = [chi_err (6), tau_err_prev (2)]; Ad (6 x 6), Bd (6 x 2) the discrete
 * error model, P_terminal (8 x 8) or NULL (Method III); tau_offset: applied input = tau_offset +
 * tau_err, one (2) for every control step (offset_stride 0) or one per step (Nc x 2, stride 2);
 * drift (Np x 6) or NULL (zero): a known term of the error model, chi_err(k+i+1) =
 * Ad chi_err(k+i) + Bd tau_err(k+i) + drift_i (a forecast disturbance). After an OSQP failure
 * the last plan's next increment is applied. */
void usvc_mpc_solve(usvc_mpc *mpc, const double chi_err[6], const double tau_err_prev[2], const double Ad[36],
                    const double Bd[12], const double *P_terminal, const double *tau_offset, int offset_stride,
                    const double *drift, usvc_qp_result *result);

/* Back to the state just after usvc_mpc_init: no plan, no warm start, OSQP's default rho. */
void usvc_mpc_reset(usvc_mpc *mpc);

void usvc_mpc_free(usvc_mpc *mpc);

/* The solver state of a problem: x (n), y (m) and rho; set marks rho to be restored. */
double usvc_qp_rho(const usvc_qp *qp);

/* The fields of a usvc_mpc in an FMU state (state_table.h). */
extern const usvc_state_table usvc_mpc_state;

#endif
