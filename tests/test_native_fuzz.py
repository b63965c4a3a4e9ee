"""The native FMUs under attack: a fuzzing host (tests/native_host/fuzz.c, dlopen, no Python in the
process) calls every FMI function with NULL and extreme arguments and feeds each FMU's
deserializer a few thousand mutated states (bit flips, truncations, the phase and any count or
value changed with the CRC recomputed), setting and running every one it accepts; none may crash.
With the sanitizers (optional tool "sanitizers"), the FMUs are compiled from the sources they carry
with -fsanitize=address,undefined,float-divide-by-zero and the C hosts' tests run once against
them: the fuzzing host, the plant host (tests/native_host/host.c) and the closed loop
(tests/native_host/closed_loop.c); any invalid access, leak or undefined behaviour fails.
OSQP's deliberate IEEE division by zero is the one suppression (tests/native_host/ubsan.supp)."""
from __future__ import annotations

import os
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import fmpy
import pytest
from fmpy import extract, read_model_description

import test_native_closed_loop as closed_loop
import test_native_host as plant_host
from fmus.build.native import ensure_built, platform_directory

ROOT = Path(__file__).resolve().parent.parent
HOSTS = ROOT / "tests" / "native_host"
HEADERS = Path(fmpy.__file__).parent / "c-code"
MODELS = ("USVPlant", "USVPlantHiFi", "USVController")
VERSIONS = (2, 3)
# mutations per FMU: the controller runs two samples (QP solves) from every state it accepts
MUTATIONS = {"USVPlant": 3000, "USVPlantHiFi": 3000, "USVController": 1000}
SANITIZE = ("-fsanitize=address,undefined,float-divide-by-zero", "-fno-omit-frame-pointer", "-g", "-O1")
SANITIZER_ENV = {
    "ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:exitcode=97",
    "UBSAN_OPTIONS": f"halt_on_error=1:exitcode=98:print_stacktrace=1:suppressions={HOSTS / 'ubsan.supp'}",
}


def compile_host(source: Path, out: Path, flags=()) -> Path:
    subprocess.run(["cc", "-std=c99", "-O2", "-g", "-Wall", "-Wextra", "-Werror", *flags, "-I", str(HEADERS),
                    str(source), "-o", str(out), "-ldl", "-lm"], check=True)
    return out


@pytest.fixture(scope="module")
def fmus() -> dict[tuple[str, int], tuple[Path, str, Path]]:
    """{(model, version): (FMU, token, its binary for this machine)}."""
    out = {}
    for (name, version), fmu in ensure_built(ROOT / "build" / "fmus" / "native", MODELS).items():
        md = read_model_description(str(fmu))
        binary = Path(extract(str(fmu))) / "binaries" / platform_directory(version) / f"{name}.so"
        out[name, version] = (fmu, md.guid if version == 2 else md.instantiationToken, binary)
    return out


def fuzz(host: Path, library: Path, token: str, version: int, mutations: int, env=None) -> list[str]:
    """The fuzzing host's report on one FMU binary (its exit code must be 0)."""
    result = subprocess.run([str(host), str(version), str(library), token, "7", str(mutations)], capture_output=True,
                            text=True, env=env)
    assert result.returncode == 0, f"exit code {result.returncode}:\n{result.stderr[-4000:]}"
    return result.stdout.splitlines()


@pytest.fixture(scope="module")
def fuzz_host(tmp_path_factory) -> Path:
    return compile_host(HOSTS / "fuzz.c", tmp_path_factory.mktemp("fuzz") / "fuzz")


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name", MODELS)
def test_no_fmi_call_and_no_mutated_state_crashes_an_fmu(fmus, fuzz_host, name, version):
    _, token, binary = fmus[name, version]
    calls, mutations = fuzz(fuzz_host, binary, token, version, MUTATIONS[name])
    accepted = int(mutations.split()[-1])
    assert int(calls.split()[1]) > 10 * MUTATIONS[name]
    # a CRC recomputed over a changed value is accepted when the value is admissible; a broken envelope never
    assert mutations.startswith(f"mutations {MUTATIONS[name]} ") and 0 < accepted < 0.9 * MUTATIONS[name]


# -- the sanitizers ------------------------------------------------------------------------------
def sanitized_binary(fmu: Path, name: str, out: Path) -> Path:
    """The FMU's sources/ compiled with the sanitizers into out/<name>.so, a file at a time in parallel
    (warnings are the normal build's business)."""
    sources = Path(extract(str(fmu))) / "sources"
    flags = ["-std=c99", *SANITIZE, "-ffp-contract=off", "-fPIC", "-w", "-I", str(sources)]

    def compile_one(source: Path) -> str:
        subprocess.run(["cc", *flags, "-c", str(source), "-o", str(out / f"{source.stem}.o")], check=True)
        return str(out / f"{source.stem}.o")

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        objects = list(pool.map(compile_one, sorted(sources.glob("*.c"))))
    binary = out / f"{name}.so"
    subprocess.run(["cc", *SANITIZE, "-shared", *objects, "-o", str(binary), "-lm"], check=True)
    return binary


class SanitizedBinaries(dict):
    """{(model, version): the FMU's binary built with the sanitizers}, each built when first asked for
    (so that a test's set-up builds only what it runs)."""

    def __init__(self, fmus, out: Path):
        super().__init__()
        self.fmus, self.out = fmus, out

    def __missing__(self, key: tuple[str, int]) -> Path:
        directory = self.out / f"{key[0]}_fmi{key[1]}"
        directory.mkdir()
        self[key] = sanitized_binary(self.fmus[key][0], key[0], directory)
        return self[key]


@pytest.fixture(scope="module")
def sanitized(fmus, tmp_path_factory) -> SanitizedBinaries:
    return SanitizedBinaries(fmus, tmp_path_factory.mktemp("sanitized"))


@pytest.fixture(scope="module")
def sanitized_hosts(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("sanitized_hosts")
    return {source.stem: compile_host(source, out / source.stem, SANITIZE)
            for source in (HOSTS / "fuzz.c", HOSTS / "host.c", HOSTS / "closed_loop.c")}


def sanitizer_env() -> dict[str, str]:
    return {**os.environ, **SANITIZER_ENV}


def clean(result: subprocess.CompletedProcess) -> None:
    """The run ended normally and no sanitizer reported anything."""
    report = result.stderr[-4000:]
    assert result.returncode == 0, f"exit code {result.returncode}:\n{report}"
    assert "runtime error" not in result.stderr and "AddressSanitizer" not in result.stderr, report


@pytest.mark.needs("sanitizers")
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name", MODELS)
def test_the_fuzzing_host_finds_nothing_under_the_sanitizers(fmus, sanitized, sanitized_hosts, name, version):
    result = subprocess.run([str(sanitized_hosts["fuzz"]), str(version), str(sanitized[name, version]),
                             fmus[name, version][1], "11", str(MUTATIONS[name] // 4)], capture_output=True, text=True,
                            env=sanitizer_env())
    clean(result)
    assert result.stdout.splitlines()[-1].startswith(f"mutations {MUTATIONS[name] // 4} accepted ")


@pytest.mark.needs("sanitizers")
@pytest.mark.parametrize("version, mode", [(2, "cs"), (2, "me"), (2, "state"), (3, "cs"), (3, "me"), (3, "twin")])
def test_the_plant_hosts_runs_find_nothing_under_the_sanitizers(fmus, sanitized, sanitized_hosts, version, mode):
    fmu, token, _ = fmus["USVPlant", version]
    vrs = {v.name: v.valueReference for v in read_model_description(str(fmu)).modelVariables}
    plant = (str(sanitized["USVPlant", version]), token, vrs)
    result = subprocess.run(plant_host.host_command(sanitized_hosts["host"], plant, version, mode, 0.1, 2.0),
                            capture_output=True, text=True, env=sanitizer_env())
    clean(result)
    lines = result.stdout.splitlines()
    if mode == "state":  # restored exactly; every damaged state refused
        rejected, tried = lines[2].split()[1::2]
        assert lines[0] == lines[1] and rejected == tried
    else:
        assert lines[-1] == "errors 0"


@pytest.mark.needs("sanitizers")
@pytest.mark.parametrize("version, mode, controller, T", [(2, "state", closed_loop.SINE, 2.0),
                                                          (3, "log", closed_loop.SINE, 2.0),
                                                          (2, "state", closed_loop.BEST, 20.0)])
def test_the_closed_loop_finds_nothing_under_the_sanitizers(fmus, sanitized, sanitized_hosts, version, mode,
                                                            controller, T):
    units = {version: {}}
    for name in ("USVPlant", "USVController"):
        fmu, token, _ = fmus[name, version]
        vrs = {v.name: v.valueReference for v in read_model_description(str(fmu)).modelVariables}
        units[version][name] = (str(sanitized[name, version]), token, vrs)
    result = subprocess.run(closed_loop.command(sanitized_hosts["closed_loop"], units, version, mode, T,
                                                controller=controller), capture_output=True, text=True,
                            env=sanitizer_env())
    clean(result)
    assert result.stdout.splitlines()[-1] == "errors 0"
