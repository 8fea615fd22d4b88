"""Fig. 11 of seeds/002: a classic curve (the circle by default) followed by the policy at
checkpoints through training.

    python -m experiments.spherical_fig11 RUN_DIR --out DIR [--curve circle] [--every 1]

RUN_DIR must hold policies/chunk_K.npz: train with `--set train.policy_history=true` (a sweep
member's directory holds them too). Every `--every`-th saved policy laps the curve once from its
point 0, as in `experiments.spherical_tables`, all of them vmapped in one program. Writes
DIR/fig11.png (one panel per checkpoint: desired and travelled path, with the env steps of
training, %path and Error) and DIR/fig11.json (those numbers).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx import trajectories
from envs_mjx.spherical import Spherical
from experiments import spherical_tables
from jaxrl_robots import run


def env_steps_by_chunk(run_dir: Path) -> dict[int, float]:
    """chunk -> env steps of training at its end, from metrics.jsonl."""
    rows = [json.loads(line) for line in (run_dir / run.METRICS_FILE).read_text(encoding="utf-8").splitlines()]
    return {int(r["chunk"]): float(r["env_steps"]) for r in rows}


def checkpoint_laps(run_dir: Path, curve: str, every: int) -> tuple[list[dict], np.ndarray]:
    """Per kept checkpoint: chunk, env steps, the lap's metrics and its path (T + 1, 2); and the
    curve's points (P, 2)."""
    history = run.load_history(run_dir)[every - 1::every]
    if not history:
        raise SystemExit(f"{run_dir}: no policies/chunk_K.npz; train with --set train.policy_history=true")
    cfg, trainer, _ = run.load_policy(run_dir)
    if cfg.env.name != "spherical":
        raise SystemExit(f"{run_dir}: env {cfg.env.name!r}, not a spherical run")
    env = Spherical(dataclasses.replace(trainer.env.env.config, curve=curve, curve_bank=0, polygon_share=0.0))
    points = trajectories.classic_curves(env.config.curve_points)[curve][None]
    states = jax.tree.map(lambda *xs: jnp.stack(xs), *[s for _, s in history])
    act = trainer.agent.greedy
    out = jax.jit(jax.vmap(lambda s: spherical_tables.laps(env, act, s, points)))(states)
    steps_at = env_steps_by_chunk(run_dir)
    results = []
    for i, (chunk, _) in enumerate(history):
        lap = spherical_tables.to_numpy(*jax.tree.map(lambda x: np.asarray(x)[i, 0], out))  # noqa: B023
        results.append({"chunk": chunk, "env_steps": steps_at.get(chunk), "error": float(lap["error"]),
                        "path_pct": float(lap["path_pct"]), "positions": lap["positions"]})
    return results, np.asarray(points[0])


def plot(results: list[dict], curve: np.ndarray, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(4, len(results))
    rows = math.ceil(len(results) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 3.1 * rows), squeeze=False)
    closed = np.concatenate([curve, curve[:1]])
    for ax, r in zip(axes.flat, results, strict=False):
        ax.plot(closed[:, 0], closed[:, 1], "k-", lw=1.2)
        ax.plot(r["positions"][:, 0], r["positions"][:, 1], "r--", lw=1)
        steps = f"{r['env_steps'] / 1e3:.0f} k steps" if r["env_steps"] is not None else f"chunk {r['chunk']}"
        ax.set_title(f"{steps}: {r['path_pct']:.0f} % path\nError {r['error']:.5f}", fontsize=8)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
    for ax in list(axes.flat)[len(results):]:
        ax.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir")
    parser.add_argument("--out", required=True)
    parser.add_argument("--curve", default="circle", choices=spherical_tables.CLASSIC)
    parser.add_argument("--every", type=int, default=1, help="keep every K-th saved checkpoint")
    args = parser.parse_args(argv)
    if args.every < 1:
        parser.error("--every must be >= 1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, curve = checkpoint_laps(Path(args.run_dir), args.curve, args.every)
    plot(results, curve, f"{args.curve} through training: {args.run_dir}", out / "fig11.png")
    table = [{k: v for k, v in r.items() if k != "positions"} for r in results]
    (out / "fig11.json").write_text(json.dumps({"curve": args.curve, "checkpoints": table}, indent=1) + "\n")
    for r in table:
        print(f"chunk {r['chunk']:3d}  env steps {r['env_steps']}  path {r['path_pct']:5.1f} %  Error {r['error']:.6f}")
    return table


if __name__ == "__main__":
    main()
