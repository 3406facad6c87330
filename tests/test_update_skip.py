"""scripts/update_skip.py, the count behind update_floor.md's skip estimate: relevant
inputs of known tables, the needed set of a hand-made network, the constant fraction
against (1 - b)^8 + b^8, and the claim itself: updating only the needed nodes, with the
constant nodes holding their constants, gives the output nodes' values of a full update
at every tick, whatever is written into other nodes before each update."""

import importlib.util
from pathlib import Path

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bnjax import network as bn

spec = importlib.util.spec_from_file_location("update_skip", Path(__file__).resolve().parents[1] / "scripts" / "update_skip.py")
skip = importlib.util.module_from_spec(spec)
spec.loader.exec_module(skip)

J = np.arange(8)  # table index j = x0 + 2 x1 + 4 x2


def test_relevant_inputs_of_known_tables():
    bits = np.stack([np.zeros(8), np.ones(8), J & 1, (J >> 1) & (J >> 2) & 1, (J ^ (J >> 1) ^ (J >> 2)) & 1]).astype(np.uint8)
    np.testing.assert_array_equal(skip.relevant_inputs(bits), [[0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 1, 1], [1, 1, 1]])


def test_needed_nodes_of_a_hand_made_network():
    # outputs 5, 4. Node 5 = x0 (inputs 0, 1, 2: only 0 relevant); node 4 = x3 AND x2
    # (inputs 1, 3, 2: input 1 ignored); node 3 = x0. Node 1 is read only where it is ignored.
    inputs = np.array([[4, 5, 2], [4, 5, 0], [4, 5, 0], [0, 1, 2], [1, 3, 2], [0, 1, 2]])
    rel = np.array([[1, 1, 1], [1, 1, 1], [1, 1, 1], [1, 0, 0], [0, 1, 1], [1, 0, 0]], bool)
    np.testing.assert_array_equal(skip.needed_nodes(inputs, rel, (5, 4)), [1, 0, 1, 1, 1, 1])


def test_constant_fraction_is_the_theory_and_needed_within_not_constant():
    c = skip.counts(1000, 0.1, networks=40, seed=0)
    p = (998 * (0.9**8 + 0.1**8) + 2 * 2 * 0.5**8) / 1000  # the two outputs have bias 0.5
    assert abs(c["const_mean"] - p) < 5 * np.sqrt(p * (1 - p) / 1000 / 40)
    assert c["need_mean"] <= c["need_max"] <= c["nonconst_max"] <= 1


def _update(inputs, tables, x):
    idx = x[inputs[:, 0]] | x[inputs[:, 1]] << 1 | x[inputs[:, 2]] << 2
    return ((tables >> idx) & 1).astype(np.uint8)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), bias=st.sampled_from([0.1, 0.21, 0.5, 0.9]))
def test_updating_only_the_needed_nodes_keeps_the_outputs(seed, bias):
    n, ticks = 40, 60
    net = bn.random_network(jax.random.key(seed), n, bias)
    inputs, tables = np.asarray(net.inputs), np.asarray(net.tables).astype(np.int64)
    rel = skip.relevant_inputs(bn.unpack_tables(tables))
    const = ~rel.any(-1)
    need = skip.needed_nodes(inputs, rel, np.asarray(net.outputs)) & ~const
    const_val = (tables & 1).astype(np.uint8)
    rng = np.random.default_rng(seed)
    full = part = np.zeros(n, np.uint8)
    for t in range(ticks):
        if t % 20 == 0:  # a new coupling: 8 nodes, outputs excluded, constant ones allowed
            fed = rng.choice(n - 2, 8, replace=False)
        bits = rng.integers(0, 2, 8).astype(np.uint8)
        full, part = full.copy(), part.copy()
        full[fed], part[fed] = bits, bits
        full = _update(inputs, tables, full)
        part = np.where(need, _update(inputs, tables, part), np.where(const, const_val, part))
        assert np.array_equal(full[[n - 1, n - 2]], part[[n - 1, n - 2]]), t
        assert np.array_equal(full[need | const], part[need | const]), t


def test_cost_refuses_a_count_outside_n():
    with pytest.raises(ValueError, match="--cost must be in"):
        skip.cost(0, 2)
