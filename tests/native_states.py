"""States of the C controller core (usvc_state_save) kept as files, so that a state saved by an
earlier build must load in this one: tests/data/native_states/<name>.json.

Each file holds a closed loop's controller parameters, the state saved after `saved_after`
samples, and the next samples' inputs (t, measured state) and outputs. It was recorded from
the build whose state section was a hand-written `walk` and `assign` (STATE_VERSION 7);
tests/test_native_controller.py loads it into this build and continues. Doubles are stored
as float.hex text (exact, and NaN and inf are text too). `python -m tests.native_states`
records the files again from the current build: only after a deliberate change of the
layout, which also raises STATE_VERSION.
"""
from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from controller.vessel import VesselParams, dynamics
from fmus.build import controller_core as nc

DATA = Path(__file__).resolve().parent / "data" / "native_states"
CHI0 = (-1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
SINE = dict(trajectory_kind="sine", trajectory_speed=0.5, trajectory_amplitude=10.0, trajectory_wavenumber=0.1,
            trajectory_offset=2.0)
LINE = dict(trajectory_kind="line", trajectory_speed=0.6, trajectory_slope=0.3, trajectory_offset=4.0)
# name: (FMU parameters, samples before the save, samples after it). "best" with both delays holds
# every part of the state (the wave observer and its monitor, the sway monitor, the commands and
# references over the delays); at 18 s its frequency lock runs. "proposed" holds none of the
# conditional parts.
CASES = {
    "best_both_delays": ({**SINE, "method": "best", "measurement_delay": 0.2, "actuation_delay": 0.2}, 180, 40),
    "proposed_line": ({**LINE}, 100, 40),
}
OUTPUTS = ("tau", "reference", "disturbance_estimate", "qp_status", "state_bounds_active", "wave_frequency",
           "sway_weight", "wave_weight", "sway_ratio", "wave_ratio")  # of usvc_output, all but the solve time
EXACT = (11, 12)  # the columns of qp_status and state_bounds_active: integers


def outputs(out) -> list[float]:
    """One row of the OUTPUTS of a step."""
    row = []
    for name in OUTPUTS:
        value = getattr(out, name)
        row.extend(value[:] if hasattr(value, "__len__") else [value])
    return [float(v) for v in row]


def disturbance(t: float) -> np.ndarray:
    s = math.sin(0.2 * t)
    return np.array([5 + 5 * s, 1 + s, 5 + 5 * s])


def closed_loop(controller, parameters: dict, samples: int, on_sample=None) -> None:
    """`samples` samples of the C controller on the paper's vessel under the paper's disturbance,
    measured two samples late with measurement_delay, commands acting actuation_delay late;
    on_sample(k, t, measured, out) after each."""
    h = parameters.get("sample_time", 0.1)
    delay = round(parameters.get("measurement_delay", 0.0) / h)
    late = round(parameters.get("actuation_delay", 0.0) / h)
    chi, history, commands = np.array(CHI0), [np.array(CHI0)] * (delay + 1), [np.zeros(2)] * late
    for k in range(samples):
        t = k * h
        measured = history[-1 - delay]
        out = controller.step(t, measured)
        if on_sample:
            on_sample(k, t, measured, out)
        commands.append(np.array(out.tau[:]))
        tau = commands.pop(0)
        chi = solve_ivp(lambda s, x: dynamics(x, tau, VesselParams(), disturbance(s)), (t, t + h), chi,
                        rtol=1e-8, atol=1e-9).y[:, -1]
        history.append(chi)


def record(core: nc.Core, name: str) -> dict:
    """The file of case `name` from `core`."""
    parameters, before, after = CASES[name]
    controller = core.controller(parameters, CHI0)
    saved, inputs, rows = [], [], []

    def on_sample(k, t, measured, out):
        if k == before - 1:
            saved.extend(controller.get_state())
        if k >= before:
            inputs.append([t, *map(float, measured)])
            rows.append(outputs(out))

    closed_loop(controller, parameters, before + after, on_sample)
    return {"parameters": parameters, "chi0": list(CHI0), "saved_after": before,
            "state": [v.hex() for v in saved], "inputs": [[v.hex() for v in r] for r in inputs],
            "outputs": [[v.hex() for v in r] for r in rows]}


def load(name: str) -> dict:
    """The file of case `name`, its doubles as numpy arrays."""
    data = json.loads((DATA / f"{name}.json").read_text())
    for key in ("state", "inputs", "outputs"):
        data[key] = np.array([float.fromhex(v) for v in data[key]] if key == "state"
                             else [[float.fromhex(v) for v in r] for r in data[key]])
    return data


if __name__ == "__main__" and sys.argv[1:] == []:
    with tempfile.TemporaryDirectory() as tmp:
        core = nc.Core(nc.shared_library(Path(tmp)))
        DATA.mkdir(parents=True, exist_ok=True)
        for case in CASES:
            (DATA / f"{case}.json").write_text(json.dumps(record(core, case), indent=0) + "\n")
            print(f"recorded {DATA / f'{case}.json'}")
