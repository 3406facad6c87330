"""Library calls refuse bad arguments eagerly, naming the argument (nothing returns garbage)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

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
