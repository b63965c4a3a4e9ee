"""What a run leaves on disk (docs/scenarios.md, "Output files"): the output folder is checked before
the first step, an earlier run's files are cleared (nothing else), results.csv is streamed
(the same bytes as written at the end), and `plot` refuses results with nothing to plot."""
from __future__ import annotations

import errno
import json
import os
import signal
import tempfile
from pathlib import Path

import golden
import numpy as np
import pytest
from test_orchestrator_input_checks import one_line_error
from test_orchestrator_interrupt import interrupt_when, rows, start, wait_until
from test_orchestrator_master import chain
from test_orchestrator_scenario import write

from orchestrator import cli
from orchestrator.report import files
from orchestrator.report.plots import PLOTS
from orchestrator.runner import run_scenario
from orchestrator.sim.recorder import Recorder

CASE1 = Path(__file__).resolve().parents[1] / "scenarios" / "case1_line.toml"


def test_a_folder_that_cannot_be_written_is_refused_before_the_first_step(tmp_path, test_fmus, capsys):
    scenario = write(tmp_path, test_fmus)
    one_line_error(capsys, ["run", str(scenario), "--out", "/sys/kernel"],  # exists; not writable, even by root
                   "output folder '/sys/kernel' is not writable (")
    one_line_error(capsys, ["compare", str(scenario), "--out", "/proc/self/results"],
                   "cannot create output folder '/proc/self/results' (No such file or directory): give another --out")


def test_a_run_into_an_earlier_runs_folder_clears_its_files_and_nothing_else(tmp_path, test_fmus):
    out = tmp_path / "run"
    first = run_scenario(chain(test_fmus, first="Faulty").with_overrides({"a.fail_at": 1e9}), out_dir=out)
    assert first.status == "ok" and all((out / name).is_file() for name in PLOTS)
    (out / "notes.txt").write_text("mine\n")
    (out / "mine").mkdir()
    (out / "mine" / "results.csv").write_text("kept\n")
    failed = run_scenario(chain(test_fmus, first="Faulty").with_overrides({"a.fail_at": 0.0}), out_dir=out)
    assert failed.status == "failed"
    left = sorted(p.name for p in out.iterdir())
    assert left == ["metrics.json", "mine", "notes.txt", "results.csv", "timing.csv", "timing.json", "timing.png"]
    assert json.loads((out / "metrics.json").read_text())["status"] == "failed"
    assert len(files.read_csv(out / "results.csv")[0]) == 1  # the failed run's one point, not the first run's
    assert (out / "mine" / "results.csv").read_text() == "kept\n"


def test_compare_clears_the_folders_of_variants_no_longer_in_the_scenario(tmp_path, test_fmus, capsys):
    scenario = write(tmp_path, test_fmus)
    text = scenario.read_text()
    scenario.write_text(text + "[variants.slow]\ncontroller.gain = 0.5\n")
    out = tmp_path / "cmp"
    assert cli.main(["compare", str(scenario), "--out", str(out)]) == 0
    (out / "slow" / "notes.txt").write_text("mine\n")
    (out / "other").mkdir()
    (out / "other" / "metrics.json").write_text('{"scenario": "another", "metrics": {}}\n')
    scenario.write_text(text)  # only `fast` now
    assert cli.main(["compare", str(scenario), "--out", str(out)]) == 0
    assert sorted(p.name for p in (out / "slow").iterdir()) == ["notes.txt"]
    assert (out / "other" / "metrics.json").is_file()
    assert "| fast |" in (out / "metrics.md").read_text() and "slow" not in (out / "metrics.md").read_text()
    assert cli.main(["plot", str(out)]) == 0  # overlays only `fast`
    capsys.readouterr()


def test_streamed_results_csv_is_byte_identical_to_writing_it_at_the_end(tmp_path, test_fmus):
    stop = 0.1 * (2 * Recorder.BLOCK + 7)  # three blocks, the last one short
    res = run_scenario(write(tmp_path, test_fmus, stop=round(stop, 1)), out_dir=tmp_path / "run")
    assert res.status == "ok" and len(res.time) == 2 * Recorder.BLOCK + 8
    files.write_csv(tmp_path / "at_end.csv", res.time, res.outputs)
    assert (tmp_path / "run" / "results.csv").read_bytes() == (tmp_path / "at_end.csv").read_bytes()
    assert not isinstance(res.outputs["plant.x"], np.memmap) and not res.outputs["plant.x"].flags.writeable


def test_usv_cosim_run_streams_the_golden_results_csv(tmp_path):
    res = run_scenario(CASE1, "method_II", {"stop_time": 2.0, "t_settle": 0.0}, out_dir=tmp_path)
    assert res.status == "ok"
    assert golden.differences("case1_line-method_II", tmp_path / files.RESULTS_CSV) == []


def test_a_killed_run_leaves_the_rows_it_computed(tmp_path):
    out = tmp_path / "run"
    proc = start(["run", str(CASE1), "--set", "stop_time=1000", "--out", str(out)])  # 10^4 steps: still running
    rc, _, _ = interrupt_when(proc, lambda: rows(out / files.RESULTS_CSV) > 0, sig=signal.SIGKILL)
    assert rc == -signal.SIGKILL
    doc = json.loads((out / files.METRICS_JSON).read_text())
    assert doc["status"] == "running" and "was killed" in doc["error"]
    # the rows the file system has: the kill can cut a block of Recorder.BLOCK rows while it is
    # written (a fresh-clone CI run kept 232 of the first 256), even within a row; the whole rows
    text = (out / files.RESULTS_CSV).read_text()
    whole = tmp_path / "whole.csv"
    whole.write_text(text[:text.rindex("\n") + 1])
    t, outputs = files.read_csv(whole)
    assert len(t) >= 1 and np.all(np.diff(t) > 0) and np.isfinite(outputs["plant.x"]).all()
    assert np.allclose(t, 0.1 * np.arange(len(t)))


@pytest.mark.parametrize("text, problem", [
    ("time,plant.x\n", "has no rows"),
    ("time\n0.0\n0.1\n", "has only the `time` column"),
    ("time,plant.x,plant.y\n0.0,nan,nan\n0.1,nan,nan\n", "holds no finite value (only NaN or inf)"),
], ids=["no-rows", "only-time", "only-nan"])
def test_plot_of_results_with_nothing_to_plot_is_refused(tmp_path, capsys, text, problem):
    run = tmp_path / "run"
    run.mkdir()
    (run / files.RESULTS_CSV).write_text(text)
    one_line_error(capsys, ["plot", str(run)], f"nothing to plot: {run / files.RESULTS_CSV} {problem}")
    assert not list(run.glob("*.png"))
    good = tmp_path / "good"
    good.mkdir()
    (good / files.RESULTS_CSV).write_text("time,plant.x,plant.y\n0.0,1.0,2.0\n0.1,1.5,2.5\n")
    assert cli.main(["plot", str(tmp_path)]) == 0  # a compare folder: the other run is plotted
    assert f"left out run: {run / files.RESULTS_CSV} {problem}" in capsys.readouterr().err
    assert all((tmp_path / name).is_file() for name in PLOTS)


def test_binary_results_csv_is_named(tmp_path, capsys):
    (tmp_path / files.RESULTS_CSV).write_bytes(b"time,plant.x\n\x00\xff\xfe")
    one_line_error(capsys, ["plot", str(tmp_path)], f"'{tmp_path / files.RESULTS_CSV}' is not a usv-cosim "
                                                    "results.csv: not UTF-8 text (byte 0xff at position ")


def test_a_second_run_into_a_folder_in_use_is_refused_and_the_first_keeps_its_files(tmp_path, capsys):
    out = tmp_path / "run"
    first = start(["run", str(CASE1), "--set", "stop_time=1000", "--out", str(out)])  # 10^4 steps: still running
    try:
        wait_until(first, lambda: rows(out / files.RESULTS_CSV) > 0)
        one_line_error(capsys, ["run", str(CASE1), "--set", "stop_time=30", "--out", str(out)],
                       f"output folder '{out}' is in use by another usv-cosim run, compare or sweep (which holds its "
                       "lock): wait for it to end, or give another --out")
        one_line_error(capsys, ["compare", str(CASE1), "--set", "stop_time=30", "--out", str(out)],
                       f"output folder '{out}' is in use by another usv-cosim run")
        sweep = tmp_path / "sweep.toml"
        sweep.write_text(f'scenario = "{CASE1.as_posix()}"\n[set]\nstop_time = 1.0\nt_settle = 0.0\n'
                         '[[axis]]\nparameter = "plant.y0"\nvalues = [0.0]\n')
        one_line_error(capsys, ["sweep", str(sweep), "--workers", "1", "--out", str(out)],
                       f"output folder '{out}' is in use by another usv-cosim run, compare or sweep")
        assert json.loads((out / files.METRICS_JSON).read_text())["status"] == "running"  # the first's
        assert rows(out / files.RESULTS_CSV) > 0
    finally:
        rc, _, err = interrupt_when(first, lambda: True)
    assert rc == 130, err
    doc = json.loads((out / files.METRICS_JSON).read_text())
    t, _ = files.read_csv(out / files.RESULTS_CSV)
    assert doc["status"] == "interrupted" and t[-1] == float(doc["error"].split("t = ")[1].split(" s")[0])
    assert run_scenario(CASE1, overrides={"stop_time": 1.0, "t_settle": 0.0}, out_dir=out).status == "ok"  # free again


def fail_writes_to(name: str, after: int, monkeypatch) -> None:
    """os.write to a file called `name` writes up to `after` bytes in all, then fails with
    ENOSPC (what a full disk does: a part of the last write, then the error)."""
    write, written = os.write, [0]

    def full(fd, data):
        if not os.readlink(f"/proc/self/fd/{fd}").endswith(f"/{name}"):
            return write(fd, data)
        room = after - written[0]
        if room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = write(fd, bytes(data[:room]))
        written[0] += n
        return n

    monkeypatch.setattr(os, "write", full)


def test_a_full_disk_names_the_file_fails_the_run_and_leaves_whole_rows(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    block = len(run_scenario(CASE1, overrides={"stop_time": 0.1 * (Recorder.BLOCK - 1), "t_settle": 0.0},
                             out_dir=out).time)
    first_block = (out / files.RESULTS_CSV).stat().st_size  # the header and one block (about: solve_time varies)
    assert block == Recorder.BLOCK
    fail_writes_to(files.RESULTS_CSV, first_block + 1000, monkeypatch)  # within the second block
    rc = cli.main(["run", str(CASE1), "--set", "stop_time=100", "--out", str(out)])
    err = capsys.readouterr().err
    message = f"cannot write '{out / files.RESULTS_CSV}': the disk is full (No space left on device): free space " \
              "there, or give another --out"
    assert rc == 1 and f"usv-cosim run: run failed: {message}" in err, err
    doc = json.loads((out / files.METRICS_JSON).read_text())
    assert doc["status"] == "failed" and doc["error"] == message
    text = (out / files.RESULTS_CSV).read_text()
    lines = text.splitlines()
    assert text.endswith("\n") and {line.count(",") for line in lines} == {lines[0].count(",")}  # whole rows only
    t, outputs = files.read_csv(out / files.RESULTS_CSV)
    assert len(t) == Recorder.BLOCK and np.isfinite(outputs["plant.x"]).all()
    assert doc["metrics"]["peak_tau_u"] is not None  # the metrics of what was recorded


class FullFile:
    """A file on a full disk: every write fails with ENOSPC."""

    def __init__(self, file):
        self._file = file

    def write(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._file.close()

    def __getattr__(self, name):
        return getattr(self._file, name)


def test_a_full_tmpdir_under_the_recording_fails_the_run_saying_where(tmp_path, monkeypatch):
    real = tempfile.TemporaryFile
    monkeypatch.setattr(tempfile, "TemporaryFile", lambda *args, **kwargs: FullFile(real(*args, **kwargs)))
    res = run_scenario(CASE1, overrides={"stop_time": 5.0, "t_settle": 0.0}, out_dir=tmp_path / "run")
    assert res.status == "failed" and res.error.startswith("cannot write the run's recording into ")
    assert "the disk is full (No space left on device): free space there, or set TMPDIR" in res.error
    assert json.loads((tmp_path / "run" / files.METRICS_JSON).read_text())["status"] == "failed"
