"""Random Boolean networks: generation, construction from arrays, I/O and update.

A network of n nodes has, per node, K = 3 input nodes and a truth table of 2**K entries
(index = x1 + 2*x2 + 4*x3 for the inputs in order). Two output nodes drive the wheels
(left, right); MODEL.md fixes them at nodes n-1 and n-2 with tables of bias 0.5.
"""

from __future__ import annotations

import dataclasses
import json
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
      tables: uint8[n] packed truth tables; bit j of tables[i] is node i's output for
        input index j = x1 + 2*x2 + 4*x3 (k = 3, so 8 bits fit one byte).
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
        if k > 3 or k < 1:
            raise ValueError(f"inputs has k = {k} columns; allowed: 1 <= k <= 3 (tables pack into one byte)")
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
        if outputs.shape != (2,) or outputs.min() < 0 or outputs.max() >= n:
            raise ValueError(f"outputs must be two node indices in [0, {n - 1}], got {outputs.tolist()}")
        if k < 3:  # pad to k = 3 with repeated inputs whose bits the table ignores
            tables = np.tile(tables, (1, 2 ** (3 - k)))
            inputs = np.concatenate([inputs, np.repeat(inputs[:, :1], 3 - k, axis=1)], axis=1)
        return cls(
            inputs=jnp.asarray(inputs, jnp.int32),
            tables=jnp.asarray(pack_tables(tables.astype(bool)), jnp.uint8),
            outputs=jnp.asarray(outputs, jnp.int32),
        )


def pack_tables(tables: np.ndarray) -> np.ndarray:
    """bool[..., 8] -> uint8[...]: bit j of the result is tables[..., j]."""
    tables = np.asarray(tables).astype(np.uint8)
    return (tables << np.arange(tables.shape[-1], dtype=np.uint8)).sum(-1).astype(np.uint8)


def unpack_tables(packed: np.ndarray, k: int = K_INPUTS) -> np.ndarray:
    """uint8[...] -> bool[..., 2**k], the inverse of `pack_tables`."""
    packed = np.asarray(packed)
    return ((packed[..., None] >> np.arange(2**k, dtype=np.uint8)) & 1).astype(bool)


def check_generation_args(n: int, bias: float, k: int = K_INPUTS) -> None:
    """Raise ValueError for arguments `random_network` cannot honour."""
    if not isinstance(n, (int, np.integer)) or n < 4:
        raise ValueError(f"n = {n!r}: the network size must be an integer >= 4")
    if k != K_INPUTS:
        raise ValueError(f"k = {k}: only k = 3 inputs per node is supported")
    if k > n - 1:
        raise ValueError(f"k = {k} is larger than n - 1 = {n - 1}: inputs are distinct and exclude the node itself")
    if isinstance(bias, (int, float, np.floating)) and not (0.0 <= float(bias) <= 1.0):
        raise ValueError(f"bias = {bias}: the bias must lie in [0, 1]")


def _distinct_inputs(key: jax.Array, n: int) -> jax.Array:
    """int32[n, 3]: for each node i, 3 distinct nodes drawn uniformly from the other n-1.

    Draws r1 in [0, m), r2 in [0, m-1), r3 in [0, m-2) with m = n-1 and shifts each past
    the values already taken (a bijection onto the remaining values), then skips node i.
    """
    m = n - 1
    k1, k2, k3 = jax.random.split(key, 3)
    r1 = jax.random.randint(k1, (n,), 0, m)
    r2 = jax.random.randint(k2, (n,), 0, m - 1)
    r2 = r2 + (r2 >= r1)
    r3 = jax.random.randint(k3, (n,), 0, m - 2)
    lo, hi = jnp.minimum(r1, r2), jnp.maximum(r1, r2)
    r3 = r3 + (r3 >= lo)
    r3 = r3 + (r3 >= hi)
    r = jnp.stack([r1, r2, r3], axis=1)
    node = jnp.arange(n)[:, None]
    return (r + (r >= node)).astype(jnp.int32)


def random_network(key: jax.Array, n: int, bias, k: int = K_INPUTS, output_bias: float = 0.5) -> BooleanNetwork:
    """A random Boolean network as in the paper (MODEL.md, "Boolean network").

    Args:
      key: PRNG key.
      n: number of nodes (static).
      bias: probability that a truth-table entry is 1; a float or a traced scalar.
      k: inputs per node (3).
      output_bias: bias of the two output nodes' tables (0.5).
    Returns:
      BooleanNetwork with outputs (n-1 left, n-2 right).
    """
    check_generation_args(n, bias, k)
    k_in, k_tab, k_out = jax.random.split(key, 3)
    inputs = _distinct_inputs(k_in, n)
    bits = jax.random.uniform(k_tab, (n, 2**k)) < bias
    out_bits = jax.random.uniform(k_out, (2, 2**k)) < output_bias
    bits = bits.at[n - 2 :].set(out_bits)
    tables = (bits.astype(jnp.uint8) << jnp.arange(2**k, dtype=jnp.uint8)).sum(-1).astype(jnp.uint8)
    return BooleanNetwork(inputs=inputs, tables=tables, outputs=jnp.array([n - 1, n - 2], jnp.int32))


def update_plain(net: BooleanNetwork, x: jax.Array) -> jax.Array:
    """One synchronous update, the obvious way. x: uint8[n] node values (0/1) -> uint8[n]."""
    idx = x[net.inputs[:, 0]] + 2 * x[net.inputs[:, 1]] + 4 * x[net.inputs[:, 2]]
    return (net.tables >> idx.astype(jnp.uint8)) & jnp.uint8(1)


@custom_vmap
def _update(inputs_t, tables, x):
    v = x[inputs_t]  # [3, n]
    idx = v[0] + 2 * v[1] + 4 * v[2]
    return (tables >> idx) & jnp.uint8(1)


@_update.def_vmap
def _update_batched(axis_size, in_batched, inputs_t, tables, x):
    """Under vmap: one flat gather over the whole batch (node values of all robots laid
    end to end, input indices offset by robot), in the planar [3, n] index layout. XLA's
    CPU backend runs this ~1.7x faster than the batched gather vmap would emit, and the
    planar layout another ~1.5x faster than [n, 3] (no stride-3 de-interleave).
    Integer-exact, so it agrees bit for bit with `update_plain` (tests/test_network.py)."""
    inputs_t, tables, x = (a if b else jnp.broadcast_to(a, (axis_size,) + a.shape)
                           for a, b in zip((inputs_t, tables, x), in_batched))
    n = x.shape[-1]
    offset = (jnp.arange(axis_size, dtype=jnp.int32) * n)[:, None, None]
    v = x.reshape(-1).at[inputs_t.astype(jnp.int32) + offset].get(mode="promise_in_bounds")  # [B, 3, n]
    idx = v[:, 0] + 2 * v[:, 1] + 4 * v[:, 2]
    return (tables >> idx) & jnp.uint8(1), True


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
    return _update(planar_inputs(net) if inputs_t is None else inputs_t, net.tables, x)


# ----------------------------------------------------------------------------- I/O
def save_network(net: BooleanNetwork, path: str | Path) -> None:
    """Write a network as .npz (inputs, unpacked tables, outputs) or .json."""
    path = Path(path)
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
    """Read a network written by `save_network` (.npz or .json)."""
    path = Path(path)
    if path.suffix == ".json":
        data = json.loads(path.read_text())
    else:
        with np.load(path) as f:
            data = {k: f[k] for k in f.files}
    return BooleanNetwork.from_arrays(np.asarray(data["inputs"]), np.asarray(data["tables"]), np.asarray(data["outputs"]))


def to_bnet(net: BooleanNetwork, names: list[str] | None = None) -> str:
    """The network in BoolNet's `.bnet` text format (also read by pyboolnet and CANA).

    Each node's function is written in disjunctive normal form over its inputs, one
    minterm per truth-table entry that is 1 (constants as 0 / 1).
    """
    inputs = np.asarray(net.inputs)
    tables = net.truth_tables()
    n, k = inputs.shape
    names = names or [f"x{i}" for i in range(n)]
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
