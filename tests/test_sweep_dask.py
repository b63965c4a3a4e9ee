"""Sweep execution on a local Dask cluster with a small real case function (no FMUs):
result table, resume, failure capture (an exception, a worker that dies, a cluster left
without workers), summary plot."""
from __future__ import annotations

import csv
import dataclasses
import functools
import gc
import os
import signal
import socket
import sys
import threading
import time
import uuid
from concurrent.futures import CancelledError
from pathlib import Path

import cloudpickle
import dask
import numpy as np
import pytest
from distributed import Client

from orchestrator.sweep import run_sweep
from orchestrator.sweep_exec import RECORDS, case_output, local_cluster
from orchestrator.spec.sweep import SweepError, load_sweep

# The workers cannot import this test module: ship its functions by value.
cloudpickle.register_pickle_by_value(sys.modules[__name__])

SWEEP = """
scenario = "scenario.toml"
[[axis]]
variant = ["a", "b"]
[[axis]]
parameter = "plant.dist_v_amp"
values = [AMPLITUDES]
[summary]
success_below = 0.5
"""


def toy_case(log_dir, scenario, variant, overrides):
    """Metric 0.1 * amplitude (+1 for variant b); amplitude -1 raises, -2 kills the
    worker in variant a.
    Leaves one file in log_dir per call, so tests can count the calls."""
    amplitude = overrides["plant.dist_v_amp"]
    (Path(log_dir) / f"{uuid.uuid4().hex}.ran").write_text(f"{variant} {amplitude}")
    if amplitude == -1.0:
        raise RuntimeError("made to fail")
    if amplitude == -2.0 and variant == "a":
        os._exit(3)
    return {"status": "ok", "error": "", "metrics": {"rms_position_error": 0.1 * amplitude + (variant == "b"),
                                                    "pid": os.getpid()}}


@pytest.fixture(scope="module")
def scheduler():
    """A 2-process local cluster shared by the tests of this module (its address)."""
    with local_cluster(2) as cluster:
        yield cluster.scheduler_address


def make_sweep(tmp_path: Path, amplitudes: str, text: str = SWEEP):
    (tmp_path / "scenario.toml").write_text("name = 'dummy'\n")
    path = tmp_path / "sweep.toml"
    path.write_text(text.replace("AMPLITUDES", amplitudes))
    log = tmp_path / "log"
    log.mkdir(exist_ok=True)
    return load_sweep(path), functools.partial(toy_case, str(log)), log


def read_csv(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_table_has_a_row_per_case_with_parameters_status_and_metrics(tmp_path, scheduler):
    sweep, case_fn, log = make_sweep(tmp_path, "0.0, 1.0, 2.0")
    result = run_sweep(sweep, tmp_path / "out", scheduler=scheduler, case_fn=case_fn)
    rows = read_csv(result.table)
    assert len(rows) == 6 and result.ran == 6 and result.failed == 0
    assert [(r["variant"], float(r["plant.dist_v_amp"])) for r in rows] == [
        ("a", 0.0), ("a", 1.0), ("a", 2.0), ("b", 0.0), ("b", 1.0), ("b", 2.0)]
    assert [float(r["rms_position_error"]) for r in rows] == pytest.approx([0.0, 0.1, 0.2, 1.0, 1.1, 1.2])
    assert {r["status"] for r in rows} == {"ok"}
    pids = {int(r["worker_pid"]) for r in rows}
    assert os.getpid() not in pids and pids <= set(_worker_pids(scheduler))
    assert result.plot.stat().st_size > 10_000


def test_resumed_sweep_runs_nothing_twice(tmp_path, scheduler):
    sweep, case_fn, log = make_sweep(tmp_path, "0.0, 1.0")
    first = run_sweep(sweep, tmp_path / "out", scheduler=scheduler, case_fn=case_fn)
    assert first.ran == 4 and len(list(log.iterdir())) == 4
    again = run_sweep(sweep, tmp_path / "out", scheduler=scheduler, case_fn=case_fn)
    assert again.ran == 0 and again.resumed == 4 and len(list(log.iterdir())) == 4
    assert [r["key"] for r in again.rows] == [r["key"] for r in first.rows]
    # an extended sweep runs only its new cases
    sweep, case_fn, log = make_sweep(tmp_path, "0.0, 1.0, 3.0")
    extended = run_sweep(sweep, tmp_path / "out", scheduler=scheduler, case_fn=case_fn)
    assert extended.ran == 2 and extended.resumed == 4 and len(list(log.iterdir())) == 6
    assert len((tmp_path / "out" / RECORDS).read_text().splitlines()) == 6
    # a record cut short by a killed sweep is skipped with a warning; its case is done again
    with (tmp_path / "out" / RECORDS).open("a") as f:
        f.write('{"key": "ebab')
    sweep, case_fn, log = make_sweep(tmp_path, "0.0, 1.0, 3.0, 4.0")
    with pytest.warns(UserWarning, match="unreadable record skipped"):
        assert run_sweep(sweep, tmp_path / "out", scheduler=scheduler, case_fn=case_fn).ran == 2
    with pytest.warns(UserWarning, match="unreadable record skipped"):  # the new records are readable
        assert run_sweep(sweep, tmp_path / "out", scheduler=scheduler, case_fn=case_fn).ran == 0


def test_output_folder_of_another_scenario_is_refused(tmp_path, scheduler):
    sweep, case_fn, log = make_sweep(tmp_path, "0.0")
    run_sweep(sweep, tmp_path / "out", scheduler=scheduler, case_fn=case_fn)
    (tmp_path / "other.toml").write_text("name = 'other'\n")
    sweep = dataclasses.replace(sweep, scenario=tmp_path / "other.toml")
    with pytest.raises(SweepError, match="holds a sweep of scenario 'scenario.toml', not 'other.toml'"):
        run_sweep(sweep, tmp_path / "out", scheduler=scheduler, case_fn=case_fn)


def test_failed_cases_are_recorded_and_the_others_finish(tmp_path, scheduler):
    sweep, case_fn, log = make_sweep(tmp_path, "0.0, -1.0, -2.0, 1.0")
    result = run_sweep(sweep, tmp_path / "out", scheduler=scheduler, case_fn=case_fn)
    rows = {(r["variant"], r["plant.dist_v_amp"]): r for r in read_csv(result.table)}
    assert len(rows) == 8 and result.failed == 3
    assert "KilledWorker" in rows["a", "-2.0"]["error"] and rows["a", "-2.0"]["status"] == "failed"
    assert rows["b", "-2.0"]["status"] == "ok"
    for variant in "ab":
        assert "RuntimeError: made to fail" in rows[variant, "-1.0"]["error"]
        assert rows[variant, "-1.0"]["status"] == "failed"
        for ok in ("0.0", "1.0"):
            assert rows[variant, ok]["status"] == "ok" and rows[variant, ok]["error"] == ""
    # resume leaves failed cases alone unless asked to retry them
    calls = len(list(log.iterdir()))
    assert run_sweep(sweep, tmp_path / "out", scheduler=scheduler, case_fn=case_fn).ran == 0
    assert len(list(log.iterdir())) == calls
    retried = run_sweep(sweep, tmp_path / "out", scheduler=scheduler, case_fn=case_fn, retry_failed=True)
    assert retried.ran == 3 and retried.failed == 3
    assert [r["key"] for r in retried.rows] == [r["key"] for r in result.rows]


def test_an_ended_case_is_read_from_its_result_not_from_its_future():
    # as_completed(with_results=True, raise_errors=False) gives: the value; an erred task's
    # (type, exception, traceback); a cancelled one's CancelledError. A gathered value counts even
    # when its future is "lost" again by now (its worker died just after): that was a failed case.
    out = {"status": "ok", "error": "", "metrics": {"rms_position_error": 0.1}}
    assert case_output(out) is out
    erred = case_output((ConnectionError, ConnectionError("worker gone"), None))
    assert erred == {"status": "failed", "error": "ConnectionError: worker gone", "metrics": {}}
    cancelled = case_output(CancelledError("call_case-1 cancelled"))
    assert cancelled["status"] == "failed" and cancelled["error"] == "CancelledError: call_case-1 cancelled"


def held_case(log_dir, scenario, variant, overrides):
    """toy_case, but amplitude 5 holds its worker until the test kills it (at most 60 s, so that
    a test that fails to kill it fails rather than waits)."""
    if overrides["plant.dist_v_amp"] == 5.0:
        time.sleep(60.0)
    return toy_case(log_dir, scenario, variant, overrides)


def kill_every_worker_once_recorded(cluster, records: Path, count: int) -> threading.Thread:
    """A started thread that waits (at most 120 s) until `count` cases are recorded, then kills
    every worker process of the cluster, each nanny told first to start no new one (the nanny
    of a loaded machine that did not bring a killed worker back)."""
    def kill_all() -> None:  # on the cluster's event loop, where the nannies run
        for nanny in cluster.workers.values():
            nanny.close_gracefully(reason="test: all workers killed")
            os.kill(nanny.pid, signal.SIGKILL)

    def wait_then_kill() -> None:
        deadline = time.monotonic() + 120.0
        while _lines(records) < count and time.monotonic() < deadline:
            time.sleep(0.05)
        cluster.loop.add_callback(kill_all)

    thread = threading.Thread(target=wait_then_kill, daemon=True)
    thread.start()
    return thread


def _lines(path: Path) -> int:
    return path.read_text().count("\n") if path.exists() else 0


# The amplitude axis first: the held cases are the last two, so every worker runs its other cases before one
# (a worker takes its cases in sweep order); an ok case queued behind a held one would wait for it.
AMPLITUDE_FIRST = """
scenario = "scenario.toml"
[[axis]]
parameter = "plant.dist_v_amp"
values = [AMPLITUDES]
[[axis]]
variant = ["a", "b"]
"""


def test_a_cluster_that_loses_every_worker_ends_the_sweep_with_the_rest_failed(tmp_path):
    sweep, _, log = make_sweep(tmp_path, "0.0, 1.0, 5.0", AMPLITUDE_FIRST)
    out = tmp_path / "out"
    with local_cluster(2) as cluster:
        killer = kill_every_worker_once_recorded(cluster, out / RECORDS, 4)
        result = run_sweep(sweep, out, scheduler=cluster.scheduler_address, case_fn=functools.partial(held_case, str(log)),
                           no_worker_timeout=3.0)
        killer.join()
        assert not cluster.scheduler.workers  # the sweep ended without a worker
    rows = {(r["variant"], r["plant.dist_v_amp"]): r for r in read_csv(result.table)}
    assert len(rows) == 6 and result.ran == 6 and result.failed == 2
    for variant in "ab":
        for ok in ("0.0", "1.0"):  # the cases finished before the workers died are kept
            assert rows[variant, ok]["status"] == "ok" and rows[variant, ok]["rms_position_error"] != ""
        held = rows[variant, "5.0"]
        assert held["status"] == "failed" and held["rms_position_error"] == ""
        assert held["error"].startswith("no Dask worker for 3 s: ") and "--retry-failed" in held["error"]
    assert result.plot.stat().st_size > 10_000
    assert len((out / RECORDS).read_text().splitlines()) == 6


def test_a_local_cluster_whose_workers_do_not_start_in_time_is_an_error():
    with pytest.raises(SweepError, match=r"the local Dask cluster did not start its 1 workers within 0.001 s \(.*\): "
                                         r"the machine is overloaded .* or a longer --no-worker-timeout"):
        local_cluster(1, start_timeout=0.001)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("address, problem", [
    ("tcp://127.0.0.1:{port}", "Timed out trying to connect to tcp://127.0.0.1:{port} after 0.5 s"),
    ("localhost", "missing port number in address 'localhost'"),
], ids=["nobody-there", "not-an-address"])
def test_a_scheduler_that_cannot_be_reached_is_an_error_and_leaves_no_client_open(tmp_path, address, problem):
    sweep, case_fn, log = make_sweep(tmp_path, "0.0")
    port = _free_port()
    address, problem = address.format(port=port), problem.format(port=port)
    before = _open_clients()
    with dask.config.set({"distributed.comm.timeouts.connect": "0.5s"}), pytest.raises(SweepError) as info:
        run_sweep(sweep, tmp_path / "out", scheduler=address, case_fn=case_fn)
    assert str(info.value).startswith(f"--scheduler {address}: {problem}: give the address of a running Dask scheduler")
    assert not list(log.iterdir())
    # a Client left half open would block a later garbage collection (sweep_exec.connect)
    assert _open_clients() <= before


def _open_clients() -> set[int]:
    """The ids of the Dask clients alive and not closed."""
    return {id(o) for o in gc.get_objects() if isinstance(o, Client) and o.status != "closed"}


def _worker_pids(address: str) -> list[int]:
    with Client(address) as client:
        return list(client.run(os.getpid).values())


def heartbeat_lost_case(log_dir, scenario, variant, overrides):
    """toy_case, after the worker logs what distributed's worker logs when its heartbeat finds the
    scheduler gone (the race of a local cluster's shutdown, made certain here)."""
    import logging

    try:
        raise OSError("Stream is closed")
    except OSError:
        logging.getLogger("distributed.worker").exception("Failed to communicate with scheduler during heartbeat.")
    return toy_case(log_dir, scenario, variant, overrides)


def test_a_sweep_on_its_local_cluster_shuts_down_without_a_traceback(tmp_path, capfd):
    sweep, _, log = make_sweep(tmp_path, "0.0")
    result = run_sweep(sweep, tmp_path / "out", workers=1, progress=False,
                       case_fn=functools.partial(heartbeat_lost_case, str(log)))
    assert result.ran == 2 and result.failed == 0
    err = capfd.readouterr().err
    assert "Traceback" not in err and "heartbeat" not in err, err


def test_summary_plots_the_metric_against_every_numeric_grid_axis(tmp_path):
    from orchestrator.report.sweep_plots import summary_figure, write_summary

    (tmp_path / "scenario.toml").write_text("name = 'dummy'\n")
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP.replace("AMPLITUDES", "0.0, 1.0") + "[[axis]]\nname = 'mass'\nparameters = ['plant.m11']\n"
                    "scale = 'factor'\nvalues = [0.8, 1.25]\n[[axis]]\nparameter = 'plant.y0'\nvalues = [1.0]\n")
    summary = load_sweep(path).summary
    assert summary.against == ("plant.dist_v_amp", "mass")  # a one-value axis has nothing to plot against
    rows = [{"variant": v, "plant.dist_v_amp": a, "mass": m, "plant.y0": 1.0, "status": "ok",
             "rms_position_error": 0.1 * a * m + (v == "b")} for v in "ab" for a in (0.0, 1.0) for m in (0.8, 1.25)]
    fig = summary_figure(rows, summary)
    assert len(fig.axes) == 5  # the box plot, then success rate and metric against each of the two axes
    assert [ax.get_xlabel() for ax in fig.axes[1:]] == ["plant.dist_v_amp", "mass", "plant.dist_v_amp", "mass"]
    lines = {ax.get_title(): ax.get_lines() for ax in fig.axes}
    against_mass = lines["success rate against mass"]
    assert [list(line.get_xdata()) for line in against_mass] == [[0.8, 1.25]] * 2  # a line a variant
    one_axis = summary_figure(rows, dataclasses.replace(summary, against=summary.against[:1]))
    assert len(one_axis.axes) == 3
    png = write_summary(rows, summary, tmp_path / "summary.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_summary_scatters_the_metric_against_every_random_axis(tmp_path):
    from orchestrator.report.sweep_plots import summary_figure

    (tmp_path / "scenario.toml").write_text("name = 'dummy'\n")
    path = tmp_path / "sweep.toml"
    path.write_text("samples = 3\n" + SWEEP.replace("AMPLITUDES", "0.0, 1.0") + "[[axis]]\nparameter = 'plant.x0'\nuniform = [-4.0, 0.0]\n"
                    "[[axis]]\nparameter = 'plant.dist_v_bias'\nnormal = [1.0, 0.5]\n")
    summary = load_sweep(path).summary
    assert summary.against == ("plant.dist_v_amp",) and summary.scattered == ("plant.x0", "plant.dist_v_bias")
    rng = np.random.default_rng(1)
    rows = [{"variant": v, "plant.dist_v_amp": a, "plant.x0": rng.uniform(-4, 0), "plant.dist_v_bias": rng.normal(1, 0.5),
             "status": "ok", "rms_position_error": 0.1 + 0.2 * (v == "b")} for v in "ab" for a in (0.0, 1.0)
            for _ in range(3)]
    rows[0]["status"] = "failed"  # a failed case has no point
    fig = summary_figure(rows, summary)
    assert len(fig.axes) == 5  # box; success rate and metric against the amplitude; a scatter a random axis
    scatters = {ax.get_xlabel(): ax for ax in fig.axes if ax.get_xlabel().endswith("(drawn)")}
    assert list(scatters) == ["plant.x0 (drawn)", "plant.dist_v_bias (drawn)"]
    for column, ax in zip(summary.scattered, scatters.values()):
        assert ax.get_ylabel() == "rms_position_error [m]"
        points, threshold = ax.get_lines()[:2], ax.get_lines()[2]
        assert [len(line.get_xdata()) for line in points] == [5, 6]  # a colour a variant, the cases that ran
        assert {line.get_color() for line in points} == {"C0", "C1"}
        expected = [float(r[column]) for r in rows if r["variant"] == "b"]
        assert list(points[1].get_xdata()) == expected
        assert threshold.get_linestyle() == "--" and list(threshold.get_ydata()) == [0.5, 0.5]
    only_random = summary_figure(rows, dataclasses.replace(summary, against=()))
    assert len(only_random.axes) == 3
