"""One BN-controlled robot: its parameters, its state, one control tick and a rollout.

The tick follows MODEL.md's boundary (equivalent to ARGoS's control step):
  1. overwrite the sensor-fed nodes with the previous tick's sensor bits (highest
     sensor wins a shared node), synchronous update, new wheel command;
  2. physics moves the robot with that command;
  3. the 24 readings (with noise) at the new pose, binarised for the next tick;
  4. fitness f = (1 - p_max)(1 - |b_l - b_r|)(b_l + b_r)/2 with this tick's wheel bits.
Step 3 (and step 2 under the rule) sees only the boxes near the robot (`Arena.nearby`,
exact: the others cannot touch it or be seen in this tick).
In a life's first tick there are no previous readings: no update, the command stays 0.

Two physics for step 2 (config field `robot.physics`), chosen by the state's type (a
static property of the pytree, so one program runs one physics):
  - "rule" (`State`): MODEL.md's velocity rule, `bnjax.physics.physics_tick`;
  - "dynamics2d" (`SolverState`, a `State` with a `dynamics2d.World` of M = 1 robot):
    ARGoS's own contact solver, `bnjax.dynamics2d.tick`, with its own constants
    (`dynamics2d.DYNAMICS2D`). The command set in step 1 drives the solver's tick (its
    control body, from the heading at the tick start); the readings, the fitness and a
    recorded trajectory take the base's new pose from the world.
`init_state(..., physics=...)` makes either; everything downstream (`tick`, `rollout`,
`trial`, the adaptation loop, checkpoints, replays) follows the state it is given.

Kernels are single-robot; put `jax.vmap` outside.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bnjax import dynamics2d
from bnjax import network as bn
from bnjax import physics, sensing, threefry
from bnjax.arena import Arena, bounding_box
from bnjax.constants import CONTACT_SLACK, FOOTBOT, FootBot
from bnjax.network import BooleanNetwork

#: Start pose of the released .argos file: (-1.25, 0) facing -90 degrees.
START_POSE = (-1.25, 0.0, -math.pi / 2)
#: The physics a robot's body can run (config field `robot.physics`; see the module doc).
PHYSICS = ("rule", "dynamics2d")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """What a trial holds fixed (a pytree; vmap over it for a grid): the world and the
    numbers a grid may sweep inside one program.

    Attributes:
      network: the robot's Boolean network.
      arena: the obstacles.
      coupling: int32[S] node fed by each sensor.
      dual: bool[] dual encoding (obstacle -> 0, wheel ON where its node is 0).
      noise: float32[] half-width of the uniform reading noise.
      saturation: float32[] readings above it count as 1 in p_max (1.0: off).
      threshold: float32[] binarisation threshold (bit = reading > threshold, direct).
      wheel_speed: float32[] speed of an ON wheel (m/s); at most the static
        `FootBot.wheel_speed` the tick is run with (its culling reach assumes that bound).
      noise_stream (static, not a leaf): the reading noise's random stream
        (`sensing.NOISE_STREAMS`; config `sensing.noise_stream`).

    Build it with `make_params`, which validates concrete values. Under `jit` nothing is
    checked: a coupling entry outside 0..n-1 is then dropped by the overwrite's scatter
    (that sensor feeds nothing), which is why `make_params` and `rollout` refuse it eagerly.
    """

    network: BooleanNetwork
    arena: Arena
    coupling: jax.Array
    dual: jax.Array
    noise: jax.Array
    saturation: jax.Array
    threshold: jax.Array
    wheel_speed: jax.Array
    noise_stream: str = dataclasses.field(default="threefry", metadata=dict(static=True))


def _check_unit(name, value, lo=0.0, hi=1.0):
    if isinstance(value, jax.core.Tracer):
        return
    v = np.asarray(value)
    if v.ndim != 0 or not (np.issubdtype(v.dtype, np.floating) or np.issubdtype(v.dtype, np.integer)):
        raise ValueError(f"{name} = {value!r}: must be a scalar number in [{lo}, {hi}]")
    if not (np.isfinite(v) and np.float32(lo) <= np.float32(v) <= np.float32(hi)):  # as stored: float32
        raise ValueError(f"{name} = {float(v)}: must be a finite number in [{lo}, {hi}]")


def make_params(network, arena, coupling, dual=False, noise=0.01, saturation=1.0, threshold=FOOTBOT.threshold,
                wheel_speed=FOOTBOT.wheel_speed, bot: FootBot = FOOTBOT, noise_stream: str = "threefry") -> Params:
    """Params from Python values, validated (concrete values; traced ones pass through).

    Raises:
      ValueError naming the argument: a coupling that is not integer, not of length
      `bot.num_sensors`, or maps to a node outside 0..n-1; a noise, saturation or
      threshold outside [0, 1] or not finite; a wheel speed outside [0, bot.wheel_speed];
      a noise stream not in `sensing.NOISE_STREAMS`.
    """
    n = network.inputs.shape[-2]
    if noise_stream not in sensing.NOISE_STREAMS:
        raise ValueError(f"noise_stream = {noise_stream!r}: must be one of {', '.join(sensing.NOISE_STREAMS)}")
    if not isinstance(coupling, jax.core.Tracer):
        c = np.asarray(coupling)
        if not np.issubdtype(c.dtype, np.integer):
            raise ValueError(f"coupling has dtype {c.dtype}: must be integers (node indices)")
        if c.shape != (bot.num_sensors,):
            raise ValueError(f"coupling has shape {c.shape}: must be ({bot.num_sensors},), one node per sensor")
        bad = c[(c < 0) | (c >= n)]
        if bad.size:
            raise ValueError(f"coupling maps a sensor to node {int(bad[0])}; nodes are 0..{n - 1}")
    for name, v in (("noise", noise), ("saturation", saturation), ("threshold", threshold)):
        _check_unit(name, v)
    _check_unit("wheel_speed", wheel_speed, 0.0, bot.wheel_speed)
    return Params(
        network=network,
        arena=arena,
        coupling=jnp.asarray(coupling, jnp.int32),
        dual=jnp.asarray(dual, bool),
        noise=jnp.asarray(noise, jnp.float32),
        saturation=jnp.asarray(saturation, jnp.float32),
        threshold=jnp.asarray(threshold, jnp.float32),
        wheel_speed=jnp.asarray(wheel_speed, jnp.float32),
        noise_stream=noise_stream,
    )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """What a tick changes (a pytree). Carried across trials: never reset in a life.

    Attributes:
      nodes: uint8[n] node values.
      pos: float32[2] centre (m). heading: float32[] (rad, in (-pi, pi]).
      pos_lo, heading_lo: compensation terms (the exact pose is pos + pos_lo, ...).
      vel: float32[3] carried body velocity (vx, vy m/s; omega rad/s).
      wheels: uint8[2] ON bits of the current command (left, right).
      bits: uint8[S] sensor bits of the last readings (feed the next tick).
      primed: bool[] whether a previous tick exists (false only before the first).
      key: uint32[2] raw PRNG key data for the reading noise.
    """

    nodes: jax.Array
    pos: jax.Array
    pos_lo: jax.Array
    heading: jax.Array
    heading_lo: jax.Array
    vel: jax.Array
    wheels: jax.Array
    bits: jax.Array
    primed: jax.Array
    key: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SolverState(State):
    """A `State` whose body runs ARGoS's dynamics2d solver (physics "dynamics2d").

    Attributes (besides `State`'s):
      world: `dynamics2d.World` of M = 1 robot, the authority on the body (pose,
        velocities, joint and contact impulses, contact memory), stored without its
        robot-pair fields (pair_j, pair_age are None: one robot has no pairs, and
        zero-size arrays are refused by orbax checkpoints and lose their sharding in
        multi-device programs); `solver_world` gives the complete World. The `State`
        fields pos, pos_lo, heading, heading_lo mirror its base pose and vel its base
        velocity (`dynamics2d.velocities`: vx, vy, omega) after every tick, for the
        readers of a `State`; the solver never reads them.

    A separate type, not an optional field of `State`: rule-based states, and with them
    the checkpoints and final.npz files of rule runs, keep their exact tree structure.
    """

    world: dynamics2d.World


def solver_world(state: SolverState) -> dynamics2d.World:
    """The complete `dynamics2d.World` of a `SolverState` (its empty pair fields restored)."""
    w = state.world
    m = w.angle.shape[-1]
    p = m * (m - 1) // 2
    batch = w.angle.shape[:-1]
    return dataclasses.replace(w, pair_j=jnp.zeros(batch + (p, 2), jnp.float32),
                               pair_age=jnp.zeros(batch + (p,), jnp.int32))


def _stored_world(world: dynamics2d.World) -> dynamics2d.World:
    """A one-robot World as a `SolverState` keeps it (no pair fields)."""
    return dataclasses.replace(world, pair_j=None, pair_age=None)


def physics_of(state: State) -> str:
    """The physics a state runs: "dynamics2d" for a `SolverState`, else "rule"."""
    return "dynamics2d" if isinstance(state, SolverState) else "rule"


def init_state(key: jax.Array, n: int, pose=START_POSE, num_sensors: int = FOOTBOT.num_sensors,
               physics: str = "rule", arena: Arena | int | None = None) -> State:
    """State at the start of a life: all nodes 0, standing still at `pose` (x, y, heading).

    `pose` may be Python floats (split exactly into float32 hi/lo pairs) or arrays.
    physics: "rule" (a `State`) or "dynamics2d" (a `SolverState`: the robot at rest at
      `pose` in a fresh `dynamics2d.World`, no contact remembered, no previous substep;
      Python headings are wrapped to (-pi, pi] as `dynamics2d.init` does).
    arena: dynamics2d only (required there): the arena the robot will run in, or its
      number of boxes plus cylinders (one contact slot each).
    Raises ValueError for n < 1, a non-finite pose (concrete values), an unknown physics,
    or physics "dynamics2d" without an arena.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n = {n!r}: the number of nodes must be an integer >= 1")
    python_pose = all(isinstance(v, (int, float, np.floating)) for v in pose)
    if python_pose and not np.all(np.isfinite(np.asarray(pose, float))):
        raise ValueError(f"pose = {tuple(pose)}: x, y and heading must be finite")
    if physics not in PHYSICS:
        raise ValueError(f"physics = {physics!r}: allowed values are {list(PHYSICS)}")
    fixed = dict(nodes=jnp.zeros((n,), jnp.uint8), vel=jnp.zeros((3,), jnp.float32),
                 wheels=jnp.zeros((2,), jnp.uint8), bits=jnp.zeros((num_sensors,), jnp.uint8),
                 primed=jnp.asarray(False), key=_key_data(key))
    if physics == "rule":
        hi, lo = split_float(pose)
        return State(pos=hi[:2], pos_lo=lo[:2], heading=hi[2], heading_lo=lo[2], **fixed)
    if arena is None:
        raise ValueError("physics = 'dynamics2d' needs the arena (or its number of boxes plus cylinders): "
                         "the solver's world holds one contact slot per obstacle")
    if python_pose:
        poses = np.asarray([pose], np.float64)
    else:
        poses = jnp.stack([jnp.asarray(v, jnp.float32) for v in pose])[None]
    world = _stored_world(dynamics2d.init(poses, arena))
    return SolverState(pos=world.pos[0], pos_lo=world.pos_lo[0], heading=world.angle[0],
                       heading_lo=world.angle_lo[0], world=world, **fixed)


def split_float(values) -> tuple[jax.Array, jax.Array]:
    """float32 (hi, lo) with hi + lo the float64 value of Python numbers (lo = 0 for arrays)."""
    if all(isinstance(v, (int, float)) for v in values):
        v64 = np.asarray(values, np.float64)
        hi = v64.astype(np.float32)
        return jnp.asarray(hi), jnp.asarray((v64 - hi).astype(np.float32))
    hi = jnp.stack([jnp.asarray(v, jnp.float32) for v in values])
    return hi, jnp.zeros_like(hi)


def _key_data(key):
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return jax.random.key_data(key)
    return key.astype(jnp.uint32)


class Tick(NamedTuple):
    """What one tick records (only when a trajectory is asked for)."""

    pos: jax.Array  # float32[2]
    heading: jax.Array  # float32[]
    readings: jax.Array  # float32[S] noisy readings
    bits: jax.Array  # uint8[S] sensor bits
    wheels: jax.Array  # uint8[2] wheel ON bits driving this tick
    fitness: jax.Array  # float32[]


def write_index(coupling: jax.Array, n: int) -> jax.Array:
    """int32[S] scatter targets with the sensor-overwrite winner made explicit.

    When several sensors feed one node, the highest-numbered sensor wins: every other
    sensor's target is set to n (out of range, dropped by the scatter), so the scatter
    has unique indices and is deterministic.
    """
    s = coupling.shape[0]
    same = coupling[:, None] == coupling[None, :]
    later = jnp.arange(s)[None, :] > jnp.arange(s)[:, None]
    loses = jnp.any(same & later, axis=1)
    return jnp.where(loses, n, coupling).astype(jnp.int32)


def fitness_term(readings, wheels, saturation) -> jax.Array:
    """f = (1 - p_max)(1 - |b_l - b_r|)(b_l + b_r)/2; readings > saturation count as 1."""
    p = jnp.where(readings > saturation, 1.0, readings)
    pmax = jnp.max(p)
    bl = wheels[0].astype(jnp.float32)
    br = wheels[1].astype(jnp.float32)
    return (1.0 - pmax) * (1.0 - jnp.abs(bl - br)) * (bl + br) / 2.0


def control(params: Params, state: State, widx: jax.Array, inputs_t: jax.Array | None = None):
    """Step 1 of a tick: overwrite, synchronous update, command -> (nodes, wheels).

    inputs_t: `network.planar_inputs(params.network)`, if already computed."""
    net = params.network
    x = state.nodes.at[widx].set(state.bits, mode="drop")
    updated = bn.update(net, x, inputs_t)
    nodes = jnp.where(state.primed, updated, state.nodes)
    out = nodes[net.outputs]
    on = jnp.where(params.dual, out == 0, out == 1).astype(jnp.uint8)
    wheels = jnp.where(state.primed, on, state.wheels)
    return nodes, wheels


def tick_reach(bot: FootBot = FOOTBOT) -> float:
    """How far (m) from its centre at a tick's start a robot can touch or sense anything
    during that tick: body radius + ray length + one tick's travel at wheel speed (the
    carried body velocity never exceeds the wheel speed). Physics "rule"."""
    return bot.radius + bot.ray_length + bot.wheel_speed * bot.dt


def solver_reach(bot: FootBot = FOOTBOT) -> float:
    """`tick_reach` under physics "dynamics2d": the base may also be dragged by friction
    while it turns, so a tick's travel is bounded by `dynamics2d.tick_reach` (wheel speed
    plus turn rate x radius); plus the ray length (0.196 m for the foot-bot, within the
    arenas' 0.2 m culling reach)."""
    return dynamics2d.tick_reach(bot) + bot.ray_length


def _solver_tick(params: Params, state: SolverState, wheels: jax.Array, bot: FootBot) -> dynamics2d.World:
    """Step 2 under physics "dynamics2d": one `dynamics2d.tick` of the robot's world (the
    whole arena: the solver culls its own boxes, exactly) with the command `wheels`;
    returns the new world as a `SolverState` keeps it.

    The solver's drive runs an ON wheel at the static `bot.wheel_speed` (its constants
    are computed in double from it); `params.wheel_speed` enters as the fraction
    wheel_speed / bot.wheel_speed of the commanded wheel, which is exactly 1 when the two
    are equal (the default, and every robot of a `bnjax.grid` program: a grid gives each
    wheel speed its own dynamics2d program) and otherwise within float32 round-off of
    the solver run at that speed."""
    on = wheels.astype(jnp.float32)
    scale = params.wheel_speed / bot.wheel_speed if bot.wheel_speed > 0 else jnp.zeros_like(params.wheel_speed)
    world = dynamics2d.tick(solver_world(state), (on * scale)[None], params.arena, bot, dynamics2d.DYNAMICS2D)
    return _stored_world(world)


def _move_and_sense(params: Params, state: State, widx, inputs_t, bot: FootBot, words=None):
    """Steps 1-3 of a tick, without binarising: (state still holding the old bits, the
    noisy readings float32[S] at the new pose).

    words: this tick's noise words, `sensing.noise_words(state.key, S, stream)[1]`, when a
    loop drew them ahead (the same numbers; None draws them here)."""
    nodes, wheels = control(params, state, widx, inputs_t)
    world = None
    if isinstance(state, SolverState):
        arena = params.arena.nearby(state.pos, solver_reach(bot))
        world = _solver_tick(params, state, wheels, bot)
        pos, pos_lo = world.pos[0], world.pos_lo[0]
        heading, heading_lo = world.angle[0], world.angle_lo[0]
        vel = dynamics2d.velocities(world)[0]
    else:
        arena = params.arena.nearby(state.pos, tick_reach(bot))
        pos, pos_lo, heading, heading_lo, vel = physics.physics_tick(
            state.pos, state.pos_lo, state.heading, state.heading_lo, state.vel, wheels, arena, bot, params.wheel_speed
        )
    # The pose once in memory: without the barrier XLA fuses the last substep into the
    # [S]-wide sensing kernel and computes it once a ray (n = 100 tick 757-774 -> 720 ns
    # a robot-tick, one core, 250 robots). Values are unchanged.
    pos, heading = jax.lax.optimization_barrier((pos, heading))
    r = sensing.readings(pos, heading, arena, bot)
    if words is None:
        key, r = sensing.noise_step(state.key, r, params.noise, params.noise_stream)
    else:
        key, r = threefry.split(state.key)[0], sensing.noise_from_words(words, r, params.noise, params.noise_stream)
    fields = (nodes, pos, pos_lo, heading, heading_lo, vel, wheels, state.bits, jnp.asarray(True), key)
    new = State(*fields) if world is None else SolverState(*fields, world)
    return new, r


def check_shapes(params: Params, state: State) -> None:
    """Raise ValueError when a state does not belong to the params' robot: its node count
    against the network's n, its sensor bits against the coupling's S. Shapes are static,
    so this costs nothing under jit or vmap (it runs once, while tracing)."""
    n, s = params.network.inputs.shape[-2], params.coupling.shape[-1]
    if state.nodes.shape[-1:] != (n,):
        raise ValueError(f"state.nodes has shape {state.nodes.shape}, but params.network has n = {n} nodes; "
                         f"make the state for this network (init_state(key, {n}, ...))")
    if state.bits.shape[-1:] != (s,):
        raise ValueError(f"state.bits has shape {state.bits.shape}, but params.coupling feeds {s} sensors; "
                         f"make the state with num_sensors = {s}")


def tick(params: Params, state: State, widx: jax.Array | None = None, bot: FootBot = FOOTBOT,
         inputs_t: jax.Array | None = None):
    """One control tick (see module doc). Returns (state, Tick).

    widx, inputs_t: `write_index(params.coupling, n)` and `network.planar_inputs(
    params.network)` when a loop has computed them once (as `rollout` does).
    Raises ValueError (while tracing) for a state of another network size or sensor count."""
    check_shapes(params, state)
    if widx is None:
        widx = write_index(params.coupling, state.nodes.shape[0])
    new, r = _move_and_sense(params, state, widx, inputs_t, bot)
    bits = sensing.binarise(r, params.dual, bot, params.threshold)
    f = fitness_term(r, new.wheels, params.saturation)
    new = dataclasses.replace(new, bits=bits)
    return new, Tick(new.pos, new.heading, r, bits, new.wheels, f)


def rollout(params: Params, state: State, ticks: int, record: bool = False, bot: FootBot = FOOTBOT, *,
            bounds: bool | None = None):
    """Run `ticks` ticks with a fixed coupling (one trial) as a `lax.scan` (jitted).

    Args:
      params, state: one robot's (vmap `_rollout` for a batch, as `bnjax.adaptation` does).
      ticks: T >= 1, an integer (static). record: also return the per-tick `Tick` stack.
      bounds: refuse a pose outside the obstacles' bounding box (`check_pose`; None: for
        a placed, unprimed state only; False: never, for a pose a run reached in an
        arena without walls and placed there again, as an ARGoS export does). The
        overlap with an obstacle is likewise refused for a placed state only.
    Returns:
      (state, fitness, trajectory): fitness is the mean of f over the T ticks (float32);
      trajectory is a `Tick` of arrays with a leading T axis, or None.
    Raises:
      ValueError for ticks that are not a positive integer, or a coupling, noise,
      saturation, threshold or wheel speed out of range (checked as `make_params` does,
      when the values are concrete).
    """
    if isinstance(ticks, bool) or not isinstance(ticks, (int, np.integer)) or ticks < 1:
        raise ValueError(f"ticks = {ticks!r}: must be an integer >= 1")
    if not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((params, state))):
        make_params(params.network, params.arena, params.coupling, params.dual, params.noise, params.saturation,
                    params.threshold, params.wheel_speed, bot)
        check_pose(state, params.arena, bot, bounds=bounds)
    return _rollout_jit(params, state, int(ticks), record, bot)


def check_pose(state: State, arena: Arena, bot: FootBot = FOOTBOT, *, bounds: bool | None = None,
               overlap: bool | None = None) -> None:
    """Raise ValueError for a concrete pose that is not finite, lies outside the arena's
    obstacles' bounding box (`arena.bounding_box`: boxes and circles), or overlaps an
    obstacle by more than 1 mm (a robot placed in contact overlaps by a fraction of a
    millimetre; more means it was placed inside).

    `bounds` None: the bounding box is checked for a placed state only (`primed` False: a
    life's start, where `config` asks the same of a start pose). A state the simulation
    itself reached (primed) may lie outside it: in an arena without walls a robot drives
    wherever its wheels take it, and a replay of a later trial starts where it was (bnjax
    report once refused every such replay). True / False: always / never.
    `overlap` None: likewise, the overlap is checked for a placed state only. A state the
    simulation reached overlaps as its contact model left it: the dynamics2d solver keeps
    the overlap of the substep a contact began in, which grows with the speed (2.4 mm at
    robot.wheel_speed = 0.3 m/s; under 1 mm at the foot-bot's 5 cm/s), and a trial that
    starts there (a replay, or import-log's next trial of an adapting export) starts where
    the run's did. True / False: always / never."""
    p = np.asarray(state.pos, np.float64) + np.asarray(state.pos_lo, np.float64)
    h = float(state.heading)
    if not (np.isfinite(p).all() and np.isfinite(h)):
        raise ValueError(f"pose = ({p[0]}, {p[1]}, {h}): x, y and heading must be finite")
    lo_b, hi_b = np.asarray(arena.box_lo, np.float64), np.asarray(arena.box_hi, np.float64)
    cc, cr = np.asarray(arena.circle_centre, np.float64), np.asarray(arena.circle_radius, np.float64)
    if bounds is None:
        bounds = not bool(np.asarray(state.primed))
    if (len(lo_b) or len(cr)) and bounds:
        lo, hi = (np.asarray(v, np.float64) for v in bounding_box(arena))
        if np.any(p < lo) or np.any(p > hi):
            raise ValueError(f"pose ({p[0]:.4f}, {p[1]:.4f}) lies outside the arena, the bounding box "
                             f"[{lo[0]:g}, {hi[0]:g}] x [{lo[1]:g}, {hi[1]:g}] of its obstacles")
    if overlap is None:
        overlap = not bool(np.asarray(state.primed))
    if len(lo_b) and overlap:
        d = np.hypot(*(p - np.clip(p, lo_b, hi_b)).T)
        inside = np.all((p >= lo_b) & (p <= hi_b), axis=1)
        d = np.where(inside, -1.0, d)
        if np.any(d < bot.radius - CONTACT_SLACK):
            i = int(np.argmin(d))
            raise ValueError(f"pose ({p[0]:.4f}, {p[1]:.4f}): the body overlaps box {i} [{lo_b[i].tolist()}, "
                             f"{hi_b[i].tolist()}] by more than 1 mm")
    if len(cr) and overlap:
        d = np.hypot(*(p - cc).T) - cr
        if np.any(d < bot.radius - CONTACT_SLACK):
            i = int(np.argmin(d))
            raise ValueError(f"pose ({p[0]:.4f}, {p[1]:.4f}): the body overlaps circle {i} at {cc[i].tolist()}")


def trial(params: Params, state: State, ticks: int, bot: FootBot = FOOTBOT):
    """One trial for use inside a user's own jitted, vmapped code (an evolution strategy,
    a custom loop): (state after the trial, mean fitness float32[]). The same kernel as
    `rollout` and the adaptation loop; no validation of values (only `check_shapes`, while
    tracing), no jit (the caller's)."""
    state, f, _ = _rollout(params, state, ticks, False, bot)
    return state, f


@partial(jax.jit, static_argnames=("ticks", "record", "bot"))
def _rollout_jit(params, state, ticks, record, bot):
    return _rollout(params, state, ticks, record, bot)


def _rollout(params: Params, state: State, ticks: int, record: bool = False, bot: FootBot = FOOTBOT):
    check_shapes(params, state)
    widx = write_index(params.coupling, state.nodes.shape[0])
    inputs_t = bn.planar_inputs(params.network)  # once per rollout, not per tick

    if record:
        def body(carry, _):
            st, fsum = carry
            st, rec = tick(params, st, widx, bot, inputs_t)
            return (st, fsum + rec.fitness), rec

        (state, fsum), traj = jax.lax.scan(body, (state, jnp.float32(0.0)), None, length=ticks)
        return state, fsum / ticks, traj

    # The kernel's form of the same loop: the readings are carried to the next iteration,
    # which binarises them and adds their fitness term (the last term after the loop).
    # Each reading is then produced for one consumer (the carry); when both the bits and
    # the fitness consumed it in the iteration that made it, XLA's CPU fusion recomputed
    # the whole sensing inside each consumer (~1.5x slower at n = 100). The same
    # operations in the same order: equal bit for bit to the `tick` loop (tests).
    # The noise's random words are drawn one iteration ahead and carried too, for the same
    # reason: drawn in the iteration that used them, XLA fused the hash into the sensing
    # kernel (scalar, for its sines) and split the key again for every ray.
    ahead = threefry.available()
    s = state.bits.shape[-1]

    def fast_body(carry, t):
        st, r_prev, fsum, words = carry
        first = t == 0
        bits = jnp.where(first, st.bits, sensing.binarise(r_prev, params.dual, bot, params.threshold))
        fsum = fsum + jnp.where(first, 0.0, fitness_term(r_prev, st.wheels, params.saturation))
        st, r = _move_and_sense(params, dataclasses.replace(st, bits=bits), widx, inputs_t, bot, words)
        if ahead:
            words = sensing.noise_words(st.key, s, params.noise_stream)[1]
        return (st, r, fsum, words), None

    r0 = jnp.zeros(state.bits.shape, jnp.float32)
    w0 = sensing.noise_words(state.key, s, params.noise_stream)[1] if ahead else None
    (state, r, fsum, _), _ = jax.lax.scan(fast_body, (state, r0, jnp.float32(0.0), w0), jnp.arange(ticks))
    fsum = fsum + fitness_term(r, state.wheels, params.saturation)
    state = dataclasses.replace(state, bits=sensing.binarise(r, params.dual, bot, params.threshold))
    return state, fsum / ticks, None
