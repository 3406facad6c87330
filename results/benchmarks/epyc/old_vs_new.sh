#!/usr/bin/env bash
# old (48ae449, before issue 15's kernels) vs new (HEAD) through the CLI, alternating
cd /tmp
PY=/work/main/.venv/bin/python
sed -e 's/^trials = 1200.*/trials = 100/' /work/main/configs/authors.toml > /tmp/ab/authors100.toml
for i in 1 2 3; do
  for tag in old new; do
    if [ $tag = old ]; then tree=/tmp/old; else tree=/work/main; fi
    rm -rf /tmp/ab/$tag$i
    s=$(date +%s.%N)
    PYTHONPATH=$tree $PY -m bnjax.cli run /tmp/ab/authors100.toml --replicas 50 --out /tmp/ab/$tag$i --no-progress > /tmp/ab/$tag$i.log 2>&1
    e=$(date +%s.%N)
    el=$($PY -c "import json; print(json.load(open('/tmp/ab/$tag$i/metadata.json'))['elapsed_s'])")
    echo "$tag round $i wall $(echo "$e - $s" | bc) elapsed_s $el"
  done
  cmp /tmp/ab/old$i/results.csv /tmp/ab/new$i/results.csv && echo "round $i results.csv same"
done
