"""The adaptation protocol: static settings of an experiment, and the two presets.

`paper` follows the paper's text, `authors` the authors' released Lua controller
(MODEL.md, "Adaptation: presets"). Every difference between them is a field, so a
controlled comparison changes one field at a time.
"""

from __future__ import annotations

import dataclasses
import math

PERTURBATIONS = ("distinct_uncoupled", "with_replacement")
ACCEPTANCES = ("greater", "greater_equal")
INITIAL_COUPLINGS = ("random", "identity")
START_POSES = ("fixed", "random")


@dataclasses.dataclass(frozen=True)
class Protocol:
    """Static protocol settings (hashable: a jit static argument).

    Attributes:
      trials: E, trials (adaptation epochs) in a life.
      ticks: T, ticks per trial (10 ticks = 1 s).
      initial_coupling: "random" (24 distinct nodes, outputs excluded if
        `exclude_outputs`) or "identity" (sensor s feeds node s).
      perturbation: "distinct_uncoupled": q distinct sensors each move to a random node
        not coupled now; "with_replacement": q times a random sensor moves to a random
        node (duplicates possible).
      q_min, q_max: q ~ U{q_min..q_max} sensors moved per perturbation.
      exclude_outputs: perturbations and random couplings avoid the output nodes.
      acceptance: "greater" (fitness > best) or "greater_equal".
      retest: after an acceptance the next trial tests the same coupling again.
      initial_best: best fitness before the first trial (-inf: trial 1 always accepted).
      saturation: readings above it count as 1 in p_max (1.0: no saturation).
      noise: half-width of the uniform reading noise.
      start_pose: "fixed" (-1.25, 0, -90 deg) or "random" (uniform free pose per replica).
    """

    trials: int = 120
    ticks: int = 1200
    initial_coupling: str = "random"
    perturbation: str = "distinct_uncoupled"
    q_min: int = 1
    q_max: int = 6
    exclude_outputs: bool = True
    acceptance: str = "greater"
    retest: bool = False
    initial_best: float = -math.inf
    saturation: float = 1.0
    noise: float = 0.01
    start_pose: str = "fixed"

    def replace(self, **kw) -> Protocol:
        return dataclasses.replace(self, **kw)


PRESETS: dict[str, Protocol] = {
    "paper": Protocol(),
    "authors": Protocol(
        trials=1200,
        initial_coupling="identity",
        perturbation="with_replacement",
        exclude_outputs=False,
        retest=True,
        initial_best=0.0,
        saturation=0.9,
    ),
}

#: Replicas per grid cell in each preset's full experiment.
PRESET_REPLICAS = {"paper": 1000, "authors": 100}
#: Encodings of each preset's full experiment.
PRESET_ENCODINGS = {"paper": ("direct", "dual"), "authors": ("direct",)}


def preset(name: str, **overrides) -> Protocol:
    """The named preset with some fields replaced."""
    if name not in PRESETS:
        raise ValueError(f"preset = {name!r}; allowed: {sorted(PRESETS)}")
    return PRESETS[name].replace(**overrides)
