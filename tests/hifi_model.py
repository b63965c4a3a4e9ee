"""Independent numpy/scipy model of the higher-fidelity vessel (USVPlantHiFi) for the tests.

CyberShip II, 3-DOF (Skjetne, Smogeli and Fossen 2004), written in Fossen's matrix form with
numpy so that it shares no code with the C model:

    eta_dot = R(psi) nu
    M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r = tau + tau_d
    nu_r = nu - nu_c,  nu_c = [V_c cos(beta_c - psi), V_c sin(beta_c - psi), 0],
    nu_c_dot = [r v_c, -r u_c, 0] (a current constant in the earth frame)
    tau_dot = clip((sat(tau_cmd) - tau) / T, -rate, rate)   (per actuated axis)

State (8,) = [x, y, psi, u, v, r, tau_u, tau_r] (m, m, rad, m/s, m/s, rad/s, N, N.m); tau_d is
the contract's additive disturbance bias + amp sin(omega t) per axis (N, N, N.m).
"""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from fmus.build.native_models.usvplanthifi import ACTUATORS, CURRENT, MODEL, VESSEL

DISTURBANCE = {f"dist_{axis}_{kind}": 0.0 for axis in "uvr" for kind in ("bias", "amp", "omega")}
LIMITS = {v.name: v.start for v in MODEL.variables if v.name in ("tau_u_max", "tau_r_max")}  # the contract's


def params(**overrides) -> dict:
    """The FMU's parameters (the one table of fmus/build/native_models/usvplanthifi.py, current and
    disturbance off by default) with overrides."""
    p = {name: entry[0] for table in (VESSEL, ACTUATORS, CURRENT) for name, entry in table.items()}
    p.update(DISTURBANCE, **LIMITS)
    unknown = set(overrides) - set(p)
    if unknown:
        raise KeyError(f"unknown parameters {sorted(unknown)}")
    p.update(overrides)
    return p


def mass_matrices(p):
    """M_RB and M_A (3, 3)."""
    m, xg = p["m"], p["xg"]
    M_RB = np.array([[m, 0.0, 0.0], [0.0, m, m * xg], [0.0, m * xg, p["Iz"]]])
    M_A = -np.array([[p["X_udot"], 0.0, 0.0], [0.0, p["Y_vdot"], p["Y_rdot"]], [0.0, p["N_vdot"], p["N_rdot"]]])
    return M_RB, M_A


def C_RB(nu, p):
    u, v, r = nu
    m, xg = p["m"], p["xg"]
    return np.array([[0.0, 0.0, -m * (xg * r + v)], [0.0, 0.0, m * u], [m * (xg * r + v), -m * u, 0.0]])


def C_A(nu, p):
    u, v, r = nu
    a = p["Y_vdot"] * v + 0.5 * (p["N_vdot"] + p["Y_rdot"]) * r
    b = -p["X_udot"] * u
    return np.array([[0.0, 0.0, a], [0.0, 0.0, b], [-a, -b, 0.0]])


def D(nu, p):
    """Linear plus nonlinear damping D(nu) (3, 3), positive for a damped vessel."""
    u, v, r = np.abs(nu[0]), np.abs(nu[1]), np.abs(nu[2])
    return np.array([
        [-p["X_u"] - p["X_uu"] * u - p["X_uuu"] * nu[0] ** 2, 0.0, 0.0],
        [0.0, -p["Y_v"] - p["Y_vv"] * v - p["Y_rv"] * r, -p["Y_r"] - p["Y_vr"] * v - p["Y_rr"] * r],
        [0.0, -p["N_v"] - p["N_vv"] * v - p["N_rv"] * r, -p["N_r"] - p["N_vr"] * v - p["N_rr"] * r],
    ])


def current_body(psi, r, p):
    """nu_c (3,) and nu_c_dot (3,) of the current in the body frame."""
    uc = p["current_speed"] * np.cos(p["current_direction"] - psi)
    vc = p["current_speed"] * np.sin(p["current_direction"] - psi)
    return np.array([uc, vc, 0.0]), np.array([r * vc, -r * uc, 0.0])


def additive_disturbance(t, p):
    return np.array([p[f"dist_{a}_bias"] + p[f"dist_{a}_amp"] * np.sin(p[f"dist_{a}_omega"] * t) for a in "uvr"])


def current_force(state, p):
    """Force (3,) the current adds: hydrodynamic terms at nu_r minus those at nu, plus M_A nu_c_dot."""
    nu = np.asarray(state[3:6])
    nu_c, nu_c_dot = current_body(state[2], nu[2], p)
    nu_r = nu - nu_c
    _, M_A = mass_matrices(p)
    hydro = lambda w: C_A(w, p) @ w + D(w, p) @ w  # noqa: E731
    return hydro(nu) - hydro(nu_r) + M_A @ nu_c_dot


def rhs(t, state, tau_cmd, p):
    """d state / dt (8,) with the commands tau_cmd = (tau_u, tau_r) held."""
    x, y, psi, u, v, r, fu, fr = state
    nu = np.array([u, v, r])
    nu_c, nu_c_dot = current_body(psi, r, p)
    nu_r = nu - nu_c
    M_RB, M_A = mass_matrices(p)
    tau = np.array([fu, 0.0, fr]) + additive_disturbance(t, p)
    rhs_force = tau - C_RB(nu, p) @ nu - C_A(nu_r, p) @ nu_r - D(nu_r, p) @ nu_r + M_A @ nu_c_dot
    nu_dot = np.linalg.solve(M_RB + M_A, rhs_force)
    c, s = np.cos(psi), np.sin(psi)
    lag = []
    for f, cmd, ax in ((fu, tau_cmd[0], "u"), (fr, tau_cmd[1], "r")):
        target = np.clip(cmd, -p[f"tau_{ax}_max"], p[f"tau_{ax}_max"])
        lag.append(np.clip((target - f) / p[f"tau_{ax}_lag"], -p[f"tau_{ax}_rate_max"], p[f"tau_{ax}_rate_max"]))
    return np.array([c * u - s * v, s * u + c * v, r, *nu_dot, *lag])


def step(t, state, tau_cmd, h, p, rtol=1e-10, atol=1e-10):
    """State (8,) at t + h from state at t, commands held (scipy DOP853)."""
    return solve_ivp(rhs, (t, t + h), state, method="DOP853", args=(tau_cmd, p), rtol=rtol, atol=atol).y[:, -1]
