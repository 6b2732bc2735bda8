"""pygame rendering of the DARRMS world, for ``render_mode`` "human" and "rgb_array".

The env fills a :class:`RenderFrame` (plain numpy, no pygame) and hands it to a
:class:`Renderer`. pygame (the pygame-ce distribution) is imported only when
the first frame is drawn, and every pygame object is created lazily and dropped
on pickling, so an env holding a renderer stays picklable.

"rgb_array" draws on an off-screen ``pygame.Surface`` and never opens a window.
"human" opens one; on Linux without ``DISPLAY`` or ``WAYLAND_DISPLAY`` it falls
back to SDL's dummy driver instead of crashing.

What is drawn, back to front: a scale bar, each cooperative agent's sensor
range ``r_obs`` (dotted grey; left out above 8 cooperative agents) and
attention circle (agent colour, light fill; outline only above 32),
trails, attended-neighbour edges (arrow from the attending agent to the one it
attends), goals (ring and cross), bodies with a heading line whose length grows
with speed, and a HUD with step, time, collisions and every cooperative
living agent's attention radius. Cooperative agents get one colour each;
non-cooperative agents are red (:data:`PALETTE`, the project's one palette,
which the benchmark figures use too). Agents no longer alive are a faint ring
at their last position. The first view comes from the scenario's
``view_extent``, so nothing here depends on which scenario runs.
"""

from __future__ import annotations

import colorsys
import math
import os
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from darrms_env.checks import choice, fail
from darrms_env.config import DarrmsConfig
from darrms_env.scenarios import get_scenario

RENDER_MODES = ("human", "rgb_array")

VIEW_PADDING = 1.15  # view half-extent = scene extent x this
MIN_BODY_PX = 4
BACKGROUND = (247, 247, 244)
SENSOR_GREY = (175, 175, 175)
DEAD_GREY = (200, 200, 200)
HUD_TEXT = (40, 40, 40)
ATTENTION_FILL_ALPHA = 28
ATTENTION_FILL_MAX_AGENTS = 32  # above this many cooperative agents only outlines are drawn (speed)
EDGE_ALPHA = 150
TRAIL_ALPHA = 110
SENSOR_MAX_AGENTS = 8  # above this many cooperative agents the sensor circles are left out (clutter)
SENSOR_DASHES = 48  # dashes per dotted sensor circle (half of them drawn)
HUD_MAX_LINES = 4

Colour = tuple[int, int, int]


def _hex(c: Colour) -> str:
    return "#{:02x}{:02x}{:02x}".format(*c)


@dataclass(frozen=True)
class Palette:
    """The project's agent colours: the env's frames, the videos and the benchmark figures all use these.

    Cooperative agents (and, in figures, policies) take matplotlib's tab10
    without its red, in order; red marks the non-cooperative agents.
    """

    coop: tuple[Colour, ...] = (
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    )
    noncoop: Colour = (214, 39, 40)

    @property
    def coop_hex(self) -> tuple[str, ...]:
        """``coop`` as matplotlib colour strings."""
        return tuple(_hex(c) for c in self.coop)

    @property
    def noncoop_hex(self) -> str:
        return _hex(self.noncoop)

    def coop_colour(self, k: int) -> Colour:
        """Colour of the k-th cooperative agent: ``coop``, then golden-angle hues that avoid red."""
        if k < len(self.coop):
            return self.coop[k]
        hue = (0.08 + 0.618034 * k) % 1.0
        hue = 0.08 + hue * 0.8  # keep to [0.08, 0.88], away from red
        r, g, b = colorsys.hsv_to_rgb(hue, 0.75, 0.8)
        return (int(r * 255), int(g * 255), int(b * 255))

    def agent_colours(self, noncoop: np.ndarray) -> list[Colour]:
        """One colour per agent: a distinct one per cooperative agent, red for non-cooperative ones."""
        colours, k = [], 0
        for is_noncoop in np.asarray(noncoop, dtype=bool):
            if is_noncoop:
                colours.append(self.noncoop)
            else:
                colours.append(self.coop_colour(k))
                k += 1
        return colours


PALETTE = Palette()


@dataclass
class RenderFrame:
    """Everything one frame shows, in world units; agent arrays are aligned (coop first)."""

    positions: np.ndarray  # (n, 2) m
    headings: np.ndarray  # (n,) rad
    speeds: np.ndarray  # (n,) m/s
    goals: np.ndarray  # (n, 2) m
    radii: np.ndarray  # (n,) attention radius, m
    alive: np.ndarray  # (n,) bool
    noncoop: np.ndarray  # (n,) bool
    edges: list[tuple[int, int]] = field(default_factory=list)  # i attends j
    trails: list[np.ndarray] = field(default_factory=list)  # per agent (t_i, 2)
    step: int = 0
    time_s: float = 0.0
    collisions: int = 0
    names: list[str] = field(default_factory=list)
    episode: int = 0  # the env's count of resets: a new one refits the view, even when both frames are at step 0


def _import_pygame() -> Any:
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
    except ImportError as exc:
        from gymnasium.error import DependencyNotInstalled

        raise DependencyNotInstalled(
            "pygame is not installed; install it with `pip install pygame-ce` to render"
        ) from exc
    return pygame


def _use_dummy_driver_if_headless() -> None:
    """Let "human" mode run on a Linux box without a display instead of crashing."""
    if sys.platform in ("win32", "darwin"):
        return
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def _check_frame(frame: RenderFrame) -> int:
    n = len(frame.positions)
    shapes = {
        "positions": (np.shape(frame.positions), (n, 2)),
        "goals": (np.shape(frame.goals), (n, 2)),
        "headings": (np.shape(frame.headings), (n,)),
        "speeds": (np.shape(frame.speeds), (n,)),
        "radii": (np.shape(frame.radii), (n,)),
        "alive": (np.shape(frame.alive), (n,)),
        "noncoop": (np.shape(frame.noncoop), (n,)),
    }
    for name, (got, want) in shapes.items():
        if got != want:
            fail(f"RenderFrame.{name} shape", got, f"{want} for {n} agents")
    if frame.trails and len(frame.trails) != n:
        fail("RenderFrame.trails length", len(frame.trails), f"{n} (one trail per agent) or 0")
    for i, j in frame.edges:
        if not (0 <= i < n and 0 <= j < n):
            fail("RenderFrame.edges", (i, j), f"pairs of agent indices in [0, {n})")
    return n


def _finite(xy: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(xy)))


class Renderer:
    """Draws :class:`RenderFrame` objects with pygame; surfaces are created on first use.

    The view is fitted once per episode, from the first frame's positions and
    goals (and the scenario size), and only grows if an agent leaves it, so the
    picture does not jitter. A frame of another ``episode``, or whose ``step`` is
    lower than the previous one's, starts a new episode and refits the view.
    """

    def __init__(self, cfg: DarrmsConfig, render_mode: str) -> None:
        choice("render_mode", render_mode, RENDER_MODES)
        self.cfg = cfg
        self.render_mode = render_mode
        self.size = int(cfg.render_size)
        self.fps = int(cfg.render_fps)
        self.base_extent = get_scenario(cfg.scenario).view_extent(cfg)
        self.half_extent: float | None = None  # world metres from centre to the view's edge
        self._last_step: int | None = None
        self._last_episode: int | None = None
        self._drop_pygame_objects()

    # --- lifecycle -----------------------------------------------------------
    def _drop_pygame_objects(self) -> None:
        self._canvas: Any = None
        self._overlay: Any = None
        self._window: Any = None
        self._clock: Any = None
        self._font: Any = None
        self._font_ready = False

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for key in ("_canvas", "_overlay", "_window", "_clock", "_font"):
            state[key] = None
        state["_font_ready"] = False
        return state

    def close(self) -> None:
        """Close the window if one is open; safe to call any number of times."""
        if self._window is not None:
            pygame = _import_pygame()
            pygame.display.quit()
        self._drop_pygame_objects()

    def _ensure_surfaces(self) -> Any:
        pygame = _import_pygame()
        if self.render_mode == "human" and self._window is None:
            _use_dummy_driver_if_headless()
            pygame.display.init()
            self._window = pygame.display.set_mode((self.size, self.size))
            pygame.display.set_caption("darrms-env")
            self._clock = pygame.time.Clock()
        if self._canvas is None:
            self._canvas = pygame.Surface((self.size, self.size))
            self._overlay = pygame.Surface((self.size, self.size), pygame.SRCALPHA)
        if not self._font_ready:
            self._font_ready = True
            try:
                pygame.font.init()
                self._font = pygame.font.Font(None, max(14, self.size // 34))
            except (pygame.error, ImportError, NotImplementedError):
                self._font = None  # no font module: draw without the HUD
        return pygame

    # --- view ------------------------------------------------------------------
    def _update_view(self, frame: RenderFrame) -> None:
        new_episode = self._last_step is None or frame.step < self._last_step or frame.episode != self._last_episode
        self._last_step, self._last_episode = frame.step, frame.episode
        pos = np.asarray(frame.positions, dtype=float)
        if new_episode or self.half_extent is None:
            pts = np.concatenate([pos, np.asarray(frame.goals, dtype=float)])
            pts = pts[np.all(np.isfinite(pts), axis=1)]
            extent = max(float(np.abs(pts).max(initial=0.0)), self.base_extent)
            self.half_extent = extent * VIEW_PADDING
            return
        live = pos[np.asarray(frame.alive, dtype=bool)]
        live = live[np.all(np.isfinite(live), axis=1)]
        reach = float(np.abs(live).max(initial=0.0)) + self.cfg.body_radius
        if reach > self.half_extent:
            self.half_extent = reach * VIEW_PADDING

    @property
    def scale(self) -> float:
        """Pixels per metre."""
        return self.size / (2.0 * self.half_extent)

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        """World metres (..., 2) to integer screen pixels (..., 2); y points up on screen."""
        xy = np.asarray(xy, dtype=float)
        c = self.size / 2.0
        px = np.empty(xy.shape, dtype=float)
        px[..., 0] = c + xy[..., 0] * self.scale
        px[..., 1] = c - xy[..., 1] * self.scale
        return np.rint(np.clip(px, -1e6, 1e6)).astype(int)

    def _len_px(self, metres: float, minimum: int = 0) -> int:
        return max(minimum, int(round(metres * self.scale)))

    # --- public --------------------------------------------------------------
    def render(self, frame: RenderFrame) -> np.ndarray | None:
        """Draw one frame; "rgb_array" returns uint8 (H, W, 3), "human" shows it and returns None."""
        n = _check_frame(frame)
        pygame = self._ensure_surfaces()
        self._update_view(frame)
        colours = PALETTE.agent_colours(frame.noncoop)
        self._draw_scene(pygame, frame, n, colours)
        if self.render_mode == "human":
            self._window.blit(self._canvas, (0, 0))
            pygame.event.pump()
            pygame.display.flip()
            self._clock.tick(self.fps)
            return None
        rgb = pygame.surfarray.array3d(self._canvas)  # (W, H, 3), a copy
        return np.ascontiguousarray(np.transpose(rgb, (1, 0, 2)), dtype=np.uint8)

    # --- drawing ---------------------------------------------------------------
    def _draw_scene(self, pygame: Any, frame: RenderFrame, n: int, colours: list[Colour]) -> None:
        canvas, overlay = self._canvas, self._overlay
        canvas.fill(BACKGROUND)
        overlay.fill((0, 0, 0, 0))
        alive = np.asarray(frame.alive, dtype=bool)
        coop = ~np.asarray(frame.noncoop, dtype=bool)
        self._draw_scale_bar(pygame, canvas)
        fill = int(coop.sum()) <= ATTENTION_FILL_MAX_AGENTS
        sensor = int(coop.sum()) <= SENSOR_MAX_AGENTS
        for i in range(n):
            if alive[i] and coop[i] and _finite(frame.positions[i]):
                self._draw_ranges(pygame, canvas, frame.positions[i], float(frame.radii[i]), colours[i], fill, sensor)
        for i, trail in enumerate(frame.trails):
            self._draw_trail(pygame, overlay, trail, colours[i])
        for i, j in frame.edges:
            if alive[i] and alive[j]:
                self._draw_edge(pygame, overlay, frame.positions[i], frame.positions[j], colours[i])
        canvas.blit(overlay, (0, 0))
        for i in range(n):
            if alive[i]:
                self._draw_goal(pygame, canvas, frame.goals[i], colours[i])
        for i in range(n):
            if _finite(frame.positions[i]):
                self._draw_body(
                    pygame, canvas, frame.positions[i], float(frame.headings[i]), float(frame.speeds[i]),
                    colours[i], bool(alive[i]),
                )  # fmt: skip
        self._draw_hud(pygame, canvas, frame, coop & alive, colours)

    def _draw_ranges(
        self, pygame: Any, canvas: Any, pos: np.ndarray, r_att: float, c: Colour, fill: bool, sensor: bool
    ) -> None:
        centre = self.to_px(pos)
        if sensor:
            _dotted_circle(pygame, canvas, SENSOR_GREY, centre, self._len_px(self.cfg.r_obs))
        r_px = min(self._len_px(r_att), 4 * self.size)
        if r_px < 1:
            return
        if fill:  # a surface of its own per disc, so overlapping fills blend instead of overwriting
            disc = pygame.Surface((2 * r_px + 1, 2 * r_px + 1), pygame.SRCALPHA)
            pygame.draw.circle(disc, (*c, ATTENTION_FILL_ALPHA), (r_px, r_px), r_px)
            canvas.blit(disc, (int(centre[0]) - r_px, int(centre[1]) - r_px))
        pygame.draw.circle(canvas, c, centre, r_px, width=1)

    def _draw_trail(self, pygame: Any, overlay: Any, trail: np.ndarray, c: Colour) -> None:
        trail = np.asarray(trail, dtype=float).reshape(-1, 2)
        trail = trail[np.all(np.isfinite(trail), axis=1)]
        if len(trail) >= 2:
            pygame.draw.lines(overlay, (*c, TRAIL_ALPHA), False, self.to_px(trail).tolist(), width=2)

    def _draw_edge(self, pygame: Any, overlay: Any, p_from: np.ndarray, p_to: np.ndarray, c: Colour) -> None:
        a, b = self.to_px(p_from).astype(float), self.to_px(p_to).astype(float)
        d = b - a
        length = float(np.hypot(*d))
        body = self._len_px(self.cfg.body_radius, MIN_BODY_PX)
        if length <= 2 * body + 2:
            return
        u = d / length
        normal = np.array([-u[1], u[0]])
        shift = normal * 1.5  # i->j and j->i run side by side instead of on top of each other
        start, tip = a + u * body + shift, b - u * (body + 1) + shift
        colour = (*c, EDGE_ALPHA)
        pygame.draw.line(overlay, colour, start.tolist(), tip.tolist(), width=1)
        head = 6.0
        wing_a, wing_b = tip - u * head + normal * head * 0.5, tip - u * head - normal * head * 0.5
        pygame.draw.polygon(overlay, colour, [tip.tolist(), wing_a.tolist(), wing_b.tolist()])

    def _draw_goal(self, pygame: Any, canvas: Any, goal: np.ndarray, c: Colour) -> None:
        if not _finite(goal):
            return
        x, y = self.to_px(goal)
        r = max(4, self._len_px(self.cfg.body_radius))
        pygame.draw.circle(canvas, c, (x, y), r, width=1)
        pygame.draw.line(canvas, c, (x - r, y), (x + r, y), width=1)
        pygame.draw.line(canvas, c, (x, y - r), (x, y + r), width=1)

    def _draw_body(
        self, pygame: Any, canvas: Any, pos: np.ndarray, heading: float, speed: float, c: Colour, alive: bool
    ) -> None:
        centre = self.to_px(pos)
        r = self._len_px(self.cfg.body_radius, MIN_BODY_PX)
        if not alive:
            pygame.draw.circle(canvas, DEAD_GREY, centre, r, width=1)
            return
        pygame.draw.circle(canvas, c, centre, r)
        pygame.draw.circle(canvas, (30, 30, 30), centre, r, width=1)
        frac = min(max(speed / self.cfg.v_max, 0.0), 1.0) if np.isfinite(speed) else 0.0
        length = r + 6 + 14 * frac
        tip = (centre[0] + length * math.cos(heading), centre[1] - length * math.sin(heading))
        pygame.draw.line(canvas, (30, 30, 30), centre.tolist(), tip, width=2)

    def _draw_scale_bar(self, pygame: Any, canvas: Any) -> None:
        metres = _nice_length(self.half_extent / 3.0)
        px = self._len_px(metres)
        x0, y0 = 12, self.size - 14
        pygame.draw.line(canvas, HUD_TEXT, (x0, y0), (x0 + px, y0), width=2)
        for x in (x0, x0 + px):
            pygame.draw.line(canvas, HUD_TEXT, (x, y0 - 4), (x, y0 + 4), width=1)
        if self._font is not None:
            label = self._font.render(f"{metres:g} m", True, HUD_TEXT)
            canvas.blit(label, (x0 + px + 6, y0 - label.get_height() // 2))

    def _draw_hud(
        self, pygame: Any, canvas: Any, frame: RenderFrame, living_coop: np.ndarray, colours: list[Colour]
    ) -> None:
        font = self._font
        if font is None:
            return
        head = f"step {frame.step}   t = {frame.time_s:.1f} s   collisions {frame.collisions}"
        pieces = [(head, HUD_TEXT, True)]
        for i in np.flatnonzero(living_coop):
            name = frame.names[i] if i < len(frame.names) else f"coop_{i}"
            pieces.append((f"{name} {float(frame.radii[i]):.0f} m", colours[i], False))
        lines = _layout(font, pieces, self.size - 16, HUD_MAX_LINES)
        line_h = font.get_linesize()
        backdrop = pygame.Surface((self.size, line_h * len(lines) + 8), pygame.SRCALPHA)
        backdrop.fill((*BACKGROUND, 215))
        canvas.blit(backdrop, (0, 0))
        for row, line in enumerate(lines):
            x = 8
            for text, colour in line:
                img = font.render(text, True, colour)
                canvas.blit(img, (x, 4 + row * line_h))
                x += img.get_width() + font.size("   ")[0]


def _layout(font: Any, pieces: list[tuple[str, Colour, bool]], width: int, max_lines: int) -> list[list]:
    """Flow text pieces into lines of at most ``width`` px; a piece flagged True starts its own line."""
    gap = font.size("   ")[0]
    lines: list[list] = []
    x = width + 1
    for text, colour, new_line in pieces:
        w = font.size(text)[0]
        if new_line or x + w > width:
            if len(lines) == max_lines:
                lines[-1].append(("...", HUD_TEXT))
                break
            lines.append([])
            x = 0
        lines[-1].append((text, colour))
        x += w + gap
    return lines


def _dotted_circle(pygame: Any, surface: Any, colour: Colour, centre: np.ndarray, radius: int) -> None:
    if radius < 2:
        return
    cx, cy = float(centre[0]), float(centre[1])
    angles = np.linspace(0.0, 2.0 * math.pi, 2 * SENSOR_DASHES + 1)
    xs, ys = cx + radius * np.cos(angles), cy - radius * np.sin(angles)
    for k in range(0, 2 * SENSOR_DASHES, 2):
        pygame.draw.line(surface, colour, (xs[k], ys[k]), (xs[k + 1], ys[k + 1]), width=1)


def _nice_length(metres: float) -> float:
    """The largest of 1, 2, 5 x 10^k that does not exceed ``metres``."""
    if metres <= 0:
        return 1.0
    base = 10.0 ** math.floor(math.log10(metres))
    for step in (5.0, 2.0, 1.0):
        if step * base <= metres:
            return step * base
    return base
