import math

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bnjax import sensing
from bnjax.arena import make_arena, paper_arena
from bnjax.constants import FOOTBOT

R = FOOTBOT.radius


def test_ray_wall_hit_distance():
    arena = paper_arena()
    x, y, h = 1.3, 0.8, 0.0
    d = np.asarray(sensing.hit_distances(jnp.array([x, y]), jnp.float32(h), arena))
    a = math.pi / 24  # sensor 0
    ox = x + R * math.cos(a)
    expected = (1.45 - ox) / math.cos(a)
    assert d[0] == pytest.approx(expected, abs=1e-6)
    # sensor 11 points at pi/24 + 11 pi/12 = 23 pi/24, towards -x: nothing within 0.1
    assert d[11] > 0.1


def test_ray_box_corner():
    # ray from (0, 0) at 45 degrees into a box with lower-left corner (1, 1): enters at the corner
    t = sensing.ray_box(jnp.array([0.0, 0.0]), jnp.array([1.0, 1.0]) / math.sqrt(2), jnp.array([1.0, 1.0]),
                        jnp.array([2.0, 2.0]))
    assert float(t) == pytest.approx(math.sqrt(2), rel=1e-6)
    # slightly above the corner the ray enters the bottom face... a ray parallel to x above the box misses
    t = sensing.ray_box(jnp.array([0.0, 2.5]), jnp.array([1.0, 0.0]), jnp.array([1.0, 1.0]), jnp.array([2.0, 2.0]))
    assert not np.isfinite(float(t))
    # axis-parallel ray inside the slab: hits the near face
    t = sensing.ray_box(jnp.array([0.0, 1.5]), jnp.array([1.0, 0.0]), jnp.array([1.0, 1.0]), jnp.array([2.0, 2.0]))
    assert float(t) == pytest.approx(1.0)


def test_ray_starting_inside_box_sees_nothing():
    t = sensing.ray_box(jnp.array([1.5, 1.5]), jnp.array([1.0, 0.0]), jnp.array([1.0, 1.0]), jnp.array([2.0, 2.0]))
    assert not np.isfinite(float(t))


def test_ray_circle_surface_hit():
    # circle radius 10 at 60 along the ray, 5 off axis: hit at 60 - sqrt(100 - 25)
    t = sensing.ray_circle(jnp.array([0.0, 0.0]), jnp.array([1.0, 0.0]), jnp.array([60.0, 5.0]), jnp.float32(10.0))
    assert float(t) == pytest.approx(60 - math.sqrt(75), rel=1e-6)
    # start inside the circle: no entering hit
    t = sensing.ray_circle(jnp.array([60.0, 0.0]), jnp.array([1.0, 0.0]), jnp.array([60.0, 5.0]), jnp.float32(10.0))
    assert not np.isfinite(float(t))
    # behind the ray
    t = sensing.ray_circle(jnp.array([0.0, 0.0]), jnp.array([-1.0, 0.0]), jnp.array([60.0, 5.0]), jnp.float32(10.0))
    assert not np.isfinite(float(t))
    # the x/y form (the swarm's kernel): the same three cases, the same values
    xy = lambda ox, dx: float(sensing.ray_circle_xy(jnp.float32(ox), jnp.float32(0.0), jnp.float32(dx),
                                                    jnp.float32(0.0), 60.0, 5.0, jnp.float32(10.0)))
    assert xy(0.0, 1.0) == float(sensing.ray_circle(jnp.array([0.0, 0.0]), jnp.array([1.0, 0.0]),
                                                    jnp.array([60.0, 5.0]), jnp.float32(10.0)))
    assert xy(0.0, 1.0) == pytest.approx(60 - math.sqrt(75), rel=1e-6)
    assert not np.isfinite(xy(60.0, 1.0)) and not np.isfinite(xy(0.0, -1.0))


def test_reading_function():
    d = jnp.array([0.005, 0.05, 0.1, 0.1001, jnp.inf])
    r = np.asarray(sensing.reading_from_distance(d))
    assert r[0] == 1.0
    assert r[1] == pytest.approx(0.0100527 / (0.05 + 0.000163144), rel=1e-6)
    assert r[2] == pytest.approx(0.1004, abs=1e-4) and r[2] > FOOTBOT.threshold
    assert r[3] == 0.0 and r[4] == 0.0


def test_reading_near_circle_obstacle():
    arena = make_arena(circles=[(0.0, 0.0, 0.2)])
    # robot at (-0.35, 0) facing +x: sensor 0 at pi/24 off-axis
    x = -0.35
    d = np.asarray(sensing.hit_distances(jnp.array([x, 0.0]), jnp.float32(0.0), arena))
    a = math.pi / 24
    o = np.array([x + R * math.cos(a), R * math.sin(a)])
    u = np.array([math.cos(a), math.sin(a)])
    b = u @ o
    c = o @ o - 0.04
    assert d[0] == pytest.approx(-b - math.sqrt(b * b - c), abs=1e-6)


def test_dual_is_mirror_of_direct():
    r = jnp.linspace(0, 1, 101)
    direct = np.asarray(sensing.binarise(r, False))
    dual = np.asarray(sensing.binarise(r, True))
    assert (direct + dual == 1).all()
    assert direct[10] == 0 and direct[11] == 1  # 0.1 is not above the threshold


@given(x=st.floats(-1.4, 1.4), y=st.floats(-1.4, 1.4), h=st.floats(-math.pi, math.pi), level=st.floats(0, 0.5))
def test_readings_in_unit_interval(x, y, h, level):
    import jax

    r = sensing.readings(jnp.array([x, y]), jnp.float32(h), paper_arena())
    noisy = np.asarray(sensing.add_noise(jax.random.key(0), r, level))
    assert ((noisy >= 0) & (noisy <= 1)).all()
    assert ((np.asarray(r) >= 0) & (np.asarray(r) <= 1)).all()


def test_bad_arena():
    with pytest.raises(ValueError, match="box 0: size"):
        make_arena(boxes=[(0, 0, -1.0, 1.0)])
    with pytest.raises(ValueError, match="circle 0: radius"):
        make_arena(circles=[(0, 0, 0.0)])
    with pytest.raises(ValueError, match="arena sizes must be positive"):
        paper_arena(size=-3.0)


# --------------------------------------------------------------------------- noise streams
def test_default_noise_stream_is_split_then_uniform():
    """'threefry' is exactly the stored results' stream: split the key, uniform draws with the subkey."""
    import jax

    kd = jax.random.key_data(jax.random.key(3))
    r = jnp.linspace(0.0, 1.0, 24, dtype=jnp.float32)
    key, noisy = sensing.noise_step(kd, r, 0.01)
    k2, sub = jax.random.split(jax.random.key(3))
    np.testing.assert_array_equal(np.asarray(key), np.asarray(jax.random.key_data(k2)))
    np.testing.assert_array_equal(np.asarray(noisy), np.asarray(sensing.add_noise(sub, r, 0.01)))


def test_threefry16_stream_is_split_then_half_words():
    """'threefry16': the same split; 12 words from the subkey, each giving two draws (its low half,
    then its high half) u = (h + 1/2) / 2^15 - 1, exactly."""
    import jax

    kd = jax.random.key_data(jax.random.key(5))
    k2, sub = jax.random.split(jax.random.key(5))
    w = np.asarray(jax.random.bits(sub, (12,), jnp.uint32))
    r = jnp.full((24,), 0.5, jnp.float32)
    key, noisy = sensing.noise_step(kd, r, 0.25, "threefry16")
    np.testing.assert_array_equal(np.asarray(key), np.asarray(jax.random.key_data(k2)))
    h = np.stack([w & 0xFFFF, w >> 16], axis=-1).reshape(-1)
    u = (h.astype(np.float64) + 0.5) / 32768 - 1
    np.testing.assert_allclose(np.asarray(noisy), 0.5 + 0.25 * u, rtol=0, atol=1e-7)
    with pytest.raises(ValueError, match="threefry16"):
        sensing.noise_step(kd, r, 0.25, "mt19937")


@pytest.mark.parametrize("stream,m", [("threefry", 24), ("threefry16", 12)])
def test_noise_step_is_its_words_then_the_noise(stream, m):
    """`noise_words` (what `robot.rollout` draws one iteration ahead) gives the next key of
    `jax.random.split` and the subkey's m words of `jax.random.bits`, and `noise_from_words`
    of them gives the readings of the plain path through `jax.random` bit for bit."""
    import jax

    kd = jax.random.key_data(jax.random.key(9))
    r = jnp.linspace(0.0, 1.0, 24, dtype=jnp.float32)
    k2, sub = jax.random.split(jax.random.key(9))
    key, words = sensing.noise_words(kd, 24, stream)
    np.testing.assert_array_equal(np.asarray(key), np.asarray(jax.random.key_data(k2)))
    np.testing.assert_array_equal(np.asarray(words), np.asarray(jax.random.bits(sub, (m,), jnp.uint32)))
    np.testing.assert_array_equal(np.asarray(sensing.noise_from_words(words, r, 0.3, stream)),
                                  np.asarray(sensing.noise_step_plain(kd, r, 0.3, stream)[1]))


def test_threefry16_draws_are_uniform_and_independent():
    """10^4 ticks of the stream (240000 draws): uniform on (-1, 1) by Kolmogorov-Smirnov, the
    two halves of a word and consecutive ticks uncorrelated, every draw inside (-1, 1)."""
    import jax
    from scipy import stats

    def tick(kd, _):
        kd, x = sensing.noise_step(kd, jnp.full((24,), 0.5, jnp.float32), 0.5, "threefry16")
        return kd, (x - 0.5) * 2
    _, u = jax.lax.scan(tick, jax.random.key_data(jax.random.key(0)), None, length=10_000)
    u = np.asarray(u, np.float64)
    assert u.min() > -1 and u.max() < 1
    assert stats.kstest(u.ravel(), stats.uniform(loc=-1, scale=2).cdf).pvalue > 0.01
    for a, b in ((u[:, 0::2], u[:, 1::2]), (u[:-1], u[1:])):
        rho = np.corrcoef(a.ravel(), b.ravel())[0, 1]
        assert abs(rho) < 4 / math.sqrt(a.size)  # 4 standard errors of a zero correlation
    assert abs(u.mean()) < 4 * math.sqrt(1 / 3 / u.size) and abs(u.var() - 1 / 3) < 0.005
