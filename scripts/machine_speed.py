"""How fast this machine runs the node update, sample by sample over some minutes.

  taskset -c 0 python scripts/machine_speed.py [--minutes 8] [--gap 5] [--out FILE]

Issue 15's minutes goals are met on the Xeon and missed on the 2-core AMD EPYC VM, where
the node update (most of an n = 1000 tick) ran at 1.9x the Xeon's time in single runs
(`results/benchmarks/epyc/update_floor.md`). A single run cannot say whether that is the
machine or the minute. This samples the same work again and again: every GAP seconds,
bnjax's `network.update` scanned over 50 ticks of 200 networks of n = 1000 (one
compiled program, as the grid runs it) and the Numba loop's update in the same order
(`numba_loop.update_per_tick`, `scripts/update_cost.py`'s "numba per tick"), each a median of 5 runs, in ns a node
update. It prints every sample and the percentiles of each, and writes them as CSV with
`--out`. Nothing else should run meanwhile.

Run two copies at once, one per core (`taskset -c 0 ... & taskset -c 1 ...`), to see
whether the two vCPUs slow each other down (for example as SMT siblings).
"""

from __future__ import annotations

import argparse
import csv
import time

import numpy as np

import bnjax  # noqa: F401  (XLA flags first)
import jax
import jax.numpy as jnp
from bnjax import network as bn

N, B, T, ROUNDS = 1000, 200, 50, 5


def programs():
    """(bnjax, numba): two callables that each run T synchronous updates of B networks."""
    from numba_loop import update_per_tick

    nets = jax.vmap(lambda k: bn.random_network(k, N, 0.5))(jax.random.split(jax.random.key(0), B))
    x0 = jax.random.bernoulli(jax.random.key(1), 0.5, (B, N)).astype(jnp.uint8)
    planar, tables = bn.planar_inputs(nets), nets.tables

    @jax.jit
    def scan(planar, tables, x):
        return jax.lax.scan(lambda c, _: (jax.vmap(bn._update)(planar, tables, c), None), x, None, length=T)[0]

    inputs_np, tables_np, x_np = np.asarray(nets.inputs), np.asarray(tables), np.asarray(x0)
    want = np.asarray(scan(planar, tables, x0))
    got = update_per_tick(inputs_np, tables_np, x_np, T)
    assert np.array_equal(want, got), "the Numba loop does not give bnjax's update"
    return (lambda: jax.block_until_ready(scan(planar, tables, x0)),
            lambda: update_per_tick(inputs_np, tables_np, x_np, T))


def ns_per_node(fn) -> float:
    times = []
    for _ in range(ROUNDS):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)) / (T * B * N) * 1e9


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=8.0)
    ap.add_argument("--gap", type=float, default=5.0, help="seconds between samples")
    ap.add_argument("--out", help="CSV of the samples")
    args = ap.parse_args(argv)
    run_bnjax, run_numba = programs()
    rows, t0 = [], time.time()
    while time.time() - t0 < args.minutes * 60:
        row = {"t_s": round(time.time() - t0, 1), "bnjax_ns": ns_per_node(run_bnjax), "numba_ns": ns_per_node(run_numba)}
        rows.append(row)
        print(f"{row['t_s']:7.1f} s  bnjax {row['bnjax_ns']:.3f}  numba {row['numba_ns']:.3f} ns a node", flush=True)
        time.sleep(args.gap)
    for key in ("bnjax_ns", "numba_ns"):
        v = np.array([r[key] for r in rows])
        q = np.percentile(v, [0, 10, 50, 90, 100])
        print(f"{key}: {len(v)} samples, min {q[0]:.3f}, p10 {q[1]:.3f}, median {q[2]:.3f}, p90 {q[3]:.3f}, "
              f"max {q[4]:.3f}; max/min {q[4] / q[0]:.2f}")
    if args.out:
        with open(args.out, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)


if __name__ == "__main__":
    main()
