"""`bnjax export` and `bnjax import-log` on a run directory, as a user runs them: the
exported controller, run in a real Lua interpreter on the readings of bnjax's rollout
from the exported start (a stand-in for ARGoS), writes a log that import-log accepts."""

import dataclasses
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from bnjax.rundir import RunDirError
from cli_helpers import bnjax, check_export_script

pytest.importorskip("lupa")

CONFIG = """
[experiment]
name = "export-test"
preset = "paper"
seed = 5
replicas = 3

[arena]
cylinders = [[0.9, 0.9, 0.15]]

[network]
n = 30
bias = 0.79

[sensing]
noise = 0.02

[protocol]
trials = 4
ticks = 300

[run]
chunk_epochs = 2
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exp")
    c = tmp / "c.toml"
    c.write_text(CONFIG)
    r = bnjax("run", str(c), "--out", str(tmp / "run"), "--no-progress")
    assert r.returncode == 0, r.stderr
    return tmp / "run"


def test_export_then_import_log_round_trip(run, tmp_path):
    from test_export import LuaRobot

    from bnjax import export

    r = bnjax("export", str(run), "--replica", "best:30,0.79,direct", "--out", str(tmp_path / "x"), "--noise", "0")
    assert r.returncode == 0, r.stderr
    d = next((tmp_path / "x").iterdir())
    info = json.loads((d / "export.json").read_text())
    root = ET.parse(d / "experiment.argos").getroot()
    assert root.find("framework/experiment").get("ticks_per_second") == "10"
    assert root.find("framework/experiment").get("length") == "120"  # 4 trials x 300 ticks / 10
    cyl = root.findall("arena/cylinder")
    assert len(cyl) == 1 and float(cyl[0].get("radius")) == pytest.approx(0.15)
    assert len(root.findall("arena/box")) == 5  # four walls and the central box
    assert "argos3 -c experiment.argos" in (d / "README.md").read_text()
    # the export holds the robot itself: the same params as the run's, leaf for leaf, so
    # import-log no longer needs the run directory (pointed elsewhere below)
    import jax

    from bnjax import rundir

    exp, hist, _ = rundir.load(run)
    p_run = rundir.replay_start(run, exp, hist, info["row"], "best")[0]
    p_exp = export.load_robot(d / "robot.npz")
    assert jax.tree.structure(p_run) == jax.tree.structure(p_exp)
    # exported with --noise 0: robot.npz holds the exported level, everything else the run's
    assert float(p_run.noise) > 0 and np.asarray(p_exp.noise).dtype == np.float32 and float(p_exp.noise) == 0.0
    p_exp = dataclasses.replace(p_exp, noise=p_run.noise)
    for a, b in zip(jax.tree.leaves(p_run), jax.tree.leaves(p_exp)):
        assert np.asarray(a).dtype == np.asarray(b).dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    info["run"] = str(tmp_path / "moved-away")
    (d / "export.json").write_text(json.dumps(info))
    # the stand-in for ARGoS: bnjax's rollout from the exported start drives the Lua controller
    rec, _ = export.comparison_rollout(d, 600)
    rec = type(rec)(*[np.asarray(x) for x in rec])
    src = (d / "bn_controller.lua").read_text().replace('"bn_log.csv"', json.dumps(str(tmp_path / "log.csv")))
    lua = LuaRobot(src, positioning="quaternion")
    lua.init()
    lua.run(rec.readings, poses=np.concatenate([rec.pos, rec.heading[:, None]], axis=1))
    lua.g.destroy()
    r = bnjax("import-log", str(d), "--log", str(tmp_path / "log.csv"))
    assert r.returncode == 0, r.stdout + r.stderr
    assert np.asarray(info["coupling"]).shape == (24,) and len(info["nodes"]) == 30
    # a log that parts from bnjax is reported as such, with its first divergent step
    lines = (tmp_path / "log.csv").read_text().splitlines()
    head = [i for i, line in enumerate(lines) if not line.startswith("#")][0]
    cols = lines[head].split(",")
    row = lines[head + 101].split(",")
    row[cols.index("wl")] = str(1 - int(row[cols.index("wl")]))
    lines[head + 101] = ",".join(row)
    (tmp_path / "bad.csv").write_text("\n".join(lines) + "\n")
    r = bnjax("import-log", str(d), "--log", str(tmp_path / "bad.csv"))
    assert r.returncode == 1 and "101" in r.stdout


def test_export_bad_input(run, tmp_path):
    r = bnjax("export", str(run), "--replica", "99", "--out", str(tmp_path / "y"))
    assert r.returncode == 2 and "the run has rows 0..2" in r.stderr
    r = bnjax("export", str(run), "--replica", "best:100,0.79,direct", "--out", str(tmp_path / "y"))
    assert r.returncode == 2 and "no such cell" in r.stderr
    import shutil

    partial = tmp_path / "partial"
    shutil.copytree(run, partial)
    meta = json.loads((partial / "metadata.json").read_text())
    meta["status"] = "running"
    (partial / "metadata.json").write_text(json.dumps(meta))
    r = bnjax("export", str(partial), "--replica", "0", "--out", str(tmp_path / "y"))
    assert r.returncode == 2 and "the run is not finished" in r.stderr


def test_export_run_takes_rows_of_the_run_only_and_each_once(run, tmp_path):
    """The Python API refuses what the CLI's row parser cannot give: a negative row
    (numpy would have read it from the end and written row-1 with the last row's robot),
    one past the end, a bool, a float, no row at all; a row given twice is exported once,
    in the order given."""
    from bnjax import export

    for rows, shown in (([-1], "-1"), ([3], "3"), ([True], "True"), ([0.0], "0.0"), ([], "'(none)'")):
        with pytest.raises(ValueError, match=rf"^row {re.escape(shown)}: the run has rows 0\.\.2 \(one per replica"):
            export.export_run(run, rows, tmp_path / "x")
    assert not (tmp_path / "x").exists()
    assert export.export_run(run, [2, 0, 2], tmp_path / "y") == [tmp_path / "y" / "row2", tmp_path / "y" / "row0"]
    r = bnjax("export", str(run), "--replica", "2,0-2,2", "--out", str(tmp_path / "z"))
    assert r.returncode == 0 and [line.split(":")[0] for line in r.stdout.splitlines()] == \
        [f"wrote {tmp_path / 'z' / f'row{i}'}" for i in (2, 0, 1)]


def test_export_adapt_mode_from_the_cli(run, tmp_path):
    """--mode adapt writes a controller that continues adapting with the run's protocol
    (paper preset: distinct_uncoupled perturbation, q in 1..6, strict acceptance, no
    retest), starting from the best coupling and its fitness."""
    r = bnjax("export", str(run), "--replica", "0", "--out", str(tmp_path / "a"), "--mode", "adapt")
    assert r.returncode == 0, r.stderr
    d = tmp_path / "a" / "row0"
    lua = (d / "bn_controller.lua").read_text()
    info = json.loads((d / "export.json").read_text())
    assert info["mode"] == "adapt"
    for text in ('perturbation = "distinct_uncoupled"', "q_min = 1,", "q_max = 6,", "trial_ticks = 300,",
                 'acceptance = "greater"', "retest = false"):
        assert text in lua, text


def test_a_refused_row_writes_no_row(run, tmp_path, monkeypatch):
    """export_run makes every row's files before it writes any: when the second of two
    rows is refused, the first is not left behind either."""
    from bnjax import export

    real, calls = export.argos_experiment, []

    def refuse_the_second(*args, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise ValueError("row refused by the test")
        return real(*args, **kw)

    monkeypatch.setattr(export, "argos_experiment", refuse_the_second)
    with pytest.raises(ValueError, match="row refused by the test"):
        export.export_run(run, [0, 1], tmp_path / "x")
    assert len(calls) == 2 and not (tmp_path / "x").exists()


def test_export_never_overwrites_another_export_or_a_users_files(run, tmp_path):
    """The same export again is allowed (same bytes, and an ARGoS log already there is
    kept); a directory that holds another export (another trial, mode or noise) or files
    that are not an export's is refused, naming what differs, and nothing in it changes."""
    from bnjax import export

    out = tmp_path / "x"
    d = export.export_run(run, [0], out)[0]
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    (d / export.LOG_FILE).write_text("an ARGoS log\n")
    assert export.export_run(run, [0], out) == [d]
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.name != export.LOG_FILE} == before
    assert (d / export.LOG_FILE).read_text() == "an ARGoS log\n"
    # the same robot from the run moved elsewhere, with the run's noise given as 0.02 (float32-equal to
    # the default, float(float32(0.02))), over an export from before "physics" was recorded: allowed
    import shutil

    shutil.copytree(run, tmp_path / "moved", ignore=shutil.ignore_patterns(".lock"))
    info = json.loads((d / export.EXPORT_INFO).read_text())
    (d / export.EXPORT_INFO).write_text(json.dumps({k: v for k, v in info.items() if k != "physics"}))
    assert export.export_run(tmp_path / "moved", [0], out, noise=0.02) == [d]
    assert json.loads((d / export.EXPORT_INFO).read_text())["run"] == str(tmp_path / "moved")
    assert (d / export.LOG_FILE).read_text() == "an ARGoS log\n"
    export.export_run(run, [0], out)
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.name != export.LOG_FILE} == before
    with pytest.raises(RunDirError, match=rf"^{d} holds another export \(trial = 'best' there, 'last' now\); "
                                          r"export into another --out$"):
        export.export_run(run, [0], out, trial="last")
    with pytest.raises(RunDirError, match=r"holds another export \(mode = 'fixed' there, 'adapt' now, noise = "
                                          r"0\.0199.* there, 0\.0 now\)"):
        export.export_run(run, [0], out, mode="adapt", noise=0.0)
    (d / "notes.txt").write_text("mine")
    with pytest.raises(RunDirError, match=rf"^{d} holds other files \(notes.txt\); export into another --out$"):
        export.export_run(run, [0], out)
    (d / "notes.txt").unlink()
    (d / export.EXPORT_INFO).unlink()
    with pytest.raises(RunDirError, match="holds an incomplete export \\(no readable export.json\\); delete it, or "):
        export.export_run(run, [0], out)
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.name != export.LOG_FILE} == {
        k: v for k, v in before.items() if k != export.EXPORT_INFO}
    # rows are checked before any is written: row 1 is not written when row 0 is refused
    with pytest.raises(RunDirError):
        export.export_run(run, [1, 0], out)
    assert not (out / "row1").exists()


def test_import_log_names_a_missing_export_or_log(run, tmp_path):
    """import-log before ARGoS has run, on the export's parent directory, on a missing
    path and with a missing --log: each is named with what to do, before any rollout."""
    from bnjax import export

    d = export.export_run(run, [2], tmp_path / "x")[0]
    with pytest.raises(ValueError, match=rf"^{d}/bn_log.csv does not exist: run the export in ARGoS first "
                                         rf"\(cd {d} && argos3 -c experiment.argos writes it\), or give the log "
                                         r"with --log$"):
        export.import_log(d)
    with pytest.raises(ValueError, match=rf"^{tmp_path}/x is not a bnjax export directory \(no export.json\); it "
                                         r"holds the exports row2: give one of them$"):
        export.import_log(tmp_path / "x")
    with pytest.raises(ValueError, match=r"no export.json\); give a row directory that `bnjax export` wrote"):
        export.import_log(tmp_path / "missing")
    with pytest.raises(ValueError, match=rf"^--log {tmp_path}/no.csv: no such file$"):
        export.import_log(d, tmp_path / "no.csv")
    with pytest.raises(ValueError, match=rf"^--log {tmp_path} is a directory: an export of one robot compares one "
                                         r"log; give its file \(ARGoS writes bn_log.csv in the export directory\)$"):
        export.import_log(d, tmp_path)
    r = bnjax("import-log", str(d))
    assert r.returncode == 2 and "bn_log.csv does not exist: run the export in ARGoS first" in r.stderr
    # a damaged robot.npz or export.json is named (the log is read first: a one-step log)
    header = ("step,x,y,heading,wl,wr,f,cl,cr,event,trial,trial_fitness,best_fitness,q,coupling,"
              + ",".join(f"r{i}" for i in range(24)) + "," + ",".join(f"b{i}" for i in range(24)))
    (d / export.LOG_FILE).write_text(f"# bnjax-argos-log {export.LOG_VERSION}\n# mode=fixed n=30 trial_ticks=300 "
                                     f"threshold=0.1 saturation=1 speed_cm_s=5\n{header}\n"
                                     + ",".join(["1"] * 9 + [""] * 6 + ["0"] * 48) + "\n")
    (d / export.ROBOT_FILE).write_text("x")
    with pytest.raises(ValueError, match=rf"^{d}/robot.npz is damaged \(not an .npz archive\); export the row "
                                         r"again \(the same command writes it anew\)$"):
        export.import_log(d)
    np.savez(d / export.ROBOT_FILE, inputs=np.zeros(3))
    with pytest.raises(ValueError, match=r"robot.npz is not a robot written by save_robot \(no tables, outputs, "):
        export.import_log(d)
    (d / export.EXPORT_INFO).write_text("{")
    with pytest.raises(ValueError, match=rf"^{d}/export.json is damaged \(Expecting.*\); delete the directory and "
                                         r"export the row again, or export into another --out$"):
        export.import_log(d)
    (d / export.EXPORT_INFO).write_text('{"row": 2}')
    with pytest.raises(ValueError, match=r"export.json is not an export's record \(no run, trial, n, pose, nodes, "
                                         r"noise\); delete the directory"):
        export.import_log(d)


def test_a_robot_that_cannot_move_is_refused_naming_the_field(tmp_path):
    from bnjax import export

    from cli_helpers import finished_run

    finished_run({"experiment": {"name": "still", "preset": "paper", "replicas": 1}, "robot": {"wheel_speed": 0.0},
                  "network": {"n": 30, "bias": 0.5}, "protocol": {"trials": 1, "ticks": 5}}, tmp_path / "run")
    with pytest.raises(ValueError, match=r"^row 0: robot.wheel_speed = 0.0: a robot whose wheels do not turn cannot "
                                         r"be exported"):
        export.export_run(tmp_path / "run", [0], tmp_path / "x")
    assert not (tmp_path / "x").exists()


STORED_ADAPT = Path(__file__).resolve().parents[1] / "results" / "export" / "best_adapt" / "row372"


def test_import_log_replays_an_adapting_life_with_the_couplings_it_chose(tmp_path):
    """The stored `--mode adapt` export (authors protocol, 1200-tick trials), run for three
    trials in closed loop by the stand-in for ARGoS: import-log replays bnjax trial by trial
    with the couplings the log names and agrees on every tick, and the trial ends follow the
    protocol. A replay that kept the exported coupling (what import-log did before) parts
    from the log in the second trial, once the controller has moved sensors."""
    from bnjax import export

    info = check_export_script().stand_in(STORED_ADAPT, 3600, tmp_path)
    assert info["mode"] == "adapt"
    log_path = tmp_path / export.LOG_FILE
    log = export.read_log(log_path)
    assert log["event"].tolist() == ["reject", "reject", "reject"] and (log["q"] > 0).all()
    cmp = export.import_log(STORED_ADAPT, log_path)
    assert cmp.ok and cmp.ticks_compared == 3600 and cmp.decisions.trials_checked == 3, cmp.summary()
    assert cmp.summary().endswith("Trial ends: 3 decisions follow the controller's protocol (0 accepted).")
    fixed, _ = export.comparison_rollout(STORED_ADAPT, 3601)
    old = export.compare(log, fixed)
    assert not old.ok and 1200 <= old.first_divergent_tick < 3600, old.summary()
    # a decision that breaks the protocol: named by the command, exit code 1
    lines = log_path.read_text().splitlines()
    head = [i for i, line in enumerate(lines) if not line.startswith("#")][0]
    cols = lines[head].split(",")
    row = lines[head + 2400].split(",")
    assert row[cols.index("event")] == "reject"
    row[cols.index("event")] = "accept"
    lines[head + 2400] = ",".join(row)
    (tmp_path / "bad.csv").write_text("\n".join(lines) + "\n")
    r = bnjax("import-log", str(STORED_ADAPT), "--log", str(tmp_path / "bad.csv"))
    assert r.returncode == 1, r.stdout + r.stderr
    assert "identical sensor and wheel bits" in r.stdout
    assert "Trial ends: trial 1 breaks the controller's protocol: logged 'accept', but its fitness" in r.stdout
    # a fixed-mode log given for the adapt export is named
    fixed_log = tmp_path / "fixed.csv"
    fixed_log.write_text(log_path.read_text().replace("# mode=adapt ", "# mode=fixed ", 1))
    with pytest.raises(ValueError, match=r"fixed.csv: a mode 'fixed' log, and this export is mode 'adapt'"):
        export.import_log(STORED_ADAPT, fixed_log)


def test_export_random_source_and_argos_seed_from_the_cli(run, tmp_path):
    """--random argos writes a controller that draws from robot.random, --argos-seed the
    experiment's random_seed; both are recorded, a re-export that changes them is refused,
    and --random argos without --mode adapt is bad input named before any work."""
    from bnjax import export

    out = tmp_path / "a"
    r = bnjax("export", str(run), "--replica", "0", "--out", str(out), "--mode", "adapt", "--random", "argos",
              "--argos-seed", "7")
    assert r.returncode == 0, r.stderr
    d = out / "row0"
    src = (d / export.CONTROLLER_FILE).read_text()
    assert export.controller_settings(src)["random"] == "argos" and "robot.random.uniform_int(lo, hi + 1)" in src
    exp = ET.parse(d / export.EXPERIMENT_FILE).getroot().find("framework/experiment")
    assert exp.get("random_seed") == "7"
    info = json.loads((d / export.EXPORT_INFO).read_text())
    assert (info["random"], info["argos_seed"]) == ("argos", 7)
    readme = (d / export.README_FILE).read_text()
    assert "ARGoS's `robot.random`" in readme and "`random_seed` is 7" in readme
    with pytest.raises(RunDirError, match=r"holds another export \(random = 'argos' there, 'math' now\)"):
        export.export_run(run, [0], out, mode="adapt", argos_seed=7)
    r = bnjax("export", str(run), "--replica", "0", "--out", str(tmp_path / "b"), "--random", "argos")
    assert r.returncode == 2 and "random = 'argos': only mode 'adapt' draws random numbers" in r.stderr
    assert not (tmp_path / "b").exists()
    r = bnjax("export", str(run), "--replica", "0", "--out", str(tmp_path / "b"), "--argos-seed", "-1")
    assert r.returncode == 2 and "argos_seed = -1: ARGoS's random_seed must be an integer in [1, 2^32)" in r.stderr
    # 0 would be written as random_seed="0", which ARGoS reads as no seed (the clock's)
    r = bnjax("export", str(run), "--replica", "0", "--out", str(tmp_path / "b"), "--argos-seed", "0")
    assert r.returncode == 2 and r.stderr.strip().endswith(
        "argos_seed = 0: ARGoS's random_seed must be an integer in [1, 2^32) (ARGoS takes random_seed 0 to mean: "
        "seed from the clock)")
    assert not (tmp_path / "b").exists()
    plain = export.export_run(run, [0], tmp_path / "c", mode="adapt")[0]
    assert "Lua's `math.random`, as the authors' controller does" in (plain / export.README_FILE).read_text()


FUNCTIONS_CONFIG = """
[experiment]
name = "functions-export"
preset = "authors"
seed = 3
replicas = 3

[network]
n = 100
bias = 0.79

[mechanism]
name = "functions"

[protocol]
trials = 3
ticks = 400
"""


def test_a_run_that_flips_truth_tables_exports_and_replays_in_closed_loop(tmp_path):
    """A `mechanism.name = "functions"` run (the authors' table flips) exports with --mode
    adapt: its controller flips truth-table entries and logs the tables at each trial end.
    Run in closed loop by the stand-in for ARGoS, import-log replays bnjax with the tables
    and couplings the log names and agrees tick for tick, and the trial ends follow the
    protocol; a replay that kept the exported tables parts from the log (at tick 800 here:
    with the stand-in's draws of seed 2, trial 2 is the first whose flips change the
    robot's course), and a table entry changed in the log is found."""
    from bnjax import export

    c = tmp_path / "f.toml"
    c.write_text(FUNCTIONS_CONFIG)
    r = bnjax("run", str(c), "--out", str(tmp_path / "run"), "--no-progress")
    assert r.returncode == 0, r.stderr
    r = bnjax("export", str(tmp_path / "run"), "--replica", "2", "--out", str(tmp_path / "x"), "--mode", "adapt",
              "--noise", "0")
    assert r.returncode == 0, r.stderr
    d = tmp_path / "x" / "row2"
    st = export.controller_settings((d / export.CONTROLLER_FILE).read_text())
    assert (st["mechanism"], st["q_min"], st["q_max"], st["retest"]) == ("functions", 1, 6, True)
    logs = tmp_path / "logs"
    logs.mkdir()
    check_export_script().stand_in(d, 1600, logs, seed=2)
    log = export.read_log(logs / export.LOG_FILE)
    assert log["tables"].shape == (4, 800) and (log["q"][1:] > 0).all()
    cmp = export.import_log(d, logs / export.LOG_FILE)
    assert cmp.ok and cmp.ticks_compared == 1600 and cmp.decisions.trials_checked == 4, cmp.summary()
    rp = export.ExportReplay.of(d)
    couplings = export.log_couplings(log, np.asarray(rp.params.coupling), 1601, n=100, trial_ticks=400)
    stale = [rp.run(min(400, 1601 - t), couplings[t // 400])[0] for t in range(0, 1601, 400)]
    old = export.compare(log, stale)
    assert not old.ok and old.first_divergent_tick == 800, old.summary()
    lines = (logs / export.LOG_FILE).read_text().splitlines()
    head = [i for i, line in enumerate(lines) if not line.startswith("#")][0]
    col = lines[head].split(",").index("tables")
    row = lines[head + 400].split(",")
    row[col] = ("1" if row[col][0] == "0" else "0") + row[col][1:]
    lines[head + 400] = ",".join(row)
    (tmp_path / "bad.csv").write_text("\n".join(lines) + "\n")
    bad = export.import_log(d, tmp_path / "bad.csv")
    assert log["event"][0] == "accept"  # with retest: the same tables go on, and one changed entry breaks that
    assert not bad.ok and bad.decisions.first_bad_trial == 0
    assert "an accept with retest goes on with the same tables and q = 0; logged q = 0 and 1 entries changed" in \
        bad.summary()


def test_a_run_that_moves_its_outputs_exports_and_replays_in_closed_loop(tmp_path):
    """The same for `mechanism.name = "outputs"`: the controller moves one or both output
    nodes and logs them at each trial end; import-log replays with the logged outputs and
    agrees tick for tick, a replay that kept the exported outputs parts from the log, and
    an output moved onto a sensor-fed node is named where exclude_coupled forbids it."""
    from bnjax import export

    c = tmp_path / "o.toml"
    c.write_text(FUNCTIONS_CONFIG.replace('name = "functions"', 'name = "outputs"'))
    r = bnjax("run", str(c), "--out", str(tmp_path / "run"), "--no-progress")
    assert r.returncode == 0, r.stderr
    d, = export.export_run(tmp_path / "run", [0], tmp_path / "x", mode="adapt", noise=0.0)
    st = export.controller_settings((d / export.CONTROLLER_FILE).read_text())
    assert (st["mechanism"], st["exclude_coupled"]) == ("outputs", False)  # the authors preset's exclude_outputs
    logs = tmp_path / "logs"
    logs.mkdir()
    check_export_script().stand_in(d, 1600, logs)
    log = export.read_log(logs / export.LOG_FILE)
    assert log["outputs"].tolist() == [[99, 98], [99, 78], [32, 76], [32, 76]] and log["q"].tolist() == [0, 1, 2, 0]
    cmp = export.import_log(d, logs / export.LOG_FILE)
    assert cmp.ok and cmp.ticks_compared == 1600 and cmp.decisions.accepted == 2, cmp.summary()
    rp = export.ExportReplay.of(d)
    couplings = export.log_couplings(log, np.asarray(rp.params.coupling), 1601, n=100, trial_ticks=400)
    stale = export.compare(log, [rp.run(400, c)[0] for c in couplings])
    assert not stale.ok and stale.first_divergent_tick == 800, stale.summary()
    coupled = int(st["coupling"][0])
    bad = dict(log, outputs=np.array([[99, 98], [99, coupled], [32, 76], [32, 76]]))
    assert export.check_decisions(bad, dict(st, outputs=np.array([99, 98]))).ok
    got = export.check_decisions(bad, dict(st, outputs=np.array([99, 98]), exclude_coupled=True))
    assert got.first_bad_trial == 1 and "an output moved onto a sensor-fed node (exclude_coupled)" in got.reason


@pytest.mark.parametrize("mechanism, preset, bias, replica, parts_at", [("structure", "paper", 0.5, 0, 407),
                                                                       ("inputs_outputs", "authors", 0.79, 2, 809)])
def test_a_run_that_rewires_links_or_moves_outputs_with_its_sensors_exports_and_replays(mechanism, preset, bias,
                                                                                      replica, parts_at, tmp_path):
    """The same for `mechanism.name = "structure"` (the controller moves input links of the
    network and logs every node's links at each trial end) and "inputs_outputs" (sensors,
    and with probability p_outputs the outputs first; both logged): import-log replays
    with what the log names and agrees tick for tick, with every trial end following the
    protocol; a replay that kept the exported links (outputs) parts from the log (at
    `parts_at`: the first tick whose course the stand-in's draws of seed 0 change; many
    lives here stall against a wall after the first trial, where no move changes them),
    and a tampered trial end is named."""
    from bnjax import export

    c = tmp_path / "m.toml"
    c.write_text(FUNCTIONS_CONFIG.replace('name = "functions"', f'name = "{mechanism}"\np_outputs = 0.7')
                 .replace('preset = "authors"', f'preset = "{preset}"').replace("bias = 0.79", f"bias = {bias}"))
    r = bnjax("run", str(c), "--out", str(tmp_path / "run"), "--no-progress")
    assert r.returncode == 0, r.stderr
    r = bnjax("export", str(tmp_path / "run"), "--replica", str(replica), "--out", str(tmp_path / "x"), "--mode",
              "adapt", "--noise", "0")
    assert r.returncode == 0, r.stderr
    d = tmp_path / "x" / f"row{replica}"
    st = export.controller_settings((d / export.CONTROLLER_FILE).read_text())
    assert st["mechanism"] == mechanism
    assert (st["self_loops"] is False) if mechanism == "structure" else (st["p_outputs"] == float(np.float32(0.7)))
    assert f"adapting online as in bnjax (mechanism `{mechanism}`)" in (d / export.README_FILE).read_text()
    logs = tmp_path / "logs"
    logs.mkdir()
    check_export_script().stand_in(d, 2000, logs)
    log = export.read_log(logs / export.LOG_FILE)
    cmp = export.import_log(d, logs / export.LOG_FILE)
    assert cmp.ok and cmp.ticks_compared == 2000 and cmp.decisions.trials_checked == 5, cmp.summary()
    rp = export.ExportReplay.of(d)
    couplings = export.log_couplings(log, np.asarray(rp.params.coupling), 2001, n=100, trial_ticks=400)
    stale = export.compare(log, [rp.run(400, c)[0] for c in couplings])  # the exported links / outputs throughout
    assert not stale.ok and stale.first_divergent_tick == parts_at, stale.summary()
    part = "inputs" if mechanism == "structure" else "outputs"
    j = int(np.flatnonzero((log["q"] > 0) & (log["event"] == "reject"))[0])
    bad = dict(log, q=np.where(np.arange(len(log["q"])) == j, 7 if mechanism == "structure" else 9, log["q"]))
    got = export.check_decisions(bad, dict(st, **{part: np.asarray(getattr(rp.params.network, part))}))
    assert got.first_bad_trial == j and "outside q_min..q_max = 1..6" in got.reason, got


def test_an_annealing_run_exports_and_goes_on_from_the_run_s_epoch(tmp_path):
    """`protocol.acceptance = "anneal"` exports with --mode adapt: the controller holds the
    cell's temperature T0 (as bnjax's float32), the schedule, and epoch0 = the run's
    decided trials, so its schedule goes on where the run's stopped, as its best so far
    does; in closed loop import-log agrees tick for tick and every trial end follows the
    annealing rule (named where a worse trial is accepted at T = 0)."""
    from bnjax import export

    c = tmp_path / "a.toml"
    c.write_text(FUNCTIONS_CONFIG.replace('name = "functions"', 'name = "inputs"').replace(
        "ticks = 400", 'ticks = 400\nacceptance = "anneal"\ntemperature = 0.3\nschedule = "cosine"\n'
                       "schedule_steps = 6\nschedule_rate = 0.2").replace("bias = 0.79", "bias = 0.6"))
    r = bnjax("run", str(c), "--out", str(tmp_path / "run"), "--no-progress")
    assert r.returncode == 0, r.stderr
    d, = export.export_run(tmp_path / "run", [1], tmp_path / "x", mode="adapt", noise=0.0)
    st = export.controller_settings((d / export.CONTROLLER_FILE).read_text())
    assert (st["acceptance"], st["schedule"], st["schedule_steps"], st["epoch0"]) == ("anneal", "cosine", 6, 3)
    assert st["temperature"] == float(np.float32(0.3)) and st["schedule_rate"] == float(np.float32(0.2))
    logs = tmp_path / "logs"
    logs.mkdir()
    check_export_script().stand_in(d, 2400, logs)
    cmp = export.import_log(d, logs / export.LOG_FILE)
    assert cmp.ok and cmp.ticks_compared == 2400 and cmp.decisions.trials_checked == 6, cmp.summary()
    log = export.read_log(logs / export.LOG_FILE)
    before = np.concatenate([[st["best_fitness"]], log["best_fitness"][:-1]])
    worse = log["trial_fitness"] < before
    taken = np.flatnonzero(worse & (log["event"] == "accept"))
    assert taken.size and (worse & (log["event"] == "reject")).any(), "worse trials both accepted and rejected"
    cold = export.check_decisions(log, dict(st, temperature=0.0))
    assert cold.first_bad_trial == taken[0] and "annealing at T = 0.0 accepts with probability 0" in cold.reason


def test_rows_of_a_cell_with_fewer_trials_export_their_own_last_trial(tmp_path):
    """`protocol.trials = [1, 3]`: the run's epochs_done is 3, but a row of the 1-trial
    cell stopped after its one trial (its history's later columns are NaN). Its export
    starts from its own best (not NaN), a "last" export is its own trial 1, and an
    annealing controller goes on from its own epoch (epoch0 = 1); the 3-trial row from 3.
    (config_fuzz seed 27 found the export refusing such a row: "best_fitness = nan".)"""
    from bnjax import export, robot, rundir

    c = tmp_path / "t.toml"
    c.write_text('[experiment]\nname = "short"\npreset = "paper"\nseed = 2\nreplicas = 1\n[network]\nn = 30\n'
                 '[protocol]\ntrials = [1, 3]\nticks = 20\nacceptance = "anneal"\ntemperature = 0.5\n'
                 'schedule = "linear"\nschedule_steps = 4\n')
    r = bnjax("run", str(c), "--out", str(tmp_path / "run"), "--no-progress")
    assert r.returncode == 0, r.stderr
    exp, hist, _ = rundir.load(tmp_path / "run")
    assert int(hist["epochs_done"]) == 3 and rundir.trials_done(hist).tolist() == hist["trials"].tolist()
    short, long_ = (int(np.flatnonzero(hist["trials"] == t)[0]) for t in (1, 3))
    assert np.isnan(hist["best_fitness"][short, 1:]).all()
    for row, own in ((short, 1), (long_, 3)):
        params, start, ticks, epoch = rundir.replay_start(tmp_path / "run", exp, hist, row, "last")
        assert epoch == own - 1
        f = robot.rollout(params, start, ticks)[1]
        assert float(f) == float(hist["fitness"][row, epoch])
        d, = export.export_run(tmp_path / "run", [row], tmp_path / f"adapt{row}", mode="adapt", noise=0.0)
        st = export.controller_settings((d / export.CONTROLLER_FILE).read_text())
        assert st["epoch0"] == own and st["best_fitness"] == float(hist["best_fitness"][row, own - 1])
        d, = export.export_run(tmp_path / "run", [row], tmp_path / f"last{row}", trial="last")
        info = json.loads((d / export.EXPORT_INFO).read_text())
        assert info["trial_index"] == own - 1 and info["fitness_in_bnjax"] == float(hist["fitness"][row, own - 1])
