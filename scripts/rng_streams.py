"""Which random stream is cheapest for the per-tick reading noise, measured side by side.

bnjax draws each robot's noise every tick as `split(key)` then `uniform(sub, (24,))`
(threefry2x32, JAX's default). Issue 15 asks whether another stream is faster. This
script times, in one process, the same pattern for R robots over T ticks (vmapped, inside
one `lax.scan`, as the kernel does):

  threefry     `jax.random`'s split and uniform (threefry2x32, 20 rounds; on the CPU JAX
               lowers the rounds as a rolled loop of separate kernels);
  unrolled     the same draws, bit for bit, from `bnjax.threefry` (the 20 rounds written
               out, fused with the rest; what `sensing.noise_step` runs);
  rbg          JAX's "rbg" implementation (XLA RngBitGenerator; split by threefry);
  unsafe_rbg   JAX's "unsafe_rbg" (RngBitGenerator for split too);
  ctr20, ctr13 a counter-based stream written in jnp: Threefry-2x32 with 20 rounds (checked
               equal to JAX's; `bnjax.threefry.hash2x32`) and with 13 rounds (the round count Salmon et al. 2011, SC'11,
               report as passing TestU01 BigCrush), keyed per robot, counter = tick*12 + j,
               no split at all.

  python scripts/rng_streams.py [--robots 1000] [--ticks 200] [--repeats 7]

Prints ns per robot-tick (median of the repeats) and the ratio to threefry.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.extend.random as jrandom
import jax.numpy as jnp
import numpy as np

from bnjax import threefry as tf
from bnjax.threefry import hash2x32 as threefry2x32


def _unit(bits):
    return jax.lax.bitcast_convert_type((bits >> jnp.uint32(9)) | jnp.uint32(0x3F800000), jnp.float32) - 1.0


def make(kind: str, robots: int, ticks: int):
    impl = {"threefry": "threefry2x32", "rbg": "rbg", "unsafe_rbg": "unsafe_rbg"}.get(kind, "threefry2x32")
    data = jax.random.key_data(jax.random.split(jax.random.key(0, impl=impl), robots))

    @jax.jit
    def run(data):
        def body(d, t):
            if kind in ("threefry", "rbg", "unsafe_rbg"):
                k, sub = jax.vmap(lambda x: jax.random.split(jax.random.wrap_key_data(x, impl=impl)))(d).T
                u = jax.vmap(lambda s: jax.random.uniform(s, (24,), jnp.float32, -1.0, 1.0))(sub)
                return jax.random.key_data(k), u.sum()
            if kind == "unrolled":
                k, sub = jax.vmap(tf.split)(d)
                return k, jax.vmap(lambda s: tf.uniform(s, (24,), -1.0, 1.0))(sub).sum()
            ctr = t * 12 + jnp.arange(12, dtype=jnp.uint32)
            x0, x1 = threefry2x32(d[:, :1], d[:, 1:], ctr[None], ctr[None] ^ jnp.uint32(0x9E3779B9),
                                  20 if kind == "ctr20" else 13)
            return d, (_unit(jnp.concatenate([x0, x1], 1)) * 2 - 1).sum()

        return jax.lax.scan(body, data, jnp.arange(ticks, dtype=jnp.uint32))

    return run, data


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--ticks", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args(argv)
    k, c = jnp.array([3, 7], jnp.uint32), jnp.arange(4, dtype=jnp.uint32)
    x0, x1 = threefry2x32(k[0], k[1], c[:2], c[2:], 20)
    assert np.array_equal(np.concatenate([x0, x1]), np.asarray(jrandom.threefry_2x32(k, c))), "ctr20 != JAX threefry"
    kinds = ("threefry", "unrolled", "rbg", "unsafe_rbg", "ctr20", "ctr13")
    fns = {kd: make(kd, a.robots, a.ticks) for kd in kinds}
    for f, d in fns.values():
        jax.block_until_ready(f(d))
    times = {kd: [] for kd in kinds}
    for _ in range(a.repeats):  # interleaved, so machine noise hits every stream alike
        for kd, (f, d) in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(d))
            times[kd].append(time.perf_counter() - t0)
    base = np.median(times["threefry"])
    print(f"device: {jax.devices()[0].device_kind}; {a.robots} robots x {a.ticks} ticks, median of {a.repeats}\n")
    print("| stream | ns / robot-tick | time / threefry |\n|---|---|---|")
    for kd in kinds:
        m = np.median(times[kd])
        print(f"| {kd} | {m / (a.robots * a.ticks) * 1e9:.0f} | {m / base:.2f} |")


if __name__ == "__main__":
    main()
