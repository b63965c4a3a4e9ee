"""benchmarks/run.py's report: a run of some modules (--only) replaces their rows and keeps the
others' (a figure goes only when it is measured again)."""
from __future__ import annotations

from benchmarks import run
from benchmarks.common import Figure


def test_a_partial_run_replaces_its_modules_rows_and_keeps_the_others(tmp_path):
    old = tmp_path / "RESULTS.md"
    old.write_text(run.render({"bench_a": [Figure("a step", 1.0, "us")], "bench_b": [Figure("b step", 2.0, "us")]})
                   + "| paced_run | misses | 0 | | | | | | by hand |\n")
    report = run.render({"bench_b": [Figure("b step", 3.0, "us", "main", 6.0)]}, run.kept_rows(old, ["bench_b"]))
    rows = [line for line in report.splitlines() if line.startswith("| ") and not line.startswith(("| module", "|---"))]
    assert [r.split("|")[1].strip() for r in rows] == ["bench_a", "bench_b", "paced_run"]
    assert "| bench_a | a step | 1 | us |" in rows[0] and "| bench_b | b step | 3 | us | main | 6 | 0.5 |" in rows[1]
    assert rows[2] == "| paced_run | misses | 0 | | | | | | by hand |"
    assert "this run: bench_b; the other rows from earlier runs" in report
    assert "| bench_b | b step | 2 |" not in report
