"""Quasi-infinite-horizon MPC of eq. 15-28: prediction model, condensed QP, OSQP.

Prediction model. Euler discretisation (eq. 15) A_k = I + A h, B_k = B h of the error
system at the reference point, augmented (eq. 18-19) to xi = [chi_err (6), tau_err_prev (2)]
with the input increment dtau as the decision variable; A_k, B_k are held over the
horizon (eq. 20). Condensed (eq. 25): X = Omega xi + Gamma dU, built without Python loops
over the horizon (A~^n [A~ xi, B~] by Np - 1 products of 8 x 8 by 8 x 3, Gamma by fancy indexing of A^n B).

Cost (eq. 24/26): sum_{i=1}^{Np-1} |chi_err(k+i)|_Q^2 + |xi(k+Np)|_P^2 + sum |dtau|_R^2,
H = 2 (Rbar + Gamma^T Qbar Gamma), q = 2 Gamma^T Qbar Omega xi; P is the terminal weight of
the augmented state (module `terminal`), or Qhat = diag(Q, 0) without it (Method III).

Constraints (eq. 27/28, docs/design.md reading): the dtau box; the applied input
tau_R + tau_err - compensation within [tau_min, tau_max] at every control step (widened to
what the dtau box can reach, so that a jump of tau_R cannot make the QP infeasible); the
state-error bounds soft: chi_min - s <= chi_err(k+i) <= chi_max + s for i = 1..Np, s >= 0 (6),
penalised by w (s^T s + 1^T s).

Solving. Two OSQP problems are set up once, each with a fixed sparsity pattern, and
updated (values + explicit warm start) every step: the input-only QP (dtau box and input
band, 2 Nc variables) and the full QP with the soft state bounds and slacks. The input-only
QP is a relaxation of the full one; when its minimiser keeps every predicted state error
within bounds it is, with s = 0, the full QP's minimiser too, so the full QP is solved only
when the state bounds bind, warm started from the relaxation's primal and dual (with the
multipliers of s >= 0 at s = 0). The solution's increments are clipped into the box (ADMM
meets bounds to its tolerance only); a failed solve applies the last plan's next increment. OSQP settings: `MPCSettings.osqp_settings`; the full QP is
Ruiz-equilibrated (`equilibrate`, `osqp_scaling` iterations), the input-only QP, whose
constraint matrix is the constant 0/1 matrix [I; cumulative sum], only cost-scaled.
"""
from __future__ import annotations

import signal
import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

N_X, N_U, N_XI = 6, 2, 8
_EYE_X, _EYE_XI = np.eye(N_X), np.eye(N_XI)  # copied, not rebuilt, in the hot path

OSQP_SOLVED = 1
OSQP_SOLVED_INACCURATE = 2
OSQP_SIGINT = int(osqp.SolverStatus.OSQP_SIGINT)  # a solve stopped by SIGINT
OSQP_INFTY = osqp.constant("OSQP_INFTY")  # bounds beyond it are infinite
BOUND_TOL = 1e-6  # predicted state error may exceed a bound by this before the full QP is solved
QP_TIME_LIMIT = 1.0  # s, OSQP's time_limit for one QP solve: a safety stop (the fallback increment applies), far
#                      above any solve of the shipped scenarios (~1 ms)


@dataclass(frozen=True)
class MPCSettings:
    """The MPC's settings: the ControllerConfig fields of the same names (horizons Np, Nc; weights Q (6), R (2);
    the input box and band dtau_min/max, tau_min/max (2, N and N.m); the soft state-error bounds
    chi_err_min/max (6); the slack penalty; OSQP's tolerance, iteration limit and the Ruiz iterations)."""

    Np: int
    Nc: int
    Q: tuple
    R: tuple
    dtau_min: tuple
    dtau_max: tuple
    tau_min: tuple
    tau_max: tuple
    chi_err_min: tuple
    chi_err_max: tuple
    slack_weight: float
    osqp_eps: float
    osqp_max_iter: int
    osqp_scaling: int

    def osqp_settings(self) -> dict:
        """OSQP settings. The adaptive-rho interval is fixed (OSQP's default 0 times it by the
        setup time, which is not reproducible); OSQP's own scaling is replaced by `osqp_scaling`
        Ruiz iterations done in `equilibrate` (OSQP's depends on past data). time_limit
        (QP_TIME_LIMIT) only stops a solve that would hold the sample up."""
        return dict(eps_abs=self.osqp_eps, eps_rel=self.osqp_eps, max_iter=self.osqp_max_iter,
                    polishing=False, check_termination=10, adaptive_rho=True, adaptive_rho_interval=25,
                    warm_starting=True, verbose=False, time_limit=QP_TIME_LIMIT)


def discretise(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Euler discretisation eq. 15: (I + A h (6, 6), B h (6, 2)) for the sample time h (s)."""
    return _EYE_X + A * h, B * h


def augment(Ad: np.ndarray, Bd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Incremental system of eq. 18: A~ (8, 8), B~ (8, 2)."""
    At = _EYE_XI.copy()
    At[:N_X, :N_X] = Ad
    At[:N_X, N_X:] = Bd
    Bt = np.zeros((N_XI, N_U))
    Bt[:N_X] = Bd
    Bt[N_X], Bt[N_X + 1] = (1.0, 0.0), (0.0, 1.0)
    return At, Bt


def _csc_pattern(mask: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """A CSC matrix with the sparsity `mask` (explicit zeros kept) and the flat dense indices in data order."""
    cols, rows = np.nonzero(mask.T)  # column-major order = CSC data order
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=mask.shape[1]))])
    return sp.csc_matrix((np.zeros(len(rows)), rows, indptr), shape=mask.shape), rows * mask.shape[1] + cols


def equilibrate(P: np.ndarray, A: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Ruiz equilibration of the KKT matrix [[P, A^T], [A, 0]].

    Returns D (n,), E (m,): the QP is solved in x = D x~ with P~ = D P D, q~ = D q,
    A~ = E A D, l~ = E l, u~ = E u (OSQP's cost scaling c is applied after, in
    `_Problem.solve`). This is OSQP's own scaling (norms limited to [1e-4, 1e4]) done here
    because OSQP's, when matrices are updated, depends on the previous data: with it a
    restored controller would differ in the last bits.
    """
    D, E = np.ones(P.shape[0]), np.ones(A.shape[0])
    absP, absA = np.abs(P), np.abs(A)
    Ps, As = np.empty_like(absP), np.empty_like(absA)
    for _ in range(iterations):
        np.multiply(absP, D, out=Ps)
        Ps *= D[:, None]
        np.multiply(absA, D, out=As)
        As *= E[:, None]
        D /= np.sqrt(np.minimum(np.maximum(np.maximum(Ps.max(axis=0), As.max(axis=0)), 1e-4), 1e4))
        E /= np.sqrt(np.minimum(np.maximum(As.max(axis=1), 1e-4), 1e4))
    return D, E


class _Problem:
    """One OSQP problem with a fixed sparsity pattern, updated and warm started explicitly.

    OSQP's internal scaling is off (see `equilibrate`): the solver state before a solve is
    a function of this step's data, the warm start (x, y) and rho only, which is what
    get_state stores, so restores are bit-exact.
    """

    def __init__(self, p_mask: np.ndarray, a_mask: np.ndarray, settings: dict, scaling: int,
                 row_map: np.ndarray | None = None):
        """scaling: Ruiz iterations; 0 = cost scaling only, and then A must stay constant.

        row_map (m,): rows of A that are copies of one another share an index; equilibration
        runs on one row of each (their scaling is the same) and is mapped back.
        """
        self.P_csc, self.P_idx = _csc_pattern(p_mask)
        self.A_csc, self.A_idx = _csc_pattern(a_mask)
        self.n, self.m = a_mask.shape[1], a_mask.shape[0]
        self.settings = {**settings, "scaling": 0}
        self.scaling = scaling
        rows = np.arange(a_mask.shape[0]) if row_map is None else np.asarray(row_map)
        self.unique_rows, self.row_map = np.unique(rows, return_index=True)[1], np.unique(rows, return_inverse=True)[1]
        self.solver = osqp.OSQP()
        self.ext = None  # the compiled solver (osqp.OSQP()._solver) once set up
        self.ready = False
        self.x, self.y = np.zeros(self.n), np.zeros(self.m)
        self.pending_rho: float | None = None

    def solve(self, P, q, A, l, u):
        """Solve min 1/2 x^T P x + q^T x, l <= A x <= u (P symmetric dense, A dense) warm started from the last x, y."""
        if self.scaling:
            D, E = equilibrate(P, A[self.unique_rows], self.scaling)
            E = E[self.row_map]
            P = P * D[:, None] * D[None, :]
            q, l, u = D * q, E * l, E * u
        # OSQP's cost scaling; sum / n is np.mean's value at a fraction of its call overhead
        c = 1.0 / min(max(np.abs(P).max(axis=0).sum() / self.n, np.abs(q).max(), 1e-4), 1e4)
        Px, qs = P.take(self.P_idx), c * q
        Px *= c
        l, u = np.maximum(l, -OSQP_INFTY), np.minimum(u, OSQP_INFTY)
        if not self.ready:
            self.P_csc.data[:] = Px
            self.A_csc.data[:] = (A * E[:, None] * D[None, :] if self.scaling else A).take(self.A_idx)
            self.solver.setup(self.P_csc, qs, self.A_csc, l, u, **self.settings)
            self.ext = self.solver._solver
            self.ready = True
        else:  # the extension's own update and solve: the Python wrapper adds ~2x their cost here
            self.ext.update_data_vec(q=qs, l=l, u=u)
            Ax = (A * E[:, None] * D[None, :]).take(self.A_idx) if self.scaling else None
            self.ext.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)
        if self.pending_rho is not None:
            self.ext.update_rho(self.pending_rho)
            self.pending_rho = None
        while True:
            if self.scaling:
                self.ext.warm_start(self.x / D, c * self.y / E)
            else:
                self.ext.warm_start(self.x, c * self.y)
            self.ext.solve()
            if self.ext.info.status_val != OSQP_SIGINT:
                break
            # OSQP's own SIGINT handler, installed during a solve, took a Ctrl-C meant for the
            # host (which then never stopped): deliver it again, then solve this sample again
            signal.raise_signal(signal.SIGINT)
        info = self.ext.info
        x = np.array(self.ext.solution.x)
        ok = info.status_val in (OSQP_SOLVED, OSQP_SOLVED_INACCURATE) and bool(np.isfinite(x).all())
        if ok:
            y = np.array(self.ext.solution.y)
            self.x, self.y = (D * x, E * y / c) if self.scaling else (x, y / c)
        return ok, info

    def get_state(self) -> dict:
        # OSQP keeps rho between solves (adaptive rho): it is part of the solver state
        rho = self.ext.get_settings().rho if self.ready else self.pending_rho
        return {"x": self.x.copy(), "y": self.y.copy(), "rho": rho}

    def set_state(self, state: dict) -> None:
        self.x, self.y, self.pending_rho = state["x"].copy(), state["y"].copy(), state["rho"]


@dataclass
class QPResult:
    """One MPC solve: first increment du0 (2,), status (0 = solved), text, slack (6,), times (s)."""

    du0: np.ndarray
    status: int
    status_text: str
    slack: np.ndarray
    state_bounds_active: bool
    build_time: float
    solve_time: float


class MPC:
    """The condensed QP of eq. 28 over Np predictions and Nc increments (see module docstring)."""

    def __init__(self, settings: MPCSettings):
        s = settings
        Np, Nc, osqp_settings = s.Np, s.Nc, s.osqp_settings()
        self.Np, self.Nc = Np, Nc
        self.q_diag = np.concatenate([np.asarray(s.Q, float), np.zeros(N_U)])
        self.R_bar = np.diag(np.tile(np.asarray(s.R, float), Nc))
        self.dtau_min, self.dtau_max = np.asarray(s.dtau_min, float), np.asarray(s.dtau_max, float)
        self.tau_min, self.tau_max = np.asarray(s.tau_min, float), np.asarray(s.tau_max, float)
        self.chi_min = np.tile(np.asarray(s.chi_err_min, float), Np)
        self.chi_max = np.tile(np.asarray(s.chi_err_max, float), Np)
        self.chi_lo, self.chi_hi = self.chi_min - BOUND_TOL, self.chi_max + BOUND_TOL  # beyond them: full QP
        self.slack_weight = s.slack_weight
        nu, ns, nb = N_U * Nc, N_X, N_X * Np
        self.n_du = nu
        # Gamma[(i, a), (j, b)] = (A^(i-j) B)[a, b] for i >= j, else 0: one gather from the
        # flattened stack A^n B (Np, 8, 2) with a zero appended (index Np * 16)
        i, a, j, b = np.meshgrid(np.arange(Np), np.arange(N_XI), np.arange(Nc), np.arange(N_U), indexing="ij")
        flat = ((i - j) * N_XI + a) * N_U + b
        self.gamma_index = np.where(i >= j, flat, Np * N_XI * N_U).reshape(N_XI * Np, nu)
        self.gamma_flat = np.zeros(Np * N_XI * N_U + 1)  # A^n B flattened, the zero appended
        self.At, self.seq = _EYE_XI.copy(), np.empty((Np, N_XI, 1 + N_U))  # work arrays of `build`
        self.seq[0, N_X:, 1:] = np.eye(N_U)
        self.chi_rows = (np.arange(Np)[:, None] * N_XI + np.arange(N_X)).reshape(-1)  # rows of chi_err in X
        self.q_col = np.tile(self.q_diag, Np)[:, None]
        self.R2 = 2.0 * self.R_bar
        reach = np.arange(1, Nc + 1)[:, None]  # what the box reaches after j + 1 increments
        self.reach_lo, self.reach_hi = reach * self.dtau_min, reach * self.dtau_max
        self.box_l, self.box_u = np.tile(self.dtau_min, Nc), np.tile(self.dtau_max, Nc)
        cumsum = np.kron(np.tril(np.ones((Nc, Nc))), np.eye(N_U))
        triu = np.triu(np.ones((nu, nu), bool))
        # input-only QP: x = dU; rows: dtau box, applied-input band
        self.A_in = np.vstack([np.eye(nu), cumsum])
        self.P_in, self.q_in = np.zeros((nu, nu)), np.zeros(nu)
        self.qp_in = _Problem(triu, self.A_in != 0, osqp_settings, 0)  # A_in is a constant 0/1 matrix: cost scaling only
        self.l_in, self.u_in = np.concatenate([self.box_l, np.zeros(nu)]), np.concatenate([self.box_u, np.zeros(nu)])
        # full QP: x = [dU, s]; rows: box, band, lower state bounds, upper state bounds, s >= 0
        E = np.tile(np.eye(N_X), (Np, 1))
        A = np.zeros((2 * nu + 2 * nb + ns, nu + ns))
        A[:2 * nu, :nu] = self.A_in
        A[2 * nu:2 * nu + nb, nu:] = E
        A[2 * nu + nb:2 * nu + 2 * nb, nu:] = -E
        A[-ns:, nu:] = np.eye(ns)
        a_mask = A != 0
        g_pattern = np.kron(np.tril(np.ones((Np, Nc), bool)), np.ones((N_X, N_U), bool))
        a_mask[2 * nu:2 * nu + nb, :nu] = g_pattern
        a_mask[2 * nu + nb:2 * nu + 2 * nb, :nu] = g_pattern
        self.A_full = A
        self.rows_lo, self.rows_hi = slice(2 * nu, 2 * nu + nb), slice(2 * nu + nb, 2 * nu + 2 * nb)
        self.P_full = np.zeros((nu + ns, nu + ns))
        self.P_full[nu:, nu:] = 2.0 * s.slack_weight * np.eye(ns)
        p_mask = np.zeros((nu + ns, nu + ns), bool)
        p_mask[:nu, :nu] = triu
        p_mask[nu:, nu:] = np.eye(ns, dtype=bool)
        row_map = np.arange(A.shape[0])
        row_map[self.rows_hi] = row_map[self.rows_lo]  # the upper state-bound rows repeat the lower ones (up to sign)
        self.qp_full = _Problem(p_mask, a_mask, osqp_settings, s.osqp_scaling, row_map)
        self.q_full = np.concatenate([np.zeros(nu), np.full(ns, s.slack_weight)])
        m = A.shape[0]
        self.l_full, self.u_full = np.full(m, -np.inf), np.full(m, np.inf)
        self.l_full[-ns:] = 0.0
        self.plan = np.zeros(nu)  # last solved dU sequence
        self.failures = 0  # consecutive failed solves
        self.last: dict = {}  # the last build: H, q, Gamma, X0, P_terminal and its inputs

    def build(self, chi_err, tau_err_prev, Ad, Bd, P_terminal, tau_offset, drift=None) -> None:
        """H, q, the state-bound rows and the input bounds for xi = [chi_err (6), tau_err_prev (2)].

        Ad (6, 6), Bd (6, 2): the discrete error model; P_terminal (8, 8) or None (Method III);
        tau_offset (2,), or (Nc, 2) one per control step: applied input = tau_offset + tau_err
        (tau_R minus the compensation); drift (Np, 6) or None (zero): a known term of the error
        model, chi_err(k+i+1) = Ad chi_err(k+i) + Bd tau_err(k+i) + drift[i] (a forecast disturbance).
        """
        Np, nu = self.Np, self.n_du
        At = self.At  # A~ of eq. 18 updated in place (`augment`); its last two rows stay [0 I]
        At[:N_X, :N_X], At[:N_X, N_X:] = Ad, Bd
        seq = self.seq  # seq[n] = A~^n [A~ xi, B~] (Np, 8, 3): 8 x 8 products beat matrix powers here
        seq[0, :N_X, 0], seq[0, N_X:, 0] = chi_err, tau_err_prev
        seq[0, :, 0] = np.dot(At, seq[0, :, 0])
        seq[0, :N_X, 1:] = Bd  # B~ = [Bd; I], the I set once
        if drift is not None:  # the free response X0 carries it: x(n+1) = A~ x(n) + [drift[n]; 0]
            seq[0, :N_X, 0] += drift[0]
        for n in range(1, Np):  # np.dot: half the call overhead of matmul at this size
            np.dot(At, seq[n - 1], out=seq[n])
            if drift is not None:
                seq[n, :N_X, 0] += drift[n]
        X0 = seq[:, :, 0].reshape(-1)  # Omega xi (+ the drift's response) (8 Np,)
        self.gamma_flat[:-1].reshape(Np, N_XI, N_U)[:] = seq[:, :, 1:]
        Gamma = self.gamma_flat.take(self.gamma_index)  # (8 Np, 2 Nc)
        QG = self.q_col * Gamma  # Qbar Gamma
        if P_terminal is not None:
            np.dot(P_terminal, Gamma[-N_XI:], out=QG[-N_XI:])
        H = np.dot(Gamma.T, QG)
        H *= 2.0
        H += self.R2
        q = np.dot(QG.T, X0)  # Qbar symmetric: (Qbar Gamma)^T Omega xi
        q *= 2.0
        self.P_in, self.q_in, self.X0, self.Gamma = H, q, X0, Gamma
        lo = self.tau_min - tau_offset - tau_err_prev
        hi = self.tau_max - tau_offset - tau_err_prev
        np.minimum(lo, self.reach_hi, out=self.l_in[nu:].reshape(self.Nc, N_U))
        np.maximum(hi, self.reach_lo, out=self.u_in[nu:].reshape(self.Nc, N_U))
        self.last = {"H": H, "q": q, "Gamma": Gamma, "X0": X0, "P_terminal": P_terminal,
                     "inputs": (chi_err, tau_err_prev, Ad, Bd, P_terminal, tau_offset, drift)}

    def _state_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Predicted state errors as Gx dU + X0x: Gx (6 Np, 2 Nc), X0x (6 Np,)."""
        return self.Gamma[self.chi_rows], self.X0[self.chi_rows]

    def _solve_full(self, warm_from_relaxation: bool = True):
        """Solve the QP with the soft state bounds, warm started from the input-only QP's primal and dual."""
        nu = self.n_du
        if warm_from_relaxation:
            self.qp_full.x[:nu], self.qp_full.x[nu:] = self.qp_in.x, 0.0
            self.qp_full.y[:2 * nu], self.qp_full.y[2 * nu:] = self.qp_in.y, 0.0
            self.qp_full.y[-N_X:] = -self.slack_weight  # multiplier of s >= 0 at s = 0 (P s + q + y = 0)
        self.Gx, self.X0x = self._state_rows()
        self.P_full[:nu, :nu] = self.P_in
        self.q_full[:nu] = self.q_in
        self.A_full[self.rows_lo, :nu] = self.Gx
        self.A_full[self.rows_hi, :nu] = self.Gx
        self.l_full[:2 * nu], self.u_full[:2 * nu] = self.l_in, self.u_in
        self.l_full[self.rows_lo] = self.chi_min - self.X0x
        self.u_full[self.rows_hi] = self.chi_max - self.X0x
        return self.qp_full.solve(self.P_full, self.q_full, self.A_full, self.l_full, self.u_full)

    def solve(self, chi_err, tau_err_prev, Ad, Bd, P_terminal, tau_offset, drift=None) -> QPResult:
        """Build (the arguments of `build`) and solve; after an OSQP failure apply the last plan's next
        increment (else zero)."""
        t0 = time.perf_counter()
        self.build(chi_err, tau_err_prev, Ad, Bd, P_terminal, tau_offset, drift)
        t1 = time.perf_counter()
        nu = self.n_du
        ok, info = self.qp_in.solve(self.P_in, self.q_in, self.A_in, self.l_in, self.u_in)
        bounds_active = False
        slack = np.zeros(N_X)
        if ok:
            chi_pred = (np.dot(self.Gamma, self.qp_in.x) + self.X0)[self.chi_rows]
            bounds_active = bool(((chi_pred > self.chi_hi) | (chi_pred < self.chi_lo)).any())
            plan = self.qp_in.x
        if not ok or bounds_active:
            ok, info = self._solve_full(warm_from_relaxation=ok)
            plan, slack = self.qp_full.x[:nu], self.qp_full.x[nu:]
        t2 = time.perf_counter()
        if ok:  # ADMM meets bounds to its tolerance: the increments are clipped into the box exactly
            self.plan, self.failures = np.minimum(np.maximum(plan, self.box_l), self.box_u), 0  # = np.clip, faster
            du0 = self.plan[:N_U].copy()
        else:
            self.failures += 1
            k = self.failures
            du0 = self.plan[N_U * k:N_U * (k + 1)].copy() if k < self.Nc else np.zeros(N_U)
            du0 = np.clip(du0, np.maximum(self.dtau_min, self.l_in[nu:nu + N_U]),
                          np.minimum(self.dtau_max, self.u_in[nu:nu + N_U]))
            slack = np.full(N_X, np.nan)
        status = 0 if info.status_val == OSQP_SOLVED else int(info.status_val)
        return QPResult(du0, status, str(info.status), slack, bounds_active, t1 - t0, t2 - t1)

    def get_state(self) -> dict:
        return {"qp_in": self.qp_in.get_state(), "qp_full": self.qp_full.get_state(),
                "plan": self.plan.copy(), "failures": self.failures}

    def set_state(self, state: dict) -> None:
        self.qp_in.set_state(state["qp_in"])
        self.qp_full.set_state(state["qp_full"])
        self.plan, self.failures = state["plan"].copy(), int(state["failures"])
