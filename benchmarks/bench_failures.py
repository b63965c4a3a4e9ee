"""Stress every failure path of the two FMUs and count the crashes (docs/other_tools.md, "Errors").

    python -m benchmarks.bench_failures [--processes 300] [--valgrind 3] [--evidence]

Each process is a plain fmpy host (no usv-cosim import) that runs every failure path
`--iterations` times and exits: a bad parameter, a bad file (trajectory_file naming a
folder), a NaN and an impossible input, garbage states (random bytes, a crafted pickle, a
truncated state), calls FMI forbids (doStep before initialisation, a fixed parameter set
during the run, doStep with h = nan or time going back, getReal of a String), and calls
going on after a failed initialisation. Every path checks the status and log it expects.
Heap corruption shows late, often at exit, so the unit is a whole process:

- `--processes` processes under glibc's heap checks (MALLOC_CHECK_=3: abort on the first
  inconsistency), counting aborts, other signals, other non-zero exits, failed checks and
  fmi2Fatal answers (our FMUs never give one);
- `--valgrind` processes under valgrind memcheck with PYTHONMALLOC=malloc (so that every
  Python object is a malloc block valgrind tracks), counting invalid reads, writes and frees
  by where they happen: glibc's dynamic loader expanding $ORIGIN rpaths (strncmp reads 8
  bytes at a time past a short string: valgrind's known false positive, also present with no
  FMU loaded), pythonfmu's `finalizePythonInterpreter` at exit, or anywhere else;
- `--evidence`: valgrind on a process that loads no FMU (imports only) and on a minimal
  pythonfmu FMU built without fmus/build/python.py's entry module, to show which reports are whose.

`make bench` runs the short mode (`run()`): 20 processes and one valgrind process.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from benchmarks.common import Figure
from fmus.build.python import ensure_built

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "build" / "fmus"
TIMEOUT = 3600  # s per valgrind process (each takes a few minutes on a quiet machine)

# One host process: argv = folder with both FMUs, iterations. Prints one JSON line.
DRIVER = r'''
import json, math, os, pickle, sys, tempfile
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

folder, iterations = sys.argv[1], int(sys.argv[2])
KINDS = ("USVPlant", "USVController")
MD = {k: read_model_description(f"{folder}/{k}.fmu") for k in KINDS}
DIRS = {k: extract(f"{folder}/{k}.fmu") for k in KINDS}
statuses = {"OK": 0, "Warning": 0, "Discard": 0, "Error": 0, "Fatal": 0}
NAMES = list(statuses)


class Evil:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return os.mkdir, (self.path,)


class Host:
    def __init__(self, kind, name):
        self.md = MD[kind]
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.errors = []
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=DIRS[kind], modelIdentifier=kind,
                               instanceName=name)
        self.slave.instantiate(callbacks=self.callbacks, loggingOn=True)

    def _log(self, env, instance, status, category, message):
        if status >= 3:
            self.errors.append(message.decode("utf-8", "replace"))

    def call(self, name, *args):
        """The status of one call (counted)."""
        try:
            getattr(self.slave, name)(*args)
            status = 0
        except FMICallException as exc:
            status = exc.status
        statuses[NAMES[status]] += 1
        return status

    def set(self, **values):
        for name, value in values.items():
            v = self.vars[name]
            self.call(f"set{v.type}", [v.valueReference], [value])

    def get(self, name):
        v = self.vars[name]
        return getattr(self.slave, f"get{v.type}")([v.valueReference])[0]

    def init(self, **parameters):
        self.call("setupExperiment", None, 0.0)
        self.call("enterInitializationMode")
        self.set(**parameters)
        return self.call("exitInitializationMode")

    def step(self, t, h=0.1):
        return self.call("doStep", t, h)

    def close(self):
        self.call("terminate")
        self.slave.freeInstance()


def bad_parameter():
    h = Host("USVPlant", "bad_parameter")
    ok = h.init(m22=-3.0) == 0 and h.step(0.0) == 2 and "m22 = -3.0 must be > 0" in h.errors[-1]
    h.close()
    return ok


def bad_file():
    h = Host("USVController", "bad_file")
    ok = h.init(trajectory_kind="waypoints", trajectory_file=folder) == 0 and h.step(0.0) == 2
    ok = ok and "is not a file" in h.errors[-1]
    h.close()
    return ok


def bad_input():
    p, c = Host("USVPlant", "nan_plant"), Host("USVController", "huge_ctrl")
    ok = p.init() == 0 and c.init() == 0 and p.step(0.0) == 0 and c.step(0.0) == 0
    p.set(tau_r=float("nan"))
    c.set(u=1e308)
    ok = ok and p.step(0.1) == 2 and c.step(0.1) == 2 and math.isfinite(c.get("tau_u"))
    p.set(tau_r=0.0)
    c.set(u=0.0)
    ok = ok and p.step(0.1) == 0 and c.step(0.1) == 0
    p.close()
    c.close()
    return ok


def garbage_state():
    ok, marker = True, os.path.join(tempfile.mkdtemp(), "pwned")
    for kind in KINDS:
        h = Host(kind, f"garbage_{kind}")
        ok = ok and h.init() == 0 and h.step(0.0) == 0
        state = h.slave.getFMUstate()
        good = h.slave.serializeFMUstate(state)
        h.slave.freeFMUstate(state)
        for blob in (os.urandom(200), pickle.dumps(Evil(marker)), good[:len(good) // 2], b""):
            restored = h.slave.deSerializeFMUstate(blob)
            ok = ok and h.call("setFMUstate", restored) == 0 and "fmi2SetFMUstate refused" in h.errors[-1]
            h.slave.freeFMUstate(restored)
            ok = ok and h.step(0.1) == 2 and h.step(0.1) == 0 and h.call("doStep", 0.2, 0.1) == 0
            state = h.slave.deSerializeFMUstate(good)  # back to t = 0.1
            ok = ok and h.call("setFMUstate", state) == 0
            h.slave.freeFMUstate(state)
        h.close()
    return ok and not os.path.exists(marker)


def forbidden_calls():
    h = Host("USVController", "forbidden")
    ok = h.step(0.0) == 2 and "follows fmi2ExitInitializationMode" in h.errors[-1]
    ok = ok and h.init() == 0 and h.step(0.0) == 0
    h.set(Np=30)
    ok = ok and h.get("Np") == 10 and h.step(0.1) == 2 and h.step(0.1) == 0
    ok = ok and h.step(0.2, float("nan")) == 2 and h.step(0.1) == 2 and h.step(0.2) == 0
    ok = ok and math.isnan(h.slave.getReal([h.vars["method"].valueReference])[0]) and h.step(0.3) == 2
    h.close()
    return ok


def after_failure():
    h = Host("USVController", "after_failure")
    ok = h.init(kappa=1.5) == 0
    for k in range(5):
        h.set(x=float(k))
        ok = ok and h.step(0.0) == 2 and "initialisation failed" in h.errors[-1] and h.get("tau_u") == 0.0
        state = h.slave.getFMUstate()
        ok = ok and h.call("setFMUstate", state) == 0
        h.slave.freeFMUstate(state)
    ok = ok and h.call("terminate") == 0
    h.close()
    return ok


PATHS = (bad_parameter, bad_file, bad_input, garbage_state, forbidden_calls, after_failure)
failed = {f.__name__: 0 for f in PATHS}
for _ in range(iterations):
    for path in PATHS:
        if not path():
            failed[path.__name__] += 1
print(json.dumps({"failed": failed, "checks": iterations * len(PATHS), "statuses": statuses}), flush=True)
'''

# A process that loads no FMU: the same imports as DRIVER (the valgrind baseline).
IMPORTS_ONLY = "import fmpy, fmpy.fmi2, numpy, scipy.linalg, osqp; print('{}')"

# A minimal pythonfmu FMU, built with pythonfmu alone (no fmus/build/python.py entry module).
MINIMAL = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class Minimal(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y = current_time + step_size
        return True
'''
MINIMAL_DRIVER = r'''
import sys
from fmpy import simulate_fmu
simulate_fmu(sys.argv[1], stop_time=0.3, step_size=0.1)
print("{}")
'''

SIGNALS = {-6: "SIGABRT", -11: "SIGSEGV", -7: "SIGBUS", -4: "SIGILL", 134: "SIGABRT", 139: "SIGSEGV"}
CORRUPTION = re.compile(r"corrupted|double free|free\(\): |malloc\(\): |munmap_chunk|realloc\(\)")


def _process(command: list[str], env: dict, timeout: float) -> dict:
    """Run one process; its exit, the corruption messages glibc printed and the driver's JSON."""
    start = time.perf_counter()
    try:
        run = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"outcome": "timeout", "seconds": timeout, "stderr": "", "report": None}
    lines = [line for line in run.stdout.splitlines() if line.startswith("{")]
    report = json.loads(lines[-1]) if lines else None
    if run.returncode in SIGNALS:
        outcome = SIGNALS[run.returncode]
    elif run.returncode < 0:
        outcome = f"signal {-run.returncode}"
    elif run.returncode:
        outcome = f"exit {run.returncode}"
    else:
        outcome = "ok" if report is not None else "no report"
    return {"outcome": outcome, "seconds": time.perf_counter() - start, "stderr": run.stderr,
            "corruption": bool(CORRUPTION.search(run.stderr)), "report": report}


def malloc_check(folder: Path, processes: int, iterations: int, jobs: int = 2) -> dict:
    """`processes` driver processes under MALLOC_CHECK_=3 (`jobs` at a time): counts."""
    env = {**os.environ, "MALLOC_CHECK_": "3", "MALLOC_PERTURB_": "165"}
    command = [sys.executable, "-X", "faulthandler", "-c", DRIVER, str(folder), str(iterations)]
    with ThreadPoolExecutor(jobs) as pool:
        results = list(pool.map(lambda _: _process(command, env, 600), range(processes)))
    return _summary(results)


def _summary(results: list[dict]) -> dict:
    outcomes = collections.Counter(r["outcome"] for r in results)
    failed, checks, statuses = collections.Counter(), 0, collections.Counter()
    for r in results:
        if r["report"]:
            failed.update(r["report"]["failed"])
            checks += r["report"]["checks"]
            statuses.update(r["report"]["statuses"])
    crashes = [r["stderr"][-600:] for r in results if r["outcome"] != "ok"]
    return {"processes": len(results), "outcomes": dict(outcomes), "aborts": outcomes["SIGABRT"],
            "crashes": len(results) - outcomes["ok"], "corruption_messages": sum(r.get("corruption", False)
                                                                                 for r in results),
            "failed_checks": sum(failed.values()), "failed_by_path": dict(failed), "checks": checks,
            "fatal": statuses["Fatal"], "calls": sum(statuses.values()), "seconds": sum(r["seconds"] for r in results),
            "crash_tails": crashes[:3]}


# -- valgrind ---------------------------------------------------------------------------------
_ERROR = re.compile(r"^==\d+== (Invalid (read|write) of size \d+|Invalid free\(\)|Mismatched free\(\).*)$")


def classify(log: str) -> collections.Counter:
    """Invalid accesses in a valgrind log by where they happen (see the module docstring)."""
    counts = collections.Counter()
    lines = log.splitlines()
    for i, line in enumerate(lines):
        if not _ERROR.match(line):
            continue
        frames = []
        for follow in lines[i + 1:i + 40]:
            if not re.match(r"^==\d+==\s+(at|by) ", follow):
                break
            frames.append(follow)
        stack = "\n".join(frames)
        if "finalizePythonInterpreter" in stack:
            counts["pythonfmu finalizePythonInterpreter at exit"] += 1
        elif "dl-load.c" in stack and "strncmp" in (frames[0] if frames else ""):
            counts["ld.so rpath strncmp (valgrind false positive)"] += 1
        else:
            counts["elsewhere"] += 1
    return counts


def valgrind(command: list[str], runs: int = 1) -> dict:
    """Run `command` under memcheck `runs` times; invalid accesses by place, and the exits."""
    if shutil.which("valgrind") is None:
        return {"available": False}
    env = {**os.environ, "PYTHONMALLOC": "malloc"}
    counts, outcomes, seconds = collections.Counter(), collections.Counter(), 0.0
    failed = 0
    for _ in range(runs):
        with tempfile.NamedTemporaryFile("r", suffix=".vg") as log:
            result = _process(["valgrind", "--error-limit=no", "--num-callers=40", f"--log-file={log.name}",
                               *command], env, TIMEOUT)
            counts.update(classify(Path(log.name).read_text(errors="replace")))
        outcomes[result["outcome"]] += 1
        seconds += result["seconds"]
        if result["report"] and "failed" in result["report"]:
            failed += sum(result["report"]["failed"].values())
    return {"available": True, "runs": runs, "by_place": dict(counts), "outcomes": dict(outcomes),
            "failed_checks": failed, "seconds": seconds}


def _minimal_fmu(folder: Path) -> Path:
    from pythonfmu import FmuBuilder

    script = folder / "minimal.py"
    script.write_text(MINIMAL)
    return FmuBuilder.build_FMU(script, dest=folder)


def measure(processes: int, iterations: int, valgrind_runs: int, evidence: bool) -> dict:
    folder = BUILD
    ensure_built(folder)
    out = {"malloc_check": malloc_check(folder, processes, iterations)}
    if valgrind_runs:
        out["valgrind"] = valgrind([sys.executable, "-c", DRIVER, str(folder), "1"], valgrind_runs)
    if evidence:
        out["valgrind_imports_only"] = valgrind([sys.executable, "-c", IMPORTS_ONLY])
        with tempfile.TemporaryDirectory() as tmp:
            fmu = _minimal_fmu(Path(tmp))
            out["valgrind_minimal_pythonfmu"] = valgrind([sys.executable, "-c", MINIMAL_DRIVER, str(fmu)])
    return out


def figures(result: dict) -> list[Figure]:
    m = result["malloc_check"]
    note = f"{m['processes']} processes, every failure path each; outcomes {m['outcomes']}"
    out = [
        Figure("failure-path processes that aborted (SIGABRT) under MALLOC_CHECK_=3", m["aborts"], "processes",
               "processes run", m["processes"], "0", note),
        Figure("failure-path processes that crashed or exited non-zero otherwise", m["crashes"] - m["aborts"],
               "processes", "processes run", m["processes"], "0",
               f"glibc heap messages in {m['corruption_messages']} processes"),
        Figure("failure-path checks that did not hold (status or log not the expected one)", m["failed_checks"],
               "checks", "checks run", m["checks"], "0", f"by path: {m['failed_by_path']}"),
        Figure("fmi2Fatal answers of our FMUs on the failure paths", m["fatal"], "calls", "FMI calls counted",
               m["calls"], "0", "no exception leaves a callback (fmus/runtime/guard.py)"),
    ]
    v = result.get("valgrind")
    if v and v["available"]:
        places = v["by_place"]
        ours = sum(n for place, n in places.items() if not place.startswith("ld.so"))
        out.append(Figure("valgrind invalid reads/writes/frees outside ld.so, failure paths (PYTHONMALLOC=malloc)",
                          ours, "errors", "ld.so rpath strncmp reads (valgrind false positive)",
                          places.get("ld.so rpath strncmp (valgrind false positive)", 0), "0",
                          f"{v['runs']} process(es), {v['seconds']:.0f} s; by place {places}; exits {v['outcomes']}; "
                          f"failed checks {v['failed_checks']}"))
    elif v is not None:
        out.append(Figure("valgrind invalid accesses, failure paths", float("nan"), "errors", note="valgrind missing"))
    return out


def run() -> list[Figure]:
    """The short mode of `make bench`."""
    return figures(measure(processes=20, iterations=1, valgrind_runs=1, evidence=False))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--processes", type=int, default=300, help="processes under MALLOC_CHECK_=3")
    parser.add_argument("--iterations", type=int, default=1, help="runs of every failure path per process")
    parser.add_argument("--valgrind", type=int, default=3, help="processes under valgrind (0: none)")
    parser.add_argument("--evidence", action="store_true",
                        help="also valgrind a process with no FMU and a minimal pythonfmu FMU")
    args = parser.parse_args(argv)
    result = measure(args.processes, args.iterations, args.valgrind, args.evidence)
    print(json.dumps(result, indent=1))
    for f in figures(result):
        print(f"{f.name}: {f.value:g} {f.unit} (of {f.baseline_value} {f.baseline}); {f.note}")
    m = result["malloc_check"]
    return 0 if m["crashes"] == 0 and m["failed_checks"] == 0 and m["fatal"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
