"""One controller step over Case II (figure 1) and the same QP through CVXPY (figure 2).

Case II (sine x_R = 0.5 t, y_R = 10 sin(0.1 x_R) + 2, the paper's disturbances, 150 s at
0.1 s, `proposed` preset) is run once in closed loop with a scipy stand-in plant, and the
measured states are recorded. They are then replayed into fresh controllers REPEAT times;
the work of a step is identical in every replay, so each step's time is the minimum over
the replays (this filters the load of other processes). Median, p95 and max are over the
1500 steps.

Figure 1: the step (value) against the straightforward terminal design, a scipy DARE and
`solve_discrete_lyapunov` at every step with the rest unchanged (baseline), and the split
of our step into linearisation + terminal cost, QP build and OSQP (update + solve), each
against our whole step (ratio = share of the step).
Figure 2: the full QP of every step (eq. 28 with soft state bounds and slacks) written as a
CVXPY user would, with Parameters (DPP) and the OSQP backend at the same tolerances, warm
started (baseline: median per step of parameter update + solve), against ours: (a) the
build and solve as the controller does it (the input-only relaxation, which has the same
minimiser when the state bounds do not bind, else the full QP) and (b) the build and the
full QP forced. Ratio = ours / CVXPY.
"""
from __future__ import annotations

import time

import cvxpy as cp
import numpy as np
import scipy.linalg as sla
from scipy.integrate import solve_ivp

from benchmarks.common import Figure, percentiles_us
from controller import trajectory
from controller.tracking import TrackingController, preset
from controller.vessel import dynamics

H = 0.1
STEPS = 1500
REPEAT = 5
CVXPY_STEPS = 300
CHI0 = np.array([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def _disturbance(t):
    s = np.sin(0.2 * t)
    return np.array([5 + 5 * s, 1 + s, 5 + 5 * s])


def _case2():
    return trajectory.sine(0.5, 10.0, 0.1, 2.0), preset("proposed")


def record_case2() -> list[np.ndarray]:
    """Measured states of the Case II closed loop, one per sample."""
    traj, cfg = _case2()
    ctrl = TrackingController(traj, cfg, CHI0)
    chi, states = CHI0.copy(), []
    for k in range(STEPS):
        states.append(chi)
        tau = ctrl.step(k * H, chi).tau
        chi = solve_ivp(lambda s, x: dynamics(x, tau, cfg.params, _disturbance(s)), (k * H, k * H + H), chi,
                        rtol=1e-8, atol=1e-9).y[:, -1]
    return states


def _naive_terminal(ctrl: TrackingController):
    """Replace the cached terminal design by a DARE and scipy's Lyapunov solver at every step."""
    tc = ctrl.terminal

    def weight(u_R, r_R, psi_R):
        u, r, _ = tc.design_point(u_R, r_R, psi_R)
        At, Bt = tc.system(u, r, psi_R)
        X = sla.solve_discrete_are(At, Bt, tc.Qhat, tc.R)
        K = -np.linalg.solve(tc.R + Bt.T @ X @ Bt, Bt.T @ X @ At)
        AK = At + Bt @ K
        return sla.solve_discrete_lyapunov(tc.kappa * AK.T, tc.Qhat + K.T @ tc.R @ K)

    tc.weight = weight


def replay(states, naive: bool = False) -> np.ndarray:
    """Per-step times (STEPS, 4): linearisation+terminal, QP build, OSQP, total (s); min over REPEAT replays."""
    traj, cfg = _case2()
    keys = ("linearisation_terminal", "qp_build", "qp_solve")
    best = np.full((len(states), 4), np.inf)
    for _ in range(REPEAT):
        ctrl = TrackingController(traj, cfg, states[0])
        if naive:
            _naive_terminal(ctrl)
        for k, chi in enumerate(states):
            start = time.perf_counter()
            out = ctrl.step(k * H, chi)
            total = time.perf_counter() - start
            best[k] = np.minimum(best[k], [out.timing[key] for key in keys] + [total])
    return best


class CvxpyQP:
    """The full QP of `controller.mpc.MPC` in CVXPY with Parameters (DPP), solved by OSQP."""

    def __init__(self, mpc, eps: float, max_iter: int):
        nu, nb = mpc.n_du, 6 * mpc.Np
        self.mpc = mpc
        self.dU, self.s = cp.Variable(nu), cp.Variable(6, nonneg=True)
        self.Gw, self.xw = cp.Parameter((8 * mpc.Np, nu)), cp.Parameter(8 * mpc.Np)  # weighted prediction
        self.Gx, self.X0x = cp.Parameter((nb, nu)), cp.Parameter(nb)
        self.band_l, self.band_u = cp.Parameter(nu), cp.Parameter(nu)
        w = mpc.slack_weight
        r_sqrt = np.sqrt(np.diag(mpc.R_bar))
        cost = (cp.sum_squares(self.Gw @ self.dU + self.xw) + cp.sum_squares(cp.multiply(r_sqrt, self.dU))
                + w * (cp.sum_squares(self.s) + cp.sum(self.s)))
        chi = self.Gx @ self.dU + self.X0x
        s_tiled = cp.hstack([self.s] * mpc.Np)
        cons = [self.dU >= mpc.box_l, self.dU <= mpc.box_u,
                mpc.A_in[nu:] @ self.dU >= self.band_l, mpc.A_in[nu:] @ self.dU <= self.band_u,
                chi >= mpc.chi_min - s_tiled, chi <= mpc.chi_max + s_tiled]
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        self.eps, self.max_iter = eps, max_iter

    def solve(self, weighting: np.ndarray) -> np.ndarray:
        """Set the parameters from the MPC's last build and solve; weighting (8 Np, 8 Np) = Qbar^(1/2)."""
        m = self.mpc
        self.Gw.value = weighting @ m.last["Gamma"]
        self.xw.value = weighting @ m.last["X0"]
        self.Gx.value, self.X0x.value = m.Gx, m.X0x
        self.band_l.value, self.band_u.value = m.l_in[m.n_du:], m.u_in[m.n_du:]
        self.problem.solve(solver=cp.OSQP, warm_start=True, eps_abs=self.eps, eps_rel=self.eps,
                           polishing=False, max_iter=self.max_iter)
        return self.dU.value


def _qbar_sqrt(mpc, P_terminal) -> np.ndarray:
    """Qbar^(1/2) as a (8 Np, 8 Np) matrix: sqrt(Qhat) blocks, the last block a Cholesky factor of P."""
    n = 8 * mpc.Np
    W = np.diag(np.sqrt(np.tile(mpc.q_diag, mpc.Np)))
    W[n - 8:, n - 8:] = np.linalg.cholesky(P_terminal).T
    return W


def cvxpy_figures(states, as_controller: np.ndarray) -> list[Figure]:
    """as_controller: our build + OSQP time of each step (s), from `replay`."""
    traj, cfg = _case2()
    forced = TrackingController(traj, cfg, states[0])
    qp = CvxpyQP(forced.mpc, cfg.osqp_eps, cfg.osqp_max_iter)
    full, theirs, diffs = [], [], []
    for k, chi in enumerate(states[:CVXPY_STEPS]):
        forced.step(k * H, chi)
        m = forced.mpc
        start = time.perf_counter()
        m.build(*m.last["inputs"])
        ok, _ = m._solve_full()
        full.append(time.perf_counter() - start)
        W = _qbar_sqrt(m, m.last["P_terminal"])
        start = time.perf_counter()
        dU = qp.solve(W)
        theirs.append(time.perf_counter() - start)
        if ok and dU is not None:
            diffs.append(np.abs(dU - m.qp_full.x[:m.n_du]).max())
    theirs_med = float(np.median(theirs)) * 1e6
    baseline = "CVXPY (DPP Parameters, OSQP backend, same eps, warm start), full QP"
    note = (f"median over {CVXPY_STEPS} Case II steps; max |dU ours - dU cvxpy| = {max(diffs):.2g} N")
    return [
        Figure("QP per step as the controller solves it (build + OSQP) vs CVXPY",
               float(np.median(as_controller[:CVXPY_STEPS])) * 1e6,
               "us", baseline, theirs_med, "ratio <= 0.1", "same minimiser (input-only relaxation when the state "
               f"bounds do not bind), ours per-step min over {REPEAT} replays; " + note),
        Figure("full QP per step, forced (build + OSQP) vs CVXPY", float(np.median(full)) * 1e6, "us", baseline,
               theirs_med, "ratio <= 0.1", note),
    ]


def run() -> list[Figure]:
    states = record_case2()
    ours = replay(states)
    naive = replay(states, naive=True)
    total = percentiles_us(ours[:, 3])
    naive_total = percentiles_us(naive[:, 3])
    how = f"Case II, {STEPS} steps, per-step min over {REPEAT} replays"
    figures = [
        Figure(f"controller step {stat}", total[stat], "us",
               "same step with a DARE + scipy Lyapunov solve every step", naive_total[stat],
               "< 500 us (stretch 300 us)" if stat == "median" else "", how)
        for stat in ("median", "p95", "max")
    ]
    for i, part in enumerate(("linearisation + terminal cost", "QP build", "OSQP update + solve")):
        figures.append(Figure(f"step split: {part} (median)", float(np.median(ours[:, i])) * 1e6, "us",
                              "whole step (median)", total["median"], "", "ratio = share of the step; " + how))
    figures += cvxpy_figures(states, ours[:, 1] + ours[:, 2])
    return figures
