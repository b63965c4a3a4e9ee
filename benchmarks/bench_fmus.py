"""FMI overhead of the two FMUs under fmpy (figure 3) and the plant's integration (figure 4).

Figure 3. The controller FMU and a `TrackingController` called directly are fed the same
recorded measured states, sample by sample, alternating between the two; the overhead of
a sample is fmpy doStep - direct step, taken as the median of these paired differences
(robust to the load of other processes); fmpy's setReal + getReal of the exchanged
values are pure overhead and measured as such. Whichever call of a pair runs second is
~10-25 us faster (warm caches), so the order alternates from sample to sample and the
figure is the mean of the two orders' medians (`paired_overhead`). The same for the
plant: fmpy against the `USVPlant` Python class stepped directly in-process.
Figure 4. The plant's integrator (Gragg-Bulirsch-Stoer in plain floats, `fmus/runtime/plant_fmu.py`)
against the one it replaced, scipy `solve_ivp` (DOP853, rtol = atol = 1e-10, restarted
every step), on the same spans: one 0.1 s doStep through fmpy and called in-process, in
open loop (Case I disturbance, sinusoidal input: the boat spins at up to ~17 rad/s, the
hard case) and along a Case I closed loop (the load of a co-simulation); and the state
error after 10 s at a 0.1 s step against a tight reference, for both integrators.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from fmpy import extract
from scipy.integrate import solve_ivp

from benchmarks.common import Figure
from controller import trajectory
from controller.tracking import TrackingController, preset
from fmus.build.python import ensure_built
from orchestrator.fmi import Instance
from fmus.runtime.plant_fmu import RTOL, USVPlant, usv_rhs

BUILD = Path(__file__).resolve().parents[1] / "build" / "fmus"
STATE = ["x", "y", "psi", "u", "v", "r"]
CASE1 = dict(x0=-1.0, dist_u_bias=5.0, dist_u_amp=5.0, dist_u_omega=0.2, dist_v_bias=1.0, dist_v_amp=1.0,
             dist_v_omega=0.2, dist_r_bias=5.0, dist_r_amp=5.0, dist_r_omega=0.2)
H = 0.1
TARGET = "< 30 us (first aim: < 50 us)"
PREVIOUS = dict(method="DOP853", rtol=1e-10, atol=1e-10)  # solve_ivp settings of the plant before its GBS step
PREVIOUS_LABEL = "solve_ivp DOP853 rtol 1e-10 on the same span (previous plant)"


def paired_overhead(fmu: np.ndarray, direct: np.ndarray) -> float:
    """Overhead in us from paired timings (s) whose order alternated with the index."""
    d = fmu - direct
    return 0.5 * (np.median(d[0::2]) + np.median(d[1::2])) * 1e6


def _record_case1(fmus, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Measured states (steps, 6) of a Case I closed loop and the commands (steps, 2) applied after them."""
    p = Instance(fmus["USVPlant"], "rec_plant", extract(str(fmus["USVPlant"])))
    c = Instance(fmus["USVController"], "rec_ctrl", extract(str(fmus["USVController"])))
    p.initialize(**CASE1)
    c.initialize()
    states, commands = [], []
    for k in range(steps):
        y = p.get(*STATE)
        states.append(y)
        c.set(**dict(zip(STATE, y)))
        c.step(k * H, H)
        commands.append(c.get("tau_u", "tau_r"))
        p.set(**dict(zip(("tau_u", "tau_r"), commands[-1])))
        p.step(k * H, H)
    p.close()
    c.close()
    return np.array(states), np.array(commands)


def _timed_exchange(slave, vr_in, values, vr_out, k, t_fmu, t_io):
    """setReal, doStep(k h, h), getReal through fmpy; stores the doStep time in t_fmu[k] and the
    set + get time in t_io[k] (s); returns the outputs read."""
    t0 = time.perf_counter()
    slave.setReal(vr_in, values)
    t1 = time.perf_counter()
    slave.doStep(k * H, H)
    t2 = time.perf_counter()
    out = slave.getReal(vr_out)
    t_fmu[k], t_io[k] = t2 - t1, (t1 - t0) + (time.perf_counter() - t2)
    return out


def controller_figures(fmus, samples: int = 300) -> list[Figure]:
    states = _record_case1(fmus, samples)[0]
    fmu = Instance(fmus["USVController"], "bench_ctrl", extract(str(fmus["USVController"])))
    fmu.initialize()
    direct = TrackingController(trajectory.line(0.6, 0.3, 4.0), preset("proposed"), states[0], 0.0)
    slave, vr_in = fmu.slave, [fmu.vr(n) for n in STATE]
    vr_out = [fmu.vr(n) for n in ("tau_u", "tau_r")]
    t_fmu, t_direct, t_io = np.empty(samples), np.empty(samples), np.empty(samples)
    for k, y in enumerate(states):
        y_list = list(y)

        def through_fmu():
            return _timed_exchange(slave, vr_in, y_list, vr_out, k, t_fmu, t_io)

        def called_directly():
            start = time.perf_counter()
            out = direct.step(k * H, y)
            t_direct[k] = time.perf_counter() - start
            return out

        if k % 2:
            tau_fmu, out = through_fmu(), called_directly()
        else:
            out, tau_fmu = called_directly(), through_fmu()
        if not np.array_equal(tau_fmu, out.tau):
            raise RuntimeError(f"sample {k}: FMU and direct controller disagree ({tau_fmu} vs {out.tau})")
    # between samples (communication step 0.01 s, sample 0.1 s) doStep only holds: the pure FMI path
    hold = Instance(fmus["USVController"], "bench_hold", extract(str(fmus["USVController"])))
    hold.initialize()
    t_hold = []
    for k in range(200):
        start = time.perf_counter()
        hold.slave.setReal(vr_in, list(states[0]))
        hold.slave.doStep(k * 0.01, 0.01)
        hold.slave.getReal(vr_out)
        if k % 10:
            t_hold.append(time.perf_counter() - start)
    fmu.close()
    hold.close()
    direct_us = np.median(t_direct) * 1e6
    return [
        Figure("controller doStep via fmpy minus direct TrackingController.step, per sample",
               paired_overhead(t_fmu, t_direct), "us", "direct TrackingController.step", direct_us, TARGET,
               f"{samples} paired Case I samples; ratio = share of the step"),
        Figure("controller setReal(6 inputs) + getReal(tau_u, tau_r) via fmpy, per sample",
               np.median(t_io) * 1e6, "us", "direct TrackingController.step", direct_us, "",
               "pure exchange cost a master pays per sample on top of doStep"),
        Figure("controller set+doStep+get between samples (command held)", np.median(t_hold) * 1e6,
               "us", "direct TrackingController.step", direct_us, "",
               "communication step 0.01 s, sample_time 0.1 s: the whole FMI path, no control computation"),
    ]


def _direct_plant(name: str) -> USVPlant:
    """The plant class in-process, initialised with the Case I parameters."""
    plant = USVPlant(instance_name=name)
    for key, value in CASE1.items():
        setattr(plant, key, value)
    plant.setup_experiment(0.0)
    plant.enter_initialization_mode()
    plant.exit_initialization_mode()
    return plant


def plant_figures(fmus, steps: int = 500) -> list[Figure]:
    fmu = Instance(fmus["USVPlant"], "bench_plant", extract(str(fmus["USVPlant"])))
    fmu.initialize(**CASE1)
    direct = _direct_plant("direct_plant")
    slave, vr_in, vr_out = fmu.slave, [fmu.vr("tau_u"), fmu.vr("tau_r")], [fmu.vr(n) for n in STATE]
    t_fmu, t_direct, t_io, t_ivp = (np.empty(steps) for _ in range(4))
    for k in range(steps):
        tau = [10.0 * np.sin(0.05 * k), 2.0 * np.cos(0.05 * k)]

        def through_fmu():
            return _timed_exchange(slave, vr_in, tau, vr_out, k, t_fmu, t_io)

        def called_directly():
            start = time.perf_counter()
            direct.tau_u, direct.tau_r = tau
            direct.do_step(k * H, H)
            y = [getattr(direct, n) for n in STATE]
            t_direct[k] = time.perf_counter() - start
            return y

        if k % 2:
            y_fmu, y_direct = through_fmu(), called_directly()
        else:
            y_direct, y_fmu = called_directly(), through_fmu()
        if y_fmu != y_direct:
            raise RuntimeError(f"step {k}: FMU and direct plant disagree")
        chi0 = np.array(y_fmu)  # the same span again, scipy called directly
        start = time.perf_counter()
        solve_ivp(usv_rhs, (k * H, (k + 1) * H), chi0, **PREVIOUS, args=(direct._coefficients, *tau))
        t_ivp[k] = time.perf_counter() - start
    fmu.close()
    closed_loop, closed_loop_ivp, closed_loop_diff = _closed_loop_steps(fmus)
    return [
        Figure("plant doStep via fmpy minus direct USVPlant.do_step, per 0.1 s step",
               paired_overhead(t_fmu, t_direct), "us", "direct USVPlant.do_step, 0.1 s", np.median(t_direct) * 1e6,
               TARGET, f"{steps} paired steps; ratio = share of the step"),
        Figure("plant setReal(tau_u, tau_r) + getReal(6 states) via fmpy, per step", np.median(t_io) * 1e6, "us",
               "direct USVPlant.do_step, 0.1 s", np.median(t_direct) * 1e6, "",
               "pure exchange cost a master pays per step on top of doStep"),
        Figure("plant doStep 0.1 s via fmpy, open loop (spinning)", np.median(t_fmu) * 1e6, "us",
               PREVIOUS_LABEL, np.median(t_ivp) * 1e6, "",
               f"median of {steps} steps, Case I disturbance, tau = [10 sin(0.05 k), 2 cos(0.05 k)]"),
        Figure("plant USVPlant.do_step 0.1 s in-process, open loop (spinning)", np.median(t_direct) * 1e6, "us",
               PREVIOUS_LABEL, np.median(t_ivp) * 1e6, "< 100 us",
               f"GBS rtol {RTOL:g}; the same {steps} steps"),
        Figure("plant USVPlant.do_step 0.1 s in-process, Case I closed loop", np.median(closed_loop) * 1e6, "us",
               PREVIOUS_LABEL, np.median(closed_loop_ivp) * 1e6, "< 100 us",
               f"{len(closed_loop)} recorded steps replayed; max state difference to the previous plant "
               f"{closed_loop_diff:.1e}"),
    ]


def _closed_loop_steps(fmus, steps: int = 300) -> tuple[np.ndarray, np.ndarray, float]:
    """Wall times (s) of the plant and of solve_ivp on the spans of a recorded Case I closed loop.

    Also the largest difference between the two results over all spans (m or rad)."""
    states, commands = _record_case1(fmus, steps)
    plant = _direct_plant("closed_loop_plant")
    t_plant, t_ivp, diff = np.empty(steps), np.empty(steps), 0.0
    for k, (chi0, tau) in enumerate(zip(states, commands)):
        for name, value in zip(STATE, chi0):
            setattr(plant, name, float(value))
        plant.tau_u, plant.tau_r = tau
        start = time.perf_counter()
        plant.do_step(k * H, H)
        t_plant[k] = time.perf_counter() - start
        start = time.perf_counter()
        ref = solve_ivp(usv_rhs, (k * H, (k + 1) * H), chi0, **PREVIOUS, args=(plant._coefficients, *tau))
        t_ivp[k] = time.perf_counter() - start
        diff = max(diff, float(np.max(np.abs(np.array([getattr(plant, n) for n in STATE]) - ref.y[:, -1]))))
    return t_plant, t_ivp, diff


def plant_accuracy_figure(fmus) -> Figure:
    x0, tau, T = np.array([-1.0, 0, 0, 0, 0, 0]), (10.0, 1.0), 10.0
    coefficients = _direct_plant("accuracy")._coefficients
    fmu = Instance(fmus["USVPlant"], "acc_plant", extract(str(fmus["USVPlant"])))
    fmu.initialize(**CASE1)
    fmu.set(tau_u=tau[0], tau_r=tau[1])
    for k in range(int(round(T / H))):
        fmu.step(k * H, H)
    y_fmu = np.array(fmu.get(*STATE))
    fmu.close()
    ref = solve_ivp(usv_rhs, (0, T), x0, method="DOP853", rtol=1e-13, atol=1e-13, args=(coefficients, *tau)).y[:, -1]
    previous = x0
    for k in range(int(round(T / H))):  # the previous plant: solve_ivp restarted every step
        previous = solve_ivp(usv_rhs, (k * H, (k + 1) * H), previous, **PREVIOUS, args=(coefficients, *tau)).y[:, -1]
    return Figure("plant state error after 10 s at h = 0.1 s (max over x..r)", np.max(np.abs(y_fmu - ref)), "m or rad",
                  "solve_ivp DOP853 rtol 1e-10 restarted every 0.1 s (previous plant)",
                  np.max(np.abs(previous - ref)), "< 1e-6",
                  "reference: DOP853 rtol = atol = 1e-13; fixed input, Case I disturbance (r up to 17 rad/s)")


def run() -> list[Figure]:
    fmus = ensure_built(BUILD)
    return [*controller_figures(fmus), *plant_figures(fmus), plant_accuracy_figure(fmus)]
