"""How many node updates an exact skip could save: constant tables, and nodes the wheels
cannot hear.

    python scripts/update_skip.py [--n 100 1000] [--bias 0.1 0.21 0.5 0.79 0.9]
                                  [--networks 2000] [--seed 1]
    taskset -c 0 python scripts/update_skip.py --cost 700 [--robots 500]
    python scripts/update_skip.py --tick 700 480 [--robots 1000]

For each (n, bias) it draws `--networks` networks with `bnjax.random_network` and counts,
for each network:

- **constant**: nodes whose truth table is all 0 or all 1. They compute the same value at
  every update, whatever their inputs hold.
- **needed**: nodes that are not constant and from which the two output nodes can be
  reached through *relevant* inputs (input j of a node is relevant when flipping it changes
  the node's output for some values of the other inputs). A node that is neither needed
  nor constant never changes the wheels: every path from it to an output passes through
  an input the reading node's table ignores. So if the needed nodes are updated each tick
  and the constant nodes hold their constants, the robot's motion, fitness and
  acceptances come out the same (its full node state does not: history and the
  information measures read every node).

A static-shape XLA program updates the same number of nodes for every robot of its batch,
so what a program per (n, bias) would do is the batch's largest count ("max"); the mean
is what a per-robot count would do. Fractions of n.

`--cost A` instead times, at n = 1000 on `--robots` random networks (500), 100 ticks of
bnjax's update of all n nodes; an update of the first A nodes followed by a copy of the
rest (what a relabelling, needed nodes first, would run); and an update of A nodes from a
compacted list followed by a scatter into the node values (what it would run without
relabelling). Medians of `--rounds` rounds side by side (5), ns per node of n.

`--tick A ...` times the whole tick instead: `robot.rollout`'s trial loop at n = 1000 on
`--robots` robots (1000; one host device per core, as the CLI runs), 200 ticks, with the
network update replaced by an update of the first A nodes and a copy of the rest, against
the plain update, medians of `--rounds` rounds side by side. A timing stand-in only: the
networks are not relabelled, so what it computes is not the plain path's.

Results are in `results/benchmarks/epyc/update_floor.md`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

if "--tick" in sys.argv and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +  # one host device per core, as the CLI
                               f" --xla_force_host_platform_device_count={os.cpu_count()}").strip()

import bnjax  # noqa: E402, F401  (XLA flags first)
import jax
import jax.numpy as jnp
from bnjax import network as bn
from bnjax.network import K_INPUTS, random_network


def relevant_inputs(bits: np.ndarray, k: int = K_INPUTS) -> np.ndarray:
    """bool[n, k]: whether input j of each node changes its output for some values of the
    other inputs; bits: [n, 2**k] table entries (`network.unpack_tables`), index bit j
    being input j."""
    idx = np.arange(2**k)
    rel = np.zeros(bits.shape[:-1] + (k,), bool)
    for j in range(k):
        lo = idx[(idx >> j) & 1 == 0]
        rel[..., j] = (bits[..., lo] != bits[..., lo | (1 << j)]).any(-1)
    return rel


def needed_nodes(inputs: np.ndarray, rel: np.ndarray, outputs) -> np.ndarray:
    """bool[n]: nodes from which an output node is reached through relevant inputs (the
    outputs included), found by a search backwards from the outputs."""
    n, k = inputs.shape
    seen = np.zeros(n, bool)
    stack = [int(o) for o in outputs]
    seen[stack] = True
    while stack:
        v = stack.pop()
        for j in range(k):
            u = int(inputs[v, j])
            if rel[v, j] and not seen[u]:
                seen[u] = True
                stack.append(u)
    return seen


def counts(n: int, bias: float, networks: int, seed: int) -> dict:
    """Fractions of n over `networks` networks of n nodes and this bias: the mean count of
    constant nodes (and its theory (1 - b)^8 + b^8, the outputs' bias 0.5 aside), the
    largest count of non-constant nodes, and the mean, 99th percentile and largest count
    of needed ones."""
    keys = jax.random.split(jax.random.key(seed), networks)
    nets = jax.vmap(lambda key: random_network(key, n, bias))(keys)
    inputs, tables, outputs = (np.asarray(a) for a in (nets.inputs, nets.tables, nets.outputs))
    const, need = np.zeros(networks), np.zeros(networks)
    for r in range(networks):
        rel = relevant_inputs(bn.unpack_tables(tables[r]))
        nonconst = rel.any(-1)
        const[r] = (~nonconst).sum()
        need[r] = (needed_nodes(inputs[r], rel, outputs[r]) & nonconst).sum()
    return {"const_mean": const.mean() / n, "const_theory": (1 - bias) ** 8 + bias**8,
            "nonconst_max": (n - const.min()) / n, "need_mean": need.mean() / n,
            "need_p99": np.percentile(need, 99) / n, "need_max": need.max() / n}


def cost(a_nodes: int, robots: int, n: int = 1000, ticks: int = 100, rounds: int = 5) -> dict:
    """Median ns per node of n of the three update forms (module docstring), and their
    rounds. The A updated nodes are a sorted random subset per robot."""
    if not 0 < a_nodes <= n:
        raise ValueError(f"--cost must be in [1, {n}], got {a_nodes}")
    nets = jax.vmap(lambda key: random_network(key, n, 0.5))(jax.random.split(jax.random.key(0), robots))
    x0 = jax.random.bernoulli(jax.random.key(1), 0.5, (robots, n)).astype(jnp.uint8)
    planar, tables = bn.planar_inputs(nets), nets.tables
    pick = jax.vmap(lambda key: jnp.sort(jax.random.permutation(key, n)[:a_nodes]))
    active = pick(jax.random.split(jax.random.key(2), robots)).astype(jnp.int32)
    planar_a = jnp.take_along_axis(planar, active[:, None, :], axis=2)
    tables_a = jnp.take_along_axis(tables, active, axis=1)
    update = jax.vmap(bn._update)

    def scan(body):
        return jax.jit(lambda x: jax.lax.scan(lambda c, _: (body(c), None), x, None, length=ticks)[0])

    def scatter(x):
        new = update(planar_a, tables_a, x)
        put = lambda x, a, v: x.at[a].set(v, unique_indices=True, indices_are_sorted=True)  # noqa: E731
        return jax.vmap(put)(x, active, new)

    forms = {"all n nodes": scan(lambda x: update(planar, tables, x)),
             "first A nodes, then a copy": scan(lambda x: jnp.concatenate(
                 [update(planar_a, tables_a, x), x[:, a_nodes:]], axis=1)),
             "A listed nodes, then a scatter": scan(scatter)}
    for f in forms.values():
        f(x0).block_until_ready()
    times = {k: [] for k in forms}
    for _ in range(rounds):
        for k, f in forms.items():
            t = time.perf_counter()
            f(x0).block_until_ready()
            times[k].append((time.perf_counter() - t) / (ticks * robots * n) * 1e9)
    return {k: (float(np.median(v)), v) for k, v in times.items()}


def tick_cost(counts: list[int], robots: int, n: int = 1000, ticks: int = 200, rounds: int = 5) -> dict:
    """{A: (median ns a robot-step, rounds)} of the trial loop with the first A nodes
    updated (A = n: the plain update), side by side (module docstring)."""
    from bnjax import robot
    from bnjax.arena import paper_arena
    from bnjax.sharding import per_device, shard

    if any(not 0 < a <= n for a in counts):
        raise ValueError(f"--tick counts must be in [1, {n}], got {counts}")
    keys = jax.random.split(jax.random.key(0), robots)
    nets = jax.vmap(lambda key: random_network(key, n, 0.21))(keys)
    params = jax.vmap(lambda net: robot.make_params(net, paper_arena(), jnp.arange(24)))(nets)
    states = jax.vmap(lambda key: robot.init_state(key, n))(keys)
    states = jax.vmap(lambda p, s: robot._rollout(p, s, 50)[0])(params, states)  # spread out
    params, states = shard(params, robots), shard(states, robots)
    plain = bn.update

    def compiled(a):
        def first(net, x, inputs_t=None):
            it = bn.planar_inputs(net) if inputs_t is None else inputs_t
            return jnp.concatenate([bn._update(it[:, :a], net.tables[:a], x), x[a:]])

        bn.update = plain if a == n else first  # robot.control calls bn.update when traced
        try:
            f = per_device(jax.vmap(lambda p, s: robot._rollout(p, s, ticks)[:2]))
            jax.block_until_ready(f(params, states))
        finally:
            bn.update = plain
        return f

    forms = {a: compiled(a) for a in dict.fromkeys([n, *counts])}
    times = {a: [] for a in forms}
    for _ in range(rounds):
        for a, f in forms.items():
            t = time.perf_counter()
            jax.block_until_ready(f(params, states))
            times[a].append((time.perf_counter() - t) / (ticks * robots) * 1e9)
    return {a: (float(np.median(v)), v) for a, v in times.items()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[100, 1000])
    ap.add_argument("--bias", type=float, nargs="+", default=[0.1, 0.21, 0.5, 0.79, 0.9])
    ap.add_argument("--networks", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cost", type=int, metavar="A", help="time the update forms with A of n = 1000 nodes")
    ap.add_argument("--tick", type=int, nargs="+", metavar="A", help="time the trial loop with A of n = 1000 nodes")
    ap.add_argument("--robots", type=int, help="robots to time (500 for --cost, 1000 for --tick)")
    ap.add_argument("--rounds", type=int, default=5, help="rounds side by side for --cost and --tick")
    a = ap.parse_args(argv)
    if a.tick is not None:
        robots = a.robots or 1000
        res = tick_cost(a.tick, robots, rounds=a.rounds)
        base = res[1000][0]
        print(f"n = 1000, {robots} robots, {jax.device_count()} devices, 200 ticks; ns a robot-step, median of {a.rounds} rounds\n")
        for k, (med, v) in res.items():
            print(f"- A = {k}: {med:.0f}, {med / base:.3f} of the plain tick ({', '.join(f'{t:.0f}' for t in v)})")
        return
    if a.cost is not None:
        print(f"n = 1000, A = {a.cost}, {a.robots or 500} robots, 100 ticks; ns per node of n, median of {a.rounds} rounds\n")
        for k, (med, v) in cost(a.cost, a.robots or 500, rounds=a.rounds).items():
            print(f"- {k}: {med:.2f} ({', '.join(f'{t:.2f}' for t in v)})")
        return
    print(f"{a.networks} networks a cell, seed {a.seed}; fractions of n\n")
    print("| n | bias | constant (theory) | not constant, max | needed: mean | p99 | max |")
    print("|---|---|---|---|---|---|---|")
    for n in a.n:
        rows = [(b, counts(n, b, a.networks, a.seed)) for b in a.bias]
        for b, c in rows:
            print(f"| {n} | {b} | {c['const_mean']:.3f} ({c['const_theory']:.3f}) | {c['nonconst_max']:.3f} "
                  f"| {c['need_mean']:.3f} | {c['need_p99']:.3f} | {c['need_max']:.3f} |")
        m = {key: np.mean([c[key] for _, c in rows]) for key in rows[0][1]}
        print(f"| {n} | mean of the biases | {m['const_mean']:.3f} | {m['nonconst_max']:.3f} "
              f"| {m['need_mean']:.3f} | {m['need_p99']:.3f} | {m['need_max']:.3f} |")


if __name__ == "__main__":
    main()
