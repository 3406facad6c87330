"""Several robots in one arena (`robot.count` > 1, `bnjax.swarm`): the closed loop against
the float64 oracle (`reference_dynamics2d.ReferenceSwarm`), sensing of other robots,
robot order, overlaps and per-robot adaptation. The experiment through the grid and the
CLI is in test_swarm_run.py."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from bnjax import config as cfg
from bnjax import reference, robot, swarm
from bnjax import network as bn
from bnjax.arena import paper_arena
from bnjax.constants import FOOTBOT
from bnjax.reference import ReferenceRobot
from bnjax.reference_dynamics2d import ReferenceSwarm


ARENA = paper_arena()
BOXES = reference.paper_boxes()
R = FOOTBOT.radius
TICKS = 2000
#: Start poses of the closed-loop cases: robots 0 and 1 face each other on the west side.
POSES = [(-1.25, 0.0, -math.pi / 2), (-1.25, -0.6, math.pi / 2), (-0.9, 1.0, 0.0), (0.9, -1.0, math.pi),
         (1.2, 0.9, -math.pi / 2), (0.0, 1.2, math.pi), (0.0, -1.2, 0.0), (1.2, -0.3, math.pi / 2)]


def _nets(m, seed, bias=0.21):
    nets = [bn.random_network(k, 100, bias) for k in jax.random.split(jax.random.key(1000 + seed), m)]
    coups = [np.asarray(jax.random.choice(jax.random.fold_in(jax.random.key(seed), i), 98, (24,), replace=False))
             for i in range(m)]
    return nets, coups


def _params(nets, coups, noise=0.0, dual=False):
    return jax.tree.map(lambda *x: jnp.stack(x), *[robot.make_params(n, ARENA, c, dual=dual, noise=noise)
                                                    for n, c in zip(nets, coups)])


def _state(poses, seed=0):
    return swarm.init_state(jax.random.key_data(jax.random.split(jax.random.key(seed), len(poses))), 100, poses, ARENA)


def _closed_loop(m, seed):
    nets, coups = _nets(m, seed)
    _, _, _, rec = swarm.rollout(_params(nets, coups), _state(POSES[:m]), TICKS, record=True)
    rec = jax.tree.map(np.asarray, rec)
    refs = [ReferenceRobot(np.asarray(n.inputs), n.truth_tables(), np.asarray(n.outputs), BOXES, (), c, pose=p)
            for n, c, p in zip(nets, coups, POSES[:m])]
    oracle = ReferenceSwarm(refs, BOXES)
    out = [oracle.step() for _ in range(TICKS)]
    want = {k: np.array([[o[k] for o in row] for row in out]) for k in ("bits", "wheels", "pos", "heading", "fitness")}
    return rec, want


def _seen_robots(pos, heading):
    """Ticks at which some ray of some robot enters another robot's base within the ray
    length (float64, from the recorded poses)."""
    t_count = 0
    angles = np.asarray(FOOTBOT.sensor_angles(), np.float64)
    for t in range(len(pos)):
        p, h = pos[t].astype(np.float64), heading[t].astype(np.float64)
        seen = False
        for i in range(len(p)):
            d = np.stack([np.cos(h[i] + angles), np.sin(h[i] + angles)], 1)
            o = p[i] + R * d
            for j in range(len(p)):
                if j == i:
                    continue
                oc = o - p[j]
                b = (d * oc).sum(1)
                disc = b * b - ((oc * oc).sum(1) - R * R)
                t0 = -b - np.sqrt(np.maximum(disc, 0))
                seen |= bool(((disc >= 0) & (t0 >= 0) & (t0 <= FOOTBOT.ray_length)).any())
        t_count += seen
    return t_count


def _fitness_tolerance(pos_err, heading_err):
    """How far a tick's fitness term may differ from the oracle's when, up to that tick,
    every robot's pose has differed by at most pos_err (m, per coordinate) and heading_err
    (rad), the bits and wheels being equal. Arrays of ticks give a tolerance per tick.

    f = (1 - p_max)(...) with equal wheel factors in [0, 1], so |df| <= max |dr| over the
    rays. A reading a / (d + b) moves by r^2 / a |dd| <= |dd| / a. A ray starts at R from
    the centre, so its start moves by at most sqrt(2) pos_err + R heading_err and its end
    point, L further out, by another L heading_err; the surface it hits moves by up to
    sqrt(2) pos_err more when it is another robot. A hit at incidence phi moves the hit
    distance by that over cos(phi): 2 covers phi up to 60 degrees. 2e-5 is the float32
    sensing itself (readings at the kernel's own poses agree to ~1e-6). Under JAX 0.12 the
    8-robot, seed-3 run is 8.8e-7 m from the oracle near its end and one reading at tick
    1940 differs by 1.06e-4, above the fixed 1e-4 this test once had."""
    a = FOOTBOT.reading_a
    return 2.0 * (2.0 * math.sqrt(2.0) * pos_err + (R + FOOTBOT.ray_length) * heading_err) / a + 2e-5


@pytest.mark.parametrize("m, seed, bound", [
    (2, 0, 1e-6),  # robots 0 and 1 meet head-on and push (100 contact ticks)
    (4, 1, 1e-6),  # 241 contact ticks
    (8, 3, 1e-6),  # 260 contact ticks among eight robots
    (8, 1, 1e-5),  # a long jam: 1895 ticks in contact, several robots against the box (see below)
])
def test_closed_loop_matches_the_oracle(m, seed, bound):
    """2000 ticks, noise off, M robots whose networks steer them into each other: the same
    sensor and wheel bits for every robot at every tick, positions within 1e-6 m, fitness
    terms within what that pose error allows (`_fitness_tolerance`). The jam (8 robots,
    seed 1: robots pushing each other against the central box for most of the run) keeps
    identical bits but drifts to 6.2e-6 m: two saturated drives pushing against each other
    balance at any velocity between their targets (dynamics2d's module doc), a neutral
    mode in which the float32 kernel's round-off persists as a velocity error."""
    rec, want = _closed_loop(m, seed)
    np.testing.assert_array_equal(rec.bits, want["bits"])
    np.testing.assert_array_equal(rec.wheels, want["wheels"])
    err = np.abs(rec.pos.astype(np.float64) - want["pos"]).max(axis=(1, 2))  # [T], every robot
    assert err.max() < bound, err.max()
    turn = np.abs(np.angle(np.exp(1j * (rec.heading.astype(np.float64) - want["heading"])))).max(axis=1)
    # a tick's readings were taken at earlier poses: the tolerance is that of the worst pose so far
    tol = _fitness_tolerance(np.maximum.accumulate(err), np.maximum.accumulate(turn))
    off = np.abs(rec.fitness.astype(np.float64) - want["fitness"])
    assert (off <= tol[:, None]).all(), (np.argmax((off - tol[:, None]).max(axis=1)), (off - tol[:, None]).max())
    assert rec.contacts.sum() >= 100  # robot-robot contacts happened
    assert _seen_robots(rec.pos[::10], rec.heading[::10]) >= 10  # and robots saw each other


@pytest.fixture(scope="module")
def one_robot():
    nets, coups = _nets(1, 4)
    p1 = robot.make_params(nets[0], ARENA, coups[0], noise=0.01)
    s1 = robot.init_state(jax.random.key(7), 100, physics="dynamics2d", arena=ARENA)
    return p1, s1


def test_one_robot_swarm_is_the_single_robot_solver_bit_for_bit(one_robot):
    """A swarm of one robot is `robot`'s dynamics2d robot: same positions, bits, fitness."""
    p1, s1 = one_robot
    end1, f1, rec1 = robot.rollout(p1, s1, 400, record=True)
    pm = jax.tree.map(lambda x: x[None], p1)
    sm = swarm.init_state(s1.key[None], 100, [robot.START_POSE], ARENA)
    end2, f2, meas, rec2 = swarm.rollout(pm, sm, 400, record=True)
    for a, b in ((rec1.pos, rec2.pos[:, 0]), (rec1.bits, rec2.bits[:, 0]), (rec1.readings, rec2.readings[:, 0]),
                 (rec1.fitness, rec2.fitness[:, 0]), (end1.world.pos, end2.world.pos), (end1.nodes, end2.robots.nodes[0])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(f1) == float(f2[0]) and int(meas[0]) == 0


def test_fast_path_equals_recorded_loop():
    nets, coups = _nets(3, 1)
    p, s = _params(nets, coups, noise=0.01), _state(POSES[:3], 3)
    a = swarm.rollout(p, s, 300, record=True)
    b = swarm.rollout(p, s, 300)
    for x, y in zip(jax.tree.leaves(a[:3]), jax.tree.leaves(b[:3])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert int(a[2][0]) == int(a[3].contacts.sum())


def test_a_scan_of_the_public_tick_is_the_recorded_trial():
    """`swarm.tick`, scanned by the user, gives the recorded rollout's ticks bit for bit
    (the README's per-tick access); `rollout` refuses a bad tick count by name."""
    nets, coups = _nets(3, 2)
    p, s = _params(nets, coups, noise=0.01), _state(POSES[:3], 4)
    end, _, _, rec = swarm.rollout(p, s, 50, record=True)
    mine_end, mine = jax.jit(lambda p, s: jax.lax.scan(lambda st, _: swarm.tick(p, st), s, None, length=50))(p, s)
    assert jax.tree.structure((end, rec)) == jax.tree.structure((mine_end, mine))
    for x, y in zip(jax.tree.leaves((end, rec)), jax.tree.leaves((mine_end, mine))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match=rf"ticks = {bad!r}: must be an integer >= 1"):
            swarm.rollout(p, s, bad)


def _world(poses):
    return swarm.init_state(jnp.zeros((len(poses), 2), jnp.uint32), 100, poses, ARENA).world


def test_a_robot_sees_another_robots_base_at_the_analytic_distance():
    """Robot 1 straight ahead of robot 0 along sensor 0's ray: the reading is the hit on a
    circle of radius R, a / (d + b); robot 1, facing robot 0, sees it too; a robot far
    from the others reads exactly what it reads alone (it never sees its own circles)."""
    from bnjax import dynamics2d

    a0 = FOOTBOT.sensor_angles()[0]
    gap = 0.05
    d = np.array([math.cos(a0), math.sin(a0)])
    o = np.array([0.0, 0.9]) + R * d
    c = o + (gap + R) * d  # the other base's centre on the ray, `gap` beyond the ray start
    w = _world([(0.0, 0.9, 0.0), (c[0], c[1], math.pi), (-1.0, -1.0, 0.3)])
    near = jax.vmap(lambda p: ARENA.nearby(p, robot.solver_reach()))(w.pos)
    r = np.asarray(swarm.readings(w, near))
    assert r[0, 0] == pytest.approx(FOOTBOT.reading_a / (gap + FOOTBOT.reading_b), rel=1e-5)
    alone = np.asarray(jax.vmap(lambda p, h, a: robot.sensing.readings(p, h, a))(w.pos, w.angle, near))
    assert alone[0, 0] == 0.0 and alone[1].max() == 0.0 and r[1].max() > 0.1
    np.testing.assert_array_equal(r[2], alone[2])
    cs, rad = dynamics2d.ray_circles(w)
    t_own = np.asarray(swarm.robot_hits(w.pos[1], w.angle[1], cs, rad, own=1))
    t_all = np.asarray(jax.vmap(lambda c_, r_: robot.sensing.ray_circle(
        w.pos[1] + R * robot.sensing.ray_directions(w.angle[1]), robot.sensing.ray_directions(w.angle[1]), c_, r_),
        in_axes=(0, 0))(cs[1], rad))  # robot 1's rays on its own two circles
    assert np.isfinite(t_own).any()  # robot 1 sees robot 0 through its masked hits
    assert np.isinf(t_all).all()  # its rays start outside its own circles and leave them


@pytest.fixture(scope="module")
def readings_both():
    """`swarm.readings` in its fast and plain forms, jitted once (8 robots)."""
    from bnjax import dynamics2d

    def both(poses, grip):
        w = dynamics2d.init(poses, ARENA)
        w = dataclasses.replace(w, grip_offset=w.grip_offset + grip)  # grippers off their bases, as in a push
        near = jax.vmap(lambda p: ARENA.nearby(p, robot.solver_reach()))(w.pos)
        return swarm.readings(w, near), swarm.readings(w, near, plain=True)

    return jax.jit(both)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-0.45, 0.45), st.floats(-0.45, 0.45), st.floats(-math.pi, math.pi)),
                min_size=8, max_size=8),
       st.floats(-0.01, 0.01), st.floats(-0.3, 0.3))
# Seven robots on one spot and one 0.25 m north of them: with XLA's YNNPACK fusions on, the
# plain form's size-2 dot product went to YNNPACK and robot 7's ray 18 read 0.11902179
# against the op-by-op 0.11902177 (a hit distance one ulp off), under JAX 0.10.2 as under
# 0.12.1. bnjax turns those fusions off (bnjax/__init__.py); this case stays in the test.
@example(poses=[(0.0, 0.0, 0.0)] * 7 + [(0.0, 0.25, 0.0)], shift=0.0, turn=0.0)
def test_fast_readings_equal_the_plain_form(readings_both, poses, shift, turn):
    """The fast all-robots ray test (`robots_hits`) gives every reading of the plain form
    (`robot_hits` vmapped over robots) bit for bit, for 8 robots crowded into 0.9 m x 0.9 m
    (they see, touch and overlap each other) with their grippers displaced and turned."""
    poses = np.asarray(poses, np.float32) + np.float32([1.0, 0.0, 0.0])  # east of the central box
    grip = np.broadcast_to(np.float32([shift, -shift, turn]), (8, 3))
    fast, plain = (np.asarray(x) for x in readings_both(poses, grip))
    assume((plain > 0).any())  # some robot sees another (or an obstacle)
    np.testing.assert_array_equal(fast, plain)


def test_gripper_circle_is_seen_and_a_ray_starting_inside_sees_nothing():
    """A ray that passes the other robot's base but meets its gripper circle (radius
    0.01 on its front rim) reads that hit; the same geometry with the other robot turned
    away reads nothing. A ray that starts inside another robot does not see it."""
    from bnjax import dynamics2d

    a0 = FOOTBOT.sensor_angles()[0]
    d = np.array([math.cos(a0), math.sin(a0)])
    n = np.array([-d[1], d[0]])
    o = np.array([0.0, 0.9]) + R * d
    g = o + 0.06 * d  # the gripper circle's centre on the ray, 6 cm ahead
    # a base of radius R whose front rim point is g and that faces along -n (perpendicular)
    centre = g + R * n
    w = _world([(0.0, 0.9, 0.0), (centre[0], centre[1], math.atan2(-n[1], -n[0]))])
    cs, rad = dynamics2d.ray_circles(w)
    t = float(swarm.robot_hits(w.pos[0], w.angle[0], cs, rad, own=0)[0])
    base_t = float(robot.sensing.ray_circle(jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32), cs[1, 0],
                                            rad[0]))
    assert t == pytest.approx(0.06 - 0.01, abs=1e-5) and t < base_t  # the gripper circle, before the base
    inside = swarm.robot_hits(w.pos[0], w.angle[0], jnp.asarray([[o, o]], jnp.float32), rad, own=5)
    assert np.isinf(np.asarray(inside)[0])


# --------------------------------------------------------------------------- properties
PERM_TICKS = 25


@pytest.fixture(scope="module")
def perm_roll():
    return jax.jit(lambda p, s: swarm._rollout(p, s, PERM_TICKS, True)[3])


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), perm=st.permutations([0, 1, 2]))
def test_listing_order_permutes_results_exactly_while_robots_do_not_touch(perm_roll, seed, perm):
    """Three robots at least 0.8 m apart (they cannot touch within 2.5 s, but may see each
    other): listing them in another order permutes every recorded number exactly."""
    rng = np.random.default_rng(seed)
    poses = []
    while len(poses) < 3:
        x, y = rng.uniform(-1.3, 1.3, 2)
        if cfg.free_clearance(x, y, [tuple(b) for b in _paper_boxes_c()], [])[0] > R + 0.01 and all(
                math.hypot(x - p[0], y - p[1]) > 0.8 for p in poses):
            poses.append((x, y, rng.uniform(-math.pi, math.pi)))
    nets, coups = _nets(3, seed % 7, bias=0.5)
    p, s = _params(nets, coups, noise=0.01), _state(poses, seed)
    rec = perm_roll(p, s)
    idx = np.asarray(perm)
    rp = perm_roll(jax.tree.map(lambda x: x[idx], p), swarm.init_state(s.robots.key[idx], 100, [poses[i] for i in idx],
                                                                    ARENA))
    assert int(np.asarray(rec.contacts).sum()) == 0
    for name in ("pos", "heading", "readings", "bits", "wheels", "fitness"):
        np.testing.assert_array_equal(np.asarray(getattr(rec, name))[:, idx], np.asarray(getattr(rp, name)), name)


def _paper_boxes_c():
    boxes, _ = cfg.arena_obstacles(cfg.from_dict({"experiment": {"preset": "paper"}}).cells()[0])
    return boxes


@pytest.fixture(scope="module")
def crowd_roll():
    return jax.jit(lambda p, s: swarm._rollout(p, s, 300, True)[3])


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10_000), bias=st.sampled_from([0.21, 0.5, 0.79]))
def test_no_robot_ends_a_tick_overlapping_more_than_the_solver_does(crowd_roll, seed, bias):
    """Six robots at random start poses, random networks, 300 ticks: no base ends a tick
    overlapping a box or another base by more than 1 mm (the solver has no position
    correction: a contact keeps the sub-millimetre overlap of the substep it began in)."""
    keys = jax.random.split(jax.random.key(seed), 6)
    poses, placed = swarm.random_poses(keys, ARENA)
    assert bool(placed.all())
    nets = [bn.random_network(k, 100, bias) for k in jax.random.split(jax.random.fold_in(jax.random.key(seed), 1), 6)]
    coups = [np.arange(24) for _ in range(6)]
    rec = crowd_roll(_params(nets, coups, noise=0.01), _state(np.asarray(poses, np.float64), seed))
    pos = np.asarray(rec.pos, np.float64)  # [T, M, 2]
    lo, hi = BOXES[:, :2], BOXES[:, 2:]
    d_box = np.hypot(*(pos[:, :, None] - np.clip(pos[:, :, None], lo, hi)).transpose(3, 0, 1, 2))
    assert (R - d_box).max() < 1e-3
    gap = np.hypot(*(pos[:, :, None] - pos[:, None, :]).transpose(3, 0, 1, 2)) + np.eye(6) * 9
    assert (2 * R - gap).max() < 1e-3


def test_random_poses_keep_the_clearances_and_robot_0_draws_as_one_robot():
    keys = jax.random.split(jax.random.key(11), 12)
    poses, placed = swarm.random_poses(keys, ARENA)
    p = np.asarray(poses, np.float64)
    assert bool(placed.all())
    for x, y, _ in p:
        assert cfg.free_clearance(x, y, _paper_boxes_c(), [])[0] > R + 0.01 - 1e-6
    dist = np.hypot(*(p[:, None, :2] - p[None, :, :2]).transpose(2, 0, 1)) + np.eye(12) * 9
    assert dist.min() > 2 * R
    from bnjax import adaptation

    one = adaptation.random_pose(keys[0], ARENA)
    np.testing.assert_array_equal(np.asarray(p[0], np.float32), np.asarray(jnp.stack(one), np.float32))


def test_random_poses_in_a_narrow_ring_keep_1_cm_from_every_wall():
    """A 2.4 m central box leaves a ring of free centres 8 cm wide, a quarter of it within
    1 cm of a surface: the robots placed there (10 arenas of 4) all clear every obstacle
    by R + 1 cm (MODEL.md's clearance; the paper arena's open floor rarely tests it)."""
    from bnjax.arena import paper_arena as arena_of_box

    ring = arena_of_box(central_box=2.4)
    boxes, _ = cfg.arena_obstacles(cfg.from_dict({"experiment": {"preset": "paper"},
                                                  "arena": {"central_box": 2.4, "start_pose": "random"}}).cells()[0])
    gaps = []
    for seed in range(10):  # a candidate is free with p ~ 7 %: a robot of 64 tries misses now and then
        poses, placed = swarm.random_poses(jax.random.split(jax.random.key(seed), 4), ring)
        gaps += [cfg.free_clearance(float(x), float(y), boxes, [])[0]
                 for (x, y, _), ok in zip(np.asarray(poses, np.float64), np.asarray(placed)) if ok]
    assert len(gaps) >= 30 and min(gaps) > R + 0.01 - 1e-6
    assert min(gaps) < R + 0.015  # the draws come near the 1 cm line: without the clearance some would cross it


# --------------------------------------------------------------------------- adaptation
def test_each_robot_accepts_on_its_own_fitness_and_the_arena_keeps_its_best_trial():
    from bnjax.protocol import Protocol

    protocol = Protocol(trials=3, ticks=10, physics="dynamics2d", robots=3, starts=tuple(POSES[:3]))
    nets, _ = _nets(3, 2)
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *nets)
    keys = jax.random.split(jax.random.key(5), 3)
    life, c0, placed = swarm.init_life(keys, stacked, ARENA, protocol, initial_best=0.2)
    params = jax.vmap(lambda n, c: robot.Params(n, ARENA, c, False, 0.01, 1.0, 0.1, 0.05))(stacked, c0)
    f = jnp.asarray([0.1, 0.3, 0.25], jnp.float32)
    new, trial = swarm.decide(life, f, (jnp.int32(4), jnp.float32(0.5)), life.sim, params, protocol)
    np.testing.assert_array_equal(np.asarray(trial.accepted), [False, True, True])
    np.testing.assert_array_equal(np.asarray(new.robots.best_fitness), np.float32([0.2, 0.3, 0.25]))
    # an accepted robot's best is its candidate; a rejected one keeps its best
    np.testing.assert_array_equal(np.asarray(new.best["coupling"][1]), np.asarray(life.candidate["coupling"][1]))
    np.testing.assert_array_equal(np.asarray(new.best["coupling"][0]), np.asarray(life.best["coupling"][0]))
    # the arena's best trial: mean 0.2167 > mean initial best 0.2
    assert float(new.top_fitness) == pytest.approx(float(jnp.mean(f))) and int(new.top_epoch) == 0
    assert int(trial.contacts) == 4 and bool(placed.all())
    # the robots' proposal keys are their own: the next candidates differ
    assert not np.array_equal(np.asarray(new.candidate["coupling"][0]), np.asarray(new.candidate["coupling"][2]))


def test_measures_count_each_touching_pair_once_and_take_the_nearest_other_base():
    """Three bases: A and B overlapping by 1 cm, C 0.5 m north of A. One touching pair;
    the clearances are A: -0.01, B: -0.01 and C: its gap to A (nearer than B), in metres."""
    from bnjax import dynamics2d

    poses = [(0.0, 0.0, 0.0), (2 * R - 0.01, 0.0, 0.0), (0.0, 0.5, 0.0)]
    world = dynamics2d.init(poses, ARENA)
    touching, clearance = swarm.measures(world)
    p = np.asarray(world.pos, np.float64)
    gap = lambda i, j: math.hypot(*(p[i] - p[j])) - 2 * R  # noqa: E731
    assert int(touching) == 1
    assert gap(0, 2) < gap(1, 2)
    want = (gap(0, 1) + gap(0, 1) + gap(0, 2)) / 3
    assert float(clearance) == pytest.approx(want, abs=1e-6) and want == pytest.approx((-0.02 + 0.5 - 2 * R) / 3, abs=1e-6)
    # all three apart: none touching; one robot alone: (0, 0) by definition
    apart = dynamics2d.init([(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.0, 0.5, 0.0)], ARENA)
    assert int(swarm.measures(apart)[0]) == 0
    one = dynamics2d.init([(0.0, 0.0, 0.0)], ARENA)
    assert (int(swarm.measures(one)[0]), float(swarm.measures(one)[1])) == (0, 0.0)


def test_the_arena_keeps_its_first_best_trial_and_the_start_of_its_last():
    """Two trials of the same mean fitness: the arena's best stays the first (its start
    state, genomes and index: a tie does not replace it), and `last_start` is the state the
    most recent trial started from (the end of the one before), not the state it ended in."""
    from bnjax.protocol import Protocol

    protocol = Protocol(trials=3, ticks=10, physics="dynamics2d", robots=3, starts=tuple(POSES[:3]))
    nets, _ = _nets(3, 2)
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *nets)
    life, c0, _ = swarm.init_life(jax.random.split(jax.random.key(5), 3), stacked, ARENA, protocol, initial_best=0.2)
    params = jax.vmap(lambda n, c: robot.Params(n, ARENA, c, False, 0.01, 1.0, 0.1, 0.05))(stacked, c0)
    f = jnp.asarray([0.1, 0.3, 0.25], jnp.float32)
    s0 = life.sim
    s1 = swarm.rollout(params, s0, 10)[0]
    s2 = swarm.rollout(params, s1, 10)[0]
    first, _ = swarm.decide(life, f, (jnp.int32(0), jnp.float32(0.0)), s1, params, protocol)
    second, _ = swarm.decide(first, f, (jnp.int32(0), jnp.float32(0.0)), s2, params, protocol)
    same = lambda a, b: all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))  # noqa: E731
    assert not same(s0, s1) and not same(s1, s2)
    assert int(second.top_epoch) == 0 and float(second.top_fitness) == float(jnp.mean(f))
    assert same(second.top_start, s0) and same(second.top_candidate, life.candidate)
    assert same(first.last_start, s0) and same(second.last_start, s1) and same(second.sim, s2)
    assert int(second.robots.epoch[0]) == 2
