"""The JAX kernel against the plain NumPy oracle, and the control step's parts."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bnjax import network as bn
from bnjax import robot
from bnjax import reference
from bnjax.arena import make_arena, paper_arena
from bnjax.reference import ReferenceRobot

ARENA = paper_arena()
# the oracle's arena is its own transcription of MODEL.md, not the kernel's arena
BOXES = reference.paper_boxes()
TICKS = 2000


def _oracle(net, coupling, dual=False, saturation=1.0, boxes=BOXES, circles=()):
    return ReferenceRobot(np.asarray(net.inputs), net.truth_tables(), np.asarray(net.outputs), boxes, circles,
                          coupling, dual=dual, saturation=saturation)


def test_oracle_arena_is_the_kernels_arena():
    """The kernel's paper arena has MODEL.md's walls and central box, in its order."""
    got = np.concatenate([np.asarray(ARENA.box_lo), np.asarray(ARENA.box_hi)], 1)
    np.testing.assert_allclose(got, BOXES, atol=1e-7)


def _compare(net, arena, ref, coupling, dual, ticks=TICKS):
    """Kernel against oracle, noise off: same sensor bits, wheel bits, poses within 1e-5 m
    and fitness within what that pose error allows (the reading's slope |d reading / d d|
    = a / (d + b)^2 is at most ~100 per metre)."""
    p = robot.make_params(net, arena, coupling, dual=dual, noise=0.0)
    _, _, rec = robot.rollout(p, robot.init_state(jax.random.key(0), net.n), ticks, record=True)
    bits, wheels, fit, pos, head = [], [], [], [], []
    for _ in range(ticks):
        o = ref.step()
        bits.append(o["bits"])
        wheels.append(o["wheels"])
        fit.append(o["fitness"])
        pos.append(o["pos"])
        head.append(o["heading"])
    np.testing.assert_array_equal(np.asarray(rec.bits), np.array(bits))
    np.testing.assert_array_equal(np.asarray(rec.wheels), np.array(wheels))
    pos_err = np.abs(np.asarray(rec.pos) - np.array(pos)).max()
    dh = np.asarray(rec.heading) - np.array(head)
    head_err = np.abs((dh + np.pi) % (2 * np.pi) - np.pi).max()
    assert pos_err < 1e-5
    slope = 0.0100527 / (0.009889556 + 0.000163144) ** 2
    # a ray's hit distance moves by at most the pose error plus the heading error times the lever (r + 0.1)
    tol = slope * (pos_err + head_err * 0.19) + 1e-6
    np.testing.assert_allclose(np.asarray(rec.fitness), np.array(fit), atol=tol)
    return np.asarray(rec.wheels), np.array(pos)


@pytest.mark.parametrize("bias", [0.1, 0.21, 0.5, 0.79, 0.9])
def test_kernel_matches_numpy_oracle(bias):
    """Two networks of each bias (random truth tables, asymmetric in their inputs), 2000
    ticks, distinct couplings, direct and dual encoding."""
    for seed in range(2):
        net = bn.random_network(jax.random.key(100 + seed), 100, bias)
        coupling = np.asarray(jax.random.choice(jax.random.key(seed), 98, (24,), replace=False))
        dual = seed == 1
        _compare(net, ARENA, _oracle(net, coupling, dual), coupling, dual)


def test_oracle_shared_nodes_and_outputs():
    """A with-replacement coupling (the authors' perturbation): several sensors feed one
    node (the highest-numbered wins) and sensors feed the output nodes themselves."""
    net = bn.random_network(jax.random.key(20), 60, 0.5)
    coupling = np.array([3, 3, 3, 59, 58, 7, 7, 8, 9, 10, 10, 10, 3, 14, 15, 59, 16, 17, 18, 19, 20, 21, 7, 58])
    assert len(set(coupling.tolist())) < 24
    wheels, _ = _compare(net, ARENA, _oracle(net, coupling), coupling, False)
    # the robot drives, turns and meets walls, so the shared nodes are exercised in closed loop
    assert wheels.sum() > 500 and (wheels[:, 0] != wheels[:, 1]).sum() > 500


def test_oracle_circles_and_boxes():
    """Cylinders among boxes: rays hit circles at the near root, contacts slide on them.
    Robots driven into a cylinder and along it (two networks, both encodings). Every gap
    between obstacles is wider than the robot: in a narrower one MODEL.md's sequential
    velocity rule lets a robot wedged between a wall and a cylinder creep into the wall
    (both kernel and oracle do it; float32 and float64 then part), which is the rule's
    limit, not the kernel's."""
    circles = [(-1.15, -0.7, 0.1), (-0.9, 0.95, 0.15), (1.0, -1.0, 0.2)]
    arena = make_arena(boxes=[(1.5, 0, 0.1, 3.0), (-1.5, 0, 0.1, 3.0), (0, 1.5, 3.0, 0.1), (0, -1.5, 3.0, 0.1)],
                       circles=circles)
    boxes = BOXES[:4]
    touched = 0.0
    # (seed, dual, ticks): the dual robot slides round the first cylinder from tick 120 on;
    # float32 rounding along a curved contact then grows (1e-7 m at tick 150, 1e-5 m at
    # tick 340, smoothly: drift, not a jump), so it is compared while that stays < 1e-5 m
    for seed, dual, ticks in ((0, False, TICKS), (1, True, 330)):
        net = bn.random_network(jax.random.key(200 + seed), 80, 0.79 if dual else 0.21)
        coupling = np.arange(24) + 30
        ref = _oracle(net, coupling, dual, boxes=boxes, circles=circles)
        _, pos = _compare(net, arena, ref, coupling, dual, ticks)
        gaps = np.hypot(pos[:, None, 0] - np.array(circles)[:, 0], pos[:, None, 1] - np.array(circles)[:, 1])
        touched = max(touched, ((gaps - np.array(circles)[:, 2]) < 0.0851).sum())
    assert touched > 100  # a robot slid along a cylinder for 100 ticks or more


def test_kernel_matches_oracle_with_noise_and_saturation():
    """With noise on, the oracle is fed the kernel's own noise draws (same key sequence)."""
    net = bn.random_network(jax.random.key(7), 100, 0.21)
    coupling = np.arange(24)
    p = robot.make_params(net, ARENA, coupling, noise=0.01, saturation=0.9)
    st = robot.init_state(jax.random.key(3), 100)
    ticks = 600
    _, _, rec = robot.rollout(p, st, ticks, record=True)
    key = jax.random.wrap_key_data(st.key)
    ref = _oracle(net, coupling, saturation=0.9)
    for t in range(ticks):
        key, sub = jax.random.split(key)
        noise = 0.01 * np.asarray(jax.random.uniform(sub, (24,), jnp.float32, -1.0, 1.0), np.float64)
        o = ref.step(noise)
        assert o["bits"] == np.asarray(rec.bits[t]).tolist(), t
        assert o["wheels"] == np.asarray(rec.wheels[t]).tolist(), t
        # float32 noise + float32 pose: the same reading-slope bound as above, pose error < 1e-5
        assert o["fitness"] == pytest.approx(float(rec.fitness[t]), abs=1e-4)
        assert np.hypot(*(np.array(o["pos"]) - np.asarray(rec.pos[t]))) < 1e-5


def test_first_tick_stands_still():
    net = bn.random_network(jax.random.key(0), 50, 0.5)
    p = robot.make_params(net, ARENA, np.arange(24), noise=0.0)
    st0 = robot.init_state(jax.random.key(0), 50)
    st1, rec = robot.tick(p, st0)
    assert np.asarray(st1.wheels).tolist() == [0, 0]
    assert np.asarray(st1.nodes).sum() == 0  # no update in the first tick
    assert float(rec.fitness) == 0.0
    assert np.allclose(np.asarray(st1.pos), [-1.25, 0.0])


def test_highest_sensor_wins_shared_node():
    coupling = jnp.array([5] + list(range(6, 29)), jnp.int32).at[10].set(5)  # sensors 0 and 10 -> node 5
    widx = robot.write_index(coupling, 40)
    assert int(widx[0]) == 40 and int(widx[10]) == 5
    x = jnp.zeros(40, jnp.uint8)
    bits = jnp.zeros(24, jnp.uint8).at[0].set(1)  # sensor 0 says 1, sensor 10 says 0
    assert int(x.at[widx].set(bits, mode="drop")[5]) == 0
    bits = jnp.zeros(24, jnp.uint8).at[10].set(1)
    assert int(x.at[widx].set(bits, mode="drop")[5]) == 1


def test_fitness_hand_cases():
    r = jnp.zeros(24).at[3].set(0.4)
    assert float(robot.fitness_term(r, jnp.array([1, 1], jnp.uint8), 1.0)) == pytest.approx(0.6)
    assert float(robot.fitness_term(r, jnp.array([1, 0], jnp.uint8), 1.0)) == 0.0
    assert float(robot.fitness_term(r, jnp.array([0, 0], jnp.uint8), 1.0)) == 0.0
    r = jnp.zeros(24).at[3].set(0.95)
    assert float(robot.fitness_term(r, jnp.array([1, 1], jnp.uint8), 1.0)) == pytest.approx(0.05, abs=1e-6)
    assert float(robot.fitness_term(r, jnp.array([1, 1], jnp.uint8), 0.9)) == 0.0  # saturated


def test_free_straight_run_scores_one():
    # a network whose outputs are constant 1 drives straight; far from walls f = 1 (noise off)
    n = 30
    inputs = np.stack([(np.arange(n) + i) % n for i in (1, 2, 3)], 1)
    tables = np.ones((n, 8), int)
    net = bn.BooleanNetwork.from_arrays(inputs, tables)
    p = robot.make_params(net, ARENA, np.arange(24), noise=0.0)
    st = robot.init_state(jax.random.key(0), n, pose=(-1.25, -0.9, math.pi / 2))
    _, f, rec = robot.rollout(p, st, 100, record=True)
    assert np.asarray(rec.fitness)[1:50].min() == 1.0
    assert np.asarray(rec.fitness)[0] == 0.0


def test_jitted_step_compiles_once():
    traces = []

    @jax.jit
    def step(p, s):
        traces.append(1)
        return robot.tick(p, s)

    net = bn.random_network(jax.random.key(0), 50, 0.5)
    s = robot.init_state(jax.random.key(0), 50)
    for i in range(3):
        p = robot.make_params(net, ARENA, np.arange(24) + i, noise=0.01 * i)
        s, _ = step(p, s)
    assert len(traces) == 1


def test_bad_coupling():
    net = bn.random_network(jax.random.key(0), 50, 0.5)
    with pytest.raises(ValueError, match="node 50; nodes are 0..49"):
        robot.make_params(net, ARENA, np.arange(24) + 30)
