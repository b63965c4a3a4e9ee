"""Terminal cost of the quasi-infinite-horizon MPC (steps 1-5 after eq. 20, eq. 21).

K is the discrete LQR gain of the augmented system (A~, B~, Qhat = diag(Q, 0), R) from
scipy's DARE, with A~ + B~ K stable; P solves eq. 21,
kappa^2 A_K^T P A_K - P + Qhat + K^T R K = 0, which has a positive-definite solution only
for 1 < kappa < 1/rho(A_K). P is the weight of the augmented state xi (8 x 8, docs/design.md).

Cost per step (the trap of a DARE plus a Lyapunov solve every sample, > 1 ms):
- Rotation invariance: A~(psi) = T^T A~(0) T with T = rotation(psi) orthogonal on the
  position block, B~ = T^T B~, and T^T Qhat T = Qhat when Q_x = Q_y. Hence K(psi) = K0 T and
  P(psi) = T^T P0 T exactly: the design depends only on the operating point (u_R, r_R).
- The speed is floored at `speed_floor` (at u_R = 0 the lateral mode is uncontrollable and
  the DARE has no solution), so the design point is (max(u_R, floor), r_R).
- The DARE only has to supply a stabilising K, and eq. 21 is there to give P the terminal
  decrease property with the margin kappa > 1. P0 is kept while, at the current design
  point, it still satisfies the inequality form of eq. 21 with half the margin,
  kappa_c^2 A_K^T P A_K - P + Qhat + K^T R K <= 0 (negative semidefinite), kappa_c^2 =
  (1 + kappa^2) / 2 > 1 (a Cholesky test, a few us); when it does not, eq. 21 is re-solved
  exactly for the current point by the direct Kronecker method
  (I - kron(a, a)) vec P = vec(Qhat + K^T R K), a = kappa A_K^T: one 64 x 64 LAPACK solve,
  i.e. scipy's `solve_discrete_lyapunov(method="direct")` without its input checking,
  which costs more than the solve at this size. A freshly solved P meets eq. 21 to round-off.
- K is redesigned (DARE) only when (u_R, r_R) has moved by more than
  (terminal_refresh_speed, terminal_refresh_yaw_rate) from where K was designed, or when eq. 21 with the old
  K has no positive-definite solution.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .mpc import _EYE_XI, N_U, augment, discretise
from .vessel import VesselParams, jacobians

_potrf = sla.lapack.dpotrf  # Cholesky factorisation; info > 0: not positive definite


def lqr_gain(At, Bt, Qhat, R) -> np.ndarray:
    """Discrete LQR gain K (2, 8) with A~ + B~ K stable (step 1, scipy DARE)."""
    X = sla.solve_discrete_are(At, Bt, Qhat, R)
    return -np.linalg.solve(R + Bt.T @ X @ Bt, Bt.T @ X @ At)


def lyapunov_terminal(At, Bt, K, Qhat, R, kappa) -> np.ndarray | None:
    """P (8, 8) solving eq. 21 (direct Kronecker method), or None without a positive-definite solution."""
    n = At.shape[0]
    a = kappa * (At + Bt @ K).T
    with np.errstate(over="ignore", invalid="ignore"):  # a kappa of ~1e300 overflows: refused below
        lhs = np.multiply.outer(-a, a).transpose(0, 2, 1, 3).reshape(n * n, n * n)  # a copy: updated in place
        lhs.flat[::n * n + 1] += 1.0  # I - kron(a, a)
        try:
            P = np.linalg.solve(lhs, (Qhat + K.T @ R @ K).ravel()).reshape(n, n)
        except np.linalg.LinAlgError:
            return None
        P = 0.5 * (P + P.T)
    if not np.isfinite(P).all():  # kappa A_K overflowed (kappa ~ 1e300): LAPACK's potrf passes a NaN matrix
        return None
    return P if _potrf(P, lower=1, clean=0)[1] == 0 else None  # positive definite


def eq21_residual(At, Bt, K, P, Qhat, R, kappa) -> float:
    """max |kappa^2 A_K^T P A_K - P + Qhat + K^T R K| relative to max |P|."""
    AK = At + Bt @ K
    res = kappa**2 * AK.T @ P @ AK - P + Qhat + K.T @ R @ K
    return float(np.max(np.abs(res)) / np.max(np.abs(P)))


def decreases(At, Bt, K, P, Qhat, R, kappa_c) -> bool:
    """True if kappa_c^2 A_K^T P A_K - P + Qhat + K^T R K is negative definite (eq. 21 as an inequality)."""
    AK = At + np.dot(Bt, K)  # np.dot and LAPACK's potrf directly: a fraction of the call overhead here
    M = P - Qhat
    M -= np.dot(K.T, np.dot(R, K))
    M -= kappa_c**2 * np.dot(AK.T, np.dot(P, AK))
    info = _potrf(M, lower=1, clean=0, overwrite_a=1)[1]
    return info == 0


def kappa_limit(At, Bt, K) -> float:
    """1 / rho(A~ + B~ K): eq. 21 has a positive-definite solution only for kappa below it."""
    return 1.0 / float(np.max(np.abs(np.linalg.eigvals(At + Bt @ K))))


def rotation(psi: float) -> np.ndarray:
    """T (8, 8): rotation by -psi of the position block of xi, identity elsewhere."""
    T = _EYE_XI.copy()
    c, s = np.cos(psi), np.sin(psi)
    T[0, 0], T[0, 1], T[1, 0], T[1, 1] = c, s, -s, c
    return T


@dataclass(frozen=True)
class TerminalSettings:
    """The terminal cost's settings (ControllerConfig fields): the vessel model, the weights Q (6,) and
    R (2,), kappa of eq. 21, the speed floor (m/s) and the refresh rule (m/s, rad/s) of the module docstring."""

    params: VesselParams
    Q: tuple
    R: tuple
    kappa: float
    speed_floor: float
    terminal_refresh_speed: float
    terminal_refresh_yaw_rate: float


class TerminalCost:
    """Terminal weight P (8, 8) of the augmented state at a reference point, cached as described above."""

    def __init__(self, settings: TerminalSettings, h: float):
        """The terminal cost of the model discretised at the sample time h (s)."""
        s = settings
        self.params, self.h, self.kappa = s.params, h, s.kappa
        self.Qhat = np.diag(np.concatenate([np.asarray(s.Q, float), np.zeros(N_U)]))
        self.R = np.diag(np.asarray(s.R, float))
        self.isotropic = s.Q[0] == s.Q[1]
        self.speed_floor = s.speed_floor
        self.refresh = (s.terminal_refresh_speed, s.terminal_refresh_yaw_rate)
        self.K0: np.ndarray | None = None  # gain in the design frame
        self.K_point = (np.nan, np.nan)  # (u, r) where K0 was designed
        self.P_key = (np.nan, np.nan, np.nan)  # design point (u, r, frame heading) of P0
        self.P0: np.ndarray | None = None
        self.checked_key = self.P_key  # last design point where P0 was found valid
        self.kappa_c = np.sqrt((1.0 + s.kappa * s.kappa) / 2.0)  # (kappa**2 overflows for a float kappa > 1e154)
        self.dare_count = 0
        self.lyapunov_count = 0
        self.kappa_reductions = 0  # design points where kappa was outside eq. 21's window

    def design_point(self, u_R: float, r_R: float, psi_R: float) -> tuple[float, float, float]:
        """(u, r, frame heading) of the design: speed floored, frame heading 0 when Q_x = Q_y."""
        return max(float(u_R), self.speed_floor), float(r_R), 0.0 if self.isotropic else float(psi_R)

    def system(self, u: float, r: float, psi: float) -> tuple[np.ndarray, np.ndarray]:
        """A~ (8, 8), B~ (8, 2) at the design point."""
        A, B = jacobians(np.array([0.0, 0.0, psi, u, 0.0, r]), np.zeros(2), self.params)
        return augment(*discretise(A, B, self.h))

    def weight(self, u_R: float, r_R: float, psi_R: float) -> np.ndarray:
        """P (8, 8) for the reference (u_R m/s, r_R rad/s, psi_R rad).

        Where kappa is outside eq. 21's window (checked at construction by `check`), P is
        solved with kappa moved to the middle of the window and `kappa_reductions` counts it.
        """
        key = self.design_point(u_R, r_R, psi_R)
        if key != self.checked_key:
            At, Bt = self.system(*key)
            if self.P0 is None or not decreases(At, Bt, self.K0, self.P0, self.Qhat, self.R, self.kappa_c):
                self.P0 = self._solve(At, Bt, *key)
                self.P_key = key
            self.checked_key = key
        if self.isotropic:
            T = rotation(psi_R)
            return np.dot(T.T, np.dot(self.P0, T))
        return self.P0

    def _solve(self, At, Bt, u: float, r: float, psi: float) -> np.ndarray:
        stale = (self.K0 is None or abs(u - self.K_point[0]) > self.refresh[0]
                 or abs(r - self.K_point[1]) > self.refresh[1])
        P = None
        if not stale:
            P = lyapunov_terminal(At, Bt, self.K0, self.Qhat, self.R, self.kappa)
            self.lyapunov_count += 1
        if P is None:
            try:
                self.K0 = lqr_gain(At, Bt, self.Qhat, self.R)
            except np.linalg.LinAlgError:  # as the C controller's terminal.c says it
                raise ValueError(f"terminal cost: the DARE has no stabilising solution at u_R = {u:.3g} m/s, "
                                 f"r_R = {r:.3g} rad/s (no vessel turns that fast: smooth the trajectory, or "
                                 "use method_III, without the terminal cost)") from None
            self.K_point = (u, r)
            self.dare_count += 1
            P = lyapunov_terminal(At, Bt, self.K0, self.Qhat, self.R, self.kappa)
            self.lyapunov_count += 1
        if P is None:  # kappa outside the window here: use the middle of the window, and count it
            kappa = 0.5 * (1.0 + kappa_limit(At, Bt, self.K0))
            P = lyapunov_terminal(At, Bt, self.K0, self.Qhat, self.R, kappa)
            self.kappa_reductions += 1
        return P

    def check(self, u_R: float, r_R: float) -> None:
        """Raise ValueError if eq. 21 has no positive-definite solution at (u_R m/s, r_R rad/s)."""
        u, r, psi = self.design_point(u_R, r_R, 0.0)
        At, Bt = self.system(u, r, psi)
        K = lqr_gain(At, Bt, self.Qhat, self.R)
        if lyapunov_terminal(At, Bt, K, self.Qhat, self.R, self.kappa) is None:
            limit = kappa_limit(At, Bt, K)
            if self.kappa < limit:  # kappa is not the cause: the design itself is numerically singular
                raise ValueError(
                    f"eq. 21 has no positive-definite solution at u_R = {u:.3g} m/s, r_R = {r:.3g} rad/s although "
                    f"kappa = {self.kappa} is inside its window (1, {limit:.6g}): the Riccati and Lyapunov equations "
                    "are numerically singular; check the weights Q and R and the model parameters")
            raise ValueError(
                f"kappa = {self.kappa}: eq. 21 has no positive-definite solution at u_R = {u:.3g} m/s, "
                f"r_R = {r:.3g} rad/s; it needs 1 < kappa < 1/rho(A+BK) = {limit:.6g}: "
                "choose a smaller kappa"
            )

    def get_state(self) -> dict:
        return {"K0": self.K0, "K_point": self.K_point, "P_key": self.P_key, "P0": self.P0,
                "checked_key": self.checked_key}

    def set_state(self, state: dict) -> None:
        self.K0, self.P0 = state["K0"], state["P0"]
        self.K_point, self.P_key = tuple(state["K_point"]), tuple(state["P_key"])
        self.checked_key = tuple(state["checked_key"])
