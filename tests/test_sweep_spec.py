"""Sweep files: validation messages, grid and seeded random expansion, case keys."""
from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator.sweep_exec import MANIFEST, check_manifest
from orchestrator.report.sweep_plots import metric_unit
from orchestrator.spec.sweep import NO_WORKER_TIMEOUT, SweepError, case_key, expand, load_sweep

BASE = 'scenario = "scenario.toml"\n'
GRID = BASE + """
seed = 3
[set]
stop_time = 5.0
[[axis]]
variant = ["proposed", "method_I"]
[[axis]]
parameter = "plant.dist_v_amp"
values = [0.0, 1.0, 2.0]
[[axis]]
name = "mass"
parameters = ["plant.m11", "plant.m22"]
scale = "factor"
values = [0.5, 2.0]
"""
NOMINAL = {"plant.m11": 25.8, "plant.m22": 33.8}


def write(tmp_path: Path, text: str) -> Path:
    (tmp_path / "scenario.toml").write_text("name = 'dummy'\n")
    path = tmp_path / "sweep.toml"
    path.write_text(text)
    return path


def nominal(parameter, variant):
    return NOMINAL[parameter]


def test_grid_is_the_product_with_factors_on_nominal_values(tmp_path):
    sweep = load_sweep(write(tmp_path, GRID))
    cases = expand(sweep, nominal)
    assert len(cases) == 2 * 3 * 2
    assert [c.index for c in cases] == list(range(12))
    first, last = cases[0], cases[-1]
    assert first.variant == "proposed" and last.variant == "method_I"
    assert first.overrides == {"stop_time": 5.0, "plant.dist_v_amp": 0.0, "plant.m11": 0.5 * 25.8, "plant.m22": 0.5 * 33.8}
    assert last.labels == {"variant": "method_I", "plant.dist_v_amp": 2.0, "mass": 2.0}
    assert len({c.key for c in cases}) == 12
    assert sweep.summary.group == "variant" and sweep.summary.amplitude == "plant.dist_v_amp"


def test_random_axes_are_seeded_and_shared_across_grid_points(tmp_path):
    text = BASE + """
seed = 11
samples = 5
[[axis]]
variant = ["a", "b"]
[[axis]]
parameter = "plant.y0"
uniform = [-2.0, 2.0]
[[axis]]
parameter = "plant.dist_u_bias"
normal = [5.0, 1.0]
"""
    cases = expand(load_sweep(write(tmp_path, text)), nominal)
    again = expand(load_sweep(write(tmp_path, text)), nominal)
    assert [c.overrides for c in cases] == [c.overrides for c in again]
    y0 = [c.overrides["plant.y0"] for c in cases]
    assert all(-2.0 <= y < 2.0 for y in y0) and len(set(y0)) == 5
    # sample s of variant "a" and of variant "b" see the same random conditions
    assert y0[:5] == y0[5:]
    other = expand(load_sweep(write(tmp_path, text.replace("seed = 11", "seed = 12"))), nominal)
    assert [c.overrides["plant.y0"] for c in other] != y0


def test_case_key_depends_on_parameters_not_on_their_order():
    assert case_key("p", {"a": 1.0, "b": 2.0}) == case_key("p", {"b": 2.0, "a": 1.0})
    assert case_key("p", {"a": 1.0}) != case_key("p", {"a": 1.0000000001})
    assert case_key("p", {"a": 1.0}) != case_key("q", {"a": 1.0})
    assert len(case_key(None, {})) == 16


@pytest.mark.parametrize("text, message", [
    ("seed = 1\n[[axis]]\nparameter='plant.m11'\nvalues=[1.0]\n", "missing 'scenario"),
    (BASE + "colour = 1\n[[axis]]\nparameter='plant.m11'\nvalues=[1.0]\n", "unknown key(s) colour; allowed: axis"),
    (BASE, "no [[axis]]"),
    (BASE + "[[axis]]\nparameter='m11'\nvalues=[1.0]\n", "'m11' is not a parameter"),
    (BASE + "[[axis]]\nparameter='plant.m11'\n", "exactly one of 'values"),
    (BASE + "[[axis]]\nparameter='plant.m11'\nvalues=[]\n", "give at least one value"),
    (BASE + "[[axis]]\nparameter='plant.m11'\nuniform=[2.0, 1.0]\n", "low must be below high"),
    (BASE + "[[axis]]\nparameter='plant.m11'\nnormal=[1.0, 0.0]\n", "standard deviation must be positive"),
    (BASE + "[[axis]]\nparameter='plant.m11'\nvalues=[1.0]\nscale='percent'\n", "scale = 'percent'"),
    (BASE + "[[axis]]\nparameters=['plant.m11', 'plant.m22']\nvalues=[1.0]\n", "needs a 'name'"),
    (BASE + "[set]\n'plant.m11' = 1.0\n[[axis]]\nparameter='plant.m11'\nvalues=[2.0]\n", "set by both [set]"),
    (BASE + "samples = 3\n[[axis]]\nparameter='plant.m11'\nvalues=[2.0]\n", "no random axis"),
    (BASE + "[[axis]]\nvariant=['a']\n[[axis]]\nvariant=['b']\nname='v2'\n", "more than one variant axis"),
    (BASE + "[[axis]]\nparameter='plant.m11'\nvalues=[1.0]\n[summary]\ngroup='method'\n", "group = 'method' is not an axis"),
    ('scenario = "nowhere.toml"\n[[axis]]\nparameter="plant.m11"\nvalues=[1.0]\n', "nowhere.toml does not exist"),
])
def test_bad_sweep_files_name_the_problem(tmp_path, text, message):
    with pytest.raises(SweepError) as info:
        load_sweep(write(tmp_path, text))
    assert message in str(info.value)


def test_no_worker_timeout_is_60_s_unless_the_sweep_file_sets_it(tmp_path):
    assert load_sweep(write(tmp_path, GRID)).no_worker_timeout == NO_WORKER_TIMEOUT == 60.0
    assert load_sweep(write(tmp_path, "no_worker_timeout = 5\n" + GRID)).no_worker_timeout == 5.0


@pytest.mark.parametrize("value", ["0", "-1.0", "inf", "nan", "'60'", "true"])
def test_no_worker_timeout_must_be_a_finite_number_of_seconds(tmp_path, value):
    with pytest.raises(SweepError) as info:
        load_sweep(write(tmp_path, f"no_worker_timeout = {value}\n" + GRID))
    assert "sweep.toml: no_worker_timeout = " in str(info.value)
    assert "give the seconds a sweep waits for a Dask worker, a finite number > 0 (default 60)" in str(info.value)


def test_repeated_values_are_rejected_at_expansion(tmp_path):
    sweep = load_sweep(write(tmp_path, BASE + "[[axis]]\nparameter='plant.m11'\nvalues=[1.0, 1.0]\n"))
    with pytest.raises(SweepError, match="cases 0 and 1 have the same parameters"):
        expand(sweep, nominal)


def test_missing_sweep_file_is_named(tmp_path):
    with pytest.raises(SweepError, match="absent.toml does not exist"):
        load_sweep(tmp_path / "absent.toml")


def test_shipped_monte_carlo_sweep_draws_the_same_conditions_for_both_methods():
    sweep = load_sweep(Path(__file__).resolve().parents[1] / "scenarios" / "sweep_montecarlo.toml")
    cases = expand(sweep, nominal)
    assert len(cases) == 32
    proposed = [c.overrides for c in cases if c.variant == "proposed"]
    method_i = [c.overrides for c in cases if c.variant == "method_I"]
    assert proposed == method_i and len({o["plant.y0"] for o in proposed}) == 16
    assert all(-4.0 <= o["plant.x0"] < 0.0 and 0.1 <= o["plant.dist_u_omega"] < 0.4 for o in proposed)


@pytest.mark.parametrize("metric, label", [("rms_position_error", " [m]"), ("observer_rms_error_u", " [N]"),
                                           ("peak_tau_r", " [N.m]"), ("solver_failures", "")])
def test_summary_axis_label_carries_the_metric_unit(metric, label):
    assert metric_unit(metric) == label


def test_corrupt_manifest_is_named_with_the_fix(tmp_path):
    sweep = load_sweep(write(tmp_path, GRID))
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / MANIFEST).write_text("{")
    with pytest.raises(SweepError, match=r"sweep.json is not valid JSON .*give another --out"):
        check_manifest(tmp_path / "out", sweep)
