"""The numbers behind results/REPRODUCTION.md, computed from run directories.

  python scripts/reproduction_tables.py runs > results/reproduction_tables.md

For each claim of the paper: the measured medians, fractions above 0.7 and rank-sum
tests per preset, and the controlled series (the paper preset with one option changed,
on the same networks: keys do not depend on the protocol, so the comparison is paired
and uses the Wilcoxon signed-rank test).
"""

import sys
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu, wilcoxon

from bnjax.report import best_performance
from bnjax.rundir import cell_mask
from bnjax.rundir import load as load_run

ALPHA = 0.05


def _axis(exp, field):
    v = exp[field]
    return v if isinstance(v, tuple) else (v,)


def cells(run_dir):
    exp, hist, meta = load_run(run_dir)
    best = best_performance(hist)
    out = {}
    for n in _axis(exp, "network.n"):
        for enc in _axis(exp, "sensing.encoding"):
            for b in _axis(exp, "network.bias"):
                m = cell_mask(hist, n, enc, b)
                order = np.argsort(hist["replica"][m])
                out[(n, enc, b)] = best[m][order]
    return exp, meta, out


def claim_table(name, run_dir):
    exp, meta, c = cells(run_dir)
    reps = len(exp.replica_indices())
    done = int(load_run(run_dir)[1]["epochs_done"])
    lines = [f"### `{name}`: {reps} replicas per cell, {done} of {exp.trials} trials, seed {exp.seed}", "",
             f"Wall time {meta.get('elapsed_s', 0) / 60:.1f} min for {meta.get('robot_steps_done', 0):.3g} robot-steps "
             f"on {meta.get('machine')} ({meta.get('cpu_count')} cores, {meta.get('device_count')} JAX devices).", ""]
    for enc in _axis(exp, "sensing.encoding"):
        lines += [f"**{enc} encoding**: median best performance [Q1, Q3] (fraction > 0.7)", "",
                  "| n | " + " | ".join(f"b = {b}" for b in _axis(exp, "network.bias")) + " |",
                  "|---" * (len(_axis(exp, "network.bias")) + 1) + "|"]
        for n in _axis(exp, "network.n"):
            row = []
            for b in _axis(exp, "network.bias"):
                x = c[(n, enc, b)]
                q1, med, q3 = np.percentile(x, [25, 50, 75])
                row.append(f"{med:.3f} [{q1:.2f}, {q3:.2f}] ({(x > 0.7).mean():.2f})")
            lines.append(f"| {n} | " + " | ".join(row) + " |")
        lines.append("")
        lines += [f"Is b = 0.21 better? One-sided rank-sum p-values (H1: b = 0.21 > b), {enc}:", "",
                  "| n | " + " | ".join(f"vs {b}" for b in _axis(exp, "network.bias") if b != 0.21) + " | best median |",
                  "|---" * len(_axis(exp, "network.bias")) + "|---|"]
        for n in _axis(exp, "network.n"):
            if (n, enc, 0.21) not in c:
                continue
            ps = []
            for b in _axis(exp, "network.bias"):
                if b == 0.21:
                    continue
                p = mannwhitneyu(c[(n, enc, 0.21)], c[(n, enc, b)], alternative="greater").pvalue
                ps.append(f"{p:.2g}{'*' if p < ALPHA else ''}")
            top = max(_axis(exp, "network.bias"), key=lambda b: np.median(c[(n, enc, b)]))
            lines.append(f"| {n} | " + " | ".join(ps) + f" | {top} |")
        lines.append("")
    if "dual" in _axis(exp, "sensing.encoding") and "direct" in _axis(exp, "sensing.encoding"):
        lines += ["Mirror symmetry: direct at b against dual at 1 - b (two-sided rank-sum p; a large p is "
                  "consistent with symmetry):", "", "| n | " + " | ".join(f"{b} vs dual {round(1 - b, 2)}"
                                                                          for b in _axis(exp, "network.bias")) + " |",
                  "|---" * (len(_axis(exp, "network.bias")) + 1) + "|"]
        for n in _axis(exp, "network.n"):
            row = []
            for b in _axis(exp, "network.bias"):
                mb = round(1 - b, 2)
                if (n, "dual", mb) in c:
                    x, y = c[(n, "direct", b)], c[(n, "dual", mb)]
                    p = mannwhitneyu(x, y, alternative="two-sided").pvalue
                    row.append(f"{np.median(x):.3f} / {np.median(y):.3f} (p {p:.2g})")
                else:
                    row.append("-")
            lines.append(f"| {n} | " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines)


def controlled_table(root):
    base_dir = root / "controlled" / "paper_base"
    if not (base_dir / "history.npz").exists():
        return ""
    exp0, _, base = cells(base_dir)
    lines = ["### Controlled series: the `paper` preset with one option changed (same networks, paired)", "",
             "Median best performance per cell; in brackets the change of the median against the baseline and the "
             "two-sided Wilcoxon signed-rank p-value over the paired replicas (* p < 0.05).", "",
             "| run | n | " + " | ".join(f"b = {b}" for b in _axis(exp0, "network.bias")) + " |",
             "|---|---" + "|---" * len(_axis(exp0, "network.bias")) + "|"]
    for d in sorted((root / "controlled").iterdir()):
        if not (d / "history.npz").exists():
            continue
        exp, _, c = cells(d)
        for n in _axis(exp, "network.n"):
            row = []
            for b in _axis(exp, "network.bias"):
                x, y = c[(n, "direct", b)], base[(n, "direct", b)]
                k = min(len(x), len(y))
                if d.name == "paper_base" or np.array_equal(x[:k], y[:k]):
                    row.append(f"{np.median(x):.3f}")
                else:
                    p = wilcoxon(x[:k], y[:k]).pvalue
                    row.append(f"{np.median(x):.3f} ({np.median(x) - np.median(y):+.3f}, p {p:.2g}{'*' if p < ALPHA else ''})")
            lines.append(f"| {d.name} | {n} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def main():
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "runs")
    print("# Reproduction tables (generated by scripts/reproduction_tables.py)\n")
    for name in ("paper", "authors"):
        if (root / name / "history.npz").exists():
            print(claim_table(name, root / name))
    print(controlled_table(root))


if __name__ == "__main__":
    main()
