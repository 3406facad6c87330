"""A mutation score: change the model on purpose, one small thing at a time, and run the
tests meant to guard it. A mutant that no test catches either needs a new test or is
written down as equivalent (it cannot change any result).

  python scripts/mutation.py                 # every mutant, in a scratch copy of the repo
  python scripts/mutation.py --only 3 7      # some of them
  python scripts/mutation.py --list

Each mutant is (file, the exact text to replace, its replacement, the tests to run). The
script copies the committed tree into a temporary directory (git worktree-free: a plain
`git archive` of HEAD), applies one mutant at a time, runs its tests with `pytest -x`
(less `DESELECT`), and prints a table: caught (by which test) or SURVIVED. Exit status 0 when every mutant that
is not marked equivalent was caught.
"""

from __future__ import annotations

import argparse
import io
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Tests no mutant run includes: the one that compares the stored controllers byte for byte
#: with what the code writes would catch every change to the Lua text, whatever it does.
DESELECT = ["tests/test_export.py::test_stored_controllers_are_what_the_code_writes_from_their_own_settings"]
EXPORT_TESTS = ["tests/test_export.py"]
ANALYSE_TESTS = ["tests/test_analyse.py"]
MECHANISM_TESTS = ["tests/test_adaptation.py", "tests/test_export.py"]
SWARM_TESTS = ["tests/test_swarm.py", "tests/test_swarm_run.py"]

# (name, file, old, new, tests, equivalent-because or None)
MUTANTS = [
    ("near distance 0.009889556 -> 0.02", "bnjax/constants.py", "near_distance: float = 0.009889556",
     "near_distance: float = 0.02", ["tests/test_model_constants.py", "tests/test_sensing.py"], None),
    ("reading constant a", "bnjax/constants.py", "reading_a: float = 0.0100527", "reading_a: float = 0.0101",
     ["tests/test_model_constants.py"], None),
    ("ray length 0.1 -> 0.12", "bnjax/constants.py", "ray_length: float = 0.1", "ray_length: float = 0.12",
     ["tests/test_model_constants.py", "tests/test_sensing.py"], None),
    ("friction 0.07 -> 0.035", "bnjax/constants.py", "friction: float = 0.07", "friction: float = 0.035",
     ["tests/test_model_constants.py", "tests/test_physics.py"], None),
    ("axle 0.14 -> 0.15", "bnjax/constants.py", "axle: float = 0.14", "axle: float = 0.15",
     ["tests/test_model_constants.py", "tests/test_physics.py"], None),
    ("fold_in order of bias and encoding", "bnjax/grid.py",
     "return jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(base, b), e), r)",
     "return jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(base, e), b), r)", ["tests/test_grid.py"], None),
    ("bias code in thousandths", "bnjax/config.py", "return int(round(float(bias) * 1_000_000))",
     "return int(round(float(bias) * 1_000))", ["tests/test_grid.py"], None),
    ("truth-table weights of x1 and x2 swapped", "bnjax/network.py",
     "    idx = v[0]\n    for j in range(1, v.shape[0]):\n        idx = idx + (1 << j) * v[j]",
     "    idx = 2 * v[0] + v[1]\n    for j in range(2, v.shape[0]):\n        idx = idx + (1 << j) * v[j]",
     ["tests/test_network.py", "tests/test_robot.py::test_kernel_matches_numpy_oracle"], None),
    ("noise half-width halved", "bnjax/sensing.py", "return jnp.clip(r + level * u, 0.0, 1.0)",
     "return jnp.clip(r + 0.5 * level * u, 0.0, 1.0)", ["tests/test_model_constants.py"], None),
    ("noise not clipped above", "bnjax/sensing.py", "return jnp.clip(r + level * u, 0.0, 1.0)",
     "return jnp.maximum(r + level * u, 0.0)", ["tests/test_model_constants.py", "tests/test_sensing.py"], None),
    ("lowest sensor wins a shared node", "bnjax/robot.py",
     "later = jnp.arange(s)[None, :] > jnp.arange(s)[:, None]", "later = jnp.arange(s)[None, :] < jnp.arange(s)[:, None]",
     ["tests/test_robot.py"], None),
    ("dual bit is >= threshold", "bnjax/sensing.py", "return jnp.where(dual, ~above, above).astype(jnp.uint8)",
     "return jnp.where(dual, r >= (bot.threshold if threshold is None else threshold), above).astype(jnp.uint8)",
     ["tests/test_sensing.py", "tests/test_robot.py"], None),
    ("saturation >= instead of >", "bnjax/robot.py", "p = jnp.where(readings > saturation, 1.0, readings)",
     "p = jnp.where(readings >= saturation, 1.0, readings)", ["tests/test_robot.py"],
     "equivalent unless a float32 reading equals the saturation exactly"),
    ("fitness ignores the wheel difference", "bnjax/robot.py",
     "return (1.0 - pmax) * (1.0 - jnp.abs(bl - br)) * (bl + br) / 2.0", "return (1.0 - pmax) * (bl + br) / 2.0",
     ["tests/test_robot.py"], None),
    ("first tick updates the network", "bnjax/robot.py", "nodes = jnp.where(state.primed, updated, state.nodes)",
     "nodes = updated", ["tests/test_robot.py"], None),
    ("contacts stop turning", "bnjax/physics.py",
     "return (px, py, px_lo, py_lo, h, h_lo, wx, wy, omega), None", "return (px, py, px_lo, py_lo, h, h_lo, wx, wy, "
     "jnp.where(jnp.hypot(wx - tx, wy - ty) > 0, 0.0, omega)), None", ["tests/test_physics.py"], None),
    ("strict acceptance becomes >=", "bnjax/acceptance.py", "            return f > best\n        if self.rule == \"greater_equal\":\n            return f >= best\n        u =",
     "            return f >= best\n        if self.rule == \"greater_equal\":\n            return f >= best\n        u =",
     ["tests/test_adaptation.py"], None),
    ("no retest after accept", "bnjax/adaptation.py", "keep = accept & (f > life.best_fitness) & protocol.retest", "keep = accept & False",
     ["tests/test_adaptation.py"], None),
    ("distinct perturbation may reuse a held node", "bnjax/mechanisms.py",
     "node = _pick(node_keys[i], allowed & ~coupled)", "node = _pick(node_keys[i], allowed)",
     ["tests/test_adaptation.py"], None),
    ("q range off by one", "bnjax/mechanisms.py", "q = jax.random.randint(kq, (), q_min, q_max + 1)",
     "q = jax.random.randint(kq, (), q_min, q_max)", ["tests/test_adaptation.py"], None),
    ("annealing uses exp(delta * T)", "bnjax/acceptance.py", "0.0) / safe_t)", "0.0) * safe_t)",
     ["tests/test_adaptation.py"], None),
    ("structure move allows duplicate inputs", "bnjax/mechanisms.py",
     "ok = ~jnp.any(ids[:, None] == row[None, :], axis=1)", "ok = jnp.ones((n,), bool)",
     ["tests/test_adaptation.py"], None),
    ("best-trial record takes the last maximum", "bnjax/adaptation.py", "top = f > life.top_fitness",
     "top = f >= life.top_fitness", ["tests/test_adaptation.py"], None),
    ("config accepts nan", "bnjax/config.py", "if ok and not math.isfinite(value)", "if False",
     ["tests/test_config.py"], None),
    ("swept traced field becomes static", "bnjax/config.py",
     '"sensing.noise": Field(float, 0.01, traced=True,', '"sensing.noise": Field(float, 0.01, traced=False,',
     ["tests/test_grid.py::test_traced_axis_is_one_program_and_paired"], None),
    ("checkpoint fingerprint not compared", "bnjax/checkpoint.py", "            if got != fingerprint:",
     "            if False:", ["tests/test_rundir.py::test_checkpoint_of_another_config_is_refused"], None),
    ("checkpoint restores the oldest step", "bnjax/checkpoint.py", "for step in reversed(self.steps()):",
     "for step in self.steps():", ["tests/test_cli.py::test_sigkill_then_resume_is_bit_identical"], None),
    ("circle rays see the far root", "bnjax/sensing.py", "axis=-1) - radius**2\n    disc = b * b - c\n"
     "    sq = jnp.sqrt(jnp.where(disc >= 0, disc, 0.0))\n    t0 = -b - sq",
     "axis=-1) - radius**2\n    disc = b * b - c\n    sq = jnp.sqrt(jnp.where(disc >= 0, disc, 0.0))\n    t0 = -b + sq",
     ["tests/test_sensing.py", "tests/test_robot.py"], None),
    ("circle contacts measured from the centre", "bnjax/physics.py", "out.append((dc - r, dx * inv, dy * inv))",
     "out.append((dc, dx * inv, dy * inv))", ["tests/test_physics.py", "tests/test_robot.py"], None),
    ("replica count cell order", "bnjax/grid.py", 'rows["replica"].append(r)', 'rows["replica"].append(r + 1)',
     ["tests/test_grid.py"], None),
    # appended, so the numbers above stay those of earlier notes
    ("truth-table weights swapped in the grouped update", "bnjax/network.py",
     "    idx = v[0]\n    for j in range(1, v.shape[0]):\n        idx = idx | (v[j] << j)",
     "    idx = (v[0] << 1) | v[1]\n    for j in range(2, v.shape[0]):\n        idx = idx | (v[j] << j)",
     ["tests/test_network.py", "tests/test_robot.py::test_kernel_matches_numpy_oracle"], None),
    ("robot-robot rays see the far root", "bnjax/sensing.py",
     "c = (ocx * ocx + ocy * ocy) - radius**2\n    disc = b * b - c\n"
     "    sq = jnp.sqrt(jnp.where(disc >= 0, disc, 0.0))\n    t0 = -b - sq",
     "c = (ocx * ocx + ocy * ocy) - radius**2\n    disc = b * b - c\n"
     "    sq = jnp.sqrt(jnp.where(disc >= 0, disc, 0.0))\n    t0 = -b + sq",
     ["tests/test_swarm.py::test_a_robot_sees_another_robots_base_at_the_analytic_distance"], None),
    # the exported Lua controller and bnjax's checks of its log (bnjax/export.py)
    ("export: retest after every acceptance", "bnjax/export.py", "local improved = tf > best_f",
     "local improved = accept", EXPORT_TESTS, None),
    ("export: structure moves allow self-loops", "bnjax/export.py",
     "if not B.self_loops then used[node] = true end", "", EXPORT_TESTS, None),
    ("export: outputs move with probability 1 - p_outputs", "bnjax/export.py",
     "rand_int(0, 8388607) < B.p_outputs * 8388608", "rand_int(0, 8388607) >= B.p_outputs * 8388608",
     EXPORT_TESTS, None),
    ("export: annealing schedule restarts at epoch 0", "bnjax/export.py", "temperature(B.epoch0 + trial - 1)",
     "temperature(trial - 1)", [*EXPORT_TESTS, "tests/test_export_cli.py"], None),
    ("export: exponential schedule as a staircase", "bnjax/export.py", "return t0 * r ^ (e / s)",
     "return t0 * r ^ (e // s)", EXPORT_TESTS, None),
    ("export: trial fitness over ticks - 1", "bnjax/export.py", "local tf = trial_sum / T",
     "local tf = trial_sum / (T - 1)", EXPORT_TESTS, None),
    ("export: check_decisions takes greater as greater_equal", "bnjax/export.py",
     "accept = tf > best_f if greater else tf >= best_f", "accept = tf >= best_f",
     EXPORT_TESTS, None),
    ("export: check_decisions allows self-loops", "bnjax/export.py",
     'if rows[node, slot] == node and not settings.get("self_loops", False):', "if False:",
     EXPORT_TESTS, None),
    ("export: lowest sensor wins a shared node", "bnjax/export.py", "for i = 1, S do x[cand[i]] = bits[i] end",
     "for i = S, 1, -1 do x[cand[i]] = bits[i] end", EXPORT_TESTS, None),
    ("export: asynchronous node update", "bnjax/export.py",
     "  for i = 1, N do y[i] = TT[TB[i] + x[I1[i]] + 2 * x[I2[i]] + 4 * x[I3[i]]] end\n  x, y = y, x",
     "  for i = 1, N do x[i] = TT[TB[i] + x[I1[i]] + 2 * x[I2[i]] + 4 * x[I3[i]]] end",
     EXPORT_TESTS, None),
    ("export: fitness halves the wheel difference", "bnjax/export.py", "(1 - abs(wl - wr))",
     "(1 - abs(wl - wr) / 2)", EXPORT_TESTS, None),
    ("export: trial ends a step late", "bnjax/export.py", "if steps % T == 0 then ev = end_trial() end",
     "if steps > 1 and (steps - 1) % T == 0 then ev = end_trial() end", EXPORT_TESTS, None),
    ("export: dual wheels not inverted", "bnjax/export.py", "if DUAL then cl, cr = 1 - cl, 1 - cr end", "",
     EXPORT_TESTS, None),
    ("export: with_replacement moves onto excluded outputs", "bnjax/export.py",
     "c[s] = allowed[rand_int(1, #allowed)]", "c[s] = rand_int(1, N)", EXPORT_TESTS, None),
    ("export: cosine and linear schedules go on past their steps", "bnjax/export.py",
     "local c = e < s and e or s", "local c = e", EXPORT_TESTS, None),
    ("export: a table flip sets the entry to 1", "bnjax/export.py", "t[i] = 1 - t[i]", "t[i] = 1",
     EXPORT_TESTS, None),
    ("import-log replays the first trial with the first logged coupling", "bnjax/export.py",
     "c = np.concatenate([np.asarray(first, np.int64)[None], np.asarray(logged[:trials - 1], np.int64)])",
     "c = np.concatenate([np.asarray(logged[:1], np.int64), np.asarray(logged[:trials - 1], np.int64)])",
     [*EXPORT_TESTS, "tests/test_export_cli.py"], None),
    ("check_decisions lets an output move onto a sensor-fed node", "bnjax/export.py",
     'if settings["exclude_outputs"] and np.isin(new_out[new_out != best_out], best).any():', "if False:",
     EXPORT_TESTS, None),
    # ARGoS's contact solver (bnjax/dynamics2d.py) and the regime and information measures
    ("dynamics2d: arena friction 0.1 -> 0.2", "bnjax/dynamics2d.py", "box_friction: float = 0.1",
     "box_friction: float = 0.2", ["tests/test_dynamics2d.py", "tests/test_model_constants.py"], None),
    ("dynamics2d: 9 solver iterations", "bnjax/dynamics2d.py", "iterations: int = 10", "iterations: int = 9",
     ["tests/test_dynamics2d.py", "tests/test_model_constants.py"], None),
    ("analysis: Miller-Madow adds K / 2N", "bnjax/analysis.py",
     "h = h + (jnp.sum(new) - 1) / (2.0 * n * math.log(2.0))", "h = h + jnp.sum(new) / (2.0 * n * math.log(2.0))",
     ["tests/test_analysis.py"], None),
    ("analysis: surrogate p-value without the +1", "bnjax/analysis.py",
     "p = ((1.0 + jnp.sum(s >= value)) / (1.0 + surrogates)).astype(jnp.float32)",
     "p = (jnp.sum(s >= value) / surrogates).astype(jnp.float32)", ["tests/test_analysis.py"], None),
    ("analysis: the MIB minimises the unnormalised phi", "bnjax/analysis.py",
     "mib = jnp.argmin(normalised).astype(jnp.int32)", "mib = jnp.argmin(phi).astype(jnp.int32)",
     ["tests/test_analysis.py"], None),
    ("analysis: sensitivity counts a repeated input twice", "bnjax/analysis.py",
     "return _weighted_sensitivity(net, consistent, first)",
     "return _weighted_sensitivity(net, consistent, jnp.ones_like(first))", ["tests/test_analysis.py"], None),
    ("analysis: transfer entropy drops its first sample", "bnjax/analysis.py", "t0 = max(k, delay + l - 1)",
     "t0 = max(k, delay + l)", ["tests/test_analysis.py"], None),
    # the report, the results table, process shares, the annealing epoch, arena keys
    ("report: one-sided rank-sum tests", "bnjax/report.py",
     'p = float(mannwhitneyu(x, y, alternative="two-sided").pvalue)',
     'p = float(mannwhitneyu(x, y, alternative="greater").pvalue)', ["tests/test_cli.py", "tests/test_rundir.py"],
     None),
    ("report: a good robot scores above 0.75", "bnjax/report.py", "GOOD = 0.7", "GOOD = 0.75",
     ["tests/test_cli.py", "tests/test_rundir.py"], None),
    ("results.csv: mean of the last 9 trials", "bnjax/rundir.py", 'f"{fit[-10:].mean():.6g}" if d else ""]',
     'f"{fit[-9:].mean():.6g}" if d else ""]', ["tests/test_rundir.py", "tests/test_cli.py"], None),
    ("distributed: a share rounds down", "bnjax/distributed.py",
     "return -(-self.total // self.count) if self.total else 0", "return self.total // self.count",
     ["tests/test_distributed.py"], None),
    ("annealing decides at the next epoch's temperature", "bnjax/adaptation.py",
     "accept = protocol.acceptance.accept(ka, f, life.best_fitness, life.temperature, life.epoch)",
     "accept = protocol.acceptance.accept(ka, f, life.best_fitness, life.temperature, life.epoch + 1)",
     ["tests/test_adaptation.py", "tests/test_grid.py"], None),
    ("arena robots keyed from 1", "bnjax/grid.py",
     "split = jax.vmap(lambda r: jax.random.split(jax.random.fold_in(key, r)))(jnp.arange(m))",
     "split = jax.vmap(lambda r: jax.random.split(jax.random.fold_in(key, r + 1)))(jnp.arange(m))",
     ["tests/test_swarm.py", "tests/test_grid.py"], None),
    ("report: a robot at 0.7 counts as good", "bnjax/report.py", '"frac_above_0.7": float((x > GOOD).mean())}',
     '"frac_above_0.7": float((x >= GOOD).mean())}', ["tests/test_cli.py"], None),
    # several robots per arena (bnjax/swarm.py), the arena's culling, the hash, validation
    ("swarm: the arena's best trial is the last to score it", "bnjax/swarm.py", "top = mean > life.top_fitness",
     "top = mean >= life.top_fitness", SWARM_TESTS, None),
    ("swarm: random poses keep robots R apart, not 2R", "bnjax/swarm.py",
     "free = clear[r] & jnp.all(d > 2 * bot.radius, axis=1)", "free = clear[r] & jnp.all(d > bot.radius, axis=1)",
     SWARM_TESTS, None),
    ("swarm: random poses may touch an obstacle", "bnjax/swarm.py", "OBSTACLE_CLEARANCE = 0.01",
     "OBSTACLE_CLEARANCE = 0.0", SWARM_TESTS, None),
    ("swarm: a robot sees its own circles", "bnjax/swarm.py",
     "t = jnp.minimum(t, jnp.where(rows != j, hit, jnp.inf))", "t = jnp.minimum(t, hit)", SWARM_TESTS, None),
    ("swarm: the clearance counts a robot's own base", "bnjax/swarm.py",
     "nearest = jnp.where(np.eye(m, dtype=bool), jnp.inf, gap).min(axis=1)", "nearest = gap.min(axis=1)",
     SWARM_TESTS, None),
    ("swarm: the last trial's start is its end", "bnjax/swarm.py", "last_start=life.sim,", "last_start=sim,",
     SWARM_TESTS, None),
    ("swarm: the arena's first best is its robots' highest initial best", "bnjax/swarm.py",
     "top_fitness=jnp.mean(lives.top_fitness)", "top_fitness=jnp.max(lives.top_fitness)", SWARM_TESTS,
     "equivalent: an arena's robots start from one initial best (a scalar of the cell), so mean = max"),
    ("swarm: touching pairs counted twice", "bnjax/swarm.py", "upper = np.triu(np.ones((m, m), bool), 1)",
     "upper = ~np.eye(m, dtype=bool)", SWARM_TESTS, None),
    ("arena: culling depth counted without the reach", "bnjax/arena.py",
     "lo = np.asarray(lo, np.float64) - reach\n    hi = np.asarray(hi, np.float64) + reach",
     "lo = np.asarray(lo, np.float64)\n    hi = np.asarray(hi, np.float64)",
     ["tests/test_fast_paths.py", "tests/test_dynamics2d.py", "tests/test_physics.py"], None),
    ("threefry: rotation 26 -> 25", "bnjax/threefry.py", "ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))",
     "ROTATIONS = ((13, 15, 25, 6), (17, 29, 16, 24))", ["tests/test_threefry.py"], None),
    ("threefry: a uniform takes 24 bits", "bnjax/threefry.py",
     "f = jax.lax.bitcast_convert_type((b >> np.uint32(9))", "f = jax.lax.bitcast_convert_type((b >> np.uint32(8))",
     ["tests/test_threefry.py"], None),
    ("config: fixed starts exactly 2R apart accepted", "bnjax/config.py", "if dist <= 2 * _R:",
     "if dist < 2 * _R:", ["tests/test_swarm_run.py", "tests/test_config.py", "tests/test_validation.py"], None),
    ("config: a start overlapping an obstacle by under R / 2 accepted", "bnjax/config.py", "        if d < _R:",
     "        if d < 0.5 * _R:", ["tests/test_config.py", "tests/test_validation.py", "tests/test_swarm_run.py"], None),
    ("config: random poses for 1/4 of the robots that fit", "bnjax/config.py", "RANDOM_FIT_FRACTION = 8",
     "RANDOM_FIT_FRACTION = 4", ["tests/test_swarm_run.py", "tests/test_config.py", "tests/test_validation.py"], None),
    ("results.csv: contacts of the last 9 trials", "bnjax/rundir.py",
     'c, g = t["contacts"][i, :d][-10:]', 'c, g = t["contacts"][i, :d][-9:]', ["tests/test_swarm_run.py"], None),
    ("replay: the last trial is the one after it", "bnjax/rundir.py",
     "else int(trials_done(hist)[row]) - 1", "else int(trials_done(hist)[row])",
     ["tests/test_rundir.py", "tests/test_swarm_run.py", "tests/test_analyse.py", "tests/test_export_cli.py"], None),
    ("blocks: the automatic block ignores the robots per row", "bnjax/blocks.py",
     "return max(1, robots // max(int(robots_per_row), 1))", "return max(1, robots)", ["tests/test_grid.py"], None),
    ("analyse: Phi's internal nodes reach through sensor-fed nodes", "bnjax/analyse.py",
     "if j not in seen and j not in fed:", "if j not in seen:", ANALYSE_TESTS, None),
    ("analyse: Phi's internal nodes ignore whether they vary", "bnjax/analyse.py",
     "chosen = [j for j in order if varies[j]][:m]", "chosen = list(order)[:m]", ANALYSE_TESTS, None),
    ("analyse: a batch's row keys start from row 1", "bnjax/analyse.py",
     "jax.random.fold_in(jax.random.key(seed), r), len(KEY_NAMES)))(",
     "jax.random.fold_in(jax.random.key(seed), r + 1), len(KEY_NAMES)))(", [*ANALYSE_TESTS, "tests/test_swarm_run.py"],
     None),
    ("analyse: correlations keep the rows without the measure", "bnjax/analyse.py",
     "ok = np.isfinite(x) & np.isfinite(y)", "ok = np.isfinite(y)", ANALYSE_TESTS, None),
    ("analyse: each robot of a shared arena is its own sample", "bnjax/analyse.py", 'if "robot" not in hist:',
     "if True:", ["tests/test_swarm_run.py", *ANALYSE_TESTS], None),
    # the built-in mechanisms (bnjax/mechanisms.py)
    ("mechanisms: outputs move onto sensor-fed nodes", "bnjax/mechanisms.py", "if self.exclude_coupled else None",
     "if False else None", MECHANISM_TESTS, None),
    ("mechanisms: both outputs always move", "bnjax/mechanisms.py", "q = jax.random.randint(kq, (), 1, 3)",
     "q = jax.random.randint(kq, (), 2, 3)", MECHANISM_TESTS, None),
    ("mechanisms: a table flip sets the entry", "bnjax/mechanisms.py",
     "flipped = t.at[nodes[i]].set(t[nodes[i]] ^ (", "flipped = t.at[nodes[i]].set(t[nodes[i]] | (",
     MECHANISM_TESTS, None),
    ("mechanisms: outputs move with probability 1 - p_outputs", "bnjax/mechanisms.py",
     "move = jax.random.uniform(kp) < self.p_outputs", "move = jax.random.uniform(kp) >= self.p_outputs",
     MECHANISM_TESTS, None),
    ("mechanisms: q leaves out the output moves", "bnjax/mechanisms.py", "qi + jnp.where(move, qo, 0)", "qi",
     MECHANISM_TESTS, None),
    ("mechanisms: structure moves make self-loops", "bnjax/mechanisms.py", "ok = ok & (ids != node)", "ok = ok",
     MECHANISM_TESTS, None),
    ("mechanisms: the random initial coupling may feed the outputs", "bnjax/mechanisms.py",
     "return mask.at[net.outputs].set(False) if exclude_outputs else mask", "return mask",
     MECHANISM_TESTS, None),
    ("a single robot's random pose may touch an obstacle", "bnjax/adaptation.py",
     "return jnp.all(d > bot.radius + 0.01)", "return jnp.all(d > bot.radius)", ["tests/test_adaptation.py"], None),
    # the run's own record: robot-steps (what the time goals divide by), session times,
    # checkpoint fallback and a finished run's end time
    ("runner: a resumed run counts its robot-steps from 0", "bnjax/runner.py",
     "done_steps = g.robot_steps_at(g.epoch)", "done_steps = 0",
     ["tests/test_cli.py::test_sigkill_then_resume_is_bit_identical",
      "tests/test_rundir.py::test_signals_stop_cleanly_and_resume_finishes",
      "tests/test_rundir.py::test_a_stop_between_checkpoint_and_metadata_still_counts_every_robot_step"], None),
    ("grid: a chunk counts a cell's robot-steps past its trials", "bnjax/grid.py",
     "min(int(epoch), b.trials) * b.total", "int(epoch) * b.total",
     ["tests/test_grid.py::test_trials_axis_pads_history"], None),
    ("grid: a process counts the robot-steps of its own rows", "bnjax/grid.py",
     "b.trials) * b.total * b.program.robots", "b.trials) * b.size * b.program.robots",
     ["tests/test_distributed.py::test_two_processes_give_the_one_process_numbers"], None),
    ("runner: a resumed session's elapsed time starts from 0", "bnjax/runner.py",
     "elapsed_s=elapsed0 + time.perf_counter() - t_start", "elapsed_s=time.perf_counter() - t_start",
     ["tests/test_rundir.py::test_signals_stop_cleanly_and_resume_finishes"], None),
    ("runner: a resumed session's CPU time starts from 0", "bnjax/runner.py",
     'meta["cpu_s"] = cpu0 + time.process_time() - c_start', 'meta["cpu_s"] = time.process_time() - c_start',
     ["tests/test_rundir.py::test_signals_stop_cleanly_and_resume_finishes"], None),
    ("runner: an unreadable checkpoint is not set aside", "bnjax/runner.py",
     "if step is not None and lock:  # set it aside", "if False:  # set it aside",
     ["tests/test_rundir.py::test_corrupted_checkpoint_falls_back_and_killed_run_reports"], None),
    ("checkpoint: one kept step", "bnjax/checkpoint.py", "keep: int = 2", "keep: int = 1",
     ["tests/test_rundir.py::test_corrupted_checkpoint_falls_back_and_killed_run_reports"], None),
    ("runner: a finished run resumed again gets a new end time", "bnjax/runner.py",
     'was_finished = meta.get("status") == "finished" and g.epoch >= e_total', "was_finished = False",
     ["tests/test_cli.py::test_resume_refuses_another_jax_unless_allowed_and_records_it"], None),
    ("distributed: the waits after the start keep the default timeout", "bnjax/distributed.py",
     'if timeout_s is None:\n        timeout_s = _SESSION["timeout_s"]',
     "if timeout_s is None:\n        timeout_s = DEFAULT_TIMEOUT_S",
     ["tests/test_distributed.py::test_the_waits_after_the_start_use_the_given_timeout"], None),
    ("distributed: a timeout of 0 s accepted", "bnjax/distributed.py", "not 1 <= timeout_s <= MAX_TIMEOUT_S",
     "not 0 <= timeout_s <= MAX_TIMEOUT_S",
     ["tests/test_distributed.py::test_a_timeout_that_is_not_whole_seconds_in_range_is_named"], None),
    ("rundir: a negative row counts from the end", "bnjax/rundir.py",
     "not isinstance(r, (int, np.integer)) or not 0 <= r < total]",
     "not isinstance(r, (int, np.integer)) or not -total <= r < total]",
     ["tests/test_export_cli.py::test_export_run_takes_rows_of_the_run_only_and_each_once"], None),
    ("rundir: a row given twice is exported twice", "bnjax/rundir.py",
     "return list(dict.fromkeys(int(r) for r in rows))", "return [int(r) for r in rows]",
     ["tests/test_export_cli.py::test_export_run_takes_rows_of_the_run_only_and_each_once"], None),
    ("export: ARGoS random_seed 0 accepted", "bnjax/export.py",
     "or not 1 <= argos_seed < 2**32):", "or not 0 <= argos_seed < 2**32):",
     ["tests/test_export_cli.py::test_export_random_source_and_argos_seed_from_the_cli"], None),
    ("report: writes into a directory of other files", "bnjax/report.py",
     "if entries and not (out / REPORT_MARK).exists():", "if False:",
     ["tests/test_cli.py::test_report_writes_a_report_s_directory_again_but_never_into_other_files"], None),
    ("cli: a CPU switch other than 0 or 1 accepted", "bnjax/cli.py",
     '    if bad:\n        raise ValueError("; ".join(bad))', '    if False:\n        raise ValueError("; ".join(bad))',
     ["tests/test_rundir.py::test_bad_environment_and_plans_that_cannot_fit"], None),
    ("sharding: shard takes a leaf of another batch (as before, on one device)", "bnjax/sharding.py",
     "    check_batch(tree, batch)\n", "",
     ["tests/test_validation.py::test_shard_names_a_leaf_that_is_not_the_batch_on_any_device_count"], None),
    ("protocol: a mechanism without init/propose/apply accepted", "bnjax/protocol.py",
     'check_interface("mechanism", self.mechanism, ("init", "propose", "apply"), "a mechanism (bnjax.mechanisms)")',
     "None", ["tests/test_validation.py::test_bad_protocols"], None),
    ("adaptation: a proposal of another dtype passes the form check", "bnjax/adaptation.py",
     "if jnp.shape(x) != jnp.shape(y) or jnp.result_type(x) != jnp.result_type(y):", "if jnp.shape(x) != jnp.shape(y):",
     ["tests/test_validation.py::test_a_user_mechanism_whose_proposal_has_another_form_is_named_as_it_is_traced"], None),
    ("analysis: up to twice the alphabet's symbols taken", "bnjax/analysis.py", "if seen > alphabet:",
     "if seen > 2 * alphabet:", ["tests/test_analysis.py::test_bad_measure_arguments_are_named"], None),
    ("analysis: a float stream cast to integers", "bnjax/analysis.py",
     "if not (jnp.issubdtype(x.dtype, jnp.integer) or x.dtype == jnp.bool_):", "if False:",
     ["tests/test_analysis.py::test_bad_measure_arguments_are_named"], None),
    ("export: an arena height or robot radius of 0 accepted", "bnjax/export.py",
     "or not (math.isfinite(float(v)) and float(v) > 0):", "or not (math.isfinite(float(v)) and float(v) >= 0):",
     ["tests/test_export.py::test_experiment_arguments_that_cannot_be_exported_are_named"], None),
    ("arena: a NaN or infinite obstacle accepted", "bnjax/arena.py", "if not np.isfinite(row).all():", "if False:",
     ["tests/test_validation.py::test_arena_and_network_entry_points_name_what_is_wrong"], None),
    ("network: update takes a node vector of another length", "bnjax/network.py",
     "if jnp.shape(x)[-1:] != (n,):", "if False:",
     ["tests/test_validation.py::test_arena_and_network_entry_points_name_what_is_wrong"], None),
    ("network: to_bnet takes two nodes of one name", "bnjax/network.py", "if len(set(names)) != n:", "if False:",
     ["tests/test_validation.py::test_arena_and_network_entry_points_name_what_is_wrong"], None),
    ("network: save_network writes a batch", "bnjax/network.py", "if np.ndim(net.inputs) != 2:", "if False:",
     ["tests/test_validation.py::test_arena_and_network_entry_points_name_what_is_wrong"], None),
    ("swarm: a life's fixed start poses unchecked", "bnjax/swarm.py", "            check_poses(poses, arena, bot)  #",
     "            None  #", ["tests/test_validation.py::test_several_robots_entry_points_name_what_is_wrong"], None),
    ("swarm: more keys than poses taken", "bnjax/swarm.py", "if keys.shape[:1] != (m,):", "if False:",
     ["tests/test_validation.py::test_several_robots_entry_points_name_what_is_wrong"], None),
    ("grid: chunks unchecked, a chunk of 0 epochs the config's (as before)", "bnjax/grid.py",
     'for name, v, lo in (("chunk_epochs", chunk_epochs, 1), ("stop_after", stop_after, 1)):',
     'for name, v, lo in ():', ["tests/test_validation.py::test_chunk_sizes_are_whole_epochs"], None),
    ("adaptation: a NaN initial best taken", "bnjax/adaptation.py", "lambda x: math.isfinite(x) or x == -math.inf",
     "lambda x: not math.isinf(x) or x == -math.inf",
     ["tests/test_validation.py::test_a_life_s_epochs_best_and_temperature_are_checked"], None),
]


def scratch_copy() -> Path:
    d = Path(tempfile.mkdtemp(prefix="bnjax_mut_"))
    data = subprocess.run(["git", "archive", "HEAD"], cwd=ROOT, capture_output=True, check=True).stdout
    tarfile.open(fileobj=io.BytesIO(data)).extractall(d, filter="data")
    return d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", type=int, nargs="+")
    ap.add_argument("--list", action="store_true")
    a = ap.parse_args(argv)
    if a.list:
        for i, m in enumerate(MUTANTS):
            print(f"{i:2d} {m[0]}  ({m[1]})")
        return 0
    work = scratch_copy()
    try:
        return _run(work, a.only)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _run(work: Path, only) -> int:
    rows, bad = [], 0
    for i, (name, path, old, new, tests, equivalent) in enumerate(MUTANTS):
        if only and i not in only:
            continue
        f = work / path
        src = f.read_text()
        if src.count(old) != 1:
            rows.append((i, name, f"NOT APPLIED ({src.count(old)} matches)"))
            bad += 1
            continue
        f.write_text(src.replace(old, new))
        t0 = time.time()
        deselect = [a for d in DESELECT for a in ("--deselect", d)]
        r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *deselect, *tests],
                           cwd=work, capture_output=True, text=True)
        f.write_text(src)
        failed = [line.split(" ")[1] for line in r.stdout.splitlines() if line.startswith("FAILED")]
        if r.returncode != 0:
            verdict = f"caught by {failed[0] if failed else 'an error (exit ' + str(r.returncode) + ')'}"
        elif equivalent:
            verdict = f"survived: equivalent ({equivalent})"
        else:
            verdict = "SURVIVED"
            bad += 1
        rows.append((i, name, f"{verdict} [{time.time() - t0:.0f} s]"))
        print(f"{i:2d} {name}: {rows[-1][2]}", flush=True)
    print("\n| # | mutant | result |\n|---|---|---|")
    for i, name, v in rows:
        print(f"| {i} | {name} | {v} |")
    print(f"\n{len(rows) - bad} of {len(rows)} caught or explained equivalent")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
