"""`usv-cosim plot`: redraw the plots of a results folder (one run, or a compare folder)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from orchestrator.errors import UsvCosimError
from orchestrator.report import files as results
from orchestrator.report import plots


def add_parser(subparsers) -> None:
    """Register `plot`."""
    p = subparsers.add_parser(
        "plot", help="plot a results folder",
        description="Draw trajectory, velocities, thrust, observer and error plots from RESULTS "
                    "(a folder with results.csv, or a compare folder whose subfolders have one: "
                    "overlaid).",
        epilog="example: usv-cosim plot results/case2_sine --out figures/",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results", metavar="RESULTS", type=Path, help="results folder")
    p.add_argument("--out", metavar="DIR", type=Path, help="where to write the PNGs (default: RESULTS)")
    p.set_defaults(func=cmd_plot)


def cmd_plot(args) -> int:
    folders = results.run_folders(args.results)
    out_dir = results.output_folder(args.out or args.results)
    runs, signals = results.read_runs(folders)
    problems = {d.name: f"{d / results.RESULTS_CSV} {p}" for d, (t, outputs) in zip(folders, runs.values())
                if (p := results.plot_problem(t, outputs)) is not None}
    if len(problems) == len(runs):
        raise UsvCosimError(f"nothing to plot: {next(iter(problems.values()))}; plot the folder of a run "
                            "that recorded at least two points")
    for name, problem in problems.items():
        print(f"usv-cosim plot: left out {name}: {problem}", file=sys.stderr)
        del runs[name]
    for path in plots.plot_all(runs, signals, out_dir):
        print(path)
    return 0
