"""`jaxrl-robots train | eval | sweep | export`: the command line.

    jaxrl-robots train CONFIG [--set section.field=value ...] [--out RUN_DIR]
    jaxrl-robots train --resume RUN_DIR
    jaxrl-robots eval RUN_DIR [--episodes N] [--seed S]
    jaxrl-robots sweep CONFIG --seeds K [--grid section.field=v1,v2,... ...] [--set ...] [--out DIR]
                       [--coordinator HOST:PORT --num-processes P --process-id I [--timeout S]]
    jaxrl-robots sweep --resume DIR
    jaxrl-robots export RUN_DIR --out POLICY.npz
    jaxrl-robots render RUN_DIR [--episodes N] [--seed S] [--out FILE.mp4|.gif] [--width W --height H]
    jaxrl-robots plot RUN_DIR [RUN_DIR ...] --out FILE.png

    jaxrl-robots --version

CONFIG is a path, or the name of a file in ./experiments (`train cartpole_dqn` reads
experiments/cartpole_dqn.toml); without one, experiments/panda_reach.toml of the current directory.
stdout carries exactly one JSON document per command (`train --eval`: one object with `run_dir`,
`summary` and `eval`; `sweep`: its table); everything else (progress, notes, errors) goes to stderr.
Every failure is one line on stderr, no traceback, and its exit status says what kind:
    0    done
    2    bad input: unknown field, wrong type, value out of range, too large for the device's
         memory, a corrupt checkpoint, a run directory in use by another process; nothing written
    3    non-finite: the run diverged (NaN or inf in its loss, params or optimiser state; the last
         finite checkpoint and policy are kept and summary.json says where), or a policy holds NaN
    4    I/O: the run directory or output cannot be written (no such folder, read-only, no space
         left); no temporary file is left and the previous checkpoint is intact
    130  SIGINT, 143 SIGTERM: after the chunk in progress and its checkpoint, or at once (leaving no
         run directory) before the first chunk

`train`, `sweep` and `eval` keep every program they compile in a persistent compilation cache and
load it from there when the same program compiles again (another run of the same config, a
`--resume`, a sweep of other seeds). The cache is, first that applies: none with `--no-cache`;
`--cache-dir DIR`; the environment variable JAXRL_ROBOTS_CACHE_DIR (empty or "off": none); JAX's
own `jax_compilation_cache_dir` where already set (JAX_COMPILATION_CACHE_DIR); else
$XDG_CACHE_HOME/jaxrl-robots/xla, by default ~/.cache/jaxrl-robots/xla. JAX's cache key covers the
program, the jax and XLA versions and the devices, so a changed config or a jax upgrade compiles
afresh; deleting the folder is always safe. After compiling, a run prints one line on stderr
(`compiled 4 programs in T s (4 from the cache)`) and summary.json keeps the seconds and the
cache hit of each program under `compile`.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import importlib.metadata
import json
import logging
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

# Nothing here imports jax at module level: `main` installs its signal handlers first.
from jaxrl_robots.config import ConfigError

# The compilation cache's folder, or empty or "off" for none (`cache_dir`).
CACHE_ENV = "JAXRL_ROBOTS_CACHE_DIR"
CACHED_COMMANDS = ("train", "sweep", "eval")
# Relative to the current directory: an installed package's own folder is no place for experiments.
EXPERIMENTS_DIR = Path("experiments")
DEFAULT_EXPERIMENT = EXPERIMENTS_DIR / "panda_reach.toml"


def version() -> str:
    try:
        return importlib.metadata.version("jaxrl-robots")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


def resolve_config(name: str | None) -> Path:
    """The experiment TOML that CONFIG names: a path as given, else experiments/NAME(.toml) of the
    current directory; ConfigError listing the experiments there when neither exists."""
    if name is None:
        path = DEFAULT_EXPERIMENT
    else:
        path = Path(name)
        for candidate in (path, EXPERIMENTS_DIR / path, EXPERIMENTS_DIR / f"{name}.toml"):
            if candidate.is_file():
                return candidate
    if path.is_file():
        return path
    known = sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.toml")) if EXPERIMENTS_DIR.is_dir() else []
    listing = (f"{EXPERIMENTS_DIR}/ has {', '.join(known)}" if known
               else f"there is no {EXPERIMENTS_DIR}/ folder in {os.getcwd()}")
    raise ConfigError(f"config {str(name if name is not None else path)!r} not found; {listing}")


def cache_dir(args: argparse.Namespace) -> str | None:
    """The compilation cache's folder for `train`, `sweep` or `eval` (None: no cache), first that
    applies: --no-cache, --cache-dir, JAXRL_ROBOTS_CACHE_DIR, JAX's own setting, the default."""
    if args.no_cache:
        return None
    if args.cache_dir is not None:
        if not args.cache_dir.strip():
            raise ConfigError("--cache-dir: give a folder, or --no-cache for no compilation cache")
        return args.cache_dir
    if CACHE_ENV in os.environ:
        value = os.environ[CACHE_ENV]
        return None if value.strip().lower() in ("", "off") else value
    import jax

    from jaxrl_robots import run

    return jax.config.jax_compilation_cache_dir or str(run.default_cache_dir())


def _add_cache_flags(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--cache-dir", metavar="DIR",
                       help=f"keep compiled programs in DIR (default: ${CACHE_ENV}, else "
                            "$XDG_CACHE_HOME/jaxrl-robots/xla or ~/.cache/jaxrl-robots/xla)")
    group.add_argument("--no-cache", action="store_true", help="no persistent compilation cache")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxrl-robots", description="Train robot controllers with RL in JAX.")
    parser.add_argument("--version", action="version", version=f"jaxrl-robots {version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser("train", help="train a run from an experiment TOML, or resume one")
    train.add_argument("config", nargs="?", help="experiment TOML, or a name in ./experiments "
                       "(default: experiments/panda_reach.toml)")
    train.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                       help="override a config field; repeatable")
    train.add_argument("--out", help="run directory (default: runs/<experiment>-<time>)")
    train.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR from its last checkpoint")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--eval", action="store_true", help="after training, print the greedy evaluation")
    train.add_argument("--log", action="append", default=[], choices=("jsonl", "tensorboard", "wandb"),
                       help="also log each chunk's row to TensorBoard or W&B (metrics.jsonl is always written); "
                            "repeatable")
    _add_cache_flags(train)

    ev = sub.add_parser("eval", help="greedy evaluation of a run or results directory")
    ev.add_argument("run_dir")
    ev.add_argument("--episodes", type=int,
                    help="greedy episodes (default: the config's eval.episodes; a multiple of its eval.envs)")
    ev.add_argument("--seed", type=int, help="evaluation seed (default: train.seed + eval.seed_offset)")
    _add_cache_flags(ev)

    sw = sub.add_parser("sweep", help="seeds x hyper-parameter grid as one compiled program over all devices")
    sw.add_argument("config", nargs="?", help="experiment TOML, or a name in ./experiments "
                    "(default: experiments/panda_reach.toml)")
    sw.add_argument("--seeds", type=int, default=1, metavar="K", help="seeds 0..K-1 per grid point (default 1)")
    sw.add_argument("--grid", action="append", default=[], metavar="SECTION.FIELD=V1,V2,...",
                    help="values of a traced hyper-parameter; repeatable (cartesian product)")
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="override a field of the base config; repeatable")
    sw.add_argument("--out", help="sweep directory (default: runs/<experiment>-sweep-<time>)")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--resume", metavar="SWEEP_DIR", help="continue the sweep in SWEEP_DIR from its last chunk")
    sw.add_argument("--coordinator", metavar="HOST:PORT", help="multi-host: address of process 0's coordinator")
    sw.add_argument("--num-processes", type=int, metavar="P", help="multi-host: processes in the sweep")
    sw.add_argument("--process-id", type=int, metavar="I", help="multi-host: this process, 0..P-1")
    sw.add_argument("--timeout", type=int, default=300, metavar="S",
                    help="multi-host: seconds to wait for all processes to join (default 300)")
    _add_cache_flags(sw)

    ex = sub.add_parser("export", help="the greedy policy of a run or results directory as a numpy-only .npz")
    ex.add_argument("run_dir")
    ex.add_argument("--out", required=True, help="file to write (read it with jaxrl_robots.policy_runtime)")
    _add_render_parsers(sub)
    return parser


def _add_render_parsers(sub) -> None:
    """The `render` and `plot` subcommands (jaxrl_robots.render, jaxrl_robots.compare)."""
    rd = sub.add_parser("render", help="a video of the greedy policy of a run or results directory")
    rd.add_argument("run_dir")
    rd.add_argument("--episodes", type=int, default=1, help="episodes one after another (default 1)")
    rd.add_argument("--seed", type=int, help="roll-out seed (default: train.seed + eval.seed_offset)")
    rd.add_argument("--out", help="video file, .mp4 or .gif (default: RUN_DIR/render.mp4)")
    rd.add_argument("--width", type=int, default=320, help="frame width, pixels (even; default 320)")
    rd.add_argument("--height", type=int, default=240, help="frame height, pixels (even; default 240)")
    rd.add_argument("--max-steps", type=int, help="end an episode after this many steps (default: its time limit)")
    rd.add_argument("--every", type=int, default=1, metavar="K",
                    help="draw every K-th step only, at the same real-time speed (smaller GIFs; default 1)")
    rd.add_argument("--view", choices=("track", "overview"), default="track",
                    help="balancer and spherical: a camera that follows the robot (default) or one over the whole "
                         "course or curve")
    rd.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="override a field of the run's config for the roll-out, e.g. env.params.curve=lemniscate")

    pl = sub.add_parser("plot", help="learning curves of several runs or sweeps on one figure")
    pl.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run, results or sweep directories")
    pl.add_argument("--out", required=True, help="figure file (.png, .pdf, .svg)")
    pl.add_argument("--metric", choices=("success", "return"), default="success",
                    help="greedy success rate (default) or greedy mean return")


def _render(args) -> int:
    from jaxrl_robots import render

    out = args.out or str(Path(args.run_dir) / "render.mp4")
    print(json.dumps(render.render_run(args.run_dir, out, args.episodes, args.seed, args.width, args.height,
                                       args.max_steps, tuple(args.overrides), args.every,
                                       args.view), indent=2))
    return 0


def _plot(args) -> int:
    from jaxrl_robots import compare

    print(json.dumps(compare.plot_runs(args.run_dirs, args.out, args.metric), indent=2))
    return 0


def _train(args) -> int:
    from jaxrl_robots import config, run

    if args.resume:
        if args.config or args.overrides:
            raise ConfigError("--resume takes the config from the run directory; drop CONFIG and --set")
        summary = run.train(None, args.resume, resume=True, progress=not args.no_progress, log=args.log)
        run_dir = Path(args.resume)
    else:
        path = resolve_config(args.config)
        cfg = config.load(path, args.overrides)
        run_dir = Path(args.out) if args.out else Path("runs") / f"{path.stem}-{time.strftime('%Y%m%d-%H%M%S')}"
        summary = run.train(cfg, run_dir, progress=not args.no_progress, log=args.log)
    if not args.eval:
        print(json.dumps(summary, indent=2))
        return 0
    result = run.evaluate(run_dir)
    print(json.dumps({"run_dir": str(run_dir), "summary": summary, "eval": result}, indent=2))
    print(f"jaxrl-robots: {eval_sentence(result, run_dir)}", file=sys.stderr)
    return 0


def eval_sentence(result: dict, run_dir: str | Path) -> str:
    """One plain line for a newcomer from `run.evaluate`'s result."""
    episodes = int(result["episodes"])
    criterion = f" {result['success_criterion']}" if result.get("success_criterion") else ""
    return (f"{result['env']}: greedy success {round(result['success_rate'] * episodes)}/{episodes}{criterion} on "
            f"held-out episodes (mean return {result['mean_return']:.1f}); run in {run_dir}")


def _eval(args) -> int:
    from jaxrl_robots import run

    if args.episodes is not None and args.episodes < 1:
        raise ConfigError(f"--episodes = {args.episodes}: must be >= 1")
    print(json.dumps(run.evaluate(args.run_dir, args.episodes, args.seed), indent=2))
    return 0


def _multihost(args) -> bool:
    """Whether the multi-host flags are given; all three or none."""
    flags = {"--coordinator": args.coordinator, "--num-processes": args.num_processes,
             "--process-id": args.process_id}
    missing = [name for name, value in flags.items() if value is None]
    if len(missing) == len(flags):
        return False
    if missing:
        raise ConfigError(f"multi-host sweeps need --coordinator, --num-processes and --process-id together; "
                          f"missing {', '.join(missing)}")
    if ":" not in args.coordinator:
        raise ConfigError(f"--coordinator = {args.coordinator!r}: expected HOST:PORT")
    if args.num_processes < 1:
        raise ConfigError(f"--num-processes = {args.num_processes}: must be >= 1")
    if not 0 <= args.process_id < args.num_processes:
        raise ConfigError(f"--process-id = {args.process_id}: must be in [0, {args.num_processes - 1}]")
    if args.timeout < 1:
        raise ConfigError(f"--timeout = {args.timeout}: must be >= 1 second")
    return True


@contextlib.contextmanager
def _fd1_to_stderr():
    """Send what native code writes to file descriptor 1 to stderr for the duration."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _sweep(args) -> int:
    from jaxrl_robots import config, sweep
    from jaxrl_robots.run import Interrupted

    multihost = _multihost(args)
    if args.seeds < 1:
        raise ConfigError(f"--seeds = {args.seeds}: must be >= 1")
    if args.resume:
        if args.config or args.overrides or args.grid or args.out or args.seeds != 1 or multihost:
            raise ConfigError("--resume takes the sweep from its directory; drop CONFIG, --seeds, --grid, --set, "
                              "--out and the multi-host flags")
        out_dir = Path(args.resume)
        cfg, members = sweep.load_dir(out_dir)
    else:
        path = resolve_config(args.config)
        cfg = config.load(path, args.overrides)
        grid = {}
        for text in args.grid:
            name, values = sweep.parse_grid(text)
            if name in grid:
                raise ConfigError(f"--grid {name}: given twice; list all its values in one --grid")
            grid[name] = values
        members = sweep.members(cfg, range(args.seeds), grid)
        out_dir = (Path(args.out) if args.out
                   else Path("runs") / f"{path.stem}-sweep-{time.strftime('%Y%m%d-%H%M%S')}")
    writer = not multihost or args.process_id == 0
    # Nothing above touches a device: the runtime must start after jax.distributed joins the hosts.
    if writer and not args.resume:
        sweep.prepare_dir(out_dir, cfg, members)
    try:
        # The collectives' C++ library logs its connections on file descriptor 1: keep stdout for the JSON.
        with _fd1_to_stderr() if multihost else contextlib.nullcontext():
            if multihost:
                sweep.init_distributed(args.coordinator, args.num_processes, args.process_id, args.timeout)
            import jax

            padded = sweep.num_padding(len(members), jax.device_count())
            if writer and padded:
                print(f"jaxrl-robots: note: {len(members)} members on {jax.device_count()} devices; padded with "
                      f"{padded} copies of the last member, whose results are dropped", file=sys.stderr)
            summary, points = sweep.train_sweep(cfg, members, out_dir if writer else None,
                                                progress=writer and not args.no_progress)
    except ConfigError:
        if writer and not args.resume:  # bad input (an env setting, say) leaves no sweep directory behind
            shutil.rmtree(out_dir, ignore_errors=True)
        raise
    except Interrupted as stop:
        if writer and not (out_dir / sweep.CHECKPOINT_FILE).is_file() and not args.resume:
            shutil.rmtree(out_dir, ignore_errors=True)
            raise Interrupted(stop.exit_code, None, f"interrupted before the first chunk finished; removed {out_dir}",
                              early=True) from None
        raise Interrupted(stop.exit_code, out_dir, f"interrupted; continue with jaxrl-robots sweep --resume {out_dir}",
                          early=True) from None
    if writer:
        print(sweep.format_table(points, cfg.train.stop_success), file=sys.stderr)
        print(json.dumps({"sweep_dir": str(out_dir), "summary": summary, "points": points}, indent=2))
        report = summary["compile"]
        cached = (f"{report['cache_hits']} of {len(report['programs'])} programs from the cache"
                  if report["cache_dir"] is not None else "no compilation cache")
        print(f"jaxrl-robots: {len(members)} members on {summary['num_devices']} {summary['device']} device(s), "
              f"{summary['num_processes']} process(es): compile {summary['compile_s']:.1f} s ({cached}), "
              f"run {summary['run_s']:.1f} s, wall {summary['wall_s']:.1f} s; results in {out_dir}", file=sys.stderr)
    return 0


def _export(args) -> int:
    from jaxrl_robots import export

    try:
        meta = export.export_run(args.run_dir, args.out)
    except export.ExportError as err:
        raise ConfigError(str(err)) from None
    network = meta["network"]
    # The parity figure: Q-values for a Q-network, actions for an actor (export.check_against_agent).
    (error_name, error), = ((k, v) for k, v in meta["check"].items() if k.startswith("max_abs_"))
    print(json.dumps({"out": str(args.out), "env": meta["env"]["name"], "sizes": network["sizes"],
                      "layer_norm": network["layer_norm"], "head": network["head"]["type"],
                      error_name: error}, indent=2))
    return 0


def _io_message(err: OSError) -> str:
    where = f"{err.filename}: " if err.filename else ""
    return f"cannot write: {where}{err.strerror or err}"


def _exit_at_once(signum, frame) -> None:
    """SIGINT/SIGTERM while the modules load: nothing to keep or clean up yet."""
    del frame
    print("jaxrl-robots: interrupted", file=sys.stderr, flush=True)
    os._exit(130 if signum == signal.SIGINT else 143)


def main(argv: list[str] | None = None) -> int:
    old = {s: signal.signal(s, _exit_at_once) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _main(argv)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def _main(argv: list[str] | None) -> int:
    args = _parser().parse_args(argv)
    from jaxrl_robots.checkpoint import CheckpointError
    from jaxrl_robots.run import Interrupted, NonFiniteError, compilation_cache_at, signals_raise

    try:
        with signals_raise(), (compilation_cache_at(cache_dir(args)) if args.command in CACHED_COMMANDS
                               else contextlib.nullcontext()):
            return {"train": _train, "eval": _eval, "sweep": _sweep, "export": _export, "render": _render,
                    "plot": _plot}[args.command](args)
    except (ConfigError, CheckpointError) as err:
        print(f"jaxrl-robots: error: {err}", file=sys.stderr)
        return 2
    except NonFiniteError as err:
        print(f"jaxrl-robots: error: {err}", file=sys.stderr)
        return err.exit_code
    except OSError as err:
        print(f"jaxrl-robots: error: {_io_message(err)}", file=sys.stderr)
        return 4
    except Interrupted as stop:
        print(f"jaxrl-robots: {stop}", file=sys.stderr)
        if stop.early and threading.active_count() > 1:
            # A compile still running on a worker thread would hold the exit until it finished.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(stop.exit_code)
        return stop.exit_code


def console_main() -> None:
    """The `jaxrl-robots` command (and `python -m jaxrl_robots.cli`): `main`, then the process ends
    once the exit handlers have run (JAX's, a logger's), skipping the interpreter's teardown. By then
    every file is written and closed; the teardown would only free JAX's arrays, compiled programs
    and thread pools object by object, which a user waits for after every command. A command that
    raised, or argparse's own exits, end as usual. `main` itself returns, for callers in-process."""
    exit_code: list[int] = []
    # Registered before `main` imports jax: exit handlers run last-registered first, so this one
    # runs after JAX's.
    atexit.register(_end_process, exit_code)
    exit_code.append(main())
    sys.exit(exit_code[0])


def _end_process(exit_code: list[int]) -> None:
    if not exit_code:
        return
    logging.shutdown()  # registered before this handler, so it would otherwise run after it
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # a closed pipe: nothing more to deliver
            stream.flush()
    os._exit(exit_code[0])


if __name__ == "__main__":
    console_main()
