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
- K is redesigned (DARE) when (u_R, r_R) has moved by more than (refresh_speed,
  refresh_yaw_rate) from where K was designed, over the DARE_STAGES samples after the one
  that finds it so; the new K takes over at the last of them (and the next redesign may start
  in that sample). The C controller does 6 of the DARE's 10 to 12 doubling iterations a sample,
  so that no sample pays a whole DARE (this library solves it at the start and applies it when
  the C controller does): a bounded worst case. K then lags the design point by up to
  2 DARE_STAGES - 1 samples: in the transition's ramp to 1.5 m/s (0.07 m/s a sample) that
  moves P by up to 0.95 of the exact design's largest entry (3 stages: 5.7), after it by 6 %
  as before. Only where eq. 21 with the old K has no positive-definite solution is K
  redesigned at once (`urgent_redesigns` counts those samples: none in the paper's cases).
- P0 is always solved for the sample that needs it (one eq. 21 solve, the most a sample pays
  besides a redesign stage); the first design by `prepare`, at initialisation.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from .mpc import _EYE_XI, N_U, augment, discretise
from .vessel import VesselParams, jacobians

_potrf = sla.lapack.dpotrf  # Cholesky factorisation; info > 0: not positive definite
DARE_STAGES = 2  # samples a redesign of K takes (the C controller: 6 doubling iterations each, the last finishing)


def lqr_gain(At, Bt, Qhat, R) -> np.ndarray:
    """Discrete LQR gain K (2, 8) with A~ + B~ K stable (step 1, scipy DARE)."""
    X = sla.solve_discrete_are(At, Bt, Qhat, R)
    return -np.linalg.solve(R + Bt.T @ X @ Bt, Bt.T @ X @ At)


def lyapunov_terminal(At, Bt, K, Qhat, R, kappa) -> np.ndarray | None:
    """P (8, 8) solving eq. 21 (direct Kronecker method), or None without a positive-definite solution."""
    n = At.shape[0]
    a = kappa * (At + Bt @ K).T
    lhs = np.multiply.outer(-a, a).transpose(0, 2, 1, 3).reshape(n * n, n * n)  # a copy: updated in place
    lhs.flat[::n * n + 1] += 1.0  # I - kron(a, a)
    try:
        P = np.linalg.solve(lhs, (Qhat + K.T @ R @ K).ravel()).reshape(n, n)
    except np.linalg.LinAlgError:
        return None
    P = 0.5 * (P + P.T)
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


class TerminalCost:
    """Terminal weight P (8, 8) of the augmented state at a reference point, cached as described above."""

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
        self.P_key = (np.nan, np.nan, np.nan)  # design point (u, r, frame heading) of P0
        self.P0: np.ndarray | None = None
        self.checked_key = self.P_key  # last design point where P0 was found valid
        self.kappa_c = np.sqrt((1.0 + kappa**2) / 2.0)
        self.dare_count = 0
        self.lyapunov_count = 0
        self.kappa_reductions = 0  # design points where kappa was outside eq. 21's window
        self.redesign: dict | None = None  # the redesign of K0 in progress (`_design_gain`)
        self.urgent_redesigns = 0  # samples that redesigned K0 at once (`_solve`)

    def design_point(self, u_R: float, r_R: float, psi_R: float) -> tuple[float, float, float]:
        """(u, r, frame heading) of the design: speed floored, frame heading 0 when Q_x = Q_y."""
        return max(float(u_R), self.speed_floor), float(r_R), 0.0 if self.isotropic else float(psi_R)

    def system(self, u: float, r: float, psi: float) -> tuple[np.ndarray, np.ndarray]:
        """A~ (8, 8), B~ (8, 2) at the design point."""
        A, B = jacobians(np.array([0.0, 0.0, psi, u, 0.0, r]), np.zeros(2), self.params)
        return augment(*discretise(A, B, self.h))

    def weight(self, u_R: float, r_R: float, psi_R: float) -> np.ndarray:
        """P (8, 8) for the reference (u_R m/s, r_R rad/s, psi_R rad), as the module docstring says;
        prepared here at the first call without `prepare`.

        Where kappa is outside eq. 21's window (checked at construction by `check`), P is
        solved with kappa moved to the middle of the window and `kappa_reductions` counts it.
        """
        key = self.design_point(u_R, r_R, psi_R)
        if self.P0 is None or self.K0 is None:
            self.prepare(u_R, r_R, psi_R)
        At = Bt = None
        if key != self.checked_key:
            At, Bt = self.system(*key)
            if not decreases(At, Bt, self.K0, self.P0, self.Qhat, self.R, self.kappa_c):
                self._solve(At, Bt, key)
            self.checked_key = key
        if self.redesign is not None:
            self.redesign["stages"] -= 1
            if not self.redesign["stages"]:
                self._install_gain()
        if self.redesign is None and self._stale(key):
            self.redesign = self._design_gain(*((At, Bt) if At is not None else self.system(*key)), key)
        if self.isotropic:
            T = rotation(psi_R)
            return np.dot(T.T, np.dot(self.P0, T))
        return self.P0

    def prepare(self, u_R: float, r_R: float, psi_R: float) -> None:
        """The design at the reference (u_R m/s, r_R rad/s, psi_R rad) solved at once (at initialisation)."""
        key = self.design_point(u_R, r_R, psi_R)
        At, Bt = self.system(*key)
        self.redesign = self._design_gain(At, Bt, key)
        self._install_gain()
        self._solve(At, Bt, key)
        self.checked_key = key

    def _stale(self, key) -> bool:
        return abs(key[0] - self.K_point[0]) > self.refresh[0] or abs(key[1] - self.K_point[1]) > self.refresh[1]

    def _solve(self, At, Bt, key) -> None:
        """P0 for the design point with K0; where eq. 21 has no positive-definite solution with K0, K0
        is redesigned at once (the one sample that pays a DARE, counted in `urgent_redesigns`)."""
        u, r, _ = key
        self.lyapunov_count += 1
        P = lyapunov_terminal(At, Bt, self.K0, self.Qhat, self.R, self.kappa)
        if P is None:
            self.redesign = self._design_gain(At, Bt, key)  # replacing one in progress
            self._install_gain()
            self.urgent_redesigns += 1
            self.lyapunov_count += 1
            P = lyapunov_terminal(At, Bt, self.K0, self.Qhat, self.R, self.kappa)
        if P is None:  # kappa outside the window here: use the middle of the window, and count it
            kappa = 0.5 * (1.0 + kappa_limit(At, Bt, self.K0))
            self.kappa_reductions += 1
            P = lyapunov_terminal(At, Bt, self.K0, self.Qhat, self.R, kappa)
            if P is None:
                self.P0 = None
                raise ValueError(f"terminal cost: eq. 21 has no positive-definite solution at u_R = {u:.3g} m/s, "
                                 f"r_R = {r:.3g} rad/s even at the middle of its kappa window")
        self.P0, self.P_key = P, key

    def _design_gain(self, At, Bt, key) -> dict:
        """The redesign of K at `key`: its result (or the error it ends with), DARE_STAGES samples to go."""
        u, r, _ = key
        try:
            return {"key": key, "stages": DARE_STAGES, "K": lqr_gain(At, Bt, self.Qhat, self.R), "error": None}
        except np.linalg.LinAlgError:  # as the C controller's terminal.c says it
            return {"key": key, "stages": DARE_STAGES, "K": None, "error": (
                f"terminal cost: the DARE has no stabilising solution at u_R = {u:.3g} m/s, r_R = {r:.3g} rad/s "
                "(no vessel turns that fast: smooth the trajectory, or use method_III, without the terminal cost)")}

    def _install_gain(self) -> None:
        redesign, self.redesign = self.redesign, None
        if redesign["error"] is not None:
            self.K0 = self.P0 = None
            raise ValueError(redesign["error"])
        self.K0, self.K_point = redesign["K"], redesign["key"][:2]
        self.dare_count += 1
        self.checked_key = (np.nan, np.nan, np.nan)  # P0 tested with the new K at the next sample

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
                "checked_key": self.checked_key, "redesign": self.redesign}

    def set_state(self, state: dict) -> None:
        self.K0, self.P0 = state["K0"], state["P0"]
        self.K_point, self.P_key = tuple(state["K_point"]), tuple(state["P_key"])
        self.checked_key = tuple(state["checked_key"])
        self.redesign = state["redesign"]
        if self.redesign is not None:
            self.redesign["key"] = tuple(self.redesign["key"])
