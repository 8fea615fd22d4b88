"""A race to a greedy return, ours against rejax, side by side, with a cold and a warm compilation cache.

    python -m bench.race ENV [--seeds 0,1,2] [--config TOML] [--set section.field=value ...]
                         [--caches cold,warm] [--peers rejax] [--peer-python PATH] [--out DIR]
    python -m bench.race cartpole          # experiments/cartpole_dqn.toml against rejax_cartpole.py
    python -m bench.race acrobot           # experiments/acrobot_dqn_race.toml against rejax_acrobot.py

One criterion for both sides (`RACES`): a mean greedy return of at least the target (CartPole-v1
500, Acrobot-v1 -100) over at least 100 evaluation episodes (ours: the config's per-chunk check,
`train.eval_envs x train.eval_episodes`, with the race's stop criterion set by `--set`; rejax: its
128-episode evaluation every 2500 env steps, acting greedily). The headline is `time_s`: wall time
from the process's start (interpreter, imports, compile, training) to the target, taken as the
process's wall time less the seconds the process ran after the target (ours: summary.json's
`wall_s - time_to_stop_success_s`; rejax: its `after_target_s`). rejax trains its whole budget in
one compiled program, so its moment of the target is a pro-rata share of that program.

Caches: `cold` runs each side with an empty persistent compilation cache (ours: a fresh
`--cache-dir`; rejax: `--cache-dir`, which sets JAX's cache the way ours does), `warm` runs it
again on the same folder, so every program comes from the cache. Per seed the order is ours cold,
ours warm, peer cold, peer warm. Ours is then judged on held-out episodes (`jaxrl-robots eval`,
`eval.episodes` at a seed other than training's).

Writes the record `race_<env>` (`bench.record`, kind race, data {env, target_return, criterion,
config, overrides, seeds, caches, table, runs, notes}) into `--out` (default bench/results); the
table has, per implementation and cache, the medians and `time_ratio_vs_ours` (its median time_s
over ours at the same cache: > 1 means ours is faster).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import record

ROOT = Path(__file__).resolve().parent.parent
PEERS = ROOT / "bench" / "peers"
CACHES = ("cold", "warm")

# env -> our config, the overrides that set the race's criterion on it, the peer scripts, the target.
RACES = {
    "cartpole": {"config": "experiments/cartpole_dqn.toml", "overrides": [], "target_return": 500.0,
                 "criterion": "every one of 128 greedy episodes at 500 (mean return 500)",
                 "peers": {"rejax": PEERS / "rejax_cartpole.py"}},
    "acrobot": {"config": "experiments/acrobot_dqn_race.toml", "overrides": ["train.stop_return=-100.0"],
                "target_return": -100.0, "criterion": "mean greedy return >= -100 over >= 100 episodes",
                "peers": {"rejax": PEERS / "rejax_acrobot.py"}},
}


def run_ours(config: str, overrides: list[str], seed: int, run_dir: Path, cache_dir: Path, cache: str) -> dict:
    """One fresh `jaxrl-robots train` process to the criterion, then the held-out `eval`."""
    sets = [f"train.seed={seed}", *overrides]
    cache_flags = ["--cache-dir", str(cache_dir)]
    cmd = [sys.executable, "-m", "jaxrl_robots.cli", "train", str(ROOT / config), "--out", str(run_dir),
           "--no-progress", *cache_flags, *[a for s in sets for a in ("--set", s)]]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    summary = json.loads((run_dir / "summary.json").read_text())
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    printed = subprocess.run([sys.executable, "-m", "jaxrl_robots.cli", "eval", str(run_dir), *cache_flags],
                             check=True, capture_output=True, text=True).stdout
    held_out = json.loads(printed[printed.index("{"):])  # after any import chatter
    to_target = summary["time_to_stop_success_s"]
    compile_report = summary["compile"]
    return {
        "impl": f"jaxrl-robots {Path(config).stem}",
        "seed": seed,
        "cache": cache,
        "reached": to_target is not None,
        "time_s": None if to_target is None else wall - (summary["wall_s"] - to_target),
        "in_run_time_s": to_target,
        "command_wall_s": wall,
        "steps_to_target": summary["env_steps"] if to_target is not None else None,
        "env_steps": summary["env_steps"],
        "compile_wall_s": compile_report["wall_s"],
        "cache_hits": compile_report["cache_hits"],
        "programs": len(compile_report["programs"]),
        "first_check_wall_s": rows[0]["wall_s"] if rows else None,
        "curve": [[r["env_steps"], r["eval_mean_return"]] for r in rows],
        "held_out": held_out,
        "device": summary["device"],
    }


def run_peer(script: Path, python: str, seed: int, cache_dir: Path, cache: str) -> dict:
    """One peer process; its JSON line with the race's keys added."""
    start = time.perf_counter()
    out = subprocess.run([python, str(script), "--seed", str(seed), "--cache-dir", str(cache_dir)], check=True,
                         capture_output=True, text=True)
    wall = time.perf_counter() - start
    result = json.loads(out.stdout.strip().splitlines()[-1])
    reached = result["steps_to_target"] is not None
    curve = result.pop("curve")
    return {"impl": result["impl"], "seed": seed, "cache": cache, "reached": reached,
            "time_s": wall - result["after_target_s"] if reached else None,
            "in_run_time_s": result["time_to_target_s"], "command_wall_s": wall,
            "steps_to_target": result["steps_to_target"], "env_steps": result["total_env_steps"],
            "compile_wall_s": result["compile_s"], "cache_hits": int(result["cache_hit"]), "programs": 1,
            "curve": curve, "peer": result, "device": result["device"]}


def median_of(runs: list[dict], key: str):
    values = [r[key] for r in runs if r.get(key) is not None]
    return statistics.median(values) if values else None


def summarise(runs: list[dict]) -> list[dict]:
    """Per implementation and cache: runs, reached, medians; the time ratio against ours at that cache."""
    table = []
    for impl in dict.fromkeys(r["impl"] for r in runs):
        for cache in dict.fromkeys(r["cache"] for r in runs):
            group = [r for r in runs if r["impl"] == impl and r["cache"] == cache]
            if group:
                table.append({"impl": impl, "cache": cache, "runs": len(group),
                              "reached": sum(r["reached"] for r in group),
                              "median_time_s": median_of(group, "time_s"),
                              "median_in_run_time_s": median_of(group, "in_run_time_s"),
                              "median_compile_wall_s": median_of(group, "compile_wall_s"),
                              "median_steps_to_target": median_of(group, "steps_to_target")})
    ours = {t["cache"]: t for t in table if t["impl"].startswith("jaxrl-robots")}
    for t in table:
        mine = ours.get(t["cache"])
        if mine and t["median_time_s"] and mine["median_time_s"]:
            t["time_ratio_vs_ours"] = t["median_time_s"] / mine["median_time_s"]
    return table


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("env", choices=sorted(RACES))
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--config", default=None, help="our config (default: the race's, RACES)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   help="more overrides of our config, after the race's criterion")
    p.add_argument("--caches", default="cold,warm", help="comma list of cold, warm")
    p.add_argument("--peers", default="rejax", help="comma list of peers (rejax); empty for none")
    p.add_argument("--peer-python", default=str(ROOT / "bench" / ".venv-peers" / "bin" / "python"),
                   help="the peers' interpreter: a path or a name on PATH (python3 on the GPU machine)")
    p.add_argument("--out", default=None, help="results folder; default bench/results")
    args = p.parse_args(argv)
    race = RACES[args.env]
    config = args.config or race["config"]
    overrides = [*race["overrides"], *args.overrides]
    seeds = [int(s) for s in args.seeds.split(",")]
    caches = [c for c in args.caches.split(",") if c]
    if not caches or any(c not in CACHES for c in caches):
        p.error(f"--caches: a comma list of {', '.join(CACHES)}")
    peers, notes = [], []
    for name in [n for n in args.peers.split(",") if n]:
        python = shutil.which(args.peer_python)
        if name not in race["peers"]:
            p.error(f"--peers: {name!r}; this race has {', '.join(race['peers'])}")
        if python is None:
            notes.append(f"{name} skipped: no peer interpreter at {args.peer_python} (bash bench/peers/setup_venv.sh)")
            print(notes[-1], file=sys.stderr)
        else:
            peers.append((race["peers"][name], python))
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for seed in seeds:
            # warm without cold first: fill the folder with one unrecorded run
            fill = "cold" not in caches
            for cache in (["cold"] if fill else []) + caches:
                run = run_ours(config, overrides, seed, work / f"ours_{cache}_seed{seed}_{len(runs)}",
                               work / f"cache_ours_seed{seed}", cache)
                if not (fill and cache == "cold"):
                    runs.append(run)
                    print(json.dumps(run), flush=True)
            for script, python in peers:
                for cache in (["cold"] if fill else []) + caches:
                    run = run_peer(script, python, seed, work / f"cache_{script.stem}_seed{seed}", cache)
                    if not (fill and cache == "cold"):
                        runs.append(run)
                        print(json.dumps(run), flush=True)
    devices = {r.pop("device") for r in runs}
    table = summarise(runs)
    result = {"env": args.env, "target_return": race["target_return"], "criterion": race["criterion"],
              "config": config, "overrides": overrides, "seeds": seeds, "caches": caches, "notes": notes,
              "table": table, "runs": runs}
    fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
    print("\n| impl | cache | reached | median time s | median in-run s | median compile s | median steps | x ours |")
    print("|---|---|---|---|---|---|---|---|")
    for t in table:
        print(f"| {t['impl']} | {t['cache']} | {t['reached']}/{t['runs']} | {fmt(t['median_time_s'], '.1f')} | "
              f"{fmt(t['median_in_run_time_s'], '.1f')} | {fmt(t['median_compile_wall_s'], '.1f')} | "
              f"{fmt(t['median_steps_to_target'], '.0f')} | {fmt(t.get('time_ratio_vs_ours'), '.2f')} |")
    device = sorted(devices)[0] if devices else "cpu"
    if len(devices) > 1:
        notes.append(f"the two sides saw different devices: {sorted(devices)}")
    path = record.write(f"race_{args.env}", "race", result, device=device,
                        command=record.command_line("bench.race", argv), folder=args.out)
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
