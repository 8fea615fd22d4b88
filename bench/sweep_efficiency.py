"""Cost of a vmapped sweep of K members against one run, as `jaxrl-robots sweep CONFIG --seeds K` builds it.

    python -m bench.sweep_efficiency [--config experiments/cartpole_dqn.toml] [--ks 1,8,64]
        [--env-steps 16384] [--set section.field=value ...] [--repeats 3] [--out FILE]

For each K, in one process: the sweep's program (`jax.vmap` of the whole training run over K
members, returning the members' final policy params and per-chunk metrics, as `sweep.run_sweep`
does) is compiled ahead of time and timed apart, then run `repeats` times on fresh keys, the best
kept (`bench.timing.compile_and_best`). Each member trains `--env-steps` env steps (all of its N envs
together), whatever the config's stop criterion: a sweep program runs every chunk. The program runs
on the first device only: the question is what vmapping buys on one card (`run_sweep` also lays
the member axis over several devices).

Per K: compile s, best run s, s per member, env steps/s summed over members, and the efficiency
K t(1) / t(K) (K when K members cost as much as one, 1 when they cost K runs one after another;
None in a run without K = 1). Beside them, what decides whether vmapping pays: N, updates per env
step and batch size. Writes the entry {header, config, overrides, repeats, settings, records} at
`sweep_efficiency.<config name>` of the results file of the device and day
(`bench.timing.results_path`: bench/results/<device slug>-<date>.json, or DIR/<that name>, or
FILE.json), merged by `bench.timing.update_results`: a record replaces the file's earlier one of
the same K, the others stay. Each record carries the header, so it stands by itself.
"""

from __future__ import annotations

import argparse
import datetime
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax

from bench.timing import compile_and_best, results_path, run_header, update_results
from jaxrl_robots import config, sweep
from jaxrl_robots.config import Config, ConfigError
from jaxrl_robots.loop import Trainer
from jaxrl_robots.run import build

DEFAULT_CONFIG = "experiments/cartpole_dqn.toml"
SECTION = "sweep_efficiency"


def sized_config(path: str, overrides: Sequence[str], env_steps: int) -> Config:
    """The config with `env_steps` per member; a chunk longer than that shrinks to it."""
    cfg = config.load(path, overrides)
    chunk = min(cfg.train.chunk_env_steps, env_steps)
    return config.replace(cfg, train={"total_env_steps": env_steps, "chunk_env_steps": chunk})


def settings(cfg: Config) -> dict:
    """Per member: what sets the work of one member and whether K of them can share the device."""
    t, r = cfg.train, cfg.replay
    return {"env": cfg.env.name, "algo": cfg.agent.algo, "num_envs": t.num_envs,
            "env_steps_per_member": t.total_env_steps, "chunk_env_steps": t.chunk_env_steps,
            "updates_per_env_step": t.updates_per_train / (t.train_every * t.num_envs),
            "batch_size": r.batch_size, "replay": r.kind, "capacity": r.capacity, "hidden": list(cfg.agent.hidden),
            "eval_envs": t.eval_envs}


def make_sweep_program(trainer: Trainer, num_members: int):
    """jit: (key, hparams with leaves (K,)) -> (final policy params, metrics (K, num_chunks)), as the sweep's."""

    def train_members(key: jax.Array, member_hparams: Any) -> tuple[Any, dict]:
        state, metrics = jax.vmap(trainer.train)(jax.random.split(key, num_members), member_hparams)
        return getattr(state.agent, trainer.agent.policy_field), metrics

    return jax.jit(train_members)


def time_sweep(cfg: Config, num_members: int, repeats: int) -> dict:
    """Compile s, first and best run s of the K-member program (a seeds-only sweep of `cfg`)."""
    trainer, hparams = build(cfg)
    _, member_hparams = sweep.stack_inputs(cfg, hparams, sweep.members(cfg, range(num_members), {}))
    program = make_sweep_program(trainer, num_members)
    start = time.perf_counter()
    compiled = program.lower(jax.random.key(0), member_hparams).compile()
    compile_s = time.perf_counter() - start
    first_s, best_s = compile_and_best(lambda key: compiled(key, member_hparams), repeats)
    env_steps = num_members * cfg.train.total_env_steps
    return {"num_members": num_members, "compile_s": compile_s, "first_run_s": first_s, "best_s": best_s,
            "s_per_member": best_s / num_members, "env_steps_per_s": env_steps / best_s}


def with_efficiency(records: list[dict]) -> list[dict]:
    """Adds K t(1) / t(K) to each record; None when K = 1 was not measured."""
    single = next((r["best_s"] for r in records if r["num_members"] == 1), None)
    return [{**r, "efficiency": None if single is None else r["num_members"] * single / r["best_s"]} for r in records]


def parse_ks(text: str) -> list[int]:
    try:
        ks = [int(k) for k in text.split(",") if k.strip()]
    except ValueError:
        raise ConfigError(f"--ks {text!r}: expected integers, e.g. 1,8,64") from None
    if not ks or min(ks) < 1:
        raise ConfigError(f"--ks {text!r}: member counts must be >= 1")
    return sorted(set(ks))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m bench.sweep_efficiency", description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default=DEFAULT_CONFIG, help=f"experiment TOML (default {DEFAULT_CONFIG})")
    parser.add_argument("--ks", default="1,8,64", help="member counts K, comma-separated (default 1,8,64)")
    parser.add_argument("--env-steps", type=int, default=16384, help="env steps per member (default 16384)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="override a config field; repeatable")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per K after the first (default 3)")
    parser.add_argument("--out", help="results folder, or a .json file to merge into; default bench/results")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        raise ConfigError(f"--repeats = {args.repeats}: must be >= 1")
    cfg = sized_config(args.config, args.overrides, args.env_steps)
    header = {**run_header(), "date": datetime.date.today().isoformat()}
    records = []
    for k in parse_ks(args.ks):
        record = {**header, **time_sweep(cfg, k, args.repeats)}
        records.append(record)
        print(f"K={k:>4}: compile {record['compile_s']:.1f} s, run {record['best_s']:.3g} s, "
              f"{record['env_steps_per_s']:.3g} env steps/s over the members", flush=True)
    entry = {"header": header, "config": args.config, "overrides": args.overrides, "repeats": args.repeats,
             "settings": settings(cfg), "records": with_efficiency(records)}
    out = results_path(args.out)
    update_results(out, SECTION, Path(args.config).stem, entry, same="num_members")
    for r in entry["records"]:
        eff = "-" if r["efficiency"] is None else f"{r['efficiency']:.2f}"
        print(f"K={r['num_members']:>4}: {r['s_per_member']:.3g} s per member, efficiency {eff}")
    print(f"wrote {out}")
    return entry


if __name__ == "__main__":
    main()
