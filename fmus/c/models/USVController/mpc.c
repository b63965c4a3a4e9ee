/* mpc.h. The QP build, the equilibration and the warm starts follow controller/mpc.py step by
 * step (same formulation, same OSQP settings, same scalings), so both controllers take the same
 * ADMM path up to round-off. */
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "mpc.h"
#include "usvc_parameters.h"

#define NX 6
#define NU 2
#define NXI 8
#define BOUND_TOL USVC_BOUND_TOL  /* predicted state error may exceed a bound by this before the full QP */

static void *zalloc(size_t count, size_t size) {
    return calloc(count ? count : 1, size);
}

/* CSC pattern of the n-column matrix `mask` (m x n, row-major bytes) and each entry's dense index. */
static int csc_pattern(OSQPCscMatrix *M, int **dense, const unsigned char *mask, OSQPInt m, OSQPInt n) {
    OSQPInt nnz = 0;
    for (OSQPInt i = 0; i < m * n; i++) nnz += mask[i] != 0;
    M->m = m;
    M->n = n;
    M->nzmax = nnz;
    M->nz = -1;
    M->owned = 0;
    M->p = zalloc((size_t)n + 1, sizeof *M->p);
    M->i = zalloc((size_t)nnz, sizeof *M->i);
    M->x = zalloc((size_t)nnz, sizeof *M->x);
    *dense = zalloc((size_t)nnz, sizeof **dense);
    if (!M->p || !M->i || !M->x || !*dense) return -1;
    OSQPInt k = 0;
    for (OSQPInt j = 0; j < n; j++) {
        M->p[j] = k;
        for (OSQPInt i = 0; i < m; i++)
            if (mask[i * n + j]) {
                M->i[k] = i;
                (*dense)[k++] = (int)(i * n + j);
            }
    }
    M->p[n] = k;
    return 0;
}

static void qp_free(usvc_qp *qp) {
    if (qp->solver) osqp_cleanup(qp->solver);
    free(qp->P.p); free(qp->P.i); free(qp->P.x); free(qp->P_dense);
    free(qp->A.p); free(qp->A.i); free(qp->A.x); free(qp->A_dense);
    free(qp->x); free(qp->y); free(qp->D); free(qp->E);
    free(qp->Ps); free(qp->Ax); free(qp->Px); free(qp->qs); free(qp->ls); free(qp->us);
    free(qp->xw); free(qp->yw); free(qp->colmax);
    memset(qp, 0, sizeof *qp);
}

/* Set the problem up with the pattern of p_mask (upper triangle, n x n) and a_mask (m x n);
 * A_values (m x n dense) gives A's set-up values (A's final values if scaling == 0). */
static int qp_init(usvc_qp *qp, OSQPInt n, OSQPInt m, const unsigned char *p_mask, const unsigned char *a_mask,
                   const double *A_values, const usvc_mpc_settings *s, int scaling) {
    memset(qp, 0, sizeof *qp);
    qp->n = n;
    qp->m = m;
    qp->scaling = scaling;
    if (csc_pattern(&qp->P, &qp->P_dense, p_mask, n, n) || csc_pattern(&qp->A, &qp->A_dense, a_mask, m, n))
        return -1;
    qp->x = zalloc((size_t)n, sizeof *qp->x);
    qp->y = zalloc((size_t)m, sizeof *qp->y);
    qp->D = zalloc((size_t)n, sizeof *qp->D);
    qp->E = zalloc((size_t)m, sizeof *qp->E);
    qp->Ps = zalloc((size_t)(n * n), sizeof *qp->Ps);
    qp->Ax = zalloc((size_t)qp->A.nzmax, sizeof *qp->Ax);
    qp->Px = zalloc((size_t)qp->P.nzmax, sizeof *qp->Px);
    qp->qs = zalloc((size_t)n, sizeof *qp->qs);
    qp->ls = zalloc((size_t)m, sizeof *qp->ls);
    qp->us = zalloc((size_t)m, sizeof *qp->us);
    qp->xw = zalloc((size_t)n, sizeof *qp->xw);
    qp->yw = zalloc((size_t)m, sizeof *qp->yw);
    qp->colmax = zalloc((size_t)n, sizeof *qp->colmax);
    if (!qp->x || !qp->y || !qp->D || !qp->E || !qp->Ps || !qp->Ax || !qp->Px || !qp->qs || !qp->ls || !qp->us
        || !qp->xw || !qp->yw || !qp->colmax)
        return -1;
    for (OSQPInt k = 0; k < qp->A.nzmax; k++) qp->A.x[k] = A_values[qp->A_dense[k]];
    for (OSQPInt i = 0; i < m; i++) {
        qp->ls[i] = -1.0;
        qp->us[i] = 1.0;
    }
    OSQPSettings settings;
    osqp_set_default_settings(&settings);  /* then mpc.py's MPCSettings.osqp_settings */
    settings.eps_abs = settings.eps_rel = s->osqp_eps;
    settings.max_iter = s->osqp_max_iter;
    settings.polishing = 0;
    settings.check_termination = 10;
    settings.adaptive_rho = OSQP_ADAPTIVE_RHO_UPDATE_ITERATIONS;
    settings.adaptive_rho_interval = 25;
    settings.warm_starting = 1;
    settings.verbose = 0;
    settings.scaling = 0;  /* done here (equilibrate), as mpc.py does */
    settings.time_limit = USVC_QP_TIME_LIMIT;  /* a safety stop (OSQP_ENABLE_PROFILING: osqp/osqp_configure.h) */
    qp->rho_default = settings.rho;
    if (osqp_setup(&qp->solver, &qp->P, qp->qs, &qp->A, qp->ls, qp->us, m, n, &settings) != 0) {
        qp->solver = NULL;
        return -1;
    }
    return 0;
}

static double clip(double v, double lo, double hi) {
    return fmin(fmax(v, lo), hi);
}

/* Ruiz equilibration of [[P, A^T], [A, 0]] (mpc.py equilibrate): D (n), E (m). P dense full. */
static void equilibrate(usvc_qp *qp, const double *P) {
    OSQPInt n = qp->n, m = qp->m;
    for (OSQPInt j = 0; j < n; j++) qp->D[j] = 1.0;
    for (OSQPInt i = 0; i < m; i++) qp->E[i] = 1.0;
    double *rowmax = qp->yw;  /* work of size m */
    for (int it = 0; it < qp->scaling; it++) {
        for (OSQPInt j = 0; j < n; j++) {
            double best = 0.0;
            for (OSQPInt i = 0; i < n; i++) best = fmax(best, fabs(P[i * n + j]) * qp->D[j] * qp->D[i]);
            qp->colmax[j] = best;
        }
        for (OSQPInt i = 0; i < m; i++) rowmax[i] = 0.0;
        for (OSQPInt j = 0; j < n; j++)
            for (OSQPInt k = qp->A.p[j]; k < qp->A.p[j + 1]; k++) {
                OSQPInt i = qp->A.i[k];
                double a = fabs(qp->A.x[k]) * qp->D[j] * qp->E[i];
                qp->colmax[j] = fmax(qp->colmax[j], a);
                rowmax[i] = fmax(rowmax[i], a);
            }
        for (OSQPInt j = 0; j < n; j++) qp->D[j] /= sqrt(clip(qp->colmax[j], 1e-4, 1e4));
        for (OSQPInt i = 0; i < m; i++) qp->E[i] /= sqrt(clip(rowmax[i], 1e-4, 1e4));
    }
}

/* mpc.py _Problem.solve: P (n x n dense, symmetric), q, A (m x n dense; ignored when scaling == 0,
 * A being constant then), l, u. Returns 1 if solved (or solved inaccurate) with a finite x. */
static int qp_solve(usvc_qp *qp, const double *P, const double *q, const double *A, const double *l,
                    const double *u) {
    OSQPInt n = qp->n, m = qp->m;
    if (qp->scaling) {
        for (OSQPInt k = 0; k < qp->A.nzmax; k++) qp->A.x[k] = A[qp->A_dense[k]];
        equilibrate(qp, P);
        for (OSQPInt i = 0; i < n; i++)
            for (OSQPInt j = 0; j < n; j++) qp->Ps[i * n + j] = P[i * n + j] * qp->D[i] * qp->D[j];
        for (OSQPInt j = 0; j < n; j++) qp->qs[j] = qp->D[j] * q[j];
        for (OSQPInt i = 0; i < m; i++) {
            qp->ls[i] = qp->E[i] * l[i];
            qp->us[i] = qp->E[i] * u[i];
        }
        for (OSQPInt j = 0; j < n; j++)
            for (OSQPInt k = qp->A.p[j]; k < qp->A.p[j + 1]; k++)
                qp->Ax[k] = qp->A.x[k] * qp->E[qp->A.i[k]] * qp->D[j];
    } else {
        memcpy(qp->Ps, P, (size_t)(n * n) * sizeof *P);
        memcpy(qp->qs, q, (size_t)n * sizeof *q);
        memcpy(qp->ls, l, (size_t)m * sizeof *l);
        memcpy(qp->us, u, (size_t)m * sizeof *u);
    }
    /* OSQP's cost scaling c = 1 / clip(max(mean of the column maxima of |P|, max |q|), 1e-4, 1e4) */
    double mean = 0.0, qmax = 0.0;
    for (OSQPInt j = 0; j < n; j++) {
        double best = 0.0;
        for (OSQPInt i = 0; i < n; i++) best = fmax(best, fabs(qp->Ps[i * n + j]));
        mean += best;
        qmax = fmax(qmax, fabs(qp->qs[j]));
    }
    mean /= (double)n;
    double c = 1.0 / fmin(fmax(fmax(mean, qmax), 1e-4), 1e4);
    for (OSQPInt k = 0; k < qp->P.nzmax; k++) qp->Px[k] = qp->Ps[qp->P_dense[k]] * c;
    for (OSQPInt j = 0; j < n; j++) qp->qs[j] = c * qp->qs[j];
    for (OSQPInt i = 0; i < m; i++) {
        qp->ls[i] = fmax(qp->ls[i], -OSQP_INFTY);
        qp->us[i] = fmin(qp->us[i], OSQP_INFTY);
    }
    OSQPInt status = osqp_update_data_vec(qp->solver, qp->qs, qp->ls, qp->us);
    if (status == 0)
        status = osqp_update_data_mat(qp->solver, qp->Px, OSQP_NULL, qp->P.nzmax,
                                      qp->scaling ? qp->Ax : OSQP_NULL, OSQP_NULL, qp->scaling ? qp->A.nzmax : 0);
    if (status == 0 && qp->rho_pending) {
        status = osqp_update_rho(qp->solver, qp->rho);
        qp->rho_pending = 0;
    }
    for (OSQPInt j = 0; j < n; j++) qp->xw[j] = qp->scaling ? qp->x[j] / qp->D[j] : qp->x[j];
    for (OSQPInt i = 0; i < m; i++) qp->yw[i] = qp->scaling ? c * qp->y[i] / qp->E[i] : c * qp->y[i];
    if (status == 0) status = osqp_warm_start(qp->solver, qp->xw, qp->yw);
    if (status == 0) status = osqp_solve(qp->solver);
    OSQPInfo *info = qp->solver->info;
    if (status != 0) {  /* an update or the solve itself failed: reported like a failed solve */
        qp->status = OSQP_NON_CVX;
        strcpy(qp->status_text, "update failed");
        return 0;
    }
    qp->status = info->status_val;
    memcpy(qp->status_text, info->status, sizeof qp->status_text - 1);
    qp->status_text[sizeof qp->status_text - 1] = '\0';
    const double *xs = qp->solver->solution->x, *ys = qp->solver->solution->y;
    int ok = info->status_val == OSQP_SOLVED || info->status_val == OSQP_SOLVED_INACCURATE;
    for (OSQPInt j = 0; ok && j < n; j++) ok = isfinite(xs[j]);
    if (ok) {
        for (OSQPInt j = 0; j < n; j++) qp->x[j] = qp->scaling ? qp->D[j] * xs[j] : xs[j];
        for (OSQPInt i = 0; i < m; i++) qp->y[i] = qp->scaling ? qp->E[i] * ys[i] / c : ys[i] / c;
    }
    return ok;
}

double usvc_qp_rho(const usvc_qp *qp) {
    return qp->rho_pending ? qp->rho : qp->solver->settings->rho;
}

int usvc_mpc_init(usvc_mpc *mpc, const usvc_mpc_settings *s, char *message, size_t size) {
    memset(mpc, 0, sizeof *mpc);
    mpc->s = *s;
    int Np = s->Np, Nc = s->Nc, nu = NU * Nc, nb = NX * Np;
    mpc->nu = nu;
    mpc->nb = nb;
    mpc->n_full = nu + NX;
    mpc->m_full = 2 * nu + 2 * nb + NX;
    int n = mpc->n_full, m = mpc->m_full;
    for (int i = 0; i < NX; i++) mpc->q_diag[i] = s->Q[i];
    mpc->seq = zalloc((size_t)Np * NXI * 3, sizeof *mpc->seq);
    mpc->GammaT = zalloc((size_t)NXI * Np * nu, sizeof *mpc->GammaT);
    mpc->X0 = zalloc((size_t)NXI * Np, sizeof *mpc->X0);
    mpc->QGT = zalloc((size_t)NXI * Np * nu, sizeof *mpc->QGT);
    mpc->H = zalloc((size_t)nu * nu, sizeof *mpc->H);
    mpc->q = zalloc((size_t)nu, sizeof *mpc->q);
    mpc->A_in = zalloc((size_t)2 * nu * nu, sizeof *mpc->A_in);
    mpc->l_in = zalloc((size_t)2 * nu, sizeof *mpc->l_in);
    mpc->u_in = zalloc((size_t)2 * nu, sizeof *mpc->u_in);
    mpc->P_full = zalloc((size_t)n * n, sizeof *mpc->P_full);
    mpc->q_full = zalloc((size_t)n, sizeof *mpc->q_full);
    mpc->A_full = zalloc((size_t)m * n, sizeof *mpc->A_full);
    mpc->l_full = zalloc((size_t)m, sizeof *mpc->l_full);
    mpc->u_full = zalloc((size_t)m, sizeof *mpc->u_full);
    mpc->plan = zalloc((size_t)nu, sizeof *mpc->plan);
    unsigned char *p_mask = zalloc((size_t)n * n, 1), *a_mask = zalloc((size_t)m * n, 1);
    int status = -1;
    if (!mpc->seq || !mpc->GammaT || !mpc->X0 || !mpc->QGT || !mpc->H || !mpc->q || !mpc->A_in || !mpc->l_in
        || !mpc->u_in || !mpc->P_full || !mpc->q_full || !mpc->A_full || !mpc->l_full || !mpc->u_full
        || !mpc->plan || !p_mask || !a_mask)
        goto done;
    for (int i = 0; i < NXI; i++) mpc->At[i * NXI + i] = 1.0;
    /* input-only QP: x = dU; rows: the dtau box (I), the applied-input band (cumulative sum) */
    for (int j = 0; j < nu; j++) {
        mpc->A_in[j * nu + j] = 1.0;
        for (int r = j / NU; r < Nc; r++) mpc->A_in[(nu + NU * r + j % NU) * nu + j] = 1.0;
        for (int i = 0; i <= j; i++) p_mask[i * nu + j] = 1;
        mpc->l_in[j] = s->dtau_min[j % NU];
        mpc->u_in[j] = s->dtau_max[j % NU];
    }
    for (int i = 0; i < 2 * nu * nu; i++) a_mask[i] = mpc->A_in[i] != 0.0;
    if (qp_init(&mpc->qp_in, nu, 2 * nu, p_mask, a_mask, mpc->A_in, s, 0)) goto done;
    /* full QP: x = [dU, s]; rows: box, band, lower state bounds [G, I], upper [G, -I], s >= 0 */
    memset(p_mask, 0, (size_t)n * n);
    memset(a_mask, 0, (size_t)m * n);
    for (int j = 0; j < nu; j++)
        for (int i = 0; i <= j; i++) p_mask[i * n + j] = 1;
    for (int a = 0; a < NX; a++) {
        p_mask[(nu + a) * n + nu + a] = 1;
        mpc->P_full[(nu + a) * n + nu + a] = 2.0 * s->slack_weight;
        mpc->q_full[nu + a] = s->slack_weight;
    }
    for (int i = 0; i < 2 * nu; i++)
        for (int j = 0; j < nu; j++) mpc->A_full[i * n + j] = mpc->A_in[i * nu + j];
    for (int i = 0; i < Np; i++)
        for (int a = 0; a < NX; a++) {
            int lo = 2 * nu + NX * i + a, hi = lo + nb;
            mpc->A_full[lo * n + nu + a] = 1.0;
            mpc->A_full[hi * n + nu + a] = -1.0;
            for (int j = 0; j < nu; j++)  /* Gamma's pattern: prediction step i >= increment j / 2 */
                if (i >= j / NU) a_mask[lo * n + j] = a_mask[hi * n + j] = 1;
        }
    for (int a = 0; a < NX; a++) mpc->A_full[(m - NX + a) * n + nu + a] = 1.0;
    for (int i = 0; i < m * n; i++) a_mask[i] = a_mask[i] || mpc->A_full[i] != 0.0;
    for (int i = 0; i < m; i++) {
        mpc->l_full[i] = -INFINITY;
        mpc->u_full[i] = INFINITY;
    }
    for (int a = 0; a < NX; a++) mpc->l_full[m - NX + a] = 0.0;
    if (qp_init(&mpc->qp_full, n, m, p_mask, a_mask, mpc->A_full, s, s->osqp_scaling)) goto done;
    status = 0;
done:
    free(p_mask);
    free(a_mask);
    if (status != 0) {
        snprintf(message, size, "MPC set-up failed (Np = %d, Nc = %d): out of memory, or OSQP could not set "
                 "the QP up", Np, Nc);
        usvc_mpc_free(mpc);
    }
    return status;
}

static void qp_reset(usvc_qp *qp) {
    memset(qp->x, 0, (size_t)qp->n * sizeof *qp->x);
    memset(qp->y, 0, (size_t)qp->m * sizeof *qp->y);
    qp->rho = qp->rho_default;
    qp->rho_pending = 1;
}

void usvc_mpc_reset(usvc_mpc *mpc) {
    qp_reset(&mpc->qp_in);
    qp_reset(&mpc->qp_full);
    memset(mpc->plan, 0, (size_t)mpc->nu * sizeof *mpc->plan);
    mpc->failures = 0;
}

void usvc_mpc_free(usvc_mpc *mpc) {
    qp_free(&mpc->qp_in);
    qp_free(&mpc->qp_full);
    free(mpc->seq); free(mpc->GammaT); free(mpc->X0); free(mpc->QGT); free(mpc->H); free(mpc->q);
    free(mpc->A_in); free(mpc->l_in); free(mpc->u_in);
    free(mpc->P_full); free(mpc->q_full); free(mpc->A_full); free(mpc->l_full); free(mpc->u_full);
    free(mpc->plan);
    memset(mpc, 0, sizeof *mpc);
}

/* H, q, the input band for xi (mpc.py MPC.build; the offsets and drift of usvc_mpc_solve). */
static void build(usvc_mpc *mpc, const double chi_err[6], const double tau_err_prev[2], const double Ad[36],
                  const double Bd[12], const double *P_terminal, const double *tau_offset, int offset_stride,
                  const double *drift) {
    const usvc_mpc_settings *s = &mpc->s;
    int Np = s->Np, Nc = s->Nc, nu = mpc->nu, rows = NXI * Np;
    double *At = mpc->At, *seq = mpc->seq;
    for (int i = 0; i < NX; i++) {
        for (int j = 0; j < NX; j++) At[i * NXI + j] = Ad[i * NX + j];
        for (int j = 0; j < NU; j++) At[i * NXI + NX + j] = Bd[i * NU + j];
    }
    double xi[NXI];
    for (int i = 0; i < NX; i++) xi[i] = chi_err[i];
    xi[6] = tau_err_prev[0];
    xi[7] = tau_err_prev[1];
    for (int a = 0; a < NXI; a++) {  /* seq[0] = [A~ xi, B~] */
        double v = 0.0;
        for (int k = 0; k < NXI; k++) v += At[a * NXI + k] * xi[k];
        seq[a * 3] = v;
        seq[a * 3 + 1] = a < NX ? Bd[a * NU] : (a == 6 ? 1.0 : 0.0);
        seq[a * 3 + 2] = a < NX ? Bd[a * NU + 1] : (a == 7 ? 1.0 : 0.0);
    }
    if (drift)  /* the free response X0 carries it: x(n+1) = A~ x(n) + [drift_n; 0] */
        for (int a = 0; a < NX; a++) seq[a * 3] += drift[a];
    /* The sums below add each entry's terms in ascending order from 0, as one dot product per entry
     * would (the same bits), but several entries accumulate side by side: independent additions
     * instead of one chain each, which a dot product's latency would otherwise bound. */
    for (int step = 1; step < Np; step++) {  /* seq[n] = A~ seq[n - 1] */
        const double *prev = seq + (step - 1) * NXI * 3;
        double *cur = seq + step * NXI * 3;
        for (int a = 0; a < NXI; a++) {
            double v[3] = {0.0, 0.0, 0.0};
            for (int k = 0; k < NXI; k++)
                for (int c = 0; c < 3; c++) v[c] += At[a * NXI + k] * prev[k * 3 + c];
            for (int c = 0; c < 3; c++) cur[a * 3 + c] = v[c];
        }
        if (drift)
            for (int a = 0; a < NX; a++) cur[a * 3] += drift[NX * step + a];
    }
    for (int i = 0; i < Np; i++)
        for (int a = 0; a < NXI; a++) {
            int row = i * NXI + a;
            mpc->X0[row] = seq[(i * NXI + a) * 3];
            for (int j = 0; j < Nc; j++)
                for (int b = 0; b < NU; b++)
                    mpc->GammaT[(j * NU + b) * rows + row] = i >= j ? seq[((i - j) * NXI + a) * 3 + 1 + b] : 0.0;
        }
    for (int c = 0; c < nu; c++) {  /* Qbar Gamma; the last 8 rows P_terminal Gamma[-8:] */
        const double *g = mpc->GammaT + c * rows;
        double *qg = mpc->QGT + c * rows;
        for (int row = 0; row < rows; row++) qg[row] = mpc->q_diag[row % NXI] * g[row];
        if (P_terminal) {
            double v[NXI] = {0.0};
            for (int k = 0; k < NXI; k++)
                for (int a = 0; a < NXI; a++) v[a] += P_terminal[a * NXI + k] * g[rows - NXI + k];
            for (int a = 0; a < NXI; a++) qg[rows - NXI + a] = v[a];
        }
    }
    /* H = 2 (Gamma^T Qbar Gamma + Rbar) by 2 x 2 blocks (increments i, i + 1 against j, j + 1; the
     * upper triangle); Gamma's block column j is 0 above prediction step j / 2, where each sum starts */
    for (int i = 0; i < nu; i += NU)
        for (int j = i; j < nu; j += NU) {
            const double *g0 = mpc->GammaT + i * rows, *g1 = g0 + rows;
            const double *qg0 = mpc->QGT + j * rows, *qg1 = qg0 + rows;
            double v00 = 0.0, v01 = 0.0, v10 = 0.0, v11 = 0.0;
            for (int row = NXI * (j / NU); row < rows; row++) {
                v00 += g0[row] * qg0[row];
                v01 += g0[row] * qg1[row];
                v10 += g1[row] * qg0[row];
                v11 += g1[row] * qg1[row];
            }
            double v[2][2] = {{2.0 * v00, 2.0 * v01}, {2.0 * v10, 2.0 * v11}};
            for (int a = 0; a < NU; a++)
                for (int b = 0; b < NU; b++) {
                    int r = i + a, c = j + b;
                    if (c < r) continue;  /* below the diagonal: the mirror of (c, r) */
                    if (r == c) v[a][b] += 2.0 * s->R[r % NU];
                    mpc->H[r * nu + c] = mpc->H[c * nu + r] = v[a][b];
                }
        }
    for (int c = 0; c < nu; c += NU) {  /* q = 2 (Qbar Gamma)^T Omega xi, two increments at a time */
        const double *qg0 = mpc->QGT + c * rows, *qg1 = qg0 + rows;
        double v0 = 0.0, v1 = 0.0;
        for (int row = NXI * (c / NU); row < rows; row++) {
            v0 += qg0[row] * mpc->X0[row];
            v1 += qg1[row] * mpc->X0[row];
        }
        mpc->q[c] = 2.0 * v0;
        mpc->q[c + 1] = 2.0 * v1;
    }
    for (int b = 0; b < NU; b++)  /* applied-input band, widened to what the dtau box reaches */
        for (int j = 0; j < Nc; j++) {
            double offset = tau_offset[offset_stride * j + b];
            double lo = s->tau_min[b] - offset - tau_err_prev[b], hi = s->tau_max[b] - offset - tau_err_prev[b];
            mpc->l_in[nu + NU * j + b] = fmin(lo, (j + 1) * s->dtau_max[b]);
            mpc->u_in[nu + NU * j + b] = fmax(hi, (j + 1) * s->dtau_min[b]);
        }
}

/* The QP with the soft state bounds, warm started from the input-only QP if `from_relaxation`. */
static int solve_full(usvc_mpc *mpc, int from_relaxation) {
    const usvc_mpc_settings *s = &mpc->s;
    int nu = mpc->nu, nb = mpc->nb, n = mpc->n_full, m = mpc->m_full;
    usvc_qp *full = &mpc->qp_full;
    if (from_relaxation) {
        for (int j = 0; j < n; j++) full->x[j] = j < nu ? mpc->qp_in.x[j] : 0.0;
        for (int i = 0; i < m; i++) full->y[i] = i < 2 * nu ? mpc->qp_in.y[i] : 0.0;
        for (int a = 0; a < NX; a++) full->y[m - NX + a] = -s->slack_weight;  /* multiplier of s >= 0 at s = 0 */
    }
    for (int i = 0; i < nu; i++) {
        for (int j = 0; j < nu; j++) mpc->P_full[i * n + j] = mpc->H[i * nu + j];
        mpc->q_full[i] = mpc->q[i];
    }
    for (int i = 0; i < s->Np; i++)
        for (int a = 0; a < NX; a++) {
            int row = i * NXI + a, lo = 2 * nu + NX * i + a, hi = lo + nb;
            for (int j = 0; j < nu; j++)
                mpc->A_full[lo * n + j] = mpc->A_full[hi * n + j] = mpc->GammaT[j * NXI * s->Np + row];
            mpc->l_full[lo] = s->chi_err_min[a] - mpc->X0[row];
            mpc->u_full[hi] = s->chi_err_max[a] - mpc->X0[row];
        }
    for (int i = 0; i < 2 * nu; i++) {
        mpc->l_full[i] = mpc->l_in[i];
        mpc->u_full[i] = mpc->u_in[i];
    }
    return qp_solve(full, mpc->P_full, mpc->q_full, mpc->A_full, mpc->l_full, mpc->u_full);
}

void usvc_mpc_solve(usvc_mpc *mpc, const double chi_err[6], const double tau_err_prev[2], const double Ad[36],
                    const double Bd[12], const double *P_terminal, const double *tau_offset, int offset_stride,
                    const double *drift, usvc_qp_result *r) {
    const usvc_mpc_settings *s = &mpc->s;
    int nu = mpc->nu;
    build(mpc, chi_err, tau_err_prev, Ad, Bd, P_terminal, tau_offset, offset_stride, drift);
    int ok = qp_solve(&mpc->qp_in, mpc->H, mpc->q, NULL, mpc->l_in, mpc->u_in);
    const usvc_qp *last = &mpc->qp_in;
    const double *plan = mpc->qp_in.x;
    r->state_bounds_active = 0;
    for (int a = 0; a < NX; a++) r->slack[a] = 0.0;
    if (ok)
        for (int i = 0; i < s->Np && !r->state_bounds_active; i++)
            for (int a = 0; a < NX; a++) {
                int row = i * NXI + a;
                double v = 0.0;
                for (int k = 0; k < nu; k++) v += mpc->GammaT[k * NXI * s->Np + row] * mpc->qp_in.x[k];
                v += mpc->X0[row];
                if (v > s->chi_err_max[a] + BOUND_TOL || v < s->chi_err_min[a] - BOUND_TOL) {
                    r->state_bounds_active = 1;
                    break;
                }
            }
    if (!ok || r->state_bounds_active) {
        ok = solve_full(mpc, ok);
        last = &mpc->qp_full;
        plan = mpc->qp_full.x;
        for (int a = 0; a < NX; a++) r->slack[a] = mpc->qp_full.x[nu + a];
    }
    if (ok) {  /* ADMM meets bounds to its tolerance: the increments are clipped into the box exactly */
        for (int j = 0; j < nu; j++) mpc->plan[j] = fmin(fmax(plan[j], s->dtau_min[j % NU]), s->dtau_max[j % NU]);
        mpc->failures = 0;
        r->du0[0] = mpc->plan[0];
        r->du0[1] = mpc->plan[1];
    } else {
        int k = mpc->failures < INT_MAX ? ++mpc->failures : mpc->failures;  /* a restored count may be INT_MAX */
        for (int b = 0; b < NU; b++) {
            double du = k < s->Nc ? mpc->plan[NU * k + b] : 0.0;
            r->du0[b] = fmin(fmax(du, fmax(s->dtau_min[b], mpc->l_in[nu + b])), fmin(s->dtau_max[b], mpc->u_in[nu + b]));
        }
        for (int a = 0; a < NX; a++) r->slack[a] = NAN;
    }
    r->status = last->status == OSQP_SOLVED ? 0 : (int)last->status;
    r->status_text = last->status_text;
}

/* -- state (state_table.h): the fields of an FMU state, in its order ----------------------------- */
static size_t qp_x_length(const void *qp) {
    return (size_t)((const usvc_qp *)qp)->n;
}

static size_t qp_y_length(const void *qp) {
    return (size_t)((const usvc_qp *)qp)->m;
}

static double qp_rho(const void *qp) {
    return usvc_qp_rho(qp);
}

/* the saved rho, set in OSQP before the next solve */
static void restore_qp_rho(void *qp, double rho) {
    ((usvc_qp *)qp)->rho = rho;
    ((usvc_qp *)qp)->rho_pending = 1;
}

static const usvc_state_field qp_fields[] = {  /* the solver state of a problem: the warm start and rho */
    {USVC_STATE_FIELD(usvc_qp, x, 0, USVC_STATE_FINITE), .indirect = 1, .length = qp_x_length},
    {USVC_STATE_FIELD(usvc_qp, y, 0, USVC_STATE_FINITE), .indirect = 1, .length = qp_y_length},
    {USVC_STATE_FIELD(usvc_qp, rho, 1, USVC_STATE_POSITIVE), .get = qp_rho, .set = restore_qp_rho},
};
static const usvc_state_table qp_state = USVC_STATE_TABLE(qp_fields);

static size_t plan_length(const void *mpc) {
    return (size_t)((const usvc_mpc *)mpc)->nu;
}

static const usvc_state_field mpc_fields[] = {
    {USVC_STATE_PART(usvc_mpc, qp_in, &qp_state)},
    {USVC_STATE_PART(usvc_mpc, qp_full, &qp_state)},
    {USVC_STATE_FIELD(usvc_mpc, plan, 0, USVC_STATE_FINITE), .indirect = 1, .length = plan_length},
    {USVC_STATE_FIELD(usvc_mpc, failures, 1, USVC_STATE_COUNT), .type = USVC_STATE_INT},
};
const usvc_state_table usvc_mpc_state = USVC_STATE_TABLE(mpc_fields);
