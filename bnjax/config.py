"""The experiment as data: TOML configs, validated before any compute.

This module is the bottom floor of bnjax: it imports no JAX and no compute module, so
a config can be read, validated, expanded into its grid cells and fingerprinted
anywhere (the CLI does all of that before JAX starts).

A config has these tables (every field optional except `experiment.preset`; omitted
fields take the preset's value, see `PRESETS`):

  [experiment]  name, preset, seed, replicas
  [arena]       layout ("paper" | "walls" | "none"), size, wall, central_box, boxes,
                cylinders, start_pose ("fixed" | "random"), start = [x, y, heading_deg],
                starts = [[x, y, heading_deg], ...] (several robots)
  [network]     n, k, bias, self_loops, output_bias
  [sensing]     encoding ("direct" | "dual"), noise, threshold, saturation,
                noise_stream ("threefry" | "threefry16")
  [robot]       wheel_speed, physics ("rule" | "dynamics2d"), count, network ("own" | "shared")
  [protocol]    trials, ticks, acceptance ("greater" | "greater_equal" | "anneal"),
                retest, initial_best, temperature, schedule, schedule_steps, schedule_rate
  [mechanism]   name ("inputs" | "outputs" | "inputs_outputs" | "structure" |
                "functions"), initial_coupling, perturbation, q_min, q_max,
                exclude_outputs, p_outputs
  [run]         chunk_epochs, block_robots

**Sweeps.** A list where a single value is expected makes the field a grid axis
(`noise = [0.0, 0.01, 0.05]`). The cells of an experiment are the product of its axes
(in the order of `FIELDS`). Each field is either *static* (it fixes array shapes or
control flow: n, k, ticks, trials, the mechanism, the arena, the physics...; one
compiled program per value) or *traced* (a number inside the computation: bias, noise,
threshold, saturation, wheel speed, output bias, initial best, temperature, and the
encoding; vmapped inside one program). `Experiment.programs()` groups the cells by their static values. Under
`robot.physics = "dynamics2d"` the wheel speed is static too (the solver's drive
constants are computed from it: one program per wheel speed), so its numbers never
depend on which other cells share a run.

**Fingerprints.** `Experiment.fingerprint()` hashes every field that changes the numbers.
A field added after that format was fixed is left out while it holds the value every
earlier config implied (`FINGERPRINT_DEFAULTS`), so run directories and checkpoints
written before it existed keep their fingerprint and still resume.

**Keys.** A replica's key derives from (seed, n, bias, encoding, replica index) alone
(`bnjax.grid.replica_keys`), as it always has, so the stored results reproduce and adding
a value to an axis never changes another cell's numbers. Cells that differ only in other
fields (noise, mechanism, acceptance, arena, ...) share their replicas' keys: the same
networks, initial couplings and random streams, a paired design (common random numbers)
in which differences between cells come from the field alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
from pathlib import Path
from typing import Any

from bnjax.constants import FOOTBOT

ENCODINGS = ("direct", "dual")
MECHANISMS = ("inputs", "outputs", "inputs_outputs", "structure", "functions")
ACCEPTANCES = ("greater", "greater_equal", "anneal")
SCHEDULES = ("constant", "exponential", "cosine", "linear")
PERTURBATIONS = ("distinct_uncoupled", "with_replacement")
INITIAL_COUPLINGS = ("random", "identity")
START_POSES = ("fixed", "random")
LAYOUTS = ("paper", "walls", "none")
#: `robot.physics`: MODEL.md's velocity rule, or ARGoS's dynamics2d contact solver (bnjax.robot).
PHYSICS = ("rule", "dynamics2d")
#: `robot.network`: every robot of an arena its own network, or all clones of robot 0's.
NETWORKS = ("own", "shared")
#: Largest k: truth tables of 2**k entries are packed into one unsigned integer (uint32).
MAX_K = 5


class ConfigError(ValueError):
    """A config value is not allowed (the message names the field and what is allowed)."""


@dataclasses.dataclass(frozen=True)
class Field:
    """One config field.

    Attributes:
      type: int, float, bool, str or list (a list-valued field, never an axis).
      default: MODEL.md's value (the `paper` preset).
      traced: the value is an array inside the computation (vmapped in one program);
        otherwise it is static (one program per value).
      sweepable: a list of values makes the field a grid axis.
      lo, hi: inclusive range for numbers; choices: allowed strings.
      doc: one line for the docs and the error messages.
    """

    type: type
    default: Any
    traced: bool = False
    sweepable: bool = True
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    doc: str = ""


_R = FOOTBOT.radius
FIELDS: dict[str, Field] = {
    # [arena]: static (the arena's arrays are part of a program)
    "arena.layout": Field(str, "paper", choices=LAYOUTS, doc="walls of a square arena plus the central box, walls only, or nothing (only the listed boxes and cylinders)"),
    "arena.size": Field(float, 3.0, lo=0.5, hi=100.0, doc="side of the square arena (m), walls centred on its borders"),
    "arena.wall": Field(float, 0.1, lo=0.001, hi=10.0, doc="wall thickness (m)"),
    "arena.central_box": Field(float, 1.0, lo=0.0, hi=100.0, doc="side of the central square box (m), layout 'paper' only (0: none)"),
    "arena.boxes": Field(list, (), sweepable=False, doc="extra boxes [[cx, cy, size_x, size_y], ...] (m), after the layout's"),
    "arena.cylinders": Field(list, (), sweepable=False, doc="cylinders [[cx, cy, radius], ...] (m)"),
    "arena.start_pose": Field(str, "fixed", choices=START_POSES, doc="'fixed': every replica starts at arena.start; 'random': a uniform free pose per replica, drawn in the bounding box of the obstacles (boxes and cylinders)"),
    "arena.start": Field(list, (-1.25, 0.0, -90.0), sweepable=False, doc="[x, y, heading] of the fixed start pose (m, m, degrees): inside the bounding box of the obstacles, clear of every one"),
    "arena.starts": Field(list, (), sweepable=False, doc="[[x, y, heading], ...]: fixed start poses of several robots (m, m, degrees); robot r takes the r-th (empty: arena.start, one robot)"),
    # [network]
    "network.n": Field(int, 100, lo=4, hi=100_000, doc="nodes of each network"),
    "network.k": Field(int, 3, lo=1, hi=MAX_K, doc="inputs per node"),
    "network.self_loops": Field(bool, False, doc="a node may be one of its own inputs"),
    "network.bias": Field(float, 0.5, traced=True, lo=0.0, hi=1.0, doc="probability that a truth-table entry is 1"),
    "network.output_bias": Field(float, 0.5, traced=True, lo=0.0, hi=1.0, doc="bias of the two output nodes' tables"),
    # [sensing]
    "sensing.encoding": Field(str, "direct", traced=True, choices=ENCODINGS, doc="'direct': obstacle -> bit 1, wheel ON at node 1; 'dual': the mirror"),
    "sensing.noise": Field(float, 0.01, traced=True, lo=0.0, hi=1.0, doc="half-width of the uniform noise added to every reading"),
    "sensing.threshold": Field(float, 0.1, traced=True, lo=0.0, hi=1.0, doc="binarisation threshold (bit = reading > threshold, direct)"),
    "sensing.saturation": Field(float, 1.0, traced=True, lo=0.0, hi=1.0, doc="readings above it count as 1 in p_max (1.0: none)"),
    "sensing.noise_stream": Field(str, "threefry", choices=("threefry", "threefry16"), doc="random stream of the noise: 'threefry' (JAX's split + uniform, the stored results'), 'threefry16' (14 Threefry blocks a tick instead of 26, 16-bit draws: faster on 2 host devices, other numbers; bnjax.sensing)"),
    # [robot]
    "robot.wheel_speed": Field(float, 0.05, traced=True, lo=0.0, hi=0.3, doc="speed of a wheel that is ON (m/s); static under physics 'dynamics2d'"),
    "robot.physics": Field(str, "rule", choices=PHYSICS, doc="the body's physics: 'rule', MODEL.md's velocity rule; 'dynamics2d', ARGoS's own contact solver (slower, see docs/model.md; its wheel speed is static)"),
    "robot.count": Field(int, 1, lo=1, hi=256, doc="robots per arena (more than 1 needs physics 'dynamics2d'; each its own network, coupling, noise and adaptation)"),
    "robot.network": Field(str, "own", choices=NETWORKS, doc="several robots: 'own', each robot its own random network; 'shared', every robot starts with robot 0's network (clones with their own states)"),
    # [protocol]
    "protocol.trials": Field(int, 120, lo=1, hi=10_000_000, doc="trials (adaptation epochs) in a life"),
    "protocol.ticks": Field(int, 1200, lo=1, hi=10_000_000, doc="ticks per trial (10 ticks = 1 s)"),
    "protocol.acceptance": Field(str, "greater", choices=ACCEPTANCES, doc="keep a candidate if fitness > best, >= best, or by simulated annealing"),
    "protocol.retest": Field(bool, False, doc="after an acceptance that improves on the best (f > best) the next trial tests the same genome again"),
    "protocol.initial_best": Field(float, -math.inf, traced=True, doc="best fitness before trial 1 (-inf: trial 1 always accepted)"),
    "protocol.temperature": Field(float, 0.01, traced=True, lo=0.0, hi=1e6, doc="anneal: initial temperature T0 (fitness units)"),
    "protocol.schedule": Field(str, "constant", choices=SCHEDULES, doc="anneal: optax schedule of the temperature over epochs"),
    "protocol.schedule_steps": Field(int, 1200, lo=1, hi=10_000_000, doc="anneal: transition (exponential, linear) or decay (cosine) steps, in epochs"),
    "protocol.schedule_rate": Field(float, 0.5, lo=0.0, hi=1.0, doc="anneal: exponential decay rate per schedule_steps; cosine alpha; linear end value / T0"),
    # [mechanism]
    "mechanism.name": Field(str, "inputs", choices=MECHANISMS, doc="what adaptation changes (see bnjax.mechanisms)"),
    "mechanism.initial_coupling": Field(str, "random", choices=INITIAL_COUPLINGS, doc="'random': 24 distinct random nodes; 'identity': sensor s feeds node s"),
    "mechanism.perturbation": Field(str, "distinct_uncoupled", choices=PERTURBATIONS, doc="inputs: q distinct sensors to uncoupled nodes, or q random sensors to any node"),
    "mechanism.q_min": Field(int, 1, lo=1, hi=1000, doc="q ~ U{q_min..q_max} elements changed per proposal"),
    "mechanism.q_max": Field(int, 6, lo=1, hi=1000, doc="see q_min"),
    "mechanism.exclude_outputs": Field(bool, True, doc="couplings never feed the output nodes"),
    "mechanism.p_outputs": Field(float, 0.5, lo=0.0, hi=1.0, doc="inputs_outputs: probability that a proposal also moves an output"),
    # [run]
    "run.chunk_epochs": Field(int, 10, sweepable=False, lo=1, hi=10_000_000, doc="epochs per jitted call; a checkpoint after each chunk"),
    "run.block_robots": Field(int, 0, sweepable=False, lo=0, hi=100_000_000, doc="robots a device runs at once (cache-sized blocks, bnjax.blocks; the same numbers): 0 automatic, about 8 MiB of networks"),
}
EXPERIMENT_FIELDS = {"name": str, "preset": str, "seed": int, "replicas": int}
TABLES = ("experiment",) + tuple(dict.fromkeys(k.split(".")[0] for k in FIELDS))
#: Fields that enter a replica's key (see module doc), in key order.
KEY_FIELDS = ("network.n", "network.bias", "sensing.encoding")
#: Fields that are not part of the experiment's numbers (left out of the fingerprint).
RUN_FIELDS = ("run.chunk_epochs", "run.block_robots")
#: Fields added after the fingerprint format was fixed, with the value every config
#: written before them implied: the fingerprint leaves such a field out while it holds
#: that value (see module doc), so old run directories and checkpoints keep resuming.
#: Add a new field here with its old behaviour's value; never remove an entry.
FINGERPRINT_DEFAULTS: dict[str, Any] = {"robot.physics": "rule", "arena.starts": (), "robot.count": 1,
                                        "robot.network": "own", "sensing.noise_stream": "threefry"}

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "authors": {
        "protocol.trials": 1200,
        "protocol.retest": True,
        "protocol.initial_best": 0.0,
        "sensing.saturation": 0.9,
        "mechanism.initial_coupling": "identity",
        "mechanism.perturbation": "with_replacement",
        "mechanism.exclude_outputs": False,
    },
}


def preset_values(name: str) -> dict[str, Any]:
    """Every field's value in the named preset."""
    if name not in PRESETS:
        raise ConfigError(f"experiment.preset = {name!r}: allowed values are {sorted(PRESETS)}")
    return {k: PRESETS[name].get(k, f.default) for k, f in FIELDS.items()}


def bias_code(bias: float) -> int:
    """A bias as an integer (millionths): what a replica's key folds in."""
    return int(round(float(bias) * 1_000_000))


# ----------------------------------------------------------------------------- checks
def _type_name(t) -> str:
    return {int: "an integer", float: "a finite number", bool: "true or false", str: "a string",
            list: "a list"}.get(t, str(t))


def _check_type(name: str, value, t):
    if t is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        minus_inf_ok = name.split("[")[0] == "protocol.initial_best"  # also as a swept value, name[i]
        if ok and not math.isfinite(value) and not (minus_inf_ok and value == -math.inf):
            allowed = " or -inf" if minus_inf_ok else ""
            raise ConfigError(f"{name} = {value!r}: must be a finite number{allowed}")
    elif t is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, t)
    if not ok:
        raise ConfigError(f"{name} = {value!r}: must be {_type_name(t)}")


def _check_value(name: str, f: Field, value) -> Any:
    _check_type(name, value, f.type)
    if f.choices is not None and value not in f.choices:
        raise ConfigError(f"{name} = {value!r}: allowed values are {list(f.choices)}")
    if f.type in (int, float):
        if (f.lo is not None and value < f.lo) or (f.hi is not None and value > f.hi):
            raise ConfigError(f"{name} = {value!r}: must lie in [{f.lo}, {f.hi}]")
        if f.type is float:
            value = float(value)
    return value


def _float32(x: float) -> float:
    import numpy as np

    return float(np.float32(x))


# ----------------------------------------------------------------------------- experiment
@dataclasses.dataclass(frozen=True)
class Cell:
    """One grid cell: every field's value (a dict "table.field" -> value)."""

    values: dict

    def __getitem__(self, name):
        return self.values[name]

    def static(self) -> tuple:
        """The static fields' values: cells with equal `static()` share one program.
        Under physics "dynamics2d" the wheel speed is one of them (see module doc)."""
        out = tuple((k, _freeze(self.values[k])) for k, f in FIELDS.items() if not f.traced and k not in RUN_FIELDS)
        if self.values["robot.physics"] == "dynamics2d":
            out += (("robot.wheel_speed", self.values["robot.wheel_speed"]),)
        return out


def _freeze(v):
    return tuple(_freeze(x) for x in v) if isinstance(v, (list, tuple)) else v


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A validated experiment.

    Attributes:
      name, preset, seed, replicas: from [experiment]; `replicas` is a count or a tuple
        of explicit replica indices.
      values: every field's value, "table.field" -> value; a grid axis holds a tuple.
    """

    name: str
    preset: str
    seed: int
    replicas: int | tuple[int, ...]
    values: dict

    def __getitem__(self, name: str):
        return self.values[name]

    @property
    def axes(self) -> dict[str, tuple]:
        """The swept fields (in `FIELDS` order) and their values."""
        return {k: v for k, v in self.values.items() if FIELDS[k].sweepable and isinstance(v, tuple)}

    def replica_indices(self) -> tuple[int, ...]:
        return tuple(range(self.replicas)) if isinstance(self.replicas, int) else tuple(self.replicas)

    def cells(self) -> list[Cell]:
        """Every cell, the product of the axes in `FIELDS` order."""
        axes = self.axes
        out = []
        for combo in itertools.product(*axes.values()):
            v = dict(self.values)
            v.update(zip(axes, combo))
            out.append(Cell(v))
        return out

    def programs(self) -> list[list[Cell]]:
        """The cells grouped by their static values, in order of first appearance."""
        groups: dict[tuple, list[Cell]] = {}
        for c in self.cells():
            groups.setdefault(c.static(), []).append(c)
        return list(groups.values())

    @property
    def chunk_epochs(self) -> int:
        return self.values["run.chunk_epochs"]

    @property
    def block_robots(self) -> int:
        return self.values["run.block_robots"]

    @property
    def trials(self) -> int:
        """The longest life of any cell (epochs the runner loops over)."""
        t = self.values["protocol.trials"]
        return max(t) if isinstance(t, tuple) else t

    @property
    def robot_steps(self) -> int:
        r = len(self.replica_indices())
        return sum(c["protocol.trials"] * c["protocol.ticks"] * c["robot.count"] * r for c in self.cells())

    def to_dict(self) -> dict[str, Any]:
        """The experiment as nested tables, every field written out."""
        d: dict[str, Any] = {"experiment": {"name": self.name, "preset": self.preset, "seed": self.seed,
                                            "replicas": self.replicas if isinstance(self.replicas, int)
                                            else list(self.replicas)}}
        for k, v in self.values.items():
            table, key = k.split(".")
            d.setdefault(table, {})[key] = _plain(v)
        return d

    def fingerprint(self) -> str:
        """Hash of everything that changes the numbers (not the name or the chunking).
        Fields of `FINGERPRINT_DEFAULTS` are left out while they hold their value there."""
        d = self.to_dict()
        d["experiment"].pop("name")
        d.pop("run")
        for name, legacy in FINGERPRINT_DEFAULTS.items():
            if self.values[name] == legacy:
                table, key = name.split(".")
                d[table].pop(key)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def replace(self, **values) -> Experiment:
        """A copy with fields replaced, by "table.field" written as table__field, or
        replicas= / seed=; validated again."""
        d = self.to_dict()
        for k, v in values.items():
            if k in ("replicas", "seed", "name"):
                d["experiment"][k] = v
            else:
                table, sep, key = k.partition("__")
                if not sep or not table or not key or "__" in key:
                    raise ConfigError(f"replace({k}=...): give a field as table__field (e.g. network__bias for "
                                      "network.bias), or replicas=, seed=, name=")
                d.setdefault(table, {})[key] = v
        return from_dict(d)


def _plain(v):
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


def from_dict(d: dict[str, Any], source: str = "config") -> Experiment:
    """Validate a parsed config and build the Experiment.

    Raises:
      ConfigError naming the field, the value and what is allowed.
    """
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: a config is a TOML document of tables")
    for key in d:
        if key not in TABLES:
            raise ConfigError(f"{source}: unknown table [{key}]; allowed tables: {list(TABLES)}")
        if not isinstance(d[key], dict):
            raise ConfigError(f"{source}: [{key}] must be a table")
    ex = dict(d.get("experiment", {}))
    for key, value in ex.items():
        if key not in EXPERIMENT_FIELDS:
            raise ConfigError(f"experiment.{key}: unknown key; allowed keys: {sorted(EXPERIMENT_FIELDS)}")
        if not (key == "replicas" and isinstance(value, list)):
            _check_type(f"experiment.{key}", value, EXPERIMENT_FIELDS[key])
    if "preset" not in ex:
        raise ConfigError(f"experiment.preset is required; allowed values are {sorted(PRESETS)}")
    values = preset_values(ex["preset"])
    seed = ex.get("seed", 0)
    if not 0 <= seed <= 2**31 - 1:
        raise ConfigError(f"experiment.seed = {seed}: must lie in [0, 2147483647]")
    replicas = ex.get("replicas", 10)
    if isinstance(replicas, list):
        if not replicas or any(not isinstance(r, int) or isinstance(r, bool) or r < 0 for r in replicas) \
                or len(set(replicas)) != len(replicas):
            raise ConfigError(f"experiment.replicas = {replicas}: a count or a list of distinct indices >= 0")
        replicas = tuple(replicas)
    elif not 1 <= replicas <= 10_000_000:
        raise ConfigError(f"experiment.replicas = {replicas}: must lie in [1, 10000000]")

    for table, entries in d.items():
        if table == "experiment":
            continue
        for key, value in entries.items():
            name = f"{table}.{key}"
            if name not in FIELDS:
                allowed = sorted(k.split(".")[1] for k in FIELDS if k.startswith(table + "."))
                raise ConfigError(f"{name}: unknown key; allowed keys: {allowed}")
            values[name] = _parse_field(name, FIELDS[name], value)
    exp = Experiment(name=ex.get("name", ex["preset"]), preset=ex["preset"], seed=seed, replicas=replicas,
                     values=values)
    _validate_cells(exp)
    return exp


def _parse_field(name: str, f: Field, value):
    if f.type is list:
        if isinstance(value, tuple):  # a list field's value as `Experiment` holds it (tuples)
            value = [list(v) if isinstance(v, tuple) else v for v in value]
        return _parse_list_field(name, value)
    if isinstance(value, list):
        if not f.sweepable:
            raise ConfigError(f"{name} = {value!r}: this field cannot be swept (give one value)")
        if not value:
            raise ConfigError(f"{name} = []: a swept field needs at least one value")
        vals = tuple(_check_value(f"{name}[{i}]", f, v) for i, v in enumerate(value))
        if len(set(vals)) != len(vals):
            raise ConfigError(f"{name} = {value}: values must be distinct")
        if f.type is float and f.traced and len({_float32(v) for v in vals}) != len(vals):
            raise ConfigError(f"{name} = {value}: values must differ in float32 (the precision it is computed in)")
        if name == "network.bias" and len({bias_code(v) for v in vals}) != len(vals):
            raise ConfigError(f"{name} = {value}: values closer than 1e-6 map to the same replica keys; "
                              "give biases that differ in their first six decimals")
        return vals
    return _check_value(name, f, value)


def _parse_list_field(name: str, value):
    _check_type(name, value, list)
    if name == "arena.start":
        if not _is_pose(value):
            raise ConfigError(f"{name} = {value!r}: must be [x, y, heading_degrees], three finite numbers")
        return tuple(float(v) for v in value)
    if name == "arena.starts":
        for i, item in enumerate(value):
            if not _is_pose(item):
                raise ConfigError(f"{name}[{i}] = {item!r}: must be [x, y, heading_degrees], three finite numbers")
        return tuple(tuple(float(v) for v in item) for item in value)
    width = 4 if name == "arena.boxes" else 3
    what = "[cx, cy, size_x, size_y]" if width == 4 else "[cx, cy, radius]"
    out = []
    for i, item in enumerate(value):
        if (not isinstance(item, list) or len(item) != width
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in item)):
            raise ConfigError(f"{name}[{i}] = {item!r}: must be {what}, {width} finite numbers (m)")
        if any(v <= 0 for v in item[2:]):
            raise ConfigError(f"{name}[{i}] = {item!r}: sizes and radii must be positive (m)")
        out.append(tuple(float(v) for v in item))
    return tuple(out)


def _is_pose(value) -> bool:
    return isinstance(value, list) and len(value) == 3 and all(
        not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) for v in value)


def start_poses(cell) -> list[tuple[float, float, float]]:
    """The fixed start poses (x, y, heading in degrees) of a cell's `robot.count` robots:
    the first robot.count of `arena.starts`, or `arena.start` when that list is empty."""
    starts = cell["arena.starts"]
    return list(starts[:cell["robot.count"]]) if starts else [cell["arena.start"]]


def arena_obstacles(cell) -> tuple[list[tuple], list[tuple]]:
    """(boxes [(cx, cy, sx, sy)], circles [(cx, cy, r)]) of a cell's arena, in arena order:
    the layout's walls (x = +size/2, x = -size/2, y = +size/2, y = -size/2), its central box,
    then `arena.boxes`; circles are `arena.cylinders`."""
    layout, size, wall, central = cell["arena.layout"], cell["arena.size"], cell["arena.wall"], cell["arena.central_box"]
    boxes: list[tuple] = []
    if layout in ("paper", "walls"):
        h = size / 2
        boxes += [(h, 0.0, wall, size), (-h, 0.0, wall, size), (0.0, h, size, wall), (0.0, -h, size, wall)]
    if layout == "paper" and central > 0:
        boxes.append((0.0, 0.0, central, central))
    boxes += list(cell["arena.boxes"])
    return boxes, list(cell["arena.cylinders"])


def free_clearance(x: float, y: float, boxes, circles) -> tuple[float, int]:
    """(smallest distance from (x, y) to an obstacle's surface (negative inside), index of
    that obstacle in arena order, boxes first)."""
    best, which = math.inf, -1
    for i, (cx, cy, sx, sy) in enumerate(boxes):
        dx = max(abs(x - cx) - sx / 2, 0.0)
        dy = max(abs(y - cy) - sy / 2, 0.0)
        inside = abs(x - cx) <= sx / 2 and abs(y - cy) <= sy / 2
        d = -min(sx / 2 - abs(x - cx), sy / 2 - abs(y - cy)) if inside else math.hypot(dx, dy)
        if d < best:
            best, which = d, i
    for j, (cx, cy, r) in enumerate(circles):
        d = math.hypot(x - cx, y - cy) - r
        if d < best:
            best, which = d, len(boxes) + j
    return best, which


def _validate_cells(exp: Experiment) -> None:
    """Checks that involve several fields, on every cell."""
    seen_arenas = set()
    for cell in exp.programs():
        c = cell[0]
        where = _cell_label(exp, c)
        n, k = c["network.n"], c["network.k"]
        if k > n - (0 if c["network.self_loops"] else 1):
            raise ConfigError(f"network.k = {k} with network.n = {n}{where}: a node's k inputs are distinct "
                              f"nodes{'' if c['network.self_loops'] else ' other than itself'}")
        if c["mechanism.q_min"] > c["mechanism.q_max"]:
            raise ConfigError(f"mechanism.q_min = {c['mechanism.q_min']} > mechanism.q_max = {c['mechanism.q_max']}"
                              f"{where}: q_min must be <= q_max")
        s = FOOTBOT.num_sensors
        mech = c["mechanism.name"]
        needs_inputs = mech in ("inputs", "inputs_outputs")
        if needs_inputs and c["mechanism.q_max"] > s:
            raise ConfigError(f"mechanism.q_max = {c['mechanism.q_max']}: must lie in [1, {s}] for mechanism "
                              f"{mech!r} (it moves sensors)")
        if c["mechanism.initial_coupling"] == "identity" and n < s + 2:
            raise ConfigError(f"network.n = {n}{where}: mechanism.initial_coupling = 'identity' feeds nodes "
                              f"0..{s - 1} and needs n >= {s + 2} so that the output nodes n-1, n-2 are not fed")
        distinct = c["mechanism.initial_coupling"] == "random" or (
            needs_inputs and c["mechanism.perturbation"] == "distinct_uncoupled")
        if distinct and n < s + 3:
            raise ConfigError(f"network.n = {n}{where}: must be >= {s + 3} when sensors need distinct free "
                              "non-output nodes (random initial coupling or distinct_uncoupled perturbation)")
        if mech in ("outputs", "inputs_outputs") and c["mechanism.exclude_outputs"] and n < s + 3:
            # the 24 sensor-fed nodes and the two outputs fill n = 26: a moved output
            # would have to land on a sensor-fed node, which exclude_outputs forbids
            raise ConfigError(f"network.n = {n}{where}: mechanism.name = {mech!r} with "
                              f"mechanism.exclude_outputs = true needs n >= {s + 3}, so that an output can move to "
                              f"a node that is neither sensor-fed ({s} nodes) nor the other output; or set "
                              "mechanism.exclude_outputs = false")
        # every field _validate_robots and _validate_arena read that a sweep can vary
        arena_key = (c["arena.layout"], c["arena.size"], c["arena.wall"], c["arena.central_box"],
                     c["arena.start_pose"], c["robot.count"], c["robot.physics"])
        if arena_key not in seen_arenas:
            seen_arenas.add(arena_key)
            _validate_robots(c, where)
            _validate_arena(c, where)


def _validate_robots(c: Cell, where: str) -> None:
    m = c["robot.count"]
    if m > 1 and c["robot.physics"] != "dynamics2d":
        raise ConfigError(f"robot.count = {m} needs robot.physics = 'dynamics2d', not {c['robot.physics']!r}: the "
                          "velocity rule does not model robots pushing robots (docs/model.md, 'Several robots in "
                          f"one arena'){where}")
    if m > 1 and c["arena.start_pose"] == "fixed" and len(c["arena.starts"]) < m:
        raise ConfigError(f"robot.count = {m} with arena.start_pose = 'fixed' needs {m} poses in arena.starts, "
                          f"which lists {len(c['arena.starts'])}{where}; or use arena.start_pose = 'random'")
    if m > 1:
        fit = robots_that_fit(c)
        if m > fit:
            raise ConfigError(f"robot.count = {m}: at most {fit} robots fit in this arena with the start "
                              f"clearances of docs/model.md (centres more than 2R = {2 * _R:.4f} m apart, bodies "
                              f"1 cm clear of every obstacle; counted on a hexagonal packing){where}")
        most = fit // RANDOM_FIT_FRACTION
        if c["arena.start_pose"] == "random" and m > most:
            raise ConfigError(f"robot.count = {m} with arena.start_pose = 'random': at most {most} robots (1/"
                              f"{RANDOM_FIT_FRACTION} of the {fit} that fit) are drawn reliably by rejection; list "
                              f"the poses in arena.starts for denser arenas{where}")


_FIT_CACHE: dict = {}
#: Random start poses are drawn by rejection (`bnjax.swarm.random_poses`); this fraction
#: of what fits keeps every robot's 64 candidates likely to hold a free one.
RANDOM_FIT_FRACTION = 8


def robots_that_fit(cell, clearance: float = 0.01) -> int:
    """How many robots fit in a cell's arena with MODEL.md's start clearances, counted on a
    hexagonal lattice of spacing 2R + 1 mm (the densest packing of equal disks) whose
    points are kept where the body clears every obstacle by `clearance` (m); the best of
    16 lattice offsets. A packing that works, so a lower bound on what fits (cached)."""
    boxes, circles = arena_obstacles(cell)
    key = (tuple(boxes), tuple(circles), clearance)
    if key in _FIT_CACHE:
        return _FIT_CACHE[key]
    (lox, loy), (hix, hiy) = _bounds(boxes, circles)
    s = 2 * _R + 1e-3
    h = s * math.sqrt(3) / 2
    best = 0
    for ox in (0.0, s / 4, s / 2, 3 * s / 4):
        for oy in (0.0, h / 4, h / 2, 3 * h / 4):
            count, row, y = 0, 0, loy + oy
            while y <= hiy:
                x = lox + ox + (s / 2 if row % 2 else 0.0)
                while x <= hix:
                    count += free_clearance(x, y, boxes, circles)[0] > _R + clearance
                    x += s
                y += h
                row += 1
            best = max(best, count)
    _FIT_CACHE[key] = best
    return best


def _validate_start_poses(c: Cell, boxes, circles, where: str) -> None:
    """Fixed start poses: every centre inside the obstacles' bounding box (the arena a
    replay's `robot.check_pose` and the random poses use: inside the walls, for a walled
    layout), every body clear of every obstacle, centres more than 2R apart."""
    poses = start_poses(c)
    name = "arena.starts" if c["arena.starts"] else "arena.start"
    lo, hi = _bounds(boxes, circles)
    for i, (x, y, _) in enumerate(poses):
        label = f"{name}[{i}] = {list(poses[i])}" if c["arena.starts"] else f"{name} = {list(poses[i])}"
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]):
            raise ConfigError(f"{label}: lies outside the arena, the bounding box [{lo[0]:g}, {hi[0]:g}] x "
                              f"[{lo[1]:g}, {hi[1]:g}] of its obstacles (walls, boxes, cylinders){where}")
        d, j = free_clearance(x, y, boxes, circles)
        if d < _R:
            what = f"box {j} {list(boxes[j])}" if j < len(boxes) else f"cylinder {j - len(boxes)} {list(circles[j - len(boxes)])}"
            raise ConfigError(f"{label}: the robot body (radius {_R:.4f} m) overlaps {what} (arena order: walls, "
                              f"central box, arena.boxes; then arena.cylinders){where}")
    for i in range(len(poses)):
        for j in range(i + 1, len(poses)):
            dist = math.hypot(poses[i][0] - poses[j][0], poses[i][1] - poses[j][1])
            if dist <= 2 * _R:
                raise ConfigError(f"arena.starts[{i}] = {list(poses[i])} and arena.starts[{j}] = {list(poses[j])}: "
                                  f"the two robots overlap (centres {dist:.4f} m apart; they must be more than "
                                  f"2R = {2 * _R:.4f} m apart){where}")


def _cell_label(exp: Experiment, cell: Cell) -> str:
    parts = [f"{k} = {cell[k]!r}" for k in exp.axes if not FIELDS[k].traced]
    return f" (in the cell {', '.join(parts)})" if parts else ""


def _validate_arena(c: Cell, where: str) -> None:
    boxes, circles = arena_obstacles(c)
    if c["arena.layout"] in ("paper", "walls"):
        h = c["arena.size"] / 2
        if c["arena.wall"] >= h:
            raise ConfigError(f"arena.wall = {c['arena.wall']}: must be smaller than half of arena.size = {c['arena.size']}")
        if c["arena.layout"] == "paper" and c["arena.central_box"] >= 2 * (h - c["arena.wall"] / 2) - 4 * _R:
            raise ConfigError(f"arena.central_box = {c['arena.central_box']}: leaves no room for a robot inside "
                              f"the walls (arena.size = {c['arena.size']})")
        for name, items in (("arena.boxes", c["arena.boxes"]), ("arena.cylinders", c["arena.cylinders"])):
            for i, it in enumerate(items):
                ext = (it[2] / 2, it[3] / 2) if len(it) == 4 else (it[2], it[2])
                if abs(it[0]) + ext[0] > h or abs(it[1]) + ext[1] > h:
                    raise ConfigError(f"{name}[{i}] = {list(it)}: lies (partly) outside the arena, whose walls "
                                      f"are centred at x, y = +-{h}{where}")
    if not boxes and not circles:
        raise ConfigError("arena: no obstacles at all (layout 'none' and no boxes or cylinders); the robot "
                          "would drive off forever")
    if c["arena.start_pose"] == "fixed":
        _validate_start_poses(c, boxes, circles, where)
    else:
        lo, hi = _bounds(boxes, circles)
        import numpy as np

        pts = np.random.default_rng(0).uniform(lo, hi, (512, 2))  # the first 512 of the 4096 it once drew
        free = sum(free_clearance(px, py, boxes, circles)[0] > _R + 0.01 for px, py in pts)
        if free < 8:
            raise ConfigError(f"arena.start_pose = 'random': under 2% of the obstacles' bounding box is free for "
                              f"the robot ({free} of 512 sampled points); random_pose would fail{where}")


def _bounds(boxes, circles):
    xs = [b[0] - b[2] / 2 for b in boxes] + [c[0] - c[2] for c in circles]
    ys = [b[1] - b[3] / 2 for b in boxes] + [c[1] - c[2] for c in circles]
    xe = [b[0] + b[2] / 2 for b in boxes] + [c[0] + c[2] for c in circles]
    ye = [b[1] + b[3] / 2 for b in boxes] + [c[1] + c[2] for c in circles]
    return (min(xs), min(ys)), (max(xe), max(ye))


# ----------------------------------------------------------------------------- files
def load(path: str | Path, replicas: int | None = None) -> Experiment:
    """Read and validate a TOML config file; `replicas` overrides experiment.replicas."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    if path.is_dir():
        raise ConfigError(f"config file {str(path)!r} is a directory, not a TOML file")
    try:
        text = path.read_bytes().decode("utf-8")
    except PermissionError:
        raise ConfigError(f"config file {str(path)!r} cannot be read (permission denied)") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"config file {str(path)!r} is not UTF-8 text ({e.reason} at byte {e.start})") from None
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    if replicas is not None:
        d.setdefault("experiment", {})["replicas"] = replicas
    return from_dict(d, str(path))


def dumps(exp: Experiment) -> str:
    """The experiment as TOML, every field written out (what `bnjax run` stores)."""
    lines = []
    for table, values in exp.to_dict().items():
        lines.append(f"[{table}]")
        for k, v in values.items():
            lines.append(f"{k} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "-inf" if v == -math.inf else ("inf" if v == math.inf else repr(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v)
    return str(v)


def describe_fields() -> str:
    """Markdown table of every field (for the docs)."""
    rows = ["| field | default | kind | allowed | meaning |", "|---|---|---|---|---|"]
    for k, f in FIELDS.items():
        kind = "list" if f.type is list else ("traced" if f.traced else "static")
        allowed = (", ".join(f.choices) if f.choices else
                   (f"[{f.lo}, {f.hi}]" if f.lo is not None else ("true/false" if f.type is bool else "")))
        rows.append(f"| `{k}` | `{_toml_value(_plain(f.default))}` | {kind} | {allowed} | {f.doc} |")
    return "\n".join(rows)
