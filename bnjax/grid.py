"""Whole experiments in vmapped programs: cells, batches, and the one chunk loop.

An `Experiment` (bnjax.config) expands into cells; cells that share their static fields
(n, k, ticks, mechanism, arena, physics, ...) form one `Program`, compiled once, whose batch is
every (cell x replica) of the group with the traced fields (bias, noise, threshold,
saturation, wheel speed, initial best, temperature, encoding) as per-robot arrays.

Every replica's key derives from (seed, n, bias, encoding, replica index) alone
(`replica_keys`), so a sub-grid, another replica count, a longer axis or another
chunking reproduces the same numbers for the same replica, and cells that differ only in
other fields are paired (same networks and streams; see bnjax.config).

`GridRun` holds the batches and advances them chunk by chunk; `run_grid` (in memory) and
`bnjax.runner.Run` (checkpoints, progress, a run directory) both drive its one loop.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from bnjax import adaptation, blocks, distributed, robot, swarm
from bnjax import config as cfg
from bnjax.acceptance import Acceptance
from bnjax.arena import Arena, make_arena
from bnjax.constants import FOOTBOT, FootBot, footbot_at
from bnjax.distributed import Share
from bnjax.mechanisms import from_fields
from bnjax.network import random_network
from bnjax.protocol import Protocol
from bnjax.sharding import per_device, shard

ENCODINGS = cfg.ENCODINGS
HISTORY_FIELDS = ("fitness", "accepted", "q", "best_fitness")
#: Arena measures a program of several robots also records per trial (`swarm.SwarmTrial`).
ARENA_FIELDS = ("contacts", "clearance")
#: History fill values (a trial not run yet; an arena measure of one robot).
FILL = {"fitness": np.nan, "accepted": False, "q": -1, "best_fitness": np.nan, "contacts": -1, "clearance": np.nan}
DTYPES = {"fitness": np.float32, "accepted": bool, "q": np.int32, "best_fitness": np.float32, "contacts": np.int32,
          "clearance": np.float32}
#: The traced per-robot values of a batch, and the config field each comes from.
TRACED = {"bias": "network.bias", "output_bias": "network.output_bias", "noise": "sensing.noise",
          "threshold": "sensing.threshold", "saturation": "sensing.saturation",
          "wheel_speed": "robot.wheel_speed", "initial_best": "protocol.initial_best",
          "temperature": "protocol.temperature"}


def replica_keys(seed: int, n: int, bias, encoding, replica) -> jax.Array:
    """Keys of replicas [B] from (seed, n, bias, encoding index, replica index) alone:
    fold_in(fold_in(fold_in(fold_in(key(seed), n), round(bias * 1e6)), encoding), replica)."""
    base = jax.random.fold_in(jax.random.key(seed), n)

    def one(b, e, r):
        return jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(base, b), e), r)

    codes = np.asarray([cfg.bias_code(b) for b in np.atleast_1d(np.asarray(bias, np.float64))], np.int64)
    return jax.vmap(one)(jnp.asarray(codes, jnp.uint32), jnp.asarray(encoding, jnp.uint32),
                         jnp.asarray(replica, jnp.uint32))


@dataclasses.dataclass(frozen=True)
class Program:
    """The static part of a group of cells: one compiled program.

    Attributes:
      n, k, self_loops: network shape and generation rule.
      protocol: `bnjax.protocol.Protocol` (ticks, trials, mechanism, acceptance, ...).
      bot: the robot constants; `bot.wheel_speed` is the largest wheel speed of the
        batch (the bound the exact culling reach assumes; under physics "dynamics2d"
        the program's one wheel speed, which the solver's drive runs at).
      shared_network: several robots per arena (`protocol.robots` > 1) start with
        robot 0's network (config `robot.network = "shared"`).
      noise_stream: the reading noise's random stream (`sensing.NOISE_STREAMS`).

    A batch row is an arena: one robot, or `protocol.robots` robots (`bnjax.swarm`).
    """

    n: int
    k: int
    self_loops: bool
    protocol: Protocol
    bot: FootBot = FOOTBOT
    shared_network: bool = False
    noise_stream: str = "threefry"

    @property
    def robots(self) -> int:
        return self.protocol.robots


def arena_of(cell) -> Arena:
    """The arena of a cell's [arena] fields (walls, central box, boxes, cylinders)."""
    boxes, circles = cfg.arena_obstacles(cell)
    return make_arena(boxes=boxes, circles=circles)


def program_of(cells: list, mechanism=None) -> Program:
    """The Program of a group of cells that share their static fields; `mechanism`
    replaces the config's (a user's own object with init/propose/apply)."""
    c = cells[0]
    mech = mechanism or from_fields(c["mechanism.name"], c["mechanism.perturbation"], c["mechanism.q_min"],
                                    c["mechanism.q_max"], c["mechanism.exclude_outputs"], c["mechanism.p_outputs"],
                                    c["network.self_loops"])
    poses = [(x, y, math.radians(h)) if (x, y, h) != (-1.25, 0.0, -90.0) else robot.START_POSE
             for x, y, h in cfg.start_poses(c)]
    m = c["robot.count"]
    protocol = Protocol(
        trials=c["protocol.trials"], ticks=c["protocol.ticks"], mechanism=mech,
        acceptance=Acceptance(c["protocol.acceptance"], c["protocol.schedule"], c["protocol.schedule_steps"],
                              c["protocol.schedule_rate"]),
        retest=c["protocol.retest"], initial_coupling=c["mechanism.initial_coupling"],
        coupling_excludes_outputs=c["mechanism.exclude_outputs"], start_pose=c["arena.start_pose"],
        start=poses[0], physics=c["robot.physics"], robots=m, starts=tuple(poses) if m > 1 else ())
    speed = max(cell["robot.wheel_speed"] for cell in cells)
    bot = footbot_at(speed)
    return Program(n=c["network.n"], k=c["network.k"], self_loops=c["network.self_loops"], protocol=protocol, bot=bot,
                   shared_network=m > 1 and c["robot.network"] == "shared", noise_stream=c["sensing.noise_stream"])


def rows_of(cells: list, replicas: tuple[int, ...], cell_ids: list[int]) -> dict[str, np.ndarray]:
    """The batch layout of a program: one entry per robot (cell-major, replica fastest):
    cell (index into the experiment's cells), replica, encoding index, and the traced values."""
    rows: dict[str, list] = {"cell": [], "replica": [], "encoding": [], **{k: [] for k in TRACED}}
    for cid, c in zip(cell_ids, cells):
        for r in replicas:
            rows["cell"].append(cid)
            rows["replica"].append(r)
            rows["encoding"].append(ENCODINGS.index(c["sensing.encoding"]))
            for k, field in TRACED.items():
                rows[k].append(c[field])
    out = {k: np.asarray(v, np.float64) for k, v in rows.items() if k in TRACED}
    out.update({k: np.asarray(rows[k], np.int64) for k in ("cell", "replica", "encoding")})
    return out


def build_batch(keys, rows: dict, program: Program, arena: Arena):
    """Networks, params and lives of a batch of replicas (arenas). Plain: `make_batch`
    calls one of its two compiled forms, `build_batch_quick` or `build_batch_jit`.

    Args:
      keys: [B] replica keys; rows: dict of float32[B] traced values and bool[B] "dual".
    Returns:
      (params, life, placed), each with a leading axis B. One robot per arena: its
      `robot.Params` and `adaptation.Life`, placed bool[B, 1] with random start poses
      (None with fixed ones). M robots: `robot.Params` [B, M], `swarm.SwarmLife`,
      placed bool[B, M]. placed False: no random start pose was found.
      Robot r of an arena has key fold_in(replica key, r), split as one robot's is.
    """
    m = program.robots

    def network(k, row):
        return random_network(k, program.n, row["bias"], program.k, row["output_bias"], program.self_loops)

    def one(key, row):
        if m == 1:
            k_net, k_life = jax.random.split(key)
            net = network(k_net, row)
            life, c0, placed = adaptation.init_life_placed(k_life, net, arena, program.protocol, program.bot,
                                                           row["initial_best"], row["temperature"])
            params = robot.Params(net, arena, c0, row["dual"], row["noise"], row["saturation"], row["threshold"],
                                  row["wheel_speed"], program.noise_stream)
            return params, life, None if placed is None else placed[None]
        split = jax.vmap(lambda r: jax.random.split(jax.random.fold_in(key, r)))(jnp.arange(m))
        nets = jax.vmap(lambda k: network(k, row))(split[:, 0])
        if program.shared_network:
            nets = jax.tree.map(lambda x: jnp.broadcast_to(x[:1], x.shape), nets)
        life, c0, placed = swarm.init_life(split[:, 1], nets, arena, program.protocol, program.bot,
                                           row["initial_best"], row["temperature"])
        params = jax.vmap(lambda net, c: robot.Params(net, arena, c, row["dual"], row["noise"], row["saturation"],
                                                      row["threshold"], row["wheel_speed"], program.noise_stream))(
            nets, c0)
        return params, life, placed

    return jax.vmap(one)(keys, rows)


#: `build_batch` compiled as every program is, and with LLVM's optimisation off
#: (`xla_backend_optimization_level` 0). The build runs once a run; its many threefry
#: draws make it slow to compile (2.8-5.5 s a program on the 2-core EPYC, about as long as
#: the chunk of epochs) and fast to run. Unoptimised it compiles in 0.9-1.5 s and runs
#: about 3.7x slower. Measured (compile + run): 1.3 s against 2.8-3.0 s for the `authors`
#: grid's programs (500 rows), 2.8 against 3.4 s for 10000 rows of n = 100 (the limit
#: below), 9.2 against 4.2 s for 10000 rows of n = 1000 (so those take the optimised build).
#: XLA's CPU fast math is off by default (`xla_cpu_enable_fast_math`) and LLVM keeps IEEE
#: arithmetic at every optimisation level, so the two give the same arrays bit for bit:
#: tests/test_grid.py checks it, and so did every program of configs/paper.toml and
#: configs/authors.toml at full size, under JAX 0.10.2 (and the test under 0.12.1).
build_batch_jit = jax.jit(build_batch, static_argnames=("program",))
build_batch_quick = jax.jit(build_batch, static_argnames=("program",),
                            compiler_options={"xla_backend_optimization_level": 0})
#: Batches of at most this many node tables (rows x robots x n) take `build_batch_quick`.
QUICK_BUILD_NODES = 1_000_000


def make_batch(exp: cfg.Experiment, cells: list, cell_ids: list[int], program: Program, arena: Arena,
               take: np.ndarray | None = None):
    """(rows, params, life) of one program's batch; `take`: only these rows of it, in
    this order (a process's share; a row's robot is the same whatever else is taken).

    Raises ConfigError when a robot of an arena with random start poses found no free
    pose (`swarm.random_poses`), naming the arena."""
    rows = rows_of(cells, exp.replica_indices(), cell_ids)
    if take is not None:
        rows = {k: v[take] for k, v in rows.items()}
    keys = replica_keys(exp.seed, program.n, rows["bias"], rows["encoding"], rows["replica"])
    traced = {k: jnp.asarray(rows[k], jnp.float32) for k in TRACED}
    traced["dual"] = jnp.asarray(rows["encoding"] == 1)
    build = build_batch_quick if len(keys) * program.robots * program.n <= QUICK_BUILD_NODES else build_batch_jit
    params, life, placed = build(keys, traced, program, arena)
    if placed is not None and not bool(np.all(placed)):
        a, r = map(int, np.argwhere(~np.asarray(placed))[0])
        if program.robots == 1:
            raise cfg.ConfigError(
                f"arena.start_pose = 'random': replica {int(rows['replica'][a])} (n = {program.n}, bias = "
                f"{rows['bias'][a]}) found no start pose clear of the obstacles in {adaptation.POSE_TRIES} "
                "tries: too little of the obstacles' bounding box is free (bnjax.arena.bounding_box); give the "
                "pose in arena.start")
        cell = exp.cells()[int(rows["cell"][a])]
        raise cfg.ConfigError(
            f"arena.start_pose = 'random': robot {r} of replica {int(rows['replica'][a])} (n = {program.n}, "
            f"bias = {rows['bias'][a]}, robot.count = {program.robots}) found no start pose clear of the obstacles "
            f"and of the robots placed before it in {swarm.POSE_TRIES} tries; use fewer robots "
            f"(this arena fits {cfg.robots_that_fit(cell)}) or list the poses in arena.starts")
    return rows, params, life


def share_rows(share: Share) -> np.ndarray:
    """Batch rows a process holds: its real rows, then padding up to `share.per` rows
    (copies of its first real row, or of row 0 when it has none)."""
    real = np.arange(share.start, share.stop)
    pad = np.full(share.per - share.size, share.start if share.size else 0)
    return np.concatenate([real, pad]).astype(np.int64)


@dataclasses.dataclass
class Batch:
    """One program's robots and their history so far (host NumPy, [held, trials]).

    With one process it holds the whole batch (`size` = `held` = `share.total`); under
    `bnjax.distributed` a process holds `share.per` rows of which the first `size` are
    its real rows [share.start, share.stop) of the batch (`rows` lists those alone)."""

    program: Program
    arena: Arena
    cells: list
    rows: dict
    params: object
    life: object
    history: dict
    share: Share

    @property
    def trials(self) -> int:
        return self.program.protocol.trials

    @property
    def size(self) -> int:
        """Real rows this process holds."""
        return self.share.size

    @property
    def held(self) -> int:
        """Rows this process computes (real rows and share padding)."""
        return self.share.per

    @property
    def total(self) -> int:
        """Rows of the whole batch, over all processes."""
        return self.share.total


class GridRun:
    """Every program of an experiment, advanced chunk by chunk through one loop.

    Under `jax.distributed` (several processes) each process's GridRun holds and
    advances only its share of every program's rows (`Batch.share`); `table()` then
    covers those rows alone. `bnjax.runner.Run` gathers the whole grid at the end.

    Args:
      exp: the validated experiment.
      mechanism: a mechanism object replacing the config's in every program (optional).
    """

    def __init__(self, exp: cfg.Experiment, mechanism=None):
        check_experiment(exp)
        if jax.config.jax_enable_x64:
            raise RuntimeError("jax_enable_x64 is on: JAX then draws different random networks from the same keys, "
                               "so the numbers would not be this experiment's; run bnjax with jax_enable_x64 off "
                               "(JAX_ENABLE_X64=0)")
        self.exp = exp
        self.mechanism = mechanism
        self.cells = exp.cells()
        self.batches: list[Batch] = []
        index = {id(c): i for i, c in enumerate(self.cells)}
        n_rep = len(exp.replica_indices())
        for group in self._groups():
            program = program_of(group, mechanism)
            arena = arena_of(group[0])
            part = distributed.share(len(group) * n_rep)
            rows, params, life = make_batch(exp, group, [index[id(c)] for c in group], program, arena,
                                            share_rows(part))
            b = len(rows["replica"])
            rows = {k: v[:part.size] for k, v in rows.items()}
            hist = empty_history(program, b)
            self.batches.append(Batch(program, arena, group, rows, shard(params, b), shard(life, b), hist, part))
        self.epoch = 0
        self._fns = {}

    def _groups(self):
        groups: dict[tuple, list] = {}
        for c in self.cells:
            groups.setdefault(c.static(), []).append(c)
        return list(groups.values())

    @property
    def trials(self) -> int:
        return max(b.trials for b in self.batches)

    def robot_steps_at(self, epoch: int) -> int:
        """Robot-steps of the whole grid (every process's rows) once `epoch` epochs are
        done: each program's rows x robots x ticks, for each of its trials up to `epoch`
        (`chunks` yields the difference a chunk makes)."""
        return sum(min(int(epoch), b.trials) * b.total * b.program.robots * b.program.protocol.ticks
                   for b in self.batches)

    def chunk_fn(self, program: Program, epochs: int):
        """The jitted chunk of `epochs` epochs of a program, each device on its own rows,
        in cache-sized blocks of rows (`run.block_robots`, `bnjax.blocks`)."""
        key = (program, epochs)
        if key not in self._fns:
            live = adaptation.live if program.robots == 1 else swarm.live
            block = blocks.block_rows(self.exp.block_robots, program.n, program.robots)
            one = blocks.vmap_blocked(lambda x: live(x[0], x[1], program.protocol, epochs, program.bot), block)

            def chunk(params, life):
                return one((params, life))

            self._fns[key] = per_device(chunk, donate_argnums=(1,))
        return self._fns[key]

    def chunks(self, chunk_epochs: int | None = None, stop_after: int | None = None):
        """Advance every program by up to `chunk_epochs` epochs at a time (a program stops
        at its own trial count); yields (epochs done, robot-steps of the chunk, seconds)
        after each chunk (robot-steps of every process: the whole grid's). `stop_after`:
        stop once that many epochs are done."""
        for name, v, lo in (("chunk_epochs", chunk_epochs, 1), ("stop_after", stop_after, 1)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo):
                raise ValueError(f"{name} = {v!r}: must be an integer >= {lo} (or None: "
                                 f"{'the config run.chunk_epochs' if name == 'chunk_epochs' else 'every trial'})")
        chunk = self.exp.chunk_epochs if chunk_epochs is None else int(chunk_epochs)
        end = self.trials if stop_after is None else min(stop_after, self.trials)
        while self.epoch < end:
            e = min(chunk, end - self.epoch)
            t0 = time.perf_counter()
            steps = self.robot_steps_at(self.epoch + e) - self.robot_steps_at(self.epoch)
            for b in self.batches:
                if self.epoch >= b.trials:
                    continue
                eb = min(e, b.trials - self.epoch)
                life, h = self.chunk_fn(b.program, eb)(b.params, b.life)
                b.life = life
                for k in b.history:
                    x = np.asarray(getattr(h, k))[:b.held]
                    b.history[k][..., self.epoch:self.epoch + eb] = np.moveaxis(x, 1, -1)  # [rows, (M,) epochs]
            self.epoch += e
            yield self.epoch, steps, time.perf_counter() - t0

    # ------------------------------------------------------------------ state
    def state_tree(self) -> dict:
        """Everything a resumed run needs, without device padding (any device count can
        resume it): per program, this process's `held` rows of the lives and the history.
        One process: exactly the batch. Several: `bnjax.distributed.to_global` lays the
        processes' rows end to end (share padding last, at rows >= the batch size)."""
        def unpadded(b):
            return jax.tree.map(lambda x, n=b.held: x[:n], b.life)

        return {"epoch": np.int64(self.epoch),
                "programs": {f"p{i}": {"life": unpadded(b), "history": b.history} for i, b in enumerate(self.batches)}}

    def load_state_tree(self, tree: dict) -> None:
        """Take up a state tree (as `state_tree` wrote it, or a whole checkpoint written by
        any number of processes, whose first rows of each program are the batch): this
        process's share of every program."""
        self.epoch = int(tree["epoch"])
        for i, b in enumerate(self.batches):
            t = tree["programs"][f"p{i}"]
            take = share_rows(b.share)

            def mine(x, take=take):
                return distributed.local_value(x)[take]

            b.life = shard(jax.tree.map(lambda x: jnp.asarray(mine(x)), t["life"]), b.held)
            b.history = {k: mine(v) for k, v in t["history"].items()}

    def gather_state_tree(self, tree: dict) -> None:
        """Become the whole grid on the host from a whole checkpoint (every program's
        rows, lives as NumPy): what process 0 does at the end of a multi-process run to
        write the results. Chunks cannot run afterwards."""
        self.epoch = int(tree["epoch"])
        n_rep = len(self.exp.replica_indices())
        index = {id(c): i for i, c in enumerate(self.cells)}
        for i, b in enumerate(self.batches):
            t = tree["programs"][f"p{i}"]
            total = b.total
            b.rows = rows_of(b.cells, self.exp.replica_indices(), [index[id(c)] for c in b.cells])
            assert len(b.rows["replica"]) == total == len(b.cells) * n_rep
            b.life = jax.tree.map(lambda x, n=total: distributed.local_value(x)[:n], t["life"])
            b.params = None
            b.history = {k: distributed.local_value(v)[:total] for k, v in t["history"].items()}
            b.share = Share(1, 0, total)

    def table(self) -> dict[str, np.ndarray]:
        """Per-robot columns over all programs, in batch order (a program's arenas in
        order, the robots of an arena fastest): n, bias, encoding, replica, cell, trials,
        one column per other swept field (its dotted name), [robot], and the history
        [R, max trials] (padded with nan / -1 past a cell's own trial count), [the arena
        measures of the robot's arena], program. With several robots per arena in any
        program, a `robot` column (the robot's index in its arena; 0 for one robot) and
        the arena measures `contacts` and `clearance` (-1 and nan for one robot)."""
        e_max = self.trials
        several = any(b.program.robots > 1 for b in self.batches)
        axes = [k for k in self.exp.axes if k not in cfg.KEY_FIELDS]
        names = ("n", "bias", "encoding", "replica", "cell", "trials", *axes) + (("robot",) if several else ())
        fields = HISTORY_FIELDS + (ARENA_FIELDS if several else ())
        cols: dict[str, list] = {k: [] for k in names}
        hist: dict[str, list] = {k: [] for k in fields}
        program = []
        for p, b in enumerate(self.batches):
            r = b.rows
            m = b.program.robots
            def each(v, m=m, size=b.size):  # one entry per robot
                return np.repeat(np.asarray(v)[:size], m, axis=0)

            cells = [self.cells[i] for i in r["cell"]]
            cols["n"].append(np.full(b.size * m, b.program.n))
            cols["bias"].append(each(r["bias"]))
            cols["encoding"].append(each(np.asarray(ENCODINGS)[r["encoding"]]))
            cols["replica"].append(each(r["replica"]))
            cols["cell"].append(each(r["cell"]))
            cols["trials"].append(np.full(b.size * m, b.trials))
            for a in axes:
                cols[a].append(each([c[a] for c in cells]))
            if several:
                cols["robot"].append(np.tile(np.arange(m), b.size))
            for k in fields:
                if k in b.history:
                    h = b.history[k][:b.size]
                    h = h.reshape(b.size * m, h.shape[-1]) if k in HISTORY_FIELDS else np.repeat(h, m, axis=0)
                else:  # an arena measure of a one-robot program
                    h = np.full((b.size, b.trials), FILL[k], DTYPES[k])
                pad = np.full((len(h), e_max - h.shape[1]), FILL[k], h.dtype)
                hist[k].append(np.concatenate([h, pad], axis=1))
            program.append(np.full(b.size * m, p))
        out = {k: np.concatenate(v) for k, v in cols.items()}
        out.update({k: np.concatenate(v) for k, v in hist.items()})
        out["program"] = np.concatenate(program)
        return out


def empty_history(program: Program, rows: int) -> dict[str, np.ndarray]:
    """A batch's history before any trial: per robot [rows, trials] (one robot per arena)
    or [rows, M, trials], and for M > 1 the arena measures [rows, trials]."""
    e, m = program.protocol.trials, program.robots
    shape = (rows, e) if m == 1 else (rows, m, e)
    fields = HISTORY_FIELDS + (ARENA_FIELDS if m > 1 else ())
    return {k: np.full(shape if k in HISTORY_FIELDS else (rows, e), FILL[k], DTYPES[k]) for k in fields}


def check_experiment(exp) -> None:
    """TypeError unless `exp` is a validated `bnjax.config.Experiment`."""
    if not isinstance(exp, cfg.Experiment):
        raise TypeError(f"exp is a {type(exp).__name__}: give a validated bnjax.config.Experiment "
                        f"(bnjax.load_config(path) or bnjax.config.from_dict(d))")


def run_grid(exp: cfg.Experiment, chunk_epochs: int | None = None, mechanism=None) -> GridRun:
    """Run every cell of `exp` for a whole life, in memory (no checkpoints).

    Args:
      exp: a validated experiment (`bnjax.config.load` / `from_dict`).
      chunk_epochs: epochs per jitted call (default: the config's); the numbers do not
        depend on it.
      mechanism: an object with init/propose/apply replacing the config's mechanism.
    Returns:
      the finished `GridRun`: `.table()` has every replica's history; `.batches` the
      programs with their final lives and params.
    Use `bnjax.runner.Run` for long runs with checkpoints and progress.
    """
    g = GridRun(exp, mechanism)
    for _ in g.chunks(chunk_epochs):
        pass
    return g
