"""Check exported robots without ARGoS: drive each exported Lua controller, in a real Lua
interpreter (lupa), with the readings of bnjax's rollout from the exported start (a
stand-in for ARGoS's `robot` table, the harness of tests/test_export.py), then read the
log it wrote back with `bnjax import-log`'s comparison. With an export made with
`--noise 0` the comparison is exact; with the run's noise, bnjax's readings carry bnjax's
own noise stream, which the stand-in passes to the controller, so it is exact too (in
ARGoS the noise stream is ARGoS's and only the statistics can agree).

  python scripts/check_export.py results/export/best/row372 [more export dirs] [--ticks 2400]

An arena export (several robots per arena) is checked robot by robot: each controller on
its robot's part of the arena's rollout, every robot's log against it.

Needs the development extras (lupa). Prints one line per export; exits 1 when any export
is not an export directory or its log does not match.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def check(d: Path, ticks: int) -> tuple[str, bool]:
    """(one line on the export `d`, whether the controller's log matched bnjax tick for tick)."""
    from test_export import LuaRobot

    from bnjax import export

    if not (d / export.EXPORT_INFO).is_file():
        return f"{d}: not an export directory (no {export.EXPORT_INFO}; `bnjax export` writes one per row or arena)", False
    info = json.loads((d / export.EXPORT_INFO).read_text())
    recs, _ = export.comparison_rollout(d, ticks)
    arena = "robots" in info  # several robots: one record, controller and log per robot
    recs = recs if arena else [recs]
    with tempfile.TemporaryDirectory() as tmp:
        names = ([(export.robot_file(export.CONTROLLER_FILE, j), export.robot_file(export.LOG_FILE, j))
                  for j in range(info["robots"])] if arena else [(export.CONTROLLER_FILE, export.LOG_FILE)])
        for rec, (ctrl, logname) in zip(recs, names):
            rec = type(rec)(*[np.asarray(x) for x in rec])
            log = Path(tmp) / logname
            src = (d / ctrl).read_text().replace(f'"{logname}"', json.dumps(str(log)))
            lua = LuaRobot(src, positioning="quaternion")
            lua.init()
            lua.run(rec.readings, poses=np.concatenate([rec.pos, rec.heading[:, None]], axis=1))
            lua.g.destroy()
        cmp = export.import_log(d, tmp if arena else Path(tmp) / export.LOG_FILE)
    what = f"{info['robots']} robots of one arena, " if arena else ""
    lines = cmp.summary().splitlines()
    said = lines[0]
    if arena and cmp.ok:
        worst = max(c.max_fitness_diff for c in cmp.robots)
        said = (f"every robot: {cmp.robots[0].ticks_compared} ticks compared, identical sensor and wheel bits; "
                f"fitness within {worst:.3g}")
    elif arena:
        said = "; ".join(line for line in lines if "divergence" in line)
    return (f"{d}: {what}n = {info['n']}, bias {info['bias']}, replica {info['replica']}, mode {info['mode']}, "
            f"noise {info['noise']}: {ticks} ticks, {said}"), cmp.ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--ticks", type=int, default=2400)
    a = ap.parse_args(argv)
    bad = 0
    for d in a.dirs:
        line, ok = check(d, a.ticks)
        print(line, flush=True)
        bad += not ok
    if bad:
        print(f"{bad} of {len(a.dirs)} failed the check")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
