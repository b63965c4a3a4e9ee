"""`usv-cosim export`: a scenario as an SSP 1.0 archive (orchestrator.ssp.writer)."""
from __future__ import annotations

import argparse
from pathlib import Path

from orchestrator.cli.run import scenario_and_overrides

DESCRIPTION = """Write one variant of a scenario as an SSP 1.0 archive (System Structure and
Parameterization) that libcosim (libcosimpy CosimExecution.from_ssp_file), FMPy (fmpy.ssp)
and `usv-cosim run OUT.ssp` run: its FMUs, parameter values, connections and experiment.

libcosim and FMPy step Jacobi (every FMU on the previous step's outputs): a Gauss-Seidel
scenario is exported as Jacobi with the controller's actuation_delay one step longer, to
compensate (docs/ssp.md, "The Jacobi trade"); --as-is exports it unchanged. Links, events and
[realtime] have no SSP counterpart: a line each says what was left out.

example: usv-cosim export scenarios/case1_line.toml --ssp build/case1_line.ssp
example: usv-cosim run build/case1_line.ssp --out results/case1_ssp
"""


def add_parser(subparsers) -> None:
    """Register `export`."""
    p = subparsers.add_parser("export", help="write a scenario as an SSP archive (libcosim, FMPy)",
                              description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file (or an SSP archive)")
    p.add_argument("--ssp", metavar="OUT.ssp", type=Path, required=True, help="the archive to write")
    p.add_argument("--variant", metavar="V", help="variant to export (default: the scenario's default_variant)")
    p.add_argument("--set", action="append", metavar="FMU.PARAM=VALUE",
                   help="override a parameter (or step_size/start_time/stop_time=SECONDS); repeatable")
    p.add_argument("--fmu", action="append", metavar="NAME=PATH",
                   help="use the FMU file PATH for instance NAME; repeatable")
    p.add_argument("--as-is", action="store_true",
                   help="keep the scenario's algorithm and parameters (no Jacobi compensation)")
    p.set_defaults(func=cmd_export)


def cmd_export(args) -> int:
    from orchestrator.ssp.writer import export_ssp

    sc, overrides = scenario_and_overrides(args)
    sc = sc.with_variant(args.variant).with_overrides(overrides)
    result = export_ssp(sc, args.ssp, as_is=args.as_is)
    for note in result.notes:
        print(note)
    exp = result.scenario.experiment
    print(f"wrote {result.path}: {sc.name} ({sc.variant or 'base'}), {len(sc.fmus)} components, "
          f"{len(result.scenario.connections)} connections, {exp.start_time:g} to {exp.stop_time:g} s "
          f"in steps of {exp.step_size:g} s ({exp.algorithm})")
    return 0
