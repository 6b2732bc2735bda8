"""One scenario as a GIF or MP4 and as a trajectory figure like the paper's Fig. 3.

Frames come from the env's own ``render_mode="rgb_array"`` renderer (pygame,
headless) and are streamed to the file as the episode runs. GIFs are written
with imageio's Pillow plugin, each frame reduced to a 256-colour palette as
it arrives so memory stays small; MP4 needs imageio's ffmpeg plugin
(``pip install imageio-ffmpeg``, or the project's ``video`` extra).

The trajectory figure (matplotlib, Agg) draws every agent's path, the
non-cooperative one dashed red, start (circle) and goal (star) markers, a
cross where an agent collided, and attention circles at a few instants.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.episode import run_episode  # noqa: E402
from benchmarks.tasks import EpisodeTask, PolicyOverrides  # noqa: E402
from darrms_env import PALETTE  # noqa: E402
from darrms_env.checks import integer, real  # noqa: E402
from policies.registry import non_default  # noqa: E402

VIDEO_SUFFIXES = (".gif", ".mp4")
NONCOOP_COLOUR, COOP_COLOURS = PALETTE.noncoop_hex, PALETTE.coop_hex


def _has_module(name: str) -> bool:
    return importlib.util.find_spec(name) is not None


def video_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be written as a video here, or ``None``."""
    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        return f"--out {str(path)!r}: the file must end in .gif or .mp4"
    if not _has_module("imageio"):
        return "writing videos needs imageio: pip install 'darrms-env[video]'"
    if suffix == ".mp4" and not _has_module("imageio_ffmpeg"):
        return (
            f"--out {str(path)!r}: MP4 needs imageio's ffmpeg plugin, which is not installed; "
            "pip install imageio-ffmpeg (or 'darrms-env[video]'), or write a .gif instead"
        )
    return None


def figure_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be written as the trajectory figure (its suffix names no format matplotlib writes)."""
    formats = plt.figure().canvas.get_supported_filetypes()
    plt.close("all")
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in formats:
        return f"--figure {str(path)!r}: the file must end in one of {sorted('.' + f for f in formats)}"
    return None


MIN_FPS = 0.01
"""A frame at most every 100 s: a GIF stores each frame's duration in hundredths of a second, in 16 bits."""


def output_problem(out: Path, figure: Path, fps: float) -> str | None:
    """Why the video ``out`` and figure ``figure`` at ``fps`` cannot be written, or ``None``."""
    if out.resolve() == figure.resolve():
        return f"--figure {str(figure)!r} is the video's own path: the figure would overwrite it"
    for name, path in (("--out", out), ("--figure", figure)):
        if path.is_dir():
            return f"{name} {str(path)!r} is a directory; give a file path"
    if not fps >= MIN_FPS:
        return f"--fps {fps!r} is not allowed; allowed: at least {MIN_FPS} frames per second"
    return None


class _VideoWriter:
    """Streams RGB frames into a GIF (palette per frame) or an MP4 (ffmpeg)."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps = path, fps
        self.frames = 0
        if path.suffix.lower() == ".mp4":
            import imageio.v2 as iio2

            # 8-px macro blocks: the default 16 would rescale e.g. a 600-px frame.
            self._writer = iio2.get_writer(path, fps=fps, codec="libx264", macro_block_size=8, quality=7)
            self._gif = False
        else:
            import imageio.v3 as iio

            self._writer = iio.imopen(path, "w", plugin="pillow")
            self._gif = True

    def add(self, frame: np.ndarray) -> None:
        if self._gif:
            # bits=8 quantises each frame on arrival; duration is per frame in ms.
            self._writer.write(frame, duration=1000.0 / self.fps, loop=0, bits=8, is_batch=False)
        else:
            self._writer.append_data(frame)
        self.frames += 1

    def close(self) -> None:
        self._writer.close()


def render_scenario(
    policy: str,
    seed: int,
    out_path: str | Path,
    env_overrides: Mapping[str, Any] | None = None,
    *,
    policy_overrides: PolicyOverrides | None = None,
    scenario_index: int = 0,
    fps: float = 10.0,
    every: int = 2,
    figure_path: str | Path | None = None,
) -> dict[str, Any]:
    """Play one episode, write its video (one frame per ``every`` steps) and trajectory figure.

    Returns the episode record (with its ``trace``) and the paths written.
    """
    problem = video_problem(out_path)
    if problem:
        raise ValueError(problem)
    integer("every", every, 1)
    real("fps", fps, 0.0, open_low=True)
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    out = Path(out_path)
    figure = Path(figure_path) if figure_path is not None else out.with_suffix(".png")
    problem = output_problem(out, figure, fps)
    if problem:
        raise ValueError(problem)
    sections = non_default({name: dict(values) for name, values in (policy_overrides or {}).items()})
    task = EpisodeTask(scenario_index, int(seed), policy, dict(env_overrides or {}), sections, record_trace=True)
    writer = _VideoWriter(out, fps)

    def grab(env: Any) -> None:
        if env.step_count % every == 0 or not env.agents:
            writer.add(env.render())

    try:
        record = run_episode(task, render_mode="rgb_array", on_step=grab)
    finally:
        writer.close()
    title = (
        f"{policy} on {record['scenario']} (seed {seed}): {record['arrived']}/{record['n_coop']} arrived, "
        f"{record['collisions']} collision{'s' if record['collisions'] != 1 else ''}"
    )
    plot_trajectories(record["trace"], figure, title=title)
    return {"record": record, "video": out, "figure": figure, "frames": writer.frames}


def _alive_until(alive: np.ndarray) -> np.ndarray:
    """Per agent, the last trace index to draw: the step it left the world at, or the end."""
    t_len, n = alive.shape
    last = np.full(n, t_len - 1)
    for i in range(n):
        dead = np.flatnonzero(~alive[:, i])
        if len(dead):
            last[i] = dead[0]
    return last


def plot_trajectories(
    trace: Mapping[str, Any], path: str | Path, title: str = "", instants: Sequence[float] = (0.0, 0.35, 0.7)
) -> Path:
    """The paper's Fig. 3: every agent's path with start and goal, attention circles at ``instants``.

    ``instants`` are fractions of the episode at which cooperative agents'
    attention circles are drawn.
    """
    pos = np.asarray(trace["positions"], dtype=float)  # (T+1, n, 2)
    alive = np.asarray(trace["alive"], dtype=bool)
    goals = np.asarray(trace["goals"], dtype=float)
    noncoop = np.asarray(trace["noncoop"], dtype=bool)
    names = list(trace["names"])
    collided = list(trace.get("collided", [False] * len(names)))
    last = _alive_until(alive)
    colours = _agent_colours(noncoop)
    fig, ax = plt.subplots(figsize=(6.5, 6.5), dpi=110)
    for i, name in enumerate(names):
        path_xy = pos[: last[i] + 1, i]
        c = colours[i]
        label = f"{name} (non-cooperative)" if noncoop[i] else name
        ax.plot(path_xy[:, 0], path_xy[:, 1], color=c, lw=2, ls="--" if noncoop[i] else "-", label=label)
        ax.plot(*path_xy[0], "o", color=c, ms=8, mec="black", mew=0.8)
        ax.plot(*goals[i], "*", color=c, ms=14, mec="black", mew=0.8)
        if collided[i]:
            ax.plot(*path_xy[-1], "X", color="black", ms=11)
    _draw_attention(ax, trace, last, colours, instants)
    _finish_axes(ax, pos, goals, title)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out)
    plt.close(fig)
    return out


def _agent_colours(noncoop: np.ndarray) -> list[str]:
    """Red for non-cooperative agents; the cooperative ones take the palette in turn."""
    colours, k = [], 0
    for is_noncoop in noncoop:
        if is_noncoop:
            colours.append(NONCOOP_COLOUR)
        else:
            colours.append(COOP_COLOURS[k % len(COOP_COLOURS)])
            k += 1
    return colours


def _draw_attention(
    ax: Any, trace: Mapping[str, Any], last: np.ndarray, colours: list[str], instants: Sequence[float]
) -> None:
    pos = np.asarray(trace["positions"], dtype=float)
    radii = np.asarray(trace["radii"], dtype=float)
    alive = np.asarray(trace["alive"], dtype=bool)
    noncoop = np.asarray(trace["noncoop"], dtype=bool)
    dt = float(trace["dt_s"])
    t_end = len(pos) - 1
    for frac in instants:
        # Index 0 is the reset, before any policy chose a radius: start at step 1.
        t = max(1, int(round(frac * t_end))) if t_end >= 1 else 0
        for i in range(len(colours)):
            if noncoop[i] or t > last[i] or not alive[t - 1 if t else 0, i]:
                continue
            circle = plt.Circle(pos[t, i], radii[t, i], fill=False, color=colours[i], alpha=0.45, lw=1, ls=":")
            ax.add_patch(circle)
            ax.plot(*pos[t, i], ".", color=colours[i], ms=6)
            ax.annotate(f"{t * dt:.0f} s", pos[t, i], textcoords="offset points", xytext=(4, 4), fontsize=7)


def _finish_axes(ax: Any, pos: np.ndarray, goals: np.ndarray, title: str) -> None:
    pts = np.concatenate([pos.reshape(-1, 2), goals])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.08 * float(np.max(hi - lo)) + 5.0
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.set_title(title or "Trajectories", fontsize=10)
    handles, _labels = ax.get_legend_handles_labels()
    marker_keys = [
        plt.Line2D([], [], marker="o", ls="", color="grey", mec="black", label="start"),
        plt.Line2D([], [], marker="*", ls="", color="grey", mec="black", ms=12, label="goal"),
        plt.Line2D([], [], marker="X", ls="", color="black", label="collision"),
        plt.Line2D([], [], ls=":", color="grey", label="attention radius"),
    ]
    ax.legend(handles=handles + marker_keys, fontsize=7, loc="best")
