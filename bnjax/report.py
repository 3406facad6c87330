"""Figures and statistics of a finished or partial run directory (`bnjax report`).

Everything is drawn against the run's own experiment: its arena, mechanism and fields.
The x axis of boxplots and curves is the bias; every other swept field (n and any
swept noise, mechanism, k, ...) gets a panel per value combination ("facets"), and a
figure per encoding. Writes into `<run>/report/` (or --out):
  boxplot_<encoding>.png            best performance against bias, a panel per facet
  best_so_far_<encoding>.png        median best-so-far against trial, a line per bias
  trajectories_<facet>_<enc>.png    the best trial of the best and of a median replica per
                                    bias, replayed exactly in the run's arena
  life_<facet>_<enc>.gif            one robot (best replica of the best bias): its first
                                    trial and its best trial
  stats.csv / stats.md              medians, quartiles, fraction > 0.7, per cell
  wilcoxon.csv                      pairwise Mann-Whitney U tests between biases, per facet
A facet's name is "n100" alone or "n100_noise0.05" etc. A partial run is reported from
its history so far (or its latest checkpoint).
"""

from __future__ import annotations

import csv
import itertools
import warnings
from pathlib import Path

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy.stats import mannwhitneyu

from bnjax import config as cfg
from bnjax import robot, rundir, swarm, viz

ALPHA = 0.05
GOOD = 0.7


def best_performance(hist) -> np.ndarray:
    """float[R]: each replica's best trial fitness over the epochs it has done."""
    done = rundir.trials_done(hist)
    return hist["best_fitness"][np.arange(len(done)), np.maximum(done - 1, 0)]


def facet_fields(exp: cfg.Experiment) -> list[str]:
    """Swept fields other than bias and encoding (n first): one panel per combination."""
    return ["network.n"] + [k for k in exp.axes if k not in cfg.KEY_FIELDS]


def facets(exp: cfg.Experiment) -> list[dict]:
    """Every combination of the facet fields' values, as {field: value}."""
    fields = facet_fields(exp)
    values = [exp.axes.get(f, (exp[f],)) for f in fields]
    return [dict(zip(fields, combo)) for combo in itertools.product(*values)]


def short(field: str) -> str:
    """A field's short label: its key, or its table for a key as vague as "name"."""
    table, key = field.split(".")
    return table if key == "name" else key


def facet_name(f: dict) -> str:
    parts = [f"n{f['network.n']}"] + [f"{short(k)}{v}" for k, v in f.items() if k != "network.n"]
    return "_".join(parts)


def facet_title(f: dict) -> str:
    return ", ".join(f"{short(k)} = {v}" for k, v in f.items())


def _biases(exp):
    b = exp["network.bias"]
    return b if isinstance(b, tuple) else (b,)


def _encodings(exp):
    e = exp["sensing.encoding"]
    return e if isinstance(e, tuple) else (e,)


def mask(hist, facet: dict, encoding, bias) -> np.ndarray:
    extra = {k: v for k, v in facet.items() if k != "network.n"}
    return rundir.cell_mask(hist, facet["network.n"], encoding, bias, extra)


def samples(hist, best, rows: np.ndarray) -> np.ndarray:
    """The statistical units of a cell's rows: one value per replica. One robot per arena:
    the rows' values themselves; several: each arena's mean over its robots (robots that
    share an arena are not independent samples)."""
    if "robot" not in hist:
        return best[rows]
    idx = np.flatnonzero(rows)
    keys = hist["program"][idx] * (1 << 40) + hist["replica"][idx]
    order, inverse = np.unique(keys, return_inverse=True)
    return np.bincount(inverse, weights=best[idx], minlength=len(order)) / np.bincount(inverse, minlength=len(order))


def statistics(exp, hist):
    """(summary rows, test rows): per cell statistics and pairwise rank-sum tests (the
    unit is a replica: with several robots per arena, its robots' mean; `samples`)."""
    best = best_performance(hist)
    summary, tests = [], []
    for fc, enc in itertools.product(facets(exp), _encodings(exp)):
        groups = {}
        for b in _biases(exp):
            x = samples(hist, best, mask(hist, fc, enc, b))
            groups[b] = x
            if not len(x):
                continue
            q1, med, q3 = np.percentile(x, [25, 50, 75])
            row = {**{short(k): v for k, v in fc.items()}, "encoding": enc, "bias": b,
                   "replicas": len(x), "median": med, "q1": q1, "q3": q3, "mean": x.mean(),
                   "frac_above_0.7": float((x > GOOD).mean())}
            if "contacts" in hist:  # the arenas' measures: per arena its mean over the trials run
                rows = mask(hist, fc, enc, b)
                c = np.where(hist["contacts"] >= 0, hist["contacts"], np.nan)
                with warnings.catch_warnings():  # one robot per arena: all nan, reported as such
                    warnings.simplefilter("ignore", RuntimeWarning)
                    row["contacts"] = float(np.nanmedian(samples(hist, np.nanmean(c, axis=1), rows)))
                    row["clearance"] = float(np.nanmedian(samples(hist, np.nanmean(hist["clearance"], axis=1),
                                                                  rows)))
            summary.append(row)
        for b1, b2 in itertools.combinations(_biases(exp), 2):
            x, y = groups[b1], groups[b2]
            if len(x) < 2 or len(y) < 2 or np.all(np.concatenate([x, y]) == x[0]):
                p = float("nan")
            else:
                p = float(mannwhitneyu(x, y, alternative="two-sided").pvalue)
            better = b1 if np.median(x) > np.median(y) else (b2 if np.median(y) > np.median(x) else "tie")
            tests.append({**{short(k): v for k, v in fc.items()}, "encoding": enc, "bias_a": b1,
                          "bias_b": b2, "p_value": p, "significant": bool(p < ALPHA), "higher_median": better})
    return summary, tests


def _write_csv(path: Path, rows: list[dict], header: list[str]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else header)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def _markdown(exp, meta, summary, tests, done) -> str:
    axes = ", ".join(f"`{k}` = {list(v)}" for k, v in exp.axes.items()) or "none"
    lines = [f"# {exp.name}: statistics", "",
             f"Preset `{exp.preset}`, seed {exp.seed}, mechanism `{exp['mechanism.name']}`, acceptance "
             f"`{exp['protocol.acceptance']}`, arena `{exp['arena.layout']}` ({len(exp['arena.boxes'])} extra boxes, "
             f"{len(exp['arena.cylinders'])} cylinders), {done}/{exp.trials} trials"
             f"{' (the longest cell; each cell stops at its own protocol.trials)' if 'protocol.trials' in exp.axes else ''}"
             ", replicas per cell: "
             f"{len(exp.replica_indices())}. Swept: {axes}. Status: {meta.get('status')}. "
             "Best performance = best trial fitness of a replica's life." + (
                 " Several robots per arena: a replica is an arena, its value its robots' mean best performance "
                 "(robots of one arena are not independent samples)." if any(c["robot.count"] > 1 for c in exp.cells())
                 else ""), ""]
    keys = [short(k) for k in facet_fields(exp)]
    arena = bool(summary) and "contacts" in summary[0]
    extra = " robot-robot contacts per trial | clearance (m) |" if arena else ""
    lines += ["| " + " | ".join(keys) + " | encoding | bias | replicas | median | Q1 | Q3 | fraction > 0.7 |" + extra,
              "|---" * (len(keys) + 7 + 2 * arena) + "|"]
    for r in summary:
        more = ""
        if arena:
            more = "".join(f" {v:.4g} |" if np.isfinite(v) else " - |" for v in (r["contacts"], r["clearance"]))
        lines.append("| " + " | ".join(str(r[k]) for k in keys) + f" | {r['encoding']} | {r['bias']} | "
                     f"{r['replicas']} | {r['median']:.4f} | {r['q1']:.4f} | {r['q3']:.4f} | "
                     f"{r['frac_above_0.7']:.3f} |" + more)
    if arena:
        lines += ["", "Contacts: pairs of bases touching after a tick, summed over a trial (pair-ticks); "
                  "clearance: the mean gap from a base to the nearest other base. Both are each arena's mean over "
                  "its trials, then the median over arenas; '-' for one robot per arena."]
    lines += ["", f"Pairwise Mann-Whitney U (Wilcoxon rank-sum) tests, two-sided, alpha = {ALPHA}.", ""]
    bs = _biases(exp)
    for fc, enc in itertools.product(facets(exp), _encodings(exp)):
        if len(bs) < 2:
            break
        lines += [f"**{facet_title(fc)}, {enc}**: p-values (* significant; the higher median is named)", "",
                  "| | " + " | ".join(str(b) for b in bs) + " |", "|---" * (len(bs) + 1) + "|"]
        sub = [t for t in tests if t["encoding"] == enc and all(t[short(k)] == v for k, v in fc.items())]
        for b1 in bs:
            cells = []
            for b2 in bs:
                if b1 == b2:
                    cells.append("")
                    continue
                t = next(t for t in sub if {t["bias_a"], t["bias_b"]} == {b1, b2})
                star = "*" if t["significant"] else ""
                cells.append(f"{t['p_value']:.2g}{star} ({t['higher_median']})")
            lines.append(f"| **{b1}** | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _save(fig, path: Path, dpi: int = 110) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _panels(k: int, w: float, h: float):
    cols = min(k, 4)
    rows = -(-k // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(w * cols, h * rows), squeeze=False)
    for ax in axes.ravel()[k:]:
        ax.set_visible(False)
    return fig, axes.ravel()


def boxplots(exp, hist, out: Path) -> list[Path]:
    best = best_performance(hist)
    paths = []
    fcs = facets(exp)
    for enc in _encodings(exp):
        fig, axes = _panels(len(fcs), 4.2, 3.6)
        for ax, fc in zip(axes, fcs):
            data = [samples(hist, best, mask(hist, fc, enc, b)) for b in _biases(exp)]
            ax.boxplot(data, tick_labels=[str(b) for b in _biases(exp)])
            ax.axhline(GOOD, color="0.7", lw=0.8, ls="--")
            ax.set_xlabel("bias b")
            ax.set_ylabel("best performance")
            ax.set_ylim(0, 1)
            ax.set_title(f"{facet_title(fc)}, {enc} ({len(data[0])} replicas)", fontsize=8)
        fig.suptitle(f"{exp.name} ({exp.preset} preset, mechanism {exp['mechanism.name']})", fontsize=10)
        paths.append(_save(fig, out / f"boxplot_{enc}.png"))
    return paths


def best_so_far(exp, hist, out: Path) -> list[Path]:
    done = int(hist["epochs_done"])
    paths = []
    fcs = facets(exp)
    for enc in _encodings(exp):
        fig, axes = _panels(len(fcs), 4.2, 3.4)
        for ax, fc in zip(axes, fcs):
            for b in _biases(exp):
                m = mask(hist, fc, enc, b)
                curve = np.median(np.maximum(hist["best_fitness"][m, :done], 0.0), axis=0)
                ax.plot(np.arange(1, done + 1), curve, label=f"b = {b}")
            ax.set_xlabel("trial")
            ax.set_ylabel("median best-so-far")
            ax.set_ylim(0, 1)
            ax.set_title(f"{facet_title(fc)}, {enc}", fontsize=8)
            ax.legend(fontsize=7)
        paths.append(_save(fig, out / f"best_so_far_{enc}.png"))
    return paths


def _replay(run_dir, exp, hist, row, which):
    """(fitness, recorded trajectory, epoch, arena) of an exact replay. Several robots per
    arena: the row's whole arena (its best trial: the highest mean fitness of its robots),
    fitness its robots' mean, the trajectory `swarm.Tick` [T, M, ...]."""
    params, st, ticks, ep = rundir.replay_start(run_dir, exp, hist, row, which)
    bot = rundir.replay_bot(exp, hist, row)  # the run's wheel speed (the solver's drive)
    if isinstance(st, swarm.SwarmState):
        _, f, _, rec = swarm.rollout(params, st, ticks, record=True, bot=bot)
        return float(np.mean(f)), jax.tree.map(np.asarray, rec), ep, swarm.arena_of(params)
    _, f, rec = robot.rollout(params, st, ticks, record=True, bot=bot)
    return float(f), jax.tree.map(np.asarray, rec), ep, params.arena


def trajectories(run_dir: Path, exp, hist, out: Path, gif: bool = True) -> list[Path]:
    """Exact replays of each replica's best trial (best and median replica per bias)."""
    best = best_performance(hist)
    paths = []
    biases = _biases(exp)
    for fc, enc in itertools.product(facets(exp), _encodings(exp)):
        fig, axes = plt.subplots(2, len(biases), figsize=(2.3 * len(biases), 4.8), squeeze=False)
        best_overall = None
        arena = None
        for j, b in enumerate(biases):
            m = np.flatnonzero(mask(hist, fc, enc, b))
            if not len(m):
                continue
            order = m[np.argsort(best[m], kind="stable")]
            picks = {"best": order[-1], "median": order[(len(order) - 1) // 2]}
            if best_overall is None or best[picks["best"]] > best[best_overall]:
                best_overall = picks["best"]
            for i, (label, row) in enumerate(picks.items()):
                f, rec, ep, arena = _replay(run_dir, exp, hist, int(row), "best")
                viz.plot_trajectory(axes[i, j], arena, rec.pos,
                                    f"b={b} {label} replica\nbest trial {ep + 1}: f={f:.2f}")
        arenas = " (its arena's best trial, all robots)" if "robot" in hist else ""
        fig.suptitle(f"{exp.name}: {facet_title(fc)}, {enc}: best trial of the best (top) and a median (bottom) "
                     f"replica{arenas}, replayed exactly", fontsize=8)
        name = facet_name(fc)
        paths.append(_save(fig, out / f"trajectories_{name}_{enc}.png", dpi=100))
        if gif and best_overall is not None:
            row = int(best_overall)
            b = hist["bias"][row]
            f0, first, _, arena = _replay(run_dir, exp, hist, row, "first")
            f1, top, ep, _ = _replay(run_dir, exp, hist, row, "best")
            p = out / f"life_{name}_{enc}.gif"
            viz.animate(p, arena, [(f"b={b} trial 1 (f={f0:.2f})", first), (f"b={b} trial {ep + 1} (f={f1:.2f})", top)],
                        stride=20)
            paths.append(p)
    return paths


#: The file every report writes first: a non-empty --out without it is not a report's
#: directory, and is refused rather than written into.
REPORT_MARK = "stats.md"


def report(run_dir: str | Path, out: str | Path | None = None, gif: bool = True) -> list[Path]:
    """Write every figure and table of a run into `out` (default RUN/report: new, empty,
    or a report's directory, which is written again); returns the paths written."""
    run_dir = Path(run_dir)
    exp, hist, meta = rundir.load(run_dir)
    out = rundir.check_out(out if out else run_dir / "report")
    if out.exists():  # a report's directory, written again; never a user's other files
        entries = [p.name for p in out.iterdir() if not rundir.lock_file(p.name)]
        if entries and not (out / REPORT_MARK).exists():
            shown = ", ".join(sorted(entries)[:5]) + (", ..." if len(entries) > 5 else "")
            raise rundir.RunDirError(f"--out {out} is not empty and holds no {REPORT_MARK} (not a report directory: "
                                     f"{shown}); give a new or empty directory, or a report's to write it again")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise rundir.RunDirError(f"cannot create {out}: {e.strerror or e}") from None
    done = int(hist["epochs_done"])
    summary, tests = statistics(exp, hist)
    (out / REPORT_MARK).write_text(_markdown(exp, meta, summary, tests, done))  # first: marks the directory
    _write_csv(out / "stats.csv", summary, ["n", "encoding", "bias", "replicas", "median"])
    _write_csv(out / "wilcoxon.csv", tests, ["n", "encoding", "bias_a", "bias_b", "p_value"])
    paths = [out / "stats.csv", out / "wilcoxon.csv", out / REPORT_MARK]
    paths += boxplots(exp, hist, out)
    paths += best_so_far(exp, hist, out)
    if (run_dir / "final.npz").exists():
        paths += trajectories(run_dir, exp, hist, out, gif=gif)
    return paths


__all__ = ["best_performance", "boxplots", "best_so_far", "facets", "report", "statistics", "trajectories"]
