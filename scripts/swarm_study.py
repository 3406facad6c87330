"""results/swarm/: does the critical advantage hold, grow or vanish when the robots share
the arena (configs/swarm/swarm.toml: M = 1, 2, 4, 8 robots, five biases, two mechanisms)?

Reads a finished run directory of the study (results.csv: one row per robot) and prints
Markdown (results/swarm/tables.md); with --figure, draws the medians against M.

The statistical unit is an arena (a replica): robots that share an arena are not
independent, so a cell's sample is its arenas' mean best performance over their robots
(as `bnjax report` does). Robot r of an arena has key fold_in(replica key, r) for every
M > 1, and one robot alone has the replica key itself (`bnjax.grid.build_batch`); the
networks depend on (seed, n, bias, replica), not on the mechanism. So:
  - between biases (within a count and mechanism): Mann-Whitney U on arena means;
  - between counts: M = 2, 4 and 8 share their first two robots (same network, start
    pose, proposal and noise streams; only the company differs), so "robots 0-1" (each
    arena's mean over its robots 0 and 1) is paired across M = 2, 4, 8: Wilcoxon
    signed-rank against M = 2 and a Friedman test over the three; one robot alone has
    another network, so M = 1 against M = 2 is Mann-Whitney on arena means;
  - the critical advantage: per count and mechanism, the median of b = 0.79 minus each
    other bias's median, with a 95% bootstrap interval (scipy.stats.bootstrap, 9999
    resamples of the arenas, percentile method, seed 0).
All tests two-sided, alpha = 0.05, no correction (the number of tests is printed).

  python scripts/swarm_study.py runs/swarm > results/swarm/tables.md
  python scripts/swarm_study.py runs/swarm --figure results/swarm/medians_by_count.png
  python scripts/swarm_study.py runs/swarm --solver results/solver   # + the M = 1 check
"""

from __future__ import annotations

import argparse
import csv
import itertools
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.stats import bootstrap, friedmanchisquare, mannwhitneyu, wilcoxon

ALPHA = 0.05
GOOD = 0.7
CRITICAL = 0.79


class Study:
    """The rows of a swarm run's results.csv, grouped.

    arenas[(mechanism, count, bias)]: {replica: [best of robot 0, 1, ...]};
    measures[(mechanism, count, bias)]: {replica: (contacts a trial, clearance m)} (last
    10 trials, the arena's)."""

    def __init__(self, path: Path):
        with open(path / "results.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        if not rows or "robot" not in rows[0] or "robot.count" not in rows[0]:
            raise SystemExit(f"{path}/results.csv: not a run that sweeps robot.count (no robot and robot.count columns)")
        mech = "mechanism.name" if "mechanism.name" in rows[0] else None
        self.arenas = defaultdict(lambda: defaultdict(dict))
        self.measures = defaultdict(dict)
        for r in rows:
            key = (r[mech] if mech else "inputs", int(r["robot.count"]), float(r["bias"]))
            rep = int(r["replica"])
            self.arenas[key][rep][int(r["robot"])] = float(r["best_fitness"])
            c, g = r.get("contacts_last10", ""), r.get("clearance_last10", "")
            self.measures[key][rep] = (float(c) if c else np.nan, float(g) if g else np.nan)
        self.mechanisms = sorted({k[0] for k in self.arenas}, key=lambda m: (m != "inputs", m))
        self.counts = sorted({k[1] for k in self.arenas})
        self.biases = sorted({k[2] for k in self.arenas})

    def replicas(self, key) -> list[int]:
        return sorted(self.arenas[key])

    def arena_means(self, key, robots=None) -> np.ndarray:
        """float[R] per arena (replica order) the mean best over its robots (or `robots`)."""
        out = []
        for rep in self.replicas(key):
            best = self.arenas[key][rep]
            ids = sorted(best) if robots is None else robots
            out.append(np.mean([best[i] for i in ids]))
        return np.asarray(out)

    def robot_values(self, key) -> np.ndarray:
        return np.asarray([b for rep in self.replicas(key) for b in self.arenas[key][rep].values()])


def summary(x: np.ndarray) -> str:
    q1, med, q3 = np.percentile(x, [25, 50, 75])
    return f"{med:.3f} [{q1:.2f}, {q3:.2f}] ({(x > GOOD).mean():.2f})"


def mwu(x, y) -> float:
    return float(mannwhitneyu(x, y, alternative="two-sided").pvalue)


def star(p: float) -> str:
    return f"{p:.2g}{'*' if p < ALPHA else ''}"


def median_difference(x, y) -> tuple[float, float, float]:
    """(median(x) - median(y), 95% bootstrap interval low, high), arenas resampled."""
    d = float(np.median(x) - np.median(y))
    if len(x) < 2 or len(y) < 2:
        return d, np.nan, np.nan
    res = bootstrap((x, y), lambda a, b, axis: np.median(a, axis=axis) - np.median(b, axis=axis),
                    n_resamples=9999, method="percentile", vectorized=True, random_state=np.random.default_rng(0))
    return d, float(res.confidence_interval.low), float(res.confidence_interval.high)


def tables(s: Study, solver: Path | None) -> str:
    tests = 0
    reps = len(s.replicas((s.mechanisms[0], s.counts[0], s.biases[0])))
    out = ["# Several robots in one arena: the numbers", "",
           f"Best performance (a robot's best trial fitness over its life); {reps} arenas per cell. "
           "Unit: an arena, its robots' mean. Cells: median [Q1, Q3] (fraction of arenas > 0.7). "
           "Tests two-sided, alpha = 0.05, `*` significant, no correction (`scripts/swarm_study.py`).", ""]

    out += ["## Per cell", "",
            "| mechanism | M | bias | arenas: mean over robots | robots pooled: median (fraction > 0.7) | "
            "contacts a trial (median arena) | clearance m (median arena) |", "|---|---|---|---|---|---|---|"]
    for mech, m, b in itertools.product(s.mechanisms, s.counts, s.biases):
        key = (mech, m, b)
        rv = s.robot_values(key)
        meas = np.asarray([s.measures[key][r] for r in s.replicas(key)])
        c, g = (f"{np.nanmedian(meas[:, i]):.3g}" if m > 1 else "-" for i in range(2))
        out.append(f"| {mech} | {m} | {b} | {summary(s.arena_means(key))} | {np.median(rv):.3f} "
                   f"({(rv > GOOD).mean():.2f}) | {c} | {g} |")

    others = [b for b in s.biases if b != CRITICAL]
    pairs = list(itertools.combinations(s.biases, 2))
    out += ["", "## Between biases, per count", "",
            f"Mann-Whitney U on arena means. The highest median, and b = {CRITICAL} against every other bias; "
            "then how many of all bias pairs differ.", "",
            "| mechanism | M | highest median | " + " | ".join(f"{CRITICAL} vs {b}" for b in others) +
            f" | significant pairs of {len(pairs)} |", "|---|---|---|" + "---|" * len(others) + "---|"]
    pair_p = {}  # (mechanism, M) -> {(a, b): Mann-Whitney p}, every bias pair tested once
    for mech, m in itertools.product(s.mechanisms, s.counts):
        g = {b: s.arena_means((mech, m, b)) for b in s.biases}
        pv = pair_p[(mech, m)] = {(a, b): mwu(g[a], g[b]) for a, b in pairs}
        tests += len(pairs)
        top = max(s.biases, key=lambda b: np.median(g[b]))
        vs = []
        for b in others:
            if CRITICAL in g:
                p = pv[tuple(sorted((CRITICAL, b)))]
                sign = "+" if np.median(g[CRITICAL]) > np.median(g[b]) else ("=" if np.median(g[CRITICAL]) ==
                                                                             np.median(g[b]) else "-")
                vs.append(f"{sign} {star(p)}")
            else:
                vs.append("-")
        sig = sum(p < ALPHA for p in pv.values())
        out.append(f"| {mech} | {m} | {top} | {' | '.join(vs)} | {sig} |")
    out += ["", f"`+`: b = {CRITICAL} has the higher median, `-` the lower, `=` the same.", ""]

    out += ["### Every bias pair", "",
            "Mann-Whitney U on arena means (the same tests as the count above), and the bias with the higher "
            "median.", "",
            "| mechanism | M | " + " | ".join(f"{a} vs {b}" for a, b in pairs) + " |",
            "|---|---|" + "---|" * len(pairs)]
    for mech, m in itertools.product(s.mechanisms, s.counts):
        g = {b: np.median(s.arena_means((mech, m, b))) for b in s.biases}
        cells = [f"{star(pair_p[(mech, m)][(a, b)])} ({a if g[a] > g[b] else b if g[b] > g[a] else '='})"
                 for a, b in pairs]
        out.append(f"| {mech} | {m} | {' | '.join(cells)} |")
    out.append("")

    out += ["## The critical advantage against M", "",
            "Median of b = 0.79 minus the other bias's median (arena means), 95% bootstrap interval.", "",
            "| mechanism | other bias | " + " | ".join(f"M = {m}" for m in s.counts) + " |",
            "|---|---|" + "---|" * len(s.counts)]
    for mech in s.mechanisms:
        for b in others:
            cells = []
            for m in s.counts:
                d, lo, hi = median_difference(s.arena_means((mech, m, CRITICAL)), s.arena_means((mech, m, b)))
                cells.append(f"{d:+.3f} [{lo:+.2f}, {hi:+.2f}]")
            out.append(f"| {mech} | {b} | {' | '.join(cells)} |")

    several = [m for m in s.counts if m >= 2]
    out += ["", "## The same robots in more company", "",
            "Robots 0 and 1 of an arena are the same robots at every M >= 2 (network, start, streams). Per arena "
            "their mean best; Wilcoxon signed-rank against M = 2 (paired by arena), Friedman over "
            f"M = {', '.join(map(str, several))}. M = 1 has other networks: Mann-Whitney of all arenas' means, "
            "M = 1 against M = 2.", "",
            "| mechanism | bias | M = 1 (all) | " + " | ".join(f"M = {m}: robots 0-1" for m in several) +
            " | " + " | ".join(f"{m} vs 2" for m in several[1:]) + " | Friedman | 1 vs 2 (all) |",
            "|---|---|---|" + "---|" * (2 * len(several) - 1) + "---|---|"]
    for mech, b in itertools.product(s.mechanisms, s.biases):
        pair = {m: s.arena_means((mech, m, b), robots=[0, 1]) for m in several}
        one = s.arena_means((mech, 1, b)) if 1 in s.counts else None
        cells = [summary(one) if one is not None else "-"] + [summary(pair[m]) for m in several]
        for m in several[1:]:
            d = pair[m] - pair[several[0]]
            p = float(wilcoxon(pair[m], pair[several[0]]).pvalue) if np.any(d != 0) else 1.0
            tests += 1
            cells.append(f"{np.median(d):+.3f}, p {star(p)}")
        if len(several) >= 3:
            fr = float(friedmanchisquare(*(pair[m] for m in several)).pvalue)
            tests += 1
            cells.append(star(fr))
        else:
            cells.append("-")
        if one is not None and 2 in s.counts:
            tests += 1
            cells.append(star(mwu(one, s.arena_means((mech, 2, b)))))
        else:
            cells.append("-")
        out.append(f"| {mech} | {b} | {' | '.join(cells)} |")

    if len(s.mechanisms) > 1:
        a, c = s.mechanisms[:2]
        out += ["", f"## {c} against {a}", "",
                "The same arenas (networks do not depend on the mechanism): Wilcoxon signed-rank on arena means, "
                f"paired by replica; the median of the paired difference {c} - {a}.", "",
                "| M | " + " | ".join(f"b = {b}" for b in s.biases) + " |", "|---|" + "---|" * len(s.biases)]
        for m in s.counts:
            cells = []
            for b in s.biases:
                x, y = s.arena_means((c, m, b)), s.arena_means((a, m, b))
                p = float(wilcoxon(x, y).pvalue) if np.any(x != y) else 1.0
                tests += 1
                cells.append(f"{np.median(x - y):+.3f}, p {star(p)}")
            out.append(f"| {m} | {' | '.join(cells)} |")

    if solver is not None and 1 in s.counts:
        out += ["", "## One robot: the solver study's cells", ""]
        with open(solver / "results.csv", newline="") as f:
            ref = {(float(r["bias"]), int(r["replica"])): float(r["best_fitness"]) for r in csv.DictReader(f)
                   if int(r["n"]) == 100}
        same = total = 0
        for b in s.biases:
            for rep, best in s.arenas[("inputs", 1, b)].items():
                total += 1
                same += (b, rep) in ref and best[0] == ref[(b, rep)]
        out.append(f"M = 1, `inputs`: {same} of {total} robots have the best performance of the same replica in "
                   f"`{solver}/results.csv` (n = 100), to the last printed digit.")

    out += ["", f"Tests in these tables: {tests} (at alpha = 0.05 about {tests * ALPHA:.0f} significant by chance "
            "if nothing differed).", ""]
    return "\n".join(out)


def figure(s: Study, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(s.mechanisms), figsize=(5.2 * len(s.mechanisms), 4), sharey=True, squeeze=False)
    for ax, mech in zip(axes[0], s.mechanisms):
        for i, b in enumerate(s.biases):
            q = np.asarray([np.percentile(s.arena_means((mech, m, b)), [25, 50, 75]) for m in s.counts])
            x = np.arange(len(s.counts)) + (i - (len(s.biases) - 1) / 2) * 0.06
            ax.errorbar(x, q[:, 1], yerr=[q[:, 1] - q[:, 0], q[:, 2] - q[:, 1]], marker="o", capsize=3,
                        label=f"b = {b}", lw=2.2 if b == CRITICAL else 1.2)
        ax.set_xticks(range(len(s.counts)), [str(m) for m in s.counts])
        ax.set_xlabel("robots per arena M")
        ax.set_title(f"mechanism: {mech}")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("best performance, arena mean (median, IQR)")
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a finished run directory of configs/swarm/swarm.toml")
    ap.add_argument("--solver", type=Path, help="results/solver: check the M = 1 `inputs` cells against it")
    ap.add_argument("--figure", type=Path, help="also draw the medians against M here (PNG)")
    a = ap.parse_args(argv)
    s = Study(a.run)
    if a.figure:
        figure(s, a.figure)
    print(tables(s, a.solver))
    return 0


if __name__ == "__main__":
    sys.exit(main())
