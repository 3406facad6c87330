"""Every fast kernel path against the plain path it replaces, bit for bit, and the box
culling that makes a tick look at the near boxes only."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bnjax import mechanisms as mech
from bnjax import network as bn
from bnjax import physics, robot, sensing
from bnjax.arena import box_depth, make_arena, paper_arena, with_circles
from bnjax.constants import FOOTBOT

PAPER = paper_arena()
#: the paper arena plus two circles (other robots), to cover the circle code too
WITH_CIRCLES = with_circles(PAPER, jnp.array([[0.9, 0.9], [-0.9, 0.7]]), FOOTBOT.radius)


def _random_poses(seed, count, half=1.5):
    k1, k2 = jax.random.split(jax.random.key(seed))
    pos = jax.random.uniform(k1, (count, 2), minval=-half, maxval=half)
    head = jax.random.uniform(k2, (count,), minval=-math.pi, maxval=math.pi)
    return pos, head


@pytest.fixture(scope="module")
def drive_both():
    """Poses over 150 ticks of random wheels for advance (kernel) and advance_plain."""

    def run(fn, arena, pos, head, wheels):
        def one(p, h, w):
            def body(c, wh):
                v, om = physics.wheel_velocities(wh)
                c = fn(*c, v, om, arena)
                return c, jnp.concatenate([c[0], c[1], c[2][None], c[3][None], c[4]])

            return jax.lax.scan(body, (p, jnp.zeros(2), h, jnp.float32(0), jnp.zeros(3)), w)[1]

        return np.asarray(jax.jit(jax.vmap(one))(pos, head, wheels))

    return run


@pytest.mark.parametrize("arena", [PAPER, WITH_CIRCLES], ids=["paper", "circles"])
def test_scalar_physics_equals_array_physics(drive_both, arena):
    pos, head = _random_poses(1, 256)
    wheels = jax.random.bernoulli(jax.random.key(2), 0.6, (256, 150, 2)).astype(jnp.uint8)
    fast = drive_both(physics.advance, arena, pos, head, wheels)
    plain = drive_both(physics.advance_plain, arena, pos, head, wheels)
    np.testing.assert_array_equal(fast, plain)
    assert np.abs(np.diff(fast[:, :, 0], axis=1)).max() > 0  # they did move


@pytest.mark.parametrize("arena", [PAPER, WITH_CIRCLES], ids=["paper", "circles"])
def test_per_box_sensing_equals_broadcast_sensing(arena):
    pos, head = _random_poses(3, 4000, half=1.6)
    fast = jax.jit(jax.vmap(lambda p, h: sensing.hit_distances(p, h, arena)))(pos, head)
    plain = jax.jit(jax.vmap(lambda p, h: sensing.hit_distances_plain(p, h, arena)))(pos, head)
    np.testing.assert_array_equal(np.asarray(fast), np.asarray(plain))
    assert np.isfinite(np.asarray(fast)).mean() > 0.5


def test_box_depth_counts():
    assert PAPER.cull_boxes == 2 and PAPER.cull_reach == pytest.approx(0.2)  # a corner: two walls
    lo, hi = np.asarray(PAPER.box_lo), np.asarray(PAPER.box_hi)
    assert box_depth(lo, hi, 0.0) == 2  # the walls overlap at the corners
    assert box_depth(lo, hi, 0.5) == 3  # 0.5 m joins the central box to the two walls by its corner
    # three unit boxes in an L, 0.1 m apart: a disk of 0.1 m at the inner corner meets all three
    lo3 = np.array([[0.0, 0.0], [1.1, 0.0], [0.0, 1.1]])
    assert box_depth(lo3, lo3 + 1.0, 0.1) == 3
    assert box_depth(lo3, lo3 + 1.0, 0.04) == 1
    assert make_arena(boxes=[(0, 0, 1, 1)]).cull_boxes == 1
    assert make_arena(boxes=[(0, 0, 1, 1)], cull_reach=0.0).cull_boxes == 0


def test_nearby_keeps_the_near_boxes_in_arena_order():
    near = PAPER.nearby(jnp.array([1.3, 1.35]), robot.tick_reach())  # the +x / +y corner
    np.testing.assert_array_equal(np.asarray(near.box_lo), np.asarray(PAPER.box_lo)[[0, 2]])
    near = PAPER.nearby(jnp.array([-1.3, -1.35]), robot.tick_reach())
    np.testing.assert_array_equal(np.asarray(near.box_hi), np.asarray(PAPER.box_hi)[[1, 3]])
    assert PAPER.nearby(jnp.zeros(2), 0.5) is PAPER  # beyond the reach it was computed for: no culling
    assert paper_arena(cull_reach=0.0).nearby(jnp.zeros(2), 0.1).num_boxes == 5


_NEAREST = jax.jit(jax.vmap(PAPER.nearest))
_NEAREST_PLAIN = jax.jit(jax.vmap(PAPER.nearest_plain))


def _box_distances(pos):
    """float64[P, nb] exact distances from points to the paper arena's boxes (NumPy)."""
    lo, hi = np.asarray(PAPER.box_lo, np.float64), np.asarray(PAPER.box_hi, np.float64)
    p = np.asarray(pos, np.float64)[:, None]
    return np.linalg.norm(p - np.clip(p, lo, hi), axis=-1)


def test_nearest_takes_the_nearest_boxes_in_arena_order_first_index_on_ties():
    pos = jnp.array([[0.0, 0.0], [1.3, 1.35], [-1.3, -1.35], [0.0, 1.0], [1.0, 0.0],
                     [0.9, 0.9], [-0.8, 0.8]], jnp.float32)
    # (0, 0) lies inside the central box (4) and 1.45 m from each wall's inner face: the first wall wins;
    # (-0.8, 0.8) is 0.65 m from walls 1 and 2 alike, nearer the box: wall 1 wins
    expected = [[0, 4], [0, 2], [1, 3], [2, 4], [0, 4], [0, 2], [1, 4]]
    np.testing.assert_array_equal(np.asarray(_NEAREST(pos)), expected)
    np.testing.assert_array_equal(np.asarray(_NEAREST_PLAIN(pos)), expected)
    assert _NEAREST(pos).dtype == jnp.int32


@settings(max_examples=150, deadline=None)
@given(points=st.lists(st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)), min_size=1, max_size=8))
def test_nearest_equals_plain_form(points):
    """The kernels' form against the array form (argmin, sort), batched as the tick runs
    it, wherever the 2nd and 3rd nearest boxes are not tied to within rounding (a tie
    there decides between two boxes beyond the reach, where the forms may round apart)."""
    pos = jnp.array(points, jnp.float32)
    d = np.sort(_box_distances(pos), axis=1)
    keep = d[:, 2] - d[:, 1] > 1e-5
    if keep.any():
        np.testing.assert_array_equal(np.asarray(_NEAREST(pos))[keep], np.asarray(_NEAREST_PLAIN(pos))[keep])


@given(x=st.floats(-1.5, 1.5), y=st.floats(-1.5, 1.5))
@settings(max_examples=100, deadline=None)
def test_nearest_holds_every_box_within_the_culling_reach(x, y):
    near = set(np.asarray(_NEAREST(jnp.array([[x, y]], jnp.float32)))[0].tolist())
    within = set(np.flatnonzero(_box_distances(np.array([[x, y]]))[0] <= PAPER.cull_reach).tolist())
    assert within <= near


@jax.jit
def _tick_parts(arena, pos, head, vel, wheels, key):
    """One tick's physics and readings with the arena culled and whole."""
    out = []
    for a in (arena.nearby(pos, robot.tick_reach()), arena):
        p, plo, h, hlo, v = physics.physics_tick(pos, jnp.zeros(2), head, jnp.float32(0), vel, wheels, a)
        r = sensing.add_noise(key, sensing.readings(p, h, a), 0.01)
        out.append(jnp.concatenate([p, plo, h[None], hlo[None], v, r]))
    return out


@settings(max_examples=150, deadline=None)
@given(x=st.floats(-1.5, 1.5), y=st.floats(-1.5, 1.5), h=st.floats(-math.pi, math.pi),
       speed=st.floats(0, FOOTBOT.wheel_speed), direction=st.floats(-math.pi, math.pi),
       wheels=st.sampled_from([(0, 0), (0, 1), (1, 0), (1, 1)]), seed=st.integers(0, 2**30))
def test_culling_is_exact(x, y, h, speed, direction, wheels, seed):
    """Anywhere (inside obstacles too) and at any carried speed up to the wheel speed, a
    tick with the near boxes only gives the same pose, velocity and readings."""
    vel = jnp.array([speed * math.cos(direction), speed * math.sin(direction), 0.0], jnp.float32)
    culled, whole = _tick_parts(PAPER, jnp.array([x, y], jnp.float32), jnp.float32(h), vel,
                                jnp.array(wheels, jnp.uint8), jax.random.key(seed))
    np.testing.assert_array_equal(np.asarray(culled), np.asarray(whole))


@pytest.mark.parametrize("dual,saturation,stream,physics", [(False, 1.0, "threefry", "rule"),
                                                            (True, 0.9, "threefry", "rule"),
                                                            (False, 1.0, "threefry16", "rule"),
                                                            (False, 1.0, "threefry", "dynamics2d")])
def test_fast_rollout_equals_tick_loop(dual, saturation, stream, physics):
    """rollout's kernel form (readings carried to the next iteration, the noise's words
    drawn one iteration ahead) against the plain loop of `tick` (record=True): final state
    (its key included) and trial fitness, bit for bit, from a fresh life (first tick
    unprimed) and from the middle of one; both noise streams, both physics."""
    keys = jax.random.split(jax.random.key(11), 16)
    nets = jax.vmap(lambda k: bn.random_network(k, 100, 0.5))(keys)
    params = jax.vmap(lambda nt: robot.make_params(nt, PAPER, jnp.arange(24), dual=dual, saturation=saturation,
                                                   noise_stream=stream))(nets)
    states = jax.vmap(lambda k: robot.init_state(k, 100, physics=physics, arena=PAPER))(keys)
    ticks = 300 if physics == "rule" else 60
    fast = jax.jit(jax.vmap(lambda p, s: robot._rollout(p, s, ticks)[:2]))
    plain = jax.jit(jax.vmap(lambda p, s: robot._rollout(p, s, ticks, record=True)[:2]))
    for _ in range(2):
        a, b = fast(params, states), plain(params, states)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        states = a[0]
    assert float(jnp.max(a[1])) > 0


def test_planar_inputs():
    net = bn.random_network(jax.random.key(0), 50, 0.5)
    t = bn.planar_inputs(net)
    assert t.dtype == jnp.uint16 and t.shape == (3, 50)
    np.testing.assert_array_equal(np.asarray(t).T, np.asarray(net.inputs))
    x = jax.random.bernoulli(jax.random.key(1), 0.5, (50,)).astype(jnp.uint8)
    np.testing.assert_array_equal(np.asarray(bn.update(net, x, t)), np.asarray(bn.update_plain(net, x)))


# ------------------------------------------------------------------ the proposals' pick


def test_the_uniform_draw_orders_the_gumbel_draw():
    """The premises of `mechanisms._pick`'s fast form, against this JAX: a uniform draw lies
    on the grid of 2**23 values `uniform_orders_gumbel` enumerates (k / 2**23, or tiny for
    k = 0); `jax.random.gumbel` (mode "low") of a key is -log(-log(u)) of `uniform` of the
    same key; the grid runs from tiny through 2**-23 to 1 - 2**-23; and on the CPU the
    transform strictly increases over the whole grid (`orders_gumbel_on`), so the fast
    form runs there."""
    tiny = np.float32(np.finfo(np.float32).tiny)
    key = jax.random.key(7)
    u = jax.random.uniform(key, (100_000,), jnp.float32, float(tiny), 1.0)
    un = np.asarray(u)
    scaled = un.astype(np.float64) * 2.0**23
    assert np.all((un == tiny) | ((scaled == np.floor(scaled)) & (scaled < 2**23)))
    np.testing.assert_array_equal(np.asarray(jax.random.gumbel(key, (100_000,), jnp.float32, mode="low")),
                                  np.asarray(jax.jit(lambda v: -jnp.log(-jnp.log(v)))(u)))
    u_grid, _ = (np.asarray(a) for a in mech._uniform_grid_transform(jnp.arange(2**23, dtype=jnp.uint32)))
    assert u_grid[0] == tiny and u_grid[1] == np.float32(2.0**-23) and u_grid[-1] == np.float32(1 - 2.0**-23)
    assert np.isin(un, u_grid).all()
    assert mech.orders_gumbel_on("cpu")


_PICK_FAST = jax.jit(jax.vmap(mech._pick))
_PICK_PLAIN = jax.jit(jax.vmap(mech._pick_plain))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.sampled_from([1, 2, 7, 100, 1000]), p=st.floats(0.0, 1.0))
def test_pick_equals_the_gumbel_max_draw(seed, n, p):
    """`_pick` (first largest uniform draw among the allowed) against `_pick_plain`
    (`jax.random.categorical`'s Gumbel-max draw), bit for bit, for 64 keys and masks with
    about a fraction p allowed (none allowed: both give index 0)."""
    k1, k2 = jax.random.split(jax.random.key(seed))
    keys = jax.random.split(k1, 64)
    masks = jax.random.uniform(k2, (64, n)) < p
    fast, plain = np.asarray(_PICK_FAST(keys, masks)), np.asarray(_PICK_PLAIN(keys, masks))
    np.testing.assert_array_equal(fast, plain)
    allowed = np.asarray(masks)
    rows = allowed.any(axis=1)
    assert np.all(allowed[rows, fast[rows]]) and np.all(fast[~rows] == 0)


def test_rewire_sensors_with_the_fast_pick_equals_the_plain_pick(monkeypatch):
    """The paper's proposal (six picks a trial, the one the fast pick is for) with either
    pick: the same couplings and q for 300 robots of n = 1000 (and the authors'
    with-replacement form)."""
    keys = jax.random.split(jax.random.key(3), 300)
    net = bn.random_network(jax.random.key(4), 1000, 0.5)
    c = mech.initial_coupling(jax.random.key(5), net, "random", True, 24)

    def proposals(perturbation, exclude):
        return jax.jit(jax.vmap(lambda k: mech.rewire_sensors(k, c, net, perturbation, 1, 6, exclude)))(keys)

    fast = [proposals("distinct_uncoupled", True), proposals("with_replacement", False)]
    monkeypatch.setattr(mech, "_pick", mech._pick_plain)
    plain = [proposals("distinct_uncoupled", True), proposals("with_replacement", False)]
    for a, b in zip(jax.tree.leaves(fast), jax.tree.leaves(plain)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="YNNPACK is XLA's CPU backend")
def test_no_reduction_is_handed_to_ynnpack():
    """bnjax turns XLA's YNNPACK fusions off on import (bnjax/__init__.py), so reductions
    stay in XLA's own loops. With them on, XLA hands YNNPACK the per-tick maximum reading of
    a batch of 1048 robots (the `paper` grid's blocks) and the plain robot-robot rays'
    size-2 dot products; the program text names each such fusion `__ynn_fusion`."""
    p_max = jax.jit(lambda r: r.max(axis=1))
    dot = jax.jit(lambda d, oc: jnp.sum(d[:, :, None] * oc, axis=-1))
    texts = [p_max.lower(jnp.zeros((1048, 24), jnp.float32)).compile().as_text(),
             dot.lower(jnp.zeros((8, 24, 2), jnp.float32), jnp.zeros((8, 24, 16, 2), jnp.float32)).compile().as_text()]
    assert all("reduce(" in t and "__ynn_fusion" not in t for t in texts)
