"""A plain NumPy implementation of one robot's closed loop, small and obvious.

It transcribes MODEL.md line by line in float64 with Python loops, and is the oracle the
tests hold the JAX kernels to (sensor bits, wheel bits, fitness, poses). It is also the
single-robot baseline of `scripts/benchmark.py`.

Its constants are its own, copied from MODEL.md's text (each with the sentence it comes
from), not imported from `bnjax.constants`: a wrong constant in the kernels must then be
wrong in one place only, and the oracle tests catch it.
"""

from __future__ import annotations

import math

import numpy as np

# ---- MODEL.md, "Foot-bot"
RADIUS = 0.085036758  # "Body: a circle of radius 0.085036758 m."
AXLE = 0.14  # "Two wheels 0.14 m apart, left wheel on the robot's +y side."
WHEEL_ON = 0.05  # "ON is 5 cm/s"
DT = 0.1  # "10 ticks per second (dt = 0.1 s)"
# ---- MODEL.md, "Proximity sensing"
NUM_SENSORS = 24  # "24 sensors. Sensor s (0-based) points at angle pi/24 + s*pi/12"
RAY_LENGTH = 0.1  # "Its ray starts on the body surface ... and is 0.1 m long."
NEAR = 0.009889556  # "Reading = 1 if d < 0.009889556,"
READ_A, READ_B = 0.0100527, 0.000163144  # "else 0.0100527 / (d + 0.000163144)"
THRESHOLD = 0.1  # "bit = reading > 0.1"
# ---- MODEL.md, "Kinematics and contacts"
SUBSTEPS = 10  # "Each tick is 10 physics substeps of 0.01 s."
FRICTION = 0.07  # "max(0, |w - u*n| - 0.07*(-u)) (friction)"


def sensor_angle(s: int) -> float:
    """MODEL.md: sensor s points at angle pi/24 + s*pi/12 from the heading (rad)."""
    return math.pi / 24 + s * math.pi / 12


def paper_boxes() -> np.ndarray:
    """MODEL.md, "Arena": four walls 0.1 m thick centred at x = +-1.5 (spanning y in
    [-1.5, 1.5]) and y = +-1.5 (spanning x in [-1.5, 1.5]), then the 1 x 1 m central box
    at the origin. float[5, 4] rows (lo_x, lo_y, hi_x, hi_y), in the arena's order."""
    return np.array([
        [1.45, -1.5, 1.55, 1.5],
        [-1.55, -1.5, -1.45, 1.5],
        [-1.5, 1.45, 1.5, 1.55],
        [-1.5, -1.55, 1.5, -1.45],
        [-0.5, -0.5, 0.5, 0.5],
    ])


class ReferenceRobot:
    """One robot. Arguments are NumPy arrays (see `bnjax.robot.Params` for meanings).

    Args:
      inputs: int[n, 3]; tables: bool[n, 8]; outputs: (left, right) nodes.
      boxes: float[nb, 4] rows (lo_x, lo_y, hi_x, hi_y); circles: float[nc, 3] (cx, cy, r).
      coupling: int[S]; dual: bool; saturation: float (1.0 = off).
      pose: (x, y, heading) start.
      wheel_speed: m/s of a wheel that is ON; threshold: the binarisation threshold.
    """

    def __init__(self, inputs, tables, outputs, boxes, circles, coupling, dual=False, saturation=1.0,
                 pose=(-1.25, 0.0, -math.pi / 2), wheel_speed=WHEEL_ON, threshold=THRESHOLD):
        self.inputs = np.asarray(inputs)
        self.tables = np.asarray(tables).astype(bool)
        self.outputs = [int(o) for o in outputs]
        self.boxes = np.asarray(boxes, float).reshape(-1, 4)
        self.circles = np.asarray(circles, float).reshape(-1, 3)
        self.coupling = [int(c) for c in coupling]
        self.dual = bool(dual)
        self.saturation = float(saturation)
        self.wheel_speed, self.threshold = float(wheel_speed), float(threshold)
        n = self.inputs.shape[0]
        self.nodes = np.zeros(n, np.uint8)
        self.x, self.y, self.h = float(pose[0]), float(pose[1]), float(pose[2])
        self.vx = self.vy = self.wb = 0.0
        self.wheels = [0, 0]
        self.bits = [0] * NUM_SENSORS
        self.primed = False

    # --------------------------------------------------------------- sensing
    def _ray(self, ox, oy, dx, dy, boxes, circles):
        best = math.inf
        for lx, ly, hx, hy in boxes:
            tmin, tmax = -math.inf, math.inf
            for o, d, lo, hi in ((ox, dx, lx, hx), (oy, dy, ly, hy)):
                if abs(d) < 1e-12:
                    if not lo <= o <= hi:
                        tmin, tmax = math.inf, -math.inf
                else:
                    t1, t2 = (lo - o) / d, (hi - o) / d
                    tmin, tmax = max(tmin, min(t1, t2)), min(tmax, max(t1, t2))
            if tmin <= tmax and tmin >= 0:
                best = min(best, tmin)
        for cx, cy, r in circles:
            b = dx * (ox - cx) + dy * (oy - cy)
            c = (ox - cx) ** 2 + (oy - cy) ** 2 - r * r
            disc = b * b - c
            if disc >= 0:
                t0 = -b - math.sqrt(disc)
                if t0 >= 0:
                    best = min(best, t0)
        return best

    def readings(self):
        out = []
        # Python floats, not NumPy scalars: the same float64 values and operations; the
        # oracle runs 1.6x faster for one robot and 1.9x in an 8-robot arena (the
        # closed-loop tests run it for tens of thousands of robot-ticks)
        boxes, circles = self.boxes.tolist(), self.circles.tolist()
        for s in range(NUM_SENSORS):
            a = self.h + sensor_angle(s)
            dx, dy = math.cos(a), math.sin(a)
            d = self._ray(self.x + RADIUS * dx, self.y + RADIUS * dy, dx, dy, boxes, circles)
            if d > RAY_LENGTH:
                out.append(0.0)
            elif d < NEAR:
                out.append(1.0)
            else:
                out.append(READ_A / (d + READ_B))
        return np.array(out)

    # --------------------------------------------------------------- physics
    def _solve(self, wx, wy, boxes, circles):
        obstacles = []
        for lx, ly, hx, hy in boxes:
            px, py = min(max(self.x, lx), hx), min(max(self.y, ly), hy)
            obstacles.append((self.x - px, self.y - py, math.hypot(self.x - px, self.y - py)))
        for cx, cy, r in circles:
            dc = math.hypot(self.x - cx, self.y - cy)
            obstacles.append((self.x - cx, self.y - cy, dc - r, dc))
        for ob in obstacles:
            ex, ey, d = ob[0], ob[1], ob[2]
            norm = ob[3] if len(ob) == 4 else d
            if not 0 < d < RADIUS:
                continue
            nx, ny = ex / norm, ey / norm
            u = wx * nx + wy * ny
            if u < 0:
                tx, ty = wx - u * nx, wy - u * ny
                speed = math.hypot(tx, ty)
                new = max(0.0, speed - FRICTION * (-u))
                wx, wy = (tx * new / speed, ty * new / speed) if speed > 0 else (0.0, 0.0)
        return wx, wy

    def physics(self):
        vl, vr = self.wheels[0] * self.wheel_speed, self.wheels[1] * self.wheel_speed
        v, omega = (vl + vr) / 2, (vr - vl) / AXLE
        tx, ty = v * math.cos(self.h), v * math.sin(self.h)
        dt = DT / SUBSTEPS
        boxes, circles = self.boxes.tolist(), self.circles.tolist()  # Python floats (see readings)
        for _ in range(SUBSTEPS):
            self.x += self.vx * dt
            self.y += self.vy * dt
            self.h += self.wb * dt
            self.vx, self.vy = self._solve(tx, ty, boxes, circles)
            self.wb = omega
        if self.h > math.pi:
            self.h -= 2 * math.pi
        if self.h <= -math.pi:
            self.h += 2 * math.pi

    # --------------------------------------------------------------- one tick
    def step(self, noise=None):
        """One tick; noise: float[S] added to the readings (None: noise-free).
        Returns dict(pos, heading, readings, bits, wheels, fitness)."""
        self.control()
        self.physics()
        return self.sense(noise)

    def control(self):
        """The tick's control step: overwrite with the previous bits (in sensor order: the
        highest wins), synchronous update, new command (none in a life's first tick)."""
        if self.primed:
            for s, node in enumerate(self.coupling):  # in sensor order: the highest wins
                self.nodes[node] = self.bits[s]
            x, tables, new = self.nodes.tolist(), self.tables.tolist(), []  # Python ints (see readings)
            for i, sources in enumerate(self.inputs.tolist()):
                # MODEL.md: index = x1 + 2*x2 + 4*x3 (k inputs: sum of x_j 2^(j-1))
                index = sum(x[src] << j for j, src in enumerate(sources))
                new.append(tables[i][index])
            self.nodes = np.array(new, np.uint8)
            out = [self.nodes[self.outputs[0]], self.nodes[self.outputs[1]]]
            self.wheels = [int(o == 0) if self.dual else int(o == 1) for o in out]

    def sense(self, noise=None):
        """The readings at the pose after physics, the bits, the tick's fitness term."""
        r = self.readings()
        if noise is not None:
            r = np.clip(r + noise, 0.0, 1.0)
        self.bits = [int(v <= self.threshold) if self.dual else int(v > self.threshold) for v in r]
        p = np.where(r > self.saturation, 1.0, r)
        bl, br = self.wheels
        f = (1 - p.max()) * (1 - abs(bl - br)) * (bl + br) / 2
        self.primed = True
        return dict(pos=(self.x, self.y), heading=self.h, readings=r, bits=list(self.bits),
                    wheels=list(self.wheels), fitness=f)
