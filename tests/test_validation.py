"""Library calls refuse bad arguments eagerly, naming the argument (nothing returns garbage)."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import bnjax
from bnjax import network as bn
from bnjax import robot
from bnjax.arena import paper_arena

ARENA = paper_arena()
NET = bn.random_network(jax.random.key(0), 40, 0.5)
C = np.arange(24)


def params(**kw):
    return robot.make_params(NET, ARENA, kw.pop("coupling", C), **kw)


STATE = robot.init_state(jax.random.key(1), 40)


@pytest.mark.parametrize("ticks", [0, -3, 299.5, True, "10"])
def test_rollout_ticks(ticks):
    with pytest.raises(ValueError, match=r"ticks = .*: must be an integer >= 1"):
        robot.rollout(params(), STATE, ticks)


@pytest.mark.parametrize("state,message", [
    (robot.init_state(jax.random.key(1), 30), r"^state.nodes has shape \(30,\), but params.network has n = 40 nodes; "
                                               r"make the state for this network \(init_state\(key, 40, ...\)\)"),
    (robot.init_state(jax.random.key(1), 40, num_sensors=12), r"^state.bits has shape \(12,\), but "
                                                             r"params.coupling feeds 24 sensors"),
])
def test_a_state_of_another_robot_is_named_in_every_entry_point(state, message):
    """rollout, tick (even jitted) and trial (inside the user's vmap) refuse a state made
    for another network size or sensor count while tracing, not with XLA's broadcasting
    error."""
    with pytest.raises(ValueError, match=message):
        robot.rollout(params(), state, 5)
    with pytest.raises(ValueError, match=message):
        jax.jit(robot.tick)(params(), state)
    two = jax.tree.map(lambda x: jnp.stack([x, x]), state)
    with pytest.raises(ValueError, match=message):
        jax.vmap(lambda s: robot.trial(params(), s, 5))(two)


@pytest.mark.parametrize("coupling,message", [
    (np.arange(24) + 0.5, r"coupling has dtype float64: must be integers"),
    (np.arange(23), r"coupling has shape \(23,\): must be \(24,\)"),
    (np.r_[np.arange(23), 40], r"coupling maps a sensor to node 40; nodes are 0..39"),
    (np.r_[-1, np.arange(23)], r"coupling maps a sensor to node -1"),
])
def test_bad_couplings(coupling, message):
    with pytest.raises(ValueError, match=message):
        params(coupling=coupling)


@given(name=st.sampled_from(["noise", "saturation", "threshold", "wheel_speed"]),
       value=st.one_of(st.sampled_from([math.nan, math.inf, -math.inf]), st.floats(-1e6, -1e-3),
                       st.floats(1.001, 1e6)))
def test_out_of_range_or_non_finite_params(name, value):
    with pytest.raises(ValueError, match=rf"{name} = "):
        params(**{name: value})


def test_zero_d_arrays_are_checked_too():
    with pytest.raises(ValueError, match=r"noise = 2.0: must be a finite number in \[0.0, 1.0\]"):
        params(noise=jnp.asarray(2.0))
    with pytest.raises(ValueError, match=r"bias = 2.0: the bias must lie in \[0, 1\]"):
        bn.random_network(jax.random.key(0), 40, np.asarray(2.0))
    with pytest.raises(ValueError, match=r"output_bias = 5.0: the bias must lie in \[0, 1\]"):
        bn.random_network(jax.random.key(0), 40, 0.5, output_bias=5)
    with pytest.raises(ValueError, match=r"bias = nan"):
        bn.random_network(jax.random.key(0), 40, math.nan)


@pytest.mark.parametrize("pose,message", [
    ((math.nan, 0.0, 0.0), r"must be finite"),
    ((2.0, 0.0, 0.0), r"lies outside the arena"),
    ((0.0, 0.0, 0.0), r"overlaps box 4"),
    ((1.46, 0.0, 0.0), r"overlaps box 0"),
])
def test_bad_poses(pose, message):
    with pytest.raises(ValueError, match=message):
        st_ = robot.init_state(jax.random.key(1), 40, pose)
        robot.rollout(params(), st_, 5)


def test_a_pose_beside_a_cylinder_beyond_the_boxes_is_in_the_arena():
    """The arena's extent counts circles too: (1.4, 0.4) lies beyond the box but inside the
    cylinder's bounding square, and replays (bnjax report once refused it); (1.4, 0.6)
    lies outside both."""
    from bnjax.arena import make_arena

    arena = make_arena(boxes=[(0.0, 0.0, 0.5, 0.5)], circles=[(2.0, 0.0, 0.5)])
    p = robot.make_params(NET, arena, jnp.arange(24, dtype=jnp.int32))
    robot.rollout(p, robot.init_state(jax.random.key(1), 40, (1.4, 0.4, 0.0)), 3)
    with pytest.raises(ValueError, match=r"pose \(1.4000, 0.6000\) lies outside the arena, the bounding box "
                                         r"\[-0.25, 2.5\] x \[-0.5, 0.5\] of its obstacles"):
        robot.rollout(p, robot.init_state(jax.random.key(1), 40, (1.4, 0.6, 0.0)), 3)


def test_a_primed_state_may_lie_outside_the_obstacles_bounding_box(tmp_path):
    """In an arena without walls a robot drives out of its obstacles' bounding box; a replay
    of a later trial starts there (primed) and is allowed, while a placed (unprimed) pose
    there is refused. A run on such an arena whose best trial starts outside the box is
    reported (bnjax report refused it: found by the config fuzzer, seed 17)."""
    import dataclasses

    from bnjax import report, rundir
    from bnjax.arena import make_arena

    from cli_helpers import finished_run

    arena = make_arena(circles=[(0.0, 0.0, 0.1)])
    p = robot.make_params(NET, arena, jnp.arange(24, dtype=jnp.int32))
    st = robot.init_state(jax.random.key(1), 40, (0.5, 0.5, 0.0))
    with pytest.raises(ValueError, match=r"pose \(0.5000, 0.5000\) lies outside the arena"):
        robot.rollout(p, st, 3)
    robot.rollout(p, dataclasses.replace(st, primed=jnp.asarray(True)), 3)
    finished_run({"experiment": {"name": "open", "preset": "paper", "seed": 1, "replicas": 4},
                  "network": {"n": 30, "bias": 0.5},
                  "arena": {"layout": "none", "cylinders": [[0.0, 0.0, 0.1], [-1.6, -0.4, 0.05]]},
                  "protocol": {"trials": 4, "ticks": 300}}, tmp_path / "run")
    e, hist, _ = rundir.load(tmp_path / "run")
    outside = []
    for row in range(4):
        _, start, _, _ = rundir.replay_start(tmp_path / "run", e, hist, row, "best")
        x, y = np.asarray(start.pos, np.float64) + np.asarray(start.pos_lo, np.float64)
        outside.append(not (-1.65 <= x <= 0.1 and -0.45 <= y <= 0.1))
    assert any(outside)  # the case the fix is for
    report.report(tmp_path / "run", tmp_path / "report", gif=False)
    assert (tmp_path / "report" / "stats.md").exists()
    # exported there, ARGoS gets an arena the robot cannot leave in 4 x 300 ticks at 5 cm/s
    # (6 m each way; it stops with a fatal error when a robot leaves), and import-log's
    # rollout starts there
    import xml.etree.ElementTree as ET

    from bnjax import export

    row = outside.index(True)
    (d,) = export.export_run(tmp_path / "run", [row], tmp_path / "ex", noise=0.0)
    size = [float(v) for v in ET.parse(d / "experiment.argos").getroot().find("arena").get("size").split(",")]
    assert size[0] >= 2 * (6.0 + 0.085) and size[1] >= 2 * (6.0 + 0.085)
    rec, _ = export.comparison_rollout(d, 10)
    assert np.asarray(rec.pos).shape == (10, 2)


def test_init_state_and_save_network(tmp_path):
    with pytest.raises(ValueError, match=r"n = 0: the number of nodes must be an integer >= 1"):
        robot.init_state(jax.random.key(0), 0)
    with pytest.raises(ValueError, match=r"is a directory"):
        bn.save_network(NET, tmp_path)
    with pytest.raises(ValueError, match=r"must end in .npz or .json \(got 'no suffix'\)"):
        bn.save_network(NET, tmp_path / "net")
    bn.save_network(NET, tmp_path / "net.json")
    back = bn.load_network(tmp_path / "net.json")
    assert np.array_equal(back.inputs, NET.inputs) and np.array_equal(back.tables, NET.tables)


def test_x64_is_refused():
    from bnjax import config as cfg
    from bnjax import grid

    exp = cfg.from_dict({"experiment": {"preset": "paper", "replicas": 1}, "network": {"n": 30},
                         "protocol": {"trials": 1, "ticks": 5}})
    jax.config.update("jax_enable_x64", True)
    try:
        with pytest.raises(RuntimeError, match=r"jax_enable_x64 is on"):
            grid.GridRun(exp)
    finally:
        jax.config.update("jax_enable_x64", False)


GOOD_INPUTS = [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]


@pytest.mark.parametrize("inputs,tables,message", [
    ([1, 2, 3, 0], np.zeros((4, 8), int), r"inputs must be a 2-D array \[n, k\], got shape \(4,\)"),
    (np.zeros((4, 6), int), np.zeros((4, 64), int), r"inputs has k = 6 columns; allowed: 1 <= k <= 5"),
    (np.zeros((4, 0), int), np.zeros((4, 1), int), r"inputs has k = 0 columns"),
    (np.asarray(GOOD_INPUTS, float), np.zeros((4, 8), int), r"inputs must be integers, got dtype float64"),
    (GOOD_INPUTS, np.full((4, 8), 2), r"tables entries must be 0 or 1"),
])
def test_bad_network_arrays(inputs, tables, message):
    with pytest.raises(ValueError, match=message):
        bn.BooleanNetwork.from_arrays(inputs, tables)


@pytest.mark.parametrize("kw,message", [
    ({"n": 3}, r"n = 3: the network size must be an integer >= 4"),
    ({"n": 40.0}, r"n = 40.0: the network size must be an integer"),
    ({"k": 0}, r"k = 0: inputs per node must be an integer in \[1, 5\]"),
    ({"k": True}, r"k = True: inputs per node"),
    ({"n": 4, "k": 4}, r"k = 4 is larger than n - 1 = 3: inputs are distinct and exclude the node itself"),
    ({"n": 4, "k": 5, "self_loops": True}, r"k = 5 is larger than n = 4: inputs are distinct$"),
    ({"bias": [0.5, 0.5]}, r"bias = array\(\[0.5, 0.5\]\): must be a scalar number in \[0, 1\]"),
    ({"output_bias": "half"}, r"output_bias = array\('half'.*must be a scalar number"),
])
def test_bad_generation_arguments(kw, message):
    args = {"n": 40, "bias": 0.5, **kw}
    with pytest.raises(ValueError, match=message):
        bn.random_network(jax.random.key(0), args.pop("n"), args.pop("bias"), **args)


def test_bad_params_and_pose_values_name_the_argument():
    with pytest.raises(ValueError, match=r"noise = \[0.1, 0.2\]: must be a scalar number in \[0.0, 1.0\]"):
        params(noise=[0.1, 0.2])
    with pytest.raises(ValueError, match=r"noise_stream = 'mersenne': must be one of threefry, "):
        params(noise_stream="mersenne")
    with pytest.raises(ValueError, match=r"pose = \(-1.25, 0.0, inf\): x, y and heading must be finite"):
        robot.check_pose(robot.init_state(jax.random.key(1), 40, (-1.25, 0.0, math.inf)), ARENA)


@dataclasses.dataclass(frozen=True)
class _NoApply:
    def init(self, net, coupling):
        return {"coupling": coupling}

    def propose(self, key, genome, params):
        return genome, jnp.int32(0)


class _Unhashable(_NoApply):
    __hash__ = None

    def apply(self, genome, params):
        return params


@dataclasses.dataclass(frozen=True)
class _NoNeedsKey:
    def accept(self, key, f, best, temperature, epoch):
        return f > best


@pytest.mark.parametrize("kw,message", [
    ({"initial_coupling": "sorted"}, r"initial_coupling = 'sorted': allowed values are \["),
    ({"start_pose": "centre"}, r"start_pose = 'centre': allowed values are \['fixed', 'random'\]"),
    ({"physics": "bullet"}, r"physics = 'bullet': allowed values are \['rule', 'dynamics2d'\]"),
    ({"trials": 0}, r"trials = 0: must be an integer >= 1"),
    ({"ticks": 2.5}, r"ticks = 2.5: must be an integer >= 1"),
    ({"robots": 0}, r"robots = 0: must be an integer >= 1"),
    ({"robots": 2}, r"robots = 2 needs physics = 'dynamics2d' .*not 'rule'"),
    ({"robots": 2, "physics": "dynamics2d"}, r"robots = 2 with start_pose 'fixed' needs 2 start poses in starts, got 0"),
    ({"mechanism": "inputs"}, r"^mechanism = 'inputs': a mechanism \(bnjax.mechanisms\) needs the methods init, propose, "
                              r"apply \(README, 'Mechanisms and acceptance'\); it has no init$"),
    ({"mechanism": _NoApply()}, r"^mechanism = _NoApply\(\): a mechanism .* it has no apply$"),
    ({"mechanism": _Unhashable()}, r"^mechanism = _Unhashable\(\): a mechanism \(bnjax.mechanisms\) must be hashable"),
    ({"acceptance": "greater"}, r"^acceptance = 'greater': an acceptance \(bnjax.acceptance.Acceptance\) needs the method "
                                r"accept \(README, 'Mechanisms and acceptance'\); it has no accept$"),
    ({"acceptance": _NoNeedsKey()}, r"^acceptance = _NoNeedsKey\(\): an acceptance .* needs the attribute needs_key"),
])
def test_bad_protocols(kw, message):
    from bnjax.protocol import Protocol

    with pytest.raises(ValueError, match=message):
        Protocol(**kw)


def test_bad_acceptance_and_mechanism_names():
    from bnjax.acceptance import Acceptance, schedule
    from bnjax.mechanisms import from_fields

    with pytest.raises(ValueError, match=r"protocol.acceptance = 'best': allowed values are \['greater', 'greater_equal', 'anneal'\]"):
        Acceptance("best")
    with pytest.raises(ValueError, match=r"protocol.schedule = 'step': allowed values are \['constant', "):
        Acceptance("anneal", "step")
    with pytest.raises(ValueError, match=r"protocol.schedule = 'step': allowed values are"):
        schedule("step", 0.1, 10, 0.5)
    with pytest.raises(ValueError, match=r"mechanism.name = 'dreams': allowed values are \['inputs', 'outputs'"):
        from_fields("dreams")


def test_a_state_the_solver_left_in_deep_contact_goes_on_a_placed_one_is_refused():
    """A robot at 0.3 m/s driving both wheels into the bottom wall under dynamics2d ends
    its trial overlapping the wall by more than 1 mm (the solver keeps the overlap of the
    substep the contact began in, which grows with the speed). The next trial starts
    there: a replay or import-log's next trial of an adapting export (the fuzzer's seed
    23, config 18, found `robot.rollout` refusing it). The same pose placed by hand is
    refused, as before."""
    from bnjax.constants import footbot_at

    bot = footbot_at(0.3)  # a program's robot.wheel_speed = 0.3 (m/s)
    ones = bn.BooleanNetwork(NET.inputs, jnp.full_like(NET.tables, 0xFF), NET.outputs)  # every node 1: wheels ON
    p = robot.make_params(ones, ARENA, C, wheel_speed=0.3, bot=bot)
    st0 = robot.init_state(jax.random.key(1), 40, (0.0, -1.2, -math.pi / 2), physics="dynamics2d", arena=ARENA)
    end, _, _ = robot.rollout(p, st0, 30, bot=bot)
    y = float(end.pos[1]) + float(end.pos_lo[1])
    wall_top = float(ARENA.box_hi[3][1])
    assert bool(end.primed) and 0.085 - (y - wall_top) > 1e-3  # deeper than the 1 mm a placed pose may be
    robot.rollout(p, end, 5, bot=bot)  # goes on where the solver left it
    with pytest.raises(ValueError, match=r"overlaps box 3 .* by more than 1 mm"):
        robot.check_pose(end, ARENA, overlap=True)
    placed = robot.init_state(jax.random.key(1), 40, (0.0, y, -math.pi / 2), physics="dynamics2d", arena=ARENA)
    with pytest.raises(ValueError, match=r"overlaps box 3 .* by more than 1 mm"):
        robot.rollout(p, placed, 5, bot=bot)


@pytest.mark.parametrize("tree,batch,message", [
    ({"a": jnp.arange(10)}, 12, r"^leaf \['a'\] has shape \(10,\): every leaf must have batch = 12 rows"),
    ({"a": jnp.arange(10), "b": jnp.zeros((3, 2))}, 10, r"^leaf \['b'\] has shape \(3, 2\): every leaf must have batch = 10"),
    ({"a": jnp.float32(1.0)}, 1, r"^leaf \['a'\] has shape \(\): every leaf must have batch = 1 rows"),
    (jnp.zeros(3), 10, r"^leaf \(the tree\) has shape \(3,\)"),
    ({"a": jnp.arange(10)}, 0, r"^batch = 0: must be an integer >= 1"),
    ({"a": jnp.arange(10)}, 10.0, r"^batch = 10.0: must be an integer >= 1"),
])
def test_shard_names_a_leaf_that_is_not_the_batch_on_any_device_count(tree, batch, message):
    """`shard` refuses a leaf without `batch` rows even on one device, where it used to
    return the tree unchanged: the same call then failed on several devices only, inside
    `device_put` and with the padded size."""
    from bnjax.sharding import shard

    assert jax.local_device_count() == 1
    with pytest.raises(ValueError, match=message):
        shard(tree, batch)
    assert shard({"a": jnp.arange(4)}, 4)["a"].shape == (4,)


@dataclasses.dataclass(frozen=True)
class _Proposes(_NoApply):
    """A user's mechanism whose propose returns `out(genome)`."""

    out: object = None

    def propose(self, key, genome, params):
        return self.out(genome)

    def apply(self, genome, params):
        return dataclasses.replace(params, coupling=genome["coupling"])


@pytest.mark.parametrize("out,message", [
    (lambda g: g, r"returned a dict: it must return \(candidate, changed\)"),
    (lambda g: ({"coupling": g["coupling"].astype(jnp.float32)}, jnp.int32(0)),
     r"returned candidate\['coupling'\] as float32\[24\]; the genome's is int32\[24\]"),
    (lambda g: ({"coupling": g["coupling"][:23]}, jnp.int32(0)), r"returned candidate\['coupling'\] as int32\[23\]"),
    (lambda g: ({"coupling": g["coupling"], "x": 0}, jnp.int32(0)), r"returned a candidate of structure PyTreeDef"),
    (lambda g: (g, jnp.zeros(2, jnp.int32)), r"returned changed of shape \(2,\): it must be a scalar"),
])
def test_a_user_mechanism_whose_proposal_has_another_form_is_named_as_it_is_traced(out, message):
    """Through `run_grid`, as README's custom-mechanism example runs: refused while the
    first epoch is traced, naming `mechanism.propose` and what is wrong."""
    import bnjax
    from bnjax import config

    exp = config.from_dict({"experiment": {"preset": "paper", "replicas": 1}, "network": {"n": 30},
                            "protocol": {"trials": 2, "ticks": 5}})
    with pytest.raises(ValueError, match=r"^mechanism.propose of _Proposes\(out=.*\) " + message):
        bnjax.run_grid(exp, mechanism=_Proposes(out))


def test_run_grid_takes_an_experiment_only():
    import bnjax

    with pytest.raises(TypeError, match=r"^exp is a dict: give a validated bnjax.config.Experiment "
                                        r"\(bnjax.load_config\(path\) or bnjax.config.from_dict\(d\)\)$"):
        bnjax.run_grid({"experiment": {"preset": "paper"}})


@pytest.mark.parametrize("call,message", [
    (lambda: bnjax.make_arena(boxes=[(math.nan, 0, 1, 1)]),
     r"^box 0: \(nan, 0.0, 1.0, 1.0\) must be finite numbers \(metres\)$"),
    (lambda: bnjax.make_arena(boxes=[(0, 0, math.inf, 1)]), r"^box 0: \(0.0, 0.0, inf, 1.0\) must be finite"),
    (lambda: bnjax.make_arena(circles=[(0, math.inf, 0.1)]), r"^circle 0: \(0.0, inf, 0.1\) must be finite"),
    (lambda: bnjax.make_arena(boxes=[(0, 0, 1)]),
     r"^boxes has shape \(1, 3\): give rows of 4 numbers \(cx, cy, size_x, size_y\)$"),
    (lambda: bnjax.make_arena(circles=[(0, 0)]), r"^circles has shape \(1, 2\): give rows of 3 numbers"),
    (lambda: bnjax.make_arena(boxes=[(0, 0, 1, 1)], cull_reach=-1),
     r"^cull_reach = -1: must be a finite distance >= 0 \(m; 0: no culling\)$"),
    (lambda: bnjax.make_arena(cull_reach=math.nan), r"^cull_reach = nan: must be a finite distance"),
    (lambda: paper_arena(size=1.0, central_box=2.0), r"^size=1.0, wall=0.1, central_box=2.0: the walls \(free space 0.9 m "
                                                     r"across\) and the central box leave no room"),
    (lambda: paper_arena(size=1.0, wall=2.0, central_box=0.0), r"need wall < size and central_box < size - wall$"),
    (lambda: paper_arena(size=math.inf), r"^arena sizes must be positive: size=inf"),
    (lambda: bnjax.with_circles(ARENA, jnp.zeros(3), 0.1), r"^centres has shape \(3,\): give \[m, 2\]"),
    (lambda: bnjax.with_circles(ARENA, jnp.zeros((2, 2)), jnp.ones(3)),
     r"^radius has shape \(3,\): give one radius or 2$"),
    (lambda: bnjax.with_circles(ARENA, jnp.zeros((2, 2)), -0.1),
     r"^radius = \[-0.1.*\]: every radius must be finite and > 0 \(m\)$"),
    (lambda: bn.BooleanNetwork.from_arrays(np.zeros((0, 2), int), np.zeros((0, 4))),
     r"^inputs has n = 0 rows \(nodes\): a robot's network needs at least 2 nodes, one per wheel$"),
    (lambda: bn.BooleanNetwork.from_arrays(np.zeros((3, 2), int), np.zeros((3, 4)), outputs=[1.5, 2]),
     r"^outputs must be two integer node indices, got dtype float64 \(\[1.5, 2.0\]\)$"),
    (lambda: bn.update(NET, jnp.zeros(20, jnp.uint8)), r"^x has shape \(20,\): the network has n = 40 nodes"),
    (lambda: bn.to_bnet(NET, names=["a"]), r"^names: 1 names for n = 40 nodes$"),
    (lambda: bn.to_bnet(NET, names=["a"] * 40), r"^names: 'a' names two nodes; each node needs its own$"),
    (lambda: bn.to_bnet(NET, names=[f"x {i}" for i in range(40)]), r"^names: 'x 0' is not a BoolNet name"),
    (lambda: bn.save_network(jax.vmap(lambda k: bn.random_network(k, 20, 0.5))(jax.random.split(jax.random.key(0), 3)),
                             "/nonexistent/b.npz"),
     r"^save_network: net holds a batch of networks \(inputs \(3, 20, 3\)\); save one at a time"),
])
def test_arena_and_network_entry_points_name_what_is_wrong(call, message):
    """Each used to be taken (NaN or infinite obstacles, a negative cull reach, a paper
    arena with no free space, a negative circle, float outputs truncated, a node vector of
    another length gathered out of range, duplicate or unreadable .bnet names, a batch
    saved that load_network refuses) or to fail with a reshape or index message."""
    with pytest.raises(ValueError, match=message):
        call()


def test_update_keeps_its_vmapped_and_named_names():
    """The shape check is static: a vmapped update and to_bnet with valid names still run."""
    x = jnp.zeros((5, 40), jnp.uint8)
    assert jax.vmap(lambda v: bn.update(NET, v))(x).shape == (5, 40)
    assert bn.to_bnet(NET, names=[f"node_{i}" for i in range(40)]).splitlines()[1].startswith("node_0, ")


def _two_robot_protocol(starts, robots=2):
    from bnjax.protocol import Protocol

    return Protocol(trials=2, ticks=10, physics="dynamics2d", robots=robots, starts=starts)


SWARM_KEYS = jax.random.split(jax.random.key(0), 2)
CLEAR = ((1.0, 0.9, 0.0), (1.0, -0.9, 0.0))


@pytest.mark.parametrize("call,message", [
    (lambda: bnjax.swarm.init_state(SWARM_KEYS, 30, [(math.nan, 0, 0), (1, 1, 0)], ARENA),
     r"^poses\[0\] = \[nan, 0.0, 0.0\]: x, y and heading must be finite$"),
    (lambda: bnjax.swarm.init_state(SWARM_KEYS, 30, [(1, 0.9), (1, -0.9)], ARENA),
     r"^poses has shape \(2, 2\): give \[M, 3\] start poses \(x, y, heading\), M >= 1$"),
    (lambda: bnjax.swarm.init_state(jax.random.split(jax.random.key(0), 3), 30, CLEAR, ARENA),
     r"^keys has shape \(3,\): give one key per robot \(2 poses\)$"),
    (lambda: bnjax.dynamics2d.init([(1, 0.9)], ARENA), r"^poses has shape \(1, 2\): give \[M, 3\] poses"),
    (lambda: bnjax.dynamics2d.init([(1, 0.9, 0)], -1), r"^arena = -1: give the Arena or its number of boxes plus"),
    (lambda: bnjax.swarm.init_life(SWARM_KEYS, NETS2, ARENA, _two_robot_protocol(((1, 0.9, 0), (1, 0.9, 0)))),
     r"^poses\[0\] and poses\[1\]: the two bodies \(radius 0.085036758 m\) overlap by 0.1701 m, more than 1 mm$"),
    (lambda: bnjax.swarm.init_life(SWARM_KEYS, NETS2, ARENA, _two_robot_protocol(((0, 0, 0), (1, 0.9, 0)))),
     r"^poses\[0\]: pose \(0.0000, 0.0000\): the body overlaps box 4"),
    (lambda: bnjax.swarm.init_life(SWARM_KEYS, NETS2, ARENA, _two_robot_protocol(CLEAR + ((-1, 0.9, 0),), 3)),
     r"^keys has shape \(2,\): give one life key per robot \(protocol.robots = 3\)$"),
    (lambda: bnjax.swarm.init_life(SWARM_KEYS, jax.tree.map(lambda a: a[:1], NETS2), ARENA, _two_robot_protocol(CLEAR)),
     r"^nets.inputs has shape \(1, 30, 3\): give one network per robot, a leading axis of 2$"),
    (lambda: _two_robot_protocol(((math.nan, 0.9, 0), (1, -0.9, 0))),
     r"^starts\[0\] = \(nan, 0.9, 0\): must be \(x, y, heading\), three finite numbers \(m, m, rad\)$"),
    (lambda: bnjax.Protocol(start=(0, 0)), r"^start = \(0, 0\): must be \(x, y, heading\), three finite numbers"),
    (lambda: bnjax.Protocol(start=("a", 0, 0)), r"^start = \('a', 0, 0\): must be \(x, y, heading\)"),
])
def test_several_robots_entry_points_name_what_is_wrong(call, message):
    """Each used to be taken (a NaN pose, more keys than poses, robots placed on top of
    each other or inside a box, fewer life keys than protocol.robots) or to fail in a
    reshape. `init_state` checks finiteness only: it also places robots where a run left
    them, in contact (an export's last trial); a life's start is `init_life`'s to check."""
    with pytest.raises(ValueError, match=message):
        call()


NETS2 = jax.vmap(lambda k: bn.random_network(k, 30, 0.5))(SWARM_KEYS)


def test_robots_left_in_contact_may_be_placed_again_but_a_clear_start_lives():
    touching = [(1.0, 0.9, 0.0), (1.0, 0.9 - 2 * 0.085036758 + 0.002, 0.0)]  # overlapping by 2 mm
    assert bnjax.swarm.init_state(SWARM_KEYS, 30, touching, ARENA).world.pos.shape == (2, 2)
    life, c0, placed = bnjax.swarm.init_life(SWARM_KEYS, NETS2, ARENA, _two_robot_protocol(CLEAR))
    assert c0.shape == (2, 24) and bool(np.all(placed))


@pytest.mark.parametrize("kw,message", [
    ({"chunk_epochs": 0}, r"^chunk_epochs = 0: must be an integer >= 1 \(or None: the config run.chunk_epochs\)$"),
    ({"chunk_epochs": -1}, r"^chunk_epochs = -1: must be an integer >= 1"),
    ({"chunk_epochs": 1.5}, r"^chunk_epochs = 1.5: must be an integer >= 1"),
    ({"stop_after": 0}, r"^stop_after = 0: must be an integer >= 1 \(or None: every trial\)$"),
])
def test_chunk_sizes_are_whole_epochs(kw, message):
    """0 used to mean the config's chunk (falsy), -1 failed in MLIR, 1.5 in a slice."""
    from bnjax import config

    exp = config.from_dict({"experiment": {"preset": "paper", "replicas": 1}, "network": {"n": 30},
                            "protocol": {"trials": 2, "ticks": 5}})
    with pytest.raises(ValueError, match=message):
        next(bnjax.GridRun(exp).chunks(**kw))


def test_a_run_directory_is_made_from_an_experiment_only(tmp_path):
    from bnjax import runner

    with pytest.raises(TypeError, match=r"^exp is a dict: give a validated bnjax.config.Experiment"):
        runner.Run.create({"experiment": {"preset": "paper"}}, tmp_path / "run")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("call,message", [
    (lambda lf, p, pr: bnjax.live(p, lf, pr, -1), r"^epochs = -1: must be an integer >= 0 \(trials to run\)$"),
    (lambda lf, p, pr: bnjax.live(p, lf, pr, 1.5), r"^epochs = 1.5: must be an integer >= 0"),
    (lambda lf, p, pr: bnjax.live_batch(*jax.tree.map(lambda a: a[None], (p, lf)), pr, -2),
     r"^epochs = -2: must be an integer >= 0"),
    (lambda lf, p, pr: bnjax.swarm.live(p, lf, pr, -1), r"^epochs = -1: must be an integer >= 0"),
    (lambda lf, p, pr: bnjax.init_life(jax.random.key(0), NET, ARENA, pr, initial_best=math.nan),
     r"^initial_best = nan: must be a finite number or -inf$"),
    (lambda lf, p, pr: bnjax.init_life(jax.random.key(0), NET, ARENA, pr, initial_best=math.inf),
     r"^initial_best = inf: must be a finite number or -inf$"),
    (lambda lf, p, pr: bnjax.init_life(jax.random.key(0), NET, ARENA, pr, temperature=-1.0),
     r"^temperature = -1.0: must be a finite number >= 0$"),
    (lambda lf, p, pr: bnjax.swarm.init_life(SWARM_KEYS, NETS2, ARENA, _two_robot_protocol(CLEAR), temperature=math.nan),
     r"^temperature = nan: must be a finite number >= 0$"),
])
def test_a_life_s_epochs_best_and_temperature_are_checked(call, message):
    """A negative scan length failed in MLIR and 1.5 ran one trial; a NaN best refused
    every candidate, and a negative temperature turned annealing's odds around."""
    from bnjax.protocol import Protocol

    pr = Protocol(trials=2, ticks=5)
    life, c0 = bnjax.init_life(jax.random.key(0), NET, ARENA, pr)
    with pytest.raises(ValueError, match=message):
        call(life, robot.make_params(NET, ARENA, c0), pr)
    assert bnjax.live(robot.make_params(NET, ARENA, c0), life, pr, 0)[1].fitness.shape == (0,)
