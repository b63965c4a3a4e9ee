"""A third-party native host (tests/native_host/host.c, compiled here: dlopen, no Python in
the process) runs the native plant through FMI 2.0 and 3.0, as CS and as ME (its own RK4):
the Python plant's numbers, no heap allocation after initialisation, two instances side by
side, FMU states restored and damaged ones refused, and valgrind finds nothing."""
from __future__ import annotations

import subprocess
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import extract, read_model_description

from fmu_support import CASE1_DISTURBANCE, STATE, native_fmus, python_plant_run

from fmus.build.native import platform_directory

HOST = Path(__file__).resolve().parent / "native_host" / "host.c"
HEADERS = Path(fmpy.__file__).parent / "c-code"
CASE1 = dict(x0=-1.0, **CASE1_DISTURBANCE)
TAU = (10.0, 1.0)


@pytest.fixture(scope="module")
def hosts(tmp_path_factory) -> dict[str, Path]:
    """The host, plain and with malloc/calloc/realloc counted."""
    out = tmp_path_factory.mktemp("host")
    built = {}
    for variant, flags in (("plain", []), ("counting", ["-DCOUNT_ALLOCATIONS"])):
        built[variant] = out / f"host_{variant}"
        subprocess.run(["cc", "-std=c99", "-O2", "-g", "-Wall", "-Wextra", "-Werror", *flags, "-I", str(HEADERS),
                        str(HOST), "-o", str(built[variant]), "-ldl", "-lm"], check=True)
    return built


@pytest.fixture(scope="module")
def plants() -> dict[int, tuple[str, str, dict]]:
    """{FMI version: (shared library, token, {variable: value reference})}."""
    out = {}
    for version, fmu in native_fmus().items():
        md = read_model_description(str(fmu))
        [library] = Path(extract(str(fmu))).glob(f"binaries/{platform_directory(version)}/USVPlant.so")
        out[version] = (str(library), md.guid, {v.name: v.valueReference for v in md.modelVariables})
    return out


def host_command(host: Path, plant, version: int, mode: str, h: float, T: float, tau=TAU, params=CASE1) -> list[str]:
    library, token, vr = plant
    return [str(host), str(version), mode, library, token, repr(h), repr(T),
            ",".join(str(vr[s]) for s in STATE), f"{vr['tau_u']},{vr['tau_r']}", f"{tau[0]!r},{tau[1]!r}",
            *(f"{vr[name]}={value!r}" for name, value in params.items())]


def run_host(*args, **kwargs) -> list[str]:
    result = subprocess.run(host_command(*args, **kwargs), capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return result.stdout.splitlines()


def states(line: str) -> np.ndarray:
    return np.array([float(x) for x in line.split()])


@pytest.mark.parametrize("version", [2, 3])
def test_co_simulation_in_a_native_host_is_the_python_plant_with_no_allocation(hosts, plants, version):
    out = run_host(hosts["counting"], plants[version], version, "cs", 0.1, 10.0)
    python = python_plant_run(0.1, 10.0, TAU, tuple(CASE1.items()))
    assert np.max(np.abs(states(out[0]) - python)) < 1e-9
    assert out[1:] == ["allocations 0", "errors 0"]


@pytest.mark.parametrize("version", [2, 3])
def test_model_exchange_with_the_hosts_rk4_is_the_python_plant_with_no_allocation(hosts, plants, version):
    out = run_host(hosts["counting"], plants[version], version, "me", 0.002, 10.0)
    python = python_plant_run(0.1, 10.0, TAU, tuple(CASE1.items()))
    assert np.max(np.abs(states(out[0]) - python)) < 1e-6  # RK4 at 2 ms (the boat spins at 17 rad/s)
    assert out[1:] == ["allocations 0", "errors 0"]


def test_the_allocation_counter_sees_the_fmus_allocations(hosts, plants):
    # state mode counts around fmi2GetFMUstate, which allocates the state object (by design)
    out = run_host(hosts["counting"], plants[2], 2, "state", 0.1, 1.0)
    assert out[-2].startswith("allocations ") and int(out[-2].split()[1]) >= 1


@pytest.mark.parametrize("version", [2, 3])
def test_two_instances_side_by_side_give_their_solo_results(hosts, plants, version):
    both = run_host(hosts["plain"], plants[version], version, "twin", 0.1, 5.0)
    solo = run_host(hosts["plain"], plants[version], version, "cs", 0.1, 5.0)
    negated = run_host(hosts["plain"], plants[version], version, "cs", 0.1, 5.0, tau=(-TAU[0], -TAU[1]))
    assert both[0] == solo[0] and both[1] == negated[0] and both[0] != both[1]


def test_a_restored_state_continues_exactly_and_damaged_ones_are_refused(hosts, plants):
    out = run_host(hosts["plain"], plants[2], 2, "state", 0.1, 4.0)
    assert out[0] == out[1]
    rejected, tried = out[2].split()[1::2]
    assert rejected == tried and int(tried) > 100


@pytest.mark.needs("valgrind")
@pytest.mark.parametrize("version, mode", [(2, "state"), (2, "me"), (3, "cs"), (3, "twin")])
def test_valgrind_finds_no_invalid_access_and_no_leak(hosts, plants, version, mode):
    command = ["valgrind", "--quiet", "--error-exitcode=99", "--leak-check=full", "--show-leak-kinds=definite,indirect",
               "--errors-for-leak-kinds=definite,indirect",
               *host_command(hosts["plain"], plants[version], version, mode, 0.1, 1.0)]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Invalid" not in result.stderr and "definitely lost" not in result.stderr
