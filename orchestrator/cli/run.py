"""`usv-cosim run` and `usv-cosim compare`."""
from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

from orchestrator.errors import Interrupted, ScenarioError
from orchestrator.report.files import metrics_table
from orchestrator.spec.scenario import Scenario, load_scenario

# the metrics the terminal table shows (metrics.json holds all of them)
TABLE_METRICS = [
    "rms_position_error", "max_position_error", "mean_cross_track_error", "max_cross_track_error",
    "settling_time", "peak_tau_u", "peak_tau_r", "max_dtau_u", "max_dtau_r",
    "observer_rms_error_u", "observer_rms_error_v", "observer_rms_error_r",
    "solve_time_median", "solve_time_p95", "solve_time_max", "solver_failures", "run_speed",
]


def parse_assignment(text: str, what: str) -> tuple[str, str]:
    """'key=value' -> (key, value); ScenarioError naming `what` otherwise."""
    key, eq, value = text.partition("=")
    if not eq or not key.strip():
        raise ScenarioError(f"{what} {text!r}: expected KEY=VALUE")
    return key.strip(), value.strip()


def parse_value(text: str):
    """A --set value: a TOML literal (number, true/false, "string"), else the bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def scenario_and_overrides(args) -> tuple[Scenario, dict]:
    """The scenario of args.scenario with the --fmu files, and the --set overrides."""
    sc = load_scenario(args.scenario)
    for item in args.fmu or []:
        name, path = parse_assignment(item, "--fmu")  # a file (from here) or a built-in name
        sc = sc.with_fmu(name, str(Path(path).resolve()) if Path(path).exists() else path)
    overrides = {}
    for item in args.set or []:
        key, value = parse_assignment(item, "--set")
        overrides[key] = parse_value(value)
    return sc, overrides


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file or SSP archive (.ssp)")
    p.add_argument("--out", metavar="DIR", type=Path, help="results folder (default: results/<scenario>)")
    p.add_argument("--set", action="append", metavar="FMU.PARAM=VALUE",
                   help="override a parameter (or step_size/start_time/stop_time=SECONDS); repeatable")
    p.add_argument("--fmu", action="append", metavar="NAME=PATH",
                   help="use the FMU file PATH (or a built-in name: usv-cosim fmus list) for instance NAME; repeatable")
    p.add_argument("--realtime", nargs="?", const=1.0, type=float, metavar="FACTOR",
                   help="pace every communication point to the wall clock, FACTOR times faster than "
                        "real time (default 1); the timing report is written for every run")


def add_parser(subparsers) -> None:
    """Register `run` and `compare`."""
    p = subparsers.add_parser(
        "run", help="run one variant of a scenario",
        description="Run a scenario through its FMUs and write results.csv, metrics.json and plots.",
        epilog="example: usv-cosim run scenarios/case2_sine.toml --variant method_II "
               "--set plant.dist_v_bias=2 --out results/c2_m2\n"
               "example: usv-cosim run scenarios/case2_hil.toml --realtime 10   # paced, 10x real time",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(p)
    p.add_argument("--variant", metavar="V", help="variant to apply (default: the scenario's default_variant)")
    p.set_defaults(func=cmd_run)
    p = subparsers.add_parser(
        "compare", help="run every variant of a scenario and tabulate them",
        description="Run all variants into DIR/<variant>/, overlay their plots in DIR and print "
                    "one metrics table (also written to DIR/metrics.md).",
        epilog="example: usv-cosim compare scenarios/case1_line.toml --out results/case1_line\n"
               "example: usv-cosim compare scenarios/case1_line.toml "
               "--variants proposed,native_fmi2,native_me_fmi3   # the plant in C, as CS and ME",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(p)
    p.add_argument("--variants", metavar="V,V,...", help="run only these variants, in this order (default: all)")
    p.set_defaults(func=cmd_compare)


def _print_timing(result) -> None:
    """The run's notes (link delays, event times on the step grid) and its timing report."""
    from orchestrator.report.timing import format_report

    for note in result.timing.get("notes", []):
        print(f"note: {note}")
    if result.timing:
        print(format_report(result.timing))


def cmd_run(args) -> int:
    from orchestrator.runner import run_scenario

    sc, overrides = scenario_and_overrides(args)
    variant = args.variant if args.variant is not None else sc.default_variant
    out = args.out or Path("results") / sc.name / (variant or "base")
    try:
        result = run_scenario(sc, args.variant, overrides, out_dir=out, progress=True, realtime=args.realtime)
    except Interrupted as exc:
        raise Interrupted(f'{exc}; partial results written to {out} (status "interrupted")', exc.result, exc.signum) from None
    print(metrics_table({variant or "base": result.metrics}, TABLE_METRICS))
    _print_timing(result)
    print(f"results written to {out}")
    if result.status != "ok":
        print(f"usv-cosim run: run failed: {result.error}", file=sys.stderr)
        return 1
    return 0


def cmd_compare(args) -> int:
    from orchestrator.runner import compare_scenario

    sc, overrides = scenario_and_overrides(args)
    variants = [v.strip() for v in args.variants.split(",")] if args.variants else None
    for name in variants or []:
        sc.with_variant(name)  # an unknown name fails here, before any run
    out = args.out or Path("results") / sc.name
    try:
        runs = compare_scenario(sc, out, overrides, progress=True, variants=variants, realtime=args.realtime)
    except Interrupted as exc:
        raise Interrupted(f"{exc}; partial results written to {out} (metrics.md)", exc.result, exc.signum) from None
    print(f"## {sc.name}: {sc.description}".rstrip(": "))
    print(metrics_table({k: r.metrics for k, r in runs.items()}, TABLE_METRICS))
    for name, result in runs.items():
        print(f"{name}:")
        _print_timing(result)
    print(f"results written to {out}")
    failed = [f"{k}: {r.error}" for k, r in runs.items() if r.status != "ok"]
    for line in failed:
        print(f"usv-cosim compare: run failed: {line}", file=sys.stderr)
    return 1 if failed else 0
