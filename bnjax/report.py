"""Figures and statistics of a finished or partial run directory (`bnjax report`).

Writes into `<run>/report/` (or --out):
  boxplot_<encoding>.png      best performance against bias, a panel per n
  best_so_far_<encoding>.png  median best-so-far against trial, a line per bias
  trajectories_n<n>_<encoding>.png  last trial of the best and of a median replica per bias
  life_n<n>_<encoding>.gif    one robot (best replica of the best bias): first and last trial
  stats.csv / stats.md        medians, quartiles, fraction > 0.7, pairwise rank-sum tests
  wilcoxon.csv                every pairwise Mann-Whitney U test (two-sided, alpha 0.05)
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy.stats import mannwhitneyu

from bnjax import config as cfg
from bnjax import robot, viz
from bnjax.arena import paper_arena
from bnjax.grid import Grid, make_batch

ALPHA = 0.05
GOOD = 0.7


def load_run(run_dir: str | Path):
    """(experiment, history dict, metadata) of a run directory."""
    run_dir = Path(run_dir)
    if not (run_dir / "history.npz").exists():
        raise FileNotFoundError(f"{run_dir}: no history.npz yet (has the run written its first chunk?)")
    exp = cfg.load(run_dir / "config.toml")
    with np.load(run_dir / "history.npz", allow_pickle=False) as f:
        hist = {k: f[k] for k in f.files}
    meta = json.loads((run_dir / "metadata.json").read_text())
    return exp, hist, meta


def best_performance(hist) -> np.ndarray:
    """float[R]: each replica's best trial fitness over the epochs done."""
    done = int(hist["epochs_done"])
    return hist["best_fitness"][:, done - 1]


def statistics(exp, hist):
    """(summary rows, test rows): per cell statistics and pairwise rank-sum tests."""
    best = best_performance(hist)
    summary, tests = [], []
    for n, enc in itertools.product(exp.grid.sizes, exp.grid.encodings):
        groups = {}
        for b in exp.grid.biases:
            x = best[cell_mask(hist, n, enc, b)]
            groups[b] = x
            q1, med, q3 = np.percentile(x, [25, 50, 75])
            summary.append({"n": n, "encoding": enc, "bias": b, "replicas": len(x), "median": med, "q1": q1,
                            "q3": q3, "mean": x.mean(), "frac_above_0.7": float((x > GOOD).mean())})
        for b1, b2 in itertools.combinations(exp.grid.biases, 2):
            x, y = groups[b1], groups[b2]
            if len(x) < 2 or len(y) < 2 or np.all(np.concatenate([x, y]) == x[0]):
                p = float("nan")
            else:
                p = float(mannwhitneyu(x, y, alternative="two-sided").pvalue)
            better = b1 if np.median(x) > np.median(y) else (b2 if np.median(y) > np.median(x) else "tie")
            tests.append({"n": n, "encoding": enc, "bias_a": b1, "bias_b": b2, "p_value": p,
                          "significant": bool(p < ALPHA), "higher_median": better})
    return summary, tests


def _write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def _markdown(exp, meta, summary, tests, done) -> str:
    lines = [f"# {exp.name}: statistics", "",
             f"Preset `{exp.preset}`, seed {exp.grid.seed}, {done}/{exp.protocol.trials} trials of "
             f"{exp.protocol.ticks} ticks, replicas per cell: {len(exp.grid.replica_indices())}. "
             f"Status: {meta.get('status')}. Best performance = best trial fitness of a replica's life.", "",
             "| n | encoding | bias | replicas | median | Q1 | Q3 | fraction > 0.7 |",
             "|---|---|---|---|---|---|---|---|"]
    for r in summary:
        lines.append(f"| {r['n']} | {r['encoding']} | {r['bias']} | {r['replicas']} | {r['median']:.4f} | "
                     f"{r['q1']:.4f} | {r['q3']:.4f} | {r['frac_above_0.7']:.3f} |")
    lines += ["", f"Pairwise Mann-Whitney U (Wilcoxon rank-sum) tests, two-sided, alpha = {ALPHA}.", ""]
    for n, enc in itertools.product(exp.grid.sizes, exp.grid.encodings):
        bs = exp.grid.biases
        lines += [f"**n = {n}, {enc}**: p-values (* significant; the higher median is named)", "",
                  "| | " + " | ".join(str(b) for b in bs) + " |", "|---" * (len(bs) + 1) + "|"]
        for b1 in bs:
            cells = []
            for b2 in bs:
                if b1 == b2:
                    cells.append("")
                    continue
                t = next(t for t in tests if t["n"] == n and t["encoding"] == enc and
                         {t["bias_a"], t["bias_b"]} == {b1, b2})
                star = "*" if t["significant"] else ""
                cells.append(f"{t['p_value']:.2g}{star} ({t['higher_median']})")
            lines.append(f"| **{b1}** | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def cell_mask(hist, n, encoding, bias) -> np.ndarray:
    """bool[R]: the rows of one grid cell in a history table."""
    return (hist["n"] == n) & (hist["encoding"] == encoding) & np.isclose(hist["bias"], bias)


def _save(fig, path: Path, dpi: int = 110) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def boxplots(exp, hist, out: Path) -> list[Path]:
    best = best_performance(hist)
    paths = []
    for enc in exp.grid.encodings:
        fig, axes = plt.subplots(1, len(exp.grid.sizes), figsize=(4.2 * len(exp.grid.sizes), 3.6), squeeze=False)
        for ax, n in zip(axes[0], exp.grid.sizes):
            data = [best[cell_mask(hist, n, enc, b)] for b in exp.grid.biases]
            ax.boxplot(data, tick_labels=[str(b) for b in exp.grid.biases])
            ax.axhline(GOOD, color="0.7", lw=0.8, ls="--")
            ax.set_xlabel("bias b")
            ax.set_ylabel("best performance")
            ax.set_ylim(0, 1)
            ax.set_title(f"n = {n}, {enc} ({len(data[0])} replicas)", fontsize=9)
        fig.suptitle(f"{exp.name} ({exp.preset} preset)", fontsize=10)
        paths.append(_save(fig, out / f"boxplot_{enc}.png"))
    return paths


def best_so_far(exp, hist, out: Path) -> list[Path]:
    done = int(hist["epochs_done"])
    paths = []
    for enc in exp.grid.encodings:
        fig, axes = plt.subplots(1, len(exp.grid.sizes), figsize=(4.2 * len(exp.grid.sizes), 3.4), squeeze=False)
        for ax, n in zip(axes[0], exp.grid.sizes):
            for b in exp.grid.biases:
                m = cell_mask(hist, n, enc, b)
                curve = np.median(np.maximum(hist["best_fitness"][m, :done], 0.0), axis=0)
                ax.plot(np.arange(1, done + 1), curve, label=f"b = {b}")
            ax.set_xlabel("trial")
            ax.set_ylabel("median best-so-far")
            ax.set_ylim(0, 1)
            ax.set_title(f"n = {n}, {enc}", fontsize=9)
            ax.legend(fontsize=7)
        paths.append(_save(fig, out / f"best_so_far_{enc}.png"))
    return paths


def _replica_batch(exp, n, bias, enc, replica):
    g = Grid(sizes=(n,), biases=(float(bias),), encodings=(enc,), replicas=(int(replica),), seed=exp.grid.seed)
    _, params, life = make_batch(g, n, exp.protocol)
    return jax.tree.map(lambda x: x[0], params), jax.tree.map(lambda x: x[0], life)


def replay_last_trial(run_dir: Path, n: int, index: int):
    """Recorded `Tick`s of the last trial of replica `index` (row within size n) exactly
    as it ran: from the saved start state, with the coupling that trial tested."""
    with np.load(run_dir / "final.npz") as f:
        st = robot.State(**{k: jnp.asarray(f[f"n{n}_last_start_{k}"][index]) for k in
                            ("nodes", "pos", "pos_lo", "heading", "heading_lo", "vel", "wheels", "bits", "primed",
                             "key")})
        coupling = f[f"n{n}_last_coupling"][index]
    return st, jnp.asarray(coupling)


def trajectories(run_dir: Path, exp, hist, out: Path, gif: bool = True) -> list[Path]:
    best = best_performance(hist)
    paths = []
    arena = paper_arena()
    for n, enc in itertools.product(exp.grid.sizes, exp.grid.encodings):
        rows_n = np.flatnonzero(hist["n"] == n)
        fig, axes = plt.subplots(2, len(exp.grid.biases), figsize=(2.3 * len(exp.grid.biases), 4.8), squeeze=False)
        best_overall = None
        for j, b in enumerate(exp.grid.biases):
            m = np.flatnonzero(cell_mask(hist, n, enc, b))
            order = m[np.argsort(best[m], kind="stable")]
            picks = {"best": order[-1], "median": order[(len(order) - 1) // 2]}
            if best_overall is None or best[picks["best"]] > best[best_overall]:
                best_overall = picks["best"]
            for i, (label, row) in enumerate(picks.items()):
                params, _ = _replica_batch(exp, n, b, enc, hist["replica"][row])
                st, coupling = replay_last_trial(run_dir, n, int(row - rows_n[0]))
                params = dataclasses.replace(params, coupling=coupling)
                _, f, rec = robot.rollout(params, st, exp.protocol.ticks, record=True)
                viz.plot_trajectory(axes[i, j], arena, np.asarray(rec.pos),
                                    f"b={b} {label} (best {best[row]:.2f})\nlast trial f={float(f):.2f}")
        fig.suptitle(f"{exp.name}: n = {n}, {enc}: last trial of the best (top) and a median (bottom) replica",
                     fontsize=9)
        paths.append(_save(fig, out / f"trajectories_n{n}_{enc}.png", dpi=100))
        if gif:
            row = best_overall
            b = hist["bias"][row]
            params, life = _replica_batch(exp, n, b, enc, hist["replica"][row])
            _, _, first = robot.rollout(dataclasses.replace(params, coupling=life.candidate), life.sim,
                                        exp.protocol.ticks, record=True)
            st, coupling = replay_last_trial(run_dir, n, int(row - rows_n[0]))
            _, _, last = robot.rollout(dataclasses.replace(params, coupling=coupling), st, exp.protocol.ticks,
                                       record=True)
            done = int(hist["epochs_done"])
            to_np = lambda r: jax.tree.map(np.asarray, r)
            p = out / f"life_n{n}_{enc}.gif"
            viz.animate(p, arena, [(f"b={b} trial 1", to_np(first)), (f"b={b} trial {done}", to_np(last))],
                        stride=20)
            paths.append(p)
    return paths


def report(run_dir: str | Path, out: str | Path | None = None, gif: bool = True) -> list[Path]:
    """Write every figure and table of a run; returns the paths written."""
    run_dir = Path(run_dir)
    exp, hist, meta = load_run(run_dir)
    out = Path(out) if out else run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    done = int(hist["epochs_done"])
    summary, tests = statistics(exp, hist)
    _write_csv(out / "stats.csv", summary)
    _write_csv(out / "wilcoxon.csv", tests)
    (out / "stats.md").write_text(_markdown(exp, meta, summary, tests, done))
    paths = [out / "stats.csv", out / "wilcoxon.csv", out / "stats.md"]
    paths += boxplots(exp, hist, out)
    paths += best_so_far(exp, hist, out)
    paths += trajectories(run_dir, exp, hist, out, gif=gif)
    return paths
