"""Benchmark figures (matplotlib, Agg backend: no display needed).

- ``radius_over_time.png``: the mean cooperative attention radius per
  simulated second, mean across episodes with a 10-90 % band, per policy;
- ``time_to_goal.png``: the distribution of time-to-goal of every
  cooperative agent that arrived, per policy;
- ``compute_vs_safety.png``: ``data_kBps`` against the episode's minimum
  separation, one point per episode, with the collision distance marked.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # must precede pyplot; benchmarks run headless
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from darrms_env import PALETTE  # noqa: E402

PLOT_FILES = ("radius_over_time.png", "time_to_goal.png", "compute_vs_safety.png")
POLICY_COLOURS = PALETTE.coop_hex  # the project's one palette: red stays for non-cooperative agents


def _by_policy(records: Sequence[Mapping[str, Any]], policies: Sequence[str] | None) -> dict[str, list]:
    order = list(policies) if policies is not None else list(dict.fromkeys(r["policy"] for r in records))
    groups: dict[str, list] = {p: [] for p in order}
    for r in records:
        if r["policy"] in groups:
            groups[r["policy"]].append(r)
    return groups


def _traces(records: Sequence[Mapping[str, Any]]) -> np.ndarray:
    """Episodes x seconds, NaN once an episode has ended."""
    length = max((len(r["radius_trace"]) for r in records), default=0)
    out = np.full((len(records), length), np.nan)
    for i, r in enumerate(records):
        values = [np.nan if v is None else v for v in r["radius_trace"]]
        out[i, : len(values)] = values
    return out


def plot_radius_over_time(records: Sequence[Mapping[str, Any]], path: Path, policies: Sequence[str] | None = None):
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for k, (name, rs) in enumerate(_by_policy(records, policies).items()):
        traces = _traces(rs)
        if traces.size == 0:
            continue
        running = np.sum(~np.isnan(traces), axis=0)
        keep = running >= max(1, int(0.1 * len(rs)))  # drop the thin tail of a few long episodes
        t = np.arange(traces.shape[1])[keep] + 0.5
        with warnings.catch_warnings():  # all-NaN columns (every episode over) are expected
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(traces, axis=0)[keep]
            lo, hi = np.nanpercentile(traces, [10, 90], axis=0)[:, keep]
        colour = POLICY_COLOURS[k % len(POLICY_COLOURS)]
        ax.plot(t, mean, color=colour, lw=2, label=f"{name} (mean of {len(rs)} episodes)")
        ax.fill_between(t, lo, hi, color=colour, alpha=0.2, lw=0, label=f"{name} 10-90 %")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("cooperative attention radius (m)")
    ax.set_title("Attention radius over time")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return _save(fig, path)


def plot_time_to_goal(records: Sequence[Mapping[str, Any]], path: Path, policies: Sequence[str] | None = None):
    groups = _by_policy(records, policies)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    data = {n: [t for r in rs for t in r["time_to_goal_s"] if t is not None] for n, rs in groups.items()}
    values = [v for vs in data.values() for v in vs]
    if values:
        lo, hi = min(values), max(values)
        bins = np.linspace(lo - 0.5, hi + 0.5, 30)
        for k, (name, vs) in enumerate(data.items()):
            colour = POLICY_COLOURS[k % len(POLICY_COLOURS)]
            total = sum(len(r["time_to_goal_s"]) for r in groups[name])
            if vs:
                ax.hist(vs, bins=bins, histtype="stepfilled", alpha=0.25, color=colour)
                ax.hist(
                    vs, bins=bins, histtype="step", lw=1.5, color=colour, label=f"{name}: {len(vs)}/{total} arrived"
                )
                ax.axvline(float(np.mean(vs)), color=colour, ls="--", lw=1.2)
            else:
                ax.plot([], [], color=colour, label=f"{name}: 0/{total} arrived")
    else:
        ax.text(0.5, 0.5, "no cooperative agent arrived", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("time to destination (s); dashed: mean")
    ax.set_ylabel("cooperative agents")
    ax.set_title("Distribution of time to destination")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return _save(fig, path)


def plot_compute_vs_safety(
    records: Sequence[Mapping[str, Any]],
    path: Path,
    policies: Sequence[str] | None = None,
    collision_distance_m: float | None = None,
):
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for k, (name, rs) in enumerate(_by_policy(records, policies).items()):
        pts = [(r["min_separation_m"], r["data_kBps"]) for r in rs]
        pts = [(x, y) for x, y in pts if x is not None and y is not None]
        colour = POLICY_COLOURS[k % len(POLICY_COLOURS)]
        if pts:
            x, y = np.array(pts).T
            ax.scatter(x, y, s=18, alpha=0.7, color=colour, edgecolor="none", label=name)
    if collision_distance_m is not None:
        ax.axvline(collision_distance_m, color="#d62728", ls=":", lw=1.5, label="collision distance")
    ax.set_xlabel("minimum separation in the episode (m)")
    ax.set_ylabel("data rate per agent (kB/s)")
    ax.set_title("Compute against safety (one point per episode)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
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
    """All three figures into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    a, b, c = (out / name for name in PLOT_FILES)
    return [
        plot_radius_over_time(records, a, policies),
        plot_time_to_goal(records, b, policies),
        plot_compute_vs_safety(records, c, policies, collision_distance_m),
    ]
