"""`usv-cosim identify PLANT`: the controller's model fitted to a plant FMU (orchestrator/identify.py)."""
from __future__ import annotations

import argparse
from pathlib import Path

from orchestrator.cli.run import parse_assignment, parse_value


def add_parser(subparsers) -> None:
    """Register `identify`."""
    p = subparsers.add_parser(
        "identify", help="fit the controller's vessel model and thrust limits to a plant FMU",
        description="Run standard manoeuvres on the plant FMU alone (surge steps, a 10/10 zig-zag, a turning "
                    "circle; a 20/20 zig-zag to validate; limit probes), fit the controller's m11 .. d33 by "
                    "least squares on the responses, observe the thrust limits, and print them with the "
                    "validation's NRMSE and the --set arguments that give them to the controller "
                    "(docs/identify.md).",
        epilog="example: usv-cosim identify native/fmi2/USVPlantHiFi --out hifi.toml\n"
               "example: usv-cosim identify their_plant.fmu --mapping u=surge_speed --set mass=55\n"
               "then:    usv-cosim compare case1_hifi --set controller.m11=... (the printed line)",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("plant", metavar="PLANT", help="plant FMU file or built-in name (e.g. native/fmi2/USVPlant)")
    p.add_argument("--mapping", action="append", metavar="CONTRACT=THEIRS",
                   help="the plant's name of a contract variable (tau_u tau_r u v r psi); repeatable")
    p.add_argument("--set", action="append", metavar="PARAM=VALUE", help="set a plant parameter; repeatable")
    p.add_argument("--force", type=float, default=5.0, metavar="N",
                   help="surge force F of the manoeuvres (N, default 5; below the thrust limit)")
    p.add_argument("--moment", type=float, default=0.5, metavar="N.m",
                   help="yaw moment N of the manoeuvres (N.m, default 0.5; below the limit)")
    p.add_argument("--probe", type=float, default=100.0, metavar="P",
                   help="command of the limit probes (N and N.m, default 100; a limit above it is not observed)")
    p.add_argument("--step", type=float, default=0.1, metavar="S", help="communication step (s, default 0.1)")
    p.add_argument("--out", type=Path, metavar="FILE.toml", help="write the variant table [variants.identified]")
    p.set_defaults(func=cmd_identify)


def cmd_identify(args) -> int:
    from orchestrator import identify
    from orchestrator.errors import ScenarioError

    if args.out is not None and args.out.is_dir():
        raise ScenarioError(f"--out {args.out} is a folder: give the path of the .toml file to write")
    mapping = dict(parse_assignment(item, "--mapping") for item in args.mapping or [])
    overrides = {}
    for item in args.set or []:
        key, value = parse_assignment(item, "--set")
        overrides[key] = parse_value(value)
    plant = identify.open_plant(args.plant, mapping, overrides)
    settings = identify.Settings(force=args.force, moment=args.moment, probe=args.probe, step=args.step)
    result = identify.identify(plant, settings)
    print(f"## {plant.path.name}: the controller's model (eq. 1), fitted on "
          f"{', '.join(r.manoeuvre.name for r in result.records if r.manoeuvre.role == 'fit')}")
    print(identify.report(result))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(identify.variant_toml(result, plant.path.name))
        print(f"variant [variants.identified] written to {args.out}")
    plant_args = "".join(f" --set plant.{k.removeprefix('plant.')}={v}" for k, v in overrides.items())
    print("run a scenario with it:\n  usv-cosim compare SCENARIO --fmu plant=" + str(plant.path) + plant_args
          + " " + identify.set_arguments(result))
    if mapping:
        names = ", ".join(f'{k} = "{v}"' for k, v in mapping.items())
        print(f"  with the plant's [fmus.mapping] in the scenario: {names}")
    return 0
