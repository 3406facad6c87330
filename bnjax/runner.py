"""Long runs in chunks, with progress, checkpoints and resume (what `bnjax run` does).

`Run` drives `grid.GridRun`'s chunk loop (the same loop `grid.run_grid` uses) and, after
each chunk, writes an atomic checkpoint of everything a resumed run needs (every life:
genomes, best fitness, node values, poses, velocities, commands, keys, epoch counter;
and the history so far). Resuming restores it exactly, so a killed run finishes
bit-identical to an uninterrupted one. The directory's format is `bnjax.rundir`'s.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import jax
import numpy as np
from tqdm import tqdm

from bnjax import config as cfg
from bnjax import distributed, rundir
from bnjax.checkpoint import Checkpoints, CheckpointError
from bnjax.grid import GridRun, check_experiment
from bnjax.rundir import RunDirError

#: Refuse a plan whose history and state need more than this fraction of the machine's memory.
MEMORY_FRACTION = 0.8


def physical_memory() -> int:
    """Bytes of physical memory of this machine (0 when unknown)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 0


def planned_memory(exp: cfg.Experiment) -> int:
    """Bytes the host history and the device state of a whole experiment take (an
    estimate, before anything is allocated): per replica, the history (13 bytes a trial)
    kept twice (run and checkpoint copies), and per robot about 12 bytes a node (node
    values, planar inputs, tables and the genomes and replay states the life keeps); an
    arena of M robots holds M of those, and its measures (8 bytes a trial, twice)."""
    r = len(exp.replica_indices())
    total = 0
    for c in exp.cells():
        m = c["robot.count"]
        total += r * m * (2 * 13 * c["protocol.trials"] + 12 * c["network.n"] * c["network.k"] + 4096)
        total += r * (2 * 8 * c["protocol.trials"] if m > 1 else 0)
    return total


def check_plan(exp: cfg.Experiment) -> None:
    """Refuse, before any compute, a plan that cannot fit in memory (with the numbers)."""
    need, have = planned_memory(exp), physical_memory()
    if have and need > MEMORY_FRACTION * have:
        raise cfg.ConfigError(f"the plan needs about {need / 2**30:.1f} GiB for its histories and robot states "
                              f"({len(exp.cells())} cells x {len(exp.replica_indices())} replicas, up to "
                              f"{exp.trials} trials), more than {MEMORY_FRACTION:.0%} of this machine's "
                              f"{have / 2**30:.1f} GiB; run fewer replicas or trials, or split the grid")


def _primary() -> bool:
    """Whether this process writes the run directory (process 0; the only one without
    `bnjax.distributed`)."""
    return jax.process_index() == 0


def _agree_on(exp: cfg.Experiment, out) -> None:
    """Under `bnjax.distributed`: every process must run the same config on the same
    directory, with the same JAX and XLA CPU flags (a DistributedError on every process
    otherwise, before any compute): each process computes its own replicas, so one with
    other rounding would give numbers that no one-process run gives."""
    distributed.agree("config fingerprint", exp.fingerprint())
    distributed.agree("run directory", str(Path(out).absolute()))
    distributed.agree("JAX version", jax.__version__, hint="install the same JAX for every process")
    if jax.default_backend() == "cpu":
        distributed.agree("XLA CPU flags", repr(rundir.xla_cpu_flags()),
                          hint="give every process the same XLA_FLAGS, BNJAX_CPU_FMA and BNJAX_CPU_YNN")


class Run:
    """One experiment in a run directory. Use `Run.create` or `Run.open`.

    Several processes (`bnjax.distributed`): every process creates or opens the same run
    and calls `execute`; each computes its share of the replicas, all write each
    checkpoint together, and process 0 alone writes metadata and results."""

    def __init__(self, exp: cfg.Experiment, out: str | Path, lock: rundir.Lock | None = None):
        self.exp = exp
        self.out = Path(out)
        self.lock = lock
        self.grid = GridRun(exp)
        self.resumed_from = None
        self.jax_change = None  # [{"from", "to"}, ...] when resumed under another JAX or CPU flags (allowed)

    @property
    def epoch(self) -> int:
        return self.grid.epoch

    @classmethod
    def create(cls, exp: cfg.Experiment, out: str | Path) -> Run:
        """A new run directory: refuses a non-empty directory, locks it, writes config and metadata.

        Under `bnjax.distributed` every process calls this with its own config: they
        must agree on the fingerprint and the directory; process 0 creates, locks and
        writes the directory, the others wait for it (and share its error if it fails)."""
        check_experiment(exp)
        check_plan(exp)
        _agree_on(exp, out)
        if not _primary():  # builds its share first: a refusal found there reaches every process
            try:
                run = cls(exp, Path(out), None)
            except BaseException as e:
                distributed.report_status("create", e)
                raise
            distributed.report_status("create", None)
            return run
        lock, written = None, False
        try:
            out = rundir.prepare_new(out)
            lock = rundir.Lock(out, "run").acquire()
            if any(not rundir.lock_file(p.name) for p in out.iterdir()):
                raise RunDirError(f"{out} was written by another process meanwhile; a run needs a new directory")
            rundir.write_new(out, exp)  # first: a run killed while compiling is resumable
            written = True
            run = cls(exp, out, lock)
        except BaseException as e:
            if written and isinstance(e, cfg.ConfigError):
                # refused while building the batches (a random start pose not found): nothing
                # was computed, so leave no run behind that `run` would refuse to overwrite
                rundir.discard_new(out)
            if lock is not None:
                lock.release()
            distributed.report_status("create", e)
            raise
        try:
            distributed.report_status("create", None)
        except distributed.DistributedError as e:
            if any("ConfigError" in kinds for _, kinds, _ in e.failures):  # a share refused while building
                rundir.discard_new(out)
            lock.release()
            raise
        return run

    @classmethod
    def open(cls, out: str | Path, restart: bool = False, lock: bool = True,
             allow_jax_change: bool = False) -> Run:
        """Reopen a run directory at its latest readable checkpoint.

        Refuses a changed config, metadata without a fingerprint, checkpoints of another
        config, (unless `restart`) a run whose checkpoints are gone, and (unless
        `allow_jax_change`) a run started under another JAX version or other XLA CPU
        flags (`rundir.check_jax`).
        A checkpoint that cannot be read falls back to the previous kept one, with a note.
        """
        out = Path(out)
        lock = lock and _primary()  # under bnjax.distributed process 0 holds the lock for all
        held = rundir.Lock(out, "resume" if lock else "read").acquire() if lock else None
        try:
            exp, meta = rundir.read_experiment(out)
            _agree_on(exp, out)
            change = rundir.check_jax(out, meta, allow_jax_change)
            run = cls(exp, out, held)
            run.jax_change = change
            ck_dir = out / "checkpoints"
            if not ck_dir.exists() or not any(p.name.isdigit() for p in ck_dir.iterdir()):
                if meta.get("epochs_done", 0) > 0 and not restart:
                    raise RunDirError(f"{out}: metadata says {meta.get('epochs_done')} epochs were done but no "
                                      "checkpoint is left (checkpoints/ deleted?); `bnjax resume --restart` "
                                      "starts the run again from epoch 0")
                return run
            ck = Checkpoints(ck_dir)
            try:
                step, tree, skipped = ck.restore_latest(run.grid.state_tree(), exp.fingerprint())
            finally:
                ck.close()
            for s, why in skipped:
                print(f"bnjax: checkpoint {s} of {out} is unreadable ({why}); falling back to an earlier one")
                if step is not None and lock:  # set it aside (kept for inspection) so the step can be written anew
                    aside = out / "checkpoints.unreadable"
                    aside.mkdir(exist_ok=True)
                    os.replace(ck_dir / str(s), aside / f"{s}-{int(time.time())}")
            if step is None:
                raise RunDirError(f"{out}: no readable checkpoint ({'; '.join(f'{s}: {w}' for s, w in skipped)})")
            run.grid.load_state_tree(tree)
            run.resumed_from = step
        except BaseException:
            if held:
                held.release()
            raise
        return run

    def metadata(self) -> dict:
        import json

        return json.loads((self.out / "metadata.json").read_text())

    def execute(self, progress: bool = True, stop_after: int | None = None, on_eta=None,
                pending_stop=None) -> None:
        """Run the remaining epochs chunk by chunk, checkpointing after each chunk.

        stop_after: stop (with a checkpoint) once this many epochs are done (for tests).
        on_eta: called once after the first chunk with (robot-steps planned, seconds left).
        pending_stop: called after every checkpoint; an exception it returns is raised
          there (the CLI's record of signals received, in case one was swallowed).
        """
        g = self.grid
        e_total = g.trials
        primary = _primary()
        ck = Checkpoints(self.out / "checkpoints")
        meta = self.metadata()
        was_finished = meta.get("status") == "finished" and g.epoch >= e_total  # resumed again: keeps its end time
        if meta.get("status") == "finished" and g.epoch < e_total:  # recomputing (--restart, a checkpoint fallback)
            meta.update(status="running", end_time=None)
            if primary:
                rundir.write_meta(self.out, meta)
        bar = tqdm(total=e_total, initial=g.epoch, unit="epoch", disable=not (progress and primary),
                   dynamic_ncols=True, desc=self.exp.name)
        t_start = time.perf_counter()
        if jax.process_count() > 1 or "process_count" in meta:  # the last session's processes and devices
            meta.update(process_count=jax.process_count(), device_count=jax.device_count())
        if self.jax_change:  # allowed, and written down where the numbers are
            meta.setdefault("jax_changes", []).extend({"epoch": g.epoch, **c} for c in self.jax_change)
            self.jax_change = None
        elapsed0 = meta.get("elapsed_s", 0.0)
        # CPU and steal seconds accumulate like elapsed_s, in runs that started with them
        # (`write_new`; a run from before they existed would record only its resumed part).
        cpu0 = meta.get("cpu_s")
        c_start, s_start = time.process_time(), rundir.steal_s()
        steal0 = meta.get("steal_s") if s_start is not None else None
        # from the checkpoint's epoch, not the metadata: a stop that lands after a chunk's
        # checkpoint is written but before its metadata is leaves the metadata a chunk behind
        done_steps = g.robot_steps_at(g.epoch)
        first = True
        try:
            for epoch, steps, dt in g.chunks(stop_after=stop_after):
                tree = self._checkpoint_tree()
                try:
                    ck.save(epoch, tree)
                except OSError as e:
                    raise rundir.disk_error(self.out / "checkpoints" / str(epoch), e) from None
                done_steps += steps
                meta.update(robot_steps_done=int(done_steps), elapsed_s=elapsed0 + time.perf_counter() - t_start,
                            epochs_done=epoch)
                if cpu0 is not None:
                    meta["cpu_s"] = cpu0 + time.process_time() - c_start
                s_now = rundir.steal_s() if steal0 is not None else None
                meta["steal_s"] = None if s_now is None else round(steal0 + s_now - s_start, 2)  # ticks of 0.01 s: no float noise
                if primary:
                    rundir.write_meta(self.out, meta)
                bar.set_postfix_str(f"{steps / max(dt, 1e-9):.3g} robot-steps/s")
                bar.update(epoch - bar.n)
                if first and on_eta is not None and primary:
                    left = self.exp.robot_steps - done_steps
                    on_eta(self.exp.robot_steps, left / max(steps / max(dt, 1e-9), 1.0))
                first = False
                stop = pending_stop() if pending_stop is not None else None
                if stop is not None:
                    raise stop
            if jax.process_count() > 1:  # process 0 writes the results from the whole last checkpoint
                step = ck.latest()
                if step is not None:
                    like = dict(g.state_tree(), fingerprint=np.zeros(len(self.exp.fingerprint()), np.uint8))
                    whole = ck.restore(step, like)
                    if primary:
                        whole.pop("fingerprint")
                        g.gather_state_tree(whole)
        finally:
            bar.close()
            ck.close()
        if primary:
            rundir.write_results(self.out, g)
            if g.epoch >= e_total:
                if not was_finished:
                    meta.update(status="finished", end_time=rundir.now())
                rundir.write_meta(self.out, meta)

    def _checkpoint_tree(self) -> dict:
        """The state tree with the config's fingerprint; with several processes, each
        program's rows as global arrays (`bnjax.distributed.to_global`)."""
        tree = self.grid.state_tree()
        if jax.process_count() > 1:
            tree["programs"] = {f"p{i}": distributed.to_global(tree["programs"][f"p{i}"], b.held)
                                for i, b in enumerate(self.grid.batches)}
        tree["fingerprint"] = np.frombuffer(self.exp.fingerprint().encode(), np.uint8).copy()
        return tree

    def close(self) -> None:
        if self.lock:
            self.lock.release()


__all__ = ["CheckpointError", "Run", "RunDirError", "check_plan", "planned_memory"]
