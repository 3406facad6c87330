"""Online adaptation of the sensor coupling: perturb, evaluate a trial, accept or reject.

A robot's life is a `lax.scan` over trials (epochs); pose and node values carry over
from trial to trial. All functions are single-robot; vmap outside (see `bnjax.grid`).
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from bnjax import robot
from bnjax.arena import Arena
from bnjax.constants import FOOTBOT, FootBot
from bnjax.network import BooleanNetwork
from bnjax.protocol import Protocol
from bnjax.robot import Params, State


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Life:
    """What the epoch scan carries for one robot (a pytree).

    Attributes:
      sim: the robot's `State` (never reset between trials).
      candidate: int32[S] coupling the next trial tests.
      best: int32[S] best coupling so far.
      best_fitness: float32[] its trial fitness.
      q: int32[] sensors moved to make `candidate` from `best` (0: unperturbed).
      key: uint32[2] raw key data for perturbations.
      epoch: int32[] trials done.
      last_start: `State` at the start of the most recent trial (for exact replays).
      last_coupling: int32[S] the coupling that trial tested.
    """

    sim: State
    candidate: jax.Array
    best: jax.Array
    best_fitness: jax.Array
    q: jax.Array
    key: jax.Array
    epoch: jax.Array
    last_start: State
    last_coupling: jax.Array


class Trial(NamedTuple):
    """One row of a life's history."""

    fitness: jax.Array  # float32[] trial fitness (mean of f)
    accepted: jax.Array  # bool[]
    q: jax.Array  # int32[] sensors moved for this trial's coupling (0: initial or retest)
    best_fitness: jax.Array  # float32[] best-so-far after this trial


def allowed_nodes(net: BooleanNetwork, exclude_outputs: bool) -> jax.Array:
    """bool[n]: nodes a sensor may be coupled to."""
    mask = jnp.ones((net.inputs.shape[-2],), bool)
    return mask.at[net.outputs].set(False) if exclude_outputs else mask


def _pick(key, mask):
    """A uniform random index where mask is true."""
    return jax.random.categorical(key, jnp.where(mask, 0.0, -jnp.inf)).astype(jnp.int32)


def initial_coupling(key, net: BooleanNetwork, protocol: Protocol, num_sensors: int = FOOTBOT.num_sensors):
    """int32[S]: identity, or S distinct random allowed nodes."""
    if protocol.initial_coupling == "identity":
        return jnp.arange(num_sensors, dtype=jnp.int32)
    mask = allowed_nodes(net, protocol.exclude_outputs)
    g = jax.random.gumbel(key, mask.shape)
    return jax.lax.top_k(jnp.where(mask, g, -jnp.inf), num_sensors)[1].astype(jnp.int32)


def perturb(key, coupling: jax.Array, net: BooleanNetwork, protocol: Protocol):
    """(coupling', q): move q ~ U{q_min..q_max} sensors per `protocol.perturbation`."""
    s = coupling.shape[0]
    n = net.inputs.shape[-2]
    kq, ks, kn = jax.random.split(key, 3)
    q = jax.random.randint(kq, (), protocol.q_min, protocol.q_max + 1)
    allowed = allowed_nodes(net, protocol.exclude_outputs)
    node_keys = jax.random.split(kn, protocol.q_max)
    if protocol.perturbation == "distinct_uncoupled":
        sensors = jax.random.permutation(ks, s)[: protocol.q_max]
    else:
        sensors = jax.random.randint(ks, (protocol.q_max,), 0, s)

    def body(i, c):
        if protocol.perturbation == "distinct_uncoupled":
            coupled = jnp.zeros((n,), bool).at[c].set(True)
            node = _pick(node_keys[i], allowed & ~coupled)
        else:
            node = _pick(node_keys[i], allowed)
        return jnp.where(i < q, c.at[sensors[i]].set(node), c)

    return jax.lax.fori_loop(0, protocol.q_max, body, coupling), q.astype(jnp.int32)


def random_pose(key, arena: Arena, bot: FootBot = FOOTBOT, tries: int = 64):
    """(x, y, heading): a uniform pose whose body clears every obstacle by 1 cm.

    Draws `tries` candidates in the bounding square of the box obstacles and keeps the
    first that is free (the paper arena's free fraction is ~0.6, so 64 tries miss with
    probability ~1e-26)."""
    from bnjax.physics import contacts

    kp, kh = jax.random.split(key)
    lo = arena.box_lo.min(axis=0) if arena.num_boxes else jnp.full((2,), -1.5)
    hi = arena.box_hi.max(axis=0) if arena.num_boxes else jnp.full((2,), 1.5)
    cand = jax.random.uniform(kp, (tries, 2), minval=lo, maxval=hi)

    def free(p):  # d is 0 (box) or negative (circle) when the centre is inside
        d, _ = contacts(p, arena)
        return jnp.all(d > bot.radius + 0.01)

    ok = jax.vmap(free)(cand)
    p = cand[jnp.argmax(ok)]
    return p[0], p[1], jax.random.uniform(kh, (), minval=-jnp.pi, maxval=jnp.pi)


def init_life(key, net: BooleanNetwork, arena: Arena, protocol: Protocol, bot: FootBot = FOOTBOT) -> Life:
    """A robot at the start of its life. `key` is the replica's life key."""
    k_sim, k_adapt, k_coupling, k_pose = jax.random.split(key, 4)
    pose = robot.START_POSE if protocol.start_pose == "fixed" else random_pose(k_pose, arena, bot)
    sim = robot.init_state(k_sim, net.inputs.shape[-2], pose, bot.num_sensors)
    c0 = initial_coupling(k_coupling, net, protocol, bot.num_sensors)
    return Life(
        sim=sim,
        candidate=c0,
        best=c0,
        best_fitness=jnp.float32(protocol.initial_best),
        q=jnp.int32(0),
        key=jax.random.key_data(k_adapt),
        epoch=jnp.int32(0),
        last_start=sim,
        last_coupling=c0,
    )


def decide(life: Life, f: jax.Array, sim: State, net: BooleanNetwork, protocol: Protocol) -> tuple[Life, Trial]:
    """The accept/reject step after a trial of `life.candidate` scored fitness f.

    Accept when f > best (or >= with acceptance "greater_equal"): best := candidate.
    The next candidate is the best itself after an acceptance when `protocol.retest`,
    else a perturbation of the best (a rejected candidate is thereby reverted).
    `sim` is the robot state after the trial.
    """
    if protocol.acceptance == "greater":
        accept = f > life.best_fitness
    else:
        accept = f >= life.best_fitness
    best = jnp.where(accept, life.candidate, life.best)
    best_f = jnp.where(accept, f, life.best_fitness)
    key, kp = jax.random.split(jax.random.wrap_key_data(life.key))
    perturbed, q = perturb(kp, best, net, protocol)
    keep = accept & protocol.retest
    new = Life(
        sim=sim,
        candidate=jnp.where(keep, best, perturbed),
        best=best,
        best_fitness=best_f,
        q=jnp.where(keep, 0, q).astype(jnp.int32),
        key=jax.random.key_data(key),
        epoch=life.epoch + 1,
        last_start=life.sim,
        last_coupling=life.candidate,
    )
    return new, Trial(f, accept, life.q, best_f)


def epoch(params: Params, life: Life, protocol: Protocol, bot: FootBot = FOOTBOT) -> tuple[Life, Trial]:
    """One trial: test `life.candidate` for T ticks, then `decide`.

    `params.coupling` is ignored (replaced by the candidate).
    """
    p = dataclasses.replace(params, coupling=life.candidate)
    sim, f, _ = robot._rollout(p, life.sim, protocol.ticks, False, bot)
    return decide(life, f, sim, params.network, protocol)


def live(params: Params, life: Life, protocol: Protocol, epochs: int, bot: FootBot = FOOTBOT):
    """`epochs` trials as a `lax.scan`. Returns (life, Trial of [epochs] arrays)."""
    return jax.lax.scan(lambda lf, _: epoch(params, lf, protocol, bot), life, None, length=epochs)


@partial(jax.jit, static_argnames=("protocol", "epochs", "bot"))
def live_batch(params: Params, life: Life, protocol: Protocol, epochs: int, bot: FootBot = FOOTBOT):
    """`live` vmapped over a leading batch axis of params and life."""
    return jax.vmap(lambda p, lf: live(p, lf, protocol, epochs, bot))(params, life)
