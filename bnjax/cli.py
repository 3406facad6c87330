"""The `bnjax` command line: run, resume and report experiments."""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import sys
import time

HELP = """bnjax: online adaptation of Boolean-network-controlled foot-bots (Braccini, Roli & Kauffman).

commands:
  run CONFIG --out DIR   validate the TOML config, then run every grid cell (the product of its swept
                         fields x replicas), checkpointing DIR after every chunk of epochs; writes
                         DIR/config.toml, metadata.json, results.csv (one row per replica), history.npz,
                         final.npz. DIR must be new or empty.
  resume DIR             continue a killed or stopped run from its last readable checkpoint; the result is
                         bit-identical to an uninterrupted run (a changed config is refused); on a finished
                         run it computes nothing and writes results.csv, history.npz and final.npz again
  export DIR --replica R --out D
                         an ARGoS experiment (.argos), a Lua controller embedding the robot (network,
                         coupling, node values; fixed or --mode adapt) and a README, per replica
                         (several robots per arena: the row's whole arena, one controller per robot)
  import-log EXPORT [--log F]
                         compare the log the exported controller wrote in ARGoS with bnjax's rollout
                         from the same start, tick by tick (first divergent tick, bits, fitness, pose);
                         a --mode adapt log is replayed with the couplings (tables, outputs, links) it
                         chose, trial by trial, and its accept/reject decisions are checked against its
                         protocol
  analyse DIR [--out D]  replay the best coupling of every replica of a finished run and measure it
                         (sensitivity, Derrida slopes, attractors, closed-loop sensitivity, overwrites,
                         information of the wheel, state and sensor streams, integrated information):
                         analysis.csv, analysis.json and figures in DIR/analysis; resumable
  report DIR [--out D]   figures (boxplots against the swept fields, best-so-far curves, best-trial
                         trajectories in the run's own arena, a GIF) and statistics (medians, quartiles,
                         fraction > 0.7, pairwise rank-sum tests) of a finished or partial run

exit codes: 0 done, 1 a difference found (import-log: the logs diverge, or a trial end breaks the protocol;
analyse: a replay misses its stored fitness) or an unexpected error (with Python's traceback), 2 bad input
(the message names it), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM)
"""


class Terminated(Exception):
    """SIGTERM received."""


def _use_all_cores() -> None:
    """On CPU, XLA runs one program on about one core; the runner shards replicas over
    devices, so the CLI exposes one host device per core (BNJAX_CPU_DEVICES overrides).
    Results do not depend on the device count (tests/test_cli.py). Must run before JAX
    starts its backend. Refuses (ValueError) BNJAX_CPU_FMA / BNJAX_CPU_YNN other than 0
    or 1, which the library only warns about."""
    import bnjax

    bad = bnjax._bad_switches()
    if bad:
        raise ValueError("; ".join(bad))
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        raw = os.environ.get("BNJAX_CPU_DEVICES")
        if raw is None:  # the cores this process may use (a SLURM task's, a taskset's), else all
            count = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        else:
            try:
                count = int(raw)
            except ValueError:
                count = 0
            if not 1 <= count <= 1024:
                raise ValueError(f"BNJAX_CPU_DEVICES = {raw!r}: must be an integer in [1, 1024] (host devices)")
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()


#: Signals received, in order. The handlers raise at once (the current chunk is dropped,
#: the last checkpoint is intact); the runner also checks this list after every
#: checkpoint, so a signal whose exception some library code caught and dropped still
#: stops the run at the next chunk boundary instead of being lost.
_RECEIVED: list[int] = []


def _on_sigterm(signum, frame):
    _RECEIVED.append(signum)
    raise Terminated()


def _on_sigint(signum, frame):
    _RECEIVED.append(signum)
    raise KeyboardInterrupt()


def _pending_stop():
    """The exception of the first signal received, or None (see `_RECEIVED`)."""
    if not _RECEIVED:
        return None
    return KeyboardInterrupt() if _RECEIVED[0] == signal.SIGINT else Terminated()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="bnjax", description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"bnjax {_versions()}")
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run", help="run an experiment from a TOML config")
    p_run.add_argument("config", help="TOML config (see configs/)")
    p_run.add_argument("--out", required=True, help="run directory to create (new or empty)")
    p_run.add_argument("--replicas", type=int, default=None,
                       help="run only replicas 0..N-1 of every cell (the same numbers as in the full grid)")
    p_run.add_argument("--no-progress", action="store_true", help="no progress bar")
    p_res = sub.add_parser("resume", help="resume a run directory from its last checkpoint")
    p_res.add_argument("dir")
    p_res.add_argument("--restart", action="store_true",
                       help="start again from epoch 0 when the checkpoints are gone")
    p_res.add_argument("--no-progress", action="store_true")
    p_res.add_argument("--allow-jax-change", action="store_true",
                       help="resume although the run was started under another JAX version or, on the CPU, other "
                            "XLA CPU flags (recorded in metadata.json; the numbers may then differ from an "
                            "uninterrupted run)")
    for p in (p_run, p_res):
        g = p.add_argument_group("several processes (jax.distributed; see README, 'Several processes')")
        g.add_argument("--processes", type=int, default=None,
                       help="process count of the run (default BNJAX_PROCESSES, else 1); every process runs its "
                            "share of the replicas, the results are the same as one process's")
        g.add_argument("--process-id", type=int, default=None, help="this process's index in [0, processes) "
                       "(default BNJAX_PROCESS_ID)")
        g.add_argument("--coordinator", default=None,
                       help="host:port that process 0 serves and every process reaches (default BNJAX_COORDINATOR)")
        g.add_argument("--distributed", action="store_true",
                       help="take processes, index and coordinator from the cluster (JAX's detection: SLURM, "
                            "Open MPI, ...)")
        g.add_argument("--timeout", type=int, default=None,
                       help="seconds (a whole number in [1, 86400]) to wait for the coordinator and the other "
                            "processes before giving up, at the start and while they build their shares (default 60)")
    p_exp = sub.add_parser("export", help="export replicas of a finished run to ARGoS (.argos + Lua)")
    p_exp.add_argument("dir")
    p_exp.add_argument("--replica", required=True,
                       help="history rows (0-based, as in results.csv: '12', '3,7' or ranges '0-9,20'), "
                            "'best:N,BIAS,ENC' / 'median:N,BIAS,ENC' for the best or median replica of a cell, or "
                            "'cell:N,BIAS,ENC' for all its replicas")
    p_exp.add_argument("--out", required=True, help="export directory (one subdirectory per replica, rowR, or per arena of "
                       "several robots, arenaFIRST-LAST)")
    p_exp.add_argument("--trial", choices=["best", "last"], default="best", help="which trial's robot to export")
    p_exp.add_argument("--mode", choices=["fixed", "adapt"], default="fixed",
                       help="run the fixed coupling, or go on adapting with the run's protocol")
    p_exp.add_argument("--noise", type=float, default=None,
                       help="reading noise for ARGoS (default: the run's; 0 gives exact import-log comparisons)")
    p_exp.add_argument("--random", choices=["math", "argos"], default="math",
                       help="--mode adapt's random draws: Lua's math.random, as the authors' controller (under "
                            "ARGoS's Lua 5.3 one generator for the process that every run starts alike), or "
                            "argos: each robot's own robot.random, seeded from the experiment's random_seed")
    p_exp.add_argument("--argos-seed", type=int, default=None,
                       help="ARGoS's random_seed in experiment.argos (its reading noise; --random argos's draws), "
                            "in [1, 2^32); default: none, ARGoS seeds from the clock (as it does for 0)")
    p_imp = sub.add_parser("import-log", help="compare an ARGoS log of an exported robot with bnjax")
    p_imp.add_argument("export_dir", help="one replica's (or one arena's) export directory (holding export.json)")
    p_imp.add_argument("--log", default=None, help="the log file (default: EXPORT_DIR/bn_log.csv); for an arena "
                       "export, the directory holding its robots' logs bn_log_0.csv, ... (default: EXPORT_DIR)")
    p_rep = sub.add_parser("report", help="figures and statistics of a run directory")
    p_rep.add_argument("dir")
    p_rep.add_argument("--out", default=None, help="where to write (default DIR/report): a new or empty directory, or "
                       "an earlier report's")
    p_rep.add_argument("--no-gif", action="store_true", help="skip the animated GIF")
    p_an = sub.add_parser("analyse", help="measure the best coupling of every replica of a finished run")
    p_an.add_argument("dir")
    p_an.add_argument("--out", default=None, help="where to write (default DIR/analysis); rerun to resume")
    p_an.add_argument("--rows", default=None,
                      help="history rows ('3,7' or ranges '0-9,20'), 'best:N,BIAS,ENC', 'median:N,BIAS,ENC' or "
                           "'cell:N,BIAS,ENC' (all replicas of a cell) (default: all)")
    p_an.add_argument("--trials", type=int, default=1,
                      help="consecutive trials replayed with the best coupling (trial 1 is the best trial)")
    p_an.add_argument("--history", type=int, default=2, help="history length k of the information measures")
    p_an.add_argument("--estimator", choices=["miller-madow", "plugin"], default="miller-madow")
    p_an.add_argument("--surrogates", type=int, default=0, help="shuffled surrogates per information measure")
    p_an.add_argument("--internal-nodes", type=int, default=None,
                      help="nodes of the integrated information (default: the largest of 4, 3, 2 the data allow)")
    p_an.add_argument("--derrida-samples", type=int, default=1000, help="pairs per distance of the Derrida maps")
    p_an.add_argument("--attractor-starts", type=int, default=100, help="random starts of the attractor search")
    p_an.add_argument("--max-steps", type=int, default=10_000, help="step cap of the attractor search")
    p_an.add_argument("--batch", type=int, default=8,
                      help="replicas per vmapped call and per partial write (a compared setting: a resume keeps it)")
    p_an.add_argument("--strict", action="store_true",
                      help="refuse, instead of writing NaN and a reason, when a replica's data are too few for a "
                           "measure")
    p_an.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        _use_all_cores()
    except ValueError as e:
        print(f"bnjax {args.command}: error: {e}", file=sys.stderr)
        return 2

    from bnjax import config as cfg
    from bnjax import distributed
    from bnjax.checkpoint import CheckpointError
    from bnjax.rundir import RunDirError

    if args.command in ("run", "resume"):
        try:  # before any JAX computation
            distributed.initialize(args.processes, args.process_id, args.coordinator,
                                   args.timeout if args.timeout is not None else distributed.DEFAULT_TIMEOUT_S,
                                   cluster=args.distributed)
        except distributed.DistributedError as e:
            print(f"bnjax {args.command}: error: {e}", file=sys.stderr)
            return 2

    signal.signal(signal.SIGTERM, _on_sigterm)
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _on_sigint)
    _RECEIVED.clear()
    run = None
    try:
        if args.command == "run":
            exp = cfg.load(args.config, replicas=args.replicas)  # validation before any compute
            from bnjax.runner import Run, check_plan

            check_plan(exp)
            t = time.perf_counter()
            run = Run.create(exp, args.out)
            run.execute(progress=not args.no_progress, on_eta=_print_eta, pending_stop=_pending_stop)
            print(f"{_who()}finished {exp.name}: {exp.robot_steps:.3g} robot-steps in "
                  f"{time.perf_counter() - t:.1f} s -> {args.out}")
        elif args.command == "resume":
            from bnjax.runner import Run

            run = Run.open(args.dir, restart=args.restart, allow_jax_change=args.allow_jax_change)
            if run.epoch >= run.grid.trials:
                print(f"{_who()}{run.exp.name} is finished (epoch {run.epoch}/{run.grid.trials}): nothing is left to "
                      "run; its results are written from the last checkpoint")
            else:
                print(f"{_who()}resuming {run.exp.name} at epoch {run.epoch}/{run.grid.trials}")
            run.execute(progress=not args.no_progress, pending_stop=_pending_stop)
        elif args.command == "export":
            from bnjax import export, rundir

            _, hist, _ = rundir.load(args.dir)
            rows = export.pick_rows(hist, args.replica)
            for d in export.export_run(args.dir, rows, args.out, trial=args.trial, mode=args.mode, noise=args.noise,
                                       random=args.random, argos_seed=args.argos_seed):
                m = json.loads((d / export.EXPORT_INFO).read_text()).get("robots", 1)
                lua = (export.CONTROLLER_FILE if m == 1 else
                       f"{export.robot_file(export.CONTROLLER_FILE, 0)} .. {export.robot_file(export.CONTROLLER_FILE, m - 1)}"
                       f" ({m} robots of one arena)")
                print(f"wrote {d}: {export.EXPERIMENT_FILE}, {lua}, {export.README_FILE} (run: cd {shlex.quote(str(d))} "
                      f"&& argos3 -c {export.EXPERIMENT_FILE})")
        elif args.command == "import-log":
            from bnjax import export

            cmp = export.import_log(args.export_dir, args.log)
            print(cmp.summary())
            return 0 if cmp.ok else 1
        elif args.command == "analyse":
            from bnjax.analyse import ReplayMismatch, analyse_run

            try:
                paths = analyse_run(args.dir, args.out, rows=args.rows, trials=args.trials, history=args.history,
                                    estimator=args.estimator, surrogates=args.surrogates,
                                    internal_nodes=args.internal_nodes, derrida_samples=args.derrida_samples,
                                    attractor_starts=args.attractor_starts, max_steps=args.max_steps,
                                    batch=args.batch, strict=args.strict, progress=not args.no_progress)
            except ReplayMismatch as e:
                print(f"bnjax analyse: replay error: {e}", file=sys.stderr)
                return 1
            except (KeyboardInterrupt, Terminated):
                print("bnjax analyse: the rows done so far are kept; the same command continues", file=sys.stderr)
                raise
            print("wrote:\n  " + "\n  ".join(str(p) for p in paths))
        elif args.command == "report":
            from bnjax.report import report
            from bnjax.rundir import Lock

            with Lock(args.dir, "report"):
                paths = report(args.dir, args.out, gif=not args.no_gif)
            print("wrote:\n  " + "\n  ".join(str(p) for p in paths))
    except (KeyboardInterrupt, Terminated) as e:
        code = 130 if isinstance(e, KeyboardInterrupt) else 143
        what = "interrupted" if code == 130 else "terminated"
        if run is not None:
            d = run.out
            print(f"bnjax {args.command}: {what} at epoch {run.epoch}/{run.grid.trials}; the last checkpoint is "
                  f"intact: continue with `bnjax resume {shlex.quote(str(d))}`", file=sys.stderr)
        else:
            print(f"bnjax {args.command}: {what}", file=sys.stderr)
        return code
    except (cfg.ConfigError, RunDirError, CheckpointError, distributed.DistributedError, FileExistsError,
            FileNotFoundError, ValueError) as e:
        print(f"bnjax {args.command}: error: {e}", file=sys.stderr)
        return 2
    finally:
        if run is not None:
            run.close()
    return 0


def _versions() -> str:
    """'0.1.0 (JAX 0.10.2, jaxlib 0.10.2)': what a bug report needs, without importing JAX."""
    from importlib import metadata

    from bnjax import __version__

    def v(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "not installed"

    return f"{__version__} (JAX {v('jax')}, jaxlib {v('jaxlib')})"


def _who() -> str:
    """'' for one process, else 'process I of N: '."""
    import jax

    return "" if jax.process_count() == 1 else f"process {jax.process_index()} of {jax.process_count()}: "


def _print_eta(planned: int, seconds_left: float) -> None:
    print(f"planned {planned:.3g} robot-steps; about {seconds_left / 60:.1f} min left at the first chunk's speed",
          file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
