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
import time
from pathlib import Path

import jax
import numpy as np

from jaxrl_robots import config
from jaxrl_robots.run import build
from jaxrl_robots.sweep import members, stack_inputs

HERE = Path(__file__).resolve().parent
ALGOS = {"DQN": HERE / "panda_dqn.toml", "Double DQN": HERE / "panda_ddqn.toml"}


def run_seeds(path: Path, seeds: list[int], overrides: list[str]) -> tuple[list[list[dict]], float]:
    """Per-seed lists of per-chunk metric rows, and the wall time of the vmapped program."""
    cfg = config.load(path, overrides)
    trainer, hparams = build(cfg)
    keys, hps = stack_inputs(cfg, hparams, members(cfg, seeds, {}))
    start = time.perf_counter()
    _, metrics = jax.block_until_ready(jax.jit(jax.vmap(trainer.train))(keys, hps))
    wall = time.perf_counter() - start
    metrics = {k: np.asarray(v) for k, v in jax.device_get(metrics).items()}
    num_chunks = cfg.train.num_chunks
    runs = [[{k: float(v[i, c]) for k, v in metrics.items()} for c in range(num_chunks)] for i in range(len(seeds))]
    return runs, wall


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
            runs, wall = run_seeds(path, list(range(args.seeds)), args.overrides)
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
