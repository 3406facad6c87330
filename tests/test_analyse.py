"""`bnjax analyse` on a tiny finished run: one row per replica, the replayed best trial
equal to the stored one, the measures equal to `bnjax.analysis` called directly on the
same replay, resume, refusals, and the command line.

The run and the analysis are module fixtures and every call shares one set of shapes
(batch 2, history 1, 100 Derrida pairs, 20 attractor starts), so each program compiles
once."""

import csv
import json
import math
import re
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

CONFIG = """
[experiment]
name = "analyse-test"
preset = "paper"
seed = 3
replicas = 2

[network]
n = 30
bias = [0.5, 0.79]

[protocol]
trials = 4
ticks = 300

[run]
chunk_epochs = 4
"""

KW = dict(history=1, derrida_samples=100, attractor_starts=20, max_steps=1000, batch=2, progress=False)
ALWAYS = ("sensitivity_open", "derrida_open_slope", "attractors_found", "attractor_capped", "sensitivity_closed",
          "sensitivity_closed_uniform", "derrida_closed_slope", "overwrite_fraction", "overwrite_changed",
          "wheel_entropy_rate", "wheel_predictive_info", "wheel_active_info", "state_alphabet", "sensor_alphabet",
          "phi", "replay_fitness", "best_performance")
OPTIONAL = {"state_entropy_rate": "state_reason", "state_predictive_info": "state_reason",
            "te_sensors_to_wheels": "te_reason", "te_wheels_to_sensors": "te_reason"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from bnjax import config as cfg
    from bnjax.runner import Run

    tmp = tmp_path_factory.mktemp("analyse")
    (tmp / "c.toml").write_text(CONFIG)
    r = Run.create(cfg.load(tmp / "c.toml"), tmp / "run")
    try:
        r.execute(progress=False)
    finally:
        r.close()
    return tmp / "run"


@pytest.fixture(scope="module")
def analysed(run):
    from bnjax.analyse import analyse_run

    out = run.parent / "analysis"
    paths = analyse_run(run, out, **KW)
    return out, paths


def _table(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_one_row_per_replica_with_finite_measures(run, analysed):
    out, paths = analysed
    rows = _table(out / "analysis.csv")
    results = _table(run / "results.csv")
    assert [int(r["row"]) for r in rows] == [0, 1, 2, 3]
    for r, res in zip(rows, results):
        assert (r["n"], r["bias"], r["encoding"], r["replica"]) == (res["n"], res["bias"], res["encoding"],
                                                                   res["replica"])
        for c in ALWAYS:
            assert math.isfinite(float(r[c])), (r["row"], c, r[c])
        for c, why in OPTIONAL.items():  # finite, or NaN with the refusal's numbers
            assert math.isfinite(float(r[c])) or "samples are too few" in r[why], (c, r[c], r[why])
        assert r["estimator"] == "miller-madow" and r["history"] == "1" and r["stream_ticks"] == "300"
        assert r["samples_rate"] == "299" and r["samples_pi"] == "299"
        assert len(r["phi_nodes"].split()) == 3  # 299 samples allow 3 internal nodes (4 * 4**3 = 256)
        # the replayed best trial is the stored best
        assert r["replay_exact"] == "True"
        assert np.float32(r["replay_fitness"]) == np.float32(r["best_performance"])
        assert float(r["replay_fitness"]) == pytest.approx(float(res["best_fitness"]), rel=1e-5, abs=1e-12)
    info = json.loads((out / "analysis.json").read_text())
    assert info["status"] == "finished" and info["settings"]["internal_nodes"] == 3
    assert {"rollout", "derrida_open", "attractors", "derrida_closed", "phi"} <= set(info["timings"])
    for name in ("analysis.csv", "analysis.json", "correlations.csv", "bias_n30_direct.png",
                 "performance_n30_direct.png", "sensitivity_direct.png"):
        assert (out / name) in paths and (out / name).stat().st_size > 0
    corr = _table(out / "correlations.csv")
    assert {c["measure"] for c in corr} >= {"sensitivity_open", "phi"}
    # every correlation is scipy's Spearman rho of the measure against best performance over
    # the facet's replicas whose measure is finite
    from scipy.stats import spearmanr

    table = _table(out / "analysis.csv")
    for c in corr:
        sel = [r for r in table if r["encoding"] == c["encoding"] and r["n"] == c["n"]]
        x = np.array([float(r[c["measure"]]) for r in sel])
        y = np.array([float(r["best_performance"]) for r in sel])
        ok = np.isfinite(x) & np.isfinite(y)
        assert int(c["replicas"]) == ok.sum()
        if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
            assert c["rho"] == c["p_value"] == "nan"
        else:
            want = spearmanr(x[ok], y[ok])
            assert float(c["rho"]) == pytest.approx(want.statistic, rel=1e-8, abs=1e-12)
            assert float(c["p_value"]) == pytest.approx(want.pvalue, rel=1e-8, abs=1e-300)


def test_a_correlation_leaves_out_the_replicas_without_the_measure():
    """A measure that is NaN for a replica (e.g. no uncapped attractor start) leaves that
    replica out of its correlation, and the count says so; fewer than 3 left, or a
    constant column: NaN."""
    from scipy.stats import spearmanr

    from bnjax import analyse

    x = [1.0, 2.0, math.nan, 4.0, 5.0, 3.5]
    y = [0.2, 0.1, 0.3, 0.5, 0.4, 0.9]
    rho, p, n = analyse._spearman(x, y)
    want = spearmanr([1.0, 2.0, 4.0, 5.0, 3.5], [0.2, 0.1, 0.5, 0.4, 0.9])
    assert n == 5 and rho == pytest.approx(want.statistic) and p == pytest.approx(want.pvalue)
    assert math.isnan(analyse._spearman([1.0, math.nan, 2.0, math.nan], [1, 2, 3, 4])[0])
    assert analyse._spearman([1.0, math.nan, 2.0, math.nan], [1, 2, 3, 4])[2] == 2
    assert math.isnan(analyse._spearman([1.0, 1.0, 1.0, 1.0], [1, 2, 3, 4])[0])


def test_measures_equal_direct_calls_on_the_same_replay(run, analysed):
    """Row 0, measured again with bnjax.analysis called one network at a time."""
    import jax
    import jax.numpy as jnp

    from bnjax import analyse, analysis, robot, rundir

    out, _ = analysed
    got = _table(out / "analysis.csv")[0]
    exp, hist, _ = rundir.load(run)
    params, start, ticks, epoch = rundir.replay_start(run, exp, hist, 0, "best")
    _, f, rec = robot.rollout(params, start, ticks, record=True)
    assert np.float32(f) == np.float32(got["replay_fitness"]) == np.float32(hist["fitness"][0, epoch])
    assert int(got["best_trial"]) == epoch + 1
    keys = analyse.row_keys(0, 0)
    net, c = params.network, params.coupling
    rep = analysis.replay(params, start, rec)
    att = analysis.attractors(net, keys["attractors"], 20, 1000)
    ok = ~np.asarray(att.capped)
    ow = analysis.overwrites(params, start, rep)
    fed = np.asarray(ow.overwritten) > 0
    w = analysis.pack_bits(rec.wheels)
    s = analyse.sensor_count(rec.bits)
    state = analysis.symbols(rep.nodes)
    ka, ks = analysis.observed_alphabet(state), analysis.observed_alphabet(s)
    mm = dict(estimator="miller-madow")
    kw1, kw2, kw3 = jax.random.split(keys["wheels"], 3)
    kx1, kx2 = jax.random.split(keys["state"])
    kt1, kt2 = jax.random.split(keys["te"])
    x = np.asarray(rep.nodes)
    varies = np.any(x != x[:1], axis=0)
    nodes = analyse.internal_nodes_of(net.inputs, net.outputs, c, 3, varies)
    assert varies[nodes].all() or varies.sum() < 3
    assert got["phi_nodes"] == " ".join(map(str, nodes))
    want = {
        "sensitivity_open": lambda: analysis.average_sensitivity(net),
        "derrida_open_slope": lambda: analysis.derrida(net, keys["derrida"], tuple(range(1, 11)), 100, 3).slope,
        "attractors_found": lambda: att.count,
        "attractor_capped": lambda: att.capped_count,
        "attractor_transient_mean": lambda: np.asarray(att.transient)[ok].mean(),
        "attractor_cycle_mean": lambda: np.asarray(att.cycle)[ok].mean(),
        "sensitivity_closed": lambda: analysis.closed_loop_sensitivity(net, c, rep, "visited"),
        "sensitivity_closed_uniform": lambda: analysis.closed_loop_sensitivity(net, c, rep, "uniform"),
        "derrida_closed_slope": lambda: analysis.closed_loop_derrida(net, c, rep, keys["closed_derrida"],
                                                                     tuple(range(1, 7)), 100, 3).slope,
        "overwrite_fraction": lambda: np.asarray(ow.overwritten).mean(),
        "overwrite_changed": lambda: np.asarray(ow.changed)[fed].mean(),
        "wheel_entropy_rate": lambda: analysis.entropy_rate(w, 4, 1, key=kw1, **mm).value,
        "wheel_predictive_info": lambda: analysis.predictive_information(w, 4, 1, key=kw2, **mm).value,
        "wheel_active_info": lambda: analysis.active_information(w, 4, 1, key=kw3, **mm).value,
        "state_alphabet": lambda: ka,
        "sensor_alphabet": lambda: ks,
        "phi": lambda: analysis.integrated_information(rep.nodes[:, jnp.asarray(nodes)], analysis.all_bipartitions(3),
                                                       1, **mm).phi,
        # the optional ones: the value, or NaN with the estimator's own refusal as the reason
        "state_entropy_rate": lambda: analysis.entropy_rate(state, ka, 1, key=kx1, **mm).value,
        "state_predictive_info": lambda: analysis.predictive_information(state, ka, 1, key=kx2, **mm).value,
        "te_sensors_to_wheels": lambda: analysis.transfer_entropy(s, w, ks, 4, 1, 1, 1, key=kt1, **mm).value,
        "te_wheels_to_sensors": lambda: analysis.transfer_entropy(w[1:], s[:-1], 4, ks, 1, 1, 1, key=kt2,
                                                                  **mm).value,
    }
    for name, fn in want.items():
        try:
            v = float(fn())
        except ValueError as e:
            assert math.isnan(float(got[name])) and str(e) in got[OPTIONAL[name]], name
            continue
        assert float(got[name]) == pytest.approx(v, rel=1e-5, abs=1e-6), name


def test_internal_nodes_are_the_wheels_and_their_varying_upstream_free_nodes():
    from bnjax.analyse import internal_nodes_of

    # outputs 7 (reads 6, 5, 0) and 6 (reads 4, 1, 1); node 0 and 1 are sensor-fed;
    # 5 reads 3, 2, 2; 4 reads 2, 2, 2
    inputs = [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2], [2, 2, 2], [3, 2, 2], [4, 1, 1], [6, 5, 0]]
    coupling = [0, 1] * 12
    assert internal_nodes_of(inputs, [7, 6], coupling, 4).tolist() == [7, 6, 5, 4]
    assert internal_nodes_of(inputs, [7, 6], coupling, 6).tolist() == [7, 6, 5, 4, 2, 3]
    varies = np.array([1, 1, 1, 1, 0, 1, 1, 0], bool)  # 4 and 7 constant: skipped while others vary
    assert internal_nodes_of(inputs, [7, 6], coupling, 4, varies).tolist() == [6, 5, 2, 3]
    assert internal_nodes_of(inputs, [7, 6], coupling, 7, varies).tolist() == [6, 5, 2, 3, 0, 1, 7]


def test_resume_after_a_partial_run_gives_the_same_table(run, analysed, tmp_path):
    from bnjax.analyse import analyse_run

    out, _ = analysed
    d = tmp_path / "partial"
    analyse_run(run, d, stop_after=2, **KW)
    progress = json.loads((d / "progress.json").read_text())
    assert sorted(progress["rows"]) == ["0", "1"] and not (d / "analysis.csv").exists()
    assert json.loads((d / "analysis.json").read_text())["status"] == "partial"
    from bnjax import rundir

    # other XLA CPU flags (YNNPACK's fusions on) round the measures differently: refused
    assert progress["settings"]["xla_cpu_flags"] == rundir.xla_cpu_flags()
    (d / "progress.json").write_text(json.dumps({**progress, "settings": {
        **progress["settings"], "xla_cpu_flags": "--xla_cpu_max_isa=AVX"}}))
    with pytest.raises(ValueError, match=r'other settings \(xla_cpu_flags = "--xla_cpu_max_isa=AVX" there, '
                                         + re.escape(f'"{rundir.xla_cpu_flags()}" now); rerun with the same '
                                                     "settings, JAX version and XLA_FLAGS")):
        analyse_run(run, d, **KW)
    # a progress file that is not one (edited by hand) is named before any replay
    for bad in ("[1]", '{"settings": 3, "rows": {}}', "{"):
        (d / "progress.json").write_text(bad)
        with pytest.raises(rundir.RunDirError, match=rf"^{d}/progress.json is not (an analysis's progress|valid "
                                                     r"JSON).*; delete it to start the analysis again$"):
            analyse_run(run, d, **KW)
    # an analysis from before the record (no "jax", no "xla_cpu_flags") continues
    older = {k: v for k, v in progress["settings"].items() if k not in ("jax", "xla_cpu_flags")}
    (d / "progress.json").write_text(json.dumps({**progress, "settings": older}))
    analyse_run(run, d, **KW)
    assert (d / "analysis.csv").read_text() == (out / "analysis.csv").read_text()
    assert json.loads((d / "analysis.json").read_text())["settings"]["xla_cpu_flags"] == rundir.xla_cpu_flags()
    with pytest.raises(ValueError, match=r'other settings \(estimator = "miller-madow" there, "plugin" now; '
                                         r"derrida_samples = 100 there, 50 now\)"):
        analyse_run(run, d, **{**KW, "estimator": "plugin", "derrida_samples": 50})


def test_history_refusal_names_the_least_trials_that_would_do():
    """History k = 2 on the wheel pair (4 symbols), 4 samples per joint state: the entropy
    rate needs 4 * 4**3 = 256 samples (stream - 2), the predictive information 4 * 4**4 =
    1024 (stream - 3), so a stream of 1027 ticks: 514 trials of 2 ticks, 4 trials of 300."""
    from bnjax.analyse import check_history

    assert check_history(2, 514, 2) == {"samples_rate": 1026, "samples_pi": 1025, "samples_te": 1026,
                                        "samples_phi": 1027}
    with pytest.raises(ValueError, match=r"^history = 2 \(trials = 513 of 2 ticks\): predictive_information: 1023 "
                                         r"samples are too few.*\(1024 samples\); replay at least --trials 514 \(a "
                                         r"wheel stream of 1027 ticks serves every wheel measure\), or use a "
                                         r"shorter --history$"):
        check_history(2, 513, 2)
    # a stream of 2 ticks: the history leaves no sample at all
    with pytest.raises(ValueError, match=r"entropy_rate / active_information: 0 samples \(the history or lag takes "
                                         r"nearly the whole stream\); at least 2 are needed; replay at least "
                                         r"--trials 514"):
        check_history(2, 1, 2)
    assert check_history(2, 4, 300)["samples_pi"] == 1197
    with pytest.raises(ValueError, match=r"replay at least --trials 4 \("):
        check_history(2, 3, 300)


def test_internal_nodes_refusal_names_the_least_trials_that_would_do():
    """m internal nodes: 2**m whole states at t-1 and t, 4 samples per joint state, so
    4 * 4**m samples, one fewer than the stream's ticks. m = 3: 256 samples, a stream of
    257 ticks: 129 trials of 2 ticks (128 give 255 samples)."""
    from bnjax.analyse import resolve_internal_nodes

    assert resolve_internal_nodes(3, 30, 2 * 129, "trials = 129 of 2 ticks", ticks=2) == (3, "")
    with pytest.raises(ValueError, match=r"^internal_nodes = 3 \(trials = 128 of 2 ticks\): integrated_information: "
                                         r"255 samples are too few for .* \(256 samples\); replay at least --trials "
                                         r"129 \(a stream of 257 ticks\), or fewer --internal-nodes$"):
        resolve_internal_nodes(3, 30, 2 * 128, "trials = 128 of 2 ticks", ticks=2)
    # without a trial length (a caller with its own streams) the hint stays general
    with pytest.raises(ValueError, match=r"replay more --trials, or fewer --internal-nodes$"):
        resolve_internal_nodes(3, 30, 256, "a stream of 256 ticks")
    # chosen automatically: the largest of 4, 3, 2 the samples and the network allow
    assert resolve_internal_nodes(None, 30, 1025, "", ticks=1025) == (4, "")
    assert resolve_internal_nodes(None, 30, 1024, "", ticks=1024) == (3, "")
    assert resolve_internal_nodes(None, 2, 1025, "", ticks=1025) == (2, "")
    assert resolve_internal_nodes(None, 30, 64, "", ticks=2) == (
        None, "integrated_information: 63 samples are too few even for 2 internal nodes (64 needed); "
              "replay at least --trials 33 (a stream of 65 ticks)")


def test_bad_input_is_refused_with_its_numbers(run, tmp_path):
    from bnjax.analyse import analyse_run

    partial = tmp_path / "unfinished"
    shutil.copytree(run, partial, ignore=shutil.ignore_patterns("analysis*"))
    meta = json.loads((partial / "metadata.json").read_text())
    meta["status"] = "running"
    (partial / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="the run is not finished"):
        analyse_run(partial, tmp_path / "a", **KW)
    # history 5: the wheel pair's 4**6 joint states need 16384 samples; 300 ticks give 295
    with pytest.raises(ValueError, match=r"history = 5 \(trials = 1 of 300 ticks\).*295 samples are too few.*"
                                         r"4\*\*6 = 4096 joint states.*16384 samples.*replay at least --trials 13982 "
                                         r"\(a wheel stream of 4194313 ticks serves every wheel measure\)"):
        analyse_run(run, tmp_path / "b", **{**KW, "history": 5})
    with pytest.raises(ValueError, match=r"internal_nodes = 4 .*299 samples are too few.*1024 samples\); "
                                         r"replay at least --trials 4 \(a stream of 1025 ticks\), or fewer "
                                         r"--internal-nodes$"):
        analyse_run(run, tmp_path / "c", **{**KW, "internal_nodes": 4})
    with pytest.raises(ValueError, match="internal_nodes = 25: .*at most 20 nodes.*n = 30"):
        analyse_run(run, tmp_path / "c", **{**KW, "internal_nodes": 25})
    # a value no run allows is named as such, before the sample checks of the other settings
    # (here history 5, which alone gives the error above)
    with pytest.raises(ValueError, match=r"^internal_nodes = 1: must be an integer >= 2$"):
        analyse_run(run, tmp_path / "c", **{**KW, "history": 5, "internal_nodes": 1})
    with pytest.raises(ValueError, match=r"--rows 9.*rows 0..3"):
        analyse_run(run, tmp_path / "d", **{**KW, "rows": "9"})
    with pytest.raises(ValueError, match=r"--rows '3-1': a range A-B needs A <= B"):
        analyse_run(run, tmp_path / "d", **{**KW, "rows": "3-1"})
    from bnjax.analyse import select_rows
    from bnjax.rundir import load

    _, hist, _ = load(run)
    assert select_rows(hist, "2-3,0-1,1") == [0, 1, 2, 3]  # sorted and distinct, as every form
    cell = select_rows(hist, f"cell:{int(hist['n'][0])},{float(hist['bias'][0])},{hist['encoding'][0]}")
    assert cell == [r for r in range(len(hist["n"])) if hist["bias"][r] == hist["bias"][0]
                    and hist["encoding"][r] == hist["encoding"][0]]
    with pytest.raises(ValueError, match="trials = 0"):
        analyse_run(run, tmp_path / "d", **{**KW, "trials": 0})
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "mine.txt").write_text("x")
    with pytest.raises(Exception, match="not an analysis directory"):
        analyse_run(run, tmp_path / "e", **KW)


def one_device(monkeypatch):
    """In-process `cli.main` on this process's one device: the device count appended to
    the XLA flags bnjax set at import (kept, so the analysis records them)."""
    import os

    monkeypatch.setenv("XLA_FLAGS", f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=1")


def test_cli_analyse(run, tmp_path, monkeypatch, capsys):
    from bnjax import cli

    one_device(monkeypatch)  # the CLI leaves it as set
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}  # main() installs its own
    try:
        d = tmp_path / "cli"
        args = ["analyse", str(run), "--out", str(d), "--rows", "0,1", "--history", "1", "--derrida-samples", "100",
                "--attractor-starts", "20", "--max-steps", "1000", "--no-progress"]
        assert cli.main(args) == 0
        rows = _table(d / "analysis.csv")
        assert [r["row"] for r in rows] == ["0", "1"]
        assert (d / "analysis.json").exists() and (d / "bias_n30_direct.png").exists()
        assert cli.main(args + ["--estimator", "plugin"]) == 2
        assert 'estimator = "miller-madow" there, "plugin" now' in capsys.readouterr().err
        assert cli.main(["analyse", str(run), "--out", str(tmp_path / "x"), "--history", "9"]) == 2
        assert "history = 9" in capsys.readouterr().err
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)
    r = subprocess.run([sys.executable, "-m", "bnjax.cli", "analyse", str(run), "--rows", "best:100,0.5,direct"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--rows" in r.stderr and "no such cell" in r.stderr


def test_a_replay_that_misses_the_stored_fitness_exits_1_and_writes_no_measure(run, tmp_path, monkeypatch, capsys):
    """A run whose stored fitness of row 0 was moved by 0.25 (every trial: the best trial
    stays the best) no longer replays: `bnjax analyse` exits 1 with a replay error naming
    the row and both numbers, and writes no table."""
    from bnjax import cli

    bad = tmp_path / "tampered"
    shutil.copytree(run, bad, ignore=shutil.ignore_patterns("analysis*"))
    with np.load(bad / "history.npz") as f:
        h = {k: f[k] for k in f.files}
    h["fitness"] = h["fitness"].copy()
    h["fitness"][0] += np.float32(0.25)
    np.savez(bad / "history.npz", **h)
    one_device(monkeypatch)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        code = cli.main(["analyse", str(bad), "--out", str(tmp_path / "a"), "--rows", "0,1", "--history", "1",
                         "--derrida-samples", "100", "--attractor-starts", "20", "--max-steps", "1000", "--no-progress"])
    finally:
        for sig, hd in handlers.items():
            signal.signal(sig, hd)
    err = capsys.readouterr().err
    assert code == 1, err
    assert re.search(r"bnjax analyse: replay error: row 0: the replayed best trial \(trial \d+\) scored [0-9.e-]+, "
                     r"but the run stored [0-9.e-]+; the replay is not exact, so no measure is written", err), err
    assert not (tmp_path / "a" / "analysis.csv").exists()


def test_an_interrupted_analyse_keeps_its_rows_and_the_same_command_finishes(run, tmp_path, monkeypatch, capsys):
    """`bnjax analyse --batch 1` interrupted (Ctrl-C's KeyboardInterrupt, raised inside the
    second chunk's measures: a real signal could land before or after the short rows)
    exits 130, says the rows are kept, keeps row 0; the same command finishes the table
    byte for byte as an uninterrupted analysis with the same settings."""
    from bnjax import analyse, cli

    d = tmp_path / "cut"
    args = ["analyse", str(run), "--out", str(d), "--rows", "0,1,2", "--history", "1", "--derrida-samples", "100",
            "--attractor-starts", "20", "--max-steps", "1000", "--batch", "1", "--no-progress"]
    real, calls = analyse.measure_batch, []

    def interrupted(*a, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **kw)

    one_device(monkeypatch)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}  # main() installs its own
    try:
        monkeypatch.setattr(analyse, "measure_batch", interrupted)
        assert cli.main(args) == 130
        err = capsys.readouterr().err
        assert "the rows done so far are kept; the same command continues" in err
        assert sorted(json.loads((d / "progress.json").read_text())["rows"]) == ["0"]
        assert not (d / "analysis.csv").exists()
        monkeypatch.setattr(analyse, "measure_batch", real)
        assert cli.main(args) == 0
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)
    whole = tmp_path / "whole"
    analyse.analyse_run(run, whole, **{**KW, "rows": "0,1,2", "batch": 1})
    assert (d / "analysis.csv").read_text() == (whole / "analysis.csv").read_text()


def test_surrogates_add_p_values_and_leave_the_measures(run, analysed, tmp_path):
    """With --surrogates S every measure of WITH_P gets a `_p` column, (1 + #surrogates
    >= value) / (1 + S): a multiple of 1/(S + 1) in [1/(S + 1), 1], NaN only where the
    measure itself was refused. The measures are the same numbers as without surrogates."""
    from bnjax.analyse import WITH_P, analyse_run

    s = 3
    analyse_run(run, tmp_path / "s", **{**KW, "surrogates": s})
    with_p, plain = _table(tmp_path / "s" / "analysis.csv"), _table(analysed[0] / "analysis.csv")
    assert len(with_p) == len(plain) == 4
    for a, b in zip(with_p, plain):
        assert {k: v for k, v in a.items() if not k.endswith("_p")} == b
        for name in WITH_P:
            p = float(a[f"{name}_p"])
            if math.isnan(float(a[name])):
                assert math.isnan(p), name
            else:
                assert 1 / (s + 1) <= p <= 1 and (p * (s + 1)) == pytest.approx(round(p * (s + 1)), abs=1e-5), (name, p)
        assert not any(k.endswith("_p") for k in b)
