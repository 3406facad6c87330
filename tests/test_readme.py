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
