"""Monte Carlo and parameter sweeps on Dask: `run_sweep` (the CLI: `usv-cosim sweep`).

Each case is one co-simulation through the FMUs in a Dask worker process (a local
cluster of worker processes by default). The output folder holds `cases.jsonl` (every
finished case, appended as it ends), `results.csv` (one row a case: its parameters,
status, error and metrics) and `summary.png`. Running the same command again resumes:
cases already recorded are not run again. With `--scheduler`, the workers must see the
sweep's scenario and FMU files at the same paths (a shared file system).
The sweep file format is documented in `orchestrator.spec.sweep`.
"""
from __future__ import annotations

import dataclasses
import os
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from orchestrator.bind import check_scenario
from orchestrator.errors import Interrupted, ScenarioError
from orchestrator.fmi import remove_stale_extractions
from orchestrator.report.files import claimed, output_folder
from orchestrator.report.metrics import METRICS
from orchestrator.report.sweep_plots import write_summary
from orchestrator.runner import RUN_METRICS
from orchestrator.spec.checks import nearest_names
from orchestrator.spec.scenario import load_scenario
from orchestrator.spec.sweep import Case, Sweep, SweepError, check_no_worker_timeout, expand
from orchestrator.sweep_exec import (TABLE, CaseFn, check_manifest, dask_client, execute, run_cosim_case,
                                     table_rows, write_table)

SUMMARY_PLOT = "summary.png"


@dataclass
class SweepResult:
    """What a sweep did. rows: the result table (dicts, sweep order); ran: cases run now;
    resumed: cases found already done; failed: rows with status "failed"."""

    rows: list[dict]
    ran: int
    resumed: int
    table: Path
    plot: Path | None

    @property
    def failed(self) -> int:
        return sum(r["status"] != "ok" for r in self.rows)


def scenario_nominal(sweep: Sweep):
    """nominal(parameter, variant): the base scenario's value of a parameter with the
    variant applied, else the FMU's start value (what a factor axis multiplies)."""
    base = load_scenario(sweep.scenario)
    variants: dict = {}
    descriptions: dict = {}

    def nominal(parameter: str, variant: str | None) -> float:
        if variant not in variants:
            variants[variant] = base.with_variant(variant)
        scenario = variants[variant]
        if "." not in parameter:
            return float(getattr(scenario.experiment, parameter))
        instance, _, name = parameter.partition(".")
        spec = scenario.instance(instance)
        if name in spec.parameters:
            value = spec.parameters[name]
        else:
            if instance not in descriptions:
                descriptions[instance] = check_scenario(scenario)[instance].description
            var = next((v for v in descriptions[instance].modelVariables if v.name == name), None)
            if var is None or var.start is None:
                raise SweepError(f"{sweep.path}: a factor axis needs the nominal value of {parameter}, but neither "
                                 "the scenario nor the FMU gives one: set it in the scenario or use absolute values")
            value = var.start
        try:
            return float(value)
        except ValueError:
            raise SweepError(f"{sweep.path}: {parameter} = {value!r} is not a number: a factor cannot scale it") from None

    return nominal


def check_cases(sweep: Sweep, cases: list[Case], progress: bool | None = None) -> None:
    """Check every case against the scenario and its FMUs before any is run: its variant
    exists, its times are valid, every parameter is one the FMU has and takes its value
    (ScenarioError naming the case otherwise). progress: a bar (None: only on a terminal)."""
    base = load_scenario(sweep.scenario)
    variants: dict = {}
    for case in tqdm(cases, desc="checking cases", unit="case", delay=2.0, leave=False,
                     disable=None if progress is None else not progress):
        if case.variant not in variants:
            variants[case.variant] = base.with_variant(case.variant)
        try:
            check_scenario(variants[case.variant].with_overrides(case.overrides))
        except ScenarioError as exc:
            labels = ", ".join(f"{k} = {v!r}" for k, v in case.labels.items())
            raise ScenarioError(f"case {case.index} ({labels}): {exc}") from None


def check_summary(sweep: Sweep) -> None:
    """SweepError for a `[summary] metric` that no case reports, or an axis named like a
    metric (its column would be overwritten by the metric)."""
    known = [*METRICS, *RUN_METRICS, "case_wall_time"]
    if sweep.summary.metric not in known:
        raise SweepError(f"{sweep.path} [summary]: metric = {sweep.summary.metric!r} is not a metric; "
                         f"{nearest_names(sweep.summary.metric, known)}")
    for axis in sweep.axes:
        if axis.name in known:
            raise SweepError(f"{sweep.path}: axis {axis.name!r} has the name of a metric column of the result "
                             "table: give the axis another 'name'")


def run_sweep(sweep: Sweep, out_dir: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              progress: bool | None = None, retry_failed: bool = False, case_fn: CaseFn | None = None,
              nominal=None, no_worker_timeout: float | None = None) -> SweepResult:
    """Run a sweep into out_dir (created if needed), resuming what is already there.

    workers: size of the local cluster (default: one a core); scheduler: address of an
    existing Dask scheduler instead. case_fn: what runs a case (default: the
    co-simulation through the FMUs, checked against the scenario first); with another
    case_fn, `nominal(parameter, variant) -> float` is needed for factor axes.
    no_worker_timeout: seconds the cluster may be without a worker, its local workers take to
    start (default: the sweep file's, else 60 s): a cluster without a worker for that long
    ends the sweep, the cases not ended recorded as failed ("no Dask worker for 60 s: ...").
    """
    out_dir = Path(out_dir)
    bound = (sweep.no_worker_timeout if no_worker_timeout is None
             else check_no_worker_timeout(no_worker_timeout, "--no-worker-timeout"))
    if case_fn is None:
        if sweep.variant is None:  # name the variant the scenario runs by default
            sweep = dataclasses.replace(sweep, variant=load_scenario(sweep.scenario).default_variant)
        check_summary(sweep)
        cases = expand(sweep, nominal or scenario_nominal(sweep))
        _say(progress, f"sweep: {len(cases)} cases; checking each against the scenario and its FMUs")
        check_cases(sweep, cases, progress)
        case_fn = run_cosim_case
    else:
        cases = expand(sweep, nominal or _no_nominal)
    output_folder(out_dir)
    with claimed(out_dir):  # one sweep (or run) at a time writes a folder
        check_manifest(out_dir, sweep)
        _say(progress, f"sweep: {len(cases)} cases into {out_dir}; " + (f"connecting to {scheduler}" if scheduler else
             f"starting {workers or os.cpu_count() or 1} local Dask workers"))
        with dask_client(workers, scheduler, bound) as client:
            records, ran, interrupted = execute(cases, sweep.scenario, out_dir, client, case_fn, retry_failed, progress, bound)
        remove_stale_extractions()  # of the local workers that were killed (or stopped without their atexit)
        columns, rows = table_rows(sweep, cases, records)
        table = out_dir / TABLE
        write_table(table, columns, rows)
        plot = write_summary(rows, sweep.summary, out_dir / SUMMARY_PLOT, title=sweep.path.stem) if rows else None
        result = SweepResult(rows, ran, len(rows) - ran, table, plot)
        if interrupted is not None:
            raise Interrupted(f"interrupted ({signal.Signals(interrupted).name}) after {len(rows)} of {len(cases)} "
                              f"cases ({ran} run now), table written to {table}: run the same command again to resume",
                              result, interrupted)
        return result


def _say(progress: bool | None, text: str) -> None:
    """Print a line about the work ahead on stderr (progress None: only on a terminal)."""
    if progress or (progress is None and sys.stderr.isatty()):
        print(text, file=sys.stderr, flush=True)


def _no_nominal(parameter: str, variant: str | None) -> float:
    raise SweepError(f"a factor axis on {parameter} needs nominal values: pass nominal= to run_sweep")
