"""Kill runs at random moments and check that resuming gives the uninterrupted numbers.

  python scripts/fault_injection.py --runs 20              # SIGKILL at random moments
  python scripts/fault_injection.py --runs 10 --corrupt    # also corrupt the newest checkpoint
  python scripts/fault_injection.py --runs 8 --config my.toml   # your own experiment

Each run of a small config (2 biases x 2 encodings x 2 replicas, n = 30, 16 trials of
60 ticks, a checkpoint after every epoch; or the `--config` given, whose `run.chunk_epochs`
sets how many checkpoints there are to be killed in) is killed with SIGKILL at a random
moment: a third of them while a checkpoint is being written (when orbax's temporary
directory appears), the others after a random delay up to the uninterrupted run's own
time (during compile, mid-run, or during the final writes). Then `bnjax resume` is called until the run finishes (a run killed before it
wrote its metadata is started again; at most 4 tries), and every array of history.npz
and final.npz is compared with an uninterrupted run. With --corrupt, the newest checkpoint's files are
overwritten with garbage before resuming: resume must fall back to the one before.
Prints one line per run and "k of N identical".
"""

from __future__ import annotations

import argparse
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CONFIG = """
[experiment]
name = "faults"
preset = "paper"
seed = 9
replicas = 2
[network]
n = 30
bias = [0.21, 0.79]
[sensing]
encoding = ["direct", "dual"]
[protocol]
trials = 16
ticks = 60
[run]
chunk_epochs = 1
"""


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "bnjax.cli", *args, "--no-progress"], capture_output=True,
                          text=True, **kw)


def arrays(run: Path) -> dict:
    out = {}
    for name in ("history.npz", "final.npz"):
        with np.load(run / name) as f:
            out.update({f"{name}:{k}": f[k] for k in f.files})
    return out


def kill_at_random(cfg: Path, run: Path, rng: random.Random, during_checkpoint: bool, trials: int = 16,
                   max_delay: float = 25.0) -> str:
    """SIGKILL `bnjax run CFG --out RUN`: while the checkpoint of a random epoch in
    1..trials-2 is being written (or, 2% a poll, any checkpoint write), or after a uniform
    delay in [0.5, max_delay] s. Returns when it was killed, in words."""
    proc = subprocess.Popen([sys.executable, "-m", "bnjax.cli", "run", str(cfg), "--out", str(run), "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    if during_checkpoint:
        target = rng.randint(1, max(1, trials - 2))
        while proc.poll() is None and time.time() - t0 < 300:
            tmp = list((run / "checkpoints").glob("*tmp*")) if (run / "checkpoints").exists() else []
            if tmp and any(str(target) in p.name for p in tmp) or (tmp and rng.random() < 0.02):
                break
            time.sleep(0.002)
        when = f"during a checkpoint write ({time.time() - t0:.1f} s)"
    else:
        delay = rng.uniform(0.5, max_delay)
        while proc.poll() is None and time.time() - t0 < delay:
            time.sleep(0.01)
        when = f"after {delay:.1f} s"
    if proc.poll() is not None:
        return when + " (it had finished)"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return when


def finished(run: Path) -> bool:
    meta = run / "metadata.json"
    return meta.exists() and '"finished"' in meta.read_text()


def corrupt_newest(run: Path) -> str:
    steps = sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit()) \
        if (run / "checkpoints").exists() else []
    if len(steps) < 2:
        return "fewer than two checkpoints: nothing corrupted"
    for f in (run / "checkpoints" / str(steps[-1])).rglob("*"):
        if f.is_file():
            f.write_bytes(b"\x00garbage")
    return f"checkpoint {steps[-1]} corrupted"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--corrupt", action="store_true", help="corrupt the newest checkpoint before resuming")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", type=Path, help="the experiment to kill and resume (default: the small one above)")
    a = ap.parse_args(argv)
    rng = random.Random(a.seed)
    tmp = Path(tempfile.mkdtemp(prefix="bnjax_faults_"))
    cfg = tmp / "faults.toml"
    cfg.write_text(a.config.read_text() if a.config else CONFIG)
    t0 = time.time()
    r = cli("run", str(cfg), "--out", str(tmp / "reference"))
    if r.returncode:
        print(r.stderr)
        return 1
    elapsed = time.time() - t0  # the uninterrupted run's wall time, compile and writes included
    ref = arrays(tmp / "reference")
    from bnjax import rundir

    trials = int(np.asarray(rundir.load(tmp / "reference")[1]["fitness"]).shape[-1])
    print(f"uninterrupted: {elapsed:.1f} s, {trials} trials")
    same = 0
    for i in range(a.runs):
        run = tmp / f"run{i}"
        what = kill_at_random(cfg, run, rng, during_checkpoint=i % 3 == 0, trials=trials,
                              max_delay=max(2.0, 1.1 * elapsed) if a.config else 25.0)
        note = corrupt_newest(run) if a.corrupt else ""
        tries = 0
        while not finished(run):
            tries += 1
            if (run / "metadata.json").exists():
                r = cli("resume", str(run))
            else:  # killed before the run wrote anything but its lock: start it again
                r = cli("run", str(cfg), "--out", str(run))
            if r.returncode or (tries == 4 and not finished(run)):
                print(f"run {i}: killed {what}{'; ' + note if note else ''}; resume failed: {r.stderr.strip()[-300:]}")
                break
        else:
            got = arrays(run)
            ok = got.keys() == ref.keys() and all(np.array_equal(ref[k], got[k]) for k in ref)
            same += ok
            fell_back = "falling back" in r.stdout
            print(f"run {i}: killed {what}{'; ' + note if note else ''}{' (resume fell back)' if fell_back else ''}; "
                  f"{'identical' if ok else 'DIFFERENT'}")
        shutil.rmtree(run, ignore_errors=True)
    print(f"{same} of {a.runs} identical")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0 if same == a.runs else 1


if __name__ == "__main__":
    sys.exit(main())
