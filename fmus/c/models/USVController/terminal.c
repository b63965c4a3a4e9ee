/* terminal.h. The DARE by structured doubling (Chu, Fan, Lin 2005: quadratic convergence, no
 * eigenvalue problem; scipy's QZ-based solve_discrete_are is the reference in the tests), eq. 21
 * by LU of the Kronecker system as scipy's solve_discrete_lyapunov(method="direct"), with the
 * symmetry of P used (36 unknowns, not 64: a sixth of the work),
 * the spectral radius by Gelfand's formula with repeated squaring. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "dense.h"
#include "repr.h"
#include "terminal.h"

#define N USVC_NXI
#define NN (USVC_NXI * USVC_NXI)
#define DARE_MAX_ITER 100
#define DARE_TOL 1e-15
#define USVC_AHEAD_DARE_ITERATIONS 4  /* a stage's share: 10 to 12 converge it here */
enum { AHEAD_IDLE, AHEAD_OLD, AHEAD_DARE, AHEAD_NEW, AHEAD_READY };

void usvc_augment(const double Ad[36], const double Bd[12], double At[64], double Bt[16]) {
    memset(At, 0, 64 * sizeof *At);
    memset(Bt, 0, 16 * sizeof *Bt);
    for (int i = 0; i < 6; i++) {
        for (int j = 0; j < 6; j++) At[i * N + j] = Ad[i * 6 + j];
        for (int j = 0; j < 2; j++) At[i * N + 6 + j] = Bt[i * 2 + j] = Bd[i * 2 + j];
    }
    At[6 * N + 6] = At[7 * N + 7] = 1.0;
    Bt[6 * 2 + 0] = Bt[7 * 2 + 1] = 1.0;
}

static double norm1(const double *M, int n) {
    double best = 0.0;
    for (int j = 0; j < n; j++) {
        double s = 0.0;
        for (int i = 0; i < n; i++) s += fabs(M[i * n + j]);
        if (s > best) best = s;
    }
    return best;
}

static void symmetrise(double *M) {
    for (int i = 0; i < N; i++)
        for (int j = i + 1; j < N; j++) M[i * N + j] = M[j * N + i] = 0.5 * (M[i * N + j] + M[j * N + i]);
}

/* The structured doubling algorithm: A_0 = A, G_0 = B R^-1 B^T, H_0 = Q; W = I + G H;
 * A' = A W^-1 A, G' = G + A W^-1 G A^T, H' = H + A^T H W^-1 A; H -> X. An iterate (usvc_sda) so
 * that a refresh prepared ahead (usvc_terminal_ahead) runs it a few iterations a sample, with the
 * same arithmetic as usvc_dare. */
static void sda_init(usvc_sda *s, const double A[64], const double B[16], const double Q[64], const double R[4]) {
    double Rinv[4], RB[16];
    double det = R[0] * R[3] - R[1] * R[2];
    s->iterations = 0;
    s->status = -1;
    if (!(det != 0.0)) return;
    Rinv[0] = R[3] / det; Rinv[1] = -R[1] / det; Rinv[2] = -R[2] / det; Rinv[3] = R[0] / det;
    memcpy(s->A, A, sizeof s->A);
    memcpy(s->H, Q, sizeof s->H);
    for (int i = 0; i < N; i++)          /* RB = R^-1 B^T (2 x 8) */
        for (int c = 0; c < 2; c++) RB[c * N + i] = Rinv[c * 2 + 0] * B[i * 2 + 0] + Rinv[c * 2 + 1] * B[i * 2 + 1];
    usvc_matmul(N, 2, N, B, RB, s->G);
    symmetrise(s->G);
    s->status = 0;
}

/* Up to n more doubling iterations while it runs (status 0); status 1 when converged, -1 when it failed. */
static void sda_iterate(usvc_sda *s, int n) {
    double W[NN], Y[N * 2 * N], T[NN], T2[NN];
    int piv[N];
    for (; n > 0 && s->status == 0; n--) {
        if (s->iterations++ == DARE_MAX_ITER) {
            s->status = -1;
            return;
        }
        usvc_matmul(N, N, N, s->G, s->H, W);
        for (int i = 0; i < N; i++) W[i * N + i] += 1.0;
        if (usvc_lu_factor(N, W, piv) != 0) {
            s->status = -1;
            return;
        }
        for (int i = 0; i < N; i++)          /* Y = W^-1 [A_k, G] */
            for (int j = 0; j < N; j++) {
                Y[i * 2 * N + j] = s->A[i * N + j];
                Y[i * 2 * N + N + j] = s->G[i * N + j];
            }
        usvc_lu_solve(N, W, piv, Y, 2 * N);
        double Y1[NN], Y2[NN];
        for (int i = 0; i < N; i++)
            for (int j = 0; j < N; j++) {
                Y1[i * N + j] = Y[i * 2 * N + j];
                Y2[i * N + j] = Y[i * 2 * N + N + j];
            }
        double H_next[NN], G_next[NN], A_next[NN];
        usvc_matmul_tn(N, N, N, s->A, s->H, T);   /* A^T H */
        usvc_matmul(N, N, N, T, Y1, T2);          /* A^T H W^-1 A */
        for (int i = 0; i < NN; i++) H_next[i] = s->H[i] + T2[i];
        usvc_matmul(N, N, N, s->A, Y2, T);        /* A W^-1 G */
        for (int i = 0; i < N; i++)               /* ... A^T */
            for (int j = 0; j < N; j++) {
                double sum = 0.0;
                for (int k = 0; k < N; k++) sum += T[i * N + k] * s->A[j * N + k];
                G_next[i * N + j] = s->G[i * N + j] + sum;
            }
        usvc_matmul(N, N, N, s->A, Y1, A_next);
        symmetrise(H_next);
        symmetrise(G_next);
        double change[NN];
        for (int i = 0; i < NN; i++) change[i] = H_next[i] - s->H[i];
        memcpy(s->H, H_next, sizeof s->H);
        memcpy(s->G, G_next, sizeof s->G);
        memcpy(s->A, A_next, sizeof s->A);
        for (int i = 0; i < NN; i++)
            if (!isfinite(s->H[i])) {
                s->status = -1;
                return;
            }
        if (norm1(change, N) <= DARE_TOL * norm1(s->H, N)) s->status = 1;
    }
}

int usvc_dare(const double A[64], const double B[16], const double Q[64], const double R[4], double X[64]) {
    usvc_sda s;
    sda_init(&s, A, B, Q, R);
    sda_iterate(&s, DARE_MAX_ITER + 1);
    if (s.status != 1) return -1;
    memcpy(X, s.H, sizeof s.H);
    return 0;
}

/* K = -(R + B^T X B)^-1 B^T X A. */
static int gain(const double A[64], const double B[16], const double R[4], const double X[64], double K[16]) {
    double XB[16], XA[NN], S[4], T[16];
    int piv[2];
    usvc_matmul(N, N, 2, X, B, XB);
    usvc_matmul_tn(2, N, 2, B, XB, S);   /* B^T X B */
    for (int i = 0; i < 4; i++) S[i] += R[i];
    usvc_matmul(N, N, N, X, A, XA);
    usvc_matmul_tn(2, N, N, B, XA, T);   /* B^T X A */
    if (usvc_lu_factor(2, S, piv) != 0) return -1;
    usvc_lu_solve(2, S, piv, T, N);
    for (int i = 0; i < 16; i++) K[i] = -T[i];
    return 0;
}

int usvc_lqr_gain(const double A[64], const double B[16], const double Q[64], const double R[4], double K[16]) {
    double X[NN];
    if (usvc_dare(A, B, Q, R, X) != 0) return -1;
    return gain(A, B, R, X, K);
}

static void closed_loop(const double A[64], const double B[16], const double K[16], double AK[64]) {
    usvc_matmul(N, 2, N, B, K, AK);
    for (int i = 0; i < NN; i++) AK[i] = A[i] + AK[i];
}

/* Q + K^T R K (8 x 8). */
static void stage_weight(const double K[16], const double Q[64], const double R[4], double out[64]) {
    double RK[16];
    usvc_matmul(2, 2, N, R, K, RK);
    usvc_matmul_tn(N, 2, N, K, RK, out);
    for (int i = 0; i < NN; i++) out[i] = Q[i] + out[i];
}

int usvc_lyapunov_terminal(const double A[64], const double B[16], const double K[16], const double Q[64],
                           const double R[4], double kappa, double P[64], double lhs[USVC_LYAPUNOV_WORK]) {
    /* P - a P a^T = W with a = kappa A_K^T, W = Q + K^T R K: (I - kron(a, a)) vec P = vec W, reduced to
     * the 36 unknowns p_jl (j <= l) of the symmetric P (the solution of a symmetric W is symmetric),
     * the equations of the entries i <= k: p_ik - sum_{j <= l} (a_ij a_kl + a_il a_kj [j < l]) p_jl = w_ik */
    enum { NS = N * (N + 1) / 2 };
    double AK[NN], a[NN], W[NN], rhs[NS], L[NN];
    int piv[NS], index[N][N];
    closed_loop(A, B, K, AK);
    for (int i = 0; i < N; i++)
        for (int j = 0; j < N; j++) a[i * N + j] = kappa * AK[j * N + i];
    for (int i = 0, u = 0; i < N; i++)
        for (int j = i; j < N; j++, u++) index[i][j] = index[j][i] = u;
    stage_weight(K, Q, R, W);
    for (int i = 0; i < N; i++)
        for (int k = i; k < N; k++) {
            double *row = lhs + index[i][k] * NS;
            rhs[index[i][k]] = W[i * N + k];
            for (int j = 0; j < N; j++)
                for (int l = j; l < N; l++)
                    row[index[j][l]] = j < l ? -(a[i * N + j] * a[k * N + l] + a[i * N + l] * a[k * N + j])
                                             : -a[i * N + j] * a[k * N + j];
            row[index[i][k]] += 1.0;
        }
    if (usvc_lu_factor(NS, lhs, piv) != 0) return -1;
    usvc_lu_solve(NS, lhs, piv, rhs, 1);
    for (int i = 0; i < N; i++)
        for (int j = 0; j < N; j++) P[i * N + j] = rhs[index[i][j]];
    memcpy(L, P, sizeof L);
    return usvc_cholesky(N, L) == 0 ? 0 : -1;
}

int usvc_decreases(const double A[64], const double B[16], const double K[16], const double P[64],
                   const double Q[64], const double R[4], double kappa_c) {
    double AK[NN], M[NN], W[NN], PA[NN], APA[NN];
    closed_loop(A, B, K, AK);
    stage_weight(K, Q, R, W);  /* Q + K^T R K; M = P - Q - K^T R K - kappa_c^2 A_K^T P A_K */
    usvc_matmul(N, N, N, P, AK, PA);
    usvc_matmul_tn(N, N, N, AK, PA, APA);
    double k2 = kappa_c * kappa_c;
    for (int i = 0; i < NN; i++) M[i] = P[i] - W[i] - k2 * APA[i];
    return usvc_cholesky(N, M) == 0;
}

double usvc_kappa_limit(const double A[64], const double B[16], const double K[16]) {
    /* rho(M) = lim ||M^(2^j)||^(1/2^j): square and renormalise; log rho accumulates log-norms */
    double M[NN], S[NN];
    closed_loop(A, B, K, M);
    double log_rho = 0.0, weight = 1.0;
    for (int j = 0; j < 64; j++) {
        double norm = norm1(M, N);
        if (norm == 0.0) return INFINITY;  /* nilpotent: no upper limit */
        for (int i = 0; i < NN; i++) M[i] /= norm;
        log_rho += weight * log(norm);
        weight *= 0.5;
        usvc_matmul(N, N, N, M, M, S);
        memcpy(M, S, sizeof M);
    }
    return exp(-log_rho);
}

void usvc_terminal_init(usvc_terminal *t, const usvc_terminal_settings *s, double h) {
    memset(t, 0, sizeof *t);
    t->p = s->params;
    t->h = h;
    t->kappa = s->kappa;
    t->kappa_c = sqrt((1.0 + s->kappa * s->kappa) / 2.0);
    t->speed_floor = s->speed_floor;
    t->refresh[0] = s->terminal_refresh_speed;
    t->refresh[1] = s->terminal_refresh_yaw_rate;
    for (int i = 0; i < 6; i++) t->Qhat[i * N + i] = s->Q[i];
    t->R[0] = s->R[0];
    t->R[3] = s->R[1];
    t->isotropic = s->Q[0] == s->Q[1];
    t->K_point[0] = t->K_point[1] = NAN;
    for (int i = 0; i < 3; i++) t->P_key[i] = t->checked_key[i] = NAN;
}

static void design_point(const usvc_terminal *t, double u_R, double r_R, double psi_R, double key[3]) {
    key[0] = u_R > t->speed_floor ? u_R : t->speed_floor;  /* max(u_R, floor) */
    key[1] = r_R;
    key[2] = t->isotropic ? 0.0 : psi_R;
}

static void design_system(const usvc_terminal *t, const double key[3], double At[64], double Bt[16]) {
    double chi[6] = {0.0, 0.0, key[2], key[0], 0.0, key[1]}, A[36], B[12], Ad[36], Bd[12];
    usvc_jacobians(&t->p, chi, A, B);
    for (int i = 0; i < 36; i++) Ad[i] = (i % 7 == 0 ? 1.0 : 0.0) + A[i] * t->h;
    for (int i = 0; i < 12; i++) Bd[i] = B[i] * t->h;
    usvc_augment(Ad, Bd, At, Bt);
}

static int stale(const usvc_terminal *t, const double key[3]) {
    return !t->has_K0 || fabs(key[0] - t->K_point[0]) > t->refresh[0] || fabs(key[1] - t->K_point[1]) > t->refresh[1];
}

static int same_key(const double a[3], const double b[3]) {
    return a[0] == b[0] && a[1] == b[1] && a[2] == b[2];
}

/* A refresh prepared for `key` (by usvc_terminal_prepare or usvc_terminal_ahead), or NULL. The
 * table is searched from the last entry used on: its entries are in the order of their samples. */
static const usvc_refresh *prepared(usvc_terminal *t, const double key[3]) {
    if (t->ahead.stage == AHEAD_READY && same_key(t->ahead.r.key, key)) return &t->ahead.r;
    for (int i = t->table_cursor; i < t->table_size; i++)
        if (same_key(t->table[i].key, key)) {
            t->table_cursor = i + 1;
            return &t->table[i];
        }
    return NULL;
}

/* Eq. 21 for t->K0 into t->P0: the prepared solution (`found`, `P`) where `prepared` (the same
 * solve), else solved now (*in_sample set); recorded into (`rec_found`, `rec_P`) where given.
 * Returns 1 if P0 was found positive definite. */
static int lyapunov_once(usvc_terminal *t, const double At[64], const double Bt[16], int prepared, int found,
                         const double *P, int *rec_found, double *rec_P, int *in_sample) {
    if (prepared) {
        if (found) memcpy(t->P0, P, sizeof t->P0);
    } else {
        found = usvc_lyapunov_terminal(At, Bt, t->K0, t->Qhat, t->R, t->kappa, t->P0, t->work) == 0;
        *in_sample = 1;
    }
    if (rec_found) {
        *rec_found = found;
        memcpy(rec_P, t->P0, sizeof t->P0);
    }
    t->lyapunov_count++;
    return found;
}

/* P0 for the design point (controller/terminal.py TerminalCost._solve). Each solve is taken from
 * a prepared refresh where that computed the same one (same design point; eq. 21 with the old K:
 * same K0), else solved here; while usvc_terminal_prepare records, the solves go into its table. */
static int solve_point(usvc_terminal *t, const double At[64], const double Bt[16], const double key[3],
                       char *message, size_t size) {
    const usvc_refresh *a = t->recording ? NULL : prepared(t, key);
    usvc_refresh *rec = t->recording && t->table_size < USVC_AHEAD_TABLE ? &t->table[t->table_size++] : NULL;
    if (rec) {
        memset(rec, 0, sizeof *rec);
        memcpy(rec->key, key, sizeof rec->key);
        memcpy(rec->K_from, t->K0, sizeof rec->K_from);
    }
    int found = 0, in_sample = 0;
    if (!stale(t, key)) {
        int same = a && a->tried_old && memcmp(a->K_from, t->K0, sizeof t->K0) == 0;
        if (rec) rec->tried_old = 1;
        found = lyapunov_once(t, At, Bt, same, same && a->found_old, same ? a->P_old : NULL,
                              rec ? &rec->found_old : NULL, rec ? rec->P_old : NULL, &in_sample);
    }
    if (!found) {
        int from_a = a && a->tried_new && a->dare_ok;
        if (from_a) {
            memcpy(t->K0, a->K_new, sizeof t->K0);
        } else if (usvc_lqr_gain(At, Bt, t->Qhat, t->R, t->K0) != 0) {
            snprintf(message, size, "terminal cost: the DARE has no stabilising solution at u_R = %.3g m/s, "
                     "r_R = %.3g rad/s", key[0], key[1]);
            t->has_K0 = t->has_P0 = 0;
            if (rec) t->table_size--;  /* the failure is the sample's to report */
            return -1;
        }
        t->has_K0 = 1;
        t->K_point[0] = key[0];
        t->K_point[1] = key[1];
        t->dare_count++;
        if (rec) {
            rec->dare_ok = rec->tried_new = 1;
            memcpy(rec->K_new, t->K0, sizeof rec->K_new);
        }
        found = lyapunov_once(t, At, Bt, from_a, from_a && a->found_new, from_a ? a->P_new : NULL,
                              rec ? &rec->found_new : NULL, rec ? rec->P_new : NULL, &in_sample);
    }
    if (!found) {  /* kappa outside the window here: use the middle of the window, and count it */
        double kappa = 0.5 * (1.0 + usvc_kappa_limit(At, Bt, t->K0));
        found = usvc_lyapunov_terminal(At, Bt, t->K0, t->Qhat, t->R, kappa, t->P0, t->work) == 0;
        t->kappa_reductions++;
        in_sample = 1;
    }
    t->ahead_hits += !in_sample;
    t->ahead_misses += in_sample;
    if (!found) {
        snprintf(message, size, "terminal cost: eq. 21 has no positive-definite solution at u_R = %.3g m/s, "
                 "r_R = %.3g rad/s even at the middle of its kappa window", key[0], key[1]);
        t->has_P0 = 0;
        return -1;
    }
    t->has_P0 = 1;
    return 0;
}

int usvc_terminal_weight(usvc_terminal *t, double u_R, double r_R, double psi_R, double P[64],
                         char *message, size_t size) {
    double key[3];
    design_point(t, u_R, r_R, psi_R, key);
    if (!(key[0] == t->checked_key[0] && key[1] == t->checked_key[1] && key[2] == t->checked_key[2])) {
        double At[NN], Bt[16];
        design_system(t, key, At, Bt);
        if (!t->has_P0 || !usvc_decreases(At, Bt, t->K0, t->P0, t->Qhat, t->R, t->kappa_c)) {
            if (solve_point(t, At, Bt, key, message, size) != 0) return -1;
            if (t->ahead.stage == AHEAD_READY && same_key(t->ahead.r.key, key)) t->ahead.stage = AHEAD_IDLE;  /* used */
            memcpy(t->P_key, key, sizeof t->P_key);
        }
        memcpy(t->checked_key, key, sizeof t->checked_key);
    }
    if (t->isotropic) {  /* P(psi) = T^T P0 T, T the rotation by -psi of the position block */
        double T[NN] = {0}, PT[NN];
        double c = cos(psi_R), s = sin(psi_R);
        for (int i = 0; i < N; i++) T[i * N + i] = 1.0;
        T[0] = c; T[1] = s; T[N] = -s; T[N + 1] = c;
        usvc_matmul(N, N, N, t->P0, T, PT);
        usvc_matmul_tn(N, N, N, T, PT, P);
    } else {
        memcpy(P, t->P0, NN * sizeof *P);
    }
    return 0;
}

/* The refresh solve_point would compute at `key` from the present K0 and P0, begun (the
 * stages follow, one a sample), or none where the design there needs none or the table has it. */
static void ahead_begin(usvc_terminal *t, const double key[3]) {
    usvc_ahead *a = &t->ahead;
    if (t->has_P0 && same_key(key, t->checked_key)) return;
    for (int i = t->table_cursor; i < t->table_size; i++)
        if (same_key(t->table[i].key, key)) return;
    design_system(t, key, a->At, a->Bt);
    if (t->has_P0 && usvc_decreases(a->At, a->Bt, t->K0, t->P0, t->Qhat, t->R, t->kappa_c)) return;
    memset(&a->r, 0, sizeof a->r);
    memcpy(a->r.key, key, sizeof a->r.key);
    memcpy(a->r.K_from, t->K0, sizeof a->r.K_from);
    a->age = 0;
    a->stage = stale(t, key) ? AHEAD_DARE : AHEAD_OLD;
    if (a->stage == AHEAD_DARE) sda_init(&a->sda, a->At, a->Bt, t->Qhat, t->R);
}

/* One stage of the refresh in progress: eq. 21 with the K0 it began with; or DARE iterations;
 * or eq. 21 with the new K. */
static void ahead_stage(usvc_terminal *t) {
    usvc_ahead *a = &t->ahead;
    usvc_refresh *r = &a->r;
    switch (a->stage) {
    case AHEAD_OLD:
        r->found_old = usvc_lyapunov_terminal(a->At, a->Bt, r->K_from, t->Qhat, t->R, t->kappa, r->P_old,
                                              t->work) == 0;
        r->tried_old = 1;
        a->stage = r->found_old ? AHEAD_READY : AHEAD_DARE;
        if (a->stage == AHEAD_DARE) sda_init(&a->sda, a->At, a->Bt, t->Qhat, t->R);
        break;
    case AHEAD_DARE:
        sda_iterate(&a->sda, USVC_AHEAD_DARE_ITERATIONS);
        if (a->sda.status != 0) {
            r->dare_ok = a->sda.status == 1 && gain(a->At, a->Bt, t->R, a->sda.H, r->K_new) == 0;
            a->stage = r->dare_ok ? AHEAD_NEW : AHEAD_READY;  /* a failed DARE: the sample reports it */
        }
        break;
    case AHEAD_NEW:
        r->found_new = usvc_lyapunov_terminal(a->At, a->Bt, r->K_new, t->Qhat, t->R, t->kappa, r->P_new,
                                              t->work) == 0;
        r->tried_new = 1;
        a->stage = AHEAD_READY;
        break;
    default:
        break;
    }
}

void usvc_terminal_ahead(usvc_terminal *t, double u_R, double r_R, double psi_R, int samples) {
    usvc_ahead *a = &t->ahead;
    if (a->stage == AHEAD_READY && ++a->age > samples) a->stage = AHEAD_IDLE;  /* not needed where predicted */
    if (a->stage == AHEAD_IDLE) {
        double key[3];
        design_point(t, u_R, r_R, psi_R, key);
        ahead_begin(t, key);
    } else if (a->stage != AHEAD_READY) {
        ahead_stage(t);
    }
}

void usvc_terminal_prepare(usvc_terminal *t, const double (*design)[3], int count) {
    /* the cache as usvc_terminal_weight leaves it, kept: the run through `design` only records */
    struct {
        int has_K0, has_P0;
        double K0[16], K_point[2], P_key[3], P0[NN], checked_key[3];
        long counts[3];
    } kept = {t->has_K0, t->has_P0, {0}, {t->K_point[0], t->K_point[1]}, {0}, {0}, {0},
              {t->dare_count, t->lyapunov_count, t->kappa_reductions}};
    memcpy(kept.K0, t->K0, sizeof kept.K0);
    memcpy(kept.P_key, t->P_key, sizeof kept.P_key);
    memcpy(kept.P0, t->P0, sizeof kept.P0);
    memcpy(kept.checked_key, t->checked_key, sizeof kept.checked_key);
    double P[NN];
    char message[8];
    t->table_size = t->table_cursor = 0;
    t->recording = 1;
    for (int i = 0; i < count && t->table_size < USVC_AHEAD_TABLE; i++)
        if (usvc_terminal_weight(t, design[i][0], design[i][1], design[i][2], P, message, sizeof message) != 0)
            break;  /* a design without a solution: the sample reports it */
    t->recording = 0;
    t->has_K0 = kept.has_K0;
    t->has_P0 = kept.has_P0;
    memcpy(t->K0, kept.K0, sizeof kept.K0);
    memcpy(t->K_point, kept.K_point, sizeof kept.K_point);
    memcpy(t->P_key, kept.P_key, sizeof kept.P_key);
    memcpy(t->P0, kept.P0, sizeof kept.P0);
    memcpy(t->checked_key, kept.checked_key, sizeof kept.checked_key);
    t->dare_count = kept.counts[0];
    t->lyapunov_count = kept.counts[1];
    t->kappa_reductions = kept.counts[2];
    t->ahead_hits = t->ahead_misses = 0;
}

int usvc_terminal_check(usvc_terminal *t, double u_R, double r_R, char *message, size_t size) {
    double key[3], At[NN], Bt[16], K[16], P[NN];
    design_point(t, u_R, r_R, 0.0, key);
    design_system(t, key, At, Bt);
    if (usvc_lqr_gain(At, Bt, t->Qhat, t->R, K) != 0) {
        snprintf(message, size, "the DARE of the terminal cost has no stabilising solution at u_R = %.3g m/s, "
                 "r_R = %.3g rad/s; check the vessel parameters and Q, R", key[0], key[1]);
        return -1;
    }
    if (usvc_lyapunov_terminal(At, Bt, K, t->Qhat, t->R, t->kappa, P, t->work) != 0) {
        char kappa[32];
        snprintf(message, size, "kappa = %s: eq. 21 has no positive-definite solution at u_R = %.3g m/s, "
                 "r_R = %.3g rad/s; it needs 1 < kappa < 1/rho(A+BK) = %.6g: choose a smaller kappa",
                 usvc_repr(t->kappa, kappa), key[0], key[1], usvc_kappa_limit(At, Bt, K));
        return -1;
    }
    return 0;
}

/* -- state (state_table.h): the fields of an FMU state, in its order ----------------------------- */
static const usvc_state_field terminal_fields[] = {
    {USVC_STATE_FIELD(usvc_terminal, has_K0, 1, USVC_STATE_FLAG), .type = USVC_STATE_INT},
    {USVC_STATE_FIELD(usvc_terminal, K0, 16, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_terminal, K_point, 2, USVC_STATE_ANY)},
    {USVC_STATE_FIELD(usvc_terminal, P_key, 3, USVC_STATE_ANY)},
    {USVC_STATE_FIELD(usvc_terminal, has_P0, 1, USVC_STATE_FLAG), .type = USVC_STATE_INT},
    {USVC_STATE_FIELD(usvc_terminal, P0, 64, USVC_STATE_FINITE)},
    {USVC_STATE_FIELD(usvc_terminal, checked_key, 3, USVC_STATE_ANY)},
    {USVC_STATE_FIELD(usvc_terminal, dare_count, 1, USVC_STATE_COUNT), .type = USVC_STATE_LONG},
    {USVC_STATE_FIELD(usvc_terminal, lyapunov_count, 1, USVC_STATE_COUNT), .type = USVC_STATE_LONG},
    {USVC_STATE_FIELD(usvc_terminal, kappa_reductions, 1, USVC_STATE_COUNT), .type = USVC_STATE_LONG},
};
const usvc_state_table usvc_terminal_state = USVC_STATE_TABLE(terminal_fields);
