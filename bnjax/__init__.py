"""bnjax: batched JAX simulation of Boolean-network-controlled foot-bots adapting online.

Determinism on CPU: XLA's CPU compiler contracts a*b + c into fused multiply-adds
wherever its fusion decisions allow, and those decisions depend on the batch shape, so
the same robot can round differently in a batch of 1 and a batch of 8 (measured: a
1-ulp difference in a heading's compensation term at tick 41 that became a different
fitness value later). bnjax therefore caps XLA's CPU instruction set at AVX (no FMA
instructions) unless XLA_FLAGS already sets `--xla_cpu_max_isa` or BNJAX_CPU_FMA=1.
bnjax also turns off XLA's YNNPACK fusions (`--xla_cpu_experimental_ynn_fusion_type=`)
unless XLA_FLAGS already sets that flag, BNJAX_CPU_FMA=1 or BNJAX_CPU_YNN=1. XLA hands
some reductions to YNNPACK, a library that picks its own kernels for the CPU it finds,
whatever the ISA cap says, and only from some array size on: its sum of two products is
a fused multiply-add, so a replica's numbers could depend on its batch's size. With
YNNPACK off, every grid checked gave the same histories as before, and the analysis
measures differ in their last digits (README, "YNNPACK fusions"; BNJAX_CPU_YNN=1
reproduces the older ones).
The flags must be in place before JAX initialises its CPU backend: import bnjax before
running any JAX computation. They have no effect on GPUs.
"""

import os as _os

if _os.environ.get("BNJAX_CPU_FMA", "0") != "1":
    _flags = _os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_max_isa" not in _flags:
        _flags += " --xla_cpu_max_isa=AVX"
    if "xla_cpu_experimental_ynn_fusion_type" not in _flags and _os.environ.get("BNJAX_CPU_YNN", "0") != "1":
        _flags += " --xla_cpu_experimental_ynn_fusion_type="
    _os.environ["XLA_FLAGS"] = _flags.strip()

__version__ = "0.1.0"

from bnjax import analysis, blocks, distributed, dynamics2d, export, swarm, threefry
from bnjax.acceptance import Acceptance
from bnjax.adaptation import Life, Trial, decide, epoch, init_life, live, live_batch, trial_params
from bnjax.arena import Arena, box_depth, make_arena, paper_arena, with_circles
from bnjax.config import ConfigError, Experiment
from bnjax.config import load as load_config
from bnjax.constants import FOOTBOT, FootBot
from bnjax.grid import GridRun, Program, arena_of, make_batch, program_of, replica_keys, run_grid
from bnjax.mechanisms import Functions, Inputs, InputsOutputs, Outputs, Structure, initial_coupling, rewire_sensors
from bnjax.network import BooleanNetwork, load_network, random_network, save_network, to_bnet, update
from bnjax.physics import physics_tick
from bnjax.protocol import Protocol
from bnjax.robot import START_POSE, Params, SolverState, State, Tick, init_state, make_params, rollout, tick, trial
from bnjax.sensing import (NOISE_STREAMS, add_noise, binarise, hit_distances, noise_from_words, noise_step, noise_words,
                            ray_box, ray_circle, readings)
from bnjax.sharding import per_device, shard
from bnjax.swarm import SwarmLife, SwarmState, SwarmTrial

#: Environment switches read at import, each "0" (the default) or "1"; any other value is
#: read as "0" with a warning (and the CLI refuses it: `bnjax.cli`).
CPU_SWITCHES = ("BNJAX_CPU_FMA", "BNJAX_CPU_YNN")


def _bad_switches() -> list[str]:
    """Messages for the CPU_SWITCHES set to a value other than 0 or 1."""
    return [f"{k} = {_os.environ[k]!r}: must be 0 or 1 (unset: 0)" for k in CPU_SWITCHES
            if _os.environ.get(k, "0") not in ("0", "1")]


_bad = _bad_switches()
if _bad:
    import warnings as _warnings

    _warnings.warn("; ".join(_bad) + "; read as 0", stacklevel=2)


__all__ = [
    "FOOTBOT",
    "NOISE_STREAMS",
    "START_POSE",
    "Acceptance",
    "Arena",
    "BooleanNetwork",
    "ConfigError",
    "Experiment",
    "FootBot",
    "Functions",
    "GridRun",
    "Inputs",
    "InputsOutputs",
    "Life",
    "Outputs",
    "Params",
    "Program",
    "Protocol",
    "SolverState",
    "State",
    "Structure",
    "SwarmLife",
    "SwarmState",
    "SwarmTrial",
    "Tick",
    "Trial",
    "add_noise",
    "analysis",
    "blocks",
    "distributed",
    "dynamics2d",
    "arena_of",
    "binarise",
    "box_depth",
    "decide",
    "epoch",
    "export",
    "hit_distances",
    "init_life",
    "init_state",
    "initial_coupling",
    "live",
    "live_batch",
    "load_config",
    "load_network",
    "make_arena",
    "make_batch",
    "make_params",
    "noise_step",
    "noise_words",
    "noise_from_words",
    "paper_arena",
    "per_device",
    "physics_tick",
    "program_of",
    "random_network",
    "ray_box",
    "ray_circle",
    "readings",
    "replica_keys",
    "rewire_sensors",
    "rollout",
    "run_grid",
    "save_network",
    "shard",
    "swarm",
    "threefry",
    "tick",
    "to_bnet",
    "trial",
    "trial_params",
    "update",
    "with_circles",
]
