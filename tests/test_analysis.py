"""bnjax.analysis: every measure against exact values, analytic expectations (with
bounds from their sampling variance, via scipy.stats) or an independent implementation
(brute force here, CANA / pyinform / dit where installed)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hst
from scipy import stats

from bnjax import analysis as an
from bnjax import network as bn
from bnjax import robot
from bnjax.arena import paper_arena

ALPHA = 1e-4  # two-sided level of every statistical check (all keys fixed: deterministic)
Z = stats.norm.ppf(1 - ALPHA / 2)
LN2 = math.log(2.0)
# Few shapes, so that each kernel compiles once or twice for the module: n = 12 for the
# free-network tests, 40 for the robot and closed-loop ones (trials of 200 ticks).
N_FREE, N_ROBOT, TICKS = 12, 40, 200
DS, SAMPLES = (1, 2, 3, 4), 3000  # Derrida distances and pairs per distance
R, T = 8, 20000  # replicate streams and their length in the information tests


def h2(p):
    """Binary entropy (bits)."""
    return 0.0 if p in (0.0, 1.0) else -(p * math.log2(p) + (1 - p) * math.log2(1 - p))


def assert_mean(values, expected, what):
    """One-sample t-test of replicate estimates against an analytic value."""
    v = np.asarray(values, np.float64)
    if v.std() == 0:
        np.testing.assert_allclose(v, expected, atol=1e-6, err_msg=what)
        return
    p = stats.ttest_1samp(v, expected).pvalue
    assert p > ALPHA, f"{what}: mean {v.mean():.5f} +- {v.std(ddof=1) / math.sqrt(len(v)):.5f}, expected {expected:.5f}"


_random_network = jax.jit(bn.random_network, static_argnums=(1,))
_uniform_block = jax.jit(lambda key: jax.random.uniform(key, (R, T)))


def uniform(seed, shape):
    """float32[shape] uniform [0, 1) draws from jax.random, always drawn in [R, T] blocks
    (key fold_in(key(seed), block)) so that the sampler compiles once for the module."""
    size = math.prod(shape)
    key = jax.random.key(seed)
    blocks = [np.asarray(_uniform_block(jax.random.fold_in(key, i))).ravel() for i in range(-(-size // (R * T)))]
    return np.concatenate(blocks)[:size].reshape(shape)


def rand_net(seed, n, bias):
    """One `bnjax.random_network` (jitted once per n; the bias is traced)."""
    return _random_network(jax.random.key(seed), n, jnp.float32(bias))


def np_random_net(seed, n, bias):
    """A network drawn as MODEL.md says (3 distinct inputs among the other nodes, table
    bits of the bias, the two output nodes' of 0.5) but assembled host-side from
    `uniform` draws with `from_arrays`, so that no generator compiles per n."""
    u = uniform(seed, (n, n))
    u[np.arange(n), np.arange(n)] = 2.0  # never a self-loop
    t = uniform(seed + 1, (n, 8))
    tables = t < bias
    tables[-2:] = t[-2:] < 0.5
    return bn.BooleanNetwork.from_arrays(np.argsort(u, axis=1)[:, :3], tables)


def host(tree):
    """The leaves as NumPy arrays (indexing them then compiles nothing)."""
    return jax.tree.map(np.asarray, tree)


def stack(*trees):
    """Stack pytrees leaf by leaf (host-side: no compile per shape)."""
    return jax.tree.map(lambda *a: np.stack([np.asarray(x) for x in a]), *trees)


def from_tables(inputs, fns, n_inputs=3):
    """A network from per-node Python functions of the input bits (x1, x2, ...)."""
    tables = [[int(f(*[(j >> b) & 1 for b in range(n_inputs)])) for j in range(2**n_inputs)] for f in fns]
    return bn.BooleanNetwork.from_arrays(np.asarray(inputs), np.asarray(tables))


def np_update(net, x):
    inp, tab = np.asarray(net.inputs), np.asarray(net.tables).astype(np.int64)
    idx = sum(x[inp[:, j]].astype(np.int64) << j for j in range(inp.shape[1]))
    return ((tab >> idx) & 1).astype(np.uint8)


def copy_ring(n):
    return from_tables(np.arange(n)[:, None] - 1 + n * (np.arange(n)[:, None] == 0), [lambda a: a] * n, 1)


def xor_circulant(n):
    inputs = (np.arange(n)[:, None] + np.arange(1, 4)[None, :]) % n
    return from_tables(inputs, [lambda a, b, c: a ^ b ^ c] * n)


# ============================================================================ sensitivity
def test_sensitivity_of_hand_built_nodes_is_exact():
    """AND3: 3 * 1/4; XOR3: 3; constant: 0; copy: 1; majority: 3 * 1/2; x1 AND x2: 2 * 1/2
    (each twice); a ring of padded k = 1 copy nodes: 1 (from_arrays repeats the input; the
    table ignores the copies)."""
    fns = [lambda a, b, c: a & b & c, lambda a, b, c: a ^ b ^ c, lambda a, b, c: 0, lambda a, b, c: a,
           lambda a, b, c: int(a + b + c >= 2), lambda a, b, c: a & b] * 2
    net = from_tables(np.asarray(xor_circulant(N_FREE).inputs), fns)
    np.testing.assert_array_equal(np.asarray(an.node_sensitivity(net)), [0.75, 3.0, 0.0, 1.0, 1.5, 1.0] * 2)
    assert float(an.average_sensitivity(net)) == pytest.approx(7.25 / 6, abs=1e-6)
    np.testing.assert_array_equal(np.asarray(an.node_sensitivity(copy_ring(N_FREE))), np.ones(N_FREE))


def _exact_node_sensitivity_moments(p, k=3):
    """Mean and variance of one node's sensitivity when its 2**k table bits are iid
    Bernoulli(p), by enumerating all 2**(2**k) tables."""
    tables = (np.arange(2 ** (2**k))[:, None] >> np.arange(2**k)) & 1
    idx = np.arange(2**k)
    s = sum((tables[:, idx] != tables[:, idx ^ (1 << a)]).mean(1) for a in range(k))
    ones = tables.sum(1)
    w = p**ones * (1 - p) ** (2**k - ones)
    mean = (w * s).sum()
    return mean, (w * (s - mean) ** 2).sum()


@pytest.mark.parametrize("bias", [0.21, 0.5, 0.9])
def test_random_sensitivity_matches_annealed_value(bias):
    """Mean over 100 networks of n = 40 against ((n-2) 2kb(1-b) + 2 k/2) / n (the two
    output nodes have bias 0.5), within Z standard deviations of the exact sampling
    variance (tables enumerated); the vmapped values equal the per-network ones."""
    n, m, k = N_ROBOT, 100, 3
    nets = [rand_net(1000 + i, n, bias) for i in range(m)]
    s = np.asarray(jax.vmap(an.average_sensitivity)(stack(*nets)))
    mean_b, var_b = _exact_node_sensitivity_moments(bias)
    mean_h, var_h = _exact_node_sensitivity_moments(0.5)
    assert mean_b == pytest.approx(2 * k * bias * (1 - bias))
    expected = ((n - 2) * mean_b + 2 * mean_h) / n
    sd = math.sqrt(((n - 2) * var_b + 2 * var_h) / n**2 / m)
    assert abs(s.mean() - expected) < Z * sd, (s.mean(), expected, sd)
    for i in range(3):
        assert s[i] == float(an.average_sensitivity(nets[i]))


def _cana_network(net):
    cana = pytest.importorskip("cana.boolean_network")
    inp, tab = np.asarray(net.inputs), np.asarray(net.tables).astype(int)
    k = inp.shape[1]
    # CANA indexes outputs by the input string, first input most significant: reverse ours
    logic = {i: {"name": f"x{i}", "in": [int(v) for v in inp[i][::-1]],
                 "out": [int((tab[i] >> j) & 1) for j in range(2**k)]} for i in range(len(inp))}
    return cana.BooleanNetwork.from_dict(logic)


def test_sensitivity_matches_cana():
    for seed, bias in ((0, 0.21), (1, 0.5), (2, 0.79)):
        net = np_random_net(seed, N_FREE, bias)
        cnet = _cana_network(net)
        ours = np.asarray(an.node_sensitivity(net))
        np.testing.assert_allclose(ours, [nd.sensitivity() for nd in cnet.nodes], atol=1e-6)
        np.testing.assert_allclose(ours, [3 * nd.c_sensitivity(1) for nd in cnet.nodes], atol=1e-6)


# ============================================================================ Derrida
def test_derrida_exact_networks():
    """Copy ring: h(d) = d (a permutation), slope 1. Constant: h = 0. XOR circulant
    (node i = x_{i+1} ^ x_{i+2} ^ x_{i+3}): h(1) = 3 exactly; h(2) = 6 - 2 * overlap, which
    is 2 or 4 with probability 2/(n-1) each, else 6."""
    n, key = N_FREE, jax.random.key(3)
    ring = host(an.derrida(copy_ring(n), key, DS, SAMPLES))
    np.testing.assert_array_equal(np.asarray(ring.h), DS)
    np.testing.assert_array_equal(np.asarray(ring.sem), 0)
    assert float(ring.slope) == 1.0 and ring.fit == 3 and ring.samples == SAMPLES
    constant = from_tables(np.asarray(xor_circulant(n).inputs), [lambda a, b, c: 1] * n)
    const = host(an.derrida(constant, key, DS, SAMPLES))
    np.testing.assert_array_equal(np.asarray(const.h), 0)
    xor = host(an.derrida(xor_circulant(n), key, DS, SAMPLES))
    assert float(xor.h[0]) == 3.0 and float(xor.sem[0]) == 0.0
    q = 2 / (n - 1)
    mean = 2 * q + 4 * q + 6 * (1 - 2 * q)
    var = 4 * q + 16 * q + 36 * (1 - 2 * q) - mean**2
    assert abs(float(xor.h[1]) - mean) < Z * math.sqrt(var / SAMPLES)


def test_derrida_matches_cana_curve_and_sensitivity():
    """A random n = 12 network: h(d) against CANA's exact expected curve (c-sensitivity,
    Kadelka et al. 2017) and h(1) against the exact average sensitivity, each within Z
    standard errors; vmapped over networks equals per network."""
    net = np_random_net(5, N_FREE, 0.5)
    d = host(an.derrida(net, jax.random.key(9), DS, SAMPLES))
    nets = stack(net, np_random_net(6, N_FREE, 0.5))
    batched = host(jax.vmap(lambda nt: an.derrida(nt, jax.random.key(9), DS, SAMPLES))(nets))
    np.testing.assert_array_equal(np.asarray(batched.h[0]), np.asarray(d.h))
    assert abs(float(d.h[0]) - float(an.average_sensitivity(net))) < Z * float(d.sem[0])
    _, dy = _cana_network(net).derrida_curve(max_hamm=len(DS), method="sensitivity")
    exact = dy[1:] * N_FREE
    assert np.all(np.abs(np.asarray(d.h) - exact) < Z * np.asarray(d.sem)), (np.asarray(d.h), exact)


def test_derrida_slope_approaches_sensitivity():
    """n = 1000: E h(d) - lambda d lies in [-lambda n (d/n - P1/3), n P2], P1 = P(exactly one
    of a node's 3 inputs is among the d flipped), P2 = P(two or more) (hypergeometric):
    single-input flips change a node with its exact sensitivity, multi-input flips by at
    most 1. The slope fitted over d = 1..3 must lie in that band plus Z standard errors."""
    n, samples, ds = 1000, 600, (1, 2, 3)
    net = np_random_net(21, n, 0.5)
    lam = float(an.average_sensitivity(net))
    d = host(an.derrida(net, jax.random.key(22), ds, samples))
    dd = np.asarray(ds, float)
    p1 = stats.hypergeom(n, dd, 3).pmf(1)
    p2 = stats.hypergeom(n, dd, 3).sf(1)
    lo = (dd * -lam * n * (dd / n - p1 / 3)).sum() / (dd**2).sum()
    hi = (dd * n * p2).sum() / (dd**2).sum()
    se = (dd * np.asarray(d.sem)).sum() / (dd**2).sum()  # >= the slope's sd (triangle inequality)
    assert lam + lo - Z * se <= float(d.slope) <= lam + hi + Z * se, (float(d.slope), lam, lo, hi, se)


# ============================================================================ attractors
def _all_states(n):
    return ((np.arange(2**n)[:, None] >> np.arange(n)) & 1).astype(np.uint8)


def _brute_force(net, x0, cap=10_000):
    """(transient, cycle, frozenset of cycle states) by storing every visited state."""
    out = []
    for x in x0:
        seen, traj = {}, []
        while x.tobytes() not in seen and len(traj) < cap:
            seen[x.tobytes()] = len(traj)
            traj.append(x)
            x = np_update(net, x)
        mu = seen[x.tobytes()]
        out.append((mu, len(traj) - mu, frozenset(t.tobytes() for t in traj[mu:])))
    return out


def _same_partition(labels, keys):
    labels = np.asarray(labels)
    for i in range(len(keys)):
        for j in range(len(keys)):
            assert (labels[i] == labels[j]) == (keys[i] == keys[j]), (i, j)


def _chain8():
    """Node 0 constant 0, node i copies node i-1 (n = 8)."""
    return from_tables(np.maximum(np.arange(8) - 1, 0)[:, None], [lambda a: 0] + [lambda a: a] * 7, 1)


X8 = _all_states(8)


def test_attractors_copy_ring():
    """A ring of 8 copy nodes rotates its state: no transient, cycle = the smallest
    rotation period (a divisor of 8), one attractor per necklace (36 binary necklaces)."""
    a = host(an.attractors_from(copy_ring(8), jnp.asarray(X8), max_steps=100))
    period = [next(p for p in (1, 2, 4, 8) if np.array_equal(np.roll(x, p), x)) for x in X8]
    np.testing.assert_array_equal(np.asarray(a.transient), 0)
    np.testing.assert_array_equal(np.asarray(a.cycle), period)
    assert int(a.count) == 36 and int(a.capped_count) == 0 and not np.asarray(a.capped).any()
    necklace = [min(np.roll(x, r).tobytes() for r in range(8)) for x in X8]
    _same_partition(a.label, necklace)
    assert sorted(set(np.asarray(a.label).tolist())) == list(range(36))


def test_attractors_chain_to_fixed_point():
    """The chain shifts its state up, zeros entering at node 0: the transient is
    n - the lowest set node (0 for the zero state), then the fixed point 0. Vmapped over
    (ring, chain) equals per network."""
    a = host(an.attractors_from(_chain8(), jnp.asarray(X8), max_steps=100))
    expected = [0 if not x.any() else 8 - int(np.flatnonzero(x).min()) for x in X8]
    np.testing.assert_array_equal(np.asarray(a.transient), expected)
    np.testing.assert_array_equal(np.asarray(a.cycle), 1)
    assert int(a.count) == 1 and int(a.capped_count) == 0
    np.testing.assert_array_equal(np.asarray(a.canonical), 0)
    ring = host(an.attractors_from(copy_ring(8), jnp.asarray(X8), max_steps=100))
    both = host(jax.vmap(lambda nt: an.attractors_from(nt, jnp.asarray(X8), 100))(stack(copy_ring(8), _chain8())))
    for i, one in enumerate((ring, a)):
        for f in ("transient", "cycle", "capped", "label", "canonical", "count", "capped_count"):
            np.testing.assert_array_equal(np.asarray(getattr(both, f)[i]), np.asarray(getattr(one, f)))


def _brent_steps(mu, lam):
    """Updates Brent's first phase needs for transient mu and cycle lam (reference loop)."""
    seq = lambda i: i if i < mu else mu + (i - mu) % lam  # noqa: E731 (position -> state id)
    power = length = 1
    tort, hare, steps = 0, 1, 1
    while seq(tort) != seq(hare):
        if power == length:
            tort, power, length = hare, power * 2, 0
        hare, length, steps = hare + 1, length + 1, steps + 1
    return steps


def test_attractor_cap_is_flagged_never_silent():
    """The copy ring with a cap of 4 updates: a start is capped exactly when Brent's first
    phase needs more than 4 (periods 1, 2 need <= 3; 4 and 8 more); capped starts carry -1
    and are counted, and the attractors of the others still count."""
    a = host(an.attractors_from(copy_ring(8), jnp.asarray(X8), max_steps=4))
    full = host(an.attractors_from(copy_ring(8), jnp.asarray(X8), max_steps=100))
    capped = np.array([_brent_steps(0, int(c)) > 4 for c in np.asarray(full.cycle)])
    assert capped.any() and not capped.all()
    np.testing.assert_array_equal(np.asarray(a.capped), capped)
    assert int(a.capped_count) == capped.sum() and int(a.max_steps) == 4
    np.testing.assert_array_equal(np.asarray(a.cycle)[capped], -1)
    np.testing.assert_array_equal(np.asarray(a.label)[capped], -1)
    np.testing.assert_array_equal(np.asarray(a.cycle)[~capped], np.asarray(full.cycle)[~capped])
    assert int(a.count) == len(set(np.asarray(full.label)[~capped].tolist()))
    with pytest.raises(ValueError, match="max_steps = 0"):
        an.attractors_from(copy_ring(8), jnp.asarray(X8), max_steps=0)


def test_attractors_of_random_networks_match_brute_force():
    """Random n = 8 networks from all 256 states and from 256 random ones (`attractors`):
    transient, cycle and the attractor partition equal a brute-force walk that stores
    every state."""
    for seed, bias in ((31, 0.5), (32, 0.21), (33, 0.79)):
        net = np_random_net(seed, 8, bias)
        x0 = np.asarray(jax.random.bernoulli(jax.random.key(seed), 0.5, (256, 8))).astype(np.uint8)
        for a, starts in ((an.attractors_from(net, jnp.asarray(X8), 1000), X8),
                          (an.attractors(net, jax.random.key(seed), 256, 1000), x0)):
            a, ref = host(a), _brute_force(net, starts)
            np.testing.assert_array_equal(a.transient, [r[0] for r in ref])
            np.testing.assert_array_equal(a.cycle, [r[1] for r in ref])
            assert int(a.count) == len({r[2] for r in ref}) and int(a.capped_count) == 0
            _same_partition(a.label, [r[2] for r in ref])


# ============================================================================ closed loop
@pytest.fixture(scope="module")
def rollouts():
    """Three recorded trials of one n = 40 network: direct encoding from a fresh state
    (first tick not primed), the next trial from where it ended, and dual encoding."""
    net = rand_net(41, N_ROBOT, 0.5)
    coupling = np.argsort(uniform(42, (N_ROBOT - 2,)))[:24]  # 24 distinct non-output nodes
    out = []
    for dual in (False, True):
        p = robot.make_params(net, paper_arena(), coupling, dual=dual, noise=0.01)
        st = robot.init_state(jax.random.key(43), N_ROBOT)
        st1, _, rec = robot.rollout(p, st, TICKS, record=True)
        out.append((p, st, st1, rec))
        if not dual:
            st2, _, rec2 = robot.rollout(p, st1, TICKS, record=True)
            out.append((p, st1, st2, rec2))
    return out


def _np_replay(p, st, bits):
    """MODEL.md's tick order, literally: overwrite sensor by sensor (the last write, the
    highest sensor, wins), update, wheels; the first tick of a life does nothing."""
    nodes, prev, primed, wheels = (np.asarray(st.nodes).copy(), np.asarray(st.bits), bool(st.primed),
                                   np.asarray(st.wheels))
    coupling, outs, dual = np.asarray(p.coupling), np.asarray(p.network.outputs), bool(p.dual)
    rec_nodes, rec_wheels = [], []
    for b in np.asarray(bits):
        if primed:
            x = nodes.copy()
            for s, c in enumerate(coupling):
                x[c] = prev[s]
            nodes = np_update(p.network, x)
            o = nodes[outs]
            wheels = (o == 0 if dual else o == 1).astype(np.uint8)
        rec_nodes.append(nodes)
        rec_wheels.append(wheels)
        prev, primed = b, True
    return np.array(rec_nodes), np.array(rec_wheels)


def test_replay_reproduces_recorded_trials(rollouts):
    """Rebuilt wheels equal the recorded ones bit for bit, the last node state equals the
    trial's final State.nodes, and the nodes equal a literal NumPy transcription; vmapped
    over trials equals per trial."""
    moved = 0
    reps = []
    for p, st, st_end, rec in rollouts:
        rep = host(an.replay(p, st, rec))  # a Tick; the other calls pass bits arrays
        reps.append(rep)
        np.testing.assert_array_equal(np.asarray(rep.wheels), np.asarray(rec.wheels))
        np.testing.assert_array_equal(np.asarray(rep.nodes[-1]), np.asarray(st_end.nodes))
        ref_nodes, ref_wheels = _np_replay(p, st, rec.bits)
        np.testing.assert_array_equal(np.asarray(rep.nodes), ref_nodes)
        np.testing.assert_array_equal(ref_wheels, np.asarray(rec.wheels))
        assert bool(rep.updated[0]) == bool(st.primed) and bool(rep.updated[1:].all())
        moved += int(np.asarray(rec.wheels).any(1).sum())
    assert moved > 0  # the wheel bits were not trivially constant
    batched = jax.vmap(an.replay)(*[stack(*[r[i] for r in rollouts]) for i in (0, 1)],
                                  stack(*[r[3].bits for r in rollouts]))
    for i, rep in enumerate(reps):
        for f in ("nodes", "fed", "wheels", "updated"):
            np.testing.assert_array_equal(np.asarray(getattr(batched, f)[i]), np.asarray(getattr(rep, f)))


def _robot(net, coupling):
    return robot.make_params(net, paper_arena(), coupling, noise=0.0), robot.init_state(jax.random.key(0), net.n)


def test_overwrites_hand_built():
    """Node 0 is constant 1 and fed by sensor 0; node 5 is constant 0 and fed by sensors
    1..23, of which 23 wins (22 of them carry its complement). In a fresh life node 0 is
    0 before the first update and 1 after every update."""
    n, t = N_ROBOT, TICKS
    fns = [lambda a, b, c: a ^ b] * n
    fns[0], fns[5] = (lambda a, b, c: 1), (lambda a, b, c: 0)
    net = from_tables(np.asarray(xor_circulant(n).inputs), fns)
    coupling = np.array([0] + [5] * 23)
    bits = (uniform(7, (t, 24)) < 0.5).astype(np.uint8)
    bits[:, 1:23] = 1 - bits[:, 23:24]
    p, st = _robot(net, coupling)
    ow = host(an.overwrites(p, st, an.replay(p, st, jnp.asarray(bits))))
    assert int(ow.ticks) == t - 1
    expected_over = np.zeros(n)
    expected_over[[0, 5]] = 1
    np.testing.assert_array_equal(np.asarray(ow.overwritten), expected_over)
    prev0 = np.r_[0, np.ones(t - 2)]  # node 0's value entering ticks 1..t-1
    changed = np.zeros(n)
    changed[0] = (bits[: t - 1, 0] != prev0).mean()
    changed[5] = (bits[: t - 1, 23] == 1).mean()
    np.testing.assert_allclose(np.asarray(ow.changed), changed, atol=1e-6)


def _synthetic_replay(net, coupling, seed):
    """Replay of a random sensor-bit stream (P(bit) = 0.3), no physics."""
    bits = jnp.asarray(uniform(seed, (TICKS, 24)) < 0.3, jnp.uint8)
    p, st = _robot(net, coupling)
    return an.replay(p, st, bits)


def _random_robot(seed):
    net = rand_net(seed, N_ROBOT, 0.5)
    coupling = np.argsort(uniform(seed + 1, (N_ROBOT - 2,)))[:24]
    return net, coupling, _synthetic_replay(net, coupling, seed + 2)


def _np_closed_sensitivity(net, coupling, rep, free_states):
    """Brute force: visited, flip each free node of each fed state and count the free
    nodes whose next value changes; uniform, enumerate each free node's free inputs."""
    n = net.n
    inp, tab = np.asarray(net.inputs), np.asarray(net.tables).astype(int)
    free = np.ones(n, bool)
    free[coupling] = False
    vals = []
    for x, upd in zip(np.asarray(rep.fed), np.asarray(rep.updated)):
        if not upd:
            continue
        if free_states == "visited":
            y0 = np_update(net, x)
            tot = sum(((np_update(net, x ^ (np.arange(n) == j).astype(np.uint8)) != y0) & free).sum()
                      for j in np.flatnonzero(free))
        else:
            tot = 0.0
            for i in np.flatnonzero(free):
                fi = [a for a in range(3) if free[inp[i, a]]]
                for a in fi:
                    flips = []
                    for combo in range(2 ** len(fi)):
                        v = x[inp[i]].astype(int).copy()
                        for q, b in enumerate(fi):
                            v[b] = (combo >> q) & 1
                        j = sum(v[b] << b for b in range(3))
                        flips.append(((tab[i] >> j) & 1) != ((tab[i] >> (j ^ (1 << a))) & 1))
                    tot += np.mean(flips)
        vals.append(tot / free.sum())
    return float(np.mean(vals))


def test_closed_loop_sensitivity_exact():
    """XOR circulant n = 40 with sensors on nodes 0..23: free nodes 24..36 have 3 free
    inputs, 37, 38, 39 have 2, 1, 0, each always sensitive: 42 / 16 in both modes. A random
    network against brute force; vmapped over robots equals per robot."""
    net = xor_circulant(N_ROBOT)
    rep = _synthetic_replay(net, np.arange(24), 1)
    for mode in an.FREE_STATES:
        assert float(an.closed_loop_sensitivity(net, jnp.arange(24), rep, mode)) == pytest.approx(42 / 16, abs=1e-6)
    net, coupling, rep = _random_robot(50)
    for mode in an.FREE_STATES:
        ours = float(an.closed_loop_sensitivity(net, jnp.asarray(coupling), rep, mode))
        assert ours == pytest.approx(_np_closed_sensitivity(net, coupling, rep, mode), abs=1e-5)
    other = _random_robot(60)
    batched = jax.vmap(an.closed_loop_sensitivity)(stack(net, other[0]), jnp.stack([coupling, other[1]]),
                                                   stack(rep, other[2]))
    assert float(batched[0]) == pytest.approx(float(an.closed_loop_sensitivity(net, jnp.asarray(coupling), rep)),
                                              rel=1e-6)
    assert float(batched[1]) == pytest.approx(
        float(an.closed_loop_sensitivity(other[0], jnp.asarray(other[1]), other[2])), rel=1e-6)


def test_closed_loop_derrida_matches_closed_sensitivity():
    """E h(1) of the clamped map equals the closed-loop sensitivity (same reference
    distribution), within Z standard errors, for both reference modes."""
    net, coupling, rep = _random_robot(70)
    for mode in an.FREE_STATES:
        d = host(an.closed_loop_derrida(net, jnp.asarray(coupling), rep, jax.random.key(8), DS, SAMPLES,
                                        free_states=mode))
        s = float(an.closed_loop_sensitivity(net, jnp.asarray(coupling), rep, mode))
        assert abs(float(d.h[0]) - s) < Z * float(d.sem[0]), (mode, float(d.h[0]), s)
    with pytest.raises(ValueError, match="exceeds n - number of sensors = 16"):
        an.closed_loop_derrida(net, jnp.asarray(coupling), rep, jax.random.key(8), (1, 17))


# ============================================================================ information
# Every statistical check runs R replicate streams of T symbols through the Miller-Madow
# estimators with the same static arguments (k = 2 stream history, TE k = l = 1), so each
# estimator compiles once for the module.
MM = dict(estimator="miller-madow")


def _iid(seed, p, shape):
    return (uniform(seed, shape) < p).astype(np.int32)


def _markov(seed, a, b, shape):
    """int32[R, T] binary chains P(0 -> 1) = a, P(1 -> 0) = b, started from the stationary
    law (jax.random draws, the recurrence in NumPy: no compile per shape)."""
    u = uniform(seed, shape[::-1])
    x = np.empty(shape[::-1], np.int32)
    x[0] = u[0] < a / (a + b)
    for t in range(1, len(u)):
        x[t] = np.where(x[t - 1] == 0, u[t] < a, u[t] >= b)
    return x.T.copy()


def _rate(x):
    return jax.vmap(lambda s: an.entropy_rate(s, 2, 2, **MM))(x)


def _ais(x):
    return jax.vmap(lambda s: an.active_information(s, 2, 2, **MM))(x)


def _pi(x):
    return jax.vmap(lambda s: an.predictive_information(s, 2, 2, **MM))(x)


def _te(x, y, source_alphabet=2, delay=1):
    return jax.vmap(lambda s, t: an.transfer_entropy(s, t, source_alphabet, 2, 1, 1, delay, **MM))(x, y)


def test_iid_fair_bits():
    """Entropy rate 1, AIS 0, PI 0, TE 0 (Miller-Madow, t-tests over replicates)."""
    x, y = _iid(100, 0.5, (R, T)), _iid(101, 0.5, (R, T))
    er = host(_rate(x))
    assert_mean(er.value, 1.0, "entropy rate")
    assert_mean(_ais(x).value, 0.0, "AIS")
    assert_mean(_pi(x).value, 0.0, "PI")
    assert_mean(_te(x, y).value, 0.0, "TE")
    assert er.estimator == "miller-madow" and er.history == 2 and er.samples == T - 2 and er.measure == "entropy_rate"


def test_markov_chain():
    """a = P(0->1) = 0.1, b = P(1->0) = 0.3: pi = (b, a)/(a+b), h = sum pi_i H(row i);
    for every k >= 1 (here 2) the entropy rate is h and AIS = PI = H(pi) - h (order 1)."""
    a, b = 0.1, 0.3
    pi1 = a / (a + b)
    h = (1 - pi1) * h2(a) + pi1 * h2(b)
    x = _markov(200, a, b, (R, T))
    assert_mean(_rate(x).value, h, "entropy rate")
    assert_mean(_ais(x).value, h2(pi1) - h, "AIS")
    assert_mean(_pi(x).value, h2(pi1) - h, "PI")


def test_copy_channel_with_delay():
    """Y_t = X_{t-3}, X iid Bernoulli(0.3): TE = H(X) = h2(0.3) at delay 3, 0 at delay 1.
    At delay 3 no shuffled surrogate reaches the value (p = 1/(S+1)); the surrogates'
    (independent source) Miller-Madow TE has mean 0 to first order. The single-stream
    call equals the vmapped one."""
    x = _iid(300, 0.3, (R, T))
    y = np.roll(x, 3, axis=1)
    te = host(_te(x, y, delay=3))
    assert_mean(te.value, h2(0.3), "TE delay 3")
    assert te.delay == 3 and te.source_history == 1 and te.samples == T - 3
    assert_mean(_te(x, y).value, 0.0, "TE delay 1")
    s = 40
    one = host(an.transfer_entropy(x[0], y[0], 2, 2, 1, 1, 3, surrogates=s, key=jax.random.key(5), **MM))
    assert float(one.value) == pytest.approx(float(te.value[0]), abs=1e-6)
    assert float(one.p_value) == pytest.approx(1 / (s + 1)) and one.surrogates == s
    assert abs(float(one.surrogate_mean)) < Z * float(one.surrogate_std) / math.sqrt(s)


def test_xor_of_two_sources():
    """Y_t = X1_{t-1} ^ X2_{t-1}: each source alone transfers 0 bits, the pair (a 2-bit
    symbol) 1 bit."""
    x1, x2 = _iid(400, 0.5, (R, T)), _iid(401, 0.5, (R, T))
    y = np.roll(x1 ^ x2, 1, axis=1)
    assert_mean(_te(x1, y).value, 0.0, "TE X1")
    assert_mean(_te(x2, y).value, 0.0, "TE X2")
    assert_mean(_te(an.pack_bits(np.stack([x1, x2], axis=-1)), y, 4).value, 1.0, "TE (X1, X2)")


def test_refusals_name_the_numbers():
    x = jnp.zeros(100, jnp.int32)
    with pytest.raises(ValueError, match=r"97 samples are too few for alphabet\*\*\(k\+1\) = 4\*\*4 = 256 .*1024"):
        an.entropy_rate(x, 4, 3)
    with pytest.raises(ValueError, match=r"99 samples .* = 4\*\*2 \* 16\*\*1 = 256 .*1024"):
        an.transfer_entropy(x, x, 16, 4, k=1)
    with pytest.raises(ValueError, match=r"99 samples .* 64\*\*2 = 4096"):
        an.integrated_information(jnp.zeros((100, 6), jnp.uint8), an.all_bipartitions(6))
    with pytest.raises(ValueError, match="need a PRNG key"):
        an.active_information(x, 2, 1, surrogates=3)
    with pytest.raises(ValueError, match="estimator = 'bogus'"):
        an.active_information(x, 2, 1, estimator="bogus")
    with pytest.raises(ValueError, match="partition 0 puts every node in one part"):
        an.integrated_information(jnp.zeros((100, 2), jnp.uint8), np.ones((1, 2), bool))


def _windows(x, lags, t0):
    n = len(x) - t0 - max(0, -min(lags))
    return np.stack([x[t0 - lag : t0 - lag + n] for lag in lags], axis=1)


def _mm_correction(*term_rows):
    """sum_i sign_i (K_i - 1) / (2 N ln 2) for (sign, rows) terms, K_i observed rows."""
    n = len(term_rows[0][1])
    return sum(sign * (len(np.unique(rows, axis=0)) - 1) for sign, rows in term_rows) / (2 * n * LN2)


def test_estimates_match_pyinform():
    """Plug-in values from pyinform (k = 2; TE with k = l = 1) plus the Miller-Madow
    correction counted here equal ours, for binary and ternary streams."""
    pyinform = pytest.importorskip("pyinform")
    for seed, base in ((0, 2), (1, 3)):
        x = (uniform(500 + seed, (R, T)) * base).astype(np.int32)
        y = (np.roll(x, 1, axis=1) + (uniform(510 + seed, (R, T)) < 0.2)) % base
        rate = jax.vmap(lambda s, b=base: an.entropy_rate(s, b, 2, **MM))(x).value
        ais = jax.vmap(lambda s, b=base: an.active_information(s, b, 2, **MM))(x).value
        te = jax.vmap(lambda s, t, b=base: an.transfer_entropy(s, t, b, b, 1, 1, 1, **MM))(x, y).value
        for r in range(2):
            w = _windows(x[r], (2, 1, 0), 2)  # x_{t-2}, x_{t-1}, x_t
            corr = _mm_correction((1, w), (-1, w[:, :2]))
            assert float(rate[r]) == pytest.approx(pyinform.entropy_rate(x[r], 2) + corr, abs=2e-5)
            corr = _mm_correction((1, w[:, 2:]), (1, w[:, :2]), (-1, w))
            assert float(ais[r]) == pytest.approx(pyinform.active_info(x[r], 2) + corr, abs=2e-5)
            v = np.stack([y[r][1:], y[r][:-1], x[r][:-1]], axis=1)  # y_t, y_{t-1}, x_{t-1}
            corr = _mm_correction((1, v[:, :2]), (1, v[:, 1:]), (-1, v[:, 1:2]), (-1, v))
            assert float(te[r]) == pytest.approx(pyinform.transfer_entropy(x[r], y[r], 1) + corr, abs=2e-5)


# Property checks on small ternary streams: one static shape, plug-in estimates, so each
# measure compiles once for every example hypothesis draws.
PR, PT, PB = 4, 600, 3  # streams per example, their length, the alphabet
_plugin = jax.jit(lambda x, y: (
    jax.vmap(lambda s: an.entropy_rate(s, PB, 1).value)(x),
    jax.vmap(lambda s: an.active_information(s, PB, 1).value)(x),
    jax.vmap(lambda s: an.predictive_information(s, PB, 1).value)(x),
    jax.vmap(lambda s, t: an.transfer_entropy(s, t, PB, PB, 1, 1, 1).value)(x, y)))


def _sticky_pair(seed, stay, couple):
    """int32[PR, PT] ternary streams: X keeps its symbol with probability `stay`, else
    draws uniformly; Y copies X's previous symbol with probability `couple`, else draws
    uniformly. NumPy draws, so no example compiles anything."""
    rng = np.random.default_rng(seed)
    u, v = rng.random((2, PR, PT))
    draw = rng.integers(0, PB, (2, PR, PT))
    x, y = np.empty((PR, PT), np.int32), np.empty((PR, PT), np.int32)
    x[:, 0], y[:, 0] = draw[0, :, 0], draw[1, :, 0]
    for t in range(1, PT):
        x[:, t] = np.where(u[:, t] < stay, x[:, t - 1], draw[0, :, t])
        y[:, t] = np.where(v[:, t] < couple, x[:, t - 1], draw[1, :, t])
    return x, y


@settings(max_examples=25, deadline=None)
@given(hst.integers(0, 2**31 - 1), hst.floats(0.0, 0.95), hst.floats(0.0, 1.0), hst.permutations(range(PB)),
       hst.permutations(range(PB)))
def test_plugin_information_bounds_relabelling_and_pyinform(seed, stay, couple, relabel_x, relabel_y):
    """For any streams, the plug-in estimates obey what their definitions force:
    0 <= h_1 <= log2 3, and AIS, PI, TE are (conditional) mutual informations of
    empirical laws, so >= 0; they depend on the counts only, so renaming the symbols of
    X and of Y (any permutations) leaves each one unchanged; and they equal pyinform's
    plug-in values (its k = 1 history; PI with k = 1 is the lag-1 mutual information)
    where pyinform is installed (the dev extra; not on the GPU image)."""
    try:
        import pyinform
    except ImportError:
        pyinform = None
    x, y = _sticky_pair(seed, stay, couple)
    got = [np.asarray(v) for v in _plugin(x, y)]
    rate, ais, pi, te = got
    eps = 2e-5
    assert np.all(rate >= -eps) and np.all(rate <= math.log2(PB) + eps), rate
    for v in (ais, pi, te):
        assert np.all(v >= -eps), v
    px, py = np.asarray(relabel_x)[x], np.asarray(relabel_y)[y]
    for a, b in zip(got, _plugin(px, py)):
        np.testing.assert_allclose(np.asarray(b), a, rtol=0, atol=eps)
    for r in range(PR if pyinform is not None else 0):
        assert float(rate[r]) == pytest.approx(pyinform.entropy_rate(x[r], 1), abs=eps)
        assert float(ais[r]) == pytest.approx(pyinform.active_info(x[r], 1), abs=eps)
        assert float(te[r]) == pytest.approx(pyinform.transfer_entropy(x[r], y[r], 1), abs=eps)
        # with k = 1 both AIS and PI are I(X_{t-1}; X_t) over the same T - 1 pairs
        assert float(pi[r]) == pytest.approx(pyinform.mutual_info(x[r][:-1], x[r][1:]), abs=eps)


def _dit_mi(rows, a, b):
    dit = pytest.importorskip("dit")
    outcomes, counts = np.unique(rows, axis=0, return_counts=True)
    d = dit.Distribution(["".join(map(str, o)) for o in outcomes], counts / counts.sum())
    return dit.shannon.mutual_information(d, a, b)


def _noisy_swap(seed, eps, shape, pairs):
    """`pairs` independent pairs of nodes that swap values each tick, each copy flipped
    with probability eps; uint8[R, T, 2 * pairs], started uniform."""
    r, t = shape
    u = uniform(seed, (t, r, 2 * pairs))
    x = np.empty((t, r, 2 * pairs), np.uint8)
    x[0] = u[0] < 0.5
    noise = (u < eps).astype(np.uint8)
    swap = np.arange(2 * pairs) ^ 1
    for i in range(1, t):
        x[i] = x[i - 1][:, swap] ^ noise[i]
    return x.transpose(1, 0, 2).copy()


PHI_T = 4001  # 2-node streams: 4000 transitions, a whole number of 4-cycles


def test_integrated_information_exact_on_a_cycle_and_matches_dit():
    """Two nodes stepping through the Gray cycle 00 -> 10 -> 11 -> 01 over 1000 periods:
    the empirical transitions are the 4 of the cycle, each 1/4, so the whole predicts its
    next state with 2 bits while each node's own pairs are uniform over {0,1}^2 (0 bits):
    plug-in Phi = 2 exactly; Miller-Madow adds (3 + 3 - 3)/(2 N ln 2) for the whole (4
    states at each time, 4 pairs) and subtracts (1 + 1 - 3)/(2 N ln 2) per node. A noisy
    swap and the predictive information against dit's plug-in on the same empirical joint
    plus the Miller-Madow correction counted here."""
    cycle = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.uint8)
    gray = cycle[np.arange(PHI_T) % 4]
    ii = host(an.integrated_information(gray, an.all_bipartitions(2), **MM))
    n = PHI_T - 1
    assert float(ii.whole) == pytest.approx(2 + 3 / (2 * n * LN2), abs=1e-5)
    assert float(ii.phi) == pytest.approx(2 + 5 / (2 * n * LN2), abs=1e-5)
    assert ii.samples == n and ii.history == 1 and ii.measure == "phi_wms_mib" and ii.estimator == "miller-madow"
    nodes = _noisy_swap(601, 0.2, (1, PHI_T), pairs=1)[0]
    ii = host(an.integrated_information(nodes, an.all_bipartitions(2), **MM))
    rows = np.concatenate([nodes[:-1], nodes[1:]], axis=1)  # x0, x1 at t-1, then at t

    def mi(a, b):
        return _dit_mi(rows, a, b) + _mm_correction((1, rows[:, a]), (1, rows[:, b]), (-1, rows[:, a + b]))

    assert float(ii.whole) == pytest.approx(mi([0, 1], [2, 3]), abs=2e-5)
    assert float(ii.phi) == pytest.approx(mi([0, 1], [2, 3]) - mi([0], [2]) - mi([1], [3]), abs=2e-5)
    x = _markov(600, 0.2, 0.4, (R, T))
    pi = _pi(x).value
    w = _windows(x[0], (2, 1, 0, -1), 2)  # x_{t-2} .. x_{t+1}
    corr = _mm_correction((1, w[:, :2]), (1, w[:, 2:]), (-1, w))
    assert float(pi[0]) == pytest.approx(_dit_mi(w, [0, 1], [2, 3]) + corr, abs=2e-5)


def test_integrated_information_analytic():
    """Noisy swap of 2 nodes (each copy flipped with probability eps): the whole carries
    2(1 - h2(eps)) bits about its next state, each node nothing about its own, so
    Phi = 2(1 - h2(eps)). Two independent swapping pairs: phi(P) = 2(1 - h2(eps)) times
    the number of pairs P cuts, and the MIB is the cut between the pairs ({0,1}|{2,3},
    row 1), where Phi = 0. Miller-Madow, t-tests over replicates; vmapped equals single."""
    eps = 0.25
    c = 1 - h2(eps)
    one = _noisy_swap(700, eps, (R, PHI_T), pairs=1)
    ii = host(jax.vmap(lambda x: an.integrated_information(x, an.all_bipartitions(2), **MM))(one))
    assert_mean(ii.phi, 2 * c, "noisy swap")
    single = host(an.integrated_information(one[2], an.all_bipartitions(2), **MM))
    assert float(single.phi) == pytest.approx(float(ii.phi[2]), abs=1e-5)  # float32 sums may reassociate
    two = _noisy_swap(701, eps, (R, 16000), pairs=2)
    parts = host(an.all_bipartitions(4))
    ii = host(jax.vmap(lambda x: an.integrated_information(x, parts, **MM))(two))
    cut = lambda row: sum(row[2 * q] != row[2 * q + 1] for q in range(2))  # noqa: E731
    for j, row in enumerate(parts):
        assert_mean(ii.per_partition[:, j], 2 * c * cut(row), f"partition {row.astype(int)}")
    np.testing.assert_array_equal(np.asarray(ii.mib), 1)
    assert_mean(ii.phi, 0.0, "Phi at the MIB")


def test_the_mib_minimises_the_normalised_phi():
    """Barrett & Seth's MIB is the bipartition of least phi(P) / K(P), K = min(H(A_{t-1}),
    H(B_{t-1})), not of least phi(P). Nodes 0 and 1 swap, each copy flipped with
    probability 0.3; node 2 is rarely lit (a AND b, one time in five), so the cut {0, 1} | {2}
    loses the least information but has the least K: its normalised phi is the largest.
    K is checked against the plug-in entropies of the past parts (numpy), and the MIB
    against both orderings."""
    rng = np.random.default_rng(0)
    x = np.zeros((8000, 3), np.uint8)
    x[0] = (0, 1, 0)
    for t in range(1, len(x)):
        a, b, _ = x[t - 1]
        x[t] = (b ^ (rng.random() < 0.3), a ^ (rng.random() < 0.3), a & b & (rng.random() < 0.2))
    parts = np.asarray(an.all_bipartitions(3))
    ii = host(an.integrated_information(jnp.asarray(x), parts))

    def h(cols):
        _, c = np.unique(x[:-1][:, cols], axis=0, return_counts=True)
        return float(-(c / c.sum() * np.log2(c / c.sum())).sum())

    k = np.array([min(h(np.flatnonzero(p)), h(np.flatnonzero(~p))) for p in parts])
    np.testing.assert_allclose(ii.normalised, ii.per_partition / k, rtol=1e-5)
    assert int(ii.mib) == int(np.argmin(ii.normalised)) and float(ii.phi) == float(ii.per_partition[int(ii.mib)])
    cut = [j for j, p in enumerate(parts) if p.tolist() == [True, True, False]][0]
    assert int(np.argmin(ii.per_partition)) == cut != int(ii.mib)


def test_symbols():
    np.testing.assert_array_equal(np.asarray(an.pack_bits(jnp.asarray(X8))), np.arange(256))
    big = jnp.asarray(uniform(9, (200, 100)) < 0.5, jnp.uint8)
    big = jnp.concatenate([big, big[:50]])
    h = np.asarray(an.symbols(big))
    assert (h >= 0).all() and len(set(h.tolist())) == 200 and (h[200:] == h[:50]).all()
    assert an.observed_alphabet(big) == 200


def test_random_bipartitions_are_uniform_in_size_and_nodes():
    """Part A's size is uniform in 1..m-1 (chi-square over 4000 draws, m = 5) and, given
    its size s, each node is in A with probability s/m, so over all rows with probability
    1/2 (binomial test per node); every row has both parts."""
    m, count = 5, 4000
    p = np.asarray(an.random_bipartitions(jax.random.key(3), m, count))
    assert p.shape == (count, m) and p.dtype == bool
    sizes = p.sum(1)
    assert sizes.min() >= 1 and sizes.max() <= m - 1
    assert stats.chisquare(np.bincount(sizes, minlength=m)[1:]).pvalue > ALPHA
    for node in range(m):
        assert stats.binomtest(int(p[:, node].sum()), count, 0.5).pvalue > ALPHA, node
    for s in range(1, m):  # given the size: a uniform subset, node by node s/m
        rows = p[sizes == s]
        for node in range(m):
            assert stats.binomtest(int(rows[:, node].sum()), len(rows), s / m).pvalue > ALPHA, (s, node)


RAMP = jnp.arange(100, dtype=jnp.int32)  # 100 distinct symbols


@pytest.mark.parametrize("call,message", [
    (lambda net, k, x: an.derrida(net, k, ds=(2, 1)), r"ds = \(2, 1\): distances must be a non-empty, strictly incr"),
    (lambda net, k, x: an.derrida(net, k, ds=()), r"ds = \(\): distances must be a non-empty"),
    (lambda net, k, x: an.derrida(net, k, fit=20), r"fit = 20: must lie in \[1, len\(ds\) = 10\]"),
    (lambda net, k, x: an.derrida(net, k, samples=1), r"samples = 1: at least 2 pairs per distance"),
    (lambda net, k, x: an.attractors_from(net, jnp.zeros((3, 19), jnp.uint8)), r"x0 has shape \(3, 19\): must be \[M, n = 20\]"),
    (lambda net, k, x: an.closed_loop_sensitivity(net, jnp.arange(24), None, "all"),
     r"free_states = 'all': allowed: 'visited', 'uniform'"),
    (lambda net, k, x: an.pack_bits(jnp.zeros((5, 31), jnp.uint8)), r"pack_bits: 31 bits do not fit .*use hash_bits"),
    (lambda net, k, x: an.all_bipartitions(1), r"m = 1: .*allowed 2 <= m <= 20"),
    (lambda net, k, x: an.all_bipartitions(21), r"m = 21: .*allowed 2 <= m <= 20"),
    (lambda net, k, x: an.random_bipartitions(k, 1, 3), r"m = 1: a bipartition needs at least 2 nodes"),
    (lambda net, k, x: an.entropy_rate(x, 4, surrogates=-1), r"entropy_rate: surrogates = -1; must be an integer >= 0"),
    (lambda net, k, x: an.entropy_rate(x, 4, min_per_bin=0), r"entropy_rate: min_per_bin = 0; must be > 0"),
    (lambda net, k, x: an.entropy_rate(x, 4, k=-1), r"entropy_rate: k = -1; must be an integer >= 0"),
    (lambda net, k, x: an.entropy_rate(jnp.zeros((10, 2), jnp.int32), 4),
     r"entropy_rate: x has shape \(10, 2\); must be a 1-D symbol stream"),
    (lambda net, k, x: an.transfer_entropy(x, x[:50], 4, 4),
     r"transfer_entropy: source has shape \(100,\) and target \(50,\); they must be equal"),
    (lambda net, k, x: an.integrated_information(jnp.zeros((100, 1), jnp.uint8), an.all_bipartitions(2)),
     r"integrated_information: nodes has shape \(100, 1\); must be \[T, m\] with m >= 2 nodes"),
    (lambda net, k, x: an.integrated_information(jnp.zeros((100, 3), jnp.uint8), an.all_bipartitions(2)),
     r"integrated_information: partitions has shape \(1, 2\); must be \[P, m = 3\]"),
    (lambda net, k, x: an.attractors(net, k, starts=0), r"^starts = 0: must be an integer >= 1"),
    (lambda net, k, x: an.random_bipartitions(k, 4, 0), r"^count = 0: must be an integer >= 1"),
    (lambda net, k, x: an.clamped_nodes(jnp.array([3, 20]), 20), r"^coupling maps a sensor to node 20; nodes are 0..19$"),
    (lambda net, k, x: an.clamped_nodes(jnp.array([-1, 3]), 20), r"^coupling maps a sensor to node -1; nodes are 0..19$"),
    (lambda net, k, x: an.entropy_rate(RAMP.astype(jnp.float32), 4),
     r"^entropy_rate: x has dtype float32; symbols must be integers \(or bool\): casting would merge"),
    (lambda net, k, x: an.predictive_information(RAMP % 3, 2),
     r"^predictive_information: x holds 3 distinct symbols, more than alphabet = 2; give the number"),
    (lambda net, k, x: an.active_information(RAMP % 2, 1), r"^active_information: x holds 2 distinct symbols, more than "
                                                        r"alphabet = 1"),
    (lambda net, k, x: an.transfer_entropy(RAMP % 5, RAMP % 2, 4, 2),
     r"^transfer_entropy: source holds 5 distinct symbols, more than source_alphabet = 4"),
    (lambda net, k, x: an.transfer_entropy(RAMP % 2, RAMP % 3, 2, 2),
     r"^transfer_entropy: target holds 3 distinct symbols, more than target_alphabet = 2"),
    (lambda net, k, x: an.integrated_information(jnp.full((100, 3), 2, jnp.uint8), an.all_bipartitions(3)),
     r"^integrated_information: nodes holds values other than 0 and 1 \(min 2, max 2\); node trajectories are bits"),
    (lambda net, k, x: an.integrated_information(jnp.zeros((100, 3), jnp.float32), an.all_bipartitions(3)),
     r"^integrated_information: nodes has dtype float32; symbols must be integers"),
    (lambda net, k, x: an.integrated_information(jnp.zeros((100, 3), jnp.uint8), np.zeros((0, 3), bool)),
     r"^integrated_information: partitions has shape \(0, 3\); at least one bipartition is needed"),
])
def test_bad_measure_arguments_are_named(call, message):
    net = bn.random_network(jax.random.key(1), 20, 0.5)
    with pytest.raises(ValueError, match=message):
        call(net, jax.random.key(0), jnp.zeros(100, jnp.int32))


def test_symbols_are_labels_counted_against_the_alphabet_never_ranged():
    """A stream's symbols are labels: hashed state symbols (huge, negative) with the
    observed alphabet, as `bnjax analyse` passes them, are taken, and their estimate is the
    one of the same stream relabelled 0..K-1. Under jit the count cannot be checked, and
    the traced call gives the same value."""
    rng = np.random.default_rng(3)
    labels = rng.integers(0, 3, 400)
    hashed = jnp.asarray(np.array([-7, 123456789, 2**31 - 1])[labels], jnp.int32)
    plain = an.entropy_rate(jnp.asarray(labels, jnp.int32), 3, 1).value
    assert an.observed_alphabet(hashed) == 3
    assert float(an.entropy_rate(hashed, 3, 1).value) == float(plain)
    traced = jax.jit(lambda x: an.entropy_rate(x, 2, 1, min_per_bin=1).value)(hashed)  # 3 symbols, alphabet 2
    assert float(traced) == float(plain)
    with pytest.raises(ValueError, match=r"x holds 3 distinct symbols, more than alphabet = 2"):
        an.entropy_rate(hashed, 2, 1, min_per_bin=1)
