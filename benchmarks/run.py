"""Run every benchmarks/bench_*.py and write the table of figures to a Markdown file.

    python -m benchmarks.run --out benchmarks/RESULTS.md [--only NAME ...]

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


def render(results: dict[str, list[Figure] | str]) -> str:
    """The Markdown report: one table of all figures, then failures if any."""
    lines = [
        "# Benchmark results",
        "",
        f"Measured {datetime.date.today().isoformat()} on {platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}; "
        "BLAS pinned to 1 thread (OMP/OPENBLAS/MKL_NUM_THREADS=1). "
        "Each figure's baseline is measured in the same run; ratio = value / baseline.",
        "",
        "| module | figure | value | unit | baseline | baseline value | ratio | target | note |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    failures = []
    for module, figures in results.items():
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
    report = render(results)
    args.out.write_text(report)
    print(report)
    return 1 if any(isinstance(v, str) for v in results.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
