"""The ARGoS export: the .argos file checked value by value, and the Lua controller run in
a real Lua interpreter (lupa) with a stand-in for ARGoS's `robot` table, fed the noisy
readings bnjax recorded, against bnjax tick for tick (wheel commands, node values, bits,
fitness), in fixed mode and, with an injected random stream, in adapt mode."""

import copy
import dataclasses
import math
import random
import re
import types
import xml.etree.ElementTree as ET
from pathlib import Path

import bnjax  # noqa: F401  (first: the CPU determinism flag)
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bnjax import export, robot
from bnjax import network as bn
from bnjax.arena import Arena, make_arena, paper_arena, with_circles
from bnjax.constants import FOOTBOT

lupa = pytest.importorskip("lupa")
try:  # ARGoS 3 embeds Lua 5.3
    from lupa import lua53 as LUA
except ImportError:  # pragma: no cover
    LUA = lupa

ARENA = paper_arena()
TICKS = 2000
SPEED = 5.0  # cm/s of an ON wheel

HARNESS = r"""
robot = {proximity = {}, wheels = {}}
for i = 1, 24 do
  local a = math.pi / 24 + (i - 1) * math.pi / 12
  if a > math.pi then a = a - 2 * math.pi end   -- signed, as ARGoS may report them
  robot.proximity[i] = {value = 0, angle = a}
end
harness = {vl = {}, vr = {}, calls = 0, nodes = {}}
robot.wheels.set_velocity = function(l, r)
  local k = harness.calls + 1
  harness.calls = k
  harness.vl[k], harness.vr[k] = l, r
end
function harness_positioning(format)
  if format == "quaternion" then
    robot.positioning = {position = {x = 0, y = 0, z = 0}, orientation = {w = 1, x = 0, y = 0, z = 0}}
  else
    robot.positioning = {position = {x = 0, y = 0, z = 0}, orientation = {angle = 0, axis = {x = 0, y = 0, z = 1}}}
  end
end
function harness_run(readings, poses, count, keep_nodes)
  for s = 1, count do
    local base = (s - 1) * 24
    for i = 1, 24 do robot.proximity[i].value = readings[base + i] end
    if poses then
      local P = robot.positioning
      local h = poses[3 * s]
      P.position.x, P.position.y = poses[3 * s - 2], poses[3 * s - 1]
      local o = P.orientation
      if o.w ~= nil then
        o.w, o.z = math.cos(h / 2), math.sin(h / 2)
      else
        o.angle = math.abs(h)
        o.axis.z = (h < 0) and -1 or 1
      end
    end
    step()
    if keep_nodes then harness.nodes[bnjax_state.steps] = table.concat(bnjax_state.nodes) end
  end
end
"""


class LuaRobot:
    """The exported controller in its own Lua state (as each ARGoS robot has)."""

    def __init__(self, source, *, runtime=LUA, positioning=None, rand=None):
        self.L = runtime.LuaRuntime()
        self.L.execute(HARNESS)
        self.g = self.L.globals()
        if positioning:
            self.g.harness_positioning(positioning)
        self.L.execute(source)
        if rand is not None:
            self.g.bnjax_random = rand
        self.steps = 0

    def init(self):
        self.g.init()

    def run(self, readings, poses=None, keep_nodes=False):
        readings = np.asarray(readings, np.float64)
        r = self.L.table_from(readings.ravel().tolist())
        p = None if poses is None else self.L.table_from(np.asarray(poses, np.float64).ravel().tolist())
        self.g.harness_run(r, p, len(readings), keep_nodes)
        self.steps += len(readings)

    def velocities(self):
        h = self.g.harness
        return np.array([[h.vl[k], h.vr[k]] for k in range(1, h.calls + 1)], np.float64)

    def nodes(self, n):
        strs = [self.g.harness.nodes[s] for s in range(1, self.steps + 1)]
        return (np.frombuffer("".join(strs).encode(), np.uint8) - ord("0")).reshape(self.steps, n)

    def coupling(self):
        c = self.g.bnjax_state.coupling
        return np.array([c[i] for i in range(1, 25)]) - 1


def _command_bits(v):
    assert set(np.unique(v)) <= {0.0, SPEED}, "set_velocity must get 0 or 5 cm/s"
    return (v == SPEED).astype(np.uint8)


def _node_trace(params, bits):
    """bnjax's node values and commands after each tick: its `robot.control` (a tick's
    first phase) scanned over the sensor bits the rollout recorded."""
    n = params.network.inputs.shape[-2]
    widx = robot.write_index(params.coupling, n)
    st = robot.init_state(jax.random.key(0), n)

    def body(st, b):
        nodes, wheels = robot.control(params, st, widx)
        st = dataclasses.replace(st, nodes=nodes, wheels=wheels, bits=b, primed=jnp.asarray(True))
        return st, (nodes, wheels)

    return jax.lax.scan(body, st, bits)[1]


def _batch(cases, ticks, seed):
    """bnjax's record of each case (`robot.rollout(..., record=True)`) and its node values
    after each tick (`_node_trace`, whose commands must be the record's)."""
    params = [robot.make_params(nt, ARENA, c, dual=d, noise=0.01, saturation=s) for nt, c, d, s in cases]
    n = cases[0][0].n
    states = [robot.init_state(jax.random.key(seed), n)] * len(cases)
    recs = [jax.tree.map(np.asarray, robot.rollout(p, s, ticks, record=True)[2]) for p, s in zip(params, states)]
    rec = jax.tree.map(lambda *xs: np.stack(xs), *recs)
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *params)
    nodes, wheels = jax.jit(jax.vmap(_node_trace))(stacked, jnp.asarray(rec.bits))
    np.testing.assert_array_equal(np.asarray(wheels), rec.wheels)
    return rec, np.asarray(nodes)


def _shared_coupling(n, seed):
    c = np.random.default_rng(seed).integers(0, n, 24)  # duplicates and output nodes
    c[[3, 9, 17, 23]] = c[0]
    c[[5, 11]] = n - 1
    return c


@pytest.fixture(scope="module")
def fixed_100():
    """Five networks (b = 0.21, 0.5, 0.79), both encodings, identity / distinct / shared
    couplings, saturation on and off; picked from 42 candidates as robots that move and
    see: both wheels on, one wheel on, contacts, a shared node whose sensors disagree."""
    def net(seed, bias):
        return bn.random_network(jax.random.key(seed), 100, bias)

    distinct = np.random.default_rng(3).choice(98, 24, replace=False)
    shared = _shared_coupling(100, 3)
    cases = [
        (net(42, 0.21), distinct, True, 1.0),
        (net(44, 0.5), np.arange(24), False, 0.9),
        (net(42, 0.21), shared, True, 1.0),
        (net(50, 0.5), shared, False, 1.0),
        (net(41, 0.79), distinct, False, 0.9),
        (net(45, 0.5), np.arange(24), True, 0.9),
    ]
    rec, nodes = _batch(cases, TICKS, seed=11)
    return cases, rec, nodes


@pytest.fixture(scope="module")
def fixed_1000():
    net = bn.random_network(jax.random.key(74), 1000, 0.5)
    c = _shared_coupling(1000, 5)
    cases = [(net, c, False, 1.0), (net, c, True, 1.0)]
    rec, nodes = _batch(cases, TICKS, seed=12)
    return cases, rec, nodes


def _check_fixed(case, rec, nodes, tmp_path, poses_format):
    net, coupling, dual, sat = case
    n = net.n
    # bnjax compares float32 readings with float32(theta) and the controller with the
    # double theta: they could only disagree on a reading of exactly float32(0.1)
    assert not np.any(rec.readings == np.float32(0.1))
    log_path = tmp_path / "log.csv"
    src = export.lua_controller(net, coupling, dual=dual, saturation=sat, log_path=str(log_path), log_poses=True)
    lua = LuaRobot(src, positioning=poses_format)
    lua.init()
    poses = np.concatenate([rec.pos, rec.heading[:, None]], axis=1)
    lua.run(rec.readings, poses=poses, keep_nodes=True)
    lua.g.destroy()
    cmd = _command_bits(lua.velocities())
    # ARGoS step s's command is bnjax tick s's; step s scores with Tick[s-1].wheels
    np.testing.assert_array_equal(cmd[:-1], rec.wheels[1:])
    np.testing.assert_array_equal(rec.wheels[0], [0, 0])
    np.testing.assert_array_equal(lua.nodes(n)[:-1], nodes[1:])
    log = export.read_log(log_path)
    np.testing.assert_array_equal(log["step"], np.arange(1, TICKS + 1))
    np.testing.assert_array_equal(log["readings"], rec.readings.astype(np.float64))
    np.testing.assert_array_equal(log["bits"], rec.bits)
    np.testing.assert_array_equal(log["wheels"], rec.wheels)
    np.testing.assert_array_equal(log["command"], cmd)
    np.testing.assert_allclose(log["fitness"], rec.fitness, atol=1e-6)
    assert log["fitness"][0] == 0.0  # ARGoS's first step: standing still
    np.testing.assert_array_equal(log["event_step"], [1200])  # one trial end (T = 1200) in 2000 steps
    np.testing.assert_allclose(log["trial_fitness"], [rec.fitness[:1200].mean()], rtol=1e-5, atol=1e-7)
    rep = export.compare(log, rec)
    assert rep.ok, rep.summary()
    assert rep.max_pose_diff[0] < 1e-12 and rep.max_pose_diff[1] < 1e-9
    return log


@pytest.mark.parametrize("i", range(6))
def test_fixed_mode_matches_bnjax_n100(fixed_100, tmp_path, i):
    """2000 ticks of each `fixed_100` case: every command, node value, bit and fitness term."""
    cases, rec, nodes = fixed_100
    r = robot.Tick(*(a[i] for a in rec))
    _check_fixed(cases[i], r, nodes[i], tmp_path, "quaternion" if i % 2 else "angle_axis")
    assert r.wheels.any() and 0 < r.bits.mean() < 1  # the robot moved and saw something


def test_fixed_cases_exercise_the_model(fixed_100):
    """The batch covers what the controller must get right: a shared node whose sensors
    disagree (highest-numbered wins), both wheels on, one wheel on, contact readings."""
    cases, rec, _ = fixed_100
    c = cases[2][1]
    bits = rec.bits[2]
    assert c[0] == c[23] and np.any(bits[:, 0] != bits[:, 23])
    w = rec.wheels.reshape(-1, 2)
    assert np.any(w.sum(1) == 2) and np.any(w.sum(1) == 1)
    assert np.any(rec.readings > 0.9)


def test_fixed_mode_matches_bnjax_n1000(fixed_1000, tmp_path):
    cases, rec, nodes = fixed_1000
    for i in range(2):
        r = robot.Tick(*(a[i] for a in rec))
        _check_fixed(cases[i], r, nodes[i], tmp_path, "quaternion")


@pytest.mark.parametrize("runtime", ["lua51", "lua52", "lua54", "luajit21"])
def test_other_lua_versions(fixed_100, runtime):
    """Older ARGoS releases embed Lua 5.2; the script is 5.1-5.4 and LuaJIT clean."""
    try:
        rt = __import__(f"lupa.{runtime}", fromlist=["LuaRuntime"])
    except ImportError:
        pytest.skip(f"lupa has no {runtime}")
    cases, rec, _ = fixed_100
    net, c, dual, sat = cases[5]
    lua = LuaRobot(export.lua_controller(net, c, dual=dual, saturation=sat), runtime=rt)
    lua.init()
    lua.run(rec.readings[5, :400])
    np.testing.assert_array_equal(_command_bits(lua.velocities())[:-1], rec.wheels[5, 1:400])


# ----------------------------------------------------------------------------- adapt mode
class Stream:
    """The injected random source: rand(lo, hi), an integer uniform in [lo, hi]."""

    def __init__(self, seed):
        self.rng = random.Random(seed)
        self.calls = 0

    def __call__(self, lo, hi):
        self.calls += 1
        return self.rng.randint(lo, hi)


class DecisionModel:
    """adaptation.decide's rule in plain Python: accept by the acceptance rule (`accepts`);
    after an improvement (f > best) with retest, the same candidate again; else `move` a
    copy of the best (returning q). decide(f) -> (event, q)."""

    def __init__(self, genome, settings, rand):
        self.p, self.rand = types.SimpleNamespace(**settings), rand
        self.candidate, self.best = copy.deepcopy(genome), copy.deepcopy(genome)
        self.best_f = float(self.p.best_fitness)

    def accepts(self, f):
        return f > self.best_f if self.p.acceptance == "greater" else f >= self.best_f

    def decide(self, f):
        accept, improved = self.accepts(f), f > self.best_f
        if accept:
            self.best, self.best_f = copy.deepcopy(self.candidate), f
        q = 0
        if not (improved and self.p.retest):
            self.candidate = copy.deepcopy(self.best)
            q = self.move(self.candidate)
        return ("accept" if accept else "reject"), q


class ProtocolModel(DecisionModel):
    """The adaptation protocol in plain Python (protocol.py / adaptation.decide's rule),
    drawing from a `Stream` in the order bnjax.export documents."""

    def __init__(self, coupling, settings, n, outputs, rand):
        super().__init__([int(v) for v in coupling], settings, rand)
        self.n = n
        self.allowed = [v for v in range(n) if not (self.p.exclude_outputs and v in outputs)]

    def move(self, c):
        q = self.rand(self.p.q_min, self.p.q_max)
        if self.p.perturbation == "distinct_uncoupled":
            order = list(range(24))
            for j in range(q):
                k = self.rand(j + 1, 24) - 1
                order[j], order[k] = order[k], order[j]
                free = [v for v in self.allowed if v not in set(c)]
                c[order[j]] = free[self.rand(1, len(free)) - 1]
        else:
            for _ in range(q):
                s = self.rand(1, 24) - 1
                c[s] = self.allowed[self.rand(1, len(self.allowed)) - 1]
        return q


def _trial_fitness(readings, wheels, saturation):
    """MODEL.md's f in double, summed in order, divided by T (as the controller does)."""
    total = 0.0
    for r, (wl, wr) in zip(readings.astype(np.float64).tolist(), wheels.tolist()):
        pmax = max(1.0 if v > saturation else v for v in r)
        total += (1 - pmax) * (1 - abs(wl - wr)) * (wl + wr) / 2
    return total / len(readings)


PAPER = dict(ticks=100, perturbation="distinct_uncoupled", q_min=1, q_max=6, exclude_outputs=True,
             acceptance="greater", retest=False, best_fitness=-math.inf)
AUTHORS = dict(ticks=100, perturbation="with_replacement", q_min=1, q_max=6, exclude_outputs=False,
               acceptance="greater", retest=True, best_fitness=0.0)
ADAPT_CASES = {  # settings, saturation, dual, (network seed, bias), identity initial coupling
    "paper": (PAPER, 1.0, False, (9, 0.79), False),
    "authors": (AUTHORS, 0.9, False, (9, 0.5), True),
    "dual_ge_retest": (dict(PAPER, acceptance="greater_equal", retest=True, best_fitness=0.0), 0.9, True, (12, 0.5),
                       False),
    # the authors' rewiring kept off the output nodes: its draws index the allowed nodes
    "authors_excluding_outputs": (dict(AUTHORS, exclude_outputs=True), 0.9, False, (9, 0.5), True),
}


@pytest.mark.parametrize("name", sorted(ADAPT_CASES))
def test_adapt_mode_matches_protocol_model(name, tmp_path):
    """Ten trials: each trial's readings come from bnjax's rollout of the coupling the
    Python model chose; the controller, drawing from the same stream, must choose the
    same couplings and send bnjax's commands tick for tick."""
    settings, sat, dual, (seed, bias), identity = ADAPT_CASES[name]
    trials, n, T = 10, 100, settings["ticks"]
    net = bn.random_network(jax.random.key(seed), n, bias)
    c0 = np.arange(24) if identity else np.random.default_rng(1).choice(n - 2, 24, replace=False)
    log_path = tmp_path / "adapt.csv"
    src = export.lua_controller(net, c0, dual=dual, mode="adapt", saturation=sat, log_path=str(log_path), **settings)
    lua_stream, model_stream = Stream(123), Stream(123)
    model = ProtocolModel(c0, settings, n, [n - 1, n - 2], model_stream)
    lua = LuaRobot(src, rand=lua_stream)
    lua.init()
    state = robot.init_state(jax.random.key(4), n)
    records, events = [], []
    for _ in range(trials):
        params = robot.make_params(net, ARENA, np.array(model.candidate), dual=dual, noise=0.01, saturation=sat)
        state, f32, rec = robot.rollout(params, state, T, record=True)
        rec = jax.tree.map(np.asarray, rec)
        records.append(rec)
        lua.run(rec.readings)
        f = _trial_fitness(rec.readings, rec.wheels, sat)
        np.testing.assert_allclose(f, float(f32), rtol=1e-5, atol=1e-7)
        kind, q = model.decide(f)
        events.append((kind, f, model.best_f, q, list(model.candidate)))
        np.testing.assert_array_equal(lua.coupling(), model.candidate)
    lua.g.destroy()
    assert lua_stream.calls == model_stream.calls > 0
    wheels = np.concatenate([r.wheels for r in records])
    np.testing.assert_array_equal(_command_bits(lua.velocities())[:-1], wheels[1:])
    log = export.read_log(log_path)
    np.testing.assert_array_equal(log["event_step"], (np.arange(trials) + 1) * T)
    np.testing.assert_array_equal(log["trial"], np.arange(trials))
    assert log["event"].tolist() == [e[0] for e in events]
    np.testing.assert_array_equal(log["trial_fitness"], [e[1] for e in events])  # same double arithmetic
    np.testing.assert_array_equal(log["best_fitness"], [e[2] for e in events])
    np.testing.assert_array_equal(log["q"], [e[3] for e in events])
    np.testing.assert_array_equal(log["coupling"], [e[4] for e in events])
    assert {"accept", "reject"} <= set(log["event"].tolist()), "the case should both accept and reject"
    rep = export.compare(log, records)
    assert rep.ok and rep.max_pose_diff is None, rep.summary()
    dec = export.check_decisions(log, export.controller_settings(src))
    assert dec.ok and dec.trials_checked == trials and dec.accepted == [e[0] for e in events].count("accept"), dec


def test_an_accepted_tie_is_not_retested(tmp_path):
    """With retest and acceptance greater_equal, a trial that ties the best (0 against a
    best of 0: every reading 1, so 1 - p_max = 0) is accepted and followed by a new
    candidate, not a retest, as bnjax's `adaptation.decide` does
    (tests/test_adaptation.py::test_retest_follows_improvements_only): a robot scoring 0
    would otherwise retest one coupling for the rest of its life. `check_decisions` holds
    the controller to it."""
    net = bn.random_network(jax.random.key(2), 100, 0.5)
    log_path = tmp_path / "ties.csv"
    settings = dict(PAPER, ticks=5, acceptance="greater_equal", retest=True, best_fitness=0.0)
    src = export.lua_controller(net, np.arange(24), mode="adapt", log_path=str(log_path), **settings)
    lua = LuaRobot(src, rand=Stream(3))
    lua.init()
    lua.run(np.ones((20, 24)))
    lua.g.destroy()
    log = export.read_log(log_path)
    assert log["event"].tolist() == ["accept"] * 4 and (log["trial_fitness"] == 0).all()
    assert (log["q"] > 0).all() and len({tuple(c) for c in log["coupling"]}) == 4
    st = export.controller_settings(src)
    assert export.check_decisions(log, st).ok
    retested = dict(log, q=np.zeros(4, np.int64), coupling=np.tile(np.arange(24), (4, 1)))
    got = export.check_decisions(retested, st)
    assert got.first_bad_trial == 0 and got.reason == "q = 0, outside q_min..q_max = 1..6", got


def test_adapt_uses_math_random_by_default():
    """Without an injected source, math.random (seeded by `seed`) drives the draws, and
    reset() replays the same life."""
    net = bn.random_network(jax.random.key(2), 100, 0.5)
    src = export.lua_controller(net, np.arange(24), mode="adapt", seed=7, **dict(AUTHORS, ticks=5))
    lua = LuaRobot(src)
    lua.init()
    readings = np.random.default_rng(0).uniform(0, 0.3, (60, 24))
    lua.run(readings)
    first = lua.coupling()
    assert not np.array_equal(first, np.arange(24))
    lua.g.reset()
    lua.run(readings)
    np.testing.assert_array_equal(lua.coupling(), first)
    v = lua.velocities()
    np.testing.assert_array_equal(v[:60], v[60:])


# ----------------------------------------------------------------------------- init() checks
def _corrupt_table_row(src, name, value):
    head = f"  {name} = {{\n{{"
    i = src.index(head) + len(head)
    return src[:i] + value + src[src.index(",", i):]


@pytest.mark.parametrize("mutate, message", [
    (lambda s: _corrupt_table_row(s, "tables", "2"), r"tables\[1\]\[1\] = 2: must be an integer in \[0, 1\]"),
    (lambda s: _corrupt_table_row(s, "inputs", "101"), r"inputs\[1\]\[1\] = 101: must be an integer in \[1, 100\]"),
    (lambda s: _corrupt_table_row(s, "tables", "0.5"), r"tables\[1\]\[1\] = 0.5"),
    (lambda s: s.replace("  nodes0 = {0,", "  nodes0 = {2,", 1), r"nodes0\[1\] = 2"),
    (lambda s: s.replace("  coupling = {1,", "  coupling = {0,", 1), r"coupling\[1\] = 0: must be an integer in \[1, 100\]"),
    (lambda s: s.replace("  outputs = {100,", "  outputs = {", 1), r"outputs has 1 entries, expected 2"),
    (lambda s: s.replace("  n = 100,", "  n = 99,", 1), r"inputs must have n = 99 rows, got 100"),
    (lambda s: s.replace('  mode = "fixed",', '  mode = "fixd",', 1), r"mode = fixd: allowed: fixed, adapt"),
])
def test_init_rejects_corrupted_data(mutate, message):
    net = bn.random_network(jax.random.key(1), 100, 0.5)
    src = export.lua_controller(net, np.arange(24))
    LuaRobot(src).init()  # the intact script passes
    with pytest.raises(LUA.LuaError, match="bnjax controller: " + message):
        LuaRobot(mutate(src)).init()


@pytest.mark.parametrize("mechanism, old, new, message", [
    ("inputs_outputs", "  p_outputs = 0.5,", "  p_outputs = 2,", r"p_outputs = 2: must be a probability in \[0, 1\]"),
    ("inputs_outputs", '  mechanism = "inputs_outputs",', '  mechanism = "outputs",',
     r"mechanism = outputs: allowed: inputs_outputs"),
    ("structure", "  self_loops = false,", "  self_loops = 0,", r"self_loops must be true or false, got 0"),
    ("structure", '  mechanism = "structure",', '  mechanism = "functions",', r"mechanism = functions: allowed: structure"),
    ("anneal", '  schedule = "constant",', '  schedule = "step",', r"schedule = step: allowed: constant, exponential"),
    ("anneal", "  schedule_steps = 1200,", "  schedule_steps = 0,", r"schedule_steps = 0: must be an integer >= 1"),
    ("anneal", "  epoch0 = 0,", "  epoch0 = 1.5,", r"epoch0 = 1.5: must be an integer >= 0"),
    ("anneal", "  temperature = 0.0,", "  temperature = math.huge,", r"temperature = inf: must be a finite number >= 0"),
])
def test_init_rejects_corrupted_mechanism_data(mechanism, old, new, message):
    """A mechanism's own settings are checked in init() too, and a data block edited to
    another mechanism than the script's is refused."""
    net = bn.random_network(jax.random.key(1), 100, 0.5)
    kw = {"acceptance": "anneal"} if mechanism == "anneal" else {"mechanism": mechanism}
    src = export.lua_controller(net, np.arange(24), mode="adapt", **kw)
    LuaRobot(src).init()
    assert src.count(old) == 1
    with pytest.raises(LUA.LuaError, match="bnjax controller: " + message):
        LuaRobot(src.replace(old, new)).init()


@pytest.mark.parametrize("setup, kw, message", [
    ("robot.proximity = nil", {}, r"robot.proximity has 0 entries.*footbot_proximity"),
    ("robot.proximity[3].angle = 0.0", {}, r"proximity\[3\].angle.*sensor order"),
    ("robot.wheels = nil", {}, r"set_velocity is missing.*differential_steering"),
    ("", {"log_poses": True}, r"robot.positioning is missing.*<positioning"),
    ("", {"check_angles": False, "_setup": "robot.proximity[3].angle = 0.0"}, None),
])
def test_init_checks_the_robot(setup, kw, message):
    net = bn.random_network(jax.random.key(1), 100, 0.5)
    extra = kw.pop("_setup", "")
    lua = LuaRobot(export.lua_controller(net, np.arange(24), **kw))
    lua.L.execute(setup + "\n" + extra)
    if message is None:
        lua.init()
    else:
        with pytest.raises(LUA.LuaError, match=message):
            lua.init()


def test_bad_random_source_is_an_error():
    net = bn.random_network(jax.random.key(1), 100, 0.5)
    lua = LuaRobot(export.lua_controller(net, np.arange(24), mode="adapt", **dict(AUTHORS, ticks=2)),
                   rand=lambda lo, hi: hi + 1)
    lua.init()
    with pytest.raises(LUA.LuaError, match=r"random source returned 7 for an integer in \[1, 6\]"):
        lua.run(np.zeros((2, 24)))


def test_python_side_validation():
    net = bn.random_network(jax.random.key(1), 100, 0.5)
    with pytest.raises(ValueError, match="coupling maps a sensor to node 100"):
        export.lua_controller(net, np.full(24, 100))
    with pytest.raises(ValueError, match="perturbation = 'swap'"):
        export.lua_controller(net, np.arange(24), mode="adapt", perturbation="swap")
    with pytest.raises(ValueError, match=r"acceptance = 'metropolis'; allowed: \['greater', 'greater_equal', 'anneal'\]"):
        export.lua_controller(net, np.arange(24), mode="adapt", acceptance="metropolis")
    with pytest.raises(ValueError, match="nodes0 must be 100 values"):
        export.lua_controller(net, np.arange(24), np.full(100, 2))
    with pytest.raises(ValueError, match="ticks = 0"):
        export.lua_controller(net, np.arange(24), ticks=0)
    with pytest.raises(ValueError, match="mode = 'evolve'"):
        export.lua_controller(net, np.arange(24), mode="evolve")
    two = jax.tree.map(lambda *x: jnp.stack(x), *[bn.random_network(jax.random.key(i), 30, 0.5) for i in (1, 2)])
    with pytest.raises(ValueError, match=r"network.inputs must be \[n, k\] with k in 1..5 \(one unbatched network\), "
                                         r"got \(2, 30, 3\)"):
        export.lua_controller(two, np.arange(24))


@pytest.mark.parametrize("kw,message", [
    ({"saturation": math.nan}, r"^saturation = nan: must be a finite number$"),
    ({"threshold": "0.1"}, r"^threshold = '0.1': must be a finite number$"),
    ({"wheel_speed": 0.0}, r"^wheel_speed = 0.0: must be positive \(m/s\)$"),
    ({"mode": "adapt", "q_min": 3, "q_max": 2}, r"^q_min, q_max = 3, 2: need integers 0 <= q_min <= q_max$"),
    ({"mode": "adapt", "q_max": 25}, r"^q_max = 25: distinct_uncoupled moves at most 24 sensors$"),
    ({"best_fitness": math.nan}, r"^best_fitness = nan: must be a number \(-inf allowed\)$"),
    ({"coupling": np.arange(24.0)}, r"^coupling must be 24 integer node indices, got shape \(24,\) dtype float64$"),
    ({"mode": "adapt", "mechanism": "inputs_outputs", "p_outputs": 1.5}, r"^p_outputs = 1.5: must be a probability in "
                                                                         r"\[0, 1\]$"),
    ({"mode": "adapt", "mechanism": "inputs_outputs", "q_max": 25},
     r"^q_max = 25: distinct_uncoupled moves at most 24 sensors$"),
    ({"mode": "adapt", "mechanism": "structure", "self_loops": "no"}, r"^self_loops = 'no': must be True or False$"),
    ({"mode": "adapt", "acceptance": "anneal", "temperature": -1.0},
     r"^temperature = -1.0: the annealing temperature T0 must be a finite number >= 0$"),
    ({"mode": "adapt", "acceptance": "anneal", "schedule": "step"},
     r"^schedule = 'step'; allowed: \['constant', 'exponential', 'cosine', 'linear'\]$"),
    ({"mode": "adapt", "acceptance": "anneal", "schedule_steps": 0}, r"^schedule_steps = 0: must be an integer >= 1$"),
    ({"mode": "adapt", "acceptance": "anneal", "schedule_rate": 2.0}, r"^schedule_rate = 2.0: must lie in \[0, 1\]$"),
    ({"mode": "adapt", "acceptance": "anneal", "epoch0": -3}, r"^epoch0 = -3: the epochs done before must be an "
                                                            r"integer >= 0$"),
    ({"mode": "fixed", "mechanism": "structure"}, r"^mechanism = 'structure': only mode 'adapt' perturbs"),
    ({"mode": "adapt", "mechanism": "swap"}, r"^mechanism = 'swap'; allowed: \['inputs', 'functions', 'outputs', "
                                             r"'structure', 'inputs_outputs'\]$"),
])
def test_controller_arguments_that_cannot_be_exported_are_named(kw, message):
    net = bn.random_network(jax.random.key(1), 100, 0.5)
    coupling = kw.pop("coupling", np.arange(24))
    with pytest.raises(ValueError, match=message):
        export.lua_controller(net, coupling, **kw)


@pytest.mark.parametrize("kw,message", [
    ({"pose": (0.0, math.nan, 0.0)}, r"pose = \(0.0, nan, 0.0\): must be \(x, y, heading\) finite numbers"),
    ({"noise": 1.5}, r"noise = 1.5: the noise level must lie in \[0, 1\]"),
    ({"random_seed": -1}, r"random_seed = -1: must be an integer in \[1, 2\^32\)"),
    ({"random_seed": 0}, r"random_seed = 0: must be an integer in \[1, 2\^32\) \(ARGoS takes random_seed 0 to mean: "
                         r"seed from the clock\)"),
    ({"random_seed": 2**32}, r"random_seed = 4294967296: must be an integer"),
    ({"random_seed": True}, r"random_seed = True: must be an integer"),
    ({"arena_size": (3, 0, 1)}, r"arena_size = \(3.0, 0.0, 1.0\): must be three finite positive lengths \(m\)"),
    ({"arena_size": (math.inf, 3, 1)}, r"arena_size = \(inf, 3.0, 1.0\): must be three finite positive lengths"),
    ({"arena_height": 0}, r"^arena_height = 0: must be a finite length > 0 \(m\)$"),
    ({"arena_height": math.nan}, r"^arena_height = nan: must be a finite length > 0 \(m\)$"),
    ({"obstacle_height": -0.1}, r"^obstacle_height = -0.1: must be a finite length > 0 \(m\)$"),
    ({"robot_radius": 0.0}, r"^robot_radius = 0.0: must be a finite length > 0 \(m\)$"),
    ({"robot_radius": True}, r"^robot_radius = True: must be a finite length > 0 \(m\)$"),
])
def test_experiment_arguments_that_cannot_be_exported_are_named(kw, message):
    with pytest.raises(ValueError, match=message):
        export.argos_experiment(ARENA, trials=1, ticks=10, **kw)


def test_a_log_that_is_not_bnjax_s_is_refused_naming_the_line(tmp_path):
    header = ("step,x,y,heading,wl,wr,f,cl,cr,event,trial,trial_fitness,best_fitness,q,coupling,"
              + ",".join(f"r{i}" for i in range(24)) + "," + ",".join(f"b{i}" for i in range(24)))
    cases = {"foreign": ("step,x\n", r"not a bnjax ARGoS log \(first line 'step,x'\)"),
             "version": (f"# bnjax-argos-log {export.LOG_VERSION + 1}\n# mode=fixed\n{header}\n",
                         rf"log version {export.LOG_VERSION + 1}; this bnjax reads version {export.LOG_VERSION}"),
             "columns": (f"# bnjax-argos-log {export.LOG_VERSION}\n# mode=fixed\nstep,x,y\n",
                         r"header lacks columns \['heading', 'wl'"),
             "short": (f"# bnjax-argos-log {export.LOG_VERSION}\n# mode=fixed\n{header}\n1,2,3\n",
                       r"short.log, line 4: 3 fields, expected 63"),
             "noversion": ("# bnjax-argos-log\n", r"first line '# bnjax-argos-log' ends without a log version"),
             "settings": (f"# bnjax-argos-log {export.LOG_VERSION}\nmode fixed\n",
                          r"settings.log, line 2: expected the settings as '# key=value ...', got 'mode fixed'"),
             # ARGoS stopped (or was killed) before the controller wrote a step
             "noheader": (f"# bnjax-argos-log {export.LOG_VERSION}\n# mode=fixed\n",
                          r"ends after its settings line, with no column header; did the ARGoS run stop"),
             "nosteps": (f"# bnjax-argos-log {export.LOG_VERSION}\n# mode=fixed\n{header}\n",
                         r"nosteps.log: holds no steps, only its header; did the ARGoS run stop before its first")}
    row = ["0"] * 63
    row[9:15] = ["end", "1", "0.5", "", "", " ".join(["3"] * 24)]
    good = f"# bnjax-argos-log {export.LOG_VERSION}\n# mode=fixed n=100 trial_ticks=10 threshold=0.1 " \
           "saturation=1 speed_cm_s=5\n" + header + "\n"
    bad_x, bad_c, bad_t = list(row), list(row), list(row)
    bad_x[1] = "nan?"
    bad_c[14] = "3 3"
    bad_t[10] = "1.5"
    cases.update({"number": (good + ",".join(bad_x) + "\n", r"number.log, line 4: x = 'nan\?' is not a number"),
                  "coupling": (good + ",".join(bad_c) + "\n", r"coupling.log, line 4: coupling has 2 entries, "
                                                               r"expected 24"),
                  "trial": (good + ",".join(bad_t) + "\n", r"trial.log, line 4: trial = '1.5' is not an integer"),
                  "lacks": (good.replace(" speed_cm_s=5", "") + ",".join(row) + "\n",
                            r"lacks.log, line 2: the settings lack speed_cm_s")})
    (tmp_path / "ok.log").write_text(good + ",".join(row) + "\n")
    log = export.read_log(tmp_path / "ok.log")
    assert log["coupling"].tolist() == [[3] * 24] and log["trial"].tolist() == [1] and int(log["n"]) == 100
    for name, (text, message) in cases.items():
        (tmp_path / f"{name}.log").write_text(text)
        with pytest.raises(ValueError, match=message):
            export.read_log(tmp_path / f"{name}.log")


def test_adapt_settings_from_a_protocol():
    mech = types.SimpleNamespace(perturbation="with_replacement", q_min=1, q_max=6, exclude_outputs=False)
    new_style = types.SimpleNamespace(ticks=1200, retest=True, mechanism=mech,
                                      acceptance=types.SimpleNamespace(rule="greater"))
    got = export.adapt_settings(new_style)
    assert got == {k: v for k, v in dict(AUTHORS, ticks=1200).items() if k != "best_fitness"}
    flat = types.SimpleNamespace(ticks=100, retest=False, acceptance="greater", **{k: PAPER[k] for k in
                                 ("perturbation", "q_min", "q_max", "exclude_outputs")})
    assert export.adapt_settings(flat) == {k: v for k, v in PAPER.items() if k != "best_fitness"}
    with pytest.raises(ValueError, match="acceptance = 'metropolis'"):
        export.adapt_settings(types.SimpleNamespace(ticks=1, retest=False, mechanism=mech,
                                                    acceptance=types.SimpleNamespace(rule="metropolis")))
    with pytest.raises(ValueError, match=r"annealing needs its schedule, steps and rate .*missing schedule, steps, rate"):
        export.adapt_settings(types.SimpleNamespace(ticks=1, retest=False, mechanism=mech,
                                                    acceptance=types.SimpleNamespace(rule="anneal")))
    from bnjax.acceptance import Acceptance

    got = export.adapt_settings(types.SimpleNamespace(ticks=3, retest=True, mechanism=mech,
                                                      acceptance=Acceptance("anneal", "cosine", 40, 0.25)))
    assert got == {**{k: v for k, v in dict(AUTHORS, ticks=3).items() if k != "best_fitness"},
                   "acceptance": "anneal", "schedule": "cosine", "schedule_steps": 40, "schedule_rate": 0.25}
    with pytest.raises(ValueError, match=r"protocol.mechanism = namespace\(q_min=1\): the Lua controller implements "
                                         r"bnjax's mechanisms \(inputs, functions, outputs, structure, inputs_outputs\)"):
        export.adapt_settings(types.SimpleNamespace(ticks=1, retest=False, mechanism=types.SimpleNamespace(q_min=1)))
    from bnjax.mechanisms import Functions, InputsOutputs, Outputs, Structure

    got = export.adapt_settings(types.SimpleNamespace(ticks=9, retest=False, mechanism=Outputs(exclude_coupled=False),
                                                      acceptance="greater"))
    assert got == {"ticks": 9, "mechanism": "outputs", "exclude_coupled": False, "acceptance": "greater",
                   "retest": False}

    got = export.adapt_settings(types.SimpleNamespace(ticks=50, retest=True, mechanism=Functions(q_min=2, q_max=9),
                                                      acceptance="greater_equal"))
    assert got == {"ticks": 50, "mechanism": "functions", "q_min": 2, "q_max": 9, "acceptance": "greater_equal",
                   "retest": True}
    got = export.adapt_settings(types.SimpleNamespace(ticks=7, retest=False, mechanism=Structure(2, 5, True),
                                                      acceptance="greater"))
    assert got == {"ticks": 7, "mechanism": "structure", "q_min": 2, "q_max": 5, "self_loops": True,
                   "acceptance": "greater", "retest": False}
    got = export.adapt_settings(types.SimpleNamespace(ticks=8, retest=True, acceptance="greater",
                                                      mechanism=InputsOutputs("with_replacement", 1, 4, False, 0.25)))
    assert got == {"ticks": 8, "mechanism": "inputs_outputs", "perturbation": "with_replacement", "q_min": 1,
                   "q_max": 4, "exclude_outputs": False, "p_outputs": 0.25, "acceptance": "greater", "retest": True}


# ----------------------------------------------------------------------------- .argos
def _floats(s):
    return [float(v) for v in s.split(",")]


def _check_experiment(xml, arena, *, trials, ticks, pose, noise, positioning):
    root = ET.fromstring(xml)
    assert root.tag == "argos-configuration"
    exp = root.find("framework/experiment")
    assert float(exp.get("length")) == trials * ticks / 10
    assert int(float(exp.get("length")) * 10) == trials * ticks  # what ARGoS computes
    assert exp.get("ticks_per_second") == "10"
    lua = root.find("controllers/lua_controller")
    assert lua.get("id") == "bn" and lua.find("params").get("script") == export.CONTROLLER_FILE
    assert lua.find("actuators/differential_steering").get("implementation") == "default"
    prox = lua.find("sensors/footbot_proximity")
    assert prox.attrib == {"implementation": "default", "show_rays": "false", "noise_level": prox.get("noise_level")}
    assert float(prox.get("noise_level")) == noise
    assert (lua.find("sensors/positioning") is not None) == positioning
    assert root.find("physics_engines/dynamics2d").get("id") == "dyn2d"
    assert root.find("media") is not None
    ar = root.find("arena")
    size, centre = _floats(ar.get("size")), _floats(ar.get("center"))
    lo_a = np.array(centre[:2]) - np.array(size[:2]) / 2
    hi_a = np.array(centre[:2]) + np.array(size[:2]) / 2
    boxes = ar.findall("box")
    lo, hi = np.asarray(arena.box_lo), np.asarray(arena.box_hi)
    assert len(boxes) == lo.shape[0]
    for i, b in enumerate(boxes):  # in the arena's order, reproducing its float32 corners
        assert b.get("movable") == "false" and b.find("body").get("orientation") == "0,0,0"
        sx, sy, sz = _floats(b.get("size"))
        cx, cy, cz = _floats(b.find("body").get("position"))
        np.testing.assert_array_equal(np.float32([cx - sx / 2, cy - sy / 2]), lo[i])
        np.testing.assert_array_equal(np.float32([cx + sx / 2, cy + sy / 2]), hi[i])
        assert sz == export.OBSTACLE_HEIGHT and cz == 0
        assert np.all(lo[i] >= lo_a - 1e-9) and np.all(hi[i] <= hi_a + 1e-9)
    cyl = ar.findall("cylinder")
    assert len(cyl) == arena.num_circles
    for i, c in enumerate(cyl):
        cx, cy, _ = _floats(c.find("body").get("position"))
        np.testing.assert_array_equal(np.float32([cx, cy]), np.asarray(arena.circle_centre)[i])
        assert np.float32(float(c.get("radius"))) == np.asarray(arena.circle_radius)[i]
        assert c.get("movable") == "false" and float(c.get("height")) == export.OBSTACLE_HEIGHT
    (fb,) = ar.findall("foot-bot")
    x, y, z = _floats(fb.find("body").get("position"))
    deg, oy, ox = _floats(fb.find("body").get("orientation"))
    assert (x, y, z) == (pose[0], pose[1], 0) and (oy, ox) == (0, 0)
    assert abs(deg - math.degrees(pose[2])) < 1e-12
    assert fb.find("controller").get("config") == "bn"
    return root


def test_paper_arena_experiment():
    xml = export.argos_experiment(ARENA, trials=120, ticks=1200, noise=0.01, positioning=True)
    root = _check_experiment(xml, ARENA, trials=120, ticks=1200, pose=robot.START_POSE, noise=0.01, positioning=True)
    assert root.find("framework/experiment").get("length") == "14400"
    ar = root.find("arena")
    sizes = [b.get("size") for b in ar.findall("box")]
    pos = [b.find("body").get("position") for b in ar.findall("box")]
    assert sizes == ["0.1,3,0.2", "0.1,3,0.2", "3,0.1,0.2", "3,0.1,0.2", "1,1,0.2"]  # the released file's
    assert pos == ["1.5,0,0", "-1.5,0,0", "0,1.5,0", "0,-1.5,0", "0,0,0"]
    fb = ar.find("foot-bot/body")
    assert fb.get("position") == "-1.25,0,0" and fb.get("orientation") == "-90,0,0"
    assert ar.get("size") == "3.1,3.1,1" and ar.get("center") == "0,0,0.5"
    assert root.find("visualization") is None and "<visualization>" in xml  # only as a comment
    released = export.argos_experiment(ARENA, trials=1200, ticks=1200, arena_size=(3, 3, 1))
    r2 = ET.fromstring(released)
    assert r2.find("arena").get("size") == "3,3,1" and r2.find("framework/experiment").get("length") == "144000"
    assert r2.find("controllers/lua_controller/sensors/positioning") is None


def test_custom_arena_experiment():
    arena = make_arena(boxes=[(0.0, 0.0, 4.0, 0.05), (1.1, 0.7, 0.3, 0.45)], circles=[(0.3, -0.7, 0.12), (-1.0, 1.0, 0.2)])
    pose = (-0.4, 0.6, 2.0)
    xml = export.argos_experiment(arena, trials=3, ticks=7, pose=pose, noise=0.0, visualization=True, random_seed=42)
    root = _check_experiment(xml, arena, trials=3, ticks=7, pose=pose, noise=0.0, positioning=False)
    assert root.find("framework/experiment").get("length") == "2.1"
    assert root.find("framework/experiment").get("random_seed") == "42"
    assert root.find("visualization/qt-opengl") is not None


def test_an_open_arena_holds_the_robots_reach():
    """Without walls the `<arena>` box holds every pose +- (R + reach); walls hold the robot in."""
    from bnjax.arena import make_arena

    root = ET.fromstring(export.argos_experiment(make_arena(circles=[(0.0, 0.0, 0.1)]), trials=2, ticks=10,
                                                 pose=(0.5, 0.5, 0.0), reach=1.0))
    ar = root.find("arena")
    assert ar.get("size") == "2.18,2.18,1" and ar.get("center") == "0.5,0.5,0.5"  # [-0.59, 1.59] each way
    cell = {"arena.layout": "none", "protocol.trials": 4, "protocol.ticks": 300}
    assert export.open_reach(cell, 0.05) == pytest.approx(6.0)
    assert export.open_reach({**cell, "arena.layout": "walls"}, 0.05) == 0.0
    with pytest.raises(ValueError, match=r"reach = -1.0: must be a finite distance >= 0"):
        export.argos_experiment(make_arena(circles=[(0.0, 0.0, 0.1)]), trials=2, ticks=10, pose=(0.5, 0.5, 0.0),
                                reach=-1.0)


def test_experiment_errors():
    good = paper_arena()
    lo, hi = np.asarray(good.box_lo).copy(), np.asarray(good.box_hi).copy()
    hi[2, 1] = lo[2, 1]
    flat = Arena(jnp.asarray(lo), jnp.asarray(hi), good.circle_centre, good.circle_radius)
    with pytest.raises(ValueError, match=r"box 2: size \(3, 0\) m"):
        export.argos_experiment(flat, trials=1, ticks=10)
    zero_circle = Arena(good.box_lo, good.box_hi, jnp.zeros((1, 2)), jnp.zeros((1,)))
    with pytest.raises(ValueError, match="circle 0: .*positive radius"):
        export.argos_experiment(zero_circle, trials=1, ticks=10)
    with pytest.raises(ValueError, match="overlaps box 4"):
        export.argos_experiment(good, trials=1, ticks=10, pose=(0.55, 0.0, 0.0))
    batch = jax.tree.map(lambda a: jnp.stack([a, a]), good)
    with pytest.raises(ValueError, match="single arena"):
        export.argos_experiment(batch, trials=1, ticks=10)
    with pytest.raises(ValueError, match="trials = 0"):
        export.argos_experiment(good, trials=0, ticks=10)


# ----------------------------------------------------------------------------- README, files, compare
def test_write_export_and_readme(tmp_path):
    net = bn.random_network(jax.random.key(3), 100, 0.21)
    paths = export.write_export(tmp_path, network=net, arena=ARENA, coupling=np.arange(24), trials=2, mode="adapt",
                                seed=5, source="runs/quick", **PAPER)
    text = paths["readme"].read_text()
    assert "argos3 -c experiment.argos" in text and "runs/quick" in text
    root = ET.fromstring(paths["experiment"].read_text())
    assert (tmp_path / root.find("controllers/lua_controller/params").get("script")).is_file()
    assert root.find("controllers/lua_controller/sensors/positioning") is not None  # poses are logged
    src = paths["controller"].read_text()
    assert f'log_path = "{export.LOG_FILE}"' in src and "log_poses = true" in src and 'mode = "adapt"' in src


@pytest.mark.parametrize("overlap, refused", [(0.0, False), (0.0005, False), (0.0015, True)])
def test_a_start_pose_in_contact_is_exported_one_inside_is_not(overlap, refused):
    """A robot pushed against the central box sits a fraction of a millimetre inside it
    (a trial often starts so): exported. More than 1 mm inside: refused, naming the box."""
    x = 0.5 + FOOTBOT.radius - overlap  # the central box spans [-0.5, 0.5] in x
    for pose, shape in (((x, 0.0, 0.0), "box 4"), ((0.9 - 0.15 - FOOTBOT.radius + overlap, 0.9, 0.0), "circle 0")):
        arena = ARENA if shape == "box 4" else with_circles(ARENA, [(0.9, 0.9)], 0.15)
        if refused:
            with pytest.raises(ValueError, match=f"overlaps {shape} .* by more than 1 mm"):
                export.argos_experiment(arena, trials=1, ticks=10, pose=pose)
        else:
            assert "<foot-bot" in export.argos_experiment(arena, trials=1, ticks=10, pose=pose)


def test_a_refused_export_writes_nothing(tmp_path):
    """A start pose inside the central box is refused, naming the box, and leaves no
    directory behind (the files are made before anything is written)."""
    net = bn.random_network(jax.random.key(3), 100, 0.21)
    with pytest.raises(ValueError, match="overlaps box 4"):
        export.write_export(tmp_path / "row0", network=net, arena=ARENA, coupling=np.arange(24), trials=2,
                            pose=(0.3, 0.0, 0.0), **PAPER)
    assert not (tmp_path / "row0").exists()


def test_compare_reports_the_first_divergence(fixed_100, tmp_path):
    cases, rec, _ = fixed_100
    r = jax.tree.map(lambda a: np.array(a[1]), rec)
    src = export.lua_controller(cases[1][0], cases[1][1], dual=cases[1][2], saturation=cases[1][3],
                                log_path=str(tmp_path / "l.csv"), log_poses=True)
    lua = LuaRobot(src, positioning="quaternion")
    lua.init()
    lua.run(r.readings[:300], poses=np.concatenate([r.pos, r.heading[:, None]], 1)[:300])
    lua.g.destroy()
    log = export.read_log(tmp_path / "l.csv")
    assert export.compare(log, r).ok
    bad = jax.tree.map(np.copy, r)
    bad.bits[57, 4] ^= 1
    bad.wheels[120, 1] ^= 1
    bad.pos[57] += (0.003, 0.004)
    rep = export.compare(log, bad)
    assert (rep.first_divergent_tick, rep.first_divergent_step) == (57, 58)
    assert rep.sensor_bits_differ == (4,) and rep.wheels_differ == () and rep.fitness_diff == pytest.approx(0, abs=1e-6)
    assert rep.pose_diff[0] == pytest.approx(0.005, rel=1e-3)
    assert rep.bits_mismatch.sum() == 1 and rep.wheels_mismatch[120, 1] and "tick 57" in rep.summary()
    # a record that starts earlier: the log's step 1 is its tick 10
    shifted = robot.Tick(*(np.concatenate([a[:10], a]) for a in r))
    rep = export.compare(log, shifted, first_tick=10)
    assert rep.ok and rep.ticks_compared == 300
    with pytest.raises(ValueError, match="nothing to compare"):
        export.compare(log, r, first_tick=len(r.bits))


def test_pick_rows_takes_rows_ranges_and_cells():
    """Rows, inclusive ranges among them, and a cell's best, median or every replica
    (two cells of three replicas each, rows interleaved; best performance by row)."""
    hist = {"n": np.full(6, 100), "bias": np.array([0.5, 0.79, 0.5, 0.79, 0.5, 0.79]),
            "encoding": np.array(["direct"] * 6), "epochs_done": np.int64(1),
            "best_fitness": np.array([[0.3], [0.9], [0.1], [0.2], [0.2], [0.5]])}
    assert export.pick_rows(hist, "3") == [3]
    assert export.pick_rows(hist, "0-2,5") == [0, 1, 2, 5]
    assert export.pick_rows(hist, " 4 - 4 ") == [4]
    assert export.pick_rows(hist, "cell:100,0.5,direct") == [0, 2, 4]
    assert export.pick_rows(hist, "best:100,0.5,direct") == [0]
    assert export.pick_rows(hist, "median:100,0.79,direct") == [5]
    for spec, message in [("2-1", r"--replica '2-1': a range A-B needs A <= B"),
                          ("0-6", r"--replica 6: the run has rows 0..5"),
                          ("-1", r"give row numbers or ranges \(0..5, e.g. 0-9,20\) or best:/median:/cell:N,BIAS,ENC"),
                          ("1,x", r"--replica '1,x': give row numbers"),
                          ("cell:100,0.5", r"write cell:N,BIAS,ENCODING \(e.g. cell:100,0.79,direct\)"),
                          ("cell:100,0.6,direct", r"no such cell in the run")]:
        with pytest.raises(ValueError, match=message):
            export.pick_rows(hist, spec)


@pytest.mark.parametrize("k", [1, 2, 5])
def test_fixed_mode_matches_bnjax_for_any_k(k, tmp_path):
    """A network of k = 1, 2 or 5 inputs per node (the lookup written as a loop; k = 3
    keeps its unrolled one): the controller's commands, node values and log equal
    bnjax's rollout, tick for tick, as for k = 3."""
    net = bn.random_network(jax.random.key(60 + k), 60, 0.5, k=k)
    case = (net, np.random.default_rng(k).choice(58, 24, replace=False), k == 2, 0.9)
    rec, nodes = _batch([case], TICKS, seed=13)
    rec1 = jax.tree.map(lambda x: x[0], rec)
    assert len(np.unique(rec1.wheels, axis=0)) > 1  # the robot moves in more than one way
    src = export.lua_controller(net, case[1], dual=case[2], saturation=case[3])
    assert f"k = {k}," in src and ("I1[i]" not in src)
    _check_fixed(case, rec1, nodes[0], tmp_path, "quaternion")


def test_the_k3_controller_keeps_its_unrolled_lookup():
    src = export.lua_controller(bn.random_network(jax.random.key(0), 30, 0.5), np.arange(24))
    assert "y[i] = TT[TB[i] + x[I1[i]] + 2 * x[I2[i]] + 4 * x[I3[i]]]" in src and "IN[i]" not in src


# ----------------------------------------------------------------------------- reading a controller and its log back
STORED = {"best": "best/row372", "median": "median/row300", "best_noise0": "best_noise0/row372",
          "best_adapt": "best_adapt/row372"}
RESULTS = Path(__file__).resolve().parents[1] / "results" / "export"


@pytest.mark.parametrize("name", sorted(STORED))
def test_stored_controllers_are_what_the_code_writes_from_their_own_settings(name):
    """`controller_settings` reads a stored export's data block, and `lua_controller` given
    those settings and the export's robot.npz writes the stored file byte for byte: every
    field is read back, and the template (a math.random controller's included) is as it was."""
    d = RESULTS / STORED[name]
    src = (d / export.CONTROLLER_FILE).read_text()
    st = export.controller_settings(src)
    p = export.load_robot(d / export.ROBOT_FILE)
    np.testing.assert_array_equal(st["coupling"], np.asarray(p.coupling))
    np.testing.assert_array_equal(st["outputs"], np.asarray(p.network.outputs))
    assert st["n"] == 100 and st["k"] == 3 and st["random"] == "math" and st["seed"] is None
    keys = ("perturbation", "q_min", "q_max", "exclude_outputs", "acceptance", "retest", "best_fitness", "saturation",
            "threshold", "log_path", "log_poses", "seed", "check_angles", "random")
    again = export.lua_controller(p.network, st["coupling"], st["nodes0"], dual=st["dual"], mode=st["mode"],
                                  ticks=st["trial_ticks"], best_coupling=st["best_coupling"],
                                  wheel_speed=st["speed"] / 100, **{k: st[k] for k in keys})
    assert again == src


def test_load_robot_names_a_missing_file_as_missing_not_damaged(tmp_path):
    with pytest.raises(ValueError, match=r"none.npz does not exist or is not a file \(a robot that save_robot wrote"):
        export.load_robot(tmp_path / "none.npz")
    with pytest.raises(ValueError, match=r"does not exist or is not a file"):
        export.load_robot(tmp_path)
    (tmp_path / "x.npz").write_text("no")
    with pytest.raises(ValueError, match=r"x.npz is damaged \(not an .npz archive\); export the row again"):
        export.load_robot(tmp_path / "x.npz")


def test_controller_settings_reads_every_kind_of_value():
    net = bn.random_network(jax.random.key(3), 30, 0.5, k=2)
    c = np.random.default_rng(0).integers(0, 30, 24)
    src = export.lua_controller(net, c, np.arange(30) % 2, dual=True, mode="adapt", ticks=7, best_fitness=-math.inf,
                                best_coupling=np.arange(24), log_path='logs/"odd" -- näme.csv', random="argos",
                                acceptance="greater_equal", q_min=0, q_max=3, exclude_outputs=False, saturation=0.9)
    st = export.controller_settings(src)
    assert st["k"] == 2 and st["dual"] is True and st["mode"] == "adapt" and st["trial_ticks"] == 7
    assert st["best_fitness"] == -math.inf and st["log_path"] == 'logs/"odd" -- näme.csv' and st["random"] == "argos"
    assert (st["acceptance"], st["q_min"], st["q_max"], st["exclude_outputs"]) == ("greater_equal", 0, 3, False)
    assert st["saturation"] == 0.9 and st["seed"] is None
    np.testing.assert_array_equal(st["coupling"], c)
    np.testing.assert_array_equal(st["best_coupling"], np.arange(24))
    np.testing.assert_array_equal(st["nodes0"], np.arange(30) % 2)
    with pytest.raises(ValueError, match=r"not a bnjax controller \(no 'BNJAX = \{' data block\)"):
        export.controller_settings("print('hello')")


def _adapt_log(tmp_path, settings, seed, *, trials=12, n=40, c0=None):
    """A mode adapt controller run in Lua on uniform random readings for `trials` trials,
    its draws from an injected stream: (its settings read back, its log)."""
    net = bn.random_network(jax.random.key(seed), n, 0.5)
    c0 = np.random.default_rng(seed).choice(n - 2, 24, replace=False) if c0 is None else c0
    path = tmp_path / f"log{seed}.csv"
    src = export.lua_controller(net, c0, mode="adapt", log_path=str(path), **settings)
    lua = LuaRobot(src, rand=Stream(seed))
    lua.init()
    lua.run(np.random.default_rng(seed).uniform(0, 0.3, (trials * settings["ticks"], 24)))
    lua.g.destroy()
    return export.controller_settings(src), export.read_log(path)


@pytest.fixture(scope="module")
def adapt_logs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("adapt_logs")
    return {"paper": _adapt_log(tmp, dict(PAPER, ticks=20), 1),
            "authors": _adapt_log(tmp, dict(AUTHORS, ticks=20, best_fitness=-math.inf), 2)}


def test_check_decisions_passes_the_controller_s_own_log(adapt_logs):
    for name, (st, log) in adapt_logs.items():
        got = export.check_decisions(log, st)
        events = log["event"].tolist()
        assert got.ok and got.trials_checked == 12 and got.accepted == events.count("accept"), (name, got)
        assert 0 < got.accepted < 12, (name, events)  # both branches are exercised
        assert got.summary() == f"Trial ends: 12 decisions follow the controller's protocol ({got.accepted} accepted)."


def _tampered(log, **cols):
    out = {k: np.array(v, copy=True) for k, v in log.items()}
    for k, fn in cols.items():
        fn(out[k])
    return out


def _first(log, kind, after=0):
    return next(j for j, e in enumerate(log["event"].tolist()) if e == kind and j >= after)


def test_check_decisions_names_the_first_trial_that_breaks_the_protocol(adapt_logs):
    st, log = adapt_logs["paper"]  # distinct_uncoupled, q 1..6, exclude_outputs, strict, no retest
    j = _first(log, "reject", after=1)

    def at(j, fn):
        return lambda a: fn(a, j)

    cases = [
        (dict(trial_fitness=at(j, lambda a, j: a.__setitem__(j, np.nextafter(a[j], 1)))),
         r"its logged fitness .* is not the mean of its 20 steps' f"),
        (dict(event=at(j, lambda a, j: a.__setitem__(j, "accept"))), r"logged 'accept', but its fitness .* <= the best"),
        (dict(best_fitness=at(j, lambda a, j: a.__setitem__(j, a[j] + 1))), r"logged best fitness .*, expected "),
        (dict(q=at(j, lambda a, j: a.__setitem__(j, 7))), r"q = 7, outside q_min..q_max = 1..6"),
    ]
    for cols, message in cases:
        got = export.check_decisions(_tampered(log, **cols), st)
        assert not got.ok and got.first_bad_trial == j and got.trials_checked == j, (cols, got)
        assert re.search(message, got.reason), got.reason
    # the candidate after trial j: the best coupling with q sensors moved to uncoupled, allowed nodes
    new = log["coupling"][j]
    best = _best_before(log, st, j)
    moved = np.flatnonzero(new != best)
    unmoved = np.flatnonzero(new == best)
    assert len(moved) == log["q"][j]
    free = [v for v in range(st["n"] - 2) if v not in new]
    cases = [
        (lambda a: a[j].__setitem__(unmoved[0], free[0]), rf"q = {log['q'][j]}, but {len(moved) + 1} sensors differ"),
        (lambda a: a[j].__setitem__(moved[0], new[unmoved[0]]), r"a moved sensor feeds a node another sensor feeds"),
        (lambda a: a[j].__setitem__(moved[0], st["n"] - 1), r"not all allowed \(exclude_outputs"),
        (lambda a: a[j].__setitem__(moved[0], st["n"]), r"holds nodes outside 0..39"),
    ]
    for fn, message in cases:
        got = export.check_decisions(_tampered(log, coupling=fn), st)
        assert not got.ok and got.first_bad_trial == j, got
        assert re.search(message, got.reason), got.reason
    # the same log checked under another protocol breaks it where that protocol differs
    assert log["event"][0] == "accept"  # from best_fitness = -inf
    got = export.check_decisions(log, dict(st, best_fitness=log["trial_fitness"][0]))
    assert got.first_bad_trial == 0 and "logged 'accept', but its fitness" in got.reason, got
    assert "<= the best so far" in got.reason and "(acceptance 'greater')" in got.reason
    ge = export.check_decisions(log, dict(st, acceptance="greater_equal", best_fitness=log["trial_fitness"][0]))
    ties = [i for i in range(1, 12) if log["trial_fitness"][i] == log["best_fitness"][i - 1]]  # greater_equal accepts
    assert ge.first_bad_trial == (ties[0] if ties else None), ge


def _best_before(log, st, j):
    """The best coupling after trial j's decision, rebuilt from the log (the candidate of
    the last accepted trial up to j)."""
    cand, best = np.asarray(st["coupling"]), np.asarray(st["best_coupling"])
    for i in range(j + 1):
        if log["event"][i] == "accept":
            best = cand
        cand = log["coupling"][i]
    return best


def test_check_decisions_with_retest_and_replacement(adapt_logs):
    st, log = adapt_logs["authors"]  # with_replacement, q 1..6, all nodes, strict, retest
    j = _first(log, "accept", after=1)
    assert log["q"][j] == 0 and np.array_equal(log["coupling"][j], log["coupling"][j - 1])
    got = export.check_decisions(_tampered(log, coupling=lambda a: a[j].__setitem__(0, (a[j][0] + 1) % 40)), st)
    assert got.first_bad_trial == j and "an accept with retest goes on with the same coupling and q = 0" in got.reason
    got = export.check_decisions(_tampered(log, q=lambda a: a.__setitem__(j, 2)), st)
    assert got.first_bad_trial == j and "logged q = 2" in got.reason
    r = _first(log, "reject", after=1)
    best = _best_before(log, st, r)
    moved = np.flatnonzero(log["coupling"][r] != best)
    assert len(moved) <= log["q"][r]
    more = [i for i in range(24) if i not in moved][: log["q"][r] + 1 - len(moved)]

    def move_more(a):
        for i in more:
            a[r][i] = (best[i] + 1) % 40

    got = export.check_decisions(_tampered(log, coupling=move_more), st)
    assert got.first_bad_trial == r and f"q = {log['q'][r]}, but {log['q'][r] + 1} sensors differ" in got.reason


def test_log_couplings_follow_the_log_and_refuse_a_log_of_another_export(adapt_logs):
    st, log = adapt_logs["paper"]
    c = export.log_couplings(log, st["coupling"], 12 * 20 + 1, n=40, trial_ticks=20)
    np.testing.assert_array_equal(c, np.concatenate([st["coupling"][None], log["coupling"]]))
    assert export.log_couplings(log, st["coupling"], 45, n=40, trial_ticks=20).shape == (3, 24)
    with pytest.raises(ValueError, match=r"^L: trials of 20 steps; this export's are 30"):
        export.log_couplings(log, st["coupling"], 45, n=40, trial_ticks=30, where="L")
    bad = _tampered(log, event_step=lambda a: a.__setitem__(2, 61))
    with pytest.raises(ValueError, match=r"trial end 2 is logged as trial 2 at step 61; a controller of 20-step "
                                         r"trials ends trial 2 at step 60"):
        export.log_couplings(bad, st["coupling"], 45, n=40, trial_ticks=20)
    with pytest.raises(ValueError, match=r"12 trial ends, too few to replay 300 ticks"):
        export.log_couplings(log, st["coupling"], 300, n=40, trial_ticks=20)
    bad = _tampered(log, coupling=lambda a: a[1].__setitem__(5, 40))
    with pytest.raises(ValueError, match=r"trial 1's end logs coupling\[5\] = 40, not a node of 0..39"):
        export.log_couplings(bad, st["coupling"], 241, n=40, trial_ticks=20)


class ArgosRNG:
    """A stand-in for ARGoS's robot.random.uniform_int(lo, hi): an integer in [lo, hi],
    where hi itself stands for the largest 32-bit draw (probability 2^-32 in ARGoS), given
    here at every `edge`-th call without using up a draw."""

    def __init__(self, seed, edge=4):
        self.rng, self.edge, self.calls, self.edges = random.Random(seed), edge, 0, 0

    def __call__(self, lo, hi):
        self.calls += 1
        if self.calls % self.edge == 0:
            self.edges += 1
            return float(hi)  # ARGoS pushes a Lua number (a float in 5.3)
        return float(self.rng.randint(int(lo), int(hi) - 1))


def test_argos_random_source_draws_from_robot_random(tmp_path):
    """random = "argos": every draw is robot.random.uniform_int(lo, hi + 1), the rare hi + 1
    drawn again, so the controller chooses what the protocol model chooses from the same
    stream; without robot.random init() names it; a seed is refused; a math.random
    controller's text has none of it."""
    settings = dict(PAPER, ticks=20)
    n = 40
    net = bn.random_network(jax.random.key(5), n, 0.5)
    c0 = np.random.default_rng(5).choice(n - 2, 24, replace=False)
    src = export.lua_controller(net, c0, mode="adapt", random="argos", **settings)
    assert 'random = "argos",' in src and "robot.random.uniform_int(lo, hi + 1)" in src
    plain = export.lua_controller(net, c0, mode="adapt", **settings)
    assert "random =" not in plain and "robot.random" not in plain and "argos_random" not in plain
    readings = np.random.default_rng(5).uniform(0, 0.3, (8 * 20, 24))

    def life(seed):
        rng, path = ArgosRNG(seed), tmp_path / f"argos{seed}.csv"
        lua = LuaRobot(src.replace("  log_path = nil,", f"  log_path = {export._lua_str(str(path))},"))
        # a Lua function, as ARGoS's C function is (a Python callable is userdata in Lua)
        lua.L.eval("function(f) robot.random = {uniform_int = function(a, b) return f(a, b) end} end")(rng)
        lua.init()
        lua.run(readings)
        lua.g.destroy()
        return rng, export.read_log(path)

    rng, log = life(9)
    assert rng.edges > 0  # some draws gave hi + 1 and were drawn again
    draws = random.Random(9)
    model = ProtocolModel(c0, dict(settings, best_fitness=-math.inf), n, [n - 1, n - 2],
                          lambda lo, hi: draws.randint(lo, hi))
    for j in range(8):  # the model decides on the controller's own trial fitness
        kind, q = model.decide(float(log["trial_fitness"][j]))
        assert (log["event"][j], log["q"][j]) == (kind, q)
        np.testing.assert_array_equal(log["coupling"][j], model.candidate)
    assert set(log["event"].tolist()) == {"accept", "reject"}
    _, other = life(10)
    assert not np.array_equal(other["coupling"], log["coupling"])  # another seed, other choices
    with pytest.raises(LUA.LuaError, match=r"random = argos: robot.random.uniform_int is missing"):
        LuaRobot(src).init()
    with pytest.raises(ValueError, match=r"seed = 3 seeds math.random; with random = 'argos'"):
        export.lua_controller(net, c0, mode="adapt", random="argos", seed=3, **settings)
    with pytest.raises(ValueError, match=r"random = 'clock'; allowed: \['math', 'argos'\]"):
        export.lua_controller(net, c0, mode="adapt", random="clock", **settings)


def _named_at(log, st, j, message, **cols):
    """`check_decisions` on the log with `cols` replaced names trial j, with `message`."""
    got = export.check_decisions(dict(log, **cols), st)
    assert got.first_bad_trial == j and message in got.reason, got


def _one_sensor_moved(log, j, n):
    """The log's couplings with sensor 0 of trial end j moved to the next node."""
    moved = np.array(log["coupling"], copy=True)
    moved[j, 0] = (moved[j, 0] + 1) % n
    return moved


# ----------------------------------------------------------------------------- mechanism functions
class FlipModel(DecisionModel):
    """Mechanism functions in plain Python (mechanisms.Functions' rule, the draws in the
    order bnjax.export documents): the candidate's 0/1 tables [n, 2^k]."""

    def move(self, t):
        q = self.rand(self.p.q_min, self.p.q_max)
        n, w = t.shape
        for _ in range(q):
            node = self.rand(1, n) - 1
            t[node, self.rand(1, w) - 1] ^= 1
        return q


FUNCTIONS_CASES = {  # k, settings
    "k3": (3, dict(ticks=100, mechanism="functions", q_min=1, q_max=6, acceptance="greater", retest=False,
                   best_fitness=-math.inf)),
    "k2_retest": (2, dict(ticks=100, mechanism="functions", q_min=2, q_max=30, acceptance="greater",
                             retest=True, best_fitness=0.0)),
}


@pytest.mark.parametrize("name", sorted(FUNCTIONS_CASES))
def test_functions_mode_matches_a_flip_model(name, tmp_path):
    """Mechanism functions: ten trials, each rolled out by bnjax with the tables the model
    chose; the controller, drawing from the same stream, flips the same entries (its
    tables equal the model's after every trial end, and its log holds them), keeps its
    coupling, and sends bnjax's commands tick for tick; `check_decisions` passes its log
    and names a table or coupling that breaks the rule."""
    from bnjax.network import pack_tables

    k, settings = FUNCTIONS_CASES[name]
    trials, n, T = 10, 100, settings["ticks"]
    net = bn.random_network(jax.random.key(9), n, 0.79, k=k)
    c0 = np.random.default_rng(1).choice(n - 2, 24, replace=False)
    t0 = net.truth_tables().astype(np.uint8)
    log_path = tmp_path / "functions.csv"
    src = export.lua_controller(net, c0, mode="adapt", log_path=str(log_path), **settings)
    assert 'mechanism = "functions",' in src and "flip_tables" in src
    assert "flip_tables" not in export.lua_controller(net, c0, mode="adapt", **dict(PAPER, ticks=T))
    draws = Stream(77)
    model = FlipModel(t0, settings, Stream(77))
    lua = LuaRobot(src, rand=draws)
    lua.init()
    state = robot.init_state(jax.random.key(4), n)
    records, events = [], []
    for _ in range(trials):
        tables = jnp.asarray(pack_tables(model.candidate.astype(bool)).astype(np.asarray(net.tables).dtype))
        params = robot.make_params(dataclasses.replace(net, tables=tables), ARENA, c0, noise=0.01)
        state, _, rec = robot.rollout(params, state, T, record=True)
        rec = jax.tree.map(np.asarray, rec)
        records.append(rec)
        lua.run(rec.readings)
        f = _trial_fitness(rec.readings, rec.wheels, 1.0)
        kind, q = model.decide(f)
        events.append((kind, q, model.candidate.copy()))
        got = lua.g.bnjax_state.tables
        np.testing.assert_array_equal(np.array([got[i] for i in range(1, n * 2**k + 1)]).reshape(n, 2**k),
                                      model.candidate)
        np.testing.assert_array_equal(lua.coupling(), c0)
    lua.g.destroy()
    assert draws.calls == model.rand.calls > 0
    wheels = np.concatenate([r.wheels for r in records])
    np.testing.assert_array_equal(_command_bits(lua.velocities())[:-1], wheels[1:])
    log = export.read_log(log_path)
    assert log["event"].tolist() == [e[0] for e in events] and {"accept", "reject"} <= set(log["event"].tolist())
    np.testing.assert_array_equal(log["q"], [e[1] for e in events])
    np.testing.assert_array_equal(log["tables"], np.stack([e[2].ravel() for e in events]))
    assert export.compare(log, records).ok
    st = dict(export.controller_settings(src), tables=t0)
    dec = export.check_decisions(log, st)
    assert dec.ok and dec.trials_checked == trials, dec
    np.testing.assert_array_equal(export.log_tables(log, t0, trials * T + 1, trial_ticks=T),
                                  np.concatenate([t0[None], log["tables"].reshape(trials, n, 2**k)]))
    # broken trial ends: named
    j = next(i for i, e in enumerate(events) if e[0] == "reject" and e[1] > 0)
    one_more = np.array(log["tables"], copy=True)
    one_more[j, np.flatnonzero(events[j][2].ravel() == _best_of(events, t0, j).ravel())[0]] ^= 1
    _named_at(log, st, j, f"q = {events[j][1]} flips, but", tables=one_more)
    _named_at(log, st, j, "mechanism 'functions' keeps the coupling", coupling=_one_sensor_moved(log, j, n))
    if settings["retest"]:
        a = next(i for i, e in enumerate(events) if e[0] == "accept")
        changed = np.array(log["tables"], copy=True)
        changed[a, 0] ^= 1
        _named_at(log, st, a, "an accept with retest goes on with the same tables", tables=changed)


def _best_of(events, t0, j):
    """The best tables after trial j's decision: the candidate of the last accept up to j."""
    cand, best = t0, t0
    for kind, _, new in events[:j + 1]:
        if kind == "accept":
            best = cand
        cand = new
    return best


# ----------------------------------------------------------------------------- mechanism outputs
@pytest.mark.parametrize("exclude_coupled", [True, False])
def test_outputs_mode_matches_a_move_model(exclude_coupled, tmp_path):
    """Mechanism outputs: ten trials rolled out by bnjax with the output nodes a Python
    model of `mechanisms.move_outputs` chose (q ~ U{1, 2}, which moves first, then each to
    the rand(1, m)-th free node); the controller, on the same stream, moves the same
    outputs, keeps its coupling and sends bnjax's commands tick for tick; its log passes
    `check_decisions`, and q that does not match the moves is named."""
    n, T, trials = 100, 100, 10
    settings = dict(ticks=T, mechanism="outputs", exclude_coupled=exclude_coupled, acceptance="greater",
                    retest=False, best_fitness=-math.inf)
    net = bn.random_network(jax.random.key(9), n, 0.79)
    c0 = np.random.default_rng(1).choice(n - 2, 24, replace=False)
    log_path = tmp_path / "outputs.csv"
    src = export.lua_controller(net, c0, mode="adapt", log_path=str(log_path), **settings)
    assert 'mechanism = "outputs",' in src and "move_outputs" in src
    draws, model_draws = Stream(5), Stream(5)
    lua = LuaRobot(src, rand=draws)
    lua.init()
    cand = best = [int(v) for v in np.asarray(net.outputs)]
    best_f = -math.inf
    state = robot.init_state(jax.random.key(4), n)
    records, events = [], []
    for _ in range(trials):
        params = robot.make_params(dataclasses.replace(net, outputs=jnp.asarray(cand, jnp.int32)), ARENA, c0,
                                   noise=0.01)
        state, _, rec = robot.rollout(params, state, T, record=True)
        rec = jax.tree.map(np.asarray, rec)
        records.append(rec)
        lua.run(rec.readings)
        f = _trial_fitness(rec.readings, rec.wheels, 1.0)
        accept = f > best_f
        if accept:
            best, best_f = cand, f
        out = list(best)
        q = model_draws(1, 2)
        first = model_draws(1, 2)
        for j in (first, 3 - first)[:q]:
            free = [v for v in range(n) if v not in out and not (exclude_coupled and v in c0)]
            out[j - 1] = free[model_draws(1, len(free)) - 1]
        cand = out
        events.append(("accept" if accept else "reject", q, list(cand)))
        o = lua.g.bnjax_state.outputs
        assert [o[1] - 1, o[2] - 1] == cand
        np.testing.assert_array_equal(lua.coupling(), c0)
    lua.g.destroy()
    assert draws.calls == model_draws.calls
    np.testing.assert_array_equal(_command_bits(lua.velocities())[:-1], np.concatenate([r.wheels for r in records])[1:])
    log = export.read_log(log_path)
    assert log["event"].tolist() == [e[0] for e in events] and {"accept", "reject"} <= set(log["event"].tolist())
    assert log["outputs"].tolist() == [e[2] for e in events] and log["q"].tolist() == [e[1] for e in events]
    assert export.compare(log, records).ok
    st = dict(export.controller_settings(src), outputs=np.asarray(net.outputs))
    assert st["exclude_coupled"] is exclude_coupled
    assert export.check_decisions(log, st).ok
    j = next(i for i, e in enumerate(events) if e[1] == 1)
    _named_at(log, st, j, "q = 2: one or two outputs move, exactly q of them, and 1 of",
              q=np.where(np.arange(trials) == j, 2, log["q"]))


# ----------------------------------------------------------------------------- mechanism structure
class LinkModel(DecisionModel):
    """Mechanism structure in plain Python (mechanisms.Structure's rule, the draws in the
    order bnjax.export documents): the candidate's input links [n, k]."""

    def move(self, links):
        q = self.rand(self.p.q_min, self.p.q_max)
        n, k = links.shape
        for _ in range(q):
            node = self.rand(1, n) - 1
            slot = self.rand(1, k) - 1
            row = links[node]
            free = [v for v in range(n) if v not in row and (self.p.self_loops or v != node)]
            row[slot] = free[self.rand(1, len(free)) - 1]
        return q


STRUCTURE_CASES = {  # k, network seed, settings (q_max 30 at k = 2: rows take several moves, some undo each other)
    "k3": (3, 9, dict(ticks=100, mechanism="structure", q_min=1, q_max=6, self_loops=False, acceptance="greater",
                   retest=False, best_fitness=-math.inf)),
    "k2_self_loops_retest": (2, 10, dict(ticks=100, mechanism="structure", q_min=2, q_max=30, self_loops=True,
                                     acceptance="greater", retest=True, best_fitness=0.0)),
}


@pytest.mark.parametrize("name", sorted(STRUCTURE_CASES))
def test_structure_mode_matches_a_link_model(name, tmp_path):
    """Mechanism structure: ten trials, each rolled out by bnjax with the links the model
    chose; the controller, drawing from the same stream, moves the same links (its links
    equal the model's after every trial end, and its log holds them), keeps its coupling
    and tables, and sends bnjax's commands tick for tick; `check_decisions` passes its
    log and names links that break the rule."""
    k, seed, settings = STRUCTURE_CASES[name]
    trials, n, T = 10, 100, settings["ticks"]
    net = bn.random_network(jax.random.key(seed), n, 0.79, k=k)
    c0 = np.random.default_rng(1).choice(n - 2, 24, replace=False)
    i0 = np.asarray(net.inputs).astype(np.int64)
    log_path = tmp_path / "structure.csv"
    src = export.lua_controller(net, c0, mode="adapt", log_path=str(log_path), **settings)
    assert 'mechanism = "structure",' in src and "move_links" in src
    assert f"self_loops = {'true' if settings['self_loops'] else 'false'}," in src
    draws = Stream(31)
    model = LinkModel(i0, settings, Stream(31))
    lua = LuaRobot(src, rand=draws)
    lua.init()
    state = robot.init_state(jax.random.key(4), n)
    records, events = [], []
    for _ in range(trials):
        params = robot.make_params(dataclasses.replace(net, inputs=jnp.asarray(model.candidate, jnp.int32)), ARENA,
                                   c0, noise=0.01)
        state, _, rec = robot.rollout(params, state, T, record=True)
        rec = jax.tree.map(np.asarray, rec)
        records.append(rec)
        lua.run(rec.readings)
        kind, q = model.decide(_trial_fitness(rec.readings, rec.wheels, 1.0))
        events.append((kind, q, model.candidate.copy()))
        rows = lua.g.bnjax_state.inputs
        np.testing.assert_array_equal([[rows[i][s] - 1 for s in range(1, k + 1)] for i in range(1, n + 1)],
                                      model.candidate)
        np.testing.assert_array_equal(lua.coupling(), c0)
    lua.g.destroy()
    assert draws.calls == model.rand.calls > 0
    np.testing.assert_array_equal(_command_bits(lua.velocities())[:-1], np.concatenate([r.wheels for r in records])[1:])
    log = export.read_log(log_path)
    assert log["event"].tolist() == [e[0] for e in events] and {"accept", "reject"} <= set(log["event"].tolist())
    np.testing.assert_array_equal(log["q"], [e[1] for e in events])
    np.testing.assert_array_equal(log["inputs"], np.stack([e[2].ravel() for e in events]))
    moved = [int(np.sum(e[2] != i0)) for e in events]
    assert max(moved) > 0, "the case should move links"
    assert export.compare(log, records).ok
    st = dict(export.controller_settings(src), inputs=i0)
    dec = export.check_decisions(log, st)
    assert dec.ok and dec.trials_checked == trials, dec
    np.testing.assert_array_equal(export.log_inputs(log, i0, trials * T + 1, n=n, trial_ticks=T),
                                  np.concatenate([i0[None], log["inputs"].reshape(trials, n, k)]))
    # broken trial ends: named
    j = next(i for i, e in enumerate(events) if e[0] == "reject" and e[1] > 0)
    best = _best_of(events, i0, j)
    e = np.flatnonzero(events[j][2].ravel() != best.ravel())[0]
    node, slot = divmod(int(e), k)
    dup = np.array(log["inputs"], copy=True)
    dup[j, e] = events[j][2][node, (slot + 1) % k]  # another input of the same node
    _named_at(log, st, j, f"node {node}'s moved input link (slot {slot}) takes node", inputs=dup)
    own = np.array(log["inputs"], copy=True)
    own[j, e] = node
    got = export.check_decisions(dict(log, inputs=own), st)
    if node in np.delete(events[j][2][node], slot):
        assert got.first_bad_trial == j and "already one of its inputs" in got.reason, got
    elif settings["self_loops"]:  # allowed: nothing wrong at trial j
        assert got.ok or got.first_bad_trial > j, got
    else:
        assert got.first_bad_trial == j and "takes the node itself (self_loops is false)" in got.reason, got
    many = np.array(log["inputs"], copy=True)
    rows = many[j].reshape(n, k)
    same = np.flatnonzero((events[j][2] == best).all(axis=1))
    for node in same[:events[j][1] + 1]:  # q + 1 more rows change
        rows[node, 0] = next(v for v in range(n) if v not in rows[node] and v != node)
    _named_at(log, st, j, f"q = {events[j][1]} link moves, but", inputs=many)
    _named_at(log, st, j, "mechanism 'structure' keeps the coupling", coupling=_one_sensor_moved(log, j, n))
    if settings["retest"]:
        a = next(i for i, e in enumerate(events) if e[0] == "accept")
        changed = np.array(log["inputs"], copy=True)
        changed[a, 0] = next(v for v in range(n) if v not in changed[a, :k])
        _named_at(log, st, a, "an accept with retest goes on with the same inputs and q = 0; logged q = 0 and 1 "
                  "links changed", inputs=changed)


# ----------------------------------------------------------------------------- mechanism inputs_outputs
class InputsOutputsModel(ProtocolModel):
    """Mechanism inputs_outputs in plain Python (mechanisms.InputsOutputs' rule, the draws
    in the order bnjax.export documents): u = rand(0, 2^23 - 1) < p 2^23 moves outputs
    (`move_outputs`' rule, never onto the best coupling's nodes with exclude_outputs), then
    sensors move as `ProtocolModel` moves them, never onto the new outputs."""

    def __init__(self, coupling, settings, n, outputs, rand):
        super().__init__(coupling, settings, n, outputs, rand)
        self.out = self.best_out = list(outputs)
        self.moves = 0

    def decide(self, f):
        accept = f > self.best_f if self.p.acceptance == "greater" else f >= self.best_f
        improved = f > self.best_f  # retest follows an improvement only (adaptation.decide)
        if accept:
            self.best, self.best_out, self.best_f = list(self.candidate), list(self.out), f
        q = 0
        if not (improved and self.p.retest):
            self.candidate, out = list(self.best), list(self.best_out)
            if self.rand(0, 2**23 - 1) < float(np.float32(self.p.p_outputs)) * 2**23:
                self.moves += 1
                q = self.rand(1, 2)
                first = self.rand(1, 2)
                for j in (first, 3 - first)[:q]:
                    free = [v for v in range(self.n) if v not in out
                            and not (self.p.exclude_outputs and v in self.candidate)]
                    out[j - 1] = free[self.rand(1, len(free)) - 1]
            self.out = out
            self.allowed = [v for v in range(self.n) if not (self.p.exclude_outputs and v in out)]
            q += self.move(self.candidate)
        return ("accept" if accept else "reject"), q


@pytest.mark.parametrize("name", ["paper", "authors"])
def test_inputs_outputs_mode_matches_a_model(name, tmp_path):
    """Mechanism inputs_outputs (the paper's and the authors' sensor rewiring, each with
    moving outputs): twelve trials rolled out by bnjax with the coupling and outputs the
    model chose; the controller, on the same stream, chooses both alike and sends bnjax's
    commands tick for tick; its log passes `check_decisions`, and an output moved onto a
    sensor-fed node, a sensor moved onto a new output, and a q that does not add up are
    named."""
    n, T, trials = 100, 100, 12
    settings = dict(PAPER if name == "paper" else AUTHORS, ticks=T, mechanism="inputs_outputs", p_outputs=0.3)
    net = bn.random_network(jax.random.key(9), n, 0.79)
    c0 = np.random.default_rng(1).choice(n - 2, 24, replace=False)
    o0 = [int(v) for v in np.asarray(net.outputs)]
    log_path = tmp_path / "io.csv"
    src = export.lua_controller(net, c0, mode="adapt", log_path=str(log_path), **settings)
    assert 'mechanism = "inputs_outputs",' in src and "p_outputs = 0.30000001192092896," in src
    draws = Stream(8)
    model = InputsOutputsModel(c0, settings, n, o0, Stream(8))
    lua = LuaRobot(src, rand=draws)
    lua.init()
    state = robot.init_state(jax.random.key(4), n)
    records, events = [], []
    for _ in range(trials):
        params = robot.make_params(dataclasses.replace(net, outputs=jnp.asarray(model.out, jnp.int32)), ARENA,
                                   np.array(model.candidate), noise=0.01)
        state, _, rec = robot.rollout(params, state, T, record=True)
        rec = jax.tree.map(np.asarray, rec)
        records.append(rec)
        lua.run(rec.readings)
        kind, q = model.decide(_trial_fitness(rec.readings, rec.wheels, 1.0))
        events.append((kind, q, list(model.candidate), list(model.out)))
        o = lua.g.bnjax_state.outputs
        assert [o[1] - 1, o[2] - 1] == model.out
        np.testing.assert_array_equal(lua.coupling(), model.candidate)
    lua.g.destroy()
    assert draws.calls == model.rand.calls and 0 < model.moves < trials
    np.testing.assert_array_equal(_command_bits(lua.velocities())[:-1], np.concatenate([r.wheels for r in records])[1:])
    log = export.read_log(log_path)
    assert log["event"].tolist() == [e[0] for e in events] and {"accept", "reject"} <= set(log["event"].tolist())
    assert log["q"].tolist() == [e[1] for e in events] and log["outputs"].tolist() == [e[3] for e in events]
    assert log["coupling"].tolist() == [e[2] for e in events]
    assert export.compare(log, records).ok
    st = dict(export.controller_settings(src), outputs=np.array(o0))
    dec = export.check_decisions(log, st)
    assert dec.ok and dec.trials_checked == trials, dec
    # a trial end that moved outputs, and its best coupling and pair
    j = next(i for i, e in enumerate(events) if e[3] != (events[i - 1][3] if i else o0) and e[0] == "reject")
    cand, best, best_out, out = list(c0), list(c0), o0, o0
    for kind, _, c, o in events[:j + 1]:
        if kind == "accept":
            best, best_out = cand, out
        cand, out = c, o
    moved_out = [i for i in (0, 1) if out[i] != best_out[i]]
    onto = dict(log, outputs=np.array(log["outputs"], copy=True))
    onto["outputs"][j, moved_out[0]] = best[0]  # a node the best coupling feeds
    got = export.check_decisions(onto, st)
    if settings["exclude_outputs"]:
        assert got.first_bad_trial == j and "an output moved onto a node the best coupling feeds" in got.reason, got
    wrong_q = dict(log, q=np.where(np.arange(trials) == j, log["q"] + 3, log["q"]))
    got = export.check_decisions(wrong_q, st)
    assert got.first_bad_trial == j and f"q = {events[j][1] + 3} with {len(moved_out)} output moves:" in got.reason
    if settings["exclude_outputs"]:
        sensor = next(i for i in range(24) if events[j][2][i] != best[i])
        bad_c = np.array(log["coupling"], copy=True)
        bad_c[j, sensor] = out[0]
        _named_at(log, st, j, "not all allowed (exclude_outputs", coupling=bad_c)


# ----------------------------------------------------------------------------- annealed acceptance
class AnnealModel(ProtocolModel):
    """bnjax.acceptance's annealing in plain Python, drawing as bnjax.export documents: a
    worse trial at T > 0 draws u = rand(0, 2^23 - 1) and is accepted if u < exp(d / T) 2^23,
    T = `export.anneal_temperature` after epoch0 + the trials decided."""

    def __init__(self, coupling, settings, n, outputs, rand):
        super().__init__(coupling, settings, n, outputs, rand)
        self.settings, self.epoch, self.worse = settings, int(settings["epoch0"]), []

    def accepts(self, f):
        t = export.anneal_temperature(self.settings, self.epoch)
        self.epoch += 1
        if f >= self.best_f or not t > 0:
            return f >= self.best_f
        accept = self.rand(0, 2**23 - 1) < math.exp((f - self.best_f) / t) * 2**23
        self.worse.append(accept)
        return accept


ANNEAL_CASES = {  # schedule, steps, rate, epoch0, T0
    "constant": ("constant", 1200, 0.5, 0, 0.05),
    "exponential": ("exponential", 8, 0.5, 2, 0.5),
    "cosine": ("cosine", 6, 0.1, 1, 0.1),
    "linear": ("linear", 8, 0.0, 2, 0.1),
}


@pytest.mark.parametrize("name", sorted(ANNEAL_CASES))
def test_anneal_mode_matches_an_annealing_model(name, tmp_path):
    """Annealed acceptance: twelve trials rolled out by bnjax with the couplings the model
    chose; the controller, on the same stream, accepts and rejects the same worse trials
    and sends bnjax's commands tick for tick. Its temperature at every decision is the
    Python schedule's (exactly, in double) and optax's (float32, bnjax.acceptance) to
    1e-6; its log passes `check_decisions`, which names a worse trial accepted at T = 0."""
    from bnjax.acceptance import Acceptance

    schedule, steps, rate, epoch0, t0 = ANNEAL_CASES[name]
    n, T, trials = 100, 100, 12
    settings = dict(PAPER, ticks=T, acceptance="anneal", temperature=t0, schedule=schedule, schedule_steps=steps,
                    schedule_rate=rate, epoch0=epoch0)
    net = bn.random_network(jax.random.key(10), n, 0.6)  # a robot whose trials score 0 to 0.4
    c0 = np.random.default_rng(1).choice(n - 2, 24, replace=False)
    log_path = tmp_path / "anneal.csv"
    src = export.lua_controller(net, c0, mode="adapt", log_path=str(log_path), **settings)
    st = export.controller_settings(src)
    assert (st["acceptance"], st["schedule"], st["epoch0"]) == ("anneal", schedule, epoch0)
    assert "temperature(B.epoch0 + trial - 1)" in src
    assert "temperature(" not in export.lua_controller(net, c0, mode="adapt", **dict(PAPER, ticks=T))
    model = AnnealModel(c0, st, n, [n - 1, n - 2], Stream(21))
    draws = Stream(21)
    lua = LuaRobot(src, rand=draws)
    lua.init()
    acc = Acceptance("anneal", schedule, steps, rate)
    state = robot.init_state(jax.random.key(4), n)
    records, events = [], []
    for j in range(trials):
        params = robot.make_params(net, ARENA, np.array(model.candidate), noise=0.01)
        state, _, rec = robot.rollout(params, state, T, record=True)
        rec = jax.tree.map(np.asarray, rec)
        records.append(rec)
        lua.run(rec.readings)
        kind, q = model.decide(_trial_fitness(rec.readings, rec.wheels, 1.0))
        events.append((kind, q, list(model.candidate)))
        t = float(lua.g.bnjax_state.temperature)
        assert t == export.anneal_temperature(st, epoch0 + j)
        np.testing.assert_allclose(t, float(acc.temperature(jnp.float32(t0), epoch0 + j)), rtol=1e-6)
        np.testing.assert_array_equal(lua.coupling(), model.candidate)
    lua.g.destroy()
    assert draws.calls == model.rand.calls
    assert True in model.worse and False in model.worse, "the case should accept and reject worse trials"
    np.testing.assert_array_equal(_command_bits(lua.velocities())[:-1], np.concatenate([r.wheels for r in records])[1:])
    log = export.read_log(log_path)
    assert log["event"].tolist() == [e[0] for e in events] and log["q"].tolist() == [e[1] for e in events]
    assert export.compare(log, records).ok
    dec = export.check_decisions(log, st)
    assert dec.ok and dec.trials_checked == trials, dec
    cold = export.check_decisions(log, dict(st, temperature=0.0))
    first = int(np.flatnonzero(np.diff(np.concatenate([[-np.inf], log["best_fitness"]])) < 0)[0])
    assert cold.first_bad_trial == first and "that annealing at T = 0.0 accepts with probability 0" in cold.reason
