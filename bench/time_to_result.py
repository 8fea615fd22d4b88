"""Wall time from the command to an experiment's stop criterion, compile included, per seed.

    python -m bench.time_to_result CONFIG --out DIR [--seeds 0,1,2,3,4] [--set section.field=value ...]
        [--results DIR] [--study NAME] [--note TEXT]
    python -m bench.time_to_result experiments/panda_reach.toml --out DIR --set train.stop_success=0.98
    python -m bench.time_to_result experiments/balancer_ddpg.toml --out DIR --caches cold,warm

For each seed, runs `jaxrl-robots train CONFIG --set train.seed=S` as a fresh process (imports,
compilation and all) into DIR/seed<S>, and records the process's wall time, whether the config's
stop criterion (`train.stop_success` / `train.stop_return`) was met, the in-run time to it (the
runner's clock: compile included, imports not), the runner's clock at the first chunk's check
(mostly compile), env steps and episodes, each chunk's timings (`CHUNK_KEYS`), and the final
`jaxrl-robots eval` (`eval.episodes` consecutive episodes at a seed other than training's).
With `--caches cold,warm` each seed runs twice on a compilation cache folder of its own,
DIR/cache_seed<S>: empty (`cold`, what a first run pays), then filled by that run (`warm`, into
DIR/seed<S>_warm); each run records its `cache`, compile wall time and cache hits.

Writes the record (`bench.record`, kind time_to_result, data {config, overrides, runs}) into
`--results` (default bench/results) after each seed, so a run cut at a time limit keeps the seeds
it finished. Its study is `--study`, by default `time_to_result_<config stem>`, or
`full_run_<config stem>` where the config with its overrides has no stop criterion (the wall time
is then the whole run). Prints one JSON line per seed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from bench import record
from jaxrl_robots import config

# Per chunk: where its time went (training `iterations_s`, the rest of `chunk_s` the greedy check of
# `eval_steps` env steps) and what the check found.
CHUNK_KEYS = ("chunk", "env_steps", "chunk_s", "iterations_s", "eval_steps", "eval_success_rate", "wall_s")


def default_study(config_path: str, overrides: list[str]) -> str:
    """time_to_result_<stem>, or full_run_<stem> where the config has no stop criterion."""
    has_stop = config.load(config_path, overrides).train.has_stop
    return f"{'time_to_result' if has_stop else 'full_run'}_{Path(config_path).stem}"


def time_seed(config_path: str, overrides: list[str], seed: int, run_dir: Path, cache_dir: Path | None = None
              ) -> dict:
    """One seed's run record: a fresh `train` process, then `eval` of what it kept; both with the
    compilation cache in `cache_dir` where given, else the CLI's default."""
    sets = [f"train.seed={seed}", *overrides]
    cache_flags = [] if cache_dir is None else ["--cache-dir", str(cache_dir)]
    cmd = [sys.executable, "-m", "jaxrl_robots.cli", "train", config_path, "--out", str(run_dir), "--no-progress",
           *cache_flags]
    cmd += [a for s in sets for a in ("--set", s)]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    summary = json.loads((run_dir / "summary.json").read_text())
    printed = subprocess.run([sys.executable, "-m", "jaxrl_robots.cli", "eval", str(run_dir), *cache_flags],
                             check=True, capture_output=True, text=True).stdout
    # The JSON after any import chatter (MJX prints a line when its optional warp backend is missing).
    evaluation = json.loads(printed[printed.index("{"):])
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return {"seed": seed, "command_wall_s": wall, "reached": summary["time_to_stop_success_s"] is not None,
            "in_run_time_to_target_s": summary["time_to_stop_success_s"], "env_steps": summary["env_steps"],
            "episodes": summary["episodes"], "first_check_wall_s": rows[0]["wall_s"], "eval": evaluation,
            # the training window's first crossing of train.stop_train_success, where the config has one
            "train_window_reached": summary.get("train_window_reached"),
            "chunks": [{k: r.get(k) for k in CHUNK_KEYS} for r in rows], "device": summary["device"],
            "compile_wall_s": summary["compile"]["wall_s"], "cache_hits": summary["compile"]["cache_hits"]}


def main(argv: list[str] | None = None) -> dict:
    """Run the seeds; returns the record written."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config")
    parser.add_argument("--out", required=True, help="folder of the seeds' run directories")
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--results", default=None, help="folder of the record; default bench/results")
    parser.add_argument("--study", default=None, help="the record's study; default from the config (see above)")
    parser.add_argument("--note", default=None, help="what a reader of the record needs to know")
    parser.add_argument("--caches", default=None,
                        help="comma list of cold, warm: per seed, a run with an empty compilation cache folder of "
                        "its own (cold), then one on that folder (warm); default: the CLI's cache, one run")
    args = parser.parse_args(argv)
    study = args.study or default_study(args.config, args.overrides)
    caches = [c for c in (args.caches or "").split(",") if c]
    if any(c not in ("cold", "warm") for c in caches):
        parser.error("--caches: a comma list of cold, warm")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs, result = [], {}
    for seed in [int(s) for s in args.seeds.split(",")]:
        cache_dir = out / f"cache_seed{seed}" if caches else None
        # warm without cold: fill the folder first with one unrecorded run
        for cache in (["fill"] if caches and "cold" not in caches else []) + (caches or [None]):
            suffix = "" if cache in (None, "cold") else f"_{cache}"
            run = time_seed(args.config, args.overrides, seed, out / f"seed{seed}{suffix}", cache_dir)
            # The device as the child saw it: touching jax here would hold GPU memory the next child needs.
            device = run.pop("device")
            if cache == "fill":
                continue
            if cache is not None:
                run["cache"] = cache
            runs.append(run)
            print(json.dumps(run), flush=True)
        result = record.make_record(study, "time_to_result",
                                    {"config": args.config, "overrides": args.overrides, "runs": runs},
                                    device=device, command=record.command_line("bench.time_to_result", argv),
                                    note=args.note)
        record.write_record(result, args.results)
    return result


if __name__ == "__main__":
    main()
