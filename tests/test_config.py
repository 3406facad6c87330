"""Config validation: every kind of bad input is refused before compute, naming the field."""

import copy
from pathlib import Path

import pytest

from bnjax import config as cfg

ROOT = Path(__file__).resolve().parents[1]
GOOD = {"experiment": {"preset": "paper", "sizes": [100], "biases": [0.21], "encodings": ["direct"], "replicas": 2},
        "protocol": {"trials": 3}, "run": {"chunk_epochs": 1}}


def _with(path, value):
    d = copy.deepcopy(GOOD)
    table, key = path.split(".")
    d.setdefault(table, {})[key] = value
    return d


@pytest.mark.parametrize("name", ["paper", "authors", "quick"])
def test_committed_configs_load(name):
    exp = cfg.load(ROOT / "configs" / f"{name}.toml")
    assert exp.preset in ("paper", "authors")
    assert cfg.from_dict(__import__("tomllib").loads(cfg.dumps(exp))).fingerprint() == exp.fingerprint()


def test_full_presets_match_model():
    paper = cfg.load(ROOT / "configs" / "paper.toml")
    authors = cfg.load(ROOT / "configs" / "authors.toml")
    assert paper.robot_steps == 2 * 5 * 2 * 1000 * 120 * 1200
    assert authors.robot_steps == 2 * 5 * 1 * 100 * 1200 * 1200
    assert authors.protocol.saturation == 0.9 and authors.protocol.retest and authors.protocol.initial_best == 0.0


@pytest.mark.parametrize("path,value,message", [
    ("experiment.preset", "paperz", r"experiment.preset = 'paperz': allowed values are \['authors', 'paper'\]"),
    ("experiment.bogus", 1, r"experiment.bogus: unknown key; allowed keys"),
    ("protocol.tirals", 3, r"protocol.tirals: unknown key"),
    ("run.chunk", 3, r"run.chunk: unknown key; allowed keys: \['chunk_epochs'\]"),
    ("experiment.replicas", "ten", r"experiment.replicas = 'ten': must be an integer"),
    ("experiment.replicas", 0, r"experiment.replicas = 0: must lie in \[1, "),
    ("protocol.trials", 2.5, r"protocol.trials = 2.5: must be an integer"),
    ("protocol.retest", "yes", r"protocol.retest = 'yes': must be true or false"),
    ("protocol.noise", -0.1, r"protocol.noise = -0.1: must lie in \[0.0, 1.0\]"),
    ("protocol.q_max", 30, r"protocol.q_max = 30: must lie in \[1, 24\]"),
    ("protocol.perturbation", "swap", r"protocol.perturbation = 'swap': allowed values are"),
    ("protocol.acceptance", ">", r"protocol.acceptance = '>': allowed values are \['greater', 'greater_equal'\]"),
    ("experiment.biases", [0.2, 1.2], r"experiment.biases\[1\] = 1.2: must lie in \[0.0, 1.0\]"),
    ("experiment.sizes", [10], r"experiment.sizes\[0\] = 10: must lie in \[27, "),
    ("experiment.encodings", ["direct", "inverse"], r"experiment.encodings\[1\] = 'inverse': allowed values"),
    ("experiment.sizes", [], r"experiment.sizes is empty"),
    ("experiment.biases", [0.5, 0.5], r"values must be distinct"),
])
def test_bad_values(path, value, message):
    with pytest.raises(cfg.ConfigError, match=message):
        cfg.from_dict(_with(path, value))


def test_unknown_table_and_bad_toml(tmp_path):
    with pytest.raises(cfg.ConfigError, match=r"unknown table \[physics\]"):
        cfg.from_dict({**GOOD, "physics": {}})
    f = tmp_path / "bad.toml"
    f.write_text("[experiment\npreset = 1")
    with pytest.raises(cfg.ConfigError, match="not valid TOML"):
        cfg.load(f)
    with pytest.raises(cfg.ConfigError, match="does not exist"):
        cfg.load(tmp_path / "missing.toml")


def test_fingerprint_ignores_chunking_not_protocol():
    a = cfg.from_dict(GOOD)
    b = cfg.from_dict(_with("run.chunk_epochs", 3))
    c = cfg.from_dict(_with("protocol.noise", 0.0))
    assert a.fingerprint() == b.fingerprint() != c.fingerprint()
