"""The closed loop hand-written with Numba: `prange` over robots, float64, one function.

This stands for the best a user could hand-write on a CPU (the `bench` extra). Same
model as bnjax: ARGoS physics with 10 substeps and carried velocity, 24-ray sensing of
boxes, uniform noise, fitness, sensor overwrite (highest sensor wins) and the network
update. Used by scripts/benchmark.py; `update_per_tick`, the network update alone, by
scripts/update_cost.py and scripts/machine_speed.py.
"""

import math

import numpy as np
from numba import njit, prange

R_BODY = 0.085036758
AXLE = 0.14
VMAX = 0.05
MU = 0.07
SUB_DT = 0.01
RAY = 0.1
NEAR = 0.009889556
A_READ = 0.0100527
B_READ = 0.000163144
THETA = 0.1
ANGLES = np.array([math.pi / 24 + s * math.pi / 12 for s in range(24)])


@njit(cache=False)
def update_per_tick(inputs, tables, x0, ticks):
    """`ticks` synchronous updates of every robot's network, every robot each tick (bnjax's
    order): uint8[B, n] node values x0 (not modified), int[B, n, 3] inputs, uint8[B, n]
    truth tables (bit i is the output for input index i). Returns the node values."""
    a = x0.copy()
    b = np.empty_like(a)
    for _ in range(ticks):
        for r in range(a.shape[0]):
            for i in range(a.shape[1]):
                idx = a[r, inputs[r, i, 0]] + 2 * a[r, inputs[r, i, 1]] + 4 * a[r, inputs[r, i, 2]]
                b[r, i] = (tables[r, i] >> idx) & 1
        a, b = b, a
    return a


@njit(parallel=True, fastmath=False, cache=False)
def run_ticks(ticks, inputs, tables, outputs, coupling, boxes, nodes, pose, vel, wheels, bits, primed, noise, fsum):
    n_rob = nodes.shape[0]
    n = nodes.shape[1]
    nb = boxes.shape[0]
    for r in prange(n_rob):
        x = nodes[r].copy()
        nx = np.empty(n, np.uint8)
        px, py, h = pose[r, 0], pose[r, 1], pose[r, 2]
        vx, vy, wb = vel[r, 0], vel[r, 1], vel[r, 2]
        bl, br = wheels[r, 0], wheels[r, 1]
        b = bits[r].copy()
        pr = primed[r]
        acc = 0.0
        for _ in range(ticks):
            if pr:
                for s in range(24):
                    x[coupling[r, s]] = b[s]
                for i in range(n):
                    idx = x[inputs[r, i, 0]] + 2 * x[inputs[r, i, 1]] + 4 * x[inputs[r, i, 2]]
                    nx[i] = (tables[r, i] >> idx) & 1
                x, nx = nx, x
                bl = x[outputs[0]]
                br = x[outputs[1]]
            v = (bl + br) * VMAX / 2
            om = (br - bl) * VMAX / AXLE
            tx, ty = v * math.cos(h), v * math.sin(h)
            for _s in range(10):
                px += vx * SUB_DT
                py += vy * SUB_DT
                h += wb * SUB_DT
                wx, wy = tx, ty
                for k in range(nb):
                    cx = min(max(px, boxes[k, 0]), boxes[k, 2])
                    cy = min(max(py, boxes[k, 1]), boxes[k, 3])
                    ex, ey = px - cx, py - cy
                    d = math.sqrt(ex * ex + ey * ey)
                    if 0 < d < R_BODY:
                        nxv, nyv = ex / d, ey / d
                        u = wx * nxv + wy * nyv
                        if u < 0:
                            gx, gy = wx - u * nxv, wy - u * nyv
                            sp = math.sqrt(gx * gx + gy * gy)
                            ns = max(0.0, sp - MU * (-u))
                            if sp > 0:
                                wx, wy = gx * ns / sp, gy * ns / sp
                            else:
                                wx, wy = 0.0, 0.0
                vx, vy, wb = wx, wy, om
            if h > math.pi:
                h -= 2 * math.pi
            elif h <= -math.pi:
                h += 2 * math.pi
            pmax = 0.0
            for s in range(24):
                a = h + ANGLES[s]
                dx, dy = math.cos(a), math.sin(a)
                ox, oy = px + R_BODY * dx, py + R_BODY * dy
                best = math.inf
                for k in range(nb):
                    tmin, tmax = -math.inf, math.inf
                    if abs(dx) < 1e-12:
                        if not (boxes[k, 0] <= ox <= boxes[k, 2]):
                            tmin = math.inf
                    else:
                        t1, t2 = (boxes[k, 0] - ox) / dx, (boxes[k, 2] - ox) / dx
                        tmin, tmax = max(tmin, min(t1, t2)), min(tmax, max(t1, t2))
                    if abs(dy) < 1e-12:
                        if not (boxes[k, 1] <= oy <= boxes[k, 3]):
                            tmin = math.inf
                    else:
                        t1, t2 = (boxes[k, 1] - oy) / dy, (boxes[k, 3] - oy) / dy
                        tmin, tmax = max(tmin, min(t1, t2)), min(tmax, max(t1, t2))
                    if tmin <= tmax and tmin >= 0 and tmin < best:
                        best = tmin
                rd = 0.0
                if best <= RAY:
                    rd = 1.0 if best < NEAR else A_READ / (best + B_READ)
                rd = min(1.0, max(0.0, rd + noise * np.random.uniform(-1.0, 1.0)))
                b[s] = 1 if rd > THETA else 0
                pmax = max(pmax, rd)
            acc += (1 - pmax) * (1 - abs(bl - br)) * (bl + br) / 2
            pr = True
        nodes[r] = x
        pose[r, 0], pose[r, 1], pose[r, 2] = px, py, h
        vel[r, 0], vel[r, 1], vel[r, 2] = vx, vy, wb
        wheels[r, 0], wheels[r, 1] = bl, br
        bits[r] = b
        primed[r] = pr
        fsum[r] += acc
