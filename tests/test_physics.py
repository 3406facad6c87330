import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bnjax import physics
from bnjax.arena import make_arena, paper_arena
from bnjax.constants import FOOTBOT

R = FOOTBOT.radius
EMPTY = make_arena(boxes=[(0, 0, 0.01, 0.01)])  # a tiny box far from the tests' paths


def drive(pos, heading, wheels, ticks, arena, vel=(0.0, 0.0, 0.0)):
    """Apply the same wheel command for `ticks` ticks; returns poses [ticks+1, 3]."""

    @jax.jit
    def go(pos, heading, vel):
        def body(c, _):
            p, plo, h, hlo, v = physics.physics_tick(*c, jnp.asarray(wheels, jnp.uint8), arena)
            return (p, plo, h, hlo, v), jnp.concatenate([p + plo, (h + hlo)[None]])

        c0 = (pos, jnp.zeros(2), heading, jnp.float32(0.0), vel)
        _, poses = jax.lax.scan(body, c0, None, length=ticks)
        return poses

    poses = go(jnp.asarray(pos, jnp.float32), jnp.float32(heading), jnp.asarray(vel, jnp.float32))
    return np.concatenate([[list(pos) + [heading]], np.asarray(poses)])


def test_straight_run_advances_5mm_a_tick():
    poses = drive((0.6, -1.0), math.pi / 2, (1, 1), 20, EMPTY)
    steps = np.diff(poses[:, 1])
    # from rest the first substep moves with the carried (zero) velocity: 9 of 10 substeps
    assert steps[0] == pytest.approx(0.0045, abs=1e-7)
    assert np.allclose(steps[1:], 0.005, atol=1e-7)
    assert np.allclose(poses[:, 0], 0.6, atol=1e-7)


def test_pure_rotation_rate():
    vr, vl = 0.05, -0.05
    omega = (vr - vl) / FOOTBOT.axle

    step = jax.jit(physics.advance)  # one tick compiled once, called 11 times (unrolling 11 ticks took 25 s)
    c = (jnp.zeros(2), jnp.zeros(2), jnp.float32(0.3), jnp.float32(0.0), jnp.zeros(3))
    for _ in range(11):
        c = step(*c, jnp.float32(0.0), jnp.float32(omega), EMPTY)
    p, _, h, hlo, _ = c
    # 11 ticks = 110 substeps, the first at the carried omega 0
    assert float(h + hlo) == pytest.approx(0.3 + omega * 0.001 * 109 * 10, abs=1e-6)
    assert np.allclose(np.asarray(p), 0.0)


def test_one_wheel_arc():
    # left wheel OFF, right ON: v = 0.025, omega = 0.05 / 0.14; heading advances omega*dt per tick
    poses = drive((0.6, -1.0), 0.0, (0, 1), 40, EMPTY)
    dh = np.diff(np.unwrap(poses[:, 2]))
    omega = 0.05 / 0.14
    assert dh[0] == pytest.approx(omega * 0.09, abs=1e-6)
    assert np.allclose(dh[1:], omega * 0.1, atol=1e-6)
    # the arc of the scheme: in tick k the first substep moves along the previous tick's heading
    # h_{k-1}, the other nine along h_k (the target is set from the heading at the tick's start)
    v = 0.025
    expected = [np.array([0.6, -1.0])]
    h_prev, h = None, 0.0
    for k in range(40):
        first = np.zeros(2) if h_prev is None else v * 0.01 * np.array([math.cos(h_prev), math.sin(h_prev)])
        expected.append(expected[-1] + first + 9 * v * 0.01 * np.array([math.cos(h), math.sin(h)]))
        h_prev, h = h, h + (omega * 0.09 if k == 0 else omega * 0.1)
    assert np.allclose(poses[:, :2], np.array(expected), atol=1e-6)
    # which stays close to the circle of radius v / omega
    r = v / omega
    assert np.allclose(np.linalg.norm(poses[:, :2] - [0.6, -1.0 + r], axis=1), r, atol=2.5e-3)


def test_head_on_hit_stops_at_wall():
    poses = drive((1.2, 0.8), 0.0, (1, 1), 150, paper_arena())
    x = poses[-1, 0]
    assert 1.45 - R < x <= 1.45 - R + 5e-4  # overlaps by less than one substep's move
    assert np.allclose(poses[-60:, :2], poses[-1, :2], atol=1e-7)  # stopped


def test_oblique_hit_slides_slower():
    poses = drive((1.25, 0.0), math.pi / 4, (1, 1), 120, paper_arena())
    assert 1.45 - R < poses[-1, 0] <= 1.45 - R + 5e-4
    u = 0.05 * math.cos(math.pi / 4)
    slide = (0.05 * math.sin(math.pi / 4) - 0.07 * u) * 0.1  # per tick along the wall
    dy = np.diff(poses[-20:, 1])
    assert np.allclose(dy, slide, atol=2e-6)
    assert slide < 0.005


@given(seed=st.integers(0, 2**30), x=st.floats(-1.3, 1.3), y=st.floats(0.7, 1.3), h=st.floats(-3.1, 3.1))
def test_random_driving_never_overlaps_more_than_1mm(seed, x, y, h):
    wheels = jax.random.bernoulli(jax.random.key(seed), 0.7, (300, 2)).astype(jnp.uint8)
    arena = paper_arena()
    depth = _max_overlap(jnp.array([x, y], jnp.float32), jnp.float32(h), wheels, arena)
    assert float(depth) < 1e-3


@jax.jit
def _max_overlap(pos, h, wheels, arena):
    def body(c, w):
        c = physics.physics_tick(*c, w, arena)
        d, _ = physics.contacts(c[0], arena)
        return c, jnp.max(R - d)

    c0 = (pos, jnp.zeros(2), h, jnp.float32(0.0), jnp.zeros(3))
    _, depth = jax.lax.scan(body, c0, wheels)
    return depth.max()


def test_contact_never_stops_turning():
    """Pressed into the wall at x = 1.45 and turning on one wheel, the heading still
    advances by exactly omega * dt a tick (MODEL.md: contacts never stop turning), with
    omega = (v_r - v_l) / 0.14 = -0.05 / 0.14 rad/s for the left wheel alone."""
    arena = paper_arena()
    start = (1.45 - R + 0.0002, 0.2)  # the body overlaps the wall by 0.2 mm, facing it
    poses = drive(start, 0.0, (1, 0), 6, arena, vel=(0.025, 0.0, -0.05 / 0.14))
    dh = np.diff(poses[:, 2])
    np.testing.assert_allclose(dh, -0.05 / 0.14 * 0.1, rtol=1e-5)
    # the first substep moves with the carried 0.025 m/s (0.25 mm); from then on the wall
    # holds the centre (the tangential drift along y aside) and never lets it through
    assert poses[:, 0].max() <= 1.45 - R + 0.0002 + 0.00025 + 1e-7
    np.testing.assert_allclose(poses[2:, 0], poses[1, 0], atol=1e-6)
