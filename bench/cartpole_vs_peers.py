"""CartPole-v1 time to a mean greedy return of 500, ours against rejax and Stable-Baselines3, in one run.

    python -m bench.cartpole_vs_peers [--seeds 0,1,2,3,4] [--configs dqn,per,c51] [--peers rejax,sb3]
                                      [--out DIR]

Ours: each `experiments/cartpole_<config>.toml` as its own fresh process (`jaxrl-robots train`,
imports and compilation included), one per seed, stopping at the first chunk whose greedy
evaluation (128 episodes) has every episode at 500. `time_to_500_s` is the runner's in-run wall
time to that chunk's end, compile included, imports not (as rejax's compile + train);
`command_wall_s` is the whole process. `env_steps_per_s` is the steady rate of the whole training
program (env steps, updates, evaluations, checkpoints): chunk env steps over the median wall time
of the chunks after the first; `first_chunk_extra_s` is what the first chunk took beyond that
(compilation, mostly).

Peers (`bench/peers/`, their own virtual environment `bench/.venv-peers`, or `--peer-python`):
rejax 0.1.3 DQN on gymnax CartPole-v1 with its published config (`time_to_500_s` = compile +
the pro-rata share of its one compiled run) and SB3 2.9.2 DQN with rl-zoo3's tuned settings
(evaluation time excluded). A peer whose interpreter is missing is skipped with a note.
Prints one JSON line per run, then a table of medians; writes the record `cartpole_vs_peers`
(`bench.record`, kind cartpole_vs_peers, data {seeds, notes, table, runs}) into the results folder
(`--out`, default bench/results), replacing the file of that device class.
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

import jax

from bench import record
from bench.timing import versions

ROOT = Path(__file__).resolve().parent.parent
PEERS = ROOT / "bench" / "peers"
PEER_SCRIPTS = {"rejax": PEERS / "rejax_cartpole.py", "sb3": PEERS / "sb3_cartpole.py"}


def run_ours(config: str, seed: int, work: Path) -> dict:
    toml = ROOT / "experiments" / f"cartpole_{config}.toml"
    run_dir = work / f"{config}_seed{seed}"
    cmd = [sys.executable, "-m", "jaxrl_robots.cli", "train", str(toml), "--out", str(run_dir), "--no-progress",
           "--set", f"train.seed={seed}"]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    summary = json.loads((run_dir / "summary.json").read_text())
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    chunk_steps = rows[1]["env_steps"] - rows[0]["env_steps"] if len(rows) > 1 else rows[0]["env_steps"]
    steady = statistics.median(r["chunk_s"] for r in rows[1:]) if len(rows) > 1 else None
    reached = summary["time_to_stop_success_s"] is not None
    return {
        "impl": f"jaxrl-robots cartpole_{config}",
        "seed": seed,
        "total_env_steps": summary["env_steps"],
        "first_chunk_extra_s": rows[0]["chunk_s"] - steady if steady is not None else None,
        "env_steps_per_s": chunk_steps / steady if steady else None,
        "curve": [[r["env_steps"], r["eval_mean_return"]] for r in rows],
        "steps_to_500": summary["env_steps"] if reached else None,
        "time_to_500_s": summary["time_to_stop_success_s"],
        "command_wall_s": wall,
        "device": summary["device"],
        "jax": jax.__version__,
    }


def run_peer(name: str, python: str, seed: int, extra: list[str]) -> dict:
    out = subprocess.run([python, str(PEER_SCRIPTS[name]), "--seed", str(seed), *extra], check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def median_of(records: list[dict], key: str):
    values = [r[key] for r in records if r.get(key) is not None]
    return statistics.median(values) if values else None


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--configs", default="dqn", help="comma list of experiments/cartpole_<name>.toml")
    p.add_argument("--peers", default="rejax,sb3", help="comma list of rejax, sb3; empty for none")
    p.add_argument("--peer-python", default=str(ROOT / "bench" / ".venv-peers" / "bin" / "python"))
    p.add_argument("--sb3-torch-threads", type=int, default=1,
                   help="torch threads for SB3 (1: no contention on a 2-core CPU; 0 = torch's default)")
    p.add_argument("--out", default=None, help="results folder; default bench/results")
    args = p.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    device = jax.devices()[0].device_kind
    records, notes = [], []
    with tempfile.TemporaryDirectory() as work:
        for config in [c for c in args.configs.split(",") if c]:
            for seed in seeds:
                records.append(run_ours(config, seed, Path(work)))
                print(json.dumps(records[-1]), flush=True)
    for name in [n for n in args.peers.split(",") if n]:
        python = shutil.which(args.peer_python)  # a path, or a name on PATH (python3 on the GPU machine)
        if python is None:
            notes.append(f"{name} skipped: no peer interpreter at {args.peer_python} (bash bench/peers/setup_venv.sh)")
            print(notes[-1], file=sys.stderr)
            continue
        extra = ["--torch-threads", str(args.sb3_torch_threads)] if name == "sb3" and args.sb3_torch_threads else []
        for seed in seeds:
            records.append(run_peer(name, python, seed, extra))
            print(json.dumps(records[-1]), flush=True)

    table = []
    for impl in dict.fromkeys(r["impl"] for r in records):
        group = [r for r in records if r["impl"] == impl]
        table.append({"impl": impl, "runs": len(group), "reached": sum(r["steps_to_500"] is not None for r in group),
                      "median_time_to_500_s": median_of(group, "time_to_500_s"),
                      "median_steps_to_500": median_of(group, "steps_to_500"),
                      "median_env_steps_per_s": median_of(group, "env_steps_per_s")})
    ours = [t for t in table if t["impl"].startswith("jaxrl-robots")]
    for t in table:
        if ours and t["median_time_to_500_s"] and ours[0]["median_time_to_500_s"]:
            t["time_ratio_vs_first_ours"] = t["median_time_to_500_s"] / ours[0]["median_time_to_500_s"]
    result = {"seeds": seeds, "notes": notes, "table": table, "runs": records}
    print("\n| impl | reached | median time to 500 (s) | median steps to 500 | median env steps/s | x ours |")
    print("|---|---|---|---|---|---|")
    for t in table:
        fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
        print(f"| {t['impl']} | {t['reached']}/{t['runs']} | {fmt(t['median_time_to_500_s'], '.1f')} | "
              f"{fmt(t['median_steps_to_500'], '.0f')} | {fmt(t['median_env_steps_per_s'], '.0f')} | "
              f"{fmt(t.get('time_ratio_vs_first_ours'), '.1f')} |")
    path = record.write("cartpole_vs_peers", "cartpole_vs_peers", result, device=device,
                        command=record.command_line("bench.cartpole_vs_peers", argv), folder=args.out,
                        versions=versions())
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
