"""ARGoS's `dynamics2d` engine for foot-bots, in plain float64 Python: the oracle of
`bnjax.dynamics2d` (MODEL.md, "The dynamics2d solver itself" and "Several robots").

A literal transcription of what ARGoS 3 runs: its foot-bot model
(`dynamics2d_footbot_model.cpp`, `dynamics2d_differentialsteering_control.cpp`,
`dynamics2d_velocity_control.cpp`) on the bundled Chipmunk 6.0 (`cpSpaceStep.c`,
`cpArbiter.c`, `cpCollision.c`, `constraints/cpPivotJoint.c`, `cpGearJoint.c`, `util.h`).
Names follow Chipmunk's (`jn_acc`, `n_mass`, `apply_impulses`, ...) so the two can be
read side by side. One function per step of a substep (MODEL.md's list):

  1. `move_bodies`      cpBodyUpdatePosition on every body;
  2. `find_contacts`    narrow phase + Chipmunk's arbiter cache (persistence of 3);
  3. `effective_masses` cpArbiterPreStep and every joint's preStep;
  4. `warm_start`       cached impulses, scaled by dt / dt_prev;
  5. `iterate`          10 sequential-impulse passes: contacts, then joints.

Where it departs from ARGoS (each only in round-off, or in cases that never arise):
  - the contact order is the fixed one of `bnjax.dynamics2d` (each robot's obstacles in
    arena order, boxes then cylinders, then its pairs with higher-index robots), not
    Chipmunk's bounding-box-tree order (MODEL.md says to fix one);
  - a box's face normals are exactly the axes (Chipmunk normalises its edge vectors,
    which can leave 1 ulp); boxes are given by their corners, as `bnjax.arena` stores
    them (float32 corners, used here exactly as doubles);
  - no position bias on contacts: Chipmunk's bias is -coef * min(0, dist + slop) / dt
    with slop 0.1 m, zero for every overlap below 0.1 m, so its bias impulses are zero;
  - no broad-phase bounding-box test: for axis-aligned boxes and circles the narrow phase
    rejects every pair the bounding boxes reject.
ARGoS's single-precision literals are kept (radius 0.085036758f, axle 0.14f, mass 1.6f,
gripper radius 0.01f): each is the float32 number, computed with in double.

Slow and obvious on purpose: Python floats and loops; contacts that do not touch are
skipped, as Chipmunk does.
"""

from __future__ import annotations

import math

import numpy as np

from bnjax.constants import FOOTBOT, FootBot
from bnjax.dynamics2d import DYNAMICS2D, Dynamics2D

FIRST, NORMAL, CACHED = "first", "normal", "cached"  # cpArbiterState (Ignore never happens)


def f32(x: float) -> float:
    """The float32 number nearest x, as a double (an ARGoS `0.085036758f` literal)."""
    return float(np.float32(x))


def wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    h = math.fmod(a, 2 * math.pi)
    if h > math.pi:
        h -= 2 * math.pi
    if h <= -math.pi:
        h += 2 * math.pi
    return h


# --------------------------------------------------------------------------- bodies
class Body:
    """cpBody: position p (m), angle a (rad, not wrapped), velocity v (m/s), w (rad/s)."""

    def __init__(self, m: float, i: float, x=0.0, y=0.0, a=0.0):
        self.m_inv = 0.0 if math.isinf(m) else 1.0 / m
        self.i_inv = 0.0 if math.isinf(i) else 1.0 / i
        self.x, self.y, self.a = float(x), float(y), float(a)
        self.vx = self.vy = self.w = 0.0


def apply_impulse(body: Body, jx, jy, rx, ry):
    """util.h apply_impulse: v += j m_inv; w += i_inv (r x j)."""
    body.vx += jx * body.m_inv
    body.vy += jy * body.m_inv
    body.w += body.i_inv * (rx * jy - ry * jx)


def apply_impulses(a: Body, b: Body, r1, r2, jx, jy):
    """util.h apply_impulses: -j on a at r1, +j on b at r2."""
    apply_impulse(a, -jx, -jy, r1[0], r1[1])
    apply_impulse(b, jx, jy, r2[0], r2[1])


def relative_velocity(a: Body, b: Body, r1, r2):
    """util.h relative_velocity: (v_b + perp(r2) w_b) - (v_a + perp(r1) w_a)."""
    v1x, v1y = a.vx - r1[1] * a.w, a.vy + r1[0] * a.w
    v2x, v2y = b.vx - r2[1] * b.w, b.vy + r2[0] * b.w
    return v2x - v1x, v2y - v1y


def k_scalar(a: Body, b: Body, r1, r2, nx, ny):
    """util.h k_scalar: sum of m_inv + i_inv (r x n)^2 over both bodies."""
    rcn1 = r1[0] * ny - r1[1] * nx
    rcn2 = r2[0] * ny - r2[1] * nx
    return a.m_inv + a.i_inv * rcn1 * rcn1 + (b.m_inv + b.i_inv * rcn2 * rcn2)


def vclamp(x, y, length):
    """cpvclamp: v, or v scaled to `length` when longer."""
    if x * x + y * y > length * length:
        inv = 1.0 / math.sqrt(x * x + y * y)
        return x * inv * length, y * inv * length
    return x, y


# --------------------------------------------------------------------------- joints
class PivotJoint:
    """cpPivotJoint with both anchors at the bodies' centres (as ARGoS creates them)."""

    def __init__(self, a: Body, b: Body, max_force=math.inf, max_bias=math.inf, error_bias=None):
        self.a, self.b = a, b
        self.max_force, self.max_bias = max_force, max_bias
        self.error_bias = DYNAMICS2D.error_bias if error_bias is None else error_bias
        self.jx = self.jy = 0.0  # jAcc

    def pre_step(self, dt):
        a, b = self.a, self.b
        self.r1 = self.r2 = (0.0, 0.0)  # cpvrotate(cpvzero, rot)
        m_sum = a.m_inv + b.m_inv  # k_tensor with r1 = r2 = 0
        k11, k12, k21, k22 = m_sum, 0.0, 0.0, m_sum
        det_inv = 1.0 / (k11 * k22 - k12 * k21)
        self.k1 = (k22 * det_inv, -k12 * det_inv)
        self.k2 = (-k21 * det_inv, k11 * det_inv)
        self.j_max = self.max_force * dt
        dx, dy = b.x - a.x, b.y - a.y
        coef = -(1.0 - self.error_bias**dt) / dt
        self.bias = vclamp(dx * coef, dy * coef, self.max_bias)

    def apply_cached_impulse(self, dt_coef):
        apply_impulses(self.a, self.b, self.r1, self.r2, self.jx * dt_coef, self.jy * dt_coef)

    def apply_impulse(self):
        vrx, vry = relative_velocity(self.a, self.b, self.r1, self.r2)
        ex, ey = self.bias[0] - vrx, self.bias[1] - vry
        jx = ex * self.k1[0] + ey * self.k1[1]
        jy = ex * self.k2[0] + ey * self.k2[1]
        old = self.jx, self.jy
        self.jx, self.jy = vclamp(self.jx + jx, self.jy + jy, self.j_max)
        apply_impulses(self.a, self.b, self.r1, self.r2, self.jx - old[0], self.jy - old[1])


class GearJoint:
    """cpGearJoint, phase 0 and ratio 1 (as ARGoS creates them)."""

    def __init__(self, a: Body, b: Body, max_force=math.inf, max_bias=math.inf, error_bias=None):
        self.a, self.b = a, b
        self.max_force, self.max_bias = max_force, max_bias
        self.error_bias = DYNAMICS2D.error_bias if error_bias is None else error_bias
        self.phase, self.ratio, self.ratio_inv = 0.0, 1.0, 1.0
        self.j = 0.0  # jAcc

    def pre_step(self, dt):
        a, b = self.a, self.b
        self.i_sum = 1.0 / (a.i_inv * self.ratio_inv + self.ratio * b.i_inv)
        coef = 1.0 - self.error_bias**dt
        bias = -coef * (b.a * self.ratio - a.a - self.phase) / dt
        self.bias = min(max(bias, -self.max_bias), self.max_bias)
        self.j_max = self.max_force * dt

    def apply_cached_impulse(self, dt_coef):
        j = self.j * dt_coef
        self.a.w -= j * self.a.i_inv * self.ratio_inv
        self.b.w += j * self.b.i_inv

    def apply_impulse(self):
        wr = self.b.w * self.ratio - self.a.w
        j = (self.bias - wr) * self.i_sum
        old = self.j
        self.j = min(max(old + j, -self.j_max), self.j_max)
        j = self.j - old
        self.a.w -= j * self.a.i_inv * self.ratio_inv
        self.b.w += j * self.b.i_inv


# --------------------------------------------------------------------------- contacts
class Contact:
    """cpContact plus what its arbiter holds: bodies a, b; point p (m), normal n from a
    to b, dist (m, < 0 when overlapping); accumulated impulses jn_acc, jt_acc (N s);
    friction u."""

    def __init__(self, a: Body, b: Body, p, n, dist, u, key):
        self.a, self.b, self.p, self.n, self.dist, self.u, self.key = a, b, p, n, dist, u, key
        self.jn_acc = self.jt_acc = 0.0
        self.warm = False


class Arbiter:
    """What Chipmunk caches per shape pair: the last contact, its stamp and state."""

    def __init__(self):
        self.contact = None
        self.stamp = 0
        self.state = FIRST


def circle_to_circle(p1, p2, r1, r2):
    """cpCollision.c circle2circleQuery: (point, normal p1->p2, dist) or None."""
    mindist = r1 + r2
    dx, dy = p2[0] - p1[0], p2[1] - p1[1]
    distsq = dx * dx + dy * dy
    if distsq >= mindist * mindist:
        return None
    dist = math.sqrt(distsq)
    s = 0.5 + (r1 - 0.5 * mindist) / (dist if dist else math.inf)
    n = (dx * (1.0 / dist), dy * (1.0 / dist)) if dist else (1.0, 0.0)
    return (p1[0] + dx * s, p1[1] + dy * s), n, dist - mindist


def circle_to_box(c, r, lo, hi):
    """cpCollision.c circle2poly for the box [lo, hi] (Chipmunk's clockwise vertices of an
    ARGoS box: (lo.x, lo.y), (lo.x, hi.y), (hi.x, hi.y), (hi.x, lo.y); edge i runs from
    vertex i to i + 1, its outward normal is axis i). Face or vertex contact, or None."""
    verts = [(lo[0], lo[1]), (lo[0], hi[1]), (hi[0], hi[1]), (hi[0], lo[1])]
    axes = [(-1.0, 0.0), (0.0, 1.0), (1.0, 0.0), (0.0, -1.0)]
    ds = [n[0] * v[0] + n[1] * v[1] for n, v in zip(axes, verts)]

    mini = 0
    mn = axes[0][0] * c[0] + axes[0][1] * c[1] - ds[0] - r
    for i in range(4):
        dist = axes[i][0] * c[0] + axes[i][1] * c[1] - ds[i] - r
        if dist > 0.0:
            return None
        if dist > mn:
            mn, mini = dist, i
    n = axes[mini]
    a, b = verts[mini], verts[(mini + 1) % 4]
    dta = n[0] * a[1] - n[1] * a[0]
    dtb = n[0] * b[1] - n[1] * b[0]
    dt = n[0] * c[1] - n[1] * c[0]
    if dt < dtb:
        return circle_to_circle(c, b, r, 0.0)
    if dt < dta:
        s = r + mn / 2.0
        return (c[0] - n[0] * s, c[1] - n[1] * s), (-n[0], -n[1]), mn
    return circle_to_circle(c, a, r, 0.0)


# --------------------------------------------------------------------------- robots
class FootBotBodies:
    """One foot-bot: base and gripper bodies, the kinematic control body, four joints
    (MODEL.md order: base-control pivot and gear, base-gripper pivot and gear)."""

    def __init__(self, x, y, h, bot: FootBot, sol: Dynamics2D):
        r = f32(bot.radius)
        mass = f32(sol.base_mass)
        moment = mass * (0.5 * (0.0 * 0.0 + (r + r) * (r + r)) + 0.0)  # cpMomentForCircle(m, 0, 2R)
        self.base = Body(mass, moment, x, y, h)
        self.gripper = Body(mass / sol.gripper_mass_divisor, moment, x, y, h)
        self.control = Body(math.inf, math.inf)  # not in the space: never moved
        self.joints = [
            PivotJoint(self.base, self.control, sol.max_force, 0.0, sol.error_bias),
            GearJoint(self.base, self.control, sol.max_torque, 0.0, sol.error_bias),
            PivotJoint(self.base, self.gripper, math.inf, math.inf, sol.error_bias),
            GearJoint(self.base, self.gripper, sol.max_torque, 0.0, sol.error_bias),
        ]

    def set_wheels(self, left, right, axle):
        """ARGoS UpdateFromEntityStatus: wheel speeds (m/s) -> control body velocity."""
        c = self.control
        if left != 0.0 or right != 0.0:
            c.w = (right - left) / axle
            v = (right + left) * 0.5
            c.vx, c.vy = v * math.cos(self.base.a), v * math.sin(self.base.a)
        else:
            c.vx = c.vy = c.w = 0.0


class ReferenceWorld:
    """M foot-bots in one arena of static boxes and cylinders.

    Args:
      poses: float[M, 3] start poses (x, y, heading) (m, rad).
      boxes: float[nb, 4] rows (lo_x, lo_y, hi_x, hi_y) (m).
      circles: float[nc, 3] rows (cx, cy, radius) (m).
    """

    def __init__(self, poses, boxes=(), circles=(), bot: FootBot = FOOTBOT, sol: Dynamics2D = DYNAMICS2D):
        self.bot, self.sol = bot, sol
        self.radius = f32(bot.radius)
        self.axle = f32(bot.axle)
        self.dt = bot.dt / bot.substeps
        self.boxes = np.asarray(boxes, float).reshape(-1, 4).tolist()
        self.circles = np.asarray(circles, float).reshape(-1, 3).tolist()
        self.robots = [FootBotBodies(*map(float, p), bot, sol) for p in np.asarray(poses, float).reshape(-1, 3)]
        self.static = Body(math.inf, math.inf)  # the static body of every box and cylinder
        self.stamp = 0
        self.curr_dt = 0.0
        self.cache: dict = {}  # key -> Arbiter (cpSpace.cachedArbiters)
        self.previous: list = []  # arbiters of the last step (cpSpace.arbiters)

    @property
    def bodies(self):
        return [b for rb in self.robots for b in (rb.base, rb.gripper)]

    @property
    def joints(self):
        return [j for rb in self.robots for j in rb.joints]

    # ------------------------------------------------------------------ substep, 1-5
    def move_bodies(self):
        """1. cpBodyUpdatePosition: position, then angle, with the body's velocity."""
        for b in self.bodies:
            b.x += b.vx * self.dt
            b.y += b.vy * self.dt
            b.a += b.w * self.dt

    def find_contacts(self) -> list[Contact]:
        """2. The contacts in contact order, with Chipmunk's persistence: a pair that
        touched in the previous step is warm-started with its impulses; one that last
        touched 2 or 3 steps ago starts from them without warm start; older ones are
        forgotten (cpSpaceStep's arbiter loop, collideShapes, cpArbiterUpdate and
        cpSpaceArbiterSetFilter, with collisionPersistence 3)."""
        for arb in self.previous:
            arb.state = NORMAL
        r, sol = self.radius, self.sol
        contacts = []
        for i, rb in enumerate(self.robots):
            c = (rb.base.x, rb.base.y)
            found = []
            for k, (lx, ly, hx, hy) in enumerate(self.boxes):
                found.append((circle_to_box(c, r, (lx, ly), (hx, hy)), self.static, sol.robot_friction * sol.box_friction,
                              ("obstacle", i, k)))
            for k, (cx, cy, cr) in enumerate(self.circles):
                found.append((circle_to_circle(c, (cx, cy), r, cr), self.static,
                              sol.robot_friction * sol.box_friction, ("obstacle", i, len(self.boxes) + k)))
            for j in range(i + 1, len(self.robots)):
                other = self.robots[j].base
                found.append((circle_to_circle(c, (other.x, other.y), r, r), other,
                              sol.robot_friction * sol.robot_friction, ("pair", i, j)))
            for hit, b, u, key in found:
                if hit is None:
                    continue
                con = Contact(rb.base, b, *hit, u, key)
                arb = self.cache.get(key)
                if arb is None:
                    arb = self.cache[key] = Arbiter()
                elif arb.contact is not None:  # persistent contact: copy jnAcc, jtAcc
                    con.jn_acc, con.jt_acc = arb.contact.jn_acc, arb.contact.jt_acc
                if arb.state == CACHED:
                    arb.state = FIRST
                arb.contact, arb.stamp = con, self.stamp
                contacts.append((con, arb))
        for key, arb in list(self.cache.items()):  # cpSpaceArbiterSetFilter
            ticks = self.stamp - arb.stamp
            if ticks >= 1 and arb.state != CACHED:
                arb.state = CACHED
            if ticks >= self.sol.persistence:
                del self.cache[key]
        self.previous = [arb for _, arb in contacts]
        for con, arb in contacts:
            con.warm = arb.state != FIRST
        return [con for con, _ in contacts]

    def effective_masses(self, contacts: list[Contact]):
        """3. cpArbiterPreStep (offsets r1, r2 and the normal and tangent masses) and
        every joint's preStep."""
        for con in contacts:
            a, b = con.a, con.b
            con.r1 = (con.p[0] - a.x, con.p[1] - a.y)
            con.r2 = (con.p[0] - b.x, con.p[1] - b.y) if b is not self.static else (0.0, 0.0)
            nx, ny = con.n
            con.n_mass = 1.0 / k_scalar(a, b, con.r1, con.r2, nx, ny)
            con.t_mass = 1.0 / k_scalar(a, b, con.r1, con.r2, -ny, nx)
        for j in self.joints:
            j.pre_step(self.dt)

    def warm_start(self, contacts: list[Contact], dt_coef: float):
        """4. cpArbiterApplyCachedImpulse (not on a first contact), then every joint's
        applyCachedImpulse, all scaled by dt / dt_prev (0 in the first step)."""
        for con in contacts:
            if con.warm:
                nx, ny = con.n
                jx = nx * con.jn_acc - ny * con.jt_acc  # cpvrotate(n, (jn, jt))
                jy = nx * con.jt_acc + ny * con.jn_acc
                apply_impulses(con.a, con.b, con.r1, con.r2, jx * dt_coef, jy * dt_coef)
        for j in self.joints:
            j.apply_cached_impulse(dt_coef)

    def iterate(self, contacts: list[Contact]):
        """5. `iterations` passes of cpArbiterApplyImpulse over the contacts, then every
        joint's applyImpulse (restitution 0, no bias: see the module doc)."""
        for _ in range(self.sol.iterations):
            for con in contacts:
                a, b = con.a, con.b
                nx, ny = con.n
                vrx, vry = relative_velocity(a, b, con.r1, con.r2)
                vrn = vrx * nx + vry * ny
                jn = -vrn * con.n_mass
                jn_old = con.jn_acc
                con.jn_acc = max(jn_old + jn, 0.0)
                jn = con.jn_acc - jn_old
                vrt = vrx * -ny + vry * nx
                jt_max = con.u * con.jn_acc
                jt = -vrt * con.t_mass
                jt_old = con.jt_acc
                con.jt_acc = min(max(jt_old + jt, -jt_max), jt_max)
                jt = con.jt_acc - jt_old
                apply_impulses(a, b, con.r1, con.r2, nx * jn - ny * jt, nx * jt + ny * jn)
            for j in self.joints:
                j.apply_impulse()

    def substep(self):
        """One cpSpaceStep of dt = 0.01 s."""
        self.stamp += 1
        prev_dt, self.curr_dt = self.curr_dt, self.dt
        self.move_bodies()
        contacts = self.find_contacts()
        self.effective_masses(contacts)
        self.warm_start(contacts, 0.0 if prev_dt == 0.0 else self.dt / prev_dt)
        self.iterate(contacts)
        return contacts

    # ------------------------------------------------------------------ a tick
    def tick(self, wheels):
        """One 0.1 s control tick: wheels int[M, 2] ON bits (left, right)."""
        speed = self.bot.wheel_speed
        for rb, (left, right) in zip(self.robots, np.asarray(wheels).reshape(-1, 2)):
            rb.set_wheels(float(left) * speed, float(right) * speed, self.axle)
        for _ in range(self.bot.substeps):
            self.substep()

    def poses(self) -> np.ndarray:
        """float[M, 3] base poses (x, y, heading in (-pi, pi])."""
        return np.array([[rb.base.x, rb.base.y, wrap(rb.base.a)] for rb in self.robots])

    def gripper_centres(self) -> np.ndarray:
        """float[M, 2] centres of the gripper sensor circles (m): gripper position plus
        cpvrotate((R, 0), rot)."""
        r = self.radius
        return np.array([[g.x + r * math.cos(g.a), g.y + r * math.sin(g.a)]
                         for g in (rb.gripper for rb in self.robots)])

    def overlaps(self) -> np.ndarray:
        """float[M] deepest overlap (m) of each base with any box, cylinder or other base."""
        r, out = self.radius, []
        for i, rb in enumerate(self.robots):
            c, deepest = (rb.base.x, rb.base.y), 0.0
            for lx, ly, hx, hy in self.boxes:
                hit = circle_to_box(c, r, (lx, ly), (hx, hy))
                deepest = max(deepest, -hit[2]) if hit else deepest
            for cx, cy, cr in self.circles:
                hit = circle_to_circle(c, (cx, cy), r, cr)
                deepest = max(deepest, -hit[2]) if hit else deepest
            for j, other in enumerate(self.robots):
                if j != i:
                    hit = circle_to_circle(c, (other.base.x, other.base.y), r, r)
                    deepest = max(deepest, -hit[2]) if hit else deepest
            out.append(deepest)
        return np.array(out)


# --------------------------------------------------------------------------- several robots, closed loop
class ReferenceSwarm:
    """M BN-controlled robots in one arena on one float64 `ReferenceWorld`: the oracle of
    `bnjax.swarm` (MODEL.md, "Several robots"). Each robot is a `bnjax.reference.
    ReferenceRobot` (MODEL.md's network, sensing and fitness); a tick is, in order:
      1. every robot's control step (`ReferenceRobot.control`);
      2. one solver tick of the world with every robot's command;
      3. every robot's readings at the new poses, its rays seeing the arena's obstacles
         and every other robot's base (radius R) and gripper sensor circle (radius 0.01,
         `ReferenceWorld.gripper_centres`), never its own; then its bits and fitness.

    Args:
      robots: the M `ReferenceRobot`s (their poses are the start poses; their `circles`
        the arena's cylinders).
      boxes: float[nb, 4] rows (lo_x, lo_y, hi_x, hi_y), as `ReferenceRobot` takes them.
    """

    def __init__(self, robots, boxes, circles=(), bot: FootBot = FOOTBOT, sol: Dynamics2D = DYNAMICS2D):
        self.robots = list(robots)
        self.arena_circles = np.asarray(circles, float).reshape(-1, 3)
        self.world = ReferenceWorld([(r.x, r.y, r.h) for r in self.robots], boxes, circles, bot, sol)
        self.grip_radius = f32(sol.gripper_radius)

    def step(self, noise=None):
        """One tick of every robot; noise: float[M, S] or None. Returns a list of M dicts
        (`ReferenceRobot.sense`'s)."""
        for r in self.robots:
            r.control()
        self.world.tick([r.wheels for r in self.robots])
        poses, grips = self.world.poses(), self.world.gripper_centres()
        radius = self.world.radius
        for r, (x, y, h) in zip(self.robots, poses):
            r.x, r.y, r.h = float(x), float(y), float(h)
        out = []
        for i, r in enumerate(self.robots):
            others = [(poses[j][0], poses[j][1], radius) for j in range(len(self.robots)) if j != i]
            others += [(grips[j][0], grips[j][1], self.grip_radius) for j in range(len(self.robots)) if j != i]
            r.circles = np.concatenate([self.arena_circles, np.asarray(others, float).reshape(-1, 3)])
            out.append(r.sense(None if noise is None else noise[i]))
        return out


# --------------------------------------------------------------------------- test drives
#: The commands of `scripted_run`: drive, one wheel (left or right ON), turn in place
#: (one wheel backwards), stop.
DRIVE, LEFT_ON, RIGHT_ON, SPIN_RIGHT, SPIN_LEFT, STOP = (1, 1), (1, 0), (0, 1), (1, -1), (-1, 1), (0, 0)


def scripted_run(poses, boxes, ticks: int, seed: int, chase: bool = False, circles=(), bot: FootBot = FOOTBOT,
                 sol: Dynamics2D = DYNAMICS2D):
    """Drive the oracle with a deterministic pseudo-random closed-loop schedule and record
    it, for tests that replay the same wheel commands on the kernel.

    Each robot steers at a target it cannot reach (beyond a wall or a corner of the arena,
    across the central box or one of its corners, or, with `chase`, another robot), held
    for 150-450 ticks or until the robot has touched something for 40 ticks: it turns in
    place or on one wheel towards it, then drives, so it hits walls, presses into corners
    and box vertices, slides along them while turning and pushes other robots it meets;
    random bursts of other commands (stops, one wheel, spins) are mixed in.

    Returns dict(wheels int8[T, M, 2], poses float[T + 1, M, 3], overlap float[T, M]
    (`ReferenceWorld.overlaps` after each tick), stats: ticks (robot-ticks for pairs)
    with a face contact, a vertex contact, the last box (the central one) touched, two
    obstacle contacts at once, a robot pair touching, one wheel or a spin commanded while
    touching, and sliding while turning (touching, |omega| > 0.1 rad/s, speed > 1 mm/s)).
    """
    rng = np.random.default_rng(seed)
    world = ReferenceWorld(poses, boxes, circles, bot, sol)
    m = len(world.robots)
    far = [(1.7, 1.7), (-1.7, 1.7), (-1.7, -1.7), (1.7, -1.7), (1.7, 0.3), (-0.4, 1.7), (-1.7, -0.6), (0.7, -1.7),
           (0.0, 0.0), (0.62, 0.62), (-0.62, 0.62), (-0.62, -0.62), (0.62, -0.62)]
    target = [None] * m
    hold = [0] * m
    pressed = [0] * m  # ticks in contact since the target was set
    burst = [(STOP, 0)] * m
    wheels_log, poses_log, overlap_log = [], [world.poses()], []
    stats = dict(face=0, vertex=0, central_box=0, two_obstacles=0, pair=0, one_wheel_in_contact=0,
                 spin_in_contact=0, sliding_while_turning=0)
    touching = [False] * m
    for _ in range(ticks):
        cmds = []
        for i, rb in enumerate(world.robots):
            if hold[i] <= 0 or pressed[i] > 40:
                hold[i], pressed[i] = int(rng.integers(150, 450)), 0
                choice = int(rng.integers(len(far) + (m - 1 if chase else 0)))
                target[i] = ("point", far[choice]) if choice < len(far) else ("robot", (i + 1 + choice - len(far)) % m)
                style = "spin" if rng.random() < 0.5 else "arc"
                target[i] = target[i] + (style,)
            hold[i] -= 1
            cmd, left = burst[i]
            if left > 0:
                burst[i] = (cmd, left - 1)
            elif rng.random() < (0.08 if touching[i] else 0.02):
                options = [DRIVE, LEFT_ON, RIGHT_ON, SPIN_RIGHT, SPIN_LEFT, STOP]
                cmd = options[int(rng.integers(len(options)))]
                burst[i] = (cmd, int(rng.integers(3, 15)))
            else:
                kind, where, style = target[i]
                tx, ty = where if kind == "point" else (world.robots[where].base.x, world.robots[where].base.y)
                e = wrap(math.atan2(ty - rb.base.y, tx - rb.base.x) - rb.base.a)
                if style == "spin" and abs(e) > 0.25:
                    cmd = SPIN_LEFT if e > 0 else SPIN_RIGHT
                elif abs(e) > 0.1:
                    cmd = RIGHT_ON if e > 0 else LEFT_ON
                else:
                    cmd = DRIVE
            cmds.append(cmd)
        world.tick(cmds)
        per_robot = [[] for _ in range(m)]
        for arb in world.previous:  # the contacts of the tick's last substep
            con = arb.contact
            kind, i, k = con.key
            if kind == "pair":
                stats["pair"] += 1
                per_robot[i].append(con)
                per_robot[k].append(con)
            else:
                per_robot[i].append(con)
                axis = abs(con.n[0]) == 1.0 or abs(con.n[1]) == 1.0
                stats["face" if axis or k >= len(world.boxes) else "vertex"] += 1
                stats["central_box"] += k == len(world.boxes) - 1
        for i, rb in enumerate(world.robots):
            touching[i] = bool(per_robot[i])
            pressed[i] += touching[i]
            obstacles = [con for con in per_robot[i] if con.key[0] == "obstacle"]
            stats["two_obstacles"] += len(obstacles) >= 2
            if touching[i]:
                stats["one_wheel_in_contact"] += cmds[i] in (LEFT_ON, RIGHT_ON)
                stats["spin_in_contact"] += cmds[i] in (SPIN_LEFT, SPIN_RIGHT)
                stats["sliding_while_turning"] += abs(rb.base.w) > 0.1 and math.hypot(rb.base.vx, rb.base.vy) > 1e-3
        wheels_log.append(cmds)
        poses_log.append(world.poses())
        overlap_log.append(world.overlaps())
    return dict(wheels=np.asarray(wheels_log, np.int8), poses=np.asarray(poses_log), overlap=np.asarray(overlap_log),
                stats=stats)
