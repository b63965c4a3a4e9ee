"""Both native FMUs in a small native host (tests/native_host/closed_loop.c, compiled here: dlopen,
no Python in the process), FMI 2.0 and 3.0: the closed loop of Case II gives the fmpy master's
run, nothing is allocated while stepping, two loops side by side give their solo runs, FMU
states restore exactly, and valgrind finds nothing; also with method = "best" (the wave
disturbance model, its frequency lock running from 12.5 s)."""
from __future__ import annotations

import math
import subprocess
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import extract, read_model_description

from fmus.build.native import ensure_built, platform_directory
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
HOST = ROOT / "tests" / "native_host" / "closed_loop.c"
HEADERS = Path(fmpy.__file__).parent / "c-code"
BUILD = ROOT / "build" / "fmus" / "native"
STATE = ("x", "y", "psi", "u", "v", "r")
COMMAND = ("tau_u", "tau_r")
PLANT = dict(x0=-1.0, dist_u_bias=5.0, dist_u_amp=5.0, dist_u_omega=0.2, dist_v_bias=1.0, dist_v_amp=1.0,
             dist_v_omega=0.2, dist_r_bias=5.0, dist_r_amp=5.0, dist_r_omega=0.2)
SINE = dict(trajectory_kind="sine", trajectory_speed=0.5, trajectory_amplitude=10.0, trajectory_wavenumber=0.1,
            trajectory_offset=2.0)
LINE = dict(trajectory_kind="line", trajectory_speed=0.6, trajectory_slope=0.3, trajectory_offset=4.0)
BEST = {**SINE, "method": "best"}


@pytest.fixture(scope="module")
def hosts(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("closed_loop")
    return {variant: compile_host("cc", out / f"closed_loop_{variant}", flags)
            for variant, flags in (("plain", []), ("counting", ["-DCOUNT_ALLOCATIONS"]))}


def libraries(platform=None) -> dict[int, dict[str, tuple[str, str, dict]]]:
    """{FMI version: {model: (shared library, token, {variable: value reference})}} of both native
    FMUs, the binaries of `platform` (a binaries/ directory; default: this machine's)."""
    built = ensure_built(BUILD, ["USVPlant", "USVController"])
    out = {}
    for (name, version), fmu in built.items():
        md = read_model_description(str(fmu))
        library = Path(extract(str(fmu))) / "binaries" / (platform or platform_directory(version)) / f"{name}.so"
        assert library.is_file(), f"{fmu} has no {library.parent.name} binary: run `make fmus`"
        token = md.guid if version == 2 else md.instantiationToken
        out.setdefault(version, {})[name] = (str(library), token, {v.name: v.valueReference for v in md.modelVariables})
    return out


def compile_host(cc: str, out: Path, flags=()) -> Path:
    """tests/native_host/closed_loop.c compiled with `cc` into out."""
    subprocess.run([cc, "-std=c99", "-O2", "-g", "-Wall", "-Wextra", "-Werror", *flags, "-I", str(HEADERS),
                    str(HOST), "-o", str(out), "-ldl", "-lm"], check=True)
    return out


@pytest.fixture(scope="module")
def units() -> dict[int, dict[str, tuple[str, str, dict]]]:
    return libraries()


def command(host, units, version, mode, T, controller=SINE, twin=None, h=0.1) -> list[str]:
    plant, ctrl = units[version]["USVPlant"], units[version]["USVController"]
    pv, cv = plant[2], ctrl[2]

    def controller_assignments(params, prefix=""):
        out = []
        for name, value in params.items():
            if isinstance(value, str) and f"{name}_name" in cv:  # a choice by name: its String companion
                name = f"{name}_name"
            kind = "cs" if isinstance(value, str) else "ci" if isinstance(value, int) else "c"
            out.append(f"{prefix}{kind}{cv[name]}={value if isinstance(value, (str, int)) else repr(float(value))}")
        return out

    return [str(host), str(version), mode, plant[0], plant[1], ctrl[0], ctrl[1], repr(h), repr(T),
            ",".join(str(pv[s]) for s in STATE), ",".join(str(pv[c]) for c in COMMAND),
            ",".join(str(cv[s]) for s in STATE), ",".join(str(cv[c]) for c in COMMAND),
            *(f"p{pv[n]}={v!r}" for n, v in PLANT.items()), *controller_assignments(controller),
            *controller_assignments(twin or {}, "B:")]


def run(*args, runner=(), **kwargs) -> list[str]:
    """The host's output lines; runner: a command to run the host under (qemu)."""
    result = subprocess.run([*runner, *command(*args, **kwargs)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout.splitlines()


def rows(lines: list[str], prefix: str = "") -> np.ndarray:
    return np.array([[float(x) for x in line[len(prefix):].split()] for line in lines if line.startswith(prefix)
                     and not line.startswith(("allocations", "errors"))])


@pytest.mark.parametrize("version, method", [(2, "proposed"), (3, "proposed"), (2, "best"), (3, "best")])
def test_case_II_in_the_native_host_is_the_fmpy_masters_run_with_no_allocation(hosts, units, version, method):
    out = run(hosts["counting"], units, version, "log", 40.0, controller={**SINE, "method": method})
    assert out[-2:] == ["allocations 0", "errors 0"]
    host = rows(out)
    scenario = load_scenario(ROOT / "scenarios" / "case2_sine.toml")
    for name in ("plant", "controller"):
        model = "USVPlant" if name == "plant" else "USVController"
        scenario = scenario.with_fmu(name, str(BUILD / "fmi2" / f"{model}.fmu"))
    fmpy_run = run_scenario(scenario, variant=method, overrides={"stop_time": 40.0})
    assert fmpy_run.status == "ok", fmpy_run.error
    for column, name in enumerate(("plant.x", "plant.y", "plant.psi", "plant.u", "plant.v", "plant.r"), start=1):
        assert np.max(np.abs(host[:, column] - fmpy_run.outputs[name][:len(host)])) < 1e-9, name
    late = host[:, 0] >= 20.0
    t = host[late, 0]
    error = np.hypot(host[late, 1] - 0.5 * t, host[late, 2] - (10.0 * np.sin(0.05 * t) + 2.0))
    assert np.sqrt(np.mean(error**2)) == pytest.approx(fmpy_run.metrics["rms_position_error"], rel=1e-6)


def test_the_allocation_counter_sees_the_controllers_set_up(hosts, units):
    out = run(hosts["counting"], units, 2, "setup", 1.0)
    assert out[-2].startswith("allocations ") and int(out[-2].split()[1]) > 50  # OSQP's set-up, among others


@pytest.mark.parametrize("version", [2, 3])
def test_two_loops_side_by_side_give_their_solo_runs(hosts, units, version):
    both = run(hosts["plain"], units, version, "twin", 6.0, twin=LINE)
    solo_a = run(hosts["plain"], units, version, "log", 6.0)
    solo_b = run(hosts["plain"], units, version, "log", 6.0, controller={**SINE, **LINE})
    assert np.array_equal(rows(both, "A "), rows(solo_a)) and np.array_equal(rows(both, "B "), rows(solo_b))
    assert not np.array_equal(rows(solo_a), rows(solo_b))


@pytest.mark.parametrize("controller, T", [(SINE, 6.0), (BEST, 36.0)])  # best: saved at 18 s, the lock running
# (from 16.5 s: the transition hands over at 4 s, the wave model's start lasts 2.5 s more, the lock waits 10 s)
def test_restored_fmu_states_continue_exactly(hosts, units, controller, T):
    out = run(hosts["plain"], units, 2, "state", T, controller=controller)
    assert out[0] == out[1] and out[-1] == "errors 0"


@pytest.mark.parametrize("version, mode, features", [(2, "state", False), (3, "log", False), (2, "state", True),
                                                    (3, "state", "best")])
@pytest.mark.needs("valgrind")
def test_valgrind_finds_no_invalid_access_and_no_leak(hosts, units, tmp_path, version, mode, features):
    controller, T = SINE, 1.0
    if features == "best":  # the wave model, saved and restored at 10 s, the lock running from 16.5 s to 20 s
        controller, T = BEST, 20.0
    elif features:  # waypoints from a CSV, the sway-consistent reference, both delay compensations
        route = tmp_path / "route.csv"
        route.write_text("t,x,y\n" + "".join(f"{4.0 * i},{2.0 * i},{3.0 + 2.0 * math.sin(0.4 * i)!r}\n" for i in range(11)))
        controller = dict(trajectory_kind="waypoints", trajectory_file=str(route), reference_model="sway_consistent",
                          measurement_delay=0.2, actuation_delay=0.1)
    result = subprocess.run(["valgrind", "--quiet", "--error-exitcode=99", "--leak-check=full",
                             "--show-leak-kinds=definite,indirect", "--errors-for-leak-kinds=definite,indirect",
                             *command(hosts["plain"], units, version, mode, T, controller=controller)],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Invalid" not in result.stderr and "definitely lost" not in result.stderr
    assert result.stdout.splitlines()[-1] == "errors 0"
