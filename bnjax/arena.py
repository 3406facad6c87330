"""The arena as data: axis-aligned boxes and circles (cylinders) in one pytree.

Obstacle order matters where the body touches two obstacles in one substep (MODEL.md
solves contacts "in the arena's obstacle order"): boxes first, in the order given, then
circles. Other robots can be appended as circles of the robot's radius.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Arena:
    """Obstacles of an arena.

    Attributes:
      box_lo: float32[nb, 2] lower corners (x, y) of the boxes (m).
      box_hi: float32[nb, 2] upper corners (m).
      circle_centre: float32[nc, 2] circle centres (m).
      circle_radius: float32[nc] radii (m).
    """

    box_lo: jax.Array
    box_hi: jax.Array
    circle_centre: jax.Array
    circle_radius: jax.Array

    @property
    def num_boxes(self) -> int:
        return self.box_lo.shape[-2]

    @property
    def num_circles(self) -> int:
        return self.circle_radius.shape[-1]


def make_arena(boxes=(), circles=()) -> Arena:
    """Build an arena from Python data, validating it.

    Args:
      boxes: sequence of (cx, cy, size_x, size_y): box centre and full side lengths (m).
      circles: sequence of (cx, cy, radius) (m).
    Raises:
      ValueError if a size or radius is not positive, naming the obstacle.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    circles = np.asarray(circles, np.float64).reshape(-1, 3)
    for i, (cx, cy, sx, sy) in enumerate(boxes):
        if not (sx > 0 and sy > 0):
            raise ValueError(f"box {i}: size ({sx}, {sy}) must be positive in both axes (metres)")
    for i, (cx, cy, r) in enumerate(circles):
        if not r > 0:
            raise ValueError(f"circle {i}: radius {r} must be positive (metres)")
    half = boxes[:, 2:] / 2
    return Arena(
        box_lo=jnp.asarray(boxes[:, :2] - half, jnp.float32),
        box_hi=jnp.asarray(boxes[:, :2] + half, jnp.float32),
        circle_centre=jnp.asarray(circles[:, :2], jnp.float32),
        circle_radius=jnp.asarray(circles[:, 2], jnp.float32),
    )


def paper_arena(size: float = 3.0, wall: float = 0.1, central_box: float = 1.0) -> Arena:
    """The paper's arena (MODEL.md): a `size` m square of walls `wall` m thick, centred
    on the borders (free space |x|, |y| < size/2 - wall/2), and a central square box.

    Walls in order: x = +size/2, x = -size/2, y = +size/2, y = -size/2; then the box.
    """
    if not size > 0 or not wall > 0 or central_box < 0:
        raise ValueError(f"arena sizes must be positive: size={size}, wall={wall}, central_box={central_box}")
    h = size / 2
    boxes = [(h, 0, wall, size), (-h, 0, wall, size), (0, h, size, wall), (0, -h, size, wall)]
    if central_box > 0:
        boxes.append((0, 0, central_box, central_box))
    return make_arena(boxes=boxes)


def with_circles(arena: Arena, centres: jax.Array, radius) -> Arena:
    """Append circles (e.g. other robots) after the arena's own circles."""
    centres = jnp.asarray(centres, jnp.float32).reshape(-1, 2)
    radius = jnp.broadcast_to(jnp.asarray(radius, jnp.float32), centres.shape[:1])
    return dataclasses.replace(
        arena,
        circle_centre=jnp.concatenate([arena.circle_centre, centres]),
        circle_radius=jnp.concatenate([arena.circle_radius, radius]),
    )
