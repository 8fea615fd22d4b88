"""Wall time from the command to 98 % greedy success on the Panda task, compile included.

    python -m bench.panda_time_to_result --out DIR [--seeds 0,1,2,3,4] [--target 0.98] [--set ...]

For each seed, runs `jaxrl-robots train experiments/panda_ddqn.toml --set train.stop_success=T`
as a fresh process (imports, compilation and all) and records the process's wall time, whether
the criterion was reached, the in-run time to it and the final `jaxrl-robots eval` result
(100 consecutive episodes at a seed other than training's). Writes DIR/time_to_result.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import jax

CONFIG = Path(__file__).resolve().parent.parent / "experiments" / "panda_ddqn.toml"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", required=True)
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--target", type=float, default=0.98)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records = []
    for seed in [int(s) for s in args.seeds.split(",")]:
        run_dir = out / f"seed{seed}"
        sets = [f"train.seed={seed}", f"train.stop_success={args.target}", *args.overrides]
        cmd = [sys.executable, "-m", "jaxrl_robots.cli", "train", str(CONFIG), "--out", str(run_dir), "--no-progress"]
        cmd += [a for s in sets for a in ("--set", s)]
        start = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - start
        summary = json.loads((run_dir / "summary.json").read_text())
        evaluation = json.loads(subprocess.run([sys.executable, "-m", "jaxrl_robots.cli", "eval", str(run_dir)],
                                               check=True, capture_output=True, text=True).stdout)
        record = {"seed": seed, "command_wall_s": wall, "reached": summary["time_to_stop_success_s"] is not None,
                  "in_run_time_to_target_s": summary["time_to_stop_success_s"], "env_steps": summary["env_steps"],
                  "episodes": summary["episodes"], "eval": evaluation}
        records.append(record)
        print(json.dumps(record), flush=True)
    result = {"device": jax.devices()[0].device_kind, "target": args.target, "overrides": args.overrides,
              "runs": records}
    (out / "time_to_result.json").write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
