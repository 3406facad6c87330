"""What the tests that drive `bnjax` as a user would (a subprocess per command) share:
the command, a run directory's arrays, and a run killed with SIGKILL part way."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def bnjax(*args, **kw) -> subprocess.CompletedProcess:
    """`python -m bnjax.cli ARGS` to completion, its stdout and stderr captured as text."""
    return subprocess.run([sys.executable, "-m", "bnjax.cli", *args], capture_output=True, text=True, **kw)


def run_arrays(run: Path, csv: bool = False) -> dict:
    """Every array of a finished run's history.npz and final.npz, keyed "file:name"; with
    `csv`, also results.csv's bytes."""
    out = {}
    for name in ("history.npz", "final.npz"):
        with np.load(run / name) as f:
            out.update({f"{name}:{k}": f[k] for k in f.files})
    if csv:
        out["results.csv"] = (run / "results.csv").read_bytes()
    return out


def checkpoint_steps(run: Path) -> list[int]:
    """The epochs of the checkpoints a run directory holds so far ([] before the first)."""
    if not (run / "checkpoints").exists():
        return []
    return [int(p.name) for p in (run / "checkpoints").glob("[0-9]*") if p.name.isdigit()]


def kill_during(config: Path, run: Path, min_step: int, timeout_s: float = 240) -> list[int]:
    """Start `bnjax run CONFIG --out RUN`, SIGKILL it once a checkpoint of epoch >= min_step
    exists (or after timeout_s), and return the checkpoint epochs seen just before."""
    proc = subprocess.Popen([sys.executable, "-m", "bnjax.cli", "run", str(config), "--out", str(run), "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + timeout_s
    steps = []
    while time.time() < deadline:
        steps = checkpoint_steps(run)
        if steps and max(steps) >= min_step:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return steps


def finished_run(config: dict, out: Path) -> Path:
    """A run of the config dict (`bnjax.config.from_dict`) into `out`, in this process,
    finished: the run directory the commands read."""
    from bnjax import config as cfg
    from bnjax.runner import Run

    run = Run.create(cfg.from_dict(config), out)
    try:
        run.execute(progress=False)
    finally:
        run.close()
    return out


def check_export_script():
    """scripts/check_export.py as a module: `stand_in` (the exported controllers run in lupa
    on bnjax's replay, closed loop in mode adapt) and `check`."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("check_export", Path(__file__).parents[1] / "scripts" / "check_export.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
