"""Pictures of a world: an rgb_array frame for gymnasium and PNGs of scenarios with trajectories."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from sim.world import World  # noqa: E402


def draw_world(ax, world: World) -> None:
    """Obstacles, bounds, start and goal on ``ax``, east to the right and north up."""
    (n0, n1), (e0, e1) = world.north_bounds_m, world.east_bounds_m
    ax.add_patch(Polygon([[e0, n0], [e1, n0], [e1, n1], [e0, n1]], closed=True, fill=False, lw=1.5, ec="k"))
    for north, east, radius in world.circles.reshape(-1, 3):
        ax.add_patch(Circle((east, north), radius, fc="0.55", ec="0.3"))
    for poly in world.polygons:
        ax.add_patch(Polygon(poly[:, ::-1], closed=True, fc="0.55", ec="0.3"))
    ax.add_patch(Circle((world.goal_ne_m[1], world.goal_ne_m[0]), world.goal_radius_m, fc="none", ec="g", lw=2))
    ax.plot(world.start_ne_m[1], world.start_ne_m[0], "bs", ms=6)
    ax.set_xlim(e0 - 2, e1 + 2)
    ax.set_ylim(n0 - 2, n1 + 2)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")


def draw_trajectory(ax, eta: np.ndarray, color: str = "tab:blue", label: str | None = None) -> None:
    """Track of η rows (north, east, psi) and the final hull position."""
    eta = np.asarray(eta).reshape(-1, 3)
    ax.plot(eta[:, 1], eta[:, 0], "-", color=color, lw=1.5, label=label)
    ax.plot(eta[-1, 1], eta[-1, 0], "o", color=color, ms=4)


def draw_rays(ax, eta: np.ndarray, ranges_m: np.ndarray, offsets_rad: np.ndarray, max_range_m: float = 30.0) -> None:
    for rng, off in zip(ranges_m, offsets_rad):
        d = rng if np.isfinite(rng) else max_range_m
        a = eta[2] + off
        ax.plot([eta[1], eta[1] + d * np.sin(a)], [eta[0], eta[0] + d * np.cos(a)],
                "-", color="r" if np.isfinite(rng) else "0.8", lw=0.6)


def render_rgb(world: World, eta: np.ndarray, ranges_m: np.ndarray, offsets_rad: np.ndarray,
               size_px: int = 400) -> np.ndarray:
    """An (H, W, 3) uint8 frame: the world, the track so far and the current laser fan."""
    fig = plt.figure(figsize=(size_px / 100, size_px / 100), dpi=100)
    ax = fig.add_axes([0.1, 0.1, 0.85, 0.85])
    draw_world(ax, world)
    eta = np.asarray(eta).reshape(-1, 3)
    draw_trajectory(ax, eta)
    draw_rays(ax, eta[-1], ranges_m, offsets_rad)
    fig.canvas.draw()
    frame = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
    plt.close(fig)
    return frame


def save_trajectory_png(path: str | Path, world: World, tracks: list[np.ndarray], title: str = "",
                        labels: list[str] | None = None) -> Path:
    """Write a PNG of ``world`` with one or more tracks (each (T, 3) η rows)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 6), dpi=110)
    draw_world(ax, world)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, track in enumerate(tracks):
        draw_trajectory(ax, track, colors[i % len(colors)], None if labels is None else labels[i])
    if labels:
        ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
