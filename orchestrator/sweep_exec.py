"""Running the cases of a sweep on Dask: resume, failure capture, progress, result table.

Each finished case is appended at once to `DIR/cases.jsonl` (one JSON record a line),
so an interrupted sweep loses nothing; resume skips every case whose key is there.
`DIR/results.csv` is the table of the current sweep's cases, one row a case.
"""
from __future__ import annotations

import csv
import json
import logging
import os
import signal
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import dask
from distributed import Client, LocalCluster, WorkerPlugin, as_completed
from tqdm import tqdm

from orchestrator.spec.sweep import Case, Sweep, SweepError

RECORDS = "cases.jsonl"
TABLE = "results.csv"
MANIFEST = "sweep.json"

#: A case function runs one case: (scenario path, variant, overrides) -> a dict with
#: "status" ("ok" or "failed"), "error" (str) and "metrics" (dict[str, float]).
CaseFn = Callable[[str, "str | None", dict], dict]


def run_cosim_case(scenario: str, variant: str | None, overrides: dict) -> dict:
    """One co-simulation through the FMUs, run in the calling (worker) process.

    The worker imports the orchestrator, and with it fmpy, and loads the FMUs itself;
    only the metrics travel back, not the time series.
    """
    from orchestrator.runner import run_scenario
    from orchestrator.spec.scenario import load_scenario

    result = run_scenario(load_scenario(scenario), variant=variant, overrides=overrides)
    return {"status": result.status, "error": result.error or "", "metrics": dict(result.metrics)}


def call_case(case_fn: CaseFn, scenario: str, variant: str | None, overrides: dict) -> dict:
    """Run one case and never raise: an exception becomes a failed case with its error.

    Adds case_wall_time (s, FMU loading included) and the pid of the process that ran it.
    """
    start = time.perf_counter()
    try:
        out = dict(case_fn(scenario, variant, overrides))
    except Exception as exc:  # the sweep goes on; the error is recorded with the case
        out = {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "metrics": {}}
    out["case_wall_time"] = time.perf_counter() - start
    out["worker_pid"] = os.getpid()
    return out


def local_cluster(workers: int | None = None) -> LocalCluster:
    """A LocalCluster of `workers` worker processes (default: one a core), one thread each.

    The scheduler hands a worker one case at a time. A case whose worker dies (a crash
    inside an FMU) is run once more on a fresh worker, as a bystander of a crash can be
    caught in it too; if that worker dies as well, the case is recorded as failed
    (KilledWorker). The nanny starts a new worker process after each death.
    """
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise SweepError(f"--workers {n}: give at least one worker")
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0}):
        # dashboard off; the scheduler's HTTP server (health, metrics) on a free local port
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}, silence_logs=logging.ERROR)


@contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[Client]:
    """A Dask client: on the scheduler at `scheduler`, else on a `local_cluster(workers)`."""
    if scheduler is not None:
        if workers is not None:
            raise SweepError("--workers sets the size of a local cluster; with --scheduler the cluster has its "
                             "own workers: give one of them")
        with Client(scheduler) as client:
            yield client
        return
    with local_cluster(workers) as cluster, Client(cluster) as client:  # on exit the client closes first
        client.register_plugin(IgnoreInterrupts())
        client.register_plugin(QuietHeartbeatLoss())
        yield client


class IgnoreInterrupts(WorkerPlugin):
    """Makes the workers of the local cluster ignore SIGINT: a terminal's Ctrl-C reaches the
    whole process group, and only the sweep's master decides what it stops (the cases in
    progress are dropped, not recorded as failed). Applied to every worker that joins."""

    def setup(self, worker) -> None:
        if threading.current_thread() is threading.main_thread():  # the worker's event loop runs there
            signal.signal(signal.SIGINT, signal.SIG_IGN)


HEARTBEAT_LOSS = "Failed to communicate with scheduler during heartbeat"  # distributed.worker's ERROR record


def _not_a_heartbeat_loss(record: logging.LogRecord) -> bool:
    return not record.getMessage().startswith(HEARTBEAT_LOSS)


class QuietHeartbeatLoss(WorkerPlugin):
    """Drops the workers' "Failed to communicate with scheduler during heartbeat" record, with
    its traceback. The scheduler of the local cluster lives in the sweep's process, so a
    worker's heartbeat finds it gone only while the cluster shuts down: a heartbeat already
    under way when the scheduler closes (a known race of distributed's shutdown,
    dask/distributed#7891). Every other worker log stays as it is."""

    def setup(self, worker) -> None:
        logging.getLogger("distributed.worker").addFilter(_not_a_heartbeat_loss)


class RecordStore:
    """The append-only record file of a sweep folder, keyed by case key."""

    def __init__(self, out_dir: Path):
        self.path = Path(out_dir) / RECORDS

    def load(self) -> dict[str, dict]:
        """Records by key; a later record of a key replaces an earlier one."""
        records: dict[str, dict] = {}
        if not self.path.exists():
            return records
        text = self.path.read_text()
        if text and not text.endswith("\n"):  # a record cut short: the next one starts a line
            with self.path.open("a") as f:
                f.write("\n")
        for n, line in enumerate(text.splitlines(), 1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:  # a line cut short by a killed sweep: that case runs again
                warnings.warn(f"{self.path}:{n}: unreadable record skipped", stacklevel=2)
                continue
            records[record["key"]] = record
        return records

    def append(self, record: dict) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(record) + "\n")


def check_manifest(out_dir: Path, sweep: Sweep) -> None:
    """Write DIR/sweep.json, or check that DIR holds a sweep of the same scenario."""
    path = Path(out_dir) / MANIFEST
    manifest = {"sweep": sweep.path.name, "scenario": sweep.scenario.name}
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise SweepError(f"{path} is not valid JSON ({exc}): give another --out, or delete it "
                             "if the folder holds this sweep") from exc
        if old.get("scenario") != manifest["scenario"]:
            raise SweepError(f"{out_dir} holds a sweep of scenario {old.get('scenario')!r}, not {manifest['scenario']!r}: "
                             "give another --out")
    else:
        path.write_text(json.dumps(manifest, indent=2) + "\n")


def execute(cases: list[Case], scenario: Path, out_dir: Path, client: Client, case_fn: CaseFn = run_cosim_case,
            retry_failed: bool = False, progress: bool | None = None) -> tuple[dict[str, dict], int, bool]:
    """Run the cases not yet recorded in out_dir on the client's workers.

    Returns (records by key, number of cases run now, whether Ctrl-C stopped it: then the
    cases in progress are cancelled and not recorded). retry_failed: run recorded failed
    cases again. progress: a bar of cases done, failed and the rate; None shows it only
    on a terminal.
    """
    store = RecordStore(out_dir)
    records = store.load()
    todo = [c for c in cases if c.key not in records or (retry_failed and records[c.key]["status"] != "ok")]
    futures = {client.submit(call_case, case_fn, str(scenario), c.variant, c.overrides, pure=False): c for c in todo}
    failed, ran, interrupted = 0, 0, False
    bar = tqdm(total=len(cases), initial=len(cases) - len(todo), unit="case", desc="sweep",
               disable=None if progress is None else not progress)
    try:
        for future in as_completed(futures):
            case = futures[future]
            try:
                out = future.result()
            except Exception as exc:  # the worker died (KilledWorker) or the task was lost
                out = {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "metrics": {}}
            record = case_record(case, out)
            store.append(record)
            records[case.key] = record
            ran += 1
            failed += record["status"] != "ok"
            bar.set_postfix(failed=failed, refresh=False)
            bar.update(1)
            future.release()
    except KeyboardInterrupt:  # Ctrl-C: the finished cases are recorded; resume runs the others
        interrupted = True
    finally:
        bar.close()
        client.cancel(list(futures))
    return records, ran, interrupted


def case_record(case: Case, out: dict) -> dict:
    """The stored record of a finished case; a failed case's metrics are all null (what a
    failed run computed from its partial results is not a result of the case)."""
    status = out.get("status", "failed")
    metrics = out.get("metrics", {})
    return {
        "key": case.key, "index": case.index, "sample": case.sample, "variant": case.variant,
        "labels": case.labels, "overrides": case.overrides,
        "status": status, "error": out.get("error", ""),
        "case_wall_time": out.get("case_wall_time"), "worker_pid": out.get("worker_pid"),
        "metrics": metrics if status == "ok" else dict.fromkeys(metrics),
    }


def table_rows(sweep: Sweep, cases: list[Case], records: dict[str, dict]) -> tuple[list[str], list[dict]]:
    """(columns, rows) of the result table: one row a case, in sweep order.

    Columns: case, key, variant, sample, the axis values, every parameter set, status,
    error, case_wall_time, worker_pid, then the metrics. Cases without a record are left out.
    """
    axis_columns = [c for c in sweep.columns if c != "variant"]
    parameter_columns = [p for p in dict.fromkeys(sweep.parameters) if p not in axis_columns]
    metric_columns: dict[str, None] = {}
    rows = []
    for case in cases:
        record = records.get(case.key)
        if record is None:
            continue
        row = {"case": case.index, "key": case.key, "variant": case.variant or "", "sample": case.sample}
        row.update({c: case.labels[c] for c in axis_columns})
        row.update({p: case.overrides[p] for p in parameter_columns})
        row.update({k: record[k] for k in ("status", "error", "case_wall_time", "worker_pid")})
        for name, value in record["metrics"].items():
            metric_columns.setdefault(name)
            row[name] = value
        rows.append(row)
    columns = (["case", "key", "variant", "sample"] + axis_columns + parameter_columns
               + ["status", "error", "case_wall_time", "worker_pid"] + list(metric_columns))
    return columns, rows


def write_table(path: Path, columns: list[str], rows: list[dict]) -> None:
    """Write the result table as CSV (header row, then one row a case)."""
    with Path(path).open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(rows)
