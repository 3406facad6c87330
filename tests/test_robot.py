"""The JAX kernel against the plain NumPy oracle, and the control step's parts."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bnjax import network as bn
from bnjax import robot
from bnjax.arena import paper_arena
from bnjax.reference import ReferenceRobot

ARENA = paper_arena()
BOXES = np.concatenate([np.asarray(ARENA.box_lo), np.asarray(ARENA.box_hi)], 1)
TICKS = 2000


def _oracle(net, coupling, dual=False, saturation=1.0):
    return ReferenceRobot(np.asarray(net.inputs), net.truth_tables(), np.asarray(net.outputs), BOXES, [], coupling,
                          dual=dual, saturation=saturation)


@pytest.mark.parametrize("bias", [0.1, 0.21, 0.5, 0.79, 0.9])
def test_kernel_matches_numpy_oracle(bias):
    """Two networks of each bias, 2000 ticks, noise off: same sensor bits, wheel bits,
    poses within 1e-5 m and fitness within what that pose error allows (the reading's
    slope |d reading / d d| = a / (d + b)^2 is at most ~100 per metre)."""
    for seed in range(2):
        net = bn.random_network(jax.random.key(100 + seed), 100, bias)
        coupling = np.asarray(jax.random.choice(jax.random.key(seed), 98, (24,), replace=False))
        dual = seed == 1
        p = robot.make_params(net, ARENA, coupling, dual=dual, noise=0.0)
        _, _, rec = robot.rollout(p, robot.init_state(jax.random.key(0), 100), TICKS, record=True)
        ref = _oracle(net, coupling, dual)
        bits, wheels, fit, pos, head = [], [], [], [], []
        for _ in range(TICKS):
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
