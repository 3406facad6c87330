"""Threefry-2x32 written out in full: the same bits as `jax.random`, faster on the CPU.

JAX lowers its Threefry-2x32 hash on the CPU as a rolled loop (`fori_loop` over five
groups of four rounds), so under vmap every round of every tick sweeps the whole batch's
counters through memory in a separate XLA kernel. On the GPU it lowers the 20 rounds
unrolled, one fused kernel. This module is that unrolled hash as plain jnp operations,
which XLA's CPU backend fuses into one loop with the rest of the tick, and on top of it
the two draws a tick needs, each the same bits as the `jax.random` call it replaces:

- `split(key)`: `jax.random.split(key)` (two keys);
- `bits(key, m)`: `jax.random.bits(key, (m,), jnp.uint32)`;
- `uniform(key, shape, minval, maxval)`: `jax.random.uniform(key, shape, jnp.float32,
  minval, maxval)`.

They follow JAX's default `jax_threefry_partitionable = True` (JAX >= 0.5): element i
of a draw is the hash of the counter pair (0, i). `available()` says whether that mode
is on; `sensing.noise_step` falls back to `jax.random` when it is not. Keys are raw key
data, uint32[2] (`jax.random.key_data`). Bit-for-bit agreement with `jax.random` is
tested in tests/test_threefry.py; what it gains is measured in scripts/profile_tick.py.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

#: Threefry-2x32's rotation constants, the two alternating groups of four rounds.
ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
#: The key-schedule parity constant of Threefry (Salmon et al., SC 2011).
PARITY = 0x1BD11BDA


def available() -> bool:
    """Whether `jax.random` is in the counter mode these functions reproduce."""
    return bool(jax.config.jax_threefry_partitionable)


def _rotl(x, d: int):
    return (x << np.uint32(d)) | (x >> np.uint32(32 - d))


def hash2x32(k1, k2, x1, x2, rounds: int = 20):
    """Threefry-2x32 of the counters (x1, x2) under the key (k1, k2); all uint32,
    broadcast together. Returns the two output words, as `threefry2x32_p` does for the
    standard 20 rounds. rounds (static): a key injection after every 4 rounds and after
    the last (13, the fewest Salmon et al. report passing BigCrush, is for experiments
    such as scripts/rng_streams.py; nothing in bnjax draws with fewer than 20)."""
    ks = (k1, k2, k1 ^ k2 ^ np.uint32(PARITY))
    x1 = x1 + ks[0]
    x2 = x2 + ks[1]
    for r in range(rounds):
        x1 = x1 + x2
        x2 = x1 ^ _rotl(x2, ROTATIONS[(r // 4) % 2][r % 4])
        if r % 4 == 3 or r == rounds - 1:
            i = r // 4 + 1
            x1 = x1 + ks[i % 3]
            x2 = x2 + ks[(i + 1) % 3] + np.uint32(i)
    return x1, x2


def _counters(m: int):
    return jnp.zeros((m,), jnp.uint32), jnp.arange(m, dtype=jnp.uint32)


def split(key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The two keys of `jax.random.split(key)`, as uint32[2] key data each."""
    hi, lo = _counters(2)
    b1, b2 = hash2x32(key[0], key[1], hi, lo)
    return jnp.stack([b1[0], b2[0]]), jnp.stack([b1[1], b2[1]])


def bits(key: jax.Array, m: int) -> jax.Array:
    """uint32[m]: `jax.random.bits(key, (m,), jnp.uint32)`."""
    hi, lo = _counters(m)
    b1, b2 = hash2x32(key[0], key[1], hi, lo)
    return b1 ^ b2


def uniform(key: jax.Array, shape: tuple[int, ...], minval=0.0, maxval=1.0) -> jax.Array:
    """float32[shape]: `jax.random.uniform(key, shape, jnp.float32, minval, maxval)` (23
    random mantissa bits a draw: [1, 2) minus 1, scaled, then at least minval)."""
    return uniform_from_bits(bits(key, int(np.prod(shape))), shape, minval, maxval)


def uniform_from_bits(b: jax.Array, shape: tuple[int, ...], minval=0.0, maxval=1.0) -> jax.Array:
    """float32[shape] from uint32[prod(shape)] words `b`, as `jax.random.uniform` turns its
    bits into floats: `uniform(key, ...)` is `uniform_from_bits(bits(key, m), ...)`."""
    f = jax.lax.bitcast_convert_type((b >> np.uint32(9)) | np.uint32(0x3F800000), jnp.float32) - 1.0
    lo, hi = jnp.float32(minval), jnp.float32(maxval)
    return jnp.maximum(lo, (f * (hi - lo) + lo).reshape(shape))


__all__ = ["ROTATIONS", "PARITY", "available", "hash2x32", "split", "bits", "uniform", "uniform_from_bits"]
