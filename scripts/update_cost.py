"""What one node update costs: bnjax's network update against the Numba loop's, alone.

  taskset -c 0 python scripts/update_cost.py [N] [ROBOTS] [TICKS]

Issue 15 asks why bnjax trails the Numba loop at n = 1000. This isolates the part of a
tick that dominates there (70 % of it, scripts/profile_tick.py): the synchronous update
of every node, scanned over TICKS ticks for ROBOTS random networks, one core, medians of
5 runs side by side in one process. Variants (each checked bit for bit against bnjax's):

- bnjax: `network.update` under vmap (planar uint16 indices, one flat gather with uint32
  indices, the batch offset added inside the loop and hoisted out of it by XLA, the
  table index or-combined and masked to k bits);
- int32 hoisted: the flat int32 indices (offsets included) computed once outside the
  loop, the table index a sum (`network.update` before issue 15's change);
- uint32 unmasked: bnjax's uint32 indices with the sum index and no mask (the two halves
  of that change, apart);
- int32 masked: int32 indices with bnjax's or-combined, masked index;
- or-combined: the table index as v0 | v1 << 1 | v2 << 2 instead of a sum;
- int32 nodes: node values held as int32 instead of uint8;
- interleaved: [n, 3] indices instead of planar [3, n];
- clamp-free groups: robots in groups of G = 65536 // n, each group's node values padded
  to 65536 bytes and gathered with uint16 indices (so XLA's index clamp folds away and the
  loop is 16 instructions a node instead of 22, half the index bytes), three gathers, the
  groups unrolled (measured on the EPYC: no faster, so the loop is not instruction-bound;
  the last group is padded with robots, so with ROBOTS well under a multiple of G it also
  updates padding: at n = 100 a group is 655 robots);
- numba per robot: the Numba loop's own update, robot by robot (one robot's network hot);
- numba per tick: the same loop, every robot each tick (bnjax's order).

Prints ns per node update.
"""

from __future__ import annotations

import sys
import time

import numpy as np

import bnjax  # noqa: F401  (XLA flags first)
import jax
import jax.numpy as jnp
from bnjax import network as bn

n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
B = int(sys.argv[2]) if len(sys.argv) > 2 else 1000
T = int(sys.argv[3]) if len(sys.argv) > 3 else 100
keys = jax.random.split(jax.random.key(0), B)
nets = jax.vmap(lambda k: bn.random_network(k, n, 0.5))(keys)
x0 = jax.random.bernoulli(jax.random.key(1), 0.5, (B, n)).astype(jnp.uint8)
planar = bn.planar_inputs(nets)
tables = nets.tables
offset = (jnp.arange(B, dtype=jnp.int32) * n)[:, None, None]


def scan(body, x):
    return jax.lax.scan(lambda c, _: (body(c), None), x, None, length=T)[0]


@jax.jit
def plain(planar, tables, x):
    return scan(lambda x: jax.vmap(bn._update)(planar, tables, x), x)


def _or_unmasked(v):
    return v[0] | (v[1] << 1) | (v[2] << 2)


def flat_variant(index_dtype, table_index):
    """The flat gather with the indices (offsets included) computed once outside the
    loop as `index_dtype`, and the table index from `table_index` ([k, B, n] -> [B, n])."""
    @jax.jit
    def run(planar, tables, x):
        flat = (planar.astype(index_dtype) + offset.astype(index_dtype))[..., None]

        def body(x):
            v = jax.lax.gather(x.reshape(-1), flat, bn._FLAT_GATHER, (1,),
                               mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS)
            return ((tables >> table_index(jnp.swapaxes(v, 0, 1)).astype(tables.dtype)) & 1).astype(jnp.uint8)

        return scan(body, x)

    return run


hoisted = flat_variant(jnp.int32, bn._table_index)  # network.update before issue 15's change
uint32_unmasked = flat_variant(jnp.uint32, bn._table_index)
int32_masked = flat_variant(jnp.int32, bn._table_index_or)
or_combined = flat_variant(jnp.int32, _or_unmasked)


@jax.jit
def int32_nodes(planar, tables, x):
    flat = planar.astype(jnp.int32) + offset
    t32 = tables.astype(jnp.int32)

    def body(x):
        v = jnp.swapaxes(x.reshape(-1).at[flat].get(mode="promise_in_bounds"), 0, 1)
        return (t32 >> (v[0] | (v[1] << 1) | (v[2] << 2))) & 1

    return scan(body, x.astype(jnp.int32)).astype(jnp.uint8)


@jax.jit
def interleaved(planar, tables, x):
    flat = jnp.swapaxes(planar.astype(jnp.int32), 1, 2) + offset

    def body(x):
        v = x.reshape(-1).at[flat].get(mode="promise_in_bounds")  # [B, n, 3]
        return ((tables >> (v[..., 0] | (v[..., 1] << 1) | (v[..., 2] << 2))) & 1).astype(jnp.uint8)

    return scan(body, x)


G = max(1, 65536 // n)
NG = -(-B // G)


@jax.jit
def clamp_free(planar, tables, x):
    P = NG * G
    local = jnp.pad(planar, ((0, P - B), (0, 0), (0, 0))).astype(jnp.uint32)
    local = local + (jnp.arange(P, dtype=jnp.uint32) % G * n)[:, None, None]  # index within the group
    idx = local.reshape(NG, G, 3, n).transpose(0, 2, 1, 3).reshape(NG, 3, G * n).astype(jnp.uint16)[..., None]
    tab = jnp.pad(tables, ((0, P - B), (0, 0))).reshape(NG, G * n)

    def body(x):
        xp = jnp.pad(jnp.pad(x, ((0, P - B), (0, 0))).reshape(NG, G * n), ((0, 0), (0, 65536 - G * n)))
        out = []
        for g in range(NG):
            v = [jax.lax.gather(xp[g], idx[g, j], bn._FLAT_GATHER, (1,),
                                mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS) for j in range(3)]
            out.append(((tab[g] >> ((v[0] | (v[1] << 1) | (v[2] << 2)) & 7)) & 1).astype(jnp.uint8))
        return jnp.stack(out).reshape(P, n)[:B]

    return scan(body, x)


def timed(f, *args):
    f(*args)
    ts = []
    for _ in range(5):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main():
    ref = np.asarray(plain(planar, tables, x0))
    rows = []
    variants = [("bnjax (network.update)", plain), ("int32 hoisted", hoisted), ("uint32 unmasked", uint32_unmasked),
                ("int32 masked", int32_masked), ("or-combined", or_combined),
                ("int32 nodes", int32_nodes), ("interleaved [n, 3]", interleaved)]
    if n <= 65536:  # the clamp-free form's indices are uint16
        variants.append((f"clamp-free groups of {G}", clamp_free))
    for name, f in variants:
        assert (np.asarray(f(planar, tables, x0)) == ref).all(), name
        rows.append((name, timed(f, planar, tables, x0)))
    try:
        from numba import njit
    except ImportError:
        njit = None
    if njit is not None:
        inputs = np.ascontiguousarray(np.asarray(nets.inputs))
        tab = np.asarray(tables)
        x = np.asarray(x0)

        @njit(cache=False)
        def per_robot(inputs, tables, x0, T):
            out = np.empty_like(x0)
            for r in range(x0.shape[0]):
                a = x0[r].copy()
                b = np.empty_like(a)
                for _ in range(T):
                    for i in range(a.shape[0]):
                        idx = a[inputs[r, i, 0]] + 2 * a[inputs[r, i, 1]] + 4 * a[inputs[r, i, 2]]
                        b[i] = (tables[r, i] >> idx) & 1
                    a, b = b, a
                out[r] = a
            return out

        from numba_loop import update_per_tick

        for name, f in [("numba per robot", per_robot), ("numba per tick", update_per_tick)]:
            assert (f(inputs, tab, x, T) == ref).all(), name
            ts = []
            for _ in range(5):
                t0 = time.perf_counter()
                f(inputs, tab, x, T)
                ts.append(time.perf_counter() - t0)
            rows.append((name, float(np.median(ts))))
    print(f"n = {n}, {B} robots, {T} ticks, {jax.local_device_count()} device(s); ns per node update (median of 5):")
    for name, t in rows:
        print(f"  {name:26s} {t / T / B / n * 1e9:6.3f}")


if __name__ == "__main__":
    main()
