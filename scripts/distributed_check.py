"""The larger multi-process checks (issue 15), on this machine, with a local coordinator.

  python scripts/distributed_check.py [--config C] [--replicas R] [--timeout S] [--out report.md]

Runs one grid (default: configs/quick.toml, 10 replicas per cell, 40 trials; every
cell of it is n = 100) five ways through `bnjax run` / `bnjax resume`, each process with
one host device, and compares every file a run leaves (results.csv byte for byte, every
array of history.npz and final.npz):

1. one process (the reference);
2. two processes;
3. three processes (and a 2-replica grid on 3 processes: more processes than replicas);
4. two processes, process 1 killed with SIGKILL after the first checkpoint; process 0
   then stops by itself (JAX's runtime notices the missing heartbeat within --timeout
   seconds and ends it) or is killed after a grace period; the run is then resumed by
   three processes;
5. that resume's directory resumed again by one process from a copy of its middle
   checkpoint (a 3-process checkpoint read by one process).

Prints a Markdown report (wall times, how process 0 ended in 4, identical or not); exits 1
when any comparison differs.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
TINY = """
[experiment]
name = "tiny"
preset = "paper"
seed = 2
replicas = 2
[network]
n = 30
bias = 0.21
[sensing]
encoding = "direct"
[protocol]
trials = 4
ticks = 40
[run]
chunk_epochs = 2
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def env() -> dict:
    e = dict(os.environ, BNJAX_CPU_DEVICES="1")
    e.pop("XLA_FLAGS", None)
    return e


def launch(command, target, count, port, timeout, replicas=None, ids=None):
    base = [sys.executable, "-m", "bnjax.cli", command, *target, "--no-progress"]
    if replicas is not None and command == "run":
        base += ["--replicas", str(replicas)]
    if count == 1:
        return [subprocess.Popen(base, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)]
    return [subprocess.Popen(base + ["--processes", str(count), "--process-id", str(i), "--coordinator",
                                     f"127.0.0.1:{port}", "--timeout", str(timeout)], env=env(),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for i in (range(count) if ids is None else ids)]


def finish(procs, what):
    outs = [p.communicate() for p in procs]
    codes = [p.returncode for p in procs]
    if any(codes):
        for i, (o, e) in enumerate(outs):
            print(f"--- {what}, process {i} (exit {codes[i]}):\n{e[-2000:]}", file=sys.stderr)
        raise SystemExit(f"{what}: exit codes {codes}")
    return codes


def files(run: Path) -> dict:
    out = {"results.csv": (run / "results.csv").read_bytes()}
    for name in ("history.npz", "final.npz"):
        with np.load(run / name) as z:
            out.update({f"{name}/{k}": z[k] for k in z.files})
    return out


def same(a: dict, b: dict) -> tuple[bool, str]:
    if a.keys() != b.keys():
        return False, f"different files/arrays: {sorted(set(a) ^ set(b))[:5]}"
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, np.ndarray):
            if x.shape != y.shape or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                return False, f"{k} differs"
        elif x != y:
            return False, f"{k} differs"
    return True, f"{len(a)} arrays/files identical"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(ROOT / "configs" / "quick.toml"))
    ap.add_argument("--replicas", type=int, default=10)
    ap.add_argument("--timeout", type=int, default=15, help="the processes' --timeout (s)")
    ap.add_argument("--out", default=None, help="also write the report here")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bnjax_mp_"))
    lines = ["# Multi-process checks (scripts/distributed_check.py)", "",
             f"Config `{Path(args.config).name}` with `--replicas {args.replicas}`; each process one host device; "
             f"a local coordinator; `--timeout {args.timeout}`. Machine: {os.cpu_count()} cores.", "",
             "| check | processes | wall (s) | result |", "|---|---|---|---|"]
    cfg = [args.config, "--out"]

    t = time.perf_counter()
    finish(launch("run", cfg + [str(tmp / "one")], 1, 0, args.timeout, args.replicas), "1 process")
    lines.append(f"| reference | 1 | {time.perf_counter() - t:.0f} | - |")
    ref = files(tmp / "one")

    for count in (2, 3):
        t = time.perf_counter()
        finish(launch("run", cfg + [str(tmp / f"p{count}")], count, free_port(), args.timeout, args.replicas),
               f"{count} processes")
        ok, why = same(ref, files(tmp / f"p{count}"))
        lines.append(f"| whole run | {count} | {time.perf_counter() - t:.0f} | {'identical' if ok else 'DIFFERENT'}: "
                     f"{why} |")

    # more processes than rows: a 2-row grid on 3 processes (process 2 holds only share padding)
    tiny = tmp / "tiny.toml"
    tiny.write_text(TINY)
    finish(launch("run", [str(tiny), "--out", str(tmp / "tiny1")], 1, 0, args.timeout), "tiny, 1 process")
    t = time.perf_counter()
    finish(launch("run", [str(tiny), "--out", str(tmp / "tiny3")], 3, free_port(), args.timeout), "tiny, 3")
    ok, why = same(files(tmp / "tiny1"), files(tmp / "tiny3"))
    lines.append(f"| a 2-replica grid on more processes than replicas | 3 | {time.perf_counter() - t:.0f} | "
                 f"{'identical' if ok else 'DIFFERENT'} to 1 process: {why} |")

    # 4: SIGKILL process 1 of 2 after the first checkpoint, resume with 3
    run = tmp / "killed"
    t = time.perf_counter()
    procs = launch("run", cfg + [str(run)], 2, free_port(), args.timeout, args.replicas)
    ck = run / "checkpoints"
    while not (ck.exists() and any(p.name.isdigit() for p in ck.iterdir())):
        if any(p.poll() is not None for p in procs):
            raise SystemExit("the 2-process run ended before its first checkpoint")
        time.sleep(0.2)
    first = sorted(int(p.name) for p in ck.iterdir() if p.name.isdigit())
    procs[1].send_signal(signal.SIGKILL)
    t_kill = time.perf_counter()
    grace = 3 * args.timeout + 30
    try:
        procs[0].wait(grace)
        ended = f"ended by itself {time.perf_counter() - t_kill:.0f} s after the kill (exit {procs[0].returncode})"
    except subprocess.TimeoutExpired:
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait()
        ended = f"still running {grace} s after the kill: killed too"
    for p in procs:
        p.communicate()
    steps = sorted(int(p.name) for p in ck.iterdir() if p.name.isdigit())
    meta = json.loads((run / "metadata.json").read_text())
    lines.append(f"| SIGKILL of process 1 after checkpoint {first[-1]} | 2 | {time.perf_counter() - t:.0f} | "
                 f"process 0 {ended}; checkpoints left {steps}, metadata epochs_done {meta['epochs_done']} |")
    t = time.perf_counter()
    finish(launch("resume", [str(run)], 3, free_port(), args.timeout), "resume with 3")
    ok, why = same(ref, files(run))
    lines.append(f"| resume of the killed run | 3 | {time.perf_counter() - t:.0f} | "
                 f"{'identical' if ok else 'DIFFERENT'}: {why} |")

    # 5: a 3-process checkpoint resumed by one process
    steps = sorted(int(p.name) for p in ck.iterdir() if p.name.isdigit())
    again = tmp / "again"
    shutil.copytree(run, again)
    for s in steps[1:]:
        shutil.rmtree(again / "checkpoints" / str(s))
    for name in ("results.csv", "history.npz", "final.npz"):
        (again / name).unlink()
    m = json.loads((again / "metadata.json").read_text())
    m.update(status="running", epochs_done=steps[0])
    (again / "metadata.json").write_text(json.dumps(m))
    t = time.perf_counter()
    finish(launch("resume", [str(again)], 1, 0, args.timeout), "resume with 1")
    ok, why = same(ref, files(again))
    lines.append(f"| checkpoint {steps[0]} of the 3-process resume, resumed by one process | 1 | "
                 f"{time.perf_counter() - t:.0f} | {'identical' if ok else 'DIFFERENT'}: {why} |")
    report = "\n".join(lines) + "\n"
    print(report)
    if args.out:
        Path(args.out).write_text(report)
    shutil.rmtree(tmp, ignore_errors=True)
    rows = lines[lines.index("|---|---|---|---|") + 1:]  # the table's rows, not the header naming the config
    return 1 if any("| DIFFERENT" in row for row in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
