"""Sweep throughput: cases per minute on a local Dask cluster of 2 worker processes,
against the same cases on 1 worker (baseline), measured in the same run.

Each case is a real co-simulation of Case I through the FMUs (proposed method, 20 s of
simulated time, the disturbance amplitude swept). The clusters are started and every
worker has run one warm-up case before the clock starts, so the figures are the
steady rate of a long sweep (worker start-up and FMU extraction excluded).
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from benchmarks.common import Figure
from orchestrator.sweep_exec import dask_client, execute, local_cluster, run_cosim_case
from orchestrator.spec.sweep import expand, load_sweep

CASE1 = Path(__file__).resolve().parents[1] / "scenarios" / "case1_line.toml"
N_CASES = 24
STOP_TIME = 20.0
REPEAT = 2


def _sweep_file(folder: Path) -> Path:
    values = ", ".join(f"{0.125 * i:g}" for i in range(N_CASES))
    path = folder / "bench_sweep.toml"
    path.write_text(f'scenario = "{CASE1.as_posix()}"\nvariant = "proposed"\n'
                    f"[set]\nstop_time = {STOP_TIME}\nt_settle = 5.0\n"
                    f'[[axis]]\nparameter = "plant.dist_v_amp"\nvalues = [{values}]\n')
    return path


def _warm_up(scenario: str) -> None:
    """One short case in this worker: imports, FMU extraction and first load."""
    run_cosim_case(scenario, "proposed", {"stop_time": 1.0, "t_settle": 0.0})


def cases_per_minute(workers: int, folder: Path) -> float:
    """Rate of N_CASES cases on a warmed-up local cluster of `workers` processes."""
    folder.mkdir(parents=True, exist_ok=True)
    sweep = load_sweep(_sweep_file(folder))
    cases = expand(sweep, lambda p, v: 1.0)
    out = folder / f"out_{workers}"
    out.mkdir()
    with local_cluster(workers) as cluster, dask_client(scheduler=cluster.scheduler_address) as client:
        client.run(_warm_up, str(sweep.scenario))
        start = time.perf_counter()
        records, ran, _ = execute(cases, sweep.scenario, out, client, progress=False)
        elapsed = time.perf_counter() - start
    failed = [r["error"] for r in records.values() if r["status"] != "ok"]
    if ran != N_CASES or failed:
        raise RuntimeError(f"benchmark sweep: {ran} of {N_CASES} cases ran, failures: {failed[:1]}")
    return 60.0 * N_CASES / elapsed


def run() -> list[Figure]:
    load = os.getloadavg()[0]  # other processes on the machine lower the 2-worker rate
    rates: dict[int, list[float]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        for attempt in range(REPEAT):  # interleaved, best of REPEAT: load spikes hit both
            for workers in (1, 2):
                rates[workers].append(cases_per_minute(workers, Path(tmp) / f"{attempt}"))
    one, two = max(rates[1]), max(rates[2])
    return [Figure(
        name="sweep throughput, 2 workers", value=two, unit="cases/min",
        baseline="1 worker", baseline_value=one, target="ratio > 1.7",
        note=f"best of {REPEAT}, {N_CASES} Case I runs of {STOP_TIME:g} s (0.1 s step), warmed-up LocalCluster, "
             f"1 thread a worker, {os.cpu_count()} cores, load average {load:.1f} at start",
    )]
