"""results/REPRODUCTION.md quotes numbers; each quoted table must be what the stored
results give: the medians, quartiles and fractions above 0.7 recomputed from
results/<preset>/results.csv, the p-values read from results/<preset>/wilcoxon.csv or
recomputed with scipy, the wall times from metadata.json, and every file it names exists."""

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import mannwhitneyu

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "results" / "REPRODUCTION.md").read_text()
BIASES = (0.1, 0.21, 0.5, 0.79, 0.9)


def best(preset: str) -> dict[tuple[int, str, float], np.ndarray]:
    """{(n, encoding, bias): best fitness of every replica, in replica order}."""
    out: dict = {}
    with open(ROOT / "results" / preset / "results.csv", newline="") as f:
        for r in csv.DictReader(f):
            out.setdefault((int(r["n"]), r["encoding"], float(r["bias"])), []).append(
                (int(r["replica"]), float(r["best_fitness"])))
    return {k: np.array([b for _, b in sorted(v)]) for k, v in out.items()}


def table_after(heading: str) -> list[list[str]]:
    """The body rows (cells stripped) of the first Markdown table after `heading`."""
    rest = DOC[DOC.index(heading):].splitlines()
    start = next(i for i, line in enumerate(rest) if line.startswith("|"))
    rows = []
    for line in rest[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def cell_text(x: np.ndarray) -> str:
    q1, med, q3 = np.percentile(x, [25, 50, 75])
    return f"{med:.3f} [{q1:.2f}, {q3:.2f}] ({(x > 0.7).mean():.2f})"


@pytest.mark.parametrize("preset, heading", [
    ("paper", "**`paper` preset, direct encoding"),
    ("authors", "**`authors` preset, direct encoding"),
])
def test_claim_1_tables_are_the_stored_results(preset, heading):
    cells = best(preset)
    rows = table_after(heading)
    assert [r[0] for r in rows] == ["100", "1000"]
    for r in rows:
        n = int(r[0])
        assert [c.replace("**", "") for c in r[1:]] == [cell_text(cells[(n, "direct", b)]) for b in BIASES], (preset, n)
        # the bold cell is the highest median
        medians = [np.median(cells[(n, "direct", b)]) for b in BIASES]
        assert [c.startswith("**") for c in r[1:]] == [m == max(medians) for m in medians], (preset, n)


def same_p(text: str, p: float) -> bool:
    """`text` is p to two significant digits ('< 1e-300' for a p that underflowed to 0)."""
    return p == 0 if text == "< 1e-300" else p != 0 and float(text) == float(f"{p:.2g}")


def test_claim_2_p_values_are_the_stored_rank_sum_tests():
    tests = {}
    for preset in ("paper", "authors"):
        with open(ROOT / "results" / preset / "wilcoxon.csv", newline="") as f:
            for r in csv.DictReader(f):
                if r["encoding"] == "direct":
                    key = (preset, int(r["n"]), frozenset((float(r["bias_a"]), float(r["bias_b"]))))
                    tests[key] = (float(r["p_value"]), r["significant"] == "True", float(r["higher_median"]))
    rows = table_after("### 2.")
    assert [(r[0], r[1]) for r in rows] == [("paper", "100"), ("paper", "1000"), ("authors", "100"), ("authors", "1000")]
    for r in rows:
        for b, text in zip((0.1, 0.5, 0.79, 0.9), r[2:]):
            p, sig, higher = tests[(r[0], int(r[1]), frozenset((0.21, b)))]
            m = re.fullmatch(r"(.+?)(\*?) \((?:\*\*)?([0-9.]+) higher(?:\*\*)?\)", text)
            assert m, text
            assert same_p(m.group(1), p) and (m.group(2) == "*", float(m.group(3))) == (sig, higher), (r[:2], b, text)
            assert ("**" in text) == (sig and higher != 0.21), text  # bold: 0.21 significantly lower


def test_claim_3_mirror_pairs_are_the_stored_results():
    cells = best("paper")
    rows = table_after("### 3.")
    for r in rows:
        n = int(r[0])
        want = []
        for b in BIASES:
            x, y = cells[(n, "direct", b)], cells[(n, "dual", round(1 - b, 2))]
            p = mannwhitneyu(x, y, alternative="two-sided").pvalue
            want.append(f"{np.median(x):.3f} / {np.median(y):.3f} (p {p:.2g})")
        assert r[1:] == want, n


def test_claim_4_fractions_are_the_stored_results():
    rows = {r[0]: r[1:] for r in table_after("### 4.")}
    for preset in ("paper", "authors"):
        cells = best(preset)
        for n in (100, 1000):
            assert rows[f"{preset}, n = {n}"] == [f"{(cells[(n, 'direct', b)] > 0.7).mean():.2f}" for b in BIASES]


def test_wall_times_and_replica_counts_are_the_runs_metadata():
    rows = {r[0]: r for r in table_after("### How the data was produced")}
    for preset in ("paper", "authors"):
        meta = json.loads((ROOT / "results" / preset / "metadata.json").read_text())
        assert meta["status"] == "finished"
        wall = rows[f"`{preset}`"][4]
        assert wall.startswith(f"{meta['elapsed_s'] / 60:.1f} min, {meta['robot_steps_done']:.3g} robot-steps".replace("e+0", "e")), wall
        reps = {len(v) for v in best(preset).values()}
        assert rows[f"`{preset}`"][2].startswith(f"{reps.pop()} "), preset


def test_every_file_it_names_exists():
    names = set(re.findall(r"`((?:results|scripts|configs)/[^`*<> ]+)`", DOC))
    assert names  # the doc does name files
    missing = sorted(p for p in names if not (ROOT / p).exists())
    assert not missing, missing


def wilcoxon_p(preset: str, n: int, a: float, b: float) -> float:
    with open(ROOT / "results" / preset / "wilcoxon.csv", newline="") as f:
        for r in csv.DictReader(f):
            if (int(r["n"]), r["encoding"]) == (n, "direct") and {float(r["bias_a"]), float(r["bias_b"])} == {a, b}:
                return float(r["p_value"])
    raise KeyError((preset, n, a, b))


def test_the_numbers_quoted_in_the_prose_are_the_stored_results():
    """Each sentence's number, rebuilt from the data, must appear in the doc."""
    paper = best("paper")
    words = ["no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten"]

    def sci(p):  # 5.8e-5 style, as the prose writes small p-values
        m, e = f"{p:.1e}".split("e")
        return f"{m}e{int(e)}"

    mirrored = [(paper[(n, "direct", b)], paper[(n, "dual", round(1 - b, 2))]) for n in (100, 1000) for b in BIASES]
    differ = sum(mannwhitneyu(x, y, alternative="two-sided").pvalue < 0.05 for x, y in mirrored)
    gap = max(abs(np.median(x) - np.median(y)) for x, y in mirrored)
    frac = {enc: max((paper[(n, enc, b)] > 0.7).mean() for n in (100, 1000) for b in BIASES) for enc in ("direct", "dual")}
    vs_079 = [wilcoxon_p("authors", 1000, 0.79, b) for b in (0.1, 0.21, 0.5, 0.9)]
    quoted = [
        f"n = 100:\np = {sci(wilcoxon_p('paper', 100, 0.5, 0.79))}; n = 1000: p = {wilcoxon_p('paper', 1000, 0.5, 0.79):.2g})",
        f"(p ≤ {sci(max(vs_079))} against each; 0.5: p = {sci(vs_079[2])}, 0.9: p = {sci(vs_079[3])})",
        f"(0.5 vs 0.79: p = {wilcoxon_p('authors', 100, 0.5, 0.79):.2g}; 0.79 vs 0.9: p =\n"
        f"{wilcoxon_p('authors', 100, 0.79, 0.9):.2g})",
        f"significantly above b = 0.21 (p ≤ {max(wilcoxon_p('authors', 100, 0.21, b) for b in (0.5, 0.79, 0.9)):.2g})",
        f"within {np.ceil(gap * 1000) / 1000:.3f} of each\nother, and {words[10 - differ]} of the ten pairs",
        f"{words[differ].capitalize()} are not (two-sided\np < 0.05",
        f"at most {frac['direct']:.0%} of any direct-encoding cell",
        f"at most {frac['dual']:.0%} of any dual-encoding cell",
        f"at most {frac['direct']:.0%} in any direct-encoding cell and {frac['dual']:.0%} in any dual-encoding cell",
    ]
    missing = [q for q in quoted if q not in DOC]
    assert not missing, missing
