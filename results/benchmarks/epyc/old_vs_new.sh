#!/usr/bin/env bash
# Old against new through the CLI, alternating: `bnjax run` on CONFIG (default
# configs/authors.toml) with trials = TRIALS (default 100) and --replicas REPLICAS (default 50), ROUNDS times
# (default 3), each tree in turn, printing each run's wall time and metadata elapsed_s and
# comparing the two results.csv.
#   bash results/benchmarks/epyc/old_vs_new.sh [OLD_REV]   # default 48ae449 (before issue 15's kernels)
# PYTHON=path/to/python picks the interpreter (the venv the README makes); WORK (default
# a new temporary directory) holds the old tree's worktree, the config and the runs.
set -uo pipefail
root=$(cd "$(dirname "$0")/../../.." && pwd)
old_rev=${1:-48ae449}
PY=${PYTHON:-$root/.venv/bin/python}
WORK=${WORK:-$(mktemp -d)}
git -C "$root" worktree add --detach "$WORK/old" "$old_rev" > /dev/null || exit 1
trap 'git -C "$root" worktree remove --force "$WORK/old"' EXIT
sed -e "s/^trials = [0-9]*/trials = ${TRIALS:-100}/" "$root/${CONFIG:-configs/authors.toml}" > "$WORK/run.toml"
cd "$WORK"  # not the repository root, so PYTHONPATH decides which tree's bnjax runs
for i in $(seq 1 "${ROUNDS:-3}"); do
  for tag in old new; do
    if [ $tag = old ]; then tree=$WORK/old; else tree=$root; fi
    s=$(date +%s.%N)
    PYTHONPATH=$tree "$PY" -m bnjax.cli run run.toml --replicas "${REPLICAS:-50}" --out "$tag$i" --no-progress > "$tag$i.log" 2>&1 || { echo "$tag round $i failed: $WORK/$tag$i.log"; exit 1; }
    e=$(date +%s.%N)
    el=$("$PY" -c "import json; print(json.load(open('$tag$i/metadata.json'))['elapsed_s'])")
    echo "$tag round $i wall $(echo "$e - $s" | bc) elapsed_s $el"
  done
  cmp -s "old$i/results.csv" "new$i/results.csv" && echo "round $i results.csv same" || echo "round $i results.csv DIFFER"
done
