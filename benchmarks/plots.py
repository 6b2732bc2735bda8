"""Benchmark figures (matplotlib, Agg backend: no display needed), one per metric with a ``plot``.

A metric's :class:`~benchmarks.metrics.Plot` names its file, texts and kind:

- ``trace``: a per-second list per episode (``radius_trace``), the mean
  across episodes with a 10-90 % band, per policy (``radius_over_time.png``);
- ``distribution``: a histogram of the values, or of the items of per-agent
  lists, with the mean dashed (``time_to_goal.png``);
- ``against_separation``: the value against the episode's minimum
  separation, one point per episode, with the collision distance marked
  (``compute_vs_safety.png`` for ``data_kBps``).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # must precede pyplot; benchmarks run headless
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks import metrics  # noqa: E402
from benchmarks.metrics import Metric  # noqa: E402
from benchmarks.records import by_policy  # noqa: E402
from darrms_env import PALETTE  # noqa: E402

POLICY_COLOURS = PALETTE.coop_hex  # the project's one palette: red stays for non-cooperative agents


def _colour(k: int) -> str:
    return POLICY_COLOURS[k % len(POLICY_COLOURS)]


def _traces(records: Sequence[Mapping[str, Any]], field: str) -> np.ndarray:
    """Episodes x seconds, NaN once an episode has ended."""
    length = max((len(r[field]) for r in records), default=0)
    out = np.full((len(records), length), np.nan)
    for i, r in enumerate(records):
        values = [np.nan if v is None else v for v in r[field]]
        out[i, : len(values)] = values
    return out


def plot_trace(ax: Any, groups: Mapping[str, list], metric: Metric, collision_distance_m: float | None) -> None:
    for k, (name, rs) in enumerate(groups.items()):
        traces = _traces(rs, metric.field)
        if traces.size == 0:
            continue
        running = np.sum(~np.isnan(traces), axis=0)
        keep = running >= max(1, int(0.1 * len(rs)))  # drop the thin tail of a few long episodes
        t = np.arange(traces.shape[1])[keep] + 0.5
        with warnings.catch_warnings():  # all-NaN columns (every episode over) are expected
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(traces, axis=0)[keep]
            lo, hi = np.nanpercentile(traces, [10, 90], axis=0)[:, keep]
        ax.plot(t, mean, color=_colour(k), lw=2, label=f"{name} (mean of {len(rs)} episodes)")
        ax.fill_between(t, lo, hi, color=_colour(k), alpha=0.2, lw=0, label=f"{name} 10-90 %")


def _items(record: Mapping[str, Any], field: str) -> list[Any]:
    value = record[field]
    return list(value) if isinstance(value, (list, tuple)) else [value]


def plot_distribution(ax: Any, groups: Mapping[str, list], metric: Metric, collision_distance_m: float | None) -> None:
    assert metric.plot is not None
    field, present = metric.field, metric.plot.present
    data = {n: [v for r in rs for v in _items(r, field) if v is not None] for n, rs in groups.items()}
    values = [v for vs in data.values() for v in vs]
    if not values:
        ax.text(0.5, 0.5, metric.plot.empty, ha="center", va="center", transform=ax.transAxes)
        return
    bins = np.linspace(min(values) - 0.5, max(values) + 0.5, 30)
    for k, (name, vs) in enumerate(data.items()):
        label = f"{name}: {len(vs)}/{sum(len(_items(r, field)) for r in groups[name])} {present}"
        if not vs:
            ax.plot([], [], color=_colour(k), label=label)
            continue
        ax.hist(vs, bins=bins, histtype="stepfilled", alpha=0.25, color=_colour(k))
        ax.hist(vs, bins=bins, histtype="step", lw=1.5, color=_colour(k), label=label)
        ax.axvline(float(np.mean(vs)), color=_colour(k), ls="--", lw=1.2)


def plot_against_separation(
    ax: Any, groups: Mapping[str, list], metric: Metric, collision_distance_m: float | None
) -> None:
    for k, (name, rs) in enumerate(groups.items()):
        pts = [(r["min_separation_m"], r[metric.field]) for r in rs]
        pts = [(x, y) for x, y in pts if x is not None and y is not None]
        if pts:
            x, y = np.array(pts).T
            ax.scatter(x, y, s=18, alpha=0.7, color=_colour(k), edgecolor="none", label=name)
    if collision_distance_m is not None:
        ax.axvline(collision_distance_m, color=PALETTE.noncoop_hex, ls=":", lw=1.5, label="collision distance")


PLOTTERS: dict[str, Callable[[Any, Mapping[str, list], Metric, float | None], None]] = {
    "trace": plot_trace,
    "distribution": plot_distribution,
    "against_separation": plot_against_separation,
}


def plot_files() -> tuple[str, ...]:
    return tuple(m.plot.file for m in metrics.plotted() if m.plot)


PLOT_FILES = plot_files()


def plot_metric(
    records: Sequence[Mapping[str, Any]],
    metric: Metric,
    path: Path,
    policies: Sequence[str] | None = None,
    collision_distance_m: float | None = None,
) -> Path:
    """One metric's figure, per policy, as its :class:`~benchmarks.metrics.Plot` says."""
    spec = metric.plot
    if spec is None:
        raise ValueError(f"metric {metric.key!r} has no plot")
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    PLOTTERS[spec.kind](ax, by_policy(records, policies), metric, collision_distance_m)
    ax.set_xlabel(spec.xlabel)
    ax.set_ylabel(spec.ylabel)
    ax.set_title(spec.title)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_plots(
    records: Sequence[Mapping[str, Any]],
    out_dir: str | Path,
    policies: Sequence[str] | None = None,
    collision_distance_m: float | None = None,
) -> list[Path]:
    """Every plotted metric's figure into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    return [
        plot_metric(records, m, out / m.plot.file, policies, collision_distance_m) for m in metrics.plotted() if m.plot
    ]


def plot_scale(
    rows: Sequence[Mapping[str, Any]],
    policies: Sequence[str],
    panels: Sequence[Any],
    path: Path,
    lines: Mapping[str, float] | None = None,
) -> Path:
    """``darrms-bench scale``'s figure: one panel per :class:`benchmarks.scale.Panel`, each against N."""
    cols = 4
    nrows = -(-len(panels) // cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 3.2 * nrows), dpi=100, squeeze=False)
    ns = sorted({r["n_coop"] for r in rows})
    for ax, panel in zip(axes.flat, panels, strict=False):
        for k, name in enumerate(policies):
            mine = sorted((r for r in rows if r["policy"] == name), key=lambda r: r["n_coop"])
            for style, key in zip(("-", "--", ":"), panel.keys, strict=False):
                pts = [(r["n_coop"], r[key]) for r in mine if r[key] is not None]
                if pts:
                    x, y = zip(*pts, strict=True)
                    ax.plot(x, y, style, marker="o", ms=4, color=_colour(k), label=f"{name} {key}")
        if panel.line is not None and lines and panel.line in lines:
            ax.axhline(lines[panel.line], color="grey", ls=":", lw=1)
        ax.set_xscale("log", base=2)
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.minorticks_off()
        ax.set_title(panel.title, fontsize=9)
        ax.set_xlabel("cooperative agents N", fontsize=8)
        ax.grid(alpha=0.3)
    legend_ax = axes.flat[len(panels)] if len(panels) < axes.size else None
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    if legend_ax is not None:
        handles = [plt.Line2D([], [], color=_colour(k), marker="o", label=p) for k, p in enumerate(policies)]
        legend_ax.legend(handles=handles, loc="center", title="policy")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
