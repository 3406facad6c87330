#!/usr/bin/env bash
# Regenerate everything in results/ from the committed configs (see results/REPRODUCTION.md).
#   bash scripts/reproduce.sh            # the replica counts used for results/ on a 2-core CPU
#   REPLICAS_PAPER=200 bash scripts/reproduce.sh   # a smaller paper grid (its first replicas, same numbers)
# It calls `bnjax` and `python` from PATH: activate the environment bnjax is installed in
# first (`. .venv/bin/activate` after the README's install).
set -euo pipefail
cd "$(dirname "$0")/.."
RA=${REPLICAS_AUTHORS:-100}
RP=${REPLICAS_PAPER:-1000}
RUNS=${RUNS:-runs}
run() {  # run or resume a run directory
  local cfg=$1 out=$2; shift 2
  if [ -f "$out/metadata.json" ]; then bnjax resume "$out" --no-progress; else bnjax run "$cfg" --out "$out" "$@" --no-progress; fi
}
run configs/authors.toml "$RUNS/authors" --replicas "$RA"
run configs/paper.toml "$RUNS/paper" --replicas "$RP"
for c in configs/controlled/*.toml; do run "$c" "$RUNS/controlled/$(basename "$c" .toml)"; done
for name in authors paper; do
  rm -rf "results/$name"; mkdir -p "results/$name"
  bnjax report "$RUNS/$name" --out "results/$name"
  cp "$RUNS/$name/config.toml" "$RUNS/$name/metadata.json" "$RUNS/$name/results.csv" "results/$name/"
done
python scripts/reproduction_tables.py "$RUNS" > results/reproduction_tables.md
