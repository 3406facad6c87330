"""Proximity sensing: analytic ray casts against boxes and circles, the ARGoS reading
function, noise and binarisation (MODEL.md, "Proximity sensing").

All functions are for one robot; vmap outside. Rays are broadcast over sensors x
obstacles (no Python loop over sensors).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bnjax import threefry
from bnjax.arena import Arena
from bnjax.constants import FOOTBOT, FootBot

_EPS = 1e-12


def ray_box(origin: jax.Array, direction: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Entering hit distance of rays on axis-aligned boxes (slab method).

    Args:
      origin: float[..., 2] ray starts; direction: float[..., 2] unit directions.
      lo, hi: float[..., 2] box corners (broadcast against the rays).
    Returns:
      float[...] distance t0 >= 0 to the box surface the ray enters, or inf when the
      ray misses, points away, or starts inside the box (an exit is not a hit).
    """
    return ray_box_xy(origin[..., 0], origin[..., 1], direction[..., 0], direction[..., 1],
                      lo[..., 0], lo[..., 1], hi[..., 0], hi[..., 1])


def _slab(o, d, lo, hi):
    """Entry and exit parameters of a ray on one axis' slab [lo, hi]."""
    small = jnp.abs(d) < _EPS
    # one explicit reciprocal: XLA may otherwise rewrite the two divisions by the same
    # divisor into a reciprocal-multiply in some fusions and not others, which made the
    # sharded and unsharded programs round differently (by 1 ulp)
    inv = 1.0 / jnp.where(small, 1.0, d)
    t1 = (lo - o) * inv
    t2 = (hi - o) * inv
    inside = (o >= lo) & (o <= hi)
    tmin = jnp.where(small, jnp.where(inside, -jnp.inf, jnp.inf), jnp.minimum(t1, t2))
    tmax = jnp.where(small, jnp.where(inside, jnp.inf, -jnp.inf), jnp.maximum(t1, t2))
    return tmin, tmax


def ray_box_xy(ox, oy, dx, dy, lox, loy, hix, hiy) -> jax.Array:
    """`ray_box` with x and y as separate (broadcastable) arrays: the kernels' form, as
    an innermost axis of size 2 vectorises poorly on CPU (~30% slower sensing)."""
    txmin, txmax = _slab(ox, dx, lox, hix)
    tymin, tymax = _slab(oy, dy, loy, hiy)
    t_enter = jnp.maximum(txmin, tymin)
    t_exit = jnp.minimum(txmax, tymax)
    return jnp.where((t_enter <= t_exit) & (t_enter >= 0.0), t_enter, jnp.inf)


def ray_circle_xy(ox, oy, dx, dy, cx, cy, radius) -> jax.Array:
    """`ray_circle` with x and y as separate (broadcastable) arrays: the kernels' form
    (`swarm.robots_hits`), the same operations in the same order."""
    ocx, ocy = ox - cx, oy - cy
    b = dx * ocx + dy * ocy
    c = (ocx * ocx + ocy * ocy) - radius**2
    disc = b * b - c
    sq = jnp.sqrt(jnp.where(disc >= 0, disc, 0.0))
    t0 = -b - sq
    return jnp.where((disc >= 0) & (t0 >= 0), t0, jnp.inf)


def ray_circle(origin: jax.Array, direction: jax.Array, centre: jax.Array, radius: jax.Array) -> jax.Array:
    """Entering hit distance of rays on circles: the near root of |o + t d - c| = R.

    Args:
      origin, direction: float[..., 2] (unit directions); centre: float[..., 2];
      radius: float[...].
    Returns:
      float[...] near root t0 if it is >= 0, else inf (miss, behind, or start inside).
    """
    oc = origin - centre
    b = jnp.sum(direction * oc, axis=-1)
    c = jnp.sum(oc * oc, axis=-1) - radius**2
    disc = b * b - c
    sq = jnp.sqrt(jnp.where(disc >= 0, disc, 0.0))
    t0 = -b - sq
    return jnp.where((disc >= 0) & (t0 >= 0), t0, jnp.inf)


def ray_directions(heading: jax.Array, bot: FootBot = FOOTBOT) -> jax.Array:
    """float32[S, 2] unit directions of the S sensor rays for a robot with `heading`."""
    a = heading + jnp.asarray(bot.sensor_angles(), jnp.float32)
    return jnp.stack([jnp.cos(a), jnp.sin(a)], axis=-1)


def hit_distances(pos: jax.Array, heading: jax.Array, arena: Arena, bot: FootBot = FOOTBOT) -> jax.Array:
    """float32[S] distance from each ray start (on the body surface) to the first
    obstacle surface it enters; inf where nothing is entered.

    Boxes are a Python loop of [S]-shaped slab tests (the ray axis innermost, which
    vectorises; a [S, boxes] broadcast with a small inner axis runs ~1.4x slower).
    The minimum is exact, so this equals `hit_distances_plain` bit for bit."""
    d = ray_directions(heading, bot)
    dx, dy = d[:, 0], d[:, 1]
    ox = pos[0] + bot.radius * dx
    oy = pos[1] + bot.radius * dy
    t = jnp.full(dx.shape, jnp.inf, jnp.float32)
    for j in range(arena.num_boxes):
        t = jnp.minimum(t, ray_box_xy(ox, oy, dx, dy, arena.box_lo[j, 0], arena.box_lo[j, 1], arena.box_hi[j, 0],
                                      arena.box_hi[j, 1]))
    if arena.num_circles:
        o = jnp.stack([ox, oy], axis=-1)
        tc = ray_circle(o[:, None], d[:, None], arena.circle_centre[None], arena.circle_radius[None])
        t = jnp.minimum(t, tc.min(axis=-1))
    return t


def hit_distances_plain(pos: jax.Array, heading: jax.Array, arena: Arena, bot: FootBot = FOOTBOT) -> jax.Array:
    """`hit_distances` as one broadcast of rays x obstacles (the plain form)."""
    d = ray_directions(heading, bot)
    o = pos + bot.radius * d  # [S, 2]
    t = jnp.full(d.shape[:1], jnp.inf, jnp.float32)
    if arena.num_boxes:
        t = jnp.minimum(t, ray_box(o[:, None], d[:, None], arena.box_lo[None], arena.box_hi[None]).min(axis=-1))
    if arena.num_circles:
        tc = ray_circle(o[:, None], d[:, None], arena.circle_centre[None], arena.circle_radius[None])
        t = jnp.minimum(t, tc.min(axis=-1))
    return t


def reading_from_distance(d: jax.Array, bot: FootBot = FOOTBOT) -> jax.Array:
    """The ARGoS foot-bot reading for hit distance d (inf for no hit): 1 below
    `near_distance`, a/(d + b) up to the ray length, 0 beyond."""
    safe = jnp.where(jnp.isfinite(d), d, 1.0)
    far = bot.reading_a / (safe + bot.reading_b)
    r = jnp.where(d < bot.near_distance, 1.0, far)
    return jnp.where(d <= bot.ray_length, r, 0.0).astype(jnp.float32)


def readings(pos, heading, arena: Arena, bot: FootBot = FOOTBOT) -> jax.Array:
    """float32[S] noise-free readings in [0, 1] at a pose."""
    return reading_from_distance(hit_distances(pos, heading, arena, bot), bot)


def add_noise(key: jax.Array, r: jax.Array, level) -> jax.Array:
    """Uniform noise in [-level, level] on every reading, then clipped to [0, 1]."""
    u = jax.random.uniform(key, r.shape, jnp.float32, -1.0, 1.0)
    return jnp.clip(r + level * u, 0.0, 1.0)


#: The noise streams (config `sensing.noise_stream`).
#: "threefry": every tick, `jax.random.split` of the robot's key, then `add_noise` with
#:   the subkey (JAX's uniform: 23 random mantissa bits a draw; in JAX's counter mode one
#:   Threefry-2x32 block a draw, so 26 blocks a tick for 24 sensors, 2 of them the split's).
#:   The stored results' stream, the default.
#: "threefry16": every tick the same split, then 12 Threefry-2x32 words from the subkey
#:   (12 blocks; 14 a tick with the split's) and two 16-bit draws from each word (its low,
#:   then its high half: draws 2i, 2i + 1), u = (h + 1/2) / 2^15 - 1, symmetric in
#:   (-1, 1). The same generator (Threefry-2x32 with 20 rounds passes TestU01's BigCrush;
#:   Salmon et al., SC 2011) at 14 blocks a tick instead of 26, with draws resolved to
#:   2^-15 of the noise half-width (3e-7 of a reading at noise 0.01). The halves come
#:   from a bitcast, not a concatenation: joining the two halves with `concatenate` made
#:   the whole n = 100 tick 2.6x slower on XLA's CPU backend. Measured in
#:   scripts/benchmark.py (bnjax-threefry16). Opt-in: it changes every number.
#: Both streams hash with `threefry` (the 20 rounds unrolled, the same bits as
#: `jax.random`; JAX's own CPU lowering rolls them into a loop of separate kernels) when
#: JAX is in its default counter mode, and with `jax.random` otherwise.
NOISE_STREAMS = ("threefry", "threefry16")


def noise_step(key_data: jax.Array, r: jax.Array, level, stream: str = "threefry") -> tuple[jax.Array, jax.Array]:
    """One tick of a robot's noise stream: (the next key data uint32[2], the readings
    r float32[S] with uniform noise in [-level, level], clipped to [0, 1]).

    stream (static): one of `NOISE_STREAMS`. The same numbers as `noise_step_plain`
    (tests/test_threefry.py), from the unrolled hash of `bnjax.threefry`."""
    _check_stream(stream)
    if not threefry.available():
        return noise_step_plain(key_data, r, level, stream)
    key, words = noise_words(key_data, r.shape[-1], stream)
    return key, noise_from_words(words, r, level, stream)


def noise_words(key_data: jax.Array, s: int, stream: str = "threefry") -> tuple[jax.Array, jax.Array]:
    """The random words of one tick's noise on s readings: (the next key data uint32[2],
    uint32[s] for "threefry", uint32[ceil(s / 2)] for "threefry16"). `noise_step` is
    `noise_from_words` of these. Needs `threefry.available()` (JAX's default counter mode).

    Drawing a tick's words apart from the readings lets a loop draw them one iteration
    ahead (`robot.rollout` does): XLA's CPU fusion otherwise computes the hash inside the
    sensing kernel, once a ray and with the key split again for every ray."""
    _check_stream(stream)
    key, sub = threefry.split(key_data)
    return key, threefry.bits(sub, s if stream == "threefry" else (s + 1) // 2)


def noise_from_words(words: jax.Array, r: jax.Array, level, stream: str = "threefry") -> jax.Array:
    """float32[S]: the readings r with the noise of `noise_words`'s words, clipped to [0, 1]."""
    if stream == "threefry":
        return jnp.clip(r + level * threefry.uniform_from_bits(words, r.shape, -1.0, 1.0), 0.0, 1.0)
    return jnp.clip(r + level * _u16(words, r.shape[-1]), 0.0, 1.0)


def _check_stream(stream: str) -> None:
    if stream not in NOISE_STREAMS:
        raise ValueError(f"noise stream {stream!r}: must be one of {', '.join(NOISE_STREAMS)}")


def _u16(w: jax.Array, s: int) -> jax.Array:
    """s draws in (-1, 1) from the 16-bit halves of the words w (low half first)."""
    h = jax.lax.bitcast_convert_type(w, jnp.uint16).reshape(-1)[:s]
    return (h.astype(jnp.int32).astype(jnp.float32) + 0.5) * jnp.float32(1.0 / 32768) - 1.0  # < 2^16: exact


def noise_step_plain(key_data: jax.Array, r: jax.Array, level, stream: str = "threefry") -> tuple[jax.Array, jax.Array]:
    """`noise_step` through `jax.random` itself (split, uniform, bits): the plain path
    the unrolled hash replaces, kept as its reference."""
    _check_stream(stream)
    key, sub = jax.random.split(jax.random.wrap_key_data(key_data))
    if stream == "threefry":
        return jax.random.key_data(key), add_noise(sub, r, level)
    w = jax.random.bits(sub, ((r.shape[-1] + 1) // 2,), jnp.uint32)
    return jax.random.key_data(key), jnp.clip(r + level * _u16(w, r.shape[-1]), 0.0, 1.0)


def binarise(r: jax.Array, dual, bot: FootBot = FOOTBOT, threshold=None) -> jax.Array:
    """uint8 sensor bits: reading > theta (direct) or reading <= theta (dual); theta is
    `threshold` (a float or traced scalar) or, when None, `bot.threshold`."""
    above = r > (bot.threshold if threshold is None else threshold)
    return jnp.where(dual, ~above, above).astype(jnp.uint8)
