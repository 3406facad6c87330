"""Random Boolean networks: generation, construction from arrays, I/O and update.

A network of n nodes has, per node, K = 3 input nodes and a truth table of 2**K entries
(index = x1 + 2*x2 + 4*x3 for the inputs in order). Two output nodes drive the wheels
(left, right); MODEL.md fixes them at nodes n-1 and n-2 with tables of bias 0.5.
"""

from __future__ import annotations

import dataclasses
import json
import re
import zipfile
import zlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap

from bnjax.constants import K_INPUTS


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BooleanNetwork:
    """A Boolean network as arrays (a pytree; batch it with vmap).

    Attributes:
      inputs: int32[n, k] input node indices of every node.
      tables: uint8[n] packed truth tables (uint16 for k = 4, uint32 for k = 5); bit j of
        tables[i] is node i's output for input index j = x1 + 2*x2 + 4*x3 + ... (k = 3:
        8 bits fit one byte).
      outputs: int32[2] output nodes (left wheel, right wheel).
    """

    inputs: jax.Array
    tables: jax.Array
    outputs: jax.Array

    @property
    def n(self) -> int:
        return self.inputs.shape[-2]

    @property
    def k(self) -> int:
        return self.inputs.shape[-1]

    def truth_tables(self) -> np.ndarray:
        """bool[n, 2**k] unpacked truth tables (host NumPy)."""
        return unpack_tables(np.asarray(self.tables), self.k)

    @classmethod
    def from_arrays(cls, inputs, tables, outputs=None) -> BooleanNetwork:
        """Build a network from explicit arrays, validating them.

        Args:
          inputs: int[n, k] input nodes per node, each in [0, n).
          tables: bool/int[n, 2**k] truth tables (0/1 entries).
          outputs: int[2] (left, right) output nodes; default (n-1, n-2).
        Raises:
          ValueError naming the offending array and what is allowed.
        """
        inputs = np.asarray(inputs)
        tables = np.asarray(tables)
        if inputs.ndim != 2:
            raise ValueError(f"inputs must be a 2-D array [n, k], got shape {inputs.shape}")
        n, k = inputs.shape
        if n < 2:
            raise ValueError(f"inputs has n = {n} rows (nodes): a robot's network needs at least 2 nodes, one per "
                             f"wheel")
        if k > MAX_K or k < 1:
            raise ValueError(f"inputs has k = {k} columns; allowed: 1 <= k <= {MAX_K} (tables pack into one integer)")
        if not np.issubdtype(inputs.dtype, np.integer):
            raise ValueError(f"inputs must be integers, got dtype {inputs.dtype}")
        if inputs.min() < 0 or inputs.max() >= n:
            raise ValueError(f"inputs must lie in [0, {n - 1}] (n = {n}); got values in [{inputs.min()}, {inputs.max()}]")
        if tables.shape != (n, 2**k):
            raise ValueError(f"tables must have shape ({n}, {2**k}), got {tables.shape}")
        if not np.isin(tables, (0, 1)).all():
            raise ValueError("tables entries must be 0 or 1")
        if outputs is None:
            outputs = (n - 1, n - 2)
        outputs = np.asarray(outputs)
        if outputs.shape == (2,) and not np.issubdtype(outputs.dtype, np.integer):
            raise ValueError(f"outputs must be two integer node indices, got dtype {outputs.dtype} "
                             f"({outputs.tolist()})")
        if outputs.shape != (2,) or outputs.min() < 0 or outputs.max() >= n:
            raise ValueError(f"outputs must be two node indices in [0, {n - 1}], got {outputs.tolist()}")
        if k < 3:  # pad to k = 3 with repeated inputs whose bits the table ignores
            tables = np.tile(tables, (1, 2 ** (3 - k)))
            inputs = np.concatenate([inputs, np.repeat(inputs[:, :1], 3 - k, axis=1)], axis=1)
        return cls(
            inputs=jnp.asarray(inputs, jnp.int32),
            tables=jnp.asarray(pack_tables(tables.astype(bool)), table_dtype(max(k, 3))),
            outputs=jnp.asarray(outputs, jnp.int32),
        )


def pack_tables(tables: np.ndarray) -> np.ndarray:
    """bool[..., 2**k] -> uint[...] (uint8 up to k = 3, then uint16, uint32): bit j of the
    result is tables[..., j]."""
    width = np.asarray(tables).shape[-1]
    dt = np.uint8 if width <= 8 else (np.uint16 if width <= 16 else np.uint32)
    tables = np.asarray(tables).astype(dt)
    return (tables << np.arange(width, dtype=dt)).sum(-1).astype(dt)


def unpack_tables(packed: np.ndarray, k: int = K_INPUTS) -> np.ndarray:
    """uint8[...] -> bool[..., 2**k], the inverse of `pack_tables`."""
    packed = np.asarray(packed)
    return ((packed[..., None] >> np.arange(2**k, dtype=np.uint8)) & 1).astype(bool)


MAX_K = 5  # tables of 2**k entries pack into one unsigned integer (uint32 for k = 5)


def table_dtype(k: int):
    """The unsigned dtype that holds a packed truth table of 2**k bits."""
    return {1: jnp.uint8, 2: jnp.uint8, 3: jnp.uint8, 4: jnp.uint16, 5: jnp.uint32}[k]


def check_generation_args(n: int, bias, k: int = K_INPUTS, self_loops: bool = False, output_bias=0.5) -> None:
    """Raise ValueError for arguments `random_network` cannot honour (concrete values only;
    traced biases are the caller's to validate, as `bnjax.config` does)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 4:
        raise ValueError(f"n = {n!r}: the network size must be an integer >= 4")
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= MAX_K:
        raise ValueError(f"k = {k!r}: inputs per node must be an integer in [1, {MAX_K}]")
    if k > n - (0 if self_loops else 1):
        raise ValueError(f"k = {k} is larger than {'n' if self_loops else 'n - 1'} = {n - (0 if self_loops else 1)}: "
                         f"inputs are distinct{'' if self_loops else ' and exclude the node itself'}")
    for name, b in (("bias", bias), ("output_bias", output_bias)):
        if isinstance(b, jax.core.Tracer):
            continue
        b = np.asarray(b)
        if b.ndim or not np.issubdtype(b.dtype, np.floating) and not np.issubdtype(b.dtype, np.integer):
            raise ValueError(f"{name} = {b!r}: must be a scalar number in [0, 1]")
        if not (np.isfinite(b) and 0.0 <= float(b) <= 1.0):
            raise ValueError(f"{name} = {float(b)}: the bias must lie in [0, 1]")


def _distinct_inputs(key: jax.Array, n: int, k: int = K_INPUTS, self_loops: bool = False) -> jax.Array:
    """int32[n, k]: for each node i, k distinct nodes drawn uniformly from the other n-1
    (from all n with `self_loops`).

    Draws r_j in [0, m - j) with m = n-1 (or n) and shifts each past the values already
    taken, in increasing order (a bijection onto the remaining values); then, without
    self-loops, skips node i. For k = 3: r1, r2 + (r2 >= r1), r3 shifted past min and max.
    """
    m = n if self_loops else n - 1
    keys = jax.random.split(key, k)
    taken = []
    for j in range(k):
        r = jax.random.randint(keys[j], (n,), 0, m - j)
        for t in _sorted(taken):
            r = r + (r >= t)
        taken.append(r)
    r = jnp.stack(taken, axis=1)
    if self_loops:
        return r.astype(jnp.int32)
    node = jnp.arange(n)[:, None]
    return (r + (r >= node)).astype(jnp.int32)


def _sorted(vals: list) -> list:
    """Elementwise ascending order of a short list of arrays (a sorting network of
    minimum/maximum; for two values: [min, max])."""
    vals = list(vals)
    for i in range(len(vals)):
        for j in range(len(vals) - 1 - i):
            a, b = vals[j], vals[j + 1]
            vals[j], vals[j + 1] = jnp.minimum(a, b), jnp.maximum(a, b)
    return vals


def random_network(key: jax.Array, n: int, bias, k: int = K_INPUTS, output_bias=0.5,
                   self_loops: bool = False) -> BooleanNetwork:
    """A random Boolean network as in the paper (MODEL.md, "Boolean network").

    Args:
      key: PRNG key.
      n: number of nodes (static). k: inputs per node (static, 1..5; the paper's is 3).
      bias: probability that a truth-table entry is 1; a float or a traced scalar.
      output_bias: bias of the two output nodes' tables (0.5); a float or traced.
      self_loops: whether a node may be one of its own inputs (static; MODEL.md: no).
    Returns:
      BooleanNetwork with outputs (n-1 left, n-2 right).
    """
    check_generation_args(n, bias, k, self_loops, output_bias)
    k_in, k_tab, k_out = jax.random.split(key, 3)
    inputs = _distinct_inputs(k_in, n, k, self_loops)
    bits = jax.random.uniform(k_tab, (n, 2**k)) < bias
    out_bits = jax.random.uniform(k_out, (2, 2**k)) < output_bias
    bits = bits.at[n - 2 :].set(out_bits)
    dt = table_dtype(k)
    tables = (bits.astype(dt) << jnp.arange(2**k, dtype=dt)).sum(-1).astype(dt)
    return BooleanNetwork(inputs=inputs, tables=tables, outputs=jnp.array([n - 1, n - 2], jnp.int32))


def _table_index(v):
    """Truth-table index sum_j 2**j * v[j] of the input values v [k, ...] (uint8)."""
    idx = v[0]
    for j in range(1, v.shape[0]):
        idx = idx + (1 << j) * v[j]
    return idx


def _table_index_or(v):
    """The same index as `_table_index`, as v[0] | v[1] << 1 | ... (the values are 0/1, so
    the bits never carry and it equals the sum), masked to k bits. The mask changes no
    value but tells LLVM the shift that follows is below the table's width, which drops
    XLA's out-of-range-shift check from the loop."""
    idx = v[0]
    for j in range(1, v.shape[0]):
        idx = idx | (v[j] << j)
    return idx & ((1 << v.shape[0]) - 1)


def update_plain(net: BooleanNetwork, x: jax.Array) -> jax.Array:
    """One synchronous update, the obvious way. x: uint8[n] node values (0/1) -> uint8[n]."""
    idx = _table_index(jnp.stack([x[net.inputs[:, j]] for j in range(net.k)]))
    return ((net.tables >> idx.astype(net.tables.dtype)) & 1).astype(jnp.uint8)


@custom_vmap
def _update(inputs_t, tables, x):
    v = x[inputs_t]  # [k, n]
    idx = _table_index(v)
    return ((tables >> idx.astype(tables.dtype)) & 1).astype(jnp.uint8)


#: A one-element gather from a flat operand (what `x.reshape(-1)[idx]` lowers to).
_FLAT_GATHER = jax.lax.GatherDimensionNumbers(offset_dims=(), collapsed_slice_dims=(0,), start_index_map=(0,))


@_update.def_vmap
def _update_batched(axis_size, in_batched, inputs_t, tables, x):
    """Under vmap: one flat gather over the whole batch (node values of all robots laid
    end to end, input indices offset by robot), in the planar [3, n] index layout, with
    uint32 indices. Measured on the CPU (issue 15, `scripts/update_cost.py`):
    - the flat gather runs ~1.7x faster than the batched gather vmap would emit, and the
      planar layout another ~1.5x faster than [n, 3] (no stride-3 de-interleave);
    - unsigned indices make XLA's clamp of each gathered index one compare and move
      instead of a sign test, compare and move: 21 instructions a node instead of 32,
      1.87 -> 1.39 ns a node update on one core at n = 1000. The masked table index
      (`_table_index_or`, which drops the shift check) gains 10 % on int32 indices and
      nothing more on uint32; it is kept as the stated invariant.
    Integer-exact, so it agrees bit for bit with `update_plain` (tests/test_network.py)."""
    inputs_t, tables, x = (a if b else jnp.broadcast_to(a, (axis_size,) + a.shape)
                           for a, b in zip((inputs_t, tables, x), in_batched))
    n = x.shape[-1]
    if axis_size * n >= 2**32:
        raise ValueError(f"network.update: {axis_size} robots x {n} nodes do not fit uint32 gather indices; "
                         "run fewer robots per device (run.block_robots)")
    offset = (jnp.arange(axis_size, dtype=jnp.uint32) * n)[:, None, None]
    flat = (inputs_t.astype(jnp.uint32) + offset)[..., None]
    v = jax.lax.gather(x.reshape(-1), flat, _FLAT_GATHER, (1,),
                       mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS)  # [B, k, n]
    idx = _table_index_or(jnp.swapaxes(v, 0, 1))
    return ((tables >> idx.astype(tables.dtype)) & 1).astype(jnp.uint8), True


def planar_inputs(net: BooleanNetwork) -> jax.Array:
    """[k, n] input indices input-major, the layout `update` gathers with; uint16 when n
    allows (half the memory traffic of int32 per tick). Compute it once outside a loop of
    updates (as `robot.rollout` does) and pass it on."""
    t = jnp.swapaxes(net.inputs, -1, -2)
    return t.astype(jnp.uint16) if net.n <= 65536 else t


def update(net: BooleanNetwork, x: jax.Array, inputs_t: jax.Array | None = None) -> jax.Array:
    """One synchronous update. x: uint8[n] node values (0/1) -> uint8[n].

    Same result as `update_plain`; under `jax.vmap` it batches into one flat gather.
    inputs_t: `planar_inputs(net)` when already computed (saves a transpose per call).
    """
    n = net.inputs.shape[-2]
    if jnp.shape(x)[-1:] != (n,):
        raise ValueError(f"x has shape {jnp.shape(x)}: the network has n = {n} nodes (x: uint8[n])")
    return _update(planar_inputs(net) if inputs_t is None else inputs_t, net.tables, x)


# ----------------------------------------------------------------------------- I/O
def save_network(net: BooleanNetwork, path: str | Path) -> None:
    """Write a network as .npz (inputs, unpacked tables, outputs) or .json.

    Raises ValueError for a path that is a directory or whose suffix is neither .npz nor
    .json (numpy would silently append .npz)."""
    if not isinstance(net, BooleanNetwork):
        raise TypeError(f"save_network(net, path): net must be a BooleanNetwork, got {type(net).__name__} "
                        "(the network comes first, then the path)")
    if np.ndim(net.inputs) != 2:
        raise ValueError(f"save_network: net holds a batch of networks (inputs {np.shape(net.inputs)}); save one "
                         f"at a time, e.g. jax.tree.map(lambda a: a[i], net) for network i")
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"save_network: {path} is a directory; give a file name ending in .npz or .json")
    if path.suffix not in (".npz", ".json"):
        raise ValueError(f"save_network: {path} must end in .npz or .json (got {path.suffix or 'no suffix'!r})")
    data = {
        "inputs": np.asarray(net.inputs),
        "tables": net.truth_tables().astype(np.uint8),
        "outputs": np.asarray(net.outputs),
    }
    if path.suffix == ".json":
        path.write_text(json.dumps({k: v.tolist() for k, v in data.items()}))
    else:
        np.savez(path, **data)


def load_network(path: str | Path) -> BooleanNetwork:
    """Read a network written by `save_network` (.npz or .json).

    Raises FileNotFoundError for a missing file and ValueError for a file that is not a
    network `save_network` wrote (naming what it holds)."""
    path = Path(path)
    if path.suffix not in (".npz", ".json"):
        raise ValueError(f"load_network: {path} must end in .npz or .json (got {path.suffix or 'no suffix'!r})")
    if not path.is_file():
        raise FileNotFoundError(f"load_network: {path} does not exist or is not a file")
    if path.suffix == ".npz" and not zipfile.is_zipfile(path):
        raise ValueError(f"load_network: {path} is not a network file written by save_network (not an .npz archive)")
    try:
        if path.suffix == ".json":
            data = json.loads(path.read_text())
        else:
            with np.load(path, allow_pickle=False) as f:
                data = {k: f[k] for k in f.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as e:  # not JSON, damaged, or objects
        raise ValueError(f"load_network: {path} is not a network file written by save_network ({e})") from None
    missing = [k for k in ("inputs", "tables", "outputs") if not isinstance(data, dict) or k not in data]
    if missing:
        held = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise ValueError(f"load_network: {path} is not a network file written by save_network (no "
                         f"{', '.join(missing)}; it holds {held})")
    return BooleanNetwork.from_arrays(np.asarray(data["inputs"]), np.asarray(data["tables"]), np.asarray(data["outputs"]))


#: A node name BoolNet, pyboolnet and CANA read in a .bnet file.
BNET_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def to_bnet(net: BooleanNetwork, names: list[str] | None = None) -> str:
    """The network in BoolNet's `.bnet` text format (also read by pyboolnet and CANA).

    Each node's function is written in disjunctive normal form over its inputs, one
    minterm per truth-table entry that is 1 (constants as 0 / 1).
    """
    inputs = np.asarray(net.inputs)
    tables = net.truth_tables()
    n, k = inputs.shape
    names = [f"x{i}" for i in range(n)] if names is None else list(names)
    if len(names) != n:
        raise ValueError(f"names: {len(names)} names for n = {n} nodes")
    bad = [nm for nm in names if not isinstance(nm, str) or not BNET_NAME.fullmatch(nm)]
    if bad:
        raise ValueError(f"names: {bad[0]!r} is not a BoolNet name (a letter or _, then letters, digits or _)")
    if len(set(names)) != n:
        dup = next(nm for nm in names if names.count(nm) > 1)
        raise ValueError(f"names: {dup!r} names two nodes; each node needs its own")
    lines = ["targets, factors"]
    for i in range(n):
        ones = np.flatnonzero(tables[i])
        if len(ones) == 0:
            expr = "0"
        elif len(ones) == 2**k:
            expr = "1"
        else:
            terms = []
            for j in ones:
                lits = [(names[inputs[i, b]] if (j >> b) & 1 else "!" + names[inputs[i, b]]) for b in range(k)]
                terms.append("(" + " & ".join(lits) + ")")
            expr = " | ".join(terms)
        lines.append(f"{names[i]}, {expr}")
    return "\n".join(lines) + "\n"
