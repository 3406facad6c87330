"""The run directory: the one owner of its format (write, read, lock, replay).

Layout of a run directory:
  .lock            pid, host, time and command of the process using it (exclusive)
  config.toml      the validated experiment, every field written out
  metadata.json    fingerprint, versions, device, times (elapsed, CPU, hypervisor steal),
                   robot-steps, status
  checkpoints/     orbax checkpoints (step = epochs done), each holding its fingerprint
  results.csv      one row per robot: n, bias, encoding, [other swept fields], replica,
                   [robot], trials_done, best_fitness, accepted_count, first/last trial
                   fitness, mean fitness of the last 10 trials, [its arena's robot-robot
                   contacts per trial and mean clearance over the last 10 trials]
  history.npz      per robot: n, bias, encoding, replica, cell, program, trials, the
                   other swept fields, [robot]; fitness, accepted, q, best_fitness
                   [R, trials], [contacts, clearance [R, trials]]; epochs_done (the
                   trials of the longest cell: a row of a cell with fewer trials is NaN
                   after its own, `trials_done`)
  final.npz        per program p: the current and best genomes, and the start state and
                   genome of the last trial and of the best trial (exact replays); with
                   several robots per arena, per arena: the robots' genomes [A, M, ...],
                   and the arena's best trial (highest mean fitness of its robots)
The bracketed columns appear only when some program has several robots per arena
(`robot.count` > 1); one robot per arena writes exactly the files it always did.

`metadata.json` says "finished" only once results.csv, history.npz and final.npz are
written. A killed run has config, metadata and checkpoints: `bnjax resume` continues it,
and `load` reads its history from the latest checkpoint.
"""

from __future__ import annotations

import csv
import datetime as _dt
import errno
import json
import os
import platform
import shlex
import socket
import sys
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np

from bnjax import config as cfg

LOCK = ".lock"
HISTORY_FIELDS = ("fitness", "accepted", "q", "best_fitness")
#: Life fields final.npz keeps per program (genomes are dicts; states are `robot.State`).
FINAL_FIELDS = ("best", "candidate", "last_candidate", "last_start", "top_candidate", "top_start", "top_epoch",
                "top_fitness")


class RunDirError(RuntimeError):
    """A run directory cannot be used as asked (the message says why and what to do)."""


def now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _host() -> str:
    return socket.gethostname()


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write a file by a rename, so a reader never sees it half written; a full disk or
    an unwritable directory raises RunDirError naming the path."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data)
        os.replace(tmp, path)
    except OSError as e:
        raise disk_error(path, e) from None


def disk_error(path: Path, e: OSError) -> RunDirError:
    if e.errno == errno.ENOSPC:
        return RunDirError(f"no space left on the device while writing {path}; free some space and run "
                           f"`bnjax resume {shlex.quote(str(path.parent))}` (the last checkpoint is intact)")
    return RunDirError(f"cannot write {path}: {e.strerror or e}")


# ----------------------------------------------------------------------------- lock
#: How long a lock file that is being written (created, not yet filled) is waited for
#: before it counts as stale (s).
WRITE_WAIT_S = 2.0
#: How long `Lock.acquire` keeps trying while other processes take over a stale lock (s),
#: and the age after which a takeover file left by a stopped process is removed (s).
TAKE_S, TAKEOVER_STALE_S = 30.0, 10.0


def lock_file(name: str) -> bool:
    """Whether a directory entry is the lock's (the lock file or its takeover file):
    the checks for an empty directory ignore them."""
    return name == LOCK or name.startswith(LOCK + ".")


class Lock:
    """An exclusive lock on a run directory for the life of this process.

    The lock file holds pid, host, start time and command. A lock left by a process that
    no longer runs on this host is stale and taken over (with a note on stderr); a lock
    held by a live process, or by another host, raises RunDirError naming the holder.
    """

    def __init__(self, directory: Path, purpose: str):
        self.path = Path(directory) / LOCK
        self.purpose = purpose
        self.held = False

    def acquire(self) -> Lock:
        info = {"pid": os.getpid(), "host": _host(), "since": now(), "purpose": self.purpose,
                "command": " ".join(sys.argv)}
        deadline = time.monotonic() + TAKE_S
        while time.monotonic() < deadline:
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = self._holder() or self._wait_written()
                if holder is None and not self.path.exists():
                    continue  # released meanwhile: take it
                if holder is not None and holder.get("pid") == os.getpid() and holder.get("host") == _host():
                    self.held = True
                    return self
                if holder is not None and not self._stale(holder):
                    elsewhere = (f"; bnjax cannot see from host {_host()} whether it still runs: if it does not (a "
                                 f"job killed on its node), delete {self.path} and try again"
                                 if holder.get("host") != _host() else "")
                    raise RunDirError(
                        f"{self.path.parent} is in use: locked by pid {holder.get('pid')} on host "
                        f"{holder.get('host')} since {holder.get('since')} ({holder.get('purpose')}: "
                        f"{holder.get('command')}); wait for it to finish or stop it{elsewhere}") from None
                self._take_over()
                continue
            except OSError as e:
                if not self.path.parent.is_dir():  # a typo'd path or a file: say so, as the readers do
                    raise RunDirError(f"{self.path.parent} is not a directory") from None
                raise disk_error(self.path, e) from None
            with os.fdopen(fd, "w") as f:
                json.dump(info, f)
            self.held = True
            return self
        raise RunDirError(f"could not lock {self.path.parent} within {TAKE_S:g} s (other processes keep taking it)")

    def _take_over(self) -> None:
        """Remove the lock file if it is (still) stale: its holder is gone, or it stayed
        unreadable for WRITE_WAIT_S. One process at a time judges and removes, under a
        takeover file (`.lock.takeover`, itself stale after TAKEOVER_STALE_S). While the
        stale file exists no process can create a lock, and no other can remove it, so
        two processes that found the same dead holder cannot both take the lock (one
        removing the other's new, live one)."""
        guard = self.path.with_name(LOCK + ".takeover")
        try:
            fd = os.open(guard, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                if time.time() - guard.stat().st_mtime > TAKEOVER_STALE_S:  # its taker stopped midway
                    guard.unlink()
            except FileNotFoundError:
                pass
            time.sleep(0.02)  # another process is taking over: look again after it
            return
        except OSError as e:
            raise disk_error(guard, e) from None
        try:
            os.close(fd)
            holder = self._holder() or self._wait_written()
            if holder is None and not self.path.exists():
                return
            if holder is not None and (holder.get("pid") == os.getpid() or not self._stale(holder)):
                return  # taken meanwhile: acquire looks again
            why = (f"pid {holder.get('pid')} is gone" if holder else
                   f"its lock file stayed unreadable for {WRITE_WAIT_S:g} s: its process stopped while writing it")
            print(f"bnjax: taking over a stale lock on {self.path.parent} ({why})", file=sys.stderr)
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
        finally:
            try:
                guard.unlink()
            except FileNotFoundError:
                pass

    def _holder(self):
        try:
            holder = json.loads(self.path.read_text() or "null")
        except (OSError, ValueError):
            return None  # half-written: being written right now, or by a process killed while writing it
        return holder if isinstance(holder, dict) else None

    def _wait_written(self, seconds: float | None = None):
        """The holder of a lock file that is empty or half-written, once its process has
        written it (it creates the file, then writes it); None if it stays unreadable
        for `seconds` (its process was killed in between: stale)."""
        end = time.monotonic() + (WRITE_WAIT_S if seconds is None else seconds)
        while time.monotonic() < end:
            time.sleep(0.02)
            holder = self._holder()
            if holder is not None or not self.path.exists():
                return holder
        return None

    @staticmethod
    def _stale(holder: dict) -> bool:
        if holder.get("host") != _host():
            return False
        try:
            os.kill(int(holder.get("pid")), 0)
        except ProcessLookupError:
            return True
        except (PermissionError, TypeError, ValueError):
            return False
        return False

    def release(self) -> None:
        if self.held:
            try:
                holder = self._holder()
                if holder and holder.get("pid") == os.getpid():
                    self.path.unlink()
            except OSError:
                pass
            self.held = False

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


# ----------------------------------------------------------------------------- create / open
def check_out(out: str | Path) -> Path:
    """`out` as a Path, refused (RunDirError naming --out) when it or the nearest of its
    existing parents is a file: every command that writes a directory checks this first."""
    out = Path(out)
    for parent in [out, *out.parents]:
        if parent.exists() and not parent.is_dir():
            raise RunDirError(f"--out {out}: {parent} is a file, not a directory")
        if parent.exists():
            break
    return out


def prepare_new(out: str | Path) -> Path:
    """Check that `out` can hold a new run: refuses "", a path under a file, an
    unwritable place, and any non-empty directory (never overwrite a user's files)."""
    if str(out).strip() == "":
        raise RunDirError("--out is empty: give the directory the run should create")
    out = check_out(out)
    if out.exists():
        entries = [p.name for p in out.iterdir() if not lock_file(p.name)]  # a lock alone: Lock decides
        if (out / "metadata.json").exists() or (out / "config.toml").exists():
            raise RunDirError(f"{out} already holds a run; use `bnjax resume {shlex.quote(str(out))}` or another --out")
        if entries:
            raise RunDirError(f"{out} is not empty ({', '.join(sorted(entries)[:5])}"
                              f"{', ...' if len(entries) > 5 else ''}); a run needs a new or empty directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunDirError(f"cannot create {out}: {e.strerror or e}") from None
    if not os.access(out, os.W_OK):
        raise RunDirError(f"cannot write into {out} (permission denied)")
    return out


def xla_cpu_flags(flags: str | None = None) -> str:
    """The XLA flags that decide how the CPU backend rounds: every `--xla_cpu_*` entry of
    `flags` (default: this process's XLA_FLAGS, as bnjax set them on import), in order,
    space-separated; "" where there are none (XLA's defaults, e.g. BNJAX_CPU_FMA=1).
    bnjax's default is "--xla_cpu_max_isa=AVX --xla_cpu_experimental_ynn_fusion_type="
    (README, "Determinism"). Other flags (such as the host device count) are left out:
    they change no number. A run and an analysis record this (`versions.xla_cpu_flags`)
    beside the JAX version, and a resume compares both (`check_jax`)."""
    text = os.environ.get("XLA_FLAGS", "") if flags is None else flags
    return " ".join(f for f in text.split() if f.startswith("--xla_cpu_"))


def versions() -> dict:
    import jax
    import matplotlib
    import optax
    import orbax.checkpoint
    import scipy

    import bnjax

    return {"bnjax": bnjax.__version__, "jax": jax.__version__, "numpy": np.__version__,
            "optax": optax.__version__, "orbax-checkpoint": orbax.checkpoint.__version__,
            "scipy": scipy.__version__, "matplotlib": matplotlib.__version__, "python": platform.python_version(),
            "xla_cpu_flags": xla_cpu_flags()}


def check_jax(out: Path, meta: dict, allow: bool = False) -> list[dict]:
    """Refuse (RunDirError) to resume a run under another JAX version than the one that
    started it (metadata.json `versions.jax`), or, on the CPU, under other XLA CPU flags
    (`versions.xla_cpu_flags`, `xla_cpu_flags`), unless `allow`; then return the changes
    for the metadata's `jax_changes`: {"from", "to"} for the JAX version, {"field":
    "xla_cpu_flags", "from", "to"} for the flags. [] when they agree or the run predates
    the record. A run's numbers are bit for bit those of one XLA and one set of CPU flags:
    JAX 0.12's CPU sin and cos are correctly rounded where earlier versions called glibc's
    (they differ on about 1% of float32 arguments), and without bnjax's FMA cap or with
    YNNPACK's fusions some sums round differently, so a run continued so would not equal an
    uninterrupted one (README, "Which JAX", "Determinism")."""
    import jax

    recorded = meta.get("versions") or {}
    changes, why = [], []
    was = recorded.get("jax")
    if was is not None and was != jax.__version__:
        changes.append({"from": was, "to": jax.__version__})
        why.append(f"was started with JAX {was}; this is JAX {jax.__version__}")
    flags, now = recorded.get("xla_cpu_flags"), xla_cpu_flags()
    if flags is not None and flags != now and meta.get("platform", "cpu") == "cpu" and jax.default_backend() == "cpu":
        changes.append({"field": "xla_cpu_flags", "from": flags, "to": now})
        why.append(f"was started with the XLA CPU flags {flags!r} (versions.xla_cpu_flags); this process has "
                   f"{now!r} (XLA_FLAGS, BNJAX_CPU_FMA, BNJAX_CPU_YNN)")
    if changes and not allow:
        raise RunDirError(f"{out} {'; and it '.join(why)}. Another XLA, or other CPU flags, may round some float "
                          "operations differently, so the rest of the run would not equal an uninterrupted run bit "
                          "for bit. Resume it as it was started, or pass --allow-jax-change to continue anyway "
                          "(metadata.json then records the change and its epoch)")
    return changes


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo ("AMD EPYC", "Intel(R) Xeon(R) Processor", ...),
    else platform.processor(), else "unknown". Speed differs by CPU (README, "Performance"), so
    a run's metadata and the benchmark record it."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def steal_s(path: str = "/proc/stat") -> float | None:
    """Seconds the hypervisor has taken from this machine's virtual CPUs since boot, all
    CPUs together (the `steal` column of /proc/stat's `cpu` line, in clock ticks), or None
    where the machine does not report it. A run records the part that fell within it
    (`metadata.json`, `steal_s`): on a shared virtual machine a slow run can then be told
    from a slow program."""
    try:
        with open(path) as f:
            fields = f.readline().split()
        if fields[0] != "cpu" or len(fields) < 9:
            return None
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def write_new(out: Path, exp: cfg.Experiment) -> dict:
    """config.toml and metadata.json of a new run (status "running")."""
    import jax

    write_atomic(out / "config.toml", cfg.dumps(exp))
    meta = {"name": exp.name, "preset": exp.preset, "fingerprint": exp.fingerprint(), "versions": versions(),
            "device": str(jax.devices()[0].device_kind), "platform": jax.default_backend(),
            "device_count": jax.device_count(), "process_count": jax.process_count(),
            "machine": platform.platform(), "cpu": cpu_model(), "cpu_count": os.cpu_count(),
            "start_time": now(), "end_time": None, "robot_steps_total": exp.robot_steps,
            "robot_steps_done": 0, "elapsed_s": 0.0, "cpu_s": 0.0,
            "steal_s": 0.0 if steal_s() is not None else None, "epochs_done": 0, "status": "running"}
    write_meta(out, meta)
    return meta


def discard_new(out: Path) -> None:
    """Undo `write_new` for a run refused before its first epoch: remove its config.toml
    and metadata.json (the lock, if held, is its holder's to release)."""
    for name in ("metadata.json", "config.toml"):
        (out / name).unlink(missing_ok=True)


def write_meta(out: Path, meta: dict) -> None:
    write_atomic(out / "metadata.json", json.dumps(meta, indent=2))


def read_experiment(out: str | Path) -> tuple[cfg.Experiment, dict]:
    """(experiment, metadata) of a run directory, checking that they belong together."""
    out = Path(out)
    if not out.is_dir():
        raise RunDirError(f"{out} is not a directory")
    if not (out / "config.toml").exists():
        raise RunDirError(f"{out} is not a bnjax run directory (no config.toml)")
    exp = cfg.load(out / "config.toml")
    try:
        meta = json.loads((out / "metadata.json").read_text())
    except FileNotFoundError:
        raise RunDirError(f"{out}: no metadata.json (the run was stopped before it started?)") from None
    except ValueError as e:
        raise RunDirError(f"{out}/metadata.json is not valid JSON ({e})") from None
    if not isinstance(meta, dict) or "fingerprint" not in meta:
        raise RunDirError(f"{out}/metadata.json has no fingerprint; it was not written by bnjax run and cannot "
                          "be checked against config.toml")
    if meta["fingerprint"] != exp.fingerprint():
        raise RunDirError(f"{out}: metadata.json was written by a different config (fingerprint "
                          f"{meta['fingerprint']} != {exp.fingerprint()} of config.toml); refusing to use it")
    return exp, meta


# ----------------------------------------------------------------------------- results
def write_results(out: Path, grid_run) -> None:
    """results.csv, history.npz and final.npz of a `grid.GridRun` at its current epoch."""
    import jax

    exp = grid_run.exp
    t = grid_run.table()
    done = np.minimum(grid_run.epoch, t["trials"])
    extra = [k for k in exp.axes if k not in cfg.KEY_FIELDS]
    several = "robot" in t  # several robots per arena: the robot's index, and its arena's measures
    lines = []
    header = ["n", "bias", "encoding", *extra, "replica", *(["robot"] if several else []), "trials_done",
              "best_fitness", "accepted_count", "first_trial_fitness", "last_trial_fitness", "mean_fitness_last10"]
    if several:
        header += ["contacts_last10", "clearance_last10"]
    for i in range(len(t["n"])):
        d = int(done[i])
        fit = t["fitness"][i, :d]
        line = [t["n"][i], t["bias"][i], t["encoding"][i], *[t[k][i] for k in extra], t["replica"][i],
                *([t["robot"][i]] if several else []), d,
                f"{t['best_fitness'][i, d - 1]:.6g}" if d else "", int(t["accepted"][i, :d].sum()),
                f"{fit[0]:.6g}" if d else "", f"{fit[-1]:.6g}" if d else "",
                f"{fit[-10:].mean():.6g}" if d else ""]
        if several:  # mean robot-robot contacts (pair-ticks) per trial and mean clearance (m), last 10 trials
            c, g = t["contacts"][i, :d][-10:], t["clearance"][i, :d][-10:]
            line += [f"{c.mean():.6g}" if d and c.min() >= 0 else "", f"{g.mean():.6g}" if d and np.isfinite(g).all() else ""]
        lines.append(line)
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\r\n")
    w.writerow(header)
    w.writerows(lines)
    write_atomic(out / "results.csv", buf.getvalue())
    _savez(out / "history.npz", {"epochs_done": np.int64(grid_run.epoch), **t})
    final = {}
    for p, b in enumerate(grid_run.batches):
        life = jax.tree.map(lambda x, n=b.size: np.asarray(x)[:n], b.life)
        for field in FINAL_FIELDS:
            for path, leaf in jax.tree_util.tree_flatten_with_path(getattr(life, field))[0]:
                final[f"p{p}/{field}{jax.tree_util.keystr(path)}"] = leaf
    _savez(out / "final.npz", final)


def _savez(path: Path, arrays: dict) -> None:
    tmp = path.with_name(path.stem + ".tmp.npz")
    try:
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, path)
    except OSError as e:
        raise disk_error(path, e) from None


#: What reading a damaged .npz raises (a truncated archive, a bad CRC, a bad header).
NPZ_DAMAGE = (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error)


def damaged(path: Path, why) -> RunDirError:
    """The error for a run's damaged history.npz or final.npz, with the repair: `bnjax
    resume` writes both again from the last checkpoint (a finished run's too)."""
    return RunDirError(f"{path} is damaged ({why}); `bnjax resume {shlex.quote(str(path.parent))}` writes it again "
                       "from the last checkpoint")


def open_npz(path: Path):
    """np.load of a run's history.npz or final.npz (no pickles), or `damaged`'s error;
    reads of its arrays may raise NPZ_DAMAGE too (the archive is read lazily)."""
    if not path.is_file():
        raise damaged(path, "missing")
    if not zipfile.is_zipfile(path):
        raise damaged(path, "not an .npz archive")
    try:
        return np.load(path, allow_pickle=False)
    except NPZ_DAMAGE as e:
        raise damaged(path, e) from None


def load(out: str | Path) -> tuple[cfg.Experiment, dict, dict]:
    """(experiment, history dict, metadata) of a finished or partial run.

    A run killed before it wrote history.npz is read from its latest checkpoint."""
    out = Path(out)
    exp, meta = read_experiment(out)
    if (out / "history.npz").exists():
        with open_npz(out / "history.npz") as f:
            try:
                return exp, {k: f[k] for k in f.files}, meta
            except NPZ_DAMAGE as e:
                raise damaged(out / "history.npz", e) from None
    from bnjax.runner import Run

    run = Run.open(out, lock=False, allow_jax_change=True)  # reading what is stored, not continuing it
    if run.grid.epoch == 0:
        raise RunDirError(f"{out}: the run has not finished its first chunk yet (no checkpoint); nothing to report")
    t = run.grid.table()
    return exp, {"epochs_done": np.int64(run.grid.epoch), **t}, meta


def trials_done(hist: dict) -> np.ndarray:
    """int64[R]: the trials each history row has done. A run's `epochs_done` counts the
    trials of its longest cell; a row of a cell with fewer trials (`protocol.trials`
    swept) stopped at its own count, and its history columns after it are NaN. Histories
    written before the "trials" column: every row did `epochs_done`."""
    done = np.int64(hist["epochs_done"])
    if "trials" not in hist:
        return np.full(len(hist["n"]), done, np.int64)
    return np.minimum(done, np.asarray(hist["trials"], np.int64))


def check_rows(hist: dict, rows, name: str) -> list[int]:
    """`rows` as distinct ints in the order given (a repeat dropped), after refusing an
    empty list or any row that is not an integer in [0, rows of the history) (a negative
    row would count from the end), named as `name` (the flag that gave it)."""
    total = len(hist["n"])
    rows = list(rows)
    bad = [r for r in rows if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or not 0 <= r < total]
    if bad or not rows:
        raise ValueError(f"{name} {bad[0] if bad else '(none)'!r}: the run has rows 0..{total - 1} (one per replica "
                         "of every cell; see results.csv)")
    return list(dict.fromkeys(int(r) for r in rows))


def cell_mask(hist: dict, n, encoding, bias, extra: dict | None = None) -> np.ndarray:
    """bool[R]: the rows of one grid cell (extra: other swept fields -> value)."""
    m = (hist["n"] == n) & (hist["encoding"] == encoding) & np.isclose(hist["bias"], bias, rtol=0, atol=1e-12)
    for k, v in (extra or {}).items():
        m &= hist[k] == v
    return m


def arena_of_row(cells: list, hist: dict, row: int) -> tuple[int, int, int, int]:
    """(program, arena index within the program, robot index within the arena, robots
    per arena) of a history row (cells: `Experiment.cells()`); one robot per arena:
    (program, the row's index within the program, 0, 1)."""
    p = int(hist["program"][row])
    m = int(cells[int(hist["cell"][row])]["robot.count"])
    k = int(row - np.flatnonzero(hist["program"] == p)[0])
    return p, k // m, k % m, m


def replay_bot(exp: cfg.Experiment, hist: dict, row: int):
    """The `FootBot` a history row's program ran with (`grid.Program.bot`: its wheel
    speed is the program's largest, and under physics "dynamics2d" the solver's drive):
    an exact replay of the row's trials passes it to `robot.rollout` / `swarm.rollout`."""
    from bnjax import grid

    return grid.program_of(exp.programs()[int(hist["program"][row])]).bot


def replay_start(out: str | Path, exp: cfg.Experiment, hist: dict, row: int, which: str = "best"):
    """(params, state, ticks, epoch) to replay one trial of history row `row` exactly:
    `which` = "best" (the trial that scored the replica's best fitness), "last" (the most
    recent trial) or "first" (the life's first trial). params are the trial's own (its
    genome applied, in the run's own arena, fields and mechanism). With several robots
    per arena the row's whole arena is replayed (`swarm.rollout`): params of its M
    robots, its `swarm.SwarmState`, and "best" is the arena's best trial (the highest
    mean trial fitness of its robots)."""
    import jax
    import jax.numpy as jnp

    from bnjax import adaptation, grid

    p = int(hist["program"][row])
    group = [c for c in exp.programs()][p]
    program = grid.program_of(group)
    arena = grid.arena_of(group[0])
    cells = exp.cells()
    cell_id = int(hist["cell"][row])
    replica = int(hist["replica"][row])
    cell = cells[cell_id]
    sub = exp.replace(replicas=[replica])
    _, params, life = grid.make_batch(sub, [cell], [cell_id], program, arena)
    params = jax.tree.map(lambda x: x[0], params)
    life = jax.tree.map(lambda x: x[0], life)
    _, i, _, _ = arena_of_row(cells, hist, row)  # the row's arena within its program
    if program.robots > 1:
        from bnjax import swarm

        apply = swarm.trial_params
    else:
        apply = adaptation.trial_params
    if which == "first":
        return apply(params, life.candidate, program.protocol), life.sim, program.protocol.ticks, 0
    prefix = "top" if which == "best" else "last"
    with open_npz(Path(out) / "final.npz") as f:
        def fill(field, like):
            leaves = jax.tree_util.tree_flatten_with_path(like)[0]
            vals = [jnp.asarray(f[f"p{p}/{field}{jax.tree_util.keystr(path)}"][i]) for path, _ in leaves]
            return jax.tree.unflatten(jax.tree.structure(like), vals)

        try:
            start = fill(f"{prefix}_start", life.sim)
            genome = fill(f"{prefix}_candidate", life.candidate)
            epoch = int(f[f"p{p}/top_epoch"][i]) if which == "best" else int(trials_done(hist)[row]) - 1
        except NPZ_DAMAGE as e:
            raise damaged(Path(out) / "final.npz", e) from None
    return apply(params, genome, program.protocol), start, program.protocol.ticks, epoch
