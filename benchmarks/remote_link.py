"""Case II HIL over a real 0.2 s link, full length, against the in-process model of the link
(docs/hil.md, "A real impaired link"). Needs root (tests/impaired_link.py: a network namespace,
a veth pair, netem or its NFQUEUE stand-in); runs in real time (150 s a variant).

    python -m benchmarks.remote_link [--variants proposed_delay_compensated,proposed_slow_yaw]

For each variant of scenarios/case2_hil.toml: the in-process run (its [[links]] delay 0.2 s on
the six measurements) and the run with the native controller in usv-target behind the veth
pair, 0.2 s on the datagrams towards it (the links' noise and the thrust loss applied here,
as before); position error over [20 s, 150 s] of each, how far apart the two vessels
are, and the link's round trip.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from dcp_support import remote_table, target  # noqa: E402
from impaired_link import Namespace  # noqa: E402
from orchestrator.runner import run_scenario  # noqa: E402
from orchestrator.spec.scenario import load_scenario, parse_scenario  # noqa: E402

HIL = REPO / "scenarios" / "case2_hil.toml"
CONTROLLER = REPO / "build" / "fmus" / "native" / "fmi2" / "USVController.fmu"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", default="proposed_delay_compensated")
    args = parser.parse_args(argv)
    rows = ["| variant | in-process RMS / max (m) | real link RMS / max (m) | apart max / at 150 s (m) "
            "| round trip p50 / p99 / max (ms) | steps held | impairment |", "|---|---|---|---|---|---|---|"]
    for variant in args.variants.split(","):
        local = run_scenario(load_scenario(HIL), variant, overrides={"controller.fmu": "native/fmi2/USVController"})
        with tempfile.TemporaryDirectory() as tmp, Namespace() as ns:
            how = ns.impair(True, delay=0.2)
            description = Path(tmp) / "slave.xml"
            with target(CONTROLLER, 8151, description, host=ns.target, prefix=ns.inside) as described:
                sc = parse_scenario(remote_table(HIL, f"{ns.target}:8151", described, strip_delays=True), HIL)
                remote = run_scenario(sc, variant)
        link = remote.timing["remote"]["controller"]
        apart = np.hypot(remote.outputs["plant.x"] - local.outputs["plant.x"],
                         remote.outputs["plant.y"] - local.outputs["plant.y"])
        m, r, rtt = local.metrics, remote.metrics, link["rtt"]
        rows.append(f"| {variant} | {m['rms_position_error']:.4g} / {m['max_position_error']:.4g} | "
                    f"{r['rms_position_error']:.4g} / {r['max_position_error']:.4g} | {apart.max():.3g} / "
                    f"{apart[-1]:.3g} | {rtt['p50'] * 1e3:.4g} / {rtt['p99'] * 1e3:.4g} / {rtt['max'] * 1e3:.4g} | "
                    f"{link['steps_held']} of {link['steps']} | {how} |")
        print(rows[-1], flush=True)
    print("\n".join(rows))


if __name__ == "__main__":
    main()
