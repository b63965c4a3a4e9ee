"""`usv-cosim scenarios`: the shipped scenario and sweep files (orchestrator/spec/shipped.py):
list them, or copy one out to edit."""
from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from orchestrator.errors import ScenarioError
from orchestrator.spec import shipped


def add_parser(subparsers) -> None:
    """Register `scenarios` (list) and `scenarios copy`."""
    p = subparsers.add_parser(
        "scenarios", help="list the shipped scenarios and sweeps, or copy one to edit",
        description="List the shipped scenario and sweep files (run one by name: usv-cosim run case1_line), "
                    "or copy one into a folder to edit it.",
        epilog="example: usv-cosim scenarios\n"
               "         usv-cosim scenarios copy case2_sine my_cases/   # then: usv-cosim run my_cases/case2_sine.toml",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=cmd_list)
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    copy = sub.add_parser("copy", help="write a shipped file (with a sweep's base scenario and the waypoint files "
                                       "they name) into a folder")
    copy.add_argument("name", metavar="NAME", help="a name of `usv-cosim scenarios`")
    copy.add_argument("folder", metavar="DIR", nargs="?", type=Path, default=Path("."), help="folder (default: .)")
    copy.add_argument("--force", action="store_true", help="overwrite files that exist")
    copy.set_defaults(func=cmd_copy)


def cmd_list(args) -> int:
    files = shipped.shipped()
    width = max(map(len, files))
    for name, path in files.items():
        kind, description = shipped.describe(path)
        print(f"{name:{width}s}  {kind:8s}  {description}")
    print(f"\n{len(files)} files in {shipped.SHIPPED_DIR}; run one with `usv-cosim run NAME` "
          "(a sweep: `usv-cosim sweep NAME`)")
    return 0


def cmd_copy(args) -> int:
    files = shipped.shipped()
    name = args.name.removesuffix(".toml")
    if name not in files:
        raise ScenarioError(f"no shipped scenario or sweep {args.name!r}: give one of {', '.join(files)}")
    wanted = [files[name], *shipped.companions(files[name])]
    targets = [args.folder / path.relative_to(files[name].parent) for path in wanted]  # the layout they name
    existing = [str(t) for t in targets if t.exists()]
    if existing and not args.force:
        raise ScenarioError(f"{', '.join(existing)} already exist{'s' if len(existing) == 1 else ''}: remove it, copy into another folder, or give --force")
    args.folder.mkdir(parents=True, exist_ok=True)
    for source, target in zip(wanted, targets):
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, target)
        print(f"wrote {target}")
    return 0
