"""Env-only throughput of the MJX spherical robot against MuJoCo C on the same model, in one run.

    python -m bench.spherical_throughput [--out DIR] [--sizes 1,64,1024] [--steps 100]

MJX: `steps` auto-reset env steps (uniform random fork and wheel commands; each env step is the
env's `substeps` = 10 physics steps; a random curve from the env's bank at each reset) of N envs
as one compiled `lax.scan`; compile time apart from the best of 3 timed runs. MuJoCo C on the host
CPU, the model of `load_model()` (same XML, timestep, solver and motors): `mujoco.mj_step` in a
Python loop on one thread and `mujoco.rollout` of `--rollout-batch` open-loop trajectories on all
host cores, each with random commands held for an env step. C rates are physics steps / 10, in env
steps, so every number counts the same physics (C does no curve tracking, which is cheap next to
the physics). Writes the record `env_throughput_spherical` (`bench.record`, kind env_throughput)
into DIR (default bench/results) after each size.
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco
import numpy as np

from bench import record
from bench.timing import device_kind, mjx_vs_c_data, mujoco_rollout_rate, time_env, versions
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


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=None, help="results folder; default bench/results")
    parser.add_argument("--sizes", default="1,64,1024")
    parser.add_argument("--steps", type=int, default=100, help="env steps per MJX run")
    parser.add_argument("--c-actions", type=int, default=1000, help="env steps of the single-thread C loop")
    parser.add_argument("--rollout-batch", type=int, default=256)
    args = parser.parse_args(argv)
    c = SphericalConfig(curve_bank=1024)
    env = AutoReset(Spherical(c))
    model = load_model(c)
    single = c_single_thread(model, args.c_actions, c.substeps)
    threads = os.cpu_count() or 1
    multi = c_rollout(model, args.rollout_batch, args.steps, c.substeps, threads)
    print(f"MuJoCo C mj_step, 1 thread: {single:.3g} env steps/s; rollout, {threads} threads: {multi:.3g}", flush=True)
    command = record.command_line("bench.spherical_throughput", argv)
    records, data = [], {}
    for n in [int(s) for s in args.sizes.split(",")]:
        rec = time_env(env, n, args.steps)
        records.append(rec)
        print(f"MJX N={n:>6}: {rec['env_steps_per_s']:.3g} env steps/s (compile {rec['compile_s']:.1f} s)", flush=True)
        data = mjx_vs_c_data("spherical", c, records, single, args.c_actions, multi, threads, args.rollout_batch,
                             args.steps)
        # After each size: a run cut at a time limit keeps the sizes it finished.
        record.write("env_throughput_spherical", "env_throughput", data, device=device_kind(), command=command,
                     folder=args.out, versions=versions())
    return data

if __name__ == "__main__":
    main()
