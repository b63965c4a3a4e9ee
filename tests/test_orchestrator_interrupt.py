"""Ctrl-C (SIGINT to the command's process group, as a terminal sends it) during `run`,
`compare` and `sweep` (orchestrator/sim/interrupt.py): the command stops at the end of the step in
progress, writes the partial results marked "interrupted", exits 130 (SIGTERM: 143), and never
reports an FMU failure."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.report import files
from orchestrator.sweep_exec import RECORDS

CASE1 = Path(__file__).resolve().parents[1] / "scenarios" / "case1_line.toml"


def _foreground_signals() -> None:
    """In the child before exec: SIGINT handled by default, as in a terminal's foreground job. A
    job a non-interactive shell starts in the background (`cmd &`, as a CI runner may start the
    tests) inherits SIGINT ignored, and usv-cosim then keeps ignoring it, as it should there."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(args: list[str]) -> subprocess.Popen:
    """`usv-cosim ARGS` in its own process group (a terminal's foreground job)."""
    return subprocess.Popen([sys.executable, "-m", "orchestrator.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=_foreground_signals)


def wait_until(proc: subprocess.Popen, ready, timeout: float = 120.0) -> None:
    """Return once ready() is true, proc still running."""
    deadline = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the command never got going"
        time.sleep(0.05)


def interrupt_when(proc: subprocess.Popen, ready, timeout: float = 120.0,
                   sig: int = signal.SIGINT, group: bool = True) -> tuple[int, str, str]:
    """Send `sig` to proc's group (a terminal's Ctrl-C; group False: to proc alone, as `timeout`
    does) once ready() is true; its (exit code, stdout, stderr)."""
    wait_until(proc, ready, timeout)
    (os.killpg if group else os.kill)(proc.pid, sig)
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def rows(path: Path) -> int:
    """Complete data rows of a results.csv being written (0 while it does not exist)."""
    return max(path.read_text().count("\n") - 1, 0) if path.is_file() else 0


def test_ctrl_c_stops_a_run_and_writes_its_partial_results(tmp_path):
    out = tmp_path / "run"
    proc = start(["run", str(CASE1), "--set", "stop_time=1000", "--out", str(out)])  # 10^4 steps: still running when the signal comes (100 s could end first)
    rc, _, err = interrupt_when(proc, lambda: rows(out / files.RESULTS_CSV) > 0)
    assert rc == 130, err
    assert err.count("\n") == 1 and "Fatal" not in err and "FMU" not in err, err
    assert "usv-cosim run: interrupted (SIGINT) at t = " in err
    assert f'partial results written to {out} (status "interrupted")' in err
    doc = json.loads((out / files.METRICS_JSON).read_text())
    assert doc["status"] == "interrupted" and doc["error"].startswith("interrupted (SIGINT) at t = ")
    t, outputs = files.read_csv(out / files.RESULTS_CSV)
    stopped_at = float(doc["error"].split("t = ")[1].split(" s")[0])
    assert 0 < t[-1] < 1000.0 and t[-1] == stopped_at  # every step done is there, and no more
    assert len(t) == round(t[-1] / 0.1) + 1 and outputs["plant.x"].shape == t.shape
    assert doc["metrics"]["peak_tau_u"] is not None  # metrics of the partial run
    assert (out / "trajectory.png").is_file() and (out / "timing.json").is_file()


def test_ctrl_c_stops_a_compare_without_running_the_other_variants(tmp_path):
    out = tmp_path / "cmp"
    proc = start(["compare", str(CASE1), "--set", "stop_time=1000", "--out", str(out)])
    rc, _, err = interrupt_when(proc, lambda: rows(out / "proposed" / files.RESULTS_CSV) > 0)
    assert rc == 130, err
    assert "Fatal" not in err and "run failed" not in err, err
    assert "usv-cosim compare: variant proposed: interrupted (SIGINT) at t = " in err
    assert "not run: method_I, method_II, method_III, proposed_sway" in err
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["proposed"]
    table = (out / files.METRICS_MD).read_text()
    assert "| metric | proposed |" in table and "| status | interrupted |" in table
    assert "not run: method_I, method_II, method_III, proposed_sway" in table
    assert json.loads((out / "proposed" / files.METRICS_JSON).read_text())["status"] == "interrupted"


@pytest.mark.parametrize("sig, group", [(signal.SIGINT, True), (signal.SIGTERM, False)], ids=["ctrl_c", "sigterm"])
def test_ctrl_c_stops_a_sweep_keeping_the_finished_cases(tmp_path, sig, group):
    """Ctrl-C (to the group: the workers ignore it) or SIGTERM to the command: the finished cases
    are kept, the message names the signal, the exit code is 128 + the signal."""
    sweep = tmp_path / "sweep.toml"
    values = ", ".join(f"{0.1 * i:.1f}" for i in range(40))
    sweep.write_text(f'scenario = "{CASE1.as_posix()}"\nvariant = "proposed"\n[set]\nstop_time = 3.0\n'
                     f't_settle = 0.0\n[[axis]]\nparameter = "plant.y0"\nvalues = [{values}]\n')
    out = tmp_path / "sweep"
    proc = start(["sweep", str(sweep), "--workers", "2", "--out", str(out)])
    rc, _, err = interrupt_when(proc, lambda: (out / RECORDS).is_file() and (out / RECORDS).read_text().count("\n") >= 2,
                                sig=sig, group=group)
    assert rc == 128 + sig, err
    assert f"usv-cosim sweep: interrupted ({signal.Signals(sig).name}) after" in err and "run the same command again to resume" in err, err
    records = [json.loads(line) for line in (out / RECORDS).read_text().splitlines()]
    assert 2 <= len(records) < 40
    assert all(r["status"] == "ok" for r in records), [r["error"] for r in records]  # none blamed on the case
    with (out / "results.csv").open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(records) and all(r["status"] == "ok" for r in table)


def test_sigterm_stops_a_run_as_ctrl_c_does_and_leaves_no_temporary_folder(tmp_path, monkeypatch):
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))  # the run's extractions go there
    out = tmp_path / "run"
    proc = start(["run", str(CASE1), "--set", "stop_time=1000", "--out", str(out)])
    rc, _, err = interrupt_when(proc, lambda: rows(out / files.RESULTS_CSV) > 0, sig=signal.SIGTERM)
    assert rc == 128 + signal.SIGTERM, err  # 143, as a shell reports a process SIGTERM stopped
    assert "usv-cosim run: interrupted (SIGTERM) at t = " in err and "Fatal" not in err, err
    doc = json.loads((out / files.METRICS_JSON).read_text())
    assert doc["status"] == "interrupted" and doc["error"].startswith("interrupted (SIGTERM) at t = ")
    t, _ = files.read_csv(out / files.RESULTS_CSV)
    assert t[-1] == float(doc["error"].split("t = ")[1].split(" s")[0])
    assert doc["metrics"]["peak_tau_u"] is not None
    assert not list(scratch.glob("usv-cosim-*"))  # the extractions removed at exit


def test_sigterm_before_the_steps_exits_as_ctrl_c_does(tmp_path):
    """SIGTERM while the command starts (imports, extraction): stopped as by Ctrl-C, exit 143."""
    proc = start(["run", str(CASE1), "--set", "stop_time=1000", "--out", str(tmp_path / "run")])
    rc, _, err = interrupt_when(proc, lambda: (tmp_path / "run").is_dir(), sig=signal.SIGTERM)
    assert rc == 128 + signal.SIGTERM and "interrupted (SIGTERM)" in err, err
