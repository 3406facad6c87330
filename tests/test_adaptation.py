"""The adaptation loop: acceptance rules, mechanisms' proposals, and the scan against a
plain Python loop of the protocol."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from bnjax import adaptation as ad
from bnjax import config as cfg
from bnjax import grid
from bnjax import mechanisms as mech
from bnjax import network as bn
from bnjax import robot
from bnjax.acceptance import Acceptance
from bnjax.arena import paper_arena

ARENA = paper_arena()
NET = bn.random_network(jax.random.key(5), 60, 0.21)


def protocol(preset="paper", **tables):
    """The static protocol of a one-cell config of `preset` with some fields set."""
    d = {"experiment": {"preset": preset, "replicas": 1}, "network": {"n": 60}}
    for k, v in tables.items():
        t, f = k.split("__")
        d.setdefault(t, {})[f] = v
    return grid.program_of(cfg.from_dict(d).cells()).protocol


def _life(p, key=0, initial_best=-math.inf, temperature=0.0):
    return ad.init_life(jax.random.key(key), NET, ARENA, p, initial_best=initial_best, temperature=temperature)[0]


PARAMS = robot.make_params(NET, ARENA, jnp.arange(24, dtype=jnp.int32))


def proposals(fn, count):
    """fn(key) for `count` keys, in one jitted vmap (one compile, not one per call)."""
    out = jax.jit(jax.vmap(fn))(jax.random.split(jax.random.key(0), count))
    return [jax.tree.map(lambda x, i=i: np.asarray(x[i]), out) for i in range(count)]


def _run_sequence(p, fitnesses, initial_best=-math.inf):
    """Feed constructed trial fitnesses to `decide`; per trial (accepted, best-so-far,
    tested coupling, best coupling after, q)."""
    life = _life(p, initial_best=initial_best)
    out = []
    for f in fitnesses:
        tested = np.asarray(life.candidate["coupling"])
        life, row = ad.decide(life, jnp.float32(f), life.sim, PARAMS, p)
        out.append((bool(row.accepted), float(row.best_fitness), tested, np.asarray(life.best["coupling"]),
                    int(row.q)))
    return out


def test_paper_acceptance_strict_and_revert():
    seq = _run_sequence(protocol(), [0.0, 0.3, 0.3, 0.2, 0.5])
    assert [s[0] for s in seq] == [True, True, False, False, True]  # trial 1 always sets best
    assert [s[1] for s in seq] == pytest.approx([0.0, 0.3, 0.3, 0.3, 0.5])
    for i in range(1, 5):  # every later trial tests a perturbation of the best: never the best itself
        assert not np.array_equal(seq[i][2], seq[i - 1][3])
    # a rejected candidate is dropped: best stays the coupling accepted at trial 2
    assert np.array_equal(seq[2][3], seq[1][2]) and np.array_equal(seq[3][3], seq[1][2])


def test_greater_equal_accepts_ties():
    seq = _run_sequence(protocol(protocol__acceptance="greater_equal"), [0.3, 0.3, 0.2])
    assert [s[0] for s in seq] == [True, True, False]


def test_authors_retest_after_accept():
    seq = _run_sequence(protocol("authors"), [0.0, 0.4, 0.5, 0.45, 0.6], initial_best=0.0)
    # best starts at 0: a first trial at 0 is rejected (strict), then perturbed
    assert [s[0] for s in seq] == [False, True, True, False, True]
    assert np.array_equal(seq[0][2], np.arange(24))  # identity first
    assert not np.array_equal(seq[1][2], np.arange(24))  # perturbed after the reject
    assert np.array_equal(seq[2][2], seq[1][2]) and seq[2][4] == 0  # retest, q = 0
    assert np.array_equal(seq[3][2], seq[1][2])  # accepted retest is retested again, then rejected
    assert not np.array_equal(seq[4][2], seq[1][2]) and seq[4][4] > 0
    assert seq[3][1] == pytest.approx(0.5)


def test_paper_perturbation_rules():
    c = mech.initial_coupling(jax.random.key(0), NET, "random", True, 24)
    assert len(set(np.asarray(c).tolist())) == 24 and not set(np.asarray(c).tolist()) & {58, 59}
    for new, q in proposals(lambda k: mech.rewire_sensors(k, c, NET, "distinct_uncoupled", 1, 6, True), 200):
        new, old = np.asarray(new), np.asarray(c)
        moved = np.flatnonzero(new != old)
        assert 1 <= int(q) <= 6 and len(moved) == int(q)  # q distinct sensors, each to a new node
        kept = np.setdiff1d(np.arange(24), moved)
        # sequential moves: never onto a node held by a sensor that stays
        assert not set(new[moved]) & set(old[kept])
        assert len(set(new.tolist())) == 24  # stays injective
        assert not {58, 59} & set(new.tolist())  # outputs excluded


def test_authors_perturbation_rules():
    c = mech.initial_coupling(jax.random.key(0), NET, "identity", False, 24)
    assert np.array_equal(np.asarray(c), np.arange(24))
    qs, hit_outputs, duplicates = [], 0, 0
    for new, q in proposals(lambda k: mech.rewire_sensors(k, c, NET, "with_replacement", 1, 6, False), 400):
        assert (new != np.arange(24)).sum() <= int(q)  # with replacement: at most q sensors change
        qs.append(int(q))
        hit_outputs += bool({58, 59} & set(new.tolist()))
        duplicates += len(set(new.tolist())) < 24
    assert set(qs) == set(range(1, 7))
    assert hit_outputs > 0 and duplicates > 0  # outputs and shared nodes are possible


# ------------------------------------------------------------------ mechanisms
C0 = jnp.arange(24, dtype=jnp.int32)


def test_outputs_mechanism_moves_only_outputs():
    m = mech.Outputs()
    g = m.init(NET, C0)
    assert g["outputs"].tolist() == [59, 58]
    qs = set()
    for new, q in proposals(lambda k: m.propose(k, g, PARAMS), 200):
        o = np.asarray(new["outputs"])
        changed = int((o != np.array([59, 58])).sum())
        assert changed == int(q) and 1 <= int(q) <= 2 and o[0] != o[1]  # q outputs moved, still distinct
        assert ((0 <= o) & (o < 60)).all() and not set(o.tolist()) & set(range(24))  # never a fed node
        qs.add(int(q))
    assert qs == {1, 2}
    p = m.apply({"outputs": jnp.array([3, 7], jnp.int32)}, robot.make_params(NET, ARENA, C0))
    assert p.network.outputs.tolist() == [3, 7] and np.array_equal(p.coupling, C0)
    assert np.array_equal(p.network.inputs, NET.inputs) and np.array_equal(p.network.tables, NET.tables)


def test_outputs_mechanism_at_the_smallest_n_uses_the_one_free_node():
    """n = 27 with identity coupling: nodes 0..23 sensor-fed, outputs 26 and 25, node 24
    the only one free. One move takes node 24; a second takes the node the first left.
    (At n = 26 no node is free and the config refuses the combination, tests/test_config.py.)"""
    net = bn.random_network(jax.random.key(6), 27, 0.5)
    params = robot.make_params(net, ARENA, jnp.arange(24, dtype=jnp.int32))
    m = mech.Outputs()
    g = m.init(net, params.coupling)
    seen = set()
    for new, q in proposals(lambda k: m.propose(k, g, params), 100):
        o = tuple(np.asarray(new["outputs"]).tolist())
        assert o in {(24, 25), (26, 24)} if int(q) == 1 else o in {(25, 24), (24, 26)}, (o, int(q))
        seen.add(o)
    assert len(seen) == 4


def test_inputs_outputs_mechanism_respects_current_outputs():
    m = mech.InputsOutputs(p_outputs=1.0)
    g = m.init(NET, mech.initial_coupling(jax.random.key(1), NET, "random", True, 24))
    for new, q in proposals(lambda k: m.propose(k, g, PARAMS), 100):
        o, c = np.asarray(new["outputs"]), np.asarray(new["coupling"])
        moved_out = int((o != np.asarray(g["outputs"])).sum())
        moved_in = int((c != np.asarray(g["coupling"])).sum())
        assert int(q) == moved_out + moved_in and moved_out >= 1 and moved_in >= 1
        assert not set(o.tolist()) & set(c.tolist())  # sensors avoid the *new* outputs
    never = mech.InputsOutputs(p_outputs=0.0)
    new, _ = never.propose(jax.random.key(0), g, PARAMS)
    assert np.array_equal(new["outputs"], g["outputs"])


def test_structure_mechanism_moves_links_keeps_k_and_tables():
    m = mech.Structure(q_min=1, q_max=3)
    g = m.init(NET, C0)
    for new, q in proposals(lambda k: m.propose(k, g, PARAMS), 100):
        x, old = np.asarray(new["inputs"]), np.asarray(g["inputs"])
        assert x.shape == old.shape
        changed = int((x != old).sum())
        assert 1 <= changed <= int(q) <= 3  # a later move may undo or re-move a link
        for i in range(60):
            assert len(set(x[i].tolist())) == 3 and i not in x[i]  # distinct, no self-loops
    p = m.apply(new, robot.make_params(NET, ARENA, C0))
    assert np.array_equal(p.network.tables, NET.tables) and np.array_equal(p.network.inputs, new["inputs"])
    loops = mech.Structure(q_min=6, q_max=6, self_loops=True)
    seen_loop = any(np.any(new["inputs"] == np.arange(60)[:, None])
                    for new, _ in proposals(lambda k: loops.propose(k, g, PARAMS), 300))
    assert seen_loop  # with self-loops allowed a node may become its own input


def test_functions_mechanism_flips_entries():
    m = mech.Functions(q_min=1, q_max=1)
    g = m.init(NET, C0)
    for new, q in proposals(lambda k: m.propose(k, g, PARAMS), 50):
        diff = np.asarray(new["tables"]) ^ np.asarray(g["tables"])
        assert int(q) == 1 and np.count_nonzero(diff) == 1
        assert bin(int(diff[np.flatnonzero(diff)[0]])).count("1") == 1  # exactly one table entry flipped
    p = m.apply(new, robot.make_params(NET, ARENA, C0))
    assert np.array_equal(p.network.inputs, NET.inputs) and np.array_equal(p.network.tables, new["tables"])


# ------------------------------------------------------------------ annealing
@pytest.mark.parametrize("name,steps,rate", [("constant", 10, 0.5), ("exponential", 10, 0.5),
                                             ("cosine", 20, 0.1), ("linear", 20, 0.25)])
def test_schedules_match_optax(name, steps, rate):
    a = Acceptance("anneal", name, steps, rate)
    ref = {"constant": optax.constant_schedule(0.2),
           "exponential": optax.exponential_decay(0.2, steps, rate),
           "cosine": optax.cosine_decay_schedule(0.2, steps, rate),
           "linear": optax.linear_schedule(0.2, 0.2 * rate, steps)}[name]
    for e in (0, 3, 10, 25):
        assert float(a.temperature(0.2, e)) == pytest.approx(float(ref(e)), rel=1e-6)
    if name == "exponential":  # by hand: T0 * rate ** (epoch / steps)
        assert float(a.temperature(0.2, 10)) == pytest.approx(0.1, rel=1e-6)


def test_annealing_probability_is_the_formula():
    a = Acceptance("anneal", "constant")
    for f, best, t in [(0.3, 0.5, 0.1), (0.1, 0.5, 0.2), (0.49, 0.5, 0.01)]:
        assert float(a.probability(f, best, t, 0)) == pytest.approx(math.exp((f - best) / t), rel=1e-5)
    assert float(a.probability(0.6, 0.5, 0.1, 0)) == 1.0  # better: always
    assert float(a.probability(0.4, 0.5, 0.0, 0)) == 0.0  # T = 0: greedy
    assert float(a.probability(0.0, -math.inf, 0.1, 0)) == 1.0  # against -inf: always


def test_strict_rules_have_probability_zero_or_one_and_accept_by_it():
    """greater: accept only a strictly better trial; greater_equal: a tie too. Their
    probability is 0 or 1 and `accept` takes no key."""
    for rule, tie in (("greater", 0.0), ("greater_equal", 1.0)):
        a = Acceptance(rule)
        assert [float(a.probability(f, 0.5, 0.1, 0)) for f in (0.4, 0.5, 0.6)] == [0.0, tie, 1.0]
        assert [bool(a.accept(None, f, 0.5, 0.1, 0)) for f in (0.4, 0.5, 0.6)] == [False, bool(tie), True]
        assert not a.needs_key and float(a.probability(0.0, -math.inf, 0.1, 0)) == 1.0


def test_annealing_acceptance_frequency():
    """Accepting f = 0.3 against best 0.4 at T = 0.1 happens with probability e^-1: the
    count over 4000 keys lies in the binomial 99.9% interval."""
    from scipy.stats import binom

    a = Acceptance("anneal", "constant")
    keys = jax.random.split(jax.random.key(0), 4000)
    acc = jax.vmap(lambda k: a.accept(k, jnp.float32(0.3), jnp.float32(0.4), jnp.float32(0.1), 0))(keys)
    lo, hi = binom.interval(0.999, 4000, math.exp(-1.0))
    assert lo <= int(acc.sum()) <= hi


def test_annealed_chain_keeps_best_so_far():
    """With annealing the current genome may get worse; the reported best-so-far and the
    best-trial record never do."""
    p = protocol(protocol__acceptance="anneal", protocol__temperature=10.0)
    life = _life(p, temperature=10.0)
    fs = [0.5, 0.1, 0.2, 0.05]
    rows = []
    for f in fs:
        life, row = ad.decide(life, jnp.float32(f), life.sim, PARAMS, p)
        rows.append(row)
    assert [float(r.best_fitness) for r in rows] == pytest.approx([0.5, 0.5, 0.5, 0.5])
    assert any(bool(r.accepted) for r in rows[1:])  # T = 10: worse candidates are (almost surely) taken
    assert float(life.best_fitness) < 0.5 and float(life.top_fitness) == pytest.approx(0.5)
    assert int(life.top_epoch) == 0


def test_annealing_decides_at_the_temperature_of_the_trials_done_before():
    """A decision at epoch e (trials decided before it) uses T(e): with a linear schedule
    over one step to 0, T(0) = T0 and T(1) = 0. A life that starts from best 0.9 at T0 =
    1000 takes a worse first trial (probability exp(-0.4 / 1000) = 0.9996; this key's draw
    is below it), then rejects every worse trial, greedy."""
    p = protocol(protocol__acceptance="anneal", protocol__schedule="linear", protocol__schedule_steps=1,
                 protocol__schedule_rate=0.0)
    life = _life(p, key=1, initial_best=0.9, temperature=1000.0)
    assert float(p.acceptance.temperature(jnp.float32(1000.0), 0)) == 1000.0
    assert float(p.acceptance.temperature(jnp.float32(1000.0), 1)) == 0.0
    accepted = []
    for f in (0.5, 0.3, 0.2, 0.6):
        life, row = ad.decide(life, jnp.float32(f), life.sim, PARAMS, p)
        accepted.append(bool(row.accepted))
    assert accepted == [True, False, False, True] and int(life.epoch) == 4
    assert float(life.best_fitness) == pytest.approx(0.6)


# ------------------------------------------------------------------ the loop
def test_epoch_by_hand_equals_scan():
    p = protocol(protocol__ticks=60)
    life, c0 = ad.init_life(jax.random.key(3), NET, ARENA, p)
    params = robot.make_params(NET, ARENA, c0)
    by_hand, rows = life, []
    for _ in range(4):
        by_hand, row = ad.epoch(params, by_hand, p)
        rows.append(row)
    scanned, hist = jax.jit(lambda pr, lf: ad.live(pr, lf, p, 4))(params, life)
    for a, b in zip(jax.tree.leaves(by_hand), jax.tree.leaves(scanned)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.stack([r.fitness for r in rows]), np.asarray(hist.fitness))


def test_live_batch_is_each_robot_s_own_life():
    """`live_batch` over three robots (their own keys, one network) gives each robot the
    life `live` gives it alone, bit for bit: a robot's numbers never depend on its batch."""
    p = protocol(protocol__ticks=60)
    lives, params = [], []
    for k in (3, 4, 5):
        life, c0 = ad.init_life(jax.random.key(k), NET, ARENA, p)
        lives.append(life)
        params.append(robot.make_params(NET, ARENA, c0))
    stack = lambda xs: jax.tree.map(lambda *x: jnp.stack(x), *xs)  # noqa: E731
    assert len({tuple(np.asarray(pr.coupling).tolist()) for pr in params}) == 3  # three different robots
    end, hist = ad.live_batch(stack(params), stack(lives), p, 4)
    one = jax.jit(lambda pr, lf: ad.live(pr, lf, p, 4))
    for i in range(3):
        alone = one(params[i], lives[i])
        assert jax.tree.structure(alone) == jax.tree.structure((end, hist))
        for a, b in zip(jax.tree.leaves(alone), jax.tree.leaves((end, hist))):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[i])


def test_life_equals_plain_python_protocol_loop():
    """A whole authors-preset life (retest, strict acceptance, initial best 0) against a
    plain Python loop that implements the protocol from MODEL.md's table with `rollout`
    and the mechanism's proposals drawn from the same key sequence."""
    p = protocol("authors", protocol__ticks=40)
    life, c0 = ad.init_life(jax.random.key(8), NET, ARENA, p, initial_best=0.0)
    params = robot.make_params(NET, ARENA, c0)
    _, hist = jax.jit(lambda pr, lf: ad.live(pr, lf, p, 8))(params, life)
    # the plain loop
    state, key = life.sim, jax.random.wrap_key_data(life.key)
    best_c, best_f, cand, want = c0, 0.0, c0, []
    for _ in range(8):
        state, f, _ = robot.rollout(dataclasses.replace(params, coupling=cand), state, 40)
        f = float(f)
        key, kp = jax.random.split(key)
        accepted = f > best_f
        if accepted:
            best_c, best_f = cand, f
        proposal, _ = mech.rewire_sensors(kp, best_c, NET, "with_replacement", 1, 6, False)
        cand = best_c if accepted else proposal  # retest after an acceptance, else perturb the best
        want.append((f, accepted, best_f))
    assert [float(x) for x in hist.fitness] == [w[0] for w in want]
    assert [bool(x) for x in hist.accepted] == [w[1] for w in want]
    assert [float(x) for x in hist.best_fitness] == pytest.approx([w[2] for w in want])


def test_random_start_pose_is_free():
    from bnjax.physics import contacts

    for k in range(20):
        x, y, h = ad.random_pose(jax.random.key(k), ARENA)
        d, _ = contacts(jnp.array([x, y]), ARENA)
        assert float(d.min()) > 0.085 + 0.01


def test_random_start_pose_is_drawn_among_circles_too():
    """The candidates fill the bounding box of boxes and circles. One 0.28 x 0.46 m box and
    a circle of radius 2 m beside it (config_fuzz.py found this arena): drawn in the box's
    own bounds, as the sampler once did, every candidate lay inside the box and the robot
    started there; the free room is the bounding box's corners outside the circle."""
    from bnjax.arena import bounding_box, make_arena
    from bnjax.physics import contacts

    arena = make_arena(boxes=[(0.54, 0.09, 0.28, 0.46)], circles=[(1.06, 0.22, 2.0)])
    lo, hi = (np.asarray(v) for v in bounding_box(arena))
    np.testing.assert_allclose(lo, [1.06 - 2.0, 0.22 - 2.0], rtol=1e-6)
    np.testing.assert_allclose(hi, [1.06 + 2.0, 0.22 + 2.0], rtol=1e-6)
    draw = jax.jit(jax.vmap(lambda k: ad.random_pose_found(k, arena)))
    (x, y, _), found = draw(jax.random.split(jax.random.key(0), 50))
    assert bool(np.all(found))
    for px, py in zip(np.asarray(x), np.asarray(y)):
        d, _ = contacts(jnp.array([px, py]), arena)
        assert float(d.min()) > 0.085 + 0.01 and lo[0] <= px <= hi[0] and lo[1] <= py <= hi[1]
    # the paper arena's box is the walls' outer square, circles or not (the same draws)
    walls = bounding_box(ARENA)
    assert np.array_equal(walls[0], np.float32([-1.55, -1.55])) and np.array_equal(walls[1], np.float32([1.55, 1.55]))
    with_circle = make_arena(boxes=[(1.5, 0, 0.1, 3.0), (-1.5, 0, 0.1, 3.0), (0, 1.5, 3.0, 0.1), (0, -1.5, 3.0, 0.1)],
                             circles=[(1.2, -1.2, 0.25)])
    assert all(np.array_equal(a, b) for a, b in zip(bounding_box(with_circle), walls))


def test_a_random_start_pose_not_found_is_refused():
    """A free strip about 4.5% of the bounding box: the config's 2% check passes, and one
    of 40 replicas misses in its 64 tries (each does with probability about 0.955**64 = 5%);
    make_batch refuses the run naming the replica, instead of starting it inside a box."""
    d = {"experiment": {"preset": "paper", "replicas": 40}, "protocol": {"trials": 1, "ticks": 1},
         "arena": {"layout": "none", "boxes": [[0.0, 0.0, 2.0, 2.0], [1.2, 0.0, 0.01, 0.01]],
                   "start_pose": "random"}}
    exp = cfg.from_dict(d)
    cells = exp.cells()
    program = grid.program_of(cells)
    with pytest.raises(cfg.ConfigError, match=r"arena.start_pose = 'random': replica 13 \(n = 100, bias = 0.5\) "
                                              r"found no start pose clear of the obstacles in 64 tries.*arena.start"):
        grid.make_batch(exp, cells, list(range(len(cells))), program, grid.arena_of(cells[0]))


def test_last_and_best_trial_replay_exactly():
    p = protocol("paper", protocol__ticks=50)
    life, c0 = ad.init_life(jax.random.key(1), NET, ARENA, p)
    params = robot.make_params(NET, ARENA, c0)
    life, hist = ad.live(params, life, p, 5)
    _, f, _ = robot.rollout(ad.trial_params(params, life.last_candidate, p), life.last_start, 50)
    assert float(f) == float(hist.fitness[-1])
    top = int(np.argmax(np.asarray(hist.fitness)))  # the first trial that scored the maximum
    assert int(life.top_epoch) == top
    _, f, _ = robot.rollout(ad.trial_params(params, life.top_candidate, p), life.top_start, 50)
    assert float(f) == float(hist.fitness[top]) == float(life.top_fitness)


def test_retest_follows_improvements_only():
    """With retest, an accepted tie (>=) is not retested: a robot scoring 0 against a best
    of 0 moves on to a proposal instead of retesting one genome for ever."""
    p = protocol("authors", protocol__acceptance="greater_equal")
    seq = _run_sequence(p, [0.0, 0.0, 0.4, 0.4], initial_best=0.0)
    assert [s[0] for s in seq] == [True, True, True, True]
    assert [s[4] for s in seq][1] > 0  # after the accepted tie: a proposal (q > 0), not a retest
    assert np.array_equal(seq[3][2], seq[2][2])  # after the improvement to 0.4: the retest
