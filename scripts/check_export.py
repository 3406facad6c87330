"""Check exported robots without ARGoS: drive each exported Lua controller, in a real Lua
interpreter (lupa), with the readings of bnjax's rollout from the exported start (a
stand-in for ARGoS's `robot` table, the harness of tests/test_export.py), then read the
log it wrote back with `bnjax import-log`'s comparison. A `--mode adapt` export runs in
closed loop, a trial at a time: bnjax rolls out each trial with the couplings the
controllers chose at the previous trial's end, and import-log checks their decisions. With an export made with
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
import random
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def stand_in(d: Path, ticks: int, log_dir: Path, seed: int = 0) -> dict:
    """Run the export `d` for `ticks` ticks with the stand-in for ARGoS: every controller
    of it in its own Lua state (lupa), fed its robot's readings and poses of bnjax's replay
    (`export.ExportReplay`), writing its log into `log_dir` under its own name. Mode adapt
    runs in closed loop, a trial at a time: each trial is rolled out with the couplings (and
    the truth tables, output nodes or input links, for those mechanisms) the controllers
    chose at the previous trial's end.
    The draws are the stand-in's own, fixed by `seed`: a math.random controller's Lua state
    gets math.randomseed(seed + robot) before init() (under Lua 5.3 that seeds the C
    library's one generator, which the robots then share, as in ARGoS, so the last robot's
    seed is the one in force; unseeded it would go on from wherever earlier Lua in this
    process left it; glibc's srandom takes 0 as 1, so for one robot seeds 0 and 1 draw
    alike), and a `--random argos`
    controller's robot.random.uniform_int(lo, hi) is Python's
    random.Random("<seed>/<argos_seed>/<robot>") giving lo .. hi - 1, not ARGoS's
    generator. Returns export.json's record."""
    from test_export import LuaRobot

    from bnjax import export

    rp = export.ExportReplay.of(d)
    info, arena = rp.info, rp.arena  # several robots: one record, controller and log per robot
    adapt = info["mode"] == "adapt"
    span = int(info["ticks"]) if adapt else ticks
    names = ([(export.robot_file(export.CONTROLLER_FILE, j), export.robot_file(export.LOG_FILE, j))
              for j in range(info["robots"])] if arena else [(export.CONTROLLER_FILE, export.LOG_FILE)])
    luas = []
    mechanism = "inputs"
    for j, (ctrl, logname) in enumerate(names):
        src = (d / ctrl).read_text().replace(f'"{logname}"', json.dumps(str(Path(log_dir) / logname)))
        lua = LuaRobot(src, positioning="quaternion")
        settings = export.controller_settings(src)
        mechanism = settings["mechanism"]  # one program: an arena's robots share it
        if settings["random"] == "argos":  # robot.random: a Lua function, as ARGoS's
            rng = random.Random(f"{seed}/{info.get('argos_seed')}/{j}")
            lua.L.eval("function(f) robot.random = {uniform_int = function(a, b) return f(a, b) end} end")(
                lambda lo, hi, rng=rng: rng.randint(int(lo), int(hi) - 1))
        else:
            lua.L.execute(f"math.randomseed({int(seed) + j})")
        lua.init()
        luas.append(lua)
    net = rp.params.network
    n, k = int(info["n"]), int(np.asarray(net.inputs).shape[-1])

    def tables(lua):  # the controller's truth tables now (flat, 1-based in Lua)
        tt = lua.g.bnjax_state.tables
        return np.array([tt[i] for i in range(1, n * 2**k + 1)], np.uint8).reshape(n, 2**k)

    def pair(lua):  # the controller's output nodes now (1-based in Lua)
        o = lua.g.bnjax_state.outputs
        return np.array([o[1] - 1, o[2] - 1], np.int64)

    def links(lua):  # the controller's input links now (rows of 1-based nodes in Lua)
        rows = lua.g.bnjax_state.inputs
        return np.array([[rows[i][s] - 1 for s in range(1, k + 1)] for i in range(1, n + 1)], np.int64)

    # what each mechanism changes besides the coupling, read from the controllers' state
    read = {"functions": ("tables", tables), "outputs": ("outputs", pair), "inputs_outputs": ("outputs", pair),
            "structure": ("inputs", links)}.get(mechanism)
    for t in range(0, ticks, span):
        coupling, extra = None, {}
        if adapt:
            coupling = np.stack([lua.coupling() for lua in luas]) if arena else luas[0].coupling()
        if adapt and read:
            extra[read[0]] = np.stack([read[1](lua) for lua in luas]) if arena else read[1](luas[0])
        for lua, rec in zip(luas, rp.run(min(span, ticks - t), coupling, **extra)):
            lua.run(rec.readings, poses=np.concatenate([rec.pos, rec.heading[:, None]], axis=1))
    for lua in luas:
        lua.g.destroy()  # closes the log
    return info


def check(d: Path, ticks: int) -> tuple[str, bool]:
    """(one line on the export `d`, whether the controller's log matched bnjax tick for tick
    and, in mode adapt, its trial ends followed its protocol)."""
    from bnjax import export

    if not (d / export.EXPORT_INFO).is_file():
        return f"{d}: not an export directory (no {export.EXPORT_INFO}; `bnjax export` writes one per row or arena)", False
    with tempfile.TemporaryDirectory() as tmp:
        info = stand_in(d, ticks, Path(tmp))
        arena, adapt = "robots" in info, info["mode"] == "adapt"
        cmp = export.import_log(d, tmp if arena else Path(tmp) / export.LOG_FILE)
    what = f"{info['robots']} robots of one arena, " if arena else ""
    lines = cmp.summary().splitlines()
    said = lines[0]
    if arena and cmp.ok:
        worst = max(c.max_fitness_diff for c in cmp.robots)
        said = (f"every robot: {cmp.robots[0].ticks_compared} ticks compared, identical sensor and wheel bits; "
                f"fitness within {worst:.3g}")
        if adapt:
            said += (f"; every robot's {cmp.robots[0].decisions.trials_checked} trial ends follow its protocol "
                     f"({sum(c.decisions.accepted for c in cmp.robots)} accepted in all)")
    elif arena:
        said = "; ".join(f"robot {j}: {c.summary()}" for j, c in enumerate(cmp.robots) if not c.ok)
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
