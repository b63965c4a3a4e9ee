"""Every variant of `compare` and every case of a sweep is checked before the first one runs
(docs/sweeps.md); a failed case carries no metric values."""
from __future__ import annotations

from pathlib import Path

import pytest
from test_orchestrator_input_checks import one_line_error
from test_orchestrator_scenario import write

from orchestrator.spec.sweep import expand, load_sweep
from orchestrator.sweep_exec import case_record, table_rows

CASE1 = Path(__file__).resolve().parents[1] / "scenarios" / "case1_line.toml"
SHORT = f'scenario = "{CASE1.as_posix()}"\nvariant = "proposed"\n[set]\nstop_time = 1.0\nt_settle = 0.0\n'


def test_compare_checks_every_variant_before_running_the_first(tmp_path, test_fmus, capsys):
    scenario = write(tmp_path, test_fmus)
    scenario.write_text(scenario.read_text() + "[variants.typo]\ncontroller.gian = 1.0\n")
    one_line_error(capsys, ["compare", str(scenario), "--out", str(tmp_path / "cmp")],
                   "parameter controller.gian: FMU instance 'controller' (ToyController) has no parameter/input 'gian'")
    assert not (tmp_path / "cmp").exists()  # the variant `fast` before it did not run


@pytest.mark.parametrize("axis, message", [
    ('parameter = "controller.Np"\nvalues = [10, 2.5]', "case 1 (controller.Np = 2.5): controller.Np is Integer: "
                                                        "give an integer, not 2.5"),
    ('parameter = "step_size"\nvalues = [0.1, 0.3]', "case 1 (step_size = 0.3): scenario 'case1_line': the run (1.0 s) "
                                                     "is not a whole number of steps of 0.3 s"),
    ('parameter = "controller.Np"\nvalues = [10, 4294967306]', "case 1 (controller.Np = 4294967306): controller.Np = "
                                                               "4294967306 is out of range"),
], ids=["integer", "step", "int32"])
def test_sweep_checks_every_axis_value_before_any_case_runs(tmp_path, capsys, axis, message):
    path = tmp_path / "sweep.toml"
    path.write_text(SHORT + f"[[axis]]\n{axis}\n")
    one_line_error(capsys, ["sweep", str(path), "--out", str(tmp_path / "out")], message)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, message", [
    ('[[axis]]\nparameter = "plant.y0"\nvalues = [0.0]\n[summary]\nmetric = "nope"\n',
     "[summary]: metric = 'nope' is not a metric; known:"),
    ('[[axis]]\nparameter = "plant.y0"\nvalues = [0.0]\n[summary]\nmetric = "rms_position_eror"\n',
     "nearest: rms_position_error"),
    ('[[axis]]\nname = "case"\nparameter = "plant.y0"\nvalues = [0.0, 1.0]\n',
     "an axis is named 'case', a column the result table fills itself (case, key, variant, sample, status,"),
    ('[[axis]]\nname = "variant"\nparameter = "plant.y0"\nvalues = [0.0, 1.0]\n', "an axis is named 'variant'"),
    ('[[axis]]\nname = "rms_position_error"\nparameter = "plant.y0"\nvalues = [0.0, 1.0]\n',
     "axis 'rms_position_error' has the name of a metric column of the result table"),
], ids=["metric", "metric-typo", "case", "variant", "metric-axis"])
def test_sweep_summary_metric_and_axis_names_are_checked(tmp_path, capsys, text, message):
    path = tmp_path / "sweep.toml"
    path.write_text(SHORT + text)
    one_line_error(capsys, ["sweep", str(path), "--out", str(tmp_path / "out")], message)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", ["0", "-5", "inf"])
def test_no_worker_timeout_option_is_checked_before_any_case_runs(tmp_path, capsys, value):
    path = tmp_path / "sweep.toml"
    path.write_text(SHORT + '[[axis]]\nparameter = "plant.y0"\nvalues = [0.0]\n')
    one_line_error(capsys, ["sweep", str(path), "--no-worker-timeout", value, "--out", str(tmp_path / "out")],
                   f"--no-worker-timeout = {float(value)!r}: give the seconds a sweep waits for a Dask worker")
    assert not (tmp_path / "out").exists()


def test_a_failed_case_carries_no_metric_values(tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_text(SHORT + '[[axis]]\nparameter = "plant.y0"\nvalues = [0.0, 1.0]\n')
    sweep = load_sweep(path)
    cases = expand(sweep, nominal=None)
    partial = {"rms_position_error": 0.0, "wall_time": 0.5}
    failed = case_record(cases[0], {"status": "failed", "error": "FMU exploded", "metrics": partial})
    ok = case_record(cases[1], {"status": "ok", "error": "", "metrics": {"rms_position_error": 0.1, "wall_time": 1.0}})
    assert failed["metrics"] == {"rms_position_error": None, "wall_time": None}
    columns, rows = table_rows(sweep, cases, {failed["key"]: failed, ok["key"]: ok})
    assert rows[0]["status"] == "failed" and rows[0]["rms_position_error"] is None
    assert rows[1]["rms_position_error"] == 0.1 and rows[1]["wall_time"] == 1.0
