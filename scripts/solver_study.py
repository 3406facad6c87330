"""results/solver/: does ARGoS's own contact solver change the `authors` verdicts?

Compares two runs of the `authors` preset that differ only in `robot.physics`: the stored
rule-based run (`results/authors/results.csv`) and the same config on the solver
(`configs/solver/authors_dynamics2d.toml`). Replica keys depend on (seed, n, bias,
encoding, replica) alone, so replica r of a cell has the same network, initial coupling
and noise keys in both: the comparison is paired.

Prints Markdown (written to results/solver/tables.md by the caller):
  1. per cell: median [Q1, Q3] (fraction > 0.7) of the best performance under each
     physics, the median paired difference, the Wilcoxon signed-rank p-value, and how
     many replicas changed at all;
  2. per n: the pairwise Mann-Whitney U matrix between biases under each physics, and
     every pair whose verdict (significant or not, which median is higher) changed;
  3. the trial-fitness agreement: the fraction of replicas whose first trial fitness is
     the same to 1e-3 (before any contact the two physics agree to round-off).

  python scripts/solver_study.py runs/solver_authors > results/solver/tables.md
"""

from __future__ import annotations

import argparse
import csv
import itertools
import sys
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu, wilcoxon

ALPHA = 0.05
GOOD = 0.7


def read(path: Path) -> dict:
    """{(n, bias, encoding, replica): row} of a results.csv."""
    with open(path, newline="") as f:
        return {(int(r["n"]), float(r["bias"]), r["encoding"], int(r["replica"])): r for r in csv.DictReader(f)}


def summary(x: np.ndarray) -> str:
    q1, med, q3 = np.percentile(x, [25, 50, 75])
    return f"{med:.3f} [{q1:.2f}, {q3:.2f}] ({(x > GOOD).mean():.2f})"


def matrix(groups: dict) -> dict:
    """{(b1, b2): (p, higher-median bias or 'tie')} for every bias pair."""
    out = {}
    for b1, b2 in itertools.combinations(sorted(groups), 2):
        x, y = groups[b1], groups[b2]
        p = float(mannwhitneyu(x, y, alternative="two-sided").pvalue)
        mx, my = np.median(x), np.median(y)
        out[(b1, b2)] = (p, b1 if mx > my else (b2 if my > mx else "tie"))
    return out


def verdict(p, higher) -> str:
    return f"{higher} higher{' *' if p < ALPHA else ''}" if p < ALPHA else "no difference"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("solver_run", help="run directory of configs/solver/authors_dynamics2d.toml")
    ap.add_argument("--rule", default="results/authors", help="the rule-based run (results.csv)")
    a = ap.parse_args(argv)
    rule, solver = read(Path(a.rule) / "results.csv"), read(Path(a.solver_run) / "results.csv")
    if rule.keys() != solver.keys():
        print(f"the runs hold different replicas ({len(rule)} against {len(solver)} rows)", file=sys.stderr)
        return 1
    cells = sorted({k[:3] for k in rule})
    best = {name: {c: np.array([float(run[c + (r,)]["best_fitness"]) for r in sorted(k[3] for k in run if k[:3] == c)])
                   for c in cells} for name, run in (("rule", rule), ("dynamics2d", solver))}
    first = {name: np.array([float(run[k]["first_trial_fitness"]) for k in sorted(run)])
             for name, run in (("rule", rule), ("dynamics2d", solver))}
    reps = len(best["rule"][cells[0]])
    out = ["# The `authors` preset on the velocity rule and on ARGoS's solver", "",
           f"Best performance (a replica's best trial fitness), {reps} replicas per cell, paired by replica "
           f"(same keys). Rule: `{a.rule}`; solver: `{a.solver_run}`. Cells: median [Q1, Q3] (fraction > 0.7). "
           "Paired test: Wilcoxon signed-rank, two-sided (zero differences dropped, as scipy's default); "
           "alpha = 0.05, no correction for the ten cells.", "",
           "## Per cell", "",
           "| n | bias | rule | dynamics2d | median paired difference | replicas changed | Wilcoxon p |",
           "|---|---|---|---|---|---|---|"]
    changed_cells = 0
    for c in cells:
        x, y = best["rule"][c], best["dynamics2d"][c]
        d = y - x
        nz = int((d != 0).sum())
        p = float(wilcoxon(y, x).pvalue) if nz else 1.0
        changed_cells += p < ALPHA
        out.append(f"| {c[0]} | {c[1]} | {summary(x)} | {summary(y)} | {np.median(d):+.4f} | {nz} of {len(d)} | "
                   f"{p:.2g}{'*' if p < ALPHA else ''} |")
    out += ["", f"Cells whose distribution changed significantly: {changed_cells} of {len(cells)}.", ""]
    out += ["## The verdicts between biases", "",
            "Mann-Whitney U between biases, two-sided, per physics; `*` significant. A changed verdict is a pair "
            "that is significant under one physics and not the other, or whose higher median swaps.", ""]
    changes = []
    for n, enc in sorted({c[:1] + c[2:3] for c in cells}):
        mats = {}
        for name in ("rule", "dynamics2d"):
            groups = {c[1]: best[name][c] for c in cells if c[0] == n and c[2] == enc}
            mats[name] = matrix(groups)
        out += [f"**n = {n}, {enc}**", "", "| pair | rule p | rule verdict | dynamics2d p | dynamics2d verdict | "
                "changed |", "|---|---|---|---|---|---|"]
        for pair in mats["rule"]:
            (p1, h1), (p2, h2) = mats["rule"][pair], mats["dynamics2d"][pair]
            v1, v2 = verdict(p1, h1), verdict(p2, h2)
            ch = v1 != v2 or (h1 != h2 and "tie" not in (h1, h2))
            if ch:
                changes.append((n, pair, v1, v2))
            out.append(f"| {pair[0]} vs {pair[1]} | {p1:.2g} | {v1} | {p2:.2g} | {v2} | {'**yes**' if ch else ''} |")
        best_rule = max((c for c in cells if c[0] == n), key=lambda c: np.median(best["rule"][c]))[1]
        best_solv = max((c for c in cells if c[0] == n), key=lambda c: np.median(best["dynamics2d"][c]))[1]
        out += ["", f"Highest median: rule b = {best_rule}, dynamics2d b = {best_solv}.", ""]
    out += [f"Changed verdicts (including a swapped higher median): {len(changes)}.", ""]
    for n, pair, v1, v2 in changes:
        out.append(f"- n = {n}, {pair[0]} vs {pair[1]}: rule '{v1}', dynamics2d '{v2}'")
    same = np.abs(first["rule"] - first["dynamics2d"]) < 1e-3
    out += ["", "## Where the physics part", "",
            f"First trial (the identity coupling, from rest at the start pose): the same fitness to 1e-3 in "
            f"{int(same.sum())} of {len(same)} replicas; of the rest, the robots touched something and the two "
            "contact models parted.", ""]
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
