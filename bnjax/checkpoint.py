"""Atomic checkpoints of a run with orbax-checkpoint.

Orbax writes each step into a temporary directory and renames it when complete, so a
run killed mid-save leaves the previous checkpoint intact. Keys are stored as raw
uint32 key data (the pytrees of bnjax hold key data, not typed keys). Restores use an
abstract target so the arrays come back with the layout the caller asks for.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp


class Checkpoints:
    """A directory of numbered checkpoints (the step is the number of epochs done)."""

    def __init__(self, directory: str | Path, keep: int = 2):
        self.directory = Path(directory).absolute()
        options = ocp.CheckpointManagerOptions(max_to_keep=keep, enable_async_checkpointing=False, create=True)
        self._mngr = ocp.CheckpointManager(self.directory, options=options)

    def latest(self) -> int | None:
        return self._mngr.latest_step()

    def save(self, step: int, tree) -> None:
        tree = jax.tree.map(np.asarray, tree)
        self._mngr.save(step, args=ocp.args.StandardSave(tree), force=True)
        self._mngr.wait_until_finished()

    def restore(self, step: int, like):
        """Restore `step` into the structure, shapes and dtypes of `like`."""
        abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype), like)
        return self._mngr.restore(step, args=ocp.args.StandardRestore(abstract))

    def close(self):
        self._mngr.close()
