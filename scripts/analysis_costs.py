"""The cost of each measure of `bnjax analyse`, per network, at n = 100 and n = 1000.

Builds B robots of the authors' preset (their life's first trial: the identity coupling,
the fixed start), replays one 1200-tick trial and runs `bnjax.analyse.measure_batch` on
them with `bnjax analyse`'s defaults (history 2, Miller-Madow, no surrogates, 1000
Derrida pairs per distance, 100 attractor starts capped at 10^4 steps, internal nodes
chosen as the command does). The first call compiles; the next `--repeats` calls are
timed, and the median per network is printed as a Markdown table (and the first call,
compilation included, per batch). The attractor search costs depend on the regime, so
every size runs at two biases.

  python scripts/analysis_costs.py                      # B = 4, n = 100 and 1000, b = 0.21 and 0.5
  python scripts/analysis_costs.py --batch 8 --repeats 3 --sizes 100
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def robots(n: int, bias: float, count: int):
    """(params, state, ticks) of `count` robots at the start of their lives (stacked)."""
    import jax

    from bnjax import adaptation, grid
    from bnjax import config as cfg

    exp = cfg.from_dict({"experiment": {"name": "costs", "preset": "authors", "seed": 0, "replicas": count},
                         "network": {"n": n, "bias": bias}})
    cells = exp.programs()[0]
    program = grid.program_of(cells)
    _, params, life = grid.make_batch(exp, cells, list(range(len(cells))), program, grid.arena_of(cells[0]))
    params = jax.vmap(lambda p, g: adaptation.trial_params(p, g, program.protocol))(params, life.candidate)
    return params, life.sim, program.protocol.ticks


def measure(n: int, bias: float, count: int, repeats: int) -> dict:
    from bnjax import analyse

    params, state, ticks = robots(n, bias, count)
    stream = ticks
    m, why = analyse.resolve_internal_nodes(None, n, stream, "costs")
    opts = {"trials": 1, "history": 2, "estimator": "miller-madow", "surrogates": 0, "derrida_samples": 1000,
            "attractor_starts": 100, "max_steps": 10_000, "internal_nodes": m, "phi_reason": why, "seed": 0,
            "strict": False}
    first: dict = {}
    t = time.perf_counter()
    cols, *_ = analyse.measure_batch(params, state, ticks, list(range(count)), opts, first)
    total_first = time.perf_counter() - t
    runs = []
    for _ in range(repeats):
        tm: dict = {}
        analyse.measure_batch(params, state, ticks, list(range(count)), opts, tm)
        runs.append(tm)
    per = {k: float(np.median([r[k]["total_s"] / r[k]["networks"] for r in runs])) for k in runs[0]}
    capped = int(np.sum(cols["attractor_capped"]))
    return {"per_network": per, "first": {k: v["total_s"] for k, v in first.items()}, "first_total": total_first,
            "capped": capped, "starts": 100 * count, "internal_nodes": m}


LABELS = {
    "rollout": "replay the trial (`robot.rollout`, record)",
    "replay": "node trajectory (`replay`)",
    "sensitivity_open": "`average_sensitivity`",
    "derrida_open": "`derrida` (d = 1..10, 1000 pairs)",
    "attractors": "`attractors` (100 starts, cap 10^4)",
    "sensitivity_closed": "`closed_loop_sensitivity` (visited + uniform)",
    "derrida_closed": "`closed_loop_derrida` (d = 1..10, 1000 draws)",
    "overwrites": "`overwrites`",
    "wheel_info": "wheel pair: entropy rate, PI, AIS (k = 2)",
    "state_info_and_te": "state entropy rate / PI and the two TEs (one network at a time)",
    "phi": "Phi_E over the internal nodes (all bipartitions)",
}


def _ms(s: float) -> str:
    return f"{s * 1e3:.3g} ms" if s < 1 else f"{s:.3g} s"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=4, help="robots per vmapped call (B)")
    ap.add_argument("--repeats", type=int, default=1, help="timed calls after the compiling one")
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 1000])
    ap.add_argument("--biases", type=float, nargs="+", default=[0.21, 0.5])
    a = ap.parse_args(argv)
    import jax

    res = {(n, b): measure(n, b, a.batch, a.repeats) for n in a.sizes for b in a.biases}
    keys = list(res[next(iter(res))]["per_network"])
    head = " | ".join(f"n = {n}, b = {b}" for n, b in res)
    print(f"Per network, median of {a.repeats} call(s) of B = {a.batch} networks after a compiling call; "
          f"{jax.default_backend()} ({platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}).\n")
    print(f"| measure | {head} | first call (compiles), n = {a.sizes[0]} |")
    print("|---" * (len(res) + 2) + "|")
    for k in keys:
        cells = " | ".join(_ms(r["per_network"][k]) for r in res.values())
        print(f"| {LABELS.get(k, k)} | {cells} | {_ms(res[(a.sizes[0], a.biases[0])]['first'][k])} |")
    tot = " | ".join(_ms(sum(r["per_network"].values())) for r in res.values())
    print(f"| **all measures** | {tot} | {_ms(res[(a.sizes[0], a.biases[0])]['first_total'])} |")
    caps = ", ".join(f"n = {n}, b = {b}: {r['capped']}/{r['starts']}" for (n, b), r in res.items())
    print(f"\nAttractor starts capped: {caps}. Internal nodes: "
          f"{res[next(iter(res))]['internal_nodes']} (1200 ticks, history 2).")


if __name__ == "__main__":
    main()
