#!/usr/bin/env bash
# Issue 15's performance goals on this machine's CPU, in one command.
#
#   bash scripts/cpu_cross_check.sh [OUT]          # about 75 min on the 2-core Xeon, 115 on the EPYC
#   GRIDS=0 bash scripts/cpu_cross_check.sh [OUT]  # the benchmark alone, about 15 min
# (in the venv the README makes, with the `bench` extra: pip install -e ".[bench]";
#  PYTHON=path/to/python picks another interpreter)
#
# The brief asks that a speed goal hold on every CPU this project runs on (its sessions
# have run on an AMD EPYC and on an Intel Xeon, and the Numba ratio differs between them).
# This measures all of them here, with nothing else of ours running:
#   1. scripts/benchmark.py: numba, bnjax and bnjax-threefry16, n = 100 and 1000,
#      R = 100 to 20000, three rounds, each ratio the median of its rounds' pairs;
#      goal: bnjax >= 1.0x numba in every cell;
#   2. the full `authors` grid through the CLI (goal: under 20 min by its metadata's
#      elapsed_s) and the full 1000-replica `paper` grid (under 45 min, peak memory under
#      4 GB by /usr/bin/time), each results.csv compared byte for byte with the stored one;
#   3. a summary of each goal, printed and written to OUT/goals.md.
# OUT defaults to results/benchmarks/<cpu> (xeon, epyc, or the vendor's name). The grid
# runs go to ${RUNS:-/tmp}/cross-check-{authors,paper}; their metadata.json is copied into
# OUT as {authors,paper}_grid_metadata_<commit>.json.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
model=$(grep -m1 '^model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')
case "$model" in
  *EPYC*) tag=epyc ;;
  *Xeon*) tag=xeon ;;
  *) tag=$(grep -m1 '^vendor_id' /proc/cpuinfo | cut -d: -f2 | tr -d ' ' | tr 'A-Z' 'a-z') ;;
esac
OUT=${1:-results/benchmarks/$tag}
RUNS=${RUNS:-/tmp}
commit=$(git rev-parse --short HEAD)
mkdir -p "$OUT"
echo "== $model -> $OUT (commit $commit)"

"$PY" scripts/benchmark.py --impls numpy numba bnjax bnjax-threefry16 --rounds 3 --out "$OUT" || exit 1

if [ "${GRIDS:-1}" != 0 ]; then
  for name in authors paper; do
    run="$RUNS/cross-check-$name"
    rm -rf "$run"
    echo "== full $name grid -> $run"
    /usr/bin/time -v -o "$OUT/${name}_grid_time_$commit.txt" \
      "$PY" -m bnjax.cli run "configs/$name.toml" --out "$run" --no-progress || exit 1
    cp "$run/metadata.json" "$OUT/${name}_grid_metadata_$commit.json"
    if cmp -s "$run/results.csv" "results/$name/results.csv"; then
      echo "results.csv: byte for byte results/$name/results.csv"
    else
      echo "results.csv: DIFFERS from results/$name/results.csv"; exit 1
    fi
  done
fi

"$PY" - "$OUT" "$commit" <<'PY'
import json, re, sys
from pathlib import Path

out, commit = Path(sys.argv[1]), sys.argv[2]
bench = json.loads((out / "benchmark.json").read_text())
rows = bench["rows"]
goals, cells = [], []
worst = None
for n in sorted({r["n"] for r in rows if r["impl"] == "bnjax"}):
    for R in sorted({r["robots"] for r in rows if r["impl"] == "bnjax" and r["n"] == n}):
        nb = {r.get("round", 0): r["robot_steps_per_s"] for r in rows if r["impl"] == "numba" and r["n"] == n and r["robots"] == R}
        qs = sorted(r["robot_steps_per_s"] / nb[r.get("round", 0)] for r in rows
                    if r["impl"] == "bnjax" and r["n"] == n and r["robots"] == R and r.get("round", 0) in nb)
        med = qs[len(qs) // 2]
        worst = med if worst is None else min(worst, med)
        cells.append(f"- n = {n}, R = {R}: bnjax / numba {med:.2f} (rounds {', '.join(f'{q:.2f}' for q in qs)})")
goals.append(f"- **bnjax >= 1.0x numba in every cell: {'met' if worst >= 1.0 else 'NOT met'}** (worst cell's median {worst:.2f})")
for name, goal in (("authors", 20), ("paper", 45)):
    meta = out / f"{name}_grid_metadata_{commit}.json"
    if not meta.exists():
        goals.append(f"- {name} grid: not run")
        continue
    m = json.loads(meta.read_text())
    mins = m["elapsed_s"] / 60
    tv = (out / f"{name}_grid_time_{commit}.txt").read_text()
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", tv).group(1)) / 1e6
    extra = f", peak memory {rss:.2f} GB (goal 4)" if name == "paper" else f", peak memory {rss:.2f} GB"
    if m.get("cpu_s") is not None:  # the machine's share the run got, and what the hypervisor took
        extra += f"; CPU {100 * m['cpu_s'] / (m['elapsed_s'] * m['cpu_count']):.0f} % of {m['cpu_count']} cores"
        if m.get("steal_s") is not None:
            extra += f", hypervisor steal {100 * m['steal_s'] / (m['elapsed_s'] * m['cpu_count']):.1f} %"
    goals.append(f"- **full {name} grid under {goal} min: {'met' if mins < goal else 'NOT met'}** "
                    f"({mins:.2f} min by elapsed_s{extra}; {m['start_time']} to {m['end_time']})")
text = "\n".join([f"# Issue 15's goals on {bench['machine']} (commit {commit})", "", *goals, "",
                  "The cells (`benchmark.md` beside this file has the whole table):", "", *cells]) + "\n"
(out / "goals.md").write_text(text)
print(text)
PY
