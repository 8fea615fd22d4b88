"""Wall time from the command to an experiment's stop criterion, compile included, per seed.

    python -m bench.time_to_result CONFIG --out DIR [--seeds 0,1,2,3,4] [--set section.field=value ...]
    python -m bench.time_to_result experiments/panda_ddqn_strict.toml --out DIR --set train.stop_success=0.98

For each seed, runs `jaxrl-robots train CONFIG --set train.seed=S` as a fresh process (imports,
compilation and all) and records the process's wall time, whether the config's stop criterion
(`train.stop_success` / `train.stop_return`) was met, the in-run time to it (the runner's clock:
compile included, imports not), the runner's clock at the first chunk's check (mostly compile),
env steps and episodes, each chunk's timings (`CHUNK_KEYS`), and the final `jaxrl-robots eval`
(`eval.episodes` consecutive episodes at a seed other than training's). Writes
DIR/time_to_result.json and prints one JSON line per seed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

# Per chunk: where its time went (training `iterations_s`, the rest of `chunk_s` the greedy check of
# `eval_steps` env steps) and what the check found.
CHUNK_KEYS = ("chunk", "env_steps", "chunk_s", "iterations_s", "eval_steps", "eval_success_rate", "wall_s")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config")
    parser.add_argument("--out", required=True)
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records = []
    for seed in [int(s) for s in args.seeds.split(",")]:
        run_dir = out / f"seed{seed}"
        sets = [f"train.seed={seed}", *args.overrides]
        cmd = [sys.executable, "-m", "jaxrl_robots.cli", "train", args.config, "--out", str(run_dir), "--no-progress"]
        cmd += [a for s in sets for a in ("--set", s)]
        start = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - start
        summary = json.loads((run_dir / "summary.json").read_text())
        printed = subprocess.run([sys.executable, "-m", "jaxrl_robots.cli", "eval", str(run_dir)],
                                 check=True, capture_output=True, text=True).stdout
        # The JSON after any import chatter (MJX prints a line when its optional warp backend is missing).
        evaluation = json.loads(printed[printed.index("{"):])
        rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
        record = {"seed": seed, "command_wall_s": wall, "reached": summary["time_to_stop_success_s"] is not None,
                  "in_run_time_to_target_s": summary["time_to_stop_success_s"], "env_steps": summary["env_steps"],
                  "episodes": summary["episodes"], "first_check_wall_s": rows[0]["wall_s"], "eval": evaluation,
                  "chunks": [{k: r.get(k) for k in CHUNK_KEYS} for r in rows]}
        records.append(record)
        print(json.dumps(record), flush=True)
        # The device as the child saw it: touching jax here would hold GPU memory the next child needs.
        result = {"device": summary["device"], "config": args.config, "overrides": args.overrides,
                  "runs": records}
        (out / "time_to_result.json").write_text(json.dumps(result, indent=2))  # after each seed: a cut run keeps it
    return result


if __name__ == "__main__":
    main()
