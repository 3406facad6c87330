"""Option `robot.physics = "dynamics2d"`: the robot's tick on ARGoS's contact solver
(`bnjax.dynamics2d`), one robot an arena, through the kernel, the grid, run directories
and replays; and the rule physics untouched by it.

The oracle is a plain loop: `bnjax.reference.ReferenceRobot` (MODEL.md's sensing,
network and fitness, float64) with its physics replaced by the float64 solver
`bnjax.reference_dynamics2d.ReferenceWorld` (`SolverRobot` below).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bnjax import config as cfg
from bnjax import grid, reference, robot, rundir
from bnjax import network as bn
from bnjax.arena import paper_arena
from bnjax.protocol import Protocol
from bnjax.reference import ReferenceRobot
from bnjax.reference_dynamics2d import ReferenceWorld
from bnjax.runner import Run

ARENA = paper_arena()
BOXES = reference.paper_boxes()
R = reference.RADIUS
TICKS = 2000
RECORD = jax.jit(lambda p, s: robot._rollout(p, s, TICKS, True))
FAST = jax.jit(lambda p, s: robot._rollout(p, s, TICKS, False))


class SolverRobot(ReferenceRobot):
    """The NumPy oracle with MODEL.md's velocity rule replaced by the float64 solver: the
    command of this tick drives one solver tick, the readings see the base's new pose."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.world = ReferenceWorld([(self.x, self.y, self.h)], self.boxes, self.circles)

    def physics(self):
        self.world.tick([self.wheels])
        self.x, self.y, self.h = (float(v) for v in self.world.poses()[0])


def _case(bias, seed):
    """Network, coupling and encoding of one closed-loop case (seeds picked for contacts)."""
    net = bn.random_network(jax.random.key(300 + seed), 100, bias)
    coupling = np.asarray(jax.random.choice(jax.random.key(seed), 98, (24,), replace=False))
    return net, coupling, seed % 2 == 1


def _both(bias, seed):
    net, coupling, dual = _case(bias, seed)
    p = robot.make_params(net, ARENA, coupling, dual=dual, noise=0.0)
    _, _, rec = RECORD(p, robot.init_state(jax.random.key(0), net.n, physics="dynamics2d", arena=ARENA))
    ref = SolverRobot(np.asarray(net.inputs), net.truth_tables(), np.asarray(net.outputs), BOXES, (), coupling,
                      dual=dual)
    out = [ref.step() for _ in range(TICKS)]
    want = {k: np.array([o[k] for o in out]) for k in ("bits", "wheels", "pos", "fitness")}
    return rec, want


def _contacts(pos):
    """Per tick: touching a wall, the central box, two boxes at once; and sliding
    (touching while the centre moves faster than 1 mm/s)."""
    lo, hi = BOXES[:, :2], BOXES[:, 2:]
    d = np.hypot(*(pos[:, None] - np.clip(pos[:, None], lo, hi)).transpose(2, 0, 1))
    touch = d < R
    speed = np.r_[0.0, np.hypot(*np.diff(pos, axis=0).T)] / 0.1
    return dict(wall=touch[:, :4].any(1).sum(), box=touch[:, 4].sum(), two=(touch.sum(1) >= 2).sum(),
                slide=(touch.any(1) & (speed > 1e-3)).sum())


@pytest.mark.parametrize("bias, seed, what", [
    (0.21, 0, "two"),  # presses into a corner (two walls at once), slides along a wall on the way
    (0.21, 4, "wall"),  # slides along the walls for most of the run
    (0.5, 3, "box"),  # scores 0.56 and grazes the central box
])
def test_closed_loop_matches_oracle(bias, seed, what):
    """(a) 2000 ticks, noise off: the same sensor and wheel bits every tick, positions
    within 1e-6 m, fitness within what that allows."""
    rec, want = _both(bias, seed)
    np.testing.assert_array_equal(np.asarray(rec.bits), want["bits"])
    np.testing.assert_array_equal(np.asarray(rec.wheels), want["wheels"])
    err = np.abs(np.asarray(rec.pos, np.float64) - want["pos"]).max()
    assert err < 1e-6, err
    np.testing.assert_allclose(np.asarray(rec.fitness), want["fitness"], atol=1e-4)
    c = _contacts(want["pos"])
    assert c[what] > 60 and c["slide"] > 60, c


def test_long_press_and_slide_on_the_central_box():
    """(a) A robot that presses almost head-on into the central box's face and slides along
    it for 80 s, then round its corner: bits identical; positions within 3e-6 m. Not 1e-6:
    in a steady slide the kernel's float32 solver ends every substep with the same
    round-off residual in the normal velocity (one float32 ulp of the drive's saturated
    impulse, 7.45e-9 m/s, where the float64 oracle ends at 0), so the error grows
    linearly with the slide's length, 7.4e-8 m per 10 s (measured 6e-7 m after 80 s,
    2.1e-6 m at the end)."""
    rec, want = _both(0.21, 3)
    np.testing.assert_array_equal(np.asarray(rec.bits), want["bits"])
    np.testing.assert_array_equal(np.asarray(rec.wheels), want["wheels"])
    err = np.abs(np.asarray(rec.pos, np.float64) - want["pos"]).max(axis=1)
    assert err[:300].max() < 1e-7 and err.max() < 3e-6, (err[:300].max(), err.max())
    assert _contacts(want["pos"])["box"] > 800


def test_fast_path_and_record_agree_and_state_is_a_solver_state():
    """The rollout's fast loop (readings carried to the next iteration) is the same for the
    solver: equal states and fitness, bit for bit; pose read back from the world."""
    net, coupling, dual = _case(0.21, 4)
    p = robot.make_params(net, ARENA, coupling, dual=dual, noise=0.01)
    s0 = robot.init_state(jax.random.key(5), net.n, physics="dynamics2d", arena=ARENA)
    assert robot.physics_of(s0) == "dynamics2d" and s0.world.pair_j is None
    s_rec, f_rec, rec = RECORD(p, s0)
    s_fast, f_fast, _ = FAST(p, s0)
    assert float(f_rec) == float(f_fast)
    for a, b in zip(jax.tree.leaves(s_rec), jax.tree.leaves(s_fast)):
        np.testing.assert_array_equal(a, b)
    assert isinstance(s_fast, robot.SolverState)
    np.testing.assert_array_equal(s_rec.pos, s_rec.world.pos[0])
    np.testing.assert_array_equal(rec.pos[-1], s_rec.world.pos[0])
    np.testing.assert_array_equal(rec.heading[-1], s_rec.world.angle[0])


def test_rule_is_unchanged_by_the_option():
    """(b) physics "rule" given explicitly: a plain `State` (the same tree as the default)
    and the same rollout, bit for bit; the config field at "rule" keeps the fingerprint."""
    net, coupling, _ = _case(0.21, 0)
    p = robot.make_params(net, ARENA, coupling, noise=0.01)
    default = robot.init_state(jax.random.key(1), net.n)
    explicit = robot.init_state(jax.random.key(1), net.n, physics="rule", arena=ARENA)
    assert type(explicit) is robot.State and jax.tree.structure(explicit) == jax.tree.structure(default)
    a, b = robot.rollout(p, default, 200, record=True), robot.rollout(p, explicit, 200, record=True)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    base = {"experiment": {"preset": "paper"}, "network": {"n": 30}}
    assert cfg.from_dict(base).fingerprint() == cfg.from_dict({**base, "robot": {"physics": "rule"}}).fingerprint()
    assert cfg.from_dict(base).fingerprint() != cfg.from_dict({**base, "robot": {"physics": "dynamics2d"}}).fingerprint()


SWEPT = {"experiment": {"name": "physics", "preset": "paper", "seed": 0, "replicas": 2},
         "network": {"n": 30, "bias": 0.79}, "robot": {"physics": ["rule", "dynamics2d"]},
         "protocol": {"trials": 3, "ticks": 100}, "run": {"chunk_epochs": 1}}


@pytest.fixture(scope="module")
def swept_run(tmp_path_factory):
    """A run directory of the swept grid, stopped after its first epoch and resumed."""
    out = tmp_path_factory.mktemp("solver") / "run"
    exp = cfg.from_dict(SWEPT)
    run = Run.create(exp, out)
    run.execute(progress=False, stop_after=1)
    run.close()
    run = Run.open(out)
    assert run.resumed_from == 1
    run.execute(progress=False)
    run.close()
    return out, run.grid


def test_swept_physics_runs_resumes_and_pairs_replicas(swept_run):
    """(c) physics = ["rule", "dynamics2d"]: one program per value, paired replicas (same
    networks and initial couplings), a resumed run equal to an uninterrupted one, and the
    rule cells equal to the same config without the field."""
    out, g = swept_run
    exp, hist, meta = rundir.load(out)
    assert meta["status"] == "finished" and len(g.batches) == 2
    assert [b.cells[0]["robot.physics"] for b in g.batches] == ["rule", "dynamics2d"]
    assert type(g.batches[0].life.sim) is robot.State and type(g.batches[1].life.sim) is robot.SolverState
    pr, pd = g.batches[0].params, g.batches[1].params
    for x, y in zip(jax.tree.leaves((pr.network, pr.coupling)), jax.tree.leaves((pd.network, pd.coupling))):
        np.testing.assert_array_equal(x, y)
    assert list(hist["robot.physics"]) == ["rule"] * 2 + ["dynamics2d"] * 2
    assert (hist["fitness"] > 0).any(axis=1).all()  # every replica scores: the replays below mean something
    straight = grid.run_grid(exp).table()
    for k in ("fitness", "accepted", "q", "best_fitness"):
        np.testing.assert_array_equal(hist[k], straight[k])
    rule_only = dict(SWEPT, robot={})
    alone = grid.run_grid(cfg.from_dict(rule_only)).table()
    np.testing.assert_array_equal(hist["fitness"][:2], alone["fitness"])


def test_replay_of_best_trial_is_exact(swept_run):
    """`rundir.replay_start` of a dynamics2d row replays its best trial to the stored
    fitness, bit for bit."""
    out, _ = swept_run
    exp, hist, _ = rundir.load(out)
    for row in np.flatnonzero(hist["robot.physics"] == "dynamics2d"):
        params, start, ticks, epoch = rundir.replay_start(out, exp, hist, int(row), "best")
        assert isinstance(start, robot.SolverState)
        _, f, _ = robot.rollout(params, start, ticks)
        assert float(f) == float(hist["fitness"][row, epoch]) == float(hist["best_fitness"][row, -1])


def test_export_of_a_dynamics2d_run_compares_with_the_solver(swept_run, tmp_path, monkeypatch):
    """An exported dynamics2d robot is compared with bnjax's rollout on the solver (a
    `SolverState` from rest), not silently on the rule: the comparison rollout equals a
    solver rollout from the exported start, and the state it starts from is a SolverState."""
    import dataclasses

    from bnjax import export

    out, _ = swept_run
    exp, hist, _ = rundir.load(out)
    row = int(np.flatnonzero(hist["robot.physics"] == "dynamics2d")[0])
    d = export.export_run(out, [row], tmp_path / "x", noise=0.0)[0]
    made = []
    real = robot.init_state
    monkeypatch.setattr(robot, "init_state", lambda *a, **k: made.append(real(*a, **k)) or made[-1])
    rec, info = export.comparison_rollout(d, 300)
    assert info["physics"] == "dynamics2d" and type(made[-1]) is robot.SolverState
    params = export.load_robot(d / export.ROBOT_FILE)
    start = real(jax.random.key(0), 30, tuple(info["pose"]), physics="dynamics2d", arena=params.arena)
    start = dataclasses.replace(start, nodes=jnp.asarray(info["nodes"], jnp.uint8))
    _, _, want = robot.rollout(dataclasses.replace(params, noise=jnp.float32(0.0)), start, 300, record=True)
    np.testing.assert_array_equal(np.asarray(rec.pos), np.asarray(want.pos))
    np.testing.assert_array_equal(np.asarray(rec.bits), np.asarray(want.bits))


def test_dynamics2d_wheel_speed_is_static():
    """Under dynamics2d each wheel speed is its own program (the solver's drive runs at the
    program's speed, so a cell's numbers never depend on its neighbours); the rule keeps
    wheel speed traced."""
    d = {"experiment": {"preset": "paper"}, "robot": {"wheel_speed": [0.05, 0.03]}}
    assert len(cfg.from_dict(d).programs()) == 1
    d2 = dict(d, robot={"wheel_speed": [0.05, 0.03], "physics": "dynamics2d"})
    programs = cfg.from_dict(d2).programs()
    assert len(programs) == 2
    assert [grid.program_of(g).bot.wheel_speed for g in programs] == [0.05, 0.03]
    assert {grid.program_of(g).protocol.physics for g in programs} == {"dynamics2d"}


def test_bad_physics_is_refused():
    """(d) An unknown physics, named with the field and the allowed values."""
    base = {"experiment": {"preset": "paper"}}
    with pytest.raises(cfg.ConfigError, match=r"robot\.physics = 'bullet': allowed values are \['rule', 'dynamics2d'\]"):
        cfg.from_dict({**base, "robot": {"physics": "bullet"}})
    with pytest.raises(cfg.ConfigError, match=r"robot\.physics\[1\] = 'bullet': allowed values are"):
        cfg.from_dict({**base, "robot": {"physics": ["rule", "bullet"]}})
    with pytest.raises(cfg.ConfigError, match=r"robot\.physics = 1: must be a string"):
        cfg.from_dict({**base, "robot": {"physics": 1}})
    with pytest.raises(ValueError, match=r"physics = 'bullet': allowed values are \['rule', 'dynamics2d'\]"):
        robot.init_state(jax.random.key(0), 30, physics="bullet")
    with pytest.raises(ValueError, match="needs the arena"):
        robot.init_state(jax.random.key(0), 30, physics="dynamics2d")
    with pytest.raises(ValueError, match=r"physics = 'bullet': allowed values are"):
        Protocol(physics="bullet")


def test_start_of_life_at_rest_at_the_start_pose():
    """A solver life starts at rest at the pose (exact float32 hi/lo split, heading wrapped),
    remembering no contact; the first tick stands still (no command yet)."""
    st = robot.init_state(jax.random.key(0), 100, pose=(-1.25, 0.0, 1.5 * math.pi), physics="dynamics2d",
                          arena=ARENA)
    assert float(st.heading) + float(st.heading_lo) == pytest.approx(-math.pi / 2, abs=1e-12)
    for leaf in (st.world.vel, st.world.grip_vel, st.world.joint_j, st.world.obstacle_j, st.vel):
        assert not np.asarray(leaf).any()
    assert st.world.obstacle_age.shape == (1, ARENA.num_boxes) and (np.asarray(st.world.obstacle_age) == 3).all()
    net, coupling, _ = _case(0.5, 3)
    _, _, rec = RECORD(robot.make_params(net, ARENA, coupling, noise=0.0), st)  # the kernel compiled above
    assert np.asarray(rec.wheels[0]).tolist() == [0, 0] and float(rec.fitness[0]) == 0.0
    np.testing.assert_array_equal(rec.pos[0], st.world.pos[0])
    assert np.asarray(rec.wheels).any()  # and then it moves
