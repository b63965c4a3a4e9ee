"""The timing report of a run on file and on screen: timing.json, timing.csv, timing.png
(the measurements: orchestrator/sim/pacing.py; of a remote unit's DCP link, under "remote" and
in the columns <instance>.rtt, .jitter, .answer, .held, .late, .lost: orchestrator/dcp/remote.py)."""
from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

FILES = ("timing.json", "timing.csv", "timing.png")


def write_timing(out_dir: Path, report: Mapping, points: Mapping[str, np.ndarray]) -> list[Path]:
    """Write timing.json (the report), timing.csv (one row a point) and timing.png into out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / name for name in FILES]
    paths[0].write_text(json.dumps(_nan_to_null(report), indent=2) + "\n")
    with paths[1].open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(list(points))
        writer.writerows(zip(*(map(repr, np.asarray(v).tolist()) for v in points.values())))
    _plot(paths[2], report, points)
    return paths


def _nan_to_null(value: object) -> object:
    """`value` with every NaN float replaced by None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _nan_to_null(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_to_null(v) for v in value]
    return None if isinstance(value, float) and math.isnan(value) else value


def _plot(path: Path, report: Mapping, points: Mapping[str, np.ndarray]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    remote = list(report.get("remote", {}))
    fig, axes = plt.subplots(1, 2 + bool(remote), figsize=(10 + 5 * bool(remote), 3.8))
    ax1, ax2 = axes[:2]
    name, period = report["controller"], report["sample_period"]
    ctrl = np.asarray(points.get(f"{name}.doStep", [])) / period
    if len(ctrl):
        ax1.hist(ctrl, bins=50, color="tab:blue")
        ax1.axvline(1.0, color="tab:red", label="sample period")
        ax1.axvline(np.percentile(ctrl, 99), color="k", ls="--", label="p99")
        ax1.legend()
    ax1.set_xlabel(f"{name} doStep time / sample period ({period:g} s)")
    ax1.set_ylabel("steps")
    ax1.set_title("controller doStep at the master (DCP: send, wait)" if name in remote else "controller compute time")
    ax2.hist(np.asarray(points["lateness"]) * 1e3, bins=50, color="tab:gray")
    ax2.axvline(0.0, color="tab:red", label="deadline")
    ax2.legend()
    ax2.set_xlabel(f"lateness of each communication point, ms ({report['lateness_kind']})")
    ax2.set_title(f"{report['deadline_misses']} deadline misses")
    for name in remote:  # the DCP link of each remote unit: its round trips
        rtt = np.asarray(points[f"{name}.rtt"], dtype=float)
        rtt = rtt[~np.isnan(rtt)] * 1e3
        if len(rtt):
            axes[2].hist(rtt, bins=50, alpha=0.7, label=name)
        link = report["remote"][name]
        axes[2].set_title(f"{link['steps_held']} steps held, {link['outputs_lost']} outputs lost, "
                          f"{link['outputs_late']} late")
    if remote:
        axes[2].set_xlabel("round trip of the DCP link (INF_state), ms")
        axes[2].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _step_kind(report: Mapping) -> str:
    """What the controller's doStep time is: its compute, or for a remote unit the master's wait
    (the DCP step sent, its outputs awaited: the link's round trip and the slave's compute)."""
    if report["controller"] in report.get("remote", {}):
        return "doStep at the master (DCP step sent, outputs awaited: link + slave compute)"
    return "compute"


def format_report(report: Mapping) -> str:
    """The timing report as a few lines for the screen (one line if no point was recorded)."""
    if not report["points"]:
        return "timing: no communication point recorded (the run failed before its first step)"
    pace = f"paced at factor {report['factor']:g}" if report["paced"] else "not paced (as fast as possible)"
    lat = report["lateness"]
    cf = report["controller_compute_fraction"]
    lines = [
        f"timing: {report['points']} points, {pace}; {report['simulated_time']:g} s simulated in "
        f"{report['wall_time']:.3g} s wall ({report['stepping_speed']:.3g}x real time)",
        f"  deadline misses: {report['deadline_misses']} of {report['points']} "
        f"(lateness {report['lateness_kind']}: p50 {lat['p50'] * 1e3:.3g} ms, p99 {lat['p99'] * 1e3:.3g} ms, "
        f"max {lat['max'] * 1e3:.3g} ms)",
        f"  {report['controller']} {_step_kind(report)} / sample period ({report['sample_period']:g} s): "
        f"p50 {cf['p50']:.3g}, p95 {cf['p95']:.3g}, p99 {cf['p99']:.3g}, max {cf['max']:.3g}",
    ]
    for name, link in report.get("remote", {}).items():
        rtt, jitter, answer = link["rtt"], link["jitter"], link["answer"]
        lines.append(f"  {name} over {link['address']} (DCP, {link['op_mode']}): round trip p50 {rtt['p50'] * 1e3:.3g} ms, "
                     f"p99 {rtt['p99'] * 1e3:.3g} ms, max {rtt['max'] * 1e3:.3g} ms ({link['rtt_probes_answered']} "
                     f"probes); jitter p99 {jitter['p99'] * 1e3:.3g} ms; answer p50 {answer['p50'] * 1e3:.3g} ms, "
                     f"max {answer['max'] * 1e3:.3g} ms")
        lines.append(f"    outputs late {link['outputs_late']}, lost {link['outputs_lost']}; steps holding the last "
                     f"command {link['steps_held']} of {link['steps']}; datagrams dropped {link['datagrams_malformed']} "
                     f"malformed, {link['datagrams_foreign']} foreign")
    return "\n".join(lines)
