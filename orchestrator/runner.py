"""Run a scenario (one variant) and collect its results: `run_scenario`, `compare_scenario`.

The one place that wires the layers: spec (orchestrator.spec) -> FMUs (orchestrator.bind,
orchestrator.fmi) -> the master with its manipulators and observers (orchestrator.sim)
-> files, metrics, plots (orchestrator.report).

Usable from Dask workers: inputs and the RunResult are picklable, there is no global state
beyond a per-process cache of extracted FMUs (orchestrator.fmi), and every run creates
and frees its own FMU instances.
"""
from __future__ import annotations

import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from orchestrator.bind import ResolvedFMU, check_scenario, sample_period, scenario_events
from orchestrator.dcp.remote import RemoteInstance
from orchestrator.errors import FMUError, Interrupted, OutputError, ScenarioError, UsvCosimError
from orchestrator.report import files, plots
from orchestrator.report.metrics import compute_metrics, signal_columns
from orchestrator.report.timing import FILES as timing_files
from orchestrator.report.timing import write_timing
from orchestrator.sim.events import EventSchedule
from orchestrator.sim.interrupt import StopOnInterrupt
from orchestrator.sim.hooks import Manipulator, Observer
from orchestrator.sim.links import LinkImpairments
from orchestrator.sim.master import Master
from orchestrator.sim.pacing import TimingMonitor, summary
from orchestrator.sim.recorder import Progress, Recorder
from orchestrator.spec.scenario import Scenario, load_scenario

RUN_METRICS = ("wall_time", "run_speed")  # what a run adds to orchestrator.report.metrics.METRICS
RUN_FILES = (files.RESULTS_CSV, files.METRICS_JSON, *plots.PLOTS, *timing_files)  # what a run writes
COMPARE_FILES = (files.METRICS_MD, *plots.PLOTS)  # what a compare writes besides its run folders


@dataclass
class RunResult:
    """Outcome of one run.

    status: "ok", "failed" (an FMU returned Discard/Error/Fatal; `error` says which,
    when and its log; outputs hold the points recorded until then) or "interrupted"
    (Ctrl-C; likewise). time: (n,) s;
    outputs: {"<instance>.<variable>": (n,)}; metrics: see orchestrator.report.metrics.METRICS
    plus wall_time (s, of the master's run: instantiation, initialisation and the steps) and
    run_speed (simulated s per second of that wall time). timing: the timing report
    (orchestrator.sim.pacing; its stepping_speed covers the steps only; its "notes" say how
    link delays and event times were put on the step grid); timing_points: its per-point arrays.
    """

    scenario: str
    variant: str | None
    status: str
    error: str | None
    time: np.ndarray
    outputs: dict[str, np.ndarray]
    metrics: dict[str, float]
    signals: dict[str, str] = field(default_factory=dict)
    out_dir: Path | None = None
    timing: dict = field(default_factory=dict)
    timing_points: dict[str, np.ndarray] = field(default_factory=dict)


def prepare(scenario: Scenario | str | Path, variant: str | None = None,
            overrides: dict | None = None) -> Scenario:
    """The scenario (loaded if a path) with the variant, then the overrides, applied."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    return sc.with_variant(variant).with_overrides(overrides)


@dataclass
class HILHooks:
    """The runtime objects of a scenario's HIL specs: the link impairments, then the event
    schedule (those present), the timing monitor (pacing), and the notes on how link
    delays and event times were put on the step grid."""

    manipulators: list[Manipulator]
    monitor: TimingMonitor
    notes: list[str]


def hil_hooks(sc: Scenario, resolved: dict[str, ResolvedFMU], realtime: float | None = None) -> HILHooks:
    """The HILHooks of a checked scenario; realtime: the pacing factor (None: the
    scenario's [realtime] factor, if any). A scenario with a remote unit runs in real time
    (factor 1; any other is a ScenarioError)."""
    h, hil = sc.experiment.step_size, sc.hil
    links = LinkImpairments(hil.links, h, hil.seed) if hil.links else None
    events, notes = scenario_events(sc, resolved)
    controller, period = sample_period(sc, resolved)
    factor = realtime if realtime is not None else hil.realtime.factor
    remote = [s.name for s in sc.fmus if s.remote is not None]
    if remote and factor not in (None, 1.0):
        raise ScenarioError(f"scenario {sc.name!r}: {', '.join(remote)} is a remote unit, which runs on its own "
                            f"clock: run in real time (factor 1), not at factor {factor:g}")
    monitor = TimingMonitor(h, sample_period=period, controller=controller, factor=1.0 if remote else factor)
    manipulators = [m for m in (links, EventSchedule(events) if events else None) if m is not None]
    return HILHooks(manipulators, monitor, [*(links.notes if links is not None else []), *notes])


def run_scenario(scenario: Scenario | str | Path, variant: str | None = None,
                 overrides: dict | None = None, out_dir: str | Path | None = None,
                 progress: bool = False, manipulators: list[Manipulator] = (),
                 observers: list[Observer] = (), realtime: float | None = None) -> RunResult:
    """Run one variant of a scenario through its FMUs.

    overrides: {"<instance>.<parameter>": value, "step_size"|"start_time"|"stop_time": s}.
    out_dir: if given, results.csv (written as the run goes), metrics.json, the plots and the
    timing report are written there (also for a failed run), after the files of RUN_FILES
    left there by an earlier run are removed (nothing else is). Bad scenarios and an
    output folder that cannot be written raise before any FMU is instantiated. The
    scenario's links and events act after `manipulators` (links, then events); realtime:
    pace to the wall clock at this factor (None: the scenario's [realtime] factor, else as
    fast as possible). Ctrl-C (in the main thread) stops the run at the end of the step in
    progress: its partial results are written with status "interrupted", then Interrupted
    is raised with the RunResult; so does SIGTERM. While it runs, the run holds the output
    folder (files.claimed): a second run into it is refused. A result file that cannot be
    written (a full disk) fails the run (files.OutputError, naming the file); any other
    error after the folder was cleared is written to metrics.json (status "failed") and raised.
    """
    sc = prepare(scenario, variant, overrides)
    resolved = check_scenario(sc)
    if out_dir is None:
        return _run(sc, resolved, None, progress, manipulators, observers, realtime)
    out = files.output_folder(out_dir)
    with files.claimed(out):  # one run at a time writes a folder
        files.clear_outputs(out, RUN_FILES)
        info = dict(scenario=sc.name, variant=sc.variant, signals=signal_columns(sc))
        files.write_metrics(out / files.METRICS_JSON, {}, status="running",
                            error="the run has not ended (if no usv-cosim is running, it was killed)", **info)
        try:
            return _run(sc, resolved, out, progress, manipulators, observers, realtime)
        except (UsvCosimError, OSError) as exc:  # e.g. an FMU that cannot be extracted: the run failed
            files.write_metrics(out / files.METRICS_JSON, {}, status="failed", error=str(exc), **info)
            raise


def _run(sc: Scenario, resolved: dict[str, ResolvedFMU], out: Path | None, progress: bool,
         manipulators: list[Manipulator], observers: list[Observer], realtime: float | None) -> RunResult:
    """run_scenario of a checked scenario, its output folder (if any) claimed and cleared."""
    signals = signal_columns(sc)
    hooks = hil_hooks(sc, resolved, realtime)
    manipulators, monitor, notes = [*manipulators, *hooks.manipulators], hooks.monitor, hooks.notes
    stream = files.ResultsStream(out / files.RESULTS_CSV) if out is not None else None
    recorder = Recorder(sc.experiment.n_steps, sink=stream)
    with StopOnInterrupt() as stop:
        obs = [recorder, stop, *observers]
        if progress:
            obs.append(Progress(sc.experiment.n_steps, f"{sc.name}:{sc.variant or 'base'}"))
        obs.append(monitor)  # last: pacing waits after everything else has seen the point
        status, error = "ok", None
        wall0 = _time.perf_counter()
        master = Master(sc, resolved, manipulators, obs)
        try:
            master.run()
        except Interrupted as exc:
            status, error = "interrupted", str(exc)
        except FMUError as exc:  # after a second Ctrl-C the FMU's code may have seen it
            status, error = (("interrupted", f"interrupted ({stop.reason}); then {exc}") if stop.requested
                             else ("failed", str(exc)))
        except OutputError as exc:  # results.csv: cut back to its last whole row
            status, error = "failed", str(exc)
        finally:
            if stream is not None:
                stream.close()
        wall = _time.perf_counter() - wall0
        metrics = compute_metrics(recorder.time, recorder.outputs, signals, sc.experiment.t_settle)
        simulated = float(recorder.time[-1] - recorder.time[0]) if len(recorder.time) > 1 else 0.0
        metrics["wall_time"] = wall
        metrics["run_speed"] = simulated / wall if wall > 0 else float("nan")
        timing, points = {**monitor.report(), "notes": notes}, monitor.points()
        remote = {name: inst for name, inst in master.instances.items() if isinstance(inst, RemoteInstance)}
        if remote:  # the DCP links: orchestrator.dcp.remote
            timing["remote"] = {name: {**inst.counts(), **{k: summary(v) for k, v in inst.samples().items()}}
                                for name, inst in remote.items()}
            for inst in remote.values():
                points.update({k: v[:len(points["time"])] for k, v in inst.points().items()})
        result = RunResult(sc.name, sc.variant, status, error, recorder.time, recorder.outputs,
                           metrics, signals, out, timing, points)
        if out is not None:
            write_run(result, results_csv=not stream.written)
    if status == "interrupted":
        raise Interrupted(error, result, stop.signum)
    return result


def write_run(result: RunResult, results_csv: bool = True) -> None:
    """results.csv (unless results_csv is False: it was streamed), metrics.json, the PNG plots
    and timing.json/.csv/.png into result.out_dir."""
    out = files.output_folder(result.out_dir)
    if results_csv:
        files.write_csv(out / files.RESULTS_CSV, result.time, result.outputs)
    files.write_metrics(out / files.METRICS_JSON, result.metrics, scenario=result.scenario,
                          variant=result.variant, status=result.status, error=result.error,
                          signals=result.signals)
    with files.writing(out):
        if files.plot_problem(result.time, result.outputs) is None:
            plots.plot_all({result.variant or result.scenario: (result.time, result.outputs)},
                           result.signals, out)
        if result.timing:
            write_timing(out, result.timing, result.timing_points)


def compare_scenario(scenario: Scenario | str | Path, out_dir: str | Path | None = None,
                     overrides: dict | None = None, progress: bool = False,
                     variants: list[str] | None = None, realtime: float | None = None) -> dict[str, RunResult]:
    """Run every variant (or those listed); with out_dir, one folder per variant plus the
    overlaid plots and `metrics.md` (the table of all variants, with their status) in
    out_dir itself. Every variant is checked before the first runs; files of COMPARE_FILES
    and the run folders of this scenario's variants left by an earlier compare are removed
    first. Ctrl-C stops the variant in progress (its partial results written) and runs no
    other; metrics.md says so; then Interrupted is raised with the runs so far (SIGTERM
    likewise). While it runs, the compare holds out_dir (files.claimed).
    realtime: as for run_scenario."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    names = variants or list(sc.variants) or [None]
    for name in names:  # every variant is checked before the first one runs
        check_scenario(prepare(sc, name, overrides))
    if out_dir is None:
        return _compare(sc, names, None, overrides, progress, realtime)
    out = files.output_folder(out_dir)
    with files.claimed(out):  # one compare at a time writes a folder
        files.clear_outputs(out, COMPARE_FILES)
        for sub in out.iterdir():  # an earlier compare's variants (removed from the scenario since)
            if sub.is_dir() and files.run_scenario_name(sub) == sc.name:
                files.clear_outputs(sub, RUN_FILES)
                if not any(sub.iterdir()):
                    sub.rmdir()
        return _compare(sc, names, out, overrides, progress, realtime)


def _compare(sc: Scenario, names: list[str | None], out: Path | None, overrides: dict | None, progress: bool,
             realtime: float | None) -> dict[str, RunResult]:
    """compare_scenario of checked variants, its output folder (if any) claimed and cleared."""
    runs: dict[str, RunResult] = {}
    interrupted = None
    with StopOnInterrupt() as stop:
        for name in names:
            key = name or "base"
            try:
                if stop.requested:
                    raise Interrupted(f"interrupted ({stop.reason}) before it started", signum=stop.signum)
                runs[key] = run_scenario(sc, name, overrides, out / key if out is not None else None, progress,
                                         realtime=realtime)
            except Interrupted as exc:
                if exc.result is not None:
                    runs[key] = exc.result
                not_run = [n or "base" for n in names if (n or "base") not in runs]
                interrupted = f"variant {key}: {exc}" + (f"; not run: {', '.join(not_run)}" if not_run else "")
                break
        if out is not None:
            ok = {k: (r.time, r.outputs) for k, r in runs.items() if files.plot_problem(r.time, r.outputs) is None}
            with files.writing(out):
                if ok:
                    plots.plot_all(ok, next(iter(runs.values())).signals, out)
                table = files.metrics_table({k: {"status": r.status, **r.metrics} for k, r in runs.items()})
                (out / files.METRICS_MD).write_text(table + "\n" + (f"\n{interrupted}\n" if interrupted else ""))
    if interrupted is not None or stop.requested:
        raise Interrupted(interrupted or f"interrupted ({stop.reason})", runs, stop.signum)
    return runs
