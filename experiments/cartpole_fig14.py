"""seeds/003's Fig. 14 on CartPole-v1: DQN, prioritised DQN and C51, greedy return vs env steps.

    python -m experiments.cartpole_fig14 --out runs/cartpole_fig14 [--seeds 5] [--steps 65536]
    python -m experiments.cartpole_fig14 --out DIR --plot-only   # redraw from DIR/fig14_metrics.json

Trains `experiments/cartpole_{dqn,per,c51}.toml` for a fixed budget (no early stop, so every
seed has the whole curve), the seeds of one algorithm as one vmapped program. After each chunk
the greedy policy plays 128 episodes; a seed "reaches 500" at the first chunk where all of them
last the 500 steps. Writes OUT/fig14_metrics.json (per-chunk metrics of every run, env steps to
500 per seed, wall times) and OUT/fig14.png (mean and min-max spread over seeds).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from jaxrl_robots import config
from jaxrl_robots.sweep import steps_to_criterion, train_seeds

HERE = Path(__file__).resolve().parent
ALGOS = {"DQN": "cartpole_dqn.toml", "prioritised DQN": "cartpole_per.toml", "C51": "cartpole_c51.toml"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=65_536, help="env steps per run (a multiple of 2048)")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--plot-only", action="store_true", help="draw the figure from OUT/fig14_metrics.json")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.plot_only:
        record = {"device": jax.devices()[0].device_kind, "steps": args.steps, "overrides": args.overrides,
                  "algos": {}}
        sets = [f"train.total_env_steps={args.steps}", "train.stop_success=0.0", *args.overrides]
        for name, toml in ALGOS.items():
            runs, wall = train_seeds(config.load(HERE / toml, sets), list(range(args.seeds)))
            reached = [steps_to_criterion(np.array([r["env_steps"] for r in rows]),
                                          np.array([r["eval_success_rate"] for r in rows]), 1.0) for rows in runs]
            record["algos"][name] = {"config": toml, "wall_s": wall, "steps_to_500": reached, "runs": runs}
            print(f"{name}: {wall:.0f} s for {args.seeds} seeds; env steps to 500 per seed {reached}", flush=True)
            (out / "fig14_metrics.json").write_text(json.dumps(record))
    try:
        from jaxrl_robots.plots import plot_sweep
    except ImportError:
        print("matplotlib is missing: metrics written, figure not drawn (rerun with --plot-only)")
        return
    record = json.loads((out / "fig14_metrics.json").read_text())
    curves = {name: np.array([[r["eval_mean_return"] for r in rows] for rows in algo["runs"]])
              for name, algo in record["algos"].items()}
    env_steps = np.array([r["env_steps"] for r in next(iter(record["algos"].values()))["runs"][0]])
    plot_sweep(env_steps, curves, out / "fig14.png", f"CartPole-v1, greedy return vs env steps ({record['device']})",
               ylabel="mean greedy return (128 episodes)", ymax=500.0)


if __name__ == "__main__":
    main()
