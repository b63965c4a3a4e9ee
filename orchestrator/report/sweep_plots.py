"""Summary plot of a sweep: error distribution per method; success rate and error
against the swept disturbance amplitude and against each other numeric grid axis; the
error of every case against the value drawn for each random axis."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from orchestrator.report.metrics import METRICS
from orchestrator.spec.sweep import Summary

MARKERS = "osD^v<>"
DASHES = ("-", "--", ":", "-.")
SCATTER_COLUMNS = 3  # scatter panels of the random axes a row (more when the grid panels are wider)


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
    """The metric per group (box plot with the cases); then for each column of
    `summary.against` (the amplitude, then the other numeric grid axes) a column of two
    panels: the success rate and the median metric (band: quartiles) against it, a line a
    group, the cases of the other axes pooled; below, for each random axis of
    `summary.scattered`, the metric of every case against its drawn value (a colour a
    group, the success threshold dashed), up to SCATTER_COLUMNS panels a row."""
    groups = _groups(rows, summary.group)
    columns, scattered = summary.against, summary.scattered
    width = max(1 + len(columns), min(len(scattered), SCATTER_COLUMNS))
    box = ["box"] * (width - len(columns))
    mosaic = [box + [f"rate {i}" for i in range(len(columns))],
              box + [f"metric {i}" for i in range(len(columns))]] if columns else [box]
    names = [f"scatter {i}" for i in range(len(scattered))]
    mosaic += [(names[k:k + width] + ["."] * width)[:width] for k in range(0, len(names), width)]
    height = (8.0 if columns else 4.2) + 4.0 * math.ceil(len(names) / width)
    fig = Figure(figsize=(5.0 * width, height), layout="constrained")
    panels = fig.subplot_mosaic(mosaic)
    unit = metric_unit(summary.metric)
    _box_panel(panels["box"], groups, summary, unit)
    log = panels["box"].get_yscale() == "log"
    for i, column in enumerate(columns):
        _against_panels(panels[f"rate {i}"], panels[f"metric {i}"], groups, summary, column, unit, log)
    for name, column in zip(names, scattered):
        _scatter_panel(panels[name], groups, summary, column, unit, log)
    if title:
        fig.suptitle(title)
    return fig


def _box_panel(ax, groups: dict[str, list[dict]], summary: Summary, unit: str) -> None:
    """The metric per group: a box plot with the cases (jittered) and the success threshold."""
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


def _against_panels(rate_ax, metric_ax, groups: dict[str, list[dict]], summary: Summary, column: str, unit: str,
                    log: bool) -> None:
    """Success rate and median metric (band: quartiles) against `column`, a line a group."""
    for i, (name, members) in enumerate(groups.items()):
        # markers and dashes differ by group, so that coinciding curves stay visible
        style = dict(color=f"C{i}", marker=MARKERS[i % len(MARKERS)], ls=DASHES[i % len(DASHES)],
                     ms=8 - 1.5 * (i % 3), label=name)
        xs = sorted({float(r[column]) for r in members})
        rate, low, median, high = [], [], [], []
        for x in xs:
            at = [r for r in members if float(r[column]) == x]
            rate.append(np.mean([success(r, summary) for r in at]))
            values = np.array([_metric(r, summary.metric) for r in at])
            values = values[np.isfinite(values)]
            q = np.percentile(values, [25, 50, 75]) if len(values) else [np.nan] * 3
            low.append(q[0])
            median.append(q[1])
            high.append(q[2])
        rate_ax.plot(xs, rate, **style)
        metric_ax.plot(xs, median, **style)
        metric_ax.fill_between(xs, low, high, color=style["color"], alpha=0.15)
    rate_ax.set_ylim(-0.05, 1.05)
    rate_ax.set_ylabel(f"success rate ({summary.metric} < {summary.success_below:g})")
    rate_ax.set_title(f"success rate against {column}")
    metric_ax.set_ylabel(f"{summary.metric}{unit}")
    metric_ax.set_title(f"{summary.metric} against {column}\n(median, quartiles)")
    if log:
        metric_ax.set_yscale("log")
    for ax in (rate_ax, metric_ax):
        ax.set_xlabel(column)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)


def _scatter_panel(ax, groups: dict[str, list[dict]], summary: Summary, column: str, unit: str, log: bool) -> None:
    """The metric of every case that ran against the value drawn for the random axis
    `column`, a colour and marker a group; the success threshold dashed."""
    for i, (name, members) in enumerate(groups.items()):
        points = [(float(r[column]), _metric(r, summary.metric)) for r in members]
        points = [(x, y) for x, y in points if math.isfinite(y)]
        xs, ys = zip(*points) if points else ((), ())
        ax.plot(xs, ys, ls="", marker=MARKERS[i % len(MARKERS)], ms=4, alpha=0.7, color=f"C{i}",
                label=f"{name} ({len(points)} of {len(members)} ran)")
    ax.axhline(summary.success_below, color="k", lw=0.8, ls="--", label=f"success < {summary.success_below:g}")
    ax.set_xlabel(f"{column} (drawn)")
    ax.set_ylabel(summary.metric + unit)
    ax.set_title(f"{summary.metric} against {column}\n(a point a case)")
    if log:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def write_summary(rows: list[dict], summary: Summary, path: Path, title: str = "") -> Path:
    """Save the summary figure as PNG at `path`; returns the path."""
    summary_figure(rows, summary, title).savefig(path, dpi=110)
    return Path(path)
