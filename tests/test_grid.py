"""Grid reproducibility: sub-grids, replica counts and chunking give the same numbers."""

import numpy as np
import pytest

from bnjax.grid import Grid, run_grid
from bnjax.protocol import preset

P = preset("paper", trials=3, ticks=80)


@pytest.fixture(scope="module")
def full():
    g = Grid(sizes=(40,), biases=(0.21, 0.79), encodings=("direct", "dual"), replicas=3, seed=11)
    return run_grid(P, g)[40]


def test_subgrid_reproduces_replica(full):
    sub = run_grid(P, Grid(sizes=(40,), biases=(0.79,), encodings=("dual",), replicas=(2,), seed=11))[40]
    rows = full["rows"]
    i = np.flatnonzero((rows["bias"] == 0.79) & (rows["encoding"] == 1) & (rows["replica"] == 2))[0]
    np.testing.assert_array_equal(sub["history"].fitness[0], full["history"].fitness[i])
    np.testing.assert_array_equal(np.asarray(sub["life"].best[0]), np.asarray(full["life"].best[i]))


def test_chunking_and_replica_count_do_not_change_numbers(full):
    g = Grid(sizes=(40,), biases=(0.21, 0.79), encodings=("direct", "dual"), replicas=2, seed=11)
    chunked = run_grid(P, g, chunk_epochs=1)[40]
    rows = full["rows"]
    keep = rows["replica"] < 2
    np.testing.assert_array_equal(chunked["history"].fitness, full["history"].fitness[keep])
    np.testing.assert_array_equal(chunked["history"].accepted, full["history"].accepted[keep])


def test_seed_changes_numbers(full):
    other = run_grid(P, Grid(sizes=(40,), biases=(0.21,), encodings=("direct",), replicas=1, seed=12))[40]
    assert not np.array_equal(other["history"].fitness[0], full["history"].fitness[0])
