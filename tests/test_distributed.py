"""Several processes (bnjax.distributed): shares, the start-up handshake, and a 2-process
run through the CLI giving the one-process numbers bit for bit. The larger checks (3
processes, SIGKILL of one process, a resume with another process count) are in
scripts/distributed_check.py."""

import json
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bnjax import config as cfg_mod
from bnjax import distributed
from bnjax.distributed import DistributedError, Share, check_args, rendezvous
from bnjax.grid import share_rows

CONFIG = """
[experiment]
name = "mp-test"
preset = "paper"
seed = {seed}
replicas = 3

[network]
n = [30, 40]
bias = [0.21, 0.79]

[sensing]
encoding = ["direct", "dual"]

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


@given(st.integers(1, 400), st.integers(1, 16))
def test_shares_cover_the_batch_in_order_with_padding_last(total, count):
    shares = [Share(count, i, total) for i in range(count)]
    assert [s.per for s in shares] == [-(-total // count)] * count
    real = np.concatenate([np.arange(s.start, s.stop) for s in shares])
    np.testing.assert_array_equal(real, np.arange(total))  # every row once, in order
    laid = np.concatenate([share_rows(s) for s in shares])  # the processes' rows end to end
    assert len(laid) == count * shares[0].per
    np.testing.assert_array_equal(laid[:total], np.arange(total))  # padding only at positions >= total
    assert all(0 <= r < total for r in laid)


@pytest.mark.parametrize("args, words", [
    ((0, None, None), "processes = 0"),
    ((2, None, "127.0.0.1:1234"), "needs a process id in [0, 1]"),
    ((2, 2, "127.0.0.1:1234"), "process id = 2: must be in [0, 1]"),
    ((3, 0, None), "needs a coordinator address"),
    ((2, 0, "localhost"), "must be host:port"),
    ((2, 0, "localhost:99999"), "must be host:port"),
    ((None, 1, None), "without a process count"),
])
def test_bad_process_arguments_are_named(args, words):
    with pytest.raises(DistributedError) as e:
        check_args(*args)
    assert words in str(e.value)


@pytest.mark.parametrize("timeout", [0, -3, 86_401, 2.5, True, "60"])
def test_a_timeout_that_is_not_whole_seconds_in_range_is_named(timeout):
    with pytest.raises(DistributedError) as e:
        distributed.initialize(2, 0, "127.0.0.1:1234", timeout_s=timeout)
    assert str(e.value) == f"timeout = {timeout!r}: must be a whole number of seconds in [1, 86400]"


def test_the_cli_refuses_a_bad_timeout_before_anything(tmp_path):
    cfg = tmp_path / "mp.toml"
    cfg.write_text(CONFIG.format(seed=5))
    r = subprocess.run([sys.executable, "-m", "bnjax.cli", "run", str(cfg), "--out", str(tmp_path / "run"),
                        "--timeout", "0"], env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "bnjax run: error: timeout = 0: must be a whole number of seconds in [1, 86400]" in r.stderr
    assert not (tmp_path / "run").exists()


SLOW_PEER = """
import os, sys, time
from bnjax import distributed
pid, port = int(sys.argv[1]), sys.argv[2]
distributed.initialize(2, pid, f"127.0.0.1:{port}", timeout_s=3)
if pid == 1:
    time.sleep(30)  # a peer still building its share
t0 = time.monotonic()
try:
    distributed.agree("config fingerprint", "x")
except distributed.DistributedError as e:
    print(f"{time.monotonic() - t0:.2f}|{e}", flush=True)
    os._exit(3)  # no shutdown barrier with the sleeping peer
os._exit(0)
"""


def test_the_waits_after_the_start_use_the_given_timeout():
    """`initialize`'s timeout governs the later waits for the other processes too (here
    3 s, not the default 60): process 0 stops 3 s after it reaches the agreement that
    process 1, still asleep, has not."""
    port = str(free_port())
    procs = [subprocess.Popen([sys.executable, "-c", SLOW_PEER, str(i), port], env=_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in (0, 1)]
    try:
        out, err = procs[0].communicate(timeout=120)
    finally:
        procs[1].kill()
        procs[1].communicate()
    assert procs[0].returncode == 3, err[-3000:]
    waited, message = out.strip().split("|", 1)
    assert message == ("process 1 of 2 did not report its config fingerprint within 3 s (not started, stopped, "
                       "or given another process count)")
    assert 2.5 <= float(waited) < 10


def test_one_process_needs_nothing():
    assert distributed.initialize() == (1, 0)
    assert distributed.share(7) == Share(1, 0, 7)


def _meetings(port, count, ids, timeout=5.0, counts=None):
    """rendezvous of the given process ids (repeats allowed) in threads, started 50 ms
    apart; [(id, None or the error text)] in the order they ended."""
    out = []

    def one(pid, n):
        try:
            rendezvous(f"127.0.0.1:{port}", n, pid, timeout)
            out.append((pid, None))
        except DistributedError as e:
            out.append((pid, str(e)))

    threads = [threading.Thread(target=one, args=(pid, (counts or {}).get(pid, count))) for pid in ids]
    for t in threads:
        t.start()
        time.sleep(0.05)
    for t in threads:
        t.join(30)
    return out


def _meet(port, count, ids, timeout=5.0, counts=None):
    """`_meetings` of distinct ids as {id: None or the error text}."""
    return dict(_meetings(port, count, ids, timeout, counts))


def test_rendezvous_meets_everyone():
    assert _meet(free_port(), 3, [0, 1, 2]) == {0: None, 1: None, 2: None}


def test_rendezvous_names_a_missing_process_within_the_timeout():
    t0 = time.monotonic()
    out = _meet(free_port(), 3, [0, 2], timeout=1.5)
    assert time.monotonic() - t0 < 10
    assert "process 1 of 3 did not reach the coordinator" in out[0]
    assert "process 1 of 3 did not reach" in out[2]  # the one that came hears why


def test_rendezvous_refuses_disagreeing_process_counts():
    out = _meet(free_port(), 2, [0, 1], counts={1: 3})
    assert "process 1 was started with 3 processes, process 0 with 2" in out[0]
    assert "started with 3 processes" in out[1]


def test_rendezvous_refuses_a_duplicated_process_id():
    """Two processes started with id 1 (of 3): both, and process 0, stop naming the id,
    within the timeout, instead of process 2's absence showing up later."""
    t0 = time.monotonic()
    out = _meetings(free_port(), 3, [0, 1, 1])
    assert time.monotonic() - t0 < 10
    assert sorted(pid for pid, _ in out) == [0, 1, 1]
    for pid, err in out:
        assert err is not None and "two processes were started with process id 1" in err, (pid, err)


def test_a_failed_status_carries_the_error_class_and_its_bases():
    """What `report_status` publishes for a failure: the class names, most derived first
    (so a subclass of ConfigError still reads as one), and the message; a value that is
    not this format (another bnjax version) comes back as it was, type unknown."""
    from bnjax.config import ConfigError

    class Narrower(ConfigError):
        pass

    sent = json.dumps([[c.__name__ for c in Narrower.__mro__], "arena.start: outside"])
    names, message = distributed._status(sent)
    assert names[:3] == ("Narrower", "ConfigError", "ValueError") and message == "arena.start: outside"
    assert distributed._status("ConfigError: old text") == (("unknown",), "ConfigError: old text")
    assert distributed._status("[1]") == (("unknown",), "[1]")


def test_rendezvous_names_a_busy_port_and_another_service_on_it():
    """Process 0 cannot serve a port another program listens on; process 1, answered by a
    service that is not bnjax's, says so instead of waiting or starting JAX against it."""
    with socket.create_server(("", 0)) as busy:
        port = busy.getsockname()[1]
        with pytest.raises(DistributedError, match=rf"process 0 of 2: cannot serve the coordinator port {port} "
                                                   r"\(.*\); choose a free port"):
            rendezvous(f"127.0.0.1:{port}", 2, 0, 2.0)

        def answer():
            busy.settimeout(10)  # never blocks the worker's exit if rendezvous fails first
            conn, _ = busy.accept()
            with conn:
                conn.makefile("rb").readline()
                conn.sendall(b"HTTP/1.1 400 Bad Request\n")

        t = threading.Thread(target=answer, daemon=True)
        t.start()
        with pytest.raises(DistributedError, match=r"process 1 of 2: unexpected answer 'HTTP/1.1 400 Bad Request' "
                                                   rf"from 127.0.0.1:{port} \(another service on that port\?\)"):
            rendezvous(f"127.0.0.1:{port}", 2, 1, 5.0)
        t.join(10)


def test_rendezvous_without_a_coordinator_is_an_error_not_a_hang():
    t0 = time.monotonic()
    out = _meet(free_port(), 2, [1], timeout=1.0)
    assert time.monotonic() - t0 < 10
    assert "could not reach the coordinator" in out[1] and "within 1.0 s" in out[1]


# ------------------------------------------------------------------ the CLI, 2 processes
def _env():
    env = dict(os.environ, BNJAX_CPU_DEVICES="1")
    env.pop("XLA_FLAGS", None)
    return env


def _launch(cfg, out, count, port, ids=None, env=None):
    return [subprocess.Popen([sys.executable, "-m", "bnjax.cli", "run", str(cfg), "--out", str(out), "--no-progress",
                              "--processes", str(count), "--process-id", str(i), "--coordinator",
                              f"127.0.0.1:{port}", "--timeout", "60"], env={**_env(), **(env or {})},
                             stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True) for i in (range(count) if ids is None else ids)]


def _wait(procs, timeout=600):
    outs = [p.communicate(timeout=timeout) for p in procs]
    return [p.returncode for p in procs], [o[1] for o in outs]


def _files(run):
    out = {"results.csv": (run / "results.csv").read_bytes()}
    for name in ("history.npz", "final.npz"):
        with np.load(run / name) as z:
            out.update({f"{name}/{k}": z[k] for k in z.files})
    return out


def _one_and_two_processes_agree(tmp_path, text: str) -> dict:
    """Run the config `text` as one process and as two: every file and array the same
    (nan equal to nan); returns the one-process files."""
    cfg = tmp_path / "mp.toml"
    cfg.write_text(text)
    one = subprocess.run([sys.executable, "-m", "bnjax.cli", "run", str(cfg), "--out", str(tmp_path / "one"),
                          "--no-progress"], env=_env(), capture_output=True, text=True, timeout=600)
    assert one.returncode == 0, one.stderr
    codes, errs = _wait(_launch(cfg, tmp_path / "two", 2, free_port()))
    assert codes == [0, 0], errs
    a, b = _files(tmp_path / "one"), _files(tmp_path / "two")
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k
        else:
            assert a[k] == b[k], k
    # the robot-steps of the whole grid, not of process 0's share (the time goals divide by them)
    meta = json.loads((tmp_path / "two" / "metadata.json").read_text())
    assert meta["robot_steps_done"] == meta["robot_steps_total"] == cfg_mod.load(cfg).robot_steps
    return a


def test_two_processes_give_the_one_process_numbers(tmp_path):
    _one_and_two_processes_agree(tmp_path, CONFIG.format(seed=5))
    meta = json.loads((tmp_path / "two" / "metadata.json").read_text())
    assert meta["status"] == "finished" and meta["process_count"] == 2 and meta["device_count"] == 2


SWARM_CONFIG = """
[experiment]
name = "mp-swarm"
preset = "paper"
replicas = 3

[network]
n = 40
bias = 0.5

[robot]
physics = "dynamics2d"
count = 3

[arena]
start_pose = "random"

[protocol]
trials = 4
ticks = 50

[run]
chunk_epochs = 2
"""


def test_two_processes_give_the_one_process_numbers_with_several_robots(tmp_path):
    """Arenas of several robots (a `swarm.SwarmLife` per row) split over processes: the
    same files as one process (3 arenas: one process holds 2, the other 1 and a padding
    row)."""
    files = _one_and_two_processes_agree(tmp_path, SWARM_CONFIG)
    assert "history.npz/robot" in files


def test_processes_with_different_configs_stop_before_any_compute(tmp_path):
    for s in (5, 6):
        (tmp_path / f"s{s}.toml").write_text(CONFIG.format(seed=s))
    port = free_port()
    procs = _launch(tmp_path / "s5.toml", tmp_path / "run", 2, port, ids=[0])
    procs += _launch(tmp_path / "s6.toml", tmp_path / "run", 2, port, ids=[1])
    codes, errs = _wait(procs, timeout=300)
    assert codes == [2, 2], "\n\n".join(e[-3000:] for e in errs)
    for e in errs:
        assert "the processes disagree on the config fingerprint" in e
    assert not (tmp_path / "run").exists()


def test_processes_with_different_xla_cpu_flags_stop_before_any_compute(tmp_path):
    """Process 1 keeps XLA's YNNPACK fusions (BNJAX_CPU_YNN=1): its replicas could round
    differently from a one-process run's, so both processes refuse, naming the flags."""
    (tmp_path / "s5.toml").write_text(CONFIG.format(seed=5))
    port = free_port()
    procs = _launch(tmp_path / "s5.toml", tmp_path / "run", 2, port, ids=[0])
    procs += _launch(tmp_path / "s5.toml", tmp_path / "run", 2, port, ids=[1], env={"BNJAX_CPU_YNN": "1"})
    codes, errs = _wait(procs, timeout=300)
    assert codes == [2, 2], "\n\n".join(e[-3000:] for e in errs)
    for e in errs:
        assert ("the processes disagree on the XLA CPU flags (process 0: '--xla_cpu_max_isa=AVX "
                "--xla_cpu_experimental_ynn_fusion_type='; process 1: '--xla_cpu_max_isa=AVX'); give every "
                "process the same XLA_FLAGS, BNJAX_CPU_FMA and BNJAX_CPU_YNN") in e
    assert not (tmp_path / "run").exists()


def test_a_refusal_in_one_process_share_stops_every_process(tmp_path):
    """Replica 13 of this arena finds no random start pose (tests/test_adaptation.py);
    with 14 replicas on 2 processes it is process 1's alone. Process 1 refuses while
    building its share, process 0 hears of it before any compute (not at a collective,
    after the heartbeat timeout), and the run directory is left empty."""
    cfg = tmp_path / "miss.toml"
    cfg.write_text('[experiment]\npreset = "paper"\nreplicas = 14\n[protocol]\ntrials = 1\nticks = 1\n'
                   '[arena]\nlayout = "none"\nboxes = [[0.0, 0.0, 2.0, 2.0], [1.2, 0.0, 0.01, 0.01]]\n'
                   'start_pose = "random"\n')
    procs = _launch(cfg, tmp_path / "run", 2, free_port())
    codes, errs = _wait(procs, timeout=300)
    assert codes == [2, 2], "\n\n".join(e[-3000:] for e in errs)
    assert "replica 13 (n = 100, bias = 0.5) found no start pose" in errs[1]
    assert "process 1 could not create the run: ConfigError: arena.start_pose = 'random': replica 13" in errs[0]
    assert not (tmp_path / "run").exists() or not any((tmp_path / "run").iterdir())


def test_unreachable_coordinator_is_a_clear_error(tmp_path):
    cfg = tmp_path / "mp.toml"
    cfg.write_text(CONFIG.format(seed=5))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "bnjax.cli", "run", str(cfg), "--out", str(tmp_path / "run"),
                        "--processes", "2", "--process-id", "1", "--coordinator", f"127.0.0.1:{free_port()}",
                        "--timeout", "2"], env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "could not reach the coordinator" in r.stderr and "within 2 s" in r.stderr
    assert time.monotonic() - t0 < 60


def test_a_checkpoint_restores_with_its_stored_rows(tmp_path):
    """A checkpoint written by several processes holds share padding after the batch's
    rows; a restore must read the stored shapes (matched through dataclass fields and
    dict keys alike), whatever rows the caller's own tree has."""
    from bnjax.adaptation import Trial
    from bnjax.checkpoint import Checkpoints

    stored = {"epoch": np.int64(3), "programs": {"p0": {
        "trial": Trial(np.arange(5, dtype=np.float32), np.ones(5, bool), np.arange(5, dtype=np.int32),
                       np.arange(5, dtype=np.float32) * 2),
        "history": {"q": np.arange(10, dtype=np.int32).reshape(5, 2)}}}}
    ck = Checkpoints(tmp_path / "ck")
    ck.save(3, stored)
    like = {"epoch": np.int64(0), "programs": {"p0": {
        "trial": Trial(*(np.zeros(3, d) for d in (np.float32, bool, np.int32, np.float32))),
        "history": {"q": np.zeros((3, 2), np.int32)}}}}
    got = ck.restore(3, like)
    ck.close()
    assert np.asarray(got["programs"]["p0"]["history"]["q"]).shape == (5, 2)
    np.testing.assert_array_equal(np.asarray(got["programs"]["p0"]["trial"].best_fitness), np.arange(5) * 2.0)
    assert int(np.asarray(got["epoch"])) == 3
