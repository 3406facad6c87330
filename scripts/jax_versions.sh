#!/usr/bin/env bash
# The test suite, and the quick reference, under other JAX versions than CI's pinned one.
#
#   scripts/jax_versions.sh [PYTHON] [VERSION ...]
#   scripts/jax_versions.sh /root/.pyenv/versions/3.12.1/bin/python3.12 0.11.2 0.12.1
#
# JAX 0.11 and later need Python >= 3.12 (CI's Python 3.11 gets 0.10.2). For each version
# this makes a venv under ${VENVS:-/tmp}/venv-jaxVERSION, installs bnjax with its
# development extras and that jax/jaxlib, runs the whole suite, then runs
# configs/quick.toml replicas 0-1 and compares them with ../shared/reference/quick_history.npz
# when that file exists. Logs: ${VENVS:-/tmp}/jax-VERSION-{install,tests,quick}.log.
# README "Which JAX" gives the results of the last run.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${1:-python3.12}
shift || true
VERSIONS=${*:-0.11.2 0.12.1}
VENVS=${VENVS:-/tmp}
REF=../shared/reference/quick_history.npz
status=0
for v in $VERSIONS; do
  d="$VENVS/venv-jax$v"
  echo "== JAX $v ($d)"
  if [ ! -x "$d/bin/python" ]; then
    "$PY" -m venv "$d" && "$d/bin/pip" install -q --upgrade pip || { echo "cannot make a venv with $PY"; exit 2; }
  fi
  if ! "$d/bin/pip" install -q -e ".[dev]" "jax==$v" "jaxlib==$v" > "$VENVS/jax-$v-install.log" 2>&1; then
    echo "install failed: $VENVS/jax-$v-install.log"; status=1; continue
  fi
  "$d/bin/python" -m pytest -q -p no:cacheprovider > "$VENVS/jax-$v-tests.log" 2>&1
  echo "tests (rc $?): $(tail -1 "$VENVS/jax-$v-tests.log")"
  if [ -f "$REF" ]; then
    out=$(mktemp -d)
    "$d/bin/bnjax" run configs/quick.toml --replicas 2 --out "$out/q" --no-progress > "$VENVS/jax-$v-quick.log" 2>&1
    "$d/bin/python" - "$out/q/history.npz" "$REF" <<'EOF'
import sys
import numpy as np
got, ref = np.load(sys.argv[1]), np.load(sys.argv[2])
key = lambda d, i: (int(d["n"][i]), float(d["bias"][i]), str(d["encoding"][i]), int(d["replica"][i]))
where = {key(ref, j): j for j in range(len(ref["n"]))}
fields = ("fitness", "accepted", "q", "best_fitness")
same = sum(all(np.array_equal(got[f][i], ref[f][where[key(got, i)]]) for f in fields) for i in range(len(got["n"])))
print(f"quick reference: {same} of {len(got['n'])} rows identical to {sys.argv[2]}")
EOF
    rm -rf "$out"
  fi
done
exit $status
