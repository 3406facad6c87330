"""Take a bnjax robot back to ARGoS 3: the experiment file, a Lua controller that runs
MODEL.md's control step, the controller's per-step log, and a tick-by-tick comparison of
that log with a bnjax rollout.

What is written:
- `argos_experiment(arena, ...)`: an ARGoS 3 `.argos` XML file: the arena's boxes and
  cylinders, one foot-bot at the start pose, its `footbot_proximity` sensor (with the
  run's noise level), `differential_steering` actuator, the `dynamics2d` engine, 10 ticks
  per second and an experiment length of trials x ticks control steps.
- `lua_controller(network, coupling, nodes0, ...)`: the Lua script of that foot-bot. It
  embeds the network, the coupling and the initial node values, validates them in
  `init()`, and in `step()` does MODEL.md's control step with ARGoS's Lua API. In mode
  "adapt" it goes on adapting the coupling with the run's protocol, its random draws
  from `math.random` (or, `random="argos"`, ARGoS's per-robot `robot.random`) or from a
  global function `bnjax_random(lo, hi)` if one is set; `adapt_settings(protocol)` reads
  its settings from a protocol object, `controller_settings(text)` reads them back from a
  written controller.
- `readme_text(...)` and `write_export(...)`: the export directory's README, and all
  three files written at once.
- `read_log(path)` and `compare(log, record)`: the controller's optional per-step log
  read back, and compared with a bnjax `robot.Tick` record. `ExportReplay` is bnjax's
  side of an export, a stretch of ticks at a time; `import_log` replays a mode adapt log
  with the couplings it names (`log_couplings`) and checks its trial ends against the
  controller's protocol (`check_decisions`).
- Several robots per arena (`export_run` on a robot that shares its arena): the whole
  arena, `argos_experiment(..., poses=[...])` with foot-bots fb0.. in bnjax's robot order,
  each with its own controller, log and robot.npz (`robot_file`); `import_log` compares
  every robot's log with its part of the arena's `swarm.rollout` (`ArenaComparison`).

Steps and ticks (the offset, precisely). ARGoS's loop, per simulation step s = 1, 2, ...:
act (the command set in step s-1; none before step 1) -> physics -> sense -> the
controller's `step()`. The controller's step s therefore does, in MODEL.md's order:
readings R_s at the pose after step s's physics; f_s = fitness of R_s with the wheel bits
of command c_{s-1} (c_0 = both off); [adapt: the decision, when s is a multiple of T];
overwrite with the bits of R_s; synchronous update; new command c_s.
bnjax's tick t = 0, 1, ... (robot.py) draws the boundary one phase later: overwrite with
the bits of tick t-1's readings, update, command -> physics -> readings -> fitness; tick
0 has no previous readings, so no update and the command stays 0. Hence, for a bnjax
life started by `robot.init_state` at the exported pose, with the exported nodes:
  - ARGoS step s senses where bnjax tick s-1 ended: `Tick[s-1]`'s pos, heading,
    readings, bits and fitness are step s's; `Tick[s-1].wheels` is c_{s-1}, the command
    f_s uses (ARGoS step 1: the robot has not moved, f_1 = 0, as bnjax's tick 0);
  - ARGoS step s's control (overwrite, update, command c_s) is bnjax tick s's first
    phase: c_s = `Tick[s].wheels`, and the node values after step s are bnjax's after
    tick s;
  - trial j (0-based) is ARGoS steps jT+1 .. (j+1)T = bnjax ticks jT .. (j+1)T-1; the
    decision inside step (j+1)T, after f_{(j+1)T} and before the overwrite, is bnjax's
    decision between ticks (j+1)T-1 and (j+1)T.
A log row for step s is thus compared with `Tick[first_tick + s - 1]`.
Exactness holds from a state ARGoS can start in: standing still (zero carried velocity),
no previous readings (bnjax `primed = False`). A mid-life bnjax state (one of
`final.npz`'s) has a carried velocity and pending sensor bits that ARGoS cannot be given,
so its first steps differ; export from a life's start, or replay bnjax from
`robot.init_state` with the exported nodes and pose (what `compare` assumes).

Log format (CSV, one header block then one row per control step; `read_log` parses it):
    # bnjax-argos-log 1
    # mode=fixed dual=0 n=100 trial_ticks=1200 threshold=0.1 saturation=1 speed_cm_s=5 poses=1
    step,x,y,heading,r0,...,r23,b0,...,b23,wl,wr,f,cl,cr,event,trial,trial_fitness,best_fitness,q,coupling
- step: ARGoS control step s (1-based: the controller's own step counter).
- x, y, heading: the pose from `robot.positioning` (m, rad in (-pi, pi]); `nan` when the
  controller was exported without `log_poses`.
- r0..r23: `robot.proximity[i].value` for sensor i-1 (bnjax's 0-based sensor i), `%.17g`.
- b0..b23: the sensor bits (direct: r > threshold; dual: r <= threshold).
- wl, wr: ON bits of the command that moved the robot into this step's pose (c_{s-1}),
  the bits the fitness term uses; equal to bnjax's `Tick.wheels` of the same tick.
- f: the fitness term f_s (`%.17g`).
- cl, cr: ON bits of the new command c_s (`set_velocity(cl * V, cr * V)`, V in cm/s).
- event ... coupling: empty except on a trial's last step s = (j+1)T: event = `accept` /
  `reject` (mode adapt) or `trial` (mode fixed); trial = j (0-based); trial_fitness = the
  mean of f over the trial's T steps; best_fitness = the best after the decision (empty
  in mode fixed); q = sensors moved to make the next candidate (0: retest; empty in mode
  fixed); coupling = the coupling that feeds this step's overwrite onward (0-based node
  indices, space separated).
- tables (mechanism functions only, after coupling): empty except on a trial's last step,
  where it holds the truth tables the update uses from this step onward, as 0s and 1s:
  node 1's 2^k entries (entry x1 + 2 x2 + ...), then node 2's, ...
- outputs (mechanisms outputs and inputs_outputs only, after coupling): empty except on a
  trial's last step, where it holds the output nodes (left right, 0-based) from this step
  onward.
- inputs (mechanism structure only, after coupling): empty except on a trial's last step,
  where it holds the network's input links from this step onward: node 1's k input nodes
  (slot 1 first, the x1 of its table entry), then node 2's, ..., 0-based, space separated.

Random draws of mode "adapt", in this order, each `rand(lo, hi)` an integer uniform in
[lo, hi] (`math.random(lo, hi)`, or the global `bnjax_random(lo, hi)` when set): with
acceptance "anneal", a worse trial (f < best) at a temperature T > 0 first draws
u = rand(0, 2^23 - 1) and is accepted if u < exp((f - best) / T) 2^23; then
q = rand(q_min, q_max); then "distinct_uncoupled": for j = 1..q: k = rand(j, 24), swap
positions j and k of a sensor list that starts 1..24 (partial Fisher-Yates), sensor =
list[j], node = the rand(1, m)-th of the m allowed nodes not coupled now, in increasing
order; "with_replacement": for j = 1..q: sensor = rand(1, 24), node = the rand(1, m)-th
of the m allowed nodes (all n unless `exclude_outputs`: then exactly the released
controller's `math.random(1, N)`); mechanism "functions": for j = 1..q: node =
rand(1, n), entry = rand(1, 2^k), and that entry of the node's table flips; mechanism
"outputs": q = rand(1, 2), first = rand(1, 2) (1: left moves first), then for each of
the q moves: node = the rand(1, m)-th of the m nodes that are neither output now nor
(exclude_coupled) fed by a sensor; mechanism "structure": q = rand(q_min, q_max), then for
j = 1..q: node = rand(1, n), slot = rand(1, k), and that input link of the node moves to
the rand(1, m)-th of the m nodes that are not one of the node's inputs now (nor the node
itself unless self_loops), in increasing order; mechanism "inputs_outputs": u =
rand(0, 2^23 - 1), and if u < p_outputs 2^23 (p_outputs rounded to float32, so that the
outputs move with exactly the probability of bnjax's float32 uniform draw) the outputs
move as for mechanism "outputs" (never onto a node the best coupling feeds, with
exclude_outputs); then the sensors move as for "inputs", never onto the new outputs with
exclude_outputs; q counts both. Nothing is drawn after an accepted trial that improved
on the best (f > best) with retest.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import shlex
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Sequence
from decimal import Decimal
from pathlib import Path

import numpy as np

from bnjax.config import MAX_K  # the largest k (inputs per node) a network, and so a controller, has
from bnjax.constants import CONTACT_SLACK, FOOTBOT, footbot_at

#: File names inside an export directory.
EXPERIMENT_FILE = "experiment.argos"
CONTROLLER_FILE = "bn_controller.lua"
LOG_FILE = "bn_log.csv"
README_FILE = "README.md"
#: The exported robot in bnjax's own terms (network, arena, coupling, sensing fields), so
#: that `import-log` needs the export directory only, not the run it came from.
ROBOT_FILE = "robot.npz"


def robot_file(name: str, j: int) -> str:
    """Robot j's file of an arena export: `name` with `_<j>` before its suffix. An arena
    of several robots (`robot.count` > 1) holds one controller, log and robot file per
    robot (bn_controller_0.lua, bn_log_0.csv, robot_0.npz, ...)."""
    stem, dot, ext = name.rpartition(".")
    return f"{stem}_{j}.{ext}" if dot else f"{name}_{j}"


#: ARGoS's control rate for bnjax's dt = 0.1 s.
TICKS_PER_SECOND = 10
#: Why an experiment's random_seed is never 0: ARGoS reads 0 as "no seed" and seeds from
#: the clock (CSimulator::InitFramework, src/core/simulator/simulator.cpp).
ARGOS_SEED_ZERO = "ARGoS takes random_seed 0 to mean: seed from the clock"
#: Height (m) of the exported boxes and cylinders (the released file's walls).
OBSTACLE_HEIGHT = 0.2
#: Version of the log format (first header line).
LOG_VERSION = 1
NUM_SENSORS = FOOTBOT.num_sensors

_MODES = ("fixed", "adapt")
_PERTURBATIONS = ("distinct_uncoupled", "with_replacement")
_ACCEPTANCES = ("greater", "greater_equal", "anneal")
#: The annealing temperature's schedules (bnjax.acceptance, optax's).
_SCHEDULES = ("constant", "exponential", "cosine", "linear")
#: Where a mode adapt controller draws from (`lua_controller(random=)`).
RANDOM_SOURCES = ("math", "argos")
#: What a mode adapt controller perturbs (`lua_controller(mechanism=)`; bnjax.mechanisms' names).
MECHANISMS = ("inputs", "functions", "outputs", "structure", "inputs_outputs")
_START_POSE = (-1.25, 0.0, -math.pi / 2)  # robot.START_POSE (not imported: keeps this module off the JAX stack)


# ----------------------------------------------------------------------------- numbers
def _num(v) -> str:
    """A Python number as ARGoS reads it: shortest round-trip repr, integers without '.0'."""
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"cannot write the non-finite number {v} into an ARGoS file")
    return str(int(v)) if v.is_integer() and abs(v) < 1e15 else repr(v)


def _f32_decimal(v) -> Decimal:
    """The shortest decimal that rounds to the same float32 as v (bnjax's arena arrays are
    float32: 1.45f is written as 1.45, not 1.4500000476837158)."""
    return Decimal(np.format_float_positional(np.float32(v), unique=True, trim="-"))


def _dec(d: Decimal) -> str:
    s = format(d.normalize(), "f")
    return "0" if s in ("-0", "") else s


def _vec(*vals: str) -> str:
    return ",".join(vals)


# ----------------------------------------------------------------------------- .argos
def arena_elements(arena) -> tuple[list[dict], list[dict]]:
    """The arena's obstacles as ARGoS elements: (boxes, cylinders), each a list of dicts
    with decimal strings (`centre`, `size` / `radius`) and the float32 values they encode.

    Raises:
      ValueError naming the element (`box i`, `circle i`) that ARGoS cannot express: a
      non-positive or non-finite size or radius, or a batched arena.
    """
    lo = np.asarray(arena.box_lo)
    hi = np.asarray(arena.box_hi)
    cc = np.asarray(arena.circle_centre)
    cr = np.asarray(arena.circle_radius)
    if lo.ndim != 2 or hi.shape != lo.shape or cc.ndim != 2 or cr.ndim != 1:
        raise ValueError(f"arena must be a single arena (box_lo [nb, 2], circle_radius [nc]); got box_lo "
                         f"{lo.shape}, circle_radius {cr.shape}: export one robot's arena, not a batch")
    boxes = []
    for i in range(lo.shape[0]):
        if not (np.all(np.isfinite(lo[i])) and np.all(np.isfinite(hi[i]))):
            raise ValueError(f"box {i}: corners lo={lo[i].tolist()}, hi={hi[i].tolist()} are not finite")
        l0, l1 = _f32_decimal(lo[i, 0]), _f32_decimal(lo[i, 1])
        h0, h1 = _f32_decimal(hi[i, 0]), _f32_decimal(hi[i, 1])
        sx, sy = h0 - l0, h1 - l1
        if not (sx > 0 and sy > 0):
            raise ValueError(f"box {i}: size ({_dec(sx)}, {_dec(sy)}) m from lo={lo[i].tolist()}, hi={hi[i].tolist()}: "
                             "an ARGoS <box> needs a positive size along x and y")
        boxes.append({"index": i, "centre": (_dec((l0 + h0) / 2), _dec((l1 + h1) / 2)), "size": (_dec(sx), _dec(sy)),
                      "lo": lo[i].astype(np.float64), "hi": hi[i].astype(np.float64)})
    cylinders = []
    for i in range(cr.shape[0]):
        if not (np.all(np.isfinite(cc[i])) and np.isfinite(cr[i]) and cr[i] > 0):
            raise ValueError(f"circle {i}: centre {cc[i].tolist()}, radius {float(cr[i])}: an ARGoS <cylinder> needs a "
                             "finite centre and a positive radius")
        cylinders.append({"index": i, "centre": (_dec(_f32_decimal(cc[i, 0])), _dec(_f32_decimal(cc[i, 1]))),
                          "radius": _dec(_f32_decimal(cr[i])), "c": cc[i].astype(np.float64), "r": float(cr[i])})
    return boxes, cylinders


def experiment_length(trials: int, ticks: int, ticks_per_second: int = TICKS_PER_SECOND) -> str:
    """The `length` attribute (s) for trials x ticks control steps, checked against how
    ARGoS turns it back into steps (`UInt32(length * ticks_per_second)`, a truncation)."""
    for name, v in (("trials", trials), ("ticks", ticks)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{name} = {v!r}: must be a positive integer")
    total = int(trials) * int(ticks)
    s = _dec(Decimal(total) / Decimal(ticks_per_second))
    if int(float(s) * ticks_per_second) != total:
        raise ValueError(f"length {s} s would run {int(float(s) * ticks_per_second)} steps in ARGoS, not {total}")
    return s


def _check_start_pose(pose, boxes, cylinders, radius):
    """Refuse a start pose more than CONTACT_SLACK (1 mm, as `robot.check_pose`) inside an
    obstacle. ARGoS itself places an entity at its XML position without a collision check
    (only `<distribute>` checks); a body deeper inside was put there, not pushed against
    it: no bnjax trajectory starts that way."""
    from bnjax.config import free_clearance

    x, y = float(pose[0]), float(pose[1])
    rects = [((b["lo"][0] + b["hi"][0]) / 2, (b["lo"][1] + b["hi"][1]) / 2, b["hi"][0] - b["lo"][0],
              b["hi"][1] - b["lo"][1]) for b in boxes]
    d, j = free_clearance(x, y, rects, [(c["c"][0], c["c"][1], c["r"]) for c in cylinders])
    if d >= radius - CONTACT_SLACK:
        return
    if j < len(boxes):
        b = boxes[j]
        raise ValueError(f"start pose ({x}, {y}): the foot-bot's body (radius {radius} m) overlaps box "
                         f"{b['index']} (lo={b['lo'].tolist()}, hi={b['hi'].tolist()}) by more than 1 mm")
    c = cylinders[j - len(boxes)]
    raise ValueError(f"start pose ({x}, {y}): the foot-bot's body (radius {radius} m) overlaps circle "
                     f"{c['index']} (centre {c['c'].tolist()}, radius {c['r']}) by more than 1 mm")


def _arena_box(boxes, cylinders, poses, radius, size, center, height):
    if size is not None:
        size = tuple(float(v) for v in size)
        if len(size) != 3 or not all(math.isfinite(v) and v > 0 for v in size):
            raise ValueError(f"arena_size = {size}: must be three finite positive lengths (m)")
        if center is None:
            center = (0.0, 0.0, size[2] / 2)
        return size, tuple(float(v) for v in center)
    xs = [float(q[0]) + s * radius for q in poses for s in (-1, 1)]
    ys = [float(q[1]) + s * radius for q in poses for s in (-1, 1)]
    for b in boxes:
        xs += [b["lo"][0], b["hi"][0]]
        ys += [b["lo"][1], b["hi"][1]]
    for c in cylinders:
        xs += [c["c"][0] - c["r"], c["c"][0] + c["r"]]
        ys += [c["c"][1] - c["r"], c["c"][1] + c["r"]]
    # round outwards to the centimetre so that every entity lies inside
    x0, x1 = math.floor(min(xs) * 100 + 1e-6) / 100, math.ceil(max(xs) * 100 - 1e-6) / 100
    y0, y1 = math.floor(min(ys) * 100 + 1e-6) / 100, math.ceil(max(ys) * 100 - 1e-6) / 100
    return (round(x1 - x0, 6), round(y1 - y0, 6), float(height)), (round((x0 + x1) / 2, 6), round((y0 + y1) / 2, 6),
                                                                   float(height) / 2)


def argos_experiment(arena, *, trials: int, ticks: int, pose=_START_POSE, noise: float = 0.01,
                     script: str = CONTROLLER_FILE, controller_id: str = "bn", positioning: bool = False,
                     visualization: bool = False, random_seed: int | None = None, arena_size=None,
                     arena_center=None, arena_height: float = 1.0, obstacle_height: float = OBSTACLE_HEIGHT,
                     robot_radius: float = FOOTBOT.radius, poses=None, scripts=None, reach: float = 0.0) -> str:
    """The ARGoS 3 experiment file (`.argos` XML) of one foot-bot in `arena`, or of
    several (`poses`).

    Args:
      arena: a single `bnjax.arena.Arena` (boxes `<box>`, circles `<cylinder>`, all
        `movable="false"`, in the arena's order, so dynamics2d sees them in the same order).
      trials, ticks: E and T; `length` = E * T / 10 s, i.e. E * T control steps.
      pose: start (x, y, heading) in m and rad; written as `position="x,y,0"` and
        `orientation="deg,0,0"` (ARGoS's Euler angles, degrees around Z first).
      noise: half-width of the proximity readings' uniform noise (`noise_level`).
      script: path of the Lua controller as ARGoS will open it (relative to the
        directory `argos3` runs in).
      positioning: add `<positioning implementation="default"/>`, which the controller
        needs to log poses (`lua_controller(..., log_poses=True)`).
      visualization: include a `<visualization>` (qt-opengl) element; otherwise it is
        there as a comment, and ARGoS runs headless.
      random_seed: ARGoS's `random_seed` (the reading noise); None: ARGoS picks one.
      arena_size, arena_center: the `<arena>` box (m); default: the bounding box of every
        obstacle and the robot, rounded out to the centimetre (3.1 x 3.1 m for
        `paper_arena()`, whose walls the released file lets stick 5 cm out of its 3 x 3 m
        arena; pass arena_size=(3, 3, 1) for the released file's numbers).
      poses, scripts: several robots in one arena (M >= 1 poses, in bnjax's robot order;
        `pose`, `script` unused): foot-bot `fb<j>` at poses[j], driven by its own
        controller `<controller_id><j>` whose script is scripts[j] (default
        `robot_file(CONTROLLER_FILE, j)`). ARGoS adds the arena's entities in the file's
        order (`CSpace::Init` iterates the `<arena>` children in order; argos3
        src/core/simulator/space/space.cpp), so fb<j> is bnjax's robot j, the order
        bnjax's contact solver uses (docs/model.md).
      reach: how far (m) a robot may drive from its start pose in the experiment: the
        default `<arena>` box then holds every pose +- (radius + reach). For an arena
        without walls (`export_run` gives wheel speed x the experiment's length): ARGoS
        stops with a fatal error ("out of bounds") when a robot leaves its `<arena>`.
    Raises:
      ValueError naming the element that ARGoS cannot express, a start pose that
      overlaps an obstacle by more than CONTACT_SLACK (1 mm; a robot in contact overlaps
      by a fraction of that), or two robots' bodies that overlap by more than that.
    """
    for name, v in (("arena_height", arena_height), ("obstacle_height", obstacle_height),
                    ("robot_radius", robot_radius)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                or not (math.isfinite(float(v)) and float(v) > 0):
            raise ValueError(f"{name} = {v!r}: must be a finite length > 0 (m)")
    boxes, cylinders = arena_elements(arena)
    several = poses is not None
    if several:
        poses = [tuple(p) for p in poses]
        if not poses:
            raise ValueError("poses = []: give at least one robot's pose")
        scripts = list(scripts) if scripts is not None else [robot_file(CONTROLLER_FILE, j) for j in range(len(poses))]
        if len(scripts) != len(poses):
            raise ValueError(f"scripts: {len(scripts)} controller scripts for {len(poses)} poses")
        robots = [(q, sc, f"{controller_id}{j}") for j, (q, sc) in enumerate(zip(poses, scripts))]
    else:
        robots = [(pose, script, controller_id)]
    for j, (q, _, _) in enumerate(robots):
        if len(q) != 3 or not all(math.isfinite(float(v)) for v in q):
            name = f"poses[{j}]" if several else "pose"
            raise ValueError(f"{name} = {q!r}: must be (x, y, heading) finite numbers (m, m, rad)")
    if not (math.isfinite(float(noise)) and 0 <= float(noise) <= 1):
        raise ValueError(f"noise = {noise!r}: the noise level must lie in [0, 1]")
    for q, _, _ in robots:
        _check_start_pose(q, boxes, cylinders, robot_radius)
    for a in range(len(robots)):
        for b in range(a + 1, len(robots)):
            (qa, _, _), (qb, _, _) = robots[a], robots[b]
            gap = math.hypot(float(qa[0]) - float(qb[0]), float(qa[1]) - float(qb[1])) - 2 * robot_radius
            if gap < -CONTACT_SLACK:
                raise ValueError(f"poses[{a}] and poses[{b}]: the two foot-bots' bodies (radius {robot_radius} m) "
                                 f"overlap by {-gap:.4g} m, more than 1 mm")
    length = experiment_length(trials, ticks)
    if not (math.isfinite(float(reach)) and float(reach) >= 0):
        raise ValueError(f"reach = {reach!r}: must be a finite distance >= 0 (m)")
    size, center = _arena_box(boxes, cylinders, [q for q, _, _ in robots], robot_radius + float(reach), arena_size,
                              arena_center, arena_height)
    h = _dec(Decimal(repr(float(obstacle_height))))
    hz = _num(0)

    root = ET.Element("argos-configuration")
    who = f"{len(robots)} foot-bots" if several else "one foot-bot"
    root.append(ET.Comment(f" Generated by bnjax.export: {who}, {trials} trials x {ticks} ticks. "))
    fw = ET.SubElement(root, "framework")
    ET.SubElement(fw, "system", threads="0")
    exp = {"length": length, "ticks_per_second": str(TICKS_PER_SECOND)}
    if random_seed is not None:
        if isinstance(random_seed, bool) or not isinstance(random_seed, (int, np.integer)) \
                or not 1 <= random_seed < 2**32:
            raise ValueError(f"random_seed = {random_seed!r}: must be an integer in [1, 2^32) ({ARGOS_SEED_ZERO})")
        exp["random_seed"] = str(int(random_seed))
    ET.SubElement(fw, "experiment", exp)

    ctrls = ET.SubElement(root, "controllers")
    for _, sc, cid in robots:
        lua = ET.SubElement(ctrls, "lua_controller", id=cid)
        act = ET.SubElement(lua, "actuators")
        ET.SubElement(act, "differential_steering", implementation="default")
        sens = ET.SubElement(lua, "sensors")
        ET.SubElement(sens, "footbot_proximity", {"implementation": "default", "show_rays": "false",
                                                  "noise_level": _num(noise)})
        if positioning:
            ET.SubElement(sens, "positioning", implementation="default")
        ET.SubElement(lua, "params", script=sc)

    ar = ET.SubElement(root, "arena", size=_vec(*map(_num, size)), center=_vec(*map(_num, center)))
    for b in boxes:
        el = ET.SubElement(ar, "box", id=f"box{b['index']}", size=_vec(*b["size"], h), movable="false")
        ET.SubElement(el, "body", position=_vec(*b["centre"], hz), orientation="0,0,0")
    for c in cylinders:
        el = ET.SubElement(ar, "cylinder", id=f"cylinder{c['index']}", radius=c["radius"], height=h,
                           movable="false")
        ET.SubElement(el, "body", position=_vec(*c["centre"], hz), orientation="0,0,0")
    for j, (q, _, cid) in enumerate(robots):
        fb = ET.SubElement(ar, "foot-bot", id=f"fb{j}")
        ET.SubElement(fb, "body", position=_vec(_num(q[0]), _num(q[1]), hz),
                      orientation=_vec(_num(math.degrees(float(q[2]))), "0", "0"))
        ET.SubElement(fb, "controller", config=cid)

    pe = ET.SubElement(root, "physics_engines")
    ET.SubElement(pe, "dynamics2d", id="dyn2d")
    ET.SubElement(root, "media")  # ARGoS requires the element, even empty
    cam = (f'<qt-opengl><camera><placements><placement index="0" position="0,0,{_num(max(size[:2]) * 1.3)}" '
           f'look_at="0,0,0" up="1,0,0" lens_focal_length="20"/></placements></camera></qt-opengl>')
    if visualization:
        root.append(ET.fromstring(f"<visualization>{cam}</visualization>"))
    else:
        root.append(ET.Comment(f" To watch the robot, replace this comment by <visualization>{cam}</visualization> "))
    ET.indent(root, space="  ")
    return '<?xml version="1.0" ?>\n' + ET.tostring(root, encoding="unicode") + "\n"


# ----------------------------------------------------------------------------- Lua
def _lua_str(s: str) -> str:
    out = ['"']
    for ch in s:
        o = ord(ch)
        if ch in '"\\':
            out.append("\\" + ch)
        elif 32 <= o < 127:
            out.append(ch)
        else:
            out.extend(f"\\{b:03d}" for b in ch.encode("utf-8"))
    return "".join(out) + '"'


def _lua_num(v: float) -> str:
    v = float(v)
    if math.isnan(v):
        raise ValueError("NaN cannot be embedded in the controller")
    if math.isinf(v):
        return "math.huge" if v > 0 else "-math.huge"
    return repr(v)


def _lua_rows(a: np.ndarray) -> str:
    return "{\n" + "\n".join("{" + ",".join(map(str, row)) + "}," for row in a.tolist()) + "\n}"


def _lua_list(a) -> str:
    return "{" + ",".join(str(int(v)) for v in np.asarray(a).ravel().tolist()) + "}"


def _node_indices(name, a, n, size=NUM_SENSORS) -> np.ndarray:
    a = np.asarray(a)
    if a.shape != (size,) or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{name} must be {size} integer node indices, got shape {a.shape} dtype {a.dtype}")
    bad = a[(a < 0) | (a >= n)]
    if bad.size:
        raise ValueError(f"{name} maps a sensor to node {int(bad[0])}; nodes are 0..{n - 1}")
    return a.astype(np.int64)


def adapt_settings(protocol) -> dict:
    """The adapt-mode keywords of `lua_controller` read from a protocol object.

    Duck-typed, so that it follows the protocol's shape: reads `ticks`, `retest`, the
    acceptance rule (`protocol.acceptance.rule`, or `protocol.acceptance` as a string) and
    the sensor-rewiring fields (`protocol.mechanism.perturbation / q_min / q_max /
    exclude_outputs`, or the same names on the protocol itself); for a `Functions`
    mechanism (truth-table flips), its q_min and q_max and mechanism = "functions"; for
    `Outputs`, its exclude_coupled and mechanism = "outputs"; for `Structure` (link
    rewiring), its q_min, q_max, self_loops and mechanism = "structure"; for
    `InputsOutputs`, the sensor-rewiring fields, p_outputs and mechanism =
    "inputs_outputs". Annealed acceptance (rule "anneal") adds its schedule, schedule_steps
    and schedule_rate; the robot's temperature T0 and the epochs done are the run's, not
    the protocol's (`export_run` adds them).
    Raises:
      ValueError for what the Lua controller does not implement (a mechanism of the user's
      own without sensor rewiring's fields; an acceptance rule other than bnjax's), naming
      the field.
    """
    mech = getattr(protocol, "mechanism", protocol)
    acc = getattr(protocol, "acceptance", "greater")
    rule = getattr(acc, "rule", acc)
    if rule not in _ACCEPTANCES:
        raise ValueError(f"protocol.acceptance = {rule!r}: the Lua controller implements {list(_ACCEPTANCES)}")
    common = {"ticks": int(protocol.ticks), "acceptance": rule, "retest": bool(protocol.retest)}
    if rule == "anneal":
        missing = [f for f in ("schedule", "steps", "rate") if not hasattr(acc, f)]
        if missing:
            raise ValueError(f"protocol.acceptance = {acc!r}: annealing needs its schedule, steps and rate "
                             f"(bnjax.acceptance.Acceptance); missing {', '.join(missing)}")
        common.update(schedule=str(acc.schedule), schedule_steps=int(acc.steps), schedule_rate=float(acc.rate))
    if type(mech).__name__ == "Functions":
        return {**common, "mechanism": "functions", "q_min": int(mech.q_min), "q_max": int(mech.q_max)}
    if type(mech).__name__ == "Outputs":
        return {**common, "mechanism": "outputs", "exclude_coupled": bool(mech.exclude_coupled)}
    if type(mech).__name__ == "Structure":
        return {**common, "mechanism": "structure", "q_min": int(mech.q_min), "q_max": int(mech.q_max),
                "self_loops": bool(mech.self_loops)}
    missing = [f for f in ("perturbation", "q_min", "q_max", "exclude_outputs") if not hasattr(mech, f)]
    if missing:
        raise ValueError(f"protocol.mechanism = {mech!r}: the Lua controller implements bnjax's mechanisms "
                         f"({', '.join(MECHANISMS)}) only (a mechanism with sensor rewiring's fields "
                         "perturbation, q_min, q_max, exclude_outputs is exported as 'inputs')")
    rewiring = {"perturbation": mech.perturbation, "q_min": int(mech.q_min), "q_max": int(mech.q_max),
                "exclude_outputs": bool(mech.exclude_outputs)}
    if type(mech).__name__ == "InputsOutputs":
        return {**common, "mechanism": "inputs_outputs", **rewiring, "p_outputs": float(mech.p_outputs)}
    return {**common, **rewiring}


def lua_controller(network, coupling, nodes0=None, *, dual: bool = False, mode: str = "fixed", ticks: int = 1200,
                   perturbation: str = "distinct_uncoupled", q_min: int = 1, q_max: int = 6,
                   exclude_outputs: bool = True, acceptance: str = "greater", retest: bool = False,
                   best_fitness: float = -math.inf, best_coupling=None, saturation: float = 1.0,
                   threshold: float = FOOTBOT.threshold, wheel_speed: float = FOOTBOT.wheel_speed,
                   log_path: str | None = None, log_poses: bool = False, seed: int | None = None,
                   random: str = "math", mechanism: str = "inputs", exclude_coupled: bool = True,
                   self_loops: bool = False, p_outputs: float = 0.5, temperature: float = 0.0,
                   schedule: str = "constant", schedule_steps: int = 1200, schedule_rate: float = 0.5,
                   epoch0: int = 0, check_angles: bool = True) -> str:
    """The Lua controller (ARGoS 3 `lua_controller`, Lua 5.1 to 5.4) of one robot.

    Args:
      network: a single `BooleanNetwork` (any k in 1..5; embedded with 1-based input
        indices; k = 3 unrolls the table lookup).
      coupling: int[24] node fed by each sensor (0-based, as in bnjax).
      nodes0: uint8[n] initial node values (default all 0, a life's start).
      dual: dual encoding (bit = reading <= threshold; a wheel is ON where its node is 0).
      mode: "fixed" (the coupling never changes; the trial fitness is still logged every
        T steps) or "adapt" (go on adapting with the settings below).
      ticks: T, control steps per trial.
      perturbation, q_min, q_max, exclude_outputs: the sensor rewiring of mode adapt
        ("distinct_uncoupled" or "with_replacement", bnjax's `mechanisms.rewire_sensors`;
        the draws are the module doc's).
      acceptance: "greater" (f > best), "greater_equal" (f >= best) or "anneal"
        (bnjax.acceptance's simulated annealing: f >= best, or a worse trial with
        probability exp((f - best) / T), T = the optax `schedule` ("constant",
        "exponential", "cosine", "linear") from `temperature` T0 with `schedule_steps`
        and `schedule_rate`, at epoch `epoch0` + the trials this controller has decided;
        computed in double; the uniform draw is an integer below p 2^23, bnjax's float32
        uniform's 2^23 steps). An "anneal" controller goes on from the run's `epoch0`
        epochs, as its best so far does.
      retest: after an acceptance that improves on the best (f > best; an accepted tie
        of "greater_equal" does not), the next trial tests the same coupling again, as
        `adaptation.decide` does.
      best_fitness: the best trial fitness so far (the protocol's initial best, -inf or
        0, at a life's start). best_coupling: the best coupling so far (default `coupling`).
      `adapt_settings(protocol)` gives ticks .. retest from a protocol object.
      saturation: readings above it count as 1 in p_max (1.0: off).
      threshold: binarisation threshold theta. wheel_speed: speed of an ON wheel (m/s),
        sent to `robot.wheels.set_velocity` in cm/s (x 100).
      log_path: write the per-step log (module doc) to this file (relative to the
        directory ARGoS runs in); None: no log.
      log_poses: log x, y, heading from `robot.positioning` (needs the positioning sensor:
        `argos_experiment(..., positioning=True)`).
      seed: call `math.randomseed(seed)` in init() and reset() (mode adapt's draws).
      random: where mode adapt's draws come from (`RANDOM_SOURCES`): "math", Lua's
        `math.random`, as the authors' released controller draws. Under Lua 5.3, the
        version ARGoS 3 is built with, that is the C library's `random()`, one generator
        for the whole process that nothing reseeds: every ARGoS run draws the same
        perturbations whatever its `random_seed`, and the robots of a shared arena take
        turns on it (under Lua 5.4 each Lua state seeds its own from the clock, so runs
        differ and cannot be repeated). "argos": ARGoS's `robot.random.uniform_int`, each
        robot's own generator, which ARGoS seeds from the experiment's `random_seed`
        (`argos_experiment(random_seed=)`), so runs differ by their seed and repeat with
        it. A "math" controller's text is as it was before the option; "argos" adds
        `random = "argos"` to the data block and the draw and its check to the script.
      mechanism: what mode adapt perturbs (`MECHANISMS`): "inputs" (sensor rewiring:
        perturbation .. exclude_outputs above) or "functions" (`mechanisms.Functions`: the
        coupling stays, and q ~ U{q_min..q_max} truth-table entries of the best tables are
        flipped, each a uniform node then a uniform entry of its table; each trial end
        logs the candidate's tables), or "outputs" (`mechanisms.Outputs`: the coupling
        stays, and one or both output nodes of the best pair move, never onto a
        sensor-fed node with `exclude_coupled`; each trial end logs the candidate's
        outputs), or "structure" (`mechanisms.Structure`: the coupling and tables stay, and
        q ~ U{q_min..q_max} times an input link of a uniform node's uniform slot moves to
        a node that is not one of its inputs, nor itself unless `self_loops`; each trial
        end logs the candidate's links), or "inputs_outputs" (`mechanisms.InputsOutputs`:
        with probability `p_outputs` the outputs move as for "outputs", never onto a node
        the best coupling feeds with `exclude_outputs`, then sensors move as for
        "inputs", never onto the new outputs with `exclude_outputs`; q counts both; each
        trial end logs the outputs too). An "inputs" controller's text is as it was
        before the option.
      check_angles: init() checks that `robot.proximity[i].angle` is pi/24 + (i-1) pi/12
        (mod 2 pi), i.e. that ARGoS's sensor order is bnjax's.
    Returns:
      The script's text. Its `init()` validates the embedded data and the robot's devices
      and calls `error("bnjax controller: ...")` naming what is wrong.
    Raises:
      ValueError naming the argument that cannot be exported.
    """
    inputs = np.asarray(network.inputs)
    if inputs.ndim != 2 or not 1 <= inputs.shape[1] <= MAX_K:
        raise ValueError(f"network.inputs must be [n, k] with k in 1..{MAX_K} (one unbatched network), got "
                         f"{inputs.shape}")
    n, k = inputs.shape
    tables = network.truth_tables().astype(np.int64)
    outputs = np.asarray(network.outputs).astype(np.int64)
    if tables.shape != (n, 2**k) or outputs.shape != (2,):
        raise ValueError(f"network tables {tables.shape} / outputs {outputs.shape}: expected ({n}, {2**k}) / (2,)")
    coupling = _node_indices("coupling", coupling, n)
    best_coupling = coupling if best_coupling is None else _node_indices("best_coupling", best_coupling, n)
    nodes0 = np.zeros(n, np.int64) if nodes0 is None else np.asarray(nodes0)
    if nodes0.shape != (n,) or not np.isin(nodes0, (0, 1)).all():
        raise ValueError(f"nodes0 must be {n} values in {{0, 1}}, got shape {nodes0.shape}")
    if mode not in _MODES:
        raise ValueError(f"mode = {mode!r}; allowed: {list(_MODES)}")
    if isinstance(ticks, bool) or not isinstance(ticks, (int, np.integer)) or ticks < 1:
        raise ValueError(f"ticks = {ticks!r}: the trial length must be an integer >= 1")
    for name, v in (("saturation", saturation), ("threshold", threshold)):
        if not (isinstance(v, (int, float, np.floating)) and math.isfinite(float(v))):
            raise ValueError(f"{name} = {v!r}: must be a finite number")
    if not (math.isfinite(float(wheel_speed)) and wheel_speed > 0):
        raise ValueError(f"wheel_speed = {wheel_speed!r}: must be positive (m/s)")
    if perturbation not in _PERTURBATIONS:
        raise ValueError(f"perturbation = {perturbation!r}; allowed: {list(_PERTURBATIONS)}")
    if acceptance not in _ACCEPTANCES:
        raise ValueError(f"acceptance = {acceptance!r}; allowed: {list(_ACCEPTANCES)}")
    if acceptance == "anneal":
        if not (isinstance(temperature, (int, float, np.floating)) and math.isfinite(float(temperature))
                and temperature >= 0):
            raise ValueError(f"temperature = {temperature!r}: the annealing temperature T0 must be a finite number "
                             ">= 0")
        if schedule not in _SCHEDULES:
            raise ValueError(f"schedule = {schedule!r}; allowed: {list(_SCHEDULES)}")
        if isinstance(schedule_steps, bool) or not isinstance(schedule_steps, (int, np.integer)) or schedule_steps < 1:
            raise ValueError(f"schedule_steps = {schedule_steps!r}: must be an integer >= 1")
        if not (isinstance(schedule_rate, (int, float, np.floating)) and 0.0 <= float(schedule_rate) <= 1.0):
            raise ValueError(f"schedule_rate = {schedule_rate!r}: must lie in [0, 1]")
        if isinstance(epoch0, bool) or not isinstance(epoch0, (int, np.integer)) or epoch0 < 0:
            raise ValueError(f"epoch0 = {epoch0!r}: the epochs done before must be an integer >= 0")
    if not (isinstance(q_min, (int, np.integer)) and isinstance(q_max, (int, np.integer)) and 0 <= q_min <= q_max):
        raise ValueError(f"q_min, q_max = {q_min!r}, {q_max!r}: need integers 0 <= q_min <= q_max")
    if mechanism not in MECHANISMS:
        raise ValueError(f"mechanism = {mechanism!r}; allowed: {list(MECHANISMS)}")
    if mechanism != "inputs" and mode != "adapt":
        raise ValueError(f"mechanism = {mechanism!r}: only mode 'adapt' perturbs (mode {mode!r} is fixed)")
    if mechanism in ("inputs", "inputs_outputs") and perturbation == "distinct_uncoupled" and q_max > NUM_SENSORS:
        raise ValueError(f"q_max = {q_max}: distinct_uncoupled moves at most {NUM_SENSORS} sensors")
    if not isinstance(self_loops, (bool, np.bool_)):
        raise ValueError(f"self_loops = {self_loops!r}: must be True or False")
    if not (isinstance(p_outputs, (int, float, np.floating)) and 0.0 <= float(p_outputs) <= 1.0):
        raise ValueError(f"p_outputs = {p_outputs!r}: must be a probability in [0, 1]")
    if math.isnan(float(best_fitness)):
        raise ValueError("best_fitness = nan: must be a number (-inf allowed)")
    if random not in RANDOM_SOURCES:
        raise ValueError(f"random = {random!r}; allowed: {list(RANDOM_SOURCES)}")
    if random == "argos" and seed is not None:
        raise ValueError(f"seed = {seed!r} seeds math.random; with random = 'argos' the draws come from "
                         "robot.random, which ARGoS seeds from the experiment's random_seed: give seed = None")
    fields = {
        "n": str(n), "k": str(k), "mode": _lua_str(mode), "dual": "true" if dual else "false",
        "threshold": _lua_num(threshold), "saturation": _lua_num(saturation), "speed": _lua_num(wheel_speed * 100.0),
        "trial_ticks": str(int(ticks)), "check_angles": "true" if check_angles else "false",
        "log_path": "nil" if log_path is None else _lua_str(str(log_path)),
        "log_poses": "true" if log_poses else "false",
        "seed": "nil" if seed is None else str(int(seed)),
        "perturbation": _lua_str(perturbation), "q_min": str(int(q_min)), "q_max": str(int(q_max)),
        "exclude_outputs": "true" if exclude_outputs else "false", "acceptance": _lua_str(acceptance),
        "retest": "true" if retest else "false", "best_fitness": _lua_num(best_fitness),
    }
    if random != "math":  # a math.random controller keeps the text it had before the option
        fields["random"] = _lua_str(random)
    if mechanism != "inputs":  # so does a sensor-rewiring one
        fields["mechanism"] = _lua_str(mechanism)
    if mechanism == "outputs":
        fields["exclude_coupled"] = "true" if exclude_coupled else "false"
    if mechanism == "structure":
        fields["self_loops"] = "true" if self_loops else "false"
    if mechanism == "inputs_outputs":  # rounded as bnjax compares it with its float32 uniform draw
        fields["p_outputs"] = _lua_num(float(np.float32(p_outputs)))
    if acceptance == "anneal":  # T0 and the rate as bnjax holds them (float32)
        fields.update(temperature=_lua_num(float(np.float32(temperature))), schedule=_lua_str(schedule),
                      schedule_steps=str(int(schedule_steps)), schedule_rate=_lua_num(float(np.float32(schedule_rate))),
                      epoch0=str(int(epoch0)))
    lines = ["BNJAX = {"]
    lines += [f"  {k} = {v}," for k, v in fields.items()]
    lines.append(f"  outputs = {_lua_list(outputs + 1)},  -- left, right wheel (1-based)")
    lines.append(f"  coupling = {_lua_list(coupling + 1)},  -- node fed by robot.proximity[i] (1-based)")
    lines.append(f"  best_coupling = {_lua_list(best_coupling + 1)},")
    lines.append(f"  nodes0 = {_lua_list(nodes0)},")
    lines.append(f"  inputs = {_lua_rows(inputs.astype(np.int64) + 1)},  -- 1-based input nodes of node i")
    entry = "1 + x1 + 2 x2 + 4 x3" if k == 3 else "1 + " + " + ".join(
        f"{2**j} x{j + 1}" if j else "x1" for j in range(k))
    lines.append(f"  tables = {_lua_rows(tables)},  -- entry {entry}")
    lines.append("}")
    return _lua_template(k, random, mechanism, acceptance).replace("--@DATA@--", "\n".join(lines))


#: The k = 3 template's lines that `_lua_template` rewrites for another k (every exported
#: k = 3 controller stays as it was): the three inputs unrolled, tables of 8 entries.
_K3_LINES = {
    "local I1, I2, I3, TB, TT, OUT_L, OUT_R": "local IN, TB, TT, OUT_L, OUT_R",
    'if B.k ~= 3 then fail("k = " .. tostring(B.k) .. ": only k = 3 inputs per node are supported") end':
        'if B.k ~= @K@ then fail("k = " .. tostring(B.k) .. ": this controller was written for k = @K@ inputs per '
        'node") end',
    'check_list("inputs[" .. i .. "]", B.inputs[i], 3, 1, N)': 'check_list("inputs[" .. i .. "]", B.inputs[i], @K@, 1, N)',
    'check_list("tables[" .. i .. "]", B.tables[i], 8, 0, 1)': 'check_list("tables[" .. i .. "]", B.tables[i], @W@, 0, 1)',
    "  I1, I2, I3, TB, TT = {}, {}, {}, {}, {}": "  IN, TB, TT = {}, {}, {}",
    "    I1[i], I2[i], I3[i] = inp[1], inp[2], inp[3]\n    TB[i] = (i - 1) * 8 + 1\n"
    "    for j = 1, 8 do TT[(i - 1) * 8 + j] = tab[j] end":
        "    IN[i] = {}\n    for j = 1, @K@ do IN[i][j] = inp[j] end\n    TB[i] = (i - 1) * @W@ + 1\n"
        "    for j = 1, @W@ do TT[(i - 1) * @W@ + j] = tab[j] end",
    "  for i = 1, N do y[i] = TT[TB[i] + x[I1[i]] + 2 * x[I2[i]] + 4 * x[I3[i]]] end":
        "  for i = 1, N do\n    local inp, e = IN[i], 0\n    for j = @K@, 1, -1 do e = 2 * e + x[inp[j]] end"
        "  -- entry x1 + 2 x2 + ...\n    y[i] = TT[TB[i] + e]\n  end",
}


#: The template's lines that `_lua_template` rewrites for random = "argos" (a "math"
#: controller stays as it was): the draws from ARGoS's robot.random, checked in init().
_ARGOS_RANDOM_LINES = {
    "-- The random draws of mode adapt come from math.random, or from a global function":
        "-- The random draws of mode adapt come from ARGoS's robot.random (this robot's own generator,\n"
        "-- seeded from the experiment's random_seed), or from a global function",
    "local function rand_int(lo, hi)\n  local g = bnjax_random or math.random":
        "-- robot.random.uniform_int(lo, hi + 1) maps a 32-bit draw onto lo .. hi + 1, and gives hi + 1 only for\n"
        "-- the largest draw (probability 2^-32): that one is drawn again.\n"
        "local function argos_random(lo, hi)\n  local v\n"
        "  repeat v = floor(robot.random.uniform_int(lo, hi + 1)) until v <= hi\n  return v\nend\n\n"
        "local function rand_int(lo, hi)\n  local g = bnjax_random or argos_random",
    '  if B.seed ~= nil and not is_int(B.seed) then fail("seed = " .. tostring(B.seed) .. ": must be an integer or nil") end':
        '  if B.seed ~= nil and not is_int(B.seed) then fail("seed = " .. tostring(B.seed) .. ": must be an integer or nil") end\n'
        '  check_choice("random", B.random, {"argos"})\n'
        '  if B.mode == "adapt" and bnjax_random == nil and not (type(robot) == "table" and type(robot.random) == "table"\n'
        '      and type(robot.random.uniform_int) == "function") then\n'
        '    fail("random = argos: robot.random.uniform_int is missing (ARGoS 3 gives every Lua controller robot.random)")\n'
        '  end',
}


def _rewrite(t: str, lines: dict, subs: dict) -> str:
    for old, new in lines.items():
        if t.count(old) != 1:
            raise AssertionError(f"the Lua template no longer holds {old!r} once")
        for a, b in subs.items():
            new = new.replace(a, b)
        t = t.replace(old, new)
    return t


#: The template's lines that the mechanisms' rewrites below start from (each is found
#: once in the template: `_rewrite` checks it).
_AT_DOC = "-- nodes update synchronously; the output nodes set the wheels (ON = speed cm/s)."
_AT_LOCALS = "local cand, best, best_f      -- coupling under test, best coupling, its trial fitness"
_AT_CHECKS = '    if B.perturbation == "distinct_uncoupled" and B.q_max > S then'
_AT_OUTPUTS = "  OUT_L, OUT_R = B.outputs[1], B.outputs[2]"
_AT_TRIAL_END = "-- The end of a trial (its last step's fitness included): decide, and return the event."
_AT_DECISION = ("  if accept then\n    best = copy(cand)\n    best_f = tf\n  end\n  local q = 0\n"
                "  if not (improved and B.retest) then\n    cand = copy(best)\n    q = perturb(cand)\n  end")
_AT_PUBLISH = "  bnjax_state.steps, bnjax_state.trial, bnjax_state.wl, bnjax_state.wr = steps, trial, wl, wr"
_AT_HEADER = '                      "coupling"}) do h[#h + 1] = c end'
_AT_ROW = """    put(table.concat(c, " "))\n  else\n    put(""); put(""); put(""); put(""); put(""); put("")"""
_AT_RESET = "  cand, best = copy(B.coupling), copy(B.best_coupling)"


#: The template's lines that `_lua_template` rewrites for mechanism = "functions" (an
#: "inputs" controller stays as it was): the coupling stays, and a perturbation flips q
#: truth-table entries of the best tables (mechanisms.Functions; the released controller's
#: change_mapping_flipF); each trial end logs the candidate's tables.
_FUNCTIONS_LINES = {
    _AT_DOC:
        _AT_DOC + "\n"
        "-- Mechanism functions: the coupling stays, and a perturbation flips truth-table entries.",
    _AT_LOCALS:
        _AT_LOCALS + "\n"
        "local TT0, best_tt           -- mechanism functions: the exported tables and the best ones (flat, as TT)",
    _AT_CHECKS:
        '    check_choice("mechanism", B.mechanism, {"functions"})\n'
        '    if B.mechanism ~= "functions" and B.perturbation == "distinct_uncoupled" and B.q_max > S then',
    _AT_OUTPUTS:
        "  TT0 = TT\n" + _AT_OUTPUTS,
    _AT_TRIAL_END:
        "-- Flip q ~ U{q_min..q_max} truth-table entries of the flat tables t (in place): each a\n"
        "-- uniform node, then a uniform entry of its table (two flips may cancel); returns q.\n"
        "local function flip_tables(t)\n"
        "  local q = rand_int(B.q_min, B.q_max)\n"
        "  local W = #B.tables[1]\n"
        "  for j = 1, q do\n"
        "    local node = rand_int(1, N)\n"
        "    local i = TB[node] + rand_int(1, W) - 1\n"
        "    t[i] = 1 - t[i]\n"
        "  end\n"
        "  return q\n"
        "end\n\n"
        + _AT_TRIAL_END,
    _AT_DECISION:
        "  if accept then\n    best_tt = copy(TT)\n    best_f = tf\n  end\n  local q = 0\n"
        "  if not (improved and B.retest) then\n    TT = copy(best_tt)\n    q = flip_tables(TT)\n  end",
    _AT_PUBLISH:
        _AT_PUBLISH + "\n"
        "  bnjax_state.tables = TT",
    _AT_HEADER:
        '                      "coupling", "tables"}) do h[#h + 1] = c end',
    _AT_ROW:
        '    put(table.concat(c, " "))\n    put(table.concat(TT))\n  else\n'
        '    put(""); put(""); put(""); put(""); put(""); put(""); put("")',
    _AT_RESET:
        _AT_RESET + "\n  TT, best_tt = copy(TT0), copy(TT0)",
}


#: The Lua of an output move (mechanisms.move_outputs), shared by mechanisms "outputs" and
#: "inputs_outputs", and the lines that publish and log the outputs.
_MOVE_OUTPUTS_LUA = (
    "-- Move q ~ U{1, 2} of the two output nodes (the first to move: rand(1, 2), left or right),\n"
    "-- each to the rand(1, m)-th of the m nodes, in increasing order, that are neither output now\n"
    "-- nor in the set `forbidden` (node -> true); returns q.\n"
    "local function move_outputs(forbidden)\n"
    "  local q = rand_int(1, 2)\n"
    "  local first = rand_int(1, 2)\n"
    "  local out, order = {OUT_L, OUT_R}, {first, 3 - first}\n"
    "  for j = 1, q do\n"
    "    local free = {}\n"
    "    for v = 1, N do\n"
    "      if v ~= out[1] and v ~= out[2] and not forbidden[v] then free[#free + 1] = v end\n"
    "    end\n"
    '    if #free == 0 then fail("no node is left for an output to move to") end\n'
    "    out[order[j]] = free[rand_int(1, #free)]\n"
    "  end\n"
    "  OUT_L, OUT_R = out[1], out[2]\n"
    "  return q\n"
    "end\n\n"
)
_LOGGED_OUTPUTS_LINES = {
    _AT_PUBLISH:
        _AT_PUBLISH + "\n"
        "  bnjax_state.outputs = {OUT_L, OUT_R}",
    _AT_HEADER:
        '                      "coupling", "outputs"}) do h[#h + 1] = c end',
    _AT_ROW:
        '    put(table.concat(c, " "))\n    put(string.format("%d %d", OUT_L - 1, OUT_R - 1))\n  else\n'
        '    put(""); put(""); put(""); put(""); put(""); put(""); put("")',
}


#: The template's lines that `_lua_template` rewrites for mechanism = "outputs": the
#: coupling stays, and a perturbation moves one or both output nodes of the best pair
#: (mechanisms.Outputs / move_outputs); each trial end logs the candidate's outputs.
_OUTPUTS_LINES = {
    _AT_DOC:
        _AT_DOC + "\n"
        "-- Mechanism outputs: the coupling stays, and a perturbation moves the output nodes.",
    _AT_LOCALS:
        _AT_LOCALS + "\n"
        "local OUT0, best_out, coupled  -- mechanism outputs: the exported outputs, the best ones, sensor-fed nodes",
    _AT_CHECKS:
        '    check_choice("mechanism", B.mechanism, {"outputs"})\n'
        '    check_bool("exclude_coupled", B.exclude_coupled)\n'
        + _AT_CHECKS,
    _AT_OUTPUTS:
        _AT_OUTPUTS + "\n  OUT0, coupled = {OUT_L, OUT_R}, {}\n"
        "  for i = 1, S do coupled[B.coupling[i]] = true end",
    _AT_TRIAL_END:
        _MOVE_OUTPUTS_LUA + _AT_TRIAL_END,
    _AT_DECISION:
        "  if accept then\n    best_out = {OUT_L, OUT_R}\n    best_f = tf\n  end\n  local q = 0\n"
        "  if not (improved and B.retest) then\n    OUT_L, OUT_R = best_out[1], best_out[2]\n"
        "    q = move_outputs(B.exclude_coupled and coupled or {})\n  end",
    **_LOGGED_OUTPUTS_LINES,
    _AT_RESET:
        _AT_RESET + "\n"
        "  OUT_L, OUT_R = OUT0[1], OUT0[2]\n  best_out = {OUT0[1], OUT0[2]}",
}


#: The template's lines that `_lua_template` rewrites for mechanism = "structure": the
#: coupling stays, and a perturbation moves input links of the best network
#: (mechanisms.Structure); each trial end logs the candidate's links. "@LOAD@" is the line
#: that puts the rows INP into the update's own arrays (k = 3: I1, I2, I3; else IN).
_STRUCTURE_LINES = {
    _AT_DOC:
        _AT_DOC + "\n"
        "-- Mechanism structure: the coupling stays, and a perturbation moves the network's input links.",
    _AT_LOCALS:
        _AT_LOCALS + "\n"
        "local INP, best_inp          -- mechanism structure: the links in force and the best ones (rows of nodes)",
    _AT_CHECKS:
        '    check_choice("mechanism", B.mechanism, {"structure"})\n'
        '    check_bool("self_loops", B.self_loops)\n'
        '    if B.mechanism ~= "structure" and B.perturbation == "distinct_uncoupled" and B.q_max > S then',
    _AT_TRIAL_END:
        "local function copy_rows(r)\n"
        "  local c = {}\n"
        "  for i = 1, #r do c[i] = copy(r[i]) end\n"
        "  return c\n"
        "end\n\n"
        "-- The update reads the links INP from here on.\n"
        "local function load_inputs()\n"
        "  @LOAD@\n"
        "end\n\n"
        "-- Move q ~ U{q_min..q_max} input links of the rows r (in place): each time a uniform node,\n"
        "-- a uniform one of its k slots, and the rand(1, m)-th of the m nodes, in increasing order,\n"
        "-- that are not one of that node's inputs now (nor the node itself unless self_loops); returns q.\n"
        "local function move_links(r)\n"
        "  local q = rand_int(B.q_min, B.q_max)\n"
        "  for _ = 1, q do\n"
        "    local node = rand_int(1, N)\n"
        "    local row = r[node]\n"
        "    local slot = rand_int(1, #row)\n"
        "    local used, free = {}, {}\n"
        "    for j = 1, #row do used[row[j]] = true end\n"
        "    if not B.self_loops then used[node] = true end\n"
        "    for v = 1, N do\n"
        "      if not used[v] then free[#free + 1] = v end\n"
        "    end\n"
        '    if #free == 0 then fail("node " .. node .. " has no node left to take an input link from") end\n'
        "    row[slot] = free[rand_int(1, #free)]\n"
        "  end\n"
        "  return q\n"
        "end\n\n"
        + _AT_TRIAL_END,
    _AT_DECISION:
        "  if accept then\n    best_inp = copy_rows(INP)\n    best_f = tf\n  end\n  local q = 0\n"
        "  if not (improved and B.retest) then\n    INP = copy_rows(best_inp)\n    q = move_links(INP)\n"
        "    load_inputs()\n  end",
    _AT_PUBLISH:
        _AT_PUBLISH + "\n"
        "  bnjax_state.inputs = INP",
    _AT_HEADER:
        '                      "coupling", "inputs"}) do h[#h + 1] = c end',
    _AT_ROW:
        '    put(table.concat(c, " "))\n    local l = {}\n    for i = 1, N do\n      local r = INP[i]\n'
        '      for j = 1, #r do l[#l + 1] = string.format("%d", r[j] - 1) end\n    end\n'
        '    put(table.concat(l, " "))\n  else\n'
        '    put(""); put(""); put(""); put(""); put(""); put(""); put("")',
    _AT_RESET:
        _AT_RESET + "\n"
        "  INP, best_inp = copy_rows(B.inputs), copy_rows(B.inputs)\n  load_inputs()",
}
#: `_STRUCTURE_LINES`' "@LOAD@" for k = 3 (the unrolled lookup) and for another k.
_STRUCTURE_LOAD = {3: "for i = 1, N do I1[i], I2[i], I3[i] = INP[i][1], INP[i][2], INP[i][3] end",
                   None: "for i = 1, N do IN[i] = INP[i] end"}


#: The template's lines that `_lua_template` rewrites for mechanism = "inputs_outputs":
#: with probability p_outputs a perturbation first moves the output nodes of the best pair
#: (never onto a node the best coupling feeds, with exclude_outputs), then it moves sensors
#: of the best coupling as "inputs" does (never onto the new outputs, with
#: exclude_outputs) (mechanisms.InputsOutputs); each trial end logs the outputs too.
_INPUTS_OUTPUTS_LINES = {
    _AT_DOC:
        _AT_DOC + "\n"
        "-- Mechanism inputs_outputs: with probability p_outputs the output nodes move, then sensors move.",
    _AT_LOCALS:
        _AT_LOCALS + "\n"
        "local OUT0, best_out         -- mechanism inputs_outputs: the exported outputs, the best ones",
    _AT_CHECKS:
        '    check_choice("mechanism", B.mechanism, {"inputs_outputs"})\n'
        '    if not is_num(B.p_outputs) or B.p_outputs < 0 or B.p_outputs > 1 then\n'
        '      fail("p_outputs = " .. tostring(B.p_outputs) .. ": must be a probability in [0, 1]")\n'
        '    end\n'
        + _AT_CHECKS,
    _AT_OUTPUTS:
        _AT_OUTPUTS + "\n  OUT0 = {OUT_L, OUT_R}",
    _AT_TRIAL_END:
        "-- The nodes a sensor may move to: all, or all but the outputs in force with exclude_outputs.\n"
        "local function set_allowed()\n"
        "  allowed, is_allowed = {}, {}\n"
        "  for i = 1, N do\n"
        "    is_allowed[i] = not (B.exclude_outputs and (i == OUT_L or i == OUT_R))\n"
        "    if is_allowed[i] then allowed[#allowed + 1] = i end\n"
        "  end\n"
        "end\n\n"
        + _MOVE_OUTPUTS_LUA
        + _AT_TRIAL_END,
    _AT_DECISION:
        "  if accept then\n    best = copy(cand)\n    best_out = {OUT_L, OUT_R}\n    best_f = tf\n  end\n"
        "  local q = 0\n"
        "  if not (improved and B.retest) then\n    cand = copy(best)\n    OUT_L, OUT_R = best_out[1], best_out[2]\n"
        "    local forbidden = {}  -- with exclude_outputs, the nodes the best coupling feeds\n"
        "    if B.exclude_outputs then\n"
        "      for i = 1, S do forbidden[cand[i]] = true end\n"
        "    end\n"
        "    -- u uniform on 0 .. 2^23 - 1: the outputs move with bnjax's probability P(float32 uniform < p_outputs)\n"
        "    if rand_int(0, 8388607) < B.p_outputs * 8388608 then q = move_outputs(forbidden) end\n"
        "    set_allowed()\n    q = q + perturb(cand)\n  end",
    **_LOGGED_OUTPUTS_LINES,
    _AT_RESET:
        _AT_RESET + "\n"
        "  OUT_L, OUT_R = OUT0[1], OUT0[2]\n  best_out = {OUT0[1], OUT0[2]}\n  set_allowed()",
}


#: The template's lines that `_lua_template` rewrites for acceptance = "anneal" (a greedy
#: controller stays as it was): bnjax.acceptance's simulated annealing, its temperature the
#: optax schedule at the epochs done (the run's `epoch0`, then this controller's trials).
_ANNEAL_LINES = {
    '    check_choice("acceptance", B.acceptance, {"greater", "greater_equal"})':
        '    check_choice("acceptance", B.acceptance, {"greater", "greater_equal", "anneal"})\n'
        '    if B.acceptance == "anneal" then\n'
        '      check_choice("schedule", B.schedule, {"constant", "exponential", "cosine", "linear"})\n'
        '      if not is_num(B.temperature) or B.temperature < 0 or B.temperature == huge then\n'
        '        fail("temperature = " .. tostring(B.temperature) .. ": must be a finite number >= 0")\n'
        '      end\n'
        '      if not is_int(B.schedule_steps) or B.schedule_steps < 1 then\n'
        '        fail("schedule_steps = " .. tostring(B.schedule_steps) .. ": must be an integer >= 1")\n'
        '      end\n'
        '      if not is_num(B.schedule_rate) or B.schedule_rate < 0 or B.schedule_rate > 1 then\n'
        '        fail("schedule_rate = " .. tostring(B.schedule_rate) .. ": must lie in [0, 1]")\n'
        '      end\n'
        '      if not is_int(B.epoch0) or B.epoch0 < 0 then\n'
        '        fail("epoch0 = " .. tostring(B.epoch0) .. ": must be an integer >= 0")\n'
        '      end\n'
        '    end',
    _AT_TRIAL_END:
        "-- The annealing temperature after e decided trials: optax's schedule (constant; exponential\n"
        "-- T0 rate^(e / steps), constant for rate 0; cosine from T0 to rate T0 over steps; linear from\n"
        "-- T0 to rate T0 over steps), in double.\n"
        "local function temperature(e)\n"
        "  local t0, s, r = B.temperature, B.schedule_steps, B.schedule_rate\n"
        '  if B.schedule == "exponential" then\n'
        "    if r == 0 or e <= 0 then return t0 end\n"
        "    return t0 * r ^ (e / s)\n"
        "  end\n"
        "  local c = e < s and e or s\n"
        '  if B.schedule == "cosine" then return t0 * ((1 - r) * (0.5 * (1 + math.cos(PI * c / s))) + r) end\n'
        '  if B.schedule == "linear" then return (t0 - t0 * r) * (1 - c / s) + t0 * r end\n'
        "  return t0\n"
        "end\n\n"
        + _AT_TRIAL_END,
    '  if B.acceptance == "greater" then accept = tf > best_f else accept = tf >= best_f end':
        '  if B.acceptance == "greater" then\n'
        "    accept = tf > best_f\n"
        '  elseif B.acceptance == "greater_equal" then\n'
        "    accept = tf >= best_f\n"
        "  else\n"
        "    -- anneal: T after the epochs decided before (the run's, then this controller's); a worse\n"
        "    -- trial is accepted with probability exp((f - best) / T), the uniform draw in the 2^23\n"
        "    -- steps of bnjax's float32 one\n"
        "    local t = temperature(B.epoch0 + trial - 1)\n"
        "    bnjax_state.temperature = t\n"
        "    accept = tf >= best_f\n"
        "    if not accept then\n"
        "      local d = tf - best_f\n"
        "      accept = t > 0 and d > -huge and rand_int(0, 8388607) < math.exp(d / t) * 8388608\n"
        "    end\n"
        "  end",
}


def _lua_template(k: int, random: str = "math", mechanism: str = "inputs", acceptance: str = "greater") -> str:
    """The controller template for k inputs per node, the random source and the
    mechanism: the k = 3, math.random, inputs one itself, or with `_K3_LINES`,
    `_ARGOS_RANDOM_LINES` and one mechanism's lines (`_FUNCTIONS_LINES`, `_OUTPUTS_LINES`,
    `_STRUCTURE_LINES`, `_INPUTS_OUTPUTS_LINES`) and `_ANNEAL_LINES` rewritten (each must be
    found, so a template edit cannot skip one)."""
    t = _LUA_TEMPLATE
    if k != 3:
        t = _rewrite(t, _K3_LINES, {"@K@": str(k), "@W@": str(2**k)})
    if random == "argos":
        t = _rewrite(t, _ARGOS_RANDOM_LINES, {})
    if mechanism == "functions":
        t = _rewrite(t, _FUNCTIONS_LINES, {})
    elif mechanism == "outputs":
        t = _rewrite(t, _OUTPUTS_LINES, {})
    elif mechanism == "structure":
        t = _rewrite(t, _STRUCTURE_LINES, {"@LOAD@": _STRUCTURE_LOAD.get(k, _STRUCTURE_LOAD[None])})
    elif mechanism == "inputs_outputs":
        t = _rewrite(t, _INPUTS_OUTPUTS_LINES, {})
    if acceptance == "anneal":
        t = _rewrite(t, _ANNEAL_LINES, {})
    return t


_LUA_TEMPLATE = r"""-- bnjax Boolean-network foot-bot controller for ARGoS 3 (generated by bnjax.export.lua_controller).
-- Lua 5.1 - 5.4. One control step (MODEL.md), in ARGoS's order: readings at the pose the
-- last physics step left; fitness term with the previous command's wheel bits; [mode
-- adapt: at the end of a trial of T steps, accept or reject, perturb]; each sensor's bit
-- overwrites the node it feeds (the highest-numbered sensor wins a shared node); all
-- nodes update synchronously; the output nodes set the wheels (ON = speed cm/s).
-- The random draws of mode adapt come from math.random, or from a global function
-- bnjax_random(lo, hi) if one is set (an integer uniform in [lo, hi]).

--@DATA@--

local B = BNJAX
local S = 24
local floor, huge, PI, abs = math.floor, math.huge, math.pi, math.abs
local atan2 = math.atan2 or math.atan
local N, T, TH, SAT, SPEED, DUAL
local I1, I2, I3, TB, TT, OUT_L, OUT_R
local x, y                    -- node values now, scratch for the update
local cand, best, best_f      -- coupling under test, best coupling, its trial fitness
local steps, trial, trial_sum
local wl, wr                  -- ON bits of the command in force (set by the previous step)
local allowed                 -- nodes a perturbation may pick, increasing
local is_allowed
local logf
local readings, bits, row = {}, {}, {}

-- What the controller holds, for loop functions and test harnesses (read it, do not write).
bnjax_state = {}

local function fail(msg)
  error("bnjax controller: " .. msg, 0)
end

local function is_int(v)
  return type(v) == "number" and v == v and v ~= huge and v ~= -huge and v == floor(v)
end

local function is_num(v)
  return type(v) == "number" and v == v
end

local function check_list(name, t, len, lo, hi)
  if type(t) ~= "table" then fail(name .. " must be a table, got " .. type(t)) end
  if #t ~= len then fail(name .. " has " .. #t .. " entries, expected " .. len) end
  for i = 1, len do
    local v = t[i]
    if not is_int(v) or v < lo or v > hi then
      fail(name .. "[" .. i .. "] = " .. tostring(v) .. ": must be an integer in [" .. lo .. ", " .. hi .. "]")
    end
  end
end

local function check_choice(name, v, choices)
  for _, c in ipairs(choices) do
    if v == c then return end
  end
  fail(name .. " = " .. tostring(v) .. ": allowed: " .. table.concat(choices, ", "))
end

local function check_bool(name, v)
  if type(v) ~= "boolean" then fail(name .. " must be true or false, got " .. tostring(v)) end
end

local function validate()
  if type(B) ~= "table" then fail("the embedded data table BNJAX is missing") end
  N = B.n
  if not is_int(N) or N < 1 then fail("n = " .. tostring(N) .. ": must be a positive integer") end
  if B.k ~= 3 then fail("k = " .. tostring(B.k) .. ": only k = 3 inputs per node are supported") end
  if type(B.inputs) ~= "table" or #B.inputs ~= N then
    fail("inputs must have n = " .. N .. " rows, got " .. (type(B.inputs) == "table" and #B.inputs or type(B.inputs)))
  end
  if type(B.tables) ~= "table" or #B.tables ~= N then
    fail("tables must have n = " .. N .. " rows, got " .. (type(B.tables) == "table" and #B.tables or type(B.tables)))
  end
  for i = 1, N do
    check_list("inputs[" .. i .. "]", B.inputs[i], 3, 1, N)
    check_list("tables[" .. i .. "]", B.tables[i], 8, 0, 1)
  end
  check_list("outputs", B.outputs, 2, 1, N)
  check_list("coupling", B.coupling, S, 1, N)
  check_list("best_coupling", B.best_coupling, S, 1, N)
  check_list("nodes0", B.nodes0, N, 0, 1)
  check_choice("mode", B.mode, {"fixed", "adapt"})
  check_bool("dual", B.dual)
  check_bool("log_poses", B.log_poses)
  check_bool("check_angles", B.check_angles)
  if not is_num(B.threshold) then fail("threshold = " .. tostring(B.threshold) .. ": must be a number") end
  if not is_num(B.saturation) then fail("saturation = " .. tostring(B.saturation) .. ": must be a number") end
  if not is_num(B.speed) or B.speed <= 0 then fail("speed = " .. tostring(B.speed) .. ": must be positive (cm/s)") end
  if not is_int(B.trial_ticks) or B.trial_ticks < 1 then
    fail("trial_ticks = " .. tostring(B.trial_ticks) .. ": must be a positive integer")
  end
  if B.log_path ~= nil and type(B.log_path) ~= "string" then fail("log_path must be a string or nil") end
  if B.seed ~= nil and not is_int(B.seed) then fail("seed = " .. tostring(B.seed) .. ": must be an integer or nil") end
  if B.mode == "adapt" then
    check_choice("perturbation", B.perturbation, {"distinct_uncoupled", "with_replacement"})
    check_choice("acceptance", B.acceptance, {"greater", "greater_equal"})
    check_bool("retest", B.retest)
    check_bool("exclude_outputs", B.exclude_outputs)
    if not is_int(B.q_min) or not is_int(B.q_max) or B.q_min < 0 or B.q_min > B.q_max then
      fail("q_min, q_max = " .. tostring(B.q_min) .. ", " .. tostring(B.q_max) .. ": need integers 0 <= q_min <= q_max")
    end
    if B.perturbation == "distinct_uncoupled" and B.q_max > S then
      fail("q_max = " .. B.q_max .. ": distinct_uncoupled moves at most " .. S .. " sensors")
    end
    if not is_num(B.best_fitness) then fail("best_fitness = " .. tostring(B.best_fitness) .. ": must be a number") end
  end
  -- the robot's devices
  if type(robot) ~= "table" then fail("no robot table: run this script as an ARGoS lua_controller") end
  local prox = robot.proximity
  if type(prox) ~= "table" or #prox ~= S then
    fail("robot.proximity has " .. (type(prox) == "table" and #prox or 0) .. " entries, expected the foot-bot's " .. S ..
         ": add <footbot_proximity implementation=\"default\"/> to the controller's <sensors>")
  end
  if B.check_angles then
    for i = 1, S do
      local a = prox[i].angle
      if type(a) == "number" then
        local want = PI / 24 + (i - 1) * PI / 12
        local d = (a - want) % (2 * PI)
        if d > PI then d = d - 2 * PI end
        if abs(d) > 1e-4 then
          fail("robot.proximity[" .. i .. "].angle = " .. a .. " rad, expected " .. want ..
               " (mod 2 pi): ARGoS's sensor order is not bnjax's")
        end
      end
    end
  end
  if type(robot.wheels) ~= "table" or type(robot.wheels.set_velocity) ~= "function" then
    fail("robot.wheels.set_velocity is missing: add <differential_steering implementation=\"default\"/> " ..
         "to the controller's <actuators>")
  end
  if B.log_poses and type(robot.positioning) ~= "table" then
    fail("log_poses is on but robot.positioning is missing: add <positioning implementation=\"default\"/> " ..
         "to the controller's <sensors>")
  end
end

local function prepare()
  T, TH, SAT, SPEED, DUAL = B.trial_ticks, B.threshold, B.saturation, B.speed, B.dual
  I1, I2, I3, TB, TT = {}, {}, {}, {}, {}
  for i = 1, N do
    local inp, tab = B.inputs[i], B.tables[i]
    I1[i], I2[i], I3[i] = inp[1], inp[2], inp[3]
    TB[i] = (i - 1) * 8 + 1
    for j = 1, 8 do TT[(i - 1) * 8 + j] = tab[j] end
  end
  OUT_L, OUT_R = B.outputs[1], B.outputs[2]
  allowed, is_allowed = {}, {}
  for i = 1, N do
    is_allowed[i] = not (B.exclude_outputs and (i == OUT_L or i == OUT_R))
    if is_allowed[i] then allowed[#allowed + 1] = i end
  end
end

local function copy(t)
  local c = {}
  for i = 1, #t do c[i] = t[i] end
  return c
end

local function publish()
  bnjax_state.nodes, bnjax_state.coupling, bnjax_state.best, bnjax_state.best_fitness = x, cand, best, best_f
  bnjax_state.steps, bnjax_state.trial, bnjax_state.wl, bnjax_state.wr = steps, trial, wl, wr
end

local function rand_int(lo, hi)
  local g = bnjax_random or math.random
  local v = g(lo, hi)
  if not is_int(v) or v < lo or v > hi then
    fail("the random source returned " .. tostring(v) .. " for an integer in [" .. lo .. ", " .. hi .. "]")
  end
  return v
end

-- Move q ~ U{q_min..q_max} sensors of coupling c (in place); returns q.
local function perturb(c)
  local q = rand_int(B.q_min, B.q_max)
  if B.perturbation == "distinct_uncoupled" then
    local order = {}
    for i = 1, S do order[i] = i end
    for j = 1, q do
      local k = rand_int(j, S)
      order[j], order[k] = order[k], order[j]
      local s = order[j]
      local coupled = {}
      for i = 1, S do coupled[c[i]] = true end
      local free = {}
      for _, node in ipairs(allowed) do
        if not coupled[node] then free[#free + 1] = node end
      end
      if #free == 0 then fail("no allowed node is left uncoupled to move sensor " .. s .. " to") end
      c[s] = free[rand_int(1, #free)]
    end
  else
    if #allowed == 0 then fail("no node is allowed for a perturbation") end
    for _ = 1, q do
      local s = rand_int(1, S)
      c[s] = allowed[rand_int(1, #allowed)]
    end
  end
  return q
end

-- The end of a trial (its last step's fitness included): decide, and return the event.
local function end_trial()
  local tf = trial_sum / T
  local ev = {trial = trial, fitness = tf}
  trial_sum = 0
  trial = trial + 1
  if B.mode ~= "adapt" then
    ev.kind = "trial"
    return ev
  end
  local accept
  if B.acceptance == "greater" then accept = tf > best_f else accept = tf >= best_f end
  -- retest follows an improvement only (bnjax's adaptation.decide, the released controller's
  -- efv > best_efv branch): an accepted tie goes on with a new candidate
  local improved = tf > best_f
  if accept then
    best = copy(cand)
    best_f = tf
  end
  local q = 0
  if not (improved and B.retest) then
    cand = copy(best)
    q = perturb(cand)
  end
  ev.kind = accept and "accept" or "reject"
  ev.best, ev.q = best_f, q
  return ev
end

local function pose()
  local P = robot.positioning
  local o = P.orientation
  local h
  if o.w ~= nil then
    h = 2 * atan2(o.z, o.w)            -- quaternion (w, x, y, z) of a turn about z
  else
    h = o.angle                        -- older ARGoS: angle and axis
    if o.axis.z < 0 then h = -h end
  end
  while h > PI do h = h - 2 * PI end
  while h <= -PI do h = h + 2 * PI end
  return P.position.x, P.position.y, h
end

local function g17(v)
  return string.format("%.17g", v)
end

local function open_log()
  if logf then logf:close() end
  logf = nil
  if B.log_path == nil then return end
  local f, err = io.open(B.log_path, "w")
  if not f then fail("cannot open the log file " .. B.log_path .. ": " .. tostring(err)) end
  logf = f
  local h = {"step", "x", "y", "heading"}
  for i = 0, S - 1 do h[#h + 1] = "r" .. i end
  for i = 0, S - 1 do h[#h + 1] = "b" .. i end
  for _, c in ipairs({"wl", "wr", "f", "cl", "cr", "event", "trial", "trial_fitness", "best_fitness", "q",
                      "coupling"}) do h[#h + 1] = c end
  logf:write("# bnjax-argos-log 1\n")
  logf:write(string.format("# mode=%s dual=%d n=%d trial_ticks=%d threshold=%s saturation=%s speed_cm_s=%s poses=%d\n",
    B.mode, DUAL and 1 or 0, N, T, g17(TH), g17(SAT), g17(SPEED), B.log_poses and 1 or 0))
  logf:write(table.concat(h, ","), "\n")
end

local function write_row(f, cl, cr, ev)
  local k = 0
  local function put(v) k = k + 1; row[k] = v end
  put(string.format("%d", steps))
  if B.log_poses then
    local px, py, h = pose()
    put(g17(px)); put(g17(py)); put(g17(h))
  else
    put("nan"); put("nan"); put("nan")
  end
  for i = 1, S do put(g17(readings[i])) end
  for i = 1, S do put(bits[i] == 1 and "1" or "0") end
  put(wl == 1 and "1" or "0"); put(wr == 1 and "1" or "0"); put(g17(f))
  put(cl == 1 and "1" or "0"); put(cr == 1 and "1" or "0")
  if ev then
    put(ev.kind); put(string.format("%d", ev.trial)); put(g17(ev.fitness))
    put(ev.best and g17(ev.best) or ""); put(ev.q and string.format("%d", ev.q) or "")
    local c = {}
    for i = 1, S do c[i] = string.format("%d", cand[i] - 1) end
    put(table.concat(c, " "))
  else
    put(""); put(""); put(""); put(""); put(""); put("")
  end
  logf:write(table.concat(row, ",", 1, k), "\n")
  if ev then logf:flush() end
end

local function reset_state()
  if B.seed ~= nil then math.randomseed(B.seed) end
  x, y = {}, {}
  for i = 1, N do x[i] = B.nodes0[i]; y[i] = 0 end
  cand, best = copy(B.coupling), copy(B.best_coupling)
  best_f = B.best_fitness
  steps, trial, trial_sum = 0, 0, 0
  wl, wr = 0, 0
  publish()
end

function init()
  validate()
  prepare()
  reset_state()
  open_log()
end

function step()
  steps = steps + 1
  -- 1. readings (after ARGoS's physics step), sensor bits, p_max
  local prox = robot.proximity
  local pmax = -huge
  for i = 1, S do
    local v = prox[i].value
    readings[i] = v
    local on = v > TH
    if DUAL then on = not on end
    bits[i] = on and 1 or 0
    if v > SAT then v = 1 end
    if v > pmax then pmax = v end
  end
  -- 2. fitness term with the wheel bits of the previous command
  local f = (1 - pmax) * (1 - abs(wl - wr)) * (wl + wr) / 2
  trial_sum = trial_sum + f
  -- 3. the end of a trial: decide (before the overwrite, so the new coupling feeds it)
  local ev = nil
  if steps % T == 0 then ev = end_trial() end
  -- 4. overwrite: in sensor order, so the highest-numbered sensor wins a shared node
  for i = 1, S do x[cand[i]] = bits[i] end
  -- 5. synchronous update
  for i = 1, N do y[i] = TT[TB[i] + x[I1[i]] + 2 * x[I2[i]] + 4 * x[I3[i]]] end
  x, y = y, x
  -- 6. the new command
  local cl, cr = x[OUT_L], x[OUT_R]
  if DUAL then cl, cr = 1 - cl, 1 - cr end
  robot.wheels.set_velocity(cl * SPEED, cr * SPEED)
  if logf then write_row(f, cl, cr, ev) end
  wl, wr = cl, cr
  publish()
end

function reset()
  reset_state()
  open_log()
end

function destroy()
  if logf then logf:close() end
  logf = nil
end
"""


# ----------------------------------------------------------------------------- README
def readme_text(*, n: int, dual: bool, mode: str, trials: int, ticks: int, noise: float,
                log_path: str | None = LOG_FILE, log_poses: bool = False, source: str | None = None,
                wheel_speed: float = FOOTBOT.wheel_speed, experiment: str = EXPERIMENT_FILE,
                controller: str = CONTROLLER_FILE, robots: int = 1, random: str = "math",
                random_seed: int | None = None, mechanism: str = "inputs") -> str:
    """The export directory's README (Markdown): what is there and the exact command.
    robots > 1: an arena export (`robot_file` names each robot's controller and log).
    mechanism: what mode adapt changes (`MECHANISMS`)."""
    length = experiment_length(trials, ticks)
    coupling = f"coupling {'adapting online as in bnjax' if mode == 'adapt' else 'fixed'}"
    if mode == "adapt" and mechanism != "inputs":  # an "inputs" README reads as it did
        part = {"functions": "truth tables", "outputs": "output nodes", "structure": "input links",
                "inputs_outputs": "coupling and output nodes"}[mechanism]
        coupling = f"{part} adapting online as in bnjax (mechanism `{mechanism}`)"
    if robots > 1:
        what = (f"{robots} foot-bots in one arena, each driven by its own random Boolean network of n = {n} "
                f"nodes, {'dual' if dual else 'direct'} encoding, {coupling}")
        who = f"{robots} foot-bots `fb0` .. `fb{robots - 1}`"
        ctrl = f"`{robot_file(controller, 0)}` .. `{robot_file(controller, robots - 1)}`"
        logs = f"`{robot_file(log_path, 0)}` .. `{robot_file(log_path, robots - 1)}`" if log_path else ""
    else:
        what = (f"a foot-bot driven by a random Boolean network of n = {n} nodes, "
                f"{'dual' if dual else 'direct'} encoding, {coupling}")
        who, ctrl, logs = "one foot-bot", f"`{controller}`", f"`{log_path}`"
    lines = [
        "# bnjax robot for ARGoS 3" if robots == 1 else "# bnjax robots for ARGoS 3",
        "",
        f"This directory runs, in the ARGoS 3 simulator, {what}" + (f" (exported from `{source}`)." if source else "."),
        "",
        "Run it from this directory (the experiment names the controller, and the controller its log, by",
        "relative paths):",
        "",
        "```",
        f"argos3 -c {experiment}",
        "```",
        "",
        "| file | contents |",
        "|---|---|",
        f"| `{experiment}` | the arena, {who}, `footbot_proximity` (noise_level {_num(noise)}), "
        f"`dynamics2d`, 10 ticks/s, length {length} s = {trials} x {ticks} control steps |",
        f"| {ctrl} | the Lua controller{'s, one per robot' if robots > 1 else ''}: the network, the coupling and "
        "the initial node values, checked by `init()` |",
    ]
    if log_path:
        lines.append(f"| {logs} | written by the run: one CSV row per control step{' and robot' if robots > 1 else ''} "
                     "(format in `bnjax.export`'s module doc) |")
    lines += [
        "",
        "Each control step does MODEL.md's step in ARGoS's order: readings, the fitness term with the previous",
        "command's wheel bits, " + ("the accept/reject decision at the end of each trial, " if mode == "adapt" else "")
        + f"the overwrite of the coupled nodes, the synchronous update, the new command (ON = {_num(wheel_speed * 100)} cm/s).",
        "ARGoS's first step finds the robot standing still and scores 0; bnjax's tick 0 does the same.",
        "",
        "Comparing with bnjax: log row `step = s` is bnjax's `Tick[s - 1]` of a rollout from",
        "`robot.init_state` at the same pose and node values (readings, bits, the wheel bits that scored",
        "the step, fitness, pose), and the row's new command is `Tick[s].wheels`; `bnjax.export.read_log`",
        "and `bnjax.export.compare` do this and report the first divergent tick.",
    ]
    if robots > 1:
        lines += [
            "With several robots the rollout is the whole arena's (`swarm.init_state`, `swarm.rollout`), and",
            "robot j's log is compared with robot j's part of it: `bnjax import-log` on this directory",
            "compares every robot's.",
        ]
    lines += [
        "ARGoS draws its own reading noise, so bits agree tick for tick only with noise off on both sides",
        "(`noise_level=\"0\"` and a bnjax rollout with noise 0); with noise, compare distributions.",
    ]
    if mode == "adapt":
        seed = (f"the experiment's `random_seed` is {random_seed}" if random_seed is not None else
                "the experiment sets no `random_seed`, so ARGoS seeds from the clock")
        lines += [
            "The perturbations draw from ARGoS's `robot.random`, each robot's own generator, seeded from the",
            f"experiment's `random_seed` ({seed}).",
        ] if random == "argos" else [
            "The perturbations draw from Lua's `math.random`, as the authors' controller does. Under Lua 5.3",
            "(ARGoS 3's) that is the C library's `random()`, one generator for the whole process that nothing",
            "reseeds, so every run draws the same perturbations whatever ARGoS's `random_seed`"
            + (", and the robots of this arena take turns on it." if robots > 1 else "."),
            "Export with `--random argos` for each robot's own generator, seeded from `random_seed`.",
        ]
    if random_seed is not None and mode != "adapt":
        lines.append(f"The experiment's `random_seed` is {random_seed} (ARGoS's reading noise).")
    if log_path and not log_poses:
        lines.append("This export logs no poses (export with poses to compare trajectories).")
    return "\n".join(lines) + "\n"


def write_export(out_dir, *, network, arena, coupling, trials: int, ticks: int = 1200, nodes0=None,
                 pose=_START_POSE, dual: bool = False, noise: float = 0.01, mode: str = "fixed", log: bool = True,
                 log_poses: bool = True, source: str | None = None, random_seed: int | None = None,
                 **controller_kw) -> dict:
    """Write experiment.argos, bn_controller.lua and README.md into `out_dir`.

    `controller_kw` goes to `lua_controller` (the adapt settings, best_fitness, saturation,
    threshold, wheel_speed, seed, ...). The log, when on, is `bn_log.csv` in the directory
    ARGoS runs in, with poses (and the positioning sensor) when `log_poses`. `random_seed`:
    ARGoS's (`argos_experiment`).
    Returns {"experiment": path, "controller": path, "readme": path, "log": path or None}.
    """
    out = Path(out_dir)
    texts = _export_texts(network=network, arena=arena, coupling=coupling, trials=trials, ticks=ticks,
                          nodes0=nodes0, pose=pose, dual=dual, noise=noise, mode=mode, log=log,
                          log_poses=log_poses, source=source, random_seed=random_seed, **controller_kw)
    return _write_texts(out, texts, log)


def _export_texts(*, network, arena, coupling, trials, ticks, nodes0, pose, dual, noise, mode, log, log_poses,
                  source, reach=0.0, random_seed=None, **controller_kw) -> dict[str, str]:
    """The three files of `write_export` as text, {file name: text}; every ValueError of
    a bad input is raised here, before anything is written."""
    n = int(np.asarray(network.inputs).shape[0])
    poses = log and log_poses
    xml = argos_experiment(arena, trials=trials, ticks=ticks, pose=pose, noise=noise, positioning=poses, reach=reach,
                           random_seed=random_seed)
    lua = lua_controller(network, coupling, nodes0, dual=dual, mode=mode, ticks=ticks,
                         log_path=LOG_FILE if log else None, log_poses=poses, **controller_kw)
    text = readme_text(n=n, dual=dual, mode=mode, trials=trials, ticks=ticks, noise=noise,
                       log_path=LOG_FILE if log else None, log_poses=poses, source=source,
                       wheel_speed=controller_kw.get("wheel_speed", FOOTBOT.wheel_speed),
                       random=controller_kw.get("random", "math"), random_seed=random_seed,
                       mechanism=controller_kw.get("mechanism", "inputs"))
    return {EXPERIMENT_FILE: xml, CONTROLLER_FILE: lua, README_FILE: text}


def _write_texts(out: Path, texts: dict[str, str], log: bool) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    for name, text in texts.items():
        (out / name).write_text(text)
    return {"experiment": out / EXPERIMENT_FILE, "controller": out / CONTROLLER_FILE, "readme": out / README_FILE,
            "log": out / LOG_FILE if log else None}


# ----------------------------------------------------------------------------- log
def read_log(path) -> dict[str, np.ndarray]:
    """Read a controller log (module doc) into NumPy arrays.

    Returns a dict with, for the N rows (control steps):
      step int64[N]; pos float64[N, 2] and heading float64[N] (nan without poses);
      readings float64[N, 24]; bits uint8[N, 24]; wheels uint8[N, 2] (the command that
      scored the step, c_{s-1}); fitness float64[N]; command uint8[N, 2] (c_s);
    for the M trial ends: event_step int64[M]; event str[M]; trial int64[M];
      trial_fitness float64[M]; best_fitness float64[M] (nan in mode fixed); q int64[M]
      (-1 in mode fixed); coupling int64[M, 24]; with mechanism functions also tables
      uint8[M, n 2^k] (the candidate's tables, node by node); with mechanisms outputs and
      inputs_outputs also outputs int64[M, 2]; with mechanism structure also inputs
      int64[M, n k] (the candidate's input links, node by node);
    and the header: version, mode, dual, n, trial_ticks, threshold, saturation,
      speed_cm_s, poses as 0-d arrays.
    Raises:
      ValueError if the file is not a bnjax log or a row is malformed (naming the line).
    """
    path = Path(path)
    with path.open(newline="") as fh:
        first = fh.readline().strip()
        if not first.startswith("# bnjax-argos-log"):
            raise ValueError(f"{path}: not a bnjax ARGoS log (first line {first!r})")
        try:
            version = int(first.split()[-1])
        except ValueError:
            raise ValueError(f"{path}: first line {first!r} ends without a log version") from None
        if version != LOG_VERSION:
            raise ValueError(f"{path}: log version {version}; this bnjax reads version {LOG_VERSION}")
        second = fh.readline().strip()
        meta_line = second.lstrip("#").split()
        if not second.startswith("#") or any("=" not in kv for kv in meta_line):
            raise ValueError(f"{path}, line 2: expected the settings as '# key=value ...', got {second!r}")
        meta = dict(kv.split("=", 1) for kv in meta_line)
        reader = csv.reader(fh)
        header = next(reader, None)
        rows = list(reader)
    stopped = "did the ARGoS run stop before its first step?"
    if header is None:
        raise ValueError(f"{path}: ends after its settings line, with no column header; {stopped}")
    col = {name: i for i, name in enumerate(header)}
    need = ["step", "x", "y", "heading", "wl", "wr", "f", "cl", "cr", "event", "trial", "trial_fitness",
            "best_fitness", "q", "coupling"] + [f"r{i}" for i in range(NUM_SENSORS)] + [f"b{i}" for i in range(NUM_SENSORS)]
    missing = [c for c in need if c not in col]
    if missing:
        raise ValueError(f"{path}: header lacks columns {missing}")
    if not rows:
        raise ValueError(f"{path}: holds no steps, only its header; {stopped}")
    for ln, r in enumerate(rows, start=4):
        if len(r) != len(header):
            raise ValueError(f"{path}, line {ln}: {len(r)} fields, expected {len(header)}")

    def number(text, name, ln, kind=float):
        try:
            return kind(text)
        except ValueError:
            raise ValueError(f"{path}, line {ln}: {name} = {text!r} is not {'an integer' if kind is int else 'a number'}"
                             ) from None

    def column(names, dtype):
        idx = [col[c] for c in names]
        a = np.array([[number(r[i], c, ln) for c, i in zip(names, idx)] for ln, r in enumerate(rows, start=4)],
                     np.float64).reshape(len(rows), len(idx))
        return a.astype(dtype)

    out: dict[str, np.ndarray] = {
        "step": column(["step"], np.int64)[:, 0],
        "pos": column(["x", "y"], np.float64),
        "heading": column(["heading"], np.float64)[:, 0],
        "readings": column([f"r{i}" for i in range(NUM_SENSORS)], np.float64),
        "bits": column([f"b{i}" for i in range(NUM_SENSORS)], np.uint8),
        "wheels": column(["wl", "wr"], np.uint8),
        "fitness": column(["f"], np.float64)[:, 0],
        "command": column(["cl", "cr"], np.uint8),
    }
    ev = [(ln, r) for ln, r in enumerate(rows, start=4) if r[col["event"]]]

    def field(name, kind, empty=None):
        return [number(r[col[name]], name, ln, kind) if r[col[name]] or empty is None else empty for ln, r in ev]

    out["event_step"] = np.array(field("step", int), np.int64)
    out["event"] = np.array([r[col["event"]] for _, r in ev], dtype=str)
    out["trial"] = np.array(field("trial", int), np.int64)
    out["trial_fitness"] = np.array(field("trial_fitness", float), np.float64)
    out["best_fitness"] = np.array(field("best_fitness", float, np.nan), np.float64)
    out["q"] = np.array(field("q", int, -1), np.int64)
    couplings = []
    for ln, r in ev:
        c = [number(v, "coupling", ln, int) for v in r[col["coupling"]].split()]
        if len(c) != NUM_SENSORS:
            raise ValueError(f"{path}, line {ln}: coupling has {len(c)} entries, expected {NUM_SENSORS}")
        couplings.append(c)
    out["coupling"] = np.array(couplings, np.int64).reshape(len(ev), NUM_SENSORS)
    if "tables" in col:  # mechanism functions: the candidate's truth tables, every node's entries in order
        texts = [r[col["tables"]] for _, r in ev]
        for (ln, _), t in zip(ev, texts):
            if len(t) != len(texts[0]) or set(t) - {"0", "1"}:
                raise ValueError(f"{path}, line {ln}: tables must be a string of 0s and 1s as long as every "
                                 "trial end's")
        out["tables"] = (np.frombuffer("".join(texts).encode(), np.uint8) - ord("0")).reshape(len(ev), -1)
    if "outputs" in col:  # mechanism outputs: the candidate's output nodes (left, right; 0-based)
        pairs = []
        for ln, r in ev:
            o = [number(v, "outputs", ln, int) for v in r[col["outputs"]].split()]
            if len(o) != 2:
                raise ValueError(f"{path}, line {ln}: outputs has {len(o)} entries, expected 2 (left, right)")
            pairs.append(o)
        out["outputs"] = np.array(pairs, np.int64).reshape(len(ev), 2)
    if "inputs" in col:  # mechanism structure: the candidate's input links, node by node (0-based)
        rows_in = []
        for ln, r in ev:
            links = [number(v, "inputs", ln, int) for v in r[col["inputs"]].split()]
            if not links or (rows_in and len(links) != len(rows_in[0])):
                raise ValueError(f"{path}, line {ln}: inputs must hold every node's input links, as many as every "
                                 "trial end's")
            rows_in.append(links)
        out["inputs"] = np.array(rows_in, np.int64).reshape(len(ev), -1)
    missing = [k for k in ("n", "trial_ticks", "threshold", "saturation", "speed_cm_s") if k not in meta]
    if missing:
        raise ValueError(f"{path}, line 2: the settings lack {', '.join(missing)}")
    out["version"] = np.array(version)
    out["mode"] = np.array(meta.get("mode", ""))
    out["dual"] = np.array(meta.get("dual", "0") == "1")
    for k in ("n", "trial_ticks"):
        out[k] = np.array(number(meta[k], k, 2, int))
    for k in ("threshold", "saturation", "speed_cm_s"):
        out[k] = np.array(number(meta[k], k, 2))
    out["poses"] = np.array(meta.get("poses", "0") == "1")
    return out


@dataclasses.dataclass(frozen=True)
class Comparison:
    """A controller log against a bnjax record, tick by tick (see `compare`).

    Attributes:
      ticks_compared: rows compared (log steps 1..ticks_compared).
      first_tick: the bnjax tick of log step 1.
      first_divergent_tick: the first bnjax tick whose sensor bits, wheel bits or fitness
        (beyond `fitness_tol`) differ; None when all agree. first_divergent_step: the
        same as an ARGoS control step (= tick - first_tick + 1).
      sensor_bits_differ: 0-based sensors whose bits differ at that tick.
      wheels_differ: ("left", "right") wheels whose bits differ at that tick.
      fitness_diff: log minus bnjax fitness term at that tick (None: no divergence).
      pose_diff: (distance m, |heading difference| rad) at that tick, when the log has poses.
      max_fitness_diff, max_reading_diff, max_pose_diff: largest differences over the
        ticks before the first divergence (all ticks if none); max_pose_diff None without poses.
      bits_mismatch: bool[N, 24]; wheels_mismatch: bool[N, 2]; fitness_diffs: float64[N].
      decisions: a mode adapt log's trial ends checked against its controller's protocol
        (`check_decisions`; `import_log` sets it), or None; `ok` needs it to pass too.
    """

    ticks_compared: int
    first_tick: int
    first_divergent_tick: int | None
    first_divergent_step: int | None
    sensor_bits_differ: tuple[int, ...]
    wheels_differ: tuple[str, ...]
    fitness_diff: float | None
    pose_diff: tuple[float, float] | None
    max_fitness_diff: float
    max_reading_diff: float
    max_pose_diff: tuple[float, float] | None
    bits_mismatch: np.ndarray = dataclasses.field(repr=False)
    wheels_mismatch: np.ndarray = dataclasses.field(repr=False)
    fitness_diffs: np.ndarray = dataclasses.field(repr=False)
    decisions: DecisionCheck | None = None

    @property
    def ok(self) -> bool:
        return self.first_divergent_tick is None and (self.decisions is None or self.decisions.ok)

    def summary(self) -> str:
        head = (f"{self.ticks_compared} ticks compared (ARGoS step s = bnjax tick {self.first_tick} + s - 1)")
        if self.first_divergent_tick is None:
            s = f"{head}: identical sensor and wheel bits; fitness within {self.max_fitness_diff:.3g}"
        else:
            s = (f"{head}: first divergence at bnjax tick {self.first_divergent_tick} (ARGoS step "
                 f"{self.first_divergent_step}): sensor bits {list(self.sensor_bits_differ)}, wheels "
                 f"{list(self.wheels_differ)}, fitness difference {self.fitness_diff:.3g}")
            if self.pose_diff is not None:
                s += f", pose off by {self.pose_diff[0]:.3g} m / {self.pose_diff[1]:.3g} rad"
            s += f"; before it fitness within {self.max_fitness_diff:.3g}"
        if self.max_pose_diff is not None:
            s += f", pose within {self.max_pose_diff[0]:.3g} m / {self.max_pose_diff[1]:.3g} rad"
        s += "."
        if self.decisions is not None:
            s += " " + self.decisions.summary()
        return s


def _record_arrays(record) -> dict[str, np.ndarray]:
    if isinstance(record, Sequence) and not hasattr(record, "_fields"):
        parts = [_record_arrays(r) for r in record]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return {k: np.asarray(getattr(record, k)) for k in ("pos", "heading", "readings", "bits", "wheels", "fitness")}


def compare(log, record, *, first_tick: int = 0, fitness_tol: float = 1e-6) -> Comparison:
    """Compare a controller log with a bnjax record, tick by tick.

    Args:
      log: `read_log`'s dict (or a path to the log).
      record: a `robot.Tick` of [T] arrays (`robot.rollout(..., record=True)[2]`), or a
        sequence of them (one per trial), concatenated in order.
      first_tick: the bnjax tick that corresponds to ARGoS step 1 (0: the record starts
        with the life ARGoS runs). Log step s is compared with record tick
        first_tick + s - 1 (module doc: ARGoS step s senses where bnjax tick s-1 ended).
      fitness_tol: a fitness-term difference above this counts as a divergence (ARGoS
        computes in double, bnjax in float32).
    Returns:
      A `Comparison`; `.ok` when bits and wheels agree everywhere, `.summary()` in words.
    """
    if not isinstance(log, dict):
        log = read_log(log)
    rec = _record_arrays(record)
    steps = np.asarray(log["step"])
    if steps.size and not np.array_equal(steps, np.arange(1, steps.size + 1)):
        raise ValueError("the log's steps are not 1, 2, 3, ...: compare one run's log from its first step")
    n = int(min(steps.size, rec["bits"].shape[0] - first_tick))
    if n <= 0:
        raise ValueError(f"nothing to compare: {steps.size} log rows, {rec['bits'].shape[0]} record ticks, "
                         f"first_tick = {first_tick}")
    sl = slice(first_tick, first_tick + n)
    bits = np.asarray(log["bits"][:n]) != rec["bits"][sl]
    wheels = np.asarray(log["wheels"][:n]) != rec["wheels"][sl]
    fd = np.asarray(log["fitness"][:n], np.float64) - rec["fitness"][sl].astype(np.float64)
    rd = np.abs(np.asarray(log["readings"][:n], np.float64) - rec["readings"][sl].astype(np.float64)).max(axis=1)
    bad = bits.any(axis=1) | wheels.any(axis=1) | (np.abs(fd) > fitness_tol)
    has_pose = bool(np.all(np.isfinite(log["pos"][:n])))
    if has_pose:
        pd = np.hypot(*(np.asarray(log["pos"][:n]) - rec["pos"][sl].astype(np.float64)).T)
        dh = np.asarray(log["heading"][:n]) - rec["heading"][sl].astype(np.float64)
        hd = np.abs((dh + np.pi) % (2 * np.pi) - np.pi)
    first = int(np.argmax(bad)) if bad.any() else None
    upto = slice(0, n if first is None else first)

    def mx(a):
        return float(np.max(np.abs(a[upto]))) if a[upto].size else 0.0

    return Comparison(
        ticks_compared=n,
        first_tick=first_tick,
        first_divergent_tick=None if first is None else first_tick + first,
        first_divergent_step=None if first is None else first + 1,
        sensor_bits_differ=() if first is None else tuple(int(i) for i in np.flatnonzero(bits[first])),
        wheels_differ=() if first is None else tuple(("left", "right")[i] for i in np.flatnonzero(wheels[first])),
        fitness_diff=None if first is None else float(fd[first]),
        pose_diff=(float(pd[first]), float(hd[first])) if has_pose and first is not None else None,
        max_fitness_diff=mx(fd),
        max_reading_diff=mx(rd),
        max_pose_diff=(mx(pd), mx(hd)) if has_pose else None,
        bits_mismatch=bits,
        wheels_mismatch=wheels,
        fitness_diffs=fd,
    )


def controller_settings(source: str) -> dict:
    """The settings an exported controller embeds (`lua_controller`'s data block, one
    `key = value,` per line), read back from its Lua text: {"n", "k", "mode", "dual",
    "threshold", "saturation", "speed" (cm/s), "trial_ticks", "seed", "perturbation",
    "q_min", "q_max", "exclude_outputs", "acceptance", "retest", "best_fitness" (-inf
    allowed), "random" ("math" when the block does not name it), "mechanism" ("inputs"
    when it does not), ...: Python values;
    "outputs", "coupling", "best_coupling": 0-based int64 arrays; "nodes0": int64[n]}.
    The network's inputs and tables are not read.
    Raises ValueError when the text holds no bnjax data block."""
    lines = source.splitlines()
    try:
        start = lines.index("BNJAX = {")
    except ValueError:
        raise ValueError("not a bnjax controller (no 'BNJAX = {' data block)") from None
    out: dict = {}
    for line in lines[start + 1:]:
        if line.startswith("  inputs = ") or line == "}":
            break
        key, sep, value = line.strip().partition(" = ")
        if not sep:
            raise ValueError(f"the controller's data block holds {line!r}, not 'key = value,'")
        if value.startswith('"'):  # a string, as _lua_str writes it (\" \\, and \ddd for each UTF-8 byte)
            raw, i = bytearray(), 1
            while value[i] != '"':
                if value[i] == "\\" and value[i + 1].isdigit():
                    raw.append(int(value[i + 1:i + 4]))
                    i += 4
                else:
                    i += value[i] == "\\"
                    raw += value[i].encode()
                    i += 1
            out[key] = raw.decode("utf-8")
            continue
        value = value.split("--")[0].strip().rstrip(",")
        if value.startswith("{"):
            a = np.array([int(v) for v in value.strip("{}").split(",") if v], np.int64)
            out[key] = a if key == "nodes0" else a - 1  # node indices are 1-based in Lua
        elif value in ("true", "false"):
            out[key] = value == "true"
        elif value == "nil":
            out[key] = None
        elif value in ("math.huge", "-math.huge"):
            out[key] = -math.inf if value[0] == "-" else math.inf
        else:
            out[key] = int(value) if value.lstrip("-").isdigit() else float(value)
    out.setdefault("random", "math")  # written only when it is not math.random
    out.setdefault("mechanism", "inputs")  # written only when it is not sensor rewiring
    return out


def log_couplings(log: dict, coupling0, steps: int, *, n: int, trial_ticks: int, where: str = "the log") -> np.ndarray:
    """The coupling in force in each trial of a mode adapt log, for a replay of `steps`
    ticks: trial 0 has the exported `coupling0`; trial j >= 1 the coupling the controller
    logged at trial j-1's end (the `coupling` column: the candidate it goes on with).
    Returns int64[ceil(steps / T), 24].
    Raises ValueError (naming `where`) for a log of another trial length, trial ends not
    at steps T, 2T, ..., too few of them for `steps`, or a node outside 0..n-1."""
    T = int(trial_ticks)
    if int(log["trial_ticks"]) != T:
        raise ValueError(f"{where}: trials of {int(log['trial_ticks'])} steps; this export's are {T} "
                         "(a log of another export?)")
    ends, trial = np.asarray(log["event_step"]), np.asarray(log["trial"])
    for j in range(len(ends)):
        if ends[j] != (j + 1) * T or trial[j] != j:
            raise ValueError(f"{where}: trial end {j} is logged as trial {trial[j]} at step {ends[j]}; a controller "
                             f"of {T}-step trials ends trial {j} at step {(j + 1) * T}")
    trials = -(-int(steps) // T)
    if len(ends) < trials - 1:
        raise ValueError(f"{where}: {len(ends)} trial ends, too few to replay {steps} ticks")
    return _per_trial(coupling0, log["coupling"], trials, n, "coupling", where)


def _per_trial(first, logged, trials: int, n: int, name: str, where: str) -> np.ndarray:
    """Node indices in force per trial: `first` for trial 0, then the `logged` rows of the
    trial ends before each later trial; every index in 0..n-1 (ValueError naming it)."""
    c = np.concatenate([np.asarray(first, np.int64)[None], np.asarray(logged[:trials - 1], np.int64)])
    bad = np.argwhere((c < 0) | (c >= n))
    if bad.size:
        j, i = bad[0]
        raise ValueError(f"{where}: trial {j - 1}'s end logs {name}[{i}] = {c[j, i]}, not a node of 0..{n - 1}")
    return c


def log_tables(log: dict, tables0, steps: int, *, trial_ticks: int, where: str = "the log") -> np.ndarray:
    """The truth tables in force in each trial of a mode adapt log of mechanism
    "functions", as `log_couplings` gives the couplings: trial 0 has the exported
    `tables0` (0/1 [n, 2^k]); trial j >= 1 the tables logged at trial j-1's end.
    Returns uint8[ceil(steps / T), n, 2^k]. Raises ValueError (naming `where`) for a log
    without tables, or tables of another size."""
    t0 = np.asarray(tables0, np.uint8)
    if "tables" not in log:
        raise ValueError(f"{where}: no tables column; the controller is mechanism 'functions', whose trial ends log "
                         "the tables (a log of another controller?)")
    trials = -(-int(steps) // int(trial_ticks))
    got = np.asarray(log["tables"])[:trials - 1]
    if got.shape[1:] != (t0.size,):
        raise ValueError(f"{where}: trial ends log {got.shape[1]} table entries; this network has {t0.size} "
                         f"({t0.shape[0]} nodes x {t0.shape[1]})")
    return np.concatenate([t0[None], got.reshape(-1, *t0.shape)])


def log_outputs(log: dict, outputs0, steps: int, *, n: int, trial_ticks: int, where: str = "the log") -> np.ndarray:
    """The output nodes in force in each trial of a mode adapt log of mechanism "outputs",
    as `log_couplings` gives the couplings: trial 0 has the exported `outputs0` (left,
    right); trial j >= 1 those logged at trial j-1's end. Returns int64[ceil(steps / T), 2].
    Raises ValueError (naming `where`) for a log without outputs, or a node outside 0..n-1."""
    if "outputs" not in log:
        raise ValueError(f"{where}: no outputs column; the controller is mechanism 'outputs', whose trial ends log "
                         "the output nodes (a log of another controller?)")
    return _per_trial(outputs0, log["outputs"], -(-int(steps) // int(trial_ticks)), n, "outputs", where)


def log_inputs(log: dict, inputs0, steps: int, *, n: int, trial_ticks: int, where: str = "the log") -> np.ndarray:
    """The network's input links in force in each trial of a mode adapt log of mechanism
    "structure", as `log_couplings` gives the couplings: trial 0 has the exported `inputs0`
    (int[n, k]); trial j >= 1 the links logged at trial j-1's end. Returns
    int64[ceil(steps / T), n, k]. Raises ValueError (naming `where`) for a log without
    links, links of another size, or a node outside 0..n-1."""
    i0 = np.asarray(inputs0, np.int64)
    if "inputs" not in log:
        raise ValueError(f"{where}: no inputs column; the controller is mechanism 'structure', whose trial ends log "
                         "the network's input links (a log of another controller?)")
    got = np.asarray(log["inputs"])
    if got.shape[1:] != (i0.size,):
        raise ValueError(f"{where}: trial ends log {got.shape[1]} input links; this network has {i0.size} "
                         f"({i0.shape[0]} nodes x {i0.shape[1]})")
    return _per_trial(i0.ravel(), got, -(-int(steps) // int(trial_ticks)), n, "inputs", where).reshape(-1, *i0.shape)


@dataclasses.dataclass(frozen=True)
class DecisionCheck:
    """A mode adapt log's trial ends against its controller's protocol (`check_decisions`).

    Attributes:
      trials_checked: trial ends checked (up to the first that breaks the protocol).
      accepted: how many of them accepted.
      first_bad_trial: the first (0-based) trial whose end breaks the protocol; None if none.
      reason: what it breaks, in words; None if none.
    """

    trials_checked: int
    accepted: int
    first_bad_trial: int | None = None
    reason: str | None = None

    @property
    def ok(self) -> bool:
        return self.first_bad_trial is None

    def summary(self) -> str:
        if self.ok:
            return (f"Trial ends: {self.trials_checked} decisions follow the controller's protocol "
                    f"({self.accepted} accepted).")
        return f"Trial ends: trial {self.first_bad_trial} breaks the controller's protocol: {self.reason}."


#: What a mechanism changes besides (or instead of) the coupling, as the log (and
#: `settings`) name it; every one of them but inputs_outputs keeps the coupling.
_LOGGED_PART = {"functions": "tables", "outputs": "outputs", "structure": "inputs", "inputs_outputs": "outputs"}
_CHANGED = {"tables": "entries changed", "outputs": "outputs changed", "inputs": "links changed"}


def _flips_problem(q, best, new, coupling, settings) -> str | None:
    """Why the tables `new` are not the best tables with q flips (None: they may be)."""
    flipped = int(np.sum(new != best))
    if not settings["q_min"] <= q <= settings["q_max"]:
        return f"q = {q}, outside q_min..q_max = {settings['q_min']}..{settings['q_max']}"
    if flipped > q or (q - flipped) % 2:
        return f"q = {q} flips, but {flipped} table entries differ from the best tables (at most q, with q's parity)"
    return None


def _outputs_problem(q, best, new, coupling, settings) -> str | None:
    """Why the outputs `new` are not the best pair with q of them moved (None: they may be)."""
    moved = int(np.sum(new != best))
    if q not in (1, 2) or moved != q:
        return f"q = {q}: one or two outputs move, exactly q of them, and {moved} of {best.tolist()} moved to {new.tolist()}"
    if new[0] == new[1] or ((new < 0) | (new >= int(settings["n"]))).any():
        return f"outputs {new.tolist()}: two distinct nodes of 0..{int(settings['n']) - 1}"
    if settings["exclude_coupled"] and np.isin(new[new != best], coupling).any():
        return f"outputs {new.tolist()}: an output moved onto a sensor-fed node (exclude_coupled)"
    return None


def _links_problem(q, best, new, coupling, settings) -> str | None:
    """Why the input links `new` (flat, node by node) are not the best links with q moves
    (None: they may be): at most q links differ (two moves may undo each other), and every
    moved link is, in its node's final row, a node that is none of the row's other inputs
    (each move takes a node that is not an input then, and later moves of that row avoid
    it), nor the node itself unless self_loops."""
    n = int(settings["n"])
    if not settings["q_min"] <= q <= settings["q_max"]:
        return f"q = {q}, outside q_min..q_max = {settings['q_min']}..{settings['q_max']}"
    moved = np.flatnonzero(new != best)
    if len(moved) > q:
        return f"q = {q} link moves, but {len(moved)} input links differ from the best network's (at most q)"
    if ((new < 0) | (new >= n)).any():
        return f"its input links hold nodes outside 0..{n - 1}"
    rows = new.reshape(n, -1)
    k = rows.shape[1]
    for e in moved:
        node, slot = divmod(int(e), k)
        if np.isin(rows[node, slot], np.delete(rows[node], slot)):
            return f"node {node}'s moved input link (slot {slot}) takes node {rows[node, slot]}, already one of its inputs"
        if rows[node, slot] == node and not settings.get("self_loops", False):
            return f"node {node}'s moved input link (slot {slot}) takes the node itself (self_loops is false)"
    return None


def _rewiring_problem(q, best, new, allowed, settings) -> str | None:
    """Why the coupling `new` is not the best coupling with q sensors moved to `allowed`
    nodes by the perturbation (None: it may be)."""
    if not settings["q_min"] <= q <= settings["q_max"]:
        return f"q = {q}, outside q_min..q_max = {settings['q_min']}..{settings['q_max']}"
    moved = np.flatnonzero(new != best)
    if settings["perturbation"] == "distinct_uncoupled":
        nodes = new[moved]
        if len(moved) != q:
            return (f"q = {q}, but {len(moved)} sensors differ from the best coupling (distinct_uncoupled moves "
                    "exactly q)")
        if len(set(nodes.tolist())) != len(nodes) or np.isin(nodes, np.delete(new, moved)).any():
            return (f"a moved sensor feeds a node another sensor feeds (sensors {moved.tolist()} -> nodes "
                    f"{nodes.tolist()}; distinct_uncoupled moves to uncoupled nodes)")
    elif len(moved) > q:
        return f"q = {q}, but {len(moved)} sensors differ from the best coupling"
    if not allowed[new[moved]].all():
        return (f"sensors {moved.tolist()} move to nodes {new[moved].tolist()}, not all allowed (exclude_outputs: "
                "not the output nodes)")
    return None


def _inputs_outputs_problem(q, best, new, best_out, new_out, settings) -> str | None:
    """Why (coupling `new`, outputs `new_out`) is not (best, best_out) with, maybe, one or
    both outputs moved (never onto a node of the best coupling, with exclude_outputs), then
    sensors moved as "inputs" does (never onto the new outputs, with exclude_outputs),
    q counting both (None: it may be)."""
    n = int(settings["n"])
    qo = int(np.sum(new_out != best_out))  # a moved output never lands where it was
    if qo:
        if new_out[0] == new_out[1] or ((new_out < 0) | (new_out >= n)).any():
            return f"outputs {new_out.tolist()}: two distinct nodes of 0..{n - 1}"
        if settings["exclude_outputs"] and np.isin(new_out[new_out != best_out], best).any():
            return (f"outputs {new_out.tolist()}: an output moved onto a node the best coupling feeds "
                    "(exclude_outputs)")
    allowed = np.ones(n, bool)
    if settings["exclude_outputs"]:
        allowed[new_out] = False
    problem = _rewiring_problem(q - qo, best, new, allowed, settings)
    return None if problem is None else f"q = {q} with {qo} output moves: {problem}"


def anneal_temperature(settings: dict, epoch: int) -> float:
    """An "anneal" controller's temperature after `epoch` decided trials, in double, as
    its Lua computes it: optax's schedule `settings["schedule"]` from T0 =
    settings["temperature"] with schedule_steps and schedule_rate (bnjax.acceptance)."""
    t0, s, r, e = (float(settings["temperature"]), int(settings["schedule_steps"]),
                   float(settings["schedule_rate"]), int(epoch))
    if settings["schedule"] == "exponential":
        return t0 if r == 0 or e <= 0 else t0 * r ** (e / s)
    c = min(e, s)
    if settings["schedule"] == "cosine":
        return t0 * ((1 - r) * (0.5 * (1 + math.cos(math.pi * c / s))) + r)
    if settings["schedule"] == "linear":
        return (t0 - t0 * r) * (1 - c / s) + t0 * r
    return t0


def check_decisions(log: dict, settings: dict) -> DecisionCheck:
    """Check every trial end of a mode adapt log against the protocol of its controller
    (`controller_settings`), on the log's own numbers, in double as the controller
    computes them:
      - the trial's fitness is the mean of its T steps' f, summed in step order;
      - the decision: accept iff that fitness > the best so far ("greater"; >= for
        "greater_equal"); "anneal": accept a fitness >= the best, and a worse one only
        where its probability exp((f - best) / T) at the schedule's T
        (`anneal_temperature`) is not 0 (whether the draw fell below it is ARGoS's);
        the logged best is the new best;
      - the next candidate: after an accept that improved on the best (f > best) with
        retest, the same coupling and q = 0 ("an accept with retest" below);
        otherwise q_min <= q <= q_max and the candidate is the best coupling with sensors
        moved to allowed nodes (every node, or all but the two outputs with
        exclude_outputs): "distinct_uncoupled" moves exactly q sensors, each to a node no
        other sensor of the candidate feeds; "with_replacement" moves at most q;
      - mechanism "functions" (`settings["tables"]`: the exported 0/1 tables [n, 2^k],
        which `import_log` adds): the coupling stays, and the candidate's tables are the
        best tables with q flips, so at most q entries differ and their number has q's
        parity (two flips of one entry cancel); after an accept with retest, the same;
      - mechanism "outputs" (`settings["outputs"]` are the controller's own outputs, the
        exported pair): the coupling stays, q is 1 or 2 and exactly q of the best pair's
        outputs move, to two distinct nodes, neither fed by a sensor with
        exclude_coupled; after an accept with retest, the same pair;
      - mechanism "structure" (`settings["inputs"]`: the exported links [n, k], which
        `import_log` adds): the coupling stays, at most q links differ from the best
        network's, and each moved link is none of its row's other inputs, nor its own
        node unless self_loops (`_links_problem`); after an accept with retest, the same;
      - mechanism "inputs_outputs" (`settings["outputs"]`): the outputs that moved (0, 1
        or 2 of the best pair) are distinct and, with exclude_outputs, not fed by the
        best coupling; the rest of q moves sensors as "inputs" does, with the new outputs
        excluded (`_inputs_outputs_problem`); after an accept with retest, the same
        coupling and outputs.
    Which sensors, nodes and entries were drawn is not checked (ARGoS's random draws are
    its own)."""
    if settings.get("mode") != "adapt":
        raise ValueError(f"check_decisions: the controller is mode {settings.get('mode')!r}, not 'adapt'")
    T = int(settings["trial_ticks"])
    f = np.asarray(log["fitness"], np.float64).tolist()
    allowed = np.ones(int(settings["n"]), bool)
    if settings["exclude_outputs"]:
        allowed[np.asarray(settings["outputs"])] = False
    greater = settings["acceptance"] == "greater"
    anneal = settings["acceptance"] == "anneal"  # accepts f >= best, and a worse trial by chance
    best_f, best = float(settings["best_fitness"]), np.asarray(settings["best_coupling"])
    cand = np.asarray(settings["coupling"])
    mechanism = settings.get("mechanism", "inputs")
    part = _LOGGED_PART.get(mechanism)  # what the mechanism changes besides the coupling, and the log holds
    keeps = part is not None and mechanism != "inputs_outputs"  # the coupling stays
    if part:
        best_g = cand_g = np.asarray(settings[part], np.int64).ravel()
        if part not in log:
            raise ValueError(f"check_decisions: a mechanism {mechanism!r} log has a {part} column; this one has none")
    problems = {"tables": _flips_problem, "outputs": _outputs_problem, "inputs": _links_problem}
    accepted = 0

    def bad(reason: str) -> DecisionCheck:
        return DecisionCheck(j, accepted, j, reason)

    for j in range(len(log["event_step"])):
        total = 0.0
        for v in f[j * T:(j + 1) * T]:  # the controller's running sum, in step order
            total += v
        tf = total / T
        got = float(log["trial_fitness"][j])
        if got != tf:
            return bad(f"its logged fitness {got!r} is not the mean of its {T} steps' f, {tf!r}")
        accept = tf > best_f if greater else tf >= best_f
        improved = tf > best_f  # retest follows an improvement only (an accepted tie goes on with a new candidate)
        event = str(log["event"][j])
        if anneal and not accept:  # a worse trial: accepted with probability exp((f - best) / T), maybe 0
            t = anneal_temperature(settings, int(settings["epoch0"]) + j)
            d = tf - best_f
            possible = t > 0 and math.isfinite(d) and math.exp(d / t) * 2**23 > 0
            if event == "accept" and possible:
                accept = True
            elif event == "accept":
                return bad(f"logged 'accept' for a worse trial (fitness {tf!r} < the best so far {best_f!r}) that "
                           f"annealing at T = {t!r} accepts with probability 0")
        if event != ("accept" if accept else "reject"):
            rel = (">" if greater else ">=") if accept else ("<=" if greater else "<")
            return bad(f"logged {event!r}, but its fitness {tf!r} {rel} the best so far {best_f!r} (acceptance "
                       f"{settings['acceptance']!r})")
        if accept:
            best, best_f = cand, tf
            accepted += 1
            if part:
                best_g = cand_g
        if float(log["best_fitness"][j]) != best_f:
            return bad(f"logged best fitness {float(log['best_fitness'][j])!r}, expected {best_f!r}")
        new, q = np.asarray(log["coupling"][j]), int(log["q"][j])
        new_g = np.asarray(log[part][j], np.int64).ravel() if part else None
        if keeps:
            if not np.array_equal(new, cand):
                return bad(f"mechanism {mechanism!r} keeps the coupling, and {int(np.sum(new != cand))} sensors moved")
        elif ((new < 0) | (new >= allowed.size)).any():
            return bad(f"its coupling {new.tolist()} holds nodes outside 0..{allowed.size - 1}")
        if improved and settings["retest"]:
            moved = [f"{int(np.sum(new != cand))} sensors moved"] if not keeps else []
            if part:
                moved.append(f"{int(np.sum(new_g != cand_g))} {_CHANGED[part]}")
            if q != 0 or not np.array_equal(new, cand) or (part and not np.array_equal(new_g, cand_g)):
                same = " and ".join((["coupling"] if not keeps else []) + ([part] if part else []))
                return bad(f"an accept with retest goes on with the same {same} and q = 0; logged q = {q} and "
                           f"{' and '.join(moved)}")
        else:
            if keeps:
                problem = problems[part](q, best_g, new_g, cand, settings)
            elif part:
                problem = _inputs_outputs_problem(q, best, new, best_g, new_g, settings)
            else:
                problem = _rewiring_problem(q, best, new, allowed, settings)
            if problem:
                return bad(problem)
        cand = new
        if part:
            cand_g = new_g
    return DecisionCheck(len(log["event_step"]), accepted)


# ----------------------------------------------------------------------------- run directories
EXPORT_INFO = "export.json"


def pick_rows(hist: dict, spec: str) -> list[int]:
    """History rows named by `spec`: "ROW", "ROW,ROW,..." or ranges "A-B" (inclusive)
    among them, e.g. "0-9,20" (row indices of history.npz / results.csv, 0-based);
    "best:N,BIAS,ENC" / "median:N,BIAS,ENC" (the best or the median replica of that cell
    by best performance); or "cell:N,BIAS,ENC" (every replica of that cell, in row
    order)."""
    from bnjax.report import best_performance
    from bnjax.rundir import cell_mask

    total = len(hist["n"])
    forms = f"give row numbers or ranges (0..{total - 1}, e.g. 0-9,20) or best:/median:/cell:N,BIAS,ENC"
    if spec.split(":")[0] in ("best", "median", "cell"):
        kind, cell = spec.split(":", 1)
        try:
            n, bias, enc = cell.split(",")
            m = np.flatnonzero(cell_mask(hist, int(n), enc, float(bias)))
        except ValueError:
            raise ValueError(f"--replica {spec!r}: write {kind}:N,BIAS,ENCODING (e.g. {kind}:100,0.79,direct)") from None
        if not len(m):
            raise ValueError(f"--replica {spec!r}: no such cell in the run (n, bias, encoding)")
        if kind == "cell":
            return [int(r) for r in m]
        order = m[np.argsort(best_performance(hist)[m], kind="stable")]
        return [int(order[-1] if kind == "best" else order[(len(order) - 1) // 2])]
    rows = []
    for part in spec.split(","):
        a, sep, b = part.strip().partition("-")
        try:
            lo = int(a)
            hi = int(b) if sep else lo
        except ValueError:
            raise ValueError(f"--replica {spec!r}: {forms}") from None
        for r in (lo, hi):
            if not 0 <= r < total:
                raise ValueError(f"--replica {r}: the run has rows 0..{total - 1} (one per replica of every cell; "
                                 "see results.csv)")
        if hi < lo:
            raise ValueError(f"--replica {part.strip()!r}: a range A-B needs A <= B")
        rows.extend(range(lo, hi + 1))
    return rows


def export_run(run_dir, rows: list[int], out, *, trial: str = "best", mode: str = "fixed", noise=None,
               log: bool = True, random: str = "math", argos_seed: int | None = None) -> list[Path]:
    """Export replicas (history rows) of a finished run for ARGoS, one directory each
    (`out`/row<R>): the robot of its `trial` ("best" or "last") with that trial's genome,
    starting at rest at that trial's start pose with that trial's node values, in the
    run's arena, for the run's experiment length. `noise`: the reading noise to give
    ARGoS (default: the run's; 0 makes `import-log` comparisons exact). `random`: where mode
    adapt's draws come from (`lua_controller`'s; "argos" needs mode adapt); `argos_seed`:
    the experiment's `random_seed` (None: ARGoS seeds from the clock). A row whose robot
    shares its arena (`robot.count` > 1) exports the whole arena once, however many of its
    rows are given, into `out`/arena<first>-<last> (`_plan_arena`).
    Raises ValueError for an unfinished run, a replica that does not exist, or an arena,
    mechanism or start pose the exporter cannot express (naming it), and RunDirError for
    an --out that is a file or a row directory that holds another export or other files
    (`_check_row_dir`), before any row is written; RunDirError for a write that fails."""
    from bnjax import grid, rundir

    run_dir = Path(run_dir)
    exp, hist, meta = rundir.load(run_dir)
    rundir.check_out(out)
    if meta.get("status") != "finished" or not (run_dir / "final.npz").exists():
        raise ValueError(f"{run_dir}: the run is not finished (status {meta.get('status')!r}); finish it with "
                         f"`bnjax resume {shlex.quote(str(run_dir))}` before exporting")
    if random not in RANDOM_SOURCES:
        raise ValueError(f"random = {random!r}; allowed: {list(RANDOM_SOURCES)}")
    if random != "math" and mode != "adapt":
        raise ValueError(f"random = {random!r}: only mode 'adapt' draws random numbers (the coupling of mode "
                         f"{mode!r} is fixed)")
    if argos_seed is not None and (isinstance(argos_seed, bool) or not isinstance(argos_seed, (int, np.integer))
                                   or not 1 <= argos_seed < 2**32):
        raise ValueError(f"argos_seed = {argos_seed!r}: ARGoS's random_seed must be an integer in [1, 2^32) "
                         f"({ARGOS_SEED_ZERO})")
    rows = rundir.check_rows(hist, rows, "row")  # in range, each once (a repeat dropped)
    cells = exp.cells()
    for row in rows:  # a config value the controller cannot drive: named by its field, before any work
        cell = cells[int(hist["cell"][row])]
        if not cell["robot.wheel_speed"] > 0:
            raise ValueError(f"row {row}: robot.wheel_speed = {cell['robot.wheel_speed']}: a robot whose wheels do "
                             "not turn cannot be exported (the controller drives an ON wheel at a positive speed)")
    planned = []  # every row's files are made (and checked) before any is written
    arenas = set()
    for row in rows:
        _, _, j, m = rundir.arena_of_row(cells, hist, row)
        if m > 1:  # a robot that shares its arena: the whole arena, once
            first = int(row) - j
            if first not in arenas:
                arenas.add(first)
                planned.append(_plan_arena(run_dir, exp, hist, list(range(first, first + m)), out, trial=trial,
                                           mode=mode, noise=noise, log=log, random=random, argos_seed=argos_seed))
            continue
        params, start, ticks, epoch = rundir.replay_start(run_dir, exp, hist, row, trial)
        group = exp.programs()[int(hist["program"][row])]
        program = grid.program_of(group)
        cell = exp.cells()[int(hist["cell"][row])]
        adapt = adapt_settings(program.protocol) if mode == "adapt" else {}
        adapt.pop("ticks", None)  # passed below (the trial's own length, equal to the protocol's)
        done = int(rundir.trials_done(hist)[row])  # the row's own trials (a swept protocol.trials)
        adapt.update(_anneal_state(adapt, cell, done))
        pose = (float(start.pos[0]) + float(start.pos_lo[0]), float(start.pos[1]) + float(start.pos_lo[1]),
                float(start.heading) + float(start.heading_lo))
        level = float(params.noise) if noise is None else float(noise)
        texts = _export_texts(network=params.network, arena=params.arena, coupling=np.asarray(params.coupling),
                              trials=int(cell["protocol.trials"]), ticks=ticks, nodes0=np.asarray(start.nodes),
                              pose=pose, dual=bool(params.dual), noise=level, mode=mode, log=log, log_poses=True,
                              source=f"{run_dir} row {row}, trial {epoch + 1} ({trial})",
                              saturation=float(params.saturation), threshold=float(params.threshold),
                              wheel_speed=float(params.wheel_speed),
                              best_fitness=float(hist["best_fitness"][row, done - 1]),
                              reach=open_reach(cell, float(params.wheel_speed)), random_seed=argos_seed,
                              **adapt, **({"random": random} if mode == "adapt" else {}))
        info = {"run": str(run_dir), "row": row, "n": int(hist["n"][row]), "bias": float(hist["bias"][row]),
                "encoding": str(hist["encoding"][row]), "replica": int(hist["replica"][row]), "trial": trial,
                "physics": program.protocol.physics,
                "trial_index": epoch, "mode": mode, "pose": pose, "noise": level, "ticks": ticks,
                "random": random, "argos_seed": argos_seed, "bot_wheel_speed": program.bot.wheel_speed,
                "fitness_in_bnjax": float(hist["fitness"][row, epoch]),
                "nodes": np.asarray(start.nodes).tolist(), "coupling": np.asarray(params.coupling).tolist()}
        # robot.npz is the robot as exported: the experiment's noise level, not the run's
        saved = dataclasses.replace(params, noise=np.asarray(level, np.float32))
        d = Path(out) / f"row{row}"
        _check_row_dir(d, json.loads(json.dumps(info)))
        planned.append((d, texts, info, {ROBOT_FILE: saved}))
    for d, texts, info, robots in planned:
        try:
            _write_texts(d, texts, log)
            (d / EXPORT_INFO).write_text(json.dumps(info, indent=1))
            for name, params in robots.items():
                save_robot(d / name, params)
        except OSError as e:
            raise rundir.RunDirError(f"cannot write {e.filename or d}: {e.strerror or e}") from None
    return [d for d, *_ in planned]


def _anneal_state(adapt: dict, cell: dict, done: int) -> dict:
    """An annealing controller's run-dependent settings: the robot's temperature T0 (the
    cell's `protocol.temperature`, as `grid.make_batch` gives each robot) and the trials
    its history row has decided (`epoch0` = done, `rundir.trials_done`: the schedule goes
    on from there, as the best so far does); {} for a greedy rule."""
    if adapt.get("acceptance") != "anneal":
        return {}
    return {"temperature": float(np.float32(cell["protocol.temperature"])), "epoch0": int(done)}


def open_reach(cell: dict, wheel_speed: float) -> float:
    """How far (m) a robot may drive in an exported experiment whose arena has no walls
    (`arena.layout = "none"`): wheel speed x the experiment's length (trials x ticks x
    0.1 s), the most it can cover; 0 for a walled layout, which holds it in."""
    if cell["arena.layout"] != "none":
        return 0.0
    return float(wheel_speed) * int(cell["protocol.trials"]) * int(cell["protocol.ticks"]) / TICKS_PER_SECOND


def _plan_arena(run_dir: Path, exp, hist: dict, rows: list[int], out, *, trial: str, mode: str, noise, log: bool,
                random: str = "math", argos_seed: int | None = None):
    """The export of one arena of M robots (its history rows, in robot order): (directory
    `out`/arena<first>-<last>, {file: text}, export.json's record, {robot file: params}).
    Every robot starts at rest at its pose of the arena's `trial` ("best": the arena's best
    trial, its robots' highest mean fitness; "last") with that trial's node values and
    genome; each has its own controller, log and robot.npz (`robot_file`)."""
    import jax

    from bnjax import grid, rundir

    first, last = rows[0], rows[-1]
    params, start, ticks, epoch = rundir.replay_start(run_dir, exp, hist, first, trial)
    program = grid.program_of(exp.programs()[int(hist["program"][first])])
    cell = exp.cells()[int(hist["cell"][first])]
    adapt = adapt_settings(program.protocol) if mode == "adapt" else {}
    adapt.pop("ticks", None)
    done = int(rundir.trials_done(hist)[first])  # the arena's robots share their cell's trials
    adapt.update(_anneal_state(adapt, cell, done))
    m = len(rows)
    one = [jax.tree.map(lambda x, j=j: np.asarray(x[j]), params) for j in range(m)]
    st = start.robots
    poses = [(float(st.pos[j, 0]) + float(st.pos_lo[j, 0]), float(st.pos[j, 1]) + float(st.pos_lo[j, 1]),
              float(st.heading[j]) + float(st.heading_lo[j])) for j in range(m)]
    levels = {float(p.noise) for p in one}
    if noise is None and len(levels) > 1:  # a cell's field: the same for its robots
        raise ValueError(f"rows {first}-{last}: the robots' noise levels differ ({sorted(levels)}); give --noise")
    level = levels.pop() if noise is None else float(noise)
    e_last = done - 1
    texts = {}
    for j, (p, r) in enumerate(zip(one, rows)):
        texts[robot_file(CONTROLLER_FILE, j)] = lua_controller(
            p.network, np.asarray(p.coupling), np.asarray(st.nodes[j]), dual=bool(p.dual), mode=mode, ticks=ticks,
            log_path=robot_file(LOG_FILE, j) if log else None, log_poses=log, saturation=float(p.saturation),
            threshold=float(p.threshold), wheel_speed=float(p.wheel_speed),
            best_fitness=float(hist["best_fitness"][r, e_last]), **adapt, **({"random": random} if adapt else {}))
    speed = max(float(p.wheel_speed) for p in one)
    texts[EXPERIMENT_FILE] = argos_experiment(one[0].arena, trials=int(cell["protocol.trials"]), ticks=ticks, poses=poses,
                                              noise=level, positioning=log, reach=open_reach(cell, speed),
                                              random_seed=argos_seed)
    texts[README_FILE] = readme_text(n=int(hist["n"][first]), dual=bool(one[0].dual), mode=mode,
                                     trials=int(cell["protocol.trials"]), ticks=ticks, noise=level,
                                     log_path=LOG_FILE if log else None, log_poses=log,
                                     source=f"{run_dir} rows {first}-{last}, trial {epoch + 1} ({trial})",
                                     wheel_speed=float(one[0].wheel_speed), robots=m, random=random,
                                     random_seed=argos_seed, mechanism=adapt.get("mechanism", "inputs"))
    info = {"run": str(run_dir), "rows": rows, "robots": m, "n": int(hist["n"][first]),
            "bias": float(hist["bias"][first]), "encoding": str(hist["encoding"][first]),
            "replica": int(hist["replica"][first]), "trial": trial, "physics": program.protocol.physics,
            "trial_index": epoch, "mode": mode, "poses": poses, "noise": level, "ticks": ticks,
            "random": random, "argos_seed": argos_seed,
            "bot_wheel_speed": program.bot.wheel_speed,
            "fitness_in_bnjax": [float(hist["fitness"][r, epoch]) for r in rows],
            "nodes": np.asarray(st.nodes).tolist(), "couplings": np.asarray(params.coupling).tolist()}
    d = Path(out) / f"arena{first}-{last}"
    _check_row_dir(d, json.loads(json.dumps(info)))
    saved = {robot_file(ROBOT_FILE, j): dataclasses.replace(jax.tree.map(lambda x, j=j: x[j], params),
                                                            noise=np.asarray(level, np.float32)) for j in range(m)}
    return d, texts, info, saved


def _check_row_dir(d: Path, info: dict) -> None:
    """Refuse to write a row into a directory that holds anything but this same robot's
    export (another row, trial, mode or noise; an incomplete export; other files: never
    overwrite a user's files). The same export again is allowed, from the run at any path
    (it is compared by what it exports, not where the run lies) and with the noise equal
    in float32; it keeps an ARGoS log there. Fields an older export did not record are
    not compared."""
    from bnjax.rundir import RunDirError

    if not d.exists():
        return
    if not d.is_dir():
        raise RunDirError(f"--out {d.parent}: {d} is a file, not a directory")
    ours = {EXPERIMENT_FILE, CONTROLLER_FILE, README_FILE, LOG_FILE, EXPORT_INFO, ROBOT_FILE}
    if "robots" in info:  # an arena: each robot's controller, log and robot file
        ours = {EXPERIMENT_FILE, README_FILE, EXPORT_INFO} | {
            robot_file(f, j) for f in (CONTROLLER_FILE, LOG_FILE, ROBOT_FILE) for j in range(info["robots"])}
    foreign = sorted(p.name for p in d.iterdir() if p.name not in ours)
    if foreign:
        raise RunDirError(f"{d} holds other files ({', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''}); "
                          "export into another --out")
    if not any(d.iterdir()):
        return
    try:
        old = json.loads((d / EXPORT_INFO).read_text())
    except (OSError, ValueError):
        old = None
    if not isinstance(old, dict):
        raise RunDirError(f"{d} holds an incomplete export (no readable {EXPORT_INFO}); delete it, or export into "
                          "another --out")

    def same(k):
        if k == "noise":
            return isinstance(old[k], (int, float)) and np.float32(old[k]) == np.float32(info[k])
        return old[k] == info[k]

    asked = ["row", "rows", "trial", "mode", "noise", "random", "argos_seed"]  # what the command chose: named alone
    rest = [k for k in info if k not in asked and k != "run"]  # what follows from it (another run's robot)
    differ = ([k for k in asked if k in old and (k not in info or not same(k))]
              or [k for k in rest if k in old and not same(k)])
    if differ:
        said = ", ".join(f"{k} = {old[k]!r} there, {info.get(k, '(none)')!r} now" for k in differ[:3])
        raise RunDirError(f"{d} holds another export ({said}{', ...' if len(differ) > 3 else ''}); "
                          "export into another --out")


#: The arrays of a robot.npz (`save_robot`).
ROBOT_KEYS = ("inputs", "tables", "outputs", "box_lo", "box_hi", "circle_centre", "circle_radius", "coupling", "dual",
              "noise", "saturation", "threshold", "wheel_speed", "cull")


def save_robot(path, params) -> None:
    """Write a trial's `robot.Params` to `path` (.npz): the network, the arena, the
    coupling and the sensing fields, every array as it is in the kernel (float32, packed
    tables), so `load_robot` rebuilds the same params bit for bit."""
    net, ar = params.network, params.arena
    arrays = dict(inputs=net.inputs, tables=net.tables, outputs=net.outputs, box_lo=ar.box_lo, box_hi=ar.box_hi,
                  circle_centre=ar.circle_centre, circle_radius=ar.circle_radius, coupling=params.coupling,
                  dual=params.dual, noise=params.noise, saturation=params.saturation, threshold=params.threshold,
                  wheel_speed=params.wheel_speed)
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    arrays["cull"] = np.asarray([ar.cull_reach, ar.cull_boxes], np.float64)
    np.savez(path, **arrays)


def load_robot(path):
    """The `robot.Params` that `save_robot` wrote."""
    import dataclasses

    import jax.numpy as jnp

    from bnjax import network as bn
    from bnjax import robot
    from bnjax.arena import Arena

    from bnjax.rundir import NPZ_DAMAGE

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path} does not exist or is not a file (a robot that save_robot wrote, e.g. an "
                         f"export's robot.npz)")
    try:
        if not zipfile.is_zipfile(path):
            raise ValueError("not an .npz archive")
        with np.load(path, allow_pickle=False) as f:
            a = {k: f[k] for k in f.files}
    except NPZ_DAMAGE as e:
        raise ValueError(f"{path} is damaged ({e}); export the row again (the same command writes it anew)") from None
    missing = [k for k in ROBOT_KEYS if k not in a]
    if missing:
        raise ValueError(f"{path} is not a robot written by save_robot (no {', '.join(missing)})")
    net = bn.BooleanNetwork(jnp.asarray(a["inputs"]), jnp.asarray(a["tables"]), jnp.asarray(a["outputs"]))
    arena = Arena(jnp.asarray(a["box_lo"]), jnp.asarray(a["box_hi"]), jnp.asarray(a["circle_centre"]),
                  jnp.asarray(a["circle_radius"]), cull_reach=float(a["cull"][0]), cull_boxes=int(a["cull"][1]))
    speed = float(a["wheel_speed"])  # the check's bound: a run may drive faster than the foot-bot's default
    bound = footbot_at(max(speed, FOOTBOT.wheel_speed))
    p = robot.make_params(net, arena, a["coupling"], dual=bool(a["dual"]), noise=float(a["noise"]),
                          saturation=float(a["saturation"]), threshold=float(a["threshold"]),
                          wheel_speed=speed, bot=bound)
    # the float32 values exactly as saved (make_params takes Python floats)
    return dataclasses.replace(p, noise=jnp.asarray(a["noise"]), saturation=jnp.asarray(a["saturation"]),
                               threshold=jnp.asarray(a["threshold"]), wheel_speed=jnp.asarray(a["wheel_speed"]))


class ExportReplay:
    """bnjax's side of an export, a stretch of ticks at a time: its robot (or arena) from
    the exported starting condition (at rest at the exported pose, the exported node
    values, no previous readings, the export's noise level), as ARGoS starts it.

    `ExportReplay.of(export_dir)` builds it; `run(ticks, coupling)` rolls out `ticks` more
    ticks with the given coupling (int[24] for one robot, int[M, 24] for an arena; None:
    the exported one) and returns one `robot.Tick` record ([ticks] arrays) per robot.
    `comparison_rollout` runs it through a log's couplings; a stand-in for ARGoS
    (scripts/check_export.py) through its controllers' choices, trial by trial.
    Attributes: info (export.json's record), robots (M; 1 for a one-robot export),
    arena (whether the export is an arena's).
    """

    def __init__(self, params, state, bot, info: dict, arena: bool):
        self.params, self.state, self.bot, self.info, self.arena = params, state, bot, info, arena
        self.robots = int(info["robots"]) if arena else 1

    @classmethod
    def of(cls, export_dir) -> ExportReplay:
        import jax
        import jax.numpy as jnp

        from bnjax import robot, rundir, swarm

        d = Path(export_dir)
        fix = "delete the directory and export the row again, or export into another --out"
        try:
            info = json.loads((d / EXPORT_INFO).read_text())
        except ValueError as e:
            raise ValueError(f"{d / EXPORT_INFO} is damaged ({e}); {fix}") from None
        arena = isinstance(info, dict) and "robots" in info
        need = ("run", "rows", "robots", "trial", "n", "poses", "nodes", "noise") if arena else \
            ("run", "row", "trial", "n", "pose", "nodes", "noise")
        missing = [k for k in need if not isinstance(info, dict) or k not in info]
        if missing:
            raise ValueError(f"{d / EXPORT_INFO} is not an export's record (no {', '.join(missing)}); {fix}")
        if arena:
            m = int(info["robots"])
            files = [d / robot_file(ROBOT_FILE, j) for j in range(m)]
            gone = [f.name for f in files if not f.is_file()]
            if gone:
                raise ValueError(f"{d}: the arena export lacks {', '.join(gone)}; export the arena again into "
                                 "another --out")
            ps = [load_robot(f) for f in files]
            params = jax.tree.map(lambda *x: jnp.stack(x), *ps)
            params = dataclasses.replace(params, noise=jnp.full((m,), info["noise"], jnp.float32))
            poses = np.asarray(info["poses"], np.float64)
            nodes = np.asarray(info["nodes"], np.uint8)
            if poses.shape != (m, 3) or nodes.shape != (m, int(info["n"])):
                raise ValueError(f"{d / EXPORT_INFO}: poses {poses.shape} and nodes {nodes.shape} do not hold {m} "
                                 f"robots of n = {info['n']}; export the arena again into another --out")
            st = swarm.init_state(jax.random.split(jax.random.key(0), m), int(info["n"]), poses, ps[0].arena)
            st = dataclasses.replace(st, robots=dataclasses.replace(st.robots, nodes=jnp.asarray(nodes)))
            return cls(params, st, footbot_at(info["bot_wheel_speed"]), info, True)
        if (d / ROBOT_FILE).exists():
            params = load_robot(d / ROBOT_FILE)
        else:  # an export written before robot.npz existed: rebuild from its run
            exp, hist, _ = rundir.load(info["run"])
            params, _, _, _ = rundir.replay_start(info["run"], exp, hist, info["row"], info["trial"])
        params = dataclasses.replace(params, noise=jnp.float32(info["noise"]))
        # the run's own contact model (exports written before the field existed: the rule)
        st = robot.init_state(jax.random.key(0), info["n"], tuple(info["pose"]), physics=info.get("physics", "rule"),
                              arena=params.arena)
        st = dataclasses.replace(st, nodes=jnp.asarray(info["nodes"], jnp.uint8))
        # the run's robot constants: its program's wheel speed (the solver's drive); an export
        # written before it was recorded: the robot's own speed (the foot-bot's, unless changed)
        speed = info.get("bot_wheel_speed")
        if speed is None:
            own = float(params.wheel_speed)
            speed = FOOTBOT.wheel_speed if np.float32(own) == np.float32(FOOTBOT.wheel_speed) else own
        return cls(params, st, footbot_at(speed), info, False)

    def run(self, ticks: int, coupling=None, tables=None, outputs=None, inputs=None) -> list:
        """`ticks` more ticks with `coupling` (None: the one in force; int[24], or int[M, 24]
        for an arena), truth `tables` (None: those in force; 0/1 [n, 2^k] as the controller
        holds them, or [M, n, 2^k]), `outputs` (None: those in force; int[2] left, right,
        or int[M, 2]) and input links `inputs` (None: those in force; int[n, k], or
        [M, n, k]), which then stay in force: one `robot.Tick` of NumPy [ticks] arrays per
        robot."""
        import jax
        import jax.numpy as jnp

        from bnjax import robot, swarm
        from bnjax.network import pack_tables

        if tables is not None:
            net = self.params.network
            t = np.asarray(tables)
            k = int(np.asarray(net.inputs).shape[-1])
            want = ((self.robots,) if self.arena else ()) + (int(np.asarray(net.inputs).shape[-2]), 2**k)
            if t.shape != want or not np.isin(t, (0, 1)).all():
                raise ValueError(f"tables of shape {t.shape}: this export's replay takes 0/1 entries of shape {want}")
            packed = jnp.asarray(pack_tables(t.astype(bool)).astype(np.asarray(net.tables).dtype))
            self.params = dataclasses.replace(self.params, network=dataclasses.replace(net, tables=packed))
        if outputs is not None:
            net = self.params.network
            o = np.asarray(outputs)
            n = int(np.asarray(net.inputs).shape[-2])
            want = ((self.robots,) if self.arena else ()) + (2,)
            if o.shape != want or (o < 0).any() or (o >= n).any():
                raise ValueError(f"outputs {o.tolist()}: this export's replay takes nodes of 0..{n - 1}, shape {want}")
            out = jnp.asarray(o, np.asarray(net.outputs).dtype)
            self.params = dataclasses.replace(self.params, network=dataclasses.replace(net, outputs=out))
        if inputs is not None:
            net = self.params.network
            have = np.asarray(net.inputs)
            i = np.asarray(inputs)
            n = int(have.shape[-2])
            if i.shape != have.shape or (i < 0).any() or (i >= n).any():
                raise ValueError(f"inputs of shape {i.shape}: this export's replay takes nodes of 0..{n - 1}, shape "
                                 f"{have.shape}")
            self.params = dataclasses.replace(self.params, network=dataclasses.replace(
                net, inputs=jnp.asarray(i, have.dtype)))
        if coupling is not None:
            c = np.asarray(coupling)
            want = (self.robots, NUM_SENSORS) if self.arena else (NUM_SENSORS,)
            if c.shape != want:
                raise ValueError(f"coupling of shape {c.shape}: this export's replay takes {want}")
            self.params = dataclasses.replace(self.params, coupling=jnp.asarray(c, self.params.coupling.dtype))
        if self.arena:
            self.state, _, _, rec = swarm.rollout(self.params, self.state, int(ticks), record=True, bot=self.bot)
            rec = jax.tree.map(np.asarray, rec)
            out = [robot.Tick(rec.pos[:, j], rec.heading[:, j], rec.readings[:, j], rec.bits[:, j], rec.wheels[:, j],
                              rec.fitness[:, j]) for j in range(self.robots)]
        else:
            # the pose is the run's own (in an arena without walls, possibly beyond its obstacles)
            self.state, _, rec = robot.rollout(self.params, self.state, int(ticks), record=True, bot=self.bot,
                                               bounds=False)
            out = [robot.Tick(*[np.asarray(x) for x in rec])]
        return out


def comparison_rollout(export_dir, steps: int):
    """bnjax's rollout from the exported starting condition with the exported coupling
    throughout (`ExportReplay`): (a `robot.Tick` record of `steps` ticks, or a list of one
    per robot for an arena export; export.json's record). An adapting life is replayed
    trial by trial from its log by `import_log`."""
    rp = ExportReplay.of(export_dir)
    recs = rp.run(steps)
    return (recs if rp.arena else recs[0]), rp.info


@dataclasses.dataclass(frozen=True)
class ArenaComparison:
    """Every robot's log of an arena export against its part of bnjax's arena rollout:
    `robots[j]` is robot j's `Comparison`."""

    robots: tuple[Comparison, ...]

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.robots)

    def summary(self) -> str:
        return "\n".join(f"robot {j}: {c.summary()}" for j, c in enumerate(self.robots))


def import_log(export_dir, log_path=None) -> Comparison | ArenaComparison:
    """Compare the log the exported controller wrote in ARGoS with bnjax's rollout from
    the same starting condition, tick by tick (see `compare`). An arena export (several
    robots): every robot's log (`robot_file(LOG_FILE, j)` in the export directory, or in
    the directory `log_path`) against its part of the arena's rollout."""
    d = Path(export_dir)
    if (d / EXPORT_INFO).is_file():
        try:
            info = json.loads((d / EXPORT_INFO).read_text())
        except ValueError:
            info = None  # comparison_rollout names the damage
        if isinstance(info, dict) and "robots" in info:
            return _import_arena_logs(d, info, log_path)
    if not (d / EXPORT_INFO).is_file():
        rows = sorted(p.parent.name for p in [*d.glob(f"row*/{EXPORT_INFO}"), *d.glob(f"arena*/{EXPORT_INFO}")]) \
            if d.is_dir() else []
        which = (f"it holds the exports {', '.join(rows[:5])}"
                 f"{', ...' if len(rows) > 5 else ''}: give one of them" if rows
                 else "give a row directory that `bnjax export` wrote, e.g. OUT/row12")
        raise ValueError(f"{d} is not a bnjax export directory (no {EXPORT_INFO}); {which}")
    if log_path is not None:
        if Path(log_path).is_dir():  # the arena form (a directory of robots' logs) given to one robot's export
            raise ValueError(f"--log {log_path} is a directory: an export of one robot compares one log; give its file "
                             f"(ARGoS writes {LOG_FILE} in the export directory)")
        if not Path(log_path).is_file():
            raise ValueError(f"--log {log_path}: no such file")
        log = read_log(Path(log_path))
    elif not (d / LOG_FILE).is_file():
        raise ValueError(f"{d / LOG_FILE} does not exist: run the export in ARGoS first (cd {shlex.quote(str(d))} && argos3 -c "
                         f"{EXPERIMENT_FILE} writes it), or give the log with --log")
    else:
        log = read_log(d / LOG_FILE)
    steps = int(np.asarray(log["step"]).max()) + 1
    return _compare_logs(d, [log], [CONTROLLER_FILE], [str(log_path or d / LOG_FILE)], steps)[0]


def _compare_logs(d: Path, logs: list, controllers: list[str], wheres: list[str], steps: int) -> list[Comparison]:
    """Each robot's log against its part of the export's replay (`ExportReplay`). Mode
    fixed: one rollout with the exported couplings. Mode adapt: trial by trial with the
    couplings each log says its controller went on with (`log_couplings`), so a life that
    adapts is compared whole, and each log's trial ends are checked against its
    controller's protocol (`check_decisions`)."""
    rp = ExportReplay.of(d)
    mode = rp.info.get("mode", "fixed")
    for lg, w in zip(logs, wheres):
        if str(lg["mode"]) != mode:
            raise ValueError(f"{w}: a mode {str(lg['mode'])!r} log, and this export is mode {mode!r}: give the log "
                             "of this export's run")
    if mode != "adapt":
        return [compare(lg, r) for lg, r in zip(logs, rp.run(steps))]
    settings = []
    for name in controllers:
        try:
            settings.append(controller_settings((d / name).read_text()))
        except (OSError, ValueError) as e:
            raise ValueError(f"{d / name}: cannot read the exported controller's settings ({e}); export the row "
                             "again into another --out") from None
    own = np.asarray(rp.params.coupling).reshape(rp.robots, NUM_SENSORS)
    for j, st in enumerate(settings):
        if not np.array_equal(st["coupling"], own[j]):
            saved = robot_file(ROBOT_FILE, j) if rp.arena else ROBOT_FILE
            raise ValueError(f"{d / controllers[j]}: its coupling differs from {saved}'s (the controller was edited "
                             "after the export?); export the row again into another --out")
    T, n = int(rp.info["ticks"]), int(rp.info["n"])
    per = [log_couplings(lg, st["coupling"], steps, n=n, trial_ticks=T, where=w)
           for lg, st, w in zip(logs, settings, wheres)]
    couplings = np.stack(per, axis=1) if rp.arena else per[0]
    extra = {}  # what the mechanism changes besides the coupling, per trial: the tables, outputs or links
    part = _LOGGED_PART.get(settings[0]["mechanism"])  # one program: an arena's robots share the mechanism
    if part:
        net = rp.params.network
        if part == "tables":
            from bnjax.network import unpack_tables

            k = int(np.asarray(net.inputs).shape[-1])
            own_g = unpack_tables(np.asarray(net.tables), k).astype(np.uint8).reshape(rp.robots, n, 2**k)
            per_g = [log_tables(lg, own_g[j], steps, trial_ticks=T, where=w)
                     for j, (lg, w) in enumerate(zip(logs, wheres))]
        elif part == "inputs":
            own_g = np.asarray(net.inputs).reshape(rp.robots, n, -1)
            per_g = [log_inputs(lg, own_g[j], steps, n=n, trial_ticks=T, where=w)
                     for j, (lg, w) in enumerate(zip(logs, wheres))]
        else:
            own_g = np.asarray(net.outputs).reshape(rp.robots, 2)
            per_g = [log_outputs(lg, own_g[j], steps, n=n, trial_ticks=T, where=w)
                     for j, (lg, w) in enumerate(zip(logs, wheres))]
        settings = [dict(st, **{part: own_g[j]}) for j, st in enumerate(settings)]
        extra[part] = np.stack(per_g, axis=1) if rp.arena else per_g[0]
    # whole trials (one compiled T-tick rollout; the comparison stops where the log does)
    parts = [rp.run(T, couplings[j], **{key: v[j] for key, v in extra.items()}) for j in range(len(couplings))]
    return [dataclasses.replace(compare(lg, [p[j] for p in parts]), decisions=check_decisions(lg, st))
            for j, (lg, st) in enumerate(zip(logs, settings))]


def _import_arena_logs(d: Path, info: dict, log_dir) -> ArenaComparison:
    where = d if log_dir is None else Path(log_dir)
    if log_dir is not None and not where.is_dir():
        raise ValueError(f"--log {log_dir}: an arena export compares every robot's log: give the directory that "
                         f"holds {robot_file(LOG_FILE, 0)} .. {robot_file(LOG_FILE, int(info['robots']) - 1)}")
    paths = [where / robot_file(LOG_FILE, j) for j in range(int(info["robots"]))]
    gone = [p.name for p in paths if not p.is_file()]
    if gone:
        raise ValueError(f"{where}: no {', '.join(gone)}: run the export in ARGoS first (cd {shlex.quote(str(d))} && "
                         f"argos3 -c {EXPERIMENT_FILE} writes every robot's log), or give their directory with --log")
    logs = [read_log(p) for p in paths]
    last = [int(np.asarray(lg["step"]).max()) for lg in logs]
    # mode adapt replays each robot with the couplings its log names, so no further than the shortest log
    steps = (min(last) if info.get("mode") == "adapt" else max(last)) + 1
    ctrls = [robot_file(CONTROLLER_FILE, j) for j in range(len(paths))]
    return ArenaComparison(tuple(_compare_logs(d, logs, ctrls, [str(p) for p in paths], steps)))

