"""Where a tick's time goes: each component scanned alone over a batch (one process,
side by side, medians). Usage: python scripts/profile_tick.py N ROBOTS [TICKS]"""

import sys
import time

import jax
import jax.numpy as jnp

import bnjax  # noqa: F401
from bnjax import network as bn
from bnjax import physics, robot, sensing
from bnjax.arena import paper_arena

n, R = int(sys.argv[1]), int(sys.argv[2])
T = int(sys.argv[3]) if len(sys.argv) > 3 else 200
arena = paper_arena()
keys = jax.random.split(jax.random.key(0), R)
nets = jax.vmap(lambda k: bn.random_network(k, n, 0.21))(keys)
params = jax.vmap(lambda nt: robot.make_params(nt, arena, jnp.arange(24)))(nets)
states = jax.vmap(lambda k: robot.init_state(k, n))(keys)
# move the robots a bit so they are spread out
states = jax.vmap(lambda p, s: robot._rollout(p, s, 50)[0])(params, states)


def scan(f):
    return jax.jit(jax.vmap(lambda p, s: jax.lax.scan(lambda c, _: (f(p, c), None), s, None, length=T)[0]))


def full(p, s):
    return robot.tick(p, s)[0]


def net_only(p, s):
    widx = robot.write_index(p.coupling, n)
    nodes, wheels = robot.control(p, s, widx)
    return robot.State(nodes, s.pos, s.pos_lo, s.heading, s.heading_lo, s.vel, wheels, s.bits ^ nodes[:24], s.primed,
                       s.key)


def phys_only(p, s):
    out = physics.physics_tick(s.pos, s.pos_lo, s.heading, s.heading_lo, s.vel, s.wheels, p.arena)
    return robot.State(s.nodes, *out, s.wheels, s.bits, s.primed, s.key)


def sense_only(p, s):
    r = sensing.readings(s.pos, s.heading, p.arena)
    return robot.State(s.nodes, s.pos, s.pos_lo, s.heading + r[0] * 1e-9, s.heading_lo, s.vel, s.wheels, s.bits,
                       s.primed, s.key)


def rng_only(p, s):
    key, sub = jax.random.split(jax.random.wrap_key_data(s.key))
    u = jax.random.uniform(sub, (24,))
    return robot.State(s.nodes, s.pos, s.pos_lo, s.heading + u[0] * 1e-9, s.heading_lo, s.vel, s.wheels, s.bits,
                       s.primed, jax.random.key_data(key))


res = {}
for name, f in [("full tick", full), ("network (overwrite+update+command)", net_only), ("physics (10 substeps)", phys_only),
                ("sensing (24 rays x 5 boxes)", sense_only), ("noise RNG (split + 24 uniforms)", rng_only)]:
    g = scan(f)
    out = g(params, states)
    jax.block_until_ready(out)
    ts = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(g(params, states))
        ts.append(time.perf_counter() - t0)
    res[name] = sorted(ts)[1]
tot = res["full tick"]
print(f"n={n} R={R} T={T}: full tick {R * T / tot:.3g} robot-steps/s")
for k, v in res.items():
    print(f"  {k:40s} {v / T / R * 1e9:8.1f} ns/robot-step  ({v / tot:5.1%} of full)")
