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


def robot_colour(r: int):
    """Robot r's colour in every figure of an arena with several robots."""
    return plt.get_cmap("tab10")(r % 10)


def plot_trajectory(ax, arena, pos, title: str = "") -> None:
    """A path float[T, 2] coloured by time, start marked with a dot; or the paths
    float[T, M, 2] of M robots, each in its colour (`robot_colour`), starts as dots and
    ends as the robots' outlines."""
    draw_arena(ax, arena)
    pos = np.asarray(pos)
    if pos.ndim == 2:
        t = np.linspace(0, 1, len(pos))
        ax.scatter(pos[:, 0], pos[:, 1], c=t, cmap="viridis", s=0.6, linewidths=0)
        ax.plot(*pos[0], "o", color="tab:red", ms=3)
    else:
        for r in range(pos.shape[1]):
            c = robot_colour(r)
            ax.plot(pos[:, r, 0], pos[:, r, 1], "-", color=c, lw=0.6, alpha=0.8)
            ax.plot(*pos[0, r], "o", color=c, ms=3)
            ax.add_patch(Circle(pos[-1, r], FOOTBOT.radius, fc="none", ec=c, lw=0.8))
    ax.set_title(title, fontsize=8)


def animate(path, arena, segments, fps: int = 20, stride: int = 10, bot=FOOTBOT) -> None:
    """An animated GIF of recorded ticks, with the sensor rays that see something lit.

    segments: list of (label, Tick of numpy arrays [T, ...]); each is played in turn,
    one frame every `stride` ticks. A `swarm.Tick` ([T, M, ...]) draws every robot in its
    colour (`robot_colour`).
    """
    frames = [(label, rec, i) for label, rec in segments for i in range(0, len(rec.pos), stride)]
    several = np.asarray(segments[0][1].pos).ndim == 3
    m = np.asarray(segments[0][1].pos).shape[1] if several else 1
    fig, ax = plt.subplots(figsize=(4, 4), dpi=72)
    draw_arena(ax, arena)
    colours = [robot_colour(r) for r in range(m)] if several else ["tab:blue"]
    bodies = [Circle((0, 0), bot.radius, fc=c, ec="k", lw=0.5) for c in colours]
    for b in bodies:
        ax.add_patch(b)
    trails = [ax.plot([], [], "-", color=c, lw=0.5, alpha=0.6)[0] for c in colours]
    rays = [[ax.plot([], [], "-", lw=1.2)[0] for _ in range(bot.num_sensors)] for _ in range(m)]
    title = ax.set_title("", fontsize=8)
    angles = np.asarray(bot.sensor_angles())

    def view(rec, i, r):  # (pos [T, 2], heading, readings, wheels) of robot r at tick i
        if several:
            return rec.pos[:, r], float(rec.heading[i, r]), rec.readings[i, r], rec.wheels[i, r]
        return rec.pos, float(rec.heading[i]), rec.readings[i], rec.wheels[i]

    def draw(k):
        label, rec, i = frames[k]
        wheels = []
        for r in range(m):
            traj, h, readings, w = view(rec, i, r)
            p = np.asarray(traj[i])
            bodies[r].center = p
            lo = max(0, i - 600)
            trails[r].set_data(traj[lo:i + 1, 0], traj[lo:i + 1, 1])
            for s, ray in enumerate(rays[r]):
                a = h + angles[s]
                d = np.array([np.cos(a), np.sin(a)])
                start, end = p + bot.radius * d, p + (bot.radius + bot.ray_length) * d
                ray.set_data([start[0], end[0]], [start[1], end[1]])
                lit = readings[s] > bot.threshold
                ray.set_color("tab:red" if lit else "0.8")
                ray.set_linewidth(1.6 if lit else 0.5)
            wheels.append(f"{int(w[0])}{int(w[1])}")
        what = f"wheels {wheels[0]}" if not several else f"{m} robots"
        title.set_text(f"{label}  t = {i / 10:.0f} s  {what}")
        return [*bodies, *trails, title, *[x for rs in rays for x in rs]]

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
