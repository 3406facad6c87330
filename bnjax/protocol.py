"""The static settings of an adaptation experiment (what fixes a program's control flow).

`Protocol` is hashable: a jit static argument. The numbers a grid may vary inside one
program (bias, noise, threshold, saturation, wheel speed, initial best, temperature) are
not here: they are arrays in `robot.Params` and `adaptation.Life`. The presets `paper`
and `authors` (MODEL.md, "Adaptation: presets") are config values: `bnjax.config.PRESETS`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from bnjax.acceptance import Acceptance
from bnjax.mechanisms import Inputs
from bnjax.robot import PHYSICS, START_POSE

START_POSES = ("fixed", "random")
INITIAL_COUPLINGS = ("random", "identity")


def _finite_pose(q) -> bool:
    try:
        a = np.asarray(q, np.float64)
    except (TypeError, ValueError):
        return False
    return a.shape == (3,) and bool(np.isfinite(a).all())


def check_interface(name: str, obj, methods: tuple, what: str) -> None:
    """Raise ValueError unless `obj` has every one of `methods` (callable) and can be
    hashed (it is part of a static jit argument: a frozen dataclass, say)."""
    for m in methods:
        if not callable(getattr(obj, m, None)):
            raise ValueError(f"{name} = {obj!r}: {what} needs the method{'s' * (len(methods) > 1)} {', '.join(methods)} "
                             f"(README, 'Mechanisms and acceptance'); it has no {m}")
    try:
        hash(obj)
    except TypeError:
        raise ValueError(f"{name} = {obj!r}: {what} must be hashable (a frozen dataclass, say): it is part of "
                         f"the static protocol that jit compiles for") from None


@dataclasses.dataclass(frozen=True)
class Protocol:
    """Static protocol settings.

    Attributes:
      trials: E, trials (adaptation epochs) in a life (used by `grid.run_grid`).
      ticks: T, ticks per trial (10 ticks = 1 s).
      mechanism: what a proposal changes (`bnjax.mechanisms`), e.g. `Inputs()`.
      acceptance: `bnjax.acceptance.Acceptance` (rule and temperature schedule).
      retest: after an acceptance the next trial tests the same genome again.
      initial_coupling: "random" (S distinct random nodes, outputs excluded if
        `coupling_excludes_outputs`) or "identity" (sensor s feeds node s).
      coupling_excludes_outputs: the random initial coupling avoids the output nodes.
      start_pose: "fixed" (`start`) or "random" (uniform free pose per replica).
      start: (x, y, heading) of the fixed start pose (m, m, rad).
      physics: the robot's body, "rule" (MODEL.md's velocity rule) or "dynamics2d"
        (ARGoS's contact solver); `adaptation.init_life` makes the matching
        `robot.State` / `robot.SolverState`, which the tick follows.
      robots: M, robots per arena; M > 1 runs `bnjax.swarm` and needs physics
        "dynamics2d" (the velocity rule does not model robots pushing robots).
      starts: M > 1 with start_pose "fixed": the robots' start poses ((x, y, heading)
        per robot, m, m, rad).
    """

    trials: int = 120
    ticks: int = 1200
    mechanism: Any = Inputs()
    acceptance: Acceptance = Acceptance()
    retest: bool = False
    initial_coupling: str = "random"
    coupling_excludes_outputs: bool = True
    start_pose: str = "fixed"
    start: tuple = START_POSE
    physics: str = "rule"
    robots: int = 1
    starts: tuple = ()

    def __post_init__(self):
        check_interface("mechanism", self.mechanism, ("init", "propose", "apply"), "a mechanism (bnjax.mechanisms)")
        check_interface("acceptance", self.acceptance, ("accept",), "an acceptance (bnjax.acceptance.Acceptance)")
        if not hasattr(self.acceptance, "needs_key"):
            raise ValueError(f"acceptance = {self.acceptance!r}: an acceptance (bnjax.acceptance.Acceptance) needs "
                             f"the attribute needs_key (whether accept draws a random number); it has none")
        for name, value, allowed in (("initial_coupling", self.initial_coupling, INITIAL_COUPLINGS),
                                     ("start_pose", self.start_pose, START_POSES),
                                     ("physics", self.physics, PHYSICS)):
            if value not in allowed:
                raise ValueError(f"{name} = {value!r}: allowed values are {list(allowed)}")
        for name in ("trials", "ticks"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} = {v!r}: must be an integer >= 1")
        if isinstance(self.robots, bool) or not isinstance(self.robots, int) or self.robots < 1:
            raise ValueError(f"robots = {self.robots!r}: must be an integer >= 1")
        if self.robots > 1 and self.physics != "dynamics2d":
            raise ValueError(f"robots = {self.robots} needs physics = 'dynamics2d' (the velocity rule does not "
                             f"model robots pushing robots; docs/model.md, 'Several robots in one arena'), not {self.physics!r}")
        for name, poses in (("start", (self.start,)), ("starts", self.starts)):
            for i, q in enumerate(poses):
                label = name if name == "start" else f"starts[{i}]"
                if not _finite_pose(q):
                    raise ValueError(f"{label} = {q!r}: must be (x, y, heading), three finite numbers (m, m, rad)")
        if self.robots > 1 and self.start_pose == "fixed" and len(self.starts) != self.robots:
            raise ValueError(f"robots = {self.robots} with start_pose 'fixed' needs {self.robots} start poses "
                             f"in starts, got {len(self.starts)}")

    def replace(self, **kw) -> Protocol:
        return dataclasses.replace(self, **kw)
