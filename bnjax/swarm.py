"""Several robots in one arena (config field `robot.count` = M > 1; MODEL.md "Several
robots"), on ARGoS's dynamics2d solver.

Every robot follows the single-robot rules of `bnjax.robot`, and they share each tick:
  1. every robot's control step (overwrite with its previous bits, synchronous update,
     new command), vmapped over the M robots;
  2. one `dynamics2d.tick` of the arena's `World` of M robots with all M commands (the
     robots push each other; contacts in `dynamics2d`'s fixed contact order);
  3. every robot's 24 readings at the post-physics poses: the arena's obstacles (the
     boxes near it, exactly as for one robot) and every other robot's two circles, its
     base and its gripper's sensor circle (`dynamics2d.ray_circles`), never its own;
     entering hits only; each robot's own noise stream;
  4. every robot's fitness term with its own wheel bits.
A tick costs O(M) per robot: every robot tests its rays against the 2 (M - 1) circles of
the others (`robots_hits`, one [M, S] loop over the circles; an exact cull of far robots
would keep the ~9 whose centres can lie within 0.28 m, so it pays only beyond M of about
10) and the solver has one slot per robot pair ((M - 1) / 2 per robot). Measured in
docs/model.md ("Several robots in one arena").

Each robot has its own network, coupling, node values, noise stream and adaptation: a
trial runs all M candidates at once (trial boundaries shared), then each robot accepts
or rejects its own candidate on its own trial fitness (`adaptation.decide`, vmapped).
The arena keeps, besides, the start state and the M genomes of its best trial (the
highest mean trial fitness of its robots) for exact replays (`bnjax report` draws it).

Keys (`bnjax.grid`): robot r of an arena has key fold_in(arena key, r) and splits it as
one robot does (network, then life: noise stream, proposals, coupling, start pose), so
an arena's robots are independent replicas of the single-robot experiment and a robot
keeps its key, network and coupling when robots are added after it (its trajectory then
changes through their interaction).

Start poses: listed (`Protocol.starts`, one (x, y, heading) per robot), or drawn in turn
(`random_poses`): robot r takes the first of its 64 uniform candidates whose body clears
every obstacle by 1 cm (as one robot's random pose) and whose centre is more than 2R from
every robot placed before it (MODEL.md's clearance).

Robot order: the results do not depend on the order robots are listed while no two
robots touch (each robot's contacts are solved in its own obstacles' order and a reading
is a minimum over circles: permuting the robots permutes every number exactly). When two
robots touch, their contact is solved at the lower-numbered robot's place in the contact
order (`dynamics2d.contact_order`), and the ten Gauss-Seidel iterations then converge to
a different last bit: permuted robots agree to the solver's convergence, not exactly.

Kernels are for one arena; vmap outside for a batch of arenas (as `bnjax.grid` does).
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bnjax import adaptation, dynamics2d, robot, sensing
from bnjax import network as bn
from bnjax.adaptation import Life
from bnjax.arena import Arena
from bnjax.constants import CONTACT_SLACK, FOOTBOT, FootBot
from bnjax.protocol import Protocol
from bnjax.robot import Params, State

#: Random start poses: candidates drawn per robot (as `adaptation.random_pose`).
POSE_TRIES = adaptation.POSE_TRIES
#: The clearance (m) of a random start pose from every obstacle's surface.
OBSTACLE_CLEARANCE = 0.01


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SwarmState:
    """M robots in one arena (a pytree; vmap over a leading batch axis of arenas).

    Attributes:
      robots: `robot.State` with a leading M axis (nodes uint8[M, n], bits uint8[M, S],
        wheels uint8[M, 2], key uint32[M, 2], ...); its pose and velocity fields mirror
        the world's bases after every tick (the solver never reads them).
      world: the `dynamics2d.World` of the M robots, the authority on the bodies.
    """

    robots: State
    world: dynamics2d.World

    @property
    def count(self) -> int:
        return self.world.angle.shape[-1]


def arena_of(params: Params) -> Arena:
    """The arena of a swarm's params (every robot's `Params.arena` is the same: robot 0's)."""
    return jax.tree.map(lambda x: x[0], params.arena)


def _pose_rows(poses) -> np.ndarray:
    """float64[M, 3] of Python or NumPy poses, refused unless M >= 1 and all finite."""
    p = np.asarray(poses, np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
        raise ValueError(f"poses has shape {np.shape(poses)}: give [M, 3] start poses (x, y, heading), M >= 1")
    bad = np.flatnonzero(~np.isfinite(p).all(1))
    if bad.size:
        raise ValueError(f"poses[{int(bad[0])}] = {p[bad[0]].tolist()}: x, y and heading must be finite")
    return p


def check_poses(poses, arena: Arena, bot: FootBot = FOOTBOT) -> None:
    """Raise ValueError for placed start poses float[M, 3] (Python or NumPy numbers, a
    life's start) that are not finite, lie outside the obstacles' bounding box or overlap
    an obstacle by more than 1 mm (each as `robot.check_pose` refuses a placed robot's), or
    whose bodies overlap one another's by more than 1 mm (`CONTACT_SLACK`). A config's
    poses pass: `bnjax.config` asks more of them (clear of every obstacle, centres more
    than 2R apart). `init_life` checks its fixed poses so; `init_state` only that they are
    finite, since it also places robots where a run left them (an export's last trial)."""
    from types import SimpleNamespace

    p = _pose_rows(poses)
    for i, (x, y, h) in enumerate(p):
        placed = SimpleNamespace(pos=np.array([x, y]), pos_lo=np.zeros(2), heading=h, primed=False)
        try:
            robot.check_pose(placed, arena, bot)
        except ValueError as e:
            raise ValueError(f"poses[{i}]: {e}") from None
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            gap = math.hypot(p[i, 0] - p[j, 0], p[i, 1] - p[j, 1]) - 2 * bot.radius
            if gap < -CONTACT_SLACK:
                raise ValueError(f"poses[{i}] and poses[{j}]: the two bodies (radius {bot.radius} m) overlap by "
                                 f"{-gap:.4g} m, more than 1 mm")


def init_state(keys: jax.Array, n: int, poses, arena: Arena, num_sensors: int = FOOTBOT.num_sensors) -> SwarmState:
    """M robots at the start of a life: all nodes 0, at rest at `poses` in a fresh world.

    Args:
      keys: [M] the robots' noise-stream keys (typed keys or raw key data).
      poses: float[M, 3] (x, y, heading) (m, rad): Python or NumPy numbers (split exactly
        into float32 pairs, as `robot.init_state`, and refused unless finite) or a JAX
        array (taken as given). Where they may lie is `check_poses`'s, at a life's start.
    """
    if not isinstance(poses, jax.Array):
        _pose_rows(poses)
    world = dynamics2d.init(poses, arena)
    m = world.angle.shape[0]
    if keys.shape[:1] != (m,):
        raise ValueError(f"keys has shape {keys.shape}: give one key per robot ({m} poses)")
    keys = jax.random.key_data(keys) if jnp.issubdtype(keys.dtype, jax.dtypes.prng_key) else keys
    robots = State(nodes=jnp.zeros((m, n), jnp.uint8), pos=world.pos, pos_lo=world.pos_lo, heading=world.angle,
                   heading_lo=world.angle_lo, vel=jnp.zeros((m, 3), jnp.float32),
                   wheels=jnp.zeros((m, 2), jnp.uint8), bits=jnp.zeros((m, num_sensors), jnp.uint8),
                   primed=jnp.zeros((m,), bool), key=keys.astype(jnp.uint32))
    return SwarmState(robots=robots, world=world)


# --------------------------------------------------------------------------- sensing
def robot_hits(pos: jax.Array, heading: jax.Array, centres: jax.Array, radii: jax.Array, own: int | jax.Array,
               bot: FootBot = FOOTBOT) -> jax.Array:
    """float32[S] entering hit distance of one robot's rays on the other robots' circles
    (inf where none is entered), from the ray starts of `sensing.hit_distances`.

    Args:
      pos, heading: the robot's pose (float32[2], float32[]).
      centres: float32[M, C, 2] every robot's circles; radii: float32[C].
      own: the robot's index (its own circles are never seen).
    """
    d = sensing.ray_directions(heading, bot)
    ox = pos[0] + bot.radius * d[:, 0]
    oy = pos[1] + bot.radius * d[:, 1]
    o = jnp.stack([ox, oy], axis=-1)
    m, c = centres.shape[:2]
    t = sensing.ray_circle(o[:, None], d[:, None], centres.reshape(m * c, 2)[None], jnp.tile(radii, m)[None])
    mine = (jnp.arange(m * c) // c) == own
    return jnp.where(mine[None], jnp.inf, t).min(axis=-1)


def robots_hits(pos: jax.Array, heading: jax.Array, centres: jax.Array, radii: jax.Array,
                bot: FootBot = FOOTBOT) -> jax.Array:
    """float32[M, S] `robot_hits` of every robot at once (the fast form, equal to it:
    tests/test_swarm.py): a Python loop over the M C circles of [M, S]-shaped ray tests,
    the ray axis innermost (x and y apart, no size-2 axis), each robot's own circles
    skipped by a static mask, then a running minimum (exact, in any order).

    vmap of `robot_hits` over robots broadcasts [S, M C, 2] per robot and reduces the
    size-2 and size-M C axes innermost: at M = 8 (100 arenas, one core) the robots' part
    of the readings took 5.4 us a robot-tick that way, and the whole readings 6.3 us
    against 0.44 us in this form (docs/model.md; scripts/solver_cost.py measures the
    whole tick).

    Args: pos float32[M, 2], heading float32[M]; centres float32[M, C, 2], radii float32[C].
    """
    d = jax.vmap(lambda h: sensing.ray_directions(h, bot))(heading)  # [M, S, 2]
    dx, dy = d[..., 0], d[..., 1]
    ox = pos[:, 0:1] + bot.radius * dx
    oy = pos[:, 1:2] + bot.radius * dy
    m, c = centres.shape[:2]
    rows = np.arange(m)[:, None]
    t = jnp.full(dx.shape, jnp.inf, jnp.float32)
    for j in range(m):
        for k in range(c):
            hit = sensing.ray_circle_xy(ox, oy, dx, dy, centres[j, k, 0], centres[j, k, 1], radii[k])
            t = jnp.minimum(t, jnp.where(rows != j, hit, jnp.inf))
    return t


def readings(world: dynamics2d.World, arenas: Arena, bot: FootBot = FOOTBOT, plain: bool = False) -> jax.Array:
    """float32[M, S] noise-free readings of every robot at the world's poses: the arena's
    obstacles (`arenas`: per robot, e.g. its nearby boxes; a leading M axis) and the other
    robots' base and gripper circles (`robots_hits`; `plain` (static): `robot_hits`
    vmapped over the robots, the form it is tested against)."""
    centres, radii = dynamics2d.ray_circles(world, bot)
    m = world.angle.shape[0]
    t = jax.vmap(lambda p, h, a: sensing.hit_distances(p, h, a, bot))(world.pos, world.angle, arenas)
    if m > 1:
        if plain:
            others = jax.vmap(lambda i, p, h: robot_hits(p, h, centres, radii, i, bot))(
                jnp.arange(m), world.pos, world.angle)
        else:
            others = robots_hits(world.pos, world.angle, centres, radii, bot)
        t = jnp.minimum(t, others)
    return sensing.reading_from_distance(t, bot)


# --------------------------------------------------------------------------- a tick
class Tick(NamedTuple):
    """What one tick records (a trajectory): `robot.Tick`'s fields per robot [M, ...], and
    the arena's measures of the tick."""

    pos: jax.Array  # float32[M, 2]
    heading: jax.Array  # float32[M]
    readings: jax.Array  # float32[M, S]
    bits: jax.Array  # uint8[M, S]
    wheels: jax.Array  # uint8[M, 2]
    fitness: jax.Array  # float32[M]
    contacts: jax.Array  # int32[] robot pairs whose bases touch after the tick
    clearance: jax.Array  # float32[] mean over robots of the gap to the nearest other base (m)


def measures(world: dynamics2d.World, bot: FootBot = FOOTBOT) -> tuple[jax.Array, jax.Array]:
    """(robot pairs whose bases touch, int32[]; mean over robots of the distance from
    its base's surface to the nearest other base's surface, float32[] m; negative in
    contact) at the world's poses. For one robot: (0, 0)."""
    m = world.angle.shape[0]
    if m < 2:
        return jnp.int32(0), jnp.float32(0.0)
    p = world.pos
    diff = p[:, None, :] - p[None, :, :]
    gap = jnp.sqrt(jnp.sum(diff * diff, axis=-1)) - 2 * bot.radius
    upper = np.triu(np.ones((m, m), bool), 1)
    touching = jnp.sum(jnp.where(upper, gap < 0, False)).astype(jnp.int32)
    nearest = jnp.where(np.eye(m, dtype=bool), jnp.inf, gap).min(axis=1)
    return touching, jnp.mean(nearest)


def _move_and_sense(params: Params, state: SwarmState, widx, inputs_t, bot: FootBot):
    """Steps 1-3 of a tick for every robot, without binarising: (state still holding the
    old bits, the noisy readings float32[M, S])."""
    nodes, wheels = jax.vmap(robot.control)(params, state.robots, widx, inputs_t)
    arena = arena_of(params)
    near = jax.vmap(lambda p: arena.nearby(p, robot.solver_reach(bot)))(state.robots.pos)
    on = wheels.astype(jnp.float32)
    scale = params.wheel_speed / bot.wheel_speed if bot.wheel_speed > 0 else jnp.zeros_like(params.wheel_speed)
    world = dynamics2d.tick(state.world, on * scale[:, None], arena, bot, dynamics2d.DYNAMICS2D)

    keys, r = jax.vmap(lambda k, x, lv: sensing.noise_step(k, x, lv, params.noise_stream))(
        state.robots.key, readings(world, near, bot), params.noise)
    m = world.angle.shape[0]
    robots = State(nodes=nodes, pos=world.pos, pos_lo=world.pos_lo, heading=world.angle, heading_lo=world.angle_lo,
                   vel=dynamics2d.velocities(world), wheels=wheels, bits=state.robots.bits,
                   primed=jnp.ones((m,), bool), key=keys)
    return SwarmState(robots=robots, world=world), r


def _binarise(r, params: Params, bot: FootBot):
    return jax.vmap(lambda x, d, th: sensing.binarise(x, d, bot, th))(r, params.dual, params.threshold)


def _fitness(r, wheels, params: Params):
    return jax.vmap(robot.fitness_term)(r, wheels, params.saturation)


def _prepare(params: Params, state: SwarmState):
    n = state.robots.nodes.shape[-1]
    widx = jax.vmap(lambda c: robot.write_index(c, n))(params.coupling)
    inputs_t = jax.vmap(bn.planar_inputs)(params.network)
    return widx, inputs_t


def tick(params: Params, state: SwarmState, bot: FootBot = FOOTBOT):
    """One control tick of every robot (see module doc). Returns (state, Tick).

    params: the M robots' `robot.Params` (a leading M axis; every robot's arena the same)."""
    widx, inputs_t = _prepare(params, state)
    return _tick_prepared(params, state, widx, inputs_t, bot)


def _rollout(params: Params, state: SwarmState, ticks: int, record: bool = False, bot: FootBot = FOOTBOT):
    """`ticks` ticks with fixed couplings (one trial) as a `lax.scan`.

    Returns (state, fitness float32[M] (each robot's mean f over the ticks), measures
    (robot-robot contacts summed over the ticks int32[], mean clearance float32[] m),
    trajectory: a `Tick` with a leading T axis, or None)."""
    widx, inputs_t = _prepare(params, state)

    if record:
        def body(carry, _):
            st, fsum = carry
            st, rec = _tick_prepared(params, st, widx, inputs_t, bot)
            return (st, fsum + rec.fitness), rec

        m = state.count
        (state, fsum), traj = jax.lax.scan(body, (state, jnp.zeros((m,), jnp.float32)), None, length=ticks)
        return state, fsum / ticks, (jnp.sum(traj.contacts), jnp.mean(traj.clearance)), traj

    # the fast form of `robot._rollout`: readings carried to the next iteration
    def fast_body(carry, t):
        st, r_prev, fsum, csum, gsum = carry
        first = t == 0
        bits = jnp.where(first, st.robots.bits, _binarise(r_prev, params, bot))
        fsum = fsum + jnp.where(first, 0.0, _fitness(r_prev, st.robots.wheels, params))
        st = dataclasses.replace(st, robots=dataclasses.replace(st.robots, bits=bits))
        st, r = _move_and_sense(params, st, widx, inputs_t, bot)
        contacts, clearance = measures(st.world, bot)
        return (st, r, fsum, csum + contacts, gsum + clearance), None

    m = state.count
    r0 = jnp.zeros(state.robots.bits.shape, jnp.float32)
    init = (state, r0, jnp.zeros((m,), jnp.float32), jnp.int32(0), jnp.float32(0.0))
    (state, r, fsum, csum, gsum), _ = jax.lax.scan(fast_body, init, jnp.arange(ticks))
    fsum = fsum + _fitness(r, state.robots.wheels, params)
    state = dataclasses.replace(state, robots=dataclasses.replace(state.robots, bits=_binarise(r, params, bot)))
    return state, fsum / ticks, (csum, gsum / ticks), None


def _tick_prepared(params, state, widx, inputs_t, bot):
    new, r = _move_and_sense(params, state, widx, inputs_t, bot)
    bits = _binarise(r, params, bot)
    f = _fitness(r, new.robots.wheels, params)
    new = dataclasses.replace(new, robots=dataclasses.replace(new.robots, bits=bits))
    contacts, clearance = measures(new.world, bot)
    return new, Tick(new.robots.pos, new.robots.heading, r, bits, new.robots.wheels, f, contacts, clearance)


@partial(jax.jit, static_argnames=("ticks", "record", "bot"))
def _rollout_jit(params, state, ticks, record, bot):
    return _rollout(params, state, ticks, record, bot)


def rollout(params: Params, state: SwarmState, ticks: int, record: bool = False, bot: FootBot = FOOTBOT):
    """One trial of every robot with fixed couplings (jitted): (state, fitness float32[M],
    (contacts int32[], clearance float32[]), trajectory `Tick` [T, ...] or None).

    Raises ValueError for ticks that are not a positive integer, or (concrete values) a
    robot's coupling, noise, saturation, threshold or wheel speed out of range."""
    if isinstance(ticks, bool) or not isinstance(ticks, (int, np.integer)) or ticks < 1:
        raise ValueError(f"ticks = {ticks!r}: must be an integer >= 1")
    if not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((params, state))):
        for i in range(state.count):
            p = jax.tree.map(lambda x, i=i: x[i], params)
            robot.make_params(p.network, p.arena, p.coupling, p.dual, p.noise, p.saturation, p.threshold,
                              p.wheel_speed, bot)
    return _rollout_jit(params, state, int(ticks), record, bot)


# --------------------------------------------------------------------------- start poses
def random_poses(keys: jax.Array, arena: Arena, bot: FootBot = FOOTBOT, tries: int = POSE_TRIES):
    """(poses float32[M, 3], placed bool[M]): robot r's pose is the first of its `tries`
    uniform candidates (drawn from keys[r] as `adaptation.random_pose` draws them) whose
    body clears every obstacle by 1 cm and whose centre lies more than 2R from every
    robot placed before it; placed[r] is False when none of its candidates does (its pose
    is then a candidate that overlaps: the caller must refuse the batch)."""
    from bnjax.arena import bounding_box
    from bnjax.physics import contacts

    m = keys.shape[0]
    lo, hi = bounding_box(arena)

    def candidates(key):
        kp, kh = jax.random.split(key)
        cand = jax.random.uniform(kp, (tries, 2), minval=lo, maxval=hi)
        return cand, jax.random.uniform(kh, (), minval=-jnp.pi, maxval=jnp.pi)

    cands, headings = jax.vmap(candidates)(keys)
    clear = jax.vmap(jax.vmap(lambda p: jnp.all(contacts(p, arena)[0] > bot.radius + OBSTACLE_CLEARANCE)))(cands)
    placed_pos = jnp.zeros((m, 2), jnp.float32)
    placed = []
    for r in range(m):  # static: robot r sees robots 0 .. r-1
        if r:
            d = jnp.sqrt(jnp.sum((cands[r][:, None, :] - placed_pos[None, :r]) ** 2, axis=-1))
            free = clear[r] & jnp.all(d > 2 * bot.radius, axis=1)
        else:
            free = clear[r]
        placed_pos = placed_pos.at[r].set(cands[r][jnp.argmax(free)])
        placed.append(jnp.any(free))
    return jnp.concatenate([placed_pos, headings[:, None]], axis=1), jnp.stack(placed)


# --------------------------------------------------------------------------- adaptation
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SwarmLife:
    """What the epoch scan carries for one arena of M robots (a pytree).

    Attributes:
      robots: the robots' `adaptation.Life`, a leading M axis, without states (their
        sim, last_start and top_start are None: the arena holds one state for all):
        genomes, best fitness, proposal keys, epoch, best-so-far (`top_fitness`) per robot.
      sim: the arena's `SwarmState` (never reset between trials).
      last_start: the state at the start of the most recent trial.
      top_start, top_candidate: start state and the M genomes of the arena's best trial
        (the highest mean trial fitness of its robots; the first to score it), for exact
        replays; top_fitness float32[] that mean (starts at the robots' mean initial
        best), top_epoch int32[] that trial's 0-based index.
    `best`, `candidate` and `last_candidate` read the robots' (the field names
    `bnjax.rundir`'s final.npz uses for one robot).
    """

    robots: Life
    sim: SwarmState
    last_start: SwarmState
    top_start: SwarmState
    top_candidate: dict
    top_fitness: jax.Array
    top_epoch: jax.Array

    @property
    def best(self):
        return self.robots.best

    @property
    def candidate(self):
        return self.robots.candidate

    @property
    def last_candidate(self):
        return self.robots.last_candidate


class SwarmTrial(NamedTuple):
    """One row of an arena's history: `adaptation.Trial`'s fields per robot [M], and the
    arena's measures of the trial."""

    fitness: jax.Array  # float32[M]
    accepted: jax.Array  # bool[M]
    q: jax.Array  # int32[M]
    best_fitness: jax.Array  # float32[M] each robot's best-so-far
    contacts: jax.Array  # int32[] robot-robot contacts, summed over the trial's ticks (pair-ticks)
    clearance: jax.Array  # float32[] mean over ticks and robots of the gap to the nearest other base (m)


def init_life(keys: jax.Array, nets, arena: Arena, protocol: Protocol, bot: FootBot = FOOTBOT,
              initial_best=-math.inf, temperature=0.0):
    """An arena of M robots at the start of their lives: (SwarmLife, initial couplings
    int32[M, S], placed bool[M]).

    keys: [M] the robots' life keys; nets: their networks (a leading M axis);
    initial_best, temperature: scalars shared by the robots (may be traced). `placed` is
    all True for listed poses; for random ones, False where a robot found no free pose."""
    adaptation._check_life_scalars(initial_best, temperature)
    m = keys.shape[0]
    if m != protocol.robots:
        raise ValueError(f"keys has shape {keys.shape}: give one life key per robot (protocol.robots = "
                         f"{protocol.robots})")
    if nets.inputs.shape[:1] != (m,):
        raise ValueError(f"nets.inputs has shape {nets.inputs.shape}: give one network per robot, a leading "
                         f"axis of {m}")
    k_sim, k_adapt, k_coupling, k_pose = jax.vmap(adaptation.life_keys)(keys)
    if protocol.start_pose == "fixed":
        poses, placed = np.asarray(protocol.starts, np.float64), jnp.ones((m,), bool)
        if not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(arena)):
            check_poses(poses, arena, bot)  # (a traced arena: the grid's, whose config checked them)
    else:
        poses, placed = random_poses(k_pose, arena, bot)
    sim = init_state(k_sim, nets.inputs.shape[-2], poses, arena, bot.num_sensors)
    lives, c0 = jax.vmap(lambda ka, kc, net: adaptation.fresh_life(ka, kc, net, None, protocol, bot, initial_best,
                                                                    temperature))(k_adapt, k_coupling, nets)
    life = SwarmLife(robots=lives, sim=sim, last_start=sim, top_start=sim, top_candidate=lives.candidate,
                     top_fitness=jnp.mean(lives.top_fitness), top_epoch=jnp.int32(0))
    return life, c0, placed


def decide(life: SwarmLife, f: jax.Array, meas, sim: SwarmState, params: Params, protocol: Protocol):
    """Every robot's accept/reject step after a trial (`adaptation.decide`, each on its own
    fitness f[M] and keys), and the arena's best trial. Returns (SwarmLife, SwarmTrial)."""
    robots, trial = jax.vmap(lambda lf, fi, p: adaptation.decide(lf, fi, None, p, protocol))(life.robots, f, params)
    mean = jnp.mean(f)
    top = mean > life.top_fitness
    new = SwarmLife(robots=robots, sim=sim, last_start=life.sim,
                    top_start=adaptation._where(top, life.sim, life.top_start),
                    top_candidate=adaptation._where(top, life.robots.candidate, life.top_candidate),
                    top_fitness=jnp.where(top, mean, life.top_fitness),
                    top_epoch=jnp.where(top, life.robots.epoch[0], life.top_epoch))
    return new, SwarmTrial(*trial, meas[0], meas[1])


def trial_params(params: Params, genomes: dict, protocol: Protocol) -> Params:
    """Every robot's trial params (its genome applied to its base params)."""
    return jax.vmap(lambda p, g: adaptation.trial_params(p, g, protocol))(params, genomes)


def epoch(params: Params, life: SwarmLife, protocol: Protocol, bot: FootBot = FOOTBOT):
    """One trial of every robot's candidate, then `decide`."""
    p = trial_params(params, life.robots.candidate, protocol)
    sim, f, meas, _ = _rollout(p, life.sim, protocol.ticks, False, bot)
    return decide(life, f, meas, sim, params, protocol)


def live(params: Params, life: SwarmLife, protocol: Protocol, epochs: int, bot: FootBot = FOOTBOT):
    """`epochs` trials as a `lax.scan` (an integer >= 0, static). Returns (SwarmLife,
    SwarmTrial of [epochs, ...])."""
    adaptation.check_epochs(epochs)
    return jax.lax.scan(lambda lf, _: epoch(params, lf, protocol, bot), life, None, length=epochs)


__all__ = ["SwarmLife", "SwarmState", "SwarmTrial", "Tick", "check_poses", "decide", "epoch", "init_life",
           "init_state", "live", "measures", "random_poses", "readings", "robot_hits", "robots_hits", "rollout", "trial_params"]
