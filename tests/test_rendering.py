"""Rendering: headless rgb_array frames, human mode on the dummy driver, lazy pygame, pickling."""

import os

os.environ["SDL_VIDEODRIVER"] = "dummy"
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import dataclasses  # noqa: E402
import pickle  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from gymnasium.error import DependencyNotInstalled  # noqa: E402

import darrms_env  # noqa: E402
from darrms_env import PALETTE, DarrmsConfig  # noqa: E402
from darrms_env.rendering import Renderer, RenderFrame  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CFG = DarrmsConfig(n_coop=3, n_noncoop=1, render_size=200)


def crossing_frame(radii=(100.0, 45.0, 130.0, 0.0), step=10, shift=0.0) -> RenderFrame:
    """3 cooperative agents and 1 non-cooperative one, part way across a 150 m circle."""
    r = CFG.scenario_radius
    ang = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3, np.pi / 2 + 0.3])
    starts = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
    goals = -starts
    frac = np.array([[0.3], [0.55], [0.2], [0.45]])
    pos = starts + frac * (goals - starts) + shift
    return RenderFrame(
        positions=pos,
        headings=np.arctan2(goals[:, 1] - starts[:, 1], goals[:, 0] - starts[:, 0]),
        speeds=np.array([10.0, 6.0, 12.0, 10.0]),
        goals=goals,
        radii=np.asarray(radii, dtype=float),
        alive=np.ones(4, dtype=bool),
        noncoop=np.array([False, False, False, True]),
        edges=[(0, 1), (1, 0), (0, 3), (2, 3)],
        trails=[np.linspace(starts[i], pos[i], 30) for i in range(3)] + [np.empty((0, 2))],
        step=step,
        time_s=step * CFG.dt,
        collisions=0,
        names=["coop_0", "coop_1", "coop_2", "noncoop_0"],
    )


def test_module_import_does_not_import_pygame():
    code = "import sys, darrms_env.rendering; assert 'pygame' not in sys.modules, 'pygame imported eagerly'"
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, env=env)


def test_rgb_array_shape_dtype_and_not_blank():
    renderer = Renderer(CFG, "rgb_array")
    img = renderer.render(crossing_frame())
    assert isinstance(img, np.ndarray)
    assert img.dtype == np.uint8
    assert img.shape == (CFG.render_size, CFG.render_size, 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10  # more than a background
    renderer.close()


def test_full_size_example_frame(tmp_path):
    cfg = CFG.replace(render_size=600)
    img = Renderer(cfg, "rgb_array").render(crossing_frame())
    assert img.shape == (600, 600, 3)
    import pygame

    pygame.image.save(pygame.surfarray.make_surface(img.transpose(1, 0, 2)), str(tmp_path / "frame.png"))


def test_attention_radius_changes_pixels():
    small = Renderer(CFG, "rgb_array").render(crossing_frame(radii=(20.0, 45.0, 130.0, 0.0)))
    large = Renderer(CFG, "rgb_array").render(crossing_frame(radii=(120.0, 45.0, 130.0, 0.0)))
    changed = np.any(small != large, axis=2)
    assert changed.sum() > 100


def test_same_frame_renders_identically():
    frame = crossing_frame()
    a = Renderer(CFG, "rgb_array").render(frame)
    b = Renderer(CFG, "rgb_array").render(frame)
    np.testing.assert_array_equal(a, b)


def test_view_is_stable_then_grows_when_agents_leave():
    renderer = Renderer(CFG, "rgb_array")
    renderer.render(crossing_frame(step=0))
    first = renderer.half_extent
    assert first == pytest.approx(CFG.scenario_radius * 1.15)
    renderer.render(crossing_frame(step=1, shift=5.0))
    assert renderer.half_extent == first
    renderer.render(crossing_frame(step=2, shift=400.0))
    assert renderer.half_extent > first
    renderer.render(crossing_frame(step=0))  # a new episode refits the view
    assert renderer.half_extent == pytest.approx(first)


def test_a_reset_refits_the_view_even_from_step_0_to_step_0():
    """Two resets in a row (every reset renders in human mode) kept the first episode's view."""
    env = darrms_env.parallel_env(render_mode="rgb_array")
    far = {"starts": [[5000.0 * i - 7500.0, 100.0, 0.0, 0.0] for i in range(4)]}
    env.reset(seed=0, options={**far, "goals": [[5000.0 * i - 7500.0, -100.0] for i in range(4)]})
    env.render()
    wide = env._renderer.half_extent
    env.reset(seed=0)
    env.render()
    fresh = darrms_env.parallel_env(render_mode="rgb_array")
    fresh.reset(seed=0)
    fresh.render()
    assert env._renderer.half_extent == fresh._renderer.half_extent < wide / 10


def test_dead_agents_and_empty_frames_render():
    frame = crossing_frame()
    frame.alive = np.array([True, False, True, False])
    frame.edges, frame.trails = [], []
    img = Renderer(CFG, "rgb_array").render(frame)
    assert img.shape == (CFG.render_size, CFG.render_size, 3)


def test_many_agents_render():
    n = 40
    rng = np.random.default_rng(0)
    frame = RenderFrame(
        positions=rng.uniform(-150, 150, (n, 2)),
        headings=rng.uniform(-np.pi, np.pi, n),
        speeds=rng.uniform(0, 12, n),
        goals=rng.uniform(-150, 150, (n, 2)),
        radii=rng.uniform(10, 150, n),
        alive=np.ones(n, dtype=bool),
        noncoop=np.arange(n) >= 36,
        edges=[(i, (i + 1) % n) for i in range(n)],
        trails=[np.empty((0, 2))] * n,
        names=[f"coop_{i}" for i in range(36)] + [f"noncoop_{i}" for i in range(4)],
    )
    img = Renderer(CFG, "rgb_array").render(frame)
    assert img.shape == (CFG.render_size, CFG.render_size, 3)


def test_colours_distinct_for_coop_and_red_for_noncoop():
    colours = PALETTE.agent_colours(np.array([False] * 20 + [True, True]))
    assert len(set(colours[:20])) == 20
    assert colours[20] == colours[21] == (214, 39, 40) == PALETTE.noncoop
    assert (214, 39, 40) not in colours[:20]


def test_one_palette_for_frames_and_figures():
    """The benchmark figures use the same colours, as matplotlib strings."""
    assert PALETTE.noncoop_hex == "#d62728"
    assert PALETTE.coop_hex[:3] == ("#1f77b4", "#ff7f0e", "#2ca02c")
    assert len(PALETTE.coop_hex) == len(PALETTE.coop) and PALETTE.noncoop_hex not in PALETTE.coop_hex


def test_view_extent_comes_from_the_scenario():
    """The renderer asks the scenario for its size instead of branching on its name."""
    for scenario, extent in (("random", 80.0), ("circle_crossing", 120.0), ("symmetric", 120.0)):
        cfg = CFG.replace(scenario=scenario, arena_half_size=80.0, scenario_radius=120.0)
        assert Renderer(cfg, "rgb_array").base_extent == extent


def test_edges_only_from_agents_that_act():
    """A scripted agent perceives within its 10 m but attends to no one: no edge is drawn from it."""
    env = darrms_env.parallel_env(n_coop=1, n_noncoop=1, render_mode="rgb_array")
    env.reset(seed=0, options={"starts": [[0, 0], [5, 0]], "goals": [[0, 300], [5, 300]]})
    edges = env.render_frame().edges
    assert (0, 1) in edges and (1, 0) not in edges
    env.close()


def test_hud_leaves_out_radii_of_agents_that_left():
    frame = crossing_frame()
    frame.alive = np.array([True, False, True, True])
    other = dataclasses.replace(frame, radii=np.array([100.0, 10.0, 130.0, 0.0]))
    np.testing.assert_array_equal(Renderer(CFG, "rgb_array").render(frame), Renderer(CFG, "rgb_array").render(other))


def test_pickle_before_and_after_rendering():
    renderer = Renderer(CFG, "rgb_array")
    clone = pickle.loads(pickle.dumps(renderer))
    assert clone.render_mode == "rgb_array"
    expected = renderer.render(crossing_frame())
    clone_after = pickle.loads(pickle.dumps(renderer))
    np.testing.assert_array_equal(clone_after.render(crossing_frame()), expected)


def test_human_mode_dummy_driver_returns_none():
    renderer = Renderer(CFG.replace(render_fps=1000), "human")
    assert renderer.render(crossing_frame(step=0)) is None
    assert renderer.render(crossing_frame(step=1)) is None
    pickle.loads(pickle.dumps(renderer))
    renderer.close()
    renderer.close()


@pytest.mark.parametrize("mode", ["rgb", "ansi", None, "Human"])
def test_bad_render_mode_raises(mode):
    with pytest.raises(ValueError, match=r"render_mode.*allowed.*human.*rgb_array"):
        Renderer(CFG, mode)


def test_close_is_idempotent():
    never_rendered = Renderer(CFG, "rgb_array")
    never_rendered.close()
    never_rendered.close()
    renderer = Renderer(CFG, "rgb_array")
    renderer.render(crossing_frame())
    renderer.close()
    renderer.close()
    assert renderer.render(crossing_frame()).shape == (CFG.render_size, CFG.render_size, 3)  # usable again


def test_bad_frame_shape_raises():
    frame = dataclasses.replace(crossing_frame(), radii=np.zeros(3))
    with pytest.raises(ValueError, match="radii"):
        Renderer(CFG, "rgb_array").render(frame)
    frame = dataclasses.replace(crossing_frame(), edges=[(0, 9)])
    with pytest.raises(ValueError, match="edges"):
        Renderer(CFG, "rgb_array").render(frame)


def test_missing_pygame_raises_dependency_not_installed(monkeypatch):
    monkeypatch.setitem(sys.modules, "pygame", None)  # makes `import pygame` raise ImportError
    renderer = Renderer(CFG, "rgb_array")  # constructing needs no pygame
    with pytest.raises(DependencyNotInstalled, match="pip install pygame-ce"):
        renderer.render(crossing_frame())


def test_human_mode_without_display_falls_back_to_dummy_driver():
    code = (
        "import numpy as np, tests.test_rendering as t, os\n"
        "from darrms_env.rendering import Renderer\n"
        "del os.environ['SDL_VIDEODRIVER']\n"
        "r = Renderer(t.CFG.replace(render_fps=1000), 'human')\n"
        "assert r.render(t.crossing_frame()) is None\n"
        "assert os.environ['SDL_VIDEODRIVER'] == 'dummy'\n"
        "r.close()\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, env=env, timeout=60)
