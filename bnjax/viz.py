"""Figures of the arena and of recorded trajectories (matplotlib, no display needed)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.patches import Circle, Rectangle

from bnjax.constants import FOOTBOT


def draw_arena(ax, arena) -> None:
    """Boxes in grey, circles outlined, equal axes."""
    for lo, hi in zip(np.asarray(arena.box_lo), np.asarray(arena.box_hi)):
        ax.add_patch(Rectangle(lo, *(hi - lo), color="0.55"))
    for c, r in zip(np.asarray(arena.circle_centre), np.asarray(arena.circle_radius)):
        ax.add_patch(Circle(c, r, color="0.55"))
    ax.set_aspect("equal")
    lo = np.asarray(arena.box_lo).min(0) if arena.num_boxes else np.array([-1.5, -1.5])
    hi = np.asarray(arena.box_hi).max(0) if arena.num_boxes else np.array([1.5, 1.5])
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xticks([])
    ax.set_yticks([])


def plot_trajectory(ax, arena, pos, title: str = "") -> None:
    """A path float[T, 2] coloured by time, start marked with a dot."""
    draw_arena(ax, arena)
    pos = np.asarray(pos)
    t = np.linspace(0, 1, len(pos))
    ax.scatter(pos[:, 0], pos[:, 1], c=t, cmap="viridis", s=0.6, linewidths=0)
    ax.plot(*pos[0], "o", color="tab:red", ms=3)
    ax.set_title(title, fontsize=8)


def animate(path, arena, segments, fps: int = 20, stride: int = 10, bot=FOOTBOT) -> None:
    """An animated GIF of recorded ticks, with the sensor rays that see something lit.

    segments: list of (label, Tick of numpy arrays [T, ...]); each is played in turn,
    one frame every `stride` ticks.
    """
    frames = [(label, rec, i) for label, rec in segments for i in range(0, len(rec.pos), stride)]
    fig, ax = plt.subplots(figsize=(4, 4), dpi=72)
    draw_arena(ax, arena)
    body = Circle((0, 0), bot.radius, fc="tab:blue", ec="k", lw=0.5)
    ax.add_patch(body)
    (trail,) = ax.plot([], [], "-", color="tab:blue", lw=0.5, alpha=0.6)
    rays = [ax.plot([], [], "-", lw=1.2)[0] for _ in range(bot.num_sensors)]
    title = ax.set_title("", fontsize=8)
    angles = np.asarray(bot.sensor_angles())

    def draw(k):
        label, rec, i = frames[k]
        p, h = np.asarray(rec.pos[i]), float(rec.heading[i])
        body.center = p
        lo = max(0, i - 600)
        trail.set_data(rec.pos[lo:i + 1, 0], rec.pos[lo:i + 1, 1])
        for s, ray in enumerate(rays):
            a = h + angles[s]
            d = np.array([np.cos(a), np.sin(a)])
            start, end = p + bot.radius * d, p + (bot.radius + bot.ray_length) * d
            ray.set_data([start[0], end[0]], [start[1], end[1]])
            lit = rec.readings[i, s] > bot.threshold
            ray.set_color("tab:red" if lit else "0.8")
            ray.set_linewidth(1.6 if lit else 0.5)
        title.set_text(f"{label}  t = {i / 10:.0f} s  wheels {int(rec.wheels[i, 0])}{int(rec.wheels[i, 1])}")
        return [body, trail, title, *rays]

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
