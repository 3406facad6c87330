"""The adaptation loop: acceptance rules, perturbations, and the scan against a hand loop."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bnjax import adaptation as ad
from bnjax import network as bn
from bnjax import robot
from bnjax.arena import paper_arena
from bnjax.protocol import PRESETS, preset

ARENA = paper_arena()
NET = bn.random_network(jax.random.key(5), 60, 0.21)


def _life(protocol, key=0):
    return ad.init_life(jax.random.key(key), NET, ARENA, protocol)


def _run_sequence(protocol, fitnesses):
    """Feed constructed trial fitnesses to `decide`; returns per-trial (accepted, best, tested coupling)."""
    life = _life(protocol)
    out = []
    for f in fitnesses:
        tested = np.asarray(life.candidate)
        life, row = ad.decide(life, jnp.float32(f), life.sim, NET, protocol)
        out.append((bool(row.accepted), float(row.best_fitness), tested, np.asarray(life.best), int(row.q)))
    return out


def test_paper_acceptance_strict_and_revert():
    p = PRESETS["paper"]
    seq = _run_sequence(p, [0.0, 0.3, 0.3, 0.2, 0.5])
    assert [s[0] for s in seq] == [True, True, False, False, True]  # trial 1 always sets best
    assert [s[1] for s in seq] == pytest.approx([0.0, 0.3, 0.3, 0.3, 0.5])
    # every later trial tests a perturbation of the best: never the best itself
    for i in range(1, 5):
        assert not np.array_equal(seq[i][2], seq[i - 1][3])
    # a rejected candidate is dropped: best stays the coupling accepted at trial 2
    assert np.array_equal(seq[2][3], seq[1][2]) and np.array_equal(seq[3][3], seq[1][2])


def test_greater_equal_accepts_ties():
    p = PRESETS["paper"].replace(acceptance="greater_equal")
    seq = _run_sequence(p, [0.3, 0.3, 0.2])
    assert [s[0] for s in seq] == [True, True, False]


def test_authors_retest_after_accept():
    p = PRESETS["authors"]
    seq = _run_sequence(p, [0.0, 0.4, 0.5, 0.45, 0.6])
    # best starts at 0: a first trial at 0 is rejected (strict), then perturbed
    assert [s[0] for s in seq] == [False, True, True, False, True]
    assert np.array_equal(seq[0][2], np.arange(24))  # identity first
    assert not np.array_equal(seq[1][2], np.arange(24))  # perturbed after the reject
    # after accepting trial 2 the same coupling is retested in trial 3 (q = 0), and accepted again
    assert np.array_equal(seq[2][2], seq[1][2]) and seq[2][4] == 0
    # after the retest is accepted, trial 4 retests again and is rejected; trial 5 is a perturbation
    assert np.array_equal(seq[3][2], seq[1][2])
    assert not np.array_equal(seq[4][2], seq[1][2]) and seq[4][4] > 0
    assert seq[3][1] == pytest.approx(0.5)


def test_paper_perturbation_rules():
    p = PRESETS["paper"]
    c = ad.initial_coupling(jax.random.key(0), NET, p)
    assert len(set(np.asarray(c).tolist())) == 24 and not set(np.asarray(c).tolist()) & {58, 59}
    for k in range(200):
        new, q = ad.perturb(jax.random.key(k), c, NET, p)
        new, old = np.asarray(new), np.asarray(c)
        moved = np.flatnonzero(new != old)
        assert 1 <= int(q) <= 6 and len(moved) == int(q)  # q distinct sensors, each to a new node
        kept = np.setdiff1d(np.arange(24), moved)
        # moves are sequential: each goes to a node not coupled at that moment, so never onto a node
        # held by a sensor that stays (a node vacated by an earlier move may be reused)
        assert not set(new[moved]) & set(old[kept])
        assert len(set(new.tolist())) == 24  # stays injective
        assert not {58, 59} & set(new.tolist())  # outputs excluded


def test_authors_perturbation_rules():
    p = PRESETS["authors"]
    c = ad.initial_coupling(jax.random.key(0), NET, p)
    assert np.array_equal(np.asarray(c), np.arange(24))
    qs, hit_outputs, duplicates = [], 0, 0
    for k in range(400):
        new, q = ad.perturb(jax.random.key(k), c, NET, p)
        new = np.asarray(new)
        assert (new != np.arange(24)).sum() <= int(q)  # with replacement: at most q sensors change
        qs.append(int(q))
        hit_outputs += bool({58, 59} & set(new.tolist()))
        duplicates += len(set(new.tolist())) < 24
    assert set(qs) == set(range(1, 7))
    assert hit_outputs > 0 and duplicates > 0  # outputs and shared nodes are possible


def test_epoch_by_hand_equals_scan():
    p = preset("paper", ticks=60)
    life = _life(p, key=3)
    params = robot.make_params(NET, ARENA, life.candidate)
    by_hand, rows = life, []
    for _ in range(4):
        by_hand, row = ad.epoch(params, by_hand, p)
        rows.append(row)
    scanned, hist = jax.jit(lambda pr, lf: ad.live(pr, lf, p, 4))(params, life)
    for a, b in zip(jax.tree.leaves(by_hand), jax.tree.leaves(scanned)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.stack([r.fitness for r in rows]), np.asarray(hist.fitness))
    np.testing.assert_array_equal(np.stack([r.accepted for r in rows]), np.asarray(hist.accepted))


def test_random_start_pose_is_free():
    from bnjax.physics import contacts

    for k in range(20):
        x, y, h = ad.random_pose(jax.random.key(k), ARENA)
        d, _ = contacts(jnp.array([x, y]), ARENA)
        assert float(d.min()) > 0.085 + 0.01


def test_last_start_replays_last_trial():
    p = preset("authors", ticks=50)
    life = _life(p, key=1)
    params = robot.make_params(NET, ARENA, life.candidate)
    life, hist = ad.live(params, life, p, 3)
    _, f, _ = robot.rollout(dataclasses.replace(params, coupling=life.last_coupling), life.last_start, 50)
    assert float(f) == float(hist.fitness[-1])
