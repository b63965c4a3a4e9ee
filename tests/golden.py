"""Golden runs: short runs of the shipped scenarios whose results.csv is committed in
tests/data/golden/<name>.csv, and the comparison that pins their behaviour, not a CPU.

What cannot differ between machines is compared exactly: the header, the row count, the time
column and the Integer, Boolean and Enumeration outputs (the FMUs' model descriptions say which).
Every Real column may differ in its last bits where BLAS kernels (OpenBLAS picks them per CPU)
or library versions differ; it is compared to REL_TOL of the column's largest magnitude (at least
ABS_FLOOR). Runs with a quantising link (`quantum`) see a last-bit difference flip one quantum of
a measurement, which the loop then carries; their Real columns are compared to QUANTUM_TOL of the
column's largest magnitude instead: a 1 % change of the quantum (a flip of many quanta) moved
no column of the HIL run more than 0.34 % of its largest magnitude, a one-step delay moves them
by 100 % and more (tests/test_golden_runs.py shows that it fails).

The wall-clock column `controller.solve_time` is left out. `python -m tests.golden` records the
golden files of the current code (a deliberate change of behaviour; say why in the commit);
`python -m tests.golden --check` compares every run and prints the differences as JSON.
"""
from __future__ import annotations

import copy
import json
import sys
import tomllib
from pathlib import Path

import numpy as np

from orchestrator import fmi
from orchestrator.report import files
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import parse_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
GOLDEN = Path(__file__).resolve().parent / "data" / "golden"
WALL_CLOCK = ("controller.solve_time",)
REL_TOL = 1e-6       # of a Real column's largest magnitude: far above last-bit differences
ABS_FLOOR = 1e-9     # for columns that stay near zero
QUANTUM_TOL = 1e-2   # of the column's largest magnitude, with a quantising link

# name: (scenario file, variant, stop time in s, event times moved to (s))
RUNS = {
    "case1_line-method_II": ("case1_line.toml", "method_II", 2.0, None),
    "case2_sine-proposed_sway": ("case2_sine.toml", "proposed_sway", 2.0, None),
    # links (delay, noise, quantisation) and the thrust-loss event, moved into the short run
    "case2_hil-proposed": ("case2_hil.toml", "proposed", 2.0, 0.5),
}


def short_run_data(name: str, **overrides) -> dict:
    """The scenario table of the short run `name` of RUNS; `overrides` set parameters of it
    (`controller__measurement_delay=1` sets controller.measurement_delay)."""
    file, _, stop, event_time = RUNS[name]
    data = copy.deepcopy(tomllib.loads((SCENARIOS / file).read_text()))
    data["experiment"]["stop_time"] = stop
    data["experiment"]["t_settle"] = 0.0  # the metrics window must lie in the run; results.csv ignores it
    for event in data.get("events", []):
        event["time"] = event_time
    for key, value in overrides.items():
        instance, parameter = key.split("__")
        next(f for f in data["fmus"] if f["name"] == instance).setdefault("parameters", {})[parameter] = value
    return data


def short_run(name: str, out_dir: Path, **overrides) -> Path:
    """Run the short run `name` (with `overrides`, see short_run_data) and write its results.csv
    into out_dir as `usv-cosim run` does; returns the file."""
    data = short_run_data(name, **overrides)
    result = run_scenario(parse_scenario(data, path=SCENARIOS / RUNS[name][0]), RUNS[name][1])
    assert result.status == "ok", result.error
    out_dir.mkdir(parents=True, exist_ok=True)
    files.write_csv(out_dir / files.RESULTS_CSV, result.time, result.outputs)
    return out_dir / files.RESULTS_CSV


def exact_columns(name: str) -> set[str]:
    """The `<instance>.<variable>` columns of run `name` whose type is Integer, Boolean or an
    Enumeration (both FMI versions), and the time column."""
    data = short_run_data(name)
    exact = {files.TIME_COLUMN}
    for unit in data["fmus"]:
        description = fmi.model_description(fmi.resolve_fmu(unit["fmu"], SCENARIOS))
        exact |= {f"{unit['name']}.{v.name}" for v in description.modelVariables
                  if v.type in ("Integer", "Boolean", "Enumeration", "Int32", "Int64", "UInt64")}
    return exact


def quantised(name: str) -> bool:
    """Whether run `name` has a link that quantises a measurement."""
    return any("quantum" in link for link in short_run_data(name).get("links", []))


def read(path: Path) -> tuple[list[str], np.ndarray]:
    """(column names without the wall-clock ones, values) of a results.csv."""
    header = path.read_text().split("\n", 1)[0].split(",")
    values = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    keep = [j for j, column in enumerate(header) if column not in WALL_CLOCK]
    return [header[j] for j in keep], values[:, keep]


def differences(name: str, results: Path, golden: Path | None = None) -> list[str]:
    """What in `results` differs from the golden file of run `name` beyond the tolerances
    (empty if nothing)."""
    columns, values = read(results)
    golden_columns, expected = read(golden or GOLDEN / f"{name}.csv")
    if columns != golden_columns:
        return [f"columns {columns} differ from the golden {golden_columns}"]
    if values.shape != expected.shape:
        return [f"{values.shape[0]} rows, the golden file has {expected.shape[0]}"]
    exact, rel_tol = exact_columns(name), QUANTUM_TOL if quantised(name) else REL_TOL
    problems = []
    for j, column in enumerate(columns):
        error = np.abs(values[:, j] - expected[:, j])
        tol = 0.0 if column in exact else max(rel_tol * np.max(np.abs(expected[:, j])), ABS_FLOOR)
        if np.max(error) > tol:
            k = int(np.argmax(error))
            problems.append(f"{column}: {values[k, j]!r} at row {k}, golden {expected[k, j]!r} "
                            f"(off {error[k]:.3g}, tolerance {tol:.3g})")
    return problems


def blas_kernels() -> list[str]:
    """The OpenBLAS kernels numpy and scipy run in this process (threadpoolctl)."""
    import threadpoolctl
    return sorted({str(lib.get("architecture")) for lib in threadpoolctl.threadpool_info()
                   if lib["internal_api"] == "openblas"})


def check_all() -> dict:
    """{"kernels": [...], "differences": {run: [...]}} of every golden run in this process."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        found = {run: differences(run, short_run(run, Path(tmp) / run)) for run in RUNS}
    return {"kernels": blas_kernels(), "differences": found}


if __name__ == "__main__" and sys.argv[1:] == ["--check"]:  # as tests/test_golden_runs.py runs it per kernel
    print(json.dumps(check_all()))
elif __name__ == "__main__":  # record the golden files of the current code
    GOLDEN.mkdir(parents=True, exist_ok=True)
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        for run in RUNS:
            columns, values = read(short_run(run, Path(tmp) / run))
            np.savetxt(GOLDEN / f"{run}.csv", values, delimiter=",", header=",".join(columns), comments="",
                       fmt=files.CSV_FORMAT)
            print(f"wrote {GOLDEN / f'{run}.csv'}")
