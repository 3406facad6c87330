"""The README's and examples/' code runs as a user would run it (at a tiny size), and the
README's API and layout tables match the package."""

import re
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_readme_custom_mechanism_block_runs():
    text = (ROOT / "README.md").read_text()
    block = text[text.index("A mechanism of your own"):]
    code = re.search(r"```python\n(.*?)```", block, re.S).group(1)
    code = code.replace('"trials": 30', '"trials": 3, "ticks": 50').replace('"n": 100', '"n": 30')
    ns = {}
    exec(compile(code, "README.md", "exec"), ns)
    t = ns["result"].table()
    assert t["fitness"].shape == (2 * 4, 3)
    assert set(t["q"][:, 1:].ravel().tolist()) == {2}  # every proposal of the README's mechanism swaps two
    b = ns["result"].batches[0]
    np.testing.assert_array_equal(np.sort(np.asarray(b.params.coupling), 1), np.sort(np.asarray(b.life.best["coupling"]), 1))


def _python_block(path: Path, heading: str) -> str:
    text = path.read_text()
    return re.search(r"```python\n(.*?)```", text[text.index(heading):], re.S).group(1)


def test_readme_library_block_runs():
    """The README's "Library use" block as written, at 20 ticks and 8 robots: one trial,
    a vmapped batch, the user's own scan of `tick`, and `per_device`, whose numbers equal
    the plain vmapped trial's on the same inputs."""
    import jax

    code = _python_block(ROOT / "README.md", "## Library use")
    small = code.replace("ticks=1200", "ticks=20").replace("length=1200", "length=20").replace(", 512)", ", 8)")
    assert small.count("20") >= 3 and "512)" not in small.replace("shard(batch, 512)", "")
    small = small.replace("shard(batch, 512)", "shard(batch, 8)").replace("shard(states, 512)", "shard(states, 8)")
    ns = {}
    exec(compile(small, "README.md", "exec"), ns)
    assert ns["traj"].bits.shape == (20, 24)
    assert ns["fitness"].shape == (8,) and ns["mean_f"].shape == (20,)
    assert bool(((ns["fitness"] >= 0) & (ns["fitness"] <= 1)).all())
    again, f_plain = ns["trial"](ns["batch"], ns["states"])
    _, f_dev = ns["trial_all"](ns["batch"], ns["states"])
    np.testing.assert_array_equal(np.asarray(f_dev)[:8], np.asarray(f_plain))
    assert jax.tree.structure(again) == jax.tree.structure(ns["states"])


def test_analysis_sketch_runs():
    """docs/analysis.md's "sketch of use in a study" runs on a recorded trial, given the
    names it assumes (params, state, traj, key), and its measures are in range."""
    import jax
    import jax.numpy as jnp

    import bnjax
    from bnjax import analysis

    net = bnjax.random_network(jax.random.key(0), n=30, bias=0.5)
    params = bnjax.make_params(net, bnjax.paper_arena(), coupling=jnp.arange(24), noise=0.01)
    state = bnjax.init_state(jax.random.key(1), n=30)
    end, _, traj = bnjax.rollout(params, state, ticks=400, record=True)
    ns = {"analysis": analysis, "jnp": jnp, "params": params, "state": state, "traj": traj,
          "key": jax.random.key(2)}
    exec(compile(_python_block(ROOT / "docs" / "analysis.md", "## A sketch of use in a study"), "analysis.md",
                 "exec"), ns)
    np.testing.assert_array_equal(np.asarray(ns["rep"].wheels), np.asarray(traj.wheels))  # the replay is exact
    np.testing.assert_array_equal(np.asarray(ns["rep"].nodes[-1]), np.asarray(end.nodes))
    for name in ("te_sw", "te_ws"):
        te = ns[name]
        assert np.isfinite(float(te.value)) and te.samples == 399
    assert 0 < float(ns["lam_free"]) < 3 and 0 <= float(ns["lam_run"]) <= 3  # K = 3 inputs per node


def test_readme_toml_blocks_are_valid_configs():
    """Each ```toml block of the README, on the paper preset, is a config the loader
    accepts, with the cells and programs its text says: robot counts 1, 2, 4, 8 (static,
    one program each); 5 biases x 2 k x 3 noises x 2 mechanisms = 60 cells in 2 x 2
    programs (k and the mechanism are static, bias and noise traced)."""
    import tomllib

    from bnjax.config import from_dict

    blocks = re.findall(r"```toml\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert len(blocks) == 2
    shapes = []
    for b in blocks:
        d = tomllib.loads(b)
        d.setdefault("experiment", {})["preset"] = "paper"
        exp = from_dict(d, "README.md")
        shapes.append((len(exp.cells()), len(exp.programs())))
    assert shapes == [(4, 4), (60, 4)]


def test_evosax_example_runs_with_the_same_budget():
    pytest.importorskip("evosax")
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        mod = runpy.run_path(str(ROOT / "examples" / "evolve_with_evosax.py"), run_name="example")
    finally:
        sys.path.pop(0)
    args = ["--n", "30", "--trials", "8", "--ticks", "40", "--population", "4", "--replicas", "2"]
    out = mod["main"](args)
    assert out["trials_used"] == 8  # 2 generations x 4 candidates: the online life's 8 trials
    assert out["offline"].shape == (2,) and out["online"].shape == (2,)
    assert ((0 <= out["offline"]) & (out["offline"] <= 1)).all()
    again = mod["main"](args)  # deterministic: same keys, same numbers
    np.testing.assert_array_equal(out["offline"], again["offline"])
    np.testing.assert_array_equal(out["online"], again["online"])
    coupling = mod["main"](["--genome", "coupling", *args])
    assert coupling["trials_used"] == 8


def _table_after(heading: str) -> str:
    text = (ROOT / "README.md").read_text()
    rest = text[text.index(heading):]
    return rest[:rest.index("\n\n", rest.index("|"))]


def test_public_api_table_lists_every_exported_name():
    """README's "Public API" table is `bnjax.__all__`, no name missing and none stale."""
    import bnjax

    listed = set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)`", _table_after("Public API (`bnjax/__init__.py`)")))
    listed.discard("bnjax")
    assert listed == set(bnjax.__all__), (set(bnjax.__all__) - listed, listed - set(bnjax.__all__))


def test_layout_table_names_every_module():
    """README's "Layout" table has a row for every module of the package, and only those."""
    rows = set(re.findall(r"^\| `([a-z_0-9]+)` \|", _table_after("## Layout"), re.M))
    modules = {p.stem for p in (ROOT / "bnjax").glob("*.py") if p.stem != "__init__"}
    assert rows == modules, (modules - rows, rows - modules)


def test_every_repository_file_a_tracked_text_names_exists():
    """A repository path (scripts/..., results/..., docs/... with a file extension) in any
    tracked doc, script or config must exist: a renamed script (check_subgrid.py) once
    left its old name in results/REPRODUCTION.md."""
    import subprocess

    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    pattern = re.compile(r"(?<![\w/.])((?:scripts|configs|results|bnjax|tests|docs|examples)/[\w./-]+"
                         r"\.(?:py|sh|toml|md|csv|json|png|npz|gif|lua|argos|txt))")
    named = {}
    for path in tracked:
        if path.endswith((".md", ".py", ".sh", ".toml")):
            for m in pattern.findall((ROOT / path).read_text(errors="replace")):
                named.setdefault(m, path)
    assert len(named) > 50  # the docs do name files
    missing = {p: where for p, where in named.items() if not (ROOT / p).exists()}
    assert not missing, missing
