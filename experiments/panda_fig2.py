"""The paper's Fig. 2 in the authors' setting: DQN vs Double DQN, training-window success vs episodes.

    python -m experiments.panda_fig2 [--out DIR] [--seeds 5] [--set section.field=value ...]
    python -m experiments.panda_fig2 --plot-only    # redraw from DIR/fig2_metrics.json

Trains `experiments/panda_dqn_paper.toml` and `experiments/panda_ddqn_paper.toml` for each seed (the
seeds of one algorithm run as one vmapped program, every chunk: a sweep does not stop early),
writes the per-chunk metrics of every run to DIR/fig2_metrics.json (default
runs/panda_fig2) and draws docs/figures/panda_fig2.png: mean and min-max spread over seeds of the
training-window success (the share of the last 100 training episodes that succeeded, the paper's
axis) against training episodes; DIR/fig2_greedy.png has the greedy checks.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax

from jaxrl_robots import config
from jaxrl_robots.sweep import train_seeds

HERE = Path(__file__).resolve().parent
ALGOS = {"DQN": HERE / "panda_dqn_paper.toml", "Double DQN": HERE / "panda_ddqn_paper.toml"}
FIGURE = HERE.parent / "docs" / "figures" / "panda_fig2.png"


def first_reached(rows: list[dict]) -> float | None:
    """The run's episodes when its training window first reached train.stop_train_success, or None."""
    reached = [r["train_window_reached_episodes"] for r in rows if r["train_window_reached_episodes"] >= 0]
    return reached[0] if reached else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="runs/panda_fig2")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--figure", default=str(FIGURE), help="where the training-window figure goes")
    parser.add_argument("--plot-only", action="store_true", help="draw the figures from OUT/fig2_metrics.json")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.plot_only:
        record = {"device": jax.devices()[0].device_kind, "overrides": args.overrides, "algos": {}}
        for name, path in ALGOS.items():
            runs, wall = train_seeds(config.load(path, args.overrides), list(range(args.seeds)))
            record["algos"][name] = {"config": str(path.name), "wall_s": wall, "runs": runs}
            reached = [first_reached(rows) for rows in runs]
            finals = [round(rows[-1]["train_window_success"], 2) for rows in runs]
            print(f"{name}: {wall:.0f} s for {args.seeds} seeds; episodes to the stop_train_success window per "
                  f"seed {reached}; final training window {finals}", flush=True)
            (out / "fig2_metrics.json").write_text(json.dumps(record))
    try:
        from jaxrl_robots.plots import plot_compare
    except ImportError:
        print("matplotlib is missing: metrics written, figures not drawn (rerun with --plot-only)")
        return
    record = json.loads((out / "fig2_metrics.json").read_text())
    groups = {name: algo["runs"] for name, algo in record["algos"].items()}
    Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
    plot_compare(groups, args.figure, "Panda, co-author's setting: success of the last 100 training episodes",
                 "train_window_success", ylabel="training-window success (last 100 episodes)")
    plot_compare(groups, out / "fig2_greedy.png", "Panda, co-author's setting: greedy check after each chunk",
                 "eval_success_rate")


if __name__ == "__main__":
    main()
