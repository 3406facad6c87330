"""Where a tick's time goes: each component scanned alone over a batch (one process,
side by side, medians), on one host device per core like the CLI (each device on its own
robots). Usage: python scripts/profile_tick.py N ROBOTS [TICKS]"""

import os
import sys
import time

if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={os.cpu_count()}").strip()

import jax
import jax.numpy as jnp

import bnjax  # noqa: F401
from bnjax import network as bn
from bnjax import physics, robot, sensing
from bnjax.arena import paper_arena
from bnjax.sharding import per_device, shard

n, R = int(sys.argv[1]), int(sys.argv[2])
T = int(sys.argv[3]) if len(sys.argv) > 3 else 200
arena = paper_arena(cull_reach=0.0 if os.environ.get("NOCULL") else 0.2)
keys = jax.random.split(jax.random.key(0), R)
nets = jax.vmap(lambda k: bn.random_network(k, n, 0.21))(keys)
params = jax.vmap(lambda nt: robot.make_params(nt, arena, jnp.arange(24)))(nets)
states = jax.vmap(lambda k: robot.init_state(k, n))(keys)
# move the robots a bit so they are spread out
states = jax.vmap(lambda p, s: robot._rollout(p, s, 50)[0])(params, states)
params, states = shard(params, R), shard(states, R)


def scan(f):
    def life(p, s):  # what robot.rollout hoists out of the tick loop
        pre = (robot.write_index(p.coupling, n), bn.planar_inputs(p.network))
        return jax.lax.scan(lambda c, _: (f(p, c, *pre), None), s, None, length=T)[0]

    return per_device(jax.vmap(life))


FULL = per_device(jax.vmap(lambda p, s: robot._rollout(p, s, T)[:2]))  # the trial loop itself


def net_only(p, s, widx, inputs_t):
    nodes, wheels = robot.control(p, s, widx, inputs_t)
    return robot.State(nodes, s.pos, s.pos_lo, s.heading, s.heading_lo, s.vel, wheels, s.bits ^ nodes[:24], s.primed,
                       s.key)


def phys_only(p, s, *_):
    out = physics.physics_tick(s.pos, s.pos_lo, s.heading, s.heading_lo, s.vel, s.wheels,
                               p.arena.nearby(s.pos, robot.tick_reach()))
    return robot.State(s.nodes, *out, s.wheels, s.bits, s.primed, s.key)


def sense_only(p, s, *_):
    r = sensing.readings(s.pos, s.heading, p.arena.nearby(s.pos, robot.tick_reach()))
    return robot.State(s.nodes, s.pos, s.pos_lo, s.heading + jnp.sum(r) * 1e-9, s.heading_lo, s.vel, s.wheels, s.bits,
                       s.primed, s.key)


def near_with(name):
    def near_only(p, s, *_):
        a = getattr(p.arena, name)(s.pos, robot.tick_reach())
        bump = (jnp.sum(a.box_lo) + jnp.sum(a.box_hi)) * 1e-12  # the next tick's boxes depend on these
        return robot.State(s.nodes, s.pos + bump, s.pos_lo, s.heading, s.heading_lo, s.vel, s.wheels, s.bits,
                           s.primed, s.key)
    return near_only


def rng_with(step):
    def rng_only(p, s, *_):
        key, u = step(s.key, jnp.full((24,), 0.5, jnp.float32), p.noise)
        return robot.State(s.nodes, s.pos, s.pos_lo, s.heading + jnp.sum(u) * 1e-9, s.heading_lo, s.vel, s.wheels,
                           s.bits, s.primed, key)
    return rng_only


res = {}
for name, f in [("full tick (robot.rollout)", None), ("network (overwrite+update+command)", net_only), ("physics (10 substeps, near boxes)", phys_only),
                ("sensing (24 rays x near boxes)", sense_only),
                ("near boxes (Arena.nearby)", near_with("nearby")),
                ("near boxes (nearby_plain: YNNPACK, sort)", near_with("nearby_plain")),
                ("noise (sensing.noise_step, unrolled hash)", rng_with(sensing.noise_step)),
                ("noise (jax.random: rolled on the CPU)", rng_with(sensing.noise_step_plain))]:
    g = FULL if f is None else scan(f)
    out = g(params, states)
    jax.block_until_ready(out)
    ts = []
    for _ in range(5):
        t0 = time.perf_counter()
        jax.block_until_ready(g(params, states))
        ts.append(time.perf_counter() - t0)
    res[name] = sorted(ts)[2]
tot = res["full tick (robot.rollout)"]
print(f"n={n} R={R} T={T}, {jax.device_count()} devices: {R * T / tot:.3g} robot-steps/s; "
      f"ns per robot-step of wall time:")
for k, v in res.items():
    print(f"  {k:40s} {v / T / R * 1e9:8.1f} ns/robot-step  ({v / tot:5.1%} of full)")
