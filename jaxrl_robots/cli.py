"""`jaxrl-robots train | eval`: the command line.

    jaxrl-robots train CONFIG [--set section.field=value ...] [--out RUN_DIR]
    jaxrl-robots train --resume RUN_DIR
    jaxrl-robots eval RUN_DIR [--episodes N] [--seed S]

Bad input (unknown field, wrong type, value out of range, a corrupt checkpoint) prints one line
naming the problem and exits with status 2, leaving no run directory behind.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from jaxrl_robots.checkpoint import CheckpointError
from jaxrl_robots.config import ConfigError

DEFAULT_EXPERIMENT = Path(__file__).resolve().parent.parent / "experiments" / "panda_ddqn.toml"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxrl-robots", description="Train robot controllers with RL in JAX.")
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser("train", help="train a run from an experiment TOML, or resume one")
    train.add_argument("config", nargs="?", help="experiment TOML (default: experiments/panda_ddqn.toml)")
    train.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                       help="override a config field; repeatable")
    train.add_argument("--out", help="run directory (default: runs/<experiment>-<time>)")
    train.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR from its last checkpoint")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--eval", action="store_true", help="after training, print the greedy evaluation")

    ev = sub.add_parser("eval", help="greedy evaluation of a run or results directory")
    ev.add_argument("run_dir")
    ev.add_argument("--episodes", type=int, help="consecutive episodes (default: the config's eval.episodes)")
    ev.add_argument("--seed", type=int, help="evaluation seed (default: train.seed + eval.seed_offset)")
    return parser


def _train(args) -> int:
    from jaxrl_robots import config, run

    if args.resume:
        if args.config or args.overrides:
            raise ConfigError("--resume takes the config from the run directory; drop CONFIG and --set")
        summary = run.train(None, args.resume, resume=True, progress=not args.no_progress)
        run_dir = Path(args.resume)
    else:
        path = Path(args.config) if args.config else DEFAULT_EXPERIMENT
        cfg = config.load(path, args.overrides)
        run_dir = Path(args.out) if args.out else Path("runs") / f"{path.stem}-{time.strftime('%Y%m%d-%H%M%S')}"
        summary = run.train(cfg, run_dir, progress=not args.no_progress)
    print(json.dumps(summary, indent=2))
    if args.eval:
        print(json.dumps(run.evaluate(run_dir), indent=2))
    return 0


def _eval(args) -> int:
    from jaxrl_robots import run

    if args.episodes is not None and args.episodes < 1:
        raise ConfigError(f"--episodes = {args.episodes}: must be >= 1")
    print(json.dumps(run.evaluate(args.run_dir, args.episodes, args.seed), indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from jaxrl_robots.run import Interrupted

    try:
        return {"train": _train, "eval": _eval}[args.command](args)
    except (ConfigError, CheckpointError) as err:
        print(f"jaxrl-robots: error: {err}", file=sys.stderr)
        return 2
    except Interrupted as stop:
        print(f"jaxrl-robots: {stop}", file=sys.stderr)
        return stop.exit_code


if __name__ == "__main__":
    sys.exit(main())
