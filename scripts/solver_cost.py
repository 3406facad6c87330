"""What each `robot.physics` costs: rollout robot-steps per second, "rule" against
"dynamics2d", measured side by side in one process on one machine; and what several
robots per arena cost (`--counts`: M robots an arena, `bnjax.swarm`, on the solver).

The batch is what a grid program runs: `robots` robots of n nodes (bias 0.21, identity
coupling, noise on) in the paper arena from the fixed start pose, `robot._rollout`
vmapped and run per device (one host device per core, as `bnjax run` does). Each case
is compiled, warmed up once, then timed `--repeats` times (the median is reported).
Prints a Markdown table.

  python scripts/solver_cost.py                       # n = 100, 1000 robots
  python scripts/solver_cost.py --robots 1000 --sizes 100 1000 --ticks 200
  python scripts/solver_cost.py --robots 960 --counts 1 2 4 8 16   # + several robots
  python scripts/solver_cost.py --robots 960 --counts 16 --passes auto static --counts-only

With `--counts`, every count M runs `robots / M` arenas of M robots (random start poses
in the paper arena, each robot its own network: what a `robot.count = M` grid program
runs, `swarm._rollout` vmapped over arenas), so every row steps the same number of
robots; M = 1 is the single-robot solver program (which the swarm kernel equals bit
for bit, tests/test_swarm.py). Cost per robot-step should grow at most linearly in M.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={os.cpu_count()}").strip()


from bnjax.dynamics2d import UNROLL_SLOTS as AUTO_UNROLL  # noqa: E402  (after XLA_FLAGS)


def timed(step, params, states, repeats: int) -> tuple[float, float]:
    """(compile seconds, median seconds of `repeats` calls after one warm-up) of a
    per-device rollout step that donates its states."""
    import jax

    t0 = time.perf_counter()
    compiled = step.lower(params, states).compile()
    compile_s = time.perf_counter() - t0
    states, f = compiled(params, states)  # warm-up
    jax.block_until_ready(f)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        states, f = compiled(params, states)
        jax.block_until_ready(f)
        times.append(time.perf_counter() - t0)
    return compile_s, statistics.median(times)


def measure(physics: str, n: int, robots: int, ticks: int, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    import bnjax  # noqa: F401  (sets the CPU flags before JAX starts)
    from bnjax import network as bn
    from bnjax import robot
    from bnjax.arena import paper_arena
    from bnjax.sharding import per_device, shard

    arena = paper_arena()
    keys = jax.random.split(jax.random.key(0), robots)
    nets = jax.vmap(lambda k: bn.random_network(k, n, 0.21))(keys)
    coupling = jnp.broadcast_to(jnp.arange(24, dtype=jnp.int32), (robots, 24))
    params = shard(jax.vmap(lambda nt, c: robot.make_params(nt, arena, c))(nets, coupling), robots)
    states = shard(jax.vmap(lambda k: robot.init_state(k, n, physics=physics, arena=arena))(keys), robots)
    step = per_device(jax.vmap(lambda p, s: robot._rollout(p, s, ticks)[:2]), donate_argnums=(1,))
    compile_s, t = timed(step, params, states, repeats)
    return {"physics": physics, "n": n, "robots": robots, "ticks": ticks, "compile_s": compile_s,
            "steps_per_s": robots * ticks / t, "us_per_step": t / (robots * ticks) * 1e6,
            "device": f"{jax.device_count()} x {jax.devices()[0].device_kind}"}


def use_pass(form: str) -> None:
    """Make `dynamics2d.tick` trace the contact pass `form` from now on."""
    from bnjax import dynamics2d as d2

    d2.UNROLL_SLOTS = {"auto": AUTO_UNROLL, "static": 10**6, "scan": 0}[form]


def measure_swarm(m: int, n: int, robots: int, ticks: int, repeats: int) -> dict:
    """M = 1: the single-robot solver program (what a `robot.count = 1` grid runs; its
    world has no pair slots, which zero-size arrays would otherwise need)."""
    if m == 1:
        r = measure("dynamics2d", n, robots, ticks, repeats)
        return {"m": 1, "n": n, "robots": robots, "arenas": robots, "compile_s": r["compile_s"],
                "steps_per_s": r["steps_per_s"], "us_per_step": r["us_per_step"]}
    import jax

    import bnjax  # noqa: F401
    from bnjax import robot, swarm
    from bnjax import network as bn
    from bnjax.arena import paper_arena
    from bnjax.sharding import per_device, shard

    arena = paper_arena()
    arenas = robots // m
    keys = jax.random.split(jax.random.key(0), arenas * m).reshape(arenas, m)

    def one(ks):
        nets = jax.vmap(lambda k: bn.random_network(k, n, 0.21))(ks)
        poses, _ = swarm.random_poses(ks, arena)
        params = jax.vmap(lambda nt: robot.Params(nt, arena, jax.numpy.arange(24, dtype=jax.numpy.int32), False,
                                                  0.01, 1.0, 0.1, 0.05))(nets)
        return params, swarm.init_state(jax.random.key_data(ks), n, poses, arena)

    params, states = jax.jit(jax.vmap(one))(keys)
    params, states = shard(params, arenas), shard(states, arenas)
    step = per_device(jax.vmap(lambda p, s: swarm._rollout(p, s, ticks)[:2]), donate_argnums=(1,))
    compile_s, t = timed(step, params, states, repeats)
    steps = arenas * m * ticks
    return {"m": m, "n": n, "robots": arenas * m, "arenas": arenas, "compile_s": compile_s,
            "steps_per_s": steps / t, "us_per_step": t / steps * 1e6}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--sizes", type=int, nargs="+", default=[100], help="network sizes n")
    ap.add_argument("--ticks", type=int, default=100, help="ticks per timed rollout")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--counts", type=int, nargs="*", default=[], help="robots per arena M (several robots)")
    ap.add_argument("--passes", nargs="+", default=["auto"], choices=["auto", "static", "scan"],
                    help="contact-pass forms to time side by side (several robots)")
    ap.add_argument("--counts-only", action="store_true", help="skip the rule-against-solver table")
    a = ap.parse_args(argv)
    rows = [] if a.counts_only else [measure(p, n, a.robots, a.ticks, a.repeats)
                                     for n in a.sizes for p in ("rule", "dynamics2d")]
    import jax

    print(f"robots = {a.robots}, {a.ticks} ticks a timed rollout, median of {a.repeats}; "
          f"{jax.device_count()} x {jax.devices()[0].device_kind}\n")
    if rows:
        print("| physics | n | robot-steps/s | us per robot-step | cost vs rule | compile (s) |")
        print("|---|---|---|---|---|---|")
    for r in rows:
        base = next(x for x in rows if x["n"] == r["n"] and x["physics"] == "rule")
        print(f"| {r['physics']} | {r['n']} | {r['steps_per_s']:.3g} | {r['us_per_step']:.2f} | "
              f"{base['steps_per_s'] / r['steps_per_s']:.1f}x | {r['compile_s']:.1f} |")
    if a.counts:
        print(f"\nseveral robots per arena (dynamics2d), {a.robots} robots in robots / M arenas\n")
        print("| contact pass | M | n | arenas | robot-steps/s | us per robot-step | cost vs M = 1 | "
              "per robot-step / M | compile (s) |")
        print("|---|---|---|---|---|---|---|---|---|")
        for n in a.sizes:
            for m in a.counts:
                for form in a.passes:
                    use_pass(form)
                    r = measure_swarm(m, n, a.robots, a.ticks, a.repeats)
                    if m == a.counts[0] and form == a.passes[0]:
                        base = r
                    c = r["us_per_step"] / base["us_per_step"]
                    print(f"| {form} | {r['m']} | {n} | {r['arenas']} | {r['steps_per_s']:.3g} | "
                          f"{r['us_per_step']:.2f} | {c:.2f}x | {c / r['m'] * base['m']:.2f} | "
                          f"{r['compile_s']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
