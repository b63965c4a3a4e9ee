"""The `usv-cosim` command line on a toy scenario (test FMUs)."""
from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from test_orchestrator_scenario import write

from orchestrator import cli
from orchestrator.report import files as results
from orchestrator.report.plots import PLOTS


def test_run_writes_results_and_prints_the_table(tmp_path, test_fmus, capsys):
    scenario = write(tmp_path, test_fmus, top='default_variant = "fast"')
    out = tmp_path / "run"
    rc = cli.main(["run", str(scenario), "--out", str(out), "--set", "controller.x_target=2",
                   "--set", "stop_time=0.5"])
    printed = capsys.readouterr().out
    assert rc == 0
    assert "| metric | fast |" in printed and "| peak_tau_u |" in printed
    t, outputs = results.read_csv(out / "results.csv")
    assert t[-1] == pytest.approx(0.5)
    assert outputs["controller.x_ref"][-1] == 2.0  # the --set reached the FMU
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["status"] == "ok" and doc["variant"] == "fast"
    assert doc["metrics"]["peak_tau_u"] == pytest.approx(4.0 * 3.0)  # gain 4 * (2 - (-1))
    assert all((out / name).is_file() for name in PLOTS)


def test_compare_runs_every_variant_and_plot_redraws(tmp_path, test_fmus, capsys):
    scenario = write(tmp_path, test_fmus, plant_extra="", top="")
    text = scenario.read_text() + '\n[variants.slow]\ncontroller.gain = 0.5\n'
    scenario.write_text(text)
    out = tmp_path / "cmp"
    assert cli.main(["compare", str(scenario), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| metric | fast | slow |" in printed
    assert (out / "fast" / "results.csv").is_file() and (out / "slow" / "results.csv").is_file()
    assert "| metric | fast | slow |" in (out / "metrics.md").read_text()
    for name in PLOTS:
        (out / name).unlink()
    assert cli.main(["plot", str(out)]) == 0
    assert all((out / name).is_file() for name in PLOTS)


def test_fmu_option_swaps_the_plant_file(tmp_path, test_fmus, capsys):
    scenario = write(tmp_path, test_fmus, plant="missing.fmu")
    rc = cli.main(["run", str(scenario), "--out", str(tmp_path / "o"), "--fmu", f"plant={test_fmus['ToyPlant']}"])
    assert rc == 0


@pytest.mark.parametrize("argv_tail, message", [
    (["--variant", "nope"], "has no variant 'nope'; variants: fast"),
    (["--set", "controller.gian=1"], "nearest: gain"),
    (["--set", "step_size=0"], "step_size must be positive"),
    (["--set", "oops"], "--set 'oops': expected KEY=VALUE"),
])
def test_errors_are_one_message_with_exit_code_2(tmp_path, test_fmus, capsys, argv_tail, message):
    scenario = write(tmp_path, test_fmus)
    rc = cli.main(["run", str(scenario), "--out", str(tmp_path / "o"), *argv_tail])
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err and "Traceback" not in err
    assert err.count("\n") == 1


def test_failed_run_exits_1_and_names_the_fmu(tmp_path, test_fmus, capsys):
    scenario = tmp_path / "faulty.toml"
    scenario.write_text(
        f'connections = []\n[experiment]\nstop_time = 1.0\nstep_size = 0.1\n'
        f'[[fmus]]\nname = "bad"\nfmu = "{test_fmus["Faulty"].as_posix()}"\n'
    )
    rc = cli.main(["run", str(scenario), "--out", str(tmp_path / "o")])
    assert rc == 1
    assert "FMU instance 'bad' (Faulty.fmu) returned Fatal" in capsys.readouterr().err
    assert (tmp_path / "o" / "results.csv").is_file()


def test_info_and_validate(test_fmus, capsys):
    assert cli.main(["info", str(test_fmus["OtherUSV"])]) == 0
    assert "north" in capsys.readouterr().out
    rc = cli.main(["validate", str(test_fmus["ToyPlant"]), "--contract", "USVPlant"])
    printed = capsys.readouterr().out
    assert rc == 1 and "problem" in printed  # pythonfmu omits InitialUnknowns: fmpy reports it


def test_every_command_has_help_with_an_example(capsys):
    for command in ("run", "compare", "plot", "validate", "info", "sweep"):
        with pytest.raises(SystemExit) as exit_:
            cli.main([command, "--help"])
        assert exit_.value.code == 0
        assert "example: usv-cosim " + command in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["run", "{dir}"], "scenario file '{dir}' is a folder, not a file: give the path of a .toml scenario file"),
    (["run", "{scenario}", "--fmu", "plant={dir}"], "is a folder, not a file: give an existing .fmu path"),
    (["run", "{scenario}", "--out", "{file}"], "output folder '{file}': '{file}' is a file, not a folder"),
    (["compare", "{scenario}", "--out", "{file}/sub"], "'{file}' is a file, not a folder: give another --out"),
    (["info", "{file}"], "cannot read FMU '{file}' (File is not a zip file): give an FMU file"),
    (["validate", "{file}"], "cannot read FMU '{file}'"),
    (["info", "{fmi1_fmu}"], "is an FMI 1.0 FMU: usv-cosim runs FMI 2.0 and 3.0 FMUs (export the model as one)"),
    (["plot", "{dir}/absent"], "results folder '{dir}/absent' does not exist"),
    (["plot", "{dir}", "--out", "{file}"], "output folder '{file}'"),
    (["plot", "{garbled}"], "is not a usv-cosim results.csv (could not convert"),
    (["plot", "{dir}"], "metrics.json' is not valid JSON"),
    (["sweep", "{dir}"], "sweep file {dir} is a folder, not a file"),
])
def test_bad_paths_are_one_message_with_exit_code_2(tmp_path, test_fmus, capsys, argv, message):
    folder = tmp_path / "folder"
    folder.mkdir()
    garbled = tmp_path / "garbled"
    garbled.mkdir()
    (garbled / results.RESULTS_CSV).write_text("time,plant.x\n0.0,oops\n")
    (folder / results.RESULTS_CSV).write_text("time,plant.x\n0.0,1.0\n0.1,1.0\n")
    (folder / results.METRICS_JSON).write_text('{"signals": ')
    fmi1_fmu = tmp_path / "fmi1.fmu"
    with zipfile.ZipFile(fmi1_fmu, "w") as archive:
        archive.writestr("modelDescription.xml", '<fmiModelDescription fmiVersion="1.0" modelName="m" guid="{g}" '
                         'modelIdentifier="m" numberOfContinuousStates="0" numberOfEventIndicators="0">'
                         '<ModelVariables/></fmiModelDescription>')
    names = {"dir": str(folder), "file": str(tmp_path / "a_file.txt"), "garbled": str(garbled),
             "scenario": str(write(tmp_path, test_fmus)), "fmi1_fmu": str(fmi1_fmu)}
    (tmp_path / "a_file.txt").write_text("not an FMU, not a folder\n")
    rc = cli.main([a.format(**names) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert message.format(**names) in err and "Traceback" not in err
    assert err.count("\n") == 1


def test_the_cli_runs_as_a_module():
    proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.startswith("usage: usv-cosim"), proc.stderr


def test_a_reader_that_leaves_early_ends_the_command_quietly():
    # `usv-cosim scenarios | head -1`: the pipe closes after the first line
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "scenarios"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # before it writes: its first write finds no reader
    stderr = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 128 + 13  # as a process killed by SIGPIPE
    assert stderr == ""


def test_the_shipped_scenarios_are_listed_and_copied_with_a_sweeps_base(tmp_path, capsys):
    assert cli.main(["scenarios"]) == 0
    names = {line.split()[0] for line in capsys.readouterr().out.splitlines()[:-2] if line}
    assert {"case1_line", "case2_hil", "sweep_wave"} <= names
    assert cli.main(["scenarios", "copy", "sweep_wave", str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["case2_sine.toml", "sweep_wave.toml"]
    assert cli.main(["scenarios", "copy", "nope"]) == 2
    assert "no shipped scenario or sweep 'nope'" in capsys.readouterr().err


def test_a_copied_sweep_keeps_the_layout_and_the_waypoint_files_it_names(tmp_path):
    """sweep_missions names its base scenario in missions/ and the waypoint files beside it: the copy
    holds all of them where the sweep looks, so each of its cases finds its mission in the copy."""
    from orchestrator.spec.scenario import load_scenario
    from orchestrator.spec.sweep import load_sweep
    assert cli.main(["scenarios", "copy", "sweep_missions", str(tmp_path)]) == 0
    sweep = load_sweep(tmp_path / "sweep_missions.toml")
    missions = next(axis for axis in sweep.axes if axis.parameters == ("controller.trajectory_file",)).values
    copied = {p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file()}
    assert copied == {"sweep_missions.toml", "missions/mission.toml", *(f"missions/{m}" for m in missions)}
    base = load_scenario(sweep.scenario).with_files_found()
    assert Path(base.instance("controller").parameters["trajectory_file"]).is_relative_to(tmp_path)


def test_fmu_option_takes_a_file_from_here_or_a_built_in_name(tmp_path, monkeypatch):
    """`--fmu NAME=PATH`: an existing file (relative to the working directory) becomes its absolute
    path; anything else is kept as given, so a built-in name resolves as in the scenario file."""
    import argparse

    from orchestrator.cli.run import scenario_and_overrides
    fmu = tmp_path / "mine.fmu"
    fmu.write_bytes(b"")
    monkeypatch.chdir(tmp_path)
    args = argparse.Namespace(scenario="case1_line", fmu=["plant=mine.fmu", "controller=native/fmi2/USVController"],
                              set=None)
    sc, _ = scenario_and_overrides(args)
    assert sc.instance("plant").fmu == str(fmu.resolve())
    assert sc.instance("controller").fmu == "native/fmi2/USVController"
