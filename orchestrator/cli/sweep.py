"""`usv-cosim sweep`: a Monte Carlo or parameter sweep on Dask (orchestrator.sweep)."""
from __future__ import annotations

import argparse
from pathlib import Path

from orchestrator.errors import ScenarioError
from orchestrator.spec.sweep import NO_WORKER_TIMEOUT, SweepError, load_sweep
from orchestrator.sweep import run_sweep

DESCRIPTION = """Monte Carlo and parameter sweeps on Dask: one co-simulation a case, in a worker process.

example: usv-cosim sweep scenarios/sweep_robustness.toml --workers 2 --out results/robustness
example: usv-cosim sweep SWEEP.toml --scheduler tcp://10.0.0.5:8786     # an existing cluster

The output folder holds `cases.jsonl` (every finished case, appended as it ends),
`results.csv` (one row a case: its parameters, status, error and metrics) and
`summary.png`. Running the same command again resumes: cases already recorded are not run
again. With `--scheduler`, the workers must see the sweep's scenario and FMU files at the
same paths (a shared file system). A cluster without a worker for --no-worker-timeout
seconds ends the sweep: the cases not ended are recorded as failed (run them with
--retry-failed). The sweep file format: orchestrator/spec/sweep.py.
"""


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `sweep` subcommand to the CLI's subparsers."""
    parser = subparsers.add_parser(
        "sweep", help="run a Monte Carlo / parameter sweep on Dask",
        description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep_file", metavar="SWEEP.toml", type=Path, help="sweep file (format: orchestrator/spec/sweep.py)")
    parser.add_argument("--workers", metavar="N", type=int, default=None, help="worker processes of the local cluster (default: one a core)")
    parser.add_argument("--scheduler", metavar="ADDRESS", default=None,
                        help="address of an existing Dask scheduler, e.g. tcp://host:8786 (instead of a local cluster)")
    parser.add_argument("--out", metavar="DIR", type=Path, default=None, help="output folder (default: results/sweeps/<sweep name>)")
    parser.add_argument("--retry-failed", action="store_true", help="run the recorded failed cases again")
    parser.add_argument("--no-worker-timeout", metavar="SECONDS", type=float, default=None,
                        help="seconds the Dask cluster may be without a worker (and a local worker takes to start) "
                             "before the sweep records the cases not ended as failed and ends (default: the sweep "
                             f"file's no_worker_timeout, else {NO_WORKER_TIMEOUT:g})")
    parser.set_defaults(func=main)
    return parser


def main(args: argparse.Namespace) -> int:
    """Run the `sweep` subcommand; prints a one-line account and the output paths."""
    sweep = load_sweep(args.sweep_file)
    out = args.out or Path("results") / "sweeps" / sweep.path.stem
    try:
        result = run_sweep(sweep, out, workers=args.workers, scheduler=args.scheduler, retry_failed=args.retry_failed,
                           no_worker_timeout=args.no_worker_timeout)
    except ScenarioError as exc:
        raise SweepError(f"{sweep.path}: {exc}") from exc
    print(f"{len(result.rows)} cases: {result.ran} run, {result.resumed} resumed, {result.failed} failed")
    print(f"table: {result.table}")
    if result.plot:
        print(f"summary plot: {result.plot}")
    return 0
