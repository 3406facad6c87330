"""Several robots in one arena, as an experiment: `robot.count` swept through the grid and
the CLI (kill -9 and resume), per-robot results, replays of an arena's best trial, the
report, shared networks, and bad input. The kernels against the float64 oracle are in
test_swarm.py; with `--dist loadfile` the two files can run on different workers."""

import math

import jax
import numpy as np
import pytest

from bnjax import config as cfg
from bnjax import grid, robot, rundir, swarm
from bnjax import network as bn
from bnjax.constants import FOOTBOT

from cli_helpers import bnjax, check_export_script, kill_during, run_arrays


SWARM = """
[experiment]
name = "swarm"
preset = "paper"
seed = 3
replicas = 2

[network]
n = 40
bias = 0.5

[robot]
physics = "dynamics2d"
count = [1, 3]
network = "{network}"

[arena]
start_pose = "random"

[protocol]
trials = 8
ticks = 60

[run]
chunk_epochs = 1
"""


@pytest.fixture(scope="module")
def swarm_run(tmp_path_factory):
    """The swept count = [1, 3] grid through `bnjax run`, uninterrupted."""
    tmp = tmp_path_factory.mktemp("swarm")
    c = tmp / "swarm.toml"
    c.write_text(SWARM.format(network="own"))
    r = bnjax("run", str(c), "--out", str(tmp / "full"), "--no-progress")
    assert r.returncode == 0, r.stderr
    return tmp, c


def test_several_robots_run_with_per_robot_results(swarm_run):
    tmp, _ = swarm_run
    exp, hist, meta = rundir.load(tmp / "full")
    assert meta["robot_steps_total"] == 2 * 8 * 60 * (1 + 3)
    assert list(hist["robot.count"]) == [1, 1] + [3] * 6 and list(hist["robot"]) == [0, 0] + [0, 1, 2] * 2
    assert list(hist["replica"]) == [0, 1] + [0, 0, 0, 1, 1, 1]
    assert (hist["contacts"][:2] == -1).all() and (hist["contacts"][2:] >= 0).all()
    assert np.isfinite(hist["clearance"][2:]).all()
    header = (tmp / "full" / "results.csv").read_text().splitlines()[0].split(",")
    assert header[4:6] == ["replica", "robot"] and header[-2:] == ["contacts_last10", "clearance_last10"]
    # each robot adapts on its own: the robots of an arena do not share accept decisions
    acc = hist["accepted"][2:5]
    assert not (acc == acc[0]).all()


def test_results_csv_gives_each_robot_its_arena_s_measures_over_the_last_10_trials(tmp_path):
    """results.csv of an 11-trial table of count = [1, 2] (one-robot row, then an arena's
    two robots), full and partial: a robot's row gives its arena's mean contacts and
    clearance over the last 10 of its trials done; a one-robot row leaves both blank."""
    import csv

    exp = cfg.from_dict({"experiment": {"preset": "paper", "replicas": 1}, "network": {"n": 40},
                         "robot": {"physics": "dynamics2d", "count": [1, 2]}, "protocol": {"trials": 11, "ticks": 2},
                         "arena": {"starts": [[-1.0, 1.0, 0], [1.0, -1.0, 90]]}})
    rng = np.random.default_rng(0)
    arena = np.arange(11)[None] * 3 + np.arange(1, 3)[:, None]
    table = {"n": np.full(3, 40), "bias": np.full(3, 0.5), "encoding": np.array(["direct"] * 3), "replica": np.zeros(3, int),
             "cell": np.array([0, 1, 1]), "trials": np.full(3, 11), "robot.count": np.array([1, 2, 2]),
             "robot": np.array([0, 0, 1]), "fitness": rng.random((3, 11), np.float32),
             "accepted": rng.random((3, 11)) < 0.5, "q": np.ones((3, 11), np.int32),
             "best_fitness": rng.random((3, 11), np.float32), "program": np.array([0, 1, 1]),
             "contacts": np.concatenate([np.full((1, 11), -1), arena]).astype(np.int32),
             "clearance": np.concatenate([np.full((1, 11), np.nan), rng.random((2, 11))]).astype(np.float32)}

    class Run:  # what write_results reads of a `grid.GridRun`
        batches = []

        def __init__(self, epoch):
            self.exp, self.epoch = exp, epoch

        def table(self):
            return table

    for epoch in (11, 7):
        out = tmp_path / str(epoch)
        out.mkdir()
        rundir.write_results(out, Run(epoch))
        rows = list(csv.DictReader((out / "results.csv").open()))
        assert [r["robot"] for r in rows] == ["0", "0", "1"] and [r["trials_done"] for r in rows] == [str(epoch)] * 3
        assert rows[0]["contacts_last10"] == rows[0]["clearance_last10"] == ""  # one robot: no arena measures
        done = slice(max(0, epoch - 10), epoch)
        for i in (1, 2):
            assert rows[i]["contacts_last10"] == f"{table['contacts'][i, done].mean():.6g}"
            assert rows[i]["clearance_last10"] == f"{table['clearance'][i, done].mean():.6g}"
        for i in range(3):
            assert rows[i]["mean_fitness_last10"] == f"{table['fitness'][i, done].mean():.6g}"
            assert rows[i]["best_fitness"] == f"{table['best_fitness'][i, epoch - 1]:.6g}"
            assert int(rows[i]["accepted_count"]) == table["accepted"][i, :epoch].sum()
    assert rows[1]["contacts_last10"] == f"{np.mean(np.arange(7) * 3 + 1):.6g}"  # 7 trials done: all 7
    assert f"{np.mean(np.arange(1, 11) * 3 + 1):.6g}" != f"{np.mean(np.arange(2, 11) * 3 + 1):.6g}"  # 10 != 9


def test_one_robot_cells_equal_a_config_without_the_field(swarm_run, tmp_path):
    """count = 1 of the swept grid is the plain one-robot dynamics2d experiment."""
    tmp, _ = swarm_run
    _, hist, _ = rundir.load(tmp / "full")
    plain = cfg.from_dict({"experiment": {"name": "p", "preset": "paper", "seed": 3, "replicas": 2},
                           "network": {"n": 40, "bias": 0.5}, "robot": {"physics": "dynamics2d"},
                           "arena": {"start_pose": "random"}, "protocol": {"trials": 8, "ticks": 60}})
    t = grid.run_grid(plain).table()
    for k in grid.HISTORY_FIELDS:
        np.testing.assert_array_equal(t[k], hist[k][:2], err_msg=k)


def test_killed_run_resumes_bit_for_bit_and_report_draws_it(swarm_run):
    tmp, c = swarm_run
    run = tmp / "killed"
    kill_during(c, run, 3)
    assert not (run / "history.npz").exists()
    r = bnjax("resume", str(run), "--no-progress")
    assert r.returncode == 0, r.stderr
    a, b = run_arrays(tmp / "full", csv=True), run_arrays(run, csv=True)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    r = bnjax("report", str(run), "--out", str(tmp / "report"))
    assert r.returncode == 0, r.stderr
    for name in ("trajectories_n40_count3_direct.png", "life_n40_count3_direct.gif"):
        assert (tmp / "report" / name).stat().st_size > 1000
    stats = (tmp / "report" / "stats.md").read_text()
    assert "| 40 | 3 | direct | 0.5 | 2 |" in stats and "a replica is an arena" in stats  # arenas are the units


def test_replay_of_an_arenas_best_trial_is_exact(swarm_run):
    tmp, _ = swarm_run
    out = tmp / "full"
    exp, hist, _ = rundir.load(out)
    for row in (2, 6):
        params, start, ticks, epoch = rundir.replay_start(out, exp, hist, row, "best")
        assert isinstance(start, swarm.SwarmState) and start.count == 3
        _, f, _, _ = swarm.rollout(params, start, ticks)
        arena = (hist["replica"] == hist["replica"][row]) & (hist["robot.count"] == 3)
        np.testing.assert_array_equal(np.asarray(f), hist["fitness"][arena, epoch])
        assert float(np.mean(np.asarray(f))) == pytest.approx(hist["fitness"][arena].mean(axis=0).max(), rel=1e-6)


def test_shared_network_clones_robot_0(tmp_path):
    exp = cfg.load(_write(tmp_path, SWARM.format(network="shared").replace("count = [1, 3]", "count = 3")))
    g = grid.GridRun(exp)
    inputs = np.asarray(g.batches[0].params.network.inputs)  # [B, M, n, k]
    assert (inputs == inputs[:, :1]).all()
    own = grid.GridRun(cfg.load(_write(tmp_path, SWARM.format(network="own").replace("count = [1, 3]", "count = 3"))))
    o = np.asarray(own.batches[0].params.network.inputs)
    assert not (o == o[:, :1]).all()
    np.testing.assert_array_equal(o[:, 0], inputs[:, 0])  # robot 0's network is the same either way
    # robot r's key is fold_in(replica key, r)
    key = grid.replica_keys(3, 40, [0.5], [0], [1])[0]
    net = bn.random_network(jax.random.split(jax.random.fold_in(key, 2))[0], 40, 0.5)
    np.testing.assert_array_equal(o[1, 2], np.asarray(net.inputs))


def _write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_fingerprints_of_one_robot_configs_are_unchanged():
    for name in ("authors", "paper"):
        exp = cfg.load(f"configs/{name}.toml")
        meta = __import__("json").loads(open(f"results/{name}/metadata.json").read())
        assert exp.fingerprint() in (meta["fingerprint"], meta.get("fingerprint_v0"))


# --------------------------------------------------------------------------- bad input
BASE = {"experiment": {"preset": "paper"}, "robot": {"physics": "dynamics2d"}}


def _err(**tables):
    d = {k: dict(v) for k, v in BASE.items()}
    for t, v in tables.items():
        d.setdefault(t, {}).update(v)
    with pytest.raises(cfg.ConfigError) as e:
        cfg.from_dict(d)
    return str(e.value)


def test_bad_robot_counts_and_poses_are_refused_naming_the_field():
    assert "robot.count = 0: must lie in [1, 256]" in _err(robot={"count": 0})
    msg = _err(robot={"count": 300})
    assert "robot.count = 300" in msg
    msg = _err(robot={"count": 250}, arena={"starts": [[0.0, 0.0, 0.0]] * 250})
    assert "robot.count = 250: at most 249 robots fit" in msg
    msg = _err(robot={"count": 40}, arena={"start_pose": "random"})
    assert "at most 31 robots" in msg and "arena.starts" in msg
    msg = _err(robot={"count": 2, "physics": "rule"})
    assert "robot.count = 2 needs robot.physics = 'dynamics2d'" in msg
    # swept: the rule cell is checked too (it shares the arena of the dynamics2d cell, and
    # validation once checked each arena once, so the run refused it only when built)
    msg = _err(robot={"count": 4, "physics": ["dynamics2d", "rule"]}, arena={"start_pose": "random"})
    assert "robot.count = 4 needs robot.physics = 'dynamics2d', not 'rule'" in msg and "in the cell" in msg
    msg = _err(robot={"count": 3}, arena={"starts": [[-1.0, 1.0, 0], [1.0, 1.0, 0]]})
    assert "needs 3 poses in arena.starts, which lists 2" in msg
    msg = _err(robot={"count": 2}, arena={"starts": [[-1.0, 1.0, 0], [-1.0, 1.1, 90]]})
    assert "arena.starts[0] = [-1.0, 1.0, 0.0] and arena.starts[1] = [-1.0, 1.1, 90.0]: the two robots overlap" in msg
    msg = _err(robot={"count": 2}, arena={"starts": [[-1.0, 1.0, 0], [0.55, 0.0, 0]]})
    assert "arena.starts[1] = [0.55, 0.0, 0.0]: the robot body" in msg and "box 4" in msg
    msg = _err(arena={"starts": [[1.0, 1.0]]})
    assert "arena.starts[0] = [1.0, 1.0]: must be [x, y, heading_degrees]" in msg
    assert "robot.network = 'clones': allowed values are ['own', 'shared']" in _err(robot={"network": "clones"})
    assert "robot.physics = 'box2d': allowed values are ['rule', 'dynamics2d']" in _err(robot={"physics": "box2d"})


def test_listed_starts_exactly_2r_apart_are_refused_and_a_micrometre_more_passes():
    """MODEL.md's clearance: centres *more* than 2R apart. x = 2R from x = 0 differs by 2R
    exactly in float64 (the config's own arithmetic); so does a body exactly R from a wall."""
    two_r = 2 * FOOTBOT.radius
    msg = _err(robot={"count": 2}, arena={"starts": [[0.0, 1.0, 0], [two_r, 1.0, 0]]})
    assert f"centres {two_r:.4f} m apart; they must be more than 2R = {two_r:.4f} m apart" in msg
    d = {k: dict(v) for k, v in BASE.items()}
    d.setdefault("robot", {}).update(count=2)
    d.setdefault("arena", {}).update(starts=[[0.0, 1.0, 0], [two_r + 1e-6, 1.0, 0]])
    assert cfg.from_dict(d).cells()[0]["robot.count"] == 2
    # a body that reaches 1 mm into the central box (half side 0.5 m) is refused, 1 mm clear is not
    near = 0.5 + FOOTBOT.radius
    assert "box 4" in _err(robot={"count": 2}, arena={"starts": [[near - 1e-3, 0.0, 0], [-1.0, 1.0, 0]]})
    d["arena"]["starts"] = [[near + 1e-3, 0.0, 0], [-1.0, 1.0, 0]]
    assert cfg.from_dict(d).cells()[0]["robot.count"] == 2


def test_a_robot_that_finds_no_random_pose_is_refused_naming_it():
    """A 2.4 m box inside the walls leaves a ring 0.25 m wide: 49 robots fit, so two pass
    the 1/8 rule, but a candidate lands in the ring's 6 cm band of free centres only
    about 7% of the time. Robot 1 of replica 17 misses all 64 of its tries; the build
    refuses, naming the robot and replica, and the 17 replicas before it build."""
    d = {"experiment": {"preset": "paper", "replicas": 40}, "protocol": {"trials": 1, "ticks": 1},
         "robot": {"count": 2, "physics": "dynamics2d"},
         "arena": {"layout": "walls", "start_pose": "random", "boxes": [[0.0, 0.0, 2.4, 2.4]]}}
    exp = cfg.from_dict(d)
    assert cfg.robots_that_fit(exp.cells()[0]) == 49
    with pytest.raises(cfg.ConfigError, match=r"^arena.start_pose = 'random': robot 1 of replica 17 \(n = 100, bias = "
                                              r"0.5, robot.count = 2\) found no start pose clear of the obstacles and "
                                              r"of the robots placed before it in 64 tries; use fewer robots \(this "
                                              r"arena fits 49\) or list the poses in arena.starts$"):
        grid.GridRun(exp)
    g = grid.GridRun(exp.replace(replicas=list(range(17))))
    assert g.batches[0].total == 17


def test_listed_poses_run_in_order():
    exp = cfg.from_dict({"experiment": {"preset": "paper", "replicas": 1}, "robot": {"physics": "dynamics2d",
                         "count": 2}, "arena": {"starts": [[-1.0, 1.0, 0], [1.0, -1.0, 90], [0.0, 1.2, 0]]},
                         "protocol": {"trials": 1, "ticks": 5}})
    g = grid.GridRun(exp)
    w = g.batches[0].life.sim.world
    np.testing.assert_allclose(np.asarray(w.pos[0]), [[-1.0, 1.0], [1.0, -1.0]])
    np.testing.assert_allclose(np.asarray(w.angle[0]), [0.0, math.pi / 2], atol=1e-7)


AN = dict(history=1, trials=2, derrida_samples=50, attractor_starts=10, max_steps=200, batch=4, progress=False)


@pytest.fixture(scope="module")
def swarm_analysis(swarm_run):
    """`analyse_run` on every row of the count = [1, 3] run (chunks of 4 rows: one chunk
    holds rows of two arenas, and arena 1's robots straddle two chunks)."""
    from bnjax.analyse import analyse_run

    tmp, _ = swarm_run
    analyse_run(tmp / "full", tmp / "analysis", **AN)
    with open(tmp / "analysis" / "progress.json") as f:
        import json

        return {int(k): v for k, v in json.load(f)["rows"].items()}


def test_analyse_measures_each_robot_of_a_shared_arena_on_its_own_streams(swarm_run, swarm_analysis):
    """Every robot is a row, replayed with its whole arena from the arena's best trial: its
    own stored fitness there bit for bit, the arena's mean the history's best mean; and a
    robot's measures are those of its own network and streams (robot 1 of arena 1, measured
    again from an independent `swarm.rollout` of the arena)."""
    from bnjax import analyse, analysis

    tmp, _ = swarm_run
    out = tmp / "full"
    exp, hist, _ = rundir.load(out)
    rows = swarm_analysis
    assert sorted(rows) == list(range(8))
    for r, row in rows.items():
        e = row["best_trial"] - 1
        assert row["robot"] == hist["robot"][r] and row["replay_exact"]
        assert np.float32(row["replay_fitness"]) == hist["fitness"][r, e]
        arena = np.flatnonzero((hist["replica"] == hist["replica"][r]) & (hist["robot.count"] == hist["robot.count"][r]))
        assert {rows[int(a)]["best_trial"] for a in arena} == {e + 1}  # one best trial per arena
        means = hist["fitness"][arena, :8].astype(np.float64).mean(axis=0)
        assert row["arena_replay_fitness"] == pytest.approx(means.max(), rel=1e-6)
        if len(arena) == 1:
            assert row["arena_replay_fitness"] == row["replay_fitness"]
    # robot 1 of arena 1 (row 6), from scratch
    params, start, ticks, epoch = rundir.replay_start(out, exp, hist, 6, "best")
    st, recs = start, []
    for _ in range(2):
        st, _, _, rec = swarm.rollout(params, st, ticks, record=True)
        recs.append(rec)
    bits = np.concatenate([np.asarray(x.bits[:, 1]) for x in recs])
    wheels = np.concatenate([np.asarray(x.wheels[:, 1]) for x in recs])
    p1 = jax.tree.map(lambda x: x[1], params)
    s1 = jax.tree.map(lambda x: x[1], start.robots)
    rep = analysis.replay(p1, s1, bits)
    np.testing.assert_array_equal(np.asarray(rep.wheels), wheels)
    kw1 = jax.random.split(analyse.row_keys(0, 6)["wheels"], 3)[0]
    want = {"sensitivity_open": analysis.average_sensitivity(p1.network),
            "sensitivity_closed": analysis.closed_loop_sensitivity(p1.network, p1.coupling, rep, "visited"),
            "sensor_alphabet": analysis.observed_alphabet(analyse.sensor_count(bits)),
            "wheel_entropy_rate": analysis.entropy_rate(analysis.pack_bits(wheels), 4, 1, key=kw1,
                                                        estimator="miller-madow").value}
    for name, v in want.items():
        assert rows[6][name] == pytest.approx(float(v), rel=1e-5, abs=1e-6), name
    # the robots of an arena have their own networks: robot 0's open-loop sensitivity is not robot 1's here
    p0 = jax.tree.map(lambda x: x[0], params)
    assert rows[5]["sensitivity_open"] == pytest.approx(float(analysis.average_sensitivity(p0.network)), rel=1e-6)


def test_the_arena_best_of_a_cell_with_fewer_trials_reads_its_own_trials():
    """`protocol.trials = [2, 4]` with 2 robots an arena: the 2-trial arena's history is NaN
    after its trials. Its best mean trial is read from its own 2 (it once came out NaN,
    "not beaten", and analyse refused an arena whose best trial was not its first)."""
    from bnjax import analyse

    exp = cfg.from_dict({"experiment": {"preset": "paper", "replicas": 1}, "protocol": {"trials": [2, 4]},
                         "robot": {"physics": "dynamics2d", "count": 2}, "arena": {"start_pose": "random"}})
    cells = exp.cells()
    assert [c["protocol.trials"] for c in cells] == [2, 4]
    nan = np.nan
    fitness = np.array([[0.1, 0.5, nan, nan], [0.3, 0.2, nan, nan], [0.1, 0.2, 0.3, 0.9], [0.1, 0.2, 0.5, 0.1]])
    hist = {"epochs_done": np.int64(4), "n": np.full(4, 100), "trials": np.array([2, 2, 4, 4]),
            "program": np.array([0, 0, 1, 1]), "cell": np.array([0, 0, 1, 1]), "fitness": fitness.astype(np.float32)}
    for row in (0, 1):
        top, beaten = analyse._arena_top(cells, hist, row)
        assert top == pytest.approx(0.35) and beaten  # trial 2: (0.5 + 0.2) / 2 > the initial best 0
    assert analyse._arena_top(cells, hist, 3)[0] == pytest.approx(0.5)  # trial 4 of the long arena


def test_swarm_correlations_take_an_arena_as_one_sample(swarm_run, swarm_analysis):
    import csv

    tmp, _ = swarm_run
    with open(tmp / "analysis" / "correlations.csv", newline="") as f:
        corr = list(csv.DictReader(f))
    counts = {(c["count"], c["measure"]): int(c["replicas"]) for c in corr}
    assert counts["3", "sensitivity_open"] == 2 and counts["1", "sensitivity_open"] == 2  # 2 arenas each
    header = (tmp / "analysis" / "analysis.csv").read_text().splitlines()[0].split(",")
    assert header[5:11] == ["replica", "robot", "best_trial", "best_performance", "replay_fitness",
                            "arena_replay_fitness"]
    for name in ("bias_n40_count3_direct.png", "performance_n40_count3_direct.png", "sensitivity_direct.png"):
        assert (tmp / "analysis" / name).stat().st_size > 1000


def test_swarm_rows_do_not_depend_on_the_chunks_or_the_selection(swarm_run, swarm_analysis):
    """Rows 3, 4, 6 and 7 analysed alone (one chunk of two arenas' robots; the whole
    analysis had them in two chunks) equal the same rows of the whole analysis, every
    column."""
    from bnjax.analyse import analyse_run

    tmp, _ = swarm_run
    analyse_run(tmp / "full", tmp / "some", rows="3-4,6-7", **AN)
    import json

    got = {int(k): v for k, v in json.loads((tmp / "some" / "progress.json").read_text())["rows"].items()}
    assert sorted(got) == [3, 4, 6, 7]
    for r in got:
        assert json.dumps(got[r], sort_keys=True) == json.dumps(swarm_analysis[r], sort_keys=True), r


def test_swarm_replays_that_miss_the_history_are_refused(swarm_run, tmp_path):
    """A robot's stored fitness moved (every trial) misses its replay; the fitness of
    another robot of the arena raised in every other trial moves the arena's best mean to
    another trial, which the replay of the saved best trial then misses."""
    import re
    import shutil

    from bnjax.analyse import ReplayMismatch, analyse_run

    tmp, _ = swarm_run
    _, hist, _ = rundir.load(tmp / "full")
    with open(tmp / "analysis" / "progress.json") as f:
        import json

        e = json.load(f)["rows"]["3"]["best_trial"] - 1
    for case in ("robot", "arena"):
        bad = tmp_path / case
        shutil.copytree(tmp / "full", bad, ignore=shutil.ignore_patterns("analysis*"))
        with np.load(bad / "history.npz") as f:
            h = {k: f[k].copy() for k in f.files}
        if case == "robot":
            h["fitness"][3] += np.float32(0.25)
        else:
            other = np.arange(8) != e
            h["fitness"][4, other] += np.float32(1.0)
        np.savez(bad / "history.npz", **h)
        with pytest.raises(ReplayMismatch) as err:
            analyse_run(bad, tmp_path / f"a_{case}", rows="3", **AN)
        want = (r"row 3: the replayed best trial \(trial \d+\) scored" if case == "robot" else
                r"row 3: its arena's best trial \(trial \d+\) replayed with a mean robot fitness of [0-9.e-]+, but "
                r"the arena's best mean trial fitness in the history is [0-9.e-]+")
        assert re.search(want, str(err.value)), str(err.value)
        assert not (tmp_path / f"a_{case}" / "analysis.csv").exists()


def test_export_writes_the_whole_arena_and_import_log_compares_every_robot(swarm_run, tmp_path):
    """`bnjax export --replica` of a robot that shares its arena exports the arena: every
    robot at its pose of the arena's best trial, each with its own controller and robot
    file. Each controller, run in a real Lua interpreter on its robot's readings of the
    arena's rollout (a stand-in for ARGoS), writes a log that `import-log` accepts robot by
    robot; a log that parts from bnjax is named by robot and step."""
    import json
    import xml.etree.ElementTree as ET

    pytest.importorskip("lupa")
    from test_export import LuaRobot

    from bnjax import export

    tmp, _ = swarm_run
    out = tmp / "full"
    r = bnjax("export", str(out), "--replica", "3,4", "--out", str(tmp_path / "x"), "--noise", "0")
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("wrote") == 1 and "(3 robots of one arena)" in r.stdout  # one arena, exported once
    d = tmp_path / "x" / "arena2-4"
    info = json.loads((d / "export.json").read_text())
    assert info["rows"] == [2, 3, 4] and info["robots"] == 3 and info["noise"] == 0.0
    exp, hist, _ = rundir.load(out)
    params, start, ticks, epoch = rundir.replay_start(out, exp, hist, 3, "best")
    assert info["trial_index"] == epoch and info["fitness_in_bnjax"] == [float(x) for x in hist["fitness"][2:5, epoch]]
    root = ET.parse(d / "experiment.argos").getroot()
    bots = root.findall("arena/foot-bot")
    assert [b.get("id") for b in bots] == ["fb0", "fb1", "fb2"]
    assert [b.find("controller").get("config") for b in bots] == ["bn0", "bn1", "bn2"]
    assert [c.find("params").get("script") for c in root.findall("controllers/lua_controller")] == [
        "bn_controller_0.lua", "bn_controller_1.lua", "bn_controller_2.lua"]
    for j, b in enumerate(bots):
        x, y, _ = map(float, b.find("body").get("position").split(","))
        want = np.asarray(start.robots.pos[j], np.float64) + np.asarray(start.robots.pos_lo[j], np.float64)
        assert (x, y) == pytest.approx(tuple(want), abs=1e-12)
        p_exp = export.load_robot(d / f"robot_{j}.npz")
        p_run = jax.tree.map(lambda v, j=j: v[j], params)
        np.testing.assert_array_equal(np.asarray(p_exp.coupling), np.asarray(p_run.coupling))
        np.testing.assert_array_equal(np.asarray(p_exp.network.tables), np.asarray(p_run.network.tables))
    # the stand-in for ARGoS: each robot's controller on its part of the arena's rollout
    recs, _ = export.comparison_rollout(d, 2 * ticks)
    assert len(recs) == 3 and not np.array_equal(recs[0].pos, recs[1].pos)
    logs = tmp_path / "logs"
    logs.mkdir()
    for j, rec in enumerate(recs):
        src = (d / f"bn_controller_{j}.lua").read_text()
        assert f'"bn_log_{j}.csv"' in src
        lua = LuaRobot(src.replace(f'"bn_log_{j}.csv"', json.dumps(str(logs / f"bn_log_{j}.csv"))),
                       positioning="quaternion")
        lua.init()
        lua.run(rec.readings, poses=np.concatenate([rec.pos, rec.heading[:, None]], axis=1))
        lua.g.destroy()
    r = bnjax("import-log", str(d), "--log", str(logs))
    assert r.returncode == 0, r.stdout + r.stderr
    assert [line.split(":")[0] for line in r.stdout.splitlines()] == ["robot 0", "robot 1", "robot 2"]
    # robot 1's log parted from bnjax at step 31
    path = logs / "bn_log_1.csv"
    lines = path.read_text().splitlines()
    head = [i for i, line in enumerate(lines) if not line.startswith("#")][0]
    cols = lines[head].split(",")
    row = lines[head + 31].split(",")
    row[cols.index("wl")] = str(1 - int(row[cols.index("wl")]))
    lines[head + 31] = ",".join(row)
    path.write_text("\n".join(lines) + "\n")
    cmp = export.import_log(d, logs)  # in-process from here (the command line's exit codes are shown above)
    got = cmp.summary().splitlines()
    assert not cmp.ok and [c.ok for c in cmp.robots] == [True, False, True]
    assert got[1].startswith("robot 1: ") and "ARGoS step 31" in got[1], got
    # no logs yet: named, every robot's
    with pytest.raises(ValueError, match=r"no bn_log_0.csv, bn_log_1.csv, bn_log_2.csv: run the export in ARGoS"):
        export.import_log(d)
    # scripts/check_export.py does the stand-in's round trip for any export, arenas too
    line, ok = check_export_script().check(d, 2 * ticks)
    assert ok and "3 robots of one arena" in line and "every robot: 120 ticks compared" in line, line


def test_an_arena_that_goes_on_adapting_is_replayed_robot_by_robot(swarm_run, tmp_path):
    """`--mode adapt` on a shared arena: every robot's controller adapts on its own, drawing
    from its own robot.random (`--random argos`). Run in closed loop by the stand-in for
    ARGoS for three trials, where each trial's arena rollout takes every robot's chosen
    coupling, import-log replays the arena with the couplings each log names, agrees on
    every tick of every robot, and checks each robot's trial ends; a decision broken in
    robot 2's log is named for robot 2 alone."""
    pytest.importorskip("lupa")
    from bnjax import export

    tmp, _ = swarm_run
    r = bnjax("export", str(tmp / "full"), "--replica", "6", "--out", str(tmp_path / "x"), "--noise", "0",
              "--mode", "adapt", "--random", "argos", "--argos-seed", "3")
    assert r.returncode == 0, r.stderr
    d = tmp_path / "x" / "arena5-7"
    logs = tmp_path / "logs"
    logs.mkdir()
    info = check_export_script().stand_in(d, 3 * 60, logs)
    assert info["robots"] == 3 and info["random"] == "argos"
    read = [export.read_log(logs / f"bn_log_{j}.csv") for j in range(3)]
    assert all(len(lg["event"]) == 3 for lg in read)
    moved = [int(np.sum(lg["coupling"][0] != np.asarray(info["couplings"][j]))) for j, lg in enumerate(read)]
    assert sum(moved) > 0  # sensors moved after the first trial, so the later trials test the log's couplings
    assert len({tuple(lg["coupling"][0]) for lg in read}) == 3  # each robot draws its own
    cmp = export.import_log(d, logs)
    assert cmp.ok and all(c.ticks_compared == 180 and c.decisions.trials_checked == 3 for c in cmp.robots), \
        cmp.summary()
    fixed, _ = export.comparison_rollout(d, 181)  # the exported couplings throughout: parts from the logs
    assert not all(export.compare(lg, rec).ok for lg, rec in zip(read, fixed))
    path = logs / "bn_log_2.csv"
    lines = path.read_text().splitlines()
    head = [i for i, line in enumerate(lines) if not line.startswith("#")][0]
    cols = lines[head].split(",")
    row = lines[head + 60].split(",")
    row[cols.index("event")] = "reject" if row[cols.index("event")] == "accept" else "accept"
    lines[head + 60] = ",".join(row)
    path.write_text("\n".join(lines) + "\n")
    cmp = export.import_log(d, logs)
    assert [c.ok for c in cmp.robots] == [True, True, False]
    assert cmp.robots[2].first_divergent_tick is None and cmp.robots[2].decisions.first_bad_trial == 0
    assert "robot 2: 180 ticks compared" in cmp.summary() and "trial 0 breaks the controller's protocol" in cmp.summary()


@pytest.mark.parametrize("mechanism", ["functions", "structure"])
def test_an_arena_that_flips_tables_or_moves_links_is_replayed_with_each_robot_s_own(mechanism, tmp_path):
    """Mechanism functions (structure) in a shared arena, exported with --mode adapt: in
    closed loop every robot's trial ends follow the protocol and import-log agrees on
    every tick of every robot, replaying each trial with each robot's logged tables
    (links); the same replay with two robots' tables (links) swapped parts from both
    their logs (what a robot's log names reaches that robot)."""
    pytest.importorskip("lupa")
    from bnjax import export

    import tomllib

    from cli_helpers import finished_run

    config = tomllib.loads(SWARM.format(network="own"))  # in-process (the CLI's run and export are tested above)
    config["robot"]["count"], config["experiment"]["replicas"], config["protocol"]["trials"] = 3, 1, 5
    config["mechanism"] = {"name": mechanism}
    finished_run(config, tmp_path / "run")
    d, = export.export_run(tmp_path / "run", [0], tmp_path / "x", mode="adapt", noise=0.0)
    assert d.name == "arena0-2"
    logs = tmp_path / "logs"
    logs.mkdir()
    check_export_script().stand_in(d, 300, logs)
    cmp = export.import_log(d, logs)
    assert cmp.ok and all(c.decisions.trials_checked == 5 for c in cmp.robots), cmp.summary()
    read = [export.read_log(logs / f"bn_log_{j}.csv") for j in range(3)]
    rp = export.ExportReplay.of(d)
    if mechanism == "functions":
        from bnjax.network import unpack_tables

        assert all(lg["tables"].shape == (5, 40 * 8) for lg in read)
        own = unpack_tables(np.asarray(rp.params.network.tables), 3).astype(np.uint8)  # [3, 40, 8]
        swap, pair = {"tables": own[[1, 0, 2]]}, [0, 1]
    else:
        assert all(lg["inputs"].shape == (5, 40 * 3) for lg in read)
        own = np.asarray(rp.params.network.inputs)  # [3, 40, 3]
        assert any((lg["inputs"][0] != own[j].ravel()).any() for j, lg in enumerate(read))
        # robot 1's wheels follow none of the three networks' links here: swap 0 and 2
        swap, pair = {"inputs": own[[2, 1, 0]]}, [0, 2]
    parts = [rp.run(60, **(swap if t == 0 else {})) for t in range(5)]  # the 60-tick compile again
    assert [export.compare(read[j], [p[j] for p in parts]).ok for j in pair] == [False, False]


def test_an_arena_export_is_never_overwritten_by_another(swarm_run, tmp_path):
    from bnjax import export
    from bnjax.rundir import RunDirError

    tmp, _ = swarm_run
    x = tmp_path / "x"
    assert export.export_run(tmp / "full", [5], x) == [x / "arena5-7"]
    assert export.export_run(tmp / "full", [7], x) == [x / "arena5-7"]  # the same arena again: allowed
    with pytest.raises(RunDirError, match=r"arena5-7 holds another export \(trial = 'best' there, 'last' now\)"):
        export.export_run(tmp / "full", [6], x, trial="last")


def test_robots_of_an_arena_export_may_touch_but_not_overlap():
    from bnjax import arena as ar
    from bnjax import export

    a = ar.paper_arena()
    two = 2 * 0.085036758
    export.argos_experiment(a, trials=1, ticks=10, poses=[(-1.2, -1.2, 0.0), (-1.2 + two, -1.2, 0.0)])
    with pytest.raises(ValueError, match=r"poses\[0\] and poses\[1\]: the two foot-bots' bodies .* overlap by "):
        export.argos_experiment(a, trials=1, ticks=10, poses=[(-1.2, -1.2, 0.0), (-1.2 + two - 0.002, -1.2, 0.0)])
    with pytest.raises(ValueError, match=r"poses\[1\] = \(1.0, 2.0\): must be \(x, y, heading\)"):
        export.argos_experiment(a, trials=1, ticks=10, poses=[(-1.2, -1.2, 0.0), (1.0, 2.0)])


def test_committed_swarm_configs_validate():
    exp = cfg.load("configs/swarm/swarm.toml")
    assert exp.robot_steps == 10 * 5 * 2 * 1200 * 1200 * (1 + 2 + 4 + 8)
    program = grid.program_of(exp.programs()[0])
    assert program.protocol.start == robot.START_POSE  # robot 0 at the paper's start pose
    assert cfg.load("configs/solver/authors_dynamics2d.toml").fingerprint() != cfg.load("configs/authors.toml").fingerprint()
