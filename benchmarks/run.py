"""Run every benchmarks/bench_*.py and write the table of figures to a Markdown file.

    python -m benchmarks.run --out benchmarks/RESULTS.md [--only NAME ...]

With --only, the rows of the other modules already in the file are kept as they are (a figure
is replaced only by a new measurement of it), and the header names what this run measured.

BLAS thread counts are pinned to one thread before numpy is imported, so the figures
measure our code and not the thread pool; the table says so.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import importlib  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

from benchmarks.common import Figure  # noqa: E402

HERE = Path(__file__).resolve().parent


def discover() -> list[str]:
    """Module names of the benchmark modules, sorted."""
    return sorted(p.stem for p in HERE.glob("bench_*.py"))


def _fmt(x: float | None) -> str:
    if x is None:
        return ""
    return f"{x:.3g}" if abs(x) < 1e4 else f"{x:.0f}"


def kept_rows(path: Path, measured: list[str]) -> dict[str, list[str]]:
    """{module: its table rows} of the modules in the report at `path` other than `measured`."""
    rows: dict[str, list[str]] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            module = line.split("|")[1].strip() if line.startswith("| ") else ""
            if module and module not in ("module", *measured) and not module.startswith("---"):
                rows.setdefault(module, []).append(line)
    return rows


def render(results: dict[str, list[Figure] | str], kept: dict[str, list[str]] | None = None) -> str:
    """The Markdown report: one table of all figures (the measured ones and the `kept` rows of other
    modules, by module name), then failures if any."""
    kept = kept or {}
    measured = f" (this run: {', '.join(results)}; the other rows from earlier runs)" if kept else ""
    lines = [
        "# Benchmark results",
        "",
        f"Measured {datetime.date.today().isoformat()}{measured} on {platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}; "
        "BLAS pinned to 1 thread (OMP/OPENBLAS/MKL_NUM_THREADS=1). "
        "Each figure's baseline is measured in the same run; ratio = value / baseline.",
        "",
        "| module | figure | value | unit | baseline | baseline value | ratio | target | note |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    failures = []
    for module in sorted({*results, *kept}):
        if module in kept:
            lines += kept[module]
            continue
        figures = results[module]
        if isinstance(figures, str):
            failures.append((module, figures))
            continue
        for f in figures:
            lines.append(
                f"| {module} | {f.name} | {_fmt(f.value)} | {f.unit} | {f.baseline} | "
                f"{_fmt(f.baseline_value)} | {_fmt(f.ratio)} | {f.target} | {f.note} |"
            )
    if failures:
        lines += ["", "## Failed benchmarks", ""]
        lines += [f"- `{m}`: {err}" for m, err in failures]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=HERE / "RESULTS.md", help="Markdown file to write")
    parser.add_argument("--only", nargs="*", help="run only these modules (e.g. bench_controller)")
    args = parser.parse_args(argv)
    names = args.only or discover()
    results: dict[str, list[Figure] | str] = {}
    for name in names:
        print(f"running {name} ...", flush=True)
        try:
            module = importlib.import_module(f"benchmarks.{name}")
            results[name] = list(module.run())
        except Exception as exc:  # a failed benchmark is reported, the others still run
            traceback.print_exc()
            results[name] = f"{type(exc).__name__}: {exc}"
    report = render(results, kept_rows(args.out, names) if args.only else None)
    args.out.write_text(report)
    print(report)
    return 1 if any(isinstance(v, str) for v in results.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
