/* Terminal cost of the quasi-infinite-horizon MPC (steps 1-5 after eq. 20, eq. 21), with the
 * rotation invariance, speed floor and refresh rule of controller/terminal.py (see there).
 * Augmented system xi = [chi_err (6), tau_err_prev (2)]: A~ (8 x 8), B~ (8 x 2), row-major. */
#ifndef USVC_TERMINAL_H
#define USVC_TERMINAL_H

#include <stddef.h>

#include "state_table.h"
#include "usvc_settings.h"  /* usvc_terminal_settings: TerminalSettings of controller/terminal.py */
#include "vessel.h"

#define USVC_NXI 8
#define USVC_NU 2

/* X (8 x 8): the stabilising solution of the DARE X = A^T X A - A^T X B (R + B^T X B)^-1 B^T X A + Q
 * (R 2 x 2) by the structured doubling algorithm. Returns 0, or -1 if it does not converge. */
int usvc_dare(const double A[64], const double B[16], const double Q[64], const double R[4], double X[64]);

/* K (2 x 8) = -(R + B^T X B)^-1 B^T X A with X from usvc_dare: A + B K is stable. 0, or -1. */
int usvc_lqr_gain(const double A[64], const double B[16], const double Q[64], const double R[4], double K[16]);

#define USVC_LYAPUNOV_WORK (36 * 36)

/* P (8 x 8) solving eq. 21, kappa^2 A_K^T P A_K - P + Q + K^T R K = 0 with A_K = A + B K, by the
 * direct Kronecker method (I - kron(a, a)) vec P = vec(Q + K^T R K), a = kappa A_K^T, on the 36
 * entries of the symmetric P, by LU in `work`. Returns 0, or -1 without a positive-definite solution. */
int usvc_lyapunov_terminal(const double A[64], const double B[16], const double K[16], const double Q[64],
                           const double R[4], double kappa, double P[64], double work[USVC_LYAPUNOV_WORK]);

/* 1 if kappa_c^2 A_K^T P A_K - P + Q + K^T R K is negative definite (eq. 21 as an inequality). */
int usvc_decreases(const double A[64], const double B[16], const double K[16], const double P[64],
                   const double Q[64], const double R[4], double kappa_c);

/* 1 / rho(A + B K): eq. 21 has a positive-definite solution only for kappa below it. */
double usvc_kappa_limit(const double A[64], const double B[16], const double K[16]);

/* A~, B~ of eq. 18 from the Euler discretisation of eq. 15: Ad = I + A h, Bd = B h. */
void usvc_augment(const double Ad[36], const double Bd[12], double At[64], double Bt[16]);

/* The structured doubling algorithm's iterate between stages (terminal.c). */
typedef struct {
    double A[64], G[64], H[64];
    int iterations, status;  /* status 0: running, 1: converged (H = X), -1: failed */
} usvc_sda;

/* A refresh prepared ahead: what solve_point computes at the design point `key` of a later
 * sample from K0 = K_from. A cache only: the sample that needs a solve takes it from here where it
 * is the same solve (a pure function of key and K_from), solves it itself otherwise; not part of
 * an FMU state. */
typedef struct {
    double key[3], K_from[16];
    int tried_old, found_old, dare_ok, tried_new, found_new;
    double P_old[64];             /* eq. 21 with K_from */
    double K_new[16], P_new[64];  /* the DARE's K at key, eq. 21 with it */
} usvc_refresh;

/* The one refresh prepared in stages over the samples before the one that needs it. */
typedef struct {
    int stage, age;  /* terminal.c AHEAD_*; samples it waited since it was ready */
    double At[64], Bt[16];
    usvc_sda sda;
    usvc_refresh r;
} usvc_ahead;

#define USVC_AHEAD_TABLE 64  /* refreshes usvc_terminal_prepare records: the transition's ramp needs ~45 */

typedef struct {
    usvc_vessel p;
    double h, kappa, kappa_c, speed_floor, refresh[2];
    double Qhat[64], R[4];
    int isotropic;          /* Q_x == Q_y: the design is rotation invariant in psi */
    int has_K0, has_P0;
    double K0[16];          /* gain in the design frame */
    double K_point[2];      /* (u, r) where K0 was designed */
    double P_key[3];        /* design point (u, r, frame heading) of P0 */
    double P0[64];
    double checked_key[3];  /* last design point where P0 was found valid */
    long dare_count, lyapunov_count, kappa_reductions;
    usvc_ahead ahead;
    usvc_refresh table[USVC_AHEAD_TABLE];  /* usvc_terminal_prepare's, in the order of their samples */
    int table_size, table_cursor, recording;
    long ahead_hits, ahead_misses;  /* refreshes taken from those prepared, and those solved in their sample */
    double work[USVC_LYAPUNOV_WORK];
} usvc_terminal;

/* TerminalCost(settings, h): the model discretised at the sample time h (s). */
void usvc_terminal_init(usvc_terminal *t, const usvc_terminal_settings *s, double h);

/* P (8 x 8) for the reference (u_R m/s, r_R rad/s, psi_R rad). Returns 0, or -1 (with a
 * message) if eq. 21 has no positive-definite solution even at the middle of its window. */
int usvc_terminal_weight(usvc_terminal *t, double u_R, double r_R, double psi_R, double P[64],
                         char *message, size_t size);

/* Called once a sample after usvc_terminal_weight with the reference predicted `samples` samples
 * later: begins the refresh that sample will need (a decrease test here) or runs one stage of the
 * one in progress (eq. 21, USVC_AHEAD_DARE_ITERATIONS of the DARE, or the gain and eq. 21);
 * a prepared refresh not used within `samples` samples is dropped. */
void usvc_terminal_ahead(usvc_terminal *t, double u_R, double r_R, double psi_R, int samples);

/* At initialisation: the refreshes the samples with the references `design` (u_R, r_R, psi_R)
 * will need, in their order, solved now into the table (up to USVC_AHEAD_TABLE of them); the
 * cache itself is left as it was. */
void usvc_terminal_prepare(usvc_terminal *t, const double (*design)[3], int count);

/* 0 if eq. 21 has a positive-definite solution at (u_R, r_R), else -1 with the message of
 * controller/terminal.py TerminalCost.check. */
int usvc_terminal_check(usvc_terminal *t, double u_R, double r_R, char *message, size_t size);

/* The fields of a usvc_terminal in an FMU state (state_table.h). */
extern const usvc_state_table usvc_terminal_state;

#endif
