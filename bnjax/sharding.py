"""Independent replicas over devices: place a batch, and run a batched function on each
device's rows alone.

Replicas never interact, so each device can run the whole program on its own rows with
no communication. `per_device` makes that explicit with `jax.shard_map`: left to the
SPMD partitioner, the flat gather of `network.update` (node values of the whole batch
laid end to end) made it all-gather every robot's nodes onto every device at every tick,
a per-tick synchronisation that left two host devices barely faster than one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "replica"


def _jax_0_11_partitioner() -> bool:
    """JAX 0.11's Shardy partitioner crashes XLA's compiler (SIGSEGV) on the solver's tick
    (`bnjax.dynamics2d`) under `per_device` with several devices: measured on 0.11.2, while
    0.10.2 and 0.12.1 compile the same program. On 0.11 bnjax therefore lowers with the
    GSPMD partitioner (`jax_use_shardy_partitioner = False`, for the whole process; set
    BNJAX_SHARDY=1 to keep Shardy). Each device runs its own rows with no communication,
    so the partitioner only places that program: the numbers are the same (the whole test
    suite passes under 0.11.2 this way, README "Which JAX"). Returns whether it switched."""
    import os

    if not jax.__version__.startswith("0.11.") or os.environ.get("BNJAX_SHARDY") == "1":
        return False
    jax.config.update("jax_use_shardy_partitioner", False)
    return True


GSPMD_ON_0_11 = _jax_0_11_partitioner()


def mesh() -> Mesh:
    """A 1-D mesh over this process's devices, axis name `AXIS` (under `jax.distributed`
    each process runs its own share of the replicas on its local devices alone; see
    `bnjax.distributed`)."""
    return Mesh(np.array(jax.local_devices()), (AXIS,))


def check_batch(tree, batch: int) -> None:
    """Raise ValueError unless `batch` is an integer >= 1 and every leaf of `tree` has
    `batch` rows (its leading axis), naming the first leaf that does not by its path."""
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"batch = {batch!r}: must be an integer >= 1 (the rows of every leaf)")
    for path, x in jax.tree_util.tree_leaves_with_path(tree):
        shape = np.shape(x)
        if not shape or shape[0] != batch:
            raise ValueError(f"leaf {jax.tree_util.keystr(path) or '(the tree)'} has shape {tuple(shape)}: "
                             f"every leaf must have batch = {batch} rows (leading axis)")


def shard(tree, batch: int):
    """Pad the leading (batch) axis of every leaf to a multiple of the device count, by
    repeating row 0, and shard it over `mesh()`. One device: the tree unchanged.

    Every leaf must have `batch` rows (leading axis), on any device count: a leaf that
    does not is named in a ValueError (one device would otherwise take it silently and
    several devices would fail inside `device_put` with a padded size)."""
    check_batch(tree, batch)
    ndev = jax.local_device_count()
    if ndev == 1:
        return tree
    pad = (-batch) % ndev
    tree = jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]) if pad else x, tree)
    return jax.device_put(tree, NamedSharding(mesh(), PartitionSpec(AXIS)))


def per_device(fn, **jit_kwargs):
    """jit(fn) where fn maps batched pytrees to batched pytrees (every leaf of every
    argument and result has the batch as its leading axis). With several devices each
    runs fn on its own rows of a `shard`-ed batch (`jax.shard_map`), which gives the
    same numbers as one device running the whole batch."""
    if jax.local_device_count() == 1:
        return jax.jit(fn, **jit_kwargs)
    spec = PartitionSpec(AXIS)
    return jax.jit(jax.shard_map(fn, mesh=mesh(), in_specs=spec, out_specs=spec, check_vma=False), **jit_kwargs)
