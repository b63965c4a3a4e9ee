"""The mission library's page (docs/missions.md): its table from a sweep's results, its plot and
where the consistency monitors took over.

    usv-cosim sweep scenarios/sweep_missions.toml --workers 2 --out results/sweeps/sweep_missions
    python scenarios/missions/figures.py results/sweeps/sweep_missions

prints the Markdown table mission x plant x variant (RMS and max position error, peak thrust and
yaw moment) from DIR/results.csv, then runs every mission with `proposed_sway` and `best` on the
paper's vessel and CyberShip II (native FMUs, 150 s each), prints the monitors' activity (the
mean weight of each part and when it first left 1) and writes docs/img/missions.png: a panel a
mission, the reference and the paths of `proposed` and `best` on both vessels. Run from the
repository root.
"""
from __future__ import annotations

import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from orchestrator.runner import run_scenario  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
FIGURE = ROOT / "docs" / "img" / "missions.png"
PLANTS = {"USVPlant": "paper's vessel", "native/fmi2/USVPlant": "native plant",
          "native/fmi2/USVPlantHiFi": "CyberShip II"}
VARIANTS = ("proposed", "proposed_sway", "best")
NATIVE = {"controller.fmu": "native/fmi2/USVController"}


def table(results: Path) -> str:
    """The Markdown table of a mission sweep's results.csv."""
    with (results / "results.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    cells = {(Path(r["mission"]).stem, r["plant"], r["variant"]): r for r in rows}
    missions = list(dict.fromkeys(Path(r["mission"]).stem for r in rows))
    lines = ["| mission | plant | " + " | ".join(f"{v} RMS / max (m)" for v in VARIANTS)
             + " | peak tau_u (N) | peak tau_r (N.m) |",
             "|---|---|" + "---|" * (len(VARIANTS) + 2)]
    for m in missions:
        for plant, label in PLANTS.items():
            row = [cells.get((m, plant, v)) for v in VARIANTS]
            if any(r is None or r["status"] != "ok" for r in row):
                lines.append(f"| {m} | {label} | " + " | ".join("failed" if r else "-" for r in row) + " | | |")
                continue
            errors = [f"{float(r['rms_position_error']):.4g} / {float(r['max_position_error']):.3g}" for r in row]
            peaks = [" / ".join(f"{float(r[k]):.1f}" for r in row) for k in ("peak_tau_u", "peak_tau_r")]
            lines.append(f"| {m} | {label} | " + " | ".join(errors) + f" | {peaks[0]} | {peaks[1]} |")
    return "\n".join(lines)


def run(mission: str, plant: str, variant: str):
    return run_scenario(HERE / "mission.toml", variant=variant, overrides={
        **NATIVE, "controller.trajectory_file": str(HERE / f"{mission}.csv"), "plant.fmu": plant})


def first_off(t: np.ndarray, weight: np.ndarray) -> str:
    """When the weight first left 1 (the first row holds the outputs' start values, not a sample)."""
    below = np.flatnonzero(weight[1:] < 1.0)
    return "-" if not len(below) else f"{t[1 + below[0]]:.0f} s"


def main(results: Path) -> None:
    print(table(results), "\n")
    sys.path.insert(0, str(HERE))
    from generate import MISSIONS

    fig, axes = plt.subplots(3, 3, figsize=(9.0, 9.0))
    print("| mission | plant | variant | RMS (m) | sway weight: mean, first below 1 | wave weight: mean, first below 1 |")
    print("|---|---|---|---|---|---|")
    styles = {("USVPlant", "best"): ("tab:blue", "paper's vessel, best"),
              ("native/fmi2/USVPlantHiFi", "proposed"): ("tab:orange", "CyberShip II, proposed"),
              ("native/fmi2/USVPlantHiFi", "best"): ("tab:red", "CyberShip II, best")}
    for ax, mission in zip(axes.flat, MISSIONS):
        for plant in ("USVPlant", "native/fmi2/USVPlantHiFi"):
            for variant in VARIANTS:
                res = run(mission, plant, variant)
                out, t = res.outputs, res.time
                if variant != "proposed":
                    sway, wave = out["controller.sway_weight"], out["controller.wave_weight"]
                    wave_cell = "-" if variant == "proposed_sway" else f"{wave[1:].mean():.2f}, {first_off(t, wave)}"
                    print(f"| {mission} | {PLANTS[plant]} | {variant} | {res.metrics['rms_position_error']:.4g} | "
                          f"{sway[1:].mean():.2f}, {first_off(t, sway)} | {wave_cell} |", flush=True)
                if (plant, variant) in styles:
                    color, label = styles[plant, variant]
                    ax.plot(out["plant.x"], out["plant.y"], color=color, lw=0.8, label=label)
        ax.plot(out["controller.x_ref"][1:], out["controller.y_ref"][1:], "k--", lw=0.6, label="reference")
        ax.set_title(mission, fontsize=9)
        ax.set_aspect("equal", "datalim")
        ax.tick_params(labelsize=7)
    axes.flat[0].legend(fontsize=6, loc="lower right")
    fig.suptitle("The mission library, 150 s each (x, y in m)", fontsize=10)
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=72)
    print(f"\nwrote {FIGURE}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
