"""Long runs in chunks, with progress, checkpoints and resume (what `bnjax run` does).

The epoch scan runs `chunk_epochs` epochs per jitted call for each network size; between
chunks the host updates the progress bar and writes a checkpoint of everything a resumed
run needs (lives: couplings, best couplings, best fitness, node values, poses,
velocities, commands, keys, epoch counter; and the history so far). Resuming restores
it exactly, so a killed run finishes bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from bnjax import adaptation
from bnjax import config as cfg
from bnjax.checkpoint import Checkpoints
from bnjax.grid import ENCODINGS, make_batch
from bnjax.sharding import per_device, shard

HISTORY_FIELDS = ("fitness", "accepted", "q", "best_fitness")


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _versions() -> dict:
    import matplotlib
    import optax
    import orbax.checkpoint
    import scipy

    import bnjax

    return {"bnjax": bnjax.__version__, "jax": jax.__version__, "numpy": np.__version__,
            "optax": optax.__version__, "orbax-checkpoint": orbax.checkpoint.__version__,
            "scipy": scipy.__version__, "matplotlib": matplotlib.__version__, "python": platform.python_version()}


class Run:
    """One experiment in a run directory.

    Layout of `out`: config.toml, metadata.json, checkpoints/, and when finished (or on
    `write_results`): results.csv, history.npz, final.npz.
    """

    def __init__(self, exp: cfg.Experiment, out: str | Path, arena=None):
        self.exp = exp
        self.out = Path(out)
        self.arena = arena
        self.protocol = exp.protocol
        self.groups = {}
        for n in exp.grid.sizes:
            rows, params, life = make_batch(exp.grid, n, exp.protocol, arena)
            b = len(rows["bias"])
            e = exp.protocol.trials
            hist = {"fitness": np.full((b, e), np.nan, np.float32), "accepted": np.zeros((b, e), bool),
                    "q": np.full((b, e), -1, np.int32), "best_fitness": np.full((b, e), np.nan, np.float32)}
            self.groups[n] = {"rows": rows, "params": shard(params, b), "life": shard(life, b), "history": hist,
                              "batch": b}
        self.epoch = 0
        self._live = {}

    def _live_fn(self, epochs: int):
        """The jitted chunk of `epochs` epochs, each device on its own replicas."""
        if epochs not in self._live:
            protocol = self.protocol

            def chunk(params, life):
                return jax.vmap(lambda p, lf: adaptation.live(p, lf, protocol, epochs))(params, life)

            self._live[epochs] = per_device(chunk, donate_argnums=(1,))
        return self._live[epochs]

    # ----------------------------------------------------------------- state
    def _tree(self):
        """Everything a resumed run needs, unpadded (so any device count can resume it)."""
        def unpadded(g):
            return jax.tree.map(lambda x, b=g["batch"]: x[:b], g["life"])

        return {"epoch": np.int64(self.epoch),
                "groups": {f"n{n}": {"life": unpadded(g), "history": g["history"]} for n, g in self.groups.items()}}

    def _load_tree(self, tree):
        self.epoch = int(tree["epoch"])
        for n, g in self.groups.items():
            t = tree["groups"][f"n{n}"]
            g["life"] = shard(jax.tree.map(jnp.asarray, t["life"]), g["batch"])
            g["history"] = {k: np.asarray(v) for k, v in t["history"].items()}

    @classmethod
    def create(cls, exp: cfg.Experiment, out: str | Path) -> Run:
        """A new run directory (refuses one that already holds a run)."""
        out = Path(out)
        if (out / "metadata.json").exists():
            raise FileExistsError(f"{out} already holds a run; use `bnjax resume {out}` or another --out")
        out.mkdir(parents=True, exist_ok=True)
        _write_atomic(out / "config.toml", cfg.dumps(exp))
        meta = {"name": exp.name, "preset": exp.preset, "fingerprint": exp.fingerprint(), "versions": _versions(),
                "device": str(jax.devices()[0].device_kind), "platform": jax.default_backend(),
                "device_count": jax.device_count(), "machine": platform.platform(), "cpu_count": os.cpu_count(),
                "start_time": _now(), "end_time": None, "robot_steps_total": exp.robot_steps,
                "robot_steps_done": 0, "elapsed_s": 0.0, "status": "running"}
        _write_atomic(out / "metadata.json", json.dumps(meta, indent=2))
        return cls(exp, out)

    @classmethod
    def open(cls, out: str | Path) -> Run:
        """Reopen a run directory at its latest checkpoint (refusing a changed config)."""
        out = Path(out)
        if not (out / "config.toml").exists():
            raise FileNotFoundError(f"{out} is not a bnjax run directory (no config.toml)")
        exp = cfg.load(out / "config.toml")
        meta = json.loads((out / "metadata.json").read_text())
        if meta["fingerprint"] != exp.fingerprint():
            raise ValueError(f"{out}: the checkpoint was written by a different config (fingerprint "
                             f"{meta['fingerprint']} != {exp.fingerprint()}); refusing to resume")
        run = cls(exp, out)
        ck = Checkpoints(out / "checkpoints")
        step = ck.latest()
        if step is not None:
            run._load_tree(ck.restore(step, run._tree()))
        ck.close()
        return run

    def metadata(self) -> dict:
        return json.loads((self.out / "metadata.json").read_text())

    # ----------------------------------------------------------------- running
    def execute(self, progress: bool = True, stop_after: int | None = None) -> None:
        """Run the remaining epochs chunk by chunk, checkpointing after each chunk.

        stop_after: stop (with a checkpoint) once this many epochs are done (for tests).
        """
        e_total = self.protocol.trials
        chunk = self.exp.chunk_epochs
        ck = Checkpoints(self.out / "checkpoints")
        meta = self.metadata()
        steps_per_epoch = sum(g["batch"] for g in self.groups.values()) * self.protocol.ticks
        bar = tqdm(total=e_total, initial=self.epoch, unit="epoch", disable=not progress, dynamic_ncols=True,
                   desc=self.exp.name)
        t_start = time.perf_counter()
        elapsed0 = meta.get("elapsed_s", 0.0)
        while self.epoch < e_total and (stop_after is None or self.epoch < stop_after):
            e = min(chunk, e_total - self.epoch)
            t0 = time.perf_counter()
            for g in self.groups.values():
                life, h = self._live_fn(e)(g["params"], g["life"])
                g["life"] = life
                b = g["batch"]
                for k in HISTORY_FIELDS:
                    g["history"][k][:, self.epoch:self.epoch + e] = np.asarray(getattr(h, k))[:b]
            self.epoch += e
            dt = time.perf_counter() - t0
            ck.save(self.epoch, self._tree())
            meta.update(robot_steps_done=self.epoch * steps_per_epoch,
                        elapsed_s=elapsed0 + time.perf_counter() - t_start, epochs_done=self.epoch)
            _write_atomic(self.out / "metadata.json", json.dumps(meta, indent=2))
            bar.set_postfix_str(f"{e * steps_per_epoch / dt:.3g} robot-steps/s")
            bar.update(e)
        bar.close()
        ck.close()
        if self.epoch >= e_total:
            meta.update(status="finished", end_time=_now())
            _write_atomic(self.out / "metadata.json", json.dumps(meta, indent=2))
        self.write_results()

    # ----------------------------------------------------------------- outputs
    def table(self) -> dict[str, np.ndarray]:
        """Per-replica results over all sizes, in batch order (a column dict)."""
        cols = {k: [] for k in ("n", "bias", "encoding", "replica")}
        hist = {k: [] for k in HISTORY_FIELDS}
        for n, g in self.groups.items():
            r = g["rows"]
            cols["n"].append(np.full(g["batch"], n))
            cols["bias"].append(r["bias"])
            cols["encoding"].append(np.asarray(ENCODINGS)[r["encoding"]])
            cols["replica"].append(r["replica"])
            for k in HISTORY_FIELDS:
                hist[k].append(g["history"][k])
        out = {k: np.concatenate(v) for k, v in cols.items()}
        out.update({k: np.concatenate(v) for k, v in hist.items()})
        return out

    def write_results(self) -> None:
        """results.csv (one row per replica), history.npz and final.npz (couplings, replay states)."""
        t = self.table()
        done = self.epoch
        with open(self.out / "results.csv.tmp", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["n", "bias", "encoding", "replica", "trials_done", "best_fitness", "accepted_count",
                        "first_trial_fitness", "last_trial_fitness", "mean_fitness_last10"])
            for i in range(len(t["n"])):
                fit = t["fitness"][i, :done]
                w.writerow([t["n"][i], t["bias"][i], t["encoding"][i], t["replica"][i], done,
                            f"{t['best_fitness'][i, done - 1]:.6g}" if done else "",
                            int(t["accepted"][i, :done].sum()), f"{fit[0]:.6g}" if done else "",
                            f"{fit[-1]:.6g}" if done else "", f"{fit[-10:].mean():.6g}" if done else ""])
        os.replace(self.out / "results.csv.tmp", self.out / "results.csv")
        np.savez_compressed(self.out / "history.tmp.npz", epochs_done=done, **t)
        os.replace(self.out / "history.tmp.npz", self.out / "history.npz")
        final = {}
        for n, g in self.groups.items():
            life = jax.tree.map(lambda x, b=g["batch"]: np.asarray(x)[:b], g["life"])
            final[f"n{n}_best"] = life.best
            final[f"n{n}_candidate"] = life.candidate
            final[f"n{n}_last_coupling"] = life.last_coupling
            for field in ("nodes", "pos", "pos_lo", "heading", "heading_lo", "vel", "wheels", "bits", "primed", "key"):
                final[f"n{n}_last_start_{field}"] = getattr(life.last_start, field)
        np.savez_compressed(self.out / "final.tmp.npz", **final)
        os.replace(self.out / "final.tmp.npz", self.out / "final.npz")
