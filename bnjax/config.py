"""Experiment configuration: TOML files, validated before any compute.

A config has three tables:
  [experiment]  preset, seed, sizes, biases, encodings, replicas, name
  [protocol]    any `bnjax.protocol.Protocol` field, overriding the preset
  [run]         chunk_epochs (epochs per jitted call and checkpoint)
Unknown keys, wrong types and out-of-range values raise `ConfigError` naming the
field, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from pathlib import Path
from typing import Any

from bnjax.constants import FOOTBOT
from bnjax.grid import ENCODINGS, Grid
from bnjax.protocol import ACCEPTANCES, INITIAL_COUPLINGS, PERTURBATIONS, PRESETS, START_POSES, Protocol


class ConfigError(ValueError):
    """A config value is not allowed."""


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A validated experiment: the grid, the protocol and how to run it."""

    name: str
    preset: str
    grid: Grid
    protocol: Protocol
    chunk_epochs: int

    def to_dict(self) -> dict[str, Any]:
        p = dataclasses.asdict(self.protocol)
        return {
            "experiment": {
                "name": self.name, "preset": self.preset, "seed": self.grid.seed,
                "sizes": list(self.grid.sizes), "biases": list(self.grid.biases),
                "encodings": list(self.grid.encodings), "replicas": self.grid.replicas,
            },
            "protocol": p,
            "run": {"chunk_epochs": self.chunk_epochs},
        }

    def fingerprint(self) -> str:
        """Hash of everything that changes the numbers (not the chunking or the name)."""
        d = self.to_dict()
        d["experiment"].pop("name")
        d.pop("run")
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]

    @property
    def robot_steps(self) -> int:
        g = self.grid
        cells = len(g.sizes) * len(g.biases) * len(g.encodings) * len(g.replica_indices())
        return cells * self.protocol.trials * self.protocol.ticks


def _type_name(t) -> str:
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(t, str(t))


def _check_type(field: str, value, t):
    ok = isinstance(value, t) and not (t in (int, float) and isinstance(value, bool))
    if t is float and isinstance(value, int) and not isinstance(value, bool):
        ok = True
    if not ok:
        raise ConfigError(f"{field} = {value!r}: must be {_type_name(t)}")


def _check_choice(field: str, value, allowed):
    if value not in allowed:
        raise ConfigError(f"{field} = {value!r}: allowed values are {list(allowed)}")


def _check_range(field, value, lo=None, hi=None, what=""):
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
        raise ConfigError(f"{field} = {value!r}: must lie in {rng}{what}")


_PROTOCOL_TYPES = {f.name: f.type for f in dataclasses.fields(Protocol)}
_PY_TYPES = {"int": int, "float": float, "bool": bool, "str": str}


def validate_protocol(p: Protocol, prefix: str = "protocol") -> None:
    """Range checks of a Protocol's fields."""
    _check_range(f"{prefix}.trials", p.trials, 1)
    _check_range(f"{prefix}.ticks", p.ticks, 1)
    _check_choice(f"{prefix}.initial_coupling", p.initial_coupling, INITIAL_COUPLINGS)
    _check_choice(f"{prefix}.perturbation", p.perturbation, PERTURBATIONS)
    _check_choice(f"{prefix}.acceptance", p.acceptance, ACCEPTANCES)
    _check_choice(f"{prefix}.start_pose", p.start_pose, START_POSES)
    _check_range(f"{prefix}.q_min", p.q_min, 0, FOOTBOT.num_sensors)
    _check_range(f"{prefix}.q_max", p.q_max, max(p.q_min, 1), FOOTBOT.num_sensors, f" (q_min = {p.q_min})")
    _check_range(f"{prefix}.noise", p.noise, 0.0, 1.0)
    _check_range(f"{prefix}.saturation", p.saturation, 0.0, 1.0)
    if math.isnan(p.initial_best):
        raise ConfigError(f"{prefix}.initial_best = nan: must be a number or -inf")


def from_dict(d: dict[str, Any], source: str = "config") -> Experiment:
    """Validate a parsed config and build the Experiment."""
    allowed_tables = {"experiment", "protocol", "run"}
    for key in d:
        if key not in allowed_tables:
            raise ConfigError(f"{source}: unknown table [{key}]; allowed tables: {sorted(allowed_tables)}")
    ex = dict(d.get("experiment", {}))
    ex_fields = {"name": str, "preset": str, "seed": int, "sizes": list, "biases": list, "encodings": list,
                 "replicas": int}
    for key, value in ex.items():
        if key not in ex_fields:
            raise ConfigError(f"experiment.{key}: unknown key; allowed keys: {sorted(ex_fields)}")
        _check_type(f"experiment.{key}", value, ex_fields[key])
    if "preset" not in ex:
        raise ConfigError(f"experiment.preset is required; allowed values are {sorted(PRESETS)}")
    _check_choice("experiment.preset", ex["preset"], sorted(PRESETS))
    base = PRESETS[ex["preset"]]

    pr = dict(d.get("protocol", {}))
    for key, value in pr.items():
        if key not in _PROTOCOL_TYPES:
            raise ConfigError(f"protocol.{key}: unknown key; allowed keys: {sorted(_PROTOCOL_TYPES)}")
        t = _PY_TYPES[_PROTOCOL_TYPES[key]] if isinstance(_PROTOCOL_TYPES[key], str) else _PROTOCOL_TYPES[key]
        _check_type(f"protocol.{key}", value, t)
        if t is float:
            pr[key] = float(value)
    protocol = base.replace(**pr)
    validate_protocol(protocol)

    seed = ex.get("seed", 0)
    _check_range("experiment.seed", seed, 0, 2**31 - 1)
    sizes = ex.get("sizes", [100, 1000])
    if not sizes:
        raise ConfigError("experiment.sizes is empty: give at least one network size")
    min_n = FOOTBOT.num_sensors + 3 if protocol.initial_coupling == "random" or protocol.perturbation == "distinct_uncoupled" else 4
    for i, n in enumerate(sizes):
        _check_type(f"experiment.sizes[{i}]", n, int)
        _check_range(f"experiment.sizes[{i}]", n, min_n, 100_000,
                     " (sensors need distinct free non-output nodes)" if min_n > 4 else "")
    biases = ex.get("biases", [0.1, 0.21, 0.5, 0.79, 0.9])
    if not biases:
        raise ConfigError("experiment.biases is empty: give at least one bias")
    for i, b in enumerate(biases):
        _check_type(f"experiment.biases[{i}]", b, float)
        _check_range(f"experiment.biases[{i}]", b, 0.0, 1.0)
    encodings = ex.get("encodings", ["direct"])
    if not encodings:
        raise ConfigError(f"experiment.encodings is empty: allowed values are {list(ENCODINGS)}")
    for i, e in enumerate(encodings):
        _check_choice(f"experiment.encodings[{i}]", e, ENCODINGS)
    for field, values in (("sizes", sizes), ("biases", biases), ("encodings", encodings)):
        if len(set(values)) != len(values):
            raise ConfigError(f"experiment.{field} = {values}: values must be distinct")
    replicas = ex.get("replicas", 10)
    _check_range("experiment.replicas", replicas, 1, 10_000_000)

    run = dict(d.get("run", {}))
    for key, value in run.items():
        if key != "chunk_epochs":
            raise ConfigError(f"run.{key}: unknown key; allowed keys: ['chunk_epochs']")
        _check_type(f"run.{key}", value, int)
    chunk = run.get("chunk_epochs", 10)
    _check_range("run.chunk_epochs", chunk, 1)

    grid = Grid(sizes=tuple(sizes), biases=tuple(float(b) for b in biases), encodings=tuple(encodings),
                replicas=replicas, seed=seed)
    return Experiment(name=ex.get("name", ex["preset"]), preset=ex["preset"], grid=grid, protocol=protocol,
                      chunk_epochs=min(chunk, protocol.trials))


def load(path: str | Path, replicas: int | None = None) -> Experiment:
    """Read and validate a TOML config file; `replicas` overrides experiment.replicas."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    try:
        d = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    if replicas is not None:
        d.setdefault("experiment", {})["replicas"] = replicas
    return from_dict(d, str(path))


def dumps(exp: Experiment) -> str:
    """The experiment as TOML (what `bnjax run` writes into the run directory)."""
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
