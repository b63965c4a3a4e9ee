"""Sweeps of real co-simulations through the FMUs on a local 2-process Dask cluster
(short runs: 4 s of simulated time a case)."""
from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path

import cloudpickle
import pytest
from distributed import Client, LocalCluster
from fmpy import read_model_description

from orchestrator.cli import main as cli_main
from orchestrator.fmi import resolve_fmu
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import load_scenario
from orchestrator.sweep import check_cases, run_sweep, scenario_nominal
from orchestrator.sweep_exec import RECORDS, local_cluster
from orchestrator.spec.sweep import SweepError, expand, load_sweep

# The workers cannot import this test module: ship its functions by value.
cloudpickle.register_pickle_by_value(sys.modules[__name__])

CASE1 = Path(__file__).resolve().parents[1] / "scenarios" / "case1_line.toml"
SHORT = "[set]\nstop_time = 4.0\nt_settle = 2.0\n"
# wall-clock measurements differ from run to run; every other metric must agree exactly
TIMING = ("wall_time", "run_speed", "solve_time_median", "solve_time_p95", "solve_time_max")


def write_sweep(tmp_path: Path, axes: str) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(f'scenario = "{CASE1.as_posix()}"\nvariant = "proposed"\n' + SHORT + axes)
    return path


def deterministic(metrics: dict) -> dict:
    return {k: float(v) for k, v in metrics.items() if k not in TIMING}


def test_sweep_on_two_workers_matches_one_by_one_and_resumes(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, """
[[axis]]
variant = ["proposed", "method_I"]
[[axis]]
name = "mass_factor"
parameters = ["plant.m11", "plant.m22", "plant.m33"]
scale = "factor"
values = [1.0, 1.2]
"""))
    with local_cluster(2) as cluster, Client(cluster) as client:
        result = run_sweep(sweep, tmp_path / "out", scheduler=cluster.scheduler_address)
        workers = client.run(worker_state)
    assert result.ran == 4 and result.failed == 0
    pids = {r["worker_pid"] for r in result.rows}
    assert len(pids) == 2 and os.getpid() not in pids  # two worker processes did the work
    assert pids == {pid for pid, _, _ in workers.values()}
    assert all(has_fmpy for _, has_fmpy, _ in workers.values())  # imported by the cases
    assert len({folder for _, _, folder in workers.values()}) == 2  # each extracted the FMUs

    base = load_scenario(CASE1)
    for row in result.rows:
        case_overrides = next(rec for rec in _records(tmp_path / "out") if rec["key"] == row["key"])["overrides"]
        alone = run_scenario(base, variant=row["variant"], overrides=case_overrides)
        assert alone.status == "ok"
        expected = deterministic(alone.metrics)
        assert {k: float(row[k]) for k in expected} == pytest.approx(expected, rel=1e-12, nan_ok=True)
    assert float(result.rows[2]["rms_position_error"]) != float(result.rows[0]["rms_position_error"])

    again = run_sweep(sweep, tmp_path / "out", workers=2)
    assert again.ran == 0 and again.resumed == 4
    assert len(_records(tmp_path / "out")) == 4


def test_failing_case_is_reported_and_the_others_finish(tmp_path, capsys):
    path = write_sweep(tmp_path, """
[[axis]]
name = "mass_factor"
parameter = "plant.m11"
scale = "factor"
values = [1.0, -1.0, 0.9]
""")
    assert cli_main(["sweep", str(path), "--workers", "2", "--out", str(tmp_path / "out")]) == 0
    assert "3 cases: 3 run, 0 resumed, 1 failed" in capsys.readouterr().out
    with (tmp_path / "out" / "results.csv").open() as f:
        rows = {float(r["mass_factor"]): r for r in csv.DictReader(f)}
    assert rows[-1.0]["status"] == "failed" and "m11" in rows[-1.0]["error"]
    for factor in (1.0, 0.9):
        assert rows[factor]["status"] == "ok" and rows[factor]["error"] == ""
        assert float(rows[factor]["rms_position_error"]) >= 0.0


def test_a_sweep_on_a_cluster_without_workers_ends_with_its_cases_failed(tmp_path, capsys):
    path = write_sweep(tmp_path, '[[axis]]\nparameter = "plant.y0"\nvalues = [0.0, 1.0]\n')
    path.write_text("no_worker_timeout = 600.0\n" + path.read_text())  # the option overrides it
    with LocalCluster(n_workers=0, dashboard_address=None) as cluster:
        rc = cli_main(["sweep", str(path), "--scheduler", cluster.scheduler_address, "--no-worker-timeout", "1",
                       "--out", str(tmp_path / "out")])
    assert rc == 0  # as for any sweep with failed cases
    assert "2 cases: 2 run, 0 resumed, 2 failed" in capsys.readouterr().out
    with (tmp_path / "out" / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [float(r["plant.y0"]) for r in rows] == [0.0, 1.0]
    for row in rows:
        assert row["status"] == "failed" and row["error"].startswith("no Dask worker for 1 s: the cluster lost its workers")
    assert (tmp_path / "out" / "summary.png").stat().st_size > 0


def worker_state() -> tuple[int, bool, str]:
    """In a worker: its pid, whether fmpy is imported, its extraction of USVPlant.fmu."""
    from orchestrator import fmi as fmu

    return os.getpid(), "fmpy" in sys.modules, fmu.extracted_dir(fmu.resolve_fmu("USVPlant"))


def _records(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / RECORDS).read_text().splitlines()]


def test_shipped_robustness_sweep_is_methods_by_amplitude_by_mass_mismatch():
    sweep = load_sweep(CASE1.parent / "sweep_robustness.toml")
    cases = expand(sweep, scenario_nominal(sweep))
    check_cases(sweep, cases)  # every variant and parameter exists in the scenario's FMUs
    assert len(cases) >= 48
    assert {c.variant for c in cases} == {"proposed", "method_I", "method_II", "method_III"}
    assert {c.overrides["plant.dist_v_amp"] for c in cases} == {0.0, 1.0, 2.0, 3.0}
    assert {round(c.overrides["plant.m11"], 9) for c in cases} == {round(f * 25.8, 9) for f in (0.5, 1.0, 2.0)}
    # plant-model mismatch: the controller keeps its nominal model
    assert not any(k.startswith("controller.") for c in cases for k in c.overrides)


@pytest.mark.parametrize("axis, message", [
    ('variant = ["proposed", "method_IV"]', "has no variant 'method_IV'; variants: proposed, method_I"),
    ('parameter = "plant.m12"\nvalues = [1.0]', "has no parameter/input 'm12'; nearest: m22, m11"),
])
def test_unknown_variant_or_parameter_is_refused_before_any_case_runs(tmp_path, capsys, axis, message):
    path = tmp_path / "sweep.toml"
    path.write_text(f'scenario = "{CASE1.as_posix()}"\n[[axis]]\n{axis}\n')
    assert cli_main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_factor_nominal_comes_from_the_scenario_else_from_the_fmu(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, '[[axis]]\nparameter = "controller.kappa"\nvalues = [1.0]\n'))
    nominal = scenario_nominal(sweep)
    starts = {v.name: v.start for v in read_model_description(str(resolve_fmu("USVController"))).modelVariables}
    assert "kappa" not in load_scenario(CASE1).instance("controller").parameters
    assert nominal("controller.kappa", "proposed") == float(starts["kappa"])
    assert nominal("plant.x0", "proposed") == load_scenario(CASE1).instance("plant").parameters["x0"]
    assert nominal("step_size", None) == load_scenario(CASE1).experiment.step_size
    with pytest.raises(SweepError, match="is not a number: a factor cannot scale it"):
        nominal("controller.method", "method_I")
