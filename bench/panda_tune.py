"""Hyper-parameter study of the Panda Double DQN: static variants, each a vmapped sweep.

    python -m bench.panda_tune --out DIR [--total 20000000] [--variants NAME,...]

Writes DIR/panda_tune.json: per variant and member, greedy evaluation success per chunk.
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

W1 = ["env.params.omega_deg=1.0", "env.params.timeout_steps=200"]
VARIANTS = {
    "w1_u2": W1 + ["train.updates_per_train=2"],
    "w1_u2_n8": W1 + ["train.updates_per_train=2", "replay.n_step=8"],
    "w1_u2_wide": W1 + ["train.updates_per_train=2", "agent.hidden=[256,256,256]"],
    "w1_u2_wide_n8": W1 + ["train.updates_per_train=2", "agent.hidden=[256,256,256]", "replay.n_step=8"],
    "w2_u2_n8": ["env.params.omega_deg=2.0", "env.params.timeout_steps=100", "train.updates_per_train=2",
                 "replay.n_step=8"],
}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", required=True)
    parser.add_argument("--total", type=int, default=20_480_000)
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--set", dest="extra", action="append", default=[])
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {"device": jax.devices()[0].device_kind, "variants": {}}
    grid = {"agent.lr": [3e-4, 1e-3], "agent.gamma": [0.95, 0.98], "explore.eps_decay_steps": [2e6, 6e6]}
    for name in args.variants.split(","):
        base = [f"train.num_envs={args.num_envs}", f"train.total_env_steps={args.total}",
                f"train.chunk_env_steps={args.total // 20}", "train.learning_starts=50000", "replay.capacity=500000",
                "replay.batch_size=256", "train.eval_envs=100", "train.eval_episodes=1"]
        cfg = config.load(None, base + VARIANTS[name] + args.extra)
        trainer, hparams = build(cfg)
        sweep = members(cfg, [0, 1], grid)
        keys, hps = stack_inputs(cfg, hparams, sweep)
        t0 = time.perf_counter()
        _, metrics = jax.block_until_ready(jax.jit(jax.vmap(trainer.train))(keys, hps))
        wall = time.perf_counter() - t0
        m = {k: np.asarray(v).tolist() for k, v in jax.device_get(metrics).items()}
        results["variants"][name] = {"overrides": VARIANTS[name] + args.extra, "wall_s": wall,
                                     "members": [dict(seed=s.seed, **dict(s.values)) for s in sweep], "metrics": m}
        best = np.asarray(m["eval_success_rate"])
        print(f"{name}: {wall:.1f}s, final greedy success per member {np.round(best[:, -1], 2).tolist()}", flush=True)
        (out / "panda_tune.json").write_text(json.dumps(results))


if __name__ == "__main__":
    main()
