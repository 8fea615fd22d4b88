"""Where a run's compile time goes: per program, tracing, lowering, XLA's compile and the first call.

    python -m bench.compile_breakdown CONFIG [CONFIG ...] [--set section.field=value ...]
                                      [--members K] [--cache-dir DIR] [--out DIR]
    python -m bench.compile_breakdown experiments/cartpole_dqn.toml experiments/acrobot_dqn.toml

For each config, in this one process: the programs `jaxrl_robots.run.compile_steps` builds (`init`,
`run_iterations`, `report`) and the finite check `run.warm_up` compiles with them (`finite_flags`),
each through `jax.stages` one step at a time: `jitted.trace(*args)` (Python tracing to a jaxpr,
`trace_s`), `.lower()` (StableHLO, `lower_s`), `.compile()` (XLA, `compile_s`), then one call of
the compiled program on real inputs until its outputs are ready (`first_call_s`): `init` on the
seed's key, `run_iterations` on its state (the first chunk's training), `report` on that (the
first chunk's greedy check), `finite_flags` on its sums. Also per program: the instructions of
XLA's optimised HLO (`hlo_ops`), its while loops (`hlo_while_loops`), and XLA's cost analysis
(`flops`, `bytes_accessed`). The programs compile one after another here (a run compiles the
chunk's programs side by side on 4 or more CPUs), so the sums are the work, not a run's wall time.

With `--members K`, the programs of a K-seed sweep instead (`jaxrl-robots sweep --seeds K`: seeds
0 .. K-1, one device), as `jaxrl_robots.sweep.run_sweep` builds them: `init_members` on the keys,
then `chunk_members` on its carry (the first chunk: each member's training, greedy check and kept
policy). The study is then `compile_breakdown_sweep<K>_<config stem>`.

The persistent compilation cache is on as a run has it (`run.enable_compilation_cache`), by
default in a fresh temporary folder per config, so every program compiles and is written to it
(`cold`, what a first run pays); `--cache-dir DIR` uses DIR instead (run the command twice on one
DIR for `warm`: every program from the cache), `--no-cache` turns it off (`none`). Each program
reports `cache_hit`; the record's `cache` is `cold` (no hit), `warm` (all hits) or `partly warm`.

Writes one record per config, `compile_breakdown_<config stem>` (`bench.record`, kind
compile_breakdown, data {config, overrides, cache, programs, totals}), into `--out` (default
bench/results).
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
import time
from pathlib import Path

import jax

from bench import record
from bench.timing import versions
from jaxrl_robots import config, run, sweep

PROGRAMS = ("init", "run_iterations", "report", "finite_flags")


def hlo_counts(compiled) -> dict:
    """Instructions and while loops of the optimised HLO, and XLA's cost analysis, where available."""
    out = {}
    try:
        text = compiled.as_text()
        out["hlo_ops"] = sum(1 for line in text.splitlines() if re.match(r"\s*(ROOT )?%?[\w.\-]+ = ", line))
        out["hlo_while_loops"] = len(re.findall(r" while\(", text))
    except Exception as error:  # noqa: BLE001  (a backend without HLO text)
        out["hlo_error"] = repr(error)
    try:
        cost = compiled.cost_analysis()
        cost = cost[0] if isinstance(cost, list) else cost
        out["flops"] = float(cost.get("flops", 0.0))
        out["bytes_accessed"] = float(cost.get("bytes accessed", 0.0))
    except Exception:  # noqa: BLE001
        pass
    return out


def stage(name: str, jitted, *args) -> tuple[object, dict]:
    """Trace, lower and compile `jitted` for `args`, each timed; call it once. Returns (outputs, record)."""
    counts = {run.CACHE_REQUEST_EVENT: 0, run.CACHE_HIT_EVENT: 0}
    t0 = time.perf_counter()
    traced = jitted.trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    run._compiling.counts = counts  # the runner's own count of cache events on this thread
    try:
        compiled = lowered.compile()
    finally:
        run._compiling.counts = None
    t3 = time.perf_counter()
    outputs = jax.block_until_ready(compiled(*args))
    t4 = time.perf_counter()
    rec = {"program": name, "trace_s": t1 - t0, "lower_s": t2 - t1, "compile_s": t3 - t2, "first_call_s": t4 - t3,
           "cache_hit": 0 < counts[run.CACHE_HIT_EVENT] == counts[run.CACHE_REQUEST_EVENT], **hlo_counts(compiled)}
    print(json.dumps(rec), flush=True)
    return outputs, rec


def breakdown(config_path: str, overrides: list[str]) -> list[dict]:
    """The per-program records of one config (in a fresh trainer: nothing in jit's caches)."""
    cfg = config.load(config_path, overrides)
    trainer, hparams = run.build(cfg)
    template = run.state_template(trainer, hparams)
    programs = run.compile_steps(trainer, template, cfg.train.shard_envs)
    key = jax.random.key(cfg.train.seed)
    state, init = stage("init", programs.init, key, hparams)
    (state, sums, key_eval), iterations = stage("run_iterations", programs.run_iterations, state, hparams)
    _, report = stage("report", programs.report, state.agent, state.iteration, sums, key_eval)
    _, finite = stage("finite_flags", run._finite_flags, state.agent, sums["loss_sum"])
    return [init, iterations, report, finite]


def sweep_breakdown(config_path: str, overrides: list[str], num_members: int) -> list[dict]:
    """The records of a `num_members`-seed sweep's two programs (in a fresh trainer)."""
    cfg = config.load(config_path, overrides)
    members = sweep.members(cfg, range(num_members), {})
    program = sweep.program_config(cfg, members)
    trainer, hparams = run.build(program)
    keys, stacked = sweep.stack_inputs(program, hparams, members)
    init_members, chunk_members = sweep.member_programs(trainer, jax.random.key_impl(keys))
    key_data = jax.random.key_data(keys)
    carry, init = stage("init_members", jax.jit(init_members), key_data, stacked)
    _, chunk = stage("chunk_members", jax.jit(chunk_members), carry, stacked, jax.numpy.zeros((), jax.numpy.int32))
    return [init, chunk]


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("configs", nargs="+")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    group = p.add_mutually_exclusive_group()
    group.add_argument("--cache-dir", default=None, help="persistent compilation cache folder (default: a fresh "
                       "temporary one per config)")
    group.add_argument("--no-cache", action="store_true", help="no persistent compilation cache")
    p.add_argument("--members", type=int, default=0, help="time a sweep of this many seeds (its init_members "
                   "and chunk_members programs) instead of a single run")
    p.add_argument("--out", default=None, help="results folder; default bench/results")
    args = p.parse_args(argv)
    if args.members < 0 or args.members == 1:
        p.error(f"--members {args.members}: give 2 or more seeds (0, the default, times a single run)")
    device = jax.devices()[0].device_kind
    written = []
    for config_path in args.configs:
        with tempfile.TemporaryDirectory() as fresh:
            folder = None if args.no_cache else args.cache_dir or fresh
            with run.compilation_cache_at(folder):
                programs = (sweep_breakdown(config_path, args.overrides, args.members) if args.members
                            else breakdown(config_path, args.overrides))
        hits = sum(r["cache_hit"] for r in programs)
        cache = ("none" if folder is None else "cold" if hits == 0 else "warm" if hits == len(programs)
                 else "partly warm")
        totals = {key: sum(r[key] for r in programs) for key in ("trace_s", "lower_s", "compile_s", "first_call_s")}
        data = {"config": config_path, "overrides": args.overrides, "cache": cache, "programs": programs,
                "totals": totals, **({"members": args.members} if args.members else {})}
        print(json.dumps({"config": config_path, **totals}), flush=True)
        study = f"compile_breakdown_{f'sweep{args.members}_' if args.members else ''}{Path(config_path).stem}"
        rec = record.make_record(study, "compile_breakdown", data,
                                 device=device, command=record.command_line("bench.compile_breakdown", argv),
                                 versions=versions())
        print(f"wrote {record.write_record(rec, args.out)}")
        written.append(rec)
    return written


if __name__ == "__main__":
    main()
