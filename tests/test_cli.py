"""The command line as a user runs it: run, SIGKILL, resume, report, bad input."""

import os
import subprocess
import sys

import numpy as np
import pytest

from cli_helpers import bnjax, kill_during, run_arrays

CONFIG = """
[experiment]
name = "kill-test"
preset = "{preset}"
seed = 4
replicas = 2

[arena]
layout = "walls"
cylinders = [[0.5, 0.5, 0.2], [-0.6, 0.4, 0.15]]
boxes = [[0.6, -0.6, 0.4, 0.2]]

[network]
n = 30
bias = [0.21, 0.5]

[sensing]
encoding = {encodings}
noise = [0.0, 0.02]

[protocol]
trials = {trials}
ticks = 60

[run]
chunk_epochs = 1
"""


def _config(tmp_path, preset="paper", encodings='["direct", "dual"]', trials=12):
    p = tmp_path / f"{preset}.toml"
    p.write_text(CONFIG.format(preset=preset, encodings=encodings, trials=trials))
    return p


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("full")
    cfg = _config(tmp)
    r = bnjax("run", str(cfg), "--out", str(tmp / "run"), "--no-progress")
    assert r.returncode == 0, r.stderr
    return tmp / "run", cfg


def test_sigkill_then_resume_is_bit_identical(uninterrupted, tmp_path):
    full, cfg = uninterrupted
    run = tmp_path / "killed"
    steps = kill_during(cfg, run, 3)
    assert max(steps) < 12, "the run finished before it could be killed"
    r = bnjax("resume", str(run), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "resuming kill-test at epoch" in r.stdout
    a, b = run_arrays(full), run_arrays(run)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # the robot-steps the time goals divide by: the killed session's and the resumed
    # session's add up to the plan, as in the uninterrupted run (8 cells: 2 biases x 2
    # encodings x 2 noise levels; x 2 replicas x 12 trials x 60 ticks)
    import json

    for d in (full, run):
        meta = json.loads((d / "metadata.json").read_text())
        assert meta["robot_steps_done"] == meta["robot_steps_total"] == 8 * 2 * 12 * 60, d


def test_resume_refuses_changed_config(uninterrupted, tmp_path):
    import shutil

    full, _ = uninterrupted
    run = tmp_path / "changed"
    shutil.copytree(full, run)
    text = (run / "config.toml").read_text().replace("threshold = 0.1", "threshold = 0.2")
    (run / "config.toml").write_text(text)
    r = bnjax("resume", str(run))
    assert r.returncode == 2 and "different config" in r.stderr


def test_resume_refuses_another_jax_unless_allowed_and_records_it(uninterrupted, tmp_path):
    import json
    import shutil

    import jax

    full, _ = uninterrupted
    run = tmp_path / "other-jax"
    shutil.copytree(full, run)
    meta = json.loads((run / "metadata.json").read_text())
    # XLA's YNNPACK fusions on (README, "YNNPACK fusions"): other CPU rounding, refused too
    assert meta["versions"]["xla_cpu_flags"] == "--xla_cpu_max_isa=AVX --xla_cpu_experimental_ynn_fusion_type="
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    r = bnjax("resume", str(run), "--no-progress", env={**env, "BNJAX_CPU_YNN": "1"})
    assert r.returncode == 2
    assert ("was started with the XLA CPU flags '--xla_cpu_max_isa=AVX --xla_cpu_experimental_ynn_fusion_type=' "
            "(versions.xla_cpu_flags); this process has '--xla_cpu_max_isa=AVX'") in r.stderr
    meta["versions"]["jax"] = "0.0.1"
    (run / "metadata.json").write_text(json.dumps(meta))
    r = bnjax("resume", str(run), "--no-progress")
    assert r.returncode == 2
    assert f"was started with JAX 0.0.1; this is JAX {jax.__version__}" in r.stderr
    assert "--allow-jax-change" in r.stderr
    r = bnjax("resume", str(run), "--no-progress", "--allow-jax-change")
    assert r.returncode == 0, r.stderr
    # the run was finished: nothing is computed, and it keeps its end time and elapsed time
    assert "kill-test is finished (epoch 12/12): nothing is left to run" in r.stdout
    before = meta
    meta = json.loads((run / "metadata.json").read_text())
    assert meta["jax_changes"] == [{"epoch": 12, "from": "0.0.1", "to": jax.__version__}]
    assert (meta["status"], meta["end_time"], meta["elapsed_s"]) == ("finished", before["end_time"],
                                                                      before["elapsed_s"])
    assert (run / "results.csv").read_text() == (full / "results.csv").read_text()
    r = bnjax("report", str(run))  # reading a run never needs its JAX
    assert r.returncode == 0, r.stderr


def test_run_refuses_bad_config_before_compute(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[experiment]\npreset = "paper"\n[network]\nbias = [1.5]\n')
    r = bnjax("run", str(cfg), "--out", str(tmp_path / "out"))
    assert r.returncode == 2
    assert "network.bias[0] = 1.5: must lie in [0.0, 1.0]" in r.stderr
    assert not (tmp_path / "out").exists()


def test_a_refusal_found_while_building_leaves_no_run(tmp_path):
    """A random start pose that cannot be found is refused by make_batch, after the run
    directory was written: it is removed again, so the user can fix the config and run
    into the same --out (it once stayed as a 'running' run that `run` would not overwrite)."""
    miss = tmp_path / "miss.toml"
    miss.write_text('[experiment]\npreset = "paper"\nreplicas = 40\n[protocol]\ntrials = 1\nticks = 1\n'
                    '[arena]\nlayout = "none"\nboxes = [[0.0, 0.0, 2.0, 2.0], [1.2, 0.0, 0.01, 0.01]]\n'
                    'start_pose = "random"\n')
    out = tmp_path / "out"
    r = bnjax("run", str(miss), "--out", str(out))
    assert r.returncode == 2, r.stderr
    assert "found no start pose clear of the obstacles in 64 tries" in r.stderr
    assert not out.exists() or not any(out.iterdir())
    fixed = tmp_path / "fixed.toml"
    fixed.write_text(miss.read_text().replace('start_pose = "random"', "start = [1.15, 0.9, 0.0]")
                     .replace("replicas = 40", "replicas = 1"))
    r = bnjax("run", str(fixed), "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr


def test_report_writes_every_file(uninterrupted, tmp_path):
    full, _ = uninterrupted
    r = bnjax("report", str(full), "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr
    names = {p.name for p in (tmp_path / "rep").iterdir()}
    expected = {"stats.csv", "stats.md", "wilcoxon.csv", "boxplot_direct.png", "boxplot_dual.png",
                "best_so_far_direct.png", "best_so_far_dual.png"}
    for noise in ("0.0", "0.02"):  # a facet per value of the swept field
        expected |= {f"trajectories_n30_noise{noise}_{e}.png" for e in ("direct", "dual")}
        expected |= {f"life_n30_noise{noise}_{e}.gif" for e in ("direct", "dual")}
    assert expected <= names
    stats = (tmp_path / "rep" / "stats.csv").read_text().splitlines()
    assert stats[0].startswith("n,noise,encoding,bias,replicas,median,q1,q3")
    assert len(stats) == 1 + 2 * 2 * 2  # 2 noise levels x 2 encodings x 2 biases
    # the medians are those of the history (recomputed here from history.npz)
    with np.load(full / "history.npz") as h:
        m = (h["bias"] == 0.21) & (h["encoding"] == "dual") & (h["sensing.noise"] == 0.02)
        med = np.median(h["best_fitness"][m, -1])
    row = next(line.split(",") for line in stats[1:] if line.split(",")[1:4] == ["0.02", "dual", "0.21"])
    assert float(row[5]) == pytest.approx(med, rel=1e-5)
    _check_statistics(full, tmp_path / "rep")


def _check_statistics(run, rep):
    """Every stats.csv and wilcoxon.csv row of a one-robot run's report, recomputed from its
    history.npz: a cell's median, quartiles, mean and fraction of best fitness above 0.7;
    for each pair of biases, the two-sided Mann-Whitney U p-value (scipy), p < 0.05 and
    the bias of the higher median, per noise level and encoding."""
    import csv

    from scipy.stats import mannwhitneyu

    with np.load(run / "history.npz") as h:
        best = {}
        for b, e, q, f in zip(h["bias"], h["encoding"], h["sensing.noise"], h["best_fitness"][:, -1]):
            best.setdefault((float(q), str(e), float(b)), []).append(float(f))
    six = lambda v: float(f"{v:.6g}")  # noqa: E731 (the CSV's precision)
    with open(rep / "stats.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(best)
    for r in rows:
        x = np.asarray(best[(float(r["noise"]), r["encoding"], float(r["bias"]))])
        q1, med, q3 = np.percentile(x, [25, 50, 75])
        got = [float(r[k]) for k in ("median", "q1", "q3", "frac_above_0.7")]
        assert got == [six(v) for v in (med, q1, q3, (x > 0.7).mean())], r
        assert float(r["mean"]) == pytest.approx(x.mean(), rel=1e-6)  # a float32 mean, written in full
        assert int(r["replicas"]) == len(x)
    with open(rep / "wilcoxon.csv", newline="") as f:
        tests = list(csv.DictReader(f))
    assert len(tests) == len(best) // 2  # one pair of biases per noise level and encoding
    for t in tests:
        x, y = (np.asarray(best[(float(t["noise"]), t["encoding"], float(t[k]))]) for k in ("bias_a", "bias_b"))
        p = mannwhitneyu(x, y, alternative="two-sided").pvalue
        assert float(t["p_value"]) == six(p) and (t["significant"] == "True") == (p < 0.05), t
        higher = t["bias_a"] if np.median(x) > np.median(y) else t["bias_b"] if np.median(y) > np.median(x) else "tie"
        assert t["higher_median"] == higher, t
    fractions = [float(r["frac_above_0.7"]) for r in rows]
    assert 0 < max(fractions) and min(fractions) < 1, "the run should have cells on both sides of 0.7"


def test_report_writes_a_report_s_directory_again_but_never_into_other_files(uninterrupted, tmp_path):
    full, _ = uninterrupted
    mine = tmp_path / "papers"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    (mine / "boxplot_direct.png").write_bytes(b"my figure")
    r = bnjax("report", str(full), "--out", str(mine), "--no-gif")
    assert r.returncode == 2
    assert (f"--out {mine} is not empty and holds no stats.md (not a report directory: boxplot_direct.png, "
            "notes.txt); give a new or empty directory, or a report's to write it again") in r.stderr
    assert sorted(p.name for p in mine.iterdir()) == ["boxplot_direct.png", "notes.txt"]
    assert (mine / "boxplot_direct.png").read_bytes() == b"my figure"
    again = tmp_path / "again"
    for _ in range(2):  # new, then a report's directory written again (with a note of the user's kept)
        r = bnjax("report", str(full), "--out", str(again), "--no-gif")
        assert r.returncode == 0, r.stderr
        (again / "notes.txt").write_text("mine")
    assert (again / "notes.txt").read_text() == "mine" and (again / "stats.md").exists()


def test_the_report_of_a_swept_trials_run_says_whose_trial_count_it_gives():
    """A run sweeping protocol.trials counts the epochs of its longest cell; the report's
    header says so, rather than "3/3 trials" as if every cell had 3 (no compute)."""
    from bnjax import config as cfg
    from bnjax import report

    swept = cfg.from_dict({"experiment": {"preset": "paper", "replicas": 2}, "protocol": {"trials": [2, 3]}})
    text = report._markdown(swept, {"status": "finished"}, [], [], 3)
    assert ", 3/3 trials (the longest cell; each cell stops at its own protocol.trials), replicas per cell: 2." in text
    one = cfg.from_dict({"experiment": {"preset": "paper", "replicas": 2}, "protocol": {"trials": 3}})
    assert ", 3/3 trials, replicas per cell: 2." in report._markdown(one, {"status": "finished"}, [], [], 3)


def test_help_explains_commands():
    r = bnjax("--help")
    assert r.returncode == 0
    for word in ("run CONFIG --out DIR", "resume DIR", "report DIR"):
        assert word in r.stdout


def test_a_good_robot_scores_strictly_above_0_7(uninterrupted):
    """stats' fraction of good robots counts best fitness > 0.7 (the paper's "above 0.7"):
    the run's history with one cell's two bests set to 0.7 and 0.7001 gives 0.5, and the
    medians follow the values set."""
    from bnjax import report, rundir

    full, _ = uninterrupted
    exp, hist, _ = rundir.load(full)
    cell = (hist["bias"] == 0.21) & (hist["encoding"] == "direct") & (hist["sensing.noise"] == 0.0)
    assert cell.sum() == 2
    best = hist["best_fitness"].copy()
    best[cell, -1] = np.float32([0.7, 0.7001])
    summary, _ = report.statistics(exp, dict(hist, best_fitness=best))
    row = next(r for r in summary if (r["bias"], r["encoding"], r["noise"]) == (0.21, "direct", 0.0))
    assert row["frac_above_0.7"] == 0.5 and row["median"] == pytest.approx(0.70005, rel=1e-6)


def test_results_csv_rows(uninterrupted):
    full, _ = uninterrupted
    lines = (full / "results.csv").read_text().splitlines()
    assert lines[0].startswith("n,bias,encoding,sensing.noise,replica,trials_done,best_fitness,accepted_count")
    assert len(lines) == 1 + 2 * 2 * 2 * 2
    with np.load(full / "history.npz") as h:
        for i, line in enumerate(lines[1:]):
            f = line.split(",")
            assert f[5] == "12" and int(f[4]) == h["replica"][i] and float(f[3]) == h["sensing.noise"][i]
            assert f[6] == f"{h['best_fitness'][i, 11]:.6g}" and int(f[7]) == h["accepted"][i].sum()
            assert f[8] == f"{h['fitness'][i, 0]:.6g}" and f[9] == f"{h['fitness'][i, 11]:.6g}"
            assert f[10] == f"{h['fitness'][i, 2:].mean():.6g}"  # the mean of the last 10 of 12 trials


def test_import_does_not_start_jax_backend():
    """The CLI sets XLA flags (host devices, ISA cap) after importing bnjax: importing must
    not initialise JAX's backend, or the flags are silently ignored."""
    code = ("import bnjax, bnjax.cli, bnjax.report, bnjax.runner; from jax._src import xla_bridge as xb; "
            "assert not xb._backends, 'backend started at import'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_resume_on_another_device_count(uninterrupted, tmp_path):
    """A run on 3 forced host devices (8 replicas padded to 9) gives the numbers of the
    uninterrupted 2-device run; resumed from an earlier checkpoint on 1 device it finishes
    with them again (one, two and three devices agree)."""
    import shutil

    full, cfg = uninterrupted
    run = tmp_path / "three"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=3")
    r = bnjax("run", str(cfg), "--out", str(run), "--no-progress", env=env)
    assert r.returncode == 0, r.stderr
    a, b = run_arrays(full), run_arrays(run)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    shutil.rmtree(run / "checkpoints" / "12")  # back to the checkpoint after epoch 11
    (run / "metadata.json").write_text((run / "metadata.json").read_text().replace('"finished"', '"running"'))
    r = bnjax("resume", str(run), "--no-progress", env=dict(os.environ, BNJAX_CPU_DEVICES="1"))
    assert r.returncode == 0, r.stderr
    assert "at epoch 11/12" in r.stdout
    a, b = run_arrays(full), run_arrays(run)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_version_names_bnjax_jax_and_jaxlib(capsys):
    import jax
    import jaxlib

    import bnjax
    from bnjax import cli

    with pytest.raises(SystemExit) as stop:
        cli.main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out == f"bnjax {bnjax.__version__} (JAX {jax.__version__}, jaxlib {jaxlib.__version__})\n"
