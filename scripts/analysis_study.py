"""Tables for results/analysis/ANALYSIS.md from a `bnjax analyse` output directory.

  python scripts/analysis_study.py runs/authors_analysis > results/analysis/tables.md
  python scripts/analysis_study.py runs/paper_analysis --encoding dual    # one encoding's rows

Reads analysis.csv (one row per replica) and prints markdown:
  1. is the regime preserved in closed loop: per cell, medians of the open-loop and the
     closed-loop sensitivity and Derrida slope, the paired Wilcoxon signed-rank test of
     open against closed, and the annealed expectation 2kb(1-b);
  2. which measure predicts performance: Spearman's rho (and p) of every measure against
     best performance within each cell, and pooled over the biases of one n;
  3. do the best robots maximise an information measure: the top and bottom quarters of
     each cell by best performance, medians and the Mann-Whitney U p-value.
Rows whose measure is NaN (refused for too few samples) are left out of that measure's
statistics, and the count used is printed.
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np
from scipy import stats

MEASURES = [
    ("sensitivity_open", "sensitivity, open loop"),
    ("derrida_open_slope", "Derrida slope, open loop"),
    ("sensitivity_closed", "sensitivity, closed loop"),
    ("derrida_closed_slope", "Derrida slope, closed loop"),
    ("attractors_found", "attractors found (open loop)"),
    ("attractor_cycle_mean", "mean cycle length (open loop)"),
    ("overwrite_changed", "sensor writes that change a node"),
    ("sensor_alphabet", "distinct active-sensor counts"),
    ("state_alphabet", "distinct network states"),
    ("wheel_entropy_rate", "wheel entropy rate"),
    ("wheel_predictive_info", "wheel predictive information"),
    ("wheel_active_info", "wheel active information"),
    ("te_sensors_to_wheels", "TE sensors -> wheels"),
    ("te_wheels_to_sensors", "TE wheels -> sensors"),
    ("state_entropy_rate", "state entropy rate"),
    ("phi", "integrated information Phi_E"),
]


def load(d: Path):
    with open(d / "analysis.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    out = {}
    for k in rows[0]:
        col = [r[k] for r in rows]
        try:
            out[k] = np.array([float(v) if v not in ("", "nan") else math.nan for v in col])
        except ValueError:
            out[k] = np.array(col)
    return out


def fmt(x, d=3):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if isinstance(x, float) and abs(x) < 1e-3 and x != 0:
        return f"{x:.1e}"
    return f"{x:.{d}f}"


def pfmt(p):
    return "-" if p is None or math.isnan(p) else (f"{p:.1e}" if p < 1e-3 else f"{p:.3f}")


def cells(t):
    keys = sorted({(int(n), float(b)) for n, b in zip(t["n"], t["bias"])})
    for n, b in keys:
        yield n, b, (t["n"] == n) & np.isclose(t["bias"], b)


def spearman(x, y):
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 5 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return math.nan, math.nan, int(ok.sum())
    r = stats.spearmanr(x[ok], y[ok])
    return float(r.statistic), float(r.pvalue), int(ok.sum())


def correlation_table(t, ns, biases, keep, always_count: bool) -> None:
    """Spearman's rho of every measure against best performance, within each (n, bias)
    cell and pooled per n, over the rows in `keep`; the count used in brackets (always,
    or only when some rows were left out)."""
    perf = t["best_performance"]
    head = ["measure"] + [f"n={n} b={b}" for n in ns for b in biases] + [f"n={n} pooled" for n in ns]
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    tests = len(MEASURES) * len(ns) * len(biases)
    for key, name in MEASURES:
        if key not in t:
            continue
        row = [name]
        for n in ns:
            for b in biases:
                m = (t["n"] == n) & np.isclose(t["bias"], b) & keep
                r, p, k = spearman(t[key][m], perf[m])
                star = "*" if not math.isnan(p) and p < 0.05 / tests else ""
                count = f" ({k})" if always_count or k < m.sum() else ""
                row.append("-" if math.isnan(r) else f"{r:+.2f}{star}{count}")
        for n in ns:
            m = (t["n"] == n) & keep
            r, p, k = spearman(t[key][m], perf[m])
            count = f", {k})" if always_count or k < m.sum() else ")"
            row.append("-" if math.isnan(r) else f"{r:+.2f} (p {pfmt(p)}{count}")
        print("| " + " | ".join(row) + " |")


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", type=Path)
    ap.add_argument("--encoding", default=None, help="only the rows of this encoding (default: all)")
    a = ap.parse_args(argv)
    d = a.dir
    t = load(d)
    if a.encoding is not None:
        keep = t["encoding"] == a.encoding
        if not keep.any():
            raise SystemExit(f"--encoding {a.encoding!r}: no such rows (encodings: {sorted(set(t['encoding']))})")
        t = {k: v[keep] for k, v in t.items()}
    perf = t["best_performance"]
    which = f", {a.encoding} encoding" if a.encoding else ""
    counts = sorted({int(m.sum()) for _, _, m in cells(t)})
    per_cell = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    print(f"# Tables from `{d}/analysis.csv` ({len(perf)} replicas, {per_cell} per cell{which})\n")
    print("## 1. Is the regime preserved in closed loop?\n")
    print("Medians per cell; p: Wilcoxon signed-rank, open against closed, paired by replica.\n")
    print("| n | bias | 2kb(1-b) | sensitivity open | closed | p | Derrida slope open | closed | p |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n, b, m in cells(t):
        row = [str(n), str(b), fmt(6 * b * (1 - b))]
        for a, c in (("sensitivity_open", "sensitivity_closed"), ("derrida_open_slope", "derrida_closed_slope")):
            x, y = t[a][m], t[c][m]
            ok = np.isfinite(x) & np.isfinite(y)
            p = stats.wilcoxon(x[ok], y[ok]).pvalue if ok.sum() > 5 and np.any(x[ok] != y[ok]) else math.nan
            row += [fmt(float(np.median(x[ok]))), fmt(float(np.median(y[ok]))), pfmt(float(p))]
        print("| " + " | ".join(row) + " |")
    print("\nRatio closed / open sensitivity, median per cell and its 5-95 % range over replicas;"
          " then the same ratio divided by the fraction of nodes no sensor feeds (1 - overwrite_fraction)."
          " Closed-loop sensitivity counts, per free node, only its free inputs (a flip of a sensor-fed"
          " input is overwritten by the sensor before it can propagate), so with inputs drawn uniformly"
          " it is expected to be (1 - fed/n) times the open-loop one; a second ratio of 1 means each"
          " free input keeps its open-loop influence.\n")
    print("| n | bias | ratio median | 5% | 95% | fed nodes / n (median) | ratio / free fraction: median | 5% | 95% |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n, b, m in cells(t):
        r = t["sensitivity_closed"][m] / t["sensitivity_open"][m]
        free = 1.0 - t["overwrite_fraction"][m]
        ok = np.isfinite(r)
        q = r[ok] / free[ok]
        print(f"| {n} | {b} | {fmt(float(np.median(r[ok])))} | {fmt(float(np.percentile(r[ok], 5)))} | "
              f"{fmt(float(np.percentile(r[ok], 95)))} | {fmt(float(np.median(1 - free)))} | "
              f"{fmt(float(np.median(q)))} | {fmt(float(np.percentile(q, 5)))} | {fmt(float(np.percentile(q, 95)))} |")

    print("\n## 2. Which measure predicts performance?\n")
    print(f"Spearman's rho of each measure against best performance; within each cell ({per_cell} "
          "replicas, count used in brackets when fewer) and pooled over the five biases of one n.\n")
    ns = sorted({int(n) for n in t["n"]})
    biases = sorted({float(b) for b in t["bias"]})
    correlation_table(t, ns, biases, np.ones(len(perf), bool), always_count=False)
    print("\n`*`: p below 0.05 after Bonferroni over every within-cell test of the table.\n")
    print("### 2b. The same, robots whose best trial's wheel stream is not constant\n")
    print("A robot whose wheels never change (stands still, or spins on the spot) scores its trial "
          "at 0 or near it and has every information measure of the wheels exactly 0, which alone makes "
          "those measures correlate with performance. Here only the others (count in brackets).\n")
    correlation_table(t, ns, biases, t["wheel_entropy_rate"] > 0, always_count=True)
    print()

    print("## 3. Do the best robots maximise an information measure?\n")
    print("Top against bottom quarter of each cell by best performance, among robots whose wheel stream "
          "is not constant (see 2b): medians, Mann-Whitney U p.\n")
    info = [k for k in ("wheel_predictive_info", "wheel_active_info", "wheel_entropy_rate", "te_sensors_to_wheels",
                        "phi") if k in t]
    head = ["n", "bias", "best perf. top / bottom"] + [f"{k} top / bottom (p)" for k in info]
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for n, b, m in cells(t):
        idx = np.flatnonzero(m & (t["wheel_entropy_rate"] > 0))
        order = idx[np.argsort(perf[idx], kind="stable")]
        q = len(order) // 4
        lo, hi = order[:q], order[-q:]
        row = [str(n), str(b), f"{fmt(float(np.median(perf[hi])))} / {fmt(float(np.median(perf[lo])))}"]
        for k in info:
            a, c = t[k][hi], t[k][lo]
            a, c = a[np.isfinite(a)], c[np.isfinite(c)]
            if len(a) < 3 or len(c) < 3:
                row.append("-")
                continue
            p = stats.mannwhitneyu(a, c).pvalue if np.ptp(np.r_[a, c]) > 0 else math.nan
            row.append(f"{fmt(float(np.median(a)))} / {fmt(float(np.median(c)))} ({pfmt(float(p))})")
        print("| " + " | ".join(row) + " |")
    print("\n## Refusals (NaN: too few samples for the estimator)\n")
    print("| measure | rows with a value | of |\n|---|---|---|")
    for key, name in MEASURES:
        if key in t and t[key].dtype.kind == "f":
            print(f"| {name} | {int(np.isfinite(t[key]).sum())} | {len(t[key])} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
