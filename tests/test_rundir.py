"""Run-directory safety as a careless user meets it: locks, foreign directories, stale or
corrupted checkpoints, partial reports, signals, bad environment values."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bnjax import config as cfg
from bnjax import rundir

from cli_helpers import bnjax, kill_during, run_arrays

CONFIG = """
[experiment]
name = "safety"
preset = "paper"
seed = 2
replicas = 2

[network]
n = 30
bias = {bias}

[protocol]
trials = {trials}
ticks = 40

[run]
chunk_epochs = 1
"""


def _config(tmp_path, bias="0.5", trials=6, name="c.toml"):
    p = tmp_path / name
    p.write_text(CONFIG.format(bias=bias, trials=trials))
    return p


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A finished single-bias run (reports must work for any grid the config allows)."""
    tmp = tmp_path_factory.mktemp("done")
    r = bnjax("run", str(_config(tmp)), "--out", str(tmp / "run"), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "planned 480 robot-steps; about" in r.stderr and "min left" in r.stderr  # 2 x 6 x 40, and the ETA
    return tmp / "run"


def test_report_single_bias_run(done, tmp_path):
    r = bnjax("report", str(done), "--out", str(tmp_path / "rep"), "--no-gif")
    assert r.returncode == 0, r.stderr
    stats = (tmp_path / "rep" / "stats.csv").read_text().splitlines()
    assert len(stats) == 2 and stats[1].split(",")[:3] == ["30", "direct", "0.5"]
    assert (tmp_path / "rep" / "wilcoxon.csv").exists()


def test_run_refuses_foreign_and_used_directories(done, tmp_path):
    c = _config(tmp_path)
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    r = bnjax("run", str(c), "--out", str(foreign))
    assert r.returncode == 2 and "is not empty (thesis.tex)" in r.stderr
    assert (foreign / "thesis.tex").read_text() == "precious" and len(list(foreign.iterdir())) == 1
    stale = tmp_path / "stale"
    (stale / "checkpoints").mkdir(parents=True)
    r = bnjax("run", str(c), "--out", str(stale))
    assert r.returncode == 2 and "not empty (checkpoints)" in r.stderr
    r = bnjax("run", str(c), "--out", str(done))
    assert r.returncode == 2 and "already holds a run; use `bnjax resume" in r.stderr
    r = bnjax("run", str(c), "--out", "")
    assert r.returncode == 2 and "--out is empty" in r.stderr
    f = tmp_path / "afile"
    f.write_text("x")
    r = bnjax("run", str(c), "--out", str(f / "sub"))
    assert r.returncode == 2 and "is a file, not a directory" in r.stderr


def test_suggested_commands_quote_their_paths(tmp_path):
    """A path with a space is quoted in the command a message suggests, so it can be
    pasted into a shell as it is."""
    spaced = tmp_path / "my runs" / "run 1"
    spaced.mkdir(parents=True)
    (spaced / "config.toml").write_text("")
    with pytest.raises(rundir.RunDirError, match=rf"already holds a run; use `bnjax resume '{spaced}'` or another"):
        rundir.prepare_new(spaced)


def test_lock_refuses_a_second_process_and_stale_locks_are_taken_over(done, tmp_path):
    run = tmp_path / "locked"
    shutil.copytree(done, run)
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (run / rundir.LOCK).write_text(json.dumps({"pid": holder.pid, "host": rundir._host(), "since": "t0",
                                                   "purpose": "run", "command": "bnjax run x"}))
        r = bnjax("report", str(run), "--no-gif")
        assert r.returncode == 2 and f"locked by pid {holder.pid} on host {rundir._host()}" in r.stderr
        r = bnjax("resume", str(run))
        assert r.returncode == 2 and "is in use" in r.stderr
    finally:
        holder.kill()
        holder.wait()
    r = bnjax("report", str(run), "--no-gif")  # the holder is gone: a stale lock
    assert r.returncode == 0 and "taking over a stale lock" in r.stderr
    assert not (run / rundir.LOCK).exists()
    # a lock of another host (a cluster node sharing the file system) is never judged stale
    # from here; the refusal says what to do when its job is gone
    (run / rundir.LOCK).write_text(json.dumps({"pid": 4242, "host": "node-17", "since": "t0", "purpose": "run",
                                               "command": "bnjax run x"}))
    with pytest.raises(rundir.RunDirError) as e:
        rundir.Lock(run, "resume").acquire()
    assert str(e.value) == (f"{run} is in use: locked by pid 4242 on host node-17 since t0 (run: bnjax run x); wait "
                            f"for it to finish or stop it; bnjax cannot see from host {rundir._host()} whether it "
                            f"still runs: if it does not (a job killed on its node), delete {run / rundir.LOCK} and "
                            "try again")
    assert (run / rundir.LOCK).exists()


def test_a_lock_file_being_written_is_waited_for_and_one_left_empty_is_stale(tmp_path, monkeypatch, capsys):
    """A process creates its lock file, then writes it: a second process that finds it
    still empty waits for the holder's record (and refuses, naming the holder) instead of
    taking it over as stale, which let two runs race into one directory. A lock file that
    stays empty (its process stopped between the two steps) is taken over after the wait."""
    import threading

    lock = tmp_path / rundir.LOCK
    lock.write_text("")
    holder = {"pid": os.getppid(), "host": rundir._host(), "since": "now", "purpose": "run", "command": "bnjax run"}
    writer = threading.Timer(0.3, lambda: lock.write_text(json.dumps(holder)))
    writer.start()
    try:
        with pytest.raises(rundir.RunDirError, match=rf"is in use: locked by pid {os.getppid()} on host"):
            rundir.Lock(tmp_path, "resume").acquire()
    finally:
        writer.join()
    lock.write_text("")
    monkeypatch.setattr(rundir, "WRITE_WAIT_S", 0.2)
    t0 = time.monotonic()
    taken = rundir.Lock(tmp_path, "resume").acquire()
    assert 0.2 <= time.monotonic() - t0 < 1.9 and taken.held  # the patched wait, not the default 2 s
    assert json.loads(lock.read_text())["pid"] == os.getpid()
    assert "its lock file stayed unreadable for 0.2 s" in capsys.readouterr().err
    taken.release()
    assert not lock.exists()


RACE = """
import json, sys, time
from pathlib import Path
from bnjax import rundir
root, me = Path(sys.argv[1]), sys.argv[2]
(root / f"ready-{me}").write_text("")
while not (root / "go").exists():
    time.sleep(0.01)
t0 = float((root / "go").read_text())
won = []
for i in range(int(sys.argv[3])):
    t = t0 + 0.3 * i
    while time.time() < t:
        pass
    try:
        lock = rundir.Lock(root / f"d{i}", "race").acquire()
    except rundir.RunDirError:
        won.append(False)
        continue
    while time.time() < t + 0.2:  # held through the slot: a late rival still finds it taken
        time.sleep(0.005)
    won.append(True)
    lock.release()
print(json.dumps(won))
"""


@pytest.mark.parametrize("stale", [False, True])
def test_two_processes_taking_a_lock_at_the_same_instant_never_both_hold_it(tmp_path, stale):
    """Two processes try each of 15 locks at the same wall-clock instant (set once both
    have imported bnjax): fresh directories, or directories whose lock a dead process
    left. Exactly one holds each, and no takeover file is left. In stress runs of this
    race both held it in 32 of 40 fresh races before the wait for a lock file being
    written, and in 11 of 30 stale ones before takeovers were serialised."""
    import subprocess

    count = 15
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    record = json.dumps({"pid": dead.pid, "host": rundir._host(), "since": "then", "purpose": "run",
                         "command": "bnjax run (killed)"})
    for i in range(count):
        (tmp_path / f"d{i}").mkdir()
        if stale:
            (tmp_path / f"d{i}" / rundir.LOCK).write_text(record)
    procs = [subprocess.Popen([sys.executable, "-c", RACE, str(tmp_path), str(me), str(count)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for me in range(2)]
    deadline = time.monotonic() + 120
    while not all((tmp_path / f"ready-{me}").exists() for me in range(2)):
        assert time.monotonic() < deadline and all(p.poll() is None for p in procs), "a racer did not start"
        time.sleep(0.05)
    (tmp_path / "go.tmp").write_text(repr(time.time() + 0.5))
    os.replace(tmp_path / "go.tmp", tmp_path / "go")  # whole, never read half-written
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    a, b = (json.loads(o.strip().splitlines()[-1]) for o, _ in outs)
    assert [x + y for x, y in zip(a, b)] == [1] * count, (a, b)
    assert all(not any((tmp_path / f"d{i}").iterdir()) for i in range(count))  # released, no takeover file left


def test_metadata_names_the_cpu(tmp_path):
    # speed differs by CPU model (README, "Performance"), so a run records which one ran it
    cpuinfo = Path("/proc/cpuinfo")
    names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines()
             if line.startswith("model name")] if cpuinfo.exists() else []
    out = tmp_path / "new"
    out.mkdir()
    meta = rundir.write_new(out, cfg.load(_config(tmp_path)))
    assert meta["cpu"] == rundir.cpu_model() and meta["cpu"] != ""
    if names:
        assert meta["cpu"] == names[0]
    assert json.loads((out / "metadata.json").read_text())["cpu"] == meta["cpu"]


def test_metadata_records_the_xla_cpu_flags_and_a_resume_compares_them(tmp_path, monkeypatch):
    # the flags that decide the CPU's rounding (README, "Determinism"), and no other
    flags = "--xla_force_host_platform_device_count=3 --xla_cpu_max_isa=AVX --xla_dump_to=/tmp/x"
    assert rundir.xla_cpu_flags(flags) == "--xla_cpu_max_isa=AVX"
    assert rundir.xla_cpu_flags("--xla_force_host_platform_device_count=2") == ""
    out = tmp_path / "new"
    out.mkdir()
    meta = rundir.write_new(out, cfg.load(_config(tmp_path)))
    now = os.environ["XLA_FLAGS"]
    assert meta["versions"]["xla_cpu_flags"] == rundir.xla_cpu_flags(now) == rundir.xla_cpu_flags()
    assert rundir.check_jax(out, meta) == []
    ynn_on = {**meta, "versions": {**meta["versions"], "xla_cpu_flags": "--xla_cpu_max_isa=AVX"}}
    with pytest.raises(rundir.RunDirError, match="was started with the XLA CPU flags '--xla_cpu_max_isa=AVX' "
                                                 r"\(versions.xla_cpu_flags\); this process has"):
        rundir.check_jax(out, ynn_on)
    assert rundir.check_jax(out, ynn_on, allow=True) == [
        {"field": "xla_cpu_flags", "from": "--xla_cpu_max_isa=AVX", "to": rundir.xla_cpu_flags()}]
    # both changed: one error naming both, two records
    both = {**ynn_on, "versions": {**ynn_on["versions"], "jax": "0.0.1"}}
    with pytest.raises(rundir.RunDirError, match=r"started with JAX 0\.0\.1; .*; and it was started with the XLA"):
        rundir.check_jax(out, both)
    assert [c.get("field") for c in rundir.check_jax(out, both, allow=True)] == [None, "xla_cpu_flags"]
    # CPU flags do not touch a run that started on a GPU; a run from before the record passes
    assert rundir.check_jax(out, {**ynn_on, "platform": "gpu"}) == []
    older = {**meta, "versions": {k: v for k, v in meta["versions"].items() if k != "xla_cpu_flags"}}
    assert rundir.check_jax(out, older) == []
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX")  # what BNJAX_CPU_YNN=1 would have set
    with pytest.raises(rundir.RunDirError, match=r"this process has '--xla_cpu_max_isa=AVX'"):
        rundir.check_jax(out, meta)


def test_steal_is_read_from_the_stat_line(tmp_path):
    # the 8th number of /proc/stat's cpu line, in clock ticks, over all CPUs
    stat = tmp_path / "stat"
    stat.write_text("cpu  3288271 0 108381 562699 3748 0 1610 270988 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n")
    assert rundir.steal_s(str(stat)) == 270988 / os.sysconf("SC_CLK_TCK")
    stat.write_text("cpu  1 2 3 4 5 6 7\n")  # a kernel without the column
    assert rundir.steal_s(str(stat)) is None
    assert rundir.steal_s(str(tmp_path / "absent")) is None


def test_metadata_times_cpu_and_steal(done):
    # a finished run's CPU seconds (every thread of the process) and the hypervisor's
    # steal within it, bounded by what the machine's CPUs could have given in its time
    meta = json.loads((done / "metadata.json").read_text())
    budget = meta["elapsed_s"] * meta["cpu_count"]
    assert 0.0 < meta["cpu_s"] <= budget + 1.0
    if rundir.steal_s() is None:
        assert meta["steal_s"] is None
    else:
        assert 0.0 <= meta["steal_s"] <= budget + 1.0


def test_two_runs_into_one_directory_cannot_both_win(tmp_path):
    c = _config(tmp_path, trials=30)
    out = tmp_path / "race"
    procs = [subprocess.Popen([sys.executable, "-m", "bnjax.cli", "run", str(c), "--out", str(out), "--no-progress"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    res = [(p.wait(), p.stderr.read()) for p in procs]
    codes = sorted(code for code, _ in res)
    assert codes == [0, 2], res
    loser = next(err for code, err in res if code == 2)
    assert "in use" in loser or "already holds a run" in loser or "not empty" in loser
    exp = cfg.load(out / "config.toml")
    assert json.loads((out / "metadata.json").read_text())["fingerprint"] == exp.fingerprint()


def test_corrupted_checkpoint_falls_back_and_killed_run_reports(done, tmp_path):
    c = _config(tmp_path, trials=12)
    full = tmp_path / "full"
    assert bnjax("run", str(c), "--out", str(full), "--no-progress").returncode == 0
    run = tmp_path / "killed"
    steps = kill_during(c, run, 4)
    assert max(steps) < 12
    # a killed run has no history.npz: report reads its latest checkpoint
    r = bnjax("report", str(run), "--out", str(tmp_path / "partial"), "--no-gif")
    assert r.returncode == 0, r.stderr
    assert "running" in (tmp_path / "partial" / "stats.md").read_text()
    # corrupt the newest checkpoint: resume falls back to the one before, and says so
    newest = max(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit())
    for f in (run / "checkpoints" / str(newest)).rglob("*"):
        if f.is_file():
            f.write_bytes(b"garbage")
    r = bnjax("resume", str(run), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert f"checkpoint {newest} of {run} is unreadable" in r.stdout and "falling back" in r.stdout
    a, b = run_arrays(full), run_arrays(run)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_resume_without_checkpoints_or_fingerprint(done, tmp_path):
    run = tmp_path / "nockpt"
    shutil.copytree(done, run)
    shutil.rmtree(run / "checkpoints")
    r = bnjax("resume", str(run))
    assert r.returncode == 2 and "no checkpoint is left" in r.stderr and "--restart" in r.stderr
    meta = json.loads((run / "metadata.json").read_text())
    meta.pop("fingerprint")
    (run / "metadata.json").write_text(json.dumps(meta))
    r = bnjax("resume", str(run))
    assert r.returncode == 2 and "metadata.json has no fingerprint" in r.stderr


def test_what_is_not_a_run_or_has_nothing_yet_is_named(done, tmp_path):
    """A file, a directory without config.toml, and a run killed before its first chunk
    (no history.npz, no checkpoint) are each refused by name."""
    (tmp_path / "file").write_text("x")
    with pytest.raises(rundir.RunDirError, match=r"/file is not a directory$"):
        rundir.read_experiment(tmp_path / "file")
    (tmp_path / "empty").mkdir()
    with pytest.raises(rundir.RunDirError, match=r"/empty is not a bnjax run directory \(no config.toml\)$"):
        rundir.load(tmp_path / "empty")
    early = tmp_path / "early"
    shutil.copytree(done, early, ignore=shutil.ignore_patterns("checkpoints", "history.npz"))
    meta = json.loads((early / "metadata.json").read_text())
    (early / "metadata.json").write_text(json.dumps({**meta, "status": "running", "epochs_done": 0}))
    with pytest.raises(rundir.RunDirError, match=r"has not finished its first chunk yet \(no checkpoint\); "
                                                 r"nothing to report"):
        rundir.load(early)
    # the commands lock first: a missing path or a file is named the same way there
    for path in (tmp_path / "file", tmp_path / "missing"):
        with pytest.raises(rundir.RunDirError, match=rf"^{path} is not a directory$"):
            rundir.Lock(path, "report").acquire()
    r = bnjax("report", str(tmp_path / "missing"))
    assert r.returncode == 2 and r.stderr.strip().endswith(f"{tmp_path / 'missing'} is not a directory"), r.stderr


def test_every_command_names_an_out_that_is_a_file_before_any_work(done, tmp_path, monkeypatch):
    """report, export and analyse refuse an --out that is (or lies under) a file, naming
    it as `run` does, instead of failing half-way with an OSError; a write that fails in
    export (here: permission denied) is named with its path."""
    import errno

    from bnjax import export
    from bnjax.analyse import analyse_run
    from bnjax.report import report

    f = tmp_path / "afile"
    f.write_text("x")
    for out in (f, f / "sub"):
        message = rf"^--out {out}: {f} is a file, not a directory$"
        with pytest.raises(rundir.RunDirError, match=message):
            report(done, out)
        with pytest.raises(rundir.RunDirError, match=message):
            export.export_run(done, [0], out)
        with pytest.raises(rundir.RunDirError, match=message):
            analyse_run(done, out, trials=26)  # enough samples: the --out check is reached
    assert f.read_text() == "x"
    r = bnjax("export", str(done), "--replica", "0", "--out", str(f))
    assert r.returncode == 2 and r.stderr.strip() == f"bnjax export: error: --out {f}: {f} is a file, not a directory"

    def denied(path, params):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(export, "save_robot", denied)
    with pytest.raises(rundir.RunDirError, match=rf"^cannot write {tmp_path}/e/row0/robot.npz: Permission denied$"):
        export.export_run(done, [0], tmp_path / "e")


def flip_member(path, name) -> bytes:
    """The bytes of the .npz at `path` with the last 16 data bytes of member `name`
    inverted (its CRC no longer matches)."""
    import zipfile

    b = bytearray(Path(path).read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(name)
    local = info.header_offset
    start = local + 30 + int.from_bytes(b[local + 26:local + 28], "little") + int.from_bytes(b[local + 28:local + 30],
                                                                                             "little")
    end = start + info.compress_size
    b[end - 16:end] = bytes(x ^ 0xFF for x in b[end - 16:end])
    return bytes(b)


def test_a_damaged_history_or_final_is_named_and_resume_repairs_it(done, tmp_path):
    """history.npz that is not an archive, or final.npz with bytes flipped inside a
    member: the readers (report, export, analyse) name the file and the repair instead of
    numpy's pickle advice or a zlib error, and `resume` of the finished run writes both
    again from its last checkpoint, equal to what they were."""
    from bnjax.runner import Run

    run = tmp_path / "damaged"
    shutil.copytree(done, run)
    (run / "history.npz").write_text("garbage")
    with pytest.raises(rundir.RunDirError, match=rf"^{run}/history.npz is damaged \(not an .npz archive\); "
                                                 rf"`bnjax resume {run}` writes it again from the last checkpoint$"):
        rundir.load(run)
    b = flip_member(run / "final.npz", "p0/top_start.nodes.npy")  # read by replay_start(..., "best")
    (run / "final.npz").write_bytes(b)
    r = Run.open(run)
    try:
        r.execute(progress=False)
    finally:
        r.close()
    exp, hist, _ = rundir.load(run)
    (run / "final.npz").write_bytes(b)
    with pytest.raises(rundir.RunDirError, match=rf"^{run}/final.npz is damaged \(.*\); `bnjax resume {run}` "):
        rundir.replay_start(run, exp, hist, 0, "best")
    r = Run.open(run)
    try:
        r.execute(progress=False)
    finally:
        r.close()
    a, b = run_arrays(done), run_arrays(run)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_a_finished_run_computed_again_is_running_until_it_finishes_again(done, tmp_path):
    """`resume --restart` of a finished run whose checkpoints are gone computes it again:
    meanwhile its metadata says running (so export and analyse refuse it), and when it is
    done it is finished with a new end time and the same numbers."""
    from bnjax.runner import Run

    run = tmp_path / "again"
    shutil.copytree(done, run)
    shutil.rmtree(run / "checkpoints")
    before = json.loads((run / "metadata.json").read_text())
    r = Run.open(run, restart=True)
    try:
        r.execute(progress=False, stop_after=1)
    finally:
        r.close()
    meta = json.loads((run / "metadata.json").read_text())
    assert (meta["status"], meta["end_time"], meta["epochs_done"]) == ("running", None, 1)
    r = Run.open(run)
    try:
        r.execute(progress=False)
    finally:
        r.close()
    meta = json.loads((run / "metadata.json").read_text())
    assert meta["status"] == "finished" and meta["end_time"] not in (None, before["end_time"])
    a, b = run_arrays(done, csv=True), run_arrays(run, csv=True)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_checkpoint_of_another_config_is_refused(done, tmp_path):
    other = tmp_path / "other"
    assert bnjax("run", str(_config(tmp_path, bias="0.21", name="o.toml")), "--out", str(other),
                 "--no-progress").returncode == 0
    run = tmp_path / "mixed"
    shutil.copytree(done, run)
    shutil.rmtree(run / "checkpoints")
    shutil.copytree(other / "checkpoints", run / "checkpoints")
    r = bnjax("resume", str(run))
    assert r.returncode == 2 and "written by another config" in r.stderr


@pytest.mark.parametrize("sig,code,word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_signals_stop_cleanly_and_resume_finishes(tmp_path, sig, code, word):
    """SIGTERM and Ctrl-C: a one-line message with the epoch and the resume command, exit
    143 / 130, the lock released, the directory resumable to the end."""
    c = _config(tmp_path, trials=40)
    run = tmp_path / "sig"
    # Ctrl-C armed in the child: a shell without job control starts background jobs
    # (`pytest ... &`) with SIGINT ignored, the child inherits that, and the CLI then
    # (rightly) leaves Ctrl-C ignored, so the run would finish with exit 0. The child
    # re-arms it itself (a preexec_fn would fork this multithreaded JAX process).
    arm = ("import signal, sys, runpy; signal.signal(signal.SIGINT, signal.default_int_handler); "
           "sys.argv = ['bnjax'] + sys.argv[1:]; runpy.run_module('bnjax.cli', run_name='__main__')")
    proc = subprocess.Popen([sys.executable, "-c", arm, "run", str(c), "--out", str(run), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while time.time() < deadline and not (run / "checkpoints" / "2").exists():
        time.sleep(0.05)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert f"{word} at epoch" in err and f"bnjax resume {run}" in err
    assert not (run / rundir.LOCK).exists()
    assert json.loads((run / "metadata.json").read_text())["status"] == "running"
    if sig == signal.SIGTERM:
        before = json.loads((run / "metadata.json").read_text())
        assert bnjax("resume", str(run), "--no-progress").returncode == 0
        after = json.loads((run / "metadata.json").read_text())
        assert after["status"] == "finished"
        # the resumed session's times add to the first session's
        for k in ("elapsed_s", "cpu_s"):
            assert after[k] > before[k] > 0.0
        assert 0 < before["robot_steps_done"] < after["robot_steps_done"] == after["robot_steps_total"]


def test_bad_environment_and_plans_that_cannot_fit(tmp_path):
    c = _config(tmp_path)
    r = bnjax("run", str(c), "--out", str(tmp_path / "x"), env=dict(os.environ, BNJAX_CPU_DEVICES="lots"))
    assert r.returncode == 2 and "BNJAX_CPU_DEVICES = 'lots': must be an integer in [1, 1024]" in r.stderr
    # the CPU switches are 0 or 1: 'yes' was read as 0 (off) without a word
    r = bnjax("run", str(c), "--out", str(tmp_path / "x"), env=dict(os.environ, BNJAX_CPU_YNN="yes"))
    assert r.returncode == 2 and "bnjax run: error: BNJAX_CPU_YNN = 'yes': must be 0 or 1 (unset: 0)" in r.stderr
    assert not (tmp_path / "x").exists()
    lib = subprocess.run([sys.executable, "-c", "import bnjax, os; print(os.environ['XLA_FLAGS'])"], text=True,
                         capture_output=True, env=dict(os.environ, BNJAX_CPU_FMA="true", XLA_FLAGS=""))
    assert lib.returncode == 0 and "UserWarning: BNJAX_CPU_FMA = 'true': must be 0 or 1 (unset: 0); read as 0" \
        in lib.stderr
    assert lib.stdout.split() == ["--xla_cpu_max_isa=AVX", "--xla_cpu_experimental_ynn_fusion_type="]  # as 0
    huge = tmp_path / "huge.toml"
    huge.write_text(CONFIG.format(bias="0.5", trials=1_000_000).replace("replicas = 2", "replicas = 100000"))
    t = time.time()
    r = bnjax("run", str(huge), "--out", str(tmp_path / "h"))
    assert r.returncode == 2 and "GiB" in r.stderr and "more than 80%" in r.stderr
    assert time.time() - t < 60 and not (tmp_path / "h").exists()


def test_results_are_written_before_finished(done):
    meta = json.loads((done / "metadata.json").read_text())
    assert meta["status"] == "finished"
    for name in ("results.csv", "history.npz", "final.npz"):
        assert (done / name).stat().st_mtime <= Path(done / "metadata.json").stat().st_mtime


def test_full_disk_names_the_path(tmp_path, monkeypatch):
    import errno

    def full(self, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_text", full)
    with pytest.raises(rundir.RunDirError, match=rf"no space left on the device while writing {tmp_path}/metadata.json"):
        rundir.write_atomic(tmp_path / "metadata.json", "{}")
    assert not (tmp_path / "metadata.json").exists()


def test_a_swallowed_signal_still_stops_at_the_next_checkpoint(tmp_path):
    """The CLI records every SIGINT/SIGTERM; if library code caught the exception the
    handler raised, the runner raises it after the next checkpoint (here the record says
    a signal came before epoch 1 ended): the run stops at epoch 1 of 6, resumable."""
    from bnjax.runner import Run

    exp = cfg.load(_config(tmp_path))
    run = Run.create(exp, tmp_path / "r")
    try:
        with pytest.raises(KeyboardInterrupt):
            run.execute(progress=False, pending_stop=lambda: KeyboardInterrupt())
    finally:
        run.close()
    meta = json.loads((tmp_path / "r" / "metadata.json").read_text())
    assert meta["epochs_done"] == 1 and meta["status"] == "running"
    run = Run.open(tmp_path / "r")
    try:
        assert run.epoch == 1
    finally:
        run.close()


def test_a_stop_between_checkpoint_and_metadata_still_counts_every_robot_step(tmp_path):
    """A signal that lands after a chunk's checkpoint is written but before its metadata
    is (seen in CI: a SIGTERM resume counted 3120 of 3200 robot-steps) leaves the metadata
    a chunk behind the checkpoint. The resume counts from the checkpoint's epoch, so the
    finished run's robot_steps_done is still the plan's. Emulated here: stopped at epoch 2
    of 6, the metadata then set back to epoch 1's."""
    from bnjax.runner import Run

    exp = cfg.load(_config(tmp_path))
    run = Run.create(exp, tmp_path / "r")
    try:
        run.execute(progress=False, stop_after=2)
    finally:
        run.close()
    meta_path = tmp_path / "r" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    assert meta["robot_steps_done"] == 2 * 80 and meta["epochs_done"] == 2  # 2 cells x 40 ticks an epoch
    meta.update(robot_steps_done=80, epochs_done=1)
    meta_path.write_text(json.dumps(meta))
    run = Run.open(tmp_path / "r")
    try:
        assert run.epoch == 2 and run.grid.robot_steps_at(2) == 160 and run.grid.robot_steps_at(99) == 480
        run.execute(progress=False)
    finally:
        run.close()
    meta = json.loads(meta_path.read_text())
    assert meta["status"] == "finished" and meta["robot_steps_done"] == meta["robot_steps_total"] == 480


@pytest.mark.parametrize("names, kept", [
    (("ConfigError", "ValueError", "Exception", "BaseException", "object"), False),
    (("MyConfigError", "ConfigError", "ValueError", "Exception", "BaseException", "object"), False),
    (("XlaRuntimeError", "RuntimeError", "Exception", "BaseException", "object"), True),
    (("unknown",), True),
])
def test_a_peer_failure_discards_the_new_run_only_when_it_was_a_refusal(tmp_path, monkeypatch, names, kept):
    """Process 0 has written the directory and built its share when it hears that another
    process failed. A refusal (a ConfigError, or a subclass by its bases' names) means no
    run was possible: the directory is emptied, so the same command can be given again.
    Any other failure (a crash, memory, a foreign status) leaves the run as a killed one
    is left: config and metadata at epoch 0, unlocked, and `resume` takes it up."""
    from bnjax import distributed
    from bnjax.runner import Run

    def peer_failed(what, error, timeout_s=None):
        if error is None:
            raise distributed.DistributedError(f"process 1 could not {what} the run: {names[0]}: boom",
                                               ((1, names, "boom"),))

    monkeypatch.setattr(distributed, "report_status", peer_failed)
    exp = cfg.load(_config(tmp_path))
    with pytest.raises(distributed.DistributedError, match=f"process 1 could not create the run: {names[0]}: boom"):
        Run.create(exp, tmp_path / "r")
    assert (tmp_path / "r" / "config.toml").exists() is kept
    assert (tmp_path / "r" / "metadata.json").exists() is kept
    monkeypatch.undo()
    if kept:
        run = Run.open(tmp_path / "r")  # the lock was released: a resume can take it
        try:
            assert run.epoch == 0
        finally:
            run.close()
    else:
        run = Run.create(exp, tmp_path / "r")  # the same command again
        run.close()


@pytest.mark.parametrize("physics, speed", [("rule", 0.1), ("dynamics2d", 0.3)])
def test_replays_use_the_runs_wheel_speed(tmp_path, physics, speed):
    """A run whose robots drive faster than the foot-bot's 0.05 m/s (robot.wheel_speed
    may be up to 0.3): report's replays refused it ("wheel_speed ... must be in [0.0,
    0.05]") and import-log's rollout too, because they ran with the default robot. They
    now use the program's (`rundir.replay_bot`): the report's replayed trials score what
    the run stored, and an export records the speed and rolls out with it."""
    from bnjax import export, report
    from bnjax.runner import Run

    c = tmp_path / "fast.toml"
    c.write_text(f'[experiment]\npreset = "paper"\nreplicas = 2\n[network]\nn = 30\n[protocol]\ntrials = 2\n'
                 f'ticks = 60\n[robot]\nwheel_speed = {speed}\nphysics = "{physics}"\n')
    run = Run.create(cfg.load(c), tmp_path / "run")
    try:
        run.execute(progress=False)
    finally:
        run.close()
    exp, hist, _ = rundir.load(tmp_path / "run")
    assert rundir.replay_bot(exp, hist, 0).wheel_speed == speed
    for row in (0, 1):
        f, _, ep, _ = report._replay(tmp_path / "run", exp, hist, row, "best")
        assert np.float32(f) == np.float32(hist["fitness"][row, ep])
    assert any(p.name.startswith("trajectories") for p in report.report(tmp_path / "run", gif=False))
    d = export.export_run(tmp_path / "run", [0], tmp_path / "x")[0]
    assert json.loads((d / export.EXPORT_INFO).read_text())["bot_wheel_speed"] == speed
    with np.load(d / export.ROBOT_FILE) as f:  # load_robot's list of what save_robot writes
        assert sorted(f.files) == sorted(export.ROBOT_KEYS)
    rec, _ = export.comparison_rollout(d, 30)
    assert np.isfinite(np.asarray(rec.fitness)).all()
