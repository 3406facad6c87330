"""The study scripts read run directories as documented (no JAX: synthetic results.csv), and
the mutation score's mutants still apply to the code."""

import csv
import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _best(mech, m, b, rep, r):
    """A known best performance per robot: robot r of replica rep."""
    return round(0.1 * r + 0.01 * rep + (0.5 if b == 0.79 else 0.0) + (0.05 if mech == "inputs_outputs" else 0.0)
                 - 0.02 * m, 6)


@pytest.fixture(scope="module")
def swarm_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("swarm")
    header = ["n", "bias", "encoding", "robot.count", "mechanism.name", "replica", "robot", "trials_done",
              "best_fitness", "accepted_count", "first_trial_fitness", "last_trial_fitness", "mean_fitness_last10",
              "contacts_last10", "clearance_last10"]
    with open(run / "results.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for mech in ("inputs", "inputs_outputs"):
            for m in (1, 2, 4):
                for b in (0.21, 0.79):
                    for rep in range(5):
                        for r in range(m):
                            w.writerow([100, b, "direct", m, mech, rep, r, 10, _best(mech, m, b, rep, r), 1, 0, 0, 0,
                                        "" if m == 1 else 0.5 * m, "" if m == 1 else 1.0 / m])
    solver = tmp_path_factory.mktemp("solver")
    with open(solver / "results.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["n", "bias", "encoding", "replica", "best_fitness"])
        for b in (0.21, 0.79):
            for rep in range(5):  # replica 4 of b = 0.79 differs
                w.writerow([100, b, "direct", rep, _best("inputs", 1, b, rep, 0) + (0.5 if (b, rep) == (0.79, 4) else 0)])
    return run, solver


def test_swarm_study_units_pairs_and_check(swarm_run):
    run, solver = swarm_run
    mod = _script("swarm_study")
    s = mod.Study(run)
    assert s.counts == [1, 2, 4] and s.biases == [0.21, 0.79] and s.mechanisms == ["inputs", "inputs_outputs"]
    # an arena's unit is its robots' mean: robots 0..3 of M = 4 add 0.1 r -> mean 0.15 above robot 0
    means = s.arena_means(("inputs", 4, 0.79))
    np.testing.assert_allclose(means, [0.15 + 0.01 * rep + 0.5 - 0.08 for rep in range(5)], atol=1e-9)
    # robots 0-1 are the ones every M >= 2 shares: their mean, 0.05 above robot 0
    np.testing.assert_allclose(s.arena_means(("inputs", 4, 0.79), robots=[0, 1]),
                               [0.05 + 0.01 * rep + 0.42 for rep in range(5)], atol=1e-9)
    text = mod.tables(s, solver)
    lines = text.splitlines()
    # per cell: arena means (median [Q1, Q3] (fraction > 0.7)), robots pooled (5 of 20 robots above 0.7),
    # the arena measures' medians
    assert "| inputs | 4 | 0.79 | 0.590 [0.58, 0.60] (0.00) | 0.590 (0.25) | 2 | 0.25 |" in lines
    # 0.79 against 0.21: every arena 0.5 higher; Mann-Whitney of 5 against 5, fully apart: p = 2 / 252
    assert "| inputs | 2 | 0.79 | + 0.0079* | 1 |" in lines
    assert "| inputs | 2 | 0.0079* (0.79) |" in lines  # every bias pair: the one pair, and the higher median
    assert "| inputs | 0.21 | +0.500 [+0.47, +0.53] | +0.500 [+0.47, +0.53] | +0.500 [+0.47, +0.53] |" in lines
    # robots 0-1 lose exactly 0.04 from M = 2 to M = 4 in each of 5 arenas: Wilcoxon's exact p = 2 / 32
    row = next(x for x in lines if x.startswith("| inputs | 0.79 | 0.500"))
    assert "| 0.530 [0.52, 0.54] (0.00) | 0.490 [0.48, 0.50] (0.00) | -0.040, p 0.062 |" in row
    # the same arenas under the two mechanisms: 0.05 apart, paired
    assert "| 4 | +0.050, p 0.062 | +0.050, p 0.062 |" in lines
    assert "M = 1, `inputs`: 9 of 10 robots" in text
    # every test is counted once: 6 (mechanism, M) rows x C(2, 2) bias pairs, 4 (mechanism, bias) rows x
    # (4 vs 2, 1 vs 2; no Friedman over two counts), 3 counts x 2 biases mechanism pairs
    assert "Tests in these tables: 20 " in text


def test_swarm_study_refuses_a_one_robot_run(tmp_path):
    (tmp_path / "results.csv").write_text("n,bias,encoding,replica,best_fitness\n100,0.1,direct,0,0.5\n")
    with pytest.raises(SystemExit, match="robot.count"):
        _script("swarm_study").Study(tmp_path)


def test_every_mutant_of_the_mutation_score_applies_once():
    """scripts/mutation.py replaces one exact text per mutant and refuses a text found
    twice or not at all: an edit to the guarded code must update its mutant, and the
    tests a mutant names must exist."""
    mutation = _script("mutation")
    for i, (name, path, old, new, tests, _) in enumerate(mutation.MUTANTS):
        src = (ROOT / path).read_text()
        assert src.count(old) == 1, f"mutant {i} ({name}): {src.count(old)} matches in {path}"
        assert old != new, f"mutant {i} ({name}) changes nothing"
        for t in tests:
            file, _, func = t.partition("::")
            assert (ROOT / file).is_file(), f"mutant {i}: {file}"
            assert not func or f"def {func.split('[')[0]}(" in (ROOT / file).read_text(), f"mutant {i}: {t}"
    for t in mutation.DESELECT:  # the tests every mutant run leaves out exist too
        file, _, func = t.partition("::")
        assert (ROOT / file).is_file() and f"def {func}(" in (ROOT / file).read_text(), t


def test_the_fuzzer_runs_analyse_again_with_the_trials_its_refusal_names():
    fuzz = _script("config_fuzz")
    argv = ["analyse", "d", "--out", "d/analysis", *fuzz.ANALYSE_ARGS]
    said = ("bnjax analyse: error: history = 1 (trials = 1 of 40 ticks): entropy_rate / active_information: 39 "
            "samples are too few ...; replay at least --trials 3 (a wheel stream of 102 ticks serves every wheel "
            "measure), or use a shorter --history")
    assert fuzz.analyse_retry(said, argv) == [*argv, "--trials", "3"]
    assert fuzz.analyse_retry(said.replace("--trials 3", "--trials 7"), [*argv, "--trials", "3"]) == \
        [*argv, "--trials", "7"]
    assert fuzz.analyse_retry(said, [*argv, "--trials", "3"]) is None  # given already: no loop
    assert fuzz.analyse_retry(said.replace("--trials 3", f"--trials {fuzz.ANALYSE_MAX_TRIALS + 1}"), argv) is None
    assert fuzz.analyse_retry("bnjax analyse: error: the run is not finished", argv) is None
