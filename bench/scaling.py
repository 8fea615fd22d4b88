"""One program on all D devices against the same program on one device, both in one process.

    python -m bench scaling sweep [--config experiments/panda_ddqn_strict.toml] [--seeds 16]
        [--grid agent.lr=2.5e-4,5e-4,1e-3,2e-3] [--set section.field=value ...] [--out DIR]
    python -m bench scaling envs [--config experiments/balancer_ddpg.toml] [--set ...] [--out DIR]

`sweep`: the members of `jaxrl-robots sweep CONFIG --seeds S --grid ...` (default 16 seeds x 4
learning rates = 64 members of the Panda Double DQN), run by `sweep.run_sweep` twice: the member
axis on the first device, then laid over all devices. Per run: compile s, run s, devices, padding;
then the speed-up (run s on one device / run s on D) and how far each member's results on D devices
are from its results on one (the kept policy's params and every per-chunk metric: the largest
absolute difference, 0.0 meaning bit-identical).

`envs`: one training run as `jaxrl-robots train` runs it (`run.train`), first on one device, then
with `train.shard_envs` (its N envs split over all devices, everything else replicated). Per run:
wall s, time to the config's stop criterion (compile included), env steps, and env steps/s of the
whole training program (chunk env steps / chunk s, the median over the chunks after the first,
which compiles); then the speed-up of that rate and the largest difference between the two runs'
per-chunk greedy checks over the chunks both ran.

D is `jax.device_count()`. On a CPU, `XLA_FLAGS=--xla_force_host_platform_device_count=D` gives D
host devices: a rehearsal of the multi-GPU command (the host devices share the cores, so expect no
speed-up there). With one device the command refuses: there is nothing to compare.

Writes the record `scaling_sweep_<config stem>` / `scaling_envs_<config stem>` (`bench.record`,
kind scaling, data {what, config, overrides, num_devices, records (1 and D devices), ...}) into the
results folder (`--out`, default bench/results), replacing the file of that study and device class.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from bench import record
from bench.timing import device_kind, versions
from jaxrl_robots import config, run, sweep
from jaxrl_robots.config import Config, ConfigError

SWEEP_CONFIG = "experiments/panda_ddqn_strict.toml"
SWEEP_GRID = "agent.lr=2.5e-4,5e-4,1e-3,2e-3"
ENVS_CONFIG = "experiments/balancer_ddpg.toml"
CHECK_KEYS = ("eval_success_rate", "eval_mean_return")


def max_abs_difference(a, b) -> float:
    """The largest |a - b| over the leaves of two pytrees of the same structure and shapes."""
    diffs = jax.tree.map(lambda x, y: float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64)),
                                                   initial=0.0)), a, b)
    return max(jax.tree.leaves(diffs), default=0.0)


def sweep_record(result: sweep.SweepResult) -> dict:
    return {"num_devices": result.num_devices, "num_padded": result.num_padded, "compile_s": result.compile_s,
            "run_s": result.run_s}


def scale_sweep(cfg: Config, members: Sequence[sweep.Member]) -> dict:
    """Records for one device and for all, the speed-up and the members' largest differences."""
    trainer, hparams = run.build(cfg)
    keys, member_hparams = sweep.stack_inputs(cfg, hparams, members)
    one = sweep.run_sweep(trainer, keys, member_hparams, mesh=sweep.member_mesh(jax.devices()[:1]))
    print(f"1 device: compile {one.compile_s:.1f} s, run {one.run_s:.1f} s", flush=True)
    many = sweep.run_sweep(trainer, keys, member_hparams, mesh=sweep.member_mesh())
    print(f"{many.num_devices} devices: compile {many.compile_s:.1f} s, run {many.run_s:.1f} s "
          f"({many.num_padded} padding members)", flush=True)
    final = {k: v[:, -1].tolist() for k, v in many.metrics.items() if k in CHECK_KEYS}
    return {"num_members": len(members), "records": [sweep_record(one), sweep_record(many)],
            "speedup": one.run_s / many.run_s,
            "max_abs_param_difference": max_abs_difference(one.params, many.params),
            "max_abs_metric_difference": max_abs_difference(one.metrics, many.metrics),
            "final_metrics": final}


def steady_rate(rows: Sequence[dict], chunk_env_steps: int) -> float | None:
    """Median env steps/s over the chunks after the first (which includes compilation); None with one chunk."""
    later = [chunk_env_steps / r["chunk_s"] for r in rows[1:]]
    return statistics.median(later) if later else None


def envs_record(summary: dict, rows: Sequence[dict], chunk_env_steps: int) -> dict:
    return {"num_devices": summary["env_devices"], "wall_s": summary["wall_s"],
            "time_to_stop_success_s": summary["time_to_stop_success_s"], "env_steps": summary["env_steps"],
            "chunks": len(rows), "env_steps_per_s": steady_rate(rows, chunk_env_steps),
            "final_eval_success_rate": summary["final_eval_success_rate"]}


def scale_envs(cfg: Config, work: Path) -> dict:
    """Records of the run on one device and with its envs sharded over all, and their differences."""
    out = []
    for shard in (False, True):
        run_cfg = config.replace(cfg, train={"shard_envs": shard})
        run_dir = work / ("sharded" if shard else "one_device")
        summary = run.train(run_cfg, run_dir, progress=False)
        rows = run.read_metrics(run_dir)
        out.append((envs_record(summary, rows, cfg.train.chunk_env_steps), rows))
        rec = out[-1][0]
        print(f"{rec['num_devices']} device(s): {rec['wall_s']:.1f} s, to the criterion "
              f"{rec['time_to_stop_success_s']} s, {rec['env_steps_per_s']} env steps/s", flush=True)
    (one, one_rows), (many, many_rows) = out
    common = min(len(one_rows), len(many_rows))
    check_diff = max((abs(a[k] - b[k]) for a, b in zip(one_rows[:common], many_rows[:common], strict=True)
                      for k in CHECK_KEYS), default=0.0)
    rates = one["env_steps_per_s"], many["env_steps_per_s"]
    return {"records": [one, many], "speedup": None if None in rates else rates[1] / rates[0],
            "max_abs_check_difference": check_diff, "chunks_compared": common}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m bench.scaling", description=__doc__.split("\n\n")[0])
    parser.add_argument("what", choices=("sweep", "envs"), help="a sharded sweep, or one run with its envs sharded")
    parser.add_argument("--config", help=f"experiment TOML (default {SWEEP_CONFIG} for sweep, {ENVS_CONFIG} for envs)")
    parser.add_argument("--seeds", type=int, default=16, help="sweep: seeds per grid point (default 16)")
    parser.add_argument("--grid", default=SWEEP_GRID, help=f"sweep: section.field=v1,v2,... (default {SWEEP_GRID}; "
                        "'' for seeds only)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="override a config field; repeatable")
    parser.add_argument("--out", help="results folder; default bench/results")
    args = parser.parse_args(argv)
    if jax.device_count() < 2:
        raise ConfigError(f"python -m bench scaling: {jax.device_count()} device; it compares one device with "
                          "several (on a CPU: XLA_FLAGS=--xla_force_host_platform_device_count=2)")
    if args.seeds < 1:
        raise ConfigError(f"--seeds = {args.seeds}: must be >= 1")
    path = args.config or (SWEEP_CONFIG if args.what == "sweep" else ENVS_CONFIG)
    cfg = config.load(path, args.overrides)
    if args.what == "sweep":
        grid = dict([sweep.parse_grid(args.grid)]) if args.grid else {}
        result = scale_sweep(cfg, sweep.members(cfg, range(args.seeds), grid))
        result["grid"] = args.grid
        print(f"speed-up {result['speedup']:.2f}x; largest member difference: params "
              f"{result['max_abs_param_difference']:.3g}, metrics {result['max_abs_metric_difference']:.3g}")
    else:
        with tempfile.TemporaryDirectory() as work:
            result = scale_envs(cfg, Path(work))
        print(f"speed-up {result['speedup']}; largest greedy-check difference {result['max_abs_check_difference']:.3g}")
    entry = {"what": args.what, "config": path, "overrides": args.overrides, "num_devices": jax.device_count(),
             **result}
    out = record.write(f"scaling_{args.what}_{Path(path).stem}", "scaling", entry, device=device_kind(),
                       command=record.command_line("bench.scaling", argv), folder=args.out, versions=versions())
    print(f"wrote {out}")
    return entry


if __name__ == "__main__":
    main()
