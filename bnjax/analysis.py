"""The regime and the information flow of a robot's Boolean network, measured.

Definitions, sources, approximations and measured costs: `docs/analysis.md`.

Every function here is pure JAX on one network (or one recorded stream); put `jax.vmap`
outside for a batch (the tests check that vmapped results equal per-network ones).
Results with several fields are frozen dataclasses registered as pytrees; their static
fields (estimator names, history lengths, sample counts) are pytree metadata, so they
survive `jit` and `vmap` unchanged.

Four groups:
  * free network: `node_sensitivity`, `average_sensitivity`, `derrida`, `attractors`,
    `attractors_from`;
  * closed loop, from a recorded trial: `replay` (the node trajectory rebuilt exactly
    from the recorded sensor bits), `clamped_nodes`, `closed_loop_sensitivity`,
    `closed_loop_derrida`, `overwrites`;
  * information on discrete streams (plug-in or Miller-Madow, optional shuffled
    surrogates): `entropy_rate`, `active_information`, `predictive_information`,
    `transfer_entropy`, `integrated_information`;
  * symbols: `pack_bits`, `hash_bits`, `symbols`, `pack_state`, `observed_alphabet`,
    `all_bipartitions`, `random_bipartitions`.
Entropies and informations are in bits.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from bnjax import network as bn
from bnjax import robot

#: Samples per joint state below which the information estimators refuse (Panzeri et al.
#: 2007: about four trials per response bin with a bias correction).
MIN_PER_BIN = 4.0
ESTIMATORS = ("plugin", "miller-madow")
FREE_STATES = ("visited", "uniform")


def _static(**kw):
    return dataclasses.field(metadata={"static": True}, **kw)


def _is_concrete(*xs) -> bool:
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(xs))


# ============================================================================ sensitivity
def _slot_structure(inputs: jax.Array):
    """Per node and input slot: the table-index mask that flips every slot reading the same
    node as slot a (int32[n, k]); whether slot a is that node's first slot (bool[n, k]);
    which table indices are consistent with repeated inputs (bool[n, 2**k]).

    For a network with distinct inputs (every `random_network`) the masks are 1 << a, every
    slot is first and every index consistent; `BooleanNetwork.from_arrays` pads k < 3 with
    repeated inputs, whose table ignores the padding, and these rules make that exact.
    """
    k = inputs.shape[-1]
    same = inputs[:, :, None] == inputs[:, None, :]  # [n, a, b]
    pw = (1 << jnp.arange(k)).astype(jnp.int32)
    flip = jnp.sum(jnp.where(same, pw[None, None, :], 0), axis=-1)
    earlier = jnp.arange(k)[None, :] < jnp.arange(k)[:, None]  # [a, b]: b < a
    first = ~jnp.any(same & earlier[None], axis=-1)
    bits = (jnp.arange(2**k)[:, None] >> jnp.arange(k)[None, :]) & 1  # [2**k, k]
    agree = bits[:, :, None] == bits[:, None, :]  # [2**k, a, b]
    consistent = jnp.all(~same[:, None] | agree[None], axis=(-2, -1))
    return flip, first, consistent, bits


def _out(tables: jax.Array, idx: jax.Array) -> jax.Array:
    """Table output (0/1, int32) at index idx; tables [n] broadcast against idx [n, ...]."""
    t = tables.reshape(tables.shape + (1,) * (idx.ndim - tables.ndim))
    return ((t >> idx.astype(tables.dtype)) & 1).astype(jnp.int32)


def _changes(net: bn.BooleanNetwork, flip: jax.Array) -> jax.Array:
    """bool[n, 2**k, k]: whether flipping slot a's node changes node i's output at table
    index j (flip: the slot masks of `_slot_structure`)."""
    k = net.k
    idx = jnp.arange(2**k, dtype=jnp.int32)[None, :, None]  # [1, 2**k, 1]
    base = _out(net.tables, jnp.broadcast_to(idx, (net.n, 2**k, 1)))
    return base != _out(net.tables, idx ^ flip[:, None, :])


def _weighted_sensitivity(net: bn.BooleanNetwork, weights: jax.Array, use: jax.Array) -> jax.Array:
    """float32[n]: sum over counted slots a (use[n, k]) of the weighted fraction of table
    indices (weights[n, 2**k] >= 0) at which flipping slot a's node changes the output."""
    flip, _, _, _ = _slot_structure(net.inputs)
    change = _changes(net, flip) & use[:, None, :]
    w = weights.astype(jnp.float32)
    frac = jnp.sum(w[:, :, None] * change, axis=1) / jnp.maximum(jnp.sum(w, axis=1), 1e-30)[:, None]
    return jnp.sum(frac, axis=1)


@jax.jit
def node_sensitivity(net: bn.BooleanNetwork) -> jax.Array:
    """float32[n]: each node's average sensitivity, exact from its truth table.

    s_i = sum over the node's (distinct) inputs j of the fraction of the 2**k input
    combinations at which flipping input j changes the output (0 for a constant, 1 for a
    copy, k for a k-input XOR). Unit: inputs (0..k).
    """
    _, first, consistent, _ = _slot_structure(net.inputs)
    return _weighted_sensitivity(net, consistent, first)


def average_sensitivity(net: bn.BooleanNetwork) -> jax.Array:
    """float32[]: the mean of `node_sensitivity` over the n nodes (the expected number of
    nodes a single uniformly random flip changes after one step from a uniformly random
    state; 2kb(1-b) in expectation for tables of bias b)."""
    return jnp.mean(node_sensitivity(net))


# ============================================================================ Derrida map
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Derrida:
    """The Derrida map as counts of nodes.

    Attributes:
      d: int32[D] Hamming distances (number of flipped nodes) of the state pairs.
      h: float32[D] mean Hamming distance (number of differing nodes) one synchronous
        step later.
      sem: float32[D] standard error of each mean (sample std / sqrt(samples)).
      slope: float32[] least-squares slope through the origin of h against d over the
        first `fit` distances: sum(d h) / sum(d^2) (dimensionless; 1 on the critical line).
      fit: number of distances in the slope fit (static). samples: pairs per distance
        (static).
    """

    d: jax.Array
    h: jax.Array
    sem: jax.Array
    slope: jax.Array
    fit: int = _static(default=3)
    samples: int = _static(default=0)


def _check_distances(ds, fit: int, samples: int, limit: int, what: str):
    ds = tuple(int(d) for d in ds)
    if not ds or any(d < 1 for d in ds) or list(ds) != sorted(set(ds)):
        raise ValueError(f"ds = {ds}: distances must be a non-empty, strictly increasing tuple of integers >= 1")
    if ds[-1] > limit:
        raise ValueError(f"ds = {ds}: the largest distance {ds[-1]} exceeds {what} = {limit}")
    if not 1 <= fit <= len(ds):
        raise ValueError(f"fit = {fit}: must lie in [1, len(ds) = {len(ds)}]")
    if samples < 2:
        raise ValueError(f"samples = {samples}: at least 2 pairs per distance are needed for a standard error")
    return ds


def _derrida_counts(net, refs, free, key, ds, samples):
    """int32[samples, D]: for each sample, a reference state refs(key) -> uint8[n] and the
    first max(ds) free nodes of a uniformly random order (the top max(ds) of iid float32
    uniforms, `lax.top_k`: ~10x cheaper than a full argsort at n = 1000; a tie, which has
    probability ~ n max(ds) / 2**23 per sample, prefers the lower node index); the first d
    of that order are flipped for every d (nested flip sets: common random numbers across
    d); count differing free nodes after one update."""
    n = net.n
    inputs_t = bn.planar_inputs(net)
    d = jnp.asarray(ds, jnp.int32)
    top = ds[-1]

    def one(k):
        k_ref, k_ord = jax.random.split(k)
        x = refs(k_ref)
        u = jnp.where(free, jax.random.uniform(k_ord, (n,)), -1.0)  # non-free nodes never drawn
        order = jax.lax.top_k(u, top)[1]
        rank = jnp.full((n,), top, jnp.int32).at[order].set(jnp.arange(top, dtype=jnp.int32))
        flips = (rank[None, :] < d[:, None]).astype(jnp.uint8)  # [D, n], exactly d flips
        y0 = bn.update(net, x, inputs_t)
        ys = jax.vmap(lambda xx: bn.update(net, xx, inputs_t))(x[None, :] ^ flips)
        return jnp.sum((ys != y0[None, :]) & free[None, :], axis=1, dtype=jnp.int32)

    return jax.vmap(one)(jax.random.split(key, samples))


def _derrida_result(counts, ds, fit, samples):
    h = counts.astype(jnp.float32)
    mean = jnp.mean(h, axis=0)
    sem = jnp.std(h, axis=0, ddof=1) / math.sqrt(samples)
    d = jnp.asarray(ds, jnp.float32)
    slope = jnp.sum(d[:fit] * mean[:fit]) / jnp.sum(d[:fit] ** 2)
    return Derrida(jnp.asarray(ds, jnp.int32), mean, sem, slope, fit, samples)


def derrida(net: bn.BooleanNetwork, key: jax.Array, ds=tuple(range(1, 11)), samples: int = 1000,
            fit: int = 3) -> Derrida:
    """The Derrida map of the free network, sampled.

    For each of `samples` draws: a uniformly random state x (uint8[n]) and, for every d in
    `ds`, the state x' with the first d nodes of one uniformly random node order flipped
    (so the pairs at distance d are uniform and the flip sets nested); h(d) is the mean
    Hamming distance between update(x) and update(x'), as a count of nodes.

    Args:
      net: one network. key: PRNG key.
      ds: strictly increasing distances (counts of nodes, <= n; static).
      samples: pairs per distance (static). fit: points in the slope fit (static).
    Returns:
      `Derrida`; E[h(1)] equals `average_sensitivity(net)` exactly.
    """
    ds = _check_distances(ds, fit, samples, net.n, "n")
    return _derrida_jit(net, key, ds, samples, fit)


@partial(jax.jit, static_argnames=("ds", "samples", "fit"))
def _derrida_jit(net, key, ds, samples, fit):
    n = net.n
    refs = lambda k: jax.random.bernoulli(k, 0.5, (n,)).astype(jnp.uint8)
    counts = _derrida_counts(net, refs, jnp.ones((n,), bool), key, ds, samples)
    return _derrida_result(counts, ds, fit, samples)


# ============================================================================ attractors
@jax.jit
def pack_state(x: jax.Array) -> jax.Array:
    """uint8[..., n] node values -> uint32[..., ceil(n/32)]: bit b of word w is node 32w+b."""
    n = x.shape[-1]
    w = -(-n // 32)
    pad = jnp.zeros(x.shape[:-1] + (32 * w - n,), jnp.uint32)
    v = jnp.concatenate([x.astype(jnp.uint32), pad], axis=-1).reshape(x.shape[:-1] + (w, 32))
    return jnp.sum(v << jnp.arange(32, dtype=jnp.uint32), axis=-1, dtype=jnp.uint32)


def _lex_less(a, b):
    """Whether uint32[W] a precedes b lexicographically (word 0 first)."""
    neq = a != b
    i = jnp.argmax(neq)
    return jnp.any(neq) & (a[i] < b[i])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Attractors:
    """Where the free network goes from each of M initial states.

    Attributes:
      transient: int32[M] steps before the trajectory first enters its cycle (0 when the
        initial state lies on it); -1 where capped.
      cycle: int32[M] cycle length (1 for a fixed point); -1 where capped.
      capped: bool[M] whether Brent's search hit the step cap before finding a repeat.
      canonical: uint32[M, ceil(n/32)] the cycle's canonical state: its lexicographically
        smallest `pack_state` word vector (word 0 first); zeros where capped.
      label: int32[M] index of the start's attractor among the distinct attractors found,
        numbered in canonical order from 0; -1 where capped.
      count: int32[] number of distinct attractors among the starts that were not capped.
      capped_count: int32[] number of capped starts (reported, never dropped silently).
      max_steps: int32[] the cap.
    """

    transient: jax.Array
    cycle: jax.Array
    capped: jax.Array
    canonical: jax.Array
    label: jax.Array
    count: jax.Array
    capped_count: jax.Array
    max_steps: jax.Array


def _brent(step, x0, max_steps):
    """(transient mu, cycle lambda, capped, canonical words) of one start, Brent (1980)."""

    def differ(a, b):
        return jnp.any(a != b)

    # Phase 1: the hare runs ahead; the tortoise teleports to it at powers of two.
    def c1(c):
        tort, hare, power, lam, steps = c
        return differ(tort, hare) & (steps < max_steps)

    def b1(c):
        tort, hare, power, lam, steps = c
        reset = power == lam
        tort = jnp.where(reset, hare, tort)
        power = jnp.where(reset, 2 * power, power)
        lam = jnp.where(reset, 0, lam)
        return tort, step(hare), power, lam + 1, steps + 1

    one = jnp.int32(1)
    tort, hare, _, lam, _ = jax.lax.while_loop(c1, b1, (x0, step(x0), one, one, one))
    capped = differ(tort, hare)

    # Phase 2: hare lam steps ahead of x0, then both advance until they meet: mu.
    _, hare = jax.lax.while_loop(lambda c: (c[0] < lam) & ~capped, lambda c: (c[0] + 1, step(c[1])),
                                 (jnp.int32(0), x0))
    tort, _, mu = jax.lax.while_loop(lambda c: differ(c[0], c[1]) & ~capped,
                                     lambda c: (step(c[0]), step(c[1]), c[2] + 1), (x0, hare, jnp.int32(0)))

    # Phase 3: walk the cycle once from its entry point, keeping the smallest packed state.
    def b3(c):
        i, x, best = c
        x = step(x)
        p = pack_state(x)
        return i + 1, x, jnp.where(_lex_less(p, best), p, best)

    _, _, best = jax.lax.while_loop(lambda c: (c[0] < lam) & ~capped, b3, (one, tort, pack_state(tort)))
    return (jnp.where(capped, -1, mu), jnp.where(capped, -1, lam), capped,
            jnp.where(capped, jnp.zeros_like(best), best))


def _label(canonical, capped):
    """Distinct-row labels in canonical order (capped rows last, labelled -1) and count."""
    m, w = canonical.shape
    keys = tuple(canonical[:, j] for j in reversed(range(w))) + (capped.astype(jnp.uint32),)
    order = jnp.lexsort(keys)  # primary key: capped; then word 0, word 1, ...
    rows = canonical[order]
    new = jnp.concatenate([jnp.ones((1,), bool), jnp.any(rows[1:] != rows[:-1], axis=1)])
    new = new | jnp.concatenate([jnp.ones((1,), bool), capped[order][1:] != capped[order][:-1]])
    group = jnp.cumsum(new, dtype=jnp.int32) - 1
    label = jnp.zeros((m,), jnp.int32).at[order].set(group)
    label = jnp.where(capped, -1, label)
    return label, jnp.max(label) + 1


def attractors_from(net: bn.BooleanNetwork, x0: jax.Array, max_steps=10_000) -> Attractors:
    """Transient, cycle and attractor of the free network from given initial states.

    Args:
      net: one network. x0: uint8[M, n] initial states.
      max_steps: cap on the updates of Brent's first phase per start (>= 1; an integer
        or a traced int32 scalar: changing it does not recompile); a start whose
        transient + cycle is too long for it is flagged `capped`.
    Returns:
      `Attractors`.
    """
    if _is_concrete(max_steps):
        m = np.asarray(max_steps)
        if m.ndim or not np.issubdtype(m.dtype, np.integer) or int(m) < 1:
            raise ValueError(f"max_steps = {max_steps!r}: must be an integer >= 1")
    if x0.ndim != 2 or x0.shape[1] != net.n:
        raise ValueError(f"x0 has shape {x0.shape}: must be [M, n = {net.n}]")
    return _attractors_jit(net, x0, jnp.asarray(max_steps, jnp.int32))


@jax.jit
def _attractors_jit(net, x0, max_steps):
    inputs_t = bn.planar_inputs(net)
    step = lambda x: bn.update(net, x, inputs_t)
    mu, lam, capped, canon = jax.vmap(lambda x: _brent(step, x, max_steps))(x0.astype(jnp.uint8))
    label, count = _label(canon, capped)
    return Attractors(mu, lam, capped, canon, label, count, jnp.sum(capped, dtype=jnp.int32), max_steps)


def attractors(net: bn.BooleanNetwork, key: jax.Array, starts: int = 100, max_steps=10_000) -> Attractors:
    """`attractors_from` uniformly random initial states (`starts` of them, static)."""
    if isinstance(starts, bool) or not isinstance(starts, (int, np.integer)) or starts < 1:
        raise ValueError(f"starts = {starts!r}: must be an integer >= 1 (random initial states)")
    x0 = jax.random.bernoulli(key, 0.5, (starts, net.n)).astype(jnp.uint8)
    return attractors_from(net, x0, max_steps)


# ============================================================================ closed loop
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Replay:
    """The node trajectory of a recorded trial, rebuilt from its sensor bits.

    Attributes:
      nodes: uint8[T, n] node values after tick t's update (the values that set
        `wheels[t]`; `nodes[-1]` is the trial's final `State.nodes`).
      fed: uint8[T, n] the state tick t's update read: nodes[t-1] (the initial
        `State.nodes` for t = 0) with each sensor-fed node overwritten by the sensor bits
        of tick t-1 (the initial `State.bits` for t = 0), highest sensor winning.
      wheels: uint8[T, 2] wheel ON bits driving tick t (equal to the recorded ones).
      updated: bool[T] whether tick t updated the network (false only in a life's first
        tick, where nothing updates and `fed` is unused).
    """

    nodes: jax.Array
    fed: jax.Array
    wheels: jax.Array
    updated: jax.Array


def replay(params: robot.Params, state: robot.State, traj) -> Replay:
    """Rebuild the node trajectory of `robot.rollout(params, state, T, record=True)`.

    Args:
      params: the trial's params (network, coupling, dual). state: the state the trial
        started from. traj: its recorded `robot.Tick` (only `bits`, uint8[T, S], is read)
        or the bits array itself.
    Returns:
      `Replay`, exact: it runs `robot.control` on the recorded bits, tick by tick.
    """
    bits = traj.bits if isinstance(traj, robot.Tick) else traj
    return _replay_jit(params, state, jnp.asarray(bits).astype(state.bits.dtype))


@jax.jit
def _replay_jit(params, state, bits):
    n = state.nodes.shape[-1]
    widx = robot.write_index(params.coupling, n)
    inputs_t = bn.planar_inputs(params.network)

    def body(st, b):
        x = st.nodes.at[widx].set(st.bits, mode="drop")
        nodes, wheels = robot.control(params, st, widx, inputs_t)
        out = (nodes, x, wheels, st.primed)
        return dataclasses.replace(st, nodes=nodes, wheels=wheels, bits=b, primed=jnp.asarray(True)), out

    _, (nodes, fed, wheels, updated) = jax.lax.scan(body, state, bits)
    return Replay(nodes, fed, wheels, updated)


def clamped_nodes(coupling: jax.Array, n: int) -> jax.Array:
    """bool[n]: the nodes some sensor overwrites every tick (coupling int32[S], each in
    [0, n): checked where coupling is concrete)."""
    coupling = jnp.asarray(coupling)
    if coupling.size and _is_concrete(coupling):
        c = np.asarray(coupling)
        bad = c[(c < 0) | (c >= n)]
        if bad.size:
            raise ValueError(f"coupling maps a sensor to node {int(bad[0])}; nodes are 0..{n - 1}")
    return jnp.zeros((n,), bool).at[coupling].set(True)


def _check_free_states(free_states) -> bool:
    """Whether the mode is "uniform" (a Python bool, passed traced: both modes share one
    compiled program)."""
    if free_states not in FREE_STATES:
        raise ValueError(f"free_states = {free_states!r}: allowed: {', '.join(map(repr, FREE_STATES))}")
    return free_states == "uniform"


def _closed_tick_sensitivity(net, clamped, x, uniform, count, consistent, bits):
    """float32[]: sum over free nodes i of the number of free inputs whose flip changes
    node i's next value at fed state x (visited) or averaged over the free inputs' values
    with the clamped ones at x (uniform), divided by the number of free nodes.
    count[n, 2**k]: at each table index, the number of counted free-input slots whose flip
    changes the output (tick-independent: the coupling is fixed within a trial)."""
    free = ~clamped
    cl = clamped[net.inputs]  # [n, k] slot reads a clamped node
    xv = x[net.inputs].astype(jnp.int32)  # [n, k]
    idx = jnp.sum(xv << jnp.arange(net.k), axis=1)
    s_visited = jnp.take_along_axis(count, idx[:, None], axis=1)[:, 0]
    match = ~cl[:, None, :] | (bits[None, :, :] == xv[:, None, :])  # [n, 2**k, k]
    w = (consistent & jnp.all(match, axis=-1)).astype(jnp.float32)
    s_uniform = jnp.sum(w * count, axis=1) / jnp.maximum(jnp.sum(w, axis=1), 1.0)
    s = jnp.where(uniform, s_uniform, s_visited)
    return jnp.sum(jnp.where(free, s, 0.0)) / jnp.maximum(jnp.sum(free), 1)


def closed_loop_sensitivity(net: bn.BooleanNetwork, coupling: jax.Array, rep: Replay,
                            free_states: str = "visited") -> jax.Array:
    """float32[]: the network's sensitivity as the robot runs it, sensor nodes clamped.

    A clamped node's next value is the sensor bit, not its function, and a flip of a
    clamped node does not propagate (the sensor overwrites it first). At each updated tick
    t the count is, over free nodes i, the number of free inputs of i whose flip changes
    f_i, evaluated at the state the update read (`rep.fed[t]`, free_states = "visited") or
    averaged uniformly over the free inputs' values with the clamped inputs at their
    recorded sensor values ("uniform"); divided by the number of free (unclamped) nodes
    and averaged over the updated ticks. Unit: nodes per free node (1 on the critical
    line). Both modes share one compiled program.
    """
    return _closed_sensitivity_jit(net, coupling, rep, _check_free_states(free_states))


@jax.jit
def _closed_sensitivity_jit(net, coupling, rep, uniform):
    clamped = clamped_nodes(coupling, net.n)
    flip, first, consistent, bits = _slot_structure(net.inputs)
    use = first & ~clamped[net.inputs]  # counted slots: first of their node, and free
    count = jnp.sum(_changes(net, flip) & use[:, None, :], axis=-1).astype(jnp.float32)  # [n, 2**k]

    def body(total, xs):  # a scan, not a vmap over ticks: memory O(n), not O(T n 2**k k)
        x, updated = xs
        v = _closed_tick_sensitivity(net, clamped, x, uniform, count, consistent, bits)
        return total + jnp.where(updated, v, 0.0), None

    total, _ = jax.lax.scan(body, jnp.float32(0.0), (rep.fed, rep.updated))
    return total / jnp.sum(rep.updated)


def closed_loop_derrida(net: bn.BooleanNetwork, coupling: jax.Array, rep: Replay, key: jax.Array,
                        ds=tuple(range(1, 11)), samples: int = 1000, fit: int = 3,
                        free_states: str = "visited") -> Derrida:
    """The Derrida map of the network as the robot runs it, sensor nodes clamped.

    Each draw picks an updated tick t uniformly; the reference is `rep.fed[t]` (its free
    nodes replaced by uniform random bits when free_states = "uniform"); d free nodes are
    flipped (uniform, nested across d); h(d) counts the free nodes whose next values
    differ (clamped nodes get the sensor bit in both copies). E[h(1)] equals
    `closed_loop_sensitivity(net, coupling, rep, free_states)` exactly.

    Args: as `derrida`, plus coupling int32[S] and `rep` from `replay`; ds <= n - S.
    """
    uniform = _check_free_states(free_states)
    ds = _check_distances(ds, fit, samples, net.n - coupling.shape[0], "n - number of sensors")
    return _closed_derrida_jit(net, coupling, rep, key, ds, samples, fit, uniform)


@partial(jax.jit, static_argnames=("ds", "samples", "fit"))
def _closed_derrida_jit(net, coupling, rep, key, ds, samples, fit, uniform):
    n = net.n
    free = ~clamped_nodes(coupling, n)
    logits = jnp.where(rep.updated, 0.0, -jnp.inf)

    def refs(k):
        k_t, k_x = jax.random.split(k)
        x = rep.fed[jax.random.categorical(k_t, logits)]
        return jnp.where(free & uniform, jax.random.bernoulli(k_x, 0.5, (n,)).astype(jnp.uint8), x)

    counts = _derrida_counts(net, refs, free, key, ds, samples)
    return _derrida_result(counts, ds, fit, samples)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Overwrites:
    """How often the sensors overwrite each node.

    Attributes:
      overwritten: float32[n] fraction of updated ticks in which a sensor bit replaced the
        node's value before the update (1 for coupled nodes, 0 otherwise, within a trial).
      changed: float32[n] fraction of updated ticks in which that bit differed from the
        value the node had (its value after the previous tick's update).
      ticks: int32[] number of updated ticks (the denominator; NaN fractions when 0).
    """

    overwritten: jax.Array
    changed: jax.Array
    ticks: jax.Array


@jax.jit
def overwrites(params: robot.Params, state: robot.State, rep: Replay) -> Overwrites:
    """`Overwrites` of a replayed trial (params and start state as given to `replay`)."""
    n = state.nodes.shape[-1]
    prev = jnp.concatenate([state.nodes[None].astype(jnp.uint8), rep.nodes[:-1]], axis=0)
    w = rep.updated
    ticks = jnp.sum(w, dtype=jnp.int32)
    written = jnp.zeros((n + 1,), bool).at[robot.write_index(params.coupling, n)].set(True)[:n]
    denom = jnp.where(ticks > 0, ticks, jnp.nan).astype(jnp.float32)
    changed = jnp.sum((rep.fed != prev) & w[:, None], axis=0) / denom
    overwritten = written.astype(jnp.float32) * ticks / denom
    return Overwrites(overwritten, changed, ticks)


# ============================================================================ symbols
@jax.jit
def pack_bits(bits: jax.Array) -> jax.Array:
    """uint8/bool[..., m] -> int32[...] symbol sum_j 2**j bits[j] (alphabet 2**m, m <= 30)."""
    m = bits.shape[-1]
    if m > 30:
        raise ValueError(f"pack_bits: {m} bits do not fit a non-negative int32 symbol (at most 30); use hash_bits")
    return jnp.sum(bits.astype(jnp.int32) << jnp.arange(m, dtype=jnp.int32), axis=-1, dtype=jnp.int32)


@jax.jit
def hash_bits(bits: jax.Array) -> jax.Array:
    """uint8/bool[..., m] -> int32[...] in [0, 2**31): FNV-1a over the `pack_state` words,
    then MurmurHash3's 32-bit finaliser. Equal bit vectors give equal symbols; K distinct
    vectors collide with probability below K**2 / 2**32 (about 3e-4 for K = 1200)."""
    words = pack_state(bits.astype(jnp.uint8))
    h = jnp.full(words.shape[:-1], 2166136261, jnp.uint32)
    for j in range(words.shape[-1]):
        h = (h ^ words[..., j]) * jnp.uint32(16777619)
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    h = h ^ (h >> 16)
    return (h >> 1).astype(jnp.int32)


@jax.jit
def symbols(bits: jax.Array) -> jax.Array:
    """uint8/bool[..., m] -> int32[...]: `pack_bits` for m <= 30 (exact), else `hash_bits`."""
    return pack_bits(bits) if bits.shape[-1] <= 30 else hash_bits(bits)


def observed_alphabet(x) -> int:
    """Host-side: the number of distinct symbols in x (int[T]) or rows (int[T, m]).
    Passing it as the alphabet is optimistic: unobserved symbols are assumed impossible."""
    x = np.asarray(x)
    return int(len(np.unique(x.reshape(x.shape[0], -1), axis=0)))


def all_bipartitions(m: int) -> np.ndarray:
    """bool[2**(m-1) - 1, m]: every bipartition of m nodes once (node 0 in part A, True)."""
    if not 2 <= m <= 20:
        raise ValueError(f"m = {m}: all_bipartitions enumerates 2**(m-1) - 1 partitions; allowed 2 <= m <= 20")
    codes = np.arange(2 ** (m - 1) - 1)  # bits of nodes 1..m-1 in part A; all set excluded
    rest = ((codes[:, None] >> np.arange(m - 1)) & 1).astype(bool)
    return np.concatenate([np.ones((len(codes), 1), bool), rest], axis=1)


def random_bipartitions(key: jax.Array, m: int, count: int) -> jax.Array:
    """bool[count, m]: bipartitions with part A's size uniform in 1..m-1 and its nodes a
    uniform subset of that size (possibly repeated across rows)."""
    if m < 2:
        raise ValueError(f"m = {m}: a bipartition needs at least 2 nodes")
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError(f"count = {count!r}: must be an integer >= 1 (bipartitions to draw)")

    def one(k):
        k_s, k_p = jax.random.split(k)
        size = jax.random.randint(k_s, (), 1, m)
        rank = jnp.zeros((m,), jnp.int32).at[jax.random.permutation(k_p, m)].set(jnp.arange(m, dtype=jnp.int32))
        return rank < size

    return jax.vmap(one)(jax.random.split(key, count))


# ============================================================================ information
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Information:
    """An information estimate on discrete streams, in bits.

    Attributes:
      value: float32[] the estimate (bits).
      surrogate_mean, surrogate_std: float32[] mean and std of the same estimate over
        `surrogates` shuffled surrogates (NaN without surrogates).
      p_value: float32[] (1 + #surrogates >= value) / (1 + surrogates) (NaN without).
      measure, estimator ("plugin" or "miller-madow"), history (k: destination or
      stream history), samples (N, the number of aligned samples), surrogates,
      source_history (l, transfer entropy only, else 0), delay (transfer entropy only,
      else 0): static.
    """

    value: jax.Array
    surrogate_mean: jax.Array
    surrogate_std: jax.Array
    p_value: jax.Array
    measure: str = _static(default="")
    estimator: str = _static(default="plugin")
    history: int = _static(default=0)
    samples: int = _static(default=0)
    surrogates: int = _static(default=0)
    source_history: int = _static(default=0)
    delay: int = _static(default=0)


def _run_entropy(new: jax.Array, estimator: str) -> jax.Array:
    """float32[]: entropy (bits) of N sorted samples whose groups start where new[i] is
    true (new[0] true): plug-in H = log2 N - sum_g c_g log2 c_g / N over the group counts
    c_g (read at each group's last sample, no scatter), plus (K - 1) / (2 N ln 2) for
    Miller-Madow, K the number of groups observed."""
    n = new.shape[0]
    idx = jnp.arange(n, dtype=jnp.int32)
    start = jax.lax.cummax(jnp.where(new, idx, 0))
    last = jnp.concatenate([new[1:], jnp.ones((1,), bool)])
    c = (idx - start + 1).astype(jnp.float32)
    h = math.log2(n) - jnp.sum(jnp.where(last, c * jnp.log2(c), 0.0)) / n
    if estimator == "miller-madow":
        h = h + (jnp.sum(new) - 1) / (2.0 * n * math.log(2.0))
    return h


def _chain(z: jax.Array, order: tuple, prefixes: tuple, estimator: str) -> list:
    """Entropies of the column sets order[:p] for each p in prefixes, from one sort of the
    rows of z[:, order] (lexicographic, order[0] first): the samples sharing a prefix are
    then contiguous, so one sort serves every nested set. p = 0 gives 0."""
    cols = z[:, list(order)]
    n, c = cols.shape
    if c == 1:
        rows = jnp.sort(cols[:, 0])[:, None]
    else:
        rows = cols[jnp.lexsort(tuple(cols[:, j] for j in reversed(range(c))))]
    changed = jnp.cumsum(rows[1:] != rows[:-1], axis=1) > 0  # [N-1, c]: prefix j+1 differs
    first = jnp.ones((1,), bool)
    return [jnp.float32(0.0) if p == 0 else _run_entropy(jnp.concatenate([first, changed[:, p - 1]]), estimator)
            for p in prefixes]


def _combine(z, chains, estimator, touched_only=None):
    """sum of coef * H(z[:, order[:p]]) over chains = ((order, ((p, coef), ...)), ...);
    with touched_only (a set of columns), only the terms whose sets meet it."""
    total = jnp.float32(0.0)
    for order, terms in chains:
        if touched_only is not None:
            terms = tuple(t for t in terms if set(order[: t[0]]) & touched_only)
        if not terms:
            continue
        hs = _chain(z, order, tuple(p for p, _ in terms), estimator)
        total = total + sum(coef * h for (_, coef), h in zip(terms, hs))
    return total


def _estimate(z, chains, permute, estimator, surrogates, key):
    """value = sum coef H(z[:, order[:p]]) over the chains' terms; surrogates permute the
    rows of the columns `permute` in time (the other columns keep their order) and
    recompute only the terms whose column sets meet them."""
    value = _combine(z, chains, estimator)
    if surrogates == 0:
        nan = jnp.float32(jnp.nan)
        return value, nan, nan, nan
    touched = set(permute)
    fixed = value - _combine(z, chains, estimator, touched)
    pc = jnp.asarray(permute)

    def surr(k):
        perm = jax.random.permutation(k, z.shape[0])
        zz = z.at[:, pc].set(z[perm][:, pc])
        return fixed + _combine(zz, chains, estimator, touched)

    s = jax.vmap(surr)(jax.random.split(key, surrogates))
    p = ((1.0 + jnp.sum(s >= value)) / (1.0 + surrogates)).astype(jnp.float32)
    return value, jnp.mean(s), jnp.std(s), p


def _check_info_args(measure, estimator, surrogates, key, min_per_bin):
    if estimator not in ESTIMATORS:
        raise ValueError(f"{measure}: estimator = {estimator!r}; allowed: {', '.join(map(repr, ESTIMATORS))}")
    if isinstance(surrogates, bool) or not isinstance(surrogates, (int, np.integer)) or surrogates < 0:
        raise ValueError(f"{measure}: surrogates = {surrogates!r}; must be an integer >= 0")
    if surrogates > 0 and key is None:
        raise ValueError(f"{measure}: surrogates = {surrogates} need a PRNG key (key=...)")
    if not min_per_bin > 0:
        raise ValueError(f"{measure}: min_per_bin = {min_per_bin}; must be > 0")


def _check_int(measure, name, value, lo):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{measure}: {name} = {value!r}; must be an integer >= {lo}")


def _check_samples(measure, n_samples, bins, what, min_per_bin, hint=None):
    if n_samples < 2:
        n = max(n_samples, 0)
        raise ValueError(f"{measure}: {n} sample{'' if n == 1 else 's'} (the history or lag takes nearly the "
                         f"whole stream); at least 2 are needed; {hint or 'use a longer stream'}")
    hint = hint or "use a shorter history, a coarser alphabet or a longer stream"
    need = min_per_bin * bins
    if n_samples < need:
        raise ValueError(f"{measure}: {n_samples} samples are too few for {what} = {bins} joint states: the "
                         f"estimate needs at least {min_per_bin:g} per joint state ({need:g} samples); {hint}")


def _stream(x, measure, name="x", alphabet=None, alphabet_name="alphabet"):
    """x as int32[T], refused unless it is a 1-D stream of integer (or bool) symbols and,
    where x is concrete (not traced), it holds at most `alphabet` distinct symbols: more
    means the refusal check counted too few joint states. The symbols are labels (hashed
    ones too: `symbols`), so their values are not checked, only their number. Under jit
    or vmap it cannot be checked; the estimate itself never depends on the alphabet."""
    x = jnp.asarray(x)
    if x.ndim != 1:
        raise ValueError(f"{measure}: {name} has shape {x.shape}; must be a 1-D symbol stream int[T] "
                         f"(combine bits with pack_bits or symbols first)")
    _check_symbols(measure, name, x, alphabet, alphabet_name)
    return x.astype(jnp.int32)


def _check_symbols(measure, name, x, alphabet, alphabet_name):
    if not (jnp.issubdtype(x.dtype, jnp.integer) or x.dtype == jnp.bool_):
        raise ValueError(f"{measure}: {name} has dtype {x.dtype}; symbols must be integers (or bool): casting "
                         f"would merge distinct values")
    if alphabet is not None and x.size > alphabet and _is_concrete(x):
        seen = observed_alphabet(x)
        if seen > alphabet:
            raise ValueError(f"{measure}: {name} holds {seen} distinct symbols, more than {alphabet_name} = "
                             f"{alphabet}; give the number of symbols it can take (the refusal check counts joint "
                             f"states with it; observed_alphabet({name}) is the optimistic bound)")


def _cols(x, lags, t0, n_samples):
    """int32[N, len(lags)]: column j is x[t - lags[j]] for t = t0 .. t0 + N - 1."""
    if not lags:
        return jnp.zeros((n_samples, 0), jnp.int32)
    return jnp.stack([jax.lax.dynamic_slice_in_dim(x, t0 - lag, n_samples) for lag in lags], axis=1)


def entropy_rate(x: jax.Array, alphabet: int, k: int = 1, *, estimator: str = "plugin", surrogates: int = 0,
                 key: jax.Array | None = None, min_per_bin: float = MIN_PER_BIN) -> Information:
    """Finite-history entropy rate h_k = H(X_t | X_{t-1}, ..., X_{t-k}) of a stream (bits).

    Args:
      x: int[T] (or bool[T]) symbols, labels of at most `alphabet` values (e.g. the wheel
        pair `pack_bits(wheels)`, 0..3; hashed `symbols` too). Float streams are refused.
      alphabet: the number of possible symbols (static; refusal check). Where x is
        concrete, more distinct symbols than this are refused (not checkable under jit).
      k: history length >= 0 (static; k = 0 gives the entropy H(X_t)).
      estimator, surrogates, key, min_per_bin: see `transfer_entropy`. The surrogates
        shuffle X_t against its histories (their mean approximates H(X_t)).
    Returns:
      `Information` over N = T - k samples (t = k .. T-1). Refuses (ValueError) when
      N < min_per_bin * alphabet**(k+1).
    """
    m = "entropy_rate"
    _check_info_args(m, estimator, surrogates, key, min_per_bin)
    _check_int(m, "k", k, 0)
    _check_int(m, "alphabet", alphabet, 1)
    x = _stream(x, m, alphabet=alphabet)
    n_samples = x.shape[0] - k
    _check_samples(m, n_samples, alphabet ** (k + 1), f"alphabet**(k+1) = {alphabet}**{k + 1}", min_per_bin)
    return _entropy_rate_jit(x, key, int(k), estimator, int(surrogates))


@partial(jax.jit, static_argnames=("k", "estimator", "surrogates"))
def _entropy_rate_jit(x, key, k, estimator, surrogates):
    n_samples = x.shape[0] - k
    z = _cols(x, tuple(range(k + 1)), k, n_samples)  # next, then x_{t-1} .. x_{t-k}
    chains = ((tuple(range(1, k + 1)) + (0,), ((k, -1.0), (k + 1, 1.0))),)  # H(past, next) - H(past)
    out = _estimate(z, chains, (0,), estimator, surrogates, key)
    return Information(*out, "entropy_rate", estimator, k, n_samples, surrogates)


def active_information(x: jax.Array, alphabet: int, k: int = 1, *, estimator: str = "plugin",
                       surrogates: int = 0, key: jax.Array | None = None,
                       min_per_bin: float = MIN_PER_BIN) -> Information:
    """Active information storage A_k = I(X_{t-k..t-1}; X_t) (Lizier et al. 2012), bits.

    Same arguments and samples (N = T - k, k >= 1) as `entropy_rate`; A_k = H(X_t) - h_k.
    Surrogates shuffle X_t against its histories. Refuses when N < min_per_bin *
    alphabet**(k+1).
    """
    m = "active_information"
    _check_info_args(m, estimator, surrogates, key, min_per_bin)
    _check_int(m, "k", k, 1)
    _check_int(m, "alphabet", alphabet, 1)
    x = _stream(x, m, alphabet=alphabet)
    n_samples = x.shape[0] - k
    _check_samples(m, n_samples, alphabet ** (k + 1), f"alphabet**(k+1) = {alphabet}**{k + 1}", min_per_bin)
    return _ais_jit(x, key, int(k), estimator, int(surrogates))


@partial(jax.jit, static_argnames=("k", "estimator", "surrogates"))
def _ais_jit(x, key, k, estimator, surrogates):
    n_samples = x.shape[0] - k
    z = _cols(x, tuple(range(k + 1)), k, n_samples)
    chains = ((tuple(range(1, k + 1)) + (0,), ((k, 1.0), (k + 1, -1.0))), ((0,), ((1, 1.0),)))
    out = _estimate(z, chains, (0,), estimator, surrogates, key)
    return Information(*out, "active_information", estimator, k, n_samples, surrogates)


def predictive_information(x: jax.Array, alphabet: int, k: int = 1, *, estimator: str = "plugin",
                           surrogates: int = 0, key: jax.Array | None = None,
                           min_per_bin: float = MIN_PER_BIN) -> Information:
    """Predictive information I(X_{t-k..t-1}; X_{t..t+k-1}) between the past and the
    future k-blocks (Bialek et al. 2001), bits: the finite-k estimate 2 H(k) - H(2k) of the
    excess entropy, computed on the same N = T - 2k + 1 windows for every term.

    Arguments as `entropy_rate` (k >= 1). Surrogates shuffle the future blocks against
    the past blocks. Refuses when N < min_per_bin * alphabet**(2k).
    """
    m = "predictive_information"
    _check_info_args(m, estimator, surrogates, key, min_per_bin)
    _check_int(m, "k", k, 1)
    _check_int(m, "alphabet", alphabet, 1)
    x = _stream(x, m, alphabet=alphabet)
    n_samples = x.shape[0] - 2 * k + 1
    _check_samples(m, n_samples, alphabet ** (2 * k), f"alphabet**(2k) = {alphabet}**{2 * k}", min_per_bin)
    return _pi_jit(x, key, int(k), estimator, int(surrogates))


@partial(jax.jit, static_argnames=("k", "estimator", "surrogates"))
def _pi_jit(x, key, k, estimator, surrogates):
    n_samples = x.shape[0] - 2 * k + 1
    lags = tuple(range(1, k + 1)) + tuple(-j for j in range(k))  # past x_{t-1..t-k}, future x_{t..t+k-1}
    z = _cols(x, lags, k, n_samples)
    past, future = tuple(range(k)), tuple(range(k, 2 * k))
    chains = ((past + future, ((k, 1.0), (2 * k, -1.0))), (future, ((k, 1.0),)))
    out = _estimate(z, chains, future, estimator, surrogates, key)
    return Information(*out, "predictive_information", estimator, k, n_samples, surrogates)


def transfer_entropy(source: jax.Array, target: jax.Array, source_alphabet: int, target_alphabet: int,
                     k: int = 1, l: int = 1, delay: int = 1, *, estimator: str = "plugin", surrogates: int = 0,  # noqa: E741
                     key: jax.Array | None = None, min_per_bin: float = MIN_PER_BIN) -> Information:
    """Transfer entropy X -> Y (Schreiber 2000) with a source delay, bits:

        TE = I(Y_t ; X_{t-delay}, ..., X_{t-delay-l+1} | Y_{t-1}, ..., Y_{t-k}).

    Args:
      source, target: int[T] symbol streams (multi-bit sources: `pack_bits` first, e.g.
        the wheel pair as 0..3 or a few sensor bits).
      source_alphabet, target_alphabet: their alphabet sizes (static; refusal check).
      k: target history >= 0. l: source history >= 1. delay: source lag >= 1 (static).
      estimator: "plugin" or "miller-madow" (each entropy term corrected by
        (K - 1) / (2 N ln 2), K its number of observed joint states).
      surrogates: number of shuffled surrogates (static; 0: none): the source-history rows
        are permuted in time against the target, and the estimate recomputed; needs key.
      min_per_bin: samples per joint state required (default 4, Panzeri et al. 2007).
    Returns:
      `Information` over N = T - max(k, delay + l - 1) samples. Refuses (ValueError,
      naming the numbers) when N < min_per_bin * target_alphabet**(k+1) *
      source_alphabet**l.
    """
    m = "transfer_entropy"
    _check_info_args(m, estimator, surrogates, key, min_per_bin)
    _check_int(m, "k", k, 0)
    _check_int(m, "l", l, 1)
    _check_int(m, "delay", delay, 1)
    _check_int(m, "source_alphabet", source_alphabet, 1)
    _check_int(m, "target_alphabet", target_alphabet, 1)
    source = _stream(source, m, "source", source_alphabet, "source_alphabet")
    target = _stream(target, m, "target", target_alphabet, "target_alphabet")
    if source.shape != target.shape:
        raise ValueError(f"{m}: source has shape {source.shape} and target {target.shape}; they must be equal")
    n_samples = target.shape[0] - max(k, delay + l - 1)
    bins = target_alphabet ** (k + 1) * source_alphabet**l
    _check_samples(m, n_samples, bins,
                   f"target_alphabet**(k+1) * source_alphabet**l = {target_alphabet}**{k + 1} * {source_alphabet}**{l}",
                   min_per_bin)
    return _te_jit(source, target, key, int(k), int(l), int(delay), estimator, int(surrogates))


@partial(jax.jit, static_argnames=("k", "l", "delay", "estimator", "surrogates"))
def _te_jit(source, target, key, k, l, delay, estimator, surrogates):  # noqa: E741
    t0 = max(k, delay + l - 1)
    n_samples = target.shape[0] - t0
    z = jnp.concatenate([_cols(target, tuple(range(k + 1)), t0, n_samples),
                         _cols(source, tuple(range(delay, delay + l)), t0, n_samples)], axis=1)
    yt, yp, xs = (0,), tuple(range(1, k + 1)), tuple(range(k + 1, k + 1 + l))
    # H(Yp, Xs) - H(Yp) - H(Yp, Xs, Yt) from one sort, + H(Yp, Yt) from another
    chains = ((yp + xs + yt, ((k, -1.0), (k + l, 1.0), (k + l + 1, -1.0))), (yp + yt, ((k + 1, 1.0),)))
    out = _estimate(z, chains, xs, estimator, surrogates, key)
    return Information(*out, "transfer_entropy", estimator, k, n_samples, surrogates, l, delay)


# ============================================================================ integration
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Integration:
    """Barrett & Seth's (2011) empirical integrated information over given bipartitions.

    Attributes:
      phi: float32[] Phi = phi(MIB) (bits): the whole-minus-sum information of the
        minimum information bipartition among those given.
      mib: int32[] index of the MIB in the partitions given.
      per_partition: float32[P] phi(P) = I(X_{t-lag}; X_t) - I(A_{t-lag}; A_t)
        - I(B_{t-lag}; B_t) for each bipartition (A, B) (bits; may be negative).
      normalised: float32[P] phi(P) / K(P), K = min(H(A_{t-lag}), H(B_{t-lag})) (0 where
        K = 0: a part without entropy is not integrated); the MIB minimises it.
      whole: float32[] I(X_{t-lag}; X_t) (bits).
      surrogate_mean, surrogate_std, p_value: float32[] of Phi over shuffled surrogates
        (past states permuted in time against the present; NaN without surrogates).
      measure, estimator, history (the lag), samples (N = T - lag), surrogates: static.
    """

    phi: jax.Array
    mib: jax.Array
    per_partition: jax.Array
    normalised: jax.Array
    whole: jax.Array
    surrogate_mean: jax.Array
    surrogate_std: jax.Array
    p_value: jax.Array
    measure: str = _static(default="phi_wms_mib")
    estimator: str = _static(default="plugin")
    history: int = _static(default=1)
    samples: int = _static(default=0)
    surrogates: int = _static(default=0)


def integrated_information(nodes: jax.Array, partitions, lag: int = 1, *, alphabet: int | None = None,
                           estimator: str = "plugin", surrogates: int = 0, key: jax.Array | None = None,
                           min_per_bin: float = MIN_PER_BIN) -> Integration:
    """Empirical integrated information Phi_E (Barrett & Seth 2011) of node trajectories.

    phi(P) is the whole-minus-sum information of bipartition P = (A, B): the
    information the whole state at t-lag carries about the whole state at t, minus what
    each part's past carries about its own present; Phi is phi at the minimum
    information bipartition among `partitions` (normalised by min part entropy). The
    whole and part states are symbols (`symbols`: exact up to 30 nodes, hashed beyond),
    so every term is a plug-in (or Miller-Madow) estimate on N = T - lag samples.

    Args:
      nodes: uint8[T, m] trajectories of m nodes (e.g. `Replay.nodes[:, subset]`).
      partitions: bool[P, m] bipartitions (True: part A; each row must have both parts),
        e.g. `all_bipartitions(m)` or `random_bipartitions(key, m, P)`.
      lag: tau >= 1 (static).
      alphabet: number of possible whole states for the refusal check (static; default
        2**m; pass `observed_alphabet(nodes)` to accept an optimistic bound).
      estimator, surrogates, key, min_per_bin: as `transfer_entropy`; surrogates permute
        the past states (all nodes together) in time against the present.
    Returns:
      `Integration`. Refuses (ValueError) when N < min_per_bin * alphabet**2.
    """
    meas = "integrated_information"
    _check_info_args(meas, estimator, surrogates, key, min_per_bin)
    _check_int(meas, "lag", lag, 1)
    nodes = jnp.asarray(nodes)
    if nodes.ndim != 2 or nodes.shape[1] < 2:
        raise ValueError(f"{meas}: nodes has shape {nodes.shape}; must be [T, m] with m >= 2 nodes")
    m = nodes.shape[1]
    partitions = jnp.asarray(partitions)
    if partitions.ndim != 2 or partitions.shape[1] != m:
        raise ValueError(f"{meas}: partitions has shape {partitions.shape}; must be [P, m = {m}]")
    if _is_concrete(partitions):
        p = np.asarray(partitions, bool)
        bad = np.flatnonzero(p.all(1) | ~p.any(1))
        if bad.size:
            raise ValueError(f"{meas}: partition {int(bad[0])} puts every node in one part; each needs both parts")
    if partitions.shape[0] < 1:
        raise ValueError(f"{meas}: partitions has shape {partitions.shape}; at least one bipartition is needed")
    _check_symbols(meas, "nodes", nodes, None, "")
    if nodes.size and _is_concrete(nodes) and not 0 <= int(jnp.min(nodes)) <= int(jnp.max(nodes)) <= 1:
        raise ValueError(f"{meas}: nodes holds values other than 0 and 1 (min {int(jnp.min(nodes))}, max "
                         f"{int(jnp.max(nodes))}); node trajectories are bits")
    if alphabet is None:
        alphabet = 2**m
    _check_int(meas, "alphabet", alphabet, 1)
    n_samples = nodes.shape[0] - lag
    _check_samples(meas, n_samples, alphabet**2, f"alphabet**2 (whole states at t-lag and t) = {alphabet}**2",
                   min_per_bin)
    return _phi_jit(nodes.astype(jnp.uint8), partitions.astype(bool), key, int(lag), estimator, int(surrogates))


def _mi(a, b, estimator):
    """(I(a; b), H(a)) in bits for int32[N] symbol streams a, b."""
    z = jnp.stack([a, b], axis=1)
    h_a, h_ab = _chain(z, (0, 1), (1, 2), estimator)
    (h_b,) = _chain(z, (1,), (1,), estimator)
    return h_a + h_b - h_ab, h_a


def _phi_core(past, present, partitions, estimator):
    whole, _ = _mi(symbols(past), symbols(present), estimator)

    def part(mask):
        m8 = mask.astype(jnp.uint8)
        a_p, a_f = symbols(past * m8), symbols(present * m8)
        b_p, b_f = symbols(past * (1 - m8)), symbols(present * (1 - m8))
        i_a, h_a = _mi(a_p, a_f, estimator)
        i_b, h_b = _mi(b_p, b_f, estimator)
        return i_a + i_b, jnp.minimum(h_a, h_b)

    parts, norm = jax.vmap(part)(partitions)
    phi = whole - parts
    normalised = jnp.where(norm > 0, phi / jnp.where(norm > 0, norm, 1.0), 0.0)
    mib = jnp.argmin(normalised).astype(jnp.int32)
    return phi[mib], mib, phi, normalised, whole


@partial(jax.jit, static_argnames=("lag", "estimator", "surrogates"))
def _phi_jit(nodes, partitions, key, lag, estimator, surrogates):
    n_samples = nodes.shape[0] - lag
    past, present = nodes[:n_samples], nodes[lag:]
    phi, mib, per, normalised, whole = _phi_core(past, present, partitions, estimator)
    if surrogates == 0:
        nan = jnp.float32(jnp.nan)
        sm = ss = pv = nan
    else:
        def surr(k):
            return _phi_core(past[jax.random.permutation(k, n_samples)], present, partitions, estimator)[0]

        s = jax.vmap(surr)(jax.random.split(key, surrogates))
        sm, ss = jnp.mean(s), jnp.std(s)
        pv = ((1.0 + jnp.sum(s >= phi)) / (1.0 + surrogates)).astype(jnp.float32)
    return Integration(phi, mib, per, normalised, whole, sm, ss, pv, "phi_wms_mib", estimator, lag, n_samples,
                       surrogates)
