"""Speed of the full closed loop, measured side by side in one run on one machine.

  (a) numpy: the plain NumPy reference (bnjax.reference), one robot, Python loops;
  (b) numba: a hand-compiled batch loop (scripts/numba_loop.py, `prange` over robots);
  (c) bnjax: the jitted, vmapped batch (`bnjax.rollout` under `jax.vmap`), each device's
      rows in cache-sized blocks as `bnjax run` runs them (`--block`, `bnjax.blocks`), in
      the default deterministic mode (FMA off), with BNJAX_CPU_FMA=1, and with the opt-in
      noise stream `sensing.noise_stream = "threefry16"` (bnjax-threefry16).

Each measurement runs in a fresh subprocess, so compile time and peak memory (max RSS)
belong to it alone. Throughput is the median of `--repeats` timed runs after a warm-up.
Writes a Markdown table, a CSV, a JSON and a plot into --out.

  python scripts/benchmark.py                       # R in {100, 1000, 10000, 20000}, n in {100, 1000}
  python scripts/benchmark.py --robots 1000 --sizes 100 --quick
  python scripts/benchmark.py --impls numba bnjax --rounds 3   # the goal ratios, paired round by round

Within a round the implementations of one (n, R) cell run one after the other, so the two
sides of a ratio are measured a few seconds apart; with --rounds K each ratio is the
median of K such pairs (this machine's speed drifts by about 15 % over an hour).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _worker(impl: str, n: int, robots: int, ticks: int, repeats: int, block: int = 0) -> dict:
    if impl == "bnjax-fma":
        os.environ["BNJAX_CPU_FMA"] = "1"
    if impl.startswith("bnjax") and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        # like the CLI: one host device per core, replicas sharded over them (numba uses every core too)
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={os.cpu_count()}").strip()
    import jax
    import jax.numpy as jnp
    import numpy as np

    import bnjax  # noqa: F401  (sets the XLA flags first)
    from bnjax import network as bn
    from bnjax import robot
    from bnjax.arena import paper_arena

    arena = paper_arena()
    keys = jax.random.split(jax.random.key(0), robots)
    nets = jax.vmap(lambda k: bn.random_network(k, n, 0.21))(keys)
    coupling = jnp.broadcast_to(jnp.arange(24, dtype=jnp.int32), (robots, 24))
    out = {"impl": impl, "n": n, "robots": robots, "ticks": ticks}
    times = []
    if impl.startswith("bnjax"):
        from bnjax.sharding import per_device, shard

        stream = "threefry16" if impl == "bnjax-threefry16" else "threefry"
        params = shard(jax.vmap(lambda nt, c: robot.make_params(nt, arena, c, noise_stream=stream))(nets, coupling),
                       robots)
        states = shard(jax.vmap(lambda k: robot.init_state(k, n))(keys), robots)
        out["devices"] = jax.device_count()
        out["platform"] = jax.default_backend()
        from bnjax import blocks

        # as `bnjax run` does: each device's rows in cache-sized blocks (`run.block_robots`)
        rows = blocks.block_rows(block, n)
        out["block"] = rows
        run = blocks.vmap_blocked(lambda x: robot._rollout(x[0], x[1], ticks)[:2], rows)
        step = per_device(lambda p, s: run((p, s)), donate_argnums=(1,))
        t0 = time.perf_counter()
        compiled = step.lower(params, states).compile()
        out["compile_s"] = time.perf_counter() - t0
        states, f = compiled(params, states)
        jax.block_until_ready(f)
        for _ in range(repeats):
            t0 = time.perf_counter()
            states, f = compiled(params, states)
            jax.block_until_ready(f)
            times.append(time.perf_counter() - t0)
    elif impl == "numba":
        sys.path.insert(0, str(HERE))
        from numba_loop import run_ticks

        inputs = np.asarray(nets.inputs)
        tables = np.asarray(nets.tables)
        outputs = np.array([n - 1, n - 2])
        boxes = np.concatenate([np.asarray(arena.box_lo), np.asarray(arena.box_hi)], 1).astype(np.float64)
        c = np.asarray(coupling)
        nodes = np.zeros((robots, n), np.uint8)
        pose = np.tile([-1.25, 0.0, -np.pi / 2], (robots, 1))
        vel = np.zeros((robots, 3))
        wheels = np.zeros((robots, 2), np.int64)
        bits = np.zeros((robots, 24), np.uint8)
        primed = np.zeros(robots, np.bool_)
        fsum = np.zeros(robots)
        args = (inputs, tables, outputs, c, boxes, nodes, pose, vel, wheels, bits, primed, 0.01, fsum)
        t0 = time.perf_counter()
        run_ticks(1, *args)
        out["compile_s"] = time.perf_counter() - t0
        for _ in range(repeats):
            t0 = time.perf_counter()
            run_ticks(ticks, *args)
            times.append(time.perf_counter() - t0)
    else:  # numpy reference, one robot
        from bnjax.reference import ReferenceRobot

        boxes = np.concatenate([np.asarray(arena.box_lo), np.asarray(arena.box_hi)], 1)
        rr = ReferenceRobot(np.asarray(nets.inputs[0]), bn.unpack_tables(np.asarray(nets.tables[0])), (n - 1, n - 2),
                            boxes, [], np.arange(24))
        rng = np.random.default_rng(0)
        out["compile_s"] = 0.0
        out["robots"] = 1
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(ticks):
                rr.step(0.01 * rng.uniform(-1, 1, 24))
            times.append(time.perf_counter() - t0)
    times.sort()
    med = times[len(times) // 2]
    out["seconds_median"] = med
    out["robot_steps_per_s"] = out["robots"] * ticks / med
    out["node_updates_per_s"] = out["robot_steps_per_s"] * n
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def _machine() -> str:
    from bnjax.rundir import cpu_model  # the run directories' metadata records the same name

    return f"{cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, Python {platform.python_version()}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 1000])
    ap.add_argument("--robots", type=int, nargs="+", default=[100, 1000, 10000, 20000])
    ap.add_argument("--impls", nargs="+", default=["numpy", "numba", "bnjax", "bnjax-fma", "bnjax-threefry16"])
    ap.add_argument("--ticks", type=int, default=None, help="ticks per timed run (default: ~2e6 robot-steps)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="fewer ticks and repeats")
    ap.add_argument("--budget", type=float, default=1e6, help="robot-steps per timed run (batched impls)")
    ap.add_argument("--out", default="results/benchmarks")
    ap.add_argument("--grid-runs", nargs="*", default=[],
                    help="finished `bnjax run` directories whose whole-grid wall time to add to the table")
    ap.add_argument("--block", type=int, default=0,
                    help="bnjax: robots a device runs at once (`run.block_robots`; 0 automatic, as the CLI)")
    ap.add_argument("--rounds", type=int, default=1,
                    help="run every cell this many times, round after round; the table gives medians over "
                         "rounds and the bnjax/numba ratio as the median of each round's ratio (paired)")
    ap.add_argument("--worker", nargs=6, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        impl, n, r, t, rep, block = args.worker
        print(json.dumps(_worker(impl, int(n), int(r), int(t), int(rep), int(block))))
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    budget = 5e5 if args.quick else args.budget
    batched = [i for i in args.impls if i != "numpy"]
    for rnd in range(args.rounds):
        for n in args.sizes:
            # the impls of one cell run back to back, so a cell's ratio is measured minutes
            # (not a whole run) apart; numpy is one robot, once
            cells = ([("numpy", 1)] if "numpy" in args.impls and rnd == 0 else []) + \
                [(impl, r) for r in args.robots for impl in batched]
            for impl, r in cells:
                ticks = args.ticks or (200 if impl == "numpy" else max(20, int(budget / r)))
                if impl == "numpy" and not args.ticks:
                    ticks = 100 if n >= 1000 else 300
                reps = 1 if (args.quick or impl == "numpy") else args.repeats
                cmd = [sys.executable, __file__, "--worker", impl, str(n), str(r), str(ticks), str(reps), str(args.block)]
                res = subprocess.run(cmd, capture_output=True, text=True)
                if res.returncode:
                    print(res.stderr[-2000:], file=sys.stderr)
                    raise SystemExit(f"worker failed: {impl} n={n} R={r}")
                row = json.loads(res.stdout.strip().splitlines()[-1])
                row["round"] = rnd
                rows.append(row)
                print(f"round {rnd} {impl:9s} n={n:5d} R={row['robots']:6d}  {row['robot_steps_per_s']:12.4g} robot-steps/s  "
                      f"compile {row['compile_s']:6.2f} s  peak {row['peak_rss_mb']:7.0f} MB", flush=True)
    _write(rows, out, [_grid_run(d) for d in args.grid_runs])


def _grid_run(directory: str) -> dict:
    """Whole-grid throughput of a finished CLI run (its metadata.json)."""
    meta = json.loads((Path(directory) / "metadata.json").read_text())
    if meta.get("status") != "finished":
        raise SystemExit(f"{directory}: the run has not finished (status {meta.get('status')!r})")
    return {"run": Path(directory).name, "name": meta["name"], "robot_steps": meta["robot_steps_done"],
            "elapsed_s": meta["elapsed_s"], "devices": meta["device_count"], "platform": meta["platform"],
            "start_time": meta["start_time"]}


def _write(rows, out: Path, grids=()) -> None:
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def runs(impl, n, r=None):
        return [x for x in rows if x["impl"] == impl and x["n"] == n and (r is None or x["robots"] == r)]

    def get(impl, n, r=None):
        """One cell: its row, or with several rounds the median of each figure over them."""
        xs = runs(impl, n, r)
        if len(xs) <= 1:
            return xs[0] if xs else None
        med = {k: statistics.median(x[k] for x in xs) for k in
               ("robot_steps_per_s", "node_updates_per_s", "compile_s", "seconds_median")}
        return {**xs[0], **med, "peak_rss_mb": max(x["peak_rss_mb"] for x in xs), "rounds": len(xs)}

    def ratio(a, b, n, r):
        """Median over rounds of a's robot-steps/s over b's in the same round, and its range."""
        by_round = {x.get("round", 0): x["robot_steps_per_s"] for x in runs(b, n, r)}
        qs = [x["robot_steps_per_s"] / by_round[x.get("round", 0)] for x in runs(a, n, r)
              if x.get("round", 0) in by_round]
        if not qs:
            return "-"
        return f"{statistics.median(qs):.2f}" + (f" ({min(qs):.2f}-{max(qs):.2f})" if len(qs) > 1 else "")

    machine = _machine()
    lines = ["# Closed-loop benchmark", "", f"Machine: {machine}.", "",
             "Robot-steps per second (median of timed runs after a warm-up; each cell its own process"
             + (f"; {max(x.get('round', 0) for x in rows) + 1} rounds, medians over them, a ratio the median of each "
                "round's ratio with its range in brackets" if any(x.get("round", 0) for x in rows) else "") + "). "
             "`bnjax/numba` is the goal ratio (>= 1.0 in every cell, issue 15); `bnjax/numpy` compares with the one-robot NumPy reference.", "",
             "| n | R | numpy (1 robot) | numba | bnjax | bnjax (FMA on) | bnjax (threefry16) | bnjax/numba | "
             "threefry16/numba | bnjax/numpy | node-updates/s (bnjax) | bnjax block | compile bnjax (s) | "
             "peak MB bnjax | peak MB numba |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for n in sorted({x["n"] for x in rows}):
        ref = get("numpy", n)
        for r in sorted({x["robots"] for x in rows if x["impl"] != "numpy" and x["n"] == n}):
            nb, bj, bf = get("numba", n, r), get("bnjax", n, r), get("bnjax-fma", n, r)
            b16 = get("bnjax-threefry16", n, r)

            def f(x, k="robot_steps_per_s", fmt="{:.3g}"):
                return fmt.format(x[k]) if x else "-"

            rb, r16 = ratio("bnjax", "numba", n, r), ratio("bnjax-threefry16", "numba", n, r)
            rref = f"{bj['robot_steps_per_s'] / ref['robot_steps_per_s']:.0f}" if (bj and ref) else "-"
            lines.append(f"| {n} | {r} | {f(ref)} | {f(nb)} | {f(bj)} | {f(bf)} | {f(b16)} | {rb} | {r16} | {rref} | "
                         f"{f(bj, 'node_updates_per_s')} | {f(bj, 'block', '{}')} | {f(bj, 'compile_s', '{:.1f}')} | {f(bj, 'peak_rss_mb', '{:.0f}')} | "
                         f"{f(nb, 'peak_rss_mb', '{:.0f}')} |")
    if grids:
        lines += ["", "Whole grids through the CLI (`bnjax run`: adaptation, history and a checkpoint every chunk "
                  "included; elapsed time from the run's metadata.json, compile included):", "",
                  "| run | config | robot-steps | wall time (min) | robot-steps/s | devices | started |",
                  "|---|---|---|---|---|---|---|"]
        for g in grids:
            lines.append(f"| {g['run']} | {g['name']} | {g['robot_steps']:.3g} | {g['elapsed_s'] / 60:.1f} | "
                         f"{g['robot_steps'] / g['elapsed_s']:.3g} | {g['devices']} {g['platform']} | {g['start_time']} |")
    (out / "benchmark.md").write_text("\n".join(lines) + "\n")
    (out / "benchmark.json").write_text(json.dumps({"machine": machine, "rows": rows, "grids": list(grids)}, indent=1))
    with open(out / "benchmark.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=sorted({k for x in rows for k in x}))
        w.writeheader()
        w.writerows(rows)
    fig, axes = plt.subplots(1, len({x["n"] for x in rows}), figsize=(10, 3.8), squeeze=False)
    for ax, n in zip(axes[0], sorted({x["n"] for x in rows})):
        for impl in ("numba", "bnjax", "bnjax-fma", "bnjax-threefry16"):
            pts = [(r, get(impl, n, r)["robot_steps_per_s"]) for r in sorted({x["robots"] for x in runs(impl, n)})]
            if pts:
                ax.plot(*zip(*pts), "o-", label=impl)
        ref = get("numpy", n)
        if ref:
            ax.axhline(ref["robot_steps_per_s"], color="0.5", ls="--", label="numpy (1 robot)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("robots R")
        ax.set_ylabel("robot-steps / s")
        ax.set_title(f"n = {n}")
        ax.legend(fontsize=7)
    fig.suptitle(machine, fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "benchmark.png", dpi=110)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
