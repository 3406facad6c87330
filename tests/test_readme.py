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
    """The README's "Library use" block as written, at 20 ticks and 8 robots, in a process
    with 3 host devices: one trial, a vmapped batch, the user's own scan of `tick`, and
    `per_device` on `shard`-ed inputs (8 robots padded to 9), whose numbers equal the plain
    vmapped trial's on the same inputs."""
    import os
    import subprocess

    code = _python_block(ROOT / "README.md", "## Library use")
    small = code.replace("ticks=1200", "ticks=20").replace("length=1200", "length=20").replace(", 512)", ", 8)")
    assert code.count("1200") == 3 and small.count(", 8)") == 3 and "512" not in small  # split, 2 shards
    check = """
import numpy as np
assert jax.local_device_count() == 3
assert traj.bits.shape == (20, 24) and mean_f.shape == (20,) and fitness.shape == (9,)  # padded to 3 devices
s_in = jax.vmap(lambda k: bnjax.init_state(k, 100))(jax.random.split(jax.random.key(5), 8))
_, f_plain = trial(batch, s_in)
_, f_dev = trial_all(bnjax.shard(batch, 8), bnjax.shard(s_in, 8))
np.testing.assert_array_equal(np.asarray(f_dev)[:8], np.asarray(f_plain))
assert ((np.asarray(f_plain) >= 0) & (np.asarray(f_plain) <= 1)).all()
print("ok")
"""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=3", "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-c", small + check], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-3000:]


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
    exps = []
    for b in blocks:
        d = tomllib.loads(b)
        d.setdefault("experiment", {})["preset"] = "paper"
        exps.append(from_dict(d, "README.md"))
    assert [(len(e.cells()), len(e.programs())) for e in exps] == [(4, 4), (60, 4)]
    assert [p[0]["robot.count"] for p in exps[0].programs()] == [1, 2, 4, 8]
    # the grid: each program holds one (k, mechanism) pair and all 5 x 3 biases and noises
    progs = exps[1].programs()
    assert sorted((p[0]["network.k"], p[0]["mechanism.name"]) for p in progs) == [
        (2, "functions"), (2, "inputs"), (3, "functions"), (3, "inputs")]
    for p in progs:
        assert len(p) == 15 and {(c["network.k"], c["mechanism.name"]) for c in p} == {
            (p[0]["network.k"], p[0]["mechanism.name"])}
        assert {(c["network.bias"], c["sensing.noise"]) for c in p} == {
            (b, z) for b in (0.1, 0.21, 0.5, 0.79, 0.9) for z in (0.0, 0.01, 0.05)}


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
