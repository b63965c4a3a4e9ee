"""Running the cases of a sweep on Dask: resume, failure capture, progress, result table.

Each finished case is appended at once to `DIR/cases.jsonl` (one JSON record a line),
so an interrupted sweep loses nothing; resume skips every case whose key is there.
`DIR/results.csv` is the table of the current sweep's cases, one row a case.
No wait is unbounded: a local cluster's workers start within the sweep's
`no_worker_timeout` (orchestrator/spec/sweep.py), a scheduler answers within distributed's
connect timeout, and a cluster without a worker for `no_worker_timeout` ends the sweep.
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
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import dask
from distributed import Client, Future, LocalCluster, WorkerPlugin, as_completed
from distributed.comm import get_address_host_port
from tqdm import tqdm

from orchestrator.spec.sweep import NO_WORKER_TIMEOUT, Case, Sweep, SweepError

RECORDS = "cases.jsonl"
TABLE = "results.csv"
MANIFEST = "sweep.json"
POLL_INTERVAL = 0.1  # s between two looks for ended cases (what distributed's as_completed waits between its own)
CHECK_INTERVAL = 1.0  # s between two questions to the scheduler about its workers (at most; less for a short bound)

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
        out = failure(f"{type(exc).__name__}: {exc}")
    out["case_wall_time"] = time.perf_counter() - start
    out["worker_pid"] = os.getpid()
    return out


def failure(error: str) -> dict:
    """The output of a case that failed with `error`."""
    return {"status": "failed", "error": error, "metrics": {}}


def local_cluster(workers: int | None = None, start_timeout: float = NO_WORKER_TIMEOUT) -> LocalCluster:
    """A LocalCluster of `workers` worker processes (default: one a core), one thread each.

    The scheduler hands a worker one case at a time. A case whose worker dies (a crash
    inside an FMU) is run once more on a fresh worker, as a bystander of a crash can be
    caught in it too; if that worker dies as well, the case is recorded as failed
    (KilledWorker). The nanny starts a new worker process after each death. Every worker
    process, the first ones and the restarted ones, must start within start_timeout
    seconds (SweepError for the first ones) and starts with IgnoreInterrupts and
    QuietHeartbeatLoss installed, before it takes a case.
    """
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise SweepError(f"--workers {n}: give at least one worker")
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0}):
        try:  # dashboard off; the scheduler's HTTP server (health, metrics) on a free local port
            return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}, silence_logs=logging.ERROR,
                                death_timeout=start_timeout, plugins=(IgnoreInterrupts(), QuietHeartbeatLoss()))
        except TimeoutError as exc:  # a nanny's start (its worker process up and registered) took longer
            raise SweepError(f"the local Dask cluster did not start its {n} workers within {start_timeout:g} s ({exc}): "
                             "the machine is overloaded or a worker cannot start; give fewer --workers or a longer "
                             "--no-worker-timeout") from exc


@contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None,
                start_timeout: float = NO_WORKER_TIMEOUT) -> Iterator[Client]:
    """A Dask client: on the scheduler at `scheduler`, else on a `local_cluster(workers, start_timeout)`."""
    if scheduler is not None:
        if workers is not None:
            raise SweepError("--workers sets the size of a local cluster; with --scheduler the cluster has its "
                             "own workers: give one of them")
        with connect(scheduler) as client:
            yield client
        return
    with local_cluster(workers, start_timeout) as cluster, Client(cluster) as client:  # on exit the client closes first
        yield client


def connect(scheduler: str) -> Client:
    """A client of the scheduler at `scheduler`; SweepError if the address is not one or no
    scheduler answers there within distributed's connect timeout (distributed.comm.timeouts.connect,
    30 s by default).

    The address is parsed before a Client is made: distributed closes a Client that fails to
    start only after an OSError, and a Client left half open by a bad address blocks the
    garbage collection that later meets it (its close waits for a lock of distributed's loop
    runner, which a starting cluster may hold in the same thread).
    """
    try:
        get_address_host_port(scheduler)
        return Client(scheduler)
    except (OSError, ValueError) as exc:  # OSError: "Timed out trying to connect"; ValueError: not an address
        raise SweepError(f"--scheduler {scheduler}: {exc}: give the address of a running Dask scheduler, e.g. "
                         "tcp://host:8786 (started with `dask scheduler`), or leave --scheduler out to run on a local "
                         "cluster") from exc


class IgnoreInterrupts(WorkerPlugin):
    """Makes the workers of the local cluster ignore SIGINT: a terminal's Ctrl-C reaches the
    whole process group, and only the sweep's master decides what it stops (the cases in
    progress are dropped, not recorded as failed). Given to every worker at its start."""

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


class WorkerWatch:
    """Whether the client's cluster has been without a worker for longer than `bound` seconds.

    Asks the scheduler how many workers it has at most every CHECK_INTERVAL s (a fifth of a
    shorter bound) and waits for the answer until the bound would end: a scheduler that is
    gone, or does not answer by then, counts as one without workers. The bound counts from
    the watch's creation.
    """

    def __init__(self, client: Client, bound: float):
        self.client = client
        self.bound = bound
        self.interval = min(CHECK_INTERVAL, bound / 5)
        self.last_seen = self.next_check = time.monotonic()

    def expired(self) -> bool:
        """True once the cluster has had no worker for longer than the bound."""
        now = time.monotonic()
        if now >= self.next_check:
            if self._workers(answer_within=max(self.interval, self.last_seen + self.bound - now)) > 0:
                self.last_seen = time.monotonic()
            self.next_check = time.monotonic() + self.interval
        return time.monotonic() - self.last_seen > self.bound

    def _workers(self, answer_within: float) -> int:
        try:
            identity = self.client.sync(self.client.scheduler.identity, n_workers=0, callback_timeout=answer_within)
        except OSError:  # the scheduler is gone (CommClosedError) or did not answer in time (TimeoutError)
            return 0
        return identity["n_workers"]

    @property
    def reason(self) -> str:
        """The error recorded with the cases the sweep gave up on."""
        return (f"no Dask worker for {self.bound:g} s: the cluster lost its workers (or its scheduler stopped answering) "
                "before this case ended; run the same command with --retry-failed once the cluster has workers again (a local "
                "cluster starts new ones) to run it; --no-worker-timeout (no_worker_timeout in the sweep file) sets the wait")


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
            retry_failed: bool = False, progress: bool | None = None,
            no_worker_timeout: float = NO_WORKER_TIMEOUT) -> tuple[dict[str, dict], int, bool]:
    """Run the cases not yet recorded in out_dir on the client's workers.

    Returns (records by key, number of cases run now, the signal that stopped it or None: then
    the cases in progress are cancelled and not recorded). retry_failed: run recorded failed
    cases again. progress: a bar of cases done, failed and the rate; None shows it only
    on a terminal. no_worker_timeout: once the cluster has had no worker for that many
    seconds, the cases not ended are recorded as failed with that reason and it returns.
    """
    store = RecordStore(out_dir)
    records = store.load()
    todo = [c for c in cases if c.key not in records or (retry_failed and records[c.key]["status"] != "ok")]
    futures = {client.submit(call_case, case_fn, str(scenario), c.variant, c.overrides, pure=False): c for c in todo}
    failed, ran, interrupted = 0, 0, None
    bar = tqdm(total=len(cases), initial=len(cases) - len(todo), unit="case", desc="sweep",
               disable=None if progress is None else not progress)
    try:
        for future, out in ended_cases(futures, WorkerWatch(client, no_worker_timeout)):
            case = futures[future]
            record = case_record(case, out)
            store.append(record)
            records[case.key] = record
            ran += 1
            failed += record["status"] != "ok"
            bar.set_postfix(failed=failed, refresh=False)
            bar.update(1)
            future.release()
    except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM: the finished cases are recorded; resume runs the others
        interrupted = getattr(exc, "signum", signal.SIGINT)
    finally:
        bar.close()
        client.cancel(list(futures))
    return records, ran, interrupted


def ended_cases(futures: Iterable[Future], watch: WorkerWatch) -> Iterator[tuple[Future, dict]]:
    """(future, case output) of each case as it ends, its result already gathered; once the
    watch has expired, every case not ended yet, as failed with the watch's reason.

    Nothing here waits without a bound: a result lost with its worker after the case ended
    is computed again, and waited for, only while the cluster has a worker.
    """
    completed = as_completed(futures, with_results=True, raise_errors=False)
    left = set(futures)
    while left:
        batch = completed.next_batch(block=False)
        for future, result in batch:
            left.discard(future)
            yield future, case_output(result)
        if not batch:
            if watch.expired():
                for future in [f for f in futures if f in left]:  # in sweep order
                    yield future, failure(watch.reason)
                return
            time.sleep(POLL_INTERVAL)


def case_output(result) -> dict:
    """The case output in what distributed's as_completed(with_results=True, raise_errors=False)
    gives for a future of `call_case`: its value (a dict); for a task that failed on the cluster
    (KilledWorker: its workers died) the task's (type, exception, traceback), or the
    CancelledError of a cancelled one, as a failed case with that error.

    Read from the result, not from the future's status: a result gathered just before its
    worker died belongs to a future whose status is "lost" again by the time it is read.
    """
    if isinstance(result, dict):
        return result
    exc = result[1] if isinstance(result, tuple) else result
    return failure(f"{type(exc).__name__}: {exc}")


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
