"""ARGoS's own contact solver (option `physics = "dynamics2d"`, MODEL.md "The dynamics2d
solver itself" and "Several robots"): Chipmunk 6.0's sequential-impulse solver for M
foot-bots in one arena, batched JAX.

Per robot three bodies: the base (mass 1.6, moment 1.6 (2R)^2 / 2, a colliding circle of
radius R, friction 0.7), the gripper (mass 0.08, the same moment, a sensor circle of
radius 0.01 on the base's front rim that never collides) and the kinematic control body,
whose velocity is set at each tick start from the wheel command. Four joints per robot,
in this order: base-control pivot (|j| <= 15 N x dt), base-control gear (|j| <= 150 N m x
dt), base-gripper pivot (unbounded, error bias), base-gripper gear (|j| <= 150 N m x dt).
Contacts: a base against a box (Chipmunk's circle-to-polygon, face or vertex), against a
cylinder or against another base (circle-to-circle); restitution 0, friction the product
of the shapes' coefficients (0.7 x 0.1 with the arena, 0.7 x 0.7 between robots), no
position correction. Each substep: move bodies; find contacts (persistence of 3
substeps, warm start of the ones that touched in the previous substep); effective masses;
warm start, scaled by dt / dt_prev; `iterations` passes over contacts then joints.

Contact order (fixed; Chipmunk's own comes from its bounding-box tree, see MODEL.md):
for robot i = 0 .. M-1: its boxes in arena order, then its cylinders in arena order,
then its pairs (i, j) for j = i+1 .. M-1. Pair slots are numbered in that order too
(lexicographic (i, j), i < j), so a robot's slots are
  obstacle slots [i, 0 .. nb+nc-1], then pair slots of (i, i+1) .. (i, M-1).

No data-dependent shapes: every robot has one slot per box and cylinder of the arena
(`World`), of which a tick solves its `arena.cull_boxes` nearest boxes (exact culling,
`nearest_boxes`) and every cylinder; every pair has one slot. A slot that does not touch
carries zero effective mass, so its impulses are exactly zero. The sequential contact
pass is Python code on per-robot values with static indices up to `UNROLL_SLOTS` slots
(2.5x faster to run; the program grows with the slots), beyond that a `lax.scan` over
the slots in contact order with dynamic indices (the program's size does not grow with
M); the two compute the same numbers (tests/test_dynamics2d.py).

Numerics: float32, with
  - base positions and angles as compensated float32 pairs (hi, lo), as `bnjax.physics`;
    angles wrapped to (-pi, pi] at the end of every tick; dt as a compensated pair in
    the position updates;
  - linear velocities absolute (exact near rest: a stopped or pushed base has no
    round-off floor), turn rates relative to the control body's (the gear joint never
    nears its 150 N m bound, so the deviation stays tiny) with the control's turn per
    substep from double-precision constants; a new command re-bases the turn rates;
  - the gripper's position and angle relative to the base's;
  - contact geometry from differences of compensated coordinates.
Algebraically this is Chipmunk's update sequence; only the rounding differs.

Agreement with the float64 oracle `bnjax.reference_dynamics2d` (tests/test_dynamics2d.py;
scripts/check_dynamics2d.py prints these): one robot within 1e-7 m over 2000 ticks of
driving, turning, pressing and sliding against walls, corners and the central box (three
schedules: 3.7e-8, 4.0e-8, 8.6e-8 m); 2 and 4 robots within 6e-7 m over 2000 ticks of
schedules in which they meet, push and part but do not chase each other; 8 robots 4.1e-7
and 1.0e-6 m in two such schedules and 1.9e-5 m in a third. Past that the dynamics, not
the kernel, sets the limit: the oracle itself diverges as far (1.9e-5 m in that third
schedule; up to 0.14 m when robots chase each other) when its start positions move by
1e-7 m, the kernel's float32 error scale, for two reasons:
  - a contact that starts one substep earlier or later (its gap within round-off of zero
    at a substep) keeps one substep's normal approach more or less overlap for good, as
    nothing pushes bodies apart (up to 1 mm head-on; about 2e-5 m for a grazing slide);
  - two saturated drives pushing against each other (or a pusher and a pushed robot)
    balance at any velocity on the segment between their targets, a neutral mode of the
    solver set by the transient: round-off there persists as a velocity error (about
    1e-8 m/s in float32), so position errors grow with a push's length (about 1e-7 m per
    10 s of pushing), and jams of several robots against the box amplify them further.
Headings agree to about 1e-8 rad throughout (turning always runs at the commanded rate).

Kernels are for one arena (M robots); vmap outside for a batch of arenas.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from bnjax.arena import Arena
from bnjax.constants import FOOTBOT, FootBot
from bnjax.physics import renormalise, two_sum, wrap_angle


@dataclasses.dataclass(frozen=True)
class Dynamics2D:
    """Static constants of ARGoS's dynamics2d foot-bot model (hashable: a jit static).

    Attributes:
      base_mass: base body mass (kg); ARGoS's `1.6f`.
      gripper_mass_divisor: the gripper body's mass is base_mass / this (0.08 kg).
      gripper_radius: radius of the gripper's sensor circle (m); ARGoS's `0.01f`.
      robot_friction: friction coefficient u of a base shape.
      box_friction: u of a static box or cylinder (contact friction = product of u's).
      max_force: the drive's force bound (N): |pivot impulse| <= max_force x dt.
      max_torque: the drive's and the gripper gear's torque bound (N m).
      iterations: solver passes per substep (ARGoS: the engine's `iterations`, 10).
      persistence: substeps a contact's impulses are remembered (Chipmunk: 3).
      error_bias: Chipmunk's default joint error bias pow(1 - 0.1f, 60): the base-gripper
        pivot's position correction is -(1 - error_bias^dt) / dt x offset.
    """

    base_mass: float = float(np.float32(1.6))
    gripper_mass_divisor: float = 20.0
    gripper_radius: float = float(np.float32(0.01))
    robot_friction: float = 0.7
    box_friction: float = 0.1
    max_force: float = 15.0
    max_torque: float = 150.0
    iterations: int = 10
    persistence: int = 3
    error_bias: float = float(np.float32(0.9)) ** 60


DYNAMICS2D = Dynamics2D()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class World:
    """M foot-bots on the dynamics2d solver (a pytree; vmap over a leading batch axis).

    Attributes:
      pos, pos_lo: float32[M, 2] base centres (m), a compensated pair (pos + pos_lo).
      angle, angle_lo: float32[M] base angles (rad) in (-pi, pi], compensated likewise.
      control: float32[M, 3] the control body's velocity (vx, vy m/s; omega rad/s), set at
        the start of the last tick.
      vel: float32[M, 3] base velocity (vx, vy; m/s) and turn rate minus the control
        body's (rad/s); `velocities` gives the turn rate itself.
      grip_offset: float32[M, 3] gripper position (m) and angle (rad) minus the base's.
      grip_vel: float32[M, 3] gripper velocity and turn rate, held like `vel`.
      joint_j: float32[M, 6] accumulated joint impulses, in joint order: base-control pivot
        (x, y; N s), base-control gear (N m s), base-gripper pivot (x, y), base-gripper gear.
      obstacle_j: float32[M, K, 2] accumulated contact impulses (jn, jt; N s) of each
        robot's K = boxes + cylinders obstacle slots (zero once forgotten).
      obstacle_age: int32[M, K] substeps since the slot last touched (0: in the last
        substep), saturating at `persistence` (forgotten; also the initial value).
      pair_j: float32[P, 2], pair_age: int32[P] the same for the P = M (M-1) / 2 robot
        pairs (i, j), i < j, in lexicographic order.
      dt_prev: float32[] the previous substep's length (s); 0 before the first.
    """

    pos: jax.Array
    pos_lo: jax.Array
    angle: jax.Array
    angle_lo: jax.Array
    control: jax.Array
    vel: jax.Array
    grip_offset: jax.Array
    grip_vel: jax.Array
    joint_j: jax.Array
    obstacle_j: jax.Array
    obstacle_age: jax.Array
    pair_j: jax.Array
    pair_age: jax.Array
    dt_prev: jax.Array


def pairs(m: int) -> list[tuple[int, int]]:
    """The robot pairs (i, j), i < j, in slot order (lexicographic)."""
    return [(i, j) for i in range(m) for j in range(i + 1, m)]


def init(poses, arena: Arena | int, solver: Dynamics2D = DYNAMICS2D) -> World:
    """A world at rest: every body still, no contact remembered, no previous substep.

    Args:
      poses: float[M, 3] start poses (x, y, heading) (m, rad). Python or NumPy numbers are
        split exactly into float32 (hi, lo) pairs, headings wrapped to (-pi, pi]; JAX
        arrays are taken as float32 (lo 0), headings as given.
      arena: the arena, or K, its boxes plus cylinders (`arena.num_boxes +
        arena.num_circles`): one contact slot per robot and obstacle.
    """
    num_obstacles = arena.num_boxes + arena.num_circles if isinstance(arena, Arena) else arena
    if isinstance(num_obstacles, bool) or not isinstance(num_obstacles, (int, np.integer)) or num_obstacles < 0:
        raise ValueError(f"arena = {arena!r}: give the Arena or its number of boxes plus cylinders (an integer >= 0)")
    if np.shape(poses)[-1:] != (3,) or np.ndim(poses) > 2:
        raise ValueError(f"poses has shape {np.shape(poses)}: give [M, 3] poses (x, y, heading) (m, rad)")
    if isinstance(poses, jax.Array):
        hi = jnp.asarray(poses, jnp.float32).reshape(-1, 3)
        lo = jnp.zeros_like(hi)
    else:
        p64 = np.asarray(poses, np.float64).reshape(-1, 3)
        h = np.array([math.remainder(a, 2 * math.pi) for a in p64[:, 2]])
        h = np.where(h <= -math.pi, h + 2 * math.pi, h)
        p64 = np.concatenate([p64[:, :2], h[:, None]], axis=1)
        hi32 = p64.astype(np.float32)
        hi, lo = jnp.asarray(hi32), jnp.asarray((p64 - hi32).astype(np.float32))
    m = hi.shape[0]
    p = m * (m - 1) // 2
    z = lambda *s: jnp.zeros(s, jnp.float32)
    return World(
        pos=hi[:, :2], pos_lo=lo[:, :2], angle=hi[:, 2], angle_lo=lo[:, 2],
        control=z(m, 3), vel=z(m, 3), grip_offset=z(m, 3), grip_vel=z(m, 3), joint_j=z(m, 6),
        obstacle_j=z(m, num_obstacles, 2),
        obstacle_age=jnp.full((m, num_obstacles), solver.persistence, jnp.int32),
        pair_j=z(p, 2), pair_age=jnp.full((p,), solver.persistence, jnp.int32),
        dt_prev=jnp.float32(0.0),
    )


# --------------------------------------------------------------------------- accessors
def poses(world: World) -> jax.Array:
    """float32[M, 3] base poses (x, y, heading in (-pi, pi]) (m, rad)."""
    return jnp.concatenate([world.pos + world.pos_lo, (world.angle + world.angle_lo)[:, None]], axis=1)


def velocities(world: World) -> jax.Array:
    """float32[M, 3] base velocities (vx, vy m/s; omega rad/s)."""
    return world.vel.at[:, 2].add(world.control[:, 2])


def ray_circles(world: World, bot: FootBot = FOOTBOT, solver: Dynamics2D = DYNAMICS2D):
    """The two circles of each robot that other robots' rays see (MODEL.md, "Several
    robots"): its base and its gripper's sensor circle.

    Returns:
      centres float32[M, 2, 2]: per robot (base, gripper) centre (x, y) (m); the gripper
        circle sits at the gripper body's position + R (cos a, sin a), a its angle (the
        base's pose up to the solver's round-off);
      radii float32[2]: (R, gripper_radius) (m).
    """
    base = world.pos
    gpos = world.pos + world.grip_offset[:, :2]
    ga = world.angle + world.grip_offset[:, 2]
    grip = gpos + jnp.float32(bot.radius) * jnp.stack([jnp.cos(ga), jnp.sin(ga)], axis=1)
    radii = jnp.asarray([bot.radius, solver.gripper_radius], jnp.float32)
    return jnp.stack([base, grip], axis=1), radii


# --------------------------------------------------------------------------- constants
def _split(x: float) -> tuple[float, float]:
    hi = float(np.float32(x))
    return hi, float(np.float32(x - hi))


@dataclasses.dataclass(frozen=True)
class _Consts:
    """Every number the kernel needs, computed in double from ARGoS's definitions."""

    r: float
    dt: float
    dt_lo: float  # dt - float32(dt)
    m_inv: float  # base
    gm_inv: float  # gripper
    i_inv: float  # both
    k_drive: float  # base-control pivot mass (k_tensor inverse, r = 0)
    k_grip: float  # base-gripper pivot mass
    i_drive: float  # base-control gear iSum
    i_grip: float  # base-gripper gear iSum
    j_drive: float  # max_force dt
    j_turn: float  # max_torque dt
    grip_bias: float  # -(1 - error_bias^dt) / dt
    u_box: float
    u_pair: float
    speed: float
    axle: float
    wdt: tuple[float, float]  # wheel_speed / axle x dt (hi, lo): one ON wheel's turn step


def _consts(bot: FootBot, sol: Dynamics2D) -> _Consts:
    r = float(np.float32(bot.radius))  # ARGoS: 0.085036758f
    axle = float(np.float32(bot.axle))  # 0.14f
    dt = bot.dt / bot.substeps
    m = sol.base_mass
    moment = m * (0.5 * (2 * r) ** 2)  # cpMomentForCircle(m, 0, R + R, 0)
    m_inv, gm_inv, i_inv = 1.0 / m, sol.gripper_mass_divisor / m, 1.0 / moment
    return _Consts(
        r=r, dt=dt, dt_lo=_split(dt)[1], m_inv=m_inv, gm_inv=gm_inv, i_inv=i_inv,
        k_drive=1.0 / m_inv, k_grip=1.0 / (m_inv + gm_inv), i_drive=moment, i_grip=1.0 / (2 * i_inv),
        j_drive=sol.max_force * dt, j_turn=sol.max_torque * dt,
        grip_bias=-(1.0 - sol.error_bias**dt) / dt,
        u_box=sol.robot_friction * sol.box_friction, u_pair=sol.robot_friction**2,
        speed=bot.wheel_speed, axle=axle,
        wdt=_split(bot.wheel_speed / axle * dt),
    )


# --------------------------------------------------------------------------- geometry
def _box_contact(x, y, x_lo, y_lo, lox, loy, hix, hiy, r):
    """Chipmunk's circle2poly for a base (centre (x + x_lo, y + y_lo), radius r) and the
    box [lo, hi] (vertices (lo.x, lo.y), (lo.x, hi.y), (hi.x, hi.y), (hi.x, lo.y); axis i
    is the outward normal of the edge from vertex i to i + 1: -x, +y, +x, -y).

    Returns (touching, nx, ny, r1x, r1y): the normal from the base into the box and the
    contact point relative to the base's centre."""
    # signed face distances minus r, n . c - d - r, from exact differences
    d = [((lox - x) - r) - x_lo, ((y - hiy) - r) + y_lo, ((x - hix) - r) + x_lo, ((loy - y) - r) - y_lo]
    mini, mn = jnp.int32(0), d[0]
    for i in range(1, 4):  # the first axis of least penetration (strict >, as Chipmunk)
        mini = jnp.where(d[i] > mn, i, mini)
        mn = jnp.maximum(mn, d[i])
    faces = (d[0] <= 0) & (d[1] <= 0) & (d[2] <= 0) & (d[3] <= 0)
    # c minus each vertex, exactly
    ex0, ex1 = (x - lox) + x_lo, (x - hix) + x_lo
    ey0, ey1 = (y - loy) + y_lo, (y - hiy) + y_lo
    # per axis: (nx, ny), vertex a = i, vertex b = i + 1 (as c - vertex)
    axes = [((-1.0, 0.0), (ex0, ey0), (ex0, ey1)),
            ((0.0, 1.0), (ex0, ey1), (ex1, ey1)),
            ((1.0, 0.0), (ex1, ey1), (ex1, ey0)),
            ((0.0, -1.0), (ex1, ey0), (ex0, ey0))]

    def pick(values):
        out = values[0]
        for i in range(1, 4):
            out = jnp.where(mini == i, values[i], out)
        return out

    nx = pick([jnp.float32(a[0][0]) for a in axes])
    ny = pick([jnp.float32(a[0][1]) for a in axes])
    ax, ay = pick([a[1][0] for a in axes]), pick([a[1][1] for a in axes])
    bx, by = pick([a[2][0] for a in axes]), pick([a[2][1] for a in axes])
    # cross(n, c) < cross(n, v)  <=>  cross(n, c - v) < 0
    use_b = nx * by - ny * bx < 0
    face = ~use_b & (nx * ay - ny * ax < 0)
    # vertex contact: circle2circleQuery(c, v, r, 0), delta = v - c
    dx = -jnp.where(use_b, bx, ax)
    dy = -jnp.where(use_b, by, ay)
    distsq = dx * dx + dy * dy
    vert_hit = distsq < r * r
    dist = jnp.sqrt(distsq)
    safe = jnp.where(dist > 0, dist, 1.0)
    inv = 1.0 / safe
    s = 0.5 + (r - 0.5 * r) / safe
    vnx = jnp.where(dist > 0, dx * inv, 1.0)
    vny = jnp.where(dist > 0, dy * inv, 0.0)
    # face contact: normal -n, point c - n (r + min / 2)
    lever = r + mn / 2.0
    touching = faces & (face | vert_hit)
    out_nx = jnp.where(face, -nx, vnx)
    out_ny = jnp.where(face, -ny, vny)
    r1x = jnp.where(face, -nx * lever, dx * s)
    r1y = jnp.where(face, -ny * lever, dy * s)
    return touching, out_nx, out_ny, r1x, r1y


def _circle_contact(dx, dy, r1, r2):
    """Chipmunk's circle2circleQuery with delta = c2 - c1: (touching, nx, ny, r1x, r1y)
    with the normal from 1 to 2 and the contact point relative to c1."""
    mindist = r1 + r2
    distsq = dx * dx + dy * dy
    touching = distsq < mindist * mindist
    dist = jnp.sqrt(distsq)
    safe = jnp.where(dist > 0, dist, jnp.inf)
    s = 0.5 + (r1 - 0.5 * mindist) / safe
    inv = 1.0 / jnp.where(dist > 0, dist, 1.0)
    nx = jnp.where(dist > 0, dx * inv, 1.0)
    ny = jnp.where(dist > 0, dy * inv, 0.0)
    return touching, nx, ny, dx * s, dy * s


# --------------------------------------------------------------------------- slots
#: Up to this many contact slots (M k + M (M - 1) / 2 with k solved obstacles a robot:
#: 44 for 8 robots in the paper arena), the contact pass is Python code with static
#: indices; above it a `lax.scan` over the slots. Measured on 2 CPU cores, vmapped:
#: 1 robot 5.2 vs 13.3 us a robot-tick, 8 robots 13 vs 30; compile 13 s vs 4 s at 8 robots.
UNROLL_SLOTS = 64


def contact_order(m: int, k: int) -> np.ndarray:
    """int[S] the contact order as indices into the slots [obstacle slots of robot 0 ..
    M-1 (k each, row-major), then the P pair slots]: robot i's k obstacle slots, then its
    pairs (i, j > i), for i = 0 .. M-1. S = m k + m (m - 1) / 2."""
    order, p = [], m * k
    for i in range(m):
        order += [i * k + q for q in range(k)]
        for j in range(i + 1, m):
            order.append(p)
            p += 1
    return np.asarray(order, np.int32)


def tick_reach(bot: FootBot = FOOTBOT) -> float:
    """How far (m) from its centre at a tick's start a base touches anything during the
    tick: its radius plus a tick at the fastest surface speed of a driven foot-bot (wheel
    speed plus turn rate x radius, 0.11 m/s), the fastest a drive moves or drags a base
    (pushes move slower). Culling with `arena.cull_reach` = 0.2 m stays exact while no
    base moves more than 0.2 - R = 0.115 m in a tick, ten times this."""
    return bot.radius + bot.dt * (bot.wheel_speed + 2 * bot.wheel_speed / bot.axle * bot.radius)


def nearest_boxes(pos: jax.Array, arena: Arena, reach: float) -> jax.Array | None:
    """int32[M, k] per robot the indices (ascending: arena order) of the k =
    `arena.cull_boxes` boxes nearest its centre, which hold every box within `reach` when
    `reach <= arena.cull_reach` (exact culling, as `Arena.nearby`); None when the arena
    has no culling data, culling would keep every box, or `reach` is too long."""
    if not arena.culls(reach):
        return None
    return jax.vmap(arena.nearest)(pos)


# --------------------------------------------------------------------------- the tick
def tick(world: World, wheels: jax.Array, arena: Arena, bot: FootBot = FOOTBOT,
         solver: Dynamics2D = DYNAMICS2D, cull: bool = True) -> World:
    """One control tick (bot.dt = 0.1 s): set every control body from its wheels and the
    base heading at the tick start, then `bot.substeps` solver substeps of bot.dt /
    bot.substeps.

    Args:
      world: M robots (see `World`); one obstacle slot per arena box and cylinder.
      wheels: uint8[M, 2] ON bits (left, right) of each robot's command; int8 with -1
        (a wheel driven backwards at the wheel speed) is accepted too.
      arena: the static obstacles (boxes, then cylinders: the contact order).
      cull (static): solve only each robot's `arena.cull_boxes` nearest boxes (exact, see
        `nearest_boxes` and `tick_reach`; the same numbers as without, tested).
    Returns:
      the world after the tick; angles wrapped to (-pi, pi].
    """
    c = _consts(bot, solver)
    m = world.angle.shape[0]
    nb, nc = arena.num_boxes, arena.num_circles
    if world.obstacle_age.shape[-1] != nb + nc:
        raise ValueError(f"world has {world.obstacle_age.shape[-1]} obstacle slots per robot; the arena has "
                         f"{nb} boxes + {nc} cylinders")
    f32 = jnp.float32
    dt, dt_lo = f32(c.dt), f32(c.dt_lo)
    pad = lambda v: jnp.concatenate([v, jnp.zeros((1,) + v.shape[1:], v.dtype)])  # + the static body's row

    # ---- the control bodies (ARGoS UpdateFromEntityStatus), from the tick-start heading
    h, h_lo = world.angle, world.angle_lo
    cos_h = jnp.cos(h) - jnp.sin(h) * h_lo  # cos(h + h_lo) to first order in h_lo
    sin_h = jnp.sin(h) + jnp.cos(h) * h_lo
    on = wheels.astype(f32)
    fwd = on[:, 0] + on[:, 1]  # forward speed fwd x wheel_speed / 2
    turn = on[:, 1] - on[:, 0]  # turn rate turn x wheel_speed / axle
    v = fwd * f32(c.speed / 2)
    control = jnp.stack([v * cos_h, v * sin_h, turn * f32(c.speed / c.axle)], axis=1)
    step_a, step_a_lo = turn * f32(c.wdt[0]), turn * f32(c.wdt[1])  # the control's turn in a substep
    cv = pad(control)  # [M + 1, 3]; the static body's row is 0
    # turn rates are held relative to the control's: re-base them on the new one
    respin = world.control[:, 2] - control[:, 2]
    spin = jnp.concatenate([jnp.zeros((m, 2), f32), respin[:, None]], axis=1)

    # ---- obstacle slots: each robot's (culled) boxes in arena order, then the cylinders
    sel = nearest_boxes(world.pos, arena, tick_reach(bot)) if cull else None
    if sel is None:
        box_lo = jnp.broadcast_to(arena.box_lo[None], (m, nb, 2))
        box_hi = jnp.broadcast_to(arena.box_hi[None], (m, nb, 2))
        ob_j, ob_age = world.obstacle_j, world.obstacle_age
    else:
        box_lo, box_hi = arena.box_lo[sel], arena.box_hi[sel]
        keep = jnp.concatenate([sel, nb + jnp.broadcast_to(jnp.arange(nc, dtype=jnp.int32), (m, nc))], axis=1)
        ob_j = jnp.take_along_axis(world.obstacle_j, keep[:, :, None], axis=1)
        ob_age = jnp.take_along_axis(world.obstacle_age, keep, axis=1)
    k_ob = box_lo.shape[1] + nc
    pa = np.asarray([p[0] for p in pairs(m)], np.int32)
    pb = np.asarray([p[1] for p in pairs(m)], np.int32)
    order = contact_order(m, k_ob)
    inverse = np.argsort(order)
    slot_a = np.concatenate([np.repeat(np.arange(m), k_ob), pa])[order].astype(np.int32)
    slot_b = np.concatenate([np.full(m * k_ob, m), pb])[order].astype(np.int32)  # m: the static body

    def contacts(x, y, x_lo, y_lo):
        """Every slot's (touching, nx, ny, r1x, r1y): obstacles [M, k_ob], pairs [P]."""
        xs, ys, xls, yls = x[:, None], y[:, None], x_lo[:, None], y_lo[:, None]
        hb = _box_contact(xs, ys, xls, yls, box_lo[..., 0], box_lo[..., 1], box_hi[..., 0], box_hi[..., 1], f32(c.r))
        hc = _circle_contact((arena.circle_centre[None, :, 0] - xs) - xls, (arena.circle_centre[None, :, 1] - ys) - yls,
                             f32(c.r), arena.circle_radius[None])
        ob = [jnp.concatenate([u, w], axis=1) for u, w in zip(hb, hc)]
        dx = (x[pb] - x[pa]) + (x_lo[pb] - x_lo[pa])
        dy = (y[pb] - y[pa]) + (y_lo[pb] - y_lo[pa])
        return ob, list(_circle_contact(dx, dy, f32(c.r), f32(c.r)))

    def masses(touching, nx, ny, r1x, r1y, both):
        """cpArbiterPreStep's normal and tangent masses; zero where not touching."""
        rcn, rct = r1x * ny - r1y * nx, r1x * nx + r1y * ny  # r1 x n, r1 x perp(n)
        kn = c.m_inv + c.i_inv * rcn * rcn
        kt = c.m_inv + c.i_inv * rct * rct
        if both:  # a robot pair: r2 = -r1, the same mass
            kn, kt = kn + kn, kt + kt
        return jnp.where(touching, 1.0 / kn, 0.0), jnp.where(touching, 1.0 / kt, 0.0)

    def substep(s, _):
        # 1. move every body: position, then angle (turn: the control's + the deviation)
        x, x_lo = two_sum(s["x"], s["x_lo"], s["v"][:m, 0] * dt + s["v"][:m, 0] * dt_lo)
        y, y_lo = two_sum(s["y"], s["y_lo"], s["v"][:m, 1] * dt + s["v"][:m, 1] * dt_lo)
        a, a_lo = two_sum(s["a"], s["a_lo"], step_a + s["v"][:m, 2] * dt)
        a_lo = a_lo + step_a_lo
        grip = s["grip"] + (s["gv"] - s["v"]) * dt  # [M + 1, 3] relative to the base

        # 2. contacts in contact order, with persistence; 3. their effective masses
        (ob_t, *ob_geo), (pr_t, *pr_geo) = contacts(x, y, x_lo, y_lo)
        ob_nm, ob_tm = masses(ob_t, *ob_geo, both=False)
        pr_nm, pr_tm = masses(pr_t, *pr_geo, both=True)
        flat = lambda ob, pr: jnp.concatenate([ob.reshape(-1), pr])[order]
        touching = flat(ob_t, pr_t)
        slot = dict(
            a=slot_a, b=slot_b,
            nx=flat(ob_geo[0], pr_geo[0]), ny=flat(ob_geo[1], pr_geo[1]),
            r1x=flat(ob_geo[2], pr_geo[2]), r1y=flat(ob_geo[3], pr_geo[3]),
            n_mass=flat(ob_nm, pr_nm), t_mass=flat(ob_tm, pr_tm),
            u=flat(jnp.full(ob_t.shape, c.u_box, f32), jnp.full(pr_t.shape, c.u_pair, f32)),
        )
        jn = jnp.where(touching, flat(s["ob_jn"], s["pr_jn"]), 0.0)  # kept impulses (0 once forgotten)
        jt = jnp.where(touching, flat(s["ob_jt"], s["pr_jt"]), 0.0)

        # 4-5. warm start (contacts that touched in the previous substep, then the joints),
        # then the iterations (every contact in contact order, then every joint in order)
        dt_coef = jnp.where(s["dt_prev"] == 0, 0.0, dt / jnp.where(s["dt_prev"] == 0, 1.0, s["dt_prev"]))
        slot["w"] = jnp.where(touching & (flat(s["ob_age"], s["pr_age"]) == 0), dt_coef, 0.0)
        bias = (grip[:, 0] * f32(c.grip_bias), grip[:, 1] * f32(c.grip_bias))  # base-gripper pivot
        vel, joints, jn, jt = _solve(s["v"], s["gv"], s["j"], slot, jn, jt, cv, bias, dt_coef, c, solver.iterations,
                                     static=len(order) <= UNROLL_SLOTS)

        # record: velocities, joint impulses, contact persistence (Chipmunk's arbiter filter)
        out = dict(x=x, y=y, x_lo=x_lo, y_lo=y_lo, a=a, a_lo=a_lo, grip=grip, v=jnp.stack(vel[:3], axis=1),
                   gv=jnp.stack(vel[3:], axis=1), j=jnp.stack(joints, axis=1), dt_prev=dt)
        jn, jt = jn[inverse], jt[inverse]  # back to [obstacle slots, pair slots]
        for kind, t, jn_k, jt_k in (("ob", ob_t, jn[: m * k_ob].reshape(m, k_ob), jt[: m * k_ob].reshape(m, k_ob)),
                                    ("pr", pr_t, jn[m * k_ob:], jt[m * k_ob:])):
            age = jnp.where(t, 0, jnp.minimum(s[kind + "_age"] + 1, solver.persistence))
            kept = age < solver.persistence
            out[kind + "_jn"] = jnp.where(t, jn_k, jnp.where(kept, s[kind + "_jn"], 0.0))
            out[kind + "_jt"] = jnp.where(t, jt_k, jnp.where(kept, s[kind + "_jt"], 0.0))
            out[kind + "_age"] = age
        return out, None

    carry = dict(
        x=world.pos[:, 0], y=world.pos[:, 1], x_lo=world.pos_lo[:, 0], y_lo=world.pos_lo[:, 1],
        a=h, a_lo=h_lo, grip=pad(world.grip_offset), v=pad(world.vel + spin), gv=pad(world.grip_vel + spin),
        j=pad(world.joint_j), dt_prev=world.dt_prev,
        ob_jn=ob_j[..., 0], ob_jt=ob_j[..., 1], ob_age=ob_age,
        pr_jn=world.pair_j[:, 0], pr_jt=world.pair_j[:, 1], pr_age=world.pair_age,
    )
    s, _ = jax.lax.scan(substep, carry, None, length=bot.substeps)

    x, x_lo = renormalise(s["x"], s["x_lo"])
    y, y_lo = renormalise(s["y"], s["y_lo"])
    a, a_lo = wrap_angle(*renormalise(s["a"], s["a_lo"]))
    ob_j = jnp.stack([s["ob_jn"], s["ob_jt"]], axis=-1)
    ob_age = s["ob_age"]
    if sel is not None:  # the boxes left out were not touched for a whole tick: forgotten
        rows = jnp.arange(m)[:, None]
        ob_j = jnp.zeros_like(world.obstacle_j).at[rows, keep].set(ob_j)
        ob_age = jnp.full_like(world.obstacle_age, solver.persistence).at[rows, keep].set(ob_age)
    return World(
        pos=jnp.stack([x, y], axis=1), pos_lo=jnp.stack([x_lo, y_lo], axis=1), angle=a, angle_lo=a_lo,
        control=control, vel=s["v"][:m], grip_offset=s["grip"][:m], grip_vel=s["gv"][:m], joint_j=s["j"][:m],
        obstacle_j=ob_j, obstacle_age=ob_age,
        pair_j=jnp.stack([s["pr_jn"], s["pr_jt"]], axis=-1), pair_age=s["pr_age"], dt_prev=s["dt_prev"],
    )


def _solve(v, gv, j, slot, jn, jt, cv, bias, dt_coef, c, iterations, static):
    """Steps 4-5 of a substep: warm start, then `iterations` solver passes.

    Args:
      v, gv: float32[M + 1, 3] base and gripper (vx, vy, turn rate minus the control's);
        row M is the static body (arena), always at rest.
      j: float32[M + 1, 6] accumulated joint impulses (`World.joint_j`'s order).
      slot: the contact slots in contact order, each field [S]: bodies a, b (NumPy ints;
        b = M for the arena), normal nx, ny, offset r1x, r1y, n_mass, t_mass, friction u,
        warm-start factor w (dt / dt_prev where the slot touched in the previous substep).
      jn, jt: float32[S] the slots' starting accumulated impulses.
      cv: float32[M + 1, 3] control velocities; bias: the base-gripper pivot's bias (x, y).
      static (Python bool): run the contact pass as Python code on per-robot values with
        static indices (fast; the program grows with the slots) instead of a `lax.scan`
        over the slots with dynamic indices into the [M + 1] rows. The same arithmetic in
        the same order either way, so the same numbers.
    Returns:
      (vel: 6 arrays [M + 1] (base vx, vy, spin, gripper vx, vy, spin), joints: 6 arrays
      [M + 1], jn, jt: float32[S]).
    """
    m = v.shape[0] - 1
    vel = tuple(v[:, k] for k in range(3)) + tuple(gv[:, k] for k in range(3))
    joints = tuple(j[:, k] for k in range(6))
    if not static:
        m_inv = jnp.asarray([c.m_inv] * m + [0.0], jnp.float32)
        i_inv = jnp.asarray([c.i_inv] * m + [0.0], jnp.float32)
        ops = (_at, _add, m_inv, i_inv, cv[:, 2])

        def warm(base, q):
            jx = (q["nx"] * q["jn"] - q["ny"] * q["jt"]) * q["w"]
            jy = (q["nx"] * q["jt"] + q["ny"] * q["jn"]) * q["w"]
            return _apply(base, q, jx, jy, ops), None

        base, _ = jax.lax.scan(warm, vel[:3], dict(slot, jn=jn, jt=jt))
        vel = _warm_joints(base + vel[3:], tuple(x * dt_coef for x in joints), c)

        def iteration(_, it):
            vel, joints, jn, jt = it
            base, (jn, jt) = jax.lax.scan(lambda b, q: _solve_contact(b, q, ops), vel[:3], dict(slot, jn=jn, jt=jt))
            vel, joints = _solve_joints(base + vel[3:], joints, (cv[:, 0], cv[:, 1]), bias, c)
            return vel, joints, jn, jt

        return jax.lax.fori_loop(0, iterations, iteration, (vel, joints, jn, jt))

    # static: Python lists of per-robot values; the arena is b = None
    rows = lambda a: [a[i] for i in range(m)]
    stack = lambda lists: tuple(jnp.concatenate([jnp.stack(x), jnp.zeros((1,), jnp.float32)]) for x in lists)
    ops = (_item, _add_item, [c.m_inv] * m, [c.i_inv] * m, rows(cv[:, 2]))
    fields = ("nx", "ny", "r1x", "r1y", "n_mass", "t_mass", "u", "w")
    qs = [dict({k: slot[k][q] for k in fields}, a=int(slot["a"][q]), b=None if slot["b"][q] == m else int(slot["b"][q]))
          for q in range(len(slot["a"]))]
    jn, jt = [jn[q] for q in range(len(qs))], [jt[q] for q in range(len(qs))]
    vel = tuple(rows(x) for x in vel)
    joints = tuple(rows(x) for x in joints)
    base = vel[:3]
    for q, jn_q, jt_q in zip(qs, jn, jt):
        jx = (q["nx"] * jn_q - q["ny"] * jt_q) * q["w"]
        jy = (q["nx"] * jt_q + q["ny"] * jn_q) * q["w"]
        base = _apply(base, q, jx, jy, ops)
    vel = _per_robot(lambda v, jj: _warm_joints(v, tuple(x * dt_coef for x in jj), c), base + vel[3:], joints)
    cvr, br = (rows(cv[:, 0]), rows(cv[:, 1])), (rows(bias[0]), rows(bias[1]))

    def iteration(_, it):
        vel, joints, jn, jt = it
        base, jn, jt = vel[:3], list(jn), list(jt)
        for k, q in enumerate(qs):
            base, (jn[k], jt[k]) = _solve_contact(base, dict(q, jn=jn[k], jt=jt[k]), ops)
        out = [_solve_joints(tuple(x[i] for x in base + vel[3:]), tuple(x[i] for x in joints),
                             (cvr[0][i], cvr[1][i]), (br[0][i], br[1][i]), c) for i in range(m)]
        vel = tuple([o[0][k] for o in out] for k in range(6))
        joints = tuple([o[1][k] for o in out] for k in range(6))
        return vel, joints, jn, jt

    vel, joints, jn, jt = jax.lax.fori_loop(0, iterations, iteration, (vel, joints, jn, jt))
    as_slots = lambda x: jnp.stack(x) if x else jnp.zeros((0,), jnp.float32)
    return stack(vel), stack(joints), as_slots(jn), as_slots(jt)


def _per_robot(fn, vel, joints):
    """fn(vel of one robot, joints of one robot) -> vel, for every robot (static lists)."""
    m = len(vel[0])
    out = [fn(tuple(x[i] for x in vel), tuple(x[i] for x in joints)) for i in range(m)]
    return tuple([o[k] for o in out] for k in range(6))


def _item(v, i):
    """v[i] for a static index (the static path's `_at`)."""
    return v[i]


def _add_item(v, i, dv):
    """v with dv added at the static index i (the static path's `_add`)."""
    v = list(v)
    v[i] = v[i] + dv
    return v


def _at(v, i):
    """v[i] for a traced scalar index i (a dynamic slice)."""
    return jax.lax.dynamic_index_in_dim(v, i, keepdims=False)


def _add(v, i, dv):
    """v with dv added at index i (an in-place dynamic update)."""
    return jax.lax.dynamic_update_index_in_dim(v, _at(v, i) + dv, i, 0)


def _apply(vel, q, jx, jy, ops):
    """apply_impulses: -j on body a at r1, +j on body b at r2 = -r1 (b: the arena's static
    body, with zero inverse mass and moment, or None, the same: nothing to update).

    vel: (vx, vy, spin) of every base; q: the slot (a, b, r1); j (N s); ops: (get, add,
    m_inv, i_inv, control turn rates) for `vel`'s representation. Returns the new vel."""
    get, add, m_inv, i_inv, _ = ops
    vx, vy, vw = vel
    a, b, r1x, r1y = q["a"], q["b"], q["r1x"], q["r1y"]
    ma, ia = get(m_inv, a), get(i_inv, a)
    vx, vy = add(vx, a, -jx * ma), add(vy, a, -jy * ma)
    vw = add(vw, a, ia * (r1x * -jy - r1y * -jx))
    if b is not None:
        mb, ib = get(m_inv, b), get(i_inv, b)
        vx, vy = add(vx, b, jx * mb), add(vy, b, jy * mb)
        vw = add(vw, b, ib * (-r1x * jy + r1y * jx))
    return vx, vy, vw


def _solve_contact(vel, q, ops):
    """cpArbiterApplyImpulse for one contact slot (no bias, restitution 0).

    vel: (vx, vy, spin) of every base; q: the slot (bodies a, b; normal n, offset r1,
    masses, friction u, accumulated jn, jt); ops: see `_apply`. Returns (vel, (jn, jt))."""
    get, _, _, _, cw = ops
    vx, vy, vw = vel
    a, b, nx, ny, r1x, r1y = q["a"], q["b"], q["nx"], q["ny"], q["r1x"], q["r1y"]
    w_a = get(cw, a) + get(vw, a)
    v1x = get(vx, a) - r1y * w_a  # v_a + perp(r1) w_a
    v1y = get(vy, a) + r1x * w_a
    if b is None:  # the arena, at rest
        vrx, vry = -v1x, -v1y
    else:
        w_b = get(cw, b) + get(vw, b)
        v2x = get(vx, b) + r1y * w_b  # v_b + perp(r2) w_b, r2 = -r1
        v2y = get(vy, b) - r1x * w_b
        vrx, vry = v2x - v1x, v2y - v1y
    vrn = vrx * nx + vry * ny
    jn_new = jnp.maximum(q["jn"] + -vrn * q["n_mass"], 0.0)
    jn = jn_new - q["jn"]
    vrt = vrx * -ny + vry * nx
    jt_max = q["u"] * jn_new
    jt_new = jnp.clip(q["jt"] + -vrt * q["t_mass"], -jt_max, jt_max)
    jt = jt_new - q["jt"]
    return _apply(vel, q, nx * jn - ny * jt, nx * jt + ny * jn, ops), (jn_new, jt_new)


def _warm_joints(vel, j, c):
    """Every joint's applyCachedImpulse (j already scaled by dt / dt_prev), in order,
    elementwise (one robot's values, or every robot's).
    vel: (vx, vy, spin, gripper vx, vy, spin); j: the 6 accumulated impulses."""
    vx, vy, vw, gx, gy, gw = vel
    vx, vy = vx - j[0] * c.m_inv, vy - j[1] * c.m_inv  # base-control pivot
    vw = vw - j[2] * c.i_inv  # base-control gear
    vx, vy = vx - j[3] * c.m_inv, vy - j[4] * c.m_inv  # base-gripper pivot
    gx, gy = gx + j[3] * c.gm_inv, gy + j[4] * c.gm_inv
    vw, gw = vw - j[5] * c.i_inv, gw + j[5] * c.i_inv  # base-gripper gear
    return vx, vy, vw, gx, gy, gw


def _solve_joints(vel, j, cv, bias, c):
    """A robot's four joints in order (cpPivotJoint / cpGearJoint applyImpulse),
    elementwise: one robot's values, or every robot's at once (their joints share no
    body).

    vel: (vx, vy, spin, gripper vx, vy, spin), spins relative to the control's; j: the 6
    accumulated impulses (`World.joint_j`'s order); cv: the control velocity (vx, vy);
    bias: the base-gripper pivot's bias velocity (x, y). Returns (vel, j)."""
    vx, vy, vw, gx, gy, gw = vel
    f32 = jnp.float32
    # 1. base-control pivot: j = k (bias 0 - (v_control - v_base)), |jAcc| <= max_force dt
    px, py = j[0] + (vx - cv[0]) * c.k_drive, j[1] + (vy - cv[1]) * c.k_drive
    n2 = px * px + py * py
    scale = jnp.where(n2 > c.j_drive * c.j_drive, f32(c.j_drive) / jnp.sqrt(jnp.where(n2 > 0, n2, 1.0)), 1.0)
    px, py = px * scale, py * scale
    vx, vy = vx - (px - j[0]) * c.m_inv, vy - (py - j[1]) * c.m_inv
    # 2. base-control gear: j = iSum (bias 0 - (w_control - w_base)), |jAcc| <= max_torque dt
    pw = jnp.clip(j[2] + vw * c.i_drive, -c.j_turn, c.j_turn)
    vw = vw - (pw - j[2]) * c.i_inv
    # 3. base-gripper pivot: relative velocity to the bias, unbounded
    qx = j[3] + (bias[0] - (gx - vx)) * c.k_grip
    qy = j[4] + (bias[1] - (gy - vy)) * c.k_grip
    dqx, dqy = qx - j[3], qy - j[4]
    vx, vy = vx - dqx * c.m_inv, vy - dqy * c.m_inv
    gx, gy = gx + dqx * c.gm_inv, gy + dqy * c.gm_inv
    # 4. base-gripper gear: equal turn rates, |jAcc| <= max_torque dt
    qw = jnp.clip(j[5] + -(gw - vw) * c.i_grip, -c.j_turn, c.j_turn)
    dqw = qw - j[5]
    vw, gw = vw - dqw * c.i_inv, gw + dqw * c.i_inv
    return (vx, vy, vw, gx, gy, gw), (px, py, pw, qx, qy, qw)
