"""seeds/003's Fig. 12 on our balancer: greedy distance reached vs training episodes for DQN,
DDPG and D4PG, mean and min-max spread over seeds.

    python -m experiments.balancer_fig12 --out runs/balancer_fig12 [--seeds 5] [--steps 196608]
    python -m experiments.balancer_fig12 --out DIR --plot-only   # redraw from DIR/fig12_metrics.json

Trains `experiments/balancer_{dqn,ddpg,d4pg}.toml` for a fixed budget (no early stop, so every
seed has the whole curve), the seeds of one algorithm as one vmapped program. After each chunk
the greedy policy drives 64 episodes; the curve is their mean final distance (the flag is at
9 m), against the training episodes finished so far (interpolated onto one grid per algorithm,
as seeds finish different numbers of episodes). Per seed, it also records the env steps and
training episodes at the first chunk where a greedy episode reaches the flag and where all 64
do. Writes OUT/fig12_metrics.json and OUT/fig12.png. The thesis's x axis is episodes, too.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from jaxrl_robots import config
from jaxrl_robots.sweep import train_seeds

HERE = Path(__file__).resolve().parent
ALGOS = {"DQN": "balancer_dqn.toml", "DDPG": "balancer_ddpg.toml", "D4PG": "balancer_d4pg.toml"}


def first_reaching(rows: list[dict], rate: float) -> dict | None:
    """Env steps and cumulative training episodes at the first chunk with eval success >= rate."""
    episodes = np.cumsum([r["episodes"] for r in rows])
    for row, done in zip(rows, episodes, strict=True):
        if row["eval_success_rate"] >= rate:
            return {"env_steps": row["env_steps"], "episodes": float(done)}
    return None


def distance_vs_episodes(runs: list[list[dict]], points: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Common episode grid (points,) up to the fewest episodes any seed finished, and (seeds, points)."""
    episodes = [np.cumsum([r["episodes"] for r in rows]) for rows in runs]
    grid = np.linspace(0.0, min(e[-1] for e in episodes), points)
    distances = [[r["eval_final_distance_m"] for r in rows] for rows in runs]
    curves = [np.interp(grid, e, d) for e, d in zip(episodes, distances, strict=True)]
    return grid, np.asarray(curves)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=196_608, help="env steps per run (a multiple of 32768)")
    parser.add_argument("--algos", default=",".join(ALGOS), help="comma-separated subset of " + ", ".join(ALGOS))
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--plot-only", action="store_true", help="draw the figure from OUT/fig12_metrics.json")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "fig12_metrics.json"
    if not args.plot_only:
        record = {"device": jax.devices()[0].device_kind, "steps": args.steps, "overrides": args.overrides,
                  "algos": {}}
        sets = [f"train.total_env_steps={args.steps}", "train.stop_success=0.0", *args.overrides]
        for name in args.algos.split(","):
            toml = ALGOS[name]
            runs, wall = train_seeds(config.load(HERE / toml, sets), list(range(args.seeds)))
            first = [first_reaching(rows, 1.0 / 64) for rows in runs]
            every = [first_reaching(rows, 1.0) for rows in runs]
            record["algos"][name] = {"config": toml, "wall_s": wall, "first_greedy_flag": first,
                                     "all_64_greedy_flags": every, "runs": runs}
            print(f"{name}: {wall:.0f} s for {args.seeds} seeds; first greedy flag {first}; all 64 {every}",
                  flush=True)
            path.write_text(json.dumps(record))
    try:
        from jaxrl_robots.plots import plot_sweep
    except ImportError:
        print("matplotlib is missing: metrics written, figure not drawn (rerun with --plot-only)")
        return
    record = json.loads(path.read_text())
    curves = {name: distance_vs_episodes(algo["runs"]) for name, algo in record["algos"].items()}
    plot_sweep(np.zeros(0), curves, out / "fig12.png",
               f"Balancer: greedy distance vs training episodes ({record['device']})",
               ylabel="greedy distance reached, m (64 episodes)", ymax=9.5, xlabel="training episodes")
    print(f"figure: {out / 'fig12.png'}")


if __name__ == "__main__":
    main()
