"""Config validation: every kind of bad input is refused before compute, naming the field;
the committed configs describe the presets of MODEL.md; sweeps expand into cells and programs."""

import copy
import math
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bnjax import config as cfg

ROOT = Path(__file__).resolve().parents[1]
GOOD = {"experiment": {"preset": "paper", "replicas": 2}, "network": {"n": 100, "bias": [0.21]},
        "protocol": {"trials": 3}, "run": {"chunk_epochs": 1}}


def _with(path, value):
    d = copy.deepcopy(GOOD)
    table, key = path.split(".")
    d.setdefault(table, {})[key] = value
    return d


def test_config_module_imports_no_compute_module():
    """The experiment description is the bottom floor: bnjax.config imports the standard
    library, numpy (for float32 rounding) and bnjax.constants (plain numbers), nothing else."""
    import ast

    tree = ast.parse((ROOT / "bnjax" / "config.py").read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add(node.module)
    bnjax_mods = {n for n in names if n.startswith("bnjax")}
    assert bnjax_mods == {"bnjax.constants"} and not {n for n in names if n.startswith("jax")}
    const = ast.parse((ROOT / "bnjax" / "constants.py").read_text())
    assert all(not (isinstance(n, (ast.Import, ast.ImportFrom))) or "jax" not in ast.dump(n) for n in ast.walk(const))


FIELD_ROWS = re.compile(r"^\| `([a-z_]+\.[a-z_]+)` \|", re.M)


def test_config_doc_is_the_generated_field_table():
    """docs/config.md carries `describe_fields()` verbatim: a field added, renamed or given
    other bounds must be regenerated into the docs (its header says how)."""
    doc = (ROOT / "docs" / "config.md").read_text()
    assert cfg.describe_fields() in doc
    assert set(FIELD_ROWS.findall(doc)) == set(cfg.FIELDS)  # and no stale row of a removed field


@pytest.mark.parametrize("name", ["paper", "authors", "quick", *[f"controlled/{p.stem}" for p in
                                                                  (ROOT / "configs" / "controlled").glob("*.toml")]])
def test_committed_configs_load_and_round_trip(name):
    exp = cfg.load(ROOT / "configs" / f"{name}.toml")
    again = cfg.from_dict(tomllib.loads(cfg.dumps(exp)))
    assert again.fingerprint() == exp.fingerprint() and again.cells() == exp.cells()


def test_presets_match_model():
    """MODEL.md's table: paper 120 x 1200, random distinct coupling, strict, no retest, no
    saturation; authors 1200 x 1200, identity, with replacement, retest, best starts at 0,
    saturation 0.9; both noise 0.01, threshold 0.1, 5 cm/s."""
    paper = cfg.load(ROOT / "configs" / "paper.toml")
    authors = cfg.load(ROOT / "configs" / "authors.toml")
    assert (paper["protocol.trials"], paper["protocol.ticks"]) == (120, 1200)
    assert (authors["protocol.trials"], authors["protocol.ticks"]) == (1200, 1200)
    assert paper.robot_steps == 2 * 5 * 2 * 1000 * 120 * 1200
    assert authors.robot_steps == 2 * 5 * 1 * 100 * 1200 * 1200
    assert paper["network.n"] == (100, 1000) and paper["network.bias"] == (0.1, 0.21, 0.5, 0.79, 0.9)
    assert paper["sensing.encoding"] == ("direct", "dual") and authors["sensing.encoding"] == "direct"
    assert (paper["mechanism.initial_coupling"], paper["mechanism.perturbation"], paper["mechanism.exclude_outputs"],
            paper["protocol.retest"], paper["protocol.initial_best"], paper["sensing.saturation"]) == \
        ("random", "distinct_uncoupled", True, False, -math.inf, 1.0)
    assert (authors["mechanism.initial_coupling"], authors["mechanism.perturbation"],
            authors["mechanism.exclude_outputs"], authors["protocol.retest"], authors["protocol.initial_best"],
            authors["sensing.saturation"]) == ("identity", "with_replacement", False, True, 0.0, 0.9)
    for e in (paper, authors):
        assert (e["sensing.noise"], e["sensing.threshold"], e["robot.wheel_speed"], e["network.k"],
                e["arena.start"]) == (0.01, 0.1, 0.05, 3, (-1.25, 0.0, -90.0))


@pytest.mark.parametrize("path,value,message", [
    ("experiment.preset", "paperz", r"experiment.preset = 'paperz': allowed values are \['authors', 'paper'\]"),
    ("experiment.bogus", 1, r"experiment.bogus: unknown key; allowed keys"),
    ("protocol.tirals", 3, r"protocol.tirals: unknown key"),
    ("run.chunk", 3, r"run.chunk: unknown key; allowed keys: \['block_robots', 'chunk_epochs'\]"),
    ("experiment.replicas", "ten", r"experiment.replicas = 'ten': must be an integer"),
    ("experiment.replicas", 0, r"experiment.replicas = 0: must lie in \[1, "),
    ("protocol.trials", 2.5, r"protocol.trials = 2.5: must be an integer"),
    ("protocol.retest", "yes", r"protocol.retest = 'yes': must be true or false"),
    ("sensing.noise", -0.1, r"sensing.noise = -0.1: must lie in \[0.0, 1.0\]"),
    ("mechanism.q_max", 30, r"mechanism.q_max = 30: must lie in \[1, 24\] for mechanism 'inputs'"),
    ("mechanism.perturbation", "swap", r"mechanism.perturbation = 'swap': allowed values are"),
    ("mechanism.name", "telepathy", r"mechanism.name = 'telepathy': allowed values are \['inputs', 'outputs'"),
    ("protocol.schedule", "sawtooth", r"protocol.schedule = 'sawtooth': allowed values are \['constant'"),
    ("protocol.acceptance", ">", r"protocol.acceptance = '>': allowed values are \['greater', 'greater_equal', 'anneal'\]"),
    ("network.bias", [0.2, 1.2], r"network.bias\[1\] = 1.2: must lie in \[0.0, 1.0\]"),
    ("network.n", [10], r"network.n = 10 .*must be >= 27"),
    ("sensing.encoding", ["direct", "inverse"], r"sensing.encoding\[1\] = 'inverse': allowed values"),
    ("network.n", [], r"network.n = \[\]: a swept field needs at least one value"),
    ("network.bias", [0.5, 0.5], r"values must be distinct"),
    ("network.bias", [0.21, 0.2100001], r"map to the same replica keys"),
    ("sensing.noise", [0.01, 0.0100000001], r"must differ in float32"),
    ("run.chunk_epochs", [1, 2], r"run.chunk_epochs = \[1, 2\]: this field cannot be swept"),
    ("arena.start", [[0, 0, 0]], r"arena.start = .*must be \[x, y, heading_degrees\]"),
    ("arena.boxes", [[2.0, 0.0, 0.2, 0.2]], r"arena.boxes\[0\] = \[2.0, 0.0, 0.2, 0.2\]: lies \(partly\) outside the arena"),
    ("arena.boxes", [[0.0, 0.0, -1, 0.2]], r"arena.boxes\[0\] = .*sizes and radii must be positive"),
    ("arena.cylinders", [[-1.25, 0.0, 0.05]], r"arena.start = \[-1.25, 0.0, -90.0\]: the robot body .* overlaps cylinder 0"),
    ("arena.start", [0.0, 0.0, 0.0], r"overlaps box 4 \[0.0, 0.0, 1.0, 1.0\]"),
    ("network.k", 6, r"network.k = 6: must lie in \[1, 5\]"),
    ("arena.layout", "maze", r"arena.layout = 'maze': allowed values are \['paper', 'walls', 'none'\]"),
    ("experiment.seed", 2**31, r"experiment.seed = 2147483648: must lie in \[0, 2147483647\]"),
    ("experiment.replicas", [1, 1], r"experiment.replicas = \[1, 1\]: a count or a list of distinct indices >= 0"),
    ("experiment.replicas", [0, -1], r"experiment.replicas = \[0, -1\]: a count or a list of distinct indices"),
    ("experiment.replicas", [], r"experiment.replicas = \[\]: a count or a list of distinct indices"),
    ("arena.boxes", [[0.0, 0.5, float("inf"), 0.1]],
     r"arena.boxes\[0\] = \[0.0, 0.5, inf, 0.1\]: must be \[cx, cy, size_x, size_y\], 4 finite numbers \(m\)"),
    ("arena.boxes", [[0.0, 0.5, 0.1]], r"arena.boxes\[0\] = \[0.0, 0.5, 0.1\]: must be \[cx, cy, size_x, size_y\]"),
    ("arena.cylinders", [[0.0, 0.5, "r"]], r"arena.cylinders\[0\] = \[0.0, 0.5, 'r'\]: must be \[cx, cy, radius\], 3 fin"),
])
def test_bad_values(path, value, message):
    with pytest.raises(cfg.ConfigError, match=message):
        cfg.from_dict(_with(path, value))


@pytest.mark.parametrize("tables,message", [
    ({"network": {"n": 4, "k": 5, "bias": [0.21]}},
     r"network.k = 5 with network.n = 4: a node's k inputs are distinct nodes other than itself"),
    ({"mechanism": {"q_min": 5, "q_max": 3}}, r"mechanism.q_min = 5 > mechanism.q_max = 3: q_min must be <= q_max"),
    ({"arena": {"wall": 1.5}}, r"arena.wall = 1.5: must be smaller than half of arena.size = 3.0"),
    ({"arena": {"central_box": 2.6}}, r"arena.central_box = 2.6: leaves no room for a robot inside the walls"),
    ({"arena": {"layout": "none"}}, r"arena: no obstacles at all \(layout 'none' and no boxes or cylinders\)"),
    # a 2 m box filling the bounding box but for a 1 cm box 2 cm beyond it: no room for the robot
    ({"arena": {"layout": "none", "boxes": [[0.0, 0.0, 2.0, 2.0], [1.02, 0.0, 0.01, 0.01]], "start_pose": "random"}},
     r"arena.start_pose = 'random': under 2% of the obstacles' bounding box is free for the robot \(0 of 512"),
    ({"experiment": {}}, r"experiment.preset is required; allowed values are \['authors', 'paper'\]"),
    ({"protocol": 5}, r"^config: \[protocol\] must be a table$"),
])
def test_bad_combinations(tables, message):
    """Refusals of several fields together, or of a table's shape, name what is wrong."""
    with pytest.raises(cfg.ConfigError, match=message):
        cfg.from_dict({**copy.deepcopy(GOOD), **tables})


def test_a_config_is_a_table_and_load_may_override_the_replicas(tmp_path):
    with pytest.raises(cfg.ConfigError, match=r"^config: a config is a TOML document of tables$"):
        cfg.from_dict([1])
    f = tmp_path / "c.toml"
    f.write_text('[experiment]\npreset = "paper"\nreplicas = 7\n')
    assert cfg.load(f).replicas == 7 and cfg.load(f, replicas=3).replicas == 3


def test_replace_takes_table__field_and_names_a_malformed_name():
    exp = cfg.from_dict(copy.deepcopy(GOOD))
    assert exp.replace(network__bias=0.3, seed=9).cells()[0]["network.bias"] == pytest.approx(0.3)
    for name in ("networkbias", "network__bias__x", "__bias", "network__"):
        with pytest.raises(cfg.ConfigError, match=rf"^replace\({name}=\.\.\.\): give a field as table__field "
                                                  r"\(e\.g\. network__bias for network\.bias\), or replicas=, "
                                                  r"seed=, name=$"):
            exp.replace(**{name: 0.3})
    with pytest.raises(cfg.ConfigError, match=r"network.bais: unknown key; allowed keys: \['bias'"):
        exp.replace(network__bais=0.3)


def test_identity_coupling_needs_room_for_outputs():
    d = {"experiment": {"preset": "authors"}, "network": {"n": 10}}
    with pytest.raises(cfg.ConfigError, match=r"network.n = 10.*'identity' feeds nodes 0..23 and needs n >= 26"):
        cfg.from_dict(d)


@pytest.mark.parametrize("name", ["outputs", "inputs_outputs"])
def test_moving_outputs_needs_a_free_node(name):
    """At n = 26 the 24 sensor-fed nodes and the two outputs fill the network: with
    exclude_outputs an output could only move onto a sensor-fed node (found by
    scripts/config_fuzz.py: the proposal then put an output on node 0)."""
    d = {"experiment": {"preset": "authors"}, "network": {"n": 26},
         "mechanism": {"name": name, "perturbation": "with_replacement", "exclude_outputs": True}}
    with pytest.raises(cfg.ConfigError, match=rf"network.n = 26: mechanism.name = '{name}' with "
                                              r"mechanism.exclude_outputs = true needs n >= 27"):
        cfg.from_dict(d)
    cfg.from_dict(d | {"network": {"n": 27}})
    d["mechanism"]["exclude_outputs"] = False
    cfg.from_dict(d)  # outputs may then move onto sensor-fed nodes


def test_start_poses_must_lie_in_the_arena():
    """A fixed start beyond the paper arena's walls clears every obstacle, and was once
    accepted: the run drove outside the arena and `bnjax report`'s replay then refused the
    pose (robot.check_pose). The arena is the bounding box of its obstacles, cylinders
    included (layout 'none': a cylinder beyond the boxes widens it)."""
    for start in ([2.0, 0.0, 0.0], [1.6, 1.6, 0.0]):
        with pytest.raises(cfg.ConfigError, match=rf"arena.start = \[{start[0]}, {start[1]}, 0.0\]: lies outside "
                                                  r"the arena, the bounding box \[-1.55, 1.55\] x \[-1.55, 1.55\]"):
            cfg.from_dict({"experiment": {"preset": "paper"}, "arena": {"start": start}})
    none = {"layout": "none", "boxes": [[0.0, 0.0, 0.5, 0.5]], "cylinders": [[2.0, 0.0, 0.5]]}
    cfg.from_dict({"experiment": {"preset": "paper"}, "arena": none | {"start": [1.4, 0.4, 0.0]}})
    with pytest.raises(cfg.ConfigError, match=r"arena.starts\[1\] = \[1.4, 0.6, 0.0\]: lies outside the arena"):
        cfg.from_dict({"experiment": {"preset": "paper"}, "robot": {"count": 2, "physics": "dynamics2d"},
                       "arena": none | {"starts": [[1.4, 0.3, 0.0], [1.4, 0.6, 0.0]]}})


FLOAT_FIELDS = [k for k, f in cfg.FIELDS.items() if f.type is float]


def test_minus_inf_initial_best_may_be_swept():
    """-inf is allowed as a swept value too (it was refused as 'initial_best[1] = -inf:
    must be a finite number'; found by scripts/config_fuzz.py)."""
    exp = cfg.from_dict(_with("protocol.initial_best", [0.5, -math.inf]))
    assert sorted(c["protocol.initial_best"] for c in exp.cells()) == [-math.inf, 0.5]
    with pytest.raises(cfg.ConfigError, match=r"protocol.initial_best\[1\] = inf: must be a finite number or -inf"):
        cfg.from_dict(_with("protocol.initial_best", [0.5, math.inf]))


@given(field=st.sampled_from(FLOAT_FIELDS), bad=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_non_finite_floats_are_refused_everywhere(field, bad):
    if field == "protocol.initial_best" and bad == -math.inf:
        cfg.from_dict(_with(field, bad))  # -inf is the paper's own initial best
        return
    with pytest.raises(cfg.ConfigError, match=rf"{field}(\[0\])? = .*finite"):
        cfg.from_dict(_with(field, bad))
    with pytest.raises(cfg.ConfigError, match=rf"{field}\[1\] = .*finite"):
        cfg.from_dict(_with(field, [cfg.FIELDS[field].default if math.isfinite(cfg.FIELDS[field].default) else 0.0,
                                    bad]))


@given(field=st.sampled_from([k for k in FLOAT_FIELDS if cfg.FIELDS[k].hi is not None]),
       over=st.floats(min_value=1e-3, max_value=1e9))
def test_out_of_range_floats_are_refused(field, over):
    f = cfg.FIELDS[field]
    with pytest.raises(cfg.ConfigError, match=rf"{field} = .*must lie in"):
        cfg.from_dict(_with(field, f.hi + over))


def test_unknown_table_bad_toml_and_unreadable_files(tmp_path):
    with pytest.raises(cfg.ConfigError, match=r"unknown table \[physics\]"):
        cfg.from_dict({**GOOD, "physics": {}})
    f = tmp_path / "bad.toml"
    f.write_text("[experiment\npreset = 1")
    with pytest.raises(cfg.ConfigError, match="not valid TOML"):
        cfg.load(f)
    with pytest.raises(cfg.ConfigError, match="does not exist"):
        cfg.load(tmp_path / "missing.toml")
    with pytest.raises(cfg.ConfigError, match="is a directory"):
        cfg.load(tmp_path)
    latin = tmp_path / "latin.toml"
    latin.write_bytes('[experiment]\nname = "caf\xe9"\npreset = "paper"\n'.encode("latin-1"))
    with pytest.raises(cfg.ConfigError, match=r"latin.toml' is not UTF-8"):
        cfg.load(latin)


def test_fingerprint_ignores_chunking_and_name_not_fields():
    a = cfg.from_dict(GOOD)
    b = cfg.from_dict(_with("run.chunk_epochs", 3))
    c = cfg.from_dict(_with("sensing.noise", 0.0))
    d = cfg.from_dict(_with("arena.cylinders", [[1.0, 1.0, 0.1]]))
    assert a.fingerprint() == b.fingerprint() != c.fingerprint()
    assert d.fingerprint() not in (a.fingerprint(), c.fingerprint())


#: Fingerprints of the committed presets' configs, fixed before `robot.physics` existed:
#: a new field must not change them (stored run directories and checkpoints must resume).
PINNED_FINGERPRINTS = {"paper": "ed7b9a6e17f1a3f3", "authors": "8210de1e3ce2b881"}


@pytest.mark.parametrize("name", sorted(PINNED_FINGERPRINTS))
def test_fingerprints_of_committed_configs_are_pinned(name):
    """Fields added later (`cfg.FINGERPRINT_DEFAULTS`) are left out of the fingerprint at
    their old value, given or not; any other value changes it."""
    exp = cfg.load(ROOT / "configs" / f"{name}.toml")
    assert exp.fingerprint() == PINNED_FINGERPRINTS[name]
    for field, legacy in cfg.FINGERPRINT_DEFAULTS.items():
        table, key = field.split(".")
        assert exp.replace(**{f"{table}__{key}": legacy}).fingerprint() == PINNED_FINGERPRINTS[name]
    assert exp.replace(robot__physics="dynamics2d").fingerprint() != PINNED_FINGERPRINTS[name]


def test_sweeps_expand_in_field_order_and_group_by_static_fields():
    e = cfg.from_dict({"experiment": {"preset": "paper", "replicas": 1},
                       "network": {"n": [100, 200], "bias": [0.21, 0.5]}, "sensing": {"noise": [0.0, 0.02]},
                       "mechanism": {"name": ["inputs", "functions"]}})
    cells = e.cells()
    assert len(cells) == 16
    assert [(c["network.n"], c["network.bias"], c["sensing.noise"], c["mechanism.name"]) for c in cells[:3]] == \
        [(100, 0.21, 0.0, "inputs"), (100, 0.21, 0.0, "functions"), (100, 0.21, 0.02, "inputs")]
    progs = e.programs()  # n and mechanism are static, bias and noise traced
    assert len(progs) == 4 and all(len(p) == 4 for p in progs)
    assert e.robot_steps == 16 * 120 * 1200
