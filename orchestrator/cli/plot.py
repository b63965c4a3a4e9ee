"""`usv-cosim plot`: redraw the plots of a results folder (one run, or a compare folder)."""
from __future__ import annotations

import argparse
import json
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


def _signals(folder: Path, columns) -> dict[str, str]:
    meta = folder / results.METRICS_JSON
    if meta.is_file():
        try:
            return json.loads(meta.read_text()).get("signals", {})
        except json.JSONDecodeError as exc:
            raise UsvCosimError(f"{str(meta)!r} is not valid JSON ({exc}): delete it (the plots then "
                                "assume the contract's names) or write it again with `usv-cosim run`") from exc
    # without metrics.json, assume the contract's names on instances `plant` and `controller`
    return {c: c for c in columns}


def cmd_plot(args) -> int:
    folder = args.results
    if not folder.is_dir():
        problem = "is a file, not a folder" if folder.exists() else "does not exist"
        raise UsvCosimError(f"results folder {str(folder)!r} {problem}: give the --out folder of "
                            "`usv-cosim run` or `usv-cosim compare`")
    if (folder / results.RESULTS_CSV).is_file():
        runs_dirs = [folder]
    else:
        runs_dirs = sorted(p.parent for p in folder.glob(f"*/{results.RESULTS_CSV}"))
    if not runs_dirs:
        raise UsvCosimError(f"no {results.RESULTS_CSV} in {str(folder)!r} or its subfolders "
                            "(write one with `usv-cosim run` or `usv-cosim compare`)")
    out_dir = results.output_folder(args.out or folder)
    runs, signals = {}, {}
    for d in runs_dirs:
        t, outputs = results.read_csv(d / results.RESULTS_CSV)
        runs[d.name] = (t, outputs)
        signals = signals or _signals(d, outputs)
    for path in plots.plot_all(runs, signals, out_dir):
        print(path)
    return 0
