"""The `bnjax` command line: run, resume and report experiments."""

from __future__ import annotations

import argparse
import os
import sys
import time

HELP = """bnjax: online sensor adaptation of Boolean-network-controlled foot-bots (Braccini, Roli & Kauffman).

commands:
  run CONFIG --out DIR   validate the TOML config, then run every grid cell (n x bias x encoding x
                         replica), checkpointing DIR after every chunk of epochs; writes DIR/config.toml,
                         metadata.json, results.csv (one row per replica), history.npz, final.npz
  resume DIR             continue a killed or stopped run from its last checkpoint; the result is
                         bit-identical to an uninterrupted run (a changed config is refused)
  report DIR [--out D]   figures (boxplots, best-so-far curves, trajectories, a GIF) and statistics
                         (medians, quartiles, fraction > 0.7, pairwise rank-sum tests) of a finished or
                         partial run, into DIR/report/ by default
"""


def _use_all_cores() -> None:
    """On CPU, XLA runs one program on about one core; the runner shards replicas over
    devices, so the CLI exposes one host device per core (BNJAX_CPU_DEVICES overrides).
    Results do not depend on the device count (tests/test_cli.py). Must run before JAX
    starts its backend."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        count = int(os.environ.get("BNJAX_CPU_DEVICES", os.cpu_count() or 1))
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="bnjax", description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run", help="run an experiment from a TOML config")
    p_run.add_argument("config", help="TOML config (see configs/)")
    p_run.add_argument("--out", required=True, help="run directory to create")
    p_run.add_argument("--replicas", type=int, default=None,
                       help="run only replicas 0..N-1 of every cell (the same numbers as in the full grid)")
    p_run.add_argument("--no-progress", action="store_true", help="no progress bar")
    p_res = sub.add_parser("resume", help="resume a run directory from its last checkpoint")
    p_res.add_argument("dir")
    p_res.add_argument("--no-progress", action="store_true")
    p_rep = sub.add_parser("report", help="figures and statistics of a run directory")
    p_rep.add_argument("dir")
    p_rep.add_argument("--out", default=None, help="where to write (default DIR/report)")
    p_rep.add_argument("--no-gif", action="store_true", help="skip the animated GIF")
    args = parser.parse_args(argv)
    _use_all_cores()

    from bnjax import config as cfg

    try:
        if args.command == "run":
            exp = cfg.load(args.config, replicas=args.replicas)  # validation before any compute
            from bnjax.runner import Run

            t = time.perf_counter()
            run = Run.create(exp, args.out)
            run.execute(progress=not args.no_progress)
            print(f"finished {exp.name}: {exp.robot_steps:.3g} robot-steps in {time.perf_counter() - t:.1f} s -> {args.out}")
        elif args.command == "resume":
            from bnjax.runner import Run

            run = Run.open(args.dir)
            print(f"resuming {run.exp.name} at epoch {run.epoch}/{run.protocol.trials}")
            run.execute(progress=not args.no_progress)
        elif args.command == "report":
            from bnjax.report import report

            paths = report(args.dir, args.out, gif=not args.no_gif)
            print("wrote:\n  " + "\n  ".join(str(p) for p in paths))
    except (cfg.ConfigError, FileExistsError, FileNotFoundError, ValueError) as e:
        print(f"bnjax {args.command}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
