"""The paper's Fig. 2: DQN vs Double DQN on the Panda task, success rate vs training episodes.

    python -m experiments.panda_fig2 --out runs/panda_fig2 [--seeds 5] [--set section.field=value ...]
    python -m experiments.panda_fig2 --out DIR --plot-only    # redraw from DIR/fig2_metrics.json

Trains `experiments/panda_dqn.toml` and `experiments/panda_ddqn.toml` for each seed (the seeds of
one algorithm run as one vmapped program), writes the per-chunk metrics of every run to
OUT/fig2_metrics.json and draws OUT/fig2.png: mean and min-max spread over seeds of the training
success rate (exploring, as the paper plots it) and of the greedy evaluation success.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax

from jaxrl_robots import config
from jaxrl_robots.sweep import train_seeds

HERE = Path(__file__).resolve().parent
ALGOS = {"DQN": HERE / "panda_dqn.toml", "Double DQN": HERE / "panda_ddqn.toml"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--plot-only", action="store_true", help="draw the figures from OUT/fig2_metrics.json")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.plot_only:
        record = {"device": jax.devices()[0].device_kind, "overrides": args.overrides, "algos": {}}
        for name, path in ALGOS.items():
            runs, wall = train_seeds(config.load(path, args.overrides), list(range(args.seeds)))
            record["algos"][name] = {"config": str(path.name), "wall_s": wall, "runs": runs}
            finals = [r[-1]["eval_success_rate"] for r in runs]
            print(f"{name}: {wall:.0f} s for {args.seeds} seeds; final greedy success per seed {finals}", flush=True)
            (out / "fig2_metrics.json").write_text(json.dumps(record))
    try:
        from jaxrl_robots.plots import plot_compare
    except ImportError:
        print("matplotlib is missing: metrics written, figures not drawn (rerun with --plot-only)")
        return
    record = json.loads((out / "fig2_metrics.json").read_text())
    groups = {name: algo["runs"] for name, algo in record["algos"].items()}
    device = record["device"]
    plot_compare(groups, out / "fig2.png", f"Panda reaching, exploring success vs episodes ({device})",
                 "train_success_rate")
    plot_compare(groups, out / "fig2_greedy.png", f"Panda reaching, greedy success vs episodes ({device})",
                 "eval_success_rate")


if __name__ == "__main__":
    main()
