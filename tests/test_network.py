import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hst
from scipy import stats

from bnjax import network as bn


def test_truth_table_lookup():
    # node 0 = AND(x1, x2) ignoring x3 order: index = x1 + 2*x2 + 4*x3
    inputs = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
    tables = np.zeros((4, 8), int)
    tables[0] = [(j & 1) & ((j >> 1) & 1) for j in range(8)]  # x1 AND x2
    tables[1, 4] = 1  # only index 4: x1=0, x2=0, x3=1
    tables[2] = 1  # constant 1
    tables[3] = [(j >> 2) & 1 for j in range(8)]  # copy x3 (= node 2)
    net = bn.BooleanNetwork.from_arrays(inputs, tables)
    x = jnp.array([0, 1, 1, 1], jnp.uint8)
    # node0: x1=node1=1, x2=node2=1 -> 1; node1: inputs (0,2,3)=(0,1,1) idx 6 -> 0;
    # node2 -> 1; node3: x3 = node2 = 1 -> 1
    assert np.asarray(bn.update(net, x)).tolist() == [1, 0, 1, 1]
    x = jnp.array([0, 0, 0, 1], jnp.uint8)
    # node1: (0,0,1) idx 4 -> 1; node3: node2=0 -> 0
    assert np.asarray(bn.update(net, x)).tolist() == [0, 1, 1, 0]


def test_truth_table_index_weights_are_asymmetric():
    """MODEL.md: index = x1 + 2*x2 + 4*x3. Node 0 computes x1 AND NOT x2 (asymmetric in
    x1 and x2) and node 1 the table whose only 1 is at index 1 + 4 = 5 (x1 and x3, not
    x2): every input combination, so swapping any two weights changes an output."""
    inputs = np.array([[2, 3, 4], [2, 3, 4], [0, 1, 3], [0, 1, 2], [0, 1, 2]])
    tables = np.zeros((5, 8), int)
    tables[0] = [(j & 1) & (1 - ((j >> 1) & 1)) for j in range(8)]
    tables[1, 5] = 1
    net = bn.BooleanNetwork.from_arrays(inputs, tables, outputs=(0, 1))
    for x1 in (0, 1):
        for x2 in (0, 1):
            for x3 in (0, 1):
                x = jnp.array([0, 0, x1, x2, x3], jnp.uint8)
                out = np.asarray(bn.update(net, x))
                assert out[0] == (x1 and not x2), (x1, x2, x3)
                assert out[1] == (x1 and not x2 and x3), (x1, x2, x3)


def test_pack_bit_order_is_the_table_index():
    """Bit j of a packed table is entry j (index x1 + 2 x2 + 4 x3): a single 1 at entry j
    packs to 2**j, pinned from outside the packing code."""
    for j in range(8):
        t = np.zeros(8, bool)
        t[j] = True
        assert int(bn.pack_tables(t)) == 2**j
        assert bn.unpack_tables(np.uint8(2**j)).tolist() == t.tolist()


def test_pack_unpack_roundtrip():
    t = np.random.default_rng(0).integers(0, 2, (50, 8)).astype(bool)
    assert (bn.unpack_tables(bn.pack_tables(t)) == t).all()


def test_smaller_k_is_padded_exactly():
    inputs = np.array([[1], [0]])
    tables = np.array([[1, 0], [0, 1]])  # node0 = NOT node1, node1 = node0
    net = bn.BooleanNetwork.from_arrays(inputs, tables, outputs=(0, 1))
    assert np.asarray(bn.update(net, jnp.array([1, 0], jnp.uint8))).tolist() == [1, 1]
    assert np.asarray(bn.update(net, jnp.array([0, 1], jnp.uint8))).tolist() == [0, 0]


@pytest.fixture(scope="module")
def many_networks():
    keys = jax.random.split(jax.random.key(0), 40)
    return jax.vmap(lambda k: bn.random_network(k, 200, 0.21))(keys)


def test_generation_structure(many_networks):
    inp = np.asarray(many_networks.inputs)
    n = inp.shape[1]
    assert inp.min() >= 0 and inp.max() < n
    assert not (inp == np.arange(n)[None, :, None]).any(), "self-loop"
    s = np.sort(inp, axis=-1)
    assert not (s[..., 1:] == s[..., :-1]).any(), "duplicate input"
    assert (np.asarray(many_networks.outputs) == [n - 1, n - 2]).all()


def test_generation_bias_within_binomial_bounds(many_networks):
    t = bn.unpack_tables(np.asarray(many_networks.tables))  # [40, 200, 8]
    body, out = t[:, :-2], t[:, -2:]
    lo, hi = stats.binom.interval(0.9999, body.size, 0.21)
    assert lo <= body.sum() <= hi
    lo, hi = stats.binom.interval(0.9999, out.size, 0.5)
    assert lo <= out.sum() <= hi


def test_inputs_uniform_over_other_nodes(many_networks):
    inp = np.asarray(many_networks.inputs)[:, :10]  # first 10 nodes of 40 networks
    counts = np.bincount(inp.ravel(), minlength=200)
    expected = inp.size / 199  # node i never feeds itself
    assert stats.chisquare(counts[10:], np.full(190, expected * counts[10:].sum() / (expected * 190))).pvalue > 1e-4


@pytest.mark.parametrize("bias", [-0.1, 1.5])
def test_bad_bias(bias):
    with pytest.raises(ValueError, match=r"bias = .*\[0, 1\]"):
        bn.random_network(jax.random.key(0), 10, bias)


def test_k_too_large_and_bad_arrays():
    with pytest.raises(ValueError, match="n = 3"):
        bn.random_network(jax.random.key(0), 3, 0.5)
    with pytest.raises(ValueError, match="inputs must lie in"):
        bn.BooleanNetwork.from_arrays([[1, 2, 7], [0, 2, 3], [0, 1, 3], [0, 1, 2]], np.zeros((4, 8), int))
    with pytest.raises(ValueError, match="tables must have shape"):
        bn.BooleanNetwork.from_arrays([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], np.zeros((4, 4), int))
    with pytest.raises(ValueError, match="outputs"):
        bn.BooleanNetwork.from_arrays([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], np.zeros((4, 8), int), (0, 9))


@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_save_load_roundtrip(tmp_path, suffix):
    net = bn.random_network(jax.random.key(1), 30, 0.5)
    bn.save_network(net, tmp_path / f"net{suffix}")
    back = bn.load_network(tmp_path / f"net{suffix}")
    for a, b in zip(jax.tree.leaves(net), jax.tree.leaves(back)):
        assert np.array_equal(a, b)


def test_load_network_names_a_file_that_is_not_a_network(tmp_path):
    """Each wrong file is refused by name with what it is, not numpy's KeyError or its
    pickle advice; the arguments of save_network in the wrong order are named too."""
    net = bn.random_network(jax.random.key(1), 10, 0.5)
    with pytest.raises(FileNotFoundError, match=r"net.npz does not exist"):
        bn.load_network(tmp_path / "net.npz")
    with pytest.raises(ValueError, match=r"net.csv must end in .npz or .json \(got '.csv'\)"):
        bn.load_network(tmp_path / "net.csv")
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(ValueError, match=r"text.npz is not a network file written by save_network \(not an .npz"):
        bn.load_network(tmp_path / "text.npz")
    np.savez(tmp_path / "other.npz", fitness=np.zeros(3), inputs=np.zeros((10, 3)))
    with pytest.raises(ValueError, match=r"other.npz is not a network file .*\(no tables, outputs; it holds "
                                         r"\['fitness', 'inputs'\]\)"):
        bn.load_network(tmp_path / "other.npz")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"list.json is not a network file .*\(no inputs, tables, outputs; it "
                                         r"holds list\)"):
        bn.load_network(tmp_path / "list.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match=r"bad.json is not a network file written by save_network \(Expecting"):
        bn.load_network(tmp_path / "bad.json")
    bn.save_network(net, tmp_path / "flipped.npz")
    b = bytearray((tmp_path / "flipped.npz").read_bytes())
    i = b.index(b"\x93NUMPY", b.index(b"tables.npy"))  # the tables member's data
    b[i + 130:i + 146] = bytes(x ^ 0xFF for x in b[i + 130:i + 146])  # past the 128-byte .npy header
    (tmp_path / "flipped.npz").write_bytes(bytes(b))
    with pytest.raises(ValueError, match=r"flipped.npz is not a network file written by save_network \(Bad CRC"):
        bn.load_network(tmp_path / "flipped.npz")
    with pytest.raises(TypeError, match=r"net must be a BooleanNetwork, got PosixPath \(the network comes first"):
        bn.save_network(tmp_path / "net.npz", net)


def test_to_bnet():
    inputs = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
    tables = np.zeros((4, 8), int)
    tables[0, 3] = 1  # x1 & x2 & !x3  (index 3 = x1 + 2*x2)
    tables[1] = 1
    net = bn.BooleanNetwork.from_arrays(inputs, tables)
    text = bn.to_bnet(net).splitlines()
    assert text[0] == "targets, factors"
    assert text[1] == "x0, (x1 & x2 & !x3)"
    assert text[2] == "x1, 1"
    assert text[3] == "x2, 0"


_net12 = jax.jit(lambda key, bias: bn.random_network(key, 12, bias))
_update8 = jax.jit(jax.vmap(bn.update, in_axes=(None, 0)))


@settings(max_examples=30, deadline=None)
@given(hst.integers(0, 2**31 - 1), hst.floats(0.0, 1.0), hst.integers(0, 2**31 - 1))
def test_bnet_text_computes_what_update_computes(seed, bias, state_seed):
    """Read back as Boolean expressions (& and, | or, ! not, 0 / 1 constants), the
    `.bnet` text of any network gives, for any state, the same next state as `update`."""
    net = _net12(jax.random.key(seed), jnp.float32(bias))
    lines = bn.to_bnet(net).splitlines()
    assert lines[0] == "targets, factors" and len(lines) == 13
    exprs = {}
    for line in lines[1:]:
        name, expr = line.split(", ", 1)
        exprs[name] = compile(expr.replace("&", " and ").replace("|", " or ").replace("!", " not "), name, "eval")
    x = np.random.default_rng(state_seed).integers(0, 2, (8, 12)).astype(np.uint8)
    got = np.asarray(_update8(net, jnp.asarray(x)))
    for s, nxt in zip(x, got):
        env = {f"x{i}": bool(v) for i, v in enumerate(s)}
        assert [int(bool(eval(exprs[f"x{i}"], {}, env))) for i in range(12)] == nxt.tolist()


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5])
def test_batched_update_equals_plain_path(k):
    """The flat-gather batching rule of `update` (uint32 indices, or-combined masked table
    index) agrees exactly with the plain update, for every table width."""
    keys = jax.random.split(jax.random.key(3), 16)
    nets = jax.vmap(lambda key: bn.random_network(key, 77, 0.5, k=k))(keys)
    x = jax.random.bernoulli(jax.random.key(4), 0.5, (16, 77)).astype(jnp.uint8)
    fast = jax.jit(jax.vmap(bn.update))(nets, x)
    plain = jax.vmap(bn.update_plain)(nets, x)
    np.testing.assert_array_equal(np.asarray(fast), np.asarray(plain))
    # unbatched network, batched states (in_axes None) and nested vmap
    one = jax.tree.map(lambda a: a[0], nets)
    np.testing.assert_array_equal(np.asarray(jax.vmap(bn.update, (None, 0))(one, x)),
                                  np.asarray(jax.vmap(bn.update_plain, (None, 0))(one, x)))
    xx = x.reshape(4, 4, 77)
    nn = jax.tree.map(lambda a: a.reshape((4, 4) + a.shape[1:]), nets)
    np.testing.assert_array_equal(np.asarray(jax.vmap(jax.vmap(bn.update))(nn, xx)).reshape(16, 77), np.asarray(plain))
