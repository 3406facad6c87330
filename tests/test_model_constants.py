"""Constants and the reading curve pinned to the numbers of docs/model.md, written here
from the model description, not imported from the code under test."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from bnjax import config as cfg
from bnjax import sensing
from bnjax.constants import FOOTBOT

# docs/model.md, "Foot-bot" and "Proximity sensing"
RADIUS, AXLE, SPEED, DT = 0.085036758, 0.14, 0.05, 0.1
NEAR, A, B, RANGE, THETA = 0.009889556, 0.0100527, 0.000163144, 0.1, 0.1


def test_footbot_constants_are_the_models():
    assert (FOOTBOT.radius, FOOTBOT.axle, FOOTBOT.wheel_speed, FOOTBOT.dt) == (RADIUS, AXLE, SPEED, DT)
    assert (FOOTBOT.near_distance, FOOTBOT.reading_a, FOOTBOT.reading_b) == (NEAR, A, B)
    assert (FOOTBOT.ray_length, FOOTBOT.threshold, FOOTBOT.substeps, FOOTBOT.friction) == (RANGE, THETA, 10, 0.07)
    assert FOOTBOT.num_sensors == 24
    assert FOOTBOT.sensor_angles()[0] == pytest.approx(math.pi / 24)
    assert FOOTBOT.sensor_angles()[23] == pytest.approx(math.pi / 24 + 23 * math.pi / 12)


def test_contact_solver_constants_are_the_models():
    """docs/model.md and MODEL.md, "The dynamics2d solver itself": base mass 1.6 kg, gripper
    0.08 kg of radius 0.01 (float32), contact friction the product of the shapes' u (box
    0.1 x base 0.7 = 0.07, base x base 0.49), drive pivot <= 15 N, gears <= 150 N m, 10
    iterations, contacts remembered 3 substeps, error bias pow(1 - 0.1f, 60) (Chipmunk's,
    the base in float32)."""
    from bnjax.dynamics2d import DYNAMICS2D as D

    assert (D.base_mass, D.base_mass / D.gripper_mass_divisor) == (float(np.float32(1.6)), pytest.approx(0.08))
    assert D.gripper_radius == float(np.float32(0.01)) == 0.009999999776482582
    assert D.box_friction * D.robot_friction == pytest.approx(0.07, rel=1e-12)
    assert D.robot_friction**2 == pytest.approx(0.49, rel=1e-12) and D.robot_friction == 0.7
    assert (D.max_force, D.max_torque, D.iterations, D.persistence) == (15.0, 150.0, 10, 3)
    assert D.error_bias == float(np.float32(1) - np.float32(0.1)) ** 60


@pytest.mark.parametrize("d,expected", [
    (0.0, 1.0), (0.005, 1.0), (0.00988, 1.0),                  # below the near distance: 1
    (0.0099, A / (0.0099 + B)),                                # just above it: ~0.9989
    (0.0149, A / (0.0149 + B)), (0.015, 0.6629694), (0.0151, A / (0.0151 + B)),
    (0.05, 0.2004001), (0.0999, A / (0.0999 + B)), (0.1, 0.1003632),
    (0.1001, 0.0), (math.inf, 0.0),                            # beyond the range: 0
])
def test_reading_curve(d, expected):
    got = float(sensing.reading_from_distance(jnp.float32(d)))
    assert got == pytest.approx(expected, rel=2e-6, abs=1e-7)


def test_reading_curve_is_continuous_nowhere_it_should_not_be():
    # the curve jumps from 1 to a / (near + b) ~ 0.9986 at the near distance, and from ~0.1004 to 0 at the range
    assert A / (NEAR + B) == pytest.approx(0.99995, abs=1e-4)
    assert A / (RANGE + B) == pytest.approx(0.1003632, rel=1e-6)


def test_noise_is_uniform_with_the_models_half_width():
    """Noise on a reading of 0.5: uniform in [0.49, 0.51]: mean 0.5, variance w^2/3, and
    both ends reached (Kolmogorov-Smirnov against U[0.49, 0.51])."""
    import jax
    from scipy.stats import kstest

    r = jnp.full((24,), 0.5, jnp.float32)
    x = np.concatenate([np.asarray(sensing.add_noise(k, r, 0.01)) for k in jax.random.split(jax.random.key(0), 400)])
    assert kstest(x, "uniform", args=(0.49, 0.02)).pvalue > 1e-3
    assert x.min() < 0.4902 and x.max() > 0.5098
    assert np.var(x) == pytest.approx(0.01**2 / 3, rel=0.05)


def test_presets_constants():
    """docs/model.md, "Adaptation": the two presets' numbers."""
    p, a = cfg.preset_values("paper"), cfg.preset_values("authors")
    assert (p["protocol.trials"], p["protocol.ticks"], a["protocol.trials"]) == (120, 1200, 1200)
    assert (p["sensing.noise"], p["sensing.threshold"], p["sensing.saturation"], a["sensing.saturation"]) == \
        (0.01, 0.1, 1.0, 0.9)
    assert (p["mechanism.q_min"], p["mechanism.q_max"], p["network.k"], p["network.output_bias"]) == (1, 6, 3, 0.5)
    assert (p["protocol.initial_best"], a["protocol.initial_best"]) == (-math.inf, 0.0)
    assert p["arena.start"] == (-1.25, 0.0, -90.0)


def test_noise_is_clipped_to_the_unit_interval():
    """A reading of 1 (touching) or 0 (nothing seen) plus noise is clipped to [0, 1]:
    about half the noisy values sit exactly on the bound (binomial 99.9% interval)."""
    import jax
    from scipy.stats import binom

    keys = jax.random.split(jax.random.key(1), 100)
    for level, bound in ((1.0, 1.0), (0.0, 0.0)):
        r = jnp.full((24,), level, jnp.float32)
        x = np.concatenate([np.asarray(sensing.add_noise(k, r, 0.01)) for k in keys])
        assert x.min() >= 0.0 and x.max() <= 1.0
        lo, hi = binom.interval(0.999, x.size, 0.5)
        assert lo <= int((x == bound).sum()) <= hi
