"""Config fuzzer: random experiment configs, validated and run tiny, outputs checked.

    python scripts/config_fuzz.py --seed 0 --count 60 [--timeout 240] [--keep DIR]
                                  [--shrink-budget 40] [--no-cli-refusals]
                                  [--post report,analyse,export]

Every config starts from a preset ("paper" or "authors") and sets a random subset of
fields to random values inside the ranges and choices of docs/config.md
(`bnjax.config.FIELDS`), with edge values drawn on purpose (n = 26/27, k = 1 and 5, bias
0 and 1, noise 0, threshold 0 and 1, q_min = q_max, q_max beyond the free nodes, one
trial, one tick, chunk_epochs > trials, block_robots 1, every mechanism, every annealing
schedule, identity coupling at small n, layouts none / walls, random start poses, extra
boxes and cylinders, several robots under dynamics2d) and sometimes a sweep of two
values. About one config in six carries one deliberately bad value (wrong type, out of
range, unknown key or choice, a sweep of a field that cannot be swept, ...).

For each config:
  * `bnjax.config.from_dict` validates it (no JAX). A refusal must be a `ConfigError`
    whose message names a field (`table.key`, `[table]` or `arena`); an injected bad
    value must be refused and named. Refused configs are also given to the CLI, which
    must exit with code 2, print the message and compute nothing.
  * An accepted config has its start poses built in-process (`bnjax.grid.program_of`,
    `arena_of`, `make_batch`: the README's "build one program's batch") and checked: every
    body inside the walls and clear of every obstacle.
  * Then it runs through the CLI (`python -m bnjax.cli run CFG --out DIR --no-progress`)
    with a time limit, and the run directory is checked: exit code 0, status finished,
    results.csv with the documented columns in order and one row per replica per cell
    (per robot), trials_done = the cell's trials, every fitness finite and in [0, 1],
    best fitness = the running max of the initial best and the trial fitnesses,
    acceptances consistent with the rule, q within the mechanism's range, genomes valid
    (couplings in [0, n), outputs distinct and, with exclude_outputs, never fed by a
    sensor), start states of the last and best trials inside the arena. A run refused
    while its batches are built (random start poses that 64 tries missed: the config's
    check of the free room is a sampled one) counts as a refusal when the message names
    the field and the run directory is left empty.
  * The same experiment runs again in-process with one epoch a chunk, stopped after the
    first and resumed from its checkpoint (`Run.create`, `execute(stop_after=1)`,
    `Run.open`): results.csv, history.npz and final.npz must equal the CLI run's bit for
    bit (--no-resume-check skips it).
  * Then `bnjax report`, `bnjax analyse --rows 0 --history 1` (small searches; run again
    with the --trials its refusal names when a trial is too short, up to 200) and `bnjax
    export --replica 0` run on the finished directory (--post): each must exit 0, or 2
    with its own message; exit 1 (a traceback, or an analysis replay that misses the
    stored fitness) is a failure. A
    written export is exported again with `--mode adapt`, and both are run by
    scripts/check_export.py's stand-in for ARGoS (the controllers in lupa, closed loop in
    mode adapt) for up to three trials: every log must match bnjax tick for tick and,
    adapting, follow its protocol.

Failures are shrunk greedily (fields dropped, sweeps and sizes cut) while the same
failure signature reproduces, and the summary prints each one's smallest config and the
last lines of its error.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bnjax import config as cfg  # noqa: E402  (no JAX: the config module imports none)

PY = sys.executable
R = cfg.FOOTBOT.radius
TABLE_NAMES = [t for t in cfg.TABLES]
FIELD_RE = re.compile(r"\b(experiment|arena|network|sensing|robot|protocol|mechanism|run)\.[a-z_]+|\[[a-z_]+\]|\barena\b")
SWEEPABLE = [k for k, f in cfg.FIELDS.items() if f.sweepable and f.type is not list]
MAX_CELLS = 2


# ----------------------------------------------------------------------------- TOML
def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if v == math.inf:
            return "inf"
        if v == -math.inf:
            return "-inf"
        if v != v:
            return "nan"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(v)


def to_toml(d: dict) -> str:
    out = []
    for table in d:
        out.append(f"[{table}]")
        for k, v in d[table].items():
            out.append(f"{k} = {toml_value(v)}")
        out.append("")
    return "\n".join(out)


# ----------------------------------------------------------------------------- drawing
class Drawer:
    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def pick(self, seq):
        return seq[int(self.rng.integers(len(seq)))]

    def chance(self, p) -> bool:
        return bool(self.rng.random() < p)

    def unif(self, lo, hi, digits=4) -> float:
        return round(float(self.rng.uniform(lo, hi)), digits)

    # one field's value, inside its documented range / choices, edges on purpose
    def value(self, name: str, d: dict):
        f = cfg.FIELDS[name]
        if f.choices is not None:
            return self.pick(list(f.choices))
        if f.type is bool:
            return self.chance(0.5)
        special = {
            "network.n": lambda: self.pick([26, 27, 26, 27, 28, 30, 40, 60, 4, 5, 25]) if self.chance(0.5)
            else int(self.rng.integers(26, 61)),
            "network.k": lambda: self.pick([1, 5, 1, 5, 2, 3, 4]),
            "network.bias": lambda: self.pick([0.0, 1.0, 0.21, 0.5, 0.79, self.unif(0, 1)]),
            "network.output_bias": lambda: self.pick([0.0, 1.0, 0.5, self.unif(0, 1)]),
            "sensing.noise": lambda: self.pick([0.0, 0.0, 1.0, 0.01, self.unif(0, 0.3)]),
            "sensing.threshold": lambda: self.pick([0.0, 1.0, 0.1, self.unif(0, 1)]),
            "sensing.saturation": lambda: self.pick([0.0, 1.0, 0.9, self.unif(0, 1)]),
            "robot.wheel_speed": lambda: self.pick([0.0, 0.3, 0.05, self.unif(0, 0.3)]),
            "protocol.trials": lambda: int(self.rng.integers(1, 5)),
            "protocol.ticks": lambda: self.pick([1, 1, 2, int(self.rng.integers(1, 31))]),
            "protocol.initial_best": lambda: self.pick([-math.inf, 0.0, 0.5, 1.0, self.unif(-1, 0.5)]),
            "protocol.temperature": lambda: self.pick([0.0, 1e-3, 0.01, 1.0, 1e6]),
            "protocol.schedule_steps": lambda: self.pick([1, 2, 3, 1200, 10_000_000]),
            "protocol.schedule_rate": lambda: self.pick([0.0, 1.0, 0.5, self.unif(0, 1)]),
            "mechanism.q_min": lambda: self.pick([1, 1, 2, 6, 24]),
            "mechanism.q_max": lambda: self.pick([1, 6, 24, 25, 30, 100, 1000]),
            "mechanism.p_outputs": lambda: self.pick([0.0, 1.0, 0.5, self.unif(0, 1)]),
            "run.chunk_epochs": lambda: self.pick([1, 2, 3, 50]),
            "run.block_robots": lambda: self.pick([0, 1, 2, 3, 1000]),
            "robot.count": lambda: self.pick([1, 2, 3, 4]),
            "arena.size": lambda: self.pick([0.5, 1.0, 1.5, 2.0, 3.0, 6.0]),
            "arena.wall": lambda: self.pick([0.001, 0.05, 0.1, 0.2]),
            "arena.central_box": lambda: self.pick([0.0, 0.2, 0.5, 1.0]),
        }
        if name in special:
            return special[name]()
        if f.type is float:
            return self.unif(f.lo, f.hi)
        if f.type is int:
            return int(self.rng.integers(f.lo, min(f.hi, f.lo + 10) + 1))
        raise ValueError(name)

    # ------------------------------------------------------------------ arena
    def arena(self, d: dict, count: int):
        a = {}
        layout = self.pick(["paper", "paper", "walls", "none", "none"])
        if layout != "paper" or self.chance(0.3):
            a["layout"] = layout
        boxes, cyls = [], []
        if layout in ("paper", "walls"):
            size = self.pick([1.0, 1.5, 2.0, 3.0, 3.0, 4.0]) if self.chance(0.5) else 3.0
            wall = self.pick([0.001, 0.05, 0.1]) if self.chance(0.3) else 0.1
            if size != 3.0:
                a["size"] = size
            if wall != 0.1:
                a["wall"] = wall
            h = size / 2 - wall / 2
            if layout == "paper" and (size != 3.0 or self.chance(0.3)):
                a["central_box"] = self.pick([0.0, round(0.3 * size, 3), round(0.25 * size, 3)])
            for _ in range(int(self.rng.integers(0, 3))) if self.chance(0.4) else []:
                sx, sy = self.unif(0.05, 0.3, 3), self.unif(0.05, 0.3, 3)
                boxes.append([self.unif(-h + sx, h - sx, 3), self.unif(-h + sy, h - sy, 3), sx, sy])
            for _ in range(int(self.rng.integers(0, 3))) if self.chance(0.4) else []:
                r = self.unif(0.03, 0.2, 3)
                cyls.append([self.unif(-h + r, h - r, 3), self.unif(-h + r, h - r, 3), r])
        else:  # layout none: only listed obstacles
            kind = self.pick(["boxes", "cylinders", "both", "ring"])
            if kind == "ring":  # four boxes as walls, somewhere off centre
                cx, cy, s = self.unif(-3, 3, 2), self.unif(-3, 3, 2), self.pick([1.0, 2.0, 3.0])
                boxes += [[cx + s / 2, cy, 0.1, s], [cx - s / 2, cy, 0.1, s], [cx, cy + s / 2, s, 0.1],
                          [cx, cy - s / 2, s, 0.1]]
            if kind in ("boxes", "both"):
                for _ in range(int(self.rng.integers(1, 4))):
                    boxes.append([self.unif(-2, 2, 2), self.unif(-2, 2, 2), self.unif(0.1, 1.0, 2), self.unif(0.1, 1.0, 2)])
            if kind in ("cylinders", "both"):
                for _ in range(int(self.rng.integers(1, 3))):
                    cyls.append([self.unif(-2, 2, 2), self.unif(-2, 2, 2), self.pick([0.1, 0.5, 1.0, 2.0])])
        if boxes:
            a["boxes"] = boxes
        if cyls:
            a["cylinders"] = cyls
        start_pose = "random" if self.chance(0.35) else "fixed"
        if start_pose == "random":
            a["start_pose"] = "random"
        # fixed poses: sample free points with the library's own clearance function
        cell = dict(cfg.preset_values(d["experiment"]["preset"]))
        for k, v in a.items():
            cell["arena." + k] = tuple(tuple(x) for x in v) if isinstance(v, list) else v
        obstacles = cfg.arena_obstacles(cell)
        need = count if (count > 1 and start_pose == "fixed") else (1 if (a and start_pose == "fixed") else 0)
        poses = []
        lo, hi = cfg._bounds(*obstacles) if (obstacles[0] or obstacles[1]) else ((-1.5, -1.5), (1.5, 1.5))
        for _ in range(2000):
            if len(poses) >= need:
                break
            x, y = self.unif(lo[0], hi[0], 3), self.unif(lo[1], hi[1], 3)
            if layout in ("paper", "walls") and max(abs(x), abs(y)) > cell["arena.size"] / 2:
                continue
            if cfg.free_clearance(x, y, *obstacles)[0] > R + 0.005 and all(
                    math.hypot(x - p[0], y - p[1]) > 2 * R + 0.005 for p in poses):
                poses.append([x, y, self.pick([-90.0, 0.0, 45.0, 180.0, self.unif(-360, 360, 1)])])
        if need == 1 and poses and (a.get("layout", "paper") != "paper" or set(a) - {"start_pose"}):
            if self.chance(0.5) and count == 1:
                a["start"] = poses[0]
            else:
                a["starts"] = poses[:1]
        elif need > 1:
            a["starts"] = poses
        return a

    # ------------------------------------------------------------------ config
    def config(self, i: int) -> tuple[dict, str | None]:
        """(config dict, the field a deliberately bad value was put in, or None)."""
        rng = self.rng
        preset = self.pick(["paper", "authors"])
        d: dict = {"experiment": {"name": f"fuzz{i}", "preset": preset}}
        if self.chance(0.5):
            d["experiment"]["seed"] = int(rng.integers(0, 2**31 - 1)) if self.chance(0.5) else self.pick([0, 2**31 - 1])
        d["experiment"]["replicas"] = int(rng.integers(1, 4)) if self.chance(0.85) else self.pick([[0, 5], [7], [2, 0]])
        d["protocol"] = {"trials": self.value("protocol.trials", d), "ticks": self.value("protocol.ticks", d)}
        d["network"] = {"n": self.value("network.n", d)}
        d["mechanism"] = {"name": self.pick(list(cfg.MECHANISMS))}
        # robots
        count = 1
        if self.chance(0.3):
            count = self.pick([2, 2, 3, 4])
            d["robot"] = {"count": count, "physics": "dynamics2d" if self.chance(0.9) else "rule"}
            if self.chance(0.4):
                d["robot"]["network"] = self.pick(["own", "shared"])
            if isinstance(d["experiment"]["replicas"], int):
                d["experiment"]["replicas"] = min(d["experiment"]["replicas"], 2)
        elif self.chance(0.15):
            d["robot"] = {"physics": "dynamics2d"}
        # a random subset of the other fields
        skip = {"protocol.trials", "protocol.ticks", "network.n", "mechanism.name", "robot.count", "robot.physics",
                "robot.network"}
        for name in cfg.FIELDS:
            if name in skip or name.startswith("arena."):
                continue
            if self.chance(0.22):
                t, k = name.split(".")
                d.setdefault(t, {})[k] = self.value(name, d)
        # coherent bundles, on purpose
        if self.chance(0.25):  # identity coupling at the smallest n it allows
            d["mechanism"]["initial_coupling"] = "identity"
            d["network"]["n"] = self.pick([26, 26, 27])
            if self.chance(0.5):
                d["mechanism"]["perturbation"] = "with_replacement"
        if d["protocol"].get("acceptance") == "anneal" or self.chance(0.15):
            d["protocol"]["acceptance"] = "anneal"
            d["protocol"]["schedule"] = self.pick(list(cfg.SCHEDULES))
            if self.chance(0.7):
                d["protocol"]["schedule_steps"] = self.pick([1, 2, 3, 1200])
            if self.chance(0.7):
                d["protocol"]["schedule_rate"] = self.pick([0.0, 1.0, 0.5])
            if self.chance(0.5):
                d["protocol"]["temperature"] = self.pick([0.0, 0.01, 1.0, 1e6])
        if self.chance(0.2):  # q_min = q_max
            q = self.pick([1, 6, 24])
            d["mechanism"]["q_min"] = d["mechanism"]["q_max"] = q
        if "run" in d and "chunk_epochs" in d["run"] and self.chance(0.5):
            d["run"]["chunk_epochs"] = d["protocol"]["trials"] + int(rng.integers(1, 5))
        if self.chance(0.45) or count > 1:
            a = self.arena(d, count)
            if a:
                d["arena"] = a
        # a sweep of two values of one sweepable field
        if self.chance(0.35):
            name = self.pick([k for k in SWEEPABLE if k not in ("robot.count",) or count > 1])
            t, k = name.split(".")
            v1 = d.get(t, {}).get(k, None)
            if v1 is None or isinstance(v1, list):
                v1 = self.value(name, d)
            for _ in range(20):
                v2 = self.value(name, d)
                if v2 != v1 and not (name == "network.bias" and cfg.bias_code(v1) == cfg.bias_code(v2)) \
                        and not (cfg.FIELDS[name].type is float and np.float32(v1) == np.float32(v2)):
                    d.setdefault(t, {})[k] = [v1, v2]
                    break
        bad = self.inject(d) if self.chance(0.17) else None
        return d, bad

    # ------------------------------------------------------------------ bad values
    def inject(self, d: dict) -> str:
        """Put one bad value in d; return the name the refusal must mention."""
        kind = self.pick(["type", "range", "choice", "unknown_key", "unknown_table", "sweep_list_field",
                          "duplicate_sweep", "empty_sweep", "bad_box", "bad_start", "seed", "replicas"])
        numeric = [k for k, f in cfg.FIELDS.items() if f.type in (int, float) and f.lo is not None]
        if kind == "type":
            name = self.pick([k for k, f in cfg.FIELDS.items() if f.type is not list])
            f = cfg.FIELDS[name]
            bad = {int: self.pick(["5", 2.5, True]), float: self.pick(["0.1", True]), bool: self.pick([1, "true"]),
                   str: self.pick([3, True, 1.5])}[f.type]
        elif kind == "range":
            name = self.pick(numeric)
            f = cfg.FIELDS[name]
            if self.chance(0.5):
                bad = f.lo - (1 if f.type is int else 0.001 * max(1.0, abs(f.lo)) + 1e-6)
            else:
                bad = f.hi + (1 if f.type is int else 0.001 * max(1.0, abs(f.hi)))
        elif kind == "choice":
            name = self.pick([k for k, f in cfg.FIELDS.items() if f.choices])
            bad = self.pick(["bogus", "Direct", ""])
        elif kind == "unknown_key":
            t = self.pick([t for t in TABLE_NAMES if t != "experiment"])
            name = f"{t}.bogus_key"
            bad = 1
        elif kind == "unknown_table":
            d["bogus_table"] = {"x": 1}
            return "[bogus_table]"
        elif kind == "sweep_list_field":
            name = self.pick(["run.chunk_epochs", "run.block_robots"])
            bad = [1, 2]
        elif kind == "duplicate_sweep":
            name = self.pick(["network.bias", "sensing.noise", "network.k", "protocol.ticks"])
            v = self.value(name, d)
            bad = [v, v]
        elif kind == "empty_sweep":
            name = self.pick(["network.bias", "network.n", "mechanism.name"])
            bad = []
        elif kind == "bad_box":
            name = self.pick(["arena.boxes", "arena.cylinders"])
            bad = self.pick([[[0.0, 0.0, 1.0]], [[0.0, 0.0, -1.0, 1.0]], [[0.0, "x", 0.5, 0.5]], 3, [[0, 0, 0]]]) \
                if name == "arena.boxes" else self.pick([[[0.0, 0.0]], [[0.0, 0.0, -0.5]], [[0.0, 0.0, 0.0]]])
        elif kind == "bad_start":
            name = self.pick(["arena.start", "arena.starts"])
            bad = self.pick([[0.0, 0.0], [0.0, 0.0, 0.0, 0.0], ["a", 0, 0]]) if name == "arena.start" \
                else self.pick([[[0.0, 0.0]], [0.0, 0.0, 0.0]])
        elif kind == "seed":
            d["experiment"]["seed"] = self.pick([-1, 2**31, 1.5, "0"])
            return "experiment.seed"
        else:
            d["experiment"]["replicas"] = self.pick([0, -1, [], [1, 1], [-2], 2.0, 10_000_001])
            return "experiment.replicas"
        t, k = name.split(".")
        d.setdefault(t, {})[k] = bad
        return name


# ----------------------------------------------------------------------------- checks
def names_a_field(msg: str) -> bool:
    return bool(FIELD_RE.search(msg))


def expected_rows(exp) -> int:
    return sum(len(exp.replica_indices()) * c["robot.count"] for c in exp.cells())


def expected_header(exp) -> list[str]:
    extra = [k for k in exp.axes if k not in cfg.KEY_FIELDS]
    several = any(c["robot.count"] > 1 for c in exp.cells())
    h = ["n", "bias", "encoding", *extra, "replica", *(["robot"] if several else []), "trials_done",
         "best_fitness", "accepted_count", "first_trial_fitness", "last_trial_fitness", "mean_fitness_last10"]
    if several:
        h += ["contacts_last10", "clearance_last10"]
    return h


def pose_problems(cell, xs, ys, slack: float, what: str) -> list[str]:
    """Bodies outside the walls or overlapping an obstacle by more than `slack` (m)."""
    out = []
    boxes, circles = cfg.arena_obstacles(cell)
    for i, (x, y) in enumerate(zip(xs, ys)):
        if not (math.isfinite(x) and math.isfinite(y)):
            out.append(f"{what}[{i}] pose not finite: ({x}, {y})")
            continue
        if cell["arena.layout"] in ("paper", "walls"):
            inner = cell["arena.size"] / 2 - cell["arena.wall"] / 2
            if max(abs(x), abs(y)) > inner:
                out.append(f"{what}[{i}] centre ({x:.4f}, {y:.4f}) lies outside the walls (inner half-side {inner})")
                continue
        d, j = cfg.free_clearance(x, y, boxes, circles)
        if d < R - slack:
            kind = f"box {j} {list(boxes[j])}" if j < len(boxes) else f"cylinder {j - len(boxes)} {list(circles[j - len(boxes)])}"
            out.append(f"{what}[{i}] body at ({x:.4f}, {y:.4f}) overlaps {kind} (surface distance {d:.4f} < R = {R:.4f})")
    return out


def programs(exp) -> list[tuple[list[int], list]]:
    """(cell ids, cells) of each program, in the order the grid groups them."""
    groups: dict = {}
    for i, c in enumerate(exp.cells()):
        groups.setdefault(c.static(), []).append((i, c))
    return [([g[0] for g in group], [g[1] for g in group]) for group in groups.values()]


def initial_pose_check(exp) -> list[str]:
    """Start poses as the library builds them (make_batch), checked against the arena."""
    import jax

    from bnjax import grid

    problems = []
    for ids, cs in programs(exp):
        program = grid.program_of(cs)
        arena = grid.arena_of(cs[0])
        try:
            rows, params, life = grid.make_batch(exp, cs, ids, program, arena)
        except cfg.ConfigError as e:
            if not names_a_field(str(e)):  # a refusal while building (a random pose not found) must name it
                problems.append(f"make_batch refused naming no field: {e}")
            continue
        leaves = {jax.tree_util.keystr(p): np.asarray(v) for p, v in jax.tree_util.tree_flatten_with_path(life.sim)[0]}
        pos = next((v for k, v in leaves.items() if k.endswith(".pos") and "world" not in k), None)
        lo = next((v for k, v in leaves.items() if k.endswith(".pos_lo") and "world" not in k), None)
        if pos is None:
            problems.append(f"no pos leaf in life.sim: {list(leaves)}")
            continue
        p = pos.astype(np.float64) + (lo.astype(np.float64) if lo is not None else 0)
        p = p.reshape(-1, 2)
        problems += pose_problems(cs[0], p[:, 0], p[:, 1], 0.0, f"initial pose (program of {cs[0]['network.n']} nodes)")
    return problems


def q_range(c) -> tuple[int, int]:
    m = c["mechanism.name"]
    if m == "outputs":
        return 0, 2
    if m == "inputs_outputs":
        return 0, c["mechanism.q_max"] + 2
    return 0, c["mechanism.q_max"]


def check_run(exp, out: Path) -> list[str]:
    """Problems with a finished run directory."""
    p: list[str] = []
    meta = json.loads((out / "metadata.json").read_text())
    if meta.get("status") != "finished":
        p.append(f"metadata status = {meta.get('status')!r}, not 'finished'")
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    want = expected_header(exp)
    if header != want:
        p.append(f"results.csv header {header} != documented {want}")
    if len(body) != expected_rows(exp):
        p.append(f"results.csv has {len(body)} rows, expected {expected_rows(exp)} (cells x replicas x robots)")
    col = {h: i for i, h in enumerate(header)}
    for r, line in enumerate(body):
        for name in ("best_fitness", "first_trial_fitness", "last_trial_fitness", "mean_fitness_last10"):
            if name not in col:
                continue
            try:
                v = float(line[col[name]])
            except ValueError:
                p.append(f"results.csv row {r}: {name} = {line[col[name]]!r} is not a number")
                continue
            if not math.isfinite(v):
                p.append(f"results.csv row {r}: {name} = {v} not finite")
            elif name != "best_fitness" and not 0.0 <= v <= 1.0:
                p.append(f"results.csv row {r}: {name} = {v} outside [0, 1]")
        if "clearance_last10" in col and line[col["clearance_last10"]] != "":
            v = float(line[col["clearance_last10"]])
            if not (math.isfinite(v) and v >= 0):
                p.append(f"results.csv row {r}: clearance_last10 = {v}")
    h = dict(np.load(out / "history.npz"))
    cells = exp.cells()
    fit, acc, q, best = h["fitness"], h["accepted"], h["q"], h["best_fitness"]
    for i in range(len(fit)):
        c = cells[int(h["cell"][i])]
        e = c["protocol.trials"]
        if int(h["trials"][i]) != e:
            p.append(f"history row {i}: trials {h['trials'][i]} != cell's {e}")
        f = fit[i, :e].astype(np.float64)
        if not np.all(np.isfinite(f)):
            p.append(f"history row {i}: non-finite fitness {f}")
            continue
        if f.min() < 0 or f.max() > 1:
            p.append(f"history row {i}: fitness outside [0, 1]: {f}")
        if e < fit.shape[1] and not np.all(np.isnan(fit[i, e:])):
            p.append(f"history row {i}: padding past trials is not NaN")
        ib = float(np.float32(c["protocol.initial_best"]))
        run_max = np.maximum.accumulate(np.concatenate([[ib], f]))[1:]
        if not np.array_equal(best[i, :e].astype(np.float64), run_max.astype(np.float32).astype(np.float64)):
            p.append(f"history row {i}: best_fitness {best[i, :e]} != running max of initial_best {ib} and fitness {f}")
        prev = np.concatenate([[ib], run_max[:-1]])
        rule = c["protocol.acceptance"]
        if rule == "greater" and not np.array_equal(acc[i, :e], f > prev):
            p.append(f"history row {i}: accepted {acc[i, :e]} != fitness > best so far ({f} vs {prev})")
        if rule == "greater_equal" and not np.array_equal(acc[i, :e], f >= prev):
            p.append(f"history row {i}: accepted {acc[i, :e]} != fitness >= best so far ({f} vs {prev})")
        if rule == "anneal" and np.any((f > prev) & ~acc[i, :e]):
            p.append(f"history row {i}: anneal rejected an improvement: accepted {acc[i, :e]}, f {f}, best {prev}")
        lo_q, hi_q = q_range(c)
        qq = q[i, :e]
        if qq.min() < lo_q or qq.max() > hi_q:
            p.append(f"history row {i}: q {qq} outside [{lo_q}, {hi_q}]")
        if e > 1 and c["mechanism.name"] in ("inputs", "structure", "functions"):
            nz = qq[1:][qq[1:] > 0]
            if len(nz) and (nz.min() < c["mechanism.q_min"]):
                p.append(f"history row {i}: q {qq} below q_min {c['mechanism.q_min']}")
    if "contacts" in h:
        cc = h["contacts"]
        several = h["robot"] if "robot" in h else None
        for i in range(len(cc)):
            c = cells[int(h["cell"][i])]
            if c["robot.count"] > 1 and np.any(cc[i, :c["protocol.trials"]] < 0):
                p.append(f"history row {i}: negative contacts {cc[i]}")
        del several
    p += check_final(exp, out, h)
    return p


def check_final(exp, out: Path, h: dict) -> list[str]:
    p = []
    fin = dict(np.load(out / "final.npz"))
    for pi, (_, cs) in enumerate(programs(exp)):  # final.npz's p0/, p1/, ... in this order
        c = cs[0]
        n = c["network.n"]
        pre = f"p{pi}/"
        for which in ("best", "candidate", "last_candidate", "top_candidate"):
            cp = fin.get(f"{pre}{which}['coupling']")
            op = fin.get(f"{pre}{which}['outputs']")
            ip = fin.get(f"{pre}{which}['inputs']")
            if cp is not None and (cp.min() < 0 or cp.max() >= n):
                p.append(f"final {pre}{which} coupling outside [0, {n}): {cp.min()}..{cp.max()}")
            if ip is not None and (ip.min() < 0 or ip.max() >= n):
                p.append(f"final {pre}{which} inputs outside [0, {n})")
            if op is not None:
                o = op.reshape(-1, 2)
                if np.any(o[:, 0] == o[:, 1]):
                    bad = int(np.argmax(o[:, 0] == o[:, 1]))
                    p.append(f"final {pre}{which}['outputs'] row {bad}: both wheels driven by node {o[bad].tolist()} "
                             "(the two outputs must stay distinct)")
                if o.min() < 0 or o.max() >= n:
                    p.append(f"final {pre}{which}['outputs'] outside [0, {n})")
            if c["mechanism.exclude_outputs"] and c["mechanism.name"] in ("outputs", "inputs_outputs", "inputs"):
                if op is not None:
                    outs = op.reshape(-1, 2)
                else:
                    outs = np.tile(np.array([[n - 1, n - 2]]), (1, 1))
                coup = cp.reshape(-1, cp.shape[-1]) if cp is not None else None
                if coup is None:  # outputs mechanism: the coupling is the initial one (not in final.npz)
                    continue
                if len(outs) == 1:
                    outs = np.repeat(outs, len(coup), axis=0)
                fed = [np.intersect1d(coup[r], outs[r]) for r in range(len(coup))]
                hits = [r for r, x in enumerate(fed) if len(x)]
                if hits:
                    r = hits[0]
                    p.append(f"final {pre}{which}: exclude_outputs but sensor-fed output node(s) {fed[r].tolist()} "
                             f"in row {r} (outputs {outs[r].tolist()})")
        for which in ("last_start", "top_start"):
            for suffix in (".pos", ".robots.pos"):
                pos = fin.get(f"{pre}{which}{suffix}")
                if pos is None:
                    continue
                lo = fin.get(f"{pre}{which}{suffix}_lo")
                xy = pos.astype(np.float64) + (lo.astype(np.float64) if lo is not None else 0)
                xy = xy.reshape(-1, 2)
                # a body may end a substep inside what it first touches by one substep's approach:
                # 1 mm head-on at the foot-bot's 0.05 m/s (tests/test_dynamics2d.py), more when faster
                speed = max(cell["robot.wheel_speed"] for cell in cs)
                slack = max(1e-3, 2 * speed * cfg.FOOTBOT.dt / cfg.FOOTBOT.substeps + 5e-5)
                p += pose_problems(c, xy[:, 0], xy[:, 1], slack, f"final {pre}{which}")
    return p


def outputs_check(exp) -> list[str]:
    """Outputs mechanisms with exclude_outputs: the initial coupling (not stored for
    `outputs`) is needed; checked in-process on the built batch: no output node fed."""
    from bnjax import grid

    probs = []
    for ids, cs in programs(exp):
        c = cs[0]
        if c["mechanism.name"] != "outputs" or not c["mechanism.exclude_outputs"]:
            continue
        program = grid.program_of(cs)
        try:
            _, params, life = grid.make_batch(exp, cs, ids, program, grid.arena_of(c))
        except cfg.ConfigError:
            continue
        coup = np.asarray(params.coupling).reshape(-1, 24)
        outs = np.asarray(params.network.outputs).reshape(-1, 2)
        n = c["network.n"]
        free = [n - len(set(coup[r].tolist()) | set(outs[r].tolist())) for r in range(len(coup))]
        if min(free) == 0:
            probs.append(f"outputs mechanism with exclude_outputs: {min(free)} nodes are neither sensor-fed nor "
                         f"outputs (n = {n}, coupling {coup[0].tolist()}, outputs {outs[0].tolist()}): an output "
                         "has nowhere allowed to move")
    return probs


# ----------------------------------------------------------------------------- running
def tail(text: str, lines: int = 8) -> str:
    return "\n".join(text.strip().splitlines()[-lines:])


#: Commands run on every finished run directory (--post): each must exit 0, or 2 with a
#: message (bad input the command names, e.g. an arena the exporter cannot express, or a
#: history too short for an information measure); 1 (a traceback, or analyse's replay
#: missing its stored fitness) is a failure.
POST = ["report", "analyse", "export"]


#: The refusals (exit 2) of post commands, as "bnjax CMD: error: ..." lines: printed in the
#: summary, so that a refusal that is really a bug gets read (seed 15 found one: report
#: refusing every run faster than 0.05 m/s).
POST_REFUSALS: list[str] = []


#: analyse's settings in the fuzzer: row 0 alone, history 1 and small searches, so that the
#: replay of the row's best trial (which must give its stored fitness: exit 1 otherwise) and
#: the measures run on tiny runs too (with the default history 2 nearly every tiny run was
#: refused for too few samples, and analyse's replays went unchecked: seeds up to 29).
ANALYSE_ARGS = ["--rows", "0", "--history", "1", "--derrida-samples", "20", "--attractor-starts", "5",
                "--max-steps", "500", "--no-progress"]
#: At most this many trials replayed to give analyse the samples it asks for.
ANALYSE_MAX_TRIALS = 200


def analyse_retry(message: str, argv: list[str]) -> list[str] | None:
    """The analyse command again with the --trials its refusal names ("replay at least
    --trials N"), when N is at most ANALYSE_MAX_TRIALS and more than the command gave;
    None otherwise."""
    m = re.search(r"replay at least --trials (\d+)", message)
    given = int(argv[argv.index("--trials") + 1]) if "--trials" in argv else 1
    if not m or not given < int(m.group(1)) <= ANALYSE_MAX_TRIALS:
        return None
    keep = [a for i, a in enumerate(argv) if a != "--trials" and (i == 0 or argv[i - 1] != "--trials")]
    return [*keep, "--trials", m.group(1)]


def post_commands(out: Path, timeout: float) -> list[str]:
    """Problems of `bnjax report / analyse / export` on the finished run `out` (a
    refusal with a message is no problem; it is kept in POST_REFUSALS). An analyse refused
    for too few samples runs again with the trials it names (`analyse_retry`)."""
    argv = {"report": ["report", str(out), "--out", str(out / "report")],
            "analyse": ["analyse", str(out), "--out", str(out / "analysis"), *ANALYSE_ARGS],
            "export": ["export", str(out), "--replica", "0", "--out", str(out / "export")]}
    problems = []
    for name in POST:
        try:
            pr = subprocess.run([PY, "-m", "bnjax.cli", *argv[name]], capture_output=True, text=True,
                                timeout=timeout, cwd=ROOT)
            last = (pr.stderr.strip().splitlines() or ["(no stderr)"])[-1]
            again = analyse_retry(last, argv[name]) if name == "analyse" and pr.returncode == 2 else None
            if again is not None:
                POST_REFUSALS.append(last + " (then run with the trials it names)")
                pr = subprocess.run([PY, "-m", "bnjax.cli", *again], capture_output=True, text=True,
                                    timeout=timeout, cwd=ROOT)
        except subprocess.TimeoutExpired:
            problems.append(f"bnjax {name}: no result within {timeout} s")
            continue
        last = (pr.stderr.strip().splitlines() or ["(no stderr)"])[-1]
        if pr.returncode == 2 and last.startswith(f"bnjax {name}: error: "):
            POST_REFUSALS.append(last)
            continue
        if pr.returncode != 0:
            problems.append(f"bnjax {name}: exit code {pr.returncode}: {last}")
        elif name == "export":
            problems += export_check(out, timeout)
    return problems


def export_check(out: Path, timeout: float) -> list[str]:
    """The export of row 0 again with --mode adapt, then both run by the stand-in for
    ARGoS (scripts/check_export.py) for up to three trials (at most 3000 ticks)."""
    dirs = sorted(p.parent for p in (out / "export").glob("*/export.json"))
    cmd = [PY, "-m", "bnjax.cli", "export", str(out), "--replica", "0", "--out", str(out / "export_adapt"),
           "--mode", "adapt"]
    try:
        pr = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return [f"bnjax export --mode adapt: no result within {timeout} s"]
    last = (pr.stderr.strip().splitlines() or ["(no stderr)"])[-1]
    if pr.returncode == 2 and last.startswith("bnjax export: error: "):
        POST_REFUSALS.append(last + " (--mode adapt)")
    elif pr.returncode != 0:
        return [f"bnjax export --mode adapt: exit code {pr.returncode}: {last}"]
    else:
        dirs += sorted(p.parent for p in (out / "export_adapt").glob("*/export.json"))
    if not dirs:
        return []
    info = json.loads((dirs[0] / "export.json").read_text())
    trials = max(1, min(3, 3000 // int(info["ticks"])))
    check = [PY, str(ROOT / "scripts" / "check_export.py"), *map(str, dirs), "--ticks", str(trials * int(info["ticks"]))]
    try:
        pr = subprocess.run(check, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return [f"check_export: no result within {timeout} s"]
    if pr.returncode != 0:
        bad = [line for line in pr.stdout.splitlines() if "divergence" in line or "breaks" in line or "not an" in line]
        return [f"check_export: exit code {pr.returncode}: {tail(chr(10).join(bad) or pr.stderr, 3)}"]
    return []


RESUME = True  # --no-resume-check turns it off


def resume_check(exp, full: Path, work: Path) -> list[str]:
    """The same experiment in this process with one epoch per chunk, stopped after the
    first chunk and resumed from its checkpoint: results.csv, history.npz and final.npz
    must equal the uninterrupted CLI run's bit for bit (chunking and resume invariance)."""
    if max(c["protocol.trials"] for c in exp.cells()) < 2:
        return []
    from bnjax.runner import Run

    out = work / "resumed"
    shutil.rmtree(out, ignore_errors=True)
    run = Run.create(exp.replace(run__chunk_epochs=1), out)
    try:
        run.execute(progress=False, stop_after=1)
    finally:
        run.close()
    run = Run.open(out)
    try:
        if run.resumed_from != 1:
            return [f"resume: the run stopped after one epoch resumed from {run.resumed_from}, not 1"]
        run.execute(progress=False)
    finally:
        run.close()
    problems = []
    if (out / "results.csv").read_bytes() != (full / "results.csv").read_bytes():
        problems.append("resume: results.csv of the chunked, stopped and resumed run differs from the CLI run's")
    for name in ("history.npz", "final.npz"):
        with np.load(full / name) as a, np.load(out / name) as b:
            if sorted(a.files) != sorted(b.files):
                problems.append(f"resume: {name} keys differ: {sorted(set(a.files) ^ set(b.files))}")
                continue
            bad = [k for k in a.files if not np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f")]
            if bad:
                problems.append(f"resume: {name} differs in {bad[:5]}")
    return problems


def cli_run(toml_text: str, work: Path, timeout: float) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    path = work / "config.toml"
    path.write_text(toml_text)
    out = work / "run"
    t0 = time.perf_counter()
    try:
        pr = subprocess.run([PY, "-m", "bnjax.cli", "run", str(path), "--out", str(out), "--no-progress"],
                            capture_output=True, text=True, timeout=timeout, cwd=ROOT)
        rc, so, se = pr.returncode, pr.stdout, pr.stderr
    except subprocess.TimeoutExpired as e:
        rc, so, se = "timeout", (e.stdout or b"").decode() if isinstance(e.stdout, bytes) else (e.stdout or ""), \
            (e.stderr or b"").decode() if isinstance(e.stderr, bytes) else (e.stderr or "")
    return {"rc": rc, "stdout": so, "stderr": se, "out": out, "seconds": time.perf_counter() - t0}


def evaluate(d: dict, bad: str | None, work: Path, timeout: float, cli_refusals: bool, pose_checks: bool) -> dict:
    """Validate, run, check one config. Returns a record with 'status' in
    refused / ok / crash / suspicious, 'signature' and 'detail'."""
    if bad and d_get(d, bad) is None:  # a shrunk config without the injected value
        bad = None
    text = to_toml(d)
    rec = {"toml": text, "bad": bad, "status": None, "signature": None, "detail": "", "seconds": 0.0}
    try:
        exp = cfg.from_dict(d)
    except cfg.ConfigError as e:
        msg = str(e)
        rec.update(status="refused", detail=msg)
        problems = []
        if not names_a_field(msg):
            problems.append("refusal names no field")
        if bad and bad not in msg and not (bad.startswith("arena.") and "arena" in msg):
            problems.append(f"injected bad value in {bad} refused, but the message does not name {bad}")
        if cli_refusals:
            r = cli_run(text, work, timeout)
            rec["seconds"] = r["seconds"]
            if r["rc"] != 2:
                problems.append(f"CLI exit code {r['rc']} for a refused config (expected 2)")
            # from_dict labels its source "config", the CLI the file's name
            body = msg[len("config: "):] if msg.startswith("config: ") else msg
            if body not in r["stderr"]:
                problems.append("CLI stderr does not carry the validation message")
            if r["out"].exists() and any(r["out"].iterdir()):
                problems.append("CLI wrote into --out for a refused config")
        if problems:
            rec.update(status="suspicious", signature="refusal:" + problems[0].split(",")[0], detail=msg + "\n" +
                       "; ".join(problems))
        return rec
    except Exception as e:  # validation itself crashed: a bug
        rec.update(status="crash", signature=f"validator:{type(e).__name__}",
                   detail=tail("".join(traceback.format_exception(e)), 10))
        return rec
    if bad:
        rec.update(status="suspicious", signature=f"accepted-bad:{bad}",
                   detail=f"the deliberately bad value of {bad} = {toml_value(d_get(d, bad))} was accepted")
        # still run it: what does it do?
    problems = []
    if pose_checks:
        try:
            problems += initial_pose_check(exp)
            problems += outputs_check(exp)
        except Exception as e:
            problems.append(f"in-process build crashed: {type(e).__name__}: {e}")
    r = cli_run(text, work, timeout)
    rec["seconds"] = r["seconds"]
    if r["rc"] == "timeout":
        rec.update(status="crash", signature="timeout", detail=f"no result within {timeout} s\n" + tail(r["stderr"]))
        return rec
    last = (r["stderr"].strip().splitlines() or [""])[-1]
    if r["rc"] == 2 and "found no start pose" in last and names_a_field(last) and not problems:
        # refused while building the batches (random start poses that 64 tries missed: the
        # config's 2% check is a sampled one); the run directory must be left empty
        rec.update(status="refused", detail="late: " + last)
        if r["out"].exists() and any(r["out"].iterdir()):
            rec.update(status="suspicious", signature="late-refusal:run directory left behind")
        return rec
    if r["rc"] != 0:
        kind = "late-refusal" if r["rc"] == 2 else "crash"
        last = (r["stderr"].strip().splitlines() or ["(no stderr)"])[-1]
        sig = re.sub(r"[0-9.]+", "#", last)[:90]
        rec.update(status="crash", signature=f"{kind}:rc={r['rc']}:{sig}",
                   detail=f"rc {r['rc']} after validation accepted it\n" + tail(r["stderr"], 12))
        return rec
    try:
        problems += check_run(exp, r["out"])
    except Exception as e:
        problems.append(f"reading the outputs failed: {type(e).__name__}: {e}")
    if not problems:
        problems += post_commands(r["out"], timeout)
    if not problems and RESUME:
        try:
            problems += resume_check(exp, r["out"], work)
        except Exception as e:
            problems.append(f"resume check crashed: {type(e).__name__}: {e}")
    if problems:
        sig = re.sub(r"row \d+|\[[^\]]*\]|\([^)]*\)|-?[0-9][0-9.e+-]*", "#", problems[0])[:100]
        if rec["status"] is None:
            rec.update(status="suspicious", signature="check:" + sig, detail="\n".join(problems[:6]))
        else:
            rec["detail"] += "\n" + "\n".join(problems[:6])
        return rec
    if rec["status"] is None:
        rec["status"] = "ok"
    return rec


def d_get(d: dict, dotted: str):
    t, k = dotted.strip("[]").split(".") if "." in dotted else (dotted.strip("[]"), None)
    return d.get(t, {}).get(k) if k else d.get(t)


# ----------------------------------------------------------------------------- shrinking
def candidates(d: dict):
    """Smaller variants of d, most aggressive first."""
    import copy

    for t in list(d):
        if t == "experiment":
            continue
        e = copy.deepcopy(d)
        del e[t]
        yield e
    for t in list(d):
        for k in list(d[t]):
            if (t, k) == ("experiment", "preset"):
                continue
            e = copy.deepcopy(d)
            del e[t][k]
            if not e[t] and t != "experiment":
                del e[t]
            yield e
            v = d[t][k]
            if isinstance(v, list) and v and not isinstance(v[0], list) and t != "arena" and k != "replicas":
                for x in v:  # a sweep cut to one value
                    e = copy.deepcopy(d)
                    e[t][k] = x
                    yield e
            if isinstance(v, list) and len(v) > 1 and t == "arena" and isinstance(v[0], list) and k != "start":
                for j in range(len(v)):
                    e = copy.deepcopy(d)
                    e[t][k] = v[:j] + v[j + 1:]
                    yield e
    for t, k, small in (("protocol", "trials", 1), ("protocol", "ticks", 1), ("experiment", "replicas", 1)):
        if d.get(t, {}).get(k) not in (small, None) and not isinstance(d[t][k], list):
            e = copy.deepcopy(d)
            e[t][k] = small
            yield e


def shrink(d: dict, bad, sig: str, work: Path, timeout: float, budget: int, pose_checks: bool):
    """Greedy: keep any smaller variant with the same signature. Returns (d, record, runs used)."""
    used = 0
    best, best_rec = d, None
    improved = True
    while improved and used < budget:
        improved = False
        for e in candidates(best):
            if used >= budget:
                break
            try:
                cfg.from_dict(e)
                accepted = True
            except Exception:
                accepted = False
            if not accepted and not sig.startswith(("refusal", "validator")):
                continue
            used += 1
            rec = evaluate(e, bad, work / f"s{used}", timeout, cli_refusals=False, pose_checks=pose_checks)
            if rec["signature"] == sig:
                best, best_rec, improved = e, rec, True
                break
    return best, best_rec, used


# ----------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--count", type=int, default=60)
    ap.add_argument("--timeout", type=float, default=240.0, help="seconds per CLI run")
    ap.add_argument("--keep", default=None, help="keep every config and run directory here")
    ap.add_argument("--shrink-budget", type=int, default=30, help="CLI runs per distinct failure for shrinking")
    ap.add_argument("--no-cli-refusals", action="store_true", help="do not give refused configs to the CLI")
    ap.add_argument("--no-pose-checks", action="store_true", help="skip the in-process start-pose build checks")
    ap.add_argument("--json", default=None, help="write every record here")
    ap.add_argument("--no-resume-check", action="store_true",
                    help="skip the in-process run with one epoch a chunk, stopped after one and resumed")
    ap.add_argument("--post", default=",".join(POST),
                    help="commands run on every finished run (comma-separated; '' for none)")
    args = ap.parse_args(argv)
    global RESUME
    RESUME = not args.no_resume_check
    POST[:] = [c for c in args.post.split(",") if c]
    if set(POST) - {"report", "analyse", "export"}:
        ap.error(f"--post: allowed commands are report, analyse, export (got {args.post!r})")

    rng = np.random.default_rng(args.seed)
    drawer = Drawer(rng)
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="config_fuzz_"))
    root.mkdir(parents=True, exist_ok=True)
    records = []
    t_start = time.perf_counter()
    for i in range(args.count):
        d, bad = drawer.config(i)
        rec = evaluate(d, bad, root / f"c{i:03d}", args.timeout, not args.no_cli_refusals, not args.no_pose_checks)
        rec["index"], rec["dict"] = i, d
        records.append(rec)
        print(f"[{i:3d}] {rec['status']:10s} {rec['seconds']:6.1f}s {rec['signature'] or ''}"
              + (f"  (bad: {bad})" if bad else ""), flush=True)
        if rec["status"] in ("crash", "suspicious"):
            print("      " + rec["detail"].replace("\n", "\n      ")[:1500], flush=True)
    fuzz_s = time.perf_counter() - t_start

    # shrink each distinct failure signature once
    failures = [r for r in records if r["status"] in ("crash", "suspicious")]
    shrunk = {}
    for r in failures:
        sig = r["signature"]
        if sig in shrunk:
            shrunk[sig]["also"].append(r["index"])
            continue
        small, srec, used = (r["dict"], None, 0)
        if args.shrink_budget > 0:
            small, srec, used = shrink(r["dict"], r["bad"], sig, root / f"shrink{r['index']:03d}", args.timeout,
                                       args.shrink_budget, not args.no_pose_checks)
        shrunk[sig] = {"first": r["index"], "also": [], "toml": to_toml(small),
                       "detail": (srec or r)["detail"], "runs": used}
    total_s = time.perf_counter() - t_start

    counts = {s: sum(r["status"] == s for r in records) for s in ("refused", "ok", "crash", "suspicious")}
    ran = sum(r["status"] in ("ok",) or (r["status"] in ("crash", "suspicious") and not
              str(r["signature"]).startswith(("refusal", "validator"))) for r in records)
    print("\n================ summary ================")
    print(f"seed {args.seed}, {args.count} configs in {fuzz_s:.0f} s (+{total_s - fuzz_s:.0f} s shrinking); "
          f"work dir {root}")
    print(f"refused (clean): {counts['refused']}   ran: {ran}   ok: {counts['ok']}   "
          f"crashed: {counts['crash']}   suspicious: {counts['suspicious']}")
    print(f"injected bad values: {sum(1 for r in records if r['bad'])}, of which refused and named: "
          f"{sum(1 for r in records if r['bad'] and r['status'] == 'refused')}")
    kinds: dict[str, int] = {}
    for line in POST_REFUSALS:  # one line per kind: numbers and quoted values masked
        kind = re.sub(r"'[^']*'|\"[^\"]*\"|/\S+|-?[0-9][0-9.e+-]*", "#", line)[:160]
        kinds[kind] = kinds.get(kind, 0) + 1
    print(f"post-command refusals (exit 2, accepted; read them): {len(POST_REFUSALS)}")
    for kind, k in sorted(kinds.items(), key=lambda x: -x[1]):
        print(f"  {k:3d} x {kind}")
    for sig, s in shrunk.items():
        print(f"\n--- {sig}\n    configs {[s['first']] + s['also']} (shrunk in {s['runs']} runs); smallest config:")
        print("    " + s["toml"].strip().replace("\n", "\n    "))
        print("    error / findings (last lines):")
        print("    " + s["detail"].strip().replace("\n", "\n    ")[:2000])
    if args.json:
        Path(args.json).write_text(json.dumps([{k: v for k, v in r.items() if k != "dict"} | {"config": r["dict"]}
                                               for r in records], indent=1, default=str))
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)
    return 1 if (counts["crash"] or counts["suspicious"]) else 0


if __name__ == "__main__":
    sys.exit(main())
