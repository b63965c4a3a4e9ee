"""PNG plots like the paper's Figs 3-10, one line per run (variants overlaid).

Each function takes `runs`: {label: (time (n,) s, outputs {column: (n,)})} and `signals`
(`metrics.signal_columns`), and writes one PNG. Missing signals are left out. The
controller's outputs are drawn at the sample time they were computed for
(`metrics.sampled`, against t[:-1]).
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from orchestrator.report.metrics import sampled, signal  # noqa: E402

Runs = dict[str, tuple[np.ndarray, dict[str, np.ndarray]]]
PLOTS = ("trajectory.png", "velocities.png", "thrust.png", "observer.png", "error.png")


def _legend(ax, **kw) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_trajectory(runs: Runs, signals: dict[str, str], path: Path) -> Path:
    """Fig. 3/7: the vessel's path (x horizontal, y vertical, m) with the reference."""
    fig, ax = plt.subplots(figsize=(7, 5))
    ref_drawn = False
    for label, (t, out) in runs.items():
        x, y = signal(out, signals, "plant.x"), signal(out, signals, "plant.y")
        xr, yr = sampled(out, signals, "controller.x_ref"), sampled(out, signals, "controller.y_ref")
        if xr is not None and yr is not None and not ref_drawn:
            ax.plot(xr, yr, "k--", lw=1.2, label="reference (after transition)")
            ref_drawn = True
        if x is not None and y is not None:
            ax.plot(x, y, lw=1.2, label=label)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Trajectory tracking")
    ax.axis("equal")
    ax.grid(True, alpha=0.3)
    _legend(ax, fontsize=8)
    return _save(fig, path)


def _time_panels(runs, signals, path, panels, title):
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.2 * len(panels)), sharex=True)
    for ax, (key, ref_key, ylabel) in zip(np.atleast_1d(axes), panels):
        for i, (label, (t, out)) in enumerate(runs.items()):
            v = signal(out, signals, key)
            if v is not None:
                ax.plot(t, v, lw=1.0, label=label)
            r = sampled(out, signals, ref_key) if ref_key else None
            if r is not None and i == 0:
                ax.plot(t[:-1], r, "k--", lw=0.9, label="reference" if "hat" not in key else "true")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    np.atleast_1d(axes)[0].set_title(title)
    _legend(np.atleast_1d(axes)[0], fontsize=7, ncol=3)
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    return _save(fig, path)


def plot_velocities(runs: Runs, signals: dict[str, str], path: Path) -> Path:
    """Fig. 4/8: surge u, sway v, yaw rate r against their references."""
    return _time_panels(runs, signals, path, [
        ("plant.u", "controller.u_ref", "u [m/s]"),
        ("plant.v", "controller.v_ref", "v [m/s]"),
        ("plant.r", "controller.r_ref", "r [rad/s]")], "Velocities")


def plot_thrust(runs: Runs, signals: dict[str, str], path: Path) -> Path:
    """Fig. 5/9: the commanded surge force and yaw moment."""
    return _time_panels(runs, signals, path, [
        ("controller.tau_u", None, "tau_u [N]"),
        ("controller.tau_r", None, "tau_r [N.m]")], "Actuator commands")


def plot_observer(runs: Runs, signals: dict[str, str], path: Path) -> Path:
    """Fig. 6/10: observer estimates against the plant's true disturbance."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.6), sharex=True)
    for ax, axis, unit in zip(axes, "uvr", ("N", "N", "N.m")):
        for i, (label, (t, out)) in enumerate(runs.items()):
            true = signal(out, signals, f"plant.tau_d{axis}")
            est = sampled(out, signals, f"controller.tau_d{axis}_hat")
            if true is not None and i == 0:
                ax.plot(t, true, "k--", lw=1.0, label="true")
            if est is not None:
                ax.plot(t[:-1], est, lw=1.0, label=f"{label} estimate")
        ax.set_ylabel(f"tau_d{axis} [{unit}]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title("Disturbance observer")
    _legend(axes[0], fontsize=7, ncol=3)
    axes[-1].set_xlabel("t [s]")
    return _save(fig, path)


def plot_error(runs: Runs, signals: dict[str, str], path: Path) -> Path:
    """Position error |(x, y) - reference| at each sample (log scale)."""
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for label, (t, out) in runs.items():
        x, y = sampled(out, signals, "plant.x"), sampled(out, signals, "plant.y")
        xr, yr = sampled(out, signals, "controller.x_ref"), sampled(out, signals, "controller.y_ref")
        if all(s is not None for s in (x, y, xr, yr)) and len(t) > 1:
            ax.semilogy(t[:-1], np.hypot(x - xr, y - yr) + 1e-6, lw=1.0, label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position error [m]")
    ax.grid(True, which="both", alpha=0.3)
    _legend(ax, fontsize=8)
    return _save(fig, path)


def plot_all(runs: Runs, signals: dict[str, str], out_dir: Path) -> list[Path]:
    """Write every plot of PLOTS into out_dir; returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    makers = (plot_trajectory, plot_velocities, plot_thrust, plot_observer, plot_error)
    return [make(runs, signals, out_dir / name) for make, name in zip(makers, PLOTS)]
