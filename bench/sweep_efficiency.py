"""Cost of a vmapped sweep of K members against one run, as `jaxrl-robots sweep CONFIG --seeds K` builds it.

    python -m bench.sweep_efficiency [--config experiments/cartpole_dqn.toml] [--ks 1,8,64]
        [--env-steps 16384] [--set section.field=value ...] [--repeats 3] [--out DIR]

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
step and batch size. Writes the record `sweep_efficiency_<config stem>` (`bench.record`, kind
sweep_efficiency, data {config, overrides, repeats, settings, records}, one record per K) into the
results folder (`--out`, default bench/results), replacing the file of that study and device class.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax

from bench import record
from bench.timing import compile_and_best, device_kind, versions
from jaxrl_robots import config, sweep
from jaxrl_robots.config import Config, ConfigError
from jaxrl_robots.loop import Trainer
from jaxrl_robots.run import build

DEFAULT_CONFIG = "experiments/cartpole_dqn.toml"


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
    parser.add_argument("--out", help="results folder; default bench/results")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        raise ConfigError(f"--repeats = {args.repeats}: must be >= 1")
    cfg = sized_config(args.config, args.overrides, args.env_steps)
    records = []
    for k in parse_ks(args.ks):
        records.append(time_sweep(cfg, k, args.repeats))
        print(f"K={k:>4}: compile {records[-1]['compile_s']:.1f} s, run {records[-1]['best_s']:.3g} s, "
              f"{records[-1]['env_steps_per_s']:.3g} env steps/s over the members", flush=True)
    entry = {"config": args.config, "overrides": args.overrides, "repeats": args.repeats,
             "settings": settings(cfg), "records": with_efficiency(records)}
    out = record.write(f"sweep_efficiency_{Path(args.config).stem}", "sweep_efficiency", entry, device=device_kind(),
                       command=record.command_line("bench.sweep_efficiency", argv), folder=args.out,
                       versions=versions())
    for r in entry["records"]:
        eff = "-" if r["efficiency"] is None else f"{r['efficiency']:.2f}"
        print(f"K={r['num_members']:>4}: {r['s_per_member']:.3g} s per member, efficiency {eff}")
    print(f"wrote {out}")
    return entry


if __name__ == "__main__":
    main()
