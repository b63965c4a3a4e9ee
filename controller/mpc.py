"""Quasi-infinite-horizon MPC of eq. 15-28: terminal cost, condensed QP, OSQP.

Prediction model. Euler discretisation (eq. 15) A_k = I + A h, B_k = B h of the error
system at the reference point, augmented (eq. 18-19) to xi = [chi_err (6), tau_err_prev (2)]
with the input increment dtau as the decision variable; A_k, B_k are held over the
horizon (eq. 20). Condensed (eq. 25): X = Omega xi + Gamma dU, built without Python loops
over the horizon (matrix powers by doubling, Gamma by fancy indexing of A^n B).

Cost (eq. 24/26): sum_{i=1}^{Np-1} |chi_err(k+i)|_Q^2 + |xi(k+Np)|_P^2 + sum |dtau|_R^2,
H = 2 (Rbar + Gamma^T Qbar Gamma), q = 2 Gamma^T Qbar Omega xi. P is the terminal
weight of the augmented state xi (8 x 8, DESIGN.md), or Qhat = diag(Q, 0) without the
terminal cost (Method III).

Constraints (eq. 27/28, DESIGN.md reading): dtau box; the applied input
tau_R + tau_err - compensation kept within [tau_min, tau_max] at every control step
(widened to what the dtau box can reach, so that the QP stays feasible after a jump of
tau_R); state-error bounds soft: chi_min - s <= chi_err(k+i) <= chi_max + s, s >= 0 (6),
penalised by w (s^T s + 1^T s).

Terminal cost (steps 1-5). K = LQR gain of (A~, B~, Qhat, R) by scipy's DARE, P from
eq. 21 kappa^2 A_K^T P A_K - P + Qhat + K^T R K = 0 by scipy's discrete Lyapunov solver.
Cost per step: the linearisation is rotation-invariant, A~(psi) = T^T A~(0) T with T the
rotation of the position block (orthogonal), B~ = T^T B~ and T^T Qhat T = Qhat when
Q_x = Q_y, so the design at heading psi is P = T^T P0 T, K = K0 T exactly: it depends only
on the operating point (u_R, r_R) (speed floored at `speed_floor`, where the lateral mode is
uncontrollable). The DARE only supplies a stabilising K; eq. 21 is then solved EXACTLY for
the current A~ at every new operating point (an 8 x 8 Lyapunov solve, ~tens of us) and
reused while the point does not change (the line). The DARE is re-run only when (u_R, r_R)
has moved more than (refresh_speed, refresh_yaw_rate) from where K was designed, or when
eq. 21 with the old K has no positive-definite solution. So eq. 21 holds to round-off at
every step; only the optimality of K lags within the tolerance.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.linalg as sla
import scipy.sparse as sp

from .vessel import VesselParams, jacobians

N_X, N_U, N_XI = 6, 2, 8

OSQP_STATUS_SOLVED = 1
OSQP_STATUS_SOLVED_INACCURATE = 2


def discretise(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Euler discretisation eq. 15: (I + A h (6, 6), B h (6, 2))."""
    return np.eye(N_X) + A * h, B * h


def augment(Ad: np.ndarray, Bd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Incremental system of eq. 18: A~ (8, 8), B~ (8, 2)."""
    At = np.eye(N_XI)
    At[:N_X, :N_X] = Ad
    At[:N_X, N_X:] = Bd
    Bt = np.zeros((N_XI, N_U))
    Bt[:N_X] = Bd
    Bt[N_X:] = np.eye(N_U)
    return At, Bt


def lqr_gain(At, Bt, Qhat, R) -> np.ndarray:
    """Discrete LQR gain K (2, 8) with A~ + B~ K stable (step 1, scipy DARE)."""
    X = sla.solve_discrete_are(At, Bt, Qhat, R)
    return -np.linalg.solve(R + Bt.T @ X @ Bt, Bt.T @ X @ At)


def lyapunov_terminal(At, Bt, K, Qhat, R, kappa) -> np.ndarray | None:
    """P (8, 8) solving eq. 21, or None if it has no positive-definite solution."""
    AK = At + Bt @ K
    P = sla.solve_discrete_lyapunov(kappa * AK.T, Qhat + K.T @ R @ K)
    P = 0.5 * (P + P.T)
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        return None
    return P if np.all(np.isfinite(P)) else None


def eq21_residual(At, Bt, K, P, Qhat, R, kappa) -> float:
    """max |kappa^2 A_K^T P A_K - P + Qhat + K^T R K| relative to max |P|."""
    AK = At + Bt @ K
    res = kappa**2 * AK.T @ P @ AK - P + Qhat + K.T @ R @ K
    return float(np.max(np.abs(res)) / np.max(np.abs(P)))


def kappa_limit(At, Bt, K) -> float:
    """1 / rho(A~ + B~ K): eq. 21 has a positive-definite solution only for kappa below it."""
    return 1.0 / float(np.max(np.abs(np.linalg.eigvals(At + Bt @ K))))


def rotation(psi: float) -> np.ndarray:
    """T (8, 8): rotation by -psi of the position block of xi, identity elsewhere."""
    T = np.eye(N_XI)
    c, s = np.cos(psi), np.sin(psi)
    T[:2, :2] = [[c, s], [-s, c]]
    return T


class TerminalCost:
    """Terminal weight P (8, 8) of the augmented state at a reference point, cached as above."""

    def __init__(self, params: VesselParams, h: float, Q, R, kappa: float, speed_floor: float,
                 refresh_speed: float, refresh_yaw_rate: float):
        self.params, self.h, self.kappa = params, h, kappa
        self.Qhat = np.diag(np.concatenate([np.asarray(Q, float), np.zeros(N_U)]))
        self.R = np.diag(np.asarray(R, float))
        self.isotropic = Q[0] == Q[1]
        self.speed_floor = speed_floor
        self.refresh = (refresh_speed, refresh_yaw_rate)
        self.K0: np.ndarray | None = None  # gain in the design frame
        self.K_point = (np.nan, np.nan)  # (u, r) where K0 was designed
        self.P_key = (np.nan, np.nan, np.nan)  # (u, r, frame heading) of the cached P0
        self.P0: np.ndarray | None = None
        self.dare_count = 0
        self.lyapunov_count = 0

    def design_point(self, u_R: float, r_R: float, psi_R: float) -> tuple[float, float, float]:
        """(u, r, frame heading) of the design: speed floored, heading 0 when Q_x = Q_y."""
        return max(u_R, self.speed_floor), r_R, 0.0 if self.isotropic else psi_R

    def system(self, u: float, r: float, psi: float) -> tuple[np.ndarray, np.ndarray]:
        """A~, B~ at the design point."""
        A, B = jacobians(np.array([0.0, 0.0, psi, u, 0.0, r]), np.zeros(2), self.params)
        return augment(*discretise(A, B, self.h))

    def weight(self, u_R: float, r_R: float, psi_R: float) -> np.ndarray:
        """P (8, 8) for the reference (u_R m/s, r_R rad/s, psi_R rad); raises if kappa is outside the window."""
        key = self.design_point(u_R, r_R, psi_R)
        if key != self.P_key:
            self.P0 = self._solve(*key)
            self.P_key = key
        if self.isotropic:
            T = rotation(psi_R)
            return T.T @ self.P0 @ T
        return self.P0

    def _solve(self, u: float, r: float, psi: float) -> np.ndarray:
        At, Bt = self.system(u, r, psi)
        stale = (self.K0 is None or abs(u - self.K_point[0]) > self.refresh[0]
                 or abs(r - self.K_point[1]) > self.refresh[1])
        P = None if stale else lyapunov_terminal(At, Bt, self.K0, self.Qhat, self.R, self.kappa)
        self.lyapunov_count += 0 if stale else 1
        if P is None:
            self.K0 = lqr_gain(At, Bt, self.Qhat, self.R)
            self.K_point = (u, r)
            self.dare_count += 1
            P = lyapunov_terminal(At, Bt, self.K0, self.Qhat, self.R, self.kappa)
            self.lyapunov_count += 1
            if P is None:
                raise ValueError(
                    f"kappa = {self.kappa}: eq. 21 has no positive-definite solution at u_R = {u:.3g} m/s, "
                    f"r_R = {r:.3g} rad/s; it needs 1 < kappa < 1/rho(A+BK) = "
                    f"{kappa_limit(At, Bt, self.K0):.6g}: choose a smaller kappa"
                )
        return P

    def get_state(self) -> dict:
        return {"K0": self.K0, "K_point": self.K_point, "P_key": self.P_key, "P0": self.P0}

    def set_state(self, state: dict) -> None:
        self.K0, self.K_point, self.P_key, self.P0 = (
            state["K0"], tuple(state["K_point"]), tuple(state["P_key"]), state["P0"])


def _powers(At: np.ndarray, n: int) -> np.ndarray:
    """A^0 .. A^n stacked (n+1, 8, 8), by doubling (log2 n batched products)."""
    pw = np.empty((n + 1, N_XI, N_XI))
    pw[0] = np.eye(N_XI)
    have = 1  # pw[:have] filled
    last = At
    pw[1] = At
    have = 2
    while have <= n:
        take = min(have - 1, n + 1 - have)
        pw[have:have + take] = pw[1:1 + take] @ last
        have += take
        last = pw[have - 1]
    return pw


def _csc_pattern(mask: np.ndarray) -> tuple[sp.csc_matrix, tuple[np.ndarray, np.ndarray]]:
    """A CSC matrix with the sparsity `mask` (explicit zeros kept) and the dense indices in data order."""
    cols, rows = np.nonzero(mask.T)  # column-major order = CSC data order
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=mask.shape[1]))])
    mat = sp.csc_matrix((np.zeros(len(rows)), rows, indptr), shape=mask.shape)
    return mat, (rows, cols)


@dataclass
class QPResult:
    """One MPC solve: first increment dU0 (2,), status (0 = solved), text, times (s)."""

    du0: np.ndarray
    status: int
    status_text: str
    slack: np.ndarray
    build_time: float
    solve_time: float


class MPC:
    """The condensed QP of eq. 28, set up once in OSQP and updated each step."""

    def __init__(self, Np: int, Nc: int, Q, R, dtau_min, dtau_max, tau_min, tau_max,
                 chi_err_min, chi_err_max, slack_weight: float, osqp_settings: dict):
        self.Np, self.Nc = Np, Nc
        self.q_diag = np.concatenate([np.asarray(Q, float), np.zeros(N_U)])
        self.r_diag = np.tile(np.asarray(R, float), Nc)
        self.dtau_min, self.dtau_max = np.asarray(dtau_min, float), np.asarray(dtau_max, float)
        self.tau_min, self.tau_max = np.asarray(tau_min, float), np.asarray(tau_max, float)
        self.chi_min = np.tile(np.asarray(chi_err_min, float), Np)
        self.chi_max = np.tile(np.asarray(chi_err_max, float), Np)
        self.slack_weight = slack_weight
        nu, ns = N_U * Nc, N_X
        self.n_du, self.n_var = nu, nu + ns
        # Gamma's block pattern: block (i, j) = A^(i-j) B for i >= j (row block i = xi(k+i+1))
        i, j = np.meshgrid(np.arange(Np), np.arange(Nc), indexing="ij")
        self.g_idx, self.g_mask = np.maximum(i - j, 0), (i >= j)[:, :, None, None]
        # constraint matrix, dense copy with constant rows set once
        m = 2 * nu + 2 * N_X * Np + ns
        self.rows_state = slice(2 * nu, 2 * nu + 2 * N_X * Np)
        Ad = np.zeros((m, self.n_var))
        Ad[:nu, :nu] = np.eye(nu)
        self.cumsum = np.kron(np.tril(np.ones((Nc, Nc))), np.eye(N_U))
        Ad[nu:2 * nu, :nu] = self.cumsum
        E = np.tile(np.eye(N_X), (Np, 1))
        Ad[2 * nu:2 * nu + N_X * Np, nu:] = E
        Ad[2 * nu + N_X * Np:2 * nu + 2 * N_X * Np, nu:] = -E
        Ad[-ns:, nu:] = np.eye(ns)
        a_mask = Ad != 0
        g_rows = np.kron(np.tril(np.ones((Np, Nc), bool)), np.ones((N_X, N_U), bool))
        a_mask[2 * nu:2 * nu + N_X * Np, :nu] = g_rows
        a_mask[2 * nu + N_X * Np:2 * nu + 2 * N_X * Np, :nu] = g_rows
        self.A_dense = Ad
        self.A_csc, self.A_idx = _csc_pattern(a_mask)
        p_mask = np.zeros((self.n_var, self.n_var), bool)
        p_mask[:nu, :nu] = np.triu(np.ones((nu, nu), bool))
        p_mask[nu:, nu:] = np.eye(ns, dtype=bool)
        self.P_dense = np.zeros((self.n_var, self.n_var))
        self.P_dense[nu:, nu:] = 2.0 * slack_weight * np.eye(ns)
        self.P_csc, self.P_idx = _csc_pattern(p_mask)
        self.q = np.zeros(self.n_var)
        self.q[nu:] = slack_weight
        self.l, self.u = np.zeros(m), np.zeros(m)
        self.u[2 * nu:2 * nu + N_X * Np] = np.inf
        self.l[2 * nu + N_X * Np:2 * nu + 2 * N_X * Np] = -np.inf
        self.u[-ns:] = np.inf
        self.settings = dict(osqp_settings)
        self.solver = osqp.OSQP()
        self._setup_done = False
        self._pending_rho: float | None = None  # rho to restore before the next solve
        self.x_ws, self.y_ws = np.zeros(self.n_var), np.zeros(m)
        self.plan = np.zeros(nu)  # last solved dU sequence
        self.failures = 0  # consecutive failed solves
        self.last = {}  # H, q of the last build, for inspection

    def build(self, chi_err, tau_err_prev, Ad, Bd, P_terminal, tau_offset) -> None:
        """Fill H, q, A, l, u for xi = [chi_err (6), tau_err_prev (2)].

        Ad (6, 6), Bd (6, 2): the discrete error model; P_terminal (8, 8) or None (Method III);
        tau_offset (2,): applied input = tau_offset + tau_err (tau_R minus compensation).
        """
        Np, Nc, nu = self.Np, self.Nc, self.n_du
        At, Bt = augment(Ad, Bd)
        pw = _powers(At, Np)
        xi = np.concatenate([chi_err, tau_err_prev])
        X0 = (pw[1:] @ xi).reshape(-1)  # Omega xi, (8 Np,)
        AB = pw[:Np] @ Bt  # A^n B, (Np, 8, 2)
        G4 = AB[self.g_idx] * self.g_mask  # (Np, Nc, 8, 2)
        Gamma = G4.transpose(0, 2, 1, 3).reshape(N_XI * Np, nu)
        QG = self.q_diag[:, None] * Gamma.reshape(Np, N_XI, nu)  # Qbar Gamma, block rows
        if P_terminal is not None:
            QG[-1] = P_terminal @ Gamma[-N_XI:]
        QG = QG.reshape(N_XI * Np, nu)
        H = 2.0 * (np.diag(self.r_diag) + Gamma.T @ QG)
        qd = 2.0 * (QG.T @ X0)  # Qbar symmetric: (Qbar Gamma)^T X0 = Gamma^T Qbar Omega xi
        self.P_dense[:nu, :nu] = H
        self.q[:nu] = qd
        Gx = G4[:, :, :N_X, :].transpose(0, 2, 1, 3).reshape(N_X * Np, nu)
        X0x = X0.reshape(Np, N_XI)[:, :N_X].reshape(-1)
        ns = N_X * Np
        self.A_dense[2 * nu:2 * nu + ns, :nu] = Gx
        self.A_dense[2 * nu + ns:2 * nu + 2 * ns, :nu] = Gx
        # bounds: dtau box; applied input band, widened to what the box can reach
        steps = np.arange(1, Nc + 1)[:, None]
        lo = (self.tau_min - tau_offset - tau_err_prev)[None, :]
        hi = (self.tau_max - tau_offset - tau_err_prev)[None, :]
        reach_lo, reach_hi = steps * self.dtau_min, steps * self.dtau_max
        self.l[:nu], self.u[:nu] = np.tile(self.dtau_min, Nc), np.tile(self.dtau_max, Nc)
        self.l[nu:2 * nu] = np.minimum(lo, reach_hi).reshape(-1)
        self.u[nu:2 * nu] = np.maximum(hi, reach_lo).reshape(-1)
        self.l[2 * nu:2 * nu + ns] = self.chi_min - X0x
        self.u[2 * nu + ns:2 * nu + 2 * ns] = self.chi_max - X0x
        self.last = {"H": H, "q": qd, "Gamma": Gamma, "X0": X0}

    def solve(self, chi_err, tau_err_prev, Ad, Bd, P_terminal, tau_offset) -> QPResult:
        """Build and solve; on an OSQP failure fall back to the last plan's next increment."""
        t0 = time.perf_counter()
        self.build(chi_err, tau_err_prev, Ad, Bd, P_terminal, tau_offset)
        Px = self.P_dense[self.P_idx]
        Ax = self.A_dense[self.A_idx]
        t1 = time.perf_counter()
        # OSQP rescales its data when P, A change and the cost scaling depends on q: q is set
        # to zero before every matrix update (and at setup), then q, l, u are set under the
        # new scaling, so the solver state is a function of this step's data, the warm start
        # and rho only (what get_state stores): a restored controller is bit-identical.
        if not self._setup_done:
            self.P_csc.data[:] = Px
            self.A_csc.data[:] = Ax
            self.solver.setup(self.P_csc, np.zeros(self.n_var), self.A_csc, self.l, self.u, **self.settings)
            self._setup_done = True
        else:
            self.solver.update(q=np.zeros(self.n_var))
            self.solver.update(Px=Px, Ax=Ax)
        self.solver.update(q=self.q, l=self.l, u=self.u)
        if self._pending_rho is not None:
            self.solver.update_settings(rho=self._pending_rho)
            self._pending_rho = None
        self.solver.warm_start(x=self.x_ws, y=self.y_ws)
        res = self.solver.solve(raise_error=False)
        t2 = time.perf_counter()
        ok = res.info.status_val in (OSQP_STATUS_SOLVED, OSQP_STATUS_SOLVED_INACCURATE) and np.all(np.isfinite(res.x))
        if ok:
            self.x_ws, self.y_ws = np.array(res.x), np.array(res.y)
            self.plan = self.x_ws[:self.n_du].copy()
            self.failures = 0
            du0, slack = self.plan[:N_U].copy(), self.x_ws[self.n_du:].copy()
        else:
            self.failures += 1
            k = self.failures
            du0 = self.plan[N_U * k:N_U * (k + 1)].copy() if k < self.Nc else np.zeros(N_U)
            du0 = np.clip(du0, np.maximum(self.dtau_min, self.l[self.n_du:self.n_du + N_U]),
                          np.minimum(self.dtau_max, self.u[self.n_du:self.n_du + N_U]))
            slack = np.full(N_X, np.nan)
        status = 0 if res.info.status_val == OSQP_STATUS_SOLVED else int(res.info.status_val)
        return QPResult(du0, status, str(res.info.status), slack, t1 - t0, t2 - t1)

    def get_state(self) -> dict:
        # OSQP keeps rho between solves (adaptive rho); it is part of the solver state.
        rho = self.solver._solver.get_settings().rho if self._setup_done else None
        return {"x_ws": self.x_ws.copy(), "y_ws": self.y_ws.copy(), "plan": self.plan.copy(),
                "failures": self.failures, "rho": rho}

    def set_state(self, state: dict) -> None:
        self.x_ws, self.y_ws = state["x_ws"].copy(), state["y_ws"].copy()
        self.plan, self.failures = state["plan"].copy(), int(state["failures"])
        self._pending_rho = state["rho"]
