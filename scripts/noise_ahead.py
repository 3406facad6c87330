"""The trial loop's noise words drawn one iteration ahead, against drawn inline, side by side.

  python scripts/noise_ahead.py N ROBOTS TICKS REPEATS [STREAMS]     # STREAMS: threefry,threefry16
  NDEV=1 taskset -c 1 python scripts/noise_ahead.py 100 1000 300 21  # one device on one core

`robot._rollout` draws each tick's noise words (`sensing.noise_words`) in the iteration
before and carries them, when `threefry.available()` (JAX's default counter mode). The
inline form is the same loop with the noise drawn inside the tick (`sensing.noise_step`),
which is what `_rollout` runs outside that mode; this script gets it by compiling with
`robot.threefry.available` answering False. Both forms give the same numbers (checked
here, and in tests/test_fast_paths.py). Each form of each stream is compiled once; the
timed calls alternate, REPEATS rounds, on NDEV host devices (default 2, like the CLI), each
device's rows in the CLI's blocks. Prints robot-steps/s and each time's ratio to the
default stream's inline time, paired round by round (median and range).
"""

from __future__ import annotations

import os
import sys
import time
import types

if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={os.environ.get('NDEV', '2')}").strip()

import jax
import jax.numpy as jnp
import numpy as np

import bnjax  # noqa: F401  (XLA flags first)
from bnjax import blocks, robot
from bnjax import network as bn
from bnjax.arena import paper_arena
from bnjax.sharding import per_device, shard


def main() -> None:
    n, R, T, reps = map(int, sys.argv[1:5])
    streams = sys.argv[5].split(",") if len(sys.argv) > 5 else ["threefry", "threefry16"]
    arena = paper_arena()
    keys = jax.random.split(jax.random.key(0), R)
    nets = jax.vmap(lambda k: bn.random_network(k, n, 0.21))(keys)
    coupling = jnp.broadcast_to(jnp.arange(24, dtype=jnp.int32), (R, 24))
    real = robot.threefry
    progs, outs = {}, {}
    for stream in streams:
        params = shard(jax.vmap(lambda nt, c, stream=stream: robot.make_params(nt, arena, c, noise_stream=stream))(nets, coupling), R)
        states = shard(jax.vmap(lambda k: robot.init_state(k, n))(keys), R)
        for form in ("inline", "ahead"):
            robot.threefry = real if form == "ahead" else types.SimpleNamespace(available=lambda: False,
                                                                                split=real.split)
            try:
                run = blocks.vmap_blocked(lambda x: robot._rollout(x[0], x[1], T)[:2], blocks.block_rows(0, n))
                compiled = per_device(lambda p, s, run=run: run((p, s))).lower(params, states).compile()
            finally:
                robot.threefry = real
            outs[stream, form] = jax.block_until_ready(compiled(params, states))
            progs[stream, form] = (compiled, params, states)
        same = all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(outs[stream, "inline"]),
                                                         jax.tree.leaves(outs[stream, "ahead"])))
        assert same, f"{stream}: the two forms differ"
    times = {k: [] for k in progs}
    for _ in range(reps):
        for k, (compiled, p, s) in progs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(p, s))
            times[k].append(time.perf_counter() - t0)
    base = np.array(times[streams[0], "inline"])
    print(f"n = {n}, {R} robots, {T} ticks a call, {jax.device_count()} device(s), {reps} rounds; "
          f"both forms identical bit for bit")
    print(f"| stream | form | robot-steps/s (median) | time / {streams[0]} inline (median, range) |")
    print("|---|---|---|---|")
    for (stream, form), ts in times.items():
        q = np.array(ts) / base
        print(f"| {stream} | {form} | {R * T / np.median(ts):.3g} | {np.median(q):.3f} ({q.min():.3f}-{q.max():.3f}) |")


if __name__ == "__main__":
    main()
