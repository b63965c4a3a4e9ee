"""Summary plot of a sweep: error distribution per method; success rate and error
against the swept disturbance amplitude."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from orchestrator.report.metrics import METRICS
from orchestrator.spec.sweep import Summary

MARKERS = "osD^v<>"
DASHES = ("-", "--", ":", "-.")


def metric_unit(metric: str) -> str:
    """" [unit]" of a metric of orchestrator.report.metrics.METRICS ("" for a count or another metric)."""
    unit, comma, _ = METRICS.get(metric, "").partition(",")
    return f" [{unit}]" if comma and " " not in unit else ""


def _metric(row: dict, metric: str) -> float:
    """The row's metric as a float; NaN when the case failed or lacks it."""
    value = row.get(metric, "")
    try:
        value = float(value)
    except (TypeError, ValueError):
        return math.nan
    return value if row.get("status") == "ok" else math.nan


def _groups(rows: list[dict], column: str | None) -> dict[str, list[dict]]:
    """Rows by the value of `column`, in order of first appearance (one group if None)."""
    groups: dict[str, list[dict]] = {}
    for row in rows:
        groups.setdefault(str(row[column]) if column else "all", []).append(row)
    return groups


def success(row: dict, summary: Summary) -> bool:
    """A case succeeds if it ran to the end and its metric is below the threshold."""
    return bool(_metric(row, summary.metric) < summary.success_below)


def summary_figure(rows: list[dict], summary: Summary, title: str = "") -> Figure:
    """Three panels: the metric per group (box plot with the cases), success rate and
    the median metric (band: quartiles) against the amplitude column, a line a group.
    Without an amplitude column, only the first panel."""
    groups = _groups(rows, summary.group)
    panels = 3 if summary.amplitude else 1
    fig = Figure(figsize=(5.0 * panels, 4.2), layout="constrained")
    axes = fig.subplots(1, panels, squeeze=False)[0]
    unit = metric_unit(summary.metric)

    ax = axes[0]
    data, labels = [], []
    for name, members in groups.items():
        values = np.array([_metric(r, summary.metric) for r in members])
        ok = values[np.isfinite(values)]
        data.append(ok)
        labels.append(f"{name}\n{len(ok)} ok / {len(values) - len(ok)} failed")
    positions = np.arange(1, len(data) + 1)
    ax.boxplot([d if len(d) else [np.nan] for d in data], positions=positions, widths=0.5, showfliers=False)
    rng = np.random.default_rng(0)  # fixed jitter, so the plot is reproducible
    for i, (pos, d) in enumerate(zip(positions, data)):
        ax.plot(pos + rng.uniform(-0.15, 0.15, len(d)), d, "o", ms=3, alpha=0.6, color=f"C{i}")
    ax.set_xticks(positions, labels, fontsize=8)
    finite = np.concatenate([d for d in data if len(d)]) if any(len(d) for d in data) else np.array([])
    if len(finite) and finite.min() > 0 and finite.max() / finite.min() > 30:
        ax.set_yscale("log")
    ax.axhline(summary.success_below, color="k", lw=0.8, ls="--", label=f"success < {summary.success_below:g}")
    ax.set_ylabel(summary.metric + unit)
    ax.set_title(f"{summary.metric} per {summary.group or 'case'}")
    ax.legend(fontsize=8)

    if summary.amplitude:
        for i, (name, members) in enumerate(groups.items()):
            # markers and dashes differ by group, so that coinciding curves stay visible
            style = dict(color=f"C{i}", marker=MARKERS[i % len(MARKERS)], ls=DASHES[i % len(DASHES)],
                         ms=8 - 1.5 * (i % 3), label=name)
            amplitudes = sorted({float(r[summary.amplitude]) for r in members})
            rate, median, low, high = [], [], [], []
            for a in amplitudes:
                at = [r for r in members if float(r[summary.amplitude]) == a]
                rate.append(np.mean([success(r, summary) for r in at]))
                values = np.array([_metric(r, summary.metric) for r in at])
                values = values[np.isfinite(values)]
                q = np.percentile(values, [25, 50, 75]) if len(values) else [np.nan] * 3
                low.append(q[0])
                median.append(q[1])
                high.append(q[2])
            axes[1].plot(amplitudes, rate, **style)
            axes[2].plot(amplitudes, median, **style)
            axes[2].fill_between(amplitudes, low, high, color=style["color"], alpha=0.15)
        axes[1].set_ylim(-0.05, 1.05)
        axes[1].set_xlabel(summary.amplitude)
        axes[1].set_ylabel(f"success rate ({summary.metric} < {summary.success_below:g})")
        axes[1].set_title("success rate")
        axes[2].set_xlabel(summary.amplitude)
        axes[2].set_ylabel(f"{summary.metric}{unit}")
        axes[2].set_title(f"{summary.metric}: median and quartiles")
        if axes[0].get_yscale() == "log":
            axes[2].set_yscale("log")
        for ax in axes[1:]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def write_summary(rows: list[dict], summary: Summary, path: Path, title: str = "") -> Path:
    """Save the summary figure as PNG at `path`; returns the path."""
    summary_figure(rows, summary, title).savefig(path, dpi=110)
    return Path(path)
