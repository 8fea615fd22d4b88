"""Env-only throughput of the MJX spherical robot against MuJoCo C on the same model, in one run.

    python -m bench.spherical_throughput --out DIR [--sizes 1,64,1024] [--steps 100]

MJX: `steps` auto-reset env steps (uniform random fork and wheel commands; each env step is the
env's `substeps` = 10 physics steps; a random curve from the env's bank at each reset) of N envs
as one compiled `lax.scan`; compile time apart from the best of 3 timed runs. MuJoCo C on the host
CPU, the model of `load_model()` (same XML, timestep, solver and motors): `mujoco.mj_step` in a
Python loop on one thread and `mujoco.rollout` of `--rollout-batch` open-loop trajectories on all
host cores, each with random commands held for an env step. C rates are physics steps / 10, in env
steps, so every number counts the same physics (C does no curve tracking, which is cheap next to
the physics). Writes DIR/spherical_throughput.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import mujoco
import numpy as np

from bench.timing import mjx_vs_c_record, mujoco_rollout_rate, time_env
from envs_mjx.core import AutoReset
from envs_mjx.spherical import Spherical, SphericalConfig, load_model


def random_controls(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """(..., 2) fork in [-1, 1], wheel in [0, 1]."""
    return np.stack([rng.uniform(-1.0, 1.0, shape), rng.uniform(0.0, 1.0, shape)], -1)


def c_single_thread(model: mujoco.MjModel, actions: int, substeps: int) -> float:
    data = mujoco.MjData(model)
    controls = random_controls(np.random.default_rng(0), (actions,))
    start = time.perf_counter()
    for ctrl in controls:
        data.ctrl[:] = ctrl
        for _ in range(substeps):
            mujoco.mj_step(model, data)
    return actions / (time.perf_counter() - start)


def c_rollout(model: mujoco.MjModel, batch: int, actions: int, substeps: int, threads: int) -> float:
    """Env steps/s of mujoco.rollout: `batch` open-loop trajectories of random commands."""
    control = np.repeat(random_controls(np.random.default_rng(1), (batch, actions)), substeps, axis=1)
    return mujoco_rollout_rate(model, control, threads) / substeps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--sizes", default="1,64,1024")
    parser.add_argument("--steps", type=int, default=100, help="env steps per MJX run")
    parser.add_argument("--c-actions", type=int, default=1000, help="env steps of the single-thread C loop")
    parser.add_argument("--rollout-batch", type=int, default=256)
    args = parser.parse_args()
    c = SphericalConfig(curve_bank=1024)
    env = AutoReset(Spherical(c))
    model = load_model(c)
    single = c_single_thread(model, args.c_actions, c.substeps)
    threads = os.cpu_count() or 1
    multi = c_rollout(model, args.rollout_batch, args.steps, c.substeps, threads)
    print(f"MuJoCo C mj_step, 1 thread: {single:.3g} env steps/s; rollout, {threads} threads: {multi:.3g}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records = []
    for n in [int(s) for s in args.sizes.split(",")]:
        rec = time_env(env, n, args.steps)
        records.append(rec)
        print(f"MJX N={n:>6}: {rec['env_steps_per_s']:.3g} env steps/s (compile {rec['compile_s']:.1f} s)", flush=True)
        result = mjx_vs_c_record(c, records, single, args.c_actions, multi, threads, args.rollout_batch,
                                 args.steps)
        # After each size: a run cut at a time limit keeps the sizes it finished.
        (out / "spherical_throughput.json").write_text(json.dumps(result, indent=2))

if __name__ == "__main__":
    main()
