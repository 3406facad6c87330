"""Whole grids of (n x bias x encoding x replica) in one vmapped call per network size.

Every replica's key derives from (seed, n, bias, encoding, replica index) alone, so a
sub-grid, another replica count or another chunking reproduces the same numbers for
the same replica. Sizes are compiled as one program each (see README, "Padding or one
program per n" for the measurement behind that choice).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from bnjax import adaptation, robot
from bnjax.arena import Arena, paper_arena
from bnjax.constants import FOOTBOT, FootBot
from bnjax.network import random_network
from bnjax.protocol import Protocol

ENCODINGS = ("direct", "dual")


@dataclasses.dataclass(frozen=True)
class Grid:
    """The cells of an experiment.

    Attributes:
      sizes: network sizes n. biases: truth-table biases b. encodings: "direct"/"dual".
      replicas: replicas per cell, or a list of explicit replica indices.
      seed: the experiment's seed.
    """

    sizes: tuple[int, ...] = (100, 1000)
    biases: tuple[float, ...] = (0.1, 0.21, 0.5, 0.79, 0.9)
    encodings: tuple[str, ...] = ("direct",)
    replicas: int | tuple[int, ...] = 10
    seed: int = 0

    def replica_indices(self) -> tuple[int, ...]:
        return tuple(range(self.replicas)) if isinstance(self.replicas, int) else tuple(self.replicas)

    def rows(self, n: int) -> dict[str, np.ndarray]:
        """The batch layout of size n: arrays bias, encoding, replica (one entry per robot)."""
        b, e, r = np.meshgrid(
            np.asarray(self.biases, np.float64),
            np.arange(len(self.encodings)),
            np.asarray(self.replica_indices(), np.int64),
            indexing="ij",
        )
        enc = np.asarray([ENCODINGS.index(self.encodings[i]) for i in e.ravel()])
        return {"bias": b.ravel(), "encoding": enc, "replica": r.ravel()}


def bias_code(bias) -> np.ndarray:
    """Biases as integers (millionths) so keys do not depend on float formatting."""
    return np.round(np.asarray(bias, np.float64) * 1_000_000).astype(np.int64)


def replica_keys(seed: int, n: int, bias, encoding, replica) -> jax.Array:
    """Keys of replicas [B] from (seed, n, bias, encoding index, replica index) alone."""
    base = jax.random.fold_in(jax.random.key(seed), n)

    def one(b, e, r):
        return jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(base, b), e), r)

    return jax.vmap(one)(jnp.asarray(bias_code(bias), jnp.uint32), jnp.asarray(encoding, jnp.uint32),
                         jnp.asarray(replica, jnp.uint32))


@partial(jax.jit, static_argnames=("n", "protocol", "bot"))
def build_batch(keys, bias, dual, n: int, protocol: Protocol, arena: Arena, bot: FootBot = FOOTBOT):
    """Networks, params and lives of a batch of replicas.

    Args:
      keys: [B] replica keys; bias: float32[B]; dual: bool[B].
    Returns:
      (params, life), each with a leading axis B.
    """

    def one(key, b, d):
        k_net, k_life = jax.random.split(key)
        net = random_network(k_net, n, b)
        life = adaptation.init_life(k_life, net, arena, protocol, bot)
        params = robot.Params(net, arena, life.candidate, d, jnp.float32(protocol.noise),
                              jnp.float32(protocol.saturation))
        return params, life

    return jax.vmap(one)(keys, bias, dual)


def make_batch(grid: Grid, n: int, protocol: Protocol, arena: Arena | None = None, bot: FootBot = FOOTBOT):
    """(rows, params, life) of one network size of a grid."""
    rows = grid.rows(n)
    keys = replica_keys(grid.seed, n, rows["bias"], rows["encoding"], rows["replica"])
    arena = paper_arena() if arena is None else arena
    params, life = build_batch(keys, jnp.asarray(rows["bias"], jnp.float32), jnp.asarray(rows["encoding"] == 1),
                               n, protocol, arena, bot)
    return rows, params, life


def run_grid(protocol: Protocol, grid: Grid, arena: Arena | None = None, chunk_epochs: int | None = None,
             bot: FootBot = FOOTBOT):
    """Run every cell of `grid` for a whole life, in memory (no checkpoints).

    Use `bnjax.runner.Run` for long runs with checkpoints and progress.
    Returns:
      dict n -> dict(rows=..., life=final Life [B], history=Trial of [B, E] arrays).
    """
    out = {}
    chunk = chunk_epochs or protocol.trials
    for n in grid.sizes:
        rows, params, life = make_batch(grid, n, protocol, arena, bot)
        hist = []
        done = 0
        while done < protocol.trials:
            e = min(chunk, protocol.trials - done)
            life, h = adaptation.live_batch(params, life, protocol, e, bot)
            hist.append(h)
            done += e
        history = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs], axis=1), *hist)
        out[n] = {"rows": rows, "life": life, "history": history, "params": params}
    return out
