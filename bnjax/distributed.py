"""Several processes, one grid, on JAX's own multi-process runtime (`jax.distributed`).

Replicas never interact, so a grid splits over processes without any communication
while it computes: every process runs a contiguous share of every program's replicas
(`Share`) on its own local devices (`bnjax.sharding` meshes only local devices). The
processes meet at three points only:

- at the start, through the coordinator's key-value store: they must agree on the
  config's fingerprint and the run directory (`agree`), or every process stops with an
  error that lists what each one has;
- at every checkpoint: orbax writes one checkpoint from all processes at once, each
  process its own rows of global arrays (`to_global`), and commits it when all are done
  (its multi-process mode: barriers through the same runtime);
- at the end: process 0 reads the final checkpoint whole and writes results.csv,
  history.npz and final.npz; only process 0 writes the run directory's files.

Every robot's numbers depend on its replica key and its program alone, never on which
rows share its batch, so any process count gives the same numbers bit for bit
(tests/test_distributed.py), and a run checkpointed by P processes resumes with any
other number (checkpoints are read whole, then split again).

Which processes: `initialize` takes the count, index and coordinator address from its
arguments (the CLI's --processes/--process-id/--coordinator), else from BNJAX_PROCESSES,
BNJAX_PROCESS_ID and BNJAX_COORDINATOR, else (``cluster=True``, the CLI's
``--distributed``) from JAX's own cluster detection (SLURM, Open MPI, Kubernetes, ...).
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import numpy as np

ENV_PROCESSES = "BNJAX_PROCESSES"
ENV_PROCESS_ID = "BNJAX_PROCESS_ID"
ENV_COORDINATOR = "BNJAX_COORDINATOR"
#: Seconds a process waits for the coordinator (and for the others at the start) before
#: it gives up with an error; also the heartbeat timeout after which the survivors of a
#: killed process stop instead of waiting at the next checkpoint for ever.
DEFAULT_TIMEOUT_S = 60
#: The longest timeout accepted (a day): a larger one is more likely a typo than a wait.
MAX_TIMEOUT_S = 86_400
#: The timeout `initialize` was given: every later wait for the other processes
#: (`agree`, `report_status`) uses it unless told otherwise.
_SESSION = {"timeout_s": DEFAULT_TIMEOUT_S}


class DistributedError(RuntimeError):
    """The processes of a run cannot start together or disagree.

    `failures` (from `report_status`): (process index, error type names, message) of each
    other process that failed, the names those of the error's class and its bases (most
    derived first, `isinstance` by name), so a caller can act on the kind of failure
    without parsing the text; empty for the other errors."""

    def __init__(self, message: str, failures: tuple[tuple[int, tuple[str, ...], str], ...] = ()):
        super().__init__(message)
        self.failures = failures


@dataclasses.dataclass(frozen=True)
class Share:
    """The rows of a batch of `total` rows that process `index` of `count` runs.

    Every process holds `per` = ceil(total / count) rows, so the processes' rows laid end
    to end form one array of count * per rows whose first `total` are the batch in order
    (process p's real rows are [p * per, p * per + size); the rest of its `per` rows, all
    at global positions >= total, are padding that is computed and never read).
    """

    count: int
    index: int
    total: int

    @property
    def per(self) -> int:
        return -(-self.total // self.count) if self.total else 0

    @property
    def start(self) -> int:
        return min(self.index * self.per, self.total)

    @property
    def stop(self) -> int:
        return min(self.start + self.per, self.total)

    @property
    def size(self) -> int:
        return self.stop - self.start


def share(total: int) -> Share:
    """This process's `Share` of a batch of `total` rows."""
    return Share(jax.process_count(), jax.process_index(), total)


def _env_int(name: str):
    raw = os.environ.get(name)
    if raw is None or raw == "":
        return None
    try:
        return int(raw)
    except ValueError:
        raise DistributedError(f"{name} = {raw!r}: must be an integer") from None


def resolve(processes=None, process_id=None, coordinator=None) -> tuple[int | None, int | None, str | None]:
    """(processes, process_id, coordinator) from the arguments, else the BNJAX_* environment."""
    processes = processes if processes is not None else _env_int(ENV_PROCESSES)
    process_id = process_id if process_id is not None else _env_int(ENV_PROCESS_ID)
    coordinator = coordinator if coordinator is not None else (os.environ.get(ENV_COORDINATOR) or None)
    return processes, process_id, coordinator


def check_timeout(timeout_s) -> None:
    """Refuse a timeout that is not a whole number of seconds in [1, MAX_TIMEOUT_S]."""
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, np.integer)) \
            or not 1 <= timeout_s <= MAX_TIMEOUT_S:
        raise DistributedError(f"timeout = {timeout_s!r}: must be a whole number of seconds in [1, {MAX_TIMEOUT_S}]")


def check_args(processes, process_id, coordinator) -> None:
    """Refuse a process count, index or coordinator address that cannot work, naming it."""
    if processes is not None and (not isinstance(processes, int) or processes < 1):
        raise DistributedError(f"processes = {processes!r}: must be an integer >= 1")
    if processes is not None and processes > 1:
        if process_id is None:
            raise DistributedError(f"processes = {processes} needs a process id in [0, {processes - 1}] "
                                   f"(--process-id or {ENV_PROCESS_ID})")
        if not isinstance(process_id, int) or not 0 <= process_id < processes:
            raise DistributedError(f"process id = {process_id!r}: must be in [0, {processes - 1}] "
                                   f"(processes = {processes})")
        if not coordinator:
            raise DistributedError(f"processes = {processes} needs a coordinator address host:port, the same for "
                                   f"every process (--coordinator or {ENV_COORDINATOR})")
    if coordinator:
        host, sep, port = str(coordinator).rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise DistributedError(f"coordinator = {coordinator!r}: must be host:port with a port in [1, 65535]")
    elif process_id is not None and processes in (None, 1) and process_id != 0:
        raise DistributedError(f"process id = {process_id} without a process count > 1")


def initialize(processes=None, process_id=None, coordinator=None, timeout_s: int = DEFAULT_TIMEOUT_S,
               cluster: bool = False) -> tuple[int, int]:
    """Join the run's processes (before any JAX computation), or do nothing for one.

    Args:
      processes, process_id, coordinator: the process count, this process's index in
        [0, processes) and the coordinator's host:port (process 0 serves it); None takes
        them from BNJAX_PROCESSES / BNJAX_PROCESS_ID / BNJAX_COORDINATOR.
      timeout_s: seconds (an integer in [1, MAX_TIMEOUT_S]) to wait for the coordinator
        and the other processes; past it, a DistributedError (never a hang). The later
        waits of the run (`agree`, `report_status`) use it too.
      cluster: with no count given anywhere, let JAX detect the cluster (SLURM, Open
        MPI, ...) and take everything from it.
    Returns:
      (process count, this process's index).
    """
    check_timeout(timeout_s)
    processes, process_id, coordinator = resolve(processes, process_id, coordinator)
    check_args(processes, process_id, coordinator)
    timeout_s = _SESSION["timeout_s"] = int(timeout_s)
    if jax.distributed.is_initialized():
        return jax.process_count(), jax.process_index()
    local_ids = None
    if processes is None and cluster:
        from jax._src.clusters import ClusterEnv

        coordinator, processes, process_id, local_ids = ClusterEnv.auto_detect_unset_distributed_params(
            None, None, None, None, None, int(timeout_s))
        if None in (coordinator, processes, process_id):
            raise DistributedError("--distributed: JAX detected no cluster (SLURM, Open MPI, ...) in this "
                                   "environment; give --processes, --process-id and --coordinator instead")
        check_args(processes, process_id, coordinator)
    if processes is None or processes == 1:
        return 1, 0
    rendezvous(coordinator, processes, process_id, timeout_s)
    try:
        jax.distributed.initialize(coordinator, processes, process_id, local_device_ids=local_ids,
                                   initialization_timeout=int(timeout_s),
                                   heartbeat_timeout_seconds=max(10, int(timeout_s)))
    except Exception as e:  # noqa: BLE001 - JAX raises RuntimeError/XlaRuntimeError/ValueError here
        first = str(e).strip().splitlines()[0][:300] if str(e).strip() else type(e).__name__
        raise DistributedError(f"process {process_id} of {processes}: jax.distributed.initialize failed with the "
                               f"coordinator at {coordinator} ({first})") from None
    return jax.process_count(), jax.process_index()


def rendezvous(coordinator: str, processes: int, process_id: int, timeout_s: float) -> None:
    """Meet every process at the coordinator's port before JAX's runtime starts.

    JAX's runtime aborts the whole process (no Python exception) when its peers do not
    all connect in time; this handshake finds that out first and raises a clear
    DistributedError instead, within `timeout_s`: process 0 listens on the coordinator's
    port until the other processes have each said (process count, index), answers them
    all "go" and closes the port for JAX's service to take; a missing, duplicated or
    miscounted process fails every process that came, naming it."""
    import socket
    import time

    host, _, port = coordinator.rpartition(":")
    port = int(port)
    deadline = time.monotonic() + timeout_s
    hello = f"bnjax {processes} {process_id}\n".encode()
    if process_id == 0:
        try:
            server = socket.create_server(("", port))
        except OSError as e:
            raise DistributedError(f"process 0 of {processes}: cannot serve the coordinator port {port} ({e}); "
                                   "choose a free port") from None
        peers: dict[int, socket.socket] = {}
        problem = None
        try:
            while len(peers) < processes - 1 and problem is None:
                server.settimeout(max(0.01, deadline - time.monotonic()))
                try:
                    conn, _ = server.accept()
                except TimeoutError:
                    missing = sorted(set(range(1, processes)) - set(peers))
                    problem = (f"process{'es' if len(missing) > 1 else ''} {', '.join(map(str, missing))} of "
                               f"{processes} did not reach the coordinator {coordinator} within {timeout_s} s")
                    break
                conn.settimeout(max(0.01, deadline - time.monotonic()))
                try:
                    words = conn.makefile("rb").readline().decode(errors="replace").split()
                except OSError:
                    conn.close()
                    continue
                if len(words) != 3 or words[0] != "bnjax":
                    conn.close()
                    continue
                their_count, their_id = int(words[1]), int(words[2])
                if their_id in peers or their_id == 0:
                    problem = f"two processes were started with process id {their_id}"
                    conn.sendall(f"error {problem}\n".encode())
                    conn.close()
                    continue
                peers[their_id] = conn
                if their_count != processes:
                    problem = (f"process {their_id} was started with {their_count} processes, process 0 with "
                               f"{processes}")
            reply = b"go\n" if problem is None else f"error {problem}\n".encode()
            for conn in peers.values():
                try:
                    conn.sendall(reply)
                except OSError:
                    pass
        finally:
            for conn in peers.values():
                conn.close()
            server.close()
        if problem is not None:
            raise DistributedError(problem)
        return
    last = None
    while True:
        try:
            conn = socket.create_connection((host, port), timeout=max(0.01, deadline - time.monotonic()))
            break
        except OSError as e:
            last = e
            if time.monotonic() >= deadline:
                raise DistributedError(f"process {process_id} of {processes}: could not reach the coordinator "
                                       f"{coordinator} within {timeout_s} s ({last}); is process 0 running, and "
                                       "is the address right?") from None
            time.sleep(0.2)
    try:
        conn.settimeout(max(0.01, deadline - time.monotonic()) + 2.0)
        conn.sendall(hello)
        answer = conn.makefile("rb").readline().decode(errors="replace").strip()
    except OSError as e:
        answer = f"error no answer from the coordinator {coordinator} within {timeout_s} s ({e})"
    finally:
        conn.close()
    if answer != "go":
        raise DistributedError(f"process {process_id} of {processes}: " +
                               (answer[len("error "):] if answer.startswith("error ") else
                                f"unexpected answer {answer!r} from {coordinator} (another service on that port?)"))


_USES: dict[str, int] = {}


def _exchange(name: str, value: str, timeout_s: int | None) -> list[str]:
    """Every process's `value` for `name` (in process order), through the coordinator's
    key-value store (the client orbax's barriers use too); timeout_s None: the one
    `initialize` was given."""
    from jax._src import distributed as _dist

    if timeout_s is None:
        timeout_s = _SESSION["timeout_s"]
    client = _dist.global_state.client
    use = _USES.get(name, 0)
    _USES[name] = use + 1
    key = f"bnjax/{name.replace(' ', '_')}/{use}"
    client.key_value_set(f"{key}/{jax.process_index()}", value)
    values = []
    for p in range(jax.process_count()):
        try:
            values.append(client.blocking_key_value_get(f"{key}/{p}", int(timeout_s * 1000)))
        except Exception:  # noqa: BLE001 - a deadline, or the coordinator gone
            raise DistributedError(f"process {p} of {jax.process_count()} did not report its {name} within "
                                   f"{timeout_s} s (not started, stopped, or given another process count)") from None
    return values


def report_status(what: str, error: BaseException | None, timeout_s: int | None = None) -> None:
    """Tell the other processes whether this one managed `what` (error None) or not; a
    process that did raises a DistributedError naming any that did not, with their error
    types in its `failures` (one that did not raises its own error itself). One process:
    nothing. timeout_s: how long to wait for the others (None: `initialize`'s)."""
    if jax.process_count() == 1:
        return
    mine = "ok" if error is None else json.dumps([[c.__name__ for c in type(error).__mro__], str(error)])
    values = _exchange(what, mine, timeout_s)
    failed = tuple((p, *_status(v)) for p, v in enumerate(values) if v != "ok")
    if failed and error is None:
        raise DistributedError("; ".join(f"process {p} could not {what} the run: {t[0]}: {m}" for p, t, m in failed),
                               failed)


def _status(value: str) -> tuple[tuple[str, ...], str]:
    """(type names, message) of a failed process's status; a value that is not this
    version's JSON (another bnjax) is reported as it came."""
    try:
        names, message = json.loads(value)
        return tuple(names), message
    except (ValueError, TypeError):
        return ("unknown",), value


def agree(name: str, value: str, timeout_s: int | None = None,
          hint: str = "start every process with the same config and run directory") -> None:
    """Every process publishes `value` under `name`; all must be equal, else every process
    raises a DistributedError listing each process's value, then `hint`. One process:
    nothing. timeout_s: how long to wait for the others (None: `initialize`'s)."""
    if jax.process_count() == 1:
        return
    values = _exchange(name, value, timeout_s)
    if len(set(values)) > 1:
        listed = "; ".join(f"process {p}: {v}" for p, v in enumerate(values))
        raise DistributedError(f"the processes disagree on the {name} ({listed}); {hint}")


def process_mesh() -> jax.sharding.Mesh:
    """A 1-D mesh of one device per process (its first local device), in process order:
    the layout of checkpointed global arrays."""
    devices = sorted(jax.devices(), key=lambda d: (d.process_index, d.id))
    first = [next(d for d in devices if d.process_index == p) for p in range(jax.process_count())]
    return jax.sharding.Mesh(np.array(first), ("process",))


def to_global(tree, per: int):
    """Each leaf, this process's [per, ...] rows, as one global array [count * per, ...]
    sharded by process (what orbax saves from every process at once). One process: the
    tree unchanged."""
    if jax.process_count() == 1:
        return tree
    sharding = jax.sharding.NamedSharding(process_mesh(), jax.sharding.PartitionSpec("process"))

    def one(x):
        x = np.asarray(x)
        assert x.shape[0] == per, (x.shape, per)
        return jax.make_array_from_process_local_data(sharding, x, (jax.process_count() * per,) + x.shape[1:])

    return jax.tree.map(one, tree)


def replicated():
    """The sharding a restore reads whole checkpoints into: every process gets all rows
    (one process: its first device; orbax needs a target topology to read a checkpoint
    that several processes wrote)."""
    if jax.process_count() == 1:
        return jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.sharding.NamedSharding(process_mesh(), jax.sharding.PartitionSpec())


def local_value(x) -> np.ndarray:
    """A restored leaf as a writable host NumPy copy (of a replicated global array: its
    local copy)."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        x = x.addressable_data(0)
    return np.array(x)


__all__ = ["DEFAULT_TIMEOUT_S", "MAX_TIMEOUT_S", "DistributedError", "Share", "agree", "check_args", "check_timeout",
           "initialize", "local_value", "process_mesh", "rendezvous", "replicated", "report_status", "resolve", "share", "to_global"]
