"""Re-run a few replicas of a finished run directory with the current code (as a sub-grid)
and compare every trial's fitness and decision with the stored history, bit for bit.

  python scripts/check_subgrid.py runs/paper --n 100 --bias 0.21 --encoding direct --replicas 0 1
"""

import argparse

import numpy as np

from bnjax.grid import Grid, run_grid
from bnjax.report import load_run

ap = argparse.ArgumentParser()
ap.add_argument("run")
ap.add_argument("--n", type=int, required=True)
ap.add_argument("--bias", type=float, required=True)
ap.add_argument("--encoding", default="direct")
ap.add_argument("--replicas", type=int, nargs="+", required=True)
a = ap.parse_args()
exp, hist, _ = load_run(a.run)
done = int(hist["epochs_done"])
g = Grid(sizes=(a.n,), biases=(a.bias,), encodings=(a.encoding,), replicas=tuple(a.replicas), seed=exp.grid.seed)
res = run_grid(exp.protocol.replace(trials=done), g, chunk_epochs=exp.chunk_epochs)[a.n]["history"]
ok = True
for i, r in enumerate(a.replicas):
    m = np.flatnonzero((hist["n"] == a.n) & np.isclose(hist["bias"], a.bias) & (hist["encoding"] == a.encoding)
                       & (hist["replica"] == r))[0]
    same = np.array_equal(res.fitness[i], hist["fitness"][m, :done]) and np.array_equal(res.accepted[i],
                                                                                        hist["accepted"][m, :done])
    ok &= same
    print(f"replica {r}: {done} trials {'identical' if same else 'DIFFERENT'}; best {hist['best_fitness'][m, done - 1]:.6f}")
raise SystemExit(0 if ok else 1)
