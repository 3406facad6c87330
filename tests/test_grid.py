"""Grids: pinned keys and networks, sub-grids, axes, programs, chunking, custom mechanisms."""

import csv
import dataclasses
import hashlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bnjax import config as cfg
from bnjax import grid
from bnjax import network as bn

ROOT = Path(__file__).resolve().parents[1]


def exp_of(**tables):
    d = {"experiment": {"preset": "paper", "seed": 11, "replicas": 3},
         "network": {"n": 40, "bias": [0.21, 0.79]}, "sensing": {"encoding": ["direct", "dual"]},
         "protocol": {"trials": 3, "ticks": 80}}
    for k, v in tables.items():
        t, f = k.split("__")
        if t == "experiment":
            d[t][f] = v
        else:
            d.setdefault(t, {})[f] = v
    return cfg.from_dict(d)


def net_hash(net, i=0):
    a = [np.asarray(x[i]) for x in (net.inputs, net.tables, net.outputs)]
    return hashlib.sha256(b"".join(x.tobytes() for x in a)).hexdigest()[:16]


@pytest.fixture(scope="module")
def full():
    return grid.run_grid(exp_of())


def _row(g, bias, enc, replica, **extra):
    t = g.table()
    m = (np.isclose(t["bias"], bias)) & (t["encoding"] == enc) & (t["replica"] == replica)
    for k, v in extra.items():
        m &= t[k] == v
    return t, int(np.flatnonzero(m)[0])


# ------------------------------------------------------------------ golden values
# (seed 0): replica key data, network hash, initial coupling and first trial fitness. The
# fitness is the stored results' own first_trial_fitness (results/*/results.csv), so these
# pin the contract that stored results reproduce.
GOLDEN = [
    ("paper", 100, 0.21, "direct", 0, [132301043, 2799526309], "cc6326a11ff807d0",
     [84, 65, 20, 0, 13, 73, 70, 43, 60, 41, 34, 18, 50, 33, 54, 76, 63, 58, 85, 22, 51, 38, 72, 71]),
    ("paper", 100, 0.5, "dual", 7, [661128036, 3463921868], "57bb14ccc10b1156",
     [57, 78, 2, 22, 11, 91, 38, 69, 68, 25, 47, 70, 96, 90, 20, 39, 13, 66, 26, 0, 16, 28, 49, 17]),
    ("authors", 100, 0.79, "direct", 0, [2140553553, 1235192723], "bb7f136047afcf44", list(range(24))),
]


def _stored_first_fitness(preset, n, bias, enc, rep):
    with open(ROOT / "results" / preset / "results.csv") as f:
        for r in csv.DictReader(f):
            if (int(r["n"]), float(r["bias"]), r["encoding"], int(r["replica"])) == (n, bias, enc, rep):
                return r["first_trial_fitness"]
    raise KeyError((preset, n, bias, enc, rep))


@pytest.mark.parametrize("preset,n,bias,enc,rep,key,h,coupling", GOLDEN)
def test_golden_keys_networks_couplings_and_first_trial(preset, n, bias, enc, rep, key, h, coupling):
    got = np.asarray(jax.random.key_data(grid.replica_keys(0, n, [bias], [cfg.ENCODINGS.index(enc)], [rep])))[0]
    assert got.tolist() == key
    exp = cfg.from_dict({"experiment": {"preset": preset, "replicas": [rep]}, "network": {"n": n, "bias": bias},
                         "sensing": {"encoding": enc}, "protocol": {"trials": 1}})
    g = grid.GridRun(exp)
    b = g.batches[0]
    assert net_hash(b.params.network) == h
    assert np.asarray(b.params.coupling[0]).tolist() == coupling
    for _ in g.chunks():
        pass
    assert f"{b.history['fitness'][0, 0]:.6g}" == _stored_first_fitness(preset, n, bias, enc, rep)


def test_key_is_the_documented_fold_chain():
    """fold_in(fold_in(fold_in(fold_in(key(seed), n), bias code), encoding), replica), by hand."""
    k = jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(jax.random.key(3), 100),
                                                                 210000), 1), 5)
    got = grid.replica_keys(3, 100, [0.21], [1], [5])
    assert np.array_equal(jax.random.key_data(got)[0], jax.random.key_data(k))


def test_distinct_cells_and_replicas_give_distinct_networks(full):
    hashes = {net_hash(full.batches[0].params.network, i) for i in range(full.batches[0].size)}
    assert len(hashes) == full.batches[0].size == 12


# ------------------------------------------------------------------ sub-grids and chunking
def test_subgrid_reproduces_replica(full):
    sub = grid.run_grid(exp_of(network__bias=0.79, sensing__encoding="dual", experiment__replicas=[2]))
    t, i = _row(full, 0.79, "dual", 2)
    np.testing.assert_array_equal(sub.table()["fitness"][0], t["fitness"][i])
    np.testing.assert_array_equal(np.asarray(sub.batches[0].life.best["coupling"][0]),
                                  np.asarray(full.batches[0].life.best["coupling"][i]))


def test_chunking_and_replica_count_do_not_change_numbers(full):
    chunked = grid.run_grid(exp_of(experiment__replicas=2), chunk_epochs=1)
    t = full.table()
    keep = t["replica"] < 2
    np.testing.assert_array_equal(chunked.table()["fitness"], t["fitness"][keep])
    np.testing.assert_array_equal(chunked.table()["accepted"], t["accepted"][keep])


def test_cache_blocks_do_not_change_numbers(full):
    """12 rows run as blocks of 5, 5 and 2 (`run.block_robots`, `jax.lax.map` with a short
    last block): every number of the table and every leaf of the final lives bit for bit
    as all 12 at once (the automatic block holds them all)."""
    from bnjax import blocks

    assert blocks.block_rows(0, 40) >= 12  # `full` ran unblocked (the automatic block, on any platform)
    blocked = grid.run_grid(exp_of(run__block_robots=5))
    assert blocks.block_rows(5, 40) == 5
    a, b = full.table(), blocked.table()
    for k in a:
        np.testing.assert_array_equal(np.asarray(b[k]), np.asarray(a[k]), err_msg=k)
    raw = lambda x: np.asarray(jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x)
    for x, y in zip(jax.tree.leaves(full.batches[0].life), jax.tree.leaves(blocked.batches[0].life)):
        np.testing.assert_array_equal(raw(y), raw(x))
    assert blocked.exp.fingerprint() == full.exp.fingerprint()  # the block is not part of the numbers


def test_noise_stream_is_a_program_field(full):
    """`sensing.noise_stream = "threefry16"`: its own program, every robot's Params carry it (so
    replays draw the same stream), other numbers than the default stream, and its own fingerprint;
    the default leaves the fingerprint as it was (FINGERPRINT_DEFAULTS)."""
    from bnjax import sensing

    assert cfg.FIELDS["sensing.noise_stream"].choices == sensing.NOISE_STREAMS  # the config (no JAX) and the kernel agree
    e = exp_of(sensing__noise_stream="threefry16", experiment__replicas=1)
    g = grid.run_grid(e)
    assert g.batches[0].program.noise_stream == "threefry16" and g.batches[0].params.noise_stream == "threefry16"
    assert full.batches[0].params.noise_stream == "threefry"
    t, ref = g.table(), full.table()
    keep = ref["replica"] == 0
    assert not np.array_equal(t["fitness"], ref["fitness"][keep])
    assert e.fingerprint() != exp_of(experiment__replicas=1).fingerprint()
    assert exp_of(sensing__noise_stream="threefry").fingerprint() == full.exp.fingerprint()


@pytest.mark.parametrize("tables", [
    dict(robot__physics="dynamics2d", arena__start_pose="random"),  # one robot, a random start pose
    dict(robot__count=3, robot__physics="dynamics2d", arena__start_pose="random", network__bias=0.5,
         sensing__encoding="direct"),  # an arena of 3 robots placed apart
])
def test_quick_build_is_the_full_build_bit_for_bit(tables, monkeypatch):
    """Small batches build with LLVM's optimisation off (`grid.build_batch_quick`): the
    same networks, couplings, poses, keys and lives as the optimised build."""
    exp = exp_of(**tables)
    cells = exp.cells()
    program, arena = grid.program_of(cells, None), grid.arena_of(cells[0])
    calls = []

    def spy(name):
        fn = getattr(grid, name)
        return lambda *a: calls.append(name) or fn(*a)

    for name in ("build_batch_quick", "build_batch_jit"):
        monkeypatch.setattr(grid, name, spy(name))
    built = {}
    for name, limit in (("quick", 10**9), ("full", 0)):
        monkeypatch.setattr(grid, "QUICK_BUILD_NODES", limit)
        leaves = jax.tree.leaves(grid.make_batch(exp, cells, list(range(len(cells))), program, arena))
        built[name] = [np.asarray(jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x)
                       for x in leaves]
    assert calls == ["build_batch_quick", "build_batch_jit"]
    assert len(built["quick"]) == len(built["full"]) > 10
    for a, b in zip(built["quick"], built["full"], strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")


def test_robot_r_of_an_arena_is_keyed_fold_in_of_its_replica_key():
    """Robot r of an arena builds its network from split(fold_in(replica key, r))[0], as
    one robot builds its own from split(replica key)[0] (make_batch's docstring): every
    robot of every row, and robot 0 is not the one-robot replica's network."""
    exp = exp_of(robot__count=3, robot__physics="dynamics2d", arena__start_pose="random",
                 sensing__encoding="direct", experiment__replicas=2)
    cells = exp.cells()
    program = grid.program_of(cells, None)
    rows, params, _ = grid.make_batch(exp, cells, list(range(len(cells))), program, grid.arena_of(cells[0]))
    keys = grid.replica_keys(exp.seed, program.n, rows["bias"], rows["encoding"], rows["replica"])
    inputs, tables = np.asarray(params.network.inputs), np.asarray(params.network.tables)
    assert inputs.shape[:2] == (4, 3)
    for b in range(4):
        for r in range(3):
            k_net = jax.random.split(jax.random.fold_in(keys[b], r))[0]
            net = bn.random_network(k_net, program.n, float(rows["bias"][b]), program.k)
            np.testing.assert_array_equal(inputs[b, r], np.asarray(net.inputs))
            np.testing.assert_array_equal(tables[b, r], np.asarray(net.tables))
        alone = bn.random_network(jax.random.split(keys[b])[0], program.n, float(rows["bias"][b]), program.k)
        assert not np.array_equal(inputs[b, 0], np.asarray(alone.inputs))


def test_auto_block_sizes():
    """About 8 MiB of network state (8 bytes a node) per block, 256..4096 robots, whole arenas."""
    from bnjax import blocks

    cpu = dict(platform="cpu")
    assert blocks.auto_block(1000, **cpu) == (8 << 20) // 8000 == 1048
    assert blocks.auto_block(100, **cpu) == 4096 and blocks.auto_block(10_000, **cpu) == 256
    assert blocks.auto_block(1000, robots_per_row=8, **cpu) == 131
    assert blocks.block_rows(7, 100, robots_per_row=8) == 1  # fewer robots than an arena: one arena a block
    assert blocks.auto_block(1000, platform="gpu") == blocks.UNBLOCKED  # an accelerator: every row at once
    with pytest.raises(cfg.ConfigError, match="run.block_robots"):
        exp_of(run__block_robots=-1)


def test_seed_changes_numbers(full):
    other = grid.run_grid(exp_of(experiment__seed=12, experiment__replicas=1))
    assert net_hash(other.batches[0].params.network) != net_hash(full.batches[0].params.network)


# ------------------------------------------------------------------ axes and programs
def test_traced_axis_is_one_program_and_paired():
    """noise is traced: one program for all values; cells differing only in noise share the
    network and the initial coupling; adding a noise value leaves the other cells' numbers."""
    e2 = exp_of(sensing__noise=[0.0, 0.05], network__bias=0.21, sensing__encoding="direct", experiment__replicas=2)
    e3 = exp_of(sensing__noise=[0.0, 0.02, 0.05], network__bias=0.21, sensing__encoding="direct",
                experiment__replicas=2)
    assert len(e2.programs()) == 1 and len(e3.programs()) == 1
    g2, g3 = grid.run_grid(e2), grid.run_grid(e3)
    t2, t3 = g2.table(), g3.table()
    assert t2["sensing.noise"].tolist() == [0.0, 0.0, 0.05, 0.05]
    b = g2.batches[0]
    assert net_hash(b.params.network, 0) == net_hash(b.params.network, 2)  # same replica 0, other noise
    assert np.array_equal(b.params.coupling[1], b.params.coupling[3])
    for noise in (0.0, 0.05):
        for r in range(2):
            i2 = np.flatnonzero((t2["sensing.noise"] == noise) & (t2["replica"] == r))[0]
            i3 = np.flatnonzero((t3["sensing.noise"] == noise) & (t3["replica"] == r))[0]
            np.testing.assert_array_equal(t2["fitness"][i2], t3["fitness"][i3])
    assert np.asarray(b.params.noise).tolist() == pytest.approx([0.0, 0.0, 0.05, 0.05])  # the value each robot runs


def test_static_axis_is_one_program_per_value():
    e = exp_of(network__k=[2, 3], protocol__ticks=[40, 60], network__bias=0.5, sensing__encoding="direct",
               experiment__replicas=1)
    progs = e.programs()
    assert len(progs) == 4
    g = grid.run_grid(e)
    ks = sorted({b.program.k for b in g.batches})
    assert ks == [2, 3] and {b.program.protocol.ticks for b in g.batches} == {40, 60}
    assert g.batches[0].params.network.inputs.shape[-1] in (2, 3)
    t = g.table()
    assert set(t["network.k"].tolist()) == {2, 3}


def test_trials_axis_pads_history():
    e = exp_of(protocol__trials=[2, 4], network__bias=0.5, sensing__encoding="direct", experiment__replicas=1)
    g = grid.run_grid(e)
    t = g.table()
    short = np.flatnonzero(t["trials"] == 2)[0]
    assert np.isnan(t["fitness"][short, 2:]).all() and np.isfinite(t["fitness"][short, :2]).all()
    assert np.isfinite(t["fitness"][np.flatnonzero(t["trials"] == 4)[0]]).all()
    # chunks of 3 epochs: the 2-trial cell ends inside the first chunk, whose robot-steps
    # count its 2 trials, not 3; the second chunk has the 4-trial cell alone
    g = grid.GridRun(e)
    chunks = [(epoch, steps) for epoch, steps, _ in g.chunks(chunk_epochs=3)]
    ticks = e.cells()[0]["protocol.ticks"]
    assert chunks == [(3, (2 + 3) * ticks), (4, 1 * ticks)]
    assert sum(s for _, s in chunks) == e.robot_steps == (2 + 4) * ticks


# ------------------------------------------------------------------ a user's own mechanism
@dataclasses.dataclass(frozen=True)
class SwapTwoSensors:
    """A mechanism written outside bnjax: swap the nodes of two random sensors."""

    def init(self, net, coupling):
        return {"coupling": coupling}

    def propose(self, key, genome, params):
        i, j = jax.random.choice(key, genome["coupling"].shape[0], (2,), replace=False)
        c = genome["coupling"]
        return {"coupling": c.at[i].set(c[j]).at[j].set(c[i])}, jnp.int32(2)

    def apply(self, genome, params):
        return dataclasses.replace(params, coupling=genome["coupling"])


def test_custom_mechanism_through_run_grid():
    e = exp_of(network__bias=0.5, sensing__encoding="direct", experiment__replicas=2)
    g = grid.run_grid(e, mechanism=SwapTwoSensors())
    b = g.batches[0]
    c0 = np.sort(np.asarray(b.params.coupling), axis=1)
    best = np.sort(np.asarray(b.life.best["coupling"]), axis=1)
    np.testing.assert_array_equal(c0, best)  # swaps keep the set of fed nodes
    assert set(np.asarray(g.table()["q"])[:, 1:].ravel().tolist()) == {2}


def test_every_builtin_mechanism_runs_from_its_config_fields():
    """The config's [mechanism] fields reach each built-in mechanism (`program_of` ->
    `from_fields`), and a short grid of all five proposes within each one's range: q
    rewirings for inputs, structure and functions (q_min..q_max = 2..4), one or two
    outputs moved, and both for inputs_outputs; the first trial proposes nothing. The
    genomes stay valid: outputs distinct and off the sensor-fed nodes, inputs without
    self-loops, tables packed as the network's, changed only by an accepted proposal."""
    from bnjax import mechanisms as mech

    names = ["inputs", "outputs", "inputs_outputs", "structure", "functions"]
    e = exp_of(network__n=30, network__bias=0.5, sensing__encoding="direct", experiment__replicas=2,
               protocol__trials=6, protocol__ticks=10, mechanism__name=names, mechanism__q_min=2,
               mechanism__q_max=4, mechanism__p_outputs=0.7)
    g = grid.run_grid(e)
    want = {"inputs": mech.Inputs("distinct_uncoupled", 2, 4, True),
            "outputs": mech.Outputs(True),
            "inputs_outputs": mech.InputsOutputs("distinct_uncoupled", 2, 4, True, 0.7),
            "structure": mech.Structure(2, 4, False),
            "functions": mech.Functions(2, 4)}
    genome = {"inputs": {"coupling"}, "outputs": {"outputs"}, "inputs_outputs": {"coupling", "outputs"},
              "structure": {"inputs"}, "functions": {"tables"}}
    q_range = {"inputs": (2, 4), "outputs": (1, 2), "inputs_outputs": (2, 6), "structure": (2, 4), "functions": (2, 4)}
    t = g.table()
    assert [b.program.protocol.mechanism for b in g.batches] == [want[m] for m in names]
    for b, m in zip(g.batches, names):
        best = {k: np.asarray(v) for k, v in b.life.best.items()}
        assert set(best) == genome[m], m
        q = t["q"][t["mechanism.name"] == m]
        lo, hi = q_range[m]
        assert (q[:, 0] == 0).all() and lo <= q[:, 1:].min() and q[:, 1:].max() <= hi, (m, q)
        coupling = best.get("coupling", np.asarray(b.params.coupling))
        if "outputs" in best:
            o = best["outputs"]
            assert (o[:, 0] != o[:, 1]).all(), m
            assert not any(set(o[r].tolist()) & set(coupling[r].tolist()) for r in range(len(o))), m
        if m == "structure":
            inputs = best["inputs"]
            assert ((0 <= inputs) & (inputs < 30)).all() and not (inputs == np.arange(30)[None, :, None]).any()
        if m == "functions":  # packed k = 3 tables (uint8, one per node); the inputs stay the network's
            t0 = np.asarray(b.params.network.tables)
            assert best["tables"].dtype == t0.dtype == np.uint8 and best["tables"].shape == t0.shape == (2, 30)
            flipped = np.unpackbits((best["tables"] ^ t0)[..., None], axis=-1).sum((1, 2))
            accepted = t["accepted"][t["mechanism.name"] == m][:, 1:].any(1)
            assert ((flipped > 0) <= accepted).all()  # a robot that never accepted keeps its tables
    # inputs_outputs: with p_outputs 0.7, some of its 10 proposals move outputs too (q above q_max)
    q = t["q"][t["mechanism.name"] == "inputs_outputs"][:, 1:]
    assert (q > 4).any()
