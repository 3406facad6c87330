"""Online adaptation: propose a genome, evaluate it for a trial, accept or reject.

A robot's life is a `lax.scan` over trials (epochs); pose and node values carry over
from trial to trial. What a proposal changes is the mechanism's (`bnjax.mechanisms`),
whether it is kept the acceptance's (`bnjax.acceptance`); this module is the loop that
ties them together. All functions are single-robot; vmap outside (see `bnjax.grid`).
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bnjax import robot
from bnjax.arena import Arena
from bnjax.constants import FOOTBOT, FootBot
from bnjax.mechanisms import initial_coupling
from bnjax.network import BooleanNetwork
from bnjax.protocol import Protocol
from bnjax.robot import Params, State


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Life:
    """What the epoch scan carries for one robot (a pytree).

    Attributes:
      sim: the robot's `State` (never reset between trials).
      candidate: genome (dict of arrays) the next trial tests.
      best: the current genome (greedy rules: the best so far).
      best_fitness: float32[] its trial fitness.
      q: int32[] elements changed to make `candidate` from `best` (0: unperturbed).
      key: uint32[2] raw key data for proposals (and annealed acceptance).
      epoch: int32[] trials done.
      last_start: `State` at the start of the most recent trial; last_candidate: the
        genome it tested (for exact replays).
      top_fitness: float32[] the best trial fitness of the life so far (starts at the
        initial best): the best-so-far every history reports.
      top_start, top_candidate, top_epoch: start state, genome and 0-based index of the
        trial that scored `top_fitness` (the first one to do so), for exact replays of a
        replica's best trial (the life's start and trial 0 while none beat the initial best).
      temperature: float32[] annealing temperature T0 (unused by greedy rules).
    """

    sim: State
    candidate: dict
    best: dict
    best_fitness: jax.Array
    q: jax.Array
    key: jax.Array
    epoch: jax.Array
    last_start: State
    last_candidate: dict
    top_fitness: jax.Array
    top_start: State
    top_candidate: dict
    top_epoch: jax.Array
    temperature: jax.Array


class Trial(NamedTuple):
    """One row of a life's history."""

    fitness: jax.Array  # float32[] trial fitness (mean of f)
    accepted: jax.Array  # bool[]
    q: jax.Array  # int32[] elements changed for this trial's genome (0: initial or retest)
    best_fitness: jax.Array  # float32[] best-so-far after this trial


#: Random start poses: uniform candidates drawn per robot (`random_pose_found`; the
#: robots of one arena too, `swarm.random_poses`).
POSE_TRIES = 64


def random_pose(key, arena: Arena, bot: FootBot = FOOTBOT, tries: int = POSE_TRIES):
    """(x, y, heading): a uniform pose whose body clears every obstacle by 1 cm (the
    pose of `random_pose_found`, which also says whether one was found)."""
    return random_pose_found(key, arena, bot, tries)[0]


def random_pose_found(key, arena: Arena, bot: FootBot = FOOTBOT, tries: int = POSE_TRIES):
    """((x, y, heading), found bool[]): the first of `tries` uniform candidates in the
    bounding box of the obstacles (`arena.bounding_box`: boxes and circles) whose body
    clears every obstacle by 1 cm, and a uniform heading. found is False when no
    candidate does; the pose is then candidate 0, which overlaps an obstacle, and the
    caller must refuse it (`grid.make_batch` does). The paper arena's free fraction is
    ~0.6, so 64 tries miss with probability ~1e-26; `bnjax.config` refuses arenas with
    under 2% free, where 64 tries miss with probability up to 0.98**64 = 0.27."""
    from bnjax.arena import bounding_box
    from bnjax.physics import contacts

    kp, kh = jax.random.split(key)
    lo, hi = bounding_box(arena)
    cand = jax.random.uniform(kp, (tries, 2), minval=lo, maxval=hi)

    def free(p):  # d is 0 (box) or negative (circle) when the centre is inside
        d, _ = contacts(p, arena)
        return jnp.all(d > bot.radius + 0.01)

    ok = jax.vmap(free)(cand)
    p = cand[jnp.argmax(ok)]
    return (p[0], p[1], jax.random.uniform(kh, (), minval=-jnp.pi, maxval=jnp.pi)), jnp.any(ok)


def init_life(key, net: BooleanNetwork, arena: Arena, protocol: Protocol, bot: FootBot = FOOTBOT,
              initial_best=-math.inf, temperature=0.0) -> tuple[Life, jax.Array]:
    """A robot at the start of its life: (Life, the initial sensor coupling int32[S]).

    `key` is the replica's life key; initial_best and temperature may be traced. The
    robot's state is a `robot.State` or, with `protocol.physics` "dynamics2d", a
    `robot.SolverState` at rest at the start pose in `arena`; the keys drawn are the same
    either way (the same networks, couplings, poses and streams: a paired design)."""
    return init_life_placed(key, net, arena, protocol, bot, initial_best, temperature)[:2]


def init_life_placed(key, net: BooleanNetwork, arena: Arena, protocol: Protocol, bot: FootBot = FOOTBOT,
                     initial_best=-math.inf, temperature=0.0) -> tuple[Life, jax.Array, jax.Array | None]:
    """`init_life`'s (Life, initial coupling) and, with random start poses, placed bool[]:
    whether the pose was found (`random_pose_found`; False: it overlaps an obstacle and the
    caller must refuse it, as `grid.make_batch` does); None with a fixed pose.

    Concrete initial_best and temperature are checked as the config checks
    protocol.initial_best (a finite number or -inf) and protocol.temperature (finite, >= 0)."""
    _check_life_scalars(initial_best, temperature)
    k_sim, k_adapt, k_coupling, k_pose = life_keys(key)
    if protocol.start_pose == "fixed":
        pose, placed = protocol.start, None
    else:
        pose, placed = random_pose_found(k_pose, arena, bot)
    sim = robot.init_state(k_sim, net.inputs.shape[-2], pose, bot.num_sensors, protocol.physics, arena)
    return (*fresh_life(k_adapt, k_coupling, net, sim, protocol, bot, initial_best, temperature), placed)


def _check_life_scalars(initial_best, temperature) -> None:
    for name, v, ok, what in (
            ("initial_best", initial_best, lambda x: math.isfinite(x) or x == -math.inf, "a finite number or -inf"),
            ("temperature", temperature, lambda x: math.isfinite(x) and x >= 0, "a finite number >= 0")):
        if isinstance(v, jax.core.Tracer) or np.ndim(v) != 0:
            continue
        if isinstance(v, bool) or not ok(float(v)):
            raise ValueError(f"{name} = {v!r}: must be {what}")


def check_epochs(epochs) -> None:
    """ValueError unless `epochs` (trials a `live` scan runs, static) is an integer >= 0."""
    if isinstance(epochs, bool) or not isinstance(epochs, (int, np.integer)) or epochs < 0:
        raise ValueError(f"epochs = {epochs!r}: must be an integer >= 0 (trials to run)")


def life_keys(key) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """(k_sim, k_adapt, k_coupling, k_pose): the four keys a life key splits into (the
    noise stream, the proposals, the initial coupling, a random start pose)."""
    return tuple(jax.random.split(key, 4))


def fresh_life(k_adapt, k_coupling, net: BooleanNetwork, sim, protocol: Protocol, bot: FootBot = FOOTBOT,
               initial_best=-math.inf, temperature=0.0) -> tuple[Life, jax.Array]:
    """(Life, initial coupling int32[S]) of a robot whose start state is `sim` (None for a
    robot of a `bnjax.swarm` arena, whose state the arena holds)."""
    c0 = initial_coupling(k_coupling, net, protocol.initial_coupling, protocol.coupling_excludes_outputs,
                          bot.num_sensors)
    g0 = protocol.mechanism.init(net, c0)
    best0 = jnp.asarray(initial_best, jnp.float32)
    life = Life(sim=sim, candidate=g0, best=g0, best_fitness=best0, q=jnp.int32(0), key=jax.random.key_data(k_adapt),
                epoch=jnp.int32(0), last_start=sim, last_candidate=g0, top_fitness=best0, top_start=sim,
                top_candidate=g0, top_epoch=jnp.int32(0), temperature=jnp.asarray(temperature, jnp.float32))
    return life, c0


def _where(c, a, b):
    return jax.tree.map(lambda x, y: jnp.where(c, x, y), a, b)


def _propose(mechanism, key, best, params):
    """mechanism.propose(key, best, params), with its result's form checked as it is traced
    (no cost at run time): (candidate, changed), the candidate a genome of the same
    structure, shapes and dtypes as `best`, changed a scalar. A mechanism of a user's that
    breaks this is named here, not in lax.scan's carry message or an unpacking error."""
    out = mechanism.propose(key, best, params)
    where = f"mechanism.propose of {mechanism!r}"
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ValueError(f"{where} returned a {type(out).__name__}: it must return (candidate, changed), the "
                         f"candidate genome and the number of elements changed (an integer scalar)")
    proposed, q = out
    if jax.tree.structure(proposed) != jax.tree.structure(best):
        raise ValueError(f"{where} returned a candidate of structure {jax.tree.structure(proposed)}; the "
                         f"genome's (mechanism.init) is {jax.tree.structure(best)}")
    for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(best), jax.tree.leaves(proposed)):
        if jnp.shape(x) != jnp.shape(y) or jnp.result_type(x) != jnp.result_type(y):
            raise ValueError(f"{where} returned candidate{jax.tree_util.keystr(path)} as "
                             f"{jnp.result_type(y)}{list(jnp.shape(y))}; the genome's is "
                             f"{jnp.result_type(x)}{list(jnp.shape(x))}")
    if jnp.shape(q) != ():
        raise ValueError(f"{where} returned changed of shape {jnp.shape(q)}: it must be a scalar (the number of "
                         f"elements the proposal changed)")
    return proposed, q


def decide(life: Life, f: jax.Array, sim: State, params: Params, protocol: Protocol) -> tuple[Life, Trial]:
    """The accept/reject step after a trial of `life.candidate` scored fitness f.

    If accepted (`protocol.acceptance`): best := candidate. The next candidate is the
    best itself after an acceptance when `protocol.retest`, else the mechanism's proposal
    from the best (a rejected candidate is thereby reverted). `sim` is the robot state
    after the trial; `params` the robot's base params (before the genome is applied).
    """
    key, kp = jax.random.split(jax.random.wrap_key_data(life.key))
    ka = None
    if protocol.acceptance.needs_key:
        kp, ka = jax.random.split(kp)
    accept = protocol.acceptance.accept(ka, f, life.best_fitness, life.temperature, life.epoch)
    best = _where(accept, life.candidate, life.best)
    best_f = jnp.where(accept, f, life.best_fitness)
    proposed, q = _propose(protocol.mechanism, kp, best, params)
    # retest after an improvement (the released controller's `efv > best_efv` branch); for
    # the strict rule that is every acceptance. An accepted tie or worse candidate (>= or
    # annealing) is not retested: with retest, a robot scoring 0 against a best of 0 would
    # otherwise accept and retest the same genome for the rest of its life.
    keep = accept & (f > life.best_fitness) & protocol.retest
    top = f > life.top_fitness
    new = Life(
        sim=sim,
        candidate=_where(keep, best, proposed),
        best=best,
        best_fitness=best_f,
        q=jnp.where(keep, 0, q).astype(jnp.int32),
        key=jax.random.key_data(key),
        epoch=life.epoch + 1,
        last_start=life.sim,
        last_candidate=life.candidate,
        top_fitness=jnp.where(top, f, life.top_fitness),
        top_start=_where(top, life.sim, life.top_start),
        top_candidate=_where(top, life.candidate, life.top_candidate),
        top_epoch=jnp.where(top, life.epoch, life.top_epoch),
        temperature=life.temperature,
    )
    return new, Trial(f, accept, life.q, new.top_fitness)


def trial_params(params: Params, genome: dict, protocol: Protocol) -> Params:
    """The Params a trial of `genome` runs (the mechanism applied to the base params)."""
    return protocol.mechanism.apply(genome, params)


def epoch(params: Params, life: Life, protocol: Protocol, bot: FootBot = FOOTBOT) -> tuple[Life, Trial]:
    """One trial: test `life.candidate` for T ticks, then `decide`.

    `params` are the robot's base params (network and initial coupling); the genome is
    applied on top of them for the trial.
    """
    p = trial_params(params, life.candidate, protocol)
    sim, f, _ = robot._rollout(p, life.sim, protocol.ticks, False, bot)
    return decide(life, f, sim, params, protocol)


def live(params: Params, life: Life, protocol: Protocol, epochs: int, bot: FootBot = FOOTBOT):
    """`epochs` trials as a `lax.scan` (epochs: an integer >= 0, static). Returns (life,
    Trial of [epochs] arrays)."""
    check_epochs(epochs)
    return jax.lax.scan(lambda lf, _: epoch(params, lf, protocol, bot), life, None, length=epochs)


@partial(jax.jit, static_argnames=("protocol", "epochs", "bot"))
def live_batch(params: Params, life: Life, protocol: Protocol, epochs: int, bot: FootBot = FOOTBOT):
    """`live` vmapped over a leading batch axis of params and life."""
    return jax.vmap(lambda p, lf: live(p, lf, protocol, epochs, bot))(params, life)
