"""The arena as data: axis-aligned boxes and circles (cylinders) in one pytree.

Obstacle order matters where the body touches two obstacles in one substep (MODEL.md
solves contacts "in the arena's obstacle order"): boxes first, in the order given, then
circles. Other robots can be appended as circles of the robot's radius.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from bnjax.network import _sorted


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Arena:
    """Obstacles of an arena.

    Attributes:
      box_lo: float32[nb, 2] lower corners (x, y) of the boxes (m).
      box_hi: float32[nb, 2] upper corners (m).
      circle_centre: float32[nc, 2] circle centres (m).
      circle_radius: float32[nc] radii (m).
      cull_reach, cull_boxes (static): no disk of radius `cull_reach` (m) meets more
        than `cull_boxes` boxes anywhere in the plane; 0 means "not computed". A tick
        then needs only the `cull_boxes` boxes nearest the robot (see `nearby`).
    """

    box_lo: jax.Array
    box_hi: jax.Array
    circle_centre: jax.Array
    circle_radius: jax.Array
    cull_reach: float = dataclasses.field(default=0.0, metadata={"static": True})
    cull_boxes: int = dataclasses.field(default=0, metadata={"static": True})

    @property
    def num_boxes(self) -> int:
        return self.box_lo.shape[-2]

    @property
    def num_circles(self) -> int:
        return self.circle_radius.shape[-1]

    def culls(self, reach: float) -> bool:
        """Whether `nearby` drops boxes for a tick of this `reach` (m): the culling data
        exist, hold for `reach`, and keep fewer boxes than the arena has."""
        k = self.cull_boxes
        return bool(k) and k < self.num_boxes and reach <= self.cull_reach

    def nearest(self, pos: jax.Array) -> jax.Array:
        """int32[cull_boxes]: the indices of the `cull_boxes` boxes nearest `pos`
        (float32[2], m), ascending (the arena's order); of boxes at equal distance the
        lower index first. `nearest_plain` in the kernels' form (see `_nearest_slots`)."""
        return jnp.stack(self._nearest_slots(pos))

    def _nearest_slots(self, pos: jax.Array) -> list[jax.Array]:
        """`nearest` as a list of int32 scalars, one a slot.

        The squared distances come from separate x and y scalars and a Python loop over
        the boxes (under vmap, contiguous [B] vector operations); the k nearest by
        repeated argmin (a reduction, so XLA computes the distances once into it); their
        ascending order by a min/max sorting network. The array form (`nearest_plain`)
        computes the distances as a [B, nb, 2] clip and sum that XLA's CPU backend handed
        to YNNPACK, and orders the indices with a comparator sort: together 41 % of a
        physics tick on the Xeon (issue 15, `perf` and `jax.profiler`). Alone, as
        `scripts/profile_tick.py` times them, this form takes 16 ns a robot-tick on one
        core against 126 for the array form; a form without reductions (a running
        minimum and ranks) took 248, as XLA recomputed it inside each of the 4k gathers
        that `nearby` feeds.

        The squared distances may round differently from the array form's where XLA
        hands that form's sum to YNNPACK, whose kernels ignore `--xla_cpu_max_isa`
        (under BNJAX_CPU_FMA=1 or BNJAX_CPU_YNN=1; bnjax turns YNNPACK's fusions off
        otherwise). That can only swap the k-th and (k+1)-th boxes at equal distance to
        within rounding; both then lie beyond a culled tick's reach (`cull_reach` holds
        at most k boxes, and the reaches in use keep 1 cm from it), so no number
        changes."""
        d2 = []
        for j in range(self.num_boxes):
            dx = pos[0] - jnp.clip(pos[0], self.box_lo[j, 0], self.box_hi[j, 0])
            dy = pos[1] - jnp.clip(pos[1], self.box_lo[j, 1], self.box_hi[j, 1])
            d2.append(dx * dx + dy * dy)
        return _sorted(self._k_smallest(jnp.stack(d2)))

    def _k_smallest(self, d2: jax.Array) -> list[jax.Array]:
        """The indices (int32 scalars, nearest first) of the `cull_boxes` smallest of the
        squared distances d2 float32[nb], by repeated argmin: the first of equal minima."""
        ids = jnp.arange(self.num_boxes)
        picked = []
        for _ in range(self.cull_boxes):
            i = jnp.argmin(d2).astype(jnp.int32)
            picked.append(i)
            d2 = jnp.where(ids == i, jnp.inf, d2)
        return picked

    def nearest_plain(self, pos: jax.Array) -> jax.Array:
        """`nearest` in its array form: repeated argmin of the squared distances, sorted."""
        diff = pos - jnp.clip(pos, self.box_lo, self.box_hi)
        return jnp.sort(jnp.stack(self._k_smallest(jnp.sum(diff * diff, axis=-1))))

    def nearby(self, pos: jax.Array, reach: float) -> Arena:
        """The arena reduced to the boxes that can matter within `reach` (m) of `pos`.

        Exact, not approximate: when `reach <= cull_reach`, at most `cull_boxes` boxes
        lie within `reach` of any point, so the `cull_boxes` boxes nearest `pos` (kept in
        the arena's order, which the contact solver needs) include every box a ray of
        that reach or a contact can touch; the others cannot change a reading or a
        contact. Otherwise (or when culling would not drop a box) the arena itself.

        Args:
          pos: float32[2] a point (the robot's centre at the start of a tick).
          reach: static bound (m) on how far from `pos` anything in the tick can reach.
        """
        if not self.culls(reach):
            return self
        # One scalar gather a slot and coordinate: under vmap each is a contiguous [B]
        # vector that the physics and sensing kernels read directly. Measured on the
        # n = 100 tick (one core, 1000 robots; ns a robot-tick): 870-890 with
        # `nearby_plain`, 720-750 so; 1055 with one gather of the [k] indices (a
        # [B, k, 2] operand every consumer re-reads with a stride), 820 with one gather
        # of a corner pair a slot; a select chain over the boxes instead of a gather
        # made the physics alone 2.6x slower (XLA recomputes it in every consumer).
        idx = self._nearest_slots(pos)
        lo = jnp.stack([jnp.stack([self.box_lo[i, 0], self.box_lo[i, 1]]) for i in idx])
        hi = jnp.stack([jnp.stack([self.box_hi[i, 0], self.box_hi[i, 1]]) for i in idx])
        return Arena(lo, hi, self.circle_centre, self.circle_radius)

    def nearby_plain(self, pos: jax.Array, reach: float) -> Arena:
        """`nearby` on `nearest_plain` (the specification the kernel form is tested against)."""
        if not self.culls(reach):
            return self
        idx = self.nearest_plain(pos)
        return Arena(self.box_lo[idx], self.box_hi[idx], self.circle_centre, self.circle_radius)


#: Default culling reach (m): a foot-bot's body plus sensor range plus one tick's travel
#: (0.085 + 0.1 + 0.005 m), with 1 cm to spare.
DEFAULT_CULL_REACH = 0.2
#: Above this many boxes `make_arena` skips the culling count (its cost grows as nb^3).
MAX_CULL_BOXES = 256


def box_depth(lo: np.ndarray, hi: np.ndarray, reach: float) -> int:
    """The most boxes that one disk of radius `reach` can meet (an upper bound).

    Each box is grown by `reach` into a square-cornered box (which contains the disk's
    true reach region), and the deepest point of that arrangement is counted exactly:
    the intersection of a set of axis-aligned boxes is a box whose lower-left corner has
    the x of some box's left edge and the y of some box's bottom edge, so those nb^2
    candidate points suffice.
    """
    lo = np.asarray(lo, np.float64) - reach
    hi = np.asarray(hi, np.float64) + reach
    if len(lo) == 0:
        return 0
    px, py = np.meshgrid(lo[:, 0], lo[:, 1], indexing="ij")
    px, py = px.ravel()[:, None], py.ravel()[:, None]
    inside = (px >= lo[None, :, 0]) & (px <= hi[None, :, 0]) & (py >= lo[None, :, 1]) & (py <= hi[None, :, 1])
    return int(inside.sum(axis=1).max())


def _rows(name: str, rows, width: int, form: str) -> np.ndarray:
    """float64[m, width] from a sequence of rows (one row alone too), or a ValueError
    naming `name` and the row form."""
    a = np.asarray(rows, np.float64)
    if a.size == 0:
        return a.reshape(0, width)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name} has shape {np.shape(rows)}: give rows of {width} numbers {form}")
    return a


def make_arena(boxes=(), circles=(), cull_reach: float = DEFAULT_CULL_REACH) -> Arena:
    """Build an arena from Python data, validating it.

    Args:
      boxes: sequence of (cx, cy, size_x, size_y): box centre and full side lengths (m).
      circles: sequence of (cx, cy, radius) (m).
      cull_reach: radius (m) for the exact box culling of `Arena.nearby` (0: none). Arenas
        of more than `MAX_CULL_BOXES` boxes are not culled (`box_depth` is O(nb^3)).
    Raises:
      ValueError if a size or radius is not positive, naming the obstacle.
    """
    boxes = _rows("boxes", boxes, 4, "(cx, cy, size_x, size_y)")
    circles = _rows("circles", circles, 3, "(cx, cy, radius)")
    for kind, rows in (("box", boxes), ("circle", circles)):
        for i, row in enumerate(rows):
            if not np.isfinite(row).all():
                raise ValueError(f"{kind} {i}: {tuple(row.tolist())} must be finite numbers (metres)")
    for i, (cx, cy, sx, sy) in enumerate(boxes):
        if not (sx > 0 and sy > 0):
            raise ValueError(f"box {i}: size ({sx}, {sy}) must be positive in both axes (metres)")
    for i, (cx, cy, r) in enumerate(circles):
        if not r > 0:
            raise ValueError(f"circle {i}: radius {r} must be positive (metres)")
    if not (math.isfinite(float(cull_reach)) and float(cull_reach) >= 0):
        raise ValueError(f"cull_reach = {cull_reach!r}: must be a finite distance >= 0 (m; 0: no culling)")
    half = boxes[:, 2:] / 2
    lo = (boxes[:, :2] - half).astype(np.float32)
    hi = (boxes[:, :2] + half).astype(np.float32)
    depth = box_depth(lo, hi, cull_reach) if cull_reach > 0 and len(boxes) <= MAX_CULL_BOXES else 0
    return Arena(
        box_lo=jnp.asarray(lo),
        box_hi=jnp.asarray(hi),
        circle_centre=jnp.asarray(circles[:, :2], jnp.float32),
        circle_radius=jnp.asarray(circles[:, 2], jnp.float32),
        cull_reach=float(cull_reach) if depth else 0.0,
        cull_boxes=depth,
    )


def paper_arena(size: float = 3.0, wall: float = 0.1, central_box: float = 1.0,
                cull_reach: float = DEFAULT_CULL_REACH) -> Arena:
    """The paper's arena (MODEL.md): a `size` m square of walls `wall` m thick, centred
    on the borders (free space |x|, |y| < size/2 - wall/2), and a central square box.

    Walls in order: x = +size/2, x = -size/2, y = +size/2, y = -size/2; then the box.
    """
    if not (size > 0 and wall > 0 and central_box >= 0 and math.isfinite(size + wall + central_box)):
        raise ValueError(f"arena sizes must be positive: size={size}, wall={wall}, central_box={central_box}")
    if not (wall < size and central_box < size - wall):
        raise ValueError(f"size={size}, wall={wall}, central_box={central_box}: the walls (free space "
                         f"{size - wall:g} m across) and the central box leave no room; need wall < size and "
                         f"central_box < size - wall")
    h = size / 2
    boxes = [(h, 0, wall, size), (-h, 0, wall, size), (0, h, size, wall), (0, -h, size, wall)]
    if central_box > 0:
        boxes.append((0, 0, central_box, central_box))
    return make_arena(boxes=boxes, cull_reach=cull_reach)


def bounding_box(arena: Arena) -> tuple[jax.Array, jax.Array]:
    """(lo, hi), float32[2] each: the smallest axis-aligned rectangle holding every
    obstacle, boxes and circles (m), where random start poses are drawn (as
    `bnjax.config` checks them); the square |x|, |y| <= 1.5 for an arena without any.

    Inside the paper's walls (the circles lie within them, as the config requires) it is
    the walls' outer square, as it was before circles counted here."""
    los, his = [], []
    if arena.num_boxes:
        los.append(arena.box_lo.min(axis=0))
        his.append(arena.box_hi.max(axis=0))
    if arena.num_circles:
        r = arena.circle_radius[:, None]
        los.append((arena.circle_centre - r).min(axis=0))
        his.append((arena.circle_centre + r).max(axis=0))
    if not los:
        return jnp.full((2,), -1.5, jnp.float32), jnp.full((2,), 1.5, jnp.float32)
    return jnp.stack(los).min(axis=0), jnp.stack(his).max(axis=0)


def with_circles(arena: Arena, centres: jax.Array, radius) -> Arena:
    """Append circles (e.g. other robots) after the arena's own circles."""
    centres = jnp.asarray(centres, jnp.float32)
    if centres.shape[-1:] != (2,) or centres.ndim > 2:
        raise ValueError(f"centres has shape {centres.shape}: give [m, 2] circle centres (m)")
    centres = centres.reshape(-1, 2)
    if jnp.ndim(radius) > 1 or jnp.size(radius) not in (1, centres.shape[0]):
        raise ValueError(f"radius has shape {jnp.shape(radius)}: give one radius or {centres.shape[0]}")
    radius = jnp.broadcast_to(jnp.asarray(radius, jnp.float32), centres.shape[:1])
    if not isinstance(radius, jax.core.Tracer) and radius.size and not bool(jnp.all(radius > 0) & jnp.all(jnp.isfinite(radius))):
        raise ValueError(f"radius = {np.asarray(radius).tolist()}: every radius must be finite and > 0 (m)")
    return dataclasses.replace(
        arena,
        circle_centre=jnp.concatenate([arena.circle_centre, centres]),
        circle_radius=jnp.concatenate([arena.circle_radius, radius]),
    )
