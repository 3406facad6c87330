"""Atomic checkpoints of a run with orbax-checkpoint.

Orbax writes each step into a temporary directory and renames it when complete, so a
run killed mid-save leaves the previous checkpoint intact. Keys are stored as raw
uint32 key data (the pytrees of bnjax hold key data, not typed keys). Restores use an
abstract target so the arrays come back with the layout the caller asks for. Each
checkpoint holds the fingerprint of the config that wrote it (a uint8 leaf).

Several processes (`bnjax.distributed`): every process saves the same tree, its rows of
each program as global arrays sharded by process (orbax's multi-process mode: each writes
its own shards, the primary commits). A restore reads the shapes the checkpoint was stored
with and gives every process all rows, so any process count can resume any checkpoint.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from bnjax import distributed
from bnjax.distributed import local_value


def _names(path) -> tuple:
    """A leaf's path as plain names (a dataclass field and the dict key orbax stores it
    under are the same name)."""
    out = []
    for k in path:
        for attr in ("key", "name", "idx"):
            if hasattr(k, attr):
                out.append(str(getattr(k, attr)))
                break
        else:
            out.append(str(k))
    return tuple(out)


class CheckpointError(RuntimeError):
    """A checkpoint belongs to another config."""


class Checkpoints:
    """A directory of numbered checkpoints (the step is the number of epochs done)."""

    def __init__(self, directory: str | Path, keep: int = 2):
        self.directory = Path(directory).absolute()
        options = ocp.CheckpointManagerOptions(max_to_keep=keep, enable_async_checkpointing=False, create=True)
        # one item, StandardSave: its handler named here so item_metadata can read stored shapes
        self._mngr = ocp.CheckpointManager(self.directory, options=options,
                                           item_handlers=ocp.StandardCheckpointHandler())

    def latest(self) -> int | None:
        return self._mngr.latest_step()

    def steps(self) -> list[int]:
        return sorted(self._mngr.all_steps())

    def save(self, step: int, tree) -> None:
        """Write `step` (under `bnjax.distributed`: every process calls this with the same
        tree structure, its rows in global arrays; orbax commits when all are written)."""
        tree = jax.tree.map(lambda x: x if isinstance(x, jax.Array) and not x.is_fully_addressable
                            else np.asarray(x), tree)
        self._mngr.save(step, args=ocp.args.StandardSave(tree), force=True)
        self._mngr.wait_until_finished()

    def stored_shapes(self, step: int):
        """{leaf path: shape} as stored in `step` (None when the metadata cannot be read)."""
        try:
            md = self._mngr.item_metadata(step)
        except Exception:  # noqa: BLE001 - unreadable metadata: the restore itself reports it
            return None
        tree = getattr(md, "tree", md)
        if tree is None:
            return None
        flat = jax.tree_util.tree_flatten_with_path(tree, is_leaf=lambda x: hasattr(x, "shape"))[0]
        return {_names(p): tuple(x.shape) for p, x in flat if hasattr(x, "shape")}

    def restore(self, step: int, like):
        """Restore `step` whole into the structure and dtypes of `like`, with the shapes it
        was stored with (a batch written by several processes holds share padding after its
        rows; the caller takes the rows it needs). Under `bnjax.distributed` every process
        gets every row (`distributed.replicated`)."""
        shapes = self.stored_shapes(step) or {}
        sharding = distributed.replicated()

        def target(path, x):
            shape = shapes.get(_names(path), np.shape(x))
            return jax.ShapeDtypeStruct(shape, np.asarray(x).dtype, sharding=sharding)

        abstract = jax.tree_util.tree_map_with_path(target, like)
        return self._mngr.restore(step, args=ocp.args.StandardRestore(abstract))

    def restore_latest(self, like: dict, fingerprint: str):
        """(step, tree, skipped): the newest checkpoint that can be read, falling back to
        older kept ones; skipped lists (step, reason) of the unreadable ones. Raises
        CheckpointError for a checkpoint written by another config (fingerprint)."""
        like = dict(like, fingerprint=np.zeros(len(fingerprint), np.uint8))
        skipped = []
        for step in reversed(self.steps()):
            try:
                tree = self.restore(step, like)
            except Exception as e:  # noqa: BLE001 - any unreadable checkpoint falls back
                skipped.append((step, f"{type(e).__name__}: {str(e).splitlines()[0][:160] if str(e) else ''}"))
                continue
            got = bytes(local_value(tree.pop("fingerprint")).astype(np.uint8)).decode(errors="replace")
            if got != fingerprint:
                raise CheckpointError(f"checkpoint {step} in {self.directory} was written by another config "
                                      f"(fingerprint {got} != {fingerprint}); refusing to resume from it")
            return step, tree, skipped
        return None, None, skipped

    def close(self):
        self._mngr.close()
