"""Paced runs against usv-target at 10 Hz and at 50 Hz at once, with the machine's own
scheduling jitter measured by a bare loop in the same run (docs/target.md, "Timing").

    python -m benchmarks.paced_run [--minutes 10] [--rt 50] [--out DIR]

Two targets (build/target/<machine>/usv-target serving the native USVController, FMI 2.0),
each driven by its own `usv-cosim run scenarios/case2_remote.toml` over the loopback, the
50 Hz one with step_size = sample_time = 0.02 s (kappa 1.001, as the scenario's comment says),
and beside them the bare loop of benchmarks/jitter.c sleeping to each 1 ms tick for as long.
With --rt P (0: none) the targets run `--rt P --cpu N` (the 10 Hz one on the first CPU, the
50 Hz one on the last), the masters and the bare loop SCHED_FIFO at P - 1 and P: each where
permitted, what was got is printed. Prints one table row a run (deadline misses of the master,
held commands, lateness, round trip, answer) and the bare loop's figures with the load averages.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = ROOT / "build" / "target" / platform.machine() / "usv-target"
CONTROLLER = ROOT / "build" / "fmus" / "native" / "fmi2" / "USVController.fmu"
SCENARIO = ROOT / "scenarios" / "case2_remote.toml"
RUNS = {"10 Hz": (8161, []),
        "50 Hz": (8162, ["--set", "step_size=0.02", "--set", "controller.sample_time=0.02",
                         "--set", "controller.kappa=1.001"])}


def _fifo(priority: int):
    """A preexec_fn putting the child on SCHED_FIFO at `priority`, where permitted (else it runs as it is)."""
    def apply() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except PermissionError:
            pass
    return apply if priority > 0 else None


def _start_target(port: int, description: Path, rt: int, cpu: int) -> tuple[subprocess.Popen, list[str]]:
    options = ["--rt", str(rt), "--cpu", str(cpu)] if rt else []
    proc = subprocess.Popen([str(TARGET), str(CONTROLLER), "--port", str(port), "--description", str(description),
                             *options], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    while "state ALIVE" not in (line := proc.stdout.readline()):
        if not line:
            raise RuntimeError(f"usv-target did not start: {''.join(lines)}")
        lines.append(line)
    return proc, [line.strip() for line in lines if line.startswith("real time: ")]


def _ms(summary: dict, *keys: str) -> str:
    return " / ".join(f"{summary[k] * 1e3:.3g}" for k in keys)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--rt", type=int, default=50, help="SCHED_FIFO priority of the targets (0: none)")
    parser.add_argument("--out", type=Path, help="where the runs' results go (default: a temporary directory)")
    args = parser.parse_args(argv)
    for path, make in ((TARGET, "make target"), (CONTROLLER, "make fmus")):
        if not path.exists():
            sys.exit(f"{path} is missing: run `{make}`")
    seconds = args.minutes * 60.0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        out = args.out or tmp / "results"
        jitter = tmp / "jitter"
        subprocess.run(["cc", "-std=c99", "-O2", str(ROOT / "benchmarks" / "jitter.c"), "-o", str(jitter)], check=True)
        load_before = os.getloadavg()
        targets, masters, said = [], {}, {}
        try:
            for i, (label, (port, sets)) in enumerate(RUNS.items()):
                description = tmp / f"slave-{port}.xml"
                proc, lines = _start_target(port, description, args.rt, 0 if i == 0 else os.cpu_count() - 1)
                targets.append(proc)
                said[label] = lines
                masters[label] = subprocess.Popen(
                    [str(Path(sys.executable).parent / "usv-cosim"), "run", str(SCENARIO), "--out", str(out / label[:2]),
                     "--set", f"controller.remote=dcp://127.0.0.1:{port}",
                     "--set", f"controller.slave_description={description}",
                     "--set", f"stop_time={seconds:g}", "--set", "t_settle=0", *sets],
                    cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                    preexec_fn=_fifo(args.rt - 1 if args.rt else 0))
            bare = subprocess.run([str(jitter), "1000", str(int(seconds * 1000)), str(args.rt)],
                                  capture_output=True, text=True, check=True)
            for label, proc in masters.items():
                log = proc.communicate(timeout=seconds + 600)[0]
                if proc.returncode != 0:
                    raise RuntimeError(f"the {label} run failed:\n{log}")
        finally:
            for proc in (*masters.values(), *targets):
                proc.kill()
                proc.wait()
        load_after = os.getloadavg()
        print(f"# {args.minutes:g} minutes, SCHED_FIFO priority {args.rt or 'none'}; load average at the start "
              f"{load_before[0]:.1f}, at the end (1, 5, 15 min) {', '.join(f'{x:.1f}' for x in load_after)}")
        for label, lines in said.items():
            print(f"# target {label}: {'; '.join(lines) or 'no real-time options'}")
        if bare.stderr.strip():
            print(f"# bare loop: {bare.stderr.strip()}")
        print("| run | steps | deadline misses | lateness p50 / p99 / max (ms) | held commands | outputs late / lost "
              "| round trip p50 / p99 / max (ms) | answer p50 / max (ms) |")
        print("|---|---|---|---|---|---|---|---|")
        for label in RUNS:
            report = json.loads((out / label[:2] / "timing.json").read_text())
            link = report["remote"]["controller"]
            print(f"| {label} | {report['points']} | {report['deadline_misses']} | "
                  f"{_ms(report['lateness'], 'p50', 'p99', 'max')} | {link['steps_held']} | "
                  f"{link['outputs_late']} / {link['outputs_lost']} | {_ms(link['rtt'], 'p50', 'p99', 'max')} | "
                  f"{_ms(link['answer'], 'p50', 'max')} |")
        figures = bare.stdout.split()[1:]
        late = [float(x) / 1e6 for x in figures[:3]]
        print(f"bare loop, 1 ms period, {int(seconds * 1000)} ticks: late by median {late[0]:.3g} ms, "
              f"p99 {late[1]:.3g} ms, max {late[2]:.3g} ms; {figures[4]} ticks late by over 1 ms, {figures[5]} by over 10 ms")


if __name__ == "__main__":
    main()
