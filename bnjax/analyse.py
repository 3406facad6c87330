"""`bnjax analyse RUN_DIR`: the measures of `bnjax.analysis` on the best coupling of every
replica of a finished run, replayed exactly from the saved state.

For every selected replica (history row) the best trial is replayed from its saved start
state and genome (`rundir.replay_start`); with `trials` > 1 the robot then goes on with
the same coupling for `trials` - 1 more trials (the state carries over, as in a life), and
the streams of all replayed trials are concatenated. The replayed first trial's fitness
must equal the stored one (bit for bit, or to float32 rounding); anything else raises
`ReplayMismatch`. A robot that shares its arena (`robot.count` > 1) is replayed with its
whole arena from the arena's best trial and measured on its own streams (`arena_streams`;
docs/analysis.md, "Several robots per arena"). Columns, defaults and costs:
`docs/analysis.md`, section "The `bnjax analyse` command".

This module is the one owner of the analysis directory's format (default RUN_DIR/analysis):
  .lock               pid, host, time and command of the analysing process (exclusive)
  progress.json       settings, every finished row (all columns, full precision) and the
                      timings so far: the resume state, written atomically after every
                      chunk of `batch` replicas
  analysis.csv        one row per replica (written once every row is done)
  analysis.json       settings, versions, timings per measure, status, column meanings
  correlations.csv    Spearman rho and p of every measure against best performance, per
                      facet (n and other swept fields) and encoding
  bias_<facet>_<enc>.png         every measure against bias (boxplots)
  performance_<facet>_<enc>.png  every measure against best performance (rho, p)
  sensitivity_<enc>.png          open-loop against closed-loop sensitivity, a panel per facet
A rerun with the same settings skips the rows already done; with other settings it is
refused, naming them.
"""

from __future__ import annotations

import csv
import io
import json
import math
import shlex
import time
import warnings
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bnjax import analysis, robot, rundir
from bnjax.constants import FOOTBOT, FootBot

PROGRESS = "progress.json"
FORMAT = 1
#: Key streams of a row (one key each, split from fold_in(key(seed), row)).
KEY_NAMES = ("derrida", "attractors", "closed_derrida", "wheels", "state", "te", "phi")
#: Largest number of internal nodes whose every bipartition `all_bipartitions` enumerates.
MAX_INTERNAL_NODES = 20
#: Distances of the Derrida maps (capped by n, and by n - 24 in closed loop) and fit points.
DERRIDA_DS = 10
DERRIDA_FIT = 3
AUTO_INTERNAL_NODES = (4, 3, 2)

#: Settings that change the numbers: a rerun into the same directory must repeat them.
COMPARED = ("run_fingerprint", "rows", "trials", "history", "estimator", "surrogates", "derrida_samples",
            "attractor_starts", "max_steps", "internal_nodes", "seed", "batch")
#: The same, where the analysis recorded them (older ones did not): the JAX version and the
#: XLA CPU flags (`rundir.xla_cpu_flags`) change the measures' last digits (README,
#: "YNNPACK fusions"), so a continued analysis must keep them to equal an uninterrupted one.
COMPARED_IF_RECORDED = ("jax", "xla_cpu_flags")

#: Measure columns and their meaning (the figures plot every one of them).
MEASURES = {
    "sensitivity_open": "open-loop average sensitivity (nodes; 1 critical)",
    "derrida_open_slope": "open-loop Derrida slope over d = 1..3",
    "attractors_found": "distinct open-loop attractors among the uncapped starts",
    "attractor_transient_mean": "mean transient (steps) of the uncapped starts",
    "attractor_cycle_mean": "mean cycle length of the uncapped starts",
    "attractor_capped": "starts that hit the step cap",
    "sensitivity_closed": "closed-loop sensitivity at the visited states (per free node)",
    "sensitivity_closed_uniform": "closed-loop sensitivity, free inputs uniform",
    "derrida_closed_slope": "closed-loop Derrida slope (free nodes)",
    "overwrite_fraction": "mean over nodes of the fraction of ticks a sensor overwrites them",
    "overwrite_changed": "mean over sensor-fed nodes of the fraction of ticks the write changes them",
    "wheel_entropy_rate": "entropy rate h_k of the wheel pair (bits)",
    "wheel_predictive_info": "predictive information of the wheel pair (bits)",
    "wheel_active_info": "active information storage of the wheel pair (bits)",
    "state_entropy_rate": "entropy rate h_k of the network state (bits)",
    "state_predictive_info": "predictive information of the network state (bits)",
    "te_sensors_to_wheels": "transfer entropy active-sensor count -> wheel pair (bits)",
    "te_wheels_to_sensors": "transfer entropy wheel pair -> active-sensor count (bits)",
    "phi": "integrated information Phi_E of the internal nodes (bits)",
}
#: Information measures that get a surrogate p-value column (<name>_p) when surrogates > 0.
WITH_P = ("wheel_entropy_rate", "wheel_predictive_info", "wheel_active_info", "state_entropy_rate",
          "state_predictive_info", "te_sensors_to_wheels", "te_wheels_to_sensors", "phi")


class ReplayMismatch(RuntimeError):
    """A replayed best trial did not reproduce the stored fitness (or its own record)."""


# ============================================================================ batched kernels
# One jitted program per measure (so each is timed); vmapped over the replicas of a chunk.
@partial(jax.jit, static_argnames=("ticks", "bot"))
def _rollout_batch(params, state, ticks, bot):
    return jax.vmap(lambda p, s: robot.rollout(p, s, ticks, record=True, bot=bot))(params, state)


@jax.jit
def _sensitivity_batch(net):
    return jax.vmap(analysis.average_sensitivity)(net)


@partial(jax.jit, static_argnames=("ds", "samples", "fit"))
def _derrida_batch(net, keys, ds, samples, fit):
    return jax.vmap(lambda a, k: analysis.derrida(a, k, ds, samples, fit).slope)(net, keys)


@partial(jax.jit, static_argnames=("starts", "max_steps"))
def _attractors_batch(net, keys, starts, max_steps):
    def one(a, k):
        r = analysis.attractors(a, k, starts, max_steps)
        return r.count, r.capped_count, r.transient, r.cycle, r.capped

    return jax.vmap(one)(net, keys)


@jax.jit
def _replay_batch(params, state, bits):
    return jax.vmap(analysis.replay)(params, state, bits)


@jax.jit
def _closed_sensitivity_batch(net, coupling, rep):
    v = jax.vmap(lambda a, c, r: analysis.closed_loop_sensitivity(a, c, r, "visited"))(net, coupling, rep)
    u = jax.vmap(lambda a, c, r: analysis.closed_loop_sensitivity(a, c, r, "uniform"))(net, coupling, rep)
    return v, u


@partial(jax.jit, static_argnames=("ds", "samples", "fit"))
def _closed_derrida_batch(net, coupling, rep, keys, ds, samples, fit):
    return jax.vmap(lambda a, c, r, k: analysis.closed_loop_derrida(a, c, r, k, ds, samples, fit).slope)(
        net, coupling, rep, keys)


@jax.jit
def _overwrites_batch(params, state, rep):
    o = jax.vmap(analysis.overwrites)(params, state, rep)
    written = o.overwritten > 0
    frac = jnp.mean(o.overwritten, axis=1)
    changed = jnp.sum(jnp.where(written, o.changed, 0.0), axis=1) / jnp.maximum(jnp.sum(written, axis=1), 1)
    return frac, changed


@partial(jax.jit, static_argnames=("k", "estimator", "surrogates"))
def _wheel_info_batch(wheels, keys, k, estimator, surrogates):
    def one(w, key):
        x = analysis.pack_bits(w)
        k1, k2, k3 = jax.random.split(key, 3)
        kw = dict(estimator=estimator, surrogates=surrogates)
        er = analysis.entropy_rate(x, 4, k, key=k1, **kw)
        pi = analysis.predictive_information(x, 4, k, key=k2, **kw)
        ai = analysis.active_information(x, 4, k, key=k3, **kw)
        return er.value, er.p_value, pi.value, pi.p_value, ai.value, ai.p_value

    return jax.vmap(one)(wheels, keys)


@partial(jax.jit, static_argnames=("estimator", "surrogates"))
def _phi_batch(nodes, subset, partitions, keys, estimator, surrogates):
    m = subset.shape[1]

    def one(x, s, key):
        r = analysis.integrated_information(x[:, s], partitions, 1, alphabet=2**m, estimator=estimator,
                                            surrogates=surrogates, key=key)
        return r.phi, r.p_value

    return jax.vmap(one)(nodes, subset, keys)


# ============================================================================ choices
def row_keys(seed: int, row: int) -> dict:
    """The PRNG keys of one history row, by measure (`KEY_NAMES`): split from
    fold_in(key(seed), row), so a row's numbers do not depend on which rows are analysed."""
    ks = jax.random.split(jax.random.fold_in(jax.random.key(seed), row), len(KEY_NAMES))
    return dict(zip(KEY_NAMES, ks))


def _row_keys_batch(seed: int, rows) -> dict:
    ks = jax.vmap(lambda r: jax.random.split(jax.random.fold_in(jax.random.key(seed), r), len(KEY_NAMES)))(
        jnp.asarray(rows, jnp.int32))
    return {name: ks[:, i] for i, name in enumerate(KEY_NAMES)}


def internal_nodes_of(inputs, outputs, coupling, m: int, varies=None) -> np.ndarray:
    """int[m]: the internal nodes integrated information is measured on.

    Candidates in order: the two output (wheel) nodes, then the free (not sensor-fed)
    nodes upstream of them, breadth first over the inputs (lower index first at each
    level), then the other free nodes by index, then the sensor-fed ones. The first m
    candidates that vary in the replay (`varies`, bool[n]; None: all) are chosen; only if
    fewer than m vary are the first constant candidates added (a constant node is a part
    without entropy, which makes Phi_E 0)."""
    inputs, outputs = np.asarray(inputs), np.asarray(outputs)
    n = inputs.shape[0]
    fed = set(int(c) for c in np.asarray(coupling))
    order = list(dict.fromkeys(int(o) for o in outputs))
    seen = set(order)
    frontier = list(order)
    while frontier:
        nxt = []
        for i in frontier:
            for j in sorted(set(int(x) for x in inputs[i])):
                if j not in seen and j not in fed:
                    seen.add(j)
                    order.append(j)
                    nxt.append(j)
        frontier = nxt
    order += [j for j in range(n) if j not in seen and j not in fed]
    order += [j for j in range(n) if j not in seen and j in fed]
    varies = np.ones(n, bool) if varies is None else np.asarray(varies, bool)
    chosen = [j for j in order if varies[j]][:m]
    chosen += [j for j in order if not varies[j]][:m - len(chosen)]
    return np.asarray(chosen, np.int32)


def sensor_count(bits) -> jax.Array:
    """int32[T]: the number of sensor bits that are 1 per tick (0..24): the sensor stream
    of the transfer entropies (under dual encoding 24 minus the obstacle count, a
    relabelling that leaves every entropy unchanged)."""
    return jnp.sum(jnp.asarray(bits).astype(jnp.int32), axis=-1)


def _distances(limit: int) -> tuple[int, ...]:
    return tuple(range(1, min(DERRIDA_DS, limit) + 1))


# ============================================================================ measures of one chunk
class _Timer:
    def __init__(self, timings: dict):
        self.timings = timings

    def add(self, name, dt, networks):
        e = self.timings.setdefault(name, {"first_call_s": dt, "total_s": 0.0, "calls": 0, "networks": 0})
        e["total_s"] += dt
        e["calls"] += 1
        e["networks"] += networks

    def __call__(self, name, fn, *args, networks=1, **kw):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(*args, **kw))
        self.add(name, time.perf_counter() - t, networks)
        return out


def _optional(strict, name, row, fn):
    """(value, p, reason): fn() -> Information, or NaN with the refusal's message as the
    reason (strict: re-raised, naming the measure and row)."""
    try:
        r = fn()
    except ValueError as e:
        if strict:
            raise ValueError(f"{name} of row {row}: {e}") from None
        return math.nan, math.nan, str(e)
    return float(r.value), float(r.p_value), ""


def measure_batch(params, state, ticks: int, rows, opts: dict, timings: dict | None = None, bot: FootBot = FOOTBOT,
                  recorded=None):
    """The measures of a chunk of replicas (or robots) of one program.

    Args:
      params, state: stacked (leading axis B) trial params and start states, as
        `rundir.replay_start` gives them for each row.
      ticks: ticks per trial. rows: the B history rows (for the keys and messages).
      opts: trials, history, estimator, surrogates, derrida_samples, attractor_starts,
        max_steps, internal_nodes (an int, or None for no Phi: its reason is then
        opts["phi_reason"]), seed, strict.
      timings: a dict the per-measure times are added to.
      bot: the robot constants the run used (`rundir.replay_bot`: the program's wheel
        speed; the default is the foot-bot's).
      recorded: None (replay here: `opts["trials"]` rollouts of `robot.rollout`), or the
        replay already made elsewhere, as (fitness float32[B, trials], the `robot.Tick`
        stack [B, trials * ticks], final node values uint8[B, n]): for robots that shared
        an arena (`arena_streams`), whose streams only the whole arena's rollout gives.
    Returns:
      (columns: name -> list of B values, fitness: float32[B, trials] per replayed trial,
      records: the concatenated `robot.Tick` stack [B, trials * ticks], rep: the `Replay`).
    """
    timer = _Timer({} if timings is None else timings)
    b = len(rows)
    k = opts["history"]
    est, surr, strict = opts["estimator"], opts["surrogates"], opts["strict"]
    keys = _row_keys_batch(opts["seed"], rows)
    net = params.network
    n = net.n

    if recorded is None:
        # replay: `trials` consecutive trials of the best coupling from the best trial's start
        st, fits, recs = state, [], []
        for _ in range(opts["trials"]):
            st, f, rec = timer("rollout", _rollout_batch, params, st, ticks, bot, networks=b)
            fits.append(np.asarray(f))
            recs.append(rec)
        fitness = np.stack(fits, axis=1)
        rec = jax.tree.map(lambda *x: jnp.concatenate(x, axis=1), *recs)
        final_nodes = st.nodes
    else:
        fitness, rec, final_nodes = recorded
    rep = timer("replay", _replay_batch, params, state, rec.bits, networks=b)
    if not (np.array_equal(np.asarray(rep.nodes[:, -1]), np.asarray(final_nodes))
            and np.array_equal(np.asarray(rep.wheels), np.asarray(rec.wheels))):
        bad = [int(r) for r, ok in zip(rows, np.all(np.asarray(rep.wheels) == np.asarray(rec.wheels), axis=(1, 2)))
               if not ok]
        raise ReplayMismatch(f"rows {bad or list(rows)}: the node trajectory rebuilt from the recorded sensor bits "
                             "does not reproduce the rollout's wheels or final nodes")

    cols: dict[str, list] = {}

    def put(name, values):
        cols[name] = values if isinstance(values, list) else np.asarray(values).tolist()

    # free network
    put("sensitivity_open", timer("sensitivity_open", _sensitivity_batch, net, networks=b))
    ds = _distances(n)
    put("derrida_open_slope", timer("derrida_open", _derrida_batch, net, keys["derrida"], ds,
                                    opts["derrida_samples"], min(DERRIDA_FIT, len(ds)), networks=b))
    count, capped_count, transient, cycle, capped = timer(
        "attractors", _attractors_batch, net, keys["attractors"], opts["attractor_starts"], opts["max_steps"],
        networks=b)
    capped = np.asarray(capped)
    ok = ~capped
    with np.errstate(invalid="ignore", divide="ignore"):
        tr = np.where(ok.any(1), np.sum(np.where(ok, transient, 0), 1) / ok.sum(1), np.nan)
        cy = np.where(ok.any(1), np.sum(np.where(ok, cycle, 0), 1) / ok.sum(1), np.nan)
    put("attractors_found", count)
    put("attractor_transient_mean", tr)
    put("attractor_cycle_mean", cy)
    put("attractor_capped", capped_count)
    put("attractor_starts", [opts["attractor_starts"]] * b)

    # closed loop
    v, u = timer("sensitivity_closed", _closed_sensitivity_batch, net, params.coupling, rep, networks=b)
    put("sensitivity_closed", v)
    put("sensitivity_closed_uniform", u)
    n_free = n - params.coupling.shape[-1]
    if n_free >= 1:
        cds = _distances(n_free)
        put("derrida_closed_slope", timer("derrida_closed", _closed_derrida_batch, net, params.coupling, rep,
                                          keys["closed_derrida"], cds, opts["derrida_samples"],
                                          min(DERRIDA_FIT, len(cds)), networks=b))
        put("derrida_closed_reason", [""] * b)
    else:
        why = (f"closed_loop_derrida: n = {n} nodes leave no node that is surely free of the "
               f"{params.coupling.shape[-1]} sensors (distances must be <= n - sensors)")
        if strict:
            raise ValueError(why)
        put("derrida_closed_slope", [math.nan] * b)
        put("derrida_closed_reason", [why] * b)
    frac, changed = timer("overwrites", _overwrites_batch, params, state, rep, networks=b)
    put("overwrite_fraction", frac)
    put("overwrite_changed", changed)

    # information: the wheel pair (declared alphabet 4: checked before the run)
    er, er_p, pi, pi_p, ai, ai_p = timer("wheel_info", _wheel_info_batch, rec.wheels, keys["wheels"], k, est, surr,
                                         networks=b)
    put("wheel_entropy_rate", er)
    put("wheel_predictive_info", pi)
    put("wheel_active_info", ai)
    p_cols = {"wheel_entropy_rate": er_p, "wheel_predictive_info": pi_p, "wheel_active_info": ai_p}

    # observed alphabets: one replica at a time (the refusal depends on the replica)
    t_total = rec.wheels.shape[1]
    extra = {name: [] for name in ("state_alphabet", "state_entropy_rate", "state_predictive_info", "state_reason",
                                   "sensor_alphabet", "te_sensors_to_wheels", "te_wheels_to_sensors", "te_reason")}
    extra_p = {name: [] for name in WITH_P[3:7]}
    t0 = time.perf_counter()
    kw = dict(estimator=est, surrogates=surr)
    for i, row in enumerate(rows):
        sym = analysis.symbols(rep.nodes[i])
        ka = analysis.observed_alphabet(sym)
        s = sensor_count(rec.bits[i])
        w = analysis.pack_bits(rec.wheels[i])
        ks = analysis.observed_alphabet(s)
        k_s1, k_s2 = jax.random.split(keys["state"][i])
        k_t1, k_t2 = jax.random.split(keys["te"][i])
        # sensors -> wheels: the bits read at the end of tick t-1 feed the update that sets
        # the wheels of tick t (delay 1); wheels -> sensors: the command of tick t moves the
        # robot before tick t's reading (source shifted one tick: I(S_t; W_t | S_past)).
        calls = {"state": (("state_entropy_rate", partial(analysis.entropy_rate, sym, ka, k, key=k_s1, **kw)),
                           ("state_predictive_info",
                            partial(analysis.predictive_information, sym, ka, k, key=k_s2, **kw))),
                 "te": (("te_sensors_to_wheels", partial(analysis.transfer_entropy, s, w, ks, 4, k, 1, 1, key=k_t1,
                                                         **kw)),
                        ("te_wheels_to_sensors", partial(analysis.transfer_entropy, w[1:], s[:-1], 4, ks, k, 1, 1,
                                                         key=k_t2, **kw)))}
        for group, measures in calls.items():
            reasons = []
            for col, fn in measures:
                val, p, why = _optional(strict, col, row, fn)
                extra[col].append(val)
                extra_p[col].append(p)
                if why:
                    reasons.append(why)
            extra[f"{group}_reason"].append("; ".join(reasons))
        extra["state_alphabet"].append(ka)
        extra["sensor_alphabet"].append(ks)
    timer.add("state_info_and_te", time.perf_counter() - t0, b)
    cols.update(extra)
    p_cols.update(extra_p)

    # integrated information over the chosen internal nodes (declared alphabet 2**m)
    m = opts["internal_nodes"]
    if m is not None:
        nodes = np.asarray(rep.nodes)
        varies = np.any(nodes != nodes[:, :1], axis=1)  # [B, n]
        subset = np.stack([internal_nodes_of(net.inputs[i], net.outputs[i], params.coupling[i], m, varies[i])
                           for i in range(b)])
        parts = jnp.asarray(analysis.all_bipartitions(m))
        phi, phi_p = timer("phi", _phi_batch, rep.nodes, jnp.asarray(subset), parts, keys["phi"], est, surr,
                           networks=b)
        put("phi", phi)
        p_cols["phi"] = phi_p
        put("phi_nodes", [" ".join(str(int(x)) for x in s) for s in subset])
        put("phi_reason", [""] * b)
    else:
        put("phi", [math.nan] * b)
        p_cols["phi"] = [math.nan] * b
        put("phi_nodes", [""] * b)
        put("phi_reason", [opts.get("phi_reason", "")] * b)
    if surr:
        for name in WITH_P:
            put(f"{name}_p", list(np.asarray(p_cols[name], float).tolist()))
    cols["stream_ticks"] = [t_total] * b
    return cols, fitness, rec, rep


def arena_streams(run_dir, exp, hist: dict, rows, trials: int, bot: FootBot = FOOTBOT,
                  timings: dict | None = None):
    """The replays of history rows whose robots share an arena (`robot.count` > 1).

    A robot of a shared arena cannot be replayed alone: what it senses depends on the
    others' moves. Every arena the rows lie in is replayed whole from its best trial
    (`rundir.replay_start`: the arena's best trial is the one with its robots' highest
    mean trial fitness) with `swarm.rollout`, then `trials` - 1 more trials with the same
    couplings, the state carried over; each row gets its own robot's part of it. Rows of
    one arena share its one replay (an arena is replayed once per call).

    Returns:
      (params: `robot.Params` [B] (each row's robot, its trial genome applied), start:
      `robot.State` [B] (the robot's part of the arena's start), ticks, epochs int[B]
      (the arena's best trial, 0-based), arena_fitness float32[B, trials] (the arena's
      robots' mean per replayed trial), recorded: as `measure_batch`'s argument).
    """
    from bnjax import swarm

    timer = _Timer({} if timings is None else timings)
    cells = exp.cells()
    arenas: dict = {}
    for r in rows:
        p, i, _, m = rundir.arena_of_row(cells, hist, r)
        if (p, i) in arenas:
            continue
        t0 = time.perf_counter()
        params, start, ticks, epoch = rundir.replay_start(run_dir, exp, hist, int(r), "best")
        timer.add("replay_start", time.perf_counter() - t0, m)
        st, fits, recs = start, [], []
        for _ in range(trials):
            st, f, _, rec = timer("rollout", swarm.rollout, params, st, ticks, record=True, bot=bot, networks=m)
            fits.append(np.asarray(f))
            recs.append(rec)
        rec = jax.tree.map(lambda *x: np.concatenate([np.asarray(v) for v in x], axis=0), *recs)
        arenas[p, i] = (params, start, ticks, epoch, np.stack(fits, axis=1), rec, np.asarray(st.robots.nodes))
    out = []
    for r in rows:
        p, i, j, _ = rundir.arena_of_row(cells, hist, r)
        params, start, ticks, epoch, fit, rec, final = arenas[p, i]
        one = robot.Tick(rec.pos[:, j], rec.heading[:, j], rec.readings[:, j], rec.bits[:, j], rec.wheels[:, j],
                         rec.fitness[:, j])
        out.append((jax.tree.map(lambda x, j=j: x[j], params), jax.tree.map(lambda x, j=j: x[j], start.robots),
                    epoch, fit.mean(axis=0, dtype=np.float32), (fit[j], one, final[j])))
    stack = partial(jax.tree.map, lambda *x: jnp.stack([jnp.asarray(v) for v in x]))
    params = stack(*[o[0] for o in out])
    start = stack(*[o[1] for o in out])
    recorded = (np.stack([o[4][0] for o in out]), stack(*[o[4][1] for o in out]),
                np.stack([o[4][2] for o in out]))
    ticks = arenas[rundir.arena_of_row(cells, hist, rows[0])[:2]][2]
    return (params, start, ticks, np.asarray([o[2] for o in out]), np.stack([o[3] for o in out]), recorded)


def _arena_top(cells, hist, row) -> tuple[float, bool]:
    """(the highest mean fitness of the row's arena's robots over its trials, from the
    history; whether it beat the cell's initial best: if not, the arena's best trial is
    the life's first, which may score less). cells: `Experiment.cells()`."""
    _, _, j, m = rundir.arena_of_row(cells, hist, row)
    first = int(row) - j
    d = int(rundir.trials_done(hist)[first])  # the arena's robots share their cell's trials
    top = float(hist["fitness"][first:first + m, :d].astype(np.float64).mean(axis=0).max())
    initial = float(np.float32(cells[int(hist["cell"][row])]["protocol.initial_best"]))
    return top, top > initial


# ============================================================================ checks
def _int_setting(name, value, lo, hi=None):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo or \
            (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{name} = {value!r}: must be an integer {rng}")
    return int(value)


def check_finished(run_dir: Path, meta: dict) -> None:
    """The check `bnjax export` makes: metadata says finished and final.npz exists."""
    if meta.get("status") != "finished" or not (run_dir / "final.npz").exists():
        raise ValueError(f"{run_dir}: the run is not finished (status {meta.get('status')!r}); finish it with "
                         f"`bnjax resume {shlex.quote(str(run_dir))}` before analysing")


def select_rows(hist: dict, rows) -> list[int]:
    """Sorted distinct history rows: None (all), a spec string as `bnjax export --replica`
    takes ("3,7", "0-9,20", "best:N,BIAS,ENC", "median:N,BIAS,ENC", "cell:N,BIAS,ENC", or
    "all"), or integers."""
    from bnjax import export

    total = len(hist["n"])
    if rows is None or (isinstance(rows, str) and rows.strip() == "all"):
        return list(range(total))
    if isinstance(rows, str):
        try:
            picked = export.pick_rows(hist, rows)
        except ValueError as e:
            raise ValueError(str(e).replace("--replica", "--rows")) from None
    else:
        picked = rows
    return sorted(rundir.check_rows(hist, picked, "--rows"))


def _check_samples(field, value, measure, n_samples, bins, what, context, **hint):
    try:
        analysis._check_samples(measure, n_samples, bins, what, analysis.MIN_PER_BIN, **hint)
    except ValueError as e:
        raise ValueError(f"{field} = {value} ({context}): {e}") from None


def check_history(history: int, trials: int, ticks: int) -> dict:
    """Refuse a history that the wheel stream of `trials` replayed trials of `ticks` ticks
    cannot support (the wheel measures are never skipped), naming the smallest --trials
    that would; returns the sample count of each family."""
    k, stream = history, trials * ticks
    rate_need = max(2, math.ceil(analysis.MIN_PER_BIN * 4 ** (k + 1)))  # samples: stream - k
    pi_need = max(2, math.ceil(analysis.MIN_PER_BIN * 4 ** (2 * k)))  # samples: stream - 2k + 1
    need = max(k + rate_need, 2 * k - 1 + pi_need)  # ticks of stream for every wheel measure
    least = -(-need // ticks)
    context = f"trials = {trials} of {ticks} ticks"
    hint = (f"replay at least --trials {least} (a wheel stream of {need} ticks serves every wheel measure), "
            "or use a shorter --history")
    _check_samples("history", k, "entropy_rate / active_information", stream - k, 4 ** (k + 1),
                   f"alphabet**(k+1) = 4**{k + 1}", context, hint=hint)
    _check_samples("history", k, "predictive_information", stream - 2 * k + 1, 4 ** (2 * k),
                   f"alphabet**(2k) = 4**{2 * k}", context, hint=hint)
    return {"samples_rate": stream - k, "samples_pi": stream - 2 * k + 1, "samples_te": stream - k,
            "samples_phi": stream - 1}


def resolve_internal_nodes(internal_nodes, n_min: int, stream: int, context: str, ticks: int | None = None):
    """(m or None, reason): an explicit count is checked (refused when the exact
    bipartition search or the samples cannot take it); None picks the largest of 4, 3, 2
    the samples allow. With `ticks` (a trial's length), a refusal or reason names the
    fewest --trials that would serve."""
    need = lambda m: analysis.MIN_PER_BIN * 4**m  # noqa: E731  (2**m whole states at t-1 and t)

    def more_trials(m):
        if ticks is None:
            return "replay more --trials"
        least = math.ceil(need(m)) + 1  # ticks of stream: samples are stream - 1
        return f"replay at least --trials {-(-least // ticks)} (a stream of {least} ticks)"

    if internal_nodes is None:
        for m in AUTO_INTERNAL_NODES:
            if m <= n_min and stream - 1 >= need(m):
                return m, ""
        return None, (f"integrated_information: {stream - 1} samples are too few even for 2 internal nodes "
                      f"({need(2):g} needed); {more_trials(2)}")
    m = _int_setting("internal_nodes", internal_nodes, 2)
    if m > MAX_INTERNAL_NODES or m > n_min:
        raise ValueError(f"internal_nodes = {m}: integrated information searches every bipartition exactly "
                         f"(all_bipartitions), which allows at most {MAX_INTERNAL_NODES} nodes, and the smallest "
                         f"network analysed has n = {n_min}")
    _check_samples("internal_nodes", m, "integrated_information", stream - 1, 4**m,
                   f"alphabet**2 (whole states at t-1 and t) = {2**m}**2", context,
                   hint=f"{more_trials(m)}, or fewer --internal-nodes")
    return m, ""


# ============================================================================ output
def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.9g}"
    return str(v)


def _csv_text(header, rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([_fmt(r.get(h, "")) for h in header])
    return buf.getvalue()


def _columns(exp, surrogates) -> list[str]:
    from bnjax import config as cfg

    extra = [k for k in exp.axes if k not in cfg.KEY_FIELDS]
    several = ["robot", "arena_replay_fitness"] if any(c["robot.count"] > 1 for c in exp.cells()) else []
    head = ["row", "n", "bias", "encoding", *extra, "replica", *several[:1], "best_trial", "best_performance",
            "replay_fitness", *several[1:], "replay_exact", "replay_fitness_mean", "trials_replayed", "stream_ticks",
            "estimator", "history", "samples_rate", "samples_pi", "samples_te", "samples_phi"]
    meas = ["sensitivity_open", "derrida_open_slope", "attractors_found", "attractor_transient_mean",
            "attractor_cycle_mean", "attractor_capped", "attractor_starts", "sensitivity_closed",
            "sensitivity_closed_uniform", "derrida_closed_slope", "derrida_closed_reason", "overwrite_fraction",
            "overwrite_changed", "wheel_entropy_rate", "wheel_predictive_info", "wheel_active_info",
            "state_alphabet", "state_entropy_rate", "state_predictive_info", "state_reason", "sensor_alphabet",
            "te_sensors_to_wheels", "te_wheels_to_sensors", "te_reason", "phi", "phi_nodes", "phi_reason"]
    tail = [f"{m}_p" for m in WITH_P] if surrogates else []
    return head + meas + tail


def _spearman(x, y):
    from scipy.stats import spearmanr

    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 3 or np.all(x == x[0]) or np.all(y == y[0]):
        return math.nan, math.nan, int(len(x))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = spearmanr(x, y)
    return float(r.statistic), float(r.pvalue), int(len(x))


def _groups(exp, hist, done_rows):
    """[(facet, encoding, rows of it)] over the analysed rows, facets as `bnjax report`."""
    from bnjax import report

    sel = np.zeros(len(hist["n"]), bool)
    sel[done_rows] = True
    out = []
    for fc in report.facets(exp):
        for enc in report._encodings(exp):
            m = np.zeros_like(sel)
            for b in report._biases(exp):
                m |= report.mask(hist, fc, enc, b)
            rows = np.flatnonzero(m & sel)
            if len(rows):
                out.append((fc, enc, rows))
    return out


def _arenas(hist, rows) -> list[np.ndarray]:
    """The statistical units among analysed rows: one per arena (its cell and replica),
    the rows of its robots; with one robot per arena, each row alone (as `report.samples`:
    robots that share an arena are not independent samples)."""
    rows = np.asarray(rows)
    if "robot" not in hist:
        return [rows[i:i + 1] for i in range(len(rows))]
    keys = hist["cell"][rows].astype(np.int64) * (1 << 40) + hist["replica"][rows].astype(np.int64)
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return [rows[inverse == u] for u in np.argsort(first)]


def _figures(exp, hist, table: dict, out: Path) -> tuple[list[Path], list[dict]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bnjax import report

    def col(name, rows):
        return np.asarray([table[int(r)][name] for r in rows], float)

    def ucol(name, units):  # per arena: the mean over its analysed robots (NaN where none has a value)
        with warnings.catch_warnings(), np.errstate(invalid="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.asarray([np.nanmean(col(name, u)) for u in units], float)

    paths, corr = [], []
    names = list(MEASURES)
    biases = report._biases(exp)
    ncols = 5
    nrows = -(-len(names) // ncols)
    for fc, enc, rows in _groups(exp, hist, sorted(table)):
        fname = report.facet_name(fc)
        units = _arenas(hist, rows)
        count = (f"{len(rows)} replicas" if len(units) == len(rows)
                 else f"{len(units)} arenas of {len(rows)} robots, each point an arena's mean")
        title = f"{exp.name}: {report.facet_title(fc)}, {enc} ({count})"
        perf = ucol("best_performance", units)
        bias = ucol("bias", units)
        # each measure against bias
        fig, axes = plt.subplots(nrows, ncols, figsize=(3.0 * ncols, 2.6 * nrows), squeeze=False)
        for ax, name in zip(axes.ravel(), names):
            y = ucol(name, units)
            data = [y[np.isclose(bias, b) & np.isfinite(y)] for b in biases]
            ax.boxplot([d if len(d) else [np.nan] for d in data], tick_labels=[str(b) for b in biases])
            ax.set_title(name, fontsize=8)
            ax.set_xlabel("bias b", fontsize=7)
            ax.tick_params(labelsize=7)
        for ax in axes.ravel()[len(names):]:
            ax.set_visible(False)
        fig.suptitle(title, fontsize=9)
        paths.append(report._save(fig, out / f"bias_{fname}_{enc}.png", dpi=90))
        # each measure against best performance, with Spearman's rho and p
        fig, axes = plt.subplots(nrows, ncols, figsize=(3.0 * ncols, 2.8 * nrows), squeeze=False,
                                 layout="constrained")
        for ax, name in zip(axes.ravel(), names):
            y = ucol(name, units)
            rho, p, cnt = _spearman(y, perf)
            corr.append({**{report.short(k): v for k, v in fc.items()}, "encoding": enc, "measure": name,
                         "replicas": cnt, "rho": rho, "p_value": p})
            sc = ax.scatter(perf, y, c=bias, s=9, cmap="viridis", vmin=min(biases), vmax=max(biases))
            ax.set_title(f"{name}\nrho = {rho:.2f}, p = {p:.2g} ({cnt})", fontsize=7)
            ax.set_xlabel("best performance", fontsize=7)
            ax.tick_params(labelsize=7)
        for ax in axes.ravel()[len(names):]:
            ax.set_visible(False)
        fig.colorbar(sc, ax=axes.ravel().tolist(), shrink=0.5, label="bias")
        fig.suptitle(title + ": Spearman rank correlation with best performance", fontsize=9)
        fig.savefig(out / f"performance_{fname}_{enc}.png", dpi=90)
        plt.close(fig)
        paths.append(out / f"performance_{fname}_{enc}.png")
    # open- against closed-loop sensitivity, a panel per facet
    groups = _groups(exp, hist, sorted(table))
    for enc in report._encodings(exp):
        gs = [(fc, rows) for fc, e, rows in groups if e == enc]
        if not gs:
            continue
        fig, axes = report._panels(len(gs), 3.8, 3.4)
        for ax, (fc, rows) in zip(axes, gs):
            x, y, bias = col("sensitivity_open", rows), col("sensitivity_closed", rows), col("bias", rows)
            sc = ax.scatter(x, y, c=bias, s=12, cmap="viridis", vmin=min(biases), vmax=max(biases))
            top = np.nanmax(np.concatenate([x, y, [1.0]]))
            ax.plot([0, top], [0, top], color="0.6", lw=0.8, ls="--")
            ax.axhline(1.0, color="0.8", lw=0.6)
            ax.axvline(1.0, color="0.8", lw=0.6)
            ax.set_xlabel("open-loop sensitivity")
            ax.set_ylabel("closed-loop sensitivity (visited)")
            ax.set_title(f"{report.facet_title(fc)}, {enc}", fontsize=8)
            fig.colorbar(sc, ax=ax, label="bias")
        paths.append(report._save(fig, out / f"sensitivity_{enc}.png"))
    return paths, corr


# ============================================================================ the command
def analyse_run(run_dir, out=None, *, rows=None, trials: int = 1, history: int = 2, estimator: str = "miller-madow",
                surrogates: int = 0, derrida_samples: int = 1000, attractor_starts: int = 100,
                max_steps: int = 10_000, internal_nodes: int | None = None, seed: int = 0, batch: int = 8,
                strict: bool = False, progress: bool = True, stop_after: int | None = None) -> list[Path]:
    """Replay the best coupling of every selected replica of a finished run and measure it.

    Args:
      run_dir: a finished run directory. out: where to write (default run_dir/analysis;
        a new or empty directory, or one this function wrote).
      rows: history rows (None: all; a spec as `bnjax export --replica`; or integers).
      trials: consecutive trials replayed with the best coupling from the best trial's
        start (trial 1 is exactly the best trial); their streams are concatenated.
      history: history length k of the information measures (>= 1); a k the wheel stream
        cannot support is refused with the sample numbers.
      estimator: "plugin" or "miller-madow". surrogates: shuffled surrogates per
        information measure (0: none; > 0 adds <measure>_p columns).
      derrida_samples: pairs per distance (open and closed loop). attractor_starts,
        max_steps: random starts of the open-loop attractor search and its step cap.
      internal_nodes: nodes of the integrated information (None: the largest of 4, 3, 2
        the samples allow; explicit: refused when they do not, or above 20 nodes).
      seed: of the measures' keys (`row_keys`). batch: replicas per vmapped chunk (and
        per partial write).
      strict: refuse (ValueError) instead of writing NaN and a reason when a replica's
        observed alphabet leaves too few samples for an optional measure.
      progress: a tqdm bar. stop_after: stop once this many rows are done (tests).
    Returns:
      the paths written (progress.json and analysis.json only, when stopped early).
    Raises:
      ValueError: an unfinished run, a bad setting (named), a history or internal-node
        count the samples cannot support (with the numbers), a rerun into `out` with
        other settings (named). RunDirError: not a run directory, or `out` in use.
      ReplayMismatch: a replay that does not reproduce the stored fitness.
    """
    from tqdm import tqdm

    from bnjax import report
    from bnjax.analysis import ESTIMATORS

    run_dir = Path(run_dir)
    exp, hist, meta = rundir.load(run_dir)
    check_finished(run_dir, meta)
    trials = _int_setting("trials", trials, 1)
    history = _int_setting("history", history, 1)
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator = {estimator!r}: allowed: {', '.join(map(repr, ESTIMATORS))}")
    surrogates = _int_setting("surrogates", surrogates, 0)
    derrida_samples = _int_setting("derrida_samples", derrida_samples, 2)
    attractor_starts = _int_setting("attractor_starts", attractor_starts, 1)
    max_steps = _int_setting("max_steps", max_steps, 1, 2**31 - 1)
    seed = _int_setting("seed", seed, 0, 2**32 - 1)
    batch = _int_setting("batch", batch, 1)
    if internal_nodes is not None:  # its range here; what the samples and networks allow below
        internal_nodes = _int_setting("internal_nodes", internal_nodes, 2)
    if stop_after is not None:
        stop_after = _int_setting("stop_after", stop_after, 1)
    rows = select_rows(hist, rows)

    programs = exp.programs()
    prog_of = {r: int(hist["program"][r]) for r in rows}
    ticks_of = {p: int(programs[p][0]["protocol.ticks"]) for p in set(prog_of.values())}
    n_of = {p: int(programs[p][0]["network.n"]) for p in set(prog_of.values())}
    t_min = min(ticks_of.values())
    stream = t_min * trials
    context = f"trials = {trials} of {t_min} ticks"
    samples = check_history(history, trials, t_min)
    m, phi_reason = resolve_internal_nodes(internal_nodes, min(n_of.values()), stream, context, t_min)
    if m is None and strict:
        raise ValueError(f"internal_nodes: {phi_reason}")
    if len(set(ticks_of.values())) > 1:  # sample counts per row below; checks above used the shortest
        samples = None

    settings = {"format": FORMAT, "run": str(run_dir), "run_fingerprint": meta["fingerprint"], "rows": rows,
                "trials": trials, "history": history, "estimator": estimator, "surrogates": surrogates,
                "derrida_samples": derrida_samples, "attractor_starts": attractor_starts, "max_steps": max_steps,
                "internal_nodes": m, "internal_nodes_asked": internal_nodes, "seed": seed, "batch": batch,
                "strict": strict, "min_per_bin": analysis.MIN_PER_BIN, "jax": jax.__version__,
                "xla_cpu_flags": rundir.xla_cpu_flags() if jax.default_backend() == "cpu" else None}

    out = Path(out) if out is not None else run_dir / "analysis"
    _prepare_out(out)
    written = []
    with rundir.Lock(out, "analyse"):
        state = _load_progress(out, settings)
        done: dict[int, dict] = {int(r): v for r, v in state["rows"].items()}
        timings: dict = state["timings"]
        best = report.best_performance(hist)
        cells = exp.cells()
        opts = {"trials": trials, "history": history, "estimator": estimator, "surrogates": surrogates,
                "derrida_samples": derrida_samples, "attractor_starts": attractor_starts, "max_steps": max_steps,
                "internal_nodes": m, "phi_reason": phi_reason, "seed": seed, "strict": strict}
        chunks = []
        size = min(batch, len(rows))  # one chunk shape for every program: each measure compiles once
        for p in sorted(set(prog_of.values())):
            rp = [r for r in rows if prog_of[r] == p]
            for i in range(0, len(rp), size):
                c = rp[i:i + size]
                chunks.append((p, c + [c[-1]] * (size - len(c)), len(c)))
        bar = tqdm(total=len(rows), initial=len([r for r in rows if r in done]), unit="replica",
                   disable=not progress, dynamic_ncols=True, desc=f"analyse {exp.name}")
        stopped = False
        t_start = time.perf_counter()
        try:
            new = 0
            for p, chunk, real in chunks:
                if all(r in done for r in chunk[:real]):
                    continue
                if stop_after is not None and new >= stop_after:
                    stopped = True
                    break
                bot = rundir.replay_bot(exp, hist, chunk[0])
                shared = rundir.arena_of_row(cells, hist, chunk[0])[3] > 1
                if shared:  # robots that share an arena: the whole arena replayed, each row its robot's part
                    params, st0, ticks, epochs, arena_fit, recorded = arena_streams(run_dir, exp, hist, chunk,
                                                                                     trials, bot, timings)
                else:
                    t0 = time.perf_counter()
                    starts = [rundir.replay_start(run_dir, exp, hist, r, "best") for r in chunk]
                    _Timer(timings).add("replay_start", time.perf_counter() - t0, len(chunk))
                    params = jax.tree.map(lambda *x: jnp.stack(x), *[s[0] for s in starts])
                    st0 = jax.tree.map(lambda *x: jnp.stack(x), *[s[1] for s in starts])
                    ticks, epochs, recorded = starts[0][2], [s[3] for s in starts], None
                cols, fitness, _, _ = measure_batch(params, st0, ticks, chunk, opts, timings, bot=bot,
                                                    recorded=recorded)
                smp = samples or check_history(history, trials, ticks)
                for i, r in enumerate(chunk[:real]):
                    epoch = int(epochs[i])
                    stored = np.float32(hist["fitness"][r, epoch])
                    got = np.float32(fitness[i, 0])
                    exact = bool(got == stored)
                    if not exact and not np.isclose(got, stored, rtol=4 * np.finfo(np.float32).eps, atol=0):
                        raise ReplayMismatch(
                            f"row {r}: the replayed best trial (trial {epoch + 1}) scored {float(got)!r}, but the "
                            f"run stored {float(stored)!r}; the replay is not exact, so no measure is written")
                    if shared:
                        top, beaten = _arena_top(cells, hist, r)
                        mean = float(arena_fit[i, 0])
                        if (not np.isclose(mean, top, rtol=4 * np.finfo(np.float32).eps, atol=0) if beaten
                                else epoch != 0):
                            raise ReplayMismatch(
                                f"row {r}: its arena's best trial (trial {epoch + 1}) replayed with a mean robot "
                                f"fitness of {mean!r}, but the arena's best mean trial fitness in the history is "
                                f"{top!r}")
                    elif not np.float32(best[r]) == stored and not _never_beaten(exp, hist, r, best[r]):
                        raise ReplayMismatch(f"row {r}: the best trial (trial {epoch + 1}) stored fitness "
                                             f"{float(stored)!r}, but the replica's best performance is {best[r]!r}")
                    row = {"row": r, "n": int(hist["n"][r]), "bias": float(hist["bias"][r]),
                           "encoding": str(hist["encoding"][r])}
                    for k in exp.axes:
                        if k in hist and k not in row:
                            v = hist[k][r]
                            row[k] = v.item() if hasattr(v, "item") else v
                    row["replica"] = int(hist["replica"][r])
                    if "robot" in hist:
                        row["robot"] = int(hist["robot"][r])
                        row["arena_replay_fitness"] = float(arena_fit[i, 0]) if shared else float(got)
                    row.update({"best_trial": epoch + 1,
                                "best_performance": float(best[r]), "replay_fitness": float(got),
                                "replay_exact": exact, "replay_fitness_mean": float(np.mean(fitness[i])),
                                "trials_replayed": trials, "estimator": estimator, "history": history, **smp})
                    row.update({k: v[i] for k, v in cols.items()})
                    done[r] = row
                new += real
                bar.update(real)
                _save_progress(out, settings, done, timings,
                               state.get("elapsed_s", 0.0) + time.perf_counter() - t_start)
        finally:
            bar.close()
        elapsed = state.get("elapsed_s", 0.0) + time.perf_counter() - t_start
        _save_progress(out, settings, done, timings, elapsed)
        written.append(out / PROGRESS)
        finished = all(r in done for r in rows)
        info = {"status": "finished" if finished else "partial", "rows_done": len([r for r in rows if r in done]),
                "rows_total": len(rows), "settings": settings, "versions": rundir.versions(),
                "device": str(jax.devices()[0].device_kind), "platform": jax.default_backend(),
                "elapsed_s": elapsed, "written": rundir.now(),
                "timings": {k: {**v, "per_network_s": v["total_s"] / max(v["networks"], 1)}
                            for k, v in timings.items()},
                "choices": {"sensor_stream": "number of active sensor bits per tick (0..24), observed alphabet",
                            "state_stream": "network state as `analysis.symbols` (exact up to 30 nodes, hashed "
                                            "beyond), observed alphabet",
                            "internal_nodes": "the two output nodes, then their nearest upstream nodes not fed "
                                              "by a sensor (breadth first, lower index first), those that vary "
                                              "in the replay first",
                            "phi_lag": 1, "te_source_history": 1},
                "columns": MEASURES}
        if "robot" in hist:
            info["choices"]["several_robots"] = (
                "a robot that shares its arena is replayed with its whole arena from the arena's best trial (its "
                "robots' highest mean trial fitness); each robot is a row, measured on its own streams; the "
                "figures and correlations take each arena's mean over its analysed robots as one sample")
        rundir.write_atomic(out / "analysis.json", json.dumps(info, indent=2, default=str))
        written.append(out / "analysis.json")
        if stopped or not finished:
            return written
        table = {r: done[r] for r in rows}
        header = _columns(exp, surrogates)
        rundir.write_atomic(out / "analysis.csv", _csv_text(header, [table[r] for r in rows]))
        written.append(out / "analysis.csv")
        paths, corr = _figures(exp, hist, table, out)
        if corr:
            rundir.write_atomic(out / "correlations.csv", _csv_text(list(corr[0]), corr))
            written.append(out / "correlations.csv")
        written += paths
    return written


def _never_beaten(exp, hist, row, best) -> bool:
    """Whether a replica's best performance is still its cell's initial best (no trial
    beat it: the stored best trial is then the life's first, which may have scored less)."""
    initial = exp.cells()[int(hist["cell"][row])]["protocol.initial_best"]
    return bool(np.float32(initial) == np.float32(best))


def _prepare_out(out: Path) -> None:
    rundir.check_out(out)
    if out.exists():
        entries = [p.name for p in out.iterdir() if not rundir.lock_file(p.name)]
        if entries and not (out / PROGRESS).exists():
            raise rundir.RunDirError(f"--out {out} is not empty and holds no {PROGRESS} (not an analysis directory); "
                                     "give a new or empty directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise rundir.RunDirError(f"cannot create {out}: {e.strerror or e}") from None


def _load_progress(out: Path, settings: dict) -> dict:
    p = out / PROGRESS
    if not p.exists():
        return {"rows": {}, "timings": {}}
    try:
        state = json.loads(p.read_text())
    except ValueError as e:
        raise rundir.RunDirError(f"{p} is not valid JSON ({e}); delete it to start the analysis again") from None
    if not (isinstance(state, dict) and all(isinstance(state.get(k), dict) for k in ("settings", "rows"))
            and isinstance(state.setdefault("timings", {}), dict)):
        raise rundir.RunDirError(f"{p} is not an analysis's progress (an object with settings and rows); "
                                 "delete it to start the analysis again")
    old = state["settings"]
    diff = [k for k in COMPARED if old.get(k) != settings.get(k)]
    diff += [k for k in COMPARED_IF_RECORDED if k in old and old[k] != settings.get(k)]
    if diff:
        show = {k: json.dumps if k in COMPARED_IF_RECORDED else _short for k in diff}  # flags in full
        what = "; ".join(f"{k} = {show[k](old.get(k))} there, {show[k](settings.get(k))} now" for k in diff)
        how = ("the same settings" if not set(diff) & set(COMPARED_IF_RECORDED) else
               "the same settings, JAX version and XLA_FLAGS / BNJAX_CPU_FMA / BNJAX_CPU_YNN")
        raise ValueError(f"{out} holds an analysis with other settings ({what}); rerun with {how} to "
                         "continue it, or give another --out")
    return state


def _short(v):
    s = json.dumps(v)
    return s if len(s) < 60 else s[:57] + "..."


def _save_progress(out: Path, settings: dict, done: dict, timings: dict, elapsed: float) -> None:
    body = {"settings": settings, "rows": {str(r): v for r, v in sorted(done.items())}, "timings": timings,
            "elapsed_s": elapsed}
    rundir.write_atomic(out / PROGRESS, json.dumps(body, default=_jsonable))


def _jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


__all__ = ["MEASURES", "ReplayMismatch", "analyse_run", "arena_streams", "check_history",
           "internal_nodes_of", "measure_batch", "resolve_internal_nodes", "row_keys", "select_rows", "sensor_count"]
