"""The unrolled Threefry-2x32 of `bnjax.threefry` gives `jax.random`'s bits exactly, and the
noise stream built on it is the plain `jax.random` stream, bit for bit."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bnjax import sensing, threefry

seeds = st.integers(min_value=0, max_value=2**32 - 1)


def _kd(seed):
    return jax.random.key_data(jax.random.key(seed))


def test_hash_known_answer():
    """Random123's published known-answer vectors for Threefry-2x32 with 20 rounds
    (kat_vectors: threefry2x32_20): zero key and counter, then all ones."""
    z = jnp.uint32(0)
    assert [int(v) for v in threefry.hash2x32(z, z, z, z)] == [0x6B200159, 0x99BA4EFE]
    f = jnp.uint32(0xFFFFFFFF)
    assert [int(v) for v in threefry.hash2x32(f, f, f, f)] == [0x1CB996FC, 0xBB002BE7]
    k = (jnp.uint32(0x13198A2E), jnp.uint32(0x03707344))
    assert [int(v) for v in threefry.hash2x32(*k, jnp.uint32(0x243F6A88), jnp.uint32(0x85A308D3))] == [0xC4923A9C,
                                                                                                      0x483DF7A0]


_RANGES = ((0.0, 1.0), (-1.0, 1.0), (-0.25, 3.0))


@functools.partial(jax.jit, static_argnums=1)
def _ours_and_jax(seed, m):
    """Both sides jitted (one compile per m instead of one per eager op and shape; the key
    is traced): bnjax's split, bits and uniform, and jax.random's."""
    key = jax.random.key(seed)
    kd = jax.random.key_data(key)
    a, b = jax.random.split(key)
    ours = (*threefry.split(kd), threefry.bits(kd, m),
            *(threefry.uniform(kd, (m,), lo, hi) for lo, hi in _RANGES))
    ref = (jax.random.key_data(a), jax.random.key_data(b), jax.random.bits(key, (m,), jnp.uint32),
           *(jax.random.uniform(key, (m,), jnp.float32, lo, hi) for lo, hi in _RANGES))
    return ours, ref


@settings(max_examples=25, deadline=None)
@given(seed=seeds, m=st.integers(min_value=1, max_value=40))
def test_split_bits_uniform_equal_jax_random(seed, m):
    ours, ref = _ours_and_jax(np.uint32(seed), m)
    for o, r in zip(ours, ref, strict=True):  # bit for bit, the floats compared as their words
        np.testing.assert_array_equal(np.asarray(o).view(np.uint32), np.asarray(r).view(np.uint32))


@pytest.fixture(scope="module")
def scanned_streams():
    """Both streams, fast and plain, vmapped over 64 robots and scanned over 50 ticks (jitted once)."""
    kd = jax.vmap(jax.random.key_data)(jax.random.split(jax.random.key(11), 64))
    r = jax.random.uniform(jax.random.key(12), (64, 24), jnp.float32)

    def run(step, stream):
        def tick(k, _):
            k, x = jax.vmap(lambda kk, rr: step(kk, rr, 0.01, stream))(k, r)
            return k, x
        return jax.jit(lambda k: jax.lax.scan(tick, k, None, length=50))(kd)

    return {(s, f): run(step, s) for s in sensing.NOISE_STREAMS
            for f, step in (("fast", sensing.noise_step), ("plain", sensing.noise_step_plain))}


@pytest.mark.parametrize("stream", sensing.NOISE_STREAMS)
def test_noise_step_equals_plain_path_over_a_batch_and_ticks(scanned_streams, stream):
    (k1, x1), (k2, x2) = scanned_streams[stream, "fast"], scanned_streams[stream, "plain"]
    np.testing.assert_array_equal(np.asarray(k1), np.asarray(k2))
    np.testing.assert_array_equal(np.asarray(x1).view(np.uint32), np.asarray(x2).view(np.uint32))


def test_falls_back_to_jax_random_outside_counter_mode():
    """With jax_threefry_partitionable off, jax.random draws other bits; noise_step follows it."""
    kd, r = _kd(7), jnp.full((24,), 0.5, jnp.float32)
    with jax.threefry_partitionable(False):
        assert not threefry.available()
        # the unrolled split is the counter-mode one, so without the fallback the keys would differ
        assert not np.array_equal(np.asarray(threefry.split(kd)[0]),
                                  np.asarray(sensing.noise_step_plain(kd, r, 0.01)[0]))
        for stream in sensing.NOISE_STREAMS:
            got, ref = sensing.noise_step(kd, r, 0.01, stream), sensing.noise_step_plain(kd, r, 0.01, stream)
            for a, b in zip(got, ref):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert threefry.available()
